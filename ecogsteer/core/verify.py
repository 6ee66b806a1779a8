"""Independent verification of a steering input in double-double arithmetic.

A float64 replay of an input on an unstable loop amplifies its own rounding
(``2⁻⁵³ × growth``) and can agree with a wrong design.  This module replays the
input on the **original** network ``N(α, A, B)`` (or on any
:class:`~ecogsteer.core.model.MemoryLoop`) with full memory in double-double
arithmetic — every state is an unevaluated sum ``hi + lo`` of two float64
numbers, about 32 significant digits — built on the error-free
transformations TwoSum (Knuth) and TwoProduct (Dekker's split; NumPy has no
FMA).  The Grünwald–Letnikov weights ``ψ(β, j)`` are computed in
double-double too.  The input itself is taken as given (the float64 numbers
in ``steering.npz``): what is verified is the state that *this* input
produces, not the input the design meant.

Two forms of the input are replayed:

- open loop, ``u[k]`` as stored;
- the tracking law ``u_k = u[k] − L[k] (x[k] − x_nominal[k])`` on the
  measured state (the feedback form of a design), or its memory form
  ``u_k = u[k] − Σ_{j<=J} L[k, j] (x[k−j] − x_nominal[k−j])``, evaluated in
  double-double at every step.

Attainable accuracy
-------------------
The replay reports an *estimate* of its own error, not an enclosure.  Every
step injects a local rounding error bounded (first-order, with a factor-4
margin) by ``4 (m_k + 4) 2⁻¹⁰⁶ · s[k]``, where ``m_k`` is the number of
terms summed at step ``k`` (the lags, ``n`` and ``p``) and ``s[k]`` is the sum
of the magnitudes of those terms (the GL weights' own double-double error,
``≤ 4 j 2⁻¹⁰⁶ |ψ|``, is inside the same term).  That error is carried to
``x[T]`` by the loop's transition matrices, so

    accuracy ≈ √(n/m) Σ_k a(T−1−k) ‖δ[k]‖₂,

with ``a(t)`` the amplification of the verified loop: ``‖G_t V‖₂`` for ``m``
random orthonormal probe columns ``V`` (``V = I`` when ``n <= 8``, then
``a(t) = ‖G_t‖₂`` exactly), measured by a float64 propagation of the probes;
``√(n/m)`` covers what the probes can miss.  A verification is **conclusive**
only when the error and this accuracy leave no doubt about the tolerance:
reached if ``error + accuracy <= tol · scale``, missed if
``error − accuracy > tol · scale``, inconclusive otherwise.  On a loop that
amplifies by ``1e33`` the accuracy is of order ``‖x‖`` and an ``ok`` cannot be
claimed; the report says so instead of guessing.

We chose this estimate over a rigorous interval enclosure because the
enclosure would need rigorous bounds on ``‖G_t‖`` (themselves an
extended-precision computation as expensive as the replay) and would be
pessimistic by the same ``√(n/m)``-type factors we already include; the
estimate's margin (factor 4 per operation, ``√(n/m)`` on the probes) is many
orders of magnitude smaller than the gap between the double-double rounding
level (~1e-32) and any tolerance we use (1e-8 by default).

Cost
----
The replay is ``O(T² n)`` operations of about 21 flops (the memory
convolution), vectorised over channels.  The compiled kernel (Numba,
blocked over time so that the weights stay in cache) does about 3e8 terms
per second on one core: about 0.2 s for ``n = 128, T = 1000`` and a few
seconds for ``n = 32, T = 10,000``.  ``engine="numpy"`` is the reference path
(pairwise double-double sums, vectorised over lags and channels) that the
tests compare with the compiled one and with mpmath at 50 digits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache

import numpy as np

from ..errors import DivergenceError
from .fractional import as_orders, gl_weights
from .model import DTLFON, MemoryLoop, MemoryTerm, as_memory, as_network, propagate  # noqa: F401 (DTLFON: doctests)
from ._threads import blas_limit

__all__ = [
    "DDTrajectory",
    "Verification",
    "gl_weights_dd",
    "simulate_dd",
    "amplification",
    "verify",
    "error_scale",
    "feedback_lags",
    "ROUNDING_DD",
]

#: Unit roundoff of double-double arithmetic, 2⁻¹⁰⁶.
ROUNDING_DD = 2.0 ** -106
_SPLITTER = 134217729.0  # 2^27 + 1 (Dekker)
_BLOCK = 64              # time block of the compiled kernel (weights of one block stay in cache)
_PROBES = 8              # probe columns of the amplification estimate


# --------------------------------------------------------------------------- error-free transformations
# NumPy versions (element-wise, any shape).  Never let a compiler contract a*b+c into an FMA here:
# these identities hold for correctly rounded + and * only.

def two_sum(a, b):
    """Knuth's TwoSum: ``s + e = a + b`` exactly, ``s = fl(a + b)``."""
    s = a + b
    bb = s - a
    e = (a - (s - bb)) + (b - bb)
    return s, e


