"""The first position fix: closed form, its own covariance, confirmed by the next shot.

References that could disagree: the closed form against the forward measurement model it
inverts; the fix's covariance against the Jacobian of that inverse map taken by finite
differences; the fix against the truth of a mechanised-INS sortie (sim.sortie).
"""

import numpy as np
import pytest

from sim.montecarlo import interval_transitions, nees
from sim.sortie import simulate
from vorcal_link import geometry, kalman, model
from vorcal_link.config import Scenario
from vorcal_link.estimator import CONFIRMED, NO_FIX, UNCONFIRMED, ErrorStateFilter
from vorcal_link.filters import DESIGNS, filter_series

S = Scenario()
ST = model.Station.from_scenario(S)


def orbit_point(bearing_deg: float, height: float = 1200.0):
    b = np.radians(bearing_deg)
    lat, lon, _ = geometry.offset_to_geodetic(ST.lat, ST.lon, ST.alt, 1e4 * np.cos(b), 1e4 * np.sin(b), height)
    return lat, lon, height


def test_position_fix_inverts_the_measurement_model():
    """h(x) for position errors up to 3 km, then the closed form: back to the millimetre. The
    elevation is not used (baro gives the vertical), so spoiling it changes nothing."""
    rng = np.random.default_rng(3)
    b = rng.uniform(0, 360, 40)
    lat, lon, alt = orbit_point(b)
    alt = np.full(40, alt)
    x = np.zeros((40, model.N))
    x[:, :2] = rng.normal(0, 3000, (40, 2))
    z = model.expected_measurement(x, lat, lon, alt, ST)
    np.testing.assert_allclose(model.position_fix(z, lat, lon, alt, ST), x[:, :2], atol=1e-3)
    z[:, 2] += 0.05
    np.testing.assert_allclose(model.position_fix(z, lat, lon, alt, ST), x[:, :2], atol=1e-3)
    # one pass is not enough from 3 km: the frame at the answer matters (so the passes are needed)
    assert np.abs(model.position_fix(z, lat, lon, alt, ST, passes=1) - x[:, :2]).max() > 1.0


@pytest.mark.parametrize("bearing", [0.0, 40.0, 135.0, 260.0])
def test_fix_covariance_is_the_inverse_map_jacobian(bearing):
    """The first update's position covariance against J Sigma J^T, J the finite-difference
    Jacobian of (closed form o measurement) in the measurement noise and the error states that
    move the fix (tilt, heading, baro, range bias). The EKF update also weighs the elevation
    and the 3 km prior, which the closed form ignores: that is worth under 1 % here."""
    lat, lon, alt = orbit_point(bearing)
    x = np.zeros(model.N)
    x[:2] = (2000.0, -1500.0)
    P0, R = model.initial_covariance(S), model.measurement_noise(S)

    def fix(xx, w=0.0):
        return model.position_fix(model.expected_measurement(xx, lat, lon, alt, ST) + w, lat, lon, alt, ST)

    cols = [model.IDX[c] for c in ("eps_N", "eps_E", "eps_Z", "dh1", "dh2", "dR")]
    Jx, Jw = np.zeros((2, len(cols))), np.zeros((2, 3))
    for j, i in enumerate(cols):
        d = np.zeros(model.N)
        d[i] = 1e-3 * np.sqrt(P0[i, i])
        Jx[:, j] = (fix(x + d) - fix(x - d)) / (2 * d[i])
    for j in range(3):
        w = np.zeros(3)
        w[j] = 1e-3 * np.sqrt(R[j, j])
        Jw[:, j] = (fix(x, w) - fix(x, -w)) / (2 * w[j])
    C = Jx @ P0[np.ix_(cols, cols)] @ Jx.T + Jw @ R @ Jw.T
    f = ErrorStateFilter(S, DESIGNS["20"])
    f.update(model.expected_measurement(x, lat, lon, alt, ST)[None], lat, lon, alt)
    np.testing.assert_allclose(f.P[0, :2, :2], C, rtol=0.01, atol=0.01 * np.sqrt(C[0, 0] * C[1, 1]))
    assert f.fix[0] == UNCONFIRMED and f.stats.fixes == 1
    # the estimate is the truth less the prior's pull, (sigma_fix / 3 km)^2 of the offset
    assert np.abs(f.x[0, :2] - x[:2]).max() < 2.0


RUNS = 100


@pytest.fixture(scope="module")
def sortie():
    s = S.replace(**{"orbit.circuits": 0.5, "sim.seed": 11})
    data = simulate(s, RUNS, np.random.default_rng(11), truth="nonlinear")
    fs = filter_series(s, data.traj, DESIGNS["20"])
    Phi, Qd = interval_transitions(fs.Phi, fs.Qd, data.epochs)
    return s, data, Phi, Qd


def run_filter(s, data, Phi, Qd, z):
    """The live EKF over every run at once; returns it and its fix state after each shot."""
    f = ErrorStateFilter(s, DESIGNS["20"], runs=data.runs)
    states = []
    for m, k in enumerate(data.epochs):
        f.propagate_with(Phi[m], Qd[m])
        f.update(z[:, m], data.lat[:, k], data.lon[:, k], data.alt[:, k])
        states.append(f.fix.copy())
    return f, np.array(states)


