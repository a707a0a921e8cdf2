"""A systematic INS position error and the calibration (the paper's §6 f linearisation study).

The paper: "a systematic position error of more than 50 m could produce significant effects on
the calibration error", its filter linearising the measurements about the INS-indicated position.
Here a nonlinear-truth sortie (a mechanised INS) is flown once; then every run's INS-indicated
position is displaced by the same constant offset, north and east alike, and the error state
with it: the same sortie with a worse INS. The 20-state EKF runs on each. The runs are paired
(the same draws for every offset), so the change of a run's calibration error against offset 0
is the effect of the offset alone, free of Monte-Carlo scatter.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vorcal_link import analysis, geometry, model
from vorcal_link.config import Scenario
from vorcal_link.estimator import ErrorStateFilter
from vorcal_link.filters import DESIGNS, filter_series

from .montecarlo import calibration_error_deg, interval_transitions
from .sortie import SortieData, simulate

OFFSETS_M = (0.0, 50.0, 200.0, 1000.0, 3000.0)


def shifted(data: SortieData, offset_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """INS-indicated latitude and longitude (runs, K+1) moved by ``offset_m`` north and east,
    and the error state (INS - true) moved with them."""
    m, n = geometry.radii(data.lat)
    lat = data.lat + offset_m / (m + data.alt)
    lon = data.lon + offset_m / ((n + data.alt) * np.cos(data.lat))
    x = data.x_true.copy()
    x[..., model.IDX["dr_N"]] += offset_m
    x[..., model.IDX["dr_E"]] += offset_m
    return lat, lon, x


def calibration_errors(s: Scenario, data: SortieData, lat, lon, x_true) -> tuple[np.ndarray, np.ndarray]:
    """The 20-state EKF on the sortie seen from INS positions ``lat, lon``: calibration error
    (runs, M) and the median claimed sigma_cal (M,) after each update."""
    d = DESIGNS["20"]
    fs = filter_series(s, data.traj, d)
    Phi, Qd = interval_transitions(fs.Phi, fs.Qd, data.epochs)
    f = ErrorStateFilter(s, d, runs=data.runs)
    bearing, rho = data.traj.bearing_from(model.Station.from_scenario(s))
    err, sig = [], []
    for m, k in enumerate(data.epochs):
        f.propagate_with(Phi[m], Qd[m])
        f.update(data.z[:, m], lat[:, k], lon[:, k], data.alt[:, k], **data.shot_frame(m))
        err.append(calibration_error_deg(x_true[:, k, :2] - f.x[:, :2], bearing[k], rho[k]))
        sig.append(np.median(analysis.cal_sigma_deg(f.P[:, :2, :2], bearing[k], rho[k])))
    return np.stack(err, axis=1), np.array(sig)


def offset_study(s: Scenario, runs: int, offsets=OFFSETS_M, rng: np.random.Generator | None = None,
                 circuits=(1.5, 2.0)) -> list[dict[str, Any]]:
    """Per offset: mean and RMS over runs of the change of the calibration error (deg) at each
    of ``circuits``, the filter's sigma_cal there, the largest change after the first update and
    the Monte-Carlo sigma at the last of ``circuits``."""
    rng = np.random.default_rng(s.sim.seed) if rng is None else rng
    data = simulate(s, runs, rng, truth="nonlinear")
    at = [min(int(np.searchsorted(data.epochs, k)), len(data.epochs) - 1)
          for k in analysis.at_circuits(s, data.traj, list(circuits))]
    base, sigma = calibration_errors(s, data, data.lat, data.lon, data.x_true)
    rows = []
    for off in offsets:
        err, _ = calibration_errors(s, data, *shifted(data, off))
        diff = err - base
        row: dict[str, Any] = {"offset_m": float(off), "runs": runs}
        for c, a in zip(circuits, at, strict=True):
            row[f"mean_change_{c:g}"] = float(diff[:, a].mean())
            row[f"rms_change_{c:g}"] = float(np.sqrt((diff[:, a] ** 2).mean()))
            row[f"sigma_cal_{c:g}"] = float(sigma[a])
        row["max_abs_change"] = float(np.abs(diff[:, 1:]).max())
        row[f"mc_sigma_{circuits[-1]:g}"] = float(err[:, at[-1]].std())
        rows.append(row)
    return rows
