"""What sets sigma_cal of the second-target configuration at 2 circuits, and what would reach a goal.

    python scripts/target_budget.py                # writes docs/beyond/target_budget.md and .json
    python scripts/target_budget.py --runs 2000 --out /tmp/budget

The configuration is the study's row "paper sensors plus a second target 3 km east of the
station, at ground level, alternating every 30 s" (sim/beyond.py), with the shipped defaults.
Every number is from this run:

* the error budget at 2 circuits by source (sim/beyond_budget.py: each source of the truth alone
  through the 20-state filter's fixed gains; the parts add in quadrature to the total);
* the survey sensitivity of the station and of the reflector, and of an uncarried resolver
  azimuth bias (deterministic biases through the same gains);
* the model's options and the schedule, each changed alone;
* the range or azimuth sigma (sensor and filter together) that would meet the goal, by bisection;
* where on the orbit sigma_cal is small or large (angle the station-target baseline subtends);
* a Monte Carlo on nonlinear truth (the live EKF on a mechanised INS, sensors from the true
  geometry) of sigma_cal at 2 circuits against the covariance analysis, with its chi-square band.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim import beyond  # noqa: E402
from sim import beyond_budget as bb  # noqa: E402
from sim.montecarlo import run_montecarlo  # noqa: E402
from sim.sensors import line_of_sight  # noqa: E402
from vorcal_link import config, model, report  # noqa: E402

GOAL_DEG = 0.07
"""The issue's target for this configuration at 2 circuits."""
SURVEY_SIGMA_M = 0.1
"""A survey sigma per axis to show the survey's part at (a reflector surveyed to a decimetre)."""
AZIMUTH_BIAS_RAD = 1e-3
SENSOR_SIGMAS = ("sensors.range_sigma_m", "sensors.azimuth_sigma_rad", "sensors.elevation_sigma_rad")
"""The laser and resolver noise sigmas, scaled together for 'what it would take'."""
VARIANTS = [
    ("nominal (the study's row)", {}),
    ("resolver azimuth bias carried as a random constant (§6)", {"sensors.azimuth_bias_state": "constant"}),
    ("resolver azimuth bias carried as first-order Markov, 1 h", {"sensors.azimuth_bias_state": "markov"}),
    ("elevation unused (its sigma x 100)", {"sensors.elevation_sigma_rad": 0.35}),
    ("no laser range bias dR", {"sensors.range_bias_sigma_m": 1e-6}),
    ("Earth rate 0 (no gyrocompassing)", {"earth.rate": 0.0}),
    ("schedule: VOR only (the paper)", {"sensors.target_cycle": [0]}),
    ("schedule: target only", {"sensors.target_cycle": [1]}),
    ("schedule: VOR, target, target", {"sensors.target_cycle": [0, 1, 1]}),
    ("schedule: VOR, VOR, target", {"sensors.target_cycle": [0, 0, 1]}),
    ("schedule: alternating every 15 s (twice the shots)", {"sensors.measurement_interval_s": 15.0}),
]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=1000, help="Monte-Carlo runs, nonlinear truth (default 1000)")
    p.add_argument("--seed", type=int, default=21, help="Monte-Carlo seed (default 21)")
    p.add_argument("--out", default="docs/beyond", help="output directory (default docs/beyond)")
    p.add_argument("--render-only", action="store_true",
                   help="rewrite target_budget.md from the target_budget.json in --out, running nothing")
    args = p.parse_args(argv)
    out = Path(args.out)
    if args.render_only:
        numbers = json.loads((out / "target_budget.json").read_text())
        args.runs, args.seed = numbers["montecarlo"][0]["runs"], numbers["montecarlo"][0]["seed"]
        (out / "target_budget.md").write_text(markdown(numbers, args))
        return 0
    t0 = time.time()

    def say(msg: str) -> None:
        print(f"[{time.time() - t0:5.0f} s] {msg}", file=sys.stderr, flush=True)

    s = next(c.scenario for c in beyond.cases(config.load()) if c.key == "target_3km_east")
    design = beyond.LASER
    say("budget")
    u = bb.setup(s, design)
    parts = bb.budget(u)
    survey = bb.survey_lines(u)
    az_bias = float(bb.azimuth_bias_response(u)[u.k2])
    u_paper = bb.setup(s.replace(**{"sensors.target_cycle": [0]}), design)
    az_bias_paper = float(bb.azimuth_bias_response(u_paper)[u_paper.k2])
    smoothed = beyond.run_case(next(c for c in beyond.cases(config.load()) if c.key == "target_3km_east"))
    say("variants")
    variants = [{"title": t, "set": kw, **bb.sigma_cal(s.replace(**kw), design)} for t, kw in VARIANTS]
    tg = s.targets[0]
    raised = config.from_dict({"targets": [{"name": tg.name, "north_m": tg.north_m, "east_m": tg.east_m,
                                            "up_m": s.orbit.altitude_m}]}, base=s)
    variants.append({"title": "diagnostic only: reflector at the aircraft's height (the issue puts it at ground "
                              "level)", "set": {"targets[1].up_m": s.orbit.altitude_m}, **bb.sigma_cal(raised, design)})
    say("what it would take")
    needs = {}
    for which in ("at", "last_mean"):
        needs[which] = {
            "range_sigma_m": bb.needed(s, design, "sensors.range_sigma_m", 0.5, s.sensors.range_sigma_m, GOAL_DEG,
                                       which),
            "azimuth_sigma_mrad": 1e3 * bb.needed(s, design, "sensors.azimuth_sigma_rad", 0.2e-3,
                                                  s.sensors.azimuth_sigma_rad, GOAL_DEG, which),
            "factor_on_laser_and_resolvers": bb.needed(s, design, SENSOR_SIGMAS, 0.1, 1.0, GOAL_DEG, which),
        }
    mc = []
    for truth in ("linear", "nonlinear"):
        say(f"Monte Carlo, {args.runs} runs, {truth} truth")
        r = run_montecarlo(s.replace(**{"sim.seed": args.seed}), args.runs, truth, [design])[design.name]
        j = int(np.flatnonzero(r.epochs == u.k2)[0])
        err, cov = r.err_post_deg[:, j], float(r.cov_true_post_deg[j])
        band = [cov * float(np.sqrt(chi2.ppf(q, args.runs) / args.runs)) for q in (0.005, 0.995)]
        mc.append({"truth": truth, "runs": args.runs, "seed": args.seed, "sigma_deg": float(np.sqrt(np.mean(err**2))),
                   "mean_deg": float(err.mean()), "covariance_deg": cov, "band_99_deg": band,
                   "diverged": int(r.diverged.sum())})
    numbers = {"configuration": "paper sensors + target 3 km east at ground level, alternating every 30 s",
               "goal_deg": GOAL_DEG, "circuits": 2.0, "step_at_2_circuits": u.k2,
               "bearing_at_2_circuits_deg": float(np.degrees(u.bearing[u.k2]) % 360),
               "shot_at_2_circuits": bb.target_name(s, int(u.targets[u.k2])),
               "budget": parts, "groups": bb.grouped(parts), "survey": survey,
               "survey_sigma_m": SURVEY_SIGMA_M, "azimuth_bias_deg_per_rad": az_bias,
               "azimuth_bias_deg_per_rad_vor_only": az_bias_paper,
               "variants": variants, "needed": needs,
               "smoothed_profile_sigma_deg": smoothed["smoothed_profile_sigma_deg"],
               "by_bearing": by_bearing(u), "montecarlo": mc}
    out.mkdir(parents=True, exist_ok=True)
    (out / "target_budget.json").write_text(json.dumps(numbers, indent=1) + "\n")
    (out / "target_budget.md").write_text(markdown(numbers, args))
    say(f"wrote {out}/target_budget.md and target_budget.json")
    return 0


