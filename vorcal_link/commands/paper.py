"""``vorcal paper``: reproduce the paper's §6 (Figs. 6-9 and every claim) as a report.

Writes ``report.md``, the PNG figures and ``numbers.json`` to ``--out`` (default docs/paper).
The report is rendered from ``numbers.json`` alone (the study's numbers after a JSON round
trip), so every number in it is one the code computed; the figures are drawn from the study's
arrays. The study itself lives in :mod:`sim.paper` (it needs the simulator's trajectory and
Monte Carlo, which the core does not import).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from .. import plotworker, report
from . import common

HELP = "reproduce the paper's figures and claims: Markdown report, PNG figures and numbers.json"
DEFAULT_OUT = "docs/paper"
FIGURES = {
    "fig6": "fig6_position.png",
    "fig7": "fig7_covariance.png",
    "fig8": "fig8_montecarlo.png",
    "fig9": "fig9_sensitivity.png",
    "heading": "fig10_heading.png",
    "outage": "fig11_outage.png",
    "reduced": "fig12_reduced.png",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", metavar="DIR", help=f"output directory (default: {DEFAULT_OUT})")
    p.add_argument("--quick", action="store_true",
                   help="fewer Monte-Carlo runs and coarser sweeps (what CI runs, well under 20 s)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), metavar="N",
                   help="processes for the study's independent tasks (default: 2, or 1 on one core)")


def run(args: argparse.Namespace) -> int:
    from sim import paper

    t0 = time.perf_counter()
    settings = dataclasses.replace(paper.QUICK if args.quick else paper.FULL, workers=max(1, args.workers))
    study = paper.run_study(settings, progress=lambda msg: common.status(f"paper: {msg}"))
    out = common.out_dir(args.out, DEFAULT_OUT)
    report.write_json(out / "numbers.json", study.numbers)
    numbers = json.loads((out / "numbers.json").read_text())  # the report sees only what the file holds
    write_figures(numbers, study.arrays, out)
    (out / "report.md").write_text(render(numbers))
    print(format_claims(numbers["claims"]))
    common.status(f"paper: wrote report.md, numbers.json and {len(FIGURES)} figures to {out}/ "
                  f"in {time.perf_counter() - t0:.1f} s")
    return 0


# --------------------------------------------------------------------------- formatting


def fmt(v: Any, digits: int = 3, sign: bool = False) -> str:
    """A number as the report prints it; None (NaN in the study) as a dash."""
    if v is None:
        return "–"
    if isinstance(v, int) and not isinstance(v, bool):
        return f"{v:+d}" if sign else str(v)
    v = round(v, digits) + 0.0  # no "-0.0"
    return f"{v:+.{digits}f}" if sign else f"{v:.{digits}f}"


def g(v: float) -> str:
    """A configured or quoted value in its shortest form (10000, 113.2, 0.5)."""
    return f"{v:g}"


CLAIM_TEXT = {
    # paper's claim, our figure: templates over the claim's own numbers (p = paper, o = ours, c = circuits)
    "ins": ("(a) INS errors ×{p[ins_error_factor]:g}: σ_cal ×{p[ins_sigma_factor_optimal]:g} with the optimal "
            "filter, ×{p[ins_sigma_factor_nominal_gains]:g} with the nominal gains",
            "×{o[optimal_1.5]:.2f} optimal, ×{o[fixed_1.5]:.2f} nominal gains at {c[0]:g} circ. "
            "(×{o[optimal_2]:.2f}, ×{o[fixed_2]:.2f} at {c[1]:g})"),
    "range": ("(b) range noise should be within {p[range_sigma_limit_m]:g} m (where the range sweep bends)",
              "σ_cal {o[rise_pct]:g} % above its best at {o[knee_m]:.1f} m; steepest near {o[steepest_m]:.1f} m"),
    "altitude": ("(d) altitude does not matter below {p[altitude_limit_m]:g} m",
                 "+{o[rise_pct]:.1f} % at {p[altitude_limit_m]:g} m against {o[nominal_m]:g} m; "
                 "+{o[rise_max_pct]:.1f} % at {o[max_m]:g} m"),
    "angle": ("(c) angle noise ÷{p[angle_noise_divisor]:g} reduces σ_cal by only about "
              "{p[angle_noise_reduction_pct]:g} %",
              "−{o[reduction_1.5]:.1f} % at {c[0]:g} circ., −{o[reduction_2]:.1f} % at {c[1]:g}"),
    "bias": ("(c) an unmodelled azimuth bias gives a calibration bias of about {p[azimuth_bias_ratio]:g} × the bias",
             "{o[mean_ratio]:.2f} × (mean over the second circuit; {o[min_ratio]:.2f} to {o[max_ratio]:.2f} "
             "along it); Monte Carlo {o[mc_mean_ratio]:.2f} ×"),
    "bias_state": ("(c) including the azimuth bias in the filter does not improve the calibration error "
                   "significantly (read: by more than {p[agrees_pct]:g} %)",
                   "a 21st state (random constant, σ = one resolver σ, in the truth too): true σ_cal "
                   "{o[estimated_2]:.3f}° against {o[ignored_2]:.3f}° unmodelled at 2 circ. "
                   "({o[change_2]:+.1f} %; {o[change_1.5]:+.1f} % at 1.5); the bias's own part "
                   "{o[part_estimated]:.2f} × the bias against {o[part_ignored]:.2f} ×"),
    "outage": ("(e) a quarter-circle outage makes σ_cal {p[outage_factor_low]:g}–{p[outage_factor_high]:g} × "
               "larger; accuracy is quickly regained",
               "×{o[worst_factor]:.2f} at worst during the blank; back within {o[recovered_pct]:g} % after "
               "{o[recovery_updates]} updates ({o[recovery_s]:g} s after measurements resume)"),
    "shape": ("(b) triangular range noise: negligible effect (the filter assumes Gaussian)",
              "Monte-Carlo σ {o[diff_1.5]:+.1f} % at {c[0]:g} circ., {o[diff_2]:+.1f} % at {c[1]:g} "
              "({o[runs]} runs each; sampling band ±{o[tol_pct]:.1f} %)"),
    "transition": ("(f) a constant transition matrix (no aircraft velocity) is a satisfactory approximation",
                   "true σ_cal ×{o[factor_1.5]:.2f} at {c[0]:g} circ., ×{o[factor_2]:.2f} at {c[1]:g}"),
    "pattern": ("(d) patterns other than a circle do not give better accuracy",
                "ellipse (axis ratio {o[ratio]:g}): σ_cal ×{o[factor_1.5]:.2f} at {c[0]:g} circ., "
                "×{o[factor_2]:.2f} at {c[1]:g}"),
    "linearisation": ("(f) a systematic position error of more than {p[linearisation_offset_m]:g} m could "
                      "produce significant effects on the calibration error",
                      "our EKF (first fix in closed form, relinearised at its estimate), every run's INS "
                      "position moved {o[offset_m]:g} m north and east: RMS change of the calibration error "
                      "{o[rms_50]:.4f}°, {o[rms_largest]:.4f}° at {o[largest_m]:g} m, against σ_cal "
                      "{o[sigma_2]:.3f}° at {c[1]:g} circ. ({o[runs]} paired nonlinear runs; significant: "
                      "above {o[significant_pct]:g} % of σ_cal)"),
    "overall": ("(conclusion) overall calibration accuracy about {p[overall_accuracy_deg]:g}°",
                "{o[rms_second_circuit]:.3f}° RMS over the second circuit; {o[sigma_2]:.3f}° at {c[1]:g} circuits"),
}


def claim_row(c: dict[str, Any]) -> list[str]:
    paper_t, ours_t = CLAIM_TEXT[c["id"]]
    ctx = {"p": c["paper"], "o": c["ours"], "c": c["circuits"]}
    return [paper_t.format(**ctx), ours_t.format(**ctx), f"**{c['verdict']}**"]


def claims_table(claims: list[dict[str, Any]]) -> str:
    return report.markdown_table(["paper's claim", "ours", "verdict"], [claim_row(c) for c in claims])


def format_claims(claims: list[dict[str, Any]]) -> str:
    """The verdicts, one line each, for the terminal."""
    return "\n".join(f"{c['verdict']:>8}  {c['title']}" for c in claims)


# --------------------------------------------------------------------------- the report


def render(n: dict[str, Any]) -> str:
    """report.md from numbers.json's content."""
    parts = [
        _intro(n), "## The claims of §6 against ours\n", claims_table(n["claims"]), _glance(n), _rules(n),
        _accuracy(n), _sensitivity(n), _differences(n), _reduced(n), _undone(n),
    ]  # fmt: skip
    return "\n\n".join(p.strip("\n") for p in parts) + "\n"


