"""The VOR error profile: binning by bearing, a harmonic fit, and flight-inspection tolerances.

error = received radial - reference magnetic radial, where the reference is the true bearing
from the station to the filter's corrected position less the magnetic declination.

A bin's sigma combines the calibration sigma of the position (fully correlated within a bin, so
it does not average down) with the scatter of the receiver readings (which does):
sigma_bin^2 = mean(sigma_cal^2) + s^2 / n.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import CalibrationConfig

HARMONICS = (2, 4, 8)  # duantal, quadrantal, octantal
VALIDITY = ("ok", "reacquiring", "inconsistent", "bridged", "provisional")
"""A point's or bin's validity (vorcal_link.pipeline says when each applies). A bin is ok only if
every point in it is; otherwise it takes the state most of its other points had."""
FITTED = ("ok", "provisional")
"""Bins the harmonic fit and the tolerance verdict use. A provisional bin (GNSS-aided, GNSS not
yet vetted over the spoof check's rollback window) is flagged, not left out: GNSS passed its
check for every point in it."""


def wrap_deg(a):
    """To (-180, 180]."""
    return -((-np.asarray(a, float) + 180.0) % 360.0 - 180.0)


def reference_radial_deg(true_bearing_rad, declination_deg: float):
    """Magnetic radial the aircraft is on, from its true bearing (declination east-positive)."""
    return np.mod(np.degrees(true_bearing_rad) - declination_deg, 360.0)


def vor_error_deg(radial_deg, true_bearing_rad, declination_deg: float):
    return wrap_deg(np.asarray(radial_deg) - reference_radial_deg(true_bearing_rad, declination_deg))


class Profile:
    """Running error profile by bearing for one filter: O(1) per sample, bins of ``bin_deg``."""

    def __init__(self, bin_deg: float = 10.0):
        self.bin_deg = bin_deg
        self.n_bins = int(round(360.0 / bin_deg))
        self.count = np.zeros(self.n_bins, int)
        self.sum = np.zeros(self.n_bins)
        self.sum_sq = np.zeros(self.n_bins)
        self.sum_cal_var = np.zeros(self.n_bins)
        self.by_validity = np.zeros((self.n_bins, len(VALIDITY)), int)

    def bin_of(self, bearing_deg) -> np.ndarray:
        return (np.floor(np.mod(bearing_deg, 360.0) / self.bin_deg).astype(int)) % self.n_bins

    def add(self, bearing_deg, error_deg, cal_sigma_deg, validity: str = "ok") -> np.ndarray:
        """Add samples (scalars or arrays) of one ``validity``; returns their bin indices."""
        return self._accumulate(np.add, bearing_deg, error_deg, cal_sigma_deg, validity)

    def remove(self, bearing_deg, error_deg, cal_sigma_deg, validity: str = "ok") -> None:
        """Take out samples added before (the exact inverse of :meth:`add`)."""
        self._accumulate(np.subtract, bearing_deg, error_deg, cal_sigma_deg, validity)

    def _accumulate(self, op: np.ufunc, bearing_deg, error_deg, cal_sigma_deg, validity: str) -> np.ndarray:
        """The bins' running sums, moved by ``op`` (add or subtract) for each sample."""
        b = np.atleast_1d(self.bin_of(bearing_deg))
        e = np.atleast_1d(np.asarray(error_deg, float))
        c = np.atleast_1d(np.asarray(cal_sigma_deg, float))
        op.at(self.by_validity[:, VALIDITY.index(validity)], b, 1)
        op.at(self.count, b, 1)
        op.at(self.sum, b, e)
        op.at(self.sum_sq, b, e**2)
        op.at(self.sum_cal_var, b, c**2)
        return b

    @property
    def centres_deg(self) -> np.ndarray:
        return (np.arange(self.n_bins) + 0.5) * self.bin_deg

    def table(self) -> dict[str, np.ndarray]:
        """Per bin: centre, count, mean error, sigma (NaN where empty)."""
        n = np.maximum(self.count, 1)
        mean = np.where(self.count > 0, self.sum / n, np.nan)
        var = np.where(self.count > 1, (self.sum_sq - n * mean**2) / np.maximum(n - 1, 1), 0.0)
        sigma = np.sqrt(self.sum_cal_var / n + np.maximum(var, 0.0) / n)
        return {
            "bearing_deg": self.centres_deg,
            "count": self.count.copy(),
            "error_deg": mean,
            "sigma_deg": np.where(self.count > 0, sigma, np.nan),
            "scatter_deg": np.where(self.count > 1, np.sqrt(np.maximum(var, 0.0)), np.nan),
            "validity": self.validity(),
        }

    def validity(self) -> np.ndarray:
        """Per bin: ok if every point is ok (or the bin is empty), else its commonest other state."""
        bad = self.by_validity[:, 1:]
        worst = np.array(VALIDITY[1:])[np.argmax(bad, axis=1)]
        return np.where(bad.sum(axis=1) > 0, worst, "ok").astype(object)

    def filled(self) -> int:
        return int((self.count > 0).sum())


@dataclass
class HarmonicFit:
    alignment_deg: float
    amplitudes_deg: dict[int, float]
    phases_deg: dict[int, float]
    residual_rms_deg: float
    residual_max_deg: float


def harmonic_fit(bearing_deg, error_deg, weights=None) -> HarmonicFit:
    """Least-squares fit e(psi) = a0 + sum_k [a_k cos k psi + b_k sin k psi], k = 2, 4, 8.

    a0 is the alignment error; each term is reported as amplitude A_k and phase phi_k with
    e = a0 + sum A_k cos(k psi - phi_k). The residual is what bends and roughness are judged on.
    """
    psi = np.radians(np.asarray(bearing_deg, float))
    e = np.asarray(error_deg, float)
    ok = np.isfinite(e)
    psi, e = psi[ok], e[ok]
    w = np.ones_like(e) if weights is None else np.asarray(weights, float)[ok]
    cols = [np.ones_like(psi)]
    for k in HARMONICS:
        cols += [np.cos(k * psi), np.sin(k * psi)]
    X = np.stack(cols, axis=1)
    sw = np.sqrt(w)
    coef, *_ = np.linalg.lstsq(X * sw[:, None], e * sw, rcond=None)
    resid = e - X @ coef
    amps, phases = {}, {}
    for i, k in enumerate(HARMONICS):
        a, b = coef[1 + 2 * i], coef[2 + 2 * i]
        amps[k] = float(np.hypot(a, b))
        phases[k] = float(np.degrees(np.arctan2(b, a)) % 360.0)
    return HarmonicFit(float(coef[0]), amps, phases, float(np.sqrt(np.mean(resid**2))) if len(resid) else np.nan,
                       float(np.max(np.abs(resid))) if len(resid) else np.nan)


def tolerance_check(fit: HarmonicFit, table: dict[str, np.ndarray], tol: CalibrationConfig) -> dict[str, dict]:
    """Pass/fail against flight-inspection tolerances (ICAO Doc 8071 style, defaults from
    CAP 670): alignment = mean error; bends = largest departure of a bin from the alignment;
    roughness and scalloping = largest scatter of the readings about their bin mean."""
    err = table["error_deg"]
    bends = float(np.nanmax(np.abs(err - fit.alignment_deg))) if np.isfinite(err).any() else np.nan
    rough = float(np.nanmax(2 * table["scatter_deg"])) if np.isfinite(table["scatter_deg"]).any() else np.nan
    checks = {
        "alignment": (abs(fit.alignment_deg), tol.alignment_tol_deg),
        "bends": (bends, tol.bends_tol_deg),
        "roughness_scalloping": (rough, tol.roughness_tol_deg),
    }
    return {
        k: {"value_deg": v, "limit_deg": lim, "pass": bool(np.isfinite(v) and v <= lim)}
        for k, (v, lim) in checks.items()
    }


def harmonic_fit_sigma(bearing_deg, sigma_deg, fit: HarmonicFit) -> dict:
    """Upper bounds on the standard deviations of ``fit``'s alignment and k-cycle amplitudes.

    The unweighted fit is linear in the bin errors, c = L e with L the pseudo-inverse of the
    design matrix. The bins share the filter's position error, so their errors are correlated
    in ways the profile does not record; whatever the correlation,
    std(sum_i L_i e_i) <= sum_i |L_i| sigma_i (Minkowski), with equality when they are fully
    correlated. An amplitude A = hypot(a, b) moves to first order by (a da + b db) / A, bounded
    the same way by (|a| s_a + |b| s_b) / A, which is at most hypot(s_a, s_b), used when A ~ 0.
    """
    psi = np.radians(np.asarray(bearing_deg, float))
    sig = np.asarray(sigma_deg, float)
    ok = np.isfinite(sig)
    psi, sig = psi[ok], sig[ok]
    cols = [np.ones_like(psi)]
    for k in HARMONICS:
        cols += [np.cos(k * psi), np.sin(k * psi)]
    L = np.linalg.pinv(np.stack(cols, axis=1))
    bound = np.abs(L) @ sig
    amps = {}
    for i, k in enumerate(HARMONICS):
        amp, ph = fit.amplitudes_deg[k], np.radians(fit.phases_deg[k])
        sa, sb = bound[1 + 2 * i], bound[2 + 2 * i]
        if amp > 1e-9:
            amps[k] = float(abs(np.cos(ph)) * sa + abs(np.sin(ph)) * sb)  # |a|/A = |cos phi|, |b|/A = |sin phi|
        else:
            amps[k] = float(np.hypot(sa, sb))
    return {"alignment_deg": float(bound[0]), "amplitudes_deg": amps}
