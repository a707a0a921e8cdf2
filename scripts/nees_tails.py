"""What carries a Monte-Carlo draw's full-state NEES away from its degrees of freedom (nonlinear truth).

    python scripts/nees_tails.py --runs 2000 --seeds 1                     # every filter, about 15 s
    python scripts/nees_tails.py --runs 10000 --seeds 1-6 --cache DIR      # six draws and their pool
    python scripts/nees_tails.py --runs 10000 --seeds 1-6 --cache DIR      # again: analysed from DIR
    python scripts/nees_tails.py --runs 10000 --seeds 1-16 --cache DIR --replay 17-100  # and the generator

The same draws as scripts/consistency_montecarlo.py (same seed, same chunks of runs, so the
first N runs of a 10,000-run draw are the N-run draw), through the same live EKF. For each filter
it keeps, per run and update epoch, the full-state NEES e^T P^-1 e after the update and its
additive split over the states, c_i = e_i (P^-1 e)_i (sum_i c_i = NEES, and E c_i = 1 for every
state of a consistent filter), and per run what could make it special: its initial errors z0 in
units of P0 (sum z0^2 ~ chi2(20) by construction), gated components, rejected fixes and
re-opened covariances. Per draw, and for all draws pooled, it prints:

* the fraction of epochs in the 99 % band (as McResult.fraction_inside) and the time-averaged
  NEES (each run's average over the updates after the first: one independent value per run);
* tails: the per-(run, epoch) NEES against chi2(dof) at upper-tail probabilities 1e-1 .. 1e-5
  (observed and expected counts) and its variance over runs against the 2 dof the band assumes;
* carriers: the time-averaged NEES of the runs grouped by what they had (a gated component, a
  rejected fix, initial errors beyond chi2(20)'s 99th percentile, the top 1 %), the top runs'
  share of the draw's mean, its correlation with the initial errors, and its split over the
  states;
* the time-averaged NEES adjusted for the draw's own sample of initial errors (control
  variates: E z0_i^2 = 1 exactly), which removes the part of a draw's mean that is only that
  sample;
* ``--jacobian-at-truth range`` (or ``angles``, ``all``): the same with those rows of the laser
  Jacobian taken at the true state, an oracle (scripts/consistency_by_state.py), to see what
  the EKF's linearisation about its own estimate contributes;
* ``--replay SEEDS``: the generator's initial errors alone for more seeds (no filter), as a
  check of the draws' own scatter;
* for the pool, the distribution of the fraction of epochs in band that a filter with exactly
  chi2(dof) NEES and the measured epoch-to-epoch correlation would give
  (:func:`band_fraction_null`), and the simultaneous 99 % band for all epochs at once.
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
sys.path.insert(0, str(Path(__file__).resolve().parent))

from consistency_by_state import ROWS, TruthJacobian  # noqa: E402

from sim.montecarlo import CHUNK_RUNS, _setup, nees_bounds, sortie_epochs  # noqa: E402
from sim.sortie import simulate  # noqa: E402
from vorcal_link import config, model  # noqa: E402
from vorcal_link.estimator import ErrorStateFilter  # noqa: E402
from vorcal_link.filters import DESIGNS, filter_indices  # noqa: E402

TAILS = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5)


def nees_split(e: np.ndarray, P: np.ndarray) -> np.ndarray:
    """c_i = e_i (P^-1 e)_i (..., n), so that sum_i c_i = e^T P^-1 e. P is scaled to a correlation
    matrix first (it spans 3 km to 1e-7 rad/s): with d = sqrt(diag P), P^-1 e = C^-1 (e/d) / d."""
    d = np.sqrt(np.diagonal(P, axis1=-2, axis2=-1))
    C = P / (d[..., :, None] * d[..., None, :])
    u = e / d
    return u * np.linalg.solve(C, u[..., None])[..., 0]


def run_filters(s, designs, runs: int, seed: int, oracle_rows: list[int] | None = None) -> dict:
    """Per-run arrays of every design over ``runs`` draws of ``seed`` (the Monte Carlo's chunks).
    ``oracle_rows``: those rows of the laser Jacobian taken at the true state (an oracle no filter
    has, scripts/consistency_by_state.py's TruthJacobian), to measure what the EKF's linearisation
    about its own estimate does on the same draws."""
    setup, _ = _setup(s, designs, "nonlinear")
    rng = np.random.default_rng(seed)
    sig0 = np.sqrt(np.diag(model.initial_covariance(s)))
    out: dict = {"z0": [], **{f"{d.name}_{k}": [] for d in designs for k in ("c", "gated", "rejected", "reopened")}}
    t0 = time.perf_counter()
    for a in range(0, runs, CHUNK_RUNS):
        b = min(a + CHUNK_RUNS, runs)
        data = simulate(s, b - a, rng, truth="nonlinear")
        assert data.gnss_epochs is None, "laser-only scenarios (the defaults)"
        epochs = sortie_epochs(data)
        out["z0"].append(data.x_true[:, 0] / sig0)
        for d in designs:
            f_ = setup.filters[d.name]
            f = ErrorStateFilter(s, d, runs=b - a)
            if oracle_rows is not None:
                f.sights[0] = TruthJacobian(f.sights[0], oracle_rows)
            c = np.empty((b - a, len(epochs), f.n))
            gated = np.zeros((b - a, len(epochs)), int)
            for m, k in enumerate(epochs):
                f.propagate_with(f_["Phi"][m], f_["Qd"][m])
                if oracle_rows is not None:
                    f.sights[0].x_true = data.x_true[:, k]
                acc = f.update(data.z[:, m], data.lat[:, k], data.lon[:, k], data.alt[:, k], **data.shot_frame(m))
                gated[:, m] = (~acc).sum(axis=1)
                c[:, m] = nees_split(data.x_true[:, k] @ f_["S"].T - f.x, f.P)
            out[f"{d.name}_c"].append(c)
            out[f"{d.name}_gated"].append(gated)
            out[f"{d.name}_rejected"].append(f.fixes_rejected.copy())
            out[f"{d.name}_reopened"].append(f.reacquired.copy())
        print(f"runs {b}/{runs}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    arrays = {k: np.concatenate(v) for k, v in out.items()}
    arrays["names"] = np.array(model.state_space(s).names)
    arrays["index"] = {d.name: np.array(filter_indices(s, d)) for d in designs}
    return arrays


GROUPS = {"position": ("dr_N", "dr_E"), "velocity": ("dv_N", "dv_E"), "attitude": ("eps_N", "eps_E", "eps_Z")}


def analyse(a: dict, name: str) -> dict:
    c = a[f"{name}_c"]  # (runs, M, n)
    runs, M, n = c.shape
    q = c.sum(axis=-1)  # NEES (runs, M)
    later = q[:, 1:]
    res: dict = {"filter": name, "runs": runs, "dof": n}
    lo, hi = nees_bounds(runs, n)
    res["in_band"] = float(np.mean((q.mean(axis=0) >= lo) & (q.mean(axis=0) <= hi)))  # as McResult.fraction_inside
    res["init_excess_pct"] = float(100 * ((a["z0"] ** 2).sum(axis=1).mean() / a["z0"].shape[1] - 1))
    # tails, pooled over the epochs after the first
    pooled = later.ravel()
    res["tails"] = [{"p": p, "threshold": float(chi2.isf(p, n)), "observed": int((pooled > chi2.isf(p, n)).sum()),
                     "runs": int((later > chi2.isf(p, n)).any(axis=1).sum()), "expected": p * pooled.size}
                    for p in TAILS]
    res["var_over_2dof"] = float(np.mean(later.var(axis=0, ddof=1)) / (2 * n))
    res["first_epoch"] = {"mean": float(q[:, 0].mean()), "se": float(q[:, 0].std(ddof=1) / np.sqrt(runs)),
                          "var_over_2dof": float(q[:, 0].var(ddof=1) / (2 * n))}
    # the draw's excess and who carries it
    avg = later.mean(axis=1)  # one independent value per run
    res["time_avg"] = {"mean": float(avg.mean()), "se": float(avg.std(ddof=1) / np.sqrt(runs)),
                       "excess_pct": float(100 * (avg.mean() / n - 1)),
                       "se_pct": float(100 * avg.std(ddof=1) / np.sqrt(runs) / n)}
    per_epoch = later.mean(axis=0)
    res["per_epoch_excess_pct"] = (100 * (per_epoch / n - 1)).tolist()
    # the correlation of the draw's per-epoch means: the time-average's variance against the per-epoch one
    res["mean_epoch_correlation"] = float((avg.var(ddof=1) * later.shape[1] - later.var(axis=0, ddof=1).mean())
                                          / (later.var(axis=0, ddof=1).mean() * (later.shape[1] - 1)))
    order = np.argsort(avg)[::-1]
    # what the top (bottom) k runs add to the draw's mean NEES, in % of dof
    res["top"] = {k: {"runs": order[:k].tolist(), "time_avg": avg[order[:k]].round(2).tolist(),
                      "share_pct_of_dof": float(100 * np.sum(avg[order[:k]] - n) / runs / n)} for k in (1, 10)}
    res["top"][100] = {"share_pct_of_dof": float(100 * np.sum(avg[order[:100]] - n) / runs / n)}
    res["bottom_100_share_pct_of_dof"] = float(100 * np.sum(avg[order[-100:]] - n) / runs / n)
    res["max_epoch_nees"] = float(q.max())
    # attributes
    z0 = a["z0"]
    init = (z0**2).sum(axis=1)
    groups = {
        "all": np.ones(runs, bool),
        "gated a component": a[f"{name}_gated"].sum(axis=1) > 0,
        "fix rejected": a[f"{name}_rejected"] > 0,
        "covariance re-opened": a[f"{name}_reopened"] > 0,
        "initial errors beyond chi2(20) 99 %": init > chi2.ppf(0.99, z0.shape[1]),
        "top 1 % by time average": np.isin(np.arange(runs), order[: max(1, runs // 100)]),
    }
    res["groups"] = {g: {"runs": int(sel.sum()), "time_avg": float(avg[sel].mean()) if sel.any() else None,
                         "share_pct_of_dof": float(100 * np.sum(avg[sel] - n) / runs / n)}
                     for g, sel in groups.items()}
    res["corr_init"] = float(np.corrcoef(init, avg)[0, 1])
    # runs that gated: their NEES before the first gated component against from it on
    g = a[f"{name}_gated"][:, 1:] > 0
    first = np.where(g.any(axis=1), g.argmax(axis=1), -1)
    sel = np.flatnonzero((first >= 1) & (first < later.shape[1] - 1))  # an update before it and one after
    before = [later[i, :first[i]].mean() for i in sel]
    after = [later[i, first[i]:].mean() for i in sel]
    res["gated_before_after"] = {"runs": len(sel), "before": float(np.mean(before)) if sel.size else None,
                                 "after": float(np.mean(after)) if sel.size else None}
    names = list(a["names"][a["index"][name]])
    # the split over states: time-averaged share, in % of dof
    per_run = c[:, 1:].mean(axis=1)  # (runs, n): each state's share, time-averaged per run
    members = {g: [names.index(x) for x in m] for g, m in GROUPS.items()}
    members["instruments, baro, range bias"] = [i for i in range(n) if not any(i in v for v in members.values())]
    res["split"] = {g: {"states": len(ix), "mean": float(per_run[:, ix].sum(axis=1).mean()),
                        "se": float(per_run[:, ix].sum(axis=1).std(ddof=1) / np.sqrt(runs))}
                    for g, ix in members.items()}
    res["split_states"] = {nm: [float(per_run[:, i].mean()), float(per_run[:, i].std(ddof=1) / np.sqrt(runs))]
                           for i, nm in enumerate(names)}
    # control variates: the initial errors z0_i^2 have mean exactly 1, so regressing the time average
    # on them and taking the fitted value at z0^2 = 1 removes the part of the draw's mean that is
    # only its sample of initial errors (an unbiased estimate of E NEES with a smaller standard error)
    X = z0**2 - 1.0
    Xc = X - X.mean(axis=0)
    beta, *_ = np.linalg.lstsq(Xc, avg - avg.mean(), rcond=None)
    adj = avg - X @ beta
    resid = avg - avg.mean() - Xc @ beta
    se_adj = float(resid.std(ddof=X.shape[1] + 1) / np.sqrt(runs))
    res["control_coefficients"] = dict(zip(list(a["names"]), beta.round(3).tolist(), strict=True))
    res["adjusted"] = {"mean": float(adj.mean()), "se": se_adj, "excess_pct": float(100 * (adj.mean() / n - 1)),
                       "se_pct": 100 * se_adj / n, "r2": float(1 - resid.var() / avg.var())}
    return res


def report(r: dict) -> str:
    n, runs = r["dof"], r["runs"]
    t = r["time_avg"]
    lines = [f"\n{r['filter']}-state filter, {runs} runs: time-averaged NEES {t['mean']:.3f} ± {t['se']:.3f} "
             f"({t['excess_pct']:+.2f} % ± {t['se_pct']:.2f} % of {n}); per-epoch variance over runs / 2 dof "
             f"{r['var_over_2dof']:.3f}; mean correlation of a run's NEES between epochs "
             f"{r['mean_epoch_correlation']:.2f}; first update's NEES {r['first_epoch']['mean']:.2f} ± "
             f"{r['first_epoch']['se']:.2f} (variance / 2 dof {r['first_epoch']['var_over_2dof']:.2f}); "
             f"epochs in the 99 % band {100 * r['in_band']:.0f} %; the initial errors' chi2(20), mean over "
             f"runs {r['init_excess_pct']:+.2f} % of 20",
             "| upper tail p | NEES above | observed (in how many runs) | expected |", "|---|---|---|---|"]
    lines += [f"| {x['p']:.0e} | {x['threshold']:.1f} | {x['observed']} ({x['runs']}) | {x['expected']:.1f} |"
              for x in r["tails"]]
    lines.append("| runs | time-averaged NEES | their share of the draw's mean, % of dof |\n|---|---|---|")
    lines += [f"| {g} | {v['runs']} | {v['time_avg']:.2f} | {v['share_pct_of_dof']:+.3f} |" if v["runs"]
              else f"| {g} | 0 | - | - |" for g, v in r["groups"].items()]
    top = r["top"]
    lines.append(f"the top 1, 10 and 100 runs by time average add {top[1]['share_pct_of_dof']:+.3f}, "
                 f"{top[10]['share_pct_of_dof']:+.3f} and {top[100]['share_pct_of_dof']:+.3f} % of dof to the mean, "
                 f"the bottom 100 {r['bottom_100_share_pct_of_dof']:+.3f} %; the largest NEES at any epoch "
                 f"{r['max_epoch_nees']:.0f} (the top 10 runs' averages {top[10]['time_avg']})")
    lines.append(f"correlation of the time average with the initial errors' chi2: {r['corr_init']:+.3f}")
    gb = r["gated_before_after"]
    if gb["runs"]:
        lines.append(f"the {gb['runs']} runs that gated (with an update before and after the first gated one): "
                     f"time-averaged NEES {gb['before']:.2f} before it, {gb['after']:.2f} from it on")
    lines.append("split of the time-averaged NEES over the states (sum = the mean; a consistent filter's "
                 "group has the mean of its state count): " + ", ".join(
                     f"{g} {v['mean']:.3f} ± {v['se']:.3f} (of {v['states']})" for g, v in r["split"].items()))
    lines.append("per state: " + ", ".join(f"{k} {m:.3f}±{e:.3f}" for k, (m, e) in r["split_states"].items()))
    top_beta = sorted(r["control_coefficients"].items(), key=lambda kv: -abs(kv[1]))[:8]
    lines.append("control coefficients (NEES per unit of z0², largest): "
                 + ", ".join(f"{k} {v:.2f}" for k, v in top_beta))
    ad = r["adjusted"]
    lines.append(f"time-averaged NEES adjusted for the draw's initial errors (control variates, R² "
                 f"{ad['r2']:.2f}): {ad['mean']:.3f} ± {ad['se']:.3f} "
                 f"({ad['excess_pct']:+.2f} % ± {ad['se_pct']:.2f} %)")
    pe = np.array(r["per_epoch_excess_pct"])
    lines.append(f"per-epoch mean NEES excess, % of dof, epochs 2..: min {pe.min():+.2f}, max {pe.max():+.2f}, "
                 f"mean {pe.mean():+.2f}, spread about the mean {pe.std():.2f}")
    return "\n".join(lines)


def load_or_run(seed: int, runs: int, names: list[str], cache: Path | None, oracle: str | None = None) -> dict:
    """The per-run arrays of one draw, from ``cache`` if it has them (same seed, runs, filters, oracle)."""
    tag = "" if oracle is None else f"_truthjac-{oracle}"
    path = None if cache is None else cache / f"nees_seed{seed}_runs{runs}_{'-'.join(names)}{tag}.npz"
    if path is not None and path.exists():
        z = np.load(path, allow_pickle=True)
        a = {k: z[k] for k in z.files}
        a["index"] = a["index"].item()
        return a
    s = config.load(overrides={"sim.seed": seed})
    a = run_filters(s, [DESIGNS[n] for n in names], runs, seed, None if oracle is None else ROWS[oracle])
    if path is not None:
        cache.mkdir(parents=True, exist_ok=True)
        np.savez(path, **a)
    return a


def pool(draws: list[dict], names: list[str]) -> dict:
    """The draws' runs as one sample (independent seeds: independent runs)."""
    keys = ["z0"] + [f"{n}_{k}" for n in names for k in ("c", "gated", "rejected", "reopened")]
    a = {k: np.concatenate([d[k] for d in draws]) for k in keys}
    a["names"], a["index"] = draws[0]["names"], draws[0]["index"]
    return a


def nees_correlation(q: np.ndarray) -> np.ndarray:
    """(M, M) correlation of a run's NEES q (runs, M) between the update epochs, over the runs."""
    return np.corrcoef(q, rowvar=False)


def band_fraction_null(C: np.ndarray, draws: int, rng: np.random.Generator, p: float = 0.99,
                       shift: float = 0.0) -> dict:
    """The fraction of epochs whose run-average NEES is inside its two-sided ``p`` band, for a
    filter whose NEES at every epoch is exactly chi2(dof) and correlated from epoch to epoch by C.

    The run average of N independent runs is Gaussian to within the CLT (N >= 1000), with the
    correlation C of a single run's NEES; taking its marginals exactly chi2(N dof) / N (Gaussian
    copula), an epoch is inside the band iff its z-score is: |z_m| <= Phi^-1((1 + p) / 2), with
    z ~ N(0, C). So the fraction's distribution needs only C, not N or the dof. Also the
    simultaneous band: the 99th percentile of max_m |z_m|, which a consistent filter exceeds in
    1 % of draws. ``shift`` (in units of an epoch's standard deviation) moves every epoch's mean,
    as a filter whose NEES is that much too large would (then the distribution depends on N).
    """
    from scipy.stats import norm

    M = len(C)
    L = np.linalg.cholesky(C + 1e-12 * np.eye(M))
    z = rng.standard_normal((draws, M)) @ L.T + shift
    frac = np.mean(np.abs(z) <= norm.ppf((1 + p) / 2), axis=1)
    return {"epochs": M, "mean_corr": float((C.sum() - M) / (M * (M - 1))),
            "p_below_95": float(np.mean(frac < 0.95)), "p_all_inside": float(np.mean(frac == 1.0)),
            "fraction_quantiles": {f"{x:g}": float(np.quantile(frac, x)) for x in (0.01, 0.05, 0.1, 0.5)},
            "simultaneous_z99": float(np.quantile(np.abs(z).max(axis=1), 0.99))}


def draw_z(q: np.ndarray, n: int) -> tuple[np.ndarray, float]:
    """Per-epoch z-scores of a draw's run-average NEES, q (runs, M) of n dof, through the exact
    chi2(N n) / N marginal (so |z| <= 2.576 is the Monte Carlo's 99 % band), and the z-score of
    its time average over the epochs after the first, against its own standard error."""
    from scipy.stats import norm

    runs = q.shape[0]
    z = norm.ppf(chi2.cdf(q.mean(axis=0) * runs, runs * n))
    avg = q[:, 1:].mean(axis=1)
    return z, float((avg.mean() - n) / (avg.std(ddof=1) / np.sqrt(runs)))


def replay_initial_errors(s, seed: int, runs: int) -> np.ndarray:
    """The initial errors z0 (runs, 20) of one draw, by replaying the generator in
    :func:`sim.sortie.simulate`'s order (per chunk: z0, the Markov noise, the range noise and
    outlier flags, the resolver noise) without flying or filtering anything: a check of the
    generator alone, over many more seeds than the filters can be run on."""
    from sim.trajectory import generate
    from vorcal_link import analysis

    traj = generate(s, s.filter.step_s)
    K, M = len(traj) - 1, int(analysis.measurement_schedule(s, traj).sum())
    n, markov = model.state_space(s).n, len(model.markov_parameters(s)[0])
    rng = np.random.default_rng(seed)
    out = []
    for a in range(0, runs, CHUNK_RUNS):
        r = min(a + CHUNK_RUNS, runs) - a
        out.append(rng.standard_normal((r, n)))
        rng.standard_normal((K, r, markov))
        rng.uniform(-1, 1, (r, M)), rng.uniform(-1, 1, (r, M)), rng.random((r, M))
        rng.normal(0, 1, (r, M)), rng.normal(0, 1, (r, M))
    return np.concatenate(out)


def generator_check(seeds: list[int], runs: int, cached: dict[int, dict]) -> dict:
    """sum over states of ((mean z0_i^2 - 1) / sqrt(2 / N))^2 per draw, chi2(states) for a good
    generator; the replay must equal every cached draw's own z0."""
    s = config.load()
    stats = []
    for sd in seeds:
        z0 = replay_initial_errors(s, sd, runs)
        if sd in cached and not np.allclose(z0, cached[sd]["z0"], rtol=0, atol=1e-9):  # x_true[0] via the INS
            raise SystemExit(f"the replay of seed {sd} differs from its Monte Carlo: simulate's draw order changed")
        stats.append(float(np.sum((np.mean(z0**2, axis=0) - 1) ** 2 / (2 / runs))))
    dof = z0.shape[1] * len(seeds)
    return {"seeds": seeds, "chi2": stats, "sum": float(sum(stats)), "dof": dof, "p": float(chi2.sf(sum(stats), dof))}


def parse_seeds(text: str) -> list[int]:
    """1,2,5 or 1-6."""
    if "-" in text:
        a, b = (int(x) for x in text.split("-"))
        return list(range(a, b + 1))
    return [int(x) for x in text.split(",")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2000, help="runs per draw")
    ap.add_argument("--seeds", default="1", help="draws to run, e.g. 1,2,3 or 1-6 (pooled when more than one)")
    ap.add_argument("--filters", default="20,12,10")
    ap.add_argument("--cache", type=Path, help="keep (and reuse) each draw's per-run arrays in this directory")
    ap.add_argument("--detail", action="store_true", help="the full report of every draw, not only the pool's")
    ap.add_argument("--jacobian-at-truth", choices=tuple(ROWS),
                    help="run the filters with those laser Jacobian rows at the true state (an oracle)")
    ap.add_argument("--replay", metavar="SEEDS", help="also replay these seeds' initial errors alone (e.g. 17-100)")
    ap.add_argument("--null-draws", type=int, default=200_000, help="simulated draws of the band fraction")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    names = args.filters.split(",")
    seeds = parse_seeds(args.seeds)
    draws = [load_or_run(sd, args.runs, names, args.cache, args.jacobian_at_truth) for sd in seeds]
    out: dict = {"runs": args.runs, "seeds": seeds, "draws": {}, "null": {}}
    print(f"nonlinear truth, {args.runs} runs per draw, seeds {seeds}" + (
        f"; the laser's {args.jacobian_at_truth} Jacobian rows at the true state (oracle)"
        if args.jacobian_at_truth else ""))
    print("\n| seed | filter | epochs in 99 % band | time-averaged NEES − dof | z | initial errors' chi2 − 20 "
          "| adjusted for them | largest NEES at an epoch | the top 10 runs' share | updates out of band (from 0) |\n"
          "|---|---|---|---|---|---|---|---|---|---|")
    for sd, a in zip(seeds, draws, strict=True):
        for n in names:
            r = analyse(a, n)
            z, zt = draw_z(a[f"{n}_c"].sum(axis=-1), r["dof"])
            outside = np.flatnonzero(np.abs(z) > 2.5758).tolist()  # updates out of the 99 % band, from 0
            se0 = 100 * np.sqrt(2 / (r["runs"] * a["z0"].shape[1]))
            t, ad = r["time_avg"], r["adjusted"]
            print(f"| {sd} | {n}-state | {100 * r['in_band']:.0f} % | {t['excess_pct']:+.2f} % ± {t['se_pct']:.2f} % "
                  f"| {zt:+.1f} | {r['init_excess_pct']:+.2f} % ± {se0:.2f} % "
                  f"| {ad['excess_pct']:+.2f} % ± {ad['se_pct']:.2f} % | {r['max_epoch_nees']:.0f} "
                  f"| {r['top'][10]['share_pct_of_dof']:+.3f} % | {', '.join(map(str, outside)) or '-'} |")
            out["draws"].setdefault(sd, {})[n] = r
            if args.detail:
                print(report(r))
    pooled = pool(draws, names) if len(draws) > 1 else draws[0]
    rng = np.random.default_rng(12345)
    for n in names:
        r = analyse(pooled, n)
        print(f"\npooled, {r['runs']} runs:" + report(r))
        adj = [out["draws"][sd][n]["adjusted"] for sd in seeds]
        m = np.array([x["excess_pct"] for x in adj])
        se = np.array([x["se_pct"] for x in adj])
        w = 1 / se**2
        mean = float(np.sum(w * m) / w.sum())
        scatter = float(np.sum(w * (m - mean) ** 2))
        raw = np.array([out["draws"][sd][n]["time_avg"]["excess_pct"] for sd in seeds])
        raw_se = np.array([out["draws"][sd][n]["time_avg"]["se_pct"] for sd in seeds])
        raw_w = 1 / raw_se**2
        raw_mean = float(np.sum(raw_w * raw) / raw_w.sum())
        raw_scatter = float(np.sum(raw_w * (raw - raw_mean) ** 2))
        if len(seeds) > 1:
            print(f"between draws: the time-averaged NEES excess {raw_mean:+.3f} % (χ² of its scatter "
                  f"{raw_scatter:.1f} on {len(seeds) - 1} dof, p {chi2.sf(raw_scatter, len(seeds) - 1):.2f}); "
                  f"adjusted for the initial errors {mean:+.3f} % ± {1 / np.sqrt(w.sum()):.3f} % (χ² "
                  f"{scatter:.1f} on {len(seeds) - 1} dof, p {chi2.sf(scatter, len(seeds) - 1):.2f})")
        nl = band_fraction_null(nees_correlation(pooled[f"{n}_c"].sum(axis=-1)), args.null_draws, rng)
        out["null"][n] = nl
        shift = (mean / 100 * r["dof"]) / np.sqrt(2 * r["dof"] / args.runs)
        shifted = band_fraction_null(nees_correlation(pooled[f"{n}_c"].sum(axis=-1)), args.null_draws, rng,
                                     shift=shift)
        nl["p_below_95_at_adjusted_excess"] = shifted["p_below_95"]
        zs = [draw_z(a[f"{n}_c"].sum(axis=-1), r["dof"])[0] for a in draws]
        zmax = [float(np.abs(z).max()) for z in zs]
        print(f"a filter with exactly chi2({r['dof']}) NEES at every epoch and this epoch-to-epoch correlation "
              f"(mean {nl['mean_corr']:.2f} over {nl['epochs']} epochs), {args.null_draws} simulated draws of any "
              f"number of runs: fraction of epochs in the 99 % band below 95 % in {100 * nl['p_below_95']:.1f} % "
              f"of draws, all epochs in band in {100 * nl['p_all_inside']:.1f} %; the fraction's 1, 5, 10, 50 % "
              f"quantiles {', '.join(f'{100 * v:.0f} %' for v in nl['fraction_quantiles'].values())}; "
              f"simultaneous 99 % band |z| <= {nl['simultaneous_z99']:.2f}: the draws' largest |z| "
              f"{', '.join(f'{v:.2f}' for v in zmax)}")
        print(f"with the pooled adjusted excess ({mean:+.3f} % of dof, {shift:.2f} of an epoch's sigma at "
              f"{args.runs} runs) the fraction falls below 95 % in {100 * shifted['p_below_95']:.1f} % of draws; "
              f"observed in {sum(out['draws'][sd][n]['in_band'] < 0.95 for sd in seeds)} of {len(seeds)}")
    for label, chosen in (("the draws", seeds), ("replayed", parse_seeds(args.replay) if args.replay else [])):
        if chosen:
            g = generator_check(chosen, args.runs, dict(zip(seeds, draws, strict=True)))
            out[f"generator_{label}"] = g
            print(f"\ngenerator, {label} (seeds {chosen[0]}..{chosen[-1]}): per-state means of z0², χ² {g['sum']:.0f} "
                  f"on {g['dof']} dof, p {g['p']:.3f}")
    if args.json:
        print(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
