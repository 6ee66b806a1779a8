"""Stabilising gains and the tracking (feedback) form of a steering design (issue 9).

An open-loop input ``u`` drives the *original* network ``N(α, A, B)``; when that
network is unstable over the horizon, its own growth amplifies every rounding
error in ``u`` and in the simulation (``ε × amplification``), so no float64
open-loop input reaches ``x_d`` accurately.  The tracking law

    u_k = u[k] − L (x[k] − x_nominal[k])

keeps the measured state on the designed trajectory: the error ``e = x − x_nominal``
obeys ``e[k+1] = (A − BL) e[k] − Σ_j D^α_{j+1} e[k−j] + r[k]`` (``r`` the rounding
of the nominal pair), the free dynamics of ``N(α, A − BL, B)``.  A gain ``L`` is
accepted only when the exact long-memory test
(:func:`~ecogsteer.core.model.stability_long_memory`) finds ``N(α, A − BL)``
asymptotically stable.  The same ``L`` pre-stabilises the minimum-energy design
(:func:`ecogsteer.core.reachability.min_energy_prestabilised`): ``u = w − L x``
changes the coordinates of the input but not the reachable set, and every map
from ``w`` is then stable.

Candidates for ``L``, tried in this order (the first that passes the exact test is kept):

* ``rank B = n``: ``L = B⁺(A − A_s)`` with the diagonal ``A_s = −c · diag(2^{α_i})``,
  ``c ∈ {1/4, 1/2}``; ``A − BL = A_s`` (each channel's own scalar loop, inside its
  stability interval ``−2^{α_i} < a < 0``);
* otherwise (and as a fallback): the state part ``L_0`` of the discrete LQR gain
  (``Q = q I`` on the current state, ``R = I``) of the truncated Markov realisation
  with ``m`` lags (:func:`markov_realisation`, the lags beyond ``m`` lumped into the
  last one so that the realisation keeps the exact static gain), for
  ``m ∈ {1, 2, 4, 8, 16}`` (``{1, 2}`` when an order exceeds 2) and ``q ∈ {1, 10}``.

For ``α > 2`` no static gain stabilises a scalar channel (the stable set of
``a`` in ``Δ^α x[k+1] = a x[k]`` is empty), and :func:`memory_gain` builds the
memory law ``u_k = u[k] − Σ_{j<=J} L_j (x[k−j] − x_nominal[k−j])`` instead:
deadbeat cancellation of the memory's first ``J`` lags when ``B`` has full row
rank, LQR on a ``J``-lag realisation otherwise (issue 21).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import linalg

from .fractional import _gl_recursion, as_orders, gl_weights
from .model import (DTLFON, MemoryLoop, MemoryTerm, StabilityReport, as_matrix, as_network, propagate,
                    stability_long_memory)

__all__ = ["StabilisingGain", "markov_realisation", "stabilising_gain", "MemoryGain", "memory_gain", "deadbeat_loop",
           "open_loop_limit", "tracking_input",
           "simulate_tracking", "FeedbackForm", "feedback_form",
           "FEEDBACK_GROWTH"]

#: The feedback form is built when the original network amplifies by more than this factor over
#: the horizon (:func:`ecogsteer.core.verify.amplification`).
FEEDBACK_GROWTH = 10.0


@dataclass(frozen=True)
class StabilisingGain:
    """A gain ``L`` (p, n) with ``N(α, A − BL)`` stable by the exact long-memory test, or none."""

    L: np.ndarray | None
    method: str
    stability: StabilityReport | None = field(repr=False, default=None)
    tried: tuple = ()

    @property
    def found(self) -> bool:
        return self.L is not None

    def as_dict(self) -> dict:
        out = {"found": self.found, "method": self.method, "tried": list(self.tried)}
        if self.L is not None:
            out["L_norm"] = float(np.linalg.norm(self.L, 2))
        if self.stability is not None:
            d = self.stability.as_dict()
            out["closed_loop_stable"] = d["stable"]
            out["closed_loop_unstable_zeros"] = d.get("unstable_zeros")
            out["closed_loop_min_rel_on_circle"] = d.get("min_rel_on_circle")
        return out


def markov_realisation(alpha, A, B, lags: int) -> tuple[np.ndarray, np.ndarray]:
    """A finite realisation ``ξ[k+1] = F ξ[k] + G u[k]`` of ``N(α, A, B)`` with ``lags`` lags.

    ``ξ[k] = (x[k], x[k−1], …, x[k−m+1])`` and
    ``x[k+1] = Σ_{j<m} Ã_j x[k−j] + B u[k]`` with ``Ã_0 = A − D^α_1``,
    ``Ã_j = −D^α_{j+1}``; the lags ``j >= m`` are lumped into ``Ã_{m−1}`` with their
    exact sum ``Σ_{j>m} ψ(α, j) = −ψ(α − 1, m)`` (the weights sum to zero for
    ``α > 0``), so the realisation has the model's static gain at ``z = 1``.
    It is an approximation (the memory is infinite); used only to *propose* gains,
    which are then checked with the exact test.
    """
    a = as_orders(alpha)
    n = a.size
    A = as_matrix(A, "A", (n, n))
    B = as_matrix(B, "B", (n, None))
    m = max(1, int(lags))
    w = gl_weights(a, m + 1)                            # ψ(α, 0 … m)
    tail = -_gl_recursion(a - 1.0, m + 1)[m]            # Σ_{j>m} ψ(α, j)
    blocks = [-np.diag(w[j + 1]) for j in range(m)]
    blocks[0] = blocks[0] + A
    blocks[-1] = blocks[-1] - np.diag(tail)
    F = np.zeros((n * m, n * m))
    F[:n] = np.hstack(blocks)
    if m > 1:
        F[n:, : n * (m - 1)] = np.eye(n * (m - 1))
    G = np.zeros((n * m, B.shape[1]))
    G[:n] = B
    return F, G


def _lqr_gain(alpha, A, B, lags, q):
    """Discrete LQR gain ``(p, n·lags)`` of the ``lags``-lag realisation (``Q = q I`` on ``x[k]``, ``R = I``)."""
    F, G = markov_realisation(alpha, A, B, lags)
    n, p = B.shape
    Q = np.zeros_like(F)
    Q[:n, :n] = q * np.eye(n)
    Q += 1e-10 * np.eye(F.shape[0])  # detectability of the delayed states
    P = linalg.solve_discrete_are(F, G, Q, np.eye(p))
    return np.linalg.solve(np.eye(p) + G.T @ P @ G, G.T @ P @ F)


def _lqr_state_gain(alpha, A, B, lags, q):
    return _lqr_gain(alpha, A, B, lags, q)[:, : np.shape(A)[0]]


def stabilising_gain(alpha, A, B, *, n_points: int = 2048) -> StabilisingGain:
    """A static gain ``L`` that makes ``N(α, A − BL)`` stable by the exact long-memory test.

    See the module docstring for the candidates.  When the network is already
    stable, ``L = 0`` is returned (``method = "none needed"``).  When no
    candidate passes, ``L`` is ``None``.

    Examples
    --------
    >>> import numpy as np
    >>> g = stabilising_gain([0.5, 0.5], [[0.3, 0.1], [0.0, 0.2]], np.eye(2))
    >>> g.found, g.stability.stable
    (True, True)
    """
    a = as_orders(alpha)
    n = a.size
    A = as_matrix(A, "A", (n, n))
    B = as_matrix(B, "B", (n, None))
    p = B.shape[1]
    rep = stability_long_memory(a, A, n_points=n_points, locate=False)
    if rep.stable:
        return StabilisingGain(np.zeros((p, n)), "none needed", rep, ("L = 0",))
    tried = []
    cands = []
    if p and np.linalg.matrix_rank(B) == n:
        Bp = np.linalg.pinv(B)
        for c in (0.25, 0.5):
            cands.append((f"full-rank placement A - BL = -{c} diag(2^alpha)",
                          lambda c=c: Bp @ (A + c * np.diag(2.0 ** a))))
    # with an order above 2 the scalar loop has no stable static coefficient at all (issue 21), so only the
    # cheap realisations are tried before the caller turns to the memory law (memory_gain)
    for m in ((1, 2, 4, 8, 16) if a.max() <= 2.0 else (1, 2)):
        for q in (1.0, 10.0):
            if n * m <= 600:
                cands.append((f"LQR state gain on the {m}-lag realisation (Q = {q:g} I, R = I)",
                              lambda m=m, q=q: _lqr_state_gain(a, A, B, m, q)))
    for name, make in cands:
        tried.append(name)
        try:
            L = make()
        except (linalg.LinAlgError, ValueError, np.linalg.LinAlgError):
            continue
        if not np.all(np.isfinite(L)):
            continue
        rep = stability_long_memory(a, A - B @ L, n_points=n_points, locate=False)
        if rep.stable:
            return StabilisingGain(L, name, rep, tuple(tried))
    return StabilisingGain(None, "no candidate gain passed the exact long-memory test", None, tuple(tried))


#: Largest tail ``Σ_{m>J+1} |ψ(α_i, m)|`` the deadbeat memory law leaves (small-gain margin 1/(1 − τ) <= 4/3).
_DEADBEAT_TAIL = 0.25
#: A memory gain proposed by LQR is accepted when the closed loop's amplification over the horizon stays below this.
_MEMORY_GROWTH = 1e3


@dataclass(frozen=True)
class MemoryGain:
    """A memory gain ``L_j`` (J+1, p, n) of the law ``u_k = u[k] − Σ_{j<=J} L_j (x[k−j] − x_nominal[k−j])``.

    ``closed_loop_bound``: a guaranteed bound on the closed loop's amplification
    over the horizon (deadbeat law: ``1/(1 − τ)``), or ``None``;
    ``closed_loop_amplification``: the measured one (probes, float64, on the
    full-memory closed loop; stable, so the probes are accurate).
    """

    L: np.ndarray | None
    method: str
    tail: float | None = None
    closed_loop_bound: float | None = None
    closed_loop_amplification: float | None = None
    tried: tuple = ()

    @property
    def found(self) -> bool:
        return self.L is not None

    @property
    def lags(self) -> int | None:
        return None if self.L is None else self.L.shape[0] - 1

    def history(self, horizon: int) -> np.ndarray:
        """``L_history`` (T, J+1, p, n): the constant law at every step (a read-only broadcast view)."""
        return np.broadcast_to(self.L, (int(horizon),) + self.L.shape)

    def as_dict(self) -> dict:
        out = {"found": self.found, "method": self.method, "tried": list(self.tried), "lags": self.lags}
        if self.L is not None:
            out["L_norm"] = float(np.linalg.norm(self.L[0], 2))
        for k in ("tail", "closed_loop_bound", "closed_loop_amplification"):
            v = getattr(self, k)
            out[k] = None if v is None or not np.isfinite(v) else float(v)
        return out


def memory_gain(alpha, A, B, horizon: int, *, max_lags: int = 256) -> MemoryGain:
    """A memory feedback gain for ``N(α, A, B)``, which no static gain may stabilise (α ≥ 2).

    The error ``e = x − x_nominal`` of the law
    ``u_k = u[k] − Σ_{j=0}^{J} L_j e[k−j]`` obeys
    ``e[k+1] = (A − D^α_1 − B L_0) e[k] − Σ_{j=1}^{k} (D^α_{j+1} + B L_j) e[k−j]``
    (``L_j = 0`` for ``j > J``), paper Eq. (1).  For ``α > 2`` the set of
    stable scalar coefficients of ``Δ^α x[k+1] = a x[k]`` is empty, so only
    a gain on the memory can stabilise it.

    * **B of full row rank (deadbeat).**  ``L_0 = B⁺(A − D^α_1)``,
      ``L_j = −B⁺ D^α_{j+1}`` (``1 <= j <= J``) cancel the current term and the
      first ``J`` lags of the memory: ``e[k+1] = −Σ_{J<j<=k} D^α_{j+1} e[k−j]``,
      diagonal, and with the tail ``τ = max_i Σ_{m=J+2}^{T+1} |ψ(α_i, m)|`` each
      channel obeys ``max |e_i| <= max |r_i| / (1 − τ)`` for any injected error
      ``r`` (small gain).  ``J`` is the least with ``τ <= 1/4``.
    * **p < n.**  The LQR gain (``Q = qI`` on ``x[k]``, ``R = I``) of the
      ``m``-lag realisation (:func:`markov_realisation`), ``L_j`` its ``j``-th
      block, for ``m ∈ {2, 4, 8, 16, 32}`` and ``q ∈ {1, 10}``; the first whose
      full-memory closed loop amplifies by at most 1e3 over the horizon
      (probes, :func:`~ecogsteer.core.verify.amplification`) is kept.

    Any law found is verified again on the full-memory closed loop in
    double-double by the caller (:func:`feedback_form`, ``steer``).

    Examples
    --------
    >>> import numpy as np
    >>> g = memory_gain([2.2, 2.1], [[-0.05, 0.0], [0.0, -0.01]], np.eye(2), 1000)
    >>> g.method.startswith("deadbeat"), g.lags, bool(g.closed_loop_bound < 1.34)
    (True, 1, True)
    """
    from .verify import amplification

    a = as_orders(alpha)
    n = a.size
    A = as_matrix(A, "A", (n, n))
    B = as_matrix(B, "B", (n, None))
    p = B.shape[1]
    T = int(horizon)
    if T < 1:
        raise ValueError(f"memory_gain: horizon must be a positive number of steps, got {horizon!r}")
    w = gl_weights(a, T + 2)                                # ψ(α, m), m = 0 … T+1
    tried = []
    if p and np.linalg.matrix_rank(B) == n:
        tried.append("deadbeat (full row rank B)")
        absw = np.abs(w[2:])                                # |ψ(α, m)|, m = 2 … T+1
        # τ(J) = max_i Σ_{m=J+2}^{T+1} |ψ(α_i, m)|, J = 0 … T−1
        tails = np.cumsum(absw[::-1], axis=0)[::-1].max(axis=1)
        ok = np.flatnonzero(tails <= _DEADBEAT_TAIL)
        J = int(min(ok[0] if ok.size else T - 1, max_lags, T - 1))
        tau = float(tails[J]) if J < tails.shape[0] else 0.0
        if tau < 1.0:
            Bp = np.linalg.pinv(B)
            L = np.empty((J + 1, p, n))
            L[0] = Bp @ (A - np.diag(w[1]))
            for j in range(1, J + 1):
                L[j] = -Bp * w[j + 1][None, :]             # −B⁺ diag(ψ(α, j+1))
            amp = float(np.max(amplification(DTLFON(a, A, B), T, L=np.broadcast_to(L, (T,) + L.shape))[0]))
            return MemoryGain(L, f"deadbeat: the memory's first {J} lags cancelled (tail {tau:.2g})", tau,
                              1.0 / (1.0 - tau), amp, tuple(tried))
    for m in (2, 4, 8, 16, 32):
        if n * m > 600 or m > T:
            continue
        for q in (1.0, 10.0):
            name = f"LQR on the {m}-lag realisation (Q = {q:g} I, R = I)"
            tried.append(name)
            try:
                Kx = _lqr_gain(a, A, B, m, q)
            except (linalg.LinAlgError, ValueError, np.linalg.LinAlgError):
                continue
            if not np.all(np.isfinite(Kx)):
                continue
            L = np.ascontiguousarray(Kx.reshape(p, m, n).transpose(1, 0, 2))
            amp = float(np.max(amplification(DTLFON(a, A, B), T, L=np.broadcast_to(L, (T,) + L.shape))[0]))
            if amp <= _MEMORY_GROWTH:
                return MemoryGain(L, name, None, None, amp, tuple(tried))
    return MemoryGain(None, "no memory gain found (deadbeat needs B of full row rank; no LQR candidate kept "
                      f"the closed loop's amplification below {_MEMORY_GROWTH:g})", tried=tuple(tried))


def deadbeat_loop(network: DTLFON, L) -> MemoryLoop:
    """The closed loop of ``N(α, A, B)`` under ``u = w − Σ_{j<=J} L_j x[k−j]`` for the deadbeat gain.

    With ``B L_0 = A − D^α_1`` and ``B L_j = −D^α_{j+1}`` (:func:`memory_gain`,
    ``B`` of full row rank) the loop is ``x[k+1] = B w[k] − Σ_{j>J} D^α_{j+1} x[k−j]``:
    the :class:`~ecogsteer.core.model.MemoryLoop` with ``A = 0``, the full memory
    term and a term ``−I`` truncated at ``J`` lags.  Raises ``ValueError`` when
    ``L`` is not that gain.
    """
    network = as_network(network, name="network")
    L = np.asarray(L, float)
    J = L.shape[0] - 1
    B, a = network.B, network.alpha
    w = gl_weights(a, J + 2)
    want = np.concatenate([(network.A - np.diag(w[1]))[None], -np.stack([np.diag(w[j + 1]) for j in range(1, J + 1)])
                           if J else np.zeros((0,) + network.A.shape)])
    got = np.matmul(B, L)
    if not np.allclose(got, want, rtol=1e-12, atol=1e-12 * max(1.0, float(np.abs(want).max()))):
        raise ValueError("deadbeat_loop: L is not the deadbeat memory gain of this network")
    n = network.n
    return MemoryLoop(np.zeros((n, n)), B, (MemoryTerm(None, a, None), MemoryTerm(-np.eye(n), a, J)))


def tracking_input(u, L, x, x_nominal) -> np.ndarray:
    """The tracking law ``u_k = u[k] − L[k](x[k] − x_nominal[k])`` for ``k < T``.

    ``L`` is (p, n) or (T, p, n).
    """
    u = np.asarray(u, float)
    T = u.shape[0]
    e = np.asarray(x, float)[:T] - np.asarray(x_nominal, float)[:T]
    L = np.asarray(L, float)
    return u - (np.einsum("kpn,kn->kp", L, e) if L.ndim == 3 else e @ L.T)


def simulate_tracking(network: DTLFON, x0, u, L, x_nominal, memory=None) -> tuple[np.ndarray, np.ndarray]:
    """Float64 simulation of ``network`` under the tracking law with a constant ``L`` (p, n).

    With ``u_k = u[k] + L x_nominal[k] − L x[k]`` the network is
    ``N(α, A − BL, B)`` driven by ``u[k] + L x_nominal[k]``, a stable loop when
    ``L`` stabilises it, so the rounding of this simulation is not amplified.
    Returns ``(x, u_applied)``.
    """
    network = as_network(network, name="network")
    L = np.asarray(L, float)
    if L.ndim == 3:
        if not np.allclose(L, L[:1]):
            raise ValueError("simulate_tracking needs a constant gain")
        L = L[0]
    u = np.asarray(u, float)
    T = u.shape[0]
    xn = np.asarray(x_nominal, float)
    loop = DTLFON(network.alpha, network.A - network.B @ L, network.B).loop()
    v = u + xn[:T] @ L.T
    x = propagate(loop, np.asarray(x0, float), v @ network.B.T, memory=memory)
    return x, tracking_input(u, L, x, xn)


def open_loop_limit(amplification) -> float:
    """The open-loop floor ``2⁻⁵³ · max_t a(t)``: no float64 open-loop input is accurate beyond it (relative).

    The rounding of ``u`` itself, amplified by the original network
    (``a`` from :func:`ecogsteer.core.verify.amplification`).  ``inf`` when the
    amplification overflows (reported as such, never as a number).
    """
    a = np.asarray(amplification, float)
    g = float(np.max(a)) if a.size else 1.0
    return 2.0 ** -53 * g if np.isfinite(g) else float("inf")


def _json_number(v):
    return float(v) if v is not None and np.isfinite(v) else None


@dataclass(frozen=True)
class FeedbackForm:
    """The tracking form ``u_k = u[k] − L (x[k] − x_nominal[k])`` of a design, when it is needed.

    ``needed``: the original network amplifies by more than
    :data:`FEEDBACK_GROWTH` over the horizon (:func:`ecogsteer.core.verify.amplification`),
    so the open-loop ``u`` is limited to about ``open_loop_limit``
    (:func:`open_loop_limit`, relative; the same number as the summary's
    top-level ``open_loop_limit_relative``).  ``L`` is the static gain, ``None``
    when the form is not needed or no static stabilising gain was found; then
    ``memory`` holds the memory law (:func:`memory_gain`) and
    :meth:`L_history` its gain.  ``x_closed_loop`` is the original network
    under the law: a float64 simulation of the stable loop ``N(α, A − BL)``
    for a static gain, the double-double replay for the memory law.
    """

    needed: bool
    amplification: float
    open_loop_limit: float
    gain: StabilisingGain | None
    x_nominal: np.ndarray | None
    x_closed_loop: np.ndarray | None = None
    u_closed_loop: np.ndarray | None = field(repr=False, default=None)
    final_error: float | None = None
    final_error_relative: float | None = None
    memory: MemoryGain | None = None

    @property
    def L(self) -> np.ndarray | None:
        """The static gain (p, n), when it suffices."""
        return self.gain.L if (self.needed and self.gain is not None and self.gain.found) else None

    @property
    def available(self) -> bool:
        return self.L is not None or (self.needed and self.memory is not None and self.memory.found)

    def L_sequence(self, horizon: int) -> np.ndarray | None:
        """``L[k]`` for ``k = 0 … T−1``, shape (T, p, n) (the gain is constant), or None."""
        L = self.L
        return None if L is None else np.repeat(L[None], int(horizon), axis=0)

    def L_history(self, horizon: int) -> np.ndarray | None:
        """The memory law's ``L_history`` (T, J+1, p, n), when no static gain suffices, or None."""
        if self.L is not None or not self.needed or self.memory is None or not self.memory.found:
            return None
        return self.memory.history(horizon)

    def as_dict(self) -> dict:
        out = {"needed": bool(self.needed), "available": self.available,
               "original_amplification": _json_number(self.amplification),
               "amplification_overflows": bool(not np.isfinite(self.amplification)),
               "open_loop_limit_relative": _json_number(self.open_loop_limit),
               "growth_threshold": FEEDBACK_GROWTH}
        if self.gain is not None and self.needed:
            out["gain"] = self.gain.as_dict()
        if self.memory is not None and self.needed:
            out["law"] = "memory" if self.memory.found else "none"
            out["memory_gain"] = self.memory.as_dict()
        elif self.L is not None:
            out["law"] = "static"
        if self.final_error is not None:
            out["closed_loop_final_error"] = _json_number(self.final_error)
            out["closed_loop_final_error_relative"] = _json_number(self.final_error_relative)
            out["closed_loop_check"] = (
                "float64 simulation of the stable closed loop N(alpha, A - BL, B)" if self.L is not None else
                "double-double simulation of the full-memory closed loop under the memory law")
            out["peak_u_closed_loop"] = float(np.abs(self.u_closed_loop).max()) if self.u_closed_loop.size else 0.0
        return out


