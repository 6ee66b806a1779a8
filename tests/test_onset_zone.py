"""Onset-zone statistics against SciPy's Mann–Whitney U and permutation test."""

import numpy as np
import pytest
from scipy import stats

from ecogsteer.errors import EcogsteerError
from ecogsteer.core.onset_zone import EXPLORATORY, onset_zone_mask, onset_zone_statistics


def _data(n, n1, shift, seed):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=n)
    soz = np.zeros(n, bool)
    soz[rng.choice(n, n1, replace=False)] = True
    v[soz] += shift
    return v, soz


def test_auc_is_mann_whitney_u_with_ties():
    v, soz = _data(40, 7, 0.8, 0)
    v = np.round(v, 1)                       # ties
    res = onset_zone_statistics(v, soz, n_permutations=2000)
    u = stats.mannwhitneyu(v[soz], v[~soz], alternative="greater").statistic
    assert res.auc == pytest.approx(u / (7 * 33), abs=1e-14)
    low = onset_zone_statistics(v, soz, direction="lower", n_permutations=2000)
    assert low.auc == pytest.approx(1 - res.auc, abs=1e-14)


def test_exact_p_value_is_scipy_permutation_test():
    v, soz = _data(10, 3, 1.0, 1)
    res = onset_zone_statistics(v, soz)
    assert res.exact and res.n_permutations == 120 and res.seed is None

    def auc(a, b, axis):
        return np.mean(a[..., :, None] > b[..., None, :], axis=(-1, -2))

    ref = stats.permutation_test((v[soz], v[~soz]), auc, permutation_type="independent",
                                 alternative="greater", vectorized=True, n_resamples=np.inf)
    assert res.p_value == pytest.approx(ref.pvalue, abs=1e-12)


def test_sampled_p_value_is_seeded_and_close_to_exact():
    v, soz = _data(12, 4, 0.7, 2)            # C(12, 4) = 495 relabellings
    exact = onset_zone_statistics(v, soz, n_permutations=1000)
    assert exact.exact
    a = onset_zone_statistics(v, soz, n_permutations=400, seed=5)
    b = onset_zone_statistics(v, soz, n_permutations=400, seed=5)
    assert not a.exact and a.p_value == b.p_value and a.seed == 5
    se = np.sqrt(exact.p_value * (1 - exact.p_value) / 400)
    assert abs(a.p_value - exact.p_value) < 4 * se + 1 / 400


def test_effect_sizes_and_per_electrode_table():
    v, soz = _data(20, 5, 1.5, 3)
    res = onset_zone_statistics(v, soz, channels=[f"E{i}" for i in range(20)], metric="ac", n_permutations=500)
    a, b = v[soz], v[~soz]
    sp = np.sqrt(((5 - 1) * a.var(ddof=1) + (15 - 1) * b.var(ddof=1)) / 18)
    assert res.cohen_d == pytest.approx((a.mean() - b.mean()) / sp, rel=1e-12)
    assert res.hedges_g == pytest.approx(res.cohen_d * (1 - 3 / (4 * 20 - 9)), rel=1e-12)
    t = res.electrodes
    assert list(t.columns) == ["channel", "value", "onset_zone", "rank", "percentile", "z"]
    assert t["rank"].tolist() == stats.rankdata(-v, method="min").astype(int).tolist()
    i = int(np.flatnonzero(soz)[0])
    assert t.z[i] == pytest.approx((v[i] - b.mean()) / b.std(ddof=1), rel=1e-12)
    j = int(np.flatnonzero(~soz)[0])
    rest = np.delete(v, np.r_[np.flatnonzero(soz), j])
    assert t.z[j] == pytest.approx((v[j] - rest.mean()) / rest.std(ddof=1), rel=1e-12)
    assert t.percentile[i] == pytest.approx(np.mean(b < v[i]), abs=1e-12)
    assert res.note == EXPLORATORY and "Exploratory" in res.as_dict()["note"]


def test_labels_by_name_and_non_finite_values():
    names = ["G1", "G2", "AD1", "AD2", "PD1"]
    assert onset_zone_mask(["AD1", "PD1"], 5, names).tolist() == [False, False, True, False, True]
    with pytest.raises(EcogsteerError, match="'XX' is not among"):
        onset_zone_mask(["XX"], 5, names)
    v = np.array([1.0, np.nan, 3.0, 2.0, 5.0])
    with pytest.raises(EcogsteerError, match="not finite on 1 electrode.*G2"):
        onset_zone_statistics(v, ["AD1", "PD1"], channels=names)
    res = onset_zone_statistics(v, ["AD1", "PD1"], channels=names, exclude_nonfinite=True)
    assert res.excluded == ("G2",) and res.n_onset == 2 and res.n_other == 2
    with pytest.raises(EcogsteerError, match="at least one onset-zone"):
        onset_zone_statistics(v[:1], [0])


# --------------------------------------------------------------------------- across recordings (issue 22)

from itertools import combinations, product  # noqa: E402

import pandas as pd  # noqa: E402
from scipy import stats as sps  # noqa: E402

from ecogsteer.core.onset_zone import auc_interval, cohort_onset_zone_statistics  # noqa: E402


def _pairwise_auc(v, soz):
    """P(onset-zone value > other value), ties ½, by comparing every pair (no ranks)."""
    a, b = v[soz][:, None], v[~soz][None, :]
    return float(np.mean((a > b) + 0.5 * (a == b)))


