"""The best reduced-order filter of a given size: which Markov states to keep, and how to treat
the rest, ranked by the true calibration sigma against the full truth.

Every candidate is the covariance analysis of :mod:`vorcal_link.analysis` (claimed sigma from
the filter's own covariance, true sigma by the augmented-state method), but run for a whole
batch of state selections at once and only from one update to the next:

* Between updates nothing is measured, so each interval is one composed step. For the truth,
  Phi_t and Q_t over the interval; in the augmented state [x; e] the interval's transition is
  [[Phi_t, 0], [S Phi_t - Phi_f S, Phi_f]] with noise G Q_t G^T, G = [I; S] (the per-step
  products telescope to exactly this).
* A reduced filter's Phi is the kept block of the full filter model's Phi (the dropped Markov
  states drive the kept ones but are not driven by them), so one composed Phi serves all.
* Its process noise is linear in the noise sources. A kept Markov state j adds what its own
  noise does to the INS and to itself; a dropped one (``noise`` treatment) adds white noise
  q_eq through its column of A. Both are integrated once per source and interval, on the
  small subsystem they live in, then summed per candidate with its 0/1 selection.

So a candidate costs a few batched 32 x 32 products per update, not a 20-state discretisation
per second of flight. ``tests/test_reduce.py`` checks every number against
:func:`vorcal_link.analysis.analyse` run one design at a time.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from . import analysis, kalman, model
from .config import Scenario
from .filters import INS, FilterDesign, filter_series, full_series, measurement_blocks, system_matrices
from .trajectory import Trajectory

EXHAUSTIVE_LIMIT = math.comb(13, 6)
"""Search every subset up to this many (1716: all sizes of the paper's 13 Markov states)."""
CHUNK = 256  # candidates per batch: bounds memory (256 x 40 x 40 x 8 bytes per array)
Progress = Callable[[float, str], None]


def markov_states(s: Scenario) -> tuple[str, ...]:
    """The states a reduced filter may leave out: everything in the scenario's state space but
    the 7 INS errors (the paper's 13, then any optional ones)."""
    return tuple(k for k in model.state_space(s).names if k not in INS)


def measurement_kinds(s: Scenario) -> tuple[str, ...]:
    """What every candidate fuses: all the scenario measures (the laser, GNSS when enabled)."""
    return tuple(kind for kind, _ in measurement_blocks(s))


def full_design(s: Scenario) -> FilterDesign:
    """The reference: every state of the scenario, every measurement kind."""
    space = model.state_space(s)
    return FilterDesign("all", space.names[:model.N], uses=measurement_kinds(s), optional=space.optional)


@dataclass
class Intervals:
    """What every candidate shares, per update m (epochs[m] is its step)."""

    names: tuple[str, ...]  # the Markov states, in the order of a candidate's mask
    uses: tuple[str, ...]  # measurement kinds every candidate fuses
    epochs: np.ndarray  # (M,) steps with at least one row measured
    available: np.ndarray  # (M, m) the rows measured there
    circuits: np.ndarray  # (M,) bearing swept / 360 at each update
    circuits_flown: float  # orbit.circuits
    bearing: np.ndarray  # (M,) rad
    ground_range: np.ndarray  # (M,) m
    Phi_t: np.ndarray  # (M, 20, 20) truth transition from the previous update
    Q_t: np.ndarray  # (M, 20, 20)
    Phi_f: np.ndarray  # (M, 20, 20) the full filter model's transition
    Q_f: np.ndarray  # (M, 20, 20) its process noise (all states kept)
    Q_kept: np.ndarray  # (M, J, 20, 20) noise of Markov source j when j is kept
    Q_white: np.ndarray  # (M, J, 20, 20) noise of source j dropped as white noise (unit scale)
    D: np.ndarray  # (M, m, n)
    R: np.ndarray  # (M, m, m) measurement noise (filter and truth)
    R_white: np.ndarray  # (M, J, m, m) what dropped source j adds to R (unit scale)
    P0_t: np.ndarray  # (20, 20)
    P0_f: np.ndarray  # (20, 20)


def intervals(s: Scenario, traj: Trajectory, truth=None) -> Intervals:
    """Compose the truth and the filter model from one update to the next (loop over time once)."""
    space = model.state_space(s)
    names = markov_states(s)
    markov = [space.idx[k] for k in names]
    J, n_ins, N = len(markov), len(INS), space.n
    truth = full_series(s, traj, s.truth.model) if truth is None else truth
    reference = full_design(s)
    full = filter_series(s, traj, reference)
    rows = analysis.design_availability(s, traj, reference)
    epochs = np.flatnonzero(rows.any(axis=1))
    dt = float(traj.t[1] - traj.t[0])
    A = system_matrices(s, traj, s.filter.model, s.filter.constant_transition)
    if s.filter.constant_transition:
        A = np.broadcast_to(A[:1], A.shape)
    q = np.diag(model.process_noise_intensity(s))
    tau, sig = space.tau, space.sigma
    q_eq = 2 * sig**2 * np.minimum(tau, s.filter.added_noise_horizon_s)  # as filters.added_noise
    K = len(traj) - 1
    # kept source j: the 8-state subsystem (INS, j), noise q_j on j
    sub = np.array([list(range(n_ins)) + [j] for j in markov])  # (J, 8)
    A_sub = A[:, sub[:, :, None], sub[:, None, :]].transpose(1, 0, 2, 3)  # (J, K, 8, 8)
    Qc_sub = np.zeros((J, 1, n_ins + 1, n_ins + 1))
    Qc_sub[:, 0, -1, -1] = q[markov]
    Phi_sub, Qd_sub = model.discretize(A_sub, Qc_sub, dt)
    # dropped source j as white noise: intensity q_eq_j through A's column j, INS block only
    a = A[:, :n_ins, markov].transpose(2, 0, 1)  # (J, K, 7)
    Qc_w = q_eq[:, None, None, None] * a[..., :, None] * a[..., None, :]
    A_ins = np.broadcast_to(A[:, :n_ins, :n_ins], (J, K, n_ins, n_ins))
    _, Qd_w = model.discretize(A_ins, Qc_w, dt)
    Phi_ins = full.Phi[:, :n_ins, :n_ins]

    M = len(epochs)
    out = {name: np.zeros((M, N, N)) for name in ("Phi_t", "Q_t", "Phi_f", "Q_f")}
    Q_kept = np.zeros((M, J, N, N))
    Q_white = np.zeros((M, J, N, N))
    eye = np.eye(N)
    Ft, Qt, Ff, Qf = eye.copy(), np.zeros_like(eye), eye.copy(), np.zeros_like(eye)
    Qs = np.zeros((J, n_ins + 1, n_ins + 1))
    Qw = np.zeros((J, n_ins, n_ins))
    prev = 0
    for m, e in enumerate(epochs):
        for k in range(prev, e):
            Ft, Qt = truth.Phi[k] @ Ft, truth.Phi[k] @ Qt @ truth.Phi[k].T + truth.Qd[k]
            Ff, Qf = full.Phi[k] @ Ff, full.Phi[k] @ Qf @ full.Phi[k].T + full.Qd[k]
            Ps = Phi_sub[:, k]
            Qs = Ps @ Qs @ np.swapaxes(Ps, -1, -2) + Qd_sub[:, k]
            Qw = Phi_ins[k] @ Qw @ Phi_ins[k].T + Qd_w[:, k]
        prev = e
        out["Phi_t"][m], out["Q_t"][m], out["Phi_f"][m], out["Q_f"][m] = Ft, Qt, Ff, Qf
        for j in range(J):
            Q_kept[m, j][np.ix_(sub[j], sub[j])] = Qs[j]
        Q_white[m, :, :n_ins, :n_ins] = Qw
        Ft, Qt, Ff, Qf = eye.copy(), np.zeros_like(eye), eye.copy(), np.zeros_like(eye)
        Qs, Qw = np.zeros_like(Qs), np.zeros_like(Qw)
    D = full.D[epochs]
    Dm = np.swapaxes(D[:, :, markov], 1, 2)  # (M, J, m)
    R_white = (sig**2)[None, :, None, None] * Dm[..., :, None] * Dm[..., None, :]
    bearing, rng = traj.bearing_from(model.Station.from_scenario(s))
    return Intervals(
        names=names, uses=reference.uses, epochs=epochs, available=rows[epochs],
        circuits=analysis.bearing_progress(s, traj)[epochs] / 360.0, circuits_flown=s.orbit.circuits,
        bearing=bearing[epochs], ground_range=rng[epochs], Q_kept=Q_kept, Q_white=Q_white, D=D,
        R=np.asarray(np.broadcast_to(full.R, (len(traj),) + full.R.shape[-2:])[epochs]), R_white=R_white,
        P0_t=truth.P0, P0_f=model.initial_covariance(s), **out)


@dataclass
class Scores:
    """Calibration sigma (deg) at every update for a batch of candidates: (B, M) each."""

    claimed_prior: np.ndarray
    claimed_post: np.ndarray
    true_prior: np.ndarray
    true_post: np.ndarray


def evaluate(iv: Intervals, masks: np.ndarray, treatment: str, noise_scale: np.ndarray | float = 1.0) -> Scores:
    """Claimed and true calibration sigma of the filters that keep the INS errors and the Markov
    states ``masks`` (B, J) marks, with ``treatment`` of the rest. Same numbers as
    :func:`analysis.analyse` on the corresponding :class:`FilterDesign` s."""
    masks = np.atleast_2d(np.asarray(masks, bool))
    scale = np.broadcast_to(np.asarray(noise_scale, float), masks.shape[:1])
    parts = []
    for a in range(0, len(masks), CHUNK):
        parts.append(_evaluate(iv, masks[a:a + CHUNK], treatment, scale[a:a + CHUNK]))
    return Scores(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                    ("claimed_prior", "claimed_post", "true_prior", "true_post")))


