"""The tlog block scanner against the reference (one record at a time) scanner.

``iter_tlog`` frames clean stretches of a file in blocks with numpy and hands anything else to
the reference scanner. Its output must be the reference's in every case: the same records, the
same :class:`LogStats`, the same error at the same point. These tests run both over clean logs
and over logs damaged at random (bytes flipped, inserted, deleted, the file cut), with and
without salvage, CRC checks and an id filter, and with blocks small enough that block edges
and hand-overs fall everywhere.
"""

from __future__ import annotations

import os
import random
from itertools import chain
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavcommon
from pymavlink.generator.mavcrc import x25crc_slow
from senders import signed_sender

from vorcal_link import logs
from vorcal_link.logs import LogError, LogStats, TlogWriter, crc_extra_map, iter_tlog, mavlink_crc

T0 = 1_700_000_000.0
ATT = mavcommon.MAVLINK_MSG_ID_ATTITUDE
GPI = mavcommon.MAVLINK_MSG_ID_GLOBAL_POSITION_INT


def _messages(n: int, seed: int) -> list[tuple[float, bytes]]:
    """A mixed stream: MAVLink 2 (payloads with trailing zeros cut), MAVLink 1, signed frames,
    long frames, and frames of ids no dialect knows (so no CRC_EXTRA can check them)."""
    rng = random.Random(seed)
    mav = mavcommon.MAVLink(None, srcSystem=1, srcComponent=1)
    signed = signed_sender(mavcommon, 2)
    out = []
    for i in range(n):
        k = rng.randrange(10)
        if k == 0:
            m = mavcommon.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
            raw = m.pack(mav, force_mavlink1=rng.random() < 0.5)
        elif k == 1:
            raw = mavcommon.MAVLink_global_position_int_message(
                i, 515_000_000 + i, -1_000_000, 1_200_000, 1_100_000, rng.choice([0, 5500]), -20, 3,
                rng.choice([0, 9000])).pack(mav)
        elif k == 2:
            raw = mavcommon.MAVLink_statustext_message(6, f"circuit {i}".encode(), 0, 0).pack(mav)
        elif k == 3:
            raw = mavcommon.MAVLink_gps_rtcm_data_message(
                0, 180, bytes(rng.randrange(256) for _ in range(180))).pack(mav)
        elif k == 4:
            raw = mavcommon.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(signed)
        elif k == 5:
            # An id of no dialect: a well-formed MAVLink 2 frame whose CRC nobody can check.
            payload = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
            hdr = bytes([0xFD, len(payload), 0, 0, i & 0xFF, 9, 9, 0x39, 0x30, 0x7A])
            raw = hdr + payload + bytes([rng.randrange(256), rng.randrange(256)])
        else:
            raw = mavcommon.MAVLink_attitude_message(
                i, rng.uniform(-1, 1), rng.uniform(-1, 1), 0.5, 0, 0, 0).pack(mav)
        out.append((T0 + i * 0.01, bytes(raw)))
    return out


def _write(path: Path, msgs: list[tuple[float, bytes]]) -> bytes:
    with TlogWriter(path) as w:
        for t, raw in msgs:
            w.write(raw, t)
    return path.read_bytes()


def _damage(data: bytes, rng: random.Random) -> bytes:
    """One to four random edits: flip, insert, delete, overwrite a span, or cut the tail."""
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        kind = rng.choice(["flip", "insert", "delete", "span", "cut"])
        at = rng.randrange(max(1, len(b)))
        if kind == "flip" and b:
            b[at] ^= 1 << rng.randrange(8)
        elif kind == "insert":
            b[at:at] = rng.randbytes(rng.randint(1, 40))
        elif kind == "delete":
            del b[at : at + rng.randint(1, 40)]
        elif kind == "span":
            n = rng.randint(1, 60)
            b[at : at + n] = rng.choice([bytes(n), rng.randbytes(n), b"\xfd" * n])
        elif kind == "cut":
            del b[at:]
    return bytes(b)


