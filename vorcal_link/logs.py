"""MAVLink logs: MAVProxy tlogs and Foxglove-ready MCAP, written crash-safe and read fast.

A log file is just another message source for the pipeline, so reading is built for speed:
:func:`iter_tlog` frames packets by their headers and never decodes a payload; the caller
decodes only the message ids it needs (``mav.decode(bytearray(raw))``), which is two to three
times faster than pymavlink's ``recv_match`` loop on a long log (``bench/bench_decode.py``).
Clean stretches of a tlog are framed a block at a time (a loop that only follows the length
bytes, then numpy for the CRCs); damage goes to a reference scanner, one record at a time,
whose output the block path reproduces exactly (``tests/test_tlog_scan.py``).

Both writers flush on a wall-clock timer in a background thread (default every 0.5 s, and
whether or not messages keep coming), so a recorder killed with SIGKILL loses at most about
that much; the readers have a ``salvage`` mode that recovers every complete record of such a
file.

tlog layout (MAVProxy): each record is an 8-byte big-endian unsigned microsecond Unix timestamp
followed by one raw MAVLink 1 or 2 packet. pymavlink's tlog reader takes the low 2 bits of the
timestamp as a link id, so :class:`TlogWriter` writes timestamps with those bits zeroed (a
resolution of 4 us, which is far below anything a packet timestamp means).

MCAP layout (what Foxglove plots): one channel per MAVLink message type on topic
``/mavlink/<MSG_NAME>``, schema encoding ``jsonschema``, message encoding ``json``, zstd
chunks. Each message holds the decoded fields, ``"_raw"`` (hex of the packet, so the file
replays as exactly the same byte stream), ``_sysid``/``_compid`` and ``timestamp`` as
``{sec, nsec}``.
"""

from __future__ import annotations

import binascii
import contextlib
import heapq
import json
import logging
import math
import mmap
import operator
import os
import re
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Collection, Generator, Iterator, Mapping
from dataclasses import dataclass
from itertools import chain, repeat
from pathlib import Path
from typing import IO, Any, Generic, NamedTuple, TypeVar

from .errors import VorcalError

log = logging.getLogger(__name__)

__all__ = [
    "LogError",
    "LogIterator",
    "LogStats",
    "McapRecorder",
    "TlogRecord",
    "TlogWriter",
    "crc_extra_map",
    "iter_mcap_json",
    "iter_mcap_mavlink",
    "iter_tlog",
    "mavlink_crc",
    "mavlink_json_schema",
    "open_log",
]

MAVLINK1_MAGIC = 0xFE
MAVLINK2_MAGIC = 0xFD
_SIGNATURE_LEN = 13
_TS = struct.Struct(">Q")
_TS_LINK_MASK = ~0x3
_MAX_GAP_S = 3 * 24 * 3600.0
"""A resynchronised record whose timestamp jumps by more than this is implausible (pymavlink
uses the same window when it rescans a damaged tlog)."""
_MAGIC_RE = re.compile(rb"[\xfd\xfe]")
MAVLINK_TOPIC_PREFIX = "/mavlink/"


class LogError(VorcalError):
    """A log file is missing, of unknown type, truncated or corrupt; the message is one line."""


class DamagedLogError(LogError):
    """A truncated or corrupt record, met without ``salvage``: salvaging would read past it."""


class TlogRecord(NamedTuple):
    """One framed packet. ``offset`` is the tlog record's byte offset (for MCAP: the offset of
    the chunk that holds it), so a problem can be pointed at in the file."""

    t_unix_s: float
    msgid: int
    raw: bytes
    offset: int


@dataclass
class LogStats:
    """What a read found, filled in as the iterator advances (complete once it is exhausted)."""

    path: str
    records: int = 0
    """Records yielded."""
    frames: int = 0
    """Records framed, including those filtered out by ``msgids`` or topic."""
    skipped_bytes: int = 0
    """Bytes that belonged to no complete, valid record (salvage only)."""
    resyncs: int = 0
    """Damaged regions skipped over (salvage only)."""
    crc_errors: int = 0
    truncated: bool = False
    """The file ends inside a record (or, for MCAP, before its footer)."""
    chunks: int = 0
    """MCAP chunks read."""
    first_error: str | None = None
    """One-line description of the first problem met."""


T = TypeVar("T")


class LogIterator(Generic[T]):
    """An iterator over log records that carries its :class:`LogStats`."""

    def __init__(
        self, gen: Iterator[T], stats: LogStats, close: Callable[[], None] | None = None
    ) -> None:
        self._gen = gen
        self.stats = stats
        self._close = close

    def __iter__(self) -> Iterator[T]:
        return self._gen  # a for loop then runs the generator itself, not a call per record

    def __next__(self) -> T:
        return next(self._gen)

    def close(self) -> None:
        """Release the file early (generators otherwise close it when collected)."""
        close = self._close or getattr(self._gen, "close", None)
        if close is not None:
            close()


# ---------------------------------------------------------------------------------------------
# CRC
# ---------------------------------------------------------------------------------------------

_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def mavlink_crc(data: bytes | bytearray | memoryview, crc_extra: int) -> int:
    """MAVLink's X.25 (CRC-16/MCRF4XX) of ``data`` followed by the CRC_EXTRA byte.

    pymavlink's ``x25crc`` is pure Python unless the optional ``fastcrc`` wheel is present
    (about 9 us for a 40-byte packet). MCRF4XX is the bit-reflected form of the CCITT CRC that
    ``binascii.crc_hqx`` computes in C, so reflecting the input bytes (``bytes.translate``) and
    the result gives the same value in well under a microsecond.
    """
    c = binascii.crc_hqx(bytes(data).translate(_REV8), 0xFFFF)
    c = binascii.crc_hqx(_REV8[crc_extra : crc_extra + 1], c)
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


def crc_extra_map(module: Any, msgids: Collection[int] | None = None) -> dict[int, int]:
    """``{msgid: crc_extra}`` from a generated pymavlink module, for the ids to be checked."""
    mmap_ = module.mavlink_map
    ids = mmap_.keys() if msgids is None else [i for i in msgids if i in mmap_]
    return {i: mmap_[i].crc_extra for i in ids}


_MAX_CRC_BYTES = 9 + 255 + 1  # a MAVLink 2 header after the magic, the payload, CRC_EXTRA
_crc_tables: tuple[Any, Any] | None = None


