"""Monte Carlo against independent references: filterpy's KalmanFilter run one run at a time on
the same draws, the covariance analysis through chi-square bounds on the sample variance, and
NEES consistency for the linear truth and for the live EKF on the nonlinear INS."""

import json

import numpy as np
import pytest
import scipy.stats
from filterpy.kalman import KalmanFilter

from sim import montecarlo as mc
from sim.trajectory import generate
from vorcal_link import analysis, cli, kalman, model
from vorcal_link.config import Scenario
from vorcal_link.filters import DESIGNS, filter_series, full_series, state_selection

S = Scenario()


def filterpy_runs(s, traj, design, y, gate: bool = False):
    """Reference: one filterpy KalmanFilter per run, predicted every 1 s step with the filter's
    Phi, Qd and updated at the epochs with its D, R. With ``gate`` the components the live filter
    would reject (nu_i^2 / S_ii above the gate) get a zero row in H and a zero measurement."""
    fs = filter_series(s, traj, design)
    measured = analysis.measurement_schedule(s, traj)
    threshold = kalman.gate_threshold(s.filter.gate_probability)
    runs, M = y.shape[:2]
    out_prior, out_post = np.empty((runs, M, fs.n)), np.empty((runs, M, fs.n))
    for r in range(runs):
        kf = KalmanFilter(dim_x=fs.n, dim_z=3)
        kf.x, kf.P = np.zeros((fs.n, 1)), fs.P0.copy()
        m = 0
        for k in range(len(traj)):
            if measured[k]:
                out_prior[r, m] = kf.x[:, 0]
                H, z = fs.D[k], y[r, m][:, None]
                if gate:
                    nu = z[:, 0] - H @ kf.x[:, 0]
                    keep = nu**2 / np.diag(H @ kf.P @ H.T + fs.R[k]) <= threshold
                    H, z = H * keep[:, None], np.where(keep[:, None], z, 0.0)
                kf.update(z, R=fs.R[k], H=H)
                out_post[r, m] = kf.x[:, 0]
                m += 1
            if k < len(traj) - 1:
                kf.predict(F=fs.Phi[k], Q=fs.Qd[k])
    return out_prior, out_post


def linear_draws(s, runs, seed):
    traj = generate(s, s.filter.step_s)
    epochs = np.flatnonzero(analysis.measurement_schedule(s, traj))
    x, y = mc.linear_sortie(s, traj, epochs, runs, np.random.default_rng(seed))
    return traj, epochs, x, y


def test_linear_truth_draws_the_noise_of_the_filters_own_r():
    """Consistent by construction: the linear truth's measurement noise w = y - D_t x, whitened
    with the filter's own per-shot R (the body-frame resolver noise mapped to the platform
    angles), is white and of unit variance. A tight orbit banked 30 deg, 3 km above the station,
    makes the map large (the azimuth variance about 1.9 x Table 2's), so the unmapped R fails here."""
    from vorcal_link.measurements import TargetSight

    s = S.replace(**{"sensors.range_noise": "gaussian", "orbit.radius_m": 3000.0, "orbit.speed_mps": 130.0,
                     "orbit.altitude_m": 3000.0})
    traj, epochs, x, y = linear_draws(s, 4000, 31)
    series = full_series(s, traj, s.truth.model)
    R = series.R[epochs]
    w = y - np.einsum("mij,rmj->rmi", series.D[epochs], x)
    u = np.einsum("mij,rmj->rmi", np.linalg.inv(np.linalg.cholesky(R)), w)  # white if R is w's covariance
    n = u.shape[0] * u.shape[1]
    lo, hi = scipy.stats.chi2.ppf([0.0005, 0.9995], n) / n
    for j in range(3):
        assert lo < np.mean(u[..., j] ** 2) < hi, (j, np.mean(u[..., j] ** 2))
    assert abs(np.mean(u[..., 1] * u[..., 2])) < 3.3 / np.sqrt(n)
    R_b = TargetSight.from_scenario(s).R
    assert np.mean(w[..., 1] ** 2) / R_b[1, 1] > 1.5  # what the filter would miss without the map


