"""Self-contained clinical-style HTML report (and PDF) of an ecogsteer run.

:func:`build_report` turns plain dicts — the recording summary, the
``estimates.npz`` arrays, the pre-ictal/ictal models, and the
``steering.npz`` / ``summary.json`` contents of each steering problem — into
one HTML5 file: CSS inline, figures embedded as base64 PNG, no external
resource of any kind.  The page is rendered by a Jinja2 template with
autoescaping on, so channel names such as ``$G11`` or ``<x>`` are shown
literally.

Privacy: the report shows only what is passed in, and of the recording
summary only the whitelisted fields in :data:`RECORDING_FIELDS` (file *name*,
never its folder).  Header fields such as ``subject_info`` or ``meas_date``
are ignored even when present.

A PDF is printed with the system Chromium (:func:`html_to_pdf`).
"""

from __future__ import annotations

import base64
import datetime as _dt
import os
import shutil
import subprocess
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from jinja2 import Environment, PackageLoader

from .. import __version__
from ..atomic import atomic_write_bytes, atomic_write_text
from ..core.model import stability_long_memory, stability_reed
from . import as_array, as_names, group_warnings
from ..estimation.coupling import SKILL_PREDICTORS, skill_losses
from .figures import (HEATMAP_CHANNELS, PNG_SIGNATURE, figure_to_png_bytes, plot_alpha_timecourse,
                          plot_amplification, plot_channel_heatmap, plot_cohort_changes, plot_model_heatmaps,
                          plot_quality_flags, plot_raw_traces, plot_sensitivity, plot_stability, plot_steering,
                          plot_control_electrodes, plot_control_energy_curve, plot_energy_vs_k, plot_predictability,
                          plot_onset_zone_forest, plot_horizon_sweep)

__all__ = ["RECORDING_FIELDS", "STATUS_TEXT", "build_report", "html_to_pdf", "find_chromium"]

#: The only fields of ``recording`` that are rendered.
RECORDING_FIELDS = ("file", "format", "sfreq", "n_samples", "duration", "channels", "bad_channels",
                    "preprocessing", "onset", "offset", "onset_source", "soz_channels", "soz_source",
                    "kept_channels", "warnings")

#: The columns of the failures table (``run.json`` ``failures``; docs/report.md).
FAILURE_COLUMNS = (("recording", "recording"), ("file", "file"), ("stage", "failed in stage"),
                   ("reason", "reason"), ("error", "exception type"))

#: The report's unit convention (docs/report.md).
UNITS_TEXT = ("signals and model states x in µV (recorded volts × 10⁶); α, A and B are dimensionless; inputs u "
              "in µV per step (B is dimensionless); energies Σ‖u[k]‖² in µV²; times in seconds from the first "
              "sample of the recording; one model step is one sample, 1/f_s seconds")

#: Plain-words headline of each steering ``status`` (contracts.md).
STATUS_TEXT = {
    "ok": "Target reached: both the network parameters and the state were steered "
          "(verified by an independent double-double simulation).",
    "parameters_unreachable": "The target state is reached (verified), but the target network parameters "
                              "(α_d, A_d) cannot be realised exactly with this input matrix B.",
    "inaccurate": "Not reached to the stated tolerance: the independent double-double simulation of the "
                  "original network under this input misses the target state.",
    "unverified": "Not verified: the original network amplifies so much over the horizon that even a "
                  "32-digit simulation cannot vouch for the tolerance.",
    "state_unreachable": "The target state cannot be reached within the horizon.",
    "qp_infeasible": "The input and state bounds admit no solution.",
    "qp_unsolved": "The bounded QP was not solved: the solver stopped without a solution and without a proof "
                   "that none exists.",
}
_STATUS_LEVEL = {"ok": "ok", "parameters_unreachable": "warn", "inaccurate": "bad", "unverified": "bad",
                 "state_unreachable": "bad", "qp_infeasible": "bad", "qp_unsolved": "bad"}

_TESTS = {
    "reed_one_step": (
        "Reed-style one-step test (approximation)",
        "Spectral radius ρ of A + diag(α). This is the lag-1 approximation of the model: it "
        "ignores the long memory and is not a stability test of the fractional model."),
    "long_memory_argument_principle": (
        "Long-memory test (exact)",
        "Number of zeros of det(diag(z(1 − z⁻¹)^α) − A) with |z| ≥ 1, counted by the argument "
        "principle on the unit circle. Zero unstable zeros means the full long-memory model is "
        "asymptotically stable."),
}

_MODEL_LABELS = {"pre": "pre-ictal", "ictal": "ictal", "post": "post-ictal"}
_STEERING_ARRAYS = ("u", "u_tilde", "x", "K", "alpha", "A", "B", "alpha_d", "A_d", "x0", "xd")
_SUMMARY_ROWS = (
    ("method", "design method"),
    ("horizon", "horizon T (steps)"),
    ("memory", "memory kept by the controller"),
    ("parameters_feasible", "parameters (α_d, A_d) realised exactly (Theorems 1–2)"),
    ("state_reachable", "x_d reachable in T steps on the achieved loop"),
    ("reachability_rank", "rank of the reachability Gramian"),
    ("final_error", "final error ‖x[T] − x_d‖₂ (full-memory double-double simulation)"),
    ("final_error_bound", "guaranteed bound on the final error (finite memory)"),
    ("energy_u", "energy of the applied input Σ‖u[k]‖²"),
    ("energy_u_tilde", "energy of the target-network input Σ‖ũ[k]‖²"),
    ("peak_u", "peak applied input max|u|"),
    ("peak_u_tilde", "peak target-network input max|ũ|"),
    ("A_mismatch", "remaining coupling mismatch max|A_eff − A_d|"),
)


# --------------------------------------------------------------------------- formatting
def _fmt(v) -> str:
    """A short human-readable rendering of a scalar, list or dict."""
    if v is None:
        return "—"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return f"{v:.4g}" if np.isfinite(v) else str(v)
    if isinstance(v, Mapping):
        return ", ".join(f"{k}={_fmt(x)}" for k, x in v.items())
    if isinstance(v, (list, tuple, np.ndarray)):
        return ", ".join(_fmt(x) for x in v) if len(v) else "none"
    return str(v)


def _png(item, what: str) -> str:
    """Base64 of a PNG given as a matplotlib Figure or as PNG bytes."""
    if isinstance(item, (bytes, bytearray, memoryview)):
        data = bytes(item)
        if not data.startswith(PNG_SIGNATURE):
            raise ValueError(f"figure {what!r}: bytes are not a PNG image")
    elif hasattr(item, "savefig"):
        data = figure_to_png_bytes(item)
    else:
        raise ValueError(f"figure {what!r} must be a matplotlib Figure or PNG bytes, got {type(item).__name__}")
    return base64.b64encode(data).decode("ascii")


def _figure(fig, caption: str) -> dict:
    return {"caption": caption, "data": _png(fig, caption)}


def _get(d: Mapping, key: str, where: str):
    if key not in d:
        raise ValueError(f"{where} is missing the key {key!r}")
    return d[key]


def _time(v) -> str:
    if v is None:
        return "—"
    a = np.atleast_1d(np.asarray(v, dtype=float))
    return " – ".join(f"{x:.3f} s" for x in a)


# --------------------------------------------------------------------------- sections
def _recording_section(rec: Mapping) -> dict:
    if not isinstance(rec, Mapping):
        raise ValueError("recording must be a dict")
    safe = {k: rec[k] for k in RECORDING_FIELDS if k in rec}
    rows = []
    if "file" in safe:
        rows.append(("file", Path(str(safe["file"])).name))
    for key, label in (("format", "format"), ("sfreq", "sampling rate (Hz)"),
                       ("n_samples", "samples"), ("duration", "duration (s)")):
        if key in safe:
            rows.append((label, _fmt(safe[key])))
    channels = as_names(safe["channels"], what="recording['channels']") if "channels" in safe else []
    if channels:
        rows.append(("channels analysed", f"{len(channels)}: {', '.join(channels)}"))
    for key, label in (("onset", "seizure onset"), ("offset", "seizure offset")):
        if key in safe:
            rows.append((label, _time(safe[key])))
    if "onset_source" in safe:
        rows.append(("source of onset/offset", _fmt(safe["onset_source"])))
    soz = [str(c) for c in (safe.get("soz_channels") or [])]
    if soz:
        src = {"rda:sozNames": "the file's sozNames", "channels.tsv": "channels.tsv",
               "user": "given by the user"}.get(safe.get("soz_source"), safe.get("soz_source") or "—")
        rows.append(("seizure-onset zone", f"{len(soz)} channels ({src}): {', '.join(soz)}"))
    bad = safe.get("bad_channels") or {}
    if isinstance(bad, Mapping):
        bad_rows = [(str(k), _fmt(v)) for k, v in bad.items()]
    else:
        bad_rows = []
        for b in bad:
            if isinstance(b, Mapping):
                bad_rows.append((str(_get(b, "name", "recording['bad_channels'] entry")), _fmt(b.get("reason"))))
            else:
                bad_rows.append((str(b), "—"))
    kept = safe.get("kept_channels") or {}
    kept_rows = [(str(k), _fmt(v)) for k, v in kept.items()] if isinstance(kept, Mapping) else []
    steps = []
    for i, st in enumerate(safe.get("preprocessing") or []):
        if isinstance(st, Mapping):
            name = st.get("name", st.get("step", f"step {i + 1}"))
            params = {k: v for k, v in st.items() if k not in ("name", "step", "bad_channels", "kept_channels")
                      and v is not None and not (isinstance(v, (list, tuple, dict, str)) and len(v) == 0)}
            steps.append((str(name), _fmt(params) if params else ""))
        else:
            steps.append((str(st), ""))
    rows.append(("units", UNITS_TEXT))
    notes = [f"Read with a warning: the file is {w}." if str(w).startswith("truncated") else
             f"Read with a warning: {w}." for w in safe.get("warnings") or ()]
    return {"rows": rows, "bad": bad_rows, "kept": kept_rows, "steps": steps, "notes": notes}


def _failures_section(failures: Mapping) -> dict:
    """The recordings of a cohort that could not be analysed: one row each (:data:`FAILURE_COLUMNS`)."""
    rows = _get(failures, "rows", "failures")
    total = int(_get(failures, "total", "failures"))
    table = [[str(r.get(k) if r.get(k) is not None else "—") for k, _ in FAILURE_COLUMNS] for r in rows]
    intro = (f"{len(rows)} of {total} recordings could not be analysed. Each is listed with the stage it failed in "
             "and the reason; nothing of it is published (no folder, no steering problem, no section), and every "
             "other recording was analysed as usual. A run on the same output folder retries them and reuses "
             "the cached window fits of the others.")
    return {"head": [label for _, label in FAILURE_COLUMNS], "rows": table, "intro": intro}


def _soz_label(c, soz) -> str:
    return f"{c} (SOZ)" if c in soz else c


#: Above this many channels, long per-channel tables collapse to their exceptions (the full table folds away).
COLLAPSE_ROWS = 12


