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
-2 ln(FALSE_ALARM). Until the reference has its first confirmed laser fix nothing can be checked
("unchecked"), and a receiver reporting no fix for ``LOST_AFTER_S`` is "lost" (jammed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import geometry, model
from .config import Scenario
from .gnss import GnssFix

FALSE_ALARM = 1e-3
THRESHOLD = -2.0 * math.log(FALSE_ALARM)  # chi-square(2) quantile, 13.8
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
    """North, east metres of point a from point b (small offsets, along the surface)."""
    m, n = geometry.radii(lat_b)
    return np.array([(lat_a - lat_b) * (m + alt), (lon_a - lon_b) * (n + alt) * math.cos(lat_b)])


class GnssIntegrity:
    """The per-fix check and the persistence rule; one per pipeline."""

    def __init__(self, s: Scenario):
        self.s = s
        self.info = GnssState(grade=s.gnss.grade)
        v = s.gnss.grade_values()
        self.sigma2 = v.white_horizontal_m**2 + v.bias_horizontal_m**2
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
        S = P_ref_pos + self.sigma2 * np.eye(2)
        d2 = float(y @ np.linalg.solve(S, y))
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
