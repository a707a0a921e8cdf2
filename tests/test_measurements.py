"""Measurement models and the scenario-dependent state space, against independent references:
central differences of h(x), filterpy's update, row deletion, and the simulator's own geometry."""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from vorcal_link import attitude, config, geometry, kalman, measurements, model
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


# --------------------------------------------------------------------------- resolver noise in the platform frame

# (body az, body el, roll, pitch, yaw), deg: level, the nominal orbit's bank with the station
# abeam, steep banks, pitched, high and low lines of sight, any heading
SHOT_FRAMES = [(90, 1.7, 0, 0, 30), (90, 1.7, 7.4, 0, 200), (60, 10, 60, 0, 45), (-120, 70, 45, 15, 300),
               (10, -60, -70, -20, 120), (175, 35, 30, 5, 0), (-30, 80, 80, 0, 90)]


def platform_differences(az, el, roll, pitch, yaw, h=1e-6) -> np.ndarray:
    """d(az_p, el_p)/d(az_b, el_b) by central differences of attitude.platform_angles."""
    fd = np.zeros((2, 2))
    for j, (da, de) in enumerate([(h, 0.0), (0.0, h)]):
        hi = np.array(attitude.platform_angles(az + da, el + de, roll, pitch, yaw))
        lo = np.array(attitude.platform_angles(az - da, el - de, roll, pitch, yaw))
        fd[:, j] = [model.wrap_pi(hi[0] - lo[0]), hi[1] - lo[1]]
    return fd / (2 * h)


@pytest.mark.parametrize("frame", SHOT_FRAMES)
def test_platform_jacobian_equals_central_differences(frame):
    a = np.radians(frame)
    J = attitude.platform_jacobian(*a)
    np.testing.assert_allclose(J, platform_differences(*a), rtol=0, atol=1e-8)
    if frame[2] == frame[3] == 0:
        np.testing.assert_allclose(J, np.eye(2), atol=1e-15)  # a level body: azimuth turns, nothing else
    # vectorised: every frame at once gives the same
    stack = attitude.platform_jacobian(*np.radians(np.array(SHOT_FRAMES, float)).T)
    np.testing.assert_allclose(stack[SHOT_FRAMES.index(frame)], J, rtol=0, atol=1e-15)


def shot_nav(frame, runs: int = 1) -> Nav:
    a = np.radians(frame)
    one = np.ones(runs)
    return Nav(one * 0.9, one * 0.2, one * 1500.0, attitude=tuple(one * v for v in a[2:]),
               body_los=(one * a[0], one * a[1]))


def test_sight_covariance_is_what_platform_angles_make_of_body_noise():
    """J R J^T against the sample covariance of body-frame noise pushed through the nonlinear
    platform_angles, at a steep bank where it is far from R (so the unmapped R fails here)."""
    s = Scenario()
    sight = TargetSight.from_scenario(s)
    frame = (60, 40, 50, 10, 30)
    a = np.radians(frame)
    n = 200_000
    g = np.random.default_rng(5)
    sd = np.sqrt(np.diag(sight.R)[1:])
    az_b, el_b = a[0] + sd[0] * g.standard_normal(n), a[1] + sd[1] * g.standard_normal(n)
    p = np.array(attitude.platform_angles(az_b, el_b, *a[2:]))
    p0 = np.array(attitude.platform_angles(a[0], a[1], *a[2:]))
    d = p - p0[:, None]
    d[0] = model.wrap_pi(d[0])
    sample = d @ d.T / n
    R = sight.covariance(shot_nav(frame))[0]
    assert R[0, 0] == sight.R[0, 0] and not R[0, 1:].any()  # the range is untouched
    # each entry of a sample covariance of n Gaussian pairs has sd sqrt((S_ii S_jj + S_ij^2) / n)
    Rg = R[1:, 1:]
    se = np.sqrt((np.outer(np.diag(Rg), np.diag(Rg)) + Rg**2) / n)
    assert (np.abs(sample - Rg) < 4.5 * se).all(), (sample, Rg)
    assert (np.abs(sample - sight.R[1:, 1:]) > 20 * se).any()  # the unmapped R is far off here
    assert abs(Rg[0, 1]) > 0.1 * np.sqrt(Rg[0, 0] * Rg[1, 1])  # and the mapped one correlated


