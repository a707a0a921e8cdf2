"""A station's calibration history: processed sorties in SQLite, and the trend across them.

One row per sortie (what was flown, when, against which station and tolerances), one per
filter run on it (its states, the profile used, the harmonic fit with sigma bounds), and below
those the profile bin by bin (error, sigma, count, validity) and the tolerance verdicts. The
input is always a report directory written by ``vorcal process``: ``--store`` and
``vorcal history import`` go through the same :func:`store_report`.

The schema is versioned with ``PRAGMA user_version``: :data:`MIGRATIONS` takes a file of any
older version to the current one, each step in one transaction.

A change between two inspections is flagged when |x2 - x1| > 3 sqrt(s1^2 + s2^2), with s the
sigma bound of :func:`vorcal_link.calibration.harmonic_fit_sigma` (an upper bound, so the test
errs towards not flagging).
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import calibration
from .errors import VorcalError

SIGNIFICANT = 3.0  # flag |delta| > SIGNIFICANT * sqrt(s1^2 + s2^2)
TERMS = ("alignment", 2, 4, 8)


class HistoryError(VorcalError):
    """A database that cannot be opened or is newer than this vorcal, or a report it cannot take."""


def default_path() -> Path:
    """``$XDG_DATA_HOME/vorcal/history.sqlite`` (``~/.local/share/vorcal/history.sqlite``)."""
    base = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return Path(base) / "vorcal" / "history.sqlite"


# ------------------------------------------------------------------------------ schema

SCHEMA_V1 = """
CREATE TABLE sortie (
    id INTEGER PRIMARY KEY,
    ident TEXT NOT NULL,
    frequency_khz INTEGER,
    log_name TEXT NOT NULL,
    started_unix_s REAL NOT NULL,
    stored_unix_s REAL NOT NULL,
    messages INTEGER, elapsed_s REAL, circuits REAL, declination_deg REAL, bin_deg REAL,
    UNIQUE (ident, log_name, started_unix_s)
);
CREATE TABLE result (
    id INTEGER PRIMARY KEY,
    sortie_id INTEGER NOT NULL REFERENCES sortie(id) ON DELETE CASCADE,
    filter TEXT NOT NULL,
    states TEXT NOT NULL,
    profile TEXT NOT NULL,
    alignment_deg REAL, residual_rms_deg REAL, sigma_cal_end_deg REAL, diverged INTEGER,
    UNIQUE (sortie_id, filter)
);
CREATE TABLE harmonic (
    result_id INTEGER NOT NULL REFERENCES result(id) ON DELETE CASCADE,
    cycles INTEGER NOT NULL, amplitude_deg REAL, phase_deg REAL,
    PRIMARY KEY (result_id, cycles)
);
CREATE TABLE bin (
    result_id INTEGER NOT NULL REFERENCES result(id) ON DELETE CASCADE,
    bin INTEGER NOT NULL, bearing_deg REAL, error_deg REAL, sigma_deg REAL, count INTEGER,
    PRIMARY KEY (result_id, bin)
);
CREATE TABLE verdict (
    result_id INTEGER NOT NULL REFERENCES result(id) ON DELETE CASCADE,
    name TEXT NOT NULL, value_deg REAL, limit_deg REAL, pass INTEGER,
    PRIMARY KEY (result_id, name)
);
CREATE INDEX sortie_by_station ON sortie (ident, started_unix_s);
"""

SCHEMA_V2 = """
ALTER TABLE sortie ADD COLUMN filter_model TEXT;
ALTER TABLE sortie ADD COLUMN station_source TEXT;
ALTER TABLE sortie ADD COLUMN tolerance_class TEXT;
ALTER TABLE result ADD COLUMN alignment_sigma_deg REAL;
ALTER TABLE harmonic ADD COLUMN amplitude_sigma_deg REAL;
ALTER TABLE bin ADD COLUMN validity TEXT;
"""


def _backfill_sigma(db: sqlite3.Connection) -> None:
    """Version 1 stored no sigma for the fit: derive the bounds from the stored bins."""
    for (rid,) in db.execute("SELECT id FROM result").fetchall():
        _store_fit_sigma(db, rid)


# version n is reached by running MIGRATIONS[n - 1] on a file at version n - 1
MIGRATIONS: list[tuple[str, Callable[[sqlite3.Connection], None] | None]] = [
    (SCHEMA_V1, None),
    (SCHEMA_V2, _backfill_sigma),
]
VERSION = len(MIGRATIONS)


def connect(path: str | Path, *, upto: int = VERSION) -> sqlite3.Connection:
    """Open (or create) a history database and migrate it to version ``upto``."""
    p = Path(path)
    if p.exists() and not p.is_file():
        raise HistoryError(f"{p} is not a file")
    p.parent.mkdir(parents=True, exist_ok=True)
    try:
        db = sqlite3.connect(p, isolation_level=None)  # transactions are explicit below
        db.execute("PRAGMA foreign_keys = ON")
        version = db.execute("PRAGMA user_version").fetchone()[0]
    except sqlite3.DatabaseError as exc:
        raise HistoryError(f"{p}: not a vorcal history database ({exc})") from None
    if version > VERSION:
        db.close()
        raise HistoryError(f"{p}: schema version {version} is newer than this vorcal's ({VERSION}); upgrade vorcal")
    if version == 0 and db.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]:
        db.close()
        raise HistoryError(f"{p}: an SQLite file that is not a vorcal history database")
    for n in range(version, upto):
        sql, step = MIGRATIONS[n]
        try:
            db.execute("BEGIN")
            for stmt in filter(str.strip, sql.split(";")):
                db.execute(stmt)
            if step is not None:
                step(db)
            db.execute(f"PRAGMA user_version = {n + 1}")
            db.execute("COMMIT")
        except Exception:
            db.execute("ROLLBACK")
            db.close()
            raise
    return db


# ------------------------------------------------------------------------------ storing


def _profile_of(entry: dict) -> tuple[str, dict] | None:
    """The profile the report judged the filter on: smoothed if there is one."""
    for kind, key in (("smoothed", "profile_smoothed"), ("filtered", "profile")):
        if entry.get(f"fit_{kind}") and entry.get(key):
            return kind, entry[key]
    return None


def _store_fit_sigma(db: sqlite3.Connection, result_id: int) -> None:
    rows = db.execute("SELECT bearing_deg, error_deg, sigma_deg FROM bin WHERE result_id = ? "
                      "AND error_deg IS NOT NULL AND sigma_deg IS NOT NULL ORDER BY bin", (result_id,)).fetchall()
    if not rows:
        return
    b, e, s = (np.array(c, float) for c in zip(*rows, strict=True))
    fit = calibration.harmonic_fit(b, e)
    sig = calibration.harmonic_fit_sigma(b, s, fit)
    db.execute("UPDATE result SET alignment_sigma_deg = ? WHERE id = ?", (sig["alignment_deg"], result_id))
    for k, v in sig["amplitudes_deg"].items():
        db.execute("UPDATE harmonic SET amplitude_sigma_deg = ? WHERE result_id = ? AND cycles = ?",
                   (v, result_id, int(k)))


def _num(v) -> float | None:
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else float(v)


def store_report(db: sqlite3.Connection, report_dir: str | Path, replace: bool = False) -> int | None:
    """Store the sortie of one ``vorcal process`` report directory; its id, or None if that
    sortie is stored already (and ``replace`` is not set)."""
    path = Path(report_dir) / "report.json"
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise HistoryError(f"{report_dir}: no report.json ({exc.strerror}); is it a 'vorcal process' report?") \
            from None
    except ValueError:
        raise HistoryError(f"{path}: not valid JSON") from None
    if not isinstance(doc, dict) or "filters" not in doc or "station" not in doc:
        raise HistoryError(f"{path}: not a vorcal calibration report")
    meta = doc.get("sortie") or {}
    started = meta.get("started_unix_s")
    if started is None:  # a report from before sorties were stamped: its file time is the best we have
        started = path.stat().st_mtime
    log_name = meta.get("log") or Path(report_dir).name
    ident = str(meta.get("ident") or doc["station"])
    db.execute("BEGIN")
    try:
        old = db.execute("SELECT id FROM sortie WHERE ident = ? AND log_name = ? AND started_unix_s = ?",
                         (ident, log_name, started)).fetchone()
        if old and not replace:
            db.execute("ROLLBACK")
            return None
        if old:
            db.execute("DELETE FROM sortie WHERE id = ?", old)
        cur = db.execute(
            "INSERT INTO sortie (ident, frequency_khz, log_name, started_unix_s, stored_unix_s, messages, elapsed_s, "
            "circuits, declination_deg, bin_deg, filter_model, station_source, tolerance_class) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (ident, meta.get("frequency_khz"), log_name, started, time.time(), doc.get("messages"),
             _num(doc.get("elapsed_s")), _num(doc.get("circuits")), _num(doc.get("declination_deg")),
             _num(doc.get("bin_deg")), doc.get("filter_model"), meta.get("station_source"),
             meta.get("tolerance_class")))
        sortie_id = cur.lastrowid
        for name, entry in doc["filters"].items():
            chosen = _profile_of(entry)
            if chosen is None:
                continue
            kind, prof = chosen
            fit, status = entry[f"fit_{kind}"], entry.get("status") or {}
            rid = db.execute(
                "INSERT INTO result (sortie_id, filter, states, profile, alignment_deg, residual_rms_deg, "
                "sigma_cal_end_deg, diverged) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (sortie_id, name, json.dumps(entry.get("states", [])), kind, _num(fit["alignment_deg"]),
                 _num(fit.get("residual_rms_deg")), _num(status.get("sigma_cal_deg")),
                 int(bool(status.get("diverged"))))).lastrowid
            for k, amp in fit["amplitudes_deg"].items():
                db.execute("INSERT INTO harmonic (result_id, cycles, amplitude_deg, phase_deg) VALUES (?, ?, ?, ?)",
                           (rid, int(k), _num(amp), _num(fit["phases_deg"][k])))
            validity = prof.get("validity")
            for i in range(len(prof["bearing_deg"])):
                db.execute("INSERT INTO bin (result_id, bin, bearing_deg, error_deg, sigma_deg, count, validity) "
                           "VALUES (?, ?, ?, ?, ?, ?, ?)",
                           (rid, i, _num(prof["bearing_deg"][i]), _num(prof["error_deg"][i]),
                            _num(prof["sigma_deg"][i]), int(prof["count"][i]),
                            None if validity is None else str(validity[i])))
            for check, v in (entry.get(f"tolerances_{kind}") or {}).items():
                db.execute("INSERT INTO verdict (result_id, name, value_deg, limit_deg, pass) VALUES (?, ?, ?, ?, ?)",
                           (rid, check, _num(v["value_deg"]), _num(v["limit_deg"]), int(bool(v["pass"]))))
            _store_fit_sigma(db, rid)
        db.execute("COMMIT")
    except Exception:
        db.execute("ROLLBACK")
        raise
    return sortie_id


# ------------------------------------------------------------------------------ the trend


@dataclass
class Inspection:
    """One sortie's result for one filter: the terms, their sigma bounds and the verdicts."""

    sortie_id: int
    started_unix_s: float
    log_name: str
    frequency_khz: int | None
    filter: str
    profile: str
    bins_filled: int
    value: dict[str | int, float | None]
    sigma: dict[str | int, float | None]
    verdicts: dict[str, bool]
    changes: dict[str | int, float]  # term -> |delta| / sqrt(s1^2 + s2^2) against the previous, when flagged