def _intro(n: dict[str, Any]) -> str:
    s, m = n["scenario"], n["meta"]
    return f"""# Reproducing Smestad, "VOR—calibration by an airborne integrated navigation system"

This report recomputes the simulation results of the paper (§6: Figs. 6–9 and the claims of the
sensitivity analysis) with vorcal's own error model, covariance analysis and Monte Carlo. Every
number below was computed by the run that wrote this file ({m['mode']} mode: {m['mc_runs']}
linear and {m['nonlinear_runs']} nonlinear Monte-Carlo runs, seed {m['seed']}); all of them are in
[numbers.json](numbers.json) beside it. **Regenerate with `vorcal paper`** (`vorcal paper --quick`
is the coarse version CI runs).

The nominal sortie is the paper's §5.4: a clockwise circle of {g(s['radius_m'])} m radius,
{g(s['altitude_m'])} m above the station, at {g(s['speed_mps'])} m/s, a range and angle measurement
every {g(s['interval_s'])} s, {g(s['circuits'])} circuits, station at {g(s['lat_deg'])}° N.

How to read the numbers:

- σ_cal is the standard deviation of the calibration error, the cross-range position error over the
  horizontal range. **True** σ is the covariance of the filter's actual error against the truth model
  (the full error model with Coriolis terms, by the augmented-state method); **claimed** is the filter's
  own P. The claims use the true σ.
- Sensitivities are taken after the update at {g(s['sensitivity_circuits'])} circuits, as in the paper's
  Fig. 9. The overall accuracy is the RMS over the second circuit, the circuit on which the paper's
  procedure (§3, steps 5–6) records the error profile."""


def _glance(n: dict[str, Any]) -> str:
    """The differences in one paragraph, from the verdicts and the heading study."""
    differ = [c["title"] for c in n["claims"] if c["verdict"] != "agrees"]
    if not differ:
        return "All claims agree."
    text = f"Not in agreement: {', '.join(differ)}. "
    r, p = n.get("regime"), n["paper"]
    if r:
        v = r["verdicts"]
        title = {c["id"]: c["title"] for c in n["claims"]}
        fixed = [title[k] for k in v if v[k] == "agrees" and k in title and title[k] in differ]
        still = [title[k] for k in v if v[k] != "agrees" and k in title and title[k] in differ]
        text += ("Our σ_cal is limited by the initial heading error, which the measurements cannot see (a "
                 "rotation about the station leaves range and platform-referenced azimuth unchanged). With an "
                 f"initial heading of {fmt(r['heading_mrad'], 2)} mrad instead of Table 3's "
                 f"{g(n['scenario']['heading_sigma_mrad'])} mrad, the second-circuit RMS is "
                 f"{fmt(r['rms_second_circuit_deg'])}° and dividing the angle noise by {g(p['angle_noise_divisor'])} "
                 f"gains {fmt(r['angle']['reduction_pct_1.5'], 1)} % (paper: {g(p['angle_noise_reduction_pct'])} %). "
                 f"In that regime these agree: {', '.join(fixed) or 'none'}; these still do not: "
                 f"{', '.join(still) or 'none'} ([details](#where-we-differ-and-why-the-heading)).")
    return text


def _rules(n: dict[str, Any]) -> str:
    r = n["rules"]
    return f"""Verdicts: **agrees** when our figure is within {g(100 * r['ratio_agrees'])} % of the paper's
(or inside its range); **partly** within a factor {g(1 + r['ratio_partly'])}; **differs** otherwise.
Qualitative claims: "does not matter" is less than {g(r['altitude_agrees_pct'])} % worse at the paper's
limit ({g(r['altitude_partly_pct'])} % for partly); "negligible" is within {g(r['shape_agrees_pct'])} % or
{g(r['shape_sampling_sigmas'])} sampling standard deviations of the Monte Carlo, whichever is wider;
"satisfactory" is within {g(100 * r['transition_agrees'])} % ({g(100 * r['transition_partly'])} % for
partly); "quickly regained" is back within {g(100 * r['recovered_within'])} % of the undisturbed sortie
in no more bearing than the outage lasted. The bend of Fig. 9a is where σ_cal has risen
{g(100 * r['range_knee_rise'])} % above its value with the best range-finder swept."""


def _summary_table(rows: list[dict[str, Any]]) -> str:
    filters = list(dict.fromkeys(r["filter"] for r in rows))
    circuits = list(dict.fromkeys(r["circuits"] for r in rows))
    header = ["filter"] + [f"{g(c)} circ.: before / after update (claimed after)" for c in circuits]
    body = []
    for f in filters:
        cells = [f"{fmt(r['true_prior_deg'])} / {fmt(r['true_post_deg'])} ({fmt(r['claimed_post_deg'])})"
                 for r in rows if r["filter"] == f]
        body.append([f"{f}-state"] + cells)
    return report.markdown_table(header, body)


