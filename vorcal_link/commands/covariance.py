"""``vorcal covariance``: the paper's covariance analysis (MULTEC) for each filter."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from .. import analysis, plotworker, report
from ..filters import label as filter_label
from ..filters import treatment_summary
from . import common

HELP = "covariance analysis of the 20-, 12- and 10-state filters over a sortie"
CIRCUITS = (1.0, 1.5, 2.0)


def add_arguments(p: argparse.ArgumentParser) -> None:
    common.add_scenario_options(p)
    common.add_filter_option(p, "filters to analyse")
    p.add_argument("--out", metavar="DIR", help="output directory (default: covariance-out)")
    p.add_argument("--json", action="store_true", help="print one JSON document on stdout")


def run(args: argparse.Namespace) -> int:
    from sim import trajectory  # the nominal orbit; the core takes any trajectory

    s = common.scenario_from(args)
    designs = common.designs_from(args, s)
    traj = trajectory.generate(s, dt=s.filter.step_s)
    results = analysis.analyse(s, traj, designs)
    out = common.out_dir(args.out, "covariance-out")
    write_outputs(results, out)
    rows = summary_rows(s, traj, results)
    doc = {"scenario": s.to_dict(), "filter_model": s.filter.model, "truth_model": s.truth.model,
           "circuits": list(CIRCUITS), "summary": rows,
           "filters": {name: result_arrays(r) for name, r in results.items()}}
    if args.json:
        print(report.dumps(doc))
    else:
        print(f"filter model: {s.filter.model}; truth model: {s.truth.model}; "
              f"reduced filters: {treatment_summary(s, designs)}")
        print(format_summary(rows))
        print(f"\nwrote CSV and PNG files to {out}/", file=sys.stderr)
    return 0


def result_arrays(r: analysis.FilterResult) -> dict[str, np.ndarray]:
    sn, se = r.position_sigma("claimed")
    tn, te = r.position_sigma("true")
    return {
        "states": list(r.design.keep),
        "t_s": r.t,
        "bearing_deg": r.bearing_deg,
        "measured": r.measured,
        "cal_sigma_prior_deg": r.cal_sigma_prior_deg,
        "cal_sigma_post_deg": r.cal_sigma_post_deg,
        "cal_sigma_true_prior_deg": r.cal_sigma_true_prior_deg,
        "cal_sigma_true_post_deg": r.cal_sigma_true_post_deg,
        "sigma_north_m": sn, "sigma_east_m": se,
        "sigma_north_true_m": tn, "sigma_east_true_m": te,
    }


def summary_rows(s, traj, results) -> list[dict]:
    """sigma_cal at the last update at or before 1, 1.5 and 2 circuits, claimed and true."""
    idx = analysis.at_circuits(s, traj, list(CIRCUITS))
    rows = []
    for name, r in results.items():
        for c, k in zip(CIRCUITS, idx, strict=True):
            rows.append({
                "filter": name, "circuits": c, "t_s": float(r.t[k]), "bearing_deg": float(r.bearing_deg[k]),
                "claimed_prior_deg": float(r.cal_sigma_prior_deg[k]),
                "claimed_post_deg": float(r.cal_sigma_post_deg[k]),
                "true_prior_deg": float(r.cal_sigma_true_prior_deg[k]),
                "true_post_deg": float(r.cal_sigma_true_post_deg[k]),
            })
    return rows


def format_summary(rows: list[dict], markdown: bool = False) -> str:
    """sigma_cal (deg) after each update: one row per filter, claimed / true per circuit count."""
    filters = list(dict.fromkeys(r["filter"] for r in rows))
    header = ["filter"] + [f"{c:g} circ. claimed / true" for c in CIRCUITS]
    table = []
    for f in filters:
        cells = [f"{r['claimed_post_deg']:.3f} / {r['true_post_deg']:.3f}" for r in rows if r["filter"] == f]
        table.append([filter_label(f)] + cells)
    return (report.markdown_table if markdown else report.text_table)(header, table)


def write_outputs(results: dict[str, analysis.FilterResult], out) -> None:
    """A CSV per filter and the PNG (drawn by the plotting process, from the CSV's columns)."""
    columns = {name: {k: v for k, v in result_arrays(r).items() if k != "states"} for name, r in results.items()}
    plotworker.draw(plot_covariance, columns, path=out / "covariance.png")  # first: it takes longest
    for name, c in columns.items():
        report.write_csv(out / f"covariance_{name}.csv", c)


def plot_covariance(columns: dict[str, dict[str, np.ndarray]], path) -> None:
    """sigma of position N/E (true) and calibration sigma, against time and against bearing;
    ``columns`` are each filter's :func:`result_arrays`."""
    fig, ax = report.subplots(3, 1, figsize=(9, 10))
    for name, r in columns.items():
        t = r["t_s"]
        ax[0].semilogy(t, r["sigma_north_true_m"], label=f"{name}: north")
        ax[0].semilogy(t, r["sigma_east_true_m"], "--", label=f"{name}: east")
        ax[1].plot(t, r["cal_sigma_true_post_deg"], label=f"{name}: true")
        ax[1].plot(t, r["cal_sigma_post_deg"], ":", label=f"{name}: claimed")
        m, b = r["measured"], r["bearing_deg"]
        ax[2].plot(b[m], r["cal_sigma_true_prior_deg"][m], "x", label=f"{name}: before update")
        ax[2].plot(b[m], r["cal_sigma_true_post_deg"][m], "o", mfc="none", label=f"{name}: after update")
    ax[0].set(xlabel="time (s)", ylabel="position sigma (m)")
    report.plain_log_labels(ax[0].yaxis)
    for a in ax:  # a fixed title place: matplotlib's search for one, on every axes, costs a fifth of the figure
        a.set_title("Position error sigma (true)" if a is ax[0] else "", y=1.0)
    ax[1].set(xlabel="time (s)", ylabel="calibration sigma (deg)", ylim=(0, None))
    # the first prior (3 km position sigma) is off the scale; show the orbit's range
    top = 1.3 * max(np.percentile(r["cal_sigma_true_prior_deg"][r["measured"]], 95) for r in columns.values())
    ax[2].set(xlabel="bearing from station (deg)", ylabel="calibration sigma (deg)", xlim=(0, 360), ylim=(0, top))
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, ncol=3)
    fig.subplots_adjust(left=0.09, right=0.98, top=0.96, bottom=0.05, hspace=0.3)  # tight_layout: +0.4 s
    report.save_png(fig, path)
