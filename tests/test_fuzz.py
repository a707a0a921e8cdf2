"""Hypothesis drives hostile bytes through decode -> validation -> pipeline: nothing may raise,
no parser error may be hidden, and no filter state (x, P) or profile sum may become non-finite.

Bounded for CI (a few hundred examples, derandomised so a run is reproducible); the mutators
and the harness are those of ``bench/fuzz.py``, which runs the heavy version.
"""

from __future__ import annotations

import importlib.util
import math
import struct
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

_spec = importlib.util.spec_from_file_location("vorcal_bench_fuzz", Path(__file__).parents[1] / "bench" / "fuzz.py")
fuzz = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = fuzz
_spec.loader.exec_module(fuzz)

MOD = fuzz.MOD
SETTINGS = settings(derandomize=True, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.fixture(scope="module")
def warm():
    return fuzz.warm_start()


def _check(res) -> None:
    assert not res.failures, "\n".join(res.failures)


mutation = st.tuples(
    st.sampled_from(fuzz.OPS),
    st.integers(0, 1 << 16),
    st.integers(0, 1 << 16),
    st.integers(0, 1 << 16),
    st.one_of(st.sampled_from(fuzz.SPECIAL_FLOATS), st.floats(width=32)),
)


@SETTINGS
@given(noise=st.lists(st.binary(min_size=0, max_size=300), min_size=1, max_size=12),
       where=st.lists(st.integers(0, 10_000), min_size=1, max_size=12), datagrams=st.booleans())
def test_random_bytes_between_real_packets(warm, noise, where, datagrams):
    frames = list(warm.window)
    for chunk, k in zip(noise, where, strict=False):
        frames.insert(k % (len(frames) + 1), chunk)
    p, v = warm.fresh()
    res = fuzz.run_case(p, frames, datagrams, v)
    _check(res)
    assert res.accepted > 0  # the genuine packets still get through


@settings(SETTINGS, max_examples=150)
@given(muts=st.lists(mutation, min_size=1, max_size=10), datagrams=st.booleans())
def test_structure_aware_mutations_of_a_sortie(warm, muts, datagrams):
    frames = list(warm.window)
    for m in muts:
        frames = fuzz.mutate(frames, *m)
    p, v = warm.fresh()
    _check(fuzz.run_case(p, frames, datagrams, v))


finite32 = st.floats(width=32, allow_nan=True, allow_infinity=True)


@settings(SETTINGS, max_examples=100)
@given(kind=st.sampled_from(["laser", "los", "vor", "attitude", "altitude"]),
       a=finite32, b=finite32, dt_ms=st.integers(-5_000, 5_000))
def test_any_field_value_is_validated_or_survived(warm, kind, a, b, dt_ms):
    """A measurement with arbitrary float fields and a valid CRC, at a time near the window's."""
    mav = MOD.MAVLink(None, srcSystem=1, srcComponent=1)
    t_ms = 1_200_000 + 9_000 + dt_ms  # inside the window (boot offset + warm-up + a bit)
    us = t_ms * 1000
    msg = {
        "laser": lambda: MOD.MAVLink_vorcal_laser_range_message(us, a, 0.9, 1),
        "los": lambda: MOD.MAVLink_vorcal_los_angles_message(us, a, b, 1),
        "vor": lambda: MOD.MAVLink_vorcal_vor_radial_message(us, a, b"KJE", 112300, b, 1),
        "attitude": lambda: MOD.MAVLink_attitude_message(t_ms, a, b, a, 0.0, 0.0, b),
        "altitude": lambda: MOD.MAVLink_altitude_message(us, a, a, b, 0.0, 0.0, 0.0),
    }[kind]()
    frame = bytes(msg.pack(mav))
    frames = list(warm.window)
    frames.insert(len(frames) // 2, frame)
    p, v = warm.fresh()
    res = fuzz.run_case(p, frames, True, v)
    _check(res)
    checked = {"laser": (a,), "los": (a, b), "vor": (a, b), "attitude": (a, b), "altitude": (a,)}[kind]
    on_wire = struct.unpack(f"<{len(checked)}f", struct.pack(f"<{len(checked)}f", *checked))
    if not all(map(math.isfinite, on_wire)):
        assert res.rejects.get("non_finite", 0) == 1


@settings(SETTINGS, max_examples=50)
@given(muts=st.lists(mutation, min_size=1, max_size=8))
def test_signed_link_lets_nothing_unsigned_through(warm, muts):
    key = fuzz.FUZZ_KEY
    frames = fuzz.sign_frames(warm.window, key, time.time())
    for m in muts:
        frames = fuzz.mutate(frames, *m)
    # and an unsigned copy of a genuine packet, and one signed with another key
    frames.insert(5, warm.window[5])
    frames.insert(9, fuzz.sign_frames(warm.window[9:10], bytes(32), time.time())[0])
    p, v = warm.fresh()
    res = fuzz.run_case(p, frames, True, v, key=key)
    _check(res)
    assert res.rejects.get("unsigned", 0) >= 1 and res.rejects.get("bad_signature", 0) >= 1


def test_a_far_future_timestamp_cannot_hang_the_pipeline(warm):
    """One packet 24 days ahead (a corrupt or forged time field with a valid CRC) is refused
    as time_jump; the stream goes on from the genuine packets."""
    frames = list(warm.window)
    dec = MOD.MAVLink(None)
    k = next(i for i, f in enumerate(frames) if dec.decode(bytearray(f)).get_type() == "ATTITUDE")
    frames[k] = fuzz.set_field(frames[k], 0, 2**31 - 1)  # time_boot_ms
    p, v = warm.fresh()
    res = fuzz.run_case(p, frames, True, v)
    _check(res)
    assert res.rejects == {"time_jump": 1}
    assert res.events["filter_status"] >= 3


def test_heavy_driver_smoke():
    """bench/fuzz.py itself runs (a small number of cases, plain, streamed and signed)."""
    r = fuzz.heavy(2500, seed=2, mutate_fraction=0.2, log=lambda *_: None, sortie_s=40.0)
    assert r["cases"] == 2500 and r["sorties"] >= 3 and r["signed_sorties"] >= 1
    assert not r["failures"], r["failures"][:3]
    assert r["accepted"] > 10_000 and sum(r["rejects"].values()) > 100
