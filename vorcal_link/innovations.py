"""The joint normalised innovation squared of the last few laser shots, cross-shot terms included.

A consistent filter's stacked innovations Y = [y_1 .. y_W] over a window of shots are zero-mean
Gaussian with a covariance Sigma the filter itself can compute, and Y^T Sigma^-1 Y ~ chi2(dim Y).
Two shortcuts make that statistic wrong:

* summing y_i^2 / S_ii over the components of one shot: its mean is right, but range and
  elevation share the height error, so the sum spreads wider than chi2;
* treating the shots as independent: true only for an optimal filter. A Schmidt (consider)
  filter never corrects its consider states, so their error (a 25 m baro datum) enters every
  innovation of the window alike, and the innovations are correlated from shot to shot.

Sigma's blocks follow from the error e = x - x_hat:

    S_kk = D_k P_k D_k^T + R_k                         (the update's own S)
    Cov(y_k, y_j) = D_k G_j,  G_j = Cov(e_k^-, y_j) for j < k

where G_j starts after shot j as Cov(e_j^+, y_j) = (I - K_j D_j) P_j D_j^T - K_j R_j (zero for the
optimal gain, the masked rows of P D^T for a consider filter), is carried by every transition
(G <- Phi G) and by every later update of any sensor (G <- (I - K D) G, as e^+ = (I - K D) e - K v).
"""

from __future__ import annotations

import math
from itertools import accumulate

import numpy as np

from .kalman import gate_threshold

WINDOW_SHOTS = 10
"""Shots in the window: 30 s apart, five minutes of innovations."""
NIS_WINDOW_P = 0.999
"""Two-sided probability of the windowed-NIS bounds: a consistent filter is flagged about once
in a thousand windows."""
NIS_WINDOW_MIN_SHOTS = 5
"""Confirmed shots in the window before its NIS is tested."""