def _collapse(head, rows, exceptions, summary, what="channels") -> dict:
    """A table that folds away when it is long: a summary, the exception rows, and the full table.

    ``exceptions`` is a boolean per row.  Short tables (at most
    :data:`COLLAPSE_ROWS` rows) are shown whole.
    """
    rows = [list(r) for r in rows]
    if len(rows) <= COLLAPSE_ROWS:
        return {"head": head, "rows": rows, "summary": [], "all_rows": None, "what": what}
    keep = [r for r, e in zip(rows, exceptions) if e]
    return {"head": head, "rows": keep, "summary": list(summary), "all_rows": rows, "what": what,
            "n": len(rows)}


def _median_ok(v):
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else None




def _fit_quality(est: Mapping, windows: Mapping | None = None) -> dict | None:
    """Held-out one-step error relative to the predictors without coupling, with a verdict.

    ``est`` holds ``rel_err_persistence`` (W,) (pooled over channels, per
    window), optionally ``rel_err_linear``, ``rel_err_uncoupled`` and
    ``rel_err_var1`` (W,), ``rel_err_persistence_channels`` (W, n), and the
    coupling estimator ``coupling`` with its ``penalty`` (W,); ``windows``
    maps a model label to the indices of its windows.  A ratio above 1 means
    the model predicts held-out samples worse than that predictor:
    persistence ``x̂[k+1] = x[k]`` and linear extrapolation
    ``2x[k] − x[k−1]`` (no parameters: a loss to either is ``"bad"``), the
    uncoupled model and a ridge VAR(1) (a loss beyond
    :data:`~ecogsteer.estimation.coupling.SKILL_TIE` is ``"warn"``;
    :func:`~ecogsteer.estimation.coupling.skill_losses`).
    """
    rp = est.get("rel_err_persistence")
    if rp is None:
        return None
    rp = np.asarray(rp, float).ravel()
    ratios = {"persistence": rp}
    for key, _, _ in SKILL_PREDICTORS[1:]:
        v = est.get(f"rel_err_{key}")
        if v is not None:
            v = np.asarray(v, float).ravel()
            if v.shape != rp.shape:
                raise ValueError(f"estimates['rel_err_{key}'] must have shape {rp.shape}, got {v.shape}")
            ratios[key] = v
    rch = est.get("rel_err_persistence_channels")
    rch = None if rch is None else np.asarray(rch, float)
    r2 = est.get("r2_channels", est.get("r2"))
    r2 = None if r2 is None else np.asarray(r2, float)
    pen = est.get("penalty")
    pen = None if pen is None else np.asarray(pen, float).ravel()
    scopes = [("all windows", np.arange(rp.size))]
    for label, w in (windows or {}).items():
        w = np.asarray(w, int)
        if w.size:
            scopes.append((f"windows of the {label} model", w))
    names = {k: name for k, name, _ in SKILL_PREDICTORS}
    rows = []
    for label, w in scopes:
        med = {k: _median_ok(v[w]) for k, v in ratios.items()}
        if med["persistence"] is None:
            continue
        n_worse = None
        if rch is not None and rch.ndim == 2:
            m = np.nanmedian(np.where(np.isfinite(rch[w]), rch[w], np.nan), axis=0)
            n_worse = (int(np.count_nonzero(m > 1)), int(m.size))
        free, fitted = skill_losses(med)
        if free:
            verdict, level = "worse than " + " and ".join(names[k] for k in free), "bad"
        elif fitted:
            verdict, level = ("better than the predictors without parameters, worse than "
                              + " and ".join(names[k] for k in fitted)), "warn"
        else:
            verdict, level = "at least as good as " + ", ".join(names[k] for k in med if med[k] is not None), "ok"
        unc = None if pen is None else float(np.mean(~np.isfinite(pen[w])))
        rows.append({"scope": label, **{k: med.get(k) for k, _, _ in SKILL_PREDICTORS}, "worse_channels": n_worse,
                     "verdict": verdict, "level": level, "loses_to": free + fitted, "windows_uncoupled": unc,
                     "r2": _median_ok(r2[w]) if r2 is not None and r2.shape[0] == rp.size else None})
    if not rows:
        return None
    model_rows = [r for r in rows if r["scope"] != "all windows"]
    order = {"bad": 2, "warn": 1, "ok": 0}
    key = max(model_rows or rows, key=lambda r: (order[r["level"]], r["persistence"]))
    penalty = None
    pr = est.get("penalty_rel")
    if pr is not None:
        pr = np.asarray(pr, float).ravel()
        fin = pr[np.isfinite(pr)]
        penalty = (f"validated penalty ρ = λ/s² (s²: the regressors' mean square): median {np.median(fin):.3g} over the "
                   f"{fin.size} of {pr.size} windows that kept a coupling" if fin.size else
                   f"the validated penalty kept no coupling in any of the {pr.size} windows")
    return {"rows": rows, "level": key["level"], "key": key, "coupling": est.get("coupling"), "penalty": penalty}


def _fit_sentence(fit: dict, where: str = "") -> str:
    k = fit["key"]
    names = {key: name for key, name, _ in SKILL_PREDICTORS}
    over = "over all windows" if k["scope"] == "all windows" else f"over the {k['scope']}"
    ratios = ", ".join(f"{k[key]:.2f} × that of {names[key]}" for key, _, _ in SKILL_PREDICTORS if k.get(key) is not None)
    r2 = f" The one-step R² is {k['r2']:.3f}: R² near 1 only says the signal is smooth." if k["r2"] else ""
    head = f"{where}: " if where else ""
    coupling = ""
    if k.get("uncoupled") is not None:
        gain = 1.0 / k["uncoupled"] if k["uncoupled"] > 0 else float("inf")
        unc = k.get("windows_uncoupled")
        est = f" (coupling estimator “{fit['coupling']}”)" if fit.get("coupling") else ""
        if gain > 1.0 and (unc is None or unc < 0.5):
            coupling = f" The coupling improves on the uncoupled model by a factor {gain:.3g}{est}."
        else:
            coupling = (f" The data support little coupling{est}: its gain over the uncoupled model is {gain:.3g}"
                        + (f", and the validated penalty chose no coupling in {100 * unc:.0f} % of the windows"
                           if unc else "") + ".")
    if k["level"] == "bad":
        free = [names[key] for key in k["loses_to"] if key in ("persistence", "linear")]
        return (f"{head}The models predict held-out samples worse than " + " and ".join(free)
                + (" (a predictor without parameters)" if len(free) == 1 else " (predictors without parameters)")
                + f": {over} the held-out one-step error is {ratios}. "
                "Their couplings are not supported by the data; read the steering results as exercises on "
                f"these models, not statements about the brain.{coupling}{r2}")
    if k["level"] == "warn":
        return (f"{head}The models predict held-out samples better than the predictors without parameters but "
                f"worse than {' and '.join(names[key] for key in k['loses_to'])}: {over} the held-out one-step "
                f"error is {ratios}.{coupling}")
    return (f"{head}The models predict held-out samples at least as well as every predictor compared ({over}: "
            f"{ratios}).{coupling}")


