"""Laser range-finder and resolvers, simulated from the true geometry.

Nothing here uses :func:`vorcal_link.model.expected_measurement`: range and line of sight come
from ECEF positions of the true aircraft and the station, the resolver angles from the true body
attitude. The tests then show that these, seen through the INS attitude, are what the model's
h(x) predicts, which ties the simulator to the filter through independent code.

Frames: body x forward, y right, z down; attitude by ZYX Euler angles (yaw, pitch, roll),
C_b^n = Rz(yaw) Ry(pitch) Rx(roll). Azimuth is about z from x towards y; elevation is positive
up (towards -z), so in the level frames it is negative for the station below. In the body frame
the bank can lift it above zero: on the nominal clockwise orbit the station is abeam the right
wing, 5.8 deg down, and the 7.4 deg right bank puts it at +1.7 deg. The INS platform is the true
NED frame rotated by exp(-[eps x]): C_b^p = exp(-[eps x]) C_b^n.

The attitude geometry the gateway also needs (Euler DCMs, resolver angles to the platform frame)
lives in :mod:`vorcal_link.attitude`; this module adds what only a simulator needs.
"""

from __future__ import annotations

import numpy as np

from vorcal_link import geometry
from vorcal_link.attitude import body_angles, dcm_to_euler, euler_to_dcm
from vorcal_link.config import Scenario
from vorcal_link.model import Station

# --------------------------------------------------------------------------- attitude (pure)


def rotation_exp(phi: np.ndarray) -> np.ndarray:
    """exp([phi x]) (..., 3, 3) by Rodrigues: I + sin(a) [k x] + (1 - cos a) [k x]^2, a = |phi|."""
    phi = np.asarray(phi, float)
    a = np.linalg.norm(phi, axis=-1)[..., None, None]
    K = skew(phi)
    # sin(a)/a and (1 - cos a)/a^2 with their series near a = 0
    small = a < 1e-6
    safe = np.where(small, 1.0, a)
    s1 = np.where(small, 1 - a**2 / 6, np.sin(safe) / safe)
    s2 = np.where(small, 0.5 - a**2 / 24, (1 - np.cos(safe)) / safe**2)
    return np.eye(3) + s1 * K + s2 * (K @ K)


