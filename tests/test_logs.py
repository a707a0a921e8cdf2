"""tlog and MCAP writing and reading, checked against the formats' own readers.

Every file here is real and is read back by pymavlink (``mavlink_connection`` and the
``mavlogdump.py`` script) or by the ``mcap`` library, so a disagreement between our framing and
theirs shows up as a failure. The crash tests kill a real recording process.
"""

from __future__ import annotations

import json
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"  # before mavutil is first imported

import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavcommon
from pymavlink.generator.mavcrc import x25crc_slow
from senders import signed_sender

from vorcal_link.logs import (
    LogError,
    McapRecorder,
    TlogWriter,
    crc_extra_map,
    iter_mcap_json,
    iter_mcap_mavlink,
    iter_tlog,
    mavlink_crc,
    open_log,
)

T0 = 1_700_000_000.0


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def _common_messages(n: int, seed: int = 1) -> list[tuple[float, Any]]:
    """A mixed stream: MAVLink 2, a few MAVLink 1, a few signed, arrays, strings, NaN."""
    rng = random.Random(seed)
    mav = mavcommon.MAVLink(None, srcSystem=1, srcComponent=1)
    signed = signed_sender(mavcommon, 2)
    out: list[tuple[float, Any]] = []
    for i in range(n):
        t = T0 + i * 0.01 + 1.3e-6
        k = i % 10
        if k == 0:
            m = mavcommon.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
            m.pack(mav, force_mavlink1=(i % 30 == 0))
        elif k == 1:
            m = mavcommon.MAVLink_global_position_int_message(
                i, 515_000_000 + i, -1_000_000 - i, 1_200_000, 1_100_000, 5500, -20, 3, 9000
            )
            m.pack(mav)
        elif k == 2:
            m = mavcommon.MAVLink_statustext_message(6, f"circuit {i}".encode(), 0, 0)
            m.pack(mav)
        elif k == 3:
            m = mavcommon.MAVLink_gps_rtcm_data_message(0, 5, [i % 256, 1, 2, 3, 4] + [0] * 175)
            m.pack(mav)
        elif k == 4:
            m = mavcommon.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
            m.pack(signed)
        else:
            roll = float("nan") if i == 5 else rng.uniform(-1, 1)
            m = mavcommon.MAVLink_attitude_message(i, roll, rng.uniform(-1, 1), 0.5, 0, 0, 0)
            m.pack(mav)
        out.append((t, m))
    return out


def _write_tlog(path: Path, msgs: list[tuple[float, Any]]) -> None:
    with TlogWriter(path) as w:
        for t, m in msgs:
            w.write(m.get_msgbuf(), t)


def _write_mcap(path: Path, msgs: list[tuple[float, Any]], every: int = 0) -> None:
    with McapRecorder(path) as r:
        for i, (t, m) in enumerate(msgs):
            r.write_mavlink(m, t)
            if every and i % every == every - 1:
                r.flush()


