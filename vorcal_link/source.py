"""Source policy: which aircraft the gateway listens to.

An unsigned MAVLink link lets anyone on the port send valid-looking aircraft messages. The
gateway therefore locks onto one aircraft, the first system heard sending aircraft data, or
the one named by ``--source SYS[:COMP]``. Aircraft messages from anyone else are never mixed
into the pipeline: they are refused as ``other_source``, counted per source, and each new
source raises one notice. What this cannot stop is a sender that forges the locked system's
own id; only signing stops that (see README, "What an unsigned link cannot protect against").
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

from .errors import VorcalError

__all__ = ["MAX_SOURCES", "SourcePolicy", "parse_source"]

MAX_SOURCES = 64
"""Other sources counted one by one; beyond that they are counted together under (0, 0)."""


def parse_source(text: str) -> tuple[int, int | None]:
    """``SYS`` or ``SYS:COMP`` (MAVLink ids, 1..255 and 0..255) -> (sys, comp or None)."""
    sys_text, sep, comp_text = text.strip().partition(":")
    try:
        sysid = int(sys_text)
        comp = int(comp_text) if sep else None
    except ValueError:
        raise VorcalError(f"--source: expected SYS or SYS:COMP (numbers), got {text!r}") from None
    if not 1 <= sysid <= 255 or (comp is not None and not 0 <= comp <= 255):
        raise VorcalError(f"--source: system id 1..255 and component 0..255, got {text!r}")
    return sysid, comp


@dataclass
class SourcePolicy:
    """Lock onto one aircraft; count and report every other source of aircraft messages.

    ``lock`` is (system, component or None for any component of that system); None locks onto
    the first source whose aircraft message is admitted. ``new_others`` collects the sources
    seen for the first time since the caller last took them (for notices).
    """

    lock: tuple[int, int | None] | None = None
    locked_by_user: bool = False
    also: frozenset[tuple[int, int]] = frozenset()  # sources the user named besides (a GNSS receiver)
    others: OrderedDict[tuple[int, int], int] = field(default_factory=OrderedDict)
    new_others: list[tuple[int, int]] = field(default_factory=list)
    locked_now: bool = False  # set when the first-heard lock was taken; the caller clears it

    @classmethod
    def from_option(cls, text: str | None) -> SourcePolicy:
        if not text:
            return cls()
        return cls(lock=parse_source(text), locked_by_user=True)

    def admit(self, sysid: int, compid: int, can_lock: bool = True) -> bool:
        """True if an aircraft message from (sysid, compid) may reach the pipeline. Before the
        lock is taken, a message that cannot take it passes."""
        if self.lock is None:
            if not can_lock:
                return True
            self.lock = (sysid, None)
            self.locked_now = True
            return True
        want_sys, want_comp = self.lock
        if sysid == want_sys and (want_comp is None or compid == want_comp) or (sysid, compid) in self.also:
            return True
        key = (sysid, compid)
        if key not in self.others and len(self.others) >= MAX_SOURCES:
            key = (0, 0)  # a flood of made-up ids is counted, not remembered one by one
        if key not in self.others:
            self.new_others.append(key)
            self.others[key] = 0
        self.others[key] += 1
        return False

    @property
    def rejected(self) -> int:
        return sum(self.others.values())

    def describe(self) -> str:
        """``1`` or ``1:1`` (the locked source), or ``-`` before anything was heard."""
        if self.lock is None:
            return "-"
        s, c = self.lock
        return f"{s}" if c is None else f"{s}:{c}"

    def take_notices(self) -> list[tuple[str, str]]:
        """(level, text) for what changed since the last call: the lock taken, new sources."""
        out = []
        if self.locked_now:
            self.locked_now = False
            out.append(("info", f"locked on aircraft system {self.describe()} (the first heard; "
                                "--source SYS[:COMP] chooses another)"))
        for s, c in self.new_others:
            who = "more systems" if (s, c) == (0, 0) else f"system {s}:{c}"
            out.append(("warning", f"aircraft messages from {who} ignored: locked on system {self.describe()} "
                                   "(a second aircraft, a ground station's clock, or someone injecting; "
                                   "sign the link to be sure)"))
        self.new_others.clear()
        return out
