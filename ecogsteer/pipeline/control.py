"""Network-control analysis of a steering problem or a recording, and its files (``ecogsteer control``).

The edge around the numerical core (:mod:`ecogsteer.core.controllability`, :mod:`ecogsteer.core.modes`,
:mod:`ecogsteer.core.onset_zone`): it chooses what to compute for a problem file or for a recording's
estimates, collects the results in a :class:`ControlAnalysis`, and writes them as

* ``control.csv`` — one row per electrode: ``channel``, ``onset_zone`` (yes/no),
  ``average_controllability`` (``tr W_i = Σ_{k<T} ‖G_k e_i‖²``), ``modal_controllability`` (only when
  the modes are complete), ``steering_energy`` with ``steering_verified`` and ``steering_note`` (when
  there is a target), ``selected`` (the greedy rank of the electrode in the actuator set, empty
  otherwise);
* ``control.npz`` — the same per-electrode arrays, the time-resolved map (windows × channels) with
  its window times and energies, and the energy against the number of actuators ``k``;
* ``control.json`` — the settings, the actuator set with its objective, energies and greedy gap against
  ``k``, the onset-zone statistics (labelled exploratory), and every reason a metric is missing.

Formulas and citations: ``docs/control.md``.  Nothing here knows about plots or Rerun.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.controllability import (ActuatorSelection, ControlMap, average_controllability, modal_controllability,
                              select_actuators, steering_energies, time_resolved_control)
from ..errors import ControlError
from ..core.model import DTLFON, as_memory
from ..core.onset_zone import EXPLORATORY, cohort_onset_zone_statistics, onset_zone_mask, onset_zone_statistics
from ..units import from_volts

__all__ = ["ControlAnalysis", "analyse_network", "analyse_problem", "analyse_estimates", "write_control",
           "control_summary", "control_report_data", "DEFAULT_HORIZON_SECONDS", "DEFAULT_ACTUATORS", "OBJECTIVES",
           "METRICS", "ENERGY_MAX_CHANNELS"]

log = logging.getLogger("ecogsteer.control")

#: Default horizon of the recording analyses (s); 0.1 s is the 100 steps of the paper's HUP64 example at 1 kHz.
DEFAULT_HORIZON_SECONDS = 0.1
#: Default number of actuators chosen (clipped to the number of channels).
DEFAULT_ACTUATORS = 4
OBJECTIVES = ("logdet", "trace", "lambda_min", "energy")
#: Above this many channels the single-electrode designs (steering energies, energies against k) are skipped
#: unless asked for: each is a full design (measured: about 30 s for one electrode of a pt01 model, n = 84,
#: T = 10, on this 2-core machine), and one input rarely reaches an arbitrary state of that many channels.
ENERGY_MAX_CHANNELS = 16
#: Per-electrode metrics that can be asked for (``[control] metrics``).
METRICS = ("average", "modal", "energy")
_COLUMN = {"average": "average_controllability", "modal": "modal_controllability", "energy": "steering_energy"}


@dataclass(frozen=True)
class ControlAnalysis:
    """Per-electrode network-control metrics of one network, with their context.

    Attributes
    ----------
    channels : tuple of str
    horizon : int
        ``T`` in steps.
    horizon_seconds, sfreq : float or None
    memory : int or None
        Memory ``J`` (None: full).
    average : ndarray, shape (n,)
        Average controllability ``tr W_i``.
    modal : ndarray or None
        Modal controllability, None when not computed or the modes are incomplete (``missing``).
    energies : pandas.DataFrame or None
        :func:`~ecogsteer.core.controllability.steering_energies` of every single electrode into the target.
    selection : ActuatorSelection or None
    energy_vs_k : pandas.DataFrame or None
        Verified energies of the greedy prefixes ``chosen[:k]`` into the target.
    onset_zone : ndarray of bool or None
    onset_stats : dict
        Metric column name -> :class:`~ecogsteer.core.onset_zone.OnsetZoneStats`.
    control_map : ControlMap or None
        The time-resolved map (recordings).
    missing : dict
        Output name -> why it is absent (never a silent NaN).
    source : dict
        Where the network and the target came from.
    warnings : tuple of str
    """

    channels: tuple
    horizon: int
    horizon_seconds: float | None
    sfreq: float | None
    memory: int | None
    average: np.ndarray
    modal: np.ndarray | None = None
    energies: object = None
    selection: ActuatorSelection | None = None
    energy_vs_k: object = None
    onset_zone: np.ndarray | None = None
    onset_stats: dict = field(default_factory=dict)
    control_map: ControlMap | None = None
    missing: dict = field(default_factory=dict)
    source: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    warnings: tuple = ()

    @property
    def n(self) -> int:
        return len(self.channels)

    @property
    def steering_energy(self) -> np.ndarray | None:
        """Verified ``energy_u`` of each single electrode into the target (NaN where not verified)."""
        return None if self.energies is None else self.energies["energy_u"].to_numpy(float)

    def metric(self, column: str) -> np.ndarray | None:
        return {"average_controllability": self.average, "modal_controllability": self.modal,
                "steering_energy": self.steering_energy}.get(column)


def _metrics(metrics) -> tuple:
    metrics = tuple(METRICS if metrics is None else metrics)
    bad = [m for m in metrics if m not in METRICS]
    if bad:
        raise ControlError(f"unknown metric {bad[0]!r} (known: {', '.join(METRICS)})")
    if "average" not in metrics:
        raise ControlError('metrics must include "average" (the per-electrode table is built on it)')
    return metrics


def analyse_network(alpha, A, *, horizon: int, memory=None, channels=None, target=None, x0=None, xd=None,
                    actuators: int | None = DEFAULT_ACTUATORS, objective: str = "logdet", metrics=None,
                    onset_zone=None, n_permutations: int = 10_000, seed: int = 0, sfreq: float | None = None,
                    horizon_seconds: float | None = None, source=None, control_map=None,
                    energy_max_channels: int = ENERGY_MAX_CHANNELS) -> ControlAnalysis:
    """Every per-electrode metric of ``N(α, A)`` over ``T = horizon`` steps.

    Parameters
    ----------
    alpha, A : array_like
        The network (its ``B`` does not matter: the inputs are the electrodes).
    horizon : int
    memory : None, "full" or int
    channels : sequence of str, optional
    target : (alpha_d, A_d), optional
        The network to steer into; with ``x0`` and ``xd`` the single-electrode steering energies
        (Theorems 1–4, :func:`~ecogsteer.core.controllability.steering_energies`) and the energies of the
        selected sets are computed.
    x0, xd : array_like, optional
    actuators : int or None
        ``k`` of the greedy actuator selection (clipped to ``n``); None: no selection.
    objective : {"logdet", "trace", "lambda_min", "energy"}
        Of the selection (``"energy"`` needs ``x0``/``xd``; it steers into ``target`` when given).
    metrics : sequence of {"average", "modal", "energy"}, optional
        Default all.
    onset_zone : mask, indices or names, optional
        The onset-zone electrodes: exploratory statistics of each metric
        (:func:`~ecogsteer.core.onset_zone.onset_zone_statistics`).
    n_permutations, seed : int
        Of the permutation p-values.
    energy_max_channels : int
        Single-electrode steering energies and the energies of the greedy sets against ``k`` are computed
        only up to this many channels (:data:`ENERGY_MAX_CHANNELS`); beyond, ``missing`` says so.

    Returns
    -------
    ControlAnalysis
    """
    metrics = _metrics(metrics)
    alpha = np.asarray(alpha, float)
    n = alpha.size
    net = DTLFON(alpha, A)
    names = tuple(str(c) for c in channels) if channels is not None else tuple(f"x{i + 1}" for i in range(n))
    if len(names) != n:
        raise ControlError(f"channels has {len(names)} names, the network has {n} states")
    if objective not in OBJECTIVES:
        raise ControlError(f'objective must be one of {", ".join(OBJECTIVES)}, got {objective!r}')
    J = as_memory(memory)
    missing, notes = {}, []
    ac = average_controllability(net, horizon=horizon, memory=J)
    if not np.all(np.isfinite(ac)):
        raise ControlError(f"the network grows beyond the float64 range within horizon = {horizon} steps: "
                           "average controllability is not finite; use a shorter horizon")
    modal = None
    if "modal" in metrics:
        from ..core.modes import fractional_modes

        with np.errstate(all="ignore"):      # overflow far out on the w-strip is part of the search
            modes = fractional_modes(net)
        if modes.complete:
            modal = modal_controllability(net, modes=modes)
        else:
            missing["modal_controllability"] = f"the modes are incomplete: {modes.message}"
    else:
        missing["modal_controllability"] = "not requested"
    energies = None
    has_state = x0 is not None and xd is not None
    too_many = n > int(energy_max_channels)
    skip = (f"skipped: {n} channels > energy_max_channels = {int(energy_max_channels)} (each single-electrode "
            "design costs a full design, and one input rarely reaches an arbitrary state of that many channels; "
            "raise --energy-max-channels / [control] energy_max_channels to compute them)")
    if "energy" in metrics and has_state and too_many:
        missing["steering_energy"] = skip
    elif "energy" in metrics and has_state:
        energies = steering_energies(net, x0=x0, xd=xd, horizon=horizon, memory=J, target=target)
        if not energies["verified"].any():
            missing["steering_energy"] = ("no single-electrode design was verified (first reason: "
                                          f"{energies['note'].iloc[0]})")
    elif "energy" in metrics:
        missing["steering_energy"] = "no target state (a problem file's [state], or a recording's ictal model)"
    else:
        missing["steering_energy"] = "not requested"
    selection = energy_k = None
    if actuators is not None:
        k = int(min(actuators, n))
        if objective == "energy" and not has_state:
            raise ControlError('objective "energy" needs a target state (x0 and xd)')
        selection = select_actuators(net, k=k, horizon=horizon, memory=J, objective=objective,
                                     x0=x0 if objective == "energy" else None,
                                     xd=xd if objective == "energy" else None,
                                     target=target if objective == "energy" else None)
        if has_state and selection.verified is None and too_many:
            missing["energy_vs_k"] = skip
        elif has_state:
            if selection.verified is not None:
                energy_k = selection.verified.copy()
            else:
                energy_k = steering_energies(net, x0=x0, xd=xd, horizon=horizon, memory=J, target=target,
                                             input_sets=[selection.chosen[: j + 1] for j in range(k)])
            energy_k.insert(0, "k", np.arange(1, k + 1))
    else:
        missing["actuators"] = "not requested"
    mask = None
    stats = {}
    if onset_zone is not None and len(onset_zone):
        mask = onset_zone_mask(onset_zone, n, names)
        for col, v in (("average_controllability", ac), ("modal_controllability", modal),
                       ("steering_energy", None if energies is None else energies["energy_u"].to_numpy(float))):
            if v is None:
                continue
            ok = np.isfinite(v)
            if (ok & mask).sum() < 1 or (ok & ~mask).sum() < 1:
                missing[f"onset_zone:{col}"] = (f"{col} is finite on {int((ok & mask).sum())} onset-zone and "
                                                f"{int((ok & ~mask).sum())} other electrodes: no comparison")
                continue
            stats[col] = onset_zone_statistics(v, mask, channels=names, metric=col, direction="higher",
                                               n_permutations=n_permutations, seed=seed, exclude_nonfinite=True)
    else:
        missing["onset_zone"] = "no onset-zone labels (give --soz, or a recording with sozNames / channels.tsv)"
    for key in ("modal_controllability", "steering_energy"):   # a computation that did not give the metric
        why = missing.get(key, "")
        if why.startswith(("the modes are incomplete", "no single-electrode design", "skipped:")):
            notes.append(f"{key}: {why}")
    for w in notes:
        warnings.warn(w, RuntimeWarning, stacklevel=2)
    settings = {"horizon": int(horizon), "horizon_seconds": horizon_seconds, "sfreq": sfreq,
                "memory": "full" if J is None else J, "metrics": list(metrics), "actuators": actuators,
                "objective": objective, "n_permutations": int(n_permutations), "seed": int(seed),
                "energy_max_channels": int(energy_max_channels)}
    return ControlAnalysis(channels=names, horizon=int(horizon), horizon_seconds=horizon_seconds, sfreq=sfreq,
                           memory=J, average=ac, modal=modal, energies=energies, selection=selection,
                           energy_vs_k=energy_k, onset_zone=mask, onset_stats=stats, control_map=control_map,
                           missing=missing, source=dict(source or {}), settings=settings, warnings=tuple(notes))


def analyse_problem(problem, *, horizon: int | None = None, memory="problem", **kwargs) -> ControlAnalysis:
    """The metrics of a steering problem's ``[network]``, the energies into its ``[target]`` and state.

    ``horizon`` defaults to the problem's, ``memory`` to the problem's.  Other keywords as in
    :func:`analyse_network`.
    """
    net = problem.network
    T = problem.horizon if horizon is None else horizon
    J = problem.memory if memory == "problem" else memory
    return analyse_network(net.alpha, net.A, horizon=T, memory=J, target=(problem.alpha_d, problem.A_d),
                           x0=problem.x0, xd=problem.xd, sfreq=problem.sfreq,
                           horizon_seconds=None if problem.sfreq is None else T / problem.sfreq,
                           source={"kind": "problem", "name": problem.name}, **kwargs)


def analyse_estimates(result, *, horizon_seconds: float | None = DEFAULT_HORIZON_SECONDS, horizon: int | None = None,
                      pre=None, ictal=None, how: str = "median", soz=None, time_resolved: bool = True,
                      map_energies: bool = True, n_jobs: int = 1, **kwargs) -> ControlAnalysis:
    """Per-electrode metrics of a recording's pre-ictal model, energies into its ictal model, the map.

    Parameters
    ----------
    result : EstimationResult
        Per-window estimates with a seizure onset.
    horizon_seconds : float
        ``T = round(horizon_seconds · sfreq)``; or give ``horizon`` in steps.
    pre, ictal, how
        The models (:func:`ecogsteer.estimation.selection.select_models`).
    soz : sequence of str, optional
        Onset-zone channels (default: the estimates' labels).
    time_resolved : bool
        Also the channels × time map of every window (:func:`~ecogsteer.core.controllability.time_resolved_control`);
        with ``map_energies`` each window's energies into the ictal model and state and back (B = I).
    n_jobs : int
        Worker processes of the map.

    States are the windows' last samples in µV (as in the steering problems of a pipeline).
    """
    from ..estimation.selection import select_models

    if result.onset is None:
        raise ControlError("the control analysis of a recording needs a seizure onset (the pre-ictal and ictal "
                           "models are selected around it): pass --onset SECONDS")
    sfreq = float(result.sfreq)
    if horizon is None:
        if horizon_seconds is None:
            raise ControlError("give a horizon in seconds (--horizon-seconds) or in steps (--horizon)")
        horizon = int(round(float(horizon_seconds) * sfreq))
        if horizon < 1:
            raise ControlError(f"--horizon-seconds {horizon_seconds:g} is shorter than one sample at {sfreq:g} Hz")
    horizon_seconds = horizon / sfreq
    pre_m, ictal_m = select_models(result, pre=pre, ictal=ictal, how=how)
    x0 = None if pre_m.x_end is None else from_volts(pre_m.x_end)
    xd = None if ictal_m.x_end is None else from_volts(ictal_m.x_end)
    zone = list(result.soz_channels) if soz is None else list(soz)
    cmap = None
    if time_resolved:
        states = from_volts(result.x_end) if map_energies else None
        cmap = time_resolved_control(result.alpha, result.A, sfreq=sfreq, horizon_seconds=horizon_seconds,
                                     target=(ictal_m.alpha, ictal_m.A) if map_energies else None,
                                     states=states, target_state=xd if map_energies else None,
                                     memory=kwargs.get("memory"), t_start=result.t_start, t_stop=result.t_stop,
                                     channels=result.channels, n_jobs=n_jobs)
    from ..estimation.selection import EDGE_SUPPORT_RULE

    n = len(result.channels)
    edges = {"pre": pre_m.n_supported_edges, "ictal": ictal_m.n_supported_edges, "possible": n * (n - 1),
             "rule": EDGE_SUPPORT_RULE}
    source = {"kind": "recording", "recording": result.recording.get("name") if result.recording else None,
              "network": f"pre-ictal model: {pre_m.description}", "target": f"ictal model: {ictal_m.description}",
              "onset": result.onset, "offset": result.offset,
              "model_warnings": list(pre_m.warnings) + list(ictal_m.warnings), "supported_edges": edges,
              "coupling": result.settings.get("coupling")}
    return analyse_network(pre_m.alpha, pre_m.A, horizon=horizon, channels=result.channels,
                           target=(ictal_m.alpha, ictal_m.A), x0=x0, xd=xd, onset_zone=zone or None, sfreq=sfreq,
                           horizon_seconds=horizon_seconds, source=source, control_map=cmap, **kwargs)


# --------------------------------------------------------------------------- files


def _num(v) -> str:
    if v is None:
        return ""
    v = float(v)
    return "" if not math.isfinite(v) else repr(v)


def _csv(a: ControlAnalysis) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    head = ["channel", "onset_zone", "average_controllability"]
    if a.modal is not None:
        head.append("modal_controllability")
    if a.energies is not None:
        head += ["steering_energy", "steering_verified", "steering_note"]
    rank = {}
    if a.selection is not None:
        rank = {int(i): j + 1 for j, i in enumerate(a.selection.chosen)}
        head.append("selected")
    w.writerow(head)
    for i, c in enumerate(a.channels):
        row = [c, "" if a.onset_zone is None else ("yes" if a.onset_zone[i] else "no"), _num(a.average[i])]
        if a.modal is not None:
            row.append(_num(a.modal[i]))
        if a.energies is not None:
            e = a.energies.iloc[i]
            row += [_num(e["energy_u"]), "yes" if bool(e["verified"]) else "no", e["note"]]
        if a.selection is not None:
            row.append(rank.get(i, ""))
        w.writerow(row)
    return buf.getvalue()


def _jsonable_table(df):
    if df is None:
        return None
    rows = df.to_dict(orient="records")
    for r in rows:
        for k, v in r.items():
            if isinstance(v, (float, np.floating)):
                r[k] = float(v) if math.isfinite(v) else None
            elif isinstance(v, (np.integer,)):
                r[k] = int(v)
            elif isinstance(v, np.bool_):
                r[k] = bool(v)
    return rows


def control_summary(a: ControlAnalysis) -> dict:
    """The ``control.json`` dictionary."""
    sel = None
    if a.selection is not None:
        s = a.selection
        tab = s.table()
        sel = {"objective": s.objective, "method": s.method, "k": len(s.chosen),
               "chosen": [int(i) for i in s.chosen], "chosen_channels": [a.channels[i] for i in s.chosen],
               "values": [float(v) if math.isfinite(v) else None for v in s.values],
               "best": None if s.best is None else [float(v) for v in s.best],
               "best_sets": None if s.best_sets is None else [[a.channels[i] for i in b] for b in s.best_sets],
               "gap": None if s.gap is None else [float(v) for v in s.gap],
               "gap_note": ("exhaustive optimum of every size computed: gap = how much worse greedy is"
                            if s.gap is not None else "exhaustive search too large: the greedy gap is not known"),
               "guarantee": s.guarantee, "eps": s.eps, "table": _jsonable_table(tab)}
        if a.energy_vs_k is not None:
            sel["energy_vs_k"] = _jsonable_table(a.energy_vs_k[["k", "inputs", "verified", "energy_u",
                                                                "energy_u_tilde", "design_status", "note"]])
    oz = None
    if a.onset_stats or a.onset_zone is not None:
        oz = {"exploratory": True, "note": EXPLORATORY, "supported_edges": a.source.get("supported_edges"),
              "onset_zone_channels": [] if a.onset_zone is None else
              [c for c, m in zip(a.channels, a.onset_zone) if m],
              "metrics": {k: dict(v.as_dict(), electrodes=_jsonable_table(v.electrodes))
                          for k, v in a.onset_stats.items()}}
    cm = None
    if a.control_map is not None:
        m = a.control_map
        cm = {"windows": int(m.average_controllability.shape[0]), "horizon": m.horizon,
              "horizon_seconds": m.horizon_seconds, "inputs": "all electrodes (B = I)",
              "diverged_windows": list(m.diverged), "energies": m.to_target is not None}
        if m.to_target is not None:
            cm["verified_to_target"] = int(m.to_target["verified"].sum())
            cm["verified_from_target"] = int(m.from_target["verified"].sum())
    return {"settings": a.settings, "source": a.source, "channels": list(a.channels), "n": a.n,
            "outputs": {"average_controllability": "tr W_i = sum_{k<T} ||G_k e_i||^2 (Gu et al. 2015; Theorem 4's G_k)",
                        "modal_controllability": ("phi_i = sum_j (1 - |z_j|^2) |w_{j,i}|^2 over the zeros z_j of "
                                                  "det(diag(z(1 - 1/z)^alpha) - A)"
                                                  if a.modal is not None else None),
                        "steering_energy": ("energy_u of the verified single-electrode design into the target "
                                            "(Theorems 1-4)" if a.energies is not None else None)},
            "missing": dict(a.missing), "warnings": list(a.warnings), "actuators": sel, "onset_zone": oz,
            "time_resolved": cm}


def _finite(obj):
    """Non-finite numbers as None (JSON has no NaN; a missing value is said in ``missing``/notes)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, (float, np.floating)) and not math.isfinite(float(obj)):
        return None
    return obj


