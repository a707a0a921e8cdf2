"""MAVLink link layer: connection strings, connections, signing and the receive loop.

Bytes from a socket, serial port or tlog become decoded, authenticated (when signing is on)
messages here; :mod:`vorcal_link.validate` then checks their fields and time, and
:mod:`vorcal_link.source` which aircraft they come from, so the pipeline downstream can assume
every message it gets is in range, in time order and from one aircraft. Whatever is dropped is
counted by reason, never raised. No UI or simulator imports: the CLI, the gateway and the
simulator all build on this module.
"""

from __future__ import annotations

import errno
import hashlib
import re
import select
import selectors
import socket
import struct
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vorcal_link import asv_sdr, dialect
from vorcal_link.errors import VorcalError
from vorcal_link.loss import LossCounter
from vorcal_link.source import SourcePolicy
from vorcal_link.validate import REJECT_REASONS, RejectCounter, ValidatorState, screen, screen_released, validate

__all__ = [
    "REJECT_REASONS",
    "ConnectionSpec",
    "LinkError",
    "LinkStats",
    "MavlinkReceiver",
    "RejectCounter",
    "SigningConfig",
    "SourcePolicy",
    "ValidatorState",
    "apply_signing",
    "forward",
    "load_signing_key",
    "open_mavlink",
    "parse_connection",
    "screen",
    "send",
    "validate",
]


class LinkError(VorcalError):
    """A link problem worth one line to the user (bad connection string, port in use, ...)."""


# --------------------------------------------------------------------------------------------
# Connection strings
# --------------------------------------------------------------------------------------------

KINDS = ("udpin", "udpout", "tcp", "tcpin", "serial", "tlog", "mcap")
UDP_RCVBUF = 8 * 1024 * 1024
TCP_RCVBUF = 128 * 1024
DEFAULT_BAUD = 57600  # MAVProxy's default for serial masters
_NET_PREFIXES = ("udpin", "udpout", "udp", "tcpin", "tcp")
_LISTENING = ("udpin", "tcpin")
_HELP = (
    "expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, "
    "DEVICE,BAUD, or a .tlog/.mcap file"
)


@dataclass(frozen=True)
class ConnectionSpec:
    """A parsed connection string. host/port for sockets, path (+baud) for serial and files."""

    kind: str
    host: str | None = None
    port: int | None = None
    path: str | None = None
    baud: int | None = None

    @property
    def url(self) -> str:
        """Canonical form, accepted back by parse_connection."""
        if self.kind in ("udpin", "udpout", "tcp", "tcpin"):
            return f"{self.kind}:{self.host}:{self.port}"
        if self.kind == "serial":
            return f"{self.path},{self.baud}"
        return str(self.path)

    @property
    def is_file(self) -> bool:
        return self.kind in ("tlog", "mcap")

    def __str__(self) -> str:
        return self.url


def _parse_port(text: str, url: str) -> int:
    if not text.isdigit() or not 1 <= int(text) <= 65535:
        raise LinkError(f"bad port {text!r} in {url!r} (1..65535)")
    return int(text)


def _parse_baud(text: str, url: str) -> int:
    if not text.isdigit() or not 50 <= int(text) <= 20_000_000:
        raise LinkError(f"bad baud rate {text!r} in {url!r}")
    return int(text)


def _looks_like_serial(device: str) -> bool:
    return device.startswith("/dev/") or re.fullmatch(r"(?i)com\d+", device) is not None