def _mc_table(rows: list[dict[str, Any]]) -> str:
    filters = list(dict.fromkeys(r["filter"] for r in rows))
    circuits = list(dict.fromkeys(r["circuits"] for r in rows))
    header = ["filter"] + [f"{g(c)} circ.: MC / covariance" for c in circuits]
    header += ["NEES inside 99 % (position / all states)", "gated components", "diverged runs"]
    body = []
    for f in filters:
        mine = [r for r in rows if r["filter"] == f]
        cells = [f"{fmt(r['mc_std_post_deg'])} / {fmt(r['cov_true_post_deg'])}" for r in mine]
        first = mine[0]
        body.append([f"{f}-state"] + cells + [f"{fmt(first['nees_pos_inside'], 2)} / "
                                               f"{fmt(first['nees_full_inside'], 2)}",
                                               str(first["gated"]), str(first["diverged"])])
    return report.markdown_table(header, body)


def _accuracy(n: dict[str, Any]) -> str:
    nom, mc = n["nominal"], n["montecarlo"]
    return f"""## Expected calibration accuracy (§6.1, Figs. 6–8)

![Fig. 6](figures/{FIGURES['fig6']})

**Fig. 6** (ours): position error σ north and east of the 20-state filter (true), with the bearing of
the aircraft from the station. The first update takes the {g(n['scenario']['position_sigma_m'])} m initial
uncertainty to {fmt(nom['first_along_m'], 1)} m along the line of sight (the range-finder) and
{fmt(nom['first_cross_m'], 1)} m across it, about what the azimuth can give with the initial heading error
(range × √(σ_az² + σ_ε_Z²) = {fmt(nom['first_cross_from_azimuth_m'], 1)} m); the cross-range part then comes
down as the geometry turns, as the paper's Fig. 2 explains.

![Fig. 7](figures/{FIGURES['fig7']})

**Fig. 7** (ours): σ_cal by covariance analysis at each update, before (×) and after (o) it, against
the aircraft's position on the circle, for the 20-, 12- and 10-state filters; the lines are what each
filter claims. σ_cal (degrees), true (claimed after the update in brackets):

{_summary_table(nom['summary'])}

The overall figure: **{fmt(nom['rms_second_circuit_deg'])}°** RMS over the second circuit,
{fmt(nom['sigma_2_deg'])}° at the end of it (the paper: about {g(n['paper']['overall_accuracy_deg'])}°;
see [where we differ](#where-we-differ-and-why-the-heading)).

![Fig. 8](figures/{FIGURES['fig8']})

**Fig. 8** (ours): Monte-Carlo σ of the calibration error (linear truth drawn from the error model, the
filters' stored gains applied to it, as the paper's DARE runs; {mc['runs']} runs) against the covariance σ.
σ_cal after the update (degrees), Monte Carlo / covariance:

{_mc_table(mc['linear'])}

With the nonlinear truth (a mechanised INS flown through the simulator, the live EKF on its readings,
{mc['nonlinear_runs']} runs), 20-state filter:

{_mc_table(mc['nonlinear'])}

{_consistency(mc['consistency'], nom)}"""


def _consistency(cons: dict[str, dict[str, Any]], nom: dict[str, Any]) -> str:
    """What the NEES columns mean for these run counts, from the numbers."""
    parts: list[str] = []
    outside: dict[str, list[str]] = {"pos": [], "full": []}
    labels = {"nonlinear_20": "20-state, nonlinear truth", "matched_20": "20-state, truth with the filter's own model"}
    for name, c in cons.items():
        label = labels.get(name, f"{name}-state")
        pos, full = _side(c, "pos"), _side(c, "full")
        for which, side in (("pos", pos), ("full", full)):
            if name in ("20", "12", "10") and side != "inside":
                outside[which].append(label)
        text = (f"{label}: run-average position NEES {fmt(c['nees_pos'], 2)} ({pos} the 99 % band "
                f"{fmt(c['nees_pos_lo'], 2)}–{fmt(c['nees_pos_hi'], 2)} for {c['runs']} runs), all states "
                f"{fmt(c['nees_full'], 1)} ({full} {fmt(c['nees_full_lo'], 1)}–{fmt(c['nees_full_hi'], 1)} for "
                f"{c['dof_full']} degrees of freedom)")
        if c["diverged"]:
            runs = "run" if c["diverged"] == 1 else "runs"
            text += (f"; {c['diverged']} {runs} left the filter's covariance, σ at 2 circuits without them "
                     f"{fmt(c['kept_2'])}° (with them {fmt(c['all_2'])}°)")
        parts.append(f"- {text}.")
    return ("Consistency (the filter's own P against its actual errors; a diverged run has a position NEES "
            "beyond the chi-square 1 − 10⁻⁶ point after some update):\n\n" + "\n".join(parts) + "\n\n"
            f"The 20-state filter's claimed σ_cal is {fmt(nom['claimed_vs_true_pct'], 1, True)} % off its true σ on "
            "average over the updates: its model is the paper's A11, without the Coriolis terms the truth has "
            f"(against a truth with the filter's own model: {fmt(nom['claimed_vs_true_matched_pct'], 1, True)} %). "
            + _resolves(cons, outside))


def _side(c: dict[str, Any], which: str) -> str:
    v, lo, hi = c[f"nees_{which}"], c[f"nees_{which}_lo"], c[f"nees_{which}_hi"]
    return "above" if v > hi else "below" if v < lo else "inside"


def _resolves(cons: dict[str, dict[str, Any]], outside: dict[str, list[str]]) -> str:
    runs = cons["20"]["runs"]
    text = (f"With {runs} runs the position NEES band {'does' if outside['pos'] else 'does not'} resolve it "
            f"(outside: {', '.join(outside['pos']) or 'none'}); the all-state NEES is outside its band for "
            f"{', '.join(outside['full']) or 'none'}.")
    m = cons.get("matched_20")
    if m:
        ok = _side(m, "pos") == _side(m, "full") == "inside"
        text += (f" Against the matched truth the 20-state filter's position NEES is {_side(m, 'pos')} its band and "
                 f"its all-state NEES {_side(m, 'full')} it"
                 + (", so the model mismatch is what the bands show." if ok else
                    ", so the model mismatch does not explain all of it."))
    return text


def _sweep_table(sw: dict[str, list[float]], label: str) -> str:
    rows = [[g(x), fmt(a), fmt(b)] for x, a, b in zip(sw["x"], sw["prior"], sw["post"], strict=True)]
    return report.markdown_table([label, "σ_cal before update (°)", "after (°)"], rows)