def test_auc_interval_agrees_with_hanley_mcneil_in_large_samples():
    A, n1, n0 = 0.7, 400, 400
    q1, q2 = A / (2 - A), 2 * A * A / (1 + A)
    se = np.sqrt((A * (1 - A) + (n1 - 1) * (q1 - A * A) + (n0 - 1) * (q2 - A * A)) / (n1 * n0))
    lo, hi = auc_interval(A, n1, n0)
    assert abs(lo - (A - 1.959964 * se)) < 3e-3 and abs(hi - (A + 1.959964 * se)) < 3e-3


def test_auc_interval_covers_the_true_auc_at_the_nominal_rate():
    rng = np.random.default_rng(5)
    delta, n1, n0 = 0.8, 8, 40
    truth = sps.norm.cdf(delta / np.sqrt(2))
    hits = 0
    for _ in range(400):
        v = np.concatenate([rng.normal(delta, 1, n1), rng.normal(0, 1, n0)])
        soz = np.arange(n1 + n0) < n1
        lo, hi = auc_interval(_pairwise_auc(v, soz), n1, n0)
        hits += lo <= truth <= hi
    assert 0.91 <= hits / 400 <= 0.985
    assert auc_interval(1.0, 2, 3)[0] < 1.0 and auc_interval(0.0, 2, 3)[1] > 0.0  # never a point


def _cohort(rng, sizes, shift=0.0):
    parts = []
    for r, (n, k) in enumerate(sizes):
        soz = np.zeros(n, bool)
        soz[rng.choice(n, k, replace=False)] = True
        parts.append(pd.DataFrame({"recording": f"r{r}", "onset_zone": soz, "m": rng.normal(size=n) + shift * soz}))
    return pd.concat(parts, ignore_index=True)


def test_cohort_p_value_matches_the_enumerated_stratified_null():
    t = _cohort(np.random.default_rng(2), [(5, 1), (6, 2), (4, 1)], shift=1.0)
    groups = [(g["m"].to_numpy(), g["onset_zone"].to_numpy()) for _, g in t.groupby("recording")]
    obs = np.mean([_pairwise_auc(v, s) for v, s in groups])
    null = []
    for picks in product(*[combinations(range(v.size), int(s.sum())) for v, s in groups]):
        aucs = []
        for (v, _), pick in zip(groups, picks):
            s = np.zeros(v.size, bool)
            s[list(pick)] = True
            aucs.append(_pairwise_auc(v, s))
        null.append(np.mean(aucs))
    exact = float(np.mean(np.array(null) >= obs - 1e-12))
    res = cohort_onset_zone_statistics(t, "m", n_permutations=20_000, seed=1)
    assert res.mean_auc == pytest.approx(obs, abs=1e-12)
    assert res.recordings["auc"].tolist() == pytest.approx([_pairwise_auc(v, s) for v, s in groups], abs=1e-12)
    assert abs(res.p_value - exact) < 0.012
    lo, hi = res.mean_auc_low, res.mean_auc_high
    aucs = res.recordings["auc"].to_numpy()
    half = sps.t.ppf(0.975, 2) * aucs.std(ddof=1) / np.sqrt(3)
    assert (lo, hi) == pytest.approx((aucs.mean() - half, aucs.mean() + half))


def test_cohort_p_values_are_calibrated_under_random_labels():
    rng = np.random.default_rng(11)
    p = [cohort_onset_zone_statistics(_cohort(rng, [(20, 3), (30, 4), (25, 2)]), "m", n_permutations=200,
                                      seed=int(i)).p_value for i in range(200)]
    assert 0.05 <= np.mean(np.array(p) <= 0.1) <= 0.16


def test_lower_direction_and_skipped_recordings_are_reported():
    t = _cohort(np.random.default_rng(4), [(10, 2), (12, 3)], shift=-2.0)
    t = pd.concat([t, pd.DataFrame({"recording": "none", "onset_zone": False, "m": np.arange(5.0)})],
                  ignore_index=True)
    t.loc[t.index[0], "m"] = np.nan
    res = cohort_onset_zone_statistics(t, "m", direction="lower", n_permutations=500)
    assert list(res.recordings["recording"]) == ["r0", "r1"]
    assert res.mean_auc > 0.8 and "0 onset-zone and 5 other" in res.skipped["none"]
    assert res.recordings["n_excluded"].sum() == 1
    d = res.as_dict()
    assert d["n_recordings"] == 2 and d["skipped"] == res.skipped and "Exploratory" in d["note"]


def test_cohort_statistics_refuse_what_they_cannot_use():
    t = _cohort(np.random.default_rng(0), [(6, 1)])
    with pytest.raises(EcogsteerError, match="no column 'energy'"):
        cohort_onset_zone_statistics(t, "energy")
    with pytest.raises(EcogsteerError, match="no recording has both"):
        cohort_onset_zone_statistics(t.assign(onset_zone=False), "m")


def test_forest_plot_draws_each_recording_and_refuses_nan():
    from ecogsteer.viz.figures import plot_onset_zone_forest

    res = cohort_onset_zone_statistics(_cohort(np.random.default_rng(1), [(10, 2), (12, 3), (9, 1)]), "m",
                                       n_permutations=200)
    fig = plot_onset_zone_forest([res, res])
    labels = [t.get_text() for t in fig.axes[0].get_yticklabels()]
    assert labels == ["r0 (2+8)", "r1 (3+9)", "r2 (1+8)", "mean over recordings"]
    bad = res.recordings.assign(auc_low=np.nan)
    with pytest.raises(ValueError, match="m: auc_low"):
        plot_onset_zone_forest(type(res)(**{**res.__dict__, "recordings": bad}))
