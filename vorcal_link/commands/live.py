"""``vorcal live``: the gateway on a live link, headless, with NDJSON or a periodic status line."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from .. import report
from ..gateway import STALE_HEARTBEAT_S, Gateway
from . import common

HELP = "run the gateway on a MAVLink link: filters, live VOR error profile, recording, forwarding"


def add_arguments(p: argparse.ArgumentParser) -> None:
    common.add_source_options(p)
    p.add_argument("--tlog", metavar="FILE", help="record the raw MAVLink stream as a tlog")
    p.add_argument("--forward", metavar="URL", help="publish our outputs and the aircraft traffic as MAVLink")
    common.add_signing_options(p)
    p.add_argument("--json", action="store_true", help="print NDJSON events (profile points, filter status)")
    p.add_argument("--status-every", type=float, default=5.0, metavar="S",
                   help="seconds between status lines on stderr (default 5; 0 = none)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds of wall time")
    p.add_argument("--idle-exit", type=float, metavar="N",
                   help="exit when the source has sent nothing for N seconds (a sortie that ended)")


def run(args: argparse.Namespace) -> int:
    s = common.scenario_from(args)
    out = sys.stdout
    lock = threading.Lock()

    def emit(ev: dict) -> None:
        with lock:
            out.write(report.dumps(ev) + "\n")
            out.flush()

    gw = Gateway(s, args.connect, designs=common.designs_from(args, s), signing=common.signing_from(args),
                 gnss_global_source=common.gnss_source_from(args), source=args.source,
                 record=args.record, tlog=args.tlog, forward=args.forward, on_event=emit if args.json else None)
    stop = threading.Event()
    # SIGHUP (a closed terminal, a dropped ssh session) closes the recordings as SIGTERM does
    for sig in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", signal.SIGTERM)):
        signal.signal(sig, lambda *_: stop.set())
    thread = gw.start()
    t0 = time.monotonic()
    next_status = t0 + args.status_every if args.status_every else float("inf")
    try:
        while thread.is_alive() and not stop.is_set():
            thread.join(0.2)
            now = time.monotonic()
            if args.duration and now - t0 >= args.duration:
                break
            if args.idle_exit and gw.silent_s() >= args.idle_exit:
                common.status(f"the source has been silent for {args.idle_exit:g} s: exiting (--idle-exit)")
                break
            if now >= next_status:
                common.status(status_line(gw))
                next_status = now + args.status_every
    finally:
        gw.stop()
    common.status(status_line(gw))
    if gw.error:
        common.status(f"vorcal live: error: {gw.error}")
        return 1
    return 0


def status_line(gw: Gateway) -> str:
    """One line for a log file: time, circuits, bins filled, sigma per filter, link health."""
    snap = gw.snapshot()
    parts = [f"t={snap.elapsed_s:7.1f}s", f"circ={snap.circuits:4.2f}", f"msgs={snap.messages}",
             f"model={gw.pipeline.s.filter.model}"]
    for name, st in snap.filters.items():
        filled = int((snap.profiles[name]["count"] > 0).sum())
        sig = "  -  " if st is None else f"{st.sigma_cal_deg:.3f}"
        parts.append(f"[{name}] bins={filled} sigma={sig} gated={0 if st is None else st.gated}")
    if snap.link is not None:
        rej = sum(snap.link.rejects.values())
        parts.append(f"loss={snap.link.loss_fraction:.1%} rejects={rej} src={snap.link.source}")
        if snap.link.other_sources:  # someone else sends aircraft messages: say who, every time
            others = ",".join(f"{s}:{c}({n})" for (s, c), n in snap.link.other_sources.items())
            parts.append(f"OTHER-SOURCES={others}")
        if snap.link.clients_refused:  # tcpin at its client cap: someone was turned away
            parts.append(f"TCP-REFUSED={snap.link.clients_refused}")
        if snap.link.heartbeat_age_s is not None and snap.link.heartbeat_age_s > STALE_HEARTBEAT_S:
            parts.append(f"HEARTBEAT-STALE={snap.link.heartbeat_age_s:.0f}s")
    if snap.gnss:
        parts.append(f"gnss={snap.gnss['state'].upper() if snap.gnss['state'] == 'excluded' else snap.gnss['state']}")
    if snap.laser_target and snap.laser_target != "VOR station":
        parts.append(f"laser={snap.laser_target.replace(' ', '')}")
    if snap.recording:
        parts.append("rec")
    return "  ".join(parts)
