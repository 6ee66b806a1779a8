"""The certified spectral radius (ecogsteer.core._radius) against the eigenvalues (issue 23).

The fast path must return ``np.max(np.abs(np.linalg.eigvals(M)))`` to rounding, or fall back to it:
random, near-1, non-normal, defective, complex-dominant and tied matrices, and the fitted
``A + diag α`` of the Reed radius.  On permuted triangular matrices the exact radius is known
(the largest |diagonal entry|), and the proved half-width must contain it.
"""

import numpy as np
import pytest

from helpers_extended import needs_ld

from ecogsteer.core import _radius
from ecogsteer.core._radius import certified_radius, reed_radius, spectral_radius
from ecogsteer.core.model import stability_reed


def eig_radius(M):
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def real_dominant(rng, n, rho=1.3, gap=0.9, nonnormal=1.0):
    """``S diag(λ) S⁻¹`` with a real dominant ``rho`` and the rest (complex too) inside ``gap · rho``."""
    lam = gap * rho * rng.uniform(-1, 1, n) * np.sqrt(rng.uniform(0, 1, n))
    T = np.diag(lam)
    T[0, 0] = rho
    for k in range(1, n - 1, 3):  # 2×2 rotation blocks: complex pairs inside
        r, th = abs(lam[k]), rng.uniform(0, np.pi)
        T[k:k + 2, k:k + 2] = r * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    S = np.eye(n) + nonnormal * rng.standard_normal((n, n)) / np.sqrt(n)
    return S @ T @ np.linalg.inv(S)


def permuted_triangular(rng, n, diag, scale=1.0):
    """``P T Pᵀ`` (exact in floating point): eigenvalues exactly ``diag``, non-normal by ``scale``."""
    T = np.triu(scale * rng.standard_normal((n, n)), 1) + np.diag(diag)
    p = rng.permutation(n)
    return T[np.ix_(p, p)]


@needs_ld  # (the residuals of the certificate are in long double; without it every matrix falls back)
@pytest.mark.parametrize("n", [2, 5, 24, 64, 128])
def test_random_real_dominant_matrices_are_certified_and_agree(n):
    rng = np.random.default_rng(n)
    for k in range(4):
        M = real_dominant(rng, n, rho=rng.uniform(0.5, 2.0), gap=0.9, nonnormal=0.5 * k)
        got = certified_radius(M)
        ref = eig_radius(M)
        if got is None:  # only the strongly non-normal case may fall back (the bound is then too coarse)
            assert k == 3, f"n={n}, case {k}: not certified"
            assert spectral_radius(M) == ref
            continue
        rho, eta = got
        assert eta <= _radius.RTOL * rho
        assert abs(rho - ref) <= 1e-12 * ref
        assert spectral_radius(M) == rho


@pytest.mark.parametrize("n", [6, 40, 128])
def test_exact_radius_of_permuted_triangular_matrices_lies_in_the_proved_interval(n):
    rng = np.random.default_rng(100 + n)
    for scale in (0.1, 1.0, 3.0):
        diag = rng.uniform(-0.9, 0.9, n)
        diag[rng.integers(n)] = -1.25 if scale > 1 else 1.25  # negative dominant too
        M = permuted_triangular(rng, n, diag, scale)
        got = certified_radius(M)
        if got is None:  # (too non-normal for the certificate: the fallback is the reference)
            assert spectral_radius(M) == eig_radius(M)
            continue
        rho, eta = got
        assert abs(rho - 1.25) <= eta
        assert abs(spectral_radius(M) - 1.25) <= 4 * np.spacing(1.25)


def test_near_one_radius_keeps_the_verdict():
    rng = np.random.default_rng(3)
    for rho in (1 - 1e-9, 1.0, 1 + 1e-9, 1 - 1e-12):
        M = real_dominant(rng, 64, rho=rho, gap=0.95, nonnormal=0.7)
        fast, ref = spectral_radius(M), eig_radius(M)
        assert abs(fast - ref) <= 1e-12
        if abs(rho - 1) >= 1e-9:
            assert (fast < 1.0) == (ref < 1.0) == (rho < 1.0)