def _estimates_section(est: Mapping, onset, offset, sfreq, soz=(), spans=None, windows=None) -> tuple:
    """Section 2 content, the stability-over-time figure (or None), the channels, window caveats.

    Flagged channel-windows (``quality`` != 0) are drawn as gaps with hollow
    markers at every mode of α (or masked cells of the heatmap drawn above
    :data:`~ecogsteer.viz.figures.HEATMAP_CHANNELS` channels), summarised per
    flag, and left out of the per-channel medians.  ``spans`` marks the
    windows the models came from; ``windows`` (label → indices) scopes the
    held-out error verdict.
    """
    from ..estimation.window import QUALITY_FLAGS

    where = "estimates"
    t0 = as_array(_get(est, "t_start", where), "estimates['t_start']", ndim=1)
    t1 = as_array(_get(est, "t_stop", where), "estimates['t_stop']", ndim=1, shape=(t0.size,))
    if np.any(t1 <= t0):
        raise ValueError("estimates['t_stop'] must be later than t_start in every window")
    alpha = as_array(_get(est, "alpha", where), "estimates['alpha']", ndim=2, shape=(t0.size, None))
    n = alpha.shape[1]
    channels = as_names(_get(est, "channels", where), n, "estimates['channels']")
    soz = set(soz or est.get("soz_channels") or ())
    ci = est.get("alpha_ci")
    q = est.get("quality")
    if q is not None:
        q = np.asarray(q)
        if q.shape != alpha.shape:
            raise ValueError(f"estimates['quality'] must have shape {alpha.shape}, got {q.shape}")
    flagged = np.zeros(alpha.shape, bool) if q is None else q != 0
    t_mid = 0.5 * (t0 + t1)
    heat = n > HEATMAP_CHANNELS
    if heat:
        fig = plot_channel_heatmap(t_mid, alpha, channels, quality=q, onset=onset, offset=offset, soz=soz,
                                   spans=spans, label="fractional order α",
                                   title=f"Fractional order α(t), {n} channels (window centres)")
        caption = ("Fractional order α per channel (rows) and window (columns). Grey with a cross: flagged "
                   "channel-windows, never drawn as data. Red labels: seizure-onset zone. Dashed line: seizure "
                   "onset; dotted: offset. Coloured bars on the time axis: the windows of the pre-ictal (blue) "
                   "and ictal (orange) models.")
    else:
        fig = plot_alpha_timecourse(t_mid, alpha, channels, onset=onset, offset=offset, ci=ci, quality=q,
                                    alpha_modes=est.get("alpha_modes"), soz=soz, spans=spans)
        caption = ("Fractional order α(t) per channel (window centres). Dashed line: seizure onset; dotted: "
                   "offset; shaded: ictal span. Hollow markers: flagged windows, at every mode of α (a gap in "
                   "the line). Coloured bars on the time axis: the windows of the pre-ictal (blue) and ictal "
                   "(orange) models.")
    r2 = est.get("r2_channels")
    if r2 is None and est.get("r2") is not None and np.ndim(est["r2"]) == 2:
        r2 = est["r2"]  # estimates.npz: r2 is (W, n), r2_overall (W,)
    if r2 is not None:
        r2 = as_array(r2, "estimates['r2_channels']", ndim=2, shape=alpha.shape)
    rel = est.get("rel_err_persistence_channels")
    rel = None if rel is None else np.asarray(rel, float)
    if rel is not None and rel.shape != alpha.shape:
        raise ValueError(f"estimates['rel_err_persistence_channels'] must have shape {alpha.shape}, got {rel.shape}")
    ictal = (t_mid >= onset) & (t_mid <= offset) if onset is not None and offset is not None else None
    if onset is not None and offset is None:
        ictal = t_mid >= onset
    pre = t_mid < onset if onset is not None else None
    clean_txt = " (unflagged windows)" if q is not None else ""
    head = ["channel", f"median α{clean_txt}", "α 5th–95th percentile"]
    if pre is not None and pre.any():
        head.append("median α before onset")
    if ictal is not None and ictal.any():
        head.append("median α during the seizure")
    if r2 is not None:
        head.append("median one-step R² (this channel)")
    if rel is not None:
        head.append("held-out error / persistence (median)")
    if q is not None:
        head.append("windows flagged")

    def med(v, mask):
        v = v[mask]
        return _fmt(np.median(v)) if v.size else "— (all flagged)"

    rows, worse, all_flagged = [], np.zeros(n, bool), np.zeros(n, bool)
    rel_med = np.full(n, np.nan)
    for i, c in enumerate(channels):
        a = alpha[:, i]
        ok = ~flagged[:, i]
        all_flagged[i] = not ok.any()
        lo, hi = np.percentile(a[ok] if ok.any() else a, [5, 95])
        row = [_soz_label(c, soz), med(a, ok), f"{lo:.3g} – {hi:.3g}"]
        if pre is not None and pre.any():
            row.append(med(a, pre & ok))
        if ictal is not None and ictal.any():
            row.append(med(a, ictal & ok))
        if r2 is not None:
            row.append(_fmt(np.median(r2[:, i])))
        if rel is not None:
            v = rel[:, i][np.isfinite(rel[:, i])]
            if v.size:
                rel_med[i] = float(np.median(v))
                worse[i] = rel_med[i] > 1
            row.append((_fmt(rel_med[i]) + (" (worse than persistence)" if worse[i] else "")) if v.size else "—")
        if q is not None:
            counts = {name: int(np.count_nonzero(q[:, i] >> k & 1)) for k, name in enumerate(QUALITY_FLAGS)}
            top = ", ".join(f"{k} {v}" for k, v in counts.items() if v)
            row.append(f"{int(np.count_nonzero(flagged[:, i]))} of {t0.size}" + (f" ({top})" if top else ""))
        rows.append(row)
    # the exceptions of a long table: channels whose verdict differs from most channels', and the onset zone
    summary = []
    exceptions = np.array([c in soz for c in channels])
    for mask, what in ((worse, "held-out error above persistence"), (all_flagged, "every window flagged")):
        if rel is None and mask is worse:
            continue
        k = int(mask.sum())
        if k == 0:
            summary.append(f"No channel has {what}.")
        elif k == n:
            extra = (f" (median {np.nanmedian(rel_med):.2f} ×, range {np.nanmin(rel_med):.2f}–"
                     f"{np.nanmax(rel_med):.2f} ×)") if mask is worse else ""
            summary.append(f"All {n} channels: {what}{extra}.")
        elif k > n / 2:
            summary.append(f"{k} of {n} channels: {what}; the {n - k} others are listed below.")
            exceptions |= ~mask
        else:
            summary.append(f"{k} of {n} channels: {what}, listed below.")
            exceptions |= mask
    if r2 is not None:
        med_r2 = np.median(r2, axis=0)
        summary.append(f"Median one-step R² per channel: {med_r2.min():.3g} – {med_r2.max():.3g}.")
    if soz & set(channels):
        summary.append("The onset-zone (SOZ) channels are listed below too.")
    table = _collapse(head, rows, exceptions, summary)
    length = float(np.median(t1 - t0))
    step = float(np.median(np.diff(t0))) if t0.size > 1 else None
    info = [f"{t0.size} windows of {length:.3g} s" + (f", every {step:.3g} s" if step else "")
            + f", {n} channels" + (f", {len(soz & set(channels))} of them in the seizure-onset zone (SOZ)"
                                   if soz & set(channels) else "") + "."]
    notes = []
    flag_fig = None
    if q is not None:
        per = {name: int(np.count_nonzero(q >> k & 1)) for k, name in enumerate(QUALITY_FLAGS)}
        info.append(f"{int(flagged.sum())} of {flagged.size} channel-windows are flagged"
                    + (": " + ", ".join(f"{k} {v}" for k, v in per.items() if v) if flagged.any() else "")
                    + ". Flagged windows are drawn hollow, never as data, and are left out of the medians.")
        if per["ambiguous"]:
            notes.append(f"In {per['ambiguous']} channel-windows the likelihood of α is two-valued "
                         "(ambiguous): both values fit the data about equally well. Both are drawn (hollow "
                         "markers joined by a dotted line); the value kept in the estimates is the one "
                         "continuous with the neighbouring windows. Only A + diag α and the lag-2 weight "
                         "α(1 − α)/2 are determined in such a window.")
        if per["worse_than_persistence"] > flagged.size / 2:
            notes.append("In most channel-windows the model predicts held-out samples worse than persistence "
                         "(the next sample equals this one): its coupling is not supported by the data at this "
                         "window length.")
        if flagged.any():
            flag_fig = _figure(plot_quality_flags(t_mid, q.astype(np.uint8), channels, QUALITY_FLAGS, onset,
                                                  offset, soz=soz),
                               "Quality flags per channel and window (white: clean). ambiguous: α two-valued; "
                               "at_bound: α on the end of its search range; negative_alpha: negative wavelet α; "
                               "low_r2: one-step R² < 0.5; worse_than_persistence: held-out error above "
                               "persistence; hf_artefact: a high-frequency burst; worse_than_linear: held-out "
                               "error above linear extrapolation.")
    fit = _fit_quality(est, windows)
    section = {"figure": _figure(fig, caption), "table": table, "info": info, "notes": notes,
               "flag_figure": flag_fig, "fit": fit}
    stab = None
    if "reed_radius" in est and "long_memory_unstable" in est:
        amb = est.get("alpha_ambiguous")
        amb_w = None if amb is None else np.asarray(amb, bool).any(axis=1)
        stab = _figure(plot_stability(t_mid, est["reed_radius"], est["long_memory_unstable"], onset, offset,
                                      ambiguous=amb_w),
                       "Stability over time: Reed-style one-step approximation (top) and the exact "
                       "long-memory test (bottom). Hollow markers, with a gap in the line: windows where α "
                       "is two-valued, whose verdict holds for one of the two branches only.")
    limits = _window_limits(length, sfreq if sfreq is not None else est.get("sfreq"), n)
    return section, stab, channels, limits


def _window_limits(length: float, sfreq, n: int) -> list[str]:
    if sfreq is None:
        return [f"Each window lasts {length:.3g} s. Shorter windows follow changes faster but the "
                "estimates have a larger variance."]
    samples = int(round(length * float(np.asarray(sfreq, dtype=float))))
    return [f"Each window has about {samples} samples ({length:.3g} s at {float(sfreq):.4g} Hz) to fit "
            f"{n + 1} parameters per channel (one row of A and α), i.e. about {samples / (n + 1):.0f} "
            "samples per parameter. Shorter windows follow changes faster but the estimates have a "
            "larger variance; longer windows average over changes of state."]


def _margin_text(rep: Mapping, sfreq=None) -> str:
    """The largest unstable zero of a long-memory stability report, in words ('' if none was located)."""
    mod = rep.get("largest_zero_modulus")
    if mod is None:
        return ""
    ef = rep.get("e_folding_steps")
    sf = rep.get("sfreq") or sfreq
    bound = "≤ " if rep.get("largest_zero_modulus_is_bound") else ""
    out = f"largest |z| {bound}{mod:.6g} (growth {np.log(mod):.3g} per step"
    if ef is not None:
        out += f", e-folding {ef:.3g} steps" + (f" = {ef / sf:.3g} s" if sf else "")
    return out + ")"


def _stability_rows(models: Mapping, reports: Mapping | None, sfreq=None) -> tuple[list, list[str]]:
    rows, notes = [], []
    for name, model in models.items():
        if reports is not None and name in reports:
            reps = list(reports[name])
        else:
            a = model["alpha"]
            reps = [stability_reed(a, model["A"]).as_dict(),
                    stability_long_memory(a, model["A"], sfreq=sfreq).as_dict()]
        verdicts = {}
        for r in reps:
            test = str(_get(r, "test", f"models['stability'][{name!r}] entry"))
            label, what = _TESTS.get(test, (test, str(r.get("description", ""))))
            stable = bool(_get(r, "stable", f"stability report {test!r}"))
            measure = float(_get(r, "measure", f"stability report {test!r}"))
            if test == "reed_one_step":
                value = f"ρ = {measure:.3g}"
            elif test == "long_memory_argument_principle":
                value = f"{int(round(measure))} unstable zero(s)"
                details = {**r, **(r.get("details") or {})}  # as_dict() flattens the details
                if details.get("branch_point_singular"):
                    value += "; marginal: A is singular, so z = 1 is a zero (e.g. common-average reference)"
                elif details.get("zero_on_circle"):
                    value += "; marginal: a zero on the unit circle"
                margin = _margin_text(r, sfreq)
                if margin:
                    value += "; " + margin
            else:
                value = _fmt(measure)
            verdicts[test] = stable
            rows.append({"model": _MODEL_LABELS.get(name, name), "test": label, "what": what,
                         "stable": stable, "value": value})
        exact = next((r for r in reps if _get(r, "test", "") == "long_memory_argument_principle"), None)
        if (verdicts.get("reed_one_step") and verdicts.get("long_memory_argument_principle") is False
                and exact is not None and float(exact.get("measure", 0)) < 0.5):
            notes.append(f"For the {_MODEL_LABELS.get(name, name)} model the exact long-memory test finds no "
                         "zero outside the unit circle but calls the model marginal, not stable: "
                         + ("A is singular (as after a common-average reference), so z = 1 is a zero and the "
                            "response need not decay to zero." if {**exact, **(exact.get("details") or {})}.get(
                                "branch_point_singular") else "a zero lies on the unit circle."))
        elif verdicts.get("reed_one_step") and verdicts.get("long_memory_argument_principle") is False:
            notes.append(f"For the {_MODEL_LABELS.get(name, name)} model the one-step approximation "
                         "looks stable but the exact long-memory test finds unstable zeros: the model's "
                         "response grows without bound. Trust the exact test.")
    return rows, notes