def skew(v: np.ndarray) -> np.ndarray:
    """[v x] (..., 3, 3), so that skew(v) @ u = v x u."""
    v = np.asarray(v, float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def ins_attitude(true_roll, true_pitch, true_yaw, eps) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """INS-indicated Euler angles for platform misalignment ``eps`` (..., 3):
    C_b^p = exp(-[eps x]) C_b^n. To first order the indicated yaw is the true yaw - eps_Z."""
    C = rotation_exp(-np.asarray(eps, float)) @ euler_to_dcm(true_roll, true_pitch, true_yaw)
    return dcm_to_euler(C)


# --------------------------------------------------------------------------- noise


def triangular_noise(rng: np.random.Generator, sigma: float, shape) -> np.ndarray:
    """Sum of two independent U(-a, a), a = sigma sqrt(3/2), so the std is sigma.

    Var U(-a, a) = a^2 / 3, so the sum has variance 2 a^2 / 3 = sigma^2; its density is the
    triangle on [-2a, 2a] (kurtosis 2.4), the range-finder's time discretisation (paper §6.2 d).
    """
    a = sigma * np.sqrt(1.5)
    return rng.uniform(-a, a, shape) + rng.uniform(-a, a, shape)


def range_noise(rng: np.random.Generator, s: Scenario, shape) -> np.ndarray:
    """Range noise of std ``sensors.range_sigma_m``, shaped by ``sensors.range_noise``."""
    sigma = s.sensors.range_sigma_m
    if s.sensors.range_noise == "triangular":
        return triangular_noise(rng, sigma, shape)
    if s.sensors.range_noise == "gaussian":
        return rng.normal(0.0, sigma, shape)
    raise ValueError(f"unknown range noise {s.sensors.range_noise!r}")


# --------------------------------------------------------------------------- sensors


def line_of_sight(lat, lon, alt, station: Station) -> tuple[np.ndarray, np.ndarray]:
    """Unit vector (..., 3) from the aircraft to the station (or any target with an ``ecef``
    (..., 3), one per shot) in NED at the aircraft, and the slant range (m), from ECEF positions."""
    d = station.ecef - geometry.geodetic_to_ecef(lat, lon, alt)
    rho = np.einsum("...ij,...j->...i", geometry.ecef_to_ned_matrix(lat, lon), d)
    rng_m = np.linalg.norm(rho, axis=-1)
    return rho / rng_m[..., None], rng_m


class ShotTargets:
    """The target of each shot of a schedule: ECEF (M, 3), to stand in for one :class:`Station`."""

    def __init__(self, stations: list[Station], which: np.ndarray):
        self.ecef = np.stack([st.ecef for st in stations])[np.asarray(which, int)]


def laser_range(
    s: Scenario, lat, lon, alt, dR: np.ndarray, rng: np.random.Generator, target=None
) -> tuple[np.ndarray, np.ndarray]:
    """Slant range the laser reads: true range + Markov bias dR + noise, and outlier flags.

    ``lat, lon, alt`` are the true aircraft position (broadcast against ``dR``, e.g. (M,) with
    (runs, M)). With probability ``faults.outlier_fraction`` a shot returns from an object near
    the station and reads ``faults.outlier_short_m`` short. ``target`` (default the station) may
    be a :class:`ShotTargets`.
    """
    _, true_range = line_of_sight(lat, lon, alt, Station.from_scenario(s) if target is None else target)
    shape = np.broadcast_shapes(true_range.shape, np.shape(dR))
    z = true_range + dR + range_noise(rng, s, shape)
    outlier = rng.random(shape) < s.faults.outlier_fraction
    return z - s.faults.outlier_short_m * outlier, outlier


def resolver_angles(
    s: Scenario, lat, lon, alt, heading, roll, rng: np.random.Generator, shape=None, target=None
) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame azimuth and elevation of the station from the true position and attitude
    (pitch 0), plus N(0, sigma) on each and ``sensors.azimuth_bias_rad`` on azimuth.
    ``shape`` (default the position's) lets the noise take a leading run axis."""
    u, _ = line_of_sight(lat, lon, alt, Station.from_scenario(s) if target is None else target)
    az, el = body_angles(u, roll, 0.0, heading)
    shape = az.shape if shape is None else shape
    sn = s.sensors
    az = az + sn.azimuth_bias_rad + rng.normal(0.0, sn.azimuth_sigma_rad, shape)
    el = el + rng.normal(0.0, sn.elevation_sigma_rad, shape)
    return np.arctan2(np.sin(az), np.cos(az)), el


def gnss_fixes(s: Scenario, lat, lon, alt, v_n, v_e, bias: np.ndarray, rng: np.random.Generator):
    """GNSS fixes at the true position (lat, lon, alt) (G,): the receiver bias ``bias``
    (runs, G, 3, NED metres, a state of the truth) plus white noise of the grade. Returns
    latitude, longitude, height (runs, G) and, with ``gnss.velocity``, velocity (runs, G, 2)."""
    g = s.gnss.grade_values()
    runs, G = bias.shape[:2]
    sig = np.array([g.white_horizontal_m, g.white_horizontal_m, g.white_vertical_m])
    e = bias + rng.standard_normal((runs, G, 3)) * sig
    m, n = geometry.radii(lat)
    fix = (lat + e[..., 0] / (m + alt), lon + e[..., 1] / ((n + alt) * np.cos(lat)), alt - e[..., 2])
    vel = None
    if s.gnss.velocity:
        vel = np.stack([v_n, v_e], axis=-1) + rng.standard_normal((runs, G, 2)) * g.velocity_mps
    return fix, vel