def _x25_tables() -> tuple[Any, Any]:
    """Tables that turn the CRC of many frames into a gather and an XOR reduction (numpy).

    The X.25 step is linear over GF(2) in (crc, byte), so for a message of ``m`` bytes
    ``crc = A[m] ^ XOR_j R[m - 1 - j][d_j]``: ``R[z][v]`` is what byte value ``v`` contributes
    when ``z`` bytes follow it (its step from a zero CRC, then ``z`` zero bytes), and ``A[m]``
    is the CRC of ``m`` zero bytes from the 0xFFFF seed. Built once, 265 steps over 256 values.
    """
    global _crc_tables
    if _crc_tables is None:
        import numpy as np

        def step(crc: Any, byte: Any) -> Any:
            tmp = (byte ^ crc) & 0xFF
            tmp = (tmp ^ (tmp << 4)) & 0xFF
            return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF

        r = np.empty((_MAX_CRC_BYTES, 256), np.uint32)
        r[0] = step(np.zeros(256, np.uint32), np.arange(256, dtype=np.uint32))
        a = np.empty(_MAX_CRC_BYTES + 1, np.uint32)
        a[0] = 0xFFFF
        for z in range(1, _MAX_CRC_BYTES):
            r[z] = step(r[z - 1], np.uint32(0))
        for m in range(1, _MAX_CRC_BYTES + 1):
            a[m] = step(a[m - 1], np.uint32(0))
        _crc_tables = (r.astype(np.uint16).ravel(), a.astype(np.uint16))
    return _crc_tables


def mavlink_crc_many(data: Any, crc_extra: Any) -> Any:
    """:func:`mavlink_crc` of every row of an (N, m) uint8 array, each followed by its own
    CRC_EXTRA byte (N values), as N uint16: one gather and one XOR reduction over all rows."""
    import numpy as np

    r, a = _x25_tables()
    n, m = data.shape
    # Byte j of a row has m - j bytes after it (the CRC_EXTRA byte included): table row m - j.
    idx = data + np.arange(m * 256, 0, -256, dtype=np.intp)
    crc = np.bitwise_xor.reduce(r.take(idx), axis=1) if m else np.zeros(n, np.uint16)
    return crc ^ r.take(crc_extra) ^ a[m + 1]


# ---------------------------------------------------------------------------------------------
# Periodic flushing (tlog)
# ---------------------------------------------------------------------------------------------


class _Flusher:
    """Calls ``fn`` under ``lock`` every ``interval`` seconds of wall-clock time.

    A thread rather than a check in ``write()``: a recorder whose input stops must still get
    its last messages onto disk.
    """

    def __init__(self, interval: float, fn: Callable[[], None], lock: threading.Lock, name: str):
        self._interval = interval
        self._fn = fn
        self._lock = lock
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.error: BaseException | None = None

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        while not self._stop.wait(self._interval):
            try:
                with self._lock:
                    self._fn()
            except (OSError, ValueError) as exc:  # disk full, file closed under us
                self.error = exc
                log.error("log flush failed: %s", exc)
                return


# ---------------------------------------------------------------------------------------------
# tlog writing
# ---------------------------------------------------------------------------------------------


def _packet_length(packet: bytes | bytearray | memoryview) -> int:
    """Expected length of a MAVLink packet from its header, or -1 if the header is not one."""
    if len(packet) < 8:
        return -1
    if packet[0] == MAVLINK2_MAGIC:
        return 12 + packet[1] + (_SIGNATURE_LEN if packet[2] & 1 else 0)
    if packet[0] == MAVLINK1_MAGIC:
        return 8 + packet[1]
    return -1


