"""The station register: the VORs a team inspects, and finding the one a log was flown against.

A register is a TOML file of ``[[station]]`` entries (ident, frequency, surveyed position,
declination, tolerance class) and optional ``[tolerance.CLASS]`` tables; the class ``icao``
is built in (ICAO Doc 8071: alignment 2.0 deg, bends 3.5 deg, roughness and scalloping 3.0 deg)::

    [[station]]
    ident = "KJE"
    name = "Kjeller"
    frequency_khz = 112300
    lat_deg = 60.0
    lon_deg = 11.0
    alt_m = 200.0
    declination_deg = 3.0
    tolerance_class = "icao"

A log names its station in every ``VORCAL_VOR_RADIAL`` (ident and tuned frequency), so
:func:`identify` reads the first of them and :func:`lookup` matches both against the register.
"""

from __future__ import annotations

import os
import tomllib
from collections import Counter
from dataclasses import dataclass, fields, replace
from pathlib import Path

from . import asv_sdr, dialect, logs
from .config import CalibrationConfig, Scenario
from .errors import VorcalError

BUILT_IN_CLASSES = {"icao": {"alignment_deg": 2.0, "bends_deg": 3.5, "roughness_deg": 3.0}}
IDENTIFY_SAMPLES = 50  # VOR readings read to name the station (a majority vote over them)


class RegisterError(VorcalError):
    """A register that cannot be read, or a station that is not in it."""


@dataclass(frozen=True)
class Tolerances:
    alignment_deg: float
    bends_deg: float
    roughness_deg: float


@dataclass(frozen=True)
class Station:
    ident: str
    frequency_khz: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    declination_deg: float
    tolerance_class: str = "icao"
    name: str = ""


@dataclass(frozen=True)
class Register:
    path: Path | None
    stations: tuple[Station, ...]
    classes: dict[str, Tolerances]

    def tolerances(self, st: Station) -> Tolerances:
        return self.classes[st.tolerance_class]


def default_path() -> Path:
    """``$XDG_CONFIG_HOME/vorcal/stations.toml`` (``~/.config/vorcal/stations.toml``)."""
    base = os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config"
    return Path(base) / "vorcal" / "stations.toml"


