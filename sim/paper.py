"""The paper-reproduction study: Smestad §6 recomputed, figure by figure and claim by claim.

Everything here is a run of the project's own code (covariance analysis, error budget, Monte
Carlo) on the nominal scenario or a variant of it; nothing is typed in except the paper's
claims themselves (:data:`PAPER`, quoted from §6 so that a verdict can compare against them)
and the rules that turn a comparison into a verdict (:data:`RULES`).

The study is a set of independent tasks (the nominal sortie, the INS study, each sweep, the
error budget, the Monte Carlo, ...). Each returns ``(numbers, arrays)``: plain numbers for
``numbers.json`` and the report, arrays for the figures. :func:`run_study` runs them on a small
process pool, because the full study is about a hundred covariance analyses and the machines
that regenerate it have two cores.

Where the study departs from the brief's obvious reading, the reason is in the docstring:
sensitivity numbers are taken at 1.5 circuits (the paper's Fig. 9 measure), "true" sigmas are
the augmented-state covariance against the full truth model (the filter's own claim would hide
modelling error), and the overall accuracy is the RMS over the second circuit, the one on which
the paper's procedure (§3, steps 5 and 6) records the error profile.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

import numpy as np

from vorcal_link import analysis, model
from vorcal_link.analysis import CovarianceRun, FilterResult
from vorcal_link.config import Scenario
from vorcal_link.filters import (
    DESIGNS,
    FilterDesign,
    ModelSeries,
    filter_series,
    full_series,
    gain_mask,
    stacked_measurements,
    state_selection,
)
from vorcal_link.trajectory import Trajectory

from . import trajectory as sim_trajectory

CIRCUITS = (1.0, 1.5, 2.0)
SENSITIVITY_CIRCUITS = 1.5
"""The paper's Fig. 9 measure: "the calibration accuracy after 1 1/2 circles"."""
D20 = DESIGNS["20"]

# The paper's §6 claims, as numbers. These are the inputs a verdict compares against, not results.
PAPER: dict[str, Any] = {
    "ins_error_factor": 3.0,  # (a) gyro and accelerometer errors x3 ...
    "ins_sigma_factor_optimal": 2.0,  # ... calibration error x2 with an optimal filter
    "ins_sigma_factor_nominal_gains": 3.0,  # ... and x3 with the nominal Kalman gains
    "range_sigma_limit_m": 5.0,  # (b) range accuracy should be within 5 m
    "altitude_limit_m": 2000.0,  # (d) altitude does not matter below 2000 m
    "angle_noise_divisor": 3.0,  # (c) angle noise / 3 ...
    "angle_noise_reduction_pct": 30.0,  # ... reduces the error by only about 30 %
    "azimuth_bias_ratio": 0.5,  # (c) calibration bias about half the unmodelled azimuth bias
    "outage_fraction_of_circuit": 0.25,  # (e) measurements lost for a quarter of the circle ...
    "outage_factor_low": 2.0,  # ... error two to three times as large
    "outage_factor_high": 3.0,
    "overall_accuracy_deg": 0.1,  # §7: about 0.1 deg
    "linearisation_offset_m": 50.0,  # (f) a systematic position error above 50 m could matter
    # (c) "the inclusion of the bias in the Kalman filter did not improve the calibration error
    # significantly": no number given; the rule below reads "significantly" as more than 10 %
}

# How a comparison becomes a verdict: "agrees" inside the first bound, "partly" inside the second.
RULES: dict[str, float] = {
    "ratio_agrees": 0.2,  # |ours / paper - 1| <= 0.2
    "ratio_partly": 0.5,  # ours / paper within [1/1.5, 1.5]
    "range_knee_rise": 0.10,  # the bend: where sigma_cal is 10 % above its value at the best range sigma
    "altitude_agrees_pct": 5.0,  # "does not matter": < 5 % worse at the limit altitude than nominal
    "altitude_partly_pct": 15.0,
    "recovered_within": 0.10,  # recovered: sigma back within 10 % of the sortie without the outage
    "shape_agrees_pct": 5.0,  # "negligible": MC sigmas within 5 % (or within 3 sampling sigmas)
    "shape_sampling_sigmas": 3.0,
    "transition_agrees": 0.2,  # "satisfactory": true sigma within 20 % of the time-varying filter
    "transition_partly": 0.5,
    "bias_state_agrees_pct": 10.0,  # "did not improve significantly": sigma_cal at most 10 % lower
    "bias_state_partly_pct": 25.0,
    "linearisation_significant": 0.1,  # (f) "significant": RMS change of the error above 0.1 sigma_cal
}

NOISE_KEYS = frozenset({
    "sensors.range_sigma_m", "sensors.azimuth_sigma_rad", "sensors.elevation_sigma_rad",
    "ins.heading_sigma_rad", "ins.tilt_sigma_rad", "ins.position_sigma_m", "ins.velocity_sigma_mps",
    "faults.outage_from_deg", "faults.outage_to_deg", "faults.outage_circuit",
})  # fmt: skip
"""Overrides that change only R, P0 or the measurement schedule, never Phi, Qd or D: a
:class:`Bench` can reuse its discretised models for them (the discretisation is 90 % of the cost
of an analysis)."""


@dataclass(frozen=True)
class Settings:
    """How much of each study to run: the full report, or the quick one CI runs."""

    mode: str
    mc_runs: int
    nonlinear_runs: int
    range_sigmas_m: tuple[float, ...]
    speeds_mps: tuple[float, ...]
    radii_m: tuple[float, ...]
    intervals_s: tuple[float, ...]
    altitudes_m: tuple[float, ...]
    headings_mrad: tuple[float, ...]
    drop_treatments: tuple[str, ...]
    workers: int = 2


FULL = Settings(
    mode="full", mc_runs=5000, nonlinear_runs=500,
    range_sigmas_m=(1, 2, 3, 4, 5, 6, 7, 8, 10, 12, 15, 20),
    speeds_mps=(60, 80, 100, 113.2, 130, 160, 200, 250),
    radii_m=(3000, 5000, 7500, 10000, 12500, 15000, 20000, 25000, 30000),
    intervals_s=(5, 10, 15, 20, 30, 45, 60, 90, 120),
    altitudes_m=(250, 500, 1000, 1500, 2000, 3000, 4000),
    headings_mrad=(0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0, 3.6),
    drop_treatments=("noise", "consider"),
)  # fmt: skip
QUICK = Settings(
    mode="quick", mc_runs=300, nonlinear_runs=20,
    range_sigmas_m=(1, 3, 5, 7, 10, 20),
    speeds_mps=(60, 113.2, 250),
    radii_m=(3000, 10000, 30000),
    intervals_s=(5, 30, 120),
    altitudes_m=(1000, 2000, 4000),
    headings_mrad=(0.5, 1.0, 1.5, 2.0, 3.6),
    drop_treatments=("consider",),
)  # fmt: skip

Result = tuple[dict[str, Any], dict[str, Any]]
"""What a task returns: numbers (for numbers.json) and arrays (for the figures)."""


# --------------------------------------------------------------------------- building blocks


def nominal_scenario() -> Scenario:
    """The paper's Tables 1-4, as the shipped nominal scenario, with the paper's own filter
    model (A11 as published, no Coriolis terms) and reduced filters that turn dropped states
    into noise, as a reduced-order filter of the paper's time would (the operational defaults
    are ``full`` and ``consider``)."""
    from vorcal_link import config

    return config.load(overrides={"filter.model": "paper", "filter.reduced_treatment": "noise"})


def sortie(s: Scenario) -> Trajectory:
    return sim_trajectory.generate(s, s.filter.step_s)


