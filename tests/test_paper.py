"""`vorcal paper`: the report is complete, its claims table quotes only numbers.json, the
figures are real images, and a few claim computations point the right way."""

import json
import re
import struct
import time

import numpy as np
import pytest

from sim import paper
from vorcal_link import analysis, cli
from vorcal_link.commands import paper as paper_cmd
from vorcal_link.filters import DESIGNS

CLAIM_IDS = {"ins", "range", "altitude", "angle", "bias", "outage", "shape", "transition", "overall"}


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """One `vorcal paper --quick` run for the whole module, timed."""
    out = tmp_path_factory.mktemp("paper")
    t0 = time.perf_counter()
    code = cli.main(["paper", "--quick", "--out", str(out)])
    return out, code, time.perf_counter() - t0


@pytest.fixture(scope="module")
def bench():
    return paper.Bench(paper.nominal_scenario())


def claims_rows(report: str) -> list[str]:
    """The body rows of the claims table (the first table after its heading)."""
    section = report.split("## The claims of §6 against ours", 1)[1]
    lines = [line for line in section.strip().splitlines()]
    table = []
    for line in lines:
        if not line.startswith("|"):
            if table:
                break
            continue
        table.append(line)
    return table[2:]  # header and separator


def values(obj) -> list[float]:
    """Every number in a JSON value, recursively."""
    if isinstance(obj, bool):
        return []
    if isinstance(obj, int | float):
        return [float(obj)]
    if isinstance(obj, dict):
        return [v for x in obj.values() for v in values(x)]
    if isinstance(obj, list):
        return [v for x in obj for v in values(x)]
    return []


def matches(token: str, candidates: list[float]) -> bool:
    """``token`` (as printed, unsigned) is one of the candidates rounded to its printed digits."""
    digits = len(token.split(".")[1]) if "." in token else 0
    return any(f"{abs(v):.{digits}f}" == token for v in candidates)


def png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    return struct.unpack(">II", data[16:24])


# --------------------------------------------------------------------------- the command


def test_quick_run_succeeds(quick):
    """How long it takes is a benchmark (bench/), not a test: CI machines are loaded."""
    out, code, _ = quick
    assert code == 0


def test_report_has_a_claims_row_for_each_claim(quick):
    out, _, _ = quick
    report = (out / "report.md").read_text()
    numbers = json.loads((out / "numbers.json").read_text())
    rows = claims_rows(report)
    claims = numbers["claims"]
    assert {c["id"] for c in claims} >= CLAIM_IDS
    assert len(rows) == len(claims)
    for row, claim in zip(rows, claims, strict=True):
        assert f"**{claim['verdict']}**" in row
        assert claim["verdict"] in ("agrees", "partly", "differs")
    assert "vorcal paper" in report  # how to regenerate


def test_claims_table_numbers_come_from_numbers_json(quick):
    """Every number printed in a claims row is a value of that claim in numbers.json."""
    out, _, _ = quick
    report = (out / "report.md").read_text()
    claims = json.loads((out / "numbers.json").read_text())["claims"]
    for row, claim in zip(claims_rows(report), claims, strict=True):
        candidates = values(claim)
        tokens = re.findall(r"\d+(?:\.\d+)?", row)
        assert tokens, row
        missing = [t for t in tokens if not matches(t, candidates)]
        assert not missing, f"claim {claim['id']}: {missing} are not in numbers.json"


def test_numbers_json_is_complete(quick):
    out, _, _ = quick
    n = json.loads((out / "numbers.json").read_text())
    for key in ("scenario", "paper", "rules", "nominal", "montecarlo", "ins", "sweeps", "budget", "heading_sweep",
                "earth_rate_zero", "transition", "outage", "bias", "drop_one", "claims", "meta"):
        assert key in n, key
    assert set(n["sweeps"]) == {"range", "speed", "radius", "interval", "altitude"}
    assert n["meta"]["mode"] == "quick"


def test_figures_are_real_pngs(quick):
    out, _, _ = quick
    import matplotlib.image

    for name in paper_cmd.FIGURES.values():
        path = out / "figures" / name
        assert path.exists(), name
        assert path.stat().st_size > 10_000, name
        w, h = png_size(path)
        assert w >= 600 and h >= 300, (name, w, h)
        img = matplotlib.image.imread(path)
        assert img[..., :3].std() > 0.05, f"{name} looks blank"
    assert all(f"figures/{name}" in (out / "report.md").read_text() for name in paper_cmd.FIGURES.values())


# --------------------------------------------------------------------------- claim computations


