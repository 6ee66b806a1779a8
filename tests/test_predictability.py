"""Multi-step skill and the predictability horizon, and the supported couplings of a model (issue 20).

References: free runs by an explicit loop over the Grünwald–Letnikov sum (every recorded and forecast
sample), errors pooled by hand, edge support counted by hand.
"""

import numpy as np
import pytest

from ecogsteer.core.fractional import gl_weights
from ecogsteer.core.model import DTLFON, forecast, simulate
from ecogsteer.estimation.selection import EDGE_SUPPORT, select_model


def free_run(alpha, A, past, h):
    """x̂[k+1] = A x̂[k] − Σ_{j≥1} ψ(α, j) x̂[k+1−j], the sum over every earlier sample, one step at a time."""
    seq = [np.asarray(p, float) for p in past]
    for _ in range(h):
        L = len(seq)
        w = gl_weights(np.asarray(alpha, float), L + 1)
        seq.append(A @ seq[-1] - sum(w[j] * seq[L - j] for j in range(1, L + 1)))
    return np.array(seq[len(past) - 1 :])


def test_forecast_equals_the_explicit_recursion():
    rng = np.random.default_rng(0)
    n = 3
    alpha = rng.uniform(0.2, 1.8, n)
    A = 0.1 * rng.standard_normal((n, n))
    past = rng.standard_normal((60, n))
    got = forecast((alpha, A), past, 40)
    ref = free_run(alpha, A, past, 40)
    np.testing.assert_allclose(got, ref, rtol=1e-11, atol=1e-12 * np.abs(ref).max())
    # one sample of past: the free response of the network from x[0] (zero history), as simulate gives it
    np.testing.assert_allclose(forecast((alpha, A), past[-1:], 10), simulate(DTLFON(alpha, A), past[-1], horizon=10),
                               rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="past must have shape"):
        forecast((alpha, A), np.zeros((5, 2)), 3)
    with pytest.raises(ValueError, match="non-finite"):
        forecast((alpha, A), np.full((5, 3), np.nan), 3)


def test_predictability_against_hand_made_forecasts():
    import mne

    from ecogsteer.estimation.window import fit_window
    from ecogsteer.io.recording import Recording
    from ecogsteer.pipeline.estimate import estimate_recording, predictability

    rng = np.random.default_rng(3)
    net = DTLFON([1.4, 1.2], [[-0.3, 0.08], [0.05, -0.35]])
    x = simulate(net, np.zeros(2), rng.standard_normal((200 * 30 - 1, 2)))
    raw = mne.io.RawArray(1e-6 * x.T, mne.create_info(["E1", "E2"], 200.0, "ecog"), verbose="error")
    rec = Recording.from_raw(raw)
    res = estimate_recording(rec, window=1.0, progress=False, ci=False, holdout=0)
    windows, H = list(range(4, 12)), 60
    both = predictability(rec, res, {"pre": windows, "late": [20, 21]}, H)  # one plan for both sets
    got = both["pre"]
    assert both["late"]["windows"] == [20, 21] and both["late"]["label"] == "late"
    data = np.asarray(rec.get_data(), float)  # volts, as the windows are read (no filter, centred per window)
    sq = {k: np.zeros(H) for k in ("model", "persistence", "uncoupled")}
    for w in windows:
        s, e = int(res.t_start[w] * 200), int(res.t_stop[w] * 200)
        mu = data[s:e].mean(axis=0)
        past = data[max(0, s - (e - s)) : e] - mu
        truth = data[e : e + H] - mu
        unc = fit_window(data[s:e] - mu, history=past[: -(e - s)], coupling="uncoupled", ci=False, holdout=0)
        for key, pred in (("model", free_run(res.alpha[w], res.A[w], past, H)[1:]),
                          ("persistence", np.repeat(past[-1:], H, axis=0)),
                          ("uncoupled", free_run(unc.alpha, unc.A, past, H)[1:])):
            sq[key] += ((pred - truth) ** 2).sum(axis=1)
    rp, ru = np.sqrt(sq["model"] / sq["persistence"]), np.sqrt(sq["model"] / sq["uncoupled"])
    np.testing.assert_allclose(got["rel_err_persistence"], rp, rtol=1e-8)
    np.testing.assert_allclose(got["rel_err_uncoupled"], ru, rtol=1e-8)
    assert got["leads"] == list(range(1, H + 1)) and got["windows"] == windows and got["label"] == "pre"
    lose = (rp >= 1) | (ru > 1 + 1e-3)
    want = int(np.flatnonzero(lose)[0]) if lose.any() else H
    assert got["horizon"] == want and got["beyond"] == (not lose.any())
    assert got["horizon_seconds"] == pytest.approx(want / 200.0)
    lose_p = rp >= 1
    assert got["horizon_persistence"] == (int(np.flatnonzero(lose_p)[0]) if lose_p.any() else H)
    assert 0 < got["horizon_persistence"] <= H  # the test has something to find: the free runs lose at last


