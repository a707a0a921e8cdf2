"""Beyond the paper: what a second surveyed target and GNSS aiding do to the calibration sigma.

A rigid rotation of the solution about the station leaves range and platform-relative angles
unchanged, so with the paper's sensors heading is learnt only by gyrocompassing. A second
surveyed point, or any absolute fix, breaks that symmetry. Every configuration here is one
covariance analysis (:func:`vorcal_link.analysis.analyse`) of the shipped defaults (full
filter model, full truth) with that scenario's measurements at their own epochs: the laser
every 30 s (alternating targets where there are two), GNSS at 1 Hz. The Monte-Carlo agreement
of these configurations is a test (tests/test_montecarlo_aided.py).

Numbers per configuration: the true sigma_cal just after the update at 1, 1.5 and 2 circuits,
the filter's claimed sigma there, and the smoothed profile sigma (fixed-interval RTS smoothing
of the filter's own covariance over the sortie, mean over the orbit).

Two configurations are treated at covariance level, and say so:

* a spoofed GNSS: a drag of 200 m developing over 5 min from ``SPOOF_START_S``. It is taken as
  detected 3 laser shots (90 s) after the drag exceeds 3 sigma of the laser-INS position
  (the issue's requirement, not a detector's measured latency). Excluding GNSS from then on is
  not enough: the drag fused before detection, propagated through the filter's gains
  deterministically, leaves a bias many sigma large. So the excluded case rolls the filter back
  to its state at the onset of the drag and continues with the laser alone (its covariance is
  that of GNSS up to the onset); the bias without the rollback is reported beside it;
* a GNSS outage (jamming) of ``OUTAGE_S`` bridged by the laser.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vorcal_link import analysis, config, model
from vorcal_link.config import Scenario
from vorcal_link.filters import DESIGNS, FilterDesign, row_kinds

from .trajectory import generate

CIRCUITS = (1.0, 1.5, 2.0)
LASER = DESIGNS["20"]
GNSS20 = FilterDesign("20+gnss", model.STATES, uses=("laser", "gnss"))
GNSS_ONLY = FilterDesign("gnss only", model.STATES, uses=("gnss",))
SPOOF_START_S, SPOOF_M, SPOOF_RAMP_S = 300.0, 200.0, 300.0
OUTAGE_S = (300.0, 900.0)


def with_target(s: Scenario, north_m: float, east_m: float, name: str = "R1") -> Scenario:
    """``s`` plus one reflector at ground level (the station's height), alternating with the VOR."""
    out = config.from_dict({"targets": [{"name": name, "north_m": north_m, "east_m": east_m}],
                            "sensors": {"target_cycle": [0, 1]}}, base=s)
    return out


@dataclass
class Case:
    key: str
    title: str
    scenario: Scenario
    design: FilterDesign
    gnss_until_s: float | None = None  # GNSS excluded from then on (spoof detected)


def cases(base: Scenario) -> list[Case]:
    gnss = {g: base.replace(**{"gnss.enabled": True, "gnss.grade": g}) for g in config.GNSS_GRADES}
    east = with_target(base, 0.0, 3000.0)
    out = [
        Case("paper", "paper sensors (laser and resolvers on the VOR)", base, LASER),
        Case("target_3km_east", "+ target 3 km east at ground level, alternating every 30 s", east, LASER),
        Case("target_3km_north", "+ target 3 km north at ground level, alternating", with_target(base, 3000.0, 0.0),
             LASER),
        Case("target_8km_west", "+ target 8 km west at ground level, alternating", with_target(base, 0.0, -8000.0),
             LASER),
    ]
    for g, sg in gnss.items():
        out.append(Case(f"gnss_{g}", f"+ GNSS {g} (1 Hz, bias states)", sg, GNSS20))
    out.append(Case("target_east_gnss_standalone", "+ target 3 km east + GNSS standalone",
                    east.replace(**{"gnss.enabled": True}), GNSS20))
    out.append(Case("gnss_only", "GNSS standalone alone, no laser", gnss["standalone"], GNSS_ONLY))
    out.append(Case("gnss_outage", f"+ GNSS standalone, jammed {OUTAGE_S[0]:.0f}-{OUTAGE_S[1]:.0f} s, laser bridges",
                    gnss["standalone"].replace(**{"gnss.outages_s": list(OUTAGE_S)}), GNSS20))
    out.append(Case("gnss_spoofed", "+ GNSS standalone, spoofed (200 m over 5 min), detected and excluded",
                    gnss["standalone"], GNSS20, gnss_until_s=np.nan))  # detection time found in run_case
    return out


def smoothed_cal_sigma(run: analysis.CovarianceRun, Phi: np.ndarray, bearing: np.ndarray, rho: np.ndarray
                       ) -> np.ndarray:
    """RTS smoothing of a filter's own covariance: P_s[k] = P[k] + C (P_s[k+1] - P^-[k+1]) C^T,
    C = P[k] Phi_k^T (P^-[k+1])^-1; returned as the calibration sigma per step (deg)."""
    Ps = run.post.copy()
    for k in range(len(Ps) - 2, -1, -1):
        C = np.linalg.solve(run.prior[k + 1], Phi[k] @ run.post[k]).T
        Ps[k] = run.post[k] + C @ (Ps[k + 1] - run.prior[k + 1]) @ C.T
    return analysis.cal_sigma_deg(Ps[:, :2, :2], bearing, rho)


def spoof_offset(t: np.ndarray) -> np.ndarray:
    """The spoofer's drag of the GNSS position (m, east), growing linearly over the ramp."""
    return SPOOF_M * np.clip((t - SPOOF_START_S) / SPOOF_RAMP_S, 0.0, 1.0)


def spoof_bias_deg(s: Scenario, traj, result: analysis.FilterResult, bearing, rho) -> np.ndarray:
    """Calibration bias (deg, per step) the drag leaves while it is fused: the mean error obeys
    m <- Phi m between updates and m <- m - K (D m + b) at each, b the drag in the GNSS rows."""
    fs, gains = result.series, result.claimed.gains
    kinds = np.array(row_kinds(s))
    b_rows = np.zeros(len(kinds))
    east_row = np.flatnonzero(kinds == "gnss")[1]
    m = np.zeros(fs.n)
    out = np.zeros(len(traj))
    drag = spoof_offset(traj.t)
    for k in range(len(traj)):
        if k in gains:
            b = b_rows.copy()
            b[east_row] = drag[k] if result.available[k, east_row] else 0.0
            m = m - gains[k] @ (fs.D[k] @ m + b)  # e+ = e - K (D e + b) for a reading biased by b
        out[k] = np.degrees((-np.sin(bearing[k]) * m[0] + np.cos(bearing[k]) * m[1]) / rho[k])
        if k < len(traj) - 1:
            m = fs.Phi[k] @ m
    return out


def run_case(c: Case, laser_only: analysis.FilterResult | None = None) -> dict:
    s = c.scenario
    traj = generate(s, s.filter.step_s)
    bearing, rho = traj.bearing_from(model.Station.from_scenario(s))
    extra: dict = {}
    if c.gnss_until_s is not None:
        # 3 sigma of the laser-INS solution along the drag (east), from the laser-only filter
        sig_e = np.sqrt(laser_only.true.post[:, 1, 1])
        drag = spoof_offset(traj.t)
        over = np.flatnonzero((drag > 3 * sig_e) & (traj.t > SPOOF_START_S))
        k_exceed = int(over[0]) if len(over) else len(traj) - 1  # a short sortie may end first
        t_detect = float(traj.t[k_exceed] + 3 * s.sensors.measurement_interval_s)
        # without a rollback: the drag fused until detection, then GNSS excluded
        late = s.replace(**{"gnss.outages_s": [t_detect, max(t_detect, float(traj.t[-1])) + 1.0]})
        r_late = analysis.analyse(late, traj, [c.design])[c.design.name]
        bias = spoof_bias_deg(late, traj, r_late, bearing, rho)
        before = traj.t <= t_detect
        extra = {"spoof_start_s": SPOOF_START_S, "exceeds_3_sigma_s": float(traj.t[k_exceed]),
                 "three_sigma_m_then": float(3 * sig_e[k_exceed]), "excluded_from_s": t_detect,
                 "drag_at_exclusion_m": float(spoof_offset(np.array([t_detect]))[0]),
                 "no_rollback_bias_max_deg": float(np.abs(bias).max()),
                 "no_rollback_bias_over_sigma_max": float(np.max(np.abs(bias) / r_late.cal_sigma_true_post_deg)),
                 "no_rollback_bias_before_exclusion_deg": float(np.abs(bias[before]).max())}
        # with the rollback: back to the state at the spoof's onset, the laser only from there
        s = s.replace(**{"gnss.outages_s": [SPOOF_START_S, float(traj.t[-1]) + 1.0]})
    r = analysis.analyse(s, traj, [c.design])[c.design.name]
    idx = analysis.at_circuits(s, traj, list(CIRCUITS))
    orbit = traj.t >= s.orbit.transit_s
    smooth = smoothed_cal_sigma(r.claimed, r.series.Phi, bearing, rho)
    out = {
        "key": c.key, "title": c.title, "filter": c.design.name, "uses": list(c.design.uses),
        "states": len(c.design.states(model.state_space(s))),
        "sigma_cal_true_deg": [float(r.cal_sigma_true_post_deg[k]) for k in idx],
        "sigma_cal_claimed_deg": [float(r.cal_sigma_post_deg[k]) for k in idx],
        "smoothed_profile_sigma_deg": float(smooth[orbit].mean()),
        "t_s": traj.t, "true_post_deg": r.cal_sigma_true_post_deg, "claimed_post_deg": r.cal_sigma_post_deg,
        "circuits_axis": analysis.bearing_progress(s, traj) / 360.0,
        **extra,
    }
    if s.targets:  # how the second target's help varies round the last circuit
        progress = out["circuits_axis"]
        last = orbit & (progress >= max(progress.max() - 1.0, 0.0)) & r.measured
        v = r.cal_sigma_true_post_deg[last]
        out["last_circuit_sigma_cal_deg"] = {"min": float(v.min()), "mean": float(v.mean()), "max": float(v.max()),
                                             "bearing_of_max_deg": float(r.bearing_deg[last][np.argmax(v)]),
                                             "bearing_of_min_deg": float(r.bearing_deg[last][np.argmin(v)])}
        out["bearing_at_2_circuits_deg"] = float(r.bearing_deg[idx[-1]])
        out["target_at_2_circuits"] = int(analysis.laser_targets(s, traj)[idx[-1]])
    if c.key == "gnss_outage":
        inside = (traj.t >= OUTAGE_S[0]) & (traj.t < OUTAGE_S[1])
        out["outage_max_sigma_cal_true_deg"] = float(r.cal_sigma_true_post_deg[inside].max())
        out["laser_only_same_time_deg"] = float(laser_only.cal_sigma_true_post_deg[inside].max())
    return out


EAST_STARTS = tuple(float(b) for b in range(0, 360, 45))
PHASES = ((0, 1), (1, 0))


def east_sweep(base: Scenario, progress=lambda msg: None, starts=EAST_STARTS, phases=PHASES) -> list[dict]:
    """The 3 km east target's sigma_cal against the orbit's start bearing and the phase of the
    alternation (VOR first or target first): at 1, 1.5 and 2 circuits and over the last circuit
    (mean and max of the values just after each update). Where the orbit ends relative to the
    target and which shot falls at exactly 2 circuits move the 2-circuit value along a saw-tooth;
    the last-circuit mean shows what the geometry gives whatever the instant."""
    out = []
    for start in starts:
        progress(f"beyond: target 3 km east, orbit starting at bearing {start:.0f}")
        for cycle in phases:
            s = with_target(base, 0.0, 3000.0).replace(**{"orbit.start_bearing_deg": start,
                                                           "sensors.target_cycle": list(cycle)})
            traj = generate(s, s.filter.step_s)
            r = analysis.analyse(s, traj, [LASER])[LASER.name]
            idx = analysis.at_circuits(s, traj, list(CIRCUITS))
            progress_c = analysis.bearing_progress(s, traj) / 360.0
            last = r.measured & (progress_c >= max(progress_c.max() - 1.0, 0.0))
            v = r.cal_sigma_true_post_deg
            out.append({"start_bearing_deg": start, "target_cycle": list(cycle),
                        "sigma_cal_true_deg": [float(v[k]) for k in idx],
                        "target_at_2_circuits": int(analysis.laser_targets(s, traj)[idx[-1]]),
                        "last_circuit_mean_deg": float(v[last].mean()), "last_circuit_max_deg": float(v[last].max())})
    return out


def run(base: Scenario | None = None, progress=lambda msg: None) -> list[dict]:
    """Every configuration of the study, in order."""
    base = base or config.load()
    out = []
    laser_only = None
    for c in cases(base):
        progress(f"beyond: {c.title}")
        if c.key in ("gnss_outage", "gnss_spoofed") and laser_only is None:
            traj = generate(base, base.filter.step_s)
            laser_only = analysis.analyse(base, traj, [LASER])[LASER.name]
        out.append(run_case(c, laser_only))
    return out
