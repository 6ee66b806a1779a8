"""The matrix-free energy QP with input and state bounds (issue 21, item 3).

Reference: Clarabel on the full sparse formulation (every variable, the dynamics as equality rows)
and the dense condensed interior point.  Every solution is checked on its own: the bounds on the
returned input and on a long-double simulation, the terminal state, and the certificate that the
solver reports (duality gap, double-double replay).
"""

import numpy as np
import pytest

from ecogsteer.core import qp as energy
from ecogsteer.core.design import steer
from ecogsteer.core.model import DTLFON, propagate
from ecogsteer.core.problem import QPConstraints, SteeringProblem
from ecogsteer.core.qp_matrix_free import network_operators
from ecogsteer.core.reachability import reachability_matrix
from ecogsteer.core.steering import achieved_loop, diagnose, input_projector
from ecogsteer.safety import steering_memory

from helpers_extended import EXTENDED, ld_simulate


def bounded_problem(n, T, seed, u_frac=0.9, x_max=2.002):
    """A stable network steered between ±2 corners: the state bound ``x_max`` binds near the ends."""
    rng = np.random.default_rng(seed)
    net = DTLFON(rng.uniform(0.2, 0.8, n), -0.5 * np.eye(n) + 0.2 * rng.normal(size=(n, n)) / np.sqrt(n),
                 rng.normal(size=(n, n)))
    ad = rng.uniform(0.2, 0.8, n)
    Ad = -0.4 * np.eye(n) + 0.2 * rng.normal(size=(n, n)) / np.sqrt(n)
    x0, xd = 2 * np.sign(rng.normal(size=n)), 2 * np.sign(rng.normal(size=n))
    feas = diagnose(net, ad, Ad)
    loop = achieved_loop(net, ad, Ad, feas.K)
    law = dict(K=feas.K, Bp=input_projector(net.B)[0], alpha=net.alpha, alpha_d=ad, memory=None,
               u_tilde_max=None, objective="u", verbose=False)
    free = energy._solve(loop, x0, xd, T, u_max=None, x_max=None, **law)
    bounds = dict(u_max=None if u_frac is None else u_frac * float(np.abs(free.u).max()), x_max=x_max)
    return net, ad, Ad, loop, x0, xd, law, bounds


def test_products_with_G_and_its_transpose_match_the_reachability_blocks():
    rng = np.random.default_rng(3)
    n, T = 4, 30
    net = DTLFON(rng.uniform(0.2, 0.8, n), -0.5 * np.eye(n) + 0.2 * rng.normal(size=(n, n)), rng.normal(size=(n, 3)))
    H = propagate(net.loop(), net.B, horizon=T - 1)
    forward, adjoint = network_operators(H)
    u, y = rng.normal(size=(T, 3)), rng.normal(size=(T, n))
    x = forward(u)
    # x[k] = C_k u[:k] with the time-ordered reachability matrix of horizon k
    for k in (1, 7, T):
        assert np.allclose(x[k - 1], reachability_matrix(net, k) @ u[:k].ravel(), rtol=1e-12, atol=1e-12)
    assert np.allclose(x, propagate(net.loop(), np.zeros(n), u @ net.B.T)[1:], rtol=1e-12, atol=1e-12)
    assert np.vdot(x, y) == pytest.approx(np.vdot(u, adjoint(y)), rel=1e-12)


@pytest.mark.parametrize("n, T, seed, u_frac", [(6, 60, 7, 0.8), (8, 50, 2, 0.8), (4, 40, 3, 0.8), (8, 60, 4, 0.9),
                                                  (6, 60, 7, None)])
