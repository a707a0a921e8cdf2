"""The plotting process: PNGs it draws are real, a failed draw is one line and exit 2, and it
never outlives the command (normal end, failure, SIGINT, SIGTERM, SIGKILL)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from vorcal_link import plotworker
from vorcal_link.commands import covariance, montecarlo

ROOT = Path(__file__).resolve().parents[1]
LINUX = sys.platform.startswith("linux")


def columns(n: int = 200) -> dict[str, dict[str, np.ndarray]]:
    """Curves shaped like :func:`covariance.result_arrays` for two filters."""
    t = np.arange(n, dtype=float)
    sigma = 3000.0 * np.exp(-t / 40) + 5
    measured = (np.arange(n) % 30) == 0
    return {name: {"t_s": t, "bearing_deg": (2 * t) % 360, "measured": measured,
                   "cal_sigma_prior_deg": k * sigma / 1e3, "cal_sigma_post_deg": k * sigma / 2e3,
                   "cal_sigma_true_prior_deg": k * sigma / 1e3, "cal_sigma_true_post_deg": k * sigma / 2e3,
                   "sigma_north_m": sigma, "sigma_east_m": sigma, "sigma_north_true_m": sigma,
                   "sigma_east_true_m": k * sigma}
            for name, k in (("20", 1.0), ("10", 1.3))}


def fail(path: Path) -> None:
    raise RuntimeError("no data to draw\nsecond line")


def slow(path: Path) -> None:
    time.sleep(120)


def children_of(pid: int) -> list[int]:
    """Live processes whose parent is ``pid`` (Linux /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()
            if fields[0] != "Z" and int(fields[1]) == pid:
                out.append(int(entry))
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:].split()[0] not in ("Z", "X")


def write_pid(path: Path) -> None:
    path.write_text(str(os.getpid()))


def worker_pid() -> int:
    assert plotworker._worker is not None
    return plotworker._worker.process.pid


@pytest.mark.skipif(not plotworker.can_fork(), reason="no safe fork here")
def test_worker_draws_valid_pngs_of_the_figure_size(tmp_path):
    assert plotworker.start()
    pid = worker_pid()
    assert pid != os.getpid()
    a, b = tmp_path / "covariance.png", tmp_path / "montecarlo.png"
    plotworker.draw(covariance.plot_covariance, columns(), path=a)
    mc = {"20": {"circuits": np.linspace(0, 2, 25), "bearing_deg": np.linspace(0, 720, 25) % 360,
                 **{k: np.full(25, 0.2) for k in (*montecarlo.COVARIANCE, *montecarlo.POINTS, "std_post_kept_deg")
                    if k not in ("circuits", "bearing_deg")},
                 "runs": 10, "truth": "linear", "diverged": 0}}
    plotworker.draw(montecarlo.plot_montecarlo, mc, path=b)
    plotworker.finish()
    assert plotworker._worker is None
    # the figure sizes the functions ask for, at their dpi of 110: (9 x 10) in and (9 x 3.2) in
    for path, size in ((a, (990, 1100)), (b, (990, 352))):
        with Image.open(path) as im:
            assert im.format == "PNG" and im.size == size
            im.load()  # decodes the whole image: a truncated file fails here
            assert len(np.unique(np.asarray(im.convert("L")))) > 10  # something was drawn
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # joined: gone, not a zombie


@pytest.mark.skipif(not plotworker.can_fork(), reason="no safe fork here")
def test_failed_draw_in_the_worker_is_one_line(tmp_path):
    assert plotworker.start()
    plotworker.draw(fail, path=tmp_path / "a.png")
    plotworker.draw(covariance.plot_covariance, columns(), path=tmp_path / "b.png")
    plotworker.draw(fail, path=tmp_path / "c.png")
    with pytest.raises(plotworker.PlotError) as err:
        plotworker.finish()
    msg = str(err.value)
    assert msg == f"cannot write the plot {tmp_path / 'a.png'}: no data to draw (and 1 more)"
    assert (tmp_path / "b.png").stat().st_size > 10_000  # the good one between was still drawn


