"""Heavy fuzz of the receive path: mutated packets of a real sortie through decode, validation
and the pipeline, checking that nothing raises and no filter state becomes non-finite.

Structure-aware: the corpus is the packet stream of a simulated sortie (every message type the
aircraft sends), and each case is one mutation of it that a radio link, a buggy sender or an
attacker could produce: a flipped byte, a truncated or spliced frame, noise between frames, a
float field set to NaN/Inf/huge with a *valid* CRC (so it reaches validation), an integer field
(a timestamp, a latitude) set to an extreme, a payload made shorter or longer with a valid CRC,
another message id with a valid CRC, a duplicated, dropped or reordered frame, a new sequence
number or system id.

The same mutators drive the bounded hypothesis test in ``tests/test_fuzz.py``; this script is
the heavy version. Run: ``python bench/fuzz.py [--cases 100000] [--seed 1]``. It prints the
number of cases by mutation, what the receiver counted by reject reason, and the failures
(exceptions, hidden parser errors, non-finite filter or profile state), and exits 1 if any.
"""

from __future__ import annotations

import argparse
import copy
import math
import random
import re
import struct
import sys
import time
import traceback
from collections import Counter, deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from pymavlink import mavutil  # noqa: E402

from vorcal_link import config, dialect, link, logs  # noqa: E402
from vorcal_link.config import Scenario  # noqa: E402
from vorcal_link.pipeline import Pipeline  # noqa: E402
from vorcal_link.validate import RULES  # noqa: E402

MOD = dialect.load()
# A sortie with a laser shot every 2 s: a few seconds of stream then holds several filter updates.
FUZZ_OVERRIDES = {"orbit.circuits": 0.3, "sensors.measurement_interval_s": 2.0}
SPECIAL_FLOATS = (math.nan, -math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, 0.0, -0.0, 1e6, -1e6)
OPS = ("flip", "truncate", "splice", "noise", "float_field", "int_field", "length", "msgid",
       "duplicate", "drop", "swap", "seq", "sysid", "signed_flag")
_FMT_TOKEN = re.compile(r"(\d*)([a-zA-Z?])")


# ---------------------------------------------------------------------------------------------
# corpus
# ---------------------------------------------------------------------------------------------


FUZZ_KEY = bytes(range(100, 132))


def sortie_frames(s: Scenario, seconds: float | None = None, seed: int = 1, key: bytes | None = None,
                  t_sign: float = 1.7e9) -> list[bytes]:
    """Every packet a simulated aircraft sends in the first ``seconds`` of scenario ``s``,
    signed with ``key`` if one is given (signature clock starting at Unix time ``t_sign``)."""
    from sim.endpoint import encode, sortie_streams

    mav = MOD.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 1
        mav.signing.timestamp = int((t_sign - 1420070400) * 1e5)  # 10 us units since 2015
    out: list[bytes] = []
    for e in sortie_streams(s, seconds, seed):
        for m in encode(mav, e, s, 1.7e9):
            out.append(bytes(m.pack(mav)))
    return out


def sign_frames(frames: Iterable[bytes], key: bytes, t_sign: float) -> list[bytes]:
    """The same packets (sender, sequence and fields kept) signed with ``key``; what does not
    decode is passed on as it is."""
    mav = MOD.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = 1
    mav.signing.timestamp = int((t_sign - 1420070400) * 1e5)
    dec = MOD.MAVLink(None)
    out = []
    for f in frames:
        try:
            m = dec.decode(bytearray(f))
        except Exception:
            out.append(f)
            continue
        mav.seq, mav.srcSystem, mav.srcComponent = f[4], f[5], f[6]
        out.append(bytes(m.pack(mav)))
    return out


def fuzz_scenario() -> Scenario:
    return config.load(overrides=dict(FUZZ_OVERRIDES))


# ---------------------------------------------------------------------------------------------
# frame surgery
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FieldSlot:
    offset: int  # in the payload
    code: str  # struct code
    size: int


def _slots(cls: Any) -> list[FieldSlot]:
    """Byte layout of a message's wire payload, one slot per scalar (array elements too)."""
    fmt = cls.unpacker.format.lstrip("<")
    out: list[FieldSlot] = []
    pos = 0
    for count, code in _FMT_TOKEN.findall(fmt):
        n = int(count or 1)
        size = struct.calcsize("<" + code)
        if code == "s":
            out.append(FieldSlot(pos, "s", n))
            pos += n
            continue
        for _ in range(n):
            out.append(FieldSlot(pos, code, size))
            pos += size
    return out


def _header(frame: bytes) -> tuple[int, int] | None:
    """(payload length, msgid) of an unsigned MAVLink 2 frame, else None."""
    if len(frame) < 12 or frame[0] != logs.MAVLINK2_MAGIC or frame[2] & 1:
        return None
    n = frame[1]
    if len(frame) != 12 + n:
        return None
    return n, frame[7] | (frame[8] << 8) | (frame[9] << 16)


