"""Covariance analysis, as the paper's MULTEC did it.

(a) the optimal filter's own covariance over a sortie;
(b) fixed gains: gains stored from one filter applied to a different truth;
(c) reduced filters: claimed sigma against true error sigma by the augmented-state method;
(d) calibration sigma by bearing, before and after each update;
(e) an error budget by source.

Everything is covariance algebra on the matrices of :mod:`vorcal_link.filters`, no sampling.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import kalman, measurements, model
from .config import Scenario
from .filters import (
    DESIGNS,
    FilterDesign,
    ModelSeries,
    filter_series,
    full_series,
    gain_mask,
    laser_nav,
    measurement_blocks,
    row_mask,
    state_selection,
    system_matrices,
)
from .trajectory import Trajectory


def measurement_schedule(s: Scenario, traj: Trajectory) -> np.ndarray:
    """Steps at which the laser and resolvers give a measurement (bool, len(traj)).

    One every ``measurement_interval_s`` from the start of the orbit, except inside the
    configured outage arc (a cloud) on the configured circuit.
    """
    from_orbit = traj.t - s.orbit.transit_s
    k = np.round(from_orbit / s.sensors.measurement_interval_s)
    on = (from_orbit >= -1e-9) & (np.abs(from_orbit - k * s.sensors.measurement_interval_s) < 1e-6)
    f = s.faults
    if f.outage_to_deg != f.outage_from_deg:
        bearing, _ = traj.bearing_from(model.Station.from_scenario(s))
        circuit = np.floor(bearing_progress(s, traj) / 360.0)
        b = np.degrees(bearing)
        lo, hi = f.outage_from_deg % 360, f.outage_to_deg % 360
        inside = (b >= lo) & (b < hi) if lo < hi else (b >= lo) | (b < hi)
        on &= ~(inside & (circuit == f.outage_circuit))
    return on


def laser_targets(s: Scenario, traj: Trajectory) -> np.ndarray:
    """Target (int, len(traj)) of the laser shot at each step, -1 where there is none: shot
    slot j (one every ``measurement_interval_s`` from the start of the orbit) is aimed at
    ``sensors.target_cycle[j % len]``, so an outage skips shots without shifting the cycle."""
    on = measurement_schedule(s, traj)
    slot = np.round((traj.t - s.orbit.transit_s) / s.sensors.measurement_interval_s).astype(int)
    cycle = np.asarray(s.sensors.target_cycle)
    return np.where(on, cycle[np.mod(slot, len(cycle))], -1)


def gnss_schedule(s: Scenario, traj: Trajectory) -> np.ndarray:
    """Steps with a GNSS fix (bool, len(traj)): every 1 / ``gnss.rate_hz`` from the start of
    the sortie (every step where the receiver is faster than the step), none in
    ``gnss.outages_s`` or when GNSS is off."""
    g = s.gnss
    if not g.enabled:
        return np.zeros(len(traj), bool)
    period = max(1.0 / g.rate_hz, s.filter.step_s)
    t = traj.t - traj.t[0]
    k = np.round(t / period)
    on = np.abs(t - k * period) < 1e-6
    for a, b in zip(g.outages_s[::2], g.outages_s[1::2], strict=True):
        on &= ~((t >= a) & (t < b))
    return on


def availability(s: Scenario, traj: Trajectory) -> np.ndarray:
    """(len(traj), m) bool: which rows of the stacked measurement vector
    (:func:`vorcal_link.filters.measurement_blocks`) are measured at each step."""
    laser = measurement_schedule(s, traj)
    gnss = gnss_schedule(s, traj)
    cols = [np.repeat((laser if kind == "laser" else gnss)[:, None], m, axis=1) for kind, m in measurement_blocks(s)]
    return np.concatenate(cols, axis=1)


ROW_NAMES = {"laser": model.MEASUREMENTS, "gnss": ("GNSS north", "GNSS east", "GNSS down"),
             "gnss_velocity": ("GNSS v_N", "GNSS v_E")}


def _rows(measured: np.ndarray, m: int) -> np.ndarray:
    """A per-step schedule (K+1,) or per-row availability (K+1, m) as (K+1, m)."""
    return measured if measured.ndim == 2 else np.repeat(measured[:, None], m, axis=1)


def bearing_progress(s: Scenario, traj: Trajectory) -> np.ndarray:
    """Degrees of bearing swept since the orbit started (0 before it), for circuit counting."""
    bearing, _ = traj.bearing_from(model.Station.from_scenario(s))
    unwrapped = np.degrees(np.unwrap(bearing))
    i0 = int(np.searchsorted(traj.t, s.orbit.transit_s - 1e-9))
    sweep = np.abs(unwrapped - unwrapped[i0])
    sweep[:i0] = 0.0
    return sweep


def cal_sigma_deg(P_pos: np.ndarray, bearing: np.ndarray, ground_range: np.ndarray) -> np.ndarray:
    """Calibration sigma: cross-range position sigma over horizontal range, in degrees.

    sigma = sqrt(e^T P_rr e) / rho with e = (-sin psi, cos psi), psi the bearing from the
    station; a cross-range error e makes the reference bearing wrong by |e| / rho.
    """
    e = np.stack([-np.sin(bearing), np.cos(bearing)], axis=-1)
    var = np.einsum("...i,...ij,...j->...", e, P_pos, e)
    return np.degrees(np.sqrt(np.maximum(var, 0.0)) / ground_range)


@dataclass
class CovarianceRun:
    """Covariance history of one filter: prior and posterior at every step."""

    t: np.ndarray
    prior: np.ndarray  # (K+1, n, n)
    post: np.ndarray  # (K+1, n, n)
    measured: np.ndarray  # (K+1,) bool, or (K+1, m) per measurement row
    gains: dict[int, np.ndarray] = field(default_factory=dict)  # step -> K (n x m)


def filter_covariance(series: ModelSeries, measured: np.ndarray, mask: np.ndarray | None = None) -> CovarianceRun:
    """(a) The filter's own covariance (what it claims), storing its gains at each update.

    ``measured`` is a per-step schedule (K+1,) or the rows measured at each step (K+1, m);
    a step updates with its available rows only (:func:`vorcal_link.kalman.select_rows`)."""
    n, steps = series.n, len(series.t)
    prior = np.empty((steps, n, n))
    post = np.empty((steps, n, n))
    gains = {}
    avail = _rows(measured, series.D.shape[-2])
    P = series.P0.copy()
    for k in range(steps):
        prior[k] = P
        if avail[k].any():
            D, R = kalman.select_rows(series.D[k], series.R[k], avail[k])
            K, _ = kalman.gain(P, D, R)
            if mask is not None:
                K = K * mask[:, None]
            P = kalman.joseph(P, K, D, R)
            gains[k] = K
        post[k] = P
        if k < steps - 1:
            _, P = kalman.predict(None, P, series.Phi[k], series.Qd[k])
    return CovarianceRun(series.t, prior, post, measured, gains)


def true_covariance(truth: ModelSeries, filt: ModelSeries, S: np.ndarray, gains: dict[int, np.ndarray],
                    measured: np.ndarray, P0_truth: np.ndarray | None = None,
                    Qd_truth: np.ndarray | None = None, R_truth: np.ndarray | None = None,
                    decoupled: bool | None = None) -> CovarianceRun:
    """(b, c) True covariance of the filter's error e = S x - x_hat when a filter with model
    ``filt`` and fixed ``gains`` runs on the ``truth`` model (augmented state [x; e]).

    x' = Phi_t x + w,            e' = (S Phi_t - Phi_f S) x + Phi_f e + S w
    at an update:  e+ = e - K (D_t - D_f S) x - K D_f e - K v
    The returned history is the covariance of e. ``P0_truth``, ``Qd_truth`` and ``R_truth``
    replace the truth's sources, so the error budget can switch one on at a time (``R_truth``
    one (m, m) for every step or one per step).

    When the filter's model is the truth's on its states (S Phi_t = Phi_f S at every step and
    D_t = D_f S at every update, as for a full or consider filter on its own dynamics), the
    truth never feeds the error and only E = cov(e) needs propagating (:func:`_error_covariance`).
    ``decoupled`` says so when the caller knows (:func:`analyse` on composed steps, where the
    exact test no longer applies: composed products round differently).
    """
    if _decoupled(truth, filt, S, measured) if decoupled is None else decoupled:
        return _error_covariance(truth, filt, S, gains, measured, P0_truth, Qd_truth, R_truth)
    return _augmented_covariance(truth, filt, S, gains, measured, P0_truth, Qd_truth, R_truth)


def _augmented_covariance(truth: ModelSeries, filt: ModelSeries, S: np.ndarray, gains: dict[int, np.ndarray],
                          measured: np.ndarray, P0_truth: np.ndarray | None = None,
                          Qd_truth: np.ndarray | None = None, R_truth: np.ndarray | None = None) -> CovarianceRun:
    """:func:`true_covariance` by the augmented state [x; e] (any filter model)."""
    nt, nf, steps = truth.n, filt.n, len(truth.t)
    nz = nt + nf
    P0t = truth.P0 if P0_truth is None else P0_truth
    Z = np.zeros((nz, nz))
    Z[:nt, :nt] = P0t
    Z[:nt, nt:] = P0t @ S.T
    Z[nt:, :nt] = S @ P0t
    Z[nt:, nt:] = S @ P0t @ S.T
    prior = np.empty((steps, nf, nf))
    post = np.empty((steps, nf, nf))
    F = np.zeros((nz, nz))
    G = np.vstack([np.eye(nt), S])
    U = np.eye(nz)
    avail = _rows(measured, truth.D.shape[-2])
    for k in range(steps):
        prior[k] = Z[nt:, nt:]
        if avail[k].any():
            K = gains[k]  # zero columns for the rows not measured
            Dt, Df = truth.D[k], filt.D[k]
            U[nt:, :nt] = -K @ (Dt - Df @ S)
            U[nt:, nt:] = np.eye(nf) - K @ Df
            Rt = _at_step(truth.R if R_truth is None else R_truth, k)
            Z = U @ Z @ U.T
            Z[nt:, nt:] += K @ Rt @ K.T
        post[k] = Z[nt:, nt:]
        if k < steps - 1:
            F[:nt, :nt] = truth.Phi[k]
            F[nt:, :nt] = S @ truth.Phi[k] - filt.Phi[k] @ S
            F[nt:, nt:] = filt.Phi[k]
            Qt = truth.Qd[k] if Qd_truth is None else Qd_truth[k]
            Z = F @ Z @ F.T + G @ Qt @ G.T
    return CovarianceRun(truth.t, prior, post, measured, gains)


def _at_step(R: np.ndarray, k: int) -> np.ndarray:
    """R at step k of a per-step series (K+1, m, m), or R itself when it is one (m, m)."""
    return R[k] if R.ndim == 3 else R


def _decoupled(truth: ModelSeries, filt: ModelSeries, S: np.ndarray, measured: np.ndarray) -> bool:
    """S Phi_t == Phi_f S at every step and D_t == D_f S at every step with a measurement."""
    if filt.Phi is truth.Phi and filt.D is truth.D and S.shape[0] == S.shape[1] and np.array_equal(S, np.eye(len(S))):
        return True  # a filter on the truth's own arrays
    if filt.Phi.shape[0] and np.any(S @ truth.Phi - filt.Phi @ S):
        return False
    on = _rows(measured, truth.D.shape[-2]).any(axis=1)
    return not np.any(truth.D[on] - filt.D[on] @ S)


def _error_covariance(truth: ModelSeries, filt: ModelSeries, S: np.ndarray, gains: dict[int, np.ndarray],
                      measured: np.ndarray, P0_truth: np.ndarray | None = None,
                      Qd_truth: np.ndarray | None = None, R_truth: np.ndarray | None = None) -> CovarianceRun:
    """:func:`true_covariance` when the truth does not feed the error (:func:`_decoupled`):

    e' = Phi_f e + S w,           E' = Phi_f E Phi_f^T + S Qd_t S^T
    e+ = (I - K D_f) e - K v,     E+ = (I - K D_f) E (I - K D_f)^T + K R_t K^T
    from E_0 = S P0_t S^T: the same covariance as the augmented form, at a quarter of its size.
    """
    nf, steps = filt.n, len(truth.t)
    P0t = truth.P0 if P0_truth is None else P0_truth
    Qt = truth.Qd if Qd_truth is None else Qd_truth
    SQS = S @ Qt @ S.T  # (K, nf, nf)
    E = S @ P0t @ S.T
    prior = np.empty((steps, nf, nf))
    post = np.empty((steps, nf, nf))
    avail = _rows(measured, truth.D.shape[-2])
    eye = np.eye(nf)
    for k in range(steps):
        prior[k] = E
        if avail[k].any():
            K = gains[k]
            L = eye - K @ filt.D[k]
            Rt = _at_step(truth.R if R_truth is None else R_truth, k)
            E = L @ E @ L.T + K @ Rt @ K.T
        post[k] = E
        if k < steps - 1:
            E = filt.Phi[k] @ E @ filt.Phi[k].T + SQS[k]
    return CovarianceRun(truth.t, prior, post, measured, gains)


@dataclass
class FilterResult:
    """Everything the covariance command reports for one filter."""

    design: FilterDesign
    t: np.ndarray
    bearing_deg: np.ndarray
    measured: np.ndarray
    claimed: CovarianceRun
    true: CovarianceRun
    cal_sigma_prior_deg: np.ndarray
    cal_sigma_post_deg: np.ndarray
    cal_sigma_true_prior_deg: np.ndarray
    cal_sigma_true_post_deg: np.ndarray
    series: ModelSeries | None = None  # the filter's own model along the sortie
    available: np.ndarray | None = None  # (K+1, m) rows the filter fused at each step

    def position_sigma(self, which: str = "true") -> tuple[np.ndarray, np.ndarray]:
        run = self.true if which == "true" else self.claimed
        return np.sqrt(run.post[:, 0, 0]), np.sqrt(run.post[:, 1, 1])


@dataclass
class Geometry:
    """Bearing (rad) and horizontal range (m) of the aircraft from the station, per step."""

    bearing: np.ndarray
    ground_range: np.ndarray


def analyse(s: Scenario, traj: Trajectory, designs: list[FilterDesign] | None = None,
            gains_from: dict[str, CovarianceRun] | None = None,
            truth: ModelSeries | None = None, at: Epochs | None = None) -> dict[str, FilterResult]:
    """Run (a)-(d) for each design on ``traj``.

    The truth is the full 20-state model with ``truth.model`` dynamics; each filter uses its own
    model (``filter.model``, its state selection, the treatment of dropped states). With
    ``gains_from`` the filters do not compute gains: they reuse stored ones (fixed-gain
    analysis, the paper's "modelling error" sensitivity). ``truth`` may pass the truth model
    (``full_series(s, traj, s.truth.model)``) when the caller has built it already.

    The whole model along ``traj`` is discretised once per dynamics (once in all when the filter
    and the truth share ``model``): every filter that carries all the states takes its Phi and
    Qd from it, and every filter its D and R.

    ``at`` reports at those steps only (a Monte Carlo's update epochs, which must hold every
    step with a measurement): the model is composed from one to the next (:class:`Epochs`), so
    the covariances there are those of stepping every 1 s, in M steps instead of K+1. The
    results then have one row per epoch (gains keyed by epoch), and ``series`` is still the 1 s model.
    """
    designs = designs or list(DESIGNS.values())
    truth = full_series(s, traj, s.truth.model) if truth is None else truth
    base = filter_model_series(s, traj, truth)
    bearing, rng = traj.bearing_from(model.Station.from_scenario(s))
    setup = {d.name: (design_availability(s, traj, d), filter_series(s, traj, d, base), state_selection(s, d))
             for d in designs}
    decoupled = {d.name: _decoupled(truth, setup[d.name][1], setup[d.name][2], setup[d.name][0]) for d in designs}
    series = {d.name: setup[d.name][1] for d in designs}
    t = traj.t
    if at is not None:
        if any(m[at.outside].any() for m, _, _ in setup.values()):
            raise ValueError("a covariance analysis at epochs needs every measurement at one of them")
        truth = at.series(truth)
        setup = {name: (m[at.steps], at.series(f), S) for name, (m, f, S) in setup.items()}
        bearing, rng, t = bearing[at.steps], rng[at.steps], t[at.steps]
    runs: dict[str, tuple[CovarianceRun, CovarianceRun]] = {}
    if gains_from is None:
        runs = _stepped_together(s, truth, designs, setup, decoupled)
    out = {}
    for d in designs:
        measured, filt, S = setup[d.name]
        if d.name in runs:
            claimed, true = runs[d.name]
        else:
            claimed = gains_from[d.name] if gains_from is not None else filter_covariance(filt, measured,
                                                                                         gain_mask(s, d))
            true = true_covariance(truth, filt, S, claimed.gains, measured, decoupled=decoupled[d.name])
        out[d.name] = FilterResult(
            design=d, t=t, bearing_deg=np.degrees(bearing), measured=measured.any(axis=1), available=measured,
            claimed=claimed, true=true,
            cal_sigma_prior_deg=cal_sigma_deg(claimed.prior[:, :2, :2], bearing, rng),
            cal_sigma_post_deg=cal_sigma_deg(claimed.post[:, :2, :2], bearing, rng),
            cal_sigma_true_prior_deg=cal_sigma_deg(true.prior[:, :2, :2], bearing, rng),
            cal_sigma_true_post_deg=cal_sigma_deg(true.post[:, :2, :2], bearing, rng),
            series=series[d.name],
        )
    return out


def interval_transitions(Phi: np.ndarray, Qd: np.ndarray, epochs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Transition and process noise (M, n, n) from the previous update (step 0 for the first)
    to each update step, composed from the per-step Phi_k, Qd_k (loop over time, shared):

        Phi_m = Phi_{k_m - 1} ... Phi_{k_{m-1}},   Q <- Phi_k Q Phi_k^T + Qd_k step by step.
    """
    n = Phi.shape[-1]
    out_Phi, out_Q = np.empty((len(epochs), n, n)), np.empty((len(epochs), n, n))
    prev = 0
    for m, k in enumerate(epochs):
        F, Q = np.eye(n), np.zeros((n, n))
        for j in range(prev, k):
            F = Phi[j] @ F
            Q = Phi[j] @ Q @ Phi[j].T + Qd[j]
        out_Phi[m], out_Q[m] = F, 0.5 * (Q + Q.T)
        prev = k
    return out_Phi, out_Q


class Epochs:
    """Steps to report at (sorted), and the models composed between them.

    Between two epochs nothing is measured, so a covariance stepped 1 s at a time gets to the
    next epoch as P <- Phi_m P Phi_m^T + Q_m with the composed :func:`interval_transitions`.
    Each array is composed or sliced once, and arrays that models share (filters on the
    truth's own dynamics) stay shared, so identity tests on them still hold."""

    def __init__(self, steps: np.ndarray, length: int):
        self.steps = np.asarray(steps, int)
        self.outside = np.ones(length, bool)
        self.outside[self.steps] = False
        self._kept: dict[tuple, tuple] = {}  # (what, ids...) -> (sources..., result)

    def _once(self, key_arrays: tuple, make, what: str = ""):
        key = (what, *(id(a) for a in key_arrays))
        if key not in self._kept:
            self._kept[key] = (*key_arrays, make())  # the sources kept alive: their ids stay theirs
        return self._kept[key][-1]

    def transitions(self, Phi: np.ndarray, Qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`interval_transitions` of (Phi, Qd) to these epochs, computed once."""
        return self._once((Phi, Qd), lambda: interval_transitions(Phi, Qd, self.steps), "transitions")

    def series(self, ms: ModelSeries) -> ModelSeries:
        """``ms`` seen at the epochs: step m goes from epoch m to m + 1, and P0 is carried from
        step 0 to the first epoch."""
        def make() -> ModelSeries:
            Phi, Qd = self.transitions(ms.Phi, ms.Qd)
            k = self.steps
            P0 = self._once((ms.Phi, ms.Qd, ms.P0), lambda: Phi[0] @ ms.P0 @ Phi[0].T + Qd[0], "P0")
            between = self._once((ms.Phi, ms.Qd), lambda: (Phi[1:], Qd[1:]), "between")
            D = self._once((ms.D,), lambda: ms.D[k], "D")
            R = self._once((ms.R,), lambda: ms.R[k], "R")
            return ModelSeries(ms.t[k], *between, D, R, P0, ms.kinds)
        return self._once((ms.Phi, ms.Qd, ms.D, ms.R, ms.P0), make, "series")


def _stepped_together(s: Scenario, truth: ModelSeries, designs: list[FilterDesign],
                      setup: dict[str, tuple[np.ndarray, ModelSeries, np.ndarray]], decoupled: dict[str, bool],
                      ) -> dict[str, tuple[CovarianceRun, CovarianceRun]]:
    """Claimed and true covariance of the designs that differ only in their gain mask (the same
    Phi, Qd, D, R arrays, schedule and state selection, on the truth's own model: the shipped
    consider filters), stepped together as one stack (B, n, n): the same algebra as
    :func:`filter_covariance` and :func:`true_covariance`, in a third of the steps."""
    groups: dict[tuple, list[FilterDesign]] = {}
    for d in designs:
        measured, filt, S = setup[d.name]
        key = (id(filt.Phi), id(filt.Qd), id(filt.D), measured.tobytes(), S.tobytes())
        groups.setdefault(key, []).append(d)
    out = {}
    for group in groups.values():
        measured, filt, S = setup[group[0].name]
        group = [d for d in group if np.array_equal(setup[d.name][1].R, filt.R)]  # R is a view of its own
        if len(group) < 2 or not decoupled[group[0].name]:
            continue
        n = filt.n
        masks = np.stack([np.ones(n) if (m := gain_mask(s, d)) is None else m for d in group])
        claimed = _filter_covariances(filt, measured, masks)
        true = _error_covariances(truth, filt, S, [c.gains for c in claimed], measured)
        out.update({d.name: (c, t) for d, c, t in zip(group, claimed, true, strict=True)})
    return out


def _filter_covariances(series: ModelSeries, measured: np.ndarray, masks: np.ndarray) -> list[CovarianceRun]:
    """:func:`filter_covariance` of B filters on one model that differ in their gain mask
    (B, n), stepped together."""
    B, n, steps = len(masks), series.n, len(series.t)
    prior = np.empty((B, steps, n, n))
    post = np.empty((B, steps, n, n))
    gains: list[dict[int, np.ndarray]] = [{} for _ in range(B)]
    avail = _rows(measured, series.D.shape[-2])
    P = np.broadcast_to(series.P0, (B, n, n)).copy()
    for k in range(steps):
        prior[:, k] = P
        if avail[k].any():
            D, R = kalman.select_rows(series.D[k], series.R[k], avail[k])
            K, _ = kalman.gain(P, D, R)
            K = K * masks[:, :, None]
            P = kalman.joseph(P, K, D, R)
            for b in range(B):
                gains[b][k] = K[b]
        post[:, k] = P
        if k < steps - 1:
            _, P = kalman.predict(None, P, series.Phi[k], series.Qd[k])
    return [CovarianceRun(series.t, prior[b], post[b], measured, gains[b]) for b in range(B)]


def _error_covariances(truth: ModelSeries, filt: ModelSeries, S: np.ndarray, gains: list[dict[int, np.ndarray]],
                       measured: np.ndarray) -> list[CovarianceRun]:
    """:func:`_error_covariance` of B filters on one model with their own gains, stepped together."""
    B, nf, steps = len(gains), filt.n, len(truth.t)
    SQS = S @ truth.Qd @ S.T
    E = np.broadcast_to(S @ truth.P0 @ S.T, (B, nf, nf)).copy()
    prior = np.empty((B, steps, nf, nf))
    post = np.empty((B, steps, nf, nf))
    avail = _rows(measured, truth.D.shape[-2])
    eye = np.eye(nf)
    for k in range(steps):
        prior[:, k] = E
        if avail[k].any():
            K = np.stack([g[k] for g in gains])
            L = eye - K @ filt.D[k]
            E = L @ E @ np.swapaxes(L, -1, -2) + K @ truth.R[k] @ np.swapaxes(K, -1, -2)
        post[:, k] = E
        if k < steps - 1:
            E = filt.Phi[k] @ E @ filt.Phi[k].T + SQS[k]
    return [CovarianceRun(truth.t, prior[b], post[b], measured, gains[b]) for b in range(B)]


def filter_model_series(s: Scenario, traj: Trajectory, truth: ModelSeries) -> ModelSeries:
    """The whole model with the filter's dynamics: the truth's own when they are the same."""
    if s.filter.model == s.truth.model and not s.filter.constant_transition:
        return truth
    return full_series(s, traj, s.filter.model, s.filter.constant_transition)


def design_availability(s: Scenario, traj: Trajectory, design: FilterDesign) -> np.ndarray:
    """(K+1, m) rows ``design`` fuses at each step: what is measured and what it uses."""
    return availability(s, traj) & row_mask(s, design)


def error_budget(s: Scenario, traj: Trajectory, design: FilterDesign | None = None) -> dict[str, np.ndarray]:
    """(e) Calibration variance by source for one filter (default the 20-state filter).

    With the gains fixed, the true error covariance is linear in the sources, so switching one
    source on at a time splits it exactly: initial INS uncertainty, each Markov process (its
    initial value and its driving noise together), and each measurement noise. Returns
    source -> calibration sigma (deg) per step; the variances add up to the total.
    """
    design = design or DESIGNS["20"]
    truth = full_series(s, traj, s.truth.model)
    filt = filter_series(s, traj, design, filter_model_series(s, traj, truth))
    measured = design_availability(s, traj, design)
    claimed = filter_covariance(filt, measured, gain_mask(s, design))
    S = state_selection(s, design)
    bearing, rng = traj.bearing_from(model.Station.from_scenario(s))
    space = model.state_space(s)
    n, m = space.n, truth.R.shape[-1]
    zero_R, zero_P = np.zeros((m, m)), np.zeros((n, n))
    zero_Q = np.zeros_like(truth.Qd)
    A = system_matrices(s, traj, s.truth.model)
    dt = float(traj.t[1] - traj.t[0])
    qc = np.diag(model.process_noise_intensity(s))
    p0 = np.diag(truth.P0)
    sources: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    sources["initial INS errors"] = (np.diag(np.where(np.arange(n) < 7, p0, 0.0)), zero_Q, zero_R)
    for i in range(7, n):
        on = np.zeros(n)
        on[i] = 1.0
        _, Qd_i = model.discretize(A, np.diag(qc * on), dt)
        sources[space.names[i]] = (np.diag(p0 * on), Qd_i, zero_R)
    names = [nm for kind, rows in measurement_blocks(s) for nm in ROW_NAMES[kind][:rows]]
    parts = noise_parts(s, traj, truth.R)
    for j, name in enumerate(names):
        if not measured[:, j].any():
            continue
        sources[f"{name} noise"] = (zero_P, zero_Q, parts[j])
    out = {}
    for name, (P0, Qd, Rs) in sources.items():
        run = true_covariance(truth, filt, S, claimed.gains, measured, P0_truth=P0, Qd_truth=Qd, R_truth=Rs)
        out[name] = cal_sigma_deg(run.post[:, :2, :2], bearing, rng)
    return out


def noise_parts(s: Scenario, traj: Trajectory, R: np.ndarray) -> np.ndarray:
    """R (K+1, m, m) along ``traj`` split by sensor noise source: parts (m, K+1, m, m) summing to R.

    Each sensor's own noise is one source: the range, the resolvers' azimuth and elevation in
    the body frame, each GNSS row. A resolver angle reaches both fused angles through the map T
    of each shot (:func:`vorcal_link.measurements.sight_noise_map`, as R was made), so its part
    is R_b,jj T[:, j] T[:, j]^T; every other row's is its own diagonal entry.
    """
    m = R.shape[-1]
    parts = np.zeros((m,) + R.shape)
    for j in range(m):
        parts[j, :, j, j] = R[:, j, j]
    T = measurements.sight_noise_map(laser_nav(s, traj))
    R_b = measurements.TargetSight.from_scenario(s).R
    for j in range(3):
        parts[j, :, :3, :3] = R_b[j, j] * T[:, :, j, None] * T[:, None, :, j]
    return parts


def at_circuits(s: Scenario, traj: Trajectory, circuits: list[float]) -> list[int]:
    """Index of the last measurement step at or before each number of circuits."""
    progress = bearing_progress(s, traj) / 360.0
    measured = measurement_schedule(s, traj)
    out = []
    for c in circuits:
        idx = np.nonzero(measured & (progress <= c + 1e-9))[0]
        out.append(int(idx[-1]) if len(idx) else 0)
    return out
