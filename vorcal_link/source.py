"""Source policy: which aircraft the gateway listens to.

An unsigned MAVLink link lets anyone on the port send valid-looking aircraft messages. The
gateway therefore locks onto one aircraft, the one named by ``--source SYS[:COMP]``, or by
default the first system heard sending aircraft data. Aircraft messages from anyone else are
never mixed into the pipeline: they are refused as ``other_source``, counted per source, and
each new source raises one notice.

A first-heard lock is provisional for ``LOCK_WINDOW_S`` of receive time: it becomes final as
soon as the locked system shows itself an aircraft (a HEARTBEAT of a flying MAV_TYPE, and
ATTITUDE and GLOBAL_POSITION_INT), and moves to another system that does so first. Meanwhile
the other systems' refused aircraft messages are kept (a bounded number), so on a move they
are judged and used, and the caller discards what the first system sent and restarts the
filters. So a forged attitude and position sent before the aircraft cannot take the sortie.
What this cannot stop: a sender that forges the locked system's own id, or that imitates an
aircraft fully (heartbeat included) before the real one speaks; only signing stops those (see
README, "What an unsigned link cannot protect against").
"""

from __future__ import annotations

from collections import OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any

from .errors import VorcalError

__all__ = ["AIRCRAFT_MAV_TYPES", "LOCK_WINDOW_S", "MAX_SOURCES", "SourcePolicy", "parse_source"]

MAX_SOURCES = 64
"""Other sources counted one by one; beyond that they are counted together under (0, 0)."""
AIRCRAFT_MAV_TYPES = frozenset({0, 1, 2, 3, 4, 7, 8, 13, 14, 15, 16, 19, 20, 21, 22, 23, 24, 25, 28, 29, 35, 43, 47})
"""HEARTBEAT types of a vehicle that flies (0 is the spec's generic micro air vehicle); not a
ground station (6), an onboard computer (18), a gimbal, a camera, an ADS-B receiver, ..."""
LOCK_SET = frozenset({"ATTITUDE", "GLOBAL_POSITION_INT"})  # what an aircraft streams from the start
LOCK_WINDOW_S = 10.0
"""How long (receive time) a first-heard lock may move to a system that shows itself an aircraft."""
HOLD_MAX = 1024  # refused aircraft messages kept per other system while the lock is provisional
EVIDENCE_SOURCES = 8  # systems whose evidence is kept while the lock is provisional