def reframe(frame: bytes, payload: bytes, msgid: int | None = None) -> bytes:
    """Rebuild an unsigned MAVLink 2 frame around ``payload`` with a correct CRC."""
    hdr = bytearray(frame[:10])
    hdr[1] = len(payload)
    if msgid is not None:
        hdr[7:10] = msgid.to_bytes(3, "little")
    mid = hdr[7] | (hdr[8] << 8) | (hdr[9] << 16)
    cls = MOD.mavlink_map.get(mid)
    extra = cls.crc_extra if cls is not None else 0
    body = bytes(hdr[1:]) + payload
    crc = logs.mavlink_crc(body, extra)
    return bytes(hdr[:1]) + body + crc.to_bytes(2, "little")


def set_field(frame: bytes, slot_pick: int, value: float | int) -> bytes:
    """Set one numeric field of a frame (payload zero-padded to full size), CRC kept valid."""
    h = _header(frame)
    if h is None:
        return frame
    n, mid = h
    cls = MOD.mavlink_map.get(mid)
    if cls is None:
        return frame
    slots = [s for s in _slots(cls) if s.code != "s"]
    if not slots:
        return frame
    slot = slots[slot_pick % len(slots)]
    payload = bytearray(frame[10 : 10 + n].ljust(cls.unpacker.size, b"\0"))
    if slot.code in "fd":
        packed = struct.pack("<" + slot.code, float(value))
    else:
        bits = slot.size * 8
        lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if slot.code.islower() else (0, (1 << bits) - 1)
        v = int(value) if not isinstance(value, float) or math.isfinite(value) else hi
        packed = struct.pack("<" + slot.code, min(max(v, lo), hi))
    payload[slot.offset : slot.offset + slot.size] = packed
    return reframe(frame, bytes(payload))


def mutate(frames: Sequence[bytes], op: str, i: int, a: int, b: int, value: float) -> list[bytes]:
    """Apply mutation ``op`` at frame ``i`` of ``frames`` (a, b, value: the op's parameters).

    Returns the new list; every parameter is taken modulo what makes sense, so any integers
    work (the hypothesis strategies and the random driver share this).
    """
    out = list(frames)
    if not out:
        return out
    i %= len(out)
    f = out[i]
    if not f and op not in ("noise", "drop", "swap", "duplicate"):
        return out
    if op == "flip":
        fb = bytearray(f)
        fb[a % len(fb)] ^= (b % 255) + 1
        out[i] = bytes(fb)
    elif op == "truncate":
        out[i] = f[: a % len(f)]
    elif op == "splice":
        g = out[(i + 1 + b) % len(out)]
        out[i] = f[: a % (len(f) + 1)] + g[b % (len(g) + 1) :]
    elif op == "noise":
        rng = random.Random(a)
        out.insert(i, bytes(rng.randrange(256) for _ in range(b % 300 + 1)))
    elif op == "float_field":
        cls = MOD.mavlink_map.get(_header(f)[1]) if _header(f) else None
        floats = [k for k, s in enumerate(s for s in _slots(cls) if s.code != "s") if s.code in "fd"] if cls else []
        if floats:
            out[i] = set_field(f, floats[a % len(floats)], value)
    elif op == "int_field":
        extremes = (0, 1, -1, 2**31 - 1, -(2**31), 2**63 - 1, b, -b, int(value) if math.isfinite(value) else 0)
        out[i] = set_field(f, a, extremes[b % len(extremes)])
    elif op == "length":
        h = _header(f)
        if h is not None:
            n, _ = h
            payload = f[10 : 10 + n]
            new = payload[: a % (n + 1)] if b % 2 else payload + bytes([(a + k) % 256 for k in range(b % 64 + 1)])
            out[i] = reframe(f, new[:255])
    elif op == "msgid":
        h = _header(f)
        if h is not None:
            ids = sorted(MOD.mavlink_map)
            mid = ids[a % len(ids)] if b % 2 else (a * 7919 + b) % (1 << 24)
            out[i] = reframe(f, f[10 : 10 + h[0]], msgid=mid)
    elif op == "duplicate":
        out.insert(i, f)
    elif op == "drop":
        del out[i]
    elif op == "swap":
        j = (i + 1 + a % 8) % len(out)
        out[i], out[j] = out[j], out[i]
    elif op == "seq":
        if _header(f):
            fb = bytearray(f)
            fb[4] = a % 256
            out[i] = reframe(bytes(fb), f[10:-2])
    elif op == "sysid":
        if _header(f):
            fb = bytearray(f)
            fb[5] = a % 256
            out[i] = reframe(bytes(fb), f[10:-2])
    elif op == "signed_flag":
        fb = bytearray(f)
        if len(fb) > 2:
            fb[2] |= 1
        out[i] = bytes(fb) + bytes((a + k) % 256 for k in range(b % 14))
    else:
        raise ValueError(f"unknown mutation {op!r}")
    return out


