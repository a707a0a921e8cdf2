"""Inputs from the wire into the pipeline: laser shots by target, GNSS fixes."""

from __future__ import annotations

import math

import pytest
from tcp_sortie import fly_into, free_tcp_port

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


def test_one_batch_longer_than_the_ins_window_loses_nothing(mod):
    """A 166 s sortie handed over in one batch (a gateway far behind its sender, or a caller of
    feed_many with a whole log) is processed as in chunks: the INS buffer keeps 120 s, so the
    pipeline must not wait for the end of the batch to use what it holds."""
    import numpy as np

    msgs = _sortie_messages(mod, SCENARIO)
    chunked, whole = feed(Pipeline(SCENARIO), msgs), Pipeline(SCENARIO)
    whole.feed_many(msgs)
    assert whole.shots_by_target == chunked.shots_by_target and sum(whole.shots_by_target.values()) >= 6
    assert not any(text.startswith("time jumped") for (_, text) in whole.notice_counts)
    np.testing.assert_array_equal(whole.tracks["20"].filt.P, chunked.tracks["20"].filt.P)
    np.testing.assert_array_equal(whole.tracks["20"].profile.count, chunked.tracks["20"].profile.count)


# ------------------------------------------------------------------------------------ GNSS


def _with_gnss(mod, s, seed=3, jam=None):
    """The sortie plus a 1 Hz GPS_RAW_INT made here from the simulator's truth (SIM_STATE):
    truth + 2.5 m white noise, through sim.gnss's spoofer and jammer (``faults`` of ``s``)."""
    import numpy as np

    from sim import gnss as simgnss

    rng = np.random.default_rng(seed)
    mav = mod.MAVLink(None, srcSystem=1, srcComponent=1)
    out, t0 = [], None
    for m in _sortie_messages(mod, s):
        out.append(m)
        if m.get_type() == "GLOBAL_POSITION_INT":
            t_boot = m.time_boot_ms / 1e3
            t0 = t_boot if t0 is None else t0
            last_pos = m
        if m.get_type() == "SIM_STATE" and round((last_pos.time_boot_ms / 1e3 - t0) * 10) % 10 == 0:
            t = last_pos.time_boot_ms / 1e3 - t0
            lat, lon = np.radians(m.lat_int * 1e-7), np.radians(m.lon_int * 1e-7)
            n, e = rng.normal(0.0, 2.5, 2)
            lat += n / 6.36e6
            lon += e / (6.39e6 * np.cos(lat))
            la, lo, al, _, _, fix = simgnss.reported_fixes(s, np.array([t]), np.array([lat]), np.array([lon]),
                                                            np.array([m.alt]), None)
            msg = simgnss.gps_raw_int(mav, s, last_pos.time_boot_ms * 1000, la[0], lo[0], al[0], None, None,
                                      int(fix[0]))
            out.append(mod.MAVLink(None).decode(bytearray(msg.pack(mav))))
    return out


SPOOF = config.load(overrides={"orbit.circuits": 1.2, "faults.gnss_spoof_m": 200.0,
                               "faults.gnss_spoof_start_s": 300.0, "faults.gnss_spoof_ramp_s": 300.0})