def parse_connection(url: str) -> ConnectionSpec:
    """Parse a MAVProxy-style connection string; raise LinkError saying what is wrong.

    ``udp:`` is an alias of ``udpin:`` (as MAVProxy's --master treats it). IPv6 is not
    supported because pymavlink splits addresses on ':'.
    """
    text = url.strip()
    if not text:
        raise LinkError("empty connection string")
    lower = text.lower()
    # Files first: a Windows path such as C:\logs\a.tlog contains a colon.
    for suffix in ("tlog", "mcap"):
        if lower.endswith("." + suffix):
            return ConnectionSpec(kind=suffix, path=text)
    prefix, sep, rest = text.partition(":")
    if sep and prefix.lower() in _NET_PREFIXES:
        kind = prefix.lower()
        kind = "udpin" if kind == "udp" else kind
        host, sep2, port_text = rest.rpartition(":")
        if not sep2:
            raise LinkError(f"missing port in {url!r} (expected {kind}:HOST:PORT)")
        if ":" in host or host.startswith("["):
            raise LinkError(f"bad host {host!r} in {url!r} (IPv6 is not supported)")
        if not host:
            if kind not in _LISTENING:
                raise LinkError(f"missing host in {url!r} (expected {kind}:HOST:PORT)")
            host = "0.0.0.0"
        if any(c.isspace() for c in host):
            raise LinkError(f"bad host {host!r} in {url!r}")
        return ConnectionSpec(kind=kind, host=host, port=_parse_port(port_text, url))
    # Serial: DEVICE,BAUD or DEVICE:BAUD or a bare device (default baud).
    device, sep, baud_text = text.rpartition(",")
    if sep:
        if not device:
            raise LinkError(f"missing serial device in {url!r}")
        return ConnectionSpec(kind="serial", path=device, baud=_parse_baud(baud_text, url))
    device, sep, baud_text = text.rpartition(":")
    # /dev/serial/by-path names contain colons; a tail with '.', '-' or '/' is part of the path.
    if sep and device and not re.search(r"[./-]", baud_text):
        if _looks_like_serial(device):
            return ConnectionSpec(kind="serial", path=device, baud=_parse_baud(baud_text, url))
        if baud_text.isdigit():
            kind, sep3, _ = device.partition(":")
            if sep3 and re.fullmatch(r"[A-Za-z]+", kind):  # udpot:HOST:PORT, a misspelt kind
                raise LinkError(f"unknown connection kind {kind!r} in {url!r} "
                                "(udpin, udpout, udp, tcp, tcpin)")
            raise LinkError(
                f"unrecognised connection string {url!r}: for UDP write udpin:{device}:{baud_text}"
            )
    if _looks_like_serial(text):
        return ConnectionSpec(kind="serial", path=text, baud=DEFAULT_BAUD)
    raise LinkError(f"unrecognised connection string {url!r} ({_HELP})")


# --------------------------------------------------------------------------------------------
# Signing
# --------------------------------------------------------------------------------------------

_HEARTBEAT_ID = 0


@dataclass(frozen=True, repr=False)
class SigningConfig:
    """MAVLink 2 signing settings. The key never appears in repr() or str()."""

    key: bytes
    sign_outgoing: bool = True
    allow_unsigned_heartbeat: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes) or len(self.key) != 32:
            raise LinkError("signing key must be 32 bytes")

    def __repr__(self) -> str:
        return (
            f"SigningConfig(key=<hidden>, sign_outgoing={self.sign_outgoing}, "
            f"allow_unsigned_heartbeat={self.allow_unsigned_heartbeat})"
        )

    __str__ = __repr__


