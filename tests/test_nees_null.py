"""The null distribution docs/FILTERS.md judges the per-epoch NEES criterion by
(scripts/nees_tails.py): the fraction of update epochs whose run-average NEES lies in its 99 %
band, for a filter whose NEES is exactly chi-square with a given epoch-to-epoch correlation.
Checked against the two closed forms: independent epochs (binomial) and one common value."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
from scipy.stats import binom, chi2, norm

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("nees_tails", ROOT / "scripts" / "nees_tails.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_band_fraction_null_matches_the_binomial_for_independent_epochs():
    """C = I: the number of epochs outside the band is Binomial(M, 0.01)."""
    M, draws = 38, 200_000
    r = _script().band_fraction_null(np.eye(M), draws, np.random.default_rng(3))
    p_below = binom.sf(int(np.floor(0.05 * M)), M, 0.01)  # more than 5 % of M outside
    se = np.sqrt(p_below * (1 - p_below) / draws)
    assert abs(r["p_below_95"] - p_below) < 4 * se
    assert abs(r["p_all_inside"] - 0.99**M) < 4 * np.sqrt(0.99**M * (1 - 0.99**M) / draws)
    # simultaneous band: P(max |z| <= c) = (1 - 2 Phi(-c))^M = 0.99
    assert abs(r["simultaneous_z99"] - norm.isf((1 - 0.99 ** (1 / M)) / 2)) < 0.05


def test_band_fraction_null_with_one_common_value_is_all_or_nothing():
    """C = 1 (every epoch the same value): all in or all out, all in with probability 0.99."""
    M, draws = 38, 100_000
    r = _script().band_fraction_null(np.ones((M, M)), draws, np.random.default_rng(4))
    assert abs(r["p_all_inside"] - 0.99) < 4 * np.sqrt(0.99 * 0.01 / draws)
    assert abs(r["p_below_95"] - 0.01) < 4 * np.sqrt(0.99 * 0.01 / draws)
    assert abs(r["simultaneous_z99"] - norm.isf(0.005)) < 0.05


def test_draw_z_is_the_band_test():
    """An epoch's z-score is inside +-Phi^-1(0.995) exactly when its run average is inside the
    Monte Carlo's chi2(N dof) / N band (sim.montecarlo.nees_bounds)."""
    from sim.montecarlo import nees_bounds

    mod = _script()
    runs, n, M = 400, 20, 6
    rng = np.random.default_rng(5)
    lo, hi = nees_bounds(runs, n)
    means = np.array([lo * 0.999, lo * 1.001, n, hi * 0.999, hi * 1.001, n * 1.2])
    # per-run NEES whose run averages are those means: chi2 draws rescaled per epoch
    q = rng.chisquare(n, (runs, M))
    q *= means / q.mean(axis=0)
    z, _ = mod.draw_z(q, n)
    inside = np.abs(z) <= norm.ppf(0.995)
    assert inside.tolist() == [False, True, True, True, False, False]
    assert np.allclose(z[2], norm.ppf(chi2.cdf(n * runs, runs * n)))
