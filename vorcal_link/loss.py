"""Packet loss from MAVLink sequence numbers, counted as pymavlink's ``mavloss.py`` counts it.

Each (system, component) numbers its packets 0..255 and wraps. A packet ``k`` ahead of the
last one means ``k - 1`` were lost, whatever ``k`` is: a burst of 128 to 255 lost packets is
loss, as ``mavloss.py`` says, not a late packet. Two things ``mavloss.py`` takes for loss are
not: a packet whose number is one of the gaps counted in the last ``REORDER_WINDOW`` packets
arrived late (reordered) and fills its gap; the same frame again, byte for byte, is a
duplicate. On a link that only loses packets the two counts are equal.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

REORDER_WINDOW = 128  # packets after a gap during which a packet can still arrive late into it
MAX_SOURCES = 64  # beyond this, sources are counted together under (0, 0)


@dataclass
class _Seq:
    last: int
    received: int = 1
    lost: int = 0
    missing: set[int] = field(default_factory=set)  # gaps still open, < REORDER_WINDOW behind
    frames: dict[int, int] = field(default_factory=dict)  # seq -> hash of the last frame with it


@dataclass
class LossCounter:
    """Received and lost packets per source (bounded: ``MAX_SOURCES`` sources)."""

    sources: OrderedDict[tuple[int, int], _Seq] = field(default_factory=OrderedDict)

    def add(self, src: tuple[int, int], seq: int, frame: bytes) -> None:
        h = hash(frame)
        s = self.sources.get(src)
        if s is None:
            if len(self.sources) >= MAX_SOURCES:
                src = (0, 0)
                s = self.sources.get(src)
            if s is None:
                self.sources[src] = _Seq(seq, frames={seq: h})
                return
        if s.frames.get(seq) == h:
            return  # the same frame again (a duplicate, late or not): neither received nor lost
        s.frames[seq] = h
        s.received += 1
        if seq in s.missing:  # late: it fills a gap counted before
            s.missing.discard(seq)
            s.lost -= 1
            return
        gap = ((seq - s.last) % 256 or 256) - 1
        s.lost += gap
        s.missing.update((s.last + k) % 256 for k in range(1, gap + 1))
        s.last = seq
        if s.missing:  # a gap too far behind can no longer be filled (the numbers come round again)
            s.missing = {k for k in s.missing if 0 < (seq - k) % 256 < REORDER_WINDOW}

    def received(self) -> int:
        return sum(s.received for s in self.sources.values())

    def lost(self) -> int:
        return sum(s.lost for s in self.sources.values())

    def by_source(self) -> dict[tuple[int, int], float]:
        return {src: s.lost / (s.lost + s.received) for src, s in self.sources.items()}
