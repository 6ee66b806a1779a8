"""Benchmark: energy-constrained QP (issue 5, target 6; issue 9, targets 4).

Issue 9 rows, each run in its own subprocess (``--child CASE FORMULATION``) to
measure its peak memory (``VmHWM``): an unstable ``n = p = 32, T = 200``
network (it grows by 6e11 over the horizon) with an input bound, and a stable
``n = p = 128, T = 1000`` network with input and state bounds (0.8 × the peak
``|u|`` and 0.95 × the peak ``|x|`` of the least-energy input, so both bind).
Baseline: the formulation of today (``formulation="condensed-clarabel"``:
Clarabel on the condensed problem with the raw terminal rows, which falls back
to the sparse formulation when it fails); ecogsteer: the condensed interior
point (``energy._solve_condensed``).  Both solutions are checked by the
double-double verification (:mod:`ecogsteer.core.verify`): the bounds on the
verified trajectory and input, and ``x[T]`` — open loop for the stable network,
through the tracking law ``u_k = u[k] − L(x[k] − x_nominal[k])`` around the
solution's trajectory for the unstable one.

Issue 21 rows (same children; the peak is ``VmHWM`` reset after the problem is built, so it counts
the solve with what it keeps resident): ``n = p = 128, T = 1000`` with input and state bounds solved
by the matrix-free path (``formulation="matrix-free"``, :mod:`ecogsteer.core.qp_matrix_free`)
against the dense condensed interior point of today (``"auto"``) on the issue-9 case above, and a
case where the state bound binds along whole arcs (``x0``, ``x_d`` at the corners ``±2`` of the
box ``x_max = 2.002``): ``"auto"`` (which hands over to the matrix-free path) against the dense
path with its working-set cap lifted, the formulation of before (``"dense-uncapped"``; stopped
after ``_BASELINE_TIMEOUT`` seconds, the row then says so).

The n = p = 15 row:

Baseline: the previous ecogsteer formulation, every variable of the module
docstring of :mod:`ecogsteer.core.qp` (``[ũ, x, u, d]``, the design loop's and
the compensation's memory convolutions as sparse equality rows), solved by
Clarabel with the same settings.  ecogsteer: :func:`solve_energy_qp`, which
poses the same problem on ``(x, u)`` only (one diagonal memory convolution,
``ũ`` recovered from the Theorem-3 law), condensed on ``u`` with the state
bounds added by constraint generation and solved by the structured interior
point (see ``energy._solve_condensed``).  Both give the same minimiser; the
table row prints the agreement.  The bounds are 0.8 × the peak ``|u|`` and
0.95 × the peak ``|x|`` of the least-energy input without bounds, so both
bind.
"""

from __future__ import annotations

import common  # noqa: F401  (before NumPy)

import json
import subprocess
import sys
import time

import numpy as np
from threadpoolctl import threadpool_limits

from common import Row, best_of, rel_diff
from ecogsteer.core import qp as energy
from ecogsteer.core.model import DTLFON
from ecogsteer.core.steering import achieved_loop, diagnose, input_projector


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
        f"condensed (x, u) formulation {t_new:.2f} s ({q.iterations} interior-point it, {q.solve_time:.2f} s), "
        f"previous [ũ, x, u, d] formulation {t_old:.2f} s ({q_old.iterations} it); "
        f"variant tried: sparse (x, u) without condensing {t_mid:.2f} s ({q_mid.iterations} it, "
        f"max|Δu| {rel_diff(q_mid.u, q_old.u):.1e}); "
        f"max|Δu|/max|u| = {du:.1e}, Δobjective {dobj:.1e}; peaks |u| {peak_u:.3g}, |x| {peak_x:.3g}")
    rows = [Row(f"energy QP n=p={loop.n}, T={T}, u and x bounds", t_old, t_new, "≤ 2 s", t_new <= 2.0,
                f"baseline: previous sparse formulation, same Clarabel; Δu {du:.1e}; "
                f"sparse (x, u) variant {t_mid:.2f} s")]
    for case, label, target_s, target_mb in (
            ("unstable32", "energy QP unstable n=p=32, T=200, u bound", 5.0, None),
            ("stable128", "energy QP n=p=128, T=1000, u and x bounds", 30.0, 2048.0)):
        res = {f: _run_child(case, f) for f in ("condensed-clarabel", "auto")}
        rows.append(_row(res["condensed-clarabel"], res["auto"], label, target_s, target_mb, say,
                         "today's formulation", "condensed interior point"))
    # issue 21: the matrix-free path
    for case, label, base in (
            ("stable128", "energy QP n=p=128, T=1000, u and x bounds, matrix-free", "auto"),
            ("corners128", "energy QP n=p=128, T=1000, x bound binding on arcs", "dense-uncapped")):
        new = _run_child(case, "matrix-free" if case == "stable128" else "auto")
        old = _run_child(case, base, timeout=_BASELINE_TIMEOUT)
        rows.append(_row(old, new, label, 30.0, 2048.0, say, f"baseline {base}", "matrix-free path"))
    return rows


