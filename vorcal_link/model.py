"""The one error model (paper §5): states, A(t), Q, P0, h(x), D(t) and R.

The live filter, the covariance analysis and the Monte Carlo all take their matrices from here.
Conventions (docs/MODEL.md derives them):

* error = computed - true, for every state;
* axes are North, East, Down; the paper's Z (azimuth axis) is Down;
* attitude error is the phi angle: C_computed = (I - [eps x]) C_true;
* position errors are metres along the surface at the aircraft.

All functions broadcast over leading axes (time, Monte-Carlo run), in the style of plain array
functions rather than objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from . import geometry
from .config import Scenario

STATES: tuple[str, ...] = (
    # x1: INS errors
    "dr_N", "dr_E", "dv_N", "dv_E", "eps_N", "eps_E", "eps_Z",
    # x2: instrument errors (first-order Markov)
    "nw_N", "nw_E", "nw_Z", "sw_N", "sw_E", "sw_Z", "na_N", "na_E", "sa_N", "sa_E",
    # x3: auxiliary (first-order Markov)
    "dh1", "dh2", "dR",
)  # fmt: skip
N = len(STATES)
IDX = {name: i for i, name in enumerate(STATES)}
MARKOV = slice(7, 20)
MEASUREMENTS: tuple[str, ...] = ("range", "azimuth", "elevation")
UNITS = {
    "dr": "m", "dv": "m/s", "eps": "rad", "nw": "rad/s", "sw": "-", "na": "m/s^2", "sa": "-",
    "dh1": "m", "dh2": "m", "dR": "m",
}  # fmt: skip


def markov_parameters(s: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Time constants T (s) and standard deviations sigma of the 13 Markov states (Table 1).

    The INS grade multiplies the instrument sigmas, so ``ins.grade = 3`` is the paper's
    "gyro and accelerometer errors increased by a factor of three".
    """
    i, b, sn = s.ins, s.baro, s.sensors
    k = i.grade
    tau = [i.gyro_bias_tau_s] * 3 + [i.gyro_scale_tau_s] * 3 + [i.accel_bias_tau_s] * 2
    tau += [i.accel_scale_tau_s] * 2 + [b.h1_tau_s, b.h2_tau_s, sn.range_bias_tau_s]
    sig = [k * i.gyro_bias_sigma] * 3 + [k * i.gyro_scale_sigma] * 3
    sig += [k * i.accel_bias_sigma] * 2 + [k * i.accel_scale_sigma] * 2
    sig += [b.h1_sigma_m, b.h2_sigma_m, sn.range_bias_sigma_m]
    return np.array(tau), np.array(sig)


def process_noise_intensity(s: Scenario) -> np.ndarray:
    """Continuous white-noise intensity Q (20x20) with C = I on the Markov states.

    A first-order Markov process x' = -x/T + w has stationary variance sigma^2 = q T / 2,
    so q = 2 sigma^2 / T keeps each state at its Table 1 sigma.
    """
    tau, sig = markov_parameters(s)
    q = np.zeros(N)
    q[MARKOV] = 2 * sig**2 / tau
    return np.diag(q)


def initial_covariance(s: Scenario) -> np.ndarray:
    """P0: Table 3 for the INS errors, the stationary Markov sigmas for the rest.

    With ``ins.alignment_scales_with_grade`` the tilt and heading sigmas scale with the INS
    grade: after alignment, tilt ~ accel bias / g and heading ~ east gyro drift / (W cos L).
    """
    i = s.ins
    align = i.grade if i.alignment_scales_with_grade else 1.0
    _, sig = markov_parameters(s)
    d = np.zeros(N)
    d[0:2] = i.position_sigma_m
    d[2:4] = i.velocity_sigma_mps
    d[4:6] = align * i.tilt_sigma_rad
    d[6] = align * i.heading_sigma_rad
    d[MARKOV] = sig
    return np.diag(d**2)


def measurement_noise(s: Scenario) -> np.ndarray:
    """R (3x3): range, LOS azimuth and LOS elevation noise (Table 2)."""
    sn = s.sensors
    return np.diag([sn.range_sigma_m**2, sn.azimuth_sigma_rad**2, sn.elevation_sigma_rad**2])


