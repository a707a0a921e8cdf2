"""vorcal_link.chisquare against scipy."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.special

from vorcal_link import chisquare


def test_chi_square_quantile_matches_scipy():
    for dof in (1, 2, 3, 4, 7, 20, 60, 199, 200, 201, 1000, 2000, 12000, 20000, 200000):
        for q in (1e-12, 1e-6, 1e-4, 0.005, 0.05, 0.3, 0.5, 0.9, 0.995, 1 - 1e-6):
            assert chisquare.chi2_isf(q, dof) == pytest.approx(scipy.special.chdtri(dof, q), rel=1e-12), (dof, q)
    assert chisquare.chi2_isf(0.0, 3) == np.inf
    assert chisquare.chi2_isf(1.0, 3) == 0.0
    assert np.isnan(chisquare.chi2_isf(1.5, 3))
