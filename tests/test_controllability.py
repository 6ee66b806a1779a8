"""Network-control metrics: against nctpy (α = 0), closed forms, brute-force transitions and exhaustive search."""

import doctest
import itertools

import numpy as np
import pytest
from helpers_core import brute_transition
from nctpy.energies import average_energy_infinite, get_control_inputs
from nctpy.energies import gramian as nct_gramian
from nctpy.metrics import ave_control, modal_control
from nctpy.utils import matrix_normalization
from scipy.special import gamma, gammaln

import ecogsteer.core.controllability as C
import ecogsteer.core.modes as modes_mod
import ecogsteer.core.onset_zone as oz_mod
from ecogsteer.core.controllability import (
    ControlError,
    average_controllability,
    electrode_gramians,
    gramian_metrics,
    modal_controllability,
    select_actuators,
    steering_energies,
    time_resolved_control,
)
from ecogsteer.core.model import DTLFON
from ecogsteer.core.reachability import gramian, impulse_blocks


def psi(a, j):
    """ψ(a, j) = Γ(j − a)/(Γ(−a) Γ(j + 1)) through log-Gamma (no overflow for long horizons)."""
    if a == 0:
        return 1.0 if j == 0 else 0.0
    if float(a).is_integer() and j > a:
        return 0.0
    return float(np.exp(gammaln(j - a) - gammaln(j + 1)) * np.sign(gamma(j - a)) / gamma(-a))


def _connectome(n, seed, symmetric=True):
    rng = np.random.default_rng(seed)
    S = rng.uniform(0, 1, (n, n))
    if symmetric:
        S = (S + S.T) / 2
    np.fill_diagonal(S, 0)
    return matrix_normalization(S, system="discrete")


def _stable(n, seed, spread=(0.2, 0.8)):
    rng = np.random.default_rng(seed)
    alpha = rng.uniform(*spread, n)
    A = -0.5 * np.eye(n) + 0.3 * rng.normal(size=(n, n)) / np.sqrt(n)
    return alpha, A


def _brute_G(alpha, A, T, memory=None):
    """G_0 … G_T from explicit Ã_j = [A if j = 0] − diag(ψ(α, j+1)) with Gamma weights (Theorem 4)."""
    At = []
    for j in range(T):
        D = np.diag([psi(a, j + 1) for a in alpha])
        if memory is not None and j > memory:
            D = 0 * D
        At.append((A if j == 0 else 0) - D)
    return np.array(brute_transition(At, T))


# --------------------------------------------------------------------------- α = 0 against nctpy


@pytest.mark.parametrize("symmetric", [True, False])
def test_average_controllability_alpha0_is_nctpy_ave_control(symmetric):
    A = _connectome(12, 0, symmetric)
    rho = np.max(np.abs(np.linalg.eigvals(A)))
    T = int(np.ceil(np.log(1e-20) / np.log(rho)))          # ρ^{2T} far below rounding
    ac = average_controllability(np.zeros(12), A, horizon=T)
    ref = ave_control(A, system="discrete")
    np.testing.assert_allclose(ac, ref, rtol=1e-12)


def test_average_controllability_finite_horizon_is_nctpy_gramian_of_At():
    # nctpy's discrete gramian(A, T) sums k = 0 … T: our horizon T + 1
    A = _connectome(9, 1, symmetric=False)
    for T in (1, 2, 7):
        ac = average_controllability(np.zeros(9), A, horizon=T)
        np.testing.assert_allclose(ac, np.diag(nct_gramian(A.T, T - 1, system="discrete")), rtol=1e-13)


def test_modal_controllability_alpha0_is_nctpy_modal_control():
    A = _connectome(15, 2)
    np.testing.assert_allclose(modal_controllability(np.zeros(15), A), modal_control(A), atol=1e-13)


def test_modal_controllability_nonsymmetric_uses_left_eigenvectors():
    rng = np.random.default_rng(3)
    A = 0.3 * rng.normal(size=(6, 6))
    lam = np.linalg.eigvals(A)
    WL = np.linalg.inv(np.linalg.eig(A)[1]).conj().T        # columns ∝ left eigenvectors
    WL /= np.linalg.norm(WL, axis=0)
    order = [np.argmin(np.abs(lam - z)) for z in lam]
    ref = (np.abs(WL[:, order]) ** 2) @ (1 - np.abs(lam[order]) ** 2)
    np.testing.assert_allclose(modal_controllability(np.zeros(6), A), ref, atol=1e-12)