def _split(a):
    c = _SPLITTER * a
    h = c - (c - a)
    return h, a - h


def two_prod(a, b):
    """Dekker's TwoProduct: ``p + e = a · b`` exactly, ``p = fl(a · b)`` (no FMA needed)."""
    p = a * b
    a1, a2 = _split(a)
    b1, b2 = _split(b)
    e = a2 * b2 - (((p - a1 * b1) - a2 * b1) - a1 * b2)
    return p, e


def dd_add(ah, al, bh, bl):
    """Double-double sum (the accurate, IEEE-style variant)."""
    s, e = two_sum(ah, bh)
    t, f = two_sum(al, bl)
    e = e + t
    s, e = two_sum(s, e)
    e = e + f
    return two_sum(s, e)


def dd_mul(ah, al, bh, bl):
    """Double-double product."""
    p, e = two_prod(ah, bh)
    e = e + (ah * bl + al * bh)
    return two_sum(p, e)


def dd_div_scalar(ah, al, b):
    """Double-double divided by a float64."""
    q1 = ah / b
    p1, p2 = two_prod(q1, b)
    s, e = two_sum(ah, -p1)
    e = (e - p2) + al
    q2 = (s + e) / b
    return two_sum(q1, q2)


def _dd_sum(h, l, axis=0):
    """Pairwise double-double sum of ``h + l`` along ``axis`` (NumPy reference)."""
    h = np.moveaxis(np.asarray(h, float), axis, 0)
    l = np.moveaxis(np.asarray(l, float), axis, 0)
    if h.shape[0] == 0:
        z = np.zeros(h.shape[1:])
        return z, z.copy()
    while h.shape[0] > 1:
        m = h.shape[0] // 2
        sh, sl = dd_add(h[:m], l[:m], h[m : 2 * m], l[m : 2 * m])
        if h.shape[0] % 2:
            sh = np.concatenate([sh, h[2 * m :]])
            sl = np.concatenate([sl, l[2 * m :]])
        h, l = sh, sl
    return h[0], l[0]


# --------------------------------------------------------------------------- GL weights in double-double

