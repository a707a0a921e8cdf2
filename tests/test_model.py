"""The error model against independent references: finite differences of nonlinear
geometry and of an independently written nonlinear INS error propagation, fine-step
integration, pymap3d and filterpy."""

import numpy as np
import pymap3d
import pytest
import scipy.linalg
from filterpy.kalman import KalmanFilter

from sim.trajectory import generate
from vorcal_link import analysis, geometry, model
from vorcal_link.config import Scenario
from vorcal_link.filters import full_series

S = Scenario()
STATION = model.Station.from_scenario(S)
rng = np.random.default_rng(7)


def random_geometries(n: int):
    """Aircraft around the station: 2-25 km out, any bearing, 300-3000 m up."""
    b = rng.uniform(0, 2 * np.pi, n)
    d = rng.uniform(2e3, 25e3, n)
    h = rng.uniform(300, 3000, n)
    lat, lon, alt = geometry.offset_to_geodetic(STATION.lat, STATION.lon, STATION.alt,
                                                d * np.cos(b), d * np.sin(b), STATION.alt + h)
    return lat, lon, alt


def test_geodesy_matches_pymap3d():
    lat, lon, alt = random_geometries(20)
    ours = geometry.ned_offset(STATION.lat, STATION.lon, STATION.alt, lat, lon, alt)
    theirs = np.array(pymap3d.geodetic2ned(np.degrees(lat), np.degrees(lon), alt,
                                           np.degrees(STATION.lat), np.degrees(STATION.lon), STATION.alt))
    np.testing.assert_allclose(ours, theirs.T, atol=1e-6)


def test_expected_measurement_is_range_and_line_of_sight_at_zero_error():
    lat, lon, alt = random_geometries(5)
    z = model.expected_measurement(np.zeros((5, model.N)), lat, lon, alt, STATION)
    ned = geometry.ned_offset(lat, lon, alt, STATION.lat, STATION.lon, STATION.alt)
    az, el, srange = pymap3d.ned2aer(ned[:, 0], ned[:, 1], ned[:, 2])
    np.testing.assert_allclose(z[:, 0], srange, rtol=1e-12)
    np.testing.assert_allclose(np.degrees(model.wrap_pi(z[:, 1])) % 360, az, atol=1e-9)
    np.testing.assert_allclose(np.degrees(z[:, 2]), el, atol=1e-9)
    assert (z[:, 2] < 0).all(), "the station is below the aircraft: negative LOS elevation"


def test_measurement_matrix_equals_central_differences_of_h():
    lat, lon, alt = random_geometries(40)
    D = model.measurement_matrix(lat, lon, alt, STATION)
    steps = np.array([0.1, 0.1, 1, 1, 1e-5, 1e-5, 1e-5] + [1.0] * 10 + [0.1, 0.1, 0.1])
    fd = np.zeros_like(D)
    for j in range(model.N):
        dx = np.zeros((len(lat), model.N))
        dx[:, j] = steps[j]
        zp = model.expected_measurement(dx, lat, lon, alt, STATION)
        zm = model.expected_measurement(-dx, lat, lon, alt, STATION)
        fd[:, :, j] = model.measurement_residual(zp, zm) / (2 * steps[j])
    # element by element, each relative to its own size over all geometries
    scale = np.maximum(np.abs(fd).max(axis=0), np.abs(D).max(axis=0))
    scale = np.where(scale > 1e-9, scale, 1.0)  # structural zeros: compare absolutely
    np.testing.assert_allclose(D / scale, fd / scale, atol=1e-7)
    # the paper's elements it got right: dR enters range with 1, eps_Z enters azimuth with -1
    assert np.allclose(D[:, 0, model.IDX["dR"]], 1.0)
    assert np.allclose(D[:, 1, model.IDX["eps_Z"]], -1.0)


# ---------------------------------------------------------------- nonlinear INS error rates