def test_steering_energy_alpha0_is_nctpy_minimum_energy():
    n = 10
    A = _connectome(n, 4)
    rng = np.random.default_rng(4)
    x0, xf = rng.normal(size=n), rng.normal(size=n)
    for S, T in ((list(range(n)), 12), ([0, 2, 3, 5, 7], 25)):
        mask = np.zeros(n)
        mask[S] = 1
        _, u, _ = get_control_inputs(A, T, np.diag(mask), x0, xf, system="discrete", S=np.zeros((n, n)))
        df = steering_energies(np.zeros(n), A, x0=x0, xd=xf, horizon=T, input_sets=[S])
        assert df.verified[0], df.note[0]
        np.testing.assert_allclose(df.energy_u[0], np.sum(u ** 2), rtol=1e-9)
        np.testing.assert_allclose(df.energy_u_tilde[0], np.sum(u ** 2), rtol=1e-9)


def test_gramian_metrics_alpha0_match_nctpy_infinite_horizon():
    n = 8
    A = _connectome(n, 5)
    S = [0, 1, 2, 4, 6]
    mask = np.zeros(n)
    mask[S] = 1
    m = gramian_metrics(np.zeros(n), A, inputs=S, horizon=600)
    assert m.resolved
    np.testing.assert_allclose(m.average_energy, average_energy_infinite(A, np.diag(mask), system="discrete"),
                               rtol=1e-8)
    Wc = np.diag(mask)
    import scipy.linalg as sl
    Winf = sl.solve_discrete_lyapunov(A, Wc @ Wc.T)
    ev = np.linalg.eigvalsh(Winf)
    np.testing.assert_allclose(m.lambda_min, ev[0], rtol=1e-8)
    np.testing.assert_allclose(m.worst_case_energy, 1 / ev[0], rtol=1e-8)
    np.testing.assert_allclose(m.logdet, np.sum(np.log(ev)), rtol=1e-10)
    np.testing.assert_allclose(m.trace, np.trace(Winf), rtol=1e-12)


# --------------------------------------------------------------------------- fractional: brute force


@pytest.mark.parametrize("memory", [None, 3])
def test_average_controllability_fractional_is_one_design_per_electrode(memory):
    alpha, A = _stable(5, 6)
    T = 25
    G = _brute_G(alpha, A, T, memory)
    ref = np.array([sum(np.sum(G[k][:, i] ** 2) for k in range(T)) for i in range(5)])
    np.testing.assert_allclose(average_controllability(alpha, A, horizon=T, memory=memory), ref, rtol=1e-12)
    # the same through the library's designs, one single-input design per electrode
    per = [np.sum(impulse_blocks(DTLFON(alpha, A, np.eye(5)[:, [i]]).loop(), T, memory=memory) ** 2)
           for i in range(5)]
    np.testing.assert_allclose(average_controllability(DTLFON(alpha, A), horizon=T, memory=memory), per,
                               rtol=1e-12)


