"""Terminal dashboard for vorcal (Textual): ``vorcal tui`` and ``vorcal demo``.

The app only displays what a :class:`vorcal_link.gateway.Gateway` publishes; it estimates
nothing itself. Import :class:`tui.app.VorcalApp` from ``tui.app`` (kept out of this module so
importing the package does not pull in Textual).
"""
