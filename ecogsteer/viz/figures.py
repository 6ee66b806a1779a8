"""Matplotlib figures of estimates, stability and steering runs.

Every function takes plain arrays and returns a :class:`matplotlib.figure.Figure`
drawn on an Agg canvas (no display, no pyplot state); nothing here touches
files except :func:`save_figure`.  Colours are colour-blind safe: the
Okabe–Ito palette for up to eight series (viridis beyond that), ``RdBu_r`` for
signed matrices and viridis for magnitudes.  NaN or infinite input raises
``ValueError`` — a figure never silently drops data.

The paper figures reproduced here (names as in the seed paper):

- ``param_state_steering`` — :func:`plot_steering`;
- ``test1`` — :func:`plot_step_scenarios`;
- ``watts_strogatz_analysis`` — :func:`plot_topology`;
- ``network_topology`` — :func:`plot_network_graph`.
"""

from __future__ import annotations

import io
import sys
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize, TwoSlopeNorm
from matplotlib.figure import Figure
from matplotlib.ticker import FixedLocator, MaxNLocator, NullLocator

from .._validate import as_sfreq
from ..atomic import atomic_write_bytes
from . import as_array, as_names

__all__ = [
    "plot_control_electrodes", "plot_onset_zone_forest", "plot_horizon_sweep", "plot_energy_vs_k", "plot_control_energy_curve", "plot_predictability",
    "plot_amplification",
    "OKABE_ITO",
    "plot_alpha_timecourse",
    "plot_model_heatmaps",
    "plot_steering",
    "plot_step_scenarios",
    "plot_topology",
    "plot_network_graph",
    "plot_stability",
    "plot_quality_flags",
    "plot_sensitivity",
    "plot_channel_heatmap",
    "plot_raw_traces",
    "plot_cohort_changes",
    "HEATMAP_CHANNELS",
    "figure_to_png_bytes",
    "save_figure",
]

#: Okabe & Ito (2008) colour-blind-safe palette.
OKABE_ITO = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00", "#F0E442", "#000000")
_BLUE, _ORANGE, _GREEN, _VERMILLION = OKABE_ITO[0], OKABE_ITO[1], OKABE_ITO[2], OKABE_ITO[5]
_DIVERGING = "RdBu_r"
_SEQUENTIAL = "viridis"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: Above this many channels, per-channel figures are channels × time heatmaps instead of overlaid lines.
HEATMAP_CHANNELS = 8
#: Shading of the windows the models came from (label → colour).
_SPAN_COLOURS = {"pre-ictal model": _BLUE, "ictal model": _ORANGE, "post-ictal model": _GREEN}


# --------------------------------------------------------------------------- helpers
def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _colors(n: int) -> list:
    if n <= len(OKABE_ITO):
        return list(OKABE_ITO[:n])
    return [colormaps[_SEQUENTIAL](v) for v in np.linspace(0.0, 0.95, n)]


def _style(ax) -> None:
    ax.grid(True, alpha=0.3, linewidth=0.6)
    ax.spines[["top", "right"]].set_visible(False)


def _legend(ax, n: int) -> None:
    if n <= 16:
        ax.legend(fontsize="small", ncols=1 if n <= 8 else 2, loc="upper left",
                  bbox_to_anchor=(1.01, 1.0), frameon=False)


def _mark_seizure(ax, onset, offset) -> None:
    """Onset/offset as vertical lines, the ictal span shaded between them."""
    for when, label in ((onset, "seizure onset"), (offset, "seizure offset")):
        if when is not None and not np.isfinite(when):
            raise ValueError(f"{label} must be a finite time, got {when}")
    if onset is not None and offset is not None:
        if offset < onset:
            raise ValueError(f"seizure offset ({offset}) is before onset ({onset})")
        ax.axvspan(onset, offset, color=_VERMILLION, alpha=0.08, linewidth=0, label="_ictal span")
    for when, label, style in ((onset, "seizure onset", "--"), (offset, "seizure offset", ":")):
        if when is not None:
            ax.axvline(float(when), color=_VERMILLION, linestyle=style, linewidth=1.4, label=label)


def _mark_spans(ax, spans) -> None:
    """Shade the windows each model came from: ``spans`` maps a label to ``(t_start, t_stop)`` (s)."""
    for k, (label, (a, b)) in enumerate((spans or {}).items()):
        if not (np.isfinite(a) and np.isfinite(b)) or b <= a:
            raise ValueError(f"span {label!r} must be a finite (start, stop) with start < stop, got {(a, b)}")
        col = _SPAN_COLOURS.get(label, OKABE_ITO[(k + 2) % len(OKABE_ITO)])
        patch = ax.axvspan(a, b, ymin=1.006, ymax=1.034, color=col, alpha=0.9, linewidth=0, label=f"{label} windows")
        patch.set_clip_on(False)  # a bar just above the plot: it hides no data


def _soz_ticks(axis, names, soz) -> None:
    """Colour the onset-zone tick labels (vermillion, bold)."""
    for lab in axis.get_ticklabels():
        if lab.get_text().removesuffix(" (SOZ)") in soz:
            lab.set_color(_VERMILLION)
            lab.set_fontweight("bold")


def _channel_groups(names) -> list[int]:
    """Indices where the electrode (the letters of a channel name) changes, e.g. G12 → ATT1."""
    import re

    stems = [re.sub(r"[^A-Za-z]+", "", str(c).split("-")[0]) for c in names]
    return [i for i in range(1, len(stems)) if stems[i] != stems[i - 1]]


def _name_ticks(axis, names, rotation: float = 0, max_labels: int = 24, fontsize="small") -> None:
    """Label an axis with names (at most ``max_labels`` of them)."""
    step = max(1, int(np.ceil(len(names) / max_labels)))
    idx = np.arange(0, len(names), step)
    axis.set_ticks(idx, [names[i] for i in idx], rotation=rotation, fontsize=fontsize)


def _matrix_ticks(ax, rows, cols) -> None:
    _name_ticks(ax.xaxis, cols, 90)
    _name_ticks(ax.yaxis, rows)


def _symmetric_limit(*arrays) -> float:
    m = max(float(np.max(np.abs(a))) if a.size else 0.0 for a in arrays)
    return m if m > 0 else 1.0


def _square(value, name: str, n: int | None = None) -> np.ndarray:
    M = as_array(value, name, ndim=2)
    if M.shape[0] != M.shape[1] or (n is not None and M.shape[0] != n):
        want = "square" if n is None else f"{n} x {n}"
        raise ValueError(f"{name} must be {want}, got shape {M.shape}")
    return M


def _close(fig: Figure) -> None:
    pyplot = sys.modules.get("matplotlib.pyplot")
    if pyplot is not None:  # only pyplot-managed figures need closing
        pyplot.close(fig)


# --------------------------------------------------------------------------- estimates
def _flag_mask(quality, shape, name="quality") -> np.ndarray:
    if quality is None:
        return np.zeros(shape, bool)
    q = np.asarray(quality)
    if q.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {q.shape}")
    return q != 0


def _modes_array(alpha_modes, a: np.ndarray) -> np.ndarray:
    """``(W, n, M)`` modes; NaN only as padding beyond the first mode (validated)."""
    if alpha_modes is None:
        return a[:, :, None]
    m = np.asarray(alpha_modes, dtype=float)
    if m.ndim != 3 or m.shape[:2] != a.shape:
        raise ValueError(f"alpha_modes must have shape {a.shape + ('M',)}, got {m.shape}")
    if not np.all(np.isfinite(m[..., 0])):
        raise ValueError("alpha_modes[..., 0] contains non-finite values")
    return m


