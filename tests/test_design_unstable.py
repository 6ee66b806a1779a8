"""Steering on unstable loops and long horizons (issue 9): rank, accurate design, feedback form.

Every claim is checked against references written in the tests: a long-double full-memory
simulation of the original network (open loop, or under the tracking law evaluated on the
extended-precision state), an mpmath minimum-energy solution, and the first blocks of C_T
by the brute-force recursion.
"""

import numpy as np
import pytest

from ecogsteer.core.design import steer
from ecogsteer.core.feedback import markov_realisation, stabilising_gain
from ecogsteer.core.model import DTLFON, stability_long_memory
from ecogsteer.core.problem import SteeringProblem
from ecogsteer.core.reachability import (gramian_info, impulse_blocks, min_energy_input, min_energy_prestabilised,
                                    reachability_rank)
from ecogsteer.io.results import read_steering, write_steering
from ecogsteer.core.steering import achieved_loop, diagnose

from helpers_core import brute_transition, psi
from helpers_extended import ld_growth, ld_simulate, mp_min_energy, needs_ld



def seizure_pair(T=1000):
    """2 channels: a stable pre-ictal network (α = 1.4) and an unstable ictal target (α = 1.8, 1.7)."""
    net = DTLFON([1.4, 1.4], [[-0.9, 0.2], [0.1, -1.0]])
    return SteeringProblem(net, [1.8, 1.7], [[-0.243, 0.3], [0.2, -0.243]], [1.0, -0.5], [0.5, 1.0], T)


def unstable_full(T, n=32, seed=0, a00=0.32):
    """Fully actuated (B = I) network that grows by ~6e11 in 200 steps (n = 32), and an unstable target."""
    rng = np.random.default_rng(seed)
    alpha = rng.uniform(0.3, 0.8, n)
    A = 0.1 * rng.normal(size=(n, n)) / np.sqrt(n) + np.diag(rng.uniform(-0.2, 0.05, n))
    A[0, 0], A[1, 1] = a00, 0.25
    ad = rng.uniform(0.3, 0.8, n)
    Ad = 0.1 * rng.normal(size=(n, n)) / np.sqrt(n) + np.diag(rng.uniform(-0.2, 0.05, n))
    Ad[2, 2] = 0.3
    return SteeringProblem(DTLFON(alpha, A), ad, Ad, rng.normal(size=n), rng.normal(size=n), T)


def unstable_partial(T=300):
    """n = 6, p = 3: an unstable network (growth ~1e11 over 300 steps), target A_d = A + B G."""
    rng = np.random.default_rng(1)
    n, p = 6, 3
    alpha = rng.uniform(0.3, 0.8, n)
    A = 0.3 * rng.normal(size=(n, n)) / np.sqrt(n) - 0.1 * np.eye(n)
    A[0, 0] += 0.5
    B = rng.normal(size=(n, p))
    Ad = A + B @ rng.normal(size=(p, n)) * 0.1
    return SteeringProblem(DTLFON(alpha, A, B), alpha, Ad, rng.normal(size=n), rng.normal(size=n), T)


def rel(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max())


# --------------------------------------------------------------------------- stable original, unstable target


@needs_ld
def test_seizure_pair_reaches_xd_open_loop_at_T1000():
    pr = seizure_pair()
    net = pr.network
    assert stability_long_memory(net.alpha, net.A).stable
    assert not stability_long_memory(pr.alpha_d, pr.A_d).stable
    assert ld_growth(pr.alpha_d, pr.A_d, 1000) >= 1e12          # the ictal target grows ~1e13
    r = steer(pr)
    s = r.summary
    assert s["design_algorithm"] == "prestabilised" and s["reachability_rank"] == 2
    assert s["state_reachable"]
    x, _ = ld_simulate(net.alpha, net.A, net.B, pr.x0, r.u)     # the applied u, open loop, long double
    assert np.linalg.norm(x[-1].astype(float) - pr.xd) <= 1e-8 * np.linalg.norm(pr.xd)
    assert not s["feedback_design"]["needed"] and "L" not in r.arrays()  # the pre-ictal network does not grow
    assert s["status"] == "ok"                                     # verified by the double-double replay
    # ũ is the target network's input: the target under ũ follows the same trajectory to the end
    xt, _ = ld_simulate(pr.alpha_d, pr.A_d, net.B, pr.x0, r.u_tilde)
    assert np.abs(xt[:400].astype(float) - x[:400].astype(float)).max() <= 1e-9


