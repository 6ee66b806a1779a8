"""Compiled double-double kernels of :mod:`ecogsteer.core.verify` (Numba, cached on disk).

Module-level functions so that Numba's on-disk cache holds them (a kernel
defined inside a function is recompiled in every process).  No ``fastmath``:
TwoSum and TwoProduct need correctly rounded, uncontracted ``+`` and ``*``
(the tests check the products against exact rationals).  Imported lazily by
:func:`ecogsteer.core.verify._kernels`.
"""

import numba
import numpy as np

_SPLITTER = 134217729.0  # 2^27 + 1 (Dekker)
_jit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")


@_jit
def two_prod(a, b):
    """Dekker's TwoProduct: ``p + e = a · b`` exactly."""
    p = a * b
    c = _SPLITTER * a
    a1 = c - (c - a)
    a2 = a - a1
    c = _SPLITTER * b
    b1 = c - (c - b)
    b2 = b - b1
    return p, a2 * b2 - (((p - a1 * b1) - a2 * b1) - a1 * b2)


@_jit
def two_sum(a, b):
    """Knuth's TwoSum: ``s + e = a + b`` exactly."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


@_jit
def weights(a, hi, lo):
    # ψ(a, j) = ψ(a, j−1) (j − 1 − a) / j in double-double, per channel
    n = a.size
    m = hi.shape[0]
    for i in range(n):
        hi[0, i] = 1.0
        lo[0, i] = 0.0
        ph = 1.0
        pl = 0.0
        for j in range(1, m):
            fh, fl = two_sum(float(j - 1), -a[i])        # (j − 1) − a exactly
            p, e = two_prod(ph, fh)                      # (ph, pl) · (fh, fl)
            s, e = two_sum(p, e + (ph * fl + pl * fh))
            d = float(j)                                 # / j
            q1 = s / d
            p1, p2 = two_prod(q1, d)
            t, te = two_sum(s, -p1)
            q2 = (t + ((te - p2) + e)) / d
            ph, pl = two_sum(q1, q2)
            hi[j, i] = ph
            lo[j, i] = pl


@_jit
def split_row(src, d1, d2, n):
    for i in range(n):
        c = _SPLITTER * src[i]
        h = c - (c - src[i])
        d1[i] = h
        d2[i] = src[i] - h

@_jit
def axpy_dd(S, E, ah, al, a1, a2, bh, bl, b1, b2, n):
    # (S, E) += (ah + al) * (bh + bl) for vectors of n entries, pre-split hi parts
    for i in range(n):
        x = ah[i]
        y = bh[i]
        p = x * y
        e = a2[i] * b2[i] - (((p - a1[i] * b1[i]) - a2[i] * b1[i]) - a1[i] * b2[i])
        s0 = S[i]
        t = s0 + p
        bb = t - s0
        err = (s0 - (t - bb)) + (p - bb)
        S[i] = t
        E[i] += err + e + (x * bl[i] + al[i] * y)

@_jit
def scal_dd(S, E, col, c1, c2, vh, vl, v1, v2, n):
    # (S, E) += col * (vh + vl), col a float64 vector (pre-split), v a double-double scalar
    for i in range(n):
        x = col[i]
        p = x * vh
        e = c2[i] * v2 - (((p - c1[i] * v1) - c2[i] * v1) - c1[i] * v2)
        s0 = S[i]
        t = s0 + p
        bb = t - s0
        err = (s0 - (t - bb)) + (p - bb)
        S[i] = t
        E[i] += err + e + x * vl

@_jit
def split_scalar(v):
    c = _SPLITTER * v
    h = c - (c - v)
    return h, v - h

@_jit
def renorm(S, E, outh, outl, n):
    for i in range(n):
        s = S[i] + E[i]
        bb = s - S[i]
        outl[i] = (S[i] - (s - bb)) + (E[i] - bb)
        outh[i] = s

@_jit
def run(A, B, WH, WL, nl, LM, hasL, U, Lfb, XN, fb, XH, XL, UH, UL, block):
    T = U.shape[0]
    n = A.shape[0]
    p = B.shape[1]
    R = WH.shape[0]
    AT = np.ascontiguousarray(A.T)
    AT1 = np.empty_like(AT)
    AT2 = np.empty_like(AT)
    for l in range(n):
        split_row(AT[l], AT1[l], AT2[l], n)
    BT = np.ascontiguousarray(B.T)
    BT1 = np.empty_like(BT)
    BT2 = np.empty_like(BT)
    for q in range(p):
        split_row(BT[q], BT1[q], BT2[q], n)
    LT = np.empty_like(LM)
    LT1 = np.empty_like(LM)
    LT2 = np.empty_like(LM)
    for r in range(R):
        LT[r] = LM[r].T
        for l in range(n):
            split_row(LT[r, l], LT1[r, l], LT2[r, l], n)
    W1 = np.empty_like(WH)
    W2 = np.empty_like(WH)
    for r in range(R):
        for j in range(T):
            split_row(WH[r, j], W1[r, j], W2[r, j], n)
    X1 = np.zeros_like(XH)
    X2 = np.zeros_like(XH)
    split_row(XH[0], X1[0], X2[0], n)
    CS = np.zeros((R, block, n))
    CE = np.zeros((R, block, n))
    S = np.zeros(n)
    E = np.zeros(n)
    ch = np.zeros(n)
    cl = np.zeros(n)
    dh = np.zeros(n)
    dl = np.zeros(n)
    for k0 in range(0, T, block):
        k1 = min(T, k0 + block)
        CS[:] = 0.0
        CE[:] = 0.0
        # far part: sources s < k0 for every step of the block (weights of the block stay in cache)
        for r in range(R):
            m = nl[r]
            s_lo = max(0, k0 - m + 1)
            for s in range(s_lo, k0):
                k_hi = min(k1, s + m)
                for k in range(k0, k_hi):
                    j = k - s
                    axpy_dd(CS[r, k - k0], CE[r, k - k0], WH[r, j], WL[r, j], W1[r, j], W2[r, j],
                            XH[s], XL[s], X1[s], X2[s], n)
        for k in range(k0, k1):
            kk = k - k0
            # near part: sources k0 <= s <= k
            for r in range(R):
                m = nl[r]
                for s in range(max(k0, k - m + 1), k + 1):
                    j = k - s
                    axpy_dd(CS[r, kk], CE[r, kk], WH[r, j], WL[r, j], W1[r, j], W2[r, j],
                            XH[s], XL[s], X1[s], X2[s], n)
            S[:] = 0.0
            E[:] = 0.0
            # A x[k] = Σ_l A[:, l] x_l[k]
            for l in range(n):
                scal_dd(S, E, AT[l], AT1[l], AT2[l], XH[k, l], XL[k, l], X1[k, l], X2[k, l], n)
            # the input u_k (dd), then B u_k
            for q in range(p):
                uh = U[k, q]
                ul = 0.0
                if fb:
                    # v = Σ_{j<=min(k,J)} L[k, j, q, :] (x[k−j] − x_nominal[k−j])
                    vh = 0.0
                    ve = 0.0
                    for jj in range(min(k, Lfb.shape[1] - 1) + 1):
                        sk = k - jj
                        for l in range(n):
                            g = Lfb[k, jj, q, l]
                            if g == 0.0:
                                continue
                            y = -XN[sk, l]
                            s_ = XH[sk, l] + y
                            bb = s_ - XH[sk, l]
                            e_ = (XH[sk, l] - (s_ - bb)) + (y - bb)
                            e_ += XL[sk, l]
                            d_h = s_ + e_
                            bb = d_h - s_
                            d_l = (s_ - (d_h - bb)) + (e_ - bb)
                            pr = g * d_h
                            g1, g2 = split_scalar(g)
                            e1, e2 = split_scalar(d_h)
                            pe = g2 * e2 - (((pr - g1 * e1) - g2 * e1) - g1 * e2)
                            t = vh + pr
                            bb = t - vh
                            ve += (vh - (t - bb)) + (pr - bb) + pe + g * d_l
                            vh = t
                    # u = U − v
                    t = uh - vh
                    bb = t - uh
                    e_ = (uh - (t - bb)) + (-vh - bb) - ve
                    uh = t + e_
                    bb = uh - t
                    ul = (t - (uh - bb)) + (e_ - bb)
                UH[k, q] = uh
                UL[k, q] = ul
                u1, u2 = split_scalar(uh)
                scal_dd(S, E, BT[q], BT1[q], BT2[q], uh, ul, u1, u2, n)
            # minus the memory terms
            for r in range(R):
                renorm(CS[r, kk], CE[r, kk], ch, cl, n)
                if hasL[r]:
                    for l in range(n):
                        c1, c2 = split_scalar(-ch[l])
                        scal_dd(S, E, LT[r, l], LT1[r, l], LT2[r, l], -ch[l], -cl[l], c1, c2, n)
                else:
                    for i in range(n):
                        y = -ch[i]
                        t = S[i] + y
                        bb = t - S[i]
                        E[i] += (S[i] - (t - bb)) + (y - bb) - cl[i]
                        S[i] = t
            renorm(S, E, dh, dl, n)
            for i in range(n):
                XH[k + 1, i] = dh[i]
                XL[k + 1, i] = dl[i]
            split_row(XH[k + 1], X1[k + 1], X2[k + 1], n)

@_jit
def probes_tv(A, B, WH, nl, LM, hasL, Lfb, X):
    # float64 propagation of probe columns under
    # x[k+1] = A x[k] − B Σ_{j<=min(k,J)} L[k, j] x[k−j] − Σ_r L_r Σ_j ψ_r x[k−j]
    T = X.shape[0] - 1
    n = A.shape[0]
    m = X.shape[2]
    R = WH.shape[0]
    C = np.zeros((n, m))
    for k in range(T):
        acc = A @ X[k]
        for jj in range(min(k, Lfb.shape[1] - 1) + 1):
            acc -= B @ (np.ascontiguousarray(Lfb[k, jj]) @ X[k - jj])
        for r in range(R):
            C[:] = 0.0
            lo = max(0, k - nl[r] + 1)
            for s in range(lo, k + 1):
                j = k - s
                for i in range(n):
                    w = WH[r, j, i]
                    for c in range(m):
                        C[i, c] += w * X[s, i, c]
            if hasL[r]:
                acc -= LM[r] @ C
            else:
                acc -= C
        X[k + 1] = acc
