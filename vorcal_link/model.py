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
from functools import cached_property, lru_cache

import numpy as np

from . import geometry
from .config import Scenario
from .expm import expm_lower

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
AZIMUTH_BIAS: tuple[str, ...] = ("b_az",)
"""Optional: resolver azimuth bias (rad), added to every LOS azimuth the resolvers read."""
GNSS_BIAS: tuple[str, ...] = ("gb_N", "gb_E", "gb_D")
"""Optional: GNSS receiver position bias (m) per NED axis, first-order Gauss-Markov."""
UNITS = {
    "dr": "m", "dv": "m/s", "eps": "rad", "nw": "rad/s", "sw": "-", "na": "m/s^2", "sa": "-",
    "dh1": "m", "dh2": "m", "dR": "m", "b_az": "rad", "gb": "m",
}  # fmt: skip


@dataclass(frozen=True, eq=False)
class StateSpace:
    """The error states one scenario carries: the paper's 20, then the optional ones it enables.

    Every state from index 7 on is a first-order Markov process x' = -x/T + w with stationary
    sigma; T = inf makes it a random constant (no driving noise, P0 = sigma^2). The optional
    states come after the paper's, so the paper's indices (:data:`IDX`) hold in every space.
    """

    names: tuple[str, ...]
    tau: np.ndarray  # (n - 7,) time constants of the Markov states, s
    sigma: np.ndarray  # (n - 7,) their stationary sigmas

    @property
    def n(self) -> int:
        return len(self.names)

    @cached_property
    def idx(self) -> dict[str, int]:
        return {name: i for i, name in enumerate(self.names)}

    @property
    def markov(self) -> slice:
        return slice(7, self.n)

    @property
    def optional(self) -> tuple[str, ...]:
        return self.names[N:]


def state_space(s: Scenario) -> StateSpace:
    """The scenario's states: the paper's 20 (Table 1), plus the resolver azimuth bias when
    ``sensors.azimuth_bias_state`` is constant or markov, plus the GNSS bias per axis when
    ``gnss.enabled`` (its grade gives sigma and T, see :data:`vorcal_link.config.GNSS_GRADES`)."""
    i, b, sn = s.ins, s.baro, s.sensors
    key = (i.grade, i.gyro_bias_tau_s, i.gyro_scale_tau_s, i.accel_bias_tau_s, i.accel_scale_tau_s,
           i.gyro_bias_sigma, i.gyro_scale_sigma, i.accel_bias_sigma, i.accel_scale_sigma,
           b.h1_tau_s, b.h2_tau_s, b.h1_sigma_m, b.h2_sigma_m, sn.range_bias_tau_s, sn.range_bias_sigma_m,
           sn.azimuth_bias_state, sn.azimuth_bias_state_tau_s, sn.azimuth_bias_state_sigma_rad,
           s.gnss.enabled and s.gnss.grade_values())
    return _state_space(key)


@lru_cache(maxsize=64)
def _state_space(key: tuple) -> StateSpace:
    """Built once per set of values: the filters ask for it at every step."""
    (k, t_gb, t_gs, t_ab, t_as, s_gb, s_gs, s_ab, s_as, t_h1, t_h2, s_h1, s_h2, t_r, s_r,
     az_state, az_tau, az_sigma, gnss) = key
    tau = [t_gb] * 3 + [t_gs] * 3 + [t_ab] * 2 + [t_as] * 2 + [t_h1, t_h2, t_r]
    sig = [k * s_gb] * 3 + [k * s_gs] * 3 + [k * s_ab] * 2 + [k * s_as] * 2 + [s_h1, s_h2, s_r]
    names = STATES
    if az_state != "off":
        names += AZIMUTH_BIAS
        tau.append(np.inf if az_state == "constant" else az_tau)
        sig.append(az_sigma)
    if gnss:
        names += GNSS_BIAS
        tau += [gnss.bias_tau_s] * 3
        sig += [gnss.bias_horizontal_m, gnss.bias_horizontal_m, gnss.bias_vertical_m]
    tau_a, sig_a = np.array(tau, float), np.array(sig, float)
    tau_a.flags.writeable = sig_a.flags.writeable = False  # shared by every caller
    return StateSpace(names, tau_a, sig_a)