def skew(a):
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def nonlinear_error_rates(x, lat, v, f, s: Scenario, full: bool):
    """d(error)/dt written from the INS equations, not from the linear model.

    True motion: level flight at latitude lat with velocity v (N, E) and horizontal specific
    force f. The INS integrates what its misaligned, biased instruments report; the error
    rates are the computed rates minus the true ones.
    """
    w, r, g = s.earth.rate, s.earth.radius_m, s.earth.gravity
    tau, _ = model.markov_parameters(s)
    dr, dv, eps = x[0:2], x[2:4], x[4:7]
    nw, sw, na, sa = x[7:10], x[10:13], x[13:15], x[15:17]
    lat_c = lat + dr[0] / r
    v_c = v + dv

    def w_in(L, vel):  # navigation frame rate, NED
        return np.array([w * np.cos(L) + vel[1] / r, -vel[0] / r, -w * np.sin(L) - vel[1] * np.tan(L) / r])

    def w_ie(L):
        return np.array([w * np.cos(L), 0.0, -w * np.sin(L)])

    C = scipy.linalg.expm(-skew(eps))  # true nav -> platform
    f3 = np.array([f[0], f[1], -g])
    f_sensed = C @ f3
    f_p = f_sensed.copy()
    f_p[:2] += na + sa * f_sensed[:2]

    def coriolis(L, vel):
        om = 2 * w_ie(L) + (w_in(L, vel) - w_ie(L))
        return np.cross(om, np.array([vel[0], vel[1], 0.0]))[:2]

    if full:
        dv_dot = (f_p[:2] - coriolis(lat_c, v_c)) - (f3[:2] - coriolis(lat, v))
        drE_dot = (-np.tan(lat) * v[0] * dr[1] / r
                   + r * np.cos(lat) * (v_c[1] / (r * np.cos(lat_c)) - v[1] / (r * np.cos(lat))))
    else:
        dv_dot = f_p[:2] - f3[:2]
        drE_dot = dv[1]
    cmd = w_in(lat_c, v_c)
    w_ip = cmd + nw + sw * cmd
    C_dot = C @ skew(w_in(lat, v)) - skew(w_ip) @ C
    M = C_dot @ C.T  # = -[eps_dot x] to first order
    eps_dot = -np.array([M[2, 1], M[0, 2], M[1, 0]])
    markov = -x[7:] / tau
    return np.concatenate([[dv[0], drE_dot], dv_dot, eps_dot, markov])


@pytest.mark.parametrize("which", ["full", "paper"])
@pytest.mark.parametrize("seed", range(6))
def test_system_matrix_equals_jacobian_of_nonlinear_ins_errors(which, seed):
    r_ = np.random.default_rng(seed)
    lat = np.radians(r_.uniform(-70, 70))
    v = r_.uniform(-250, 250, 2)
    f = r_.uniform(-3, 3, 2)
    A = model.system_matrix(lat, v[0], v[1], f[0], f[1], S, which)
    steps = np.array([10.0, 10.0, 1e-3, 1e-3, 1e-6, 1e-6, 1e-6, 1e-9, 1e-9, 1e-9, 1e-5, 1e-5, 1e-5,
                      1e-5, 1e-5, 1e-5, 1e-5, 1.0, 1.0, 1.0])
    J = np.zeros((model.N, model.N))
    for j in range(model.N):
        dx = np.zeros(model.N)
        dx[j] = steps[j]
        J[:, j] = (nonlinear_error_rates(dx, lat, v, f, S, which == "full")
                   - nonlinear_error_rates(-dx, lat, v, f, S, which == "full")) / (2 * steps[j])
    np.testing.assert_allclose(A, J, rtol=1e-5, atol=1e-12)


def test_paper_and_full_models_differ_only_by_coriolis_and_transport():
    A_p = model.system_matrix(np.radians(60), 100.0, 50.0, 1.0, -0.5, S, "paper")
    A_f = model.system_matrix(np.radians(60), 100.0, 50.0, 1.0, -0.5, S, "full")
    changed = {(i, j) for i, j in zip(*np.nonzero(A_p != A_f), strict=True)}
    rows = {model.STATES[i] for i, _ in changed}
    assert rows == {"dr_E", "dv_N", "dv_E"}


def test_markov_noise_keeps_table_1_sigma():
    """q = 2 sigma^2 / T: the discretised Markov states stay at their stationary sigma."""
    A = model.system_matrix(np.radians(60), 0.0, 0.0, 0.0, 0.0, S)
    Phi, Qd = model.discretize(A, model.process_noise_intensity(S), 30.0)
    P = model.initial_covariance(S)
    P_next = Phi @ P @ Phi.T + Qd
    np.testing.assert_allclose(np.diag(P_next)[7:], np.diag(P)[7:], rtol=1e-9)


