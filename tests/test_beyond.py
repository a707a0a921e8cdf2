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
    assert cli.main(["beyond", "--set", "orbit.circuits=0.6", "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    keys = [c["key"] for c in doc["cases"]]
    assert {"paper", "target_3km_east", "target_8km_west", "gnss_rtk", "gnss_only", "gnss_spoofed"} <= set(keys)
    assert (out / "sigma_cal.png").stat().st_size > 10_000 and "| configuration |" in (out / "report.md").read_text()
    assert json.loads((out / "numbers.json").read_text())["cases"][0]["key"] == "paper"
