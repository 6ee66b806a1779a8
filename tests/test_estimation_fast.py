"""The fast paths of ``ecogsteer.estimation`` (profile, lasso, window) against simple direct computations (small cases)."""

import unittest.mock

import numpy as np
import pytest
from scipy import fft as sp_fft
from scipy.special import binom

from ecogsteer.errors import EstimationError
from ecogsteer.estimation import _basis, lasso, profile
from ecogsteer.estimation import window as est
from ecogsteer.estimation.lasso import lasso_admm
from ecogsteer.estimation.profile import profile_alpha
from ecogsteer.estimation.wavelet import haar_alpha
from ecogsteer.estimation.window import fit_window


def _walk(K, n, seed):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.standard_normal((K, n)), axis=0) * 0.1 + rng.standard_normal((K, n))


def lasso_one_row(y, B, lam, max_iter=100, abstol=1e-4, reltol=1e-2):
    """Boyd's lasso ADMM for one right-hand side, written plainly (explicit solve each iteration)."""
    p = B.shape[1]
    rho = 1.0 / lam
    M = B.T @ B + rho * np.eye(p)
    z = np.zeros(p)
    w = np.zeros(p)
    for k in range(max_iter):
        x = np.linalg.solve(M, B.T @ y + rho * (z - w))
        z_old = z
        v = x + w
        z = np.sign(v) * np.maximum(np.abs(v) - lam / rho, 0.0)
        w = w + x - z
        eps_pri = np.sqrt(p) * abstol + reltol * max(np.linalg.norm(x), np.linalg.norm(z))
        eps_dual = np.sqrt(p) * abstol + reltol * np.linalg.norm(rho * w)
        if np.linalg.norm(x - z) < eps_pri and np.linalg.norm(rho * (z - z_old)) < eps_dual:
            return z, k + 1
    return z, max_iter


def _admm_inputs(Y, B, lam):
    rho = 1.0 / lam
    Minv = np.linalg.inv(B.T @ B + rho * np.eye(B.shape[1]))
    return (Y @ B) @ Minv, rho * Minv, rho, lam / rho, np.sqrt(B.shape[1]) * 1e-4, 1e-2, 100


