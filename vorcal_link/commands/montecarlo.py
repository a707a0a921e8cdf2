"""``vorcal montecarlo``: Monte-Carlo calibration error against the covariance analysis (Fig. 8)."""

from __future__ import annotations

import argparse
import sys
from typing import Any, TextIO

import numpy as np

from .. import analysis, plotworker, report
from ..errors import UsageError
from ..filters import label as filter_label
from ..filters import treatment_summary
from . import common

HELP = "Monte Carlo of the calibration error (linear or nonlinear truth) against the covariance analysis"
CIRCUITS = (1.0, 1.5, 2.0)


def add_arguments(p: argparse.ArgumentParser) -> None:
    common.add_scenario_options(p)
    p.add_argument("--runs", type=int, metavar="N", help="Monte-Carlo runs (default: sim.runs of the scenario)")
    p.add_argument("--truth", choices=("linear", "nonlinear"),
                   help="linear error model with stored gains (the paper's DARE), or a nonlinear INS and "
                        "the live EKF (default: truth.ins of the scenario)")
    common.add_filter_option(p, "filters to run")
    p.add_argument("--out", metavar="DIR", help="output directory (default: montecarlo-out)")
    p.add_argument("--json", action="store_true", help="print one JSON document on stdout")


class ProgressBar:
    """A text bar on ``stream``: redrawn in place on a terminal, a few plain lines otherwise."""

    def __init__(self, stream: TextIO | None = None, width: int = 30, lines: int = 4, label: str = "montecarlo"):
        self.stream = stream or sys.stderr
        self.label = label
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.width, self.lines = width, lines
        self.next_line = 0.0
        self.last = ""

    def __call__(self, fraction: float, what: str) -> None:
        fraction = min(max(fraction, 0.0), 1.0)
        if self.tty:
            full = int(round(fraction * self.width))
            text = f"\r[{'#' * full}{'.' * (self.width - full)}] {100 * fraction:3.0f}%  {what}"
            pad = max(len(self.last) - len(text), 0)
            self.stream.write(text + " " * pad)
            self.stream.flush()
            self.last = text
        elif fraction >= self.next_line - 1e-12:
            print(f"{self.label}: {100 * fraction:3.0f}%  {what}", file=self.stream, flush=True)
            self.next_line = (np.floor(fraction * self.lines + 1e-9) + 1) / self.lines

    def close(self) -> None:
        if self.tty and self.last:
            self.stream.write("\n")
            self.stream.flush()


def run(args: argparse.Namespace) -> int:
    from sim.montecarlo import plan_montecarlo, run_montecarlo

    s = common.scenario_from(args)
    runs = s.sim.runs if args.runs is None else args.runs
    if runs < 2:
        raise UsageError(f"--runs: a Monte Carlo needs at least 2 runs, got {runs}")
    truth = args.truth or s.truth.ins
    designs = common.designs_from(args, s)
    out = common.out_dir(args.out, "montecarlo-out")
    bar = ProgressBar()
    try:
        bar(0.0, "covariance analysis")
        plan = plan_montecarlo(s, truth, designs)
        plotworker.prepare(render_frame, frame_inputs(plan, runs), key=out / "montecarlo.png")  # while the runs go
        results = run_montecarlo(s, runs, truth, designs, progress=bar, plan=plan)
    finally:
        bar.close()
    write_outputs(results, out)
    rows = summary_rows(s, plan.setup.traj, results)
    doc = {"scenario": s.to_dict(), "filter_model": s.filter.model, "truth_model": s.truth.model,
           "runs": runs, "truth": truth, "seed": s.sim.seed,
           "circuits": list(CIRCUITS), "summary": rows,
           "filters": {name: result_arrays(r) for name, r in results.items()}}
    if args.json:
        print(report.dumps(doc))
    else:
        print(f"filter model: {s.filter.model}; truth model: {s.truth.model}; "
              f"reduced filters: {treatment_summary(s, designs)}")
        print(format_summary(rows, runs, truth))
        print(f"\nwrote CSV and PNG files to {out}/", file=sys.stderr)
    return 0


