"""The covariance analysis' shortcuts give what the plain path gives.

Shortcuts: one discretisation of the whole model shared by the truth and every filter that
carries all the states, and the error covariance alone (not the augmented [x; e]) when the
truth does not feed the error. Plain path: each filter discretises its own model and every
true covariance goes through the augmented state.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim import trajectory
from vorcal_link import analysis, config
from vorcal_link.filters import DESIGNS, filter_series, full_series, gain_mask, state_selection

SETTINGS = {
    "consider, one model": {},
    "noise treatment": {"filter.reduced_treatment": "noise"},
    "drop treatment, paper model in the filter": {"filter.reduced_treatment": "drop", "filter.model": "paper"},
    "consider, GNSS": {"gnss.enabled": True},
}


def scenario(overrides: dict) -> tuple[config.Scenario, trajectory.Trajectory]:
    s = config.load(None, {"orbit.circuits": 1.2, **overrides})
    return s, trajectory.generate(s, dt=s.filter.step_s)


def plain(s, traj, design):
    """Claimed and true covariance the long way round."""
    truth = full_series(s, traj, s.truth.model)
    filt = filter_series(s, traj, design)
    measured = analysis.design_availability(s, traj, design)
    claimed = analysis.filter_covariance(filt, measured, gain_mask(s, design))
    S = state_selection(s, design)
    true = analysis._augmented_covariance(truth, filt, S, claimed.gains, measured)
    return filt, claimed, true


def close(a: np.ndarray, b: np.ndarray) -> None:
    """Equal to rounding: 1e-12 of the largest element of the history at its step."""
    scale = np.max(np.abs(b), axis=tuple(range(1, b.ndim)), keepdims=True)
    assert np.all(np.abs(a - b) <= 1e-12 * scale)


@pytest.mark.parametrize("name", list(SETTINGS))
def test_analysis_equals_the_plain_path(name):
    s, traj = scenario(SETTINGS[name])
    fast = analysis.analyse(s, traj)
    truth = full_series(s, traj, s.truth.model)
    for d in DESIGNS.values():
        filt, claimed, true = plain(s, traj, d)
        r = fast[d.name]
        for a, b in ((r.series.Phi, filt.Phi), (r.series.Qd, filt.Qd), (r.series.D, filt.D), (r.series.R, filt.R)):
            close(a, b)
        close(r.claimed.prior, claimed.prior)
        close(r.claimed.post, claimed.post)
        close(r.true.prior, true.prior)
        close(r.true.post, true.post)
        S = state_selection(s, d)
        shortcut = analysis._decoupled(truth, filt, S, analysis.design_availability(s, traj, d))
        # the shortcut is taken exactly where the filter's model is the truth's on its states
        carries_all = d.name == "20" or s.filter.reduced_treatment == "consider"
        expected = s.filter.model == s.truth.model and carries_all
        assert shortcut == expected


def test_error_budget_equals_the_plain_path():
    """Each source's sigma through the shortcut equals the augmented form's, and they add up."""
    s, traj = scenario({})
    budget = analysis.error_budget(s, traj)
    d = DESIGNS["20"]
    _, claimed, _ = plain(s, traj, d)
    total = analysis.analyse(s, traj, [d])["20"].cal_sigma_true_post_deg
    assert np.allclose(np.sqrt(sum(v**2 for v in budget.values())), total, rtol=1e-9, atol=0)
    truth = full_series(s, traj, s.truth.model)
    filt = filter_series(s, traj, d)
    measured = analysis.design_availability(s, traj, d)
    bearing, rng = traj.bearing_from(analysis.model.Station.from_scenario(s))
    zero = np.zeros_like(truth.P0)
    run = analysis._augmented_covariance(truth, filt, np.eye(truth.n), claimed.gains, measured, P0_truth=zero,
                                         Qd_truth=np.zeros_like(truth.Qd),
                                         R_truth=np.diag([truth.R[0][0, 0], 0.0, 0.0]))
    close(budget["range noise"], analysis.cal_sigma_deg(run.post[:, :2, :2], bearing, rng))


@pytest.mark.parametrize("name", [*SETTINGS, "a transit leg, and epochs without a measurement"])
def test_analysis_at_the_update_epochs_equals_every_step_there(name):
    """Stepping from one epoch to the next on composed transitions (the Monte Carlo's analysis,
    at its update epochs) gives the covariances, gains and sigmas of stepping every 1 s, at
    those epochs: one filter on the truth's arrays, consider filters, reduced filters through
    the augmented state, GNSS rows, a first shot after step 0 (P0 carried to it) and epochs
    where nothing is measured."""
    extra = name not in SETTINGS
    s, traj = scenario({"orbit.transit_s": 45.0} if extra else SETTINGS[name])
    every = analysis.analyse(s, traj)
    shots = epochs = np.flatnonzero(analysis.availability(s, traj).any(axis=1))
    if extra:
        assert shots[0] > 0
        epochs = np.union1d(shots, [shots[0] - 7, shots[3] + 11, len(traj.t) - 1])
    at = analysis.Epochs(epochs, len(traj.t))
    there = analysis.analyse(s, traj, at=at)
    for d in DESIGNS.values():
        a, b = there[d.name], every[d.name]
        np.testing.assert_array_equal(a.t, b.t[epochs])
        np.testing.assert_array_equal(a.available, b.available[epochs])
        for run in ("claimed", "true"):
            for w in ("prior", "post"):
                close(getattr(getattr(a, run), w), getattr(getattr(b, run), w)[epochs])
        for m, k in enumerate(epochs):
            if k in b.claimed.gains:
                close(a.claimed.gains[m][None], b.claimed.gains[k][None])
        assert len(a.claimed.gains) == len(b.claimed.gains)
        for field in ("cal_sigma_prior_deg", "cal_sigma_post_deg", "cal_sigma_true_prior_deg",
                      "cal_sigma_true_post_deg"):
            np.testing.assert_allclose(getattr(a, field), getattr(b, field)[epochs], rtol=1e-9, atol=0)
    # models that share arrays every 1 s share them at the epochs (the stepped-together shortcut needs it)
    seen = [at.series(every[d].series) for d in DESIGNS]
    for ms, d in zip(seen, DESIGNS, strict=True):
        one_s, full = every[d].series, every["20"].series
        assert (ms.Phi is seen[0].Phi) == (one_s.Phi is full.Phi) and (ms.Qd is seen[0].Qd) == (one_s.Qd is full.Qd)
    with pytest.raises(ValueError, match="every measurement"):
        analysis.analyse(s, traj, at=analysis.Epochs(np.setdiff1d(epochs, shots[:1]), len(traj.t)))
