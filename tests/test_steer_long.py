"""Steering at clinical horizons (issue 21): unstable targets, memory feedback for α > 2, one open-loop limit.

Every claim is checked against the long-double full-memory replay of tests/helpers_extended.py
(written from the model, not the package): open loop for a stable original network, the memory law
``u_k = u[k] − Σ_j L_history[k, j](x[k−j] − x_nominal[k−j])`` evaluated on the extended-precision state
for an unstable one.
"""

import warnings

import numpy as np
import pytest

from ecogsteer.core.design import steer
from ecogsteer.core.feedback import deadbeat_loop, memory_gain, open_loop_limit, stabilising_gain
from ecogsteer.core.model import DTLFON, stability_long_memory
from ecogsteer.core.problem import SteeringProblem
from ecogsteer.core.verify import simulate_dd, verify
from ecogsteer.io.results import read_steering, write_steering

from helpers_extended import EXTENDED, ld_simulate, needs_ld



def ld_error(pr, r, law=True):
    """Relative ‖x[T] − x_d‖ of the long-double replay: the memory law when the result has one, else open loop."""
    net = pr.network
    a = r.arrays()
    if law and "L_history" in a:
        x, _ = ld_simulate(net.alpha, net.A, net.B, pr.x0, r.u, L=a["L_history"], x_nominal=a["x_nominal"])
    else:
        x, _ = ld_simulate(net.alpha, net.A, net.B, pr.x0, r.u)
    scale = max(np.linalg.norm(pr.xd), np.linalg.norm(pr.x0))
    return float(np.linalg.norm(x[-1].astype(float) - pr.xd) / scale)


def stable_plant_twin_target(T):
    """The issue's failing class: a stable pre-ictal plant, an ictal target whose two channels grow alike
    (α_d = 2.2), so κ(W_T) stays small while the target amplifies by ~1e7 (T = 400) to beyond 1e16."""
    net = DTLFON([1.47, 1.43], [[-0.031, 0.0], [0.0, -0.022]])
    return SteeringProblem(net, [2.2, 2.2], [[-0.05, 0.01], [0.01, -0.05]], [68.3, -24.6], [-116.9, 164.0], T,
                           sfreq=400.0)


def random_pair(n, p, T, plant_unstable, seed=0):
    """B = [I_p; 0]. Actuated channels: α ∈ (2.05, 2.28) in the unstable network, 1.5 in the stable one;
    unactuated channels keep a stable α ∈ (1.3, 1.6) and hear the actuated ones. A_d = A − B K."""
    rng = np.random.default_rng(seed)
    high, low = rng.uniform(2.05, 2.28, p), np.full(p, 1.5)
    rest = rng.uniform(1.3, 1.6, n - p)
    A = np.diag(rng.uniform(-0.4, -0.2, n)) + 0.02 * rng.normal(size=(n, n)) / np.sqrt(n)
    A[p:, :p] += 0.1 * rng.normal(size=(n - p, p)) / np.sqrt(p)
    B = np.zeros((n, p))
    B[:p, :p] = np.eye(p)
    Ad = A - B @ (0.01 * rng.normal(size=(p, n)))
    alpha, alpha_d = (np.r_[high, rest], np.r_[low, rest]) if plant_unstable else (np.r_[low, rest], np.r_[high, rest])
    return SteeringProblem(DTLFON(alpha, A, B), alpha_d, Ad, 10 * rng.normal(size=n), 10 * rng.normal(size=n), T)


# --------------------------------------------------------------------------- 1. stable plant, unstable target


@needs_ld
@pytest.mark.parametrize("T", [400, 1000, 2000, 4000])
def test_stable_plant_reaches_xd_however_unstable_the_target(T):
    pr = stable_plant_twin_target(T)
    assert stability_long_memory(pr.network.alpha, pr.network.A).stable
    r = steer(pr)
    s = r.summary
    assert s["status"] == "ok", s["message"]
    # the Gramian is well conditioned at T = 400 and 1000, yet the recursion through the target is not accurate
    assert s["design_algorithm"] == "prestabilised"
    if T <= 1000:
        assert s["gramian_condition"] is not None and "design loop amplifies" in s["design_choice"]
    assert ld_error(pr, r) <= 1e-8
    assert s["peak_x"] < 2e8                                # the exact optimum, not rounding grown by 1e16


