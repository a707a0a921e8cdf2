"""Measurement models: what a sensor reads as a function of the error state.

One shape for every sensor (after navlie's ``MeasurementModel``): ``evaluate(x, nav)`` is h(x),
``jacobian(x, nav)`` is D = dh/dx, ``covariance(nav)`` is R and ``residual(z, z_hat)`` is z - h
with angles wrapped. ``x`` (..., n) is the error state of the scenario's whole
:class:`~vorcal_link.model.StateSpace`; ``nav`` is the INS-indicated position (and velocity) at
the measurement. The filter (:meth:`vorcal_link.estimator.ErrorStateFilter.update_with`), the
covariance analysis and the Monte Carlo update from any model without knowing the sensor.

* :class:`TargetSight`: laser slant range and resolver LOS azimuth/elevation to ANY surveyed
  point. The VOR station is target 0; reflectors are the others. One model, parameterised by
  the target.
* :class:`GnssPosition`: a GNSS fix, as its NED offset from the INS-indicated position: white
  noise plus the receiver bias states gb_N, gb_E, gb_D.
* :class:`GnssVelocity`: GNSS velocity less the INS velocity (N, E), white noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import attitude, geometry, model
from .config import Scenario
from .model import IDX, StateSpace, Station, _rotate_small, los_angles, wrap_pi

KINDS = ("laser", "gnss", "gnss_velocity")
"""Measurement kinds a filter design can use (``FilterDesign.uses``)."""


@dataclass(frozen=True)
class Nav:
    """INS-indicated position (rad, rad, baro m) and velocity (m/s) at a measurement.

    For a laser shot, also the frame its angles were read in: ``attitude`` the INS roll, pitch
    and yaw (rad) and ``body_los`` the resolvers' azimuth and elevation (rad, body frame). With
    both, :meth:`TargetSight.covariance` maps the body-frame resolver noise into the platform
    angles the filter fuses; without them it is not mapped (see there).
    """

    lat: np.ndarray
    lon: np.ndarray
    alt: np.ndarray
    v_n: np.ndarray | float = 0.0
    v_e: np.ndarray | float = 0.0
    attitude: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    body_los: tuple[np.ndarray, np.ndarray] | None = None


def sight_noise_map(nav: Nav) -> np.ndarray | None:
    """T (..., 3, 3) = blockdiag(1, J) from the body-frame (range, az_b, el_b) noise to the fused
    (range, az_p, el_p), J = :func:`vorcal_link.attitude.platform_jacobian` at the shot's body
    angles and INS attitude; None when ``nav`` does not carry both. A shot's noise is T w_b, of
    covariance T R T^T."""
    if nav.attitude is None or nav.body_los is None:
        return None
    J = attitude.platform_jacobian(*nav.body_los, *nav.attitude)
    shape = np.broadcast_shapes(np.shape(nav.lat), J.shape[:-2])
    T = np.zeros(shape + (3, 3))
    T[..., 0, 0] = 1.0
    T[..., 1:, 1:] = J
    return T


# --------------------------------------------------------------------------- laser and resolvers


def true_body_los(lat, lon, alt, roll, pitch, yaw, target: Station) -> tuple[np.ndarray, np.ndarray]:
    """Resolver azimuth and elevation (rad, body frame, noise-free) of ``target`` from the
    position ``lat, lon, alt`` at attitude ``roll, pitch, yaw``: where the covariance analysis,
    which has no measured angles, evaluates the noise map of :func:`sight_noise_map`."""
    rho, rng = _line_of_sight(*(np.asarray(a, float) for a in (lat, lon, alt)), target)
    return attitude.body_angles(rho / rng[..., None], roll, pitch, yaw)


def expected_measurement(x: np.ndarray, lat, lon, alt, station: Station, space: StateSpace | None = None) -> np.ndarray:
    """What the laser and resolvers read if the INS errors are ``x`` (..., n), aimed at ``station``.

    ``lat, lon, alt`` are the INS-indicated position with barometric height. The true position
    is the indicated one less the position and altitude errors; the range-finder adds its bias;
    the resolver angles, referred to the INS platform, see the true line of sight rotated by
    the platform misalignment, plus the azimuth bias where ``space`` carries it. Returns
    (..., 3): slant range (m), LOS azimuth and elevation (rad), line of sight from aircraft to
    the target.
    """
    x = np.asarray(x, float)
    lat_t, lon_t, alt_t = model.corrected_position(x, *(np.asarray(a, float) for a in (lat, lon, alt)))
    return _expected_along(x, *_line_of_sight(lat_t, lon_t, alt_t, station), space)


def _line_of_sight(lat, lon, alt, station: Station) -> tuple[np.ndarray, np.ndarray]:
    """rho (..., 3), the NED vector from the aircraft at ``lat, lon, alt`` to ``station``, and
    its length: h(x) and D both start from it (at the corrected position)."""
    d = station.ecef - geometry.geodetic_to_ecef(lat, lon, alt)
    rho = np.einsum("...ij,...j->...i", geometry.ecef_to_ned_matrix(lat, lon), d)
    return rho, np.linalg.norm(rho, axis=-1)


def _expected_along(x: np.ndarray, rho: np.ndarray, rng: np.ndarray, space: StateSpace | None) -> np.ndarray:
    """h(x) from the true line of sight rho (its length rng): expected_measurement's rest."""
    u = _rotate_small(x[..., 4:7], rho / rng[..., None])
    az, el = los_angles(u)
    if space is not None and "b_az" in space.idx:
        az = az + x[..., space.idx["b_az"]]
    return np.stack([rng + x[..., IDX["dR"]], az, el], axis=-1)


