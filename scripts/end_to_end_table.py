"""The README's end-to-end table from seeded fault-free sorties: vorcal sim -> tlog -> vorcal process --truth.

    python scripts/end_to_end_table.py                  # 20 sorties, seeds 1..20 (several minutes)
    python scripts/end_to_end_table.py --sorties 5 --keep DIR

Each sortie is simulated to a tlog and processed by the commands a user runs, with the shipped
defaults; the report's JSON is read back. Per filter it prints the mean and the spread (sample
standard deviation over sorties) of: bins filled, sigma_cal at the end, the smoothed profile's
alignment, and the smoothed bins against the simulator's true station error (rms, mean sigma,
fraction within 3 sigma). Pooled over every bin of every sortie, a consistent profile has
(error / sigma) with unit rms: the table gives that rms and its 99 % band for the number of
sorties (chi-square with one degree of freedom per sortie: the bins of a sortie share most of
their error, the heading's, so they are not independent). It also counts filter resets (re-acquisitions
after repeated gating) and contradicted first fixes, which a fault-free sortie should not have, and
the bins the integrity test flagged inconsistent (a false alarm on a fault-free sortie).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.stats import chi2

ROOT = Path(__file__).resolve().parents[1]


def vorcal(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vorcal_link.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, check=False)


def one_sortie(seed: int, d: Path) -> dict:
    log = d / f"sortie{seed}.tlog"
    r = vorcal("sim", "--out", str(log), "--rate", "max", "--seed", str(seed))
    if r.returncode:
        raise SystemExit(f"sim seed {seed}: {r.stderr.strip()}")
    r = vorcal("process", str(log), "--truth", "--json", "--out", str(d / f"report{seed}"))
    if r.returncode:
        raise SystemExit(f"process seed {seed}: {r.stderr.strip()}")
    return json.loads(r.stdout)


def per_filter(doc: dict) -> dict[str, dict]:
    out = {}
    notices = doc["notices"]
    for name, f in doc["filters"].items():
        label = f"{name}-state filter"
        sm = f.get("bins_vs_truth_smoothed") or {}
        out[name] = {
            "bins": f["bins_filled"], "sigma_end": (f.get("status") or {}).get("sigma_cal_deg", np.nan),
            "alignment": (f.get("fit_smoothed") or {}).get("alignment_deg", np.nan),
            "rms": sm.get("rms_deg", np.nan), "mean_sigma": sm.get("mean_sigma_deg", np.nan),
            "within3": sm.get("within_3_sigma", np.nan), "z": sm.get("error_over_sigma", []),
            "z_filtered": (f.get("bins_vs_truth") or {}).get("error_over_sigma", []),
            "resets": sum(n["count"] for n in notices if n["text"].startswith(f"{label} re-acquiring")),
            "refixes": sum(n["count"] for n in notices
                           if n["text"].startswith(f"{label}: the next shot contradicted")),
            "inconsistent": (f.get("left_out_filtered") or {}).get("inconsistent", 0),
        }
    return out


def ms(values) -> str:
    v = np.asarray(values, float)
    return f"{v.mean():.3f} ± {v.std(ddof=1):.3f}" if len(v) > 1 else f"{v.mean():.3f}"


def z_band(n: int) -> tuple[float, float]:
    """99 % band of rms(z) for n independent N(0, 1) values. The bins of one sortie share most
    of their error (the heading's), so the band for the number of sorties is the honest one;
    the band for the number of bins is the narrowest it could be."""
    lo, hi = chi2.ppf([0.005, 0.995], n)
    return float(np.sqrt(lo / n)), float(np.sqrt(hi / n))


def table(results: list[dict[str, dict]]) -> str:
    names = list(results[0])
    lines = [f"Over {len(results)} seeded sorties (mean ± spread across sorties):", "",
             "| filter | bins | σ_cal at end (deg) | alignment (deg, true 0.5) "
             "| smoothed bins vs truth: rms / mean σ / within 3σ "
             "| pooled error/σ rms (99 % band for the sorties) | resets | refixes "
             "| bins flagged inconsistent (sorties with any) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name in names:
        rows = [r[name] for r in results]
        z = np.concatenate([r["z"] for r in rows])
        lo, hi = z_band(len(rows))
        zrms = float(np.sqrt(np.mean(z**2)))
        bins = np.array([r["bins"] for r in rows])
        lines.append(
            f"| {name}-state | {bins.mean():.1f} | {ms([r['sigma_end'] for r in rows])} "
            f"| {ms([r['alignment'] for r in rows])} | {ms([r['rms'] for r in rows])} / "
            f"{ms([r['mean_sigma'] for r in rows])} / {100 * np.mean([r['within3'] for r in rows]):.0f}% "
            f"| {zrms:.2f} ({lo:.2f}–{hi:.2f}) | {sum(r['resets'] for r in rows)} "
            f"| {sum(r['refixes'] for r in rows)} "
            f"| {sum(r['inconsistent'] for r in rows)} ({sum(r['inconsistent'] > 0 for r in rows)}) |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sorties", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--keep", metavar="DIR", help="keep the tlogs and reports here")
    ap.add_argument("--json", metavar="FILE", help="also write the per-sortie numbers as JSON")
    args = ap.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(args.keep) if args.keep else Path(tmp)
        d.mkdir(parents=True, exist_ok=True)
        for seed in range(args.first_seed, args.first_seed + args.sorties):
            results.append(per_filter(one_sortie(seed, d)))
            r20 = results[-1][next(iter(results[-1]))]
            print(f"seed {seed}: sigma_end {r20['sigma_end']:.3f}, smoothed rms {r20['rms']:.3f}, "
                  f"resets {r20['resets']}", file=sys.stderr, flush=True)
    print(table(results))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