def test_gramian_kept_when_the_target_does_not_amplify_the_recursion():
    r = steer(stable_plant_twin_target(100))
    assert r.summary["design_algorithm"] == "gramian-cholesky" and r.summary["status"] == "ok"
    assert "recursion floor" in r.summary["design_choice"]


@needs_ld
@pytest.mark.parametrize("n, p, T", [(32, 32, 400), (6, 3, 1000)])
def test_stable_plant_alpha_above_2_target_n32_and_partial(n, p, T):
    pr = random_pair(n, p, T, plant_unstable=False, seed=3)
    net = pr.network
    assert stability_long_memory(net.alpha, net.A).stable
    assert not stability_long_memory(pr.alpha_d, pr.A_d).stable
    r = steer(pr)
    s = r.summary
    assert s["status"] in ("ok", "parameters_unreachable"), s["message"]
    assert s["design_algorithm"] == "prestabilised"
    assert ld_error(pr, r) <= 1e-8


# --------------------------------------------------------------------------- 2. unstable α > 2 plant: memory law


def test_no_static_gain_above_alpha_2_but_a_deadbeat_memory_gain():
    alpha, A = [2.17, 1.99], [[-0.055, 0.0], [0.0, -0.0086]]
    assert not stabilising_gain(alpha, A, np.eye(2)).found
    g = memory_gain(alpha, A, np.eye(2), 1000)
    assert g.found and g.method.startswith("deadbeat") and g.closed_loop_bound < 4 / 3
    # closed loop e[k+1] = −Σ_{j>J} D_{j+1} e[k−j]: L_0 = A − D_1, L_j = −D_{j+1}
    psi1 = -np.asarray(alpha)
    assert np.allclose(g.L[0], np.asarray(A) - np.diag(psi1))
    assert g.history(5).shape == (5, g.lags + 1, 2, 2)
    with pytest.raises(ValueError, match="horizon"):
        memory_gain(alpha, A, np.eye(2), 0)


@needs_ld
@pytest.mark.parametrize("n, p, T", [(2, 2, 1000), (4, 2, 1000), (32, 32, 400), (32, 16, 400)])
def test_alpha_above_2_plant_reaches_xd_with_the_memory_law(n, p, T, tmp_path):
    pr = random_pair(n, p, T, plant_unstable=True, seed=1)
    net = pr.network
    assert not stabilising_gain(net.alpha, net.A, net.B).found
    r = steer(pr)
    s = r.summary
    fd = s["feedback_design"]
    assert fd["needed"] and fd["available"] and fd["law"] == "memory"
    assert fd["memory_gain"]["method"].startswith("deadbeat" if p == n else "LQR")
    # the open-loop u cannot, the law can: both verified, both said
    assert s["status"] in ("inaccurate", "unverified")
    assert s["feedback_status"] == "ok" and s["feedback"]["final_error_relative"] <= 1e-8
    assert "The open-loop u cannot reach x_d" in s["message"] and "the feedback law can" in s["message"]
    assert ld_error(pr, r) <= 1e-8                                  # independent replay of the law
    assert ld_error(pr, r, law=False) > 1e-8                        # ... and of the open-loop u
    # one open-loop limit
    assert fd["open_loop_limit_relative"] == s["open_loop_limit_relative"]
    # the contract: L_history (T, J+1, p, n) and x_nominal (T+1, n) in steering.npz; no static L
    write_steering(tmp_path, r)
    arrays, summary = read_steering(tmp_path)
    J = fd["memory_gain"]["lags"]
    assert arrays["L_history"].shape == (T, J + 1, p, n) and arrays["x_nominal"].shape == (T + 1, n)
    assert "L" not in arrays
    v = verify(net, pr.x0, arrays["u"], pr.xd, L=arrays["L_history"], x_nominal=arrays["x_nominal"])
    assert v.reached
    # what the summary and the report call the law: the memory law, not the static one
    assert s["feedback"]["input"].startswith(f"memory law u[k] - sum_{{j<={J}}} L_history[k, j]")
    from ecogsteer.viz.report import _verification_rows

    row = dict(_verification_rows(s, {"alpha": net.alpha, "A": net.A, "alpha_d": pr.alpha_d, "A_d": pr.A_d}))
    assert "L_history[k, j]" in row["feedback law"] and "L_history and x_nominal in steering.npz" in row["feedback law"]


