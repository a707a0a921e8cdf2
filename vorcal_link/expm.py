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

:func:`expm_lower` runs the same algorithm on block lower-triangular matrices X = [[B, 0], [C, A]]
(Van Loan's) kept as their three blocks, which every step preserves: a product is
[[B B', 0], [C B' + A C', A A']], a 1-norm is the larger of the two block columns' column sums,
and the Pade solve r = (V - U)^-1 (V + U) is block forward substitution, two n x n solves where
the dense form factorises one 2n x 2n. Van Loan's B = -A^T makes every power's B block a
transpose of its A block, so a product there takes three n x n products. The same norms choose
the same order and scaling; only the cost differs, and exp(A) comes from A's powers alone, so
the (much larger) exp(-A^T) never leaks into it through pivoting.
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


class LowerBlocks:
    """A stack of block lower-triangular matrices X = [[b, 0], [c, a]], held as its blocks b (k, p, p),
    c (k, q, p) and a (k, q, q). It has what the algorithm asks of a matrix (@, +, -, a scalar *),
    each from the blocks alone: XY = [[b b', 0], [c b' + a c', a a']].

    Van Loan's matrix has b = -a^T, and then every polynomial P in it has P_b = +-P_a^T (even
    powers +, odd ones -), since (-a^T)^k = (-1)^k (a^k)^T. ``b=None`` records that relation,
    P_b = sign * P_a^T, and the b block is never computed: a product of two such (polynomials in
    the same matrix commute) is b b' = s s' (a' a)^T = s s' (a a')^T, a sum of two with one sign
    keeps it. Anything else (a sum of mixed signs, the Pade solve) works on b itself."""

    __slots__ = ("b", "c", "a", "sign")  # a plain class: the algorithm makes dozens a chunk

    def __init__(self, b: np.ndarray | None, c: np.ndarray, a: np.ndarray, sign: float = 1.0):
        self.b, self.c, self.a = b, c, a
        self.sign = sign  # b = sign * a^T where b is None

    @property
    def b_(self) -> np.ndarray:
        """The b block, formed from a where it is implied."""
        if self.b is not None:
            return self.b
        aT = self.a.swapaxes(-1, -2)
        return aT if self.sign > 0 else -aT

    def __matmul__(self, o: LowerBlocks) -> LowerBlocks:
        if self.b is None and o.b is None:
            # c b' = s' c a'^T: one product fewer, and no b b'
            cb = self.c @ o.a.swapaxes(-1, -2)
            ac = self.a @ o.c
            c = ac + cb if o.sign > 0 else ac - cb
            return LowerBlocks(None, c, self.a @ o.a, self.sign * o.sign)
        b = o.b_
        return LowerBlocks(self.b_ @ b, self.c @ b + self.a @ o.c, self.a @ o.a)

    def _plus(self, o: LowerBlocks, op: np.ufunc) -> LowerBlocks:
        """self + o or self - o (op np.add or np.subtract)."""
        c, a = op(self.c, o.c), op(self.a, o.a)
        if self.b is None and o.b is None:
            if self.sign == o.sign:
                return LowerBlocks(None, c, a, self.sign)
            # b +- b' = s a^T -+ s a'^T = s (a -+ a')^T (V -+ U's b blocks): one sum, a transposed view
            b = (np.subtract if op is np.add else np.add)(self.a, o.a).swapaxes(-1, -2)
            return LowerBlocks(b if self.sign > 0 else -b, c, a)
        return LowerBlocks(op(self.b_, o.b_), c, a)

    def __add__(self, o: LowerBlocks | int) -> LowerBlocks:
        if isinstance(o, int) and o == 0:  # sum() starts from 0
            return self
        return self._plus(o, np.add)

    __radd__ = __add__

    def __sub__(self, o: LowerBlocks) -> LowerBlocks:
        return self._plus(o, np.subtract)

    def __mul__(self, k: float) -> LowerBlocks:
        return LowerBlocks(None if self.b is None else self.b * k, self.c * k, self.a * k, self.sign)

    __rmul__ = __mul__

    def __getitem__(self, i) -> LowerBlocks:
        return LowerBlocks(None if self.b is None else self.b[i], self.c[i], self.a[i], self.sign)


def _eye(A: np.ndarray | LowerBlocks) -> np.ndarray | LowerBlocks:
    """The identity of A's shape (one matrix, broadcast over the stack)."""
    if isinstance(A, LowerBlocks):
        p, q = A.c.shape[-1], A.a.shape[-1]
        if p == q:
            return LowerBlocks(None, np.zeros((q, p)), np.eye(q))  # I = +I^T
        return LowerBlocks(np.eye(p), np.zeros((q, p)), np.eye(q))
    return np.eye(A.shape[-1])


def _norm1(A: np.ndarray | LowerBlocks) -> np.ndarray:
    """The 1-norm of each matrix of a stack: its largest column sum of magnitudes (of a block
    lower-triangular one: the first block column's sums run over b and c, the second's over a;
    the sums as products with a vector of ones, far quicker than .sum(axis=-2) on small blocks)."""
    if isinstance(A, LowerBlocks):
        absa = np.abs(A.a)
        one_q = np.ones(absa.shape[-1])
        # where b = +-a^T is implied, |b|'s column sums are |a|'s row sums
        b_sums = absa @ one_q if A.b is None else np.ones(A.b.shape[-1]) @ np.abs(A.b)
        first = b_sums + one_q @ np.abs(A.c)
        return np.maximum(first.max(axis=-1), (one_q @ absa).max(axis=-1))
    return np.abs(A).sum(axis=-2).max(axis=-1)


def _abs_power_norm(A: np.ndarray | LowerBlocks, p: int) -> np.ndarray:
    """| |A|^p |_1 of each matrix, exact (all terms are non-negative) from p products of a row of
    ones with |A|; of a block lower-triangular one: [v, w] |X| = [v |b| + w |c|, w |a|]."""
    if isinstance(A, LowerBlocks):
        q = A.c.shape[-1]
        absca = np.abs(np.concatenate([A.c, A.a], axis=-1))  # w [|c|, |a|] in one product
        absb = absca[..., q:].swapaxes(-1, -2) if A.b is None else np.abs(A.b)
        v = np.ones(A.c.shape[:-2] + (1, q))
        w = np.ones(A.a.shape[:-2] + (1, A.a.shape[-1]))
        for _ in range(p):
            wca = w @ absca
            v, w = v @ absb + wca[..., :q], wca[..., q:]
        return np.maximum(v[..., 0, :].max(axis=-1), w[..., 0, :].max(axis=-1))
    absA = np.abs(A)
    v = np.ones(A.shape[:-1])[..., None, :]
    for _ in range(p):
        v = v @ absA
    return v[..., 0, :].max(axis=-1)


def _solve(L: np.ndarray | LowerBlocks, R: np.ndarray | LowerBlocks) -> np.ndarray | LowerBlocks:
    """L^-1 R; for block lower-triangular ones by forward substitution, with n x n solves only:
    [[L11, 0], [L21, L22]]^-1 R = [[X11, 0], [L22^-1 (R21 - L21 X11), L22^-1 R22]], X11 = L11^-1 R11
    (one factorisation of L22 serves both of its right-hand sides)."""
    if isinstance(L, LowerBlocks):
        X11 = np.linalg.solve(L.b_, R.b_)
        p = X11.shape[-1]
        X2 = np.linalg.solve(L.a, np.concatenate([R.c - L.c @ X11, R.a], axis=-1))
        return LowerBlocks(X11, X2[..., :p], X2[..., p:])
    return np.linalg.solve(L, R)


def _ell(A: np.ndarray | LowerBlocks, m: int) -> int:
    """Extra halvings for r_m, the most any matrix of the stack needs: ceil(log2(alpha / u) / 2m) with
    alpha = | |A|^(2m+1) |_1 / (|c_(2m+1)| |A|_1) and u = 2^-53 (Al-Mohy and Higham, eq. 5.3)."""
    power = _abs_power_norm(A, 2 * m + 1)
    norm = _norm1(A)
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.ceil(np.log2(power / (ELL_C[m] * norm) / 2.0**-53) / (2 * m))
    value = np.where(power > 0, value, 0)
    return max(int(value.max()), 0)


def _pade(A: np.ndarray | LowerBlocks, powers: list, m: int) -> np.ndarray | LowerBlocks:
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
    return _solve(V - U, V + U)


def _expm_chunk(A: np.ndarray | LowerBlocks) -> np.ndarray | LowerBlocks:
    """Algorithm 5.1 of Al-Mohy and Higham for a few similar matrices (k, n, n) at once: one order
    and one scaling, the ones the most demanding of them needs, serve them all. Dense or in
    blocks, the same steps: the same norms choose the same order and scaling."""
    eye = _eye(A)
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
    s += _ell(A * 2.0**-s, 13)
    h = 2.0**-s  # a power of two: scaling the powers by h^k is exact
    E = _pade(A * h, [eye, A2 * h**2, A4 * h**4, A6 * h**6], 13)
    for _ in range(s):
        E = E @ E
    return E


# matrices per batch: 64 of 40 x 40 stay in cache (the nominal sortie's 1110 steps: 0.09 s, 0.16 s as one stack);
# expm_lower takes the same batches, so that it makes the same choices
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


def expm_lower(b: np.ndarray | None, c: np.ndarray, a: np.ndarray
               ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """exp(X) of block lower-triangular X = [[b, 0], [c, a]] (or a stack of them, with leading axes
    that broadcast), returned as its blocks (E_b, E_c, E_a): exp(X) is block lower triangular too,
    with E_b = exp(b) and E_a = exp(a). The algorithm of :func:`expm` step for step, each step on
    the blocks, so it never forms a (p + q) x (p + q) product or solve.

    ``b=None`` is Van Loan's b = -a^T, which makes every power's b block a transpose of its a
    block (:class:`LowerBlocks`); its E_b = exp(-a^T) = exp(a)^-T is then not returned (None)."""
    c, a = np.asarray(c, float), np.asarray(a, float)
    b = None if b is None else np.asarray(b, float)
    if a.ndim < 2 or c.ndim < 2 or (b is not None and b.ndim < 2):
        raise ValueError("expm_lower needs blocks b (p, p), c (q, p), a (q, q) (or stacks of them)")
    q = a.shape[-1]
    p = q if b is None else b.shape[-1]
    if a.shape[-2:] != (q, q) or c.shape[-2:] != (q, p) or (b is not None and b.shape[-2:] != (p, p)):
        shapes = ", ".join(str(x.shape) for x in (b, c, a) if x is not None)
        raise ValueError(f"expm_lower needs blocks b (p, p), c (q, p), a (q, q), got {shapes}")
    if not all(np.isfinite(x).all() for x in (b, c, a) if x is not None):
        raise ValueError("expm of a matrix with a non-finite entry")
    stack = np.broadcast_shapes(*(x.shape[:-2] for x in (b, c, a) if x is not None))

    def flat(x: np.ndarray) -> np.ndarray:
        x = x if x.shape[:-2] == stack else np.broadcast_to(x, stack + x.shape[-2:])
        return x.reshape((-1,) + x.shape[-2:])

    X = LowerBlocks(None if b is None else flat(b), flat(c), flat(a), -1.0)
    out = [None if b is None else np.empty_like(X.b), np.empty_like(X.c), np.empty_like(X.a)]
    for i in range(0, len(X.a), CHUNK):
        E = _expm_chunk(X[i:i + CHUNK])
        if b is not None:
            out[0][i:i + CHUNK] = E.b
        out[1][i:i + CHUNK], out[2][i:i + CHUNK] = E.c, E.a
    return tuple(None if x is None else x.reshape(stack + x.shape[-2:]) for x in out)
