"""Joint parameter-and-state steering end to end (Theorems 1–4, Prop. 1, Sec. III-E).

:func:`steer` takes a :class:`~ecogsteer.core.problem.SteeringProblem` and returns a
:class:`SteeringResult` holding every array and number of the ``steering.npz``
/ ``summary.json`` contract:

1. diagnose Theorems 1–2 and build the achieved loop (errata 5);
2. design ``ũ`` on that loop — the corrected Theorem-4 minimum-energy input
   (errata 1–2) or the energy-constrained QP (Sec. III-E, errata 7);
3. run the Theorem-3 controller (keeping ``memory`` past samples) in closed
   loop with the full-memory original network to get the applied ``u``;
4. verify by an independent full-memory simulation of ``N(α, A, B)`` under
   ``u`` in double-double arithmetic (:mod:`ecogsteer.core.verify`), bound the
   memory-truncation error (Prop. 1, errata 4) and choose the status from the
   verified error (:func:`summarise`; the statuses are in ``docs/steering.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._threads import one_blas_thread
from .model import DivergenceError, propagate, simulate
from .problem import SteeringProblem
from .feedback import FeedbackForm, feedback_form, open_loop_limit
from .verify import amplification
from .reachability import min_energy_steering, transition_matrices
from .steering import (Feasibility, achieved_loop, closed_loop, combined_input, diagnose, input_projector,
                       theorem2_check)
from .fractional import gl_weights, weight_tail

__all__ = ["STATUSES", "SteeringResult", "steer", "summarise", "truncation_bound", "horizon_sweep", "SWEEP_SECONDS"]


@dataclass(frozen=True)
class SteeringResult:
    """Everything :func:`steer` computed (the ``steering.npz``/``summary.json`` contract).

    Examples
    --------
    >>> from ecogsteer.core.model import DTLFON
    >>> net = DTLFON([0.5, 0.5], [[-0.5, 0.1], [0.0, -0.4]])
    >>> res = steer(net, DTLFON([0.2, 0.4], [[-0.3, 0.0], [0.1, -0.4]]), x0=[1.0, 0.0], xd=[0.0, 1.0], horizon=10)
    >>> res.x.shape, res.u.shape, res.summary["status"]
    ((11, 2), (10, 2), 'ok')
    """

    problem: SteeringProblem
    u: np.ndarray            # (T, p) applied to the original network
    u_tilde: np.ndarray      # (T, p) input of the target / design loop
    x: np.ndarray            # (T+1, n) original network under u, full memory
    x_design: np.ndarray     # (T+1, n) design loop under u_tilde
    x_target: np.ndarray | None  # (T+1, n) target network N(α_d, A_d, B) under u_tilde
    K: np.ndarray            # (p, n)
    feasibility: Feasibility
    summary: dict = field(default_factory=dict)
    amplification: np.ndarray | None = None  # (T+1,) a(t) of the original network (ecogsteer.core.verify)
    L: np.ndarray | None = None          # (T, p, n) tracking gain of u_k = u[k] − L[k](x[k] − x_nominal[k])
    x_nominal: np.ndarray | None = None  # (T+1, n) the designed trajectory the law tracks
    x_feedback: np.ndarray | None = None  # (T+1, n) original network under the tracking law
    L_history: np.ndarray | None = None  # (T, J+1, p, n) memory law u_k = u[k] − Σ_j L_history[k, j] e[k−j]

    def __repr__(self) -> str:
        s = self.summary

        def num(key):
            v = s.get(key)
            return None if v is None else float(f"{v:.3g}")

        return (f"SteeringResult(problem={self.problem.name!r}, n={self.problem.network.n}, "
                f"horizon={self.problem.horizon}, status={s.get('status')!r}, "
                f"final_error={num('final_error')}, energy_u={num('energy_u')})")

    def arrays(self) -> dict:
        """The arrays of ``steering.npz`` (contract fields plus a few extras)."""
        pr = self.problem
        out = {
            "u": self.u, "u_tilde": self.u_tilde, "x": self.x, "K": self.K,
            "alpha": pr.network.alpha, "A": pr.network.A, "B": pr.network.B,
            "alpha_d": pr.alpha_d, "A_d": pr.A_d, "x0": pr.x0, "xd": pr.xd,
            "x_design": self.x_design,
            "A_eff": pr.network.A - pr.network.B @ self.K,
        }
        if self.x_target is not None:
            out["x_target"] = self.x_target
        if self.amplification is not None and np.all(np.isfinite(self.amplification)):
            out["amplification_original"] = self.amplification
        if self.L is not None:
            out["L"] = self.L
            out["x_nominal"] = self.x_nominal
        if self.L_history is not None:
            out["L_history"] = np.ascontiguousarray(self.L_history)
            out["x_nominal"] = self.x_nominal
        if self.x_feedback is not None:
            out["x_feedback"] = self.x_feedback
        return out


def truncation_bound(design_loop, alpha, x, horizon: int, memory: int, design_residual: float = 0.0):
    """Guaranteed ``‖x[T] − x_d‖`` under memory truncation (Prop. 1, corrected per errata 4).

    With a controller and design model that keep ``J`` lags, the full-memory
    closed loop differs from the design loop by the plant's memory tail
    ``w[k] = −Σ_{J<j<=k} D^α_{j+1} x[k−j]``, so
    ``|w_i[k]| <= b_{x,i} Σ_{j=J+1}^{k} |ψ(α_i, j+1)| =: ε_i[k]`` with
    ``b_{x,i} = max_k |x_i[k]|``, and

        ‖x[T] − x_d‖ <= ‖r_design‖ + Σ_{k<T} ‖G_{T−1−k}‖₂ ‖ε[k]‖₂,

    ``G`` the design loop's transition matrices.  ``ε`` is computed from the
    weights themselves, never from an asymptotic constant.

    Returns
    -------
    bound : float
    eps : ndarray, shape (T, n)
        ``ε[k]``.
    """
    T = int(horizon)
    b_x = np.abs(np.asarray(x, float)).max(axis=0)
    absw = np.abs(gl_weights(alpha, T + 2))                # |ψ(α, m)|, m = 0 … T+1
    csum = np.concatenate([np.zeros((1, absw.shape[1])), np.cumsum(absw, axis=0)])
    k = np.arange(T)
    # Σ_{j=J+1}^{k} |ψ(α, j+1)| = Σ_{m=J+2}^{k+1} |ψ(α, m)|
    hi = np.clip(k + 2, 0, T + 2)
    lo = np.minimum(memory + 2, hi)
    tail = csum[hi] - csum[lo]
    eps = tail * b_x
    G = transition_matrices(design_loop, T - 1, memory=memory)      # G_0 … G_{T−1}
    gnorm = np.linalg.norm(G, ord=2, axis=(1, 2))
    bound = design_residual + float(np.sum(gnorm[::-1] * np.linalg.norm(eps, axis=1)))
    return bound, eps


def _peak(a):
    return float(np.abs(a).max()) if np.size(a) else 0.0


@one_blas_thread
def steer(problem: SteeringProblem, target=None, **kwargs) -> SteeringResult:
    """Design and verify the inputs that steer ``problem.network`` to the target.

    Parameters
    ----------
    problem : SteeringProblem, or a network
        The problem; or the network (any form
        :func:`~ecogsteer.core.model.as_network` accepts) with ``target`` and the
        keywords of :class:`~ecogsteer.core.problem.SteeringProblem` (``x0``,
        ``xd``, ``horizon``, ``memory`` …): ``steer(net, target, x0=…, xd=…, horizon=…)``.
    target : DTLFON, optional
        With a network: the target network (or ``(alpha_d, A_d)``).

    Returns
    -------
    SteeringResult
        ``summary`` holds the contract's fields: ``parameters_feasible``,
        ``state_reachable``, ``reachability_rank``, ``final_error``,
        ``final_error_bound``, ``energy_u``, ``energy_u_tilde``, ``A_mismatch``,
        ``alpha_unsteered``, ``status`` and ``message``, plus diagnostics.

    Examples
    --------
    >>> from ecogsteer.core.model import DTLFON
    >>> net = DTLFON([0.5, 0.5], [[-0.5, 0.1], [0.0, -0.4]])
    >>> target = DTLFON([0.3, 0.4], [[-0.2, 0.0], [0.1, -0.3]])
    >>> res = steer(net, target, x0=[1.0, 0.0], xd=[0.5, 0.5], horizon=20)
    >>> res.summary["status"], bool(res.summary["final_error"] < 1e-8)
    ('ok', True)
    """
    if not isinstance(problem, SteeringProblem):
        if target is None:
            raise TypeError("steer: give a SteeringProblem, or a network, its target and x0=, xd=, horizon=")
        if isinstance(target, tuple) and len(target) == 2:
            kwargs = {"A_d": target[1], **kwargs}
            target = target[0]
        problem = SteeringProblem(problem, target, **kwargs)
    elif target is not None or kwargs:
        raise TypeError("steer: with a SteeringProblem, give no target or keywords (they are in the problem)")
    net, T, J = problem.network, problem.horizon, problem.memory
    feas = diagnose(net, problem.alpha_d, problem.A_d)
    K = feas.K
    Bp, P, _ = input_projector(net.B)
    design = achieved_loop(net, problem.alpha_d, problem.A_d, K, memory=J)

    # the algorithm is chosen by a cheap test (docs/steering-design.md): Gramian or pre-stabilised
    me = min_energy_steering(net, design, problem.x0, problem.xd, T, K=K, alpha_d=problem.alpha_d, memory=J,
                             tolerance=problem.tolerance)
    messages = []
    qp = None
    u_tilde = me.u_tilde
    if problem.method == "qp":
        from .qp import solve_energy_qp  # here: SciPy's sparse module and the QP solver load only for a QP

        c = problem.constraints
        qp = solve_energy_qp(design, problem.x0, problem.xd, T, K=K, Bp=Bp, alpha=net.alpha,
                             alpha_d=problem.alpha_d, memory=J, u_max=c.u_max,
                             u_tilde_max=c.u_tilde_max, x_max=c.x_max, objective=c.objective)
        if qp.feasible:
            u_tilde = qp.u_tilde

    if J is None and qp is not None and qp.feasible and qp.formulation.startswith("condensed"):
        # the condensed QP returns its trajectory of the original network (full memory: the design loop)
        x_design = x_cl = qp.x
        u = qp.u
    elif me.x is not None and u_tilde is me.u_tilde and J is None:
        # pre-stabilised design: the trajectory and the applied input come from stable maps only
        x_design = x_cl = me.x
        u = me.u
    else:
        x_design = me.x if (me.x is not None and u_tilde is me.u_tilde) else propagate(
            design, problem.x0, u_tilde @ net.B.T, memory=J)
        # with full memory the closed loop is the design loop; with J lags the plant keeps its whole memory
        x_cl = x_design if J is None else propagate(closed_loop(net, problem.alpha_d, problem.A_d, K, memory=J),
                                                    problem.x0, u_tilde @ net.B.T)
        u = combined_input(net, problem.alpha_d, x_cl, u_tilde, K, memory=J)
    amp_orig = amplification(net, T)                       # the original network's a(t), computed once
    fb = feedback_form(net, problem.x0, problem.xd, u, x_cl, me.gain, amp=float(np.max(amp_orig[0])))
    try:
        x_target = simulate(problem.target, problem.x0, u_tilde)
    except DivergenceError as exc:
        x_target = None
        messages.append(f"The target network itself diverges under u_tilde ({exc}).")
    # the design's tracking law u_k = u[k] − L[k](x[k] − x_nominal[k]), when it has one: (L, x_nominal);
    # where no static gain exists, the memory law u_k = u[k] − Σ_j L_history[k, j](x[k−j] − x_nominal[k−j])
    if fb.needed and not fb.available:
        why = fb.memory.method if fb.memory is not None else "no stabilising gain"
        messages.append(f"A feedback law is needed (the original network amplifies by {fb.amplification:.3g}) "
                        f"but none is available: {why}.")
    L_seq = fb.L_sequence(T)
    L_hist = fb.L_history(T)
    feedback = (L_seq, fb.x_nominal) if L_seq is not None else (
        (L_hist, fb.x_nominal) if L_hist is not None else None)
    x, summary, amp = summarise(problem, feas, K, design, u, u_tilde, me=me, qp=qp, feedback=feedback,
                                messages=messages, amp=amp_orig)
    # ---- design algorithm, scale-aware rank and feedback gain (issue 9; docs/steering-design.md)
    summary.update(_design_fields(me, fb))
    return SteeringResult(problem=problem, u=u, u_tilde=u_tilde, x=x, x_design=x_design,
                          x_target=x_target, K=K, feasibility=feas, summary=summary, amplification=amp,
                          L=L_seq, x_nominal=fb.x_nominal if feedback is not None else None,
                          x_feedback=fb.x_closed_loop, L_history=L_hist)


def _violations(problem, u, u_tilde, x) -> str:
    c = problem.constraints
    out = []
    for name, arr, lim in (("|u|", u, c.u_max), ("|u_tilde|", u_tilde, c.u_tilde_max), ("|x|", x, c.x_max)):
        if lim is not None:
            out.append(f"peak {name} = {_peak(arr):.3g} (bound {lim:.3g})")
    return "; ".join(out) if out else "no bounds given"


# --------------------------------------------------------------------------- verified status and summary

#: float64 unit roundoff: an open-loop input carries relative rounding of this size
_EPS64 = 2.0 ** -53
#: a QP bound counts as violated when the verified peak exceeds it by this fraction
_BOUND_SLACK = 1e-6
STATUSES = ("ok", "parameters_unreachable", "inaccurate", "unverified", "state_unreachable", "qp_infeasible",
            "qp_unsolved")


def _finite(v):
    v = float(v)
    return v if np.isfinite(v) else None


def _late_rate(a):
    """Growth rate per step of an amplification curve over its second half (None if it does not grow)."""
    ok = np.flatnonzero(np.isfinite(a) & (a > 0))
    if ok.size < 3:
        return None
    k1 = int(ok[-1])
    k0 = k1 // 2
    if not (np.isfinite(a[k0]) and a[k0] > 0) or k1 == k0:
        return None
    rate = float(np.log(a[k1] / a[k0]) / (k1 - k0))
    return rate if rate > 1e-12 else None


def amplification_summary(a, m: int, n: int, sfreq=None) -> dict:
    """Growth figures of an amplification curve ``a(t)`` (:func:`ecogsteer.core.verify.amplification`).

    ``growth`` is ``max_t a(t)``; ``growth_rate_per_step`` the rate over the
    horizon's second half (``None`` if it does not grow) and
    ``e_folding_steps`` its inverse, in seconds with ``sfreq``.
    """
    rate = _late_rate(a)
    growth = float(np.max(a)) if a.size else 1.0
    return {"growth": _finite(growth), "growth_overflows": bool(not np.isfinite(growth)),
            "final": _finite(a[-1]) if a.size else 1.0,
            "growth_rate_per_step": rate, "e_folding_steps": None if rate is None else 1.0 / rate,
            "e_folding_seconds": None if (rate is None or sfreq is None) else 1.0 / rate / sfreq,
            "probes": int(m), "exact": bool(m == n)}


def longest_accurate_horizon(a, tolerance: float, rate=None):
    """Longest horizon at which an open-loop float64 input can still meet ``tolerance``.

    The open-loop floor at horizon ``t`` is ``ε · max_{s<=t} a(s)`` (``ε = 2⁻⁵³``,
    ``a`` the original network's amplification): the rounding of ``u`` itself,
    amplified.  Within the curve, the last ``t`` whose floor meets the
    tolerance; beyond it, extrapolated with the growth ``rate``.  ``None``:
    not limited (the network does not grow).
    """
    floor = _EPS64 * np.maximum.accumulate(np.where(np.isfinite(a), a, np.inf))
    bad = np.flatnonzero(floor > tolerance)
    if bad.size:
        return max(int(bad[0]) - 1, 0)
    if rate is None:
        return None
    T = a.size - 1
    return int(T + np.floor(np.log(tolerance / max(floor[-1], 1e-300)) / rate))


def summarise(problem, feas, K, design_loop, u, u_tilde, *, me, qp=None, feedback=None, messages=(),
              amp=None):
    """Verify a design independently and build ``status``, ``message`` and the summary.

    ``x[T]`` is measured by a double-double full-memory replay of ``u`` on the
    original network (:func:`ecogsteer.core.verify.verify`), never by the design
    arithmetic.  ``status``:

    - ``"ok"`` / ``"parameters_unreachable"``: the verified ``x[T]`` is within
      ``problem.tolerance`` of ``x_d`` (relative to ``max(‖x_d‖, ‖x_0‖)``),
      beyond the replay's own accuracy (and every QP bound holds);
    - ``"inaccurate"``: it is not (or a QP bound is exceeded); the summary
      gives the amplification of the original and target networks, the
      open-loop floor ``ε × amplification`` and the longest accurate horizon
      (the target network's amplification is computed for these statuses only);
    - ``"unverified"``: the replay's own accuracy cannot decide (the original
      network amplifies beyond what 32 digits resolve);
    - ``"state_unreachable"``: the reachability test says no and the verified
      ``x[T]`` misses ``x_d``;
    - ``"qp_infeasible"``: the QP has no solution (certified: by Clarabel, or by the
      matrix-free path's dual bound);
    - ``"qp_unsolved"``: the QP solver stopped without a solution and without
      a certificate of infeasibility (nothing is shown either way).

    Parameters
    ----------
    feedback : tuple (L, x_nominal), optional
        A tracking law ``u_k = u[k] − L[k](x[k] − x_nominal[k])``; it is
        verified the same way and reported under ``summary["feedback"]``.
    amp : tuple, optional
        ``amplification(problem.network, T)`` when the caller has it already.

    Returns
    -------
    x : ndarray, shape (T+1, n)
        The verified trajectory (double-double, rounded).
    summary : dict
    amplification : ndarray, shape (T+1,)
        ``a(t)`` of the original network (:func:`ecogsteer.core.verify.amplification`).
    """
    from .verify import amplification, simulate_dd, verify

    net, T, J = problem.network, problem.horizon, problem.memory
    n, p = net.n, net.p
    tol, sfreq = problem.tolerance, problem.sfreq
    messages = list(messages)
    amp_orig = amplification(net, T) if amp is None else amp
    ver = verify(net, problem.x0, u, problem.xd, tolerance=tol, amp=amp_orig)
    ver_fb = None
    if feedback is not None:
        ver_fb = verify(net, problem.x0, u, problem.xd, L=feedback[0], x_nominal=feedback[1], tolerance=tol)
    diverged = "diverged_at_step" in ver.details
    if diverged and not (ver_fb is not None and ver_fb.reached):
        raise DivergenceError(
            f"under the designed input the original network leaves the float64 range at step "
            f"{ver.details['diverged_at_step']} of {T} (double-double replay; it amplifies by "
            f"{float(np.max(amp_orig[0])):.3g} over the horizon): shorten the horizon or use a feedback design")
    # the open-loop trajectory; where it leaves the float64 range, the verified one under the feedback law
    x = ver_fb.x if diverged else ver.x
    if diverged:
        messages.append(f"Applied open loop, u drives the original network out of the float64 range at step "
                        f"{ver.details['diverged_at_step']} of {T} (double-double replay): x in steering.npz is "
                        "the verified trajectory under the feedback law.")
    finite_x = np.where(np.isfinite(x), x, 0.0)
    final_error = ver.final_error
    rel = ver.relative_error

    t2 = theorem2_check(net, problem.alpha_d, finite_x[:T], J)  # Theorem 2 (ii) along the trajectory
    resid2 = t2.channel_residual
    alpha_unsteered = list(t2.unsteered)
    parameters_feasible = bool(feas.theorem1_holds and not alpha_unsteered)

    # the design's own residual, in exact-enough arithmetic on the design model (never taken as 0)
    design_residual_verified = None
    bound = eps = None
    bound_raised = False
    if J is not None:
        dd = simulate_dd(design_loop, problem.x0, u_tilde)
        design_residual_verified = _finite(np.linalg.norm((dd.x_hi[-1] - problem.xd) + dd.x_lo[-1]))
        r_design = max(design_residual_verified if design_residual_verified is not None else np.inf,
                       float(me.residual) if qp is None else 0.0)
        bound, eps = truncation_bound(design_loop, net.alpha, finite_x, T, J, r_design)
        measured = final_error + ver.accuracy
        if not bound >= measured:   # the bound is a claim: never below what was measured
            bound, bound_raised = measured, True

    orig = amplification_summary(amp_orig[0], amp_orig[1], n, sfreq)
    growth_o = float(np.max(amp_orig[0]))
    floor = open_loop_limit(amp_orig[0])        # the one open-loop limit (feedback_design reports it too)
    longest = longest_accurate_horizon(amp_orig[0], tol, orig["growth_rate_per_step"])

    violated = []
    if qp is not None and qp.feasible:
        c = problem.constraints
        for name, arr, lim in (("|u|", u, c.u_max), ("|u_tilde|", u_tilde, c.u_tilde_max), ("|x|", x, c.x_max)):
            if lim is not None and not _peak(arr) <= lim * (1 + _BOUND_SLACK):
                violated.append(f"peak {name} = {_peak(arr):.6g} > bound {lim:.6g}")

    state_reachable = bool(me.reachable) or ver.reached
    def sec(steps):
        return (f" ({steps / sfreq:.3g} s)" if sfreq else "")
    acc_txt = f"replay accuracy {ver.relative_accuracy:.1g}"
    err_txt = (f"x[T] misses x_d by {rel:.3g} relative to max(|x_d|, |x_0|) (tolerance {tol:g}; "
               f"absolute {final_error:.3g}; verified in double-double, {acc_txt})")
    if qp is not None and not qp.feasible:
        status = "qp_infeasible" if qp.status == "infeasible" else "qp_unsolved"
        messages.append(f"Energy-constrained QP: {qp.message}. steering.npz holds the unconstrained "
                        "minimum-energy design instead, which violates the bounds: "
                        + _violations(problem, u, u_tilde, x) + f". {err_txt}.")
    elif ver.reached and not violated:
        status = "ok" if parameters_feasible else "parameters_unreachable"
        what = "Parameters and state both reached" if parameters_feasible else \
            "x_d is reached on the achieved loop, but (alpha_d, A_d) is not realised exactly"
        messages.append(f"{what}: x[T] is within {rel:.3g} of x_d relative to max(|x_d|, |x_0|) "
                        f"(tolerance {tol:g}; verified in double-double, {acc_txt}).")
        if not me.reachable:
            messages.append(f"The reachability test reported rank {me.rank} < n = {n}, yet the verified x[T] "
                            "reaches x_d: the rank decision was wrong.")
    elif ver.verdict == "inconclusive" and not violated:
        status = "unverified"
        messages.append(f"The double-double replay cannot vouch for the tolerance: its own accuracy at x[T] "
                        f"is {ver.relative_accuracy:.2g} relative (the original network amplifies by "
                        f"{growth_o:.3g} over the horizon); measured error {rel:.3g}.")
    elif not me.reachable:
        status = "state_unreachable"
        messages.append(f"x_d is not reachable in T = {T} steps on the achieved loop: the reachability "
                        f"Gramian has rank {me.rank} < n = {n}; the input is the least-squares compromise. "
                        f"{err_txt}.")
    else:
        status = "inaccurate"
        messages.append("Inaccurate: " + err_txt + ".")
        if violated:
            messages.append("The verified trajectory exceeds the QP bounds: " + "; ".join(violated) + ".")
    targ = None
    if status in ("inaccurate", "unverified", "state_unreachable", "qp_infeasible", "qp_unsolved"):
        # the target's growth explains a failed design; not needed (nor paid for) when the status is ok
        targ = amplification_summary(*amplification(problem.target, T), n, sfreq)
        messages.append(_amplification_message(orig, targ, floor, longest, tol, T, sec, me))

    if feedback is not None:
        L_fb = feedback[0]
        fb_status = {"reached": "ok", "missed": "inaccurate", "inconclusive": "unverified"}[ver_fb.verdict]
        law = ("Feedback form u_k = u[k] - L[k](x[k] - x_nominal[k])" if np.ndim(L_fb) == 3 else
               f"Memory feedback law u_k = u[k] - sum_{{j<={L_fb.shape[1] - 1}}} L_history[k, j]"
               "(x[k-j] - x_nominal[k-j])")
        floor_txt = "beyond 1e308" if not np.isfinite(floor) else f"{floor:.2g}"
        if fb_status == "ok" and status not in ("ok", "parameters_unreachable"):
            messages.append(f"The open-loop u cannot reach x_d to the tolerance (verified error {rel:.3g}, "
                            f"open-loop floor {floor_txt}); the feedback law can:")
        messages.append(f"{law}: x[T] within {ver_fb.relative_error:.3g} of x_d ({fb_status}; closed-loop "
                        f"amplification {ver_fb.growth:.3g}, verified in double-double on the full-memory "
                        f"network; open-loop floor {floor_txt}).")
    messages += feas.messages()
    if alpha_unsteered:
        messages.append(f"Along the trajectory, Theorem 2 (ii) fails on channel index "
                        f"{', '.join(map(str, alpha_unsteered))}: max residual "
                        f"{float(resid2.max()):.3g}.")
    if J is not None:
        messages.append(f"Memory truncated to J = {J} lags: guaranteed ||x[T]-x_d|| <= {bound:.3g} "
                        "(Prop. 1, computed from the weights" + (
                            "; raised to the verified error, which the a-priori bound did not cover)."
                            if bound_raised else ")."))

    summary = {
        "status": status,
        "message": " ".join(messages),
        "parameters_feasible": parameters_feasible,
        "state_reachable": state_reachable,
        "reachability_rank": int(me.rank),
        "gramian_condition": float(me.condition) if np.isfinite(me.condition) else None,
        "final_error": _finite(final_error),
        "final_error_relative": _finite(rel),
        "final_error_scale": float(ver.scale),
        "final_error_bound": None if bound is None else _finite(bound),
        "final_error_bound_raised": bound_raised,
        "tolerance": tol,
        "verified": bool(ver.reached and not violated),
        "x_source": "feedback law (the open-loop u leaves the float64 range)" if diverged else "open loop",
        "verification": ver.as_dict(),
        "design_residual": float(me.residual),
        "design_residual_verified": design_residual_verified,
        "amplification_original": orig,
        "amplification_target": targ,
        "open_loop_limit_relative": _finite(floor),
        "open_loop_limit_overflows": bool(not np.isfinite(floor)),
        "longest_accurate_horizon": longest,
        "longest_accurate_horizon_seconds": None if (longest is None or not sfreq) else longest / sfreq,
        "energy_u": float(np.sum(u ** 2)),
        "energy_u_tilde": float(np.sum(u_tilde ** 2)),
        "peak_u": _peak(u),
        "peak_u_tilde": _peak(u_tilde),
        "peak_x": _finite(_peak(x)) if np.all(np.isfinite(x)) else None,
        "A_mismatch": float(feas.A_mismatch),
        "alpha_unsteered": alpha_unsteered,
        "theorem1_holds": bool(feas.theorem1_holds),
        "theorem1_residual": float(feas.theorem1_residual),
        "theorem1_channels": list(feas.theorem1_channels),
        "theorem2_full_rank": bool(feas.theorem2_full_rank),
        "theorem2_residual": [float(v) for v in resid2],
        "rank_B": int(feas.rank_B),
        "method": problem.method,
        "horizon": T,
        "horizon_seconds": T / sfreq if sfreq else None,
        "sfreq": sfreq,
        "memory": "full" if J is None else J,
        "n": n,
        "p": p,
        "column_order": "block j of C_T is G_{T-1-j} B and multiplies u_tilde[j]",
    }
    if violated:
        summary["bounds_violated"] = violated
    if feedback is not None:
        summary["feedback_status"] = fb_status
        summary["feedback"] = {"status": fb_status, **ver_fb.as_dict(),
                               "open_loop_limit_relative": _finite(floor)}
    if eps is not None:
        summary["truncation_tail"] = weight_tail(net.alpha, J + 1).tolist()
        summary["truncation_eps_max"] = float(eps.max()) if eps.size else 0.0
    if qp is not None:
        summary["qp"] = {"status": qp.status, "feasible": qp.feasible, "objective": qp.objective,
                         "iterations": qp.iterations, "solve_time_s": qp.solve_time,
                         "constraints": {k: getattr(problem.constraints, k)
                                         for k in ("u_max", "u_tilde_max", "x_max", "objective")}}
    return x, summary, amp_orig[0]


def _amplification_message(orig, targ, floor, longest, tol, T, sec, me) -> str:
    def grows(d, name):
        g = "beyond 1e308" if d["growth_overflows"] else f"{d['growth']:.3g}"
        if d["e_folding_steps"] is None:
            return f"the {name} network amplifies by at most {g} over the horizon (it does not keep growing)"
        return (f"the {name} network amplifies by {g} over the horizon (e-folding time "
                f"{d['e_folding_steps']:.3g} steps{sec(d['e_folding_steps'])})")
    out = grows(orig, "original")
    if floor <= tol:
        out += (f"; an open-loop float64 input can be accurate to about {floor:.2g} here, so the loss is the "
                "design's: ")
        cond = f", Gramian condition {me.condition:.2g}" if np.isfinite(me.condition) else ""
        out += grows(targ, "target") + cond
    else:
        out += (f", so no open-loop float64 input can miss x_d by less than about {floor:.2g} (relative; "
                "epsilon x amplification): a feedback law is needed")
        out += "; " + grows(targ, "target")
    if longest is not None and longest < 10 ** 12:
        out += (f". The longest horizon at which an open-loop input can meet the tolerance is about {longest} "
                f"steps{sec(longest)} (horizon {T}{sec(T)})")
    return out[0].upper() + out[1:] + "."


def _design_fields(me, fb: FeedbackForm) -> dict:
    """Summary fields of the design algorithm, the scale-aware rank and the feedback form."""
    out = {
        "design_algorithm": me.algorithm,
        "design_choice": me.choice,
        "reachability_margin": me.margin,
        "design_optimality": me.optimality,
        "design_iterations": int(me.iterations),
    }
    if me.gain is not None:
        out["prestabilising_gain"] = me.gain.as_dict()
    out["feedback_design"] = fb.as_dict()
    return out


#: Horizons (seconds) of a steering problem's sweep (:func:`horizon_sweep`; the report's figure).
SWEEP_SECONDS = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
#: Largest ``T·n·p`` of a sweep's design: its impulse blocks take ``8 T n p`` bytes (160 MB here).
SWEEP_MAX_WORK = 20_000_000


def horizon_sweep(problem: SteeringProblem, seconds=SWEEP_SECONDS, *, max_work: int = SWEEP_MAX_WORK,
                  result: SteeringResult | None = None):
    """Steer ``problem`` over each horizon of ``seconds``: how the verified final error grows with the horizon.

    Each horizon ``T = round(s · sfreq)`` is a full :func:`steer` of the same
    networks and states, verified in double-double as always: the open-loop
    input's final error and, where the original network needs one, the
    feedback law's (``u_k = u[k] − L[k](x[k] − x_nominal[k])``, or the memory
    law).  A horizon whose design would exceed ``max_work`` (``T·n·p``) is a
    row with status ``"skipped"`` and the reason; one whose design fails is a
    row with status ``"failed"`` and its message.  Nothing is dropped.

    Parameters
    ----------
    problem : SteeringProblem
        With ``sfreq`` (horizons in seconds need the sampling rate).
    seconds : sequence of float
    max_work : int
    result : SteeringResult, optional
        :func:`steer` of ``problem`` itself, already computed: the horizon
        equal to its own is taken from it instead of designed again.

    Returns
    -------
    pandas.DataFrame
        One row per horizon: ``horizon_seconds``, ``horizon`` (steps), ``status``,
        ``final_error_relative`` (open loop; NaN when not designed), ``verdict``,
        ``feedback_status`` (None without a law), ``feedback_final_error_relative``,
        ``design`` (the algorithm chosen) and ``note``.

    Examples
    --------
    >>> from ecogsteer.core.model import DTLFON
    >>> net = DTLFON([0.5, 0.3], [[-0.2, 0.05], [0.0, -0.3]])
    >>> pr = SteeringProblem(net, net, x0=[1.0, 0.0], xd=[0.0, 1.0], horizon=10, sfreq=100.0)
    >>> sw = horizon_sweep(pr, (0.1, 0.5))
    >>> sw["horizon"].tolist(), sw["status"].tolist()
    ([10, 50], ['ok', 'ok'])
    """
    import dataclasses

    import pandas as pd

    from ..errors import EcogsteerError

    if not problem.sfreq:
        raise ValueError(f"horizon_sweep: problem {problem.name!r} has no sampling rate (sfreq), so its "
                         "horizons cannot be given in seconds")
    n, p = problem.network.n, problem.network.p
    rows = []
    for s in seconds:
        T = max(1, int(round(float(s) * problem.sfreq)))
        row = {"horizon_seconds": float(s), "horizon": T, "status": None, "final_error_relative": np.nan,
               "verdict": None, "feedback_status": None, "feedback_final_error_relative": np.nan, "design": None,
               "note": ""}
        if T * n * p > max_work:
            row.update(status="skipped", note=f"T·n·p = {T * n * p:.3g} is above the sweep's budget {max_work:.3g} "
                                              "(the design's impulse blocks)")
            rows.append(row)
            continue
        try:
            s_ = (result.summary if result is not None and T == result.problem.horizon else
                  steer(dataclasses.replace(problem, horizon=T)).summary)
        except (EcogsteerError, ValueError, MemoryError) as exc:
            row.update(status="failed", note=str(exc).splitlines()[0][:300])
            rows.append(row)
            continue
        fb = s_.get("feedback") or {}
        row.update(status=s_["status"], final_error_relative=_nan(s_.get("final_error_relative")),
                   verdict=(s_.get("verification") or {}).get("verdict"), feedback_status=fb.get("status"),
                   feedback_final_error_relative=_nan(fb.get("final_error_relative")),
                   design=s_.get("design_algorithm"))
        rows.append(row)
    return pd.DataFrame(rows)


def _nan(v):
    return np.nan if v is None else float(v)