def test_matrix_free_matches_clarabel_with_both_bounds_binding(n, T, seed, u_frac):
    net, ad, Ad, loop, x0, xd, law, b = bounded_problem(n, T, seed, u_frac)
    ref = energy._solve(loop, x0, xd, T, formulation="full", **law, **b)
    mf = energy._solve(loop, x0, xd, T, formulation="matrix-free", **law, **b)
    assert ref.feasible and mf.feasible and mf.status == "solved" and mf.formulation == "condensed-matrix-free"
    # both bounds bind at the reference solution (the test exercises the state bounds)
    assert np.sum(np.abs(ref.x[1:T]) >= b["x_max"] * (1 - 1e-6)) >= 1
    assert u_frac is None or np.sum(np.abs(ref.u) >= b["u_max"] * (1 - 1e-6)) >= 1
    # stated tolerance: objective to 1e-7 (Clarabel's own accuracy is ~1e-8), u to 1e-5 of its peak
    assert mf.objective == pytest.approx(ref.objective, rel=1e-7)
    assert np.abs(mf.u - ref.u).max() <= 1e-5 * np.abs(ref.u).max()
    assert np.abs(mf.u_tilde - ref.u_tilde).max() <= 1e-5 * np.abs(ref.u_tilde).max()
    # the certificate: gap, and the double-double replay of the bounds and of x[T]
    c = mf.certificate
    assert c["status"] == "solved" and 0 <= c["relative_gap"] <= 1e-7
    assert c["lower_bound"] <= ref.objective * (1 + 1e-8)
    assert c["verified_error"] <= 1e-8 and c["bound_excess"] <= 0.0
    # and on their own: bounds exactly, terminal state by a float64 and a long-double simulation
    assert u_frac is None or np.abs(mf.u).max() <= b["u_max"]
    x = propagate(net.loop(), x0, mf.u @ net.B.T)
    assert np.abs(x[1:T]).max() <= b["x_max"] * (1 + 1e-12)
    assert np.linalg.norm(x[T] - xd) <= 1e-9 * np.linalg.norm(xd)
    if EXTENDED:
        xl, _ = ld_simulate(net.alpha, net.A, net.B, x0, mf.u)
        assert np.abs(xl[1:T].astype(float)).max() <= b["x_max"] * (1 + 1e-12)
        assert np.linalg.norm(xl[T].astype(float) - xd) <= 1e-9 * np.linalg.norm(xd)


def test_infeasible_bounds_give_a_certified_status():
    net, ad, Ad, loop, x0, xd, law, b = bounded_problem(6, 60, 2, u_frac=0.8)
    mf = energy._solve(loop, x0, xd, 60, formulation="matrix-free", **law, **b)
    assert mf.status == "infeasible" and not mf.feasible and mf.u is None
    assert "admit no solution" in mf.message and "weak duality" in mf.message
    assert mf.certificate["status"] == "infeasible"
    dense = energy._solve(loop, x0, xd, 60, formulation="auto", **law, **b)
    assert dense.status == "infeasible"


def test_dispatch_hands_a_large_working_set_to_the_matrix_free_solver(monkeypatch):
    net, ad, Ad, loop, x0, xd, law, b = bounded_problem(6, 60, 7, u_frac=0.8)
    dense = energy._solve(loop, x0, xd, 60, formulation="auto", **law, **b)
    assert dense.formulation == "condensed"
    monkeypatch.setattr(energy, "_DENSE_MAX_ENTRIES", 60 * 6)      # one dense row is too many
    auto = energy._solve(loop, x0, xd, 60, formulation="auto", **law, **b)
    assert auto.formulation == "condensed-matrix-free" and auto.status == "solved"
    assert "state bounds of the dense working set" in auto.certificate["reason"]
    assert auto.objective == pytest.approx(dense.objective, rel=1e-7)
    # end to end: steer() takes the same path, and its own double-double verification agrees
    pr = SteeringProblem(net, ad, Ad, x0, xd, 60, method="qp", constraints=QPConstraints(**b))
    r = steer(pr)
    assert r.summary["status"] in ("ok", "parameters_unreachable") and r.summary["qp"]["feasible"]
    assert r.summary["final_error"] <= 1e-8 * np.linalg.norm(xd)
    assert np.abs(r.u).max() <= b["u_max"] and np.abs(r.x[1:60]).max() <= b["x_max"] * (1 + 1e-12)


def test_matrix_free_needs_a_state_bound():
    net, ad, Ad, loop, x0, xd, law, b = bounded_problem(4, 30, 5)
    with pytest.raises(ValueError, match="needs x_max"):
        energy._solve(loop, x0, xd, 30, formulation="matrix-free", u_max=b["u_max"], x_max=None, **law)