def result_arrays(r) -> dict[str, np.ndarray]:
    """The per-epoch columns of one filter: MC statistics, covariance sigma, NEES and bounds."""
    M = len(r.t)
    cols = {
        "t_s": r.t, "bearing_deg": r.bearing_deg, "circuits": r.circuits,
        "mc_mean_prior_deg": r.mean_prior_deg, "mc_std_prior_deg": r.std_prior_deg,
        "mc_mean_post_deg": r.mean_post_deg, "mc_std_post_deg": r.std_post_deg,
        "mc_std_post_kept_deg": r.std_post_kept_deg,
        "cov_claimed_prior_deg": r.cov_claimed_prior_deg, "cov_claimed_post_deg": r.cov_claimed_post_deg,
        "cov_true_prior_deg": r.cov_true_prior_deg, "cov_true_post_deg": r.cov_true_post_deg,
    }
    for which in ("pos_prior", "pos_post", "full_prior", "full_post"):
        cols[f"nees_{which}"] = r.mean_nees(which)
    for kind in ("pos", "full"):
        lo, hi = r.nees_bounds(f"{kind}_post")
        cols[f"nees_{kind}_lo"], cols[f"nees_{kind}_hi"] = np.full(M, lo), np.full(M, hi)
    for j, name in enumerate(("range", "azimuth", "elevation")):
        cols[f"gated_{name}"] = r.gated[:, j]
    return cols


def summary_rows(s, traj, results) -> list[dict]:
    """MC and covariance sigma at the last update at or before 1, 1.5 and 2 circuits, with the
    fraction of update epochs whose run-average NEES (after the update) is inside its bounds."""
    steps = analysis.at_circuits(s, traj, list(CIRCUITS))
    rows = []
    for name, r in results.items():
        for c, k in zip(CIRCUITS, steps, strict=True):
            m = int(np.searchsorted(r.epochs, k))
            if m >= len(r.epochs) or r.epochs[m] != k or r.circuits[m] < c - 0.25:
                continue  # the sortie is shorter than c circuits
            rows.append({
                "filter": name, "circuits": c, "t_s": float(r.t[m]), "bearing_deg": float(r.bearing_deg[m]),
                "mc_std_prior_deg": float(r.std_prior_deg[m]), "mc_std_post_deg": float(r.std_post_deg[m]),
                "mc_mean_post_deg": float(r.mean_post_deg[m]),
                "mc_std_post_kept_deg": float(r.std_post_kept_deg[m]),
                "cov_true_prior_deg": float(r.cov_true_prior_deg[m]),
                "cov_true_post_deg": float(r.cov_true_post_deg[m]),
                "cov_claimed_post_deg": float(r.cov_claimed_post_deg[m]),
                "nees_pos_inside": r.fraction_inside("pos_post"),
                "nees_full_inside": r.fraction_inside("full_post"),
                "gated": int(r.gated.sum()), "diverged": int(r.diverged.sum()),
            })
    return rows


def format_summary(rows: list[dict], runs: int, truth: str, markdown: bool = False) -> str:
    """sigma_cal (deg) after the update: MC / covariance (true), per circuit count."""
    filters = list(dict.fromkeys(r["filter"] for r in rows))
    circuits = list(dict.fromkeys(r["circuits"] for r in rows))
    header = ["filter"] + [f"{c:g} circ. MC / cov" for c in circuits]
    header += ["NEES in 99% (pos / full)", "gated", "diverged"]
    table = []
    for f in filters:
        mine = [r for r in rows if r["filter"] == f]
        cells = [f"{r['mc_std_post_deg']:.3f} / {r['cov_true_post_deg']:.3f}" for r in mine]
        first = mine[0]
        table.append([filter_label(f)] + cells + [
            f"{first['nees_pos_inside']:.2f} / {first['nees_full_inside']:.2f}", str(first["gated"]),
            str(first["diverged"])])
    title = f"calibration sigma after update (deg), {runs} runs, {truth} truth"
    text = title + "\n" + (report.markdown_table if markdown else report.text_table)(header, table)
    if any(r["diverged"] for r in rows):
        kept = "; ".join(
            f"{filter_label(f)} " + ", ".join(f"{r['mc_std_post_kept_deg']:.3f}" for r in rows if r["filter"] == f)
            for f in filters)
        text += f"\nMC sigma without the diverged runs: {kept}"
    return text