def markov_parameters(s: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Time constants T (s) and standard deviations sigma of the Markov states (Table 1 for
    the paper's 13, then the scenario's optional states).

    The INS grade multiplies the instrument sigmas, so ``ins.grade = 3`` is the paper's
    "gyro and accelerometer errors increased by a factor of three".
    """
    space = state_space(s)
    return space.tau, space.sigma


def process_noise_intensity(s: Scenario) -> np.ndarray:
    """Continuous white-noise intensity Q (n x n) with C = I on the Markov states.

    A first-order Markov process x' = -x/T + w has stationary variance sigma^2 = q T / 2,
    so q = 2 sigma^2 / T keeps each state at its Table 1 sigma (0 for a random constant).
    """
    space = state_space(s)
    q = np.zeros(space.n)
    q[space.markov] = 2 * space.sigma**2 / space.tau
    return np.diag(q)


def initial_covariance(s: Scenario) -> np.ndarray:
    """P0: Table 3 for the INS errors, the stationary Markov sigmas for the rest.

    With ``ins.alignment_scales_with_grade`` the tilt and heading sigmas scale with the INS
    grade: after alignment, tilt ~ accel bias / g and heading ~ east gyro drift / (W cos L).
    """
    i = s.ins
    align = i.grade if i.alignment_scales_with_grade else 1.0
    space = state_space(s)
    d = np.zeros(space.n)
    d[0:2] = i.position_sigma_m
    d[2:4] = i.velocity_sigma_mps
    d[4:6] = align * i.tilt_sigma_rad
    d[6] = align * i.heading_sigma_rad
    d[space.markov] = space.sigma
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
    """A(t) (..., n, n) from INS-indicated latitude, velocity and horizontal specific force.

    ``paper`` is the published A11/A12 (no Coriolis in the velocity rows); ``full`` adds the
    Coriolis and transport terms of the phi-angle model, and serves as the truth option.
    """
    lat, v_n, v_e, f_n, f_e = np.broadcast_arrays(*(np.asarray(a, float) for a in (lat, v_n, v_e, f_n, f_e)))
    w, g, r = s.earth.rate, s.earth.gravity, s.earth.radius_m
    sl, cl, tl = np.sin(lat), np.cos(lat), np.tan(lat)
    space = state_space(s)
    A = np.zeros(lat.shape + (space.n, space.n))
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

    A[..., space.markov, space.markov] = np.diag(-1.0 / space.tau)  # 0 for a random constant
    return A


MAX_VAN_LOAN_S = 60.0


def discretize(A: np.ndarray, Q: np.ndarray, dt: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Transition matrix Phi and discrete process noise Qd over ``dt`` by Van Loan's method.

    expm([[-A^T, 0], [Q^T, A]] dt) = [[., 0], [(Phi^-1 Qd)^T, Phi]], so Phi and Qd come from one
    matrix exponential, exact for A and Q constant over the step. This is the transpose of the
    usual [[-A, Q], [0, A^T]]: the same exponential, block lower triangular. It is taken in its
    blocks (:func:`vorcal_link.expm.expm_lower`: scipy.linalg.expm's algorithm, scaling and
    squaring with Pade, without importing scipy.linalg, on n x n blocks rather than the 2n x 2n
    matrix), so Phi = exp(A dt) comes from A's powers alone and the -A^T block, which grows like
    exp(dt / T) (the 5 s baro state), cannot leak into it; tests/test_expm.py checks Phi against
    a long-double exponential of A. It takes a stack.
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
    h = dt_arr[..., None, None]
    _, E21, Phi = expm_lower(None, np.swapaxes(Q, -1, -2) * h, A * h)  # b = -(A h)^T
    Qd = Phi @ np.swapaxes(E21, -1, -2)
    return Phi, 0.5 * (Qd + np.swapaxes(Qd, -1, -2))


# --------------------------------------------------------------------------- geometry of a target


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

    @cached_property
    def ecef(self) -> np.ndarray:
        """Its ECEF position, computed once (every laser update of every filter reads it), read-only."""
        e = geometry.geodetic_to_ecef(self.lat, self.lon, self.alt)
        e.setflags(write=False)
        return e

    @cached_property
    def ned_matrix(self) -> np.ndarray:
        """C_e^n at the station, computed once, read-only."""
        C = geometry.ecef_to_ned_matrix(self.lat, self.lon)
        C.setflags(write=False)
        return C

    def ned_offset(self, lat, lon, alt) -> np.ndarray:
        """:func:`geometry.ned_offset` from this station, the same numbers, with its ECEF position
        and frame computed once (every filter's status at every laser shot asks)."""
        return np.einsum("...ij,...j->...i", self.ned_matrix, geometry.geodetic_to_ecef(lat, lon, alt) - self.ecef)

    def bearing_and_distance(self, lat, lon, alt) -> tuple[np.ndarray, np.ndarray]:
        """:func:`geometry.bearing_and_distance` of a point from this station, the same numbers."""
        return geometry.bearing_of(self.ned_offset(lat, lon, alt))


def targets(s: Scenario) -> list[Station]:
    """Where the laser can be aimed: target 0 is the VOR station, then the scenario's
    ``[[targets]]`` (geodetic, or an offset from the station: north/east metres along the
    surface, up above the station; no height means the station's)."""
    st = Station.from_scenario(s)
    out = [st]
    for tg in s.targets:
        if tg.lat_deg is not None:
            alt = st.alt + tg.up_m if tg.alt_m is None else tg.alt_m
            out.append(Station(float(np.radians(tg.lat_deg)), float(np.radians(tg.lon_deg)), float(alt)))
        else:
            lat, lon, alt = geometry.offset_to_geodetic(st.lat, st.lon, st.alt, tg.north_m, tg.east_m,
                                                        (st.alt if tg.alt_m is None else tg.alt_m) + tg.up_m)
            out.append(Station(float(lat), float(lon), float(alt)))
    return out


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis, written out: the same products and differences as np.cross
    (bit for bit), without its checks and moves of axes, which cost more than the arithmetic on
    the one-run arrays of the live laser update."""
    a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2]
    b1, b2, b3 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1], axis=-1)


def _rotate_small(eps: np.ndarray, u: np.ndarray) -> np.ndarray:
    """exp(-[eps x]) u by Rodrigues' formula, exact for any rotation size."""
    angle = np.linalg.norm(eps, axis=-1, keepdims=True)
    safe = np.where(angle > 0, angle, 1.0)
    k = eps / safe
    c, s_ = np.cos(angle), np.sin(angle)
    kxu = _cross(k, u)
    kdu = np.sum(k * u, axis=-1, keepdims=True)
    return u * c - kxu * s_ + k * kdu * (1 - c)


def los_angles(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth (clockwise from north) and elevation (positive up) of NED direction ``u``."""
    return np.arctan2(u[..., 1], u[..., 0]), np.arctan2(-u[..., 2], np.hypot(u[..., 0], u[..., 1]))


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


def corrected_position(x: np.ndarray, lat, lon, alt) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indicated position less the estimated errors: the filter's best position."""
    m, n = geometry.radii(np.asarray(lat, float))
    return (
        lat - x[..., IDX["dr_N"]] / (m + alt),
        lon - x[..., IDX["dr_E"]] / ((n + alt) * np.cos(lat)),
        alt - x[..., IDX["dh1"]] - x[..., IDX["dh2"]],
    )


_MOVED = ("expected_measurement", "measurement_matrix", "measurement_residual")


def __getattr__(name: str):
    """The laser and resolver h(x) and D moved to :mod:`vorcal_link.measurements`; these names
    still resolve here for the callers that read the paper's rows directly."""
    if name in _MOVED:
        from . import measurements

        return getattr(measurements, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
