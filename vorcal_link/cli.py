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
import gc  # noqa: E402
import importlib  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
from typing import Any  # noqa: E402

from .errors import VorcalError  # noqa: E402

# name -> module under vorcal_link.commands (each imports the simulator or Textual only inside run)
COMMANDS = {
    "demo": "demo",
    "covariance": "covariance",
    "montecarlo": "montecarlo",
    "paper": "paper",
    "beyond": "beyond",
    "sim": "sim",
    "live": "live",
    "tui": "tui",
    "process": "process",
    "reduce": "reduce",
    "dialect": "dialect",
    "history": "history",
}

# Each module's HELP, so that `vorcal --help` lists the commands without importing them (and
# numpy, scipy, matplotlib with them). A test checks they match the modules.
SUMMARIES = {
    "demo": "simulated aircraft and the dashboard in one command (10x faster than real time by default)",
    "covariance": "covariance analysis of the 20-, 12- and 10-state filters over a sortie",
    "montecarlo": "Monte Carlo of the calibration error (linear or nonlinear truth) against the covariance analysis",
    "paper": "reproduce the paper's figures and claims: Markdown report, PNG figures and numbers.json",
    "beyond": "beyond the paper: sigma_cal with a second surveyed target, GNSS grades, spoofing and outages",
    "sim": "simulated aircraft: send a sortie as MAVLink to any connection string, or write a .tlog",
    "live": "run the gateway on a MAVLink link: filters, live VOR error profile, recording, forwarding",
    "tui": "terminal dashboard: live VOR error profile, filters side by side, link health (live link or log)",
    "process": "post-process a .tlog or .mcap sortie into a calibration report",
    "reduce": "find the best N-state reduced filter: subsets of the Markov states ranked by true sigma_cal",
    "dialect": "the vorcal MAVLink dialect: show where it is, or install it for mavlogdump, mavloss and MAVProxy",
    "history": "a station's calibration history: trend of alignment and 2-, 4-, 8-cycle terms; import processed "
               "sorties",
}

ALL = "*"

DRAWS = {"covariance", "montecarlo", "paper", "beyond", "process", "reduce", "history"}
"""Commands that write PNG plots: a plotting process starts with them (vorcal_link.plotworker)."""


def _module(name: str):
    return importlib.import_module(f"vorcal_link.commands.{COMMANDS[name]}")


def build_parser(command: str | None = ALL) -> argparse.ArgumentParser:
    """The ``vorcal`` parser. Only ``command``'s module is imported and its arguments added
    (None: no command's, enough for the top-level help; ALL: every command's)."""
    parser = argparse.ArgumentParser(
        prog="vorcal",
        description="Check and calibrate a VOR from a circling aircraft: INS, laser range, "
        "resolvers and barometer fused in a 20-state error-state Kalman filter.",
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"vorcal {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        mod = _module(name) if command in (ALL, name) else None
        summary = mod.HELP if mod else SUMMARIES.get(name) or _module(name).HELP
        p = sub.add_parser(name, help=summary, description=summary)
        if mod:
            mod.add_arguments(p)
            p.set_defaults(run=mod.run)
    return parser


def command_in(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names: its first word (the top level has no options with values)."""
    first = next((a for a in argv if not a.startswith("-")), None)
    return first if first in COMMANDS else None


def start_plots(command: str | None, argv: list[str]) -> bool:
    """Fork the plotting process for a command that draws, so it imports matplotlib while the
    command computes (not for --help)."""
    if command not in DRAWS or "-h" in argv or "--help" in argv:
        return False
    from . import plotworker

    return plotworker.start((f"vorcal_link.commands.{COMMANDS[command]}",))


class _Interrupts:
    """Ctrl-C, reported the same way whenever it comes: one line and exit code 130.

    Python raises KeyboardInterrupt wherever the main thread is when SIGINT arrives, and while
    modules import that can go wrong three ways (CPython 3.11, a signal 0.1-0.2 s after start):
    importlib's module-lock callback swallows it ("Exception ignored in ... cb") and the command
    runs to its end; a dataclass field's ``__set_name__`` wraps it in a RuntimeError (a
    traceback, exit 1); or it passes through source text run by ``exec`` (dataclasses and
    namedtuples are made that way), after which the interpreter ends by SIGINT (status -2)
    even though it was handled. So the handler also notes the signal, :func:`main` reports any
    of those as the interrupt it was, and a swallowed one is not printed as a traceback.
    """

    def __init__(self) -> None:
        self.seen = False
        self.previous: Any = None
        self.unraisable: Any = None

    def watch(self) -> None:
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # not if ignored or owned
            self.previous = signal.signal(signal.SIGINT, self._on_sigint)
            self.unraisable, sys.unraisablehook = sys.unraisablehook, self._on_unraisable

    def restore(self) -> None:
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
            sys.unraisablehook = self.unraisable
            self.previous = None

    def _on_sigint(self, signum: int, frame: object) -> None:
        self.seen = True
        raise KeyboardInterrupt

    def _on_unraisable(self, info: Any) -> None:
        if not (self.seen and issubclass(info.exc_type, KeyboardInterrupt)):
            self.unraisable(info)  # anything else is shown as Python shows it

    def report(self, command: str | None) -> int:
        print(f"vorcal {command or ''}: interrupted".replace(" :", ":"), file=sys.stderr)
        # a clean eval of source text clears CPython's note of a KeyboardInterrupt that left an
        # exec, which would otherwise end the process by SIGINT after it returns 130
        eval("None")  # noqa: S307
        return 130


def main(argv: list[str] | None = None) -> int:
    """Run the command in ``argv`` (default: this process's arguments, as the program)."""
    as_program = argv is None
    argv = sys.argv[1:] if argv is None else argv
    command = command_in(argv)
    interrupts = _Interrupts()
    if as_program:
        interrupts.watch()
    plots = False
    try:
        try:
            plots = start_plots(command, argv)
            parser = build_parser(command)
            args = parser.parse_args(argv)
        except KeyboardInterrupt:  # while the command's modules import
            return interrupts.report(command)
        except Exception:
            if interrupts.seen:  # the interrupt, wrapped by the import it broke
                return interrupts.report(command)
            raise
        if interrupts.seen:  # swallowed while the modules imported
            return interrupts.report(command)
        if not getattr(args, "run", None):
            parser.print_help()
            return 2
        try:
            code = int(args.run(args) or 0)
            if plots:
                from . import plotworker

                plotworker.finish()
            return interrupts.report(args.command) if interrupts.seen else code
        except KeyboardInterrupt:
            return interrupts.report(args.command)
        except VorcalError as exc:
            if interrupts.seen:
                return interrupts.report(args.command)
            print(f"vorcal {args.command}: error: {exc}", file=sys.stderr)
            return exc.exit_code
        except BrokenPipeError:
            return 0
        except Exception:
            if interrupts.seen:
                return interrupts.report(args.command)
            raise
    finally:
        plotworker = sys.modules.get("vorcal_link.plotworker")
        if plotworker is not None:  # (an interrupt may come while it starts: stop what did start)
            plotworker.stop()
        interrupts.restore()
        if as_program:
            # The process ends next: freezing the heap spares the interpreter's teardown the
            # garbage collections over every object numpy, scipy and the dialect made (0.1 s of a
            # 1 s command). Every file is closed by now; only cycles would skip their finalisers.
            gc.freeze()


if __name__ == "__main__":
    sys.exit(main())
