"""How wrong a filter's measurement noise R can be before the integrity window flags it.

    python scripts/integrity_sensitivity.py                     # 200 runs per case (a few minutes)
    python scripts/integrity_sensitivity.py --runs 100 --factors 0.4,1,2 --which range

The sensors are simulated with the shipped sigmas (range 5 m, resolver angles 3.5 mrad); each
filter is told sigma x factor for one of them (range, or both angles) and runs the live EKF on
nonlinear truth (sim.montecarlo.nonlinear_filter). After every shot with at least
NIS_WINDOW_MIN_SHOTS confirmed shots in the window, the joint NIS of the last ten shots
(vorcal_link.innovations) is tested as the pipeline tests it for every profile bin
(innovations.inconsistent: its two-sided NIS_WINDOW_P chi-square bounds, and the count of gated
components). Printed per filter and factor: the fraction of those
windows outside the bounds, the fraction of sorties with any, and the run-average joint NIS
over its degrees of freedom (1 for a filter whose R is right).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.montecarlo import _setup, sortie_epochs  # noqa: E402
from sim.sortie import simulate  # noqa: E402
from vorcal_link import config  # noqa: E402
from vorcal_link.estimator import ErrorStateFilter  # noqa: E402
from vorcal_link.filters import DESIGNS  # noqa: E402
from vorcal_link.innovations import NIS_WINDOW_MIN_SHOTS, inconsistent  # noqa: E402

KEYS = {"range": ("sensors.range_sigma_m",), "angles": ("sensors.azimuth_sigma_rad", "sensors.elevation_sigma_rad")}


def flagged(s_filter, design, data, Phi, Qd) -> tuple[np.ndarray, np.ndarray]:
    """(runs, shots) window outside its bounds (False where the window is not yet tested), and the
    window's NIS / dof there (nan where not tested)."""
    f = ErrorStateFilter(s_filter, design, runs=data.runs)
    out, ratio = [], []
    for m, k in enumerate(sortie_epochs(data)):
        f.propagate_with(Phi[m], Qd[m])
        f.update(data.z[:, m], data.lat[:, k], data.lon[:, k], data.alt[:, k], **data.shot_frame(m))
        stat = f.window.statistic()
        nis, dof, shots = stat
        tested = (shots >= NIS_WINDOW_MIN_SHOTS) & (dof > 0)
        out.append(inconsistent(f.window, s_filter.filter.gate_probability, stat))
        ratio.append(np.where(tested, nis / np.maximum(dof, 1), np.nan))
    return np.stack(out, 1), np.stack(ratio, 1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--factors", default="0.4,0.6,0.8,0.9,1,1.1,1.25,1.5,2",
                    help="sigma the filter is told, over the simulator's")
    ap.add_argument("--which", default="range,angles", help="range, angles or both (comma-separated)")
    ap.add_argument("--filters", default="20,12,10")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    s = config.load(overrides={"sim.seed": args.seed})
    designs = [DESIGNS[n] for n in args.filters.split(",")]
    setup, _ = _setup(s, designs, "nonlinear")  # Phi and Qd do not depend on the sensor sigmas
    data = simulate(s, args.runs, np.random.default_rng(args.seed), truth="nonlinear")
    assert data.target is None or not np.any(data.target), "one target only"
    rows = []
    print(f"{args.runs} runs, nonlinear truth, seed {args.seed}; the filter is told sigma x factor\n")
    print("| sensor | factor | filter | windows outside | sorties with any | mean NIS / dof |")
    print("|---|---|---|---|---|---|")
    for which in args.which.split(","):
        for factor in (float(v) for v in args.factors.split(",")):
            over = {k: _value(s, k) * factor for k in KEYS[which]}
            s_f = s.replace(**over)
            for d in designs:
                f = setup.filters[d.name]
                out, ratio = flagged(s_f, d, data, f["Phi"], f["Qd"])
                tested = np.isfinite(ratio)
                row = {"sensor": which, "factor": factor, "filter": d.name,
                       "windows_outside": float(out.sum() / tested.sum()),
                       "sorties_flagged": float(out.any(axis=1).mean()),
                       "nis_over_dof": float(np.nanmean(ratio))}
                rows.append(row)
                print(f"| {which} | {factor:g} | {d.name}-state | {100 * row['windows_outside']:.1f} % "
                      f"| {100 * row['sorties_flagged']:.0f} % | {row['nis_over_dof']:.2f} |", flush=True)
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0


def _value(s, key: str) -> float:
    section, name = key.split(".")
    return float(getattr(getattr(s, section), name))


if __name__ == "__main__":
    raise SystemExit(main())
