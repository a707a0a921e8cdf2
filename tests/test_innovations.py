"""The integrity window's joint NIS: its covariance against a brute-force linear map, and its
distribution on the live EKF of the shipped defaults against chi-square (nonlinear truth)."""

import numpy as np
import pytest
from scipy.stats import chi2, kstest

from sim import montecarlo as mc
from sim.sortie import simulate
from vorcal_link import kalman
from vorcal_link.config import Scenario
from vorcal_link.estimator import ErrorStateFilter
from vorcal_link.filters import DESIGNS, filter_series
from vorcal_link.innovations import InnovationWindow


def _psd(rng, n, scale=1.0):
    a = rng.normal(size=(n, n))
    return scale * (a @ a.T + n * np.eye(n))


def test_window_covariance_equals_the_brute_force_linear_map():
    """A 5-state linear system, 2-component shots, a consider state (zero gain), a gated
    component, a second sensor updating between shots, a window shorter than the sortie (so
    shots leave it) and one run re-opened. The error is a linear map E of every random source
    (initial error, process and measurement noises); the stacked innovations are B xi with
    B rows D_k E_k^- + (noise), so their covariance B Cov(xi) B^T is exact and knows nothing of G."""
    rng = np.random.default_rng(4)
    n, m, runs, shots, size = 5, 2, 2, 7, 4
    Phi = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    Q, R, R2 = _psd(rng, n, 0.01), _psd(rng, m, 0.5), _psd(rng, 1, 0.3)
    mask = np.array([1, 1, 1, 1, 0.0])  # the last state is considered, never corrected
    P0 = _psd(rng, n)
    w = InnovationWindow(runs, size)
    P = np.broadcast_to(P0, (runs, n, n)).copy()
    # brute force: E (runs, n, sources), sources appended as they appear, with their covariance
    E = np.broadcast_to(np.eye(n), (runs, n, n)).copy()
    cov_blocks = [P0]
    rows: list[list[np.ndarray]] = [[] for _ in range(runs)]  # B rows of each counted component

    def grow(k):  # new independent sources: every map gets zero columns for them
        nonlocal E
        E = np.concatenate([E, np.zeros((runs, n, k))], axis=2)
        for r in range(runs):
            rows[r] = [None if b is None else np.concatenate([b, np.zeros(k)]) for b in rows[r]]

    for k in range(shots):
        P = Phi @ P @ Phi.T + Q
        w.transition(Phi)
        grow(n)
        E = Phi @ E
        E[:, :, -n:] += np.eye(n)
        cov_blocks.append(Q)
        D = rng.normal(size=(runs, m, n))
        S = D @ P @ np.swapaxes(D, -1, -2) + R
        accept = np.ones((runs, m), bool)
        if k == 3:
            accept[1, 0] = False  # run 1 gates its first component
        Dm, Rm = kalman.select_rows(D, np.broadcast_to(R, (runs, m, m)), accept)
        K, _ = kalman.gain(P, Dm, Rm)
        K = K * mask[:, None]
        grow(m)
        cov_blocks.append(R)
        V = np.zeros((runs, m, E.shape[2]))
        V[:, :, -m:] = np.eye(m)
        B = D @ E + V  # y_k = D e^- + v
        if k == 5:
            w.exclude(np.array([True, False]))  # run 0 re-opened: what came before no longer counts
            for b in range(len(rows[0])):
                rows[0][b] = None
        w.add(rng.normal(size=(runs, m)), S, accept, D, K, Dm, Rm, P)
        for r in range(runs):
            rows[r] += [B[r, i] if accept[r, i] else None for i in range(m)]
            rows[r] = rows[r][-size * m:]
        E = E - K @ (Dm @ E) - K @ V
        P = kalman.joseph(P, K, Dm, Rm)
        # a second sensor between shots (optimal gain on its one row): the window only corrects
        D2 = rng.normal(size=(runs, 1, n))
        K2, _ = kalman.gain(P, D2, np.broadcast_to(R2, (runs, 1, 1)))
        grow(1)
        cov_blocks.append(R2)
        V2 = np.zeros((runs, 1, E.shape[2]))
        V2[:, :, -1] = 1.0
        w.correct(K2, D2)
        E = E - K2 @ (D2 @ E) - K2 @ V2
        P = kalman.joseph(P, K2, D2, np.broadcast_to(R2, (runs, 1, 1)))
    from scipy.linalg import block_diag

    C = block_diag(*cov_blocks)
    np.testing.assert_allclose(E @ C @ np.swapaxes(E, -1, -2), P, rtol=1e-9, atol=1e-9)  # the map is the filter's
    _, Sigma, on = w.stacked()
    assert on.sum(axis=1).tolist() == [2 * m, size * m - 1]
    for r in range(runs):
        assert [b is not None for b in rows[r]] == on[r].tolist()
        Bc = np.array([b for b in rows[r] if b is not None])
        sel = np.flatnonzero(on[r])
        np.testing.assert_allclose(Sigma[r][np.ix_(sel, sel)], Bc @ C @ Bc.T, rtol=1e-9, atol=1e-9)
    # with the consider state the shots are correlated: the cross blocks are not zero
    assert np.abs(Sigma[1, :m, m:2 * m]).max() > 1e-3


