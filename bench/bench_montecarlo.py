"""How fast is the Monte Carlo, vectorised over runs, against a plain filterpy loop?

Nominal sortie (two circuits, 1 s filter step, updates every 30 s), filters 20, 12 and 10,
linear truth (the paper's DARE set-up). Times:

  a) ``run_montecarlo`` end to end: covariance analysis, truth at the update epochs,
     measurements, the three filters, statistics; a') the same with the truth drawn at every
     1 s step (``sampling="steps"``, the simulator's path);
  b) the filter stage alone: ``linear_filter`` for the three filters on the drawn measurements;
  c) the baseline: one filterpy ``KalmanFilter`` per run and filter, predicted every 1 s with the
     filter's Phi, Qd and updated every 30 s with its D, R on the same measurements (so it also
     propagates P, as a straightforward implementation does), over a subset of the runs, and
     checked against b);
  d) the nonlinear-truth Monte Carlo (mechanised INS, live EKF) per run.

The vectorised timings are the best of ``--repeat`` (other load on the machine only adds), and
the fixed cost (covariance analysis, the filters' models) is timed with 2 runs so the cost per
extra run can be shown as well.

and prints runs per second and the ratios a/c and b/c. The baseline does not gate, so b) runs
without the gate too; a) gates as the Monte Carlo does.

OpenBLAS threads: the matrices are 20 x 20, where threading only costs, and on a busy 2-core
machine a multi-threaded OpenBLAS was seen to slow the covariance analysis down 50-fold. The
script therefore pins one thread unless ``--threads`` says otherwise (it must be set before
numpy is imported).

Run: ``python bench/bench_montecarlo.py [--runs 1000] [--baseline-runs 20] [--nonlinear-runs 100]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--runs", type=int, default=1000, help="vectorised runs (default 1000)")
ap.add_argument("--baseline-runs", type=int, default=20, help="filterpy runs (default 20)")
ap.add_argument("--nonlinear-runs", type=int, default=100, help="nonlinear-truth runs (default 100, 0 to skip)")
ap.add_argument("--repeat", type=int, default=3, help="best of this many timings (default 3)")
ap.add_argument("--threads", default="1", help="OpenBLAS threads (default 1; 'keep' leaves the environment)")
args = ap.parse_args()
if args.threads != "keep":
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = args.threads

import numpy as np  # noqa: E402
from filterpy.kalman import KalmanFilter  # noqa: E402

from sim import montecarlo as mc  # noqa: E402
from sim.trajectory import generate  # noqa: E402
from vorcal_link import analysis  # noqa: E402
from vorcal_link.config import Scenario  # noqa: E402
from vorcal_link.filters import DESIGNS, filter_series, full_series  # noqa: E402


def filterpy_loop(series, measured: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x_hat after each update (runs, M, n): one KalmanFilter per run, every step in Python."""
    runs, M = y.shape[:2]
    out = np.empty((runs, M, series.n))
    for r in range(runs):
        kf = KalmanFilter(dim_x=series.n, dim_z=3)
        kf.x, kf.P = np.zeros((series.n, 1)), series.P0.copy()
        m = 0
        for k in range(len(series.t)):
            if measured[k]:
                kf.update(y[r, m][:, None], R=series.R[k], H=series.D[k])
                out[r, m] = kf.x[:, 0]
                m += 1
            if k < len(series.t) - 1:
                kf.predict(F=series.Phi[k], Q=series.Qd[k])
    return out


