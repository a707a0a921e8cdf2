"""Packet validation: what a decoded MAVLink message must satisfy before the pipeline sees it.

Three layers, in order, each counted by its own reject reason:

1. the frame and the fields: payload length, finite values, physical ranges (``RULES``);
2. the source policy (:mod:`vorcal_link.source`): aircraft messages from the locked aircraft only;
3. time: every stream of one sender shares that sender's clock (``time_boot_ms`` and
   ``time_usec`` since boot), so a packet is judged against the sender's time base as it
   stands across all its streams, a new stream's first packet included. A packet far off that
   base is refused; the base moves only on consistent evidence from several streams over
   ``confirm_s`` of receive time with nothing on the old base arriving meanwhile (a rebooted
   sender, a real clock jump), never on one or two packets.

Adding a message type is one entry in ``RULES``. State is bounded: streams and senders are
kept in LRU tables of fixed size, whatever arrives.
"""

from __future__ import annotations

import math
from collections import Counter, OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from .source import SourcePolicy

__all__ = [
    "REJECT_REASONS",
    "RULES",
    "RejectCounter",
    "Rule",
    "ValidatorState",
    "screen",
    "screen_released",
    "validate",
]

REJECT_REASONS = (
    "bad_crc_or_frame",
    "bad_length",
    "unsigned",
    "bad_signature",
    "replay",
    "signing_ahead",
    "unknown_id",
    "non_finite",
    "out_of_range",
    "other_source",
    "time_backwards",
    "time_jump",
    "duplicate",
    "conflict",
)


class RejectCounter(Counter[str]):
    """reason -> number of rejected packets, plus what was accepted (total and by type)."""

    def __init__(self) -> None:
        super().__init__()
        self.accepted = 0
        self.accepted_by_type: Counter[str] = Counter()

    def reject(self, reason: str, n: int = 1) -> None:
        self[reason] += n

    def accept(self, msg_type: str) -> None:
        self.accepted += 1
        self.accepted_by_type[msg_type] += 1

    @property
    def rejected(self) -> int:
        return sum(self.values())

    def as_dict(self) -> dict[str, int]:
        return {k: v for k, v in sorted(self.items()) if v}


# --------------------------------------------------------------------------------------------
# Field checks
# --------------------------------------------------------------------------------------------

_EPS = 1e-6  # float32 rounding: float32(pi) > math.pi
_PI = math.pi
VOR_BAND_KHZ = (108_000, 117_950)
MAX_LASER_RANGE_M = 100_000.0


_isfinite = math.isfinite


def _finite(*values: float) -> bool:
    """True if every value is finite. A sum is finite only if every term is, so one isfinite
    decides for almost every packet; only a sum that overflowed is looked at term by term."""
    return _isfinite(sum(values)) or all(map(_isfinite, values))


def _within(v: float, lo: float, hi: float) -> bool:
    return lo - _EPS <= v <= hi + _EPS


_PI_LO, _PI_HI, _TWO_PI_HI = -_PI - _EPS, _PI + _EPS, 2 * _PI + _EPS  # _within's bounds, computed once


def _check_attitude(m: Any) -> str | None:
    roll, pitch, yaw = m.roll, m.pitch, m.yaw
    if not _finite(roll, pitch, yaw, m.rollspeed, m.pitchspeed, m.yawspeed):
        return "non_finite"
    # Some autopilots report yaw in 0..2pi, others in -pi..pi.
    return None if _PI_LO <= roll <= _PI_HI and _PI_LO <= pitch <= _PI_HI and _PI_LO <= yaw <= _TWO_PI_HI \
        else "out_of_range"


def _check_global_position(m: Any) -> str | None:
    if not (-900_000_000 <= m.lat <= 900_000_000 and -1_800_000_000 <= m.lon <= 1_800_000_000):
        return "out_of_range"
    if not -1_000_000 <= m.alt <= 20_000_000:
        return "out_of_range"
    return None if (m.hdg <= 35999 or m.hdg == 65535) else "out_of_range"


def _check_altitude(m: Any) -> str | None:
    if not _finite(m.altitude_amsl):
        return "non_finite"
    return None if -1000.0 <= m.altitude_amsl <= 20000.0 else "out_of_range"


def _check_laser(m: Any) -> str | None:
    if not _finite(m.range_m, m.strength):
        return "non_finite"
    if not 0.0 < m.range_m < MAX_LASER_RANGE_M or not _within(m.strength, 0.0, 1.0):
        return "out_of_range"
    return None