class TlogWriter:
    """Appends MAVProxy-format tlog records; a context manager.

    The file is flushed to the OS every ``flush_interval_s`` (default 0.5 s) and on close, so
    after a SIGKILL everything older than that is readable (``iter_tlog(..., salvage=True)``
    drops the one partial record at the end). ``fsync=True`` also survives power loss, at a
    syscall per flush. SIGINT needs nothing special: each record is a single ``write`` call,
    so a KeyboardInterrupt cannot split one, and the ``with`` block closes the file.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        append: bool = False,
        flush_interval_s: float = 0.5,
        fsync: bool = False,
    ) -> None:
        self.path = Path(path)
        self._f: IO[bytes] = open(self.path, "ab" if append else "wb")
        self._fsync = fsync
        self._lock = threading.Lock()
        self._dirty = False
        self.records = 0
        self._flusher = _Flusher(flush_interval_s, self._flush_locked, self._lock, "tlog-flush")
        self._flusher.start()

    def write(self, packet: bytes | bytearray | memoryview, t_unix_s: float) -> None:
        """Write one raw MAVLink packet received at ``t_unix_s`` (Unix seconds).

        The packet is checked against its own header so that a bad buffer cannot desynchronise
        every reader of the file.
        """
        n = _packet_length(packet)
        if n != len(packet):
            raise ValueError(
                f"not a complete MAVLink packet ({len(packet)} bytes, header says {n})"
            )
        if t_unix_s < 0:
            raise ValueError(f"negative timestamp {t_unix_s}")
        usec = int(round(t_unix_s * 1e6)) & _TS_LINK_MASK
        rec = _TS.pack(usec) + bytes(packet)
        with self._lock:
            if self._f.closed:
                raise ValueError("write to a closed TlogWriter")
            if self._flusher.error is not None:
                raise OSError(f"tlog {self.path}: flush failed: {self._flusher.error}")
            self._f.write(rec)
            self._dirty = True
            self.records += 1

    def write_msg(self, msg: Any, t_unix_s: float) -> None:
        """Write a pymavlink message as it went over the wire (``get_msgbuf()``)."""
        self.write(msg.get_msgbuf(), t_unix_s)

    def _flush_locked(self) -> None:
        if not self._dirty or self._f.closed:
            return
        self._f.flush()
        if self._fsync:
            os.fsync(self._f.fileno())
        self._dirty = False

    def flush(self) -> None:
        """Push everything written so far to the OS now."""
        with self._lock:
            self._flush_locked()

    def close(self) -> None:
        """Flush and close; safe to call twice."""
        self._flusher.stop()
        with self._lock:
            if self._f.closed:
                return
            self._flush_locked()
            self._f.close()

    @property
    def closed(self) -> bool:
        return self._f.closed

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# tlog reading
# ---------------------------------------------------------------------------------------------


class _Frame(NamedTuple):
    length: int  # whole record: timestamp + packet
    msgid: int
    crc_checked: bool


def _frame_at(
    buf: mmap.mmap | bytes, pos: int, end: int, crc_extra: Mapping[int, int] | None
) -> _Frame | str:
    """Frame the tlog record at ``pos``, or say why there is none (used off the fast path)."""
    if end - pos < 9:
        return f"truncated record ({end - pos} bytes left)"
    magic = buf[pos + 8]
    if magic == MAVLINK2_MAGIC:
        if end - pos < 18:
            return f"truncated record ({end - pos} bytes left)"
        n = 20 + buf[pos + 9] + (_SIGNATURE_LEN if buf[pos + 10] & 1 else 0)
        msgid = buf[pos + 15] | (buf[pos + 16] << 8) | (buf[pos + 17] << 16)
        hdr = 10
    elif magic == MAVLINK1_MAGIC:
        if end - pos < 14:
            return f"truncated record ({end - pos} bytes left)"
        n = 16 + buf[pos + 9]
        msgid = buf[pos + 13]
        hdr = 6
    else:
        return f"bad magic 0x{magic:02x}"
    if pos + n > end:
        return f"truncated record ({n} bytes needed, {end - pos} left)"
    checked = False
    if crc_extra is not None:
        extra = crc_extra.get(msgid)
        if extra is not None:
            plen = buf[pos + 9]
            body_end = pos + 8 + hdr + plen
            want = buf[body_end] | (buf[body_end + 1] << 8)
            if mavlink_crc(buf[pos + 9 : body_end], extra) != want:
                return f"CRC mismatch for message id {msgid}"
            checked = True
    return _Frame(n, msgid, checked)


def _chain_ok(buf: mmap.mmap | bytes, nxt: int, end: int) -> bool:
    """Does the end of the file, or something that looks like a record, follow at ``nxt``?"""
    return nxt == end or (end - nxt >= 9 and buf[nxt + 8] in (MAVLINK1_MAGIC, MAVLINK2_MAGIC))


def _plausible_t(buf: mmap.mmap | bytes, pos: int, last_t: float | None) -> bool:
    if last_t is None:
        return True
    t = _TS.unpack_from(buf, pos)[0] * 1e-6
    return abs(t - last_t) <= _MAX_GAP_S


def _resync(
    buf: mmap.mmap | bytes,
    start: int,
    end: int,
    crc_extra: Mapping[int, int] | None,
    last_t: float | None,
) -> int:
    """First offset >= ``start`` where a believable record begins, else ``end``.

    Believable: a complete frame with a timestamp within 3 days of the last good one, and
    either a valid CRC or another record (or the end of file) right after it.
    """
    i = start + 8
    while True:
        m = _MAGIC_RE.search(buf, i)
        if m is None:
            return end
        q = m.start() - 8
        i = m.start() + 1
        if q < start:
            continue
        fr = _frame_at(buf, q, end, crc_extra)
        if isinstance(fr, str):
            continue
        if not _plausible_t(buf, q, last_t):
            continue
        if fr.crc_checked or _chain_ok(buf, q + fr.length, end):
            return q


def _tlog_runs(
    path: Path,
    stats: LogStats,
    salvage: bool,
    crc_extra: Mapping[int, int] | None,
    msgids: Collection[int] | None,
    fast: bool = True,
) -> Generator[Iterator[TlogRecord], None, None]:
    """A tlog's records as a sequence of runs, for ``itertools.chain.from_iterable``: a block's
    clean records from the block scanner (an iterator that makes each as it is read), and the
    reference scanner's own generator wherever anything is less than clean (damage, a
    truncated tail), started at the first such record with the same state, so the records
    and stats are the same either way. ``fast=False`` runs the reference scanner over the
    whole file.

    Chaining the runs keeps a generator frame out of the path of every record; ``stats``
    frames and records are added at the end, or when an error or an early close ends the
    read, as the reference does.
    """
    # Blocks are read from the file; the map is for the reference scanner's random access.
    # (Every page of a map that is read stays in the process's resident set until it ends:
    # an 8 h log would add its whole size to the peak memory.)
    f = open(path, "rb", buffering=0)
    end = os.fstat(f.fileno()).st_size
    if end == 0:
        f.close()
        return
    buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    crc_ids = crc_extra if crc_extra else None
    wanted = frozenset(msgids) if msgids is not None else None
    tally = [0, 0]  # frames, records not yet added to stats
    state: list[Any] = [0, None, False]  # pos, last good timestamp, reference run finished
    scalar: Generator[TlogRecord, None, None] | None = None
    try:
        scanner = _BlockScanner(f, buf, end, salvage, crc_ids, wanted) if fast else None
        while state[0] < end:
            if scanner is not None:
                pos, last_t = state[0], state[1]
                run, frame_of, n_frames, pos, last_t, clean = scanner.block(pos, last_t)
                state[0], state[1] = pos, last_t
                if run is not None:
                    recs, left, n_recs = run
                    try:
                        yield recs
                    except GeneratorExit:  # closed early: count what the reference would have
                        done = n_recs - operator.length_hint(left)
                        tally[0] += int(frame_of[done - 1]) + 1 if done else 0
                        tally[1] += done
                        raise
                    tally[1] += n_recs
                tally[0] += n_frames
                if clean:
                    continue
            stop = end if scanner is None else min(end, state[0] + _SCALAR_BYTES)
            state[2] = False
            scalar = _scan_scalar(buf, end, path, stats, salvage, crc_ids, wanted, stop,
                                  state, tally)
            yield scalar
            scalar = None
            if not state[2]:
                return  # it raised (DamagedLogError): the read is over, as the reference's is
    finally:
        if scalar is not None:
            scalar.close()
        _add_tally(stats, tally)
        buf.close()
        f.close()


def _add_tally(stats: LogStats, tally: list[int]) -> None:
    stats.frames += tally[0]
    stats.records += tally[1]
    tally[0] = tally[1] = 0


_BLOCK_BYTES = 1 << 18
"""File bytes framed per block on the fast path (about 5,000 records): numpy's per-call cost is
already lost in the noise (as fast as 1 MB blocks), and a block's arrays take about 6 MB."""
_SCALAR_BYTES = 4096
"""After an anomaly the reference scanner frames this much before the fast path resumes."""