def test_sight_covariance_without_the_frame_is_r_and_broadcasts_over_runs():
    s = Scenario()
    sight = TargetSight.from_scenario(s)
    nav = geometries(s, 4)
    np.testing.assert_array_equal(sight.covariance(nav), np.broadcast_to(sight.R, (4, 3, 3)))
    frames = SHOT_FRAMES[:4]
    a = np.radians(np.array(frames, float)).T
    many = Nav(nav.lat, nav.lon, nav.alt, attitude=tuple(a[2:]), body_los=tuple(a[:2]))
    R = sight.covariance(many)
    for i, f in enumerate(frames):
        np.testing.assert_array_equal(R[i], sight.covariance(shot_nav(f))[0])
    np.testing.assert_allclose(R[0], sight.R, rtol=1e-15, atol=1e-15 * sight.R[1, 1])  # level: J = I


def test_analysis_r_is_the_resolver_noise_mapped_at_the_true_line_of_sight():
    """The covariance analysis's R along the trajectory against the simulator's own line of
    sight (sim.sensors) and central differences of platform_angles; on the nominal orbit (the
    station abeam, so d az_p/d az_b = cos el_b / cos el_p exactly) the azimuth variance is
    0.93 % larger than Table 2's."""
    from sim.sensors import line_of_sight
    from sim.trajectory import generate
    from vorcal_link import analysis
    from vorcal_link.filters import stacked_measurements

    s = config.from_dict(WITH_TARGET)
    traj = generate(s, s.filter.step_s)
    _, R = stacked_measurements(s, traj)
    R_b = TargetSight.from_scenario(s).R
    aimed = analysis.laser_targets(s, traj)
    targets = model.targets(s)
    for k in list(np.flatnonzero(aimed == 0)[::7]) + list(np.flatnonzero(aimed == 1)[::7]):
        u, _ = line_of_sight(traj.lat[k], traj.lon[k], traj.alt[k], targets[aimed[k]])
        az, el = attitude.body_angles(u, traj.roll[k], 0.0, traj.heading[k])
        J = platform_differences(az, el, traj.roll[k], 0.0, traj.heading[k])
        np.testing.assert_allclose(R[k, 1:, 1:], J @ R_b[1:, 1:] @ J.T, rtol=1e-6, atol=1e-8 * R_b[1, 1])
        assert R[k, 0, 0] == R_b[0, 0]
    nominal = Scenario()
    traj = generate(nominal, nominal.filter.step_s)
    _, R = stacked_measurements(nominal, traj)
    k = np.flatnonzero(analysis.measurement_schedule(nominal, traj))
    u, _ = line_of_sight(traj.lat[k], traj.lon[k], traj.alt[k], model.Station.from_scenario(nominal))
    az_b, el_b = attitude.body_angles(u, traj.roll[k], 0.0, traj.heading[k])
    _, el_p = attitude.platform_angles(az_b, el_b, traj.roll[k], 0.0, traj.heading[k])
    ratio = R[k, 1, 1] / R_b[1, 1]
    np.testing.assert_allclose(ratio, (np.cos(el_b) / np.cos(el_p)) ** 2, rtol=1e-9)
    assert 1.008 < ratio.mean() < 1.011


def test_the_pipeline_fuses_each_shot_with_the_frame_its_angles_were_read_in(tmp_path, monkeypatch):
    """Every laser shot of a recorded sortie reaches the filter with the INS attitude and the
    resolvers' body angles, and they are the ones its platform angles were made from."""
    from vorcal_link import cli
    from vorcal_link.gateway import Gateway

    path = tmp_path / "s.tlog"
    assert cli.main(["sim", "--out", str(path), "--rate", "max", "--duration", "200"]) == 0
    seen = []
    plain = ErrorStateFilter.update

    def spy(self, z, lat, lon, alt, available=None, target=0, **frame):
        seen.append((np.array(z), frame))
        return plain(self, z, lat, lon, alt, available, target, **frame)

    monkeypatch.setattr(ErrorStateFilter, "update", spy)
    Gateway(config.load(), str(path)).run()
    assert len(seen) >= 6
    sight = TargetSight.from_scenario(Scenario())
    for z, frame in seen:
        p_az, p_el = attitude.platform_angles(*frame["body_los"], *frame["attitude"])
        np.testing.assert_allclose([p_az, p_el], z[0, 1:], rtol=0, atol=1e-12)
        nav = Nav(np.ones(1), np.ones(1), np.ones(1), attitude=frame["attitude"], body_los=frame["body_los"])
        assert sight.covariance(nav)[0, 1, 1] > 1.005 * sight.R[1, 1]  # banked: the mapped R is not R
