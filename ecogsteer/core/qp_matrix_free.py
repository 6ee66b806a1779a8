"""The energy QP with input and state bounds, matrix-free, with a certificate (issue 21).

The condensed problem of :mod:`ecogsteer.core.qp` (Sec. III-E, errata 7), on the original network
``N(α, A, B)`` with full memory:

    min Σ_k ‖u[k]‖²  s.t.  x = x_free + G u,  x[T] = x_d,  |u[k]|_∞ <= u_max,  |x[k]|_∞ <= x_max (0 < k < T),

with ``(G u)[k] = Σ_{j<k} G_{k−1−j} B u[j]`` (Theorem 4; ``G_k`` the block-Toeplitz transition
matrices).  The dense path of :mod:`ecogsteer.core.qp` keeps every state bound it adds as a dense row
of ``T p`` numbers and factors their ``m × m`` Schur complement, ``O(m T p)`` memory and ``O(m² T p)``
work per iteration; here no row of ``G`` is formed.  ``G v`` and ``Gᵀ y`` are FFT convolutions with
the spectra of the impulse blocks ``H_k = G_k B`` (:func:`network_operators`), and the terminal rows
``E = Te C_T`` are applied through the last state of ``G v`` (``C_T v = (G v)[T]``).

Algorithm
---------
1. Dual ascent.  The Lagrange dual of the state bounds and the terminal rows, the input box kept in
   the inner problem.  For multipliers ``λ`` of the states ``x[1 … T−1]`` and ``ν`` of the
   orthonormal terminal rows ``E u = e`` (:func:`ecogsteer.core.qp._terminal_rows`), with
   ``g = Gᵀλ + Eᵀν``:

       u(λ, ν) = clip(−g/2, −u_max, u_max),
       d(λ, ν) = ‖u‖² + gᵀu + λᵀ x_free − x_max ‖λ‖₁ − νᵀ e      (concave),

   ``∇_λ d = x(u)``, ``∇_ν d = E u − e``; the prox of ``x_max ‖λ‖₁`` is soft thresholding.  FISTA
   (Beck & Teboulle 2009) with the gradient restart of O'Donoghue & Candès (2015), in the Jacobi
   metric of the squared row norms of ``G`` scaled by a power iteration so that the ascent is
   1-smooth.  One iteration is one product with ``G`` and one with ``Gᵀ`` (about 40–70 ms at
   ``n = p = 128, T = 1000`` on this machine) and ``O(T (n + p))`` memory.
2. Active-set steps.  From the signs of ``λ`` and the clipped inputs, primal–dual active-set
   steps (Hintermüller, Ito & Kunisch 2002) solve the equality-constrained QP of the current sets by
   CG (one product with ``G`` and one with ``Gᵀ`` per CG step; single-precision spectra while the
   sets move and CG stops at 1e-5, double once they settle) and update the sets; unchanged sets
   are a KKT point.  Tried at iteration :data:`_PDAS_FIRST`, then at doubling counts.

Termination certificate
-----------------------
Every :data:`_CHECK_EVERY` iterations, and after active-set steps, the input ``u(λ, ν)`` is made feasible — the terminal rows by
:func:`ecogsteer.core.qp._polish_terminal` on the inputs off their bounds (the dual runs with the
state bound tightened by :data:`_TIGHTEN`, so that this small correction keeps ``|x| <= x_max``) —
and the answer is accepted when

* its relative duality gap ``(‖u‖² − d(λ, ν)) / ‖u‖² <= gap_tol`` (weak duality: ``d`` is a lower
  bound on the optimum for *any* ``λ, ν``, so this bounds the suboptimality, and because the
  objective is 2-strongly convex, ``‖u − u*‖₂ <= √(‖u‖² − d)``);
* a double-double replay (:func:`ecogsteer.core.verify.verify`) of ``u`` on the network reaches
  ``x_d`` to the tolerance and keeps every verified state within ``x_max``, and ``|u| <= u_max``.

Primal infeasibility is certified when ``d(λ, ν) > T p u_max²``, the largest energy of any input in
the box.  Otherwise, when the iterations run out, the status says what was and was not shown.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .model import MemoryLoop, propagate
from .verify import verify

__all__ = ["MatrixFreeResult", "solve_matrix_free", "network_operators"]

#: Relative tightening of the state bound inside the dual iteration (room for the terminal polish).
_TIGHTEN = 1e-9
#: Default relative duality gap accepted (the objective within 1e-7, u within ~3e-4 relative).
_GAP_TOL = 1e-7
#: Iterations between two attempts at a certificate.
_CHECK_EVERY = 10
#: Power iterations for ‖G‖ (started from a seeded random input); the step keeps a 10 % margin.
_POWER_ITERATIONS = 12
_POWER_MARGIN = 1.1
#: Iterations before the solver stops with what it has shown (4–7 s per 100 at n = p = 128, T = 1000).
_MAX_ITER = 2000
#: Active-set completion: first tried at this iteration (it settles at once when few bounds bind),
#: then at the second (on the arcs case of bench_qp that try needed 1700 CG steps instead of 2600 at
#: iteration 40) and at doubling counts after it; at most this many
#: set updates per try and CG steps per update; CG relative residual once the sets settle, and before.
_PDAS_FIRST = 20
_PDAS_SECOND = 160
_PDAS_STEPS = 10
_PDAS_CG = 300
_PDAS_RTOL = 1e-12
_PDAS_RTOL_LOOSE = 1e-5


@dataclass(frozen=True)
class MatrixFreeResult:
    """Outcome of :func:`solve_matrix_free`.

    ``status``: ``"solved"`` (gap certified, bounds and ``x[T]`` verified in double-double),
    ``"feasible"`` (bounds and ``x[T]`` verified, the gap above ``gap_tol`` when the iterations ran
    out), ``"infeasible"`` (certified by the dual bound) or ``"stalled"`` (nothing shown).
    """

    status: str
    u: np.ndarray | None        # (T, p)
    x: np.ndarray | None        # (T+1, n), float64 trajectory of u (the polished one)
    objective: float | None
    lower_bound: float          # best dual value d(λ, ν) (a certified lower bound on the optimum)
    gap: float                  # relative duality gap of the answer (inf without a feasible point)
    verified_error: float | None  # double-double relative ‖x[T] − x_d‖
    bound_excess: float | None    # largest verified max(|x|/x_max, |u|/u_max) − 1 (<= 0: inside)
    iterations: int
    seconds: float
    message: str
    cg_steps: int = 0           # CG steps of the active-set solves (one product with G and Gᵀ each)


def network_operators(H):
    """``(G·, Gᵀ·)`` of the condensed QP from the impulse blocks ``H_k = G_k B`` (Theorem 4).

    ``forward(u)`` (``u`` of shape ``(T, p)``) is ``x[1 … T]`` of the zero-start network,
    ``x[k] = Σ_{j<k} H_{k−1−j} u[j]``; ``adjoint(y)`` (``y`` of shape ``(T, n)``, ``y[k−1]``
    weighing ``x[k]``) is ``v[j] = Σ_{k>j} H_{k−1−j}ᵀ y[k−1]``.  Both are FFT convolutions with the
    spectra of ``H`` (:class:`~ecogsteer.core.reachability._BlockToeplitz`): one batched
    ``n × p`` product per frequency, ``16 (T + 1) n p`` bytes for the spectra.
    """
    from .reachability import _BlockToeplitz

    op = _BlockToeplitz(H)

    def forward(u):
        return op(u[:, :, None])[:, :, 0]

    def adjoint(y):
        return op.T_(y[:, :, None])[:, :, 0]

    return forward, adjoint


def single_operators(H):
    """``(G·, Gᵀ·)`` as :func:`network_operators` with single-precision spectra (relative error ~1e-7).

    Half the memory traffic of the batched products; used only by the loose CG solves of the
    active-set steps (relative residual 1e-5), never for a certificate.
    """
    from scipy import fft as sp_fft

    T = H.shape[0]
    N = sp_fft.next_fast_len(2 * T, real=True)
    mh = sp_fft.rfft(H, N, axis=0).astype(np.complex64)              # (F, n, p)

    def forward(u):
        vh = sp_fft.rfft(u.astype(np.float32), N, axis=0)[:, :, None]
        return sp_fft.irfft(np.matmul(mh, vh)[:, :, 0], N, axis=0)[:T].astype(float)

    def adjoint(y):
        yh = np.conj(sp_fft.rfft(y.astype(np.float32), N, axis=0))[:, None, :]
        return sp_fft.irfft(np.conj(np.matmul(yh, mh)[:, 0, :]), N, axis=0)[:T].astype(float)

    return forward, adjoint


def _soft(a, c):
    return np.sign(a) * np.maximum(np.abs(a) - c, 0.0)


def solve_matrix_free(plant: MemoryLoop, x0, xd, T: int, u_max, x_max, terminal, H, *, nu0=None,
                      gap_tol: float = _GAP_TOL, tolerance: float = 1e-8, max_iter: int = _MAX_ITER,
                      verbose: bool = False) -> MatrixFreeResult:
    """Solve the condensed energy QP with state bounds without forming a row of ``G``.

    Parameters
    ----------
    plant : MemoryLoop
        The original network's own loop (one diagonal memory term, full memory) that grows by at
        most ``1e4`` over the horizon (the float64 products are then accurate).
    x0, xd : ndarray (n,)
    T : int
    u_max : float or None
        Bound on ``|u[k]|_∞``.
    x_max : float
        Bound on ``|x[k]|_∞``, ``0 < k < T``.
    terminal : tuple (E, e, to_e)
        Terminal rows from :func:`ecogsteer.core.qp._terminal_rows`: ``x[T] = x_d ⟺ E u = e``
        with ``E = to_e(C_T)`` of orthonormal rows (``E`` itself only serves the polish).
    H : ndarray (T, n, p)
        Impulse blocks ``H_k = G_k B`` (:func:`~ecogsteer.core.reachability.impulse_blocks`).
    nu0 : ndarray, optional
        Warm start of the terminal multipliers (e.g. ``−2 E u`` of the solution without state bounds).
    gap_tol : float
        Relative duality gap accepted.
    tolerance : float
        Relative terminal tolerance of the double-double replay.
    max_iter : int

    Returns
    -------
    MatrixFreeResult

    Notes
    -----
    The dual ascent is FISTA (Beck & Teboulle 2009) with the gradient restart of O'Donoghue &
    Candès (2015); the dual, the certificate and the cost are in the module docstring.
    """
    t0 = time.perf_counter()
    n, p = plant.n, plant.p
    N = T * p
    to_e = terminal[2]
    forward, adjoint = network_operators(H)
    xf = propagate(plant, x0, horizon=T)
    xfs = xf[1:T]
    X, Xt = float(x_max), float(x_max) * (1.0 - _TIGHTEN)
    U = None if u_max is None else float(u_max)

    def box(v):
        return v if U is None else np.clip(v, -U, U)

    # E u − e = Te (C_T u − b) and Eᵀν = C_Tᵀ Teᵀ ν with Te = to_e(I), b = x_d − x_free[T]: both come
    # from the products with G (C_T u is the last state of G u), E itself is not multiplied
    Te = np.asarray(to_e(np.eye(n)))
    b = xd - xf[T]
    eb = Te @ b

    def dual_input(lam, nu, adjoint=adjoint):
        y = np.empty((T, n))
        y[: T - 1] = lam
        y[T - 1] = Te.T @ nu
        return adjoint(y)

    single = []                          # single-precision products for the loose CG solves, made once

    # Jacobi metric for λ: the squared norms of the rows of G, ‖g_(k,i)‖² = Σ_{t<k} ‖H_t[i, :]‖², and the
    # scale that makes the ascent 1-smooth in it, ‖P^½ G‖², by power iteration on Gᵀ P G (seeded)
    P = 1.0 / np.maximum(np.cumsum(np.einsum("tij,tij->ti", H, H), axis=0)[: T - 1], 1e-300)
    v = np.random.default_rng(0).normal(size=(T, p))
    zero_nu = np.zeros(Te.shape[0])
    sig2 = 0.0
    for _ in range(_POWER_ITERATIONS):
        v /= np.linalg.norm(v)
        w = dual_input(P * forward(v)[: T - 1], zero_nu)
        sig2 = float(np.vdot(v, w))
        v = w
    step_l = P / (_POWER_MARGIN * max(sig2, 1e-300))
    step_n = 1.0 / _POWER_MARGIN          # ‖E‖ = 1

    lam = np.zeros((T - 1, n))
    nu = zero_nu.copy() if nu0 is None else np.asarray(nu0, float).copy()
    g = dual_input(lam, nu)              # Gᵀλ + Eᵀν at (λ, ν)
    lam_o, nu_o, g_o = lam, nu, g
    theta = 1.0
    d_best = -np.inf
    energy_cap = np.inf if U is None else N * U * U
    it = 0

    def certify(lam, nu, g, final):
        """(status, fields) of the input of (λ, ν) made feasible, or None."""
        nonlocal d_best
        u = box(-0.5 * g)
        d = float(np.vdot(u, u) + np.vdot(g, u) + np.vdot(lam, xfs) - X * np.abs(lam).sum() - nu @ eb)
        d_best = max(d_best, d)
        if d_best > energy_cap * (1.0 + 1e-9):
            return "infeasible", None
        x = xf.copy()
        x[1:] += forward(u)
        obj = float(np.vdot(u, u))
        excess = float(np.abs(x[1:T]).max()) / X - 1.0
        pre_gap = (obj - d) / max(obj, 1e-300)
        if verbose:
            print(f"matrix-free QP it {it}: dual {d:.10g}, energy {obj:.10g}, gap {pre_gap:.2e}, "
                  f"state excess {excess:.2e}, |x[T] - x_d| {np.linalg.norm(x[T] - xd):.2e}")
        if not final and (excess > 0.5 * _TIGHTEN or pre_gap > gap_tol):
            return None
        up, xp = _feasible(plant, x0, xd, u, U, terminal, N)
        obj = float(np.vdot(up, up))
        gap = (obj - d_best) / max(obj, 1e-300)
        if not (final or (float(np.abs(xp[1:T]).max()) <= X and gap <= gap_tol)):
            return None
        ver = verify(plant, x0, up, xd, tolerance=tolerance)
        excess = float(np.abs(ver.x[1:T]).max()) / X - 1.0
        if U is not None:
            excess = max(excess, float(np.abs(up).max()) / U - 1.0)
        ok = ver.reached and excess <= 0.0
        if not (ok or final):
            return None
        status = ("solved" if gap <= gap_tol else "feasible") if ok else "stalled"
        return status, (up, xp, obj, gap, float(ver.relative_error), excess)

    def active_set(lam, nu, g):
        """Primal–dual active-set steps from the sets of (λ, ν); ``(λ, ν, g)`` at a KKT point, or None.

        With the active states ``A`` (``x = ±x_max``), inputs ``Bs`` (``u = ±u_max``) and the
        others ``F``, the KKT point of the equality-constrained QP has ``u_F = −g_F/2`` and
        ``½ M_A Π_F M_Aᵀ y = r`` for ``y = (λ_A, ν)``, ``M_A`` the rows of ``G`` on ``A`` and the
        terminal rows: solved by CG, one product with ``G`` and one with ``Gᵀ`` per step.  The sets
        are then updated by the rule of Hintermüller, Ito & Kunisch (2002): drop the rows whose
        multiplier has the wrong sign, add the bounds that are violated; unchanged sets mean KKT.
        The try is abandoned when an update changes more than the one before (the dual iterate was
        too far for the sets to settle).
        """
        from scipy.sparse.linalg import LinearOperator, cg

        sA = np.sign(lam)
        u = box(-0.5 * g)
        sB = np.zeros((T, p)) if U is None else np.where(u >= U, 1.0, np.where(u <= -U, -1.0, 0.0))
        rtol = _PDAS_RTOL_LOOSE             # loose while the sets move, tight once they settle
        last = np.inf
        for _ in range(_PDAS_STEPS + 1):
            A, F = sA != 0, sB == 0
            kA = int(A.sum())
            uB = sB * (0.0 if U is None else U)
            xB = forward(uB)
            r = np.concatenate([(xfs + xB[: T - 1] - sA * Xt)[A], Te @ (xB[T - 1] - b)])

            if rtol > _PDAS_RTOL and not single:
                single.extend(single_operators(H))
            fw, ad = single if rtol > _PDAS_RTOL else (forward, adjoint)

            def op(yv, A=A, F=F, kA=kA, fw=fw, ad=ad):
                ll = np.zeros((T - 1, n))
                ll[A] = yv[:kA]
                xv = fw(np.where(F, 0.5 * dual_input(ll, yv[kA:], ad), 0.0))
                return np.concatenate([xv[: T - 1][A], Te @ xv[T - 1]])

            steps = [0]

            def count(_, steps=steps):
                steps[0] += 1

            # Jacobi preconditioner: ½ ‖g_(k,i)‖² for a state row (all inputs counted), ½ for a terminal row
            jac = np.concatenate([2.0 * P[A], np.full(nu.size, 2.0)])
            y, _ = cg(LinearOperator((r.size, r.size), matvec=op, dtype=float), r,
                      x0=np.concatenate([lam[A], nu]), rtol=rtol, maxiter=_PDAS_CG if rtol > _PDAS_RTOL else 2 * _PDAS_CG, callback=count,
                      M=LinearOperator((r.size, r.size), matvec=lambda v, jac=jac: jac * v, dtype=float))
            cg_steps[0] += steps[0]
            lam = np.zeros((T - 1, n))
            lam[A] = y[:kA]
            nu = y[kA:]
            g = dual_input(lam, nu)
            u = np.where(F, -0.5 * g, uB)
            x = xfs + forward(u)[: T - 1]
            keepA = A & (sA * lam > 0)
            nA = np.where(keepA, sA, np.where(~A & (x > X), 1.0, np.where(~A & (x < -X), -1.0, 0.0)))
            if U is None:
                nB = sB
            else:
                keepB = ~F & (-(2.0 * u + g) * sB > 0)
                nB = np.where(keepB, sB, np.where(F & (u > U), 1.0, np.where(F & (u < -U), -1.0, 0.0)))
            if verbose:
                print(f"  active set: {kA} states, {int((~F).sum())} inputs, {steps[0]} CG steps; changes "
                      f"{int((nA != sA).sum())} states, {int((nB != sB).sum())} inputs")
            changes = int((nA != sA).sum() + (nB != sB).sum())
            if rtol <= _PDAS_RTOL:
                return lam, nu, g                 # the accurate solve on settled sets: certify() decides
            if not changes:
                rtol = _PDAS_RTOL                 # settled: solve the same sets accurately
                continue
            if changes > last:
                return None                       # the sets move more and more: back to the dual ascent
            last = changes
            sA, sB = nA, nB
        return None

    out = None
    next_pdas = _PDAS_FIRST
    cg_steps = [0]
    for it in range(1, max_iter + 1):
        theta_new = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * theta * theta))
        beta = (theta - 1.0) / theta_new
        wl = lam + beta * (lam - lam_o)
        wn = nu + beta * (nu - nu_o)
        gw = g + beta * (g - g_o)
        uw = box(-0.5 * gw)
        xw = forward(uw)
        lam_n = _soft(wl + step_l * (xfs + xw[: T - 1]), step_l * Xt)
        nu_n = wn + step_n * (Te @ (xw[T - 1] - b))
        # gradient restart: the step goes against the momentum
        if np.vdot(lam_n - wl, lam_n - lam) + np.vdot(nu_n - wn, nu_n - nu) < 0:
            theta_new = 1.0
        lam_o, nu_o, g_o = lam, nu, g
        lam, nu = lam_n, nu_n
        g = dual_input(lam, nu)
        theta = theta_new
        if it % _CHECK_EVERY == 0 or it == max_iter:
            out = certify(lam, nu, g, it == max_iter)
            if out is not None:
                break
            if it >= next_pdas:
                # the sets of the dual iterate, completed by active-set steps (exact when they settle)
                next_pdas = max(2 * it, _PDAS_SECOND)
                kkt = active_set(lam, nu, g)
                if kkt is not None:
                    out = certify(*kkt, False)
                    if out is not None:
                        break
    seconds = time.perf_counter() - t0
    status, fields = out if out is not None else ("stalled", None)
    if status == "infeasible":
        return MatrixFreeResult("infeasible", None, None, None, d_best, np.inf, None, None, it, seconds,
                                f"the constraints admit no solution: a dual bound {d_best:.6g} exceeds "
                                f"{energy_cap:.6g}, the largest energy of any input within u_max (weak duality)",
                                cg_steps[0])
    if fields is None:
        return MatrixFreeResult("stalled", None, None, None, d_best, np.inf, None, None, it, seconds,
                                f"the matrix-free QP found no feasible point in {it} iterations (best dual "
                                f"bound {d_best:.6g}): neither a solution nor infeasibility was shown", cg_steps[0])
    up, xp, obj, gap, err, excess = fields
    verified = (f"double-double replay: x[T] misses x_d by {err:.2g} relative, "
                f"largest verified |x|/x_max, |u|/u_max − 1 = {excess:.2g}")
    bound = np.sqrt(max(obj - d_best, 0.0))
    if status == "stalled":
        msg = (f"the matrix-free QP stopped after {it} iterations without a verified feasible point "
               f"(relative gap {gap:.2g}; {verified})")
        return MatrixFreeResult("stalled", None, None, None, d_best, gap, err, excess, it, seconds, msg,
                                cg_steps[0])
    what = "solved" if status == "solved" else "stopped at a feasible point, not certified optimal,"
    msg = (f"QP {what} matrix-free ({it} dual iterations, {cg_steps[0]} active-set CG steps): relative "
           f"duality gap {gap:.2g} "
           f"(‖u − u*‖₂ <= {bound:.2g}); {verified}")
    return MatrixFreeResult(status, up, xp, obj, d_best, gap, err, excess, it, seconds, msg, cg_steps[0])


def _feasible(plant, x0, xd, u, u_max, terminal, N):
    """``(u, x)``: ``u`` with ``x[T]`` put on ``x_d`` by :func:`ecogsteer.core.qp._polish_terminal`.

    The inputs on their bound (``|u| = u_max`` after the clip) stay there; the others take the
    minimum-norm correction of the terminal rows.
    """
    from .qp import _polish_terminal

    E, _, to_e = terminal
    z = np.zeros(2 * N)
    if u_max is not None:
        flat = u.ravel()
        z[:N], z[N:] = flat >= u_max, flat <= -u_max
    return _polish_terminal(plant, x0, xd, u, u_max, E, to_e, z, np.full(2 * N, 0.5), None, N)
