"""The simulated GNSS receiver on the wire: fixes as GPS_RAW_INT, a spoofer and a jammer.

The fixes themselves (truth + Gauss-Markov bias + white noise at the scenario's grade) come from
:func:`sim.sortie.simulate`; this module adds what happens between the receiver and the link:

* **Spoofer** (``faults.gnss_spoof_m`` > 0): from ``gnss_spoof_start_s`` the reported position
  is dragged towards ``gnss_spoof_bearing_deg`` along d(t) = A (1 - cos(pi u)) / 2,
  u = (t - start) / ramp clipped to [0, 1]: it starts and ends without a jump in velocity (a
  careful spoofer keeps the receiver locked), and the reported velocity carries d'(t), so
  position and velocity agree with each other and only disagree with the laser.
* **Jammer** (``faults.gnss_jam_s``): the receiver keeps reporting, with no fix.

GPS_RAW_INT carries the receiver's stated accuracies (h_acc, v_acc, vel_acc): the grade's white
and bias sigmas combined, which a spoofer leaves as they were.
"""

from __future__ import annotations

import numpy as np

from vorcal_link import geometry
from vorcal_link.config import Scenario

GPS_FIX_TYPE_NO_FIX, GPS_FIX_TYPE_3D_FIX = 1, 3


def spoof_offset(s: Scenario, t) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """North and east pull (m) of the spoofer at sortie time ``t``, and its rate (m/s)."""
    f = s.faults
    t = np.asarray(t, float)
    u = np.clip((t - f.gnss_spoof_start_s) / f.gnss_spoof_ramp_s, 0.0, 1.0)
    d = f.gnss_spoof_m * (1 - np.cos(np.pi * u)) / 2
    rate = np.where((u > 0) & (u < 1), f.gnss_spoof_m * np.pi / (2 * f.gnss_spoof_ramp_s) * np.sin(np.pi * u), 0.0)
    b = np.radians(f.gnss_spoof_bearing_deg)
    return d * np.cos(b), d * np.sin(b), rate * np.cos(b), rate * np.sin(b)


def jammed(s: Scenario, t) -> np.ndarray:
    """True where a jammer denies GNSS at sortie time ``t``."""
    t = np.asarray(t, float)
    out = np.zeros(t.shape, bool)
    jam = s.faults.gnss_jam_s
    for a, b in zip(jam[::2], jam[1::2], strict=True):
        out |= (t >= a) & (t < b)
    return out


def reported_fixes(s: Scenario, t, lat, lon, alt, vel):
    """What the receiver reports at sortie times ``t`` for fixes ``lat, lon`` (rad), ``alt`` (m)
    and velocity ``vel`` (G, 2) or None: the spoofer's pull applied. Returns lat, lon, alt,
    v_n, v_e (None without velocity) and the fix type of each."""
    dn, de, rn, re = spoof_offset(s, t)
    m, n = geometry.radii(np.asarray(lat, float))
    lat2 = lat + dn / (m + alt)
    lon2 = lon + de / ((n + alt) * np.cos(lat))
    v_n = v_e = None
    if vel is not None:
        v_n, v_e = vel[:, 0] + rn, vel[:, 1] + re
    fix = np.where(jammed(s, t), GPS_FIX_TYPE_NO_FIX, GPS_FIX_TYPE_3D_FIX)
    return lat2, lon2, np.asarray(alt, float), v_n, v_e, fix


def gps_raw_int(mav, s: Scenario, time_usec: int, lat: float, lon: float, alt: float, v_n: float | None,
                v_e: float | None, fix_type: int):
    """One GPS_RAW_INT: MSL and ellipsoid altitude alike (the simulator has no geoid), the
    grade's accuracies; with no fix, position fields zero and accuracies unknown."""
    g = s.gnss.grade_values()
    if fix_type < 2:
        return mav.gps_raw_int_encode(time_usec, fix_type, 0, 0, 0, 65535, 65535, 65535, 65535, 0,
                                      alt_ellipsoid=0, h_acc=0, v_acc=0, vel_acc=0, hdg_acc=0, yaw=0)
    h_acc = np.hypot(g.white_horizontal_m, g.bias_horizontal_m)
    v_acc = np.hypot(g.white_vertical_m, g.bias_vertical_m)
    if v_n is None:
        vel, cog = 65535, 65535
    else:
        vel = int(round(np.hypot(v_n, v_e) * 100))
        cog = int(round(np.degrees(np.arctan2(v_e, v_n)) * 100)) % 36000
    alt_mm = int(round(alt * 1000))
    return mav.gps_raw_int_encode(
        time_usec, fix_type, int(round(np.degrees(lat) * 1e7)), int(round(np.degrees(lon) * 1e7)), alt_mm,
        100, 150, vel, cog, 12, alt_ellipsoid=alt_mm, h_acc=int(round(h_acc * 1000)), v_acc=int(round(v_acc * 1000)),
        vel_acc=int(round(g.velocity_mps * 1000)), hdg_acc=0, yaw=0)
