"""``vorcal reduce``: the best N-state filter for a scenario, and saving it as a named filter."""

from __future__ import annotations

import argparse
import os
import re
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from .. import analysis, config, plotworker, reduction, report
from ..errors import UsageError
from ..filters import DESIGNS, INS, TREATMENTS, label
from . import common
from .montecarlo import ProgressBar

HELP = "find the best N-state reduced filter: subsets of the Markov states ranked by true sigma_cal"


def add_arguments(p: argparse.ArgumentParser) -> None:
    common.add_scenario_options(p)
    p.add_argument("--states", default="10,12", metavar="N[,N...]",
                   help="filter sizes to search, 7 (INS only) to all the scenario's states (default 10,12)")
    p.add_argument("--treatments", default=",".join(TREATMENTS), metavar="T[,T...]",
                   help="what the filter does with the states it drops: noise, consider, drop (default all three)")
    p.add_argument("--rank-by", choices=tuple(reduction.RANKINGS), default="max",
                   help="true sigma_cal after the updates: max over circuit 2 (default), RMS over the sortie, "
                        "or at the end")
    p.add_argument("--top", type=int, default=5, metavar="K", help="picks listed per size (default 5)")
    p.add_argument("--tune", action="store_true",
                   help="also tune the added-noise scale of the best noise picks so that they claim at least "
                        "their true sigma at every update (a consistent reduced filter)")
    p.add_argument("--plot", type=int, default=3, metavar="K",
                   help="best picks drawn against the 20-state filter in reduce_N.png (default 3)")
    p.add_argument("--exhaustive-limit", type=int, default=reduction.EXHAUSTIVE_LIMIT, metavar="COUNT",
                   help="evaluate every subset up to this many, else greedy elimination and swaps "
                        f"(default {reduction.EXHAUSTIVE_LIMIT})")
    p.add_argument("--target-pct", type=float, default=3.0, metavar="PCT",
                   help="how close to the 20-state filter's true sigma a pick should come (default 3)")
    p.add_argument("--out", metavar="DIR", help="output directory (default: reduce-out)")
    p.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    p.add_argument("--save", metavar="NAME",
                   help="write the best pick (with --tune: the best consistent one) as [filters.NAME] into the "
                        "--scenario file, or into --save-to FILE; then --filters 20,NAME runs it")
    p.add_argument("--save-to", metavar="FILE", help="with --save: the TOML to write (default: the --scenario file, "
                                                     "else filters.toml); a new file gets the --set overrides too")
    p.add_argument("--force", action="store_true", help="with --save: replace a [filters.NAME] the file already has")


def _sizes(text: str, s) -> list[int]:
    out = []
    top = len(INS) + len(reduction.markov_states(s))
    for part in (p.strip() for p in text.split(",") if p.strip()):
        if not part.isdigit() or not len(INS) <= int(part) <= top:
            raise UsageError(f"--states: expected filter sizes from {len(INS)} to {top}, got {part!r}")
        out.append(int(part))
    if not out:
        raise UsageError("--states: no size given")
    return list(dict.fromkeys(out))


def _treatments(text: str) -> list[str]:
    out = [p.strip() for p in text.split(",") if p.strip()]
    bad = [t for t in out if t not in TREATMENTS]
    if bad or not out:
        raise UsageError(f"--treatments: choose from {', '.join(TREATMENTS)}, got {text!r}")
    return list(dict.fromkeys(out))