def measurement_residual(z: np.ndarray, z_expected: np.ndarray) -> np.ndarray:
    """z - z_expected with the azimuth difference wrapped to (-pi, pi]."""
    y = np.asarray(z, float) - z_expected
    y[..., 1] = wrap_pi(y[..., 1])
    return y


def measurement_matrix(lat, lon, alt, station: Station, space: StateSpace | None = None) -> np.ndarray:
    """D (..., 3, n) = d h / d x at x = 0, derived by hand (docs/MODEL.md) and checked
    against finite differences of :func:`expected_measurement` in the tests.

    With rho the line of sight in NED at the aircraft, u = rho/|rho| and R = |rho|:
    range: d|rho| = u . dp + dR, with dp = (dr_N, dr_E, -dh);
    direction: du = (I - u u^T) dp / R + [u x] (eps + dtheta), where dtheta is the rotation of
    the local-level frame between the indicated and the true position; the azimuth bias, where
    carried, adds 1 to the azimuth row.
    """
    lat, lon, alt = np.broadcast_arrays(*(np.asarray(a, float) for a in (lat, lon, alt)))
    return _matrix_along(lat, lon, alt, *_line_of_sight(lat, lon, alt, station), space)


def _matrix_along(lat, lon, alt, rho: np.ndarray, R: np.ndarray, space: StateSpace | None) -> np.ndarray:
    """D at ``lat, lon, alt`` (broadcast alike) from its line of sight rho (length R):
    measurement_matrix's rest."""
    m, n = geometry.radii(lat)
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

    D = np.zeros(lat.shape + (3, model.N if space is None else space.n))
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
    if space is not None and "b_az" in space.idx:
        D[..., 1, space.idx["b_az"]] = 1.0
    return D


@dataclass(frozen=True)
class TargetSight:
    """Laser range and resolver angles to one surveyed target (the VOR station is target 0)."""

    space: StateSpace
    target: Station
    R: np.ndarray  # (3, 3) range, azimuth, elevation noise (Table 2)
    index: int = 0
    kind = "laser"
    names = ("range", "azimuth", "elevation")

    @classmethod
    def from_scenario(cls, s: Scenario, index: int = 0) -> TargetSight:
        sn = s.sensors
        R = np.diag([sn.range_sigma_m**2, sn.azimuth_sigma_rad**2, sn.elevation_sigma_rad**2])
        return cls(model.state_space(s), model.targets(s)[index], R, index)

    @property
    def size(self) -> int:
        return 3

    def evaluate(self, x: np.ndarray, nav: Nav) -> np.ndarray:
        return expected_measurement(x, nav.lat, nav.lon, nav.alt, self.target, self.space)

    def jacobian(self, x: np.ndarray, nav: Nav) -> np.ndarray:
        """D about the estimate: the x = 0 Jacobian at the corrected position."""
        clat, clon, calt = model.corrected_position(np.asarray(x, float), nav.lat, nav.lon, nav.alt)
        return measurement_matrix(clat, clon, calt, self.target, self.space)

    def covariance(self, nav: Nav) -> np.ndarray:
        """R (..., 3, 3) of the fused (range, platform azimuth, platform elevation).

        ``self.R`` is the sensors' own noise, diagonal in the body frame (Table 2). The platform
        angles are a function of the body angles and the INS attitude, so where ``nav`` carries
        both (:func:`sight_noise_map`) the noise is T R T^T: the angle block J R_ang J^T,
        correlated in general, the range row unchanged (on the nominal orbit, banked 7.4 deg with
        the station abeam, the azimuth variance is 0.93 % larger). Without them it is R itself,
        which takes the body-frame variances as platform ones: exact for a level body (J is then
        the identity), slightly optimistic in a bank.
        """
        T = sight_noise_map(nav)
        if T is None:
            return np.broadcast_to(self.R, np.shape(nav.lat) + (3, 3))
        return T @ self.R @ np.swapaxes(T, -1, -2)

    def residual(self, z: np.ndarray, z_hat: np.ndarray) -> np.ndarray:
        return measurement_residual(z, z_hat)

    def linearise(self, x: np.ndarray, nav: Nav) -> tuple[np.ndarray, np.ndarray]:
        """(evaluate(x, nav), jacobian(x, nav)), the same numbers, with the line of sight from
        the corrected position (which both start from) computed once: an iterated update
        needs both at every pass."""
        x = np.asarray(x, float)
        lat, lon, alt = np.broadcast_arrays(*model.corrected_position(x, nav.lat, nav.lon, nav.alt))
        rho, rng = _line_of_sight(lat, lon, alt, self.target)
        return _expected_along(x, rho, rng, self.space), _matrix_along(lat, lon, alt, rho, rng, self.space)