@needs_ld
def test_alpha_above_2_plant_and_unstable_target_prestabilised_by_the_memory_gain():
    """Both networks unstable (α > 2): the nominal pair comes from the deadbeat closed loop, not a recursion
    through the unstable target; the law reaches x_d where the thin-QR Gramian route missed by 1.8e6."""
    net = DTLFON([2.17, 1.99], [[-0.055, 0.0], [0.0, -0.0086]])
    pr = SteeringProblem(net, [2.25, 2.1], [[-0.02, 0.01], [0.01, -0.03]], [94.2, -119.4], [61.3, -19.7], 2000)
    r = steer(pr)
    s = r.summary
    assert s["design_algorithm"] == "prestabilised" and "memory gain" in s["design_choice"]
    assert s["feedback_status"] == "ok"
    assert ld_error(pr, r) <= 1e-8
    g = memory_gain(net.alpha, net.A, net.B, 10)
    with pytest.raises(ValueError, match="not the deadbeat memory gain"):
        deadbeat_loop(net, 2 * g.L)


def test_memory_law_replay_numba_matches_numpy():
    pr = random_pair(3, 2, 60, plant_unstable=True, seed=2)
    g = memory_gain(pr.network.alpha, pr.network.A, pr.network.B, 60)
    rng = np.random.default_rng(0)
    u, xn = rng.normal(size=(60, 2)), rng.normal(size=(61, 3))
    a = simulate_dd(pr.network, pr.x0, u, L=g.history(60), x_nominal=xn, engine="numba")
    b = simulate_dd(pr.network, pr.x0, u, L=g.history(60), x_nominal=xn, engine="numpy")
    assert np.allclose(a.x, b.x, rtol=1e-25, atol=1e-25 * np.abs(b.x).max())
    ref, _ = ld_simulate(pr.network.alpha, pr.network.A, pr.network.B, pr.x0, u, L=g.history(60), x_nominal=xn)
    assert np.allclose(a.x, ref.astype(float), rtol=1e-12, atol=1e-12 * np.abs(b.x).max())
    with pytest.raises(ValueError, match="L must have shape"):
        simulate_dd(pr.network, pr.x0, u, L=np.zeros((60, 2, 3, 3)), x_nominal=xn)


# --------------------------------------------------------------------------- 5. consistent numbers


def test_open_loop_limit_overflow_is_reported_as_such_without_warnings(tmp_path):
    assert open_loop_limit([1.0, np.inf]) == np.inf and open_loop_limit([2.0 ** 53]) == 1.0
    net = DTLFON([2.28, 2.2], [[0.2, 0.0], [0.05, 0.1]])                 # amplifies beyond 1e308 by T = 4000
    pr = SteeringProblem(net, [1.5, 1.5], [[-0.3, 0.0], [0.0, -0.3]], [94.2, -119.4], [61.3, -19.7], 4000)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        r = steer(pr)
    s = r.summary
    fd = s["feedback_design"]
    assert s["amplification_original"]["growth_overflows"] and s["amplification_original"]["growth"] is None
    assert s["open_loop_limit_overflows"] and fd["amplification_overflows"]
    assert s["open_loop_limit_relative"] is None and fd["open_loop_limit_relative"] is None
    # the open-loop replay leaves the float64 range; the law is verified and its trajectory is written
    assert s["status"] == "inaccurate" and s["feedback_status"] == "ok" and s["x_source"].startswith("feedback")
    assert "out of the float64 range" in s["message"]
    if EXTENDED:
        assert ld_error(pr, r) <= 1e-8                               # independent replay of the law
    write_steering(tmp_path, r)
    arrays, _ = read_steering(tmp_path)
    assert np.all(np.isfinite(arrays["x"])) and np.linalg.norm(arrays["x"][-1] - pr.xd) <= 1e-8 * 153


# --------------------------------------------------------------------------- the shared NeuroVista seizure


