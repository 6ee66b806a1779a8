"""ecogsteer: fractional-order network models of ECoG and the inputs that steer them.

``import ecogsteer as es`` gives the operations of an analysis; each name is
imported on first use (PEP 562), so that ``import ecogsteer`` stays fast and
the heavy edges — MNE, matplotlib, Rerun, the report, Dask — load only when
used.

========================  ===================================================
recordings                :func:`read_recording`, :class:`Recording`
                          (``Recording.from_raw`` for an ``mne.io.Raw``)
estimation                :func:`estimate`, :func:`read_estimates`,
                          :func:`write_estimates`, :func:`fit_window` (``coupling=``),
                          :func:`skill_summary`, :func:`predictability`
model selection           :func:`select_models`, :func:`export_problem`
models                    :class:`DTLFON`, :func:`simulate`, :func:`forecast`, :func:`stability`,
                          :func:`simulate_seizure` (synthetic ECoG from two models)
steering                  :class:`SteeringProblem`, :func:`steer`,
                          :func:`load_problem`, :func:`read_steering`
network control           :func:`average_controllability`,
                          :func:`modal_controllability`, :func:`select_actuators`,
                          :func:`gramian`, :func:`reachability_matrix`,
                          :func:`min_energy_input` …
onset zone                :func:`onset_zone_statistics`, :func:`cohort_onset_zone_statistics`
                          (across recordings), :func:`plot_onset_zone_forest`
figures                   :func:`plot_estimates`, :func:`plot_steering`,
                          :func:`save_figure`, ``es.viz.figures``
errors                    :class:`EcogsteerError` and its subclasses
========================  ===================================================

Every function that takes a model accepts a :class:`DTLFON` or the arrays
(``alpha, A[, B]``), as python-control does (:func:`ecogsteer.core.model.as_network`).
Units: recordings and estimates in volts, steering problems made from them in
µV (:mod:`ecogsteer.units`).

The numerical core (:mod:`ecogsteer.core.fractional`, :mod:`ecogsteer.core.model`,
:mod:`ecogsteer.core.steering`, :mod:`ecogsteer.core.reachability`,
:mod:`ecogsteer.estimation.window`) knows nothing of files, plots or Rerun; the
I/O, logging, reports and CLI live at the edges and depend on the core.
"""

from __future__ import annotations

import importlib

from ._version import __version__

#: Public name -> module that defines it (imported on first access).
_API = {
    # recordings and estimates
    "read_recording": "io.recording", "Recording": "io.recording",
    "estimate": "api", "estimate_recording": "pipeline.estimate", "EstimationResult": "pipeline.estimate",
    "write_estimates": "pipeline.estimate", "read_estimates": "pipeline.exports", "fit_window": "estimation.window",
    "WindowFit": "estimation.window", "predictability": "pipeline.estimate", "skill_summary": "pipeline.estimate",
    # model selection
    "select_models": "estimation.selection", "select_model": "estimation.selection", "SelectedModel": "estimation.selection",
    "export_problem": "estimation.selection",
    # models
    "DTLFON": "core.model", "MemoryLoop": "core.model", "simulate": "core.model", "stability": "core.model",
    "stability_reed": "core.model", "stability_long_memory": "core.model", "as_network": "core.model",
    "forecast": "core.model", "simulate_seizure": "datasets.synthetic",
    # steering
    "SteeringProblem": "core.problem", "QPConstraints": "core.problem", "load_problem": "core.problem",
    "write_problem": "core.problem", "steer": "core.design", "SteeringResult": "core.design",
    "write_steering": "io.results", "read_steering": "io.results", "diagnose": "core.steering",
    "CombinedController": "core.steering",
    # reachability and network control
    "reachability_matrix": "core.reachability", "gramian": "core.reachability", "min_energy_input": "core.reachability",
    "transition_matrices": "core.reachability",
    "average_controllability": "core.controllability", "modal_controllability": "core.controllability",
    "electrode_gramians": "core.controllability", "gramian_metrics": "core.controllability",
    "steering_energies": "core.controllability", "select_actuators": "core.controllability",
    "time_resolved_control": "core.controllability",
    "onset_zone_statistics": "core.onset_zone", "cohort_onset_zone_statistics": "core.onset_zone",
    # figures (matplotlib loads on first use)
    "plot_estimates": "api", "plot_steering": "api",
    "plot_alpha_timecourse": "viz.figures", "plot_channel_heatmap": "viz.figures",
    "plot_raw_traces": "viz.figures", "plot_model_heatmaps": "viz.figures", "plot_stability": "viz.figures",
    "plot_network_graph": "viz.figures", "plot_amplification": "viz.figures",
    "plot_quality_flags": "viz.figures", "plot_onset_zone_forest": "viz.figures", "save_figure": "viz.figures",
    # errors
    "EcogsteerError": "errors", "DivergenceError": "errors", "ProblemError": "errors",
    "RecordingError": "errors", "EstimationError": "errors", "SelectionError": "errors",
    "PipelineError": "errors", "DatasetError": "errors", "OutputError": "errors", "LimitError": "errors",
    "ControlError": "errors", "ModelError": "errors",
}
#: Sub-packages (the layers, docs/architecture.md) and base modules reachable as attributes
#: (``es.core``, ``es.datasets``, ``es.viz`` …), imported on first access.
_SUBMODULES = ("core", "estimation", "preprocessing", "io", "datasets", "viz", "pipeline", "units", "errors")

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    module = _API.get(name)
    if module is not None:
        value = getattr(importlib.import_module(f".{module}", __name__), name)
        globals()[name] = value  # the next access skips this function
        return value
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'ecogsteer' has no attribute {name!r}")


def __dir__():
    return sorted({*globals(), *__all__, *_SUBMODULES})