def run(args: argparse.Namespace) -> int:
    from sim import trajectory  # the nominal orbit; the core takes any trajectory

    s = common.scenario_from(args)
    sizes, treatments = _sizes(args.states, s), _treatments(args.treatments)
    if args.top < 1 or args.plot < 0 or args.exhaustive_limit < 0:
        raise UsageError("--top must be at least 1, --plot and --exhaustive-limit not negative")
    target_file = _check_save(args, sizes) if args.save else None
    out = common.out_dir(args.out, "reduce-out")
    bar = ProgressBar(label="reduce")
    timings: dict[str, float] = {}
    try:
        bar(0.0, "composing the model between updates")
        t0 = time.perf_counter()
        traj = trajectory.generate(s, dt=s.filter.step_s)
        iv = reduction.intervals(s, traj)
        timings["model_s"] = time.perf_counter() - t0
        full = np.ones((1, len(iv.names)), bool)
        ref = reduction.candidates(iv, full, "noise", reduction.evaluate(iv, full, "noise"))[0]
        results = {}
        steps = len(sizes) * len(treatments)
        for i, n in enumerate(sizes):
            t0 = time.perf_counter()
            results[n] = _search_size(iv, n, treatments, args, lambda f, w, i=i: bar(
                (i * len(treatments) + f) / steps, w))
            timings[f"search_{n}_s"] = time.perf_counter() - t0
    finally:
        bar.close()
    _, window = reduction.ranking_window(iv)
    checks = {n: _plot_and_check(s, traj, iv, ref, r, args.plot, out / f"reduce_{n}.png", window)
              for n, r in results.items()}
    doc = _document(s, window, ref, results, checks, timings, args.target_pct, args.top, args.rank_by)
    report.write_json(out / "reduce.json", doc)
    if args.json:
        print(report.dumps(doc))
    else:
        print(_format(doc, args.top))
    for n, r in results.items():
        common.status(f"reduce: {n} states: {'; '.join(f'{t} {h}' for t, h in r['how'].items())}")
    common.status(f"reduce: model {timings['model_s']:.1f} s, "
                  + ", ".join(f"{n}-state search {timings[f'search_{n}_s']:.1f} s" for n in sizes)
                  + f"; wrote {out}/reduce.json" + (" and reduce_N.png" if args.plot else ""))
    if target_file is not None:
        pick = _save_pick(results[sizes[0]], args.tune, reduction.RANKINGS[args.rank_by])
        note = (f"vorcal reduce: {pick.n} states, true sigma_cal {pick.true_max:.3f} deg max over {window} "
                f"(20-state {ref.true_max:.3f}), claimed/true at least {pick.min_claimed_over_true:.2f}")
        _save(target_file, args.save, pick, note, args.force, args.overrides, args.scenario)
        if not pick.consistent:
            common.status(f"reduce: warning: [filters.{args.save}] claims less than it achieves (claimed/true "
                          f"{pick.min_claimed_over_true:.2f} at {pick.worst_circuits:.2f} circuits); --tune or "
                          "--treatments consider give a consistent pick")
        common.status(f"reduce: saved [filters.{args.save}] ({pick.treatment}, keeps {' '.join(pick.keep) or '-'}) "
                      f"to {target_file}; run it with --scenario {target_file} --filters 20,{args.save}")
    return 0


def _search_size(iv, n: int, treatments: list[str], args, tick) -> dict[str, Any]:
    key = reduction.RANKINGS[args.rank_by]
    ranked, how = [], {}
    for j, t in enumerate(treatments):
        found, how[t] = reduction.search(iv, n, t, args.exhaustive_limit,
                                         lambda f, w, j=j: tick(j + f, w), key)
        ranked += found
    ranked.sort(key=key)
    tuned = []
    if args.tune and "noise" in treatments:
        tuned = reduction.tune_noise(iv, [c for c in ranked if c.treatment == "noise"][:args.top])
    return {"ranked": ranked, "how": how, "tuned": sorted(tuned, key=key),
            "drop_one": _drop_one(iv, treatments, key)}


def _drop_one(iv, treatments: list[str], key) -> dict[str, dict[str, float]]:
    """The ranking's true sigma of the 20-state filter less one Markov state: what each costs."""
    names = iv.names
    masks = ~np.eye(len(names), dtype=bool)
    full = np.ones((1, len(names)), bool)
    base = key(reduction.candidates(iv, full, "noise", reduction.evaluate(iv, full, "noise"))[0])[0]
    out = {}
    for t in treatments:
        got = reduction.candidates(iv, masks, t, reduction.evaluate(iv, masks, t))
        out[t] = {nm: 100 * (key(c)[0] / base - 1) for nm, c in zip(names, got, strict=True)}
    return out


def _save_pick(r: dict[str, Any], tuned: bool, key) -> reduction.Candidate:
    if tuned:
        consistent = [c for c in r["tuned"] + r["ranked"] if c.consistent]
        if consistent:
            return min(consistent, key=key)
    return r["ranked"][0]


