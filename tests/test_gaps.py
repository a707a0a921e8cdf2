"""Gaps in the data are crossed honestly: losing data never improves a calibration.

Reference: the same sortie, the same filter, without the gap. After a gap, with or without INS
data inside it, the filter's sigma_cal is never below the uninterrupted filter's at the same
instant; a gap without INS makes it re-acquire (fix anew, confirm) before bins are recorded.
The Monte-Carlo test checks the re-acquired filter against the truth of a mechanised INS.
"""

import copy

import numpy as np
import pytest

from sim.endpoint import BOOT_OFFSET_S, encode, sortie_streams
from sim.montecarlo import interval_transitions, nees, nees_bounds
from sim.sortie import simulate
from vorcal_link import dialect
from vorcal_link.config import Scenario
from vorcal_link.estimator import CONFIRMED, ErrorStateFilter
from vorcal_link.filters import DESIGNS, filter_series
from vorcal_link.pipeline import Pipeline

S = Scenario().replace(**{"orbit.circuits": 1.3})
GAP_FROM = 200.0
INS_TYPES = {"GLOBAL_POSITION_INT", "ATTITUDE", "ALTITUDE", "SIM_STATE"}


@pytest.fixture(scope="module")
def messages():
    mav = dialect.load().MAVLink(None)
    out = []
    for e in sortie_streams(S):
        out += [(e.t, m) for m in encode(mav, e, S, 0.0)]
    return out


def run(messages, gap_s: float = 0.0, with_ins: bool = False, kept: set[str] | None = None):
    """sigma_cal of the 20- and 10-state filters after each shot: {filter: {t: sigma}}, the
    events and the pipeline. Messages in [GAP_FROM, GAP_FROM + gap_s) are lost: all of them,
    with_ins all but the INS, or all but the ``kept`` types."""
    kept = kept if kept is not None else INS_TYPES if with_ins else set()
    p = Pipeline(S, [DESIGNS["20"], DESIGNS["10"]])
    sigma: dict[str, dict[float, float]] = {"20": {}, "10": {}}
    events = []
    batch = []
    for t, m in messages:
        if GAP_FROM <= t < GAP_FROM + gap_s and m.get_type() not in kept:
            continue
        batch.append(m)
        if len(batch) >= 200:
            events += p.feed_many(batch)
            batch = []
    events += p.feed_many(batch)
    for ev in events:
        if ev["type"] == "filter_status":
            sigma[ev["filter"]][round(ev["t"] - BOOT_OFFSET_S, 3)] = ev["sigma_cal_deg"]
        if "t" in ev:
            ev["t"] -= BOOT_OFFSET_S  # sortie time, as GAP_FROM
    return sigma, events, p


@pytest.fixture(scope="module")
def baseline(messages):
    return run(messages)


@pytest.mark.parametrize("gap_s, with_ins", [(25.0, False), (95.0, False), (436.0, False), (200.0, True)])
def test_sigma_after_a_gap_is_never_below_the_uninterrupted_filter(messages, baseline, gap_s, with_ins):
    sigma, events, p = run(messages, gap_s, with_ins)
    base = baseline[0]
    for name in ("20", "10"):
        after = {t: v for t, v in sigma[name].items() if t >= GAP_FROM + gap_s}
        assert len(after) >= 2, (name, sorted(sigma[name]))
        for t, v in after.items():
            assert v >= base[name][t] * (1 - 1e-9), (name, t, v, base[name][t])
    notices = [e["text"] for e in events if e["type"] == "notice"]
    if with_ins:  # the INS carried the filters across: an outage, bridged, no re-acquisition
        assert any("outage" in n for n in notices)
        assert not any("no INS data" in n for n in notices)
        assert p.tracks["20"].filt.confirmed[0]
    else:
        assert sum("no INS data" in n for n in notices) == 1, notices
        # bins recorded only once the new fix is confirmed
        points = [e for e in events if e["type"] == "profile_point" and e["filter"] == "20"
                  and e["t"] >= GAP_FROM + gap_s]
        first_ok = next(i for i, e in enumerate(points) if e["validity"] == "ok")
        assert first_ok > 0 and not any(e["binned"] for e in points[:first_ok])
        assert all(e["validity"] == "reacquiring" for e in points[:first_ok])


