"""The running error-state filter: one design, any number of runs along a leading axis.

The live gateway runs it with one run; the Monte Carlo with a thousand, on the same code. The
model step (Phi, Qd) does not depend on the run, so it is composed once and applied to every
run only when a measurement arrives or the state is read:

    Phi_acc <- Phi Phi_acc,  Q_acc <- Phi Q_acc Phi^T + Qd

The estimate is fed forward, not back: x_hat is the current estimate of the INS errors and the
corrected position is the INS position less x_hat (the INS itself is not reset).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import kalman, model
from .config import Scenario
from .filters import (
    FilterDesign,
    filter_indices,
    gain_mask,
    measurement_constants,
    measurement_model,
    process_constants,
    process_model,
)
from .innovations import InnovationWindow
from .measurements import MeasurementModel, Nav, TargetSight

REACQUIRE_AFTER = 3
"""A component gated this many times in a row means the filter is wrong, not the sensor (the
classic case: a reflection on the very first shot, when the 3 km prior cannot gate it, then
every good shot after it fails the gate). The filter then re-opens its INS covariance to P0."""

CONFIRM_SHOTS = 1
"""A first fix is confirmed by this many following shots, each consistent with it (joint chi-square
of its innovation at ``filter.gate_probability``); until then the filter is re-acquiring and its
position enters no profile bin."""

NO_FIX, UNCONFIRMED, CONFIRMED = 0, 1, 2
"""Fix state per run: no position fix yet (or re-acquiring), a fix not yet confirmed, confirmed."""

RELINEARISE_M = 10.0
"""Iterate the update only while it moves the position by more than this: the range bends by
d^2 / 2R over a correction d, which is 5 mm for 10 m at 10 km, far inside the 5 m range noise.
After the first update or two a single pass is enough."""


def system_matrix_for(s: Scenario, lat: float, v_n: float, v_e: float, f_n: float, f_e: float) -> np.ndarray:
    """The A the filters of scenario ``s`` assume at these INS kinematics (zero velocity and
    acceleration with ``filter.constant_transition``, the paper's §6 f)."""
    if s.filter.constant_transition:
        v_n, v_e, f_n, f_e = 0.0, 0.0, 0.0, 0.0
    return model.system_matrix(lat, v_n, v_e, f_n, f_e, s, s.filter.model)


@dataclass
class FilterStats:
    updates: int = 0
    gated: np.ndarray = field(default_factory=lambda: np.zeros(3, int))  # laser components, summed over runs
    last_innovation: np.ndarray | None = None  # (runs, 3) of the last laser shot
    last_nis: np.ndarray | None = None  # (runs,) normalised innovation squared, accepted components
    fixes: int = 0  # closed-form position fixes made, summed over runs
    fixes_rejected: int = 0  # fixes the following shot contradicted (the fix's shot is excluded)
    by_kind: dict[str, dict] = field(default_factory=dict)
    """Per measurement kind other than the laser (GNSS): updates, gated per component, the last
    innovation and NIS."""


class ErrorStateFilter:
    """Extended Kalman filter on the model's error states for one :class:`FilterDesign`."""

    def __init__(self, s: Scenario, design: FilterDesign, runs: int = 1, iterations: int = 8):
        self.s, self.design, self.runs = s, design, runs
        self.space = model.state_space(s)
        self.index = filter_indices(s, design)
        self.n = len(self.index)
        P0 = model.initial_covariance(s)[np.ix_(self.index, self.index)]
        self.x = np.zeros((runs, self.n))
        self.P = np.broadcast_to(P0, (runs, self.n, self.n)).copy()
        self.mask = gain_mask(s, design)
        self.process = process_constants(s, design)
        self.rows = measurement_constants(s, design)
        self.threshold = kalman.gate_threshold(s.filter.gate_probability)
        self.iterations = iterations
        self.station = model.Station.from_scenario(s)
        self.sights = [TargetSight.from_scenario(s, i) for i in range(1 + len(s.targets))]
        self.stats = FilterStats()
        self.gated_per_run = np.zeros((runs, 3), int)
        self.streak = np.zeros((runs, 3), int)  # consecutive gated updates per component
        self.reacquired = np.zeros(runs, int)
        self.fix = np.full(runs, NO_FIX)  # NO_FIX, UNCONFIRMED or CONFIRMED per run
        self.confirmations = np.zeros(runs, int)  # shots that agreed with the current fix
        self.fixes_rejected = np.zeros(runs, int)
        self.confirm_threshold = [np.inf] + [kalman.gate_threshold(s.filter.gate_probability, k) for k in (1, 2, 3)]
        self._P0_ins = P0[:7, :7].copy()
        self.revision = 0
        """Counts the changes of x and P other than propagation (updates, re-opened covariances):
        a history records x and P in full only when it moved (:class:`vorcal_link.smoother.History`)."""
        self._Phi: np.ndarray | None = None  # the pending transition, see propagate_with
        self._Q: np.ndarray | None = None
        self.window = InnovationWindow(runs)  # the last laser shots' joint NIS (integrity)

    @property
    def name(self) -> str:
        return self.design.name

    # ---------------------------------------------------------------- propagation

    def propagate(self, lat: float, v_n: float, v_e: float, f_n: float, f_e: float, dt: float) -> None:
        """Advance by ``dt`` with A built from the INS-indicated kinematics (shared by all runs)."""
        if dt <= 0:
            return
        self.propagate_A(system_matrix_for(self.s, lat, v_n, v_e, f_n, f_e), dt)

    def propagate_A(self, A: np.ndarray, dt: float) -> None:
        """Advance by ``dt`` with a full-model A (20, 20) that several filters can share."""
        if dt <= 0:
            return
        Phi, Qd = process_model(self.s, self.design, A, dt, self.process)
        self.propagate_with(Phi, Qd)

    def propagate_with(self, Phi: np.ndarray, Qd: np.ndarray) -> None:
        """Compose a precomputed step into the pending transition (None: none pending, the
        identity, so the first step is taken as it is: Phi I = Phi and Phi 0 Phi^T + Qd = Qd
        exactly)."""
        if self._Phi is None:
            self._Phi, self._Q = Phi, Qd
            return
        self._Phi = Phi @ self._Phi
        self._Q = Phi @ self._Q @ Phi.T + Qd

    def flush(self) -> None:
        """Apply the pending transition to every run."""
        if self._Phi is None:
            return
        Phi, Q, self._Phi, self._Q = self._Phi, self._Q, None, None
        self.x, self.P = kalman.predict(self.x, self.P, Phi, Q)
        self.window.transition(Phi)

    # ---------------------------------------------------------------- state in model terms

    def full_state(self) -> np.ndarray:
        """Current estimate as a vector of the model's states per run (zeros for states the
        filter drops)."""
        self.flush()
        x = np.zeros((self.runs, self.space.n))
        x[:, self.index] = self.x
        return x

    def position_covariance(self) -> np.ndarray:
        """(runs, 2, 2) covariance of (dr_N, dr_E)."""
        self.flush()
        return self.P[:, :2, :2]

    def corrected_position(self, lat, lon, alt):
        """INS position (baro height) less the estimated errors."""
        return model.corrected_position(self.full_state(), lat, lon, alt)

    # ---------------------------------------------------------------- measurement update

    def update_with(self, mm: MeasurementModel, z: np.ndarray, nav: Nav,
                    available: np.ndarray | None = None) -> np.ndarray:
        """The measurement update for any :mod:`vorcal_link.measurements` model: the entry point
        for every sensor.

        ``z`` (runs, m) is what the sensor read (a GNSS fix as
        :func:`vorcal_link.measurements.fix_offset` of the indicated position), ``nav`` the
        INS-indicated position (runs,) at that instant, ``available`` (runs, m) the components
        measured at all. Laser shots, on any target, go through :meth:`update` (first fix,
        confirmation, iterated EKF). Other models are linear in the state: one pass, each
        component gated alone on the prior. A design that does not use ``mm.kind`` ignores the
        measurement. Returns the accepted mask (runs, m).
        """
        if mm.kind == "laser":
            return self.update(z, nav.lat, nav.lon, nav.alt, available, target=mm.index, attitude=nav.attitude,
                               body_los=nav.body_los)
        self.flush()
        m = mm.size
        z = np.asarray(z, float).reshape(self.runs, m)
        if not self.design.uses_kind(mm.kind):
            return np.zeros((self.runs, m), bool)
        avail = np.ones((self.runs, m), bool) if available is None else np.asarray(available, bool)
        avail = avail.reshape(self.runs, m)
        nav = Nav(*(np.broadcast_to(np.asarray(a, float), (self.runs,)) for a in (nav.lat, nav.lon, nav.alt)),
                  v_n=nav.v_n, v_e=nav.v_e)
        x_full = np.zeros((self.runs, self.space.n))
        x_full[:, self.index] = self.x
        D, R = measurement_model(self.s, self.design, mm.jacobian(x_full, nav), mm.covariance(nav), self.rows)
        y = np.where(avail, mm.residual(z, mm.evaluate(x_full, nav)), 0.0)
        _, S = kalman.gain(self.P, D, R)
        d2 = y**2 / np.diagonal(S, axis1=-2, axis2=-1)
        accept = (d2 <= self.threshold) & avail
        Dm, Rm = kalman.select_rows(D, R, accept)
        K, _ = kalman.gain(self.P, Dm, Rm)
        if self.mask is not None:
            K = K * self.mask[self.index][:, None]
        self.x = self.x + np.einsum("rij,rj->ri", K, y * accept)
        self.P = kalman.joseph(self.P, K, Dm, Rm)
        self.window.correct(K, Dm)
        self.revision += 1
        if not self.design.uses_kind("laser"):  # an absolute fix: nothing else to confirm it with
            self.fix[accept.all(axis=1)] = CONFIRMED
        st = self.stats.by_kind.setdefault(mm.kind, {"updates": 0, "gated": np.zeros(m, int)})
        st["updates"] += 1
        st["gated"] = st["gated"] + (avail & ~accept).sum(axis=0)
        st["last_innovation"], st["last_nis"] = y, np.where(accept, d2, 0.0).sum(axis=-1)
        return accept

    def update(self, z: np.ndarray, lat, lon, alt, available: np.ndarray | None = None,
               target: int = 0, attitude=None, body_los=None,
               about: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """Fuse range, LOS azimuth and LOS elevation ``z`` (runs, 3) to ``target`` (0 = the VOR
        station, 1.. the scenario's ``[[targets]]``, one model for all) taken at INS-indicated
        position ``lat, lon, alt`` (runs,). ``available`` (runs, 3) marks components that were
        measured at all. ``attitude`` (INS roll, pitch, yaw) and ``body_los`` (the resolvers'
        body-frame azimuth and elevation), each (runs,) or scalar, are the frame the angles were
        read in: with both, R is the body-frame noise mapped into the platform angles
        (:meth:`TargetSight.covariance`). Returns the accepted mask (runs, 3).

        The first shot (and the first after a re-acquisition) is a position fix: the closed-form
        inverse of the measurement (:func:`model.position_fix`) is the linearisation point, so
        the update never iterates from kilometres away, and its covariance is the update's own
        (range, angle, tilt/heading and baro sigmas through the Jacobian at the fix). The next
        shot must agree with the fix (joint chi-square of its innovation); if it does not, the
        fix and its shot are thrown out, the INS covariance is re-opened and this shot makes a
        new fix. Later shots are an iterated EKF update with per-component gating, decided on
        the prior.

        ``about`` is the target's (h, D) at this filter's current estimate (``linearise`` of
        :meth:`full_state` at this ``lat, lon, alt``) and the shot's R (``covariance`` in this
        frame), when the caller has them: the pipeline makes all its filters' in one vectorised
        call, which costs what one filter's does.
        """
        self.flush()
        sight = self.sights[target]
        z = np.asarray(z, float).reshape(self.runs, 3)
        if not self.design.uses_kind("laser"):
            return np.zeros((self.runs, 3), bool)
        lat, lon, alt = (self._per_run(a) for a in (lat, lon, alt))
        if about is None and attitude is not None and body_los is not None:  # R made here, in the shot's frame
            nav = Nav(lat, lon, alt, attitude=tuple(self._per_run(a) for a in attitude),
                      body_los=tuple(self._per_run(a) for a in body_los))
        else:  # the caller's R (about) or none to map: the frame is not needed
            nav = Nav(lat, lon, alt)
        avail = np.ones((self.runs, 3), bool) if available is None else np.asarray(available, bool)
        avail = avail.reshape(self.runs, 3)
        lost = (self.streak >= REACQUIRE_AFTER).any(axis=1)
        if lost.any():
            self._reopen(lost)
        if (self.fix == UNCONFIRMED).any():
            self._confirm(sight, z, nav, avail, about)
        complete = avail[:, 0] & avail[:, 1]
        fixing = (self.fix == NO_FIX) & complete
        # no fix yet and no complete shot: nothing to linearise about, wait for one
        avail = avail & ~((self.fix == NO_FIX) & ~complete)[:, None]
        x_prior, P_prior = self.x, self.P
        x_i = x_prior
        if fixing.any():
            x_i = x_prior.copy()
            x_i[fixing, :2] = model.position_fix(z[fixing], lat[fixing], lon[fixing], alt[fixing], sight.target)
        accept = None
        R_shot = sight.covariance(nav) if about is None else about[2]
        for it in range(self.iterations + 1):
            # D at the corrected position: the Jacobian of h about the current estimate
            if x_i is x_prior and about is not None:
                z_hat, D_full, _ = about  # the estimate is where the caller linearised (no fix moved it)
            else:
                x_full = np.zeros((self.runs, self.space.n))
                x_full[:, self.index] = x_i
                z_hat, D_full = sight.linearise(x_full, nav)
            D, R = measurement_model(self.s, self.design, D_full, R_shot, self.rows)
            y = sight.residual(z, z_hat)
            if x_i is not x_prior:
                y = y + np.einsum("rij,rj->ri", D, x_i - x_prior)
            if it == 0:
                K0, S = kalman.gain(P_prior, D, R)
                d2 = y**2 / np.diagonal(S, axis1=-2, axis2=-1)
                accept = (d2 <= self.threshold) & avail
                accept[fixing] = avail[fixing]  # a fix defines the position: no prior to gate it on
                y = np.where(avail, y, 0.0)
                innovation, nis, D0, S0 = y, np.where(accept, d2, 0.0), D, S
            (Dm, Rm), ym = kalman.select_rows(D, R, accept), y * accept
            # every row accepted on the first pass: the gain just computed is this one
            K = K0 if it == 0 and Dm is D and Rm is R else kalman.gain(P_prior, Dm, Rm)[0]
            if self.mask is not None:
                K = K * self.mask[self.index][:, None]
            x_new = x_prior + np.einsum("rij,rj->ri", K, ym)
            moved = np.abs(x_new[:, :2] - x_i[:, :2]).max()
            x_i = x_new
            if moved < RELINEARISE_M:  # the linearisation point did not move: done
                break
        self.x = x_i
        self.P = kalman.joseph(P_prior, K, Dm, Rm)
        self.revision += 1
        self.fix[fixing] = UNCONFIRMED
        self.confirmations[fixing] = 0
        # a confirmed filter's shots enter the integrity window; a fix's NIS is on the 3 km prior
        confirmed = (self.fix == CONFIRMED)[:, None]
        rejected = avail & ~accept
        self.window.add(innovation, S0, accept & confirmed, D0, K, Dm, Rm, P_prior, gated=rejected & confirmed)
        self.stats.fixes += int(fixing.sum())
        self.streak = np.where(rejected, self.streak + 1, np.where(avail, 0, self.streak))
        self.gated_per_run += rejected
        self.stats.updates += 1
        self.stats.gated += rejected.sum(axis=0)
        self.stats.last_innovation = innovation
        self.stats.last_nis = nis.sum(axis=-1)
        return accept

    def _per_run(self, a) -> np.ndarray:
        """``a`` as a float array (runs,): a view of it when it is one already."""
        a = np.asarray(a, float)
        if a.shape == (self.runs,):
            return a
        return np.full(self.runs, a) if a.ndim == 0 else np.broadcast_to(a, (self.runs,))  # full: cheaper for a scalar

    def _confirm(self, sight: TargetSight, z: np.ndarray, nav: Nav, avail: np.ndarray,
                 about: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> None:
        """Test the shot against an unconfirmed fix: y^T S^-1 y ~ chi2(k) over its k measured
        components, on the prior. Agreeing shots count towards :data:`CONFIRM_SHOTS`; a
        contradicted fix is dropped (its INS covariance re-opened, so this shot fixes anew)."""
        testing = self.fix == UNCONFIRMED
        if about is None:
            x_full = np.zeros((self.runs, self.space.n))
            x_full[:, self.index] = self.x
            about = (*sight.linearise(x_full, nav), sight.covariance(nav))
        z_hat, D_full, R_shot = about
        y = sight.residual(z, z_hat)
        D, R = measurement_model(self.s, self.design, D_full, R_shot, self.rows)
        S = D @ self.P @ np.swapaxes(D, -1, -2) + R
        # components not measured: unit variance and zero innovation, so they add nothing
        off = ~avail
        S = np.where(off[:, :, None] | off[:, None, :], 0.0, S) + np.eye(3) * off[:, :, None]
        y = np.where(avail, y, 0.0)
        d2 = np.einsum("ri,ri->r", y, np.linalg.solve(S, y[..., None])[..., 0])
        k = avail.sum(axis=1)
        limit = np.array(self.confirm_threshold)[k]
        tested = testing & (k > 0)
        contradicted = tested & (d2 > limit)
        agreed = tested & ~contradicted
        self.confirmations[agreed] += 1
        self.fix[agreed & (self.confirmations >= CONFIRM_SHOTS)] = CONFIRMED
        if contradicted.any():
            self._reopen(contradicted, lost=False)
            self.fixes_rejected[contradicted] += 1
            self.stats.fixes_rejected += int(contradicted.sum())

    @property
    def confirmed(self) -> np.ndarray:
        """(runs,) True where the position fix has been confirmed by a following shot."""
        return self.fix == CONFIRMED

    def reacquire(self) -> None:
        """Start again from the INS (every run): its error covariance back to P0, the position to
        be fixed anew and confirmed. For a gap without INS data, where the propagation cannot
        know the trajectory it crossed. The Markov states keep what was learnt of them."""
        self.flush()
        self._reopen(np.ones(self.runs, bool), lost=False)

    def _reopen(self, runs: np.ndarray, lost: bool = True) -> None:
        """Reset the INS-error covariance of ``runs`` to P0 (keeping the estimate), so the next
        measurement is weighed as at the start of the sortie."""
        self.revision += 1
        P = self.P[runs]
        P[:, :7, :] = 0.0
        P[:, :, :7] = 0.0
        P[:, :7, :7] = self._P0_ins
        self.P[runs] = P
        self.streak[runs] = 0
        self.window.exclude(runs)
        self.fix[runs] = NO_FIX  # the next complete shot fixes the position again
        if lost:
            self.reacquired[runs] += 1

    def is_positive_definite(self) -> np.ndarray:
        """(runs,) False where the covariance has lost positive definiteness (divergence)."""
        self.flush()
        ok = np.all(np.isfinite(self.P), axis=(-2, -1))
        try:  # one Cholesky for all runs is the cheap, usual case
            np.linalg.cholesky(self.P if ok.all() else np.where(ok[:, None, None], self.P, np.eye(self.n)))
            return ok
        except np.linalg.LinAlgError:
            return ok & np.all(np.linalg.eigvalsh(np.where(ok[:, None, None], self.P, np.eye(self.n))) > 0, axis=-1)