def write_outputs(results, out) -> None:
    """A CSV per filter and the PNG (drawn by the plotting process)."""
    plotworker.draw(plot_montecarlo, plot_inputs(results), path=out / "montecarlo.png")  # first: it takes longest
    for name, r in results.items():
        report.write_csv(out / f"montecarlo_{name}.csv", result_arrays(r))


COVARIANCE = ("circuits", "bearing_deg", "cov_true_prior_deg", "cov_true_post_deg", "cov_claimed_post_deg")
POINTS = ("std_prior_deg", "std_post_deg")
SCALE_FIT = 1.15
"""Each panel's y scale is 1.3x the 90th percentile of the covariance sigma before update, so that
the large sigmas before the first fixes do not flatten the rest; if the Monte Carlo's own 90th
percentile is more than this factor above the covariance's, the scale follows the Monte Carlo."""


def plot_inputs(results) -> dict[str, dict]:
    """What :func:`plot_montecarlo` draws of each McResult: per-epoch statistics, not the runs."""
    return {name: {**{k: getattr(r, k) for k in (*COVARIANCE, *POINTS, "std_post_kept_deg")}, "runs": r.runs,
                   "truth": r.truth, "diverged": int(r.diverged.sum())} for name, r in results.items()}


def frame_inputs(plan, runs: int) -> dict[str, dict]:
    """The part of :func:`plot_inputs` known before the runs (``plan``: sim.montecarlo.McPlan)."""
    out = {}
    for d in plan.designs:
        curves = plan.curves(d.name)
        out[d.name] = {**{k: curves[k] for k in COVARIANCE}, "runs": runs, "truth": plan.kind, "diverged": 0}
    return out


def plot_montecarlo(results: dict[str, dict], path) -> None:
    """The paper's Fig. 8 (:class:`McFigure`) as a PNG. ``results`` are :func:`plot_inputs`.
    If the plotting process rendered this figure's frame ahead (:func:`render_frame`) and the
    results fit it, only the Monte-Carlo points are drawn on it: the same PNG, byte for byte."""
    frame = plotworker.prepared(path)
    if isinstance(frame, McFigure) and frame.takes(results):
        frame.finish(results, path)
        return
    figure = McFigure(results)
    figure.fill(results)
    report.save_png(figure.fig, path)


def render_frame(frame: dict[str, dict]) -> McFigure:
    """:class:`McFigure` of :func:`frame_inputs`, rendered without its points (plotworker.prepare)."""
    figure = McFigure(frame)
    figure.render_ahead()
    return figure