def _evaluate(iv: Intervals, masks: np.ndarray, treatment: str, scale: np.ndarray) -> Scores:
    """One chunk: candidates that keep the same number of states go through together."""
    out = {f: np.empty((len(masks), len(iv.epochs))) for f in ("claimed_prior", "claimed_post", "true_prior",
                                                               "true_post")}
    counts = masks.sum(axis=1)
    for c in np.unique(counts):
        rows = np.flatnonzero(counts == c)
        got = _evaluate_same_size(iv, masks[rows], treatment, scale[rows])
        for f, v in got.items():
            out[f][rows] = v
    return Scores(**out)


def _evaluate_same_size(iv: Intervals, masks: np.ndarray, treatment: str, scale: np.ndarray) -> dict:
    B, J = masks.shape
    N, n_ins = iv.P0_t.shape[-1], len(INS)
    keep20 = np.concatenate([np.ones((B, n_ins), bool), masks], axis=1)  # (B, 20), model order
    consider = treatment == "consider" or masks.all()
    if consider:  # the full model; dropped states only lose their gain (all kept: no loss at all)
        idx = np.broadcast_to(np.arange(N), (B, N))
        gmask = keep20.astype(float)
    else:
        idx = np.stack([np.flatnonzero(r) for r in keep20])
        gmask = None
    n = idx.shape[1]
    S = np.zeros((B, n, N))
    S[np.arange(B)[:, None], np.arange(n)[None, :], idx] = 1.0
    St = np.swapaxes(S, -1, -2)
    rows, cols = idx[:, :, None], idx[:, None, :]
    bi = np.arange(B)[:, None, None]
    white = 0.0 if treatment == "drop" or consider else 1.0
    drop = (~masks).astype(float) * (white * scale)[:, None]  # (B, J)
    # (B, 20): the truth's columns the filter's D does not see (none when it carries all 20)
    unkept = np.zeros((B, N)) if consider else (1.0 - keep20).astype(float)

    P = iv.P0_f[rows, cols]
    Z = np.zeros((B, N + n, N + n))
    Z[:, :N, :N] = iv.P0_t
    Z[:, :N, N:] = iv.P0_t @ St
    Z[:, N:, :N] = S @ iv.P0_t
    Z[:, N:, N:] = S @ iv.P0_t @ St
    G = np.concatenate([np.broadcast_to(np.eye(N), (B, N, N)), S], axis=1)  # (B, N + n, N)
    F = np.zeros((B, N + n, N + n))
    U = np.broadcast_to(np.eye(N + n), (B, N + n, N + n)).copy()
    M = len(iv.epochs)
    cp, cq, tp, tq = (np.empty((B, M, 2, 2)) for _ in range(4))
    for m in range(M):
        # --- propagate from the previous update
        if consider:
            Phi, Q = iv.Phi_f[m], iv.Q_f[m]
            P = Phi @ P @ Phi.T + Q
        else:
            Phi = iv.Phi_f[m][rows, cols]
            Qpad = np.einsum("bj,jxy->bxy", masks.astype(float), iv.Q_kept[m])
            Qpad += np.einsum("bj,jxy->bxy", drop, iv.Q_white[m])
            Q = Qpad[bi, rows, cols]
            P = Phi @ P @ np.swapaxes(Phi, -1, -2) + Q
        F[:, :N, :N] = iv.Phi_t[m]
        F[:, N:, :N] = S @ iv.Phi_t[m] - Phi @ S
        F[:, N:, N:] = Phi
        Z = F @ Z @ np.swapaxes(F, -1, -2) + G @ iv.Q_t[m] @ np.swapaxes(G, -1, -2)
        cp[:, m], tp[:, m] = P[:, :2, :2], Z[:, N:N + 2, N:N + 2]
        # --- update with the gain the filter computes from its own covariance, on the rows measured
        avail = iv.available[m]
        Dt = iv.D[m] * avail[:, None]
        Df = np.swapaxes(Dt[:, idx], 0, 1)  # (B, m, n): the columns of the kept states
        R = iv.R[m] + np.einsum("bj,jxy->bxy", drop, iv.R_white[m])
        Df, R = kalman.select_rows(Df, R, np.broadcast_to(avail, (B, len(avail))))
        Kg, _ = kalman.gain(P, Df, R)
        if gmask is not None:
            Kg = Kg * gmask[:, :, None]
        P = kalman.joseph(P, Kg, Df, R)
        U[:, N:, :N] = -Kg @ (Dt * unkept[:, None, :])
        U[:, N:, N:] = np.eye(n) - Kg @ Df
        Z = U @ Z @ np.swapaxes(U, -1, -2)
        Z[:, N:, N:] += Kg @ iv.R[m] @ np.swapaxes(Kg, -1, -2)
        cq[:, m], tq[:, m] = P[:, :2, :2], Z[:, N:N + 2, N:N + 2]
    sig = lambda Pp: analysis.cal_sigma_deg(Pp, iv.bearing, iv.ground_range)  # noqa: E731
    return {"claimed_prior": sig(cp), "claimed_post": sig(cq), "true_prior": sig(tp), "true_post": sig(tq)}


