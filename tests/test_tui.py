"""The dashboard driven for real: a Gateway replaying a sortie that ``vorcal sim`` wrote, the
Textual app under ``App.run_test()`` and its Pilot pressing the keys, and ``vorcal demo
--headless`` as a subprocess with no terminal (the simulator must not outlive it).

pytest-textual-snapshot is not used: it pins a syrupy that pulls pytest back to 8.x. The
screen is checked through its SVG screenshot and its plain-text rendering instead.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

pytest.importorskip("textual_plotext")

from tui.app import VorcalApp  # noqa: E402
from tui.widgets import FilterTable, HelpScreen  # noqa: E402
from vorcal_link import cli, config, logs  # noqa: E402
from vorcal_link.commands.tui import LOG_REPLAY_RATE, replay_rate, station_truth  # noqa: E402
from vorcal_link.errors import UsageError  # noqa: E402
from vorcal_link.gateway import Gateway  # noqa: E402

SIZE = (160, 48)
SORTIE_S = 300  # about half a circuit: ~19 of 36 bins, a few seconds to process


@pytest.fixture(scope="module")
def sortie_tlog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sortie") / "sortie.tlog"
    assert cli.main(["sim", "--out", str(path), "--rate", "max", "--duration", str(SORTIE_S)]) == 0
    return path


def make_app(tlog: Path, out: Path, rate: float | None = None) -> tuple[VorcalApp, Gateway]:
    s = config.load()
    gw = Gateway(s, str(tlog), truth_profile=station_truth(s), replay_rate=rate)
    return VorcalApp(gw, out_dir=out), gw


async def until(pilot, cond: Callable[[], bool], timeout: float = 20.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await pilot.pause(0.05)


async def redrawn(pilot, app: VorcalApp) -> None:
    """Until a fresh snapshot has been drawn, plots included (they redraw at most twice a second)."""
    await pilot.pause(0.6)
    snap = app.latest
    await until(pilot, lambda: app.drawn is not None and app.drawn is not snap, what="a redraw")


def selected_row(app: VorcalApp) -> str:
    table = app.query_one(FilterTable)
    return next(str(k.value) for k in table.rows if str(table.get_cell(k, "filter")).startswith("▶"))


# ------------------------------------------------------------------------------ the dashboard


def test_profile_fills_filter_keys_help_and_report(sortie_tlog: Path, tmp_path: Path) -> None:
    app, gw = make_app(sortie_tlog, tmp_path / "out")

    async def scenario() -> None:
        async with app.run_test(size=SIZE) as pilot:
            await until(pilot, lambda: app.latest is not None and app.latest.done, 30, "the replay to end")
            await redrawn(pilot, app)
            snap = app.latest
            assert snap.error is None
            filled = {n: int((p["count"] > 0).sum()) for n, p in snap.profiles.items()}
            assert all(n >= 15 for n in filled.values()), filled
            text = app.export_text()
            assert "Station error by bearing, 20-state filter" in text
            assert f"{filled['20']} of 36 (20-state)" in text
            assert "true station" in text and "alignment +-2" in text
            assert "source finished" in text
            assert selected_row(app) == "20"

            svg = tmp_path / "main.svg"
            app.save_screenshot(str(svg))
            body = svg.read_text()
            assert "vorcal" in body and "20-state" in body and "position" in body

            for key, name in (("2", "12"), ("3", "10"), ("1", "20")):
                await pilot.press(key)
                await redrawn(pilot, app)
                assert app.selected == name
                assert f"Station error by bearing, {name}-state filter" in app.export_text()
                assert selected_row(app) == name

            await pilot.press("question_mark")
            await pilot.pause(0.2)
            assert isinstance(app.screen, HelpScreen)
            assert "save a calibration report" in app.export_text()
            await pilot.press("escape")
            await pilot.pause(0.2)
            assert not isinstance(app.screen, HelpScreen)

            try:
                import vorcal_link.process  # noqa: F401
            except ImportError:
                pytest.skip("vorcal_link.process (the report writer) is not there yet")
            await pilot.press("s")
            await until(pilot, lambda: bool(app.reports), 30, "the report")
            report_dir = app.reports[0].parent
            assert report_dir.parent == tmp_path / "out" and report_dir.name.startswith("report-")
            assert (report_dir / "report.json").is_file()
            doc = json.loads((report_dir / "report.json").read_text())
            assert doc

    asyncio.run(scenario())
    assert gw.done


def test_pause_stops_processing_and_resumes(sortie_tlog: Path, tmp_path: Path) -> None:
    app, gw = make_app(sortie_tlog, tmp_path, rate=40.0)

    async def scenario() -> None:
        async with app.run_test(size=SIZE) as pilot:
            await until(pilot, lambda: gw.snapshot().messages > 2000, what="messages")
            await pilot.press("p")
            assert gw.paused
            await pilot.pause(0.4)  # the batch in hand is finished first
            before = gw.snapshot().messages
            await pilot.pause(1.0)
            assert gw.snapshot().messages == before, "processing went on while paused"
            await redrawn(pilot, app)
            assert "PAUSED" in app.export_text()
            await pilot.press("p")
            assert not gw.paused
            await until(pilot, lambda: gw.snapshot().messages > before, 5, "processing to resume")

    asyncio.run(scenario())


def test_record_key_toggles_a_readable_mcap(sortie_tlog: Path, tmp_path: Path) -> None:
    app, gw = make_app(sortie_tlog, tmp_path, rate=40.0)

    async def scenario() -> None:
        async with app.run_test(size=SIZE) as pilot:
            await until(pilot, lambda: gw.snapshot().messages > 500, what="messages")
            await pilot.press("r")
            await until(pilot, lambda: gw.recording is not None, 5, "recording to start")
            await redrawn(pilot, app)
            text = app.export_text()
            assert "● REC" in text and "recording started" in text  # sortie panel, notice log
            await pilot.pause(1.0)
            await pilot.press("r")
            await until(pilot, lambda: gw.recording is None, 5, "recording to stop")
            notices = [n["text"] for n in gw.snapshot().notices]
            assert any(t.startswith("recording started") for t in notices)
            assert any(t.startswith("recording stopped") for t in notices)

    asyncio.run(scenario())
    (mcap,) = tmp_path.glob("vorcal-*.mcap")
    it = logs.iter_mcap_mavlink(mcap)
    assert sum(1 for _ in it) > 100
    it.close()


def test_filter_keys_and_table_follow_the_configured_filters(sortie_tlog: Path, tmp_path: Path) -> None:
    """Four filters, two of them the scenario's own: keys 1-4 select them in order, the table
    and the footer name them, and a fifth key does nothing."""
    from vorcal_link.filters import parse_filters

    s = config.load(overrides={"filters.mine.keep": ["na_N", "sa_N"], "filters.cons.keep": ["na_N"],
                               "filters.cons.treatment": "consider"})
    names = ["10", "mine", "20", "cons"]
    gw = Gateway(s, str(sortie_tlog), designs=parse_filters(",".join(names), s), truth_profile=station_truth(s))
    app = VorcalApp(gw, out_dir=tmp_path)

    async def scenario() -> None:
        async with app.run_test(size=SIZE) as pilot:
            await until(pilot, lambda: app.latest is not None and app.latest.done, 30, "the replay to end")
            await redrawn(pilot, app)
            assert app.selected == "20"  # the full filter first, wherever it is in the list
            table = app.query_one(FilterTable)
            assert [str(k.value) for k in table.rows] == names
            text = app.export_text()
            assert "mine" in text and "cons" in text and "10-state" in text
            for key, name in (("4", "cons"), ("2", "mine"), ("1", "10"), ("3", "20")):
                await pilot.press(key)
                await redrawn(pilot, app)
                assert app.selected == name and selected_row(app) == name
            title = "Station error by bearing, mine filter"
            await pilot.press("2")
            await redrawn(pilot, app)
            assert title in app.export_text()
            await pilot.press("5")
            await pilot.pause(0.2)
            assert app.selected == "mine"

    asyncio.run(scenario())


# ------------------------------------------------------------------------------ commands


def test_replay_rate_defaults_and_errors() -> None:
    assert replay_rate(None, is_file=True) == LOG_REPLAY_RATE
    assert replay_rate(None, is_file=False) is None
    assert replay_rate("max", is_file=True) is None
    assert replay_rate("2.5", is_file=True) == 2.5
    for bad, is_file in (("fast", True), ("0", True), ("10", False)):
        with pytest.raises(UsageError):
            replay_rate(bad, is_file)
    parser = cli.build_parser()
    args = parser.parse_args(["tui", "--connect", "udpin:0.0.0.0:14550", "--filter", "20,10"])
    assert args.connect == "udpin:0.0.0.0:14550" and args.out == "vorcal-reports"
    args = parser.parse_args(["demo", "--headless", "3", "--rate", "max"])
    assert args.headless == 3.0 and args.rate == "max"


def test_tui_refuses_a_missing_log_or_a_dead_link_in_one_line(tmp_path: Path, capsys) -> None:
    assert cli.main(["tui", "--connect", str(tmp_path / "missing.tlog")]) == 2
    assert cli.main(["tui", "--connect", "tcp:127.0.0.1:1"]) == 2  # nothing listens on port 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("vorcal tui: error:") for line in err)


def _processes_with(text: str) -> list[int]:
    """Pids whose command line contains ``text`` (a /proc scan; psutil is not a dependency)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmdline:
            found.append(int(entry.name))
    return found


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to look for left-over processes")
def test_demo_headless_fills_the_profile_and_leaves_no_process(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "vorcal_link.cli", "demo", "--headless", "12",
                           "--out", str(tmp_path)], stdin=subprocess.DEVNULL, capture_output=True,
                          text=True, timeout=60, cwd=tmp_path, start_new_session=True)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["error"] is None
    assert doc["messages"] > 1000 and doc["circuits"] > 0.05
    # bins start once the first fix is confirmed by the second shot, 30 s into the sortie
    assert all(n >= 3 for n in doc["bins_filled"].values()), doc["bins_filled"]
    assert doc["link"]["rates_hz"] and doc["mean_abs_true_error_deg"]["20"] is not None
    pid = doc["sim"]["pid"]
    assert doc["sim"]["status"] in ("stopped by the demo", "finished")
    port = doc["url"].rsplit(":", 1)[1]
    leftovers = _processes_with(f"udpout:127.0.0.1:{port}")  # the sim's own command line
    assert leftovers == [], f"simulator still running: {leftovers}"
    try:  # a pid that exists again has been recycled: it must not be a simulator
        assert b"vorcal_link.cli\0sim\0" not in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        pass