def _check_los(m: Any) -> str | None:
    if not _finite(m.azimuth_rad, m.elevation_rad):
        return "non_finite"
    if abs(m.azimuth_rad) > 2 * _PI + _EPS or abs(m.elevation_rad) > _PI / 2 + _EPS:
        return "out_of_range"
    return None


def _check_vor(m: Any) -> str | None:
    if not _finite(m.radial_deg, m.signal_dbm):
        return "non_finite"
    # 360 is accepted: receivers show north as 360; consumers reduce radials modulo 360.
    if not 0.0 <= m.radial_deg <= 360.0:
        return "out_of_range"
    lo, hi = VOR_BAND_KHZ
    return None if lo <= m.frequency_khz <= hi else "out_of_range"


def _check_gnss_position(lat: int, lon: int, alt_mm: int) -> str | None:
    if not (-900_000_000 <= lat <= 900_000_000 and -1_800_000_000 <= lon <= 1_800_000_000):
        return "out_of_range"
    return None if -1_000_000 <= alt_mm <= 20_000_000 else "out_of_range"


def _check_gps_raw(m: Any) -> str | None:
    # without a 2D/3D fix (fix_type < 2) the position fields mean nothing; the pipeline skips it
    return _check_gnss_position(m.lat, m.lon, m.alt) if m.fix_type >= 2 else None


def _check_gps_input(m: Any) -> str | None:
    if not _finite(m.alt, m.vn, m.ve, m.vd, m.horiz_accuracy, m.vert_accuracy, m.speed_accuracy):
        return "non_finite"
    if m.fix_type < 2:
        return None
    return _check_gnss_position(m.lat, m.lon, int(m.alt * 1000))


def _check_asv_vor(m: Any) -> str | None:
    """asv-soft's VOR record: the azimuth (deg) as a radial, and its GNSS fix when it has one."""
    if not _finite(m.azimuth, m.roll, m.pitch, m.yaw):
        return "non_finite"
    if not 0.0 <= m.azimuth <= 360.0:
        return "out_of_range"
    return _check_gnss_position(m.gnss_lat, m.gnss_lon, m.gnss_alt) if m.gnss_fix_type >= 2 else None


@dataclass(frozen=True)
class Rule:
    """How one message type is validated.

    ``check`` tests its fields (None: no field check); ``time_field`` names its timestamp
    (None: no time order); ``stream_fields`` split the type into independent time streams
    (per filter, per bin); ``aircraft`` says it carries the aircraft's data, so the source
    policy applies; ``boot_clock`` says the timestamp is on the sender's boot clock, shared by
    its other streams (False for a UNIX-time stamp: then only its own stream orders it);
    ``locks``: an aircraft message that can take the first-heard lock (SYSTEM_TIME cannot: a
    ground station sends it too, and only the aircraft's may map UNIX time).
    """

    check: Callable[[Any], str | None] | None = None
    time_field: str | None = None
    stream_fields: tuple[str, ...] = ()
    aircraft: bool = False
    boot_clock: bool = True
    locks: bool = True


RULES: dict[str, Rule] = {
    "ATTITUDE": Rule(_check_attitude, "time_boot_ms", aircraft=True),
    "GLOBAL_POSITION_INT": Rule(_check_global_position, "time_boot_ms", aircraft=True),
    "ALTITUDE": Rule(_check_altitude, "time_usec", aircraft=True),
    "VORCAL_LASER_RANGE": Rule(_check_laser, "time_usec", aircraft=True),
    "VORCAL_LOS_ANGLES": Rule(_check_los, "time_usec", aircraft=True),
    "VORCAL_VOR_RADIAL": Rule(_check_vor, "time_usec", aircraft=True),
    "SIM_STATE": Rule(aircraft=True),
    # GNSS time_usec may be UNIX or boot time (the spec allows both): ordered on its own stream
    "GPS_RAW_INT": Rule(_check_gps_raw, "time_usec", aircraft=True, boot_clock=False),
    "GPS_INPUT": Rule(_check_gps_input, "time_usec", aircraft=True, boot_clock=False),
    "ASV_SDR_RECORD_DATA_VOR": Rule(_check_asv_vor, "time_unix_usec", aircraft=True, boot_clock=False),
    "SYSTEM_TIME": Rule(time_field="time_boot_ms", aircraft=True, locks=False),
    "VORCAL_FILTER_STATUS": Rule(time_field="time_usec", stream_fields=("filter_states",)),
    "VORCAL_PROFILE_POINT": Rule(time_field="time_usec", stream_fields=("filter_states", "bin_index")),
}
_TIME_SCALE = {"time_boot_ms": 1e-3, "time_usec": 1e-6, "time_unix_usec": 1e-6}  # to seconds


