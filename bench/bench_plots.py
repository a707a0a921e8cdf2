"""What a PNG costs, and what the plotting process takes off the critical path.

    python bench/bench_plots.py [--repeat 5]

In this process, CPU time (less disturbed by other jobs than wall time), each figure min /
median over ``--repeat`` draws of the covariance command's real figure (3 panels, 3 filters):

* importing matplotlib: pyplot on Agg against matplotlib.figure + the Agg canvas alone, and
  those as the plotting process imports them (each in a fresh interpreter);
* the first draw in a fresh process against later ones, and after a small throw-away warm-up
  figure (whether a plotting process should draw one while it waits for its first job);
* one figure of three panels against three figures of one panel;
* the resolution: dpi 60, 80, 110 (what the commands use) and 150.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

IMPORTS = {
    "pyplot (Agg)": "import matplotlib; matplotlib.use('Agg'); import matplotlib.pyplot",
    "Figure + FigureCanvasAgg": "import matplotlib.figure, matplotlib.backends.backend_agg",
    "Figure + FigureCanvasAgg as the plotting process imports them (no Artist.set signatures or docstrings)":
        f"import sys; sys.path.insert(0, {str(ROOT)!r}); from vorcal_link import report; "
        "report.load_plotting(skip_docs=True)",
}
FIRST = """
import sys, time, io
sys.path.insert(0, {root!r})
import numpy as np
from vorcal_link import report
from vorcal_link.commands import covariance
cols = np.load({data!r}, allow_pickle=True)["cols"].item()
plt = report.pyplot()
if {warm}:
    fig, ax = plt.subplots(2, 1, figsize=(3, 3))
    ax[0].semilogy([1, 2, 3], [1, 10, 100], "x-", label="north")
    ax[1].plot([0, 1], [0, 1], "o", mfc="none", label="after update")
    ax[0].set(xlabel="time (s)", ylabel="sigma (m)", title="warm-up")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7)
    fig.savefig(io.BytesIO(), format="png", dpi=110)
    plt.close(fig)
t = time.process_time()
covariance.plot_covariance(cols, io.BytesIO())
print(time.process_time() - t)
"""


def cpu_of(code: str) -> float:
    """CPU seconds of a fresh interpreter running ``code`` after numpy is imported (user + system
    of the child, less its numpy import)."""
    def child(body: str) -> float:
        r = os.wait4(subprocess.Popen([sys.executable, "-c", body], cwd=ROOT).pid, 0)[2]
        return r.ru_utime + r.ru_stime

    return child("import numpy; " + code) - child("import numpy")


def columns() -> dict:
    from sim import trajectory
    from vorcal_link import analysis, config
    from vorcal_link.commands import covariance

    s = config.load(None)
    traj = trajectory.generate(s, dt=s.filter.step_s)
    res = analysis.analyse(s, traj)
    return {n: {k: v for k, v in covariance.result_arrays(r).items() if k != "states"} for n, r in res.items()}


def cpu(fn, repeat: int) -> np.ndarray:
    out = []
    for _ in range(repeat):
        t = time.process_time()
        fn()
        out.append(time.process_time() - t)
    return np.array(out)


def mm(a: np.ndarray) -> str:
    return f"{a.min():.3f} / {np.median(a):.3f} s"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    import io
    import tempfile

    from vorcal_link import report
    from vorcal_link.commands import covariance

    cols = columns()
    print(f"load average {os.getloadavg()[0]:.1f}; CPU seconds, min / median of {args.repeat}")
    for name, code in IMPORTS.items():
        print(f"import {name}: {mm(np.array([cpu_of(code) for _ in range(args.repeat)]))}")
    with tempfile.TemporaryDirectory() as d:
        data = str(Path(d) / "cols.npz")
        np.savez(data, cols=np.array(cols, dtype=object))
        for warm in (False, True):
            code = FIRST.format(root=str(ROOT), data=data, warm=warm)
            first = np.array([float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                                   check=True).stdout) for _ in range(args.repeat)])
            print(f"first covariance figure in a fresh process{' after the warm-up' if warm else ''}: {mm(first)}")
    plt = report.pyplot()
    later = cpu(lambda: covariance.plot_covariance(cols, io.BytesIO()), args.repeat)
    print(f"later covariance figures: {mm(later)}")
    t, c = cols["20"]["t_s"], cols["20"]["cal_sigma_true_post_deg"]

    def one_figure() -> None:
        fig, ax = plt.subplots(3, 1, figsize=(9, 10))
        for a in ax:
            a.plot(t, c)
        fig.savefig(io.BytesIO(), format="png", dpi=110)
        plt.close(fig)

    def three_figures() -> None:
        for _ in range(3):
            fig, a = plt.subplots(figsize=(9, 10 / 3))
            a.plot(t, c)
            fig.savefig(io.BytesIO(), format="png", dpi=110)
            plt.close(fig)

    a, b = cpu(one_figure, args.repeat), cpu(three_figures, args.repeat)
    print(f"one figure, 3 panels: {mm(a)}; three figures, 1 panel each: {mm(b)} "
          f"(ratio {np.median(b) / np.median(a):.2f})")
    for dpi in (60, 80, 110, 150):
        def draw(dpi: int = dpi) -> None:
            fig, ax = plt.subplots(3, 1, figsize=(9, 10))
            for a in ax:
                a.plot(t, c)
            fig.savefig(io.BytesIO(), format="png", dpi=dpi)
            plt.close(fig)

        print(f"dpi {dpi}: {mm(cpu(draw, args.repeat))}")


if __name__ == "__main__":
    main()