@needs_ld
def test_neurovista_seizure_pair_both_directions_at_T1000(data_dir):
    """Seizure_1 (400 Hz): pre-ictal α ≈ 1.47, stable; ictal α ≈ 2.17 / 1.99, unstable; B = I (µV states)."""
    import scipy.io

    import ecogsteer as es

    rec = data_dir / "neurovista_karoly_2ch_seizures" / "Seizure_1.mat"   # data_dir has checked every file
    est = es.estimate(rec, window=1.0, sfreq=400.0, t_min=230.0, t_max=360.0, ci=False, progress=False)
    pre, ictal = es.select_models(est, onset=300)
    net_pre, net_ictal = DTLFON(pre.alpha, pre.A), DTLFON(ictal.alpha, ictal.A)
    assert stability_long_memory(net_pre.alpha, net_pre.A).stable
    assert not stability_long_memory(net_ictal.alpha, net_ictal.A).stable and max(ictal.alpha) > 2
    x = scipy.io.loadmat(rec)["Seizure"]                   # µV, samples × channels
    x290, x320 = x[290 * 400].astype(float), x[320 * 400].astype(float)
    # ictal -> pre-ictal: the open-loop u cannot, the memory law can
    pr = SteeringProblem(net_ictal, net_pre.alpha, net_pre.A, x320, x290, 1000, sfreq=400.0)
    r = steer(pr)
    s = r.summary
    assert s["status"] in ("inaccurate", "unverified") and s["feedback_status"] == "ok"
    assert s["feedback_design"]["law"] == "memory" and "the feedback law can" in s["message"]
    assert ld_error(pr, r) <= 1e-8 < ld_error(pr, r, law=False)
    # pre-ictal -> ictal: open loop, verified
    pr = SteeringProblem(net_pre, net_ictal.alpha, net_ictal.A, x290, x320, 1000, sfreq=400.0)
    r = steer(pr)
    assert r.summary["status"] == "ok" and ld_error(pr, r) <= 1e-8


# --------------------------------------------------------------------------- horizons in seconds (item 4)

def test_horizon_sweep_rows_are_full_designs_and_say_what_was_skipped():
    import dataclasses

    from ecogsteer.core.design import horizon_sweep

    net = DTLFON([0.6, 0.4], [[-0.2, 0.05], [0.0, -0.3]])
    pr = SteeringProblem(net, DTLFON([0.7, 0.5], [[-0.3, 0.0], [0.1, -0.2]]), x0=[1.0, -1.0], xd=[0.5, 0.5],
                         horizon=10, sfreq=200.0)
    sw = horizon_sweep(pr, (0.05, 0.2, 1.0), max_work=4 * 100)
    assert sw["horizon"].tolist() == [10, 40, 200]
    assert sw["status"].tolist()[:2] == ["ok", "ok"] and sw["status"].iloc[2] == "skipped"
    assert "above the sweep's budget" in sw["note"].iloc[2] and np.isnan(sw["final_error_relative"].iloc[2])
    for T, e in zip(sw["horizon"][:2], sw["final_error_relative"][:2]):  # each row is steer at that horizon
        r = steer(dataclasses.replace(pr, horizon=int(T)))
        assert e == r.summary["final_error_relative"]
        assert ld_error(dataclasses.replace(pr, horizon=int(T)), r, law=False) <= 1e-8
    with pytest.raises(ValueError, match="no sampling rate"):
        horizon_sweep(dataclasses.replace(pr, sfreq=None))


def test_horizon_sweep_takes_the_problems_own_horizon_from_its_result(monkeypatch):
    import dataclasses

    import ecogsteer.core.design as D

    net = DTLFON([0.6, 0.4], [[-0.2, 0.05], [0.0, -0.3]])
    pr = SteeringProblem(net, DTLFON([0.7, 0.5], [[-0.3, 0.0], [0.1, -0.2]]), x0=[1.0, -1.0], xd=[0.5, 0.5],
                         horizon=40, sfreq=200.0)
    r = steer(pr)
    designed = []
    real = D.steer
    monkeypatch.setattr(D, "steer", lambda p: designed.append(p.horizon) or real(p))
    sw = D.horizon_sweep(pr, (0.05, 0.2), result=r)
    assert designed == [10]                                # 0.2 s = 40 steps: the result given
    assert sw["final_error_relative"].iloc[1] == r.summary["final_error_relative"]
    assert sw["final_error_relative"].iloc[0] == real(dataclasses.replace(pr, horizon=10)).summary[
        "final_error_relative"]
