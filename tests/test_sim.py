"""The simulator against statistics and against the error model through independent code:
noise moments and shapes, linear-truth covariance vs the propagated P, the nonlinear INS vs the
linear error model, the sensors seen through the INS attitude vs model.expected_measurement."""

import numpy as np
import pytest
import scipy.spatial.transform as sst
import scipy.stats

from sim import ins, sensors, station, truth
from sim.sortie import simulate, vor_samples
from sim.trajectory import generate
from vorcal_link import attitude, model
from vorcal_link.config import Scenario
from vorcal_link.filters import full_series

S = Scenario()
STATION = model.Station.from_scenario(S)


def chi2_bounds(n: int, p: float = 0.99) -> tuple[float, float]:
    """Two-sided bounds on sum(x^2)/sigma^2 for n independent N(0, sigma^2) draws."""
    return scipy.stats.chi2.ppf((1 - p) / 2, n), scipy.stats.chi2.ppf((1 + p) / 2, n)


def assert_variance(samples: np.ndarray, var: float, mean_known: bool = True, p: float = 0.99):
    n = len(samples)
    if mean_known:
        stat, dof = np.sum(samples**2) / var, n
    else:
        stat, dof = (n - 1) * np.var(samples, ddof=1) / var, n - 1
    lo, hi = chi2_bounds(dof, p)
    assert lo < stat < hi, f"variance ratio {stat / dof:.4f} outside [{lo / dof:.4f}, {hi / dof:.4f}]"


# ------------------------------------------------------------------------------- station


def test_station_profile_at_known_bearings():
    st = S.station  # 0.5 + 0.4 cos(2psi - 30) + 0.3 cos(4psi - 10) + 0.2 cos(8psi)
    c30, c10 = np.cos(np.radians(30)), np.cos(np.radians(10))
    psi = np.radians([0.0, 90.0, 45.0])
    want = [st.alignment_deg + 0.4 * c30 + 0.3 * c10 + 0.2,
            st.alignment_deg - 0.4 * c30 + 0.3 * c10 + 0.2,
            st.alignment_deg + 0.4 * np.cos(np.radians(60)) - 0.3 * c10 + 0.2]
    np.testing.assert_allclose(station.station_error_deg(psi, S), want, atol=1e-12)
    # each term alone: the k-cycle term peaks at psi = phase / k
    for i, k in enumerate((2, 4, 8)):
        amps = [0.0, 0.0, 0.0]
        amps[i] = 1.0
        s = S.replace(**{"station.alignment_deg": 0.0, "station.harmonics_deg": amps,
                         "station.harmonic_phases_deg": [40.0, 40.0, 40.0]})
        assert station.station_error_deg(np.radians(40.0 / k), s) == pytest.approx(1.0)
        assert station.station_error_deg(np.radians(40.0 / k + 90.0 / k), s) == pytest.approx(0.0, abs=1e-12)
    s = S.replace(**{"station.alignment_deg": 0.0, "station.harmonics_deg": [0.0] * 3,
                     "station.scalloping_deg": 1.5, "station.scalloping_cycles": 40})
    assert station.station_error_deg(np.radians(90.0 / 40), s) == pytest.approx(1.5)
    assert station.station_error_deg(np.radians(180.0 / 40), s) == pytest.approx(0.0, abs=1e-12)


def test_received_radial_is_magnetic_and_noisy_with_receiver_sigma():
    psi = np.radians(np.linspace(0, 359, 20001))
    quiet = S.replace(**{"station.receiver_sigma_deg": 0.0})
    rad = station.received_radial_deg(psi, quiet, np.random.default_rng(0))
    want = np.mod(np.degrees(psi) - S.station.declination_deg + station.station_error_deg(psi, S), 360)
    np.testing.assert_allclose(rad, want, atol=1e-12)
    assert rad.min() >= 0 and rad.max() < 360
    noisy = station.received_radial_deg(psi, S, np.random.default_rng(1))
    err = (noisy - want + 180) % 360 - 180
    assert abs(err.mean()) < 3 * S.station.receiver_sigma_deg / np.sqrt(len(psi))
    assert_variance(err, S.station.receiver_sigma_deg**2)