@pytest.fixture(scope="module")
def window_statistics():
    """The live EKF of each shipped filter on 120 sorties of the mechanised INS (the default two circuits):
    the window statistic after every shot."""
    s = Scenario().replace(**{"sim.seed": 31})
    runs = 120
    data = simulate(s, runs, np.random.default_rng(31), truth="nonlinear")
    out = {}
    for name, d in DESIGNS.items():
        fs = filter_series(s, data.traj, d)
        Phi, Qd = mc.interval_transitions(fs.Phi, fs.Qd, data.epochs)
        f = ErrorStateFilter(s, d, runs=runs)
        stats = []
        for m, k in enumerate(data.epochs):
            f.propagate_with(Phi[m], Qd[m])
            f.update(data.z[:, m], data.lat[:, k], data.lon[:, k], data.alt[:, k])
            stats.append(f.window.statistic())
        out[name] = [np.stack([st[i] for st in stats], axis=1) for i in range(3)]
    return out


@pytest.mark.parametrize("name", list(DESIGNS))
def test_window_nis_is_chi_square_on_the_shipped_filters(window_statistics, name):
    """Over independent runs, the statistic at a given shot is chi2(dof): its chi-square
    probability is uniform (Kolmogorov-Smirnov at two shots whose windows do not overlap), its
    mean and variance are those of chi2. Summing y_i^2 / S_ii instead, or leaving out the
    consider filters' cross-shot terms, spreads it wider than chi2 and makes the 0.999 bounds
    fire several times too often."""
    nis, dof, shots = window_statistics[name]
    for m in (12, 30):
        assert (shots[:, m] == 10).mean() > 0.95
        ok = shots[:, m] == 10
        u = chi2.cdf(nis[ok, m], dof[ok, m])
        assert kstest(u, "uniform").pvalue > 1e-3, (name, m)
        z = nis[ok, m] / dof[ok, m]
        k = int(dof[ok, m].mean())
        n = ok.sum()
        lo, hi = chi2.ppf([0.0005, 0.9995], n * k) / (n * k)
        assert lo <= z.mean() <= hi, (name, m, z.mean())
        # var(chi2(k) / k) = 2 / k; the sample variance of n draws within a generous 2x either way
        assert 0.5 < z.var(ddof=1) / (2 / k) < 2.0, (name, m, z.var(ddof=1) * k / 2)
    # the tails, pooled over every full window (correlated within a run, so only the expected
    # fraction is exact: 1 %): leaving out the consider filters' cross-shot terms puts 2.4-2.8 %
    # of these windows outside their 99 % band, the joint statistic 0.4-0.6 %
    full = shots == 10
    u = chi2.cdf(nis[full], dof[full])
    assert np.mean((u < 0.005) | (u > 0.995)) < 0.02, name


def test_gated_tail_is_the_binomial_upper_tail():
    from scipy.stats import binom

    from vorcal_link.innovations import gated_tail

    for g, n, p in [(1, 30, 0.9999), (2, 30, 0.9999), (3, 12, 0.99), (5, 30, 0.9), (0, 30, 0.9999)]:
        assert gated_tail(g, n, p) == pytest.approx(binom.sf(g - 1, n, 1 - p), rel=1e-9, abs=1e-15)


def _window_with(gated_per_shot: list[int], runs: int = 1) -> InnovationWindow:
    """A window of 1-state shots with unit innovations and variances (NIS = dof, well inside its
    bounds), ``gated_per_shot[k]`` of shot k's 3 components rejected by the gate."""
    w = InnovationWindow(runs)
    n = 1
    for g in gated_per_shot:
        gated = np.zeros((runs, 3), bool)
        gated[:, :g] = True
        counted = ~gated
        y = np.where(counted, 1.0, 0.0)
        S = np.broadcast_to(np.eye(3), (runs, 3, 3))
        D = np.zeros((runs, 3, n))
        w.add(y, S, counted, D, np.zeros((runs, n, 3)), D, S, np.ones((runs, n, n)), gated=gated)
    return w


def test_a_window_that_gated_twice_is_inconsistent_even_with_a_normal_nis():
    """One rejection is a glitch; two in the window are a filter that believes a sensor better
    than it is (the pipeline's sortie of that case: tests/test_gaps.py). Re-opening the filter
    leaves the NIS but keeps the rejections."""
    from vorcal_link.innovations import inconsistent

    p = Scenario().filter.gate_probability
    assert not inconsistent(_window_with([0] * 10), p)[0]
    assert not inconsistent(_window_with([0, 1] + [0] * 8), p)[0]
    assert inconsistent(_window_with([0, 1, 0, 1] + [0] * 6), p)[0]
    assert inconsistent(_window_with([1, 1]), p)[0]  # before the NIS is tested (five shots)
    assert not inconsistent(_window_with([1] + [0] * 10 + [1]), p)[0]  # the first has left the window
    w = _window_with([1, 0, 1])
    w.exclude(np.array([True]))
    assert inconsistent(w, p)[0]
    assert w.statistic()[1][0] == 0  # nothing left in the NIS