def plot_picks(t: np.ndarray, curves: list[tuple[str, bool, np.ndarray, np.ndarray]], span: tuple[float, float],
               window: str, top: float, title: str, path: Path) -> None:
    """sigma_cal against time, true and claimed, of each (label, is_full, true, claimed) curve,
    the ranking window shaded."""
    fig, ax = report.subplots(figsize=(9, 6.5))
    for what, is_full, true, claimed in curves:
        line, = ax.plot(t, true, lw=2 if is_full else 1.2, label=f"{what}: true")
        ax.plot(t, claimed, ":", color=line.get_color(), label=f"{what}: claimed")
    ax.axvspan(span[0], span[1], color="0.9", zorder=0, label=f"ranking window ({window})")
    ax.set(xlabel="time (s)", ylabel="calibration sigma (deg)", ylim=(0, top), title=title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.12))
    fig.tight_layout()
    report.save_png(fig, path)


def _plot_and_check(s, traj, iv, ref, r: dict[str, Any], k: int, path: Path, window: str) -> float:
    """sigma_cal against time of the best ``k`` picks and the filter with every state, from the
    step-by-step analysis; returns its largest relative difference from the batched numbers at
    the updates."""
    picks = (r["tuned"][:1] + [c for c in r["ranked"] if c not in r["tuned"]])[:max(k, 1)]
    full = ref.design(str(ref.n))
    designs = [full] + [c.design(f"#{i + 1}") for i, c in enumerate(picks)]
    res = analysis.analyse(s, traj, designs)
    diff = 0.0
    for c, d in zip([ref] + picks, designs, strict=True):
        step = res[d.name].cal_sigma_true_post_deg[iv.epochs]
        diff = max(diff, float(np.max(np.abs(step / c.true_post - 1))))
    if k == 0:
        return diff
    curves = []
    for c, d in zip([ref] + picks, designs, strict=True):
        a = res[d.name]
        what = label(full.name) if d is full else f"{d.name} {_describe(c)}"
        curves.append((what, d is full, a.cal_sigma_true_post_deg, a.cal_sigma_post_deg))
    w, _ = reduction.ranking_window(iv)
    t_w = traj.t[iv.epochs[w]]
    top = 1.5 * max(float(np.max(c.true_post[1:])) for c in [ref] + picks)
    title = f"Best {picks[0].n}-state filters against the {label(full.name)} filter (true against the full truth)"
    plotworker.draw(plot_picks, traj.t, curves, (t_w[0], t_w[-1]), window, top, title, path=path)
    return diff


def _describe(c: reduction.Candidate) -> str:
    scale = f" x{c.noise_scale:.3g}" if c.treatment == "noise" and c.noise_scale != 1.0 else ""
    return f"{c.treatment}{scale}: {' '.join(c.keep) or '(INS only)'}"


def _row(c: reduction.Candidate, ref: reduction.Candidate, rank: int | None = None,
         key=reduction.rank_key) -> dict[str, Any]:
    return {"rank": rank, "states": c.n, "keep": list(c.keep), "treatment": c.treatment, "noise_scale": c.noise_scale,
            "true_max_deg": c.true_max, "true_rms_deg": c.true_rms, "true_end_deg": float(c.true_post[-1]),
            "claimed_max_deg": c.claimed_max, "claimed_rms_deg": c.claimed_rms,
            "min_claimed_over_true": c.min_claimed_over_true, "worst_at_circuits": c.worst_circuits,
            "consistent": c.consistent,
            "vs_20_pct": 100 * (key(c)[0] / key(ref)[0] - 1)}


def _document(s, window: str, ref, results: dict, checks: dict, timings: dict, target: float,
              top: int, rank_by: str) -> dict[str, Any]:
    key = reduction.RANKINGS[rank_by]
    compared = {"max": f"max over {window}", "rms": "RMS over the sortie", "end": "after the last update"}[rank_by]
    order = {"max": f"max over {window}, then RMS over the sortie", "rms": f"RMS over the sortie, then max over "
             f"{window}", "end": "after the last update, then RMS over the sortie"}[rank_by]
    doc: dict[str, Any] = {
        "scenario": s.to_dict(), "window": window, "target_pct": target, "rank_by": rank_by,
        "ranking": f"true sigma_cal after each update, {order}",
        "reference": _row(ref, ref), "sizes": {}, "timings": timings, "compared": compared,
        "models": {"filter": s.filter.model, "truth": s.truth.model},
    }
    for n, r in results.items():
        best = r["ranked"][0]
        doc["sizes"][str(n)] = {
            "how": r["how"], "evaluated": len(r["ranked"]),
            "picks": [_row(c, ref, i + 1, key) for i, c in enumerate(r["ranked"][:top])],
            "best_by_treatment": {tr: _row(c, ref, i + 1, key) for tr in r["how"]
                                  for i, c in [next((i, c) for i, c in enumerate(r["ranked"]) if c.treatment == tr)]},
            "tuned": [_row(c, ref, i + 1, key) for i, c in enumerate(r["tuned"])],
            "best": _row(best, ref, 1, key), "within_target": bool(100 * (key(best)[0] / key(ref)[0] - 1) <= target),
            "drop_one_cost_pct": r["drop_one"], "check_max_rel_diff": checks[n],
        }
    return doc


