"""Link layer over real loopback sockets: parsing, signing, garbage, validation, loss."""

from __future__ import annotations

import hashlib
import math
import random
import socket
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from vorcal_link import dialect, link
from vorcal_link.link import (
    ConnectionSpec,
    LinkError,
    MavlinkReceiver,
    SigningConfig,
    ValidatorState,
    parse_connection,
    validate,
)

mod = dialect.load()
KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def laser(tx, t: int, range_m: float = 10000.5, strength: float = 0.5, flags: int = 1):
    return tx.mav.vorcal_laser_range_encode(t, range_m, strength, flags)


def collect(rx: MavlinkReceiver, n: int, timeout: float = 30.0) -> list:
    """Poll until ``n`` messages arrived; the timeout only bounds a failure (CI is loaded)."""
    got: list = []
    end = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < end:
        got += rx.poll(0.05)
    return got


def settle(rx: MavlinkReceiver, until: Callable[[], bool], timeout: float = 30.0) -> list:
    """Poll until a condition on the receiver holds (rejects are not returned by poll)."""
    got: list = []
    end = time.monotonic() + timeout
    while not until() and time.monotonic() < end:
        got += rx.poll(0.02)
    got += rx.poll(0.02)
    return got


class Raw:
    """A plain UDP socket for sending bytes pymavlink would never produce."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.addr = ("127.0.0.1", port)

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def udp() -> Iterator[Callable]:
    """Factory for (receiver, sender) pairs on a fresh loopback port; closes everything."""
    opened: list = []

    def make(rx_signing=None, tx_signing=None, source_system=42, **rx_kwargs):
        port = free_port()
        rx_conn = link.open_mavlink(f"udpin:127.0.0.1:{port}", signing=rx_signing)
        tx = link.open_mavlink(f"udpout:127.0.0.1:{port}", signing=tx_signing, source_system=source_system)
        rx = MavlinkReceiver(rx_conn, **rx_kwargs)
        opened.extend([rx_conn, tx])
        return rx, tx, port

    yield make
    for c in opened:
        c.close()


def decoded(msg, sysid: int = 1, compid: int = 1):
    """Round-trip a message through the wire format so it carries a real header."""
    mav = mod.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return mod.MAVLink(None).decode(bytearray(msg.pack(mav)))


# --------------------------------------------------------------------------------------------
# connection strings
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("url", "spec"),
    [
        ("udpin:0.0.0.0:14550", ConnectionSpec("udpin", host="0.0.0.0", port=14550)),
        ("udpout:10.1.2.3:14551", ConnectionSpec("udpout", host="10.1.2.3", port=14551)),
        ("udp:127.0.0.1:14550", ConnectionSpec("udpin", host="127.0.0.1", port=14550)),
        ("udpin::14550", ConnectionSpec("udpin", host="0.0.0.0", port=14550)),
        ("tcp:gcs.local:5760", ConnectionSpec("tcp", host="gcs.local", port=5760)),
        ("tcpin:0.0.0.0:5760", ConnectionSpec("tcpin", host="0.0.0.0", port=5760)),
        ("  TCP:1.2.3.4:5760 ", ConnectionSpec("tcp", host="1.2.3.4", port=5760)),
        ("/dev/ttyUSB0,57600", ConnectionSpec("serial", path="/dev/ttyUSB0", baud=57600)),
        ("/dev/ttyUSB0:921600", ConnectionSpec("serial", path="/dev/ttyUSB0", baud=921600)),
        ("/dev/ttyACM0", ConnectionSpec("serial", path="/dev/ttyACM0", baud=57600)),
        ("COM3,115200", ConnectionSpec("serial", path="COM3", baud=115200)),
        ("com4:57600", ConnectionSpec("serial", path="com4", baud=57600)),
        (
            "/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0-port0",
            ConnectionSpec("serial", path="/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0-port0", baud=57600),
        ),
        ("flight 3.tlog", ConnectionSpec("tlog", path="flight 3.tlog")),
        (r"C:\logs\run.TLOG", ConnectionSpec("tlog", path=r"C:\logs\run.TLOG")),
        ("out/run.mcap", ConnectionSpec("mcap", path="out/run.mcap")),
    ],
)
def test_parse_connection(url: str, spec: ConnectionSpec):
    got = parse_connection(url)
    assert got == spec
    assert parse_connection(got.url) == got


@pytest.mark.parametrize(
    ("url", "words"),
    [
        ("", "empty"),
        ("udpin:1.2.3.4:x", "bad port 'x' in 'udpin:1.2.3.4:x'"),
        ("udpin:1.2.3.4:70000", "bad port '70000'"),
        ("udpin:1.2.3.4:0", "bad port '0'"),
        ("udpout::14550", "missing host"),
        ("tcp:1.2.3.4", "missing port"),
        ("tcp:::1:5760", "IPv6"),
        ("/dev/ttyUSB0,fast", "bad baud rate 'fast'"),
        ("/dev/ttyUSB0:fast", "bad baud rate 'fast'"),
        ("COM3,0", "bad baud rate '0'"),
        (",57600", "missing serial device"),
        ("127.0.0.1:14550", "udpin:127.0.0.1:14550"),
        ("banana", "unrecognised connection string 'banana'"),
        ("serial:/dev/ttyUSB0", "unrecognised"),
    ],
)
def test_parse_connection_errors(url: str, words: str):
    with pytest.raises(LinkError, match=None) as info:
        parse_connection(url)
    assert words in str(info.value)
    assert "\n" not in str(info.value)


def test_open_mavlink_refusals(tmp_path: Path):
    with pytest.raises(LinkError, match="logs module"):
        link.open_mavlink(str(tmp_path / "a.mcap"))
    with pytest.raises(LinkError, match="no such log file"):
        link.open_mavlink(str(tmp_path / "missing.tlog"))
    with pytest.raises(LinkError, match="cannot open"):
        link.open_mavlink(f"tcp:127.0.0.1:{free_port(socket.SOCK_STREAM)}")  # nobody listening
    port = free_port()
    first = link.open_mavlink(f"udpin:127.0.0.1:{port}")
    try:
        with pytest.raises(LinkError, match="cannot open"):
            link.open_mavlink("udpin:203.0.113.7:1")  # not a local address
    finally:
        first.close()


# --------------------------------------------------------------------------------------------
# UDP and TCP loopback
# --------------------------------------------------------------------------------------------


def test_udp_loopback_exact_values(udp):
    rx, tx, _ = udp()
    link.send(tx, tx.mav.vorcal_laser_range_encode(1_000_001, 10234.5, 0.75, 3))
    link.send(tx, tx.mav.vorcal_los_angles_encode(1_000_002, -1.25, -0.0625, 1))
    link.send(tx, tx.mav.vorcal_vor_radial_encode(1_000_003, 271.5, b"OSL", 112300, -72.25, 5))
    link.send(tx, tx.mav.heartbeat_encode(6, 8, 0, 0, 4))
    got = collect(rx, 4)
    assert [m.get_type() for _, m in got] == [
        "VORCAL_LASER_RANGE",
        "VORCAL_LOS_ANGLES",
        "VORCAL_VOR_RADIAL",
        "HEARTBEAT",
    ]
    t0 = time.time()
    assert all(abs(t - t0) < 5 for t, _ in got)
    las, los, vor, _ = (m for _, m in got)
    assert (las.time_usec, las.range_m, las.strength, las.flags) == (1_000_001, 10234.5, 0.75, 3)
    assert (los.azimuth_rad, los.elevation_rad, los.flags) == (-1.25, -0.0625, 1)
    assert (vor.radial_deg, vor.ident, vor.frequency_khz, vor.signal_dbm) == (
        271.5,
        "OSL",
        112300,
        -72.25,
    )
    assert las.get_srcSystem() == 42
    st = rx.stats()
    assert st.accepted == 4 and st.rejects == {} and st.signing == "off"
    assert st.counts["VORCAL_LASER_RANGE"] == 1
    assert st.heartbeat_age_s is not None and 0 <= st.heartbeat_age_s < 5
    assert st.packets_lost == 0 and st.loss_fraction == 0.0


def test_type_filter_counts_but_does_not_return(udp):
    rx, tx, _ = udp(types={"VORCAL_VOR_RADIAL"})
    link.send(tx, laser(tx, 10))
    link.send(tx, tx.mav.vorcal_vor_radial_encode(11, 90.0, b"ABC", 113000, -50.0, 1))
    got = collect(rx, 1)
    assert [m.get_type() for _, m in got] == ["VORCAL_VOR_RADIAL"]
    settle(rx, lambda: rx.stats().accepted == 2)
    assert rx.stats().accepted == 2


def test_urgent_types_end_a_poll_at_the_read_that_brought_them(udp):
    # a burst already waiting on the socket: the poll stops at the laser shot's datagrams, the
    # rest comes with the next polls, in order and complete
    rx, tx, _ = udp(urgent={"VORCAL_LASER_RANGE", "VORCAL_LOS_ANGLES"})
    link.send(tx, tx.mav.vorcal_vor_radial_encode(1, 90.0, b"ABC", 113000, -50.0, 1))
    link.send(tx, laser(tx, 2))
    link.send(tx, tx.mav.vorcal_los_angles_encode(2, 0.5, -0.25, 1))
    link.send(tx, tx.mav.vorcal_vor_radial_encode(3, 91.0, b"ABC", 113000, -50.0, 1))
    link.send(tx, tx.mav.heartbeat_encode(6, 8, 0, 0, 4))
    batches: list[list[str]] = []
    end = time.monotonic() + 30.0
    while sum(map(len, batches)) < 5 and time.monotonic() < end:
        got = rx.poll(0.05)
        if got:
            batches.append([m.get_type() for _, m in got])
    assert [t for b in batches for t in b] == ["VORCAL_VOR_RADIAL", "VORCAL_LASER_RANGE", "VORCAL_LOS_ANGLES",
                                               "VORCAL_VOR_RADIAL", "HEARTBEAT"]
    for b in batches:  # a shot's message is always the last of its batch
        assert all(t not in rx.urgent for t in b[:-1]), batches
    assert rx.delivered == 5


def test_without_urgent_types_a_poll_reads_the_whole_burst(udp):
    rx, tx, _ = udp()
    for i in range(5):
        link.send(tx, laser(tx, 10 + i))
    first = rx.poll(5.0)  # loopback queues each datagram before sendto returns
    assert [m.time_usec for _, m in first + collect(rx, 5 - len(first))] == [10, 11, 12, 13, 14]
    assert len(first) == 5


def test_tcp_server_and_client_loopback():
    port = free_port(socket.SOCK_STREAM)
    server = link.open_mavlink(f"tcpin:127.0.0.1:{port}")
    client = link.open_mavlink(f"tcp:127.0.0.1:{port}", source_system=9)
    try:
        srx, crx = MavlinkReceiver(server), MavlinkReceiver(client)
        for i in range(5):
            link.send(client, laser(client, 100 + i, range_m=9000.0 + i))
        got = collect(srx, 5)
        assert [(m.time_usec, m.range_m, m.get_srcSystem()) for _, m in got] == [
            (100 + i, 9000.0 + i, 9) for i in range(5)
        ]
        # and back the other way, over the accepted socket
        link.send(server, server.mav.vorcal_los_angles_encode(7, 0.5, -0.25, 1))
        back = collect(crx, 1)
        assert [(m.get_type(), m.azimuth_rad) for _, m in back] == [("VORCAL_LOS_ANGLES", 0.5)]
        assert srx.stats().connected and crx.stats().connected
    finally:
        client.close()
        server.close()


def test_tcp_client_reconnects_after_drop():
    encoder = mod.MAVLink(None, srcSystem=3, srcComponent=1)
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind(("127.0.0.1", 0))
    listener.listen(2)
    port = listener.getsockname()[1]
    conn = link.open_mavlink(f"tcp:127.0.0.1:{port}")
    rx = MavlinkReceiver(conn, reconnect_interval_s=0.05)
    try:
        peer, _ = listener.accept()
        peer.sendall(mod.MAVLink_vorcal_laser_range_message(1, 5000.0, 0.5, 1).pack(encoder))
        assert [m.time_usec for _, m in collect(rx, 1)] == [1]
        peer.close()
        seen: list[bool] = []  # the stats as they were when polling stopped (the next poll may reconnect)
        settle(rx, lambda: seen.append(rx.stats().connected) or not seen[-1])
        assert seen and not seen[-1]
        listener.settimeout(2.0)
        settle(rx, lambda: rx.reconnects > 0)
        peer2, _ = listener.accept()
        peer2.sendall(mod.MAVLink_vorcal_laser_range_message(2, 5001.0, 0.5, 1).pack(encoder))
        assert [m.range_m for _, m in collect(rx, 1)] == [5001.0]
        st = rx.stats()
        assert st.connected and st.reconnects == 1
        peer2.close()
    finally:
        conn.close()
        listener.close()


def test_tlog_source_uses_log_timestamps(tmp_path: Path):
    encoder = mod.MAVLink(None, srcSystem=5, srcComponent=1)
    path = tmp_path / "short.tlog"
    t0 = 1_700_000_000_000_000
    with path.open("wb") as f:
        for i in range(3):
            frame = mod.MAVLink_vorcal_laser_range_message(i, 100.0 + i, 0.5, 1).pack(encoder)
            f.write(struct.pack(">Q", t0 + i * 200_000) + frame)
    conn = link.open_mavlink(str(path))
    try:
        rx = MavlinkReceiver(conn)
        got = rx.poll(0.5)
        assert [m.range_m for _, m in got] == [100.0, 101.0, 102.0]
        assert [round(t - t0 / 1e6, 3) for t, _ in got] == [0.0, 0.2, 0.4]
        assert rx.poll(0.0) == [] and rx.stats().eof
    finally:
        conn.close()


# --------------------------------------------------------------------------------------------
# signing
# --------------------------------------------------------------------------------------------


def test_signing_key_file(tmp_path: Path):
    hex_file = tmp_path / "k.hex"
    hex_file.write_text(KEY.hex().upper() + "\n")
    assert link.load_signing_key(hex_file) == KEY
    phrase = tmp_path / "k.txt"
    phrase.write_text("abc\n")
    # SHA-256("abc"), the FIPS 180-2 test vector: what MAVProxy's "signing setup abc" uses.
    assert link.load_signing_key(phrase).hex() == ("ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad")
    assert link.load_signing_key(phrase) == hashlib.sha256(b"abc").digest()
    empty = tmp_path / "empty"
    empty.write_text("  \n")
    with pytest.raises(LinkError, match="empty"):
        link.load_signing_key(empty)
    with pytest.raises(LinkError, match="no such file"):
        link.load_signing_key(tmp_path / "nope")
    # the key or passphrase given where the path belongs is never echoed
    for secret in (KEY.hex(), "correct-horse-battery-staple"):
        with pytest.raises(LinkError) as info:
            link.load_signing_key(secret)
        assert secret not in str(info.value)
    # 63 (or 65) hex digits: a raw key damaged in copying, not a passphrase
    for n in (63, 65):
        short = tmp_path / f"k{n}"
        short.write_text((KEY.hex() * 2)[:n])
        with pytest.raises(LinkError, match=f"{n} hex digits"):
            link.load_signing_key(short)


def test_signing_config_hides_key():
    cfg = SigningConfig(KEY, allow_unsigned_heartbeat=True)
    for text in (repr(cfg), str(cfg), f"{cfg}", repr([cfg])):
        assert KEY.hex() not in text and repr(KEY) not in text and "hidden" in text
    with pytest.raises(LinkError):
        SigningConfig(b"short")


def test_signed_link_rejects_unsigned_wrong_key_and_replay(udp):
    rx, good, port = udp(rx_signing=SigningConfig(KEY), tx_signing=SigningConfig(KEY))
    unsigned = link.open_mavlink(f"udpout:127.0.0.1:{port}", source_system=43)
    forger = link.open_mavlink(f"udpout:127.0.0.1:{port}", source_system=44, signing=SigningConfig(WRONG_KEY))
    raw = Raw(port)
    try:
        frame = link.send(good, laser(good, 1, range_m=1111.0))
        assert frame[2] & 0x01  # the signed flag
        link.send(unsigned, laser(unsigned, 2, range_m=2222.0))
        link.send(forger, laser(forger, 3, range_m=3333.0))
        raw.send(frame)  # replay of the genuine signed packet
        link.send(good, laser(good, 4, range_m=4444.0))
        got = settle(rx, lambda: rx.stats().accepted + rx.rejects.rejected >= 5)
        assert [m.range_m for _, m in got] == [1111.0, 4444.0]
        assert all(m._signed for _, m in got)
        st = rx.stats()
        assert st.rejects == {"unsigned": 1, "bad_signature": 1, "replay": 1}
        assert st.signing == "on"
        assert st.loss_by_source.keys() == {(42, 191)}  # rejected packets are not "received"
    finally:
        unsigned.close()
        forger.close()
        raw.close()


def test_forged_future_timestamp_does_not_lock_out_genuine_sender(udp):
    rx, good, port = udp(rx_signing=SigningConfig(KEY), tx_signing=SigningConfig(KEY))
    forger = link.open_mavlink(f"udpout:127.0.0.1:{port}", source_system=42)
    try:
        link.send(good, laser(good, 1))
        assert len(collect(rx, 1)) == 1
        # Same (link id, sysid, compid) stream as the genuine sender, wrong key, far-future time.
        forger.setup_signing(
            WRONG_KEY,
            link_id=good.mav.signing.link_id,
            initial_timestamp=good.mav.signing.timestamp + 10**9,
        )
        link.send(forger, laser(forger, 2))
        settle(rx, lambda: rx.rejects["bad_signature"] == 1)
        link.send(good, laser(good, 3))
        assert [m.time_usec for _, m in collect(rx, 1)] == [3]
    finally:
        forger.close()


@pytest.mark.parametrize("allow", [False, True])
def test_unsigned_heartbeat_flag(udp, allow: bool):
    rx, _, port = udp(rx_signing=SigningConfig(KEY, allow_unsigned_heartbeat=allow))
    tx = link.open_mavlink(f"udpout:127.0.0.1:{port}", source_system=50)
    try:
        link.send(tx, tx.mav.heartbeat_encode(6, 8, 0, 0, 4))
        link.send(tx, laser(tx, 1))
        got = settle(rx, lambda: rx.stats().accepted + rx.rejects.rejected >= 2)
        assert [m.get_type() for _, m in got] == (["HEARTBEAT"] if allow else [])
        st = rx.stats()
        assert st.rejects == {"unsigned": 1 if allow else 2}
        assert st.signing == ("on+unsigned-heartbeat" if allow else "on")
        assert (st.heartbeat_age_s is not None) == allow
    finally:
        tx.close()


# --------------------------------------------------------------------------------------------
# garbage
# --------------------------------------------------------------------------------------------


def _recrc(frame: bytearray) -> bytearray:
    """Recompute nothing: used to make frames whose CRC no longer matches."""
    frame[-1] ^= 0xFF
    return frame


def test_garbage_over_udp_is_counted_never_raised(udp):
    rx, tx, port = udp()
    raw = Raw(port)
    rng = random.Random(1234)
    try:
        good = bytearray(link.send(tx, laser(tx, 1, range_m=1234.5)))
        assert [m.range_m for _, m in collect(rx, 1)] == [1234.5]

        unknown = bytearray(good)
        unknown[7:10] = (53099).to_bytes(3, "little")  # an id nobody defines
        bad_flags = bytearray(good)
        bad_flags[2] = 0x80
        cases = {
            "bad_crc_or_frame": [
                bytes(_recrc(bytearray(good))),  # CRC
                bytes(bad_flags),  # unknown incompat flag
                bytes(rng.randrange(0, 0xFD) for _ in range(64)),  # noise without a start byte
            ],
            "bad_length": [bytes(good[:12]), bytes(good[:-3])],  # truncated frames
            "unknown_id": [bytes(unknown)],
        }
        for frames in cases.values():
            for f in frames:
                raw.send(f)
        for _ in range(20):  # random noise, including start bytes and bogus lengths
            raw.send(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
        raw.send(b"")
        link.send(tx, laser(tx, 2, range_m=2345.5))  # still decoded after all that
        got = settle(rx, lambda: rx.stats().accepted >= 2)
        assert [m.range_m for _, m in got] == [2345.5]
        rejects = rx.stats().rejects
        for reason, frames in cases.items():
            assert rejects.get(reason, 0) >= len(frames), (reason, rejects)
        assert set(rejects) <= set(link.REJECT_REASONS)
        assert rx.stats().io_errors == 0
    finally:
        raw.close()


def test_garbage_over_tcp_stream():
    port = free_port(socket.SOCK_STREAM)
    server = link.open_mavlink(f"tcpin:127.0.0.1:{port}")
    client = socket.create_connection(("127.0.0.1", port))
    encoder = mod.MAVLink(None, srcSystem=8, srcComponent=1)
    try:
        rx = MavlinkReceiver(server)
        rng = random.Random(99)
        noise = bytes(rng.randrange(0, 0xFD) for _ in range(500))
        good = mod.MAVLink_vorcal_laser_range_message(5, 4321.5, 0.5, 1).pack(encoder)
        bad = _recrc(bytearray(mod.MAVLink_vorcal_laser_range_message(6, 1.0, 0.5, 1).pack(encoder)))
        # split a good frame across two writes: the stream parser must reassemble it
        client.sendall(noise + bytes(bad) + good[:7])
        rx.poll(0.05)
        client.sendall(good[7:])
        got = collect(rx, 1)
        assert [m.range_m for _, m in got] == [4321.5]
        assert rx.stats().rejects == {"bad_crc_or_frame": 2}
    finally:
        client.close()
        server.close()


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------

NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize(
    ("msg", "reason"),
    [
        (mod.MAVLink_vorcal_laser_range_message(1, 10000.0, 0.5, 1), None),
        (mod.MAVLink_vorcal_laser_range_message(1, NAN, 0.5, 1), "non_finite"),
        (mod.MAVLink_vorcal_laser_range_message(1, INF, 0.5, 1), "non_finite"),
        (mod.MAVLink_vorcal_laser_range_message(1, 10.0, NAN, 1), "non_finite"),
        (mod.MAVLink_vorcal_laser_range_message(1, 0.0, 0.5, 1), "out_of_range"),
        (mod.MAVLink_vorcal_laser_range_message(1, -5.0, 0.5, 1), "out_of_range"),
        (mod.MAVLink_vorcal_laser_range_message(1, 100_001.0, 0.5, 1), "out_of_range"),
        (mod.MAVLink_vorcal_laser_range_message(1, 10.0, 1.5, 1), "out_of_range"),
        (mod.MAVLink_vorcal_los_angles_message(1, 2 * math.pi, -math.pi / 2, 1), None),
        (mod.MAVLink_vorcal_los_angles_message(1, 7.0, 0.0, 1), "out_of_range"),
        (mod.MAVLink_vorcal_los_angles_message(1, 0.0, 1.6, 1), "out_of_range"),
        (mod.MAVLink_vorcal_los_angles_message(1, NAN, 0.0, 1), "non_finite"),
        (mod.MAVLink_vorcal_vor_radial_message(1, 0.0, b"ABC", 108000, -80.0, 1), None),
        (mod.MAVLink_vorcal_vor_radial_message(1, 360.0, b"ABC", 117950, -80.0, 1), None),
        (mod.MAVLink_vorcal_vor_radial_message(1, 360.5, b"ABC", 112000, -80.0, 1), "out_of_range"),
        (mod.MAVLink_vorcal_vor_radial_message(1, -0.1, b"ABC", 112000, -80.0, 1), "out_of_range"),
        (mod.MAVLink_vorcal_vor_radial_message(1, 10.0, b"ABC", 0, -80.0, 1), "out_of_range"),
        (mod.MAVLink_vorcal_vor_radial_message(1, NAN, b"ABC", 112000, -80.0, 1), "non_finite"),
        (mod.MAVLink_vorcal_vor_radial_message(1, 10.0, b"ABC", 112000, -INF, 1), "non_finite"),
        (mod.MAVLink_attitude_message(1, math.pi, -math.pi, 2 * math.pi, 0, 0, 0), None),
        (mod.MAVLink_attitude_message(1, 0.1, 0.2, -math.pi, 0, 0, 0), None),
        (mod.MAVLink_attitude_message(1, 3.5, 0.0, 0.0, 0, 0, 0), "out_of_range"),
        (mod.MAVLink_attitude_message(1, 0.0, 0.0, 6.5, 0, 0, 0), "out_of_range"),
        (mod.MAVLink_attitude_message(1, 0.0, NAN, 0.0, 0, 0, 0), "non_finite"),
        (mod.MAVLink_attitude_message(1, 0.0, 0.0, 0.0, 0, INF, 0), "non_finite"),
        (
            mod.MAVLink_global_position_int_message(1, 599_000_000, 107_000_000, 300_000, 0, 0, 0, 0, 9000),
            None,
        ),
        (
            mod.MAVLink_global_position_int_message(1, 910_000_000, 0, 0, 0, 0, 0, 0, 0),
            "out_of_range",
        ),
        (
            mod.MAVLink_global_position_int_message(1, 0, -1_800_000_001, 0, 0, 0, 0, 0, 0),
            "out_of_range",
        ),
        (
            mod.MAVLink_global_position_int_message(1, 0, 0, 20_000_001, 0, 0, 0, 0, 0),
            "out_of_range",
        ),
        (mod.MAVLink_altitude_message(1, 0, 350.0, 0, 0, 0, 0), None),
        (mod.MAVLink_altitude_message(1, 0, 25000.0, 0, 0, 0, 0), "out_of_range"),
        (mod.MAVLink_altitude_message(1, 0, NAN, 0, 0, 0, 0), "non_finite"),
        (mod.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), None),
        (mod.MAVLink_system_time_message(1_700_000_000_000_000, 5), None),
    ],
)
def test_field_validation(msg, reason):
    assert validate(decoded(msg), ValidatorState()) == reason


def test_time_order_and_duplicates():
    st = ValidatorState()

    def v(t: int, range_m: float = 1000.0, sysid: int = 1, rx: float | None = None) -> str | None:
        m = mod.MAVLink_vorcal_laser_range_message(t, range_m, 0.5, 1)
        return validate(decoded(m, sysid=sysid), st, rx)

    assert v(100) is None
    assert v(100) == "duplicate"
    assert v(100, range_m=1001.0) == "conflict"  # same source, same time, other values
    assert v(99) == "time_backwards"
    assert v(50, sysid=2) is None  # another sender has its own clock
    assert v(200_000_000) is None  # 200 s
    # late packets (less than the margin behind) never pass for a restart, however many
    assert {v(t) for t in range(195_000_000, 195_000_010)} == {"time_backwards"}
    assert st.restarts == 0


def _stamped(mtype: str, t_s: float, sysid: int = 1):
    if mtype == "ATTITUDE":
        m = mod.MAVLink_attitude_message(int(t_s * 1e3), 0.0, 0.0, 0.0, 0, 0, 0)
    elif mtype == "GLOBAL_POSITION_INT":
        m = mod.MAVLink_global_position_int_message(int(t_s * 1e3), 0, 0, 0, 0, 0, 0, 0, 0)
    else:
        m = mod.MAVLink_vorcal_vor_radial_message(int(t_s * 1e6), 10.0, b"KJE", 112300, -70.0, 1)
    return decoded(m, sysid=sysid)


def test_a_new_streams_first_packet_is_judged_against_the_senders_clock():
    st = ValidatorState()
    assert validate(_stamped("ATTITUDE", 1000.0), st, 0.0) is None
    assert validate(_stamped("GLOBAL_POSITION_INT", 1000.1), st, 0.0) is None
    # a VOR stream's first packet, a day ahead or an hour behind the aircraft's clock
    assert validate(_stamped("VORCAL_VOR_RADIAL", 87_400.0), st, 0.1) == "time_jump"
    assert validate(_stamped("VORCAL_VOR_RADIAL", 1000.05), st, 0.1) is None  # on the clock
    assert validate(_stamped("VORCAL_VOR_RADIAL", 100.0), st, 0.2) == "time_backwards"


def test_a_jump_needs_several_streams_over_seconds_with_the_old_clock_silent():
    st = ValidatorState()
    rx = 0.0
    for k in range(10):
        assert validate(_stamped("ATTITUDE", 1000.0 + 0.1 * k), st, rx := rx + 0.1) is None
    # two packets, even from two streams, do not move the clock (the old guard took the second
    # as confirming the first)
    assert validate(_stamped("ATTITUDE", 90_000.0), st, rx := rx + 0.01) == "time_jump"
    assert validate(_stamped("GLOBAL_POSITION_INT", 90_000.1), st, rx := rx + 0.01) == "time_jump"
    # a forger sending for seconds cannot either, while the aircraft keeps talking on the old clock
    for k in range(50):
        assert validate(_stamped("ATTITUDE", 90_000.2 + 0.1 * k), st, rx := rx + 0.05) == "time_jump"
        assert validate(_stamped("GLOBAL_POSITION_INT", 1001.0 + 0.1 * k), st, rx + 0.001) is None
    assert st.jumps == 0
    # a real restart: the old clock falls silent and every stream agrees on the new one
    t_new = 20.0
    results = []
    for k in range(40):
        results.append(validate(_stamped("ATTITUDE", t_new + 0.1 * k), st, rx := rx + 0.1))
        results.append(validate(_stamped("GLOBAL_POSITION_INT", t_new + 0.1 * k + 0.05), st, rx + 0.01))
    first_ok = results.index(None)
    assert set(results[:first_ok]) == {"time_backwards"} and set(results[first_ok:]) == {None}
    assert 1.0 <= first_ok * 0.05 <= 1.2  # about confirm_s of data lost, no more
    assert st.restarts == 1 and st.rebased[-1][0] == 1


def test_validator_state_is_bounded_under_a_flood_of_stream_keys():
    st = ValidatorState()
    for sysid in range(1, 256):
        for comp in range(0, 40):
            for f in (20, 12, 10):
                m = mod.MAVLink_vorcal_filter_status_message(1000 + comp, f, 0.1, 1, 1, 1, 0, 1, 0)
                validate(decoded(m, sysid=sysid, compid=comp), st, 0.0)
    assert len(st.streams) <= st.max_streams and len(st.clocks) <= st.max_senders
    assert st.evicted > 0


def test_profile_points_are_ordered_per_bin_and_filter():
    st = ValidatorState()

    def v(filter_states: int, bin_index: int, t: int) -> str | None:
        m = mod.MAVLink_vorcal_profile_point_message(t, filter_states, 10.0, 0.1, 0.05, bin_index, 3)
        return validate(decoded(m), st)

    assert v(20, 1, 100) is None
    assert v(20, 2, 50) is None  # another bin, older sample: fine
    assert v(12, 1, 10) is None  # another filter
    assert v(20, 1, 90) == "time_backwards"


def test_validation_over_the_wire(udp):
    rx, tx, _ = udp()
    link.send(tx, laser(tx, 10, range_m=NAN))
    link.send(tx, laser(tx, 11, range_m=500.0))
    link.send(tx, laser(tx, 9, range_m=600.0))
    again = laser(tx, 12, range_m=700.0)
    link.send(tx, again)
    link.send(tx, laser(tx, 12, range_m=700.0))  # new seq, same time and payload
    link.send(tx, tx.mav.vorcal_los_angles_encode(1, 0.0, 3.0, 1))
    got = settle(rx, lambda: rx.stats().accepted + rx.rejects.rejected >= 6)
    assert [m.range_m for _, m in got] == [500.0, 700.0]
    assert rx.stats().rejects == {
        "non_finite": 1,
        "time_backwards": 1,
        "duplicate": 1,
        "out_of_range": 1,
    }


# --------------------------------------------------------------------------------------------
# sequence gaps
# --------------------------------------------------------------------------------------------


def test_sequence_gap_loss_counting(udp):
    rx, tx, _ = udp()
    t = iter(range(1, 1000))
    for seq in (250, 251, 253, 254, 2, 3):  # missing 252, then 255, 0, 1 across the wrap
        tx.mav.seq = seq
        link.send(tx, laser(tx, next(t)))
    other = link.open_mavlink(f"udpout:127.0.0.1:{_port_of(rx)}", source_system=77)
    try:
        for seq in (10, 20):  # another sender's gaps are its own
            other.mav.seq = seq
            link.send(other, laser(other, next(t)))
        assert len(collect(rx, 6)) == 6  # the other sender's aircraft messages are refused, but
        settle(rx, lambda: rx.stats().rejects.get("other_source") == 2)  # their sequence counts
        st = rx.stats()
        assert st.other_sources == {(77, 191): 2} and st.source == "42"
        assert st.packets_received == 8
        assert st.packets_lost == 4 + 9
        assert st.loss_by_source[(42, 191)] == pytest.approx(4 / 10)
        assert st.loss_by_source[(77, 191)] == pytest.approx(9 / 11)
        assert st.loss_fraction == pytest.approx(13 / 21)
    finally:
        other.close()


def _port_of(rx: MavlinkReceiver) -> int:
    return rx.conn.port.getsockname()[1]


def test_rates_and_forward(udp):
    rx, tx, port = udp()
    rx2, _, port2 = udp()
    out = link.open_mavlink(f"udpout:127.0.0.1:{port2}")
    try:
        for i in range(10):
            link.send(tx, laser(tx, i + 1))
        got = collect(rx, 10)
        assert 0 < rx.stats().rates_hz["VORCAL_LASER_RANGE"] <= 10.0
        for _, m in got:
            link.forward(out, m)  # verbatim: original sysid and seq survive
        fwd = collect(rx2, 10)
        assert [m.get_srcSystem() for _, m in fwd] == [42] * 10
        assert [m.get_seq() for _, m in fwd] == [m.get_seq() for _, m in got]
    finally:
        out.close()


def test_udp_alias_direction_and_error_base():
    from vorcal_link.errors import VorcalError

    assert issubclass(LinkError, VorcalError)
    port = free_port()
    rx_conn = link.open_mavlink(f"udp:127.0.0.1:{port}")  # like MAVProxy: udp means udpin
    tx = link.open_mavlink(f"udp:127.0.0.1:{port}", input=False)  # mavutil's legacy udpout
    try:
        rx = MavlinkReceiver(rx_conn)
        link.send(tx, laser(tx, 1, range_m=321.5))
        assert [m.range_m for _, m in collect(rx, 1)] == [321.5]
    finally:
        tx.close()
        rx_conn.close()
