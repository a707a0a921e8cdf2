"""Typed scenario configuration, loaded from TOML.

The defaults are the paper's Tables 1-4 (Smestad, §5.4). Everything a study changes is a field
here, so a sensitivity run needs no file: ``--set sensors.range_sigma_m=10``.

Validation is strict: an unknown key, a wrong type, a negative sigma or a zero radius raises
:class:`ConfigError` naming the key, which the CLI turns into a one-line message and exit 2.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import VorcalError


class ConfigError(VorcalError, ValueError):
    """A scenario key or value is wrong; the message names the key."""


HOUR = 3600.0


@dataclass
class InsConfig:
    """Inertial instruments (Table 1) and initial INS uncertainty (Table 3)."""

    gyro_bias_sigma: float = 1.1e-7  # rad/s (1.5 meru)
    gyro_bias_tau_s: float = 5 * HOUR
    gyro_scale_sigma: float = 0.002
    gyro_scale_tau_s: float = 5 * HOUR
    accel_bias_sigma: float = 0.001  # m/s^2
    accel_bias_tau_s: float = 3 * HOUR
    accel_scale_sigma: float = 0.001
    accel_scale_tau_s: float = 3 * HOUR
    position_sigma_m: float = 3000.0
    velocity_sigma_mps: float = 0.9
    tilt_sigma_rad: float = 0.15e-3
    heading_sigma_rad: float = 3.6e-3
    grade: float = 1.0
    """Multiplier on the instrument sigmas (an INS three times worse: grade = 3)."""
    alignment_scales_with_grade: bool = True
    """Tilt and heading after alignment follow the instruments: tilt ~ accel bias / g and heading
    ~ east gyro drift / (Earth rate cos L), so both scale with the grade as well."""


@dataclass
class BaroConfig:
    """Barometric altitude errors (Table 1): fast sensor noise and slow datum error."""

    h1_sigma_m: float = 5.0
    h1_tau_s: float = 5.0
    h2_sigma_m: float = 25.0
    h2_tau_s: float = 3 * HOUR


@dataclass
class SensorConfig:
    """Laser range-finder and resolvers (Tables 1 and 2)."""

    range_sigma_m: float = 5.0
    range_noise: str = "triangular"
    """Shape of the range discretisation noise in the simulator: triangular or gaussian."""
    range_bias_sigma_m: float = 1.0
    range_bias_tau_s: float = 180.0
    azimuth_sigma_rad: float = 3.5e-3
    elevation_sigma_rad: float = 3.5e-3
    azimuth_bias_rad: float = 0.0
    """Resolver azimuth bias the simulator adds to every reading (paper §6.2 c)."""
    azimuth_bias_state: str = "off"
    """Carry the resolver azimuth bias as a state: off (the paper's 20 states), constant (a
    random constant) or markov (first-order, ``azimuth_bias_state_tau_s``)."""
    azimuth_bias_state_sigma_rad: float = 3.5e-3
    """Prior sigma of the azimuth-bias state (one resolver noise sigma)."""
    azimuth_bias_state_tau_s: float = 3600.0
    measurement_interval_s: float = 30.0
    target_cycle: list[int] = field(default_factory=lambda: [0])
    """Which target each successive laser shot is on, cycled: 0 is the VOR station, 1.. the
    ``[[targets]]`` in order. [0, 1] alternates the VOR and target 1 every interval."""


@dataclass
class OrbitConfig:
    """The sortie flown about the station (Table 4)."""

    radius_m: float = 10_000.0
    altitude_m: float = 1000.0
    """Height above the station."""
    speed_mps: float = 113.2
    direction: str = "cw"
    start_bearing_deg: float = 0.0
    """Bearing from the station of the first point of the circle; 0 = due north."""
    circuits: float = 2.0
    transit_s: float = 0.0
    """Straight leg flown towards the circle before the turn begins."""
    pattern: str = "circle"
    """circle, or an ellipse (semi-axes radius and radius x ellipse_ratio)."""
    ellipse_ratio: float = 0.7


@dataclass
class EarthConfig:
    rate: float = 7.292115e-5
    """Earth rotation rate, rad/s; set 0 to see what gyrocompassing contributes."""
    gravity: float = 9.81
    radius_m: float = 6_371_000.0
    """Radius of the spherical Earth used by the error model (not by the geodesy)."""


@dataclass
class StationConfig:
    """The VOR under test and its error profile as the simulator flies it."""

    lat_deg: float = 60.0
    lon_deg: float = 11.0
    alt_m: float = 200.0
    ident: str = "KJE"
    frequency_khz: int = 112_300
    declination_deg: float = 3.0
    """Magnetic declination, east positive: magnetic radial = true bearing - declination."""
    alignment_deg: float = 0.5
    harmonics_deg: list[float] = field(default_factory=lambda: [0.4, 0.3, 0.2])
    """Amplitudes of the 2-, 4- and 8-cycle error terms (duantal, quadrantal, octantal)."""
    harmonic_phases_deg: list[float] = field(default_factory=lambda: [30.0, 10.0, 0.0])
    scalloping_deg: float = 0.0
    scalloping_cycles: int = 40
    receiver_sigma_deg: float = 0.05
    receiver_rate_hz: float = 5.0


@dataclass
class FilterConfig:
    step_s: float = 1.0
    """Propagation sub-step."""
    model: str = "full"
    """Filter ('computer') model: full = with Coriolis and transport terms, as the INS flies
    (the default: the paper's A11 without them is overconfident against that truth); paper =
    A11 as published (``vorcal paper`` uses it to reproduce the paper)."""
    constant_transition: bool = False
    """Use one transition matrix for the whole sortie, built with zero velocity (§6 f)."""
    reduced_treatment: str = "consider"
    """How reduced filters handle dropped states: consider (Schmidt: carried in the covariance,
    never updated; the default, because its claimed sigma is its true one on sorties of any
    length), noise (added process and measurement noise; over 10 circuits the 10-state filter
    then claims 0.66 of its true sigma) or drop (ignored)."""
    gate_probability: float = 0.9999
    """Innovation gate: chi-square probability per measurement component (0 turns it off)."""
    added_noise_horizon_s: float = 600.0
    """Dropped Markov states become white noise of intensity 2 sigma^2 min(T, horizon)."""


@dataclass
class TruthConfig:
    model: str = "full"
    """Truth error model for analysis and Monte Carlo: paper or full (with Coriolis)."""
    ins: str = "linear"
    """Monte-Carlo truth: linear error model, or a nonlinear INS mechanization."""


@dataclass
class FaultConfig:
    outage_from_deg: float = 0.0
    outage_to_deg: float = 0.0
    """No laser or angle measurements while the bearing is inside this arc (a cloud)."""
    outage_circuit: int = 1
    """Which circuit (0-based) the outage happens on."""
    outlier_fraction: float = 0.0
    outlier_short_m: float = 300.0
    """Laser returns from an object near the station: short by this much."""
    gnss_spoof_m: float = 0.0
    """A spoofer drags the simulated GNSS fix this far off the truth (0: no spoofer)."""
    gnss_spoof_start_s: float = 600.0
    """Sortie time at which the spoofer starts pulling."""
    gnss_spoof_ramp_s: float = 300.0
    """How long the pull takes to reach ``gnss_spoof_m`` (a smooth S-curve), then held."""
    gnss_spoof_bearing_deg: float = 90.0
    """Direction the fix is dragged in (true, 90 = east)."""
    gnss_jam_s: list[float] = field(default_factory=list)
    """[start, end] s of sortie time a jammer denies GNSS: the receiver reports no fix."""


@dataclass(frozen=True)
class GnssGrade:
    """Receiver error of one GNSS grade: white noise plus a first-order Gauss-Markov bias per
    axis (sigma in m, m/s; T in s)."""

    white_horizontal_m: float
    white_vertical_m: float
    bias_horizontal_m: float
    bias_vertical_m: float
    bias_tau_s: float
    velocity_mps: float


GNSS_GRADES = {
    # the standalone grade (L1 C/A, no augmentation); vertical about 1.6-2x horizontal,
    # as the GPS SPS performance standard's 95 % figures (horizontal 8 m, vertical 13 m) are
    "standalone": GnssGrade(2.5, 4.0, 1.5, 3.0, 300.0, 0.10),
    # SBAS (WAAS/EGNOS): typical 95 % accuracy 1-2 m horizontal, 2-3 m vertical in the providers'
    # performance reports; most of it is the slowly varying ionospheric residual
    "sbas": GnssGrade(0.7, 1.0, 0.5, 0.8, 600.0, 0.05),
    # RTK fixed: receiver datasheets give ~1 cm + 1 ppm horizontal, ~2 cm vertical, with a
    # short-correlated multipath part
    "rtk": GnssGrade(0.02, 0.03, 0.01, 0.02, 60.0, 0.02),
}


@dataclass
class GnssConfig:
    """GNSS aiding: a position fix (and optionally velocity) in the same filter framework."""

    enabled: bool = False
    """Adds the receiver bias states gb_N, gb_E, gb_D to the model and GNSS to the simulator."""
    grade: str = "standalone"
    """standalone, sbas or rtk (:data:`GNSS_GRADES`)."""
    rate_hz: float = 1.0
    velocity: bool = False
    """Also fuse the receiver's velocity (white noise of the grade's velocity sigma)."""
    outages_s: list[float] = field(default_factory=list)
    """[start, end, start, end, ...] s from the start of the sortie with no GNSS (jamming)."""

    def grade_values(self) -> GnssGrade:
        return GNSS_GRADES[self.grade]


@dataclass
class TargetConfig:
    """A surveyed reflector the laser and resolvers can be aimed at: a geodetic position, or
    an offset from the VOR station (north_m, east_m along the surface, up_m above it)."""

    name: str = ""
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_m: float | None = None
    north_m: float = 0.0
    east_m: float = 0.0
    up_m: float = 0.0


@dataclass
class SimConfig:
    seed: int = 1
    runs: int = 200


@dataclass
class CalibrationConfig:
    bin_deg: float = 10.0
    max_point_sigma_deg: float = 0.35
    """A VOR sample enters the profile only once the position is good enough: its calibration
    sigma at most this (the paper starts the VOR error calculation once the position error has
    become small, §3 step 5). Points before that are still published, marked not binned."""
    alignment_tol_deg: float = 2.0
    bends_tol_deg: float = 3.5
    roughness_tol_deg: float = 3.0


@dataclass
class FilterSpec:
    """A filter defined by name in the scenario, ``[filters.NAME]``: which states it keeps."""

    keep: list[str] = field(default_factory=list)
    """States estimated besides the 7 INS errors (every filter keeps those), e.g. ["na_N", "sa_N"]."""
    treatment: str = ""
    """noise, consider or drop for the states it leaves out; empty: filter.reduced_treatment."""
    noise_scale: float = 1.0
    """Multiplier on the noise the dropped states add (noise treatment): above 1 is cautious."""
    uses: list[str] = field(default_factory=lambda: ["laser"])
    """Measurements it fuses: laser (with the resolvers), gnss, gnss_velocity. Of the optional
    states (b_az, gb_N, gb_E, gb_D) it estimates exactly those ``keep`` lists."""


FILTER_USES = ("laser", "gnss", "gnss_velocity")
FILTER_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-")


@dataclass
class Scenario:
    ins: InsConfig = field(default_factory=InsConfig)
    baro: BaroConfig = field(default_factory=BaroConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    orbit: OrbitConfig = field(default_factory=OrbitConfig)
    earth: EarthConfig = field(default_factory=EarthConfig)
    station: StationConfig = field(default_factory=StationConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    truth: TruthConfig = field(default_factory=TruthConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    filters: dict[str, FilterSpec] = field(default_factory=dict)
    """User-defined filters by name (``[filters.NAME]``), beside the built-in 20, 12 and 10."""
    gnss: GnssConfig = field(default_factory=GnssConfig)
    targets: list[TargetConfig] = field(default_factory=list)
    """Surveyed reflectors, target 1.. in order (target 0 is the VOR station)."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, **overrides: Any) -> Scenario:
        """A copy with dotted-key overrides, e.g. ``replace(**{"orbit.radius_m": 5000})``."""
        return apply_overrides(self, overrides)


