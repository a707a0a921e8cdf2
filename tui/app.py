"""The vorcal dashboard: a Textual app over a running :class:`~vorcal_link.gateway.Gateway`.

The gateway's thread reads the link and runs the filters. A thread worker here copies a
snapshot out of it a few times a second (``Gateway.snapshot`` takes the gateway's lock, which a
large batch of log messages can hold for a while, so it must not run on the UI thread), and a
timer redraws from the newest snapshot at most ``REDRAW_HZ`` times a second. Each panel is
redrawn only when the part of the snapshot it shows has changed.
"""

from __future__ import annotations

import io
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from textual import work
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.css.query import NoMatches
from textual.reactive import reactive
from textual.widgets import DataTable, Footer, Header
from textual.worker import get_current_worker

from vorcal_link.filters import label
from vorcal_link.gateway import Gateway, Snapshot, save_report

from .widgets import FilterTable, HelpScreen, LinkPanel, NoticeLog, PositionPlot, ProfilePlot, SortiePanel

REDRAW_HZ = 10.0
PLOT_PERIOD_S = 0.5  # a plotext plot costs ~20 ms of GIL time to build: the gateway needs it more
MAX_TOASTS_PER_TICK = 3  # an outlier storm must not bury the screen in toasts
NOTICE_LINES = 4
SHORT_SCREEN_ROWS = 36
FILTER_KEYS = "123456"  # the n-th key shows the n-th filter the gateway runs (at most 6 run)
SEVERITY = {"info": "information", "warning": "warning", "error": "error"}


def timestamp() -> str:
    return datetime.now().strftime("%Y%m%d-%H%M%S")