def test_truth_at_epochs_has_the_covariance_of_the_stepped_model():
    """Drawing the linear truth at the epochs through the composed transition and noise gives
    the covariance that stepping P_{k+1} = Phi P Phi^T + Qd second by second gives."""
    s = S.replace(**{"orbit.circuits": 0.5})
    traj = generate(s, s.filter.step_s)
    epochs = np.flatnonzero(analysis.measurement_schedule(s, traj))
    series = full_series(s, traj, s.truth.model)
    x = mc.sample_linear_at_epochs(series, epochs, 3000, np.random.default_rng(4))
    P, Ps = series.P0.copy(), []
    for k in range(len(traj)):
        Ps.append(P)
        if k < len(traj) - 1:
            P = series.Phi[k] @ P @ series.Phi[k].T + series.Qd[k]
    names, ms = ("dr_N", "dr_E", "dv_E", "eps_N", "eps_Z", "nw_E", "sa_N", "dh1", "dR"), (3, len(epochs) - 1)
    p = 1 - 0.01 / (len(names) * len(ms))
    for m in ms:
        for name in names:
            i = model.IDX[name]
            assert variance_inside(x[:, m, i], np.sqrt(Ps[epochs[m]][i, i]), p), name
    # a correlation the dynamics build up over the interval: dv_N with eps_E
    i, j, m = model.IDX["dv_N"], model.IDX["eps_E"], len(epochs) - 1
    P = Ps[epochs[m]]
    rho = P[i, j] / np.sqrt(P[i, i] * P[j, j])
    assert abs(np.arctanh(np.corrcoef(x[:, m, i], x[:, m, j])[0, 1]) - np.arctanh(rho)) < 2.6 / np.sqrt(2997)


def assert_close_scaled(a, b, scale, rtol=1e-9):
    """|a - b| <= rtol (|b| + scale): relative where the value is large, scaled by the state's
    initial sigma where it crosses zero."""
    assert np.all(np.abs(a - b) <= rtol * (np.abs(b) + scale)), np.max(np.abs(a - b) / (np.abs(b) + scale))


@pytest.mark.parametrize("name", ["20", "10"])
def test_vectorised_linear_mc_equals_filterpy_loop(name):
    # the reference is a plain reduced-order KalmanFilter: the noise treatment of dropped states
    s = S.replace(**{"orbit.circuits": 0.5, "sim.seed": 3, "filter.reduced_treatment": "noise"})
    d = DESIGNS[name]
    traj, epochs, x, y = linear_draws(s, 4, seed=3)
    ref_prior, ref_post = filterpy_runs(s, traj, d, y)
    # the MC itself, from the scenario seed: the same draws, the errors of the same estimates
    res = mc.run_montecarlo(s, 4, "linear", [d])[name]
    sel = state_selection(s, d)
    scale = np.sqrt(np.diag(sel @ model.initial_covariance(s) @ sel.T))
    e_ref = x @ sel.T - ref_post
    assert_close_scaled(res.pos_err_post_m, e_ref[..., :2], scale[:2])
    assert_close_scaled(res.pos_err_prior_m, (x @ sel.T - ref_prior)[..., :2], scale[:2])
    bearing, rho = np.radians(res.bearing_deg), res.ground_range_m
    np.testing.assert_allclose(res.err_post_deg, mc.calibration_error_deg(e_ref[..., :2], bearing, rho),
                               rtol=1e-7, atol=1e-9)
    assert res.err_post_deg.shape == (4, len(epochs)) and res.gated.sum() == 0
    # and the state estimates themselves, through the public filter function
    f = _shared_model(s, traj, d, epochs)
    run = mc.linear_filter(y, f["Phi"], f["Qd"], f["D"], f["R"], f["P_prior"], f["gains"])
    assert_close_scaled(run.x_prior, ref_prior, scale)
    assert_close_scaled(run.x_post, ref_post, scale)


def _shared_model(s, traj, d, epochs):
    fs = filter_series(s, traj, d)
    cov = analysis.filter_covariance(fs, analysis.measurement_schedule(s, traj))
    Phi, Qd = mc.interval_transitions(fs.Phi, fs.Qd, epochs)
    return {"Phi": Phi, "Qd": Qd, "D": fs.D[epochs], "R": fs.R[epochs], "P_prior": cov.prior[epochs],
            "gains": np.stack([cov.gains[k] for k in epochs])}