class InnovationWindow:
    """The last :data:`WINDOW_SHOTS` shots of a filter (all runs at once) and their joint NIS.

    Kept stacked, oldest shot first: the innovations Y (runs, M), the components that count
    (runs, M), Sigma (runs, M, M) and G (runs, n, M), one column per component, so a transition
    or an update is one product for the whole window."""

    def __init__(self, runs: int, size: int = WINDOW_SHOTS):
        self.runs, self.size = runs, size
        self.sizes: list[int] = []  # components per shot in the window
        self.Y = np.zeros((runs, 0))
        self.on = np.zeros((runs, 0), bool)
        self.gated = np.zeros((runs, 0), bool)  # components the gate rejected, of confirmed shots
        self.Sigma = np.zeros((runs, 0, 0))
        self.G: np.ndarray | None = None

    @property
    def shots(self) -> int:
        return len(self.sizes)

    def transition(self, Phi: np.ndarray) -> None:
        """The error moved by Phi (n, n) or (runs, n, n): G <- Phi G."""
        if self.sizes:
            self.G = Phi @ self.G

    def correct(self, K: np.ndarray, D: np.ndarray) -> None:
        """An update with gain K (runs, n, m') on rows D (runs, m', n): G <- (I - K D) G."""
        if self.sizes:
            self.G = self.G - K @ (D @ self.G)

    def add(self, y, S, counted, D, K, Dm, Rm, P_prior, gated=None) -> None:
        """Shot k: its innovation y (runs, m) with covariance S on the prior, the Jacobian D it was
        taken with, and the update that followed (gain K on the accepted rows Dm, Rm of the prior
        P_prior). ``counted`` are the components in the NIS, ``gated`` (runs, m) those the gate
        rejected (they are not in the NIS: see :meth:`gated_count`). Call instead of
        :meth:`correct` for this update."""
        runs, m = y.shape
        if self.G is None:
            self.G = np.zeros((runs, P_prior.shape[-1], 0))
        C = D @ self.G  # (runs, m, M): Cov(y_k, each earlier component)
        self.correct(K, Dm)
        PDt = P_prior @ np.swapaxes(Dm, -1, -2)
        Gk = PDt - K @ (Dm @ PDt) - K @ Rm  # Cov(e_k^+, y_k) = (I - K D) P D^T - K R
        M = self.Y.shape[1]
        Sigma = np.empty((runs, M + m, M + m))
        Sigma[:, :M, :M] = self.Sigma
        Sigma[:, M:, :M] = C
        Sigma[:, :M, M:] = np.swapaxes(C, -1, -2)
        Sigma[:, M:, M:] = S
        self.Sigma = Sigma
        self.Y = np.concatenate([self.Y, np.where(counted, y, 0.0)], axis=1)
        self.on = np.concatenate([self.on, counted], axis=1)
        self.gated = np.concatenate([self.gated, np.zeros_like(counted) if gated is None else gated], axis=1)
        self.G = np.concatenate([self.G, Gk], axis=2)
        self.sizes.append(m)
        if len(self.sizes) > self.size:
            drop = self.sizes.pop(0)
            self.Y, self.on, self.gated = self.Y[:, drop:], self.on[:, drop:], self.gated[:, drop:]
            self.Sigma, self.G = self.Sigma[:, drop:, drop:], self.G[:, :, drop:]

    def exclude(self, runs: np.ndarray) -> None:
        """Leave ``runs`` (bool (runs,)) out of the NIS of every shot now in the window (a re-opened
        filter: its innovations were taken about a state it has dropped). Their gated components
        stay: they are evidence about the filter's model, not about the dropped state."""
        self.on[runs] = False
        self.Y[runs] = 0.0

    def gated_count(self) -> tuple[np.ndarray, np.ndarray]:
        """Per run: the components of the window the gate rejected, and those it tested (counted
        or rejected). The NIS leaves a rejected component out, so a filter that believes a sensor
        far better than it is gates its shots and keeps a normal NIS on the few that pass; the
        count is what shows it (a consistent filter rejects a component with 1 - gate_probability)."""
        return self.gated.sum(axis=1), (self.on | self.gated).sum(axis=1)

    def stacked(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The window's innovations Y (runs, M) in time order, their joint covariance Sigma
        (runs, M, M) and the mask (runs, M) of the components that count."""
        return self.Y, self.Sigma, self.on

    def statistic(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per run: Y^T Sigma^-1 Y over the counted components of the window, its degrees of
        freedom (the number of those components) and the number of shots that count.
        Components not counted get unit variance, no correlation and zero innovation, so they
        add nothing."""
        if not self.sizes:
            return np.zeros(self.runs), np.zeros(self.runs, int), np.zeros(self.runs, int)
        Y, on = self.Y, self.on
        Sigma = self.Sigma
        if not on.all():
            off = ~on
            Sigma = np.where(off[:, :, None] | off[:, None, :], 0.0, Sigma) + np.eye(Y.shape[1]) * off[:, :, None]
        nis = np.einsum("ri,ri->r", Y, np.linalg.solve(Sigma, Y[..., None])[..., 0])
        first = list(accumulate(self.sizes[:-1], initial=0))  # each shot's first column
        shots = (np.add.reduceat(on, first, axis=1) > 0).sum(axis=1)
        return nis, on.sum(axis=1), shots



def gated_tail(gated: int, tested: int, gate_probability: float) -> float:
    """P(at least ``gated`` of ``tested`` components rejected) for a consistent filter, each
    component rejected alone with 1 - gate_probability: the binomial upper tail."""
    q = 1.0 - gate_probability
    if gated <= 0:
        return 1.0
    if q <= 0.0:
        return 0.0
    return max(0.0, 1.0 - sum(math.comb(tested, k) * q**k * (1.0 - q) ** (tested - k) for k in range(gated)))


def inconsistent(window: InnovationWindow, gate_probability: float,
                 statistic: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Per run: is the window evidence that the filter is wrong? Either test:

    * its joint NIS outside the two-sided NIS_WINDOW_P bounds of chi2(dof), once the window
      holds NIS_WINDOW_MIN_SHOTS confirmed shots;
    * more than one component rejected by the gate, with a binomial tail below
      (1 - NIS_WINDOW_P) / 2, at any shot: a filter that believes a sensor far better than it
      is gates most of its shots, and the few that pass keep the NIS normal. One rejection is a
      glitch; with the 0.9999 gate two in ten shots already fail the test.

    ``statistic`` is ``window.statistic()`` when the caller has it.
    """
    nis, dof, shots = window.statistic() if statistic is None else statistic
    gated, tested = window.gated_count()
    out = np.zeros(window.runs, bool)
    for r in np.flatnonzero((shots >= NIS_WINDOW_MIN_SHOTS) & (dof > 0)):
        d = int(dof[r])
        out[r] = not gate_threshold((1 - NIS_WINDOW_P) / 2, d) <= nis[r] <= gate_threshold((1 + NIS_WINDOW_P) / 2, d)
    for r in np.flatnonzero(~out & (gated > 1)):
        out[r] = gated_tail(int(gated[r]), int(tested[r]), gate_probability) < (1 - NIS_WINDOW_P) / 2
    return out
