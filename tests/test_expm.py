"""The matrix exponential (vorcal_link.expm) against closed forms, its group property and
scipy.linalg.expm, on the model's own Van Loan matrices and on every branch of the algorithm;
its block lower-triangular form (expm_lower) against the dense one of the assembled matrix and
scipy, branch for branch."""

import numpy as np
import pytest
import scipy.linalg

from vorcal_link import config, expm, filters, model
from vorcal_link.expm import LowerBlocks, expm_lower
from vorcal_link.expm import expm as exp_m


def relative_error(X: np.ndarray, Y: np.ndarray) -> float:
    """max over the stack of |X - Y|_1 / |Y|_1."""
    X, Y = np.atleast_3d(X), np.atleast_3d(Y)
    return float((np.abs(X - Y).sum(-2).max(-1) / np.abs(Y).sum(-2).max(-1)).max())


def test_closed_forms():
    # a rotation generator, a nilpotent matrix, a diagonal one and a triangular 2 x 2
    w = 0.7
    assert np.allclose(exp_m(np.array([[0.0, -w], [w, 0.0]])),
                       [[np.cos(w), -np.sin(w)], [np.sin(w), np.cos(w)]], rtol=0, atol=1e-15)
    N = np.triu(np.arange(1.0, 17.0).reshape(4, 4), 1)
    assert np.allclose(exp_m(N), np.eye(4) + N + N @ N / 2 + N @ N @ N / 6, rtol=1e-15, atol=0)
    d = np.array([-30.0, -1e-3, 0.0, 2.0, 20.0])
    assert np.allclose(exp_m(np.diag(d)), np.diag(np.exp(d)), rtol=1e-13, atol=0)  # squared thrice
    a, c, b = 1.5, -2.0, 1e4  # strongly non-normal: exp = [[e^a, b (e^a - e^c) / (a - c)], [0, e^c]]
    want = np.array([[np.exp(a), b * (np.exp(a) - np.exp(c)) / (a - c)], [0.0, np.exp(c)]])
    assert relative_error(exp_m(np.array([[a, b], [0.0, c]])), want) < 1e-13
    assert np.array_equal(exp_m(np.zeros((3, 3))), np.eye(3))


@pytest.mark.parametrize("norm", [1e-4, 0.01, 0.2, 0.8, 2.0, 4.0, 60.0, 300.0])
def test_every_order_and_scaling_against_scipy(norm):
    """Norms chosen to take Pade 3, 5, 7, 9 and 13 with no, some and many halvings."""
    rng = np.random.default_rng(int(norm * 1e4) % 2**32)
    A = rng.standard_normal((12, 9, 9))
    A *= norm / np.abs(A).sum(-2).max(-1)[:, None, None]
    assert relative_error(exp_m(A), scipy.linalg.expm(A)) < 5e-13
    # exp(A) exp(-A) = I, a check that needs no second implementation, to the rounding that
    # the product of two matrices of these norms allows
    E, F = exp_m(A), exp_m(-A)
    bound = 1e-13 * (np.abs(E).sum(-2).max(-1) * np.abs(F).sum(-2).max(-1))[:, None, None]
    assert np.all(np.abs(E @ F - np.eye(9)) <= bound)


def test_the_branch_matches_the_norm():
    """A small matrix takes a low order, a large one order 13 with halvings."""
    taken = []
    pade = expm._pade

    def spy(A, powers, m):
        taken.append(m)
        return pade(A, powers, m)

    expm._pade = spy
    try:
        for norm in (1e-4, 0.2, 0.8, 2.0, 100.0):
            exp_m(np.full((3, 3), norm / 3))
    finally:
        expm._pade = pade
    assert taken == [3, 5, 7, 9, 13]


