"""Issue 12, the report: what a reader sees first, per-channel numbers, scaling to many channels, units.

Every test here builds a report from plain arrays whose right answer is known, and reads the HTML back.
"""

import base64
import io
import re
from html import unescape

import numpy as np
import pytest
from PIL import Image

from ecogsteer.viz import report as R
from ecogsteer.viz import figures as F


def _text(html: str) -> str:
    html = re.sub(r"<img[^>]*>", "", html)
    html = re.sub(r"<style>.*?</style>", "", html, flags=re.S)
    return re.sub(r"\s+", " ", unescape(re.sub(r"<[^>]+>", " ", html)))


def _estimates(n=2, W=30, rel=1.82, var1=1.3, seed=0):
    rng = np.random.default_rng(seed)
    t0 = np.arange(W, dtype=float)
    r2 = np.clip(0.9 + 0.02 * rng.standard_normal((W, n)) - 0.1 * np.arange(n) / max(n, 1), 0, 1)
    return {"t_start": t0, "t_stop": t0 + 1.0, "alpha": 0.5 + 0.1 * rng.standard_normal((W, n)),
            "channels": [f"G{i + 1}" for i in range(n)], "r2": r2.mean(axis=1), "r2_channels": r2,
            "rel_err_persistence": np.full(W, rel), "rel_err_var1": np.full(W, var1),
            "rel_err_persistence_channels": np.full((W, n), rel), "sfreq": 400.0}


def _ok_steering(n=2, T=100):
    A = -0.2 * np.eye(n)
    return {"name": "pre_to_ictal", "arrays": {
        "u": np.zeros((T, n)), "u_tilde": np.zeros((T, n)), "x": np.zeros((T + 1, n)), "K": np.zeros((n, n)),
        "alpha": np.full(n, 0.5), "A": A, "B": np.eye(n), "alpha_d": np.full(n, 0.5), "A_d": A,
        "x0": np.zeros(n), "xd": np.zeros(n)},
        "summary": {"status": "ok", "final_error": 0.0, "energy_u": 12.5, "peak_u": 1.0},
        "dt": 1 / 400.0, "units": "µV"}


def test_worse_than_persistence_is_on_the_first_screen_above_the_green_box(tmp_path):
    """The pt01 epoch predicts at 1.82 × persistence: the page must say so before any 'Target reached'."""
    html = R.build_report(tmp_path / "r.html", title="t", estimates=_estimates(), steering=[_ok_steering()],
                          recording={"channels": ["G1", "G2"], "sfreq": 400.0, "onset": 10.0}).read_text()
    text = _text(html)
    first = text.index("The models predict held-out samples worse than persistence (a predictor without parameters)")
    assert "1.82 × that of persistence" in text and "1.30 × that of a ridge VAR(1)" in text
    assert first < text.index(R.STATUS_TEXT["ok"])  # the verdict precedes every green box ...
    assert html.index('class="findings"') < html.index('class="status ok"')
    assert "on models that predict worse than persistence" in text  # ... and qualifies the steering status
    # the held-out table gives both baselines and the verdict
    row = re.search(r"<td>all windows</td>(.*?)</tr>", html, re.S).group(1)
    assert "1.82" in row and "1.3" in row and "worse than persistence" in row


def test_a_model_better_than_persistence_but_not_var1_is_said_so(tmp_path):
    html = R.build_report(tmp_path / "r.html", title="t", estimates=_estimates(rel=0.8, var1=1.1)).read_text()
    text = _text(html)
    assert "better than the predictors without parameters but worse than a ridge VAR(1)" in text
    assert "1.10 × that of a ridge VAR(1)" in text
    assert '<li class="warn">' in html


