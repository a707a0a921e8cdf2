"""The station register and the calibration history, with real sorties, real `vorcal process`
runs and a real SQLite file: the station is picked from the log, sorties are stored and
imported, an old database is migrated, and a change of the station is flagged while a second
flight of the same station is not."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vorcal_link import calibration, cli, config, history, stations

CIRCUITS = ["--set", "orbit.circuits=1.15"]
REGISTER = """\
[[station]]
ident = "KJE"
name = "Kjeller"
frequency_khz = 112300
lat_deg = 60.0
lon_deg = 11.0
alt_m = 200.0
declination_deg = {declination}
tolerance_class = "{cls}"

[[station]]
ident = "GRM"
frequency_khz = 115900
lat_deg = 59.0
lon_deg = 10.0
alt_m = 20.0
declination_deg = 2.0

[tolerance.strict]
alignment_deg = 1.0
bends_deg = 2.0
roughness_deg = 2.0
"""


def vorcal(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vorcal_link.cli", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd, stdin=subprocess.DEVNULL)


def register(path: Path, declination: float = 3.0, cls: str = "icao") -> Path:
    path.write_text(REGISTER.format(declination=declination, cls=cls))
    return path


@pytest.fixture(scope="module")
def sorties(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Three flights of KJE: the nominal station twice (two seeds), then with its alignment
    error moved from 0.5 to 2.0 deg."""
    d = tmp_path_factory.mktemp("sorties")
    out = {}
    for name, extra in (("a", ["--seed", "1"]), ("b", ["--seed", "2"]),
                        ("c", ["--seed", "3", "--set", "station.alignment_deg=2.0"])):
        path = d / f"{name}.tlog"
        assert cli.main(["sim", "--out", str(path), "--rate", "max", *CIRCUITS, *extra]) == 0
        out[name] = path
    return out


# ------------------------------------------------------------------------------ the register


def test_register_loads_checks_and_looks_up(tmp_path: Path) -> None:
    reg = stations.load(register(tmp_path / "s.toml", cls="strict"))
    kje = stations.lookup(reg, "kje", 112_300)
    assert (kje.name, kje.declination_deg, reg.tolerances(kje).alignment_deg) == ("Kjeller", 3.0, 1.0)
    assert reg.tolerances(stations.lookup(reg, "GRM")).bends_deg == 3.5  # the built-in icao class
    with pytest.raises(stations.RegisterError, match="112.30 MHz, the log is tuned to 113.10"):
        stations.lookup(reg, "KJE", 113_100)
    with pytest.raises(stations.RegisterError, match="XYZ is not in the register"):
        stations.lookup(reg, "XYZ")
    bad = {"ident = \"KJE\"": "ident = \"TOOLONG\"", "frequency_khz = 112300": "frequency_khz = 96000",
           "tolerance_class = \"strict\"": "tolerance_class = \"lax\"", "alt_m = 200.0": "altitude = 200.0"}
    for old, new in bad.items():
        (tmp_path / "bad.toml").write_text((tmp_path / "s.toml").read_text().replace(old, new))
        with pytest.raises(stations.RegisterError) as ei:
            stations.load(tmp_path / "bad.toml")
        assert "\n" not in str(ei.value) and "bad.toml: station 1" in str(ei.value), str(ei.value)


def test_identify_reads_the_station_from_the_log(sorties: dict[str, Path]) -> None:
    s = config.load()
    ident, freq, started = stations.identify(sorties["a"])
    assert (ident, freq) == (s.station.ident, s.station.frequency_khz) and started > 1e9


def test_an_asv_sdr_log_is_identified_by_its_frequency(tmp_path: Path) -> None:
    """The asv-soft payload names no ident, only the frequency it measures: enough for a
    register with one station on it."""
    log = tmp_path / "asv.tlog"
    assert cli.main(["sim", "--out", str(log), "--rate", "max", "--duration", "60", "--vor-source", "asv-sdr"]) == 0
    ident, freq, _ = stations.identify(log)
    assert (ident, freq) == (None, config.load().station.frequency_khz)
    reg = stations.load(register(tmp_path / "s.toml"))
    assert stations.lookup(reg, None, freq).ident == "KJE"
    with pytest.raises(stations.RegisterError, match="no station on 113.10 MHz"):
        stations.lookup(reg, None, 113_100)


