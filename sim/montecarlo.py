"""Monte Carlo of the calibration error (paper §4 b, Fig. 8), vectorised over runs.

Two truths, one set of filters:

* ``linear`` is what the paper's DARE did. The truth is a sample of the linear error model
  (``truth.model`` dynamics, x_0 ~ N(0, P0), x_{k+1} = Phi_k x_k + w_k), drawn at the update
  epochs through the composed transition and noise (exact in distribution), or at every 1 s
  step as :func:`sim.truth.sample_linear_errors` does. The measurement is linear in it,
  y_m = D_t,m x_m + w_m, with w drawn as the simulator draws its sensor noise (triangular or
  Gaussian range noise, Gaussian resolver noise, the scenario's outliers and azimuth bias), the
  resolvers' in the body frame and mapped to the platform angles as the filters' R is.
  Each filter applies the gains that :func:`vorcal_link.analysis.filter_covariance` stored on
  its own model, so P and K are shared by all runs and only x_hat carries the run axis:

      x_hat <- Phi_m x_hat,        x_hat <- x_hat + K_m (y_m - D_f,m x_hat)

  with Phi_m the filter's 1 s transitions composed over the 30 s between updates (the Monte
  Carlo reports at updates only). The filter error is e = S x - x_hat, S the state selection.
  The innovation gate works as in the live filter; a run that gates a component leaves the
  shared gains and carries its own covariance from then on (:func:`linear_filter`).
* ``nonlinear``: :func:`sim.sortie.simulate` flies a mechanised INS and reads the sensors from
  the true geometry; :class:`vorcal_link.estimator.ErrorStateFilter` (the live EKF, batched over
  runs) processes the real readings at the INS-indicated positions. Its propagation uses the
  filter's model along the trajectory's kinematics (shared by all runs); the error is again
  e = x_true - x_hat on the filter's states.

The estimated position is the INS one less x_hat, so e on (dr_N, dr_E) is the error of the
corrected position (computed - true). Its cross-range part over the horizontal range is the
error of the reference bearing, i.e. the calibration error, signed like a bearing:

    err = (-sin psi e_N + cos psi e_E) / rho        (rad, reported in degrees)

Consistency: NEES = e^T P^-1 e with the filter's own P (claimed), per run and epoch. For N runs
the run-average of a consistent filter satisfies N NEES_bar ~ chi2(N dof), which gives two-sided
99 % bounds for each epoch.
"""

from __future__ import annotations

import os
import pickle
import signal
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING

import numpy as np

from vorcal_link import analysis, kalman, model
from vorcal_link.analysis import FilterResult, interval_transitions
from vorcal_link.chisquare import chi2_isf
from vorcal_link.config import Scenario
from vorcal_link.filters import (
    DESIGNS,
    FilterDesign,
    ModelSeries,
    full_series,
    gain_mask,
    laser_nav,
    measurement_blocks,
    state_selection,
)
from vorcal_link.measurements import sight_noise_map
from vorcal_link.trajectory import Trajectory

from . import sensors
from .trajectory import generate
from .truth import psd_sqrt, sample_linear_errors

if TYPE_CHECKING:
    from .sortie import SortieData

CHUNK_RUNS = 500
"""Runs drawn at a time: a simulated sortie (nonlinear truth, or the linear truth at every step)
holds every 1 s step (K x 20 per run and more), about 180 MB for 500 runs of two circuits.
Chunks draw one after another from the same rng, so a seed gives one answer for a given number
of runs."""

Progress = Callable[[float, str], None]
DIVERGED_NEES = chi2_isf(1e-6, 2)