def test_van_loan_matches_fine_step_integration():
    traj = generate(S, dt=1.0, t_end=2.0)
    f_n, f_e = model.specific_force(traj.lat, traj.v_n, traj.v_e, traj.a_n, traj.a_e, S)
    A = model.system_matrix(traj.lat[0], traj.v_n[0], traj.v_e[0], f_n[0], f_e[0], S, "full")
    Qc = model.process_noise_intensity(S)
    dt = 30.0
    Phi, Qd = model.discretize(A, Qc, dt)
    # RK4 on Phi' = A Phi and Qd' = A Qd + Qd A^T + Qc, 3000 sub-steps
    n_sub = 3000
    h = dt / n_sub
    P, Q = np.eye(model.N), np.zeros((model.N, model.N))

    def rates(P, Q):
        return A @ P, A @ Q + Q @ A.T + Qc

    for _ in range(n_sub):
        k1 = rates(P, Q)
        k2 = rates(P + h / 2 * k1[0], Q + h / 2 * k1[1])
        k3 = rates(P + h / 2 * k2[0], Q + h / 2 * k2[1])
        k4 = rates(P + h * k3[0], Q + h * k3[1])
        P = P + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        Q = Q + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    np.testing.assert_allclose(Phi, P, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(Qd, Q, rtol=1e-7, atol=1e-20)


def test_filter_covariance_agrees_with_filterpy_step_for_step():
    s = S.replace(**{"orbit.circuits": 0.5})
    traj = generate(s)
    series = full_series(s, traj, "paper")
    measured = analysis.measurement_schedule(s, traj)
    ours = analysis.filter_covariance(series, measured)
    kf = KalmanFilter(dim_x=model.N, dim_z=3)
    kf.P = series.P0.copy()
    kf.x = np.zeros((model.N, 1))
    for k in range(len(traj)):
        np.testing.assert_allclose(kf.P, ours.prior[k], rtol=1e-9, atol=1e-18)
        if measured[k]:
            kf.H, kf.R = series.D[k], series.R[k]
            kf.update(np.zeros((3, 1)))
            np.testing.assert_allclose(kf.K, ours.gains[k], rtol=1e-8, atol=1e-15)
        np.testing.assert_allclose(kf.P, ours.post[k], rtol=1e-9, atol=1e-18)
        if k < len(traj) - 1:
            kf.F, kf.Q = series.Phi[k], series.Qd[k]
            kf.predict()
    assert measured.sum() >= 9


def _expm_power_series(M: np.ndarray, max_terms: int = 40) -> np.ndarray:
    """exp(M) = sum_k M^k / k!, summed until a term is below rounding: an independent check of
    scipy's scaling and squaring on these nearly nilpotent matrices."""
    E, term = np.eye(M.shape[-1]) + M, M
    for k in range(2, max_terms):
        term = (term @ M) / k
        E = E + term
        if np.all(np.abs(term) <= 1e-17 * np.maximum(np.abs(E), 1e-300)):
            return E
    raise AssertionError("power series did not converge")


def test_van_loan_expm_equals_the_power_series():
    """discretize (the block Van Loan exponential, one matrix and a stack) against the summed power series."""
    A = model.system_matrix(np.radians([60, 45]), [80.0, -120.0], [60.0, 30.0], [1.0, -0.3], [-0.8, 1.2], S, "full")
    Qc = model.process_noise_intensity(S)
    n = model.N
    for dt in (0.2, 1.0, 2.0):  # 30 s steps: test_van_loan_matches_fine_step_integration
        Phi, Qd = model.discretize(A, Qc, dt)
        for b in range(2):
            M = np.zeros((2 * n, 2 * n))
            M[:n, :n], M[:n, n:], M[n:, n:] = -A[b], Qc, A[b].T
            E = _expm_power_series(M * dt)
            np.testing.assert_allclose(Phi[b], E[n:, n:].T, rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(Qd[b], E[n:, n:].T @ E[:n, n:], rtol=1e-10, atol=1e-22)
            Phi1, Qd1 = model.discretize(A[b], Qc, dt)  # unbatched gives the same
            np.testing.assert_allclose(Phi1, Phi[b], rtol=1e-14, atol=1e-17)
            np.testing.assert_allclose(Qd1, Qd[b], rtol=1e-12, atol=1e-24)


SCEN_NOISE = Scenario().replace(**{"filter.reduced_treatment": "noise"})


def test_reduced_phi_is_the_kept_block_of_the_full_phi():
    """The dropped Markov states are driven by noise alone (their rows of A are zero outside
    the diagonal), so A is block triangular and exp(A dt) restricted to the kept states is
    exp(A_kk dt): a reduced filter's Phi is a sub-block of the full one (``noise`` treatment;
    a ``consider`` filter carries all 20 states)."""
    from vorcal_link.filters import DESIGNS, process_constants, process_model

    S = SCEN_NOISE

    A = model.system_matrix(np.radians(60), 80.0, 60.0, 1.0, -0.8, S, "full")
    Phi_full, _ = model.discretize(A, model.process_noise_intensity(S), 1.0)
    for name in ("12", "10"):
        d = DESIGNS[name]
        k, dropped = d.indices, d.dropped
        assert not A[np.ix_(dropped, k)].any()
        np.testing.assert_array_equal(A[np.ix_(dropped, dropped)], np.diag(np.diag(A[np.ix_(dropped, dropped)])))
        Phi, Qd = process_model(S, d, A, 1.0)
        np.testing.assert_allclose(Phi, Phi_full[np.ix_(k, k)], rtol=1e-13, atol=1e-16)
        # cached constants give the same step as computing them afresh
        Phi_c, Qd_c = process_model(S, d, A, 1.0, process_constants(S, d))
        np.testing.assert_array_equal(Phi_c, Phi)
        np.testing.assert_array_equal(Qd_c, Qd)
        # and the reduced Qd is its own: more noise than the kept block of the full Qd
        _, Qd_full = model.discretize(A, model.process_noise_intensity(S), 1.0)
        assert np.trace(Qd) > np.trace(Qd_full[np.ix_(k, k)])


def test_gate_threshold_is_the_chi_square_quantile():
    from scipy.stats import chi2

    from vorcal_link import kalman

    for p, dof in ((0.9999, 1), (0.99, 3), (0.5, 2)):
        assert kalman.gate_threshold(p, dof) == pytest.approx(chi2.ppf(p, dof), rel=1e-12)
    assert kalman.gate_threshold(0.0) == np.inf


def test_long_steps_equal_composed_short_steps():
    """A day-long gap (a clock jump) is discretised by halving and doubling, not overflowed."""
    A = model.system_matrix(np.radians(60), 0.0, 0.0, 0.0, 0.0, S, "full")
    Qc = model.process_noise_intensity(S)
    Phi, Qd = model.discretize(A, Qc, 4 * 3600.0)
    P1, Q1 = model.discretize(A, Qc, 30.0)
    P, Q = np.eye(model.N), np.zeros((model.N, model.N))
    for _ in range(480):
        P, Q = P1 @ P, P1 @ Q @ P1.T + Q1
    assert np.isfinite(Phi).all() and np.isfinite(Qd).all()
    np.testing.assert_allclose(Phi, P, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(np.diag(Qd), np.diag(Q), rtol=1e-6)


def test_divergence_check_finds_a_covariance_that_is_not_positive_definite():
    from vorcal_link.estimator import ErrorStateFilter
    from vorcal_link.filters import DESIGNS

    f = ErrorStateFilter(S, DESIGNS["10"], runs=3)
    assert f.is_positive_definite().all()
    f.P[1, 0, 0] = -1.0
    f.P[2, 3, 3] = np.nan
    assert f.is_positive_definite().tolist() == [True, False, False]


def test_written_out_cross_product_is_numpys_bit_for_bit():
    rng = np.random.default_rng(7)
    for a_shape, b_shape in (((3,), (3,)), ((5, 3), (5, 3)), ((5, 3), (3,)), ((2, 4, 3), (4, 3))):
        a, b = rng.standard_normal(a_shape), rng.standard_normal(b_shape)
        assert np.array_equal(model._cross(a, b), np.cross(a, b))
