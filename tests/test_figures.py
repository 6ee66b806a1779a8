"""Figures: structure (axes, lines, marks), data drawn = data given, PNG output, NaN rejected."""

import io
import subprocess
import sys

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection
from matplotlib.patches import FancyArrowPatch, Rectangle
from PIL import Image

from ecogsteer.viz import figures as F

RNG = np.random.default_rng(3)
CH = ["$G11", "<x>", "LG3", "RF1"]
PNG = b"\x89PNG\r\n\x1a\n"


def _lines(ax, label=None):
    return [ln for ln in ax.get_lines() if label is None or ln.get_label() == label]


def _main_axes(fig):
    """Axes that are not colour bars."""
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]


def test_alpha_timecourse_lines_and_seizure_marks():
    t = np.arange(30) + 0.5
    alpha = RNG.uniform(0, 1, (30, 4))
    ci = np.stack([alpha - 0.1, alpha + 0.1], axis=-1)
    fig = F.plot_alpha_timecourse(t, alpha, CH, onset=10.0, offset=20.0, ci=ci)
    assert isinstance(fig.canvas, FigureCanvasAgg)
    (ax,) = fig.axes
    chan = [ln for ln in ax.get_lines() if ln.get_label() in CH]
    assert [ln.get_label() for ln in chan] == CH
    for i, ln in enumerate(chan):
        np.testing.assert_array_equal(ln.get_xdata(), t)
        np.testing.assert_array_equal(ln.get_ydata(), alpha[:, i])
    (onset,) = _lines(ax, "seizure onset")
    (offset,) = _lines(ax, "seizure offset")
    assert list(onset.get_xdata()) == [10.0, 10.0] and list(offset.get_xdata()) == [20.0, 20.0]
    assert sum(isinstance(c, PolyCollection) for c in ax.collections) == 4  # one CI band per channel
    spans = [p for p in ax.patches if p.get_label() == "_ictal span"]
    assert len(spans) == 1
    assert ax.get_xlabel() == "time (s)" and "α" in ax.get_ylabel()


def test_alpha_timecourse_without_marks():
    fig = F.plot_alpha_timecourse([0.0, 1.0], [[0.1, 0.2], [0.3, 0.4]], ["a", "b"])
    assert len(fig.axes[0].get_lines()) == 2


def test_model_heatmaps_share_a_symmetric_scale():
    Ap, Ai = RNG.standard_normal((4, 4)), 3 * RNG.standard_normal((4, 4))
    ap, ai = RNG.uniform(0, 1, 4), RNG.uniform(0, 1, 4)
    fig = F.plot_model_heatmaps(Ap, Ai, CH, ap, ai)
    assert len(fig.axes) == 4  # two heatmaps, the alpha bars, one shared colour bar
    m = max(np.abs(Ap).max(), np.abs(Ai).max())
    heat = [ax for ax in _main_axes(fig) if ax.images]
    assert len(heat) == 2
    for ax, M in zip(heat, (Ap, Ai)):
        (im,) = ax.images
        np.testing.assert_array_equal(im.get_array(), M)
        assert im.get_clim() == pytest.approx((-m, m))
        assert [t.get_text() for t in ax.get_xticklabels()] == CH
    bars = [ax for ax in _main_axes(fig) if not ax.images][0]
    heights = [p.get_height() for p in bars.patches if isinstance(p, Rectangle)]
    np.testing.assert_allclose(heights, np.concatenate([ap, ai]))


def test_steering_panels():
    T, n, p = 50, 3, 2
    x, xt = RNG.standard_normal((T + 1, n)), RNG.standard_normal((T + 1, n))
    u, ut = RNG.standard_normal((T, p)), RNG.standard_normal((T, p))
    xd = np.array([5.0, 4.0, 3.0])
    fig = F.plot_steering(x, xt, u, ut, xd, "toy")
    assert len(fig.axes) == n + p
    for i, ax in enumerate(fig.axes[:n]):
        np.testing.assert_array_equal(_lines(ax, "achieved")[0].get_ydata(), x[:, i])
        np.testing.assert_array_equal(_lines(ax, "target network")[0].get_ydata(), xt[:, i])
        assert list(_lines(ax, "x_d")[0].get_ydata()) == [xd[i], xd[i]]
    for j, ax in enumerate(fig.axes[n:]):
        np.testing.assert_array_equal(_lines(ax, "u (applied)")[0].get_ydata(), u[:, j])
        np.testing.assert_array_equal(_lines(ax, "ũ (target)")[0].get_ydata(), ut[:, j])
        np.testing.assert_array_equal(_lines(ax, "u (applied)")[0].get_xdata(), np.arange(T))
    assert fig.get_suptitle() == "toy"
    fig2 = F.plot_steering(x, None, u, ut, xd, channels=["a", "b", "c"])
    assert len(fig2.axes[0].get_lines()) == 2 and fig2.axes[0].get_title() == "a"


