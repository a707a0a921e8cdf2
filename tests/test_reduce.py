"""`vorcal reduce`: the batched search against the step-by-step covariance analysis run one
design at a time (brute force), the greedy search against the exhaustive one, the noise tuning
against its own definition, and the command with --save."""

import itertools
import json
import tomllib

import numpy as np
import pytest

from sim.trajectory import generate
from vorcal_link import analysis, cli, config, model, reduction
from vorcal_link.config import Scenario
from vorcal_link.filters import INS, available

SHORT = {"orbit.circuits": 0.4}
# irregular updates: a straight leg before the turn, a blank arc, one transition matrix
AWKWARD = {"orbit.circuits": 0.5, "orbit.transit_s": 40.0, "faults.outage_from_deg": 20.0,
           "faults.outage_to_deg": 60.0, "faults.outage_circuit": 0, "filter.constant_transition": True}
NAMES = reduction.markov_states(Scenario())


def _setup(over):
    s = Scenario().replace(**over)
    traj = generate(s, s.filter.step_s)
    return s, traj, reduction.intervals(s, traj)


def _mask(keep):
    return np.array([[k in keep for k in NAMES]])


# optional states (resolver azimuth bias, GNSS bias) and GNSS fixes between the laser shots
OPTIONAL = {"orbit.circuits": 0.25, "sensors.azimuth_bias_state": "markov", "gnss.enabled": True,
            "gnss.rate_hz": 0.2, "gnss.velocity": True}


@pytest.mark.parametrize("over", [SHORT, AWKWARD, OPTIONAL], ids=["short", "awkward", "optional"])
def test_batched_numbers_are_the_step_by_step_analysis(over):
    """Claimed and true sigma_cal, before and after every update, for subsets of several sizes,
    all three treatments and a noise scale: the same as analysis.analyse on each design."""
    s, traj, iv = _setup(over)
    names = reduction.markov_states(s)
    rng = np.random.default_rng(3)
    keeps = [(), tuple(names)] + [tuple(sorted(rng.choice(names, k, replace=False))) for k in (1, 3, 5, 9)]
    masks = np.array([[k in keep for k in names] for keep in keeps])
    assert iv.epochs[0] > 0 if over is AWKWARD else iv.epochs[0] == 0
    if over is OPTIONAL:
        assert len(names) == 17 and iv.uses == ("laser", "gnss", "gnss_velocity")
        assert not iv.available.all() and iv.available[:, 3:].all()  # GNSS at updates without a shot
    for treatment, scale in (("noise", 1.0), ("noise", 3.0), ("consider", 1.0), ("drop", 1.0)):
        got = reduction.evaluate(iv, masks, treatment, scale)
        cands = reduction.candidates(iv, masks, treatment, got, scale)
        designs = [c.design(f"d{i}") for i, c in enumerate(cands)]
        ref = analysis.analyse(s, traj, designs)
        for i, d in enumerate(designs):
            r = ref[d.name]
            pairs = ((got.true_post, r.cal_sigma_true_post_deg), (got.true_prior, r.cal_sigma_true_prior_deg),
                     (got.claimed_post, r.cal_sigma_post_deg), (got.claimed_prior, r.cal_sigma_prior_deg))
            for mine, theirs in pairs:
                np.testing.assert_allclose(mine[i], theirs[iv.epochs], rtol=1e-9, err_msg=f"{treatment} {keeps[i]}")


def _brute_force_window_max(s, traj, iv, keeps, treatment):
    """The ranking number from analysis.analyse, one design per subset."""
    w, _ = reduction.ranking_window(iv)
    out = {}
    for keep in keeps:
        c = reduction.candidates(iv, _mask(keep), treatment, reduction.evaluate(iv, _mask(keep), treatment))[0]
        r = analysis.analyse(s, traj, [c.design("x")])["x"]
        out[keep] = float(r.cal_sigma_true_post_deg[iv.epochs][w].max())
    return out


