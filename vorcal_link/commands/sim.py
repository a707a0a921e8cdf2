"""``vorcal sim``: the simulated aircraft endpoint, sending a sortie as MAVLink."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from ..errors import UsageError
from . import common

HELP = "simulated aircraft: send a sortie as MAVLink to any connection string, or write a .tlog"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="URL",
                   help="udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, or FILE.tlog")
    common.add_scenario_options(p)
    p.add_argument("--rate", default="10", help="speed against real time: 1, 10, any number, or max (default 10)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds of sortie time")
    p.add_argument("--seed", type=int, help="random seed (default: sim.seed of the scenario)")
    p.add_argument("--faults", metavar="SPEC",
                   help="link faults, e.g. loss=0.2,dup=0.01,reorder=0.05,delay=0.05:0.02,outage=120:180")
    p.add_argument("--vor-source", choices=("vorcal", "asv-sdr"), default="vorcal",
                   help="VOR receiver to play: our VORCAL_VOR_RADIAL (default) or an asv-soft SDR payload "
                        "(ASV_SDR_RECORD_DATA_VOR with its heartbeat)")
    p.add_argument("--asv-wrapped", action="store_true",
                   help="with --vor-source asv-sdr: send each record wrapped in V2_EXTENSION, as asv-soft can")
    common.add_signing_options(p)
    p.add_argument("--exit-with-parent", action="store_true",
                   help="stop when the process that started this one goes away (used by vorcal demo)")


def run(args: argparse.Namespace) -> int:
    from sim.endpoint import run_endpoint
    from sim.faults import parse_faults

    from ..link import parse_connection

    s = common.scenario_from(args)
    rate = common.parse_speed(args.rate, "--rate")
    faults = parse_faults(args.faults) if args.faults else None
    if args.asv_wrapped and args.vor_source != "asv-sdr":
        raise UsageError("--asv-wrapped: only with --vor-source asv-sdr")
    if faults is not None and parse_connection(args.out).is_file:
        raise UsageError("--faults: link faults apply to network outputs, not to a file")
    spec = parse_connection(args.out)
    if spec.is_file:
        out = Path(str(spec.path))
        if not out.parent.is_dir():
            raise UsageError(f"--out {out}: no such directory {str(out.parent)!r}")
        if out.is_dir() or (out.exists() and not os.access(out, os.W_OK)) or not os.access(out.parent, os.W_OK):
            raise UsageError(f"--out {out}: cannot be written")
    sent = run_endpoint(s, args.out, rate=rate, duration=args.duration, seed=args.seed,
                        signing=common.signing_from(args), faults=faults, progress=common.status,
                        exit_with_parent=args.exit_with_parent, vor_source=args.vor_source,
                        asv_wrapped=args.asv_wrapped)
    common.status(f"sent {sent} messages")
    return 0
