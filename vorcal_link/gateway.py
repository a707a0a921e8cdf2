"""The gateway: a source of MAVLink (socket or log) through the pipeline to its outputs.

Library first: ``vorcal live``, ``vorcal process``, ``vorcal tui`` and ``vorcal demo`` all drive
a :class:`Gateway`. It owns the thread that reads and processes messages; a dashboard only
calls :meth:`Gateway.snapshot`, which copies the state under a lock, so the data rate and the
redraw rate are independent and nothing is dropped.
"""

from __future__ import annotations

import gc
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import asv_sdr, calibration, dialect, link, logs
from .config import Scenario
from .decode import make_decoder
from .errors import VorcalError
from .filters import FilterDesign
from .pipeline import PIPELINE_HANDLERS, FilterStatus, Pipeline
from .source import SourcePolicy
from .validate import ValidatorState, aircraft_types, screen, screen_released

# what the pipeline reads from a log (and the asv-soft wrapper around some of it); everything
# else is skipped undecoded
PIPELINE_INPUTS = (*PIPELINE_HANDLERS, asv_sdr.WRAPPER)
CHUNK = 200  # messages processed per hold of the lock
FILE_CHUNK = 4096
"""A log's messages per hold of the lock (about 40 ms of work): the pipeline stages VOR samples
and runs their geometry once per feed, so a longer feed is cheaper (half the pipeline's time
against 200), and a display reading a replay waits no more than a frame."""
SHOT_MESSAGES = frozenset({"VORCAL_LASER_RANGE", "VORCAL_LOS_ANGLES"})
"""A live link hands these over at once, and the pipeline takes the batch up to them in one
feed: a shot's filter status is then published before the rest of a burst (the VOR sample of
the same instant, a backlog) is even read."""
STALE_HEARTBEAT_S = 5.0  # the aircraft sends one a second: five missed is a notice
STATUS_SCHEMA = {"type": "object", "properties": {
    "t": {"type": "number"}, "filter": {"type": "string"}, "sigma_cal_deg": {"type": "number"},
    "sigma_north_m": {"type": "number"}, "sigma_east_m": {"type": "number"}, "nis": {"type": "number"},
    "nees": {"type": ["number", "null"]}, "gated": {"type": "integer"}, "updates": {"type": "integer"},
    "diverged": {"type": "boolean"}, "innovation": {"type": "array", "items": {"type": "number"}}}}
POINT_SCHEMA = {"type": "object", "properties": {
    "t": {"type": "number"}, "filter": {"type": "string"}, "bearing_deg": {"type": "number"},
    "error_deg": {"type": "number"}, "sigma_deg": {"type": "number"}, "bin": {"type": "integer"},
    "count": {"type": "integer"}, "validity": {"type": "string"},
    "low_deg": {"type": "number"}, "high_deg": {"type": "number"}}}  # error -/+ sigma: a plotter's band
LINK_SCHEMA = {"type": "object", "properties": {
    "connected": {"type": "boolean"}, "heartbeat_age_s": {"type": ["number", "null"]},
    "loss_percent": {"type": "number"}, "packets_received": {"type": "integer"},
    "packets_lost": {"type": "integer"}, "accepted": {"type": "integer"}, "rejected": {"type": "integer"},
    "reconnects": {"type": "integer"}}}
LINK_RECORD_PERIOD_S = 1.0
NOTICE_SCHEMA = {"type": "object", "properties": {
    "t": {"type": "number"}, "level": {"type": "string"}, "text": {"type": "string"}}}
STATE_SCHEMA = {"type": "object", "properties": {
    "t": {"type": "number"}, "filter": {"type": "string"},
    "states": {"type": "array", "items": {"type": "string"}},
    "x": {"type": "array", "items": {"type": "number"}}, "sigma": {"type": "array", "items": {"type": "number"}}}}