def test_vor_samples_rate_and_bearing():
    s = S.replace(**{"orbit.circuits": 0.25, "station.receiver_sigma_deg": 0.0})
    traj = generate(s)
    t, psi, rad = vor_samples(s, traj, np.random.default_rng(0))
    assert np.allclose(np.diff(t), 1 / s.station.receiver_rate_hz)
    assert t[-1] <= traj.t[-1] + 1e-9
    bearing, _ = traj.bearing_from(STATION)  # at the trajectory samples (every 5th receiver sample)
    np.testing.assert_allclose(model.wrap_pi(psi[::5] - bearing[: len(psi[::5])]), 0.0, atol=1e-9)
    np.testing.assert_allclose(rad, station.received_radial_deg(psi, s, np.random.default_rng(0)))


# ------------------------------------------------------------------------------- noise


@pytest.mark.parametrize("shape", ["triangular", "gaussian"])
def test_range_noise_moments_and_shape(shape):
    s = S.replace(**{"sensors.range_noise": shape, "sensors.range_sigma_m": 5.0})
    n = sensors.range_noise(np.random.default_rng(11), s, 200_000)
    sigma = 5.0
    assert abs(n.mean()) < 3 * sigma / np.sqrt(len(n))
    assert_variance(n, sigma**2, mean_known=False)
    kurt = scipy.stats.kurtosis(n, fisher=False)
    assert kurt == pytest.approx(2.4 if shape == "triangular" else 3.0, abs=0.05)
    if shape == "triangular":
        a = sigma * np.sqrt(1.5)
        assert np.abs(n).max() <= 2 * a
        tri = scipy.stats.triang(c=0.5, loc=-2 * a, scale=4 * a)
        assert tri.std() == pytest.approx(sigma)
        assert scipy.stats.kstest(n, tri.cdf).pvalue > 0.01
        assert scipy.stats.kstest(n, scipy.stats.norm(0, sigma).cdf).pvalue < 1e-6


def test_outlier_fraction_honoured_and_short_by_configured_amount():
    s = S.replace(**{"faults.outlier_fraction": 0.2, "faults.outlier_short_m": 300.0, "sensors.range_sigma_m": 0.0})
    start = generate(s, 1.0, 0.0)
    lat, lon, alt = np.full(50_000, start.lat[0]), start.lon[0], start.alt[0]
    z, out = sensors.laser_range(s, lat, lon, alt, np.zeros(50_000), np.random.default_rng(3))
    n, k = out.size, out.sum()
    lo, hi = scipy.stats.binom.ppf([0.005, 0.995], n, 0.2)
    assert lo <= k <= hi
    _, r_true = sensors.line_of_sight(lat, lon, alt, STATION)
    np.testing.assert_allclose(r_true - z, 300.0 * out, atol=1e-6)
    z0, out0 = sensors.laser_range(S, lat[:100], lon, alt, 0.0, np.random.default_rng(3))
    assert not out0.any()


# ------------------------------------------------------------------------------- attitude


