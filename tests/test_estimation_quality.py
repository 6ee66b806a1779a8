"""Estimates a researcher can trust (issue 10): two-valued α, history, unit-free inputs, quality flags.

References are independent of the estimator's arithmetic: profiles by numpy lstsq on a fine grid,
couplings by lstsq at a given order, inputs by their known support, intervals by their known truth.
"""

import numpy as np
import pytest

from ecogsteer.estimation.profile import profile_alpha
from ecogsteer.estimation.window import (BRANCH_RULES, QUALITY_FLAGS, QualityThresholds, fit_window, flag_names,
                                         hf_score, lag2_weight, quality_flags, resolve_branches)
from ecogsteer.core.model import DTLFON, simulate, stability_long_memory
from ecogsteer.preprocessing.preprocess import Preprocessing
from ecogsteer.io.windows import iter_windows

from test_estimation import ref_rss  # numpy lstsq on np.convolve differences

RAW = Preprocessing(detect_bads=False, demean=False)


def stable_model(rng, a, n):
    while True:
        A = 0.15 * rng.standard_normal((n, n))
        A[np.diag_indices(n)] = rng.uniform(-0.5, 0.1, n)
        if stability_long_memory(np.full(n, a), A).stable:
            return np.full(n, a), A


# ----------------------------------------------------------------------------- two-valued α


@pytest.mark.parametrize("a", [0.3, 0.9, 1.0, 1.1, 1.5])
def test_branch_errors_are_flagged(a):
    """Done-when of issue 10: |α̂ − α| > 0.4 is either flagged ambiguous or below 2 % of channel-windows."""
    rng = np.random.default_rng(int(a * 10))
    errors = unflagged = total = 0
    for _ in range(40):
        alpha, A = stable_model(rng, a, 3)
        x = simulate(DTLFON(alpha, A), rng.standard_normal(3), rng.standard_normal((599, 3)))[200:]  # K = 400
        r = profile_alpha(x)
        wrong = np.abs(r.alpha - a) > 0.4
        errors += wrong.sum()
        unflagged += (wrong & ~r.ambiguous).sum()
        total += 3
    assert unflagged / total < 0.02, (a, errors, unflagged, total)
    if a in (0.3, 0.9, 1.0):  # the twin branch is real there: the test has something to catch
        assert errors >= 5


def test_modes_equal_the_local_minima_of_a_brute_force_profile():
    rng = np.random.default_rng(3)
    for _ in range(30):  # a window whose profile has two basins inside the likelihood-ratio set
        alpha, A = stable_model(rng, 0.3, 2)
        x = simulate(DTLFON(alpha, A), rng.standard_normal(2), rng.standard_normal((499, 2)))[100:]
        r = profile_alpha(x)
        if r.ambiguous.any():
            break
    else:
        pytest.fail("no ambiguous window found")
    N = x.shape[0] - 1
    grid = np.linspace(0, 2.5, 1251)
    for i in range(2):
        rss = np.array([ref_rss(x, i, g)[0] for g in grid])
        dev = N * np.log(rss / rss.min())
        loc = [k for k in range(len(grid)) if (k == 0 or rss[k] < rss[k - 1]) and (k == len(grid) - 1
                                                                                   or rss[k] < rss[k + 1])]
        inside = sorted((dev[k], grid[k]) for k in loc if dev[k] <= 3.841)
        found = r.modes[i][np.isfinite(r.modes[i])]
        assert len(found) == len(inside) and r.ambiguous[i] == (len(inside) > 1)
        for (d, g), m, dm in zip(inside, found, r.mode_deviance[i]):
            assert abs(m - g) <= 2.5e-3  # the brute-force grid step is 2e-3
            assert abs(dm - d) <= 0.05 + 0.02 * d
    # the row of A at every mode is the least-squares coupling at that order
    fit = fit_window(x, holdout=0, coupling="ls")
    for i in range(2):
        for k in np.flatnonzero(np.isfinite(fit.alpha_modes[i])):
            np.testing.assert_allclose(fit.alpha_mode_A[i, k], ref_rss(x, i, fit.alpha_modes[i, k])[1],
                                       rtol=1e-8, atol=1e-10)
    assert fit.alpha_ambiguous.tolist() == r.ambiguous.tolist()
    assert fit.flags[int(np.argmax(r.ambiguous))][0] == "ambiguous"


def test_alpha_one_is_exactly_two_valued():
    # RSS(0) = RSS(1): with x[k−1] among the regressors Δ¹x and Δ⁰x give the same residual
    rng = np.random.default_rng(5)
    alpha, A = stable_model(rng, 1.0, 2)
    x = simulate(DTLFON(alpha, A), rng.standard_normal(2), rng.standard_normal((799, 2)))[200:]
    r = profile_alpha(x)
    for i in range(2):
        assert ref_rss(x, i, 0.0)[0] == pytest.approx(ref_rss(x, i, 1.0)[0], rel=1e-10)
    near_one = np.abs(r.alpha - 1.0) < 0.1
    assert np.all(r.ambiguous[near_one]) and np.all(np.nanmin(np.abs(r.modes[near_one]), axis=1) < 0.1)