def _read(it: Any) -> tuple[list[logs.TlogRecord], str | None]:
    recs: list[logs.TlogRecord] = []
    try:
        for r in it:
            recs.append(r)
    except LogError as exc:
        return recs, f"{type(exc).__name__}: {exc}"
    return recs, None


def _reference(path: Path, salvage: bool, crc: Any, ids: Any) -> tuple[list, str | None, LogStats]:
    stats = LogStats(path=str(path))
    recs, err = _read(chain.from_iterable(logs._tlog_runs(path, stats, salvage, crc, ids, fast=False)))
    return recs, err, stats


def _fast(path: Path, salvage: bool, crc: Any, ids: Any) -> tuple[list, str | None, LogStats]:
    it = iter_tlog(path, salvage=salvage, crc_extra=crc, msgids=ids)
    recs, err = _read(it)
    return recs, err, it.stats


CRC_ALL = crc_extra_map(mavcommon)
CONFIGS = [
    # salvage, crc_extra, msgids
    (False, None, None),
    (True, None, None),
    (False, CRC_ALL, None),
    (True, CRC_ALL, None),
    (True, crc_extra_map(mavcommon, {ATT, GPI}), {ATT, GPI}),
    (False, crc_extra_map(mavcommon, {ATT}), {ATT, 0}),
    (True, None, {0, 31_033}),
]


def _same(path: Path, what: str) -> None:
    for salvage, crc, ids in CONFIGS:
        ref = _reference(path, salvage, crc, ids)
        got = _fast(path, salvage, crc, ids)
        where = f"{what}, salvage={salvage}, crc={crc is not None}, ids={ids}"
        assert got[1] == ref[1], where
        assert got[0] == ref[0], where
        assert got[2] == ref[2], where


