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
import scipy.sparse as sp

from .model import MemoryLoop, MemoryTerm, as_memory, propagate
from .fractional import causal_convolve, gl_weights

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


def _solve_condensed(plant: MemoryLoop, x0, xd, T, u_max, x_max, verbose):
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
    """
    return _solve(loop, x0, xd, horizon, K=K, Bp=Bp, alpha=alpha, alpha_d=alpha_d, memory=memory,
                  u_max=u_max, u_tilde_max=u_tilde_max, x_max=x_max, objective=objective,
                  verbose=verbose)


def _solve(loop, x0, xd, horizon, *, K, Bp, alpha, alpha_d, memory, u_max, u_tilde_max, x_max,
           objective, verbose, formulation="auto"):
    # formulation: "auto" (fewest variables; condensed on u when possible), "sparse" (fewest
    # variables, never condensed) or "full" (every variable: the reference)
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
    reduced = formulation in ("auto", "sparse")
    if reduced and not need_ut:
        plant = _plant_loop(loop, K, Bp, alpha, alpha_d, J)
    reduced_ut = reduced and not need_u
    if plant is not None and formulation == "auto":
        out = _solve_condensed(plant, x0, xd, T, u_max, x_max, verbose)
        if out is not None:
            status, u, iterations, solve_time = out
            if status == "infeasible":
                return QPResult("infeasible", False, None, None, None, None, iterations, solve_time,
                                "the constraints admit no solution (Clarabel certified primal "
                                "infeasibility of a relaxation)")
            x = propagate(plant, x0, u @ plant.B.T)
            return QPResult("solved", True, u + _law_offset(x, K, Bp, alpha, alpha_d, J, T), u, x,
                            float(np.sum(u ** 2)), iterations, solve_time,
                            f"QP solved by Clarabel in {iterations} iterations")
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
                    float(sol.solve_time), f"QP solved by Clarabel in {sol.iterations} iterations")