def test_van_loan_discretisation_of_the_model_equals_scipy():
    """Phi and Qd of the nominal sortie's 1 s steps (the matrices every command discretises)."""
    from sim.trajectory import generate

    s = config.load()
    traj = generate(s, s.filter.step_s)
    A = filters.system_matrices(s, traj, "full")
    Qc = model.process_noise_intensity(s)
    Phi, Qd = model.discretize(A, Qc, s.filter.step_s)
    n = A.shape[-1]
    M = np.zeros(A.shape[:-2] + (2 * n, 2 * n))
    M[..., :n, :n], M[..., :n, n:], M[..., n:, n:] = -A, Qc, np.swapaxes(A, -1, -2)
    E = scipy.linalg.expm(M * s.filter.step_s)
    Phi_ref = np.swapaxes(E[..., n:, n:], -1, -2)
    Qd_ref = Phi_ref @ E[..., :n, n:]
    assert relative_error(Phi, Phi_ref) < 1e-14
    # Qd's entries span many decades: each within 1e-10 of sqrt(Qd_ii Qd_jj)
    scale = np.sqrt(np.einsum("kii,kjj->kij", Qd_ref, Qd_ref))
    assert np.all(np.abs(Qd - 0.5 * (Qd_ref + np.swapaxes(Qd_ref, -1, -2))) <= 1e-10 * scale + 1e-300)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="square"):
        exp_m(np.ones((2, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        exp_m(np.array([[0.0, np.nan], [0.0, 0.0]]))
    assert exp_m(np.zeros((0, 4, 4))).shape == (0, 4, 4)


def _expm_long_double(X: np.ndarray) -> np.ndarray:
    """exp(X) in numpy's long double (64-bit mantissa on x86): Taylor series to 40 terms on
    X / 2^k with |X / 2^k| < 1/4, squared back k times. A reference some 2000 times finer than
    double precision, from a different method."""
    X = np.asarray(X, np.longdouble)
    k = max(0, int(np.ceil(np.log2(float(np.abs(X).sum(0).max()) / 0.25))))
    Y = X / np.longdouble(2) ** k
    out = term = np.eye(len(X), dtype=np.longdouble)
    for j in range(1, 40):
        term = term @ Y / j
        out = out + term
    for _ in range(k):
        out = out @ out
    return out


@pytest.mark.skipif(np.finfo(np.longdouble).eps > 1e-18, reason="long double is double here")
@pytest.mark.parametrize("dt", [1.0, 30.0, 56.25, 4 * 3600.0])
def test_discretised_phi_against_a_long_double_reference(dt):
    """Phi = exp(A dt) of the INS model over short and long steps (56.25 s: the longest taken
    in one piece; 4 h: halved to it and doubled back, where the vertical channel grows Phi to
    5e10), normwise against the long-double exponential of the 20 x 20 A alone."""
    S = config.load()
    A = model.system_matrix(np.radians(60), 0.0, 0.0, 0.0, 0.0, S, "full")
    Phi, _ = model.discretize(A, model.process_noise_intensity(S), dt)
    ref = _expm_long_double(A * dt).astype(float)
    assert np.abs(Phi - ref).max() <= 1e-12 * np.abs(ref).max()


# --------------------------------------------------------------------------- the block form


def assembled(b: np.ndarray | None, c: np.ndarray, a: np.ndarray) -> np.ndarray:
    """[[b, 0], [c, a]] as one matrix (b None: Van Loan's -a^T)."""
    b = -np.swapaxes(a, -1, -2) if b is None else b
    p = b.shape[-1]
    M = np.zeros(a.shape[:-2] + (p + a.shape[-1],) * 2)
    M[..., :p, :p], M[..., p:, :p], M[..., p:, p:] = b, c, a
    return M


def random_lower(rng, k: int, p: int, q: int, norm: float, van_loan: bool):
    """k random block lower-triangular matrices scaled to 1-norm ``norm``: generic blocks (p, q)
    or Van Loan's [[-a^T, 0], [c, a]] (p = q)."""
    a = rng.standard_normal((k, q, q))
    b = -np.swapaxes(a, -1, -2) if van_loan else rng.standard_normal((k, p, p))
    c = rng.standard_normal((k, q, p))
    scale = norm / np.abs(assembled(b, c, a)).sum(-2).max(-1)[:, None, None]
    return (None if van_loan else b * scale), c * scale, a * scale


def spy_choices(monkeypatch) -> list[tuple[int, float]]:
    """(order, 1-norm of the scaled matrix) of every Pade step taken: the algorithm's choice."""
    taken = []
    pade = expm._pade

    def spy(A, powers, m):
        taken.append((m, float(expm._norm1(A).max())))
        return pade(A, powers, m)

    monkeypatch.setattr(expm, "_pade", spy)
    return taken


@pytest.mark.parametrize("van_loan", [True, False])
@pytest.mark.parametrize("norm", [1e-4, 0.01, 0.2, 0.8, 2.0, 4.0, 60.0, 300.0])
def test_block_form_takes_the_dense_choice_and_result(norm, van_loan, monkeypatch):
    """On every order (3, 5, 7, 9, 13) and scaling the dense algorithm takes for the assembled
    matrix, the block form takes the same one; it agrees with the dense result and scipy's
    normwise (the whole matrix's norm, as above), and each block to its own norm with the
    long-double reference, which the dense solve is not: at 300 in Van Loan's form its pivoting
    mixes exp(-a^T), some 1e5 times larger, into exp(a) (2e3 relative error, scipy 5e-13)."""
    rng = np.random.default_rng(int(norm * 1e4) % 2**32 + van_loan)
    p, q = (6, 6) if van_loan else (4, 7)
    b, c, a = random_lower(rng, 12, p, q, norm, van_loan)
    M = assembled(b, c, a)
    taken = spy_choices(monkeypatch)
    dense = exp_m(M)
    dense_choice = list(taken)
    Eb, Ec, Ea = expm_lower(b, c, a)
    assert [m for m, _ in taken[len(dense_choice):]] == [m for m, _ in dense_choice]
    # the same scaling: the scaled norms agree to rounding, where one halving more or less is 2x
    assert np.allclose([x for _, x in taken[len(dense_choice):]], [x for _, x in dense_choice], rtol=1e-12)
    fine = np.stack([_expm_long_double(m).astype(float) for m in M])
    blocks = [(Ec, slice(p, None), slice(None, p)), (Ea, slice(p, None), slice(p, None))]
    assert (Eb is None) == van_loan
    if not van_loan:
        blocks.append((Eb, slice(None, p), slice(None, p)))
    for ref in (dense, scipy.linalg.expm(M)):  # each within some 5e-13 of exp(M), normwise
        whole = np.abs(ref).sum(-2).max(-1)
        for E, rows, cols in blocks:
            assert np.all(np.abs(E - ref[:, rows, cols]).sum(-2).max(-1) / whole < 1e-12)
    for E, rows, cols in blocks:
        assert relative_error(E, fine[:, rows, cols]) < 1e-13


def test_block_arithmetic_equals_the_dense_arithmetic():
    """LowerBlocks' products, sums and differences against those of the assembled matrices: with
    b given, and with Van Loan's b = -a^T implied (powers and same-parity sums keep it implied;
    a sum of mixed parities and anything after it work on an explicit b)."""
    rng = np.random.default_rng(3)

    def dense(X: LowerBlocks) -> np.ndarray:
        return assembled(X.b_, X.c, X.a)

    def close(X: LowerBlocks, Y: np.ndarray) -> bool:
        return relative_error(dense(X), Y) < 1e-14

    b, c, a = random_lower(rng, 4, 3, 5, 1.0, False)
    X, M = LowerBlocks(b, c, a), assembled(b, c, a)
    assert close(X @ X, M @ M) and close(X @ X - 2.0 * X, M @ M - 2 * M)
    assert close(expm._eye(X) * 3.0 + X, 3 * np.eye(8) + M)

    _, c, a = random_lower(rng, 4, 5, 5, 1.0, True)
    X, M = LowerBlocks(None, c, a, -1.0), assembled(None, c, a)
    X2, X3 = X @ X, X @ X @ X
    assert X2.b is None and X2.sign == 1 and X3.b is None and X3.sign == -1
    assert close(X2, M @ M) and close(X3, M @ M @ M) and close(X2 @ X3, np.linalg.matrix_power(M, 5))
    V, U = 3.0 * X2 + 2.0 * expm._eye(X), X @ (X2 + 5.0 * expm._eye(X))
    assert V.b is None and U.b is None
    Vd, Ud = 3 * M @ M + 2 * np.eye(10), M @ (M @ M + 5 * np.eye(10))
    L, R = V - U, V + U
    assert L.b is not None and close(L, Vd - Ud) and close(R, Vd + Ud)
    assert close(L @ R, (Vd - Ud) @ (Vd + Ud)) and close(L @ X, (Vd - Ud) @ M)
    assert relative_error(dense(expm._solve(L, R)), np.linalg.solve(Vd - Ud, Vd + Ud)) < 1e-13


def test_the_block_choices_cover_every_branch(monkeypatch):
    """The norms above do reach every order, and order 13 with halvings (so the squaring of
    blocks is exercised), in both forms."""
    taken = spy_choices(monkeypatch)
    rng = np.random.default_rng(5)
    for van_loan in (True, False):
        for norm in (1e-4, 0.2, 0.8, 2.0, 300.0):
            expm_lower(*random_lower(rng, 3, 5, 5, norm, van_loan))
    orders = [m for m, _ in taken]
    assert orders == [3, 5, 7, 9, 13] * 2
    for m, x in taken:  # 300 was halved s >= 1 times, and nothing else was scaled
        s = np.log2(300.0 / x) if m == 13 else 0.0
        assert s == round(s) and (s >= 1) == (m == 13)


def test_implied_van_loan_blocks_equal_the_explicit_ones():
    """b=None (b = -a^T implied, its blocks never formed) and the same b given explicitly take
    different paths through LowerBlocks: the same exponential, to rounding."""
    rng = np.random.default_rng(11)
    for norm in (0.2, 2.0, 60.0):
        _, c, a = random_lower(rng, 8, 5, 5, norm, True)
        Eb, Ec, Ea = expm_lower(None, c, a)
        assert Eb is None
        _, Ec2, Ea2 = expm_lower(-np.swapaxes(a, -1, -2), c, a)
        assert relative_error(Ea, Ea2) < 1e-14 and relative_error(Ec, Ec2) < 1e-13


def _van_loan_inputs(monkeypatch, s, which: str) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """The (A, Q, dt) that every filter design hands to model.discretize on the nominal sortie."""
    from sim.trajectory import generate

    traj = generate(s, s.filter.step_s)
    A = filters.system_matrices(s, traj, which)[::5]  # every 5th step: 222 of them
    calls = []
    discretize = model.discretize

    def spy(A, Q, dt):
        calls.append((A, Q, dt))
        return discretize(A, Q, dt)

    monkeypatch.setattr(model, "discretize", spy)
    for d in filters.DESIGNS.values():
        filters.process_model(s, d, A, s.filter.step_s)
    monkeypatch.setattr(model, "discretize", discretize)
    return calls


@pytest.mark.parametrize("which", ["paper", "full"])
@pytest.mark.parametrize("treatment", ["consider", "noise"])
def test_block_form_on_every_filters_van_loan_matrices(which, treatment, monkeypatch):
    """The 20-, 12- and 10-state filters' own Van Loan matrices (the reduced ones with their
    added noise, 12 x 12 and 10 x 10 under the noise treatment), paper and full model: the
    block form's Phi and (Phi^-1 Qd)^T against the dense expm of the assembled matrix and scipy."""
    s = config.load().replace(**{"filter.reduced_treatment": treatment})
    sizes = set()
    for A, Q, dt in _van_loan_inputs(monkeypatch, s, which):
        n = A.shape[-1]
        sizes.add(n)
        c, a = np.broadcast_to(np.swapaxes(Q, -1, -2) * dt, A.shape), A * dt
        _, Ec, Ea = expm_lower(None, c, a)
        M = assembled(None, c, a)
        for ref in (exp_m(M), scipy.linalg.expm(M)):
            assert relative_error(Ea, ref[:, n:, n:]) < 1e-14
            assert relative_error(Ec, ref[:, n:, :n]) < 1e-12
    assert sizes == ({20} if treatment == "consider" else {20, 12, 10})


def test_block_form_refuses_bad_input():
    with pytest.raises(ValueError, match="blocks"):
        expm_lower(np.eye(3), np.ones((2, 2)), np.eye(2))
    with pytest.raises(ValueError, match="blocks"):
        expm_lower(None, np.ones((3, 2)), np.eye(3))
    with pytest.raises(ValueError, match="non-finite"):
        expm_lower(None, np.full((2, 2), np.inf), np.eye(2))
    with pytest.raises(ValueError, match="blocks"):
        expm_lower(None, np.ones(3), np.ones(3))
    Eb, Ec, Ea = expm_lower(None, np.zeros((0, 4, 4)), np.zeros((0, 4, 4)))
    assert Eb is None and Ec.shape == Ea.shape == (0, 4, 4)
    # one c broadcast against a stack of a: a stack of exponentials
    _, Ec, Ea = expm_lower(None, 0.1 * np.ones((3, 3)), 0.1 * np.stack([np.eye(3), -np.eye(3)]))
    assert Ec.shape == Ea.shape == (2, 3, 3)
    assert np.allclose(Ea[1], np.exp(-0.1) * np.eye(3), rtol=1e-15, atol=0)
