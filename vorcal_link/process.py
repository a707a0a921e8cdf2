"""The calibration report of a processed sortie: profile tables, harmonic fit, tolerances, plots.

``vorcal process`` and the dashboard's save key both call :func:`write_report`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import calibration, plotworker, report
from .filters import label as filter_label
from .pipeline import ROLLBACK_S, Pipeline


def summarise(pipeline: Pipeline, smoothed: bool) -> dict:
    """Everything the report says, as one JSON-able document."""
    s = pipeline.s
    filtered = pipeline.profile_tables()
    smooth = pipeline.smoothed_profiles() if smoothed else {}
    out: dict = {"station": s.station.ident, "declination_deg": s.station.declination_deg,
                 "messages": pipeline.message_count, "circuits": pipeline.circuits,
                 "elapsed_s": pipeline.elapsed_s, "bin_deg": s.calibration.bin_deg,
                 "filter_model": s.filter.model, "reduced_treatment": s.filter.reduced_treatment, "filters": {},
                 "notices": [{"level": lv, "text": tx, "count": n} for (lv, tx), n in pipeline.notice_counts.items()],
                 "vor_sources": dict(pipeline.vor_sources), "gnss": pipeline.gnss_summary(),
                 "laser_shots": {pipeline.target_name(k): v for k, v in sorted(pipeline.shots_by_target.items())}}
    for name, table in filtered.items():
        tr = pipeline.tracks[name]
        entry: dict = {"states": list(tr.filt.design.keep), "profile": table}
        if name in smooth:
            entry["profile_smoothed"] = smooth[name]
        for key, tab in (("filtered", table), ("smoothed", smooth.get(name))):
            if tab is None or not np.isfinite(tab["error_deg"]).any():
                continue
            filled = np.isfinite(tab["error_deg"])
            ok = filled & np.isin(tab["validity"], calibration.FITTED)
            entry[f"left_out_{key}"] = {v: int(np.sum(filled & (tab["validity"] == v)))
                                        for v in calibration.VALIDITY if v not in calibration.FITTED}
            entry[f"provisional_{key}"] = int(np.sum(filled & (tab["validity"] == "provisional")))
            if not ok.any():
                continue
            fit = calibration.harmonic_fit(tab["bearing_deg"][ok], tab["error_deg"][ok])
            entry[f"fit_{key}"] = fit.__dict__
            verdict_tab = {k: np.where(ok, v, np.nan) if k in ("error_deg", "scatter_deg") else v
                           for k, v in tab.items()}  # bins not ok are not judged either
            entry[f"tolerances_{key}"] = calibration.tolerance_check(fit, verdict_tab, s.calibration)
        st = tr.status
        entry["status"] = None if st is None else st.__dict__
        entry["bins_filled"] = tr.profile.filled()
        if tr.true_profile_errors:
            e = np.abs(tr.true_profile_errors)
            res = tr.truth_residual.table()
            ok = res["count"] > 0
            entry["abs_error_vs_truth_deg"] = {"mean": float(e.mean()), "max": float(e.max())}
            entry["bins_vs_truth"] = truth_scores(res["error_deg"][ok], res["sigma_deg"][ok])
            sm = smooth.get(name)
            if sm is not None and "true_residual_deg" in sm:
                filled = sm["count"] > 0
                entry["bins_vs_truth_smoothed"] = truth_scores(sm["true_residual_deg"][filled],
                                                               sm["sigma_deg"][filled])
        out["filters"][name] = entry
    return out


def truth_scores(residual: np.ndarray, sigma: np.ndarray) -> dict:
    """Bins against the simulator's true station error: rms, mean sigma, the fraction within
    3 sigma, and residual / sigma per bin (a consistent profile has them ~ N(0, 1))."""
    return {"rms_deg": float(np.sqrt(np.mean(residual**2))), "mean_sigma_deg": float(np.mean(sigma)),
            "within_3_sigma": float(np.mean(np.abs(residual) <= 3 * sigma)),
            "error_over_sigma": (residual / sigma).tolist()}


def write_report(pipeline: Pipeline, out: Path, smoothed: bool = True, extra: dict | None = None) -> Path:
    """Write CSV, JSON, PNG and a Markdown summary into ``out``; returns the summary path.
    ``extra`` is merged into the JSON document (``vorcal process`` adds the sortie's identity)."""
    out.mkdir(parents=True, exist_ok=True)
    doc = {**summarise(pipeline, smoothed), **(extra or {})}
    report.write_json(out / "report.json", doc)
    for name, f in doc["filters"].items():  # the plots first: they take longest, and together
        shown = {k: f[k] for k in ("profile", "profile_smoothed") if k in f}  # they share the cores
        plotworker.draw(plot_profile, name, shown, pipeline.s.calibration.alignment_tol_deg,
                        path=out / f"profile_{name}.png")
    for name, f in doc["filters"].items():
        report.write_csv(out / f"profile_{name}.csv", f["profile"])
        if "profile_smoothed" in f:
            report.write_csv(out / f"profile_{name}_smoothed.csv", f["profile_smoothed"])
    path = out / "summary.md"
    path.write_text(markdown(doc))
    return path


def gnss_lines(g: dict | None, vor_sources: dict) -> list[str]:
    """The report's sentences on the VOR source and GNSS: used, excluded, lost, and when."""
    out = []
    if vor_sources:
        out += [f"VOR radials from: {', '.join(f'{k} ({v})' for k, v in vor_sources.items())}.", ""]
    if not g:
        return out
    line = (f"GNSS ({g['source']}, grade {g['grade']}): {g['state']}; {g['fixes']} fixes, {g['used']} passed the "
            f"integrity check, {g['rejected']} failed it; fused by {', '.join(g['used_by']) or 'no filter'}.")
    if g.get("detected_t") is not None:
        line += " **GNSS was excluded from every filter**: it disagreed with laser + INS"
        if g.get("detection_delay_s") is not None:
            line += f", {g['detection_delay_s']:.0f} s after the simulated spoof started"
        line += "."
    for name, r in (g.get("replaced") or {}).items():
        line += (f" The {name} filter's profile samples from {r['since_t']:.0f} s to the detection at "
                 f"{r['at_t']:.0f} s ({r['samples_removed']}) were replaced by the laser-only filter's "
                 f"({r['samples_added']}).")
    return out + [line, ""]


def station_sentence(sortie: dict) -> str:
    """Where the station's position, declination and tolerances came from."""
    freq = sortie.get("frequency_khz")
    head = f"Station {sortie['ident']}" + (f" {freq / 1000:.2f} MHz" if freq else "")
    if sortie.get("register"):
        return (f"{head}, picked by {sortie['station_source']}, from the register {sortie['register']} "
                f"(tolerance class {sortie['tolerance_class']}).")
    return f"{head}: position, declination and tolerances from the scenario (no station register)."


def markdown(doc: dict) -> str:
    lines = [f"# VOR calibration: {doc['station']}", "",
             f"{doc['messages']} messages, {doc['elapsed_s']:.0f} s, {doc['circuits']:.2f} circuits, "
             f"declination {doc['declination_deg']:+.1f} deg, bins of {doc['bin_deg']:g} deg.", "",
             model_sentence(doc.get("filter_model", "full"), doc.get("reduced_treatment", "noise")), "",
             *([station_sentence(doc["sortie"]), ""] if doc.get("sortie") else []),
             *gnss_lines(doc.get("gnss"), doc.get("vor_sources") or {}),
             "## Filter comparison", ""]
    rows = []
    for name, f in doc["filters"].items():
        st = f.get("status") or {}
        fit = f.get("fit_smoothed") or f.get("fit_filtered") or {}
        truth = f.get("bins_vs_truth")
        rows.append([f"{filter_label(name)}", f["bins_filled"], st.get("sigma_cal_deg", float("nan")),
                     fit.get("alignment_deg", float("nan")), st.get("gated", 0), st.get("nis", float("nan")),
                     "-" if truth is None else
                     f"{truth['rms_deg']:.3f} / {truth['mean_sigma_deg']:.3f} / {truth['within_3_sigma']:.0%}"])
    lines.append(report.markdown_table(
        ["filter", "bins", "sigma_cal now (deg)", "alignment (deg)", "gated", "NIS/dof",
         "bins vs truth: rms / mean sigma / within 3 sigma"],
        rows))
    warnings = [n for n in doc["notices"] if n["level"] in ("warning", "error")]
    diverged = [name for name, f in doc["filters"].items() if (f.get("status") or {}).get("diverged")]
    if warnings or diverged:
        lines += ["", "## Warnings", ""]
        lines += [f"- **{filter_label(name)} filter diverged**: do not use its profile." for name in diverged]
        lines += [f"- {n['level']}: {n['text']}" + (f" ({n['count']} times)" if n["count"] > 1 else "")
                  for n in warnings]
    for name, f in doc["filters"].items():
        for key in ("smoothed", "filtered"):
            fit, tol = f.get(f"fit_{key}"), f.get(f"tolerances_{key}")
            if fit is None:
                continue
            lines += ["", f"## {filter_label(name)} filter, {key} profile", ""]
            left = {k: n for k, n in (f.get(f"left_out_{key}") or {}).items() if n}
            if left:
                lines += [f"{sum(left.values())} bins left out of the harmonic fit and the tolerance verdict: "
                          + ", ".join(f"{n} {VALIDITY_WORDS[k]}" for k, n in left.items()) + ".", ""]
            if f.get(f"provisional_{key}"):
                lines += [f"{f[f'provisional_{key}']} bins {VALIDITY_WORDS['provisional']}.", ""]
            lines += [f"Alignment {fit['alignment_deg']:+.3f} deg; " + ", ".join(
                          f"{k}-cycle {fit['amplitudes_deg'][k]:.3f} deg at {fit['phases_deg'][k]:.0f} deg"
                          for k in fit["amplitudes_deg"]) + f"; residual rms {fit['residual_rms_deg']:.3f} deg.", ""]
            lines.append(report.markdown_table(
                ["check", "value (deg)", "limit (deg)", "result"],
                [[k, v["value_deg"], v["limit_deg"], "pass" if v["pass"] else "FAIL"] for k, v in tol.items()]))
            break
    return "\n".join(lines) + "\n"


VALIDITY_WORDS = {
    "reacquiring": "reacquiring (no confirmed position fix)",
    "inconsistent": "inconsistent (the filter's innovations outside their chi-square bounds)",
    "bridged": "bridged (no laser shot for longer than an outage; the INS carried the filter)",
    "provisional": (f"provisional (GNSS-aided, with GNSS fused in the last {ROLLBACK_S:.0f} s before the end: it "
                    "passed its check, but a slow spoof is caught only later; fitted and judged, compare the "
                    "laser-only filter's profile)"),
}

MODEL_WORDS = {"full": "the full error model (with Coriolis and transport terms)",
               "paper": "the paper's error model (A11 as published, without Coriolis terms)"}


def model_sentence(model: str, treatment: str) -> str:
    """The model the filters ran, as the report states it."""
    return (f"Filter model: `{model}`, {MODEL_WORDS.get(model, model)}; reduced filters treat the states they "
            f"drop as `{treatment}`.")


def plot_profile(name: str, f: dict, tol: float, path: Path) -> None:
    """Error against bearing with its sigma band, filtered and smoothed (``f``'s profile tables),
    and the alignment tolerance ``tol`` (deg)."""
    fig, ax = report.subplots(figsize=(9, 4.5))
    for key, style in (("profile", "o-"), ("profile_smoothed", "s--")):
        tab = f.get(key)
        if tab is None:
            continue
        b, e, sg = tab["bearing_deg"], tab["error_deg"], tab["sigma_deg"]
        label = "filtered" if key == "profile" else "smoothed (RTS)"
        ax.plot(b, e, style, ms=3, label=label)
        ax.fill_between(b, e - sg, e + sg, alpha=0.2)
    ax.axhline(tol, color="r", lw=0.8, ls=":", label=f"alignment ±{tol:g}°")
    ax.axhline(-tol, color="r", lw=0.8, ls=":")
    ax.set(xlim=(0, 360), xlabel="bearing from station (deg, true)", ylabel="VOR error (deg)")
    ax.set_title(f"VOR error profile, {filter_label(name)} filter", y=1.0)  # a fixed place: no search for one
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    # fixed margins, those tight_layout finds for this figure (with room for wider tick labels):
    # tight_layout measures every text first, a third of the figure's cost
    fig.subplots_adjust(left=0.095, right=0.983, top=0.92, bottom=0.13)
    report.save_png(fig, path)