#: The baseline of the arcs case (the dense working set uncapped) is stopped after this many seconds
#: or when it needs more address space than this (it passed 7.9 GB resident after 10 minutes, on a
#: shared machine).
_BASELINE_TIMEOUT = 600
_BASELINE_ADDRESS_SPACE = 6 * 2 ** 30


def _row(b, e, label, target_s, target_mb, say, old_name, new_name):
    """One :class:`common.Row` from the JSON of two children (``b`` may be a timeout)."""
    if b.get("timeout"):
        say(f"[qp] {label}: {old_name} stopped after {b['seconds']:.0f} s ({b.get('why', 'timeout')}); {new_name} "
            f"{e['seconds']:.2f} s, peak {e['peak_mb']:.0f} MB, {e['formulation']}, verified error "
            f"{e.get('verified_error', float('nan')):.1e}, bounds exceeded by {e.get('bound_excess', float('nan')):.1e}; "
            f"{e.get('certificate')}")
        dobj = float("nan")
    else:
        dobj = abs(e["objective"] - b["objective"]) / abs(b["objective"]) if b.get("objective") else float("nan")
        say(f"[qp] {label}: {old_name} {b['seconds']:.1f} s, peak {b['peak_mb']:.0f} MB, "
            f"{b['formulation']}, verified error {b['verified_error']:.1e}, bounds exceeded by "
            f"{b['bound_excess']:.1e}; {new_name} {e['seconds']:.2f} s, peak {e['peak_mb']:.0f} MB, "
            f"{e['formulation']}, verified error {e['verified_error']:.1e}, bounds exceeded by "
            f"{e['bound_excess']:.1e}; Δobjective {dobj:.1e}; {e['check']}; {e.get('certificate')}")
    ok = (e.get("feasible", False) and e["seconds"] <= target_s and e["verified_error"] <= 1e-8
          and e["bound_excess"] <= 1e-9 and (target_mb is None or e["peak_mb"] < target_mb))
    goal = f"≤ {target_s:g} s" + ("" if target_mb is None else ", peak < 2 GB") + ", bounds and x[T] verified"
    cert = e.get("certificate") or {}
    note = (f"peak RSS {e['peak_mb']:.0f} MB (baseline {b['peak_mb']:.0f} MB); Δobjective {dobj:.1e}; "
            f"verified (double-double) x[T] error {e['verified_error']:.1e}, bound excess "
            f"{e['bound_excess']:.1e} ({e['check']}); {e['iterations']} iterations")
    if cert:
        note += f"; certified relative gap {cert.get('relative_gap', float('nan')):.1e} ({cert.get('status')})"
    if b.get("timeout"):
        note += f"; baseline stopped after {b['seconds']:.0f} s ({b.get('why', 'timeout')})"
    return Row(label, None if b.get("timeout") else b["seconds"], e["seconds"], goal, ok, note)


def _peak_rss_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return float(line.split()[1]) / 1024
    return float("nan")


def _reset_peak_rss():
    # Linux: writing 5 to clear_refs resets VmHWM to the current RSS (the peak of what follows)
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        pass