# --------------------------------------------------------------------------- GNSS


def fix_offset(lat, lon, alt, nav: Nav) -> np.ndarray:
    """A GNSS fix (rad, rad, m) as the filter's measurement: its N, E, D offset (m) from the
    INS-indicated position, in the metres-along-the-surface of the position errors."""
    m, n = geometry.radii(np.asarray(nav.lat, float))
    return np.stack([(lat - nav.lat) * (m + nav.alt), (lon - nav.lon) * (n + nav.alt) * np.cos(nav.lat),
                     -(alt - nav.alt)], axis=-1)


@dataclass(frozen=True)
class GnssPosition:
    """GNSS position fix = true position + receiver bias (gb_N, gb_E, gb_D) + white noise.

    With the error convention (indicated - true = dr, baro - true = dh1 + dh2) the offset of the
    fix from the indicated position is h(x) = (-dr_N + gb_N, -dr_E + gb_E, dh1 + dh2 + gb_D).
    """

    space: StateSpace
    sigma: np.ndarray  # (3,) white noise per axis, m
    kind = "gnss"
    names = ("gnss_N", "gnss_E", "gnss_D")

    @classmethod
    def from_scenario(cls, s: Scenario) -> GnssPosition:
        g = s.gnss.grade_values()
        return cls(model.state_space(s), np.array([g.white_horizontal_m, g.white_horizontal_m, g.white_vertical_m]))

    @property
    def size(self) -> int:
        return 3

    def evaluate(self, x: np.ndarray, nav: Nav) -> np.ndarray:
        x = np.asarray(x, float)
        lat_t, lon_t, alt_t = model.corrected_position(x, nav.lat, nav.lon, nav.alt)
        z = fix_offset(lat_t, lon_t, alt_t, nav)
        if "gb_N" in self.space.idx:
            i = self.space.idx["gb_N"]
            z = z + x[..., i:i + 3]
        return z

    def jacobian(self, x: np.ndarray, nav: Nav) -> np.ndarray:
        D = np.zeros(np.shape(x)[:-1] + (3, self.space.n))
        D[..., 0, IDX["dr_N"]] = -1.0
        D[..., 1, IDX["dr_E"]] = -1.0
        D[..., 2, IDX["dh1"]] = D[..., 2, IDX["dh2"]] = 1.0
        if "gb_N" in self.space.idx:
            i = self.space.idx["gb_N"]
            D[..., [0, 1, 2], [i, i + 1, i + 2]] = 1.0
        return D

    def covariance(self, nav: Nav) -> np.ndarray:
        return np.broadcast_to(np.diag(self.sigma**2), np.shape(nav.lat) + (3, 3))

    def residual(self, z: np.ndarray, z_hat: np.ndarray) -> np.ndarray:
        return np.asarray(z, float) - z_hat


@dataclass(frozen=True)
class GnssVelocity:
    """GNSS velocity less the INS velocity (N, E): h(x) = -(dv_N, dv_E), white noise."""

    space: StateSpace
    sigma: float  # m/s per axis
    kind = "gnss_velocity"
    names = ("gnss_vN", "gnss_vE")

    @classmethod
    def from_scenario(cls, s: Scenario) -> GnssVelocity:
        return cls(model.state_space(s), s.gnss.grade_values().velocity_mps)

    @property
    def size(self) -> int:
        return 2

    def evaluate(self, x: np.ndarray, nav: Nav) -> np.ndarray:
        x = np.asarray(x, float)
        return -x[..., [IDX["dv_N"], IDX["dv_E"]]]

    def jacobian(self, x: np.ndarray, nav: Nav) -> np.ndarray:
        D = np.zeros(np.shape(x)[:-1] + (2, self.space.n))
        D[..., 0, IDX["dv_N"]] = D[..., 1, IDX["dv_E"]] = -1.0
        return D

    def covariance(self, nav: Nav) -> np.ndarray:
        return np.broadcast_to(self.sigma**2 * np.eye(2), np.shape(nav.lat) + (2, 2))

    def residual(self, z: np.ndarray, z_hat: np.ndarray) -> np.ndarray:
        return np.asarray(z, float) - z_hat


MeasurementModel = TargetSight | GnssPosition | GnssVelocity


def scenario_models(s: Scenario) -> list[MeasurementModel]:
    """Every measurement model the scenario uses: one per laser target in its cycle (target
    order), then GNSS position and velocity where enabled."""
    out: list[MeasurementModel] = [TargetSight.from_scenario(s, i) for i in sorted(set(s.sensors.target_cycle))]
    if s.gnss.enabled:
        out.append(GnssPosition.from_scenario(s))
        if s.gnss.velocity:
            out.append(GnssVelocity.from_scenario(s))
    return out