@dataclass
class _Evidence:
    """What one system has shown while the lock is provisional."""

    vehicle: bool = False  # sent a HEARTBEAT of a flying MAV_TYPE
    types: set[str] = field(default_factory=set)  # aircraft message types it sent
    held: deque = field(default_factory=lambda: deque(maxlen=HOLD_MAX))  # (rx_t, msg) refused, kept

    def aircraft(self) -> bool:
        return self.vehicle and LOCK_SET <= self.types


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
    locked_now: bool = False  # set when the first-heard lock was taken; take_notices clears it
    provisional: bool = False  # a first-heard lock that may still move (LOCK_WINDOW_S)
    locked_at: float | None = None  # receive time the first-heard lock was taken
    evidence: OrderedDict[int, _Evidence] = field(default_factory=OrderedDict)
    released: list[tuple[float, Any]] = field(default_factory=list)  # the new aircraft's held messages
    unrefused: int = 0  # other_source refusals the move takes back (the caller's counts)
    relocked: tuple[int, int] | None = None  # (from, to) system, set by a move; the caller clears it
    _notes: list[tuple[str, str]] = field(default_factory=list)

    @classmethod
    def from_option(cls, text: str | None) -> SourcePolicy:
        if not text:
            return cls()
        return cls(lock=parse_source(text), locked_by_user=True)

    def admit(self, sysid: int, compid: int, can_lock: bool = True, msg: Any = None,
              rx_t: float | None = None) -> bool:
        """True if an aircraft message from (sysid, compid) may reach the pipeline. Before the
        lock is taken, a message that cannot take it passes. ``msg`` and ``rx_t`` (its receive
        time) feed the provisional lock's evidence; without them the first heard is final."""
        if self.lock is None:
            if not can_lock:
                return True
            self.lock = (sysid, None)
            self.locked_now = True
            self._notes.append(("info", f"locked on aircraft system {sysid} (the first heard; "
                                        "--source SYS[:COMP] chooses another)"))
            self.provisional = msg is not None and rx_t is not None
            self.locked_at = rx_t
        if self.provisional:
            self._expire(rx_t)
        want_sys, want_comp = self.lock
        if sysid == want_sys and (want_comp is None or compid == want_comp) or (sysid, compid) in self.also:
            if self.provisional and msg is not None:
                ev = self._evidence(sysid)
                if ev is not None:
                    ev.types.add(msg.get_type())
                    self._judge(sysid)
            return True
        key = (sysid, compid)
        if key not in self.others and len(self.others) >= MAX_SOURCES:
            key = (0, 0)  # a flood of made-up ids is counted, not remembered one by one
        if key not in self.others:
            self.new_others.append(key)
            self.others[key] = 0
        self.others[key] += 1
        if self.provisional and msg is not None and rx_t is not None:
            ev = self._evidence(sysid)
            if ev is not None:
                ev.types.add(msg.get_type())
                ev.held.append((rx_t, msg))
                self._judge(sysid)
        return False

    def heartbeat(self, sysid: int, mav_type: int, rx_t: float | None) -> None:
        """A HEARTBEAT from ``sysid``: evidence for the provisional lock (or before any)."""
        if self.locked_by_user or not (self.lock is None or self.provisional) or mav_type not in AIRCRAFT_MAV_TYPES:
            return
        if self.provisional:
            self._expire(rx_t)
        ev = self._evidence(sysid)
        if ev is not None:
            ev.vehicle = True
            if self.lock is not None:
                self._judge(sysid)

    def _evidence(self, sysid: int) -> _Evidence | None:
        ev = self.evidence.get(sysid)
        if ev is None and len(self.evidence) < EVIDENCE_SOURCES:
            ev = self.evidence[sysid] = _Evidence()
        return ev

    def _judge(self, sysid: int) -> None:
        """Make the lock final if the locked system has shown itself an aircraft; move it if
        another system has and the locked one has not."""
        ev = self.evidence.get(sysid)
        if ev is None or not ev.aircraft() or self.lock is None:
            return
        old = self.lock[0]
        if sysid != old:
            self.lock = (sysid, None)
            self.released = list(ev.held)
            self.unrefused = sum(n for (s, _c), n in self.others.items() if s == sysid)
            for k in [k for k in self.others if k[0] == sysid]:
                del self.others[k]
            self.new_others = [k for k in self.new_others if k[0] != sysid]
            self.relocked = (old, sysid)
            self._notes.append(("warning", f"locked on system {sysid} instead of {old}: {sysid} sends a flying "
                                           f"vehicle's heartbeat with attitude and position, {old} (heard first) did "
                                           f"not; what {old} sent is discarded and the filters restart"))
        self._final()

    def _expire(self, rx_t: float | None) -> None:
        if rx_t is None or self.locked_at is None or rx_t - self.locked_at <= LOCK_WINDOW_S:
            return
        self._notes.append(("warning", f"locked on system {self.describe()}, which sent no heartbeat of a flying "
                                       f"vehicle with its attitude and position in {LOCK_WINDOW_S:g} s: if it is "
                                       "not the aircraft, restart with --source SYS"))
        self._final()

    def _final(self) -> None:
        self.provisional = False
        self.evidence.clear()

    def take_released(self) -> tuple[list[tuple[float, Any]], int]:
        """After a move: the new aircraft's held messages, in order, and how many
        ``other_source`` refusals that takes back."""
        out, n = self.released, self.unrefused
        self.released, self.unrefused = [], 0
        return out, n

    @property
    def provisional_or_open(self) -> bool:
        """Whether heartbeats still count as evidence (no final lock yet)."""
        return not self.locked_by_user and (self.lock is None or self.provisional)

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
        out = list(self._notes)
        self.locked_now = False
        self._notes.clear()
        for s, c in self.new_others:
            who = "more systems" if (s, c) == (0, 0) else f"system {s}:{c}"
            out.append(("warning", f"aircraft messages from {who} ignored: locked on system {self.describe()} "
                                   "(a second aircraft, a ground station's clock, or someone injecting; "
                                   "sign the link to be sure)"))
        self.new_others.clear()
        return out