def test_gated_runs_carry_their_own_covariance_like_filterpy():
    """Outliers (30 % of the laser shots 300 m short) are gated once the prior is tight: those
    runs leave the shared gains and must then match a per-run filter that gates the same way."""
    s = S.replace(**{"orbit.circuits": 0.5, "faults.outlier_fraction": 0.3})
    d = DESIGNS["20"]
    traj, epochs, x, y = linear_draws(s, 3, seed=11)
    ref_prior, ref_post = filterpy_runs(s, traj, d, y, gate=True)
    f = _shared_model(s, traj, d, epochs)
    run = mc.linear_filter(y, f["Phi"], f["Qd"], f["D"], f["R"], f["P_prior"], f["gains"],
                           kalman.gate_threshold(s.filter.gate_probability))
    assert (~run.accepted).sum() >= 3 and run.own[-1][0].size == 3
    scale = np.sqrt(np.diag(model.initial_covariance(s)))
    assert_close_scaled(run.x_prior, ref_prior, scale, rtol=1e-8)
    assert_close_scaled(run.x_post, ref_post, scale, rtol=1e-8)


def test_reproducible_with_seed():
    s = S.replace(**{"orbit.circuits": 0.3})
    a = mc.run_montecarlo(s, 5, "linear", [DESIGNS["10"]])["10"]
    b = mc.run_montecarlo(s, 5, "linear", [DESIGNS["10"]], rng=np.random.default_rng(s.sim.seed))["10"]
    c = mc.run_montecarlo(s.replace(**{"sim.seed": 2}), 5, "linear", [DESIGNS["10"]])["10"]
    np.testing.assert_array_equal(a.err_post_deg, b.err_post_deg)
    assert not np.array_equal(a.err_post_deg, c.err_post_deg)


# ----------------------------------------------------------------------- statistics


RUNS = 400
CIRCUIT_EPOCHS = (5, 9, 14, 18)  # about 1/4, 1/2, 3/4 and 1 circuit


@pytest.fixture(scope="module")
def linear_mc():
    """400 runs, one circuit, the shipped defaults: truth model = filter model (full), so the
    20-state filter is the optimal filter and its claimed covariance is the truth; the 10-state
    filter is not optimal (a consider filter by default: its claim is still its true sigma)."""
    assert S.filter.model == S.truth.model == "full"
    s = S.replace(**{"orbit.circuits": 1.0, "sim.seed": 7})
    return mc.run_montecarlo(s, RUNS, "linear", [DESIGNS["20"], DESIGNS["10"]])


def variance_inside(samples: np.ndarray, sigma: np.ndarray, p: float) -> np.ndarray:
    """sum(x^2) / sigma^2 ~ chi2(N) for N zero-mean samples of std sigma: inside the two-sided p?"""
    n = samples.shape[0]
    stat = np.sum(samples**2, axis=0) / sigma**2
    return (stat > scipy.stats.chi2.ppf((1 - p) / 2, n)) & (stat < scipy.stats.chi2.ppf((1 + p) / 2, n))


def sigma_checks(r, reference: str):
    """(samples (N, k), sigma (k,)) for calibration error, dr_N and dr_E, prior and post, at the
    chosen epochs, against the claimed or the true covariance of the analysis."""
    m = list(CIRCUIT_EPOCHS)
    out = []
    for w in ("prior", "post"):
        cal = getattr(r, f"cov_{reference}_{w}_deg")[m]
        pos = getattr(r, f"pos_sigma_{reference}_{w}_m")[m]
        out.append((getattr(r, f"err_{w}_deg")[:, m], cal))
        out.append((getattr(r, f"pos_err_{w}_m")[:, m, 0], pos[:, 0]))
        out.append((getattr(r, f"pos_err_{w}_m")[:, m, 1], pos[:, 1]))
    return out