CHOICES = {
    "sensors.range_noise": ("triangular", "gaussian"),
    "orbit.direction": ("cw", "ccw"),
    "orbit.pattern": ("circle", "ellipse"),
    "filter.model": ("paper", "full"),
    "filter.reduced_treatment": ("noise", "consider", "drop"),
    "truth.model": ("paper", "full"),
    "truth.ins": ("linear", "nonlinear"),
    "sensors.azimuth_bias_state": ("off", "constant", "markov"),
    "gnss.grade": tuple(GNSS_GRADES),
}
NON_NEGATIVE_SUFFIXES = ("_sigma", "_sigma_m", "_sigma_mps", "_sigma_rad", "_sigma_deg", "_tol_deg")
POSITIVE = {
    "orbit.radius_m", "orbit.speed_mps", "orbit.circuits", "filter.step_s",
    "sensors.measurement_interval_s", "earth.gravity", "earth.radius_m", "calibration.bin_deg",
    "station.receiver_rate_hz", "ins.grade", "sim.runs", "orbit.ellipse_ratio", "gnss.rate_hz",
}


def _coerce(key: str, value: Any, typ: Any) -> Any:
    origin = typing.get_origin(typ)
    if origin is list:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        return [_coerce(key, v, typing.get_args(typ)[0]) for v in value]
    if typ is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0"):
            return value.lower() in ("true", "1")
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int | str | float):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        try:
            out = int(value)
        except ValueError:
            raise ConfigError(f"{key}: expected an integer, got {value!r}") from None
        if isinstance(value, float) and out != value:
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return out
    if typ is float:
        if isinstance(value, bool):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        try:
            out = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{key}: expected a number, got {value!r}") from None
        if not math.isfinite(out):
            raise ConfigError(f"{key}: must be finite, got {value!r}")
        return out
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported type")  # pragma: no cover - schema bug


