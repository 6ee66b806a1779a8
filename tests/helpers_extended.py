"""Extended-precision references for the unstable-steering tests (written from the model, not the package).

* :func:`ld_simulate`: the full-memory DTLFON ``x[k+1] = A x[k] + B u_k − Σ_{j<=k} ψ(α, j+1) x[k−j]``
  by the plain O(T²) loop in ``np.longdouble`` (x86-64: 64-bit mantissa, ε ≈ 1.1e-19), the input
  either given (open loop) or the tracking law ``u_k = u[k] − L[k](x[k] − x_nom[k])`` evaluated
  on the extended-precision state (closed loop).
* :func:`mp_min_energy`: the corrected Theorem-4 minimum-energy input of ``N(α, A, B)`` by the
  Gramian formula in mpmath (50 digits), ``ũ[j] = (G_{T−1−j} B)ᵀ W⁻¹ (x_d − G_T x0)``.
"""

import mpmath
import numpy as np
import pytest

LD = np.longdouble
EXTENDED = np.finfo(LD).eps < 1e-18
#: Tests whose reference is the long-double replay: on a platform where long double is float64 it cannot
#: check anything, so they skip saying so.
needs_ld = pytest.mark.skipif(not EXTENDED, reason="np.longdouble is not an extended type on this platform")


def _ld_weights(alpha, n_terms):
    a = np.asarray(alpha, dtype=LD)
    w = np.empty((n_terms, a.size), dtype=LD)
    w[0] = 1
    for j in range(1, n_terms):
        w[j] = w[j - 1] * (LD(j - 1) - a) / LD(j)
    return w


def ld_simulate(alpha, A, B, x0, u, L=None, x_nominal=None):
    """``(x, u_applied)`` in long double; ``L`` (T, p, n) or (p, n) switches the tracking law on.

    ``L`` of shape (T, J+1, p, n) is the memory law
    ``u_k = u[k] − Σ_{j<=min(k,J)} L[k, j] (x[k−j] − x_nom[k−j])``.
    """
    A, B = np.asarray(A, dtype=LD), np.asarray(B, dtype=LD)
    u = np.asarray(u, dtype=LD)
    T, n = u.shape[0], A.shape[0]
    w = _ld_weights(alpha, T + 1)[1:]                 # ψ(α, j+1), j = 0 … T−1
    x = np.zeros((T + 1, n), dtype=LD)
    x[0] = np.asarray(x0, dtype=LD)
    ua = np.empty_like(u)
    lags = 0
    if L is not None:
        L = np.asarray(L, dtype=LD)
        if L.ndim == 4:
            lags = L.shape[1] - 1
        else:
            L = np.broadcast_to(L, (T,) + L.shape[-2:])[:, None]
        xn = np.asarray(x_nominal, dtype=LD)
    for k in range(T):
        uk = u[k]
        if L is not None:
            for j in range(min(k, lags) + 1):
                uk = uk - L[k, j] @ (x[k - j] - xn[k - j])
        ua[k] = uk
        mem = np.sum(w[: k + 1][::-1] * x[: k + 1], axis=0)   # Σ_j ψ(α, j+1) x[k−j]
        x[k + 1] = A @ x[k] + B @ uk - mem
    return x, ua


def ld_growth(alpha, A, T):
    """``max_k ‖G_k‖₂`` of the free network over ``k <= T`` (transition matrices in long double)."""
    A = np.asarray(A, dtype=LD)
    n = A.shape[0]
    w = _ld_weights(alpha, T + 1)[1:]
    G = np.zeros((T + 1, n, n), dtype=LD)
    G[0] = np.eye(n, dtype=LD)
    for k in range(T):
        G[k + 1] = A @ G[k] - np.einsum("jn,jnm->nm", w[: k + 1][::-1], G[: k + 1])
    return float(max(np.linalg.norm(g.astype(float), 2) for g in G))


def mp_min_energy(alpha, A, B, x0, xd, T, dps=50):
    """Minimum-energy ``ũ`` (T, p) of ``N(α, A, B)`` from ``x0`` to ``x_d`` by the Gramian, in mpmath."""
    with mpmath.workdps(dps):
        n = len(alpha)
        A = mpmath.matrix(np.asarray(A, float).tolist())
        B = mpmath.matrix(np.asarray(B, float).tolist())
        p = B.cols
        psi = [[mpmath.mpf(1)] * n]
        for j in range(1, T + 2):
            psi.append([psi[-1][i] * (j - 1 - mpmath.mpf(float(alpha[i]))) / j for i in range(n)])
        A0 = A.copy()
        for i in range(n):
            A0[i, i] -= psi[1][i]
        # H_k = G_k B and g_k = G_k x0 by the Theorem-4 recursion, Ã_0 = A − D_1, Ã_j = −D_{j+1}
        Hs = [B.copy()]
        gs = [mpmath.matrix(np.asarray(x0, float).tolist())]
        for k in range(1, T + 1):
            Hk = A0 * Hs[k - 1]
            gk = A0 * gs[k - 1]
            for j in range(1, k):
                for i in range(n):
                    d = psi[j + 1][i]
                    for q in range(p):
                        Hk[i, q] -= d * Hs[k - 1 - j][i, q]
                    gk[i] -= d * gs[k - 1 - j][i]
            Hs.append(Hk)
            gs.append(gk)
        W = mpmath.zeros(n, n)
        for k in range(T):
            W += Hs[k] * Hs[k].T
        eta = mpmath.lu_solve(W, mpmath.matrix(np.asarray(xd, float).tolist()) - gs[T])
        out = np.empty((T, p))
        for j in range(T):
            v = Hs[T - 1 - j].T * eta
            out[j] = [float(v[q]) for q in range(p)]
        return out