@dataclass
class McResult:
    """Monte-Carlo statistics of one filter at its update epochs (M of them).

    ``*_prior`` is just before the update at an epoch, ``*_post`` just after. The covariance
    sigmas come from :func:`vorcal_link.analysis.analyse` on the same scenario: ``claimed`` is the
    filter's own P, ``true`` the augmented-state covariance against the truth model.
    """

    name: str
    truth: str
    n: int  # states the filter carries (dof of the full NEES)
    epochs: np.ndarray  # (M,) trajectory step of each update
    t: np.ndarray  # (M,) s
    bearing_deg: np.ndarray  # (M,) true bearing of the aircraft from the station
    ground_range_m: np.ndarray  # (M,) horizontal range
    circuits: np.ndarray  # (M,) bearing swept / 360
    err_prior_deg: np.ndarray  # (runs, M) signed calibration error
    err_post_deg: np.ndarray
    pos_err_prior_m: np.ndarray  # (runs, M, 2) error of the corrected position, N and E
    pos_err_post_m: np.ndarray
    nees_pos_prior: np.ndarray  # (runs, M) 2-dof position NEES
    nees_pos_post: np.ndarray
    nees_full_prior: np.ndarray  # (runs, M) n-dof NEES of all filter states
    nees_full_post: np.ndarray
    cov_claimed_prior_deg: np.ndarray  # (M,) covariance-analysis calibration sigma
    cov_claimed_post_deg: np.ndarray
    cov_true_prior_deg: np.ndarray
    cov_true_post_deg: np.ndarray
    pos_sigma_claimed_prior_m: np.ndarray  # (M, 2) sigma of dr_N, dr_E
    pos_sigma_claimed_post_m: np.ndarray
    pos_sigma_true_prior_m: np.ndarray
    pos_sigma_true_post_m: np.ndarray
    gated: np.ndarray  # (M, m) rejected components (range, azimuth, elevation, GNSS...), summed over runs

    @property
    def runs(self) -> int:
        return self.err_prior_deg.shape[0]

    @property
    def mean_prior_deg(self) -> np.ndarray:
        return self.err_prior_deg.mean(axis=0)

    @property
    def mean_post_deg(self) -> np.ndarray:
        return self.err_post_deg.mean(axis=0)

    @property
    def std_prior_deg(self) -> np.ndarray:
        return self.err_prior_deg.std(axis=0, ddof=1)

    @property
    def std_post_deg(self) -> np.ndarray:
        return self.err_post_deg.std(axis=0, ddof=1)

    @property
    def diverged(self) -> np.ndarray:
        """(runs,) bool: runs whose position error after some update (from the second on) is far
        outside the filter's own covariance, NEES_pos > chi2(2) at 1 - 1e-6 (27.6): a consistent
        filter does this once in a million updates, a filter that locked on a wrong fix always."""
        return (self.nees_pos_post[:, 1:] > DIVERGED_NEES).any(axis=1)

    @property
    def std_post_kept_deg(self) -> np.ndarray:
        """(M,) sample sigma after the update over the runs that did not diverge."""
        keep = ~self.diverged
        return self.err_post_deg[keep].std(axis=0, ddof=1) if keep.sum() > 1 else np.full(len(self.t), np.nan)

    def mean_nees(self, which: str = "pos_post") -> np.ndarray:
        """(M,) run-average NEES; ``which`` is pos_prior, pos_post, full_prior or full_post."""
        return getattr(self, f"nees_{which}").mean(axis=0)

    def dof(self, which: str) -> int:
        return 2 if which.startswith("pos") else self.n

    def nees_bounds(self, which: str = "pos_post", p: float = 0.99) -> tuple[float, float]:
        return nees_bounds(self.runs, self.dof(which), p)

    def nees_inside(self, which: str = "pos_post", p: float = 0.99) -> np.ndarray:
        """(M,) bool: the run-average NEES lies inside its two-sided bounds."""
        lo, hi = self.nees_bounds(which, p)
        m = self.mean_nees(which)
        return (m >= lo) & (m <= hi)

    def fraction_inside(self, which: str = "pos_post", p: float = 0.99) -> float:
        return float(self.nees_inside(which, p).mean())


def nees_bounds(runs: int, dof: int, p: float = 0.99) -> tuple[float, float]:
    """Two-sided ``p`` bounds on the average of ``runs`` independent chi2(dof) values:
    N NEES_bar ~ chi2(N dof), so the bounds are chi2 quantiles over N."""
    lo, hi = chi2_isf((1 + p) / 2, runs * dof), chi2_isf((1 - p) / 2, runs * dof)
    return float(lo / runs), float(hi / runs)


def nees(e: np.ndarray, P: np.ndarray) -> np.ndarray:
    """e^T P^-1 e for e (..., n) and P (..., n, n) broadcastable against it.

    P spans many orders of magnitude (3 km position, 1e-7 rad/s drifts), so it is scaled to a
    correlation matrix first: with d = sqrt(diag P), C = P / (d d^T) = L L^T and
    e^T P^-1 e = |L^-1 diag(1/d) e|^2; that matrix is formed once per covariance, so a covariance
    shared by all runs costs one small inverse. A C that is not positive definite falls back to its
    pseudo-inverse.
    """
    d = np.sqrt(np.diagonal(P, axis1=-2, axis2=-1))
    C = P / (d[..., :, None] * d[..., None, :])
    try:
        L = np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        lam, V = np.linalg.eigh(C)
        inv = np.where(lam > 1e-12 * lam.max(axis=-1, keepdims=True), 1 / lam, 0.0)
        u = np.einsum("...ji,...j->...i", V, e / d)
        return np.sum(inv * u**2, axis=-1)
    W = np.linalg.inv(L) / d[..., None, :]  # L^-1 diag(1/d): once per covariance, not per error vector
    if e.ndim == 3 and P.ndim == 3 and e.shape[1] == P.shape[0]:
        # runs (R, M, n) against one covariance per epoch (M, n, n): M products (R x n)(n x n),
        # summed epoch-major (a third faster than into (R, M) directly)
        u = np.swapaxes(e, 0, 1) @ np.ascontiguousarray(np.swapaxes(W, -1, -2))
        return np.einsum("mri,mri->mr", u, u).T
    u = np.einsum("...ij,...j->...i", W, e)
    return np.einsum("...i,...i->...", u, u)


