"""The Monte Carlo's batched shortcuts give what the plain per-item computation gives."""

from __future__ import annotations

import numpy as np

from sim import montecarlo as mc
from sim import trajectory
from vorcal_link import analysis, config
from vorcal_link.filters import full_series


def covariances(rng: np.random.Generator, shape: tuple[int, ...], n: int) -> np.ndarray:
    """Positive-definite covariances spanning orders of magnitude, like a filter's."""
    A = rng.standard_normal(shape + (n, n))
    scale = 10.0 ** rng.uniform(-6, 3, shape + (n,))
    P = A @ np.swapaxes(A, -1, -2) + n * np.eye(n)
    return P * scale[..., :, None] * scale[..., None, :]


def nees_by_solve(e: np.ndarray, P: np.ndarray) -> float:
    return float(e @ np.linalg.solve(P, e))


def test_nees_of_runs_against_a_shared_covariance_per_epoch():
    rng = np.random.default_rng(3)
    runs, M, n = 40, 6, 7
    P = covariances(rng, (M,), n)
    e = rng.standard_normal((runs, M, n)) * np.sqrt(np.diagonal(P, axis1=-2, axis2=-1))
    fast = mc.nees(e, P)  # (runs, M, n) against (M, n, n): the batched products
    general = mc.nees(e, np.broadcast_to(P, (1, M, n, n)))  # the same by broadcasting
    assert fast.shape == (runs, M)
    assert np.allclose(fast, general, rtol=1e-12, atol=0)
    ref = np.array([[nees_by_solve(e[r, m], P[m]) for m in range(M)] for r in range(runs)])
    assert np.allclose(fast, ref, rtol=1e-8, atol=0)


def test_runs_with_their_own_covariance_batched_equal_epoch_by_epoch():
    rng = np.random.default_rng(5)
    runs, M, n = 30, 5, 6
    e_prior, e_post = rng.standard_normal((2, runs, M, n))
    own = []
    for m in range(M):
        idx = np.sort(rng.choice(runs, size=m, replace=False))  # none at epoch 0, more later
        own.append((idx, covariances(rng, (m,), n), covariances(rng, (m,), n)))
    P_shared = covariances(rng, (M,), n)
    acc = mc.chunk_stats(0, e_prior, e_post, P_shared, P_shared, np.zeros((runs, M, 3), bool), own)
    for m, (idx, Pp, Pq) in enumerate(own):
        for r in range(runs):
            j = np.flatnonzero(idx == r)
            for w, e, P in (("prior", e_prior, Pp), ("post", e_post, Pq)):
                Pr = P[j[0]] if j.size else P_shared[m]
                assert np.isclose(acc.nees[f"full_{w}"][r, m], nees_by_solve(e[r, m], Pr), rtol=1e-8)
                assert np.isclose(acc.nees[f"pos_{w}"][r, m], nees_by_solve(e[r, m, :2], Pr[:2, :2]), rtol=1e-8)


def test_truth_drawn_with_shared_transitions_is_the_same_draw():
    s = config.load(None, {"orbit.circuits": 1.1})
    traj = trajectory.generate(s, dt=s.filter.step_s)
    epochs = np.flatnonzero(analysis.availability(s, traj).any(axis=1))
    series = full_series(s, traj, s.truth.model)
    given = mc.interval_transitions(series.Phi, series.Qd, epochs)
    a = mc.linear_sortie(s, traj, epochs, 50, np.random.default_rng(9), series=series)
    b = mc.linear_sortie(s, traj, epochs, 50, np.random.default_rng(9), series=series, transitions=given)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
