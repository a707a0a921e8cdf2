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

from collections import deque
from dataclasses import dataclass

import numpy as np

WINDOW_SHOTS = 10
"""Shots in the window: 30 s apart, five minutes of innovations."""


@dataclass
class _Shot:
    y: np.ndarray  # (runs, m) innovation, zero where not counted
    S: np.ndarray  # (runs, m, m) its covariance on the prior
    counted: np.ndarray  # (runs, m) components that enter the statistic
    G: np.ndarray  # (runs, n, m) Cov(current error, y)
    cross: list[np.ndarray]  # Cov(y, y_j) (runs, m, m_j) with each earlier shot j still in the window


class InnovationWindow:
    """The last :data:`WINDOW_SHOTS` shots of a filter (all runs at once) and their joint NIS."""

    def __init__(self, runs: int, size: int = WINDOW_SHOTS):
        self.shots: deque[_Shot] = deque()
        self.runs, self.size = runs, size

    def transition(self, Phi: np.ndarray) -> None:
        """The error moved by Phi (n, n) or (runs, n, n): G <- Phi G."""
        for sh in self.shots:
            sh.G = Phi @ sh.G

    def correct(self, K: np.ndarray, D: np.ndarray) -> None:
        """An update with gain K (runs, n, m') on rows D (runs, m', n): G <- (I - K D) G."""
        for sh in self.shots:
            sh.G = sh.G - K @ (D @ sh.G)

    def add(self, y, S, counted, D, K, Dm, Rm, P_prior) -> None:
        """Shot k: its innovation y (runs, m) with covariance S on the prior, the Jacobian D it was
        taken with, and the update that followed (gain K on the accepted rows Dm, Rm of the prior
        P_prior). Call instead of :meth:`correct` for this update."""
        cross = [D @ sh.G for sh in self.shots]
        self.correct(K, Dm)
        KDm = K @ Dm
        G = P_prior @ np.swapaxes(Dm, -1, -2) - KDm @ P_prior @ np.swapaxes(Dm, -1, -2) - K @ Rm
        self.shots.append(_Shot(np.where(counted, y, 0.0), S, counted.copy(), G, cross))
        while len(self.shots) > self.size:
            self.shots.popleft()
            for i, sh in enumerate(self.shots):  # shot i reaches back at most to shot 0
                if len(sh.cross) > i:
                    sh.cross.pop(0)

    def exclude(self, runs: np.ndarray) -> None:
        """Leave ``runs`` (bool (runs,)) out of every shot now in the window (a re-opened filter)."""
        for sh in self.shots:
            sh.counted[runs] = False
            sh.y[runs] = 0.0

    def clear(self) -> None:
        self.shots.clear()

    def stacked(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The window's innovations Y (runs, M) in time order, their joint covariance Sigma
        (runs, M, M) and the mask (runs, M) of the components that count."""
        runs = self.runs
        sizes = [sh.y.shape[1] for sh in self.shots]
        start = np.concatenate([[0], np.cumsum(sizes)])
        total = int(start[-1])
        Sigma = np.zeros((runs, total, total))
        for k, sh in enumerate(self.shots):
            a, b = start[k], start[k + 1]
            Sigma[:, a:b, a:b] = sh.S
            first = k - len(sh.cross)  # the earliest shot its cross terms still reach
            for j, C in enumerate(sh.cross, first):
                c, d = start[j], start[j + 1]
                Sigma[:, a:b, c:d] = C
                Sigma[:, c:d, a:b] = np.swapaxes(C, -1, -2)
        Y = np.concatenate([sh.y for sh in self.shots], axis=1)
        on = np.concatenate([sh.counted for sh in self.shots], axis=1)
        return Y, Sigma, on

    def statistic(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per run: Y^T Sigma^-1 Y over the counted components of the window, its degrees of
        freedom (the number of those components) and the number of shots that count.
        Components not counted get unit variance, no correlation and zero innovation, so they
        add nothing."""
        if not self.shots:
            return np.zeros(self.runs), np.zeros(self.runs, int), np.zeros(self.runs, int)
        Y, Sigma, on = self.stacked()
        total = Y.shape[1]
        off = ~on
        Sigma = np.where(off[:, :, None] | off[:, None, :], 0.0, Sigma) + np.eye(total) * off[:, :, None]
        nis = np.einsum("ri,ri->r", Y, np.linalg.solve(Sigma, Y[..., None])[..., 0])
        shots = np.stack([sh.counted.any(axis=1) for sh in self.shots], axis=1).sum(axis=1)
        return nis, on.sum(axis=1), shots