def _models_section(models: Mapping, channels, soz=(), sfreq=None) -> dict:
    if not isinstance(models, Mapping):
        raise ValueError("models must be a dict")
    nets = {}
    for name, m in models.items():
        if name == "stability":
            continue
        where = f"models[{name!r}]"
        a = as_array(_get(m, "alpha", where), f"{where}['alpha']", ndim=1)
        A = as_array(_get(m, "A", where), f"{where}['A']", ndim=2, shape=(a.size, a.size))
        nets[name] = {"alpha": a, "A": A, "t": m.get("t"), "description": m.get("description"),
                      "t_start": m.get("t_start"), "t_stop": m.get("t_stop"),
                      "alpha_spread": m.get("alpha_spread"), "warnings": list(m.get("warnings") or ()),
                      "ambiguous": bool(m.get("ambiguous", False)), "flagged": bool(m.get("flagged", False)),
                      "A_plus_diag_alpha": m.get("A_plus_diag_alpha"), "windows": m.get("windows"),
                      "n_supported_edges": m.get("n_supported_edges"), "predictability": m.get("predictability")}
    if not nets:
        raise ValueError("models has no model (expected 'pre' and/or 'ictal')")
    n = {v["alpha"].size for v in nets.values()}
    if len(n) != 1:
        raise ValueError(f"models have different numbers of channels: {sorted(n)}")
    n = n.pop()
    channels = channels if channels is not None and len(channels) == n else [f"ch{i + 1}" for i in range(n)]
    spread = {k: v["alpha_spread"] is not None and np.any(np.asarray(v["alpha_spread"]) > 0)
              for k, v in nets.items()}
    head = ["channel"]
    for k in nets:
        head.append(f"α {_MODEL_LABELS.get(k, k)}" + (" (IQR)" if spread[k] else ""))
    if "pre" in nets and "ictal" in nets:
        head.append("change (ictal − pre-ictal)")
    soz = set(soz or ())
    rows = []
    both = "pre" in nets and "ictal" in nets
    delta = nets["ictal"]["alpha"] - nets["pre"]["alpha"] if both else None
    for i, c in enumerate(channels):
        row = [_soz_label(c, soz)]
        for k, v in nets.items():
            cell = _fmt(v["alpha"][i])
            if spread[k]:
                cell += f" ({float(np.asarray(v['alpha_spread'])[i]):.2g})"
            row.append(cell)
        if "pre" in nets and "ictal" in nets:
            row.append(f"{nets['ictal']['alpha'][i] - nets['pre']['alpha'][i]:+.3g}")
        rows.append(row)
    times = []
    for k, v in nets.items():
        if v["description"]:
            span = (f" ({v['t_start']:.3f} – {v['t_stop']:.3f} s of the recording)"
                    if v["t_start"] is not None and v["t_stop"] is not None else "")
            times.append((_MODEL_LABELS.get(k, k), v["description"] + span))
        elif v["t"] is not None:
            times.append((_MODEL_LABELS.get(k, k), _time(v["t"])))
    warnings = group_warnings([w for v in nets.values() for w in v["warnings"]])
    fig = None
    if both:
        fig = _figure(plot_model_heatmaps(nets["pre"]["A"], nets["ictal"]["A"], channels,
                                          nets["pre"]["alpha"], nets["ictal"]["alpha"], soz=soz),
                      "Coupling matrices A (row i: target channel, column j: source channel; dimensionless) "
                      "on one diverging colour scale, and α per channel."
                      + (" Thin lines separate the electrodes; red labels: seizure-onset zone; the colour scale "
                         "is set by the off-diagonal couplings (see the colour bar)." if n > HEATMAP_CHANNELS
                         else ""))
    summary, exceptions = [], np.array([c in soz for c in channels])
    if both:
        up = int(np.count_nonzero(delta > 0))
        summary.append(f"Change of α (ictal − pre-ictal) over the {n} channels: median {np.median(delta):+.3g}, "
                       f"range {delta.min():+.3g} … {delta.max():+.3g}; α rises in {up} of {n} channels.")
        big = np.argsort(-np.abs(delta))[:5]
        exceptions[big] = True
        summary.append("Listed below: the five largest changes" + (" and the onset-zone (SOZ) channels"
                                                                     if soz & set(channels) else "") + ".")
    coupling = []
    for k, v in nets.items():
        if v["n_supported_edges"] is not None:
            from ..estimation.selection import EDGE_SUPPORT_RULE

            coupling.append(f"{_MODEL_LABELS.get(k, k).capitalize()} model: {v['n_supported_edges']} of the "
                            f"{n * (n - 1)} couplings are supported ({EDGE_SUPPORT_RULE}); the network graphs "
                            "draw only these.")
    curves = {_MODEL_LABELS.get(k, k): v["predictability"] for k, v in nets.items() if v["predictability"]}
    for label, c in curves.items():
        if c.get("horizon") is None:
            continue
        more = "at least " if c["beyond"] else ""
        hp = c.get("horizon_persistence")
        coupling.append(f"Predictability horizon of the {label} model: {more}{c['horizon']} steps "
                        f"({c['horizon_seconds']:.3g} s) — its free-run forecasts from the ends of its "
                        f"{len(c['windows'])} windows beat persistence and the uncoupled model up to this lead"
                        + (f"; persistence alone up to {'at least ' if c.get('beyond_persistence') else ''}{hp} "
                           f"steps ({c['horizon_persistence_seconds']:.3g} s)" if hp is not None else "") + ".")
    pred_fig = None
    if curves:
        pred_fig = _figure(plot_predictability(curves),
                           "Multi-step skill: the error of free-run forecasts from the end of each model window, "
                           "pooled over the windows, relative to persistence (left) and to the uncoupled model "
                           "(right), against the lead. Dashed: each model's predictability horizon, the last lead "
                           "before it first loses to either.")
    stab_rows, stab_notes = _stability_rows(nets, models.get("stability"), sfreq)
    for k, v in nets.items():
        if v["ambiguous"]:
            stab_notes.append(f"The {_MODEL_LABELS.get(k, k)} model rests on a window where α is two-valued: "
                              "its stability verdict holds for one branch only, and the steering problems built on "
                              "it inherit the ambiguity.")
    return {"table": _collapse(head, rows, exceptions, summary), "times": times, "figure": fig,
            "warnings": warnings, "stability": stab_rows, "stability_notes": stab_notes, "nets": nets,
            "coupling": coupling, "predictability_figure": pred_fig}


def _channel_conditions(arr: dict, summary: Mapping, names: list[str]) -> list[dict]:
    """Per channel: actuation, Theorem 1 (row of A − A_d in Im B), Theorem 2 (α steered)."""
    from ..core.model import DTLFON
    from ..core.steering import actuated_channels, diagnose

    A, B, Ad, K = arr["A"], arr["B"], arr["A_d"], arr["K"]
    mismatch = np.abs(A - B @ K - Ad).max(axis=1)
    actuated = actuated_channels(B)
    # the conditions as the core decides them (Theorems 1-2, steering.RTOL), unless the summary carries them
    feas = None if "theorem1_channels" in summary and "alpha_unsteered" in summary else \
        diagnose(DTLFON(arr["alpha"], A, B), arr["alpha_d"], Ad)
    t1_bad = set(summary["theorem1_channels"] if "theorem1_channels" in summary else feas.theorem1_channels)
    unsteered = set(summary["alpha_unsteered"] if "alpha_unsteered" in summary else feas.alpha_unsteered)
    rows = []
    for i, c in enumerate(names):
        rows.append({
            "channel": c,
            "alpha": f"{arr['alpha'][i]:.3g} → {arr['alpha_d'][i]:.3g}",
            "actuated": bool(actuated[i]),
            "theorem1": i not in t1_bad,
            "alpha_steered": i not in unsteered,
            "mismatch": _fmt(mismatch[i]),
        })
    return rows


def _failures(conditions: list[dict]) -> str:
    """One plain sentence naming the channels on which a condition fails."""
    parts = []
    for key, what in (("theorem1", "the coupling row cannot be realised (Theorem 1)"),
                      ("alpha_steered", "the fractional order cannot be steered (Theorem 2)")):
        bad = [c["channel"] for c in conditions if not c[key]]
        if bad:
            parts.append(f"{what} on {', '.join(bad)}")
    if not parts:
        return "Every condition holds on every channel."
    return "Conditions that fail: " + "; ".join(parts) + "."


def _verification_rows(summary: Mapping, arr: Mapping, sfreq=None) -> list:
    """Horizon in seconds, verified error, amplification, stability margin and feedback law, in words."""
    sfreq = summary.get("sfreq") or sfreq
    def sec(steps):
        return (f" = {steps / sfreq:.3g} s" if sfreq and steps is not None else "")
    rows = []
    T = summary.get("horizon")
    if T is not None and sfreq:
        rows.append(("horizon in seconds", f"{T} steps{sec(T)} at {sfreq:g} Hz"))
    ver = summary.get("verification")
    if ver:
        rows.append(("verified final error (independent)",
                     f"{_fmt(ver.get('final_error'))}, i.e. {_fmt(ver.get('final_error_relative'))} of "
                     f"max(‖x_d‖, ‖x_0‖) (tolerance {_fmt(ver.get('tolerance'))}); double-double full-memory "
                     f"replay of u on the original network, accuracy ±{_fmt(ver.get('accuracy_relative'))} "
                     f"(verdict: {ver.get('verdict')})"))
    for key, label in (("amplification_original", "amplification of the original network over the horizon"),
                       ("amplification_target", "amplification of the target network over the horizon")):
        a = summary.get(key)
        if not a:
            continue
        g = "beyond 1e308" if a.get("growth_overflows") else _fmt(a.get("growth"))
        ef = a.get("e_folding_steps")
        text = g + (f", e-folding {ef:.3g} steps{sec(ef)}" if ef else " (does not keep growing)")
        if key == "amplification_original" and summary.get("open_loop_limit_relative") is not None:
            text += f"; an open-loop float64 input is accurate to about {summary['open_loop_limit_relative']:.2g} at best"
            t_max = summary.get("longest_accurate_horizon")
            if t_max is not None:
                text += f"; longest accurate open-loop horizon {t_max} steps{sec(t_max)}"
        rows.append((label, text))
    n = arr["alpha"].size
    margins = []
    for label, a, A in (("original", arr["alpha"], arr["A"]), ("target", arr["alpha_d"], arr["A_d"])):
        rep = stability_long_memory(a, A, n_points=4096 if n <= 16 else 1024, sfreq=sfreq).as_dict()
        verdict = "stable" if rep["stable"] else f"unstable, {int(rep['measure'])} zero(s) outside the unit circle"
        margin = _margin_text(rep, sfreq)
        margins.append(f"{label}: {verdict}" + (f", {margin}" if margin else ""))
    rows.append(("stability margin (exact long-memory test)", "; ".join(margins)))
    fb = summary.get("feedback")
    if fb:
        memory = (summary.get("feedback_design") or {}).get("law") == "memory"
        J = ((summary.get("feedback_design") or {}).get("memory_gain") or {}).get("lags")
        law = (f"u_k = u[k] − Σ_(j ≤ {J}) L_history[k, j] (x[k−j] − x_nominal[k−j]), a law on the memory (no "
               "static gain stabilises this network)" if memory else "u_k = u[k] − L[k] (x[k] − x_nominal[k])")
        arrays = "L_history and x_nominal" if memory else "L and x_nominal"
        rows.append(("feedback law", f"{law}: status {fb.get('status')}, verified final error "
                                     f"{_fmt(fb.get('final_error_relative'))} relative, closed-loop amplification "
                                     f"{_fmt(fb.get('amplification'))} ({arrays} in steering.npz)"
                                     + _gain_text(summary)))
    return rows


def _gain_text(summary: Mapping) -> str:
    # how the tracking gain was chosen (docs/steering-design.md)
    design = summary.get("feedback_design") or {}
    mem = design.get("memory_gain") or {}
    if design.get("law") == "memory" and mem.get("found"):
        bound = mem.get("closed_loop_bound")
        return (f"; gain: {mem.get('method')}, ‖L_0‖₂ = {_fmt(mem.get('L_norm'))}"
                + (f", error amplification at most {_fmt(bound)} (small-gain bound)" if bound is not None else
                   f", measured closed-loop amplification {_fmt(mem.get('closed_loop_amplification'))}"))
    gain = design.get("gain") or {}
    if not gain.get("found"):
        return ""
    return f"; gain: {gain.get('method')}, ‖L‖₂ = {_fmt(gain.get('L_norm'))}, error dynamics stable by the exact test"