def test_exhaustive_search_ranks_as_brute_force():
    s, traj, iv = _setup(SHORT)
    ranked, how = reduction.search(iv, 8, "noise")
    assert how == "exhaustive (13 subsets)" and len(ranked) == 13 and all(c.n == 8 for c in ranked)
    brute = _brute_force_window_max(s, traj, iv, [(k,) for k in NAMES], "noise")
    order = sorted(brute, key=brute.get)
    assert [c.keep for c in ranked] == order
    np.testing.assert_allclose([c.true_max for c in ranked], [brute[k] for k in order], rtol=1e-9)
    assert ranked[0].true_max < ranked[-1].true_max  # the ranking separates them


def test_greedy_search_ends_where_no_swap_improves():
    """Forced to search greedily (exhaustive limit 0): the result is a 1-swap local optimum, checked
    by evaluating every swap, and here the global optimum of the exhaustive search."""
    _, _, iv = _setup(SHORT)
    exhaustive, _ = reduction.search(iv, 9, "drop")
    greedy, how = reduction.search(iv, 9, "drop", exhaustive_limit=0)
    assert how.startswith("greedy elimination") and len(greedy) < len(exhaustive) == 78
    best = greedy[0]
    kept = [NAMES.index(k) for k in best.keep]
    swaps = [tuple(sorted((set(kept) - {a}) | {b})) for a in kept for b in range(13) if b not in kept]
    masks = np.zeros((len(swaps), 13), bool)
    for i, c in enumerate(swaps):
        masks[i, list(c)] = True
    others = reduction.candidates(iv, masks, "drop", reduction.evaluate(iv, masks, "drop"))
    assert min(reduction.rank_key(c) for c in others) >= reduction.rank_key(best)
    assert best.keep == exhaustive[0].keep


def test_tuned_noise_is_the_smallest_consistent_scale():
    s, traj, iv = _setup(SHORT)
    picks = [c for c in reduction.search(iv, 10, "noise")[0][:2]]
    tuned = reduction.tune_noise(iv, picks)
    assert len(tuned) == 2
    for c in tuned:
        r = analysis.analyse(s, traj, [c.design("t")])["t"]  # consistent by the step-by-step analysis
        ep = iv.epochs
        assert np.all(r.cal_sigma_post_deg[ep] >= r.cal_sigma_true_post_deg[ep] * (1 - 1e-9))
        assert np.all(r.cal_sigma_prior_deg[ep] >= r.cal_sigma_true_prior_deg[ep] * (1 - 1e-9))
        if c.noise_scale > 0.1 * 1.001:  # and a little less noise is not
            less = reduction.candidates(iv, _mask(c.keep), "noise",
                                        reduction.evaluate(iv, _mask(c.keep), "noise", c.noise_scale * 0.97),
                                        c.noise_scale * 0.97)[0]
            assert not less.consistent