class _BlockScanner:
    """The fast path: frames a block of the file with one Python loop that only follows the
    length bytes, then checks the block's records with numpy (CRCs grouped by length, and
    what salvage would require) and builds their records in bulk."""

    def __init__(
        self,
        f: IO[bytes],
        buf: mmap.mmap,
        end: int,
        salvage: bool,
        crc_ids: Mapping[int, int] | None,
        wanted: frozenset[int] | None,
    ) -> None:
        import numpy as np
        from numpy.lib.stride_tricks import sliding_window_view

        self.np, self.windows = np, sliding_window_view
        self.f, self.buf, self.end, self.salvage = f, buf, end, salvage
        keys = sorted(crc_ids) if crc_ids else [-1]
        self.crc_keys = np.array(keys, np.int64)
        self.crc_vals = np.array([crc_ids[k] for k in keys] if crc_ids else [0], np.intp)
        self.has_crc = bool(crc_ids)
        self.wanted = None if wanted is None else np.array(sorted(wanted), np.int64)

    def block(
        self, pos: int, last_t: float | None
    ) -> tuple[
        tuple[Iterator[TlogRecord], Iterator[int], int] | None,
        Any, int, int, float | None, bool,
    ]:
        """The clean run of records from ``pos`` within one block: the wanted ones' records
        (an iterator, one whose remaining length tells how many were read, their number; None
        if there are none), each one's index among the run's frames, all frames, where the run
        stopped, the last timestamp, and whether it stopped cleanly (at the block's end, not
        at something for the reference scanner)."""
        np, end = self.np, self.end
        lim = min(end, pos + _BLOCK_BYTES)
        self.f.seek(pos)
        blk = self.f.read(lim - pos)
        size = len(blk)
        if size != lim - pos:  # the file shrank under us: the reference meets what the map does
            return None, None, 0, pos, last_t, False
        starts: list[int] = []
        add = starts.append
        p = 0
        last = size - 18
        signed = 20 + _SIGNATURE_LEN
        # Follow the length bytes while a whole header (18 bytes: what the reference's
        # inline path needs) and the whole record are in the block.
        while p <= last:
            magic = blk[p + 8]
            if magic == MAVLINK2_MAGIC:
                q = p + (signed if blk[p + 10] & 1 else 20) + blk[p + 9]
            elif magic == MAVLINK1_MAGIC:
                q = p + 16 + blk[p + 9]
            else:
                break
            if q > size:
                break
            add(p)
            p = q
        if not starts:  # damage (or a block too small for a record): the reference's job
            return None, None, 0, pos, last_t, False
        # Clean if the loop stopped for want of bytes in a block that does not end the file.
        clean = lim < end and (p + 18 > size or blk[p + 8] in (MAVLINK1_MAGIC, MAVLINK2_MAGIC))
        s = np.array(starts, np.intp)
        u8 = np.frombuffer(blk, np.uint8)
        v2 = u8[s + 8] == MAVLINK2_MAGIC
        # MAVLink 2: the 24-bit id is bytes 15-17, the top three of a little-endian word at 14.
        id2 = self.windows(u8, 4)[s + 14].view("<u4").ravel() >> 8
        msgid = np.where(v2, id2, u8[s + 13]).astype(np.int64)
        stops = np.append(s[1:], p)
        ok = np.ones(len(s), bool)
        need = np.zeros(len(s), bool)
        if self.has_crc:
            k = np.searchsorted(self.crc_keys, msgid)
            k[k == len(self.crc_keys)] = 0
            need = self.crc_keys[k] == msgid
            if need.any():
                ok[need] = self._crc_ok(u8, s[need], v2[need], self.crc_vals[k[need]])
        if self.salvage and not need[-1] and not _chain_ok(self.buf, pos + p, end):
            ok[-1] = False  # the reference's check for an impostor decides this one
        n_ok = len(s) if ok.all() else int(np.argmin(ok))
        if n_ok < len(s):
            clean = False
            p = starts[n_ok]
        if n_ok == 0:
            return None, None, 0, pos + p, last_t, clean
        s, stops, msgid = s[:n_ok], stops[:n_ok], msgid[:n_ok]
        ts = self.windows(u8, 8)[s].view(">u8").ravel().astype(np.float64) / 1e6
        last_t = float(ts[-1])
        if self.wanted is None:
            sel = np.arange(n_ok)
        else:
            sel = np.flatnonzero(np.isin(msgid, self.wanted))
            s, stops, msgid, ts = s[sel], stops[sel], msgid[sel], ts[sel]
            if not len(sel):
                return None, None, n_ok, pos + p, last_t, clean
        # Records are made as they are read, each in C (map, zip; tuple.__new__ instead of the
        # NamedTuple's own __new__, a Python function), so a block's worth never lives at once:
        # a list of tuples would cost as much again in garbage collection (bytes are not
        # tracked by the collector, so the packets can be cut in advance).
        offsets = iter((s + pos).tolist())  # what is left of it says how many were read
        raws = [blk[a:b] for a, b in zip((s + 8).tolist(), stops.tolist(), strict=True)]
        fields = zip(ts.tolist(), msgid.tolist(), raws, offsets, strict=True)
        recs = map(tuple.__new__, repeat(TlogRecord), fields)
        return (recs, offsets, len(s)), sel, n_ok, pos + p, last_t, clean

    def _crc_ok(self, u8: Any, s: Any, v2: Any, extra: Any) -> Any:
        """Do the frames at ``s`` carry the CRC of their header and payload (and CRC_EXTRA)?

        Grouped by the number of bytes under the CRC, each group is one (N, m) array."""
        np = self.np
        body = s + 9  # the CRC covers the header after the magic byte, then the payload
        m = np.where(v2, 9, 5) + u8[s + 9]
        crc_at = body + m
        got = u8[crc_at].astype(np.uint16) | (u8[crc_at + 1].astype(np.uint16) << 8)
        ok = np.empty(len(s), bool)
        for mm in np.unique(m).tolist():
            g = np.flatnonzero(m == mm)
            rows = self.windows(u8, mm)[body[g]]
            ok[g] = mavlink_crc_many(rows, extra[g]) == got[g]
        return ok