def _steering_section(item: Mapping, channels, sfreq=None) -> dict:
    if not isinstance(item, Mapping):
        raise ValueError("each steering entry must be a dict with 'name', 'arrays' and 'summary'")
    name = str(_get(item, "name", "steering entry"))
    where = f"steering[{name!r}]"
    arrays = _get(item, "arrays", where)
    summary = dict(_get(item, "summary", where))
    arr = {}
    for key in _STEERING_ARRAYS:
        arr[key] = as_array(_get(arrays, key, f"{where}['arrays']"), f"{where}['arrays'][{key!r}]",
                            ndim=(1, 2))
    x = as_array(arr["x"], f"{where} x", ndim=2)
    T, n = x.shape[0] - 1, x.shape[1]
    for key, shape in (("A", (n, n)), ("A_d", (n, n)), ("alpha", (n,)), ("alpha_d", (n,)),
                       ("x0", (n,)), ("xd", (n,))):
        if arr[key].shape != shape:
            raise ValueError(f"{where}['arrays'][{key!r}] must have shape {shape}, got {arr[key].shape}")
    p = arr["u"].shape[1] if arr["u"].ndim == 2 else -1
    for key, shape in (("u", (T, p)), ("u_tilde", (T, p)), ("B", (n, p)), ("K", (p, n))):
        if arr[key].shape != shape:
            raise ValueError(f"{where}['arrays'][{key!r}] must have shape {shape}, got {arr[key].shape}")
    x_target = arrays["x_target"] if "x_target" in arrays else None
    if item.get("channels") is not None:
        names = as_names(item["channels"], n, f"{where}['channels']")
    elif channels is not None and len(channels) == n:
        names = list(channels)
    else:
        names = [f"x{i + 1}" for i in range(n)]
    status = str(summary.get("status", "unknown"))
    summary.setdefault("peak_u", float(np.max(np.abs(arr["u"]))) if arr["u"].size else 0.0)
    summary.setdefault("peak_u_tilde", float(np.max(np.abs(arr["u_tilde"]))) if arr["u_tilde"].size else 0.0)
    summary.setdefault("horizon", T)
    rows = [(label, _fmt(summary[key]) + (f" of n = {n}" if key == "reachability_rank" else ""))
            for key, label in _SUMMARY_ROWS if key in summary]
    rows += _verification_rows(summary, arr, sfreq)
    fig = plot_steering(x, x_target, arr["u"], arr["u_tilde"], arr["xd"], title=name, channels=names)
    conditions = _channel_conditions(arr, summary, names)
    amp_fig = None
    if "amplification_original" in arrays:
        amp = as_array(arrays["amplification_original"], f"{where}['arrays']['amplification_original']", ndim=1)
        amp_fig = _figure(plot_amplification(amp, float(summary.get("tolerance") or 1e-8),
                                             sfreq=summary.get("sfreq") or sfreq,
                                             verified_error=summary.get("final_error_relative")),
                          f"Steering problem “{name}”: amplification of the original network over the horizon "
                          "(blue) and the accuracy any float64 open-loop input can reach (red), against the "
                          "tolerance (dashed); green: the verified final error.")
    return {
        "amp_figure": amp_fig,
        "name": name,
        "status": status,
        "level": _STATUS_LEVEL.get(status, "warn"),
        "headline": STATUS_TEXT.get(status, f"Status: {status}"),
        "message": str(summary.get("message", "")),
        "rows": rows,
        "channels": conditions,
        "failures": _failures(conditions),
        "warnings": [str(w) for w in item.get("warnings") or ()],
        "figure": _figure(fig, f"Steering problem “{name}”: states (achieved by the original network, "
                               "solid; target network, dotted; x_d, dashed) and inputs (applied u, "
                               "solid; target-network ũ, dashed)."),
    }


def _sensitivity_section(rows, channels) -> dict:
    """The pre-ictal → ictal change of α under other settings: a table, a figure and one sentence."""
    if not isinstance(rows, (list, tuple)) or not rows:
        raise ValueError("sensitivity must be a non-empty list of rows (ecogsteer.pipeline.estimate.sensitivity_of_change)")
    done = [r for r in rows if "delta" in r]
    chans = list(done[0].get("channels") or channels or []) if done else list(channels or [])
    head = ["setting", "estimator", "band-pass", "window (s)", "pre-ictal model", "ictal model"]
    head += [f"Δα {c}" for c in chans] + ["flagged share"]
    table = []
    for r in rows:
        if "delta" not in r:
            table.append([r["variant"], r.get("estimator", ""), r.get("band", ""), _fmt(r.get("window")),
                          f"skipped: {r['skipped']}", ""] + [""] * len(chans) + [""])
            continue
        same = r.get("same_direction")
        cells = []
        for i, d in enumerate(r["delta"]):
            if d == 0:
                cells.append("0 (no change)")
                continue
            mark = "" if same is None or same[i] else " (opposite)"
            cells.append(f"{d:+.3g}{mark}")
        table.append([r["variant"], r["estimator"], r["band"], _fmt(r["window"]), r["pre"], r["ictal"], *cells,
                      f"{100 * r['flagged']:.0f} %"])
    verdict = []
    if len(done) > 1:
        for i, c in enumerate(chans):
            signs = {int(np.sign(r["delta"][i])) for r in done}
            verdict.append(f"{c}: " + ("the direction holds under all " f"{len(done)} settings" if len(signs) == 1
                                       else "the direction depends on the setting"))
    fig = (_figure(plot_sensitivity(done, chans), "Change of α (ictal − pre-ictal) per channel under each setting; "
                   "hollow markers: the direction is opposite to the baseline's.") if done and chans else None)
    return {"head": head, "rows": table, "verdict": verdict, "figure": fig}


def _p_text(st: Mapping) -> str:
    p = st.get("p_value")
    if p is None:
        return "n/a"
    how = (f"exact over all {st['n_permutations']} relabellings" if st.get("exact")
           else f"{st['n_permutations']} seeded permutations")
    return f"{p:.3g} ({how})"


def _control_section(ctrl: Mapping, soz=(), onset=None, offset=None) -> dict:
    """Network control of one recording or problem: per-electrode metrics with the onset zone marked, the
    onset-zone AUC and permutation p-value (exploratory), the actuator set and energy against k, the map."""
    summary = ctrl.get("summary") or {}
    names = as_names(ctrl["channels"])
    n = len(names)
    mask = ctrl.get("onset_zone")
    zone = ({c for c, m in zip(names, mask) if m} if mask is not None else set()) or set(soz or ())
    T, Ts = ctrl.get("horizon"), ctrl.get("horizon_seconds")
    src = summary.get("source") or {}
    intro = [f"Horizon T = {T} steps" + (f" ({Ts:.3g} s)" if Ts else "") + ", memory "
             f"{(summary.get('settings') or {}).get('memory', 'full')}. Metrics of "
             + (src.get("network") or "the network") + "; steering energies into "
             + (src.get("target") or "the target") + "."]
    edges = src.get("supported_edges")
    if edges and edges.get("pre") is not None:
        intro.append(f"These metrics rest on {edges['pre']} supported couplings of the {edges['possible']} possible "
                     f"in the network ({edges['ictal']} in the target; {edges['rule']}); with few or none, "
                     "an electrode's control reaches little beyond itself.")
    avg = np.asarray(ctrl["average"], float)
    metrics = {"average controllability tr W_i": avg}
    head = ["electrode", "onset zone", "average controllability"]
    cols = [avg]
    if ctrl.get("modal") is not None:
        metrics["modal controllability"] = np.asarray(ctrl["modal"], float)
        head.append("modal controllability")
        cols.append(metrics["modal controllability"])
    if ctrl.get("steering_energy") is not None:
        metrics["steering energy into the target (µV²)"] = np.asarray(ctrl["steering_energy"], float)
        head.append("steering energy (µV², verified)")
        cols.append(metrics["steering energy into the target (µV²)"])
    missing = [f"{k.replace('_', ' ')}: {v}" for k, v in (summary.get("missing") or {}).items()
               if v != "not requested" and not k.startswith("onset_zone")]
    sel = summary.get("actuators")
    chosen = sel["chosen"] if sel else []
    rank = {int(i): j + 1 for j, i in enumerate(chosen)}
    rows = []
    for i, c in enumerate(names):
        rows.append([_soz_label(c, zone), "yes" if c in zone else "no"]
                    + [_fmt(float(v[i])) if np.isfinite(v[i]) else "not available" for v in cols]
                    + ([str(rank[i]) if i in rank else ""] if sel else []))
    if sel:
        head.append("actuator rank")
    top = set(np.argsort(-avg)[:5].tolist())
    table = _collapse(head, rows, [c in zone or i in top or i in rank for i, c in enumerate(names)],
                      [f"Showing the onset-zone electrodes, the five of highest average controllability and the "
                       f"chosen actuators; the full table of all {n} electrodes is folded below."], "electrodes")
    fig = _figure(plot_control_electrodes(metrics, names, soz=zone, chosen=chosen),
                  "Per-electrode network control of the model, channel order; vermillion bars and red “(SOZ)” "
                  "labels: onset-zone electrodes; #k: rank in the greedy actuator set. Average controllability "
                  "tr W_i = Σ_{k<T} ‖G_k e_i‖² (Gu et al. 2015, with Theorem 4's transition matrices G_k).")
    oz = summary.get("onset_zone") or {}
    oz_rows = []
    for metric, st in (oz.get("metrics") or {}).items():
        oz_rows.append([metric.replace("_", " "), f"{st['auc']:.3f}" if st.get("auc") is not None else "n/a",
                        _p_text(st), f"{st['n_onset']} vs {st['n_other']}",
                        _fmt(st.get("mean_onset")), _fmt(st.get("mean_other")), _fmt(st.get("cohen_d"))])
    oz_note = oz.get("note") if oz else None
    oz_missing = [v for k, v in (summary.get("missing") or {}).items() if k.startswith("onset_zone")]
    sel_sec = None
    if sel:
        k = np.arange(1, len(chosen) + 1)
        ek = sel.get("energy_vs_k")
        energies = None if not ek else np.array([np.nan if r["energy_u"] is None else r["energy_u"] for r in ek])
        vals = np.array([np.nan if v is None else v for v in sel["values"]])
        sel_fig = _figure(plot_energy_vs_k(k, vals, label=f"{sel['objective']} of the greedy set",
                                           energies=energies, best=sel.get("best"),
                                           chosen_names=sel["chosen_channels"]),
                          "Greedy actuator selection: the objective against the number of electrodes k (left; "
                          "dashed: the exhaustive optimum where it was computed) and the verified energy of the "
                          "greedy set into the target (right).")
        gap = sel.get("gap")
        sel_sec = {"chosen": ", ".join(sel["chosen_channels"]), "objective": sel["objective"],
                   "guarantee": sel["guarantee"],
                   "gap": (f"greedy gap to the exhaustive optimum at k = {len(chosen)}: {gap[-1]:.3g}" if gap
                           else sel.get("gap_note", "")), "figure": sel_fig}
    map_fig = curve_fig = None
    m = ctrl.get("map")
    if m and m.get("t_start") is not None:
        t_mid = 0.5 * (np.asarray(m["t_start"], float) + np.asarray(m["t_stop"], float))
        ac = np.asarray(m["average_controllability"], float)
        bad = ~(np.isfinite(ac) & (ac > 0))
        val = np.log10(np.where(bad, 1.0, ac))
        map_fig = _figure(plot_channel_heatmap(t_mid, val, names, quality=bad.astype(np.uint8), onset=onset,
                                               offset=offset, soz=zone, label="log10 average controllability",
                                               title="Average controllability per electrode and window"),
                          "Channels × time: log10 of each window model's average controllability over the same "
                          "horizon — the network-control analogue of a neural-fragility heatmap (Li et al. 2021)"
                          + (f"; {int(bad.sum())} channel-windows whose network grows beyond float64 are "
                             "hatched, not drawn as data" if bad.any() else "") + ".")
        if m.get("energy_to_target") is not None:
            curve_fig = _figure(plot_control_energy_curve(t_mid, m["energy_to_target"], m["energy_from_target"],
                                                          onset=onset, offset=offset),
                                "Verified minimum energy (all electrodes as inputs) to steer each window's network "
                                "and state into the ictal model and state, and back; unverified windows are "
                                "left out.")
    return {"intro": intro, "missing": missing, "table": table, "figure": fig, "oz_rows": oz_rows,
            "oz_note": oz_note, "oz_missing": oz_missing, "selection": sel_sec, "map_figure": map_fig,
            "curve_figure": curve_fig}