def test_electrode_gramians_are_additive_and_match_designs():
    alpha, A = _stable(6, 7)
    T = 20
    W = electrode_gramians(alpha, A, horizon=T)
    S = [1, 3, 4]
    ref = gramian(impulse_blocks(DTLFON(alpha, A, np.eye(6)[:, S]).loop(), T))
    np.testing.assert_allclose(W[S].sum(axis=0), ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(np.trace(W, axis1=1, axis2=2), average_controllability(alpha, A, horizon=T))


def test_gramian_metrics_fractional_against_explicit_gramian():
    alpha, A = _stable(5, 8)
    T = 30
    G = _brute_G(alpha, A, T)
    S = [0, 2, 3]
    Wb = sum(G[k][:, S] @ G[k][:, S].T for k in range(T))
    ev = np.linalg.eigvalsh(Wb)
    m = gramian_metrics(alpha, A, inputs=S, horizon=T)
    assert m.resolved and m.rank == 5
    np.testing.assert_allclose(m.eigenvalues[::-1], ev, rtol=1e-7)
    np.testing.assert_allclose(m.trace, np.trace(Wb), rtol=1e-12)
    np.testing.assert_allclose(m.average_energy, np.sum(1 / ev), rtol=1e-7)
    # a general B matrix gives the same as its electrodes
    m2 = gramian_metrics(alpha, A, inputs=np.eye(5)[:, S], horizon=T)
    assert m2.inputs is None and np.isclose(m2.lambda_min, m.lambda_min, rtol=1e-10)


def test_gramian_metrics_unresolved_is_reported_not_a_number():
    A = np.diag([0.5, 0.3, -0.2])           # input at electrode 0 never reaches 1 and 2
    m = gramian_metrics(np.zeros(3), A, inputs=[0], horizon=10)
    assert not m.resolved and m.rank == 1
    assert np.isnan(m.worst_case_energy) and np.isnan(m.logdet) and np.isnan(m.average_energy)
    assert m.energy_lower_bound > 1e20 and "rank 1" in m.message
    assert m.as_dict()["logdet"] is None


# --------------------------------------------------------------------------- modes


def test_modes_uniform_order_solve_the_scalar_equation():
    rng = np.random.default_rng(9)
    A = 0.4 * rng.normal(size=(6, 6)) - 0.4 * np.eye(6)
    a = 0.55
    md = modes_mod.fractional_modes(np.full(6, a), A)
    assert md.complete and md.method == "uniform"
    lam = np.linalg.eigvals(A)
    d = md.zeros * (1 - 1 / md.zeros) ** a
    for v in d:       # every zero maps to an eigenvalue of A, each eigenvalue once
        assert np.min(np.abs(lam - v)) < 1e-10
    assert len(set(np.argmin(np.abs(lam[:, None] - d[None]), axis=0))) == md.zeros.size


def test_modes_block_diagonal_mixed_orders_are_the_blocks_modes():
    rng = np.random.default_rng(10)
    A1 = 0.3 * rng.normal(size=(3, 3)) - 0.4 * np.eye(3)
    A2 = 0.3 * rng.normal(size=(4, 4)) - 0.3 * np.eye(4)
    A = np.zeros((7, 7))
    A[:3, :3], A[3:, 3:] = A1, A2
    md = modes_mod.fractional_modes(np.r_[np.full(3, 0.3), np.full(4, 0.8)], A)
    ref = np.r_[modes_mod.fractional_modes(np.full(3, 0.3), A1).zeros,
                modes_mod.fractional_modes(np.full(4, 0.8), A2).zeros]
    assert md.complete and md.method == "continuation" and md.zeros.size == ref.size
    for z in md.zeros:
        assert np.min(np.abs(ref - z)) < 1e-10


def _diagonal_closed_form(alpha, a):
    """Zeros of z (1 − 1/z)^α = a in closed form for α ∈ {0, 0.5, 1, 2} (principal power, off [0, 1])."""
    if alpha == 0:
        cand = np.array([a], complex)
    elif alpha == 1:
        cand = np.array([1 + a], complex)
    elif alpha == 2:                       # (z − 1)² = a z
        cand = np.roots([1, -(2 + a), 1]).astype(complex)
    else:                                  # α = ½: z (z − 1) = a², then the principal square root decides
        cand = np.roots([1, -1, -a * a]).astype(complex)
        cand = cand[np.abs(cand * np.sqrt(1 - 1 / cand) - a) < 1e-12]
    on_cut = (np.abs(cand.imag) < 1e-14) & (cand.real >= 0) & (cand.real <= 1)
    return cand[~on_cut]


def test_modes_diagonal_A_mixed_orders_closed_forms():
    # the uncoupled model: diagonal A with one order per channel; det M(z) = Π_i (d_i(z) − a_ii)
    alpha = np.array([0.0, 0.5, 1.0, 2.0, 0.5, 1.0, 2.0, 0.5])
    a = np.array([-0.6, -0.4, 0.3, -5.0, 0.7, -1.5, -4.5, -0.9])   # no zero on the cut [0, 1]
    md = modes_mod.fractional_modes(alpha, np.diag(a))
    ref = np.concatenate([_diagonal_closed_form(al, ai) for al, ai in zip(alpha, a)])
    assert md.method == "diagonal" and md.complete, md.message
    assert md.zeros.size == ref.size == md.expected
    assert np.max(np.abs(np.sort_complex(md.zeros) - np.sort_complex(ref))) < 1e-10
    M = modes_mod.mode_matrix(alpha, np.diag(a), md.zeros)
    assert np.max(np.abs(np.einsum("mij,jm->mi", M, md.right))) < 1e-10          # M v = 0
    assert np.max(np.abs(np.einsum("im,mij->mj", md.left.conj(), M))) < 1e-10    # yᴴ M = 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_modes_diagonal_A_complete_and_counted_as_the_stability_test(seed):
    # 32 channels, orders in (0.1, 1.5): the continuation used to lose zero paths here
    import mpmath as mp

    from ecogsteer.core.model import stability_long_memory

    rng = np.random.default_rng(seed)
    alpha = rng.uniform(0.1, 1.5, 32)
    A = np.diag(rng.uniform(-0.9, 0.3, 32))
    md = modes_mod.fractional_modes(alpha, A)
    assert md.method == "diagonal" and md.complete, md.message
    assert md.n_unstable == int(stability_long_memory(alpha, A).measure)
    for i in range(0, 32, 4):   # each channel's zeros are roots of its own equation, by mpmath at 40 digits
        w = np.log(1 - 1 / md.zeros[np.abs(md.right[i]) == 1])    # in w = log(1 − 1/z): e^{αw} = a (1 − e^w)
        assert w.size >= 1
        with mp.workdps(40):
            for wj in w:     # (some zeros sit at |z| ~ 1e-16, next to the branch point: solved in w)
                # scaled by e^{−αw}: the same roots, and a function of order one at large Re w
                root = mp.findroot(lambda v, a=alpha[i], d=A[i, i]: 1 + d * mp.expm1(v) * mp.exp(-a * v),
                                   mp.mpc(wj.real, wj.imag))
                assert abs(complex(root) - wj) < 1e-11 * max(1, abs(wj))


def test_modes_count_of_a_diagonal_A_by_entries_is_the_channels_counts():
    # the count's determinants of a diagonal A come from its entries (no n × n slogdet): bit for bit the
    # diagonals of N and R⁻¹N, and the count is the sum of the 1 × 1 networks' counts (each by slogdet)
    rng = np.random.default_rng(12)
    n = 10
    alpha = rng.uniform(0.1, 1.8, n)
    A = np.diag(rng.uniform(-0.9, 0.4, n))
    w = rng.normal(size=50) + 1j * rng.uniform(-3, 3, 50)
    idx = np.arange(n)
    assert np.array_equal(modes_mod._N_diagonal(alpha, A, w), modes_mod._N(alpha, A, w)[:, idx, idx])
    assert np.array_equal(modes_mod._N_diagonal(alpha, A, w, scaled=True),
                          modes_mod._N_scaled(alpha, A, w)[:, idx, idx])
    total = modes_mod.count_zeros(alpha, A)[0]
    assert total == sum(modes_mod.count_zeros(alpha[[i]], A[[i]][:, [i]])[0] for i in range(n))
    assert total == modes_mod.fractional_modes(alpha, A).zeros.size


@pytest.mark.parametrize("seed", [103, 114])
def test_modes_continuation_keeps_both_zeros_of_a_conjugate_pair(seed):
    # coupled networks on which one path of a conjugate pair used to be lost (40 of 41, 42 of 43 zeros):
    # the zeros of a real network come in pairs, so the conjugate of every zero found is one too
    from ecogsteer.core.model import stability_long_memory

    rng = np.random.default_rng(seed)
    n = 32
    alpha = rng.uniform(0.2, 1.6, n)
    A = np.diag(rng.uniform(-0.9, 0.2, n)) + 0.3 / np.sqrt(n) * rng.standard_normal((n, n))
    md = modes_mod.fractional_modes(alpha, A)
    assert md.method == "continuation" and md.complete, md.message
    assert md.n_unstable == int(stability_long_memory(alpha, A).measure)
    z = md.zeros
    assert np.max(np.min(np.abs(z[:, None] - np.conj(z)[None, :]), axis=1)) < 1e-10   # closed under conjugation
    M = modes_mod.mode_matrix(alpha, A, z)
    assert np.max(np.linalg.norm(np.einsum("mij,jm->mi", M, md.right), axis=1) / np.linalg.norm(M, 2, axis=(1, 2))) < 1e-10
    _assert_mpmath_roots(alpha, A, z[np.argsort(-np.abs(z.imag))[:2]])   # the two of one complex pair, 40 digits


def _assert_mpmath_roots(alpha, A, zeros):
    """Each zero is a root of det(diag(z(1 − 1/z)^α) − A) found by mpmath at 40 digits from it."""
    import mpmath as mp

    n = len(alpha)
    with mp.workdps(40):
        def det(z):
            M = mp.matrix(n, n)
            for i in range(n):
                for j in range(n):
                    M[i, j] = -mp.mpf(A[i, j])
                M[i, i] += z * mp.power(1 - 1 / z, mp.mpf(alpha[i]))
            return mp.det(M)

        for z in zeros:
            root = mp.findroot(det, mp.mpc(z.real, z.imag))
            assert abs(complex(root) - z) < 1e-11 * max(1, abs(z))


def test_modes_agree_with_mpmath_roots_and_the_stability_test():
    from ecogsteer.core.model import stability_long_memory

    rng = np.random.default_rng(11)
    n = 4
    alpha = rng.uniform(0.1, 0.9, n)
    A = 0.6 * rng.normal(size=(n, n))
    md = modes_mod.fractional_modes(alpha, A)
    assert md.complete and md.zeros.size == md.expected
    rep = stability_long_memory(alpha, A)
    assert md.n_unstable == int(rep.measure)
    _assert_mpmath_roots(alpha, A, md.zeros)


def test_dominant_unstable_zero_sets_the_growth_rate():
    rng = np.random.default_rng(12)
    n = 5
    alpha = rng.uniform(0.3, 0.7, n)
    A = -0.3 * np.eye(n) + 0.2 * rng.normal(size=(n, n))
    A[0, 0] = 0.6                               # a real unstable mode
    md = modes_mod.fractional_modes(alpha, A)
    zmax = np.max(np.abs(md.zeros))
    assert zmax > 1.05
    G = _brute_G(alpha, A, 220)
    rate = (np.linalg.norm(G[220], 2) / np.linalg.norm(G[180], 2)) ** (1 / 40)
    assert abs(rate - zmax) < 5e-3


def test_modal_controllability_uniform_order_closed_form():
    A = _connectome(7, 13) - 0.5 * np.eye(7)
    a = 0.4
    lam, V = np.linalg.eigh(A)
    md = modes_mod.fractional_modes(np.full(7, a), A)
    assert md.complete
    # zero for each eigenvalue (the eigenvectors are the null vectors)
    z = np.array([md.zeros[np.argmin(np.abs(md.zeros * (1 - 1 / md.zeros) ** a - l))] for l in lam])
    ref = (V ** 2) @ (1 - np.abs(z) ** 2)
    np.testing.assert_allclose(modal_controllability(np.full(7, a), A), ref, atol=1e-12)


def test_modal_controllability_refuses_incomplete_modes():
    alpha, A = _stable(3, 14)
    md = modes_mod.fractional_modes(alpha, A)
    broken = modes_mod.FractionalModes(md.zeros[:-1], md.right[:, :-1], md.left[:, :-1], md.residuals[:-1],
                                       md.expected, False, md.method, "test")
    with pytest.raises(ControlError, match="needs every zero"):
        modal_controllability(alpha, A, modes=broken)
    with pytest.raises(ValueError, match="non-negative"):
        modes_mod.fractional_modes(np.array([0.5, -0.1, 0.2]), A)


def test_fast_continuation_matches_the_reference_continuation():
    """The one-LU predictor-corrector and the reference (Newton on det N, batched inverse) agree."""
    rng = np.random.default_rng(31)
    for n, lo, hi in ((4, 0.2, 0.9), (5, 0.7, 2.0), (6, 0.4, 1.6)):
        A = -0.5 * np.eye(n) + 0.35 * rng.normal(size=(n, n))
        alpha = rng.uniform(lo, hi, n)
        abar = float(alpha.mean())
        seeds = modes_mod._uniform_roots(abar, np.linalg.eigvals(A), modes_mod._end_bounds(alpha, A))
        fast, _ = modes_mod._track(alpha, A, abar, seeds)
        ref, _ = modes_mod._track(alpha, A, abar, seeds, reference=True)
        assert fast.size == ref.size > 0
        D = np.abs(fast[:, None] - ref[None, :])
        assert D.min(axis=1).max() < 1e-10 and D.min(axis=0).max() < 1e-10


def _common_average_network(n, seed):
    """A with A 1 = 0 (rows sum to zero), as estimated from common-average-referenced data."""
    rng = np.random.default_rng(seed)
    B = -0.4 * np.eye(n) + 0.3 * rng.normal(size=(n, n))
    return B @ (np.eye(n) - np.ones((n, n)) / n)


def test_singular_branch_point_uniform_order_closed_form():
    """M(1) = −A singular: the zero at z = 1 is cut off; the others solve z(1 − 1/z)^ᾱ = λ, λ ≠ 0."""
    from ecogsteer.core.model import stability_long_memory

    n, a = 5, 0.7
    A = _common_average_network(n, 41)
    A[0] *= 3.0                                     # an unstable mode (rows still sum to zero)
    lam = np.linalg.eigvals(A)
    lam = lam[np.abs(lam) > 1e-8]
    md = modes_mod.fractional_modes(np.full(n, a), A)
    assert md.complete and md.expected == n - 1 and md.branch_radius > 0, md.message
    for z in md.zeros:                              # one zero per nonzero eigenvalue (0 < ᾱ <= 1)
        assert np.min(np.abs(z * (1 - 1 / z) ** a - lam)) < 1e-9
    rep = stability_long_memory(np.full(n, a), A)
    assert rep.details["branch_point_singular"] and not rep.stable
    assert md.n_unstable == int(rep.measure) >= 1


def test_singular_branch_point_mixed_orders_match_mpmath_and_the_stability_test():
    from ecogsteer.core.model import stability_long_memory

    n = 5
    A = _common_average_network(n, 42)
    alpha = np.random.default_rng(43).uniform(0.7, 1.9, n)
    md = modes_mod.fractional_modes(alpha, A)
    assert md.complete and md.branch_radius > 0, md.message
    assert md.n_unstable == int(stability_long_memory(alpha, A).measure)
    _assert_mpmath_roots(alpha, A, md.zeros)


def test_modes_with_orders_above_one_match_mpmath_and_the_stability_test():
    """Estimated orders reach 2 (pt01): one eigenvalue can then give no zero or two."""
    from ecogsteer.core.model import stability_long_memory

    rng = np.random.default_rng(25)
    n = 4
    A = -0.6 * np.eye(n) + 0.3 * rng.normal(size=(n, n))
    for alpha in (np.full(n, 1.5), rng.uniform(0.7, 2.0, n)):
        md = modes_mod.fractional_modes(alpha, A)
        assert md.complete, md.message
        assert md.n_unstable == int(stability_long_memory(alpha, A).measure)
        _assert_mpmath_roots(alpha, A, md.zeros)
    # a single order: every zero solves z(1 − 1/z)^ᾱ = λ for an eigenvalue λ of A
    md = modes_mod.fractional_modes(np.full(n, 1.5), A)
    lam = np.linalg.eigvals(A)
    for z in md.zeros:
        assert np.min(np.abs(lam - z * (1 - 1 / z) ** 1.5)) < 1e-9


# --------------------------------------------------------------------------- steering energies


def test_single_electrode_network_change_energy_matches_brute_force():
    """B = e_i: the achieved loop is N(β, A − e_i e_iᵀ(A − A_d)) with β_i = α_d,i (errata 5)."""
    n, T = 4, 30
    alpha, A = _stable(n, 15)
    rng = np.random.default_rng(15)
    A_d = A + 0.1 * rng.normal(size=(n, n))
    alpha_d = np.clip(alpha - 0.15, 0.0, 1.0)
    x0, xd = rng.normal(size=n), rng.normal(size=n)
    df = steering_energies(alpha, A, x0=x0, xd=xd, horizon=T, target=(alpha_d, A_d))
    for i in range(n):
        beta = alpha.copy()
        beta[i] = alpha_d[i]
        A_eff = A.copy()
        A_eff[i] = A_d[i]
        G = _brute_G(beta, A_eff, T)
        C_T = np.column_stack([G[T - 1 - j][:, i] for j in range(T)])
        b = xd - G[T] @ x0
        u = np.linalg.lstsq(C_T, b, rcond=None)[0]
        assert df.verified[i], df.note[i]
        np.testing.assert_allclose(df.energy_u_tilde[i], u @ u, rtol=1e-7)
        assert df.design_status[i] == "parameters_unreachable"


def test_unreachable_and_unverifiable_energies_are_not_numbers():
    A = np.diag([0.5, 0.3, -0.2])
    df = steering_energies(np.zeros(3), A, x0=np.ones(3), xd=np.zeros(3) + 0.5, horizon=10)
    assert not df.verified.any() and df.energy_u.isna().all()
    assert (df.design_status == "state_unreachable").all()
    # an original network that grows by ~1e20 over the horizon: the float64 replay cannot verify
    rng = np.random.default_rng(16)
    A = 3.0 * np.eye(3) + 0.1 * rng.normal(size=(3, 3))
    df = steering_energies(np.zeros(3), A, x0=np.ones(3), xd=np.ones(3), horizon=45, input_sets=[[0, 1, 2]])
    assert not df.verified[0] and np.isnan(df.energy_u[0])
    assert "amplifies rounding" in df.note[0]
    # growth beyond the float64 range: a row that says so, not an exception
    df = steering_energies(np.zeros(3), 40 * np.eye(3), x0=np.ones(3), xd=np.ones(3), horizon=300,
                           input_sets=[[0, 1, 2]])
    assert df.design_status[0] == "diverged" and not df.verified[0] and "float64" in df.note[0]


# --------------------------------------------------------------------------- actuator selection


def _all_sets_objective(alpha, A, T, k, f):
    G = _brute_G(alpha, A, T)
    n = len(alpha)
    best = []
    for j in range(1, k + 1):
        vals = {S: f(sum(G[t][:, list(S)] @ G[t][:, list(S)].T for t in range(T)), S)
                for S in itertools.combinations(range(n), j)}
        best.append(max(vals.values()))
    return np.array(best)


def test_greedy_trace_is_exhaustive_and_top_k_average_controllability():
    alpha, A = _stable(7, 17)
    sel = select_actuators(alpha, A, k=4, horizon=20, objective="trace")
    ac = average_controllability(alpha, A, horizon=20)
    assert sorted(sel.chosen) == sorted(np.argsort(ac)[-4:].tolist())
    np.testing.assert_allclose(sel.gap, 0.0, atol=1e-12)
    ref = _all_sets_objective(alpha, A, 20, 4, lambda W, S: np.trace(W))
    np.testing.assert_allclose(sel.best, ref, rtol=1e-12)
    assert "modular" in sel.guarantee


def test_greedy_logdet_gap_and_submodular_guarantee():
    alpha, A = _stable(7, 18)
    T, k = 15, 4
    sel = select_actuators(alpha, A, k=k, horizon=T, objective="logdet")
    eps = sel.eps
    ref = _all_sets_objective(alpha, A, T, k, lambda W, S: np.linalg.slogdet(W + eps * np.eye(7))[1])
    np.testing.assert_allclose(sel.best, ref, rtol=1e-9)
    assert np.all(sel.gap >= 0)
    np.testing.assert_allclose(sel.gap, sel.best - sel.values, atol=1e-9)
    f0 = 7 * np.log(eps)                          # log det(εI), the empty set
    assert np.all(sel.values - f0 >= (1 - 1 / np.e) * (sel.best - f0) - 1e-9)
    ex = select_actuators(alpha, A, k=k, horizon=T, objective="logdet", method="exhaustive")
    assert ex.chosen == ex.best_sets[-1] and np.allclose(ex.values, sel.best)


def test_greedy_lambda_min_and_energy_report_their_gap():
    alpha, A = _stable(6, 19)
    T, k = 20, 3
    sel = select_actuators(alpha, A, k=k, horizon=T, objective="lambda_min")
    ref = _all_sets_objective(alpha, A, T, k, lambda W, S: np.linalg.eigvalsh(W)[0])
    np.testing.assert_allclose(sel.best[1:], ref[1:], rtol=1e-6)    # above the rounding floor
    assert np.all(sel.gap >= 0) and "no approximation guarantee" in sel.guarantee
    rng = np.random.default_rng(19)
    x0, xd = rng.normal(size=6), rng.normal(size=6)
    sel = select_actuators(alpha, A, k=k, horizon=T, objective="energy", x0=x0, xd=xd)
    G = _brute_G(alpha, A, T)
    b = xd - G[T] @ x0
    ref = -_all_sets_objective(alpha, A, T, k, lambda W, S: -b @ np.linalg.solve(W + sel.eps * np.eye(6), b))
    np.testing.assert_allclose(sel.best, ref, rtol=1e-7)
    assert np.all(sel.gap >= 0)
    tab = sel.table()
    assert list(tab.k) == [1, 2, 3] and tab.verified.all()
    exact = steering_energies(alpha, A, x0=x0, xd=xd, horizon=T, input_sets=[sel.chosen[:j] for j in (1, 2, 3)])
    np.testing.assert_allclose(tab.energy_u_verified, exact.energy_u, rtol=1e-12)


def test_greedy_energy_into_a_target_network():
    n, T = 5, 20
    alpha, A = _stable(n, 20)
    rng = np.random.default_rng(20)
    A_d = A + 0.1 * rng.normal(size=(n, n))
    alpha_d = np.clip(alpha - 0.1, 0, 1)
    x0, xd = rng.normal(size=n), rng.normal(size=n)
    sel = select_actuators(alpha, A, k=2, horizon=T, objective="energy", x0=x0, xd=xd, target=(alpha_d, A_d))
    assert sel.best is not None and np.all(sel.gap >= 0) and sel.verified is not None
    assert "achieved loop itself depends on S" in sel.guarantee
    # the size-1 exhaustive optimum is the smallest single-electrode design energy (regularisation aside)
    df = steering_energies(alpha, A, x0=x0, xd=xd, horizon=T, target=(alpha_d, A_d))
    assert sel.best_sets[0][0] == int(np.nanargmin(df.energy_u_tilde))


def test_selection_errors_name_the_argument():
    alpha, A = _stable(4, 21)
    with pytest.raises(ControlError, match="objective"):
        select_actuators(alpha, A, k=2, horizon=5, objective="volume")
    with pytest.raises(ControlError, match="k must be"):
        select_actuators(alpha, A, k=5, horizon=5)
    with pytest.raises(ControlError, match="needs x0 and xd"):
        select_actuators(alpha, A, k=1, horizon=5, objective="energy")
    with pytest.raises(ControlError, match="out of range"):
        gramian_metrics(alpha, A, inputs=[7], horizon=5)
    with pytest.raises(ControlError, match="horizon"):
        average_controllability(alpha, A, horizon=0)
    with pytest.raises(ControlError, match="exceeds exhaustive_limit"):
        select_actuators(alpha, A, k=3, horizon=5, method="exhaustive", exhaustive_limit=3)


# --------------------------------------------------------------------------- time-resolved


def _windows(W, n, seed):
    rng = np.random.default_rng(seed)
    base = -0.5 * np.eye(n) + 0.2 * rng.normal(size=(n, n)) / np.sqrt(n)
    al = rng.uniform(0.2, 0.8, (W, n))
    A = base[None] + 0.02 * rng.normal(size=(W, n, n))
    X = rng.normal(size=(W, n))
    tgt = DTLFON(np.clip(al[0] - 0.1, 0, 1), base + 0.05 * rng.normal(size=(n, n)))
    return al, A, X, tgt, rng.normal(size=n)


def test_time_resolved_map_matches_per_window_calls():
    al, A, X, tgt, xt = _windows(3, 4, 22)
    cm = time_resolved_control(al, A, sfreq=100.0, horizon_seconds=0.123, target=tgt, states=X,
                               target_state=xt, t_start=[0, 1, 2], t_stop=[1, 2, 3], channels=list("abcd"))
    assert cm.horizon == 12
    for w in range(3):
        np.testing.assert_allclose(cm.average_controllability[w], average_controllability(al[w], A[w], horizon=12))
        fwd = steering_energies(al[w], A[w], x0=X[w], xd=xt, horizon=12, target=tgt, input_sets=[range(4)])
        back = steering_energies(tgt, x0=xt, xd=X[w], horizon=12, target=(al[w], A[w]), input_sets=[range(4)])
        np.testing.assert_allclose(cm.energy_to_target[w], fwd.energy_u[0], rtol=1e-12)
        np.testing.assert_allclose(cm.energy_from_target[w], back.energy_u[0], rtol=1e-12)
    assert cm.to_target.verified.all() and cm.from_target.verified.all()
    ch = cm.channel_table()
    assert ch.shape == (12, 5) and list(ch.channel[:4]) == list("abcd")
    wt = cm.window_table()
    assert list(wt.columns[:3]) == ["window", "t_start", "t_stop"] and "energy_u_to_target" in wt


def test_time_resolved_parallel_equals_serial_and_reports_progress():
    al, A, X, tgt, xt = _windows(4, 3, 23)
    seen = []
    a = time_resolved_control(al, A, sfreq=50.0, horizon_seconds=0.2, target=tgt, states=X, target_state=xt,
                              progress=lambda d, t: seen.append((d, t)))
    b = time_resolved_control(al, A, sfreq=50.0, horizon_seconds=0.2, target=tgt, states=X, target_state=xt,
                              n_jobs=2)
    assert seen[-1] == (4, 4) and len(seen) == 4
    np.testing.assert_array_equal(a.average_controllability, b.average_controllability)
    np.testing.assert_array_equal(a.energy_to_target, b.energy_to_target)


def test_time_resolved_marks_windows_beyond_float64():
    al, A, X, tgt, xt = _windows(3, 3, 26)
    al[1] = 0.0
    A[1] = 40 * np.eye(3)                     # grows 40^k: beyond float64 within 300 steps
    cm = time_resolved_control(al, A, sfreq=1000.0, horizon_seconds=0.3, target=tgt, states=X, target_state=xt)
    assert cm.diverged == (1,) and np.all(np.isinf(cm.average_controllability[1]))
    assert np.all(np.isfinite(cm.average_controllability[[0, 2]]))
    assert cm.to_target.design_status[1] == "diverged" and np.isnan(cm.energy_to_target[1])


def test_time_resolved_errors():
    al, A, X, _, _ = _windows(2, 3, 24)
    with pytest.raises(ControlError, match="A must have shape"):
        time_resolved_control(al, A[:, :2], sfreq=10.0, horizon_seconds=1.0)
    with pytest.raises(ControlError, match="shorter than one sample"):
        time_resolved_control(al, A, sfreq=10.0, horizon_seconds=0.01)
    with pytest.raises(ControlError, match="need target and target_state"):
        time_resolved_control(al, A, sfreq=10.0, horizon_seconds=1.0, states=X)
    bad = A.copy()
    bad[1, 0, 0] = np.nan
    with pytest.raises(ControlError, match="window model 1"):
        time_resolved_control(al, bad, sfreq=10.0, horizon_seconds=1.0)


def test_docstring_examples_run():
    for mod in (C, modes_mod, oz_mod):
        res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS)
        assert res.failed == 0 and res.attempted > 0, mod.__name__