def test_steering_many_states_grid_or_overlay():
    x, u = RNG.standard_normal((11, 15)), RNG.standard_normal((10, 5))
    fig = F.plot_steering(x, x, u, u, np.zeros(15), max_panels=16)
    assert len(fig.axes) == 20
    fig = F.plot_steering(x, x, u, u, np.zeros(15))  # 15 > 12 states: one panel each for x and u
    assert len(fig.axes) == 2
    top, bottom = fig.axes
    solid = [ln for ln in top.get_lines() if ln.get_linestyle() == "-"]
    np.testing.assert_array_equal(np.column_stack([ln.get_ydata() for ln in solid]), x)
    assert len([ln for ln in bottom.get_lines() if ln.get_linestyle() == "--"]) == 5


def test_step_scenarios_switch_line_and_scales():
    k = np.arange(101)
    bounded = np.sin(k / 5.0)
    exploding = 1.2 ** k  # max ~ 8e7 > 1e3
    resp = {"(1)": exploding, "(2)": bounded, "(3)": np.column_stack([bounded, exploding]), "(4)": bounded}
    fig = F.plot_step_scenarios(resp, switch_time=15)
    assert len(fig.axes) == 4
    assert [ax.get_title() for ax in fig.axes] == list(resp)
    assert [ax.get_yscale() for ax in fig.axes] == ["symlog", "linear", "linear", "linear"]
    np.testing.assert_array_equal(fig.axes[2].get_lines()[0].get_ydata(), bounded)  # first state
    switch = [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_linestyle() == ":"]
    assert len(switch) == 1 and switch[0].axes is fig.axes[3]
    assert list(switch[0].get_xdata()) == [15, 15] and switch[0].get_color() == "red"
    log = F.plot_step_scenarios({"a": -exploding}, scale="log")
    assert log.axes[0].get_yscale() == "log"
    np.testing.assert_array_equal(log.axes[0].get_lines()[0].get_ydata(), exploding)
    lin = F.plot_step_scenarios({"a": exploding}, scale="linear")
    assert lin.axes[0].get_yscale() == "linear"
    with pytest.raises(ValueError, match="switch_label"):
        F.plot_step_scenarios(resp, switch_time=3, switch_label="nope")


def test_topology_panels():
    n = 6
    A0 = RNG.standard_normal((n, n))
    Ad = A0 + np.diag(RNG.uniform(0, 1, n))
    B = (RNG.uniform(size=(n, 3)) < 0.5).astype(float)
    a0, ad = RNG.uniform(0, 1, n), RNG.uniform(0, 1, n)
    fig = F.plot_topology(A0, B, a0, ad, Ad)
    main = _main_axes(fig)
    assert len(main) == 3 and len(fig.axes) == 5
    np.testing.assert_array_equal(main[0].images[0].get_array(), B)
    np.testing.assert_array_equal(_lines(main[1], "α0 (initial)")[0].get_ydata(), a0)
    np.testing.assert_array_equal(_lines(main[1], "α_d (target)")[0].get_ydata(), ad)
    diff = np.array([[abs(A0[i, j] - Ad[i, j]) for j in range(n)] for i in range(n)])
    np.testing.assert_allclose(main[2].images[0].get_array(), diff)
    fig4 = F.plot_topology(A0, B, a0, ad, Ad, graph_positions=RNG.uniform(size=(n, 2)))
    assert len(_main_axes(fig4)) == 4


def test_network_graph_draws_one_arrow_per_coupling():
    A = np.array([[0.5, 0.0, -0.3, 0.0],
                  [0.2, 0.1, 0.0, 0.0],
                  [0.0, 0.0, 0.0, 0.9],
                  [0.01, -0.4, 0.0, 0.0]])
    nonzero = sum(1 for i in range(4) for j in range(4) if i != j and A[i, j] != 0)
    fig = F.plot_network_graph(A, CH)
    ax = _main_axes(fig)[0]
    assert sum(isinstance(p, FancyArrowPatch) for p in ax.patches) == nonzero == 5
    assert len(fig.axes) == 2  # graph + colour bar
    fig = F.plot_network_graph(A, CH, threshold=0.25)
    ax = _main_axes(fig)[0]
    assert sum(isinstance(p, FancyArrowPatch) for p in ax.patches) == 3
    texts = sorted(t.get_text() for t in ax.texts)
    assert texts == sorted(CH)
    pos = {c: (float(i), 0.0) for i, c in enumerate(CH)}
    assert len(F.plot_network_graph(A, CH, positions=pos).axes) == 2