def test_a_loss_to_linear_extrapolation_is_bad_and_the_coupling_support_is_stated(tmp_path):
    # issue 20: a model that loses to a predictor with no parameters is flagged, whichever it is
    est = _estimates(rel=0.7, var1=0.9)
    est["rel_err_linear"] = np.full(30, 1.25)
    est["rel_err_uncoupled"] = np.full(30, 0.999)
    est["penalty"] = np.r_[np.full(20, np.inf), np.full(10, 3.0)]
    est["penalty_rel"] = np.r_[np.full(20, np.inf), np.full(10, 100.0)]
    est["coupling"] = "auto"
    html = R.build_report(tmp_path / "r.html", title="t", estimates=est, steering=[_ok_steering()],
                          recording={"channels": ["G1", "G2"], "sfreq": 400.0, "onset": 10.0}).read_text()
    text = _text(html)
    first = text.index("The models predict held-out samples worse than linear extrapolation (a predictor without "
                       "parameters)")
    assert first < text.index(R.STATUS_TEXT["ok"])
    assert "1.25 × that of linear extrapolation" in text and "0.70 × that of persistence" in text
    assert "The data support little coupling (coupling estimator “auto”): its gain over the uncoupled model is 1" in text
    assert "chose no coupling in 67 % of the windows" in text
    assert "Coupling estimator: “auto”; validated penalty ρ = λ/s²" in text
    assert "median 100 over the 10 of 30 windows that kept a coupling" in text
    assert "on models that predict worse than linear extrapolation" in text
    row = re.search(r"<td>all windows</td>(.*?)</tr>", html, re.S).group(1)
    assert "1.25" in row and "0.999" in row and "67 %" in row and "worse than linear extrapolation" in row
    # and where every predictor is beaten and the coupling helps, it says that
    est["rel_err_linear"][:] = 0.8
    est["rel_err_uncoupled"][:] = 0.9
    est["penalty"][:] = 2.0
    text = _text(R.build_report(tmp_path / "s.html", title="t", estimates=est).read_text())
    assert "at least as well as every predictor compared" in text
    assert "The coupling improves on the uncoupled model by a factor 1.11" in text


def test_per_channel_r2_is_each_channels_own(tmp_path):
    est = _estimates(n=3)
    est["r2_channels"] = np.tile([0.31, 0.62, 0.97], (30, 1)) + np.linspace(0, 0.01, 30)[:, None]
    est["r2"] = est["r2_channels"].mean(axis=1)  # the pooled value must not be shown per channel
    html = R.build_report(tmp_path / "r.html", title="t", estimates=est).read_text()
    rows = re.findall(r"<tr><td class=\"num\">(G\d)</td>(.*?)</tr>", html, re.S)
    got = {ch: re.findall(r'<td class="num">([^<]*)</td>', cells)[2] for ch, cells in rows}  # median α, 5–95 %, R²
    want = {f"G{i + 1}": f"{np.median(est['r2_channels'][:, i]):.4g}" for i in range(3)}
    assert got == want
    # the estimates.npz form: r2 is (W, n), r2_overall (W,)
    npz = dict(est, r2=est["r2_channels"], r2_overall=est["r2"])
    del npz["r2_channels"]
    html = R.build_report(tmp_path / "n.html", title="t", estimates=npz).read_text()
    rows = re.findall(r"<tr><td class=\"num\">(G\d)</td>(.*?)</tr>", html, re.S)
    assert {ch: re.findall(r'<td class="num">([^<]*)</td>', c)[2] for ch, c in rows} == want


def _png_size(html: str, caption_start: str):
    m = re.search(r'<img src="data:image/png;base64,([^"]+)" alt="' + re.escape(caption_start), html)
    assert m, caption_start
    return Image.open(io.BytesIO(base64.b64decode(m.group(1)))).size


def test_83_channels_heatmaps_large_matrices_and_collapsed_tables(tmp_path):
    n = 83
    est = _estimates(n=n, W=12, rel=0.7, var1=0.9)
    est["rel_err_persistence_channels"][:, [5, 40]] = 1.6  # two channels predict worse than persistence
    names = est["channels"]
    rng = np.random.default_rng(1)
    models = {"pre": {"alpha": np.full(n, 0.5), "A": 0.01 * rng.standard_normal((n, n)) - 0.3 * np.eye(n)},
              "ictal": {"alpha": 0.6 + np.linspace(0, 0.3, n), "A": 0.01 * rng.standard_normal((n, n)) - 0.3 * np.eye(n)}}
    html = R.build_report(tmp_path / "r.html", title="t", estimates=est, models=models,
                          recording={"channels": names, "soz_channels": ["G3"], "onset": 5.0}).read_text()
    text = _text(html)
    # α(t) is a channels × time heatmap, not 83 overlaid lines
    assert "Fractional order α per channel (rows) and window (columns)" in text
    # the matrices are drawn large: at 83 channels each heatmap gets about half the page width
    w, h = _png_size(html, "Coupling matrices A")
    assert w >= 1500 and h >= 1000
    # the per-channel table shows the exceptions, the full table folds away
    alpha = re.search(r'<section id="alpha">(.*?)</section>', html, re.S).group(1)
    shown = alpha.split("<details>")[0]
    assert "2 of 83 channels: held-out error above persistence, listed below." in _text(shown)
    listed = re.findall(r'<tr><td class="num">([^<]+)</td>', shown)
    assert listed == ["G3 (SOZ)", "G6", "G41"]
    assert "All 83 channels (table)" in alpha and len(re.findall(r"<tr>", alpha.split("<details>")[1])) >= 84
    # the models table too: a summary, the five largest changes and the onset zone, the rest folded
    mod = re.search(r'<section id="models">(.*?)</section>', html, re.S).group(1)
    assert "α rises in 83 of 83 channels" in _text(mod)
    shown = re.findall(r'<tr><td class="num">([^<]+)</td>', mod.split("<details>")[0])
    assert shown == ["G3 (SOZ)", "G79", "G80", "G81", "G82", "G83"]  # the onset zone and the 5 largest changes