def _section_types(section: Any) -> dict[str, Any]:
    return _types_of(type(section))


@functools.cache
def _types_of(cls: type) -> dict[str, Any]:
    """A dataclass's field types, its string annotations evaluated once per class (each call of
    get_type_hints compiles them anew, and a Monte Carlo applies dozens of overrides)."""
    return typing.get_type_hints(cls)


def apply_overrides(scenario: Scenario, overrides: dict[str, Any]) -> Scenario:
    """Return a validated copy of ``scenario`` with ``{"section.key": value}`` applied."""
    out = _deepcopy(scenario)
    for dotted, value in overrides.items():
        section_name, _, key = dotted.partition(".")
        if section_name == "filters":
            _set_filter_key(out, dotted, value)
            continue
        if not key or not hasattr(out, section_name) or not dataclasses.is_dataclass(getattr(out, section_name)):
            raise ConfigError(f"unknown scenario key '{dotted}'")
        section = getattr(out, section_name)
        types = _section_types(section)
        if key not in types:
            raise ConfigError(f"unknown scenario key '{dotted}'")
        setattr(section, key, _coerce(dotted, value, types[key]))
    validate(out)
    return out


def _set_filter_key(out: Scenario, dotted: str, value: Any) -> None:
    """``filters.NAME.key = value``: creates the filter NAME on its first key."""
    parts = dotted.split(".")
    if len(parts) != 3 or not parts[1]:
        raise ConfigError(f"unknown scenario key '{dotted}' (a filter's keys are filters.NAME.key)")
    _, name, key = parts
    if not set(name) <= FILTER_NAME_CHARS:
        raise ConfigError(f"filters.{name}: a filter name uses only letters, digits, '_' and '-'")
    types = _types_of(FilterSpec)
    if key not in types:
        raise ConfigError(f"unknown scenario key '{dotted}' (a filter has {', '.join(types)})")
    spec = out.filters.setdefault(name, FilterSpec())
    setattr(spec, key, _coerce(dotted, value, types[key]))


