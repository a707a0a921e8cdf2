"""Measurement models and the scenario-dependent state space, against independent references:
central differences of h(x), filterpy's update, row deletion, and the simulator's own geometry."""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from vorcal_link import config, geometry, kalman, measurements, model
from vorcal_link.config import ConfigError, Scenario
from vorcal_link.estimator import ErrorStateFilter
from vorcal_link.filters import DESIGNS, FilterDesign, filter_indices
from vorcal_link.measurements import GnssPosition, GnssVelocity, Nav, TargetSight

rng = np.random.default_rng(11)
WITH_TARGET = {"targets": [{"name": "R1", "east_m": 3000.0}], "sensors": {"target_cycle": [0, 1]}}


def everything() -> Scenario:
    """A target 3 km east, the azimuth-bias state and GNSS (with velocity): every optional state."""
    s = config.from_dict(WITH_TARGET)
    return s.replace(**{"sensors.azimuth_bias_state": "markov", "gnss.enabled": True, "gnss.velocity": True})


def geometries(s: Scenario, n: int) -> Nav:
    st = model.Station.from_scenario(s)
    b, d, h = rng.uniform(0, 2 * np.pi, n), rng.uniform(2e3, 25e3, n), rng.uniform(300, 3000, n)
    lat, lon, alt = geometry.offset_to_geodetic(st.lat, st.lon, st.alt, d * np.cos(b), d * np.sin(b), st.alt + h)
    return Nav(lat, lon, alt)


def central_differences(mm, x: np.ndarray, nav: Nav, steps: np.ndarray) -> np.ndarray:
    n = x.shape[-1]
    fd = np.zeros(x.shape[:-1] + (mm.size, n))
    for j in range(n):
        dx = np.zeros_like(x)
        dx[..., j] = steps[j]
        fd[..., j] = mm.residual(mm.evaluate(x + dx, nav), mm.evaluate(x - dx, nav)) / (2 * steps[j])
    return fd


def steps_for(space: model.StateSpace) -> np.ndarray:
    unit = {"dr": 0.1, "dv": 0.1, "eps": 1e-5, "b_az": 1e-5, "gb": 0.1, "dh1": 0.1, "dh2": 0.1, "dR": 0.1}
    return np.array([next((v for k, v in unit.items() if name.startswith(k)), 1.0) for name in space.names])


def test_default_state_space_is_the_papers_20():
    space = model.state_space(Scenario())
    assert space.names == model.STATES and space.n == 20 and space.markov == model.MARKOV
    tau, sig = model.markov_parameters(Scenario())
    assert len(tau) == len(sig) == 13


def test_optional_states_extend_the_model_consistently():
    s = everything()
    space = model.state_space(s)
    assert space.names == model.STATES + model.AZIMUTH_BIAS + model.GNSS_BIAS
    g = config.GNSS_GRADES["standalone"]
    np.testing.assert_allclose(space.sigma[-3:], [g.bias_horizontal_m, g.bias_horizontal_m, g.bias_vertical_m])
    P0, Qc = model.initial_covariance(s), model.process_noise_intensity(s)
    A = model.system_matrix(1.0, 100.0, 0.0, 0.0, 1.0, s)
    assert P0.shape == Qc.shape == A.shape == (24, 24)
    # the paper's block is unchanged by the optional states
    base = Scenario()
    np.testing.assert_array_equal(P0[:20, :20], model.initial_covariance(base))
    np.testing.assert_array_equal(A[:20, :20], model.system_matrix(1.0, 100.0, 0.0, 0.0, 1.0, base))
    # stationary Gauss-Markov: q = 2 sigma^2 / T, A = -1/T; a constant bias has neither
    i = space.idx["gb_N"]
    assert Qc[i, i] == pytest.approx(2 * 1.5**2 / 300.0) and A[i, i] == pytest.approx(-1 / 300.0)
    c = s.replace(**{"sensors.azimuth_bias_state": "constant"})
    j = model.state_space(c).idx["b_az"]
    assert model.process_noise_intensity(c)[j, j] == 0.0 and model.system_matrix(1.0, 0, 0, 0, 0, c)[j, j] == 0.0
    assert model.initial_covariance(c)[j, j] == pytest.approx(3.5e-3**2)


