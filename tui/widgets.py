"""Display widgets for the vorcal dashboard.

Every widget here only draws what it is handed: a :class:`~vorcal_link.gateway.Snapshot` or
parts of one. None of them computes an estimate; the gateway thread has done that already.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from rich.text import Text
from textual.app import ComposeResult, RenderResult
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import DataTable, Static
from textual_plotext import PlotextPlot

from vorcal_link.filters import label as filter_label
from vorcal_link.gateway import Snapshot
from vorcal_link.link import LinkStats
from vorcal_link.pipeline import FilterStatus

DASH = "—"


def fmt(value: float | None, spec: str = ".2f", scale: float = 1.0) -> str:
    """A number for a table cell; unknown (None or NaN) reads as a dash, not as 0."""
    if value is None or not math.isfinite(value):
        return DASH
    return format(value * scale, spec)


def clock(seconds: float) -> str:
    s = max(int(seconds), 0)
    return f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}"


def nice_ticks(limit: float, most: int = 9) -> list[float]:
    """Symmetric ticks on round steps within +-limit (plotext's own land on 0.83, 1.67, ...)."""
    for step in (0.25, 0.5, 1.0, 2.0, 2.5, 5.0, 10.0, 20.0, 50.0, 100.0):
        n = int(limit / step + 1e-9)
        if 2 * n + 1 <= most:
            return [k * step for k in range(-n, n + 1)]
    return [-limit, 0.0, limit]


class SafePlot(PlotextPlot):
    """A plot that shows a line of text instead of taking the dashboard down if plotext fails."""

    def render(self) -> RenderResult:
        try:
            return super().render()
        except Exception as exc:  # plotext has edge cases (e.g. its legend with < 3 visible points)
            return Text(f"plot unavailable: {type(exc).__name__}: {exc}", style="red")


class ProfilePlot(SafePlot):
    """Station error against bearing for one filter: bins, +-sigma band, tolerances, truth.

    The legend is the border subtitle: plotext's own legend fails on series with fewer than
    three visible points, which is exactly how a profile starts.
    """

    # each series has its own glyph, so the legend reads without colour too
    TRUTH_MARK = "•"
    LEGEND = ("[cyan]▞ estimate[/]  [magenta]x not ok[/]  [blue]⣀ ±1σ[/]  {truth}[yellow]─ alignment[/]  "
              "[red]─ bends[/]")

    def show(self, filter_name: str, profile: dict[str, np.ndarray] | None,
             tolerances: Sequence[tuple[str, float]], truth: tuple[np.ndarray, np.ndarray] | None) -> None:
        plt = self.plt
        plt.clear_data()
        plt.title(f"Station error by bearing, {filter_label(filter_name)} filter")
        self.border_subtitle = self.LEGEND.format(
            truth=f"[green]{self.TRUTH_MARK} true station[/]  " if truth is not None else "")
        plt.xlabel("bearing from station (deg true)")
        plt.xlim(0, 360)
        plt.xticks([0, 45, 90, 135, 180, 225, 270, 315, 360])
        extent = 0.0
        if truth is not None:
            plt.plot(truth[0], truth[1], marker=self.TRUTH_MARK, color="green")
            extent = max(extent, float(np.max(np.abs(truth[1]))))
        if profile is not None:
            filled = profile["count"] > 0
            if filled.any():
                b = profile["bearing_deg"][filled]
                e = profile["error_deg"][filled]
                sig = profile["sigma_deg"][filled]
                # the band first, so the estimate is drawn on top of it
                plt.plot(b, e + sig, marker="braille", color="blue")
                plt.plot(b, e - sig, marker="braille", color="blue")
                validity = profile.get("validity", np.full(len(filled), "ok"))[filled]
                valid = validity == "ok"
                provisional = validity == "provisional"  # GNSS not yet vetted: fitted, flagged
                plt.scatter(b[valid], e[valid], marker="hd", color="cyan")
                if provisional.any():
                    plt.scatter(b[provisional], e[provisional], marker="hd", color="yellow")
                bad = ~valid & ~provisional
                if bad.any():  # bridged or inconsistent bins: left out of the fit and verdict
                    plt.scatter(b[bad], e[bad], marker="x", color="magenta")
                # scale to the credible bins: one bin from before the first fix (sigma of
                # degrees) would otherwise squash the rest; it is still drawn, off the edge
                credible = sig < max(v for _, v in tolerances) if tolerances else np.isfinite(sig)
                if credible.any():
                    extent = max(extent, float(np.nanmax(np.abs(e[credible]) + sig[credible])))
        # always show the tightest tolerance; wider ones only once the data come near them
        tight = min((v for _, v in tolerances), default=2.0)
        top = max(tight + 0.5, 1.1 * extent)
        for i, (label, value) in enumerate(sorted(tolerances, key=lambda t: t[1])):
            if value > top:
                continue
            color = "yellow" if i == 0 else "red"
            plt.hline(value, color)
            plt.hline(-value, color)
            plt.text(f"{label} +-{value:g}", 358, value, color=color, alignment="right")
        plt.ylim(-top, top)
        plt.yticks(nice_ticks(top))
        plt.ylabel("error (deg)")
        self.refresh()


class PositionPlot(SafePlot):
    """Where the aircraft is: its corrected track north/east of the station (the origin).

    North is up: the axis names are written at the ends of the axes (plotext would put a
    y label at the bottom, beside the x label).
    """

    def show(self, track: Sequence[tuple[float, float]], now: tuple[float, float] | None,
             radius_m: float) -> None:
        plt = self.plt
        plt.clear_data()
        plt.title("Position about the station (km)")
        r = radius_m
        if track:
            a = np.asarray(track, float) / 1000.0
            plt.scatter(a[:, 1], a[:, 0], marker="braille", color="blue")
            r = max(r, 1000.0 * float(np.max(np.abs(a))))
        plt.scatter([0.0], [0.0], marker="+", color="yellow")
        plt.text("VOR", 0.0, 0.0, color="yellow", alignment="left")
        if now is not None:
            plt.scatter([now[1] / 1000.0], [now[0] / 1000.0], marker="@", color="red")
        lim = 1.15 * r / 1000.0
        plt.xlim(-lim, lim)
        plt.ylim(-lim, lim)
        plt.xticks(nice_ticks(lim, 7))
        plt.yticks(nice_ticks(lim, 7))
        plt.text("north ↑", 0.0, 0.92 * lim, color="white", alignment="center")
        plt.text("east →", 0.98 * lim, 0.08 * lim, color="white", alignment="right")
        self.refresh()


class FilterTable(DataTable):
    """The filters side by side; the selected one is marked and highlighted."""

    # short labels: the help screen spells them out
    COLUMNS = (("filter", "filter"), ("sigma_cal", "σcal°"), ("mean_true", "mean|e|°"),
               ("max_true", "max|e|°"), ("nis", "NIS"), ("nees", "NEES"), ("innov_r", "ν rng m"),
               ("innov_az", "ν az mr"), ("innov_el", "ν el mr"), ("gated", "gated"),
               ("updates", "upd"), ("state", "state"))

    def on_mount(self) -> None:
        self.cursor_type = "row"
        self.zebra_stripes = True
        for key, label in self.COLUMNS:
            self.add_column(label, key=key)

    def show(self, snap: Snapshot, selected: str) -> None:
        for name, st in snap.filters.items():
            if name not in self.rows:
                self.add_row(*([DASH] * len(self.COLUMNS)), key=name)
            for key, value in self._cells(name, st, snap, selected).items():
                self.update_cell(name, key, value, update_width=True)
        keys = list(self.rows)
        if selected in self.rows and self.cursor_row != keys.index(selected):
            self.move_cursor(row=keys.index(selected))

    @staticmethod
    def _cells(name: str, st: FilterStatus | None, snap: Snapshot, selected: str) -> dict[str, str | Text]:
        mark = "▶ " if name == selected else "  "
        cells: dict[str, str | Text] = {"filter": f"{mark}{filter_label(name)}",
                                        "mean_true": fmt(snap.mean_abs_true_error_deg.get(name), ".3f"),
                                        "max_true": fmt(snap.max_abs_true_error_deg.get(name), ".3f")}
        if st is None:
            cells["state"] = Text("waiting", style="dim")
            return cells
        innov = list(st.innovation) + [math.nan] * 3
        cells.update({
            "sigma_cal": fmt(st.sigma_cal_deg, ".3f"), "nis": fmt(st.nis, ".2f"), "nees": fmt(st.nees, ".2f"),
            "innov_r": fmt(innov[0], ".1f"), "innov_az": fmt(innov[1], ".2f", 1e3),
            "innov_el": fmt(innov[2], ".2f", 1e3), "gated": str(st.gated), "updates": str(st.updates),
            "state": Text("DIVERGED", style="bold red") if st.diverged else Text("ok", style="green"),
        })
        return cells


SHORT_TYPES = {"GLOBAL_POSITION_INT": "position", "ATTITUDE": "attitude", "ALTITUDE": "baro",
               "VORCAL_LASER_RANGE": "laser", "VORCAL_LOS_ANGLES": "resolvers", "VORCAL_VOR_RADIAL": "vor",
               "SIM_STATE": "truth", "HEARTBEAT": "heartbeat", "SYSTEM_TIME": "time"}


class LinkPanel(Static):
    """Link health: heartbeat, rates by message type, loss, signing, rejects by reason."""

    def show(self, stats: LinkStats | None, source: str, is_file: bool) -> None:
        if stats is None:
            what = "replaying a log (no live link)" if is_file else "opening the link..."
            self.update(Text.assemble(("source ", "dim"), source, "\n", (what, "dim")))
            return
        t = Text()
        state = ("connected", "green") if stats.connected else ("DISCONNECTED", "bold red")
        t.append_text(Text.assemble(("source ", "dim"), source, "  ", state, "\n"))
        age = stats.heartbeat_age_s
        hb_style = "green" if age is not None and age < 3 else "bold red"
        t.append_text(Text.assemble(("heartbeat ", "dim"), (f"{fmt(age, '.1f')} s ago", hb_style),
                                    ("   signing ", "dim"), stats.signing, "\n"))
        loss_style = "green" if stats.loss_fraction < 0.01 else "yellow" if stats.loss_fraction < 0.05 else "red"
        t.append_text(Text.assemble(("loss ", "dim"), (f"{100 * stats.loss_fraction:.1f}%", loss_style),
                                    f" ({stats.packets_lost} lost of {stats.packets_received + stats.packets_lost})",
                                    ("   reconnects ", "dim"), str(stats.reconnects), "\n"))
        rejects = ", ".join(f"{k} {v}" for k, v in sorted(stats.rejects.items()) if v) or "none"
        t.append_text(Text.assemble(("rejects ", "dim"), (rejects, "yellow" if rejects != "none" else ""), "\n"))
        t.append("rates (Hz)\n", style="dim")
        rates = sorted((SHORT_TYPES.get(k, k.lower()), v) for k, v in stats.rates_hz.items())
        for i, (mtype, hz) in enumerate(rates):
            t.append_text(Text.assemble((f"{mtype:>10} ", "dim"), f"{hz:6.1f}", "\n" if i % 2 else "  "))
        self.update(t)


GNSS_STYLES = {"ok": "green", "unchecked": "yellow", "suspect": "yellow", "lost": "bold red",
               "excluded": "bold red"}


def aiding_text(snap: Snapshot) -> Text:
    """What the laser is on, where the radials come from, and the GNSS state (display only)."""
    t = Text()
    if snap.laser_target or snap.vor_source:
        t.append_text(Text.assemble(("laser on ", "dim"), snap.laser_target or DASH,
                                    ("   VOR ", "dim"), snap.vor_source or DASH, "\n"))
    g = snap.gnss
    if g:
        state = "EXCLUDED: spoof detected" if g["state"] == "excluded" else g["state"]
        used = ", ".join(g["used_by"]) or "no filter"
        t.append_text(Text.assemble(("GNSS ", "dim"), f"{g['grade']} ", (state, GNSS_STYLES.get(g["state"], "")),
                                    ("   used by ", "dim"), used if g["state"] != "excluded" else "none", "\n"))
        if g.get("detection_delay_s") is not None:
            t.append(f"  detected {g['detection_delay_s']:.0f} s after the simulated spoof began\n", style="red")
        for name, r in (g.get("replaced") or {}).items():
            t.append(f"  {name} profile since {r['since_t']:.0f} s replaced by the laser-only one "
                     f"({r['samples_removed']} samples out, {r['samples_added']} in)\n", style="yellow")
    return t


class SortiePanel(Static):
    """Sortie progress and what the dashboard is doing (paused, recording, finished)."""

    def show(self, snap: Snapshot, planned_circuits: float, bins_total: int, selected: str,
             sim_state: str | None) -> None:
        prof = snap.profiles.get(selected)
        filled = int((prof["count"] > 0).sum()) if prof is not None else 0
        rng = DASH if snap.range_m is None else f"{snap.range_m / 1000:.2f} km"
        t = Text.assemble(
            ("circuits ", "dim"), f"{snap.circuits:.2f} of {planned_circuits:g}\n",
            ("bearing  ", "dim"), f"{fmt(snap.bearing_deg, '.1f')}°   ", ("range ", "dim"), rng, "\n",
            ("elapsed  ", "dim"), clock(snap.elapsed_s), ("   msgs ", "dim"), f"{snap.messages:,}\n",
            ("bins     ", "dim"), f"{filled} of {bins_total} ({filter_label(selected)})\n",
        )
        if prof is not None and "validity" in prof:
            bad = prof["validity"][prof["count"] > 0]
            provisional = int((bad == "provisional").sum())
            bad = {v: int((bad == v).sum()) for v in ("bridged", "inconsistent") if (bad == v).any()}
            if bad:  # left out of the fit and the verdict
                t.append_text(Text.assemble(("not ok   ", "dim"), (", ".join(f"{n} {v}" for v, n in bad.items()),
                                                                   "magenta"), "\n"))
            if provisional:  # fitted, but GNSS not yet vetted over the rollback window
                t.append_text(Text.assemble(("GNSS     ", "dim"), (f"{provisional} bins provisional", "yellow"), "\n"))
        t.append_text(aiding_text(snap))
        if snap.paused:
            t.append("PAUSED: press p to resume\n", style="bold yellow")
        if snap.recording:
            t.append_text(Text.assemble(("● REC ", "bold red"), snap.recording.rsplit("/", 1)[-1], "\n"))
        if sim_state:
            t.append_text(Text.assemble(("simulator ", "dim"), sim_state, "\n"))
        if snap.error:
            t.append(f"gateway stopped: {snap.error}\n", style="bold red")
        elif snap.done:
            t.append("source finished: press q to quit\n", style="bold green")
        self.update(t)


class NoticeLog(Static):
    """The last few notices (outages, gated outliers, divergence, recording), newest last."""

    LEVEL_STYLE = {"info": "dim", "warning": "yellow", "error": "bold red"}

    def show(self, notices: Sequence[dict], lines: int) -> None:
        t = Text()
        for n in notices[-lines:]:
            t.append_text(Text.assemble((f"t={n['t']:6.0f} s ", "dim"),
                                        (n["text"], self.LEVEL_STYLE.get(n["level"], "")), "\n"))
        self.update(t if notices else Text("no notices", style="dim"))


HELP = """\
[b]vorcal dashboard[/b]: the VOR error profile fills in bin by bin as the
aircraft circles. The gateway runs the filters; this screen shows them.

 [b]1-6[/b]    show the 1st to 6th filter running (20, 12, 10 by default)
 [b]p[/b]      pause / resume (incoming messages wait until you resume)
 [b]s[/b]      save a calibration report now (timestamped directory)
 [b]r[/b]      start / stop recording to a timestamped MCAP file
 [b]q[/b]      quit (in the demo, stops the simulator too)

[b]profile[/b]  ▞ bin estimate (radial minus reference bearing)  ⣀ ±1σ
         • true station error (simulation only)
         ─ tolerances: alignment ±{alignment:g}°, bends ±{bends:g}°
[b]position[/b] corrected track, north up; + the VOR, @ the aircraft
[b]filters[/b]  σcal° calibration σ at the current bearing; mean|e|°,
         max|e|° the profile against the true error (simulation);
         NIS normalised innovation squared per dof (about 1 when
         consistent); NEES position error against the simulator's
         truth; ν last innovations (range m, azimuth, elevation
         mrad); gated: measurements the gate rejected
[b]link[/b]     heartbeat age, loss, signing, rejects, rates by type
[dim]escape, ? or q closes this help[/dim]
"""


class HelpScreen(ModalScreen[None]):
    """Key bindings and what the panels mean."""

    BINDINGS = [Binding("escape,question_mark,q", "app.pop_screen", "close")]

    def __init__(self, alignment_tol_deg: float = 2.0, bends_tol_deg: float = 3.5) -> None:
        super().__init__()
        self.text = HELP.format(alignment=alignment_tol_deg, bends=bends_tol_deg)

    def compose(self) -> ComposeResult:
        # fits 80x24 without scrolling (tested); the scroll is for smaller terminals still
        with VerticalScroll(id="help"):
            yield Static(self.text)
