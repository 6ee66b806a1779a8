"""DTLFON simulation (fast vs brute force) and both stability tests."""

import numpy as np
import pytest
from scipy.special import gamma

from ecogsteer.core.model import (DTLFON, DivergenceError, MemoryLoop, MemoryTerm, propagate, simulate,
                             stability_long_memory, stability_reed)
from ecogsteer.datasets.paper import HUP64


def brute_simulate(alpha, A, B, x0, u, J=None):
    """Paper Eq. (1)-(2) literally: Δ^α x[k+1] = A x[k] + B u[k], Gamma-function weights."""
    n = len(alpha)
    T = len(u)

    def psi(a, j):
        if a == 0:
            return 1.0 if j == 0 else 0.0
        return gamma(j - a) / (gamma(-a) * gamma(j + 1))

    x = np.zeros((T + 1, n))
    x[0] = x0
    for k in range(T):
        rhs = A @ x[k] + B @ u[k]
        for i in range(n):
            mem = sum(psi(alpha[i], j + 1) * x[k - j, i] for j in range((k if J is None else min(k, J)) + 1))
            x[k + 1, i] = rhs[i] - mem
    return x


def random_model(rng, n, p):
    return DTLFON(rng.uniform(0, 1, n), rng.normal(0, 0.3, (n, n)) / np.sqrt(n), rng.normal(size=(n, p)))


@pytest.mark.parametrize("J", [None, 0, 5, 40])
def test_simulate_matches_brute_force(J):
    rng = np.random.default_rng(3)
    m = random_model(rng, 3, 2)
    u = rng.normal(size=(90, 2))
    x0 = rng.normal(size=3)
    ref = brute_simulate(m.alpha, m.A, m.B, x0, u, J)
    for method in ("direct", "fft"):
        assert np.allclose(simulate(m, x0, u, memory=J, method=method), ref, rtol=1e-10, atol=1e-12)


def test_fft_path_matches_direct_on_longer_horizon_and_matrix_kernels():
    rng = np.random.default_rng(4)
    n = 4
    L = rng.normal(size=(n, n)) * 0.3
    loop = MemoryLoop(rng.normal(0, 0.2, (n, n)), rng.normal(size=(n, 2)),
                      (MemoryTerm(None, rng.uniform(0, 1, n)), MemoryTerm(L, rng.uniform(0, 1, n), memory=50)))
    F = rng.normal(size=(700, n, 3))
    X0 = rng.normal(size=(n, 3))
    d = propagate(loop, X0, F, method="direct")
    f = propagate(loop, X0, F, method="fft")
    assert np.abs(d - f).max() <= 1e-10 * np.abs(d).max()


def test_divergence_is_reported_not_silent():
    m = DTLFON([0.0], [[10.0]])
    with pytest.raises(DivergenceError, match="float64 range"):
        simulate(m, [1.0], np.zeros((400, 1)))


def test_input_shape_errors_name_the_shape():
    m = DTLFON([0.1, 0.2], np.eye(2) * 0.1)
    with pytest.raises(ValueError, match=r"u must have shape \(T, 2\)"):
        simulate(m, [0, 0], np.zeros((5, 3)))
    with pytest.raises(ValueError, match="A must have 2 rows"):
        DTLFON([0.1, 0.2], np.eye(3))


def test_long_memory_test_reduces_to_eigenvalues_for_alpha_zero():
    rng = np.random.default_rng(5)
    for _ in range(20):
        A = rng.normal(0, 0.5, (4, 4))
        rep = stability_long_memory(np.zeros(4), A)
        assert rep.measure == np.sum(np.abs(np.linalg.eigvals(A)) > 1)


