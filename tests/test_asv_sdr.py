"""The asv-soft SDR payload as a VOR source: our subset against the published dialect, the
wrapped form, UNIX time on the aircraft clock, and the payload through real MAVLink paths."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import struct
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from tcp_sortie import fly_into, free_tcp_port

from vorcal_link import asv_sdr, config, dialect, link
from vorcal_link.dialect import generate
from vorcal_link.gateway import Gateway
from vorcal_link.pipeline import Pipeline

PUBLISHED = Path(__file__).parent / "data" / "asv_sdr" / "asv_sdr.xml"
SUBSET = Path(dialect.__file__).parent / "asv_sdr_subset.xml"
# asv-soft's own generated C# (src/Asv.Mavlink/Protocol/Messages/asv_sdr.cs at the commit named in
# tests/data/asv_sdr/README.md) declares AsvSdrRecordDataVorPacket.CrcExtra = 250: a third source.
CRC_EXTRA_IN_ASV_CSHARP = 250


@pytest.fixture(scope="module")
def published(tmp_path_factory):
    """pymavlink's mavgen run on the published asv_sdr.xml (beside pymavlink's common.xml)."""
    from pymavlink.generator import mavgen

    work = tmp_path_factory.mktemp("asv")
    for name in generate.INCLUDED_XML:
        shutil.copyfile(generate.shipped_dialect_dir() / name, work / name)
    shutil.copyfile(PUBLISHED, work / "asv_sdr.xml")
    opts = mavgen.Opts(str(work / "asv_sdr_published.py"), wire_protocol="2.0", language="Python3", validate=True)
    with contextlib.redirect_stdout(io.StringIO()):
        assert mavgen.mavgen(opts, [str(work / "asv_sdr.xml")])
    sys.path.insert(0, str(work))
    try:
        import asv_sdr_published
    finally:
        sys.path.remove(str(work))
    return asv_sdr_published


@pytest.fixture(scope="module")
def ours():
    return dialect.load()


def test_record_layout_and_crc_extra_equal_the_published_definition(published, ours):
    a = published.MAVLink_asv_sdr_record_data_vor_message
    b = ours.MAVLink_asv_sdr_record_data_vor_message
    assert a.id == b.id == 13137
    assert a.fieldnames == b.fieldnames and a.ordered_fieldnames == b.ordered_fieldnames
    assert a.fieldtypes == b.fieldtypes and a.array_lengths == b.array_lengths
    assert a.unpacker.format == b.unpacker.format and a.unpacker.size == b.unpacker.size == 150
    assert a.crc_extra == b.crc_extra == CRC_EXTRA_IN_ASV_CSHARP
    assert published.MAV_TYPE_ASV_SDR_PAYLOAD == ours.MAV_TYPE_ASV_SDR_PAYLOAD == asv_sdr.MAV_TYPE_ASV_SDR_PAYLOAD
    for mode in ("IDLE", "LLZ", "GP", "VOR"):
        name = f"ASV_SDR_CUSTOM_MODE_{mode}"
        assert getattr(published, name) == getattr(ours, name)
    assert ours.ASV_SDR_CUSTOM_MODE_VOR == asv_sdr.CUSTOM_MODE_VOR == b.id


def _x25(data: bytes, crc: int = 0xFFFF) -> int:
    """MAVLink's CRC-16/MCRF4XX, byte by byte (independent of pymavlink's implementation)."""
    for byte in data:
        tmp = byte ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


_SIZES = {"double": 8, "uint64_t": 8, "int64_t": 8, "float": 4, "uint32_t": 4, "int32_t": 4,
          "uint16_t": 2, "int16_t": 2, "uint8_t": 1, "int8_t": 1, "char": 1}


def _crc_extra_from_xml(path: Path, name: str) -> int:
    """CRC_EXTRA by the MAVLink rule, straight from an XML: the message name, then each field's
    base type and name in wire order (stable sort by type size, largest first), each followed
    by a space, plus the array length byte for arrays; fields after <extensions/> do not count."""
    msg = next(m for m in ET.parse(path).getroot().iter("message") if m.get("name") == name)
    fields = []
    for el in msg:
        if el.tag == "extensions":
            break
        if el.tag == "field":
            ftype = el.get("type")
            base, n = (ftype.split("[")[0], int(ftype.split("[")[1][:-1])) if "[" in ftype else (ftype, 0)
            fields.append((base, el.get("name"), n))
    fields.sort(key=lambda f: -_SIZES[f[0]])  # sorted() is stable
    crc = _x25(f"{name} ".encode())
    for base, fname, n in fields:
        crc = _x25(f"{base} {fname} ".encode(), crc)
        if n:
            crc = _x25(bytes([n]), crc)
    return (crc & 0xFF) ^ (crc >> 8)


def test_crc_extra_by_hand_from_both_xml_files():
    assert _crc_extra_from_xml(PUBLISHED, asv_sdr.RECORD_VOR) == CRC_EXTRA_IN_ASV_CSHARP
    assert _crc_extra_from_xml(SUBSET, asv_sdr.RECORD_VOR) == CRC_EXTRA_IN_ASV_CSHARP


def _record(mod, **over):
    values = dict(
        data_index=7, record_guid=list(range(16)), time_unix_usec=1_700_000_000_123_456, gnss_fix_type=3,
        gnss_lat=600_123_456, gnss_lon=110_654_321, gnss_alt=1_200_500, gnss_eph=120, gnss_epv=180, gnss_vel=6000,
        gnss_satellites_visible=14, gnss_alt_ellipsoid=1_240_000, gnss_h_acc=2500, gnss_v_acc=4000,
        gnss_vel_acc=300, lat=600_123_400, lon=110_654_300, alt=1_200_000, relative_alt=1_000_000, vx=-1132,
        vy=4, vz=-2, hdg=27_012, roll=0.125, pitch=-0.0625, yaw=1.5, total_freq=112_300_000, carrier_offset=-12,
        azimuth=271.5, power=-70.25, field_strength=120.5, am_30=30.0, freq_30=1, am_9960=29.5, freq_9960=-3,
        deviation=16.0, code_id_am_1020=10.0, code_id_freq_1020=2, code_id=b"OSL", measure_time=200)
    values.update(over)
    return mod.MAVLink_asv_sdr_record_data_vor_message(**values), values


def test_a_record_packed_by_the_published_definition_decodes_with_ours(published, ours):
    msg, values = _record(published)
    frame = bytes(msg.pack(published.MAVLink(None, srcSystem=3, srcComponent=25)))
    got = ours.MAVLink(None).decode(bytearray(frame))
    assert got.get_type() == asv_sdr.RECORD_VOR
    for k, v in values.items():
        expect = v.decode() if isinstance(v, bytes) else v
        assert getattr(got, k) == expect, k
    # and the payload bytes are the little-endian struct of the fields in wire order
    fields = msg.ordered_fieldnames
    flat = []
    for f in fields:
        v = values[f]
        flat.extend(v if isinstance(v, list) else [v])
    raw = struct.pack("<" + msg.unpacker.format.lstrip("<"), *flat)
    assert frame[10:10 + frame[1]] == raw.rstrip(b"\0")


def _decode_all(mod, frames: list[bytes]) -> tuple[list, link.RejectCounter]:
    """Frames through MavlinkReceiver._handle, as a live link would hand them over."""
    class Conn:  # the receiver only needs .mav for unwrapping and post_message for live links
        mav = mod.MAVLink(None)

        @staticmethod
        def post_message(_m):
            pass

    rx = link.MavlinkReceiver(Conn(), check_fields=True)
    out: list = []
    parser = mod.MAVLink(None)
    for f in frames:
        for m in parser.parse_buffer(f) or []:
            rx._handle(0.0, m, out)
    return [m for _, m in out], rx.rejects


def test_wrapped_records_are_unwrapped_and_checked(ours):
    pmav = ours.MAVLink(None, srcSystem=1, srcComponent=25)
    rec, values = _record(ours)
    inner = bytes(rec.pack(pmav))
    wrapped = bytes(asv_sdr.wrap(inner, pmav).pack(pmav))
    assert wrapped[7] == 248 and len(wrapped) < len(inner) + 20  # V2_EXTENSION, truncated padding
    damaged = bytearray(inner)
    damaged[30] ^= 0xFF
    other = bytes(pmav.v2_extension_encode(0, 0, 0, 1234, [1] * 249).pack(pmav))
    bad_wrap = bytes(asv_sdr.wrap(bytes(damaged), pmav).pack(pmav))
    later = bytes(_record(ours, time_unix_usec=values["time_unix_usec"] + 200_000)[0].pack(pmav))
    # the same record plain after its wrapped copy is one record twice: a duplicate
    msgs, rejects = _decode_all(ours, [wrapped, inner, bad_wrap, other, later])
    types = [m.get_type() for m in msgs]
    assert types == [asv_sdr.RECORD_VOR, "V2_EXTENSION", asv_sdr.RECORD_VOR]
    assert msgs[0].azimuth == values["azimuth"] and msgs[0].get_srcComponent() == 25
    assert rejects.as_dict() == {"bad_crc_or_frame": 1, "duplicate": 1}


def test_records_out_of_range_are_refused(ours):
    mav = ours.MAVLink(None, srcSystem=1, srcComponent=25)
    frames = [bytes(_record(ours, azimuth=a, time_unix_usec=1_700_000_000_000_000 + i)[0].pack(mav))
              for i, a in enumerate((float("nan"), 361.0, 12.0))]
    frames.append(bytes(_record(ours, gnss_lat=950_000_000, time_unix_usec=1_800_000_000_000_000)[0].pack(mav)))
    msgs, rejects = _decode_all(ours, frames)
    assert [m.azimuth for m in msgs] == [12.0]
    assert rejects.as_dict() == {"non_finite": 1, "out_of_range": 2}


def test_unix_stamped_record_lands_on_the_aircraft_clock(ours):
    """SYSTEM_TIME (UNIX us, boot ms) maps the record's UNIX stamp to time since boot; records
    before the first SYSTEM_TIME wait for it; a payload's own SYSTEM_TIME does not count."""
    mav = ours.MAVLink(None, srcSystem=1, srcComponent=1)
    pmav = ours.MAVLink(None, srcSystem=1, srcComponent=25)

    def frame(m, sender):
        return ours.MAVLink(None).decode(bytearray(m.pack(sender)))

    p = Pipeline(config.load())
    unix0, boot0 = 1_700_000_000.0, 1200.0
    hb = ours.MAVLink_heartbeat_message(251, 8, 1, 13137, 4, 3)
    p.feed(frame(hb, pmav))
    p.feed(frame(_record(ours, time_unix_usec=int((unix0 + 0.4) * 1e6))[0], pmav))
    assert not p.vor_queue and len(p.unplaced) == 1
    p.feed(frame(ours.MAVLink_system_time_message(int((unix0 + 99) * 1e6), 5), pmav))  # the payload's own
    assert p.unix_offset_us is None
    p.feed(frame(ours.MAVLink_system_time_message(int(unix0 * 1e6), int(boot0 * 1e3)), mav))
    p.feed(frame(_record(ours, time_unix_usec=int((unix0 + 2.2) * 1e6), azimuth=360.0)[0], pmav))
    assert [t for t, _ in p.vor_queue] == [1200.4, 1202.2]  # exactly: integer microseconds
    assert [r for _, r in p.vor_queue] == [271.5, 0.0]
    assert p.payload_mode == {(1, 25): "VOR"}
    assert p.vor_sources == {"asv-sdr payload": 2}


