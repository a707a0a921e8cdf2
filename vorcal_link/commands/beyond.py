"""``vorcal beyond``: the study beyond the paper, a second surveyed target and GNSS aiding."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from .. import plotworker, report
from . import common

HELP = "beyond the paper: sigma_cal with a second surveyed target, GNSS grades, spoofing and outages"
DEFAULT_OUT = "docs/beyond"
SPOOF_RUNS, SPOOF_SEED = 100, 12
TARGETS = {"target_3km_east": 0.07, "target_east_gnss_standalone": 0.015}
"""The issue's targets at 2 circuits (deg)."""
BUDGETS = {"target_3km_east": "[target_budget.md](target_budget.md) (`python scripts/target_budget.py`)"}
"""Where a configuration's error budget is, for a missed target."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    common.add_scenario_options(p)
    p.add_argument("--out", metavar="DIR", help=f"output directory (default: {DEFAULT_OUT})")
    p.add_argument("--json", action="store_true", help="print the numbers as one JSON document on stdout")
    p.add_argument("--spoof-runs", type=int, default=SPOOF_RUNS, metavar="N",
                   help=f"seeded sorties of the spoof Monte Carlo, N spoofed and N without a spoof (nonlinear "
                        f"truth, about a minute per 100 on two cores; 0 skips it; default {SPOOF_RUNS})")
    p.add_argument("--spoof-seed", type=int, default=SPOOF_SEED, metavar="SEED",
                   help=f"seed of the spoof Monte Carlo (default {SPOOF_SEED})")


def run(args: argparse.Namespace) -> int:
    from sim import beyond, spoof

    from ..errors import UsageError

    if args.spoof_runs < 0 or args.spoof_runs == 1:
        raise UsageError(f"--spoof-runs {args.spoof_runs}: give 0 (skip) or at least 2")
    s = common.scenario_from(args)
    out = common.out_dir(args.out, DEFAULT_OUT)
    rows = beyond.run(s, progress=common.status)
    plotworker.draw(figure, rows, path=out / "sigma_cal.png")
    # the start-bearing sweep is about the 2-circuit value: only a sortie of 2 circuits has one
    sweep = beyond.east_sweep(s, common.status) if s.orbit.circuits >= max(beyond.CIRCUITS) else None
    mc = spoof.run(s, args.spoof_runs, args.spoof_seed, progress=common.status) if args.spoof_runs else None
    numbers = {"filter_model": s.filter.model, "truth_model": s.truth.model, "circuits": list(beyond.CIRCUITS),
               "cases": [{k: v for k, v in r.items() if not isinstance(v, np.ndarray)} for r in rows],
               "east_sweep": sweep, "spoof_montecarlo": mc}
    report.write_json(out / "numbers.json", numbers)
    (out / "report.md").write_text(markdown(rows, s, mc, args.spoof_runs, args.spoof_seed, sweep))
    if args.json:
        print(report.dumps(numbers))
    else:
        print(table(rows))
        common.status(f"wrote {out}/report.md, numbers.json and sigma_cal.png")
    return 0


def table(rows: list[dict]) -> str:
    head = "| configuration | filter | σ_cal 1 circuit | 1.5 | 2 | smoothed profile σ |\n|---|---|---|---|---|---|"
    lines = [head]
    for r in rows:
        a, b, c = r["sigma_cal_true_deg"]
        lines.append(f"| {r['title']} | {r['filter']} ({r['states']} states) | {a:.4f} | {b:.4f} | {c:.4f} "
                     f"| {r['smoothed_profile_sigma_deg']:.4f} |")
    return "\n".join(lines)


def verdicts(rows: list[dict], mc: dict | None = None) -> list[str]:
    by = {r["key"]: r for r in rows}
    out = []
    for key, limit in TARGETS.items():
        v = by[key]["sigma_cal_true_deg"][2]
        out.append(f"- {by[key]['title']}: σ_cal at 2 circuits {v:.4f}° against ≤ {limit}°: "
                   f"**{'met' if v <= limit else 'missed'}**"
                   + (f"; what sets it: {BUDGETS[key]}" if v > limit and key in BUDGETS else ""))
    if mc is not None:
        n, d = mc["runs_spoofed"], mc["delay_after_3_sigma_s"]
        ok = mc["within_3_shots"] == n and mc["missed_detections"] == 0
        pub, ref = mc["spoofed_published"], mc["unspoofed_reference"]
        out.append(f"- a spoof of {mc['spoof_m']:.0f} m over {mc['spoof_ramp_s'] / 60:.0f} min, detected within 3 "
                   f"laser shots of exceeding 3σ of the laser-INS solution: {mc['within_3_shots']} of {n} runs "
                   f"(latest {d.get('max', float('nan')):+.0f} s), {mc['missed_detections']} missed: "
                   f"**{'met' if ok else 'missed'}**")
        same = pub == mc["spoofed_reference"]
        out.append(f"- the published profile within 3σ of truth throughout: {pub['fraction_outside_3_sigma']:.2%} of "
                   f"epochs outside 3σ in the spoofed runs (largest {pub['max_abs_ratio']:.1f}σ), the laser-only "
                   f"filter's own rate without a spoof {ref['fraction_outside_3_sigma']:.2%}, against 0.27 % for a "
                   "Gaussian: **" + ("exactly the laser-only filter's**: the spoof adds nothing" if same else
                                     "not the laser-only filter's**: the spoof leaves a mark") + "; the laser-only "
                   "filter's tails are heavier than Gaussian under nonlinear truth")
    return out


def spoof_lines(mc: dict | None, runs: int, seed: int) -> list[str]:
    """The spoof Monte Carlo's section of the report (sim.spoof says what each number is)."""
    cmd = f"`vorcal beyond --spoof-runs {runs} --spoof-seed {seed}`"
    head = ["## Spoofed GNSS, Monte Carlo", ""]
    if mc is None:
        return head + [f"Not run ({cmd} with N >= 2 runs it).", ""]
    shot = mc["shot_s"]
    d, d2 = mc["delay_after_3_sigma_s"], mc["delay_after_3_sigma_2d_s"]
    n = mc["runs_spoofed"]

    def row(label: str, key: str) -> list:
        sp, un = mc[f"spoofed_{key}"], mc[f"unspoofed_{key}"]
        return [label, f"{sp['fraction_outside_3_sigma']:.2%}", sp["worst_epoch_runs_outside"],
                f"{sp['max_abs_ratio']:.1f}", f"{un['fraction_outside_3_sigma']:.2%}", un["worst_epoch_runs_outside"],
                f"{un['max_abs_ratio']:.1f}"]

    return head + [
        f"{n} seeded sorties with a {mc['spoof_m']:.0f} m pull developing over {mc['spoof_ramp_s'] / 60:.0f} min "
        f"from t = {mc['spoof_start_s']:.0f} s (the simulator's spoofer, an S-curve, due east) on {mc['grade']} GNSS, "
        f"and {mc['runs_unspoofed']} without it; {mc['truth']} truth (mechanised INS, sensors from the true "
        "geometry); the gateway's check on every fix against the laser-only filter, GNSS excluded after "
        f"{mc['persist']} refused fixes in a row; generated by {cmd} (sim/spoof.py).",
        "",
        report.markdown_table(["measure", "value"], [
            ["missed detections (spoofed runs never excluded)", f"{mc['missed_detections']} of {n}"],
            ["pull exceeds 3σ of the laser-INS solution along it (east)",
             f"t = {mc['exceeds_3_sigma_s'].get('median', float('nan')):.0f} s (median)"],
            ["detection after that: median / max",
             f"{d['median']:+.0f} s / {d['max']:+.0f} s ({d['max'] / shot:+.2f} shots); "
             f"{mc['within_3_shots']} of {d['n']} within 3 shots ({3 * shot:.0f} s); "
             f"{mc['detected_before_3_sigma']} before it"],
            ["pull's 2-D distance sqrt(dᵀP⁻¹d) exceeds 3",
             f"t = {mc['exceeds_3_sigma_2d_s'].get('median', float('nan')):.0f} s (median)"],
            ["detection after that: median / max",
             f"{d2['median']:+.0f} s / {d2['max']:+.0f} s; {mc['within_3_shots_2d']} of {d2['n']} within 3 shots"],
            ["detection after the spoof's start: median / max",
             "{median:.0f} s / {max:.0f} s".format(**mc["detected_after_spoof_start_s"])],
            ["false alarms (unspoofed runs that excluded GNSS)", f"{mc['false_alarm_runs']} of {mc['runs_unspoofed']}"],
            ["single fixes refused, unspoofed",
             f"{mc['fixes_refused_unspoofed']} of {mc['fixes_checked_unspoofed']} checked "
             f"(threshold at {mc['false_alarm_per_fix']:g} per test)"],
        ]),
        "",
        "The calibration error against the filter's own σ at every epoch of the orbit (1 Hz) once the laser "
        "fix is confirmed: *live* is the GNSS-aided filter as it ran (it follows the pull until the detection), "
        f"*published* the profile the user gets (points within {mc['rollback_s']:.0f} s before a detection "
        "replaced by the laser-only filter's), *laser-only* the reference itself. A consistent Gaussian error is "
        "outside 3σ 0.27 % of the time; epochs of one run are strongly correlated, so the worst epoch's count of "
        "runs outside is given beside the pooled fraction.",
        "",
        report.markdown_table(["profile", "spoofed: outside 3σ", "worst epoch (runs)", "largest err/σ",
                               "unspoofed: outside 3σ", "worst epoch (runs)", "largest err/σ"],
                              [row("live GNSS-aided", "live"), row("published", "published"),
                               row("laser-only", "reference")]),
        "",
        f"A spoofed run is detected at most {mc['detected_after_spoof_start_s']['max']:.0f} s after the pull "
        f"starts, inside the {mc['rollback_s']:.0f} s window, so every published point of it is the laser-only "
        f"filter's and the published profile is outside 3σ exactly as often as that filter "
        f"({mc['spoofed_published']['fraction_outside_3_sigma']:.2%} of epochs against 0.27 % for a Gaussian: "
        "its error under nonlinear truth has heavier tails, with or without a spoof). The live GNSS-aided "
        f"filter follows the pull: at its worst epoch {mc['spoofed_live']['worst_epoch_runs_outside']} of {n} "
        f"runs are outside 3σ, up to {mc['spoofed_live']['max_abs_ratio']:.1f}σ. The points it published live "
        "in that time carried the validity `provisional` and were replaced at the detection (the report, its "
        "JSON and the dashboard say so). False alarms: "
        + (f"at t = {', '.join(f'{v:.0f}' for v in mc['false_alarm_t_s'])} s into the sortie." if
           mc["false_alarm_t_s"] else "none."),
        "",
    ]


