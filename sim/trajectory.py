"""Sortie trajectories about the station: a circle (with optional transit leg and a smooth
turn entry) and an ellipse, the other pattern the paper tried.

The circle is built from a curvature profile kappa(s) along the path: heading is its
integral, velocity V (cos chi, sin chi), acceleration V^2 kappa (-sin chi, cos chi). That makes
the turn entry a clothoid (curvature ramped over ``ENTRY_RAMP_S``) instead of a step in bank.
The path is then shifted so the orbit is centred on the station.
"""

from __future__ import annotations

import numpy as np

from vorcal_link import geometry
from vorcal_link.config import Scenario
from vorcal_link.model import Station
from vorcal_link.trajectory import Trajectory

ENTRY_RAMP_S = 10.0
FINE_DT = 0.02


def circuit_time(s: Scenario) -> float:
    """Seconds for one circuit of the configured orbit."""
    o = s.orbit
    if o.pattern == "ellipse":
        a, b = o.radius_m, o.radius_m * o.ellipse_ratio
        h = ((a - b) / (a + b)) ** 2  # Ramanujan's perimeter
        return np.pi * (a + b) * (1 + 3 * h / (10 + np.sqrt(4 - 3 * h))) / o.speed_mps
    return 2 * np.pi * o.radius_m / o.speed_mps


def duration(s: Scenario) -> float:
    """Whole sortie: transit, then the circuits."""
    return s.orbit.transit_s + s.orbit.circuits * circuit_time(s)


def _curvature_path(s: Scenario, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """North/east position, velocity and acceleration from the curvature profile."""
    o = s.orbit
    v, sign = o.speed_mps, (1.0 if o.direction == "cw" else -1.0)
    turn_r = o.radius_m
    k0 = sign / turn_r
    t_orbit = t - o.transit_s
    ramp = ENTRY_RAMP_S if o.transit_s > 0 else 0.0
    kappa = np.where(t_orbit < 0, 0.0, k0)
    if ramp:
        # ramp over the last seconds of the transit so the orbit proper starts at full bank
        kappa = np.where((t_orbit < 0) & (t_orbit > -ramp), k0 * (1 + t_orbit / ramp), kappa)
    # heading: chi(t) = chi0 + integral of V kappa; integrate on the fine grid
    dt = np.diff(t, prepend=t[0])
    chi = np.cumsum(v * 0.5 * (kappa + np.concatenate([kappa[:1], kappa[:-1]])) * dt)
    vn, ve = v * np.cos(chi), v * np.sin(chi)
    an, ae = -v * kappa * ve, v * kappa * vn
    pn = np.cumsum(0.5 * (vn + np.concatenate([vn[:1], vn[:-1]])) * dt)
    pe = np.cumsum(0.5 * (ve + np.concatenate([ve[:1], ve[:-1]])) * dt)
    return pn, pe, vn, ve, an, ae, chi, kappa


def generate(s: Scenario, dt: float = 1.0, t_end: float | None = None) -> Trajectory:
    """The sortie sampled every ``dt`` seconds from t = 0 (start of transit, or of the orbit)."""
    o = s.orbit
    t_end = duration(s) if t_end is None else t_end
    n_out = int(np.floor(t_end / dt + 1e-9)) + 1
    t_out = np.arange(n_out) * dt
    sub = max(1, int(round(dt / FINE_DT)))
    t = np.arange((n_out - 1) * sub + 1) * (dt / sub)
    v = o.speed_mps
    if o.pattern == "ellipse":
        pn, pe, vn, ve, an, ae, chi, kappa = _ellipse(s, t)
    else:
        pn, pe, vn, ve, an, ae, chi, kappa = _curvature_path(s, t)
        # place the orbit: at t = transit the aircraft is at start bearing, centre at station
        i0 = int(round(o.transit_s / (dt / sub)))
        sign = 1.0 if o.direction == "cw" else -1.0
        turn_r = o.radius_m
        # rotate so the heading at orbit entry is tangent at the start bearing
        b0 = np.radians(o.start_bearing_deg)
        chi_entry = b0 + sign * np.pi / 2
        rot = chi_entry - chi[i0]
        c, s_ = np.cos(rot), np.sin(rot)
        pn, pe = c * pn - s_ * pe, s_ * pn + c * pe
        vn, ve = c * vn - s_ * ve, s_ * vn + c * ve
        an, ae = c * an - s_ * ae, s_ * an + c * ae
        chi = chi + rot
        # centre of the first turn of the orbit
        cn = pn[i0] + sign * turn_r * -np.sin(chi[i0])
        ce = pe[i0] + sign * turn_r * np.cos(chi[i0])
        pn, pe = pn - cn, pe - ce
    keep = slice(None, None, sub)
    st = Station.from_scenario(s)
    lat, lon, alt = geometry.offset_to_geodetic(
        st.lat, st.lon, st.alt, pn[keep], pe[keep], st.alt + o.altitude_m
    )
    lateral = v * kappa[keep] * v
    return Trajectory(
        t=t_out,
        lat=lat,
        lon=lon,
        alt=np.asarray(alt, float),
        v_n=vn[keep],
        v_e=ve[keep],
        a_n=an[keep],
        a_e=ae[keep],
        heading=np.mod(chi[keep], 2 * np.pi),
        roll=np.arctan2(lateral, s.earth.gravity),
    )


def _ellipse(s: Scenario, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """An ellipse about the station (semi-axes radius and radius x ratio), flown at constant
    speed by arc-length reparametrisation. No transit leg."""
    o = s.orbit
    a, b = o.radius_m, o.radius_m * o.ellipse_ratio
    sign = 1.0 if o.direction == "cw" else -1.0
    th = np.linspace(0, 2 * np.pi, 20001)
    b0 = np.radians(o.start_bearing_deg)
    # bearing-parametrised: north = a cos, east = b sin, then rotated to start bearing
    ds = np.hypot(a * np.sin(th), b * np.cos(th))
    arc = np.concatenate([[0], np.cumsum(0.5 * (ds[1:] + ds[:-1]) * np.diff(th))])
    per = arc[-1]
    sv = np.mod(o.speed_mps * np.maximum(t - o.transit_s, 0), per)
    theta = sign * np.interp(sv, arc, th)
    dth = sign * o.speed_mps / np.interp(np.abs(theta) % (2 * np.pi), th, ds)
    pn0, pe0 = a * np.cos(theta), b * np.sin(theta)
    vn0, ve0 = -a * np.sin(theta) * dth, b * np.cos(theta) * dth
    # acceleration by differentiating velocity on the fine grid
    an0, ae0 = np.gradient(vn0, t), np.gradient(ve0, t)
    c, s_ = np.cos(b0), np.sin(b0)
    rot = lambda n, e: (c * n - s_ * e, s_ * n + c * e)  # noqa: E731
    pn, pe = rot(pn0, pe0)
    vn, ve = rot(vn0, ve0)
    an, ae = rot(an0, ae0)
    chi = np.arctan2(ve, vn)
    kappa = (vn * ae - ve * an) / o.speed_mps**3
    return pn, pe, vn, ve, an, ae, chi, kappa