def test_process_picks_the_registered_station_and_uses_its_declination(sorties: dict[str, Path],
                                                                       tmp_path: Path) -> None:
    """The register's declination is the one applied: one more degree of it shifts every bin of
    the profile, and so the alignment, by exactly one degree (the filters never see it)."""
    docs = {}
    for decl in (3.0, 4.0):
        reg = register(tmp_path / f"s{decl}.toml", declination=decl, cls="strict")
        r = vorcal("process", str(sorties["a"]), "--filters", "20", *CIRCUITS, "--stations", str(reg),
                   "--out", str(tmp_path / f"r{decl}"), "--json")
        assert r.returncode == 0, r.stderr
        docs[decl] = json.loads(r.stdout)
    a, b = docs[3.0], docs[4.0]
    assert b["sortie"]["station_source"] == "the log's VOR ident and frequency"
    assert b["sortie"]["tolerance_class"] == "strict" and b["declination_deg"] == 4.0
    assert b["filters"]["20"]["tolerances_smoothed"]["alignment"]["limit_deg"] == 1.0
    e3 = np.array(a["filters"]["20"]["profile"]["error_deg"], float)
    e4 = np.array(b["filters"]["20"]["profile"]["error_deg"], float)
    np.testing.assert_allclose(e4 - e3, 1.0, atol=1e-9)
    assert b["filters"]["20"]["fit_smoothed"]["alignment_deg"] == pytest.approx(
        a["filters"]["20"]["fit_smoothed"]["alignment_deg"] + 1.0, abs=1e-9)
    summary = (tmp_path / "r4.0" / "summary.md").read_text()
    assert "picked by the log's VOR ident and frequency" in summary and "tolerance class strict" in summary


def test_process_station_errors_are_one_line(sorties: dict[str, Path], tmp_path: Path) -> None:
    reg = register(tmp_path / "s.toml")
    cases = [(["--stations", str(reg), "--station", "XYZ"], "XYZ is not in the register"),
             (["--station", "KJE", "--stations", str(tmp_path / "missing.toml")], "cannot read station register"),
             (["--station", "KJE"], "--station needs a station register")]
    for extra, text in cases:
        r = subprocess.run([sys.executable, "-m", "vorcal_link.cli", "process", str(sorties["a"]),
                            "--out", str(tmp_path / "r"), *extra], capture_output=True, text=True, timeout=120,
                           env={"XDG_CONFIG_HOME": str(tmp_path / "cfg"), "PATH": "", **_pythonpath()})
        assert r.returncode == 2, (extra, r.stderr)
        (line,) = r.stderr.strip().splitlines()
        assert line.startswith("vorcal process: error:") and text in line, line


def _pythonpath() -> dict[str, str]:
    import os

    return {k: v for k, v in os.environ.items() if k in ("PYTHONPATH", "HOME", "MAVLINK20")}


# ------------------------------------------------------------------------------ the fit's sigma


