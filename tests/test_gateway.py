"""End to end over real sockets and real files: the simulator endpoint, the gateway, recordings
read back by their own libraries, an independent MAVLink peer, and offline processing."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from sim.station import station_error_deg
from vorcal_link import config, dialect, logs
from vorcal_link.gateway import Gateway

SORTIE = ["--set", "orbit.circuits=1.15"]
SCENARIO = config.load(overrides={"orbit.circuits": 1.15})


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until_forwarding(proxy: subprocess.Popen, port: int, probe: socket.socket, timeout: float = 120) -> None:
    """Send heartbeats into a MAVLink forwarder until one comes out at `probe`: it is then listening."""
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=250, srcComponent=190)
    beat = mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)
    probe.settimeout(0.5)
    deadline = time.monotonic() + timeout
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        while time.monotonic() < deadline:
            assert proxy.poll() is None, "the forwarder exited"
            tx.sendto(beat, ("127.0.0.1", port))
            try:
                if probe.recv(4096):
                    return
            except TimeoutError:
                pass
    raise AssertionError(f"nothing came out of the forwarder within {timeout} s")


def vorcal(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vorcal_link.cli", *args], capture_output=True, text=True,
                          timeout=kw.pop("timeout", 300), **kw)


def start_sim(url: str, rate: str = "25", *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "vorcal_link.cli", "sim", "--out", url, "--rate", rate,
                             *SORTIE, *extra], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def finish(gw: Gateway, sim: subprocess.Popen) -> None:
    """Wait for the simulator to end and the gateway to drain what it sent, then stop."""
    try:
        sim.wait(timeout=180)
        gw.wait_idle(0.3)
    finally:
        gw.stop()
    assert sim.returncode == 0, sim.stderr.read().decode()


def bins_within_3_sigma(gw: Gateway, name: str = "20") -> float:
    """Fraction of filled bins whose mean error against the true station profile is inside
    3 sigma of the bin."""
    res = gw.pipeline.tracks[name].truth_residual.table()
    ok = res["count"] > 0
    return float(np.mean(np.abs(res["error_deg"][ok]) <= 3 * res["sigma_deg"][ok])), int(ok.sum())


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """sim -> UDP loopback -> gateway recording a tlog and an MCAP at the same time."""
    d = tmp_path_factory.mktemp("live")
    port = free_udp_port()
    url = f"udpin:127.0.0.1:{port}"
    gw = Gateway(SCENARIO, url, truth_profile=lambda b: station_error_deg(b, SCENARIO),
                 record=d / "sortie.mcap", tlog=d / "sortie.tlog")
    gw.start()
    time.sleep(0.3)
    finish(gw, start_sim(f"udpout:127.0.0.1:{port}"))
    return gw, d


def test_udp_end_to_end_profile_matches_simulator_truth(live_run):
    gw, _ = live_run
    snap = gw.snapshot()
    assert snap.link is None or snap.link.rejects == {} or sum(snap.link.rejects.values()) == 0
    for name in ("20", "12", "10"):
        frac, filled = bins_within_3_sigma(gw, name)
        assert filled == 36, f"{name}: only {filled} bins filled"
        assert frac >= 0.95, f"{name}-state: only {frac:.0%} of bins within 3 sigma of the truth"
    status = gw.pipeline.tracks["20"].status
    assert status.updates >= 20 and status.gated == 0 and not status.diverged


def test_tlog_recording_read_back_by_mavlogdump_with_our_dialect(live_run):
    _, d = live_run
    mavlogdump = shutil.which("mavlogdump.py") or str(Path(sys.executable).parent / "mavlogdump.py")
    # mavlogdump finds dialects inside pymavlink; register ours first, then run the script itself
    launcher = ("import runpy, sys; from vorcal_link import dialect; dialect.load(); "
                f"sys.argv = ['mavlogdump.py', '--dialect', 'vorcal', '--format', 'json', "
                f"'--types', 'VORCAL_LASER_RANGE,VORCAL_VOR_RADIAL', {str(d / 'sortie.tlog')!r}]; "
                f"runpy.run_path({mavlogdump!r}, run_name='__main__')")
    out = subprocess.run([sys.executable, "-c", launcher], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "MAVLINK20": "1"}, check=True).stdout
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    kinds = {r["meta"]["type"] for r in rows}
    assert kinds == {"VORCAL_LASER_RANGE", "VORCAL_VOR_RADIAL"}
    lasers = [r["data"] for r in rows if r["meta"]["type"] == "VORCAL_LASER_RANGE"]
    assert len(lasers) >= 20 and all(9_000 < r["range_m"] < 11_500 for r in lasers)


def test_mcap_recording_read_back_by_mcap_reader(live_run):
    _, d = live_run
    with open(d / "sortie.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert "/mavlink/ATTITUDE" in topics and "/mavlink/VORCAL_VOR_RADIAL" in topics
        assert "/vorcal/filter/20/status" in topics and "/vorcal/profile/20" in topics
        assert all(c.message_encoding == "json" for c in topics.values())
        assert all(summary.schemas[c.schema_id].encoding == "jsonschema" for c in topics.values())
        assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        counts = summary.statistics.channel_message_counts
        by_topic = {c.topic: counts.get(cid, 0) for cid, c in summary.channels.items()}
        n = sum(1 for _ in reader.iter_messages(topics=["/mavlink/VORCAL_LASER_RANGE"]))
        assert n == by_topic["/mavlink/VORCAL_LASER_RANGE"] >= 20
        assert summary.statistics.message_count == sum(counts.values())


def test_process_gives_the_same_profile_from_tlog_and_mcap(live_run, tmp_path):
    _, d = live_run
    docs = []
    for name in ("sortie.tlog", "sortie.mcap"):
        r = vorcal("process", str(d / name), "--out", str(tmp_path / name), "--json", *SORTIE)
        assert r.returncode == 0, r.stderr
        docs.append(json.loads(r.stdout))
    for f in ("20", "12", "10"):
        a, b = (doc["filters"][f] for doc in docs)
        assert a["profile"] == b["profile"] and a["profile_smoothed"] == b["profile_smoothed"]
        assert a["bins_filled"] == 36
    for ext in ("json", "md"):
        assert (tmp_path / "sortie.tlog" / f"report.{ext}" if ext == "json" else tmp_path / "sortie.tlog" /
                "summary.md").exists()
    assert (tmp_path / "sortie.tlog" / "profile_20.png").stat().st_size > 10_000


def test_independent_peer_mavproxy_forwards_the_simulator_to_the_gateway(tmp_path):
    mavproxy = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
    if not Path(mavproxy).exists():
        pytest.skip("MAVProxy is a test-only peer (GPLv3), installed with --no-deps by the test command")
    p_in, p_out = free_udp_port(), free_udp_port()
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    proxy = subprocess.Popen([sys.executable, mavproxy, f"--master=udpin:127.0.0.1:{p_in}",
                              f"--out=udpout:127.0.0.1:{p_out}", f"--out=udpout:127.0.0.1:{probe.getsockname()[1]}",
                              "--daemon", "--nowait", "--default-modules=", f"--state-basedir={tmp_path}"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
                             env={**os.environ, "MAVLINK20": "1"}, cwd=tmp_path)
    try:
        wait_until_forwarding(proxy, p_in, probe)
        gw = Gateway(SCENARIO, f"udpin:127.0.0.1:{p_out}", truth_profile=lambda b: station_error_deg(b, SCENARIO))
        gw.start()
        finish(gw, start_sim(f"udpout:127.0.0.1:{p_in}", "25"))
    finally:
        proxy.terminate()
        try:
            proxy.wait(10)
        except subprocess.TimeoutExpired:
            proxy.kill()
        probe.close()
    # A Python peer forwarding at 25x real time on a busy machine drops packets (at load 8 only 11
    # shots reached the filter and a bin stayed empty): what matters is that the sortie came through
    # it, shots were used, and what was filled is right.
    frac, filled = bins_within_3_sigma(gw)
    assert filled >= 30 and frac >= 0.95
    assert gw.pipeline.tracks["20"].status.updates >= 5 and gw.pipeline.tracks["20"].filt.confirmed[0]


def test_forward_publishes_our_outputs_to_a_ground_station(tmp_path):
    """--forward: a plain pymavlink receiver with our dialect sees filter status and profile."""
    dialect.load()
    from pymavlink import mavutil

    p_in, p_gcs = free_udp_port(), free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_gcs}", dialect="vorcal")
    gw = Gateway(SCENARIO, f"udpin:127.0.0.1:{p_in}", forward=f"udpout:127.0.0.1:{p_gcs}")
    gw.start()
    sim = start_sim(f"udpout:127.0.0.1:{p_in}", "100", "--duration", "200")
    seen: dict[str, int] = {}
    t_end = time.monotonic() + 180  # bounds a failure only: the loop ends when everything has arrived
    while time.monotonic() < t_end and not (seen.get("VORCAL_FILTER_STATUS", 0) >= 3
                                            and seen.get("VORCAL_PROFILE_POINT", 0) > 100):
        m = gcs.recv_match(blocking=True, timeout=0.5)
        if m is not None:
            seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
    gw.stop()
    sim.wait(timeout=120)
    assert seen.get("VORCAL_FILTER_STATUS", 0) >= 3 and seen.get("VORCAL_PROFILE_POINT", 0) > 100
    assert seen.get("ATTITUDE", 0) > 100  # the aircraft's own traffic is forwarded too


def test_bad_inputs_are_one_line_errors_with_exit_2(tmp_path):
    bad = tmp_path / "bad.tlog"
    bad.write_bytes(b"\x00" * 100)
    out = str(tmp_path / "out")
    cases = [
        ["process", str(tmp_path / "missing.tlog"), "--out", out],
        ["process", str(bad), "--out", out],
        ["process", str(tmp_path / "notes.txt"), "--out", out],
        ["live", "--connect", "udpin:127.0.0.1:notaport"],
        ["sim", "--out", str(tmp_path / "x.tlog"), "--rate", "fast"],
        ["sim", "--out", str(tmp_path / "x.tlog"), "--faults", "loss=2"],
        ["covariance", "--set", "orbit.radius_m=-5", "--out", out],
    ]
    (tmp_path / "notes.txt").write_text("not a log")
    for args in cases:
        r = vorcal(*args)
        assert r.returncode == 2, (args, r.stderr)
        errors = [line for line in r.stderr.splitlines() if ": error: " in line]
        assert "Traceback" not in r.stderr and len(errors) == 1, (args, r.stderr)


def test_logs_module_reads_the_recordings_we_write(live_run):
    _, d = live_run
    mod = dialect.load()
    t = [r for r in logs.open_log(d / "sortie.tlog")]
    m = [r for r in logs.open_log(d / "sortie.mcap")]
    assert len(t) == len(m) > 10_000
    assert [r.raw for r in t[:500]] == [r.raw for r in m[:500]]
    assert mod.MAVLink(None).decode(bytearray(t[0].raw)) is not None


def test_warm_up_leaves_the_pipeline_as_it_was():
    """The throwaway shots at a live gateway's start run on copies: every filter's state,
    statistics and integrity window stay those of a fresh pipeline."""
    import copy

    from vorcal_link.gateway import warm_up
    from vorcal_link.pipeline import Pipeline

    pipe = Pipeline(config.load(None))
    before = copy.deepcopy({name: tr.filt for name, tr in pipe.tracks.items()})
    warm_up(pipe)
    for name, tr in pipe.tracks.items():
        f, f0 = tr.filt, before[name]
        np.testing.assert_array_equal(f.x, f0.x)
        np.testing.assert_array_equal(f.P, f0.P)
        assert f.stats.updates == 0 and f.revision == 0 and (f.fix == f0.fix).all()
        assert f.window.statistic()[2][0] == 0  # no shots in its integrity window


def test_a_live_feed_ends_after_each_shot_message():
    """A socket's batch is fed in parts that end after a laser or angles message (so a shot's
    status is published before the rest of the batch is processed), none longer than the chunk;
    a log's is fed in whole chunks. Nothing is lost or reordered."""
    from vorcal_link.gateway import SHOT_MESSAGES, _feeds

    class M:
        def __init__(self, kind: str, i: int) -> None:
            self.kind, self.i = kind, i

        def get_type(self) -> str:
            return self.kind

    kinds = ["ATTITUDE", "VORCAL_LASER_RANGE", "VORCAL_LOS_ANGLES", "ATTITUDE", "ATTITUDE", "ATTITUDE",
             "VORCAL_LOS_ANGLES"] + ["ATTITUDE"] * 5
    held = [(0.0, M(k, i)) for i, k in enumerate(kinds)]
    live = [[m.i for m in part] for part in _feeds(held, 3, cut_after=SHOT_MESSAGES)]
    assert live == [[0, 1], [2], [3, 4, 5], [6], [7, 8, 9], [10, 11]]
    logged = [[m.i for m in part] for part in _feeds(held, 5)]
    assert logged == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9], [10, 11]]