def cohort_onset_zone(analyses, *, n_permutations: int = 10_000, seed: int = 0) -> dict:
    """The onset zone against the other electrodes of each metric, across recordings (exploratory).

    For every metric that at least two of the recordings' analyses compared
    (their ``onset_stats``), :func:`ecogsteer.core.onset_zone.cohort_onset_zone_statistics`
    of their electrodes: each recording's AUC with its interval, the mean AUC
    over recordings and a permutation test that permutes the labels within
    each recording.

    Parameters
    ----------
    analyses : mapping of str -> ControlAnalysis
        One per recording (name -> analysis).
    n_permutations, seed : int

    Returns
    -------
    dict of str -> CohortOnsetZoneStats
        Metric -> statistics; metrics compared in fewer than two recordings are left out.
    """
    import pandas as pd

    tables = {}
    for name, a in analyses.items():
        for col, st in a.onset_stats.items():
            e = st.electrodes
            tables.setdefault(col, []).append(pd.DataFrame({"recording": str(name), "onset_zone": e["onset_zone"],
                                                            col: e["value"]}))
    return {col: cohort_onset_zone_statistics(pd.concat(parts, ignore_index=True), col, direction="higher",
                                              n_permutations=n_permutations, seed=seed)
            for col, parts in tables.items() if len(parts) >= 2}