def _ins_comment(n: dict[str, Any]) -> str:
    v = next(c["verdict"] for c in n["claims"] if c["id"] == "ins")
    a, t = n["ins"]["aligned"], n["ins"]["table3"]
    verb = "agree with" if v == "agrees" else "are compared with"
    text = f"With alignment scaling our factors {verb} the paper's ({v}). "
    if t["optimal_factor_1.5"] < a["optimal_factor_1.5"]:
        text += ("Keeping Table 3's tilt and heading, the worse instruments alone cost "
                 f"×{fmt(t['optimal_factor_1.5'], 2)} "
                 "with optimal gains: most of the factor comes from the heading the worse INS aligns to.")
    return text


def _shape_comment(n: dict[str, Any]) -> str:
    v = next(c["verdict"] for c in n["claims"] if c["id"] == "shape")
    return f"The difference {'is within' if v == 'agrees' else 'exceeds'} the sampling noise"


def _sensitivity(n: dict[str, Any]) -> str:
    ins, al, sw = n["ins"], n["ins"]["alignment"], n["sweeps"]
    knee, ang, b, o = n["range_knee"], n["angle"], n["bias"], n["outage"]
    sh, tr, pat = n["montecarlo"]["range_shape"], n["transition"], n["pattern"]
    ins_rows = []
    for key, label in (("aligned", "tilt and heading scale with the INS (alignment)"),
                       ("table3", "tilt and heading kept at Table 3")):
        x = ins[key]
        ins_rows.append([label, f"×{fmt(x['optimal_factor_1.5'], 2)} / ×{fmt(x['fixed_factor_1.5'], 2)}",
                         f"×{fmt(x['optimal_factor_2'], 2)} / ×{fmt(x['fixed_factor_2'], 2)}"])
    ins_table = report.markdown_table(["INS errors ×" + g(n["paper"]["ins_error_factor"]),
                                       "1.5 circ.: optimal / nominal gains", "2 circ.: optimal / nominal gains"],
                                      ins_rows)
    tr_rows = [["time-varying (nominal)", fmt(tr["time_varying"]["post_1.5"]), fmt(tr["time_varying"]["post_2"])],
               ["constant, built at zero velocity", fmt(tr["constant"]["post_1.5"]), fmt(tr["constant"]["post_2"])],
               ["time-varying, velocity terms removed", fmt(tr["no_velocity"]["post_1.5"]),
                fmt(tr["no_velocity"]["post_2"])],
               ["time-varying, specific-force terms removed", fmt(tr["no_specific_force"]["post_1.5"]),
                fmt(tr["no_specific_force"]["post_2"])],
               ["held constant over each measurement interval", fmt(tr["held_per_interval"]["post_1.5"]),
                fmt(tr["held_per_interval"]["post_2"])]]
    tr_table = report.markdown_table(["filter's transition matrices", "true σ_cal 1.5 circ. (°)", "2 circ. (°)"],
                                     tr_rows)
    return f"""## Sensitivity (§6.2, Fig. 9)

![Fig. 9](figures/{FIGURES['fig9']})

**Fig. 9** (ours): true σ_cal of the optimal filter after {g(n['scenario']['sensitivity_circuits'])} circuits,
before (×) and after (o) the update, against (a) the range noise σ, (b) the speed, (c) the radius and
(d) the time between measurements; the dotted line marks the nominal value. As everywhere in this report,
"at 1.5 circuits" is the last update at or before it. With another speed or interval that update falls at
another point of the circle (here between {fmt(_span(n)[0], 2)} and {fmt(_span(n)[1], 2)} circuits), and σ_cal
changes quickly with bearing there (Fig. 7), so the curves are not smooth; numbers.json has where each point
was taken.

### (a) INS

Alignment with the Table 1 instruments gives a tilt of about accelerometer bias / g =
{fmt(al['tilt_from_accel_mrad'])} mrad and a heading of about east gyro drift / (Earth rate · cos L) =
{fmt(al['heading_from_gyro_mrad'])} mrad, close to Table 3's {g(al['tilt_table3_mrad'])} and
{g(al['heading_table3_mrad'])} mrad. So an INS with errors ×{g(n['paper']['ins_error_factor'])} also aligns
×{g(n['paper']['ins_error_factor'])} worse: `ins.grade` multiplies the instrument sigmas of Table 1, and
`ins.alignment_scales_with_grade` (on by default) multiplies Table 3's tilt and heading by the same grade.
σ_cal relative to the nominal INS, with the optimal filter for the worse INS and with the nominal filter's
gains (the paper's "modelling error"):

{ins_table}

{_ins_comment(n)}

### (b) The laser range-finder

Fig. 9a: σ_cal changes little below about {fmt(knee['knee_m'], 1)} m of range noise, rises fastest near
{fmt(knee['steepest_m'], 1)} m ({fmt(knee['steepest_slope_deg_per_m'], 4)}° per m) and then flattens towards
the heading-limited level (+{fmt(knee['rise_at_max_pct'], 1)} % at the largest noise swept against the best).
At the paper's {g(n['paper']['range_sigma_limit_m'])} m it is {fmt(knee['rise_at_limit_pct'], 1)} % above the
best.

{_sweep_table(sw['range'], 'range noise σ (m)')}

Triangular against Gaussian range noise of the same σ (linear-truth Monte Carlo, {sh['runs']} runs each,
same seed): σ_cal {fmt(sh['triangular_1.5'])}° / {fmt(sh['gaussian_1.5'])}° at 1.5 circuits and
{fmt(sh['triangular_2'])}° / {fmt(sh['gaussian_2'])}° at 2 circuits. {_shape_comment(n)}
(about ±{fmt(sh['sampling_pct'], 1)} % for one standard deviation of the ratio). As expected: the filter's gains are
fixed and its error is linear in the noise, so its variance depends on the noise variance only, whatever
the shape. The shape could matter only through the innovation gate, and the triangle has lighter tails.

### (c) Angle measurements

Dividing both resolver noises by {g(n['paper']['angle_noise_divisor'])} reduces σ_cal by
{fmt(ang['reduction_pct_1.5'], 1)} % at 1.5 circuits and {fmt(ang['reduction_pct_2'], 1)} % at 2 (paper: about
{g(n['paper']['angle_noise_reduction_pct'])} %). The angles inform the cross-range position only together
with the heading (azimuth measures cross-range position minus heading error), and our heading is poor; see
[where we differ](#where-we-differ-and-why-the-heading).

An unmodelled azimuth bias of {fmt(b['bias_mrad'], 2)} mrad (one resolver σ), propagated through the
20-state filter's stored gains (exact for the linear fixed-gain filter), gives a calibration bias of
{fmt(b['mean_ratio'], 2)} × the bias on average over the second circuit; along the circuit it runs from
{fmt(b['min_ratio'], 2)} to {fmt(b['max_ratio'], 2)} ×: {fmt(b['ratio_1'], 2)} × after one circuit{_mostly(b)},
and {fmt(b['ratio_2'], 2)} × after two (the mean heading error is then {fmt(b['heading_error_ratio_2'], 2)} × the
bias).
The Monte-Carlo mean over {b['mc_runs']} runs with the bias set in the simulated resolver gives
{fmt(b['mc_mean_ratio'], 2)} ± {fmt(b['mc_mean_ratio_se'], 2)} × ({'' if b['mc_consistent'] else 'not '}consistent
with the propagation at three standard errors).
A bias is invisible to covariance analysis, so this is the only way to see it.

### (d) Manoeuvres

Fig. 9b and 9c: σ_cal against speed and radius.

{_sweep_table(sw['speed'], 'speed (m/s)')}

{_sweep_table(sw['radius'], 'radius (m)')}

Altitude (not plotted in the paper):

{_sweep_table(sw['altitude'], 'altitude above the station (m)')}

An ellipse about the station (semi-axes radius and radius × {g(pat['ratio'])}) instead of the circle: true
σ_cal {fmt(pat['ellipse_1.5'])}° at 1.5 circuits and {fmt(pat['ellipse_2'])}° at 2, against
{fmt(pat['circle_1.5'])}° and {fmt(pat['circle_2'])}° for the circle.

### (e) Frequency of the measurements

{_sweep_table(sw['interval'], 'time between measurements (s)')}

![outage](figures/{FIGURES['outage']})

Measurements lost from {g(o['from_deg'])}° to {g(o['to_deg'])}° of bearing on the second circuit
({o['blank_updates']} updates): σ_cal grows to ×{fmt(o['worst_factor'], 2)} the undisturbed sortie's at worst
(at t = {g(o['worst_t_s'])} s{_LOST if o['worst_at_lost_update'] else ''};
×{fmt(o['before_update_factor'], 2)} comparing only the values just before scheduled updates). After the first
update back it is ×{fmt(o['post_factor_first'], 2)}, and within {g(100 * n['rules']['recovered_within'])} % after
{o['recovery_updates']} updates ({g(o['recovery_s'])} s, {fmt(o['recovery_deg'], 1)}° of bearing after the
measurements resume). {_outage_comment(n)}

### (f) Linearisation and discretisation

{tr_table}

The constant matrix costs ×{fmt(tr['factor_1.5'], 2)} at 1.5 circuits. The rows above locate the cost: without the
velocity terms the time-varying filter's σ_cal is ×{fmt(_rel(tr, 'no_velocity'), 2)} the nominal, without the
specific-force terms ×{fmt(_rel(tr, 'no_specific_force'), 2)}.
In a turn the specific force ({fmt(tr['specific_force_mps2'], 2)} m/s² here) rotates with the bearing; it
couples heading error into velocity error (a_E·ε_Z and a_N·ε_Z in the paper's A11), and a matrix built for an
aircraft at rest leaves it out. "No velocity" is harmless, "no acceleration" is not. The paper does not say
what its constant matrix did with the acceleration terms; a constant matrix cannot keep them, since they turn
with the bearing. A sequence of matrices each held over one measurement interval (the paper's
"sequence of slightly different transition matrices") costs
×{fmt(_rel(tr, 'held_per_interval'), 2)}. In the 0.1° regime the constant
matrix is no better, so the heading does not explain this difference; we have no run that reproduces the
paper's finding here."""


