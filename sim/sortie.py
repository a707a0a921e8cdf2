"""A simulated sortie: true orbit, INS errors, what the INS indicates and what the sensors read.

Order of the random draws (so a seed gives the same sortie): INS truth, then at the
measurement epochs range noise and outliers, then resolver noise. The VOR receiver has its own
call, :func:`vor_samples`, since it samples at its own rate on a single run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vorcal_link import analysis, model
from vorcal_link.attitude import platform_angles
from vorcal_link.config import Scenario
from vorcal_link.trajectory import Trajectory

from . import ins, sensors, station
from .trajectory import generate
from .truth import indicated_position, sample_linear_errors


@dataclass
class SortieData:
    """Monte-Carlo sortie: runs share the true trajectory; everything else has a run axis."""

    traj: Trajectory  # true, K+1 samples
    truth: str  # "linear" or "nonlinear"
    x_true: np.ndarray  # (runs, K+1, 20) error = INS - true
    lat: np.ndarray  # (runs, K+1) INS-indicated, rad
    lon: np.ndarray  # (runs, K+1)
    alt: np.ndarray  # (runs, K+1) barometric altitude, m
    vel: np.ndarray  # (runs, K+1, 2) INS v_N, v_E
    attitude: np.ndarray  # (runs, K+1, 3) INS roll, pitch, yaw
    measured: np.ndarray  # (K+1,) bool, analysis.measurement_schedule
    epochs: np.ndarray  # (M,) sample indices of the measurements
    range_m: np.ndarray  # (runs, M) laser slant range
    body_az: np.ndarray  # (runs, M) resolver angles, body frame
    body_el: np.ndarray
    platform_az: np.ndarray  # (runs, M) line of sight in the INS-indicated frame
    platform_el: np.ndarray
    outlier: np.ndarray  # (runs, M) bool, laser return short by faults.outlier_short_m
    target: np.ndarray | None = None  # (M,) target of each shot: 0 the station, 1.. the [[targets]]
    gnss_epochs: np.ndarray | None = None  # (G,) sample indices of the GNSS fixes (gnss.enabled)
    gnss_lat: np.ndarray | None = None  # (runs, G) rad
    gnss_lon: np.ndarray | None = None
    gnss_alt: np.ndarray | None = None  # (runs, G) ellipsoidal height, m
    gnss_vel: np.ndarray | None = None  # (runs, G, 2) v_N, v_E with gnss.velocity

    @property
    def runs(self) -> int:
        return self.x_true.shape[0]

    @property
    def t_meas(self) -> np.ndarray:
        return self.traj.t[self.epochs]

    def shot_frame(self, j: int) -> dict[str, tuple[np.ndarray, ...]]:
        """The frame shot ``j`` was read in, as :meth:`ErrorStateFilter.update` takes it: the
        INS attitude at the shot and the resolvers' body-frame angles, (runs,) each."""
        a = self.attitude[:, self.epochs[j]]
        return {"attitude": (a[:, 0], a[:, 1], a[:, 2]), "body_los": (self.body_az[:, j], self.body_el[:, j])}

    @property
    def z(self) -> np.ndarray:
        """(runs, M, 3) the filter's measurement: range, platform azimuth, platform elevation."""
        return np.stack([self.range_m, self.platform_az, self.platform_el], axis=-1)


def sample_truth(s: Scenario, traj: Trajectory, runs: int, rng: np.random.Generator, kind: str) -> np.ndarray:
    """Error-state paths (runs, K+1, 20) from the linear model or the nonlinear INS."""
    if kind == "linear":
        return sample_linear_errors(s, traj, runs, rng)
    if kind == "nonlinear":
        return ins.sample_nonlinear_errors(s, traj, runs, rng)
    raise ValueError(f"unknown truth {kind!r} (linear or nonlinear)")