@pytest.fixture(params=[None, 300, 1024], ids=["block-default", "block-300", "block-1k"])
def block_bytes(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> int | None:
    """Small blocks put block edges (and hand-overs back to the block scanner) everywhere."""
    if request.param is not None:
        monkeypatch.setattr(logs, "_BLOCK_BYTES", request.param)
    return request.param


def test_clean_logs_are_read_the_same(tmp_path: Path, block_bytes: int | None) -> None:
    for seed in range(4):
        p = tmp_path / f"clean{seed}.tlog"
        _write(p, _messages(300, seed))
        _same(p, f"clean seed {seed}")
        ref = _reference(p, False, None, None)
        assert ref[1] is None and len(ref[0]) == 300  # the test logs really are clean


def test_short_frames_at_block_edges_and_the_end(tmp_path: Path, block_bytes: int | None) -> None:
    """MAVLink 1 frames of 0 and 1 payload bytes are shorter than the 18 bytes the block path
    needs to read a header: they go to the reference scanner, mid-file and as the last record."""
    free = min(set(range(1, 256)) - set(mavcommon.mavlink_map))  # an id no CRC_EXTRA checks
    tiny = [bytes([0xFE, n, 0, 1, 1, free]) + bytes(n) + b"\x00\x00" for n in (0, 1)]
    msgs = _messages(120, 5)
    rng = random.Random(9)
    for i in sorted(rng.sample(range(len(msgs)), 15), reverse=True):
        msgs.insert(i, (msgs[i][0], rng.choice(tiny)))
    for last in tiny:
        p = tmp_path / "tiny.tlog"
        _write(p, [*msgs, (T0 + 99.0, last)])
        _same(p, "short frames")
        assert _reference(p, False, None, None)[0][-1].raw == last


def test_damaged_logs_are_read_the_same(tmp_path: Path, block_bytes: int | None) -> None:
    data = _write(tmp_path / "clean.tlog", _messages(250, 7))
    rng = random.Random(11 + (block_bytes or 0))
    p = tmp_path / "bad.tlog"
    errors = salvaged = 0
    for case in range(60):
        p.write_bytes(_damage(data, rng))
        _same(p, f"damage case {case}")
        errors += _reference(p, False, CRC_ALL, None)[1] is not None
        salvaged += _reference(p, True, CRC_ALL, None)[2].resyncs > 0
    assert errors > 40 and salvaged > 30  # the damage did reach the error and salvage paths


def test_timestamps_salvage_finds_implausible(tmp_path: Path, block_bytes: int | None) -> None:
    """Records whose timestamps jump by days, next to damage: salvage's resync refuses them."""
    msgs = _messages(200, 3)
    rng = random.Random(5)
    for i in rng.sample(range(len(msgs)), 20):
        msgs[i] = (msgs[i][0] + rng.choice([-1, 1]) * 5 * 86400.0, msgs[i][1])
    data = _write(tmp_path / "t.tlog", msgs)
    p = tmp_path / "tbad.tlog"
    for case in range(20):
        p.write_bytes(_damage(data, rng))
        _same(p, f"timestamp case {case}")


def test_early_close_leaves_the_same_stats(tmp_path: Path, block_bytes: int | None) -> None:
    p = tmp_path / "c.tlog"
    _write(p, _messages(400, 2))
    for ids in (None, {ATT}, {0}):
        total = len(_reference(p, True, CRC_ALL, ids)[0])
        for k in sorted(k for k in {1, 2, 57, 199, total - 1, total} if 0 < k <= total):
            stats = LogStats(path=str(p))
            runs = logs._tlog_runs(p, stats, True, CRC_ALL, ids, fast=False)
            ref = chain.from_iterable(runs)
            want = [next(ref) for _ in range(k)]
            runs.close()
            it = iter_tlog(p, salvage=True, crc_extra=CRC_ALL, msgids=ids)
            got = [next(it) for _ in range(k)]
            it.close()
            assert got == want and it.stats == stats, (ids, k)


def test_records_are_namedtuples_as_before(tmp_path: Path) -> None:
    p = tmp_path / "r.tlog"
    msgs = _messages(50, 1)
    _write(p, msgs)
    recs = list(iter_tlog(p, crc_extra=CRC_ALL))
    assert all(type(r) is logs.TlogRecord for r in recs)
    assert [r.raw for r in recs] == [raw for _, raw in msgs]
    assert [r.t_unix_s for r in recs] == [(int(round(t * 1e6)) & ~3) / 1e6 for t, _ in msgs]
    assert recs[0]._asdict().keys() == {"t_unix_s", "msgid", "raw", "offset"}


def test_crc_of_many_frames_matches_pymavlink() -> None:
    """The table-driven CRC of many rows at once against pymavlink's bitwise reference and
    against the binascii one, for every length a MAVLink frame can have."""
    rng = np.random.default_rng(4)
    for m in (*range(1, 12), 37, 100, 255, 264):
        rows = rng.integers(0, 256, (5, m), dtype=np.uint8)
        extra = rng.integers(0, 256, 5)
        got = logs.mavlink_crc_many(rows, extra)
        for row, e, c in zip(rows, extra, got, strict=True):
            ref = x25crc_slow(bytes(row) + bytes([int(e)])).crc
            assert int(c) == ref == mavlink_crc(bytes(row), int(e)), m


def test_clean_logs_take_the_block_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The equality tests would pass if everything went to the reference scanner: count what
    it frames. A clean log: nothing (block edges included); a damaged one: the damage."""
    framed: list[int] = []
    reference = logs._scan_scalar

    def counting(*args: Any) -> Any:
        for rec in reference(*args):
            framed.append(rec.offset)
            yield rec

    monkeypatch.setattr(logs, "_scan_scalar", counting)
    monkeypatch.setattr(logs, "_BLOCK_BYTES", 1024)
    p = tmp_path / "clean.tlog"
    data = _write(p, _messages(400, 8))
    for salvage in (False, True):
        recs = list(iter_tlog(p, salvage=salvage, crc_extra=CRC_ALL))
        assert len(recs) == 400 and framed == []
    hit = next(r for r in recs[200:] if r.msgid == ATT)
    bad = bytearray(data)
    bad[hit.offset + 8 + 12] ^= 0xFF  # a payload byte: only its CRC shows it
    p.write_bytes(bad)
    assert len(list(iter_tlog(p, salvage=True, crc_extra=CRC_ALL))) == 399
    assert framed and min(framed) > hit.offset and len(framed) < 100  # near it, then back
