"""The vorcal dialect: generated module matches the XML, ids are private, messages round-trip."""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from vorcal_link import dialect
from vorcal_link.dialect import generate

MESSAGES = {
    "VORCAL_LASER_RANGE": 53000,
    "VORCAL_LOS_ANGLES": 53001,
    "VORCAL_VOR_RADIAL": 53002,
    "VORCAL_FILTER_STATUS": 53010,
    "VORCAL_PROFILE_POINT": 53011,
}
ID_RANGE = range(53000, 53100)

# Values exactly representable in float32, so equality after the wire is exact.
SAMPLES = {
    "VORCAL_LASER_RANGE": dict(time_usec=2**40 + 7, range_m=10234.5, strength=0.75, flags=3, target_id=2),
    "VORCAL_LOS_ANGLES": dict(
        time_usec=123456789, azimuth_rad=-1.25, elevation_rad=-0.0625, flags=1, target_id=1
    ),
    "VORCAL_VOR_RADIAL": dict(
        time_usec=5_000_000,
        radial_deg=271.5,
        ident=b"OSL",
        frequency_khz=112300,
        signal_dbm=-72.25,
        flags=5,
    ),
    "VORCAL_FILTER_STATUS": dict(
        time_usec=9_999_999_999,
        filter_states=20,
        sigma_cal_deg=0.03125,
        sigma_north_m=4.5,
        sigma_east_m=3.75,
        nees=19.5,
        gated=17,
        updates=4_000_000_000,
        flags=2,
    ),
    "VORCAL_PROFILE_POINT": dict(
        time_usec=77,
        filter_states=12,
        bearing_deg=182.5,
        error_deg=-0.375,
        sigma_deg=0.125,
        bin_index=36,
        count=65535,
        validity=2,
    ),
}


def _xml_messages(path: Path) -> dict[str, int]:
    root = ET.parse(path).getroot()
    return {m.get("name"): int(m.get("id")) for m in root.iter("message")}


@pytest.fixture(scope="module")
def mod():
    return dialect.load()


def test_generated_module_is_fresh():
    committed = (Path(dialect.__file__).parent / "vorcal.py").read_text(encoding="utf-8")
    assert generate.render() == committed, "run python -m vorcal_link.dialect.generate"


def test_xml_declares_the_expected_messages():
    assert dialect.XML_PATH.is_file()
    assert _xml_messages(dialect.XML_PATH) == MESSAGES
    assert all(i in ID_RANGE for i in MESSAGES.values())
    assert all(i > 255 for i in MESSAGES.values())  # MAVLink 2 only


def test_no_shipped_dialect_uses_our_ids():
    shipped = sorted(generate.shipped_dialect_dir().glob("*.xml"))
    assert any(p.name == "common.xml" for p in shipped)
    clashes = []
    for path in shipped:
        for name, msg_id in _xml_messages(path).items():
            if msg_id in ID_RANGE or name in MESSAGES:
                clashes.append(f"{path.name}: {name} ({msg_id})")
    assert clashes == []


def test_every_field_is_documented_and_units_match_names():
    root = ET.parse(dialect.XML_PATH).getroot()
    suffix_units = {"_m": "m", "_deg": "deg", "_rad": "rad", "_dbm": "dBm", "_khz": "kHz"}
    for msg in root.iter("message"):
        assert (msg.findtext("description") or "").strip()
        for f in msg.iter("field"):
            name = f.get("name")
            assert (f.text or "").strip(), f"{msg.get('name')}.{name} has no description"
            if name == "time_usec":
                assert f.get("units") == "us"
            for suffix, unit in suffix_units.items():
                if name.endswith(suffix):
                    assert f.get("units") == unit, f"{msg.get('name')}.{name}"


def test_load_registers_with_pymavlink(mod):
    import pymavlink.dialects.v20 as v20

    assert dialect.load() is mod  # idempotent
    assert sys.modules[dialect.MODULE_NAME] is mod
    assert v20.vorcal is mod
    assert mod.DIALECT == dialect.DIALECT_NAME == "vorcal"
    assert mod.WIRE_PROTOCOL_VERSION == "2.0"
    from pymavlink import mavutil

    mavutil.set_dialect("vorcal")
    assert mavutil.mavlink is mod
    for name, msg_id in MESSAGES.items():
        assert mod.mavlink_map[msg_id].msgname == name


@pytest.mark.parametrize("name", sorted(MESSAGES))
def test_round_trip_exact(mod, name):
    cls = mod.mavlink_map[MESSAGES[name]]
    values = SAMPLES[name]
    assert set(values) == set(cls.fieldnames)
    sender = mod.MAVLink(None, srcSystem=7, srcComponent=191)
    frame = bytes(cls(**values).pack(sender))
    assert frame[0] == 0xFD  # MAVLink 2 framing, never 0xFE
    msg = mod.MAVLink(None).decode(bytearray(frame))
    assert msg.get_type() == name
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (7, 191)
    for field, value in values.items():
        got = getattr(msg, field)
        expected = value.decode("ascii") if isinstance(value, bytes) else value
        assert got == expected, field


