"""Scenario configuration: defaults are the paper's tables, bad input is named."""

import pytest

from vorcal_link import config
from vorcal_link.config import ConfigError, Scenario


def test_shipped_nominal_file_is_the_paper_defaults():
    assert config.load() == Scenario()


def test_paper_tables_are_the_defaults():
    s = Scenario()
    assert (s.ins.gyro_bias_sigma, s.ins.gyro_bias_tau_s) == (1.1e-7, 5 * 3600)
    assert (s.baro.h2_sigma_m, s.sensors.range_bias_tau_s) == (25.0, 180.0)
    assert (s.orbit.radius_m, s.orbit.speed_mps, s.orbit.direction) == (10_000.0, 113.2, "cw")
    assert (s.station.lat_deg, s.orbit.start_bearing_deg) == (60.0, 0.0)


def test_set_overrides_any_field_with_toml_values():
    over = config.parse_set_options(["sensors.range_sigma_m=10", "earth.rate=0", "orbit.direction=ccw"])
    s = config.load(overrides=over)
    assert s.sensors.range_sigma_m == 10.0 and s.earth.rate == 0.0 and s.orbit.direction == "ccw"


@pytest.mark.parametrize(
    "key, value, words",
    [
        ("sensors.range_sigmaa_m", 5, "sensors.range_sigmaa_m"),
        ("nosuch.key", 1, "nosuch.key"),
        ("sensors.range_sigma_m", -1, "sensors.range_sigma_m"),
        ("orbit.radius_m", 0, "orbit.radius_m"),
        ("sensors.measurement_interval_s", 2.5, "sensors.measurement_interval_s"),
        ("orbit.direction", "up", "orbit.direction"),
        ("orbit.speed_mps", "fast", "orbit.speed_mps"),
        ("baro.h1_tau_s", 0, "baro.h1_tau_s"),
    ],
)
def test_bad_values_name_the_key(key, value, words):
    with pytest.raises(ConfigError, match=words.replace(".", r"\.")):
        Scenario().replace(**{key: value})


def test_unknown_key_in_file_is_named(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[orbit]\nradius = 5000\n")
    with pytest.raises(ConfigError, match=r"orbit\.radius"):
        config.load(p)


def test_broken_toml_and_missing_file(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[orbit\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        config.load(p)
    with pytest.raises(ConfigError, match="cannot read"):
        config.load(tmp_path / "missing.toml")