def plot_alpha_timecourse(t_mid, alpha, channels, onset=None, offset=None, ci=None, *, quality=None,
                          alpha_modes=None, soz=(), spans=None) -> Figure:
    """α(t) per channel, with seizure onset/offset marked and flagged windows drawn as such.

    Parameters
    ----------
    t_mid : (W,) array
        Window centres in seconds.
    alpha : (W, n) array
        Fractional order per window and channel.
    channels : sequence of str
    onset, offset : float, optional
        Seizure onset/offset (s): dashed/dotted vertical lines, the ictal span shaded.
    ci : (W, n, 2) array, optional
        Lower/upper confidence bounds, drawn as bands (clean windows only).
    quality : (W, n) array, optional
        Quality bitmask (0 = clean).  A flagged channel-window is never drawn
        as data: the line has a gap there, and hollow markers show every mode
        of α (two, joined by a thin dotted line, where α is two-valued).
    alpha_modes : (W, n, M) array, optional
        Modes of α (NaN-padded); default ``alpha``.
    soz : sequence of str
        Seizure-onset-zone channels, labelled "(SOZ)" in the legend.
    spans : dict of str -> (float, float), optional
        Windows the models came from (e.g. ``{"pre-ictal model": (240, 290)}``),
        marked by a coloured bar along the time axis.

    Above :data:`HEATMAP_CHANNELS` channels use :func:`plot_channel_heatmap`.
    """
    t = as_array(t_mid, "t_mid", ndim=1)
    a = as_array(alpha, "alpha", ndim=2, shape=(t.size, None))
    n = a.shape[1]
    names = as_names(channels, n)
    flagged = _flag_mask(quality, a.shape)
    modes = _modes_array(alpha_modes, a)
    soz = set(soz or ())
    fig = _figure(9.0, 3.8)
    ax = fig.add_subplot()
    if ci is not None:
        c = as_array(ci, "ci", ndim=3, shape=(t.size, n, 2))
        if np.any(c[..., 0] > c[..., 1]):
            raise ValueError("ci lower bounds must not exceed the upper bounds")
    any_flag = False
    for i, (name, col) in enumerate(zip(names, _colors(n))):
        label = f"{name} (SOZ)" if name in soz else name
        clean = np.where(flagged[:, i], np.nan, a[:, i])
        ax.plot(t, clean, color=col, linewidth=1.4, label=label, marker="o" if t.size <= 60 else None,
                markersize=2.5)
        if ci is not None:
            ax.fill_between(t, c[:, i, 0], c[:, i, 1], where=~flagged[:, i], color=col, alpha=0.15, linewidth=0)
        w = np.flatnonzero(flagged[:, i])
        if w.size:
            any_flag = True
            for k in range(modes.shape[2]):
                ok = np.isfinite(modes[w, i, k])
                ax.plot(t[w][ok], modes[w, i, k][ok], linestyle="none", marker="o", markersize=5,
                        markerfacecolor="none", markeredgecolor=col, markeredgewidth=1.1)
            two = w[np.isfinite(modes[w, i, 1])] if modes.shape[2] > 1 else w[:0]
            if two.size:
                lo = np.nanmin(modes[two, i], axis=1)
                hi = np.nanmax(modes[two, i], axis=1)
                ax.vlines(t[two], lo, hi, colors=col, linestyles=":", linewidth=0.8)
    if any_flag:
        ax.plot([], [], linestyle="none", marker="o", markerfacecolor="none", markeredgecolor="0.3",
                label="flagged window (hollow; every mode)")
    _mark_seizure(ax, onset, offset)
    _mark_spans(ax, spans)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("fractional order α")
    ax.set_title("Fractional order α(t) per channel", pad=12)
    _style(ax)
    _legend(ax, n + (onset is not None) + (offset is not None) + any_flag + len(spans or {}))
    return fig


def plot_channel_heatmap(t_mid, values, channels, *, quality=None, onset=None, offset=None, soz=(),
                         spans=None, label: str = "fractional order α", title: str = "",
                         cmap: str = _SEQUENTIAL, symmetric: bool = False) -> Figure:
    """Channels × time heatmap of a per-window quantity (e.g. α), for many channels.

    Row ``i`` is ``channels[i]``, column ``w`` the window centred at
    ``t_mid[w]``.  Flagged channel-windows (``quality`` != 0) are never drawn
    as data: they are light grey with a hatch.  Onset-zone channels have red,
    bold labels and "(SOZ)"; thin lines separate the electrodes (channel-name
    letters).  ``spans`` marks the windows the models came from.

    Parameters
    ----------
    t_mid : (W,) array
    values : (W, n) array
    channels : sequence of str
    quality : (W, n) array, optional
    onset, offset : float, optional
    soz : sequence of str
    spans : dict of str -> (float, float), optional
    label : str
        Colour-bar label (with the unit).
    cmap : str
        Colour map; ``symmetric=True`` centres it on 0 (diverging maps).
    """
    t = as_array(t_mid, "t_mid", ndim=1)
    v = as_array(values, "values", ndim=2, shape=(t.size, None))
    n = v.shape[1]
    names = as_names(channels, n)
    flagged = _flag_mask(quality, v.shape)
    soz = set(soz or ())
    labels = [f"{c} (SOZ)" if c in soz else c for c in names]
    row_h = 0.115 if n > 40 else 0.16
    fig = _figure(10.0, 1.6 + row_h * n)
    ax = fig.add_subplot()
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    shown = np.ma.masked_array(v.T, mask=flagged.T)
    clean = v[~flagged]
    if symmetric:
        vmax = _symmetric_limit(clean if clean.size else v)
        norm = Normalize(-vmax, vmax)
    else:
        lo, hi = (float(clean.min()), float(clean.max())) if clean.size else (float(v.min()), float(v.max()))
        norm = Normalize(lo, hi if hi > lo else lo + 1.0)
    extent = (t[0] - dt / 2, t[-1] + dt / 2, n - 0.5, -0.5)
    if flagged.any():
        ax.imshow(np.where(flagged.T, 1.0, np.nan), aspect="auto", interpolation="nearest", cmap="Greys",
                  vmin=0, vmax=6, extent=extent)
        rows, cols = np.nonzero(flagged.T)
        ax.scatter(t[cols], rows, marker="x", s=min(12.0, 900.0 / max(n, 1)), linewidths=0.5, color="0.45",
                   label=f"flagged channel-window ({int(flagged.sum())}; not drawn as data)")
    im = ax.imshow(shown, aspect="auto", interpolation="nearest", cmap=cmap, norm=norm, extent=extent)
    fig.colorbar(im, ax=ax, label=label, shrink=min(1.0, 8.0 / (1.6 + row_h * n)) if n > 40 else 0.9,
                 fraction=0.04, pad=0.01)
    _name_ticks(ax.yaxis, labels, max_labels=120, fontsize=6.5 if n > 40 else "small")
    _soz_ticks(ax.yaxis, names, soz)
    for g in _channel_groups(names):
        ax.axhline(g - 0.5, color="white", linewidth=0.8)
    _mark_seizure(ax, onset, offset)
    _mark_spans(ax, spans)
    ax.set_xlabel("time (s)")
    ax.set_title(title or f"{label[:1].upper()}{label[1:]} per channel and window ({n} channels)", pad=12)
    handles = [h for h in ax.get_legend_handles_labels()[1] if not h.startswith("_")]
    if handles:
        ax.legend(fontsize="small", loc="lower left", bbox_to_anchor=(0.0, 1.01), ncols=4, frameon=False)
    return fig