def test_spoof_detected_within_three_shots_of_exceeding_three_sigma(mod):

    from sim import gnss as simgnss

    p = Pipeline(SPOOF)
    events = []
    msgs = _with_gnss(mod, SPOOF)
    for i in range(0, len(msgs), 200):
        events += p.feed_many(msgs[i:i + 200])
    info = p.integrity.info
    assert info.state == "excluded" and info.detected_t is not None
    assert info.fixes > 600
    # when did the pull first exceed 3 sigma (east, the pull's direction) of the laser-INS solution?
    t0 = p.t_first
    status = [(e["t"], e["sigma_east_m"]) for e in events if e["type"] == "filter_status" and e["filter"] == "20"]
    over = [t for t, sig in status if simgnss.spoof_offset(SPOOF, t - t0)[1] > 3 * sig]
    assert over, "the pull never exceeded 3 sigma"
    shots = SPOOF.sensors.measurement_interval_s
    delay = info.detected_t - over[0]
    assert delay <= 3 * shots, f"detected {delay:.0f} s after the pull exceeded 3 sigma"
    assert info.detection_delay_s == info.detected_t - (t0 + 300.0)
    texts = [e["text"] for e in events if e["type"] == "notice"]
    assert any("GNSS excluded from every filter" in t and "after the simulated spoof started" in t for t in texts)
    # said where the user looks: the dashboard panel, the live status line's source, the report
    from types import SimpleNamespace

    from tui.widgets import aiding_text
    from vorcal_link.process import gnss_lines

    summary = p.gnss_summary()
    assert summary["state"] == "excluded" and summary["source"] == "GPS_RAW_INT 1/1"
    panel = aiding_text(SimpleNamespace(laser_target=p.target_name(p.current_target), vor_source="vorcal receiver",
                                        gnss=summary)).plain
    assert "laser on VOR station" in panel and "GNSS standalone EXCLUDED: spoof detected" in panel
    assert f"detected {info.detection_delay_s:.0f} s after the simulated spoof began" in panel
    report = " ".join(gnss_lines(summary, p.vor_sources))
    assert "GNSS was excluded from every filter" in report and f"{info.detection_delay_s:.0f} s after" in report
    print(f"spoof: exceeded 3 sigma {over[0] - t0:.0f} s, detected {info.detected_t - t0:.0f} s into the sortie "
          f"({info.detection_delay_s:.0f} s after its start, {delay:+.0f} s after 3 sigma)")


def test_honest_gnss_is_not_excluded(mod):
    """No spoof: the same sortie's fixes pass (at 1e-3 false alarms per fix, about one of the
    ~700 may fail alone; three in a row would need 1e-9)."""
    s = config.load(overrides={"orbit.circuits": 1.2})
    p = Pipeline(s)
    msgs = _with_gnss(mod, s)
    for i in range(0, len(msgs), 200):
        p.feed_many(msgs[i:i + 200])
    info = p.integrity.info
    assert info.state == "ok" and info.detected_t is None
    assert info.fixes > 600 and info.rejected <= 3 and info.used >= info.fixes - 40  # ~30 s unchecked at first


def test_jammer_reported_as_gnss_lost(mod):
    s = config.load(overrides={"orbit.circuits": 0.3, "faults.gnss_jam_s": [100.0, 140.0]})
    p = Pipeline(s)
    msgs = _with_gnss(mod, s)
    for i in range(0, len(msgs), 200):
        p.feed_many(msgs[i:i + 200])
    texts = [t for (_, t) in p.notice_counts]
    assert sum(t.startswith("GNSS lost: no fix for") for t in texts) == 1
    assert sum(t.startswith("GNSS fix back after 4") for t in texts) == 1  # 40 s of jamming
    assert p.integrity.info.state == "ok"  # back after the jammer, nothing excluded


def test_aided_points_are_provisional_until_vetted_and_replaced_after_a_spoof(mod):
    """A GNSS-aided filter's points carry "provisional" while GNSS could still be found spoofed;
    those older than the rollback window with GNSS consistent count as ok; after a detection
    the replacement is stated in the GNSS summary (JSON), the report and the dashboard."""
    from types import SimpleNamespace

    from tui.widgets import aiding_text
    from vorcal_link import calibration, model
    from vorcal_link.filters import DESIGNS, FilterDesign
    from vorcal_link.pipeline import ROLLBACK_S
    from vorcal_link.process import gnss_lines, markdown, summarise

    designs = [DESIGNS["20"], FilterDesign("20g", model.STATES, uses=("laser", "gnss"))]
    ok, prov = calibration.VALIDITY.index("ok"), calibration.VALIDITY.index("provisional")
    s = config.load(overrides={"orbit.circuits": 1.2})
    p = Pipeline(s, designs)
    msgs = _with_gnss(mod, s)
    pts = [e for i in range(0, len(msgs), 200) for e in p.feed_many(msgs[i:i + 200])
           if e["type"] == "profile_point" and e["binned"]]
    assert {e["validity"] for e in pts if e["filter"] == "20"} == {"ok"}
    aided = [e for e in pts if e["filter"] == "20g"]
    assert {e["validity"] for e in aided} == {"provisional"}
    t_end = max(e["t"] for e in aided)
    by = p.tracks["20g"].profile.by_validity
    old = sum(e["t"] < t_end - ROLLBACK_S - 5 for e in aided)
    young = sum(e["t"] > t_end - ROLLBACK_S + 5 for e in aided)
    assert old > 100 and young > 100
    assert old <= by[:, ok].sum() <= len(aided) - young and by.sum() == len(aided)
    doc = summarise(p, smoothed=False)
    assert doc["filters"]["20g"]["provisional_filtered"] > 0 and "fit_filtered" in doc["filters"]["20g"]
    assert "bins provisional (GNSS-aided" in markdown(doc)

    p = Pipeline(SPOOF, designs)
    feed(p, _with_gnss(mod, SPOOF))
    rep = p.integrity.info.replaced["20g"]
    assert rep["samples_removed"] > 100 and rep["samples_added"] > 100 and rep["at_t"] == p.integrity.info.detected_t
    assert p.tracks["20g"].profile.by_validity[:, prov].sum() == 0  # replaced, nothing left unvetted
    summary = p.gnss_summary()
    assert summary["replaced"]["20g"] == rep
    assert "were replaced by the laser-only filter's" in " ".join(gnss_lines(summary, p.vor_sources))
    panel = aiding_text(SimpleNamespace(laser_target=None, vor_source=None, gnss=summary)).plain
    assert "20g profile since" in panel and "replaced by the laser-only one" in panel


