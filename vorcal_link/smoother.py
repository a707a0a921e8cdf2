"""Fixed-interval (Rauch-Tung-Striebel) smoothing of a filter's history, stored compactly.

The forward pass keeps, per recorded instant i, only what the backward pass cannot recompute:
the time and the INS kinematics of each propagation segment that led to i (lat, v_n, v_e, f_n,
f_e, dt: six numbers instead of two n x n matrices); and the filtered estimate x_i with the
upper triangle of P_i only where something other than propagation changed them (an update, a
re-opened covariance: an "anchor"). The most recent ``RECENT_SEGMENTS`` segments also keep the
Phi, Qd the forward pass used (a bounded cache: a sortie up to about an hour long is smoothed
without discretising again, a longer one rebuilds only what fell out). Between anchors (a
laser shot every 30 s, one record per 1 s step) the backward pass propagates the anchor forward
again, x_i = Phi_i x_i-1 and P_i = Phi_i P_i-1 Phi_i^T + Q_i, with each older step's Phi, Qd
rebuilt by the filter's own process model a chunk at a time (what the forward pass did, to
rounding), and runs

    P-_{i+1} = Phi_{i+1} P_i Phi_{i+1}^T + Q_{i+1}
    C_i = P_i Phi_{i+1}^T (P-_{i+1})^-1
    xs_i = x_i + C_i (xs_{i+1} - Phi_{i+1} x_i)
    Ps_i = P_i + C_i (Ps_{i+1} - P-_{i+1}) C_i^T

from the last record back (the same recursion as filterpy's ``rts_smoother``, which a test
checks it against). Memory: one double per record and seven per segment, plus
(n(n+1)/2 + n) doubles per anchor (1.8 kB for 20 states): an hour of 1 s steps with a shot
every 30 s costs about 0.5 MB per filter, not the 7 MB of keeping every P.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from . import kalman, model
from .config import Scenario
from .estimator import system_matrix_for
from .filters import FilterDesign, ProcessConstants, process_constants, process_model

CHUNK = 512
"""Rows per storage block, and steps per block of the backward pass (bounds its temporaries)."""

RECENT_SEGMENTS = 4096
"""Segments whose forward Phi, Qd are kept for the backward pass: about an hour of 1 s steps,
26 MB for 20 states (the filters that share a process model share the arrays)."""


class Rows:
    """A growable 2-D float array kept in fixed blocks: appending never copies what is stored."""

    def __init__(self, width: int, block: int = CHUNK):
        self.width, self.block = width, block
        self._blocks: list[np.ndarray] = []
        self.n = 0

    def append(self, row) -> None:
        j = self.n % self.block
        if j == 0:
            self._blocks.append(np.empty((self.block, self.width)))
        self._blocks[-1][j] = row
        self.n += 1

    def extend(self, rows: np.ndarray) -> None:
        """Append many rows (k, width) at once."""
        i = 0
        while i < len(rows):
            j = self.n % self.block
            if j == 0:
                self._blocks.append(np.empty((self.block, self.width)))
            k = min(self.block - j, len(rows) - i)
            self._blocks[-1][j:j + k] = rows[i:i + k]
            self.n += k
            i += k

    def __len__(self) -> int:
        return self.n

    def get(self, lo: int, hi: int) -> np.ndarray:
        """Rows lo..hi-1 as one array (a copy only of the blocks it spans)."""
        if hi <= lo:
            return np.empty((0, self.width))
        b0, b1 = lo // self.block, (hi - 1) // self.block
        parts = np.concatenate(self._blocks[b0:b1 + 1]) if b1 > b0 else self._blocks[b0]
        return parts[lo - b0 * self.block:hi - b0 * self.block]

    def all(self) -> np.ndarray:
        return self.get(0, self.n)


class History:
    """What one filter needs kept for smoothing (see the module docstring)."""

    def __init__(self, s: Scenario, design: FilterDesign):
        self.s, self.design = s, design
        self.process: ProcessConstants = process_constants(s, design)
        self.n = len(self.process.keep)
        self.triu = np.triu_indices(self.n)
        self.t = Rows(1)
        self.x = Rows(self.n)  # per anchor
        self.P = Rows(len(self.triu[0]))  # per anchor
        self.anchors = Rows(1)  # record index of each anchor
        self.segments = Rows(7)  # record index it leads to, lat, v_n, v_e, f_n, f_e, dt
        self.breaks: set[int] = set()  # records no transition leads to (the filter re-acquired)
        self.recent: deque[tuple[np.ndarray, np.ndarray] | None] = deque(maxlen=RECENT_SEGMENTS)
        self._revision: object = None

    def __len__(self) -> int:
        return len(self.t)

    def add_segment(self, lat: float, v_n: float, v_e: float, f_n: float, f_e: float, dt: float,
                    steps: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """A propagation over ``dt`` with these INS kinematics, towards the next record;
        ``steps`` is its (Phi, Qd) as the forward pass applied them, if the caller has them."""
        self.segments.append((len(self.t), lat, v_n, v_e, f_n, f_e, dt))
        self.recent.append(steps)

    def add_break(self) -> None:
        """The next record is not linked to the one before (a gap the filter re-acquired across):
        its step is Phi = 0 with the record's own covariance as noise, so the RTS gain into it
        is zero and nothing is smoothed across."""
        self.breaks.add(len(self.t))

    def add_state(self, t: float, x: np.ndarray, P: np.ndarray, revision: object = None) -> None:
        """Record the filter at ``t``. ``revision`` is the filter's count of changes other than
        propagation (:attr:`ErrorStateFilter.revision`): the same as at the last record means
        x and P are that record's propagated, so only ``t`` is kept (None: always kept)."""
        i = len(self.t)
        self.t.append(t)
        if revision is None or revision != self._revision or i == 0 or i in self.breaks:
            self.anchors.append((i,))
            self.x.append(x)
            self.P.append(P[self.triu])
        self._revision = revision

    def _unpack(self, tri: np.ndarray) -> np.ndarray:
        P = np.zeros((len(tri), self.n, self.n))
        P[:, self.triu[0], self.triu[1]] = tri
        P[:, self.triu[1], self.triu[0]] = tri
        return P

    def _anchor_at_or_before(self, i: int) -> int:
        """Position in the anchor rows of the last anchor at or before record i."""
        return int(np.searchsorted(self.anchors.all()[:, 0], i, side="right")) - 1

    def covariances(self, lo: int, hi: int) -> np.ndarray:
        """P_lo .. P_hi-1 as full (k, n, n) matrices."""
        return self.states(lo, hi)[1]

    def states(self, lo: int, hi: int, steps: tuple[np.ndarray, np.ndarray] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """x_j (k, n) and P_j (k, n, n) for records j = lo .. hi-1: anchors as stored, the others
        propagated on from the anchor before them. ``steps``, if given, are :meth:`steps` (lo+1,
        hi) (the backward pass has them already)."""
        k = hi - lo
        x, P = np.empty((k, self.n)), np.empty((k, self.n, self.n))
        if k <= 0:
            return x, P
        a = self._anchor_at_or_before(lo)
        anchors = self.anchors.all()[:, 0].astype(int)
        ia = anchors[a]
        x_j = self.x.get(a, a + 1)
        P_j = self._unpack(self.P.get(a, a + 1))
        if ia < lo:  # carry the anchor to lo first
            Phi0, Q0 = self.steps(ia + 1, lo + 1)
            for m in range(lo - ia):
                j = ia + 1 + m
                x_j, P_j = self._next(j, x_j, P_j, Phi0[m], Q0[m], anchors)
        x[0], P[0] = x_j[0], P_j[0]
        Phi, Q = self.steps(lo + 1, hi) if steps is None else steps
        for m in range(1, k):
            x_j, P_j = self._next(lo + m, x_j, P_j, Phi[m - 1], Q[m - 1], anchors)
            x[m], P[m] = x_j[0], P_j[0]
        return x, P

    def _next(self, j: int, x: np.ndarray, P: np.ndarray, Phi: np.ndarray, Q: np.ndarray, anchors: np.ndarray):
        """Record j from record j-1: stored if it is an anchor, else the prediction."""
        a = int(np.searchsorted(anchors, j))
        if a < len(anchors) and anchors[a] == j:
            return self.x.get(a, a + 1), self._unpack(self.P.get(a, a + 1))
        return kalman.predict(x, P, Phi, Q)

    def steps(self, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
        """Phi_j, Qd_j (k, n, n) for records j = lo .. hi-1: the transition from record j-1 to j,
        rebuilt from the stored segments exactly as the forward pass built it."""
        seg, first = self._segments_for(lo, hi)
        k = hi - lo
        Phi = np.broadcast_to(np.eye(self.n), (k, self.n, self.n)).copy()
        Q = np.zeros((k, self.n, self.n))
        if not len(seg):
            return self._break(Phi, Q, lo, hi)
        P_seg, Q_seg = self._segment_steps(seg, first)
        j = seg[:, 0].astype(int) - lo
        counts = np.bincount(j, minlength=k)
        single = counts[j] == 1
        Phi[j[single]], Q[j[single]] = P_seg[single], Q_seg[single]
        for m in np.flatnonzero(~single):  # several segments to one record: compose in order
            Phi[j[m]] = P_seg[m] @ Phi[j[m]]
            Q[j[m]] = P_seg[m] @ Q[j[m]] @ P_seg[m].T + Q_seg[m]
        return self._break(Phi, Q, lo, hi)

    def _break(self, Phi: np.ndarray, Q: np.ndarray, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
        for b in self.breaks:
            if lo <= b < hi:  # a break is always an anchor: its P is stored
                a = self._anchor_at_or_before(b)
                Phi[b - lo], Q[b - lo] = 0.0, self._unpack(self.P.get(a, a + 1))[0]
        return Phi, Q

    def _segments_for(self, lo: int, hi: int) -> tuple[np.ndarray, int]:
        """The segments leading to records lo .. hi-1, and the position of the first of them."""
        seg = self.segments.all()
        if not len(seg):
            return seg, 0
        a, b = np.searchsorted(seg[:, 0], [lo, hi], side="left")
        return seg[a:b], int(a)

    def _segment_steps(self, seg: np.ndarray, first: int) -> tuple[np.ndarray, np.ndarray]:
        """Phi, Qd of segments first .. first+len(seg)-1: the forward pass's own where they are
        still in :attr:`recent`, the rest rebuilt from their kinematics."""
        k = len(seg)
        start = len(self.segments) - len(self.recent)  # the position of recent[0]
        kept = [self.recent[p - start] if p >= start else None for p in range(first, first + k)]
        missing = [m for m, st in enumerate(kept) if st is None]
        if not missing:
            return np.array([st[0] for st in kept]), np.array([st[1] for st in kept])
        Phi, Q = np.empty((k, self.n, self.n)), np.empty((k, self.n, self.n))
        Phi[missing], Q[missing] = discretize_segments(self.s, self.design, seg[missing, 1:], self.process)
        for m, st in enumerate(kept):
            if st is not None:
                Phi[m], Q[m] = st
        return Phi, Q

    def smooth(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """RTS over the whole history: times (K,), smoothed x (K, n) and the smoothed covariance
        of the first four states, position and velocity errors (K, 4, 4)."""
        return smooth_together([self])[0]

    def _raw_steps(self, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`steps` before the breaks are applied (what histories with the same process
        model and the same segments have in common)."""
        breaks, self.breaks = self.breaks, set()
        try:
            return self.steps(lo, hi)
        finally:
            self.breaks = breaks

    def share_key(self) -> tuple:
        """Histories with equal keys rebuild the same Phi, Qd for every chunk."""
        return process_key(self.process), len(self), self.segments.all().tobytes()

    def _backward(self):
        """The RTS recursion as a generator: it yields each chunk's (lo, hi) and is sent that
        chunk's :meth:`_raw_steps`; it returns (t, xs, Ps4) (see :meth:`smooth`)."""
        K = len(self)
        t = self.t.all()[:, 0].copy()
        xs = np.empty((K, self.n))
        Ps4 = np.empty((K, 4, 4))
        if K == 0:
            return t, xs, Ps4
        x_last, P_last = self.states(K - 1, K)
        xs[K - 1] = x_last[0]
        Ps_next = P_last[0]
        Ps4[K - 1] = Ps_next[:4, :4]
        hi = K - 1  # records lo..hi-1 are smoothed from record hi
        while hi > 0:
            lo = max(0, hi - CHUNK)
            Phi, Q = yield lo + 1, hi + 1  # Phi[m] takes record lo+m to lo+m+1
            if any(lo + 1 <= b < hi + 1 for b in self.breaks):  # shared arrays: break a copy
                Phi, Q = self._break(Phi.copy(), Q.copy(), lo + 1, hi + 1)
            x, P = self.states(lo, hi, (Phi[:-1], Q[:-1]))
            PhiP = Phi @ P
            P_pred = PhiP @ np.swapaxes(Phi, -1, -2) + Q
            C = gains(P_pred, PhiP)
            x_pred = np.einsum("kij,kj->ki", Phi, x)
            x_next = xs[hi]
            for m in range(hi - lo - 1, -1, -1):
                i = lo + m
                x_next = x[m] + C[m] @ (x_next - x_pred[m])
                Ps_next = P[m] + C[m] @ (Ps_next - P_pred[m]) @ C[m].T
                xs[i] = x_next
                Ps4[i] = Ps_next[:4, :4]
            hi = lo
        return t, xs, Ps4


def process_key(c: ProcessConstants) -> bytes:
    """Filters with equal keys have the same Phi and Qd for the same A and dt."""
    return b"|".join(np.ascontiguousarray(a).tobytes() for a in (c.keep, c.dropped, c.Qc, c.q_eq))


def smooth_together(histories: list[History]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """:meth:`History.smooth` of each history, run side by side a chunk at a time: histories
    with the same process model and the same segments (the shipped filters, recorded in step)
    rebuild each chunk's Phi, Qd once between them."""
    out: list = [None] * len(histories)
    keys = [h.share_key() if isinstance(h, History) else None for h in histories]
    running = {}
    for i, h in enumerate(histories):
        if keys[i] is None:  # another kind of history (a test's reference): its own smooth
            out[i] = h.smooth()
            continue
        g = h._backward()
        try:
            running[i] = (g, next(g))
        except StopIteration as done:
            out[i] = done.value
    while running:
        chunk_steps: dict = {}
        for i, (g, span) in list(running.items()):
            key = (keys[i], span)
            if key not in chunk_steps:
                chunk_steps[key] = histories[i]._raw_steps(*span)
            try:
                running[i] = (g, g.send(chunk_steps[key]))
            except StopIteration as done:
                out[i] = done.value
                del running[i]
    return out


def gains(P_pred: np.ndarray, PhiP: np.ndarray) -> np.ndarray:
    """C = P Phi^T (P-)^-1 = ((P-)^-1 Phi P)^T, both covariances symmetric.

    The states span 3 km to 1e-8 rad/s, so P- has a condition number near 1e23 and a plain
    inverse (or LU solve) of it loses most digits. Solving with the correlation matrix
    W P- W, W = diag(P-)^-1/2, instead is exact algebra and well conditioned.
    """
    w = 1.0 / np.sqrt(np.diagonal(P_pred, axis1=-2, axis2=-1))
    corr = w[..., :, None] * P_pred * w[..., None, :]
    return np.swapaxes(w[..., :, None] * np.linalg.solve(corr, w[..., :, None] * PhiP), -1, -2)


def discretize_segments(s: Scenario, design: FilterDesign, kin: np.ndarray,
                        const: ProcessConstants | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Phi, Qd of ``design`` for each row (lat, v_n, v_e, f_n, f_e, dt) of ``kin``: the
    forward pass's A and process model, vectorised (long steps one by one, as they are halved)."""
    A = system_matrix_for(s, kin[:, 0], kin[:, 1], kin[:, 2], kin[:, 3], kin[:, 4])
    dt = kin[:, 5]
    c = process_constants(s, design) if const is None else const
    n = len(c.keep)
    Phi, Q = np.empty((len(kin), n, n)), np.empty((len(kin), n, n))
    long = dt > model.MAX_VAN_LOAN_S
    if (~long).any():
        Phi[~long], Q[~long] = process_model(s, design, A[~long], dt[~long], c)
    for m in np.flatnonzero(long):
        Phi[m], Q[m] = process_model(s, design, A[m], float(dt[m]), c)
    return Phi, Q