def aircraft_types() -> frozenset[str]:
    """Message types the source policy applies to."""
    return frozenset(name for name, r in RULES.items() if r.aircraft)


def _bad_length(msg: Any) -> bool:
    """A MAVLink 2 payload of a type we check that no conforming sender of our dialect makes.

    pymavlink silently cuts a payload that is too long and zero-fills one that is too short.
    Too long (past the last extension field we know) means another definition of the message.
    Shorter is MAVLink 2's trailing-zero truncation, which strips *every* trailing zero: a
    short payload that still ends in a zero byte was cut by something else. This is the
    C library's MAVLINK_CHECK_MESSAGE_LENGTH, for the channels whose types we know.
    """
    buf = msg.get_msgbuf()
    if not buf or buf[0] != 0xFD or len(buf) < 12:
        return False
    n, size = buf[1], type(msg).unpacker.size
    return n > size or (1 < n < size and buf[9 + n] == 0)


# --------------------------------------------------------------------------------------------
# Time
# --------------------------------------------------------------------------------------------


@dataclass
class _Candidate:
    """Packets off a sender's time base that agree with each other: a possible new base."""

    t_s: float
    rx_first: float
    streams: set = field(default_factory=set)


@dataclass
class _Clock:
    """One sender's time base: the newest accepted time on its boot clock (s)."""

    base_s: float
    candidate: _Candidate | None = None


@dataclass
class ValidatorState:
    """Memory for validate(): each sender's time base, each stream's last time and payload.

    A packet is on its sender's base when it lies within ``restart_margin_s`` behind to
    ``max_jump_s`` ahead of the newest accepted time of any of the sender's streams. Off the
    base it is refused (``time_backwards`` / ``time_jump``) and kept as evidence: packets that
    agree with each other (within the margin) are a candidate base, adopted when they come
    from at least ``confirm_streams`` streams over at least ``confirm_s`` of receive time with
    no packet on the old base in between. A rebooted sender loses ``confirm_s`` of data; a
    forger has to silence the genuine sender to move its clock. Within the base each stream
    must still move forward: older is ``time_backwards`` (a late packet), the same time and
    payload is a ``duplicate``, the same time with other values a ``conflict``.

    ``streams`` and ``clocks`` are LRU tables of ``max_streams`` and ``max_senders`` entries;
    ``evicted`` counts what fell out (a flood of made-up stream keys).
    """

    restart_margin_s: float = 10.0
    max_jump_s: float = 600.0
    confirm_s: float = 1.0
    confirm_streams: int = 2
    max_streams: int = 1024
    max_senders: int = 64
    streams: OrderedDict[tuple, list] = field(default_factory=OrderedDict)  # key -> [last time, its payload]
    clocks: OrderedDict[int, _Clock] = field(default_factory=OrderedDict)
    restarts: int = 0  # bases moved back (rebooted senders)
    jumps: int = 0  # bases moved forward past max_jump_s
    evicted: int = 0
    rebased: list[tuple[int, float]] = field(default_factory=list)  # (sender, new base) since the caller looked

    def _clock(self, sysid: int, t_s: float) -> tuple[_Clock, bool]:
        c = self.clocks.get(sysid)
        if c is not None:
            self.clocks.move_to_end(sysid)
            return c, False
        c = self.clocks[sysid] = _Clock(t_s)
        if len(self.clocks) > self.max_senders:
            self.clocks.popitem(last=False)
            self.evicted += 1
        return c, True

    def _judge_clock(self, sysid: int, key: tuple, t_s: float, rx_t: float) -> tuple[_Clock, str | None]:
        """The sender's clock and None if t_s is on its base (or has just re-based it), else
        the reject reason. An on-base time is committed by the caller (:meth:`_commit`)."""
        c, new = self._clock(sysid, t_s)
        if new or c.base_s - self.restart_margin_s <= t_s <= c.base_s + self.max_jump_s:
            return c, None
        reason = "time_backwards" if t_s < c.base_s else "time_jump"
        cand = c.candidate
        if cand is None or abs(t_s - cand.t_s) > self.restart_margin_s:
            c.candidate = cand = _Candidate(t_s, rx_t)
        cand.t_s = max(cand.t_s, t_s)
        cand.streams.add(key)
        if len(cand.streams) < self.confirm_streams or rx_t - cand.rx_first < self.confirm_s:
            return c, reason
        if reason == "time_backwards":
            self.restarts += 1
        else:
            self.jumps += 1
        c.base_s, c.candidate = cand.t_s, None
        for k in [k for k in self.streams if k[0] == sysid]:  # their last times are on the old clock
            del self.streams[k]
        self.rebased.append((sysid, cand.t_s))
        del self.rebased[:-16]
        return c, None

    def judge_time(self, msg: Any, rule: Rule, rx_t: float | None) -> str | None:
        tfield = rule.time_field
        t = getattr(msg, tfield)
        t_s = t * _TIME_SCALE[tfield]
        sysid = msg.get_srcSystem()
        key: tuple = (sysid, msg.get_srcComponent(), msg.get_type())
        if rule.stream_fields:
            key += tuple(getattr(msg, f) for f in rule.stream_fields)
        clock = None
        if rule.boot_clock:
            clock = self.clocks.get(sysid)
            if clock is not None and clock.base_s - self.restart_margin_s <= t_s <= clock.base_s + self.max_jump_s:
                self.clocks.move_to_end(sysid)  # on the base: what _judge_clock would say, inline
            else:
                # without a receive time the packet's own time stands in (weaker: a forger sets it)
                clock, reason = self._judge_clock(sysid, key, t_s, t_s if rx_t is None else rx_t)
                if reason is not None:
                    return reason
        payload = bytes(msg.get_payload() or b"")
        streams = self.streams
        last = streams.get(key)
        if last is None:
            streams[key] = [t, payload]
            if len(streams) > self.max_streams:
                streams.popitem(last=False)
                self.evicted += 1
        else:
            prev_t = last[0]
            if t < prev_t:
                return "time_backwards"
            if t == prev_t:
                return "duplicate" if payload == last[1] else "conflict"
            if not rule.boot_clock and (t - prev_t) * _TIME_SCALE[tfield] > self.max_jump_s:
                return "time_jump"  # a stream with its own clock cannot be confirmed by others
            streams.move_to_end(key)
            last[0], last[1] = t, payload  # in place: no new entry per packet
        if clock is not None:
            if t_s > clock.base_s:
                clock.base_s = t_s
            clock.candidate = None  # the old base is alive: what was off it was no new clock
        return None


