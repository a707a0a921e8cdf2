"""The matrix exponential of a stack of matrices, in numpy: scaling and squaring with Pade.

exp(A) = exp(A / 2^s)^(2^s), and exp(B) for a small B is its diagonal Pade approximant
r_m(B) = q_m(B)^-1 p_m(B) with q_m(B) = p_m(-B). The order m in 3, 5, 7, 9, 13 and the scaling s
follow Al-Mohy and Higham, "A new scaling and squaring algorithm for the matrix exponential",
SIAM J. Matrix Anal. Appl. 31(3), 2009 (Algorithm 5.1): r_m is used when
alpha = max(|A^p|^(1/p), |A^(p+1)|^(1/(p+1))) (1-norms) is below theta_m, which keeps the
backward error below double precision's unit round-off, and ell() adds halvings where |A|'s
powers say rounding could spoil that bound. alpha is often far below |A|: for the Van Loan
matrices of the INS model |A| is about 12 and alpha about 0.25, so they need order 5 and no
squaring where the 2005 method took order 13 and two squarings. Where the algorithm estimates
a power's norm, this module bounds it by products of the norms it has (|A^6| <= |A^4| |A^2|),
which can only raise the order or the scaling.

It stands in for scipy.linalg.expm (the same algorithm) to avoid importing scipy.linalg, about
0.2 s at every start of a command that discretises; tests/test_expm.py checks the two agree.
"""

from __future__ import annotations

import numpy as np

THETA = {3: 1.495585217958292e-2, 5: 2.539398330063230e-1, 7: 9.504178996162932e-1,
         9: 2.097847961257068e0, 13: 4.25}

# 1 / |c_(2m+1)|, the leading coefficient of the Pade error series (Higham 2005, eqs. 2.2, 2.6)
ELL_C = {3: 100800.0, 5: 10059033600.0, 7: 4487938430976000.0, 9: 5914384781877411840000.0,
         13: 113250775606021113483283660800000000.0}

PADE = {
    3: (120.0, 60.0, 12.0, 1.0),
    5: (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0),
    7: (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
    9: (17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0, 2162160.0, 110880.0,
        3960.0, 90.0, 1.0),
    13: (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
         129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
         40840800.0, 960960.0, 16380.0, 182.0, 1.0),
}


def _norm1(A: np.ndarray) -> np.ndarray:
    """The 1-norm of each matrix of a stack: its largest column sum of magnitudes."""
    return np.abs(A).sum(axis=-2).max(axis=-1)


def _ell(A: np.ndarray, m: int) -> int:
    """Extra halvings for r_m, the most any matrix of the stack needs: ceil(log2(alpha / u) / 2m) with
    alpha = | |A|^(2m+1) |_1 / (|c_(2m+1)| |A|_1) and u = 2^-53 (Al-Mohy and Higham, eq. 5.3).
    The norm of the non-negative power is exact from 2m+1 products of a row of ones with |A|."""
    absA = np.abs(A)
    v = np.ones(A.shape[:-1])[..., None, :]
    for _ in range(2 * m + 1):
        v = v @ absA
    power = v[..., 0, :].max(axis=-1)
    norm = _norm1(A)
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.ceil(np.log2(power / (ELL_C[m] * norm) / 2.0**-53) / (2 * m))
    value = np.where(power > 0, value, 0)
    return max(int(value.max()), 0)


def _pade(A: np.ndarray, powers: list[np.ndarray], m: int) -> np.ndarray:
    """r_m(A) for a stack from its even powers [I, A^2, A^4, A^6]: U holds the odd terms, V the
    even ones, r_m = (V - U)^-1 (V + U). Order 13 nests its sums to need no power above A^6."""
    b = PADE[m]
    if m == 13:
        eye, A2, A4, A6 = powers
        U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * eye)
        V = A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * eye
    else:
        powers = powers[:(m + 1) // 2]
        if m == 9:
            powers.append(powers[2] @ powers[2])  # A^8
        U = A @ sum(b[2 * j + 1] * P for j, P in enumerate(powers))
        V = sum(b[2 * j] * P for j, P in enumerate(powers))
    return np.linalg.solve(V - U, V + U)


def _expm_chunk(A: np.ndarray) -> np.ndarray:
    """Algorithm 5.1 of Al-Mohy and Higham for a few similar matrices (k, n, n) at once: one order
    and one scaling, the ones the most demanding of them needs, serve them all."""
    eye = np.eye(A.shape[-1])
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    n4, n6 = float(_norm1(A4).max()), float(_norm1(A6).max())
    d4, d6 = n4 ** 0.25, n6 ** (1 / 6)
    powers = [eye, A2, A4, A6]
    for m in (3, 5):
        if max(d4, d6) < THETA[m] and _ell(A, m) == 0:
            return _pade(A, powers, m)
    d8 = d4  # |A^8| <= |A^4|^2, a bound where the algorithm estimates
    for m in (7, 9):
        if max(d6, d8) < THETA[m] and _ell(A, m) == 0:
            return _pade(A, powers, m)
    # order 13: the exact d8 and d10 (two more products) choose the least scaling, and every
    # halving saved is a squaring that does not amplify rounding
    d8 = float(_norm1(A4 @ A4).max()) ** (1 / 8)
    d10 = float(_norm1(A4 @ A6).max()) ** (1 / 10)
    eta = min(max(d6, d8), max(d8, d10))
    s = max(int(np.ceil(np.log2(eta / THETA[13]))), 0) if eta > 0 else 0
    s += _ell(A / 2.0**s, 13)
    h = 2.0**-s  # a power of two: scaling the powers by h^k is exact
    E = _pade(A * h, [eye, A2 * h**2, A4 * h**4, A6 * h**6], 13)
    for _ in range(s):
        E = E @ E
    return E


# matrices per batch: 64 of 40 x 40 stay in cache (the nominal sortie's 1110 steps: 0.09 s, 0.16 s as one stack)
CHUNK = 64


def expm(A: np.ndarray) -> np.ndarray:
    """exp(A) of a square matrix or a stack (..., n, n), in chunks of neighbours along the stack
    (a sortie's step matrices change slowly, so neighbours need the same order and scaling)."""
    A = np.asarray(A, float)
    if A.ndim < 2 or A.shape[-1] != A.shape[-2]:
        raise ValueError(f"expm needs square matrices, got shape {A.shape}")
    if not np.isfinite(A).all():
        raise ValueError("expm of a matrix with a non-finite entry")
    flat = A.reshape((-1,) + A.shape[-2:])
    out = np.empty_like(flat)
    for i in range(0, len(flat), CHUNK):
        out[i:i + CHUNK] = _expm_chunk(flat[i:i + CHUNK])
    return out.reshape(A.shape)
