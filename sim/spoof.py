"""Monte Carlo of a spoofed GNSS: when it is detected, how often it is missed or falsely raised,
and whether the profile the user is given stays within 3 sigma of the truth.

Each run is a simulated sortie (:func:`sim.sortie.simulate`, nonlinear truth by default: a
mechanised INS, sensors read from the true geometry) whose GNSS fixes pass through the same
spoofer the simulator puts on the wire (:func:`sim.gnss.reported_fixes`, the scenario's
``faults.gnss_spoof_*``). Two filters run side by side on every run, as in the gateway: the
laser-only reference and a GNSS-aided twin. Every fix is checked against the reference with the
gateway's test (:mod:`vorcal_link.integrity`): the horizontal offset y of the fix from the
reference's corrected position,

    d2 = y^T (P_ref + sigma_g^2 I)^-1 y ~ chi2(2),    a fix with d2 > THRESHOLD is not used,

and PERSIST such fixes in a row exclude GNSS for the rest of the run; the aided filter then
takes the reference's estimate (:func:`vorcal_link.integrity.adopt_reference`). Until the
reference has a confirmed laser fix the fixes are used unchecked, as live.

What is measured, per run:

* the time the pull first exceeds 3 sigma of the laser-INS solution along the pull (the
  reference's own covariance, |d(t)| > 3 sqrt(u^T P_ref u), u the pull's direction) and the
  detection time, so the detection delay in laser shots (the issue's target: within 3). The
  check is a two-dimensional test, so it also sees a pull along the well-ranged radial long
  before it is 3 sigma of the east axis; the time its Mahalanobis distance
  sqrt(d^T P_ref^-1 d) exceeds 3 is reported beside it;
* missed detections (a spoofed run never excluded) and false alarms (an unspoofed run excluded;
  single fixes refused);
* the calibration error against the filter's own sigma, err / sigma, for the aided filter as it
  runs live (it follows the pull until detection) and for the profile as published: a point
  within ``ROLLBACK_S`` before the detection is replaced by the reference's
  (:meth:`vorcal_link.pipeline.Pipeline._exclude_gnss`), every other point is the aided
  filter's.

Errors are taken at every epoch with a measurement (1 Hz with GNSS) over the orbit once the
reference's fix is confirmed. Successive epochs of one run are strongly correlated, so the
3-sigma statistics are counted per epoch over runs (binomial in the runs) and the worst epoch
is reported beside the pooled fraction.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vorcal_link import analysis, integrity, model
from vorcal_link.config import Scenario
from vorcal_link.estimator import ErrorStateFilter
from vorcal_link.filters import DESIGNS, FilterDesign, state_selection
from vorcal_link.measurements import GnssPosition, Nav, fix_offset
from vorcal_link.pipeline import ROLLBACK_S

from . import gnss as simgnss
from . import montecarlo as mc
from .sortie import simulate

REFERENCE = DESIGNS["20"]
AIDED = FilterDesign("20+gnss", model.STATES, uses=("laser", "gnss"))
SPOOF = {"gnss.enabled": True, "faults.gnss_spoof_m": 200.0, "faults.gnss_spoof_start_s": 300.0,
         "faults.gnss_spoof_ramp_s": 300.0}
"""The issue's configuration: standalone GNSS, a 200 m pull developing over 5 min (from 300 s)."""


@dataclass
class SpoofRuns:
    """Per-run outcome of one batch of sorties (spoofed or not), errors at the epochs."""

    t: np.ndarray  # (M,) epoch times, s
    orbit: np.ndarray  # (M,) bool, epochs counted (reference confirmed on every run, on the orbit)
    exceeds_t: np.ndarray  # (runs,) first time the pull exceeds 3 sigma of the reference along it (nan: never)
    exceeds_2d_t: np.ndarray  # (runs,) first time its Mahalanobis distance against the reference exceeds 3
    detected_t: np.ndarray  # (runs,) exclusion time (nan: never)
    refused: np.ndarray  # (runs,) single fixes refused by the check
    checked: np.ndarray  # (runs,) fixes checked
    ratio_live: np.ndarray  # (runs, M) aided filter's calibration error / its sigma, as it ran
    ratio_published: np.ndarray  # (runs, M) the published profile's error / its sigma
    ratio_reference: np.ndarray  # (runs, M) the laser-only reference's

    @property
    def runs(self) -> int:
        return len(self.detected_t)

    @property
    def delay_s(self) -> np.ndarray:
        """Detection time after the pull exceeded 3 sigma of the laser-INS solution along it."""
        return self.detected_t - self.exceeds_t

    @property
    def delay_2d_s(self) -> np.ndarray:
        """Detection time after the pull's Mahalanobis distance against that solution exceeded 3."""
        return self.detected_t - self.exceeds_2d_t


