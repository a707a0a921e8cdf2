"""What a new user meets first, run for real: the README's commands, the dashboard at 80x24,
its plots' labels and marks, and the one-line errors of `vorcal process` and `vorcal demo`."""

from __future__ import annotations

import asyncio
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vorcal_link import cli

ROOT = Path(__file__).resolve().parents[1]
SORTIE_S = 120


@pytest.fixture(scope="module")
def sortie_tlog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("first-run") / "sortie.tlog"
    assert cli.main(["sim", "--out", str(path), "--rate", "max", "--duration", str(SORTIE_S)]) == 0
    return path


def run_cli(*argv: str, cwd: Path) -> subprocess.CompletedProcess:
    """The real command in a child process: stdout and stdin are pipes, not a terminal."""
    return subprocess.run([sys.executable, "-m", "vorcal_link.cli", *argv], capture_output=True, text=True,
                          stdin=subprocess.DEVNULL, cwd=cwd, timeout=120)


# ------------------------------------------------------------------------------ README and repo


def readme_shell_lines() -> list[str]:
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```sh\n(.*?)\n```", text, re.S)
    return [line for b in blocks for line in b.splitlines() if line.strip()]


def test_readme_vorcal_commands_parse_and_the_venv_is_active_for_them() -> None:
    lines = readme_shell_lines()
    # the install line activates the venv, so the bare `vorcal` of later blocks is on PATH
    install = next(line for line in lines if "pip install -e ." in line and "vorcal demo" in line)
    assert ". .venv/bin/activate" in install
    parser = cli.build_parser()
    seen = 0
    for line in lines:
        for part in re.split(r"&&|;", line.split("#", 1)[0]):
            words = shlex.split(part.strip().rstrip("&").strip())
            if words[:1] != ["vorcal"]:
                continue
            seen += 1
            try:
                parser.parse_args(words[1:])
            except SystemExit as exc:
                pytest.fail(f"README command does not parse ({exc.code}): {part.strip()}")
    assert seen >= 4


def test_reports_directory_is_ignored() -> None:
    ignored = (ROOT / ".gitignore").read_text().split()
    from vorcal_link.commands.tui import DEFAULT_OUT

    assert f"{DEFAULT_OUT}/" in ignored


# ------------------------------------------------------------------------------ process's errors