@pytest.mark.parametrize("name", ["VORCAL_LASER_RANGE", "VORCAL_LOS_ANGLES"])
def test_target_id_is_a_compatible_extension(mod, name):
    """target_id sits after <extensions/>: the CRC_EXTRA is what the fields before it give (so a
    sender built before it still checks), and such a sender's shorter frame means target 0."""
    from pymavlink.generator.mavcrc import x25crc

    cls = mod.mavlink_map[MESSAGES[name]]
    assert cls.fieldnames[-1] == "target_id"
    root = ET.parse(dialect.XML_PATH).getroot()
    msg = next(m for m in root.iter("message") if m.get("name") == name)
    base = []
    for el in msg:
        if el.tag == "extensions":
            break
        if el.tag == "field":
            base.append((el.get("type"), el.get("name")))
    size = {"uint64_t": 8, "float": 4, "uint8_t": 1}
    base.sort(key=lambda f: -size[f[0]])  # wire order (a stable sort)
    crc = x25crc(f"{name} ".encode())
    for ftype, fname in base:
        crc.accumulate_str(f"{ftype} {fname} ")
    assert cls.crc_extra == (crc.crc & 0xFF) ^ (crc.crc >> 8)
    # an old sender: the payload without the extension byte, framed and CRC'd by hand
    values = {k: v for k, v in SAMPLES[name].items() if k != "target_id"}
    full = cls(**values, target_id=0).pack(mod.MAVLink(None, srcSystem=1, srcComponent=1))
    n = sum(size[t] for t, _ in base)
    assert n == cls.unpacker.size - 1
    payload = bytes(full[10:10 + full[1]])[:n]
    header = bytes([0xFD, n]) + bytes(full[2:10])
    c = x25crc(header[1:] + payload)
    c.accumulate(bytes([cls.crc_extra]))
    frame = header + payload + bytes([c.crc & 0xFF, c.crc >> 8])
    got = mod.MAVLink(None).decode(bytearray(frame))
    assert got.get_type() == name and got.target_id == 0 and got.time_usec == values["time_usec"]


def test_four_char_ident_survives(mod):
    sender = mod.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = mod.MAVLink_vorcal_vor_radial_message(1, 0.0, b"ABCD", 108000, -90.0, 1).pack(sender)
    assert mod.MAVLink(None).decode(bytearray(frame)).ident == "ABCD"


def test_mavlink1_cannot_carry_our_messages(mod):
    """Ids above 255 do not fit a MAVLink 1 header; pymavlink fails to pack rather than truncate."""
    sender = mod.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = mod.MAVLink_vorcal_laser_range_message(**SAMPLES["VORCAL_LASER_RANGE"])
    with pytest.raises(Exception, match="255"):
        msg.pack(sender, force_mavlink1=True)


def test_fast_decoder_gives_the_same_messages_as_pymavlink():
    """The log replay's fast path against pymavlink's own decode, field by field."""
    import math
    import random

    from vorcal_link import dialect as d
    from vorcal_link.decode import LightMessage, make_decoder

    mod = d.load()
    mav = mod.MAVLink(None, srcSystem=7, srcComponent=3)
    rnd = random.Random(4)
    msgs = [
        mav.attitude_encode(rnd.randrange(2**32), rnd.uniform(-1, 1), 0.0, rnd.uniform(-3, 3), 0.0, 0.0, 0.0),
        mav.global_position_int_encode(123456, 600000000, 110000000, 1200000, 0, -11320, 0, 0, 9000),
        mav.altitude_encode(2**40 + 5, 1200.5, 1200.5, 0.0, 1000.0, 1000.0, -1.0),
        mav.vorcal_laser_range_encode(10**9, 10049.5, 0.9, 129),
        mav.vorcal_vor_radial_encode(10**9, 123.25, b"KJE", 112300, -70.0, 129),
        mav.sim_state_encode(*([0.5] * 21), 600000001, 110000002),
    ]
    ids = {m.get_msgId() for m in msgs}
    fast = make_decoder(mod, ids)
    light = 0
    for m in msgs:
        raw = bytes(m.pack(mav))
        a, b = fast(raw), mod.MAVLink(None).decode(bytearray(raw))
        light += isinstance(a, LightMessage)
        assert a.get_type() == b.get_type() and a.get_msgId() == b.get_msgId()
        assert a.get_srcSystem() == 7 and a.get_srcComponent() == 3
        for f in b.get_fieldnames():
            va, vb = getattr(a, f), getattr(b, f)
            assert type(va) is type(vb), (m.get_type(), f)
            assert va == vb or (isinstance(va, float) and math.isnan(va) and math.isnan(vb)), (m.get_type(), f)
        assert a.get_header().__dict__ == b.get_header().__dict__, m.get_type()
        assert (a.get_seq(), a.get_crc(), a.get_signed(), a.get_link_id()) == \
               (b.get_seq(), b.get_crc(), b.get_signed(), b.get_link_id())
        assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf()) == raw
        assert bytes(a.get_payload()) == bytes(b.get_payload())
        assert a.get_fieldnames() == b.get_fieldnames() and a.fieldtypes == b.fieldtypes
        assert a.to_dict() == b.to_dict() and str(a) == str(b), m.get_type()
        assert a.unpacker is type(b).unpacker  # validate's length check reads it off the class
    assert light == len(msgs) - 1  # all but the radial (its ident is a char[])