# --------------------------------------------------------------------------- real data


PT01 = "ds003029_pt01_sz1_ezfragility/pt01EcoG.rda"
#: metaData$sozNames of the pt01 file (data README)
PT01_SOZ = ["ATT1", "ATT2", "AD1", "AD2", "AD3", "AD4", "PD1", "PD2", "PD3", "PD4"]


def test_pt01_controllability_modes_and_onset_zone(data_dir):
    from ecogsteer.core.model import stability_long_memory
    from ecogsteer.core.onset_zone import onset_zone_statistics
    from ecogsteer.pipeline.estimate import estimate_recording

    path = data_dir / PT01  # data_dir has checked every file
    est = estimate_recording(path, window=1.0, progress=False)
    al, A = est.alpha[0], est.A[0]
    n = al.size
    assert al.max() > 1                          # estimated orders above one: the general count is needed
    ac = average_controllability(al, A, horizon=100)
    per = [np.sum(impulse_blocks(DTLFON(al, A, np.eye(n)[:, [i]]).loop(), 100) ** 2) for i in range(n)]
    np.testing.assert_allclose(ac, per, rtol=1e-10)
    md = modes_mod.fractional_modes(al, A)
    assert md.complete, md.message
    assert md.n_unstable == int(stability_long_memory(al, A).measure)
    mc = modal_controllability(al, A, modes=md)
    assert mc.shape == (n,) and np.all(np.isfinite(mc))
    soz = [c for c in PT01_SOZ if c in est.channels]
    res = onset_zone_statistics(ac, soz, channels=est.channels, metric="average_controllability")
    assert res.n_onset == len(soz) >= 8 and 0 <= res.auc <= 1 and 0 < res.p_value <= 1
    assert "Exploratory" in res.note
