"""The oracle of scripts/consistency_by_state.py and scripts/nees_tails.py (laser Jacobian rows at
the true state) must reach the filter's update: the update asks for h and D through
``linearise``, and an oracle that only replaced ``jacobian`` silently changed nothing."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

from vorcal_link import config, model
from vorcal_link.estimator import ErrorStateFilter
from vorcal_link.filters import DESIGNS
from vorcal_link.measurements import Nav, TargetSight

ROOT = Path(__file__).resolve().parents[1]


def _truth_jacobian():
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        path = ROOT / "scripts" / "consistency_by_state.py"
        spec = importlib.util.spec_from_file_location("consistency_by_state", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    return mod.TruthJacobian


def _geometry(s, runs: int):
    """Two aircraft positions on the orbit, 10 km north and 10 km east of the station, 1 km up."""
    st = model.Station.from_scenario(s)
    r = s.earth.radius_m
    lat = st.lat + np.array([10e3, 0.0])[:runs] / r
    lon = st.lon + np.array([0.0, 10e3])[:runs] / (r * np.cos(st.lat))
    return Nav(lat, lon, np.full(runs, st.alt + 1000.0))


def test_range_row_is_taken_at_the_true_state_in_linearise_and_jacobian():
    s = config.load()
    sight = TargetSight.from_scenario(s)
    oracle = _truth_jacobian()(sight, [0])
    nav = _geometry(s, 2)
    x = np.zeros((2, sight.space.n))
    x_true = x.copy()
    x_true[:, :2] = [[400.0, -300.0], [-250.0, 500.0]]  # hundreds of metres of cross range
    oracle.x_true = x_true
    z_hat, D = oracle.linearise(x, nav)
    D_est, D_true = sight.jacobian(x, nav), sight.jacobian(x_true, nav)
    assert np.abs(D_true[:, 0, :2] - D_est[:, 0, :2]).max() > 1e-3  # the rows differ: the test can fail
    np.testing.assert_array_equal(D[:, 0], D_true[:, 0])
    np.testing.assert_array_equal(D[:, 1:], D_est[:, 1:])
    np.testing.assert_array_equal(z_hat, sight.evaluate(x, nav))
    np.testing.assert_array_equal(oracle.jacobian(x, nav), D)


def test_the_oracle_changes_the_filters_update():
    """Same prior, same shot: the filter with the oracle ends elsewhere; with the true state equal
    to the estimate's linearisation point it ends where the plain filter does."""
    s = config.load()
    nav = _geometry(s, 1)
    plain, with_oracle, neutral = (ErrorStateFilter(s, DESIGNS["20"]) for _ in range(3))
    TruthJacobian = _truth_jacobian()
    for f in (plain, with_oracle, neutral):
        f.update(np.array([[10049.0, np.radians(90.0), np.radians(-5.7)]]), nav.lat, nav.lon, nav.alt)
    with_oracle.sights[0] = TruthJacobian(with_oracle.sights[0], [0])
    neutral.sights[0] = TruthJacobian(neutral.sights[0], [0])
    x_true = np.zeros((1, 20))
    x_true[0, :2] = plain.x[0, :2] + [300.0, -300.0]
    with_oracle.sights[0].x_true = x_true
    full = np.zeros((1, 20))
    full[:, plain.index] = plain.x
    neutral.sights[0].x_true = full
    shot = plain.sights[0].evaluate(full, nav) + np.array([3.0, 1e-3, -1e-3])
    for f in (plain, with_oracle, neutral):
        f.update(shot, nav.lat, nav.lon, nav.alt)
    assert np.abs(with_oracle.x - plain.x).max() > 1e-6
    np.testing.assert_allclose(neutral.x, plain.x, rtol=0, atol=1e-9)
