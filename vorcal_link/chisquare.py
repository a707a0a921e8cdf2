"""The chi-square quantile, in the standard library and numpy: scipy.special without its import.

The innovation gates and the Monte Carlo's NEES bounds and divergence test need only
chi2.isf. Importing scipy.special for it costs about 0.07 s of CPU (on top of scipy.linalg,
which the model needs), a tenth of a whole 1000-run Monte Carlo. tests/test_chisquare.py
checks it against scipy's chdtri.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np


def _log_front(a: float, x: float) -> float:
    """log(x^a e^-x / Gamma(a)). For large a its three terms are near 1e6 and cancel to a few
    units, so from a = 100 they are regrouped around x = a (1 + u): a (log(1 + u) - u) + log(a / 2 pi) / 2
    less Stirling's correction 1/(12 a) - 1/(360 a^3) + 1/(1260 a^5) of log Gamma(a)."""
    if a < 100.0:  # where the next term of the series, 1/(1680 a^7), is below 1e-17
        return a * math.log(x) - x - math.lgamma(a)
    u = (x - a) / a
    stirling = 1.0 / (12.0 * a) - 1.0 / (360.0 * a**3) + 1.0 / (1260.0 * a**5)
    return a * (math.log1p(u) - u) + 0.5 * math.log(a / (2.0 * math.pi)) - stirling


def _gamma_pq(a: float, x: float) -> tuple[float, float]:
    """The regularised incomplete gamma functions (P, Q) = (lower, upper), P + Q = 1: P from
    its power series up to three standard deviations above the mean a, beyond that Q from its
    continued fraction (modified Lentz), each to 1e-16, and the other as one minus it (so a
    small upper tail, where the fraction converges fast, is never a difference)."""
    if x <= 0.0:
        return 0.0, 1.0
    front = math.exp(_log_front(a, x))
    if x < a + 1.0 + 3.0 * math.sqrt(a):  # where the continued fraction would converge slowly
        # sum_k x^k / ((a+1)...(a+k)), its terms as one cumulative product, lengthened until
        # the last is negligible (about 10 sqrt(a) terms: a is up to runs x states in the NEES)
        count = 32 + int(12.0 * math.sqrt(a))
        while True:
            terms = np.cumprod(x / (a + np.arange(1.0, count + 1.0)))
            if terms[-1] < 1e-17:
                break
            count *= 2
        p = float((1.0 + terms.sum()) / a) * front
        return p, 1.0 - p
    tiny = 1e-300
    b = x + 1.0 - a
    c, d = 1.0 / tiny, 1.0 / b
    h = d
    for i in range(1, 100000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        h *= d * c
        if abs(d * c - 1.0) < 1e-16:
            break
    q = front * h
    return 1.0 - q, q


@lru_cache(maxsize=256)
def chi2_isf(q: float, dof: float) -> float:
    """The x that a chi-square variable with ``dof`` degrees of freedom exceeds with probability
    ``q`` (scipy's ``chdtri(dof, q)``, ``chi2.isf(q, dof)``).

    Newton's method on the smaller tail, Q(dof/2, x/2) = q or P(dof/2, x/2) = 1 - q, with the
    chi-square density as its slope, from the Wilson-Hilferty approximation; a step that would
    leave (0, inf) is halved; stopped at a relative step of 1e-15."""
    if not 0.0 <= q <= 1.0:
        return math.nan
    if q == 0.0:
        return math.inf
    if q == 1.0:
        return 0.0
    if dof == 2:  # the exponential distribution: closed form
        return -2.0 * math.log(q)
    a = 0.5 * dof
    upper = q < 0.5
    z = _normal_isf(q)
    x = dof * max(1.0 - 2.0 / (9.0 * dof) + z * math.sqrt(2.0 / (9.0 * dof)), 0.05) ** 3
    log_norm = -math.lgamma(a) - a * math.log(2.0)
    for _ in range(200):
        p_x, q_x = _gamma_pq(a, 0.5 * x)
        density = math.exp(log_norm + (a - 1.0) * math.log(x) - 0.5 * x)
        step = (q - q_x) / density if upper else (p_x - (1.0 - q)) / density
        new = x - step
        while new <= 0.0:
            step *= 0.5
            new = x - step
        if abs(new - x) <= 1e-15 * x:
            return new
        x = new
    return x


def _normal_isf(q: float) -> float:
    """The standard normal's inverse survival function (the starting guess only)."""
    from statistics import NormalDist

    return NormalDist().inv_cdf(1.0 - q) if 0.0 < q < 1.0 else 0.0