def test_mc_sigma_within_chi2_bounds_of_covariance(linear_mc):
    r20, r10 = linear_mc["20"], linear_mc["10"]
    # with the defaults (truth model = filter model), the 20-state filter's own covariance is the true one
    np.testing.assert_allclose(r20.cov_claimed_post_deg, r20.cov_true_post_deg, rtol=1e-6)
    # the 10-state filter is not optimal (never below the 20-state's sigma, above it by the end of
    # the circuit), but as a consider filter (the default) its claim is its true sigma
    assert (r10.cov_true_post_deg >= r20.cov_true_post_deg * (1 - 1e-9)).all()
    assert r10.cov_true_post_deg[-1] > 1.003 * r20.cov_true_post_deg[-1]
    np.testing.assert_allclose(r10.cov_claimed_post_deg, r10.cov_true_post_deg, rtol=1e-6)
    checks = sigma_checks(r20, "claimed") + sigma_checks(r10, "true")
    p = 1 - 0.01 / sum(len(sig) for _, sig in checks)  # Bonferroni: the whole family at 99 %
    for samples, sigma in checks:
        assert variance_inside(samples, sigma, p).all(), (np.std(samples, axis=0) / sigma)
        # the same bounds reject a covariance 30 % off either way, so this test can fail
        assert not variance_inside(samples, 1.3 * sigma, p).any()
        assert not variance_inside(samples, sigma / 1.3, p).any()


def test_stepped_truth_gives_the_same_sigma():
    """The simulator's step-by-step linear truth (sampling="steps") passes the same check."""
    s = S.replace(**{"orbit.circuits": 1.0, "sim.seed": 8})
    r = mc.run_montecarlo(s, RUNS, "linear", [DESIGNS["20"]], sampling="steps")["20"]
    m = list(CIRCUIT_EPOCHS)
    assert variance_inside(r.err_post_deg[:, m], r.cov_claimed_post_deg[m], 1 - 0.01 / len(m)).all()


def test_linear_nees_within_bounds(linear_mc):
    r = linear_mc["20"]
    lo, hi = r.nees_bounds("full_post")
    assert r.nees_bounds("pos_post") == mc.nees_bounds(RUNS, 2)
    for which in ("pos_prior", "pos_post", "full_prior", "full_post"):
        # 99 % bounds per epoch: on 19 epochs one outside is possible, two are unlikely
        assert r.fraction_inside(which) >= 1 - 1.5 / len(r.t), (which, r.mean_nees(which))
    # an overconfident filter (sigma 30 % too small, NEES x 1.69) would be outside everywhere
    assert not ((1.69 * r.mean_nees("full_post") >= lo) & (1.69 * r.mean_nees("full_post") <= hi)).any()
    assert r.gated.sum() <= 12  # gate at 0.9999 per component: about 19 * 400 * 3 * 1e-4 = 2


def test_nonlinear_truth_ekf_consistent_and_sigma_close():
    """The live EKF on the mechanised INS, 50 runs over one circuit, filter model = full (the
    INS errors follow the full model to about 2 %, see test_sim).

    Bound: the run-average NEES inside its 99 % chi2 bounds on at least 80 % of the epochs. The
    bounds assume a linear-Gaussian truth; here the truth is nonlinear, the first update starts
    3 km off and the EKF linearises about its estimate, so a few epochs may fall outside, but a
    filter 30 % overconfident (NEES x 1.69) falls outside on nearly all of them (checked below).
    Sigma: 50 runs give the sample sigma about 10 % scatter per epoch, so within 30 % of the
    covariance's true sigma at every epoch and within 15 % pooled over the epochs.
    """
    s = S.replace(**{"orbit.circuits": 1.0, "filter.model": "full", "sim.seed": 5})
    r = mc.run_montecarlo(s, 50, "nonlinear", [DESIGNS["20"]])["20"]
    assert r.truth == "nonlinear" and r.runs == 50
    for which in ("pos_post", "full_post", "full_prior"):
        assert r.fraction_inside(which) >= 0.8, (which, r.mean_nees(which))
    lo, hi = r.nees_bounds("full_post")
    over = 1.69 * r.mean_nees("full_post")
    assert ((over >= lo) & (over <= hi)).mean() < 0.2
    ratio = r.std_post_deg[1:] / r.cov_true_post_deg[1:]
    assert np.all(np.abs(ratio - 1) < 0.3), ratio
    pooled = np.sqrt(np.mean(r.err_post_deg[:, 1:] ** 2) / np.mean(r.cov_true_post_deg[1:] ** 2))
    assert abs(pooled - 1) < 0.15, pooled


def test_nees_of_scaled_covariance():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((4, 4))
    P = A @ A.T + 4 * np.eye(4)
    P = P * np.outer([1e3, 1, 1e-4, 1e-7], [1e3, 1, 1e-4, 1e-7])  # magnitudes as the model's
    e = rng.standard_normal((7, 4))
    want = np.einsum("ri,ij,rj->r", e, np.linalg.inv(P), e)
    np.testing.assert_allclose(mc.nees(e, P), want, rtol=1e-9)
    np.testing.assert_allclose(mc.nees(e[:, None], np.stack([P, 2 * P]))[:, 1], want / 2, rtol=1e-9)