def load_signing_key(path: str | Path) -> bytes:
    """Read a signing key file: 64 hex digits (the raw key) or a passphrase.

    A passphrase is hashed with SHA-256 of its UTF-8 bytes, as MAVProxy's ``signing setup``
    does (MAVProxy encodes as ASCII and takes one word, so for interoperability use an ASCII
    passphrase without spaces). Surrounding whitespace and the trailing newline are ignored.
    """
    p = Path(path)
    # the name is never echoed: a key or passphrase given where the file path belongs would be
    try:
        text = p.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        raise LinkError("--signing-key: no such file (give the path of a key file, not the key)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise LinkError(f"--signing-key: cannot read the key file ({exc.__class__.__name__})") from None
    if not text:
        raise LinkError("--signing-key: the key file is empty")
    hex_text = text[2:] if text[:2].lower() == "0x" else text
    if re.fullmatch(r"[0-9a-fA-F]{64}", hex_text):
        return bytes.fromhex(hex_text)
    if re.fullmatch(r"[0-9a-fA-F]{56,72}", hex_text):
        # almost a raw key: a digit lost or added in copying, not a passphrase
        raise LinkError(f"--signing-key: the key file holds {len(hex_text)} hex digits; a raw key has 64")
    return hashlib.sha256(text.encode("utf-8")).digest()


def _signature_valid(key: bytes, frame: bytes) -> bool:
    """True if a signed MAVLink 2 frame carries a correct signature for key (timestamp aside)."""
    return hashlib.sha256(key + frame[:-6]).digest()[:6] == frame[-6:]


SIGNING_EPOCH_UNIX = 1_420_070_400  # 2015-01-01 00:00 UTC: MAVLink's signing timestamps count from here
SIGNING_AHEAD_S = 10.0
"""How far ahead of this computer's clock a signing timestamp may be before it needs evidence."""
SIGNING_CONFIRM_S = 1.0
SIGNING_CONFIRM_PACKETS = 3


@dataclass
class AheadGuard:
    """Keeps one signed packet stamped far ahead from locking the genuine sender out.

    MAVLink 2 refuses a signed packet that is not newer than the last one of its
    (link id, system, component) stream, and pymavlink also moves its own timestamp to the
    newest one it accepted. One correctly signed packet stamped months ahead (a sender with a
    clock set wrong, a recording of such a sender replayed) would then make every genuine
    packet a replay until restart. So a signing timestamp more than ``SIGNING_AHEAD_S`` ahead of
    this computer's clock (plus any offset adopted before) is refused as ``signing_ahead`` and
    not stored, unless it is confirmed as the time rule confirms a clock jump: correctly signed
    packets ahead for ``SIGNING_CONFIRM_S`` of receive time, at least ``SIGNING_CONFIRM_PACKETS``
    of them, their timestamps moving forward, and no in-bound signed packet accepted meanwhile.
    Then the offset is adopted (this computer's clock was behind, or the genuine sender's
    ahead) and counted in ``confirmed``. A forger with the key has to silence the genuine sender.
    """

    ahead_s: float = SIGNING_AHEAD_S
    confirm_s: float = SIGNING_CONFIRM_S
    confirm_packets: int = SIGNING_CONFIRM_PACKETS
    offset: int = 0  # adopted, in signing units (10 us)
    confirmed: list[float] = field(default_factory=list)  # adopted offsets, s (the caller may take them)
    refused: int = 0
    clock: Callable[[], float] = time.time
    _since: float | None = None  # monotonic time of the first packet of the current candidate
    _count: int = 0
    _last_ts: int = 0
    _last_sig: bytes = b""

    def now_ts(self) -> int:
        return int((self.clock() - SIGNING_EPOCH_UNIX) * 100_000) + self.offset

    def judge(self, key: bytes, msgbuf: bytearray) -> bool:
        """True if the frame's signing timestamp may go to pymavlink's check."""
        tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        ts = tlow + (thigh << 32)
        now = self.now_ts()
        if ts <= now + self.ahead_s * 100_000:
            return True
        if not _signature_valid(key, bytes(msgbuf)):
            return True  # not ours to judge: pymavlink refuses it as a bad signature
        mono = time.monotonic()
        if self._since is None or ts <= self._last_ts:
            self._since, self._count = mono, 0  # a new candidate (or one going backwards: start again)
        self._count += 1
        self._last_ts = ts
        if self._count >= self.confirm_packets and mono - self._since >= self.confirm_s:
            self.offset += ts - now
            self.confirmed.append((ts - now) / 100_000)
            del self.confirmed[:-16]
            self._since = None
            return True
        self.refused += 1
        self._last_sig = bytes(msgbuf[-6:])
        return False

    def accepted_in_bound(self) -> None:
        self._since = None  # the current clock is alive: what was ahead was no new clock

    def refused_frame(self, frame: bytes) -> bool:
        """True if ``frame`` is the one this guard refused last (for the reject reason)."""
        return bool(self._last_sig) and frame[-6:] == self._last_sig


def signing_guard(conn: Any) -> AheadGuard | None:
    """The connection's :class:`AheadGuard` (None when it does not verify signatures)."""
    return getattr(getattr(getattr(conn, "mav", None), "signing", None), "vorcal_guard", None)


def _harden_signature_check(mav: Any) -> None:
    """Stop a forged or far-ahead packet from advancing a stream's replay timestamp.

    pymavlink 2.4.50 stores the packet's timestamp for its (link, sysid, compid) stream before
    it compares the signature, so one packet with a wrong key and a far-future timestamp would
    make every later genuine packet look like a replay. We undo that store on failure. A
    correctly signed packet far ahead goes through the :class:`AheadGuard` first (one per
    signing state, so every parser of a link shares it).
    """
    if getattr(mav, "_vorcal_hardened", False):
        return
    original = mav.check_signature
    signing = mav.signing
    if getattr(signing, "vorcal_guard", None) is None:
        signing.vorcal_guard = AheadGuard()
    guard: AheadGuard = signing.vorcal_guard

    def check_signature(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        if not guard.judge(bytes(signing.secret_key), msgbuf):
            return False
        streams = signing.stream_timestamps
        key = (msgbuf[-13], src_system, src_component)
        before = streams.get(key)
        ok = bool(original(msgbuf, src_system, src_component))
        if not ok:
            if before is None:
                streams.pop(key, None)
            else:
                streams[key] = before
        else:
            guard.accepted_in_bound()
        return ok

    mav.check_signature = check_signature
    mav._vorcal_hardened = True


def apply_signing(conn: Any, cfg: SigningConfig) -> None:
    """Turn on signing for a mavutil connection.

    The unsigned-packet callback is always installed (even when it refuses everything) because
    pymavlink only counts refused unsigned packets when there is a callback. Note that pymavlink
    also asks this callback about packets whose signature failed, so an allowed HEARTBEAT is
    accepted whether it is unsigned or badly signed.
    """
    allow_hb = cfg.allow_unsigned_heartbeat

    def allow_unsigned(_mav: Any, msg_id: int) -> bool:
        return allow_hb and msg_id == _HEARTBEAT_ID

    conn.setup_signing(
        cfg.key, sign_outgoing=cfg.sign_outgoing, allow_unsigned_callback=allow_unsigned
    )
    _harden_signature_check(conn.mav)


def signing_status(conn: Any) -> str:
    """Short human description of the connection's signing state (never the key)."""
    signing = getattr(getattr(conn, "mav", None), "signing", None)
    if signing is None or signing.secret_key is None:
        return "off"
    status = "on" if signing.sign_outgoing else "verify-only"
    cb = signing.allow_unsigned_callback
    try:
        if cb is not None and cb(conn.mav, _HEARTBEAT_ID):
            status += "+unsigned-heartbeat"
    except Exception:  # a foreign callback; its answer is only cosmetic here
        pass
    return status


# --------------------------------------------------------------------------------------------
# Opening connections and sending
# --------------------------------------------------------------------------------------------


def open_mavlink(
    url: str,
    *,
    source_system: int = 255,
    source_component: int = 191,
    signing: SigningConfig | None = None,
    input: bool = True,
) -> Any:
    """Open a pymavlink connection speaking the vorcal dialect (MAVLink 2).

    ``input`` only matters for the ``udp:`` alias: False makes it udpout, as in mavutil.
    TCP clients are opened without pymavlink's autoreconnect (which blocks and prints);
    MavlinkReceiver reconnects instead. ``.mcap`` files belong to the logs module.
    """
    spec = parse_connection(url)
    if url.strip().lower().startswith("udp:") and not input:
        spec = ConnectionSpec(kind="udpout", host=spec.host, port=spec.port)
    if spec.kind == "mcap":
        raise LinkError(f"{Path(str(spec.path)).name!r}: MCAP files are read by the logs module")
    if not (1 <= source_system <= 255 and 0 <= source_component <= 255):
        raise LinkError(f"bad source id {source_system}/{source_component}")
    dialect.load()
    from pymavlink import mavutil

    common: dict[str, Any] = {
        "source_system": source_system,
        "source_component": source_component,
        "dialect": dialect.DIALECT_NAME,
    }
    if spec.kind == "udpin":
        _check_udp_port_free(spec)
    try:
        if spec.kind in ("udpin", "udpout", "tcpin"):
            conn = mavutil.mavlink_connection(f"{spec.kind}:{spec.host}:{spec.port}", **common)
        elif spec.kind == "tcp":
            conn = mavutil.mavlink_connection(
                f"tcp:{spec.host}:{spec.port}", autoreconnect=False, retries=1, **common
            )
        elif spec.kind == "serial":
            conn = mavutil.mavlink_connection(
                str(spec.path), baud=spec.baud or DEFAULT_BAUD, **common
            )
        else:  # tlog
            path = Path(str(spec.path))
            if not path.is_file():
                raise LinkError(f"no such log file: {path.name!r}")
            conn = mavutil.mavlink_connection(str(path), **common)
    except LinkError:
        raise
    except ImportError as exc:
        raise LinkError(f"cannot open {spec.url!r}: {exc} (serial links need pyserial)") from None
    except Exception as exc:  # socket, serial and mmap errors: one line for the user
        raise LinkError(f"cannot open {spec.url!r}: {exc}") from None
    try:
        if spec.kind in ("udpin", "udpout"):
            # a burst (a log replayed fast, a busy host) must queue in the kernel, not be dropped
            conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF)
        elif spec.kind in ("tcp", "tcpin"):
            # TCP never drops; a bounded window makes a fast sender wait instead of filling
            # megabytes of kernel buffer that the dashboard would then be seconds behind
            sock = conn.listen if spec.kind == "tcpin" else conn.port
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, TCP_RCVBUF)
    except (OSError, AttributeError):
        pass
    if signing is not None:
        apply_signing(conn, signing)
    return conn


