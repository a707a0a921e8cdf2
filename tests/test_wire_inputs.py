"""Inputs from the wire into the pipeline: laser shots by target, GNSS fixes."""

from __future__ import annotations

import pytest

from sim.endpoint import encode, sortie_streams
from vorcal_link import config, dialect
from vorcal_link.pipeline import Pipeline

SCENARIO = config.load(overrides={"orbit.circuits": 0.3})


@pytest.fixture(scope="module")
def mod():
    return dialect.load()


def _sortie_messages(mod, s, edit=None):
    """The simulated sortie as decoded messages; ``edit(msg)`` may change each one."""
    mav = mod.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for e in sortie_streams(s):
        for msg in encode(mav, e, s, 1.7e9):
            m = mod.MAVLink(None).decode(bytearray(msg.pack(mav)))
            out.append(edit(m) if edit else m)
    return out


def feed(p: Pipeline, msgs) -> Pipeline:
    for i in range(0, len(msgs), 200):  # in chunks, as the gateway does
        p.feed_many(msgs[i:i + 200])
    return p


def test_shots_on_a_target_the_scenario_lacks_or_mixed_targets_are_dropped(mod):
    msgs = _sortie_messages(mod, SCENARIO)
    shots = sorted({m.time_usec for m in msgs if m.get_type() == "VORCAL_LASER_RANGE"})
    assert len(shots) >= 6
    odd, mixed = shots[2], shots[4]
    for m in msgs:
        if m.get_type() in ("VORCAL_LASER_RANGE", "VORCAL_LOS_ANGLES") and m.time_usec == odd:
            m.target_id = 9
        if m.get_type() == "VORCAL_LOS_ANGLES" and m.time_usec == mixed:
            m.target_id = 1
    p = feed(Pipeline(SCENARIO), msgs)
    assert p.tracks["20"].filt.stats.updates == len(shots) - 2
    texts = {text: n for (_, text), n in p.notice_counts.items()}
    assert texts["laser shots on target 9 dropped: the scenario has no such target"] == 1
    assert texts["laser shots on target -1 dropped: range and angles of one instant name different targets"] == 1