def specific_force(lat, v_n, v_e, a_n, a_e, s: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal specific force f = a + (2 w_ie + w_en) x v for level flight at constant height.

    The accelerometers sense f, not a; in a 1.3 m/s^2 turn the difference is about 1 %.
    """
    w, r = s.earth.rate, s.earth.radius_m
    om_d = -2 * w * np.sin(lat) - v_e * np.tan(lat) / r  # down component of 2 w_ie + w_en
    # (om x v) for v = (v_n, v_e, 0): north = -om_d v_e, east = om_d v_n
    return a_n - om_d * v_e, a_e + om_d * v_n


def system_matrix(lat, v_n, v_e, f_n, f_e, s: Scenario, model: str = "paper") -> np.ndarray:
    """A(t) (..., 20, 20) from INS-indicated latitude, velocity and horizontal specific force.

    ``paper`` is the published A11/A12 (no Coriolis in the velocity rows); ``full`` adds the
    Coriolis and transport terms of the phi-angle model, and serves as the truth option.
    """
    lat, v_n, v_e, f_n, f_e = np.broadcast_arrays(*(np.asarray(a, float) for a in (lat, v_n, v_e, f_n, f_e)))
    w, g, r = s.earth.rate, s.earth.gravity, s.earth.radius_m
    sl, cl, tl = np.sin(lat), np.cos(lat), np.tan(lat)
    A = np.zeros(lat.shape + (N, N))
    ix = IDX
    # wn = navigation-frame rate w_in = w_ie + w_en
    wn_n = w * cl + v_e / r
    wn_e = -v_n / r
    wn_d = -(w * sl + v_e * tl / r)

    A[..., ix["dr_N"], ix["dv_N"]] = 1.0
    A[..., ix["dr_E"], ix["dv_E"]] = 1.0
    # velocity errors: -eps x f + accelerometer errors
    A[..., ix["dv_N"], ix["eps_E"]] = g
    A[..., ix["dv_N"], ix["eps_Z"]] = f_e
    A[..., ix["dv_E"], ix["eps_N"]] = -g
    A[..., ix["dv_E"], ix["eps_Z"]] = -f_n
    A[..., ix["dv_N"], ix["na_N"]] = 1.0
    A[..., ix["dv_N"], ix["sa_N"]] = f_n
    A[..., ix["dv_E"], ix["na_E"]] = 1.0
    A[..., ix["dv_E"], ix["sa_E"]] = f_e
    # attitude errors: -w_in x eps + dw_in + gyro drift (bias + scale factor x commanded rate)
    A[..., ix["eps_N"], ix["eps_E"]] = wn_d
    A[..., ix["eps_N"], ix["eps_Z"]] = -wn_e
    A[..., ix["eps_E"], ix["eps_N"]] = -wn_d
    A[..., ix["eps_E"], ix["eps_Z"]] = wn_n
    A[..., ix["eps_Z"], ix["eps_N"]] = wn_e
    A[..., ix["eps_Z"], ix["eps_E"]] = -wn_n
    A[..., ix["eps_N"], ix["dr_N"]] = -w * sl / r
    A[..., ix["eps_N"], ix["dv_E"]] = 1.0 / r
    A[..., ix["eps_E"], ix["dv_N"]] = -1.0 / r
    A[..., ix["eps_Z"], ix["dr_N"]] = -(w * cl + v_e / (r * cl**2)) / r
    A[..., ix["eps_Z"], ix["dv_E"]] = -tl / r
    for axis, rate in (("N", wn_n), ("E", wn_e), ("Z", wn_d)):
        A[..., ix[f"eps_{axis}"], ix[f"nw_{axis}"]] = 1.0
        A[..., ix[f"eps_{axis}"], ix[f"sw_{axis}"]] = rate

    if model == "full":
        # Coriolis and transport: -(2 w_ie + w_en) x dv - (2 dw_ie + dw_en) x v, vertical left out
        cor_d = 2 * w * sl + v_e * tl / r
        d_omd_drn = -(2 * w * cl + v_e / (r * cl**2)) / r
        A[..., ix["dv_N"], ix["dv_E"]] += -(cor_d + v_e * tl / r)
        A[..., ix["dv_N"], ix["dr_N"]] += d_omd_drn * v_e
        A[..., ix["dv_E"], ix["dv_N"]] += cor_d
        A[..., ix["dv_E"], ix["dv_E"]] += v_n * tl / r
        A[..., ix["dv_E"], ix["dr_N"]] += -d_omd_drn * v_n
        # east position error with dr_E = r cos L dlon
        A[..., ix["dr_E"], ix["dr_N"]] += v_e * tl / r
        A[..., ix["dr_E"], ix["dr_E"]] += -v_n * tl / r
    elif model != "paper":
        raise ValueError(f"unknown model {model!r}")

    tau, _ = markov_parameters(s)
    A[..., MARKOV, MARKOV] = np.diag(-1.0 / tau)
    return A


MAX_VAN_LOAN_S = 60.0


def discretize(A: np.ndarray, Q: np.ndarray, dt: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Transition matrix Phi and discrete process noise Qd over ``dt`` by Van Loan's method.

    expm([[-A, Q], [0, A^T]] dt) = [[., Phi^-1 Qd], [0, Phi^T]], so Phi and Qd come from one
    matrix exponential, exact for A and Q constant over the step. scipy's scaling and squaring
    (Pade 13) is used: on these 40x40 matrices it is several times cheaper than summing the
    power series (a dozen terms plus a convergence test per term), and it takes a stack.
    """
    dt_arr = np.asarray(dt, float)  # a scalar, or one step length per matrix of A
    if dt_arr.ndim and (dt_arr > MAX_VAN_LOAN_S).any():
        raise ValueError(f"steps longer than {MAX_VAN_LOAN_S:g} s are discretised one at a time")
    if dt_arr.ndim == 0 and dt > MAX_VAN_LOAN_S:
        # the -A block grows like exp(dt / T) for the 5 s baro state: halve the step until it is
        # short, then double back up, Phi(2h) = Phi(h)^2, Qd(2h) = Phi(h) Qd(h) Phi(h)^T + Qd(h)
        k = int(np.ceil(np.log2(dt / MAX_VAN_LOAN_S)))
        Phi, Qd = discretize(A, Q, dt / 2**k)
        for _ in range(k):
            Qd = Phi @ Qd @ np.swapaxes(Phi, -1, -2) + Qd
            Phi = Phi @ Phi
        return Phi, 0.5 * (Qd + np.swapaxes(Qd, -1, -2))
    n = A.shape[-1]
    Q = np.broadcast_to(Q, A.shape)
    M = np.zeros(A.shape[:-2] + (2 * n, 2 * n))
    M[..., :n, :n] = -A
    M[..., :n, n:] = Q
    M[..., n:, n:] = np.swapaxes(A, -1, -2)
    M *= dt_arr[..., None, None]
    E = scipy.linalg.expm(M)
    Phi = np.swapaxes(E[..., n:, n:], -1, -2)
    Qd = Phi @ E[..., :n, n:]
    return Phi, 0.5 * (Qd + np.swapaxes(Qd, -1, -2))


# --------------------------------------------------------------------------- measurements


@dataclass(frozen=True)
class Station:
    """Where the VOR is: geodetic latitude/longitude (rad) and ellipsoidal height (m)."""

    lat: float
    lon: float
    alt: float

    @classmethod
    def from_scenario(cls, s: Scenario) -> Station:
        st = s.station
        return cls(np.radians(st.lat_deg), np.radians(st.lon_deg), st.alt_m)

    @property
    def ecef(self) -> np.ndarray:
        return geometry.geodetic_to_ecef(self.lat, self.lon, self.alt)


def _rotate_small(eps: np.ndarray, u: np.ndarray) -> np.ndarray:
    """exp(-[eps x]) u by Rodrigues' formula, exact for any rotation size."""
    angle = np.linalg.norm(eps, axis=-1, keepdims=True)
    safe = np.where(angle > 0, angle, 1.0)
    k = eps / safe
    c, s_ = np.cos(angle), np.sin(angle)
    kxu = np.cross(k, u)
    kdu = np.sum(k * u, axis=-1, keepdims=True)
    return u * c - kxu * s_ + k * kdu * (1 - c)


def los_angles(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth (clockwise from north) and elevation (positive up) of NED direction ``u``."""
    return np.arctan2(u[..., 1], u[..., 0]), np.arctan2(-u[..., 2], np.hypot(u[..., 0], u[..., 1]))


def expected_measurement(x: np.ndarray, lat, lon, alt, station: Station) -> np.ndarray:
    """What the laser and resolvers read if the INS errors are ``x`` (..., 20).

    ``lat, lon, alt`` are the INS-indicated position with barometric height. The true position
    is the indicated one less the position and altitude errors; the range-finder adds its bias;
    the resolver angles, referred to the INS platform, see the true line of sight rotated by
    the platform misalignment. Returns (..., 3): slant range (m), LOS azimuth and elevation
    (rad), line of sight from aircraft to station.
    """
    x = np.asarray(x, float)
    lat, lon, alt = (np.asarray(a, float) for a in (lat, lon, alt))
    m, n = geometry.radii(lat)
    lat_t = lat - x[..., IDX["dr_N"]] / (m + alt)
    lon_t = lon - x[..., IDX["dr_E"]] / ((n + alt) * np.cos(lat))
    alt_t = alt - x[..., IDX["dh1"]] - x[..., IDX["dh2"]]
    d = station.ecef - geometry.geodetic_to_ecef(lat_t, lon_t, alt_t)
    rho = np.einsum("...ij,...j->...i", geometry.ecef_to_ned_matrix(lat_t, lon_t), d)
    rng = np.linalg.norm(rho, axis=-1)
    u = _rotate_small(x[..., 4:7], rho / rng[..., None])
    az, el = los_angles(u)
    return np.stack([rng + x[..., IDX["dR"]], az, el], axis=-1)


def position_fix(z: np.ndarray, lat, lon, alt, station: Station, passes: int = 4) -> np.ndarray:
    """Position errors (..., 2) = (dr_N, dr_E) of the indicated position from one shot, in
    closed form: the aircraft is the station less the range along the line of sight.

    With the platform azimuth ``az`` of the line of sight, the range ``r`` and the barometric
    height for the vertical, the station lies d below the aircraft and rho_h = sqrt(r^2 - d^2)
    away horizontally, so in the NED frame at the aircraft

        p = station - C_n^e (rho_h cos az, rho_h sin az, d).

    That frame is the one at the answer: each pass re-evaluates it at the new position (it turns
    by 0.16 mrad per km moved, so four passes from 3 km off are at the micrometre). The
    elevation is not used: baro and range fix the vertical. Tilt, heading, baro and range
    errors are taken as zero here; the filter's update about this point carries their
    uncertainty into the fix's covariance. Inverse of :func:`expected_measurement` for x with
    only dr_N, dr_E set.
    """
    z = np.asarray(z, float)
    lat, lon, alt = np.broadcast_arrays(*(np.asarray(a, float) for a in (lat, lon, alt)))
    r, az = z[..., 0], z[..., 1]
    m, n = geometry.radii(lat)
    st = station.ecef
    lat_t, lon_t = lat.copy(), lon.copy()
    for _ in range(passes):
        C = geometry.ecef_to_ned_matrix(lat_t, lon_t)
        p = geometry.geodetic_to_ecef(lat_t, lon_t, alt)
        d = np.einsum("...ij,...j->...i", C, st - p)[..., 2]
        rho_h = np.sqrt(np.maximum(r**2 - d**2, 0.0))
        rho = np.stack([rho_h * np.cos(az), rho_h * np.sin(az), d], axis=-1)
        moved = np.einsum("...ij,...j->...i", C, st - p - np.einsum("...ji,...j->...i", C, rho))
        mt, nt = geometry.radii(lat_t)
        lat_t = lat_t + moved[..., 0] / (mt + alt)
        lon_t = lon_t + moved[..., 1] / ((nt + alt) * np.cos(lat_t))
    return np.stack([(lat - lat_t) * (m + alt), (lon - lon_t) * (n + alt) * np.cos(lat)], axis=-1)


def wrap_pi(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def measurement_residual(z: np.ndarray, z_expected: np.ndarray) -> np.ndarray:
    """z - z_expected with the azimuth difference wrapped to (-pi, pi]."""
    y = np.asarray(z, float) - z_expected
    y[..., 1] = wrap_pi(y[..., 1])
    return y


def measurement_matrix(lat, lon, alt, station: Station) -> np.ndarray:
    """D (..., 3, 20) = d h / d x at x = 0, derived by hand (docs/MODEL.md) and checked
    against finite differences of :func:`expected_measurement` in the tests.

    With rho the line of sight in NED at the aircraft, u = rho/|rho| and R = |rho|:
    range: d|rho| = u . dp + dR, with dp = (dr_N, dr_E, -dh);
    direction: du = (I - u u^T) dp / R + [u x] (eps + dtheta), where dtheta is the rotation of
    the local-level frame between the indicated and the true position.
    """
    lat, lon, alt = np.broadcast_arrays(*(np.asarray(a, float) for a in (lat, lon, alt)))
    m, n = geometry.radii(lat)
    d = station.ecef - geometry.geodetic_to_ecef(lat, lon, alt)
    rho = np.einsum("...ij,...j->...i", geometry.ecef_to_ned_matrix(lat, lon), d)
    R = np.linalg.norm(rho, axis=-1)
    u = rho / R[..., None]
    un, ue, ud = u[..., 0], u[..., 1], u[..., 2]
    h2 = un**2 + ue**2
    h = np.sqrt(h2)
    J = np.zeros(lat.shape + (2, 3))  # d(az, el)/du
    J[..., 0, 0], J[..., 0, 1] = -ue / h2, un / h2
    J[..., 1, 0], J[..., 1, 1], J[..., 1, 2] = ud * un / h, ud * ue / h, -h
    # du/d(dp) and du/d(eps): [u x] eps = -eps x u ... note -[eps x] u = [u x] eps
    eye = np.eye(3)
    du_dp = (eye - u[..., :, None] * u[..., None, :]) / R[..., None, None]
    ux = np.zeros(lat.shape + (3, 3))
    ux[..., 0, 1], ux[..., 0, 2] = -ud, ue
    ux[..., 1, 0], ux[..., 1, 2] = ud, -un
    ux[..., 2, 0], ux[..., 2, 1] = -ue, un
    # dtheta = Mt @ (dr_N, dr_E): the true frame is rotated from the indicated one
    Mt = np.zeros(lat.shape + (3, 2))
    Mt[..., 0, 1] = -1.0 / (n + alt)
    Mt[..., 1, 0] = 1.0 / (m + alt)
    Mt[..., 2, 1] = np.tan(lat) / (n + alt)
    # dp = P @ (dr_N, dr_E, dh)   with dh = dh1 + dh2
    dp_cols = np.zeros((3, 3))
    dp_cols[0, 0], dp_cols[1, 1], dp_cols[2, 2] = 1.0, 1.0, -1.0
    du_dpos = du_dp @ dp_cols  # (..., 3, 3) wrt (dr_N, dr_E, dh)
    du_dpos[..., :, :2] += ux @ Mt

    D = np.zeros(lat.shape + (3, N))
    D[..., 0, IDX["dr_N"]] = un
    D[..., 0, IDX["dr_E"]] = ue
    D[..., 0, IDX["dh1"]] = -ud
    D[..., 0, IDX["dh2"]] = -ud
    D[..., 0, IDX["dR"]] = 1.0
    ang_pos = J @ du_dpos
    ang_eps = J @ ux
    D[..., 1:, IDX["dr_N"]] = ang_pos[..., 0]
    D[..., 1:, IDX["dr_E"]] = ang_pos[..., 1]
    D[..., 1:, IDX["dh1"]] = ang_pos[..., 2]
    D[..., 1:, IDX["dh2"]] = ang_pos[..., 2]
    D[..., 1:, 4:7] = ang_eps
    return D


def corrected_position(x: np.ndarray, lat, lon, alt) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indicated position less the estimated errors: the filter's best position."""
    m, n = geometry.radii(np.asarray(lat, float))
    return (
        lat - x[..., IDX["dr_N"]] / (m + alt),
        lon - x[..., IDX["dr_E"]] / ((n + alt) * np.cos(lat)),
        alt - x[..., IDX["dh1"]] - x[..., IDX["dh2"]],
    )