#: Columns of ``onset_zone_cohort.csv`` (one row per metric and recording, then the metric's mean).
COHORT_ONSET_ZONE_COLUMNS = ("metric", "recording", "n_onset", "n_other", "auc", "auc_low", "auc_high",
                             "hedges_g", "p_value", "p_value_method")


def write_cohort_onset_zone(out_dir, stats) -> Path:
    """Write ``onset_zone_cohort.csv``: per metric, a row per recording and one for the mean over recordings.

    The recordings' ``p_value`` is their own permutation test over electrodes;
    the mean's is the test that permutes labels within each recording (see
    :func:`cohort_onset_zone`).  Written atomically.
    """
    import pandas as pd

    from ..atomic import atomic_write_text

    rows = []
    for col, st in stats.items():
        for r in st.recordings.to_dict("records"):
            rows.append({"metric": col, **{k: r[k] for k in COHORT_ONSET_ZONE_COLUMNS[1:-1]},
                         "p_value_method": "electrodes of the recording permuted"})
        rec = st.recordings
        rows.append({"metric": col, "recording": "mean over recordings", "n_onset": int(rec["n_onset"].sum()),
                     "n_other": int(rec["n_other"].sum()), "auc": st.mean_auc, "auc_low": st.mean_auc_low,
                     "auc_high": st.mean_auc_high, "hedges_g": np.nan, "p_value": st.p_value,
                     "p_value_method": f"labels permuted within each of {len(rec)} recordings"})
    table = pd.DataFrame(rows, columns=list(COHORT_ONSET_ZONE_COLUMNS))
    return atomic_write_text(Path(out_dir) / "onset_zone_cohort.csv", table.to_csv(index=False, na_rep="NaN"))