def test_seizure_pair_design_matches_mpmath_minimum_energy():
    pr = seizure_pair(T=400)            # the target grows ~1e6 here; κ(W_T) ~ 1e12
    W = gramian_info(np.asarray(min_energy_input(pr.target.loop(), pr.x0, pr.xd, 400, method="gramian").gramian))
    assert W.condition > 1e8            # today's fast path would not be taken
    r = steer(pr)
    assert r.summary["design_algorithm"] == "prestabilised"
    ref = mp_min_energy(pr.alpha_d, pr.A_d, pr.network.B, pr.x0, pr.xd, 400)
    assert rel(r.u_tilde, ref) <= 1e-9


def test_unstable_original_minimum_energy_matches_mpmath():
    pr = unstable_full(200, n=4, seed=3, a00=0.6)
    net = pr.network
    assert ld_growth(net.alpha, net.A, 200) > 1e11
    r = steer(pr)
    assert r.summary["design_algorithm"] == "prestabilised"
    ref = mp_min_energy(pr.alpha_d, pr.A_d, net.B, pr.x0, pr.xd, 200, dps=60)
    assert rel(r.u_tilde, ref) <= 1e-9


# --------------------------------------------------------------------------- unstable original networks


@needs_ld
@pytest.mark.parametrize("T", [200, 600])
def test_fully_actuated_unstable_original_rank_and_feedback(T):
    pr = unstable_full(T)
    net = pr.network
    assert ld_growth(net.alpha, net.A, 200) >= 1e11
    r = steer(pr)
    s = r.summary
    assert s["reachability_rank"] == 32 and s["state_reachable"]
    assert s["reachability_margin"] > 0.1
    arrays = r.arrays()
    L, xn = arrays["L"], arrays["x_nominal"]
    assert L.shape == (T, 32, 32) and xn.shape == (T + 1, 32)
    assert stability_long_memory(net.alpha, net.A - net.B @ L[0]).stable   # error dynamics
    assert np.allclose(L, L[:1])
    x, _ = ld_simulate(net.alpha, net.A, net.B, pr.x0, r.u, L=L, x_nominal=xn)
    assert np.linalg.norm(x[-1].astype(float) - pr.xd) <= 1e-8 * np.linalg.norm(pr.xd)
    assert np.abs(x.astype(float) - xn).max() <= 1e-10 * np.abs(xn).max()  # it tracks the design
    fb = s["feedback_design"]
    assert fb["needed"] and fb["available"] and fb["original_amplification"] > 1e10
    assert fb["closed_loop_final_error_relative"] <= 1e-12
    # the open-loop input cannot be accurate here (ε × amplification), the tracking law is
    assert s["status"] in ("inaccurate", "unverified") and s["feedback_status"] == "ok"


@needs_ld
def test_partially_actuated_unstable_rank_and_feedback():
    pr = unstable_partial()
    net = pr.network
    assert ld_growth(net.alpha, net.A, 300) >= 1e10
    r = steer(pr)
    s = r.summary
    # rank 6 for every T >= 3: [B, G_1 B, G_2 B] (columns of C_T) already has rank 6
    At = [(net.A if j == 0 else 0) - np.diag([psi(a, j + 1) for a in net.alpha]) for j in range(2)]
    G = brute_transition(At, 2)
    first = np.hstack([g @ net.B for g in G])
    sv = np.linalg.svd(first, compute_uv=False)
    assert sv[-1] / sv[0] > 1e-3
    assert s["reachability_rank"] == 6 and s["state_reachable"]
    arrays = r.arrays()
    assert stability_long_memory(net.alpha, net.A - net.B @ arrays["L"][0]).stable
    x, _ = ld_simulate(net.alpha, net.A, net.B, pr.x0, r.u, L=arrays["L"], x_nominal=arrays["x_nominal"])
    assert np.linalg.norm(x[-1].astype(float) - pr.xd) <= 1e-8 * np.linalg.norm(pr.xd)
    assert s["feedback_status"] == "ok"


def test_rank_is_not_fooled_by_growth():
    pr = unstable_full(600)
    feas = diagnose(pr.network, pr.alpha_d, pr.A_d)
    H = impulse_blocks(achieved_loop(pr.network, pr.alpha_d, pr.A_d, feas.K), 600)   # grows ~1e38
    assert gramian_info(np.einsum("kip,kjp->ij", H, H)).rank < 32                     # the squared Gramian is fooled
    info = reachability_rank(H)
    assert info.rank == 32 and info.margin > 1e-3