@pytest.mark.parametrize("target", [0, 1])
def test_target_sight_jacobian_equals_central_differences(target):
    """One model for any target; the azimuth-bias column included."""
    s = everything()
    mm = TargetSight.from_scenario(s, target)
    nav = geometries(s, 30)
    x = np.zeros((30, mm.space.n))
    D = mm.jacobian(x, nav)
    fd = central_differences(mm, x, nav, steps_for(mm.space))
    scale = np.maximum(np.abs(fd).max(axis=0), np.abs(D).max(axis=0))
    scale = np.where(scale > 1e-9, scale, 1.0)
    # truncation of the differences grows as (step / distance)^2: a reflector can be 1 km away
    np.testing.assert_allclose(D / scale, fd / scale, atol=1e-6)
    assert np.allclose(D[:, 1, mm.space.idx["b_az"]], 1.0) and np.allclose(fd[:, 1, mm.space.idx["b_az"]], 1.0)
    assert not D[:, :, model.N + 1:].any(), "the laser does not see the GNSS bias"


def test_target_1_is_3_km_east_of_the_station_at_its_height():
    s = everything()
    st, tg = model.targets(s)
    ned = geometry.ned_offset(st.lat, st.lon, st.alt, tg.lat, tg.lon, tg.alt)
    # east along the parallel: d^2 tan(L) / 2R = 1.2 m north and 0.7 m of chord below at 3 km, 60 deg
    # (and 0.09 m east: the offset scales by the radius at the ground, not at the station height)
    np.testing.assert_allclose(ned, [9e6 * np.tan(st.lat) / 2 / 6.38e6, 3000.0, 9e6 / 2 / 6.38e6], atol=0.15)
    x = np.zeros((1, model.state_space(s).n))
    nav = geometries(s, 1)
    z0, z1 = TargetSight.from_scenario(s, 0).evaluate(x, nav), TargetSight.from_scenario(s, 1).evaluate(x, nav)
    assert not np.allclose(z0, z1)


@pytest.mark.parametrize("cls", [GnssPosition, GnssVelocity])
def test_gnss_jacobians_equal_central_differences_at_any_state(cls):
    s = everything()
    mm = cls.from_scenario(s)
    nav = geometries(s, 10)
    sig = np.sqrt(np.diag(model.initial_covariance(s)))
    x = rng.standard_normal((10, mm.space.n)) * sig  # kilometres off: the fix is still linear
    fd = central_differences(mm, x, nav, steps_for(mm.space))
    np.testing.assert_allclose(mm.jacobian(x, nav), fd, atol=1e-6)


def test_gnss_position_reads_bias_and_minus_position_error():
    s = everything()
    mm = GnssPosition.from_scenario(s)
    D = mm.jacobian(np.zeros(mm.space.n), geometries(s, 1))
    ix = mm.space.idx
    assert D[0, ix["dr_N"]] == -1 and D[1, ix["dr_E"]] == -1 and D[2, ix["dh1"]] == D[2, ix["dh2"]] == 1
    assert D[0, ix["gb_N"]] == D[1, ix["gb_E"]] == D[2, ix["gb_D"]] == 1


def test_simulated_fixes_agree_with_the_gnss_model():
    """sim.sensors builds the fix from the true position in geodetic terms; the model predicts
    it from the error state at the INS position. The difference is the white noise alone."""
    from sim import sensors
    from sim.truth import indicated_position

    s = everything()
    space = model.state_space(s)
    nav_true = geometries(s, 50)
    sig = np.sqrt(np.diag(model.initial_covariance(s)))
    x = rng.standard_normal((400, 50, space.n)) * sig
    lat, lon, alt = indicated_position(x, nav_true.lat, nav_true.lon, nav_true.alt)
    i = space.idx["gb_N"]
    (flat, flon, falt), _ = sensors.gnss_fixes(s, nav_true.lat, nav_true.lon, nav_true.alt, 0.0, 0.0,
                                               x[..., i:i + 3], rng)
    nav = Nav(lat, lon, alt)
    mm = GnssPosition.from_scenario(s)
    w = measurements.fix_offset(flat, flon, falt, nav) - mm.evaluate(x, nav)
    g = s.gnss.grade_values()
    np.testing.assert_allclose(w.std(axis=(0, 1)), [g.white_horizontal_m] * 2 + [g.white_vertical_m], rtol=0.03)
    assert np.abs(w.mean(axis=(0, 1))).max() < 0.05