def test_steering_table_collapses_to_the_failing_channels(tmp_path):
    n = 20
    item = _ok_steering(n=n)
    B = np.eye(n)[:, :18]  # the last two channels are not actuated
    item["arrays"].update(B=B, K=np.zeros((18, n)), u=np.zeros((100, 18)), u_tilde=np.zeros((100, 18)),
                          A_d=item["arrays"]["A"] + 0.1 * np.eye(n))
    html = R.build_report(tmp_path / "r.html", title="t", steering=[item]).read_text()
    sec = re.search(r'<section id="steering">(.*?)</section>', html, re.S).group(1)
    top = sec.split("<details>")[0]
    assert "18 of 20 channels: every condition holds; the 2 others are listed below." in _text(top)
    assert re.findall(r"<tr><td>(x\d+)</td>", top) == ["x19", "x20"]


def test_units_and_horizon_in_seconds(tmp_path):
    html = R.build_report(tmp_path / "r.html", title="t", steering=[_ok_steering()],
                          recording={"channels": ["G1", "G2"], "sfreq": 400.0}).read_text()
    text = _text(html)
    assert "100 steps = 0.25 s (one step = 2.5 ms)" in text  # 100 steps at 400 Hz
    assert "energy of the applied input Σ‖u[k]‖² (µV²) 12.5" in text
    assert "peak applied input max|u| (µV)" in text
    assert "signals and model states x in µV" in text and "States and inputs in µV" in text


def test_sections_only_when_they_apply(tmp_path):
    est = _estimates()
    rec = {"channels": ["G1", "G2"], "preprocessing": [{"name": "notch", "freqs": [], "bad_channels": {}},
                                                       {"name": "detect", "bads": {}, "z": 5}]}
    html = R.build_report(tmp_path / "r.html", title="t", recording=rec, estimates=est).read_text()
    heads = re.findall(r"<h2>([^<]+)</h2>", html)
    assert "2. Fractional order α(t)" in heads  # no onset: no "… and the seizure"
    assert not any("seizure" in h for h in heads)
    assert "Raw signals around the onset" not in html  # no signals given
    text = _text(html)
    assert "freqs=" not in text and "bads=" not in text and "bad_channels" not in text and "z=5" in text


def test_range_models_are_named_by_their_range(tmp_path):
    m = {"alpha": [0.5, 0.6], "A": -0.2 * np.eye(2), "t": -35.0, "t_start": 240.0, "t_stop": 290.0,
         "description": "median of 48 of 50 windows (2 flagged), −60 … −10 s"}
    html = R.build_report(tmp_path / "r.html", title="t", models={"pre": m, "ictal": dict(m, t=30.0)}).read_text()
    text = _text(html)
    assert "pre-ictal model: median of 48 of 50 windows (2 flagged), −60 … −10 s (240.000 – 290.000 s" in text
    assert "−35.000 s" not in text and "-35.000 s" not in text


def test_raw_traces_and_model_windows(tmp_path):
    rng = np.random.default_rng(3)
    sig = {"data": 50 * rng.standard_normal((2000, 3)), "sfreq": 200.0, "channels": ["G1", "G2", "G3"],
           "t0": 90.0}
    models = {"pre": {"alpha": np.zeros(3), "A": -0.1 * np.eye(3), "t_start": 91.0, "t_stop": 98.0, "windows": [1]},
              "ictal": {"alpha": np.zeros(3), "A": -0.1 * np.eye(3), "t_start": 101.0, "t_stop": 108.0,
                        "windows": [2]}}
    html = R.build_report(tmp_path / "r.html", title="t", signals=sig, models=models,
                          recording={"channels": ["G1", "G2", "G3"], "onset": 100.0}).read_text()
    assert "<h2>2. Raw signals around the onset</h2>" in html
    assert "Raw signals from 90.0 to 100.0 s (µV, before preprocessing" in _text(html)