def test_identifiable_quantities():
    # α and 1 − α have the same lag-2 weight; A + diag α is the lag-1 coefficient in both modes
    np.testing.assert_allclose(lag2_weight([0.2, 0.8, 1.4]), [0.08, 0.08, -0.28])
    rng = np.random.default_rng(9)
    alpha, A = stable_model(rng, 0.3, 2)
    x = simulate(DTLFON(alpha, A), rng.standard_normal(2), rng.standard_normal((3999, 2)))
    fit = fit_window(x, holdout=0)
    np.testing.assert_allclose(fit.lag2_weight, lag2_weight(fit.alpha))
    np.testing.assert_allclose(fit.A_plus_diag_alpha, A + np.diag(alpha), atol=0.08)


def test_resolution_by_continuity_on_a_continuous_run():
    rng = np.random.default_rng(1)
    alpha, A = stable_model(rng, 0.3, 2)
    x = simulate(DTLFON(alpha, A), np.zeros(2), rng.standard_normal((400 * 65 - 1, 2)))[2000:]
    modes = []
    for w in iter_windows(x, 400.0, window=1.0, preprocessing=RAW):
        r = profile_alpha(w.data, history=w.history, ci=False)
        m = np.full((2, 3), np.nan)
        m[:, : r.modes.shape[1]] = r.modes[:, :3]
        modes.append(m)
    modes = np.array(modes)
    choice, rule = resolve_branches(modes)
    chosen = np.take_along_axis(modes, choice[..., None].astype(int), axis=2)[..., 0]
    amb = np.isfinite(modes[..., 1])
    assert amb.any() and np.all(rule[~amb] == 0) and np.all(rule[amb] > 0)
    wrong_mle = np.abs(modes[..., 0] - 0.3) > 0.4
    wrong = np.abs(chosen - 0.3) > 0.4
    assert wrong_mle.sum() >= 4 and wrong.sum() <= wrong_mle.sum() // 2
    # never a value outside the modes; unambiguous windows keep the likelihood's argmin
    np.testing.assert_array_equal(chosen[~amb], modes[..., 0][~amb])
    # the rule by hand: a two-valued window between anchors at 1.4 takes the mode near 1.4
    m = np.array([[[1.4, np.nan]], [[1.39, np.nan]], [[0.02, 1.37]], [[0.03, 1.41]], [[1.42, np.nan]]])
    c, rr = resolve_branches(m)
    assert c[:, 0].tolist() == [0, 0, 1, 1, 0] and [BRANCH_RULES[k] for k in rr[:, 0]] == \
        ["unique", "unique", "continuity", "continuity", "unique"]
    c, rr = resolve_branches(m[2:4])  # no unambiguous neighbour: the likelihood's best, said so
    assert c.ravel().tolist() == [0, 0] and set(rr.ravel().tolist()) == {2}
    with pytest.raises(ValueError, match="shape"):
        resolve_branches(np.zeros((3, 2)))


# ----------------------------------------------------------------------------- history


def test_history_by_default_restores_interval_coverage():
    """Windows cut from a continuous run at α = 1.5: zero history truncates the memory and the
    profile intervals undercover; the default history (as long as the window) restores ~0.95."""
    rng = np.random.default_rng(2)
    hits = {0: [], "default": []}
    for _ in range(3):
        alpha, A = stable_model(rng, 1.5, 2)
        x = simulate(DTLFON(alpha, A), np.zeros(2), rng.standard_normal((400 * 45 - 1, 2)))[2000:]
        for key, kw in ((0, {"history": 0}), ("default", {})):
            for w in iter_windows(x, 400.0, window=1.0, preprocessing=RAW, **kw):
                if w.history is not None and w.history.shape[0] < 400:
                    continue  # the first window has no past in either case
                ci = profile_alpha(w.data, history=w.history).ci
                hits[key] += ((ci[:, 0] <= 1.5) & (1.5 <= ci[:, 1])).tolist()
    cov0, cov = np.mean(hits[0]), np.mean(hits["default"])
    assert len(hits["default"]) >= 200
    assert cov >= 0.9 and cov - cov0 >= 0.1, (cov0, cov)


def test_history_is_the_default_everywhere():
    import inspect

    from ecogsteer.pipeline import estimate as workflow; from ecogsteer.io import windows
    from ecogsteer.cli import build_parser
    from ecogsteer.pipeline.schema import WindowSpec

    assert inspect.signature(workflow.estimate_recording).parameters["history"].default == "window"
    assert inspect.signature(windows.iter_windows).parameters["history"].default == "window"
    assert WindowSpec().history == "window"
    args = build_parser().parse_args(["estimate", "x.edf", "--out", "o"])
    assert args.history == "window"


# ----------------------------------------------------------------------------- unit-free inputs