def _scan_scalar(
    buf: mmap.mmap,
    end: int,
    path: Path,
    stats: LogStats,
    salvage: bool,
    crc_ids: Mapping[int, int] | None,
    wanted: frozenset[int] | None,
    stop: int,
    state: list[Any],
    tally: list[int],
) -> Generator[TlogRecord, None, None]:
    """The reference scanner, one record at a time: frames from ``state[0]`` until the first
    record boundary at or past ``stop``, then leaves that boundary, the last good timestamp
    and True (finished) in ``state``.

    Everything a damaged file needs (errors, resynchronisation, salvage) happens here; the
    block scanner only hands over to it. ``tally`` collects [frames, records]; an error
    adds them to ``stats`` at once, as the error ends the read.
    """
    unpack_ts = _TS.unpack_from
    pos, last_t = state[0], state[1]
    frames = records = 0
    finished = False
    try:
        while pos < stop:
            # Fast path, inline: a complete record, CRC-valid if its CRC was asked for.
            if end - pos >= 18:
                magic = buf[pos + 8]
                if magic == MAVLINK2_MAGIC:
                    n = 20 + buf[pos + 9] + (_SIGNATURE_LEN if buf[pos + 10] & 1 else 0)
                    msgid = buf[pos + 15] | (buf[pos + 16] << 8) | (buf[pos + 17] << 16)
                    body_end = pos + 18 + buf[pos + 9]
                elif magic == MAVLINK1_MAGIC:
                    n = 16 + buf[pos + 9]
                    msgid = buf[pos + 13]
                    body_end = pos + 14 + buf[pos + 9]
                else:
                    n = 0
                    msgid = body_end = -1
                extra = crc_ids.get(msgid) if crc_ids is not None else None
                if (
                    n
                    and pos + n <= end
                    and (
                        (extra is None and (not salvage or _chain_ok(buf, pos + n, end)))
                        or (
                            extra is not None
                            and mavlink_crc(buf[pos + 9 : body_end], extra)
                            == buf[body_end] | (buf[body_end + 1] << 8)
                        )
                    )
                ):
                    frames += 1
                    if wanted is None or msgid in wanted:
                        t = unpack_ts(buf, pos)[0] / 1e6
                        last_t = t
                        records += 1
                        yield TlogRecord(t, msgid, buf[pos + 8 : pos + n], pos)
                    elif salvage:
                        last_t = unpack_ts(buf, pos)[0] / 1e6
                    pos += n
                    continue

            # Slow path: CRC to check, the end of the file, or damage.
            fr = _frame_at(buf, pos, end, crc_ids)
            if isinstance(fr, str):
                if stats.first_error is None:
                    stats.first_error = f"{path}: corrupt tlog record at offset {pos}: {fr}"
                if fr.startswith("CRC"):
                    stats.crc_errors += 1
                if not salvage:
                    raise DamagedLogError(f"{path}: corrupt tlog record at offset {pos}: {fr}")
                q = _resync(buf, pos + 1, end, crc_ids, last_t)
                if q >= end:
                    stats.truncated = True
                stats.skipped_bytes += q - pos
                stats.resyncs += 1
                pos = q
                continue
            n = fr.length
            if salvage and not fr.crc_checked and not _chain_ok(buf, pos + n, end):
                # What follows is damaged: was this record damaged too (its length byte, say)?
                # If a believable record starts inside it, this one is the impostor.
                q = _resync(buf, pos + 1, end, crc_ids, last_t)
                if q < pos + n:
                    if stats.first_error is None:
                        stats.first_error = (
                            f"{path}: corrupt tlog record at offset {pos}: "
                            "overlaps the next valid record"
                        )
                    stats.skipped_bytes += q - pos
                    stats.resyncs += 1
                    pos = q
                    continue
            t = unpack_ts(buf, pos)[0] / 1e6
            last_t = t
            frames += 1
            if wanted is None or fr.msgid in wanted:
                records += 1
                yield TlogRecord(t, fr.msgid, buf[pos + 8 : pos + n], pos)
            pos += n
        finished = True
    finally:
        tally[0] += frames
        tally[1] += records
        if finished:
            state[:] = [pos, last_t, True]
        else:
            _add_tally(stats, tally)


def iter_tlog(
    path: str | os.PathLike[str],
    *,
    salvage: bool = False,
    crc_extra: Mapping[int, int] | None = None,
    msgids: Collection[int] | None = None,
) -> LogIterator[TlogRecord]:
    """Frame a tlog into :class:`TlogRecord` s without decoding any payload.

    ``crc_extra`` (``{msgid: crc_extra}``, see :func:`crc_extra_map`) turns on CRC checks for
    those ids only; ``msgids`` limits what is yielded (every record is still framed). Without
    ``salvage`` a damaged record raises :class:`LogError` naming its offset, when it is reached;
    with it the reader skips to the next believable record and counts what it skipped in
    ``.stats``.
    """
    p = Path(path)
    if not p.is_file():
        raise LogError(f"no such log file: {path}")
    stats = LogStats(path=str(p))
    runs = _tlog_runs(p, stats, salvage, crc_extra, msgids)
    return LogIterator(chain.from_iterable(runs), stats, close=runs.close)


# ---------------------------------------------------------------------------------------------
# MCAP writing
# ---------------------------------------------------------------------------------------------

_INT_TYPES = {
    "int8_t", "uint8_t", "int16_t", "uint16_t", "int32_t", "uint32_t", "int64_t", "uint64_t",
    "uint8_t_mavlink_version",
}  # fmt: skip
_TIME_SCHEMA = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}


def _field_schema(ftype: str, array_len: int, unit: str | None) -> dict[str, Any]:
    if ftype == "char":
        s: dict[str, Any] = {"type": "string"}
    else:
        item: dict[str, Any] = {"type": "integer"} if ftype in _INT_TYPES else {
            "type": ["number", "null"]  # NaN/inf are not JSON: written as null
        }
        s = item if array_len == 0 else {"type": "array", "items": item, "maxItems": array_len}
    if unit:
        s["description"] = unit
    return s


def _time_key(fieldnames: Collection[str]) -> str:
    """``timestamp`` unless the message has a field of that name (OPEN_DRONE_ID_* do)."""
    return "_timestamp" if "timestamp" in fieldnames else "timestamp"


def mavlink_json_schema(msg: Any) -> dict[str, Any]:
    """JSON schema for a pymavlink message type, from its field names, types and units."""
    names = list(getattr(msg, "fieldnames", []))
    types = dict(zip(names, getattr(msg, "fieldtypes", []), strict=False))
    lengths = dict(
        zip(getattr(msg, "ordered_fieldnames", names), getattr(msg, "array_lengths", []),
            strict=False)
    )
    units = getattr(msg, "fieldunits_by_name", {}) or {}
    props: dict[str, Any] = {
        "_raw": {"type": "string", "description": "raw MAVLink packet, hex"},
        _time_key(names): _TIME_SCHEMA,
        "_sysid": {"type": "integer"},
        "_compid": {"type": "integer"},
    }
    for name in names:
        props[name] = _field_schema(types.get(name, "float"), lengths.get(name, 0),
                                    units.get(name))
    return {"title": msg.get_type(), "type": "object", "properties": props}


