"""Hostile and faulty links, round 2: loss accounting against pymavlink's own mavloss.py, the
source policy under the two bias injections (a second system repeating radials +3 degrees, a
second system sending rotated position and yaw), tcpin with a silent and a hostile client beside
the aircraft and its client cap, liveness and the one-line errors. Real files, real sockets,
real processes."""

from __future__ import annotations

import os
import random
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from vorcal_link import cli, config, dialect, link, logs

MOD = dialect.load()
ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vorcal_link.cli", *args], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL, cwd=kw.pop("cwd", ROOT), **kw)


@pytest.fixture(scope="module")
def sortie_tlog(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("sortie") / "sortie.tlog"
    assert cli.main(["sim", "--out", str(p), "--rate", "max", "--set", "orbit.circuits=0.3"]) == 0
    return p


# ---------------------------------------------------------------------------------------------
# loss accounting == mavloss.py
# ---------------------------------------------------------------------------------------------

COMMON_TYPES = ("HEARTBEAT", "SYSTEM_TIME", "ATTITUDE", "GLOBAL_POSITION_INT", "ALTITUDE")


def _common_frames(tlog: Path) -> list[tuple[float, object]]:
    """The sortie's messages that pymavlink's common dialect knows, as (time, message)."""
    dec = MOD.MAVLink(None)
    out = []
    for rec in logs.open_log(tlog):
        m = dec.decode(bytearray(rec.raw))
        if m.get_type() in COMMON_TYPES:
            out.append((rec.t_unix_s, m))
    return out


def _lossy_tlog(msgs, path: Path, drop: set[int]) -> int:
    """Pack every message with consecutive sequence numbers (as the sender would), write only
    those whose index is not in ``drop``. Returns the number written."""
    mav = MOD.MAVLink(None, srcSystem=1, srcComponent=1)
    n = 0
    with logs.TlogWriter(path) as w:
        for i, (t, m) in enumerate(msgs):
            frame = bytes(m.pack(mav))
            mav.seq = (mav.seq + 1) % 256
            if i not in drop:
                w.write(frame, t)
                n += 1
    return n


def _mavloss(path: Path) -> tuple[int, int]:
    tool = shutil.which("mavloss.py") or str(Path(sys.executable).parent / "mavloss.py")
    if not Path(tool).exists():
        pytest.skip("pymavlink's mavloss.py is not installed")
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK_DIALECT"} | {"MAVLINK20": "1"}
    r = subprocess.run([sys.executable, tool, "--dialect", "common", str(path)], capture_output=True, text=True,
                       env=env, timeout=120)
    m = re.search(r"Total: (\d+) packets, (\d+) lost", r.stdout)
    assert m, r.stdout + r.stderr
    return int(m.group(1)), int(m.group(2))


def _ours(path: Path) -> tuple[int, int]:
    rx = link.MavlinkReceiver(link.open_mavlink(str(path)))
    while not rx.eof:
        rx.poll(0.0)
    st = rx.stats()
    rx.close()
    return st.packets_received, st.packets_lost


@pytest.mark.parametrize("pattern", ["random20", "bursts"])
def test_loss_agrees_with_mavloss_on_lossy_and_bursty_links(sortie_tlog, tmp_path, pattern):
    msgs = _common_frames(sortie_tlog)
    rnd = random.Random(11)
    if pattern == "random20":
        drop = {i for i in range(1, len(msgs)) if rnd.random() < 0.2}
    else:  # bursts of 128..255 (the old counter took them for late packets) and a few short ones
        drop = set()
        for start in range(500, len(msgs) - 400, 1500):
            n = rnd.choice([128, 129, 200, 254, 255, rnd.randint(1, 10)])
            drop.update(range(start, start + n))
    path = tmp_path / f"{pattern}.tlog"
    written = _lossy_tlog(msgs, path, drop)
    packets, lost = _mavloss(path)
    assert packets == written and lost == len(drop)  # the tool itself counts what was dropped
    assert _ours(path) == (packets, lost)


# ---------------------------------------------------------------------------------------------
# the two bias injections of an unsigned link: refused, counted, reported; profile within 3 sigma
# ---------------------------------------------------------------------------------------------


def _rotate_about_station(s, lat_e7: int, lon_e7: int, deg: float) -> tuple[int, int]:
    """A position turned ``deg`` clockwise about the station (local flat-earth: metres matter
    little here, the bearing is what the attack moves)."""
    import math

    lat0, lon0 = s.station.lat_deg, s.station.lon_deg
    n = (lat_e7 * 1e-7 - lat0)
    e = (lon_e7 * 1e-7 - lon0) * math.cos(math.radians(lat0))
    a = math.radians(deg)
    n2, e2 = n * math.cos(a) - e * math.sin(a), n * math.sin(a) + e * math.cos(a)
    return int(round((lat0 + n2) * 1e7)), int(round((lon0 + e2 / math.cos(math.radians(lat0))) * 1e7))


def _attacked_tlog(src: Path, dst: Path, attack: str, s) -> int:
    """The sortie with a second system (id 2) repeating every radial +3 deg ('radials'), or
    sending the aircraft's position and yaw turned 2 deg about the station ('rotation'), each
    forged packet just before the genuine one. Returns the number of forged packets."""
    import math

    dec = MOD.MAVLink(None)
    evil = MOD.MAVLink(None, srcSystem=2, srcComponent=1)
    n = 0
    with logs.TlogWriter(dst) as w:
        for k, rec in enumerate(logs.open_log(src)):
            if k < 100:  # the aircraft is heard first; then each forgery arrives before the genuine packet
                w.write(rec.raw, rec.t_unix_s)
                continue
            m = dec.decode(bytearray(rec.raw))
            forged = None
            if attack == "radials" and m.get_type() == "VORCAL_VOR_RADIAL":
                forged = MOD.MAVLink_vorcal_vor_radial_message(m.time_usec, (m.radial_deg + 3.0) % 360.0, m._ident_raw,
                                                               m.frequency_khz, m.signal_dbm, m.flags)
            elif attack == "rotation" and m.get_type() == "GLOBAL_POSITION_INT":
                lat, lon = _rotate_about_station(s, m.lat, m.lon, 2.0)
                forged = MOD.MAVLink_global_position_int_message(m.time_boot_ms, lat, lon, m.alt, m.relative_alt,
                                                                 m.vx, m.vy, m.vz, m.hdg)
            elif attack == "rotation" and m.get_type() == "ATTITUDE":
                yaw = math.remainder(m.yaw + math.radians(2.0), 2 * math.pi)
                forged = MOD.MAVLink_attitude_message(m.time_boot_ms, m.roll, m.pitch, yaw, m.rollspeed,
                                                      m.pitchspeed, m.yawspeed)
            if forged is not None:
                w.write(bytes(forged.pack(evil)), rec.t_unix_s)
                evil.seq = (evil.seq + 1) % 256
                n += 1
            w.write(rec.raw, rec.t_unix_s)
    return n


def _within_3_sigma(p) -> tuple[float, int]:
    import numpy as np

    res = p.tracks["20"].truth_residual.table()
    ok = res["count"] > 0
    return float(np.mean(np.abs(res["error_deg"][ok]) <= 3 * res["sigma_deg"][ok])), int(ok.sum())


@pytest.mark.parametrize("attack", ["radials", "rotation"])
def test_bias_injection_from_a_second_system_is_refused_counted_and_reported(sortie_tlog, tmp_path, attack):
    import numpy as np

    from sim.station import station_error_deg
    from vorcal_link.gateway import Gateway
    from vorcal_link.pipeline import Pipeline

    s = config.load(overrides={"orbit.circuits": 0.3})
    bad = tmp_path / f"{attack}.tlog"
    forged = _attacked_tlog(sortie_tlog, bad, attack, s)
    assert forged > 300

    def truth(b):
        return station_error_deg(b, s)

    gw = Gateway(s, str(bad), truth_profile=truth)
    gw.run()
    snap = gw.snapshot()
    assert snap.link.rejects == {"other_source": forged} and snap.link.other_sources == {(2, 1): forged}
    assert any(n["level"] == "warning" and "system 2:1 ignored" in n["text"] for n in snap.notices)
    frac, filled = _within_3_sigma(gw.pipeline)
    assert filled >= 10 and frac >= 0.95
    clean = Gateway(s, str(sortie_tlog), truth_profile=truth)
    clean.run()
    for name in gw.pipeline.tracks:  # nothing of the attack reached the filters or the profile
        a, b = gw.pipeline.profile_tables()[name], clean.pipeline.profile_tables()[name]
        assert np.array_equal(a["count"], b["count"]) and np.array_equal(a["error_deg"], b["error_deg"], equal_nan=True)
    # the same file fed to the pipeline without the perimeter: the attack works (so this test can fail)
    dec = MOD.MAVLink(None)
    naive = Pipeline(s, truth_profile=truth)
    naive.feed_many(dec.decode(bytearray(r.raw)) for r in logs.open_log(bad))
    moved = naive.profile_tables()["20"]["error_deg"] - clean.pipeline.profile_tables()["20"]["error_deg"]
    assert abs(np.nanmean(moved)) > 0.5


def test_process_reports_other_sources(sortie_tlog, tmp_path):
    from vorcal_link import config

    bad = tmp_path / "radials.tlog"
    forged = _attacked_tlog(sortie_tlog, bad, "radials", config.load(overrides={"orbit.circuits": 0.3}))
    r = run_cli("process", str(bad), "--out", str(tmp_path / "rep"), "--json")
    assert r.returncode == 0, r.stderr
    import json

    doc = json.loads(r.stdout)
    assert doc["rejects"] == {"other_source": forged}
    assert "system 2:1 ignored" in (tmp_path / "rep" / "summary.md").read_text()


# ---------------------------------------------------------------------------------------------
# the first-heard lock: provisional until a system shows itself the aircraft
# ---------------------------------------------------------------------------------------------


def _forged_first(src: Path, dst: Path, s, *, heartbeat: int | None = None) -> None:
    """The sortie with a forged attitude and position (system 2, turned 2 deg about the
    station) written before the aircraft's first packet, after a HEARTBEAT of MAV_TYPE
    ``heartbeat`` from system 2 if given."""
    import math

    dec = MOD.MAVLink(None)
    evil = MOD.MAVLink(None, srcSystem=2, srcComponent=1)
    recs = list(logs.open_log(src))
    msgs = [dec.decode(bytearray(r.raw)) for r in recs]
    att = next(m for m in msgs if m.get_type() == "ATTITUDE")
    pos = next(m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT")
    lat, lon = _rotate_about_station(s, pos.lat, pos.lon, 2.0)
    forged = [MOD.MAVLink_attitude_message(att.time_boot_ms, att.roll, att.pitch,
                                           math.remainder(att.yaw + math.radians(2.0), 2 * math.pi), 0, 0, 0),
              MOD.MAVLink_global_position_int_message(pos.time_boot_ms, lat, lon, pos.alt, pos.relative_alt,
                                                      pos.vx, pos.vy, pos.vz, pos.hdg)]
    if heartbeat is not None:
        forged.insert(0, MOD.MAVLink_heartbeat_message(heartbeat, 8, 0, 0, 4, 3))
    with logs.TlogWriter(dst) as w:
        for m in forged:
            w.write(bytes(m.pack(evil)), recs[0].t_unix_s)
            evil.seq = (evil.seq + 1) % 256
        for r in recs:
            w.write(r.raw, r.t_unix_s)


def _profile_equal(a, b) -> bool:
    """Same bins, same errors (to rounding: a log read in other batches sums in another order)."""
    import numpy as np

    ta, tb = a.pipeline.profile_tables(), b.pipeline.profile_tables()
    return all(np.array_equal(ta[n]["count"], tb[n]["count"]) and
               np.allclose(ta[n]["error_deg"], tb[n]["error_deg"], rtol=0, atol=1e-9, equal_nan=True) for n in ta)


def test_a_forged_pair_sent_first_cannot_take_the_sortie(sortie_tlog, tmp_path):
    """System 2 sends one attitude and position (and a ground station's heartbeat) before the
    aircraft: it is heard first and locked on, provisionally; the aircraft's heartbeat of a
    fixed wing with its attitude and position moves the lock, what system 2 sent is dropped,
    and the profile is the clean sortie's bin for bin."""
    from vorcal_link import config
    from vorcal_link.gateway import Gateway

    s = config.load(overrides={"orbit.circuits": 0.3})
    bad = tmp_path / "first.tlog"
    _forged_first(sortie_tlog, bad, s, heartbeat=6)  # MAV_TYPE_GCS: no aircraft
    gw, clean = Gateway(s, str(bad)), Gateway(s, str(sortie_tlog))
    gw.run()
    clean.run()
    texts = [n["text"] for n in gw.snapshot().notices]
    assert any("locked on aircraft system 2 (the first heard" in t for t in texts)  # the old rule's lock
    assert any("locked on system 1 instead of 2" in t for t in texts)
    assert gw.source.describe() == "1" and gw.snapshot().link.rejects == {}
    assert int((gw.pipeline.profile_tables()["20"]["count"] > 0).sum()) >= 10
    assert _profile_equal(gw, clean)
    r = run_cli("process", str(bad), "--out", str(tmp_path / "rep"))  # the same through the CLI
    assert r.returncode == 0, r.stderr
    assert "locked on system 1 instead of 2" in (tmp_path / "rep" / "summary.md").read_text()


def test_a_full_imitation_sent_first_keeps_the_lock_and_says_whom_it_refuses(sortie_tlog, tmp_path):
    """What an unsigned link cannot stop: a system that imitates an aircraft fully (a fixed
    wing's heartbeat, attitude and position) before the real one keeps the lock; the real
    aircraft is refused, counted and named, so --source is the remedy, as the notice says."""
    from vorcal_link import config
    from vorcal_link.gateway import Gateway

    s = config.load(overrides={"orbit.circuits": 0.3})
    bad = tmp_path / "imitation.tlog"
    _forged_first(sortie_tlog, bad, s, heartbeat=1)
    gw = Gateway(s, str(bad))
    gw.run()
    assert gw.source.describe() == "2" and (1, 1) in gw.source.others
    assert any("system 1:1 ignored" in n["text"] for n in gw.snapshot().notices)
    fixed, clean = Gateway(s, str(bad), source="1"), Gateway(s, str(sortie_tlog))
    fixed.run()
    clean.run()
    assert _profile_equal(fixed, clean) and fixed.snapshot().link.rejects == {"other_source": 2}


def test_a_lock_without_heartbeats_becomes_final_with_a_notice():
    """A system that never sends a flying vehicle's heartbeat keeps the first-heard lock once
    the window has passed (no later system can then take it), and a warning says so."""
    from vorcal_link.source import LOCK_WINDOW_S, SourcePolicy

    mav = MOD.MAVLink(None, srcSystem=3, srcComponent=1)
    other = MOD.MAVLink(None, srcSystem=4, srcComponent=1)
    p = SourcePolicy()

    def att(m, t):
        msg = m.attitude_encode(int(t * 1000), 0.0, 0.0, 0.0, 0, 0, 0)
        msg.pack(m)
        return msg

    assert p.admit(3, 1, True, att(mav, 0.0), 0.0) and p.provisional
    assert p.admit(3, 1, True, att(mav, LOCK_WINDOW_S + 1), LOCK_WINDOW_S + 1) and not p.provisional
    assert any("sent no heartbeat of a flying vehicle" in t for _, t in p.take_notices())
    p.heartbeat(4, 1, LOCK_WINDOW_S + 2)  # a fixed wing, too late
    assert not p.admit(4, 1, True, att(other, LOCK_WINDOW_S + 2), LOCK_WINDOW_S + 2)
    assert p.describe() == "3" and p.released == []


def test_a_forged_pair_first_on_a_live_tcp_link():
    """The same over real sockets: a forger connects to tcpin first and sends its pair; the
    simulator then flies on a second connection. The gateway ends on the aircraft, the profile
    fills and stays within 3 sigma of the truth."""
    import socket

    from sim.station import station_error_deg
    from vorcal_link import config
    from vorcal_link.gateway import Gateway

    s = config.load(overrides={"orbit.circuits": 0.3})
    port = _free_port(socket.SOCK_STREAM)
    gw = Gateway(s, f"tcpin:127.0.0.1:{port}", truth_profile=lambda b: station_error_deg(b, s))
    gw.start()
    evil = MOD.MAVLink(None, srcSystem=2, srcComponent=1)
    forger = socket.create_connection(("127.0.0.1", port), timeout=5)
    try:
        forger.sendall(bytes(evil.attitude_encode(1_200_000, 0.0, 0.0, 0.5, 0, 0, 0).pack(evil)) +
                       bytes(evil.global_position_int_encode(1_200_000, 600_000_000, 110_000_000, 1_000_000,
                                                             800_000, 0, 0, 0, 0).pack(evil)))
        _wait_for(lambda: gw.snapshot().link is not None and gw.snapshot().link.accepted == 2)
        assert gw.source.describe() == "2"
        sim = subprocess.Popen([sys.executable, "-m", "vorcal_link.cli", "sim", "--out", f"tcp:127.0.0.1:{port}",
                                "--rate", "max", "--set", "orbit.circuits=0.3"], stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, cwd=ROOT)
        assert sim.wait(300) == 0
        sent = int(re.search(r"sent (\d+) messages", sim.stderr.read().decode()).group(1))
        _wait_for(lambda: gw.snapshot().link.accepted == sent + 2, timeout=120)
        gw.wait_idle(0.3)
        snap = gw.snapshot()
    finally:
        forger.close()
        gw.stop()
    assert gw.source.describe() == "1" and snap.link.rejects == {}
    assert any("locked on system 1 instead of 2" in n["text"] for n in snap.notices)
    frac, filled = _within_3_sigma(gw.pipeline)
    assert filled >= 10 and frac >= 0.95


# ---------------------------------------------------------------------------------------------
# tcpin, liveness
# ---------------------------------------------------------------------------------------------


def _free_port(kind: int) -> int:
    import socket

    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(cond, timeout: float = 60.0) -> None:
    import time

    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.05)


def test_a_silent_tcp_client_first_does_not_delay_the_aircraft():
    """A client connects to tcpin before the aircraft and sends nothing; the aircraft then
    flies a sortie on a second connection. Every message the simulator sent is accepted: the
    two are served side by side, the silent one is not waited on."""
    import socket

    from vorcal_link import config
    from vorcal_link.gateway import Gateway

    port = _free_port(socket.SOCK_STREAM)
    gw = Gateway(config.load(overrides={"orbit.circuits": 0.3}), f"tcpin:127.0.0.1:{port}")
    gw.start()
    silent = socket.create_connection(("127.0.0.1", port), timeout=5)
    try:
        _wait_for(lambda: gw.snapshot().link is not None and gw.snapshot().link.clients == 1)
        sim = subprocess.Popen([sys.executable, "-m", "vorcal_link.cli", "sim", "--out", f"tcp:127.0.0.1:{port}",
                                "--rate", "max", "--duration", "60"], stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, cwd=ROOT)
        assert sim.wait(300) == 0
        sent = int(re.search(r"sent (\d+) messages", sim.stderr.read().decode()).group(1))
        _wait_for(lambda: gw.snapshot().link.accepted == sent, timeout=120)
        st = gw.snapshot().link
    finally:
        silent.close()
        gw.stop()
    assert st.rejects == {} and gw.error is None
    assert st.clients_refused == 0


def _collect(rx: link.MavlinkReceiver, into: list) -> int:
    """Poll once, add what was accepted to ``into``, return how many there are now."""
    into.extend(rx.poll(0.05))
    return len(into)


def _frames(tlog: Path) -> list[bytes]:
    return [bytes(rec.raw) for rec in logs.open_log(tlog)]


def test_two_tcp_clients_one_hostile_the_aircraft_loses_nothing(sortie_tlog):
    """The aircraft's frames on one connection, a hostile client's on another at the same
    time: garbage, frame starts that never finish (they would swallow the aircraft's bytes if
    the two streams shared a parser), bad CRCs, another system's aircraft messages, the
    aircraft's own id far in the future. Every aircraft frame is accepted and every hostile one
    refused and counted by its reason."""
    import socket

    rng = random.Random(7)
    port = _free_port(socket.SOCK_STREAM)
    rx = link.MavlinkReceiver(link.open_mavlink(f"tcpin:127.0.0.1:{port}"))
    frames = _frames(sortie_tlog)
    other = MOD.MAVLink(None, srcSystem=2, srcComponent=1)
    forger = MOD.MAVLink(None, srcSystem=1, srcComponent=1)
    good = bytes(other.attitude_encode(1_300_000, 0.0, 0.0, 0.0, 0, 0, 0).pack(other))
    hostile = [
        bytes(rng.getrandbits(8) for _ in range(40)),  # noise
        good[:9],  # a frame start that never finishes
        good[:-1] + bytes([good[-1] ^ 0xFF]),  # bad CRC
        good,  # another system's aircraft message (other_source)
        bytes(forger.attitude_encode(1_200_000 + 86_400_000, 0.0, 0.0, 0.0, 0, 0, 0).pack(forger)),  # a day ahead
    ]
    accepted: list = []
    aircraft = socket.create_connection(("127.0.0.1", port), timeout=5)
    enemy = socket.create_connection(("127.0.0.1", port), timeout=5)
    try:
        aircraft.sendall(frames[0])
        _wait_for(lambda: _collect(rx, accepted) > 0)  # the aircraft holds the lock
        for i in range(1, len(frames), 50):
            enemy.sendall(hostile[(i // 50) % len(hostile)])
            aircraft.sendall(b"".join(frames[i:i + 50]))
            accepted.extend(rx.poll(0.0))
        aircraft.close()
        enemy.close()
        _wait_for(lambda: _collect(rx, accepted) >= 0 and not rx.stats().clients)  # both closed, all read
        st = rx.stats()
    finally:
        rx.close()
    assert len(accepted) == len(frames)
    assert all(m.get_srcSystem() == 1 for _, m in accepted)
    n = len(range(1, len(frames), 50))
    assert st.rejects.get("other_source", 0) == len([i for i in range(n) if i % 5 == 3])
    assert st.rejects.get("time_jump", 0) == len([i for i in range(n) if i % 5 == 4])
    assert st.rejects.get("bad_crc_or_frame", 0) >= len([i for i in range(n) if i % 5 == 2])


def test_tcpin_client_cap_idle_timeout_and_eviction():
    """At the cap a newcomer is refused and counted while the others are fresh; it takes the
    place of one silent for ``tcp_evict_s``; a client with nothing accepted for ``tcp_idle_s``
    is closed."""
    import socket
    import time

    hb = MOD.MAVLink(None, srcSystem=1, srcComponent=1)
    beat = bytes(hb.heartbeat_encode(1, 3, 0, 0, 4).pack(hb))

    def closed_by_server(sk: socket.socket) -> bool:
        sk.settimeout(0.05)
        try:
            return sk.recv(1) == b""
        except TimeoutError:
            return False
        except OSError:
            return True

    port = _free_port(socket.SOCK_STREAM)
    rx = link.MavlinkReceiver(link.open_mavlink(f"tcpin:127.0.0.1:{port}"), max_clients=2, tcp_evict_s=3600,
                              tcp_idle_s=3600)
    socks = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(2)]
    try:
        _wait_for(lambda: rx.poll(0.05) == [] and rx.stats().clients == 2)
        socks.append(socket.create_connection(("127.0.0.1", port), timeout=5))
        _wait_for(lambda: rx.poll(0.05) == [] and rx.stats().clients_refused == 1)
        assert closed_by_server(socks[2]) and rx.stats().clients == 2
        rx.tcp_evict_s = 0.2  # the two are silent: the next newcomer evicts one
        time.sleep(0.3)
        socks.append(socket.create_connection(("127.0.0.1", port), timeout=5))
        socks[3].sendall(beat)
        got: list = []
        _wait_for(lambda: _collect(rx, got) > 0)
        st = rx.stats()
        assert st.idle_clients_dropped == 1 and st.clients == 2 and st.clients_refused == 1
        assert closed_by_server(socks[0]) and not closed_by_server(socks[3])
        rx.tcp_idle_s = 0.2  # now everyone silent is closed, the newcomer too
        _wait_for(lambda: rx.poll(0.05) == [] and rx.stats().clients == 0)
        assert rx.stats().idle_clients_dropped == 3
    finally:
        for sk in socks:
            sk.close()
        rx.close()


def test_live_port_in_use_stale_heartbeat_and_idle_exit():
    import socket

    port = _free_port(socket.SOCK_DGRAM)
    live = subprocess.Popen([sys.executable, "-m", "vorcal_link.cli", "live", "--connect", f"udpin:127.0.0.1:{port}",
                             "--json", "--status-every", "1", "--idle-exit", "8", "--set", "orbit.circuits=0.3"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, cwd=ROOT)
    try:
        def bound() -> bool:  # the first live holds the port
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                try:
                    probe.bind(("127.0.0.1", port))
                except OSError:
                    return True
            return False

        _wait_for(bound)
        second = run_cli("live", "--connect", f"udpin:127.0.0.1:{port}", "--duration", "0.5")
        assert second.returncode == 2 and "in use" in second.stderr, second.stderr
        assert len(second.stderr.strip().splitlines()) == 1
        sim = run_cli("sim", "--out", f"udpout:127.0.0.1:{port}", "--rate", "20", "--duration", "30")
        assert sim.returncode == 0, sim.stderr
        out, err = live.communicate(timeout=120)  # it exits by itself once the source is silent
    finally:
        live.kill()
    assert live.returncode == 0, err.decode()
    assert "silent for 8 s" in err.decode()
    import json

    notices = [json.loads(line) for line in out.splitlines() if b'"notice"' in line]
    assert any("no heartbeat from the aircraft" in n["text"] for n in notices)


def test_sighup_closes_the_recording_cleanly(tmp_path):
    import signal
    import socket

    port = _free_port(socket.SOCK_DGRAM)
    mcap = tmp_path / "hup.mcap"
    live = subprocess.Popen([sys.executable, "-m", "vorcal_link.cli", "live", "--connect", f"udpin:127.0.0.1:{port}",
                             "--record", str(mcap), "--status-every", "0.5", "--set", "orbit.circuits=0.3"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, cwd=ROOT)
    try:
        _wait_for(lambda: mcap.exists())
        sim = run_cli("sim", "--out", f"udpout:127.0.0.1:{port}", "--rate", "20", "--duration", "20")
        assert sim.returncode == 0, sim.stderr
        live.send_signal(signal.SIGHUP)
        _, err = live.communicate(timeout=60)
    finally:
        live.kill()
    assert live.returncode == 0, err.decode()
    n = sum(1 for _ in logs.open_log(mcap))  # no salvage needed: the summary was written
    assert n > 500


def test_a_future_signed_packet_on_the_aircrafts_link_id_cannot_lock_it_out():
    """A sender holding the key stamps a packet four months ahead on the aircraft's link id.
    pymavlink alone would then refuse every genuine packet as a replay; it is refused instead
    (``signing_ahead``), a warning says why, and the genuine sender goes on being accepted."""
    import hashlib
    import socket

    from vorcal_link import config
    from vorcal_link.gateway import Gateway

    key = hashlib.sha256(b"shared").digest()
    port = _free_port(socket.SOCK_DGRAM)
    gw = Gateway(config.load(overrides={"orbit.circuits": 0.3}), f"udpin:127.0.0.1:{port}",
                 signing=link.SigningConfig(key))
    gw.start()
    ahead = link.open_mavlink(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1,
                              signing=link.SigningConfig(key))
    genuine = link.open_mavlink(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1,
                                signing=link.SigningConfig(key))
    try:
        ahead.mav.signing.timestamp += 10**12  # about 4 months ahead, in 10 us units
        link.send(ahead, ahead.mav.attitude_encode(1000, 0.0, 0.0, 0.0, 0, 0, 0))
        _wait_for(lambda: gw.snapshot().link is not None and gw.snapshot().link.rejects.get("signing_ahead") == 1)
        for k in range(60):
            link.send(genuine, genuine.mav.attitude_encode(1001 + k, 0.0, 0.0, 0.0, 0, 0, 0))
        _wait_for(lambda: gw.snapshot().link.accepted == 60)
        _wait_for(lambda: any("ahead of this computer's clock" in n["text"] for n in gw.snapshot().notices))
        st = gw.snapshot().link
    finally:
        ahead.close()
        genuine.close()
        gw.stop()
    assert st.rejects == {"signing_ahead": 1}


def _signed_pair(port: int, key: bytes):
    """A receiver on udpin and two signed senders of system 1 on the same link id, the first
    stamped four months ahead."""
    rx = link.MavlinkReceiver(link.open_mavlink(f"udpin:127.0.0.1:{port}", signing=link.SigningConfig(key)))
    ahead, genuine = (link.open_mavlink(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1,
                                        signing=link.SigningConfig(key)) for _ in range(2))
    ahead.mav.signing.timestamp += 10**12
    return rx, ahead, genuine


def _send_and_settle(rx, conn, t_ms: int) -> None:
    """Send one attitude and wait until the receiver has counted it (accepted or refused)."""
    st = rx.stats()
    before = st.accepted + sum(st.rejects.values())
    link.send(conn, conn.mav.attitude_encode(t_ms, 0.0, 0.0, 0.0, 0, 0, 0))
    _wait_for(lambda: rx.poll(0.02) is not None and
              rx.stats().accepted + sum(rx.stats().rejects.values()) > before)


def test_a_signed_clock_far_ahead_is_adopted_only_on_evidence():
    """Alone, a sender four months ahead (this computer's clock behind) is adopted after a
    second of packets, once, and counted. Interleaved with a sender on the present clock it
    never is: every genuine packet accepted, every one ahead refused."""
    import hashlib
    import socket
    import time

    key = hashlib.sha256(b"shared").digest()
    rx, ahead, genuine = _signed_pair(_free_port(socket.SOCK_DGRAM), key)
    try:
        for k in range(15):  # 1.5 s with the present clock alive
            _send_and_settle(rx, ahead, 1000 + 2 * k)
            _send_and_settle(rx, genuine, 1001 + 2 * k)
            time.sleep(0.1)
        st = rx.stats()
        assert st.rejects == {"signing_ahead": 15} and st.accepted == 15
        assert link.signing_guard(rx.conn).confirmed == []
        for k in range(8):  # the present clock silent: the one ahead is adopted
            _send_and_settle(rx, ahead, 2000 + k)
            time.sleep(0.2)
        st = rx.stats()
        guard = link.signing_guard(rx.conn)
    finally:
        for c in (ahead, genuine):
            c.close()
        rx.close()
    assert len(guard.confirmed) == 1 and guard.confirmed[0] > 1e6
    refused = st.rejects["signing_ahead"] - 15
    assert refused >= link.SIGNING_CONFIRM_PACKETS - 1 and st.accepted - 15 == 8 - refused


# ---------------------------------------------------------------------------------------------
# scenario size: refused up front, one line, exit 2, the limit stated
# ---------------------------------------------------------------------------------------------


_RUN_ALL = """
import json, resource, subprocess, sys
out = [subprocess.run([sys.executable, "-m", "vorcal_link.cli", *a], capture_output=True, text=True,
                      stdin=subprocess.DEVNULL) for a in json.loads(sys.argv[1])]
print(json.dumps({"runs": [[r.returncode, r.stderr] for r in out],
                  "peak_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))
"""


def test_oversized_scenarios_are_refused_before_anything_is_allocated(tmp_path):
    """A 154 h sortie, a 1e9 m or 1e308 m radius, a crawling speed and a TOML nested 500 deep:
    each one line naming the limit, exit 2, no file written, and no process grew past what
    importing takes (a 154 h sortie held in memory would be gigabytes). The limit is in
    --help."""
    import json

    at_most_h = f"at most {config.MAX_SORTIE_S / 3600:g} h"
    nested = tmp_path / "deep.toml"
    nested.write_text("a = " + "[" * 500 + "]" * 500 + "\n")
    sim = ["sim", "--out", "x.tlog"]
    cases = [([*sim, "--set", "orbit.circuits=1000"], at_most_h),
             ([*sim, "--set", "orbit.radius_m=1e9"], "at most 400000 m"),
             ([*sim, "--set", "orbit.radius_m=1e308"], "at most 400000 m"),
             ([*sim, "--set", "orbit.speed_mps=1e-300"], at_most_h),
             ([*sim, "--scenario", str(nested)], "nested too deeply"),
             (["covariance", "--set", "orbit.circuits=1000"], at_most_h),
             (["montecarlo", "--set", "orbit.radius_m=1e9"], "at most 400000 m")]
    r = subprocess.run([sys.executable, "-c", _RUN_ALL, json.dumps([a for a, _ in cases])], capture_output=True,
                       text=True, cwd=tmp_path, timeout=300)
    doc = json.loads(r.stdout)
    for (args, says), (rc, err) in zip(cases, doc["runs"], strict=True):
        assert rc == 2 and says in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, (args, err)
    assert not (tmp_path / "x.tlog").exists()
    assert doc["peak_mb"] < 1000, doc["peak_mb"]
    for command in ("sim", "covariance", "montecarlo"):
        text = " ".join(run_cli(command, "--help").stdout.split())
        assert at_most_h in text and "at most 400 km" in text, command
