"""Reduced filters on long sorties: what each shipped filter claims against what it achieves.

Reference: the covariance analysis's true sigma_cal (augmented-state method against the full
20-state truth), which a Monte Carlo checks elsewhere (test_montecarlo). With the default
treatment of dropped states every shipped filter's claim holds along a 10-circuit sortie; with
the ``noise`` treatment the 10-state filter's claim falls behind, so the test can fail.
"""

import numpy as np
import pytest

from sim import trajectory
from vorcal_link import analysis, config
from vorcal_link.filters import DESIGNS

CIRCUITS = 10.0


def claimed_over_true(s, names):
    traj = trajectory.generate(s, dt=s.filter.step_s)
    res = analysis.analyse(s, traj, [DESIGNS[n] for n in names])
    out = {}
    for name, r in res.items():
        m = r.measured
        out[name] = r.cal_sigma_post_deg[m] / r.cal_sigma_true_post_deg[m]
    return out


@pytest.fixture(scope="module")
def shipped():
    s = config.load(overrides={"orbit.circuits": CIRCUITS})
    return claimed_over_true(s, ["12", "10"])


@pytest.mark.parametrize("name", ["12", "10"])
def test_every_shipped_reduced_filter_claims_at_least_0_9_of_its_true_sigma(shipped, name):
    ratio = shipped[name]
    assert len(ratio) > 9 * 18  # ten circuits of 30 s updates
    assert ratio.min() >= 0.9, (name, ratio.min(), int(np.argmin(ratio)))


def test_the_noise_treatment_would_fail_this():
    """The same check with dropped states as added noise (the paper-era treatment) fails for the
    10-state filter, so the test above measures something."""
    s = config.load(overrides={"orbit.circuits": CIRCUITS, "filter.reduced_treatment": "noise"})
    assert claimed_over_true(s, ["10"])["10"].min() < 0.8
