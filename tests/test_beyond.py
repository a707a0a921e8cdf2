"""The beyond-the-paper study on a short sortie: each aid lowers sigma_cal as the geometry says
it must, the smoothed profile is never worse than the filter, and the command writes its files."""

import json

import numpy as np

from sim import beyond
from vorcal_link import cli, config


def test_each_aid_lowers_sigma_cal_and_smoothing_never_hurts():
    base = config.load(overrides={"orbit.circuits": 0.6})
    by = {c.key: c for c in beyond.cases(base)}
    rows = {k: beyond.run_case(by[k]) for k in ("paper", "target_3km_east", "gnss_standalone", "gnss_only")}
    end = {k: r["sigma_cal_true_deg"][-1] for k, r in rows.items()}
    assert end["gnss_standalone"] < end["target_3km_east"] < end["paper"]
    assert end["gnss_standalone"] <= end["gnss_only"] * (1 + 1e-9)  # the laser can only add information
    for r in rows.values():
        on = np.asarray(r["true_post_deg"]) > 0
        assert r["smoothed_profile_sigma_deg"] <= np.mean(np.asarray(r["claimed_post_deg"])[on]) * (1 + 1e-9)


def test_command_writes_report_figure_and_numbers(tmp_path, capsys):
    out = tmp_path / "beyond"
    assert cli.main(["beyond", "--set", "orbit.circuits=0.6", "--out", str(out), "--json",
                     "--spoof-runs", "0"]) == 0
    doc = json.loads(capsys.readouterr().out)
    keys = [c["key"] for c in doc["cases"]]
    assert {"paper", "target_3km_east", "target_8km_west", "gnss_rtk", "gnss_only", "gnss_spoofed"} <= set(keys)
    assert (out / "sigma_cal.png").stat().st_size > 10_000 and "| configuration |" in (out / "report.md").read_text()
    assert json.loads((out / "numbers.json").read_text())["cases"][0]["key"] == "paper"
    assert doc["spoof_montecarlo"] is None
    assert "## Spoofed GNSS, Monte Carlo\n\nNot run" in (out / "report.md").read_text()


def test_spoof_runs_must_be_a_monte_carlo(tmp_path, capsys):
    assert cli.main(["beyond", "--spoof-runs", "1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--spoof-runs 1: give 0 (skip) or at least 2" in err and "Traceback" not in err


def test_east_sweep_at_the_nominal_start_is_the_study_row():
    base = config.load(overrides={"orbit.circuits": 0.6})
    row = beyond.run_case(next(c for c in beyond.cases(base) if c.key == "target_3km_east"))
    (sweep,) = beyond.east_sweep(base, starts=(0.0,), phases=((0, 1),))
    np.testing.assert_allclose(sweep["sigma_cal_true_deg"], row["sigma_cal_true_deg"], rtol=1e-12)
    (other,) = beyond.east_sweep(base, starts=(0.0,), phases=((1, 0),))
    assert other["sigma_cal_true_deg"][-1] != sweep["sigma_cal_true_deg"][-1]  # the phase moves the instant