def test_stability_panels():
    t = np.arange(10.0)
    rho = np.linspace(0.5, 1.4, 10)
    nun = (t > 5).astype(float)
    fig = F.plot_stability(t, rho, nun, onset=3.0, offset=7.0)
    assert len(fig.axes) == 2
    top, bottom = fig.axes
    np.testing.assert_array_equal(_lines(top, "ρ(A + diag α)")[0].get_ydata(), rho)
    assert list(_lines(top, "ρ = 1")[0].get_ydata()) == [1.0, 1.0]
    assert "approximation" in top.get_title() and "exact" in bottom.get_title().lower()
    np.testing.assert_array_equal(_lines(bottom, "unstable zeros")[0].get_ydata(), nun)
    assert list(_lines(bottom, "seizure onset")[0].get_xdata()) == [3.0, 3.0]


def test_png_bytes_and_save(tmp_path):
    fig = F.plot_stability([0.0, 1.0], [0.5, 0.6], [0.0, 0.0])
    w, h = fig.get_size_inches()
    data = F.figure_to_png_bytes(fig, dpi=50)
    assert data.startswith(PNG)
    img = Image.open(io.BytesIO(data))
    assert img.size == (round(w * 50), round(h * 50))
    for suffix, magic in ((".png", PNG), (".pdf", b"%PDF"), (".svg", b"<?xml")):
        out = F.save_figure(F.plot_stability([0.0, 1.0], [0.5, 0.6], [0.0, 0.0]), tmp_path / f"f{suffix}")
        assert out.read_bytes().startswith(magic)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.pdf", "f.png", "f.svg"]
    with pytest.raises(ValueError, match="unsupported figure format"):
        F.save_figure(F.plot_stability([0.0], [0.5], [0.0]), tmp_path / "f.jpg")


_NAN2 = np.array([[0.1, np.nan], [0.2, 0.3]])


@pytest.mark.parametrize("call, match", [
    (lambda: F.plot_alpha_timecourse([0.0, 1.0], _NAN2, ["a", "b"]), "alpha contains non-finite"),
    (lambda: F.plot_alpha_timecourse([0.0, np.nan], np.ones((2, 2)), ["a", "b"]), "t_mid contains non-finite"),
    (lambda: F.plot_alpha_timecourse([0.0, 1.0], np.ones((2, 2)), ["a", "b"], onset=np.nan), "onset"),
    (lambda: F.plot_model_heatmaps(_NAN2, np.eye(2), ["a", "b"], [0, 0], [0, 0]), "A_pre contains non-finite"),
    (lambda: F.plot_steering(np.ones((3, 2)), None, np.ones((2, 2)), np.ones((2, 2)), [np.nan, 1.0]), "xd"),
    (lambda: F.plot_step_scenarios({"s": [0.0, np.inf]}), r"responses\['s'\] contains non-finite"),
    (lambda: F.plot_topology(np.eye(2), np.ones((2, 1)), [0, np.nan], [0, 0], np.eye(2)), "alpha0"),
    (lambda: F.plot_network_graph(_NAN2, ["a", "b"]), "A contains non-finite"),
    (lambda: F.plot_stability([0.0, 1.0], [0.5, np.nan], [0, 0]), "reed_radius contains non-finite"),
])
def test_nan_input_raises(call, match):
    with pytest.raises(ValueError, match=match):
        call()


@pytest.mark.parametrize("call, match", [
    (lambda: F.plot_alpha_timecourse([0.0, 1.0], np.ones((3, 2)), ["a", "b"]), "alpha must have length 2"),
    (lambda: F.plot_alpha_timecourse([0.0, 1.0], np.ones((2, 2)), ["a"]), "channels has 1 names"),
    (lambda: F.plot_alpha_timecourse([0.0, 1.0], np.ones((2, 2)), ["a", "b"], onset=2, offset=1), "before onset"),
    (lambda: F.plot_model_heatmaps(np.eye(2), np.eye(3), ["a", "b"], [0, 0], [0, 0]), "A_ictal must be 2 x 2"),
    (lambda: F.plot_step_scenarios({}), "non-empty dict"),
    (lambda: F.plot_step_scenarios({"a": np.ones((3, 2))}, state=2), "state 2 out of range"),
    (lambda: F.plot_network_graph(np.eye(2), ["a", "b"], positions={"a": (0, 0)}), "missing nodes"),
])
def test_bad_shapes_raise(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_module_does_not_touch_pyplot():
    code = ("import sys; import ecogsteer.viz.figures as F; "
            "F.figure_to_png_bytes(F.plot_stability([0.0, 1.0], [0.5, 0.6], [0.0, 0.0])); "
            "print('matplotlib.pyplot' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