def main() -> int:
    s = Scenario()
    designs = list(DESIGNS.values())
    n, nb = args.runs, min(args.baseline_runs, args.runs)
    print(f"nominal sortie, {s.orbit.circuits:g} circuits, filters {', '.join(d.name for d in designs)}; "
          f"OpenBLAS threads: {os.environ.get('OPENBLAS_NUM_THREADS', 'default')}")

    def timed(runs: int, truth: str = "linear", **kw) -> float:
        """Best of ``args.repeat`` wall times: the least disturbed by other load on the machine."""
        best = np.inf
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            mc.run_montecarlo(s, runs, truth, designs, **kw)
            best = min(best, time.perf_counter() - t0)
        return best

    mc.run_montecarlo(s, 2, "linear", designs)  # warm-up: imports, first allocations
    t_fixed = timed(2)  # covariance analysis and the filters' models: the same for any number of runs
    t_mc = timed(n)
    t_mc_steps = timed(n, sampling="steps")

    # the same stages by hand, to time the filters alone and feed the baseline identical inputs
    traj = generate(s, s.filter.step_s)
    measured = analysis.measurement_schedule(s, traj)
    epochs = np.flatnonzero(measured)
    truth_series = full_series(s, traj, s.truth.model)
    t_draw = np.inf
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        _, y = mc.linear_sortie(s, traj, epochs, n, np.random.default_rng(1), series=truth_series)
        t_draw = min(t_draw, time.perf_counter() - t0)
    models = {}
    for d in designs:
        fs = filter_series(s, traj, d)
        cov = analysis.filter_covariance(fs, measured)
        Phi, Qd = mc.interval_transitions(fs.Phi, fs.Qd, epochs)
        models[d.name] = (fs, Phi, Qd, cov)
    t_filt, post = np.inf, {}
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        for name, (fs, Phi, Qd, cov) in models.items():
            run = mc.linear_filter(y, Phi, Qd, fs.D[epochs], fs.R[epochs], cov.prior[epochs],
                                   np.stack([cov.gains[k] for k in epochs]))
            post[name] = run.x_post
        t_filt = min(t_filt, time.perf_counter() - t0)

    t0 = time.perf_counter()
    ref = {name: filterpy_loop(fs, measured, y[:nb]) for name, (fs, *_) in models.items()}
    t_fp = time.perf_counter() - t0
    worst = max(
        np.max(np.abs(post[k][:nb] - ref[k]) / (np.abs(ref[k]) + np.sqrt(np.diag(models[k][0].P0))))
        for k in ref
    )

    rate_mc, rate_filt, rate_fp = n / t_mc, n / t_filt, nb / t_fp
    print(f"\nlinear truth, {n} runs x {len(epochs)} updates x {len(designs)} filters")
    per_run = n / (t_draw + t_filt)
    print(f"  a) vectorised MC, end to end     {t_mc:8.3f} s   {rate_mc:10.0f} runs/s")
    print(f"     fixed part (MC of 2 runs: covariance analysis, the filters' models)  {t_fixed:.3f} s")
    print(f"     run-dependent stages alone: truth + measurements {t_draw:.3f} s, filters {t_filt:.3f} s"
          f"  -> {per_run:.0f} runs/s")
    print("  a') the same, truth drawn at every 1 s step (the simulator's path)")
    print(f"                                   {t_mc_steps:8.3f} s   {n / t_mc_steps:10.0f} runs/s")
    print(f"  b) vectorised filters alone      {t_filt:8.3f} s   {rate_filt:10.0f} runs/s")
    print(f"  c) filterpy loop, {nb} runs       {t_fp:8.3f} s   {rate_fp:10.1f} runs/s")
    print(f"     filterpy vs vectorised, largest scaled difference {worst:.1e}")
    print(f"  ratio a/c (end to end vs filterpy filters only)  {rate_mc / rate_fp:8.0f}x   (target >= 50)")
    print(f"  ratio a'/c                                       {n / t_mc_steps / rate_fp:8.0f}x")
    print(f"  ratio run-dependent stages / c                   {per_run / rate_fp:8.0f}x")
    print(f"  ratio b/c (filters vs filters)                   {rate_filt / rate_fp:8.0f}x")

    if args.nonlinear_runs > 0:
        nn = args.nonlinear_runs
        t_nl = timed(nn, "nonlinear")
        t_nl_fixed = timed(2, "nonlinear")
        marginal = (t_nl - t_nl_fixed) / (nn - 2)
        print(f"\nnonlinear truth (mechanised INS + live EKF), {nn} runs x {len(designs)} filters")
        print(f"  end to end {t_nl:8.3f} s   {1e3 * t_nl / nn:8.1f} ms/run   {nn / t_nl:8.1f} runs/s")
        extra = f"{1e3 * marginal:.1f} ms per extra run" if marginal > 0 else "extra runs below the timing noise"
        print(f"  fixed part (2 runs) {t_nl_fixed:.3f} s; {extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
