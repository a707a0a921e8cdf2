"""PNG plots drawn in a second process while the first one computes.

Importing matplotlib and rendering a figure cost about as much as a covariance analysis. The
command line forks one plotting process as it starts (:func:`start`); it imports matplotlib on
the other core while the command computes, then draws each figure it is handed
(:func:`draw`). :func:`finish` waits for the last one before the command exits and turns a
failed draw into one error line (exit 2).

The worker is a fork: it shares the modules already imported, and a job is a module-level
function plus its (small, picklable) arguments. It leaves with its parent, however that ends:
it ignores SIGINT (the parent reports the interrupt and ends it), it reads EOF once the parent
is gone, and the kernel sends it SIGTERM when the parent dies. Without a fork (not Linux, or a
parent that already runs threads, where a fork is unsafe) each draw runs in the caller, at once.

A figure whose frame is known before its data (the Monte Carlo's: axes, covariance curves,
labels) can be rendered ahead: :func:`prepare` has the worker build it while it waits, and the
plot function picks it up with :func:`prepared`. That only saves time: without a worker, or if
the preparation failed, :func:`prepared` gives None and the plot function draws in full.
"""

from __future__ import annotations

import gc
import importlib
import multiprocessing
import os
import pickle
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from .errors import VorcalError

Draw = Callable[..., Any]


class _Prepare(NamedTuple):
    """A job that renders ahead: ``fn(*args)`` kept in the worker under ``key`` (:func:`prepare`)."""

    fn: Callable[..., Any]
    args: tuple
    key: str


_prepared: dict[str, Any] = {}  # in the plotting process: what _Prepare jobs built, by key


class PlotError(VorcalError):
    """A figure could not be drawn or written: the message names the file and the cause."""


def _describe(path: Path, exc: BaseException) -> str:
    """One line: the file and why it failed (an OSError's strerror, else the exception's text)."""
    if isinstance(exc, OSError) and exc.strerror:
        why = exc.strerror
    else:
        lines = str(exc).strip().splitlines()
        why = lines[0] if lines else type(exc).__name__
    return f"cannot write the plot {path}: {why}"


def run_draw(fn: Draw, args: tuple, path: Path) -> None:
    """``fn(*args, path)``, with any failure as a :class:`PlotError`."""
    try:
        fn(*args, path)
    except Exception as exc:  # noqa: BLE001 - any failure of a plot is reported as one line
        raise PlotError(_describe(path, exc)) from None


def _die_with_parent() -> None:
    """Have the kernel send SIGTERM to this process when its parent exits (even by SIGKILL)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _serve(jobs, parent_end, preload: tuple[str, ...]) -> None:
    """The worker: import matplotlib and ``preload``, then draw each job until None or EOF;
    answer None with the list of failures. (A throw-away warm-up figure while it waits was
    measured, bench/bench_plots.py: the first real figure was no cheaper after it.)"""
    parent_end.close()  # else EOF would never come: this process would hold the parent's end
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    from . import report

    gc.disable()  # the imports make no garbage worth a collection, only objects that live on
    try:
        report.load_plotting(skip_docs=True)
        for name in preload:
            try:
                importlib.import_module(name)
            except Exception:  # noqa: BLE001, S112 - a job that needs it fails and says so
                continue
    finally:
        gc.freeze()  # and later collections need not scan them again
        gc.enable()
    drawers = _Drawers(_cores())
    ahead: bytes | None = None  # a message read to see whether another job waits
    while True:
        try:
            message = jobs.recv_bytes() if ahead is None else ahead
        except (EOFError, OSError):
            return  # the parent is gone
        ahead = None
        try:
            job = pickle.loads(message)
        except Exception as exc:  # noqa: BLE001 - e.g. a plot function that cannot be imported here
            drawers.failed(f"the plotting process cannot take a plot: {exc}")
            continue
        if job is None:
            jobs.send(drawers.finish())
            return
        if isinstance(job, _Prepare):  # here, never in a child: the draws to come look for it
            try:
                _prepared[job.key] = job.fn(*job.args)
            except Exception:  # noqa: BLE001, S112 - only time is lost: the draw starts from nothing
                pass
            continue
        # another draw waiting is worth a child; the end-of-jobs message is not (a lone figure,
        # the Monte Carlo's, is drawn here: a child pays 15-30 % more for its copied pages)
        if jobs.poll(0):
            try:
                ahead = jobs.recv_bytes()
            except (EOFError, OSError):
                ahead = None
        drawers.draw(*job, more_waiting=ahead is not None and _is_draw(ahead))


def _is_draw(message: bytes) -> bool:
    """Is this message another draw (not the end of the jobs, nor a preparation)?"""
    try:
        job = pickle.loads(message)
    except Exception:  # noqa: BLE001 - a job that cannot be read is a job: the loop reports it
        return True
    return job is not None and not isinstance(job, _Prepare)


def _cores() -> int:
    """The CPUs this process may run on."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except (AttributeError, OSError):
        return os.cpu_count() or 1