def test_the_qp_at_scale_is_not_refused_by_the_memory_estimate():
    est = steering_memory(128, 128, 1000, "qp")
    assert est < 4 * 2 ** 30                       # was 8 (T p)² ≈ 122 GiB
    assert est > steering_memory(128, 128, 1000)    # the QP's own arrays are counted


def test_an_unfinished_solve_says_what_it_showed(monkeypatch):
    from ecogsteer.core import qp_matrix_free as mf

    net, ad, Ad, loop, x0, xd, law, b = bounded_problem(8, 50, 2, u_frac=0.8)
    plant = energy._plant_loop(loop, law["K"], law["Bp"], law["alpha"], law["alpha_d"], None)
    H = propagate(plant, plant.B, horizon=49)
    terminal = energy._terminal_rows(plant, H, x0, xd, 50)
    monkeypatch.setattr(mf, "_PDAS_FIRST", 10 ** 9)                  # dual ascent only
    r = mf.solve_matrix_free(plant, x0, xd, 50, b["u_max"], b["x_max"], terminal, H, max_iter=10)
    assert r.status in ("feasible", "stalled") and r.iterations == 10
    assert "stopped" in r.message or "no feasible point" in r.message
    if r.status == "stalled":
        assert r.u is None
    else:                                  # a verified feasible point with an honest gap
        assert r.gap > mf._GAP_TOL and r.bound_excess <= 0 and r.verified_error <= 1e-8


def test_fewer_inputs_than_states_matches_clarabel():
    rng = np.random.default_rng(1)
    n, p, T = 6, 3, 60
    net = DTLFON(rng.uniform(0.2, 0.8, n), -0.5 * np.eye(n) + 0.2 * rng.normal(size=(n, n)) / np.sqrt(n),
                 rng.normal(size=(n, p)))
    ad = rng.uniform(0.2, 0.8, n)
    Ad = -0.4 * np.eye(n) + 0.2 * rng.normal(size=(n, n)) / np.sqrt(n)
    x0, xd = 2 * np.sign(rng.normal(size=n)), 0.5 * rng.normal(size=n)
    feas = diagnose(net, ad, Ad)
    loop = achieved_loop(net, ad, Ad, feas.K)
    law = dict(K=feas.K, Bp=input_projector(net.B)[0], alpha=net.alpha, alpha_d=ad, memory=None,
               u_tilde_max=None, objective="u", verbose=False)
    free = energy._solve(loop, x0, xd, T, u_max=None, x_max=None, **law)
    b = dict(u_max=0.85 * np.abs(free.u).max(), x_max=max(0.8 * np.abs(free.x[1:T]).max(), 2.002))
    ref = energy._solve(loop, x0, xd, T, formulation="sparse", **law, **b)
    mf = energy._solve(loop, x0, xd, T, formulation="matrix-free", **law, **b)
    assert mf.status == "solved" and np.sum(np.abs(ref.x[1:T]) >= b["x_max"] * (1 - 1e-6)) >= 1
    assert mf.objective == pytest.approx(ref.objective, rel=1e-7)
    assert np.abs(mf.u - ref.u).max() <= 1e-5 * np.abs(ref.u).max()
    assert mf.certificate["verified_error"] <= 1e-8 and mf.certificate["bound_excess"] <= 0.0


@pytest.mark.parametrize("qp_status, want", [("stalled", "qp_unsolved"), ("infeasible", "qp_infeasible")])
def test_a_qp_without_a_certificate_is_unsolved_not_infeasible(monkeypatch, qp_status, want):
    """The status of steer() claims infeasibility only where a solver certified it."""
    import ecogsteer.core.qp as qp_module

    net, ad, Ad, loop, x0, xd, law, b = bounded_problem(4, 30, 5)

    def stopped(*args, **kwargs):
        return energy.QPResult(qp_status, False, None, None, None, None, 10, 0.1, "stopped (test)")

    monkeypatch.setattr(qp_module, "solve_energy_qp", stopped)
    r = steer(SteeringProblem(net, ad, Ad, x0, xd, 30, method="qp", constraints=QPConstraints(**b)))
    assert r.summary["status"] == want and r.summary["qp"]["status"] == qp_status
    assert "stopped (test)" in r.summary["message"]