def stations(db: sqlite3.Connection) -> list[tuple[str, int]]:
    return db.execute("SELECT ident, count(*) FROM sortie GROUP BY ident ORDER BY ident").fetchall()


def filters_stored(db: sqlite3.Connection, ident: str) -> list[str]:
    return [r[0] for r in db.execute(
        "SELECT DISTINCT r.filter FROM result r JOIN sortie s ON s.id = r.sortie_id WHERE s.ident = ?",
        (ident.upper(),))]


def trend(db: sqlite3.Connection, ident: str, filter_name: str) -> list[Inspection]:
    """Every stored inspection of ``ident`` by ``filter_name``, oldest first, each flagged
    where it differs significantly from the one before."""
    rows = db.execute(
        "SELECT s.id, s.started_unix_s, s.log_name, s.frequency_khz, r.id, r.profile, r.alignment_deg, "
        "r.alignment_sigma_deg FROM sortie s JOIN result r ON r.sortie_id = s.id "
        "WHERE s.ident = ? AND r.filter = ? ORDER BY s.started_unix_s, s.id", (ident.upper(), filter_name)).fetchall()
    out: list[Inspection] = []
    for sid, started, log_name, freq, rid, kind, align, align_sigma in rows:
        value: dict[str | int, float | None] = {"alignment": align}
        sigma: dict[str | int, float | None] = {"alignment": align_sigma}
        for k, amp, amp_sigma in db.execute(
                "SELECT cycles, amplitude_deg, amplitude_sigma_deg FROM harmonic WHERE result_id = ?", (rid,)):
            value[k], sigma[k] = amp, amp_sigma
        verdicts = {n: bool(p) for n, p in db.execute("SELECT name, pass FROM verdict WHERE result_id = ?", (rid,))}
        filled = db.execute("SELECT count(*) FROM bin WHERE result_id = ? AND count > 0", (rid,)).fetchone()[0]
        out.append(Inspection(sid, started, log_name, freq, filter_name, kind, filled, value, sigma, verdicts, {}))
    for prev, cur in zip(out, out[1:], strict=False):
        cur.changes = significant_changes(prev, cur)
    return out


def significant_changes(a: Inspection, b: Inspection) -> dict[str | int, float]:
    """Terms whose change from ``a`` to ``b`` exceeds SIGNIFICANT combined sigmas, with the ratio."""
    out = {}
    for term in TERMS:
        x1, x2, s1, s2 = a.value.get(term), b.value.get(term), a.sigma.get(term), b.sigma.get(term)
        if None in (x1, x2, s1, s2):
            continue
        scale = math.hypot(s1, s2)
        ratio = abs(x2 - x1) / scale if scale > 0 else math.inf
        if ratio > SIGNIFICANT:
            out[term] = ratio
    return out