def _same(a: Any, b: Any) -> bool:
    """Equality that treats NaN as equal to NaN and tuples as lists."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def _decode(raw: bytes) -> Any:
    return mavcommon.MAVLink(None).decode(bytearray(raw))


def _fields(m: Any) -> dict[str, Any]:
    d = m.to_dict()
    d.pop("mavpackettype")
    return d


def _tlog_t(t: float) -> float:
    """What a tlog keeps of a timestamp: microseconds with the link-id bits cleared."""
    return (int(round(t * 1e6)) & ~3) / 1e6


def _mavlogdump() -> str:
    found = shutil.which("mavlogdump.py") or str(Path(sys.executable).parent / "mavlogdump.py")
    assert Path(found).exists(), "mavlogdump.py is installed with pymavlink"
    return found


# ---------------------------------------------------------------------------------------------
# CRC
# ---------------------------------------------------------------------------------------------


def test_crc_matches_pymavlink() -> None:
    rng = random.Random(7)
    for _ in range(300):
        data = rng.randbytes(rng.randint(0, 300))
        extra = rng.randint(0, 255)
        ref = x25crc_slow(data)
        ref.accumulate(bytes([extra]))
        assert mavlink_crc(data, extra) == ref.crc


# ---------------------------------------------------------------------------------------------
# tlog
# ---------------------------------------------------------------------------------------------


def test_tlog_read_back_by_pymavlink(tmp_path: Path) -> None:
    msgs = _common_messages(400)
    path = tmp_path / "a.tlog"
    _write_tlog(path, msgs)

    ours = list(iter_tlog(path, crc_extra=crc_extra_map(mavcommon)))
    assert len(ours) == len(msgs)
    for (t, m), rec in zip(msgs, ours, strict=True):
        assert rec.raw == bytes(m.get_msgbuf())
        assert rec.msgid == m.get_msgId()
        assert rec.t_unix_s == pytest.approx(_tlog_t(t), abs=1e-9)

    conn = mavutil.mavlink_connection(str(path), dialect="common")
    theirs = []
    while (m := conn.recv_match()) is not None:
        theirs.append(m)
    conn.close()
    assert len(theirs) == len(msgs)
    for (t, m), got in zip(msgs, theirs, strict=True):
        assert got.get_type() == m.get_type()
        assert _same(_fields(got), _fields(_decode(m.get_msgbuf())))
        assert got._timestamp == pytest.approx(t, abs=5e-6)
        assert got._link == 0  # low two timestamp bits are zero
        assert got.get_srcSystem() == m.get_srcSystem()


def test_tlog_read_back_by_mavlogdump(tmp_path: Path) -> None:
    msgs = _common_messages(200)
    path = tmp_path / "b.tlog"
    _write_tlog(path, msgs)
    out = subprocess.run(
        [sys.executable, _mavlogdump(), "--format", "json", "--dialect", "common", str(path)],
        capture_output=True, text=True, check=True, timeout=60,
        env={**os.environ, "MAVLINK20": "1"},
    ).stdout
    dumped = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    ours = list(iter_tlog(path))
    assert len(dumped) == len(ours) == len(msgs)
    for rec, d in zip(ours, dumped, strict=True):
        m = _decode(rec.raw)
        assert d["meta"]["type"] == m.get_type()
        assert d["meta"]["timestamp"] == pytest.approx(rec.t_unix_s, abs=1e-6)
        assert _same(d["data"], json.loads(json.dumps(_fields(m))))


def test_tlog_timestamps_have_link_bits_clear(tmp_path: Path) -> None:
    path = tmp_path / "c.tlog"
    _write_tlog(path, _common_messages(50))
    for rec in iter_tlog(path):
        usec = int.from_bytes(path.read_bytes()[rec.offset : rec.offset + 8], "big")
        assert usec & 3 == 0


def test_tlog_writer_rejects_what_is_not_a_packet(tmp_path: Path) -> None:
    with TlogWriter(tmp_path / "d.tlog") as w:
        good = bytes(_common_messages(2)[1][1].get_msgbuf())
        with pytest.raises(ValueError):
            w.write(good[:-1], T0)
        with pytest.raises(ValueError):
            w.write(b"\x00" + good[1:], T0)
        w.write(good, T0)
    assert len(list(iter_tlog(tmp_path / "d.tlog"))) == 1


def test_tlog_msgid_filter_and_decode_only_what_is_needed(tmp_path: Path) -> None:
    msgs = _common_messages(300)
    path = tmp_path / "e.tlog"
    _write_tlog(path, msgs)
    want = {mavcommon.MAVLINK_MSG_ID_ATTITUDE, mavcommon.MAVLINK_MSG_ID_GLOBAL_POSITION_INT}
    it = iter_tlog(path, msgids=want, crc_extra=crc_extra_map(mavcommon, want))
    got = [_decode(r.raw) for r in it]
    expect = [m for _, m in msgs if m.get_msgId() in want]
    assert [g.get_type() for g in got] == [m.get_type() for m in expect]
    assert it.stats.frames == len(msgs) and it.stats.records == len(expect)


def _record_ends(path: Path) -> list[int]:
    return [r.offset + 8 + len(r.raw) for r in iter_tlog(path)]


def test_tlog_truncated(tmp_path: Path) -> None:
    full = tmp_path / "full.tlog"
    _write_tlog(full, _common_messages(120))
    data = full.read_bytes()
    ends = _record_ends(full)
    rng = random.Random(3)
    cuts = sorted({*rng.sample(range(1, len(data)), 40), ends[10] + 3, ends[10] + 9, ends[50]})
    for cut in cuts:
        p = tmp_path / "cut.tlog"
        p.write_bytes(data[:cut])
        complete = sum(1 for e in ends if e <= cut)
        if cut in ends:
            assert len(list(iter_tlog(p))) == complete
        else:
            start = max([0, *[e for e in ends if e <= cut]])
            with pytest.raises(LogError, match=f"at offset {start}:"):
                list(iter_tlog(p))
        it = iter_tlog(p, salvage=True)
        assert len(list(it)) == complete, cut
        assert it.stats.skipped_bytes == cut - max([0, *[e for e in ends if e <= cut]])


def test_tlog_corrupt_middle_error_and_salvage(tmp_path: Path) -> None:
    full = tmp_path / "full.tlog"
    msgs = _common_messages(200)
    _write_tlog(full, msgs)
    data = bytearray(full.read_bytes())
    ends = _record_ends(full)
    starts = [0, *ends[:-1]]
    crc = crc_extra_map(mavcommon)

    # Zero a region: the first damaged record is named, with the bad byte.
    lo, hi = starts[40] + 5, starts[47] + 20
    bad = bytearray(data)
    bad[lo:hi] = bytes(hi - lo)
    p = tmp_path / "zeroed.tlog"
    p.write_bytes(bad)
    with pytest.raises(LogError) as ei:
        list(iter_tlog(p, crc_extra=crc))
    assert f"offset {starts[40]}:" in str(ei.value) and "\n" not in str(ei.value)
    untouched = [i for i, (s, e) in enumerate(zip(starts, ends, strict=True)) if e <= lo or s >= hi]
    it = iter_tlog(p, salvage=True, crc_extra=crc)
    got = list(it)
    assert [r.offset for r in got] == [starts[i] for i in untouched]
    assert it.stats.resyncs >= 1 and it.stats.skipped_bytes > 0

    # Garbage inserted between records is skipped exactly, even without CRCs.
    junk = random.Random(5).randbytes(333)
    ins = bytes(data[: starts[100]]) + junk + bytes(data[starts[100] :])
    p.write_bytes(ins)
    with pytest.raises(LogError, match=f"corrupt tlog record at offset {starts[100]}: bad magic"):
        list(iter_tlog(p))
    it = iter_tlog(p, salvage=True)
    assert [r.raw for r in it] == [bytes(m.get_msgbuf()) for _, m in msgs]
    assert it.stats.skipped_bytes == len(junk)

    # A flipped payload byte passes framing; only the CRC check catches it.
    flip = bytearray(data)
    flip[starts[60] + 8 + 12] ^= 0x55
    p.write_bytes(flip)
    assert len(list(iter_tlog(p))) == len(msgs)
    with pytest.raises(LogError, match=f"offset {starts[60]}: CRC mismatch"):
        list(iter_tlog(p, crc_extra=crc))
    it = iter_tlog(p, salvage=True, crc_extra=crc)
    assert len(list(it)) == len(msgs) - 1 and it.stats.crc_errors == 1


# ---------------------------------------------------------------------------------------------
# MCAP
# ---------------------------------------------------------------------------------------------


def _json_type_ok(value: Any, schema: dict[str, Any]) -> bool:
    types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
    for ty in types:
        if ty == "null" and value is None:
            return True
        if ty == "integer" and isinstance(value, int):
            return True
        if ty == "number" and isinstance(value, (int, float)):
            return True
        if ty == "string" and isinstance(value, str):
            return True
        if ty == "object" and isinstance(value, dict):
            return all(_json_type_ok(value[k], s) for k, s in schema["properties"].items())
        if ty == "array" and isinstance(value, list):
            return len(value) <= schema.get("maxItems", len(value)) and all(
                _json_type_ok(v, schema["items"]) for v in value
            )
    return False


def _strict_json(data: bytes) -> Any:
    def no_nan(s: str) -> None:
        raise AssertionError(f"non-JSON constant {s}")

    return json.loads(data, parse_constant=no_nan)


def test_mcap_read_back_by_mcap_library(tmp_path: Path) -> None:
    msgs = _common_messages(300)
    path = tmp_path / "a.mcap"
    _write_mcap(path, msgs, every=100)

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        types = sorted({m.get_type() for _, m in msgs})
        topics = {c.topic: c for c in summary.channels.values()}
        assert sorted(topics) == [f"/mavlink/{t}" for t in types]
        for ch in topics.values():
            assert ch.message_encoding == "json"
            assert summary.schemas[ch.schema_id].encoding == "jsonschema"
        assert summary.chunk_indexes and all(
            ci.compression == "zstd" for ci in summary.chunk_indexes
        )
        assert len(summary.chunk_indexes) >= 3  # flush() closed a chunk every 100 messages
        stats = summary.statistics
        assert stats.message_count == len(msgs)
        for ch in topics.values():
            name = ch.topic.removeprefix("/mavlink/")
            want = sum(1 for _, m in msgs if m.get_type() == name)
            assert stats.channel_message_counts[ch.id] == want
        assert stats.message_start_time == round(msgs[0][0] * 1e9)

        got = list(make_reader(f).iter_messages(log_time_order=True))
    assert len(got) == len(msgs)
    for (t, m), (schema, channel, message) in zip(msgs, got, strict=True):
        assert channel.topic == f"/mavlink/{m.get_type()}"
        obj = _strict_json(message.data)
        sch = json.loads(schema.data)
        assert _json_type_ok(obj, sch)
        assert set(obj) == set(sch["properties"])
        assert bytes.fromhex(obj["_raw"]) == bytes(m.get_msgbuf())
        assert obj["timestamp"]["sec"] * 1_000_000_000 + obj["timestamp"]["nsec"] == round(t * 1e9)
        assert message.log_time == round(t * 1e9)
        assert obj["_sysid"] == m.get_srcSystem()
        assert _same(
            {k: obj[k] for k in _fields(m)},
            {k: (None if isinstance(v, float) and math.isnan(v) else v)
             for k, v in json.loads(json.dumps(_fields(_decode(m.get_msgbuf())))).items()},
        )


def test_mcap_replays_the_same_byte_stream_as_the_tlog(tmp_path: Path) -> None:
    msgs = _common_messages(250)
    _write_tlog(tmp_path / "x.tlog", msgs)
    _write_mcap(tmp_path / "x.mcap", msgs)
    a = list(open_log(tmp_path / "x.tlog"))
    b = list(open_log(tmp_path / "x.mcap"))
    assert b"".join(r.raw for r in a) == b"".join(r.raw for r in b)
    assert [r.msgid for r in a] == [r.msgid for r in b]
    assert all(abs(x.t_unix_s - y.t_unix_s) < 5e-6 for x, y in zip(a, b, strict=True))


def test_mcap_log_time_order_across_chunks(tmp_path: Path) -> None:
    # Chunks whose time ranges overlap still come back merged in log-time order.
    msgs = _common_messages(60)
    shuffled = msgs[::2] + msgs[1::2]
    path = tmp_path / "o.mcap"
    _write_mcap(path, shuffled, every=30)
    got = [r.t_unix_s for r in iter_mcap_mavlink(path)]
    assert got == sorted(got) and len(got) == len(msgs)


def test_mcap_json_channels(tmp_path: Path) -> None:
    path = tmp_path / "g.mcap"
    schema = {"type": "object", "properties": {"sigma_m": {"type": ["number", "null"]},
                                               "states": {"type": "integer"}}}
    with McapRecorder(path) as r:
        for i in range(20):
            for n in (20, 12):
                r.write_json(f"/vorcal/filter/{n}/status",
                             {"sigma_m": float("nan") if i == 3 else 1.0 / (i + 1), "states": n},
                             T0 + i, "vorcal.FilterStatus", schema)
        r.write_mavlink(_common_messages(2)[1][1], T0 + 0.5)
        with pytest.raises(ValueError, match="another schema"):
            r.write_json("/vorcal/filter/20/status", {}, T0, "other", {"type": "object"})
    got = list(iter_mcap_json(path, "/vorcal/filter/"))
    assert len(got) == 40
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)
    topic, t, obj = got[7]
    assert topic == "/vorcal/filter/12/status" and t == T0 + 3
    assert obj["sigma_m"] is None and obj["timestamp"] == {"sec": int(T0) + 3, "nsec": 0}
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    names = {s.name for s in summary.schemas.values()}
    assert "vorcal.FilterStatus" in names
    sch = next(json.loads(s.data) for s in summary.schemas.values()
               if s.name == "vorcal.FilterStatus")
    assert "timestamp" in sch["properties"]
    assert len(list(iter_mcap_mavlink(path))) == 1


def _complete_chunk_messages(path: Path, cut: int) -> int:
    """/mavlink messages in the chunks that lie wholly before ``cut``, per the mcap library."""
    n = 0
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    for ci, chunk in zip(sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset),
                         chunks, strict=True):
        if ci.chunk_start_offset + ci.chunk_length <= cut:
            n += sum(1 for r in breakup_chunk(chunk) if isinstance(r, Message))
    return n


def test_mcap_truncated_and_corrupt(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    msgs = _common_messages(400)
    _write_mcap(full, msgs, every=50)
    data = full.read_bytes()
    with open(full, "rb") as f:
        summary = make_reader(f).get_summary()
    chunk_ends = sorted(ci.chunk_start_offset + ci.chunk_length for ci in summary.chunk_indexes)
    rng = random.Random(11)
    cuts = sorted({*rng.sample(range(200, len(data) - 1), 12), chunk_ends[2], chunk_ends[2] + 1,
                   chunk_ends[-1] + 20})
    p = tmp_path / "cut.mcap"
    for cut in cuts:
        p.write_bytes(data[:cut])
        with pytest.raises(LogError) as ei:
            list(iter_mcap_mavlink(p))
        assert "offset" in str(ei.value) and "\n" not in str(ei.value)
        # The indexed reader of the library itself cannot read it either.
        with open(p, "rb") as f, pytest.raises(Exception):  # noqa: B017
            list(make_reader(f).iter_messages())
        it = iter_mcap_mavlink(p, salvage=True)
        got = list(it)
        assert len(got) == _complete_chunk_messages(full, cut), cut
        assert it.stats.truncated
        assert [r.raw for r in got] == [bytes(m.get_msgbuf()) for _, m in msgs[: len(got)]]

    # A damaged chunk in the middle of an otherwise complete file.
    bad = bytearray(data)
    with open(full, "rb") as f:
        ci = sorted(make_reader(f).get_summary().chunk_indexes,
                    key=lambda c: c.chunk_start_offset)[3]
    bad[ci.chunk_start_offset + 80] ^= 0xFF
    p.write_bytes(bad)
    with pytest.raises(LogError, match=f"at offset {ci.chunk_start_offset}:"):
        list(iter_mcap_mavlink(p))
    assert len(list(iter_mcap_mavlink(p, salvage=True))) == 150


def test_open_log_errors(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="no such log file: .*nope.tlog"):
        open_log(tmp_path / "nope.tlog")
    (tmp_path / "x.bin").write_bytes(b"")
    with pytest.raises(LogError, match="unknown log type '.bin'"):
        open_log(tmp_path / "x.bin")
    (tmp_path / "x.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(LogError, match="not an MCAP file"):
        list(open_log(tmp_path / "x.mcap"))
    (tmp_path / "empty.tlog").write_bytes(b"")
    assert list(open_log(tmp_path / "empty.tlog")) == []


# ---------------------------------------------------------------------------------------------
# The project's own dialect
# ---------------------------------------------------------------------------------------------


def test_vorcal_dialect_messages(tmp_path: Path) -> None:
    dialect = pytest.importorskip("vorcal_link.dialect")
    mod = dialect.load()
    mav = mod.MAVLink(None, srcSystem=7, srcComponent=158)
    msgs = []
    for i in range(30):
        m = mod.MAVLink_vorcal_laser_range_message(i * 1000, 10_000.0 + i, 0.8, 1)
        m.pack(mav)
        msgs.append((T0 + i * 0.2, m))
        m = mod.MAVLink_vorcal_vor_radial_message(i * 1000, 90.0 + i, b"OTR", 112300, -70.0, 0)
        m.pack(mav)
        msgs.append((T0 + i * 0.2 + 0.1, m))
    _write_tlog(tmp_path / "v.tlog", msgs)
    _write_mcap(tmp_path / "v.mcap", msgs)

    ids = {mod.MAVLINK_MSG_ID_VORCAL_LASER_RANGE, mod.MAVLINK_MSG_ID_VORCAL_VOR_RADIAL}
    ours = list(iter_tlog(tmp_path / "v.tlog", crc_extra=crc_extra_map(mod, ids)))
    assert {r.msgid for r in ours} == ids and all(r.msgid > 255 for r in ours)
    conn = mavutil.mavlink_connection(str(tmp_path / "v.tlog"), dialect=dialect.DIALECT_NAME)
    theirs = []
    while (m := conn.recv_match()) is not None:
        theirs.append(m)
    conn.close()
    assert [m.get_type() for m in theirs] == [m.get_type() for _, m in msgs]
    assert theirs[1].ident == "OTR" and theirs[0].range_m == pytest.approx(10_000.0)

    with open(tmp_path / "v.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic for c in summary.channels.values()}
    assert topics == {"/mavlink/VORCAL_LASER_RANGE", "/mavlink/VORCAL_VOR_RADIAL"}
    sch = next(json.loads(s.data) for s in summary.schemas.values()
               if s.name == "mavlink.VORCAL_VOR_RADIAL")
    assert sch["properties"]["ident"] == {"type": "string"}
    assert sch["properties"]["radial_deg"]["description"] == "deg"
    assert [r.raw for r in iter_mcap_mavlink(tmp_path / "v.mcap")] == [r.raw for r in ours]


# ---------------------------------------------------------------------------------------------
# A real recorder process, killed
# ---------------------------------------------------------------------------------------------

RECORDER = textwrap.dedent(
    """
    import os, sys, time
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as m
    from vorcal_link.logs import McapRecorder, TlogWriter

    mav = m.MAVLink(None, 1, 1)
    i = 0
    try:
        with TlogWriter(sys.argv[1]) as tw, McapRecorder(sys.argv[2]) as mr:
            print("ready", flush=True)
            while True:
                t = time.time()
                msg = m.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
                msg.pack(mav)
                tw.write(msg.get_msgbuf(), t)
                mr.write_mavlink(msg, t)
                i += 1
                time.sleep(0.002)
    except KeyboardInterrupt:
        pass
    """
)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Two recorders run side by side for 2.5 s; one gets SIGKILL, the other SIGINT."""
    d = tmp_path_factory.mktemp("rec")
    procs = {}
    for name in ("kill", "int"):
        procs[name] = subprocess.Popen(
            [sys.executable, "-c", RECORDER, str(d / f"{name}.tlog"), str(d / f"{name}.mcap")],
            stdout=subprocess.PIPE, text=True,
        )
    for p in procs.values():
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
    time.sleep(2.5)
    t_kill = time.time()
    procs["kill"].send_signal(signal.SIGKILL)
    procs["int"].send_signal(signal.SIGINT)
    rcs = {name: p.wait(timeout=20) for name, p in procs.items()}
    return {"dir": d, "t_kill": t_kill, "rcs": rcs}


