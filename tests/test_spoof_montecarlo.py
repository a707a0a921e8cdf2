"""The spoof Monte Carlo at CI size: a 200 m pull over 5 min on standalone GNSS, laser + INS,
nonlinear truth. Six spoofed and six honest sorties; each claim is a binomial statement about
those runs, not a typed-in number."""

import numpy as np
import pytest
from scipy.stats import binom

from sim import spoof
from vorcal_link import config

RUNS = 6


@pytest.fixture(scope="module")
def result():
    base = config.load(overrides={"orbit.circuits": 0.8})  # 444 s: the pull is caught near 360 s
    return spoof.run(base, runs=RUNS, seed=3)


def test_every_spoof_is_detected_within_three_shots_of_exceeding_three_sigma(result):
    # all detected: were the miss rate 1/2 or more, 0 misses in 6 runs would have chance <= 1/64
    assert result["missed_detections"] == 0
    shots = 3 * config.load().sensors.measurement_interval_s
    # against the pull along its direction (the covariance study's definition) and in 2-D
    assert result["delay_after_3_sigma_s"]["n"] == RUNS and result["delay_after_3_sigma_s"]["max"] <= shots
    assert result["within_3_shots_2d"] == RUNS and result["delay_after_3_sigma_2d_s"]["max"] <= shots
    assert result["detected_after_spoof_start_s"]["min"] > 0  # no run raised it before the pull began


def test_honest_gnss_is_rarely_excluded(result):
    # 100 seeded sorties excluded honest GNSS once (docs/beyond/report.md); were the rate 5 % per
    # sortie, more than 3 of 6 would have chance < 1e-3
    assert result["false_alarm_runs"] <= binom.ppf(1 - 1e-3, RUNS, 0.05)
    assert result["fixes_checked_unspoofed"] > RUNS * 300  # the check ran on the honest fixes


def test_published_profile_stays_within_three_sigma_while_the_live_aided_filter_follows_the_pull(result):
    # a consistent error is outside 3 sigma with chance 0.0027: in 6 runs at one epoch, 2 or more
    # has chance 1.1e-4; the worst of the orbit's epochs (strongly correlated) is held to that
    limit = binom.ppf(1 - 1e-4, RUNS, 0.0027)
    for key in ("spoofed_published", "unspoofed_published", "spoofed_reference", "unspoofed_live"):
        assert result[key]["worst_epoch_runs_outside"] <= limit, (key, result[key])
    # the test can fail: the GNSS-aided filter as it ran followed the pull out of its sigma
    assert result["spoofed_live"]["max_abs_ratio"] > 5.0
    assert result["spoofed_live"]["worst_epoch_runs_outside"] == RUNS


def test_the_study_report_states_them(result):
    from vorcal_link.commands.beyond import spoof_lines

    text = "\n".join(spoof_lines(result, RUNS, 3))
    assert f"| missed detections (spoofed runs never excluded) | 0 of {RUNS} |" in text
    assert f"{result['within_3_shots']} of {RUNS} within 3 shots (90 s)" in text
    assert "`vorcal beyond --spoof-runs 6 --spoof-seed 3`" in text
    assert f"| published | {result['spoofed_published']['fraction_outside_3_sigma']:.2%} |" in text


def test_fly_is_seeded():
    s = config.load(overrides={"orbit.circuits": 0.1, **spoof.SPOOF})
    a = spoof.fly(s, 2, np.random.default_rng(1))
    b = spoof.fly(s, 2, np.random.default_rng(1))
    np.testing.assert_array_equal(a.ratio_live, b.ratio_live)