@dataclass
class Snapshot:
    """A copy of everything a display needs, taken at one instant."""

    t: float
    elapsed_s: float
    circuits: float
    bearing_deg: float | None
    range_m: float | None
    position_ne: tuple[float, float] | None
    filters: dict[str, FilterStatus | None]
    profiles: dict[str, dict[str, np.ndarray]]
    mean_abs_true_error_deg: dict[str, float | None]
    max_abs_true_error_deg: dict[str, float | None]
    link: link.LinkStats | None
    notices: list[dict]
    messages: int
    paused: bool
    recording: str | None
    done: bool
    error: str | None
    track_ne: list[tuple[float, float]] = field(default_factory=list)
    gnss: dict | None = None  # GNSS state (integrity.GnssState.as_dict), None if no GNSS seen
    laser_target: str | None = None  # what the last laser shot was on
    vor_source: str | None = None  # which VOR receiver the profile comes from
    backlog: int = 0  # messages the link has delivered that the pipeline has not yet processed (or dropped)


class Gateway:
    """Read ``url``, run the pipeline, publish events. Thread-safe for one reader thread."""

    def __init__(self, s: Scenario, url: str, *, designs: list[FilterDesign] | None = None,
                 signing: link.SigningConfig | None = None, record: str | Path | None = None,
                 tlog: str | Path | None = None, forward: str | None = None, keep_history: bool = False,
                 truth_profile: Callable[[Any], Any] | None = None, salvage: bool = False,
                 replay_rate: float | None = None, on_event: Callable[[dict], None] | None = None,
                 gnss_global_source: tuple[int, int] | None = None, source: str | None = None):
        self.s, self.url = s, url
        self.spec = link.parse_connection(url)
        self.signing = signing
        def new_pipeline() -> Pipeline:
            return Pipeline(s, designs, keep_history=keep_history, truth_profile=truth_profile,
                            gnss_global_source=gnss_global_source)

        self._new_pipeline = new_pipeline  # a fresh one when the source lock moves
        self.pipeline = new_pipeline()
        self.salvage = salvage
        self.replay_rate = replay_rate
        self.on_event = on_event
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._pause = threading.Event()
        self._thread: threading.Thread | None = None
        self._receiver: link.MavlinkReceiver | None = None
        self._recorder: logs.McapRecorder | None = None
        self._tlog: logs.TlogWriter | None = None
        self._forward: Any = None
        self._forward_url = forward
        self._notices: deque[dict] = deque(maxlen=200)
        self._held: list[tuple[float, Any]] = []  # read while paused, processed on resume
        self._taken = 0  # messages handed to _handle
        self._settled = 0  # of those, processed or dropped (the rest are held)
        self._rx_lock = threading.Lock()  # the receiver's counters are read from other threads
        self._track: deque[tuple[float, float]] = deque(maxlen=2000)
        self.done = False
        self._last_rx: float | None = None  # when the last accepted message arrived (live links)
        self._conn: Any = None  # a socket opened by start(), handed to the reader thread
        self._replay_notice_at = 50  # replays that raise the next notice (50, then x10)
        self._ahead_notice_at = 1  # signed packets refused as far ahead: the first, then x10
        self.error: str | None = None
        self.log_stats: logs.LogStats | None = None
        self.rejects = link.RejectCounter()
        self.source = SourcePolicy.from_option(source)  # which aircraft we listen to
        if gnss_global_source is not None:
            self.source.also = frozenset({tuple(gnss_global_source)})
        self.validator = ValidatorState()  # the file path's; a socket's receiver has its own
        if record:
            self.start_recording(record)
        if tlog:
            try:
                self._tlog = logs.TlogWriter(tlog)
            except OSError as exc:
                self.close()
                raise VorcalError(f"--tlog {tlog}: cannot write ({exc.strerror})") from None

    # ------------------------------------------------------------------ control

    def start(self) -> threading.Thread:
        if not self.spec.is_file:
            # before the socket opens: done while messages queue on it, this would delay the first
            # shot behind the backlog it let build up
            warm_up(self.pipeline)
            _freeze_startup()
        if not self.spec.is_file and self._conn is None:
            # opened here, in the caller's thread: a taken port or a bad device is the caller's
            # one-line error, not a message the reader thread leaves behind
            self._conn = link.open_mavlink(self.url, signing=self.signing)
        self._thread = threading.Thread(target=self._run_guarded, name="vorcal-gateway", daemon=True)
        self._thread.start()
        return self._thread

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self.close()

    def set_paused(self, paused: bool) -> None:
        """Paused: messages are still read and recorded, but not processed until resumed."""
        (self._pause.set if paused else self._pause.clear)()

    @property
    def paused(self) -> bool:
        return self._pause.is_set()

    def start_recording(self, path: str | Path) -> None:
        with self._lock:
            if self._recorder is None:
                try:
                    self._recorder = logs.McapRecorder(path, metadata={"scenario_station": self.s.station.ident})
                except OSError as exc:
                    raise VorcalError(f"--record {path}: cannot write ({exc.strerror})") from None
                self._notice("info", f"recording started: {Path(path).name}")

    def stop_recording(self) -> None:
        with self._lock:
            if self._recorder is not None:
                name = self._recorder.path.name
                self._recorder.close()
                self._recorder = None
                self._notice("info", f"recording stopped: {name}")

    @property
    def recording(self) -> str | None:
        return None if self._recorder is None else str(self._recorder.path)

    def close(self) -> None:
        with self._lock:
            self.stop_recording()
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None
            if self._receiver is not None:
                self._receiver.close()
                self._receiver = None
            if self._forward is not None:
                try:
                    self._forward.close()
                except Exception:
                    pass
                self._forward = None

    # ------------------------------------------------------------------ running

    def run(self) -> None:
        """Blocking: process the source until it ends (a log) or :meth:`stop` is called."""
        if self._forward_url:
            self._forward = link.open_mavlink(self._forward_url, input=False, signing=self.signing)
        if self.spec.is_file:
            self._run_file()
        else:
            self._run_socket()
        self.done = True

    def _run_guarded(self) -> None:
        try:
            self.run()
        except Exception as exc:  # shown by the dashboard; the CLI re-raises through run()
            self.error = f"{type(exc).__name__}: {exc}"
            self.done = True

    def _run_socket(self) -> None:
        conn, self._conn = self._conn or link.open_mavlink(self.url, signing=self.signing), None
        self._receiver = link.MavlinkReceiver(conn, source=self.source, urgent=SHOT_MESSAGES)
        self.validator = self._receiver.validator
        next_link_record = 0.0
        stale = False
        while not self._stop.is_set():
            with self._rx_lock:
                batch = self._receiver.poll(0.1)
                hb = self._receiver.last_heartbeat
                age = None if hb is None else self._receiver.clock() - hb
            if batch:
                self._last_rx = time.monotonic()
            self._replay_notice()
            if age is not None and (age > STALE_HEARTBEAT_S) != stale:
                stale = not stale
                with self._lock:
                    self._notice("warning" if stale else "info",
                                 f"no heartbeat from the aircraft for {age:.0f} s (link lost or sender stopped)"
                                 if stale else "aircraft heartbeat back")
            if batch or (self._held and not self._pause.is_set()):
                self._handle(batch)
            if self._recorder is not None and time.monotonic() >= next_link_record:
                next_link_record = time.monotonic() + LINK_RECORD_PERIOD_S
                self._record_link()
            if self._receiver.eof:
                break

    def _run_file(self) -> None:
        mod = dialect.load()
        ids = _ids_for(mod, PIPELINE_INPUTS)  # decode only what the pipeline reads
        decode = make_decoder(mod, ids)
        it = logs.open_log(str(self.spec.path), salvage=self.salvage, crc_extra=logs.crc_extra_map(mod, ids),
                           msgids=ids)
        inner_mav = mod.MAVLink(None)
        t0_log = t0_wall = None
        batch: list[tuple[float, Any]] = []
        stopped, validator, source, rejects = self._stop.is_set, self.validator, self.source, self.rejects
        wrapper, rate, accept, append = asv_sdr.WRAPPER, self.replay_rate, rejects.accept, batch.append
        try:
            for rec in it:
                if stopped():
                    break
                t = rec.t_unix_s
                try:
                    msg = decode(rec.raw)
                except Exception:
                    rejects.reject("bad_crc_or_frame")
                    continue
                kind = msg.get_type()
                if kind == wrapper and msg.message_type == asv_sdr.WRAP_MESSAGE_TYPE:
                    msg = asv_sdr.unwrap(msg, inner_mav)
                    if msg is None:  # a damaged frame inside
                        rejects.reject("bad_crc_or_frame")
                        continue
                    kind = msg.get_type()
                reason = screen(msg, validator, source, t)
                if reason:
                    rejects.reject(reason)
                if source.released:  # the lock moved: what the new aircraft sent meanwhile
                    batch.extend(screen_released(validator, source, rejects))
                if reason:
                    continue
                accept(kind)
                append((t, msg))
                if rate:
                    t0_log = t if t0_log is None else t0_log
                    t0_wall = time.monotonic() if t0_wall is None else t0_wall
                    lag = (t - t0_log) / rate - (time.monotonic() - t0_wall)
                    if lag > 0.02:
                        self._handle(batch)
                        batch = []
                        append = batch.append
                        time.sleep(lag)
                if len(batch) >= FILE_CHUNK:
                    self._handle(batch, FILE_CHUNK)
                    batch = []
                    append = batch.append
            self._handle(batch, FILE_CHUNK)
        finally:
            self.log_stats = getattr(it, "stats", None)
            it.close()

    def _handle(self, batch: list[tuple[float, Any]], chunk: int = CHUNK) -> None:
        """Record everything at once; process it unless paused (then it waits, in order).

        The lock is taken per chunk of messages, so a display's snapshot never waits long.
        """
        self._taken += len(batch)
        self._record_only(batch)
        moved_from = self._perimeter_notices()
        self._held.extend(batch)
        if moved_from is not None:
            self._restart_for_new_source(moved_from)
        if self._pause.is_set():
            if not self.spec.is_file:
                return  # keep reading the socket; the held messages are processed on resume
            while self._pause.is_set() and not self._stop.is_set():
                time.sleep(0.05)  # a log just waits
        held, self._held = self._held, []
        for part in _feeds(held, chunk, cut_after=None if self.spec.is_file else SHOT_MESSAGES):
            with self._lock:
                for ev in self.pipeline.feed_many(part):
                    self._publish(ev)
        self._settled = self._taken - len(self._held)

    def _replay_notice(self) -> None:
        rx = self._receiver
        if rx is None:
            return
        replays = rx.rejects.get("replay", 0)
        if replays >= self._replay_notice_at:
            # correctly signed yet refused, in numbers: a sender on the same link id stamped
            # a little ahead of the genuine one (pymavlink keeps the newest); say so
            self._replay_notice_at = replays * 10
            with self._lock:
                self._notice("warning", f"{replays} correctly signed packets refused as replays: a sender on the "
                                        "same signing link id stamped ahead of this one (a clock set ahead, or a "
                                        "recording replayed)")
        ahead = rx.rejects.get("signing_ahead", 0)
        if ahead >= self._ahead_notice_at:
            self._ahead_notice_at = ahead * 10
            with self._lock:
                self._notice("warning", f"{ahead} correctly signed packets refused: stamped more than "
                                        f"{link.SIGNING_AHEAD_S:g} s ahead of this computer's clock (a sender's "
                                        "clock set ahead, or a replayed recording); accepted only if they go on for "
                                        f"{link.SIGNING_CONFIRM_S:g} s with nothing on the present clock")
        guard = link.signing_guard(rx.conn)
        if guard is not None and guard.confirmed:
            moved, guard.confirmed = guard.confirmed, []
            with self._lock:
                for s_ahead in moved:
                    self._notice("warning", f"signing timestamps adopted {s_ahead:.0f} s ahead of this computer's "
                                            "clock: every signed packet was that far ahead for "
                                            f"{link.SIGNING_CONFIRM_S:g} s (this clock is behind, or the sender's "
                                            "ahead)")

    def _restart_for_new_source(self, old: int) -> None:
        """The lock moved off system ``old`` (it sent aircraft data first, the new one showed
        itself the aircraft): drop what ``old`` sent and start the filters afresh."""
        aircraft = aircraft_types()
        self._held = [(t, m) for t, m in self._held if not (m.get_srcSystem() == old and m.get_type() in aircraft)]
        with self._lock:
            fresh = self._new_pipeline()
            fresh.notice_counts.update(self.pipeline.notice_counts)
            self.pipeline = fresh
            self._track.clear()

    def _perimeter_notices(self) -> int | None:
        """Say what the source policy and the time base did: a lock taken or moved, a foreign
        source refused, a sender's clock re-based (then samples on the old clock are dropped).
        Returns the system the lock moved off, if it moved."""
        moved, self.source.relocked = self.source.relocked, None
        for level, text in self.source.take_notices():
            with self._lock:
                self._notice(level, text)
        rebased, self.validator.rebased = self.validator.rebased, []
        for sysid, base in rebased:
            if self.source.lock is not None and sysid != self.source.lock[0]:
                continue
            with self._lock:
                self._notice("warning", f"system {sysid}'s clock moved to {base:.1f} s on evidence from several "
                                        "streams (a restarted sender, or a clock jump)")
                if base < self.pipeline.t_last:
                    # everything held is on the old clock: process it first, then start afresh
                    held, self._held = self._held, []
                    for ev in self.pipeline.feed_many(msg for _, msg in held):
                        self._publish(ev)
                    self.pipeline.restart_clock()
        return None if moved is None else moved[0]

    def _record_only(self, batch: list[tuple[float, Any]]) -> None:
        if self._recorder is None and self._tlog is None and self._forward is None:
            return
        for t, msg in batch:
            if self._recorder is not None:
                self._recorder.write_mavlink(msg, t)
            if self._tlog is not None:
                self._tlog.write(msg.get_msgbuf(), t)
            if self._forward is not None:
                link.forward(self._forward, msg)

    def _publish(self, ev: dict) -> None:
        kind = ev["type"]
        if kind == "notice":
            self._notices.append(ev)
        if self.on_event is not None:
            self.on_event(ev)
        if self._recorder is not None:
            t = time.time()
            if kind == "filter_status":
                self._recorder.write_json(f"/vorcal/filter/{ev['filter']}/status", ev, t, "vorcal.FilterStatus",
                                          STATUS_SCHEMA)
                tr = self.pipeline.tracks[ev["filter"]]
                x = tr.filt.full_state()[0]
                sig = np.sqrt(np.clip(np.diagonal(tr.filt.P[0]), 0, None))
                names = [tr.filt.space.names[i] for i in tr.filt.index]
                state = {"t": ev["t"], "filter": ev["filter"], "states": names,
                         "x": x[tr.filt.index], "sigma": sig}
                self._recorder.write_json(f"/vorcal/filter/{ev['filter']}/state", state, t, "vorcal.FilterState",
                                          STATE_SCHEMA)
            elif kind == "profile_point":
                band = {"low_deg": ev["error_deg"] - ev["sigma_deg"], "high_deg": ev["error_deg"] + ev["sigma_deg"]}
                self._recorder.write_json(f"/vorcal/profile/{ev['filter']}", {**ev, **band}, t, "vorcal.ProfilePoint",
                                          POINT_SCHEMA)
            else:
                self._recorder.write_json("/vorcal/notice", ev, t, "vorcal.Notice", NOTICE_SCHEMA)
        if self._forward is not None:
            self._forward_event(ev)
        if kind == "profile_point" and self.pipeline.corrected_ne is not None and ev["filter"] == self._first():
            self._track.append(self.pipeline.corrected_ne)

    def _record_link(self) -> None:
        """Link health once a second on /vorcal/link, for plotting beside the filters."""
        with self._rx_lock:
            if self._receiver is None:
                return
            st = self._receiver.stats()
        doc = {"connected": st.connected, "heartbeat_age_s": st.heartbeat_age_s,
               "loss_percent": 100.0 * st.loss_fraction, "packets_received": st.packets_received,
               "packets_lost": st.packets_lost, "accepted": st.accepted, "rejected": sum(st.rejects.values()),
               "reconnects": st.reconnects}
        with self._lock:  # stop_recording may close the recorder meanwhile
            if self._recorder is not None:
                self._recorder.write_json("/vorcal/link", doc, time.time(), "vorcal.LinkHealth", LINK_SCHEMA)

    def _first(self) -> str:
        return next(iter(self.pipeline.tracks))

    def _states_of(self, name: str) -> int:
        """The dialect names a filter by its number of states (a user's filter too)."""
        filt = self.pipeline.tracks[name].filt
        return len(filt.design.states(filt.space))

    def _forward_event(self, ev: dict) -> None:
        mav = self._forward.mav
        t_us = int(ev["t"] * 1e6)
        if ev["type"] == "filter_status":
            flags = 1 if ev["diverged"] else 0
            link.send(self._forward, mav.vorcal_filter_status_encode(
                t_us, self._states_of(ev["filter"]), ev["sigma_cal_deg"], ev["sigma_north_m"], ev["sigma_east_m"],
                ev["nis"] if np.isfinite(ev["nis"]) else 0.0, ev["gated"], ev["updates"], flags))
        elif ev["type"] == "profile_point":
            link.send(self._forward, mav.vorcal_profile_point_encode(
                t_us, self._states_of(ev["filter"]), ev["bearing_deg"], ev["error_deg"], ev["sigma_deg"], ev["bin"],
                min(ev["count"], 65535), calibration.VALIDITY.index(ev.get("validity", "ok"))))

    def _notice(self, level: str, text: str) -> None:
        key = (level, text)  # counted with the pipeline's own, so reports list it too
        self.pipeline.notice_counts[key] = self.pipeline.notice_counts.get(key, 0) + 1
        ev = {"type": "notice", "t": self.pipeline.t_last, "level": level, "text": text}
        self._notices.append(ev)
        if self.on_event is not None:
            self.on_event(ev)

    def silent_s(self) -> float:
        """Seconds since the source last delivered an accepted message (0 before the first:
        a gateway started before the aircraft waits for it)."""
        return 0.0 if self._last_rx is None else time.monotonic() - self._last_rx

    def wait_idle(self, interval: float = 0.25, polls: int = 3, timeout: float = 300.0) -> None:
        """Block until ``polls`` snapshots in a row, ``interval`` apart, show no new packet and
        no backlog: the source has stopped and everything it sent has been processed (a quiet
        count alone is not proof: a busy machine can leave the reader unscheduled that long).
        Gives up after ``timeout`` s; the caller's own checks then say what is missing."""
        last, quiet = None, 0
        end = time.monotonic() + timeout
        while quiet < polls and time.monotonic() < end:
            time.sleep(interval)
            snap = self.snapshot()
            n = (snap.messages, snap.link.packets_received if snap.link else 0)
            quiet = quiet + 1 if n == last and not snap.backlog else 0
            last = n

    # ------------------------------------------------------------------ reading state

    def _delivered(self) -> int:
        """Messages the source has handed the gateway: what the link returned, or a log's accepted."""
        if self.spec.is_file:
            return self.rejects.accepted
        if self._receiver is None:
            return 0
        with self._rx_lock:
            return self._receiver.delivered

    def _link_stats(self) -> link.LinkStats | None:
        if self.spec.is_file:
            return _file_link_stats(self.rejects, self.done, self.source, self.validator)
        if self._receiver is None:
            return None
        with self._rx_lock:
            return self._receiver.stats()

    def snapshot(self) -> Snapshot:
        with self._lock:
            p = self.pipeline
            st = self._link_stats()
            backlog = max(self._delivered() - self._settled, 0)  # delivered read first: no false 0
            mean_true, max_true = {}, {}
            for name, tr in p.tracks.items():
                e = np.abs(tr.true_profile_errors) if tr.true_profile_errors else None
                mean_true[name] = None if e is None else float(e.mean())
                max_true[name] = None if e is None else float(e.max())
            return Snapshot(
                t=p.t_last, elapsed_s=p.elapsed_s, circuits=p.circuits, bearing_deg=p.current_bearing_deg,
                range_m=p.current_range_m, position_ne=p.corrected_ne,
                filters={n: tr.status for n, tr in p.tracks.items()}, profiles=p.profile_tables(),
                mean_abs_true_error_deg=mean_true, max_abs_true_error_deg=max_true,
                link=st,
                notices=list(self._notices), messages=p.message_count, paused=self.paused,
                recording=self.recording, done=self.done, error=self.error, track_ne=list(self._track),
                gnss=p.gnss_summary(), laser_target=p.target_name(p.current_target),
                vor_source=", ".join(p.vor_sources) or None, backlog=backlog,
            )