def test_without_a_worker_draws_here_and_now(tmp_path):
    assert plotworker._worker is None
    plotworker.draw(covariance.plot_covariance, columns(), path=tmp_path / "c.png")
    assert (tmp_path / "c.png").stat().st_size > 10_000
    with pytest.raises(plotworker.PlotError, match="no data to draw$"):
        plotworker.draw(fail, path=tmp_path / "d.png")
    plotworker.finish()  # nothing to wait for


def group_members(pgid: int) -> list[int]:
    """Processes in process group ``pgid`` (Linux /proc), zombies not counted."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
        if fields[0] != "Z" and int(fields[2]) == pgid:
            out.append(int(entry))
    return out


def wait_for(cond, timeout: float = 120.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


def cli(*argv: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "vorcal_link.cli", *argv], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)


@pytest.mark.skipif(not LINUX, reason="reads process groups from /proc")
def test_unwritable_plot_is_one_line_exit_2_and_leaves_no_process(tmp_path):
    (tmp_path / "covariance.png").mkdir()  # the PNG cannot be written where a directory is
    p = cli("covariance", "--filters", "10", "--out", str(tmp_path))
    _, err = p.communicate(timeout=300)
    assert p.returncode == 2
    assert err.strip().splitlines()[-1] == (f"vorcal covariance: error: cannot write the plot "
                                            f"{tmp_path / 'covariance.png'}: Is a directory")
    assert "Traceback" not in err
    assert (tmp_path / "covariance_10.csv").exists()
    assert wait_for(lambda: not group_members(p.pid), 60)


@pytest.mark.skipif(not LINUX, reason="reads process groups from /proc")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_no_plotting_process_outlives_a_signalled_command(tmp_path, sig):
    p = cli("montecarlo", "--runs", "20000", "--out", str(tmp_path))
    try:
        assert wait_for(lambda: len(group_members(p.pid)) >= 2), "the plotting process never started"
        os.kill(p.pid, sig)  # the command only, as `kill` would: not its process group
        p.communicate(timeout=120)
        if sig == signal.SIGINT:
            assert p.returncode == 130
        assert wait_for(lambda: not group_members(p.pid), 60), "a child of the command is still running"
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


# Ctrl-C while the command's modules import, the two ways CPython mishandles it there, made
# deterministic: the signal is raised inside a finaliser (Python prints "Exception ignored" and
# goes on, as importlib's module-lock callback does) or inside __set_name__ (3.11 wraps what it
# raises in a RuntimeError, as for a dataclass field being defined).
INTERRUPTED_IMPORT = {
    "swallowed": "class Lost:\n    def __del__(self):\n        os.kill(os.getpid(), signal.SIGINT)\n"
                 "Lost()\n",
    "wrapped": "class Field:\n    def __set_name__(self, owner, name):\n"
               "        os.kill(os.getpid(), signal.SIGINT)\n"
               "class Config:\n    x = Field()\n",
}


@pytest.mark.parametrize("how", sorted(INTERRUPTED_IMPORT))
def test_ctrl_c_while_modules_import_is_one_line_and_exit_130(tmp_path, how):
    code = ("import os, signal, sys\n"
            "from vorcal_link import cli\n"
            "real = cli.build_parser\n"
            "def build_parser(command):\n"
            "    parser = real(command)\n"
            + "".join(f"    {line}\n" for line in INTERRUPTED_IMPORT[how].splitlines()) +
            "    return parser\n"
            "cli.build_parser = build_parser\n"
            f"sys.argv = ['vorcal', 'covariance', '--filters', '10', '--out', {str(tmp_path)!r}]\n"
            "sys.exit(cli.main())\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 130, p.stderr
    assert p.stderr.strip().splitlines()[-1] == "vorcal covariance: interrupted"
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "covariance_10.csv").exists()  # it stopped: the analysis never ran


@pytest.mark.skipif(not plotworker.can_fork(), reason="no safe fork here")
def test_figures_queued_together_are_drawn_in_forked_children_too(tmp_path, monkeypatch):
    """Jobs that wait while the worker still imports go to children forked from it (as many
    as there are cores, less the worker): every PNG is whole, and failures come in job order."""
    monkeypatch.setattr(plotworker, "_cores", lambda: 3)  # inherited by the fork: two children
    assert plotworker.start()
    paths = [tmp_path / f"{k}.png" for k in range(5)]
    for k, path in enumerate(paths):
        if k in (1, 3):
            plotworker.draw(fail, path=path)
        else:
            plotworker.draw(covariance.plot_covariance, columns(), path=path)
    with pytest.raises(plotworker.PlotError) as err:
        plotworker.finish()
    assert str(err.value) == f"cannot write the plot {paths[1]}: no data to draw (and 1 more)"
    for k in (0, 2, 4):
        with Image.open(paths[k]) as im:
            assert im.size == (990, 1100)
            im.load()
    assert not any(paths[k].exists() for k in (1, 3))
    assert plotworker.start()
    pids = [tmp_path / f"pid{k}" for k in range(4)]
    for path in pids:
        plotworker.draw(write_pid, path=path)
    plotworker.finish()
    assert len({p.read_text() for p in pids}) >= 2, "every job was drawn by one process"


@pytest.mark.skipif(not plotworker.can_fork(), reason="no safe fork here")
def test_stopping_the_worker_ends_its_drawing_children(tmp_path, monkeypatch):
    monkeypatch.setattr(plotworker, "_cores", lambda: 3)
    assert plotworker.start()
    pid = worker_pid()
    for k in range(3):
        plotworker.draw(slow, path=tmp_path / f"{k}.png")
    assert wait_for(lambda: len(children_of(pid)) >= 2, 120), "no drawing child was forked"
    kids = children_of(pid)
    plotworker.stop()  # as after a failure or Ctrl-C: the worker is terminated, its children follow
    assert wait_for(lambda: not any(alive(k) for k in kids), 60), "a drawing child outlived the worker"


def remember(value: str) -> str:
    return value


def write_prepared(key: Path, path: Path) -> None:
    path.write_text(repr(plotworker.prepared(key)))


@pytest.mark.skipif(not plotworker.can_fork(), reason="no safe fork here")
def test_what_the_worker_prepares_is_there_for_the_draw_that_asks(tmp_path):
    """prepare() runs in the plotting process and a later draw there finds it under its key; a
    preparation that fails leaves nothing and is not reported: it only costs time."""
    assert plotworker.start()
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    plotworker.prepare(remember, "ready", key=a)
    plotworker.prepare(fail, key=b)  # fail() needs a path: a TypeError in the worker
    plotworker.draw(write_prepared, a, path=tmp_path / "from_a.txt")
    plotworker.draw(write_prepared, b, path=tmp_path / "from_b.txt")
    plotworker.finish()  # no PlotError
    assert (tmp_path / "from_a.txt").read_text() == "'ready'"
    assert (tmp_path / "from_b.txt").read_text() == "None"


def test_a_preparation_is_taken_once_and_never_made_without_a_worker(tmp_path, monkeypatch):
    assert plotworker._worker is None
    plotworker.prepare(remember, "ready", key=tmp_path / "x.png")
    assert plotworker.prepared(tmp_path / "x.png") is None
    monkeypatch.setitem(plotworker._prepared, str(tmp_path / "y.png"), "ready")
    assert plotworker.prepared(tmp_path / "y.png") == "ready"
    assert plotworker.prepared(tmp_path / "y.png") is None


def small_monte_carlo(runs: int):
    from sim.montecarlo import plan_montecarlo, run_montecarlo
    from vorcal_link.config import Scenario

    s = Scenario().replace(**{"orbit.circuits": 1.0, "sim.seed": 2})
    plan = plan_montecarlo(s, "linear")
    return plan, run_montecarlo(s, runs, "linear", plan=plan)


def test_a_figure_rendered_ahead_is_the_png_a_full_draw_writes(tmp_path, monkeypatch):
    """The Monte-Carlo figure with its frame rendered while the runs compute, then only its
    points drawn, is the PNG of drawing it all at the end, byte for byte. Results the frame does
    not fit (a scale the Monte Carlo moves, diverged runs, another number of runs) are drawn in
    full instead, and come out as a full draw of them."""
    plan, results = small_monte_carlo(40)
    inputs = montecarlo.plot_inputs(results)
    finished = []
    original = montecarlo.McFigure.finish

    def spy(self, results, path):
        finished.append(path)
        original(self, results, path)

    monkeypatch.setattr(montecarlo.McFigure, "finish", spy)

    def ahead_and_whole(results: dict, name: str) -> tuple[bytes, bytes]:
        whole, ahead = tmp_path / f"{name}_whole.png", tmp_path / f"{name}_ahead.png"
        montecarlo.plot_montecarlo(results, whole)  # nothing prepared: a full draw
        frame = montecarlo.render_frame(montecarlo.frame_inputs(plan, 40))
        monkeypatch.setitem(plotworker._prepared, str(ahead), frame)
        montecarlo.plot_montecarlo(results, ahead)
        assert plotworker.prepared(ahead) is None  # taken
        return ahead.read_bytes(), whole.read_bytes()

    ahead, whole = ahead_and_whole(inputs, "same")
    assert [p.name for p in finished] == ["same_ahead.png"]
    assert ahead == whole

    def far_off(r):  # the Monte Carlo 1.5x the covariance: the scale follows it
        return {**r, "std_prior_deg": 1.5 * r["std_prior_deg"], "std_post_deg": 1.5 * r["std_post_deg"]}

    for name, other in (("scale", {k: far_off(r) for k, r in inputs.items()}),
                        ("diverged", {k: {**r, "diverged": 1} for k, r in inputs.items()}),
                        ("runs", {k: {**r, "runs": 41} for k, r in inputs.items()})):
        ahead, whole = ahead_and_whole(other, name)
        assert ahead == whole, name
    assert len(finished) == 1  # none of those took the frame
    scaled = {"20": far_off(inputs["20"])}
    assert montecarlo.McFigure(scaled).top["20"] > montecarlo.McFigure({"20": inputs["20"]}).top["20"]


def test_the_plotting_import_puts_matplotlib_back_as_it_was():
    """load_plotting(skip_docs=True), in a fresh interpreter: the stubs are gone after the
    import, Artist.set still takes its keywords, and artists defined later get their own
    generated set() with its signature."""
    code = """