def test_harmonic_sigma_bound_holds_for_any_correlation_and_is_tight_for_a_common_error() -> None:
    """Monte Carlo: bins with a common error (fully correlated) reach the bound on the alignment;
    independent and mixed errors stay below it; every term's spread is within its bound."""
    rng = np.random.default_rng(7)
    b = (np.arange(36) + 0.5) * 10.0
    sig = 0.1 + 0.1 * (1 + np.cos(np.radians(b)))  # uneven, as along a sortie
    runs = 20_000
    truth = calibration.harmonic_fit(b, 0.5 + 0.4 * np.cos(np.radians(2 * b - 30.0)))
    bound = calibration.harmonic_fit_sigma(b, sig, truth)
    for rho in (1.0, 0.0, 0.6):
        common = rng.standard_normal((runs, 1))
        own = rng.standard_normal((runs, len(b)))
        e = sig * (np.sqrt(rho) * common + np.sqrt(1 - rho) * own)
        fits = [calibration.harmonic_fit(b, 0.5 + 0.4 * np.cos(np.radians(2 * b - 30.0)) + row) for row in e[:4000]]
        align = np.array([f.alignment_deg for f in fits])
        amp2 = np.array([f.amplitudes_deg[2] for f in fits])
        # the sample std of 4000 runs is within 3 % of the true one (chi-square, 4 sigma)
        assert align.std() <= 1.03 * bound["alignment_deg"]
        assert amp2.std() <= 1.03 * bound["amplitudes_deg"][2]
        if rho == 1.0:
            assert align.std() == pytest.approx(bound["alignment_deg"], rel=0.05)
    assert bound["alignment_deg"] == pytest.approx(sig.mean())  # a common error: the mean sigma


# ------------------------------------------------------------------------------ the history


