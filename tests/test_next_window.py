"""Done-when of issue 20 on the real recordings: fit window w, predict window w + 1 one step ahead.

The predictions are written here, independently of the estimator: Grünwald–Letnikov weights by their
recursion, the memory sum by ``np.convolve`` over the recorded past (window w's history, window w and
window w + 1: the memory the fit had, carried on), and the uncoupled model by a brute-force profile (a
grid of α, one least-squares coefficient per channel).  The default model must
predict the next window at most 1.05 × as badly as the best of persistence, linear extrapolation and
the uncoupled model (medians over windows).
"""

import numpy as np
import pytest

from ecogsteer.io.recording import read_recording
from ecogsteer.pipeline.estimate import estimate_recording

GRID = np.linspace(0.0, 2.5, 126)


def gl(a, J):
    w = np.empty(J)
    w[0] = 1.0
    for j in range(1, J):
        w[j] = w[j - 1] * (j - 1 - a) / j
    return w


def gl_diff(x, a):
    """Δ^a x[k] = Σ_{j=0}^{k} ψ(a, j) x[k − j] over the whole past (one channel)."""
    return np.convolve(x, gl(a, len(x)))[: len(x)]


def uncoupled(x_win, x_past_win):
    """Brute-force uncoupled profile of one window: α_i on GRID and a_i = argmin ‖Δ^α x_i − a x_i[k−1]‖."""
    H = len(x_past_win) - len(x_win)
    n = x_win.shape[1]
    alpha, a = np.zeros(n), np.zeros(n)
    for i in range(n):
        best = np.inf
        xp = x_win[:-1, i]
        for g in GRID:
            d = gl_diff(x_past_win[:, i], g)[H + 1 :]
            c = xp @ d / (xp @ xp)
            r = d - c * xp
            if r @ r < best:
                best, alpha[i], a[i] = r @ r, g, c
    return alpha, np.diag(a)


def next_window_errors(x, bounds, hist, alpha, A):
    """Per window w: RMS one-step errors on window w + 1 of the model of w and of the three predictors."""
    out = {k: [] for k in ("model", "persistence", "linear", "uncoupled")}
    for w in range(len(bounds) - 1):
        (s, e), (s2, e2) = bounds[w], bounds[w + 1]
        h0 = max(0, s - hist)
        xc = x[h0:e2] - x[s:e].mean(axis=0)  # centred as the window the model was fitted on
        s, e, s2, e2 = s - h0, e - h0, s2 - h0, e2 - h0
        a_u, A_u = uncoupled(xc[s:e], xc[:e])
        prev = xc[s2 - 1 : e2 - 1]
        for key, (al, AA) in (("model", (alpha[w], A[w])), ("uncoupled", (a_u, A_u))):
            D = np.column_stack([gl_diff(xc[:, i], al[i])[s2:e2] for i in range(x.shape[1])])
            out[key].append(np.linalg.norm(D - prev @ AA.T))
        out["persistence"].append(np.linalg.norm(xc[s2:e2] - prev))
        out["linear"].append(np.linalg.norm(xc[s2:e2] - 2 * prev + xc[s2 - 2 : e2 - 2]))
    return {k: np.array(v) for k, v in out.items()}


CASES = {
    "pt01": ("ds003029_pt01_sz1_ezfragility/pt01EcoG.rda", {}),
    "neurovista": ("neurovista_karoly_2ch_seizures/Seizure_1.mat", {"sfreq": 400.0, "onset": 300.0}),
}


@pytest.mark.parametrize("name, window", [("pt01", 0.5), ("pt01", 1.0), ("neurovista", 1.0)])
def test_default_model_predicts_the_next_window_as_well_as_the_best_predictor_without_coupling(data_dir, name,
                                                                                              window):
    path, kw = CASES[name]
    rec = read_recording(data_dir / path, **kw)
    t_min = 200.0 if name == "neurovista" else None  # 220 windows of the seizure recording (pre-ictal and ictal)
    res = estimate_recording(rec, window=window, progress=False, ci=False, holdout=0, t_min=t_min)
    assert res.settings["coupling"] == "auto"
    cols = [list(rec.channels).index(c) for c in res.channels]
    x = np.asarray(rec.get_data(), float)[:, cols]
    fs = rec.sfreq
    bounds = [(int(round(a * fs)), int(round(b * fs))) for a, b in zip(res.t_start, res.t_stop)]
    hist = bounds[0][1] - bounds[0][0]  # the default history: as long as the window
    err = next_window_errors(x, bounds, hist, np.asarray(res.alpha), np.asarray(res.A))
    rel = {k: float(np.median(v / err["persistence"])) for k, v in err.items()}
    best = min(rel["persistence"], rel["linear"], rel["uncoupled"])
    assert rel["model"] <= 1.05 * best, rel
    # and the same on the least-squares coupling fails on the 84-channel grid: the test has teeth there
    if name == "pt01" and window == 0.5:
        ls = estimate_recording(rec, window=window, progress=False, ci=False, holdout=0, coupling="ls")
        err_ls = next_window_errors(x, bounds, hist, np.asarray(ls.alpha), np.asarray(ls.A))
        assert float(np.median(err_ls["model"] / err_ls["persistence"])) > 2 * best