def test_long_memory_test_agrees_with_simulated_free_response():
    # stable iff the free response decays; check on random fractional networks
    rng = np.random.default_rng(6)
    agree = 0
    for _ in range(12):
        a = rng.uniform(0.1, 0.9, 3)
        A = rng.normal(0, 0.6, (3, 3))
        try:
            x = simulate(DTLFON(a, A), np.ones(3), np.zeros((3000, 3)))
        except DivergenceError:
            decays, grows = False, True
        else:
            decays = np.abs(x[-200:]).max() < 0.05 * np.abs(x).max()
            grows = np.abs(x[-200:]).max() > 10 * np.abs(x[:50]).max()
        rep = stability_long_memory(a, A)
        if decays or grows:
            assert rep.stable == decays
            agree += 1
    assert agree >= 8


def test_hup64_ictal_model_reed_stable_but_long_memory_unstable():
    # errata 8: |eig(A_d + diag(α_d))| <= 0.82, yet the step response grows without bound
    reed = stability_reed(HUP64["alpha_d"], HUP64["A_d"])
    assert reed.stable and reed.measure == pytest.approx(0.82, abs=0.01)
    lm = stability_long_memory(HUP64["alpha_d"], HUP64["A_d"])
    assert not lm.stable and lm.measure >= 1
    x = simulate(DTLFON(HUP64["alpha_d"], HUP64["A_d"]), np.zeros(6), np.ones((300, 6)))
    peaks = [np.abs(x[k]).max() for k in (10, 50, 100, 200, 300)]
    assert np.allclose(peaks, [4.4, 63, 1.3e3, 5.9e5, 2.6e8], rtol=0.05)


def test_long_memory_test_is_scale_free_for_large_networks():
    # |det| on the circle is ~0.3^128 here: a zero on the circle must be judged relative to its size
    n = 128
    rep = stability_long_memory(np.full(n, 0.5), -0.3 * np.eye(n), n_points=512)
    assert rep.stable and rep.measure == 0
    # and an unstable diagonal entry is still found
    A = -0.3 * np.eye(n)
    A[5, 5] = 0.2
    assert stability_long_memory(np.full(n, 0.5), A, n_points=512).measure == 1


def test_long_memory_test_of_a_diagonal_A_by_its_entries():
    # the uncoupled model: det g is the product of the channels' g_i, evaluated entrywise; the same phase
    # and modulus as slogdet of the assembled matrices, and the counts of the closed forms
    from ecogsteer.core.model import _circle_phase

    rng = np.random.default_rng(11)
    n = 12
    a = rng.uniform(0.1, 1.8, n)
    A = np.diag(rng.uniform(-0.9, 0.4, n))
    theta = np.linspace(-np.pi, np.pi, 257)[1:-1]
    sign, logabs = _circle_phase(a, A, np.eye(n), 1.0, theta)
    zi = np.exp(-1j * theta)
    M = ((1 - zi)[:, None] ** a[None, :])[:, :, None] * np.eye(n)[None] - A[None] * zi[:, None, None]
    s_ref, l_ref = np.linalg.slogdet(M)
    np.testing.assert_allclose(logabs, l_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sign, s_ref, rtol=0, atol=1e-12)
    # α ∈ {0, 1}: z(1 − 1/z)^α = a_ii has the one zero z = a_ii (α = 0) or 1 + a_ii (α = 1)
    alpha = np.array([0.0, 1.0, 0.0, 1.0, 1.0, 0.0])
    d = np.array([-1.3, 0.4, 0.5, -0.6, -2.5, 1.1])
    z = np.where(alpha == 0, d, 1 + d)
    rep = stability_long_memory(alpha, np.diag(d))
    assert rep.measure == np.sum(np.abs(z) > 1) == 4
    assert rep.details["largest_zero_modulus"] == pytest.approx(np.max(np.abs(z)), rel=1e-10)


def test_reed_test_accepts_negative_wavelet_orders():
    # Reed/Gupta's Haar estimate can be negative; the one-step test is still eig(A + diag(α))
    rep = stability_reed([-0.1, 0.4], [[0.2, 0.1], [0.0, 0.3]])
    assert rep.measure == pytest.approx(max(abs(np.linalg.eigvals(np.array([[0.1, 0.1], [0.0, 0.7]])))))
    with pytest.raises(ValueError, match="finite"):
        stability_reed([np.nan, 0.4], np.eye(2))