def geometry_of(s: Scenario, traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Bearing (rad) and horizontal range (m) of the aircraft from the station, per step."""
    return traj.bearing_from(model.Station.from_scenario(s))


def covariance_result(s: Scenario, traj: Trajectory, design: FilterDesign, truth: ModelSeries,
                      filt: ModelSeries, measured: np.ndarray, claimed: CovarianceRun | None = None) -> FilterResult:
    """What :func:`vorcal_link.analysis.analyse` computes for one design, from prebuilt models.

    Taking the models as arguments lets a study reuse a discretisation (:class:`Bench`) or
    alter a model on purpose (the counterfactual in :func:`task_counterfactual`). With
    ``claimed`` the gains are not computed but reused (fixed-gain analysis).
    """
    bearing, rho = geometry_of(s, traj)
    if claimed is None:
        claimed = analysis.filter_covariance(filt, measured, gain_mask(s, design))
    true = analysis.true_covariance(truth, filt, state_selection(s, design), claimed.gains, measured)
    return FilterResult(
        design=design, t=traj.t, bearing_deg=np.degrees(bearing), measured=measured, claimed=claimed, true=true,
        cal_sigma_prior_deg=analysis.cal_sigma_deg(claimed.prior[:, :2, :2], bearing, rho),
        cal_sigma_post_deg=analysis.cal_sigma_deg(claimed.post[:, :2, :2], bearing, rho),
        cal_sigma_true_prior_deg=analysis.cal_sigma_deg(true.prior[:, :2, :2], bearing, rho),
        cal_sigma_true_post_deg=analysis.cal_sigma_deg(true.post[:, :2, :2], bearing, rho),
    )  # fmt: skip


class Bench:
    """One sortie with the 20-state truth and filter models discretised once.

    :meth:`derive` gives "the same sortie with another noise level, initial sigma or outage"
    without rediscretising, and refuses any override that would change Phi, Qd or D. The study
    builds the nominal bench once and hands it to every task.
    """

    def __init__(self, s: Scenario, traj: Trajectory | None = None, truth: ModelSeries | None = None,
                 filt: ModelSeries | None = None):
        self.s = s
        self.traj = sortie(s) if traj is None else traj
        self.truth = full_series(s, self.traj, s.truth.model) if truth is None else truth
        if filt is None:  # the truth's discretisation when the filter shares its dynamics
            filt = filter_series(s, self.traj, D20, analysis.filter_model_series(s, self.traj, self.truth))
        self.filt = filt
        self.measured = analysis.measurement_schedule(s, self.traj)
        self._nominal: FilterResult | None = None

    def derive(self, **overrides: Any) -> Bench:
        bad = set(overrides) - NOISE_KEYS
        if bad:
            raise ValueError(f"Bench.derive cannot change the dynamics: {sorted(bad)}")
        s2 = self.s.replace(**overrides)
        R = stacked_measurements(s2, self.traj)[1]  # the sensors' noise as the fused rows carry it
        P0 = model.initial_covariance(s2)
        return Bench(s2, self.traj, dataclasses.replace(self.truth, R=R, P0=P0),
                     dataclasses.replace(self.filt, R=R, P0=P0))

    def variant(self, **overrides: Any) -> FilterResult:
        """The 20-state filter on this sortie with noise-only ``overrides``."""
        return self.derive(**overrides).nominal()

    def nominal(self) -> FilterResult:
        """The 20-state filter on this sortie (computed once)."""
        if self._nominal is None:
            self._nominal = covariance_result(self.s, self.traj, D20, self.truth, self.filt, self.measured)
        return self._nominal

    def consider(self, design: FilterDesign) -> FilterResult:
        """A Schmidt (consider) filter carries all 20 states, so its models are this bench's:
        only the gain mask differs."""
        s2 = self.s.replace(**{"filter.reduced_treatment": "consider"})
        return covariance_result(s2, self.traj, design, self.truth, self.filt, self.measured)


def sigma_at(s: Scenario, traj: Trajectory, r: FilterResult, circuits: float, which: str = "post",
             kind: str = "true") -> float:
    """Calibration sigma (deg) at the last update at or before ``circuits``."""
    k = analysis.at_circuits(s, traj, [circuits])[0]
    name = f"cal_sigma_{'true_' if kind == 'true' else ''}{which}_deg"
    return float(getattr(r, name)[k])


def sigmas(s: Scenario, traj: Trajectory, r: FilterResult, kind: str = "true") -> dict[str, float]:
    """Prior and post calibration sigma at 1.5 and 2 circuits (the two figures every claim shows)."""
    out = {}
    for c in (1.5, 2.0):
        for which in ("prior", "post"):
            out[f"{which}_{c:g}"] = sigma_at(s, traj, r, c, which, kind)
    return out


def second_circuit_rms(s: Scenario, traj: Trajectory, r: FilterResult, kind: str = "true") -> float:
    """RMS of the after-update sigma over the updates of the second circuit, the one on which
    the paper's procedure records the error profile (§3, steps 5 and 6)."""
    progress = analysis.bearing_progress(s, traj) / 360.0
    sel = r.measured & (progress > 1.0) & (progress <= 2.0 + 1e-9)
    arr = r.cal_sigma_true_post_deg if kind == "true" else r.cal_sigma_post_deg
    return float(np.sqrt(np.mean(arr[sel] ** 2)))


def ratio_verdict(ours: float, paper: float) -> str:
    """agrees within RULES['ratio_agrees'] of the paper, partly within a factor 1 + ratio_partly."""
    q = ours / paper
    if abs(q - 1) <= RULES["ratio_agrees"]:
        return "agrees"
    if 1 / (1 + RULES["ratio_partly"]) <= q <= 1 + RULES["ratio_partly"]:
        return "partly"
    return "differs"


def range_verdict(ours: float, lo: float, hi: float) -> str:
    """agrees inside [lo, hi], partly within a factor 1 + ratio_partly of it."""
    if lo <= ours <= hi:
        return "agrees"
    f = 1 + RULES["ratio_partly"]
    return "partly" if lo / f <= ours <= hi * f else "differs"


def threshold_verdict(ours: float, agrees: float, partly: float) -> str:
    return "agrees" if ours <= agrees else "partly" if ours <= partly else "differs"


def worst(*verdicts: str) -> str:
    order = ("agrees", "partly", "differs")
    return max(verdicts, key=order.index)


# --------------------------------------------------------------------------- tasks


def task_nominal(bench: Bench, st: Settings) -> Result:
    """The nominal sortie for the 20-, 12- and 10-state filters (Figs. 6 and 7), both
    treatments of the dropped states, and the overall accuracy."""
    from vorcal_link.commands import covariance

    s, traj = bench.s, bench.traj
    res = {"20": bench.nominal(), **analysis.analyse(s, traj, [DESIGNS["12"], DESIGNS["10"]])}
    res_c = {name: bench.consider(DESIGNS[name]) for name in ("12", "10")}
    k2 = analysis.at_circuits(s, traj, [2.0])[0]
    r20 = res["20"]
    reduced = []
    for treatment, rr in (("noise", res), ("consider", res_c)):
        for name in ("12", "10"):
            row = {"filter": name, "treatment": treatment}
            for c in (1.5, 2.0):
                row[f"claimed_{c:g}"] = sigma_at(s, traj, rr[name], c, kind="claimed")
                row[f"true_{c:g}"] = sigma_at(s, traj, rr[name], c)
            reduced.append(row)
    numbers = {
        "summary": covariance.summary_rows(s, traj, res),
        "rms_second_circuit_deg": second_circuit_rms(s, traj, r20),
        "sigma_2_deg": sigma_at(s, traj, r20, 2.0),
        "heading_sigma_post_2_mrad": 1e3 * float(np.sqrt(r20.true.post[k2, 6, 6])),
        "heading_sigma_0_mrad": 1e3 * float(np.sqrt(r20.true.prior[0, 6, 6])),
        "reduced": reduced,
        "circuit_time_s": float(sim_trajectory.circuit_time(s)),
        **first_update(bench),
        **claimed_gap(bench),
    }
    arrays = {"t": traj.t, "bearing_deg": r20.bearing_deg, "measured": r20.measured,
              "swept_deg": analysis.bearing_progress(s, traj), "filters": {}}
    for name, r in res.items():
        tn, te = r.position_sigma("true")
        arrays["filters"][name] = {
            "sigma_n": tn, "sigma_e": te,
            "true_prior": r.cal_sigma_true_prior_deg, "true_post": r.cal_sigma_true_post_deg,
            "claimed_prior": r.cal_sigma_prior_deg, "claimed_post": r.cal_sigma_post_deg,
        }  # fmt: skip
    return {"nominal": numbers}, {"nominal": arrays}


def claimed_gap(bench: Bench) -> dict[str, float]:
    """How far the 20-state filter's claimed sigma_cal is from its true one (mean over the
    updates, after them), against the full truth and against a truth with the filter's own model."""
    s = bench.s
    matched = Bench(s.replace(**{"truth.model": s.filter.model}), bench.traj, filt=bench.filt)

    def gap(b: Bench) -> float:
        r, m = b.nominal(), b.measured
        return float(100 * np.mean(r.cal_sigma_post_deg[m] / r.cal_sigma_true_post_deg[m] - 1))

    return {"claimed_vs_true_pct": gap(bench), "claimed_vs_true_matched_pct": gap(matched)}


def first_update(bench: Bench) -> dict[str, float]:
    """Position sigma along and across the line of sight after the first update (true), and
    what the azimuth alone gives across it: range x sqrt(azimuth noise^2 + heading sigma^2)."""
    s, r = bench.s, bench.nominal()
    k = int(np.flatnonzero(bench.measured)[0])
    bearing, rho = geometry_of(s, bench.traj)
    along = np.array([np.cos(bearing[k]), np.sin(bearing[k])])
    cross = np.array([-np.sin(bearing[k]), np.cos(bearing[k])])
    P = r.true.post[k, :2, :2]
    return {"first_along_m": float(np.sqrt(along @ P @ along)), "first_cross_m": float(np.sqrt(cross @ P @ cross)),
            "first_cross_from_azimuth_m": float(rho[k] * np.hypot(s.sensors.azimuth_sigma_rad,
                                                                 s.ins.heading_sigma_rad))}


def ins_factors(bench: Bench, factor: float) -> dict[str, Any]:
    """INS errors x factor: sigma ratio with the optimal filter, and with the nominal gains
    (the paper's "modelling error", what ``analyse(..., gains_from=...)`` computes: the nominal
    filter's gains and model against the worse truth), each with and without alignment scaling
    of tilt and heading."""
    s, traj, base = bench.s, bench.traj, bench.nominal()
    b = sigmas(s, traj, base)
    out: dict[str, Any] = {"nominal": b}
    for align in (True, False):
        worse = s.replace(**{"ins.grade": factor, "ins.alignment_scales_with_grade": align})
        truth = full_series(worse, traj, worse.truth.model)
        filt = filter_series(worse, traj, D20, analysis.filter_model_series(worse, traj, truth))
        r_opt = covariance_result(worse, traj, D20, truth, filt, bench.measured)
        r_fix = covariance_result(worse, traj, D20, truth, bench.filt, bench.measured, claimed=base.claimed)
        opt, fixed = sigmas(s, traj, r_opt), sigmas(s, traj, r_fix)
        key = "aligned" if align else "table3"
        out[key] = {
            "optimal": opt, "fixed": fixed,
            "optimal_factor_1.5": opt["post_1.5"] / b["post_1.5"],
            "fixed_factor_1.5": fixed["post_1.5"] / b["post_1.5"],
            "optimal_factor_2": opt["post_2"] / b["post_2"], "fixed_factor_2": fixed["post_2"] / b["post_2"],
        }  # fmt: skip
    return out


def task_ins(bench: Bench, st: Settings) -> Result:
    """(a) INS errors x3. Table 3's tilt and heading are what alignment gives with the Table 1
    instruments (tilt ~ accel bias / g, heading ~ east gyro drift / (W cos L)); so a worse INS
    also aligns worse, which ``ins.alignment_scales_with_grade`` models. Both are reported."""
    s = bench.s
    i, lat = s.ins, np.radians(s.station.lat_deg)
    numbers = ins_factors(bench, PAPER["ins_error_factor"])
    numbers["alignment"] = {
        "tilt_from_accel_mrad": 1e3 * i.accel_bias_sigma / s.earth.gravity,
        "heading_from_gyro_mrad": 1e3 * i.gyro_bias_sigma / (s.earth.rate * np.cos(lat)),
        "tilt_table3_mrad": 1e3 * i.tilt_sigma_rad, "heading_table3_mrad": 1e3 * i.heading_sigma_rad,
    }  # fmt: skip
    return {"ins": numbers}, {}


SWEEPS: dict[str, tuple[str, str]] = {
    "range": ("sensors.range_sigma_m", "range_sigmas_m"),
    "speed": ("orbit.speed_mps", "speeds_mps"),
    "radius": ("orbit.radius_m", "radii_m"),
    "interval": ("sensors.measurement_interval_s", "intervals_s"),
    "altitude": ("orbit.altitude_m", "altitudes_m"),
}


def sweep(s: Scenario, key: str, values: tuple[float, ...], bench: Bench | None = None) -> dict[str, list[float]]:
    """sigma_cal (true, optimal gains) at 1.5 circuits before and after the update, per value.

    The sortie is cut at 1.5 circuits (what comes after cannot change it). Noise-only sweeps
    reuse a :class:`Bench`; the others rebuild the sortie and the models for each value.
    """
    prior, post, where = [], [], []
    for v in values:
        if bench is not None:
            b2 = bench.derive(**{key: v})
            s2, traj, r = b2.s, b2.traj, b2.nominal()
        else:
            s2 = s.replace(**{key: v, "orbit.circuits": SENSITIVITY_CIRCUITS})
            traj = sortie(s2)
            r = analysis.analyse(s2, traj, [D20])["20"]
        prior.append(sigma_at(s2, traj, r, SENSITIVITY_CIRCUITS, "prior"))
        post.append(sigma_at(s2, traj, r, SENSITIVITY_CIRCUITS, "post"))
        k = analysis.at_circuits(s2, traj, [SENSITIVITY_CIRCUITS])[0]
        where.append(float(analysis.bearing_progress(s2, traj)[k] / 360.0))
    return {"x": [float(v) for v in values], "prior": prior, "post": post, "circuits_at": where}


def task_sweep(bench: Bench, st: Settings, name: str) -> Result:
    """One panel of Fig. 9 (or the altitude sweep), each value a fresh sortie and model."""
    key, attr = SWEEPS[name]
    return {"sweeps": {name: sweep(bench.s, key, getattr(st, attr))}}, {}


def range_knee(sw: dict[str, list[float]]) -> dict[str, float]:
    """Where the Fig. 9a curve bends: the range sigma at which sigma_cal (after update) has
    risen RULES['range_knee_rise'] above its value at the best range sigma swept (linear
    interpolation), and the range sigma where the curve is steepest."""
    x, y = np.array(sw["x"]), np.array(sw["post"])
    rise = y / y[0] - 1.0
    target = RULES["range_knee_rise"]
    above = np.flatnonzero(rise >= target)
    if len(above) == 0 or above[0] == 0:
        knee = float("nan")
    else:
        j = above[0]
        knee = float(np.interp(target, rise[j - 1:j + 1], x[j - 1:j + 1]))
    slope = np.diff(y) / np.diff(x)
    j = int(np.argmax(slope))
    return {"knee_m": knee, "steepest_m": float(0.5 * (x[j] + x[j + 1])),
            "steepest_slope_deg_per_m": float(slope[j]),
            "rise_at_limit_pct": float(100 * (np.interp(PAPER["range_sigma_limit_m"], x, y) / y[0] - 1)),
            "rise_at_max_pct": float(100 * rise[-1])}  # fmt: skip


def angle_study(bench: Bench) -> dict[str, float]:
    """(c) Both resolver noises divided by the paper's factor: the relative reduction of sigma_cal."""
    s, q = bench.s, PAPER["angle_noise_divisor"]
    base = sigmas(s, bench.traj, bench.nominal())
    better = sigmas(s, bench.traj, bench.variant(**{
        "sensors.azimuth_sigma_rad": s.sensors.azimuth_sigma_rad / q,
        "sensors.elevation_sigma_rad": s.sensors.elevation_sigma_rad / q}))
    return {"base": base, "better": better,
            "reduction_pct_1.5": 100 * (1 - better["post_1.5"] / base["post_1.5"]),
            "reduction_pct_2": 100 * (1 - better["post_2"] / base["post_2"])}


def outage_study(bench: Bench) -> dict[str, Any]:
    """(e) No measurements for a quarter of the second circuit, starting due east (clockwise:
    east to south), against the same sortie without the outage.

    Growth: the worst ratio of the two sigma_cal at any time from the first lost update to the
    first update back (the calibration error is read continuously, so "during the blank" means
    at every step), and the worst ratio just before scheduled updates. Recovery: updates after
    the blank until sigma_cal after the update is back within RULES['recovered_within'].
    """
    s, t = bench.s, bench.traj.t
    start = 90.0
    span = 360.0 * PAPER["outage_fraction_of_circuit"]
    r0 = bench.nominal()
    ro = bench.variant(**{"faults.outage_from_deg": start, "faults.outage_to_deg": start + span,
                          "faults.outage_circuit": 1})
    epochs = np.flatnonzero(bench.measured)
    blank = epochs[~ro.measured[epochs]]
    first, last = np.searchsorted(epochs, blank[0]), np.searchsorted(epochs, blank[-1])
    k0, k1 = epochs[first], epochs[last + 1]  # first lost update, first update back
    during = np.append(ro.cal_sigma_true_post_deg[k0:k1] / r0.cal_sigma_true_post_deg[k0:k1],
                       ro.cal_sigma_true_prior_deg[k1] / r0.cal_sigma_true_prior_deg[k1])
    before = ro.cal_sigma_true_prior_deg[epochs] / r0.cal_sigma_true_prior_deg[epochs]
    after = ro.cal_sigma_true_post_deg[epochs] / r0.cal_sigma_true_post_deg[epochs]
    later = np.arange(last + 1, len(epochs))
    ok = later[after[later] <= 1 + RULES["recovered_within"]]
    back = int(ok[0]) if len(ok) else len(epochs) - 1
    swept = analysis.bearing_progress(s, bench.traj)
    worst_k = k0 + int(np.argmax(during))
    return {
        "from_deg": start, "to_deg": start + span, "blank_updates": int(len(blank)),
        "worst_at_lost_update": bool(worst_k in set(blank.tolist())),
        "worst_factor": float(during.max()), "worst_t_s": float(t[worst_k]),
        "before_update_factor": float(before[first:last + 2].max()),
        "post_factor_first": float(after[last + 1]),
        "recovery_updates": int(back - last), "recovery_s": float(t[epochs[back]] - t[k1]),
        "recovery_deg": float(swept[epochs[back]] - swept[k1]),
        "t": t, "with": ro.cal_sigma_true_post_deg, "without": r0.cal_sigma_true_post_deg,
        "blank_t": [float(t[k0]), float(t[k1])],
    }  # fmt: skip


def bias_response(bench: Bench, bias: np.ndarray) -> dict[str, np.ndarray]:
    """Mean calibration error (deg) that a constant measurement bias ``bias`` (3,) causes, by
    propagating it through the filter's stored gains (exact for the linear fixed-gain filter:
    the Monte-Carlo mean over runs converges to it).

    The truth has zero mean, so the mean estimate follows x <- Phi x between updates and
    x <- (I - K D) x + K b at them; the mean error is -x on the filter's states.
    """
    s, traj, filt, measured = bench.s, bench.traj, bench.filt, bench.measured
    claimed = bench.nominal().claimed
    bearing, rho = geometry_of(s, traj)
    x = np.zeros(filt.n)
    prior, post = np.empty(len(traj)), np.empty(len(traj))
    k2 = analysis.at_circuits(s, traj, [2.0])[0]
    heading_2 = 0.0
    for k in range(len(traj)):
        prior[k] = _cal_error(-x, bearing[k], rho[k])
        if measured[k]:
            K = claimed.gains[k]
            x = x + K @ (bias - filt.D[k] @ x)
        post[k] = _cal_error(-x, bearing[k], rho[k])
        if k == k2:
            heading_2 = float(-x[model.IDX["eps_Z"]])  # mean heading error after the update at 2 circuits
        if k < len(traj) - 1:
            x = filt.Phi[k] @ x
    return {"prior": prior, "post": post, "measured": measured, "heading_2": heading_2}


def _cal_error(e: np.ndarray, bearing: float, rho: float) -> float:
    from .montecarlo import calibration_error_deg

    return float(calibration_error_deg(e[None, :2], np.asarray(bearing), np.asarray(rho))[0])


def bias_study(bench: Bench) -> dict[str, Any]:
    """(c) An unmodelled azimuth bias of one resolver sigma: the calibration bias over the
    second circuit (its mean is what a bias does to the station's alignment error) and its
    range along the circuit, as a fraction of the bias."""
    s, traj = bench.s, bench.traj
    b = s.sensors.azimuth_sigma_rad
    resp = bias_response(bench, np.array([0.0, b, 0.0]))
    progress = analysis.bearing_progress(s, traj) / 360.0
    sel = resp["measured"] & (progress > 1.0) & (progress <= 2.0 + 1e-9)
    q = resp["post"][sel] / np.degrees(b)
    return {"bias_mrad": 1e3 * b, "mean_ratio": float(q.mean()), "min_ratio": float(q.min()),
            "max_ratio": float(q.max()), "abs_mean_ratio": float(np.abs(q).mean()),
            "ratio_1": float(resp["post"][analysis.at_circuits(s, traj, [1.0])[0]] / np.degrees(b)),
            "ratio_2": float(resp["post"][analysis.at_circuits(s, traj, [2.0])[0]] / np.degrees(b)),
            "heading_error_ratio_2": float(resp["heading_2"] / b),
            "t": traj.t, "post_ratio": resp["post"] / np.degrees(b), "measured": resp["measured"]}


def bias_state_study(bench: Bench) -> dict[str, Any]:
    """(c) "Including the azimuth bias in the filter": the truth's resolver azimuth bias is a
    random constant of one resolver sigma. The 20-state filter that does not model it (its
    states only, nothing added for it) against the 21-state filter that estimates it: the true
    sigma_cal of each (covariance analysis), and the part the bias alone causes, which is the
    calibration bias a bias of exactly one sigma gives (the error is linear in it; fixed-gain
    error budget), as a mean over the second circuit."""
    s0 = bench.s
    s = s0.replace(**{"sensors.azimuth_bias_state": "constant",
                      "sensors.azimuth_bias_state_sigma_rad": s0.sensors.azimuth_sigma_rad})
    traj = bench.traj
    b_deg = np.degrees(s0.sensors.azimuth_sigma_rad)
    progress = analysis.bearing_progress(s, traj) / 360.0
    out: dict[str, Any] = {"bias_mrad": 1e3 * s0.sensors.azimuth_sigma_rad}
    truth = full_series(s, traj, s.truth.model)
    i = model.state_space(s).idx["b_az"]
    P0_bias = np.zeros_like(truth.P0)
    P0_bias[i, i] = truth.P0[i, i]
    for key, d in (("ignored", FilterDesign("20", model.STATES, treatment="drop", optional=())),
                   ("estimated", FilterDesign("21", model.STATES))):
        filt = filter_series(s, traj, d, analysis.filter_model_series(s, traj, truth))
        r = covariance_result(s, traj, d, truth, filt, bench.measured)
        part = analysis.true_covariance(truth, filt, state_selection(s, d), r.claimed.gains, bench.measured,
                                        P0_truth=P0_bias, Qd_truth=np.zeros_like(truth.Qd),
                                        R_truth=np.zeros_like(truth.R[0]))
        bearing, rho = geometry_of(s, traj)
        part_deg = analysis.cal_sigma_deg(part.post[:, :2, :2], bearing, rho)
        sel = bench.measured & (progress > 1.0) & (progress <= 2.0 + 1e-9)
        out[key] = {**sigmas(s, traj, r), "states": len(d.states(model.state_space(s))),
                    "bias_part_ratio": float(part_deg[sel].mean() / b_deg)}
    for c in ("1.5", "2"):
        out[f"improvement_pct_{c}"] = 100 * (1 - out["estimated"][f"post_{c}"] / out["ignored"][f"post_{c}"])
    return out


def transition_study(bench: Bench) -> dict[str, Any]:
    """(f) One transition matrix built at zero velocity, against the time-varying one; true
    sigma (the truth stays time-varying). To find what a constant matrix loses, the filter's A
    is also built with the velocity terms removed but the specific force kept, with the specific
    force removed, and held constant over each measurement interval."""
    s, traj, truth, filt, measured = bench.s, bench.traj, bench.truth, bench.filt, bench.measured
    sc = s.replace(**{"filter.constant_transition": True})
    const = covariance_result(sc, traj, D20, truth, filter_series(sc, traj, D20), measured)
    out: dict[str, Any] = {"time_varying": sigmas(s, traj, bench.nominal()), "constant": sigmas(s, traj, const)}
    for c in (1.5, 2.0):
        out[f"factor_{c:g}"] = out["constant"][f"post_{c:g}"] / out["time_varying"][f"post_{c:g}"]
    f_n, f_e = model.specific_force(traj.lat, traj.v_n, traj.v_e, traj.a_n, traj.a_e, s)
    z = np.zeros_like(traj.v_n)
    epochs = np.flatnonzero(measured)
    A_full = _mid(model.system_matrix(traj.lat, traj.v_n, traj.v_e, f_n, f_e, s, s.filter.model))
    hold = epochs[np.maximum(np.searchsorted(epochs, np.arange(len(A_full)), side="right") - 1, 0)]
    variants = {
        "no_velocity": _mid(model.system_matrix(traj.lat, z, z, f_n, f_e, s, s.filter.model)),
        "no_specific_force": _mid(model.system_matrix(traj.lat, traj.v_n, traj.v_e, z, z, s, s.filter.model)),
        "held_per_interval": A_full[hold],
    }
    dt = float(traj.t[1] - traj.t[0])
    for name, A in variants.items():
        Phi, Qd = model.discretize(A, model.process_noise_intensity(s), dt)
        r = covariance_result(s, traj, D20, truth, dataclasses.replace(filt, Phi=Phi, Qd=Qd), measured)
        out[name] = sigmas(s, traj, r)
    out["specific_force_mps2"] = float(np.median(np.hypot(f_n, f_e)))
    return out


def _mid(A: np.ndarray) -> np.ndarray:
    """A at mid-step, as :func:`vorcal_link.filters.system_matrices` builds it."""
    return 0.5 * (A[:-1] + A[1:])


def task_dynamics(bench: Bench, st: Settings) -> Result:
    """(f) constant transition matrix and its cause, the Earth-rate-off sortie (heading is
    learned only by gyrocompassing) and the ellipse."""
    s, traj = bench.s, bench.traj
    trans = transition_study(bench)
    r0 = analysis.analyse(s.replace(**{"earth.rate": 0.0}), traj, [D20])["20"]
    k2 = analysis.at_circuits(s, traj, [2.0])[0]
    earth = {**sigmas(s, traj, r0), "rms_second_circuit_deg": second_circuit_rms(s, traj, r0),
             "heading_sigma_post_2_mrad": 1e3 * float(np.sqrt(r0.true.post[k2, 6, 6]))}
    return ({"transition": trans, "earth_rate_zero": earth, "pattern": pattern_study(bench)},
            {"earth_rate_zero": {"t": traj.t, "post": r0.cal_sigma_true_post_deg}})


def pattern_study(bench: Bench) -> dict[str, float]:
    """(d) The other pattern the paper tried: an ellipse about the station instead of the circle."""
    s = bench.s
    se = s.replace(**{"orbit.pattern": "ellipse"})
    traj = sortie(se)
    ell = sigmas(se, traj, analysis.analyse(se, traj, [D20])["20"])
    circ = sigmas(s, bench.traj, bench.nominal())
    out = {"ratio": s.orbit.ellipse_ratio}
    for c in (1.5, 2.0):
        out[f"ellipse_{c:g}"], out[f"circle_{c:g}"] = ell[f"post_{c:g}"], circ[f"post_{c:g}"]
        out[f"factor_{c:g}"] = ell[f"post_{c:g}"] / circ[f"post_{c:g}"]
    return out


def heading_for_accuracy(bench: Bench, target_deg: float) -> float:
    """Heading sigma (mrad) at which the second-circuit RMS of sigma_cal equals ``target_deg``
    (root of a monotonic function of the initial heading variance, on one :class:`Bench`).
    NaN if even a perfect initial heading cannot reach it."""
    from scipy.optimize import brentq

    s = bench.s

    def excess(h_mrad: float) -> float:
        r = bench.variant(**{"ins.heading_sigma_rad": h_mrad * 1e-3})
        return second_circuit_rms(bench.s, bench.traj, r) - target_deg

    lo, hi = 1e-3, 1e3 * s.ins.heading_sigma_rad
    if excess(lo) > 0 or excess(hi) < 0:
        return float("nan")
    return float(brentq(excess, lo, hi, xtol=1e-4))


def task_noise(bench: Bench, st: Settings) -> Result:
    """Everything that changes only noise levels or the schedule, on the nominal bench:
    Fig. 9a (range noise; read at 1.5 circuits of the same sortie, which is what a sortie cut
    there gives), angle noise /3, the outage and the heading sweep."""
    s = bench.s
    numbers: dict[str, Any] = {"sweeps": {"range": sweep(s, "sensors.range_sigma_m", st.range_sigmas_m, bench)}}
    numbers["range_knee"] = range_knee(numbers["sweeps"]["range"])
    numbers["angle"] = angle_study(bench)
    outage = outage_study(bench)
    arrays: dict[str, Any] = {"outage": {k: outage.pop(k) for k in ("t", "with", "without")}}
    arrays["outage"]["blank_t"] = outage["blank_t"]
    numbers["outage"] = outage
    hs: dict[str, list[float]] = {"x": list(st.headings_mrad), "post_1.5": [], "post_2": [], "rms": []}
    for h in st.headings_mrad:
        r = bench.variant(**{"ins.heading_sigma_rad": h * 1e-3})
        hs["post_1.5"].append(sigma_at(s, bench.traj, r, 1.5))
        hs["post_2"].append(sigma_at(s, bench.traj, r, 2.0))
        hs["rms"].append(second_circuit_rms(s, bench.traj, r))
    numbers["heading_sweep"] = hs
    return numbers, arrays


def task_regime(bench: Bench, st: Settings, heading_mrad: float) -> Result:
    """The claims again in the "0.1 deg regime": the nominal sortie with the initial heading
    sigma that makes the second-circuit RMS 0.1 deg. Claims that move to the paper's figure
    here differ from it because of the heading alone."""
    bench = bench.derive(**{"ins.heading_sigma_rad": heading_mrad * 1e-3})
    good, r = bench.s, bench.nominal()
    outage = outage_study(bench)
    tr = transition_study(bench)
    numbers = {
        "heading_mrad": heading_mrad, "sigma": sigmas(good, bench.traj, r),
        "rms_second_circuit_deg": second_circuit_rms(good, bench.traj, r),
        "angle": angle_study(bench),
        "outage": {k: v for k, v in outage.items() if np.isscalar(v)},
        "ins": ins_factors(bench, PAPER["ins_error_factor"]),
        "transition": {k: tr[k] for k in ("time_varying", "constant", "factor_1.5", "factor_2")},
        "bias": {k: v for k, v in bias_study(bench).items() if np.isscalar(v)},
    }  # fmt: skip
    arrays = {"t": bench.traj.t, "post": r.cal_sigma_true_post_deg}
    return {"regime": numbers}, {"regime": arrays}


LINEARISATION_OFFSETS_M = (0.0, 50.0, 200.0, 1000.0)


def task_linearisation(bench: Bench, st: Settings) -> Result:
    """(f) a systematic INS position error (sim/linearisation.py): the nonlinear-truth sortie
    with every run's INS position displaced, the live 20-state EKF on it, runs paired."""
    from .linearisation import offset_study

    rows = offset_study(bench.s, max(st.nonlinear_runs, 2), LINEARISATION_OFFSETS_M)
    at50 = next(r for r in rows if r["offset_m"] == PAPER["linearisation_offset_m"])
    return {"linearisation": {"rows": rows, "runs": rows[0]["runs"], "rms_50": at50["rms_change_2"],
                              "largest_m": rows[-1]["offset_m"], "rms_largest": rows[-1]["rms_change_2"],
                              "sigma_2": at50["sigma_cal_2"]}}, {}


def task_bias(bench: Bench, st: Settings) -> Result:
    """(c) azimuth bias: deterministic propagation through the gains, checked by the Monte
    Carlo mean over runs (linear truth, the bias set in the simulated resolver)."""
    from .montecarlo import run_montecarlo

    s = bench.s
    det = bias_study(bench)
    sb = s.replace(**{"sensors.azimuth_bias_rad": s.sensors.azimuth_sigma_rad})
    mc = run_montecarlo(sb, st.mc_runs, "linear", [D20])["20"]
    b_deg = np.degrees(s.sensors.azimuth_sigma_rad)
    sel = (mc.circuits > 1.0) & (mc.circuits <= 2.0 + 1e-9)
    per_run = mc.err_post_deg[:, sel].mean(axis=1) / b_deg  # circuit mean of each run
    det["mc_mean_ratio"] = float(per_run.mean())
    det["mc_mean_ratio_se"] = float(per_run.std(ddof=1) / np.sqrt(mc.runs))
    det["mc_runs"] = mc.runs
    det["mc_consistent"] = bool(abs(det["mc_mean_ratio"] - det["mean_ratio"]) <= 3 * det["mc_mean_ratio_se"])
    if st.mode == "full":  # four covariance analyses of a 21-state model: the full report only
        det["state"] = bias_state_study(bench)
    arrays = {"t": det.pop("t"), "post_ratio": det.pop("post_ratio"), "measured": det.pop("measured"),
              "mc_t": mc.t, "mc_ratio": mc.mean_post_deg / b_deg}
    return {"bias": det}, {"bias": arrays}


def task_budget(bench: Bench, st: Settings) -> Result:
    """Error budget by source (analysis.error_budget), with the initial heading split out of
    the initial INS errors (the same fixed-gain algebra with only eps_Z's initial variance on)."""
    s, traj, truth, filt, measured = bench.s, bench.traj, bench.truth, bench.filt, bench.measured
    budget = analysis.error_budget(s, traj)
    claimed = bench.nominal().claimed
    bearing, rho = geometry_of(s, traj)
    P0 = np.zeros((model.N, model.N))
    P0[6, 6] = truth.P0[6, 6]
    run = analysis.true_covariance(truth, filt, np.eye(model.N), claimed.gains, measured, P0_truth=P0,
                                   Qd_truth=np.zeros_like(truth.Qd), R_truth=np.zeros((3, 3)))
    heading = analysis.cal_sigma_deg(run.post[:, :2, :2], bearing, rho)
    k15, k2 = analysis.at_circuits(s, traj, [1.5, 2.0])
    rows = []
    for name, sig in budget.items():
        rows.append({"source": name, "sigma_1.5": float(sig[k15]), "sigma_2": float(sig[k2])})
    total2 = float(np.sqrt(sum(r["sigma_2"] ** 2 for r in rows)))
    total15 = float(np.sqrt(sum(r["sigma_1.5"] ** 2 for r in rows)))
    for r in rows:
        r["share_pct_2"] = 100 * r["sigma_2"] ** 2 / total2**2
    rows.sort(key=lambda r: -r["sigma_2"])
    init = next(r for r in rows if r["source"] == "initial INS errors")
    other2 = np.sqrt(max(init["sigma_2"] ** 2 - heading[k2] ** 2, 0.0))
    numbers = {"rows": rows, "total_1.5": total15, "total_2": total2,
               "initial_heading_1.5": float(heading[k15]), "initial_heading_2": float(heading[k2]),
               "initial_heading_share_pct_2": float(100 * heading[k2] ** 2 / total2**2),
               "initial_other_2": float(other2),
               "angle_share_pct_2": float(sum(r["share_pct_2"] for r in rows
                                              if r["source"] in ("azimuth noise", "elevation noise")))}
    return {"budget": numbers}, {}


def rotation_check(s: Scenario, traj: Trajectory, angle_rad: float = 1e-3) -> dict[str, float]:
    """The physics behind the heading limit: rotate the whole navigation solution about the
    station by ``angle_rad`` (position and heading together) and see what the linearised range
    and azimuth measurements change by, against rotating the position alone. Worst over the orbit."""
    st = model.Station.from_scenario(s)
    bearing, rho = traj.bearing_from(st)
    D = model.measurement_matrix(traj.lat, traj.lon, traj.alt, st)
    x = np.zeros((len(traj), model.N))
    x[:, 0] = -angle_rad * rho * np.sin(bearing)
    x[:, 1] = angle_rad * rho * np.cos(bearing)
    pos_only = np.einsum("kij,kj->ki", D, x)
    best = None
    for sign in (1.0, -1.0):  # whichever sign of eps_Z is the rigid rotation in this convention
        x[:, 6] = sign * angle_rad
        y = np.einsum("kij,kj->ki", D, x)
        if best is None or np.abs(y[:, 1]).max() < np.abs(best[:, 1]).max():
            best = y
    # the paper's printed azimuth row: sin psi / (R cos theta), -cos psi / (R cos theta), -1 on eps_Z
    printed = np.stack([np.sin(bearing) / rho, -np.cos(bearing) / rho, -np.ones_like(rho)], axis=-1)
    ours = D[:, 1, [model.IDX["dr_N"], model.IDX["dr_E"], model.IDX["eps_Z"]]]
    pos_dev = np.abs(ours[:, :2] - printed[:, :2]).max() / np.abs(printed[:, :2]).max()
    return {"angle_mrad": 1e3 * angle_rad,
            "printed_row_position_dev_pct": 100 * float(pos_dev),
            "printed_row_heading_dev": float(np.abs(ours[:, 2] - printed[:, 2]).max()),
            "azimuth_change_position_only_mrad": 1e3 * float(np.abs(pos_only[:, 1]).max()),
            "azimuth_change_rigid_mrad": 1e3 * float(np.abs(best[:, 1]).max()),
            "range_change_rigid_m": float(np.abs(best[:, 0]).max())}


def task_counterfactual(bench: Bench, st: Settings) -> Result:
    """A hypothesis for the paper's better heading, shown as a run: flip the sign of eps_Z in
    the azimuth row of D, in truth and filter alike. The rigid rotation about the station then
    changes the azimuth by twice the angle, so the resolver measures the heading directly. This
    is not a physical model; it tests whether a heading that is observable from the angles would
    reproduce the paper's pattern (0.1 deg, angle noise mattering, INS x3 -> x2)."""
    s, traj = bench.s, bench.traj
    out: dict[str, Any] = {"rotation": rotation_check(s, traj)}
    q = PAPER["angle_noise_divisor"]
    cases = {
        "nominal": {},
        "angle": {"sensors.azimuth_sigma_rad": s.sensors.azimuth_sigma_rad / q,
                  "sensors.elevation_sigma_rad": s.sensors.elevation_sigma_rad / q},
        "ins": {"ins.grade": PAPER["ins_error_factor"]},
    }  # fmt: skip
    flipped: dict[str, FilterResult] = {}
    for name, ov in cases.items():
        s2 = s.replace(**ov)
        b2 = bench.derive(**ov) if set(ov) <= NOISE_KEYS else Bench(s2, traj)
        truth, filt = _flip_heading(b2.truth), _flip_heading(b2.filt)
        flipped[name] = covariance_result(s2, traj, D20, truth, filt, b2.measured)
        out[name] = sigmas(s2, traj, flipped[name])
        if name == "ins":  # the flipped nominal filter's gains on the worse truth
            fixed = covariance_result(s2, traj, D20, truth, _flip_heading(bench.filt), b2.measured,
                                      claimed=flipped["nominal"].claimed)
            out["ins_fixed"] = sigmas(s2, traj, fixed)
    n = out["nominal"]
    out["rms_second_circuit_deg"] = second_circuit_rms(s, traj, flipped["nominal"])
    out["angle_reduction_pct_1.5"] = 100 * (1 - out["angle"]["post_1.5"] / n["post_1.5"])
    out["ins_factor_1.5"] = out["ins"]["post_1.5"] / n["post_1.5"]
    out["ins_fixed_factor_1.5"] = out["ins_fixed"]["post_1.5"] / n["post_1.5"]
    out["verdicts"] = {
        "overall": ratio_verdict(out["rms_second_circuit_deg"], PAPER["overall_accuracy_deg"]),
        "angle": ratio_verdict(out["angle_reduction_pct_1.5"], PAPER["angle_noise_reduction_pct"]),
        "ins": worst(ratio_verdict(out["ins_factor_1.5"], PAPER["ins_sigma_factor_optimal"]),
                     ratio_verdict(out["ins_fixed_factor_1.5"], PAPER["ins_sigma_factor_nominal_gains"])),
    }
    return {"counterfactual": out}, {}


def _flip_heading(series: ModelSeries) -> ModelSeries:
    D = series.D.copy()
    D[:, 1, model.IDX["eps_Z"]] *= -1.0
    return dataclasses.replace(series, D=D)


def task_drop(bench: Bench, st: Settings, treatment: str) -> Result:
    """The cost of each dropped Markov state: the 20-state design less one state, true sigma
    at 1.5 and 2 circuits against the full truth.

    A state whose removal *lowers* the true sigma is rerun with the truth model set to the
    filter's own (``truth.model = filter.model``): if the cost is then non-negative, the gain
    came from the 20-state filter not being optimal against the fuller truth.
    """
    s = bench.s
    s2 = s.replace(**{"filter.reduced_treatment": treatment})
    designs = [FilterDesign(f"-{name}", tuple(k for k in model.STATES if k != name)) for name in model.STATES[7:]]
    res = _drop_results(bench, s2, designs)
    traj = bench.traj
    rows = [{"state": d.name[1:], **{f"true_{c:g}": sigma_at(s2, traj, res[d.name], c) for c in (1.5, 2.0)},
             **{f"claimed_{c:g}": sigma_at(s2, traj, res[d.name], c, kind="claimed") for c in (1.5, 2.0)}}
            for d in designs]
    full = sigma_at(s, traj, bench.nominal(), 2.0)
    negative = [d for d, r in zip(designs, rows, strict=True) if r["true_2"] < full * (1 - 1e-3)]
    matched: list[dict[str, Any]] = []
    if negative:
        sm = s2.replace(**{"truth.model": s.filter.model})
        bm = Bench(sm, traj)
        full_m = sigma_at(sm, traj, bm.nominal(), 2.0)
        res_m = _drop_results(bm, sm, negative)
        matched = [{"state": d.name[1:], "cost_pct": 100 * (sigma_at(sm, traj, res_m[d.name], 2.0) / full_m - 1)}
                   for d in negative]
    return {"drop_one": {treatment: rows}, "drop_one_matched": {treatment: matched}}, {}


def _drop_results(bench: Bench, s2: Scenario, designs: list[FilterDesign]) -> dict[str, FilterResult]:
    """Consider filters reuse the bench's 20-state models; noise filters need their own."""
    if s2.filter.reduced_treatment == "consider":
        return {d.name: bench.consider(d) for d in designs}
    return analysis.analyse(s2, bench.traj, designs)


def mc_consistency(r: Any) -> dict[str, Any]:
    """Run-average NEES over the update epochs against the 99 % band of a consistent filter,
    the runs that left the filter's covariance, and sigma at 2 circuits without them."""
    lo, hi = r.nees_bounds("pos_post")
    flo, fhi = r.nees_bounds("full_post")
    kept = r.std_post_kept_deg
    return {"runs": r.runs, "nees_pos": float(r.mean_nees("pos_post")[1:].mean()), "nees_pos_lo": lo,
            "nees_pos_hi": hi, "nees_full": float(r.mean_nees("full_post")[1:].mean()), "nees_full_lo": flo,
            "nees_full_hi": fhi, "dof_full": r.n, "diverged": int(r.diverged.sum()),
            "kept_2": float(kept[-1]), "all_2": float(r.std_post_deg[-1])}


def task_montecarlo(bench: Bench, st: Settings) -> Result:
    """Fig. 8 (linear truth, all three filters), the nonlinear-truth check of the 20-state
    filter, and triangular against Gaussian range noise (same seed)."""
    from vorcal_link.commands import montecarlo as mc_cmd

    from .montecarlo import run_montecarlo

    s, traj = bench.s, bench.traj
    lin = run_montecarlo(s, st.mc_runs, "linear")
    nonlin = run_montecarlo(s, st.nonlinear_runs, "nonlinear", [D20])
    shapes = {}
    for shape in ("triangular", "gaussian"):
        r = lin["20"] if shape == s.sensors.range_noise else run_montecarlo(
            s.replace(**{"sensors.range_noise": shape}), st.mc_runs, "linear", [D20])["20"]
        shapes[shape] = r
    numbers: dict[str, Any] = {
        "linear": mc_cmd.summary_rows(s, traj, lin), "nonlinear": mc_cmd.summary_rows(s, traj, nonlin),
        "runs": st.mc_runs, "nonlinear_runs": st.nonlinear_runs, "seed": s.sim.seed,
    }  # fmt: skip
    matched = run_montecarlo(s.replace(**{"truth.model": s.filter.model}), st.mc_runs, "linear", [D20])["20"]
    numbers["consistency"] = {name: mc_consistency(r) for name, r in
                              {**lin, "nonlinear_20": nonlin["20"], "matched_20": matched}.items()}
    shape_n: dict[str, Any] = {"runs": st.mc_runs}
    for c in (1.5, 2.0):
        m = int(np.searchsorted(shapes["triangular"].epochs, analysis.at_circuits(s, traj, [c])[0]))
        tri, gau = shapes["triangular"].std_post_deg[m], shapes["gaussian"].std_post_deg[m]
        shape_n[f"triangular_{c:g}"], shape_n[f"gaussian_{c:g}"] = float(tri), float(gau)
        shape_n[f"diff_pct_{c:g}"] = float(100 * (tri / gau - 1))
    # two independent sample sigmas of N runs: relative sd of their ratio about 1/sqrt(N)
    shape_n["sampling_pct"] = float(100 / np.sqrt(st.mc_runs))
    numbers["range_shape"] = shape_n
    arrays = {"linear": lin}
    return {"montecarlo": numbers}, {"montecarlo": arrays}


# --------------------------------------------------------------------------- the claims


def claims(n: dict[str, Any]) -> list[dict[str, Any]]:
    """Each §6 claim beside our figure and a verdict, from the study's numbers only. Every
    claim carries the circuit counts its figures are quoted at."""
    out = _claims(n)
    for c in out:
        c["circuits"] = [SENSITIVITY_CIRCUITS, 2.0]
    return out


def _claims(n: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    ins = n["ins"]["aligned"]
    out.append({
        "id": "ins", "title": "INS quality",
        "paper": {k: PAPER[k] for k in
                  ("ins_error_factor", "ins_sigma_factor_optimal", "ins_sigma_factor_nominal_gains")},
        "ours": {"optimal_1.5": ins["optimal_factor_1.5"], "fixed_1.5": ins["fixed_factor_1.5"],
                 "optimal_2": ins["optimal_factor_2"], "fixed_2": ins["fixed_factor_2"]},
        "verdict": worst(ratio_verdict(ins["optimal_factor_1.5"], PAPER["ins_sigma_factor_optimal"]),
                         ratio_verdict(ins["fixed_factor_1.5"], PAPER["ins_sigma_factor_nominal_gains"])),
    })  # fmt: skip
    knee = n["range_knee"]
    out.append({"id": "range", "title": "range-finder accuracy",
                "paper": {"range_sigma_limit_m": PAPER["range_sigma_limit_m"]},
                "ours": {"knee_m": knee["knee_m"], "rise_pct": 100 * RULES["range_knee_rise"],
                         "steepest_m": knee["steepest_m"]},
                "verdict": ratio_verdict(knee["knee_m"], PAPER["range_sigma_limit_m"])})
    alt = n["sweeps"]["altitude"]
    nominal_alt = n["scenario"]["altitude_m"]
    a_nom = float(np.interp(nominal_alt, alt["x"], alt["post"]))
    a_lim = float(np.interp(PAPER["altitude_limit_m"], alt["x"], alt["post"]))
    rise = 100 * (a_lim / a_nom - 1)
    rise_max = 100 * (alt["post"][-1] / a_nom - 1)
    out.append({"id": "altitude", "title": "altitude",
                "paper": {"altitude_limit_m": PAPER["altitude_limit_m"]},
                "ours": {"nominal_m": nominal_alt, "rise_pct": rise, "max_m": alt["x"][-1], "rise_max_pct": rise_max},
                "verdict": threshold_verdict(rise, RULES["altitude_agrees_pct"], RULES["altitude_partly_pct"])})
    ang = n["angle"]
    out.append({"id": "angle", "title": "angle noise",
                "paper": {k: PAPER[k] for k in ("angle_noise_divisor", "angle_noise_reduction_pct")},
                "ours": {"reduction_1.5": ang["reduction_pct_1.5"], "reduction_2": ang["reduction_pct_2"]},
                "verdict": ratio_verdict(ang["reduction_pct_1.5"], PAPER["angle_noise_reduction_pct"])})
    b = n["bias"]
    out.append({"id": "bias", "title": "azimuth bias",
                "paper": {"azimuth_bias_ratio": PAPER["azimuth_bias_ratio"]},
                "ours": {"mean_ratio": b["mean_ratio"], "min_ratio": b["min_ratio"], "max_ratio": b["max_ratio"],
                         "mc_mean_ratio": b["mc_mean_ratio"]},
                "verdict": ratio_verdict(b["mean_ratio"], PAPER["azimuth_bias_ratio"])})
    bs = b.get("state")
    out += [] if bs is None else [{"id": "bias_state", "title": "azimuth bias in the filter",
                "paper": {"agrees_pct": RULES["bias_state_agrees_pct"]},
                "ours": {"change_1.5": -bs["improvement_pct_1.5"], "change_2": -bs["improvement_pct_2"],
                         "ignored_2": bs["ignored"]["post_2"], "estimated_2": bs["estimated"]["post_2"],
                         "part_ignored": bs["ignored"]["bias_part_ratio"],
                         "part_estimated": bs["estimated"]["bias_part_ratio"]},
                "verdict": threshold_verdict(bs["improvement_pct_2"], RULES["bias_state_agrees_pct"],
                                             RULES["bias_state_partly_pct"])}]
    o = n["outage"]
    out.append({"id": "outage", "title": "measurement outage",
                "paper": {k: PAPER[k] for k in ("outage_factor_low", "outage_factor_high")},
                "ours": {"worst_factor": o["worst_factor"], "recovery_updates": o["recovery_updates"],
                         "recovery_s": o["recovery_s"], "recovered_pct": 100 * RULES["recovered_within"]},
                "verdict": worst(
                    range_verdict(o["worst_factor"], PAPER["outage_factor_low"], PAPER["outage_factor_high"]),
                    "agrees" if o["recovery_deg"] <= 360 * PAPER["outage_fraction_of_circuit"] else "partly")})
    sh = n["montecarlo"]["range_shape"]
    tol = max(RULES["shape_agrees_pct"], RULES["shape_sampling_sigmas"] * sh["sampling_pct"])
    out.append({"id": "shape", "title": "triangular range noise",
                "paper": {},
                "ours": {"diff_1.5": sh["diff_pct_1.5"], "diff_2": sh["diff_pct_2"], "runs": sh["runs"],
                         "tol_pct": tol},
                "verdict": "agrees" if max(abs(sh["diff_pct_1.5"]), abs(sh["diff_pct_2"])) <= tol else "differs"})
    tr = n["transition"]
    out.append({"id": "transition", "title": "constant transition matrix",
                "paper": {},
                "ours": {"factor_1.5": tr["factor_1.5"], "factor_2": tr["factor_2"]},
                "verdict": threshold_verdict(tr["factor_1.5"] - 1, RULES["transition_agrees"],
                                             RULES["transition_partly"])})
    pat = n["pattern"]
    out.append({"id": "pattern", "title": "other patterns are not better", "paper": {},
                "ours": {"ratio": pat["ratio"], "factor_1.5": pat["factor_1.5"], "factor_2": pat["factor_2"]},
                "verdict": "agrees" if pat["factor_1.5"] >= 1 - RULES["ratio_agrees"] else "differs"})
    lin = n.get("linearisation")
    if lin is not None:
        worst_ratio = max(r["rms_change_2"] for r in lin["rows"]) / lin["sigma_2"]
        out.append({"id": "linearisation", "title": "systematic position error",
                    "paper": {"linearisation_offset_m": PAPER["linearisation_offset_m"]},
                    "ours": {"rms_50": lin["rms_50"], "rms_largest": lin["rms_largest"], "largest_m": lin["largest_m"],
                             "sigma_2": lin["sigma_2"], "runs": lin["runs"],
                             "offset_m": PAPER["linearisation_offset_m"],
                             "significant_pct": 100 * RULES["linearisation_significant"]},
                    "verdict": "agrees" if worst_ratio > RULES["linearisation_significant"] else "differs"})
    nom = n["nominal"]
    out.append({"id": "overall", "title": "overall accuracy",
                "paper": {"overall_accuracy_deg": PAPER["overall_accuracy_deg"]},
                "ours": {"rms_second_circuit": nom["rms_second_circuit_deg"], "sigma_2": nom["sigma_2_deg"]},
                "verdict": ratio_verdict(nom["rms_second_circuit_deg"], PAPER["overall_accuracy_deg"])})
    return out


def regime_verdicts(r: dict[str, Any]) -> dict[str, str]:
    """The same verdict rules applied to the claims recomputed in the 0.1 deg regime."""
    ins = r["ins"]["aligned"]
    return {
        "overall": ratio_verdict(r["rms_second_circuit_deg"], PAPER["overall_accuracy_deg"]),
        "angle": ratio_verdict(r["angle"]["reduction_pct_1.5"], PAPER["angle_noise_reduction_pct"]),
        "outage": range_verdict(r["outage"]["worst_factor"], PAPER["outage_factor_low"], PAPER["outage_factor_high"]),
        "ins": worst(ratio_verdict(ins["optimal_factor_1.5"], PAPER["ins_sigma_factor_optimal"]),
                     ratio_verdict(ins["fixed_factor_1.5"], PAPER["ins_sigma_factor_nominal_gains"])),
        "transition": threshold_verdict(r["transition"]["factor_1.5"] - 1, RULES["transition_agrees"],
                                        RULES["transition_partly"]),
        "bias": ratio_verdict(r["bias"]["mean_ratio"], PAPER["azimuth_bias_ratio"]),
    }


def scenario_numbers(s: Scenario) -> dict[str, float]:
    """The scenario values the report quotes (from the configuration, never typed)."""
    return {
        "radius_m": s.orbit.radius_m, "altitude_m": s.orbit.altitude_m, "speed_mps": s.orbit.speed_mps,
        "interval_s": s.sensors.measurement_interval_s, "circuits": s.orbit.circuits, "lat_deg": s.station.lat_deg,
        "range_sigma_m": s.sensors.range_sigma_m, "azimuth_sigma_mrad": 1e3 * s.sensors.azimuth_sigma_rad,
        "heading_sigma_mrad": 1e3 * s.ins.heading_sigma_rad,
        "heading_sigma_deg": float(np.degrees(s.ins.heading_sigma_rad)),
        "tilt_sigma_mrad": 1e3 * s.ins.tilt_sigma_rad, "step_s": s.filter.step_s,
        "earth_rate": s.earth.rate, "sensitivity_circuits": SENSITIVITY_CIRCUITS,
        "claim_circuits": [SENSITIVITY_CIRCUITS, 2.0], "position_sigma_m": s.ins.position_sigma_m,
    }  # fmt: skip


# --------------------------------------------------------------------------- running it


@dataclass(frozen=True)
class Task:
    """One unit of work: a top-level function (so a worker process can unpickle it) and its
    extra arguments."""

    fn: Callable[..., Result]
    args: tuple[Any, ...] = ()

    @property
    def name(self) -> str:
        return "_".join([self.fn.__name__.removeprefix("task_"), *(a for a in self.args if isinstance(a, str))])


def tasks_for(st: Settings) -> list[Task]:
    """Longest first, so two workers finish together. (The regime task comes later: it needs
    the heading that gives 0.1 deg, found while these run.)"""
    out = [Task(task_montecarlo), Task(task_budget)]
    out += [Task(task_drop, (t,)) for t in st.drop_treatments]
    out += [Task(task_sweep, (k,)) for k in ("radius", "speed", "interval")]
    out += [Task(task_noise), Task(task_dynamics), Task(task_sweep, ("altitude",)), Task(task_ins),
            Task(task_counterfactual), Task(task_bias), Task(task_nominal), Task(task_linearisation)]
    return out


def _run_task(task: Task, bench: Bench, st: Settings) -> tuple[str, Result, float]:
    t0 = time.perf_counter()
    out = task.fn(bench, st, *task.args)
    return task.name, out, time.perf_counter() - t0


def _merge(into: dict[str, Any], part: dict[str, Any]) -> None:
    for k, v in part.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            _merge(into[k], v)
        else:
            into[k] = v


@dataclass
class Study:
    numbers: dict[str, Any]
    arrays: dict[str, Any]


def run_study(st: Settings, s: Scenario | None = None, progress: Callable[[str], None] | None = None) -> Study:
    """Run every task on ``st.workers`` processes (1: in this process) and derive the claims.
    ``progress`` gets one line per finished task."""
    s = nominal_scenario() if s is None else s
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    numbers: dict[str, Any] = {"scenario": scenario_numbers(s), "paper": dict(PAPER), "rules": dict(RULES)}
    arrays: dict[str, Any] = {}
    timings: dict[str, float] = {}

    def collect(name: str, result: Result, dt: float) -> None:
        _merge(numbers, result[0])
        _merge(arrays, result[1])
        timings[name] = dt
        say(f"{name}: {dt:.1f} s")

    bench = Bench(s)  # the nominal models, discretised once and shipped to every task
    target = PAPER["overall_accuracy_deg"]
    if st.workers <= 1:
        for task in tasks_for(st):
            collect(*_run_task(task, bench, st))
        h = heading_for_accuracy(bench, target)
        if np.isfinite(h):
            collect(*_run_task(Task(task_regime, (h,)), bench, st))
    else:
        import multiprocessing

        methods = multiprocessing.get_all_start_methods()
        ctx = multiprocessing.get_context("fork" if "fork" in methods else None)
        with ProcessPoolExecutor(max_workers=st.workers, mp_context=ctx) as pool:
            todo = tasks_for(st)
            futures = [pool.submit(_run_task, task, bench, st) for task in todo[:st.workers]]
            h = heading_for_accuracy(bench, target)  # while the first tasks run
            if np.isfinite(h):
                futures.append(pool.submit(_run_task, Task(task_regime, (h,)), bench, st))
            futures += [pool.submit(_run_task, task, bench, st) for task in todo[st.workers:]]
            for fut in as_completed(futures):
                collect(*fut.result())
    numbers["heading_for_accuracy_mrad"] = h
    numbers["claims"] = claims(numbers)
    if "regime" in numbers:
        numbers["regime"]["verdicts"] = regime_verdicts(numbers["regime"])
    numbers["meta"] = {"mode": st.mode, "mc_runs": st.mc_runs, "nonlinear_runs": st.nonlinear_runs,
                       "seed": s.sim.seed, "workers": st.workers, "elapsed_s": time.perf_counter() - t0,
                       "task_s": timings}
    return Study(numbers, arrays)