def gl_weights_dd(alpha, n_terms: int, engine: str = "auto"):
    """Grünwald–Letnikov weights ``ψ(α_i, j)``, ``j = 0 … n_terms-1``, in double-double.

    The recursion ``ψ(a, j) = ψ(a, j−1) (j − 1 − a) / j`` of
    :func:`ecogsteer.core.fractional.gl_weights` (paper Eq. (2)), each factor
    formed exactly (TwoSum of ``j − 1`` and ``−a``) and multiplied and divided
    in double-double; the relative error of ``ψ(a, j)`` is below ``4 j 2⁻¹⁰⁶``.

    Returns
    -------
    hi, lo : ndarray, shape (n_terms, n)
        ``ψ = hi + lo``; ``hi`` equals :func:`~ecogsteer.core.fractional.gl_weights`
        to float64 rounding.

    Examples
    --------
    >>> hi, lo = gl_weights_dd([0.5], 3)
    >>> float(hi[2, 0]), abs(float(lo[2, 0])) < 1e-17
    (-0.125, True)
    """
    a = as_orders(alpha)
    n_terms = int(n_terms)
    if n_terms < 0:
        raise ValueError(f"n_terms must be >= 0, got {n_terms}")
    kern = _kernels() if engine in ("auto", "numba") else None
    if engine == "numba" and kern is None:
        raise ValueError("engine='numba' needs Numba installed")
    if engine not in ("auto", "numba", "numpy"):
        raise ValueError(f"engine must be 'auto', 'numba' or 'numpy', got {engine!r}")
    hi = np.zeros((n_terms, a.size))
    lo = np.zeros((n_terms, a.size))
    if n_terms == 0:
        return hi, lo
    if kern is not None:
        kern["weights"](a, hi, lo)
        return hi, lo
    hi[0] = 1.0
    ph, pl = np.ones(a.size), np.zeros(a.size)
    for j in range(1, n_terms):
        fh, fl = two_sum(float(j - 1), -a)
        ph, pl = dd_mul(ph, pl, fh, fl)
        ph, pl = dd_div_scalar(ph, pl, float(j))
        hi[j], lo[j] = ph, pl
    return hi, lo


# --------------------------------------------------------------------------- the replay

@dataclass(frozen=True)
class DDTrajectory:
    """A double-double trajectory: ``x = x_hi + x_lo`` (and the applied input ``u = u_hi + u_lo``)."""

    x_hi: np.ndarray   # (T+1, n)
    x_lo: np.ndarray   # (T+1, n)
    u_hi: np.ndarray   # (T, p) the input applied (the tracking law evaluated, or u itself)
    u_lo: np.ndarray   # (T, p)
    engine: str
    diverged: bool = False

    @property
    def x(self) -> np.ndarray:
        """The trajectory rounded to float64."""
        return self.x_hi + self.x_lo

    @property
    def u(self) -> np.ndarray:
        """The applied input rounded to float64."""
        return self.u_hi + self.u_lo


def _as_loop(model, memory=None) -> MemoryLoop:
    if isinstance(model, MemoryLoop):
        if memory is not None:
            raise ValueError("memory applies to a DTLFON; a MemoryLoop carries its memory in its terms")
        return model
    net = as_network(model)  # a DTLFON, a fitted model or arrays (TypeError otherwise)
    return MemoryLoop(net.A, net.B, (MemoryTerm(None, net.alpha, as_memory(memory)),))


def feedback_lags(L, T, n, p) -> np.ndarray:
    """A tracking gain as lags ``(T, J+1, p, n)``: ``L[k]`` (T, p, n) is the law with ``J = 0``.

    The law is ``u_k = u[k] − Σ_{j=0}^{min(k,J)} L[k, j] (x[k−j] − x_nominal[k−j])``.
    A one-line ``ValueError`` names a wrong shape or non-finite entries.
    """
    L = np.asarray(L, dtype=float)
    if L.ndim == 3:
        L = L[:, None]
    if L.ndim != 4 or L.shape[0] != T or L.shape[2:] != (p, n) or L.shape[1] < 1:
        raise ValueError(f"L must have shape ({T}, {p}, {n}) or ({T}, J+1, {p}, {n}), got {L.shape}")
    if not np.all(np.isfinite(L)):
        raise ValueError("L must be finite")
    return L


def _feedback_arrays(L, x_nominal, T, n, p):
    if L is None and x_nominal is None:
        return None, None
    if L is None or x_nominal is None:
        raise ValueError("the tracking law needs both L (T, p, n) or (T, J+1, p, n) and x_nominal (T+1, n)")
    L = feedback_lags(L, T, n, p)
    xn = np.ascontiguousarray(np.asarray(x_nominal, dtype=float))
    if xn.shape not in ((T + 1, n), (T, n)):
        raise ValueError(f"x_nominal must have shape ({T + 1}, {n}), got {xn.shape}")
    if not (np.all(np.isfinite(L)) and np.all(np.isfinite(xn))):
        raise ValueError("L and x_nominal must be finite")
    return L, xn


