"""Messages -> time-aligned measurements -> filter bank -> VOR error profile.

The same code runs live (messages from a socket) and offline (messages from a log): a source
only has to hand decoded MAVLink messages to :meth:`Pipeline.feed` in arrival order. Everything
uses the aircraft's own clock (``time_boot_ms`` / ``time_usec``), never the wall clock.

Per message type:

* GLOBAL_POSITION_INT (INS position and velocity) and ATTITUDE (INS attitude) fill the INS
  buffer; ALTITUDE gives the barometric height. Acceleration for A(t) is the derivative of the
  INS velocity over +-0.5 s (no position message carries it; a cm/s velocity quantisation gives
  0.02 m/s^2, which A multiplies by milliradians).
* VORCAL_LASER_RANGE and VORCAL_LOS_ANGLES with the same ``time_usec`` form one measurement.
  It waits until the INS buffer covers its timestamp, then the INS solution is interpolated to
  that instant, the body-frame angles are rotated into the platform frame with the INS attitude,
  and every filter propagates to the instant and updates.
* VORCAL_VOR_RADIAL: each filter's corrected position at the sample's instant gives the
  reference bearing; the radial minus the reference is one profile point.
* ASV_SDR_RECORD_DATA_VOR (an asv-soft SDR payload, :mod:`vorcal_link.asv_sdr`) is a VOR sample
  too: its azimuth is the radial, its ``time_unix_usec`` is mapped to the aircraft clock with
  the aircraft's SYSTEM_TIME (UNIX time against time since boot). Records that arrive before
  the first SYSTEM_TIME wait for it. The payload's HEARTBEAT (type 251) names its mode.
* SIM_STATE (simulator truth, if present) lets the pipeline report the true position error and
  NEES; a real aircraft does not send it.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import asv_sdr, attitude, calibration, geometry, gnss, kalman, measurements, model
from .analysis import cal_sigma_deg
from .config import Scenario
from .estimator import REACQUIRE_AFTER, ErrorStateFilter, system_matrix_for
from .filters import DESIGNS, FilterDesign, process_model
from .innovations import gated_tail, inconsistent
from .integrity import GnssIntegrity, adopt_reference
from .smoother import History, Rows, process_key, smooth_together

INS_WINDOW_S = 120.0
TWO_PI = 2 * math.pi
PAIR_WAIT_S = 1.0
EXTRAPOLATE_S = 0.25
"""A measurement newer than the INS by up to this is processed at once, the INS extrapolated
(10 Hz positions: 0.1 s at 1.3 m/s^2 is 7 mm off a straight line), rather than waiting for the
next INS sample: that keeps the live latency to the compute time."""
OUTAGE_FACTOR = 2.5
VALIDITY = calibration.VALIDITY
"""Validity of a profile point and bin: ok; reacquiring (no confirmed position fix: not binned);
inconsistent (the window of its last shots fails innovations.inconsistent: the joint NIS outside
its chi-square bounds, or more gated components than a consistent filter gives); bridged (no laser shot
for longer than an outage, the INS carrying the filter); provisional (a GNSS-aided filter's
point while GNSS is fused and the point is younger than ROLLBACK_S: a spoof detected now would
replace it; it becomes ok when the window passes with GNSS still consistent)."""
DIVERGED_P = 1e-6
"""Upper-tail probability beyond which the windowed NIS, or the count of its components the gate
rejected, calls a filter divergent (an error, not the inconsistent validity): a consistent filter
almost never gets there, while one that believes a sensor far better than it is does within a
few shots (its NIS if the gate lets the shots in, its gated count if it does not)."""

MAX_INS_GAP_S = 10.0
"""Longest stretch without an INS position that a propagation step may interpolate across. Over
10 s on a 10 km orbit the interpolated velocity's mean acceleration is the true mean to 0.1 %;
beyond that the filters do not know the trajectory they would be propagating along, so they
re-acquire instead (:meth:`ErrorStateFilter.reacquire`)."""
MAX_VOR_QUEUE = 4096
"""VOR samples waiting for INS coverage (about 13 minutes at 5 Hz): beyond that the newest are
dropped, so no flood can grow the queue."""
MAX_PENDING = 256
"""Laser shots waiting for their pair or for INS coverage; beyond that the newest are dropped."""
UNPLACED_MAX = 200  # UNIX-stamped records kept while no SYSTEM_TIME has mapped the clock yet
CLOCK_STEP_S = 1.0  # a SYSTEM_TIME mapping that moves more than this is reported
MAX_GNSS_QUEUE = 600  # GNSS fixes waiting for INS coverage (10 minutes at 1 Hz)
ROLLBACK_S = 600.0
"""When GNSS is found spoofed, the GNSS-aided filters' profile samples of this long before the
detection are replaced by the laser-only reference's: a slow pull stays inside the check's
bounds for minutes before it is caught, and the aided filters follow it all that time."""


def _interp(ts: deque, vs: deque, t: float) -> Any:
    """Linear interpolation in a time-sorted buffer (vs may hold arrays); past the newest
    sample it extrapolates along the last two, at most ``EXTRAPOLATE_S``."""
    i = bisect.bisect_left(ts, t)
    if i <= 0:
        return vs[0]
    if i >= len(ts):
        if len(ts) < 2:
            return vs[-1]
        i, t = len(ts) - 1, min(t, ts[-1] + EXTRAPOLATE_S)
    t0, t1 = ts[i - 1], ts[i]
    w = 0.0 if t1 == t0 else (t - t0) / (t1 - t0)
    a, b = vs[i - 1], vs[i]
    if type(a) is tuple:  # the same arithmetic per component as on an array
        return tuple([x + w * (y - x) for x, y in zip(a, b, strict=True)])
    return a + w * (b - a)


def position_covariance_after(P: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Covariance (S, 2, 2) of the position error dt seconds on, r' = r + v dt, from P (S or 1,
    n, n) whose first four states are dr_N, dr_E, dv_N, dv_E (every filter design keeps them)."""
    d = np.asarray(dt, float)[:, None, None]
    return P[..., :2, :2] + d * (P[..., :2, 2:4] + P[..., 2:4, :2]) + d**2 * P[..., 2:4, 2:4]


STAGED: dict = {"type": "staged"}
"""Placeholder in Pipeline.events for a staged VOR batch's profile points (never published)."""