def by_bearing(u: bb.Setup, bins: int = 8) -> list[dict]:
    """sigma_cal after the updates of the last circuit, by bearing sector and by the shot's
    target, with the angle the station-target baseline subtends at the aircraft."""
    st, tg = model.targets(u.s)[:2]
    out = []
    bearing = np.degrees(u.bearing) % 360
    v = u.result.cal_sigma_true_post_deg
    a, _ = line_of_sight(u.traj.lat, u.traj.lon, u.traj.alt, st)
    b, _ = line_of_sight(u.traj.lat, u.traj.lon, u.traj.alt, tg)
    ha, hb = a[:, :2] / np.linalg.norm(a[:, :2], axis=1, keepdims=True), b[:, :2] / np.linalg.norm(b[:, :2], axis=1,
                                                                                                    keepdims=True)
    subtended = np.degrees(np.arccos(np.clip(np.sum(ha * hb, axis=1), -1, 1)))
    width = 360 / bins
    for i in range(bins):
        sector = u.last & (bearing >= i * width) & (bearing < (i + 1) * width)
        row = {"from_deg": i * width, "to_deg": (i + 1) * width, "subtended_deg": float(subtended[sector].mean())}
        for name, shot in (("after_vor_deg", 0), ("after_target_deg", 1)):
            pick = sector & (u.targets == shot)
            row[name] = float(v[pick].mean()) if pick.any() else None
        out.append(row)
    return out