# ----------------------------------------------------------------------- command


def test_command_writes_csv_png_and_json(tmp_path, capsys):
    rc = cli.main(["montecarlo", "--runs", "6", "--filter", "10", "--set", "orbit.circuits=1.6",
                   "--json", "--out", str(tmp_path)])
    assert rc == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc["runs"] == 6 and doc["truth"] == "linear" and set(doc["filters"]) == {"10"}
    assert [r["circuits"] for r in doc["summary"]] == [1.0, 1.5]
    assert "100%" in captured.err
    assert (tmp_path / "montecarlo_10.csv").read_text().startswith("t_s,bearing_deg,circuits,mc_mean_prior_deg")
    assert (tmp_path / "montecarlo.png").stat().st_size > 10_000
    assert cli.main(["montecarlo", "--runs", "1"]) == 2


@pytest.mark.parametrize("truth", ["linear", "nonlinear"])
def test_chunks_filtered_in_a_forked_process_give_the_same_results(monkeypatch, truth):
    """Chunks of runs filtered in a forked process, or all here: the same arrays, bit for bit
    (the draws are made here, in order, either way). Small chunks so that three of them, one
    forked, fit a short run; a run that gates gets its own covariance in either case."""
    if not mc._Forked.available():
        pytest.skip("this process runs threads: the Monte Carlo does not fork here")
    forks = []
    real = mc._Forked

    class Spy(real):
        def __init__(self, fn):
            forks.append(1)
            super().__init__(fn)

    monkeypatch.setattr(mc, "CHUNK_RUNS", 20)
    monkeypatch.setattr(mc, "_Forked", Spy)
    # a 0.99 gate: runs that gate (and so carry their own covariance) in every chunk
    s = Scenario().replace(**{"orbit.circuits": 1.0, "sim.seed": 3, "filter.gate_probability": 0.99})
    runs = 50 if truth == "linear" else 41
    here = mc.run_montecarlo(s, runs, truth, parallel=False)
    assert not forks
    forked = mc.run_montecarlo(s, runs, truth, parallel=True)
    assert forks == [1]  # chunks 0-20 forked, 20-40 and the last here
    by_default = mc.run_montecarlo(s, runs, truth)
    assert forks == ([1] if truth == "linear" else [1, 1])  # only the nonlinear truth's chunks pay for a fork
    np.testing.assert_array_equal(by_default["20"].err_post_deg, here["20"].err_post_deg)
    assert all(r.gated.sum() > 0 for r in here.values())
    for name, r in here.items():
        q = forked[name]
        for field in ("err_prior_deg", "err_post_deg", "pos_err_post_m", "nees_full_prior", "nees_full_post", "gated"):
            np.testing.assert_array_equal(getattr(q, field), getattr(r, field), err_msg=f"{name} {field}")


def test_a_plan_made_first_gives_the_same_monte_carlo():
    """plan_montecarlo then run_montecarlo(plan=...) is run_montecarlo alone, bit for bit; a plan
    for another truth or other filters is refused."""
    s = Scenario().replace(**{"orbit.circuits": 1.0, "sim.seed": 5})
    plan = mc.plan_montecarlo(s, "linear")
    alone, planned = mc.run_montecarlo(s, 30, "linear"), mc.run_montecarlo(s, 30, "linear", plan=plan)
    for name, r in alone.items():
        for field in ("err_post_deg", "nees_full_post", "cov_true_post_deg", "cov_claimed_prior_deg", "circuits"):
            np.testing.assert_array_equal(getattr(planned[name], field), getattr(r, field), err_msg=f"{name} {field}")
        for key, curve in plan.curves(name).items():
            np.testing.assert_array_equal(curve, getattr(r, key))
    with pytest.raises(ValueError, match="another truth or other filters"):
        mc.run_montecarlo(s, 30, "nonlinear", plan=plan)
    with pytest.raises(ValueError, match="another truth or other filters"):
        mc.run_montecarlo(s, 30, "linear", designs=[DESIGNS["10"]], plan=plan)
