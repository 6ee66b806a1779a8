"""The spectral radius of a real matrix, certified, without all its eigenvalues.

The Reed radius of every window (:func:`ecogsteer.core.model.stability_reed`:
``ρ(A + diag α)``) is one eigenvalue problem of ``n × n``: for ``n = 128``,
``numpy.linalg.eigvals`` (Hessenberg QR) costs about 4 ms, of which the QR
sweeps are nine tenths.  :func:`spectral_radius` finds the dominant
eigenvalue from a few matrix products instead (about 0.1 ms each for
``n = 128``) and proves the result, or falls back to ``eigvals``:

1. **Find.**  ``M`` is squared ``POWER_SQUARINGS`` times (rescaled); a column
   and a row of ``M^{2^j}`` approximate the right and left eigenvectors
   ``v``, ``w`` of a dominant *real* eigenvalue, and their Rayleigh quotient
   the eigenvalue ``λ``; a few steps of inverse iteration with that shift
   (one LU) refine all three to rounding.
2. **Deflate.**  ``X = M − c v wᵀ`` with ``c = λ / (wᵀ v)``: with exact
   ``v, w``, ``X`` has the eigenvalues of ``M`` with ``λ`` replaced by 0.
3. **Certify.**  ``Z = X / |λ|`` is squared up to ``CERTIFY_SQUARINGS`` times,
   and with the rounding of every product bounded (``|fl(YY) − YY| <= γ_n
   |Y||Y|``, the ∞-norm throughout) this gives rigorous bounds
   ``‖Z^{2^i}‖ <= a_i``.  For ``r = t|λ|`` with ``a_j < t^{2^j}``,
   ``ρ(X) < r`` and, for ``|z| >= r``,

       ‖(zI − X)⁻¹‖ <= R = Π_{i<j} (1 + a_i / t^{2^i}) / ((1 − a_j / t^{2^j}) r).

   On ``|z| >= r``, ``det(zI − M) = det(zI − X) f(z)`` with
   ``f(z) = 1 − λ*/z − c wᵀ (zI − X)⁻¹ e / z``, ``λ* = c wᵀv``, ``e = X v`` (the
   residual of the eigenpair, bounded rigorously).  If
   ``η₁ = |c| ‖w‖₁ R ‖e‖_∞ < |λ*| − r``, Rouché's theorem (in ``1/z``) gives
   ``f`` exactly one zero ``μ`` in ``|z| > r``, as ``1 − λ*/z`` has: ``M`` has one
   eigenvalue outside the disk of radius ``r`` — real, since ``M`` is — the
   others lie inside, so ``ρ(M) = |μ|``.  With ``s = wᵀ X v`` and ``g = Xᵀ w``,
   ``μ − λ* = c s / μ + c gᵀ (μI − X)⁻¹ e / μ``: ``λ** = λ* + c s / λ*`` is ``μ`` to
   second order in the residuals, and the bound of the rest is the ``η`` returned
   (in practice below an ulp of ``ρ``).

The result is returned only when ``η <= RTOL · ρ`` (equal to ``eigvals``' to
rounding; ``eigvals`` itself is only backward stable); otherwise (a complex or
nearly tied dominant pair, a defective or badly conditioned dominant
eigenvalue, a slow decay of the rest, overflow, no extended precision) the plain ``np.max(np.abs(np.linalg.eigvals(M)))`` is returned.  ``method="eigvals"``
is that reference path.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

__all__ = ["spectral_radius", "certified_radius", "reed_radius"]

#: Squarings of ``M`` that find the dominant eigenvector (``M^{128}``).
POWER_SQUARINGS = 7
#: Most squarings of the deflated matrix for the certificate (``Z^{4096}``).
CERTIFY_SQUARINGS = 12
#: Steps of inverse iteration that refine the dominant eigenpair.
INVERSE_STEPS = 6
#: Largest certified half-width ``η / |λ|`` accepted (else ``eigvals``).
RTOL = 1e-13
#: Radii ``r = t|λ|`` tried for the certificate.
_T = (0.999, 0.995, 0.99, 0.98, 0.95, 0.9, 0.8, 0.6, 0.3)
_U = np.finfo(float).eps / 2  # unit roundoff


def _inf(Y) -> float:
    """‖Y‖_∞ (largest absolute row sum)."""
    return float(np.abs(Y).sum(axis=1).max())


def _dominant_pair(M):
    """``(λ, v, w)``: an approximate dominant real eigenvalue and its right/left vectors, or None."""
    s = _inf(M)
    if not np.isfinite(s) or s == 0.0:
        return None
    Y = M / s
    for _ in range(POWER_SQUARINGS):
        Y = Y @ Y
        m = float(np.abs(Y).max())
        if not np.isfinite(m) or m == 0.0:
            return None
        Y /= m
    i, k = np.unravel_index(int(np.argmax(np.abs(Y))), Y.shape)
    v, w = Y[:, k].copy(), Y[i, :].copy()
    wv = w @ v
    if wv == 0.0:
        return None
    lam = float(w @ (M @ v)) / wv
    n = M.shape[0]
    S = M.copy()
    S[np.arange(n), np.arange(n)] -= lam
    lu, piv, info = lapack.dgetrf(S, overwrite_a=1)
    if info < 0:
        return None
    for _ in range(INVERSE_STEPS):
        if info > 0:
            break  # the shift is an eigenvalue to rounding: v, w are already its vectors
        v2, info_v = lapack.dgetrs(lu, piv, v)
        w2, info_w = lapack.dgetrs(lu, piv, w, trans=1)
        nv, nw = float(np.abs(v2).max()), float(np.abs(w2).max())
        if info_v or info_w or not (np.isfinite(nv) and np.isfinite(nw)) or nv == 0.0 or nw == 0.0:
            break
        v, w = v2 / nv, w2 / nw
        wv = w @ v
        if wv == 0.0:
            return None
        new = float(w @ (M @ v)) / wv
        done = abs(new - lam) <= 4 * _U * abs(new)
        lam = new
        if done:
            break
    return lam, v, w


def _resolvent_bound(Xh, dX, L, lam_lo, n):
    """``(r, R)``: a radius ``r < lam_lo`` with ``ρ(X) < r`` and ``‖(zI − X)⁻¹‖_∞ <= R`` on ``|z| >= r``, or None.

    ``X`` is any matrix with ``‖X − Xh‖_∞ <= dX``; the bounds come from the
    squares of ``Z = Xh / L`` with every rounding accounted for (module docstring).
    """
    g = (n + 4) * _U / (1 - (n + 4) * _U)
    safe = 1.0 + 4 * g  # for the rounding of the norms themselves
    with np.errstate(over="ignore", invalid="ignore"):  # (overflow: no bound, the caller falls back)
        return _squares(Xh / L, dX / L, lam_lo / L, n, g, safe, L)


def _squares(Y, dY, lam_lo_rel, n, g, safe, L):
    nY = _inf(Y) * safe
    d = (dY + _U * nY) * safe  # >= ‖Ŷ_0 − X/L‖
    a = [(nY + d) * safe]  # a_i >= ‖(X/L)^{2^i}‖
    best = None
    for _ in range(CERTIFY_SQUARINGS):
        Y = Y @ Y
        d = (2 * nY * d + d * d + g * nY * nY) * safe  # ‖fl(ŶŶ) − ŶŶ‖ <= γ‖Ŷ‖², plus the carried error
        nY = _inf(Y) * safe
        if not (np.isfinite(nY) and np.isfinite(d)):
            return best
        a.append((nY + d) * safe)
        if a[-1] >= 0.5:
            continue
        for t in _T:
            r = t * L * (1 + 4 * _U)  # >= t L: (L / r)^k <= t^-k
            if r >= lam_lo_rel * L:
                continue
            tp = [t ** (2 ** k) for k in range(len(a))]
            if tp[-1] == 0.0:  # (underflow)
                continue
            b = [a_k / t_k * safe for a_k, t_k in zip(a, tp)]
            if b[-1] >= 1.0:
                continue
            R = float(np.prod([1.0 + x for x in b[:-1]])) / ((1.0 - b[-1]) * r) * safe
            if best is None or R * (lam_lo_rel * L - best[0]) < best[1] * (lam_lo_rel * L - r):
                best = (r, R)
        if best is not None:
            return best
    return best


#: Extended precision for the residuals of the eigenpair (x86's 80-bit long double), or None.
_LD = np.longdouble if np.finfo(np.longdouble).nmant >= 63 else None


def certified_radius(M) -> tuple[float, float] | None:
    """``(ρ, η)``: the spectral radius of the real square matrix ``M``, proved to lie within ``η`` of ``ρ``; or None.

    None when the dominant eigenvalue is not a real, simple one that the
    certificate of the module docstring separates from the rest (e.g. a
    complex pair), or without an extended-precision ``numpy.longdouble``
    (for the residuals).  The bound accounts for the rounding of every step.
    """
    M = np.asarray(M, dtype=float)
    n = M.shape[0]
    if n < 2:
        return (abs(float(M[0, 0])), 0.0) if n == 1 else (0.0, 0.0)
    if _LD is None:
        return None
    found = _dominant_pair(M)
    if found is None:
        return None
    lam, v, w = found
    L = abs(lam)
    if not np.isfinite(L) or L == 0.0:
        return None
    wv = float(w @ v)
    c = lam / wv  # X = M − c v wᵀ exactly, for the stored c, v, w
    absv, absw, absM = np.abs(v), np.abs(w), np.abs(M)
    gd = (n + 4) * _U / (1 - (n + 4) * _U)
    safe = 1.0 + 4 * gd
    # residuals e = X v, f = Xᵀ w and s = wᵀ X v in extended precision, with their error bounds
    ul = float(np.finfo(_LD).eps) / 2
    gl = 2 * (n + 6) * ul
    Ml, vl, wl, cl = M.astype(_LD), v.astype(_LD), w.astype(_LD), _LD(c)
    wv_l = wl @ vl
    lam_l = cl * wv_l  # λ* = c wᵀv, to within gl |c| |w|ᵀ|v|
    wvabs = float(absw @ absv)
    e = Ml @ vl - lam_l * vl
    f = Ml.T @ wl - lam_l * wl
    err_e = gl * (absM @ absv + abs(c) * wvabs * absv) * safe
    err_f = gl * (absM.T @ absw + abs(c) * wvabs * absw) * safe
    E = (float(np.abs(e).max()) + float(err_e.max())) * safe
    F = (float(np.abs(f).sum()) + float(err_f.sum())) * safe
    s = wl @ e
    s_err = (float(absw @ err_e) + gl * float(absw @ np.abs(e).astype(float))) * safe  # |s − ŝ|
    s_abs = (abs(float(s)) + s_err) * safe
    lam_err = gl * abs(c) * wvabs * safe  # |λ* − lam_l|
    lam_lo = (abs(float(lam_l)) - lam_err) * (1 - 4 * _U)
    # the resolvent of X outside a disk inside |λ*|: X̂ = fl(M − c v wᵀ), |X̂ − X| <= 3u(|M| + |c||v||w|ᵀ)
    Xh = M - np.outer(c * v, w)
    dX = 3 * _U * (_inf(M) + abs(c) * float(absv.max()) * float(absw.sum())) * safe
    got = _resolvent_bound(Xh, dX, L, lam_lo, n)
    if got is None:
        return None
    r, R = got
    # one eigenvalue μ outside |z| = r (Rouché: |c wᵀ(zI − X)⁻¹ e / z| < |1 − λ*/z| there)
    if not abs(c) * float(absw.sum()) * R * E * safe < lam_lo - r:
        return None
    # μ − λ* = c s / μ + c fᵀ(μI − X)⁻¹e / μ (f: the docstring's g): first order, then
    # λ** = λ* + c s / λ* to second order
    tau = abs(c) * F * R * E * safe
    eta0 = (abs(c) * s_abs + tau) / r * safe
    lam2 = lam_l + cl * s / lam_l
    eta = (abs(c) * s_abs * eta0 / (r * lam_lo) + tau / r + abs(c) * s_err / lam_lo
           + lam_err * (1 + abs(c) * s_abs / lam_lo ** 2)) * safe
    rho = abs(float(lam2))
    return rho, (eta + 8 * ul * rho + _U * rho) * safe


def spectral_radius(M, method: str = "auto") -> float:
    """``max |eig(M)|`` of a real square matrix.

    Parameters
    ----------
    M : array_like, shape (n, n)
    method : {"auto", "eigvals"}
        ``"auto"``: :func:`certified_radius` when it proves the value to
        within ``RTOL`` (relative), else the eigenvalues; ``"eigvals"``: the
        plain ``np.max(np.abs(np.linalg.eigvals(M)))`` (the reference path).

    Returns
    -------
    float

    Examples
    --------
    >>> spectral_radius(np.array([[0.5, 1.0], [0.0, -0.9]]))
    0.9
    """
    M = np.asarray(M, dtype=float)
    if method not in ("auto", "eigvals"):
        raise ValueError(f'method must be "auto" or "eigvals", got {method!r}')
    if M.size == 0:
        return 0.0
    if method == "auto" and np.all(np.isfinite(M)):
        got = certified_radius(M)
        if got is not None and got[1] <= RTOL * got[0]:
            return float(got[0])
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def reed_radius(alpha, A, method: str = "auto") -> float:
    """``stability_reed(alpha, A).measure`` (``ρ(A + diag α)``) by :func:`spectral_radius`.

    Parameters
    ----------
    alpha : ndarray, shape (n,)
        Finite orders (any sign, as :func:`~ecogsteer.core.model.stability_reed`).
    A : ndarray, shape (n, n)
    method : {"auto", "eigvals"}
        ``"eigvals"``: exactly ``stability_reed(alpha, A).measure``.

    Returns
    -------
    float
    """
    a = np.atleast_1d(np.asarray(alpha, dtype=float))
    M = np.array(A, dtype=float)
    if a.ndim != 1 or not np.all(np.isfinite(a)) or M.shape != (a.size, a.size) or not np.all(np.isfinite(M)):
        from .model import stability_reed

        return stability_reed(alpha, A).measure  # (its errors)
    M[np.arange(a.size), np.arange(a.size)] += a
    return spectral_radius(M, method=method)