def _check_udp_port_free(spec: ConnectionSpec) -> None:
    """pymavlink binds udpin with SO_REUSEADDR, so a second listener on a taken port starts
    and hears nothing (or half). Binding once without it finds out."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((spec.host, spec.port))
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise LinkError(f"UDP port {spec.port} is in use (another vorcal live, MAVProxy, a ground "
                            "station?); pick another port or stop the other listener") from None
        raise LinkError(f"cannot open {spec.url!r}: {exc.strerror}") from None
    finally:
        probe.close()


def send(conn: Any, msg: Any) -> bytes:
    """Pack msg as our system (sequence number, signing) and write it; return the bytes sent."""
    conn.mav.send(msg)
    return bytes(msg.get_msgbuf())


def forward(conn: Any, msg_or_frame: Any) -> None:
    """Write a received frame unchanged (original sysid, seq and signature) to another link."""
    frame = (
        msg_or_frame if isinstance(msg_or_frame, (bytes, bytearray)) else msg_or_frame.get_msgbuf()
    )
    conn.write(bytes(frame))


# --------------------------------------------------------------------------------------------
# Receiving
# --------------------------------------------------------------------------------------------


@dataclass
class LinkStats:
    """Snapshot of link health for the dashboard and the run report."""

    rates_hz: dict[str, float]
    counts: dict[str, int]
    heartbeat_age_s: float | None
    packets_received: int
    packets_lost: int
    loss_fraction: float
    loss_by_source: dict[tuple[int, int], float]
    accepted: int
    rejects: dict[str, int]
    signing: str
    connected: bool
    reconnects: int
    sender_restarts: int
    io_errors: int
    eof: bool
    source: str = "-"  # the aircraft locked on (source policy)
    other_sources: dict[tuple[int, int], int] = field(default_factory=dict)  # aircraft messages refused, by source
    clock_rebases: int = 0  # confirmed time-base moves (restarts and jumps) of any sender
    clients: int = 0  # tcpin: clients connected now
    clients_refused: int = 0  # tcpin: connections closed at once (the client cap was reached)
    idle_clients_dropped: int = 0  # tcpin: clients closed for sending nothing accepted


@dataclass
class _TcpClient:
    """One connection to a tcpin link: its own parser, so clients' byte streams never mix."""

    sock: socket.socket
    mav: Any
    last_ok: float  # monotonic time of its last accepted message (connect time before the first)