def final_nees(f, data):
    e = data.x_true[:, data.epochs[-1], :2] - f.x[:, :2]
    return nees(e, f.P[:, :2, :2])


def test_good_first_fix_is_confirmed_by_the_next_shot(sortie):
    s, data, Phi, Qd = sortie
    f, states = run_filter(s, data, Phi, Qd, data.z)
    assert (states[0] == UNCONFIRMED).all()
    # false alarms: the joint test at 0.9999 rejects a good fix about once in 10,000
    assert f.stats.fixes_rejected <= 2
    assert (states[1] == CONFIRMED).mean() >= 0.98 and f.confirmed.all()
    # consistent at the end: run-average position NEES inside its 99 % chi2 band (2 dof)
    lo, hi = (kalman.gate_threshold(p, 2 * RUNS) / RUNS for p in (0.005, 0.995))
    assert lo <= final_nees(f, data).mean() <= hi


@pytest.mark.parametrize("fault", ["short_range", "azimuth_glitch"])
def test_a_wrong_first_fix_is_caught_and_remade(sortie, fault):
    """A first shot 300 m short (a return off something near the station) or with a 40 mrad
    azimuth glitch (400 m cross-range at 10 km): neither can be gated against a 3 km prior, and
    the fix is wrong. The next shot contradicts it; the fix is remade from that shot and
    confirmed by the one after, and the filter ends as consistent as without the fault.
    (A glitch of a few sigma cannot be told from a heading error by one more shot: 15 mrad is
    only about 2 sigma of the next innovation, and is left to the per-component gate later.)"""
    s, data, Phi, Qd = sortie
    z = data.z.copy()
    if fault == "short_range":
        z[:, 0, 0] -= 300.0
    else:
        z[:, 0, 1] += 40e-3
    f, states = run_filter(s, data, Phi, Qd, z)
    assert (f.fixes_rejected >= 1).all()  # every run caught it
    assert (states[1] == UNCONFIRMED).all()  # shot 1 made the new fix...
    assert (states[2] == CONFIRMED).mean() >= 0.98  # ...and shot 2 confirmed it
    assert f.reacquired.sum() == 0 and f.stats.gated.sum() <= 3
    lo, hi = (kalman.gate_threshold(p, 2 * RUNS) / RUNS for p in (0.005, 0.995))
    assert lo <= final_nees(f, data).mean() <= hi
    # the same filter without the check would have kept the wrong fix: position off by metres
    # to hundreds, far outside its own covariance after the first shot
    g = ErrorStateFilter(s, DESIGNS["20"], runs=data.runs)
    g.propagate_with(Phi[0], Qd[0])
    k = data.epochs[0]
    g.update(z[:, 0], data.lat[:, k], data.lon[:, k], data.alt[:, k])
    e = data.x_true[:, k, :2] - g.x[:, :2]
    assert nees(e, g.P[:, :2, :2]).mean() > 20


def test_no_fix_without_range_and_azimuth():
    """A shot without a range cannot fix the position: the filter waits for a complete one."""
    lat, lon, alt = orbit_point(10.0)
    f = ErrorStateFilter(S, DESIGNS["20"])
    x = np.zeros(model.N)
    x[:2] = (1500.0, 800.0)
    z = model.expected_measurement(x, lat, lon, alt, ST)[None]
    acc = f.update(z, lat, lon, alt, available=np.array([[False, True, True]]))
    assert not acc.any() and f.fix[0] == NO_FIX and f.stats.fixes == 0
    assert np.sqrt(f.P[0, 0, 0]) == pytest.approx(S.ins.position_sigma_m)
    f.update(z, lat, lon, alt)
    assert f.fix[0] == UNCONFIRMED and np.abs(f.x[0, :2] - x[:2]).max() < 2.0


def test_profile_bin_is_ok_only_if_every_point_is():
    from vorcal_link.calibration import Profile

    p = Profile(10.0)
    p.add([5.0, 6.0, 15.0], [0.1, 0.2, 0.3], [0.1, 0.1, 0.1])
    p.add([7.0, 25.0, 26.0], [0.1, 0.2, 0.3], [0.1, 0.1, 0.1], "bridged")
    p.add([27.0], [0.1], [0.1], "inconsistent")
    v = p.table()["validity"]
    assert list(v[:4]) == ["bridged", "ok", "bridged", "ok"]  # the commonest state not ok wins
    assert p.table()["count"][0] == 3


def test_forwarded_profile_point_carries_its_validity():
    from vorcal_link import dialect

    mod = dialect.load()
    mav = mod.MAVLink(None)
    msg = mav.vorcal_profile_point_encode(1, 20, 10.0, 0.1, 0.05, 1, 3, mod.VORCAL_PROFILE_VALIDITY_BRIDGED)
    back = mod.MAVLink(None).decode(bytearray(msg.pack(mav)))
    assert back.validity == 3 and back.count == 3
