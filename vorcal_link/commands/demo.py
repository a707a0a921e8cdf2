"""``vorcal demo``: the simulated aircraft and the dashboard in one command.

The simulator is the real ``vorcal sim``, run as a child process in its own process group and
sending MAVLink over UDP loopback to a free port, so the dashboard sees exactly what it would
see from an aircraft. Whatever way the demo ends (q, Ctrl-C, SIGTERM, an exception) the
simulator's process group is terminated, waited for and killed if it lingers; an atexit handler
is the backstop.
"""

from __future__ import annotations

import argparse
import atexit
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from .. import report
from ..gateway import Gateway, Snapshot
from . import common
from .tui import add_dashboard_options, require_terminal, station_truth, wait_bound

HELP = "simulated aircraft and the dashboard in one command (10x faster than real time by default)"
STOP_TIMEOUT_S = 3.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    common.add_scenario_options(p)
    p.add_argument("--rate", default="10", help="simulator speed against real time: 1, 10, any number, or max "
                                                "(default 10)")
    common.add_filter_option(p)
    p.add_argument("--record", metavar="FILE.mcap", help="record everything to MCAP from the start")
    p.add_argument("--seed", type=int, help="simulator random seed (default: sim.seed of the scenario)")
    p.add_argument("--signing-key", metavar="FILE", help="sign the simulated link with this key (and require it)")
    p.add_argument("--headless", type=float, metavar="SECONDS",
                   help="no terminal: run for SECONDS, then print a JSON summary on stdout")
    add_dashboard_options(p)


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class SimProcess:
    """``vorcal sim`` as a child in its own process group, and the means to end it for sure."""

    def __init__(self, argv: list[str]) -> None:
        self.argv = argv
        self.proc: subprocess.Popen | None = None
        self._log = tempfile.TemporaryFile(mode="w+b")  # its progress lines; the screen is ours
        self._lock = threading.Lock()
        self.stopped = False  # by us: a signal exit code is then no failure

    def start(self) -> None:
        atexit.register(self.stop)
        self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=self._log, start_new_session=True)

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def status(self) -> str:
        if self.proc is None:
            return "not started"
        rc = self.proc.poll()
        if rc is None:
            return f"running (pid {self.proc.pid})"
        if rc == 0:
            return "finished"
        if self.stopped:
            return "stopped by the demo"
        return f"failed (exit {rc}): {self.last_line()}"

    def last_line(self) -> str:
        with self._lock:
            self._log.seek(0)
            lines = self._log.read().decode(errors="replace").strip().splitlines()
        return lines[-1] if lines else ""

    def stop(self) -> int | None:
        """Terminate the group, wait, kill it if it lingers; safe to call more than once."""
        proc = self.proc
        if proc is None or proc.poll() is not None:
            return None if proc is None else proc.returncode
        self.stopped = True
        self._signal(signal.SIGTERM)
        try:
            proc.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._signal(signal.SIGKILL)
            proc.wait(STOP_TIMEOUT_S)
        self._signal(signal.SIGKILL)  # the leader is gone; nothing else of its group may stay
        return proc.returncode

    def _signal(self, sig: int) -> None:
        try:
            os.killpg(self.proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass


def sim_argv(args: argparse.Namespace, port: int) -> list[str]:
    argv = [sys.executable, "-m", "vorcal_link.cli", "sim", "--out", f"tcp:127.0.0.1:{port}", "--rate", args.rate,
            "--exit-with-parent"]
    if args.scenario:
        argv += ["--scenario", args.scenario]
    for item in args.overrides:
        argv += ["--set", item]
    if args.seed is not None:
        argv += ["--seed", str(args.seed)]
    if args.signing_key:
        argv += ["--signing-key", args.signing_key]
    return argv


def summary(snap: Snapshot, bins_total: int, sim: SimProcess, url: str) -> dict:
    """What a headless run reports: how far the sortie got and how full the profile is."""
    link = snap.link
    return {
        "url": url,
        "circuits": snap.circuits, "elapsed_s": snap.elapsed_s, "messages": snap.messages,
        "bins_total": bins_total,
        "bins_filled": {n: int((p["count"] > 0).sum()) for n, p in snap.profiles.items()},
        "sigma_cal_deg": {n: None if f is None else f.sigma_cal_deg for n, f in snap.filters.items()},
        "mean_abs_true_error_deg": snap.mean_abs_true_error_deg,
        "max_abs_true_error_deg": snap.max_abs_true_error_deg,
        "notices": [n["text"] for n in snap.notices],
        "link": None if link is None else {"loss_fraction": link.loss_fraction, "rejects": link.rejects,
                                           "rates_hz": link.rates_hz, "signing": link.signing},
        "sim": {"pid": sim.pid, "status": sim.status(), "returncode": None if sim.proc is None else sim.proc.poll()},
        "error": snap.error,
    }


def run(args: argparse.Namespace) -> int:
    from tui.app import VorcalApp  # Textual only loads for the dashboard commands

    s = common.scenario_from(args)
    common.parse_speed(args.rate, "--rate")  # a bad --rate is a usage error here, not a dead child
    signing = None
    if args.signing_key:
        from .. import link

        signing = link.SigningConfig(link.load_signing_key(args.signing_key))
    if args.headless is None:
        require_terminal("use --headless SECONDS to run without one and print a JSON summary")
    # TCP on loopback: its flow control holds the simulator back if the dashboard falls behind
    # (at --rate max the simulator outruns any UDP receiver in Python, and UDP would drop)
    port = free_tcp_port()
    gw = Gateway(s, f"tcpin:127.0.0.1:{port}", designs=common.designs_from(args, s), signing=signing,
                 record=args.record, truth_profile=station_truth(s))
    sim = SimProcess(sim_argv(args, port))
    app = VorcalApp(gw, out_dir=args.out, source_label=f"simulator on tcp 127.0.0.1:{port}",
                    sim_status=sim.status, quit_after_s=args.headless, start_gateway=False)

    def on_sigterm(signum: int, frame: object) -> None:
        sim.stop()
        if app.is_running:
            threading.Thread(target=app.call_from_thread, args=(app.exit,), daemon=True).start()
        else:
            raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        gw.start()
        wait_bound(gw)
        sim.start()
        app.run(headless=args.headless is not None)
    finally:
        sim.stop()
        snap = gw.snapshot()  # before stop(): that closes the link and its statistics
        gw.stop()
        signal.signal(signal.SIGTERM, previous)
    if args.headless is not None:
        print(report.dumps(summary(snap, app.bins_total, sim, gw.url), indent=1))
    for path in app.reports:
        common.status(f"report saved: {path}")
    if gw.error:
        common.status(f"vorcal demo: error: {gw.error}")
        return 1
    if sim.proc is not None and sim.proc.returncode and not sim.stopped:
        common.status(f"vorcal demo: simulator {sim.status()}")
    if args.record:
        common.status(f"recorded to {Path(args.record)}")
    return 0
