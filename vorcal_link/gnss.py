"""GNSS fixes from the wire: GPS_RAW_INT, GPS_INPUT, an asv-soft record's GNSS fields, and
GLOBAL_POSITION_INT only where the user says it is GNSS.

Every form becomes one :class:`GnssFix` on the aircraft clock. GPS_RAW_INT and GPS_INPUT stamp
``time_usec`` as "UNIX epoch or time since boot"; a value past :data:`UNIX_AFTER_US` (2001) is
UNIX time and is mapped with the aircraft's SYSTEM_TIME offset, like the asv-soft record. The
accuracies (h_acc, v_acc, vel_acc in mm and mm/s) are MAVLink 2 extensions: 0 or UINT32_MAX
means unknown, and then so does the fix's accuracy here (None).

GLOBAL_POSITION_INT is the autopilot's fused solution, not a measurement: it is the INS input
of the pipeline. With ``--gnss-from-global-position SYS/COMP`` the messages of that one source
are taken as GNSS fixes (a separate receiver that publishes its solution that way) and no
longer as INS; everything else stays as it was.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

UNIX_AFTER_US = 1_000_000_000_000_000  # 2001-09-09 in UNIX us; 31 years as time since boot
UNKNOWN_U32 = (0, 0xFFFFFFFF)
FIX_2D = 2  # GPS_FIX_TYPE_2D_FIX: anything below carries no position
GPS_INPUT_IGNORE_ALT = 1
GPS_INPUT_IGNORE_VEL_HORIZ = 8
GPS_INPUT_IGNORE_HORIZONTAL_ACCURACY = 64
GPS_INPUT_IGNORE_VERTICAL_ACCURACY = 128
GPS_INPUT_IGNORE_SPEED_ACCURACY = 32


@dataclass(frozen=True)
class GnssFix:
    """One GNSS position (and velocity where given) on the aircraft clock."""

    t: float  # s, aircraft time since boot
    lat: float  # rad
    lon: float  # rad
    alt: float | None  # m: ellipsoidal where the sender gives it, else MSL; None if not sent
    fix_type: int
    h_acc: float | None = None  # m, 1 sigma as the receiver states it; None = unknown
    v_acc: float | None = None
    v_n: float | None = None  # m/s
    v_e: float | None = None
    vel_acc: float | None = None  # m/s
    source: str = "GPS_RAW_INT"


def _acc(value: int) -> float | None:
    return None if value in UNKNOWN_U32 else value / 1000.0


def aircraft_time(time_usec: int, unix_offset_us: int | None) -> float | None:
    """``time_usec`` (UNIX or since boot) as aircraft time since boot (s); None while a UNIX
    stamp cannot be mapped yet (no SYSTEM_TIME)."""
    if time_usec < UNIX_AFTER_US:
        return time_usec / 1e6
    if unix_offset_us is None:
        return None
    return (int(time_usec) - unix_offset_us) / 1e6


def from_gps_raw_int(m: Any, unix_offset_us: int | None) -> GnssFix | None:
    """GPS_RAW_INT -> fix; None without a 2D/3D fix or a placeable time."""
    t = aircraft_time(m.time_usec, unix_offset_us)
    if t is None or m.fix_type < FIX_2D:
        return None
    alt = m.alt_ellipsoid if m.alt_ellipsoid else m.alt
    v_n = v_e = None
    if m.vel != 0xFFFF and m.cog != 0xFFFF:
        cog = math.radians(m.cog / 100.0)
        v_n, v_e = m.vel / 100.0 * math.cos(cog), m.vel / 100.0 * math.sin(cog)
    return GnssFix(t, math.radians(m.lat * 1e-7), math.radians(m.lon * 1e-7), alt / 1000.0, m.fix_type,
                   _acc(m.h_acc), _acc(m.v_acc), v_n, v_e, _acc(m.vel_acc), "GPS_RAW_INT")


def from_gps_input(m: Any, unix_offset_us: int | None) -> GnssFix | None:
    """GPS_INPUT (a companion computer's receiver) -> fix, honouring its ignore flags."""
    t = aircraft_time(m.time_usec, unix_offset_us)
    if t is None or m.fix_type < FIX_2D:
        return None
    ign = m.ignore_flags

    def given(flag: int, value: float) -> float | None:
        return None if ign & flag or not value > 0 else float(value)

    vel = not ign & GPS_INPUT_IGNORE_VEL_HORIZ
    return GnssFix(t, math.radians(m.lat * 1e-7), math.radians(m.lon * 1e-7),
                   None if ign & GPS_INPUT_IGNORE_ALT else float(m.alt), m.fix_type,
                   given(GPS_INPUT_IGNORE_HORIZONTAL_ACCURACY, m.horiz_accuracy),
                   given(GPS_INPUT_IGNORE_VERTICAL_ACCURACY, m.vert_accuracy),
                   float(m.vn) if vel else None, float(m.ve) if vel else None,
                   given(GPS_INPUT_IGNORE_SPEED_ACCURACY, m.speed_accuracy), "GPS_INPUT")


def from_global_position_int(m: Any) -> GnssFix:
    """GLOBAL_POSITION_INT of a source the user named as GNSS: no accuracy given."""
    return GnssFix(m.time_boot_ms / 1e3, math.radians(m.lat * 1e-7), math.radians(m.lon * 1e-7), m.alt / 1000.0,
                   3, None, None, m.vx / 100.0, m.vy / 100.0, None, "GLOBAL_POSITION_INT")


def from_asv_record(m: Any, unix_offset_us: int | None) -> GnssFix | None:
    """The GNSS fields of an asv-soft VOR record (the payload's own receiver)."""
    if unix_offset_us is None or m.gnss_fix_type < FIX_2D:
        return None
    t = (int(m.time_unix_usec) - unix_offset_us) / 1e6
    alt = m.gnss_alt_ellipsoid if m.gnss_alt_ellipsoid else m.gnss_alt
    return GnssFix(t, math.radians(m.gnss_lat * 1e-7), math.radians(m.gnss_lon * 1e-7), alt / 1000.0,
                   m.gnss_fix_type, _acc(m.gnss_h_acc), _acc(m.gnss_v_acc), None, None, _acc(m.gnss_vel_acc),
                   "ASV_SDR_RECORD_DATA_VOR")


def parse_source(text: str) -> tuple[int, int]:
    """``SYS/COMP`` (e.g. 1/220) -> (sysid, compid); ValueError names what is wrong."""
    try:
        sys_id, comp_id = (int(v) for v in text.split("/"))
    except ValueError:
        raise ValueError(f"expected SYSID/COMPID such as 1/220, got {text!r}") from None
    if not (1 <= sys_id <= 255 and 0 <= comp_id <= 255):
        raise ValueError(f"SYSID must be 1..255 and COMPID 0..255, got {text!r}")
    return sys_id, comp_id
