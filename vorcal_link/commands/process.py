"""``vorcal process``: a tlog or MCAP log through the live pipeline, then an RTS smoother."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .. import report
from ..config import Scenario
from ..errors import UsageError
from ..gateway import Gateway
from ..logs import DamagedLogError, LogError
from ..process import write_report
from . import common

REPORT_FILES = ("summary.md", "report.json")
HELP = "post-process a .tlog or .mcap sortie into a calibration report"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="FILE", help="a .tlog or .mcap recording")
    common.add_scenario_options(p)
    common.add_filter_option(p)
    common.add_gnss_option(p)
    common.add_aircraft_option(p)
    p.add_argument("--out", metavar="DIR", help="report directory (default: <log name>-report)")
    common.add_force_option(p)
    p.add_argument("--salvage", action="store_true", help="recover every complete record of a damaged log")
    p.add_argument("--truth", action="store_true",
                   help="simulated sorties: score the profile against the scenario's station error profile")
    p.add_argument("--json", action="store_true", help="print the report as one JSON document on stdout")
    p.add_argument("--station", metavar="IDENT",
                   help="the station flown, from the register (default: the ident and frequency in the log)")
    p.add_argument("--stations", metavar="FILE",
                   help="station register TOML (default: ~/.config/vorcal/stations.toml if it exists)")
    p.add_argument("--store", action="store_true", help="store the sortie in the calibration history")
    p.add_argument("--db", metavar="FILE", help="history database for --store "
                                                "(default: ~/.local/share/vorcal/history.sqlite)")


def pick_station(args: argparse.Namespace, s: Scenario) -> tuple[Scenario, dict]:
    """The station the log was flown against: from the register by the log's VOR ident and
    frequency (or --station), else the scenario's. Returns the scenario to process with and
    the sortie's identity for the report and the history."""
    from .. import stations

    found = stations.identify(args.log)
    log_ident, log_freq, started = found if found else (None, None, None)
    reg_path = args.stations or (stations.default_path() if stations.default_path().is_file() else None)
    meta = {"log": Path(args.log).name, "started_unix_s": started, "ident": s.station.ident,
            "frequency_khz": s.station.frequency_khz, "log_vor": {"ident": log_ident, "frequency_khz": log_freq},
            "station_source": "scenario", "register": None, "tolerance_class": None}
    if reg_path is None:
        if args.station:
            raise UsageError("--station needs a station register: --stations FILE, or "
                             f"{stations.default_path()}")
        if log_ident and log_ident != s.station.ident:
            common.status(f"note: the log's VOR is {log_ident}, the scenario's station {s.station.ident}; "
                          "processing against the scenario's (a station register would pick it)")
        return s, meta
    reg = stations.load(reg_path)
    if args.station:
        ident = args.station.upper()
        freq = log_freq if log_ident in (ident, None) else None  # a named other station: its frequency too
        source = "--station"
    elif log_ident:
        ident, freq, source = log_ident, log_freq, "the log's VOR ident and frequency"
    elif log_freq:
        ident, freq, source = None, log_freq, "the log's VOR frequency"
    else:
        raise UsageError(f"{args.log}: no VOR reading names the station; give --station IDENT")
    st = stations.lookup(reg, ident, freq)
    if args.station and log_ident and log_ident != st.ident:
        common.status(f"note: the log's VOR is tuned to {log_ident}; processing against {st.ident} (--station)")
    meta.update(ident=st.ident, frequency_khz=st.frequency_khz, station_source=source, register=str(reg.path),
                tolerance_class=st.tolerance_class, name=st.name)
    return stations.apply(s, st, reg.tolerances(st)), meta


def run(args: argparse.Namespace) -> int:
    common.check_log_file(args.log)
    s, sortie = pick_station(args, common.scenario_from(args))
    truth = None
    if args.truth:
        from sim.station import station_error_deg

        def truth(bearing):
            return station_error_deg(bearing, s)

    gw = Gateway(s, args.log, designs=common.designs_from(args, s), keep_history=True, salvage=args.salvage,
                 gnss_global_source=common.gnss_source_from(args), source=args.source,
                 truth_profile=truth)
    out = common.out_dir(args.out, str(args.log).rsplit(".", 1)[0] + "-report", protect=REPORT_FILES,
                         force=args.force)  # checked before the work, not after
    common.status(f"processing {args.log} ...")
    try:
        gw.run()
    except DamagedLogError as exc:
        raise LogError(common.salvage_hint(exc)) from None
    stats = gw.log_stats
    if stats is not None and (stats.skipped_bytes or stats.truncated):
        common.status(f"salvaged: skipped {stats.skipped_bytes} bytes, {stats.resyncs} resyncs")
    if gw.pipeline.message_count == 0:
        raise LogError(f"{args.log}: no MAVLink message the pipeline reads (an empty or foreign log)")
    link_doc = {"source": gw.source.describe(), "rejects": gw.rejects.as_dict(),
                "other_sources": {f"{k[0]}:{k[1]}": n for k, n in gw.source.others.items()}}
    path = write_report(gw.pipeline, out, extra={"sortie": sortie, "link": link_doc})
    if args.json:  # the report just written (smoothing again would double the work)
        doc = json.loads((out / "report.json").read_text())
        doc["rejects"] = gw.rejects.as_dict()
        print(report.dumps(doc))
    else:
        print(path.read_text())
        print(f"report written to {out}/", file=sys.stderr)
    if args.store:
        from .. import history

        db_file = Path(args.db) if args.db else history.default_path()
        db = history.connect(db_file)
        try:
            sid = history.store_report(db, out)
        finally:
            db.close()
        common.status(f"stored in {db_file} as sortie {sid}" if sid is not None
                      else f"this sortie is already in {db_file} (vorcal history import --replace replaces it)")
    return 0