def sweep_lines(sweep: list[dict] | None) -> list[str]:
    """σ_cal of the 3 km east target against the orbit's start bearing and the alternation's phase."""
    if not sweep:
        return ["The start-bearing sweep needs a sortie of 2 circuits; not run.", ""]
    phase = {(0, 1): "VOR first", (1, 0): "target first"}
    rows = [[f"{r['start_bearing_deg']:.0f}", phase[tuple(r["target_cycle"])],
             *(f"{v:.4f}" for v in r["sigma_cal_true_deg"]),
             "target" if r["target_at_2_circuits"] else "VOR",
             f"{r['last_circuit_mean_deg']:.4f}", f"{r['last_circuit_max_deg']:.4f}"] for r in sweep]
    at2 = [r["sigma_cal_true_deg"][2] for r in sweep]
    means = [r["last_circuit_mean_deg"] for r in sweep]
    met = sum(v <= TARGETS["target_3km_east"] for v in at2)
    good = [f"{r['start_bearing_deg']:.0f}" for r in sweep
            if r["target_cycle"] == [0, 1] and r["sigma_cal_true_deg"][2] <= TARGETS["target_3km_east"]]
    return [
        "The same target for each start bearing of the orbit (8) and both phases of the alternation:",
        "",
        report.markdown_table(["orbit start bearing (°)", "alternation", "σ_cal 1 circuit", "1.5", "2",
                               "shot at 2 circuits", "last-circuit mean", "last-circuit max"], rows),
        "",
        f"At exactly 2 circuits σ_cal runs from {min(at2):.4f}° to {max(at2):.4f}°, under "
        f"{TARGETS['target_3km_east']}° in {met} of {len(sweep)} cases: it depends on where the orbit ends relative "
        "to the target and on which shot falls there. The mean over the last circuit, "
        f"{min(means):.4f}° to {max(means):.4f}°, is above {TARGETS['target_3km_east']}° in every case: the "
        "target's geometry, not the instant, sets it. Along the nominal orbit (clockwise from north) σ_cal falls "
        "while the aircraft passes the near side and the south, and grows on the far side, where aircraft, "
        "station and target line up with the target 13 km away (a rotation about the station then moves the "
        "aircraft across its line of sight to the target, which only the resolver angle sees at that range); "
        "starting at north puts the end of 2 circuits just after that stretch. With the VOR first, the orbits "
        f"starting at bearing {', '.join(good) or 'none'}° meet {TARGETS['target_3km_east']}° at 2 circuits. "
        "These are choices of flight plan and of the first shot, and they move only where the saw-tooth is "
        "sampled; the study's row keeps the nominal start and the VOR first.",
        "",
    ]


