"""Do the seizure-onset-zone electrodes stand out in a per-electrode metric?  (exploratory)

Given one value per electrode (average or modal controllability, a steering energy, …) and the
onset-zone labels, :func:`onset_zone_statistics` reports

* per-electrode effect sizes: each electrode's standardised score against the other (non
  onset-zone) electrodes, and its rank;
* the AUC of "the metric ranks onset-zone electrodes first" — the Mann–Whitney
  ``U / (n₁ n₀)``, i.e. the probability that a random onset-zone electrode scores higher
  (``direction="higher"``) than a random other electrode, ties counting one half;
* a one-sided permutation p-value for that AUC over electrodes (labels shuffled, the number of
  onset-zone electrodes kept), exact when all relabellings can be enumerated, seeded otherwise;
* the group effect sizes (Cohen's d with the pooled SD, and Hedges' g).

This is the comparison neural-fragility studies make between onset-zone channels and the rest
(Li et al., Nat. Neurosci. 2021).  It is **exploratory**: one recording, electrodes that are
spatially correlated (so the permutation null, which treats them as exchangeable, is optimistic),
labels that are clinical judgements, and usually several metrics tried.  The result says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np
import pandas as pd
from scipy import stats

from ..errors import EcogsteerError
from ..safety import listing

__all__ = ["OnsetZoneStats", "onset_zone_statistics", "onset_zone_mask", "EXPLORATORY", "CohortOnsetZoneStats",
           "cohort_onset_zone_statistics", "auc_interval", "EXPLORATORY_COHORT"]

EXPLORATORY = ("Exploratory: one recording; electrodes are spatially correlated, so the permutation null "
               "(exchangeable electrodes) is optimistic; onset-zone labels are clinical judgements; "
               "not corrected for the number of metrics compared.")


@dataclass(frozen=True)
class OnsetZoneStats:
    """Onset-zone vs other electrodes for one metric (see the module docstring).

    Attributes
    ----------
    metric : str
    direction : str
        ``"higher"``: onset-zone electrodes are expected to score higher; ``"lower"``: lower.
    auc : float
        Probability that an onset-zone electrode ranks before another electrode (ties ½).
    p_value : float
        One-sided permutation p-value of ``auc`` (``(1 + #{AUC_perm >= AUC})/(1 + N)`` when
        sampled, ``#{AUC_perm >= AUC}/N`` over all ``N`` relabellings when exact).
    n_permutations : int
    exact : bool
    seed : int or None
    cohen_d, hedges_g : float
        ``(mean_onset − mean_other)/s_pooled`` and its small-sample correction.
    mean_onset, mean_other : float
    n_onset, n_other : int
    electrodes : pandas.DataFrame
        ``channel``, ``value``, ``onset_zone``, ``rank`` (1 ranks first in ``direction``),
        ``percentile`` (share of the other electrodes it ranks before, ties ½) and ``z`` (its
        value standardised by the mean and SD of the other non-onset-zone electrodes).
    excluded : tuple of str
        Electrodes left out because their value was not finite.
    note : str
        The exploratory caveat.
    """

    metric: str
    direction: str
    auc: float
    p_value: float
    n_permutations: int
    exact: bool
    seed: int | None
    cohen_d: float
    hedges_g: float
    mean_onset: float
    mean_other: float
    n_onset: int
    n_other: int
    electrodes: pd.DataFrame = field(compare=False)
    excluded: tuple = ()
    note: str = EXPLORATORY

    def as_dict(self) -> dict:
        """The scalars (JSON-ready)."""
        keys = ("metric", "direction", "auc", "p_value", "n_permutations", "exact", "seed", "cohen_d",
                "hedges_g", "mean_onset", "mean_other", "n_onset", "n_other", "note")
        out = {k: getattr(self, k) for k in keys}
        out["excluded"] = list(self.excluded)
        for k in ("auc", "p_value", "cohen_d", "hedges_g", "mean_onset", "mean_other"):
            out[k] = float(out[k]) if np.isfinite(out[k]) else None
        return out


def onset_zone_mask(onset_zone, n: int, channels=None) -> np.ndarray:
    """Boolean mask of the onset-zone electrodes from a mask, indices or channel names.

    Examples
    --------
    >>> onset_zone_mask(["B", "C"], 3, channels=["A", "B", "C"]).tolist()
    [False, True, True]
    """
    arr = np.asarray(onset_zone)
    if arr.dtype == bool:
        if arr.shape != (n,):
            raise EcogsteerError(f"onset_zone: a boolean mask must have {n} entries, got shape {arr.shape}")
        return arr.copy()
    mask = np.zeros(n, bool)
    if arr.size == 0:
        return mask
    if arr.dtype.kind in "US" or arr.dtype == object:
        if channels is None:
            raise EcogsteerError("onset_zone holds channel names: give channels too")
        names = [str(c) for c in channels]
        pos = {c: i for i, c in enumerate(names)}
        unknown = [str(c) for c in arr.ravel() if str(c) not in pos]
        if unknown:
            raise EcogsteerError(f"onset_zone: channel {unknown[0]!r} is not among the {n} channels")
        mask[[pos[str(c)] for c in arr.ravel()]] = True
        return mask
    if not np.issubdtype(arr.dtype, np.integer):
        raise EcogsteerError(f"onset_zone must be a boolean mask, indices or channel names, got {onset_zone!r}")
    bad = arr[(arr < 0) | (arr >= n)]
    if bad.size:
        raise EcogsteerError(f"onset_zone: electrode index {int(bad[0])} is out of range 0 … {n - 1}")
    mask[arr] = True
    return mask


def onset_zone_statistics(values, onset_zone, *, channels=None, metric: str = "metric",
                          direction: str = "higher", n_permutations: int = 10_000, seed: int = 0,
                          exclude_nonfinite: bool = False) -> OnsetZoneStats:
    """Compare a per-electrode metric between onset-zone and other electrodes (exploratory).

    Parameters
    ----------
    values : array_like, shape (n,)
        One value per electrode.
    onset_zone : array_like
        Boolean mask (n,), electrode indices, or channel names (with ``channels``).
    channels : sequence of str, optional
    metric : str
        Name of the metric (for the tables).
    direction : {"higher", "lower"}
        Which way "ranks first" points.
    n_permutations : int
        Relabellings drawn (seeded); when all ``C(n, n₁)`` fit in this number they are
        enumerated and the p-value is exact.
    seed : int
    exclude_nonfinite : bool
        Leave out electrodes whose value is NaN/inf (e.g. unverified energies) and list them in
        ``excluded``; otherwise such values are an error.

    Returns
    -------
    OnsetZoneStats

    Raises
    ------
    EcogsteerError
        Non-finite values (unless excluded), or fewer than one electrode in either group.

    Notes
    -----
    AUC from the average ranks: ``AUC = (R₁ − n₁(n₁+1)/2)/(n₁ n₀)`` with ``R₁`` the rank sum of the
    onset-zone electrodes (= Mann–Whitney ``U/(n₁ n₀)``).  The permutation distribution reuses the
    same ranks, so every relabelling costs ``n₁`` additions.

    Examples
    --------
    >>> import numpy as np
    >>> res = onset_zone_statistics([5.0, 4.0, 1.0, 2.0, 0.5], [0, 1])
    >>> res.auc, res.exact, round(res.p_value, 3)     # the two top electrodes: 1 of 10 labellings
    (1.0, True, 0.1)
    """
    v = np.asarray(values, float)
    if v.ndim != 1:
        raise EcogsteerError(f"values must be a vector (one per electrode), got shape {v.shape}")
    n = v.size
    names = [str(c) for c in channels] if channels is not None else [str(i) for i in range(n)]
    if len(names) != n:
        raise EcogsteerError(f"channels has {len(names)} names for {n} values")
    if direction not in ("higher", "lower"):
        raise EcogsteerError(f'direction must be "higher" or "lower", got {direction!r}')
    soz = onset_zone_mask(onset_zone, n, channels)
    finite = np.isfinite(v)
    excluded = tuple(names[i] for i in np.flatnonzero(~finite))
    if excluded and not exclude_nonfinite:
        raise EcogsteerError(f"{metric} is not finite on {len(excluded)} electrode(s) (first: {excluded[0]}); "
                             "pass exclude_nonfinite=True to leave them out")
    keep = np.flatnonzero(finite)
    v, soz, names = v[keep], soz[keep], [names[i] for i in keep]
    n = v.size
    n1 = int(soz.sum())
    n0 = n - n1
    if n1 < 1 or n0 < 1:
        raise EcogsteerError(f"need at least one onset-zone and one other electrode with a finite {metric}, "
                             f"got {n1} and {n0}")
    score = v if direction == "higher" else -v
    ranks = stats.rankdata(score)                      # average ranks, 1 = lowest score
    auc = _auc(ranks[soz].sum(), n1, n0)

    total = math.comb(n, n1)
    rng = None
    if total <= n_permutations:
        exact = True
        sums = np.array([ranks[list(c)].sum() for c in combinations(range(n), n1)])
        null = _auc(sums, n1, n0)
        p = float(np.mean(null >= auc - 1e-12))
        n_perm = total
    else:
        exact = False
        rng = np.random.default_rng(seed)
        hits, done = 0, 0
        while done < n_permutations:
            b = min(10_000, n_permutations - done)
            pick = np.argsort(rng.random((b, n)), axis=1)[:, :n1]
            null = _auc(ranks[pick].sum(axis=1), n1, n0)
            hits += int(np.sum(null >= auc - 1e-12))
            done += b
        p = (1.0 + hits) / (1.0 + n_permutations)
        n_perm = int(n_permutations)

    a, b = v[soz], v[~soz]
    m1, m0 = float(a.mean()), float(b.mean())
    if n1 + n0 > 2:
        sp = math.sqrt(((n1 - 1) * (a.var(ddof=1) if n1 > 1 else 0.0)
                        + (n0 - 1) * (b.var(ddof=1) if n0 > 1 else 0.0)) / (n1 + n0 - 2))
    else:
        sp = float("nan")
    d = (m1 - m0) / sp if sp > 0 else float("nan")
    g = d * (1.0 - 3.0 / (4.0 * (n1 + n0) - 9.0)) if np.isfinite(d) and n1 + n0 > 2 else float("nan")

    # per-electrode: rank (1 = first in direction), share of the others it beats, z against the others
    order_rank = stats.rankdata(-score, method="min")
    others = score[~soz]
    pct = np.array([(np.sum(others < s) + 0.5 * (np.sum(others == s) - (0 if o else 1))) / max(n0 - (0 if o else 1), 1)
                    for s, o in zip(score, soz)])
    z = np.empty(n)
    for i in range(n):
        ref = v[~soz] if soz[i] else np.delete(v[~soz], np.flatnonzero(np.flatnonzero(~soz) == i))
        sd = ref.std(ddof=1) if ref.size > 1 else float("nan")
        z[i] = (v[i] - ref.mean()) / sd if ref.size and sd > 0 else float("nan")
    table = pd.DataFrame({"channel": names, "value": v, "onset_zone": soz, "rank": order_rank.astype(int),
                          "percentile": pct, "z": z})
    return OnsetZoneStats(metric=metric, direction=direction, auc=float(auc), p_value=float(p),
                          n_permutations=n_perm, exact=exact, seed=None if exact else int(seed),
                          cohen_d=float(d), hedges_g=float(g), mean_onset=m1, mean_other=m0,
                          n_onset=n1, n_other=n0, electrodes=table, excluded=excluded)


def _auc(rank_sum, n1, n0):
    return (np.asarray(rank_sum, float) - n1 * (n1 + 1) / 2.0) / (n1 * n0)


# --------------------------------------------------------------------------- across recordings

EXPLORATORY_COHORT = ("Exploratory: recordings (patients) are weighted equally; labels are permuted within each "
                      "recording, which keeps each patient's electrodes and onset-zone size but treats that "
                      "patient's electrodes as exchangeable (they are spatially correlated, so the null is "
                      "optimistic); onset-zone labels are clinical judgements; not corrected for the number of "
                      "metrics compared.")


@dataclass(frozen=True)
class CohortOnsetZoneStats:
    """Onset-zone vs other electrodes for one metric, per recording and pooled (see :func:`cohort_onset_zone_statistics`).

    Attributes
    ----------
    metric, direction : str
    recordings : pandas.DataFrame
        One row per recording analysed: ``recording``, ``n_onset``, ``n_other``, ``auc``, ``auc_low``,
        ``auc_high`` (Newcombe's 95 % interval), ``hedges_g``, ``p_value`` (within the recording,
        one-sided permutation over its electrodes).
    mean_auc : float
        The mean of the recordings' AUCs (each recording counts once).
    mean_auc_low, mean_auc_high : float
        95 % interval of that mean over recordings (Student t, ``N − 1`` degrees of freedom; NaN for
        one recording).
    p_value : float
        One-sided permutation p-value of ``mean_auc``: labels permuted within each recording,
        ``(1 + #{mean_perm >= mean_auc}) / (1 + n_permutations)``.
    n_permutations, seed : int
    skipped : dict
        Recording -> why it was left out (no onset-zone electrode, no other electrode, …).
    note : str
        The exploratory caveat.
    """

    metric: str
    direction: str
    recordings: pd.DataFrame = field(compare=False)
    mean_auc: float
    mean_auc_low: float
    mean_auc_high: float
    p_value: float
    n_permutations: int
    seed: int
    skipped: dict = field(default_factory=dict)
    note: str = EXPLORATORY_COHORT

    def as_dict(self) -> dict:
        """The scalars and the per-recording rows (JSON-ready; NaN as None)."""
        def num(v):
            return float(v) if np.isfinite(v) else None

        rows = [{k: (num(v) if isinstance(v, float) else (int(v) if isinstance(v, (np.integer,)) else v))
                 for k, v in r.items()} for r in self.recordings.to_dict("records")]
        return {"metric": self.metric, "direction": self.direction, "mean_auc": num(self.mean_auc),
                "mean_auc_interval": [num(self.mean_auc_low), num(self.mean_auc_high)],
                "p_value": num(self.p_value), "n_permutations": self.n_permutations, "seed": self.seed,
                "n_recordings": len(rows), "recordings": rows, "skipped": dict(self.skipped), "note": self.note}


def auc_interval(auc: float, n1: int, n0: int, level: float = 0.95) -> tuple[float, float]:
    """Newcombe's score interval for an AUC (the Mann–Whitney ``U / (n₁ n₀)``).

    Method 5 of Newcombe (Stat. Med. 2006, 25:543): the ends are the ``θ`` with
    ``(AUC − θ)² = z² V(θ)``, ``V(θ) = θ(1−θ)/(n₁n₀) · [1 + N*((1−θ)/(2−θ) + θ/(1+θ))]``,
    ``N* = (n₁ + n₀)/2 − 1`` (Hanley and McNeil's variance with its two ``Q`` terms in
    terms of ``θ``).  Unlike ``AUC ± z SE`` it stays in [0, 1] and does not shrink
    to a point at AUC = 0 or 1.

    Examples
    --------
    >>> lo, hi = auc_interval(1.0, 2, 3)
    >>> 0.3 < lo < 1.0, hi
    (True, 1.0)
    """
    from scipy import optimize

    if n1 < 1 or n0 < 1:
        raise EcogsteerError(f"an AUC interval needs both groups, got {n1} and {n0} electrodes")
    z = float(stats.norm.ppf(0.5 + level / 2.0))
    a = float(auc)
    nstar = (n1 + n0) / 2.0 - 1.0

    def f(t):
        v = t * (1.0 - t) / (n1 * n0) * (1.0 + nstar * ((1.0 - t) / (2.0 - t) + t / (1.0 + t)))
        return (a - t) ** 2 - z * z * v

    # f < 0 just inside the interval; at AUC = 0 or 1 the estimate itself is a root (V = 0): step off it
    inner = min(max(a, 1e-9), 1.0 - 1e-9)
    lo = 0.0 if f(0.0) <= 0 else optimize.brentq(f, 0.0, inner, xtol=1e-14)
    hi = 1.0 if f(1.0) <= 0 else optimize.brentq(f, inner, 1.0, xtol=1e-14)
    return float(lo), float(hi)


def cohort_onset_zone_statistics(table, metric: str, *, direction: str = "higher",
                                 n_permutations: int = 10_000, seed: int = 0) -> CohortOnsetZoneStats:
    """Onset-zone vs other electrodes of one per-electrode metric across recordings (exploratory).

    Each recording gives its AUC (the probability that an onset-zone electrode
    ranks before another of the same recording, :func:`onset_zone_statistics`)
    with Newcombe's interval (:func:`auc_interval`); the cohort's statistic is
    the mean AUC, every recording counting once, tested by permuting the labels
    **within each recording** (a stratified permutation test: each recording keeps
    its electrodes and its number of onset-zone electrodes).

    Parameters
    ----------
    table : pandas.DataFrame
        One row per electrode: ``recording``, ``onset_zone`` (bool) and the ``metric`` column.
        Electrodes whose value is not finite are left out (counted per recording).
    metric : str
        The column to compare.
    direction : {"higher", "lower"}
    n_permutations : int
    seed : int

    Returns
    -------
    CohortOnsetZoneStats

    Raises
    ------
    EcogsteerError
        A missing column, or no recording with both onset-zone and other electrodes.

    Examples
    --------
    >>> import pandas as pd
    >>> t = pd.DataFrame({"recording": ["a"] * 4 + ["b"] * 4, "onset_zone": [1, 0, 0, 0, 1, 1, 0, 0],
    ...                   "m": [9.0, 1, 2, 3, 5, 6, 1, 2]})
    >>> res = cohort_onset_zone_statistics(t.astype({"onset_zone": bool}), "m")
    >>> res.recordings["auc"].tolist(), res.mean_auc
    ([1.0, 1.0], 1.0)
    """
    if direction not in ("higher", "lower"):
        raise EcogsteerError(f'direction must be "higher" or "lower", got {direction!r}')
    if not isinstance(table, pd.DataFrame):
        raise EcogsteerError(f"table must be a pandas DataFrame, got {type(table).__name__}")
    missing = [c for c in ("recording", "onset_zone", metric) if c not in table.columns]
    if missing:
        raise EcogsteerError(f"the electrode table has no column {missing[0]!r} (columns: {listing(table.columns)})")
    n_permutations = int(n_permutations)
    if n_permutations < 1:
        raise EcogsteerError(f"n_permutations must be >= 1, got {n_permutations}")
    rows, ranks, skipped = [], [], {}
    for name, grp in table.groupby("recording", sort=False):
        v = np.asarray(grp[metric], float)
        soz = np.asarray(grp["onset_zone"], bool)
        keep = np.isfinite(v)
        v, soz = v[keep], soz[keep]
        n1, n0 = int(soz.sum()), int((~soz).sum())
        if n1 < 1 or n0 < 1:
            skipped[str(name)] = (f"{n1} onset-zone and {n0} other electrode(s) with a finite {metric}"
                                  + (f" ({int((~keep).sum())} not finite)" if (~keep).any() else ""))
            continue
        st = onset_zone_statistics(v, soz, metric=metric, direction=direction,
                                   n_permutations=n_permutations, seed=seed)
        lo, hi = auc_interval(st.auc, n1, n0)
        rows.append({"recording": str(name), "n_onset": n1, "n_other": n0, "auc": st.auc, "auc_low": lo,
                     "auc_high": hi, "hedges_g": st.hedges_g, "p_value": st.p_value,
                     "n_excluded": int((~keep).sum())})
        ranks.append((stats.rankdata(v if direction == "higher" else -v), n1, n0))
    if not rows:
        raise EcogsteerError(f"no recording has both onset-zone and other electrodes with a finite {metric}: "
                             + "; ".join(f"{k}: {v}" for k, v in skipped.items()))
    aucs = np.array([r["auc"] for r in rows])
    N = aucs.size
    mean = float(aucs.mean())
    if N > 1:
        half = float(stats.t.ppf(0.975, N - 1)) * float(aucs.std(ddof=1)) / math.sqrt(N)
        lo, hi = mean - half, mean + half
    else:
        lo = hi = float("nan")
    # stratified permutation: the null mean AUC of independent relabellings within each recording
    rng = np.random.default_rng(seed)
    hits, done = 0, 0
    while done < n_permutations:
        b = min(2_000, n_permutations - done)
        total = np.zeros(b)
        for r, n1, n0 in ranks:
            pick = np.argsort(rng.random((b, r.size)), axis=1)[:, :n1]
            total += _auc(r[pick].sum(axis=1), n1, n0)
        hits += int(np.sum(total / N >= mean - 1e-12))
        done += b
    return CohortOnsetZoneStats(metric=metric, direction=direction, recordings=pd.DataFrame(rows),
                                mean_auc=mean, mean_auc_low=lo, mean_auc_high=hi,
                                p_value=(1.0 + hits) / (1.0 + n_permutations), n_permutations=n_permutations,
                                seed=int(seed), skipped=skipped)