def _format(doc: dict[str, Any], top: int) -> str:
    ref = doc["reference"]
    full = label(str(ref["states"]))
    lines = [f"{full} filter (all states): true sigma_cal {ref['true_max_deg']:.3f} deg max over {doc['window']}, "
             f"{ref['true_rms_deg']:.3f} RMS over the sortie, {ref['true_end_deg']:.3f} at the end "
             f"(claimed {ref['claimed_max_deg']:.3f} / {ref['claimed_rms_deg']:.3f}; claimed/true at least "
             f"{ref['min_claimed_over_true']:.3f})"]
    header = ["rank", "treatment", "keeps besides the 7 INS errors", f"true max {doc['window']}", "true RMS",
              "true end", "claimed max", "claimed RMS", f"vs {ref['states']}-state ({doc['rank_by']})",
              "claimed/true min (where < 1)"]
    for n, r in doc["sizes"].items():
        lines += ["", f"{label(n)} filters ({r['evaluated']} evaluated), by {doc['ranking']} (deg):"]
        rows = r["picks"][:top]
        lines.append(report.text_table(header, [_cells(c) for c in rows]))
        if len(r["best_by_treatment"]) > 1:
            lines += ["", f"{label(n)}, the best of each treatment:"]
            lines.append(report.text_table(header, [_cells(c) for c in r["best_by_treatment"].values()]))
        if r["tuned"]:
            lines += ["", f"{label(n)}, noise scale tuned so that claimed >= true at every update:"]
            lines.append(report.text_table(header, [_cells(c) for c in r["tuned"]]))
        best = r["best"]
        verdict = "within" if r["within_target"] else "NOT within"
        lines.append(f"best {label(n)}: {best['vs_20_pct']:+.1f} % against the {full} filter's true sigma "
                     f"({doc['compared']}): {verdict} the {doc['target_pct']:g} % target")
        if best["vs_20_pct"] < 0 and doc["models"]["filter"] != doc["models"]["truth"]:
            lines.append(f"  (below the {full} filter: its own model is filter.model = {doc['models']['filter']}, "
                         f"the truth's truth.model = {doc['models']['truth']}, so it is not the optimum here)")
        if not r["within_target"]:
            lines += _why_not(r, best)
        if r["check_max_rel_diff"] > 1e-6:
            lines.append(f"  WARNING: the step-by-step analysis differs from the batched search by "
                         f"{100 * r['check_max_rel_diff']:.2g} %")
    return "\n".join(lines)


def _cells(c: dict[str, Any]) -> list[Any]:
    scale = f" x{c['noise_scale']:.3g}" if c["treatment"] == "noise" and c["noise_scale"] != 1.0 else ""
    return [c["rank"], c["treatment"] + scale, " ".join(c["keep"]) or "-", c["true_max_deg"], c["true_rms_deg"],
            c["true_end_deg"], c["claimed_max_deg"], c["claimed_rms_deg"], f"{c['vs_20_pct']:+.1f} %",
            f"{c['min_claimed_over_true']:.{3 if c['min_claimed_over_true'] < 0.9995 else 5}f}"
            + ("" if c["consistent"] else f" at {c['worst_at_circuits']:.2f} circ.")]


