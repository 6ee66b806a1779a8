"""DTLFON estimation: Haar slope, profile likelihood, batched lasso, the published baseline."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from scipy.special import binom

from ecogsteer.errors import EstimationError
from ecogsteer.estimation.lasso import heuristic_B, lasso_admm
from ecogsteer.estimation.profile import profile_alpha
from ecogsteer.estimation.wavelet import haar_alpha
from ecogsteer.estimation.window import fit_window
from ecogsteer.core.model import DTLFON, simulate, stability_long_memory

ROOT = Path(__file__).resolve().parents[1]


def _baseline():
    spec = importlib.util.spec_from_file_location("reed_gupta_baseline",
                                                  ROOT / "benchmarks" / "reed_gupta_baseline.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ----------------------------------------------------------------------------- independent references


def gl_diff(x, a, memory=None):
    """Δ^a x[k] = Σ_j (−1)^j C(a, j) x[k−j], zero history, by np.convolve (one channel)."""
    K = len(x)
    J = K if memory is None else memory + 1
    j = np.arange(J)
    return np.convolve(x, (-1.0) ** j * binom(a, j))[:K]


def ref_rss(x, i, a, memory=None, history=None):
    """RSS of regressing Δ^a x_i[k] on x[k−1], k = 1..K−1, by numpy lstsq."""
    H = 0 if history is None else len(history)
    full = x if history is None else np.vstack([history, x])
    d = gl_diff(full[:, i], a, memory)[H:]
    X = x[:-1]
    coef = np.linalg.lstsq(X, d[1:], rcond=None)[0]
    r = d[1:] - X @ coef
    return r @ r, coef


def ref_haar_alpha(x):
    """The Haar-slope formula, written plainly: one channel at a time, np.polyfit."""
    out = []
    for c in x.T:
        s = c - c.mean()
        J = int(np.floor(np.log2(len(s))))
        logv = []
        for _ in range(J - 1):
            m = len(s) // 2
            pairs = s[: 2 * m].reshape(m, 2)
            detail = (pairs[:, 1] - pairs[:, 0]) / np.sqrt(2)
            s = (pairs[:, 0] + pairs[:, 1]) / np.sqrt(2)
            logv.append(np.log2(np.var(detail, ddof=1)))
        out.append(np.polyfit(np.arange(1, J), logv, 1)[0] / 2)
    return np.array(out)


def random_stable(rng, n, lo=0.2, hi=0.9, diag=(-0.5, 0.1), off=0.15):
    while True:
        alpha = rng.uniform(lo, hi, n)
        A = off * rng.standard_normal((n, n))
        A[np.diag_indices(n)] = rng.uniform(*diag, n)
        if stability_long_memory(alpha, A).stable:
            return alpha, A


def simulate_white(alpha, A, K, rng):
    n = len(alpha)
    return simulate(DTLFON(alpha, A), rng.standard_normal(n), rng.standard_normal((K - 1, n)))


# ----------------------------------------------------------------------------- Haar slope


@pytest.mark.parametrize("K", [512, 777, 2048])
def test_haar_alpha_equals_plain_formula(K):
    rng = np.random.default_rng(K)
    x = np.cumsum(rng.standard_normal((K, 4)), axis=0) * [1, 0.1, 0.01, 0] + rng.standard_normal((K, 4))
    np.testing.assert_allclose(haar_alpha(x), ref_haar_alpha(x), rtol=0, atol=1e-9)


def test_haar_alpha_of_fractional_noise():
    # Δ^d x = e  ⇒  detail variance ∝ 2^{2dj}; with A = 0 the slope recovers d roughly
    rng = np.random.default_rng(0)
    d = np.array([0.2, 0.4])
    x = simulate(DTLFON(d, np.zeros((2, 2))), np.zeros(2), rng.standard_normal((8191, 2)))
    assert np.all(np.abs(haar_alpha(x) - d) < 0.1)


# ----------------------------------------------------------------------------- profile estimator


def test_profile_minimiser_beats_fine_grid():
    rng = np.random.default_rng(5)
    alpha, A = random_stable(rng, 3)
    x = simulate_white(alpha, A, 300, rng)
    res = profile_alpha(x, ci=False)
    grid = np.linspace(0, 2.5, 2501)
    for i in range(3):
        rss = np.array([ref_rss(x, i, a)[0] for a in grid])
        g = np.argmin(rss)
        assert abs(res.alpha[i] - grid[g]) <= 2e-3
        own = ref_rss(x, i, res.alpha[i])[0]
        assert own <= rss[g] * (1 + 1e-10)
        np.testing.assert_allclose(res.rss[i], own, rtol=1e-9)


@pytest.mark.parametrize("memory", [None, 30])
def test_profile_with_history_and_memory(memory):
    rng = np.random.default_rng(11)
    alpha, A = random_stable(rng, 3)
    full = simulate_white(alpha, A, 900, rng)
    hist, x = full[:500], full[500:]
    res = profile_alpha(x, memory=memory, history=hist, ci=False)
    for i in range(3):
        np.testing.assert_allclose(res.rss[i], ref_rss(x, i, res.alpha[i], memory, hist)[0], rtol=1e-9)
    fit = fit_window(x, memory=memory, history=hist, ci=False, holdout=0, coupling="ls")
    coef = np.array([ref_rss(x, i, fit.alpha[i], memory, hist)[1] for i in range(3)])
    np.testing.assert_allclose(fit.A, coef, atol=1e-9)
    assert fit.memory == memory


def test_done_when_profile_recovers_known_dtlfons():
    """8-s windows at 256 Hz (K = 2048), n = 5, stable, α ∈ (0.2, 0.9), white Gaussian input.

    Pooled over 8 systems (a single channel can have a bimodal profile with the
    wrong basin lower; see the next test), plus the per-system median.
    """
    err_a, err_A = [], []
    for seed in range(8):
        rng = np.random.default_rng(1000 + seed)
        alpha, A = random_stable(rng, 5, diag=(-0.3, 0.1))
        x = simulate_white(alpha, A, 2048, rng)
        fit = fit_window(x)
        err_a.append(np.abs(fit.alpha - alpha))
        err_A.append(np.linalg.norm(fit.A - A) / np.linalg.norm(A))
        assert np.median(err_a[-1]) < 0.08
        np.testing.assert_allclose(fit.A_plus_diag_alpha, fit.A + np.diag(fit.alpha))
        assert fit.rel_err_var1 < 1.0 and fit.rel_err_persistence < 1.0
        if seed == 0:  # in-sample R² from an independent residual (of the least-squares coupling)
            fit = fit_window(x, coupling="ls")
            for i in range(5):
                rss, _ = ref_rss(x, i, fit.alpha[i])
                xc = x[1:, i] - x[1:, i].mean()
                np.testing.assert_allclose(fit.r2[i], 1 - rss / (xc @ xc), rtol=1e-9)
    assert np.mean(err_a) < 0.08
    assert np.mean(err_A) < 0.35


def test_bimodal_profile_interval_covers_both_basins():
    rng = np.random.default_rng(100)
    alpha, A = random_stable(rng, 5)
    x = simulate_white(alpha, A, 2048, rng)
    res = profile_alpha(x)
    i = 4  # true α = 0.88 with A_ii = −0.49: two basins, the one near 0 is (slightly) lower
    rss_true = ref_rss(x, i, alpha[i])[0]
    assert res.alpha[i] < 0.2 and res.rss[i] <= rss_true
    assert res.ci[i, 0] <= alpha[i] <= res.ci[i, 1]
    assert res.ci[i, 0] < res.alpha[i]


def test_profile_ci_covers_truth_and_solves_the_likelihood_ratio():
    crit = stats.chi2.ppf(0.95, 1)
    covered = total = 0
    for seed in range(8):
        rng = np.random.default_rng(200 + seed)
        alpha, A = random_stable(rng, 4)
        x = simulate_white(alpha, A, 1024, rng)
        res = profile_alpha(x)
        lo, hi = res.ci[:, 0], res.ci[:, 1]
        covered += int(np.sum((lo <= alpha) & (alpha <= hi)))
        total += alpha.size
        assert np.all((lo <= res.alpha) & (res.alpha <= hi))
        if seed == 0:  # the interval ends solve N log(RSS/RSŜ) = χ²₁(0.95)
            N = len(x) - 1
            for i in range(4):
                for end in (lo[i], hi[i]):
                    if 0 < end < 2.5:
                        lr = N * np.log(ref_rss(x, i, end)[0] / res.rss[i])
                        assert abs(lr - crit) < 0.05
    assert covered / total >= 0.8


def test_wavelet_is_biased_to_zero_when_A_ii_nonzero_and_profile_is_not():
    est_w, est_p = [], []
    truth = 0.6
    for seed in range(4):
        rng = np.random.default_rng(300 + seed)
        A = -0.3 * np.eye(4) + 0.05 * rng.standard_normal((4, 4))
        assert stability_long_memory(np.full(4, truth), A).stable
        x = simulate_white(np.full(4, truth), A, 2048, rng)
        est_w.append(fit_window(x, estimator="wavelet", ci=False, holdout=0).alpha)
        est_p.append(fit_window(x, ci=False, holdout=0).alpha)
    bias_w = np.mean(est_w) - truth
    bias_p = np.mean(est_p) - truth
    assert bias_w < -0.3
    assert abs(bias_p) < 0.08


def test_common_average_reference_is_rank_deficient_but_finite():
    rng = np.random.default_rng(8)
    alpha, A = random_stable(rng, 6)
    x = simulate_white(alpha, A, 1024, rng)
    x = x - x.mean(axis=1, keepdims=True)
    for est in ("profile", "wavelet"):
        fit = fit_window(x, estimator=est)
        assert fit.rank == 5
        assert np.all(np.isfinite(fit.alpha)) and np.all(np.isfinite(fit.A))
        assert np.all(np.isfinite(fit.r2))
    # minimum-norm A: its rows are orthogonal to the null space (1, …, 1) of the regressors
    np.testing.assert_allclose(fit.A @ np.ones(6), 0, atol=1e-8)


def test_holdout_errors_against_direct_computation():
    # least squares (Reed et al.); the default coupling's errors: tests/test_coupling.py
    rng = np.random.default_rng(9)
    alpha, A = random_stable(rng, 3)
    x = simulate_white(alpha, A, 1000, rng)
    fit = fit_window(x, holdout=0.25, coupling="ls")
    K_tr = 750
    tr = fit_window(x[:K_tr], ci=False, holdout=0, coupling="ls")
    d = np.column_stack([gl_diff(x[:, i], tr.alpha[i]) for i in range(3)])
    e_model = d[K_tr:] - x[K_tr - 1 : -1] @ tr.A.T
    e_pers = x[K_tr:] - x[K_tr - 1 : -1]
    np.testing.assert_allclose(fit.rel_err_persistence, np.linalg.norm(e_model) / np.linalg.norm(e_pers),
                               rtol=1e-6)


# ----------------------------------------------------------------------------- lasso / unknown inputs


def _kkt_violation(Y, B, U, lam):
    G = (Y - U @ B.T) @ B  # Bᵀ(y − Bu) per row
    nz = U != 0
    v1 = np.abs(np.where(nz, G - lam * np.sign(U), 0)).max()
    v2 = np.maximum(np.abs(np.where(nz, 0, G)) - lam, 0).max()
    return max(v1, v2)


def test_lasso_batched_equals_per_step_loop():
    base = _baseline()
    rng = np.random.default_rng(1)
    B = rng.standard_normal((6, 3))
    Y = rng.standard_normal((400, 6)) * rng.choice([0.1, 1, 5], size=(400, 1))
    lam = 0.5
    U, it = lasso_admm(Y, B, lam, return_iterations=True)
    L = np.linalg.cholesky(B.T @ B + (1 / lam) * np.eye(3))
    LInv, UInv = np.linalg.inv(L), np.linalg.inv(L.T)
    loop = np.array([base._lasso(B, y, lam, LInv, UInv) for y in Y])
    np.testing.assert_allclose(U, loop, rtol=0, atol=1e-9)
    assert it.min() < it.max()  # the rows really stop at different iterations


@pytest.mark.parametrize("m", [1, 2])
def test_lasso_identity_is_soft_threshold(m):
    rng = np.random.default_rng(m)
    Y = rng.standard_normal((300, m)) * 2
    lam = 0.5
    soft = np.sign(Y) * np.maximum(np.abs(Y) - lam, 0)
    U = lasso_admm(Y, np.eye(m), lam, max_iter=5000, abstol=1e-13, reltol=1e-13)
    np.testing.assert_allclose(U, soft, atol=1e-9)
    # scalar B = b: argmin ½(y − b u)² + λ|u| = S_λ(b y) / b²
    b = 1.7
    U = lasso_admm(Y, b * np.eye(m), lam, max_iter=5000, abstol=1e-13, reltol=1e-13)
    np.testing.assert_allclose(U, np.sign(Y) * np.maximum(np.abs(b * Y) - lam, 0) / b**2, atol=1e-9)
    # with the published tolerances the answer is close, not exact
    U = lasso_admm(Y, np.eye(m), lam)
    assert np.abs(U - soft).max() < 0.05


@pytest.mark.parametrize("shape", [(5, 3), (3, 5)])
def test_lasso_kkt_skinny_and_fat(shape):
    rng = np.random.default_rng(4)
    B = rng.standard_normal(shape)
    Y = rng.standard_normal((50, shape[0]))
    U = lasso_admm(Y, B, 0.3, max_iter=20000, abstol=1e-12, reltol=1e-12)
    assert _kkt_violation(Y, B, U, 0.3) < 1e-7


def test_one_pass_estimator_equals_published_baseline():
    base = _baseline()
    rng = np.random.default_rng(12)
    alpha, A = random_stable(rng, 4)
    x = simulate_white(alpha, A, 256, rng) * 10
    a0, A0, u0 = base.reed_gupta_fit(x)
    fit = fit_window(x, estimator="wavelet", unknown_inputs=True, ci=False, holdout=0, lam=0.5)  # published: absolute λ
    np.testing.assert_allclose(fit.alpha, a0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fit.A, A0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fit.u, u0, rtol=0, atol=1e-9)
    assert fit.memory == 20 and fit.B.shape == (4, 2) and fit.u.shape == (255, 2)
    assert np.abs(fit.u).max() > 0  # something was estimated


def test_heuristic_B_keeps_independent_thresholded_columns():
    A = np.array([[0.5, 0.005, 0.5, 0.2], [0.0, 0.3, 0.0, 0.1], [0.2, 0.0, 0.2, 0.0], [0.0, 0.0, 0.0, 0.4]])
    B = heuristic_B(A, 3)
    # column 2 equals column 0 (dependent); 0.005 is below the threshold
    expect = np.array([[0.5, 0.0, 0.2], [0.0, 0.3, 0.1], [0.2, 0.0, 0.0], [0.0, 0.0, 0.4]])
    np.testing.assert_array_equal(B, expect)
    np.testing.assert_array_equal(heuristic_B(np.zeros((4, 4))), np.eye(4)[:, :2])


def test_user_B_and_inputs_shapes():
    rng = np.random.default_rng(2)
    alpha, A = random_stable(rng, 3)
    x = simulate_white(alpha, A, 400, rng)
    fit = fit_window(x, unknown_inputs=True, B=np.eye(3))
    assert fit.u.shape == (399, 3) and np.array_equal(fit.B, np.eye(3))
    with pytest.raises(EstimationError, match="unknown_inputs=True"):
        fit_window(x, B=np.eye(3))


# ----------------------------------------------------------------------------- errors


def test_errors_name_the_problem():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((100, 4))
    bad = x.copy()
    bad[10, 2] = np.nan
    with pytest.raises(EstimationError, match=r"non-finite values in channel\(s\) \[2\]") as exc:
        fit_window(bad)
    assert exc.value.channels == (2,)
    const = x.copy()
    const[:, 1] = 3.0
    with pytest.raises(EstimationError, match=r"zero variance in channel\(s\) \[1\]"):
        fit_window(const)
    with pytest.raises(EstimationError, match="too few samples: 5 samples give 4 equations for 4 regressors"):
        fit_window(x[:5])
    with pytest.raises(EstimationError, match="holdout"):
        fit_window(x[:8], holdout=0.5)
    with pytest.raises(EstimationError, match="estimator"):
        fit_window(x, estimator="magic")
    with pytest.raises(EstimationError, match="memory"):
        fit_window(x, memory=-1)
    with pytest.raises(EstimationError, match="history must have shape"):
        fit_window(x, history=np.zeros((5, 3)))
    with pytest.raises(EstimationError, match=r"\(samples, channels\)"):
        fit_window(x[:, 0])