def test_figures_mark_the_model_windows_and_mask_flagged_cells():
    t = np.arange(20) + 0.5
    a = np.linspace(0.2, 0.8, 20)[:, None] + np.zeros((1, 12))
    q = np.zeros((20, 12), np.uint8)
    q[3, 4] = 1
    spans = {"pre-ictal model": (2.0, 6.0), "ictal model": (12.0, 16.0)}
    fig = F.plot_channel_heatmap(t, a, [f"c{i}" for i in range(12)], quality=q, onset=10.0, spans=spans)
    ax = fig.axes[0]
    (img,) = [im for im in ax.get_images() if np.array_equal(np.ma.getdata(im.get_array()), a.T)]
    assert np.array_equal(img.get_array().mask, (q != 0).T)  # flagged cells are not drawn as data
    np.testing.assert_array_equal(img.get_array().data, a.T)
    labels = {p.get_label() for p in ax.patches}
    assert {"pre-ictal model windows", "ictal model windows"} <= labels
    fig = F.plot_alpha_timecourse(t, a[:, :2], ["a", "b"], onset=10.0, spans=spans)
    bars = [p for p in fig.axes[0].patches if p.get_label().endswith("model windows")]
    assert sorted(p.get_label() for p in bars) == ["ictal model windows", "pre-ictal model windows"]
    with pytest.raises(ValueError, match="span 'x'"):
        F.plot_alpha_timecourse(t, a[:, :2], ["a", "b"], spans={"x": (3.0, 1.0)})


def test_raw_traces_figure_many_channels_is_a_heatmap_with_the_onset_zone_traced():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((500, 20))
    fig = F.plot_raw_traces(X, 100.0, [f"c{i}" for i in range(20)], t0=5.0, onset=7.0, soz=["c3", "c7"])
    ax_h, ax = [a for a in fig.axes if a.get_label() != "<colorbar>"]
    (im,) = ax_h.get_images()
    np.testing.assert_array_equal(im.get_array(), X.T)
    traces = [ln for ln in ax.get_lines() if len(ln.get_xdata()) == 500]
    assert len(traces) == 2  # the two onset-zone channels
    np.testing.assert_allclose(traces[0].get_ydata(), X[:, 3] - np.median(X[:, 3]))


def test_template_is_a_packaged_file():
    from importlib.resources import files

    tpl = files("ecogsteer.viz") / "templates" / "report.html.j2"
    assert tpl.is_file() and "{% macro figure(f)" in tpl.read_text()
    assert "_TEMPLATE" not in vars(R)


def test_stability_rows_call_a_singular_A_marginal_not_unstable():
    # A 1 = 0 (common-average reference): z = 1 is a zero of det(diag(z(1 - 1/z)^α) - A); with
    # A = -0.1 (I - 11ᵀ/n) the other eigenvalues are -0.1, whose zeros lie inside the unit disk.
    from ecogsteer.viz.report import _stability_rows

    n = 4
    A = -0.1 * (np.eye(n) - np.ones((n, n)) / n)
    rows, notes = _stability_rows({"pre": {"alpha": np.full(n, 0.7), "A": A}}, None)
    exact = [r for r in rows if "exact" in r["test"]][0]
    assert not exact["stable"] and exact["value"].startswith("0 unstable zero(s); marginal: A is singular")
    assert len(notes) == 1 and "marginal, not stable" in notes[0] and "grows without bound" not in notes[0]


def test_a_steering_horizon_beyond_the_predictability_horizon_is_on_the_first_screen(tmp_path):
    st = _ok_steering()
    st["summary"] = dict(st["summary"], horizon=100, predictability_horizon=3, predictability_horizon_seconds=0.0075,
                         predictability_beyond=False, predictability_horizon_persistence=9,
                         predictability_beyond_persistence=False)
    st["dt"] = 1 / 400
    html = R.build_report(tmp_path / "r.html", title="t", estimates=_estimates(rel=0.7, var1=0.9), steering=[st],
                          recording={"channels": ["G1", "G2"], "sfreq": 400.0, "onset": 10.0}).read_text()
    text = _text(html)
    first = text.index("Its horizon, 100 steps, lies beyond the 3 steps (0.0075 s) up to which its model predicts")
    assert first < text.index("Contents")
    assert re.search(r'<li class="warn">Steering', html)  # the status stays ok; the line is amber
    assert "predictability horizon of the original network's model" in text
    assert "3 steps = 0.0075 s (free-run forecasts" in text and "persistence alone 9 steps = 0.0225 s" in text