def plot_raw_traces(data, sfreq, channels, *, t0: float = 0.0, onset=None, offset=None, soz=(), spans=None,
                    unit: str = "µV", max_traces: int = HEATMAP_CHANNELS) -> Figure:
    """Raw signals around the seizure onset: stacked traces, or a heatmap for many channels.

    Parameters
    ----------
    data : (K, n) array
        Signals in ``unit`` (the report uses µV), sample ``k`` at ``t0 + k / sfreq``.
    sfreq : float
    channels : sequence of str
    t0 : float
        Time of the first sample (s from the start of the recording).
    onset, offset : float, optional
    soz : sequence of str
    spans : dict of str -> (float, float), optional
        Windows the models came from.
    unit : str
    max_traces : int
        Up to this many channels, one stacked trace each (with a scale bar).
        Above it, a channels × time heatmap of every channel (diverging, symmetric
        about 0, its colour scale at the 99th percentile of |x|, said on the
        colour bar) over stacked traces of the onset-zone channels (at most
        ``max_traces``; the first channels when none is known).
    """
    X = as_array(data, "data", ndim=2)
    K, n = X.shape
    names = as_names(channels, n)
    sfreq = as_sfreq(sfreq)
    if K < 2:
        raise ValueError(f"data must have at least 2 samples, got shape {X.shape}")
    soz = set(soz or ())
    t = t0 + np.arange(K) / sfreq
    heat = n > max_traces
    traced = list(range(n)) if not heat else ([i for i, c in enumerate(names) if c in soz][:max_traces]
                                              or list(range(min(n, max_traces))))
    h_trace = 0.45 * len(traced) + 0.9
    h_heat = (1.6 + 0.09 * n) if heat else 0.0
    fig = _figure(10.0, h_trace + h_heat)
    if heat:
        ax_h, ax = fig.subplots(2, 1, sharex=True, height_ratios=[h_heat, h_trace])
        vmax = float(np.percentile(np.abs(X), 99)) or 1.0
        im = ax_h.imshow(X.T, aspect="auto", interpolation="nearest", cmap=_DIVERGING, vmin=-vmax, vmax=vmax,
                         extent=(t[0], t[-1], n - 0.5, -0.5))
        fig.colorbar(im, ax=ax_h, extend="both", fraction=0.04, pad=0.01,
                     label=f"signal ({unit}); scale ±{vmax:.3g}, the 99th percentile of |x|")
        labels = [f"{c} (SOZ)" if c in soz else c for c in names]
        _name_ticks(ax_h.yaxis, labels, max_labels=120, fontsize=6.5 if n > 40 else "small")
        _soz_ticks(ax_h.yaxis, names, soz)
        for g in _channel_groups(names):
            ax_h.axhline(g - 0.5, color="0.2", linewidth=0.5)
        _mark_seizure(ax_h, onset, offset)
        ax_h.set_title(f"Raw signals of all {n} channels around the onset ({unit})", fontsize="medium")
    else:
        ax = fig.add_subplot()
    sub = X[:, traced]
    spread = float(np.percentile(np.abs(sub - np.median(sub, axis=0)), 99)) if sub.size else 1.0
    gap = 2.2 * (spread or 1.0)
    for r, i in enumerate(traced):
        col = _VERMILLION if names[i] in soz else "0.15"
        ax.plot(t, X[:, i] - np.median(X[:, i]) - r * gap, color=col, linewidth=0.6)
    ax.set_yticks(-gap * np.arange(len(traced)),
                  [f"{names[i]} (SOZ)" if names[i] in soz else names[i] for i in traced], fontsize="small")
    _soz_ticks(ax.yaxis, names, soz)
    bar = float(f"{spread:.1g}") if spread > 0 else 1.0
    x_bar = t[0] + 0.01 * (t[-1] - t[0])
    ax.plot([x_bar, x_bar], [0.5 * gap, 0.5 * gap + bar], color="black", linewidth=2.0, label=f"{bar:g} {unit}")
    _mark_seizure(ax, onset, offset)
    _mark_spans(ax, spans)
    ax.set_xlim(t[0], t[-1])
    ax.set_xlabel("time (s from the start of the recording)")
    ax.set_title(("Onset-zone channels" if heat and soz & set(names) else "Channels" if heat else "Raw signals")
                 + f" ({unit}; median removed; scale bar {bar:g} {unit})", fontsize="medium", pad=12)
    ax.spines[["top", "right", "left"]].set_visible(False)
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return fig


def plot_quality_flags(t_mid, quality, channels, flag_names, onset=None, offset=None, soz=()) -> Figure:
    """Channels × windows map of the quality flags (white: clean; colour: the first flag set).

    Parameters
    ----------
    t_mid : (W,) array
    quality : (W, n) integer array
        Bitmask, bit ``k`` = ``flag_names[k]``.
    channels : sequence of str
    flag_names : sequence of str
    onset, offset : float, optional
    soz : sequence of str
        Onset-zone channels, marked "(SOZ)".
    """
    from matplotlib.colors import ListedColormap

    t = as_array(t_mid, "t_mid", ndim=1)
    q = np.asarray(quality)
    if q.ndim != 2 or q.shape[0] != t.size or not np.issubdtype(q.dtype, np.integer):
        raise ValueError(f"quality must be an integer (W={t.size}, n) array, got {q.dtype} {q.shape}")
    n = q.shape[1]
    names = as_names(channels, n)
    soz = set(soz or ())
    labels = [f"{c} (SOZ)" if c in soz else c for c in names]
    K = len(flag_names)
    first = np.zeros(q.shape, int)
    for k in range(K - 1, -1, -1):
        first = np.where(q >> k & 1, k + 1, first)
    cmap = ListedColormap(["#ffffff"] + [OKABE_ITO[k % len(OKABE_ITO)] for k in range(K)])
    legend_height = 0.6 + 0.19 * (K + 2)  # every flag and the seizure marks fit beside the axes
    fig = _figure(9.0, max(1.3 + (0.09 if n > 40 else 0.2) * max(n, 2), legend_height))
    ax = fig.add_subplot()
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    ax.imshow(first.T, aspect="auto", interpolation="nearest", cmap=cmap, vmin=-0.5, vmax=K + 0.5,
              extent=(t[0] - dt / 2, t[-1] + dt / 2, n - 0.5, -0.5))
    _name_ticks(ax.yaxis, labels, max_labels=120, fontsize=6 if n > 40 else "small")
    _soz_ticks(ax.yaxis, names, soz)
    for k, name in enumerate(flag_names):
        count = int(np.count_nonzero(q >> k & 1))
        ax.plot([], [], linestyle="none", marker="s", color=OKABE_ITO[k % len(OKABE_ITO)],
                label=f"{name} ({count})")
    _mark_seizure(ax, onset, offset)
    ax.set_xlabel("time (s)")
    ax.set_title(f"Quality flags per channel and window ({int(np.count_nonzero(q))} of {q.size} flagged)")
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return fig


def plot_sensitivity(rows, channels) -> Figure:
    """Pre-ictal → ictal change of α per channel under each setting (one row per variant).

    ``rows`` are the rows of :func:`ecogsteer.pipeline.estimate.sensitivity_of_change`
    with a ``delta`` (skipped rows are left out).  A marker on the right of the
    zero line means α rises in the seizure; filled where the direction agrees
    with the baseline, hollow where it does not.
    """
    names = as_names(channels)
    done = [r for r in rows if "delta" in r]
    if not done:
        raise ValueError("no sensitivity row has a result")
    fig = _figure(8.0, 1.2 + 0.42 * len(done))
    ax = fig.add_subplot()
    cols = _colors(len(names))
    base = np.asarray(done[0]["delta"], float)
    for y, r in enumerate(done):
        d = as_array(r["delta"], f"delta of {r['variant']}", ndim=1, shape=(len(names),))
        same = np.sign(d) == np.sign(base)
        for i, c in enumerate(names):
            ax.plot(d[i], y + (i - (len(names) - 1) / 2) * min(0.6 / max(len(names), 1), 0.15), "o",
                    color=cols[i], markerfacecolor=cols[i] if same[i] else "none",
                    label=c if y == 0 else None, markersize=6)
    ax.axvline(0.0, color="0.3", linewidth=1.0)
    ax.set_yticks(range(len(done)), [r["variant"] for r in done], fontsize="small")
    ax.invert_yaxis()
    ax.set_xlabel("change of α, ictal − pre-ictal")
    ax.set_title("Does the direction of the change hold? (hollow: opposite to the baseline)", fontsize="medium")
    _style(ax)
    _legend(ax, len(names))
    return fig


