"""The matrix exponential (vorcal_link.expm) against closed forms, its group property and
scipy.linalg.expm, on the model's own Van Loan matrices and on every branch of the algorithm."""

import numpy as np
import pytest
import scipy.linalg

from vorcal_link import config, expm, filters, model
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