def _classify_bad_data(msg: Any, signing: Any) -> str:
    """Map pymavlink's BAD_DATA reason text onto our short reject reasons."""
    reason = str(getattr(msg, "reason", "") or "")
    if reason.startswith("Invalid signature"):
        frame = bytes(getattr(msg, "data", b"") or b"")
        signed = len(frame) >= 25 and frame[0] == 0xFD and bool(frame[2] & 0x01)
        if not signed:
            return "unsigned"
        key = getattr(signing, "secret_key", None)
        if key is None or not _signature_valid(bytes(key), frame):
            return "bad_signature"
        guard = getattr(signing, "vorcal_guard", None)
        if guard is not None and guard.refused_frame(frame):
            return "signing_ahead"
        return "replay"  # a correct signature that was still refused failed the timestamp test
    if "length" in reason.lower():
        return "bad_length"
    return "bad_crc_or_frame"


TCP_MAX_CLIENTS = 8
TCP_IDLE_S = 300.0  # long: a sender may connect, then compute (a simulator) or stall a while
TCP_EVICT_S = 3.0


class MavlinkReceiver:
    """Read, decode, authenticate and validate messages from a mavutil connection.

    poll() returns only accepted messages, each with its receive time (wall clock for live
    links, the log's timestamp for tlogs); everything else is counted in ``rejects``. It never
    raises on bad input. A TCP client link that drops is reconnected from poll(), at most once
    per ``reconnect_interval_s``, without blocking for longer than the poll timeout allows.

    A ``tcpin`` link serves up to ``max_clients`` clients at once, each with its own parser;
    all of them go through the same validation and source policy, so which client carries the
    aircraft does not matter and a client that sends nothing delays no one. A client with no
    accepted message for ``tcp_idle_s`` is closed; when the cap is reached, a newcomer takes
    the place of the longest-silent client if that one has been silent ``tcp_evict_s``, and is
    refused (counted) otherwise. "Silent" means no *accepted* message: garbage keeps no slot.

    ``urgent`` message types end a poll at the read that brought them, however much more is
    waiting, so the caller can act on them at once (the gateway: a laser shot).
    """

    def __init__(
        self,
        conn: Any,
        *,
        types: Iterable[str] | None = None,
        check_fields: bool = True,
        rate_window_s: float = 5.0,
        reconnect_interval_s: float = 1.0,
        max_batch: int = 20000,
        clock: Callable[[], float] = time.time,
        source: SourcePolicy | None = None,
        tcp_idle_s: float = TCP_IDLE_S,
        tcp_evict_s: float = TCP_EVICT_S,
        max_clients: int = TCP_MAX_CLIENTS,
        urgent: Iterable[str] = (),
    ) -> None:
        dialect.load()
        from pymavlink import mavutil

        self.conn = conn
        self.types = frozenset(types) if types is not None else None
        self.check_fields = check_fields
        self.rate_window_s = rate_window_s
        self.reconnect_interval_s = reconnect_interval_s
        self.max_batch = max_batch
        # poll returns as soon as a read brings one of these: a burst behind it (a simulator
        # catching up, a TCP backlog) is read after the caller has processed it, not before
        self.urgent = frozenset(urgent)
        self.clock = clock
        self.rejects = RejectCounter()
        self.validator = ValidatorState()
        self.source = SourcePolicy() if source is None else source
        self.reconnects = 0
        self.tcp_idle_s = tcp_idle_s
        self.tcp_evict_s = tcp_evict_s
        self.max_clients = max_clients
        self.idle_clients_dropped = 0
        self.clients_refused = 0
        self._clients: dict[int, _TcpClient] = {}  # tcpin: by file descriptor
        self._selector: selectors.BaseSelector | None = None
        self.io_errors = 0
        self.eof = False
        self.delivered = 0  # messages poll() has returned
        self._is_udp = isinstance(conn, mavutil.mavudp)
        self._is_tcp = isinstance(conn, mavutil.mavtcp)
        self._is_tcpin = isinstance(conn, mavutil.mavtcpin)
        self._is_file = isinstance(conn, mavutil.mavlogfile)
        if self._is_tcpin:
            conn.listen.listen(max_clients)  # pymavlink's backlog of 1 would turn clients away
            self._selector = selectors.DefaultSelector()
            self._selector.register(conn.listen, selectors.EVENT_READ)
        self._next_reconnect = 0.0
        self._deadline = 0.0
        self._now = 0.0
        self._times: dict[str, deque[float]] = {}
        self._first_seen: dict[str, float] = {}
        self._last_heartbeat: float | None = None
        self.loss = LossCounter()
        self._inner_mav = dialect.load().MAVLink(None)  # decodes asv-soft wrapped frames

    # -- public ---------------------------------------------------------------------------

    def poll(self, timeout: float = 0.0) -> list[tuple[float, Any]]:
        """Wait up to timeout seconds for accepted messages; return all that are available."""
        deadline = self._deadline = time.monotonic() + max(0.0, timeout)
        out: list[tuple[float, Any]] = []
        while True:
            try:
                self._drain(out)
            except Exception:  # an unexpected parser or OS failure must not kill the caller
                self.io_errors += 1
                self._reset_parser()
            remaining = deadline - time.monotonic()
            if out or remaining <= 0 or self.eof:
                self.delivered += len(out)
                return out
            self._wait(remaining)

    def stats(self) -> LinkStats:
        now = self._now if self._is_file else self.clock()
        rates: dict[str, float] = {}
        for mtype, times in self._times.items():
            self._prune(times, now)
            # At least 1 s, so the first few messages do not read as a huge rate.
            span = min(self.rate_window_s, max(now - self._first_seen[mtype], 1.0))
            rates[mtype] = len(times) / span if times else 0.0
        received, lost = self.loss.received(), self.loss.lost()
        by_source = self.loss.by_source()
        return LinkStats(
            rates_hz=rates,
            counts=dict(self.rejects.accepted_by_type),
            heartbeat_age_s=None if self._last_heartbeat is None else now - self._last_heartbeat,
            packets_received=received,
            packets_lost=lost,
            loss_fraction=lost / (lost + received) if lost + received else 0.0,
            loss_by_source=by_source,
            accepted=self.rejects.accepted,
            rejects=self.rejects.as_dict(),
            signing=signing_status(self.conn),
            connected=self.connected,
            reconnects=self.reconnects,
            sender_restarts=self.validator.restarts,
            io_errors=self.io_errors,
            eof=self.eof,
            source=self.source.describe(),
            other_sources=dict(self.source.others),
            clock_rebases=self.validator.restarts + self.validator.jumps,
            clients=len(self._clients),
            clients_refused=self.clients_refused,
            idle_clients_dropped=self.idle_clients_dropped,
        )

    @property
    def last_heartbeat(self) -> float | None:
        """Receive time of the aircraft's last HEARTBEAT (None before the first)."""
        return self._last_heartbeat

    @property
    def connected(self) -> bool:
        if self._is_tcpin:
            return bool(self._clients)
        if self._is_tcp:
            return getattr(self.conn, "port", None) is not None
        return not self.eof

    def close(self) -> None:
        for fd in list(self._clients):
            self._drop_client(fd)
        if self._selector is not None:
            self._selector.close()
            self._selector = None
        try:
            self.conn.close()
        except Exception:
            pass

    # -- reading --------------------------------------------------------------------------

    def _drain(self, out: list[tuple[float, Any]]) -> None:
        if self._is_file:
            self._drain_file(out)
            return
        if self._is_tcpin:
            self._drain_tcpin(out)
            return
        budget = self.max_batch
        while budget > 0:
            data = self._read_chunk()
            if not data:
                return
            budget -= 1
            t = self.clock()
            self._now = t
            try:
                msgs = self.conn.mav.parse_buffer(data) or []
            except Exception:
                self.rejects.reject("bad_crc_or_frame")
                self._reset_parser()
                continue
            n0 = len(out)
            for m in msgs:
                self._handle(t, m, out)
            if self._is_udp and self.conn.mav.buf_len() > 0:
                # A datagram ended inside a frame: drop the stub so it cannot swallow the next
                # datagram's packets.
                self.rejects.reject("bad_length")
                self._reset_parser()
            if self._brought_urgent(out, n0):
                return

    def _drain_file(self, out: list[tuple[float, Any]]) -> None:
        for _ in range(self.max_batch):
            m = self.conn.recv_msg()
            if m is None:
                self.eof = True
                return
            t = float(getattr(m, "_timestamp", 0.0) or 0.0)
            self._now = t
            self._handle(t, m, out)

    def _brought_urgent(self, out: list[tuple[float, Any]], n0: int) -> bool:
        """Did the messages accepted since ``out[n0]`` include an ``urgent`` type?"""
        urgent = self.urgent
        return bool(urgent) and any(m.get_type() in urgent for _, m in out[n0:])

    def _read_chunk(self) -> bytes:
        """One datagram (UDP) or whatever bytes are waiting (TCP, serial); b'' if none."""
        conn = self.conn
        if self._is_udp:
            try:
                data = conn.recv()
            except OSError:
                self.io_errors += 1
                return b""
            return bytes(data) if data else b""
        if self._is_tcp:
            return self._read_tcp_client()
        try:
            data = conn.recv(65536)
        except OSError:
            self.io_errors += 1
            return b""
        return bytes(data) if data else b""

    def _read_tcp_client(self) -> bytes:
        conn = self.conn
        if conn.port is None:
            self._try_reconnect()
            if conn.port is None:
                return b""
        try:
            data = conn.port.recv(65536)
        except BlockingIOError:
            return b""
        except OSError:
            self._drop_tcp()
            return b""
        if not data:  # orderly shutdown by the peer
            self._drop_tcp()
        return data

    def _drain_tcpin(self, out: list[tuple[float, Any]]) -> None:
        """Accept whoever waits, then read every client until none has bytes left (or the
        batch budget is spent), each through its own parser; close the idle ones."""
        self._accept_clients()
        budget = self.max_batch
        while budget > 0:
            got = False
            for fd, client in list(self._clients.items()):
                try:
                    data = client.sock.recv(65536)
                except BlockingIOError:
                    continue
                except OSError:
                    data = b""
                if not data:  # the client left (or its socket failed)
                    self._drop_client(fd)
                    continue
                got, budget = True, budget - 1
                t = self._now = self.clock()
                try:
                    msgs = client.mav.parse_buffer(data) or []
                except Exception:
                    self.rejects.reject("bad_crc_or_frame")
                    _reset_mav(client.mav)
                    continue
                n0 = len(out)
                for m in msgs:
                    if self._handle(t, m, out):
                        client.last_ok = time.monotonic()
                if self._brought_urgent(out, n0):
                    got = False  # return now; the other clients are read on the next poll
                    break
            if not got:
                break
        now = time.monotonic()
        for fd, client in list(self._clients.items()):
            if now - client.last_ok > self.tcp_idle_s:
                self.idle_clients_dropped += 1
                self._drop_client(fd)

    def _accept_clients(self) -> None:
        while True:
            try:
                sock, _addr = self.conn.listen.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.io_errors += 1
                return
            if len(self._clients) >= self.max_clients and not self._evict_silent():
                self.clients_refused += 1
                sock.close()
                continue
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _TcpClient(sock, self._client_parser(), time.monotonic())
            self._clients[sock.fileno()] = client
            if self._selector is not None:
                self._selector.register(sock, selectors.EVENT_READ)
            self.conn.port, self.conn.fd = sock, sock.fileno()  # what the link writes to: the newest client

    def _evict_silent(self) -> bool:
        """Close the longest-silent client to make room, if it has been silent long enough."""
        fd, client = min(self._clients.items(), key=lambda kv: kv[1].last_ok)
        if time.monotonic() - client.last_ok < self.tcp_evict_s:
            return False
        self.idle_clients_dropped += 1
        self._drop_client(fd)
        return True

    def _client_parser(self) -> Any:
        """A parser like the connection's own: same dialect and ids, the same signing state
        (one replay window for the whole link, whichever client a packet comes by)."""
        mav = self.conn.mav
        parser = type(mav)(None, srcSystem=mav.srcSystem, srcComponent=mav.srcComponent)
        parser.robust_parsing = mav.robust_parsing
        parser.signing = mav.signing
        if mav.signing.secret_key is not None:
            _harden_signature_check(parser)
        return parser

    def _drop_client(self, fd: int) -> None:
        client = self._clients.pop(fd, None)
        if client is None:
            return
        if self._selector is not None:
            try:
                self._selector.unregister(client.sock)
            except (KeyError, ValueError):
                pass
        try:
            client.sock.close()
        except OSError:
            pass
        if self.conn.port is client.sock:
            rest = next(iter(self._clients.values()), None)
            self.conn.port = None if rest is None else rest.sock
            self.conn.fd = self.conn.listen.fileno() if rest is None else rest.sock.fileno()

    def _drop_tcp(self) -> None:
        conn = self.conn
        try:
            if conn.port is not None:
                conn.port.close()
        except OSError:
            pass
        conn.port = None
        self._reset_parser()
        self._next_reconnect = time.monotonic() + self.reconnect_interval_s

    def _try_reconnect(self) -> None:
        now = time.monotonic()
        if now < self._next_reconnect:
            return
        self._next_reconnect = now + self.reconnect_interval_s
        # Bounded by what is left of the current poll, so poll(timeout) keeps its promise.
        timeout = min(0.5, max(0.05, self._deadline - now))
        try:
            sock = socket.create_connection(self.conn.destination_addr, timeout=timeout)
        except OSError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.conn.port = sock
        self.conn.fd = sock.fileno()
        self.reconnects += 1

    def _wait(self, remaining: float) -> None:
        if self._selector is not None:  # tcpin: the listening socket and every client
            try:
                self._selector.select(min(remaining, self._next_idle_check()))
            except (OSError, ValueError):
                self.io_errors += 1
                time.sleep(min(remaining, 0.01))
            return
        sock = self._wait_object()
        if sock is None:
            if self._is_tcp:  # disconnected: sleep until the next reconnect attempt is due
                due = self._next_reconnect - time.monotonic()
                if due > 0:
                    time.sleep(min(remaining, due))
                else:
                    self._try_reconnect()
            else:
                time.sleep(min(remaining, 0.01))
            return
        try:
            select.select([sock], [], [], remaining)
        except (OSError, ValueError) as exc:
            if getattr(exc, "errno", None) != errno.EINTR:
                self.io_errors += 1
                time.sleep(min(remaining, 0.01))

    def _next_idle_check(self) -> float:
        """Seconds until the first client would be idle for ``tcp_idle_s`` (so a select
        wakes up to close it)."""
        if not self._clients:
            return 1.0
        oldest = min(c.last_ok for c in self._clients.values())
        return max(0.01, oldest + self.tcp_idle_s - time.monotonic())

    def _wait_object(self) -> Any:
        conn = self.conn
        if self._is_tcp:
            return conn.port
        if self._is_udp:
            return conn.port
        fd = getattr(conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def _reset_parser(self) -> None:
        mav = getattr(self.conn, "mav", None)
        if mav is not None:
            _reset_mav(mav)

    # -- per message ----------------------------------------------------------------------

    def _handle(self, t: float, m: Any, out: list[tuple[float, Any]]) -> bool:
        """Count, validate and (if accepted) queue one decoded message; True if accepted."""
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            self.rejects.reject(_classify_bad_data(m, self.conn.mav.signing))
            return False
        if mtype.startswith("UNKNOWN_"):
            self.rejects.reject("unknown_id")
            return False
        # the outer frame's sequence, for a wrapped one
        self.loss.add((m.get_srcSystem(), m.get_srcComponent()), m.get_seq(), bytes(m.get_msgbuf()))
        if mtype == asv_sdr.WRAPPER and m.message_type == asv_sdr.WRAP_MESSAGE_TYPE:
            inner = asv_sdr.unwrap(m, self._inner_mav)
            if inner is None:
                self.rejects.reject("bad_crc_or_frame")
                return False
            m, mtype = inner, inner.get_type()
        if self.check_fields:
            try:
                reason = screen(m, self.validator, self.source, t)
            except Exception:
                reason = "bad_crc_or_frame"
            if reason is not None:
                self.rejects.reject(reason)
            if self.source.released:  # the lock moved: what the new aircraft sent meanwhile
                for rt, rm in screen_released(self.validator, self.source, self.rejects):
                    self._count_rate(rm.get_type(), rt)
                    if self.types is None or rm.get_type() in self.types:
                        out.append((rt, rm))
            if reason is not None:
                return False
        self.rejects.accept(mtype)
        self._count_rate(mtype, t)
        lock = self.source.lock
        if mtype == "HEARTBEAT" and (lock is None or m.get_srcSystem() == lock[0]):
            self._last_heartbeat = t  # the aircraft's heartbeat; a ground station's says nothing of it
        if not self._is_file:
            try:
                self.conn.post_message(m)  # keep mavutil's own per-system state current
            except Exception:
                pass
        if self.types is None or mtype in self.types:
            out.append((t, m))
        return True

    def _count_rate(self, mtype: str, t: float) -> None:
        times = self._times.get(mtype)
        if times is None:
            times = self._times[mtype] = deque()
            self._first_seen[mtype] = t
        times.append(t)
        self._prune(times, t)

    def _prune(self, times: deque[float], now: float) -> None:
        horizon = now - self.rate_window_s
        while times and times[0] < horizon:
            times.popleft()


def _reset_mav(mav: Any) -> None:
    """Empty a pymavlink parser's buffer (after damage, or for a new byte stream)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = 8  # HEADER_LEN_V1 + 2, pymavlink's initial value
    mav.have_prefix_error = False
