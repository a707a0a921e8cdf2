"""The simulated aircraft as a MAVLink endpoint: what a real one would send during a sortie.

Streams (aircraft time since boot on every message):

    HEARTBEAT, SYSTEM_TIME   1 Hz
    ATTITUDE                 50 Hz   INS attitude (misaligned by eps)
    GLOBAL_POSITION_INT      10 Hz   INS position and velocity, baro height
    ALTITUDE                 10 Hz   barometric height (altitude_amsl)
    SIM_STATE                10 Hz   the truth, so a demo can score itself
    VORCAL_LASER_RANGE       every measurement_interval_s (default 30 s)
    VORCAL_LOS_ANGLES        with each laser shot, resolver angles in the body frame
                             (both with target_id: 0 the station, 1.. the [[targets]])
    VORCAL_VOR_RADIAL        station.receiver_rate_hz (default 5 Hz)
    GPS_RAW_INT              gnss.rate_hz with gnss.enabled (spoofer, jammer: sim.gnss)

With ``vor_source="asv-sdr"`` the VOR receiver is an asv-soft SDR payload instead (component
``PAYLOAD_COMPONENT``): a 1 Hz HEARTBEAT of type 251 in VOR mode (custom_mode 13137), and an
ASV_SDR_RECORD_DATA_VOR per sample, stamped in UNIX time (the aircraft's SYSTEM_TIME maps it),
with the true position as the payload's filtered position and the true attitude. With
``asv_wrapped`` each record goes out inside a V2_EXTENSION, as asv-soft's wrap feature sends it.

The INS errors come from :func:`sim.sortie.simulate` at the filter step and are interpolated to
each message's instant; the truth orbit is sampled at 50 Hz.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from vorcal_link import model
from vorcal_link.config import Scenario

from . import gnss, sensors
from .sortie import simulate, vor_samples
from .trajectory import generate
from .truth import indicated_position

BOOT_OFFSET_S = 1200.0  # the INS was aligned on the ground 20 min before the orbit (paper §3)
ATTITUDE_HZ, POSITION_HZ, HEARTBEAT_HZ = 50.0, 10.0, 1.0
SIMULATED = 128  # flags bit in our messages: simulated data must not pass as a real calibration
MAX_BEHIND_S = 0.2
"""How far a paced simulator may fall behind the wall clock (a busy machine) before it slips its
schedule. A real aircraft never sends faster than its rates; a catch-up burst over UDP overflows
the receiver's socket buffer and is lost, so the simulator slips instead (aircraft time stays
continuous, only the pacing moves)."""
VALID = 1
VOR_SOURCES = ("vorcal", "asv-sdr")
PAYLOAD_COMPONENT = 25  # MAV_COMP_ID_USER1: the SDR payload beside the autopilot (component 1)


@dataclass
class Emission:
    t: float  # sortie time, s
    kind: str
    values: tuple


def _interp_x(t: np.ndarray, t_grid: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Error state (len(t), 20) linearly interpolated from the filter-step grid."""
    return np.stack([np.interp(t, t_grid, x[:, j]) for j in range(x.shape[1])], axis=-1)