_STANDARD_LIMITS = [
    "The α/A_ii trade-off. At lag 1 the model reads x[k+1] = (A + diag(α)) x[k] − Σ_{j≥1} ψ(α, j+1) "
    "x[k−j]: one-step prediction determines A + diag(α) well, but α and the self-coupling A_ii "
    "separately only through the weaker long-memory terms, so their estimates trade off against "
    "each other.",
    "α estimated from short windows is noisy; compare the changes between windows with their "
    "spread, not single values.",
    "Reed et al.'s wavelet estimate of α is biased toward 0 when A_ii ≠ 0 (the self-coupling "
    "absorbs part of the memory).",
    "The Reed-style stability test (eigenvalues of A + diag(α)) is a one-step approximation; only "
    "the argument-principle test decides the stability of the long-memory model.",
    "The models are linear and descriptive. They summarise the recorded dynamics; the steering "
    "inputs are mathematical constructions on these models, not a stimulation protocol or a "
    "treatment recommendation.",
]


_HEADINGS = {
    "failures": "Recordings that failed",
    "recording": "The recording",
    "raw": "Raw signals around the onset",
    "alpha": "Fractional order α(t)",
    "models": "Pre-ictal vs ictal model",
    "sensitivity": "Sensitivity of the pre-ictal → ictal change",
    "stability": "Stability",
    "control": "Network control: controllability, actuators and the onset zone",
    "cohort": "Across recordings: pre-ictal vs ictal",
    "steering": "Steering: feasibility and results",
    "limits": "Limits of the estimates",
    "figures": "Additional figures",
}

_TEMPLATE_NAME = "report.html.j2"


def _environment() -> Environment:
    return Environment(loader=PackageLoader("ecogsteer.viz", "templates"), autoescape=True, trim_blocks=False,
                       lstrip_blocks=False, keep_trailing_newline=True)


def _slug(name: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9_-]+", "-", str(name)).strip("-") or "recording"


def _spans(models: Mapping | None) -> dict:
    """``{"pre-ictal model": (t_start, t_stop), ...}`` of the models that carry their span."""
    out = {}
    for key, m in (models or {}).items():
        if key == "stability" or not isinstance(m, Mapping):
            continue
        if m.get("t_start") is not None and m.get("t_stop") is not None and m["t_stop"] > m["t_start"]:
            out[f"{_MODEL_LABELS.get(key, key)} model"] = (float(m["t_start"]), float(m["t_stop"]))
    return out


def _model_windows(models: Mapping | None) -> dict:
    return {_MODEL_LABELS.get(k, k): list(m["windows"]) for k, m in (models or {}).items()
            if k != "stability" and isinstance(m, Mapping) and m.get("windows") is not None}


def _raw_section(signals: Mapping, onset, offset, soz, spans) -> dict:
    """The raw-trace figure around the onset, from ``{"data" (K, n) µV, "sfreq", "channels", "t0"}``."""
    if not isinstance(signals, Mapping):
        raise ValueError("signals must be a dict with 'data', 'sfreq', 'channels' and optionally 't0'")
    data = as_array(_get(signals, "data", "signals"), "signals['data']", ndim=2)
    sfreq = float(_get(signals, "sfreq", "signals"))
    names = as_names(_get(signals, "channels", "signals"), data.shape[1], "signals['channels']")
    t0 = float(signals.get("t0", 0.0))
    unit = str(signals.get("unit", "µV"))
    t1 = t0 + (data.shape[0] - 1) / sfreq
    inside = {k: (max(a, t0), min(b, t1)) for k, (a, b) in (spans or {}).items() if b > t0 and a < t1}
    on = onset if onset is not None and t0 <= onset <= t1 else None
    off = offset if offset is not None and on is not None and offset <= t1 else None
    fig = plot_raw_traces(data, sfreq, names, t0=t0, onset=on, offset=off, soz=soz, spans=inside, unit=unit)
    what = (f"all {len(names)} channels as a heatmap, and the onset-zone channels as traces"
            if len(names) > HEATMAP_CHANNELS else "one trace per channel")
    return {"figure": _figure(fig, f"Raw signals from {t0:.1f} to {t1:.1f} s ({unit}, before preprocessing; "
                                   f"{what}). Dashed line: seizure onset; dotted: offset. Coloured bars: the "
                                   "windows of the pre-ictal (blue) and ictal (orange) models."),
            "info": [f"{data.shape[0]} samples at {sfreq:g} Hz" + (f" (decimated by {signals['decimation']} for "
                                                                 "display)" if signals.get("decimation", 1) > 1
                                                                 else "") + "."]}


def _predictability_text(summary: Mapping, dt) -> str | None:
    """The predictability horizon a steering summary carries, in words (None without one)."""
    h = summary.get("predictability_horizon")
    if h is None:
        return None
    sec = f" = {h * float(dt):.4g} s" if dt else ""
    hp = summary.get("predictability_horizon_persistence")
    vs_p = "" if hp is None else (f"; against persistence alone {'at least ' if summary.get('predictability_beyond_persistence') else ''}"
                                  f"{hp} steps" + (f" = {hp * float(dt):.4g} s" if dt else ""))
    more = "at least " if summary.get("predictability_beyond") else ""
    return (f"{more}{h} steps{sec} (free-run forecasts from the ends of its windows beat persistence and the "
            f"uncoupled model up to this lead{vs_p})")


def _steering_extras(sec: dict, item: Mapping, fit: dict | None) -> dict:
    """Units, the horizon in seconds, the model-quality warning and the collapsed channel table of a steering entry.

    ``item["dt"]`` (seconds per step) and ``item["units"]`` (e.g. ``"µV"``)
    are given for problems on recorded models; ``fit`` is the held-out verdict
    of the recording the models came from.
    """
    dt, unit = item.get("dt"), item.get("units")
    rows = []
    for label, value in sec["rows"]:
        if label == "horizon in seconds" and dt:
            continue  # said on the horizon row itself
        if label == "horizon T (steps)" and dt:
            T = int(float(value))
            value = f"{T} steps = {T * float(dt):.4g} s (one step = {float(dt) * 1e3:.4g} ms)"
        elif unit and label.startswith(("energy", "peak", "final error", "guaranteed bound")):
            label += f" ({unit}²)" if label.startswith("energy") else f" ({unit})"
        rows.append((label, value))
        if label == "horizon T (steps)":
            ph = _predictability_text(item.get("summary") or {}, dt)
            if ph:
                rows.append(("predictability horizon of the original network's model", ph))
    sec = dict(sec, rows=rows)
    warnings = list(sec.get("warnings") or ())
    if fit is not None and fit["level"] == "bad":
        names = {key: name for key, name, _ in SKILL_PREDICTORS}
        worst = [f"{names[key]} ({fit['key'][key]:.2f} × its held-out error)" for key in fit["key"]["loses_to"]
                 if key in ("persistence", "linear")]
        warnings.insert(0, "This problem is built on models that predict worse than " + " and ".join(worst)
                        + ": whatever the status says, the models' couplings are not supported by the data.")
    sec["warnings"] = group_warnings(warnings)
    chans = sec["channels"]
    failing = [c for c in chans if not (c["actuated"] and c["theorem1"] and c["alpha_steered"])]
    sec["collapse"] = len(chans) > COLLAPSE_ROWS
    sec["channels_shown"] = failing if sec["collapse"] else chans
    if sec["collapse"]:
        ok = len(chans) - len(failing)
        sec["channels_summary"] = (f"All {len(chans)} channels: actuated, coupling row realised (Theorem 1) and α "
                                   "steered (Theorem 2)." if not failing else
                                   f"{ok} of {len(chans)} channels: every condition holds; the {len(failing)} "
                                   "others are listed below.")
    if unit:
        sec["figure"] = dict(sec["figure"], caption=sec["figure"]["caption"] + f" States and inputs in {unit}"
                             + (f"; one step = {float(dt) * 1e3:.4g} ms." if dt else "."))
    sweep = (item.get("summary") or {}).get("horizon_sweep")
    if sweep:
        summ = item.get("summary") or {}
        ph = summ.get("predictability_horizon_seconds")
        sec["sweep_figure"] = _figure(
            plot_horizon_sweep(sweep, float(summ.get("tolerance", 1e-8)), ph),
            "The same problem steered over horizons of 0.1 to 10 s: the verified final error of the open-loop "
            "input and, where the original network needs one, of the feedback law"
            + (f"; dotted: the {ph:.3g} s up to which the original network's model predicts the recording "
               "better than persistence and the uncoupled model" if ph is not None else "")
            + ". Horizons skipped (too large for the sweep's budget) or failed are marked at the bottom.")
    sec["recording"] = item.get("recording")
    return sec


def _iqr(v) -> tuple:
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    return (float(np.percentile(v, 25)), float(np.percentile(v, 75))) if v.size else (np.nan, np.nan)


def _cohort_rows(blocks: list) -> list[dict]:
    """Per recording: the pre-ictal → ictal change of α and of A + diag α, with their spread over windows."""
    rows = []
    for b in blocks:
        nets, est = b.get("nets"), b.get("est_raw")
        if not nets or "pre" not in nets or "ictal" not in nets:
            continue
        r = {"name": b["name"], "n": int(nets["pre"]["alpha"].size)}
        E = {}
        for key in ("pre", "ictal"):
            m = nets[key]
            E[key] = (np.asarray(m["A_plus_diag_alpha"], float) if m.get("A_plus_diag_alpha") is not None
                      else m["A"] + np.diag(m["alpha"]))
            r[f"alpha_{key}"] = float(np.median(m["alpha"]))
            r[f"rho_{key}"] = float(np.max(np.abs(np.linalg.eigvals(E[key]))))
            w = np.asarray(m.get("windows") or [], int)
            spread_a = spread_r = (r[f"alpha_{key}"],) * 2
            if est is not None and w.size:
                a = np.asarray(est["alpha"], float)[w]
                q = est.get("quality")
                if q is not None:
                    a = np.where(np.asarray(q)[w] != 0, np.nan, a)
                per_window = np.array([np.median(x[np.isfinite(x)]) if np.isfinite(x).any() else np.nan for x in a])
                spread_a = _iqr(per_window) if np.isfinite(per_window).any() else spread_a
                if est.get("reed_radius") is not None:
                    spread_r = _iqr(np.asarray(est["reed_radius"], float)[w])
            r[f"alpha_{key}_iqr"], r[f"rho_{key}_iqr"] = spread_a, spread_r
            r[f"windows_{key}"] = int(w.size)
        d = nets["ictal"]["alpha"] - nets["pre"]["alpha"]
        r["dalpha_median"], r["dalpha_range"] = float(np.median(d)), (float(d.min()), float(d.max()))
        r["dalpha_up"] = int(np.count_nonzero(d > 0))
        r["drho"] = r["rho_ictal"] - r["rho_pre"]
        exact = _TESTS["long_memory_argument_principle"][0]
        for key in ("pre", "ictal"):
            v = [row["stable"] for row in b.get("stability_rows") or () if row["test"] == exact
                 and row["model"] == _MODEL_LABELS[key]]
            r[f"stable_{key}"] = v[0] if v else None
        r["dE_rel"] = float(np.linalg.norm(E["ictal"] - E["pre"]) / max(np.linalg.norm(E["pre"]), 1e-300))
        rows.append(r)
    return rows


