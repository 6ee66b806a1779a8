"""Network-control metrics of fractional networks: controllability, steering energies, actuator sets.

The network-neuroscience metrics of nctpy (Parkes et al., Nat. Protoc. 2024; Gu et al., Nat. Commun.
2015; Pasqualetti et al., IEEE TCNS 2014) for the discrete-time linear fractional-order network
``Δ^α x[k+1] = A x[k] + B u[k]`` (paper Eq. (1)), over a horizon ``T`` with full memory or memory
``J``.  Everything is built on the fractional transition matrices ``G_k`` of Theorem 4
(:func:`ecogsteer.core.reachability.transition_matrices`), ``x[T] = G_T x0 + Σ_{k<T} G_k B u[T−1−k]``:

* the reachability Gramian of the inputs ``B``, ``W_T(B) = Σ_{k<T} G_k B Bᵀ G_kᵀ``; with the
  electrodes ``S`` as inputs (``B = I[:, S]``), ``W_T(S) = Σ_{i∈S} W_i`` with the per-electrode
  Gramians ``W_i = Σ_{k<T} G_k e_i e_iᵀ G_kᵀ`` (additive in the electrodes);
* **average controllability** of electrode ``i``: ``tr W_i = Σ_{k<T} ‖G_k e_i‖²`` — one pass over
  the ``G_k`` gives all of them (:func:`average_controllability`);
* Gramian metrics of an input set: ``λ_min``, worst-case energy ``1/λ_min``, ``log det``, trace,
  average energy ``tr W⁻¹`` (:func:`gramian_metrics`);
* **modal controllability** ``φ_i = Σ_j (1 − |z_j|²) |w_{j,i}|²`` over the zeros ``z_j`` of
  ``det(diag(z(1 − z⁻¹)^α) − A)`` with unit left null vectors ``w_j``
  (:func:`modal_controllability`, :mod:`ecogsteer.core.modes`);
* minimum **steering energies** between states, or between networks (Theorems 1–4 through
  :func:`ecogsteer.core.design.steer`), for each electrode or electrode set (:func:`steering_energies`);
* greedy / exhaustive **actuator selection** (:func:`select_actuators`, Summers et al. 2016);
* a **time-resolved** map through a recording's window models (:func:`time_resolved_control`).

α = 0 gives the LTI definitions; see ``docs/control.md`` for the exact mapping to nctpy
(``ave_control`` is the infinite-horizon ``T → ∞`` limit; ``nctpy.energies.gramian(A, T)`` sums
``k = 0 … T``, i.e. our horizon ``T + 1``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import linalg

from .._validate import as_sfreq
from ..errors import ControlError, DivergenceError
from .fractional import as_orders
from .model import DTLFON, MemoryLoop, _network_of_loop, as_loop, as_matrix, as_memory, as_network, as_target, propagate
from .reachability import gramian, transition_matrices
from ._threads import blas_limit

__all__ = [
    "ControlError",
    "average_controllability",
    "electrode_gramians",
    "GramianMetrics",
    "gramian_metrics",
    "modal_controllability",
    "steering_energies",
    "VERIFY_RTOL",
    "ActuatorSelection",
    "select_actuators",
    "ControlMap",
    "time_resolved_control",
]

#: A steering energy counts as verified when the full-memory replay misses ``x_d`` by at most this
#: (relative to ``max(‖x_d‖, ‖x0‖)``) and a float64 replay can resolve that much (see :func:`steering_energies`).
VERIFY_RTOL = 1e-6
#: Design statuses of :func:`ecogsteer.core.design.steer` under which the state is claimed reached.
_REACHED = ("ok", "parameters_unreachable")
#: Default regularisation of the selection objectives, relative to ``λ_max`` of the all-candidates Gramian.
EPS_REL = 1e-8
_EPS = np.finfo(float).eps


# --------------------------------------------------------------------------- validation


def _loop(model, A=None) -> MemoryLoop:
    return as_loop(model, A)


def _network(model, A=None) -> DTLFON:
    if isinstance(model, MemoryLoop) and _network_of_loop(model) is None:
        raise ControlError("steering needs a network N(alpha, A), not a memory loop")
    return as_network(model, A)


def _target(target, n) -> tuple[np.ndarray, np.ndarray]:
    try:
        alpha_d, A_d = as_target(target, None, n)
    except ValueError as exc:
        raise ControlError(str(exc)) from None
    if A_d is None:
        raise ControlError("target must be a DTLFON or a pair (alpha_d, A_d)")
    return alpha_d, A_d


def _horizon(horizon) -> int:
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ControlError(f"horizon must be a positive integer number of steps, got {horizon!r}")
    return int(horizon)


def _electrodes(inputs, n, name="inputs") -> np.ndarray:
    """Electrode indices from indices or a boolean mask (sorted, unique, in range)."""
    arr = np.asarray(inputs)
    if arr.dtype == bool:
        if arr.shape != (n,):
            raise ControlError(f"{name}: a boolean mask must have {n} entries, got shape {arr.shape}")
        idx = np.flatnonzero(arr)
    else:
        if arr.ndim != 1 or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
            raise ControlError(f"{name} must be electrode indices (integers) or a boolean mask, got {inputs!r}")
        idx = arr.astype(int)
        bad = idx[(idx < 0) | (idx >= n)]
        if bad.size:
            raise ControlError(f"{name}: electrode index {int(bad[0])} is out of range 0 … {n - 1}")
        if np.unique(idx).size != idx.size:
            raise ControlError(f"{name}: electrode indices repeat ({idx.tolist()})")
    if idx.size == 0:
        raise ControlError(f"{name}: no electrode selected")
    return np.sort(idx)


def _input_matrix(inputs, n) -> tuple[np.ndarray, tuple | None]:
    """``(B, electrodes)``: a 2-D float ``B`` as given, else ``I[:, S]`` for the electrodes ``S``."""
    arr = np.asarray(inputs)
    if arr.ndim == 2:
        return as_matrix(arr, "B", (n, None)), None
    idx = _electrodes(inputs, n)
    return np.eye(n)[:, idx], tuple(int(i) for i in idx)


def _transitions(loop, T, memory, G):
    """``G_0 … G_T`` (T+1, n, n), or the given stack checked for shape."""
    if G is None:
        return transition_matrices(loop, T, memory=memory)
    G = np.asarray(G, float)
    if G.ndim != 3 or G.shape[0] < T or G.shape[1:] != (loop.n, loop.n):
        raise ControlError(f"G must have shape (>= {T}, {loop.n}, {loop.n}), got {G.shape}")
    return G


# --------------------------------------------------------------------------- Gramian metrics


def average_controllability(model, A=None, *, horizon: int, memory=None, G=None) -> np.ndarray:
    """Average controllability of every electrode: ``tr W_i = Σ_{k<T} ‖G_k e_i‖²``.

    The trace of the fractional reachability Gramian with input at electrode ``i`` alone
    (Gu et al. 2015's average controllability, for the DTLFON over a finite horizon): the
    column sums of squares of the transition matrices ``G_0 … G_{T−1}`` of Theorem 4, all
    electrodes from one propagation of the identity.

    Parameters
    ----------
    model : DTLFON, MemoryLoop or array_like
        The network (its ``B`` is not used: the inputs are the electrodes), or its
        orders ``alpha`` (n,) followed by ``A``.
    A : array_like, shape (n, n), optional
    horizon : int
        ``T``: inputs ``u[0] … u[T−1]``.
    memory : None, "full" or int
        Memory ``J`` of the model (lags ``0 … J``), as in :func:`ecogsteer.core.model.propagate`.
    G : ndarray, shape (>= T, n, n), optional
        Precomputed ``G_0 … G_{T−1}`` (e.g. shared with other metrics).

    Returns
    -------
    ndarray, shape (n,)

    Notes
    -----
    Cost: one propagation of an ``n × n`` state over ``T`` steps (fast path of
    :func:`ecogsteer.core.model.propagate`), then ``T n²`` operations.  With α = 0, ``G_k = A^k``
    and the value tends to nctpy's ``ave_control(A, system="discrete")`` (the
    infinite sum, ``diag`` of the solution of ``X = AᵀXA + I``) as ``T → ∞``.

    References
    ----------
    Gu, S. et al. Controllability of structural brain networks. Nat. Commun. 6, 8414 (2015).

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[0.5, 0.2], [0.0, 0.3]])
    >>> ac = average_controllability([0.0, 0.0], A, horizon=2)   # ‖e_i‖² + ‖A e_i‖²
    >>> np.allclose(ac, [1 + 0.25, 1 + 0.04 + 0.09])
    True
    """
    T = _horizon(horizon)
    loop = _loop(model, A)
    G = _transitions(loop, T, as_memory(memory), G)[:T]
    return np.einsum("kij,kij->j", G, G)


def electrode_gramians(model, A=None, *, horizon: int, memory=None, electrodes=None, G=None) -> np.ndarray:
    """Per-electrode Gramians ``W_i = Σ_{k<T} G_k e_i e_iᵀ G_kᵀ`` (``W_T(S) = Σ_{i∈S} W_i``).

    Parameters
    ----------
    model, A, horizon, memory, G
        As in :func:`average_controllability`.
    electrodes : array_like of int, optional
        The electrodes ``i`` (default all).

    Returns
    -------
    ndarray, shape (m, n, n)
        ``W_i`` for the ``m`` electrodes, in the order given.

    Examples
    --------
    >>> import numpy as np
    >>> W = electrode_gramians([0.0, 0.0], np.diag([0.5, 0.3]), horizon=3)
    >>> np.allclose(W[0], np.diag([1 + 0.25 + 0.0625, 0.0]))
    True
    """
    T = _horizon(horizon)
    loop = _loop(model, A)
    G = _transitions(loop, T, as_memory(memory), G)[:T]
    idx = np.arange(loop.n) if electrodes is None else np.asarray(electrodes, int)
    Y = np.ascontiguousarray(G[:, :, idx].transpose(2, 1, 0))       # (m, n, T): column i of every G_k
    return Y @ Y.transpose(0, 2, 1)


@dataclass(frozen=True)
class GramianMetrics:
    """Scalar metrics of the reachability Gramian ``W_T`` of an input set.

    ``eigenvalues`` are ``σ_i(C_T)²`` from a thin QR of ``C_Tᵀ`` (no squared condition number);
    the numerical rank counts ``σ_i > max(n, Tp) ε σ_max`` as in
    :func:`ecogsteer.core.reachability.min_energy_input`.  When ``resolved`` is False (rank < n) the
    smallest eigenvalues are below what float64 resolves, and ``logdet``, ``worst_case_energy``
    and ``average_energy`` are NaN rather than a rounding artefact; ``energy_lower_bound`` is
    then a valid lower bound of the worst-case energy.
    """

    inputs: tuple | None
    horizon: int
    memory: int | None
    trace: float
    lambda_max: float
    lambda_min: float
    rank: int
    condition: float
    logdet: float
    worst_case_energy: float
    average_energy: float
    energy_lower_bound: float
    resolved: bool
    eigenvalues: np.ndarray
    message: str

    def as_dict(self) -> dict:
        """Scalars and the eigenvalues as plain Python values (JSON-ready; NaN/inf as None)."""
        def num(v):
            return float(v) if np.isfinite(v) else None
        out = {k: getattr(self, k) for k in ("inputs", "horizon", "memory", "rank", "resolved", "message")}
        out["inputs"] = None if self.inputs is None else list(self.inputs)
        for k in ("trace", "lambda_max", "lambda_min", "condition", "logdet", "worst_case_energy",
                  "average_energy", "energy_lower_bound"):
            out[k] = num(getattr(self, k))
        out["eigenvalues"] = self.eigenvalues.tolist()
        return out


def gramian_metrics(model, A=None, *, inputs, horizon: int, memory=None, G=None) -> GramianMetrics:
    """λ_min, worst-case energy, log det, trace and average energy of ``W_T`` for an input set.

    ``W_T = Σ_{k<T} G_k B Bᵀ G_kᵀ`` with ``B = I[:, S]`` for electrodes ``S`` (or a given ``B``).
    The worst-case energy ``1/λ_min(W_T)`` is the largest minimum energy over unit-norm targets
    ``x[T] − G_T x0``; ``tr W_T⁻¹`` is proportional to the mean over them (Pasqualetti et al. 2014;
    nctpy's ``average_energy_infinite`` is its ``T → ∞`` limit for α = 0).

    Parameters
    ----------
    model, A, horizon, memory, G
        As in :func:`average_controllability`.
    inputs : array_like
        Electrode indices or a boolean mask, or a 2-D input matrix ``B`` (n, p).

    Returns
    -------
    GramianMetrics

    References
    ----------
    Pasqualetti, F., Zampieri, S. & Bullo, F. Controllability metrics, limitations and algorithms
    for complex networks. IEEE Trans. Control Netw. Syst. 1 (2014); arXiv:1308.1201.

    Examples
    --------
    >>> import numpy as np
    >>> m = gramian_metrics([0.0, 0.0], np.diag([0.5, 0.3]), inputs=[0, 1], horizon=2)
    >>> round(m.lambda_min, 6), round(m.worst_case_energy, 6)   # W = diag(1.25, 1.09)
    (1.09, 0.917431)
    """
    T = _horizon(horizon)
    loop = _loop(model, A)
    J = as_memory(memory)
    n = loop.n
    B, electrodes = _input_matrix(inputs, n)
    G = _transitions(loop, T, J, G)[:T]
    H = np.matmul(G, B)                                             # G_k B, (T, n, p)
    p = B.shape[1]
    trace = float(np.sum(H * H))
    Ct = H.transpose(0, 2, 1).reshape(T * p, n)                     # C_Tᵀ (any block order)
    R = linalg.qr(Ct, mode="r", check_finite=False)[0] if Ct.shape[0] >= n else Ct
    s = linalg.svdvals(R, check_finite=False)
    s = np.concatenate([s, np.zeros(n - s.size)]) if s.size < n else s[:n]
    smax = float(s[0]) if s.size else 0.0
    tol = smax * max(n, T * p) * _EPS
    rank = int(np.sum(s > tol)) if smax > 0 else 0
    lam = s ** 2
    resolved = rank == n
    lam_min = float(lam[-1])
    if resolved:
        logdet = float(np.sum(np.log(lam)))
        worst, avg = 1.0 / lam_min, float(np.sum(1.0 / lam))
        msg = f"full rank {n}; condition {lam[0] / lam_min:.3g}"
    else:
        logdet = worst = avg = float("nan")
        msg = (f"numerical rank {rank} < n = {n}: the smallest eigenvalues of W_T are below the float64 "
               f"resolution ({tol ** 2:.3g}); worst-case energy >= {1.0 / max(tol ** 2, 1e-300):.3g}")
    lam.setflags(write=False)
    return GramianMetrics(
        inputs=electrodes, horizon=T, memory=J, trace=trace, lambda_max=float(lam[0]), lambda_min=lam_min,
        rank=rank, condition=float(lam[0] / lam_min) if resolved else float("inf"), logdet=logdet,
        worst_case_energy=worst, average_energy=avg,
        energy_lower_bound=1.0 / lam_min if resolved else 1.0 / max(tol ** 2, 1e-300),
        resolved=resolved, eigenvalues=lam, message=msg)


def modal_controllability(model, A=None, *, modes=None) -> np.ndarray:
    """Modal controllability of every electrode, ``φ_i = Σ_j (1 − |z_j|²) |w_{j,i}|²``.

    Gu et al. (2015) weight each mode ``λ_j`` of ``A`` by ``1 − λ_j²`` (fast modes count most)
    and by how strongly electrode ``i`` enters it.  For the fractional network the modes are the
    zeros ``z_j`` of ``det(diag(z(1 − z⁻¹)^α) − A)`` on the principal sheet and ``w_j`` their
    unit **left** null vectors (``w_jᴴ M(z_j) = 0``): by the residue of ``M(z)⁻¹`` at ``z_j``,
    input at electrode ``i`` excites mode ``j`` in proportion to ``w_{j,i}`` (PBH).  For α = 0
    the zeros are the eigenvalues of ``A``; for a symmetric ``A`` the left vectors are its
    orthonormal eigenvectors and ``φ`` is nctpy's ``modal_control(A)`` exactly.  (nctpy uses the
    real Schur vectors for every ``A``, which differ from the eigenvectors when ``A`` is not
    normal; this function keeps the eigen/null-vector definition.)  Unstable zeros
    (``|z_j| > 1``) contribute negatively.  The branch cut's algebraically decaying part of
    the response has no mode and does not enter.

    Parameters
    ----------
    model : DTLFON or array_like
        The network, or ``alpha`` followed by ``A``.
    A : array_like, optional
    modes : FractionalModes, optional
        Precomputed :func:`ecogsteer.core.modes.fractional_modes` of the same network.

    Returns
    -------
    ndarray, shape (n,)

    Raises
    ------
    ControlError
        If the zeros found do not match the count of the argument principle (then the sum would
        silently miss modes); the message says how many were found.

    References
    ----------
    Gu, S. et al. Controllability of structural brain networks. Nat. Commun. 6, 8414 (2015).

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[0.4, 0.1], [0.1, -0.2]])
    >>> lam, V = np.linalg.eigh(A)
    >>> np.allclose(modal_controllability([0.0, 0.0], A), (V ** 2) @ (1 - lam ** 2))
    True
    """
    from .modes import fractional_modes

    if modes is None:
        modes = fractional_modes(model, A)
    if not modes.complete:
        raise ControlError(f"modal controllability needs every zero: {modes.message}")
    weight = 1.0 - np.abs(modes.zeros) ** 2
    return (np.abs(modes.left) ** 2) @ weight


# --------------------------------------------------------------------------- steering energies


def _norms(G, iters: int = 4):
    """Lower bounds of ``‖G_k‖₂`` (power iteration on ``G_kᵀG_k`` from a fixed start), tight to a few %.

    A lower bound keeps the replay-floor test of :func:`steering_energies` a true statement (the
    replay cannot resolve *less* than the floor), at ``O(T n²)`` instead of ``T`` SVDs.
    """
    if not G.size:
        return np.zeros(0)
    v = np.ones((G.shape[0], G.shape[2], 1)) / np.sqrt(G.shape[2])
    nrm = np.zeros(G.shape[0])
    for _ in range(iters):
        y = G @ v
        nrm = np.linalg.norm(y, axis=(1, 2))
        v = G.transpose(0, 2, 1) @ y
        v /= np.maximum(np.linalg.norm(v, axis=(1, 2)), 1e-300)[:, None, None]
    return np.maximum(nrm, np.linalg.norm(G, axis=(1, 2)) / np.sqrt(G.shape[2]))


def _steer_row(network: DTLFON, alpha_d, A_d, x0, xd, T, memory, amplification, rtol) -> dict:
    """One design by :func:`ecogsteer.core.design.steer`, with its energies only where verified."""
    from .design import steer
    from .problem import SteeringProblem

    nan = float("nan")
    try:
        res = steer(SteeringProblem(network, alpha_d, A_d, x0, xd, T, memory))
    except DivergenceError as exc:   # the design or its replay left the float64 range
        return {"design_status": "diverged", "verified": False, "energy_u": nan, "energy_u_tilde": nan,
                "final_error": nan, "final_error_relative": nan, "replay_floor": nan,
                "reachability_rank": -1, "gramian_condition": nan, "note": f"diverged: {exc}"}
    s = res.summary
    scale = max(float(np.linalg.norm(xd)), float(np.linalg.norm(x0)), 1e-300)
    # null when the open-loop replay left the float64 range (steer then reports the feedback law's x)
    final = float("inf") if s["final_error"] is None else float(s["final_error"])
    err = final / scale
    # a float64 replay of the original network cannot resolve errors below the rounding of the
    # inputs amplified by the network's growth: ε · max_k ‖G_k‖₂ · Σ_k ‖B u[k]‖ (a lower bound of it)
    floor = _EPS * amplification * float(np.sum(np.linalg.norm(res.u @ network.B.T, axis=1))) / scale
    reasons = []
    if s["final_error"] is None:  # as the DivergenceError above: the open-loop input overflows the network
        reasons.append("diverged: under the open-loop input the original network leaves the float64 range "
                       "(double-double replay)")
    elif s["status"] not in _REACHED:
        reasons.append(f"design status {s['status']}")
    if not np.isfinite(err) or err > rtol:
        reasons.append(f"replay misses x_d by {err:.2g} (relative) > {rtol:g}")
    if not np.isfinite(floor) or floor > rtol:
        reasons.append(f"the original network amplifies rounding by {amplification:.2g} over the horizon: "
                       f"a float64 replay cannot verify below {floor:.2g}")
    ok = not reasons
    return {
        "design_status": "diverged" if s["final_error"] is None else s["status"],
        "verified": ok,
        "energy_u": float(s["energy_u"]) if ok else nan,
        "energy_u_tilde": float(s["energy_u_tilde"]) if ok else nan,
        "final_error": final if np.isfinite(final) else nan,
        "final_error_relative": err,
        "replay_floor": floor,
        "reachability_rank": int(s["reachability_rank"]),
        "gramian_condition": nan if s.get("gramian_condition") is None else float(s["gramian_condition"]),
        "note": "verified" if ok else "; ".join(reasons),
    }


def _amplification(network: DTLFON, T: int, G=None) -> float:
    # growth of the original network with full memory (the replay in steer is full-memory)
    if G is None:
        try:
            G = transition_matrices(network.loop(), T)
        except DivergenceError:
            return float("inf")          # grows beyond float64 within the horizon
    return float(np.max(_norms(G[: T + 1])))


def steering_energies(model, A=None, *, x0, xd, horizon: int, memory=None, target=None,
                      input_sets=None, rtol: float = VERIFY_RTOL) -> pd.DataFrame:
    """Minimum steering energies for each electrode (or electrode set) as the input.

    For every input set ``S`` the problem ``N(α, A, I[:, S])`` from ``x0`` → ``N(α_d, A_d)``
    and ``x_d`` in ``T`` steps is designed and verified by :func:`ecogsteer.core.design.steer`
    (Theorems 1–4 on the achieved loop, errata 5; with ``target=None`` the network is kept,
    ``α_d = α``, ``A_d = A``, and this is the classical minimum-energy state transfer
    ``‖ũ‖² = bᵀ W_T(S)⁻¹ b``, ``b = x_d − G_T x0``).  With a single electrode Theorem 1 only
    changes that electrode's row of ``A`` (``K = e_iᵀ(A − A_d)``), so the achieved loop keeps
    most of the original network.

    An energy is reported only when it is **verified**: the design status claims the state
    reached (``ok`` or ``parameters_unreachable``), the full-memory replay of the original
    network under the applied ``u`` misses ``x_d`` by at most ``rtol`` (relative to
    ``max(‖x_d‖, ‖x0‖)``), and that replay can resolve ``rtol`` at all: its rounding floor
    ``ε · max_{k<=T} ‖G_k‖₂ · Σ_k ‖B u[k]‖`` (``G_k`` of the original network, the norm bounded
    from below by power iteration) is below
    ``rtol``.  Otherwise ``energy_u`` and ``energy_u_tilde`` are NaN, ``verified`` is False and
    ``note`` says why; nothing else is guessed.

    Parameters
    ----------
    model : DTLFON or array_like
        The original network (its ``B`` is not used), or ``alpha`` followed by ``A``.
    A : array_like, optional
    x0, xd : array_like, shape (n,)
    horizon : int
    memory : None, "full" or int
        Memory ``J`` of the controller and design model (the plant keeps its full memory).
    target : DTLFON or (alpha_d, A_d), optional
        The network to steer into (e.g. the ictal model); default: the network itself.
    input_sets : sequence of sequences of int, optional
        The electrode sets to try; default every single electrode.
    rtol : float

    Returns
    -------
    pandas.DataFrame
        One row per input set: ``inputs`` (e.g. ``"3"`` or ``"1,4"``), ``n_inputs``,
        ``design_status``, ``verified``, ``energy_u`` (Σ‖u‖² of the input applied to the
        original network, the contract's ``energy_u``), ``energy_u_tilde`` (Theorem 4's
        ``‖ũ‖²``), ``final_error``, ``final_error_relative``, ``replay_floor``,
        ``reachability_rank``, ``gramian_condition``, ``note``.

    Notes
    -----
    One design per set (each a few propagations over ``T``), run with one BLAS thread.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[0.5, 0.2], [0.1, 0.3]])
    >>> df = steering_energies([0.0, 0.0], A, x0=[1.0, 0.0], xd=[0.0, 1.0], horizon=4)
    >>> df[["inputs", "verified"]].values.tolist()
    [['0', True], ['1', True]]
    """
    net = _network(model, A)
    n = net.n
    T = _horizon(horizon)
    J = as_memory(memory)
    x0 = _state(x0, n, "x0")
    xd = _state(xd, n, "xd")
    alpha_d, A_d = (net.alpha, net.A) if target is None else _target(target, n)
    sets = [(i,) for i in range(n)] if input_sets is None else [tuple(_electrodes(s, n, "input_sets"))
                                                                  for s in input_sets]
    rows = []
    with blas_limit(1):
        amp = _amplification(net, T)
        for S in sets:
            sub = DTLFON(net.alpha, net.A, np.eye(n)[:, list(S)])
            row = _steer_row(sub, alpha_d, A_d, x0, xd, T, J, amp, rtol)
            rows.append({"inputs": ",".join(map(str, S)), "n_inputs": len(S), **row})
    return pd.DataFrame(rows)


def _state(x, n, name):
    x = np.asarray(x, float)
    if x.shape != (n,):
        raise ControlError(f"{name} must have shape ({n},), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ControlError(f"{name} contains non-finite values")
    return x


# --------------------------------------------------------------------------- actuator selection

_GUARANTEES = {
    "trace": "tr W_T(S) = Σ_{i∈S} tr W_i is modular: greedy selection (the k largest average "
             "controllabilities) is optimal.",
    "logdet": "log det(W_T(S) + εI) is monotone submodular (Summers, Cortesi & Lygeros 2016): greedy "
              "selection attains at least (1 − 1/e) of the optimal gain over the empty set.",
    "lambda_min": "λ_min(W_T(S)) is neither submodular nor supermodular in general: greedy selection has no "
                  "approximation guarantee (Summers et al. 2016); while every candidate set is rank-deficient "
                  "in float64, steps are decided by log det(W_T(S) + εI).",
    "energy": "the minimum energy bᵀ(W_T(S) + εI)⁻¹ b is not supermodular in general (Olshevsky 2018 for the "
              "average energy tr W⁻¹): greedy selection has no approximation guarantee.",
    "energy_target": "with a target network the achieved loop itself depends on S (Theorem 1 changes the rows "
                     "of A at S): the energy has no submodular structure and greedy selection has no guarantee.",
}


@dataclass(frozen=True)
class ActuatorSelection:
    """The electrodes chosen to maximise a Gramian metric or minimise a steering energy.

    Attributes
    ----------
    objective : str
        ``"trace"``, ``"logdet"``, ``"lambda_min"`` or ``"energy"``.
    method : str
        ``"greedy"`` or ``"exhaustive"``.
    chosen : tuple of int
        Greedy: in the order added (so ``chosen[:j]`` is the greedy set of size j).
        Exhaustive: the best set of size k.
    values : ndarray, shape (k,)
        Objective of the selected set of size ``j = 1 … k`` (greedy prefixes, or the exhaustive optima).
        For ``lambda_min``, values below the float64 rounding floor ``n ε λ_max`` are reported as 0.
    best : ndarray or None, shape (k,)
        Exhaustive optimum of each size, when it was computed.
    best_sets : tuple of tuples or None
    gap : ndarray or None, shape (k,)
        How much worse the greedy value is than the best (>= 0), when known.
    eps : float or None
        Regularisation ε of ``logdet``/``lambda_min``/``energy`` (``W_T(S) + εI``).
    guarantee : str
        What submodularity promises for this objective.
    verified : pandas.DataFrame or None
        For ``objective="energy"``: :func:`steering_energies` of the selected sets of size 1 … k
        (the exact, verified energies; the selection itself used the regularised objective).
    """

    objective: str
    method: str
    chosen: tuple
    values: np.ndarray
    best: np.ndarray | None
    best_sets: tuple | None
    gap: np.ndarray | None
    eps: float | None
    guarantee: str
    candidates: tuple
    verified: pd.DataFrame | None = field(default=None, compare=False)

    def table(self) -> pd.DataFrame:
        """One row per size ``k``: the set, its objective, the best known and the gap."""
        k = len(self.values)
        if self.method == "greedy":
            sets = [self.chosen[: j + 1] for j in range(k)]
        else:
            sets = list(self.best_sets)
        df = pd.DataFrame({
            "k": np.arange(1, k + 1),
            "added": [s[-1] for s in sets] if self.method == "greedy" else [None] * k,
            "set": [",".join(map(str, s)) for s in sets],
            self.objective: self.values,
        })
        if self.best is not None:
            df["best"] = self.best
            df["best_set"] = [",".join(map(str, s)) for s in self.best_sets]
            df["gap"] = self.gap
        if self.verified is not None:
            df["energy_u_tilde_verified"] = self.verified["energy_u_tilde"].to_numpy()
            df["energy_u_verified"] = self.verified["energy_u"].to_numpy()
            df["verified"] = self.verified["verified"].to_numpy()
        return df


def select_actuators(model, A=None, *, k: int, horizon: int, memory=None, objective: str = "logdet",
                     x0=None, xd=None, target=None, candidates=None, method: str = "greedy",
                     exhaustive="auto", exhaustive_limit: int = 20_000, eps: float | None = None,
                     verify: bool = True) -> ActuatorSelection:
    """Choose ``k`` input electrodes by greedy (or exhaustive) selection.

    Objectives (maximised, except the energy):

    * ``"trace"``: ``tr W_T(S)`` — modular, greedy is optimal;
    * ``"logdet"``: ``log det(W_T(S) + εI)`` — monotone submodular, greedy within ``1 − 1/e``;
    * ``"lambda_min"``: ``λ_min(W_T(S))`` — no structure, no guarantee;
    * ``"energy"``: minimise ``bᵀ(W_T(S) + εI)⁻¹ b`` with ``b = x_d − G_T x0`` (the minimum
      energy of the transfer ``x0 → x_d`` with the terminal constraint relaxed by ``ε``), or,
      with a ``target`` network, the same on the achieved loop of each set (Theorems 1–4);
      no guarantee.  The selected sets of size 1 … k are then designed and verified exactly by
      :func:`steering_energies` (``verified``).

    The regularisation ``ε`` (default ``EPS_REL · λ_max`` of the network's Gramian with all the
    candidates as inputs) keeps
    the objectives finite on sets whose Gramian is singular in float64 (fewer inputs than the
    state needs), as in Summers et al. (2016).

    Parameters
    ----------
    model : DTLFON, MemoryLoop or array_like
        The network (or ``alpha`` followed by ``A``).
    A : array_like, optional
    k : int
        Number of electrodes.
    horizon : int
    memory : None, "full" or int
    objective : {"logdet", "trace", "lambda_min", "energy"}
    x0, xd : array_like, shape (n,)
        For ``objective="energy"``.
    target : DTLFON or (alpha_d, A_d), optional
        For ``objective="energy"``: steer into this network (e.g. ictal).
    candidates : array_like of int, optional
        Electrodes to choose from (default all).
    method : {"greedy", "exhaustive"}
    exhaustive : {"auto", True, False}
        Also compute the exhaustive optimum of every size ``1 … k`` to report the greedy gap;
        ``"auto"`` does so when it takes at most ``exhaustive_limit`` set evaluations.
    exhaustive_limit : int
    eps : float, optional
    verify : bool
        Design and verify the selected sets (energy objective).

    Returns
    -------
    ActuatorSelection

    Notes
    -----
    Without a target the Gramians are additive, ``W_T(S ∪ {i}) = W_T(S) + W_i``: the ``W_i``
    are formed once from one propagation of the identity (:func:`electrode_gramians`) and every
    greedy step evaluates all candidates by one batched factorisation of ``W_T(S) + W_i (+ εI)``
    — no design is repeated.  With a target each evaluation is a design on the achieved loop of
    that set (``O(k · n)`` propagations).

    References
    ----------
    Summers, T. H., Cortesi, F. L. & Lygeros, J. On submodularity and controllability in complex
    dynamical networks. IEEE Trans. Control Netw. Syst. 3 (2016); arXiv:1404.7665.
    Olshevsky, A. On (non)supermodularity of average control energy. IEEE Trans. Control Netw.
    Syst. (2018); arXiv:1609.08706.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[0.5, 0.3, 0.0], [0.0, 0.2, 0.0], [0.1, 0.0, 0.4]])
    >>> sel = select_actuators([0.0] * 3, A, k=2, horizon=5, objective="trace")
    >>> ac = average_controllability([0.0] * 3, A, horizon=5)
    >>> sorted(sel.chosen) == sorted(np.argsort(ac)[-2:].tolist()), float(sel.gap[-1])
    (True, 0.0)
    """
    if objective not in ("trace", "logdet", "lambda_min", "energy"):
        raise ControlError(f'objective must be "trace", "logdet", "lambda_min" or "energy", got {objective!r}')
    if method not in ("greedy", "exhaustive"):
        raise ControlError(f'method must be "greedy" or "exhaustive", got {method!r}')
    T = _horizon(horizon)
    J = as_memory(memory)
    loop = _loop(model, A)
    n = loop.n
    cand = np.arange(n) if candidates is None else _electrodes(candidates, n, "candidates")
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= cand.size:
        raise ControlError(f"k must be an integer in 1 … {cand.size} (the number of candidates), got {k!r}")
    k = int(k)
    if objective == "energy":
        if x0 is None or xd is None:
            raise ControlError('objective "energy" needs x0 and xd')
        x0 = _state(x0, n, "x0")
        xd = _state(xd, n, "xd")
    elif target is not None:
        raise ControlError(f'a target network is used only with objective "energy", not {objective!r}')

    G = transition_matrices(loop, T, memory=J)
    Wc = electrode_gramians(loop, horizon=T, memory=J, electrodes=cand, G=G)
    lam_max = float(linalg.eigvalsh(Wc.sum(axis=0))[-1])      # the scale of ε (of the network's own Gramian)
    if target is None:
        b = None if objective != "energy" else xd - G[T] @ x0
        evaluate = _additive_objective(objective, Wc, b)
        key = objective
    else:
        if isinstance(model, MemoryLoop):
            raise ControlError("steering into a target needs a network N(alpha, A), not a memory loop")
        alpha_d, A_d = _target(target, n)
        evaluate = _target_energy(_network(model, A), alpha_d, A_d, x0, xd, T, J, cand)
        key = "energy_target"
    del G
    eps = EPS_REL * max(lam_max, 1e-300) if eps is None else float(eps)
    if not eps > 0:
        raise ControlError(f"eps must be positive, got {eps!r}")
    sign = -1.0 if objective == "energy" else 1.0       # scores are maximised

    n_exh = sum(math.comb(cand.size, j) for j in range(1, k + 1))
    do_exh = method == "exhaustive" or (exhaustive is True) or (exhaustive == "auto" and n_exh <= exhaustive_limit)
    if method == "exhaustive" and n_exh > exhaustive_limit:
        raise ControlError(f"exhaustive search over {n_exh} sets exceeds exhaustive_limit = {exhaustive_limit}")
    best = best_sets = None
    if do_exh:
        best, best_sets = _exhaustive(evaluate, cand.size, k, eps, sign)
    if method == "greedy":
        order, values = _greedy(evaluate, cand.size, k, eps, sign)
        chosen = tuple(int(cand[i]) for i in order)
    else:
        values = best
        chosen = tuple(int(cand[i]) for i in best_sets[-1])
    if best is not None:
        best_sets = tuple(tuple(int(cand[i]) for i in s) for s in best_sets)
        gap = np.maximum(sign * (best - values), 0.0)
    else:
        gap = None
    verified = None
    if objective == "energy" and verify:
        sets = [chosen[: j + 1] for j in range(k)] if method == "greedy" else list(best_sets)
        verified = steering_energies(_network(model, A), x0=x0, xd=xd, horizon=T, memory=J, target=target,
                                     input_sets=sets)
    for arr in (values, best, gap):
        if arr is not None:
            arr.setflags(write=False)
    return ActuatorSelection(objective=objective, method=method, chosen=chosen, values=values, best=best,
                             best_sets=best_sets, gap=gap, eps=None if objective == "trace" else eps,
                             guarantee=_GUARANTEES[key], candidates=tuple(int(c) for c in cand),
                             verified=verified)


def _additive_objective(objective, Wc, b):
    """``f(base, adds, eps) -> values``: the objective of ``W_base + W_add`` for a batch of additions.

    ``base`` is the summed Gramian of the current set, ``adds`` (m, n, n) the candidates'
    summed Gramians.  For ``lambda_min`` the value is a pair (λ_min, 0 below the rounding floor
    of the batch; log det) compared lexicographically.
    """
    n = Wc.shape[1]
    eye = np.eye(n)
    if objective == "trace":
        tr = np.trace(Wc, axis1=1, axis2=2)
        return "trace", tr

    def f(W, eps):
        # W: (m, n, n) candidate-set Gramians
        Wr = W + eps * eye
        if objective == "logdet":
            return np.linalg.slogdet(Wr)[1]
        if objective == "lambda_min":
            ev = np.linalg.eigvalsh(W)
            floor = n * _EPS * float(np.max(ev[:, -1]))        # one rounding floor for the whole batch
            return np.where(ev[:, 0] > floor, ev[:, 0], 0.0), np.linalg.slogdet(Wr)[1]
        L = np.linalg.cholesky(Wr)
        y = np.linalg.solve(L, np.broadcast_to(b, (W.shape[0], n))[:, :, None])[:, :, 0]
        return np.sum(y * y, axis=1)
    return "gramian", (Wc, f)


def _target_energy(net, alpha_d, A_d, x0, xd, T, J, cand):
    """Regularised energy ``bᵀ(W + εI)⁻¹b`` of each set on its own achieved loop (Theorem 1–4)."""
    from .steering import achieved_loop

    n = net.n

    def f(sets, eps):
        out = np.empty(len(sets))
        for r, S in enumerate(sets):
            B = np.eye(n)[:, cand[list(S)]]
            loop = achieved_loop(DTLFON(net.alpha, net.A, B), alpha_d, A_d, memory=J)
            X = propagate(loop, np.column_stack([B, x0]), horizon=T, memory=J)
            H, free = X[:-1, :, :-1], X[-1, :, -1]
            L = np.linalg.cholesky(gramian(H) + eps * np.eye(n))
            y = linalg.solve_triangular(L, xd - free, lower=True)
            out[r] = float(y @ y)
        return out
    return "sets", f


def _score(vals, sign):
    if isinstance(vals, tuple):      # (λ_min floored, log det): lexicographic
        return vals
    return (sign * np.asarray(vals),)


def _argbest(scores):
    # lexicographic argmax over the tuple of score arrays; first index on a tie
    idx = np.arange(scores[0].size)
    for s in scores:
        s = s[idx]
        m = np.max(s)
        idx = idx[s >= m - 1e-12 * abs(m)]
    return int(idx[0])


def _values(vals):
    return np.asarray(vals[0] if isinstance(vals, tuple) else vals, float)


def _greedy(evaluate, m, k, eps, sign):
    kind, data = evaluate
    chosen, values = [], []
    if kind == "trace":
        base = 0.0
        for _ in range(k):
            rest = [i for i in range(m) if i not in chosen]
            cand = base + data[rest]
            j = _argbest(_score(cand, sign))
            chosen.append(rest[j])
            base = float(cand[j])
            values.append(base)
        return chosen, np.array(values)
    if kind == "gramian":
        Wc, f = data
        base = np.zeros(Wc.shape[1:])
        for _ in range(k):
            rest = [i for i in range(m) if i not in chosen]
            vals = f(base[None] + Wc[rest], eps)
            j = _argbest(_score(vals, sign))
            chosen.append(rest[j])
            base = base + Wc[rest[j]]
            values.append(float(_values(vals)[j]))
        return chosen, np.array(values)
    f = data
    for _ in range(k):
        rest = [i for i in range(m) if i not in chosen]
        vals = f([tuple(chosen) + (i,) for i in rest], eps)
        j = _argbest(_score(vals, sign))
        chosen.append(rest[j])
        values.append(float(vals[j]))
    return chosen, np.array(values)


_EXH_BATCH = 2048


def _exhaustive(evaluate, m, k, eps, sign):
    kind, data = evaluate
    best, best_sets = [], []
    for j in range(1, k + 1):
        top_val, top_score, top_set = None, None, None
        combos = itertools.combinations(range(m), j)
        while True:
            batch = list(itertools.islice(combos, _EXH_BATCH))
            if not batch:
                break
            idx = np.array(batch)
            if kind == "trace":
                vals = data[idx].sum(axis=1)
            elif kind == "gramian":
                Wc, f = data
                vals = f(Wc[idx].sum(axis=1), eps)
            else:
                vals = data(batch, eps)
            sc = _score(vals, sign)
            r = _argbest(sc)
            cand_score = tuple(s[r] for s in sc)
            if top_score is None or _better(cand_score, top_score):
                top_score, top_val, top_set = cand_score, float(_values(vals)[r]), batch[r]
        best.append(top_val)
        best_sets.append(tuple(top_set))
    return np.array(best), tuple(best_sets)


def _better(a, b):
    for x, y in zip(a, b):
        if x > y + 1e-12 * abs(y):
            return True
        if x < y - 1e-12 * abs(y):
            return False
    return False


# --------------------------------------------------------------------------- time-resolved analysis


@dataclass(frozen=True)
class ControlMap:
    """Per-window network-control metrics through a recording (a channels × time map and curves).

    Attributes
    ----------
    average_controllability : ndarray, shape (W, n)
    horizon : int
        ``T`` in samples (``round(horizon_seconds · sfreq)``).
    horizon_seconds, sfreq : float
    memory : int or None
    inputs : tuple of int
        Electrodes used as inputs for the energies.
    t_start, t_stop : ndarray, shape (W,), or None
    channels : tuple of str
    to_target, from_target : pandas.DataFrame or None
        One row per window (``window`` plus the columns of :func:`steering_energies`): the
        design that steers the window's network and state into the target (ictal) network and
        state, and the one back.  None when no states were given.
    diverged : tuple of int
        Windows whose network grows beyond the float64 range within the horizon: their average
        controllability is ``inf`` (the sum exceeds float64), their designs are ``diverged``.
    """

    average_controllability: np.ndarray
    horizon: int
    horizon_seconds: float
    sfreq: float
    memory: int | None
    inputs: tuple
    t_start: np.ndarray | None
    t_stop: np.ndarray | None
    channels: tuple
    to_target: pd.DataFrame | None = field(default=None, compare=False)
    from_target: pd.DataFrame | None = field(default=None, compare=False)
    diverged: tuple = ()

    @property
    def energy_to_target(self) -> np.ndarray | None:
        """``energy_u`` of each window's design into the target (NaN where not verified)."""
        return None if self.to_target is None else self.to_target["energy_u"].to_numpy()

    @property
    def energy_from_target(self) -> np.ndarray | None:
        """``energy_u`` of each window's design back from the target (NaN where not verified)."""
        return None if self.from_target is None else self.from_target["energy_u"].to_numpy()

    def channel_table(self) -> pd.DataFrame:
        """Tidy table: one row per (window, channel) with its average controllability."""
        W, n = self.average_controllability.shape
        df = pd.DataFrame({
            "window": np.repeat(np.arange(W), n),
            "channel": np.tile(np.asarray(self.channels, object), W),
            "average_controllability": self.average_controllability.ravel(),
        })
        if self.t_start is not None:
            df.insert(1, "t_start", np.repeat(self.t_start, n))
            df.insert(2, "t_stop", np.repeat(self.t_stop, n))
        return df

    def window_table(self) -> pd.DataFrame:
        """Tidy table: one row per window with the energies to and from the target and their status."""
        W = self.average_controllability.shape[0]
        df = pd.DataFrame({"window": np.arange(W)})
        if self.t_start is not None:
            df["t_start"], df["t_stop"] = self.t_start, self.t_stop
        df["average_controllability_mean"] = self.average_controllability.mean(axis=1)
        for name, part in (("to_target", self.to_target), ("from_target", self.from_target)):
            if part is None:
                continue
            for col in ("energy_u", "energy_u_tilde", "verified", "design_status", "final_error_relative", "note"):
                df[f"{col}_{name}"] = part[col].to_numpy()
        return df