def fly(s: Scenario, runs: int, rng: np.random.Generator, truth: str = "nonlinear",
        progress: Callable[[float], None] | None = None) -> SpoofRuns:
    """``runs`` sorties of ``s`` (GNSS on; spoofed if ``faults.gnss_spoof_m`` > 0), the check and
    both filters on each (all runs at once)."""
    setup, _ = mc._setup(s, [REFERENCE, AIDED], truth)
    data = simulate(s, runs, rng, truth=truth)
    epochs = mc.sortie_epochs(data)
    assert np.array_equal(epochs, setup.epochs), "sortie and analysis schedules differ"
    tg = data.traj.t[data.gnss_epochs]
    lat_g, lon_g, alt_g, _, _, fix_type = simgnss.reported_fixes(s, tg, data.gnss_lat, data.gnss_lon, data.gnss_alt,
                                                                 None)
    ref, aided = ErrorStateFilter(s, REFERENCE, runs), ErrorStateFilter(s, AIDED, runs)
    sel = {d.name: state_selection(s, d) for d in (REFERENCE, AIDED)}
    gnss_model = GnssPosition.from_scenario(s)
    sigma2 = integrity.gnss_variance(s)
    pull = np.radians(s.faults.gnss_spoof_bearing_deg)
    u = np.array([np.cos(pull), np.sin(pull)])
    laser_at = {int(k): j for j, k in enumerate(data.epochs)}
    gnss_at = {int(k): j for j, k in enumerate(data.gnss_epochs)}
    M = len(epochs)
    streak = np.zeros(runs, int)
    excluded = np.zeros(runs, bool)
    detected_t, exceeds_t, exceeds_2d_t = np.full(runs, np.nan), np.full(runs, np.nan), np.full(runs, np.nan)
    refused, checked = np.zeros(runs, int), np.zeros(runs, int)
    err = {n: np.empty((runs, M)) for n in ("ref", "aided")}
    sig = {n: np.empty((runs, M)) for n in ("ref", "aided")}
    confirmed_all = np.zeros(M, bool)
    for m, k in enumerate(epochs):
        t = data.traj.t[k]
        for f in (ref, aided):
            f.propagate_with(setup.filters[f.name]["Phi"][m], setup.filters[f.name]["Qd"][m])
            f.flush()
        nav = Nav(data.lat[:, k], data.lon[:, k], data.alt[:, k])
        if (j := laser_at.get(int(k))) is not None:
            target = 0 if data.target is None else int(data.target[j])
            for f in (ref, aided):
                f.update(data.z[:, j], nav.lat, nav.lon, nav.alt, target=target, **data.shot_frame(j))
        if (j := gnss_at.get(int(k))) is not None and fix_type[j] >= simgnss.GPS_FIX_TYPE_3D_FIX:
            # the gateway's check against the reference (integrity.GnssIntegrity.check, per run)
            clat, clon, _ = model.corrected_position(ref.full_state(), nav.lat, nav.lon, nav.alt)
            y = integrity.horizontal_offset(lat_g[:, j], lon_g[:, j], clat, clon, nav.alt)
            d2 = integrity.disagreement(y, ref.P[:, :2, :2], sigma2)
            test = ref.confirmed & ~excluded
            bad = test & (d2 > integrity.THRESHOLD)
            checked += test
            refused += bad
            streak = np.where(bad, streak + 1, np.where(test, 0, streak))
            newly = test & (streak >= integrity.PERSIST)
            if newly.any():
                excluded |= newly
                detected_t[newly] = t
                integrity.adopt_reference(aided, ref, s, newly)
            use = ~excluded & ~bad
            z = fix_offset(lat_g[:, j], lon_g[:, j], alt_g[:, j], nav)
            aided.update_with(gnss_model, z, nav, available=np.repeat(use[:, None], 3, axis=1))
        # errors on each filter's states: e = x_true - x_hat; cross-range over range is the bearing error
        for name, f in (("ref", ref), ("aided", aided)):
            e = data.x_true[:, k] @ sel[f.name].T - f.x
            err[name][:, m] = mc.calibration_error_deg(e[:, :2], setup.bearing[m], setup.ground_range[m])
            sig[name][:, m] = analysis.cal_sigma_deg(f.P[:, :2, :2], setup.bearing[m], setup.ground_range[m])
        dn, de = simgnss.spoof_offset(s, t)[:2]
        three_sigma = 3 * np.sqrt(np.einsum("i,rij,j->r", u, ref.P[:, :2, :2], u))
        exceeds_t[np.isnan(exceeds_t) & ref.confirmed & (np.hypot(dn, de) > three_sigma)] = t
        pull_d2 = integrity.disagreement(np.broadcast_to([dn, de], (runs, 2)), ref.P[:, :2, :2], 0.0)
        exceeds_2d_t[np.isnan(exceeds_2d_t) & ref.confirmed & (pull_d2 > 9.0)] = t
        confirmed_all[m] = ref.confirmed.all()
        if progress is not None:
            progress((m + 1) / M)
    live = err["aided"] / sig["aided"]
    replaced = data.traj.t[epochs][None, :] >= (detected_t - ROLLBACK_S)[:, None]  # nan compares False
    published = np.where(replaced, err["ref"] / sig["ref"], live)
    orbit = confirmed_all & (data.traj.t[epochs] >= s.orbit.transit_s)
    orbit &= np.cumsum(orbit) > 0
    return SpoofRuns(data.traj.t[epochs], orbit, exceeds_t, exceeds_2d_t, detected_t, refused, checked, live, published,
                     err["ref"] / sig["ref"])