def _json_default(o: Any) -> Any:
    if isinstance(o, (bytes, bytearray, memoryview)):
        return list(bytes(o))
    if hasattr(o, "tolist"):  # numpy scalars and arrays
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _finite(o: Any) -> Any:
    """Replace NaN/inf by None, recursively: Foxglove parses strict JSON."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if hasattr(o, "tolist"):
        return _finite(o.tolist())
    return o


def _dumps(obj: Any) -> bytes:
    try:
        s = json.dumps(obj, allow_nan=False, default=_json_default, separators=(",", ":"))
    except ValueError:
        s = json.dumps(_finite(obj), allow_nan=False, default=_json_default,
                       separators=(",", ":"))
    return s.encode()


def _ns(t_unix_s: float) -> int:
    return int(round(t_unix_s * 1e9))


_DECODERS: dict[str, Any] = {}


def _wire_message(msg: Any, raw: bytes) -> Any:
    """The message as its packet carries it.

    A message built locally and packed still holds Python doubles (0.1, not the float32 on
    the wire); decoding its own bytes makes the JSON fields agree with ``_raw`` exactly. A
    message that came off a link is already that, but one decode (a few us) is cheaper than
    being unsure.
    """
    modname = type(msg).__module__
    mav = _DECODERS.get(modname)
    if mav is None:
        mod = sys.modules.get(modname)
        if mod is None or not hasattr(mod, "MAVLink"):
            return msg
        mav = _DECODERS[modname] = mod.MAVLink(None)
    try:
        return mav.decode(bytearray(raw))
    except Exception:  # pymavlink raises MAVError and struct errors; keep the original
        return msg


def _writer_flush(writer: Any, stream: IO[bytes]) -> None:
    """Close the open chunk and push it to the OS.

    mcap >= 1.6 has ``Writer.flush()`` for this. Older releases only finish a chunk once it
    exceeds ``chunk_size``; their private ``__finalize_chunk`` does the same job.
    """
    flush = getattr(writer, "flush", None)
    if flush is not None:
        flush()
        return
    writer._Writer__finalize_chunk()
    stream.flush()


class McapRecorder:
    """Records MAVLink messages and JSON channels into an MCAP file Foxglove opens directly.

    Crash safety: an MCAP chunk is only readable once it is complete, so the chunk in progress
    is closed and the file flushed every ``flush_interval_s`` (default 0.5 s) with
    ``Writer.flush()``, not only when ``chunk_size`` fills. A SIGKILL then loses at most about
    that interval; :func:`iter_mcap_mavlink` with ``salvage=True`` reads the complete chunks of
    such a file. Half-second chunks still compress well with zstd.

    The ``mcap`` Writer runs in a worker thread, fed through a deque: ``write_*`` only encodes
    JSON and appends, so a KeyboardInterrupt (which Python raises only in the main thread) can
    never land inside the Writer and leave a half-built chunk. ``close()`` -- or the end of the
    main thread, if the owner forgets -- drains the queue and writes the summary (statistics,
    chunk and message indexes) that the indexed reader and Foxglove's seeking need.
    """

    _POLL_S = 0.02

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        flush_interval_s: float = 0.5,
        chunk_size: int = 1024 * 1024,
        fsync: bool = False,
        profile: str = "",
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self._stream: IO[bytes] = open(self.path, "wb")
        self._writer = Writer(
            self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD
        )
        self._writer.start(profile=profile, library="vorcal")
        if metadata:
            self._writer.add_metadata("vorcal", dict(metadata))
        self._flush_interval = flush_interval_s
        self._fsync = fsync
        self._lock = threading.Lock()  # caller side: channel registry and queue order
        self._queue: deque[tuple[Any, ...]] = deque()
        self._topics: dict[str, str] = {}  # topic -> schema key, as the callers registered it
        self._mav_types: dict[str, tuple[str, str]] = {}  # msg name -> (topic, time key)
        self._closing = threading.Event()
        self._closed = False
        self._error: BaseException | None = None
        self.message_count = 0
        # worker side
        self._w_schemas: dict[tuple[str, bytes], int] = {}
        self._w_channels: dict[str, int] = {}
        self._w_seq: dict[int, int] = {}
        self._w_counts: dict[str, int] = {}
        self._w_dirty = False
        self._thread = threading.Thread(target=self._run, name="mcap-writer")
        self._thread.start()

    # -- caller side ---------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._error is not None:
            raise OSError(f"MCAP recording to {self.path} failed: {self._error}")
        if self._closed or self._closing.is_set():
            raise ValueError("write to a closed McapRecorder")

    def _register(self, topic: str, schema_name: str, schema: Mapping[str, Any],
                  metadata: Mapping[str, str] | None) -> None:
        data = json.dumps(schema, sort_keys=True)
        key = f"{schema_name}\n{data}"
        known = self._topics.get(topic)
        if known is None:
            # Queue first, remember second: an interrupt in between only queues it twice.
            self._queue.append(("ch", topic, schema_name, data.encode(), dict(metadata or {})))
            self._topics[topic] = key
        elif known != key:
            raise ValueError(f"topic {topic} is already recorded with another schema")

    def write_mavlink(self, msg: Any, t_unix_s: float) -> None:
        """Record a decoded pymavlink message (with its raw bytes) on ``/mavlink/<NAME>``."""
        name = msg.get_type()
        if name == "BAD_DATA":
            return
        ns = _ns(t_unix_s)
        sec, nsec = divmod(ns, 1_000_000_000)
        with self._lock:
            self._check_open()
            entry = self._mav_types.get(name)
            if entry is None:
                topic = MAVLINK_TOPIC_PREFIX + name
                msgid = msg.get_msgId()
                meta = {"mavlink_msgid": str(msgid)} if msgid is not None else {}
                self._register(topic, f"mavlink.{name}", mavlink_json_schema(msg), meta)
                entry = (topic, _time_key(getattr(msg, "fieldnames", [])))
                self._mav_types[name] = entry
            topic, tkey = entry
            raw = bytes(msg.get_msgbuf())
            wire = _wire_message(msg, raw)
            # "_raw" first: the reader pulls it out without parsing the whole document.
            obj: dict[str, Any] = {"_raw": raw.hex(), tkey: {"sec": sec, "nsec": nsec}}
            hdr = getattr(wire, "_header", None)
            if hdr is not None:
                obj["_sysid"] = hdr.srcSystem
                obj["_compid"] = hdr.srcComponent
            d = wire.to_dict()
            d.pop("mavpackettype", None)
            obj.update(d)
            self._queue.append(("m", topic, ns, _dumps(obj)))
            self.message_count += 1

    def write_json(
        self,
        topic: str,
        obj: Mapping[str, Any],
        t_unix_s: float,
        schema_name: str,
        schema: Mapping[str, Any],
    ) -> None:
        """Record any JSON object (e.g. ``/vorcal/filter/<n>/status``) with its JSON schema.

        A ``timestamp`` ``{sec, nsec}`` is added when ``obj`` has none, so Foxglove can plot
        against it; NaN and inf become null, numpy values become lists and numbers.
        """
        ns = _ns(t_unix_s)
        sec, nsec = divmod(ns, 1_000_000_000)
        body = dict(obj)
        body.setdefault("timestamp", {"sec": sec, "nsec": nsec})
        sch = dict(schema)
        props = dict(sch.get("properties", {}))
        if "timestamp" not in props and "timestamp" not in obj:
            props["timestamp"] = _TIME_SCHEMA
            sch["properties"] = props
        data = _dumps(body)
        with self._lock:
            self._check_open()
            self._register(topic, schema_name, sch, None)
            self._queue.append(("m", topic, ns, data))
            self.message_count += 1

    def flush(self, timeout_s: float = 10.0) -> None:
        """Write everything queued so far as a complete chunk and push it to the OS; waits."""
        done = threading.Event()
        with self._lock:
            self._check_open()
            self._queue.append(("flush", done))
        if not done.wait(timeout_s):
            raise OSError(f"MCAP flush to {self.path} did not complete in {timeout_s} s")
        if self._error is not None:
            raise OSError(f"MCAP recording to {self.path} failed: {self._error}")

    def close(self) -> None:
        """Drain the queue, finish the file (summary, statistics, indexes) and close it.

        Safe to call twice; raises OSError if the worker failed to write.
        """
        self._closing.set()
        if self._thread.is_alive():
            self._thread.join()
        self._closed = True
        if self._error is not None:
            raise OSError(f"MCAP recording to {self.path} failed: {self._error}")

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- worker side ---------------------------------------------------------------------------

    def _run(self) -> None:
        next_flush = time.monotonic() + self._flush_interval
        try:
            while True:
                stopping = self._closing.wait(self._POLL_S)
                stopping = stopping or not threading.main_thread().is_alive()
                self._drain()
                now = time.monotonic()
                if now >= next_flush:
                    self._flush_file()
                    next_flush = now + self._flush_interval
                if stopping:
                    self._drain()
                    self._finish()
                    return
        except BaseException as exc:  # keep the error for the caller; the thread must end
            self._error = exc
            log.error("MCAP recording to %s failed: %s", self.path, exc)
            with contextlib.suppress(OSError):
                self._stream.close()
            # Wake anyone waiting on a flush.
            while self._queue:
                item = self._queue.popleft()
                if item[0] == "flush":
                    item[1].set()

    def _drain(self) -> None:
        q = self._queue
        w = self._writer
        while q:
            item = q.popleft()
            kind = item[0]
            if kind == "m":
                _, topic, ns, data = item
                cid = self._w_channels[topic]
                seq = self._w_seq.get(cid, 0)
                self._w_seq[cid] = seq + 1
                w.add_message(channel_id=cid, log_time=ns, data=data, publish_time=ns,
                              sequence=seq & 0xFFFFFFFF)
                self._w_counts[topic] = self._w_counts.get(topic, 0) + 1
                self._w_dirty = True
            elif kind == "ch":
                _, topic, schema_name, schema_data, meta = item
                if topic in self._w_channels:
                    continue
                skey = (schema_name, schema_data)
                sid = self._w_schemas.get(skey)
                if sid is None:
                    sid = w.register_schema(name=schema_name, encoding="jsonschema",
                                            data=schema_data)
                    self._w_schemas[skey] = sid
                self._w_channels[topic] = w.register_channel(
                    topic=topic, message_encoding="json", schema_id=sid, metadata=meta
                )
            elif kind == "flush":
                self._flush_file()
                item[1].set()

    def _flush_file(self) -> None:
        if not self._w_dirty:
            return
        _writer_flush(self._writer, self._stream)
        if self._fsync:
            os.fsync(self._stream.fileno())
        self._w_dirty = False

    def _finish(self) -> None:
        try:
            self._writer.finish()
            self._stream.flush()
            if self._fsync:
                os.fsync(self._stream.fileno())
        finally:
            self._stream.close()
        total = sum(self._w_counts.values())
        log.info(
            "MCAP %s closed: %d messages on %d channels (%s)",
            self.path, total, len(self._w_channels),
            ", ".join(f"{t} {n}" for t, n in sorted(self._w_counts.items())),
        )


# ---------------------------------------------------------------------------------------------
# MCAP reading
# ---------------------------------------------------------------------------------------------

_MCAP_MAGIC = b"\x89MCAP0\r\n"
_RAW_PREFIX = b'{"_raw":"'


def _mcap_damage(path: Path) -> tuple[int, str] | None:
    """Walk the top-level records (seeking over their bodies) to find where a file breaks."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        if f.read(8) != _MCAP_MAGIC:
            return 0, "not an MCAP file (bad magic)"
        pos = 8
        while True:
            head = f.read(9)
            if len(head) == 0:
                return pos, "file ends without a footer (recorder killed?)"
            if len(head) < 9:
                return pos, f"truncated record header ({len(head)} of 9 bytes)"
            opcode, length = struct.unpack("<BQ", head)
            if pos + 9 + length > size:
                return pos, (
                    f"record (opcode 0x{opcode:02x}) of {length} bytes runs past the end "
                    f"of the file ({size} bytes)"
                )
            if opcode == 0x02:  # footer
                f.seek(pos + 9 + length)
                if f.read(8) != _MCAP_MAGIC:
                    return pos + 9 + length, "bad magic after the footer"
                return None
            pos += 9 + length
            f.seek(pos)