def random_mutation(rng: random.Random) -> tuple[str, int, int, int, float]:
    return (rng.choice(OPS), rng.randrange(1 << 16), rng.randrange(1 << 16), rng.randrange(1 << 16),
            rng.choice(SPECIAL_FLOATS) if rng.random() < 0.7 else rng.uniform(-1e4, 1e4))


# ---------------------------------------------------------------------------------------------
# the path under test
# ---------------------------------------------------------------------------------------------


class ByteFeed:
    """A connection that hands out prepared chunks: one datagram (or stream read) per recv().

    MavlinkReceiver reads any object with ``recv``/``mav``; nothing else of mavutil is used.
    """

    def __init__(self, chunks: Iterable[bytes]) -> None:
        self.mav = MOD.MAVLink(None)
        self.mav.robust_parsing = True
        self.chunks = deque(chunks)

    def recv(self, n: int | None = None) -> bytes:
        return self.chunks.popleft() if self.chunks else b""

    setup_signing = mavutil.mavfile.setup_signing  # only touches self.mav

    def post_message(self, msg: Any) -> None:
        pass

    def write(self, data: bytes) -> None:
        pass

    def close(self) -> None:
        pass


def make_receiver(chunks: Iterable[bytes], datagrams: bool = True, validator: link.ValidatorState | None = None,
                  key: bytes | None = None) -> link.MavlinkReceiver:
    """A real MavlinkReceiver over prepared bytes; ``datagrams`` gives it UDP semantics (a frame
    cut at a datagram's end is dropped, not joined to the next one); ``key`` turns signing on."""
    conn = ByteFeed(chunks)
    if key is not None:
        link.apply_signing(conn, link.SigningConfig(key))
    # locked on the sortie's aircraft, as the gateway is after the warm-up
    rx = link.MavlinkReceiver(conn, max_batch=1 << 30, source=link.SourcePolicy(lock=(1, None)))
    rx._is_udp = datagrams  # the receiver keys its datagram handling on the mavutil class
    if validator is not None:
        rx.validator = validator
    return rx


@dataclass
class CaseResult:
    accepted: int = 0
    rejects: Counter = field(default_factory=Counter)
    events: Counter = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)


def state_problems(p: Pipeline) -> list[str]:
    """What is non-finite in the filters or the profiles (an empty list when all is well)."""
    bad = []
    for name, tr in p.tracks.items():
        f = tr.filt
        f.flush()
        if not (math.isfinite(float(f.x.sum())) and all(map(math.isfinite, f.x.ravel()))):
            bad.append(f"{name}: x not finite")
        if not all(map(math.isfinite, f.P.ravel())):
            bad.append(f"{name}: P not finite")
        prof = tr.profile
        for arr, what in ((prof.sum, "sum"), (prof.sum_sq, "sum_sq"), (prof.sum_cal_var, "cal var")):
            if not all(map(math.isfinite, arr)):
                bad.append(f"{name}: profile {what} not finite")
    return bad


def run_case(pipeline: Pipeline, chunks: Iterable[bytes], datagrams: bool = True,
             validator: link.ValidatorState | None = None, key: bytes | None = None) -> CaseResult:
    """Bytes -> receiver (decode, signing, validation) -> pipeline, as the gateway does it.
    With a ``key``, anything unsigned that got through is a failure as well."""
    res = CaseResult()
    rx = make_receiver(chunks, datagrams, validator, key)
    try:
        while rx.conn.chunks:
            batch = rx.poll(0.0)
            if key is not None and any(not getattr(m, "_signed", False) for _, m in batch):
                res.failures.append("an unsigned message got through with signing on")
            if batch:
                for ev in pipeline.feed_many(m for _, m in batch):
                    res.events[ev["type"] if ev["type"] != "notice" else f"notice:{ev['level']}"] += 1
    except Exception:
        res.failures.append("exception: " + traceback.format_exc(limit=6))
    st = rx.stats()
    if st.io_errors:
        res.failures.append(f"receiver hid {st.io_errors} internal error(s)")
    res.accepted += st.accepted
    res.rejects.update(st.rejects)
    res.failures.extend(state_problems(pipeline))
    return res


@dataclass
class Warm:
    """A pipeline and validator fed the first part of the corpus; each case starts from a copy."""

    scenario: Scenario
    pipeline: Pipeline
    validator: link.ValidatorState
    window: list[bytes]

    def fresh(self) -> tuple[Pipeline, link.ValidatorState]:
        return copy.deepcopy(self.pipeline), copy.deepcopy(self.validator)