def test_bench_matches_the_core_analysis(bench):
    """The study's shortcut (models discretised once, noise changed afterwards) is analyse()."""
    s = bench.s.replace(**{"sensors.range_sigma_m": 10.0, "ins.heading_sigma_rad": 1e-3})
    ref = analysis.analyse(s, bench.traj, [DESIGNS["20"]])["20"]
    got = bench.variant(**{"sensors.range_sigma_m": 10.0, "ins.heading_sigma_rad": 1e-3})
    np.testing.assert_allclose(got.cal_sigma_true_post_deg, ref.cal_sigma_true_post_deg, rtol=1e-9)
    np.testing.assert_allclose(got.cal_sigma_post_deg, ref.cal_sigma_post_deg, rtol=1e-9)
    with pytest.raises(ValueError):
        bench.derive(**{"orbit.speed_mps": 150.0})  # would change the dynamics


def test_consider_filter_on_the_bench_matches_the_core(bench):
    sc = bench.s.replace(**{"filter.reduced_treatment": "consider"})
    ref = analysis.analyse(sc, bench.traj, [DESIGNS["10"]])["10"]
    got = bench.consider(DESIGNS["10"])
    np.testing.assert_allclose(got.cal_sigma_true_post_deg, ref.cal_sigma_true_post_deg, rtol=1e-9)


def test_worse_ins_increases_sigma_and_nominal_gains_cost_more(bench):
    out = paper.ins_factors(bench, 3.0)
    for key in ("aligned", "table3"):
        assert out[key]["optimal_factor_1.5"] > 1.0
        assert out[key]["fixed_factor_1.5"] > out[key]["optimal_factor_1.5"]
    # a worse INS that also aligns worse costs more than worse instruments alone
    assert out["aligned"]["optimal_factor_1.5"] > out["table3"]["optimal_factor_1.5"]


def test_constant_transition_loses_the_specific_force_not_the_velocity(bench):
    """The brief expected a constant matrix within 20 % of the time-varying one; it is not
    (the paper's claim differs here). What holds: dropping the velocity terms is harmless,
    and the specific-force terms carry all of the cost."""
    tr = paper.transition_study(bench)
    tv = tr["time_varying"]["post_1.5"]
    assert tr["constant"]["post_1.5"] > tv
    assert abs(tr["no_velocity"]["post_1.5"] / tv - 1) < 0.05
    assert abs(tr["no_specific_force"]["post_1.5"] / tr["constant"]["post_1.5"] - 1) < 0.05


def test_earth_rate_is_what_teaches_the_heading(bench):
    s = bench.s.replace(**{"earth.rate": 0.0})
    r0 = analysis.analyse(s, bench.traj, [DESIGNS["20"]])["20"]
    k = analysis.at_circuits(s, bench.traj, [2.0])[0]
    heading0 = np.sqrt(bench.nominal().true.post[k, 6, 6])
    heading_no_earth = np.sqrt(r0.true.post[k, 6, 6])
    assert heading_no_earth > heading0
    assert paper.sigma_at(s, bench.traj, r0, 2.0) > paper.sigma_at(bench.s, bench.traj, bench.nominal(), 2.0)


def test_rigid_rotation_is_invisible_to_the_measurements(bench):
    rot = paper.rotation_check(bench.s, bench.traj)
    assert rot["azimuth_change_rigid_mrad"] < 0.01 * rot["azimuth_change_position_only_mrad"]


def test_bias_response_is_linear_and_zero_without_bias(bench):
    b = np.array([0.0, 1e-3, 0.0])
    one = paper.bias_response(bench, b)["post"]
    two = paper.bias_response(bench, 2 * b)["post"]
    np.testing.assert_allclose(two, 2 * one, rtol=1e-9, atol=1e-15)
    assert np.all(paper.bias_response(bench, 0 * b)["post"] == 0)
    assert np.abs(one).max() > 0


def test_range_knee_finds_the_rise():
    sw = {"x": [1.0, 2.0, 3.0, 4.0, 5.0], "prior": [0.0] * 5, "post": [1.0, 1.0, 1.05, 1.15, 1.2]}
    knee = paper.range_knee(sw)
    assert 3.0 < knee["knee_m"] < 4.0
    assert knee["steepest_m"] == 3.5


def test_verdict_rules():
    assert paper.ratio_verdict(1.9, 2.0) == "agrees"
    assert paper.ratio_verdict(1.5, 2.0) == "partly"
    assert paper.ratio_verdict(0.5, 2.0) == "differs"
    assert paper.range_verdict(2.5, 2.0, 3.0) == "agrees"
    assert paper.range_verdict(1.5, 2.0, 3.0) == "partly"
    assert paper.worst("agrees", "differs", "partly") == "differs"
