"""Time integrity of the pipeline: no queue or buffer is blocked or emptied by one sample out
of order, and every queue is bounded. (The validator's time base is tested in test_link.py.)"""

from __future__ import annotations

import random

import numpy as np
from test_reliability import _warm_pipeline

from vorcal_link import dialect, pipeline
from vorcal_link.pipeline import InsBuffer, Pipeline

MOD = dialect.load()


def _bins(p: Pipeline) -> int:
    return int(p.profile_tables()["20"]["count"].sum())


def test_a_far_future_vor_sample_does_not_block_the_ones_behind_it():
    s, msgs = _warm_pipeline(60.0)
    ref = Pipeline(s)
    ref.feed_many(msgs)
    first_vor = next(i for i, m in enumerate(msgs) if m.get_type() == "VORCAL_VOR_RADIAL")
    future = MOD.MAVLink_vorcal_vor_radial_message(msgs[first_vor].time_usec + 10**12, 10.0, b"KJE", 112300,
                                                   -70.0, 1)
    p = Pipeline(s)
    p.feed_many(msgs[:first_vor] + [future] + msgs[first_vor:])
    assert _bins(ref) > 0
    assert _bins(p) == _bins(ref)  # every genuine sample was binned
    assert len(p.vor_queue) == 1 and p.vor_queue[0][0] > 1e5  # the forged one waits at the tail


def test_late_ins_samples_are_inserted_in_order_and_change_nothing():
    """Shuffling the INS samples within 0.3 s leaves the INS buffer exactly as in order: late
    ones fill their place instead of being dropped (the old buffer dropped every sample older
    than its newest). The profile differs at most by the odd VOR sample placed while the INS
    was extrapolated rather than interpolated."""
    s, msgs = _warm_pipeline(60.0)
    ref = Pipeline(s)
    for m in msgs:
        ref.feed(m)
    rnd = random.Random(3)
    jittered = sorted(enumerate(msgs), key=lambda im: im[0] + (rnd.uniform(0, 15) if im[1].get_type() in
                                                                  ("ATTITUDE", "GLOBAL_POSITION_INT") else 0))
    p = Pipeline(s)
    for _, m in jittered:
        p.feed(m)
    assert list(p.ins.att_t) == list(ref.ins.att_t) and list(p.ins.pos_t) == list(ref.ins.pos_t)
    assert np.array_equal(np.array(p.ins.att), np.array(ref.ins.att))
    a, b = ref.profile_tables()["20"]["count"], p.profile_tables()["20"]["count"]
    assert a.sum() > 100 and abs(int(a.sum()) - int(b.sum())) <= 2


def test_one_old_sample_does_not_empty_the_ins_buffer():
    buf = InsBuffer()
    for k in range(100):
        buf.add_position(1000.0 + 0.1 * k, 0.1, 0.2, 300.0, 1.0, 2.0)
    buf.add_position(10.0, 0.1, 0.2, 300.0, 1.0, 2.0)  # far in the past: dropped, not inserted
    buf.add_position(1004.95, 0.1, 0.2, 300.0, 1.0, 2.0)  # late: inserted in its place
    assert len(buf.pos_t) == 101 and list(buf.pos_t) == sorted(buf.pos_t) and buf.pos_t[0] == 1000.0


def test_queues_are_bounded_under_a_flood():
    s, msgs = _warm_pipeline(12.0)
    p = Pipeline(s)
    p.feed_many(msgs)
    t0 = max(m.time_usec for m in msgs if m.get_type() == "VORCAL_VOR_RADIAL")
    flood = [MOD.MAVLink_vorcal_vor_radial_message(t0 + 10**9 + k, 10.0, b"KJE", 112300, -70.0, 1)
             for k in range(pipeline.MAX_VOR_QUEUE + 500)]
    flood += [MOD.MAVLink_vorcal_laser_range_message(t0 + 10**9 + k, 5000.0, 0.9, 1)
              for k in range(pipeline.MAX_PENDING + 500)]
    p.feed_many(flood)
    assert len(p.vor_queue) == pipeline.MAX_VOR_QUEUE
    assert len(p.pending) <= pipeline.MAX_PENDING
    assert list(p.vor_queue) == sorted(p.vor_queue)