def _deepcopy(scenario: Scenario) -> Scenario:
    import copy

    return copy.deepcopy(scenario)


MAX_SORTIE_S = 8 * 3600.0
"""Longest sortie the simulator, the covariance analysis and the Monte Carlo accept: they hold
the sortie in memory (about 300 MB for six hours); a longer one is refused up front."""
MAX_RADIUS_M = 400_000.0  # beyond any VOR's service volume (about 130 NM at altitude)


def sortie_duration_s(s: Scenario) -> float:
    """Flying time of the orbit: circuits x circumference / speed."""
    return s.orbit.circuits * 2 * math.pi * s.orbit.radius_m / s.orbit.speed_mps


def validate(s: Scenario) -> None:
    """Raise :class:`ConfigError` for the first value that makes no physical sense."""
    for section_field in dataclasses.fields(s):
        section = getattr(s, section_field.name)
        if section_field.name == "filters" or not dataclasses.is_dataclass(section):
            continue
        for f in dataclasses.fields(section):
            key = f"{section_field.name}.{f.name}"
            value = getattr(section, f.name)
            if key in CHOICES and value not in CHOICES[key]:
                raise ConfigError(f"{key}: must be one of {', '.join(CHOICES[key])}, got {value!r}")
            if isinstance(value, int | float) and not isinstance(value, bool):
                if f.name.endswith(NON_NEGATIVE_SUFFIXES) and value < 0:
                    raise ConfigError(f"{key}: must not be negative, got {value}")
                if f.name.endswith("_tau_s") and value <= 0:
                    raise ConfigError(f"{key}: time constant must be positive, got {value}")
                if key in POSITIVE and value <= 0:
                    raise ConfigError(f"{key}: must be positive, got {value}")
    interval, step = s.sensors.measurement_interval_s, s.filter.step_s
    ratio = interval / step
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(
            f"sensors.measurement_interval_s: {interval} s is not a multiple of "
            f"filter.step_s = {step} s"
        )
    if not -90.0 < s.station.lat_deg < 90.0:
        raise ConfigError(f"station.lat_deg: must lie strictly between -90 and 90, got {s.station.lat_deg}")
    if not 0.0 <= s.filter.gate_probability < 1.0:
        raise ConfigError("filter.gate_probability: must lie in [0, 1)")
    if not 0.0 <= s.faults.outlier_fraction <= 1.0:
        raise ConfigError("faults.outlier_fraction: must lie in [0, 1]")
    if s.faults.gnss_spoof_m < 0 or s.faults.gnss_spoof_ramp_s <= 0:
        raise ConfigError("faults.gnss_spoof_m must not be negative and faults.gnss_spoof_ramp_s must be positive")
    jam = s.faults.gnss_jam_s
    if len(jam) % 2 or any(b < a for a, b in zip(jam[::2], jam[1::2], strict=True)):
        raise ConfigError("faults.gnss_jam_s: expected [start, end, ...] pairs with end >= start")
    if s.orbit.altitude_m < 0:
        raise ConfigError(f"orbit.altitude_m: must not be negative, got {s.orbit.altitude_m}")
    if s.orbit.radius_m > MAX_RADIUS_M:
        raise ConfigError(f"orbit.radius_m: at most {MAX_RADIUS_M:.0f} m (a VOR's service volume), "
                          f"got {s.orbit.radius_m:g}")
    if sortie_duration_s(s) > MAX_SORTIE_S:
        raise ConfigError(f"orbit: {s.orbit.circuits:g} circuits of {s.orbit.radius_m:g} m at "
                          f"{s.orbit.speed_mps:g} m/s last {sortie_duration_s(s) / 3600:.4g} h; at most "
                          f"{MAX_SORTIE_S / 3600:.0f} h is simulated or analysed (fewer circuits)")
    if len(s.station.harmonics_deg) != len(s.station.harmonic_phases_deg):
        raise ConfigError("station.harmonic_phases_deg: needs one phase per harmonic")
    for name, spec in s.filters.items():
        if spec.treatment not in ("",) + CHOICES["filter.reduced_treatment"]:
            raise ConfigError(f"filters.{name}.treatment: must be one of "
                              f"{', '.join(CHOICES['filter.reduced_treatment'])}, got {spec.treatment!r}")
        if not spec.noise_scale > 0:
            raise ConfigError(f"filters.{name}.noise_scale: must be positive, got {spec.noise_scale}")
        bad = [u for u in spec.uses if u not in FILTER_USES]
        if bad or not spec.uses:
            raise ConfigError(f"filters.{name}.uses: choose from {', '.join(FILTER_USES)}, got {spec.uses!r}")
    if not s.sensors.target_cycle:
        raise ConfigError("sensors.target_cycle: needs at least one target")
    for i in s.sensors.target_cycle:
        if not 0 <= i <= len(s.targets):
            raise ConfigError(f"sensors.target_cycle: target {i} does not exist (0 is the station, "
                              f"1..{len(s.targets)} the [[targets]])")
    out = s.gnss.outages_s
    if len(out) % 2 or any(b < a for a, b in zip(out[::2], out[1::2], strict=True)):
        raise ConfigError("gnss.outages_s: expected [start, end, ...] pairs with end >= start")
    for j, tg in enumerate(s.targets, 1):
        given = [v is not None for v in (tg.lat_deg, tg.lon_deg)]
        if any(given) and not all(given):
            raise ConfigError(f"targets[{j}]: give both lat_deg and lon_deg, or an offset from the station")
        if tg.lat_deg is not None and not -90.0 < tg.lat_deg < 90.0:
            raise ConfigError(f"targets[{j}].lat_deg: must lie strictly between -90 and 90, got {tg.lat_deg}")