def test_update_with_gnss_equals_filterpy():
    s = Scenario().replace(**{"gnss.enabled": True})
    design = FilterDesign("gnss", model.STATES, uses=("laser", "gnss"))
    f = ErrorStateFilter(s, design)
    mm = GnssPosition.from_scenario(s)
    nav = geometries(s, 1)
    z = np.array([[30.0, -12.0, 4.0]])
    kf = KalmanFilter(dim_x=f.n, dim_z=3)
    kf.x, kf.P = np.zeros((f.n, 1)), f.P[0].copy()
    H = mm.jacobian(np.zeros((1, f.n)), nav)[0]
    kf.update(z.T, R=mm.covariance(nav)[0], H=H)
    accept = f.update_with(mm, z, nav)
    assert accept.all()
    np.testing.assert_allclose(f.x[0], kf.x[:, 0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(f.P[0], kf.P, rtol=1e-7, atol=1e-12)


def test_a_design_that_does_not_use_a_kind_ignores_it():
    s = Scenario().replace(**{"gnss.enabled": True, "filter.reduced_treatment": "noise"})
    assert ErrorStateFilter(s, DESIGNS["20"]).n == 20, "the laser-only design leaves the GNSS bias out"
    s = s.replace(**{"filter.reduced_treatment": "consider"})  # carried, never updated
    f = ErrorStateFilter(s, DESIGNS["20"])
    assert f.n == 23 and f.mask is not None and not f.mask[20:].any()
    P = f.P.copy()
    assert not f.update_with(GnssPosition.from_scenario(s), np.ones((1, 3)), geometries(s, 1)).any()
    np.testing.assert_array_equal(f.P, P)
    assert len(filter_indices(s, FilterDesign("g", model.STATES, uses=("gnss",)))) == 23


def test_select_rows_is_the_update_with_the_rows_deleted():
    n, m = 6, 5
    A = rng.standard_normal((n, n))
    P = A @ A.T + np.eye(n)
    D = rng.standard_normal((m, n))
    B = rng.standard_normal((m, m))
    R = B @ B.T + np.eye(m)  # correlated: cross terms of a dropped row must go too
    keep = np.array([True, False, True, True, False])
    Dm, Rm = kalman.select_rows(D, R, keep)
    K, _ = kalman.gain(P, Dm, Rm)
    K_ref, _ = kalman.gain(P, D[keep], R[np.ix_(keep, keep)])
    np.testing.assert_allclose(K[:, keep], K_ref, rtol=1e-10, atol=1e-12)
    assert not K[:, ~keep].any()
    np.testing.assert_allclose(kalman.joseph(P, K, Dm, Rm),
                               kalman.joseph(P, K_ref, D[keep], R[np.ix_(keep, keep)]), rtol=1e-10, atol=1e-12)


def test_targets_and_gnss_sections_parse_and_bad_input_is_named():
    s = everything()
    assert s.targets[0].name == "R1" and s.sensors.target_cycle == [0, 1] and s.gnss.grade == "standalone"
    with pytest.raises(ConfigError, match=r"targets\[1\]\.colour"):
        config.from_dict({"targets": [{"colour": "red"}]})
    with pytest.raises(ConfigError, match="target_cycle"):
        config.from_dict({"sensors": {"target_cycle": [0, 2]}, "targets": [{"east_m": 1.0}]})
    with pytest.raises(ConfigError, match="gnss.grade"):
        Scenario().replace(**{"gnss.grade": "military"})
    with pytest.raises(ConfigError, match="outages_s"):
        Scenario().replace(**{"gnss.outages_s": [10.0]})
    with pytest.raises(ConfigError, match="lat_deg and lon_deg"):
        config.from_dict({"targets": [{"lat_deg": 60.0}]})
