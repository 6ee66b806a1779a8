"""Discrete-time linear fractional-order networks (DTLFON) and their simulation.

The network ``N(α, A, B)`` of the paper, Eq. (1)–(2), written out as in the
errata's notation:

    x[k+1] = A x[k] + B u[k] − Σ_{j=0}^{k} D^α_{j+1} x[k−j],   D^α_j = diag(ψ(α_i, j)).

Every loop that ecogsteer simulates or steers — the original network, the
target network, and the *achieved loop* of errata item 5 — is a
:class:`MemoryLoop`: a linear recursion whose memory kernel is a short sum of
``L_r · diag(ψ(β_r, j+1))`` terms.  The diagonal case is ``L_r = I``; the
achieved loop with a rank-deficient ``B`` has two terms with the projections
``I − P_B`` and ``P_B``, so its kernels ``M_j`` are full matrices.

One engine, :func:`propagate`, runs all of them: simulation under an input,
free responses ``G_k x0`` and the blocks ``G_k B`` of the reachability matrix
(state of shape ``(n, m)``).  The engine itself, with its cost model, is
:mod:`ecogsteer.core._engine`: the fast path is an online (divide-and-conquer)
convolution of the memory term whose block products are done by FFT or as
Toeplitz matrix products (BLAS), whichever is cheaper for the block shape;
with full memory, the lags beyond one block of 32 steps are carried by a
recursion of about 30–50 states per entry (a shift-invariant basis of the GL
kernels, :class:`~ecogsteer.core._engine._FarField`), so a long horizon costs ``O(T)``.
``method="direct"`` is the plain ``O(T²)`` loop kept as the reference.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import linalg

from ._engine import _memory_weights, run_loop
from ._threads import blas_limit, one_blas_thread
from .fractional import as_orders, gl_weights
from .._validate import as_memory as _as_memory, as_sfreq
from .._validate import frozen as _frozen
from ..errors import DivergenceError, ModelError

__all__ = [
    "DTLFON",
    "DivergenceError",
    "MemoryTerm",
    "MemoryLoop",
    "propagate",
    "simulate",
    "forecast",
    "StabilityReport",
    "stability_reed",
    "stability_long_memory",
    "as_matrix",
    "as_memory",
    "as_network",
    "as_loop",
    "as_target",
    "stability",
]





def as_matrix(value, name: str, shape: tuple | None = None) -> np.ndarray:
    """Validate a finite 2-D float array (optionally of a given shape)."""
    try:
        M = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{name} is not a numeric matrix: {exc}") from None
    if M.ndim != 2:
        raise ModelError(f"{name} must be a 2-D matrix, got shape {M.shape}")
    if shape is not None:
        for got, want, what in zip(M.shape, shape, ("rows", "columns")):
            if want is not None and got != want:
                raise ModelError(f"{name} must have {want} {what}, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ModelError(f"{name} contains non-finite values")
    return M


def as_memory(memory) -> int | None:
    """Validate ``memory``: ``None``/``"full"`` for full memory, else an integer J >= 0 (:func:`ecogsteer._validate.as_memory`)."""
    return _as_memory(memory)


@dataclass(frozen=True)
class DTLFON:
    """A discrete-time linear fractional-order network ``N(α, A, B)``.

    ``Δ^α x[k+1] = A x[k] + B u[k]`` (paper Eq. (1)), with per-channel orders
    ``α_i >= 0``.

    Parameters
    ----------
    alpha : array_like, shape (n,)
        Fractional orders.
    A : array_like, shape (n, n)
        Coupling matrix.
    B : array_like, shape (n, p), optional
        Input matrix; the identity if omitted.

    Examples
    --------
    >>> net = DTLFON([0.5, 0.2], [[-0.3, 0.1], [0.0, -0.2]])
    >>> net
    DTLFON(n=2, p=2, alpha=0.2 … 0.5, rho(A)=0.3, B=I)
    >>> net.B.tolist()
    [[1.0, 0.0], [0.0, 1.0]]
    """

    alpha: np.ndarray
    A: np.ndarray
    B: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self):
        alpha = as_orders(self.alpha, "alpha")
        n = alpha.size
        A = as_matrix(self.A, "A", (n, n))
        B = np.eye(n) if self.B is None else as_matrix(self.B, "B", (n, None))
        object.__setattr__(self, "alpha", _frozen(alpha))
        object.__setattr__(self, "A", _frozen(A))
        object.__setattr__(self, "B", _frozen(B))

    @property
    def n(self) -> int:
        return self.alpha.size

    @property
    def p(self) -> int:
        return self.B.shape[1]

    def loop(self) -> "MemoryLoop":
        """This network as a :class:`MemoryLoop` (diagonal memory ``D^α``)."""
        return MemoryLoop(self.A, self.B, (MemoryTerm(None, self.alpha),))

    def __repr__(self) -> str:
        a = self.alpha
        rng = f"{a.min():.3g} … {a.max():.3g}" if a.size else "-"
        b = "I" if self.B.shape == (self.n, self.n) and np.array_equal(self.B, np.eye(self.n)) else f"{self.B.shape}"
        rho = float(np.max(np.abs(np.linalg.eigvals(self.A)))) if self.n else 0.0
        return f"DTLFON(n={self.n}, p={self.p}, alpha={rng}, rho(A)={rho:.3g}, B={b})"


@dataclass(frozen=True)
class MemoryTerm:
    """One term ``L · diag(ψ(order_i, j+1))`` of a memory kernel (``L = None`` means I).

    ``memory`` truncates this term to lags ``j = 0 … memory`` (``None``: full),
    so that a loop can combine a full-memory plant with a controller that keeps
    only ``J`` past samples.
    """

    L: np.ndarray | None
    order: np.ndarray
    memory: int | None = None

    def __post_init__(self):
        order = as_orders(self.order, "order")
        object.__setattr__(self, "order", _frozen(order))
        object.__setattr__(self, "memory", as_memory(self.memory))
        if self.L is not None:
            object.__setattr__(self, "L", _frozen(as_matrix(self.L, "L", (order.size, order.size))))


@dataclass(frozen=True)
class MemoryLoop:
    """Linear recursion with fractional memory (the paper's Prop. 2 form).

    ``x[k+1] = A x[k] + B v[k] − Σ_{j=0}^{min(k, J)} M_j x[k−j]`` with
    ``M_j = Σ_r L_r diag(ψ(β_r, j+1))``.  In the paper's notation the
    transition matrices are ``Ã_0 = A − M_0`` and ``Ã_j = −M_j`` (Theorem 4).

    Examples
    --------
    >>> loop = DTLFON([0.5], [[0.1]]).loop()
    >>> loop.transition(3)[:, 0, 0].round(4).tolist()   # Ã_0 = A − ψ(α,1) = 0.1 + 0.5, Ã_j = −ψ(α, j+1)
    [0.6, 0.125, 0.0625]
    """

    A: np.ndarray
    B: np.ndarray
    terms: tuple = field(default_factory=tuple)

    def __post_init__(self):
        A = as_matrix(self.A, "A")
        n = A.shape[0]
        A = as_matrix(A, "A", (n, n))
        B = as_matrix(self.B, "B", (n, None))
        terms = tuple(self.terms)
        for t in terms:
            if not isinstance(t, MemoryTerm) or t.order.size != n:
                raise ValueError(f"memory terms must be MemoryTerm objects of size {n}")
        object.__setattr__(self, "A", _frozen(A))
        object.__setattr__(self, "B", _frozen(B))
        object.__setattr__(self, "terms", terms)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def p(self) -> int:
        return self.B.shape[1]

    def kernels(self, n_terms: int) -> np.ndarray:
        """Memory kernels ``M_j`` for ``j = 0 … n_terms-1``, shape (n_terms, n, n)."""
        M = np.zeros((n_terms, self.n, self.n))
        for t, w in zip(self.terms, _memory_weights(self, n_terms)):
            if t.L is None:
                idx = np.arange(self.n)
                M[:, idx, idx] += w
            else:
                M += t.L[None, :, :] * w[:, None, :]
        return M

    def transition(self, n_terms: int) -> np.ndarray:
        """The paper's ``Ã_j`` (Theorem 4): ``Ã_0 = A − M_0``, ``Ã_j = −M_j``; shape (n_terms, n, n)."""
        At = -self.kernels(n_terms)
        if n_terms:
            At[0] += self.A
        return At


def _network_of_loop(loop: MemoryLoop) -> DTLFON | None:
    """``N(α, A, B)`` when ``loop`` is a network's own loop (one diagonal term, ``L = I``), else None."""
    if len(loop.terms) != 1 or loop.terms[0].L is not None or loop.terms[0].memory is not None:
        return None
    return DTLFON(loop.terms[0].order, loop.A, loop.B)


def _kind(value) -> str:
    return f"{type(value).__module__}.{type(value).__qualname__}".removeprefix("builtins.")


def as_network(model, A=None, B=None, *, name: str = "model") -> DTLFON:
    """The network ``N(α, A, B)`` of a model given as an object or as arrays (python-control style).

    Every function of the numerical core that takes a network goes through
    this helper, so each accepts the same forms.

    Parameters
    ----------
    model : DTLFON, MemoryLoop, object with ``to_model()``, array_like or tuple
        A :class:`DTLFON`; a network's own :class:`MemoryLoop`; anything with a
        ``to_model()`` method (:class:`~ecogsteer.estimation.window.WindowFit`,
        :class:`~ecogsteer.estimation.selection.SelectedModel`); the orders ``alpha``
        with ``A`` (and ``B``) given separately; or a tuple ``(alpha, A)`` /
        ``(alpha, A, B)``.
    A, B : array_like, optional
        Only with ``model`` given as the orders ``alpha``.
    name : str
        What the argument is called, for the messages.

    Returns
    -------
    DTLFON

    Raises
    ------
    TypeError
        A model of another type, or a model together with ``A``/``B``.

    Examples
    --------
    >>> net = as_network([0.5, 0.2], [[0.1, 0.0], [0.0, 0.2]])
    >>> net.n, net.p
    (2, 2)
    >>> as_network(net) is net
    True
    >>> as_network("hup64")
    Traceback (most recent call last):
    ...
    TypeError: model must be a DTLFON, a MemoryLoop, a fitted model (to_model()) or arrays alpha, A[, B]; got str
    """
    if isinstance(model, (DTLFON, MemoryLoop)) or hasattr(model, "to_model"):
        if A is not None or B is not None:
            raise TypeError(f"{name}: give either a model or the arrays (alpha, A[, B]), not both")
        if isinstance(model, DTLFON):
            return model
        if isinstance(model, MemoryLoop):
            net = _network_of_loop(model)
            if net is None:
                raise TypeError(f"{name} is a MemoryLoop with {len(model.terms)} projected or truncated memory "
                                "terms, not a network N(alpha, A, B): pass the DTLFON")
            return net
        return as_network(model.to_model(), name=name)
    if A is None and isinstance(model, tuple) and len(model) in (2, 3) and np.ndim(model[1]) == 2:
        return DTLFON(*model)
    if A is None or isinstance(model, (str, bytes, dict)) or model is None:
        raise TypeError(f"{name} must be a DTLFON, a MemoryLoop, a fitted model (to_model()) or arrays "
                        f"alpha, A[, B]; got {_kind(model)}")
    return DTLFON(model, A, B)


def as_loop(model, A=None, B=None, *, name: str = "model") -> MemoryLoop:
    """The :class:`MemoryLoop` of a model: a loop as it is, a network's own loop otherwise.

    Accepts what :func:`as_network` accepts, and any :class:`MemoryLoop`
    (e.g. an achieved loop).

    Examples
    --------
    >>> loop = as_loop(DTLFON([0.5], [[0.1]]))
    >>> loop.n, len(loop.terms)
    (1, 1)
    """
    if isinstance(model, MemoryLoop):
        if A is not None or B is not None:
            raise TypeError(f"{name}: give either a model or the arrays (alpha, A[, B]), not both")
        return model
    return as_network(model, A, B, name=name).loop()


def as_target(target, A_d=None, n: int | None = None, *, name: str = "target") -> tuple[np.ndarray, np.ndarray | None]:
    """``(alpha_d, A_d)`` of a target given as a model or as arrays (python-control style).

    ``target`` is a model (anything :func:`as_network` accepts, ``A_d``
    omitted), a pair ``(alpha_d, A_d)``, or the orders ``alpha_d`` with
    ``A_d`` given separately (``A_d`` may then be None where only the orders
    matter).  With ``n`` the sizes are checked.

    Examples
    --------
    >>> a, A = as_target(DTLFON([0.3], [[0.1]]))
    >>> a.tolist(), A.tolist()
    ([0.3], [[0.1]])
    """
    if isinstance(target, (DTLFON, MemoryLoop)) or hasattr(target, "to_model"):
        net = as_network(target, A_d, name=name)
        alpha_d, A_d = net.alpha, net.A
    elif A_d is None and isinstance(target, tuple) and len(target) == 2 and np.ndim(target[1]) == 2:
        alpha_d, A_d = target
    elif isinstance(target, (str, bytes, dict)) or target is None:
        raise TypeError(f"{name} must be a DTLFON, a fitted model or arrays (alpha_d, A_d); got {_kind(target)}")
    else:
        alpha_d = target
    alpha_d = as_orders(alpha_d, f"{name} alpha")
    if n is not None and alpha_d.size != n:
        raise ValueError(f"{name} alpha has {alpha_d.size} entries, the network has {n} channels")
    if A_d is not None:
        A_d = as_matrix(A_d, f"{name} A", (alpha_d.size, alpha_d.size))
    return alpha_d, A_d


def propagate(loop: MemoryLoop, x0, forcing=None, horizon: int | None = None,
              memory=None, method: str = "auto") -> np.ndarray:
    """Run ``x[k+1] = A x[k] + f[k] − Σ_{j=0}^{min(k,J)} M_j x[k−j]`` from ``x[0] = x0``.

    Parameters
    ----------
    loop : MemoryLoop or DTLFON
        Anything :func:`as_loop` accepts.
    x0 : array_like, shape (n,) or (n, m)
        Initial state; a matrix propagates ``m`` columns at once (e.g. ``x0 = B``
        gives the blocks ``G_k B`` of the reachability matrix).
    forcing : array_like, shape (T, n) or (T, n, m), optional
        Additive term ``f[k]`` (``B u[k]`` for a simulation); zero if omitted.
    horizon : int, optional
        ``T``; required when ``forcing`` is omitted.
    memory : None, "full" or int
        Keep lags ``j = 0 … J`` of the memory sum.
    method : {"auto", "fft", "direct"}
        ``"fft"``: the fast path, an online (divide-and-conquer) convolution of
        the memory term in which every block product is done by FFT or by BLAS
        (explicit Toeplitz blocks near the diagonal and, for states with many
        columns, interpolated far-lag blocks checked to 1e-14 against the
        exact weights), whichever is cheaper for its size; with full memory,
        ``T >= 256`` and a wide state (``n·m >= 256``, or ``>= 64`` when
        ``T >= 4000``), the lags beyond 32 steps come from a recursion on a
        shift-invariant basis of the kernels, checked to 1e-13 of the far
        weights (:class:`~ecogsteer.core._engine._FarField`), so the cost grows like ``T``.
        ``"direct"``: the plain ``O(T²)`` loop (reference).
        ``"auto"`` picks direct for short memory.

    Returns
    -------
    ndarray, shape (T+1, n) or (T+1, n, m)
    """
    loop = as_loop(loop)
    return run_loop(loop, x0, forcing, horizon, as_memory(memory), method)


def simulate(model: DTLFON, x0, u=None, memory=None, method: str = "auto", *,
             horizon: int | None = None) -> np.ndarray:
    """Simulate ``N(α, A, B)`` under an input sequence (paper Eq. (1)), or its free response.

    Parameters
    ----------
    model : DTLFON
        Or anything :func:`as_network` accepts (arrays ``(alpha, A[, B])``, a
        fitted window).
    x0 : array_like, shape (n,)
        ``x[0]``; the history before it is zero.
    u : array_like, shape (T, p), optional
        Inputs ``u[0] … u[T-1]``; ``None`` gives the free response (then
        ``horizon`` is required).
    memory : None, "full" or int
        Full memory, or keep ``J`` past samples (lags ``0 … J``).
    method : {"auto", "fft", "direct"}
        See :func:`propagate`.
    horizon : int, optional
        ``T``, for the free response (or checked against ``len(u)``).

    Returns
    -------
    ndarray, shape (T+1, n)
        ``x[0] … x[T]``.

    Examples
    --------
    With ``α = 0`` the network is the LTI system ``x[k+1] = A x[k] + B u[k]``:

    >>> net = DTLFON([0.0], [[0.5]])
    >>> simulate(net, [1.0], None, horizon=3).ravel().tolist()
    [1.0, 0.5, 0.25, 0.125]

    With ``α = 1``, ``Δx[k+1] = A x[k]``: ``x[k+1] = x[k] + A x[k]``:

    >>> simulate(DTLFON([1.0], [[0.5]]), [1.0], [[0.0], [0.0]]).ravel().tolist()
    [1.0, 1.5, 2.25]
    """
    model = as_network(model)
    if u is None:
        if horizon is None:
            raise TypeError("simulate: give the inputs u, or u=None with horizon= for the free response")
        T = int(horizon)
        if T < 0 or T != horizon:
            raise ValueError(f"horizon must be a non-negative integer, got {horizon!r}")
        return propagate(model.loop(), np.asarray(x0, float), horizon=T, memory=memory, method=method)
    u = np.asarray(u, dtype=float)
    if u.ndim != 2 or u.shape[1] != model.p:
        raise ValueError(f"u must have shape (T, {model.p}), got {u.shape}")
    if horizon is not None and int(horizon) != u.shape[0]:
        raise ValueError(f"horizon={horizon} but u has {u.shape[0]} steps")
    return propagate(model.loop(), np.asarray(x0, float), u @ model.B.T, memory=memory, method=method)


def forecast(model, past, horizon: int) -> np.ndarray:
    """Free-run forecast of ``N(α, A)`` continuing a recorded past (no input).

    ``x̂[0] = past[-1]`` and, for ``k ≥ 0``,
    ``x̂[k+1] = A x̂[k] − Σ_{j≥1} ψ(α, j) x̂[k+1−j]`` (paper Eq. (1) with
    ``u = 0``), where the memory sum reaches back over every recorded sample
    (``x̂[−m] = past[−1−m]``) and over the forecasts themselves.  The recorded
    part enters as the forcing ``f[k] = −Σ_{m≥1} diag ψ(α, k+m+1) x̂[−m]``
    (one FFT correlation per channel) of :func:`propagate`.

    Parameters
    ----------
    model : DTLFON or arrays ``(alpha, A)``
    past : array_like, shape (P, n)
        Recorded samples, time first, the last one ``x̂[0]``.
    horizon : int
        Steps forecast.

    Returns
    -------
    ndarray, shape (horizon + 1, n)
        ``x̂[0] … x̂[horizon]``.

    Examples
    --------
    With ``α = 1``, ``A = 0`` the forecast is persistence; with ``α = 2`` it
    is the linear extrapolation of the last two samples:

    >>> forecast(([1.0], [[0.0]]), [[1.0], [3.0]], 2).ravel().tolist()
    [3.0, 3.0, 3.0]
    >>> forecast(([2.0], [[0.0]]), [[1.0], [3.0]], 2).ravel().tolist()
    [3.0, 5.0, 7.0]
    """
    from scipy import fft as sp_fft

    from .fractional import gl_weights

    net = as_network(model)
    y = np.asarray(past, dtype=float)
    if y.ndim != 2 or y.shape[1] != net.n or y.shape[0] < 1:
        raise ValueError(f"past must have shape (P, {net.n}) with P >= 1, got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError("past has non-finite values")
    h = int(horizon)
    if h < 0 or h != horizon:
        raise ValueError(f"horizon must be a non-negative integer, got {horizon!r}")
    if h == 0:
        return y[-1:].copy()
    P = y.shape[0]
    forcing = np.zeros((h, net.n))
    if P > 1:
        g = gl_weights(net.alpha, h + P)  # (h + P, n): ψ(α, t), t = 0 … h+P−1
        z_rev = y[:-1]  # z_rev[t] = x̂[−(P−1−t)]: the recorded samples before x̂[0], oldest first
        N = sp_fft.next_fast_len(h + 2 * P, real=True)
        c = sp_fft.irfft(sp_fft.rfft(g, N, axis=0) * sp_fft.rfft(z_rev, N, axis=0), N, axis=0)
        forcing = -c[P : P + h]  # Σ_m ψ(k+m+1) x̂[−m] = (g ∗ z_rev)[k + P]
    return propagate(net.loop(), y[-1], forcing)


# --------------------------------------------------------------------------- stability


@dataclass(frozen=True)
class StabilityReport:
    """Result of a stability test, labelled with what the test is."""

    test: str
    stable: bool
    measure: float
    description: str
    details: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"test": self.test, "stable": bool(self.stable), "measure": float(self.measure),
                "description": self.description, **self.details}


@one_blas_thread
def stability_reed(alpha, A=None) -> StabilityReport:
    """Reed-style one-step test: eigenvalues of ``A + diag(α)`` (errata 8).

    Reed et al. check ``A − D`` with ``D = diag(Γ(1−α)/Γ(−α)) = diag(−α)``.  This
    is the lag-1 approximation of the long-memory model, *not* its stability
    test; see :func:`stability_long_memory`.  Any finite ``α`` is accepted,
    since Reed/Gupta's wavelet estimate is occasionally negative.

    Examples
    --------
    >>> rep = stability_reed(DTLFON([0.5, 0.2], [[-0.3, 0.0], [0.0, -0.1]]))
    >>> rep.stable, round(rep.measure, 12)
    (True, 0.2)
    """
    if A is None:
        net = as_network(alpha)
        alpha, A = net.alpha, net.A
    a = np.atleast_1d(np.asarray(alpha, dtype=float))
    if a.ndim != 1 or not np.all(np.isfinite(a)):
        raise ValueError(f"alpha must be a finite vector, got shape {a.shape}")
    A = as_matrix(A, "A", (a.size, a.size))
    eig = np.linalg.eigvals(A + np.diag(a))
    rho = float(np.max(np.abs(eig))) if eig.size else 0.0
    return StabilityReport(
        test="reed_one_step",
        stable=rho < 1.0,
        measure=rho,
        description="Reed-style one-step approximation: spectral radius of A + diag(alpha) "
                    "(ignores the long memory; not a stability test of the DTLFON)",
        details={"eigenvalues_abs": sorted(np.abs(eig).tolist(), reverse=True)},
    )


#: ``σ_min/σ_max`` of ``M(1) = diag(1[α_i = 0]) − A`` below which the branch point ``z = 1`` is singular
#: (e.g. ``A 1 = 0`` when the data were re-referenced to their common average).
BRANCH_RTOL = 1e-9
#: On the line ``|1 − z⁻¹| = ρ`` that cuts off a singular branch point, ``σ_min/σ_max`` of ``M(z)/z``
#: must stay above this (ten times the default ``margin`` of :func:`stability_long_memory`).
_CUTOFF_RTOL = 1e-8


def branch_cutoff(a, A) -> float | None:
    """``x_c = ln ρ`` of the neighbourhood ``|1 − z⁻¹| < ρ`` of a *singular* branch point ``z = 1``.

    ``M(z)/z = N(w) = diag(e^{α w}) − (1 − e^w) A`` with ``w = log(1 − z⁻¹)`` tends to
    ``N(−∞) = M(1) = diag(1[α_i = 0]) − A`` as ``z → 1``.  When that matrix is singular
    (``σ_min/σ_max < BRANCH_RTOL``; e.g. ``A 1 = 0`` for common-average-referenced data), ``det M``
    vanishes at the branch point itself and its zeros next to it (``|z − 1| ~ e^{Re w}`` with
    ``det N(w)`` at the level of rounding) cannot be resolved in float64.  They are then left out
    of every count: the counts are of the zeros with ``|1 − z⁻¹| >= ρ``, and the network is not
    reported as asymptotically stable (a zero sits at ``z = 1``).  ``x_c`` starts where
    ``e^{α_min x_c} = 10⁻⁶`` (``α_min`` the smallest positive order) and moves right by 1 until
    ``σ_min/σ_max(N(x_c + iy)) >= 10⁻⁸`` on ``|y| <= π`` (33 points), so that the cut-off line is
    well resolved.  None when ``M(1)`` is regular (or all orders are 0: ``M(1) = I − A``).

    Parameters
    ----------
    a : ndarray, shape (n,)
        Orders (>= 0).
    A : ndarray, shape (n, n)

    Returns
    -------
    float or None
    """
    n = a.size
    pos = a[a > 0]
    if n == 0 or pos.size == 0:
        return None
    s = linalg.svdvals(np.diag((a == 0).astype(float)) - A)
    if s[-1] >= BRANCH_RTOL * max(s[0], 1e-300):
        return None
    x = min(np.log(1e-6) / float(pos.min()), -1.0)
    y = np.linspace(-np.pi, np.pi, 33)
    idx = np.arange(n)
    for _ in range(40):
        w = x + 1j * y
        N = -(-np.expm1(w))[:, None, None] * A[None].astype(complex)
        N[:, idx, idx] += np.exp(w[:, None] * a[None, :])
        sv = np.linalg.svd(N, compute_uv=False)
        if np.min(sv[:, -1] / sv[:, 0]) >= _CUTOFF_RTOL or x >= -1.0:
            break
        x += 1.0
    return float(x)


def _circle_phase(a, A, eye, r, theta, cutoff=None):
    """Sign and log|.| of ``g(z) = det(diag((1 − z⁻¹)^α) − A/z)`` on ``z = r e^{iθ}`` (chunked).

    With ``cutoff = x_c`` (:func:`branch_cutoff`, ``r = 1``) the points ``|θ| < θ_c`` go to the arc
    ``1 − z⁻¹ = ρ e^{iφ}``, ``φ = φ_c θ/θ_c`` outside the unit disk, ``θ_c = 2 arcsin(ρ/2)``,
    ``φ_c = π/2 − θ_c/2``: the path leaves out the neighbourhood ``|1 − z⁻¹| < ρ`` of ``z = 1``.
    """
    zinv = _path_zinv(theta, r, cutoff)
    sign = np.empty(theta.size, complex)
    logabs = np.empty(theta.size)
    diagonal = _is_diagonal(A)   # the uncoupled model: g = Π_i g_i
    for c in range(0, theta.size, 4096):
        zi = zinv[c : c + 4096]
        d = (1.0 - zi)[:, None] ** a[None, :]
        if diagonal:   # the determinant of the diagonal matrix, its entries' product
            sign[c : c + 4096], logabs[c : c + 4096] = slogdet_diagonal(d - np.diag(A)[None, :] * zi[:, None])
        else:
            sign[c : c + 4096], logabs[c : c + 4096] = np.linalg.slogdet(
                d[:, :, None] * eye[None] - A[None] * zi[:, None, None])
    return sign, logabs


def _is_diagonal(A) -> bool:
    """``A`` (n > 1) has no nonzero entry off its diagonal: the uncoupled model."""
    return A.shape[0] > 1 and not np.any(A[~np.eye(A.shape[0], dtype=bool)])


def slogdet_diagonal(e):
    """``numpy.linalg.slogdet`` of diagonal matrices given by their diagonals ``e`` (…, n): ``Π_k e_k``.

    Returns ``(sign, logabs)`` as ``slogdet`` does (sign 0 and ``−inf`` for a zero entry), in
    ``O(n)`` per matrix; the uncoupled model's determinants (a diagonal ``A``).
    """
    ab = np.abs(e)
    zero = np.any(ab == 0, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        sign = np.where(zero, 0.0, np.prod(e / np.where(ab == 0, 1.0, ab), axis=-1))
        logabs = np.where(zero, -np.inf, np.sum(np.log(np.where(ab == 0, 1.0, ab)), axis=-1))
    return sign, logabs


def _path_zinv(theta, r=1.0, cutoff=None):
    """``z⁻¹`` on the (indented) circle of :func:`_circle_phase`."""
    zinv = np.exp(-1j * theta) / r
    if cutoff is not None:
        rho = float(np.exp(cutoff))
        th_c = 2.0 * np.arcsin(min(rho / 2.0, 1.0))
        phi_c = np.pi / 2 - th_c / 2
        arc = np.abs(theta) < th_c
        zinv[arc] = 1.0 - rho * np.exp(1j * phi_c * theta[arc] / th_c)
    return zinv


def refine_phase(t, sign, logabs, evaluate, *, max_step: float, rounds: int, max_points: int):
    """Bisect the intervals of a parameter grid ``t`` where the phase of ``sign`` moves more than ``max_step``.

    ``sign``/``logabs`` are the unit phase and log-modulus of a determinant at ``t``; ``evaluate(t_new)``
    returns them at new points.  At most ``rounds`` rounds and ``max_points`` points.  Shared by the
    argument-principle counts of :func:`stability_long_memory` and :mod:`ecogsteer.core.modes`.

    Returns ``(t, sign, logabs, resolved)``; ``resolved`` is False when a limit stopped the refinement.
    """
    for _ in range(rounds):
        steps = np.angle(sign[1:] * np.conj(sign[:-1]))
        bad = np.flatnonzero(np.abs(steps) > max_step)
        if bad.size == 0:
            return t, sign, logabs, True
        if t.size + bad.size > max_points:
            break
        mid = 0.5 * (t[bad] + t[bad + 1])
        sm, lm = evaluate(mid)
        t = np.insert(t, bad + 1, mid)
        sign = np.insert(sign, bad + 1, sm)
        logabs = np.insert(logabs, bad + 1, lm)
    return t, sign, logabs, False


def _winding(a, A, eye, r, theta, max_points=400_000, cutoff=None):
    """Winding number of ``g`` along ``|z| = r`` on a grid refined where the phase moves > 0.5 rad.

    Returns ``(winding, resolved, theta, logabs)``.
    """
    sign, logabs = _circle_phase(a, A, eye, r, theta, cutoff)
    theta, sign, logabs, resolved = refine_phase(theta, sign, logabs, lambda t: _circle_phase(a, A, eye, r, t, cutoff),
                                                 max_step=0.5, rounds=40, max_points=max_points)
    phase = np.sum(np.angle(sign[1:] * np.conj(sign[:-1])))
    return phase / (2 * np.pi), resolved, theta, logabs


def _zeros_outside(a, A, eye, r, n_points):
    """Number of zeros of ``det(diag(z(1 − z⁻¹)^α) − A)`` with ``|z| > r > 1`` (argument principle).

    The grid is cubed towards ``θ = 0`` as on the unit circle: close to ``r = 1``
    the branch point ``z = 1`` makes ``g`` vary on a scale ``r − 1`` there.
    """
    t = np.linspace(-1.0, 1.0, n_points + 1)
    theta = np.pi * np.sign(t) * np.abs(t) ** 3
    w, resolved, theta, logabs = _winding(a, A, eye, r, theta)
    return int(round(-w)), resolved, theta, logabs


def _newton_zero(a, A, eye, z, max_iter=40):
    """Newton on ``g(z)`` with ``g'/g = tr(M⁻¹ M')``; the zero, or None if it does not converge outside |z| = 1.

    ``M(z) = diag((1 − 1/z)^α) − A/z``, ``M'(z) = diag(α (1 − 1/z)^{α−1}) / z² + A/z²``.
    """
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _newton_iterate(a, A, z, max_iter)


def _newton_iterate(a, A, z, max_iter):
    for _ in range(max_iter):
        if not np.isfinite(z) or abs(z) <= 1.0:
            return None
        w = 1.0 - 1.0 / z
        M = np.diag(w ** a) - A / z
        dM = (np.diag(a * w ** (a - 1.0)) + A) / (z * z)
        try:
            tr = np.trace(np.linalg.solve(M, dM))
        except np.linalg.LinAlgError:
            return z  # M is singular: z is the zero
        if tr == 0 or not np.isfinite(tr):
            return None
        step = 1.0 / tr
        z = z - step
        if abs(step) <= 1e-15 * abs(z):
            return z if abs(z) > 1.0 else None
    return None


def _zero_candidates(a, A, n_lags):
    """Starting points outside the unit disk, largest first.

    Eigenvalues of ``A + diag(α)`` (the lag-1 loop) and, for small networks, of
    the ``n_lags``-lag companion of the loop; those inside the disk are pushed
    out to modulus 1.05 (Newton needs ``|z| > 1``, where ``g`` is analytic).
    """
    n = a.size
    cands = [np.linalg.eigvals(A + np.diag(a))]
    if n * n_lags <= 600:
        w = gl_weights(a, n_lags + 1)[1:]           # ψ(α, j+1), j = 0 … J−1
        C = np.zeros((n * n_lags, n * n_lags))
        C[:n, :n] = A
        for j in range(n_lags):
            C[np.arange(n), j * n + np.arange(n)] -= w[j]
        C[n:, :-n] = np.eye(n * (n_lags - 1))
        cands.append(np.linalg.eigvals(C))
    z = np.concatenate(cands)
    z = np.where(np.abs(z) > 1.05, z, 1.05 * np.exp(1j * np.angle(z)))
    z = np.unique(np.round(z, 8))
    return z[np.argsort(-np.abs(z), kind="stable")]


def _local_minima(theta, logabs, k):
    """θ of the ``k`` deepest local minima of ``log|g|`` along a circle."""
    inner = np.flatnonzero((logabs[1:-1] <= logabs[:-2]) & (logabs[1:-1] <= logabs[2:])) + 1
    if inner.size == 0:
        inner = np.array([int(np.argmin(logabs))])
    return theta[inner[np.argsort(logabs[inner])[:k]]]


#: smallest growth rate (ln r per step) the bisection resolves: an e-folding time of 1e9 steps
_RATE_FLOOR = 1e-9


def _largest_unstable_zero(a, A, eye, n_unstable, n_points):
    """The zero of largest modulus outside the unit disk, certified by the argument principle.

    Returns ``(z, modulus, certified)``: ``z`` the zero (``None`` if only its
    modulus is bracketed), ``modulus`` its modulus (an upper bound when
    ``z`` is ``None``).

    Newton from the candidates of :func:`_zero_candidates`; the largest zero
    found, ``z*``, is accepted once no zero lies outside ``|z| = |z*|^{1+10⁻³}``
    (growth rate right to 0.1 %).  Otherwise the modulus is bracketed by
    bisection in ``log ln r`` between ``ln r = 1e-9`` and a radius beyond
    which ``M(z)`` cannot be singular (``r(1 − 1/r)^{max α} > ‖A‖₂``), and
    Newton restarts from the minima of ``|g|`` on the inner circle; if Newton
    still fails, the bisection goes on until the bracket is 0.1 % in the rate.
    """
    rate_tol = 1e-3
    normA = float(np.linalg.norm(A, 2))
    amax = float(a.max()) if a.size else 0.0
    r_hi = 2.0
    while r_hi * (1.0 - 1.0 / r_hi) ** amax <= normA:
        r_hi *= 2.0
    r_of = lambda v: float(np.exp(np.exp(v)))  # noqa: E731  (v = log ln r)
    lo, hi = np.log(_RATE_FLOOR), np.log(np.log(r_hi))
    found = [z for z in (_newton_zero(a, A, eye, complex(z0))
                         for z0 in _zero_candidates(a, A, 12)[: 2 * n_unstable + 6]) if z is not None]
    best = max(found, key=abs) if found else None
    cnt_lo, *_ = _zeros_outside(a, A, eye, r_of(lo), n_points)
    if cnt_lo == 0:  # every unstable zero grows slower than the floor rate
        return None, r_of(lo), True
    for _ in range(8):
        if best is not None and abs(best) < r_of(hi):
            v = np.log(np.log(abs(best)) * (1.0 + rate_tol))
            cnt, resolved, *_ = _zeros_outside(a, A, eye, r_of(v), n_points)
            if cnt == 0 and resolved:
                return best, float(abs(best)), True
            lo = max(lo, v)
        while hi - lo > 0.05:
            mid = 0.5 * (lo + hi)
            cnt, resolved, *_ = _zeros_outside(a, A, eye, r_of(mid), n_points)
            lo, hi = (mid, hi) if (cnt > 0 or not resolved) else (lo, mid)
        _, _, theta, logabs = _zeros_outside(a, A, eye, r_of(lo), n_points)
        r_mid = r_of(0.5 * (lo + hi))
        new = [z for z in (_newton_zero(a, A, eye, complex(r_mid * np.exp(1j * t)))
                           for t in _local_minima(theta, logabs, 6)) if z is not None and abs(z) >= r_of(lo)]
        if not new:
            break
        best = max(new, key=abs)
    while hi - lo > np.log1p(rate_tol):  # no zero found: bracket the modulus itself
        mid = 0.5 * (lo + hi)
        cnt, resolved, *_ = _zeros_outside(a, A, eye, r_of(mid), n_points)
        lo, hi = (mid, hi) if (cnt > 0 or not resolved) else (lo, mid)
    return None, r_of(hi), True


def _long_memory_zeros(a, A, n_points, locate, sfreq):
    """The computations of :func:`stability_long_memory` (unit-circle count, then the largest zero)."""
    n = a.size
    eye = np.eye(n)
    t = np.linspace(-1.0, 1.0, 2 * int(n_points) + 1)
    theta = np.pi * np.sign(t) * np.abs(t) ** 3  # dense near the branch point z = 1
    cutoff = branch_cutoff(a, A)   # M(1) singular: go round |1 − 1/z| < ρ outside the unit disk
    winding, resolved, theta, logabs = _winding(a, A, eye, 1.0, theta, cutoff=cutoff)
    n_unstable = int(round(-winding))
    min_abs = float(np.exp(logabs.min()))
    # A zero on the circle: M(z) is singular there.  |det| alone is not scale-free (it goes like c^n),
    # so the candidates with the smallest |det| are checked by σ_min/σ_max of M(z) itself.
    cand = theta[np.argsort(logabs)[:8]]
    zinv = _path_zinv(cand, 1.0, cutoff)
    Mc = ((1.0 - zinv)[:, None] ** a[None, :])[:, :, None] * eye[None] - A[None] * zinv[:, None, None]
    sv = np.linalg.svd(Mc, compute_uv=False)
    min_rel = float(np.min(sv[:, -1] / sv[:, 0]))
    margin_details = {"branch_point_singular": cutoff is not None,
                      "branch_cutoff_radius": None if cutoff is None else float(np.exp(cutoff)),
                      "largest_zero_modulus": None, "largest_zero": None, "growth_rate_per_step": None,
                      "e_folding_steps": None, "e_folding_seconds": None, "zero_certified": None,
                      "largest_zero_modulus_is_bound": None, "sfreq": None if sfreq is None else float(sfreq)}
    if locate and n_unstable > 0:
        z, modulus, certified = _largest_unstable_zero(a, A, eye, n_unstable, max(512, 4 * n))
        rate = float(np.log(modulus))
        margin_details.update(
            largest_zero_modulus=float(modulus), largest_zero=None if z is None else [float(z.real), float(z.imag)],
            growth_rate_per_step=rate, e_folding_steps=1.0 / rate if rate > 0 else None,
            e_folding_seconds=(1.0 / rate / sfreq) if (rate > 0 and sfreq is not None) else None,
            zero_certified=bool(certified), largest_zero_modulus_is_bound=z is None)
    return n_unstable, winding, min_abs, min_rel, resolved, int(theta.size), margin_details


def stability_long_memory(alpha, A=None, n_points: int = 4096, margin: float = 1e-9, sfreq: float | None = None,
                          locate: bool = True) -> StabilityReport:
    """Exact asymptotic-stability test of the long-memory DTLFON (errata 8), with its margin.

    The free network is asymptotically stable iff
    ``f(z) = det(diag(z (1 − z⁻¹)^{α_i}) − A)`` has no zeros with ``|z| >= 1``.
    With ``g(z) = f(z)/z^n = det(diag((1 − z⁻¹)^{α_i}) − A/z)``, ``g`` is analytic
    and zero-free near ``z = ∞`` (``g(∞) = 1``) and continuous up to the unit
    circle, so the number of zeros outside the unit disk is minus the winding
    number of ``g`` along ``|z| = 1`` (argument principle).  The phase is
    tracked on a grid dense near the branch point ``z = 1``, bisecting every
    interval where it moves by more than 0.5 rad; a zero on (or a phase not
    resolved near) the circle is reported as not stable.  For α = 0 this counts the
    eigenvalues of ``A`` outside the unit disk.

    When ``M(1) = diag(1[α_i = 0]) − A`` is singular (``A 1 = 0`` on common-average-referenced
    data), a zero sits at the branch point ``z = 1`` on the circle and the zeros next to it are not
    resolved in float64: the path then goes round ``|1 − z⁻¹| < ρ`` (:func:`branch_cutoff`) outside
    the unit disk, the count is of the unstable zeros with ``|1 − z⁻¹| >= ρ`` (the same as
    :func:`ecogsteer.core.modes.fractional_modes`), and the network is reported as not stable
    (``details["branch_point_singular"]``, ``details["branch_cutoff_radius"]``).

    When the network is unstable (and ``locate``), the zero of largest
    modulus ``z*`` is located: Newton's method on ``g`` from the eigenvalues
    of ``A + diag(α)`` and of a 12-lag companion of the loop, certified by the
    argument principle on the circle ``|z| = |z*|^{1.001}`` (no zero outside
    it: the growth rate is right to 0.1 %), with a bisection in the radius
    when the candidates miss it.  The free response then grows like
    ``|z*|^k``: the **growth rate** is ``ln|z*|`` per step and the
    **e-folding time** ``1/ln|z*|`` steps (seconds with ``sfreq``).  A
    network with one unstable zero may double in a second or in 1e30 steps;
    this is what tells them apart.

    Parameters
    ----------
    alpha, A : array_like
        The network ``N(α, A)``; or a :class:`DTLFON` (anything
        :func:`as_network` accepts) as ``alpha`` with ``A`` omitted.
    n_points : int
        Initial grid on the unit circle (half of it, cubed towards ``z = 1``).
    margin : float
        ``σ_min/σ_max`` below which a zero is taken to be on the circle.
    sfreq : float, optional
        Sampling rate in Hz, to state the e-folding time in seconds.
    locate : bool
        Locate the largest unstable zero (default); off, only count.

    Returns
    -------
    StabilityReport
        ``measure`` is the number of unstable zeros; ``details`` carries the
        minimum ``|g|`` on the circle and ``min_rel_on_circle``, the smallest
        ``σ_min/σ_max`` of ``diag((1 − z⁻¹)^α) − A/z`` where ``|g|`` is
        smallest (below ``margin``: a zero on the circle, reported as not
        stable), and, for an unstable network, ``largest_zero_modulus``,
        ``largest_zero`` ``[re, im]``, ``growth_rate_per_step``,
        ``e_folding_steps`` (and ``e_folding_seconds``) and
        ``zero_certified`` (``None`` where not applicable).

    Examples
    --------
    >>> rep = stability_long_memory([0.0, 0.0], [[1.5, 0.0], [0.0, 0.5]])
    >>> rep.measure, round(rep.details["largest_zero_modulus"], 12)
    (1.0, 1.5)
    """
    if A is None:
        net = as_network(alpha)
        alpha, A = net.alpha, net.A
    a = as_orders(alpha)
    n = a.size
    A = as_matrix(A, "A", (n, n))
    sfreq = as_sfreq(sfreq, optional=True)
    if n == 0:
        return StabilityReport("long_memory_argument_principle", True, 0.0, "empty network")
    # batches of small determinants and solves: extra BLAS threads only contend (9 s vs 1.3 s at n = 128)
    with blas_limit(1):
        n_unstable, winding, min_abs, min_rel, resolved, n_grid, margin_details = _long_memory_zeros(
            a, A, n_points, locate, sfreq)
    # M(1) singular: a zero at the branch point z = 1 (counted zeros: |1 − 1/z| >= ρ, see branch_cutoff)
    marginal = min_rel < margin or not resolved or margin_details["branch_point_singular"]
    stable = n_unstable == 0 and not marginal
    return StabilityReport(
        test="long_memory_argument_principle",
        stable=bool(stable),
        measure=float(n_unstable),
        description="Exact long-memory test: zeros of det(diag(z(1-z^-1)^alpha) - A) with |z| >= 1, "
                    "counted by the argument principle on the unit circle",
        details={"unstable_zeros": n_unstable, "winding_number": float(winding),
                 "min_abs_on_circle": min_abs, "min_rel_on_circle": min_rel, "zero_on_circle": bool(min_rel < margin),
                 "phase_resolved": bool(resolved), "n_points": n_grid, **margin_details},
    )


def stability(model, A=None, *, sfreq: float | None = None, **kwargs) -> StabilityReport:
    """Is the free network asymptotically stable?  The exact long-memory test (errata 8).

    A front to :func:`stability_long_memory` that takes a model in any form
    :func:`as_network` accepts; ``kwargs`` are passed on.

    Examples
    --------
    >>> stability(DTLFON([0.0, 0.0], [[0.5, 0.0], [0.0, 0.2]])).stable
    True
    >>> rep = stability(DTLFON([0.0], [[1.5]]))
    >>> rep.stable, round(rep.details["largest_zero_modulus"], 12)
    (False, 1.5)
    """
    net = as_network(model, A)
    return stability_long_memory(net.alpha, net.A, sfreq=sfreq, **kwargs)
