"""Modes of a fractional network: the zeros of ``det(diag(z(1 − z⁻¹)^α) − A)`` and their null vectors.

The z-transform of the free network ``Δ^α x[k+1] = A x[k]`` (paper Eq. (1),
full memory) is ``M(z) X(z) = z (1 − z⁻¹)^α x[0]``-type terms with the matrix
function

    M(z) = diag(d_i(z)) − A,      d_i(z) = z (1 − z⁻¹)^{α_i}   (principal power),

analytic on ``C \\ [0, 1]`` (the branch cut of ``(1 − z⁻¹)^α`` for
``0 < α_i < 1``).  Its zeros ``z_j`` (``det M(z_j) = 0``) are the network's
*modes*: the free response contains ``z_j^k`` terms, and the long-memory
model is asymptotically stable iff none has ``|z_j| >= 1`` (errata 8,
:func:`ecogsteer.core.model.stability_long_memory`).  The rest of the response
comes from the branch cut and decays algebraically.  For α = 0, ``M(z) =
zI − A`` and the zeros are the eigenvalues of ``A`` with its eigenvectors as
null vectors.

Working variable.  In ``w = log(1 − z⁻¹)`` the principal sheet ``C \\ [0, 1]`` is the strip
``|Im w| < π`` (the banks of the cut are ``Im w = ±π``; ``z → ∞`` is ``w → 0``, ``z → 1`` is
``Re w → −∞`` and ``z → 0`` is ``Re w → +∞``), and

    (1 − e^w) M(z) = N(w) = diag(e^{α w}) − (1 − e^w) A

is *entire* for every ``α >= 0``: zeros are found and continued in ``w`` without branch cuts, and the
neighbouring strips are the neighbouring sheets.

Counting (argument principle).  For ``Re w <= x_lo``, ``‖N(w) − N(−∞)‖ <= max_{α_i>0} e^{α_i x} +
e^x ‖A‖ < σ_min(N(−∞))`` with ``N(−∞) = diag(1[α_i = 0]) − A`` (= ``M(1)``); for ``Re w >= x_hi`` the
same holds for ``R(w)⁻¹ N(w)`` (rows scaled by ``e^{α_i w}`` where ``α_i > 1`` and by ``e^w``
elsewhere) and its limit.  So all zeros of the strip lie in the rectangle
``[x_lo, x_hi] × (−π, π)`` and their number, with multiplicity, is the winding number of
``det N`` around it; by conjugate symmetry ``N = Δ arg / π`` along the half path
``x_hi → x_hi + iπ → x_lo + iπ → x_lo``.  The top side is the upper bank of the cut,
``z = 1/(1 + e^x)``.  For ``0 < ᾱ <= 1`` and one order the count is ``n`` (``d(z) = λ`` has one
solution off two short segments); for ``ᾱ > 1`` an eigenvalue of ``A`` can have none or two.

Singular branch points.  When ``M(1) = diag(1[α_i = 0]) − A`` is singular (``A 1 = 0`` for models
estimated from common-average-referenced data, e.g. every pt01 window: ``σ_min(A) ≈ 10⁻¹⁷``), ``det M``
vanishes at the branch point ``z = 1`` itself, ``x_lo`` has no finite value, and the zeros next to
``z = 1`` (where ``det N`` is at the level of rounding) cannot be resolved in float64.  The rectangle
then ends at ``x_lo = ln ρ`` of :func:`ecogsteer.core.model.branch_cutoff` (``ρ ≈ 10⁻⁷`` on pt01), where
``N`` is well conditioned, and the zeros with ``|1 − z⁻¹| < ρ`` are neither counted nor listed
(``FractionalModes.branch_radius``); :func:`ecogsteer.core.model.stability_long_memory` goes round the
same neighbourhood, so the two counts of unstable zeros agree.  A singular limit at ``z = 0`` is cut
off in the same way (those zeros are inside the unit disk).

Finding them.  For a single order the zeros solve ``e^{ᾱw} = λ_j(A) (1 − e^w)`` exactly (all roots
in the strip, by Newton's method from a grid), with the eigenvectors of ``A``.  For a diagonal ``A``
(the uncoupled model) ``det N = Π_i (e^{α_i w} − a_ii (1 − e^w))``: the same scalar equation per
channel, with its own order, and the null vectors ``e_i``.  For mixed orders otherwise
they are continued from that case along a path ``α(s)`` from ``ᾱ = mean(α)`` to ``α``: a tangent
predictor from the null vectors ``x, y`` and a corrector that is Newton's method on
``1/(yᴴN⁻¹x)`` with inverse iteration on ``x, y`` (one LU of ``N`` per step; :func:`_vector_newton`),
steps accepted only when the null vectors turn little (no jump to a neighbouring zero); zeros that
cross ``|Im w| = π`` leave the principal sheet.  The reference continuation (Newton on ``det N``,
``w ← w − 1/tr(N⁻¹ N')``, a batched inverse per step) is kept and tested against it.  The result is
checked against the count and reported as ``complete`` only when they agree, each zero having
``σ_min/σ_max(M) < 10⁻¹⁰`` (from an SVD at the zero).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg

from .fractional import as_orders
from .model import (_CUTOFF_RTOL, BRANCH_RTOL, DTLFON, MemoryLoop, _is_diagonal, as_matrix, branch_cutoff,
                    refine_phase, slogdet_diagonal)
from ._threads import blas_limit

__all__ = ["FractionalModes", "fractional_modes", "mode_matrix", "count_zeros"]

#: Relative σ_min/σ_max of M(z) below which z is accepted as a zero.
ZERO_RTOL = 1e-10
#: Zeros closer than this (relative to max(1, |z|)) are the same zero.
_SAME = 1e-8
#: Zeros within this distance of the cut [0, 1] are treated as having left the principal sheet.
_CUT_DIST = 1e-7
_NEWTON_TOL = 1e-14
#: Base grid of the count along the bank (a zero at distance δ from the cut turns the phase by ~π
#: over ~δ in t; :func:`_count` adds points around the zeros it is told about).
_COUNT_POINTS = 2048
#: Zeros of the neighbouring sheets within this distance (in Im w) of the principal strip are continued too.
_NEIGHBOUR_BAND = 2.0


@dataclass(frozen=True)
class FractionalModes:
    """Zeros of ``det(diag(z(1 − z⁻¹)^α) − A)`` on the principal sheet, with null vectors.

    Attributes
    ----------
    zeros : ndarray of complex, shape (m,)
        Sorted by decreasing modulus (conjugate pairs adjacent).
    right : ndarray of complex, shape (n, m)
        Unit right null vectors, ``M(z_j) v_j = 0``.
    left : ndarray of complex, shape (n, m)
        Unit left null vectors, ``w_jᴴ M(z_j) = 0``.
    residuals : ndarray, shape (m,)
        ``σ_min / σ_max`` of ``M(z_j)/z_j`` (rows scaled by ``e^{−max(α_i, 1) w}`` where
        ``Re z_j < 1/2``, i.e. ``Re w > 0``, so that large entries do not hide a singular row).
    expected : int or None
        Number of zeros (with multiplicity) by the argument principle; None if
        the phase along the cut could not be resolved.
    complete : bool
        ``m == expected`` and every residual is below ``ZERO_RTOL``.
    method : str
        ``"eigenvalues"`` (α = 0), ``"uniform"`` (one order: exact reduction),
        ``"diagonal"`` (diagonal ``A``, mixed orders: one scalar equation per
        channel) or ``"continuation"``.
    message : str
    branch_radius : float
        ``ρ > 0`` when ``M(1)`` is singular (:func:`ecogsteer.core.model.branch_cutoff`): the zeros with
        ``|1 − z⁻¹| < ρ``, next to the branch point ``z = 1``, are not resolved in float64 and are
        neither counted nor listed (``expected`` and ``zeros`` are those with ``|1 − z⁻¹| >= ρ``,
        as in :func:`ecogsteer.core.model.stability_long_memory`); 0 otherwise.
    """

    zeros: np.ndarray
    right: np.ndarray
    left: np.ndarray
    residuals: np.ndarray
    expected: int | None
    complete: bool
    method: str
    message: str
    branch_radius: float = 0.0

    @property
    def n_unstable(self) -> int:
        """Number of zeros with ``|z| >= 1``."""
        return int(np.sum(np.abs(self.zeros) >= 1.0))


def mode_matrix(alpha, A, z) -> np.ndarray:
    """``M(z) = diag(z (1 − z⁻¹)^α) − A`` at one or several points (principal power).

    Parameters
    ----------
    alpha : array_like, shape (n,)
    A : array_like, shape (n, n)
    z : complex or array_like of complex, shape (m,)

    Returns
    -------
    ndarray of complex, shape (n, n) or (m, n, n)

    Examples
    --------
    >>> import numpy as np
    >>> M = mode_matrix([0.0, 0.0], np.diag([0.5, -0.2]), 0.5)
    >>> np.allclose(M, np.diag([0.0, 0.7]))
    True
    """
    a = as_orders(alpha)
    A = as_matrix(A, "A", (a.size, a.size))
    zz = np.atleast_1d(np.asarray(z, complex))
    M = _M(a, A, zz)
    return M[0] if np.ndim(z) == 0 else M


def count_zeros(alpha, A, n_points: int = _COUNT_POINTS) -> tuple[int | None, float]:
    """Number of zeros of ``det M(z)`` on ``C \\ [0, 1]`` by the argument principle.

    The winding of ``det N(w)`` around the rectangle of the strip outside which it has no zeros
    (module docstring): ``Δ arg / π`` along ``x_hi → x_hi + iπ → x_lo + iπ → x_lo``.

    Returns
    -------
    count : int or None
        None if ``M`` is (numerically) singular on the cut, or the phase could not be resolved: a
        zero sits there, where the count is undefined.  When ``M`` is singular at a branch point
        ``z = 1`` or ``z = 0``, the zeros next to it are cut off (module docstring) and the count is
        of the others.
    min_rel : float
        Smallest ``σ_min/σ_max`` of ``N`` seen on the bank.

    Examples
    --------
    >>> count_zeros([0.5, 0.5], [[-0.4, 0.1], [0.0, -0.6]])[0]
    2
    """
    a = as_orders(alpha)
    A = as_matrix(A, "A", (a.size, a.size))
    return _count(a, A, n_points)


def fractional_modes(model, A=None) -> FractionalModes:
    """The modes of ``N(α, A)``: zeros of ``det(diag(z(1 − z⁻¹)^α) − A)`` and null vectors.

    Parameters
    ----------
    model : DTLFON or array_like
        The network, or its orders ``alpha`` (n,) with ``A`` given next (any ``α >= 0``).
    A : array_like, shape (n, n), optional
        Coupling matrix when ``model`` is ``alpha``.

    Returns
    -------
    FractionalModes

    Raises
    ------
    ValueError
        For negative orders, a memory loop with matrix kernels, or bad shapes.

    Notes
    -----
    α = 0: the eigen-decomposition of ``A`` (left vectors by ``scipy.linalg.eig``).
    A single order ``ᾱ``: every root of ``e^{ᾱw} = λ_j(A)(1 − e^w)`` in the strip (a scalar
    equation), with the eigenvectors of ``A``; a diagonal ``A``: the same equation for every
    channel with its own order.  Mixed orders: continued from ``ᾱ = mean(α)``
    (module docstring).  Cost: one LU (``O(n³/3)``) per zero and corrector step, about 80 per zero
    on pt01, plus one ``slogdet`` per point of the count (about 3 000) and an SVD per zero; see
    docs/control.md for measured times.  When ``M(1)`` is singular the zeros within
    ``branch_radius`` of ``z = 1`` are left out (module docstring).

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[-0.5, 0.1], [0.2, -0.3]])
    >>> modes = fractional_modes([0.0, 0.0], A)
    >>> np.allclose(np.sort(modes.zeros.real), np.sort(np.linalg.eigvals(A).real))
    True
    >>> modes = fractional_modes([0.4, 0.7], A)
    >>> modes.complete, modes.expected
    (True, 2)
    >>> bool(np.all(modes.residuals < 1e-10))
    True
    """
    alpha, A = _network(model, A)
    with blas_limit(1):    # thousands of small factorisations
        return _modes(alpha, A)


def _modes(alpha, A, reference=False) -> FractionalModes:
    """The work of :func:`fractional_modes`; ``reference``: continue with :func:`_continue_reference`."""
    n = alpha.size
    if n == 0:
        e = np.zeros((0, 0), complex)
        return FractionalModes(np.zeros(0, complex), e, e, np.zeros(0), 0, True, "eigenvalues", "empty network")
    notes = []
    if np.all(alpha == 0):
        lam, VL, VR = linalg.eig(A, left=True, right=True)
        z = lam.astype(complex)
        VR = VR / np.linalg.norm(VR, axis=0)
        VL = VL / np.linalg.norm(VL, axis=0)
        sv = np.array([linalg.svdvals(zj * np.eye(n) - A) for zj in z])
        res = sv[:, -1] / np.maximum(sv[:, 0], 1e-300)
        method, expected, box = "eigenvalues", n, None
    else:
        abar = float(alpha.mean())
        box = _end_bounds(alpha, A)
        diagonal = np.ptp(alpha) > 1e-12 and _is_diagonal(A)
        lam = np.diag(A).astype(complex) if diagonal else linalg.eigvals(A).astype(complex)
        if diagonal:   # det N = Π_i (e^{α_i w} − (1 − e^w) a_ii): each channel's own scalar equation
            method, w = "diagonal", _in_box(_uniform_roots(alpha, lam, box), box)
        elif np.ptp(alpha) <= 1e-12:
            method, w = "uniform", _uniform_roots(abar, lam, box)
        else:
            w0 = _uniform_roots(abar, lam, box)
            method = "continuation"
            w, lost = _track(alpha, A, abar, w0, reference=reference)
            w = _with_conjugates(_in_box(w, box))
            if lost:
                notes.append(f"{lost} zero path(s) could not be followed")
        expected = _count(alpha, A, box=box, near=w)[0]
        if expected is not None and w.size < expected and box is not None:
            w = _dedupe(np.concatenate([w, _real_axis_zeros(alpha, A, box)]))
        if method == "continuation" and (expected is None or w.size < expected):
            # zeros of the neighbouring sheets (strips Im w ∈ ±(π, 3π)) may have entered this one
            rot = np.exp(2j * np.pi * abar)
            seeds = np.concatenate([_uniform_roots(abar, lam / rot, box) + 2j * np.pi,
                                    _uniform_roots(abar, lam * rot, box) - 2j * np.pi])
            seeds = seeds[np.abs(seeds.imag) < np.pi + _NEIGHBOUR_BAND]
            # nearest to the strip first, in growing batches, until the count is met
            seeds = seeds[np.argsort(np.abs(seeds.imag))]
            lost2, start, size = 0, 0, 16
            while start < seeds.size and (expected is None or w.size < expected):
                w2, lo2 = _track(alpha, A, abar, seeds[start : start + size], reference=reference)
                w = _with_conjugates(np.concatenate([w, _in_box(w2, box)]))
                lost2 += lo2
                start, size = start + size, 2 * size
            if lost2:
                notes.append(f"{lost2} path(s) from the neighbouring sheets could not be followed")
            expected = _count(alpha, A, box=box, near=w)[0]
        if expected is not None and w.size < expected:
            w = _with_conjugates(_in_box(_seek_missing(alpha, A, w, expected, box), box))
            expected = _count(alpha, A, box=box, near=w)[0]
        w = _in_box(w, box)
        z = _z_of_w(w)
        VR, VL, res = (_diagonal_null_vectors if diagonal else _null_vectors)(alpha, A, w)
    good = res < ZERO_RTOL
    if not np.all(good):
        notes.append(f"{int(np.sum(~good))} candidate(s) rejected (σ_min/σ_max of M above {ZERO_RTOL:g})")
        z, VR, VL, res = z[good], VR[:, good], VL[:, good], res[good]
    order = np.lexsort((-z.imag, -np.abs(z)))
    z, VR, VL, res = z[order], VR[:, order], VL[:, order], res[order]
    complete = expected is not None and z.size == expected
    if expected is None:
        notes.append("the count by the argument principle is undefined (M is singular on the branch cut, "
                     "or the phase along the contour could not be resolved)")
    elif not complete:
        notes.append(f"found {z.size} zeros where the argument principle counts {expected} "
                     "(repeated zeros, or zeros too close to the cut to resolve)")
    rho = 0.0
    if n and not np.all(alpha == 0) and box is not None and _origin_singular(alpha, A):
        notes.append(f"M is singular at the branch point z = 0: the zeros with |z| < {np.exp(-box[1]):.2g} "
                     "(stable) are not resolved and not counted")
    if n and not np.all(alpha == 0) and box is not None and branch_cutoff(alpha, A) is not None:
        rho = float(np.exp(box[0]))
        notes.append(f"M(1) is singular (a zero at the branch point z = 1): the zeros with |1 - 1/z| < {rho:.2g} "
                     "are not resolved and not counted")
    msg = (f"{z.size} zero(s) on the principal sheet"
           + (f" of {expected} counted" if expected is not None else "")
           + f"; {int(np.sum(np.abs(z) >= 1))} with |z| >= 1")
    if notes:
        msg += "; " + "; ".join(notes)
    for arr in (z, VR, VL, res):
        arr.setflags(write=False)
    return FractionalModes(zeros=z, right=VR, left=VL, residuals=res, expected=expected,
                           complete=bool(complete), method=method, message=msg, branch_radius=rho)


# --------------------------------------------------------------------------- helpers


def _network(model, A):
    if isinstance(model, DTLFON):
        if A is not None:
            raise TypeError("give either a DTLFON or (alpha, A), not both")
        return model.alpha, model.A
    if isinstance(model, MemoryLoop):
        raise ValueError("the modes are defined for a network N(alpha, A) (diagonal memory), "
                         "not for a memory loop with matrix kernels")
    if A is None:
        raise TypeError("give a DTLFON, or alpha and A")
    a = as_orders(model)
    return a, as_matrix(A, "A", (a.size, a.size))


def _d(a, z):
    # d_i(z) = z (1 − 1/z)^{a_i} (principal power); z (m,) -> (m, n)
    return z[:, None] * (1.0 - 1.0 / z[:, None]) ** a[None, :]


def _M(a, A, z):
    M = -np.broadcast_to(A, (z.size,) + A.shape).astype(complex)
    idx = np.arange(a.size)
    M[:, idx, idx] += _d(a, z)
    return M


# In w = log(1 − 1/z) the principal sheet C \ [0, 1] is the strip |Im w| < π (the banks of the cut are
# Im w = ±π, z = ∞ is w = 0) and (1 − e^w) M(z) = N(w) = diag(e^{αw}) − (1 − e^w) A is *entire*: zeros
# are continued smoothly, and the neighbouring strips are the neighbouring sheets.

def _z_of_w(w):
    return -1.0 / np.expm1(w)


def _w_of_z(z):
    return np.log(1.0 - 1.0 / z)


def _N(a, A, w, chunk=256):
    out = np.empty((w.size,) + A.shape, complex)
    idx = np.arange(a.size)
    for c in range(0, w.size, chunk):
        wc = w[c : c + chunk]
        N = out[c : c + chunk]
        np.multiply.outer(np.expm1(wc), A, out=N)
        N[:, idx, idx] += np.exp(wc[:, None] * a[None, :])
    return out


def _N_scaled(a, A, w):
    """``R(w)⁻¹ N(w)``, ``R = diag(e^{max(α_i, 1) w})``: rows bounded as ``Re w → +∞`` (:func:`_end_bounds`)."""
    expo = np.where(a > 1, a, 1.0)
    idx = np.arange(a.size)
    with np.errstate(under="ignore"):
        f = np.exp(w[:, None] * (1.0 - expo)) - np.exp(-w[:, None] * expo)    # (e^w − 1) e^{−max(α,1) w}
        out = f[:, :, None] * A[None]
        out[:, idx, idx] += np.exp(w[:, None] * (a - expo))
    return out


def _N_diagonal(a, A, w, scaled=False):
    """The diagonals (m, n) of :func:`_N` (or :func:`_N_scaled`) for a diagonal ``A``, without the matrices."""
    d = np.diag(A)[None, :]
    if not scaled:
        return np.exp(w[:, None] * a[None, :]) + np.expm1(w)[:, None] * d
    expo = np.where(a > 1, a, 1.0)
    with np.errstate(under="ignore"):
        f = np.exp(w[:, None] * (1.0 - expo)) - np.exp(-w[:, None] * expo)
        return np.exp(w[:, None] * (a - expo)) + f * d


def _newton_w(a, A, w, iters=8):
    """Vectorised Newton on det N(w), ``w ← w − 1/tr(N⁻¹ N')``; returns (w, converged mask).

    With ``E = diag(e^{aw})`` and ``N = E − (1 − e^w) A``, ``N⁻¹A = (N⁻¹E − I)/(1 − e^w)``, so
    ``tr(N⁻¹N') = Σ_i (N⁻¹)_ii e^{a_i w} (a_i + e^w/(1 − e^w)) − n e^w/(1 − e^w)``: only the
    diagonal of ``N⁻¹`` is needed.
    """
    return _newton_w_rows(np.broadcast_to(np.asarray(a, float), (w.size, A.shape[0])), A, w, iters)


def _newton_w_rows(a_rows, A, w, iters=8, tol=1e-12):
    """:func:`_newton_w` with one set of (possibly complex) orders per zero, ``a_rows`` (m, n)."""
    w = w.copy()
    n = A.shape[0]
    conv = np.zeros(w.size, bool)
    idx = np.arange(n)
    for _ in range(iters):
        act = np.flatnonzero(~conv & np.isfinite(w))
        if not act.size:
            break
        wa, aa = w[act], a_rows[act]
        with np.errstate(all="ignore"):
            E = np.exp(wa[:, None] * aa)
            N = np.expm1(wa)[:, None, None] * A[None].astype(complex)
            N[:, idx, idx] += E
            c = np.exp(wa) / (-np.expm1(wa))
            dg, exact = _inverse_diagonal(N)
            step = 1.0 / (np.sum(dg * E * (aa + c[:, None]), axis=1) - n * c)
        step[exact] = 0.0            # N exactly singular in float64: already on a zero
        ok = np.isfinite(step)
        step = np.where(ok, step, 0.0)
        w[act] = wa - step
        conv[act] = ok & (np.abs(step) <= tol * np.maximum(1.0, np.abs(wa)))
    return w, conv


def _inverse_diagonal(N):
    """``diag(N⁻¹)`` per matrix, and a mask of the matrices that are exactly singular in float64."""
    exact = np.zeros(N.shape[0], bool)
    try:
        return np.diagonal(np.linalg.inv(N), axis1=1, axis2=2), exact
    except np.linalg.LinAlgError:
        pass
    dg = np.zeros(N.shape[:2], complex)
    for i in range(N.shape[0]):
        try:
            dg[i] = np.diagonal(np.linalg.inv(N[i]))
        except np.linalg.LinAlgError:
            exact[i] = True
    return dg, exact


def _in_box(w, box):
    """The zeros of the counted rectangle ``x_lo < Re w < x_hi`` (all of them when there is no box)."""
    w = w[np.isfinite(w)]
    return w if box is None else w[(w.real > box[0]) & (w.real < box[1])]


def _principal(w):
    return np.isfinite(w) & (np.abs(w.imag) < np.pi - _CUT_DIST)


def _uniform_roots(abar, lam, box):
    """Every ``w`` in the principal strip with ``e^{ᾱw} = λ (1 − e^w)``, for all λ (flat array).

    Newton's method on the entire ``h(w) = e^{ᾱw} + λ expm1(w)`` from a grid over the rectangle
    of :func:`_end_bounds` (clipped to ``|Re w| <= 40``) and from the large-``z`` guess
    ``z ≈ λ + ᾱ``; distinct converged roots are kept.  ``abar`` is one order, or one per λ
    (the channels of a diagonal ``A``, :func:`_modes`).
    """
    lo, hi = (-40.0, 40.0) if box is None else (max(box[0], -40.0), min(box[1], 40.0))
    re = np.linspace(lo, hi, 61)
    im = np.linspace(-0.97, 0.97, 13) * np.pi
    grid = (re[:, None] + 1j * im[None, :]).ravel()
    lam = np.atleast_1d(np.asarray(lam, complex))
    a = np.broadcast_to(np.asarray(abar, float), lam.shape)
    z0 = lam + a + 1e-9j
    w = np.concatenate([np.log(1.0 - 1.0 / z0)[:, None], np.broadcast_to(grid, (lam.size, grid.size))], axis=1)
    L = np.broadcast_to(lam[:, None], w.shape)
    W, LL, AA = w.ravel().copy(), L.ravel(), np.broadcast_to(a[:, None], w.shape).ravel()
    act = np.arange(W.size)
    with np.errstate(all="ignore"):
        for it in range(80):
            wa, la, aa = W[act], LL[act], AA[act]
            E = np.exp(aa * wa)
            step = (E + la * np.expm1(wa)) / (aa * E + la * np.exp(wa))
            fin = np.isfinite(step)
            W[act] = wa - np.where(fin, step, 0.0)
            if it % 8 == 7:        # drop the converged and the escaped seeds
                act = act[fin & (np.abs(step) > 1e-16 * np.maximum(1.0, np.abs(wa)))]
                if not act.size:
                    break
        w = W.reshape(w.shape)
        E = np.exp(a[:, None] * w)
        res = np.abs(E + L * np.expm1(w)) / np.maximum(np.abs(E) + np.abs(L) * (np.abs(np.exp(w)) + 1), 1e-300)
    good = _principal(w) & (res < 1e-12)
    out = []
    for j in range(lam.size):
        out.extend(_dedupe(w[j][good[j]]))
    return np.array(out, complex)


def _separation(w):
    if w.size < 2:
        return np.full(w.size, np.inf)
    D = np.abs(w[:, None] - w[None, :])
    np.fill_diagonal(D, np.inf)
    return D.min(axis=1)


#: Imaginary detour of the continuation path (relative to the spread of the orders); seeded, so runs repeat.
_DETOUR = 0.5
_DETOUR_SEED = 20240613


def _detour_path(alpha, abar):
    """``(α(s), α'(s))`` of the continuation path, as functions of ``s`` (m,) -> (m, n)."""
    r = np.random.default_rng(_DETOUR_SEED).uniform(-1.0, 1.0, alpha.size)
    kappa = _DETOUR * max(float(np.ptp(alpha)), 0.05)

    def orders(s):
        s = s[:, None]
        return abar + s * (alpha - abar) + 1j * kappa * s * (1 - s) * r

    def d_orders(s):
        s = s[:, None]
        return (alpha - abar) + 1j * kappa * (1 - 2 * s) * r

    return orders, d_orders


def _vector_newton(a_rows, A, w, X, Y, iters, tol):
    """Newton on ``f(w) = 1/(yᴴ N(w)⁻¹ x)`` with inverse iteration on ``x, y``: one LU per step.

    ``f`` has the zeros of ``det N`` (simple ones, for ``yᴴv ≠ 0 ≠ uᴴx`` with ``v, u`` the null
    vectors); with ``a = N⁻¹x``, ``b = N⁻ᴴy`` and ``g = yᴴa``, ``g' = −bᴴN'a`` the step is
    ``w ← w − g/(bᴴN'a)``, and ``x ← a/‖a‖``, ``y ← b/‖b‖`` converge to the right and left null
    vectors, so that the iteration keeps to the zero whose vectors it carries (one LU of ``N``
    serves both solves, ``O(n³/3)`` per step against ``O(n³)`` for ``diag(N⁻¹)``).

    Returns ``(w, X, Y, converged, iterations)``.
    """
    m, n = a_rows.shape
    w, X, Y = w.copy(), X.copy(), Y.copy()
    conv = np.zeros(m, bool)
    nit = np.zeros(m, int)
    idx = np.arange(n)
    Ac = A.astype(complex)
    getrf, getrs = linalg.get_lapack_funcs(("getrf", "getrs"), (Ac,))
    with np.errstate(all="ignore"):
        for i in range(m):
            wi, ai, x, y = w[i], a_rows[i], X[i], Y[i]
            last = np.inf
            for it in range(iters):
                e = np.exp(ai * wi)
                N = np.expm1(wi) * Ac
                N[idx, idx] += e
                lu, piv, _ = getrf(N, overwrite_a=True)
                av, _ = getrs(lu, piv, x)
                bv, _ = getrs(lu, piv, y, trans=2)
                den = np.vdot(bv, ai * e * av + np.exp(wi) * (Ac @ av))
                step = np.vdot(y, av) / den
                na, nb = np.linalg.norm(av), np.linalg.norm(bv)
                if not (np.isfinite(step) and np.isfinite(na) and np.isfinite(nb) and na > 0 and nb > 0):
                    break          # N exactly singular in float64 (w is a zero) or overflow
                x, y = av / na, bv / nb
                wi = wi - step
                nit[i] = it + 1
                last = abs(step)
                if last <= tol * max(1.0, abs(wi)):
                    conv[i] = True
                    break
            if not conv[i] and nit[i] < iters and np.isfinite(wi):
                # stopped on an exactly singular N after a small step: already on the zero
                conv[i] = last <= 1e-6 * max(1.0, abs(wi))
            w[i], X[i], Y[i] = wi, x, y
    return w, X, Y, conv, nit


#: Smallest |xᴴx'| (and |yᴴy'|) of the unit null vectors over an accepted continuation step.
_MIN_OVERLAP = 0.9


def _continue(alpha, A, abar, w0, h_max=0.25, h_min=1.0 / 16384):
    """Continue zeros ``w`` of the uniform-order problem to the orders α (predictor–corrector).

    The path is that of :func:`_continue_reference`.  Predictor: the tangent
    ``dw/ds = −yᴴ(∂_s N)x / yᴴ(∂_w N)x`` from the null vectors ``x, y`` the corrector carries;
    corrector: :func:`_vector_newton` (at most 4 steps to ``10⁻⁹``, polished to ``10⁻¹³`` at
    ``s = 1``).  A step is taken when the corrector converges and lands within a quarter of the
    distance to the nearest other zero from the prediction; otherwise it is halved.
    """
    orders, d_orders = _detour_path(alpha, abar)
    m, n = w0.size, alpha.size
    rng = np.random.default_rng(_DETOUR_SEED + 1)
    X = rng.normal(size=(m, n)) + 1j * rng.normal(size=(m, n))
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    Y = X.copy()
    s = np.zeros(m)
    w, X, Y, conv0, _ = _vector_newton(orders(s), A, w0, X, Y, iters=4, tol=1e-12)
    alive = conv0 & np.isfinite(w)
    h = np.full(m, h_max / 2)
    Ac = A.astype(complex)
    for _ in range(100_000):
        act = np.flatnonzero(alive & (s < 1.0))
        if not act.size:
            break
        hh = np.minimum(h[act], 1.0 - s[act])
        ar, dar = orders(s[act]), d_orders(s[act])
        wa = w[act]
        with np.errstate(all="ignore"):
            E = np.exp(wa[:, None] * ar)
            xs, ys = X[act], Y[act]
            num = np.sum(np.conj(ys) * (dar * wa[:, None] * E) * xs, axis=1)
            Nw_x = ar * E * xs + np.exp(wa)[:, None] * (xs @ Ac.T)
            slope = -num / np.sum(np.conj(ys) * Nw_x, axis=1)
        slope = np.where(np.isfinite(slope), slope, 0.0)
        pred = wa + slope * hh
        wn, Xn, Yn, conv, nit = _vector_newton(orders(s[act] + hh), A, pred, xs, ys, iters=4, tol=1e-9)
        sep = _separation(w[alive])
        sep_act = sep[np.searchsorted(np.flatnonzero(alive), act)]
        # the null vectors turn little over an accepted step (a jump to another zero turns them)
        turn = np.minimum(np.abs(np.sum(np.conj(xs) * Xn, axis=1)), np.abs(np.sum(np.conj(ys) * Yn, axis=1)))
        fine = conv & (np.abs(wn - pred) < 0.25 * sep_act) & (turn > _MIN_OVERLAP)
        ok, bad = act[fine], act[~fine]
        w[ok], X[ok], Y[ok], s[ok] = wn[fine], Xn[fine], Yn[fine], s[ok] + hh[fine]
        h[ok] = np.minimum(np.where(nit[fine] <= 2, 2.0, 1.25) * hh[fine], h_max)
        h[bad] = hh[~fine] / 2
        alive[bad[h[bad] < h_min]] = False
    done = np.flatnonzero(alive)
    if done.size:
        w[done], _, _, conv, _ = _vector_newton(orders(np.ones(done.size)), A, w[done], X[done], Y[done],
                                                iters=6, tol=1e-13)
    return w, alive, int(np.sum(~alive))


def _continue_reference(alpha, A, abar, w0, h_max=0.1, h_min=1.0 / 16384):
    """Continue zeros ``w`` of the uniform-order problem to the orders α (reference: Newton on det N).

    The path ``α(s) = ᾱ + s(α − ᾱ) + i κ s(1 − s) r`` (``r`` a fixed random vector) leaves the real
    axis in between, so that real zeros do not collide pairwise along it (N(w) stays entire for
    complex orders), and is real at both ends.
    """
    orders, _ = _detour_path(alpha, abar)
    # every zero follows its own path with its own step (a vectorised Newton per round)
    m = w0.size
    w = w0.copy()
    s = np.zeros(m)
    h = np.full(m, h_max)
    w_prev = w.copy()
    h_prev = np.zeros(m)
    alive = np.ones(m, bool)
    lost = 0
    for _ in range(100_000):
        act = np.flatnonzero(alive & (s < 1.0))
        if not act.size:
            break
        hh = np.minimum(h[act], 1.0 - s[act])
        slope = np.where(h_prev[act] > 0, (w[act] - w_prev[act]) / np.where(h_prev[act] > 0, h_prev[act], 1), 0)
        pred = w[act] + slope * hh
        # a corrector that converges fast and stays close to the prediction keeps to its own path
        wn, conv = _newton_w_rows(orders(s[act] + hh), A, pred, iters=6, tol=1e-9)
        sep = _separation(w[alive])
        sep_act = sep[np.searchsorted(np.flatnonzero(alive), act)]
        fine = conv & (np.abs(wn - pred) < 0.25 * sep_act)
        ok, bad = act[fine], act[~fine]
        w_prev[ok], h_prev[ok] = w[ok], hh[fine]
        w[ok], s[ok] = wn[fine], s[ok] + hh[fine]
        h[ok] = np.minimum(1.5 * hh[fine], h_max)
        h[bad] = hh[~fine] / 2
        gone = bad[h[bad] < h_min]
        alive[gone] = False
        lost += gone.size
    return w, alive, lost


def _track(alpha, A, abar, seeds, retries=3, reference=False):
    """Continue every seed; paths that end on the same zero (a jump) are re-run with smaller steps.

    ``reference``: :func:`_continue_reference` (Newton on ``det N``, a batched inverse per step)
    instead of :func:`_continue`.
    """
    _continue = _continue_reference if reference else globals()["_continue"]
    h_max = 0.1 if reference else 0.25
    w, alive, lost = _continue(alpha, A, abar, seeds, h_max=h_max)
    for _ in range(retries):
        w[alive], _ = _newton_w(alpha, A, w[alive], iters=6)
        dup = _duplicates(w, alive)
        if not dup.size:
            break
        h_max /= 4
        w2, alive2, _ = _continue(alpha, A, abar, seeds[dup], h_max=h_max)
        w[dup], alive[dup] = w2, alive2
    w = w[alive]
    lost = int(np.sum(~alive))
    return _dedupe(w[_principal(w)]), lost


def _duplicates(w, alive):
    """Indices of the alive paths whose end point another alive path shares."""
    idx = np.flatnonzero(alive)
    if idx.size < 2:
        return np.zeros(0, int)
    v = w[idx]
    D = np.abs(v[:, None] - v[None, :])
    np.fill_diagonal(D, np.inf)
    same = D <= _SAME * np.maximum(1.0, np.abs(v))[:, None]
    return idx[same.any(axis=1)]


def _with_conjugates(w):
    """``w`` with the conjugate of each zero (``α`` and ``A`` are real: the zeros come in conjugate pairs).

    A continuation path can be lost for one zero of a pair and not for the other; the
    conjugate of a zero found is a zero (checked by its residual like every other).
    """
    return _dedupe(np.concatenate([w, np.conj(w)]))


def _dedupe(w):
    out = []
    for v in w:
        if all(abs(v - u) > _SAME * max(1.0, abs(v)) for u in out):
            out.append(v)
    return np.array(out, complex)


def _real_axis_zeros(a, A, box, n_grid=4001):
    """Real zeros ``w`` (real ``z`` outside [0, 1]) from sign changes of the real ``det N(x)`` on the box.

    Catches simple real zeros that no continuation path reaches, e.g. a mode ``z ≈ −e^{−x}``
    next to ``z = 0`` that orders above one create.
    """
    x = np.linspace(box[0], box[1], n_grid)
    diagonal = _is_diagonal(A)

    def sign(xs, scaled):        # of the real det N (or det R⁻¹N) at real xs
        if diagonal:
            return np.sign(slogdet_diagonal(_N_diagonal(a, A, xs, scaled).real)[0])
        return np.sign(np.linalg.slogdet((_N_scaled if scaled else _N)(a, A, xs).real)[0])

    # det N(x) = det R(x) det(R⁻¹N(x)) with det R > 0 on the real axis: the sign of either
    xc, big = x.astype(complex), x > 0
    sg = np.empty(x.size)
    sg[big] = sign(xc[big], True)
    sg[~big] = sign(xc[~big], False)
    out = []
    for i in np.flatnonzero(sg[1:] * sg[:-1] < 0):
        lo, hi, slo = x[i], x[i + 1], sg[i]
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            sm = sign(np.array([mid + 0j]), mid > 0)[0]
            if sm == slo:
                lo = mid
            else:
                hi = mid
        out.append(0.5 * (lo + hi))
    w = np.array(out, complex)
    if w.size:
        w, _ = _newton_w(a, A, w, iters=4)
    return w[_principal(w)]


def _seek_missing(alpha, A, w, expected, box=None):
    """Newton from extra seeds: the one-step approximation and points next to both banks.

    :func:`_vector_newton` from fixed random vectors (one LU per step), polished by Newton on
    ``det N``; only zeros of the counted rectangle are kept.
    """
    n = alpha.size
    seeds = [_w_of_z(linalg.eigvals(A + np.diag(alpha)).astype(complex) + 1e-9j)]
    re = np.linspace(-10.0, 10.0, 41)
    for f in (0.97, 0.9, 0.7, 0.4, 0.0):
        seeds.append(re + 1j * np.pi * f)
    rng = np.random.default_rng(_DETOUR_SEED + 2)
    for sd in seeds:
        sd = np.concatenate([sd, np.conj(sd)])
        X = rng.normal(size=(sd.size, n)) + 1j * rng.normal(size=(sd.size, n))
        X /= np.linalg.norm(X, axis=1, keepdims=True)
        wn, _, _, conv, _ = _vector_newton(np.broadcast_to(alpha, (sd.size, n)), A, sd, X, X.copy(),
                                           iters=40, tol=1e-12)
        wn = wn[conv & _principal(wn)]
        if wn.size:
            wn, conv = _newton_w(alpha, A, wn, iters=4)
            wn = _in_box(wn[conv & _principal(wn)], box)
        w = _dedupe(np.concatenate([w, wn]))
        if w.size >= expected:
            break
    return w


def _null_vectors(alpha, A, w):
    n = alpha.size
    if w.size == 0:
        return np.zeros((n, 0), complex), np.zeros((n, 0), complex), np.zeros(0)
    # N(w) = M(z)/z: the same null spaces.  Where Re w > 0 (|z| < 1 and e^{αw} large) the rows are
    # scaled, R⁻¹N (_N_scaled): the same right null vector, and the left one is R⁻ᴴ times its own.
    big = w.real > 0
    N = np.empty((w.size, n, n), complex)
    if np.any(~big):
        N[~big] = _N(alpha, A, w[~big])
    if np.any(big):
        N[big] = _N_scaled(alpha, A, w[big])
    U, S, Vh = np.linalg.svd(N)
    VR = np.conj(Vh[:, -1, :]).T          # M v = 0
    VL = U[:, :, -1].T                      # yᴴ M = 0
    if np.any(big):
        expo = np.where(alpha > 1, alpha, 1.0)
        f = np.exp(-(expo - expo.min())[:, None] * np.conj(w[big])[None, :])
        VL[:, big] = VL[:, big] * f
        VL[:, big] /= np.linalg.norm(VL[:, big], axis=0)
    res = S[:, -1] / np.maximum(S[:, 0], 1e-300)
    return VR, VL, res


def _diagonal_null_vectors(alpha, A, w):
    """:func:`_null_vectors` for a diagonal ``A``: ``N(w)`` is diagonal, its singular values are
    ``|N_kk(w)|`` (rows scaled where ``Re w > 0``, as there) and its null vectors are ``e_k``."""
    n = alpha.size
    if w.size == 0:
        return np.zeros((n, 0), complex), np.zeros((n, 0), complex), np.zeros(0)
    big = w.real > 0
    S = np.empty((w.size, n))
    if np.any(~big):
        S[~big] = np.abs(_N_diagonal(alpha, A, w[~big]))
    if np.any(big):
        S[big] = np.abs(_N_diagonal(alpha, A, w[big], scaled=True))
    k = np.argmin(S, axis=1)
    cols = np.arange(w.size)
    res = S[cols, k] / np.maximum(S.max(axis=1), 1e-300)
    V = np.zeros((n, w.size), complex)
    V[k, cols] = 1.0
    return V, V.copy(), res


def _end_bounds(a, A):
    """``(x_lo, x_hi)``: no zero of ``det N`` in the strip has ``Re w`` outside (None: a limit is singular).

    ``x → −∞`` (``z → 1``): ``N → N_lo = diag(1[α = 0]) − A`` and ``‖N − N_lo‖ <= max_{α_i>0} e^{α_i x}
    + e^x ‖A‖``.  ``x → +∞`` (``z → 0``): with ``R = diag(e^{α_i w} if α_i > 1 else e^w)``,
    ``R⁻¹N → K`` (rows ``e_iᵀ`` where ``α_i > 1``, ``A_i + 1[α_i = 1] e_iᵀ`` elsewhere), the rows of
    ``R⁻¹N − K`` bounded by ``(1 + e^x) e^{−α_i x} ‖A_i‖`` and ``1[α_i<1] e^{(α_i−1)x} + e^{−x} ‖A_i‖``.
    Each end is taken where the bound is below half the smallest singular value of the limit.
    """
    n = a.size
    nA = max(float(np.linalg.norm(A, 2)), 1e-300)
    s_lo = float(linalg.svdvals(np.diag((a == 0).astype(float)) - A)[-1])
    K = A + np.diag((a == 1).astype(float))
    P = a > 1
    K[P] = np.eye(n)[P]
    sK = linalg.svdvals(K)
    s_hi = float(sK[-1])
    hi_cut = _origin_cutoff(a, A) if s_hi < BRANCH_RTOL * sK[0] else None
    if hi_cut is None and s_hi <= 1e-12 * max(1.0, nA):
        return None
    cut = branch_cutoff(a, A)
    if cut is not None:          # M(1) singular: the zeros with |1 − 1/z| < e^cut are left out
        x_lo = cut
    elif s_lo <= 1e-12 * max(1.0, nA):
        return None
    else:
        apos = a[a > 0]
        x_lo = min(np.log(s_lo / (4 * nA)), np.log(s_lo / 4) / apos.min() if apos.size else 0.0, -1.0)
    rows = np.linalg.norm(A, axis=1)

    def bound(x):
        with np.errstate(over="ignore"):
            r = np.where(P, (np.exp(-a * x) + np.exp((1 - a) * x)) * rows,     # (1 + e^x) e^{−αx}, no inf·0
                         np.where(a < 1, np.exp((a - 1) * x), 0.0) + np.exp(-x) * rows)
        return float(np.sqrt(np.sum(r * r)))

    if hi_cut is not None:       # the limit at z = 0 is singular: the zeros with |z| ≲ e^−hi_cut are left out
        return float(x_lo), float(max(hi_cut, x_lo + 1.0))
    x_hi = 1.0
    while bound(x_hi) > s_hi / 2:
        x_hi *= 1.5
        if x_hi > 1e5:
            return None
    return float(x_lo), float(x_hi)


def _origin_singular(a, A):
    K = A + np.diag((a == 1).astype(float))
    K[a > 1] = np.eye(a.size)[a > 1]
    sK = linalg.svdvals(K)
    return bool(sK[-1] < BRANCH_RTOL * sK[0])


def _origin_cutoff(a, A):
    """``x_hi`` cutting off a *singular* branch point ``z = 0`` (``K`` of :func:`_end_bounds` singular).

    As for ``z = 1`` (:func:`ecogsteer.core.model.branch_cutoff`): ``R⁻¹N − K = O(e^{−γ x})`` with
    ``γ = min(|α_i − 1| (α_i ≠ 1), 1)``; ``x_hi`` starts where ``e^{−γ x} = 10⁻⁶`` (at most 300) and
    moves left by 1 until ``σ_min/σ_max(R⁻¹N) >= 10⁻⁸`` on the right side.  The zeros with
    ``Re w > x_hi`` (``|z| ≈ e^{−Re w}``, next to ``z = 0``, inside the unit disk) are not resolved.
    """
    d = np.abs(a - 1.0)
    gamma = float(min(np.min(d[d > 0]) if np.any(d > 0) else 1.0, 1.0))
    x = min(np.log(1e6) / gamma, 300.0)
    y = np.linspace(-np.pi, np.pi, 33)
    for _ in range(60):
        sv = np.linalg.svd(_N_scaled(a, A, x + 1j * y), compute_uv=False)
        if np.min(sv[:, -1] / sv[:, 0]) >= _CUTOFF_RTOL or x <= 1.0:
            break
        x -= 1.0
    return float(x)


def _count(a, A, n_points=_COUNT_POINTS, max_points=200_000, box=None, near=None):
    """Zeros of ``det N`` in the principal strip: ``Δ arg det N / π`` along the half rectangle.

    Returns ``(count or None, min_rel)`` with ``min_rel`` the smallest ``σ_min/σ_max`` of ``N`` seen
    where ``|det N|`` is smallest on the bank (None: a zero on the cut, or no rectangle).
    """
    if box is None:
        box = _end_bounds(a, A)
        if box is None:
            return None, 0.0
    x_lo, x_hi = box

    expo_sum = float(np.sum(np.where(a > 1, a, 1.0)))
    diagonal = _is_diagonal(A)

    def slogdet(w, scaled):      # of N (or R⁻¹N) at w; for a diagonal A, the product of its entries
        if diagonal:
            return slogdet_diagonal(_N_diagonal(a, A, w, scaled))
        return np.linalg.slogdet(_N_scaled(a, A, w) if scaled else _N(a, A, w))

    def sign_of(w, scaled=False):
        if scaled:                       # the right side: det(R⁻¹N) only (its det R is added in closed form)
            return slogdet(w, True)
        # elsewhere det N itself; where Re w > 0, as det R · det(R⁻¹N) (e^{αw} overflows for large Re w)
        sg, la = np.empty(w.size, complex), np.empty(w.size)
        big = w.real > 0
        if np.any(~big):
            sg[~big], la[~big] = slogdet(w[~big], False)
        if np.any(big):
            sgb, lab = slogdet(w[big], True)
            sg[big] = sgb * np.exp(1j * expo_sum * w[big].imag)
            la[big] = lab + expo_sum * w[big].real
        return sg, la

    # the three sides as functions of a parameter in [0, 1]
    def right(u):
        return x_hi + 1j * np.pi * u

    def left(u):
        return x_lo + 1j * np.pi * (1 - u)

    def top(u):      # x from x_hi down to x_lo: the upper bank of the cut
        return _top_x(u, x_lo, x_hi) + 1j * np.pi

    # on the right side det N = det R · det(R⁻¹N) (R of _N_scaled): the phase of det R is
    # Σ_i max(α_i, 1) Im w, known in closed form, and only R⁻¹N (close to its limit) is sampled
    total, min_rel = float(np.sum(np.maximum(a, 1.0))) * np.pi, 1.0
    for side, m in ((right, 64), (top, n_points), (left, 256)):
        scaled = side is right
        u = (1 - np.cos(np.pi * np.linspace(0, 1, m + 1))) / 2
        if side is top and near is not None and len(near):
            wn = np.asarray(near, complex)
            wn = wn[np.abs(wn.imag) > np.pi - 0.5]
            dist = np.maximum(np.pi - np.abs(wn.imag), 1e-12)
            xs = (wn.real[:, None] + dist[:, None] * np.linspace(-10, 10, 41)[None, :]).ravel()
            xs = xs[(xs > x_lo) & (xs < x_hi)]
            u = np.unique(np.concatenate([u, _top_u(xs, x_lo, x_hi)]))
        sg, la = sign_of(side(u), scaled)
        u, sg, la, ok = refine_phase(u, sg, la, lambda v, side=side, scaled=scaled: sign_of(side(v), scaled),
                                     max_step=0.3, rounds=60, max_points=max_points)
        if not ok or not np.all(np.isfinite(sg)):
            return None, 0.0
        if side is top:
            # a zero on the bank makes N singular there; |det| is not scale-free, so the points of
            # smallest |det| are checked by σ_min/σ_max of N itself
            sv = np.linalg.svd(_N(a, A, side(u[np.argsort(la)[:16]])), compute_uv=False)
            min_rel = float(np.min(sv[:, -1] / np.maximum(sv[:, 0], 1e-300)))
        total += float(np.sum(np.angle(sg[1:] * np.conj(sg[:-1]))))
    if min_rel < 1e-12:
        return None, min_rel
    return int(round(total / np.pi)), min_rel


#: The top side is sampled uniformly in x on |x| <= _TOP_CORE and geometrically beyond (the phase
#: settles exponentially towards the limits there).
_TOP_CORE = 40.0


def _top_x(u, x_lo, x_hi):
    """x on the top side, u ∈ [0, 1] from x_hi to x_lo: piecewise, linear in the core, log beyond."""
    lo, hi = max(x_lo, -_TOP_CORE), min(x_hi, _TOP_CORE)
    knots_u = np.array([0.0, 0.1, 0.9, 1.0])
    knots_x = np.array([x_hi, hi, lo, x_lo])
    return np.interp(u, knots_u, knots_x)


def _top_u(x, x_lo, x_hi):
    lo, hi = max(x_lo, -_TOP_CORE), min(x_hi, _TOP_CORE)
    return np.interp(-x, -np.array([x_hi, hi, lo, x_lo]), np.array([0.0, 0.1, 0.9, 1.0]))