def simulate(
    s: Scenario, runs: int | None = None, rng: np.random.Generator | None = None, truth: str | None = None
) -> SortieData:
    """Fly ``runs`` (default ``sim.runs``) Monte-Carlo sorties of scenario ``s``.

    The trajectory is sampled every ``filter.step_s``; ``truth`` defaults to ``truth.ins``;
    ``rng`` to ``np.random.default_rng(sim.seed)``. The INS indicates truth + error (position by
    the exact inverse of model.corrected_position, altitude = baro = h + dh1 + dh2, attitude
    C_b^p = exp(-[eps x]) C_b^n).
    """
    runs = s.sim.runs if runs is None else runs
    rng = np.random.default_rng(s.sim.seed) if rng is None else rng
    kind = truth or s.truth.ins
    traj = generate(s, s.filter.step_s)
    x = sample_truth(s, traj, runs, rng, kind)
    ix = model.IDX
    lat, lon, alt = indicated_position(x, traj.lat, traj.lon, traj.alt)
    vel = np.stack([traj.v_n + x[..., ix["dv_N"]], traj.v_e + x[..., ix["dv_E"]]], axis=-1)
    attitude = np.stack(sensors.ins_attitude(traj.roll, 0.0, traj.heading, x[..., 4:7]), axis=-1)

    measured = analysis.measurement_schedule(s, traj)
    k = np.flatnonzero(measured)
    tm = traj.take(k)
    target = analysis.laser_targets(s, traj)[k]
    aim = sensors.ShotTargets(model.targets(s), target) if s.targets else None
    rng_m, outlier = sensors.laser_range(s, tm.lat, tm.lon, tm.alt, x[:, k, ix["dR"]], rng, aim)
    b_az, b_el = sensors.resolver_angles(s, tm.lat, tm.lon, tm.alt, tm.heading, tm.roll, rng, (runs, len(k)), aim)
    if "b_az" in (space := model.state_space(s)).idx:  # the resolver bias as a state of the truth
        b_az = b_az + x[:, k, space.idx["b_az"]]
    a = attitude[:, k]
    p_az, p_el = platform_angles(b_az, b_el, a[..., 0], a[..., 1], a[..., 2])
    out = SortieData(
        traj=traj, truth=kind, x_true=x, lat=lat, lon=lon, alt=alt, vel=vel, attitude=attitude,
        measured=measured, epochs=k, range_m=rng_m, body_az=b_az, body_el=b_el,
        platform_az=p_az, platform_el=p_el, outlier=outlier, target=target,
    )  # fmt: skip
    if s.gnss.enabled:  # drawn after the laser, so a laser-only sortie draws as before
        g = np.flatnonzero(analysis.gnss_schedule(s, traj))
        tg = traj.take(g)
        i = space.idx["gb_N"]
        (out.gnss_lat, out.gnss_lon, out.gnss_alt), out.gnss_vel = sensors.gnss_fixes(
            s, tg.lat, tg.lon, tg.alt, tg.v_n, tg.v_e, x[:, g, i:i + 3], rng)
        out.gnss_epochs = g
    return out


def vor_samples(
    s: Scenario, traj: Trajectory, rng: np.random.Generator, rate_hz: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time (s), true bearing (rad) and received magnetic radial (deg) at ``rate_hz`` (default
    ``station.receiver_rate_hz``) over the trajectory, for one run.

    The bearing is interpolated unwrapped between trajectory samples, which is exact for a
    circle about the station (bearing linear in time).
    """
    rate = s.station.receiver_rate_hz if rate_hz is None else rate_hz
    n = int(np.floor((traj.t[-1] - traj.t[0]) * rate + 1e-9)) + 1
    t = traj.t[0] + np.arange(n) / rate
    bearing, _ = traj.bearing_from(model.Station.from_scenario(s))
    psi = np.mod(np.interp(t, traj.t, np.unwrap(bearing)), 2 * np.pi)
    return t, psi, station.received_radial_deg(psi, s, rng)