def markdown(rows: list[dict], s, mc: dict | None = None, spoof_runs: int = SPOOF_RUNS,
             spoof_seed: int = SPOOF_SEED, sweep: list[dict] | None = None) -> str:
    by = {r["key"]: r for r in rows}
    sp, og, east = by["gnss_spoofed"], by["gnss_outage"], by["target_3km_east"]
    c2 = [r["sigma_cal_claimed_deg"][2] / r["sigma_cal_true_deg"][2] for r in rows]
    lines = [
        "# Beyond the paper: a second surveyed target and GNSS aiding",
        "",
        "Generated by `vorcal beyond`; every number below comes from that run (numbers.json has them all).",
        f"Filter model `{s.filter.model}`, truth model `{s.truth.model}`, the nominal sortie (10 km orbit, "
        "1000 m above the station, laser every 30 s). Each configuration is one covariance analysis with its "
        "measurements at their own epochs: laser shots alternating VOR and target where there is a target, "
        "GNSS at 1 Hz with the receiver bias carried as three Gauss-Markov states. σ_cal is the true "
        "calibration σ just after the update at 1, 1.5 and 2 circuits; the smoothed profile σ is the mean "
        "over the orbit of the fixed-interval (RTS) smoothed calibration σ of the filter's own covariance. "
        f"With truth and filter on the same model the claimed σ equals the true one (ratio "
        f"{min(c2):.3f}-{max(c2):.3f} at 2 circuits here). Monte-Carlo agreement of these configurations "
        "within χ² bounds is tested (tests/test_montecarlo_aided.py, linear and nonlinear truth).",
        "",
        "GNSS grades (white noise per axis horizontal/vertical, bias σ horizontal/vertical, bias τ): standalone "
        "2.5/4.0 m, 1.5/3.0 m, 300 s; SBAS 0.7/1.0 m, 0.5/0.8 m, 600 s; RTK 0.02/0.03 m, 0.01/0.02 m, 60 s "
        "(vorcal_link/config.py `GNSS_GRADES` says where they come from).",
        "",
        table(rows),
        "",
        "![σ_cal along the sortie](sigma_cal.png)",
        "",
        "## Against the issue's targets (2 circuits)",
        "",
        *verdicts(rows, mc),
        "",
        f"How the single target 3 km east fares at exactly 2 circuits: σ_cal there is "
        f"{east['sigma_cal_true_deg'][2]:.4f}° (bearing {east['bearing_at_2_circuits_deg']:.0f}°, just after a "
        f"shot on target {east['target_at_2_circuits']}), {east['sigma_cal_true_deg'][1]:.4f}° at 1.5 circuits. "
        f"Over the last circuit it runs from {lc(east, 'min')} (at bearing {lc(east, 'bearing_of_min_deg', 0)}°) "
        f"to {lc(east, 'max')} (at {lc(east, 'bearing_of_max_deg', 0)}°), mean {lc(east, 'mean')}: the "
        "target's line of sight turns under a rigid rotation about the station by the baseline over the range "
        "to the target, and how much of that shows in the cross-range error depends on where the aircraft is "
        "on the orbit, so one 2-circuit value sits on a saw-tooth. The other placements show the geometry at "
        f"work: 3 km north gives {by['target_3km_north']['sigma_cal_true_deg'][2]:.4f}° and 8 km west "
        f"{by['target_8km_west']['sigma_cal_true_deg'][2]:.4f}° at 2 circuits (last-circuit mean "
        f"{lc(by['target_3km_north'], 'mean')} and {lc(by['target_8km_west'], 'mean')}).",
        "",
        *sweep_lines(sweep),
        "## Spoofed GNSS, detected and excluded (covariance level)",
        "",
        f"A drag of 200 m east developing over 5 min from t = {sp['spoof_start_s']:.0f} s exceeds 3σ of the "
        f"laser-INS position ({sp['three_sigma_m_then']:.1f} m) at t = {sp['exceeds_3_sigma_s']:.0f} s; detection "
        f"is taken 3 laser shots later, t = {sp['excluded_from_s']:.0f} s, with the drag at "
        f"{sp['drag_at_exclusion_m']:.0f} m (the issue's requirement taken as the detection time; the Monte "
        "Carlo below measures the gateway's detector). Excluding GNSS only "
        "from then on is not enough: the drag fused before exclusion, propagated through the filter's gains, "
        f"leaves a calibration bias of up to {sp['no_rollback_bias_max_deg']:.3f}° "
        f"({sp['no_rollback_bias_over_sigma_max']:.0f}σ), {sp['no_rollback_bias_before_exclusion_deg']:.3f}° "
        "already before exclusion. The row in the table therefore rolls the filter back to its state at the "
        "onset of the drag and continues with the laser alone (a state history of the detection latency, "
        f"{sp['excluded_from_s'] - sp['spoof_start_s']:.0f} s here, is enough), which keeps the profile unbiased "
        "at the σ shown; profile points made from the aided solution between onset and detection must be redone "
        "from the rolled-back solution or marked invalid.",
        "",
        *spoof_lines(mc, spoof_runs, spoof_seed),
        "## GNSS outage bridged by the laser",
        "",
        f"GNSS jammed from {beyond_outage(og)}: the largest σ_cal inside the outage is "
        f"{og['outage_max_sigma_cal_true_deg']:.4f}°, against {og['laser_only_same_time_deg']:.4f}° for the laser "
        "alone over the same time: the laser holds the position the GNSS established, and GNSS brings σ_cal "
        "back down when it returns.",
        "",
    ]
    return "\n".join(lines)