SPOOF_SET = {"orbit.circuits": 1.2, "gnss.enabled": True, "faults.gnss_spoof_m": 200.0,
             "faults.gnss_spoof_start_s": 300.0, "faults.gnss_spoof_ramp_s": 300.0}


def _spoof_gateway(url: str, **kw):
    from sim.station import station_error_deg
    from vorcal_link import model
    from vorcal_link.filters import DESIGNS, FilterDesign
    from vorcal_link.gateway import Gateway

    s = config.load(overrides=SPOOF_SET)
    aided = FilterDesign("20g", model.STATES, uses=("laser", "gnss"))
    return Gateway(s, url, designs=[DESIGNS["20"], aided], truth_profile=lambda b: station_error_deg(b, s), **kw)


def _within_3_sigma(tr) -> float:
    import numpy as np

    res = tr.truth_residual.table()
    ok = res["count"] > 0
    return float(np.mean(np.abs(res["error_deg"][ok]) <= 3 * res["sigma_deg"][ok]))


def test_spoofed_gnss_through_tcp_live_then_tlog_and_mcap(tmp_path):
    """sim (GNSS on, a 200 m spoof over 5 min) -> TCP -> live gateway with a laser-only and a
    GNSS-aided filter, recording tlog + MCAP -> both processed: the spoof is found within 3 laser
    shots of exceeding 3 sigma of the laser-INS solution, the aided filter is reset to the laser,
    and both profiles end within 3 sigma of the true station error."""
    from sim import gnss as simgnss

    port = free_tcp_port()
    events: list[dict] = []
    gw = _spoof_gateway(f"tcpin:127.0.0.1:{port}", record=tmp_path / "s.mcap", tlog=tmp_path / "s.tlog",
                        on_event=events.append)
    sets = [a for k, v in SPOOF_SET.items() for a in ("--set", f"{k}={str(v).lower()}")]
    snap = fly_into(gw, port, *sets)
    p = gw.pipeline
    info = p.integrity.info
    assert snap.gnss["state"] == "excluded" and snap.gnss["used_by"] == ["20g"] and snap.link.rejects == {}
    t0 = p.t_first
    status = [(e["t"], e["filter"], e["sigma_east_m"], e["sigma_cal_deg"]) for e in events
              if e["type"] == "filter_status"]
    over = [t for t, f, sig, _ in status if f == "20" and simgnss.spoof_offset(p.s, t - t0)[1] > 3 * sig]
    assert over and info.detected_t - over[0] <= 3 * p.s.sensors.measurement_interval_s
    # GNSS helped while it was honest: the aided filter's sigma_cal far below the laser-only one
    before = {f: c for t, f, _, c in status if t < t0 + 300.0}
    assert before["20g"] < 0.3 * before["20"]
    for name in ("20", "20g"):
        assert _within_3_sigma(p.tracks[name]) >= 0.95, name
    assert any("GNSS-aided filters (20g) reset to the laser-only solution" in n["text"] for n in snap.notices)
    offline = []
    for name in ("s.tlog", "s.mcap"):
        g2 = _spoof_gateway(str(tmp_path / name), keep_history=True)
        g2.run()
        q = g2.pipeline
        assert q.integrity.info.detected_t == info.detected_t  # the same fixes, the same decision
        assert all(_within_3_sigma(q.tracks[n]) >= 0.95 for n in ("20", "20g"))
        offline.append(q.smoothed_profiles())
    assert offline[0]["20g"]["error_deg"].tolist() == offline[0]["20"]["error_deg"].tolist()
    assert [o["20"]["error_deg"].tolist() for o in offline][0] == offline[1]["20"]["error_deg"].tolist()