def f4(v: float | None) -> str:
    return "—" if v is None else f"{v:.4f}"


def markdown(n: dict, args) -> str:
    parts, groups = n["budget"], n["groups"]
    total = parts["total"]
    rows = sorted((k for k in parts if k != "total"), key=lambda k: -parts[k]["at"])
    budget_rows = [[k, f4(parts[k]["at"]), f"{100 * parts[k]['at'] ** 2 / total['at'] ** 2:.1f}",
                    f4(parts[k]["last_rms"])] for k in rows]
    budget_rows.append(["**total**", f"**{total['at']:.4f}**", "100", f"**{total['last_rms']:.4f}**"])
    group_rows = [[g, f4(v["at"]), f"{100 * v['at'] ** 2 / total['at'] ** 2:.1f}", f4(v["last_rms"])]
                  for g, v in sorted(groups.items(), key=lambda kv: -kv[1]["at"])]
    sv = n["survey"]
    g_survey = max(v["sigma_per_m_each_axis"] for v in sv.values())
    survey_rows = [[name, f"{v['per_m_north']:+.4f}", f"{v['per_m_east']:+.4f}", f"{v['per_m_down']:+.5f}",
                    f"{v['sigma_per_m_each_axis']:.4f}",
                    f"{np.hypot(total['at'], n['survey_sigma_m'] * v['sigma_per_m_each_axis']):.4f}"]
                   for name, v in sv.items()]
    var_rows = [[v["title"], f4(v["at"]), f4(v["last_mean"]), "met" if v["at"] <= n["goal_deg"] else "missed"]
                for v in n["variants"]]
    need = n["needed"]
    mc = n["montecarlo"]
    agree = all(m["band_99_deg"][0] <= m["sigma_deg"] <= m["band_99_deg"][1] for m in mc)
    noise = groups["laser and resolver noise"]["at"]
    rng_parts = [parts[k]["at"] for k in parts if k.startswith("range noise")]
    az_parts = [parts[k]["at"] for k in parts if k.startswith("azimuth noise")]
    rng_share = sum(p**2 for p in rng_parts) / total["at"] ** 2
    az_share = sum(p**2 for p in az_parts) / total["at"] ** 2
    nominal = n["variants"][0]
    shots = [r for r in n["by_bearing"] if r["after_target_deg"] is not None]
    worst = max(shots, key=lambda r: r["after_target_deg"])
    best = min(shots, key=lambda r: r["after_target_deg"])
    bb_rows = [[f"{r['from_deg']:.0f}-{r['to_deg']:.0f}", f"{r['subtended_deg']:.1f}", f4(r["after_vor_deg"]),
                f4(r["after_target_deg"])] for r in n["by_bearing"]]
    cmd = "python scripts/target_budget.py" + (f" --runs {args.runs}" if args.runs != 1000 else "") + (
        f" --seed {args.seed}" if args.seed != 21 else "")
    return "\n".join([
        "# What sets σ_cal with a second target 3 km east",
        "",
        f"Generated by `{cmd}`; every number below comes from that run (target_budget.json has them all). "
        "The configuration is the study's row: the paper's sensors, a reflector 3 km east of the station at "
        "ground level, the laser alternating VOR and reflector every 30 s, the nominal sortie, the shipped "
        f"defaults (20-state filter, `full` model). σ_cal at 2 circuits is {total['at']:.4f}° against the "
        f"issue's ≤ {n['goal_deg']}° (bearing {n['bearing_at_2_circuits_deg']:.0f}°, just after a shot on "
        f"{n['shot_at_2_circuits']}); the rms over the updates of the last circuit is {total['last_rms']:.4f}°.",
        "",
        "## Error budget at 2 circuits",
        "",
        "Each source of the truth alone (the others zero) through the filter's fixed gains "
        "(sim/beyond_budget.py); the true error covariance is linear in the sources, so the parts add in "
        "quadrature to the total exactly (here to "
        f"{np.sqrt(sum(parts[k]['at'] ** 2 for k in rows)):.6f}° against {total['at']:.6f}°). "
        "Gyro and accelerometer states by their names (nw gyro bias, sw gyro scale factor, na accelerometer "
        "bias, sa accelerometer scale factor; Table 1), each with its initial value and its driving noise.",
        "",
        report.markdown_table(["source", "σ_cal part at 2 circuits (°)", "share of variance (%)",
                               "rms over the last circuit (°)"], budget_rows),
        "",
        report.markdown_table(["group", "σ_cal part at 2 circuits (°)", "share of variance (%)",
                               "rms over the last circuit (°)"], group_rows),
        "",
        f"The laser and resolver noise is {noise:.4f}° of the {total['at']:.4f}°: the range noise "
        f"{100 * rng_share:.0f} % of the variance (on the VOR's and the reflector's shots both), the azimuth "
        f"noise {100 * az_share:.0f} %; elevation and the baro hardly count. The INS instruments (accelerometer "
        "scale factor and bias, gyro drift) make most of the rest.",
        "",
        "## Survey errors",
        "",
        "The model takes the station and the reflector as surveyed exactly, in the filter and in the "
        "simulator alike, so neither contributes to the budget above: there is no survey error that the filter "
        "assumes and the simulator does not draw. What an error would do is linear: a point surveyed d off "
        "biases each of its shots by the measurement model's change with the point moved (central differences), "
        "and that bias runs through the filter's gains; a mis-surveyed station also moves the point the bearing "
        "is taken from. Bearing error at 2 circuits per metre of survey error:",
        "",
        report.markdown_table(["surveyed point", "per m north (°)", "per m east (°)", "per m down (°)",
                               "σ_cal per m of σ on each axis (°)",
                               f"σ_cal with {n['survey_sigma_m']} m on each axis (°)"], survey_rows),
        "",
        "The two rows are equal and opposite: a common shift of station and reflector changes nothing, only "
        "the baseline between them counts. An error d across the 3 km baseline turns the solution by "
        f"d / 3000 m, {np.degrees(1 / 3000):.4f}° per metre; the rows give {abs(sv['VOR']['per_m_north']):.4f}° per "
        "metre north and far less along the baseline. A reflector surveyed relative to the station to a "
        f"decimetre ({n['survey_sigma_m']} m per axis) adds "
        f"{np.hypot(total['at'], n['survey_sigma_m'] * g_survey) - total['at']:.5f}°; σ_cal grows by 10 % at "
        f"{total['at'] * np.sqrt(1.1**2 - 1) / g_survey:.1f} m per axis"
        "; a survey error cannot lower σ_cal, only add to it.",
        "",
        f"A resolver azimuth bias that the filter does not carry (the paper's 20 states) leaves "
        f"{n['azimuth_bias_deg_per_rad'] * AZIMUTH_BIAS_RAD:+.4f}° of bearing error at 2 circuits per "
        f"{AZIMUTH_BIAS_RAD * 1e3:g} mrad, and with the VOR alone "
        f"{n['azimuth_bias_deg_per_rad_vor_only'] * AZIMUTH_BIAS_RAD:+.4f}°: an uncarried bias leaks into the "
        "bearing with one target or two alike. Carrying it as a random-constant state (below) costs "
        f"{variants_delta(n, 1):+.4f}° of σ_cal when there is none.",
        "",
        "## Options of the model and the schedule, one at a time",
        "",
        report.markdown_table(["change", "σ_cal at 2 circuits (°)", "mean over the last circuit (°)",
                               f"≤ {n['goal_deg']}°"], var_rows),
        "",
        "All three observables are fused for the reflector's shots, as for the VOR's (one measurement model, "
        "`TargetSight`, per target). The elevation carries almost nothing here: removing it moves σ_cal in the "
        "fourth decimal, and raising the reflector to the aircraft's height moves it by "
        f"{variants_delta(n, 11):+.4f}°: the ground-level geometry does not matter. The resolver azimuth-bias "
        "state of §6 can only add an unknown, and costs "
        f"{variants_delta(n, 1):+.4f}° (constant) or {variants_delta(n, 2):+.4f}° (Markov). "
        f"Without Earth rate σ_cal moves by {variants_delta(n, 5):+.4f}°: with two surveyed points the heading "
        "comes from the geometry, not from gyrocompassing. The reflector alone is the paper's case about "
        "another point (a rotation about the reflector is invisible); the two together are needed. The "
        f"schedule is fixed by the issue; twice the shots give {n['variants'][10]['at']:.4f}°.",
        "",
        "## What it would take",
        "",
        "The filter is the optimal linear estimator for its model, and the model is the simulator's ("
        + ("the Monte Carlo below agrees" if agree else "**but the Monte Carlo below does not agree**")
        + "), so with the issue's sensors, placement and schedule the target is out of reach. Changing one "
        "sensor sigma (in the sensor and in the filter together), σ_cal meets "
        f"{n['goal_deg']}°:",
        "",
        report.markdown_table(["criterion", "range σ (m, was 5)", "azimuth σ (mrad, was 3.5)",
                               "range, azimuth and elevation σ together, × the paper's"], [
            [label, f"≤ {need[key]['range_sigma_m']:.2f}", f"≤ {need[key]['azimuth_sigma_mrad']:.2f}",
             f"≤ {need[key]['factor_on_laser_and_resolvers']:.2f}"]
            for key, label in (("at", "at exactly 2 circuits"), ("last_mean", "mean over the last circuit"))
        ]),
        "",
        "(bisection to 1 % of the value; range or azimuth alone with the other at the paper's, or all three "
        "noise sigmas by one factor.) The offline report also gives a smoothed profile (fixed-interval RTS): for this "
        f"configuration its σ averages {n['smoothed_profile_sigma_deg']:.4f}° over the orbit (report.md), "
        "well under the goal, but the issue's criterion is the filter's σ_cal at 2 circuits, and that is the "
        "one above.",
        "",
        "## Where on the orbit",
        "",
        "σ_cal just after the updates of the last circuit by bearing sector, after a VOR shot and after a "
        "reflector shot, with the angle the station-reflector baseline subtends at the aircraft:",
        "",
        report.markdown_table(["bearing (°)", "subtended angle (°)", "after a VOR shot (°)",
                               "after a reflector shot (°)"], bb_rows),
        "",
        f"The 2-circuit value {nominal['at']:.4f}° is one sample of this saw-tooth; the sweep over start bearings "
        "in report.md shows the same from the other side. The subtended angle alone does not set it: after a "
        f"reflector shot σ_cal is {worst['after_target_deg']:.4f}° at {worst['from_deg']:.0f}-{worst['to_deg']:.0f}° "
        f"(baseline subtending {worst['subtended_deg']:.1f}°) and {best['after_target_deg']:.4f}° at "
        f"{best['from_deg']:.0f}-{best['to_deg']:.0f}° ({best['subtended_deg']:.1f}°).",
        "",
        "## Monte Carlo",
        "",
        f"{args.runs} sorties (seed {args.seed}) on linear truth (the error model with fixed gains) and on "
        "nonlinear truth (the live EKF on a mechanised INS, sensors from the true geometry); σ_cal at 2 circuits "
        "against the covariance analysis and its 99 % χ² band for that many runs:",
        "",
        report.markdown_table(["truth", "Monte Carlo σ (°)", "mean (°)", "covariance σ (°)", "99 % band (°)",
                               "inside", "diverged"],
                              [[m["truth"], f"{m['sigma_deg']:.4f}", f"{m['mean_deg']:+.4f}",
                                f"{m['covariance_deg']:.4f}", "{:.4f}-{:.4f}".format(*m["band_99_deg"]),
                                "yes" if m["band_99_deg"][0] <= m["sigma_deg"] <= m["band_99_deg"][1] else "**no**",
                                m["diverged"]] for m in mc]),
        "",
    ])


def variants_delta(n: dict, i: int) -> float:
    return n["variants"][i]["at"] - n["variants"][0]["at"]


if __name__ == "__main__":
    raise SystemExit(main())