def _cohort_section(blocks: list, steer=(), onset_zone=None) -> dict | None:
    """The cross-recording section: the paired pre-ictal → ictal table, the exact stability verdicts and the
    steering statuses per recording, and the onset-zone statistics across recordings when given."""
    rows = _cohort_rows(blocks)
    oz = _cohort_onset_zone(onset_zone) if onset_zone else None
    if len(rows) < 2:
        return {"head": None, "rows": [], "verdict": [], "figure": None, "onset_zone": oz} if oz else None

    def iq(v):
        return "—" if not np.all(np.isfinite(v)) else f"[{v[0]:.3g}, {v[1]:.3g}]"

    def verdict(v):
        return "—" if v is None else ("stable" if v else "unstable")

    statuses = {}
    for sct in steer or ():
        if sct.get("recording") is not None:
            statuses.setdefault(sct["recording"], []).append(f"{sct['name']}: {sct['status']}")
    head = ["recording", "channels", "median α pre-ictal [IQR over windows]", "median α ictal [IQR]",
            "Δα per channel: median (range)", "channels where α rises", "ρ(A + diag α) pre-ictal [IQR]",
            "ρ ictal [IQR]", "Δρ", "‖ΔE‖_F / ‖E_pre‖_F (E = A + diag α)",
            "exact stability test: pre-ictal / ictal", "steering"]
    table = [[r["name"], str(r["n"]), f"{r['alpha_pre']:.3g} {iq(r['alpha_pre_iqr'])}",
              f"{r['alpha_ictal']:.3g} {iq(r['alpha_ictal_iqr'])}",
              f"{r['dalpha_median']:+.3g} ({r['dalpha_range'][0]:+.3g} … {r['dalpha_range'][1]:+.3g})",
              f"{r['dalpha_up']} of {r['n']}", f"{r['rho_pre']:.3g} {iq(r['rho_pre_iqr'])}",
              f"{r['rho_ictal']:.3g} {iq(r['rho_ictal_iqr'])}", f"{r['drho']:+.3g}", f"{r['dE_rel']:.3g}",
              f"{verdict(r.get('stable_pre'))} / {verdict(r.get('stable_ictal'))}",
              "; ".join(statuses.get(r["name"], [])) or "—"]
             for r in rows]
    N = len(rows)
    da = np.array([r["dalpha_median"] for r in rows])
    dr = np.array([r["drho"] for r in rows])
    de = np.array([r["dE_rel"] for r in rows])
    table.append([f"across {N} recordings", "", "", "", f"median {np.median(da):+.3g} ({da.min():+.3g} … "
                  f"{da.max():+.3g})", f"median α rises in {int(np.count_nonzero(da > 0))} of {N}", "", "",
                  f"median {np.median(dr):+.3g} ({dr.min():+.3g} … {dr.max():+.3g})",
                  f"median {np.median(de):.3g} ({de.min():.3g} … {de.max():.3g})",
                  f"ictal model unstable in {sum(r.get('stable_ictal') is False for r in rows)} of {N}", ""])
    verdicts = [f"Median α over channels rises from the pre-ictal to the ictal model in {int(np.count_nonzero(da > 0))} "
               f"of {N} recordings; the one-step spectral radius ρ(A + diag α) rises in "
               f"{int(np.count_nonzero(dr > 0))} of {N}.",
               "Each recording's models are medians over their windows; the interquartile ranges over those "
               "windows show how much a single window could differ. A change smaller than that spread is "
               "not a finding. Channels differ between patients, so only channel-free summaries are paired."]
    fig = _figure(plot_cohort_changes(rows), "Paired pre-ictal vs ictal summaries, one line per recording: "
                  "the median α over channels (left) and the spectral radius of A + diag α (right), with the "
                  "interquartile range over each model's windows.")
    return {"head": head, "rows": table, "verdict": verdicts, "figure": fig, "onset_zone": oz}


def _cohort_onset_zone(stats: Mapping) -> dict:
    """The onset-zone statistics across recordings: sentences, the forest plot and the table (exploratory)."""
    items = list(stats.values())
    sentences = []
    for st in items:
        N = len(st.recordings)
        ival = (f" (95 % interval over recordings {st.mean_auc_low:.2f} … {st.mean_auc_high:.2f})"
                if np.isfinite(st.mean_auc_low) else "")
        sentences.append(f"{st.metric}: the mean AUC over {N} recordings is {st.mean_auc:.2f}{ival}; "
                         f"permuting the onset-zone labels within each recording gives p = {st.p_value:.2g} "
                         f"({st.n_permutations} permutations)"
                         + (f"; left out: {', '.join(f'{k} ({v})' for k, v in st.skipped.items())}"
                            if st.skipped else "") + ".")
    head = ["metric", "recording", "onset-zone + other electrodes", "AUC [95 % interval]", "Hedges' g",
            "p (permutation)"]
    rows = []
    for st in items:
        for r in st.recordings.to_dict("records"):
            rows.append([st.metric, r["recording"], f"{r['n_onset']} + {r['n_other']}",
                         f"{r['auc']:.2f} [{r['auc_low']:.2f}, {r['auc_high']:.2f}]",
                         "—" if not np.isfinite(r["hedges_g"]) else f"{r['hedges_g']:+.2f}",
                         f"{r['p_value']:.2g} (within the recording)"])
        ival = (f"[{st.mean_auc_low:.2f}, {st.mean_auc_high:.2f}]" if np.isfinite(st.mean_auc_low) else "[—]")
        rows.append([st.metric, "mean over recordings", "", f"{st.mean_auc:.2f} {ival}", "",
                     f"{st.p_value:.2g} (labels permuted within each recording)"])
    fig = _figure(plot_onset_zone_forest(items),
                  "Onset-zone AUC per recording with Newcombe's 95 % interval (square area grows with the "
                  "electrodes) and the mean over recordings (diamond: its t interval); AUC 0.5 is no difference.")
    return {"sentences": sentences, "note": items[0].note, "head": head, "rows": rows, "figure": fig}


def _recording_blocks(item: Mapping, *, prefix: str = "") -> dict:
    """Every section of one recording: ``{"sections": [...], "fit", "channels", "nets", ...}``."""
    recording, estimates = item.get("recording"), item.get("estimates")
    models, sensitivity, signals = item.get("models"), item.get("sensitivity"), item.get("signals")
    control = item.get("control")
    rec = _recording_section(recording) if recording is not None else None
    onset = offset = sfreq = None
    channels = None
    soz = ()
    if recording is not None:
        soz = tuple(recording.get("soz_channels") or ())
        onset, offset, sfreq = recording.get("onset"), recording.get("offset"), recording.get("sfreq")
        channels = as_names(recording["channels"]) if "channels" in recording else None
    spans, windows = _spans(models), _model_windows(models)
    est = stab_fig = fit = None
    limit_items: list[str] = []
    if estimates is not None:
        if not isinstance(estimates, Mapping):
            raise ValueError("estimates must be a dict (e.g. the contents of estimates.npz)")
        onset = estimates.get("onset", onset) if onset is None else onset
        offset = estimates.get("offset", offset) if offset is None else offset
        soz = soz or tuple(estimates.get("soz_channels") or ())
        est, stab_fig, channels, limit_items = _estimates_section(estimates, onset, offset, sfreq, soz, spans,
                                                                  windows)
        fit = est["fit"]
    raw = _raw_section(signals, onset, offset, set(soz), spans) if signals is not None else None
    if sfreq is None and estimates is not None and estimates.get("sfreq") is not None:
        sfreq = float(np.asarray(estimates["sfreq"]))  # growth rates in seconds need the sampling rate
    mod = _models_section(models, channels, soz, sfreq) if models is not None else None
    sens = _sensitivity_section(sensitivity, channels) if sensitivity else None
    stability = None
    if mod is not None or stab_fig is not None:
        stability = {"rows": mod["stability"] if mod else [], "notes": mod["stability_notes"] if mod else [],
                     "figure": stab_fig}
    ctrl = _control_section(control, soz, onset, offset) if control else None
    sections = []
    for key, data in (("recording", rec), ("raw", raw), ("alpha", est), ("models", mod),
                      ("sensitivity", sens), ("stability", stability), ("control", ctrl)):
        if data:
            heading = _HEADINGS[key] + (" and the seizure" if key == "alpha" and onset is not None else "")
            sections.append({"key": key, "id": f"{prefix}{key}", "heading": heading, "data": data})
    return {"sections": sections, "fit": fit, "channels": channels, "limits": limit_items,
            "rec_warnings": list((recording or {}).get("warnings") or ()) if isinstance(recording, Mapping) else [],
            "nets": mod["nets"] if mod else None, "stability_rows": mod["stability"] if mod else [],
            "est_raw": estimates, "sfreq": sfreq,
            "shown": bool(est or mod or ctrl)}