def _mcap_error(path: Path, exc: BaseException | None) -> LogError:
    where = _mcap_damage(path)
    if where is not None:
        off, why = where
        return DamagedLogError(f"{path}: corrupt or truncated mcap at offset {off}: {why}")
    return LogError(f"{path}: unreadable mcap: {type(exc).__name__}: {exc}")


def _mcap_messages(
    path: Path,
    stats: LogStats,
    salvage: bool,
    want_topic: Callable[[str], bool],
) -> Iterator[tuple[int, str, bytes, int]]:
    """``(log_time_ns, topic, data, chunk_offset)`` in log-time order.

    Chunks are read in file order by the stream reader (which works without the summary, so
    on a killed recorder's file too) and merged through a heap: a message is released once no
    chunk still to come can hold an earlier one. With the summary that bound is exact; when
    salvaging it assumes chunk start times do not go backwards, which holds for a recorder fed
    monotonic timestamps.
    """
    from mcap.reader import make_reader
    from mcap.records import Channel, Chunk, Footer, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    watermarks: dict[int, int] = {}
    with open(path, "rb") as f:
        if f.read(8) != _MCAP_MAGIC:
            raise LogError(f"{path}: not an MCAP file (bad magic)")
        f.seek(0)
        if not salvage:
            try:
                summary = make_reader(f).get_summary()
            except Exception as exc:  # the library raises many types on a damaged file
                raise _mcap_error(path, exc) from exc
            if summary is not None and summary.chunk_indexes:
                idx = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
                low = idx[-1].message_start_time
                for ci in reversed(idx):
                    low = min(low, ci.message_start_time)
                    watermarks[ci.chunk_start_offset] = low
            f.seek(0)

        topics: dict[int, str] = {}
        heap: list[tuple[int, int, str, bytes, int]] = []
        counter = 0
        # No record can be longer than the file: a corrupt length must not allocate gigabytes.
        size = os.fstat(f.fileno()).st_size
        reader = StreamReader(f, emit_chunks=True, record_size_limit=size)
        records = reader.records
        done = False

        def take(recs: Any, offset: int) -> None:
            nonlocal counter
            for r in recs:
                if isinstance(r, Message):
                    stats.frames += 1
                    topic = topics.get(r.channel_id)
                    if topic is None:
                        raise ValueError(f"message on unknown channel {r.channel_id}")
                    if want_topic(topic):
                        heapq.heappush(heap, (r.log_time, counter, topic, r.data, offset))
                        counter += 1
                elif isinstance(r, Channel):
                    topics[r.id] = r.topic

        while not done:
            pos = f.tell()
            try:
                rec = next(records)
                if isinstance(rec, Chunk):
                    inner = breakup_chunk(rec, validate_crc=True)
                    mark = watermarks.get(pos, rec.message_start_time)
                    while heap and heap[0][0] < mark:
                        t, _, topic, data, off = heapq.heappop(heap)
                        yield t, topic, data, off
                    take(inner, pos)
                    stats.chunks += 1
                elif isinstance(rec, (Message, Channel, Schema)):
                    if isinstance(rec, Message):
                        while heap and heap[0][0] < rec.log_time:
                            t, _, topic, data, off = heapq.heappop(heap)
                            yield t, topic, data, off
                    take([rec], pos)
                elif isinstance(rec, Footer):
                    done = True
            except StopIteration:
                done = True
            except Exception as exc:  # truncated/corrupt record: the library has no one type
                end = path.stat().st_size
                why = (
                    "file ends without a footer (recorder killed?)"
                    if pos >= end
                    else f"{type(exc).__name__}: {exc}".replace("\n", " ").strip().rstrip(":")
                )
                msg = f"{path}: corrupt or truncated mcap at offset {pos}: {why}"
                if stats.first_error is None:
                    stats.first_error = msg
                stats.truncated = True
                stats.skipped_bytes += max(0, end - pos)
                if not salvage:
                    raise DamagedLogError(msg) from exc
                done = True
        while heap:
            t, _, topic, data, off = heapq.heappop(heap)
            yield t, topic, data, off


