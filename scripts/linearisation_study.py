"""The paper's §6 (f) linearisation study: a systematic INS position error and the calibration.

    python scripts/linearisation_study.py                    # 1000 runs, offsets 0 50 200 1000 3000 m (minutes)
    python scripts/linearisation_study.py --runs 200 --offsets 0 50 --json

See sim/linearisation.py: the same nonlinear-truth sortie with every run's INS position displaced
by a constant offset (north and east each), the 20-state EKF on each, the runs paired. Printed
per offset: the mean and RMS over runs of the change of the calibration error against no offset
at 1.5 and 2 circuits, beside the filter's sigma_cal there, and the largest change after the
first update. `vorcal paper` runs the same study (its nonlinear run count) for its claims table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.linearisation import OFFSETS_M, offset_study  # noqa: E402
from vorcal_link.config import Scenario  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--offsets", type=float, nargs="+", default=list(OFFSETS_M),
                    help="systematic INS position errors, m (north and east each)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    s = Scenario().replace(**{"sim.seed": args.seed})
    rows = offset_study(s, args.runs, args.offsets, np.random.default_rng(args.seed))
    print(f"20-state EKF (filter model {s.filter.model}), nonlinear truth, {args.runs} paired runs, "
          f"seed {args.seed}; change of each run's calibration error against no offset (deg)")
    print("| systematic offset (m, N and E) | mean change at 1.5 / 2 circ. | RMS change at 1.5 / 2 circ. "
          "| largest change, any update after the first | σ_cal at 1.5 / 2 circ. | MC σ at 2 circ. |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['offset_m']:g} | {r['mean_change_1.5']:+.5f} / {r['mean_change_2']:+.5f} "
              f"| {r['rms_change_1.5']:.5f} / {r['rms_change_2']:.5f} | {r['max_abs_change']:.5f} "
              f"| {r['sigma_cal_1.5']:.3f} / {r['sigma_cal_2']:.3f} | {r['mc_sigma_2']:.3f} |")
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
