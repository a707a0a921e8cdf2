"""How much faster is `vorcal reduce`'s batched search than analysing each candidate alone?

On the nominal scenario, in one process, times:

  a) ``analysis.analyse`` on K 12-state candidates (noise treatment), one design at a time: the
     step-by-step covariance analysis the search is checked against (the brute force);
  b) ``reduction.intervals`` once plus ``reduction.evaluate`` on all 1287 12-state candidates;
  c) the whole search of ``vorcal reduce`` (10 and 12 states, three treatments, 4719 candidates);

and prints candidates per second of a) and b), their ratio, and what a) would take for c).
Run: ``python bench/bench_reduce.py [K]`` (default K = 8).
"""

from __future__ import annotations

import itertools
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from sim import trajectory  # noqa: E402
from vorcal_link import analysis, config, reduction  # noqa: E402


def main(k: int = 8) -> int:
    s = config.load()
    traj = trajectory.generate(s, dt=s.filter.step_s)
    names = reduction.markov_states(s)
    combos = list(itertools.combinations(range(len(names)), 5))
    masks = np.zeros((len(combos), len(names)), bool)
    for i, c in enumerate(combos):
        masks[i, list(c)] = True

    t0 = time.perf_counter()
    iv = reduction.intervals(s, traj)
    sc = reduction.evaluate(iv, masks, "noise")
    batched = time.perf_counter() - t0
    cands = reduction.candidates(iv, masks[:k], "noise", reduction.Scores(*(getattr(sc, f)[:k] for f in (
        "claimed_prior", "claimed_post", "true_prior", "true_post"))))

    t0 = time.perf_counter()
    diff = 0.0
    for i, c in enumerate(cands):
        r = analysis.analyse(s, traj, [c.design(f"c{i}")])[f"c{i}"]
        diff = max(diff, float(np.max(np.abs(r.cal_sigma_true_post_deg[iv.epochs] / c.true_post - 1))))
    brute = time.perf_counter() - t0

    t0 = time.perf_counter()
    total = 0
    for n in (10, 12):
        for t in ("noise", "consider", "drop"):
            total += len(reduction.search(iv, n, t)[0])
    search = time.perf_counter() - t0

    per_a, per_b = k / brute, len(combos) / batched
    print(f"a) step by step:  {k} candidates in {brute:.1f} s: {per_a:.2f} candidates/s")
    print(f"b) batched:       {len(combos)} candidates in {batched:.1f} s (model built once included): "
          f"{per_b:.0f} candidates/s")
    print(f"ratio b/a:        {per_b / per_a:.0f}x   (largest difference between them {diff:.1e})")
    print(f"c) full search:   {total} candidates in {search:.1f} s after the model "
          f"(step by step it would take about {total / per_a / 60:.0f} min)")
    print(f"load average:     {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(*(int(a) for a in sys.argv[1:])))