def test_sigkill_loses_at_most_a_second(recorded: dict[str, Any]) -> None:
    d, t_kill = recorded["dir"], recorded["t_kill"]
    assert recorded["rcs"]["kill"] == -signal.SIGKILL

    it = iter_tlog(d / "kill.tlog", salvage=True)
    tl = list(it)
    assert len(tl) > 200
    assert tl[-1].t_unix_s > t_kill - 1.0
    assert it.stats.skipped_bytes < 100  # at most one partial record at the end

    with pytest.raises(LogError, match="offset"):
        list(iter_mcap_mavlink(d / "kill.mcap"))
    mc = list(iter_mcap_mavlink(d / "kill.mcap", salvage=True))
    assert mc[-1].t_unix_s > t_kill - 1.0
    # Both hold the same stream; either may have flushed a little more than the other.
    n = min(len(mc), len(tl))
    assert n > 200 and [r.raw for r in mc[:n]] == [r.raw for r in tl[:n]]


def test_sigint_closes_cleanly(recorded: dict[str, Any]) -> None:
    d = recorded["dir"]
    assert recorded["rcs"]["int"] == 0
    tl = list(iter_tlog(d / "int.tlog"))
    with open(d / "int.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        n = summary.statistics.message_count
        assert len(list(make_reader(f).iter_messages())) == n
    assert abs(n - len(tl)) <= 1  # the interrupt may fall between the two writes
    assert len(list(iter_mcap_mavlink(d / "int.mcap"))) == n


def test_timer_flushes_without_further_writes(tmp_path: Path) -> None:
    msgs = _common_messages(20)
    with TlogWriter(tmp_path / "f.tlog") as tw, McapRecorder(tmp_path / "f.mcap") as mr:
        for t, m in msgs:
            tw.write(m.get_msgbuf(), t)
            mr.write_mavlink(m, t)
        time.sleep(0.8)  # > flush interval; nothing else is written
        assert len(list(iter_tlog(tmp_path / "f.tlog"))) == len(msgs)
        assert len(list(iter_mcap_mavlink(tmp_path / "f.mcap", salvage=True))) == len(msgs)


def test_mcap_finished_when_main_thread_ends_without_close(tmp_path: Path) -> None:
    script = textwrap.dedent(
        """
        import os, sys
        os.environ["MAVLINK20"] = "1"
        from pymavlink.dialects.v20 import common as m
        from vorcal_link.logs import McapRecorder
        r = McapRecorder(sys.argv[1])
        mav = m.MAVLink(None, 1, 1)
        for i in range(10):
            msg = m.MAVLink_attitude_message(i, 0, 0, 0, 0, 0, 0)
            msg.pack(mav)
            r.write_mavlink(msg, 1.7e9 + i)
        raise SystemExit(3)
        """
    )
    path = tmp_path / "forgot.mcap"
    assert subprocess.run([sys.executable, "-c", script, str(path)], timeout=30).returncode == 3
    with open(path, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == 10