def load(path: str | Path) -> Register:
    """Read and check a register; every problem is one line naming the file and the entry."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as exc:
        raise RegisterError(f"cannot read station register '{p}': {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise RegisterError(f"{p}: not valid TOML ({exc})") from None
    classes = {name: Tolerances(**v) for name, v in BUILT_IN_CLASSES.items()}
    known_tol = {f.name for f in fields(Tolerances)}
    for name, table in (data.get("tolerance") or {}).items():
        if not isinstance(table, dict) or set(table) != known_tol:
            raise RegisterError(f"{p}: [tolerance.{name}] needs exactly {', '.join(sorted(known_tol))}")
        try:
            classes[name] = Tolerances(**{k: float(v) for k, v in table.items()})
        except (TypeError, ValueError):
            raise RegisterError(f"{p}: [tolerance.{name}]: values must be numbers (deg)") from None
    known = {f.name for f in fields(Station)}
    required = {"ident", "frequency_khz", "lat_deg", "lon_deg", "alt_m", "declination_deg"}
    stations = []
    for i, entry in enumerate(data.get("station") or [], 1):
        where = f"{p}: station {i} ({entry.get('ident', '?')})"
        if unknown := set(entry) - known:
            raise RegisterError(f"{where}: unknown key {sorted(unknown)[0]!r}")
        if missing := required - set(entry):
            raise RegisterError(f"{where}: missing {sorted(missing)[0]!r}")
        try:
            st = Station(ident=str(entry["ident"]).strip().upper(), frequency_khz=int(entry["frequency_khz"]),
                         lat_deg=float(entry["lat_deg"]), lon_deg=float(entry["lon_deg"]),
                         alt_m=float(entry["alt_m"]), declination_deg=float(entry["declination_deg"]),
                         tolerance_class=str(entry.get("tolerance_class", "icao")),
                         name=str(entry.get("name", "")))
        except (TypeError, ValueError):
            raise RegisterError(f"{where}: a value has the wrong type") from None
        if not 1 <= len(st.ident) <= 4 or not st.ident.isascii():
            raise RegisterError(f"{where}: ident must be 1 to 4 ASCII characters")
        if not (-90 <= st.lat_deg <= 90 and -180 <= st.lon_deg <= 180):
            raise RegisterError(f"{where}: position out of range")
        if not 108_000 <= st.frequency_khz <= 118_000:
            raise RegisterError(f"{where}: frequency_khz {st.frequency_khz} is not a VOR frequency (108-118 MHz)")
        if st.tolerance_class not in classes:
            raise RegisterError(f"{where}: unknown tolerance_class {st.tolerance_class!r} "
                                f"(defined: {', '.join(sorted(classes))})")
        if any(s.ident == st.ident and s.frequency_khz == st.frequency_khz for s in stations):
            raise RegisterError(f"{where}: listed twice")
        stations.append(st)
    return Register(p, tuple(stations), classes)


def lookup(reg: Register, ident: str | None, frequency_khz: int | None = None) -> Station:
    """The station with this ident (and frequency, when the log gives one); with no ident (an
    asv-soft payload names none), the one station on that frequency."""
    mhz = f"{frequency_khz / 1000:.2f} MHz" if frequency_khz else ""
    if not ident:
        same = [s for s in reg.stations if s.frequency_khz == frequency_khz]
        if len(same) != 1:
            raise RegisterError(f"{'no' if not same else 'more than one'} station on {mhz} in the register "
                                f"{reg.path}; give --station IDENT")
        return same[0]
    ident = ident.strip().upper()
    same = [s for s in reg.stations if s.ident == ident]
    if frequency_khz:
        match = [s for s in same if s.frequency_khz == frequency_khz]
        if not match and same:
            raise RegisterError(f"station {ident} is registered on "
                                f"{', '.join(f'{s.frequency_khz / 1000:.2f}' for s in same)} MHz, "
                                f"the log is tuned to {mhz}")
        same = match
    if not same:
        raise RegisterError(f"station {ident} is not in the register {reg.path}")
    if len(same) > 1:
        raise RegisterError(f"station {ident} is registered on several frequencies; give the frequency")
    return same[0]


def _reading(m, parser) -> tuple[str | None, int] | None:
    """(ident, frequency_khz) that one VOR message names; None if it is no VOR reading."""
    if m.get_type() == asv_sdr.WRAPPER:
        m = asv_sdr.unwrap(m, parser)
        if m is None:
            return None
    if m.get_type() == "VORCAL_VOR_RADIAL":
        ident = m.ident.decode("ascii", "replace") if isinstance(m.ident, bytes) else str(m.ident)
        ident = ident.rstrip("\x00").strip().upper()
        return (ident or None), int(m.frequency_khz)
    if m.get_type() == asv_sdr.RECORD_VOR and m.total_freq:
        return None, int(round(m.total_freq / 50_000.0)) * 50  # measured: to the 50 kHz channel
    return None


def identify(path: str | Path) -> tuple[str | None, int, float] | None:
    """``(ident, frequency_khz, first record's unix time)`` from a log's first VOR readings, by
    majority (ident None when only an asv-soft payload names the frequency); None if the log
    has no VOR reading. Reads only as far as it needs to."""
    mod = dialect.load()
    ids = {mod.MAVLINK_MSG_ID_VORCAL_VOR_RADIAL, mod.MAVLINK_MSG_ID_ASV_SDR_RECORD_DATA_VOR,
           mod.MAVLINK_MSG_ID_V2_EXTENSION}
    parser = mod.MAVLink(None)
    votes: Counter[tuple[str | None, int]] = Counter()
    t0 = None
    it = logs.open_log(path, salvage=True)  # a damaged tail must not hide the first readings
    try:
        for rec in it:
            t0 = rec.t_unix_s if t0 is None else t0
            if rec.msgid not in ids:
                continue
            try:
                m = parser.decode(bytearray(rec.raw))
            except Exception:
                continue
            got = _reading(m, parser)
            if got is not None:
                votes[got] += 1
            if sum(votes.values()) >= IDENTIFY_SAMPLES:
                break
    finally:
        it.close()
    if not votes:
        return None
    named = Counter({k: v for k, v in votes.items() if k[0]}) or votes  # an ident beats a bare frequency
    (ident, freq), _ = named.most_common(1)[0]
    return ident, freq, float(t0)


def apply(s: Scenario, st: Station, tol: Tolerances) -> Scenario:
    """The scenario with the registered station's position, declination and tolerances; the
    simulator-only parts of the station (its error profile) are left as they were."""
    station = replace(s.station, ident=st.ident, frequency_khz=st.frequency_khz, lat_deg=st.lat_deg,
                      lon_deg=st.lon_deg, alt_m=st.alt_m, declination_deg=st.declination_deg)
    cal: CalibrationConfig = replace(s.calibration, alignment_tol_deg=tol.alignment_deg,
                                     bends_tol_deg=tol.bends_deg, roughness_tol_deg=tol.roughness_deg)
    return replace(s, station=station, calibration=cal)