class _Drawers:
    """Draws in the worker, and in children forked from it (matplotlib already imported, and
    the worker runs no thread) while more jobs wait: a command's figures handed over at its end
    (three profiles, the paper's seven) then share the cores. A lone figure, as a Monte Carlo's,
    is drawn in the worker itself: a forked child pays 15-30 % more CPU for its copied pages and
    cold caches. A child reports a failure as one line through its pipe; failures are listed
    in the order the jobs came."""

    def __init__(self, cores: int):
        self.children = max(cores - 1, 0)  # the worker itself draws too
        self.running: dict[int, tuple[int, int, Path]] = {}  # pid -> (job number, its pipe, its file)
        self.failures: list[tuple[int, str]] = []
        self.jobs = 0

    def failed(self, text: str) -> None:
        self.failures.append((self.jobs, text))
        self.jobs += 1

    def draw(self, fn: Draw, args: tuple, path: Path, more_waiting: bool) -> None:
        """Draw ``fn(*args, path)``: in a child if more jobs wait and a core is free for it, else here."""
        self._reap(os.WNOHANG)
        number, self.jobs = self.jobs, self.jobs + 1
        if not (more_waiting and len(self.running) < self.children):
            try:
                run_draw(fn, args, path)
            except PlotError as exc:
                self.failures.append((number, str(exc)))
            return
        read_end, write_end = os.pipe()
        worker = os.getpid()
        pid = os.fork()
        if pid == 0:  # the child: draw, say how it went, leave without any clean-up of the worker's
            code = 0
            try:
                os.close(read_end)
                _die_with_parent()
                if os.getppid() != worker:  # the worker ended before the line above took effect
                    raise SystemExit
                run_draw(fn, args, path)
            except PlotError as exc:
                os.write(write_end, str(exc).encode()[:4000])
            except BaseException:  # noqa: BLE001 - anything else still leaves by _exit
                code = 1
            finally:
                os._exit(code)
        os.close(write_end)
        self.running[pid] = (number, read_end, path)

    def _reap(self, flags: int) -> None:
        """Collect the children that ended (``flags`` 0: wait for every one)."""
        for pid in list(self.running):
            done, status = os.waitpid(pid, flags)
            if not done:
                continue
            number, read_end, path = self.running.pop(pid)
            with os.fdopen(read_end, "rb") as pipe:
                text = pipe.read().decode(errors="replace")
            code = os.waitstatus_to_exitcode(status)
            if text or code:
                self.failures.append((number, text or f"cannot write the plot {path}: its drawing process "
                                                      f"ended (exit code {code})"))

    def finish(self) -> list[str]:
        """Wait for every child; the failures, one line each."""
        self._reap(0)
        return [text for _, text in sorted(self.failures)]


class PlotWorker:
    """One forked plotting process and the pipe its jobs go through."""

    def __init__(self, preload: tuple[str, ...] = ()):
        ctx = multiprocessing.get_context("fork")
        for stream in (sys.stdout, sys.stderr):  # else the child flushes a copy of what is buffered
            stream.flush()
        self.conn, child_end = ctx.Pipe()
        self.process = ctx.Process(target=_serve, args=(child_end, self.conn, preload), name="vorcal-plots",
                                   daemon=True)
        self.process.start()
        child_end.close()

    def draw(self, fn: Draw, args: tuple, path: Path) -> None:
        self.send((fn, args, path))

    def send(self, job: tuple) -> None:
        try:
            self.conn.send(job)
        except (BrokenPipeError, OSError):
            pass  # finish() reports the dead worker

    def finish(self) -> list[str]:
        """Wait for every job; the failures, one line each."""
        try:
            self.conn.send(None)
            failures = self.conn.recv()
        except (EOFError, BrokenPipeError, OSError):
            self.process.join()
            failures = [f"the plotting process ended before drawing every plot (exit code {self.process.exitcode})"]
        self.process.join()
        self.conn.close()
        return failures

    def stop(self) -> None:
        """End the worker without waiting for its jobs."""
        if self.process.is_alive():
            self.process.terminate()
        self.process.join()
        self.conn.close()


_worker: PlotWorker | None = None


def can_fork() -> bool:
    """A fork is available and safe: Linux (macOS has 'fork' too, but its system libraries are not
    safe to use in a forked child) and only this thread runs."""
    return sys.platform.startswith("linux") and threading.active_count() == 1


def start(preload: tuple[str, ...] = ()) -> bool:
    """Fork the plotting process (once), with numpy imported first so the worker shares it;
    ``preload`` names modules whose plot functions it will be handed. False if it cannot fork."""
    global _worker
    if _worker is not None:
        return True
    if not can_fork():
        return False
    import numpy  # noqa: F401 - imported before the fork, so both processes share it

    _worker = PlotWorker(tuple(preload))
    return True


def draw(fn: Draw, *args: Any, path: Path) -> None:
    """Draw ``fn(*args, path)``: in the plotting process if one runs, else here and now.

    ``fn`` must be a module-level function and ``args`` picklable and small (the arrays the
    figure shows, not the results they came from)."""
    if _worker is None:
        run_draw(fn, args, Path(path))
    else:
        _worker.draw(fn, args, Path(path))


def prepare(fn: Callable[..., Any], *args: Any, key: str | Path) -> None:
    """Have the plotting process compute ``fn(*args)`` while it waits and keep it for the draw
    that asks :func:`prepared` for ``key``. Nothing happens without a plotting process: a draw
    must never need what was prepared, only go faster with it."""
    if _worker is not None:
        _worker.send(_Prepare(fn, args, str(key)))


def prepared(key: str | Path) -> Any:
    """What :func:`prepare` built under ``key`` in this process (once), else None."""
    return _prepared.pop(str(key), None)


def finish() -> None:
    """Wait for the plotting process to draw everything and end it; raise :class:`PlotError`
    naming the first failure (and how many more). No-op without a worker."""
    global _worker
    if _worker is None:
        return
    worker, _worker = _worker, None
    failures = worker.finish()
    if failures:
        more = f" (and {len(failures) - 1} more)" if len(failures) > 1 else ""
        raise PlotError(failures[0] + more)


def stop() -> None:
    """End the plotting process now, its jobs undone (the command failed or was interrupted)."""
    global _worker
    if _worker is not None:
        worker, _worker = _worker, None
        worker.stop()
