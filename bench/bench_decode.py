"""How fast can a tlog be turned into the messages the pipeline needs?

Writes a 100k-message tlog like a sortie's (ATTITUDE 50 Hz, GLOBAL_POSITION_INT 10 Hz,
HEARTBEAT and SYS_STATUS 1 Hz) and times:

  a)  pymavlink's ``mavlink_connection(path).recv_match()`` loop (decodes everything)
  a2) the same with ``recv_match(type=[...])`` (pymavlink's own mmap index)
  b)  ``iter_tlog`` framing, decoding only ATTITUDE and GLOBAL_POSITION_INT with ``mav.decode``
  b2) as b, with our CRC check on those two ids as well
  b3) as b2, decoded into light messages (``vorcal_link.decode``, what ``vorcal process`` does)
  c)  ``iter_tlog`` framing alone
  f)  framing with CRC checks on every id, as ``vorcal process`` asks for, three ways: the block
      scanner (``iter_tlog``), the reference scanner it hands damage to (one record at a time),
      and mavutil's own framing (``recv_msg`` with its CRC check, no decode skipped)

and prints messages per second (of the whole file), microseconds per record for the framing,
and the ratios b/a and block/reference.
Run: ``python bench/bench_decode.py [n_messages]``.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Callable
from itertools import chain
from pathlib import Path

os.environ["MAVLINK20"] = "1"  # before mavutil is imported

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavcommon  # noqa: E402

from vorcal_link import logs  # noqa: E402
from vorcal_link.decode import make_decoder  # noqa: E402
from vorcal_link.logs import LogStats, TlogWriter, crc_extra_map, iter_tlog  # noqa: E402

WANTED = ("ATTITUDE", "GLOBAL_POSITION_INT")


def write_sortie(path: Path, n: int) -> None:
    """n messages at the rates of a sortie, timestamps at 50 Hz steps."""
    mav = mavcommon.MAVLink(None, srcSystem=1, srcComponent=1)
    t0 = 1_700_000_000.0
    written = 0
    k = 0
    with TlogWriter(path) as w:
        while written < n:
            t = t0 + k * 0.02
            batch = [mavcommon.MAVLink_attitude_message(k * 20, 0.01, -0.02, 1.5, 0.0, 0.0, 0.1)]
            if k % 5 == 0:
                batch.append(mavcommon.MAVLink_global_position_int_message(
                    k * 20, 515_000_000 + k, -1_000_000 - k, 1_200_000, 1_100_000,
                    5500, -20, 3, 9000))
            if k % 50 == 0:
                batch.append(mavcommon.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3))
                batch.append(mavcommon.MAVLink_sys_status_message(
                    0, 0, 0, 500, 12000, 100, 90, 0, 0, 0, 0, 0, 0))
            for m in batch[: n - written]:
                w.write(m.pack(mav), t)
                written += 1
            k += 1


def run_mavutil(path: Path, types: list[str] | None = None) -> int:
    conn = mavutil.mavlink_connection(str(path), dialect="common")
    n = 0
    while conn.recv_match(type=types) is not None:
        n += 1
    conn.close()
    return n


def run_iter_tlog(path: Path, crc: bool = False, decode: bool = True, light: bool = False) -> int:
    mav = mavcommon.MAVLink(None)
    ids = {mavcommon.MAVLINK_MSG_ID_ATTITUDE, mavcommon.MAVLINK_MSG_ID_GLOBAL_POSITION_INT}
    crc_extra = crc_extra_map(mavcommon, ids) if crc else None
    fast = make_decoder(mavcommon, ids)
    n = 0
    for rec in iter_tlog(path, msgids=ids, crc_extra=crc_extra):
        if light:
            fast(rec.raw)
        elif decode:
            mav.decode(bytearray(rec.raw))
        n += 1
    return n


def run_framing(path: Path, fast: bool) -> int:
    """Frame every record with its CRC checked, building the records; decode nothing."""
    crc_extra = crc_extra_map(mavcommon)
    if fast:
        it = iter_tlog(path, crc_extra=crc_extra)
    else:
        stats = LogStats(path=str(path))
        it = chain.from_iterable(logs._tlog_runs(path, stats, False, crc_extra, None, fast=False))
    n = 0
    for _rec in it:
        n += 1
    return n


def run_mavutil_framing(path: Path) -> int:
    """mavutil's framing and CRC check; it decodes every message too (it cannot not)."""
    conn = mavutil.mavlink_connection(str(path), dialect="common")
    n = 0
    while conn.recv_msg() is not None:
        n += 1
    conn.close()
    return n


def best_of(fn: Callable[[], int], repeat: int = 3,
            clock: Callable[[], float] = time.perf_counter) -> tuple[float, int]:
    best = float("inf")
    n = 0
    for _ in range(repeat):
        t = clock()
        n = fn()
        best = min(best, clock() - t)
    return best, n


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 100_000
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "sortie.tlog"
        write_sortie(path, n)
        cases: list[tuple[str, Callable[[], int]]] = [
            ("a  mavutil recv_match loop", lambda: run_mavutil(path)),
            ("a2 mavutil recv_match(type=...)", lambda: run_mavutil(path, list(WANTED))),
            ("b  iter_tlog + decode wanted", lambda: run_iter_tlog(path)),
            ("b2 iter_tlog + CRC + decode wanted", lambda: run_iter_tlog(path, crc=True)),
            ("b3 as b2, light decode (vorcal process)", lambda: run_iter_tlog(path, crc=True, light=True)),
            ("c  iter_tlog framing only", lambda: run_iter_tlog(path, decode=False)),
        ]
        rates: dict[str, float] = {}
        print(f"{n} messages, {path.stat().st_size / 1e6:.1f} MB")
        for name, fn in cases:
            secs, got = best_of(fn)
            rates[name[:2].strip()] = n / secs
            print(f"{name:38s} {n / secs:>10,.0f} msg/s  ({got} yielded, {secs:.3f} s)")
        print(f"ratio b/a = {rates['b'] / rates['a']:.1f}, b/a2 = {rates['b'] / rates['a2']:.1f}, "
              f"b3/a = {rates['b3'] / rates['a']:.1f}, b3/b2 = {rates['b3'] / rates['b2']:.1f}")
        # CPU time beside wall time: on a shared machine it is far less disturbed by others.
        print("framing, CRC checked on every id (microseconds per record, best of 5, wall / CPU):")
        us = {}
        for name, fn in [("block scanner (iter_tlog)", lambda: run_framing(path, True)),
                         ("reference scanner", lambda: run_framing(path, False)),
                         ("mavutil recv_msg", lambda: run_mavutil_framing(path))]:
            wall, got = best_of(fn, 5)
            cpu, _ = best_of(fn, 5, time.process_time)
            us[name] = cpu / n * 1e6
            print(f"  {name:36s} {wall / n * 1e6:7.3f} / {us[name]:7.3f} us/record  ({got} records)")
        block = us["block scanner (iter_tlog)"]
        print(f"CPU ratio block/reference = {us['reference scanner'] / block:.1f}, "
              f"block/mavutil = {us['mavutil recv_msg'] / block:.1f}")


if __name__ == "__main__":
    main()