def plot_model_heatmaps(A_pre, A_ictal, channels, alpha_pre, alpha_ictal,
                        labels=("pre-ictal", "ictal"), soz=()) -> Figure:
    """Pre-ictal vs ictal coupling matrices on one diverging scale, and α of both.

    ``A[i, j]`` is drawn at row ``i`` (target channel) and column ``j``
    (source channel); both heatmaps share one colour scale symmetric about 0.
    Up to :data:`HEATMAP_CHANNELS` channels the scale is ``±max|A|`` and α is
    a bar chart beside the matrices.  For more channels the matrices are drawn
    large, one beside the other, electrodes separated by thin lines and
    onset-zone channels labelled in red; the scale is the 99th percentile of
    the off-diagonal ``|A[i, j]|`` (the colour bar says so and shows that
    larger values, mostly the diagonal, are clipped), and α is drawn below as
    points per channel.
    """
    Ap = _square(A_pre, "A_pre")
    n = Ap.shape[0]
    Ai = _square(A_ictal, "A_ictal", n)
    ap = as_array(alpha_pre, "alpha_pre", ndim=1, shape=(n,))
    ai = as_array(alpha_ictal, "alpha_ictal", ndim=1, shape=(n,))
    names = as_names(channels, n)
    soz = set(soz or ())
    if n <= HEATMAP_CHANNELS:
        fig = _figure(13.0, 4.4)
        axes = fig.subplots(1, 3, width_ratios=[1, 1, 1.2])
        vmax = _symmetric_limit(Ap, Ai)
        for ax, M, label in zip(axes[:2], (Ap, Ai), labels):
            im = ax.imshow(M, cmap=_DIVERGING, vmin=-vmax, vmax=vmax, interpolation="nearest")
            _matrix_ticks(ax, names, names)
            ax.set_xlabel("source channel j")
            ax.set_ylabel("target channel i")
            ax.set_title(f"A ({label})")
        fig.colorbar(im, ax=list(axes[:2]), shrink=0.85, label="coupling A[i, j] (dimensionless)")
        ax = axes[2]
        pos = np.arange(n)
        ax.bar(pos - 0.2, ap, width=0.4, color=_BLUE, label=labels[0])
        ax.bar(pos + 0.2, ai, width=0.4, color=_VERMILLION, label=labels[1])
        _name_ticks(ax.xaxis, names, 90)
        ax.set_ylabel("fractional order α")
        ax.set_title("α per channel")
        _style(ax)
        ax.legend(fontsize="small", frameon=False)
        return fig
    off = ~np.eye(n, dtype=bool)
    vmax = float(np.percentile(np.abs(np.concatenate([Ap[off], Ai[off]])), 99)) or _symmetric_limit(Ap, Ai)
    clipped = int(np.count_nonzero(np.abs(Ap) > vmax) + np.count_nonzero(np.abs(Ai) > vmax))
    fig = _figure(15.0, 10.6)
    grid = fig.add_gridspec(2, 2, height_ratios=[7.2, 2.6])
    axes = [fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1])]
    fs = 6 if n > 40 else "small"
    for ax, M, label in zip(axes, (Ap, Ai), labels):
        im = ax.imshow(M, cmap=_DIVERGING, vmin=-vmax, vmax=vmax, interpolation="nearest")
        _name_ticks(ax.xaxis, names, 90, max_labels=120, fontsize=fs)
        _name_ticks(ax.yaxis, names, max_labels=120, fontsize=fs)
        _soz_ticks(ax.xaxis, names, soz)
        _soz_ticks(ax.yaxis, names, soz)
        for g in _channel_groups(names):
            ax.axhline(g - 0.5, color="0.35", linewidth=0.4)
            ax.axvline(g - 0.5, color="0.35", linewidth=0.4)
        ax.set_xlabel("source channel j")
        ax.set_ylabel("target channel i")
        ax.set_title(f"A ({label}), {n} × {n}")
    fig.colorbar(im, ax=axes, shrink=0.8, extend="both",
                 label=f"A[i, j]: ±{vmax:.3g} = 99th pct of off-diagonal |A| ({clipped} entries beyond)")
    ax = fig.add_subplot(grid[1, :])
    pos = np.arange(n)
    ax.plot(pos, ap, "o", color=_BLUE, markersize=3.5, label=labels[0])
    ax.plot(pos, ai, "s", color=_VERMILLION, markersize=3.5, label=labels[1])
    ax.vlines(pos, np.minimum(ap, ai), np.maximum(ap, ai), colors="0.6", linewidth=0.8)
    _name_ticks(ax.xaxis, names, 90, max_labels=120, fontsize=fs)
    _soz_ticks(ax.xaxis, names, soz)
    ax.set_xlim(-0.7, n - 0.3)
    ax.set_ylabel("fractional order α")
    ax.set_title("α per channel (onset-zone channels in red)")
    _style(ax)
    ax.legend(fontsize="small", frameon=False, ncols=2)
    return fig


def plot_cohort_changes(rows) -> Figure:
    """Paired pre-ictal vs ictal summaries across recordings (one line per recording).

    ``rows`` are dicts with ``name`` and, for ``key`` in ``("alpha", "rho")``,
    ``{key}_pre`` / ``{key}_ictal`` (the value) and ``{key}_pre_iqr`` /
    ``{key}_ictal_iqr`` (``(q25, q75)`` over the model's windows, drawn as
    error bars).  Left: the median α over channels; right: the spectral radius
    of A + diag α (the one-step matrix).
    """
    if not rows:
        raise ValueError("plot_cohort_changes needs at least one recording")
    fig = _figure(10.0, 4.2)
    axes = fig.subplots(1, 2)
    cols = _colors(len(rows))
    for ax, key, title in ((axes[0], "alpha", "median α over channels"),
                           (axes[1], "rho", "ρ(A + diag α), one-step spectral radius")):
        for r, col in zip(rows, cols):
            y = [float(r[f"{key}_pre"]), float(r[f"{key}_ictal"])]
            if not np.all(np.isfinite(y)):
                raise ValueError(f"recording {r['name']!r}: {key} is not finite")
            err = np.array([[y[0] - r[f"{key}_pre_iqr"][0], y[1] - r[f"{key}_ictal_iqr"][0]],
                            [r[f"{key}_pre_iqr"][1] - y[0], r[f"{key}_ictal_iqr"][1] - y[1]]])
            ax.errorbar([0, 1], y, yerr=np.clip(err, 0, None), color=col, marker="o", capsize=4,
                        linewidth=1.6, label=str(r["name"]))
        ax.set_xticks([0, 1], ["pre-ictal", "ictal"])
        ax.set_xlim(-0.3, 1.3)
        ax.set_title(title, fontsize="medium")
        _style(ax)
    axes[0].set_ylabel("α")
    axes[1].set_ylabel("ρ")
    axes[1].legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.suptitle("Pre-ictal vs ictal, paired by recording (bars: interquartile range over the model's windows)",
                 fontsize="medium")
    return fig


