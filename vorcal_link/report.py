"""Writing results: CSV tables, JSON documents, Markdown tables and PNG plots.

Plots use matplotlib's Agg backend, so they need no display.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def to_jsonable(obj: Any) -> Any:
    """numpy arrays and scalars to lists and floats; NaN and Inf to null (JSON has neither)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps(obj: Any, **kw: Any) -> str:
    return json.dumps(to_jsonable(obj), **kw)


def write_json(path: Path, obj: Any) -> Path:
    path.write_text(dumps(obj, indent=1) + "\n")
    return path


def write_csv(path: Path, columns: dict[str, Sequence[Any]], digits: int = 9) -> Path:
    """One column per key; floats written with ``digits`` significant digits."""
    names = list(columns)
    rows = zip(*(columns[n] for n in names), strict=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in rows:
            w.writerow([f"{v:.{digits}g}" if isinstance(v, float | np.floating) else v for v in row])
    return path


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    def cell(v: Any) -> str:
        if isinstance(v, float | np.floating):
            return f"{v:.3f}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"
        return str(v)

    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(lines)


def text_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A plain aligned table for the terminal."""
    rows = [[f"{v:.3f}" if isinstance(v, float | np.floating) else str(v) for v in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    fmt = "  ".join(f"{{:>{w}}}" for w in widths)
    return "\n".join([fmt.format(*header), fmt.format(*("-" * w for w in widths))] + [fmt.format(*r) for r in rows])


def pyplot():
    """matplotlib.pyplot on the Agg backend, imported only when a plot is drawn (for scripts; the
    commands draw with :func:`subplots`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def load_plotting(skip_docs: bool = False) -> None:
    """Import what :func:`subplots` needs: matplotlib's Figure and its Agg canvas, not pyplot
    (bench/bench_plots.py: about 0.33 s of CPU against 0.46 s with pyplot).

    ``skip_docs`` is for a process that only draws (the plotting process): as matplotlib
    defines each Artist class it writes the docstring of its ``set()`` from every property's
    own docstring (``matplotlib.artist.kwdoc``), over a quarter of this import's CPU. A stub
    stands in for kwdoc during the import, and the real one is put back after it.
    """
    artist = kwdoc = None
    if skip_docs and "matplotlib.figure" not in sys.modules:
        import matplotlib.artist as artist

        kwdoc, artist.kwdoc = artist.kwdoc, _no_kwdoc
    try:
        import matplotlib.backends.backend_agg
        import matplotlib.figure  # noqa: F401
    finally:
        if artist is not None:
            artist.kwdoc = kwdoc


def _no_kwdoc(artist: Any) -> str:
    return ""


def plain_log_labels(axis: Any) -> None:
    """Label a log axis with plain numbers: 5, 10, 20, 50, 100 (minor ticks at 2 and 5 of each
    decade). Matplotlib's default 6x10^1 labels go through mathtext, a sixth of a figure's cost."""
    from matplotlib.ticker import FuncFormatter

    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if f"{v:.0e}"[0] in "25" else ""))


PNG_DPI = 110


def save_png(fig: Any, path: Any) -> None:
    """Write ``fig`` as every command's PNGs are written: 110 dpi, zlib level 1 (the same
    pixels as the default level 6, in about a tenth more bytes and a sixth less time)."""
    fig.savefig(path, dpi=PNG_DPI, pil_kwargs={"compress_level": 1})


def subplots(nrows: int = 1, ncols: int = 1, *, figsize: tuple[float, float] | None = None, **kw: Any):
    """``(figure, axes)`` as pyplot.subplots gives them, on an Agg canvas and without pyplot: the
    same figure and PNG, nothing registered to close afterwards."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kw)
