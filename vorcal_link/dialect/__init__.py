"""The vorcal MAVLink 2 dialect: XML, generated module, and registration with pymavlink.

Call :func:`load` before opening any connection; afterwards
``mavutil.mavlink_connection(url, dialect="vorcal")`` decodes our messages.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from types import ModuleType

DIALECT_NAME = "vorcal"
XML_PATH: Path = Path(__file__).resolve().parent / "vorcal.xml"
MODULE_NAME = f"pymavlink.dialects.v20.{DIALECT_NAME}"


def load() -> ModuleType:
    """Register the generated dialect as pymavlink.dialects.v20.vorcal and return it.

    Idempotent. Safe to call from every entry point that opens a MAVLink connection.
    """
    # MAVLINK20 must be in the environment before pymavlink.mavutil is first imported:
    # mavutil picks its v1.0 or v2.0 dialect package at import time, and a v1.0 parser
    # swaps itself out on the first MAVLink 2 packet, after which custom ids can arrive
    # as UNKNOWN_<id>. Setting it here, before our own lazy mavutil imports, avoids that.
    os.environ["MAVLINK20"] = "1"
    existing = sys.modules.get(MODULE_NAME)
    if existing is not None and getattr(existing, "DIALECT", None) == DIALECT_NAME:
        return existing

    import pymavlink.dialects.v20 as v20

    from . import vorcal as generated

    sys.modules[MODULE_NAME] = generated
    setattr(v20, DIALECT_NAME, generated)
    return generated


__all__ = ["DIALECT_NAME", "MODULE_NAME", "XML_PATH", "load"]