def time_resolved_control(alpha, A, *, sfreq: float, horizon_seconds: float, target=None, states=None,
                          target_state=None, memory=None, inputs=None, t_start=None, t_stop=None,
                          channels=None, rtol: float = VERIFY_RTOL, n_jobs: int = 1,
                          progress=None) -> ControlMap:
    """Average controllability and steering energies for every window model of a recording.

    For window ``w`` with model ``N(α_w, A_w)``: the per-electrode average controllability over
    ``T = round(horizon_seconds · sfreq)`` steps (:func:`average_controllability`), and, when
    ``states`` and a ``target`` with ``target_state`` are given, the verified minimum energies
    (:func:`steering_energies` semantics) to steer ``N(α_w, A_w, B)`` from ``states[w]`` into
    the target network and ``target_state``, and from the target back into ``N(α_w, A_w)`` and
    ``states[w]``.  ``B = I[:, inputs]`` (default all electrodes, for which Theorems 1–2 hold
    exactly).  This is the network-control analogue of a neural-fragility heatmap (Li et al.,
    Nat. Neurosci. 2021).

    Parameters
    ----------
    alpha : array_like, shape (W, n)
    A : array_like, shape (W, n, n)
    sfreq : float
        Sampling rate of the models (Hz).
    horizon_seconds : float
    target : DTLFON or (alpha_d, A_d), optional
        E.g. the ictal model.
    states : array_like, shape (W, n), optional
        Each window's state (e.g. ``x_end`` of the estimates).
    target_state : array_like, shape (n,), optional
    memory : None, "full" or int
    inputs : array_like of int, optional
    t_start, t_stop : array_like, shape (W,), optional
    channels : sequence of str, optional
    rtol : float
    n_jobs : int
        Worker processes (windows are split into contiguous chunks; results do not depend on it).
    progress : callable, optional
        Called as ``progress(done, total)`` after each window.

    Returns
    -------
    ControlMap

    Examples
    --------
    >>> import numpy as np
    >>> alpha = np.zeros((3, 2)); A = np.stack([np.diag([0.5, 0.2])] * 3)
    >>> cm = time_resolved_control(alpha, A, sfreq=10.0, horizon_seconds=0.2)
    >>> cm.horizon, cm.average_controllability.shape
    (2, (3, 2))
    """
    al = np.asarray(alpha, float)
    AA = np.asarray(A, float)
    if al.ndim != 2:
        raise ControlError(f"alpha must have shape (W, n), got {al.shape}")
    W, n = al.shape
    if AA.shape != (W, n, n):
        raise ControlError(f"A must have shape ({W}, {n}, {n}), got {AA.shape}")
    if not (np.all(np.isfinite(al)) and np.all(np.isfinite(AA))):
        bad = np.flatnonzero(~(np.isfinite(al).all(axis=1) & np.isfinite(AA).all(axis=(1, 2))))
        raise ControlError(f"window model {int(bad[0])} has non-finite alpha or A")
    sfreq = as_sfreq(sfreq, error=ControlError)
    if not (isinstance(horizon_seconds, (int, float, np.number)) and np.isfinite(horizon_seconds)):
        raise ControlError(f"horizon_seconds must be a number, got {horizon_seconds!r}")
    T = int(round(float(horizon_seconds) * float(sfreq)))
    if T < 1:
        raise ControlError(f"horizon_seconds = {horizon_seconds} s is shorter than one sample at {sfreq} Hz")
    J = as_memory(memory)
    idx = np.arange(n) if inputs is None else _electrodes(inputs, n)
    ch = tuple(str(c) for c in channels) if channels is not None else tuple(f"ch{i}" for i in range(n))
    if len(ch) != n:
        raise ControlError(f"channels has {len(ch)} names, the models have {n} channels")
    t0 = t1 = None
    if t_start is not None or t_stop is not None:
        t0, t1 = np.asarray(t_start, float), np.asarray(t_stop, float)
        if t0.shape != (W,) or t1.shape != (W,):
            raise ControlError(f"t_start and t_stop must have shape ({W},), got {t0.shape}, {t1.shape}")
    energies = states is not None
    X = xd = tgt = None
    if energies:
        if target is None or target_state is None:
            raise ControlError("steering energies need target and target_state together with states")
        X = np.asarray(states, float)
        if X.shape != (W, n) or not np.all(np.isfinite(X)):
            raise ControlError(f"states must be a finite ({W}, {n}) array, got shape {X.shape}")
        xd = _state(target_state, n, "target_state")
        tgt = _target(target, n)
        for w in range(W):
            as_orders(al[w], f"alpha of window {w}")
    elif target_state is not None:
        raise ControlError("target_state was given without states")
    job = {"T": T, "J": J, "idx": idx, "tgt": tgt, "xd": xd, "rtol": rtol}
    n_jobs = max(1, int(n_jobs))
    chunks = np.array_split(np.arange(W), min(n_jobs, W)) if W else []
    results = []
    if n_jobs == 1 or W < 2:
        count = [0]

        def tick():
            count[0] += 1
            progress(count[0], W)

        for c in chunks:
            results.append(_map_chunk(al[c], AA[c], None if X is None else X[c], job, tick if progress else None))
    else:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=len(chunks)) as ex:
            futs = [ex.submit(_map_chunk, al[c], AA[c], None if X is None else X[c], job, None) for c in chunks]
            for i, f in enumerate(futs):
                results.append(f.result())
                if progress:
                    progress(int(sum(c.size for c in chunks[: i + 1])), W)
    ac = np.concatenate([r[0] for r in results]) if results else np.zeros((0, n))
    offsets = np.cumsum([0] + [c.size for c in chunks])
    diverged = tuple(int(offsets[i] + w) for i, r in enumerate(results) for w in r[3])
    to = fr = None
    if energies:
        to = pd.DataFrame([row for r in results for row in r[1]])
        fr = pd.DataFrame([row for r in results for row in r[2]])
        to.insert(0, "window", np.arange(W))
        fr.insert(0, "window", np.arange(W))
    ac.setflags(write=False)
    return ControlMap(average_controllability=ac, horizon=T, horizon_seconds=float(horizon_seconds),
                      sfreq=float(sfreq), memory=J, inputs=tuple(int(i) for i in idx), t_start=t0, t_stop=t1,
                      channels=ch, to_target=to, from_target=fr, diverged=diverged)


