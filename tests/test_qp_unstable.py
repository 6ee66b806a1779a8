"""The energy QP on unstable networks and at scale (issue 9): the condensed interior point.

References: Clarabel on the sparse lifted formulation (dynamics as equality rows, no transition
powers), Clarabel on the condensed problem, and long-double simulations of the original network
(open loop, or under the tracking law) that check the bounds and the terminal state.
"""

import numpy as np
import pytest
import scipy.sparse as sp

from ecogsteer.core import qp as energy
from ecogsteer.core.design import steer
from ecogsteer.core.model import DTLFON, stability_long_memory
from ecogsteer.core.problem import QPConstraints, SteeringProblem
from ecogsteer.core.steering import achieved_loop, diagnose, input_projector

from helpers_extended import ld_growth, ld_simulate, needs_ld
from test_design_unstable import unstable_full



def law_args(pr):
    net = pr.network
    feas = diagnose(net, pr.alpha_d, pr.A_d)
    loop = achieved_loop(net, pr.alpha_d, pr.A_d, feas.K)
    args = dict(K=feas.K, Bp=input_projector(net.B)[0], alpha=net.alpha, alpha_d=pr.alpha_d, memory=None,
                u_tilde_max=None, objective="u", verbose=False)
    return loop, args


def test_interior_point_matches_clarabel_on_dense_rows_and_a_box():
    import clarabel

    rng = np.random.default_rng(80)
    N, me, mg = 300, 5, 7
    E = rng.normal(size=(me, N))
    G = rng.normal(size=(mg, N))
    v0 = rng.normal(size=N)
    e, h = E @ v0, G @ v0 - 0.5
    box = 0.7 * np.abs(v0).max()
    status, v, _, _, _ = energy._interior_point(E, e, G, h, box)
    assert status == "solved"
    A = sp.vstack([sp.csc_matrix(E), sp.csc_matrix(G), sp.identity(N), -sp.identity(N)]).tocsc()
    b = np.concatenate([e, h, np.full(2 * N, box)])
    s = clarabel.DefaultSettings()
    s.verbose = False
    sol = clarabel.DefaultSolver(sp.csc_matrix(2 * sp.identity(N)), np.zeros(N), A, b,
                                 [clarabel.ZeroConeT(me), clarabel.NonnegativeConeT(mg + 2 * N)], s).solve()
    ref = np.asarray(sol.x)
    assert v @ v == pytest.approx(ref @ ref, rel=1e-8)
    assert np.abs(v - ref).max() <= 1e-5 * np.abs(ref).max()
    assert np.abs(E @ v - e).max() <= 1e-10 and np.all(G @ v <= h + 1e-10) and np.abs(v).max() <= box * (1 + 1e-12)


@needs_ld
def test_input_bound_on_an_unstable_network_matches_the_lifted_formulation_and_holds_under_feedback():
    pr = unstable_full(100, n=8, seed=4, a00=0.45)
    net = pr.network
    assert ld_growth(net.alpha, net.A, 100) > 1e11
    loop, args = law_args(pr)
    free = energy._solve(loop, pr.x0, pr.xd, 100, u_max=None, x_max=None, **args)
    u_max = 0.8 * float(np.abs(free.u).max())
    a = energy._solve(loop, pr.x0, pr.xd, 100, u_max=u_max, x_max=None, formulation="auto", **args)
    b = energy._solve(loop, pr.x0, pr.xd, 100, u_max=u_max, x_max=None, formulation="sparse", **args)
    assert a.formulation == "condensed" and b.formulation == "sparse"
    assert a.objective == pytest.approx(b.objective, rel=1e-8)
    assert np.abs(a.u - b.u).max() <= 1e-5 * u_max
    assert np.abs(a.u).max() <= u_max                                    # exactly on or inside
    # end to end: the feedback form tracks the QP's trajectory; check it in long double
    prq = SteeringProblem(net, pr.alpha_d, pr.A_d, pr.x0, pr.xd, 100, method="qp",
                          constraints=QPConstraints(u_max=u_max))
    r = steer(prq)
    arrays = r.arrays()
    assert r.summary["qp"]["feasible"] and r.summary["feedback_design"]["available"]
    assert r.summary["feedback_status"] == "ok"
    assert stability_long_memory(net.alpha, net.A - net.B @ arrays["L"][0]).stable
    x, ua = ld_simulate(net.alpha, net.A, net.B, pr.x0, r.u, L=arrays["L"], x_nominal=arrays["x_nominal"])
    assert np.linalg.norm(x[-1].astype(float) - pr.xd) <= 1e-8 * np.linalg.norm(pr.xd)
    assert float(np.abs(ua).max()) <= u_max * (1 + 1e-9)


@needs_ld
def test_input_and_state_bounds_on_a_stable_network_hold_in_long_double():
    rng = np.random.default_rng(81)
    n, T = 12, 200
    net = DTLFON(rng.uniform(0.2, 0.8, n), -0.5 * np.eye(n) + 0.2 * rng.normal(size=(n, n)) / np.sqrt(n),
                 np.eye(n) + 0.2 * rng.normal(size=(n, n)))
    pr = SteeringProblem(net, rng.uniform(0.2, 0.8, n), -0.4 * np.eye(n) + 0.2 * rng.normal(size=(n, n)) / np.sqrt(n),
                         rng.normal(size=n), rng.normal(size=n), T)
    loop, args = law_args(pr)
    free = energy._solve(loop, pr.x0, pr.xd, T, u_max=None, x_max=None, **args)
    bounds = {"u_max": 0.8 * float(np.abs(free.u).max()), "x_max": 0.95 * float(np.abs(free.x).max())}
    a = energy._solve(loop, pr.x0, pr.xd, T, formulation="auto", **args, **bounds)
    b = energy._solve(loop, pr.x0, pr.xd, T, formulation="condensed-clarabel", **args, **bounds)
    assert a.formulation == "condensed" and a.feasible and b.feasible
    assert a.objective == pytest.approx(b.objective, rel=1e-6)
    x, _ = ld_simulate(net.alpha, net.A, net.B, pr.x0, a.u)
    xf = x.astype(float)
    assert np.linalg.norm(xf[-1] - pr.xd) <= 1e-12 * np.linalg.norm(pr.xd)
    assert np.abs(a.u).max() <= bounds["u_max"] and np.abs(xf).max() <= bounds["x_max"] * (1 + 1e-9)
    assert np.abs(xf).max() >= bounds["x_max"] * (1 - 1e-6)               # the state bound binds
