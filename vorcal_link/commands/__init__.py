"""One module per ``vorcal`` subcommand: ``add_arguments(parser)`` and ``run(args) -> int``.

Commands are thin: they parse, call the library, and print or write what it returns.
"""