def test_shots_on_a_second_target_through_tcp_live_and_mcap(tmp_path):
    """A scenario with a surveyed target 3 km east, the laser alternating every 30 s: sim -> TCP
    -> live gateway recording MCAP -> processed again. Each shot reaches its target's model
    (both targets used, nothing dropped), the second target breaks the heading symmetry
    (sigma_cal well below the station-only sortie's) and the bins stay within 3 sigma of truth."""
    from sim.station import station_error_deg
    from vorcal_link.gateway import Gateway

    toml = tmp_path / "t.toml"
    toml.write_text('[orbit]\ncircuits = 1.2\n\n[sensors]\ntarget_cycle = [0, 1]\n\n'
                    '[[targets]]\nname = "T1"\neast_m = 3000.0\n')
    s = config.load(toml)
    plain = config.load(overrides={"orbit.circuits": 1.2})
    port = free_tcp_port()
    gw = Gateway(s, f"tcpin:127.0.0.1:{port}", record=tmp_path / "s.mcap",
                 truth_profile=lambda b: station_error_deg(b, s))
    snap = fly_into(gw, port, "--scenario", str(toml))
    p = gw.pipeline
    assert set(p.shots_by_target) == {0, 1} and abs(p.shots_by_target[0] - p.shots_by_target[1]) <= 1
    assert not any("dropped" in text for (_, text) in p.notice_counts)
    assert snap.laser_target in ("VOR station", "T1")
    assert _within_3_sigma(p.tracks["20"]) >= 0.95
    # the recording, processed: the same shots; sigma_cal from it (a live run's numbers move a
    # little with how the messages were batched under load, the recording's do not)
    g2 = Gateway(s, str(tmp_path / "s.mcap"))
    g2.run()
    assert g2.pipeline.shots_by_target == p.shots_by_target
    ref = Pipeline(plain)
    feed(ref, _sortie_messages(dialect.load(), plain))
    assert g2.pipeline.tracks["20"].status.sigma_cal_deg < 0.6 * ref.tracks["20"].status.sigma_cal_deg


