"""Baseline programs for ``bench/all``, each a whole process timed the same way as ours.

    python bench/baselines.py mavutil LOG          # pymavlink's mavutil receive loop over a log
    python bench/baselines.py filterpy-mc RUNS     # the Monte Carlo as a per-run filterpy loop
    python bench/baselines.py interpreter          # Python itself: the floor under any command

``filterpy-mc`` does what ``vorcal montecarlo`` does, the plain way: the same truth and
measurements (linear truth, the default scenario), then one filterpy ``KalmanFilter`` per run
and filter, predicted every step with the filter's Phi, Qd and updated at each measurement with
its D, R. It writes no PNG and computes no statistics beyond the error sigma, so it is the
cheaper side of the comparison.
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MAVLINK20", "1")


def mavutil_loop(path: str) -> int:
    from pymavlink import mavutil

    from vorcal_link import dialect

    dialect.load()
    conn = mavutil.mavlink_connection(path, dialect="vorcal")
    n = 0
    while conn.recv_match() is not None:
        n += 1
    print(n)
    return 0


def filterpy_mc(runs: int) -> int:
    import numpy as np
    from filterpy.kalman import KalmanFilter

    from sim import montecarlo as mc
    from sim.trajectory import generate
    from vorcal_link import analysis, config
    from vorcal_link.filters import DESIGNS, filter_series, full_series, state_selection

    s = config.load()
    traj = generate(s, s.filter.step_s)
    measured = analysis.measurement_schedule(s, traj)
    epochs = np.flatnonzero(measured)
    truth = full_series(s, traj, s.truth.model)
    x_true, y = mc.linear_sortie(s, traj, epochs, runs, np.random.default_rng(s.sim.seed), series=truth)
    for d in DESIGNS.values():
        fs = filter_series(s, traj, d)
        S = state_selection(s, d)
        err = np.empty((runs, len(epochs), 2))
        for r in range(runs):
            kf = KalmanFilter(dim_x=fs.n, dim_z=3)
            kf.x, kf.P = np.zeros((fs.n, 1)), fs.P0.copy()
            m = 0
            for k in range(len(fs.t)):
                if measured[k]:
                    kf.update(y[r, m][:, None], R=fs.R[k], H=fs.D[k])
                    err[r, m] = kf.x[:2, 0] - (S @ x_true[r, m])[:2]
                    m += 1
                if k < len(fs.t) - 1:
                    kf.predict(F=fs.Phi[k], Q=fs.Qd[k])
        print(d.name, np.std(err[:, -1], axis=0))
    return 0


def main(argv: list[str]) -> int:
    if argv[:1] == ["mavutil"]:
        return mavutil_loop(argv[1])
    if argv[:1] == ["filterpy-mc"]:
        return filterpy_mc(int(argv[1]))
    if argv[:1] == ["interpreter"]:
        return 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