def calibration_error_deg(e_pos: np.ndarray, bearing: np.ndarray, ground_range: np.ndarray) -> np.ndarray:
    """Signed bearing error (deg) of a position error e_pos (..., M, 2) = (e_N, e_E):
    (-sin psi e_N + cos psi e_E) / rho, psi the true bearing (rad), rho the horizontal range."""
    cross = -np.sin(bearing) * e_pos[..., 0] + np.cos(bearing) * e_pos[..., 1]
    return np.degrees(cross / ground_range)


def sensor_noise(s: Scenario, shape: tuple[int, ...], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Measurement noise w (shape + (3,)) as :func:`sim.sortie.simulate` draws it, in its order:
    range noise (``sensors.range_noise`` shape), outlier flags (short by ``faults.outlier_short_m``),
    then resolver azimuth (plus ``sensors.azimuth_bias_rad``) and elevation noise. Also the flags."""
    sn, f = s.sensors, s.faults
    rng_noise = sensors.range_noise(rng, s, shape)
    outlier = rng.random(shape) < f.outlier_fraction
    az = sn.azimuth_bias_rad + rng.normal(0.0, sn.azimuth_sigma_rad, shape)
    el = rng.normal(0.0, sn.elevation_sigma_rad, shape)
    return np.stack([rng_noise - f.outlier_short_m * outlier, az, el], axis=-1), outlier


def stacked_noise(s: Scenario, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """White noise (shape + (m,)) of the whole stacked measurement vector: the laser's from
    :func:`sensor_noise` (drawn first, so a laser-only scenario draws as before), then GNSS
    position and velocity noise of the grade. The GNSS bias is a state of the truth, not here."""
    w, _ = sensor_noise(s, shape, rng)
    if not s.gnss.enabled:
        return w
    g = s.gnss.grade_values()
    per_step = max(1.0, s.gnss.rate_hz * s.filter.step_s)  # fixes averaged within a step
    sig = np.array([g.white_horizontal_m, g.white_horizontal_m, g.white_vertical_m]) / np.sqrt(per_step)
    parts = [w, rng.standard_normal(shape + (3,)) * sig]
    if s.gnss.velocity:
        parts.append(rng.standard_normal(shape + (2,)) * g.velocity_mps / np.sqrt(per_step))
    return np.concatenate(parts, axis=-1)


def sample_linear_at_epochs(series: ModelSeries, epochs: np.ndarray, runs: int, rng: np.random.Generator,
                            transitions: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Linear-model truth (runs, M, 20) at the update epochs only, exactly in distribution.

    x_0 ~ N(0, P0) and x_{k+1} = Phi_k x_k + w_k, w_k ~ N(0, Qd_k), composed over the steps
    between updates: x_m = Phi_m x_{m-1} + v_m with v_m ~ N(0, Q_m) from
    :func:`interval_transitions`. The joint distribution at the epochs is the one of the
    step-by-step path (:func:`sim.truth.sample_linear_errors`), for M draws instead of K.
    ``transitions`` is ``interval_transitions(series.Phi, series.Qd, epochs)`` if the caller has it.
    """
    Phi, Q = interval_transitions(series.Phi, series.Qd, epochs) if transitions is None else transitions
    L = psd_sqrt(Q)
    n = series.n
    x = rng.standard_normal((runs, n)) @ psd_sqrt(series.P0).T
    w = rng.standard_normal((len(epochs), runs, n))
    out = np.empty((runs, len(epochs), n))
    for m in range(len(epochs)):
        x = x @ Phi[m].T + w[m] @ L[m].T
        out[:, m] = x
    return out


def linear_sortie(s: Scenario, traj: Trajectory, epochs: np.ndarray, runs: int, rng: np.random.Generator,
                  sampling: str = "epochs", series: ModelSeries | None = None,
                  transitions: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Linear truth at the update epochs x (runs, M, n) and measurements y = D_t x + w
    (runs, M, m), zero in the rows not measured at an epoch.

    ``series`` is the truth model along ``traj`` (default ``full_series`` with ``truth.model``).
    ``sampling`` = ``epochs`` draws the truth at the epochs only (:func:`sample_linear_at_epochs`);
    ``steps`` takes the simulator's path at every filter step
    (:func:`sim.truth.sample_linear_errors`), the same distribution at 30 times the draws.
    ``transitions`` are the truth's :func:`interval_transitions` to the epochs, if the caller has them.
    """
    series = full_series(s, traj, s.truth.model) if series is None else series
    if sampling == "epochs":
        x = sample_linear_at_epochs(series, epochs, runs, rng, transitions)
    elif sampling == "steps":
        x = sample_linear_errors(s, traj, runs, rng)[:, epochs]
    else:
        raise ValueError(f"unknown truth sampling {sampling!r} (epochs or steps)")
    w = stacked_noise(s, (runs, len(epochs)), rng)
    # the resolvers' noise is drawn in the body frame and reaches the fused platform angles through
    # the map the filter's R is made with (filters.laser_nav): the same per-shot R by construction
    T = sight_noise_map(laser_nav(s, traj))[epochs]
    w[..., :3] = np.einsum("mij,rmj->rmi", T, w[..., :3])
    avail = analysis.availability(s, traj)[epochs]
    return x, (np.einsum("mij,rmj->rmi", series.D[epochs], x) + w) * avail


@dataclass
class LinearRun:
    """x_hat of every run before and after each update, and the runs that left the shared gains.

    ``own[m]`` = (runs, P_prior, P_post) at epoch m for the runs that carry their own covariance
    from their first gated component on; all other runs have the shared covariance.
    """

    x_prior: np.ndarray  # (runs, M, n)
    x_post: np.ndarray
    accepted: np.ndarray  # (runs, M, m)
    own: list[tuple[np.ndarray, np.ndarray, np.ndarray]]


def linear_filter(y: np.ndarray, Phi: np.ndarray, Qd: np.ndarray, D: np.ndarray, R: np.ndarray,
                  P_prior: np.ndarray, gains: np.ndarray, threshold: float = np.inf,
                  mask: np.ndarray | None = None, available: np.ndarray | None = None) -> LinearRun:
    """Fixed-gain filter on measurements y (runs, M, m), all runs at once.

    ``Phi``, ``Qd`` (M, n, n) are the interval transitions, ``D`` (M, m, n), ``R`` (M, m, m) the
    filter's measurement model, ``P_prior`` (M, n, n) its prior covariance and ``gains``
    (M, n, m) the stored gains, so a run is x <- Phi x, x <- x + K (y - D x). ``available``
    (M, m) marks the rows the filter fuses at each epoch (default all); D and R of the others
    must come through :func:`vorcal_link.kalman.select_rows` (zero gain), and they are never gated.

    Gating as in the live filter: a component with nu_i^2 / S_ii > ``threshold`` is dropped. A
    dropped component changes the gain and so that run's covariance; from then on the run
    carries its own P (predict Phi P Phi^T + Q, gain from its P with the rejected rows of D
    zeroed, Joseph update), vectorised over the runs that have left the shared gains. Without
    this a falsely rejected first range (3 km prior) would leave a run far outside the shared P
    and the gate would then reject everything it sees.
    """
    runs, M, nm = y.shape
    n = Phi.shape[-1]
    unused = np.zeros((M, nm), bool) if available is None else ~available
    x = np.zeros((runs, n))
    # epoch-major storage: each epoch writes one contiguous block
    x_prior, x_post = np.empty((M, runs, n)), np.empty((M, runs, n))
    accepted = np.ones((M, runs, nm), bool)
    y = np.swapaxes(y, 0, 1)
    idx, P = np.zeros(0, int), np.zeros((0, n, n))  # runs with their own covariance
    own = []
    if np.isfinite(threshold):  # the shared innovation variances, every epoch at once
        S_shared = np.diagonal(kalman.gain(P_prior, D, R)[1], axis1=-2, axis2=-1)
    for m in range(M):
        x = x @ Phi[m].T
        P = Phi[m] @ P @ Phi[m].T + Qd[m]
        x_prior[m] = x
        nu = y[m] - x @ D[m].T
        if np.isfinite(threshold):
            accepted[m] = (nu**2 / S_shared[m] <= threshold) | unused[m]
            if idx.size:
                _, S_own = kalman.gain(P, D[m], R[m])
                accepted[m, idx] = (nu[idx] ** 2 / np.diagonal(S_own, axis1=-2, axis2=-1) <= threshold) | unused[m]
            leave = ~accepted[m].all(axis=-1)
            leave[idx] = False
            if leave.any():
                new = np.flatnonzero(leave)
                idx = np.concatenate([idx, new])
                P = np.concatenate([P, np.broadcast_to(P_prior[m], (len(new), n, n))])
        x = x + nu @ gains[m].T
        P_before = P
        if idx.size:
            acc = accepted[m, idx]
            Dm, Rm = kalman.select_rows(D[m], R[m], acc)
            K, _ = kalman.gain(P, Dm, Rm)
            if mask is not None:
                K = K * mask[:, None]
            x[idx] = x_prior[m, idx] + np.einsum("rij,rj->ri", K, nu[idx] * acc)
            P = kalman.joseph(P, K, Dm, Rm)
        x_post[m] = x
        own.append((idx.copy(), P_before, P))
    return LinearRun(*(np.swapaxes(a, 0, 1) for a in (x_prior, x_post, accepted)), own)


def nonlinear_filter(s: Scenario, design: FilterDesign, data: SortieData, Phi: np.ndarray, Qd: np.ndarray,
                     progress: Callable[[int], None] | None = None,
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run the live EKF (:class:`ErrorStateFilter`, all runs at once) on a simulated sortie.

    ``Phi``, ``Qd`` (M, n, n) are the filter's interval transitions between the epochs
    :func:`sortie_epochs` gives; the updates use the real readings (laser shots on their
    targets, GNSS fixes) at the INS-indicated positions, each through its measurement model.
    Returns x_hat prior and post (runs, M, n), the filter's P prior and post (runs, M, n, n)
    and the accepted mask (runs, M, m); rows not measured at an epoch count as accepted.
    """
    from vorcal_link.estimator import ErrorStateFilter  # the nonlinear truth's modules: not for a linear one
    from vorcal_link.measurements import GnssPosition, GnssVelocity, Nav, fix_offset

    epochs = sortie_epochs(data)
    runs, M = data.runs, len(epochs)
    f = ErrorStateFilter(s, design, runs=runs)
    n = f.n
    x_prior, x_post = np.empty((runs, M, n)), np.empty((runs, M, n))
    P_prior, P_post = np.empty((runs, M, n, n)), np.empty((runs, M, n, n))
    blocks = measurement_blocks(s)
    accepted = np.ones((runs, M, sum(r for _, r in blocks)), bool)
    z = data.z
    laser_at = {int(k): j for j, k in enumerate(data.epochs)}
    gnss_at = {} if data.gnss_epochs is None else {int(k): j for j, k in enumerate(data.gnss_epochs)}
    gnss = GnssPosition.from_scenario(s) if s.gnss.enabled else None
    vel = GnssVelocity.from_scenario(s) if s.gnss.enabled and s.gnss.velocity else None
    for m, k in enumerate(epochs):
        f.propagate_with(Phi[m], Qd[m])
        f.flush()
        x_prior[:, m], P_prior[:, m] = f.x, f.P
        if (j := laser_at.get(int(k))) is not None:
            target = 0 if data.target is None else int(data.target[j])
            accepted[:, m, :3] = f.update(z[:, j], data.lat[:, k], data.lon[:, k], data.alt[:, k], target=target,
                                          **data.shot_frame(j))
        if (j := gnss_at.get(int(k))) is not None and design.uses_kind("gnss"):
            nav = Nav(data.lat[:, k], data.lon[:, k], data.alt[:, k])
            fix = fix_offset(data.gnss_lat[:, j], data.gnss_lon[:, j], data.gnss_alt[:, j], nav)
            accepted[:, m, 3:6] = f.update_with(gnss, fix, nav)
            if vel is not None and design.uses_kind("gnss_velocity"):
                accepted[:, m, 6:8] = f.update_with(vel, data.gnss_vel[:, j] - data.vel[:, k], nav)
        x_post[:, m], P_post[:, m] = f.x, f.P
        if progress is not None:
            progress(m + 1)
    return x_prior, x_post, P_prior, P_post, accepted


def sortie_epochs(data: SortieData) -> np.ndarray:
    """Steps with any measurement (laser or GNSS), in time order."""
    return data.epochs if data.gnss_epochs is None else np.union1d(data.epochs, data.gnss_epochs)


@dataclass
class _Setup:
    """What every chunk shares: the schedule, the geometry and, per filter, its model."""

    traj: Trajectory
    epochs: np.ndarray
    bearing: np.ndarray
    ground_range: np.ndarray
    circuits: np.ndarray
    truth: ModelSeries | None  # the linear truth model along the trajectory
    filters: dict[str, dict]
    truth_transitions: tuple[np.ndarray, np.ndarray] | None = None  # its interval_transitions


def _setup(s: Scenario, designs: list[FilterDesign], kind: str) -> tuple[_Setup, dict[str, FilterResult]]:
    """The schedule, the geometry and each filter's models at the update epochs, with the
    covariance analysis there (``cov``: one row per epoch, gains keyed by epoch)."""
    traj = generate(s, s.filter.step_s)
    epochs = np.flatnonzero(analysis.availability(s, traj).any(axis=1))
    bearing, rho = traj.bearing_from(model.Station.from_scenario(s))
    truth = full_series(s, traj, s.truth.model)
    at = analysis.Epochs(epochs, len(traj.t))
    cov = analysis.analyse(s, traj, designs, truth=truth, at=at)
    per = {}
    for d in designs:
        fs = cov[d.name].series
        Phi, Qd = at.transitions(fs.Phi, fs.Qd)  # filters on the truth's dynamics share its composition
        claimed = cov[d.name].claimed
        avail = cov[d.name].available
        at_epochs = at.series(fs)  # the analysis made it: D and R sliced once
        D, R = kalman.select_rows(at_epochs.D, at_epochs.R, avail)
        no_gain = np.zeros((fs.n, fs.D.shape[-2]))
        per[d.name] = {
            "design": d, "Phi": Phi, "Qd": Qd, "D": D, "R": R, "available": avail,
            "P_prior": claimed.prior, "P_post": claimed.post,
            "gains": np.stack([claimed.gains.get(m, no_gain) for m in range(len(epochs))]),
            "S": state_selection(s, d), "mask": gain_mask(s, d),
        }
    truth_transitions = at.transitions(truth.Phi, truth.Qd) if kind == "linear" else None
    truth = truth if kind == "linear" else None
    circuits = analysis.bearing_progress(s, traj)[epochs] / 360.0
    return _Setup(traj, epochs, bearing[epochs], rho[epochs], circuits, truth, per, truth_transitions), cov


@dataclass
class McPlan:
    """What every run of one Monte Carlo shares, built before the first run: the schedule, the
    covariance analysis it is compared with and each filter's models (:func:`plan_montecarlo`)."""

    kind: str  # linear or nonlinear truth
    designs: list[FilterDesign]
    setup: _Setup
    cov: dict[str, FilterResult]

    def names(self) -> list[str]:
        return [d.name for d in self.designs]

    def curves(self, name: str) -> dict[str, np.ndarray]:
        """Filter ``name``'s covariance sigma_cal (deg) at the update epochs, with where they are:
        the McResult fields that do not depend on the runs."""
        r = self.cov[name]
        return {"circuits": self.setup.circuits, "bearing_deg": np.degrees(self.setup.bearing),
                "cov_claimed_prior_deg": r.cal_sigma_prior_deg, "cov_claimed_post_deg": r.cal_sigma_post_deg,
                "cov_true_prior_deg": r.cal_sigma_true_prior_deg, "cov_true_post_deg": r.cal_sigma_true_post_deg}


def plan_montecarlo(s: Scenario, truth: str | None = None, designs: list[FilterDesign] | None = None) -> McPlan:
    """The shared part of :func:`run_montecarlo` (``truth`` and ``designs`` as there), so that a
    caller can use the covariance curves while the runs compute (the command's figure does)."""
    kind = truth or s.truth.ins
    if kind not in ("linear", "nonlinear"):
        raise ValueError(f"unknown truth {kind!r} (linear or nonlinear)")
    designs = designs or list(DESIGNS.values())
    setup, cov = _setup(s, designs, kind)
    return McPlan(kind, designs, setup, cov)


def run_montecarlo(s: Scenario, runs: int | None = None, truth: str | None = None,
                   designs: list[FilterDesign] | None = None, rng: np.random.Generator | None = None,
                   progress: Progress | None = None, sampling: str = "epochs",
                   parallel: bool | None = None, plan: McPlan | None = None) -> dict[str, McResult]:
    """Monte Carlo of ``runs`` (default ``sim.runs``) sorties for each design (default all).

    ``truth`` is ``linear`` (fixed gains on the linear error model, as the paper's DARE) or
    ``nonlinear`` (the live EKF on a mechanised INS and simulated sensors); default
    ``truth.ins``. All designs see the same draws. ``rng`` defaults to
    ``np.random.default_rng(sim.seed)``; ``progress(fraction, what)`` is called as work is done.
    ``sampling`` chooses how the linear truth is drawn (see :func:`linear_sortie`). ``parallel``
    lets a chunk of runs be filtered in a forked process (Linux, one thread) while this one goes
    on; the results are the same either way (tests/test_montecarlo.py). By default (None) only
    the nonlinear truth forks: 1000 of its runs took 7.9 s forked against 10.9 s here, while the
    linear truth's cheap chunks cost the child 1.6x their CPU in copied pages (0.27 s against
    0.16 s for 1000 runs) for no gain in time, and leave no core for the plotting process. ``plan`` is this
    scenario's :func:`plan_montecarlo` for the same truth and designs, if the caller has it.
    """
    runs = s.sim.runs if runs is None else int(runs)
    if runs < 2:
        raise ValueError("a Monte Carlo needs at least 2 runs")
    rng = np.random.default_rng(s.sim.seed) if rng is None else rng
    report = progress or (lambda fraction, what: None)
    if plan is None:
        report(0.0, "covariance analysis")
        plan = plan_montecarlo(s, truth, designs)
    elif (truth or s.truth.ins) != plan.kind or (designs and [d.name for d in designs] != plan.names()):
        raise ValueError("the plan was made for another truth or other filters")
    kind, designs, setup = plan.kind, plan.designs, plan.setup
    fork = kind == "nonlinear" if parallel is None else parallel
    M = len(setup.epochs)
    threshold = kalman.gate_threshold(s.filter.gate_probability)
    acc = {d.name: _Accumulator(runs, M, setup.filters[d.name]["S"].shape[0], setup.filters[d.name]["D"].shape[1])
           for d in designs}
    chunks = [(a, min(a + CHUNK_RUNS, runs)) for a in range(0, runs, CHUNK_RUNS)]
    units = len(chunks) * (1 + len(designs))  # truth + one per filter, per chunk
    done = 0

    def tick(what: str, part: float = 1.0) -> None:
        report(min((done + part) / units, 1.0), what)

    def filter_chunk(a: int, b: int, x, y, data, ticks: bool) -> list[ChunkStats]:
        """Every design over runs a..b of the drawn truth: the statistics of those rows."""
        nonlocal done
        out = []
        for d in designs:
            f = setup.filters[d.name]
            if ticks:
                tick(f"runs {a + 1}-{b}: {d.name}-state filter", 0.0)
            S = f["S"]
            square = S.shape[0] == S.shape[1] and np.array_equal(S, np.eye(len(S)))
            truth_f = x if square else x @ S.T  # (runs, M, n) truth on the filter's states
            if kind == "linear":
                lr = linear_filter(y, f["Phi"], f["Qd"], f["D"], f["R"], f["P_prior"], f["gains"], threshold,
                                   f["mask"], f["available"])
                out.append(chunk_stats(a, truth_f - lr.x_prior, truth_f - lr.x_post, f["P_prior"], f["P_post"],
                                       ~lr.accepted, lr.own))
            else:
                what = f"runs {a + 1}-{b}: {d.name}-state filter"
                progress_m = partial(lambda m, w: tick(w, m / M), w=what) if ticks else None
                xp, xq, Pp, Pq, ok = nonlinear_filter(s, d, data, f["Phi"], f["Qd"], progress_m)
                out.append(chunk_stats(a, truth_f - xp, truth_f - xq, Pp, Pq, ~ok))
            if ticks:
                done += 1
        return out

    # Each chunk's truth is drawn here, in order, so the draws do not depend on how the work is
    # shared; a chunk's filters may then run in a forked process while this one draws and
    # filters the next (the filters take most of the time, and a Monte Carlo has a core to spare).
    background: _Forked | None = None

    def collect() -> None:
        nonlocal background, done
        if background is not None:
            for name, st in zip((d.name for d in designs), background.result(), strict=True):
                acc[name].put(st)
            done += len(designs)
            background = None

    for i, (a, b) in enumerate(chunks):
        tick(f"runs {a + 1}-{b}: truth", 0.0)
        data = y = None
        if kind == "linear":
            x, y = linear_sortie(s, setup.traj, setup.epochs, b - a, rng, sampling, setup.truth,
                                 setup.truth_transitions)
        else:
            from .sortie import simulate

            data = simulate(s, b - a, rng, truth="nonlinear")
            assert np.array_equal(sortie_epochs(data), setup.epochs), "sortie and analysis schedules differ"
            x = data.x_true[:, setup.epochs]
        done += 1
        if fork and background is None and i < len(chunks) - 1 and _Forked.available():
            background = _Forked(partial(filter_chunk, a, b, x, y, data, False))
            continue
        for name, st in zip((d.name for d in designs), filter_chunk(a, b, x, y, data, True), strict=True):
            acc[name].put(st)
        collect()
    collect()
    tick("done", 0.0)
    return {d.name: acc[d.name].result(d.name, plan) for d in designs}


@dataclass
class ChunkStats:
    """What the Monte Carlo keeps of one filter over one chunk of runs (start..): the position
    errors, the NEES and the gated components per epoch."""

    start: int
    e: dict[str, np.ndarray]  # prior, post: (runs, M, 2)
    nees: dict[str, np.ndarray]  # pos_prior, ..., full_post: (runs, M)
    gated: np.ndarray  # (M, m), summed over the runs


def chunk_stats(start: int, e_prior, e_post, P_prior, P_post, rejected, own=None) -> ChunkStats:
    """Errors e (runs, M, n) of runs start.. with covariance P shared (M, n, n) or per run
    (runs, M, n, n); ``own[m]`` = (runs, P_prior, P_post) overrides the shared one at epoch m."""
    e, ne = {}, {}
    for w, err, P in (("prior", e_prior, P_prior), ("post", e_post, P_post)):
        e[w] = err[..., :2]
        ne[f"pos_{w}"] = nees(err[..., :2], P[..., :2, :2])
        ne[f"full_{w}"] = nees(err, P)
    _own_nees(ne, e_prior, e_post, own or [])
    return ChunkStats(start, e, ne, rejected.sum(axis=0))


def _own_nees(ne: dict[str, np.ndarray], e_prior, e_post, own) -> None:
    """NEES of the runs with their own covariance: every (run, epoch) of them in one batch."""
    at = [m for m, (idx, _, _) in enumerate(own) if idx.size]
    if not at:
        return
    run = np.concatenate([own[m][0] for m in at])
    epoch = np.concatenate([np.full(own[m][0].size, m) for m in at])
    for w, e, j in (("prior", e_prior, 1), ("post", e_post, 2)):
        P = np.concatenate([own[m][j] for m in at])
        err = e[run, epoch]
        ne[f"pos_{w}"][run, epoch] = nees(err[:, :2], P[:, :2, :2])
        ne[f"full_{w}"][run, epoch] = nees(err, P)


class _Forked:
    """``fn()`` computed in a forked child and handed back through a pipe. The child ignores
    Ctrl-C (the parent handles it) and leaves by _exit, touching nothing of the parent's; if it
    fails, :meth:`result` computes ``fn()`` here instead, so a failure costs only time."""

    def __init__(self, fn: Callable[[], object]):
        self.fn = fn
        read, write = os.pipe()
        self.pid = os.fork()
        if self.pid == 0:
            code = 1
            try:
                os.close(read)
                signal.signal(signal.SIGINT, signal.SIG_IGN)
                with os.fdopen(write, "wb") as pipe:
                    pipe.write(pickle.dumps(fn(), protocol=pickle.HIGHEST_PROTOCOL))
                code = 0
            finally:
                os._exit(code)
        os.close(write)
        self.read = read

    @staticmethod
    def available() -> bool:
        """A fork is safe and useful here: safe as the plotting process's is (Linux, no other
        thread), and not inside a worker of a process pool already sharing the cores (vorcal paper's)."""
        import multiprocessing

        from vorcal_link.plotworker import can_fork

        return can_fork() and multiprocessing.parent_process() is None

    def result(self):
        with os.fdopen(self.read, "rb") as pipe:
            data = pipe.read()
        _, status = os.waitpid(self.pid, 0)
        if os.waitstatus_to_exitcode(status) != 0 or not data:
            return self.fn()
        return pickle.loads(data)


class _Accumulator:
    """Per-run arrays of one filter, filled chunk by chunk."""

    def __init__(self, runs: int, M: int, n: int, m: int = 3):
        self.n = n
        self.e = {w: np.empty((runs, M, 2)) for w in ("prior", "post")}
        self.nees = {f"{a}_{w}": np.empty((runs, M)) for a in ("pos", "full") for w in ("prior", "post")}
        self.gated = np.zeros((M, m), int)

    def put(self, st: ChunkStats) -> None:
        """Rows of the runs one chunk filtered."""
        rows = slice(st.start, st.start + len(st.e["prior"]))
        for w in ("prior", "post"):
            self.e[w][rows] = st.e[w]
        for key, v in st.nees.items():
            self.nees[key][rows] = v
        self.gated += st.gated

    def result(self, name: str, plan: McPlan) -> McResult:
        st, r = plan.setup, plan.cov[name]
        k = st.epochs

        def pos_sigma(run: analysis.CovarianceRun, w: str) -> np.ndarray:
            P = getattr(run, w)  # at the epochs
            return np.sqrt(np.stack([P[:, 0, 0], P[:, 1, 1]], axis=-1))

        return McResult(
            name=name, truth=plan.kind, n=self.n, epochs=k, t=st.traj.t[k], ground_range_m=st.ground_range,
            err_prior_deg=calibration_error_deg(self.e["prior"], st.bearing, st.ground_range),
            err_post_deg=calibration_error_deg(self.e["post"], st.bearing, st.ground_range),
            pos_err_prior_m=self.e["prior"], pos_err_post_m=self.e["post"],
            nees_pos_prior=self.nees["pos_prior"], nees_pos_post=self.nees["pos_post"],
            nees_full_prior=self.nees["full_prior"], nees_full_post=self.nees["full_post"],
            **plan.curves(name),
            pos_sigma_claimed_prior_m=pos_sigma(r.claimed, "prior"),
            pos_sigma_claimed_post_m=pos_sigma(r.claimed, "post"),
            pos_sigma_true_prior_m=pos_sigma(r.true, "prior"),
            pos_sigma_true_post_m=pos_sigma(r.true, "post"),
            gated=self.gated,
        )  # fmt: skip