def _check_inputs(loop, x0, u):
    n, p = loop.n, loop.p
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (n,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0 must be a finite vector of {n} entries, got shape {x0.shape}")
    u = np.ascontiguousarray(np.asarray(u, dtype=float))
    if u.ndim != 2 or u.shape[1] != p:
        raise ValueError(f"u must have shape (T, {p}), got {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError("u contains non-finite values")
    return x0, u


def _term_arrays(loop: MemoryLoop, T: int, engine: str):
    """Per-term weights ψ(β_r, j+1) (hi, lo), lags kept, and the L_r (identity flagged)."""
    n = loop.n
    R = len(loop.terms)
    WH = np.zeros((max(R, 1), T, n))
    WL = np.zeros((max(R, 1), T, n))
    nl = np.zeros(max(R, 1), dtype=np.int64)
    LM = np.zeros((max(R, 1), n, n))
    hasL = np.zeros(max(R, 1), dtype=np.bool_)
    for r, t in enumerate(loop.terms):
        h, l = gl_weights_dd(t.order, T + 1, engine=engine)
        keep = T if t.memory is None else min(T, t.memory + 1)
        WH[r, :keep] = h[1 : keep + 1]
        WL[r, :keep] = l[1 : keep + 1]
        nl[r] = keep
        if t.L is not None:
            LM[r] = t.L
            hasL[r] = True
    return WH[:R] if R else WH[:0], WL[:R] if R else WL[:0], nl[:R], LM[:R], hasL[:R]


def simulate_dd(model, x0, u, *, L=None, x_nominal=None, memory=None, engine: str = "auto") -> DDTrajectory:
    """Full-memory simulation in double-double arithmetic (paper Eq. (1), Prop. 2 form).

    ``x[k+1] = A x[k] + B u_k − Σ_{j=0}^{k} M_j x[k−j]`` with
    ``M_j = Σ_r L_r diag(ψ(β_r, j+1))`` (``D^α_{j+1}`` for a DTLFON) and
    ``u_k = u[k]`` or, with ``L`` and ``x_nominal``, the tracking law
    ``u_k = u[k] − L[k] (x[k] − x_nominal[k])`` evaluated on the simulated state.

    Parameters
    ----------
    model : DTLFON or MemoryLoop
    x0 : array_like, shape (n,)
    u : array_like, shape (T, p)
        The float64 input (taken as exact).
    L : array_like, shape (T, p, n) or (T, J+1, p, n), optional
        The tracking gain; with lags, the memory law
        ``u_k = u[k] − Σ_{j=0}^{min(k,J)} L[k, j] (x[k−j] − x_nominal[k−j])``
        (:func:`feedback_lags`).
    x_nominal : array_like, shape (T+1, n), optional
    memory : None, "full" or int
        For a DTLFON: lags kept (the original network has full memory).
    engine : {"auto", "numba", "numpy"}
        The compiled kernel (default when Numba is installed) or the NumPy
        reference path.

    Returns
    -------
    DDTrajectory

    Examples
    --------
    >>> net = DTLFON([0.5], [[0.1]], [[1.0]])
    >>> traj = simulate_dd(net, [1.0], np.zeros((2, 1)))
    >>> traj.x[:, 0].round(6).tolist()     # x1 = 0.1 + 0.5, x2 = 0.06 + 0.3 + 0.125
    [1.0, 0.6, 0.485]
    """
    loop = _as_loop(model, memory)
    x0, u = _check_inputs(loop, x0, u)
    T, n, p = u.shape[0], loop.n, loop.p
    Lfb, xn = _feedback_arrays(L, x_nominal, T, n, p)
    if engine not in ("auto", "numba", "numpy"):
        raise ValueError(f"engine must be 'auto', 'numba' or 'numpy', got {engine!r}")
    kern = _kernels() if engine in ("auto", "numba") else None
    if engine == "numba" and kern is None:
        raise ValueError("engine='numba' needs Numba installed")
    WH, WL, nl, LM, hasL = _term_arrays(loop, T, "numpy" if kern is None else "numba")
    XH = np.zeros((T + 1, n))
    XL = np.zeros((T + 1, n))
    UH = np.zeros((T, p))
    UL = np.zeros((T, p))
    XH[0] = x0
    with np.errstate(over="ignore", invalid="ignore"):
        if kern is not None:
            fb = Lfb is not None
            Lk = Lfb if fb else np.zeros((0, 1, p, n))
            xk = xn if fb else np.zeros((0, n))
            kern["run"](np.ascontiguousarray(loop.A), np.ascontiguousarray(loop.B), WH, WL, nl, LM, hasL,
                        u, Lk, xk, fb, XH, XL, UH, UL, _BLOCK)
            used = "double-double (compiled)"
        else:
            _run_numpy(loop.A, loop.B, WH, WL, nl, LM, hasL, u, Lfb, xn, XH, XL, UH, UL)
            used = "double-double (numpy)"
    diverged = not (np.all(np.isfinite(XH)) and np.all(np.isfinite(XL)))
    return DDTrajectory(XH, XL, UH, UL, used, diverged)


def _dd_matvec(M, vh, vl):
    """``M (vh + vl)`` with M float64 (rows) in double-double (pairwise over columns)."""
    ph, pe = two_prod(M, vh[None, :])
    sh, sl = _dd_sum(ph, pe + M * vl[None, :], axis=1)
    return sh, sl


def _run_numpy(A, B, WH, WL, nl, LM, hasL, U, Lfb, xn, XH, XL, UH, UL):
    T = U.shape[0]
    for k in range(T):
        xh, xl = XH[k], XL[k]
        parts = [_dd_matvec(A, xh, xl)]
        if Lfb is not None:
            uh, ul = U[k].copy(), np.zeros_like(U[k])
            for j in range(min(k, Lfb.shape[1] - 1) + 1):   # Σ_j L[k, j] (x[k−j] − x_nominal[k−j])
                dh, dl = dd_add(XH[k - j], XL[k - j], -xn[k - j], np.zeros_like(xh))
                vh, vl = _dd_matvec(Lfb[k, j], dh, dl)
                uh, ul = dd_add(uh, ul, -vh, -vl)
        else:
            uh, ul = U[k].copy(), np.zeros_like(U[k])
        UH[k], UL[k] = uh, ul
        parts.append(_dd_matvec(B, uh, ul))
        for r in range(WH.shape[0]):
            m = min(k + 1, int(nl[r]))
            if m == 0:
                continue
            # Σ_{j<m} ψ(β, j+1) x[k−j], pairwise over the lags
            wh, wl = WH[r, :m], WL[r, :m]
            sh_, sl_ = XH[k - m + 1 : k + 1][::-1], XL[k - m + 1 : k + 1][::-1]
            ph, pl = dd_mul(wh, wl, sh_, sl_)
            ch, cl = _dd_sum(ph, pl, axis=0)
            if hasL[r]:
                ch, cl = _dd_matvec(LM[r], ch, cl)
            parts.append((-ch, -cl))
        h = np.stack([q[0] for q in parts])
        l = np.stack([q[1] for q in parts])
        XH[k + 1], XL[k + 1] = _dd_sum(h, l, axis=0)


# --------------------------------------------------------------------------- compiled kernels

@cache
def _kernels():
    """The compiled kernels (:mod:`ecogsteer.core._ddkernels`), or None without Numba."""
    try:
        from . import _ddkernels as k
    except ImportError:  # pragma: no cover - numba is a dependency
        return None
    return {"weights": k.weights, "run": k.run, "probes_tv": k.probes_tv}


# --------------------------------------------------------------------------- amplification

def amplification(model, horizon: int, *, L=None, memory=None, probes: int = _PROBES, seed: int = 0):
    """Amplification ``a(t)`` of a loop over ``t = 0 … horizon``: how much it can grow an error.

    ``a(t) = ‖G_t V‖₂`` with ``G_t`` the loop's transition matrices (the
    response at ``t`` to a unit state at 0, memory included) and ``V`` the
    identity when ``n <= probes``, else ``probes`` random orthonormal columns
    (seeded); so ``a(t) = ‖G_t‖₂`` exactly for small networks and a lower
    estimate of it otherwise.  With a gain ``L`` (T, p, n) the loop is the
    closed loop of the tracking law, ``A − B L[k]`` at step ``k``; with lags
    (T, J+1, p, n) that of the memory law, ``− B L[k, j]`` on ``x[k−j]``.
    Amplifications beyond the float64 range are ``inf``.

    Returns
    -------
    a : ndarray, shape (horizon + 1,)
    m : int
        The number of probe columns (``n`` when exact).

    Examples
    --------
    >>> a, m = amplification(DTLFON([0.0], [[2.0]], [[1.0]]), 3)
    >>> a.tolist(), m
    ([1.0, 2.0, 4.0, 8.0], 1)
    """
    loop = _as_loop(model, memory)
    T = int(horizon)
    n = loop.n
    if n <= probes:
        V = np.eye(n)
    else:
        rng = np.random.default_rng(seed)
        V = np.linalg.qr(rng.standard_normal((n, probes)))[0]
    m = V.shape[1]
    scales = (1.0, 1e-290)  # a probe that overflows is rerun from a tiny start (a linear loop)
    X = None
    for sc in scales:
        try:
            if L is None:
                with blas_limit(1):  # narrow products: threads only cost
                    X = propagate(loop, V * sc, horizon=T)
            else:
                X = _probes_feedback(loop, V * sc, np.asarray(L, float), T)
            break
        except DivergenceError:
            X = None
    if X is None:
        return np.full(T + 1, np.inf), m
    with np.errstate(over="ignore", invalid="ignore"):
        a = np.linalg.norm(X, ord=2, axis=(1, 2)) / sc
    a[~np.isfinite(a)] = np.inf
    return a, m


def _probes_feedback(loop, V, L, T):
    n, p = loop.n, loop.p
    L = feedback_lags(L, T, n, p)
    kern = _kernels()
    WH, _, nl, LM, hasL = _term_arrays(loop, T, "numpy" if kern is None else "numba")
    X = np.zeros((T + 1, n, V.shape[1]))
    X[0] = V
    with np.errstate(over="ignore", invalid="ignore"):
        if kern is not None:
            kern["probes_tv"](np.ascontiguousarray(loop.A), np.ascontiguousarray(loop.B), WH, nl, LM, hasL,
                              np.ascontiguousarray(L), X)
        else:
            for k in range(T):
                acc = loop.A @ X[k]
                for j in range(min(k, L.shape[1] - 1) + 1):
                    acc -= loop.B @ (L[k, j] @ X[k - j])
                for r in range(WH.shape[0]):
                    lo = max(0, k - int(nl[r]) + 1)
                    c = np.einsum("jn,jnm->nm", WH[r, : k - lo + 1], X[lo : k + 1][::-1])
                    acc -= LM[r] @ c if hasL[r] else c
                X[k + 1] = acc
    if not np.all(np.isfinite(X)):
        raise DivergenceError("probe overflow")
    return X


# --------------------------------------------------------------------------- verification

@dataclass(frozen=True)
class Verification:
    """An independent, double-double check of where an input takes a network.

    Attributes
    ----------
    x : ndarray, shape (T+1, n)
        The verified trajectory (double-double, rounded to float64).
    u : ndarray, shape (T, p)
        The input applied (the tracking law evaluated on ``x``, or ``u``).
    final_error : float
        ``‖x[T] − x_d‖₂`` (difference formed in double-double).
    scale : float
        ``max(‖x_d‖₂, ‖x_0‖₂)`` (1 when both are 0): the relative error is
        ``final_error / scale``.
    accuracy : float
        Estimated error of the verification itself at ``x[T]`` (absolute; see
        the module notes).
    tolerance : float
        Relative tolerance.
    verdict : {"reached", "missed", "inconclusive"}
    amplification : ndarray, shape (T+1,)
        ``a(t)`` of the verified loop (:func:`amplification`).
    method : str
    """

    x: np.ndarray
    u: np.ndarray
    final_error: float
    scale: float
    accuracy: float
    tolerance: float
    verdict: str
    amplification: np.ndarray
    probes: int
    method: str
    feedback: bool
    details: dict = field(default_factory=dict)

    @property
    def relative_error(self) -> float:
        return self.final_error / self.scale

    @property
    def relative_accuracy(self) -> float:
        return self.accuracy / self.scale

    @property
    def reached(self) -> bool:
        """True only if ``x[T]`` is within the tolerance beyond doubt."""
        return self.verdict == "reached"

    @property
    def conclusive(self) -> bool:
        return self.verdict != "inconclusive"

    @property
    def growth(self) -> float:
        """Largest amplification over the horizon, ``max_t a(t)``."""
        return float(np.max(self.amplification)) if self.amplification.size else 1.0

    def as_dict(self) -> dict:
        """JSON-ready summary (floats; ``None`` for non-finite)."""
        def f(v):
            v = float(v)
            return v if math.isfinite(v) else None
        return {
            "method": self.method,
            "input": (("memory law u[k] - sum_{j<=%d} L_history[k, j](x[k-j] - x_nominal[k-j])" % self.details["lags"]
                       if self.details.get("lags") else "tracking law u[k] - L[k](x[k] - x_nominal[k])")
                      if self.feedback else "open loop u[k]"),
            "final_error": f(self.final_error),
            "final_error_relative": f(self.relative_error),
            "scale": f(self.scale),
            "accuracy": f(self.accuracy),
            "accuracy_relative": f(self.relative_accuracy),
            "tolerance": float(self.tolerance),
            "verdict": self.verdict,
            "conclusive": self.conclusive,
            "amplification": f(self.growth),
            "amplification_final": f(self.amplification[-1]) if self.amplification.size else 1.0,
            "probes": int(self.probes),
            **self.details,
        }


def error_scale(x0, xd) -> float:
    """``max(‖x_d‖₂, ‖x_0‖₂)``, or 1 when both vanish: the scale of relative steering errors."""
    s = max(float(np.linalg.norm(xd)), float(np.linalg.norm(x0)))
    return s if s > 0 else 1.0


def verify(model, x0, u, xd, *, L=None, x_nominal=None, tolerance: float = 1e-8, memory=None,
           engine: str = "auto", amp=None) -> Verification:
    """Verify, in double-double, that an input takes ``model`` from ``x0`` to ``xd``.

    Replays ``u`` (or the tracking law ``u[k] − L[k](x[k] − x_nominal[k])``)
    on the full-memory network (:func:`simulate_dd`), measures
    ``‖x[T] − x_d‖₂`` and estimates the replay's own accuracy from the
    verified loop's amplification (:func:`amplification`).

    Parameters
    ----------
    model : DTLFON or MemoryLoop
        The network the input is applied to (the original network).
    x0, xd : array_like, shape (n,)
    u : array_like, shape (T, p)
    L, x_nominal : array_like, optional
        The tracking law (both or neither).
    tolerance : float
        Relative tolerance on ``‖x[T] − x_d‖₂ / max(‖x_d‖₂, ‖x_0‖₂)``.
    amp : tuple (a, m), optional
        A precomputed :func:`amplification` of the same loop (reused).

    Returns
    -------
    Verification

    Examples
    --------
    >>> net = DTLFON([0.0], [[0.5]], [[1.0]])
    >>> v = verify(net, [1.0], [[1.5]], [2.0])     # x1 = 0.5 + 1.5
    >>> v.verdict, v.final_error
    ('reached', 0.0)
    """
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be a positive number, got {tolerance!r}")
    loop = _as_loop(model, memory)
    traj = simulate_dd(loop, x0, u, L=L, x_nominal=x_nominal, engine=engine)
    T, n = traj.x_hi.shape[0] - 1, loop.n
    xd = np.asarray(xd, dtype=float)
    if xd.shape != (n,) or not np.all(np.isfinite(xd)):
        raise ValueError(f"xd must be a finite vector of {n} entries, got shape {xd.shape}")
    x0 = np.asarray(x0, dtype=float)
    scale = error_scale(x0, xd)
    feedback = L is not None
    if amp is None:
        a, m = amplification(loop, T, L=L if feedback else None)
    else:
        a, m = amp
        a = np.asarray(a, float)
        if a.shape != (T + 1,):
            raise ValueError(f"amp must hold {T + 1} amplifications, got shape {a.shape}")
    details = {}
    if feedback and np.ndim(L) == 4 and np.shape(L)[1] > 1:
        details["lags"] = int(np.shape(L)[1] - 1)  # the memory law (its J)
    if traj.diverged:
        err, acc, verdict = math.inf, math.inf, "missed"
        k = int(np.argmax(~np.all(np.isfinite(traj.x_hi), axis=1)))
        details["diverged_at_step"] = k
    else:
        with np.errstate(over="ignore", invalid="ignore"):   # a state near the float64 limit: err = inf, missed
            dh, dl = two_sum(traj.x_hi[-1], -xd)
            err = float(np.linalg.norm(dh + (dl + traj.x_lo[-1])))
            acc = _accuracy(loop, traj, a, m, L, x_nominal)
        thr = tolerance * scale
        if err + acc <= thr:
            verdict = "reached"
        elif err - acc > thr:
            verdict = "missed"
        else:
            verdict = "inconclusive"
    x = traj.x
    x[~np.isfinite(x)] = np.nan if traj.diverged else 0.0
    return Verification(x=x, u=traj.u, final_error=err, scale=scale, accuracy=acc, tolerance=float(tolerance),
                        verdict=verdict, amplification=a, probes=m, method=traj.engine, feedback=feedback,
                        details=details)


def _accuracy(loop, traj, a, m, L, x_nominal) -> float:
    """First-order estimate of the replay's error at ``x[T]`` (module notes)."""
    T = traj.u_hi.shape[0]
    n, p = loop.n, loop.p
    if T == 0:
        return 0.0
    xa = np.abs(traj.x_hi[:T])
    xmax = np.maximum.accumulate(xa, axis=0)
    mag = xa @ np.abs(loop.A).T + np.abs(traj.u_hi) @ np.abs(loop.B).T
    n_terms = np.full(T, n + p + 4, dtype=float)
    for t in loop.terms:
        keep = T if t.memory is None else min(T, t.memory + 1)
        w = np.abs(gl_weights(t.order, keep + 1)[1:])
        wsum = np.cumsum(w, axis=0)[np.minimum(np.arange(T), keep - 1)] if keep else np.zeros((T, n))
        c = xmax * wsum
        mag += c if t.L is None else c @ np.abs(t.L).T
        n_terms += 2 * np.minimum(np.arange(1, T + 1), keep)   # lags, and the weights' own error
    if L is not None:
        Lk = np.abs(feedback_lags(L, T, n, p))
        dev = xa + np.abs(np.asarray(x_nominal, float)[:T])
        v = np.zeros((T, p))
        for j in range(Lk.shape[1]):                  # Σ_j |L[k, j]| |x[k−j] − x_nominal[k−j]|
            v[j:] += np.einsum("kpn,kn->kp", Lk[j:, j], dev[: T - j])
        mag += v @ np.abs(loop.B).T
        n_terms += n * Lk.shape[1]
    delta = 4.0 * ROUNDING_DD * n_terms * np.linalg.norm(mag, axis=1)
    gain = a[T - 1 :: -1][:T] * math.sqrt(n / m)       # a(T−1−k) for k = 0 … T−1
    with np.errstate(over="ignore", invalid="ignore"):
        acc = float(np.sum(gain * delta))
    return acc if math.isfinite(acc) else math.inf