def sortie_streams(s: Scenario, duration: float | None = None, seed: int | None = None) -> Iterator[Emission]:
    """All messages of one simulated sortie, in time order (values are already in wire units)."""
    rng = np.random.default_rng(s.sim.seed if seed is None else seed)
    data = simulate(s, runs=1, rng=rng)
    t_grid = data.traj.t
    x = data.x_true[0]
    t_end = t_grid[-1] if duration is None else min(duration, t_grid[-1])
    streams = []

    # 50 Hz attitude from the 50 Hz truth orbit and interpolated misalignment
    fine = generate(s, dt=1.0 / ATTITUDE_HZ, t_end=t_end)
    xf = _interp_x(fine.t, t_grid, x)
    roll, pitch, yaw = sensors.ins_attitude(fine.roll, np.zeros_like(fine.t), fine.heading, xf[:, 4:7])
    rate = np.gradient(np.unwrap(yaw), fine.t) if len(fine.t) > 1 else np.zeros_like(fine.t)
    streams.append((Emission(t, "ATTITUDE", (r, p, y, w)) for t, r, p, y, w in zip(fine.t, roll, pitch, yaw, rate,
                                                                                      strict=True)))

    # 10 Hz INS position / baro height / truth
    step = int(round(ATTITUDE_HZ / POSITION_HZ))
    pos = fine.take(slice(None, None, step))
    xp = xf[::step]
    lat, lon, alt = indicated_position(xp, pos.lat, pos.lon, pos.alt)
    ix = model.IDX
    v_n, v_e = pos.v_n + xp[:, ix["dv_N"]], pos.v_e + xp[:, ix["dv_E"]]
    streams.append((Emission(t, "POSITION", vals) for t, *vals in zip(
        pos.t, lat, lon, alt, v_n, v_e, pos.heading, pos.lat, pos.lon, pos.alt, pos.v_n, pos.v_e, strict=True)))
    hb = np.arange(0.0, t_end + 1e-9, 1.0 / HEARTBEAT_HZ)
    streams.append(Emission(t, "HEARTBEAT", ()) for t in hb)

    # laser shots and resolver angles at the measurement epochs
    tm = data.t_meas
    keep = tm <= t_end
    target = data.target if data.target is not None else np.zeros(len(tm), int)
    streams.append((Emission(t, "LASER", (r, a, e, o, g)) for t, r, a, e, o, g in zip(
        tm[keep], data.range_m[0][keep], data.body_az[0][keep], data.body_el[0][keep], data.outlier[0][keep],
        target[keep], strict=True)))

    # the GNSS receiver (gnss.enabled), through the spoofer and jammer of sim.gnss
    if data.gnss_epochs is not None:
        tg = data.traj.t[data.gnss_epochs]
        vel = data.gnss_vel[0] if data.gnss_vel is not None else None
        rep = gnss.reported_fixes(s, tg, data.gnss_lat[0], data.gnss_lon[0], data.gnss_alt[0], vel)
        keep = tg <= t_end
        cols = [c[keep] if c is not None else [None] * int(keep.sum()) for c in rep]
        streams.append((Emission(t, "GNSS", vals) for t, *vals in zip(tg[keep], *cols, strict=True)))

    # the VOR receiver
    tv, _, radial = vor_samples(s, data.traj, rng)
    keep = tv <= t_end
    tr = data.traj
    where = [np.interp(tv[keep], tr.t, v) for v in (tr.lat, tr.lon, tr.alt, tr.v_n, tr.v_e, tr.roll,
                                                     np.unwrap(tr.heading))]
    streams.append((Emission(t, "VOR", (r, *w)) for t, r, *w in zip(tv[keep], radial[keep], *where, strict=True)))
    yield from heapq.merge(*streams, key=lambda e: e.t)


def encode(mav, e: Emission, s: Scenario, t_unix0: float) -> list:
    """pymavlink messages for one emission (``mav`` is a MAVLink object of our dialect)."""
    t_boot = e.t + BOOT_OFFSET_S
    ms, us = int(round(t_boot * 1e3)), int(round(t_boot * 1e6))
    flags = VALID | SIMULATED
    if e.kind == "ATTITUDE":
        r, p, y, w = e.values
        y = float(np.mod(y + np.pi, 2 * np.pi) - np.pi)  # MAVLink yaw in (-pi, pi]
        return [mav.attitude_encode(ms, float(r), float(p), y, 0.0, 0.0, float(w))]
    if e.kind == "POSITION":
        lat, lon, alt, v_n, v_e, hdg, tlat, tlon, talt, tv_n, tv_e = e.values
        return [
            mav.global_position_int_encode(ms, int(round(np.degrees(lat) * 1e7)), int(round(np.degrees(lon) * 1e7)),
                                           int(round(alt * 1e3)), int(round((alt - s.station.alt_m) * 1e3)),
                                           int(round(v_n * 100)), int(round(v_e * 100)), 0,
                                           int(round(np.degrees(hdg) * 100)) % 36000),
            mav.altitude_encode(us, float(alt), float(alt), 0.0, float(alt - s.station.alt_m),
                                float(alt - s.station.alt_m), -1.0),
            mav.sim_state_encode(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(hdg), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                 float(np.degrees(tlat)), float(np.degrees(tlon)), float(talt), 0.0, 0.0,
                                 float(tv_n), float(tv_e), 0.0,
                                 int(round(np.degrees(tlat) * 1e7)), int(round(np.degrees(tlon) * 1e7))),
        ]
    if e.kind == "HEARTBEAT":
        from pymavlink.dialects.v20 import common as c

        return [
            mav.heartbeat_encode(c.MAV_TYPE_FIXED_WING, c.MAV_AUTOPILOT_GENERIC, 0, 0, c.MAV_STATE_ACTIVE),
            mav.system_time_encode(int((t_unix0 + e.t) * 1e6), ms),
        ]
    if e.kind == "LASER":
        r, a, el, outlier, target = e.values
        return [
            mav.vorcal_laser_range_encode(us, float(r), 0.3 if outlier else 0.9, flags, int(target)),
            mav.vorcal_los_angles_encode(us, float(a), float(el), flags, int(target)),
        ]
    if e.kind == "GNSS":
        return [gnss.gps_raw_int(mav, s, us, *e.values)]
    if e.kind == "VOR":
        radial = e.values[0]
        ident = s.station.ident.encode()[:4]
        return [mav.vorcal_vor_radial_encode(us, float(radial) % 360.0, ident, s.station.frequency_khz, -70.0, flags)]
    raise ValueError(e.kind)