def plot_onset_zone_forest(stats) -> Figure:
    """Forest plot of the onset-zone AUC of a metric, one row per recording and the cohort mean.

    ``stats`` is a :class:`ecogsteer.core.onset_zone.CohortOnsetZoneStats`, or
    a sequence of them (one panel per metric).  Each row is a recording's AUC
    (the chance that an onset-zone electrode ranks before another electrode of
    the same recording) with Newcombe's 95 % interval; the square's area grows
    with the recording's electrodes, and the label gives ``onset + other``.
    The diamond is the mean over recordings with its t interval (a dot when
    one recording gives no interval); the title gives the permutation p-value
    (labels permuted within each recording).  Dashed: AUC = 0.5, no difference.
    Exploratory: see the statistics' ``note``.

    Examples
    --------
    >>> import numpy as np, pandas as pd
    >>> from ecogsteer.core.onset_zone import cohort_onset_zone_statistics
    >>> rng = np.random.default_rng(0)
    >>> t = pd.DataFrame({"recording": np.repeat(["a", "b"], 10), "onset_zone": np.tile(np.arange(10) < 2, 2),
    ...                   "average": rng.normal(size=20)})
    >>> fig = plot_onset_zone_forest(cohort_onset_zone_statistics(t, "average", n_permutations=100))
    >>> [x.get_text() for x in fig.axes[0].get_yticklabels()]
    ['a (2+8)', 'b (2+8)', 'mean over recordings']
    """
    items = [stats] if hasattr(stats, "recordings") else list(stats)
    if not items:
        raise ValueError("plot_onset_zone_forest needs at least one metric")
    N = max(len(st.recordings) for st in items)
    fig = _figure(5.2 * len(items) + 0.8, 1.6 + 0.36 * (N + 2))
    axes = np.atleast_1d(fig.subplots(1, len(items)))
    for ax, st in zip(axes, items):
        rec = st.recordings
        y = np.arange(len(rec))[::-1] + 2.0
        auc = as_array(rec["auc"].to_numpy(float), f"{st.metric}: auc", ndim=1)
        lo = as_array(rec["auc_low"].to_numpy(float), f"{st.metric}: auc_low", ndim=1, shape=auc.shape)
        hi = as_array(rec["auc_high"].to_numpy(float), f"{st.metric}: auc_high", ndim=1, shape=auc.shape)
        total = (rec["n_onset"] + rec["n_other"]).to_numpy(float)
        ax.hlines(y, lo, hi, color="0.35", linewidth=1.4)
        ax.scatter(auc, y, s=14.0 + 70.0 * np.sqrt(total / total.max()), marker="s", color=_BLUE, zorder=3)
        m, ml, mh = st.mean_auc, st.mean_auc_low, st.mean_auc_high
        if np.isfinite(ml) and np.isfinite(mh):
            ax.fill([ml, m, mh, m], [0.6, 0.9, 0.6, 0.3], color=OKABE_ITO[5], zorder=3)
        else:
            ax.scatter([m], [0.6], marker="D", s=50, color=OKABE_ITO[5], zorder=3)
        ax.axvline(0.5, color="0.3", linestyle="--", linewidth=1.0)
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(-0.1, N + 2.5)
        ax.set_yticks(list(y) + [0.6], [f"{r} ({a}+{b})" for r, a, b in zip(rec["recording"], rec["n_onset"],
                                                                            rec["n_other"])]
                      + ["mean over recordings"])
        ax.set_xlabel(f"AUC: onset zone ranks {st.direction}")
        ival = f" [{ml:.2f}, {mh:.2f}]" if np.isfinite(ml) and np.isfinite(mh) else ""
        ax.set_title(f"{st.metric}\nmean AUC {m:.2f}{ival}, p = {st.p_value:.2g}", fontsize="medium")
        _style(ax)
    fig.suptitle("Onset zone vs other electrodes, per recording (exploratory; p: labels permuted within each "
                 "recording)", fontsize="medium")
    return fig


def plot_horizon_sweep(sweep, tolerance: float, predictability_seconds=None) -> Figure:
    """Verified final error of a steering problem against its horizon, open loop and with feedback.

    ``sweep`` holds the rows of :func:`ecogsteer.core.design.horizon_sweep`
    (a DataFrame or a list of dicts): per horizon (s) the relative final error
    of the open-loop input and of the feedback law, each verified in
    double-double.  The tolerance is dashed, the model's predictability
    horizon dotted (when given).  Horizons that were skipped or whose design
    failed are marked along the bottom with their status, never left out.

    Examples
    --------
    >>> rows = [{"horizon_seconds": 0.1, "status": "ok", "final_error_relative": 1e-15,
    ...          "feedback_final_error_relative": None}, {"horizon_seconds": 1.0, "status": "skipped",
    ...          "final_error_relative": None, "feedback_final_error_relative": None}]
    >>> fig = plot_horizon_sweep(rows, 1e-8, predictability_seconds=0.05)
    >>> fig.axes[0].get_yscale()
    'log'
    """
    rows = sweep.to_dict("records") if hasattr(sweep, "to_dict") else [dict(r) for r in sweep]
    if not rows:
        raise ValueError("plot_horizon_sweep needs at least one horizon")

    def col(key):
        return np.array([np.nan if r.get(key) is None else float(r[key]) for r in rows])

    s = col("horizon_seconds")
    if not np.all(np.isfinite(s) & (s > 0)):
        raise ValueError("plot_horizon_sweep: horizon_seconds must be positive numbers")
    ol, fb = col("final_error_relative"), col("feedback_final_error_relative")
    fig = _figure(7.5, 4.2)
    ax = fig.subplots()
    floor = np.finfo(float).tiny
    for y, label, color, marker in ((ol, "open-loop u", _BLUE, "o"), (fb, "with the feedback law", OKABE_ITO[5], "s")):
        ok = np.isfinite(y)
        if ok.any():
            ax.plot(s[ok], np.maximum(y[ok], floor), marker=marker, color=color, linewidth=1.5, label=label)
    ax.axhline(float(tolerance), color="0.3", linestyle="--", linewidth=1.0, label=f"tolerance {tolerance:g}")
    if predictability_seconds is not None:
        ax.axvline(float(predictability_seconds), color=OKABE_ITO[3], linestyle=":", linewidth=1.6,
                   label=f"predictability horizon {float(predictability_seconds):.3g} s")
    ax.set_xscale("log")
    ax.set_yscale("log")
    missing = [(x, r["status"]) for x, r, y in zip(s, rows, ol) if not np.isfinite(y)]
    if missing:
        lo = ax.get_ylim()[0]
        for x, st in missing:
            ax.plot([x], [lo], marker="x", color="0.35", linestyle="none", clip_on=False)
            ax.annotate(str(st), (x, lo), textcoords="offset points", xytext=(0, 6), ha="center",
                        fontsize="small", color="0.35")
    ax.set_xlabel("horizon (s)")
    ax.set_ylabel("verified ‖x[T] − x_d‖ / max(‖x_d‖, ‖x_0‖)")
    ax.set_title("Final error against the horizon (each point a full design, verified in double-double)",
                 fontsize="medium")
    ax.legend(fontsize="small", frameon=False)
    _style(ax)
    return fig


def plot_stability(t_mid, reed_radius, long_memory_unstable, onset=None, offset=None, *, ambiguous=None) -> Figure:
    """Both stability indicators over time, each labelled for what it is.

    Top: spectral radius of ``A + diag(α)`` — the Reed-style one-step
    approximation (ρ < 1 *looks* stable).  Bottom: the number of zeros of
    ``det(diag(z(1 − z⁻¹)^α) − A)`` with ``|z| ≥ 1`` — the exact test of the
    long-memory model (0 = asymptotically stable).  Windows where α is
    two-valued (``ambiguous``, (W,) bool) are gaps in both lines, their
    verdicts hollow markers: they rest on one of two branches.
    """
    t = as_array(t_mid, "t_mid", ndim=1)
    rho = as_array(reed_radius, "reed_radius", ndim=1, shape=(t.size,))
    nun = as_array(long_memory_unstable, "long_memory_unstable", ndim=1, shape=(t.size,))
    amb = _flag_mask(ambiguous, t.shape, "ambiguous")
    fig = _figure(9.0, 4.6)
    ax0, ax1 = fig.subplots(2, 1, sharex=True)
    ax0.plot(t, np.where(amb, np.nan, rho), color=_BLUE, linewidth=1.4, label="ρ(A + diag α)")
    ax0.axhline(1.0, color="0.3", linestyle="--", linewidth=1.0, label="ρ = 1")
    ax0.set_ylabel("spectral radius")
    ax0.set_title("Reed-style one-step test (approximation): ρ(A + diag α)", fontsize="medium")
    ax1.step(t, np.where(amb, np.nan, nun), where="mid", color=OKABE_ITO[3], linewidth=1.6, label="unstable zeros")
    if amb.any():
        for ax, v, col in ((ax0, rho, _BLUE), (ax1, nun, OKABE_ITO[3])):
            ax.plot(t[amb], v[amb], linestyle="none", marker="o", markerfacecolor="none", markeredgecolor=col,
                    label="two-valued α (one branch)")
    ax1.set_ylabel("zeros with |z| ≥ 1")
    ax1.set_ylim(-0.3, max(float(nun.max()), 1.0) + 0.3)
    ax1.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax1.set_title("Exact long-memory test (argument principle): number of unstable zeros",
                  fontsize="medium")
    ax1.set_xlabel("time (s)")
    for ax in (ax0, ax1):
        _mark_seizure(ax, onset, offset)
        _style(ax)
        _legend(ax, 5)
    return fig


