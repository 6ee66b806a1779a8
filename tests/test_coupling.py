"""Regularised coupling (issue 20): ridge/lasso towards A = 0 off the diagonal, chosen by forward validation.

References are independent of the code's arithmetic: ridge rows by ``numpy.linalg.solve`` of the
penalised normal equations one channel at a time, differences by ``np.convolve``, forward validation
and the one-standard-error rule written as loops, the lasso by its KKT conditions.
"""

import numpy as np
import pytest

from ecogsteer.core.model import DTLFON, simulate, stability_long_memory
from ecogsteer.errors import EstimationError
from ecogsteer.estimation._basis import _Design
from ecogsteer.estimation.coupling import (COUPLINGS, RIDGE_GRID, RidgeBasis, choose_penalty, forward_validation,
                                           lasso_rows)
from ecogsteer.estimation.profile import DEFAULT_ALPHA_MAX, _reduced
from ecogsteer.estimation.window import fit_window

from test_estimation import gl_diff


# ----------------------------------------------------------------------------- independent references


def ref_ridge_row(X, d, i, lam):
    """min ‖d − X a‖² + λ Σ_{j≠i} a_j², by solving the normal equations (λ = ∞: the own channel only)."""
    n = X.shape[1]
    if np.isinf(lam):
        a = np.zeros(n)
        a[i] = X[:, i] @ d / (X[:, i] @ X[:, i])
        return a
    if lam == 0:
        return np.linalg.lstsq(X, d, rcond=None)[0]
    P = lam * np.eye(n)
    P[i, i] = 0.0
    return np.linalg.solve(X.T @ X + P, X.T @ d)


def ref_objective(X, d, i, lam):
    a = ref_ridge_row(X, d, i, lam)
    r = d - X @ a
    pen = 0.0 if np.isinf(lam) or lam == 0 else lam * (a @ a - a[i] ** 2)
    return r @ r + pen, a


def ref_cuts(N, cuts=(0.5, 0.6, 0.7, 0.8, 0.9, 1.0)):
    return [int(c * N) for c in cuts]


def ref_forward_sse(X, T, lams, n_min):
    """(F, L, n) one-step validation errors, fold by fold and channel by channel."""
    N, n = X.shape
    e = ref_cuts(N)
    out = []
    for a, b in zip(e[:-1], e[1:]):
        if a < n_min or b <= a:
            continue
        sse = np.zeros((len(lams), n))
        for li, lam in enumerate(lams):
            for i in range(n):
                coef = ref_ridge_row(X[:a], T[:a, i], i, lam)
                r = T[a:b, i] - X[a:b] @ coef
                sse[li, i] = r @ r
        out.append(sse)
    return np.array(out)


def ref_one_se(sse):
    """The one-standard-error rule over folds on the mean relative error, written out."""
    F, L, n = sse.shape
    c = np.array([[np.mean(sse[f, l] / sse[f, -1]) for l in range(L)] for f in range(F)])
    m = c.mean(axis=0)
    best = int(np.argmin(m))
    se = [np.std(c[:, l] - c[:, best], ddof=1) / np.sqrt(F) for l in range(L)]
    return max(l for l in range(L) if m[l] - m[best] <= se[l])


def stable(rng, n, alpha_range=(0.6, 1.4), density=1.0, scale=0.1, diag=(-0.5, -0.1)):
    while True:
        alpha = rng.uniform(*alpha_range, n)
        A = np.where(rng.random((n, n)) < density, scale * rng.standard_normal((n, n)), 0.0)
        A[np.diag_indices(n)] = rng.uniform(*diag, n)
        if stability_long_memory(alpha, A).stable:
            return alpha, A


# ----------------------------------------------------------------------------- the algebra


