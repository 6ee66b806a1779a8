"""Pre-ictal / ictal model selection and the exported steering problem."""

import numpy as np
import pytest

from ecogsteer.problem import load_problem
from ecogsteer.selection import SelectionError, export_problem, select_model, select_models


def estimates(W=200, n=3, win=1.0, step=1.0, seed=0):
    rng = np.random.default_rng(seed)
    t0 = np.arange(W) * step
    return dict(t_start=t0, t_stop=t0 + win, alpha=rng.uniform(0, 1, (W, n)),
                A=rng.normal(0, 0.2, (W, n, n)), x_end=rng.normal(size=(W, n)))


def test_time_point_picks_the_containing_window_closest_by_centre():
    e = estimates()
    pre, ictal = select_models(e, onset=100.0)
    # 1-s windows [k, k+1): onset − 12 = 88 s lies in window 88, onset + 48 = 148 s in window 148
    assert pre.windows == (88,) and ictal.windows == (148,)
    np.testing.assert_array_equal(pre.alpha, e["alpha"][88])
    np.testing.assert_array_equal(ictal.A, e["A"][148])
    np.testing.assert_array_equal(pre.x_end, e["x_end"][88])
    assert pre.how == "window" and pre.relative == -12.0
    # overlapping 4-s windows every 1 s: 88 s is in windows 85..88; centres 87, 88, 89, 90 → window 86
    e = estimates(win=4.0)
    assert select_model(**{k: e[k] for k in ("t_start", "t_stop", "alpha", "A")}, onset=100.0,
                        at=-12).windows == (86,)
    # a tie between centres 87.5 and 88.5 (windows 86 and 87, both contain 88) → the earlier
    e = estimates(win=3.0)
    assert select_model(e["t_start"], e["t_stop"], e["alpha"], e["A"], onset=100.5, at=-12.5).windows == (86,)


def test_range_aggregates_windows_inside():
    e = estimates()
    pre, ictal = select_models(e, onset=100.0, pre=(-60, -10), ictal=(10, 50.5), how="median")
    assert pre.windows == tuple(range(40, 90))  # [40, 41) … [89, 90) inside [40, 90]
    np.testing.assert_allclose(pre.alpha, np.median(e["alpha"][40:90], axis=0))
    np.testing.assert_allclose(pre.A, np.median(e["A"][40:90], axis=0))
    assert ictal.windows == tuple(range(110, 150))
    np.testing.assert_array_equal(ictal.x_end, e["x_end"][149])
    mean = select_model(e["t_start"], e["t_stop"], e["alpha"], e["A"], onset=100.0, at=(-60, -10), how="mean")
    np.testing.assert_allclose(mean.alpha, e["alpha"][40:90].mean(axis=0))
    assert (pre.t_start, pre.t_stop) == (40.0, 90.0)


def test_clear_errors():
    e = estimates(W=50)  # covers 0 – 50 s
    args = (e["t_start"], e["t_stop"], e["alpha"], e["A"])
    with pytest.raises(SelectionError, match=r"outside the recording; the windows cover 0 s – 50 s"):
        select_model(*args, onset=30.0, at=48)
    with pytest.raises(SelectionError, match="not covered by the recording"):
        select_model(*args, onset=30.0, at=(10, 50))
    with pytest.raises(SelectionError, match="no window lies entirely inside"):
        select_model(*args, onset=30.0, at=(0.2, 0.8))
    gaps = estimates(W=50, win=0.5)  # [k, k+0.5)
    with pytest.raises(SelectionError, match="no window contains"):
        select_model(gaps["t_start"], gaps["t_stop"], gaps["alpha"], gaps["A"], onset=30.0, at=-11.25)
    with pytest.raises(SelectionError, match="pass onset="):
        select_models(e)
    with pytest.raises(SelectionError, match=r"alpha must have shape \(W=50"):
        select_model(e["t_start"], e["t_stop"], e["alpha"][:3], e["A"], onset=30.0, at=0)


def test_export_problem_round_trips(tmp_path):
    e = estimates(n=4)
    pre, ictal = select_models({**e, "onset": np.float64(100.0), "channels": np.array(["a", "b", "c", "d"])})
    for suffix in ("toml", "json"):
        path = export_problem(tmp_path / f"p.{suffix}", pre, ictal, horizon=30)
        prob = load_problem(path)
        np.testing.assert_allclose(prob.network.alpha, e["alpha"][88])
        np.testing.assert_allclose(prob.network.A, e["A"][88])
        np.testing.assert_allclose(prob.alpha_d, e["alpha"][148])
        np.testing.assert_allclose(prob.A_d, e["A"][148])
        np.testing.assert_allclose(prob.network.B, np.eye(4))
        np.testing.assert_allclose(prob.x0, e["x_end"][88])
        np.testing.assert_allclose(prob.xd, 0)
        assert prob.horizon == 30 and prob.memory is None and prob.method == "min-energy"
    B = np.eye(4)[:, :2]
    prob = load_problem(export_problem(tmp_path / "q.toml", pre, ictal, x0=np.ones(4), xd=np.full(4, 2.0),
                                       B=B, memory=50, method="qp"))
    np.testing.assert_allclose(prob.network.B, B)
    assert prob.memory == 50 and prob.method == "qp" and prob.horizon == 100
    np.testing.assert_allclose(prob.xd, 2.0)