def test_edge_support_counts_the_windows_that_agree():
    W, n = 10, 3
    t0 = np.arange(W, dtype=float)
    alpha = np.full((W, n), 0.5)
    A = np.zeros((W, n, n))
    A[:, 0, 1] = 0.2  # every window: supported
    A[:8, 1, 0], A[8:, 1, 0] = 0.1, -0.1  # 8 of 10 agree with the median's sign: below the threshold
    A[:, 2, 0] = 0.0  # never estimated: not an edge
    A[::2, 0, 2] = 0.05  # half the windows
    m = select_model(t0, t0 + 1, alpha, A, onset=5.0, at=(-5.0, 5.0), label="pre")
    assert m.edge_support[0, 1] == 1.0 and m.edge_support[1, 0] == pytest.approx(0.8)
    assert m.edge_support[2, 0] == 0.0 and np.isnan(m.edge_support[1, 1])
    assert m.A[0, 2] == pytest.approx(0.025) and m.edge_support[0, 2] == pytest.approx(0.5)
    sup = m.supported_edges
    assert sup.tolist() == [[False, True, False], [False, False, False], [False, False, False]]
    assert m.n_supported_edges == 1 and EDGE_SUPPORT == 0.9
    d = m.as_dict()
    assert d["supported_edges"] == 1 and d["edge_support_threshold"] == 0.9
    one = select_model(t0, t0 + 1, alpha, A, onset=5.0, at=-2.0, label="pre")  # one window: no support
    assert one.edge_support is None and one.n_supported_edges is None


def test_a_steering_horizon_beyond_the_predictability_horizon_is_said_in_the_message():
    from ecogsteer import steer
    from ecogsteer.pipeline.run import _note_predictability

    net = DTLFON([0.5, 0.5], [[-0.5, 0.1], [0.0, -0.4]])
    res = steer(net, DTLFON([0.2, 0.4], [[-0.3, 0.0], [0.1, -0.4]]), x0=[1.0, 0.0], xd=[0.0, 1.0], horizon=10)
    status = res.summary["status"]
    pred = {"horizon": 4, "horizon_seconds": 0.02, "beyond": False, "horizon_persistence": 6,
            "beyond_persistence": False, "sfreq": 200.0}
    _note_predictability(res, {"predictability": pred})
    s = res.summary
    assert s["status"] == status and s["predictability_horizon"] == 4 and s["predictability_beyond"] is False
    assert "exceeds the predictability horizon of the original network's model, 4 steps (0.02 s)" in s["message"]
    res2 = steer(net, DTLFON([0.2, 0.4], [[-0.3, 0.0], [0.1, -0.4]]), x0=[1.0, 0.0], xd=[0.0, 1.0], horizon=10)
    _note_predictability(res2, {"predictability": dict(pred, horizon=10, beyond=True)})
    assert "predictability horizon" not in res2.summary["message"]