def test_ridge_rows_equal_the_normal_equations():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((200, 6)) @ rng.standard_normal((6, 6))  # correlated regressors
    D = rng.standard_normal((200, 6))
    basis = RidgeBasis(X)
    Bt = basis.rotate(X.T @ D)
    for lam in (0.0, 1e-3, 2.0, 500.0, np.inf):
        A = basis.rows(Bt, np.arange(6), lam)
        ref = np.array([ref_ridge_row(X, D[:, i], i, lam) for i in range(6)])
        np.testing.assert_allclose(A, ref, rtol=1e-9, atol=1e-12)
    lams = np.array([0.0, 3.0, np.inf, 40.0, 0.5, 1e4])  # one penalty per row
    A = basis.rows(Bt, np.arange(6), lams)
    np.testing.assert_allclose(A, [ref_ridge_row(X, D[:, i], i, lams[i]) for i in range(6)], rtol=1e-9, atol=1e-12)
    C = basis.rotated_path(Bt, np.array([2.0, 500.0]))  # the batched path: the same rows
    np.testing.assert_allclose((basis.V @ C[1]).T, basis.rows(Bt, np.arange(6), 500.0), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("method", ["gram", "qr"])
def test_penalised_profile_equals_the_ridge_objective(method):
    """The reduced model's RSS under a penalty is min_a ‖Δ^α x_i − X a‖² + λ Σ_{j≠i} a_j², for any α."""
    rng = np.random.default_rng(1)
    n = 5
    alpha, A = stable(rng, n, (0.4, 1.6))
    x = simulate(DTLFON(alpha, A), np.zeros(n), rng.standard_normal((799, n)))
    hist, win = x[:300], x[300:]
    design = _Design(win, hist, None)
    red = _reduced(design, DEFAULT_ALPHA_MAX, method=method)[0]
    X = win[:-1]
    for lam in (0.0, 5.0, 300.0, np.inf, np.array([0.0, 1.0, np.inf, 100.0, 7.0])):
        rp = red.penalised(lam)
        lam_i = np.broadcast_to(lam, (n,))
        for a in (0.1, 0.9, 1.7, 2.4):
            got = rp.rss(np.full(n, a), np.arange(n))
            ref = [ref_objective(X, gl_diff(x[:, i], a)[301:], i, lam_i[i])[0] for i in range(n)]
            np.testing.assert_allclose(got, ref, rtol=1e-10)


def test_forward_validation_and_the_one_standard_error_rule():
    rng = np.random.default_rng(2)
    X = rng.standard_normal((300, 4)).cumsum(axis=0)
    T = X @ (0.1 * rng.standard_normal((4, 4))) + rng.standard_normal((300, 4))
    lams = np.r_[0.0, 1.0, 30.0, 1e3, np.inf]
    got = forward_validation(X, T, lams, per_fold=True)
    ref = ref_forward_sse(X, T, lams, 5)
    np.testing.assert_allclose(got, ref, rtol=1e-9)
    np.testing.assert_allclose(forward_validation(X, T, lams), ref.sum(axis=0), rtol=1e-9)
    assert choose_penalty(got) == ref_one_se(ref)
    # constructed: λ index 1 is best by a hair, within one SE of index 3, which the rule then takes
    sse = np.ones((5, 5, 2))
    sse[:, 1] = [[0.90, 0.9], [0.99, 0.99], [0.95, 0.95], [0.97, 0.97], [0.93, 0.93]]
    sse[:, 3] = [[0.93, 0.93], [0.96, 0.96], [0.95, 0.95], [0.98, 0.98], [0.94, 0.94]]
    assert choose_penalty(sse) == ref_one_se(sse) == 3
    sse[:, 3] = 0.99
    assert choose_penalty(sse) == ref_one_se(sse) == 1
    with pytest.raises(EstimationError, match="no fold"):
        forward_validation(X[:5], T[:5], lams)


def ref_forward_sse_channels(X, T, lams, channels):
    """(F, L, m) validation errors of target ``j`` with own channel ``channels[j]``, by the normal equations."""
    N, n = X.shape
    e = ref_cuts(N)
    out = []
    for a, b in zip(e[:-1], e[1:]):
        if a < n + 1 or b <= a:
            continue
        sse = np.zeros((len(lams), len(channels)))
        for li, lam in enumerate(lams):
            for j, c in enumerate(channels):
                r = T[a:b, j] - X[a:b] @ ref_ridge_row(X[:a], T[:a, j], c, lam)
                sse[li, j] = r @ r
        out.append(sse)
    return np.array(out)


def test_batched_ridge_path_equals_the_rows_one_penalty_at_a_time():
    """rotated_path (matrix products over λ) against rotated_rows per λ, with targets of any own channel."""
    rng = np.random.default_rng(11)
    n, m = 12, 20
    X = rng.standard_normal((90, n)) @ rng.standard_normal((n, n))
    X[:, 7] = X[:, 2]  # rank-deficient: λ = 0 is the minimum-norm least squares
    basis = RidgeBasis(X)
    ch = rng.integers(0, n, m)
    Bt = basis.rotate(X.T @ rng.standard_normal((90, m)))
    lams = np.array([0.0, 1e-3, 2.0, np.inf, 50.0, 0.0, 1e5])
    C = basis.rotated_path(Bt, lams, ch)
    assert C.shape == (lams.size, n, m)
    for li, lam in enumerate(lams):
        np.testing.assert_allclose(C[li], basis.rotated_rows(Bt, ch, lam), rtol=1e-12, atol=1e-14 * np.abs(C).max())
    np.testing.assert_array_equal(C[3], 0.0)
    np.testing.assert_allclose(basis.rotated_path(Bt[:, :n], lams), basis.rotated_path(Bt[:, :n], lams, np.arange(n)))


@pytest.mark.parametrize("case", ["n128", "duplicated", "short"])
def test_forward_validation_equals_the_normal_equations(case):
    """The fast forward validation against normal equations solved target by target (λ = 0, finite, ∞).

    ``n128``: 128 regressors (the shape of a clinical grid, 300 rows), a few targets through ``channels``
    (one repeated) and all 128 in the default call; ``duplicated``: one regressor a copy of another;
    ``short``: the first fold has fewer than ``n + 1`` fitting rows and is left out.
    """
    rng = np.random.default_rng({"n128": 12, "duplicated": 13, "short": 14}[case])
    n, N = {"n128": (128, 300), "duplicated": (8, 120), "short": (8, 16)}[case]
    X = rng.standard_normal((N, n)) @ (np.eye(n) + 0.3 * rng.standard_normal((n, n)) / np.sqrt(n))
    if case == "duplicated":
        X[:, 5] = X[:, 1]
    T = X @ (0.2 * rng.standard_normal((n, n)) / np.sqrt(n)) + rng.standard_normal((N, n))
    s2 = np.einsum("ij,ij->", X, X) / X.size
    lams = np.r_[0.0, 1e-2, 1.0, 30.0, 1e3, np.inf] * s2
    ch = np.array([0, 5, 64, 127, 5]) if case == "n128" else np.r_[np.arange(n), 1, 5]
    Tc = T[:, ch] + (0.5 * rng.standard_normal((N, ch.size)) if case == "n128" else 0.0)
    got = forward_validation(X, Tc, lams, per_fold=True, channels=ch)
    ref = ref_forward_sse_channels(X, Tc, lams, ch)
    assert got.shape == ref.shape == ({"n128": 5, "duplicated": 5, "short": 4}[case], lams.size, ch.size)
    np.testing.assert_allclose(got, ref, rtol=1e-9)
    full = forward_validation(X, T, lams, per_fold=True)  # the default: target j is channel j
    assert full.shape == (got.shape[0], lams.size, n)
    if case != "n128":
        np.testing.assert_allclose(full, ref[:, :, :n], rtol=1e-9)
    else:
        sub = ch[:4]
        np.testing.assert_allclose(full[:, :, sub], ref_forward_sse_channels(X, T[:, sub], lams, sub), rtol=1e-9)
    assert choose_penalty(full) == ref_one_se(full)


def test_forward_validation_of_stacked_target_sets_in_one_call():
    """Two target sets side by side with ``channels`` give each set's own call, fold by fold."""
    rng = np.random.default_rng(15)
    n, N = 16, 200
    X = rng.standard_normal((N, n)).cumsum(axis=0)
    T1, T2 = rng.standard_normal((N, n)), X @ (0.1 * rng.standard_normal((n, n))) + rng.standard_normal((N, n))
    lams = np.r_[0.0, 10.0, 1e3, 1e5, np.inf]
    both = forward_validation(X, np.hstack([T1, T2]), lams, per_fold=True, channels=np.r_[np.arange(n), np.arange(n)])
    np.testing.assert_allclose(both[:, :, :n], forward_validation(X, T1, lams, per_fold=True), rtol=1e-12)
    np.testing.assert_allclose(both[:, :, n:], forward_validation(X, T2, lams, per_fold=True), rtol=1e-12)
    # a set validated without λ = 0 is the slice without it
    np.testing.assert_allclose(both[:, 1:, n:], forward_validation(X, T2, lams[1:], per_fold=True), rtol=1e-12)
    with pytest.raises(EstimationError, match="need `channels`"):
        forward_validation(X, np.hstack([T1, T2]), lams)
    with pytest.raises(EstimationError, match="channels must be"):
        forward_validation(X, T1, lams, channels=np.arange(1, n + 1))


def test_lasso_rows_satisfy_the_kkt_conditions():
    rng = np.random.default_rng(3)
    n = 8
    X = rng.standard_normal((400, n))
    Atrue = np.where(rng.random((n, n)) < 0.2, 0.5, 0.0) + np.diag(rng.uniform(0.2, 0.5, n))
    D = X @ Atrue.T + 0.3 * rng.standard_normal((400, n))
    basis = RidgeBasis(X)
    w = rng.uniform(0.5, 2.0, (n, n))
    lam = 20.0
    A, it = lasso_rows(basis, X.T @ D, lam, w, abstol=1e-10, reltol=1e-10, max_iter=5000)
    assert it < 5000
    G = X.T @ (D - X @ A.T)  # column i: Xᵀ(d_i − X a_i)
    for i in range(n):
        for j in range(n):
            g = G[j, i]
            if i == j:
                assert abs(g) < 1e-6 * lam
            elif A[i, j] != 0:
                assert abs(g - lam * w[i, j] * np.sign(A[i, j])) < 1e-5 * lam
            else:
                assert abs(g) <= lam * w[i, j] * (1 + 1e-6)
    assert 0 < np.count_nonzero(A[~np.eye(n, dtype=bool)]) < n * (n - 1)


# ----------------------------------------------------------------------------- fit_window


def test_profiled_alpha_minimises_the_penalised_objective():
    """α under every coupling is the argmin of the penalised profile at the fit's own penalty, and A the ridge row."""
    rng = np.random.default_rng(4)
    n = 6
    alpha, A = stable(rng, n, (0.5, 1.5))
    x = simulate(DTLFON(alpha, A), np.zeros(n), rng.standard_normal((999, n)))
    hist, win = x[:500], x[500:]
    X = win[:-1]
    grid = np.linspace(0, DEFAULT_ALPHA_MAX, 251)
    for coupling in ("auto", "ridge", "uncoupled", "ls"):
        fit = fit_window(win, history=hist, coupling=coupling, ci=False, holdout=0)
        assert fit.coupling == coupling
        lam = fit.penalty
        assert (lam == 0) == (coupling == "ls") and (np.isinf(lam)) == (coupling == "uncoupled")
        for i in range(n):
            obj = [ref_objective(X, gl_diff(x[:, i], g)[501:], i, lam)[0] for g in grid]
            best, at = ref_objective(X, gl_diff(x[:, i], fit.alpha[i])[501:], i, lam)
            assert best <= min(obj) * (1 + 1e-9)  # refined below the grid's best
            np.testing.assert_allclose(fit.rss[i] if coupling == "ls" else best, best, rtol=1e-9)
            np.testing.assert_allclose(fit.A[i], at, rtol=1e-8, atol=1e-11)


def test_holdout_skill_against_direct_computation():
    """Held-out errors relative to persistence, linear extrapolation, the uncoupled model and a ridge VAR(1)."""
    rng = np.random.default_rng(5)
    n, K, K_tr = 4, 1000, 800
    alpha, A = stable(rng, n, (0.3, 1.2))
    x = simulate(DTLFON(alpha, A), rng.standard_normal(n), rng.standard_normal((K - 1, n)))
    fit = fit_window(x, holdout=0.2)
    tr = fit_window(x[:K_tr], ci=False, holdout=0)  # the model of the training part, same estimator
    # the uncoupled model of the training part: α on the profile's grid (step 0.01) by brute force
    grid = np.linspace(0, 2.5, 251)
    X_tr = x[: K_tr - 1]
    a_unc = np.array([grid[np.argmin([ref_objective(X_tr, gl_diff(x[:K_tr, i], g)[1:], i, np.inf)[0]
                                      for g in grid])] for i in range(n)])
    A_unc = np.array([ref_ridge_row(X_tr, gl_diff(x[:K_tr, i], a_unc[i])[1:], i, np.inf) for i in range(n)])
    d = np.column_stack([gl_diff(x[:, i], tr.alpha[i]) for i in range(n)])
    du = np.column_stack([gl_diff(x[:, i], a_unc[i]) for i in range(n)])
    Xp = x[K_tr - 1 : -1]
    e = {"model": d[K_tr:] - Xp @ tr.A.T, "persistence": x[K_tr:] - Xp,
         "linear": x[K_tr:] - 2 * Xp + x[K_tr - 2 : -2], "uncoupled": du[K_tr:] - Xp @ A_unc.T}
    # ridge VAR(1): its penalty by forward validation on the training part, written out
    Xv, Tv = x[: K_tr - 1], x[1:K_tr]
    s2 = np.einsum("ij,ij->", Xv, Xv) / Xv.size
    lams = RIDGE_GRID[1:] * s2
    li = ref_one_se(ref_forward_sse(Xv, Tv, lams, n + 1))
    A_var = np.array([ref_ridge_row(Xv, Tv[:, i], i, lams[li]) for i in range(n)])
    e["var1"] = x[K_tr:] - Xp @ A_var.T
    nm = np.linalg.norm(e["model"])
    for key, got, got_ch in (("persistence", fit.rel_err_persistence, fit.rel_err_persistence_channels),
                             ("linear", fit.rel_err_linear, fit.rel_err_linear_channels),
                             ("uncoupled", fit.rel_err_uncoupled, fit.rel_err_uncoupled_channels),
                             ("var1", fit.rel_err_var1, fit.rel_err_var1_channels)):
        np.testing.assert_allclose(got, nm / np.linalg.norm(e[key]), rtol=1e-6, err_msg=key)
        np.testing.assert_allclose(got_ch, np.linalg.norm(e["model"], axis=0) / np.linalg.norm(e[key], axis=0),
                                   rtol=1e-6, err_msg=key)


def test_coupling_option_is_checked():
    x = np.random.default_rng(0).standard_normal((200, 2)).cumsum(axis=0)
    with pytest.raises(EstimationError, match="coupling must be one of"):
        fit_window(x, coupling="dense")
    assert fit_window(x, estimator="wavelet").coupling == "ls"  # the published method by default
    assert fit_window(x).coupling == "auto"
    assert set(COUPLINGS) == {"auto", "ridge", "lasso", "uncoupled", "ls"}


def test_sparse_network_coupling_beats_least_squares():
    """Done-when of issue 20: sparse n = 64 (10 % edges), K = 512: the default's off-diagonal error is at
    most 0.8 × that of least squares at the same α, and below 0.9."""
    rng = np.random.default_rng(20)
    n, K = 64, 512
    off = ~np.eye(n, dtype=bool)
    for _ in range(2):
        alpha, A = stable(rng, n, density=0.1, scale=0.07)
        x = simulate(DTLFON(alpha, A), np.zeros(n), rng.standard_normal((3 * K - 1, n)))
        fit = fit_window(x[2 * K :], history=x[K : 2 * K], ci=False, holdout=0)
        X = x[2 * K : -1]
        D = np.column_stack([gl_diff(x[K:, i], fit.alpha[i])[K + 1 :] for i in range(n)])
        A_ls = np.linalg.lstsq(X, D, rcond=None)[0].T
        err = np.linalg.norm((fit.A - A)[off]) / np.linalg.norm(A[off])
        err_ls = np.linalg.norm((A_ls - A)[off]) / np.linalg.norm(A[off])
        assert err_ls > 1.0  # least squares is further from the truth than A = 0: the test has teeth
        assert err <= 0.8 * err_ls and err < 0.9, (err, err_ls)


def test_interval_coverage_under_the_default_coupling():
    """α intervals of the penalised profile stay calibrated: ≥ 0.93 at nominal 0.95 (continuous runs, α = 1.5)."""
    from ecogsteer.io.windows import iter_windows
    from ecogsteer.preprocessing.preprocess import Preprocessing

    rng = np.random.default_rng(2)
    hits = []
    for _ in range(4):
        alpha, A = stable(rng, 2, (1.5, 1.5), scale=0.15, diag=(-0.5, 0.1))
        x = simulate(DTLFON(alpha, A), np.zeros(2), rng.standard_normal((400 * 45 - 1, 2)))[2000:]
        for w in iter_windows(x, 400.0, window=1.0, preprocessing=Preprocessing(detect_bads=False, demean=False)):
            if w.history is None or w.history.shape[0] < 400:
                continue
            ci = fit_window(w.data, history=w.history, holdout=0).alpha_ci
            hits += ((ci[:, 0] <= 1.5) & (1.5 <= ci[:, 1])).tolist()
    assert len(hits) >= 250
    assert np.mean(hits) >= 0.93, np.mean(hits)


def test_lasso_coupling_is_sparse_and_validated():
    rng = np.random.default_rng(8)
    n = 8
    alpha, A = stable(rng, n, density=0.15, scale=0.25)
    x = simulate(DTLFON(alpha, A), np.zeros(n), rng.standard_normal((1999, n)))
    fit = fit_window(x[1000:], history=x[:1000], coupling="lasso", ci=False)
    off = ~np.eye(n, dtype=bool)
    assert fit.coupling == "lasso" and fit.lasso_penalty is not None and fit.lasso_penalty > 0
    zeros = np.count_nonzero(fit.A[off] == 0)
    assert 0 < zeros < off.sum()  # exact zeros, and some couplings kept
    ridge = fit_window(x[1000:], history=x[:1000], coupling="ridge", ci=False)
    np.testing.assert_array_equal(fit.alpha, ridge.alpha)  # α profiled under the validated ridge penalty
    truth = A[off] != 0
    found = fit.A[off] != 0
    assert (truth & found).sum() >= 0.5 * truth.sum()  # most true edges survive