def feedback_form(network: DTLFON, x0, xd, u, x_nominal, gain: StabilisingGain | None = None,
                  amp: float | None = None) -> FeedbackForm:
    """The feedback form of a design ``(u, x_nominal)`` of ``network`` (issue 9).

    ``x_nominal`` must be the trajectory of ``network`` under ``u`` computed
    through stable maps (the design trajectory): the law then tracks it, and the
    error dynamics are those of ``N(α, A − BL)``.  ``gain`` is reused when it
    stabilises ``network`` (e.g. the pre-stabilising gain of the design);
    otherwise :func:`stabilising_gain` is called — only when the form is
    needed (growth above :data:`FEEDBACK_GROWTH`).  When no static gain is
    found (no static gain exists for ``α > 2``), the memory law of
    :func:`memory_gain` is built and run on the full-memory network in
    double-double (:func:`~ecogsteer.core.verify.simulate_dd`).  ``amp``: the
    network's amplification over the horizon, when the caller has computed it.
    """
    network = as_network(network, name="network")
    u = np.asarray(u, float)
    xn = np.asarray(x_nominal, float)
    xd = np.asarray(xd, float)
    T = u.shape[0]
    from .verify import amplification, error_scale, simulate_dd

    if amp is None:
        amp = float(np.max(amplification(network, T)[0]))
    amp = float(amp)
    limit = open_loop_limit(amp)              # the one open-loop limit (design.summarise reports the same)
    needed = amp > FEEDBACK_GROWTH
    if not needed:
        return FeedbackForm(False, amp, limit, None, None)
    if gain is None or not gain.found:
        gain = stabilising_gain(network.alpha, network.A, network.B)
    scale = error_scale(x0, xd)
    if gain.found:
        x_cl, u_cl = simulate_tracking(network, x0, u, gain.L, xn)
        err = float(np.linalg.norm(x_cl[-1] - xd))
        return FeedbackForm(True, amp, limit, gain, xn, x_cl, u_cl, err, err / scale)
    # no static gain (α > 2, or none found): the memory law, run on the full-memory loop in double-double
    mem = memory_gain(network.alpha, network.A, network.B, T)
    if not mem.found:
        return FeedbackForm(True, amp, limit, gain, xn, memory=mem)
    traj = simulate_dd(network, x0, u, L=mem.history(T), x_nominal=xn)
    x_cl, u_cl = traj.x, traj.u
    err = float(np.linalg.norm((traj.x_hi[-1] - xd) + traj.x_lo[-1])) if not traj.diverged else float("inf")
    return FeedbackForm(True, amp, limit, gain, xn, x_cl, u_cl, err, err / scale, memory=mem)
