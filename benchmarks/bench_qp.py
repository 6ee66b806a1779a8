"""Benchmark: energy-constrained QP, n = p = 15, T = 150, input and state bounds (issue 5, target 6).

Baseline: the previous ecogsteer formulation, every variable of the module
docstring of :mod:`ecogsteer.energy` (``[ũ, x, u, d]``, the design loop's and
the compensation's memory convolutions as sparse equality rows), solved by
Clarabel with the same settings.  ecogsteer: :func:`solve_energy_qp`, which
poses the same problem on ``(x, u)`` only (one diagonal memory convolution,
``ũ`` recovered from the Theorem-3 law), condensed on ``u`` with the state
bounds added by constraint generation (see ``energy._solve_condensed``).  Both give the same minimiser; the
table row prints the agreement.  The bounds are 0.8 × the peak ``|u|`` and
0.95 × the peak ``|x|`` of the least-energy input without bounds, so both
bind.
"""

from __future__ import annotations

import common  # noqa: F401  (before NumPy)

import numpy as np
from threadpoolctl import threadpool_limits

from common import Row, best_of, rel_diff
from ecogsteer import energy
from ecogsteer.model import DTLFON
from ecogsteer.steering import achieved_loop, diagnose, input_projector


def problem(n=15, T=150, seed=7):
    rng = np.random.default_rng(seed)
    net = DTLFON(rng.uniform(0.2, 0.8, n), -0.4 * np.eye(n) + 0.2 * rng.normal(size=(n, n)) / np.sqrt(n),
                 np.eye(n) + 0.3 * rng.normal(size=(n, n)))
    ad = rng.uniform(0.2, 0.8, n)
    Ad = -0.4 * np.eye(n) + 0.2 * rng.normal(size=(n, n)) / np.sqrt(n)
    x0, xd = rng.normal(size=n), rng.normal(size=n)
    feas = diagnose(net, ad, Ad)
    loop = achieved_loop(net, ad, Ad, feas.K)
    args = dict(K=feas.K, Bp=input_projector(net.B)[0], alpha=net.alpha, alpha_d=ad, memory=None,
                u_tilde_max=None, objective="u", verbose=False)
    free = energy._solve(loop, x0, xd, T, u_max=None, x_max=None, **args)  # least ‖u‖², no bounds
    bounds = {"u_max": 0.8 * float(np.abs(free.u).max()), "x_max": 0.95 * float(np.abs(free.x).max())}
    return loop, x0, xd, T, dict(args, **bounds), bounds


def run(verbose=True):
    say = print if verbose else (lambda *a, **k: None)
    loop, x0, xd, T, args, bounds = problem()
    with threadpool_limits(1):
        t_new, q = best_of(lambda: energy._solve(loop, x0, xd, T, formulation="auto", **args), repeat=2, warmup=1)
        t_old, q_old = best_of(lambda: energy._solve(loop, x0, xd, T, formulation="full", **args),
                               repeat=1, warmup=0)
        t_mid, q_mid = best_of(lambda: energy._solve(loop, x0, xd, T, formulation="sparse", **args),
                               repeat=1, warmup=0)
    du = rel_diff(q.u, q_old.u)
    dobj = abs(q.objective - q_old.objective) / abs(q_old.objective)
    peak_u, peak_x = float(np.abs(q.u).max()), float(np.abs(q.x).max())  # both bounds bind
    say(f"[qp] n = p = {loop.n}, T = {T}, bounds u_max = {bounds['u_max']:.3g}, x_max = {bounds['x_max']:.3g}; "
        f"condensed (x, u) formulation {t_new:.2f} s ({q.iterations} it, Clarabel {q.solve_time:.2f} s), "
        f"previous [ũ, x, u, d] formulation {t_old:.2f} s ({q_old.iterations} it); "
        f"variant tried: sparse (x, u) without condensing {t_mid:.2f} s ({q_mid.iterations} it, "
        f"max|Δu| {rel_diff(q_mid.u, q_old.u):.1e}); "
        f"max|Δu|/max|u| = {du:.1e}, Δobjective {dobj:.1e}; peaks |u| {peak_u:.3g}, |x| {peak_x:.3g}")
    return [Row(f"energy QP n=p={loop.n}, T={T}, u and x bounds", t_old, t_new, "≤ 2 s", t_new <= 2.0,
                f"baseline: previous sparse formulation, same Clarabel; Δu {du:.1e}; "
                f"sparse (x, u) variant {t_mid:.2f} s")]


if __name__ == "__main__":
    from common import table
    print(table(run()))