def _mostly(b: dict[str, Any]) -> str:
    return ", when most of the bias still shows as a cross-range position error" if b["ratio_1"] > 0.5 else ""


_LOST = ", just after an update the undisturbed sortie had and this one lost"


def _outage_comment(n: dict[str, Any]) -> str:
    r = n.get("regime")
    if not r:
        return ""
    ours, good = n["outage"]["worst_factor"], r["outage"]["worst_factor"]
    if good > ours:
        return (f"With the heading of the 0.1° regime below, the same outage costs ×{fmt(good, 2)}: the outage cannot "
                "make the heading-limited part of σ_cal worse, so a poor heading hides it.")
    return f"With the heading of the 0.1° regime below it costs ×{fmt(good, 2)}, so the heading does not explain this."


def _span(n: dict[str, Any]) -> tuple[float, float]:
    """Earliest and latest circuit count at which the Fig. 9 points were taken."""
    at = [c for key, _, _ in FIG9 for c in n["sweeps"][key]["circuits_at"]]
    return min(at), max(at)


def _rel(tr: dict[str, Any], variant: str) -> float:
    """A transition variant's true sigma at 1.5 circuits over the time-varying filter's."""
    return tr[variant]["post_1.5"] / tr["time_varying"]["post_1.5"]


def _budget_table(b: dict[str, Any]) -> str:
    rows = [[r["source"], fmt(r["sigma_1.5"]), fmt(r["sigma_2"]), fmt(r["share_pct_2"], 1)] for r in b["rows"]]
    rows.append(["total", fmt(b["total_1.5"]), fmt(b["total_2"]), ""])
    return report.markdown_table(["source", "σ_cal 1.5 circ. (°)", "2 circ. (°)", "share of variance at 2 circ. (%)"],
                                 rows)


def _regime_table(n: dict[str, Any]) -> str:
    r = n.get("regime")
    if not r:
        return "(No initial heading reaches the paper's figure in this scenario.)"
    p = n["paper"]
    rows = [
        ["σ_cal RMS over the second circuit (°)", fmt(n["nominal"]["rms_second_circuit_deg"]),
         fmt(r["rms_second_circuit_deg"]), g(p["overall_accuracy_deg"])],
        [f"angle noise ÷{g(p['angle_noise_divisor'])}: reduction at 1.5 circ. (%)",
         fmt(n["angle"]["reduction_pct_1.5"], 1),
         fmt(r["angle"]["reduction_pct_1.5"], 1), g(p["angle_noise_reduction_pct"])],
        ["quarter-circle outage: worst factor", fmt(n["outage"]["worst_factor"], 2),
         fmt(r["outage"]["worst_factor"], 2),
         f"{g(p['outage_factor_low'])}–{g(p['outage_factor_high'])}"],
        [f"INS ×{g(p['ins_error_factor'])}, optimal gains", fmt(n["ins"]["aligned"]["optimal_factor_1.5"], 2),
         fmt(r["ins"]["aligned"]["optimal_factor_1.5"], 2), g(p["ins_sigma_factor_optimal"])],
        [f"INS ×{g(p['ins_error_factor'])}, nominal gains", fmt(n["ins"]["aligned"]["fixed_factor_1.5"], 2),
         fmt(r["ins"]["aligned"]["fixed_factor_1.5"], 2), g(p["ins_sigma_factor_nominal_gains"])],
        ["constant transition matrix: factor at 1.5 circ.", fmt(n["transition"]["factor_1.5"], 2),
         fmt(r["transition"]["factor_1.5"], 2), "“satisfactory”"],
        ["azimuth bias: calibration bias / bias", fmt(n["bias"]["mean_ratio"], 2), fmt(r["bias"]["mean_ratio"], 2),
         g(p["azimuth_bias_ratio"])],
    ]  # fmt: skip
    ids = ("overall", "angle", "outage", "ins", "ins", "transition", "bias")
    verdict = {c["id"]: c["verdict"] for c in n["claims"]}
    for row, cid in zip(rows, ids, strict=True):
        row.append(f"{verdict[cid]} → {r['verdicts'][cid]}")
    return report.markdown_table(
        ["", f"Table 3 heading ({g(n['scenario']['heading_sigma_mrad'])} mrad)",
         f"heading {fmt(r['heading_mrad'], 2)} mrad", "paper", "verdict"], rows)