_frozen = False


def _freeze_startup() -> None:
    """Move everything built so far (modules, the dialect's tables, the pipeline) out of the
    garbage collector's sight, once per process: its full collections then walk only what came
    after, instead of pausing a shot's update for every object numpy and pymavlink made."""
    global _frozen
    if not _frozen:
        _frozen = True
        gc.collect()
        gc.freeze()


def warm_up(pipeline: Pipeline) -> None:
    """One throwaway step of the pipeline's own discretisation (an orbit's kinematics, so the
    matrix exponential takes the branch the real steps take), and three throwaway laser shots (a
    fix, its confirmation, an update) through a copy of each filter with the integrity window's
    statistic: the first real shot then finds numpy's and our code paths warm and the gates'
    chi-square quantiles cached, instead of paying for them while the aircraft waits for its
    first profile point. The pipeline itself is untouched."""
    import copy

    from .estimator import system_matrix_for
    from .measurements import expected_measurement

    pipeline._discretise(system_matrix_for(pipeline.s, pipeline.station.lat, 60.0, 0.0, 0.0, 0.35),
                         pipeline.s.filter.step_s)
    for tr in pipeline.tracks.values():
        f = copy.deepcopy(tr.filt)
        st = f.station
        lat, lon, alt = np.array([st.lat + 8000.0 / 6.4e6]), np.array([st.lon]), np.array([st.alt + 1500.0])
        z = expected_measurement(np.zeros((1, f.space.n)), lat, lon, alt, st, f.space)
        for _ in range(3):
            f.update(z, lat, lon, alt)
        f.window.statistic()
        f.corrected_position(lat, lon, alt)
        f.is_positive_definite()