def _record_gnss(s: Scenario, fix: tuple | None) -> dict:
    """The GNSS fields of an asv-soft record from a GNSS emission's values (none: no fix)."""
    if fix is None or fix[5] < 2:
        return dict(gnss_fix_type=0, gnss_lat=0, gnss_lon=0, gnss_alt=0, gnss_eph=65535, gnss_epv=65535,
                    gnss_vel=65535, gnss_satellites_visible=255, gnss_alt_ellipsoid=0, gnss_h_acc=0, gnss_v_acc=0,
                    gnss_vel_acc=0)
    lat, lon, alt, v_n, v_e, fix_type = fix
    g = s.gnss.grade_values()
    alt_mm = int(round(alt * 1000))
    return dict(gnss_fix_type=int(fix_type), gnss_lat=int(round(np.degrees(lat) * 1e7)),
                gnss_lon=int(round(np.degrees(lon) * 1e7)), gnss_alt=alt_mm, gnss_eph=100, gnss_epv=150,
                gnss_vel=65535 if v_n is None else int(round(np.hypot(v_n, v_e) * 100)), gnss_satellites_visible=12,
                gnss_alt_ellipsoid=alt_mm,
                gnss_h_acc=int(round(np.hypot(g.white_horizontal_m, g.bias_horizontal_m) * 1e3)),
                gnss_v_acc=int(round(np.hypot(g.white_vertical_m, g.bias_vertical_m) * 1e3)),
                gnss_vel_acc=int(round(g.velocity_mps * 1e3)))


def encode_payload(pmav, e: Emission, s: Scenario, t_unix0: float, wrapped: bool = False,
                   fix: tuple | None = None) -> list[bytes]:
    """Frames an asv-soft SDR payload in VOR mode sends for one emission (``pmav`` is its
    MAVLink object): its heartbeat each second, a VOR record per receiver sample. ``fix`` is
    the payload receiver's latest GNSS fix (the GNSS emission's values), carried in the record."""
    from vorcal_link import asv_sdr

    if e.kind == "HEARTBEAT":
        from pymavlink.dialects.v20 import common as c

        hb = pmav.heartbeat_encode(asv_sdr.MAV_TYPE_ASV_SDR_PAYLOAD, c.MAV_AUTOPILOT_INVALID,
                                   c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, asv_sdr.CUSTOM_MODE_VOR, c.MAV_STATE_ACTIVE)
        return [_pack(pmav, hb)]
    if e.kind != "VOR":
        return []
    radial, lat, lon, alt, v_n, v_e, roll, heading = e.values
    lat_e7, lon_e7 = int(round(np.degrees(lat) * 1e7)), int(round(np.degrees(lon) * 1e7))
    yaw = float(np.mod(heading + np.pi, 2 * np.pi) - np.pi)
    ident = s.station.ident.encode()[:4]
    rec = pmav.asv_sdr_record_data_vor_encode(
        data_index=int(round(e.t * s.station.receiver_rate_hz)), record_guid=[0] * 16,
        time_unix_usec=int(round((t_unix0 + e.t) * 1e6)),
        **_record_gnss(s, fix),
        lat=lat_e7, lon=lon_e7, alt=int(round(alt * 1e3)), relative_alt=int(round((alt - s.station.alt_m) * 1e3)),
        vx=int(round(v_n * 100)), vy=int(round(v_e * 100)), vz=0,
        hdg=int(round(np.degrees(heading) * 100)) % 36000, roll=float(roll), pitch=0.0, yaw=yaw,
        total_freq=s.station.frequency_khz * 1000, carrier_offset=0, azimuth=float(radial) % 360.0,
        power=-70.0, field_strength=0.0, am_30=30.0, freq_30=0, am_9960=30.0, freq_9960=0, deviation=16.0,
        code_id_am_1020=10.0, code_id_freq_1020=0, code_id=ident, measure_time=int(1000 / s.station.receiver_rate_hz))
    if not wrapped:
        return [_pack(pmav, rec)]
    # asv-soft's wrapper carries the inner frame's sequence number: one number per record
    return [_pack(pmav, asv_sdr.wrap(bytes(rec.pack(pmav)), pmav))]


def _pack(mav, msg) -> bytes:
    """Frame (and sign, if the link signs) one message; ``pack`` does not advance the sequence
    number the way ``send`` does, and receivers count packet loss from it."""
    data = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return data


