"""Kalman filter steps, vectorised over any leading axes (Monte-Carlo runs, filters).

The same two functions serve the live filter (one run), the covariance analysis (covariance
only) and the batched Monte Carlo, so there is one implementation of the filter equations.
"""

from __future__ import annotations

import numpy as np


def predict(x: np.ndarray | None, P: np.ndarray, Phi: np.ndarray, Qd: np.ndarray):
    """x <- Phi x; P <- Phi P Phi^T + Qd."""
    P = Phi @ P @ np.swapaxes(Phi, -1, -2) + Qd
    if x is None:
        return None, P
    return np.einsum("...ij,...j->...i", Phi, x), P


def gain(P: np.ndarray, D: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kalman gain K = P D^T S^-1 and innovation covariance S = D P D^T + R."""
    PDt = P @ np.swapaxes(D, -1, -2)
    S = D @ PDt + R
    K = np.swapaxes(np.linalg.solve(S, np.swapaxes(PDt, -1, -2)), -1, -2)
    return K, S


def select_rows(D: np.ndarray, R: np.ndarray, available: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """D and R with the unavailable rows (``available`` (..., m) False) taken out of the update.

    The row of D is zeroed and R's cross terms with it too, so S is block-diagonal in it and
    the gain column it gets, P D_i^T / R_ii, is exactly zero: the same update as with the row
    deleted, at fixed shapes (vectorised over runs whose rows differ).
    """
    if available.all():
        return D, R
    a = available.astype(float)
    D = D * a[..., :, None]
    pair = a[..., :, None] * a[..., None, :]
    eye = np.eye(R.shape[-1], dtype=bool)
    return D, np.where(eye, R, R * pair)


def joseph(P: np.ndarray, K: np.ndarray, D: np.ndarray, R: np.ndarray) -> np.ndarray:
    """P <- (I - K D) P (I - K D)^T + K R K^T, valid for any gain K, optimal or not."""
    n = P.shape[-1]
    IKD = np.eye(n) - K @ D
    P = IKD @ P @ np.swapaxes(IKD, -1, -2) + K @ R @ np.swapaxes(K, -1, -2)
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def gate_threshold(probability: float, dof: int = 1) -> float:
    """Chi-square value that a consistent normalised innovation exceeds with 1 - probability."""
    from .chisquare import chi2_isf  # the inverse survival function, without importing scipy

    return chi2_isf(1.0 - probability, dof) if probability > 0 else np.inf


def gated_update(x, P, y, D, R, threshold: float, gain_mask: np.ndarray | None = None):
    """Measurement update with per-component innovation gating.

    Each component i of the innovation y is tested alone: y_i^2 / S_ii > threshold rejects it
    (an outlier in range leaves the angles in). A rejected component gets a zero row in D and
    a zero innovation, which gives it exactly zero gain. ``gain_mask`` (n,) zeroes the gain of
    Schmidt "consider" states. Returns x, P, the accepted mask (..., m) and the normalised
    innovation squared of the accepted components.
    """
    K, S = gain(P, D, R)
    d2 = y**2 / np.diagonal(S, axis1=-2, axis2=-1)
    accept = d2 <= threshold
    if not accept.all():
        D = D * accept[..., :, None]
        y = y * accept
        K, S = gain(P, D, R)
    if gain_mask is not None:
        K = K * gain_mask[:, None]
    x = x + np.einsum("...ij,...j->...i", K, y)
    P = joseph(P, K, D, R)
    return x, P, accept, np.where(accept, d2, 0.0)
