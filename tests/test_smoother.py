"""The compact history and its RTS smoother against filterpy, and the forward steps it rebuilds."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import rts_smoother

from vorcal_link import config, model
from vorcal_link.estimator import ErrorStateFilter, system_matrix_for
from vorcal_link.filters import DESIGNS, process_model
from vorcal_link.smoother import CHUNK, History, Rows, smooth_together

S = config.load()


def _random_run(design, steps: int, seed: int = 0, revisions: bool = False):
    """A filter driven along random kinematics with random (irregular) step lengths, a
    measurement-like covariance update now and then; returns the history and what filterpy
    needs (x, P, Phi, Q per record, Phi/Q built the forward way)."""
    rng = np.random.default_rng(seed)
    f = ErrorStateFilter(S, design)
    h = History(S, design)
    xs, Ps, Fs, Qs = [], [], [], []
    for k in range(steps):
        Phi_r, Q_r = np.eye(f.n), np.zeros((f.n, f.n))
        for _ in range(1 if k % 7 else 2):  # sometimes two segments before a record
            kin = (np.radians(60) + 1e-3 * rng.standard_normal(), *(60 * rng.standard_normal(2)),
                   *rng.standard_normal(2))
            dt = float(rng.choice([1.0, 0.37, 0.63]))
            A = system_matrix_for(S, *kin)
            Phi, Q = process_model(S, design, A, dt)
            Phi_r, Q_r = Phi @ Phi_r, Phi @ Q_r @ Phi.T + Q
            f.propagate_A(A, dt)
            h.add_segment(*kin, dt)
        f.flush()
        if k % 5 == 0:  # shrink P as a measurement would, and move x
            f.P = 0.5 * f.P + 0.5 * np.diag(np.diag(f.P[0])) * 0.1
            f.x = f.x + rng.standard_normal(f.x.shape) * np.sqrt(np.diag(f.P[0]))
            f.revision += 1
        h.add_state(float(k), f.x[0], f.P[0], f.revision if revisions else None)
        xs.append(f.x[0].copy())
        Ps.append(f.P[0].copy())
        Fs.append(Phi_r)
        Qs.append(Q_r)
    return h, np.array(xs), np.array(Ps), np.array(Fs), np.array(Qs)


@pytest.mark.parametrize("name", ["20", "10"])
def test_rebuilt_steps_equal_the_forward_steps(name):
    h, _, _, Fs, Qs = _random_run(DESIGNS[name], 40)
    Phi, Q = h.steps(1, 40)
    np.testing.assert_allclose(Phi, Fs[1:], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Q, Qs[1:], rtol=1e-10, atol=1e-20)


@pytest.mark.parametrize("name", ["20", "12"])
def test_rts_equals_filterpy_rts_smoother(name):
    """Over more than one backward block, so the block joins are exercised too."""
    steps = CHUNK + 150
    h, xs, Ps, Fs, Qs = _random_run(DESIGNS[name], steps, seed=3)
    t, x_s, P4 = h.smooth()
    # filterpy inverts P- as it is (condition number ~1e23 across 3 km and 1e-8 rad/s), so it
    # runs in scaled states x' = T x, with T = diag(P0)^-1/2, where every matrix is well
    # conditioned; the smoother is covariant under the scaling, so unscaling gives the reference
    T = 1.0 / np.sqrt(np.diag(Ps[0]))
    Ti = 1.0 / T
    sx, sP = xs * T, T[:, None] * Ps * T[None, :]
    sF, sQ = T[:, None] * Fs * Ti[None, :], T[:, None] * Qs * T[None, :]
    # filterpy's rts_smoother takes Fs[k], Qs[k] as the step from k to k+1 (ours: into k+1)
    sF, sQ = np.concatenate([sF[1:], sF[:1]]), np.concatenate([sQ[1:], sQ[:1]])
    ref_x, ref_P, _, _ = rts_smoother(sx, sP, sF, sQ)
    ref_x, ref_P = ref_x * Ti, Ti[:, None] * ref_P * Ti[None, :]
    np.testing.assert_array_equal(t, np.arange(steps, dtype=float))
    np.testing.assert_allclose(x_s, ref_x, rtol=1e-9, atol=1e-9 * np.abs(ref_x).max())
    # Ps = P + C (Ps' - P-) C^T subtracts covariances up to 1e9 times the result (3 km prior,
    # centimetre posterior), so the two orders of arithmetic agree to about 1e-5, not 1e-9
    np.testing.assert_allclose(P4, ref_P[:, :4, :4], rtol=2e-5, atol=1e-12)
    # smoothing helps: the position variance is below the filtered one before the end
    assert (P4[:-1, 0, 0] <= Ps[:-1, 0, 0] * (1 + 1e-12)).all()
    assert (P4[: steps // 2, 0, 0] < Ps[: steps // 2, 0, 0]).any()


def test_records_between_anchors_are_rebuilt_as_the_forward_pass_made_them():
    """Only the records an update changed keep x and P; the others are the anchor before them
    propagated again, and the smoother gives what it gives with every record kept."""
    steps = CHUNK + 150
    full, xs, Ps, _, _ = _random_run(DESIGNS["20"], steps, seed=5)
    lean, _, _, _, _ = _random_run(DESIGNS["20"], steps, seed=5, revisions=True)
    assert len(lean.anchors) == 1 + (steps - 1) // 5 and len(full.anchors) == steps
    for lo, hi in ((0, 7), (3, 4), (CHUNK - 3, CHUNK + 9), (steps - 2, steps)):
        x, P = lean.states(lo, hi)
        np.testing.assert_allclose(x, xs[lo:hi], rtol=1e-11, atol=1e-12 * np.abs(xs).max())
        np.testing.assert_allclose(P, Ps[lo:hi], rtol=1e-11, atol=1e-24)
    t_a, x_a, P_a = full.smooth()
    t_b, x_b, P_b = lean.smooth()
    np.testing.assert_array_equal(t_a, t_b)
    np.testing.assert_allclose(x_b, x_a, rtol=1e-9, atol=1e-11 * np.abs(x_a).max())
    np.testing.assert_allclose(P_b, P_a, rtol=1e-6, atol=1e-14)


def test_histories_with_the_same_steps_share_them_and_smooth_as_alone(monkeypatch):
    steps = 2 * CHUNK + 40
    a, _, _, _, _ = _random_run(DESIGNS["20"], steps, seed=7)
    b, _, _, _, _ = _random_run(DESIGNS["20"], steps, seed=7, revisions=True)  # same segments
    c, _, _, _, _ = _random_run(DESIGNS["20"], steps, seed=8)  # other kinematics: its own steps
    alone = [h.smooth() for h in (a, b, c)]
    calls = []
    raw = History._raw_steps
    monkeypatch.setattr(History, "_raw_steps", lambda self, lo, hi: calls.append(self) or raw(self, lo, hi))
    together = smooth_together([a, b, c])
    chunks = -(-(steps - 1) // CHUNK)
    assert len(calls) == 2 * chunks and calls.count(b) == 0  # a's serve b; c computes its own
    for (ta, xa, Pa), (tb, xb, Pb) in zip(alone, together, strict=True):
        np.testing.assert_array_equal(ta, tb)
        np.testing.assert_array_equal(xa, xb)
        np.testing.assert_array_equal(Pa, Pb)


def test_rows_store_in_blocks_and_read_back_across_them():
    r = Rows(3, block=4)
    data = np.arange(30.0).reshape(10, 3)
    for row in data:
        r.append(row)
    np.testing.assert_array_equal(r.all(), data)
    np.testing.assert_array_equal(r.get(3, 9), data[3:9])
    assert r.get(5, 5).shape == (0, 3) and len(r) == 10
    bulk = Rows(3, block=4)  # extend: the same rows as appending them one by one
    bulk.append(data[0])
    bulk.extend(data[1:7])
    bulk.extend(data[7:7])
    bulk.extend(data[7:])
    np.testing.assert_array_equal(bulk.all(), data)


def test_history_memory_is_a_few_kilobytes_per_record():
    h = History(S, DESIGNS["20"])
    per_record = (h.x.width + h.P.width + h.t.width) * 8 + h.segments.width * 8
    assert per_record < 2200  # 20-state: x, upper triangle of P, t, one segment
    assert h.P.width == model.N * (model.N + 1) // 2