def validate(msg: Any, state: ValidatorState, rx_t: float | None = None) -> str | None:
    """Return a reject reason for msg, or None if the pipeline may use it (no source policy).

    Fields are checked for the types with a check in ``RULES``, time for those with a time
    field; other types pass unchecked. ``rx_t`` is the receive time (wall clock live, the
    record time in a log): only it can confirm a new time base.
    """
    return screen(msg, state, None, rx_t)


def screen(msg: Any, state: ValidatorState, source: SourcePolicy | None, rx_t: float | None = None) -> str | None:
    """validate() with the source policy between the field checks and the time checks, so a
    foreign sender's packets never touch the locked aircraft's time base."""
    kind = msg.get_type()
    rule = RULES.get(kind)
    if rule is None:
        if source is not None and kind == "HEARTBEAT" and source.provisional_or_open:
            source.heartbeat(msg.get_srcSystem(), msg.type, rx_t)
        return None
    check = rule.check
    if check is not None:
        if _bad_length(msg):
            return "bad_length"
        reason = check(msg)
        if reason is not None:
            return reason
    if source is not None and rule.aircraft and not source.admit(msg.get_srcSystem(), msg.get_srcComponent(),
                                                                 rule.locks, msg, rx_t):
        return "other_source"
    if rule.time_field is None:
        return None
    return state.judge_time(msg, rule, rx_t)


def screen_released(state: ValidatorState, source: SourcePolicy, counter: RejectCounter) -> list[tuple[float, Any]]:
    """After the source policy moved its lock: the new aircraft's messages it held, judged on
    time now (they were refused before the time step), counted in ``counter`` (their
    ``other_source`` refusals taken back); returns those accepted, in order."""
    held, unrefused = source.take_released()
    counter.reject("other_source", -unrefused)
    if counter["other_source"] <= 0:
        del counter["other_source"]
    out = []
    for t, msg in held:
        rule = RULES[msg.get_type()]
        reason = None if rule.time_field is None else state.judge_time(msg, rule, t)
        if reason is not None:
            counter.reject(reason)
            continue
        counter.accept(msg.get_type())
        out.append((t, msg))
    return out