@pytest.mark.parametrize("case", ["complex_pair", "tie", "jordan", "jordan_inside", "zero", "nilpotent",
                                  "diagonal", "identity"])
def test_hard_matrices_fall_back_or_agree(case):
    rng = np.random.default_rng(7)
    n = 32
    if case == "complex_pair":  # dominant complex pair: never certified (one real eigenvalue is proved)
        T = np.diag(rng.uniform(-0.9, 0.9, n))
        T[:2, :2] = 1.3 * np.array([[np.cos(0.4), -np.sin(0.4)], [np.sin(0.4), np.cos(0.4)]])
        S = np.eye(n) + 0.3 * rng.standard_normal((n, n)) / np.sqrt(n)
        M = S @ T @ np.linalg.inv(S)
    elif case == "tie":  # +ρ and −ρ
        M = permuted_triangular(rng, n, np.r_[1.1, -1.1, rng.uniform(-0.5, 0.5, n - 2)], 0.5)
    elif case == "jordan":  # defective dominant eigenvalue
        M = permuted_triangular(rng, n, np.r_[1.2, 1.2, rng.uniform(-0.5, 0.5, n - 2)], 0.0)
        i, j = np.flatnonzero(np.diag(M) == 1.2)
        M[i, j] = 1.0
    elif case == "jordan_inside":  # defective block inside a simple dominant one
        M = permuted_triangular(rng, n, np.r_[1.5, 0.9, 0.9, rng.uniform(-0.5, 0.5, n - 3)], 0.0)
        i, j = np.flatnonzero(np.diag(M) == 0.9)
        M[i, j] = 1.0
    elif case == "zero":
        M = np.zeros((n, n))
    elif case == "nilpotent":
        M = np.diag(np.ones(n - 1), 1)
    elif case == "diagonal":
        M = np.diag(rng.uniform(-2, 2, n))
    else:
        M = np.eye(n)
    fast, ref = spectral_radius(M), eig_radius(M)
    tol = 1e-6 if case == "jordan" else 1e-12  # (eigvals itself is accurate to √ε on a Jordan block)
    assert abs(fast - ref) <= tol * max(ref, 1.0)
    got = certified_radius(M)
    if got is not None:
        assert abs(got[0] - ref) <= max(got[1], 1e-12 * ref) + tol * max(ref, 1.0)
    if case in ("complex_pair", "tie", "jordan"):
        assert got is None


def test_reed_radius_of_fitted_windows_equals_stability_reed():
    from ecogsteer.estimation.window import fit_window

    rng = np.random.default_rng(11)
    n = 24
    x = np.cumsum(rng.standard_normal((1024, n)), axis=0) * 0.1 + rng.standard_normal((1024, n))
    for lo in (0, 256, 512):
        fit = fit_window(x[lo + 256:lo + 512], history=x[lo:lo + 256], estimator="wavelet", ci=False, holdout=0)
        ref = stability_reed(fit.alpha, fit.A).measure
        assert abs(reed_radius(fit.alpha, fit.A) - ref) <= 1e-12 * ref
        assert reed_radius(fit.alpha, fit.A, method="eigvals") == ref
    a = rng.uniform(-0.3, 1.0, n)  # negative orders are accepted, as by stability_reed
    A = -np.diag(a) + 0.05 * rng.standard_normal((n, n))
    assert abs(reed_radius(a, A) - stability_reed(a, A).measure) <= 1e-12
    with pytest.raises(ValueError):
        reed_radius(np.r_[np.nan, a[1:]], A)


def test_method_is_checked_and_empty_and_scalar_cases():
    with pytest.raises(ValueError, match="method"):
        spectral_radius(np.eye(2), method="power")
    assert spectral_radius(np.zeros((0, 0))) == 0.0
    assert spectral_radius(np.array([[-0.7]])) == 0.7
