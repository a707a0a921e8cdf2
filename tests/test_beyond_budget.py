"""The second target's error budget, checked against what could disagree: the parts add up to
the total and to analysis.error_budget's coarser split; the survey and azimuth-bias responses
equal an augmented-state covariance analysis with the bias as a truth state, and a common shift
of every surveyed point changes nothing."""

import dataclasses

import numpy as np
import pytest

from sim import beyond
from sim import beyond_budget as bb
from vorcal_link import analysis, config, measurements, model


@pytest.fixture(scope="module")
def east():
    s = beyond.with_target(config.load(overrides={"orbit.circuits": 0.6}), 0.0, 3000.0)
    return bb.setup(s, beyond.LASER, circuits=0.6)


def test_parts_add_up_to_the_total_and_to_the_coarse_budget(east):
    parts = bb.budget(east)
    total = parts.pop("total")
    for key in ("at", "last_rms"):
        assert np.sqrt(sum(p[key] ** 2 for p in parts.values())) == pytest.approx(total[key], rel=1e-9)
    coarse = analysis.error_budget(east.s, east.traj)
    k = east.k2
    for row in model.MEASUREMENTS:  # per target here, one row for every target there
        mine = np.sqrt(sum(p["at"] ** 2 for name, p in parts.items() if name.startswith(f"{row} noise")))
        assert mine == pytest.approx(coarse[f"{row} noise"][k], rel=1e-9)
    initial = np.sqrt(sum(parts[name]["at"] ** 2 for name in bb.INITIAL))
    assert initial == pytest.approx(coarse["initial INS errors"][k], rel=1e-9)
    assert parts["sa_E"]["at"] == pytest.approx(coarse["sa_E"][k], rel=1e-9)


def test_target_jacobian_is_minus_the_aircraft_position_columns(east):
    """Moving the target by d changes the line of sight as moving the aircraft by -d does: B is the
    model's D on (dr_N, dr_E, -dh), up to the local frame's turn with the aircraft's position."""
    u = east
    k = np.flatnonzero(u.targets == 1)[:5]
    tg = model.targets(u.s)[1]
    B = bb.target_jacobian(u.traj.lat[k], u.traj.lon[k], u.traj.alt[k], tg)
    D = measurements.measurement_matrix(u.traj.lat[k], u.traj.lon[k], u.traj.alt[k], tg)
    expect = np.stack([D[..., model.IDX["dr_N"]], D[..., model.IDX["dr_E"]], -D[..., model.IDX["dh1"]]], axis=-1)
    # the verticals at target and aircraft differ by their distance over the Earth's radius (< 2.1 mrad
    # within 13 km), which mixes that much of one column into another; and an aircraft moved 1 m turns
    # its own level frame by 1 / R (what D's angle rows carry), a moved target does not
    earth = 6.371e6
    row_scale = np.abs(expect).max(axis=-1, keepdims=True)
    assert np.all(np.abs(B - expect) <= 13e3 / earth * row_scale + 1.0 / earth)
    assert np.abs(B - expect).max() > 0  # and they are two computations, not one


def augmented_sigma(u: bb.Setup, bias_cols: np.ndarray, sigma: np.ndarray, E: np.ndarray) -> float:
    """sigma_cal at the study step with p constant biases of ``sigma`` (p,) as extra truth states
    whose columns on the laser rows are ``bias_cols`` (K+1, 3, p), the bearing taken from a point
    they move by ``E`` (2, p): analysis.true_covariance on the augmented truth (not decoupled)."""
    r, truth = u.result, u.truth
    n, p = truth.P0.shape[0], bias_cols.shape[-1]
    na = n + p
    Phi = np.zeros(truth.Phi.shape[:1] + (na, na))
    Phi[:, :n, :n], Phi[:, n:, n:] = truth.Phi, np.eye(p)
    Qd = np.zeros_like(Phi)
    Qd[:, :n, :n] = truth.Qd
    D = np.zeros(truth.D.shape[:2] + (na,))
    D[:, :, :n], D[:, :3, n:] = truth.D, bias_cols
    P0 = np.zeros((na, na))
    P0[:n, :n], P0[n:, n:] = truth.P0, np.diag(sigma**2)
    aug = dataclasses.replace(truth, Phi=Phi, Qd=Qd, D=D, P0=P0)
    S = np.hstack([np.eye(n), np.zeros((n, p))])
    S[:2, n:] = -E  # the error of the bearing is taken from the moved point
    run = analysis.true_covariance(aug, r.series, S, r.claimed.gains, r.available)
    assert not analysis._decoupled(aug, r.series, S, r.available)
    return float(analysis.cal_sigma_deg(run.post[u.k2, :2, :2], u.bearing[u.k2], u.rho[u.k2]))


