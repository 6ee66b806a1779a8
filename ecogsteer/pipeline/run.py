"""Running a pipeline: every stage from data to steering, report and Rerun log.

:func:`run_pipeline` executes a validated :class:`~ecogsteer.pipeline.schema.Pipeline`:

1. **data** — read each recording (or simulate one from the paper's models and
   write it as FIF, so the demo goes through the real reader);
2. **estimate** — fit one DTLFON per window; windows are processed in chunks,
   serially or on Dask distributed (a ``LocalCluster``, or ``--scheduler``),
   and every chunk is cached on disk, so an interrupted or repeated run skips
   finished chunks and gives identical results;
3. **select** pre-ictal and ictal models around the onset;
4. **steer** every ``[[steer]]`` problem and **verify** it by a full-memory
   simulation of the original network (done inside :func:`~ecogsteer.core.design.steer`);
5. **log** to Rerun and **report** (self-contained HTML, optional PDF).

Outputs (``DIR``): ``estimates.npz``/``windows.csv``/``estimation.json`` per
recording (``DIR/<recording>/…`` for cohorts), ``steering.npz``/``summary.json``
(``DIR/<name>/…`` when there are several problems), ``report.html``,
``recording.rrd``, ``run.json`` and ``manifest.json`` (the result set, written last).

Reliability: the run holds a lock on ``DIR`` (a second run on the same folder
is refused); its outputs are staged and published as one result set with
``manifest.json`` written last (:mod:`ecogsteer.atomic`); every name that
becomes a folder is checked (:func:`ecogsteer.safety.check_name`) and every
path confined under ``DIR``; sizes are estimated before the work starts.
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..atomic import ResultSet, atomic_write_json, output_lock
from ..errors import LimitError
from .schema import Pipeline, PipelineError, load_pipeline, recording_name
from ..safety import check_memory, check_name, confine, escape_controls, steering_memory
from ..units import STEERING_UNITS, from_volts
from ..viz import group_warnings

log = logging.getLogger("ecogsteer.run")

__all__ = ["run_pipeline", "run_from_args", "EXIT_FAILED_RECORDINGS", "FAILURE_STAGES"]

#: Exit status of ``ecogsteer run`` when the run completed but some recordings of the cohort failed (their
#: rows are in ``run.json`` ``failures``); distinct from 2 (invalid input, nothing run) and 1 (internal error).
EXIT_FAILED_RECORDINGS = 3


@dataclass
class _Stage:
    name: str
    seconds: float
    detail: str = ""


@contextmanager
def _stage(stages: list, name: str, detail: str = ""):
    """Log a stage and record how long it took."""
    log.info("stage %s%s", name, f": {detail}" if detail else "")
    t = time.perf_counter()
    try:
        yield
    finally:
        stages.append(_Stage(name, time.perf_counter() - t, detail))


# --------------------------------------------------------------------------- failures

#: The stages a recording of a cohort can fail in (the ``stage`` of a row of ``run.json`` ``failures``).
FAILURE_STAGES = ("data", "select", "estimate", "control", "steer")


class _Guard:
    """The stage a guarded block of one recording is in (:meth:`_Failures.guard`); the block may advance it."""

    def __init__(self, stage: str):
        self.stage = stage


class _Failures:
    """The recordings of a cohort that could not be analysed, one row each.

    With ``keep_going`` (a cohort without ``--fail-fast``), an exception in a
    block guarded by :meth:`guard` makes the recording a row of the table —
    its name, file, stage, one-line reason and the exception's type — and
    calls ``drop(name)``, which removes whatever the recording had staged;
    the run goes on with the others.  Without it, the exception propagates
    (the behaviour of a single recording, and of ``--fail-fast``).
    """

    def __init__(self, keep_going: bool, files: dict, drop=None, staging: tuple | None = None):
        self.keep_going = keep_going
        self.files = dict(files)  # recording name -> its file name (or dataset)
        self.staging = staging  # (staging folder, output folder): a reason names the file as it would be published
        self.rows: list[dict] = []
        self.drop = drop
        self._internal: set[str] = set()  # recordings that failed on an unexpected exception (a bug)

    def failed(self, name) -> bool:
        return any(r["recording"] == name for r in self.rows)

    @contextmanager
    def guard(self, name: str, stage: str):
        g = _Guard(stage)
        try:
            yield g
        except Exception as exc:  # KeyboardInterrupt and SIGTERM (BaseException) still stop the run
            if not self.keep_going:
                raise
            self.record(name, g.stage, exc)

    def record(self, name: str, stage: str, exc: BaseException) -> dict:
        from ..safety import terminal_line

        reason = str(exc) or type(exc).__name__
        if self.staging is not None:
            reason = reason.replace(*self.staging)
        reason = terminal_line(reason)
        row = {"recording": name, "file": self.files.get(name, name), "stage": stage, "reason": reason,
               "error": type(exc).__name__}
        self.rows.append(row)
        if not isinstance(exc, (ValueError, OSError, MemoryError)):
            self._internal.add(name)
        log.error("recording %s failed in the %s stage (%s): %s", name, stage, row["error"], reason)
        log.debug("recording %s: the traceback", name, exc_info=exc)
        if self.drop is not None:
            self.drop(name)
        return row

    def in_order(self, names) -> list[dict]:
        """The rows in the order of ``names`` (the pipeline file's), whatever stage each failed in."""
        order = {n: i for i, n in enumerate(names)}
        return sorted(self.rows, key=lambda r: order.get(r["recording"], len(order)))

    def none_left(self, n_total: int) -> Exception:
        """The error of a cohort none of whose recordings could be analysed (nothing is published): invalid
        input (exit status 2) unless a recording failed on an unexpected exception (status 1)."""
        rows = "; ".join(f"{r['recording']} ({r['stage']}: {r['reason']})" for r in self.rows)
        msg = (f"none of the {n_total} recordings could be analysed, nothing was published (the previous outputs, "
               f"if any, are unchanged): {rows}")
        return RuntimeError(msg) if self._internal else PipelineError(msg)


def _summary_line(n_total: int, failures: list) -> str:
    """``10 of 12 recordings analysed; 2 failed (see run.json)``."""
    k = len(failures)
    word = "recording" if n_total == 1 else "recordings"
    return f"{n_total - k} of {n_total} {word} analysed" + (f"; {k} failed (see run.json)" if k else "")


# --------------------------------------------------------------------------- data


def _simulate_recording(spec, out: Path):
    """Simulate the demo recording from the (stabilised) HUP64 models; write it as FIF."""
    import mne

    from ..core.model import DTLFON
    from ..datasets.paper import HUP64
    from ..datasets.synthetic import simulate_seizure, stabilised

    pre, s_pre = stabilised(DTLFON(HUP64["alpha"], HUP64["A"]))
    ictal, s_ict = stabilised(DTLFON(HUP64["alpha_d"], HUP64["A_d"]))
    data, onset = simulate_seizure(pre, ictal, pre_seconds=spec.pre_seconds, ictal_seconds=spec.ictal_seconds,
                                   sfreq=spec.sfreq, noise=spec.noise, seed=spec.seed)
    names = [f"HUP64-{i + 1}" for i in range(data.shape[1])]
    raw = mne.io.RawArray(data.T, mne.create_info(names, spec.sfreq, "ecog"), verbose="error")
    raw.set_annotations(mne.Annotations([onset], [spec.ictal_seconds], ["seizure onset"]))
    path = out / "simulated_raw.fif"
    tmp = out / f".simulated-{os.getpid()}-{os.urandom(6).hex()}_raw.fif"  # unique temporary name
    try:
        raw.save(tmp, overwrite=True, verbose="error")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    truth = {"pre": {"alpha": pre.alpha, "A": pre.A, "diagonal_shift": s_pre},
             "ictal": {"alpha": ictal.alpha, "A": ictal.A, "diagonal_shift": s_ict}, "onset": onset}
    return path, truth


def _read(p: Pipeline, spec):
    from ..io.recording import read_recording

    if spec.dataset is not None:
        from ..datasets import fetch

        path = fetch(spec.dataset)
    else:
        path = p.resolve(spec.path)
    return read_recording(path, channels=spec.channels, n_channels=spec.n_channels,
                          onset=spec.onset, offset=spec.offset, sfreq=spec.sfreq,
                          keep_identifiers=p.output.keep_identifiers, soz=spec.soz,
                          allow_external=spec.allow_external)


def _truncation_hint(rec) -> str:
    """``"; the file is truncated (…): …"`` for an error about a mark that a truncated recording lacks."""
    cut = next((w for w in rec.warnings if w.startswith("truncated")), None)
    return "" if cut is None else (f"; the file is truncated ({cut.split(': ', 1)[-1]}): a mark in its missing "
                                   "part is lost")


def _preprocessing(spec):
    """A :class:`~ecogsteer.preprocessing.preprocess.Preprocessing` from a pipeline ``[preprocess]`` table."""
    from ..preprocessing.preprocess import Preprocessing

    return Preprocessing(notch=spec.notch, l_freq=spec.l_freq, h_freq=spec.h_freq, car=spec.car,
                         resample_to=spec.resample, detect_bads=spec.detect_bads, demean=spec.demean,
                         drop_extreme=spec.drop_extreme, keep_soz=spec.keep_soz)


#: What run.json keeps of a model's predictability (the per-lead curves are in the report).
_PREDICTABILITY_KEYS = ("horizon", "horizon_seconds", "beyond", "horizon_persistence", "horizon_persistence_seconds",
                        "beyond_persistence", "max_lead", "windows")


def _estimate_recordings(p: Pipeline, recordings, out: Path, *, parallel, scheduler, workers, progress,
                         use_cache, rerun=None, stage_dir: Path | None = None, spill_dir=None, cohort=None,
                         failures: _Failures | None = None) -> dict:
    """The estimate and select stages, for every recording.

    Returns ``{name: {"run", "recording", "estimates", "selected"}}``; writes
    ``estimates.npz``, ``windows.csv`` and ``estimation.json`` to ``stage_dir``
    (one recording) or ``stage_dir/<name>/`` (a ``cohort``, default: more than
    one recording); the cache lives in ``out/.cache/<name>/`` (``…/sensitivity/`` for the variants).  With
    ``spill_dir``, the large arrays of every recording's result are memory
    maps of files there (valid while it exists).  With ``failures``, a
    recording that fails is a row of that table (:class:`_Failures`) and
    has no entry in the result.
    """
    results = {}
    cohort = len(recordings) > 1 if cohort is None else cohort
    failures = failures or _Failures(False, {})
    stage_dir = out if stage_dir is None else stage_dir
    for name, spec, rec in list(recordings):  # (a failure's drop removes it from the list)
        with failures.guard(name, "estimate") as g:
            results[name] = _estimate_one(p, name, spec, rec, out, g, parallel=parallel, scheduler=scheduler,
                                          workers=workers, progress=progress, use_cache=use_cache, rerun=rerun,
                                          folder=confine(stage_dir, name) if cohort else stage_dir,
                                          stage_dir=stage_dir, spill_dir=spill_dir)
    return results


def _estimate_one(p: Pipeline, name, spec, rec, out: Path, g: _Guard, *, parallel, scheduler, workers, progress,
                  use_cache, rerun, folder: Path, stage_dir: Path, spill_dir) -> dict:
    """The estimate and select stages of one recording (see :func:`_estimate_recordings`), its outputs in
    ``folder``; ``g.stage`` follows the stage it is in."""
    from ..estimation.selection import EDGE_SUPPORT_RULE, select_models
    from ..viz import rerun as rrv
    from .estimate import (estimate_recording, predictability, quality_summary, sensitivity_of_change, skill_summary,
                           write_estimates)

    e, sel = p.estimate, p.select
    pre, ictal = sel.at("pre"), sel.at("ictal")
    fit = dict(memory=e.memory, alpha_max=e.alpha_max, unknown_inputs=e.unknown_inputs, lam=e.lam,
               lam_scale=e.lam_scale, ci=e.ci, thresholds=e.thresholds, coupling=e.coupling)
    result = estimate_recording(
        rec, window=p.windows.length, step=p.windows.step, history=p.windows.history,
        preprocessing=_preprocessing(p.preprocess), t_min=spec.t_min, t_max=spec.t_max,
        estimator=e.estimator, progress=progress, parallel=parallel, scheduler=scheduler, workers=workers,
        cache_dir=confine(out, ".cache", name) if use_cache else None, chunk_windows=p.cohort.chunk_windows,
        spill_dir=spill_dir, **fit)
    files = write_estimates(folder, result)
    selected = sensitivity = None
    if result.onset is not None:
        g.stage = "select"
        selected = {}
        for key, m in zip(("pre", "ictal"), select_models(result, pre=pre, ictal=ictal, how=sel.how)):
            for w in group_warnings(m.warnings):
                log.warning("%s: %s", name, w)
            selected[key] = {"alpha": m.alpha, "A": m.A, "t": float(np.mean(m.relative)),
                             "relative": m.relative, "how": m.how, "description": m.description,
                             "t_start": m.t_start, "t_stop": m.t_stop, "windows": list(m.windows),
                             "state": from_volts(m.x_end, STEERING_UNITS),  # ecogsteer.units
                             "channels": list(result.channels), "A_plus_diag_alpha": m.A_plus_diag_alpha,
                             "lag2_weight": m.lag2_weight, "alpha_spread": m.alpha_spread,
                             "n_used": m.n_used, "flagged": m.flagged, "ambiguous": m.ambiguous,
                             "warnings": list(m.warnings), "sfreq": result.sfreq,
                             "edge_support": m.edge_support, "supported_edges": m.supported_edges,
                             "n_supported_edges": m.n_supported_edges}
        g.stage = "estimate"
        if p.sensitivity.enabled:
            sensitivity = sensitivity_of_change(
                rec, window=p.windows.length, step=p.windows.step, history=p.windows.history,
                estimator=e.estimator, preprocessing=_preprocessing(p.preprocess), pre=pre, ictal=ictal,
                how=sel.how, estimators=p.sensitivity.estimators, bands=p.sensitivity.bands,
                windows=p.sensitivity.windows, base=result, onset=result.onset, offset=result.offset,
                **{k: v for k, v in fit.items() if k != "thresholds"}, holdout=0.2,
                # the variants' window fits are cached too: a re-run refits none of them
                cache_dir=confine(out, ".cache", name, "sensitivity") if use_cache else None)
    if selected:  # multi-step skill of the models' windows, up to the longest steering horizon
        H = max([sp.steps(result.sfreq) for sp in p.steer if sp.source == "selected"] or [int(round(result.sfreq))])
        curves = predictability(rec, result, {k: m["windows"] for k, m in selected.items()}, H,
                                preprocessing=_preprocessing(p.preprocess))
        for key, m in selected.items():
            m["predictability"] = curves[key]
    root = rrv._root(name)
    _log_recording(rerun, rec, result, selected, root=root)
    if selected:
        for key in ("pre", "ictal"):
            rrv.log_network(rerun, f"{root}/network/{key}", selected[key]["A"], list(result.channels),
                            supported=selected[key]["supported_edges"], support_rule=EDGE_SUPPORT_RULE)
    estimates = {"t_start": result.t_start, "t_stop": result.t_stop, "alpha": result.alpha, "A": result.A,
                 "r2": result.r2_overall, "r2_channels": result.r2, "channels": list(result.channels),
                 "sfreq": result.sfreq, "reed_radius": result.reed_radius,
                 "soz_channels": list(result.soz_channels), "estimator": e.estimator,
                 "quality_summary": quality_summary(result), "coupling": result.settings.get("coupling")}
    for key in ("alpha_ci", "long_memory_unstable", "alpha_modes", "alpha_ambiguous", "alpha_mle",
                "quality", "hf_score", "rel_err_persistence", "rel_err_var1", "rel_err_persistence_channels",
                "rel_err_linear", "rel_err_uncoupled", "penalty", "penalty_rel",
                "lag2_weight", "A_plus_diag_alpha", "alpha_rule"):
        if getattr(result, key) is not None:
            estimates[key] = getattr(result, key)
    return {
        "run": {"file": rec.name, "windows": result.n_windows, "channels": list(result.channels),
                "bad_channels": dict(result.bad_channels), "kept_channels": dict(result.kept_channels),
                "soz_channels": list(result.soz_channels), "quality": quality_summary(result),
                "skill": skill_summary(result), "coupling": result.settings.get("coupling"),
                "warnings": list(rec.warnings),  # what the reader accepted with a warning (a truncated file)
                "models": {k: {"description": v["description"], "flagged": v["flagged"],
                               "ambiguous": v["ambiguous"], "warnings": v["warnings"],
                               "supported_edges": v["n_supported_edges"],
                               "edge_support_rule": EDGE_SUPPORT_RULE,
                               "predictability": {k2: v["predictability"][k2] for k2 in _PREDICTABILITY_KEYS}
                               if v.get("predictability") else None}
                           for k, v in (selected or {}).items()},
                "files": [str(f.relative_to(stage_dir)) for f in files.values()]},
        "recording": dict(result.recording, bad_channels=dict(result.bad_channels),
                          kept_channels=dict(result.kept_channels),
                          channels=list(result.channels), preprocessing=list(result.preprocessing)),
        "estimates": estimates, "selected": selected, "sensitivity": sensitivity,
        "signals": _onset_signals(rec, result), "paths": files, "result": result,
    }


def _onset_segment(result, before: float = 10.0, after: float = 20.0) -> tuple[float, float]:
    """The span shown around the onset (s), inside the analysed windows; the first 30 s without an onset."""
    lo, hi = float(result.t_start[0]), float(result.t_stop[-1])
    if result.onset is None:
        return lo, min(hi, lo + before + after)
    return max(lo, result.onset - before), min(hi, result.onset + after)


def _used_channels(rec, result):
    used = rec.exclude(result.bad_channels) if result.bad_channels else rec
    keep = [c for c in result.channels if c in used.channels]
    return used, keep


def _onset_signals(rec, result, max_samples: int = 6000) -> dict | None:
    """Raw signals (µV, before preprocessing) around the onset for the report's raw-trace figure."""
    a, b = _onset_segment(result)
    fs = rec.sfreq
    lo, hi = int(round(a * fs)), int(round(b * fs))
    if hi - lo < 2:
        return None
    used, keep = _used_channels(rec, result)
    data = used.get_data(lo, hi)
    idx = [list(used.channels).index(c) for c in keep]
    step = max(1, int(np.ceil((hi - lo) / max_samples)))
    return {"data": from_volts(data[::step, idx]), "sfreq": fs / step, "channels": keep, "t0": lo / fs,
            "decimation": step, "unit": "µV"}


def _log_recording(stream, rec, result, selected=None, root: str = ""):
    """Raw signals in µV (decimated for display past 2·10⁶ values), α(t) with its flags, A(t), stability,
    the windows the models came from and the held-out skill, to Rerun under ``root``."""
    from ..viz import rerun as rrv
    from .estimate import skill_summary

    if stream is None:
        return
    fs = rec.sfreq
    lo, hi = int(round(result.t_start[0] * fs)), int(round(result.t_stop[-1] * fs))
    used, names = _used_channels(rec, result)
    step = max(1, int(np.ceil((hi - lo) * len(names) / 2_000_000)))
    idx = [list(used.channels).index(c) for c in names]
    X = from_volts(used.get_data(lo, hi)[::step, idx])  # µV for display (ecogsteer.units)
    window = _onset_segment(result, 5.0, 10.0)
    many = len(names) > 8
    soz = [i for i, c in enumerate(names) if c in set(result.soz_channels)][:8] or list(range(min(8, len(names))))
    rrv.log_signals(stream, X, fs / step, names, t0=lo / fs, root=root, onset=result.onset, offset=result.offset,
                    window=window, bracket_channels=soz if many else None)
    if many:
        a, b = _onset_segment(result)
        k0, k1 = int(round((a - lo / fs) * fs / step)), int(round((b - lo / fs) * fs / step))
        rrv.log_raw_heatmap(stream, X[k0:max(k1, k0 + 2)], fs / step, names, t0=lo / fs + k0 * step / fs,
                            onset=result.onset, offset=result.offset, soz=result.soz_channels, root=root)
    rrv.log_estimates(stream, result.t_start, result.alpha, result.A, list(result.channels), sfreq=result.sfreq,
                      onset=result.onset, offset=result.offset, quality=result.quality,
                      alpha_modes=result.alpha_modes, soz_channels=result.soz_channels, root=root)
    if result.reed_radius is not None:
        rrv.log_stability(stream, result.t_start, result.reed_radius, result.long_memory_unstable,
                          sfreq=result.sfreq, ambiguous=result.window_ambiguous, root=root, onset=result.onset,
                          offset=result.offset)
    if selected:
        rrv.log_model_windows(stream, result.t_start, result.t_stop, selected, sfreq=result.sfreq, root=root)
    skill = skill_summary(result)
    if skill is not None:
        errors = {k: getattr(result, f"rel_err_{k}") for k in ("persistence", "linear", "uncoupled", "var1")
                  if getattr(result, f"rel_err_{k}") is not None}
        rrv.log_skill(stream, result.t_start, errors, sfreq=result.sfreq, verdict=skill["verdict"],
                      loses=bool(set(skill["loses_to"]) & {"persistence", "linear"}), root=root)


# --------------------------------------------------------------------------- steering


def _x_from(value, which, models, n, where):
    if value is None:
        value = which
    if isinstance(value, list):
        x = np.asarray(value, float)
        if x.shape != (n,) or not np.all(np.isfinite(x)):
            raise PipelineError(f"{where}: x0/xd must be a list of {n} finite numbers")
        return x
    if value == "zeros":
        return np.zeros(n)
    if value == "ones":
        return np.ones(n)
    if value in ("pre", "ictal"):
        if models is None or "state" not in models[value]:
            raise PipelineError(f'{where}: x0/xd = "{value}" needs a pipeline with data')
        return np.asarray(models[value]["state"], float)
    raise PipelineError(f'{where}: x0/xd must be "pre", "ictal", "zeros", "ones" or a list, got {value!r}')


def _note_predictability(result, model: dict) -> None:
    """Add the original network's predictability horizon to a steering summary, and say so in its message
    when the steering horizon exceeds it (the status is unchanged: it is a statement about the model)."""
    pr = model.get("predictability")
    if not pr or pr.get("horizon") is None:
        return
    s = result.summary
    h, beyond = int(pr["horizon"]), bool(pr["beyond"])
    s["predictability_horizon"], s["predictability_horizon_seconds"] = h, pr["horizon_seconds"]
    s["predictability_beyond"] = beyond
    s["predictability_horizon_persistence"] = pr["horizon_persistence"]
    s["predictability_beyond_persistence"] = bool(pr["beyond_persistence"])
    T = int(result.problem.horizon)
    if T > h and not beyond:
        fs = pr.get("sfreq")
        sec = (lambda k: f" ({k / fs:.3g} s)") if fs else (lambda k: "")
        note = (f"The horizon of {T} steps{sec(T)} exceeds the predictability horizon of the original network's "
                f"model, {h} steps{sec(h)}: beyond it the model's free-run forecasts of the recording are worse "
                "than persistence or the uncoupled model, so the steering acts on dynamics the data do not "
                "support that far.")
        s["message"] = (s.get("message", "").rstrip() + " " + note).strip()


def _problems(p: Pipeline, spec, selected: dict, cohort: bool | None = None):
    """The steering problems of one ``[[steer]]`` table (one per recording for ``selected``; named
    ``<recording>_<name>`` in a ``cohort``, by default when ``selected`` holds more than one).

    Returns a list of ``(name, problem, graph or None, state names or None[, warnings])``; problems
    built on flagged models carry the models' warnings.
    """
    from ..core.model import DTLFON
    from ..datasets.paper import HUP64, TOY
    from ..core.problem import QPConstraints, SteeringProblem, problem_from_dict
    from ..datasets.topologies import topology_problem

    where = spec._where
    cons = QPConstraints(**(spec.constraints or {}))
    common = dict(memory=spec.memory, method=spec.method, constraints=cons)
    if spec.source == "paper:toy":
        return [(spec.name, SteeringProblem(DTLFON(TOY["alpha"], TOY["A"], TOY["B"]), TOY["alpha_d"], TOY["A_d"],
                                            TOY["x0"], TOY["xd"], spec.steps(), name=spec.name,
                                            **common), None, None)]
    if spec.source == "paper:hup64":
        net = DTLFON(HUP64["alpha"], HUP64["A"], HUP64["B"])
        x0 = _x_from(spec.x0, "zeros", None, 6, where)
        xd = _x_from(spec.xd, "ones", None, 6, where)
        return [(spec.name, SteeringProblem(net, HUP64["alpha_d"], HUP64["A_d"], x0, xd, spec.steps(),
                                            name=spec.name, **common), None, None)]
    if spec.source.startswith("topology:"):
        kind = spec.source.split(":", 1)[1]
        pr, G = topology_problem(kind, n=spec.n, seed=spec.seed, horizon=spec.steps(),
                                 memory=spec.memory, method=spec.method)
        from dataclasses import replace
        return [(spec.name, replace(pr, constraints=cons, name=spec.name), G, None)]
    if spec.source == "inline":
        try:
            return [(spec.name, problem_from_dict(spec.inline_dict(), source=where, name=spec.name), None, None)]
        except ValueError as exc:
            raise PipelineError(str(exc)) from None
    out = []
    for rec_name, models in selected.items():
        a, b = ("ictal", "pre") if spec.reverse else ("pre", "ictal")
        src, dst = models[a], models[b]
        n = len(src["alpha"])
        net = DTLFON(src["alpha"], src["A"], _input_matrix(spec, src["channels"], rec_name))
        x0 = _x_from(spec.x0, a, models, n, where)
        xd = _x_from(spec.xd, b, models, n, where)
        several = len(selected) > 1 if cohort is None else cohort
        name = spec.name if not several else check_name(f"{rec_name}_{spec.name}", f"{where}: the folder "
                                                        f"name for recording {rec_name!r}", PipelineError)
        problem = SteeringProblem(net, dst["alpha"], dst["A"], x0, xd, spec.steps(src.get("sfreq")), name=name,
                                  sfreq=src.get("sfreq"), units=STEERING_UNITS, **common)
        warned = [f"{name}: {w}" for m in (src, dst) for w in m.get("warnings", ())]
        for w in group_warnings(warned):
            log.warning("steering problem %s", w)
        out.append((name, problem, None, src["channels"], warned))
    return out


def _input_matrix(spec, channels, rec_name) -> np.ndarray:
    """B of a recorded model: the identity, or the columns of the identity of the ``inputs`` channels."""
    n = len(channels)
    if spec.inputs is None:
        return np.eye(n)
    missing = [c for c in spec.inputs if c not in channels]
    if missing:
        raise PipelineError(f"{spec._where}: inputs names channel(s) {', '.join(missing)} not among the channels "
                            f"of recording {rec_name} ({', '.join(channels)})")
    return np.eye(n)[:, [list(channels).index(c) for c in spec.inputs]]


# --------------------------------------------------------------------------- run


def run_pipeline(p: Pipeline | str | os.PathLike, out, *, rerun: str | None = None, rerun_url: str | None = None,
                 parallel: str | None = None, scheduler: str | None = None, workers: int | None = None,
                 pdf: bool | None = None, report: bool | None = None, progress: bool = True,
                 use_cache: bool = True, layout: str | None = None, fail_fast: bool | None = None) -> dict:
    """Run every stage of a pipeline and write its outputs under ``out``.

    Parameters
    ----------
    p : Pipeline or path
    out : path-like
        Output folder (created).
    rerun : {"save", "spawn", "connect", "off"}, optional
        Overrides ``[output].rerun``; ``rerun_url`` for ``"connect"``.
    parallel, scheduler, workers :
        Override ``[cohort]``: ``"dask"`` runs the per-window estimation on
        Dask distributed (``scheduler`` address, or a LocalCluster of
        ``workers`` processes).
    pdf, report : bool, optional
        Override ``[output]``.
    progress : bool
        Progress bars.
    use_cache : bool
        Reuse cached window fits (``DIR/.cache``).
    layout : {"flat", "bids"}, optional
        Overrides ``[output].layout``.  ``"bids"`` treats ``out`` as a BIDS
        dataset root: the run's folder becomes
        ``out/derivatives/ecogsteer/runs/<pipeline>/`` (listed in
        ``.bidsignore``) and the results of each recording are also placed
        as ``out/derivatives/ecogsteer/sub-*/[ses-*/]ieeg/…_desc-dtlfon_*``
        (:mod:`ecogsteer.io.bids`).
    fail_fast : bool, optional
        Overrides ``[cohort].fail_fast``.  By default a cohort (more than one
        ``[[recordings]]``) keeps going past a recording that cannot be
        analysed: it becomes a row of ``run["failures"]`` (recording, file,
        stage, one-line reason, exception type), leaves nothing published,
        and every other recording is analysed, steered and published.  With
        ``fail_fast`` the first failure stops the run, as for a single
        recording.

    Returns
    -------
    dict
        The run summary also written to ``DIR/run.json``; ``run["summary"]``
        counts the recordings analysed and failed.

    Raises
    ------
    PipelineError
        Also when no recording of a cohort could be analysed: then nothing is
        published and the previous outputs in ``out`` are left as they were
        (``RuntimeError`` if one of them failed on an unexpected exception).
    """
    from ..viz import rerun as rrv

    if not isinstance(p, Pipeline):
        p = load_pipeline(p)
    want_report = report if report is not None else p.output.report
    want_pdf = bool(want_report and (pdf if pdf is not None else p.output.pdf))
    if want_pdf:  # before any work: no run that ends without the PDF it was asked for
        from ..viz.report import find_chromium
        try:
            find_chromium()
        except RuntimeError as exc:
            raise PipelineError(f"--pdf: {exc}") from None
    layout = layout or p.output.layout
    if layout not in ("flat", "bids"):
        raise PipelineError(f'--layout must be "flat" or "bids", got {layout!r}')
    bids_root = None
    if layout == "bids":
        from ..io.bids import derivatives_root

        bids_root = Path(out)
        out = derivatives_root(bids_root) / "runs" / p.name
    out = Path(out)
    mode = rerun or p.output.rerun
    url = rerun_url or p.output.rerun_url
    if mode == "connect" and not url:
        raise PipelineError("--rerun connect needs a URL (e.g. rerun+http://127.0.0.1:9876/proxy)")
    rrv.preflight(mode, url=url if mode == "connect" else None)  # unreachable viewer, no display: fail now
    _check_sizes_before_data(p)
    with output_lock(out, f"ecogsteer run {p.name}"), ResultSet(out, "run") as rs:
        # the windows' results go to disk as they are fitted, so that a recording longer than memory
        # is estimated in bounded memory (estimate_recording's spill_dir); hidden: not part of the set
        with rs.scratch(".windows-") as spill:
            return _run(p, out, rs.staging, mode=mode, url=url, parallel=parallel, scheduler=scheduler,
                        workers=workers, want_report=want_report, want_pdf=want_pdf, bids_root=bids_root,
                        progress=progress, use_cache=use_cache, spill_dir=spill,
                        fail_fast=p.cohort.fail_fast if fail_fast is None else bool(fail_fast))


def _steer_dims(spec, recordings) -> list[tuple[int, int]]:
    """(n, p) of the problems of one [[steer]] table, known before any estimation."""
    from ..datasets.paper import HUP64, TOY

    if spec.source == "paper:toy":
        return [np.shape(TOY["B"])]
    if spec.source == "paper:hup64":
        return [np.shape(HUP64["B"])]
    if spec.source.startswith("topology:"):
        return [(spec.n, spec.n)]
    if spec.source == "inline":
        n = len(spec.network["alpha"]) if isinstance(spec.network.get("alpha"), list) else 1
        B = spec.network.get("B")
        return [(n, len(B[0]) if isinstance(B, list) and B and isinstance(B[0], list) else n)]
    return [(rec.n_channels, rec.n_channels) for _, _, rec in recordings]  # at most: bad channels drop later


def _check_sizes_before_data(p: Pipeline) -> None:
    """Refuse, before anything is written, what cannot fit: the simulated recording, problems of known size."""
    if p.simulate is not None:
        s = p.simulate
        samples = (s.pre_seconds + s.ictal_seconds) * s.sfreq
        check_memory(8 * 6 * samples * 6, f"{p.path} [simulate]: {samples:.3g} samples of 6 channels")
    _check_steering_sizes(p, [])


def _check_steering_sizes(p: Pipeline, recordings) -> None:
    for spec in p.steer:
        if spec.source == "selected" and not recordings:
            continue
        if spec.source == "selected":  # the longest of the recordings' horizons (1 s is more steps at 1 kHz)
            T = max(spec.steps(rec.sfreq) for _, _, rec in recordings)
        else:
            T = spec.steps()
        for n, q in _steer_dims(spec, recordings):
            check_memory(steering_memory(n, q, T, spec.method),
                         f"{spec._where}: steering over horizon = {T} ({n} states, {q} inputs, method {spec.method})",
                         LimitError)


def _run(p: Pipeline, out: Path, stage_dir: Path, *, mode, url, parallel, scheduler, workers, want_report,
         want_pdf, bids_root, progress, use_cache, spill_dir=None, fail_fast: bool = False) -> dict:
    """The stages of :func:`run_pipeline`, writing into the staging folder ``stage_dir`` of ``out``.

    ``spill_dir``: where the per-window results are kept on disk while the run lasts.  In a cohort
    (more than one ``[[recordings]]``) without ``fail_fast``, a recording that fails is a row of
    ``run["failures"]`` and leaves nothing staged; the others go on.
    """
    from ..core.design import horizon_sweep, steer
    from ..io.results import write_steering
    from .control import _finite
    from ..viz import rerun as rrv

    stages: list[_Stage] = []

    def stage(name, detail=""):
        return _stage(stages, name, detail)

    rrd = stage_dir / "recording.rrd" if mode == "save" else None
    run = {"pipeline": p.name, "ecogsteer": __version__, "recordings": {}, "steering": {}, "files": []}

    if p.simulate is not None:
        from .schema import RecordingSpec
        specs = None  # simulated below, in the data stage
    else:
        specs = p.recordings
    n_total = 1 if p.simulate is not None else len(specs)
    cohort = n_total > 1  # the layout (DIR/<recording>/…) follows the pipeline file, not what succeeded
    recordings, truth = [], None
    est_results, selected, control_items = {}, {}, {}
    steering_items, extra_figs, topo, steer_files = [], {}, {}, {}
    per_recording = [s for s in p.steer if s.source == "selected"]
    rec_stream = None

    def drop(name):
        """Remove everything recording ``name`` staged: its folders, files, entries and Rerun tab."""
        own = [name] + [f"{name}_{s.name}" for s in per_recording]
        for folder in own:
            target = confine(stage_dir, folder)
            if target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
        prefixes = tuple(f"{f}/" for f in own)
        run["files"] = [f for f in run["files"] if not f.startswith(prefixes)]
        run["recordings"].pop(name, None)
        run.get("control", {}).pop(name, None)
        for folder in own[1:]:
            run["steering"].pop(folder, None)
            steer_files.pop(folder, None)
        steering_items[:] = [it for it in steering_items if it.get("recording") != name]
        for d in (est_results, selected, control_items):
            d.pop(name, None)
        recordings[:] = [r for r in recordings if r[0] != name]
        rrv.log_failure(rec_stream, failures.rows[-1])

    # before any data is read: the folders of every output, as the pipeline file names them
    all_names = [recording_name(s) for s in specs] if specs is not None else ["simulated"]
    folders = list(all_names) if cohort else []
    folders += [s.name for s in p.steer] if not cohort else [
        f"{r}_{s.name}" if s.source == "selected" else s.name for s in p.steer for r in all_names]
    lower = [f.lower() for f in folders]
    if len(set(lower)) != len(lower):
        clash = sorted({f for f in folders if lower.count(f.lower()) > 1})
        raise PipelineError(f"{p.path}: two outputs would share the folder {', '.join(map(repr, clash))}; "
                            "rename a [[recordings]] or [[steer]] table")
    names = {recording_name(s): (s.path and Path(s.path).name) or s.dataset for s in specs or ()}
    failures = _Failures(cohort and not fail_fast, names, drop, staging=(str(stage_dir), str(out)))

    def check_left():
        if failures.rows and len(failures.rows) == n_total:
            raise failures.none_left(n_total)

    with stage("data"):
        if p.simulate is not None:
            path, truth = _simulate_recording(p.simulate, stage_dir)
            specs = (RecordingSpec(path=str(path.resolve()), name="simulated"),)
        for spec in specs:
            name = recording_name(spec)
            with failures.guard(name, "data"):
                recordings.append((name, spec, _read(p, spec)))
    needs_onset = [s for s in p.steer if s.source == "selected"]
    for name, _spec, rec in list(recordings):
        with failures.guard(name, "select"):
            if needs_onset and rec.onset is None:  # before estimating: the selection needs the onset
                raise PipelineError(f"{needs_onset[0]._where}: source = \"selected\" needs a seizure onset, but "
                                    f"recording {name} has none (no annotation or BIDS event); give onset = ... "
                                    f"(seconds) in its [[recordings]] table{_truncation_hint(rec)}")
            if p.control is not None and rec.onset is None:
                raise PipelineError(f"{p.path} [control]: needs a seizure onset (the pre-ictal and ictal models are "
                                    f"selected around it), but recording {name} has none; give onset = ... "
                                    f"(seconds) in its [[recordings]] table{_truncation_hint(rec)}")
    for r in list(recordings):  # (the problems of known size were checked before the data)
        with failures.guard(r[0], "steer"):
            _check_steering_sizes(p, [r])
    check_left()

    steer_names = [s.name for s in p.steer]
    channels0 = list(recordings[0][2].channels) if recordings else []
    bp = _blueprint(recordings, steer_names, p)[0] if mode != "off" else None
    rec_stream = rrv.open_stream(mode, path=rrd, url=url if mode == "connect" else None,
                                 recording_id=f"{p.name}", blueprint=bp)
    ok = False
    try:
        for row in failures.rows:  # the data-stage failures, now that the stream is open
            rrv.log_failure(rec_stream, row)
        if recordings:
            with stage("estimate", f"{len(recordings)} recording(s)"):
                est_results.update(_estimate_recordings(
                    p, recordings, out, parallel=parallel or p.cohort.parallel,
                    scheduler=scheduler or p.cohort.scheduler, workers=workers or p.cohort.workers,
                    progress=progress, use_cache=use_cache, rerun=rec_stream, stage_dir=stage_dir,
                    spill_dir=spill_dir, cohort=cohort, failures=failures))
            for name, er in est_results.items():
                run["recordings"][name] = er["run"]
                run["files"] += er["run"]["files"]
            check_left()

        selected.update({name: er["selected"] for name, er in est_results.items() if er.get("selected")})
        if p.control is not None:
            with stage("control", f"{len(est_results)} recording(s)"):
                control_items.update(_control_stage(p, est_results, stage_dir, run, rec_stream,
                                                    n_jobs=workers or p.cohort.workers, cohort=cohort,
                                                    failures=failures))
            check_left()
        with stage("steer"):
            problems = []  # (spec, the recording its models came from or None, name, problem, graph, chans, …)
            for spec in p.steer:
                if spec.source != "selected":
                    problems += [(spec, None, *t) for t in _problems(p, spec, selected, cohort)]
                    continue
                if not selected:
                    raise PipelineError(f"{spec._where}: no pre-ictal/ictal models were selected "
                                        "(does the recording have a seizure onset? give onset = ... "
                                        "in [[recordings]])")
                for rec_name, models in list(selected.items()):
                    with failures.guard(rec_name, "steer"):
                        problems += [(spec, rec_name, *t) for t in _problems(p, spec, {rec_name: models}, cohort)]
            # one problem in all (as the pipeline file reads, whatever failed): its files go to DIR itself
            single = sum(n_total if s.source == "selected" else 1 for s in p.steer) == 1
            for _spec, rec_name, name, problem, graph, chans, *warned in problems:
                if rec_name is not None and failures.failed(rec_name):
                    continue
                with failures.guard(rec_name, "steer") if rec_name else nullcontext():
                    result = steer(problem)
                    if rec_name:
                        _note_predictability(result, selected[rec_name]["ictal" if _spec.reverse else "pre"])
                    if _spec.sweep:
                        # NaN as null in summary.json: a horizon that was not designed (skipped, failed)
                        result.summary["horizon_sweep"] = _finite(horizon_sweep(problem, result=result).to_dict("records"))
                    folder = stage_dir if single else confine(stage_dir, name)
                    files = write_steering(folder, result)
                    run["steering"][name] = {k: result.summary[k] for k in (
                        "status", "final_error", "final_error_bound", "reachability_rank", "parameters_feasible",
                        "state_reachable", "energy_u", "energy_u_tilde", "A_mismatch", "alpha_unsteered")}
                    for k in ("predictability_horizon", "predictability_horizon_seconds", "predictability_beyond"):
                        if k in result.summary:
                            run["steering"][name][k] = result.summary[k]
                    run["files"] += [str(f.relative_to(stage_dir)) for f in files.values()]
                    chans = chans or [f"x{i + 1}" for i in range(problem.network.n)]
                    steer_files[name] = files
                    dt = 1.0 / float(est_results[rec_name]["estimates"]["sfreq"]) if rec_name else None
                    notes = list(warned[0]) if warned else []
                    if rec_name:  # a truncated recording: every problem made from it says so
                        notes = [f"{name}: recording {rec_name}: {w}"
                                 for w in run["recordings"][rec_name].get("warnings", ())] + notes
                    steering_items.append({"name": name, "arrays": result.arrays(), "summary": result.summary,
                                           "channels": chans, "warnings": notes,
                                           "recording": rec_name, "dt": dt, "units": "µV" if rec_name else None})
                    if notes:
                        run["steering"][name]["warnings"] = notes
                    rrv.log_steering(rec_stream, name, x=result.x, u=result.u, u_tilde=result.u_tilde, K=result.K,
                                     channels=chans, x_target=result.x_target, xd=problem.xd,
                                     summary=result.summary, amplification=result.amplification, dt=dt)
                    if graph is not None:
                        topo[name] = (problem, graph)
                    log.info("steer %s: %s (final error %.3g)", name, result.summary["status"],
                             result.summary["final_error"])
            check_left()

        if bp is not None:  # the final layout: the channels kept, one tab per <recording>_<name> problem
            final, layout = _blueprint(recordings, steering_items, p, est_results, topo)
            rrv.send_blueprint(rec_stream, final)
            run["rerun_layout"] = layout  # default_blueprint(**layout) rebuilds it, e.g. with another active tab
        cohort_oz = _cohort_onset_zone(p, est_results, stage_dir, run) if cohort and p.control is not None else {}
        models_for_report = {name: _models_section(p, {name: m}, recordings, truth) for name, m in selected.items()}
        if not models_for_report:
            models_for_report = {None: _models_section(p, {}, recordings, truth)}
        with stage("figures"):
            extra_figs.update(_paper_figures(p, topo, rec_stream))
            if truth is not None and selected:
                extra_figs.update(_truth_figures(truth, next(iter(selected.values())), channels0))

        if want_report:
            from ..viz.report import build_report
            with stage("report"):
                items = [{"name": name, "recording": er["recording"], "estimates": er["estimates"],
                          "models": models_for_report.get(name), "sensitivity": er.get("sensitivity"),
                          "signals": er.get("signals"), "control": control_items.get(name)}
                         for name, er in est_results.items()]
                if len(items) == 1 and not cohort:
                    one = {k: v for k, v in items[0].items() if k != "name"}
                    group = None
                else:
                    one = {} if items else {"models": models_for_report.get(None)}
                    group = items or None
                html = build_report(
                    stage_dir / "report.html", title=f"ecogsteer — {p.name}", recordings=group, **one,
                    steering=steering_items or None, figures=extra_figs or None, pdf=want_pdf,
                    cohort_onset_zone=cohort_oz or None,
                    failures={"rows": failures.in_order(all_names), "total": n_total} if failures.rows else None)
                run["files"].append(str(html.relative_to(stage_dir)))
                if want_pdf:
                    run["files"].append("report.pdf")
        if bids_root is not None:
            run["bids"] = _place_bids(bids_root, p, recordings, est_results, steering_items, steer_files)
        ok = True
    finally:
        published = rrv.close_stream(rec_stream, rrd, discard=not ok) if rec_stream is not None else None
    if published:
        run["files"].append(str(Path(published).relative_to(stage_dir)))
    run["stages"] = [asdict(s) for s in stages]
    if p.has_data:
        run["summary"] = {"recordings": n_total, "analysed": n_total - len(failures.rows),
                          "failed": len(failures.rows), "line": _summary_line(n_total, failures.rows)}
    run["failures"] = failures.in_order(all_names)  # [] when every recording was analysed
    atomic_write_json(stage_dir / "run.json", run)
    return run


def _control_stage(p: Pipeline, est_results: dict, stage_dir: Path, run: dict, stream, *, n_jobs: int = 1,
                   cohort: bool | None = None, failures: _Failures | None = None) -> dict:
    """The ``[control]`` stage: :func:`ecogsteer.pipeline.control.analyse_estimates` of every recording,
    written as ``control.csv``/``control.npz``/``control.json`` beside its estimates, logged to Rerun;
    returns the report data of each recording (a recording that fails: a row of ``failures``)."""
    run["control"] = {}
    out = {}
    cohort = len(est_results) > 1 if cohort is None else cohort
    failures = failures or _Failures(False, {})
    for name, er in list(est_results.items()):
        with failures.guard(name, "control"):
            out[name] = _control_one(p, name, er, stage_dir, run, stream, n_jobs=n_jobs, cohort=cohort)
    return out


def _control_one(p: Pipeline, name: str, er: dict, stage_dir: Path, run: dict, stream, *, n_jobs: int,
                 cohort: bool) -> dict:
    from .control import analyse_estimates, control_report_data, write_control
    from ..viz import rerun as rrv

    c, sel = p.control, p.select
    result = er["result"]
    analysis = analyse_estimates(
        result, horizon_seconds=c.horizon, pre=sel.at("pre"), ictal=sel.at("ictal"), how=sel.how,
        time_resolved=c.map, map_energies=c.map_energies and "energy" in c.metrics, n_jobs=n_jobs,
        memory=c.memory, actuators=c.actuators or None, objective=c.objective, metrics=c.metrics,
        n_permutations=c.permutations, seed=c.seed, energy_max_channels=c.energy_max_channels)
    folder = confine(stage_dir, name) if cohort else stage_dir
    files = write_control(folder, analysis)
    run["files"] += [str(f.relative_to(stage_dir)) for f in files.values()]
    data = control_report_data(analysis)
    run["control"][name] = {
        "horizon": analysis.horizon, "horizon_seconds": analysis.horizon_seconds,
        "actuators": None if analysis.selection is None else [analysis.channels[i]
                                                              for i in analysis.selection.chosen],
        "onset_zone_auc": {k: {"auc": v.auc, "p_value": v.p_value} for k, v in analysis.onset_stats.items()},
        "missing": {k: v for k, v in analysis.missing.items() if v != "not requested"}}
    rrv.log_control(stream, data, root=rrv._root(name), sfreq=analysis.sfreq)
    er["control_analysis"] = analysis  # for the statistics across recordings (dropped with the recording)
    return data


def _cohort_onset_zone(p: Pipeline, est_results: dict, stage_dir: Path, run: dict) -> dict:
    """The onset zone against the other electrodes across the recordings still analysed (issue 22, item 3):
    :func:`ecogsteer.pipeline.control.cohort_onset_zone`, written as ``onset_zone_cohort.csv`` and into
    ``run.json`` (``cohort.onset_zone``); ``{}`` with fewer than two recordings that compared a metric."""
    from .control import cohort_onset_zone, write_cohort_onset_zone

    analyses = {name: er["control_analysis"] for name, er in est_results.items() if er.get("control_analysis")}
    stats = cohort_onset_zone(analyses, n_permutations=p.control.permutations, seed=p.control.seed)
    if stats:
        path = write_cohort_onset_zone(stage_dir, stats)
        run["files"].append(str(path.relative_to(stage_dir)))
        run["cohort"] = {"onset_zone": {k: v.as_dict() for k, v in stats.items()}}
    return stats


def _place_bids(root, p, recordings, est_results, steering_items, steer_files) -> list[str]:
    """Copy each recording's estimates and its steering problems into the BIDS-derivatives layout."""
    from ..atomic import atomic_write_text
    from ..io.bids import (bids_entities, derivatives_root, write_estimate_derivatives,
                       write_steering_derivatives)

    placed, ents = [], {}
    for name, spec, _rec in recordings:
        source = spec.path or spec.dataset or name
        ents[name] = bids_entities(source if spec.path else name, subject=getattr(spec, "subject", None),
                                   session=getattr(spec, "session", None))
        placed += [str(f) for f in write_estimate_derivatives(root, ents[name], est_results[name]["paths"],
                                                              pipeline=p.name).values()]
    for item in steering_items:
        if item.get("recording") in ents:
            placed += [str(f) for f in write_steering_derivatives(root, ents[item["recording"]],
                                                                  steer_files[item["name"]], item["name"]).values()]
    ignore = derivatives_root(root) / ".bidsignore"
    if not ignore.exists():
        atomic_write_text(ignore, "runs/\n")
    return sorted({str(Path(f).relative_to(root)) for f in placed})


def _blueprint(recordings, steering, p, est_results=None, topo=None):
    """The Rerun layout: one recording tab per recording (its channels, onset, onset zone, span) and its
    steering tabs; steering problems of other sources after them.  Returns the blueprint and the plain
    keyword arguments of :func:`~ecogsteer.viz.rerun.default_blueprint` that make it."""
    from ..viz import rerun as rrv

    layouts, extra = [], []
    solved = bool(steering) and isinstance(steering[0], dict)
    names = [s["name"] for s in steering] if solved else list(steering)
    origin = {s["name"]: s.get("recording") for s in steering} if solved else {}
    entry = {s["name"]: ({"name": s["name"], "seconds": len(s["arrays"]["u"]) * s["dt"]} if s.get("dt")
                         else s["name"]) for s in steering} if solved else {n: n for n in names}
    single = len(recordings) == 1
    for name, spec, rec in recordings:
        er = (est_results or {}).get(name)
        chans = er["run"]["channels"] if er else list(rec.channels)
        t0 = er["estimates"]["t_start"][0] if er else (spec.t_min or 0.0)
        t1 = er["estimates"]["t_stop"][-1] if er else (spec.t_max or rec.duration)
        mine = [entry[s] for s in names if origin.get(s) == name] if origin else []
        layouts.append({"name": name, "channels": chans, "onset": rec.onset,
                        "offset": rec.offset, "soz": list(rec.soz_channels), "t_range": (float(t0), float(t1)),
                        "steering": mine, **({"control": True} if p.control is not None else {})})
    extra = [entry[s] for s in names if not origin.get(s)]
    if single and layouts and not origin:  # before the problems are solved: all of them under the recording
        layouts[0]["steering"], extra = extra, []
    layout = {"recordings": layouts, "steering_names": extra,
              "graphs": {k: int(pr.network.n) for k, (pr, _g) in (topo or {}).items()}}
    return rrv.default_blueprint(**layout), layout


def _models_section(p, selected, recordings, truth):
    """Pre-ictal vs ictal models for the report: the selected ones, or the paper's HUP64 pair."""
    from ..core.model import stability_long_memory, stability_reed
    from ..datasets.paper import HUP64

    if selected:
        models = next(iter(selected.values()))
        sec = {"pre": dict(models["pre"]), "ictal": dict(models["ictal"])}
    elif any(s.source == "paper:hup64" for s in p.steer):
        sec = {"pre": {"alpha": HUP64["alpha"], "A": HUP64["A"], "t": -12.0},
               "ictal": {"alpha": HUP64["alpha_d"], "A": HUP64["A_d"], "t": 48.0}}
    else:
        return None
    sec["stability"] = {k: [stability_reed(v["alpha"], v["A"]).as_dict(),
                            stability_long_memory(v["alpha"], v["A"]).as_dict()] for k, v in
                        (("pre", sec["pre"]), ("ictal", sec["ictal"]))}
    return sec


def _truth_figures(truth, models, channels):
    """Simulated data: the models that generated the signal against the ones estimated from it."""
    from ..viz import figures as F

    figs = {}
    for key, label in (("pre", "pre-ictal"), ("ictal", "ictal")):
        t, m = truth[key], models[key]
        made = m.get("description") or f"the window at {m['t']:+g} s from the onset"
        cap = (f"Simulated {label} segment: the generating model (HUP64 {label} model with its diagonal shifted "
               f"by {t['diagonal_shift']:.2f} to make it stable) against the model estimated from the data "
               f"({made})")
        figs[cap] = F.plot_model_heatmaps(t["A"], m["A"], channels, t["alpha"], m["alpha"],
                                          labels=("generating", "estimated"))
    return figs


def _paper_figures(p, topo, rec_stream):
    """Figures that match the paper's: step scenarios (Fig. test1) and topology panels."""
    from ..core.model import DTLFON
    from ..datasets.paper import HUP64
    from ..datasets.scenarios import step_scenarios
    from ..viz import figures as F
    from ..viz import rerun as rrv

    figs = {}
    if p.scenarios is not None:
        net = DTLFON(HUP64["alpha"], HUP64["A"], HUP64["B"])
        resp = step_scenarios(net, HUP64["alpha_d"], HUP64["A_d"], horizon=p.scenarios.horizon,
                              switch=p.scenarios.switch)
        figs["Fig. test1 — step responses of the first state (HUP64): (1) the network to correct, both as "
             "the text (alpha, A_d) and the caption (alpha, A) describe it; (2) N(alpha_d, A_d); (3) the original "
             "network under the Theorem-3 law; (4) a unit step until t = "
             f"{p.scenarios.switch}, then the Theorem-3 law"] = F.plot_step_scenarios(
                 resp, switch_time=p.scenarios.switch)
    for name, (problem, graph) in topo.items():
        import networkx as nx
        names = [str(i + 1) for i in range(problem.network.n)]
        pos = {names[i]: xy for i, xy in nx.spring_layout(graph, seed=0).items()}
        figs[f"{name}: input matrix B, alpha before/after steering, |A - A_d| (paper Fig. "
             "watts_strogatz_analysis)"] = F.plot_topology(problem.network.A, problem.network.B,
                                                           problem.network.alpha, problem.alpha_d, problem.A_d,
                                                           graph_positions=pos, names=names)
        figs[f"{name}: network before steering, edges coloured by coupling strength (paper Fig. "
             "network_topology)"] = F.plot_network_graph(problem.network.A,
                                                         names, positions=pos)
        rrv.log_network(rec_stream, f"/network/{name}", problem.network.A, names)
    return figs


# --------------------------------------------------------------------------- CLI


def run_from_args(args) -> int:
    mode, url = None, None
    if args.rerun:
        mode = args.rerun[0]
        if mode not in ("save", "spawn", "connect", "off"):
            raise PipelineError(f"--rerun must be save, spawn, connect URL or off, got {mode!r}")
        if mode == "connect":
            if len(args.rerun) != 2:
                raise PipelineError("--rerun connect needs exactly one URL")
            url = args.rerun[1]
        elif len(args.rerun) != 1:
            raise PipelineError(f"--rerun {mode} takes no further argument")
    from .schema import MAX_WORKERS

    if args.workers is not None and args.workers > MAX_WORKERS:
        raise PipelineError(f"--workers must be <= {MAX_WORKERS}, got {args.workers}")
    parallel = "dask" if args.scheduler and args.parallel is None else args.parallel
    run = run_pipeline(args.pipeline, args.out, rerun=mode, rerun_url=url, parallel=parallel,
                       scheduler=args.scheduler, workers=args.workers, pdf=args.pdf,
                       report=False if args.no_report else None, progress=not args.no_progress,
                       use_cache=not args.no_cache, layout=args.layout,
                       fail_fast=True if getattr(args, "fail_fast", False) else None)
    for name, s in run["steering"].items():
        print(escape_controls(f"{name}: status={s['status']} final_error={s['final_error']:.3g}"))
    where = args.out if not run.get("bids") else Path(args.out) / "derivatives" / "ecogsteer" / "runs" / run["pipeline"]
    print(escape_controls(f"outputs in {where}: {', '.join(run['files'])}"))
    if run.get("bids"):
        print(escape_controls(f"BIDS derivatives in {args.out}: {', '.join(run['bids'])}"))
    for row in run.get("failures", ()):
        print(escape_controls(f"failed: {row['recording']} ({row['file']}) in the {row['stage']} stage: "
                              f"{row['reason']}"))
    if run.get("summary"):  # the last line: how many recordings were analysed
        print(escape_controls(run["summary"]["line"]))
    return EXIT_FAILED_RECORDINGS if run.get("failures") else 0