TARGET_TYPES = {"name": str, "lat_deg": float, "lon_deg": float, "alt_m": float, "north_m": float,
                "east_m": float, "up_m": float}


def parse_targets(items: Any) -> list[TargetConfig]:
    """``[[targets]]`` tables -> :class:`TargetConfig`, naming an unknown key or a wrong type."""
    if not isinstance(items, list) or not all(isinstance(i, dict) for i in items):
        raise ConfigError("targets: expected [[targets]] tables")
    out = []
    for j, item in enumerate(items, 1):
        kw = {}
        for key, value in item.items():
            if key not in TARGET_TYPES:
                raise ConfigError(f"unknown scenario key 'targets[{j}].{key}'")
            kw[key] = _coerce(f"targets[{j}].{key}", value, TARGET_TYPES[key])
        out.append(TargetConfig(**{"name": f"target {j}", **kw}))
    return out


def from_dict(data: dict[str, Any], base: Scenario | None = None) -> Scenario:
    """Build a scenario from nested TOML-like data, rejecting unknown keys."""
    flat: dict[str, Any] = {}
    base = _deepcopy(base or Scenario())
    for section, body in data.items():
        if section == "targets":
            base.targets = parse_targets(body)
            continue
        if not isinstance(body, dict):
            raise ConfigError(f"unknown scenario key '{section}' (expected a [section])")
        for key, value in body.items():
            if section == "filters":  # [filters.NAME] tables
                if not isinstance(value, dict):
                    raise ConfigError(f"filters.{key}: expected a table [filters.{key}]")
                flat.update({f"filters.{key}.{k}": v for k, v in value.items()})
                if not value:
                    flat[f"filters.{key}.keep"] = []
                continue
            flat[f"{section}.{key}"] = value
    return apply_overrides(base, flat)


NOMINAL = Path(__file__).with_name("scenarios") / "nominal.toml"
"""The shipped scenario (a plain path: importlib.resources would cost every command 5 ms to import)."""


def load(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> Scenario:
    """Load a scenario TOML file (default: the shipped nominal one) and apply overrides."""
    if path is None:
        text = NOMINAL.read_text(encoding="utf-8")
        name = "nominal.toml"
    else:
        try:
            text = Path(path).read_text()
        except OSError as exc:
            raise ConfigError(f"cannot read scenario file '{path}': {exc.strerror}") from None
        name = str(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{name}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(f"{name}: nested too deeply to be a scenario") from None
    scenario = from_dict(data)
    return apply_overrides(scenario, overrides or {})


def parse_set_options(items: list[str] | None) -> dict[str, Any]:
    """Parse ``key=value`` strings; values are read as TOML scalars where possible."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set expects key=value, got {item!r}")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        out[key.strip()] = value
    return out