# ---------------------------------------------------------------------------- ranking


@dataclass
class Candidate:
    """One reduced filter and how it does: sigma_cal (deg) at the updates."""

    keep: tuple[str, ...]  # Markov states kept (the INS errors always are)
    uses: tuple[str, ...]  # measurement kinds it fuses
    treatment: str
    noise_scale: float
    true_max: float  # max of the true sigma over the ranking window (circuit 2)
    true_rms: float  # RMS of the true sigma over the sortie
    claimed_max: float
    claimed_rms: float
    min_claimed_over_true: float  # below 1: somewhere the filter claims less than it achieves
    worst_circuits: float  # where (circuits flown) claimed / true is smallest
    true_post: np.ndarray = field(repr=False)
    claimed_post: np.ndarray = field(repr=False)

    @property
    def n(self) -> int:
        return len(INS) + len(self.keep)

    @property
    def consistent(self) -> bool:
        return self.min_claimed_over_true >= 1.0 - 1e-9

    def design(self, name: str) -> FilterDesign:
        keep = tuple(k for k in model.STATES if k in INS or k in self.keep)
        optional = tuple(k for k in self.keep if k not in model.IDX)
        return FilterDesign(name, keep, self.treatment, self.noise_scale, uses=self.uses, optional=optional)


def ranking_window(iv: Intervals) -> tuple[np.ndarray, str]:
    """Updates the ranking takes its maximum over: the second circuit, or the last circuit
    flown when the sortie is shorter than two."""
    total = iv.circuits_flown
    lo, hi, what = (1.0, 2.0, "circuit 2") if total >= 2.0 - 1e-9 else (max(total - 1.0, 0.0), total, "last circuit")
    w = (iv.circuits > lo + 1e-9) & (iv.circuits <= hi + 1e-9)
    if not w.any():
        w = np.zeros(len(iv.circuits), bool)
        w[-1] = True
    return w, what