def test_command_table_json_png_and_save(tmp_path, capsys):
    user = tmp_path / "mine.toml"
    user.write_text("# my sortie\n[orbit]\ncircuits = 0.4\n")
    before = user.read_text()
    out = tmp_path / "out"
    argv = ["reduce", "--scenario", str(user), "--states", "8", "--json", "--out", str(out), "--plot", "2"]
    assert cli.main(argv + ["--save", "best8"]) == 0
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    size = doc["sizes"]["8"]
    assert set(size["how"]) == {"noise", "consider", "drop"} and size["evaluated"] == 39
    assert size["check_max_rel_diff"] < 1e-9  # the plotted step-by-step analysis agrees
    assert (out / "reduce_8.png").stat().st_size > 10_000 and json.loads((out / "reduce.json").read_text())
    assert "100%" in cap.err and "saved [filters.best8]" in cap.err
    best = size["best"]
    text = user.read_text()
    assert text.startswith(before)  # the user's text is kept as it was
    s = config.load(user)
    d = available(s)["best8"]
    assert d.keep == INS + tuple(best["keep"]) and d.treatment == best["treatment"]
    # a second save of that name needs --force, and leaves the file alone without it
    assert cli.main(argv + ["--save", "best8"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"vorcal reduce: error: --save: {user} already defines [filters.best8]; --force replaces it"]
    assert user.read_text() == text
    assert cli.main(argv + ["--save", "best8", "--force", "--treatments", "drop"]) == 0
    capsys.readouterr()
    data = tomllib.loads(user.read_text())
    assert data["filters"]["best8"]["treatment"] == "drop" and user.read_text().startswith(before)
    assert user.read_text().count("[filters.best8]") == 1
    # the saved filter runs in the other commands
    assert cli.main(["covariance", "--scenario", str(user), "--filters", "20,best8", "--json",
                     "--out", str(tmp_path / "cov")]) == 0
    assert list(json.loads(capsys.readouterr().out)["filters"]) == ["20", "best8"]


def test_rank_by_orders_the_picks_and_the_comparison(tmp_path, capsys):
    for rank_by, column in (("rms", "true_rms_deg"), ("end", "true_end_deg")):
        assert cli.main(["reduce", "--set", "orbit.circuits=0.4", "--states", "8", "--treatments", "drop,noise",
                         "--plot", "0", "--top", "26", "--rank-by", rank_by, "--json", "--out", str(tmp_path)]) == 0
        doc = json.loads(capsys.readouterr().out)
        picks = doc["sizes"]["8"]["picks"]
        assert len(picks) == 26 and [p[column] for p in picks] == sorted(p[column] for p in picks)
        best, ref = picks[0], doc["reference"]
        assert best["vs_20_pct"] == pytest.approx(100 * (best[column] / ref[column] - 1), rel=1e-9)


def test_save_to_a_new_file_carries_the_overrides(tmp_path, capsys):
    target = tmp_path / "new.toml"
    assert cli.main(["reduce", "--set", "orbit.circuits=0.4", "--set", "sensors.range_sigma_m=8", "--states", "8",
                     "--treatments", "noise", "--plot", "0", "--out", str(tmp_path / "o"), "--save", "n8",
                     "--save-to", str(target)]) == 0
    assert "rank" in capsys.readouterr().out
    s = config.load(target)
    assert s.orbit.circuits == 0.4 and s.sensors.range_sigma_m == 8.0 and "n8" in available(s)


def test_a_saved_pick_with_optional_states_is_the_filter_that_was_searched(tmp_path, capsys):
    target = tmp_path / "az.toml"
    over = ["--set", "orbit.circuits=0.4", "--set", "sensors.azimuth_bias_state=markov", "--set",
            "gnss.enabled=true", "--set", "gnss.rate_hz=0.1"]
    assert cli.main(["reduce", *over, "--states", "18", "--treatments", "drop", "--plot", "1", "--json",
                     "--out", str(tmp_path / "o"), "--save", "az", "--save-to", str(target)]) == 0
    doc = json.loads(capsys.readouterr().out)
    size = doc["sizes"]["18"]
    assert size["how"]["drop"].startswith("greedy") and size["check_max_rel_diff"] < 1e-9
    best = size["best"]
    s = config.load(target)
    d = available(s)["az"]
    assert set(d.states(model.state_space(s))) == set(INS) | set(best["keep"])
    assert d.uses == ("laser", "gnss") and d.treatment == "drop"


@pytest.mark.parametrize("argv, words", [
    (["--states", "30"], "--states"),
    (["--states", "ten"], "--states"),
    (["--treatments", "noise,ignore"], "--treatments"),
    (["--states", "10,12", "--save", "x"], "one filter size"),
    (["--states", "10", "--save", "12"], "built-in"),
    (["--states", "10", "--save", "a b"], "a filter name"),
])
def test_bad_input_is_one_line(tmp_path, capsys, argv, words):
    assert cli.main(["reduce", "--out", str(tmp_path)] + argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0]


def test_every_size_is_searched_within_the_exhaustive_limit():
    assert max(len(list(itertools.combinations(range(13), k))) for k in range(14)) == reduction.EXHAUSTIVE_LIMIT