def _why_not(r: dict[str, Any], best: dict[str, Any]) -> list[str]:
    """Why no pick reaches the target: how the search covered the subsets, and what each
    state costs when the 20-state filter drops it alone."""
    out = []
    for t, how in r["how"].items():
        out.append(f"  {t}: {how}" + ("; so no selection of this size does better with it"
                                      if how.startswith("exhaustive") else ""))
    costs = r["drop_one_cost_pct"].get(best["treatment"], {})
    worst = sorted(costs.items(), key=lambda kv: -kv[1])
    dropped = [k for k, _ in worst if k not in best["keep"]]
    out.append(f"  cost of dropping one state alone ({best['treatment']}): "
               + ", ".join(f"{k} {v:+.1f} %" for k, v in worst[:6]))
    out.append(f"  the best pick drops {', '.join(dropped) or 'nothing'}")
    return out


# ---------------------------------------------------------------------------- --save


def _check_save(args: argparse.Namespace, sizes: list[int]) -> Path:
    """Refuse a bad --save before the search runs; returns the file it will write."""
    name = args.save
    if len(sizes) != 1:
        raise UsageError("--save: give one filter size with --states")
    if not name or not set(name) <= config.FILTER_NAME_CHARS:
        raise UsageError(f"--save: a filter name uses only letters, digits, '_' and '-', got {name!r}")
    if name in DESIGNS:
        raise UsageError(f"--save: '{name}' is a built-in filter; choose another name")
    path = Path(args.save_to or args.scenario or "filters.toml")
    if path.exists():
        if path.is_dir():
            raise UsageError(f"--save-to: {path} is a directory")
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise UsageError(f"--save: cannot add a filter to {path}: {exc}") from None
        if name in data.get("filters", {}) and not args.force:
            raise UsageError(f"--save: {path} already defines [filters.{name}]; --force replaces it")
    return path


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


def filter_table(name: str, c: reduction.Candidate, note: str) -> str:
    """The TOML of one [filters.NAME] table, with a comment saying where it came from."""
    return (f"# {note}\n[filters.{name}]\nkeep = {_toml_value(list(c.keep))}\n"
            f"treatment = {_toml_value(c.treatment)}\nnoise_scale = {_toml_value(round(c.noise_scale, 6))}\n"
            f"uses = {_toml_value(list(c.uses))}\n")


def _without_table(text: str, name: str) -> str:
    """``text`` less its [filters.NAME] table (and our comment line just above it)."""
    lines = text.splitlines(keepends=True)
    head = re.compile(r"^\s*\[\s*filters\s*\.\s*(\"?)" + re.escape(name) + r"\1\s*\]")
    out, skipping = [], False
    for line in lines:
        if head.match(line):
            skipping = True
            if out and out[-1].startswith("# vorcal reduce:"):
                out.pop()
            continue
        if skipping and re.match(r"^\s*\[", line):
            skipping = False
        if not skipping:
            out.append(line)
    return "".join(out)


def _save(path: Path, name: str, c: reduction.Candidate, note: str, force: bool, overrides: list[str],
          scenario: str | None) -> None:
    """Add [filters.NAME] to ``path``: appended to an existing file (its text is kept as it is;
    a table of that name is replaced only with --force), or a new file with the --set overrides,
    so it reproduces the scenario the search ran on. Written to a temporary file, checked to
    load, then moved into place."""
    table = filter_table(name, c, note)
    if path.exists():
        text = path.read_text()
        if force:
            text = _without_table(text, name)
        text = text + ("" if text.endswith("\n") or not text else "\n") + "\n" + table
        if overrides:
            common.status(f"reduce: note: the --set overrides of this search are not written to {path}")
    elif scenario is not None:  # a copy of the scenario the search ran on, with the filter
        text = Path(scenario).read_text()
        text = text + ("" if text.endswith("\n") or not text else "\n") + "\n" + table
        if overrides:
            common.status(f"reduce: note: the --set overrides of this search are not written to {path}")
    else:
        sections: dict[str, list[str]] = {}
        for key, value in config.parse_set_options(overrides).items():
            section, _, field = key.partition(".")
            sections.setdefault(section, []).append(f"{field} = {_toml_value(value)}")
        text = "# Scenario written by vorcal reduce --save: the nominal sortie with these changes\n"
        text += "".join(f"\n[{sec}]\n" + "\n".join(body) + "\n" for sec, body in sections.items())
        text += "\n" + table
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        config.load(tmp)  # it must load, and define the filter, before it replaces anything
        os.replace(tmp, path)
    except OSError as exc:
        raise UsageError(f"--save: cannot write {path}: {exc.strerror}") from None
    finally:
        tmp.unlink(missing_ok=True)