class InsBuffer:
    """The last two minutes of INS position/velocity, attitude and baro height."""

    def __init__(self) -> None:
        self.pos_t: deque[float] = deque()
        self.pos: deque[tuple] = deque()  # lat, lon (rad), v_n, v_e (tuples: cheaper than arrays)
        self.att_t: deque[float] = deque()
        self.att: deque[tuple] = deque()  # roll, pitch, unwrapped yaw
        self.baro_t: deque[float] = deque()
        self.baro: deque[float] = deque()
        self.gps_alt: float | None = None

    @staticmethod
    def _push(ts: deque, vs: deque, t: float, v: Any) -> None:
        """Insert in time order: a late sample fills its place instead of being lost, and one
        sample out of order never empties the buffer (the window is cut from the newest, and
        a sample older than the window is dropped, not inserted)."""
        if not ts or t > ts[-1]:
            ts.append(t)
            vs.append(v)
            while ts and ts[0] < t - INS_WINDOW_S:
                ts.popleft()
                vs.popleft()
            return
        i = bisect.bisect_left(ts, t)
        if t < ts[-1] - INS_WINDOW_S or ts[i] == t:
            return  # too old to place, or a second sample for the same instant
        ts.insert(i, t)
        vs.insert(i, v)

    def clear(self) -> None:
        """Forget every sample (the aircraft's clock was re-based)."""
        for d in (self.pos_t, self.pos, self.att_t, self.att, self.baro_t, self.baro):
            d.clear()

    def add_position(self, t: float, lat: float, lon: float, alt: float, v_n: float, v_e: float) -> None:
        ts, pos = self.pos_t, self.pos
        if ts and t > ts[-1]:  # the usual case, _push's first branch inline: the newest sample
            ts.append(t)
            pos.append((lat, lon, v_n, v_e))
            cut = t - INS_WINDOW_S
            while ts[0] < cut:  # stops at the newest at the latest
                ts.popleft()
                pos.popleft()
        else:
            self._push(ts, pos, t, (lat, lon, v_n, v_e))
        self.gps_alt = alt

    def add_attitude(self, t: float, roll: float, pitch: float, yaw: float) -> None:
        ts, att = self.att_t, self.att
        if not att:
            self._push(ts, att, t, (roll, pitch, yaw))
            return
        if t > ts[-1]:  # the usual case, as add_position's: unwrapped against the newest
            last = att[-1][2]
            ts.append(t)
            att.append((roll, pitch, last + math.remainder(yaw - last, TWO_PI)))
            cut = t - INS_WINDOW_S
            while ts[0] < cut:
                ts.popleft()
                att.popleft()
            return
        # a late sample goes in the middle: unwrapped against its neighbour in time
        near = att[min(bisect.bisect_left(ts, t), len(att) - 1)]
        self._push(ts, att, t, (roll, pitch, near[2] + math.remainder(yaw - near[2], TWO_PI)))

    def add_baro(self, t: float, alt: float) -> None:
        self._push(self.baro_t, self.baro, t, alt)

    def covered_until(self) -> float:
        """Latest instant for which position and attitude are both known."""
        if not self.pos_t or not self.att_t:
            return -math.inf
        return min(self.pos_t[-1], self.att_t[-1])

    def position_at(self, t: float) -> tuple[float, float, float, float, float]:
        lat, lon, v_n, v_e = _interp(self.pos_t, self.pos, t)
        return lat, lon, self.altitude_at(t), v_n, v_e

    def altitude_at(self, t: float) -> float:
        if self.baro_t:
            return float(_interp(self.baro_t, self.baro, t))
        return float(self.gps_alt or 0.0)

    def acceleration_at(self, t: float) -> tuple[float, float]:
        a = _interp(self.pos_t, self.pos, t + 0.5)
        b = _interp(self.pos_t, self.pos, t - 0.5)
        span = min(t + 0.5, self.pos_t[-1]) - max(t - 0.5, self.pos_t[0])
        if span <= 0:
            return 0.0, 0.0
        return (a[2] - b[2]) / span, (a[3] - b[3]) / span

    def attitude_at(self, t: float) -> tuple[float, float, float]:
        return _interp(self.att_t, self.att, t)

    def gap_in(self, t0: float, t1: float) -> tuple[float, float]:
        """The longest interval without an INS position that overlaps [t0, t1], as (length,
        end): between neighbouring samples, before the first sample (from t0), or after the
        newest (to t1, less the extrapolation the pipeline allows; end = t1 then)."""
        ts = self.pos_t
        if not ts:
            return t1 - t0, t1
        i = bisect.bisect_right(ts, t0)  # ts[i] is the first sample after t0
        if i == 0:
            best = (ts[0] - t0, ts[0])
        else:
            best = (0.0, t0)
            i -= 1
        for j in range(max(i, 0), len(ts) - 1):
            if ts[j] >= t1:
                return best
            if ts[j + 1] - ts[j] > best[0]:
                best = (ts[j + 1] - ts[j], ts[j + 1])
        if ts[-1] < t1 and t1 - ts[-1] - EXTRAPOLATE_S > best[0]:
            best = (t1 - ts[-1] - EXTRAPOLATE_S, t1)
        return best


@dataclass
class FilterStatus:
    t: float
    filter: str
    sigma_cal_deg: float
    sigma_north_m: float
    sigma_east_m: float
    nis: float
    nees: float | None
    gated: int
    updates: int
    diverged: bool
    innovation: list[float]
    true_error_m: float | None = None
    model: str = "full"  # the filter's A: full (Coriolis and transport terms) or paper

    def event(self) -> dict:
        return {"type": "filter_status", **self.__dict__}


@dataclass
class ProfilePoint:
    t: float
    filter: str
    bearing_deg: float
    error_deg: float
    sigma_deg: float
    bin: int
    count: int
    true_error_deg: float | None = None
    binned: bool = True
    validity: str = "ok"  # ok, reacquiring (no confirmed fix), inconsistent, bridged, provisional (VALIDITY)

    def event(self) -> dict:
        return {"type": "profile_point", **self.__dict__}


@dataclass
class Notice:
    t: float
    level: str
    text: str

    def event(self) -> dict:
        return {"type": "notice", **self.__dict__}


@dataclass
class Track:
    """Per-filter state the pipeline keeps: the profile and, offline, the history to smooth."""

    filt: ErrorStateFilter
    profile: calibration.Profile
    status: FilterStatus | None = None
    history: History | None = None  # offline only: what the smoother needs, compactly
    true_profile_errors: list[float] = field(default_factory=list)
    truth_residual: calibration.Profile | None = None  # binned (error - true station error), in simulation
    diverged_noted: bool = False
    reacquired_noted: int = 0
    fixes_rejected_noted: int = 0
    confirmed_noted: bool = False
    window_nis: tuple = (0.0, 0, 0)  # joint NIS, its dof and shots over the window at the last shot
    inconsistent: bool = False  # the window failed innovations.inconsistent at the last shot
    reacquiring_spans: list = field(default_factory=list)  # [t0, t1] of VOR samples without a confirmed fix
    reacquiring_open: bool = False
    # the last ROLLBACK_S of profile samples (t, bearing, error, sigma, error - truth), kept
    # while GNSS may be in use: what a detected spoof takes back (Pipeline._exclude_gnss)
    recent: deque = field(default_factory=deque)