def summary(spoofed: SpoofRuns, honest: SpoofRuns, shot_s: float, start_s: float) -> dict:
    """The numbers the study reports (see the module docstring)."""
    found = np.isfinite(spoofed.detected_t) & np.isfinite(spoofed.exceeds_t)
    delay = spoofed.delay_s[found]
    out = {
        "runs_spoofed": spoofed.runs, "runs_unspoofed": honest.runs,
        "missed_detections": int(np.sum(~np.isfinite(spoofed.detected_t))),
        "detected_before_3_sigma": int(np.sum(delay < 0)),
        "delay_after_3_sigma_s": _quantiles(delay),
        "delay_after_3_sigma_shots": _quantiles(delay / shot_s),
        "within_3_shots": int(np.sum(delay <= 3 * shot_s)),
        "delay_after_3_sigma_2d_s": _quantiles(spoofed.delay_2d_s[found]),
        "within_3_shots_2d": int(np.sum(spoofed.delay_2d_s[found] <= 3 * shot_s)),
        "exceeds_3_sigma_2d_s": _quantiles(spoofed.exceeds_2d_t[found]),
        "detected_after_spoof_start_s": _quantiles(spoofed.detected_t[found] - start_s),
        "exceeds_3_sigma_s": _quantiles(spoofed.exceeds_t[found]),
        "false_alarm_runs": int(np.sum(np.isfinite(honest.detected_t))),
        "false_alarm_t_s": sorted(float(v) for v in honest.detected_t[np.isfinite(honest.detected_t)]),
        "fixes_refused_unspoofed": int(honest.refused.sum()), "fixes_checked_unspoofed": int(honest.checked.sum()),
        "fixes_refused_rate_unspoofed": float(honest.refused.sum() / max(honest.checked.sum(), 1)),
        "false_alarm_per_fix": integrity.FALSE_ALARM,
    }
    for key, r in (("spoofed", spoofed), ("unspoofed", honest)):
        for view in ("live", "published", "reference"):
            out[f"{key}_{view}"] = outside(getattr(r, f"ratio_{view}")[:, r.orbit])
    return out


def outside(ratio: np.ndarray, k: float = 3.0) -> dict:
    """|err| > k sigma: pooled fraction over runs and epochs, the worst epoch's count of runs,
    and the largest |err| / sigma."""
    over = np.abs(ratio) > k
    return {"fraction_outside_3_sigma": float(over.mean()), "worst_epoch_runs_outside": int(over.sum(axis=0).max()),
            "max_abs_ratio": float(np.abs(ratio).max())}


def _quantiles(v: np.ndarray) -> dict:
    if not len(v):
        return {"n": 0}
    q = np.percentile(v, [0, 50, 95, 100])
    return {"n": int(len(v)), "min": float(q[0]), "median": float(q[1]), "p95": float(q[2]), "max": float(q[3]),
            "mean": float(np.mean(v))}


def run(base: Scenario, runs: int = 100, seed: int = 12, truth: str = "nonlinear",
        progress: Callable[[str], None] = lambda msg: None) -> dict:
    """The study's spoof Monte Carlo: ``runs`` spoofed and ``runs`` unspoofed sorties of ``base``
    with the issue's spoof (:data:`SPOOF`), seeded."""
    s = base.replace(**SPOOF)
    rng = np.random.default_rng(seed)
    progress(f"spoof Monte Carlo: {runs} spoofed sorties ({truth} truth)")
    spoofed = fly(s, runs, rng, truth)
    progress(f"spoof Monte Carlo: {runs} sorties without a spoof")
    honest = fly(s.replace(**{"faults.gnss_spoof_m": 0.0}), runs, rng, truth)
    out = summary(spoofed, honest, s.sensors.measurement_interval_s, s.faults.gnss_spoof_start_s)
    out.update({"seed": seed, "truth": truth, "spoof_m": s.faults.gnss_spoof_m,
                "spoof_start_s": s.faults.gnss_spoof_start_s, "spoof_ramp_s": s.faults.gnss_spoof_ramp_s,
                "grade": s.gnss.grade, "rollback_s": ROLLBACK_S, "persist": integrity.PERSIST,
                "shot_s": s.sensors.measurement_interval_s})
    return out
