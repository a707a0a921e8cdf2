"""Reliability end to end: signing, hostile traffic, link faults and reconnects, sensor faults,
damaged files and killed recorders, each over real sockets, real files and real processes.

The numbers these tests check are the ones docs/RELIABILITY.md reports; scripts/
reliability_table.py reruns the experiments at a larger size.
"""

from __future__ import annotations

import json
import random
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from sim.station import station_error_deg
from vorcal_link import config, dialect, link, logs
from vorcal_link.estimator import ErrorStateFilter
from vorcal_link.gateway import Gateway, save_report
from vorcal_link.pipeline import PIPELINE_HANDLERS, Pipeline

MOD = dialect.load()
CIRCUITS = 1.1
SORTIE = ["--set", f"orbit.circuits={CIRCUITS}"]
SCENARIO = config.load(overrides={"orbit.circuits": CIRCUITS})
PASSPHRASE = "correct-horse-battery-staple"
KEY = link.hashlib.sha256(PASSPHRASE.encode()).digest()


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "vorcal_link.cli", *args]


def vorcal(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(cli(*args), capture_output=True, text=True, timeout=timeout)


def start_sim(url: str, *extra: str, rate: str = "100", sortie: list[str] = SORTIE) -> subprocess.Popen:
    return subprocess.Popen(cli("sim", "--out", url, "--rate", rate, *sortie, *extra),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def gateway(url: str, s=SCENARIO, **kw) -> Gateway:
    gw = Gateway(s, url, truth_profile=lambda b: station_error_deg(b, s), **kw)
    gw.start()
    return gw


def drain(gw: Gateway, sim: subprocess.Popen, timeout: float = 120) -> None:
    """Wait for the simulator to end and the gateway to go quiet (it has processed all)."""
    sim.wait(timeout=timeout)
    gw.wait_idle()
    assert sim.returncode == 0, sim.stderr.read().decode()


def within_3_sigma(p: Pipeline, name: str = "20") -> tuple[float, int]:
    """Fraction of filled bins whose error against the true station profile is inside 3 sigma."""
    res = p.tracks[name].truth_residual.table()
    ok = res["count"] > 0
    return float(np.mean(np.abs(res["error_deg"][ok]) <= 3 * res["sigma_deg"][ok])), int(ok.sum())


def wait_listening(port: int, timeout: float = 20.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return
        except OSError:
            time.sleep(0.05)
    raise AssertionError(f"nothing listens on {port}")


def wait_for(cond, timeout: float = 30.0, step: float = 0.05) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(step)


def tlog_messages(path: Path, names: tuple[str, ...] | None = None) -> list:
    dec = MOD.MAVLink(None)
    out = []
    for r in logs.open_log(path):
        m = dec.decode(bytearray(r.raw))
        if names is None or m.get_type() in names:
            out.append((r, m))
    return out


def _fuzz():
    """bench/fuzz.py, for its frame surgery (a script, not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("vorcal_bench_fuzz", Path(__file__).parents[1] / "bench" / "fuzz.py")
    mod = sys.modules.get(spec.name)
    if mod is None:
        mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mod
        spec.loader.exec_module(mod)
    return mod


def contains_key(blob: bytes) -> list[str]:
    """Which forms of the signing key occur in ``blob``."""
    forms = {"raw key": KEY, "hex": KEY.hex().encode(), "HEX": KEY.hex().upper().encode(),
             "passphrase": PASSPHRASE.encode()}
    return [name for name, b in forms.items() if b in blob]


@pytest.fixture(scope="module")
def key_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("key") / "signing.key"
    p.write_text(PASSPHRASE + "\n")
    return p


# ---------------------------------------------------------------------------------------------
# 1. signing
# ---------------------------------------------------------------------------------------------


SIGNED_SORTIE = ["--set", "orbit.circuits=0.6"]


def test_signed_sortie_rejects_unsigned_forged_and_replayed_packets(tmp_path, key_file):
    """Signed sim -> gateway with the key; an unsigned injector and a forger share the port,
    and genuine packets are replayed. Only the sim's signed packets reach the filters; every
    refusal is counted by reason; the key is in none of the outputs."""
    port = free_port()
    gw = gateway(f"udpin:127.0.0.1:{port}", signing=link.SigningConfig(link.load_signing_key(key_file)),
                 record=tmp_path / "s.mcap", tlog=tmp_path / "s.tlog")
    points: list[dict] = []
    gw.on_event = lambda ev: points.append(ev) if ev["type"] == "profile_point" else None
    # 40x: a gateway on two busy cores keeps up, so no datagram is dropped before it is counted
    sim = start_sim(f"udpout:127.0.0.1:{port}", "--signing-key", str(key_file), sortie=SIGNED_SORTIE, rate="40")
    unsigned = link.open_mavlink(f"udpout:127.0.0.1:{port}", source_system=99)
    forger = link.open_mavlink(f"udpout:127.0.0.1:{port}", source_system=98,
                               signing=link.SigningConfig(bytes(range(32))))
    n_unsigned = n_forged = 0
    try:
        wait_for(lambda: gw.snapshot().messages > 2000)
        for k in range(40):  # plausible measurements, 123 us off the sim's 0.2 s VOR grid
            t_us = 1_200_000_000 + 100_000_000 + k * 1_000_000 + 123
            for tx in (unsigned, forger):
                link.send(tx, tx.mav.vorcal_vor_radial_encode(t_us, 77.7, b"KJE", 112300, -70.0, 1))
                link.send(tx, tx.mav.vorcal_laser_range_encode(t_us, 10_050.0, 0.9, 1))
            n_unsigned += 2
            n_forged += 2
            time.sleep(0.02)
        drain(gw, sim)
        # replay genuine signed packets the gateway has already accepted
        recorded = [r.raw for r in logs.open_log(tmp_path / "s.tlog")][-500::25]
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for frame in recorded:
            raw.sendto(frame, ("127.0.0.1", port))
        raw.close()
        wait_for(lambda: gw.snapshot().link.rejects.get("replay", 0) >= len(recorded))
        snap = gw.snapshot()
    finally:
        unsigned.close()
        forger.close()
        gw.stop()
    assert snap.error is None
    assert snap.link.rejects == {"unsigned": n_unsigned, "bad_signature": n_forged, "replay": len(recorded)}
    assert snap.link.signing == "on"
    # what reached the pipeline is the sim's signed stream, and only that
    acc = tlog_messages(tmp_path / "s.tlog")
    assert all(r.raw[2] & 1 and m.get_srcSystem() == 1 for r, m in acc)
    lasers = [m for _, m in acc if m.get_type() == "VORCAL_LASER_RANGE"]
    assert gw.pipeline.tracks["20"].filt.stats.updates == len(lasers) >= 10
    assert points and all(abs(p["t"] * 5 - round(p["t"] * 5)) < 1e-5 for p in points)  # none injected
    frac, filled = within_3_sigma(gw.pipeline)
    # 0.6 circuits is 21.6 bins of 10 deg; bins start once the second shot (30 s, about 20 deg
    # in) has confirmed the first fix
    assert filled >= 16 and frac >= 0.95
    # the key appears in no output: recordings (decompressed too), report, notices
    report = save_report(gw, tmp_path / "report")
    blobs = [(tmp_path / "s.tlog").read_bytes(), (tmp_path / "s.mcap").read_bytes(),
             json.dumps([obj for _, _, obj in logs.iter_mcap_json(tmp_path / "s.mcap")]).encode(),
             repr(snap).encode(), repr(gw.signing).encode()]
    blobs += [p.read_bytes() for p in report.parent.iterdir()]
    found = [(i, contains_key(b)) for i, b in enumerate(blobs) if contains_key(b)]
    assert not found


def test_cli_sim_live_and_forward_sign_with_the_same_key(tmp_path, key_file):
    """`vorcal sim --signing-key` -> `vorcal live --signing-key --forward`: the ground station
    (pymavlink with the key) gets our outputs signed; nothing the commands print or record
    holds the key."""
    p_in, p_gcs = free_port(), free_port()
    gcs = link.open_mavlink(f"udpin:127.0.0.1:{p_gcs}", signing=link.SigningConfig(KEY, sign_outgoing=False))
    rx = link.MavlinkReceiver(gcs)
    live = subprocess.Popen(cli("live", "--connect", f"udpin:127.0.0.1:{p_in}", "--signing-key", str(key_file),
                                "--forward", f"udpout:127.0.0.1:{p_gcs}", "--json", "--status-every", "1",
                                "--record", str(tmp_path / "l.mcap"), "--tlog", str(tmp_path / "l.tlog"),
                                "--set", "orbit.circuits=0.3"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        time.sleep(2.0)
        sim = start_sim(f"udpout:127.0.0.1:{p_in}", "--signing-key", str(key_file),
                        sortie=["--set", "orbit.circuits=0.3"])
        seen: Counter = Counter()
        end = time.monotonic() + 180  # bounds a failure only: the loop ends when everything has arrived
        while time.monotonic() < end and (sim.poll() is None or not (
                seen["VORCAL_FILTER_STATUS"] >= 3 and seen["VORCAL_PROFILE_POINT"] > 50 and seen["ATTITUDE"] > 100)):
            for _, m in rx.poll(0.2):
                seen[m.get_type()] += 1
                assert m._signed
        assert sim.wait(30) == 0
        for _, m in rx.poll(1.0):
            seen[m.get_type()] += 1
    finally:
        live.send_signal(signal.SIGINT)
        out, err = live.communicate(timeout=30)
        gcs.close()
    assert live.returncode == 0, err.decode()
    assert seen["VORCAL_FILTER_STATUS"] >= 3 and seen["VORCAL_PROFILE_POINT"] > 50 and seen["ATTITUDE"] > 100
    assert rx.stats().rejects == {}  # everything forwarded was correctly signed
    for blob in (out, err, (tmp_path / "l.mcap").read_bytes(), (tmp_path / "l.tlog").read_bytes()):
        assert not contains_key(blob)
    assert any(json.loads(line)["type"] == "profile_point" for line in out.splitlines())


@pytest.mark.parametrize("allow", [False, True])
def test_gateway_honours_allow_unsigned_heartbeat(allow):
    port = free_port()
    gw = gateway(f"udpin:127.0.0.1:{port}", signing=link.SigningConfig(KEY, allow_unsigned_heartbeat=allow))
    tx = link.open_mavlink(f"udpout:127.0.0.1:{port}", source_system=50)
    try:
        wait_for(lambda: gw.snapshot().link is not None)
        for k in range(3):
            link.send(tx, tx.mav.heartbeat_encode(1, 8, 0, 0, 4))
            link.send(tx, tx.mav.attitude_encode(1000 + k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        wait_for(lambda: sum(gw.snapshot().link.rejects.values()) + gw.snapshot().link.accepted >= 6)
        st = gw.snapshot().link
    finally:
        tx.close()
        gw.stop()
    assert st.rejects == {"unsigned": 3 if allow else 6}
    assert st.counts.get("HEARTBEAT", 0) == (3 if allow else 0) and "ATTITUDE" not in st.counts
    assert st.signing == ("on+unsigned-heartbeat" if allow else "on")


# ---------------------------------------------------------------------------------------------
# 2. hostile input during a live sortie
# ---------------------------------------------------------------------------------------------


def _hostile_frames(k: int) -> dict[str, list[bytes]]:
    """k packets of each kind of damage, from system 99, keyed by the reject reason expected."""
    mavs = {c: MOD.MAVLink(None, srcSystem=99, srcComponent=c) for c in (1, 2, 3, 4)}
    rng = random.Random(7)

    def pack(msg, comp: int = 1) -> bytes:  # one component per time stream, so they do not mix
        mav = mavs[comp]
        data = bytes(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
        return data

    good = pack(MOD.MAVLink_vorcal_laser_range_message(1, 10_000.0, 0.9, 1))
    out: dict[str, list[bytes]] = {r: [] for r in ("bad_crc_or_frame", "bad_length", "unknown_id", "non_finite",
                                                   "out_of_range", "time_backwards", "time_jump", "duplicate")}
    t0 = 5_000_000
    out["time_backwards"].append(pack(MOD.MAVLink_system_time_message(0, t0), 2))  # accepted: the reference
    out["time_jump"].append(pack(MOD.MAVLink_system_time_message(0, t0), 3))
    for i in range(k):
        bad = bytearray(good)
        bad[-1] ^= 0xFF
        out["bad_crc_or_frame"] += [bytes(bad), bytes(rng.randrange(0, 0xFD) for _ in range(40))]
        out["bad_length"].append(good[: rng.randrange(11, len(good) - 1)])  # truncated frame
        payload = good[10:-2]
        out["bad_length"].append(_fuzz().reframe(good, payload + bytes([1 + i, 2])))  # too long, valid CRC
        out["bad_length"].append(_fuzz().reframe(good, payload[:8]))  # cut, not truncated, valid CRC
        unk = bytearray(good)
        unk[7:10] = (60_000 + i).to_bytes(3, "little")
        out["unknown_id"].append(bytes(unk))
        out["non_finite"].append(pack(MOD.MAVLink_vorcal_laser_range_message(10 + i, float("nan"), 0.9, 1)))
        out["non_finite"].append(pack(MOD.MAVLink_attitude_message(10 + i, 0.0, float("inf"), 0.0, 0, 0, 0)))
        out["out_of_range"].append(pack(MOD.MAVLink_vorcal_los_angles_message(10 + i, 0.0, 3.0, 1)))
        out["out_of_range"].append(pack(MOD.MAVLink_global_position_int_message(10 + i, 950_000_000, 0, 0, 0, 0, 0,
                                                                                0, 0)))
        out["time_backwards"].append(pack(MOD.MAVLink_system_time_message(0, t0 - 1000 * (i + 1)), 2))
        # each jump more than 600 s past the previous one, so no jump confirms another
        out["time_jump"].append(pack(MOD.MAVLink_system_time_message(0, t0 + 10**9 + i * 700_000), 3))
    dup = pack(MOD.MAVLink_system_time_message(0, t0), 4)
    out["duplicate"] = [dup] * (k + 1)  # the first one is accepted
    return out


# ---------------------------------------------------------------------------------------------
# 3. link faults and reconnects
# ---------------------------------------------------------------------------------------------


FAULTS = "loss=0.2,dup=0.01,reorder=0.05,delay=0.05:0.02"


# the injected time frames come from system 99: the source policy refuses them before their time
SEEN_AS = {"time_backwards": "other_source", "time_jump": "other_source", "duplicate": "other_source"}


def send_until_refused(gw: Gateway, sock: socket.socket, port: int, chunk: list[tuple[str, bytes]]) -> None:
    """Send hostile frames and wait until the gateway has refused each for its reason. On a busy
    machine the kernel drops datagrams when the socket buffer is full, before the gateway sees them:
    a frame of a reason still missing after a while is sent again (the count asked is "at least")."""
    base = Counter(gw.snapshot().link.rejects)
    need = Counter(SEEN_AS.get(r, r) for r, _ in chunk)
    end = time.monotonic() + 120
    while True:
        got = Counter(gw.snapshot().link.rejects) - base
        missing = {r for r, n in need.items() if got[r] < n}
        if not missing:
            return
        assert time.monotonic() < end, f"never refused: {sorted(missing)}"
        for r, f in chunk:
            if SEEN_AS.get(r, r) in missing:
                sock.sendto(f, ("127.0.0.1", port))
        wait = time.monotonic() + 3.0
        while time.monotonic() < wait and any(
                (Counter(gw.snapshot().link.rejects) - base)[r] < need[r] for r in missing):
            time.sleep(0.05)


def test_lossy_link_and_hostile_traffic(sensor_runs):
    """The sim over a bad link (20 % loss, duplicates, reordering, jitter) while an injector
    sends every kind of damaged packet: the gateway keeps going, counts each by reason, reports
    the loss, and still fills the profile within 3 sigma, with a sigma no smaller than the same
    sortie's (same seed) over a perfect link."""
    port = free_port()
    gw = gateway(f"udpin:127.0.0.1:{port}")
    # 40x real time: a gateway sharing two busy cores keeps up, so the loss measured is the link's
    sim = start_sim(f"udpout:127.0.0.1:{port}", "--faults", FAULTS, rate="40")
    frames = _hostile_frames(25)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        wait_for(lambda: gw.snapshot().messages > 2000)
        refs = [fs.pop(0) for r, fs in frames.items() if r in ("time_backwards", "time_jump", "duplicate")]
        for f in refs:
            sock.sendto(f, ("127.0.0.1", port))
        time.sleep(0.1)
        mixed = [(r, f) for r, fs in frames.items() for f in fs]
        random.Random(3).shuffle(mixed)
        for k in range(0, len(mixed), 10):
            # ten at a time, the next ten once the gateway has refused each of these for its reason
            send_until_refused(gw, sock, port, mixed[k:k + 10])
        drain(gw, sim)
        snap = gw.snapshot()
    finally:
        sock.close()
        gw.stop()
    assert snap.error is None
    # (test_link.py covers the time reasons themselves)
    expected = Counter(SEEN_AS.get(r, r) for r, _ in mixed)
    for reason, n in expected.items():
        assert snap.link.rejects.get(reason, 0) >= n, (reason, snap.link.rejects)
    assert set(snap.link.rejects) <= set(link.REJECT_REASONS)
    assert 0.15 <= snap.link.loss_by_source[(1, 1)] <= 0.25, snap.link.loss_by_source
    assert snap.link.sender_restarts == 0  # late packets are not taken for a rebooted sender
    frac, filled = within_3_sigma(gw.pipeline)
    assert filled == 36 and frac >= 0.95
    assert not any(n["level"] == "error" for n in snap.notices)
    clean = sensor_runs["clean"][0].pipeline.profile_tables()["20"]
    lossy = gw.pipeline.profile_tables()["20"]
    ratio = lossy["sigma_deg"] / clean["sigma_deg"]
    # bins 0-3 (0-40 deg) are flown twice on 1.1 circuits and mix two passes; every bin flown
    # once has a sigma at least as large as with a perfect link
    assert np.all(ratio[4:] >= 0.995), np.round(ratio, 3)
    assert np.mean(ratio) > 1.0
    assert lossy["count"].sum() < 0.9 * clean["count"].sum()


RESTART_SORTIE = ["--set", "orbit.circuits=0.4", "--set", "sensors.measurement_interval_s=10"]


@pytest.mark.parametrize("kind", ["tcp", "udp"])
def test_gateway_reconnects_after_the_endpoint_restarts(kind):
    """The sim is killed mid-sortie and started again; the gateway takes it back (TCP: the
    gateway is the client and reconnects; UDP: it listens and the new sender just arrives)."""
    port = free_port(socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM)
    sim_url, gw_url = ((f"tcpin:127.0.0.1:{port}", f"tcp:127.0.0.1:{port}") if kind == "tcp"
                       else (f"udpout:127.0.0.1:{port}", f"udpin:127.0.0.1:{port}"))
    sim = start_sim(sim_url, sortie=RESTART_SORTIE)
    if kind == "tcp":
        wait_listening(port)
    gw = gateway(gw_url)
    try:
        wait_for(lambda: gw.snapshot().messages > 8_000)
        sim.kill()
        sim.wait()
        time.sleep(1.5)
        before = gw.snapshot()
        updates_before = gw.pipeline.tracks["20"].filt.stats.updates
        if kind == "tcp":
            assert not before.link.connected
        # the restarted sim at 20x: over TCP it sends into the void until the gateway reconnects
        # (within a second or two), and at 100x that can take it past the old clock first, when
        # nothing is late and the restart is not seen; at 20x it is still 100 s of sortie behind
        sim = start_sim(sim_url, sortie=RESTART_SORTIE, rate="20")
        drain(gw, sim)
        after = gw.snapshot()
    finally:
        sim.kill()
        gw.stop()
    assert after.error is None
    # the new sim's packets were taken (how many depends on how soon a busy machine reconnects)
    assert after.link.accepted > before.link.accepted + 2_000
    # the new sim's clock starts again: re-based after a second of agreeing streams, or caught up
    # with the old clock first, its packets until then refused as late
    assert after.link.sender_restarts >= 1 or after.link.rejects.get("time_backwards", 0) > 1000
    assert gw.pipeline.tracks["20"].filt.stats.updates > updates_before + 5
    if kind == "tcp":
        assert after.link.reconnects >= 1


# ---------------------------------------------------------------------------------------------
# 4. sensor faults (sim -> tlog -> gateway, the same code as live)
# ---------------------------------------------------------------------------------------------

SENSOR_CASES = {
    "clean": [],
    "outliers": ["faults.outlier_fraction=0.2", "faults.outlier_short_m=300"],
    "outage": ["faults.outage_from_deg=90", "faults.outage_to_deg=180", "faults.outage_circuit=0"],
    # seed 4 draws an outlier on the very first laser shot (and another on the sixth)
    "outlier_first": ["faults.outlier_fraction=0.2", "faults.outlier_short_m=300", "--seed", "4"],
}


@pytest.fixture(scope="module")
def sensor_runs(tmp_path_factory) -> dict[str, tuple[Gateway, list[dict], Path]]:
    d = tmp_path_factory.mktemp("sensors")
    procs = {}
    for name, sets in SENSOR_CASES.items():
        args = [a for kv in sets if "=" in kv for a in ("--set", kv)] + [a for a in sets if "=" not in a]
        procs[name] = subprocess.Popen(cli("sim", "--out", str(d / f"{name}.tlog"), "--rate", "max", *SORTIE, *args),
                                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    out = {}
    for p in procs.values():
        assert p.wait(120) == 0, p.stderr.read().decode()
    runs = dict(SENSOR_CASES, divergence=[])
    for name, _ in runs.items():
        src = "clean" if name == "divergence" else name
        # divergence: the gateway believes the range-finder 10 times better than it is
        s = (config.load(overrides={"orbit.circuits": CIRCUITS, "sensors.range_sigma_m": 0.5})
             if name == "divergence" else SCENARIO)
        events: list[dict] = []
        gw = Gateway(s, str(d / f"{src}.tlog"), truth_profile=lambda b, s=s: station_error_deg(b, s),
                     on_event=events.append)
        gw.run()
        out[name] = (gw, events, d / f"{src}.tlog")
    return out


def test_outliers_are_gated_reported_and_kept_out_of_the_solution(sensor_runs):
    gw, events, path = sensor_runs["outliers"]
    lasers = [m for _, m in tlog_messages(path, ("VORCAL_LASER_RANGE",))]
    outliers = {m.time_usec / 1e6 for m in lasers if abs(m.strength - 0.3) < 1e-6}  # the sim marks them
    assert len(outliers) >= 2
    for name, tr in gw.pipeline.tracks.items():
        assert tr.filt.stats.gated[0] == len(outliers), name  # range gated exactly at the outliers
        assert tr.filt.stats.gated[1:].sum() == 0
        warned = {round(e["t"], 3) for e in events if e["type"] == "notice" and e["level"] == "warning"
                  and e["text"].startswith(f"{name}-state filter gated an outlier (range)")}
        assert warned == {round(t, 3) for t in outliers}, name
        frac, filled = within_3_sigma(gw.pipeline, name)
        assert filled == 36 and frac >= 0.95
    # with the outliers gated, the profile is the clean sortie's (same seed, same noise)
    clean = sensor_runs["clean"][0].pipeline.profile_tables()["20"]
    dirty = gw.pipeline.profile_tables()["20"]
    assert np.nanmax(np.abs(dirty["error_deg"] - clean["error_deg"]) / clean["sigma_deg"]) < 0.5


def test_an_outlier_on_the_first_shot_is_kept_out_too(sensor_runs):
    gw, events, path = sensor_runs["outlier_first"]
    lasers = [m for _, m in tlog_messages(path, ("VORCAL_LASER_RANGE",))]
    assert abs(lasers[0].strength - 0.3) < 1e-6  # the scenario: the first shot is an outlier
    t_first = lasers[0].time_usec / 1e6
    for name, tr in gw.pipeline.tracks.items():
        # the second shot contradicts the fix made from the first: reported, and fixed anew
        excluded = [e for e in events if e["type"] == "notice" and e["level"] == "warning"
                    and e["text"].startswith(f"{name}-state filter: the next shot contradicted the position fix")]
        assert len(excluded) == 1 and excluded[0]["t"] > t_first, name
        assert tr.filt.fixes_rejected[0] == 1 and tr.filt.reacquired[0] == 0 and tr.filt.confirmed[0], name
        # nothing was binned before the new fix was confirmed
        points = [e for e in events if e["type"] == "profile_point" and e["filter"] == name]
        early = [p for p in points if p["t"] <= excluded[0]["t"]]
        assert early and not any(p["binned"] for p in early)
        assert all(p["validity"] == "reacquiring" for p in early)
        frac, filled = within_3_sigma(gw.pipeline, name)
        assert filled == 36 and frac >= 0.95, name


def test_outage_is_bridged_and_accuracy_recovers(sensor_runs):
    gw, events, _ = sensor_runs["outage"]
    clean_gw = sensor_runs["clean"][0]
    notes = [e for e in events if e["type"] == "notice"]
    assert any("outage" in e["text"] and e["level"] == "warning" for e in notes)
    back = [e["t"] for e in notes if "back after an outage" in e["text"]]
    assert len(back) == 1
    pts = [e for e in events if e["type"] == "profile_point" and e["filter"] == "20"]
    sig = np.array([p["sigma_deg"] for p in pts])
    b = np.array([p["bearing_deg"] for p in pts])
    t = np.array([p["t"] for p in pts])
    before = sig[(b > 70) & (b < 88) & (t < back[0])]
    during = sig[(b > 120) & (b < 178) & (t < back[0])]
    assert during.max() > 1.3 * before.mean()  # sigma grows while no laser shot arrives
    assert sig[t > back[0] + 60].max() < during.max()  # and falls once they are back
    frac, filled = within_3_sigma(gw.pipeline)
    assert filled == 36 and frac >= 0.95
    st, st_clean = gw.pipeline.tracks["20"].status, clean_gw.pipeline.tracks["20"].status
    assert st.updates < st_clean.updates and st.sigma_cal_deg < 1.2 * st_clean.sigma_cal_deg


def test_divergence_raises_a_visible_error(sensor_runs):
    """A filter told the range-finder is ten times better than it is: an error notice, and its
    status says diverged at most shots from then on. It shows in the window's joint NIS (far past
    its chi-square bound, 2.0 per dof at 30 dof) or, where the gate keeps the shots out, in how
    many of them it gates; which one fires shot by shot depends on which shots the gate takes."""
    _, events, _ = sensor_runs["divergence"]
    errors = [e for e in events if e["type"] == "notice" and e["level"] == "error"
              and "20-state filter looks divergent" in e["text"]]
    assert errors
    after = [e for e in events if e["type"] == "filter_status" and e["filter"] == "20" and e["t"] >= errors[0]["t"]]
    assert sum(e["diverged"] for e in after) >= 0.7 * len(after)
    assert max(e["nis"] for e in after) > 2.5
    _, clean_events, _ = sensor_runs["clean"]
    assert not any(e["diverged"] for e in clean_events if e["type"] == "filter_status")


# ---------------------------------------------------------------------------------------------
# 5. damaged files, killed recorders
# ---------------------------------------------------------------------------------------------

SHORT = ["--set", "orbit.circuits=0.3"]


@pytest.fixture(scope="module")
def short_logs(tmp_path_factory) -> dict[str, Path]:
    """A short sortie as a tlog, and the same packets as an MCAP with a chunk every 2000."""
    d = tmp_path_factory.mktemp("files")
    r = vorcal("sim", "--out", str(d / "s.tlog"), "--rate", "max", *SHORT)
    assert r.returncode == 0, r.stderr
    dec = MOD.MAVLink(None)
    with logs.McapRecorder(d / "s.mcap") as rec:
        for i, r in enumerate(logs.open_log(d / "s.tlog")):
            rec.write_mavlink(dec.decode(bytearray(r.raw)), r.t_unix_s)
            if i % 2000 == 1999:
                rec.flush()
    return {"tlog": d / "s.tlog", "mcap": d / "s.mcap"}


PIPELINE_TYPES = tuple(PIPELINE_HANDLERS)  # what `vorcal process` decodes and counts
PIPELINE_IDS = {mid for mid, c in MOD.mavlink_map.items() if c.msgname in PIPELINE_TYPES}


def _process(path: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    return _process_many([(path, out, extra)])[0]


def _process_many(jobs: list[tuple[Path, Path, tuple[str, ...]]]) -> list[subprocess.CompletedProcess]:
    """`vorcal process --json` on several files at once (each run is mostly start-up time)."""
    procs = [subprocess.Popen(cli("process", str(p), "--out", str(o), "--json", *SHORT, *extra),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for p, o, extra in jobs]
    out = []
    for pr in procs:
        so, se = pr.communicate(timeout=120)
        out.append(subprocess.CompletedProcess(pr.args, pr.returncode, so, se))
    return out


def _one_line_error(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    errors = [line for line in r.stderr.splitlines() if ": error: " in line]
    assert len(errors) == 1, r.stderr
    return errors[0]


def test_cut_and_corrupt_tlog_one_line_error_and_salvage(short_logs, tmp_path):
    data = short_logs["tlog"].read_bytes()
    recs = list(logs.iter_tlog(short_logs["tlog"]))
    half = recs[len(recs) // 2]
    (tmp_path / "cut.tlog").write_bytes(data[: half.offset + 11])  # inside a record
    victim = next(r for r in recs[len(recs) // 3:] if r.msgid == MOD.MAVLINK_MSG_ID_ATTITUDE)
    bad = bytearray(data)
    bad[victim.offset + 8 + 14] ^= 0x5A  # a payload byte: the CRC no longer matches
    (tmp_path / "bad.tlog").write_bytes(bad)
    cut_err, cut_ok, bad_err, bad_ok = _process_many([
        (tmp_path / "cut.tlog", tmp_path / "o1", ()), (tmp_path / "cut.tlog", tmp_path / "o2", ("--salvage",)),
        (tmp_path / "bad.tlog", tmp_path / "o3", ()), (tmp_path / "bad.tlog", tmp_path / "o4", ("--salvage",))])
    assert f"offset {half.offset}" in _one_line_error(cut_err)
    doc = json.loads(cut_ok.stdout)
    assert doc["messages"] == sum(1 for r in recs[: len(recs) // 2] if r.msgid in PIPELINE_IDS)
    assert not doc["rejects"]
    line = _one_line_error(bad_err)
    assert f"offset {victim.offset}" in line and "CRC" in line
    doc = json.loads(bad_ok.stdout)
    assert doc["messages"] == sum(1 for r in recs if r.msgid in PIPELINE_IDS) - 1


def _complete_chunk_messages(data: bytes) -> int:
    """Pipeline messages in the complete chunks of a (cut) MCAP, by the mcap library alone."""
    import io

    n, topics = 0, {}
    try:
        for rec in StreamReader(io.BytesIO(data), emit_chunks=True).records:
            if isinstance(rec, Chunk):
                for r in breakup_chunk(rec):
                    if isinstance(r, Message):
                        n += topics.get(r.channel_id, False)
                    elif hasattr(r, "topic"):
                        topics[r.id] = r.topic.removeprefix("/mavlink/") in PIPELINE_TYPES
    except Exception:  # the cut
        pass
    return n


def test_cut_mcap_one_line_error_and_salvage(short_logs, tmp_path):
    data = short_logs["mcap"].read_bytes()
    with open(short_logs["mcap"], "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 5
    cuts = (chunks[2].chunk_start_offset + 100,  # inside the third chunk
            chunks[-1].chunk_start_offset + chunks[-1].chunk_length + 10)  # after the last: no summary
    jobs = []
    for k, cut in enumerate(cuts):
        (tmp_path / f"cut{k}.mcap").write_bytes(data[:cut])
        jobs += [(tmp_path / f"cut{k}.mcap", tmp_path / f"e{k}", ()),
                 (tmp_path / f"cut{k}.mcap", tmp_path / f"s{k}", ("--salvage",))]
    results = _process_many(jobs)
    for k, cut in enumerate(cuts):
        err, ok = results[2 * k], results[2 * k + 1]
        line = _one_line_error(err)
        assert "offset" in line and "salvage" in line
        assert ok.returncode == 0, ok.stderr
        assert json.loads(ok.stdout)["messages"] == _complete_chunk_messages(data[:cut]) > 0


@pytest.fixture(scope="module")
def killed_recorders(tmp_path_factory):
    """Two real `vorcal live --record --tlog` fed by two real sims: one gets SIGINT, one SIGKILL."""
    d = tmp_path_factory.mktemp("kill")
    procs = {}
    for name in ("int", "kill"):
        port = free_port()
        live = subprocess.Popen(cli("live", "--connect", f"udpin:127.0.0.1:{port}", "--record", str(d / f"{name}.mcap"),
                                    "--tlog", str(d / f"{name}.tlog"), "--status-every", "0", *SHORT),
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        procs[name] = (live, port)
    time.sleep(2.0)
    # a rate a gateway keeps up with on a busy machine: one that lags reads late, and what the
    # kernel still holds for it is lost with it, whatever the recorder does
    sims = [start_sim(f"udpout:127.0.0.1:{port}", rate="5", sortie=SHORT) for _, port in procs.values()]
    wait_for(lambda: all((d / f"{n}.tlog").exists() and (d / f"{n}.tlog").stat().st_size > 100_000
                         for n in procs), timeout=120)
    time.sleep(1.0)
    # kill just after the recorder was seen flushing (every 0.5 s): "at most a second lost" is about
    # the recorder, not about how long a busy machine left the process unscheduled
    wait_for(lambda: time.time() - (d / "kill.tlog").stat().st_mtime < 0.3, timeout=60, step=0.01)
    t_kill = time.time()
    procs["kill"][0].send_signal(signal.SIGKILL)
    procs["int"][0].send_signal(signal.SIGINT)
    rcs = {n: p.wait(timeout=30) for n, (p, _) in procs.items()}
    for s in sims:
        s.kill()
        s.wait()
    return {"dir": d, "t_kill": t_kill, "rcs": rcs, "stderr": procs["int"][0].stderr.read().decode()}


def test_sigint_closes_recordings_cleanly(killed_recorders, tmp_path):
    d = killed_recorders["dir"]
    assert killed_recorders["rcs"]["int"] == 0, killed_recorders["stderr"]
    with open(d / "int.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count > 1000
    n_tlog = len(list(logs.iter_tlog(d / "int.tlog")))  # no salvage needed
    assert n_tlog > 1000
    for r in _process_many([(d / f"int.{ext}", tmp_path / ext, ()) for ext in ("tlog", "mcap")]):
        assert r.returncode == 0, r.stderr


def test_sigkill_loses_at_most_a_second_and_salvage_reads_it(killed_recorders, tmp_path):
    d, t_kill = killed_recorders["dir"], killed_recorders["t_kill"]
    assert killed_recorders["rcs"]["kill"] == -signal.SIGKILL
    tl = list(it := logs.iter_tlog(d / "kill.tlog", salvage=True))
    assert tl[-1].t_unix_s > t_kill - 1.0 and it.stats.skipped_bytes < 300
    mc = list(logs.iter_mcap_mavlink(d / "kill.mcap", salvage=True))
    assert mc[-1].t_unix_s > t_kill - 1.0
    n = min(len(tl), len(mc))
    assert n > 1000 and [r.raw for r in tl[:n]] == [r.raw for r in mc[:n]]
    err, *ok = _process_many([(d / "kill.mcap", tmp_path / "e", ())] +
                             [(d / f"kill.{ext}", tmp_path / f"s{ext}", ("--salvage",)) for ext in ("tlog", "mcap")])
    assert "offset" in _one_line_error(err)
    for r in ok:
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["messages"] > 1000


# ---------------------------------------------------------------------------------------------
# 6. edge cases of the pipeline found by the fuzzer and the fault runs
# ---------------------------------------------------------------------------------------------


def _warm_pipeline(seconds: float = 60.0):
    fuzz = _fuzz()
    s = fuzz.fuzz_scenario()
    dec = MOD.MAVLink(None)
    return s, [dec.decode(bytearray(f)) for f in fuzz.sortie_frames(s, seconds)]


def test_vor_sample_at_an_extrapolated_laser_time():
    s, msgs = _warm_pipeline(12.0)
    laser_t = [m.time_usec for m in msgs if m.get_type() == "VORCAL_LASER_RANGE"][-1]
    keep = [m for m in msgs
            if not (m.get_type() in ("ATTITUDE", "GLOBAL_POSITION_INT") and m.time_boot_ms / 1e3 > laser_t / 1e6 - 0.1)
            and not (m.get_type() == "VORCAL_VOR_RADIAL" and m.time_usec >= laser_t - 500_000)]
    vor = MOD.MAVLink_vorcal_vor_radial_message(laser_t, 123.0, b"KJE", 112300, -70.0, 1)
    Pipeline(s).feed_many(keep + [vor])  # as one receive batch: lost INS packets before a shot


def test_stale_vor_samples_are_not_binned():
    s, msgs = _warm_pipeline(60.0)
    p = Pipeline(s)
    p.feed_many(msgs)
    before = p.profile_tables()["20"]["count"].sum()
    stale = [m for m in msgs if m.get_type() == "VORCAL_VOR_RADIAL"][:50]  # 10 s, a minute old
    p.feed_many(stale)
    assert p.profile_tables()["20"]["count"].sum() == before


def test_a_confirmed_day_long_jump_is_not_stepped_second_by_second(monkeypatch):
    s, msgs = _warm_pipeline(12.0)
    p = Pipeline(s)
    p.feed_many(msgs)
    calls = 0
    orig = ErrorStateFilter.propagate

    def counted(self, *a, **kw):
        nonlocal calls
        calls += 1
        if calls > 3 * 1000:
            raise RuntimeError("more than 1000 propagation steps for one gap")
        return orig(self, *a, **kw)

    monkeypatch.setattr(ErrorStateFilter, "propagate", counted)
    day = 86_400_000
    last = {m.get_type(): m for m in msgs}
    later = []
    for k in (0, 100):
        a, g = last["ATTITUDE"], last["GLOBAL_POSITION_INT"]
        later.append(MOD.MAVLink_attitude_message(a.time_boot_ms + day + k, a.roll, a.pitch, a.yaw, 0, 0, 0))
        later.append(MOD.MAVLink_global_position_int_message(g.time_boot_ms + day + k, g.lat, g.lon, g.alt,
                                                             g.relative_alt, g.vx, g.vy, g.vz, g.hdg))
    p.feed_many(later)


def test_filter_reacquires_after_repeated_gating(sensor_runs):
    """After three gated shots in a row the filter doubts itself, not the sensor, says so, and
    takes measurements again: it does not gate every good shot for the rest of the sortie. The
    case: the range-finder's offset jumps by 150 m a third of the way round (a first-shot outlier
    no longer gets this far: the next shot contradicts the fix)."""
    _, _, path = sensor_runs["clean"]
    msgs = [m for _, m in tlog_messages(path)]
    shots = sorted({m.time_usec for m in msgs if m.get_type() == "VORCAL_LASER_RANGE"})
    t_jump = shots[len(shots) // 3]
    for m in msgs:
        if m.get_type() == "VORCAL_LASER_RANGE" and m.time_usec >= t_jump:
            m.range_m += 150.0
    p = Pipeline(SCENARIO)
    events = [e for i in range(0, len(msgs), 200) for e in p.feed_many(msgs[i:i + 200])]  # as the gateway
    said = [e for e in events if e["type"] == "notice" and "re-acquiring" in e["text"]]
    assert len(said) >= 3 and all(e["level"] == "error" for e in said)
    for tr in p.tracks.values():
        assert tr.filt.reacquired[0] >= 1
        st = tr.status
        assert st.updates > st.gated + 10  # most shots are used again after re-acquiring