def candidates(iv: Intervals, masks: np.ndarray, treatment: str, sc: Scores,
               noise_scale: np.ndarray | float = 1.0) -> list[Candidate]:
    names = iv.names
    w, _ = ranking_window(iv)
    scale = np.broadcast_to(np.asarray(noise_scale, float), masks.shape[:1])
    ratios = np.minimum(sc.claimed_post / sc.true_post, sc.claimed_prior / sc.true_prior)
    ratio, worst = ratios.min(axis=1), iv.circuits[ratios.argmin(axis=1)]
    out = []
    for b, mrow in enumerate(masks):
        out.append(Candidate(
            keep=tuple(nm for nm, on in zip(names, mrow, strict=True) if on), uses=iv.uses, treatment=treatment,
            noise_scale=float(scale[b]), true_max=float(sc.true_post[b, w].max()),
            true_rms=float(np.sqrt(np.mean(sc.true_post[b] ** 2))),
            claimed_max=float(sc.claimed_post[b, w].max()),
            claimed_rms=float(np.sqrt(np.mean(sc.claimed_post[b] ** 2))),
            min_claimed_over_true=float(ratio[b]), worst_circuits=float(worst[b]),
            true_post=sc.true_post[b], claimed_post=sc.claimed_post[b]))
    return out