import inspect
from vorcal_link import report
report.load_plotting(skip_docs=True)
import matplotlib.artist as artist
from matplotlib.lines import Line2D
assert artist.kwdoc is not report._no_kwdoc
assert artist.Artist.__dict__["_update_set_signature_and_docstring"].__func__ is not report._mark_set_generated
line = Line2D([0, 1], [0, 1])
line.set(color="red", linewidth=3)
assert line.get_linewidth() == 3
class Later(Line2D):
    pass
assert "linewidth" in inspect.signature(Later.set).parameters and "linewidth" in Later.set.__doc__
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


@pytest.mark.skipif(not plotworker.can_fork(), reason="no safe fork here")
def test_the_command_draws_its_figure_on_the_frame_rendered_ahead(tmp_path, monkeypatch):
    """`vorcal montecarlo` as shipped: its plotting process renders the frame while the runs go
    and finishes the figure on it (the spy, inherited by the fork, says so), and the PNG is a
    full draw's of the same results."""
    from sim.montecarlo import run_montecarlo
    from vorcal_link import cli, config

    took = tmp_path / "took the frame"
    original = montecarlo.McFigure.finish

    def spy(self, results, path):
        took.write_text("yes")
        original(self, results, path)

    monkeypatch.setattr(montecarlo.McFigure, "finish", spy)
    out = tmp_path / "out"
    sets = {"orbit.circuits": "1.0", "sim.seed": "2"}
    argv = ["montecarlo", "--runs", "40", "--out", str(out)]
    for k, v in sets.items():
        argv += ["--set", f"{k}={v}"]
    assert cli.main(argv) == 0
    assert took.exists()
    monkeypatch.setattr(montecarlo.McFigure, "finish", original)
    results = run_montecarlo(config.load(overrides={k: float(v) for k, v in sets.items()}), 40)
    montecarlo.plot_montecarlo(montecarlo.plot_inputs(results), tmp_path / "whole.png")
    assert (out / "montecarlo.png").read_bytes() == (tmp_path / "whole.png").read_bytes()