def qp_case(case):
    """``(network, loop, x0, xd, T, law, bounds)`` of an issue-9 QP row."""
    if case == "unstable32":
        sys.path.insert(0, str(common.ROOT / "tests"))
        from test_design_unstable import unstable_full

        pr = unstable_full(200)
        net, ad, Ad, x0, xd, T = pr.network, pr.alpha_d, pr.A_d, pr.x0, pr.xd, pr.horizon
    else:
        from bench_steering import stable_network

        net, x0, xd, _ = stable_network(128, 128, seed=2)
        rng = np.random.default_rng(9)
        ad, Ad, T = rng.uniform(0.2, 0.8, 128), -0.4 * np.eye(128) + 0.2 * rng.normal(size=(128, 128)) / np.sqrt(128), 1000
    feas = diagnose(net, ad, Ad)
    loop = achieved_loop(net, ad, Ad, feas.K)
    law = dict(K=feas.K, Bp=input_projector(net.B)[0], alpha=net.alpha, alpha_d=ad, memory=None,
               u_tilde_max=None, objective="u", verbose=False)
    if case == "corners128":
        x0, xd = 2.0 * np.sign(x0), 2.0 * np.sign(xd)
    free = energy._solve(loop, x0, xd, T, u_max=None, x_max=None, **law)
    bounds = {"u_max": 0.8 * float(np.abs(free.u).max()), "x_max": None}
    if case == "stable128":
        bounds["x_max"] = 0.95 * float(np.abs(free.x).max())
    elif case == "corners128":
        bounds["x_max"] = 2.002
    return net, loop, x0, xd, T, law, bounds


def child(case, formulation):
    """One QP solve, verified in double-double; JSON on stdout."""
    from ecogsteer.core.feedback import stabilising_gain
    from ecogsteer.core.verify import verify

    net, loop, x0, xd, T, law, bounds = qp_case(case)
    if formulation == "dense-uncapped":          # the dense working set without the issue-21 cap
        import resource

        energy._DENSE_MAX_ENTRIES, energy._DENSE_MAX_WORK, formulation = 1 << 62, float("inf"), "auto"
        resource.setrlimit(resource.RLIMIT_AS, (_BASELINE_ADDRESS_SPACE, _BASELINE_ADDRESS_SPACE))
    _reset_peak_rss()
    with threadpool_limits(1):
        t = time.perf_counter()
        try:
            q = energy._solve(loop, x0, xd, T, formulation=formulation, **law, **bounds)
        except MemoryError:
            print(json.dumps({"timeout": True, "seconds": time.perf_counter() - t, "peak_mb": _peak_rss_mb(),
                              "why": f"out of its {_BASELINE_ADDRESS_SPACE / 2 ** 30:.0f} GiB address space"}))
            return
        dt = time.perf_counter() - t
    out = {"seconds": dt, "peak_mb": _peak_rss_mb(), "formulation": q.formulation, "feasible": q.feasible,
           "objective": q.objective, "iterations": q.iterations, "certificate": q.certificate}
    gain = stabilising_gain(net.alpha, net.A, net.B)
    if gain.method == "none needed":
        ver, out["check"] = verify(net, x0, q.u, xd), "open loop"
    else:
        ver = verify(net, x0, q.u, xd, L=np.repeat(gain.L[None], T, axis=0), x_nominal=q.x)
        out["check"] = "tracking law around the QP trajectory"
    excess = float(np.abs(ver.u).max()) / bounds["u_max"] - 1
    if bounds["x_max"] is not None:
        excess = max(excess, float(np.abs(ver.x).max()) / bounds["x_max"] - 1)
    out["verified_error"] = float(ver.relative_error)
    out["bound_excess"] = max(excess, 0.0)
    print(json.dumps(out))


def _run_child(case, formulation, timeout=None):
    t = time.perf_counter()
    try:
        out = subprocess.run([sys.executable, __file__, "--child", case, formulation], capture_output=True,
                             text=True, check=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"timeout": True, "seconds": time.perf_counter() - t, "peak_mb": float("nan")}
    except subprocess.CalledProcessError as exc:
        if timeout is None:              # only the limited baseline may fail; the others must not
            raise
        last = (exc.stderr or "").strip().splitlines()[-1:] or ["no message"]
        return {"timeout": True, "seconds": time.perf_counter() - t, "peak_mb": float("nan"),
                "why": f"exit {exc.returncode}: {last[0][:120]}"}
    return json.loads(out.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    if "--child" in sys.argv:
        i = sys.argv.index("--child")
        child(sys.argv[i + 1], sys.argv[i + 2])
    else:
        from common import table
        print(table(run()))
