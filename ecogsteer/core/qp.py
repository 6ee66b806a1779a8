"""The energy-constrained steering problem of Sec. III-E as a sparse QP (Clarabel).

Decision variables, stacked as ``z = [ũ, x, u, c_1 … c_R, d]``:

* ``ũ[k]`` (T×p): input of the design loop (the paper's decision variable);
* ``x[k]`` (T+1 × n): state of the design loop, ``x[0] = x0``, ``x[T] = x_d``;
* ``u[k]`` (T×p): the input actually applied to the original network,
  ``u[k] = ũ[k] − K x[k] − B⁺ d[k]`` (Theorem 3), with
  ``d[k] = Σ_{j=0}^{min(k,J)} D̃_{j+1} x[k−j]``;
* ``c_r[k] = Σ_j diag(ψ(β_r, j+1)) x[k−j]`` for memory terms with a matrix
  ``L_r`` (the achieved loop of errata 5); diagonal terms are written inline.

Dynamics ``x[k+1] = A x[k] + B ũ[k] − Σ_r L_r c_r[k]`` are equality
constraints, so every constraint row is sparse (the memory convolutions give
``O(T² n)`` non-zeros) and no dense ``Tn × Tp`` map is formed.  Bounds
(errata 7): ``|u[k]|_∞ <= u_max`` (the physically meaningful default),
``|ũ[k]|_∞ <= ũ_max`` and ``|x[k]|_∞ <= x_max`` are linear, so the problem is
a convex QP; the objective is ``Σ‖u‖²`` (default) or ``Σ‖ũ‖²`` (the paper's).

:func:`solve_energy_qp` keeps only the variables the problem needs.  With full
memory and only ``u`` in the objective and bounds, the design loop is the
original network's closed loop, so the QP is posed on ``(x, u)`` with the
network's diagonal memory, and condensed on ``u`` (``x = x_free + Φ u``) with
the state bounds added by constraint generation: the Hessian is diagonal and
only the terminal and the violated state-bound rows are dense, instead of the
dense ``Tn × Tn`` block that the memory convolution rows cause in the KKT
factor.  The full form above is kept as the reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg
from scipy.linalg import blas

from .model import MemoryLoop, MemoryTerm, as_loop, as_memory, propagate
from .fractional import causal_convolve, gl_weights
from ._threads import blas_limit

__all__ = ["QPResult", "solve_energy_qp"]


@dataclass(frozen=True)
class QPResult:
    """Solution of the energy-constrained QP."""

    status: str               # "solved", "infeasible" or the solver's status text
    feasible: bool
    u_tilde: np.ndarray | None  # (T, p)
    u: np.ndarray | None        # (T, p), the applied input predicted on the design loop
    x: np.ndarray | None        # (T+1, n), the design-loop trajectory
    objective: float | None
    iterations: int
    solve_time: float
    message: str
    formulation: str = ""        # "condensed" (interior point), "condensed-matrix-free", "condensed-clarabel", "sparse" or "full"
    certificate: dict | None = None  # matrix-free path: duality gap, dual bound, double-double checks


class _Rows:
    """Accumulate sparse constraint rows as COO triplets."""

    def __init__(self, n_vars):
        self.n_vars = n_vars
        self.r, self.c, self.v, self.b = [], [], [], []
        self.m = 0

    def add(self, rows, cols, vals):
        self.r.append(np.asarray(rows).ravel())
        self.c.append(np.asarray(cols).ravel())
        self.v.append(np.broadcast_to(np.asarray(vals, float), np.shape(rows)).ravel())

    def new(self, count, rhs):
        start = self.m
        self.m += count
        self.b.append(np.broadcast_to(np.asarray(rhs, float), (count,)).ravel())
        return start

    def matrix(self):
        import scipy.sparse as sp  # lazily: only the QP needs it (an import of ~0.2 s for every steer)

        r = np.concatenate(self.r) if self.r else np.zeros(0, int)
        c = np.concatenate(self.c) if self.c else np.zeros(0, int)
        v = np.concatenate(self.v) if self.v else np.zeros(0)
        A = sp.csc_matrix((v, (r, c)), shape=(self.m, self.n_vars))
        return A, (np.concatenate(self.b) if self.b else np.zeros(0))


def _conv_rows(rows: _Rows, row0, out_idx, x_idx, w, J, T, n):
    """Rows ``out[k] − Σ_{j<=min(k,J)} w[j] ∘ x[k−j] = 0`` for k < T (w: (L, n))."""
    k = np.arange(T)
    rows.add(row0 + k[:, None] * n + np.arange(n), out_idx[k], 1.0)
    L = w.shape[0]
    for j in range(min(T, L if J is None else min(L, J + 1))):
        kk = np.arange(j, T)
        vals = -np.broadcast_to(w[j], (kk.size, n))
        rows.add(row0 + kk[:, None] * n + np.arange(n), x_idx[kk - j], vals)


def _dynamics_rows(eq: _Rows, loop: MemoryLoop, xs, vs, J, T, n, lifted):
    """Rows ``x[k+1] − A x[k] − B v[k] + Σ_r L_r c_r[k] = 0`` (and the rows defining ``c_r``)."""
    r = eq.new(T * n, 0.0)
    kk = np.arange(T)
    eq.add(r + kk[:, None] * n + np.arange(n), xs[1:], 1.0)
    Ar, Ac = np.nonzero(loop.A)
    eq.add(r + kk[:, None] * n + Ar, xs[:T][:, Ac], -loop.A[Ar, Ac])
    Br, Bc = np.nonzero(loop.B)
    eq.add(r + kk[:, None] * n + Br, vs[:, Bc], -loop.B[Br, Bc])
    for t, cvar in zip(loop.terms, lifted):
        mem = J if t.memory is None else (t.memory if J is None else min(J, t.memory))
        w = gl_weights(t.order, T + 1)[1:]
        if cvar is None:
            for j in range(T if mem is None else min(T, mem + 1)):
                kj = np.arange(j, T)
                eq.add(r + kj[:, None] * n + np.arange(n), xs[kj - j], np.broadcast_to(w[j], (kj.size, n)))
        else:
            Lr, Lc = np.nonzero(t.L)
            eq.add(r + kk[:, None] * n + Lr, cvar[:, Lc], t.L[Lr, Lc])
            r2 = eq.new(T * n, 0.0)
            _conv_rows(eq, r2, cvar, xs, w, mem, T, n)


def _plant_loop(loop: MemoryLoop, K, Bp, alpha, alpha_d, J):
    """The original network ``N(α, A, B)`` when ``loop`` is its achieved loop under ``K``, else None.

    With full memory the design loop is exactly the closed loop of the original
    network under the Theorem-3 law (errata 5): ``A_eff = A − BK`` and
    ``M_j = D^α_{j+1} + P_B D̃_{j+1}``, ``P_B = B B⁺``.  Every trajectory
    ``(x, ũ)`` of the loop is the trajectory ``(x, u)`` of the network with
    ``u = ũ − K x − B⁺ d``, so the QP can be posed on ``(x, u)`` with the
    network's diagonal memory only.  Checked on the first lags of the kernels.
    """
    if J is not None or any(t.memory is not None for t in loop.terms):
        return None
    n = loop.n
    lags = 8
    wa = gl_weights(alpha, lags + 2)[1:]
    wd = gl_weights(alpha_d, lags + 2)[1:]
    want = np.zeros((lags + 1, n, n))
    idx = np.arange(n)
    want[:, idx, idx] = wa
    want += (loop.B @ Bp)[None] * (wd - wa)[:, None, :]
    if not np.allclose(loop.kernels(lags + 1), want, rtol=1e-12, atol=1e-14):
        return None
    return MemoryLoop(loop.A + loop.B @ np.asarray(K, float), loop.B, (MemoryTerm(None, alpha),))


def _law_offset(x, K, Bp, alpha, alpha_d, J, T):
    """``ũ − u = K x[k] + B⁺ d[k]``, ``d[k] = Σ_{j<=min(k,J)} D̃_{j+1} x[k−j]`` (Theorem 3)."""
    n_terms = T if J is None else min(T, J + 1)
    Dt = gl_weights(alpha_d, n_terms + 1)[1:] - gl_weights(alpha, n_terms + 1)[1:]
    return causal_convolve(x[:T], Dt) @ Bp.T + x[:T] @ K.T


def _clarabel_settings(verbose):
    import clarabel

    settings = clarabel.DefaultSettings()
    settings.verbose = verbose
    settings.max_iter = 200
    return settings


_MAX_ROUNDS = 30


def _solve_condensed_clarabel(plant: MemoryLoop, x0, xd, T, u_max, x_max, verbose):
    """The ``(x, u)`` QP condensed on ``u`` with the state bounds added as they are violated.

    ``x[k] = x_free[k] + Σ_{j<k} H_{k−1−j} u[j]`` (``H_k = G_k B`` of the
    network), so the objective ``Σ‖u‖²`` has a diagonal Hessian and only the
    terminal equality and the state-bound rows are dense.  Constraint
    generation: solve with the state bounds of a working set (initially
    none), simulate, add every bound ``|x_i[k]| <= x_max`` that is violated,
    repeat.  Each subproblem relaxes the full QP, so the first solution that
    violates no bound is its exact minimiser, and an infeasible subproblem
    proves the full QP infeasible.  Returns ``None`` when the rounds run out
    or the solver fails (the caller then uses the sparse formulation).
    """
    import clarabel

    n, p = plant.n, plant.p
    H = propagate(plant, plant.B, horizon=T - 1)                 # (T, n, p)
    xf = propagate(plant, x0, horizon=T)                          # (T+1, n)

    def rows(ks, idx):
        # dense rows of x_i[k] − x_free_i[k] in u: block j is H_{k−1−j}[i, :]
        R = np.zeros((len(ks), T * p))
        for r, (k, i) in enumerate(zip(ks, idx)):
            R[r, : k * p] = H[k - 1 :: -1, i, :].ravel()
        return R

    import scipy.sparse as sp

    R_T = rows([T] * n, range(n))
    eye = sp.identity(T * p, format="csc")
    P = sp.csc_matrix(2.0 * eye)
    q = np.zeros(T * p)
    work_k, work_i, work_s = [], [], []   # state bounds in the working set: s·x_i[k] <= x_max
    if x_max is not None and (np.abs(x0).max() > x_max or np.abs(xd).max() > x_max):
        return "infeasible", None, 0, 0.0
    iterations, solve_time = 0, 0.0
    for _ in range(_MAX_ROUNDS):
        blocks, rhs = [sp.csc_matrix(R_T)], [xd - xf[T]]
        if u_max is not None:
            blocks += [eye, -eye]
            rhs += [np.full(T * p, u_max)] * 2
        if work_k:
            S = np.asarray(work_s, float)[:, None]
            blocks.append(sp.csc_matrix(S * rows(work_k, work_i)))
            rhs.append(x_max - np.asarray(work_s) * xf[work_k, work_i])
        A = sp.vstack(blocks).tocsc()
        b = np.concatenate(rhs)
        cones = [clarabel.ZeroConeT(n)]
        if A.shape[0] > n:
            cones.append(clarabel.NonnegativeConeT(A.shape[0] - n))
        sol = clarabel.DefaultSolver(P, q, A, b, cones, _clarabel_settings(verbose)).solve()
        iterations += int(sol.iterations)
        solve_time += float(sol.solve_time)
        if sol.status in (clarabel.SolverStatus.PrimalInfeasible, clarabel.SolverStatus.AlmostPrimalInfeasible):
            return "infeasible", None, iterations, solve_time
        if sol.status not in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
            return None
        u = np.asarray(sol.x).reshape(T, p)
        if x_max is None:
            break
        x = propagate(plant, x0, u @ plant.B.T)
        over = np.abs(x[1:T]) > x_max * (1 + 1e-9)
        seen = set(zip(work_k, work_i))
        new = [(k + 1, i) for k, i in zip(*np.nonzero(over)) if (k + 1, i) not in seen]
        if not new:
            break
        for k, i in new:
            work_k.append(k)
            work_i.append(i)
            work_s.append(float(np.sign(x[k, i])))
    else:
        return None
    return "solved", u, iterations, solve_time


#: Largest number of rounds of the state-bound working set, and of terminal refinement.
_MAX_REFINE = 4


def _interior_point(E, e, G, h, box, tol=1e-11, max_iter=100):
    """``min ‖v‖²`` s.t. ``E v = e``, ``G v <= h``, ``|v|_∞ <= box`` (``box`` None: no bound).

    Mehrotra predictor–corrector primal–dual interior point.  The Hessian and
    the box are diagonal, so each Newton step reduces to one dense Cholesky
    factorisation of ``[E; G] D⁻¹ [E; G]ᵀ + diag(0, Z_G⁻¹ S_G)`` (``m × m``,
    ``m`` = terminal plus working-set rows), formed by one BLAS ``syrk`` over
    the ``N`` inputs: ``O(m² N)`` per iteration, no sparse factorisation of the
    dense rows.  Returns ``(status, v, iterations)``: ``"solved"`` when the
    scaled primal and dual residuals and the complementarity are below ``tol``,
    else ``"stalled"``; also the multipliers ``z`` and slacks ``s`` of the
    inequality rows ``[I; −I; G]`` (a row is active where ``z > s``).
    """
    me, N = E.shape
    mg = 0 if G is None else G.shape[0]
    A = np.vstack([E, G]) if mg else E
    nb = N if box is not None else 0
    f = np.concatenate([np.full(2 * nb, box if box is not None else 0.0), h if mg else np.zeros(0)])
    mi = f.size
    v = E.T @ linalg.solve(E @ E.T, e, assume_a="pos")
    if box is not None:
        v = np.clip(v, -0.5 * box, 0.5 * box)
    y = np.zeros(me)
    s = np.maximum(f - _ineq(v, G, nb), 1.0)
    z = np.ones(mi)
    scale_p = 1.0 + float(np.abs(e).max())

    def step_to_boundary(x, dx):
        neg = dx < 0
        return min(1.0, float(np.min(-x[neg] / dx[neg]))) if np.any(neg) else 1.0

    for it in range(1, max_iter + 1):
        rd = 2.0 * v + E.T @ y + _ineq_t(z, G, nb, N)
        re = E @ v - e
        ri = _ineq(v, G, nb) + s - f
        mu = float(s @ z) / mi if mi else 0.0
        pres = max(float(np.abs(re).max()), float(np.abs(ri).max()) if mi else 0.0) / scale_p
        if pres <= tol and float(np.abs(rd).max()) / (1.0 + float(np.abs(v).max())) <= tol and mu <= tol:
            return "solved", v, it - 1, z, s
        sig = z / s
        D = np.full(N, 2.0)
        if nb:
            D += sig[:N] + sig[N:2 * N]
        Ad = A / np.sqrt(D)
        S = blas.dsyrk(1.0, Ad.T, trans=1, lower=0)            # (A D⁻¹ Aᵀ), upper triangle
        S = np.triu(S) + np.triu(S, 1).T
        if mg:
            S[me:, me:] += np.diag(1.0 / sig[2 * nb:])
        S[np.diag_indices_from(S)] *= 1.0 + 1e-14
        try:
            cf = linalg.cho_factor(S, lower=False, check_finite=False)
        except linalg.LinAlgError:
            return "stalled", v, it, z, s

        kkt = (rd, re, ri, s, z, sig, D, A, cf, nb, mg, me, N)
        dv, dy, dz, ds = _newton(kkt, s * z)
        a_aff = min(step_to_boundary(s, ds), step_to_boundary(z, dz))
        sigma = (float((s + a_aff * ds) @ (z + a_aff * dz)) / mi / mu) ** 3 if mi else 0.0
        dv, dy, dz, ds = _newton(kkt, s * z + ds * dz - sigma * mu)
        a = 0.99 * min(step_to_boundary(s, ds), step_to_boundary(z, dz))
        v += a * dv
        y += a * dy
        z += a * dz
        s += a * ds
        if not (np.all(np.isfinite(v)) and float(np.abs(v).max()) < 1e150):
            return "stalled", v, it, z, s
    return "stalled", v, max_iter, z, s


def _newton(kkt, rc):
    """The Newton step of :func:`_interior_point` for the complementarity target ``s∘z = rc``.

    ``ds``, ``dz`` and ``dv`` are eliminated in turn; the box rows are diagonal,
    the dense rows go through the Cholesky factor ``cf`` of the Schur complement.
    """
    rd, re, ri, s, z, sig, D, A, cf, nb, mg, me, N = kkt
    rho = -rd.copy()
    if nb:
        rho -= (sig[:N] * ri[:N] - rc[:N] / s[:N]) - (sig[N:2 * N] * ri[N:2 * N] - rc[N:2 * N] / s[N:2 * N])
    rl = -re if not mg else np.concatenate([-re, -ri[2 * nb:] + rc[2 * nb:] / z[2 * nb:]])
    lam = linalg.cho_solve(cf, A @ (rho / D) - rl, check_finite=False)
    dv = (rho - A.T @ lam) / D
    parts = []
    if nb:
        parts += [sig[:N] * (dv + ri[:N]) - rc[:N] / s[:N],
                  sig[N:2 * N] * (ri[N:2 * N] - dv) - rc[N:2 * N] / s[N:2 * N]]
    if mg:
        parts.append(lam[me:])
    dz = np.concatenate(parts) if parts else np.zeros(0)
    return dv, lam[:me], dz, -(rc + s * dz) / z


def _ineq(v, G, nb):
    # F v for the inequality rows [I; −I; G] (box first)
    parts = [v, -v] if nb else []
    if G is not None and G.shape[0]:
        parts.append(G @ v)
    return np.concatenate(parts) if parts else np.zeros(0)


def _ineq_t(z, G, nb, N):
    out = (z[:N] - z[N:2 * N]) if nb else np.zeros(N)
    if G is not None and G.shape[0]:
        out = out + G.T @ z[2 * nb:]
    return out


def _polish_terminal(plant, x0, xd, u, u_max, E, to_e, z, sl, G, N):
    """Put ``x[T]`` on ``x_d`` by corrections of the inputs off their bounds; returns ``(u, x)``.

    The interior point meets ``E v = e`` to its tolerance relative to ``e``;
    along a direction in which the network grows by ``ρ^T`` that is a miss
    ``ρ^T`` times larger in ``x[T]``, and a float64 simulation of ``u`` on such
    a network is itself off by ``~ε ρ^T |u|``.  So the trajectory is the
    simulation ``x`` of ``u`` *plus* simulations ``δx`` of small corrections
    ``δu`` (each per-step consistent with the network to rounding, and ``δx``
    has rounding ``~ε ρ^T |δu|`` only):
    ``δu = A_Fᵀ (A_F A_Fᵀ)⁻¹ [e(miss); 0]`` on the inputs off their bounds (``e(·)``: the
    terminal rows' coordinates of a change of ``x[T]``, see :func:`_terminal_rows`)
    (inputs at a bound — multiplier above slack — are set on it exactly), with
    ``A_F`` the orthonormal terminal rows and the active state-bound rows
    restricted to them, so active state bounds keep their value.
    """
    T, p = u.shape
    flat = u.ravel().copy()
    free = np.ones(N, bool)
    mg_off = 0
    if u_max is not None:
        up, lo = z[:N] > sl[:N], z[N:2 * N] > sl[N:2 * N]
        flat = np.clip(flat, -u_max, u_max)
        flat[up], flat[lo] = u_max, -u_max
        free = ~(up | lo)
        mg_off = 2 * N
    Ga = None
    if G is not None and G.shape[0]:
        act = z[mg_off:] > sl[mg_off:]
        if np.any(act):
            Ga = G[act] / np.linalg.norm(G[act], axis=1, keepdims=True)
    n = E.shape[0]
    x = propagate(plant, x0, flat.reshape(T, p) @ plant.B.T)
    cf = None
    for _ in range(3 * _MAX_REFINE):
        miss = xd - x[-1]
        if np.linalg.norm(miss) <= 4 * np.finfo(float).eps * max(np.linalg.norm(xd), np.abs(x).max()):
            break
        if cf is None:
            A = E[:, free] if Ga is None else np.vstack([E[:, free], Ga[:, free]])
            try:
                cf = linalg.cho_factor(A @ A.T, check_finite=False)
            except linalg.LinAlgError:
                break
        rhs = np.zeros(A.shape[0])
        rhs[:n] = to_e(miss)
        du = np.zeros(N)
        du[free] = A.T @ linalg.cho_solve(cf, rhs, check_finite=False)
        if u_max is not None:
            out = np.abs(flat + du) > u_max
            if np.any(out):              # these inputs reach their bound: they join the active set
                flat[out] = np.sign(flat[out] + du[out]) * u_max
                free &= ~out
                cf = None
                x = propagate(plant, x0, flat.reshape(T, p) @ plant.B.T)
                continue
        dx = propagate(plant, np.zeros_like(x0), du.reshape(T, p) @ plant.B.T)
        if not np.linalg.norm(xd - x[-1] - dx[-1]) < np.linalg.norm(miss):
            break
        flat += du
        x = x + dx
    return flat.reshape(T, p), x


#: Networks whose free response grows by more than this over the horizon get their terminal rows
#: from the pre-stabilised design (float64 rows resolve only ~ε × growth of them).
_TERMINAL_GROWTH = 1e4
#: Beyond this growth even the float64 SVD of C_T misplaces its growing directions (error ε σ_1/σ_j,
#: ~1e-4 at 1e24): the condensed form is not used and the sparse (lifted) formulation solves the QP.
_CONDENSED_MAX_GROWTH = 1e16


def _terminal_rows(plant, H, x0, xd, T, amp=None):
    """``(E, e, e(·))`` with ``x[T] = x_d ⟺ E u = e``, ``E`` orthonormal rows spanning ``range(C_Tᵀ)``.

    For a network that does not grow much, ``E = R⁻ᵀ C_T`` with ``R`` the
    Cholesky factor of ``W_T`` when ``κ(W_T) <= 1e8`` (orthonormal to
    ``O(ε κ(W_T))``; any well-conditioned rows with the same span state the same
    equality), else from a thin QR of ``C_Tᵀ`` (``C_T = V S E``,
    ``e = S⁻¹ Vᵀ (x_d − G_T x0)``).  For one that grows by
    more than :data:`_TERMINAL_GROWTH` over the horizon, the float64 ``C_T``
    has rows ``~ρ^T`` whose other directions are at its rounding level
    (``ε ρ^T``; with ``B = I`` and ``ρ^T = 1e12`` about half of the singular
    values, all ``>= 1``, fall below it).  The row space is then assembled from
    what each computation resolves, with ``C_T = V S Uᵀ`` the float64 SVD:

    * the growing directions (``σ_j >= √(σ_1 σ_n)``): ``u_j`` from that SVD
      (accurate to ``ε σ_1/σ_j``);
    * the others: ``C_T⁺ v_j``, minimum-norm inputs to unit targets, computed
      through stable maps by the pre-stabilised design
      (:class:`~ecogsteer.core.reachability._Prestabilised` with ``ũ = u``, one
      block PCG) — in those coordinates a *growing* target would need an input
      as large as the growth and lose its digits to cancellation;
    * the right-hand side from ``u* = C_T⁺ (x_d − G_T x0)``, the minimum-norm
      input itself, by the same stable design (its trajectory stays moderate).

    ``E`` is the orthonormal basis of their span, ``e = E u*`` and
    ``e(m) = E (Σ_big u_j σ_j⁻¹ v_jᵀ m + Σ_other C_T⁺ v_j v_jᵀ m)``.
    ``None`` when ``x_d`` is not reachable.
    """
    from .feedback import stabilising_gain
    from .model import DTLFON
    from .reachability import _gramian_chunked, _Prestabilised, _range_basis, _transposed_C
    from .verify import amplification

    n, p = plant.n, plant.p
    N = T * p
    eps = np.finfo(float).eps
    if amp is None:
        amp = float(np.max(amplification(plant, T)[0]))
    if amp > _CONDENSED_MAX_GROWTH:
        return "too unstable"
    if amp > _TERMINAL_GROWTH and len(plant.terms) == 1:
        net = DTLFON(plant.terms[0].order, plant.A, plant.B)
        gain = stabilising_gain(net.alpha, net.A, net.B)
        if gain.found:
            Ct = _transposed_C(H)
            Q, R = linalg.qr(Ct, mode="economic", check_finite=False)
            del Ct
            Ur, S, Vt = linalg.svd(R, check_finite=False)                      # C_T = (Vt.T) S (Q Ur)ᵀ
            big = S >= np.sqrt(S[0] * S[-1])        # growing directions: the float64 SVD resolves them
            design = _Prestabilised(net, T, gain.L, x0=x0)
            YS = design.solve(Vt[~big].T)[3].reshape(N, -1)                    # C_T⁺ v_j, the others
            UD = Q @ Ur[:, big]                                                 # C_T⁺ v_j σ_j = u_j
            del Q
            u_star = design.solve(np.asarray(xd, float)[:, None], np.asarray(x0, float)[:, None],
                                  design.free0)[3].reshape(N)
            E, Rb = linalg.qr(np.hstack([UD, YS]), mode="economic", check_finite=False)
            d = np.abs(np.diag(Rb))
            if design.r < n or d.min() <= N * eps * d.max():
                return None
            E = np.ascontiguousarray(E.T)
            ED, ES, VD, VS, SD = E @ UD, E @ YS, Vt[big], Vt[~big], S[big]
            return E, E @ u_star, lambda m: ED @ ((VD @ m) / SD) + ES @ (VS @ m)
    b = xd - propagate(plant, x0, horizon=T)[-1]
    W = _gramian_chunked(H)
    try:
        R = linalg.cholesky(W, lower=False, check_finite=False)
        sv = linalg.svd(R, compute_uv=False, check_finite=False)
        well = sv[-1] > 0 and (sv[0] / sv[-1]) ** 2 <= 1e8
    except linalg.LinAlgError:
        well = False
    if well:
        # W_T = RᵀR: the rows R⁻ᵀ C_T are orthonormal to O(ε κ(W_T)) and state the same equality
        E = np.ascontiguousarray(linalg.solve_triangular(R, _transposed_C(H).T, trans=1, check_finite=False))

        def to_e(m):
            return linalg.solve_triangular(R, m, trans=1, check_finite=False)

        return E, to_e(b), to_e
    Ct = _transposed_C(H)
    Q, R, _ = _range_basis(H, Ct)
    U, S, Vt = linalg.svd(R, check_finite=False)
    r = int(np.sum(S > max(n, N) * eps * S[0])) if S[0] > 0 else 0
    E = np.ascontiguousarray((Q @ U[:, :r]).T)
    if r < n and np.linalg.norm(b - Vt[:r].T @ (Vt[:r] @ b)) > 1e-9 * max(np.linalg.norm(b), 1.0):
        return None
    return E, (Vt[:r] @ b) / S[:r], lambda m: (Vt[:r] @ m) / S[:r]


def _solve_condensed(plant: MemoryLoop, x0, xd, T, u_max, x_max, verbose, matrix_free="auto"):
    """The ``(x, u)`` QP condensed on ``u`` and solved by :func:`_interior_point` (issue 9).

    Same problem as :func:`_solve_condensed_clarabel` — ``min Σ‖u‖²`` with
    ``x[k] = x_free[k] + Σ_{j<k} H_{k−1−j} u[j]`` (``H_k = G_k B`` of the
    network), ``x[T] = x_d``, ``|u| <= u_max``, ``|x| <= x_max`` — but:

    * the terminal rows ``C_T u = b`` are replaced by equivalent orthonormal
      rows ``E u = e`` (:func:`_terminal_rows`), so that a network that grows
      over the horizon (its rows ``~ρ^T`` and nearly parallel) does not make the
      equality ill conditioned;
    * the interior point exploits the structure (diagonal Hessian and box, few
      dense rows): ``O(m² T p)`` per iteration instead of a sparse
      factorisation with ``n`` dense rows (Clarabel: 55 s and 2.8 GB at
      ``n = p = 128, T = 1000`` with an input bound alone);
    * state bounds by constraint generation as before (every violated bound,
      each round's solution the exact minimiser of a relaxation); rows already
      in the working set that the trajectory still violates (rounding of an
      unstable network) are tightened by the violation;
    * ``x[T]`` is put on ``x_d`` by :func:`_polish_terminal`;
    * dispatch (issue 21): when the state bounds of the working set would exceed
      :data:`_DENSE_MAX_ENTRIES` stored numbers or :data:`_DENSE_MAX_WORK` multiply-adds per
      iteration (``m T p`` and ``m² T p`` for ``m`` dense rows), and the network grows by at most
      :data:`_TERMINAL_GROWTH` over the horizon, the problem goes to the matrix-free solver
      (:func:`ecogsteer.core.qp_matrix_free.solve_matrix_free`), warm-started with the terminal
      multipliers of the last round.  ``matrix_free="always"`` takes it at once (with ``x_max``).

    The returned ``u`` and its trajectory ``x`` form a consistent nominal pair
    (each step exact to rounding) with ``x[T] = x_d``: on an unstable network
    ``x`` is what the tracking law of :mod:`ecogsteer.core.feedback` follows; the
    open-loop ``u`` itself is then only as accurate as ``ε × amplification``
    allows.  Returns ``(status, u, iterations, seconds, x)``, or the result of
    :func:`_solve_condensed_clarabel` when the interior point stalls, or
    ``None`` (the caller then uses the sparse formulation).
    """

    with blas_limit(1):   # small products and one-off BLAS-3: one thread
        return _solve_condensed_work(plant, x0, xd, T, u_max, x_max, verbose, matrix_free)


#: The dense working set of state bounds stays below this many stored numbers (rows × T p, 256 MB) …
_DENSE_MAX_ENTRIES = 1 << 25
#: … and this many multiply-adds per interior-point iteration (m² T p; ~0.3 s on one core);
#: beyond either, a network that grows by at most _TERMINAL_GROWTH goes to the matrix-free solver.
_DENSE_MAX_WORK = 2e9


def _dense_too_big(m, N):
    return m * N > _DENSE_MAX_ENTRIES or float(m) * m * N > _DENSE_MAX_WORK


def _solve_condensed_work(plant, x0, xd, T, u_max, x_max, verbose, matrix_free="auto"):
    import time as _time

    t0 = _time.perf_counter()
    p = plant.p
    H = propagate(plant, plant.B, horizon=T - 1)                 # (T, n, p)
    xf = propagate(plant, x0, horizon=T)                          # (T+1, n)
    if x_max is not None and (np.abs(x0).max() > x_max or np.abs(xd).max() > x_max):
        return "infeasible", None, 0, 0.0
    N = T * p
    from .verify import amplification

    amp = float(np.max(amplification(plant, T)[0]))
    terminal = _terminal_rows(plant, H, x0, xd, T, amp=amp)
    if terminal is None:
        return "infeasible", None, 0, _time.perf_counter() - t0
    if isinstance(terminal, str):
        return None
    E, e, to_e = terminal
    free_ok = x_max is not None and amp <= _TERMINAL_GROWTH
    if matrix_free == "always":
        if not free_ok:
            raise ValueError("the matrix-free QP needs x_max and a network that grows by at most "
                             f"{_TERMINAL_GROWTH:g} over the horizon (it grows by {amp:.3g})")
        return _matrix_free(plant, x0, xd, T, u_max, x_max, terminal, H, None, t0, verbose)

    def rows(ks, idx):
        # dense rows of x_i[k] − x_free_i[k] in u: block j is H_{k−1−j}[i, :]
        out = np.zeros((len(ks), N))
        for q, (k, i) in enumerate(zip(ks, idx)):
            out[q, : k * p] = H[k - 1 :: -1, i, :].ravel()
        return out

    scale = u_max if u_max is not None else max(float(np.abs(E.T @ e).max()), 1e-300)
    box = None if u_max is None else 1.0
    work_k, work_i, work_s, work_h = [], [], [], []   # s·x_i[k] <= h (h = x_max, tightened if needed)
    iterations = 0
    u = None
    for _ in range(_MAX_ROUNDS):
        G = hv = None
        if work_k:
            G = np.asarray(work_s)[:, None] * rows(work_k, work_i)
            hv = (np.asarray(work_h) - np.asarray(work_s) * xf[work_k, work_i]) / scale
        status, v, its, z, sl = _interior_point(E, e / scale, G, hv, box)
        iterations += its
        if status != "solved":
            # no certificate from the interior point (typically an infeasible problem):
            # Clarabel on the condensed problem certifies it, or solves it
            return _solve_condensed_clarabel(plant, x0, xd, T, u_max, x_max, verbose)
        u, x = _polish_terminal(plant, x0, xd, (v * scale).reshape(T, p), u_max, E, to_e, z, sl, G, N)
        if verbose:
            print(f"round: {its} iterations, |x[T] - x_d| = {np.linalg.norm(xd - x[T]):.3g}, "
                  f"working set {len(work_k)}")
        if x_max is None:
            break
        over = np.abs(x[1:T]) > x_max * (1 + 1e-9)
        if not np.any(over):
            break
        seen = {(k, i): q for q, (k, i) in enumerate(zip(work_k, work_i))}
        grown = len(work_k) + sum((k + 1, i) not in seen for k, i in zip(*np.nonzero(over)))
        if free_ok and _dense_too_big(grown, N):
            # the dense rows would be too many: hand over, warm-started with the terminal multipliers
            # of this round (stationarity on the free inputs: Eᵀν = −2u there)
            free = np.ones(N, bool) if u_max is None else np.abs(u.ravel()) < u_max
            nu0 = -2.0 * (E @ np.where(free, u.ravel(), 0.0))
            if verbose:
                print(f"working set of {grown} state bounds: matrix-free solver")
            return _matrix_free(plant, x0, xd, T, u_max, x_max, terminal, H, nu0, t0, verbose,
                                iterations, f"{grown} state bounds of the dense working set")
        for k, i in zip(*np.nonzero(over)):
            if (k + 1, i) in seen:                     # rounding of the rows: tighten
                work_h[seen[(k + 1, i)]] -= abs(x[k + 1, i]) - x_max
            else:
                work_k.append(k + 1)
                work_i.append(i)
                work_s.append(float(np.sign(x[k + 1, i])))
                work_h.append(x_max)
    else:
        return None
    return "solved", u, iterations, _time.perf_counter() - t0, x


def _matrix_free(plant, x0, xd, T, u_max, x_max, terminal, H, nu0, t0, verbose, iterations=0, why=""):
    """Run :func:`ecogsteer.core.qp_matrix_free.solve_matrix_free`; the tuple of :func:`_solve_condensed`."""
    import time as _time

    from .qp_matrix_free import solve_matrix_free

    r = solve_matrix_free(plant, x0, xd, T, u_max, x_max, terminal, H, nu0=nu0, verbose=verbose)
    cert = {"status": r.status, "relative_gap": r.gap, "lower_bound": r.lower_bound,
            "verified_error": r.verified_error, "bound_excess": r.bound_excess,
            "iterations": r.iterations, "cg_steps": r.cg_steps, "dense_rounds_iterations": iterations,
            "reason": why or "formulation='matrix-free'"}
    info = {"formulation": "condensed-matrix-free", "message": r.message, "certificate": cert}
    return r.status, r.u, iterations + r.iterations, _time.perf_counter() - t0, r.x, info


def solve_energy_qp(loop: MemoryLoop, x0, xd, horizon: int, *, K, Bp, alpha, alpha_d,
                    memory=None, u_max=None, u_tilde_max=None, x_max=None,
                    objective: str = "u", verbose: bool = False) -> QPResult:
    """Solve the energy-constrained terminal steering problem (Sec. III-E, errata 7).

    Parameters
    ----------
    loop : MemoryLoop
        The design loop (achieved loop, truncated at ``memory``).
    x0, xd : array_like, shape (n,)
    horizon : int
    K : ndarray (p, n)
        Feedback gain of the Theorem-3 law.
    Bp : ndarray (p, n)
        ``B⁺``.
    alpha, alpha_d : array_like (n,)
        Orders of the original and target networks (``D̃ = D^{α_d} − D^α``).
    memory : None or int
        Memory ``J`` of the controller and the design loop.
    u_max, u_tilde_max, x_max : float, optional
        Infinity-norm bounds.
    objective : {"u", "u_tilde"}

    Returns
    -------
    QPResult

    Notes
    -----
    The variables kept are the fewest that state the problem exactly: when
    only ``u`` enters (objective ``"u"``, no bound on ``ũ``) and the memory is
    full, the QP is posed on ``(x, u)`` with the original network's dynamics
    (one diagonal memory convolution, see :func:`_plant_loop`); when only ``ũ``
    enters, on ``(x, ũ)`` with the design loop's.  The other input follows
    from the Theorem-3 law afterwards.  Otherwise all of ``[ũ, x, u, c, d]``
    are variables (the general form of the module docstring).

    With state bounds that bind on many ``(k, i)`` (a dense working set beyond 256 MB or
    ``2e9`` multiply-adds per iteration) on a network that grows by at most ``1e4``, the condensed
    problem is solved matrix-free (:mod:`ecogsteer.core.qp_matrix_free`, issue 21): the result's
    ``formulation`` is ``"condensed-matrix-free"``, its ``status`` ``"solved"`` only with a
    certified duality gap and a double-double replay within the bounds (``certificate``).
    """
    loop = as_loop(loop, name="loop")
    return _solve(loop, x0, xd, horizon, K=K, Bp=Bp, alpha=alpha, alpha_d=alpha_d, memory=memory,
                  u_max=u_max, u_tilde_max=u_tilde_max, x_max=x_max, objective=objective,
                  verbose=verbose)


def _solve(loop, x0, xd, horizon, *, K, Bp, alpha, alpha_d, memory, u_max, u_tilde_max, x_max,
           objective, verbose, formulation="auto"):
    # formulation: "auto" (fewest variables; condensed on u when possible, matrix-free when the dense
    # state-bound rows would be too many), "matrix-free" (the condensed problem by the matrix-free
    # solver), "sparse" (fewest variables, never condensed) or "full" (every variable: the reference)
    import clarabel

    J = as_memory(memory)
    T, n, p = int(horizon), loop.n, loop.p
    x0 = np.asarray(x0, float)
    xd = np.asarray(xd, float)
    K = np.asarray(K, float)
    Bp = np.asarray(Bp, float)
    need_u = objective == "u" or u_max is not None
    need_ut = objective == "u_tilde" or u_tilde_max is not None
    plant = None
    reduced = formulation in ("auto", "sparse", "condensed-clarabel", "matrix-free")
    if reduced and not need_ut:
        plant = _plant_loop(loop, K, Bp, alpha, alpha_d, J)
    reduced_ut = reduced and not need_u
    if formulation == "matrix-free" and plant is None:
        raise ValueError("formulation='matrix-free' needs the condensed form: full memory and only u in the "
                         "objective and bounds")
    if plant is not None and formulation in ("auto", "condensed-clarabel", "matrix-free"):
        if formulation == "condensed-clarabel":
            out = _solve_condensed_clarabel(plant, x0, xd, T, u_max, x_max, verbose)
        else:
            out = _solve_condensed(plant, x0, xd, T, u_max, x_max, verbose,
                                   "always" if formulation == "matrix-free" else "auto")
        if out is not None:
            status, u, iterations, solve_time = out[:4]
            info = out[5] if len(out) > 5 else {}
            if status == "infeasible":
                return QPResult("infeasible", False, None, None, None, None, iterations, solve_time,
                                info.get("message", "the constraints admit no solution (Clarabel certified "
                                         "primal infeasibility of a relaxation)"),
                                info.get("formulation", ""), info.get("certificate"))
            if status not in ("solved", "feasible"):      # "stalled" (matrix-free): nothing shown
                return QPResult(status, False, None, None, None, None, iterations, solve_time,
                                info.get("message", f"the QP solver stopped with status {status}"),
                                info.get("formulation", ""), info.get("certificate"))
            # the condensed interior point returns its trajectory: the float64 simulation of u plus
            # simulated corrections (see _polish_terminal), consistent with the network step by step
            x = out[4] if len(out) > 4 else propagate(plant, x0, u @ plant.B.T)
            how = ("by the condensed interior point" if formulation == "auto" else "by Clarabel")
            form = info.get("formulation", "condensed" if len(out) > 4 else "condensed-clarabel")
            return QPResult(status, True, u + _law_offset(x, K, Bp, alpha, alpha_d, J, T), u, x,
                            float(np.sum(u ** 2)), iterations, solve_time,
                            info.get("message", f"QP solved {how} in {iterations} iterations"),
                            form, info.get("certificate"))
    # variable layout
    off = 0
    ut = us = ds = None
    if plant is None:
        ut = np.arange(off, off + T * p).reshape(T, p); off += T * p
    xs = np.arange(off, off + (T + 1) * n).reshape(T + 1, n); off += (T + 1) * n
    if plant is not None or not reduced_ut:
        us = np.arange(off, off + T * p).reshape(T, p); off += T * p
    dyn = plant if plant is not None else loop
    lifted = []
    for t in dyn.terms:
        if t.L is not None:
            lifted.append(np.arange(off, off + T * n).reshape(T, n)); off += T * n
        else:
            lifted.append(None)
    if plant is None and not reduced_ut:
        ds = np.arange(off, off + T * n).reshape(T, n); off += T * n
    nv = off

    eq = _Rows(nv)
    # x[0] = x0, x[T] = xd
    r = eq.new(n, x0); eq.add(r + np.arange(n), xs[0], 1.0)
    r = eq.new(n, xd); eq.add(r + np.arange(n), xs[T], 1.0)
    _dynamics_rows(eq, dyn, xs, us if plant is not None else ut, J, T, n, lifted)
    if ds is not None:
        # compensation d[k] = Σ_j D̃_{j+1} x[k−j]
        Dt = gl_weights(alpha_d, T + 1)[1:] - gl_weights(alpha, T + 1)[1:]
        r = eq.new(T * n, 0.0)
        _conv_rows(eq, r, ds, xs, Dt, J, T, n)
        # applied input: u[k] − ũ[k] + K x[k] + B⁺ d[k] = 0
        r = eq.new(T * p, 0.0)
        kk = np.arange(T)
        rowsP = r + kk[:, None] * p
        eq.add(rowsP + np.arange(p), us, 1.0)
        eq.add(rowsP + np.arange(p), ut, -1.0)
        Kr, Kc = np.nonzero(K)
        eq.add(rowsP + Kr, xs[:T][:, Kc], K[Kr, Kc])
        Pr, Pc = np.nonzero(np.abs(Bp) > 1e-15)
        eq.add(rowsP + Pr, ds[:, Pc], Bp[Pr, Pc])
    A_eq, b_eq = eq.matrix()

    ineq = _Rows(nv)
    for idx, bound in ((us, u_max), (ut, u_tilde_max), (xs, x_max)):
        if bound is None:
            continue
        flat = idx.ravel()
        r = ineq.new(flat.size, bound); ineq.add(r + np.arange(flat.size), flat, 1.0)
        r = ineq.new(flat.size, bound); ineq.add(r + np.arange(flat.size), flat, -1.0)
    A_in, b_in = ineq.matrix()

    import scipy.sparse as sp

    obj_idx = (us if objective == "u" else ut).ravel()
    P = sp.csc_matrix((np.full(obj_idx.size, 2.0), (obj_idx, obj_idx)), shape=(nv, nv))
    q = np.zeros(nv)
    A_all = sp.vstack([A_eq, A_in]).tocsc()
    b_all = np.concatenate([b_eq, b_in])
    cones = [clarabel.ZeroConeT(A_eq.shape[0])]
    if A_in.shape[0]:
        cones.append(clarabel.NonnegativeConeT(A_in.shape[0]))
    sol = clarabel.DefaultSolver(P, q, A_all, b_all, cones, _clarabel_settings(verbose)).solve()
    status = str(sol.status)
    infeasible = sol.status in (clarabel.SolverStatus.PrimalInfeasible,
                                clarabel.SolverStatus.AlmostPrimalInfeasible)
    solved = sol.status in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
    if not solved:
        msg = ("the constraints admit no solution (Clarabel certified primal infeasibility)"
               if infeasible else f"the QP solver stopped with status {status}")
        return QPResult("infeasible" if infeasible else status, False, None, None, None, None,
                        int(sol.iterations), float(sol.solve_time), msg)
    z = np.asarray(sol.x)
    x = z[xs]
    if ut is None or us is None:
        comp = _law_offset(x, K, Bp, alpha, alpha_d, J, T)
        u_tilde = z[us] + comp if ut is None else z[ut]
        u = z[ut] - comp if us is None else z[us]
    else:
        u_tilde, u = z[ut], z[us]
    return QPResult("solved", True, u_tilde, u, x, float(sol.obj_val), int(sol.iterations),
                    float(sol.solve_time), f"QP solved by Clarabel in {sol.iterations} iterations",
                    "full" if formulation == "full" else "sparse")