@pytest.fixture(scope="module")
def stored(sorties: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The three sorties processed with --store: reports/a..c and hist/history.sqlite under it."""
    d = tmp_path_factory.mktemp("stored")
    reg = register(d / "s.toml")
    for name in ("a", "b", "c"):
        r = vorcal("process", str(sorties[name]), "--filters", "20,12", *CIRCUITS, "--stations", str(reg),
                   "--out", str(d / "reports" / name), "--store", "--db", str(d / "hist" / "history.sqlite"))
        assert r.returncode == 0, r.stderr
        assert "stored in" in r.stderr
    return d


def test_store_trend_flags_the_changed_station_and_not_the_refly(stored: Path, tmp_path: Path) -> None:
    db = stored / "hist" / "history.sqlite"
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA user_version").fetchone()[0] == history.VERSION
    assert con.execute("SELECT count(*) FROM sortie").fetchone()[0] == 3
    assert con.execute("SELECT count(*) FROM bin WHERE count > 0").fetchone()[0] >= 3 * 2 * 30
    # every filled bin keeps the validity the report gave it
    stored_validity = {v for (v,) in con.execute("SELECT DISTINCT validity FROM bin WHERE count > 0")}
    assert stored_validity and stored_validity <= set(calibration.VALIDITY), stored_validity
    con.close()

    r = vorcal("history", "KJE", "--db", str(db), "--json", "--out", str(tmp_path / "trend"))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    a, b, c = doc["inspections"]
    assert [x["log"] for x in (a, b, c)] == ["a.tlog", "b.tlog", "c.tlog"] and doc["filter"] == "20"
    assert b["significant_changes"] == {}, b  # the same station flown again
    assert set(c["significant_changes"]) == {"alignment"}, c
    change = c["terms"]["alignment"]["value_deg"] - b["terms"]["alignment"]["value_deg"]
    assert change == pytest.approx(1.5, abs=0.5)
    for x in (a, b, c):  # each estimate within 3 sigma bounds of what the simulator flew
        true = 2.0 if x is c else 0.5
        assert abs(x["terms"]["alignment"]["value_deg"] - true) < 3 * x["terms"]["alignment"]["sigma_deg"]
    assert Path(doc["png"]).stat().st_size > 10_000
    text = vorcal("history", "KJE", "--db", str(db), "--filter", "12", "--out", str(tmp_path / "trend")).stdout
    assert "12-state filter: 3 inspection(s)" in text and "alignment" in text and "σ" in text
    r = vorcal("history", "KJE", "--db", str(db), "--filter", "10", "--out", str(tmp_path / "trend"))
    assert r.returncode == 2 and "not stored for KJE (stored: 12, 20)" in r.stderr

    # import: the same reports again are recognised, a fresh database takes them all
    r = vorcal("history", "import", str(stored / "reports"), "--db", str(db))
    assert r.returncode == 0 and "0 sortie(s) stored" in r.stdout and "3 already there" in r.stdout
    r = vorcal("history", "import", str(stored / "reports"), "--db", str(tmp_path / "fresh.sqlite"), "--json")
    assert r.returncode == 0 and len(json.loads(r.stdout)["stored"]) == 3
    fresh = history.connect(tmp_path / "fresh.sqlite")
    assert [i.value for i in history.trend(fresh, "KJE", "20")] == \
        [i.value for i in history.trend(history.connect(db), "KJE", "20")]


def test_an_old_database_is_migrated(stored: Path, tmp_path: Path) -> None:
    """A version-1 file (no sigma, no validity, written as version 1 wrote it) opens at the
    current version, with the fit's sigma derived from its bins exactly as a new store does."""
    rep = stored / "reports" / "a"
    doc = json.loads((rep / "report.json").read_text())
    old = tmp_path / "old.sqlite"
    con = history.connect(old, upto=1)
    f = doc["filters"]["20"]
    fit, prof = f["fit_smoothed"], f["profile_smoothed"]
    con.execute("INSERT INTO sortie (ident, frequency_khz, log_name, started_unix_s, stored_unix_s, messages, "
                "elapsed_s, circuits, declination_deg, bin_deg) "
                "VALUES ('KJE', 112300, 'a.tlog', 1.0e9, 1.0e9, ?, ?, ?, ?, ?)",
                (doc["messages"], doc["elapsed_s"], doc["circuits"], doc["declination_deg"], doc["bin_deg"]))
    con.execute("INSERT INTO result (sortie_id, filter, states, profile, alignment_deg, residual_rms_deg, "
                "sigma_cal_end_deg, diverged) VALUES (1, '20', '[]', 'smoothed', ?, ?, 0.15, 0)",
                (fit["alignment_deg"], fit["residual_rms_deg"]))
    for k, amp in fit["amplitudes_deg"].items():
        con.execute("INSERT INTO harmonic VALUES (1, ?, ?, ?)", (int(k), amp, fit["phases_deg"][k]))
    for i, (bb, e, s, n) in enumerate(zip(prof["bearing_deg"], prof["error_deg"], prof["sigma_deg"], prof["count"],
                                          strict=True)):
        con.execute("INSERT INTO bin VALUES (1, ?, ?, ?, ?, ?)", (i, bb, e, s, n))
    con.close()
    assert sqlite3.connect(old).execute("PRAGMA user_version").fetchone()[0] == 1

    con = history.connect(old)
    assert con.execute("PRAGMA user_version").fetchone()[0] == history.VERSION
    (migrated,) = history.trend(con, "KJE", "20")
    new = history.connect(tmp_path / "new.sqlite")
    history.store_report(new, rep)
    (stored,) = history.trend(new, "KJE", "20")
    assert migrated.value == pytest.approx(stored.value) and migrated.sigma == pytest.approx(stored.sigma)
    assert all(v is not None and v > 0 for v in migrated.sigma.values())
    assert con.execute("SELECT count(*) FROM bin WHERE validity IS NULL").fetchone()[0] == len(prof["bearing_deg"])


def test_history_refuses_what_it_cannot_read(tmp_path: Path) -> None:
    newer = tmp_path / "newer.sqlite"
    sqlite3.connect(newer).execute(f"PRAGMA user_version = {history.VERSION + 1}")
    other = tmp_path / "other.sqlite"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE t (x)")
    con.close()
    (tmp_path / "notes").mkdir()
    cases = [(["history", "KJE", "--db", str(newer)], "newer than this vorcal"),
             (["history", "KJE", "--db", str(other)], "not a vorcal history database"),
             (["history", "KJE", "--db", str(tmp_path / "none.sqlite")], "no history database"),
             (["history", "import", str(tmp_path / "notes"), "--db", str(tmp_path / "h.sqlite")], "no report.json")]
    for argv, text in cases:
        r = vorcal(*argv)
        assert r.returncode == 2, (argv, r.stderr)
        (line,) = r.stderr.strip().splitlines()
        assert text in line, line
