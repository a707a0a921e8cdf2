"""Monte-Carlo consistency of the shipped defaults: every filter, linear and nonlinear truth.

    python scripts/consistency_montecarlo.py                 # 10,000 runs each (about 10 min)
    python scripts/consistency_montecarlo.py --runs 1000 --truth nonlinear
    python scripts/consistency_montecarlo.py --truth linear --seeds 1-200   # how often each criterion holds

For each truth and filter, with every run counted (none is dropped as diverged):

* diverged: runs whose position NEES after some update (from the second on) exceeds
  chi2(2) at 1 - 1e-6 (McResult.diverged);
* full-state NEES: the fraction of update epochs whose run-average NEES of all the states the
  filter carries lies inside its two-sided 99 % chi-square band;
* sigma: the fraction of epochs (after the first update) whose Monte-Carlo sample variance of
  the calibration error is inside the two-sided 99 % chi-square band of the covariance
  analysis's true sigma (the sampling band of N runs), whether every epoch is inside its
  simultaneous band (each epoch's at 1 - 0.01 / M, so that a consistent filter leaves it in at
  most 1 % of draws however its epochs are correlated: "along the whole sortie"), and the
  largest MC / covariance ratio;
* gated: innovation components rejected, over all runs and epochs;
* what the full-state NEES fraction means: a run's NEES is correlated from update to update,
  so one draw moves every epoch together and the fraction of epochs in band is one sample.
  The time-averaged NEES (each run's average over the updates after the first, one independent
  value per run) against its own standard error; the chance that a filter whose NEES is exactly
  chi2(dof), correlated as this draw's, puts fewer than 95 % of the epochs in band; and the
  draw's largest per-epoch |z| against the simultaneous 99 % limit, which such a filter exceeds
  in 1 % of draws (scripts/nees_tails.py, band_fraction_null; docs/FILTERS.md).

Prints a Markdown table (the one in docs/FILTERS.md) and, with --json, the numbers.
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

from sim.montecarlo import run_montecarlo  # noqa: E402
from vorcal_link import config  # noqa: E402
from vorcal_link.filters import DESIGNS  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from nees_tails import band_fraction_null, draw_z, nees_correlation  # noqa: E402

NULL_DRAWS = 100_000


def sigma_inside(err: np.ndarray, sigma: np.ndarray, p: float = 0.99) -> np.ndarray:
    """sum(e^2) / sigma^2 ~ chi2(N) per epoch for N zero-mean runs: inside the two-sided p band?"""
    n = err.shape[0]
    stat = np.sum(err**2, axis=0) / sigma**2
    lo, hi = chi2.ppf([(1 - p) / 2, (1 + p) / 2], n)
    return (stat >= lo) & (stat <= hi)


def row(truth: str, r) -> dict:
    m = slice(1, None)  # the first update starts from the 3 km prior
    ratio = r.std_post_deg[m] / r.cov_true_post_deg[m]
    return {
        "truth": truth, "filter": r.name, "runs": r.runs, "states": r.n,
        "diverged": int(r.diverged.sum()),
        "full_nees_inside": r.fraction_inside("full_post"), "pos_nees_inside": r.fraction_inside("pos_post"),
        "sigma_inside": float(sigma_inside(r.err_post_deg[:, m], r.cov_true_post_deg[m]).mean()),
        "sigma_all_inside_simultaneous": bool(sigma_inside(r.err_post_deg[:, m], r.cov_true_post_deg[m],
                                                           1 - 0.01 / len(r.cov_true_post_deg[m])).all()),
        "sigma_ratio_max": float(ratio.max()), "sigma_ratio_mean": float(ratio.mean()),
        "claimed_over_true_min": float((r.cov_claimed_post_deg[m] / r.cov_true_post_deg[m]).min()),
        "gated": int(r.gated.sum()),
        **null_columns(r),
    }


def null_columns(r) -> dict:
    """The time-averaged NEES and what a consistent filter with this draw's epoch-to-epoch
    correlation would give (see the module docstring)."""
    q = r.nees_full_post
    z, z_avg = draw_z(q, r.n)
    avg = q[:, 1:].mean(axis=1)
    null = band_fraction_null(nees_correlation(q), NULL_DRAWS, np.random.default_rng(0))
    return {"time_avg_excess_pct": float(100 * (avg.mean() / r.n - 1)),
            "time_avg_se_pct": float(100 * avg.std(ddof=1) / np.sqrt(len(avg)) / r.n), "time_avg_z": z_avg,
            "consistent_below_95": null["p_below_95"], "max_abs_z": float(np.abs(z).max()),
            "simultaneous_z99": null["simultaneous_z99"]}


def markdown(rows: list[dict]) -> str:
    out = ["| seed | truth | filter | runs | diverged | full-state NEES in its 99 % band | MC σ in its 99 % band "
           "| MC σ / covariance σ, mean (max) | gated | time-averaged NEES − dof | a consistent filter below 95 % "
           "| largest epoch |z| (99 % simultaneous limit) |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['seed']} | {r['truth']} | {r['filter']}-state | {r['runs']} | {r['diverged']} "
                   f"| {100 * r['full_nees_inside']:.0f} % of epochs | {100 * r['sigma_inside']:.0f} % of epochs "
                   f"| {r['sigma_ratio_mean']:.3f} ({r['sigma_ratio_max']:.3f}) | {r['gated']} "
                   f"| {r['time_avg_excess_pct']:+.2f} % ± {r['time_avg_se_pct']:.2f} % "
                   f"| {100 * r['consistent_below_95']:.1f} % of draws "
                   f"| {r['max_abs_z']:.2f} ({r['simultaneous_z99']:.2f}) |")
    return "\n".join(out)


def criteria_summary(rows: list[dict]) -> str:
    """Per truth and filter over several draws: how many met each criterion."""
    out = ["| truth | filter | draws | full-state NEES ≥ 95 % of epochs in band | a consistent filter's rate "
           "| every epoch in the simultaneous 99 % band | time-averaged NEES within 2.58 σ "
           "| MC σ: every epoch in its simultaneous 99 % band |",
           "|---|---|---|---|---|---|---|---|"]
    for key in dict.fromkeys((r["truth"], r["filter"]) for r in rows):
        rs = [r for r in rows if (r["truth"], r["filter"]) == key]
        met = sum(r["full_nees_inside"] >= 0.95 for r in rs)
        rate = float(np.mean([r["consistent_below_95"] for r in rs]))
        simul = sum(r["max_abs_z"] <= r["simultaneous_z99"] for r in rs)
        avg = sum(abs(r["time_avg_z"]) <= 2.5758 for r in rs)
        sig = sum(r["sigma_all_inside_simultaneous"] for r in rs)
        out.append(f"| {key[0]} | {key[1]}-state | {len(rs)} | {met} | misses in {100 * rate:.1f} % of draws "
                   f"| {simul} | {avg} | {sig} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--truth", choices=("linear", "nonlinear", "both"), default="both")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--seeds", metavar="A-B", help="several draws (e.g. 1-100): every row, then how many met each "
                    "criterion")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.seeds:
        a, _, b = args.seeds.partition("-")
        seeds = list(range(int(a), int(b or a) + 1))
    else:
        seeds = [args.seed]
    rows = []
    for seed in seeds:
        s = config.load(overrides={"sim.seed": seed})
        for truth in (("linear", "nonlinear") if args.truth == "both" else (args.truth,)):
            t0 = time.perf_counter()
            res = run_montecarlo(s, args.runs, truth, list(DESIGNS.values()))
            print(f"{truth}, seed {seed}: {args.runs} runs in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
            rows += [{"seed": seed, **row(truth, r)} for r in res.values()]
    print(f"filter model {s.filter.model}, truth model {s.truth.model}, reduced filters "
          f"{s.filter.reduced_treatment}, seed{'s' if len(seeds) > 1 else ''} {args.seeds or args.seed}")
    print(markdown(rows))
    if len(seeds) > 1:
        print()
        print(criteria_summary(rows))
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
