"""Options and helpers shared by several subcommands."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import config
from ..config import Scenario


def add_scenario_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", metavar="FILE", help="scenario TOML (default: the paper's nominal sortie)")
    p.add_argument("--set", dest="overrides", action="append", metavar="KEY=VALUE", default=[],
                   help="override a scenario field, e.g. --set sensors.range_sigma_m=10 (repeatable); a "
                        f"sortie lasts at most {config.MAX_SORTIE_S / 3600:g} h (orbit.circuits x circumference / "
                        f"speed) with orbit.radius_m at most {config.MAX_RADIUS_M / 1000:g} km: larger ones are "
                        "refused")


def scenario_from(args: argparse.Namespace) -> Scenario:
    return config.load(args.scenario, config.parse_set_options(args.overrides))


def add_filter_option(p: argparse.ArgumentParser, what: str = "filters to run side by side") -> None:
    """--filters a,b,...: built-in filters (20, 12, 10) or the scenario's [filters.NAME]."""
    p.add_argument("--filters", "--filter", dest="filters", default="20,12,10", metavar="A,B,...",
                   help=f"{what}, at most 6: 20, 12, 10 or a [filters.NAME] of the scenario (default 20,12,10)")


def designs_from(args: argparse.Namespace, s: Scenario) -> list:
    """The FilterDesigns that --filters names, resolved against the scenario's own filters."""
    from ..filters import parse_filters

    return parse_filters(args.filters, s)


def out_dir(path: str | None, default: str, *, protect: tuple[str, ...] = (), force: bool = False) -> Path:
    """The output directory, made if missing. One-line errors (exit 2) for a path that is a
    file or cannot be made; without ``force``, a directory already holding any of the
    ``protect`` files (a report a user may have edited) is refused rather than overwritten."""
    from ..errors import UsageError

    p = Path(path or default)
    if p.exists() and not p.is_dir():
        raise UsageError(f"--out {p}: exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {p}: cannot create the directory ({exc.strerror})") from None
    clash = [name for name in protect if (p / name).exists()]
    if clash and not force:
        raise UsageError(f"--out {p}: already holds {', '.join(clash)}; use --force to overwrite, or another --out")
    return p


def add_force_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--force", action="store_true", help="overwrite the files of an earlier report in --out")


def status(msg: str) -> None:
    """Progress and notes go to stderr so --json output on stdout stays clean."""
    print(msg, file=sys.stderr, flush=True)


def add_signing_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key file: 64 hex characters, or a passphrase (SHA-256, as MAVProxy)")
    p.add_argument("--allow-unsigned-heartbeat", action="store_true",
                   help="with a key, still accept unsigned HEARTBEATs (everything else unsigned is rejected)")


def signing_from(args: argparse.Namespace):
    from .. import link

    if not getattr(args, "signing_key", None):
        return None
    return link.SigningConfig(link.load_signing_key(args.signing_key),
                              allow_unsigned_heartbeat=args.allow_unsigned_heartbeat)


def add_source_options(p: argparse.ArgumentParser, what: str = "") -> None:
    """--connect, the scenario, --filters and --record: what live, tui and demo share."""
    p.add_argument("--connect", required=True, metavar="URL",
                   help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, DEVICE,BAUD, "
                        f"or a .tlog/.mcap file{what}")
    add_scenario_options(p)
    add_filter_option(p)
    p.add_argument("--record", metavar="FILE.mcap", help="record everything to MCAP (flushed twice a second)")
    add_gnss_option(p)
    add_aircraft_option(p)


def add_aircraft_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", metavar="SYS[:COMP]",
                   help="the aircraft's MAVLink system (and component) id; default: the first heard. Aircraft "
                        "messages from anyone else are refused, counted and reported")


def add_gnss_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gnss-from-global-position", metavar="SYS/COMP",
                   help="take GLOBAL_POSITION_INT from this source as GNSS fixes, not as INS (a separate "
                        "receiver); GPS_RAW_INT and GPS_INPUT are always GNSS")


def gnss_source_from(args: argparse.Namespace) -> tuple[int, int] | None:
    from ..errors import UsageError
    from ..gnss import parse_source

    text = getattr(args, "gnss_from_global_position", None)
    if not text:
        return None
    try:
        return parse_source(text)
    except ValueError as exc:
        raise UsageError(f"--gnss-from-global-position: {exc}") from None


LOG_SUFFIXES = (".tlog", ".mcap")


def check_log_file(path: str) -> Path:
    """A recording to read: it must exist and be a .tlog or .mcap (checked before any work starts)."""
    from ..logs import LogError

    p = Path(path)
    if p.suffix.lower() not in LOG_SUFFIXES:
        kind = f"a {p.suffix} file" if p.suffix else "a file without an extension"
        raise LogError(f"{path}: {kind} is not a recording (expected a .tlog or .mcap log)")
    if not p.is_file():
        raise LogError(f"no such log file: {path}")
    return p


def salvage_hint(exc: Exception) -> str:
    """A damaged-log error as the user should read it: with the option that reads past the damage."""
    return f"{exc} (--salvage recovers every complete record)"


def parse_speed(text: str, option: str) -> float | None:
    """A speed-up against real time: a positive number, or 'max' (None: as fast as possible)."""
    from ..errors import UsageError

    if text == "max":
        return None
    try:
        rate = float(text)
    except ValueError:
        raise UsageError(f"{option}: expected a number or 'max', got {text!r}") from None
    if not rate > 0:
        raise UsageError(f"{option}: must be positive, got {text}")
    return rate