def _tcpin_writer(conn):
    """Write for a TCP server endpoint: take a waiting client first, and when it goes away
    wait for the next. pymavlink only accepts inside recv(), which a sender never calls, so
    without this a ``tcpin:`` simulator sends nothing. What is sent with no client is lost, as
    it would be on a radio link nobody listens to."""
    import socket

    def write(data: bytes) -> None:
        if conn.port is None:
            try:
                sock, _ = conn.listen.accept()
            except OSError:  # nobody is connected yet
                return
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setblocking(True)  # held back by a slow client (flow control), as for tcp:
            conn.port, conn.fd = sock, sock.fileno()
        try:
            conn.port.sendall(data)
        except OSError:
            conn.port.close()
            conn.port, conn.fd = None, conn.listen.fileno()

    return write


def run_endpoint(s: Scenario, url: str, *, rate: float | None = 10.0, duration: float | None = None,
                 seed: int | None = None, signing=None, faults=None,
                 progress=None, exit_with_parent: bool = False, vor_source: str = "vorcal",
                 asv_wrapped: bool = False) -> int:
    """Send the sortie to ``url`` paced at ``rate`` x real time (None: as fast as possible).
    A ``.tlog`` path is written directly, with the aircraft's time as the record time.
    ``vor_source`` "asv-sdr" plays an asv-soft SDR payload as the VOR receiver."""
    if vor_source not in VOR_SOURCES:
        raise ValueError(f"vor_source must be one of {VOR_SOURCES}, not {vor_source!r}")
    import os
    import socket
    import time

    from vorcal_link import dialect, link, logs

    from .faults import FaultyLink

    mod = dialect.load()
    t_unix0 = time.time()
    spec = link.parse_connection(url)
    if spec.kind == "tlog":
        sink = logs.TlogWriter(spec.path)
        mav = mod.MAVLink(None, srcSystem=1, srcComponent=1)

        def write_frame(data: bytes, t: float) -> None:
            sink.write(data, t_unix0 + t)
    else:
        conn = link.open_mavlink(url, input=False, source_system=1, source_component=1, signing=signing)
        mav = conn.mav
        sink = FaultyLink(conn, faults) if faults is not None else None
        if sink is not None and rate is not None:
            sink.time_scale = 1.0 / rate  # a delay is sortie time: the same link at any rate

        raw_write = conn.write
        if spec.kind == "tcp":
            # pymavlink writes TCP non-blocking and drops what does not fit; a simulator should
            # be held back by a slow receiver instead (TCP's flow control), so send it all
            conn.port.setblocking(True)
            conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 32 * 1024)
            raw_write = conn.port.sendall
        elif spec.kind == "tcpin":
            raw_write = _tcpin_writer(conn)
        if sink is not None:
            sink.conn_write = raw_write

        def write_frame(data: bytes, t: float) -> None:
            if sink is not None:
                sink.send(data, t)
            else:
                raw_write(data)
    payload = vor_source == "asv-sdr"
    payload_fix = None
    pmav = mod.MAVLink(None, srcSystem=mav.srcSystem, srcComponent=PAYLOAD_COMPONENT)
    pmav.signing = mav.signing  # the payload signs with the aircraft's link key, if it signs
    sent = 0
    wall0 = time.monotonic()
    parent = os.getppid()
    next_report = 10.0
    try:
        for e in sortie_streams(s, duration, seed):
            if rate is not None:
                lag = e.t / rate - (time.monotonic() - wall0)
                if lag > 0.002:
                    time.sleep(lag)
                elif lag < -MAX_BEHIND_S:
                    wall0 += -MAX_BEHIND_S - lag  # slip the schedule: never burst to catch up
            if payload and e.kind == "GNSS":
                payload_fix = e.values  # the payload's own receiver sees the same sky
            if payload and e.kind in ("VOR", "HEARTBEAT"):
                for frame in encode_payload(pmav, e, s, t_unix0, asv_wrapped, payload_fix):
                    write_frame(frame, e.t)
                    sent += 1
            if payload and e.kind == "VOR":
                continue
            for msg in encode(mav, e, s, t_unix0):
                write_frame(_pack(mav, msg), e.t)
                sent += 1
            if exit_with_parent and sent % 2000 == 0 and os.getppid() != parent:
                break  # whoever started us is gone (a killed demo): stop sending
            if progress is not None and e.t >= next_report:
                progress(f"sim t={e.t:7.1f} s  sent={sent}")
                next_report += 60.0
        if sink is not None and hasattr(sink, "drain"):
            sink.drain()
    finally:
        if spec.kind == "tlog":
            sink.close()
        else:
            conn.close()
    return sent
