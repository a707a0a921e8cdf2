"""``vorcal history``: a station's calibrations across sorties, and importing processed sorties."""

from __future__ import annotations

import argparse
from datetime import UTC, datetime
from pathlib import Path

from .. import plotworker, report
from ..errors import UsageError
from . import common

HELP = "a station's calibration history: trend of alignment and 2-, 4-, 8-cycle terms; import processed sorties"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("what", nargs="*", metavar="IDENT | import DIR...",
                   help="a station ident to show its trend; 'import DIR...' to store 'vorcal process' report "
                        "directories (or folders holding them); nothing: list the stations stored")
    p.add_argument("--db", metavar="FILE", help="history database (default: ~/.local/share/vorcal/history.sqlite)")
    p.add_argument("--filter", metavar="NAME", help="whose results to show (default: 20 if stored, else the first)")
    p.add_argument("--out", metavar="DIR", help="where the trend PNG goes (default: history-IDENT/)")
    p.add_argument("--replace", action="store_true", help="import: replace a sortie stored already")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")


def db_path(args: argparse.Namespace) -> Path:
    from .. import history

    return Path(args.db) if args.db else history.default_path()


def run(args: argparse.Namespace) -> int:
    from .. import history

    if args.what[:1] == ["import"]:
        return run_import(args, args.what[1:])
    if len(args.what) > 1:
        raise UsageError("give one station ident, or 'import DIR...'")
    path = db_path(args)
    if not path.exists():
        raise history.HistoryError(f"no history database at {path} (store sorties with 'vorcal process --store' "
                                   "or 'vorcal history import DIR')")
    db = history.connect(path)
    try:
        if not args.what:
            rows = history.stations(db)
            if args.json:
                print(report.dumps({"db": str(path), "stations": dict(rows)}))
            else:
                print(report.text_table(["station", "sorties"], rows) if rows else "no sorties stored")
            return 0
        return show_trend(db, path, args.what[0].upper(), args)
    finally:
        db.close()


def report_dirs(items: list[str]) -> list[Path]:
    """Each DIR that holds a report.json, or every report directory below it."""
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if (p / "report.json").is_file():
            out.append(p)
        elif p.is_dir():
            found = sorted(r.parent for r in p.rglob("report.json"))
            if not found:
                raise UsageError(f"{p}: no report.json in it or below it (is it a 'vorcal process' report?)")
            out += found
        else:
            raise UsageError(f"no such directory: {p}")
    return out


def run_import(args: argparse.Namespace, items: list[str]) -> int:
    from .. import history

    if not items:
        raise UsageError("import: give one or more report directories")
    dirs = report_dirs(items)
    path = db_path(args)
    db = history.connect(path)
    stored, skipped = [], []
    try:
        for i, d in enumerate(dirs, 1):
            sid = history.store_report(db, d, replace=args.replace)
            (stored if sid is not None else skipped).append(str(d))
            if len(dirs) > 1:
                common.status(f"[{i}/{len(dirs)}] {d}: {'stored' if sid is not None else 'already stored'}")
    finally:
        db.close()
    if args.json:
        print(report.dumps({"db": str(path), "stored": stored, "already_stored": skipped}))
    else:
        print(f"{len(stored)} sortie(s) stored in {path}" + (f"; {len(skipped)} already there (--replace "
                                                              "replaces them)" if skipped else ""))
    return 0


def _date(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).strftime("%Y-%m-%d %H:%M")


def _term_name(term) -> str:
    return "alignment" if term == "alignment" else f"{term}-cycle"


def show_trend(db, path: Path, ident: str, args: argparse.Namespace) -> int:
    from .. import history

    names = history.filters_stored(db, ident)
    if not names:
        known = ", ".join(i for i, _ in history.stations(db)) or "none"
        raise history.HistoryError(f"no sorties of {ident} in {path} (stations stored: {known})")
    name = args.filter or ("20" if "20" in names else sorted(names)[0])
    if name not in names:
        raise UsageError(f"--filter {name}: not stored for {ident} (stored: {', '.join(sorted(names))})")
    rows = history.trend(db, ident, name)
    out = common.out_dir(args.out, f"history-{ident}")
    png = out / f"history_{ident}_{name}.png"
    plotworker.draw(plot_trend, ident, name, rows, path=png)
    if args.json:
        print(report.dumps({
            "db": str(path), "station": ident, "filter": name, "png": str(png),
            "test": f"|x2 - x1| > {history.SIGNIFICANT:g} sqrt(s1^2 + s2^2), s = sigma upper bound",
            "inspections": [{"sortie_id": r.sortie_id, "started_utc": _date(r.started_unix_s), "log": r.log_name,
                             "profile": r.profile, "bins_filled": r.bins_filled,
                             "terms": {_term_name(t): {"value_deg": r.value.get(t), "sigma_deg": r.sigma.get(t)}
                                       for t in history.TERMS},
                             "verdicts": r.verdicts,
                             "significant_changes": {_term_name(t): v for t, v in r.changes.items()}}
                            for r in rows]}, indent=1))
        return 0
    table = [[_date(r.started_unix_s), r.log_name, r.bins_filled,
              *(_pm(r.value.get(t), r.sigma.get(t)) for t in history.TERMS),
              "pass" if r.verdicts and all(r.verdicts.values()) else "FAIL" if r.verdicts else "-",
              ", ".join(f"{_term_name(t)} {v:.1f}σ" for t, v in r.changes.items()) or ""]
             for r in rows]
    print(f"{ident}, {name}-state filter: {len(rows)} inspection(s) in {path}")
    print(report.text_table(["sortie (UTC)", "log", "bins", "alignment°", "2-cycle°", "4-cycle°", "8-cycle°",
                             "verdict", "changed since previous"], table))
    flagged = sum(1 for r in rows if r.changes)
    print(f"σ are upper bounds; a change is flagged when |Δ| > {history.SIGNIFICANT:g}·sqrt(σ1² + σ2²)"
          f" ({flagged} flagged).")
    common.status(f"plot written to {png}")
    return 0


def _pm(v: float | None, s: float | None) -> str:
    if v is None:
        return "-"
    return f"{v:+.3f} ± {s:.3f}" if s is not None else f"{v:+.3f}"


def plot_trend(ident: str, name: str, rows, path: Path) -> Path:
    """Each term against the sortie date with its sigma bound; flagged changes drawn in red."""
    from .. import history

    fig, axes = report.subplots(len(history.TERMS), 1, figsize=(8, 8), sharex=True)
    x = [datetime.fromtimestamp(r.started_unix_s, UTC) for r in rows]
    for ax, term in zip(axes, history.TERMS, strict=True):
        y = [r.value.get(term) for r in rows]
        s = [r.sigma.get(term) or 0.0 for r in rows]
        ok = [i for i, v in enumerate(y) if v is not None]
        ax.errorbar([x[i] for i in ok], [y[i] for i in ok], yerr=[s[i] for i in ok], fmt="o-", ms=4, capsize=3)
        hot = [i for i in ok if term in rows[i].changes]
        if hot:
            ax.plot([x[i] for i in hot], [y[i] for i in hot], "o", ms=9, mfc="none", mec="r",
                    label="significant change")
            ax.legend(fontsize=8)
        ax.set_ylabel(f"{_term_name(term)} (deg)")
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f"{ident}: calibration history, {name}-state filter (error bars: σ bounds)")
    axes[-1].set_xlabel("sortie (UTC)")
    fig.autofmt_xdate()
    fig.tight_layout()
    report.save_png(fig, path)
    return path