def _vorcal(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vorcal_link.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


SORTIE = ["--set", "orbit.circuits=1.15"]


@pytest.fixture(scope="module")
def plain_reference(tmp_path_factory):
    """The same sortie with our own VOR receiver, processed offline."""
    d = tmp_path_factory.mktemp("plain")
    r = _vorcal("sim", "--out", str(d / "s.tlog"), "--rate", "max", "--duration", "900", *SORTIE)
    assert r.returncode == 0, r.stderr
    r = _vorcal("process", str(d / "s.tlog"), "--json", "--out", str(d / "rep"), *SORTIE)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_payload_wrapped_over_tcp_live_then_tlog_and_mcap_processed(tmp_path, plain_reference):
    """sim --vor-source asv-sdr --asv-wrapped -> TCP (lossless, so the radials are the reference's)
    -> live gateway recording tlog + MCAP -> vorcal process of both: the profile is the one our
    own receiver's sortie gives."""
    port = free_tcp_port()
    gw = Gateway(config.load(overrides={"orbit.circuits": 1.15}), f"tcpin:127.0.0.1:{port}",
                 record=tmp_path / "s.mcap", tlog=tmp_path / "s.tlog")
    snap = fly_into(gw, port, "--duration", "900", "--vor-source", "asv-sdr", "--asv-wrapped", *SORTIE,
                    timeout=240)
    p = gw.pipeline
    records = snap.link.counts[asv_sdr.RECORD_VOR]
    assert records > 3000 and p.vor_sources == {"asv-sdr payload": records}  # each one placed
    assert p.payload_mode == {(1, 25): "VOR"} and "V2_EXTENSION" not in snap.link.counts
    assert snap.link.rejects == {} and snap.link.packets_lost == 0
    for name in ("s.tlog", "s.mcap"):
        r = _vorcal("process", str(tmp_path / name), "--json", "--out", str(tmp_path / f"rep-{name}"), *SORTIE)
        assert r.returncode == 0, r.stderr
        doc = json.loads(r.stdout)
        assert doc["rejects"] == {}
        assert any("asv-soft SDR payload 1/25 in VOR mode" in n["text"] for n in doc["notices"])
        for f in ("20", "12", "10"):
            a, b = doc["filters"][f], plain_reference["filters"][f]
            assert a["bins_filled"] == b["bins_filled"] == 36
            # The same radials at the same instants. The streams still differ (the payload's
            # heartbeat), so the log reader's chunks end elsewhere, and a laser shot processed at
            # a chunk's end sees the INS extrapolated (EXTRAPOLATE_S) instead of interpolated:
            # the profiles agree to a small fraction of their sigma, not bit for bit.
            for key in ("profile", "profile_smoothed"):
                pa, pb = a[key], b[key]
                for ea, eb, sb, ca, cb in zip(pa["error_deg"], pb["error_deg"], pb["sigma_deg"], pa["count"],
                                              pb["count"], strict=True):
                    assert abs(ea - eb) <= 0.02 * sb and abs(ca - cb) <= 2, (f, key)