def test_a_gap_cannot_make_sigma_collapse(messages, baseline):
    """The failure this guards against: across a long gap one constant-A step "learnt" the
    heading from a made-up specific force, and sigma_cal fell far below the uninterrupted
    sortie's within two shots. Here it is re-acquired: the first sigma after the gap is at least
    the first fix's (heading sigma 3.6 mrad alone is 0.2 deg)."""
    sigma, _, _ = run(messages, 436.0)
    after = sorted(t for t in sigma["20"] if t >= GAP_FROM + 436.0)
    assert sigma["20"][after[0]] > 0.2
    assert sigma["20"][after[0]] > 1.3 * baseline[0]["20"][after[0]]


@pytest.mark.parametrize("name", ["20", "10"])
def test_reacquired_filter_is_consistent_monte_carlo(name):
    """200 runs of the mechanised INS, one circuit; shots 6 to 9 are lost with the INS data
    (a 120 s gap), the filter re-acquires, then fixes anew. After the new fix is confirmed,
    the run-average position NEES stays inside its two-sided 99 % band at every shot, and
    every run re-confirmed without divergence. (The full-state NEES falls below its band for a
    few shots after the re-opening: velocity and tilt go back to their P0, conservative by
    design, and the position fix does not tell them.)"""
    s = Scenario().replace(**{"orbit.circuits": 1.0, "sim.seed": 21})
    runs = 200
    data = simulate(s, runs, np.random.default_rng(21), truth="nonlinear")
    fs = filter_series(s, data.traj, DESIGNS[name])
    Phi, Qd = interval_transitions(fs.Phi, fs.Qd, data.epochs)
    f = ErrorStateFilter(s, DESIGNS[name], runs=runs)
    lost = range(6, 10)
    lo, hi = nees_bounds(runs, 2)
    checked = 0
    for m, k in enumerate(data.epochs):
        f.propagate_with(Phi[m], Qd[m])
        if m in lost:
            continue
        if m == lost.stop:
            f.reacquire()
        f.update(data.z[:, m], data.lat[:, k], data.lon[:, k], data.alt[:, k])
        if m >= lost.stop + 1:
            assert (f.fix == CONFIRMED).mean() >= 0.98
            e = data.x_true[:, k, :2] - f.x[:, :2]
            v = nees(e, f.P[:, :2, :2])
            assert v.max() < 27.6  # no run far outside its covariance (1e-6 for chi2(2))
            assert lo <= v.mean() <= hi, (m, v.mean(), lo, hi)
            checked += 1
    assert checked >= 6


def test_the_smoother_does_not_smooth_across_a_reacquisition(messages):
    """Offline, the RTS pass stops at the re-acquisition: the record just before the gap keeps
    its filtered estimate (zero smoother gain), while records further back are still smoothed
    by the shots before the gap; and the smoothed profile is produced."""
    p = Pipeline(S, [DESIGNS["20"]], keep_history=True)
    for i in range(0, len(messages), 200):
        p.feed_many([m for t, m in messages[i:i + 200] if not GAP_FROM <= t < GAP_FROM + 95.0])
    h = p.tracks["20"].history
    assert len(h.breaks) == 1
    b = next(iter(h.breaks))
    t, xs, _ = h.smooth()
    x, _ = h.states(0, len(h))  # the filtered estimates (rebuilt between anchors)
    np.testing.assert_allclose(xs[b - 1], x[b - 1], rtol=1e-12, atol=1e-12)
    assert np.abs(xs[: b - 40, :2] - x[: b - 40, :2]).max() > 1.0  # smoothed before that
    assert np.isfinite(p.smoothed_profiles()["20"]["error_deg"]).sum() >= 10


# ----------------------------------------------------------------------- validity of bins