def lc(r: dict, key: str, digits: int = 4) -> str:
    """A last-circuit statistic of a target case, formatted."""
    v = r["last_circuit_sigma_cal_deg"][key]
    return f"{v:.{digits}f}" + ("°" if digits else "")


def beyond_outage(r: dict) -> str:
    from sim import beyond

    a, b = beyond.OUTAGE_S
    return f"{a:.0f} s to {b:.0f} s"


def figure(rows: list[dict], path: Path) -> None:
    from matplotlib import colormaps

    fig, ax = report.subplots(figsize=(10, 5.5))
    tab20 = colormaps["tab20"].colors
    ax.set_prop_cycle(color=tab20[::2] + tab20[1::2])
    for r in rows:
        c = r["circuits_axis"]
        v = np.asarray(r["true_post_deg"], float)
        ax.semilogy(c, np.where(v > 0, v, np.nan), lw=1, label=r["key"].replace("_", " "))
    ax.set(xlabel="circuits flown", ylabel="true σ_cal after updates (deg)",
           title="σ_cal along the sortie: paper sensors, second target, GNSS grades, spoof, outage")
    ax.grid(True, which="both", alpha=0.3)
    report.plain_log_labels(ax.yaxis)
    ax.legend(fontsize=7, ncol=2, loc="lower left")
    report.save_png(fig, path)
