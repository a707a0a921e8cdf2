"""``vorcal tui``: the terminal dashboard on a live link or a replayed log."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .. import link
from ..config import Scenario
from ..errors import UsageError
from ..gateway import Gateway
from . import common

HELP = "terminal dashboard: live VOR error profile, filters side by side, link health (live link or log)"
LOG_REPLAY_RATE = 20.0  # x real time: a 2-circuit sortie replays in about a minute, bins visibly filling
DEFAULT_OUT = "vorcal-reports"
BIND_TIMEOUT_S = 5.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    common.add_source_options(p, " to replay")
    common.add_signing_options(p)
    p.add_argument("--replay-rate", metavar="X",
                   help=f"a log replays at X times real time, or 'max' for as fast as possible "
                        f"(default {LOG_REPLAY_RATE:g})")
    p.add_argument("--salvage", action="store_true", help="replay every complete record of a damaged log")
    p.add_argument("--sim-truth", action="store_true",
                   help="the source is 'vorcal sim' with this scenario: draw the true station profile and "
                        "score the filters against it")
    add_dashboard_options(p)


def add_dashboard_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"where 's' saves reports and 'r' recordings (default {DEFAULT_OUT}/)")


def replay_rate(text: str | None, is_file: bool) -> float | None:
    """None means as fast as possible."""
    if text is None:
        return LOG_REPLAY_RATE if is_file else None
    if not is_file:
        raise UsageError("--replay-rate applies to .tlog/.mcap files only")
    return common.parse_speed(text, "--replay-rate")


def station_truth(s: Scenario) -> Callable[[Any], Any] | None:
    """The simulator's true station error by bearing, or None without the sim package."""
    try:
        from sim.station import station_error_deg
    except ImportError:
        return None
    return lambda bearing_rad: station_error_deg(bearing_rad, s)


def require_terminal(instead: str) -> None:
    """The dashboard draws with terminal escape codes: into a pipe or a file they are garbage."""
    if not (sys.stdout.isatty() and sys.stdin.isatty()):
        raise UsageError(f"the dashboard needs a terminal (stdout or stdin is not one); {instead}")


def wait_bound(gw: Gateway, timeout: float = BIND_TIMEOUT_S) -> None:
    """Until a started gateway has its link open, so a bad URL or a busy port is one line on the
    terminal rather than a dashboard with nothing in it (and UDP sent before would be lost)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if gw.error:
            gw.stop()
            raise link.LinkError(gw.error.split(": ", 1)[-1])
        if gw.snapshot().link is not None:
            return
        time.sleep(0.02)
    gw.stop()
    raise link.LinkError(f"{gw.url}: the link did not open within {timeout:g} s")


def run(args: argparse.Namespace) -> int:
    from tui.app import VorcalApp  # Textual only loads for the dashboard commands

    s = common.scenario_from(args)
    spec = link.parse_connection(args.connect)
    truth = station_truth(s) if args.sim_truth else None
    gw = Gateway(s, args.connect, designs=common.designs_from(args, s), signing=common.signing_from(args),
                 gnss_global_source=common.gnss_source_from(args), source=args.source,
                 record=args.record, truth_profile=truth, salvage=args.salvage,
                 replay_rate=replay_rate(args.replay_rate, spec.is_file))
    if spec.is_file:
        if not Path(str(spec.path)).is_file():
            raise link.LinkError(f"no such log file: {spec.path}")
    else:
        gw.start()
        wait_bound(gw)
    try:
        require_terminal("for a status line use 'vorcal live' with the same --connect")
    except UsageError:
        gw.stop()
        raise
    app = VorcalApp(gw, out_dir=args.out, start_gateway=spec.is_file)
    try:
        app.run()
    finally:
        gw.stop()
    if gw.error:
        common.status(f"vorcal tui: error: {gw.error}")
        return 1
    for path in app.reports:
        common.status(f"report saved: {path}")
    return 0
