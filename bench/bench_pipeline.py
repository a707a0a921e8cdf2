"""Gateway benchmarks: offline throughput against pymavlink's own decode, and live latency.

    python bench/bench_pipeline.py [--hours 1.0] [--shots 200] [--live-only]

Offline: a simulated sortie of ``--hours`` with every message at its realistic rate (ATTITUDE
50 Hz, GLOBAL_POSITION_INT, ALTITUDE and SIM_STATE 10 Hz, VOR 5 Hz, HEARTBEAT and SYSTEM_TIME
1 Hz, laser every 30 s) is written as a tlog. Baseline: a mavutil receive loop over the same
file (decode only, no processing). Ours: ``vorcal process`` end to end (decode, validation,
three filters, profile, RTS smoother; report writing timed separately). Both in this process.

Live: the simulator sends over UDP loopback at 10x real time; the gateway stamps each laser
message on arrival (wall clock) and each filter status it produces from that shot. Latency is
arrival -> all three filters updated and their status published (the profile reflects the shot
from then on; the next VOR sample gives the next profile point).

Live, without the network: the same sortie recorded and replayed burst by burst through the
gateway's batch handling, each shot's thread CPU time from its batch to the last status. Wall
latency on a shared machine depends on what else runs; this depends only on the code (though a
thread woken from sleep runs a little slower than this hot loop: its caches are cold).

With ``--dashboard``: the live latency again with the Textual dashboard headless in this process
(as ``vorcal tui`` and ``vorcal demo`` run it), at CPython's default thread switch interval and
at a shorter candidate (``--switch-interval``).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the command line does: BLAS threads only contend
os.environ.setdefault("OMP_NUM_THREADS", "1")

from sim.endpoint import run_endpoint  # noqa: E402
from sim.trajectory import circuit_time  # noqa: E402
from vorcal_link import config, dialect  # noqa: E402
from vorcal_link.gateway import SHOT_MESSAGES, Gateway, _freeze_startup, warm_up  # noqa: E402
from vorcal_link.process import write_report  # noqa: E402


def offline(hours: float, workdir: Path) -> dict:
    s0 = config.load()
    circuits = hours * 3600.0 / circuit_time(s0)
    s = config.load(overrides={"orbit.circuits": circuits})
    path = workdir / "sortie.tlog"
    t = time.perf_counter()
    n_sent = run_endpoint(s, str(path), rate=None)
    print(f"wrote {n_sent} messages ({hours:g} h sortie) in {time.perf_counter() - t:.1f} s")

    dialect.load()
    from pymavlink import mavutil

    t = time.perf_counter()
    conn = mavutil.mavlink_connection(str(path), dialect="vorcal")
    n_base = 0
    while conn.recv_match() is not None:
        n_base += 1
    base_s = time.perf_counter() - t

    t = time.perf_counter()
    gw = Gateway(s, str(path), keep_history=True)
    gw.run()
    run_s = time.perf_counter() - t
    t = time.perf_counter()
    write_report(gw.pipeline, workdir / "report")
    report_s = time.perf_counter() - t
    n_ours = gw.pipeline.message_count
    base_rate, ours_rate = n_base / base_s, n_sent / run_s
    print(f"mavutil recv loop : {n_base:8d} msgs in {base_s:6.2f} s = {base_rate:9.0f} msg/s")
    print(f"vorcal process    : {n_sent:8d} msgs in {run_s:6.2f} s = {ours_rate:9.0f} msg/s "
          f"(decoded {n_ours}; + {report_s:.2f} s smoothing and report)")
    print(f"ratio (ours / mavutil), pipeline only : {ours_rate / base_rate:.2f}")
    print(f"ratio including smoother and report   : {n_sent / (run_s + report_s) / base_rate:.2f}")
    return {"base": base_rate, "ours": ours_rate}


class StampingGateway(Gateway):
    """Records the wall time at which each laser shot arrived."""

    arrivals: dict[float, float]

    def _handle(self, batch):
        for t_recv, msg in batch:
            if msg.get_type() == "VORCAL_LASER_RANGE":
                self.arrivals[round(msg.time_usec / 1e6, 3)] = t_recv
        super()._handle(batch)


def live_latency(shots: int, interval_s: float = 5.0, rate: float = 10.0, dashboard: bool = False) -> np.ndarray:
    """Latency (ms) of each laser shot, first included: arrival at the receiver -> the status
    event of the last filter it updated, published. A shot every ``interval_s`` of sortie time
    keeps the run short; every other message comes at its usual rate. ``dashboard``: with the
    Textual dashboard running headless in this process meanwhile (redrawing at its 10 Hz), as
    ``vorcal tui`` and ``vorcal demo`` run it: a second thread that wants the interpreter."""
    s = config.load(overrides={"sensors.measurement_interval_s": interval_s})
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    done: dict[float, list[float]] = {}
    lock = threading.Lock()

    def on_event(ev: dict) -> None:
        if ev["type"] == "filter_status":
            with lock:
                done.setdefault(round(ev["t"], 3), []).append(time.time())

    gw = StampingGateway(s, f"udpin:127.0.0.1:{port}", on_event=on_event)
    gw.arrivals = {}
    gw.start()
    time.sleep(0.3)
    duration = interval_s * (shots + 3)
    sim = subprocess.Popen([sys.executable, "-m", "vorcal_link.cli", "sim", "--out", f"udpout:127.0.0.1:{port}",
                            "--rate", str(rate), "--duration", str(duration),
                            "--set", f"sensors.measurement_interval_s={interval_s}"], stderr=subprocess.DEVNULL)
    if dashboard:
        asyncio.run(_dashboard_while(gw, sim))
    else:
        sim.wait()
    time.sleep(1.0)
    gw.stop()
    lat = []
    for t, arrived in sorted(gw.arrivals.items()):
        stamps = done.get(t)
        if stamps and len(stamps) == len(gw.pipeline.tracks):
            lat.append(max(stamps) - arrived)
    return np.array(lat) * 1e3


async def _dashboard_while(gw: Gateway, sim: subprocess.Popen) -> None:
    """The dashboard, headless, on ``gw`` until the simulator exits."""
    from tui.app import VorcalApp

    app = VorcalApp(gw, source_label="bench", start_gateway=False)
    async with app.run_test(size=(150, 46)):
        while sim.poll() is None:
            await asyncio.sleep(0.05)


def record_sortie(shots: int, interval_s: float, workdir: Path) -> list[tuple[float, Any]]:
    """The sortie live_latency sends, written as a tlog and read back as (record time, message):
    what the receiver would hand over, in order, with the time each left the simulator."""
    s = config.load(overrides={"sensors.measurement_interval_s": interval_s})
    path = workdir / "shots.tlog"
    run_endpoint(s, str(path), rate=None, duration=interval_s * (shots + 1))
    dialect.load()
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="vorcal")
    out = []
    while (m := conn.recv_match()) is not None:
        out.append((m._timestamp, m))
    return out


def bursts(records: list[tuple[float, Any]]) -> list[list[tuple[float, Any]]]:
    """The batches a live receiver returns: what the simulator sends at one instant arrives
    together (it sleeps between instants), cut where the receiver cuts a read (SHOT_MESSAGES)."""
    urgent = SHOT_MESSAGES
    out: list[list[tuple[float, Any]]] = []
    last = None
    for t, m in records:
        if t != last or not out:
            out.append([])
        out[-1].append((t, m))
        last = t
        if m.get_type() in urgent:
            last = None  # the receiver returns: the rest of the instant is the next batch
    return out


def shot_cost(shots: int, interval_s: float = 5.0, clock=time.thread_time) -> np.ndarray:
    """CPU time (ms) of each laser shot on the live path, first included, without the network
    or the simulator: a recorded sortie replayed through a socket gateway's batch handling
    (warmed up and frozen as start() does), burst by burst; a shot's cost runs from the start
    of the batch holding its laser message to the last filter's status published. Thread CPU
    time, so it does not count time the thread spent descheduled."""
    with tempfile.TemporaryDirectory() as d:
        records = record_sortie(shots, interval_s, Path(d))
    s = config.load(overrides={"sensors.measurement_interval_s": interval_s})
    done: dict[float, list[float]] = {}

    def on_event(ev: dict) -> None:
        if ev["type"] == "filter_status":
            done.setdefault(round(ev["t"], 3), []).append(clock())

    gw = Gateway(s, "udpin:127.0.0.1:14550", on_event=on_event)  # never opened: only _handle runs
    warm_up(gw.pipeline)
    _freeze_startup()
    started: dict[float, float] = {}
    for batch in bursts(records):
        t0 = clock()
        for _, m in batch:
            if m.get_type() == "VORCAL_LASER_RANGE":
                started[round(m.time_usec / 1e6, 3)] = t0
        gw._handle(batch)
    cost = [max(done[t]) - t0 for t, t0 in sorted(started.items()) if len(done.get(t, ())) == len(gw.pipeline.tracks)]
    return np.array(cost) * 1e3


def dashboard(shots: int, candidate_s: float) -> None:
    """Latency with the dashboard in the process, at CPython's default thread switch interval
    (5 ms: a thread waiting for the interpreter lock gets it only after the running one held it
    that long) and at ``candidate_s``."""
    default = sys.getswitchinterval()
    for interval in (default, candidate_s):
        sys.setswitchinterval(interval)
        try:
            lat_ms = live_latency(shots, dashboard=True)
        finally:
            sys.setswitchinterval(default)
        print(f"with the dashboard, switch interval {interval * 1e3:g} ms: n={len(lat_ms)} "
              f"median {np.median(lat_ms):.2f} ms, p90 {np.percentile(lat_ms, 90):.2f} ms, "
              f"p99 {np.percentile(lat_ms, 99):.2f} ms, max {lat_ms.max():.2f} ms, first shot {lat_ms[0]:.2f} ms; "
              f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


def live(shots: int) -> None:
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    cost = shot_cost(shots)
    print(f"live path CPU per shot (recorded sortie replayed, no network): n={len(cost)} "
          f"median {np.median(cost):.2f} ms, p99 {np.percentile(cost, 99):.2f} ms, max {cost.max():.2f} ms, "
          f"first shot {cost[0]:.2f} ms")
    lat_ms = live_latency(shots)
    print(f"live latency, laser arrival -> all filters' status published: n={len(lat_ms)} "
          f"median {np.median(lat_ms):.2f} ms, p99 {np.percentile(lat_ms, 99):.2f} ms, max {lat_ms.max():.2f} ms, "
          f"first shot {lat_ms[0]:.2f} ms")
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--shots", type=int, default=200, help="live laser shots (one every 5 s of sortie time)")
    ap.add_argument("--live-only", action="store_true", help="only the live figures")
    ap.add_argument("--dashboard", action="store_true",
                    help="also the live latency with the dashboard running in the process, at the default thread "
                         "switch interval and at --switch-interval")
    ap.add_argument("--switch-interval", type=float, default=0.0005, metavar="S",
                    help="the candidate switch interval for --dashboard (default 0.0005)")
    args = ap.parse_args()
    if not args.live_only:
        with tempfile.TemporaryDirectory() as d:
            offline(args.hours, Path(d))
    live(args.shots)
    if args.dashboard:
        dashboard(args.shots, args.switch_interval)


if __name__ == "__main__":
    main()
