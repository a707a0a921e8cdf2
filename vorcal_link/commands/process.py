"""``vorcal process``: a tlog or MCAP log through the live pipeline, then an RTS smoother."""

from __future__ import annotations

import argparse
import sys

from .. import report
from ..gateway import Gateway
from ..logs import DamagedLogError, LogError
from ..process import summarise, write_report
from . import common

HELP = "post-process a .tlog or .mcap sortie into a calibration report"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="FILE", help="a .tlog or .mcap recording")
    common.add_scenario_options(p)
    common.add_filter_option(p)
    common.add_gnss_option(p)
    p.add_argument("--out", metavar="DIR", help="report directory (default: <log name>-report)")
    p.add_argument("--salvage", action="store_true", help="recover every complete record of a damaged log")
    p.add_argument("--truth", action="store_true",
                   help="simulated sorties: score the profile against the scenario's station error profile")
    p.add_argument("--json", action="store_true", help="print the report as one JSON document on stdout")


def run(args: argparse.Namespace) -> int:
    common.check_log_file(args.log)
    s = common.scenario_from(args)
    truth = None
    if args.truth:
        from sim.station import station_error_deg

        def truth(bearing):
            return station_error_deg(bearing, s)

    gw = Gateway(s, args.log, designs=common.designs_from(args, s), keep_history=True, salvage=args.salvage,
                 gnss_global_source=common.gnss_source_from(args),
                 truth_profile=truth)
    common.status(f"processing {args.log} ...")
    try:
        gw.run()
    except DamagedLogError as exc:
        raise LogError(common.salvage_hint(exc)) from None
    stats = gw.log_stats
    if stats is not None and (stats.skipped_bytes or stats.truncated):
        common.status(f"salvaged: skipped {stats.skipped_bytes} bytes, {stats.resyncs} resyncs")
    out = common.out_dir(args.out, str(args.log).rsplit(".", 1)[0] + "-report")
    path = write_report(gw.pipeline, out)
    if args.json:
        doc = summarise(gw.pipeline, smoothed=True)
        doc["rejects"] = gw.rejects.as_dict()
        print(report.dumps(doc))
    else:
        print(path.read_text())
        print(f"report written to {out}/", file=sys.stderr)
    return 0
