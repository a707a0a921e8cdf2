"""Filters defined by name in the scenario ([filters.NAME]), per-design treatments, the plain
`drop` treatment, and the commands that take --filters."""

import json

import numpy as np
import pytest

from sim.trajectory import generate
from vorcal_link import analysis, cli, config, model
from vorcal_link.config import ConfigError, Scenario
from vorcal_link.filters import (
    DESIGNS,
    FilterDesign,
    available,
    filter_series,
    gain_mask,
    parse_filters,
    process_model,
    stacked_measurements,
    treatment,
)

SHORT = {"orbit.circuits": 0.5}
MINE = """
[orbit]
circuits = 0.5

[filters.mine]
keep = ["sa_N", "na_N"]
treatment = "consider"

[filters.wide]
keep = ["na_N", "na_E", "sa_N"]
noise_scale = 2.5
"""


def test_a_scenario_defines_filters_by_name(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(MINE)
    s = config.load(p)
    got = available(s)
    assert list(got) == ["20", "12", "10", "mine", "wide"]
    mine, wide = got["mine"], got["wide"]
    assert mine.keep == model.STATES[:7] + ("na_N", "sa_N")  # INS always, the model's order
    assert (mine.treatment, mine.noise_scale) == ("consider", 1.0)
    assert (wide.treatment, wide.noise_scale) == (None, 2.5)
    assert treatment(s, wide) == s.filter.reduced_treatment == "consider"
    assert [d.name for d in parse_filters("wide,20,mine", s)] == ["wide", "20", "mine"]
    # --set reaches them as filters.NAME.key, and can create one
    s2 = config.load(p, config.parse_set_options(['filters.wide.treatment="drop"', 'filters.new.keep=["dR"]']))
    assert treatment(s2, available(s2)["wide"]) == "drop" and available(s2)["new"].n == 8
    assert s2.to_dict()["filters"]["new"] == {"keep": ["dR"], "treatment": "", "noise_scale": 1.0, "uses": ["laser"]}


@pytest.mark.parametrize("text, words", [
    ('[filters.x]\nkeep = ["na_Q"]\n', r"filters\.x\.keep: unknown state 'na_Q'"),
    ('[filters.x]\nkepe = ["na_N"]\n', r"filters\.x\.kepe"),
    ('[filters.x]\ntreatment = "ignore"\n', r"filters\.x\.treatment"),
    ('[filters.x]\nnoise_scale = 0\n', r"filters\.x\.noise_scale"),
    ('[filters.12]\nkeep = ["na_N"]\n', r"filters\.12: '12' is a built-in"),
    ('[filters]\nx = 3\n', r"filters\.x: expected a table"),
    ('[filters."a b"]\nkeep = []\n', r"filters\.a b: a filter name"),
])
def test_bad_filter_definitions_are_named(tmp_path, text, words):
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=words):
        available(config.load(p))


def test_filter_lists_are_checked():
    s = Scenario().replace(**{"filters.a.keep": ["na_N"]})
    with pytest.raises(ConfigError, match="unknown filter 'b'.*20, 12, 10, a"):
        parse_filters("20,b", s)
    with pytest.raises(ConfigError, match="given twice"):
        parse_filters("20,a,20", s)
    many = Scenario().replace(**{f"filters.f{i}.keep": [] for i in range(5)})
    assert len(parse_filters("20,12,10,f0,f1,f2", many)) == 6
    with pytest.raises(ConfigError, match="7 filters given; at most 6"):
        parse_filters("20,12,10,f0,f1,f2,f3", many)


def test_a_designs_own_treatment_is_the_scenarios_treatment_for_it():
    """consider on the design under a noise scenario = the same design under a consider scenario."""
    s = Scenario().replace(**SHORT)
    traj = generate(s, s.filter.step_s)
    keep = DESIGNS["10"].keep
    own = analysis.analyse(s, traj, [FilterDesign("c", keep, "consider")])["c"]
    sc = s.replace(**{"filter.reduced_treatment": "consider"})
    ref = analysis.analyse(sc, traj, [FilterDesign("c", keep)])["c"]
    assert own.claimed.post.shape[-1] == model.N
    np.testing.assert_allclose(own.cal_sigma_true_post_deg, ref.cal_sigma_true_post_deg, rtol=1e-12)
    np.testing.assert_allclose(own.cal_sigma_post_deg, ref.cal_sigma_post_deg, rtol=1e-12)
    assert gain_mask(s, FilterDesign("c", keep, "consider")) is not None
    assert gain_mask(sc, FilterDesign("c", keep, "noise")) is None


