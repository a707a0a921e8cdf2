"""``vorcal``: the command line. Each subcommand lives in :mod:`vorcal_link.commands`.

Bad usage and bad input exit with code 2 and one line on stderr, never a traceback.
"""

from __future__ import annotations

import os

# The matrices here are 20x20 to 40x40: BLAS threads only fight each other (and any other
# process) for the cores, which made a covariance run 50x slower on a busy 2-core machine.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import sys  # noqa: E402

from .errors import VorcalError  # noqa: E402

# name -> module under vorcal_link.commands (each imports the simulator or Textual only inside run)
COMMANDS = {
    "demo": "demo",
    "covariance": "covariance",
    "montecarlo": "montecarlo",
    "paper": "paper",
    "sim": "sim",
    "live": "live",
    "tui": "tui",
    "process": "process",
}


def _modules() -> dict[str, object]:
    return {name: importlib.import_module(f"vorcal_link.commands.{mod}") for name, mod in COMMANDS.items()}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vorcal",
        description="Check and calibrate a VOR from a circling aircraft: INS, laser range, "
        "resolvers and barometer fused in a 20-state error-state Kalman filter.",
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"vorcal {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, mod in _modules().items():
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "run", None):
        parser.print_help()
        return 2
    try:
        return int(args.run(args) or 0)
    except VorcalError as exc:
        print(f"vorcal {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"vorcal {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
