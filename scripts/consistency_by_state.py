"""Where a filter's NEES excess comes from, state by state, with nonlinear truth (the shipped defaults).

    python scripts/consistency_by_state.py --runs 10000            # every filter, seed 1 (a few minutes)
    python scripts/consistency_by_state.py --runs 2000 --truth linear --filters 20

The full-state NEES of a run at an epoch is e^T P^-1 e; its run average is what
scripts/consistency_montecarlo.py bands. This script splits it and checks the truth against the
filter's model, with standard errors that respect the correlation of a run's errors from epoch
to epoch (each run's time average is one independent sample):

* NEES: each run's time average over the updates after the first; mean and standard error;
* e^2 / P per state: the same time average of each state's normalised squared error;
* bias: the largest |mean error| / sigma over the updates, times sqrt(runs) (a z-score: a
  few units is sampling, tens is a systematic error of the estimate);
* dynamics (filter-independent): the truth's own step between updates against the filter's
  model, r = x_m - Phi_m x_(m-1) with Phi_m the filter's 1 s transitions composed over the
  interval. A linear model that carries every term of the truth has E r^2 = Qd_m; what the
  model misses, E r^2 - Qd_m, is given as a share of the filter's prior variance P_prior, the
  part of the error it would leave unexplained at each update;
* measurement (filter-independent): z - h(x_true), the readings against the model's h at the
  true error state; its variance over R, per component, and its mean over its sigma (R each
  shot's own, the body-frame resolver noise mapped into the platform angles as the filter's is).

``--truth linear`` draws the INS errors from the linear model instead (sim.truth) but still
reads the sensors from the true geometry, so the two runs separate the mechanised INS from
the measurement side. ``--jacobian-at-truth range`` (or ``angles``, ``all``) runs each filter a
second time on the same draws with those rows of the laser Jacobian D taken at the true
position instead of the estimate (an oracle no real filter has): the paired change of the mean
errors is what the EKF's linearisation about its own estimate does to them. ``--filter-set
KEY=VALUE`` changes the scenario the filters run with, not the simulator's (e.g. the resolver
sigma they assume).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.montecarlo import CHUNK_RUNS, _setup, calibration_error_deg, nees, nonlinear_filter  # noqa: E402
from sim.sortie import simulate  # noqa: E402
from vorcal_link import config, model  # noqa: E402
from vorcal_link.estimator import ErrorStateFilter  # noqa: E402
from vorcal_link.filters import DESIGNS, filter_indices  # noqa: E402
from vorcal_link.measurements import Nav, TargetSight  # noqa: E402


class Moments:
    """Running sum and sum of squares over runs, for a mean and its standard error."""

    def __init__(self):
        self.n, self.s, self.ss = 0, 0.0, 0.0

    def add(self, v: np.ndarray) -> None:  # v (runs, ...)
        self.n += v.shape[0]
        self.s = self.s + v.sum(axis=0)
        self.ss = self.ss + (v**2).sum(axis=0)

    def mean(self) -> np.ndarray:
        return self.s / self.n

    def se(self) -> np.ndarray:
        return np.sqrt(np.maximum(self.ss / self.n - self.mean() ** 2, 0.0) / (self.n - 1))


ROWS = {"range": [0], "angles": [1, 2], "all": [0, 1, 2]}


class TruthJacobian:
    """A laser model whose Jacobian rows ``rows`` are taken at the true error state ``x_true``
    (set before each shot); everything else is the wrapped model's. Both ways the filter asks
    for D are covered: ``jacobian`` and ``linearise`` (h and D together, the update's)."""

    def __init__(self, sight: TargetSight, rows: list[int]):
        self.sight, self.rows, self.x_true = sight, rows, None

    def __getattr__(self, name):
        return getattr(self.sight, name)

    def _at_truth(self, D, nav):
        D = np.array(D)
        D[..., self.rows, :] = self.sight.jacobian(self.x_true, nav)[..., self.rows, :]
        return D

    def jacobian(self, x, nav):
        return self._at_truth(self.sight.jacobian(x, nav), nav)

    def linearise(self, x, nav):
        z_hat, D = self.sight.linearise(x, nav)
        return z_hat, self._at_truth(D, nav)


def oracle_filter(s, design, data, Phi, Qd, rows: list[int], x_true: np.ndarray) -> np.ndarray:
    """x_hat after each update (runs, M, n) of the live EKF with :class:`TruthJacobian`."""
    f = ErrorStateFilter(s, design, runs=data.runs)
    f.sights[0] = sight = TruthJacobian(f.sights[0], rows)
    out = np.empty((data.runs, len(data.epochs), f.n))
    for m, k in enumerate(data.epochs):
        f.propagate_with(Phi[m], Qd[m])
        sight.x_true = x_true[:, m]
        f.update(data.z[:, m], data.lat[:, k], data.lon[:, k], data.alt[:, k], **data.shot_frame(m))
        out[:, m] = f.x
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--truth", choices=("linear", "nonlinear"), default="nonlinear")
    ap.add_argument("--filters", default="20,12,10")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--filter-set", action="append", default=[], metavar="KEY=VALUE",
                    help="override for the filters' scenario only (repeatable)")
    ap.add_argument("--jacobian-at-truth", choices=tuple(ROWS), help="paired oracle run (see above)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    s = config.load(overrides={"sim.seed": args.seed})
    s_f = s.replace(**config.parse_set_options(args.filter_set)) if args.filter_set else s
    designs = [DESIGNS[n] for n in args.filters.split(",")]
    setup, cov = _setup(s, designs, "nonlinear")
    rng = np.random.default_rng(args.seed)
    sight = TargetSight.from_scenario(s)
    stats = {d.name: {"nees": Moments(), "e2P": Moments(), "e": Moments(), "P": Moments(), "cal": Moments(),
                      "e_oracle": Moments(), "cal_oracle": Moments()} for d in designs}
    sigma_cal = {d.name: cov[d.name].cal_sigma_true_post_deg for d in designs}  # at the epochs
    ref = setup.filters[designs[0].name]  # the dynamics check uses the first filter's model
    Phi, Qd = ref["Phi"], ref["Qd"]
    P_prior = cov[designs[0].name].claimed.prior
    dyn, meas = Moments(), Moments()
    t0 = time.perf_counter()
    for a in range(0, args.runs, CHUNK_RUNS):
        b = min(a + CHUNK_RUNS, args.runs)
        data = simulate(s, b - a, rng, truth=args.truth)
        x = data.x_true[:, setup.epochs]
        k = data.epochs
        # each shot's residual over the sigmas of the filter's own R there (body noise mapped)
        a = data.attitude[:, k]
        nav = Nav(data.lat[:, k], data.lon[:, k], data.alt[:, k], attitude=(a[..., 0], a[..., 1], a[..., 2]),
                  body_los=(data.body_az, data.body_el))
        sd = np.sqrt(np.diagonal(sight.covariance(nav), axis1=-2, axis2=-1))
        meas.add(sight.residual(data.z, sight.evaluate(x, nav)) / sd)
        xf = x @ ref["S"].T
        dyn.add(xf[:, 1:] - np.einsum("mij,rmj->rmi", Phi[1:], xf[:, :-1]))
        for d in designs:
            f = setup.filters[d.name]
            _, x_post, _, P_post, _ = nonlinear_filter(s_f, d, data, f["Phi"], f["Qd"])
            e = x @ f["S"].T - x_post
            P = np.diagonal(P_post, axis1=-2, axis2=-1)
            st = stats[d.name]
            st["nees"].add(nees(e, P_post)[:, 1:].mean(axis=1))
            st["e2P"].add((e**2 / P)[:, 1:].mean(axis=1))
            st["e"].add(e)
            st["P"].add(P)
            st["cal"].add(calibration_error_deg(e[..., :2], setup.bearing, setup.ground_range) / sigma_cal[d.name])
            if args.jacobian_at_truth:
                x_o = oracle_filter(s_f, d, data, f["Phi"], f["Qd"], ROWS[args.jacobian_at_truth], x)
                e_o = x @ f["S"].T - x_o
                st["e_oracle"].add(e_o)
                st["cal_oracle"].add(calibration_error_deg(e_o[..., :2], setup.bearing, setup.ground_range)
                                     / sigma_cal[d.name])
        print(f"runs {b}/{args.runs}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)

    out: dict = {"truth": args.truth, "runs": args.runs, "seed": args.seed, "filter_model": s.filter.model}
    print(f"{args.runs} runs, {args.truth} truth, seed {args.seed}, filter model {s.filter.model}, "
          f"reduced filters {s.filter.reduced_treatment}"
          + (f"; the filters run with {', '.join(args.filter_set)}" if args.filter_set else ""))
    for d in designs:
        st = stats[d.name]
        names = [model.state_space(s).names[i] for i in filter_indices(s, d)]
        n = len(names)
        m, se = float(st["nees"].mean()), float(st["nees"].se())
        bias = np.abs(st["e"].mean() / np.sqrt(st["P"].mean()))[1:].max(axis=0) * np.sqrt(args.runs)
        print(f"\n{d.name}-state filter: time-averaged NEES {m:.3f} ± {se:.3f} against {n} "
              f"({100 * (m / n - 1):+.2f} % ± {100 * se / n:.2f} %)")
        print("| state | e²/P, time average | ± | bias z-score (max over updates) |\n|---|---|---|---|")
        e2, e2se = st["e2P"].mean(), st["e2P"].se()
        for i, name in enumerate(names):
            print(f"| {name} | {e2[i]:.3f} | {e2se[i]:.3f} | {bias[i]:.1f} |")
        sig = np.sqrt(st["P"].mean())
        iz = names.index("eps_Z")
        cal_bias = st["cal"].mean()
        print(f"mean calibration error / sigma_cal at the end {cal_bias[-1]:+.3f} (± {st['cal'].se()[-1]:.3f}), "
              f"mean heading error eps_Z / sigma at the end {st['e'].mean()[-1, iz] / sig[-1, iz]:+.3f}")
        oracle = None
        if args.jacobian_at_truth:
            oracle = {"cal_end": float(st["cal_oracle"].mean()[-1]),
                      "eps_Z_end": float(st["e_oracle"].mean()[-1, iz] / sig[-1, iz])}
            print(f"  with the {args.jacobian_at_truth} Jacobian at the true position: "
                  f"{oracle['cal_end']:+.3f} and {oracle['eps_Z_end']:+.3f}")
        out[d.name] = {"cal_bias_end": float(cal_bias[-1]), "oracle": oracle,
                       "nees": m, "nees_se": se, "dof": n, "states": names, "e2P": e2.tolist(),
                       "e2P_se": e2se.tolist(), "bias_z": bias.tolist()}
    q = np.diagonal(Qd[1:], axis1=-2, axis2=-1)
    r2 = dyn.ss / dyn.n  # E r^2 per update and state
    pp = np.diagonal(P_prior[1:], axis1=-2, axis2=-1)
    ref_names = out[designs[0].name]["states"]
    print(f"\ndynamics, the truth's step between updates against the {designs[0].name}-state model "
          "(INS states): E r²/Qd, and (E r² - Qd)/P_prior, mean and largest over the updates")
    print("| state | E r² / Qd | (E r² - Qd) / P_prior, mean | largest |\n|---|---|---|---|")
    out["dynamics"] = {}
    for i, name in enumerate(ref_names[:7]):
        share = (r2[:, i] - q[:, i]) / pp[:, i]
        print(f"| {name} | {np.mean(r2[:, i] / q[:, i]):.3f} | {share.mean():.2e} | {share.max():.2e} |")
        out["dynamics"][name] = {"r2_over_Qd": float(np.mean(r2[:, i] / q[:, i])),
                                 "share_of_prior": float(share.mean()), "share_max": float(share.max())}
    mv = (meas.ss / meas.n).mean(axis=0)
    mm = meas.mean().mean(axis=0)
    se_v = np.sqrt(2.0 / (meas.n * len(setup.epochs)))
    print(f"\nmeasurement at the true error state, z - h(x_true): variance / R (± {se_v:.4f}), mean / sigma")
    for j, name in enumerate(sight.names):
        print(f"  {name}: {mv[j]:.4f}, {mm[j]:+.5f}")
    out["measurement"] = {"var_over_R": mv.tolist(), "mean_over_sigma": mm.tolist(), "var_se": se_v}
    if args.json:
        print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