def test_process_missing_file_errors_before_processing(tmp_path: Path) -> None:
    r = run_cli("process", "missing.tlog", cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["vorcal process: error: no such log file: missing.tlog"]


def test_process_on_a_text_file_names_the_file_type(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("not a log\n")
    r = run_cli("process", "notes.txt", cwd=tmp_path)
    assert r.returncode == 2
    (line,) = r.stderr.strip().splitlines()
    assert ".txt" in line and ".tlog or .mcap" in line and "connection" not in line
    assert not (tmp_path / "notes-report").exists()


def test_truncated_log_error_suggests_salvage_and_salvage_reads_it(sortie_tlog: Path, tmp_path: Path) -> None:
    data = sortie_tlog.read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[: len(data) // 2 + 7])  # mid-record
    r = run_cli("process", str(cut), "--out", str(tmp_path / "r1"), cwd=tmp_path)
    assert r.returncode == 2
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("vorcal process: error:") and "truncated" in last and "--salvage" in last
    r = run_cli("process", str(cut), "--salvage", "--out", str(tmp_path / "r2"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "salvaged" in r.stderr and (tmp_path / "r2" / "report.json").is_file()


# ------------------------------------------------------------------------------ demo without a terminal


def test_demo_without_a_terminal_suggests_headless_and_starts_nothing(tmp_path: Path) -> None:
    r = run_cli("demo", "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert r.returncode == 2 and r.stdout == ""
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("vorcal demo: error:") and "terminal" in line and "--headless" in line
    assert not (tmp_path / "out").exists()


@pytest.mark.skipif(sys.platform == "win32", reason="needs a pseudo-terminal")
def test_demo_in_a_terminal_runs_the_dashboard_and_q_quits(tmp_path: Path) -> None:
    """The terminal check does not refuse a real terminal: in a pseudo-terminal the dashboard
    draws, and q ends the demo and its simulator with exit code 0."""
    import os
    import pty
    import select

    pid, fd = pty.fork()
    if pid == 0:  # the child: the real command, its stdin and stdout the terminal
        os.chdir(tmp_path)
        os.execv(sys.executable, [sys.executable, "-m", "vorcal_link.cli", "demo", "--rate", "max",
                                  "--out", str(tmp_path / "out")])
    screen = b""
    status = None
    sent = False
    deadline = time.monotonic() + 120  # bounds a failure only
    try:
        while time.monotonic() < deadline and status is None:
            if select.select([fd], [], [], 0.2)[0]:
                try:
                    screen += os.read(fd, 65536)
                except OSError:  # the child closed the terminal
                    pass
            if not sent and b"profile" in screen and b"sortie" in screen:  # the dashboard is up
                os.write(fd, b"q")
                sent = True
            done, st = os.waitpid(pid, os.WNOHANG)
            if done:
                status = os.waitstatus_to_exitcode(st)
    finally:
        if status is None:
            os.kill(pid, 9)
            os.waitpid(pid, 0)
        os.close(fd)
    assert sent and status == 0, screen[-2000:]
    assert b"needs a terminal" not in screen


# ------------------------------------------------------------------------------ the dashboard

pytest.importorskip("textual_plotext")


async def _until(pilot, cond, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        await pilot.pause(0.05)


def _replayed_app(tlog: Path, out: Path):
    from tui.app import VorcalApp
    from vorcal_link import config
    from vorcal_link.commands.tui import station_truth
    from vorcal_link.gateway import Gateway

    s = config.load()
    gw = Gateway(s, str(tlog), truth_profile=station_truth(s), replay_rate=None)
    return VorcalApp(gw, out_dir=out)


def test_help_screen_fits_80x24(sortie_tlog: Path, tmp_path: Path) -> None:
    from textual.containers import VerticalScroll

    from tui.widgets import HelpScreen

    app = _replayed_app(sortie_tlog, tmp_path)

    async def scenario() -> None:
        async with app.run_test(size=(80, 24)) as pilot:
            await pilot.press("question_mark")
            await _until(pilot, lambda: isinstance(app.screen, HelpScreen))
            await pilot.pause(0.3)
            box = app.screen.query_one(VerticalScroll)
            assert box.max_scroll_y == 0 and box.max_scroll_x == 0, (box.size, box.virtual_size)
            text = app.export_text()
            for needle in ("vorcal dashboard", "pause / resume", "true station", "closes this help"):
                assert needle in text, needle
            # no line of the help text was wrapped: each appears whole on the screen
            for line in app.screen.text.splitlines():
                plain = re.sub(r"\[/?[a-z]+\]", "", line).strip()
                assert plain in text, plain

    asyncio.run(scenario())


def test_position_plot_has_north_up_and_profile_marks_differ(sortie_tlog: Path, tmp_path: Path) -> None:
    from tui.widgets import PositionPlot, ProfilePlot

    app = _replayed_app(sortie_tlog, tmp_path)

    async def scenario() -> None:
        async with app.run_test(size=(120, 40)) as pilot:
            await _until(pilot, lambda: app.latest is not None and app.latest.done)
            await _until(pilot, lambda: app.drawn is app.latest)
            await pilot.pause(1.0)
            pos = app.query_one(PositionPlot)
            region = pos.content_region
            rows = app.export_text().splitlines()[region.y: region.y + region.height]
            rows = [r[region.x: region.x + region.width] for r in rows]
            north = next(i for i, r in enumerate(rows) if "north" in r)
            east = next(i for i, r in enumerate(rows) if "east" in r)
            vor = next(i for i, r in enumerate(rows) if "VOR" in r)
            assert north < vor <= east < len(rows) - 2, (north, vor, east)  # north at the top
            prof = app.query_one(ProfilePlot)
            legend = str(prof.border_subtitle)
            band = re.search(r"(\S) ±1σ", legend).group(1)
            truth = re.search(r"(\S) true station", legend).group(1)
            assert band != truth
            box = prof.content_region
            plot = "\n".join(r[box.x: box.x + box.width]
                             for r in app.export_text().splitlines()[box.y: box.y + box.height])
            assert plot.count(truth) > 20  # the truth curve is drawn with its own mark

    asyncio.run(scenario())