@pytest.mark.parametrize("shape", [(6, 3), (3, 5), (8, 8)])
def test_lasso_compiled_and_batched_paths_equal_the_plain_loop(shape):
    rng = np.random.default_rng(sum(shape))
    m, p = shape
    B = rng.standard_normal(shape)
    Y = rng.standard_normal((150, m)) * rng.choice([0.05, 1, 5], size=(150, 1))
    loop = [lasso_one_row(y, B, 0.5) for y in Y]
    U_ref = np.array([u for u, _ in loop])
    it_ref = np.array([k for _, k in loop])
    U, it = lasso_admm(Y, B, 0.5, return_iterations=True)  # compiled loop (Numba is a dependency)
    assert lasso._compiled_admm() is not None
    np.testing.assert_allclose(U, U_ref, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(it, it_ref)
    with unittest.mock.patch.object(lasso, "_compiled_admm", lambda: None):  # the batched NumPy path
        U_np, it_np = lasso_admm(Y, B, 0.5, return_iterations=True)
    np.testing.assert_allclose(U_np, U_ref, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(it_np, it_ref)
    assert it_ref.min() < it_ref.max()  # rows really stop at different iterations


def test_lasso_kernel_interpreted_equals_compiled():
    rng = np.random.default_rng(7)
    B = rng.standard_normal((5, 3))
    Y = rng.standard_normal((40, 5))
    args = _admm_inputs(Y, B, 0.5)
    out_py, it_py = np.empty((40, 3)), np.empty(40, np.int64)
    lasso._admm_loop(*args, out_py, it_py)  # the same source, run by the interpreter
    out_c, it_c = lasso._admm(*args)
    np.testing.assert_allclose(out_c, out_py, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(it_c, it_py)


def test_lasso_zero_iterations_and_bad_max_iter():
    rng = np.random.default_rng(0)
    U, it = lasso_admm(rng.standard_normal((5, 3)), np.eye(3), max_iter=0, return_iterations=True)
    assert np.all(U == 0) and np.all(it == 0)
    with pytest.raises(EstimationError, match="max_iter"):
        lasso_admm(np.ones((2, 2)), np.eye(2), max_iter=-1)
    with pytest.raises(EstimationError, match="max_iter"):
        lasso_admm(np.ones((2, 2)), np.eye(2), max_iter=2.5)


def _design(x, memory=None):
    return _basis._Design(x, None, memory)


@pytest.mark.parametrize("K,n", [(300, 3), (200, 12)])
def test_cholesky_qr_design_equals_least_squares(K, n):
    x = _walk(K, n, K + n)
    d = _design(x)
    X = x[:-1]
    assert d.rank == n and _basis._cholesky_qr2(X) is not None
    np.testing.assert_allclose(d.Ur @ d.Ur.T, np.eye(n), atol=1e-13)  # orthonormal rows
    D = np.random.default_rng(1).standard_normal((n, K - 1))
    coef = np.linalg.lstsq(X, D.T, rcond=None)[0].T
    np.testing.assert_allclose(d.coupling(D), coef, rtol=0, atol=1e-10 * np.abs(coef).max())
    np.testing.assert_allclose(d.residual(D), D - coef @ X.T, rtol=0, atol=1e-10 * np.abs(D).max())


def test_rank_deficient_design_falls_back_to_the_svd():
    x = _walk(400, 6, 3)
    x = x - x.mean(axis=1, keepdims=True)  # common average reference: rank 5
    assert _basis._cholesky_qr2(x[:-1]) is None
    d = _design(x)
    assert d.rank == np.linalg.matrix_rank(x[:-1]) == 5
    D = np.random.default_rng(2).standard_normal((6, 399))
    coef = np.linalg.lstsq(x[:-1], D.T, rcond=None)[0].T  # minimum norm
    np.testing.assert_allclose(d.coupling(D), coef, atol=1e-9)


@pytest.mark.parametrize("n,hist", [(3, 0), (12, 40)])
def test_window_basis_extended_from_its_training_part_equals_least_squares(n, hist):
    """The window's basis and residual Grams carried over from its training part (fit_window's holdout split).

    Reference: least squares by ``numpy.linalg.lstsq`` on all rows, and the explicit-residual Grams
    (``_residual_grams``) and Householder triangles (``method="qr"``) of the window on its own.
    """
    x = _walk(300 + hist, n, n)
    h, w = (x[:hist], x[hist:]) if hist else (None, x)
    K_tr = 240
    part = _basis._Design(w[:K_tr], h, None)
    d = _basis._Design(w, h, None, extends=part)
    assert d.extension is not None and d.extends is part and d.rank == n
    X = w[:-1]
    np.testing.assert_allclose(d.Ur @ d.Ur.T, np.eye(n), atol=1e-13)
    np.testing.assert_allclose(d.Ur.T @ (d.Ur @ X), X, atol=1e-12 * np.abs(X).max())  # spans the regressors
    D = np.random.default_rng(3).standard_normal((n, 299))
    coef = np.linalg.lstsq(X, D.T, rcond=None)[0].T
    np.testing.assert_allclose(d.coupling(D), coef, rtol=0, atol=1e-10 * np.abs(coef).max())
    red, red_tr = profile._reduced(d, 2.5, part)
    alone, _ = profile._reduced(_basis._Design(w, h, None), 2.5)
    tri, tri_tr = profile._reduced(d, 2.5, part, method="qr")
    grid = profile.profile_grid(2.5)
    for got, ref in ((red, alone), (red, tri), (red_tr, tri_tr)):
        np.testing.assert_allclose(got.rss_grid(grid), ref.rss_grid(grid), rtol=1e-11)
    for a in (0.0, 0.7, 1.9):  # against the residual of lstsq of the exact difference
        Da = d.diff(np.full(n, a))
        r = Da - np.linalg.lstsq(X, Da.T, rcond=None)[0].T @ X.T
        np.testing.assert_allclose(red.rss(np.full(n, a), np.arange(n)), np.einsum("ik,ik->i", r, r), rtol=1e-10)
    lam = np.full(n, 3.0 * d.mean_square)  # the penalised profile uses the carried-over projections
    np.testing.assert_allclose(red.penalised(lam).rss_grid(grid), alone.penalised(lam).rss_grid(grid), rtol=1e-11)


def test_window_basis_is_factored_alone_when_the_part_is_rank_deficient():
    x = _walk(300, 5, 4)
    x[:240, 4] = x[:240, 3]  # a duplicated channel in the training part only
    part = _basis._Design(x[:240], None, None)
    assert part.rank == 4
    d = _basis._Design(x, None, None, extends=part)
    assert d.extension is None and d.rank == 5
    fit = fit_window(x, holdout=0.2, ci=False)
    assert np.all(np.isfinite(fit.alpha)) and np.isfinite(fit.rel_err_persistence)


@pytest.mark.parametrize("K", [8, 64, 513])
def test_haar_alpha_equals_normalised_transform(K):
    x = _walk(K, 4, K)
    out = []
    for c in x.T:  # orthonormal Haar, variances with ddof=1, np.polyfit
        s = c - c.mean()
        J = int(np.floor(np.log2(K)))
        logv = []
        for _ in range(J - 1):
            m = len(s) // 2
            d = (s[1 : 2 * m : 2] - s[: 2 * m : 2]) / np.sqrt(2)
            s = (s[: 2 * m : 2] + s[1 : 2 * m : 2]) / np.sqrt(2)
            logv.append(np.log2(np.var(d, ddof=1)))
        out.append(np.polyfit(np.arange(1, J), logv, 1)[0] / 2)
    np.testing.assert_allclose(haar_alpha(x), out, rtol=0, atol=1e-12)


def test_haar_alpha_zero_detail_variance_is_an_error():
    x = _walk(64, 3, 0)
    x[:, 1] = np.repeat([0.0, 1.0], 32)  # a step: every detail but one is zero
    with pytest.raises(EstimationError, match=r"zero variance in channel\(s\) \[1\]") as exc:
        haar_alpha(x)
    assert exc.value.channels == (1,)


def test_kernel_basis_spans_the_gl_kernels():
    n_terms, amax = 400, 2.5
    nodes, basis, coeffs = profile._kernel_basis(n_terms, amax)
    np.testing.assert_allclose(basis @ basis.T, np.eye(basis.shape[0]), atol=1e-13)
    j = np.arange(n_terms)
    for a in (0.0, 0.37, 1.0, 1.91, 2.5):  # ψ(α, j) = (−1)^j C(α, j), projected on the basis
        psi = (-1.0) ** j * binom(a, j)
        np.testing.assert_allclose(basis.T @ (basis @ psi), psi, atol=1e-13)
    assert not basis.flags.writeable and profile._kernel_basis(n_terms, amax) is profile._kernel_basis(n_terms, amax)


def _direct_rss(x, i, a, memory=None):
    K = len(x)
    J = K if memory is None else memory + 1
    j = np.arange(J)
    d = np.convolve(x[:, i], (-1.0) ** j * binom(a, j))[:K][1:]
    X = x[:-1]
    r = d - X @ np.linalg.lstsq(X, d, rcond=None)[0]
    return r @ r


@pytest.mark.parametrize("K,n,memory", [(160, 4, None), (120, 3, 30), (12, 2, None), (7, 2, None)])
def test_reduced_model_rss_equals_direct_regression(K, n, memory):
    # K = 12 and 7: fewer equations than basis kernels (the triangles are padded with zeros)
    x = _walk(K, n, K)
    d = _design(x, memory)
    red, _ = profile._reduced(d, 2.5)
    grid = np.array([0.0, 0.3, 0.95, 1.6, 2.5])
    R = red.rss_grid(grid)
    ref = np.array([[_direct_rss(x, i, a, memory) for i in range(n)] for a in grid])
    np.testing.assert_allclose(R, ref, rtol=1e-9, atol=1e-12 * ref.max())
    np.testing.assert_allclose(red.rss(np.full(n, 0.7), np.arange(n)),
                               [_direct_rss(x, i, 0.7, memory) for i in range(n)], rtol=1e-9)


def test_reduced_training_part_equals_its_own_regression():
    x = _walk(200, 3, 9)
    d, tr = _design(x), _design(x[:150])
    _, red_tr = profile._reduced(d, 2.5, tr)
    ref = [_direct_rss(x[:150], i, 1.3) for i in range(3)]
    np.testing.assert_allclose(red_tr.rss(np.full(3, 1.3), np.arange(3)), ref, rtol=1e-9)


def test_profile_threads_give_the_same_answer():
    x = _walk(300, 6, 4)
    a = profile_alpha(x)
    with unittest.mock.patch.object(profile, "_CHUNK", 1 << 12), sp_fft.set_workers(2):  # several chunks
        b = profile_alpha(x)
    np.testing.assert_array_equal(a.alpha, b.alpha)
    np.testing.assert_array_equal(a.ci, b.ci)


def test_short_window_profile_fit():
    x = _walk(9, 2, 5)  # q > K − 1
    fit = fit_window(x, ci=False, holdout=0, coupling="ls")
    for i in range(2):
        assert fit.rss[i] <= _direct_rss(x, i, 0.5) * (1 + 1e-9)
    np.testing.assert_allclose(fit.rss, [_direct_rss(x, i, fit.alpha[i]) for i in range(2)], rtol=1e-9)


def test_holdout_of_the_wavelet_estimator():
    # the wavelet estimator keeps least squares (the published method); its model on the training part
    x = _walk(300, 3, 6)
    fit = fit_window(x, estimator="wavelet", holdout=0.25)
    K_tr = 225
    tr = fit_window(x[:K_tr], estimator="wavelet", holdout=0)
    assert fit.coupling == tr.coupling == "ls"
    j = np.arange(21)
    D = np.column_stack([np.convolve(x[:, i], (-1.0) ** j * binom(tr.alpha[i], j))[:300] for i in range(3)])
    e_model = D[K_tr:] - x[K_tr - 1 : -1] @ tr.A.T
    e_pers = x[K_tr:] - x[K_tr - 1 : -1]
    e_lin = x[K_tr:] - 2 * x[K_tr - 1 : -1] + x[K_tr - 2 : -2]
    np.testing.assert_allclose(fit.rel_err_persistence, np.linalg.norm(e_model) / np.linalg.norm(e_pers), rtol=1e-9)
    np.testing.assert_allclose(fit.rel_err_linear, np.linalg.norm(e_model) / np.linalg.norm(e_lin), rtol=1e-9)


def test_haar_alpha_leaves_out_a_zero_variance_level_of_one_channel():
    # integer (quantised) data whose coarsest level (two details) has zero variance in channel 0:
    # block sums q of 4 samples with q1 − q0 = q3 − q2
    x0 = np.array([1, 4, 2, 7, 3, 0, 5, 9, 2, 2, 8, 1, 6, 3, 4, 3], dtype=float)
    q = x0.reshape(4, 4).sum(axis=1)
    assert q[1] - q[0] == q[3] - q[2]
    x = np.column_stack([x0, np.arange(16.0) ** 1.5])
    s = x[:, 0] - x[:, 0].mean()
    logv = []
    for _level in (1, 2):
        m = s.size // 2
        d = (s[1 : 2 * m : 2] - s[: 2 * m : 2]) / np.sqrt(2)
        s = (s[: 2 * m : 2] + s[1 : 2 * m : 2]) / np.sqrt(2)
        logv.append(np.log2(np.var(d, ddof=1)))
    got = haar_alpha(x)
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got[0], np.polyfit([1, 2], logv, 1)[0] / 2, atol=1e-12)


@pytest.mark.parametrize("K,n,memory,seed", [(160, 4, None, 1), (400, 8, None, 2), (120, 3, 30, 3), (12, 2, None, 4),
                                             (300, 6, None, 5)])
def test_gram_reduced_model_equals_the_householder_reference(K, n, memory, seed):
    # fast path (Gram of the explicit residual) vs reference (Householder triangles), and both vs direct
    x = _walk(K, n, seed)
    d = _design(x, memory)
    tr = _design(x[: int(0.8 * K)], memory) if K > 100 else None
    fast, fast_tr = profile._reduced(d, 2.5, tr)
    ref, ref_tr = profile._reduced(d, 2.5, tr, method="qr")
    assert fast.M is not None and ref.S is not None
    grid = np.linspace(0.0, 2.5, 251)
    Rf, Rr = fast.rss_grid(grid), ref.rss_grid(grid)
    np.testing.assert_allclose(Rf, Rr, rtol=1e-11)
    for a in (0.3, 1.7):
        np.testing.assert_allclose(fast.rss(np.full(n, a), np.arange(n)),
                                   [_direct_rss(x, i, a, memory) for i in range(n)], rtol=1e-9)
    if tr is not None:
        np.testing.assert_allclose(fast_tr.rss_grid(grid), ref_tr.rss_grid(grid), rtol=1e-11)
    pf, _ = profile._profile(fast, 2.5, profile._GRID_STEP, profile._XTOL, True, 0.95, profile._CI_XTOL)
    pr, _ = profile._profile(ref, 2.5, profile._GRID_STEP, profile._XTOL, True, 0.95, profile._CI_XTOL)
    np.testing.assert_array_equal(np.argmin(pf.rss_grid, axis=0), np.argmin(pr.rss_grid, axis=0))
    np.testing.assert_allclose(pf.alpha, pr.alpha, rtol=0, atol=2 * profile._XTOL)  # each within xtol of the argmin
    np.testing.assert_allclose(pf.ci, pr.ci, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(pf.ambiguous, pr.ambiguous)
    np.testing.assert_array_equal(pf.at_bound, pr.at_bound)


@pytest.mark.parametrize("m,k,n,stride", [(40, 300, 7, 512), (3, 9, 2, 9), (1, 5, 1, 16), (12, 64, 12, 64)])
def test_fused_projection_subtraction_equals_the_plain_residual_and_lstsq(m, k, n, stride):
    # the fast path (copy, then dgemm with beta = 1 on the copy) vs the two-product reference and vs lstsq
    rng = np.random.default_rng(m + k)
    E = rng.standard_normal((m, stride + 3))[:, 1 : 1 + k]  # rows with a foreign stride, as the FFT rows
    X = rng.standard_normal((k, n))
    Ur = np.ascontiguousarray(np.linalg.qr(X)[0].T)
    R = np.empty((m, k))
    profile._subtract_projection(E, Ur, R)
    np.testing.assert_array_equal(R, E - (E @ Ur.T) @ Ur)  # same operations, same rounding
    direct = E.T - X @ np.linalg.lstsq(X, E.T, rcond=None)[0]  # independent: the least-squares residual
    np.testing.assert_allclose(R, direct.T, rtol=0, atol=1e-12 * np.abs(E).max())
    R_f = np.empty((k, m)).T  # not C-contiguous: the plain formula
    profile._subtract_projection(E, Ur, R_f)
    np.testing.assert_array_equal(R_f, R)


def test_estimation_entry_points_run_on_one_blas_thread():
    # the entry points choose their own BLAS threads (one) whatever the caller set
    from threadpoolctl import threadpool_info, threadpool_limits

    seen = []
    real = est.hf_score

    def spy(x):
        seen.append({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})
        return real(x)

    with unittest.mock.patch.object(est, "hf_score", spy), threadpool_limits(2, user_api="blas"):
        outside = {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}
        fit_window(_walk(200, 3, 1), holdout=0)
    assert outside == {2} and seen == [{1}]


def test_blas_limit_sees_libraries_loaded_after_its_controller(monkeypatch):
    # the cached controller is remade once a module has been imported since (it may have loaded a BLAS)
    import sys
    import types

    from threadpoolctl import threadpool_info, threadpool_limits

    from ecogsteer.core import _threads

    def blas_threads():
        return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    blas_threads()  # any import threadpoolctl makes on first use, before the count starts
    monkeypatch.setattr(_threads, "_CONTROLLER", [])
    with threadpool_limits(2, user_api="blas"):
        with _threads.blas_limit(1):
            inside = blas_threads()
        first = _threads._CONTROLLER[0][1]
        with _threads.blas_limit(1):
            pass
        assert _threads._CONTROLLER[0][1] is first  # reused while nothing was imported
        monkeypatch.setitem(sys.modules, "ecogsteer_test_new_module", types.ModuleType("ecogsteer_test_new_module"))
        with _threads.blas_limit(1):
            again = blas_threads()
        assert _threads._CONTROLLER[0][1] is not first  # remade after an import
        after = blas_threads()
    assert inside == {1} and again == {1} and after == {2}