def _map_chunk(al, AA, X, job, tick):
    """Worker: average controllability and (optionally) both energies for a chunk of windows."""
    T, J, idx, tgt, xd, rtol = job["T"], job["J"], job["idx"], job["tgt"], job["xd"], job["rtol"]
    n = al.shape[1]
    B = np.eye(n)[:, idx]
    ac = np.empty(al.shape)
    to, fr, diverged = [], [], []
    with blas_limit(1):
        if X is not None:
            target_net = DTLFON(tgt[0], tgt[1], B)
            amp_target = _amplification(target_net, T)
        for w in range(al.shape[0]):
            net = DTLFON(al[w], AA[w], B)
            try:
                G = transition_matrices(net.loop(), T, memory=J)
                ac[w] = np.einsum("kij,kij->j", G[:T], G[:T])
            except DivergenceError:      # Σ‖G_k e_i‖² exceeds float64 within the horizon
                G = None
                ac[w] = np.inf
                diverged.append(w)
            if X is not None:
                amp = _amplification(net, T, G if J is None else None)
                to.append(_steer_row(net, tgt[0], tgt[1], X[w], xd, T, J, amp, rtol))
                fr.append(_steer_row(target_net, al[w], AA[w], xd, X[w], T, J, amp_target, rtol))
            if tick:
                tick()
    return ac, to, fr, diverged