def _verdicts(r: dict[str, Any] | None) -> str:
    if not r:
        return "–"
    v = r["verdicts"]
    return f"overall accuracy {v['overall']}, angle noise {v['angle']}, INS {v['ins']}"


def _share(bud: dict[str, Any], source: str) -> float:
    return next(r["share_pct_2"] for r in bud["rows"] if r["source"] == source)


def _align_comment(n: dict[str, Any], h01: float | None) -> str:
    if h01 is None:
        return ""
    if n["ins"]["alignment"]["heading_from_gyro_mrad"] > h01:
        return ", so gyrocompass alignment with the paper's instruments cannot reach it"
    return ", so alignment with the paper's instruments could reach it"


def _differences(n: dict[str, Any]) -> str:
    s, rot, e0, bud = n["scenario"], n["counterfactual"]["rotation"], n["earth_rate_zero"], n["budget"]
    cf, nom = n["counterfactual"], n["nominal"]
    h01 = n.get("heading_for_accuracy_mrad")
    h01_text = (f"An initial heading σ of **{fmt(h01, 2)} mrad** ({fmt(np.degrees(h01 * 1e-3), 3)}°) would give "
                f"{g(n['paper']['overall_accuracy_deg'])}° RMS over the second circuit" if h01 is not None
                else "No initial heading reaches the paper's figure")
    return f"""## Where we differ, and why: the heading

Our σ_cal levels off near {fmt(nom['rms_second_circuit_deg'])}° over the second circuit, not the paper's
{g(n['paper']['overall_accuracy_deg'])}°. The limit is the heading: Table 3's ε_Z of
{g(s['heading_sigma_mrad'])} mrad is {fmt(s['heading_sigma_deg'], 3)}°, and after two circuits the filter still
has {fmt(nom['heading_sigma_post_2_mrad'], 2)} mrad.

**Why the measurements cannot fix it.** Rotate the whole navigation solution about the station by
{g(rot['angle_mrad'])} mrad, position and heading together: the linearised azimuth changes by at most
{fmt(rot['azimuth_change_rigid_mrad'], 4)} mrad over the orbit and the range by {fmt(rot['range_change_rigid_m'], 3)} m,
against {fmt(rot['azimuth_change_position_only_mrad'], 3)} mrad for the same rotation of the position alone. The
range cannot see a rotation about the station, and the resolvers measure the line of sight relative to the
platform, which has rotated with it. What the filter learns about this rotation comes only from the
dynamics: Earth rate couples a heading error into tilt (gyrocompassing), tilt into velocity through g,
and velocity into the position that the range-finder sees. That is slow, and limited by the east gyro drift,
which looks like a heading error to it (nw_E: {fmt(_share(bud, 'nw_E'), 1)} % of the variance at 2 circuits in
the budget below).

**The same sortie with the Earth's rotation switched off** (`earth.rate = 0`): σ_cal
{fmt(e0['post_1.5'])}° at 1.5 circuits and {fmt(e0['post_2'])}° at 2 ({fmt(e0['rms_second_circuit_deg'])}° RMS over
the second circuit), and the heading σ stays at {fmt(e0['heading_sigma_post_2_mrad'], 2)} mrad (nominal:
{fmt(nom['heading_sigma_post_2_mrad'], 2)} mrad). Without gyrocompassing σ_cal stays near the initial heading error
of {fmt(s['heading_sigma_deg'], 3)}°.

![heading](figures/{FIGURES['heading']})

**What heading would give the paper's accuracy.** {h01_text}; Table 3 has {g(s['heading_sigma_mrad'])} mrad,
and alignment with gyros of the paper's drift gives about {fmt(n['ins']['alignment']['heading_from_gyro_mrad'], 2)}
mrad{_align_comment(n, h01)}.

**Error budget** of the 20-state filter by source (each source alone through the same gains; the variances
add up to the total). The initial heading alone contributes {fmt(bud['initial_heading_2'])}° at 2 circuits
({fmt(bud['initial_heading_share_pct_2'], 1)} % of the variance), the other initial INS errors
{fmt(bud['initial_other_2'])}°; the two angle noises together {fmt(bud['angle_share_pct_2'], 1)} %, which is why
dividing them by {g(n['paper']['angle_noise_divisor'])} helps so little.

{_budget_table(bud)}

**The claims again with a good heading.** The table recomputes the claims that differ at the initial heading
that gives {g(n['paper']['overall_accuracy_deg'])}° (the "{g(n['paper']['overall_accuracy_deg'])}° regime"),
everything else nominal:

{_regime_table(n)}

**How the paper could have had a better heading: a hypothesis, as a run.** Our azimuth row of D, derived
from the geometry, is the paper's printed one: the position terms agree with sin Ψ/(R cos θ) and
−cos Ψ/(R cos θ) to {fmt(rot['printed_row_position_dev_pct'], 2)} % and the ε_Z term is −1
(largest deviation {rot['printed_row_heading_dev']:.1e}). Whether a rigid rotation then cancels depends on
ε_Z's sign convention in A as well, and the printed A11 is garbled, so the paper's own model cannot be
checked. If the two conventions disagreed (equivalently: flip the sign of ε_Z in the azimuth row, in truth
and filter alike), the resolvers would measure the heading directly. That model gives σ_cal
{fmt(cf['nominal']['post_1.5'])}° at 1.5 circuits and {fmt(cf['nominal']['post_2'])}° at 2; dividing the angle
noise by {g(n['paper']['angle_noise_divisor'])} then gains {fmt(cf['angle_reduction_pct_1.5'], 1)} %, and INS errors
×{g(n['paper']['ins_error_factor'])} cost ×{fmt(cf['ins_factor_1.5'], 2)} with optimal gains and
×{fmt(cf['ins_fixed_factor_1.5'], 2)} with the nominal ones. By the same rules, this model: {_verdicts(cf)};
the better initial heading of the table above: {_verdicts(n.get('regime'))}. This model is not physical; it
is a hint at how the paper's heading could have been observable, not an explanation."""