def rank_key(c: Candidate) -> tuple[float, float]:
    """Best first: the true sigma over the ranking window, then over the sortie."""
    return (c.true_max, c.true_rms)


RANKINGS: dict[str, Callable[[Candidate], tuple[float, float]]] = {
    "max": rank_key,
    "rms": lambda c: (c.true_rms, c.true_max),
    "end": lambda c: (float(c.true_post[-1]), c.true_rms),
}
"""Orders a search can rank by: the max over the window (the default), the RMS over the
sortie, the value after the last update."""


# ---------------------------------------------------------------------------- search


def _masks(combos: list[tuple[int, ...]], J: int) -> np.ndarray:
    out = np.zeros((len(combos), J), bool)
    for b, c in enumerate(combos):
        out[b, list(c)] = True
    return out


def search(iv: Intervals, n_states: int, treatment: str, exhaustive_limit: int = EXHAUSTIVE_LIMIT,
           progress: Progress | None = None, key: Callable[[Candidate], tuple[float, float]] = rank_key,
           ) -> tuple[list[Candidate], str]:
    """Every evaluated candidate with ``n_states`` states, best first, and how they were found:
    all subsets if there are at most ``exhaustive_limit``, else greedy elimination from the full
    set (drop the state that costs least, one at a time) followed by single swaps of a kept and a
    dropped state while one improves. ``key`` orders them (one of :data:`RANKINGS`)."""
    J = len(iv.names)
    m = n_states - len(INS)
    if not 0 <= m <= J:
        raise ValueError(f"a filter keeps 7 to {len(INS) + J} states, not {n_states}")
    tick = progress or (lambda fraction, what: None)
    seen: dict[tuple[int, ...], Candidate] = {}

    def run(combos: list[tuple[int, ...]], what: str) -> None:
        new = [c for c in dict.fromkeys(combos) if c not in seen]
        for a in range(0, len(new), CHUNK):
            part = new[a:a + CHUNK]
            masks = _masks(part, J)
            for c, cand in zip(part, candidates(iv, masks, treatment, evaluate(iv, masks, treatment)), strict=True):
                seen[c] = cand
            tick(min((a + len(part)) / max(len(new), 1), 1.0), what)

    total = math.comb(J, m)
    if total <= exhaustive_limit:
        run(list(itertools.combinations(range(J), m)), f"{n_states} states, {treatment}: all {total} subsets")
        how = f"exhaustive ({total} subsets)"
    else:
        current = tuple(range(J))
        while len(current) > m:
            run([tuple(x for x in current if x != d) for d in current],
                f"{n_states} states, {treatment}: greedy elimination, {len(current) - 1} kept")
            current = min((tuple(x for x in current if x != d) for d in current), key=lambda c: key(seen[c]))
        swaps = 0
        while True:
            out = [d for d in range(J) if d not in current]
            trial = [tuple(sorted((set(current) - {k}) | {d})) for k in current for d in out]
            run(trial, f"{n_states} states, {treatment}: swaps (round {swaps + 1})")
            best = min(trial, key=lambda c: key(seen[c]), default=current)
            if not trial or key(seen[best]) >= key(seen[current]):
                break
            current, swaps = best, swaps + 1
        seen = {c: v for c, v in seen.items() if len(c) == m}  # not the larger sets on the way down
        how = f"greedy elimination and {swaps} swap(s) ({len(seen)} of {total} subsets evaluated)"
    return sorted(seen.values(), key=key), how