def _inputs_problem(seed=3, n=6, p=3, K=1000):
    rng = np.random.default_rng(seed)
    alpha = rng.uniform(0.6, 1.4, n)
    while True:
        A = 0.1 * rng.standard_normal((n, n))
        A[np.diag_indices(n)] = rng.uniform(-0.4, 0.0, n)
        if stability_long_memory(alpha, A).stable:
            break
    B = np.zeros((n, p))
    B[[0, 2, 4], [0, 1, 2]] = 1.0
    U = np.where(rng.random((K - 1, p)) < 0.03,
                 rng.choice([-1, 1], (K - 1, p)) * rng.uniform(5, 10, (K - 1, p)), 0.0)
    x = simulate(DTLFON(alpha, A), np.zeros(n), rng.standard_normal((K - 1, n)) + U @ B.T)
    return x, B, U


def _f1(U, u):
    t, s = U != 0, u != 0
    return 2 * (t & s).sum() / (t.sum() + s.sum())


def test_unknown_inputs_are_scale_free():
    x, B, U = _inputs_problem()
    fits = {sc: fit_window(x * sc, unknown_inputs=True, B=B, holdout=0) for sc in (1.0, 1e-5, 1e2)}
    support = fits[1.0].u != 0
    assert _f1(U, fits[1.0].u) > 0.9
    for sc, f in fits.items():
        np.testing.assert_array_equal(f.u != 0, support)  # the same support at every scale
        # ADMM stops on a residual test (on the data as normalised by fit_window): at another scale, rounding can
        # end it one iteration earlier or later (1.2e-6 was seen), so agreement is to 1e-5, not to rounding
        np.testing.assert_allclose(f.u / sc, fits[1.0].u, rtol=1e-5, atol=1e-9 * np.abs(fits[1.0].u).max())
        assert f.lam == pytest.approx(fits[1.0].lam * sc, rel=1e-6)
    # the published absolute λ = 0.5 stays reachable, and depends on the units, as the published code does
    f1_abs = [_f1(U, fit_window(x * sc, unknown_inputs=True, B=B, holdout=0, lam=0.5).u) for sc in (1.0, 1e-5, 1e2)]
    assert len({round(v, 3) for v in f1_abs}) > 1 and f1_abs[1] == 0.0
    with pytest.raises(ValueError, match="lam must be a positive number"):
        fit_window(x, unknown_inputs=True, lam=-1.0)


# ----------------------------------------------------------------------------- quality flags


def test_hf_score_finds_a_burst_and_ignores_amplitude():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((400, 3)).cumsum(axis=0)
    s = hf_score(x)
    assert np.all(s < 6)
    np.testing.assert_allclose(hf_score(x * 1e-6), s, rtol=1e-12)  # no units
    y = x.copy()
    y[200:204, 1] += [40.0, -40.0, 40.0, -40.0]
    s2 = hf_score(y)
    assert s2[1] > QualityThresholds().hf_score and s2[0] == s[0]
    d = np.abs(np.diff(y[:, 1]) - np.diff(y[:, 1]).mean())
    assert s2[1] == pytest.approx(d.max() / (np.sqrt(np.pi / 2) * d.mean()))
    fit = fit_window(y, holdout=0.2)
    assert "hf_artefact" in fit.flags[1] and "hf_artefact" not in fit.flags[0]


def test_quality_flags_bits_and_thresholds():
    q = quality_flags(ambiguous=[True, False, False, False], at_bound=[False, True, False, False],
                      alpha=[0.5, 2.5, -0.2, 1.0], r2=[0.99, 0.99, 0.99, 0.2],
                      rel_err_persistence=[0.5, 0.5, 1.5, np.nan], hf=[3.0, 3.0, 3.0, 20.0], estimator="wavelet")
    assert [flag_names(v) for v in q] == [["ambiguous"], ["at_bound"], ["negative_alpha", "worse_than_persistence"],
                                          ["low_r2", "hf_artefact"]]
    assert QUALITY_FLAGS.index("hf_artefact") == 5 and q.dtype == np.uint8
    # profile α is never "negative wavelet α"; thresholds are the user's
    q = quality_flags(ambiguous=False, at_bound=False, alpha=-0.1, r2=0.6, estimator="profile",
                      thresholds=QualityThresholds(low_r2=0.7))
    assert flag_names(q) == ["low_r2"]
    with pytest.raises(ValueError, match="finite number"):
        QualityThresholds(hf_score=float("nan"))


def test_wavelet_negative_alpha_and_per_channel_holdout_are_flagged():
    rng = np.random.default_rng(4)
    x = np.diff(rng.standard_normal((1001, 2)), axis=0)  # anti-persistent: a negative Haar slope
    fit = fit_window(x, estimator="wavelet")
    assert np.all(fit.alpha < 0) and all("negative_alpha" in f for f in fit.flags)
    assert fit.rel_err_persistence_channels.shape == (2,)
    # the pooled held-out ratio is the norm over the channels' errors
    e2 = fit.rel_err_persistence_channels ** 2
    assert fit.rel_err_persistence ** 2 <= e2.max() + 1e-12 and fit.rel_err_persistence ** 2 >= e2.min() - 1e-12