def test_attitude_helpers_match_scipy():
    r = np.random.default_rng(2)
    e = r.uniform([-1, -0.5, 0], [1, 0.5, 2 * np.pi], (10, 3))
    C = attitude.euler_to_dcm(e[:, 0], e[:, 1], e[:, 2])
    np.testing.assert_allclose(C, sst.Rotation.from_euler("ZYX", e[:, ::-1]).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(np.stack(attitude.dcm_to_euler(C), -1), e, atol=1e-12)
    phi = r.normal(0, [1e-3, 1e-3, 0.3], (10, 3))
    R = sensors.rotation_exp(phi)
    np.testing.assert_allclose(R, sst.Rotation.from_rotvec(phi).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(ins.rotation_log(R), phi, rtol=1e-9, atol=1e-15)
    # a pure heading error: the INS yaw is the true yaw - eps_Z
    _, _, yaw = sensors.ins_attitude(0.0, 0.0, 1.0, np.array([0.0, 0.0, 3.6e-3]))
    assert yaw == pytest.approx(1.0 - 3.6e-3, abs=1e-15)


def test_sensors_through_ins_attitude_equal_expected_measurement():
    """Truth -> ECEF range and body resolver angles -> INS attitude -> platform angles, against
    model.expected_measurement(x) at the INS-indicated position: two independent routes."""
    quiet = S.replace(**{"sensors.range_sigma_m": 0.0, "sensors.azimuth_sigma_rad": 0.0,
                         "sensors.elevation_sigma_rad": 0.0})
    traj = generate(quiet, 7.0)  # points round the whole orbit, banked
    r = np.random.default_rng(4)
    sig = np.sqrt(np.diag(model.initial_covariance(S)))
    x = r.standard_normal((3, len(traj), model.N)) * sig * 2
    lat, lon, alt = truth.indicated_position(x, traj.lat, traj.lon, traj.alt)
    np.testing.assert_allclose(np.stack(model.corrected_position(x, lat, lon, alt)),
                               np.broadcast_to(np.stack([traj.lat, traj.lon, traj.alt])[:, None], (3,) + lat.shape),
                               rtol=0, atol=1e-12)
    roll, pitch, yaw = sensors.ins_attitude(traj.roll, 0.0, traj.heading, x[..., 4:7])
    b_az, b_el = sensors.resolver_angles(quiet, traj.lat, traj.lon, traj.alt, traj.heading, traj.roll,
                                         np.random.default_rng(0), x.shape[:2])
    p_az, p_el = attitude.platform_angles(b_az, b_el, roll, pitch, yaw)
    rng_m, _ = sensors.laser_range(quiet, traj.lat, traj.lon, traj.alt, x[..., model.IDX["dR"]], r)
    z = model.expected_measurement(x, lat, lon, alt, STATION)
    assert np.abs(model.wrap_pi(p_az - z[..., 1])).max() < 1e-9
    assert np.abs(p_el - z[..., 2]).max() < 1e-9
    assert np.abs(rng_m - z[..., 0]).max() < 1e-6
    assert (p_el < 0).all(), "station below the level platform: negative elevation"
    # clockwise orbit: the station is abeam the right wing, and the right-wing-down bank lifts
    # it in the body frame: body elevation = roll - depression, the depression being
    # atan(height / radius) plus d / 2R for the Earth's curvature (0.8 mrad at 10 km)
    assert np.abs(np.degrees(b_az) - 90).max() < 0.1
    depression = np.arctan2(1000.0, 1e4) + 1e4 / (2 * 6.371e6)
    np.testing.assert_allclose(b_el[0], traj.roll - depression, atol=1e-4)  # ellipsoid: +-3e-5


def test_azimuth_bias_and_resolver_noise():
    s = S.replace(**{"sensors.azimuth_bias_rad": 2e-3})
    traj = generate(s, 10.0)
    quiet = s.replace(**{"sensors.azimuth_sigma_rad": 0.0, "sensors.elevation_sigma_rad": 0.0,
                         "sensors.azimuth_bias_rad": 0.0})
    a0, e0 = sensors.resolver_angles(quiet, traj.lat, traj.lon, traj.alt, traj.heading, traj.roll,
                                      np.random.default_rng(0))
    a, e = sensors.resolver_angles(s, traj.lat, traj.lon, traj.alt, traj.heading, traj.roll,
                                   np.random.default_rng(5), (400, len(traj)))
    da, de = (a - a0 - 2e-3).ravel(), (e - e0).ravel()
    assert abs(da.mean()) < 3 * 3.5e-3 / np.sqrt(da.size)
    assert_variance(da, 3.5e-3**2)
    assert_variance(de, 3.5e-3**2)


# ------------------------------------------------------------------------------- truth


def test_psd_sqrt_reproduces_semidefinite_qd_to_relative_precision():
    traj = generate(S, 1.0, 20.0)
    Qd = full_series(S, traj, "full").Qd
    L = truth.psd_sqrt(Qd)
    d = np.sqrt(np.diagonal(Qd, axis1=-2, axis2=-1))
    scale = np.where(d > 0, d, 1.0)
    err = (L @ np.swapaxes(L, -1, -2) - Qd) / (scale[..., :, None] * scale[..., None, :])
    assert np.abs(err).max() < 1e-10


def _eigen_sqrt(Q: np.ndarray) -> np.ndarray:
    """The eigen square root psd_sqrt took before (scaled to unit diagonal): the control the
    continuity test shows failing."""
    d = np.sqrt(np.diagonal(Q, axis1=-2, axis2=-1))
    lam, V = np.linalg.eigh(Q / (d[..., :, None] * d[..., None, :]))
    return d[..., :, None] * V * np.sqrt(np.clip(lam, 0.0, None))[..., None, :]


def _near_degenerate() -> np.ndarray:
    """A covariance with widely spread scales whose correlation matrix repeats every eigenvalue
    (to rounding), as two identical processes on two axes do: a 3 x 3 correlation block twice,
    the states interleaved."""
    g = np.random.default_rng(8)
    B = g.standard_normal((3, 3))
    A = B @ B.T + np.eye(3)
    a = np.sqrt(np.diag(A))
    C = np.kron(np.eye(2), A / np.outer(a, a))
    p = g.permutation(6)
    scale = 10.0 ** np.linspace(-9, 3, 6)
    return C[np.ix_(p, p)] * np.outer(scale, scale)


def test_psd_sqrt_factors_definite_singular_and_rank_deficient_matrices():
    g = np.random.default_rng(3)
    A = g.standard_normal((5, 5)) * 10.0 ** np.arange(-6, -1)[:, None]
    pd = A @ A.T
    zero_rows = np.zeros((7, 7))  # two states of exactly zero variance
    keep = [0, 2, 3, 5, 6]
    zero_rows[np.ix_(keep, keep)] = pd
    B = g.standard_normal((5, 3))
    deficient = B @ B.T  # rank 3 of 5
    for Q in (pd, zero_rows, deficient, np.zeros((4, 4)), _near_degenerate()):
        L = truth.psd_sqrt(Q)
        d = np.sqrt(np.diag(Q))
        s = np.where(d > 0, d, 1.0)
        np.testing.assert_allclose((L @ L.T) / np.outer(s, s), Q / np.outer(s, s), rtol=0, atol=1e-13)
    assert not truth.psd_sqrt(zero_rows)[[1, 4]].any()  # the zero-variance states get no noise
    assert np.allclose(np.triu(truth.psd_sqrt(pd), 1), 0.0)  # Cholesky where it exists: lower triangular
    # a stack mixing both kinds factors each on its own route
    stack = np.stack([pd, deficient])
    L = truth.psd_sqrt(stack)
    np.testing.assert_allclose(L @ np.swapaxes(L, -1, -2), stack, rtol=0, atol=1e-13 * np.abs(stack).max())
    np.testing.assert_array_equal(L[0], truth.psd_sqrt(pd))


def test_psd_sqrt_is_continuous_where_the_eigen_root_jumps():
    """A seeded linear-truth draw must not jump when Qd moves by rounding: perturbing Q by 1e-15
    relative moves the factor by about that much, while the eigen root (its eigenvectors free to
    turn in the repeated eigenspace) moves by O(1)."""
    Q = _near_degenerate()
    g = np.random.default_rng(9)
    E = g.standard_normal(Q.shape)
    Q2 = Q * (1.0 + 1e-15 * (E + E.T) / 2)
    d = np.sqrt(np.diag(Q))[:, None]

    def moved(f) -> float:
        return float(np.abs((f(Q2) - f(Q)) / d).max())

    assert moved(truth.psd_sqrt) < 1e-13
    assert moved(_eigen_sqrt) > 1e-3  # the control: the old square root fails this test


def test_linear_truth_covariance_matches_propagated_p():
    traj = generate(S, 1.0, 300.0)
    runs = 4000
    x = truth.sample_linear_errors(S, traj, runs, np.random.default_rng(21))
    series = full_series(S, traj, "full")
    P = series.P0.copy()
    Ps = [P]
    for k in range(len(traj) - 1):
        P = series.Phi[k] @ P @ series.Phi[k].T + series.Qd[k]
        Ps.append(P)
    names, times = ("dr_N", "dv_E", "eps_N", "eps_Z", "na_N", "dh1", "dR"), (0, 100, 300)
    p = 1 - 0.01 / (len(names) * len(times))  # Bonferroni: the whole family at 99 %
    for k in times:
        for name in names:
            i = model.IDX[name]
            assert_variance(x[:, k, i], Ps[k][i, i], p=p)
    # a correlation the dynamics create: dv_N with eps_E (g eps_E drives dv_N)
    i, j = model.IDX["dv_N"], model.IDX["eps_E"]
    rho = Ps[300][i, j] / np.sqrt(Ps[300][i, i] * Ps[300][j, j])
    r_hat = np.corrcoef(x[:, 300, i], x[:, 300, j])[0, 1]
    assert abs(np.arctanh(r_hat) - np.arctanh(rho)) < 2.6 / np.sqrt(runs - 3)


def test_markov_paths_stationary_sigma_and_correlation():
    t = np.arange(0, 61.0)
    x = ins.markov_paths(S, t, 3000, np.random.default_rng(8))
    tau, sig = model.markov_parameters(S)
    j = 10  # dh1, T = 5 s
    assert_variance(x[:, -1, j], sig[j] ** 2)
    assert_variance(x[:, -1, 0], sig[0] ** 2)
    r = np.corrcoef(x[:, 30, j], x[:, 31, j])[0, 1]
    assert abs(np.arctanh(r) - np.arctanh(np.exp(-1 / tau[j]))) < 2.6 / np.sqrt(3000 - 3)
    det = ins.markov_paths(S, t, 1, None, x0=sig[None], noise=False)
    np.testing.assert_allclose(det[0], sig * np.exp(-t[:, None] / tau), rtol=1e-12)


def deterministic_errors(s: Scenario, traj):
    """Table-size initial INS errors and instrument errors with mixed signs, no noise."""
    sig = np.sqrt(np.diag(model.initial_covariance(s)))
    signs = np.array([1, -1, 1, -1, 1, 1, -1, 1, -1, 1, 1, -1, 1, 1, -1, -1, 1, 1, 1, 1.0])
    x0 = sig * signs
    return x0, ins.markov_paths(s, traj.t, 1, None, x0=x0[None, model.MARKOV], noise=False)


def linear_propagation(s, traj, x0, which):
    series = full_series(s, traj, which)
    x = np.empty((len(traj), model.N))
    x[0] = x0
    for k in range(len(traj) - 1):
        x[k + 1] = series.Phi[k] @ x[k]
    return x


def test_nonlinear_ins_agrees_with_linear_full_model():
    """Over 300 s of the orbit the mechanized INS errors follow x_{k+1} = Phi_k x_k of the
    full model to within 2 % of how far each error moved; the paper model, without Coriolis,
    misses by far more. Of what is left, the second-order part (x(1) - 10 x(0.1), errors scaled
    by 0.1) is the larger; the first-order rest (mismatch at 0.1 scale, about 0.5 %) is the
    linear model holding A at the start of each 1 s step."""
    traj = generate(S, 1.0, 300.0)
    x0, markov = deterministic_errors(S, traj)
    x_nl = ins.nonlinear_errors(S, traj, x0[None], markov)[0]
    np.testing.assert_array_equal(x_nl[:, model.MARKOV], markov[0])
    np.testing.assert_allclose(x_nl[0], x0, rtol=1e-9, atol=1e-12)
    miss = {}
    x_lin = {which: linear_propagation(S, traj, x0, which) for which in ("full", "paper")}
    moved = np.abs(x_lin["full"][:, :7] - x0[:7]).max(axis=0)
    for which in ("full", "paper"):
        miss[which] = np.abs(x_nl[:, :7] - x_lin[which][:, :7]).max(axis=0) / moved
    assert miss["full"].max() < 0.02, miss["full"]
    assert (miss["paper"][:4] > 5 * miss["full"][:4]).all(), (miss["paper"], miss["full"])
    x_small = ins.nonlinear_errors(S, traj, 0.1 * x0[None], 0.1 * markov)[0]
    second_order = np.abs(x_nl[:, :7] - 10 * x_small[:, :7]).max(axis=0) / moved
    first_order = np.abs(10 * x_small[:, :7] - x_lin["full"][:, :7]).max(axis=0) / moved
    assert second_order.max() < 0.02 and first_order.max() < 0.01, (second_order, first_order)


def test_nonlinear_truth_sample_covariance_near_linear_p():
    traj = generate(S, 1.0, 300.0)
    x = ins.sample_nonlinear_errors(S, traj, 1500, np.random.default_rng(13))
    series = full_series(S, traj, "full")
    P = series.P0.copy()
    for k in range(len(traj) - 1):
        P = series.Phi[k] @ P @ series.Phi[k].T + series.Qd[k]
    names = ("dr_E", "dv_N", "dv_E", "eps_E", "eps_Z", "sa_N", "dh2")
    for name in names:
        i = model.IDX[name]
        assert_variance(x[:, -1, i], P[i, i], p=1 - 0.01 / len(names))


# ------------------------------------------------------------------------------- sortie


def test_sortie_reproducible_and_consistent():
    s = S.replace(**{"orbit.circuits": 0.3, "faults.outlier_fraction": 0.1})
    a, b = simulate(s, runs=4), simulate(s, runs=4)
    for f in ("x_true", "lat", "range_m", "platform_az", "outlier"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    c = simulate(s.replace(**{"sim.seed": 2}), runs=4)
    assert not np.array_equal(a.range_m, c.range_m)
    K1, M = len(a.traj), len(a.epochs)
    assert a.x_true.shape == (4, K1, model.N) and a.vel.shape == (4, K1, 2) and a.attitude.shape == (4, K1, 3)
    assert a.z.shape == (4, M, 3) and M == a.measured.sum()
    np.testing.assert_allclose(a.alt - a.traj.alt, a.x_true[..., 17] + a.x_true[..., 18])
    np.testing.assert_allclose(a.vel[..., 0] - a.traj.v_n, a.x_true[..., 2])
    # measurements minus h(x_true): just the sensor noise (outliers excluded)
    zh = model.expected_measurement(a.x_true[:, a.epochs], a.lat[:, a.epochs], a.lon[:, a.epochs],
                                    a.alt[:, a.epochs], STATION)
    y = model.measurement_residual(a.z, zh)
    good = ~a.outlier
    assert np.abs(y[..., 0][good]).max() <= 2 * np.sqrt(1.5) * s.sensors.range_sigma_m + 1e-6
    assert np.allclose(y[..., 0][~good], -300.0, atol=2 * np.sqrt(1.5) * 5.0 + 1e-6)
    assert np.abs(y[..., 1:]).max() < 6 * 3.5e-3
    n = simulate(s, runs=2, truth="nonlinear")
    assert n.truth == "nonlinear" and n.x_true.shape == (2, K1, model.N)
    with pytest.raises(ValueError):
        simulate(s, runs=1, truth="magic")