class Pipeline:
    """Feed decoded MAVLink messages in; read events, profiles and status out."""

    def __init__(self, s: Scenario, designs: list[FilterDesign] | None = None, keep_history: bool = False,
                 truth_profile: Any = None, gnss_global_source: tuple[int, int] | None = None):
        self.s = s
        self.station = model.Station.from_scenario(s)
        self.ins = InsBuffer()
        self.tracks = {d.name: Track(ErrorStateFilter(s, d), calibration.Profile(s.calibration.bin_deg),
                                     truth_residual=calibration.Profile(s.calibration.bin_deg))
                       for d in (designs or list(DESIGNS.values()))}
        self._process_keys = {name: process_key(tr.filt.process) for name, tr in self.tracks.items()}
        self.keep_history = keep_history
        if keep_history:
            for tr in self.tracks.values():
                tr.history = History(s, tr.filt.design)
        self.truth_profile = truth_profile  # callable(bearing_rad) -> deg, known only in simulation
        self.t_filter: float | None = None
        self.pending: dict[int, dict[str, Any]] = {}
        self.vor_queue: deque[tuple[float, float]] = deque()
        self._staged_vor: list[tuple] = []  # VOR batches waiting for _flush_vor
        self._steps: dict[float, tuple] = {}  # whole steps discretised ahead (_prefetch_steps)
        self.vor_samples = Rows(5)  # offline: t, radial (deg), INS lat, lon (rad), alt, per VOR sample
        self.events: list[dict] = []  # produced since the last feed returned
        self.notice_counts: dict[tuple[str, str], int] = {}  # (level, text) -> times, for reports
        self.truth: deque[tuple[float, float, float]] = deque(maxlen=600)
        self.last_measurement_t: float | None = None
        self.in_outage = False
        self.bearing_sweep_deg = 0.0
        self._last_bearing: float | None = None
        self.current_bearing_deg: float | None = None
        self.current_range_m: float | None = None
        self.corrected_ne: tuple[float, float] | None = None
        self.t_first: float | None = None
        self.t_last: float = 0.0
        self.message_count = 0
        # UNIX time - aircraft time (us), from SYSTEM_TIME; integers, so that a mapped stamp is
        # as exact as the aircraft's own (a float at 1.7e9 s is 0.2 us coarse, and a sample a
        # hair before the filter's instant would count as too late)
        self.unix_offset_us: int | None = None
        self.unplaced: deque[tuple[int, float]] = deque(maxlen=UNPLACED_MAX)  # (unix us, radial)
        self.vor_sources: dict[str, int] = {}  # "vorcal receiver" / "asv-sdr payload" -> samples
        self.payload_mode: dict[tuple[int, int], str] = {}  # asv-soft payloads seen -> their mode
        # GNSS: fixes wait in time order like VOR samples; one source is used (the first seen)
        self.gnss_global_source = gnss_global_source  # GLOBAL_POSITION_INT from here is GNSS
        self.gnss_queue: deque[gnss.GnssFix] = deque()
        self.gnss_source: tuple | None = None
        self.integrity = GnssIntegrity(s)
        self.gnss_replaced: set[str] = set()  # GNSS-aided filters reset after a detected spoof
        self._last_record_fix: tuple | None = None
        self.current_target: int | None = None  # target of the last laser shot used
        self.shots_by_target: dict[int, int] = {}

    # ------------------------------------------------------------------ input

    def feed(self, msg: Any) -> list[dict]:
        """Take one decoded message; return the events it produced."""
        return self.feed_many((msg,))

    def feed_many(self, msgs) -> list[dict]:
        """Take a batch of messages, then process once: VOR samples between two filter
        instants are then handled together (the offline path). Returns the new events."""
        handlers = PIPELINE_HANDLERS
        n = 0
        for msg in msgs:
            n += 1
            handler = handlers.get(msg.get_type())
            if handler is not None:
                handler(self, msg)
        self.message_count += n
        self._advance()
        self._flush_vor()
        out, self.events = self.events, []
        return out

    def _on_position(self, m: Any) -> None:
        if self.gnss_global_source is not None and (m.get_srcSystem(), m.get_srcComponent()) == self.gnss_global_source:
            self._queue_gnss(gnss.from_global_position_int(m), m)
            return
        t = m.time_boot_ms / 1e3
        self.ins.add_position(t, math.radians(m.lat * 1e-7), math.radians(m.lon * 1e-7), m.alt / 1e3,
                              m.vx / 100.0, m.vy / 100.0)
        self._clock(t)
        if t - (self.ins.pos_t[0] if self.t_filter is None else self.t_filter) > INS_WINDOW_S / 2:
            self._advance()  # within a batch too: one longer than the INS window would lose its shots

    def _on_attitude(self, m: Any) -> None:
        self.ins.add_attitude(m.time_boot_ms / 1e3, m.roll, m.pitch, m.yaw)

    def _on_altitude(self, m: Any) -> None:
        self.ins.add_baro(m.time_usec / 1e6, m.altitude_amsl)

    def _pending_shot(self, key: int) -> dict[str, Any]:
        """The shot waiting at ``key``; the dict is bounded: past MAX_PENDING the newest shot
        (the one furthest ahead, a forged far-future stamp first) is dropped."""
        if key not in self.pending and len(self.pending) >= MAX_PENDING:
            newest = max(self.pending)
            if key > newest:
                return {}  # a throwaway: the newest shot is not displaced by a newer one
            del self.pending[newest]
        return self.pending.setdefault(key, {})

    def _on_laser(self, m: Any) -> None:
        if m.flags & 1:  # VALID
            p = self._pending_shot(m.time_usec)
            p["range"] = float(m.range_m)
            self._aim(p, m.target_id)

    def _on_angles(self, m: Any) -> None:
        if m.flags & 1:
            p = self._pending_shot(m.time_usec)
            p["az"], p["el"] = float(m.azimuth_rad), float(m.elevation_rad)
            self._aim(p, m.target_id)

    @staticmethod
    def _aim(p: dict[str, Any], target: int) -> None:
        """The shot's target (0 the station, 1.. the scenario's [[targets]]); a range and angles
        stamped alike but aimed at different targets are no shot (-1, dropped)."""
        p["target"] = target if p.get("target", target) == target else -1

    def _on_vor(self, m: Any) -> None:
        if m.flags & 1:
            self._queue_vor(m.time_usec / 1e6, float(m.radial_deg), "vorcal receiver")

    def _queue_vor(self, t: float, radial_deg: float, source: str) -> None:
        """Queue a VOR sample in time order (a late or far-future sample takes its place and
        blocks nothing behind it); the queue is bounded, the newest dropped first."""
        if self.t_filter is not None and t < self.t_filter:  # older: too late to place
            return
        q = self.vor_queue
        item = (t, radial_deg % 360.0)
        if not q or t >= q[-1][0]:
            q.append(item)
        else:
            q.insert(bisect.bisect_right(q, item), item)
        if len(q) > MAX_VOR_QUEUE:
            q.pop()
        if source not in self.vor_sources and self.vor_sources:
            self._notice(t, "warning", f"VOR radials from a second source ({source}) are mixed into the profile")
        self.vor_sources[source] = self.vor_sources.get(source, 0) + 1

    def _on_system_time(self, m: Any) -> None:
        """SYSTEM_TIME maps UNIX time to the aircraft's time since boot. A payload's own
        SYSTEM_TIME would speak of the payload's boot, so only the aircraft's counts."""
        if not m.time_unix_usec or (m.get_srcSystem(), m.get_srcComponent()) in self.payload_mode:
            return
        offset = int(m.time_unix_usec) - int(m.time_boot_ms) * 1000
        if self.unix_offset_us is not None and abs(offset - self.unix_offset_us) > CLOCK_STEP_S * 1e6:
            step = (offset - self.unix_offset_us) / 1e6
            self._notice(self.t_last, "warning", f"aircraft UNIX clock stepped by {step:+.1f} s (SYSTEM_TIME); "
                                                 "UNIX-stamped records follow the new mapping")
        self.unix_offset_us = offset
        while self.unplaced:
            t_unix, radial = self.unplaced.popleft()
            self._queue_vor((t_unix - offset) / 1e6, radial, "asv-sdr payload")

    def _on_heartbeat(self, m: Any) -> None:
        if asv_sdr.is_payload_heartbeat(m):
            src = (m.get_srcSystem(), m.get_srcComponent())
            mode = asv_sdr.mode_name(m.custom_mode)
            if self.payload_mode.get(src) != mode:
                self._notice(self.t_last, "info", f"asv-soft SDR payload {src[0]}/{src[1]} in {mode} mode")
            self.payload_mode[src] = mode

    def _on_gps_raw(self, m: Any) -> None:
        self._queue_gnss(gnss.from_gps_raw_int(m, self.unix_offset_us), m)

    def _on_gps_input(self, m: Any) -> None:
        self._queue_gnss(gnss.from_gps_input(m, self.unix_offset_us), m)

    def _queue_gnss(self, fix: gnss.GnssFix | None, m: Any) -> None:
        """Queue a fix in time order; only the first GNSS source seen is used (two receivers
        would count one position twice), the others are reported once."""
        key = (fix.source if fix else m.get_type(), m.get_srcSystem(), m.get_srcComponent())
        if self.gnss_source is None and fix is not None:
            self.gnss_source = key
        if key != self.gnss_source:
            if fix is not None:
                self._notice(self.t_last, "info", f"GNSS from {key[0]} {key[1]}/{key[2]} ignored: "
                                                  f"{self.gnss_source[0]} is already used")
            return
        if fix is None or (self.t_filter is not None and fix.t < self.t_filter):
            return
        q = self.gnss_queue
        if not q or fix.t >= q[-1].t:
            q.append(fix)
        else:
            q.insert(bisect.bisect_right([f.t for f in q], fix.t), fix)
        if len(q) > MAX_GNSS_QUEUE:
            q.pop()

    def _on_asv_vor(self, m: Any) -> None:
        """An asv-soft VOR record: its azimuth is the radial FROM the station (what a VOR
        receiver indicates), stamped in UNIX time."""
        if self.unix_offset_us is None:
            self.unplaced.append((int(m.time_unix_usec), float(m.azimuth)))
            return
        self._queue_vor((int(m.time_unix_usec) - self.unix_offset_us) / 1e6, float(m.azimuth), "asv-sdr payload")
        # the record repeats the receiver's latest fix at the record rate: a fix counts once
        fix_key = (m.gnss_lat, m.gnss_lon, m.gnss_alt, m.gnss_fix_type)
        if m.gnss_fix_type >= gnss.FIX_2D and fix_key != self._last_record_fix:
            self._queue_gnss(gnss.from_asv_record(m, self.unix_offset_us), m)
        self._last_record_fix = fix_key

    def _on_sim_state(self, m: Any) -> None:
        lat = m.lat_int * 1e-7 if getattr(m, "lat_int", 0) else m.lat
        lon = m.lon_int * 1e-7 if getattr(m, "lon_int", 0) else m.lon
        # SIM_STATE has no timestamp; it is sent right after the INS position it belongs to
        if self.ins.pos_t:
            self.truth.append((self.ins.pos_t[-1], math.radians(lat), math.radians(lon)))

    def _clock(self, t: float) -> None:
        if self.t_first is None:
            self.t_first = t
            if self.s.faults.gnss_spoof_m > 0:  # a simulated spoof: its start on this clock
                self.integrity.info.spoof_start_t = t + self.s.faults.gnss_spoof_start_s
        self.t_last = max(self.t_last, t)  # a late position does not turn the clock back

    def restart_clock(self) -> None:
        """The aircraft's clock was re-based (a rebooted sender, confirmed by the validator):
        samples stamped on the old clock can no longer be placed, so they are dropped; the
        filters keep their estimates and propagate from the first sample on the new clock."""
        self.ins.clear()
        self.pending.clear()
        self.vor_queue.clear()
        self.t_filter = None
        self.last_measurement_t = None
        self.t_first = None
        self.t_last = 0.0
        self._notice(0.0, "warning", "the aircraft's clock was re-based (sender restarted?): INS buffer and "
                                     "queued measurements dropped")

    # ------------------------------------------------------------------ processing in time order

    def _advance(self) -> None:
        """Process everything the INS buffer now covers, strictly in time order."""
        until = self.ins.covered_until()
        if not math.isfinite(until):
            return
        if self.t_filter is None:
            self.t_filter = self.ins.pos_t[0]
        step = self.s.filter.step_s
        if until - self.t_filter > INS_WINDOW_S:
            # the clock jumped further than the INS buffer reaches (a confirmed jump, or a long
            # gap): no INS data for most of it, so the filters re-acquire (_propagate_to)
            self._notice(until, "warning", f"time jumped {until - self.t_filter:.0f} s")
            self._propagate_to(math.floor(until / step) * step)
            self.vor_queue = deque(v for v in self.vor_queue if v[0] >= self.t_filter)
        self._prefetch_steps(until)
        while True:
            t_meas = self._next_measurement(until + EXTRAPOLATE_S)
            t_vor = self.vor_queue[0][0] if self.vor_queue else math.inf
            t_gnss = self.gnss_queue[0].t if self.gnss_queue else math.inf
            t_step = (math.floor(self.t_filter / step + 1e-9) + 1) * step
            t_next = min(t_meas[0] if t_meas else math.inf, t_vor, t_gnss, t_step)
            if t_next > until and not (t_meas and t_meas[0] == t_next):
                break
            if t_meas is None and self.pending and t_next >= min(self.pending) / 1e6:
                break  # a shot waits for its pair: nothing after it goes first, however they arrive
            if t_gnss == t_next and t_gnss < t_step and not (t_meas and t_meas[0] == t_next):
                # a fix after the step and the shot of its instant, and only once the INS has passed
                # it: whatever else is stamped then has arrived, so a live link's batches, however
                # cut, meet the fix with the same filter state as a log's
                if t_gnss >= until:
                    break
                self._process_gnss(self.gnss_queue.popleft())
            elif t_meas and t_meas[0] == t_next:  # a shot first: a VOR sample at its instant sees it
                del self.pending[t_meas[2]]
                self._propagate_to(t_next)
                if self.t_filter <= t_next:  # not inside a gap the filters re-acquired across
                    self._process_measurement(t_meas[0], t_meas[1])
            elif t_vor == t_next and t_vor <= until and t_vor < t_step:  # at a step's instant: after it
                t_shot = t_meas[0] if t_meas else math.inf
                batch = []
                while self.vor_queue and self.vor_queue[0][0] <= until and self.vor_queue[0][0] < min(t_shot, t_step):
                    batch.append(self.vor_queue.popleft())
                self._process_vor(batch)
            else:
                self._propagate_to(t_step)
        self._check_outage(until)
        text = self.integrity.tick(until)
        if text:
            self._notice(until, "warning", text)

    def _next_measurement(self, until: float):
        """Earliest complete (or overdue) laser measurement the INS covers, not yet consumed."""
        while self.pending:
            key = min(self.pending)
            t = key / 1e6
            if self.t_filter is not None and t < self.t_filter:
                del self.pending[key]  # older than the filter: too late to use
                continue
            p = self.pending[key]
            if t <= until and ({"range", "az"} <= p.keys() or until >= t + PAIR_WAIT_S + EXTRAPOLATE_S):
                return t, p, key
            return None
        return None

    def _propagate_to(self, t: float) -> None:
        dt = t - self.t_filter
        if dt <= 0:
            return
        gap, end = self.ins.gap_in(self.t_filter, t)
        if gap > MAX_INS_GAP_S:
            self._bridge_gap(end, gap)  # to where the INS data resumes
            if end < t:
                self._propagate_to(t)
            return
        cached = self._steps.pop(self.t_filter, None) if self._steps else None
        if cached is not None and cached[0] == t:  # a whole step, discretised ahead with its neighbours
            _, lat, v_n, v_e, f_n, f_e, steps = cached
        else:
            mid = 0.5 * (self.t_filter + t)  # A at mid-step, as in the covariance analysis
            lat, _, _, v_n, v_e = self.ins.position_at(mid)
            a_n, a_e = self.ins.acceleration_at(mid)
            f_n, f_e = model.specific_force(lat, v_n, v_e, a_n, a_e, self.s)
            A = system_matrix_for(self.s, lat, v_n, v_e, f_n, f_e)  # one A for every filter
            steps = self._discretise(A, dt)
        for tr, (Phi, Qd) in zip(self.tracks.values(), steps, strict=True):
            tr.filt.propagate_with(Phi, Qd)
            if tr.history is not None:
                tr.history.add_segment(lat, v_n, v_e, f_n, f_e, dt, (Phi, Qd))
        self.t_filter = t
        if self.keep_history and abs(t / self.s.filter.step_s - round(t / self.s.filter.step_s)) < 1e-9:
            self._record()

    PREFETCH_STEPS = True
    """Discretise the whole steps a feed covers in one stacked call (a reference path turns it off)."""

    def _prefetch_steps(self, until: float) -> None:
        """The whole steps [j, j + 1] * step_s from the filter instant up to ``until``: their INS
        kinematics are all in the buffer now (nothing in this _advance changes it), so their A
        and Phi, Qd are built in one stacked call per process model instead of one call per
        step. :meth:`_propagate_to` takes each from here (the same mid-step kinematics it would
        compute; a step cut by a shot or a fix, or across a gap, is computed there as before)."""
        self._steps = {}
        step = self.s.filter.step_s
        j0 = math.floor(self.t_filter / step + 1e-9) + 1  # the first grid instant after t_filter
        t0 = [j * step for j in range(j0, math.floor(until / step + 1e-9))]
        if not self.PREFETCH_STEPS or len(t0) < 2:
            return
        t1 = [(j + 1) * step for j in range(j0, j0 + len(t0))]
        kin = []
        for a, b in zip(t0, t1, strict=True):
            mid = 0.5 * (a + b)
            lat, _, _, v_n, v_e = self.ins.position_at(mid)
            kin.append((lat, v_n, v_e, *self.ins.acceleration_at(mid)))
        lat, v_n, v_e, a_n, a_e = np.array(kin).T
        f_n, f_e = model.specific_force(lat, v_n, v_e, a_n, a_e, self.s)
        A = system_matrix_for(self.s, lat, v_n, v_e, f_n, f_e)
        dt = np.array(t1) - np.array(t0)
        per_track = self._discretise(A, dt)
        for m, (a, b) in enumerate(zip(t0, t1, strict=True)):
            self._steps[a] = (b, lat[m], v_n[m], v_e[m], f_n[m], f_e[m],
                              [(Phi[m], Qd[m]) for Phi, Qd in per_track])

    def _discretise(self, A: np.ndarray, dt: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """Phi, Qd over ``dt`` for each track, in order: one Van Loan per distinct process
        model, shared by the filters that have it (with the shipped consider treatment the
        three filters all carry the full model, so one matrix exponential serves them all)."""
        done: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        out = []
        for tr in self.tracks.values():
            f = tr.filt
            key = self._process_keys[f.name]
            if key not in done:
                done[key] = process_model(self.s, f.design, A, dt, f.process)
            out.append(done[key])
        return out

    def _bridge_gap(self, t: float, gap: float) -> None:
        """Cross a stretch without INS data honestly: the Markov states propagate exactly (their
        dynamics do not involve the trajectory), the INS errors' covariance is re-opened to P0
        and the position will be fixed anew and confirmed before any bin is recorded. One long
        constant-A step would model a trajectory the filter does not have, and the heading it
        then "learns" from the made-up specific force makes sigma_cal collapse."""
        lat = self.ins.position_at(self.t_filter)[0]
        A = system_matrix_for(self.s, lat, 0.0, 0.0, 0.0, 0.0)  # no kinematics assumed
        for tr, (Phi, Qd) in zip(self.tracks.values(), self._discretise(A, t - self.t_filter), strict=True):
            tr.filt.propagate_with(Phi, Qd)
            tr.filt.reacquire()
            if tr.history is not None:
                tr.history.add_break()  # the smoother must not carry information across
        self.t_filter = t
        self.vor_queue = deque(v for v in self.vor_queue if v[0] >= t)  # no INS position to place them
        self._notice(t, "warning", f"no INS data for {gap:.0f} s: filters re-acquire (INS covariance re-opened; "
                                   "the position is fixed anew and confirmed before bins are recorded)")
        if self.keep_history:
            self._record()

    def _record(self) -> None:
        for tr in self.tracks.values():
            self._record_one(tr, self.t_filter)

    @staticmethod
    def _record_one(tr: Track, t: float) -> None:
        f = tr.filt
        f.flush()
        tr.history.add_state(t, f.x[0], f.P[0], f.revision)

    def _process_measurement(self, t: float, p: dict[str, float]) -> None:
        target = int(p.get("target", 0))
        if not self._has_target(target):
            key = ("warning", f"laser shots on target {target} dropped: " + (
                "range and angles of one instant name different targets" if target < 0 else
                "the scenario has no such target"))
            if key not in self.notice_counts:
                self._notice(t, *key)
            else:
                self.notice_counts[key] += 1
            return
        self.current_target = target
        self.shots_by_target[target] = self.shots_by_target.get(target, 0) + 1
        lat, lon, alt, _, _ = self.ins.position_at(t)
        roll, pitch, yaw = self.ins.attitude_at(t)
        z = np.full(3, np.nan)
        frame = {}
        if "range" in p:
            z[0] = p["range"]
        if "az" in p:
            z[1], z[2] = attitude.platform_angles(p["az"], p["el"], roll, pitch, yaw)
            # the frame the angles were read in: R maps the body-frame resolver noise with it
            frame = {"attitude": (roll, pitch, yaw), "body_los": (p["az"], p["el"])}
        available = np.isfinite(z)
        self.last_measurement_t = t
        if self.in_outage:
            self.in_outage = False
            self._notice(t, "info", "laser measurements back after an outage")
        true_pos = self._truth_at(t)
        linearised = self._linearised(target, lat, lon, alt, frame)
        for tr, about in zip(self.tracks.values(), linearised, strict=True):
            f = tr.filt
            reopened = int(f.fixes_rejected[0] + f.reacquired[0])
            accept = self._update_shot(f, np.where(available, z, 0.0)[None], lat, lon, alt, available[None], target,
                                       about, **frame)
            if self.keep_history:
                if f.fixes_rejected[0] + f.reacquired[0] > reopened:
                    tr.history.add_break()  # the covariance was re-opened: nothing smoothed across
                self._record_one(tr, t)
            if f.reacquired[0] > tr.reacquired_noted:
                tr.reacquired_noted = int(f.reacquired[0])
                self._notice(t, "error", f"{f.name}-state filter re-acquiring: {REACQUIRE_AFTER} measurements in a "
                                         "row failed the gate, so its position covariance was reset")
            self._note_fix(tr, t)
            rejected = available & ~accept[0]
            if rejected.any():
                names = ", ".join(n for n, r in zip(model.MEASUREMENTS, rejected, strict=True) if r)
                self._notice(t, "warning", f"{f.name}-state filter gated an outlier ({names})")
            stat = f.window.statistic()
            tr.window_nis = tuple(v[0] for v in stat)
            tr.inconsistent = bool(inconsistent(f.window, self.s.filter.gate_probability, stat)[0])
        self._statuses(t, lat, lon, alt, true_pos)

    def validity(self, tr: Track) -> str:
        """The validity a profile point from this filter gets now (see VALIDITY)."""
        if not tr.filt.confirmed[0]:
            return "reacquiring"
        if tr.inconsistent:
            return "inconsistent"
        if self.in_outage:
            return "bridged"
        if self._uses_gnss(tr) and self.gnss_source is not None and not self.integrity.excluded:
            return "provisional"  # GNSS not yet vetted: a spoof detected within ROLLBACK_S replaces it
        return "ok"

    def _note_fix(self, tr: Track, t: float) -> None:
        """Notices for the first fix: contradicted (its shot excluded) or confirmed."""
        f = tr.filt
        if f.fixes_rejected[0] > tr.fixes_rejected_noted:
            tr.fixes_rejected_noted = int(f.fixes_rejected[0])
            self._notice(t, "warning", f"{f.name}-state filter: the next shot contradicted the position fix, so the "
                                       "fix's shot is excluded as an outlier and the position fixed anew")
        confirmed = bool(f.confirmed[0])
        if confirmed and not tr.confirmed_noted:
            self._notice(t, "info", f"{f.name}-state filter: position fix confirmed by the next shot")
        tr.confirmed_noted = confirmed

    def _process_gnss(self, fix: gnss.GnssFix) -> None:
        """Check a fix against the laser-only reference filter (:mod:`vorcal_link.integrity`),
        its estimate at the last filter instant carried to the fix by the velocity error; a fix
        that passes updates the filters that use GNSS, propagated to its instant first."""
        self._flush_vor()  # a detected spoof rolls back profile samples: they must all be in
        users = [tr for tr in self.tracks.values() if self._uses_gnss(tr)]
        if users and fix.t > self.t_filter:
            self._propagate_to(fix.t)
        reference = self.reference
        if reference is None:
            if not self.integrity.excluded:  # nothing to check against: GNSS is not trusted blindly
                self.integrity.info.state = "excluded"
                self._notice(fix.t, "error", "GNSS not used: every filter fuses it, so none can check it; "
                                             "run a laser-only filter beside (e.g. --filters 20,...)")
            return
        ref = reference.filt
        dt = max(fix.t - self.t_filter, 0.0)
        x = np.array(ref.full_state()[0], float)
        x[0:2] += x[2:4] * dt
        P = position_covariance_after(ref.P, np.array([dt]))[0]
        lat, lon, alt, _, _ = self.ins.position_at(fix.t)
        use, notice = self.integrity.check(fix, x, P, bool(ref.confirmed[0]), lat, lon, alt)
        if notice:
            self._notice(fix.t, *notice)
        if self.integrity.excluded and users and notice and notice[0] == "error":
            self._exclude_gnss(users, reference, fix.t)
        if use:
            self._gnss_update(users, fix, lat, lon, alt)

    @property
    def reference(self) -> Track | None:
        """The filter GNSS is checked against: the first one that does not use GNSS."""
        return next((tr for tr in self.tracks.values() if not self._uses_gnss(tr)), None)

    @staticmethod
    def _keep_recent(tr: Track, t, b, e, sg, truth, validity: str) -> None:
        """Keep samples for ROLLBACK_S; provisional ones that leave the window with GNSS still
        consistent are vetted: their bins count them as ok from then on."""
        if not len(t):
            return
        tr.recent.append((t, b, e, sg, np.full(len(t), np.nan) if truth is None else truth, validity))
        while tr.recent[0][0][-1] < t[-1] - ROLLBACK_S:
            _, ob, oe, osg, _, ov = tr.recent.popleft()
            _vet(tr.profile, ob, oe, osg, ov)

    def _exclude_gnss(self, users: list[Track], reference: Track, t: float) -> None:
        """GNSS was spoofed: each GNSS-aided filter takes the laser-only reference's estimate
        (its GNSS bias states back to their prior), and its last ROLLBACK_S of profile samples
        are replaced by the reference's, so the profile keeps only what the laser supports."""
        since = t - ROLLBACK_S
        ref_recent = list(reference.recent)
        for tr in users:
            adopt_reference(tr.filt, reference.filt, self.s, np.ones(1, bool))
            tr.filt.revision += 1  # x and P set from outside: the history keeps them
            removed = added = 0
            for rt, rb, re, rs, rtruth, rv in list(tr.recent):
                keep = rt >= since
                tr.profile.remove(rb[keep], re[keep], rs[keep], rv)
                _vet(tr.profile, rb[~keep], re[~keep], rs[~keep], rv)  # older than the window: it stands
                removed += int(keep.sum())
                if tr.truth_residual is not None and np.isfinite(rtruth).all():
                    tr.truth_residual.remove(rb[keep], rtruth[keep], rs[keep])
            for rt, rb, re, rs, rtruth, rv in ref_recent:
                keep = rt >= since
                tr.profile.add(rb[keep], re[keep], rs[keep], rv)
                added += int(keep.sum())
                if tr.truth_residual is not None and np.isfinite(rtruth).all():
                    tr.truth_residual.add(rb[keep], rtruth[keep], rs[keep])
            tr.recent.clear()
            self.gnss_replaced.add(tr.filt.name)
            self.integrity.info.replaced[tr.filt.name] = {"at_t": t, "since_t": since, "samples_removed": removed,
                                                          "samples_added": added}
        self._notice(t, "warning", f"GNSS-aided filters ({', '.join(f.filt.name for f in users)}) reset to the "
                                   f"laser-only solution; their last {ROLLBACK_S:.0f} s of profile samples replaced "
                                   "by the laser-only filter's (and their smoothed profile is the laser-only one)")

    def _gnss_update(self, users: list[Track], fix: gnss.GnssFix, lat: float, lon: float, alt: float) -> None:
        """A fix that passed the integrity check through the GNSS measurement models: position
        as its N, E, D offset from the INS position (D only where the fix has a height), and
        velocity less the INS velocity where the scenario fuses it and the fix carries it."""
        if not users:
            return
        nav = measurements.Nav(np.array([lat]), np.array([lon]), np.array([alt]))
        z = measurements.fix_offset(fix.lat, fix.lon, alt if fix.alt is None else fix.alt, nav)
        avail = np.array([[True, True, fix.alt is not None]])
        pos_model = measurements.GnssPosition.from_scenario(self.s)
        vel = None
        if self.s.gnss.velocity and fix.v_n is not None:
            _, _, _, v_n, v_e = self.ins.position_at(fix.t)
            vel = np.array([[fix.v_n - v_n, fix.v_e - v_e]])
        for tr in users:
            tr.filt.flush()
            tr.filt.update_with(pos_model, z, nav, available=avail)
            if vel is not None:
                tr.filt.update_with(measurements.GnssVelocity.from_scenario(self.s), vel, nav)
            if self.keep_history:
                self._record_one(tr, fix.t)

    def gnss_summary(self) -> dict | None:
        """GNSS state for displays and reports; None when no GNSS message has been seen."""
        if self.gnss_source is None:
            return None
        d = self.integrity.info.as_dict()
        d["source"] = f"{self.gnss_source[0]} {self.gnss_source[1]}/{self.gnss_source[2]}"
        d["used_by"] = [n for n, tr in self.tracks.items() if self._uses_gnss(tr)]
        return d

    @staticmethod
    def _uses_gnss(tr: Track) -> bool:
        return tr.filt.design.uses_kind("gnss")

    def target_name(self, target: int | None) -> str | None:
        if target is None:
            return None
        if target == 0:
            return "VOR station"
        name = self.s.targets[target - 1].name if 0 < target <= len(self.s.targets) else ""
        return name or f"target {target}"

    def _has_target(self, target: int) -> bool:
        return 0 <= target <= len(self.s.targets)

    def _linearised(self, target: int, lat: float, lon: float, alt: float,
                    frame: dict) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Every filter's (h, D) of the target's laser model at its own estimate, from one
        vectorised call (each filter's own would cost about as much: arrays of one run are all
        call overhead), and the shot's R in its ``frame``, which all share. The filters all
        share the scenario's state space and target models."""
        filts = [tr.filt for tr in self.tracks.values()]
        if not filts:
            return []
        sight = filts[0].sights[target]
        X = np.concatenate([f.full_state() for f in filts])  # flushed: each filter's estimate now
        nav = measurements.Nav(*(np.full(len(filts), v, float) for v in (lat, lon, alt)))
        h, D = sight.linearise(X, nav)
        one = {k: tuple(np.full(1, a, float) for a in v) for k, v in frame.items()}  # as update() takes them
        R = sight.covariance(measurements.Nav(np.full(1, lat), np.full(1, lon), np.full(1, alt), **one))
        return [(h[i:i + 1], D[i:i + 1], R) for i in range(len(filts))]

    @staticmethod
    def _update_shot(f: ErrorStateFilter, z, lat, lon, alt, available, target: int, about=None, **frame):
        """A laser shot through the measurement model of its target (``frame``: the attitude and
        body angles it was read with; ``about``: its linearisation, :meth:`ErrorStateFilter.update`)."""
        return f.update(z, lat, lon, alt, available=available, target=target, about=about, **frame)

    def _statuses(self, t: float, lat: float, lon: float, alt: float, true_pos) -> None:
        """Every filter's status after a shot. Their corrected positions, bearings, sigma_cal and
        (with a simulator's truth) NEES come from one vectorised call for all filters: on arrays
        of one run each filter's own would cost as much, all of it call overhead."""
        tracks = list(self.tracks.values())
        if not tracks:
            return
        clat, clon, _ = model.corrected_position(np.concatenate([tr.filt.full_state() for tr in tracks]), lat, lon, alt)
        P_rr = np.stack([tr.filt.P[0, :2, :2] for tr in tracks])
        bearing, rng = self.station.bearing_and_distance(clat, clon, alt)
        sigma_cal = cal_sigma_deg(P_rr, bearing, rng)
        nees = true_err = [None] * len(tracks)
        if true_pos is not None:
            m, n = geometry.radii(lat)
            e = np.stack([(clat - true_pos[0]) * (m + alt), (clon - true_pos[1]) * (n + alt) * math.cos(lat)], axis=-1)
            true_err = [float(v) for v in np.hypot(e[:, 0], e[:, 1])]
            nees = [float(v) for v in np.einsum("fi,fi->f", e, np.linalg.solve(P_rr, e[..., None])[..., 0])]
        for i, tr in enumerate(tracks):
            self._status(tr, t, float(sigma_cal[i]), nees[i], true_err[i])

    def _status(self, tr: Track, t: float, sigma_cal_deg: float, nees: float | None, true_err: float | None) -> None:
        f = tr.filt
        P = f.P[0]
        nis_sum, dof, _ = tr.window_nis
        gated, tested = (int(v[0]) for v in f.window.gated_count())
        too_large = dof >= 15 and nis_sum > kalman.gate_threshold(1.0 - DIVERGED_P, dof)
        too_often_gated = gated > 1 and gated_tail(gated, tested, self.s.filter.gate_probability) < DIVERGED_P
        diverged = not bool(f.is_positive_definite()[0]) or too_large or too_often_gated
        tr.status = FilterStatus(
            t=t, filter=f.name, sigma_cal_deg=sigma_cal_deg,
            sigma_north_m=float(math.sqrt(max(P[0, 0], 0))), sigma_east_m=float(math.sqrt(max(P[1, 1], 0))),
            nis=float(nis_sum / dof) if dof else float("nan"), nees=nees, gated=int(f.stats.gated.sum()),
            updates=f.stats.updates, diverged=diverged,
            innovation=[float(v) for v in f.stats.last_innovation[0]], true_error_m=true_err,
            model=self.s.filter.model,
        )
        self.events.append(tr.status.event())
        if diverged and not tr.diverged_noted:
            tr.diverged_noted = True
            why = (f"{gated} of its last {tested} measurement components failed the gate" if too_often_gated
                   else f"covariance not positive definite or innovations {nis_sum / max(dof, 1):.1f}x too large")
            self._notice(t, "error", f"{f.name}-state filter looks divergent ({why})")

    def _process_vor(self, batch: list[tuple[float, float]]) -> None:
        """VOR samples between two filter instants share one estimate per filter: take that
        estimate now (x and the position/velocity block of P) with each sample's INS position,
        and leave the geometry for :meth:`_flush_vor`, which runs it over every staged batch of
        every filter in one vectorised call. Its events take this batch's place in order."""
        t = [b[0] for b in batch]
        position_at = self.ins.position_at
        pos = [position_at(ti) for ti in t]  # now: a late INS sample must not move it
        states = []
        for tr in self.tracks.values():
            validity = self.validity(tr)
            if validity != "reacquiring":
                tr.reacquiring_open = False
            elif tr.reacquiring_open:
                tr.reacquiring_spans[-1][1] = float(t[-1])
            else:
                tr.reacquiring_spans.append([float(t[0]), float(t[-1])])
                tr.reacquiring_open = True
            f = tr.filt
            f.flush()
            states.append((f.x[0].copy(), f.P[0, :4, :4].copy(), validity))
        updated = next(iter(self.tracks.values())).filt.stats.updates > 0
        recent = self.gnss_source is not None and not self.integrity.excluded
        self._staged_vor.append((batch, pos, self.t_filter, states, updated, recent))
        self.events.append(STAGED)  # where this batch's profile points go

    def _flush_vor(self) -> None:
        """The staged VOR batches through the geometry at once, then binned batch by batch in
        the order they were staged (see :meth:`_process_vor`)."""
        staged, self._staged_vor = self._staged_vor, []
        if not staged:
            return
        tracks = list(self.tracks.values())
        sizes = np.array([len(b[0]) for b in staged])
        samples = np.array([v for b in staged for v in b[0]])  # t, radial
        t_all, radial = samples[:, 0], samples[:, 1]
        pos = np.array([p for b in staged for p in b[1]])
        dt = np.maximum(t_all - np.repeat([b[2] for b in staged], sizes), 0.0)
        if self.keep_history:
            self.vor_samples.extend(np.column_stack([t_all, radial, pos[:, :3]]))
        rep = len(tracks)
        x = np.zeros((rep * len(t_all), tracks[0].filt.space.n))
        for j, tr in enumerate(tracks):
            x[j * len(t_all):(j + 1) * len(t_all), tr.filt.index] = np.repeat(
                np.stack([b[3][j][0] for b in staged]), sizes, axis=0)
        P4 = np.concatenate([np.repeat(np.stack([b[3][j][1] for b in staged]), sizes, axis=0) for j in range(rep)])
        P_rr = position_covariance_after(P4, np.tile(dt, rep))
        bearing, err, sigma, ned = self._vor_errors(x, P_rr, np.tile(dt, rep), np.tile(radial, rep),
                                                    np.tile(pos[:, 0], rep), np.tile(pos[:, 1], rep),
                                                    np.tile(pos[:, 2], rep))
        n_all = len(dt)
        b_deg_all = np.degrees(bearing)
        truth_all = None if self.truth_profile is None else err - self.truth_profile(bearing)
        max_sigma = self.s.calibration.max_point_sigma_deg
        out: list[list[dict]] = []
        lo = 0
        for (_, _, _, states, updated, recent), n in zip(staged, sizes, strict=True):
            t = t_all[lo:lo + n]
            evs: list[dict] = []
            for j, tr in enumerate(tracks):
                sl = slice(j * n_all + lo, j * n_all + lo + n)
                e, sg, b_deg = err[sl], sigma[sl], b_deg_all[sl]
                validity = states[j][2]
                use = (sg <= max_sigma) & (validity != "reacquiring")
                idx = tr.profile.add(b_deg[use], e[use], sg[use], validity) if use.all() else None
                if idx is None:
                    idx = tr.profile.bin_of(b_deg)
                    tr.profile.add(b_deg[use], e[use], sg[use], validity)
                counts = tr.profile.count[idx]
                truth = None
                if truth_all is not None:
                    truth = truth_all[sl]
                    tr.true_profile_errors.extend(truth[use].tolist())
                    tr.truth_residual.add(b_deg[use], truth[use], sg[use])
                if recent:
                    self._keep_recent(tr, t[use], b_deg[use], e[use], sg[use], None if truth is None else truth[use],
                                      validity)
                name = tr.filt.name
                use_l, t_l, b_l, e_l, s_l = use.tolist(), t.tolist(), b_deg.tolist(), e.tolist(), sg.tolist()
                idx_l, c_l = idx.tolist(), counts.tolist()
                tru_l = [None] * n if truth is None else truth.tolist()
                evs += [{"type": "profile_point", "t": t_l[i], "filter": name, "bearing_deg": b_l[i],
                         "error_deg": e_l[i], "sigma_deg": s_l[i], "bin": idx_l[i], "count": c_l[i],
                         "true_error_deg": tru_l[i], "binned": use_l[i], "validity": validity} for i in range(n)]
            last = lo + n - 1  # the first filter's position at the batch's last sample
            self._track_progress(float(b_deg_all[last]), float(np.hypot(*ned[last, :2])), ned[last], updated)
            out.append(evs)
            lo += n
        pending = iter(out)
        events: list[dict] = []
        for ev in self.events:
            if ev is STAGED:
                events += next(pending)
            else:
                events.append(ev)
        self.events = events

    def _vor_errors(self, x, P_rr, dt, radial, lat, lon, alt):
        """VOR error and its calibration sigma, vectorised over samples.

        ``x`` (S, 20) is the estimate at the last filter instant; a sample ``dt`` later sees the
        position error grown by dv dt; ``P_rr`` (S, 2, 2) is the position covariance at the
        sample. Returns bearing (rad), error (deg), sigma (deg) and the NED offset from the station.
        """
        x = np.array(x, float)
        x[:, 0:2] += x[:, 2:4] * dt[:, None]
        clat, clon, _ = model.corrected_position(x, lat, lon, alt)
        ned = self.station.ned_offset(clat, clon, alt)
        bearing, ground_range = geometry.bearing_of(ned)
        sigma = cal_sigma_deg(P_rr, bearing, ground_range)
        err = calibration.vor_error_deg(radial, bearing, self.s.station.declination_deg)
        return bearing, err, sigma, ned

    def _track_progress(self, bearing_deg: float, range_m: float, ned: np.ndarray, updated: bool) -> None:
        # signed sweep, counted from the first position fix (``updated``: the first filter had
        # one): jitter and the first correction (kilometres) must not count as progress
        if self._last_bearing is not None and updated:
            self.bearing_sweep_deg += float(calibration.wrap_deg(bearing_deg - self._last_bearing))
        self._last_bearing = bearing_deg if updated else None
        self.current_bearing_deg, self.current_range_m = bearing_deg, range_m
        self.corrected_ne = (float(ned[0]), float(ned[1]))

    def _check_outage(self, until: float) -> None:
        if self.last_measurement_t is None or self.in_outage:
            return
        if until - self.last_measurement_t > OUTAGE_FACTOR * self.s.sensors.measurement_interval_s:
            self.in_outage = True
            self._notice(until, "warning", f"no laser measurement for {until - self.last_measurement_t:.0f} s (outage)")

    def _truth_at(self, t: float):
        """Simulator truth (lat, lon) within 0.2 s of ``t``, if the source sends it."""
        if not self.truth:
            return None
        truth = self.truth  # in time order: searched where it lies, not copied (600 entries a shot)
        i = bisect.bisect_left(truth, t, key=_first)
        best = min((j for j in (i - 1, i) if 0 <= j < len(truth)), key=lambda j: abs(truth[j][0] - t))
        if abs(truth[best][0] - t) > 0.2:
            return None
        return truth[best][1], truth[best][2]

    def _notice(self, t: float, level: str, text: str) -> None:
        key = (level, text)
        self.notice_counts[key] = self.notice_counts.get(key, 0) + 1
        self.events.append(Notice(t, level, text).event())

    # ------------------------------------------------------------------ output

    @property
    def circuits(self) -> float:
        return abs(self.bearing_sweep_deg) / 360.0

    @property
    def elapsed_s(self) -> float:
        return 0.0 if self.t_first is None else self.t_last - self.t_first

    def profile_tables(self) -> dict[str, dict[str, np.ndarray]]:
        return {name: tr.profile.table() for name, tr in self.tracks.items()}

    def smoothed_profiles(self) -> dict[str, dict[str, np.ndarray]]:
        """Fixed-interval (RTS) smoothing of each filter's history, then the profile again from
        the smoothed positions. Needs ``keep_history``."""
        out = {}
        v = self.vor_samples.all()
        smoothable = [name for name, tr in self.tracks.items() if name not in self.gnss_replaced
                      and tr.history is not None and len(tr.history) >= 2]
        smoothed = dict(zip(smoothable, smooth_together([self.tracks[n].history for n in smoothable]), strict=True))
        for name, tr in self.tracks.items():
            if name in self.gnss_replaced:
                continue  # below: the reference's (the spoofed stretch has no trustworthy history)
            if name not in smoothed:
                out[name] = tr.profile.table()
                continue
            ts, xs, Pss = smoothed.pop(name)
            prof = calibration.Profile(self.s.calibration.bin_deg)
            if len(v):
                k = np.maximum(np.searchsorted(ts, v[:, 0], side="right") - 1, 0)
                x = np.zeros((len(k), tr.filt.space.n))
                x[:, tr.filt.index] = xs[k]
                dt = v[:, 0] - ts[k]
                P_rr = position_covariance_after(Pss[k], dt)
                bearing, err, sigma, _ = self._vor_errors(x, P_rr, dt, v[:, 1], v[:, 2], v[:, 3], v[:, 4])
                use = sigma <= self.s.calibration.max_point_sigma_deg
                for t0, t1 in tr.reacquiring_spans:  # as in the filtered profile: no confirmed fix
                    use &= ~((v[:, 0] >= t0) & (v[:, 0] <= t1))
                prof.add(np.degrees(bearing[use]), err[use], sigma[use])
            out[name] = prof.table()
            out[name]["validity"] = np.where(prof.count > 0, tr.profile.validity(), "ok").astype(object)
            if self.truth_profile is not None and len(v):  # simulation: error against the true station
                res = calibration.Profile(self.s.calibration.bin_deg)
                res.add(np.degrees(bearing[use]), err[use] - self.truth_profile(bearing[use]), sigma[use])
                out[name]["true_residual_deg"] = res.table()["error_deg"]
        for name in self.gnss_replaced:
            out[name] = out[self.reference.filt.name]
        return {name: out[name] for name in self.tracks}


def _first(item: tuple) -> Any:
    return item[0]


def _vet(profile: calibration.Profile, b, e, sg, validity: str) -> None:
    """Provisional samples whose GNSS is now vetted count as ok (the others keep their state)."""
    if validity == "provisional" and len(b):
        profile.remove(b, e, sg, "provisional")
        profile.add(b, e, sg, "ok")


PIPELINE_HANDLERS = {
    "GLOBAL_POSITION_INT": Pipeline._on_position,
    "ATTITUDE": Pipeline._on_attitude,
    "ALTITUDE": Pipeline._on_altitude,
    "VORCAL_LASER_RANGE": Pipeline._on_laser,
    "VORCAL_LOS_ANGLES": Pipeline._on_angles,
    "VORCAL_VOR_RADIAL": Pipeline._on_vor,
    "SIM_STATE": Pipeline._on_sim_state,
    "SYSTEM_TIME": Pipeline._on_system_time,
    "HEARTBEAT": Pipeline._on_heartbeat,
    asv_sdr.RECORD_VOR: Pipeline._on_asv_vor,
    "GPS_RAW_INT": Pipeline._on_gps_raw,
    "GPS_INPUT": Pipeline._on_gps_input,
}