def warm_start(warm_s: float = 8.0, window_s: float = 3.0, seed: int = 1) -> Warm:
    """Feed ``warm_s`` seconds of the fuzz sortie; the next ``window_s`` seconds are the window
    the cases mutate (it holds at least one laser shot and a dozen VOR samples)."""
    s = fuzz_scenario()
    frames = sortie_frames(s, warm_s + window_s, seed)
    dec = MOD.MAVLink(None)
    t_of = []
    for f in frames:
        m = dec.decode(bytearray(f))
        rule = RULES.get(m.get_type())
        tf = rule.time_field if rule else None
        t = getattr(m, tf) if tf else None
        t_of.append(None if t is None else (t / 1e3 if tf.endswith("_ms") else t / 1e6))
    split = next(k for k, t in enumerate(t_of) if t is not None and t - t_of[0] >= warm_s)
    p = Pipeline(s)
    res = run_case(p, frames[:split], validator=(v := link.ValidatorState()))
    if res.failures or res.rejects:
        raise RuntimeError(f"warm-up is not clean: {res.failures} {res.rejects}")
    return Warm(s, p, v, frames[split:])


# ---------------------------------------------------------------------------------------------
# the heavy driver
# ---------------------------------------------------------------------------------------------


def heavy(cases: int, seed: int, mutate_fraction: float = 0.2, log: Any = print,
          sortie_s: float | None = None) -> dict[str, Any]:
    """Whole sorties (or their first ``sortie_s`` seconds), each with ``mutate_fraction`` of its
    packets mutated, until ``cases`` mutations have gone through; a fresh pipeline per sortie,
    as a restarted gateway would have."""
    s = fuzz_scenario()
    plain = sortie_frames(s, sortie_s, seed)
    rng = random.Random(seed)
    signed_passes = 0
    by_op: Counter = Counter()
    total = CaseResult()
    failures: list[str] = []
    done = passes = 0
    t0 = time.monotonic()
    while done < cases:
        signed = passes % 3 == 2  # every third sortie signed, checked with the key
        signed_passes += signed
        # signed afresh: a receiver refuses signatures more than a minute older than its clock
        frames = sign_frames(plain, FUZZ_KEY, time.time()) if signed else list(plain)
        k = min(cases - done, max(1, int(len(frames) * mutate_fraction)))
        for _ in range(k):
            op, i, a, b, v = random_mutation(rng)
            by_op[op] += 1
            frames = mutate(frames, op, i, a, b, v)
        done += k
        passes += 1
        datagrams = passes % 4 != 0  # every fourth sortie as a byte stream (TCP, serial)
        chunks = frames if datagrams else _stream_chunks(frames, rng)
        res = run_case(Pipeline(s), chunks, datagrams, key=FUZZ_KEY if signed else None)
        total.accepted += res.accepted
        total.rejects.update(res.rejects)
        total.events.update(res.events)
        failures.extend(f"sortie {passes}: {f}" for f in res.failures)
        log(f"sortie {passes}: {done}/{cases} cases, {res.accepted} accepted, "
            f"{sum(res.rejects.values())} rejected, {len(res.failures)} failures "
            f"({time.monotonic() - t0:.0f} s)")
    return {"cases": done, "sorties": passes, "signed_sorties": signed_passes,
            "packets_per_sortie": len(plain), "by_op": dict(by_op),
            "accepted": total.accepted, "rejects": dict(total.rejects), "events": dict(total.events),
            "failures": failures, "seconds": time.monotonic() - t0}


def _stream_chunks(frames: list[bytes], rng: random.Random) -> list[bytes]:
    data = b"".join(frames)
    out, pos = [], 0
    while pos < len(data):
        n = rng.randrange(1, 4096)
        out.append(data[pos : pos + n])
        pos += n
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--fraction", type=float, default=0.2, help="share of a sortie's packets mutated")
    args = ap.parse_args(argv)
    r = heavy(args.cases, args.seed, args.fraction)
    print(f"\n{r['cases']} mutations over {r['sorties']} sorties ({r['signed_sorties']} signed) of "
          f"{r['packets_per_sortie']} packets in {r['seconds']:.0f} s")
    print("mutations: " + ", ".join(f"{k} {v}" for k, v in sorted(r["by_op"].items())))
    print(f"accepted: {r['accepted']}")
    print("rejected: " + ", ".join(f"{k} {v}" for k, v in sorted(r["rejects"].items())))
    print("pipeline events: " + ", ".join(f"{k} {v}" for k, v in sorted(r["events"].items())))
    print(f"failures: {len(r['failures'])}")
    for f in r["failures"][:20]:
        print("  " + f.strip().replace("\n", "\n    "))
    return 1 if r["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