def test_asv_payload_gnss_fields_are_aiding_once_per_fix(tmp_path):
    """The payload's records carry its receiver's latest fix at 5 Hz; without GPS_RAW_INT they
    are the GNSS source, each fix counted once (1 Hz), and honest fixes pass the check."""
    import subprocess
    import sys

    from vorcal_link import logs
    from vorcal_link.decode import make_decoder

    sets = ["--set", "orbit.circuits=0.5", "--set", "gnss.enabled=true"]
    r = subprocess.run([sys.executable, "-m", "vorcal_link.cli", "sim", "--out", str(tmp_path / "p.tlog"), "--rate",
                        "max", "--vor-source", "asv-sdr", *sets], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    mod = dialect.load()
    decode = make_decoder(mod, ())
    msgs = [decode(rec.raw) for rec in logs.open_log(tmp_path / "p.tlog")]
    records = sum(m.get_type() == "ASV_SDR_RECORD_DATA_VOR" for m in msgs)
    msgs = [m for m in msgs if m.get_type() != "GPS_RAW_INT"]
    p = feed(Pipeline(config.load(overrides={"orbit.circuits": 0.5, "gnss.enabled": True})), msgs)
    info = p.integrity.info
    assert p.gnss_source[0] == "ASV_SDR_RECORD_DATA_VOR"
    assert abs(info.fixes - records / 5) <= 2  # 5 records per fix
    assert info.state == "ok" and info.rejected <= 2 and info.used > 0.8 * info.fixes


def test_gnss_messages_parse_with_unknowns_unix_time_and_ignore_flags(mod):
    """GPS_RAW_INT: 0 and UINT32_MAX accuracies are unknown, alt_ellipsoid preferred, UNIX
    stamps mapped through SYSTEM_TIME; GPS_INPUT honours its ignore flags; no fix, no fix."""
    from vorcal_link import gnss

    mav = mod.MAVLink(None, srcSystem=1, srcComponent=1)

    def wire(m):
        return mod.MAVLink(None).decode(bytearray(m.pack(mav)))

    raw = wire(mav.gps_raw_int_encode(1_700_000_000_500_000, 3, 600_000_000, 110_000_000, 1_200_000, 100, 150,
                                      1000, 9000, 10, alt_ellipsoid=1_240_000, h_acc=0, v_acc=0xFFFFFFFF,
                                      vel_acc=250, hdg_acc=0, yaw=0))
    assert gnss.from_gps_raw_int(raw, None) is None  # UNIX time, no SYSTEM_TIME yet
    fix = gnss.from_gps_raw_int(raw, 1_700_000_000_000_000 - 1_200_000_000)
    assert fix.t == 1200.5 and fix.alt == 1240.0 and fix.h_acc is None and fix.v_acc is None
    assert fix.vel_acc == 0.25 and fix.v_n == pytest.approx(0.0, abs=1e-12) and fix.v_e == pytest.approx(10.0)
    assert fix.lat == pytest.approx(math.radians(60.0)) and fix.lon == pytest.approx(math.radians(11.0))
    boot = wire(mav.gps_raw_int_encode(5_000_000, 3, 1, 2, 3, 0, 0, 65535, 65535, 0, alt_ellipsoid=0, h_acc=1500,
                                       v_acc=0, vel_acc=0, hdg_acc=0, yaw=0))
    fix = gnss.from_gps_raw_int(boot, None)
    assert fix.t == 5.0 and fix.alt == 0.003 and fix.h_acc == 1.5 and fix.v_n is None
    nofix = wire(mav.gps_raw_int_encode(5_100_000, 1, 0, 0, 0, 0, 0, 0, 0, 0, alt_ellipsoid=0, h_acc=0, v_acc=0,
                                        vel_acc=0, hdg_acc=0, yaw=0))
    assert gnss.from_gps_raw_int(nofix, None) is None
    ign = gnss.GPS_INPUT_IGNORE_ALT | gnss.GPS_INPUT_IGNORE_VEL_HORIZ | gnss.GPS_INPUT_IGNORE_VERTICAL_ACCURACY
    inp = wire(mav.gps_input_encode(7_000_000, 0, ign, 0, 0, 3, 600_000_000, 110_000_000, 1200.0, 1.0, 1.0,
                                    1.0, 2.0, 0.0, 0.2, 2.5, 4.0, 12))
    fix = gnss.from_gps_input(inp, None)
    assert fix.t == 7.0 and fix.alt is None and fix.v_n is None and fix.h_acc == 2.5 and fix.v_acc is None
    assert fix.vel_acc == pytest.approx(0.2)


def test_global_position_is_gnss_only_from_the_named_source(mod):
    """--gnss-from-global-position 1/220: that source's GLOBAL_POSITION_INT is a GNSS fix and
    not INS; the autopilot's (1/1) stays the INS."""
    ins = mod.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mod.MAVLink(None, srcSystem=1, srcComponent=220)
    p = Pipeline(SCENARIO, gnss_global_source=(1, 220))
    for k in range(3):
        for sender, lat in ((ins, 600_000_000), (rx, 600_000_900)):
            m = sender.global_position_int_encode(1_000_000 + 100 * k, lat, 110_000_000, 1_200_000, 0, 0, 0, 0, 0)
            p.feed(mod.MAVLink(None).decode(bytearray(m.pack(sender))))
    assert len(p.ins.pos_t) == 3 and all(abs(v[0] - math.radians(60.0)) < 1e-12 for v in p.ins.pos)
    assert p.gnss_source == ("GLOBAL_POSITION_INT", 1, 220)
    assert len(p.gnss_queue) + p.integrity.info.fixes == 3