# --------------------------------------------------------------------------- steering
def plot_steering(x, x_target, u, u_tilde, xd, title: str = "", channels=None, input_names=None,
                  max_panels: int = 12) -> Figure:
    """State trajectories and inputs of a steering run (paper Fig. "param_state_steering").

    One panel per state ``x_i``: the trajectory achieved by the original
    network (solid), the target network's trajectory (dotted, if given) and
    the desired value ``x_d,i`` (dashed).  One panel per input: the applied
    ``u_i`` (solid) and the target-network input ``ũ_i`` (dashed).  With more
    than ``max_panels`` states or inputs, all states share one panel and all
    inputs another (colour = channel, same line styles).

    Parameters
    ----------
    x : (T+1, n) array
    x_target : (T+1, n) array or None
    u, u_tilde : (T, p) arrays
    xd : (n,) array
    title : str
    channels, input_names : sequence of str, optional
        Panel names (default ``x1 … xn``, ``u1 … up``).
    max_panels : int
        Above this many states or inputs the panels are overlaid.
    """
    xa = as_array(x, "x", ndim=2)
    T, n = xa.shape[0] - 1, xa.shape[1]
    if T < 1:
        raise ValueError(f"x must have at least 2 rows (T+1), got shape {xa.shape}")
    xt = None if x_target is None else as_array(x_target, "x_target", ndim=2, shape=(T + 1, n))
    uu = as_array(u, "u", ndim=2, shape=(T, None))
    p = uu.shape[1]
    ut = as_array(u_tilde, "u_tilde", ndim=2, shape=(T, p))
    d = as_array(xd, "xd", ndim=1, shape=(n,))
    xnames = as_names(channels if channels is not None else [f"x{i + 1}" for i in range(n)], n)
    unames = as_names(input_names if input_names is not None else [f"u{i + 1}" for i in range(p)], p,
                      "input_names")
    overlay = max(n, p) > max_panels
    if overlay:
        xgroups, ugroups, ncols = [list(range(n))], [list(range(p))], 1
        xcol, ucol = _colors(n), _colors(p)
    else:
        xgroups, ugroups = [[i] for i in range(n)], [[j] for j in range(p)]
        ncols = max(n, p) if max(n, p) <= 6 else 4
        xcol, ucol = [_BLUE] * n, [_VERMILLION] * p
    rows_x, rows_u = -(-len(xgroups) // ncols), -(-len(ugroups) // ncols)
    fig = _figure(10.0 if overlay else 3.0 * ncols + 0.5, 2.3 * (rows_x + rows_u) + 0.6 + 1.5 * overlay)
    grid = fig.add_gridspec(rows_x + rows_u, ncols)
    k = np.arange(T + 1)
    axes = []
    for g, idx in enumerate(xgroups):
        ax = fig.add_subplot(grid[g // ncols, g % ncols], sharex=axes[0] if axes else None)
        axes.append(ax)
        for m, i in enumerate(idx):
            first = m == 0
            ax.plot(k, xa[:, i], color=xcol[i], linewidth=1.5, label="achieved" if first else "_")
            if xt is not None:
                ax.plot(k, xt[:, i], color=_ORANGE if not overlay else xcol[i], linestyle=":", linewidth=1.6,
                        label="target network" if first else "_")
            ax.axhline(d[i], color="0.25" if not overlay else xcol[i], linestyle="--", linewidth=1.0,
                       label="x_d" if first else "_")
        ax.set_title(f"all {n} states (colour = channel)" if overlay else xnames[idx[0]], fontsize="medium")
    axes[0].set_ylabel("state")
    axes[0].legend(fontsize="x-small", frameon=False)
    first_input = len(axes)
    for g, idx in enumerate(ugroups):
        ax = fig.add_subplot(grid[rows_x + g // ncols, g % ncols], sharex=axes[0])
        axes.append(ax)
        for m, j in enumerate(idx):
            first = m == 0
            ax.plot(k[:-1], uu[:, j], color=ucol[j], linewidth=1.3, label="u (applied)" if first else "_")
            ax.plot(k[:-1], ut[:, j], color=_GREEN if not overlay else ucol[j], linestyle="--", linewidth=1.1,
                    label="ũ (target)" if first else "_")
        ax.set_title(f"all {p} inputs (colour = input)" if overlay else unames[idx[0]], fontsize="medium")
    axes[first_input].set_ylabel("input")
    axes[first_input].legend(fontsize="x-small", frameon=False)
    for ax in axes:
        ax.set_xlabel("step k")
        _style(ax)
    if title:
        fig.suptitle(title)
    return fig


def plot_amplification(amplification, tolerance: float = 1e-8, *, sfreq=None, verified_error=None,
                       title: str = "") -> Figure:
    """How much the original network amplifies over the horizon, and what that allows (docs/steering.md).

    The amplification ``a(k)`` (log scale) and the open-loop floor
    ``ε · max_{s≤k} a(s)`` (``ε = 2⁻⁵³``: the float64 rounding of the input,
    amplified) against the relative tolerance; where the floor crosses the
    tolerance no open-loop input can be accurate.  The verified relative
    final error, if given, is marked at ``k = T``.

    Parameters
    ----------
    amplification : (T+1,) array
        ``a(k)`` of the original network (``steering.npz`` ``amplification_original``).
    tolerance : float
    sfreq : float, optional
        Adds the time in seconds to the x label.
    verified_error : float, optional
    title : str
    """
    a = as_array(amplification, "amplification", ndim=1)
    if a.size < 2:
        raise ValueError(f"amplification must have at least 2 entries (T+1), got {a.size}")
    k = np.arange(a.size)
    floor = 2.0 ** -53 * np.maximum.accumulate(a)
    fig = _figure(7.0, 3.2)
    ax = fig.add_subplot(1, 1, 1)
    ax.semilogy(k, np.maximum(a, 1e-300), color=_BLUE, linewidth=1.6, label="amplification a(k)")
    ax.semilogy(k, np.maximum(floor, 1e-300), color=_VERMILLION, linewidth=1.3,
                label="open-loop floor ε·max a (relative error)")
    ax.axhline(tolerance, color="0.25", linestyle="--", linewidth=1.0, label=f"tolerance {tolerance:g}")
    bad = np.flatnonzero(floor > tolerance)
    if bad.size:
        ax.axvspan(bad[0], k[-1], color=_VERMILLION, alpha=0.08, label="no accurate open-loop input")
    if verified_error is not None and np.isfinite(verified_error) and verified_error > 0:
        ax.plot([k[-1]], [verified_error], marker="o", color=_GREEN, linestyle="none",
                label=f"verified error {verified_error:.2g}")
    ax.set_xlabel("step k" + (f" (1 step = {1e3 / sfreq:.3g} ms)" if sfreq else ""))
    ax.legend(fontsize="x-small", frameon=False)
    _style(ax)
    if title:
        ax.set_title(title, fontsize="medium")
    return fig


def plot_step_scenarios(responses, switch_time=None, *, switch_label=None, state: int = 0,
                        scale: str = "auto", explode: float = 1e3) -> Figure:
    """Stacked responses of one state (paper Fig. "test1").

    Parameters
    ----------
    responses : dict of str -> (T+1,) or (T+1, n) array
        Scenario label → response; for 2-D arrays column ``state`` is drawn.
    switch_time : float, optional
        Step at which the input switches; a red dotted line in the panel
        ``switch_label`` (default: the last one, scenario 4 of the paper).
    state : int
        The state drawn from 2-D responses (0 = the first state, as in the paper).
    scale : {"auto", "linear", "symlog", "log"}
        y-axis scale.  ``"auto"`` uses symlog for a panel whose ``max|x|``
        exceeds ``explode`` (an exploding response) and linear otherwise;
        ``"log"`` draws ``|x|`` on a log axis.
    explode : float
        Threshold of ``"auto"``.
    """
    if not isinstance(responses, dict) or not responses:
        raise ValueError("responses must be a non-empty dict of label -> array")
    if scale not in ("auto", "linear", "symlog", "log"):
        raise ValueError(f"scale must be auto, linear, symlog or log, got {scale!r}")
    if switch_label is not None and switch_label not in responses:
        raise ValueError(f"switch_label {switch_label!r} is not one of the responses {list(responses)}")
    series = {}
    for label, r in responses.items():
        a = as_array(r, f"responses[{label!r}]", ndim=(1, 2))
        if a.ndim == 2:
            if not 0 <= state < a.shape[1]:
                raise ValueError(f"state {state} out of range for responses[{label!r}] of shape {a.shape}")
            a = a[:, state]
        series[label] = a
    switch_label = list(responses)[-1] if switch_label is None else switch_label
    fig = _figure(8.0, 1.9 * len(series) + 0.6)
    axes = np.atleast_1d(fig.subplots(len(series), 1, sharex=True, squeeze=False)[:, 0])
    for ax, (label, a) in zip(axes, series.items()):
        k = np.arange(a.size)
        if scale == "log":
            ax.plot(k, np.abs(a), color=_BLUE, linewidth=1.4)
            ax.set_yscale("log")
            ax.set_ylabel(f"|x{state + 1}|")
        else:
            ax.plot(k, a, color=_BLUE, linewidth=1.4)
            if scale == "symlog" or (scale == "auto" and np.max(np.abs(a)) > explode):
                _symlog(ax, a)
            ax.set_ylabel(f"x{state + 1}")
        if switch_time is not None and label == switch_label:
            ax.axvline(float(switch_time), color="red", linestyle=":", linewidth=1.6,
                       label=f"input switch (k = {float(switch_time):g})")
            ax.legend(fontsize="x-small", frameon=False, loc="upper right")
        ax.set_title(label, fontsize="medium")
        _style(ax)
    axes[-1].set_xlabel("step k")
    return fig


def _symlog(ax, a: np.ndarray) -> None:
    """Symlog y axis (linear within ±1) with at most ~5 decade ticks per sign."""
    ax.set_yscale("symlog", linthresh=1.0)
    top = int(np.ceil(np.log10(max(float(np.max(np.abs(a))), 10.0))))
    step = max(1, int(np.ceil(top / 5)))
    decades = 10.0 ** np.arange(0, top + 1, step)
    ticks = np.concatenate([-decades[::-1], [0.0], decades])
    lo, hi = float(np.min(a)), float(np.max(a))
    keep = (ticks >= min(lo, 0.0) - 1.0) & (ticks <= max(hi, 0.0) + 1.0)
    ax.yaxis.set_major_locator(FixedLocator(ticks[keep]))
    ax.yaxis.set_minor_locator(NullLocator())


# --------------------------------------------------------------------------- networks
def _draw_network(fig, ax, A, names, positions=None, threshold: float = 0.0) -> None:
    import networkx as nx

    n = A.shape[0]
    if positions is None:
        pos = nx.circular_layout(range(n))
    elif isinstance(positions, dict):
        missing = [c for c in names if c not in positions]
        if missing:
            raise ValueError(f"graph positions are missing nodes {missing}")
        pos = {i: as_array(positions[c], f"positions[{c!r}]", ndim=1, shape=(2,)) for i, c in enumerate(names)}
    else:
        P = as_array(positions, "positions", ndim=2, shape=(n, 2))
        pos = {i: P[i] for i in range(n)}
    tgt, src = np.nonzero((np.abs(A) > threshold) & ~np.eye(n, dtype=bool))
    G = nx.DiGraph()
    G.add_nodes_from(range(n))
    edges = [(int(j), int(i)) for i, j in zip(tgt, src)]  # j -> i: x_i depends on A[i, j] x_j
    weights = A[tgt, src]
    G.add_edges_from(edges)
    vmax = _symmetric_limit(A)
    norm = TwoSlopeNorm(vcenter=0.0, vmin=-vmax, vmax=vmax)
    cmap = colormaps[_DIVERGING]
    nx.draw_networkx_nodes(G, pos, ax=ax, node_color=[cmap(norm(v)) for v in np.diag(A)],
                           edgecolors="0.2", node_size=420)
    nx.draw_networkx_labels(G, pos, labels=dict(enumerate(names)), ax=ax, font_size=8)
    if edges:
        nx.draw_networkx_edges(G, pos, ax=ax, edgelist=edges, edge_color=[cmap(norm(w)) for w in weights],
                               width=1.0 + 2.0 * np.abs(weights) / vmax, arrows=True, arrowsize=12,
                               connectionstyle="arc3,rad=0.12", node_size=420)
    ax.set_axis_off()
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.8,
                 label="coupling A[i, j] (edges j → i); nodes: A[i, i]")


def plot_network_graph(A, names, *, positions=None, threshold: float = 0.0, title: str = "") -> Figure:
    """Directed coupling graph of ``A`` (paper Fig. "network_topology").

    An edge ``j → i`` is drawn for each off-diagonal ``|A[i, j]| > threshold``,
    coloured (diverging, symmetric about 0) and widened by its weight; node
    colours show the self-coupling ``A[i, i]``.  ``positions`` is an
    ``(n, 2)`` array or a ``{name: (x, y)}`` dict; default a circle.
    """
    M = _square(A, "A")
    labels = as_names(names, M.shape[0], "names")
    if not np.isfinite(threshold) or threshold < 0:
        raise ValueError(f"threshold must be a non-negative number, got {threshold}")
    fig = _figure(6.4, 5.4)
    ax = fig.add_subplot()
    _draw_network(fig, ax, M, labels, positions, threshold)
    ax.set_title(title or "Coupling network")
    return fig


def plot_topology(A, B, alpha0, alpha_d, A_d, graph_positions=None, names=None) -> Figure:
    """Parameter steering of a network (paper Fig. "watts_strogatz_analysis").

    Left: the input matrix ``B``.  Centre: ``α0 → α_d`` per node.  Right:
    ``|A0 − A_d|``.  With ``graph_positions`` (see :func:`plot_network_graph`)
    a fourth panel draws the coupling graph of ``A0`` at those positions.
    """
    A0 = _square(A, "A")
    n = A0.shape[0]
    Ad = _square(A_d, "A_d", n)
    BB = as_array(B, "B", ndim=2, shape=(n, None))
    a0 = as_array(alpha0, "alpha0", ndim=1, shape=(n,))
    ad = as_array(alpha_d, "alpha_d", ndim=1, shape=(n,))
    labels = as_names(names if names is not None else [str(i + 1) for i in range(n)], n, "names")
    panels = 3 + (graph_positions is not None)
    fig = _figure(4.4 * panels, 4.2)
    axes = fig.subplots(1, panels)
    ax = axes[0]
    im = ax.imshow(BB, cmap=_SEQUENTIAL, interpolation="nearest", aspect="auto")
    _matrix_ticks(ax, labels, [f"u{j + 1}" for j in range(BB.shape[1])])
    ax.set_xlabel("input j")
    ax.set_ylabel("node i")
    ax.set_title("input matrix B")
    fig.colorbar(im, ax=ax, shrink=0.85, label="B[i, j]")
    ax = axes[1]
    nodes = np.arange(n)
    for i in nodes:
        if a0[i] != ad[i]:
            ax.annotate("", xy=(i, ad[i]), xytext=(i, a0[i]),
                        arrowprops=dict(arrowstyle="->", color="0.45", linewidth=1.0))
    ax.plot(nodes, a0, "o", color=_BLUE, label="α0 (initial)")
    ax.plot(nodes, ad, "s", color=_VERMILLION, label="α_d (target)")
    _name_ticks(ax.xaxis, labels, 90)
    ax.set_xlabel("node")
    ax.set_ylabel("fractional order α")
    ax.set_title("fractional orders α0 → α_d")
    _style(ax)
    ax.legend(fontsize="small", frameon=False)
    ax = axes[2]
    im = ax.imshow(np.abs(A0 - Ad), cmap=_SEQUENTIAL, interpolation="nearest",
                   norm=Normalize(vmin=0.0))
    _matrix_ticks(ax, labels, labels)
    ax.set_xlabel("source node j")
    ax.set_ylabel("target node i")
    ax.set_title("|A0 − A_d|")
    fig.colorbar(im, ax=ax, shrink=0.85, label="|A0[i, j] − A_d[i, j]|")
    if graph_positions is not None:
        _draw_network(fig, axes[3], A0, labels, graph_positions)
        axes[3].set_title("coupling graph of A0")
    return fig


# --------------------------------------------------------------------------- output
def plot_control_electrodes(metrics, channels, *, soz=(), chosen=(), title: str = "") -> Figure:
    """Per-electrode network-control metrics as bars, onset-zone electrodes marked.

    One panel per metric (``metrics`` maps a label, with its unit or scale, to an (n,) array), bars
    in channel order; onset-zone electrodes are vermillion with "(SOZ)" in red bold labels, the others
    blue; the electrodes of the chosen actuator set carry their greedy rank above the bar.  Average
    controllability spans many decades, so a panel whose positive values span more than two decades
    has a logarithmic axis.
    """
    names = as_names(channels)
    n = len(names)
    soz = set(soz or ())
    panels = [(k, as_array(v, k, ndim=1, shape=(n,))) for k, v in metrics.items() if v is not None]
    if not panels:
        raise ValueError("no metric to plot")
    labels = [f"{c} (SOZ)" if c in soz else c for c in names]
    width = min(16.0, max(7.0, 0.16 * n + 2.5))
    fig = _figure(width, 0.4 + 2.3 * len(panels) + (0.9 if n > 24 else 0.5))
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    colors = [_VERMILLION if c in soz else _BLUE for c in names]
    rank = {int(i): j + 1 for j, i in enumerate(chosen or ())}
    for ax, (label, v) in zip(axes, panels):
        shown = np.where(np.isfinite(v), v, 0.0)
        ax.bar(np.arange(n), shown, color=colors, width=0.8)
        pos = v[np.isfinite(v) & (v > 0)]
        if pos.size and np.all(v[np.isfinite(v)] > 0) and pos.max() / pos.min() > 100:
            ax.set_yscale("log")
        for i, r in rank.items():
            if np.isfinite(v[i]):
                ax.annotate(f"#{r}", (i, shown[i]), ha="center", va="bottom", fontsize=7, color="0.2")
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            ax.scatter(bad, np.zeros(bad.size), marker="x", color="0.45", s=14, linewidths=0.8,
                       label=f"not available ({bad.size})")
            ax.legend(fontsize="small", frameon=False, loc="upper right")
        ax.set_ylabel(label, fontsize="small")
        _style(ax)
    _name_ticks(axes[-1].xaxis, labels, rotation=90, max_labels=120, fontsize=6.5 if n > 40 else "small")
    _soz_ticks(axes[-1].xaxis, names, soz)
    axes[0].set_title(title or f"Per-electrode network control ({n} electrodes; vermillion: onset zone"
                      + ("; #k: greedy actuator rank" if rank else "") + ")", fontsize="medium")
    return fig


def plot_energy_vs_k(k, values, *, label: str, energies=None, best=None, chosen_names=(), title: str = "") -> Figure:
    """The greedy actuator selection against the number of electrodes ``k``.

    Left: the selection objective of the greedy set of each size (and the exhaustive optimum where it is
    known); right, when given: the verified steering energy of that set into the target (log axis;
    unverified sizes left out).  The x labels name the electrode added at each step.
    """
    k = as_array(k, "k", ndim=1)
    values = as_array(values, "values", ndim=1, shape=(k.size,))
    two = energies is not None
    fig = _figure(10.0 if two else 6.0, 3.4)
    axes = fig.subplots(1, 2 if two else 1, squeeze=False)[0]
    ax = axes[0]
    ax.plot(k, values, "o-", color=_BLUE, label="greedy")
    if best is not None:
        ax.plot(k, as_array(best, "best", ndim=1, shape=(k.size,)), "s--", color=_ORANGE, mfc="none",
                label="exhaustive optimum")
        ax.legend(fontsize="small", frameon=False)
    ax.set_ylabel(label)
    ticks = [f"{int(j)}\n+{c}" for j, c in zip(k, chosen_names)] if len(chosen_names) == k.size else None
    for a in axes:
        a.set_xlabel("number of actuated electrodes k")
        if ticks:
            a.set_xticks(k, ticks, fontsize="small")
        _style(a)
    if two:
        e = as_array(energies, "energies", ndim=1, shape=(k.size,), allow_nan=True)  # NaN: not verified
        ok = np.isfinite(e) & (e > 0)
        axes[1].plot(k[ok], e[ok], "o-", color=_VERMILLION)
        if ok.any():
            axes[1].set_yscale("log")
        axes[1].set_ylabel("verified energy Σ‖u‖² into the target")
        if (~ok).any():
            axes[1].set_title(f"{int((~ok).sum())} size(s) not verified (left out)", fontsize="small")
    fig.suptitle(title or "Greedy actuator selection", fontsize="medium")
    return fig


def plot_predictability(curves, *, steering_horizons=()) -> Figure:
    """Multi-step skill of the models: free-run forecast error relative to persistence and to the uncoupled model.

    ``curves`` maps a model label to the dict of
    :func:`ecogsteer.pipeline.estimate.predictability` (``seconds``,
    ``rel_err_persistence``, ``rel_err_uncoupled``, ``horizon_seconds``,
    ``beyond``).  Log ratio axis, 1 marked (below: the model predicts
    better); a vertical line at each model's predictability horizon and grey
    dotted ones at the ``steering_horizons`` (s).
    """
    fig = _figure(10.0, 3.6)
    axes = fig.subplots(1, 2, squeeze=False)[0]
    colours = (_BLUE, _ORANGE, _GREEN, _VERMILLION)
    for ax, key, what in ((axes[0], "rel_err_persistence", "persistence"),
                          (axes[1], "rel_err_uncoupled", "the uncoupled model")):
        for (label, c), col in zip(curves.items(), colours):
            t = as_array(c["seconds"], "seconds", ndim=1)
            r = as_array(c[key], key, ndim=1, shape=(t.size,), allow_nan=True)
            ok = np.isfinite(r) & (r > 0)
            ax.plot(t[ok], r[ok], color=col, label=label)
            h = c.get("horizon_seconds")
            if h is not None and not c.get("beyond"):
                ax.axvline(h, color=col, ls="--", lw=1)
        for T in steering_horizons:
            ax.axvline(float(T), color="0.5", ls=":", lw=1)
        ax.axhline(1.0, color="black", lw=0.8)
        ax.set_yscale("log")
        ax.set_xlabel("lead (s)")
        ax.set_ylabel(f"error / error of {what}")
        ax.set_title(f"against {what}", fontsize="small")
        _style(ax)
    axes[0].legend(fontsize="small", frameon=False)
    fig.suptitle("Free-run forecasts from the ends of the models' windows (below 1: the model predicts better)",
                 fontsize="medium")
    return fig


def plot_control_energy_curve(t_mid, to_target, from_target, *, onset=None, offset=None, unit: str = "µV²") -> Figure:
    """Each window's verified minimum energy into the ictal model and back, through the recording (log axis)."""
    t = as_array(t_mid, "t_mid", ndim=1)
    fig = _figure(10.0, 3.2)
    ax = fig.add_subplot()
    for v, lab, col in ((to_target, "into the ictal model and state", _VERMILLION),
                        (from_target, "from the ictal model back to the window's", _BLUE)):
        if v is None:
            continue
        v = as_array(v, lab, ndim=1, shape=(t.size,))
        ok = np.isfinite(v) & (v > 0)
        ax.plot(t[ok], v[ok], ".-", color=col, label=f"{lab} ({int(ok.sum())} of {t.size} windows verified)")
    ax.set_yscale("log")
    _mark_seizure(ax, onset, offset)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"energy Σ‖u‖² ({unit})")
    ax.legend(fontsize="small", frameon=False)
    _style(ax)
    return fig


def figure_to_png_bytes(fig: Figure, dpi: int = 110) -> bytes:
    """Render ``fig`` to PNG bytes (Agg) and close it."""
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi, facecolor="white")
    finally:
        _close(fig)
    return buf.getvalue()


def save_figure(fig: Figure, path, dpi: int = 110) -> Path:
    """Write ``fig`` atomically (format from the suffix: png, pdf, svg) and close it."""
    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in ("png", "pdf", "svg"):
        raise ValueError(f"unsupported figure format {path.suffix!r} for {path}; use .png, .pdf or .svg")
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format=fmt, dpi=dpi, facecolor="white")
    finally:
        _close(fig)
    return atomic_write_bytes(path, buf.getvalue())