def test_outage_points_are_bridged_and_left_out_of_the_fit(messages):
    """Laser shots lost for 140 s, the INS and the VOR receiver running: the points in between
    are `bridged`, so are their bins; the report fits and judges only the ok bins and says how
    many it left out."""
    from vorcal_link import process

    _, events, p = run(messages, 140.0, kept=INS_TYPES | {"VORCAL_VOR_RADIAL"})
    pts = [e for e in events if e["type"] == "profile_point" and e["filter"] == "20"]
    assert {e["validity"] for e in pts} == {"reacquiring", "ok", "bridged"}
    bridged = [e for e in pts if e["validity"] == "bridged"]
    # an outage is declared after 2.5 shot intervals without a shot, and ends with the next shot
    assert min(e["t"] for e in bridged) > GAP_FROM + 2.5 * 30 - 30
    assert max(e["t"] for e in bridged) < GAP_FROM + 140.0 + 30
    tab = p.profile_tables()["20"]
    flagged = tab["validity"] == "bridged"
    assert flagged.sum() >= 3 and (tab["validity"][~flagged] == "ok").all()
    doc = process.summarise(p, smoothed=False)
    f = doc["filters"]["20"]
    assert f["left_out_filtered"] == {"reacquiring": 0, "inconsistent": 0, "bridged": int(flagged.sum())}
    md = process.markdown(doc)
    assert f"{int(flagged.sum())} bins left out of the harmonic fit and the tolerance verdict" in md
    # every report states the model it ran: the JSON, the Markdown and each filter status
    assert doc["filter_model"] == "full" and doc["reduced_treatment"] == "consider"
    assert "Filter model: `full`" in md and "`consider`" in md
    assert {e["model"] for e in events if e["type"] == "filter_status"} == {"full"}
    # the fit is the fit of the ok bins alone
    from vorcal_link import calibration

    ok = np.isfinite(tab["error_deg"]) & ~flagged
    want = calibration.harmonic_fit(tab["bearing_deg"][ok], tab["error_deg"][ok])
    assert f["fit_filtered"]["alignment_deg"] == pytest.approx(want.alignment_deg)


def test_a_filter_that_believes_its_sensors_too_much_is_flagged_inconsistent(messages):
    """The same sortie to a gateway that takes the range-finder for ten times better than it is:
    the windowed NIS leaves its bounds and the points and bins are `inconsistent`, while the
    honest filter's never are (a test that cannot pass by flagging everything)."""
    s = S.replace(**{"sensors.range_sigma_m": 0.5})
    p = Pipeline(s, [DESIGNS["20"]])
    events = [e for i in range(0, len(messages), 200) for e in p.feed_many([m for _, m in messages[i:i + 200]])]
    pts = [e["validity"] for e in events if e["type"] == "profile_point"]
    assert pts.count("inconsistent") > len(pts) / 3
    assert (p.profile_tables()["20"]["validity"] == "inconsistent").sum() >= 5
    honest = Pipeline(S, list(DESIGNS.values()))
    events = [e for i in range(0, len(messages), 200) for e in honest.feed_many([m for _, m in messages[i:i + 200]])]
    assert "inconsistent" not in {e["validity"] for e in events if e["type"] == "profile_point"}


def _faulty(messages, kind: str, field: str, change):
    """A copy of the sortie with ``field`` of every ``kind`` message changed."""
    out = []
    for t, m in messages:
        if m.get_type() == kind:
            m = copy.copy(m)
            setattr(m, field, change(getattr(m, field)))
        out.append((t, m))
    return out


@pytest.mark.parametrize("kind, field, change", [
    ("VORCAL_LASER_RANGE", "range_m", lambda r: r + 100.0),  # a 1 % range-finder error
    ("VORCAL_LOS_ANGLES", "azimuth_rad", lambda a: 1.01 * a),  # a 1 % resolver scale error
], ids=["range_bias", "resolver_scale"])
def test_a_sensor_fault_is_flagged_inconsistent_by_every_filter(messages, kind, field, change):
    """Real faults in the data, the shipped filters: the joint NIS of the window leaves its
    bounds and bins are flagged (the same sortie without the fault flags none, above)."""
    p = Pipeline(S, list(DESIGNS.values()))
    msgs = _faulty(messages, kind, field, change)
    for i in range(0, len(msgs), 200):
        p.feed_many([m for _, m in msgs[i:i + 200]])
    for name, tab in p.profile_tables().items():
        assert (tab["validity"] == "inconsistent").sum() >= 3, name