def _feeds(held: list[tuple[float, Any]], chunk: int, cut_after: frozenset[str] | None = None):
    """The messages of ``held`` in feeds of at most ``chunk``, each also ending after any
    message of a ``cut_after`` type (the pipeline publishes a feed's events when it ends)."""
    if not cut_after:
        for i in range(0, len(held), chunk):
            yield [msg for _, msg in held[i:i + chunk]]
        return
    part: list[Any] = []
    for _, msg in held:
        part.append(msg)
        if len(part) >= chunk or msg.get_type() in cut_after:
            yield part
            part = []
    if part:
        yield part


def _file_link_stats(rejects: link.RejectCounter, eof: bool, source: SourcePolicy | None = None,
                     validator: ValidatorState | None = None) -> link.LinkStats:
    """What a log replay can say about its 'link': counts by type and rejects by reason."""
    v = validator or ValidatorState()
    return link.LinkStats(rates_hz={}, counts=dict(rejects.accepted_by_type), heartbeat_age_s=None,
                          packets_received=rejects.accepted, packets_lost=0, loss_fraction=0.0, loss_by_source={},
                          accepted=rejects.accepted, rejects=rejects.as_dict(), signing="off", connected=not eof,
                          reconnects=0, sender_restarts=v.restarts, io_errors=0, eof=eof,
                          source=source.describe() if source else "-",
                          other_sources=dict(source.others) if source else {}, clock_rebases=v.restarts + v.jumps)


def _ids_for(mod: Any, names: tuple[str, ...]) -> set[int]:
    ids = set()
    for msgid, cls in mod.mavlink_map.items():
        if cls.msgname in names:
            ids.add(msgid)
    return ids


def save_report(gateway: Gateway, out_dir: str | Path) -> Path:
    """Write the calibration report of what the gateway has seen so far (dashboard key 's')."""
    from .process import write_report

    with gateway._lock:
        return write_report(gateway.pipeline, Path(out_dir), smoothed=gateway.pipeline.keep_history)