# --------------------------------------------------------------------------- public API
def build_report(out_html, *, title: str, recording=None, estimates=None, models=None, steering=None,
                 limits=None, figures=None, pdf: bool = False, sensitivity=None, signals=None,
                 recordings=None, control=None, failures=None, cohort_onset_zone=None) -> Path:
    """Write a self-contained HTML report (and optionally ``<stem>.pdf``).

    Every section is optional and rendered only when its input is given (and
    applies: "… and the seizure" only with an onset, the raw-trace figure
    only with ``signals``, the cross-recording summary only with two or more
    recordings that have pre-ictal and ictal models).  The first screen says
    how well the models predict held-out data (relative to persistence and
    VAR(1)) and how each steering problem ended, before any section.  Long
    per-channel tables (more than :data:`COLLAPSE_ROWS` channels) show a
    summary and the exceptions, the full table folded below.

    Units (:data:`UNITS_TEXT`): signals and states in µV, inputs in µV per
    step, energies in µV², times in s; horizons in steps and seconds.

    Parameters
    ----------
    out_html : path-like
        Output file, written atomically.
    title : str
        Page title.
    recording : dict, optional
        Safe summary of the recording.  Only :data:`RECORDING_FIELDS` are
        rendered: ``file`` (only its name is shown), ``format``, ``sfreq``,
        ``n_samples``, ``duration``, ``channels``, ``bad_channels`` (dict
        name → reason, or list of names / ``{"name", "reason"}`` dicts),
        ``preprocessing`` (list of dicts with ``name`` plus parameters, or
        strings), ``onset``/``offset`` (s) and ``onset_source``.
    estimates : dict, optional
        ``estimates.npz`` contents: ``t_start``, ``t_stop`` (W,), ``alpha``
        (W, n), ``channels``; optional ``A``, ``sfreq``, ``r2`` (W,) or (W, n),
        ``alpha_ci`` (W, n, 2), and ``reed_radius``/``long_memory_unstable``
        (W,) for a stability-over-time figure; ``quality`` (W, n) bitmask,
        ``alpha_modes`` (W, n, M), ``alpha_ambiguous`` (W, n),
        ``r2_channels`` (W, n), ``rel_err_persistence`` and ``rel_err_var1``
        (W,), ``rel_err_persistence_channels`` (W, n) and ``soz_channels``
        for the flags (flagged windows drawn hollow, left out of the medians),
        the held-out verdict and the onset-zone marks.
    models : dict, optional
        ``{"pre": {"alpha", "A", "t"}, "ictal": {...}, "stability": {"pre":
        [StabilityReport.as_dict(), ...], "ictal": [...]}}``; with
        ``t_start``/``t_stop`` and ``windows`` the model windows are marked in
        the figures and scope the held-out verdict.  Without ``"stability"``
        both tests of :mod:`ecogsteer.core.model` are computed.
    steering : list of dict, optional
        One per problem: ``name``, ``arrays`` (``steering.npz`` contents),
        ``summary`` (``summary.json`` dict), optional ``channels``,
        ``warnings``, ``recording`` (the name of the recording its models
        came from), ``dt`` (seconds per step) and ``units`` (e.g. ``"µV"``).
    limits : list of str or False, optional
        Extra caveats appended to the standard ones.  The "limits" section is
        rendered whenever estimates, models or steering are shown, unless
        ``limits=False``.
    figures : dict of str -> Figure or PNG bytes, optional
        Further figures (caption → figure), e.g. the paper figures.
    sensitivity : list of dict, optional
        Rows of :func:`ecogsteer.pipeline.estimate.sensitivity_of_change`.
    signals : dict, optional
        Raw signals around the onset: ``data`` (K, n) in µV, ``sfreq``,
        ``channels``, ``t0`` (s of the first sample).
    control : dict, optional
        Network control (:func:`ecogsteer.pipeline.control.control_report_data`): per-electrode
        controllability with the onset zone marked, the onset-zone AUC and permutation p-value
        (exploratory), the actuator set against k and the channels × time map.
    recordings : list of dict, optional
        A cohort: one dict per recording with ``name`` and any of
        ``recording``, ``estimates``, ``models``, ``sensitivity``,
        ``signals``, ``control`` (as above).  Each recording gets its own section, and a
        cross-recording summary pairs the pre-ictal and ictal models.  Do not
        combine with the single-recording arguments.
    failures : dict, optional
        The recordings of a cohort that could not be analysed: ``{"rows": [...],
        "total": N}``, each row with ``recording``, ``file``, ``stage``,
        ``reason`` and ``error`` (the exception type), as in ``run.json``;
        ``total`` counts every recording of the run.  Rendered as the first
        section, "Recordings that failed", and one line of "At a glance".
    cohort_onset_zone : dict of str -> CohortOnsetZoneStats, optional
        The onset zone against the other electrodes across a cohort's recordings
        (:func:`ecogsteer.pipeline.control.cohort_onset_zone`): sentences, a forest plot
        and a table in the cross-recording section, labelled exploratory.
    pdf : bool
        Also print the page to ``out_html.with_suffix(".pdf")`` with the
        system Chromium (see :func:`html_to_pdf`); Chromium is looked up
        first, so without it nothing is written.

    Returns
    -------
    Path
        The HTML file.

    Examples
    --------
    >>> import numpy as np, tempfile, pathlib
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "report.html"
    >>> est = {"t_start": np.arange(4.0), "t_stop": np.arange(4.0) + 1, "alpha": np.full((4, 2), 0.5),
    ...        "channels": ["G1", "G2"], "rel_err_persistence": np.full(4, 1.8)}
    >>> html = build_report(out, title="demo", estimates=est).read_text()
    >>> "worse than persistence" in html
    True
    """
    out_html = Path(out_html)
    if pdf:
        find_chromium()  # before anything is written: no HTML without its PDF
    single = {"recording": recording, "estimates": estimates, "models": models, "sensitivity": sensitivity,
              "signals": signals, "control": control}
    if recordings is not None:
        if any(v is not None for v in single.values()):
            raise ValueError("give either recordings=[...] (a cohort) or recording/estimates/models/"
                             "sensitivity/signals/control (one recording), not both")
        if not isinstance(recordings, (list, tuple)) or not all(isinstance(r, Mapping) for r in recordings):
            raise ValueError("recordings must be a list of dicts, one per recording")
        names = [str(_get(r, "name", f"recordings[{i}]")) for i, r in enumerate(recordings)]
        if len(set(names)) != len(names):
            raise ValueError(f"recordings must have distinct names, got {names}")
        items = list(recordings)
    else:
        items = [dict(single, name=None)] if any(v is not None for v in single.values()) else []
    cohort = len(items) > 1
    blocks = []
    for it in items:
        prefix = f"{_slug(it['name'])}-" if cohort else ""
        b = _recording_blocks(it, prefix=prefix)
        b["name"] = it.get("name")
        b["id"] = f"rec-{_slug(it['name'])}" if cohort else None
        blocks.append(b)
    by_name = {b["name"]: b for b in blocks}
    steer = []
    for it in steering or ():
        b = by_name.get(it.get("recording")) if isinstance(it, Mapping) else None
        b = b if b is not None else (blocks[0] if len(blocks) == 1 else None)
        sec = _steering_section(it, b["channels"] if b else None, b["sfreq"] if b else None)
        steer.append(_steering_extras(sec, it, b["fit"] if b else None))
    cohort_sec = _cohort_section(blocks, steer, cohort_onset_zone) if cohort else None
    limit_items = [x for b in blocks for x in b["limits"]]
    if cohort:
        limit_items = list(dict.fromkeys(limit_items))
    shown_any = any(b["shown"] for b in blocks) or bool(steer)
    if limits is False or not shown_any:
        lim = list(limits) if limits not in (None, False) else []
    else:
        lim = _STANDARD_LIMITS[:1] + limit_items + _STANDARD_LIMITS[1:] + [str(s) for s in (limits or [])]
    figs = [_figure(f, str(caption)) for caption, f in (figures or {}).items()]
    # the first screen: the recordings that failed, model quality, then how each steering problem ended
    findings = []
    fail_sec = _failures_section(failures) if failures and _get(failures, "rows", "failures") else None
    if fail_sec is not None:
        named = ", ".join(f"{r[0]} ({r[2]})" for r in fail_sec["rows"])
        findings.append({"level": "bad", "text": f"{len(fail_sec['rows'])} of {int(failures['total'])} recordings "
                         f"could not be analysed and are not in this report: {named}. See “Recordings that "
                         "failed”."})
    for b in blocks:
        for w in (b.get("rec_warnings") or ()):
            findings.append({"level": "warn", "text": (f"Recording {b['name']}: " if b["name"] else "The recording: ")
                             + (f"the file is {w}" if str(w).startswith("truncated") else str(w)) + "."})
    for b in blocks:
        if b["fit"] is not None:
            findings.append({"level": b["fit"]["level"], "text": _fit_sentence(b["fit"], b["name"] or "")})
    for sct in steer:
        level = sct["level"]
        b = by_name.get(sct.get("recording")) or (blocks[0] if len(blocks) == 1 else None)
        caveat = ""
        if b is not None and b["fit"] is not None and b["fit"]["level"] == "bad":
            caveat = " — on models that predict worse than " + " and ".join(
                {"persistence": "persistence", "linear": "linear extrapolation"}[key]
                for key in b["fit"]["key"]["loses_to"] if key in ("persistence", "linear"))
            level = "bad" if level == "bad" else "warn"
        summ = next((it.get("summary") or {} for it in steering or () if isinstance(it, Mapping)
                     and it.get("name") == sct["name"]), {})
        ph, T = summ.get("predictability_horizon"), summ.get("horizon")
        text = f"Steering “{sct['name']}”: {sct['headline']}{caveat}"
        if ph is not None and T is not None and int(T) > int(ph) and not summ.get("predictability_beyond"):
            secs = summ.get("predictability_horizon_seconds")
            text = (text.rstrip(". ") + f". Its horizon, {int(T)} steps, lies beyond the {int(ph)} steps"
                    + (f" ({secs:.3g} s)" if secs is not None else "")
                    + " up to which its model predicts the recording better than persistence and the uncoupled "
                      "model.")
            level = "bad" if level == "bad" else "warn"
        findings.append({"level": level, "text": text})
    # sections, numbered in order ("Additional figures" unnumbered)
    top = []
    if fail_sec is not None:
        top.append({"key": "failures", "id": "failures", "heading": _HEADINGS["failures"], "data": fail_sec})
    if cohort:
        for b in blocks:
            top.append({"key": "recording_group", "id": b["id"], "heading": f"Recording {b['name']}",
                        "children": b["sections"]})
    elif blocks:
        top += blocks[0]["sections"]
    for key, data in (("cohort", cohort_sec), ("steering", steer), ("limits", lim), ("figures", figs)):
        if data:
            top.append({"key": key, "id": key, "heading": _HEADINGS[key], "data": data})
    k = 0
    for sec in top:
        if sec["key"] != "figures":
            k += 1
            sec["heading"] = f"{k}. {sec['heading']}"
            for j, ch in enumerate(sec.get("children") or (), 1):
                ch["heading"] = f"{k}.{j} {ch['heading']}"
    html = _environment().get_template(_TEMPLATE_NAME).render(
        title=str(title), version=__version__, sections=top, findings=findings,
        generated=_dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"))
    atomic_write_text(out_html, html)
    if pdf:
        html_to_pdf(out_html, out_html.with_suffix(".pdf"))
    return out_html


def find_chromium() -> str:
    """Path of the system Chromium, or a ``RuntimeError`` saying how to install it.

    The environment variable ``CHROMIUM`` (a path or a command name) wins;
    otherwise ``chromium``, ``chromium-browser``, ``google-chrome`` and
    ``google-chrome-stable`` are looked up on ``PATH``.
    """
    names = [os.environ["CHROMIUM"]] if os.environ.get("CHROMIUM") else []
    for name in (*names, "chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        found = shutil.which(name)
        if found:
            return found
    raise RuntimeError("Chromium is needed to print the report to PDF but was not found; "
                       "install it with `apt-get install chromium` (Debian/Ubuntu) or set CHROMIUM=/path/to/chromium.")


def html_to_pdf(html, pdf, *, timeout: float = 120.0) -> Path:
    """Print a local HTML file to PDF with headless Chromium, atomically.

    Runs ``chromium --headless --no-sandbox --disable-gpu --no-first-run
    --disable-background-networking --print-to-pdf=… file://…`` with a
    throw-away profile, checks that the result is a PDF, and moves it into
    place through :func:`ecogsteer.atomic.atomic_write_bytes`.
    """
    html, pdf = Path(html).resolve(), Path(pdf)
    if not html.is_file():
        raise FileNotFoundError(f"no HTML file to print: {html}")
    exe = find_chromium()
    with tempfile.TemporaryDirectory(prefix="ecogsteer-pdf-") as tmp:
        out = Path(tmp) / "report.pdf"
        cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--disable-extensions", "--no-pdf-header-footer", f"--user-data-dir={Path(tmp) / 'profile'}",
               f"--print-to-pdf={out}", html.as_uri()]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                                  env={**os.environ, "HOME": tmp})
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"Chromium did not print {html.name} within {timeout:.0f} s") from None
        data = out.read_bytes() if out.exists() else b""
        if proc.returncode != 0 or not data.startswith(b"%PDF"):
            tail = "\n".join(proc.stderr.strip().splitlines()[-5:])
            raise RuntimeError(f"Chromium failed to print {html.name} to PDF (exit code {proc.returncode}):\n{tail}")
    return atomic_write_bytes(pdf, data)
