"""GNSS integrity: is a GNSS fix consistent with the laser + resolver + INS solution?

A spoofer drags the reported position away slowly, so a filter that uses GNSS follows it and
cannot tell. The check therefore runs against a *reference* filter that never uses GNSS (a
laser-only design; the paper's 20-state filter by default). For a fix r_g (north, east) and the
reference's corrected position r_ref with covariance P_ref at the fix's instant:

    y  = r_g - r_ref                               (2,)  horizontal, metres
    S  = P_ref + (sigma_white^2 + sigma_bias^2) I   the GNSS error of the scenario's grade
    d2 = y^T S^-1 y  ~  chi-square(2) while GNSS is honest

A fix with d2 above the chi-square(2) quantile of ``1 - FALSE_ALARM`` is not used; ``PERSIST``
such fixes in a row mean GNSS is spoofed (or broken), and GNSS is then excluded from every filter
for the rest of the sortie. For two degrees of freedom the quantile has a closed form,
-2 ln(FALSE_ALARM).

Successive fixes are not independent tests: the reference moves only at laser shots (30 s) and
the receiver bias has a 300 s correlation time, so a d2 over the threshold usually stays over
for many fixes, and "PERSIST in a row" guards against a single wild fix, not against chance. The
false-alarm probability therefore counts per laser interval, about 37 of them in two circuits:
at 1e-3 per fix a seeded Monte Carlo (``sim.spoof``) excluded honest GNSS on 3 of 100 sorties.
At 1e-5 a chi-square(2) reference would give about 4e-4 per sortie; the same Monte Carlo
excluded it on 1 of 100, 80 s in, while the reference had only three shots (its error is least
Gaussian then), and the 200 m spoof is still caught within 3 laser shots of exceeding 3 sigma
(docs/beyond/report.md). Until the reference has its first confirmed laser fix nothing can be
checked ("unchecked"), and a receiver reporting no fix for ``LOST_AFTER_S`` is "lost" (jammed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import geometry, model
from .config import Scenario
from .estimator import ErrorStateFilter
from .gnss import GnssFix

FALSE_ALARM = 1e-5
THRESHOLD = -2.0 * math.log(FALSE_ALARM)  # chi-square(2) quantile, 23.0
PERSIST = 3
LOST_AFTER_S = 5.0


@dataclass
class GnssState:
    """What the dashboard, the status line and the report say about GNSS."""

    state: str = "none"  # none, unchecked, ok, suspect, lost, excluded
    grade: str = ""
    source: str = ""
    fixes: int = 0
    used: int = 0
    rejected: int = 0
    last_d2: float | None = None
    last_offset_m: float | None = None  # |y|: fix against the laser-INS solution
    h_acc_m: float | None = None
    detected_t: float | None = None
    spoof_start_t: float | None = None  # aircraft time, known only in simulation
    events: list[str] = field(default_factory=list)
    # per GNSS-aided filter, after a detection: what of its profile the laser-only one replaced
    replaced: dict[str, dict] = field(default_factory=dict)

    @property
    def detection_delay_s(self) -> float | None:
        if self.detected_t is None or self.spoof_start_t is None:
            return None
        return self.detected_t - self.spoof_start_t

    def as_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k != "events"}
        d["detection_delay_s"] = self.detection_delay_s
        return d


def horizontal_offset(lat_a, lon_a, lat_b, lon_b, alt) -> np.ndarray:
    """North, east metres (..., 2) of point a from point b (small offsets, along the surface)."""
    m, n = geometry.radii(lat_b)
    return np.stack([(lat_a - lat_b) * (m + alt), (lon_a - lon_b) * (n + alt) * np.cos(lat_b)], axis=-1)


def disagreement(y: np.ndarray, P_ref_pos: np.ndarray, sigma2: float) -> np.ndarray:
    """d2 = y^T (P_ref + sigma2 I)^-1 y for offsets y (..., 2) and reference position
    covariances P_ref_pos (..., 2, 2): chi-square(2) while GNSS is honest."""
    S = P_ref_pos + sigma2 * np.eye(2)
    return np.einsum("...i,...i->...", y, np.linalg.solve(S, y[..., None])[..., 0])


def gnss_variance(s: Scenario) -> float:
    """Horizontal GNSS error variance per axis the check allows: white plus bias of the grade."""
    v = s.gnss.grade_values()
    return v.white_horizontal_m**2 + v.bias_horizontal_m**2


def adopt_reference(f: ErrorStateFilter, ref: ErrorStateFilter, s: Scenario, runs: np.ndarray) -> None:
    """A GNSS-aided filter ``f`` takes the laser-only reference's estimate and covariance on the
    states they share, for ``runs`` (bool (runs,)); its other states (the GNSS bias) go back to
    their prior, uncorrelated. What follows a detected spoof: nothing GNSS taught is kept."""
    f.flush()
    ref.flush()
    names_ref = [ref.space.names[i] for i in ref.index]
    names = [f.space.names[i] for i in f.index]
    common = [(i, names_ref.index(nm)) for i, nm in enumerate(names) if nm in names_ref]
    ia, ib = np.array([a for a, _ in common]), np.array([b for _, b in common])
    P0 = np.diag(np.diagonal(model.initial_covariance(s)[np.ix_(f.index, f.index)]))
    x = np.zeros((int(runs.sum()), len(names)))
    P = np.broadcast_to(P0, (len(x),) + P0.shape).copy()
    x[:, ia] = ref.x[runs][:, ib]
    P[:, ia[:, None], ia[None, :]] = ref.P[runs][:, ib[:, None], ib[None, :]]
    f.x[runs], f.P[runs] = x, P


class GnssIntegrity:
    """The per-fix check and the persistence rule; one per pipeline."""

    def __init__(self, s: Scenario):
        self.s = s
        self.info = GnssState(grade=s.gnss.grade)
        self.sigma2 = gnss_variance(s)
        self.streak = 0
        self.last_fix_t: float | None = None

    @property
    def excluded(self) -> bool:
        return self.info.state == "excluded"

    def check(self, fix: GnssFix, x_ref: np.ndarray, P_ref_pos: np.ndarray, confirmed: bool,
              ins_lat: float, ins_lon: float, alt: float) -> tuple[bool, tuple[str, str] | None]:
        """Test one fix against the reference (full state ``x_ref``, position covariance
        ``P_ref_pos`` (2, 2), at INS position ``ins_*``). Returns (use the fix, notice as
        (level, text) or None)."""
        info = self.info
        info.fixes += 1
        info.source = fix.source
        info.h_acc_m = fix.h_acc
        notice = None
        if info.state == "lost":
            notice = ("info", f"GNSS fix back after {fix.t - self.last_fix_t:.0f} s")
        self.last_fix_t = fix.t
        if self.excluded:
            return False, None
        if not confirmed:
            info.state = "unchecked"
            return True, notice
        clat, clon, _ = model.corrected_position(x_ref[None], np.array([ins_lat]), np.array([ins_lon]),
                                                 np.array([alt]))
        y = horizontal_offset(fix.lat, fix.lon, float(clat[0]), float(clon[0]), alt)
        d2 = float(disagreement(y, P_ref_pos, self.sigma2))
        info.last_d2, info.last_offset_m = d2, float(np.hypot(*y))
        if d2 <= THRESHOLD:
            self.streak = 0
            info.state = "ok"
            info.used += 1
            return True, notice
        self.streak += 1
        info.rejected += 1
        if self.streak < PERSIST:
            info.state = "suspect"
            return False, notice
        info.state = "excluded"
        info.detected_t = fix.t
        text = (f"GNSS disagrees with laser + INS ({info.last_offset_m:.0f} m, chi2 {d2:.0f} > {THRESHOLD:.1f}, "
                f"{PERSIST} fixes in a row): GNSS excluded from every filter; the calibration goes on with the laser")
        if info.detection_delay_s is not None:
            text += f"; detected {info.detection_delay_s:.0f} s after the simulated spoof started"
        info.events.append(text)
        return False, ("error", text)

    def tick(self, t: float) -> str | None:
        """Called as time advances: a receiver silent or without a fix for LOST_AFTER_S is lost."""
        if self.last_fix_t is None or self.excluded or self.info.state == "lost":
            return None
        if t - self.last_fix_t > LOST_AFTER_S:
            self.info.state = "lost"
            text = f"GNSS lost: no fix for {t - self.last_fix_t:.0f} s (jammed or masked)"
            self.info.events.append(text)
            return text
        return None
