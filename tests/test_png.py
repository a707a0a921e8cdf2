"""Every command's PNG: the pixels matplotlib's own savefig would write, in a file that
Pillow and matplotlib read back as those pixels."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from vorcal_link import report
from vorcal_link.commands import covariance


@pytest.mark.parametrize("shape", [(1, 1), (7, 13), (96, 250)])
def test_a_written_png_reads_back_as_its_pixels(tmp_path, shape):
    rng = np.random.default_rng(sum(shape))
    rgba = rng.integers(0, 256, shape + (4,), dtype=np.uint8)
    rgba[: shape[0] // 2] = (255, 255, 255, 255)  # flat colour too, as in a plot
    path = tmp_path / "x.png"
    report.write_png(rgba, path, 110.0)
    with Image.open(path) as im:
        assert im.format == "PNG" and im.mode == "RGBA" and im.size == (shape[1], shape[0])
        np.testing.assert_array_equal(np.asarray(im), rgba)
        assert im.info["dpi"] == pytest.approx((110.0, 110.0), abs=0.01)
    import matplotlib.image

    np.testing.assert_array_equal(np.round(matplotlib.image.imread(path) * 255).astype(np.uint8), rgba)


def test_a_png_takes_rgba_bytes_only():
    with pytest.raises(ValueError, match=r"\(h, w, 4\) uint8"):
        report.write_png(np.zeros((4, 4, 3), np.uint8), io.BytesIO(), 110.0)
    with pytest.raises(ValueError, match=r"\(h, w, 4\) uint8"):
        report.write_png(np.zeros((4, 4, 4)), io.BytesIO(), 110.0)


def test_save_png_draws_what_savefig_draws(tmp_path):
    """A real figure (text, log axes, lines, markers, a legend): save_png's pixels are those of
    matplotlib's savefig at the same dpi, read back by Pillow."""
    report.load_plotting()
    t = np.arange(200, dtype=float)
    sigma = 3000.0 * np.exp(-t / 40) + 5
    cols = {"20": {"t_s": t, "bearing_deg": (2 * t) % 360, "measured": t % 30 == 0,
                   "cal_sigma_prior_deg": sigma / 1e3, "cal_sigma_post_deg": sigma / 2e3,
                   "cal_sigma_true_prior_deg": sigma / 1e3, "cal_sigma_true_post_deg": sigma / 2e3,
                   "sigma_north_m": sigma, "sigma_east_m": sigma, "sigma_north_true_m": sigma,
                   "sigma_east_true_m": sigma}}
    ours = tmp_path / "ours.png"
    covariance.plot_covariance(cols, ours)
    drawn = []
    real = report.save_png
    try:
        report.save_png = lambda fig, path: drawn.append(fig)  # the same figure, kept
        covariance.plot_covariance(cols, tmp_path / "unused.png")
    finally:
        report.save_png = real
    theirs = io.BytesIO()
    drawn[0].savefig(theirs, dpi=report.PNG_DPI)
    with Image.open(ours) as a, Image.open(theirs) as b:
        assert a.size == b.size
        np.testing.assert_array_equal(np.asarray(a.convert("RGBA")), np.asarray(b.convert("RGBA")))