def tune_noise(iv: Intervals, picks: list[Candidate], lo: float = 0.1, hi: float = 100.0,
               rounds: int = 3, points: int = 16) -> list[Candidate]:
    """The smallest ``noise_scale`` (within [lo, hi]) at which each ``noise`` pick claims at least
    its true sigma at every update, before and after (a consistent reduced filter), by a grid
    refined ``rounds`` times around the first consistent point. A pick that is not consistent
    even at ``hi`` comes back at ``hi`` with its ratio, so the table says so."""
    picks = [p for p in picks if p.treatment == "noise"]
    if not picks:
        return []
    masks = np.array([[nm in p.keep for nm in iv.names] for p in picks])
    left, right = np.full(len(picks), np.log(lo)), np.full(len(picks), np.log(hi))
    best: list[Candidate | None] = [None] * len(picks)
    for _ in range(rounds):
        grid = np.linspace(left, right, points, axis=1)  # (P, points) in log scale
        rows = np.repeat(masks, points, axis=0)
        scales = np.exp(grid.ravel())
        got = candidates(iv, rows, "noise", evaluate(iv, rows, "noise", scales), scales)
        for i in range(len(picks)):
            cs = got[i * points:(i + 1) * points]
            ok = [c.consistent for c in cs]
            if any(ok):
                first = ok.index(True)
                best[i] = cs[first]
                left[i], right[i] = grid[i, max(first - 1, 0)], grid[i, first]
            elif best[i] is None:  # not consistent anywhere in [lo, hi]: stop refining it
                best[i] = cs[-1]
                left[i] = right[i] = grid[i, -1]
    return [b for b in best if b is not None]