def _raw_from_json(data: bytes) -> bytes:
    if data.startswith(_RAW_PREFIX):
        end = data.find(b'"', len(_RAW_PREFIX))
        if end > 0:
            return bytes.fromhex(data[len(_RAW_PREFIX) : end].decode("ascii"))
    return bytes.fromhex(json.loads(data)["_raw"])


def _packet_msgid(raw: bytes) -> int:
    if raw[0] == MAVLINK2_MAGIC and len(raw) >= 10:
        return raw[7] | (raw[8] << 8) | (raw[9] << 16)
    if raw[0] == MAVLINK1_MAGIC and len(raw) >= 6:
        return raw[5]
    raise ValueError("not a MAVLink packet")


def _check_file(path: str | os.PathLike[str]) -> Path:
    p = Path(path)
    if not p.is_file():
        raise LogError(f"no such log file: {path}")
    return p


def iter_mcap_mavlink(
    path: str | os.PathLike[str],
    *,
    salvage: bool = False,
    msgids: Collection[int] | None = None,
) -> LogIterator[TlogRecord]:
    """Replay the raw MAVLink packets of a recording's ``/mavlink/*`` topics in log-time order.

    Without ``salvage`` a file without a valid summary (a killed recorder) raises
    :class:`LogError` at once; with it, every message of every complete chunk is yielded.
    """
    p = _check_file(path)
    stats = LogStats(path=str(p))
    wanted = frozenset(msgids) if msgids is not None else None

    def gen() -> Iterator[TlogRecord]:
        for t_ns, _topic, data, off in _mcap_messages(
            p, stats, salvage, lambda tp: tp.startswith(MAVLINK_TOPIC_PREFIX)
        ):
            try:
                raw = _raw_from_json(data)
                msgid = _packet_msgid(raw)
            except (ValueError, KeyError, UnicodeDecodeError) as exc:
                if not salvage:
                    raise DamagedLogError(
                        f"{p}: bad MAVLink message in chunk at offset {off}: {exc}"
                    ) from exc
                stats.skipped_bytes += len(data)
                continue
            if wanted is None or msgid in wanted:
                stats.records += 1
                yield TlogRecord(t_ns / 1e9, msgid, raw, off)

    return LogIterator(gen(), stats)


def iter_mcap_json(
    path: str | os.PathLike[str], topic_prefix: str = "", *, salvage: bool = False
) -> LogIterator[tuple[str, float, dict[str, Any]]]:
    """``(topic, t_unix_s, object)`` for every JSON message whose topic starts with the prefix,
    in log-time order (for reading back what the gateway published)."""
    p = _check_file(path)
    stats = LogStats(path=str(p))

    def gen() -> Iterator[tuple[str, float, dict[str, Any]]]:
        for t_ns, topic, data, off in _mcap_messages(
            p, stats, salvage, lambda tp: tp.startswith(topic_prefix)
        ):
            try:
                obj = json.loads(data)
            except ValueError as exc:
                if not salvage:
                    raise LogError(f"{p}: bad JSON on {topic} in chunk at offset {off}") from exc
                continue
            stats.records += 1
            yield topic, t_ns / 1e9, obj

    return LogIterator(gen(), stats)


def open_log(
    path: str | os.PathLike[str],
    salvage: bool = False,
    *,
    crc_extra: Mapping[int, int] | None = None,
    msgids: Collection[int] | None = None,
) -> LogIterator[TlogRecord]:
    """Raw MAVLink records from a ``.tlog`` or ``.mcap`` file, chosen by extension.

    ``crc_extra`` applies to tlogs only: MCAP chunks carry their own CRC.
    """
    p = _check_file(path)
    ext = p.suffix.lower()
    if ext == ".tlog":
        return iter_tlog(p, salvage=salvage, crc_extra=crc_extra, msgids=msgids)
    if ext == ".mcap":
        return iter_mcap_mavlink(p, salvage=salvage, msgids=msgids)
    raise LogError(f"unknown log type {ext or '(no extension)'!r} for {path}: "
                   "expected .tlog or .mcap")