class McFigure:
    """Fig. 8: MC sigma of the calibration error by bearing (x before, o after the update)
    against the covariance sigma (lines: true, dotted: claimed), one panel per filter.

    Built from :func:`plot_inputs`, or from :func:`frame_inputs` with the Monte-Carlo points
    still empty. :meth:`render_ahead` then renders everything but those points and the axes'
    frames (spines), which are drawn over it by :meth:`finish` in the order a full draw uses
    (points, then spines at z-order 2.5; the legend is outside the panels)."""

    def __init__(self, results: dict[str, dict]):
        self.frame = results
        self.top: dict[str, float] = {}
        self.points: list[tuple[Any, str, str]] = []  # (line, filter, key of its y data)
        self.later: list[Any] = []  # spines (and a diverged panel's legend), drawn after the points
        fig, axes = report.subplots(len(results), 1, figsize=(9, 3.2 * len(results)), squeeze=False, sharex=True)
        self.fig = fig
        for ax, (name, r) in zip(axes[:, 0], results.items(), strict=True):
            x = 360.0 * r["circuits"]
            empty = np.full(len(x), np.nan)
            ax.plot(x, r["cov_true_prior_deg"], "-", color="C0", lw=1, label="covariance, before update")
            ax.plot(x, r["cov_true_post_deg"], "-", color="C1", lw=1, label="covariance, after update")
            ax.plot(x, r["cov_claimed_post_deg"], ":", color="C1", lw=1, label="claimed by the filter, after")
            for key, style, kw in (("std_prior_deg", "x", {"label": "Monte Carlo, before update"}),
                                   ("std_post_deg", "o", {"mfc": "none", "label": "Monte Carlo, after update"})):
                (line,) = ax.plot(x, empty, style, color="C0" if key == "std_prior_deg" else "C1", **kw)
                self.points.append((line, name, key))
            lost = r["diverged"]
            title = f"{filter_label(name)} filter, {r['runs']} runs, {r['truth']} truth"
            if lost:
                (line,) = ax.plot(x, empty, "s", mfc="none", ms=4, color="C2",
                                  label=f"Monte Carlo, after, without the {lost} diverged")
                self.points.append((line, name, "std_post_kept_deg"))
                title += f" ({lost} diverged: their sigma may be off the scale)"
            self.top[name] = scale_top(r)
            ticks, labels = compass_ticks(r["bearing_deg"], x)
            ax.set_xticks(ticks, labels)
            ax.set(ylabel="sigma (deg)", ylim=(0, self.top[name]), xlim=(0, max(x[-1], 90.0)))
            ax.set_title(title, y=1.0)  # a fixed place: matplotlib's search for one costs a quarter of the figure
            ax.grid(True, alpha=0.3)
            self.later += ax.spines.values()
            if lost:  # the diverged runs' series is this panel's own
                self.later.append(ax.legend(fontsize=7, ncol=3, loc="lower left"))
        axes[-1, 0].set_xlabel("aircraft position from the station (bearing)")
        # every panel draws the same series: one legend under them says it, where no point can hide it
        fig.legend(handles=axes[0, 0].get_lines(), fontsize=7, ncol=5, loc="lower center", frameon=False,
                   handlelength=1.5, columnspacing=1.2)
        # fixed margins: tight_layout costs more than the plot
        fig.subplots_adjust(left=0.08, right=0.98, top=1 - 0.35 / fig.get_figheight(),
                            bottom=0.75 / fig.get_figheight(), hspace=0.35)

    def fill(self, results: dict[str, dict]) -> None:
        """Give the Monte-Carlo points their data."""
        for line, name, key in self.points:
            line.set_ydata(results[name][key])

    def takes(self, results: dict[str, dict]) -> bool:
        """Would :class:`McFigure` of ``results`` be this figure, with points? (Same filters, runs
        and covariance curves, nothing diverged, and the same scale.)"""
        if list(results) != list(self.frame):
            return False
        for name, r in results.items():
            f = self.frame[name]
            if r["diverged"] or (r["runs"], r["truth"], f["diverged"]) != (f["runs"], f["truth"], 0):
                return False
            if not all(np.array_equal(r[k], f[k]) for k in COVARIANCE) or scale_top(r) != self.top[name]:
                return False
        return True

    def render_ahead(self) -> None:
        """Render the figure at the PNG's resolution without its points and spines."""
        for artist in self.later:
            artist.set_visible(False)
        self.fig.set_dpi(report.PNG_DPI)
        self.fig.canvas.draw()

    def finish(self, results: dict[str, dict], path) -> None:
        """Draw the points, then the spines, over the rendered frame; write the PNG."""
        renderer = self.fig.canvas.get_renderer()
        self.fill(results)
        for line, _, _ in self.points:
            line.draw(renderer)
        for artist in self.later:
            artist.set_visible(True)
            artist.draw(renderer)
        report.save_rendered_png(self.fig, path)


def scale_top(r: dict) -> float:
    """The top of a panel's y axis (see SCALE_FIT)."""
    cov = float(np.percentile(r["cov_true_prior_deg"], 90))
    shown = r.get("std_post_kept_deg" if r["diverged"] else "std_prior_deg")
    mc = float(np.nanpercentile(shown, 90)) if shown is not None else 0.0
    return 1.3 * (mc if mc > SCALE_FIT * cov else cov)


def compass_ticks(bearing_deg: np.ndarray, swept_deg: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Positions along the swept-bearing axis where the aircraft passes N, E, S and W of the
    station, and their labels (either direction of circling)."""
    unwrapped = np.degrees(np.unwrap(np.radians(bearing_deg)))
    sign = 1.0 if unwrapped[-1] >= unwrapped[0] else -1.0
    start = unwrapped[0] - sign * swept_deg[0]
    first = (-sign * start) % 90.0
    ticks = np.arange(first, swept_deg[-1] + 1e-6, 90.0)
    names = ("N", "E", "S", "W")
    return ticks, [names[int(round((start + sign * t) / 90.0)) % 4] for t in ticks]