class VorcalApp(App[None]):
    """Live (or replayed) VOR calibration: profile, position, filters, link, progress."""

    CSS_PATH = "app.tcss"
    TITLE = "vorcal"
    BINDINGS = [
        Binding("p", "toggle_pause", "pause"),
        Binding("s", "save_report", "save report"),
        Binding("r", "toggle_recording", "record"),
        Binding("question_mark", "help", "help", key_display="?"),
        Binding("q", "quit", "quit"),
        # Textual leaves ctrl+c to copy; here it should stop everything like q does
        Binding("ctrl+c", "quit", "quit", show=False, priority=True),
    ]

    selected: reactive[str] = reactive("20")

    def __init__(self, gateway: Gateway, *, out_dir: str | Path = "vorcal-reports",
                 truth_profile: Callable[[Any], Any] | None = None, source_label: str | None = None,
                 sim_status: Callable[[], str | None] | None = None, quit_after_s: float | None = None,
                 start_gateway: bool = True, redraw_hz: float = REDRAW_HZ) -> None:
        super().__init__()
        self.gateway = gateway
        self.start_gateway = start_gateway  # False: the caller started it and will stop it
        self.out_dir = Path(out_dir)
        self.source_label = source_label or gateway.url
        self.sim_status = sim_status
        self.quit_after_s = quit_after_s
        self.period = 1.0 / min(redraw_hz, REDRAW_HZ)
        self.filter_names = list(gateway.pipeline.tracks)
        for key, name in zip(FILTER_KEYS, self.filter_names, strict=False):  # keys follow the configured set
            self.bind(key, f"select_filter('{name}')", description=label(name))
        s = gateway.s
        self.tolerances = [("alignment", s.calibration.alignment_tol_deg), ("bends", s.calibration.bends_tol_deg)]
        self.bins_total = int(round(360.0 / s.calibration.bin_deg))
        self.truth_curve = self._truth_curve(truth_profile or gateway.pipeline.truth_profile)
        self.latest: Snapshot | None = None
        self.drawn: Snapshot | None = None
        self._signatures: dict[str, Any] = {}
        self._plotted_at = -float("inf")
        self._last_notice: tuple | None = None
        self._sim_noted = False
        self._error_noted = False
        self.reports: list[Path] = []
        self.title = f"vorcal · {s.station.ident} {s.station.frequency_khz / 1000:.2f} MHz"
        self.sub_title = self.source_label
        self.set_reactive(VorcalApp.selected, "20" if "20" in self.filter_names else self.filter_names[0])

    @staticmethod
    def _truth_curve(fn: Callable[[Any], Any] | None) -> tuple[np.ndarray, np.ndarray] | None:
        """The known station profile (simulation only), sampled once for drawing."""
        if fn is None:
            return None
        b = np.arange(0.0, 361.0, 1.0)
        try:
            y = np.asarray(fn(np.radians(b)), float)
        except (TypeError, ValueError):  # a scalar-only callable
            y = np.array([float(fn(v)) for v in np.radians(b)])
        return b, np.broadcast_to(y, b.shape)

    def compose(self) -> ComposeResult:
        yield Header()
        with Horizontal(id="top"):
            yield ProfilePlot(id="profile")
            with Vertical(id="side"):
                yield PositionPlot(id="position")
                yield SortiePanel(id="sortie")
        with Horizontal(id="bottom"):
            with Vertical(id="numbers"):
                yield FilterTable(id="filters")
                yield NoticeLog(id="notices")
            yield LinkPanel(id="link")
        yield Footer()

    def on_mount(self) -> None:
        self.query_one("#profile").border_title = "profile"
        self.query_one("#position").border_title = "position"
        self.query_one("#numbers").border_title = "filters"
        self.query_one("#link").border_title = "link"
        self.query_one("#sortie").border_title = "sortie"
        if self.start_gateway:
            self.gateway.start()
        self.poll_snapshots()
        self.set_interval(self.period, self.redraw)
        if self.quit_after_s is not None:
            self.set_timer(self.quit_after_s, self.exit)

    def on_resize(self) -> None:
        # a short terminal keeps the profile readable by dropping the position plot
        self.screen.set_class(self.size.height < SHORT_SCREEN_ROWS, "short")

    def on_unmount(self) -> None:
        if self.start_gateway:
            self.gateway.stop()

    # ------------------------------------------------------------------ data in

    @work(thread=True, exclusive=True, group="snapshots")
    def poll_snapshots(self) -> None:
        worker = get_current_worker()
        while not worker.is_cancelled:
            try:
                self.latest = self.gateway.snapshot()  # one reference assignment: no lock needed
            except RuntimeError:  # the link statistics changed under us (see the report); next time
                pass
            time.sleep(self.period)

    # ------------------------------------------------------------------ drawing

    def _changed(self, part: str, signature: Any) -> bool:
        if part in self._signatures and self._signatures[part] == signature:
            return False
        self._signatures[part] = signature
        return True

    def redraw(self) -> None:
        snap = self.latest
        if snap is None or snap is self.drawn:
            return
        self.drawn = snap
        try:
            self._draw(snap)
        except NoMatches:  # the timer fired while the app was closing and its panels were gone
            pass

    def _draw(self, snap: Snapshot) -> None:
        name = self.selected
        prof = snap.profiles.get(name)
        now = time.monotonic()
        if now - self._plotted_at >= PLOT_PERIOD_S or self._signatures.get("profile", ("",))[0] != name:
            self._plotted_at = now
            if self._changed("profile", (name, None if prof is None else int(prof["count"].sum()))):
                self.query_one(ProfilePlot).show(name, prof, self.tolerances, self.truth_curve)
            if self._changed("position", (len(snap.track_ne), snap.track_ne[-1] if snap.track_ne else None)):
                self.query_one(PositionPlot).show(snap.track_ne, snap.position_ne, self.gateway.s.orbit.radius_m)
        status = {n: None if f is None else (f.t, f.updates, f.gated) for n, f in snap.filters.items()}
        if self._changed("filters", (name, status, tuple(snap.mean_abs_true_error_deg.values()))):
            self.query_one(FilterTable).show(snap, name)
        if self._changed("link", None if snap.link is None else (snap.link.accepted, snap.link.heartbeat_age_s)):
            self.query_one(LinkPanel).show(snap.link, self.source_label, self.gateway.spec.is_file)
        sim = self.sim_status() if self.sim_status is not None else None
        if self._changed("sortie", (snap.messages, snap.paused, snap.recording, snap.done, snap.error, name, sim)):
            self.query_one(SortiePanel).show(snap, self.gateway.s.orbit.circuits, self.bins_total, name, sim)
        last = snap.notices[-1] if snap.notices else {}
        if self._changed("notices", (len(snap.notices), last.get("t"), last.get("text"))):
            self.query_one(NoticeLog).show(snap.notices, NOTICE_LINES)
        self._toast_notices(snap)
        if snap.error and not self._error_noted:
            self._error_noted = True
            self.notify(snap.error, title="gateway stopped", severity="error", timeout=30)
        if sim and not sim.startswith("running") and not self._sim_noted:
            self._sim_noted = True
            self.notify(f"simulator {sim}; press q to quit", title="simulator")

    def _toast_notices(self, snap: Snapshot) -> None:
        """Toast the notices that are new since the last redraw (the list is a sliding window)."""
        if not snap.notices:
            return
        keys = [(n["t"], n["level"], n["text"]) for n in snap.notices]
        new = keys
        if self._last_notice is not None and self._last_notice in keys:
            new = keys[len(keys) - keys[::-1].index(self._last_notice):]
        self._last_notice = keys[-1]
        for t, level, text in new[-MAX_TOASTS_PER_TICK:]:
            self.notify(text, title=f"t = {t:.0f} s", severity=SEVERITY.get(level, "information"),
                        timeout=8 if level == "error" else 4)
        if len(new) > MAX_TOASTS_PER_TICK:
            self.notify(f"and {len(new) - MAX_TOASTS_PER_TICK} more notices", severity="warning")

    def watch_selected(self) -> None:
        self.drawn = None  # redraw at once, even if no new data has come in

    # ------------------------------------------------------------------ actions

    def action_select_filter(self, name: str) -> None:
        if name not in self.filter_names:
            self.notify(f"the {label(name)} filter is not running (started: {', '.join(self.filter_names)})",
                        severity="warning")
            return
        self.selected = name

    def action_toggle_pause(self) -> None:
        self.gateway.set_paused(not self.gateway.paused)
        self.notify("paused: no messages are processed until you press p again" if self.gateway.paused
                    else "resumed")
        self.drawn = None

    @work(thread=True, group="io")
    def action_save_report(self) -> None:
        # the report writer takes the gateway's lock: keep it off the UI thread
        path = self.out_dir / f"report-{timestamp()}"
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            written = save_report(self.gateway, path)
        except Exception as exc:  # a failed save must not take the dashboard down
            self.call_from_thread(self.notify, f"report not saved: {exc}", severity="error")
            return
        self.reports.append(Path(written))
        self.call_from_thread(self.notify, f"report saved to {written}", title="report")

    @work(thread=True, group="io")
    def action_toggle_recording(self) -> None:
        try:
            if self.gateway.recording:
                self.gateway.stop_recording()  # the gateway posts a notice either way
            else:
                self.out_dir.mkdir(parents=True, exist_ok=True)
                self.gateway.start_recording(self.out_dir / f"vorcal-{timestamp()}.mcap")
        except Exception as exc:
            self.call_from_thread(self.notify, f"recording: {exc}", severity="error")

    def action_help(self) -> None:
        if not isinstance(self.screen, HelpScreen):
            self.push_screen(HelpScreen(*(v for _, v in self.tolerances)))

    def export_text(self) -> str:
        """The current screen as plain text (a README capture), as export_screenshot renders it."""
        console = Console(width=self.size.width, height=self.size.height, file=io.StringIO(), record=True,
                          force_terminal=True, color_system=None, legacy_windows=False, safe_box=False)
        console.print(self.screen._compositor.render_update(full=True, screen_stack=self._background_screens))
        return "\n".join(line.rstrip() for line in console.export_text().splitlines()) + "\n"

    def on_data_table_row_selected(self, event: DataTable.RowSelected) -> None:
        if event.row_key.value in self.filter_names:
            self.selected = str(event.row_key.value)
