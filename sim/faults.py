"""Link fault injection for the simulated endpoint: loss, duplication, reordering, delay and
an outage, so the gateway can be tested against a bad radio link.

Spec: ``loss=0.2,dup=0.01,reorder=0.05,delay=0.05:0.02,outage=120:180`` (probabilities per
packet; delay mean:jitter and outage from:to in seconds of sortie time, so one spec describes
the same radio link whatever the simulator's --rate).
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from vorcal_link.errors import UsageError


@dataclass(frozen=True)
class FaultSpec:
    loss: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    outage: tuple[float, float] | None = None
    seed: int = 0


def parse_faults(text: str | None) -> FaultSpec:
    """Parse the ``--faults`` option; a bad key or value is a one-line usage error."""
    if not text:
        return FaultSpec()
    kw: dict[str, Any] = {}
    for part in text.split(","):
        key, _, value = part.partition("=")
        key = key.strip()
        try:
            if key in ("loss", "dup", "reorder"):
                p = float(value)
                if not 0.0 <= p <= 1.0:
                    raise ValueError
                kw[key] = p
            elif key == "delay":
                mean, _, jit = value.partition(":")
                kw["delay_s"], kw["jitter_s"] = float(mean), float(jit or 0.0)
                if kw["delay_s"] < 0 or kw["jitter_s"] < 0:
                    raise ValueError
            elif key == "outage":
                a, _, b = value.partition(":")
                kw["outage"] = (float(a), float(b))
                if kw["outage"][1] <= kw["outage"][0]:
                    raise ValueError
            elif key == "seed":
                kw["seed"] = int(value)
            else:
                raise UsageError(f"--faults: unknown fault '{key}' (loss, dup, reorder, delay, outage, seed)")
        except ValueError:
            raise UsageError(f"--faults: bad value for '{key}': {value!r}") from None
    return FaultSpec(**kw)


class FaultyLink:
    """Wraps a connection's ``write``; packets pass through loss, duplication, reorder, delay."""

    def __init__(self, conn: Any, spec: FaultSpec):
        self.conn, self.spec = conn, spec
        self.conn_write = conn.write
        self.rng = np.random.default_rng(spec.seed)
        self.held: bytes | None = None
        self.queue: list[tuple[float, int, bytes]] = []
        self.counter = 0
        self.last_due = 0.0
        self.stats = {"sent": 0, "lost": 0, "duplicated": 0, "reordered": 0, "outage": 0}
        self.time_scale = 1.0  # wall seconds per sortie second (1 / rate)

    def send(self, data: bytes, t_sortie: float) -> None:
        sp = self.spec
        self._release()
        if sp.outage and sp.outage[0] <= t_sortie < sp.outage[1]:
            self.stats["outage"] += 1
            return
        if self.rng.random() < sp.loss:
            self.stats["lost"] += 1
            return
        copies = 2 if self.rng.random() < sp.dup else 1
        self.stats["duplicated"] += copies - 1
        for _ in range(copies):
            if self.held is None and self.rng.random() < sp.reorder:
                self.held = data  # goes out after the next packet
                self.stats["reordered"] += 1
                continue
            self._emit(data)
            if self.held is not None:
                held, self.held = self.held, None
                self._emit(held)

    def _emit(self, data: bytes) -> None:
        sp = self.spec
        if sp.delay_s or sp.jitter_s:
            d = max(0.0, sp.delay_s + sp.jitter_s * self.rng.standard_normal()) * self.time_scale
            self.counter += 1
            # one link is one queue: jitter delays a packet and the ones behind it, it does not
            # let a later packet overtake (reordering is the separate ``reorder`` fault)
            self.last_due = max(time.monotonic() + d, self.last_due)
            heapq.heappush(self.queue, (self.last_due, self.counter, data))
        else:
            self._write(data)

    def _write(self, data: bytes) -> None:
        self.conn_write(data)
        self.stats["sent"] += 1

    def _release(self) -> None:
        now = time.monotonic()
        while self.queue and self.queue[0][0] <= now:
            self._write(heapq.heappop(self.queue)[2])

    def drain(self) -> None:
        if self.held is not None:
            self._emit(self.held)
            self.held = None
        while self.queue:
            t, _, data = heapq.heappop(self.queue)
            time.sleep(max(0.0, t - time.monotonic()))
            self._write(data)