def test_drop_adds_nothing_and_noise_scale_scales_the_added_noise():
    """drop: the kept block of A and Q discretised alone. noise_scale: Qd is linear in the
    added intensity, so Qd(2) - Qd(1) = Qd(1) - Qd(drop); and D, R follow the same rule."""
    s = Scenario().replace(**SHORT)
    traj = generate(s, s.filter.step_s)
    A = analysis.system_matrices(s, traj, s.filter.model)[:50]
    keep = DESIGNS["12"].keep
    k = DESIGNS["12"].indices
    Phi_d, Qd_d = process_model(s, FilterDesign("d", keep, "drop"), A, 1.0)
    Phi_ref, Qd_ref = model.discretize(A[:, k][:, :, k], model.process_noise_intensity(s)[np.ix_(k, k)], 1.0)
    np.testing.assert_allclose(Phi_d, Phi_ref, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(Qd_d, Qd_ref, rtol=1e-13, atol=1e-30)
    _, Q1 = process_model(s, FilterDesign("n1", keep, "noise"), A, 1.0)
    _, Q2 = process_model(s, FilterDesign("n2", keep, "noise", 2.0), A, 1.0)
    assert np.abs(Q1 - Qd_d).max() > 1e-3 * np.abs(Qd_d).max()  # the added noise is not negligible
    np.testing.assert_allclose(Q2 - Q1, Q1 - Qd_d, rtol=1e-7, atol=1e-12 * np.abs(Q1).max())
    R = [filter_series(s, traj, FilterDesign(n, keep, t, c)).R[0] for n, t, c in
         (("d", "drop", 1.0), ("n1", "noise", 1.0), ("n2", "noise", 2.0))]
    np.testing.assert_allclose(R[0], stacked_measurements(s, traj)[1][0], rtol=0, atol=0)  # the model's own R
    # atol: the mapped R's angle block carries rounding-level cross terms (1e-23 rad^2)
    np.testing.assert_allclose(R[2] - R[1], R[1] - R[0], rtol=1e-12, atol=1e-12 * R[0][1, 1])
    assert (np.diag(R[1]) > np.diag(R[0])).any()


def test_commands_take_user_filters(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text(MINE)
    rc = cli.main(["covariance", "--scenario", str(p), "--filters", "20,mine,wide", "--json", "--out",
                   str(tmp_path / "out")])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert list(doc["filters"]) == ["20", "mine", "wide"]
    assert doc["filters"]["mine"]["states"] == list(model.STATES[:7]) + ["na_N", "sa_N"]
    assert cli.main(["covariance", "--scenario", str(p), "--filters", "20,nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown filter 'nope'" in err[0]
    parser = cli.build_parser()
    for command in ("live", "tui", "demo", "process", "covariance", "montecarlo"):
        argv = [command] + (["--connect", "udpin:0.0.0.0:14550"] if command in ("live", "tui") else [])
        argv += ["x.tlog"] if command == "process" else []
        assert parser.parse_args(argv + ["--filters", "20,mine"]).filters == "20,mine"
        assert parser.parse_args(argv + ["--filter", "10"]).filters == "10"  # the old spelling


def test_forwarded_outputs_name_a_users_filter_by_its_state_count(tmp_path):
    """--forward: the dialect's filter_states of a user's 8-state filter is 8, beside the 20."""
    import socket
    import time

    from pymavlink import mavutil

    from vorcal_link import dialect
    from vorcal_link.gateway import Gateway

    tlog = tmp_path / "s.tlog"
    assert cli.main(["sim", "--out", str(tlog), "--rate", "max", "--duration", "120"]) == 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    dialect.load()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="vorcal")
    s = Scenario().replace(**{"filters.mine.keep": ["na_N"]})
    gw = Gateway(s, str(tlog), designs=parse_filters("20,mine", s), forward=f"udpout:127.0.0.1:{port}",
                 replay_rate=20.0)
    seen: dict[int, int] = {}
    gw.start()
    try:
        t_end = time.monotonic() + 120  # bounds a failure only
        while time.monotonic() < t_end and not (gw.snapshot().done and len(seen) == 2 and min(seen.values()) >= 3):
            m = gcs.recv_match(type="VORCAL_FILTER_STATUS", blocking=True, timeout=0.2)
            if m is not None:
                seen[m.filter_states] = seen.get(m.filter_states, 0) + 1
    finally:
        gw.stop()
        gcs.close()
    assert set(seen) == {20, 8} and min(seen.values()) >= 3


def test_a_users_filter_names_its_measurements_and_optional_states():
    from vorcal_link import measurements

    assert config.FILTER_USES == measurements.KINDS
    over = {"gnss.enabled": True, "sensors.azimuth_bias_state": "markov", "filters.g.keep": ["na_N", "gb_N", "gb_E"],
            "filters.g.uses": ["laser", "gnss"], "filters.plain.keep": ["na_N"]}
    s = Scenario().replace(**over)
    got = available(s)
    space = model.state_space(s)
    assert got["g"].uses == ("laser", "gnss") and got["g"].optional == ("gb_N", "gb_E")
    assert got["g"].states(space) == model.STATES[:7] + ("na_N", "gb_N", "gb_E")
    assert got["plain"].states(space) == model.STATES[:7] + ("na_N",)  # b_az only if listed
    with pytest.raises(ConfigError, match=r"filters\.g\.uses"):
        Scenario().replace(**{"filters.g.uses": ["radar"]})


def test_the_treatment_line_names_the_filters_that_choose_their_own():
    from vorcal_link.filters import treatment_summary

    s = Scenario().replace(**{"filters.a.keep": ["na_N"], "filters.a.treatment": "drop",
                              "filters.b.keep": ["na_N"], "filters.b.treatment": s_default(),
                              "filters.c.keep": list(model.STATES[7:]), "filters.c.treatment": "drop"})
    designs = parse_filters("20,10,a,b,c", s)
    assert treatment_summary(s, designs) == f"{s_default()} (a: drop)"  # c keeps every state: nothing dropped


def s_default() -> str:
    return Scenario().filter.reduced_treatment