def _reduced(n: dict[str, Any]) -> str:
    rows = [[f"{r['filter']}-state", r["treatment"], f"{fmt(r['claimed_1.5'])} / {fmt(r['true_1.5'])}",
             f"{fmt(r['claimed_2'])} / {fmt(r['true_2'])}"] for r in n["nominal"]["reduced"]]
    full = next(r for r in n["nominal"]["summary"] if r["filter"] == "20" and r["circuits"] == 2.0)
    full15 = next(r for r in n["nominal"]["summary"] if r["filter"] == "20" and r["circuits"] == 1.5)
    rows.insert(0, ["20-state", "–", f"{fmt(full15['claimed_post_deg'])} / {fmt(full15['true_post_deg'])}",
                    f"{fmt(full['claimed_post_deg'])} / {fmt(full['true_post_deg'])}"])
    table = report.markdown_table(["filter", "dropped states", "1.5 circ. claimed / true (°)",
                                   "2 circ. claimed / true (°)"], rows)
    drop = n["drop_one"]
    treatments = list(drop)
    header = ["dropped state"]
    for t in treatments:
        header += [f"{t}: true 1.5 circ. (°)", f"{t}: 2 circ. (°)", f"{t}: cost at 2 circ. (%)"]
    drows = []
    for i, r in enumerate(drop[treatments[0]]):
        cells = [r["state"]]
        for t in treatments:
            x = drop[t][i]
            cost = 100 * (x["true_2"] / full["true_post_deg"] - 1)
            cells += [fmt(x["true_1.5"]), fmt(x["true_2"]), fmt(cost, 1, True)]
        drows.append(cells)
    return f"""## Reduced-order filters

§7 of the paper: "one could expect that a 10th- or 12th-order Kalman filter will produce sufficiently
accurate estimates".

The paper leaves this open. Our 12- and 10-state filters keep the seven INS errors and the instrument
errors that cost most when dropped (table below). Dropped states are either turned into added white noise
(`noise`) or carried in the covariance but never updated (`consider`, Schmidt). σ_cal after the update,
claimed by the filter / true:

{table}

![reduced](figures/{FIGURES['reduced']})

The cost of each state: the 20-state filter less one Markov state, true σ_cal against the full truth, and
the increase over the 20-state filter's true σ at 2 circuits ({fmt(full['true_post_deg'])}°):

{report.markdown_table(header, drows)}

{_drop_comment(drop, full['true_post_deg'], n.get('drop_one_matched', {}))}"""


def _drop_comment(drop: dict[str, list[dict[str, Any]]], full: float, matched: dict[str, list[dict[str, Any]]]) -> str:
    """Name the states that cost most, and explain a negative cost if there is one."""
    parts = []
    for t, rows in drop.items():
        top = sorted(rows, key=lambda r: -r["true_2"])[:3]
        parts.append(f"With `{t}`, the states that cost most are " +
                     ", ".join(f"{r['state']} ({fmt(100 * (r['true_2'] / full - 1), 1, True)} %)" for r in top) + ".")
    rerun = [r for rows in matched.values() for r in rows if r["cost_pct"] is not None]
    if rerun:
        ok = all(r["cost_pct"] >= -0.05 for r in rerun)
        parts.append("Negative costs: the 20-state filter uses the paper's A11 (no Coriolis terms) and the truth has "
                     "them, so it is not optimal against the truth. Rerun with the truth model set to the filter's, "
                     "the same states cost " + "; ".join(
                         f"`{t}`: " + ", ".join(f"{r['state']} {fmt(r['cost_pct'], 2, True)} %" for r in rows)
                         for t, rows in matched.items() if rows)
                     + (", none negative." if ok else "; some remain negative, which this does not explain."))
    return " ".join(parts)


def _undone(n: dict[str, Any]) -> str:
    items = []
    if n.get("bias", {}).get("state") is None:  # when it runs, its claim is in the table above
        items.append('"The inclusion of the bias in the Kalman filter did not improve the calibration error '
                     'significantly"\n  (§6.2 c): the filter has no azimuth-bias state, so this is not run.')
    items += ["""Laser returns from objects near the station and outlier tests (§6.2 b) are not in this report; the
  simulator can inject outliers (`faults.outlier_fraction`). The systematic position error of §6.2 f is
  run on our filter, not on the paper's: ours linearises about its own estimate, so what the paper's
  linearisation about the INS position did with a 50 m error is not reproduced.""",
              "The paper's figures are reproduced in content, not in their exact layout or scales."]
    return "## Not reproduced\n\n" + "\n".join(f"- {t}" for t in items)


# --------------------------------------------------------------------------- figures


def write_figures(n: dict[str, Any], arrays: dict[str, Any], out: Path) -> None:
    folder = out / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    plotworker.draw(plot_fig6, arrays["nominal"], path=folder / FIGURES["fig6"])
    plotworker.draw(plot_fig7, arrays["nominal"], path=folder / FIGURES["fig7"])
    from .montecarlo import plot_inputs, plot_montecarlo

    plotworker.draw(plot_montecarlo, plot_inputs(arrays["montecarlo"]["linear"]), path=folder / FIGURES["fig8"])
    plotworker.draw(plot_fig9, n, path=folder / FIGURES["fig9"])
    heading = {k: arrays[k] for k in ("nominal", "earth_rate_zero", "regime") if k in arrays}
    plotworker.draw(plot_heading, n, heading, path=folder / FIGURES["heading"])
    plotworker.draw(plot_outage, arrays["outage"], path=folder / FIGURES["outage"])
    plotworker.draw(plot_reduced, n, path=folder / FIGURES["reduced"])


def plot_fig6(a: dict[str, Any], path: Path) -> None:
    """Position error sigma north and east (true, 20-state) over the sortie, bearing on a
    second axis (the paper associates the time axis with the aircraft's position)."""
    f = a["filters"]["20"]
    fig, ax = report.subplots(figsize=(9, 4.5))
    ax.semilogy(a["t"], f["sigma_n"], label="σ north (true)")
    ax.semilogy(a["t"], f["sigma_e"], label="σ east (true)")
    ax.set(xlabel="time (s)", ylabel="position error σ (m)", title="Fig. 6: position errors north and east, 20-state")
    ax.grid(True, which="both", alpha=0.3)
    report.plain_log_labels(ax.yaxis)
    ax2 = ax.twinx()
    bearing = np.asarray(a["bearing_deg"], float).copy()
    bearing[1:][np.abs(np.diff(bearing)) > 180] = np.nan  # no line across the 360 -> 0 wrap
    ax2.plot(a["t"], bearing, color="0.6", lw=0.8, label="bearing from station")
    ax2.set(ylabel="bearing of the aircraft from the station (deg)", ylim=(0, 360), yticks=range(0, 361, 90))
    lines = ax.get_lines() + ax2.get_lines()
    ax.legend(lines, [line.get_label() for line in lines], fontsize=8, loc="upper right")
    fig.tight_layout()
    report.save_png(fig, path)