@pytest.mark.parametrize("target", [0, 1], ids=["station", "reflector"])
def test_survey_sensitivity_equals_the_augmented_analysis(east, target):
    u = east
    g = bb.survey_sensitivity(u, target)[u.k2]
    B = np.zeros((len(u.traj), 3, 3))
    k = np.flatnonzero(u.targets == target)
    B[k] = bb.target_jacobian(u.traj.lat[k], u.traj.lon[k], u.traj.alt[k], model.targets(u.s)[target])
    E = np.eye(2, 3) if target == 0 else np.zeros((2, 3))
    sigma = np.array([2.0, 3.0, 5.0])
    total = u.result.cal_sigma_true_post_deg[u.k2]
    expect = augmented_sigma(u, -B, sigma, E)
    assert np.hypot(total, np.linalg.norm(g * sigma)) == pytest.approx(expect, rel=1e-6)
    assert expect > total * 1.01  # the survey error is felt at all


def test_a_common_shift_of_station_and_reflector_changes_nothing(east):
    g0, g1 = (bb.survey_sensitivity(east, t)[east.k2] for t in (0, 1))
    scale = np.abs(g0).max()
    assert scale > 1e-3  # a metre across the baseline turns the solution by a visible amount
    np.testing.assert_allclose(g0 + g1, 0.0, atol=0.02 * scale)


def test_with_the_station_alone_its_survey_error_does_not_turn_the_bearing():
    """VOR shots only: a translated station is a translated solution; the bearing from the
    surveyed point stays right. A sign error in the bias or the moved point would double it."""
    s = config.load(overrides={"orbit.circuits": 0.6})
    u = bb.setup(s, beyond.LASER, circuits=0.6)
    g = bb.survey_sensitivity(u, 0)[u.k2]
    one_metre_across = np.degrees(1.0 / u.rho[u.k2])
    assert np.abs(g[:2]).max() < 0.02 * one_metre_across


def test_azimuth_bias_response_equals_the_augmented_analysis(east):
    u = east
    g = bb.azimuth_bias_response(u)[u.k2]
    cols = np.zeros((len(u.traj), 3, 1))
    cols[u.targets >= 0, 1, 0] = 1.0
    sigma = 3e-3
    total = u.result.cal_sigma_true_post_deg[u.k2]
    expect = augmented_sigma(u, cols, np.array([sigma]), np.zeros((2, 1)))
    assert np.hypot(total, g * sigma) == pytest.approx(expect, rel=1e-6)


def test_needed_finds_the_sigma_that_gives_a_goal():
    s = beyond.with_target(config.load(overrides={"orbit.circuits": 0.6}), 0.0, 3000.0)
    goal = bb.sigma_cal(s.replace(**{"sensors.range_sigma_m": 3.0}), beyond.LASER, 0.6)["at"]
    found = bb.needed(s, beyond.LASER, "sensors.range_sigma_m", 1.0, 5.0, goal, circuits=0.6)
    assert 3.0 * 0.98 <= found <= 3.0
    assert bb.needed(s, beyond.LASER, "sensors.range_sigma_m", 4.0, 5.0, goal, circuits=0.6) is None
    # several keys: one factor on all of them
    keys = ("sensors.range_sigma_m", "sensors.azimuth_sigma_rad")
    goal = bb.sigma_cal(s.replace(**{"sensors.range_sigma_m": 3.0, "sensors.azimuth_sigma_rad": 2.1e-3}),
                        beyond.LASER, 0.6)["at"]
    found = bb.needed(s, beyond.LASER, keys, 0.2, 1.0, goal, circuits=0.6)
    assert 0.6 * 0.98 <= found <= 0.6