def test_rank_deficient_reachability_is_still_detected():
    # the third state is neither actuated nor coupled: rank 2 at any horizon, growth or not
    A = np.array([[0.4, 0.1, 0.0], [0.0, 0.3, 0.0], [0.0, 0.0, -0.2]])
    net = DTLFON([0.5, 0.6, 0.4], A, np.array([[1.0], [0.5], [0.0]]))
    info = reachability_rank(impulse_blocks(net.loop(), 300))
    assert info.rank == 2


# --------------------------------------------------------------------------- the pieces


def test_prestabilised_agrees_with_gramian_where_that_is_well_conditioned():
    rng = np.random.default_rng(5)
    n = 8
    net = DTLFON(rng.uniform(0.2, 0.8, n), -0.5 * np.eye(n) + 0.2 * rng.normal(size=(n, n)) / np.sqrt(n),
                 rng.normal(size=(n, n)))
    ad, Ad = rng.uniform(0.2, 0.8, n), -0.4 * np.eye(n) + 0.2 * rng.normal(size=(n, n)) / np.sqrt(n)
    x0, xd = rng.normal(size=n), rng.normal(size=n)
    feas = diagnose(net, ad, Ad)
    loop = achieved_loop(net, ad, Ad, feas.K)
    for T in (60, 400):
        g = min_energy_input(loop, x0, xd, T)
        assert g.algorithm == "gramian-cholesky" and g.condition < 1e4
        pme = min_energy_prestabilised(net, x0, xd, T, np.zeros((n, n)), K=feas.K, alpha_d=ad)
        assert rel(pme.u_tilde, g.u_tilde) <= 1e-9
        assert np.linalg.norm(pme.x[-1] - xd) <= 1e-14 * np.linalg.norm(xd)


def test_stable_problem_keeps_the_fast_path():
    rng = np.random.default_rng(2)
    n = 5
    net = DTLFON(rng.uniform(0.2, 0.8, n), -0.5 * np.eye(n) + 0.1 * rng.normal(size=(n, n)), np.eye(n))
    pr = SteeringProblem(net, rng.uniform(0.2, 0.8, n), -0.4 * np.eye(n), rng.normal(size=n),
                         rng.normal(size=n), 300)
    r = steer(pr)
    assert r.summary["design_algorithm"] == "gramian-cholesky"
    assert r.summary["final_error_relative"] <= 1e-14
    assert not r.summary["feedback_design"]["needed"] and r.summary["status"] == "ok"


def test_stabilising_gain_candidates_pass_the_exact_test():
    pr = unstable_partial()
    net = pr.network
    assert not stability_long_memory(net.alpha, net.A).stable
    g = stabilising_gain(net.alpha, net.A, net.B)
    assert g.found and "LQR" in g.method
    assert stability_long_memory(net.alpha, net.A - net.B @ g.L).stable
    stable = stabilising_gain(net.alpha, -0.5 * np.eye(6), net.B)
    assert stable.method == "none needed" and not np.any(stable.L)


def test_markov_realisation_keeps_the_static_gain():
    # Σ_j Ã_j over all lags is A − Σ_{j>=1} ψ(α, j) = A + I; the realisation lumps the tail exactly
    alpha, A, B = [0.3, 0.7], np.array([[0.1, 0.2], [-0.3, 0.05]]), np.eye(2)
    for m in (1, 3, 8):
        F, _ = markov_realisation(alpha, A, B, m)
        blocks = F[:2].reshape(2, m, 2).transpose(1, 0, 2)
        assert np.allclose(blocks.sum(axis=0), A + np.eye(2), atol=1e-13)


def test_steering_files_carry_the_feedback_form(tmp_path):
    pr = unstable_partial(T=120)
    r = steer(pr)
    write_steering(tmp_path, r)
    arrays, summary = read_steering(tmp_path)
    assert arrays["L"].shape == (120, 3, 6) and arrays["x_nominal"].shape == (121, 6)
    assert summary["feedback_design"]["available"] and summary["design_algorithm"] in ("prestabilised", "gramian-cholesky")


def test_cli_writes_the_feedback_form_and_the_report_names_the_gain(tmp_path):
    from ecogsteer.cli import main
    from ecogsteer.core.problem import write_problem
    from ecogsteer.viz.report import _verification_rows

    prob = write_problem(tmp_path / "p.toml", unstable_partial(T=150))
    assert main(["steer", str(prob), "--out", str(tmp_path / "out")]) == 0
    arrays, summary = read_steering(tmp_path / "out")
    assert arrays["L"].shape == (150, 3, 6) and arrays["x_nominal"].shape == (151, 6)
    assert summary["feedback_status"] == "ok"
    rows = dict(_verification_rows(summary, arrays))
    assert "gain: LQR" in rows["feedback law"]