def plot_fig7(a: dict[str, Any], path: Path) -> None:
    """Calibration sigma by covariance at each update, before and after it, by the aircraft's
    position on the circle, one panel per filter."""
    from .montecarlo import compass_ticks

    m = np.asarray(a["measured"], bool)
    x = np.asarray(a["swept_deg"])
    filters = a["filters"]
    fig, axes = report.subplots(len(filters), 1, figsize=(9, 3 * len(filters)), sharex=True)
    ticks, labels = compass_ticks(np.asarray(a["bearing_deg"]), x)
    for ax, (name, f) in zip(np.atleast_1d(axes), filters.items(), strict=True):
        tp, tq = np.asarray(f["true_prior"]), np.asarray(f["true_post"])
        ax.plot(x[m], tp[m], "x", color="C0", label="true, before update")
        ax.plot(x[m], tq[m], "o", mfc="none", color="C1", label="true, after update")
        ax.plot(x[m], np.asarray(f["claimed_prior"])[m], ":", color="C0", lw=1, label="claimed, before")
        ax.plot(x[m], np.asarray(f["claimed_post"])[m], ":", color="C1", lw=1, label="claimed, after")
        top = 1.3 * np.percentile(tp[m][2:], 95)  # the first priors (km-scale position sigma) are off the scale
        ax.set(ylabel="σ_cal (deg)", ylim=(0, top), title=f"{name}-state filter")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=4, loc="upper right")
    ax.set_xticks(ticks, labels)
    ax.set_xlabel("aircraft position from the station (two circuits)")
    fig.suptitle("Fig. 7: calibration error by covariance analysis")
    fig.tight_layout()
    report.save_png(fig, path)


FIG9 = (("range", "(a) range noise σ (m)", "range_sigma_m"), ("speed", "(b) speed (m/s)", "speed_mps"),
        ("radius", "(c) radius of the circle (m)", "radius_m"),
        ("interval", "(d) time between updates (s)", "interval_s"))


def plot_fig9(n: dict[str, Any], path: Path) -> None:
    """The four sensitivity panels at 1.5 circuits: x before, o after the update."""
    fig, axes = report.subplots(2, 2, figsize=(10, 7))
    for ax, (key, label, nominal) in zip(axes.flat, FIG9, strict=True):
        sw = n["sweeps"][key]
        ax.plot(sw["x"], sw["prior"], "x-", color="C0", lw=0.8, label="before update")
        ax.plot(sw["x"], sw["post"], "o-", mfc="none", color="C1", lw=0.8, label="after update")
        ax.axvline(n["scenario"][nominal], color="0.5", ls=":", lw=1)
        ax.set(xlabel=label, ylabel="σ_cal (deg)", ylim=(0, None))
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Fig. 9: sensitivity, optimal gains, σ_cal after {g(n['scenario']['sensitivity_circuits'])} circuits")
    fig.tight_layout()
    report.save_png(fig, path)


def plot_heading(n: dict[str, Any], arrays: dict[str, Any], path: Path) -> None:
    """(a) sigma_cal after updates over the sortie: nominal, Earth rate off, and the heading
    that gives 0.1 deg; (b) sigma_cal against the initial heading sigma."""
    fig, (a1, a2) = report.subplots(1, 2, figsize=(11, 4.2))
    nom = arrays["nominal"]
    m = np.asarray(nom["measured"], bool)
    t = np.asarray(nom["t"])
    target = n["paper"]["overall_accuracy_deg"]
    a1.plot(t[m], np.asarray(nom["filters"]["20"]["true_post"])[m], "o-", ms=3, label="nominal (Table 3 heading)")
    a1.plot(t[m], np.asarray(arrays["earth_rate_zero"]["post"])[m], "s-", ms=3, label="Earth rate off")
    if "regime" in arrays:
        a1.plot(t[m], np.asarray(arrays["regime"]["post"])[m], "^-", ms=3,
                label=f"initial heading {fmt(n['heading_for_accuracy_mrad'], 2)} mrad")
    a1.axhline(target, color="k", ls=":", lw=1, label="paper")
    a1.set(xlabel="time (s)", ylabel="true σ_cal after update (deg)", ylim=(0, None), title="(a) the heading limit")
    hs = n["heading_sweep"]
    a2.plot(hs["x"], hs["rms"], "o-", label="RMS over the second circuit")
    a2.plot(hs["x"], hs["post_2"], "x-", label="after the update at 2 circuits")
    a2.axhline(target, color="k", ls=":", lw=1, label="paper")
    a2.axvline(n["scenario"]["heading_sigma_mrad"], color="0.5", ls="--", lw=1, label="Table 3")
    a2.set(xlabel="initial heading σ (mrad)", ylabel="true σ_cal (deg)", ylim=(0, None),
           title="(b) σ_cal against the initial heading")
    for ax in (a1, a2):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    report.save_png(fig, path)


def plot_outage(a: dict[str, Any], path: Path) -> None:
    fig, ax = report.subplots(figsize=(9, 3.8))
    ax.axvspan(*a["blank_t"], color="0.85", label="no measurements")
    ax.plot(a["t"], a["without"], lw=1, label="no outage")
    ax.plot(a["t"], a["with"], lw=1, label="quarter-circle outage")
    top = 1.3 * float(np.max(np.asarray(a["with"])[len(a["t"]) // 3:]))
    ax.set(xlabel="time (s)", ylabel="true σ_cal (deg)", ylim=(0, top),
           title="Outage for a quarter of the second circuit (20-state)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    report.save_png(fig, path)


def plot_reduced(n: dict[str, Any], path: Path) -> None:
    """Cost of dropping each Markov state from the 20-state filter (true sigma at 2 circuits)."""
    full = next(r for r in n["nominal"]["summary"] if r["filter"] == "20" and r["circuits"] == 2.0)["true_post_deg"]
    drop = n["drop_one"]
    fig, ax = report.subplots(figsize=(9, 3.8))
    width = 0.8 / len(drop)
    for j, (treatment, rows) in enumerate(drop.items()):
        cost = [100 * (r["true_2"] / full - 1) for r in rows]
        ax.bar(np.arange(len(rows)) + j * width, cost, width, label=treatment)
    states = [r["state"] for r in next(iter(drop.values()))]
    ax.set_xticks(np.arange(len(states)) + 0.4 - width / 2, states, rotation=45)
    ax.set(ylabel="true σ_cal increase at 2 circuits (%)", title="Cost of dropping one state from the 20-state filter")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8, title="dropped state treated as")
    fig.tight_layout()
    report.save_png(fig, path)

