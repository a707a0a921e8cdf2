"""Monte Carlo against the covariance analysis for the aided configurations: a second surveyed
target on alternate shots, and standalone GNSS at 1 Hz with its bias states. Each kind of
measurement comes at its own epochs; the sampled sigma must sit inside chi-square bounds of
the analysis' sigma, and the same bounds must reject a sigma 30 % off."""

import numpy as np
import pytest
import scipy.stats

from sim import montecarlo as mc
from sim.trajectory import generate
from vorcal_link import analysis, config, model
from vorcal_link.filters import DESIGNS, FilterDesign

TARGET = {"targets": [{"name": "R1", "east_m": 3000.0}], "sensors": {"target_cycle": [0, 1]}}
GNSS20 = FilterDesign("20+gnss", model.STATES, uses=("laser", "gnss"))


def variance_inside(samples: np.ndarray, sigma: np.ndarray, p: float) -> np.ndarray:
    """sum(x^2) / sigma^2 ~ chi2(N) for N zero-mean samples of std sigma: inside the two-sided p?"""
    n = samples.shape[0]
    stat = np.sum(samples**2, axis=0) / sigma**2
    return (stat > scipy.stats.chi2.ppf((1 - p) / 2, n)) & (stat < scipy.stats.chi2.ppf((1 + p) / 2, n))


def quarter_epochs(r: mc.McResult, circuits: float) -> list[int]:
    return [int(np.argmin(np.abs(r.circuits - c))) for c in np.linspace(0.25, 1.0, 4) * circuits]


def check(r: mc.McResult, reference: str, circuits: float) -> None:
    m = quarter_epochs(r, circuits)
    checks = []
    for w in ("prior", "post"):
        checks.append((getattr(r, f"err_{w}_deg")[:, m], getattr(r, f"cov_{reference}_{w}_deg")[m]))
        pos = getattr(r, f"pos_sigma_{reference}_{w}_m")[m]
        for axis in (0, 1):
            checks.append((getattr(r, f"pos_err_{w}_m")[:, m, axis], pos[:, axis]))
    p = 1 - 0.01 / sum(len(sig) for _, sig in checks)  # Bonferroni over the family
    for samples, sigma in checks:
        assert variance_inside(samples, sigma, p).all(), np.std(samples, axis=0) / sigma
        assert not variance_inside(samples, 1.3 * sigma, p).any()
        assert not variance_inside(samples, sigma / 1.3, p).any()


@pytest.mark.parametrize("gnss", [False, True], ids=["target", "target+gnss"])
def test_linear_mc_agrees_with_covariance(gnss):
    s = config.from_dict(TARGET).replace(**{"orbit.circuits": 1.0, "sim.seed": 5, "gnss.enabled": gnss})
    d = GNSS20 if gnss else DESIGNS["20"]
    r = mc.run_montecarlo(s, 300, "linear", [d])[d.name]
    if gnss:
        assert len(r.epochs) > 500, "GNSS at 1 Hz: an epoch every second"
    # the 99.99 % gate on consistent data rejects 1e-4 of the measured components, no more
    measured = 300 * analysis.availability(s, generate(s, s.filter.step_s))[r.epochs].sum()
    expected = (1 - s.filter.gate_probability) * measured
    assert r.gated.sum() <= expected + 4 * np.sqrt(expected) + 3, (r.gated.sum(), expected)
    np.testing.assert_allclose(r.cov_claimed_post_deg, r.cov_true_post_deg, rtol=0.15)
    check(r, "true", 1.0)
    # every epoch's run-average NEES inside its band, Bonferroni over the epochs as in check();
    # ">= 95 % inside the 99 % band" allowed none of 19 epochs out, which a consistent filter
    # fails about one seed in six
    p = 1 - 0.01 / len(r.epochs)
    assert r.nees_inside("pos_post", p).all(), (r.nees_bounds("pos_post", p), r.mean_nees("pos_post"))


def test_nonlinear_mc_agrees_with_covariance_with_target_and_gnss():
    """The live EKF on the mechanised INS, laser shots on two targets and simulated GNSS fixes
    (the simulator builds them from the true geodetic position, not from the model)."""
    s = config.from_dict(TARGET).replace(**{"orbit.circuits": 0.5, "sim.seed": 9, "gnss.enabled": True})
    r = mc.run_montecarlo(s, 200, "nonlinear", [GNSS20])[GNSS20.name]
    assert not r.diverged.any()
    check(r, "true", 0.5)
