"""Linear truth: INS error-state sample paths from the error model itself, as the paper's DARE.

    x_0 ~ N(0, P0),   x_{k+1} = Phi_k x_k + w_k,   w_k ~ N(0, Qd_k)

with Phi_k, Qd_k from :func:`vorcal_link.filters.full_series` for ``truth.model``. The entries
of Qd_k span twenty orders of magnitude (gyro drift vs. baro noise), so a plain Cholesky fails
and a plain eigen-decomposition loses the small states in round-off. :func:`psd_sqrt` therefore
scales Qd to unit diagonal first (a correlation matrix, well conditioned for the 1 s steps) and
takes its Cholesky factor, which is a smooth function of Qd: a seeded sample moves by rounding
when Qd does. The eigen-decomposition, whose eigenvectors turn freely inside a nearly degenerate
eigenspace, is only the fallback for a matrix that is not positive definite on its support.

Also here: the map from an error state to the INS-indicated position, the exact inverse of
:func:`vorcal_link.model.corrected_position`.
"""

from __future__ import annotations

import numpy as np

from vorcal_link import geometry, model
from vorcal_link.config import Scenario
from vorcal_link.filters import full_series
from vorcal_link.trajectory import Trajectory


def psd_sqrt(Q: np.ndarray) -> np.ndarray:
    """L (..., n, n) with L L^T = Q for symmetric positive semi-definite Q (..., n, n).

    Q = S C S with S = diag(sqrt(diag Q)). States of zero variance (zero rows and columns, e.g.
    every state of the interval noise before the first step) are left out: C is factored on the
    support, with the identity standing in elsewhere, and L's rows there are zero. Where C is
    positive definite L = S chol(C), lower triangular; a matrix whose Cholesky fails (rank
    deficient on its support) takes C = V diag(lam) V^T, L = S V diag(sqrt(max(lam, 0))) instead,
    each matrix of the stack on its own.
    """
    Q = np.asarray(Q, float)
    d = np.sqrt(np.clip(np.diagonal(Q, axis1=-2, axis2=-1), 0.0, None))
    support = d > 0
    scale = np.where(support, d, 1.0)
    on = support[..., :, None] & support[..., None, :]
    C = np.where(on, Q / (scale[..., :, None] * scale[..., None, :]), np.eye(Q.shape[-1]))
    try:
        Lc = np.linalg.cholesky(C)
    except np.linalg.LinAlgError:  # some matrix of the stack is not positive definite: one by one
        flat = C.reshape((-1,) + C.shape[-2:])
        Lc = np.stack([_factor(c) for c in flat]).reshape(C.shape)
    return (scale * support)[..., :, None] * Lc


def _factor(C: np.ndarray) -> np.ndarray:
    """F with F F^T = C (n, n): its Cholesky factor, or where C is only semi-definite the
    eigen square root V diag(sqrt(max(lam, 0)))."""
    try:
        return np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        lam, V = np.linalg.eigh(C)
        return V * np.sqrt(np.clip(lam, 0.0, None))[None, :]


def sample_linear_errors(
    s: Scenario, traj: Trajectory, runs: int, rng: np.random.Generator, which: str | None = None
) -> np.ndarray:
    """Error-state sample paths x (runs, K+1, 20) along ``traj`` from the linear model
    (``which`` defaults to ``truth.model``). Vectorised over runs; one loop over time."""
    series = full_series(s, traj, which or s.truth.model)
    K = len(traj) - 1
    L = psd_sqrt(series.Qd)  # (K, 20, 20)
    n = series.n
    x = np.empty((runs, K + 1, n))
    x[:, 0] = rng.standard_normal((runs, n)) @ psd_sqrt(series.P0).T
    w = rng.standard_normal((K, runs, n))
    for k in range(K):
        x[:, k + 1] = x[:, k] @ series.Phi[k].T + w[k] @ L[k].T
    return x


def indicated_position(x: np.ndarray, lat, lon, alt, iterations: int = 4) -> tuple[np.ndarray, ...]:
    """INS-indicated latitude, longitude and baro altitude for error state ``x`` (..., 20) at
    true position (lat, lon, alt).

    The model scales the metric errors with the *indicated* latitude and height
    (lat_true = lat_ins - dr_N / (M(lat_ins) + h_ins), etc.), so the forward map is its
    fixed point: h_ins = h + dh1 + dh2, lat_ins = lat + dr_N / (M(lat_ins) + h_ins) (a contraction
    by ~1e-6 per iteration), lon_ins = lon + dr_E / ((N(lat_ins) + h_ins) cos lat_ins).
    """
    x = np.asarray(x, float)
    ix = model.IDX
    alt_i = alt + x[..., ix["dh1"]] + x[..., ix["dh2"]]
    lat_i = lat + 0.0 * alt_i
    for _ in range(iterations):
        m, _ = geometry.radii(lat_i)
        lat_i = lat + x[..., ix["dr_N"]] / (m + alt_i)
    _, n = geometry.radii(lat_i)
    lon_i = lon + x[..., ix["dr_E"]] / ((n + alt_i) * np.cos(lat_i))
    return lat_i, lon_i, alt_i