def write_control(out_dir, a: ControlAnalysis) -> dict:
    """Write ``control.csv``, ``control.npz`` and ``control.json`` into ``out_dir`` (atomically each).

    Returns ``{"csv": path, "npz": path, "json": path}``.  Use inside an :class:`ecogsteer.atomic.ResultSet`
    for the set to appear as a whole.
    """
    from ..atomic import atomic_savez, atomic_write_json, atomic_write_text

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    arrays = {"channels": np.asarray(a.channels, dtype=str), "average_controllability": a.average,
              "horizon": np.int64(a.horizon)}
    if a.onset_zone is not None:
        arrays["onset_zone"] = a.onset_zone.astype(bool)
    if a.modal is not None:
        arrays["modal_controllability"] = a.modal
    if a.energies is not None:
        arrays["steering_energy"] = a.energies["energy_u"].to_numpy(float)
        arrays["steering_verified"] = a.energies["verified"].to_numpy(bool)
    if a.selection is not None:
        arrays["selected"] = np.asarray(a.selection.chosen, np.int64)
        arrays["selection_values"] = np.asarray(a.selection.values, float)
        arrays["k"] = np.arange(1, len(a.selection.chosen) + 1)
        if a.selection.gap is not None:
            arrays["selection_gap"] = np.asarray(a.selection.gap, float)
    if a.energy_vs_k is not None:
        arrays["energy_vs_k"] = a.energy_vs_k["energy_u"].to_numpy(float)
        arrays["energy_vs_k_verified"] = a.energy_vs_k["verified"].to_numpy(bool)
    if a.control_map is not None:
        m = a.control_map
        arrays["map_average_controllability"] = m.average_controllability
        if m.t_start is not None:
            arrays["map_t_start"], arrays["map_t_stop"] = m.t_start, m.t_stop
        if m.to_target is not None:
            arrays["map_energy_to_target"] = m.energy_to_target.astype(float)
            arrays["map_energy_from_target"] = m.energy_from_target.astype(float)
    paths = {"csv": atomic_write_text(out / "control.csv", _csv(a)),
             "npz": atomic_savez(out / "control.npz", **arrays),
             "json": atomic_write_json(out / "control.json", _finite(control_summary(a)))}
    return paths


def control_report_data(a: ControlAnalysis) -> dict:
    """Plain data for the report and Rerun: the per-electrode arrays, the map and ``control.json``'s summary."""
    data = {"channels": list(a.channels), "summary": _finite(control_summary(a)), "average": np.asarray(a.average),
            "modal": None if a.modal is None else np.asarray(a.modal), "steering_energy": a.steering_energy,
            "onset_zone": None if a.onset_zone is None else np.asarray(a.onset_zone, bool),
            "horizon": a.horizon, "horizon_seconds": a.horizon_seconds, "map": None}
    if a.control_map is not None:
        m = a.control_map
        data["map"] = {"t_start": m.t_start, "t_stop": m.t_stop,
                       "average_controllability": np.asarray(m.average_controllability),
                       "energy_to_target": m.energy_to_target, "energy_from_target": m.energy_from_target,
                       "diverged": list(m.diverged)}
    return data
