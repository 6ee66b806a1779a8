"""Pipelines: ``ecogsteer run PIPELINE.toml --out DIR`` runs every stage.

Stages: load → preprocess → window → estimate → select pre-ictal/ictal →
steer → verify → log (Rerun) → report.  A pipeline file is TOML; every table
is optional and has defaults::

    name = "demo"
    description = "..."

    [[recordings]]             # one table per recording (a cohort lists many)
    path = "data/sub-01_ieeg.edf"   # relative to the pipeline file
    # dataset = "neurovista-seizure-1"   # instead of path: a registered dataset (ecogsteer.datasets)
    channels = ["G1", "G2"]    # or n_channels = 6; default: all ECoG/SEEG channels
    onset = 300.0              # seconds; default: from annotations / BIDS events
    offset = 368.0
    sfreq = 400.0              # required for .mat files without Fs
    t_min = 0.0                # analyse only [t_min, t_max]
    t_max = 400.0
    soz = ["AD1", "AD2"]       # seizure-onset-zone channels; default: the file's labels (.rda sozNames,
                               # a channels.tsv SOZ column or status_description)
    subject = "01"             # BIDS labels for [output] layout = "bids" (default: from a BIDS file name,
    session = "ictal"          # else the recording's name)

    [simulate]                 # instead of recordings: ECoG-like signals from models
    models = "hup64"           # the paper's pre-ictal and ictal HUP64 models (stabilised)
    pre_seconds = 60.0
    ictal_seconds = 60.0
    sfreq = 512.0
    seed = 0

    [preprocess]               # default: Reed-style, only each window's mean removed
    notch = [60.0, 120.0]
    l_freq = 1.0
    h_freq = 200.0
    car = false
    resample = 256.0
    detect_bads = true         # drop non-finite, flat and implausible channels (non-finite: always)
    drop_extreme = false       # extreme-amplitude channels are reported and kept (the onset zone often is one)
    keep_soz = true            # detection never drops an onset-zone channel (unless non-finite)

    [windows]
    length = 1.0               # seconds
    step = 1.0                 # seconds (< length: overlapping windows)
    history = "window"         # seconds of preceding samples used as memory; default "window"
                               # (as long as the window, where the recording has them); 0: none (Reed)

    [estimate]
    estimator = "profile"      # or "wavelet" (Reed/Gupta)
    coupling = "auto"          # A given alpha: "auto" (ridge path, penalty by forward validation; the profile
                               # default), "ridge", "lasso", "uncoupled" or "ls" (least squares; the wavelet default)
    memory = 20                # lags; default: all samples (profile), 20 (wavelet); or "full"
    alpha_max = 2.5            # upper end of the profile search
    unknown_inputs = false
    lam_scale = 3.0            # scale-free LASSO weight: lambda = lam_scale x robust residual SD
    # lam = 0.5                # or an absolute weight in the data's units (0.5: the published code)
    ci = true
    quality = { low_r2 = 0.5, persistence = 1.0, hf_score = 12.0 }   # flag thresholds (the defaults)

    [select]                   # pre-ictal / ictal models around the onset
    pre = [-60.0, -10.0]       # default: ranges, the median of their unflagged windows
    ictal = [10.0, 50.0]       # (clipped to the data and to the offset)
    # pre = -12.0              # or single windows: the paper's 12 s before and 48 s after the onset
    # ictal = 48.0
    how = "median"             # or "mean"

    [sensitivity]              # the pre-ictal -> ictal change of alpha under other settings (report)
    enabled = true
    estimators = ["profile", "wavelet"]
    bands = ["none", "1-40"]   # band-pass variants, "L-H" in Hz
    windows = [0.5, 2.0]       # other window lengths (s); default half and twice [windows].length

    [[steer]]                  # one table per steering problem
    name = "pre_to_ictal"
    source = "selected"        # "selected" | "paper:toy" | "paper:hup64" | "topology:<kind>" | "inline"
    reverse = false            # steer ictal -> pre-ictal instead
    horizon_seconds = 1.0      # default for "selected": 1 s (T = round(1 s x sampling rate)); or horizon = 400 (steps)
    sweep = false              # also steer over 0.1 … 10 s: the report's final error against the horizon
    memory = "full"
    method = "min-energy"      # or "qp" with [steer.constraints]
    x0 = "pre"                 # "pre"/"ictal": last sample of that window (µV); "zeros"; or a list
    xd = "ictal"
    inputs = ["AD1", "AD2"]    # source = "selected": the actuated electrodes, by name (B = those columns
                               # of the identity); default: every channel (B = I)
    # [steer.network], [steer.target], [steer.state] for source = "inline" (problem-file keys)

    [control]                  # network control of the pre-ictal model (ecogsteer control; docs/control.md)
    metrics = ["average", "modal", "energy"]   # per electrode: average/modal controllability, steering energy
    actuators = 4              # choose k electrodes by greedy selection (0: none)
    objective = "logdet"       # or "trace", "lambda_min", "energy" (into the ictal model)
    horizon = 0.1              # seconds (T = round(horizon x sampling rate))
    memory = "full"            # or lags J
    map = true                 # channels x time map of average controllability, every window
    map_energies = true        # ... and each window's energy into the ictal model and back
    permutations = 10000       # onset-zone permutation p-values (exploratory)
    energy_max_channels = 16   # single-electrode steering energies only up to this many channels

    [scenarios]                # the paper's Fig. "test1" step responses
    horizon = 100
    switch = 15

    [output]
    rerun = "save"             # save | spawn | connect | off (the CLI's --rerun wins)
    report = true
    pdf = false
    layout = "flat"            # or "bids": --out is a BIDS root, results in derivatives/ecogsteer/sub-*/...

    [cohort]
    parallel = "serial"        # or "processes" (workers forked local processes), or "dask" (a LocalCluster
                               # of workers processes, or the existing cluster of --scheduler ADDRESS)
    workers = 2
    chunk_windows = 32
    fail_fast = false          # true: stop at the first recording that fails (the CLI's --fail-fast);
                               # false: the others go on, the failed ones are listed in run.json and the report

Errors name the bad key and the file.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, fields
from pathlib import Path

from .._validate import as_memory
from ..errors import PipelineError, ProblemError
from ..safety import check_bool, check_input_file, check_name, check_numbers, listing, loads_toml, read_config_text, show

log = logging.getLogger("ecogsteer.pipeline.schema")

__all__ = ["PipelineError", "Pipeline", "load_pipeline"]




# --------------------------------------------------------------------------- schema

def _check_type(where, key, value, types, what):
    if isinstance(value, bool) and bool not in types:
        raise PipelineError(f"{where}: {key} must be {what}, got {show(value)}")
    if not isinstance(value, types):
        raise PipelineError(f"{where}: {key} must be {what}, got {show(value)}")
    return value


def _num(where, key, value, *, positive=False, nonneg=False, optional=False):
    if value is None and optional:
        return None
    _check_type(where, key, value, (int, float), "a number")
    v = float(value)
    if v != v or v in (float("inf"), float("-inf")):
        raise PipelineError(f"{where}: {key} must be finite, got {show(value)}")
    if positive and v <= 0:
        raise PipelineError(f"{where}: {key} must be > 0, got {show(value)}")
    if nonneg and v < 0:
        raise PipelineError(f"{where}: {key} must be >= 0, got {show(value)}")
    return v


def _table(where, cls, d, **extra):
    """Build a frozen dataclass from a TOML table, rejecting unknown keys."""
    if d is None:
        d = {}
    if not isinstance(d, dict):
        raise PipelineError(f"{where} must be a table")
    names = {f.name for f in fields(cls)} - set(extra) - {"_where"}
    unknown = sorted(set(d) - names)
    if unknown:
        raise PipelineError(f"{where}: unknown key(s) {listing(unknown)} (allowed: {', '.join(sorted(names))})")
    return cls(**d, **extra, _where=where)


@dataclass(frozen=True)
class RecordingSpec:
    path: str | None = None
    dataset: str | None = None  # a registered dataset, fetched on first use (ecogsteer.datasets.fetch)
    name: str | None = None
    channels: list | None = None
    n_channels: int | None = None
    onset: float | None = None
    offset: float | None = None
    sfreq: float | None = None
    t_min: float | None = None
    t_max: float | None = None
    soz: list | None = None
    allow_external: bool = False
    subject: str | None = None
    session: str | None = None
    _where: str = field(default="[[recordings]]", repr=False)

    def __post_init__(self):
        w = self._where
        if (self.path is None) == (self.dataset is None):
            raise PipelineError(f"{w}: give either path or dataset")
        if self.path is not None:
            _check_type(w, "path", self.path, (str,), "a string")
            if not self.path or "\0" in self.path:
                raise PipelineError(f"{w}: path must name a recording, got {show(self.path)}")
        else:
            from ..datasets import DATASETS

            _check_type(w, "dataset", self.dataset, (str,), "a string")
            if self.dataset not in DATASETS:
                raise PipelineError(f"{w}: unknown dataset {show(self.dataset)} (known: {', '.join(DATASETS)})")
        if self.name is not None:  # becomes DIR/<name>/ and DIR/.cache/<name>/
            check_name(self.name, f"{w}: name", PipelineError)
        check_bool(self.allow_external, f"{w}: allow_external", PipelineError)
        if self.channels is not None:
            _check_type(w, "channels", self.channels, (list,), "a list of channel names")
            for c in self.channels:
                _check_type(w, "channels", c, (str,), "a list of channel names")
        if self.soz is not None:
            _check_type(w, "soz", self.soz, (list,), "a list of channel names")
            for c in self.soz:
                _check_type(w, "soz", c, (str,), "a list of channel names")
        for k in ("subject", "session"):
            if getattr(self, k) is not None:
                _check_type(w, k, getattr(self, k), (str,), "a string (a BIDS label)")
        if self.n_channels is not None:
            _check_type(w, "n_channels", self.n_channels, (int,), "a positive integer")
            if self.n_channels < 1:
                raise PipelineError(f"{w}: n_channels must be >= 1")
        for k in ("onset", "offset", "t_min", "t_max"):
            object.__setattr__(self, k, _num(w, k, getattr(self, k), optional=True))
        object.__setattr__(self, "sfreq", _num(w, "sfreq", self.sfreq, positive=True, optional=True))


@dataclass(frozen=True)
class SimulateSpec:
    models: str = "hup64"
    pre_seconds: float = 60.0
    ictal_seconds: float = 60.0
    sfreq: float = 512.0
    noise: float = 1.0
    seed: int = 0
    _where: str = field(default="[simulate]", repr=False)

    def __post_init__(self):
        w = self._where
        if self.models != "hup64":
            raise PipelineError(f'{w}: models must be "hup64", got {self.models!r}')
        for k in ("pre_seconds", "ictal_seconds", "sfreq", "noise"):
            object.__setattr__(self, k, _num(w, k, getattr(self, k), positive=True))
        _check_type(w, "seed", self.seed, (int,), "an integer")
        if self.seed < 0:
            raise PipelineError(f"{w}: seed must be >= 0, got {self.seed}")


@dataclass(frozen=True)
class PreprocessSpec:
    notch: list | None = None
    l_freq: float | None = None
    h_freq: float | None = None
    car: bool = False
    resample: float | None = None
    detect_bads: bool = True
    demean: bool = True
    drop_extreme: bool = False
    keep_soz: bool = True
    _where: str = field(default="[preprocess]", repr=False)

    def __post_init__(self):
        w = self._where
        if self.notch is not None:
            _check_type(w, "notch", self.notch, (list,), "a list of frequencies")
            object.__setattr__(self, "notch", [_num(w, "notch", f, positive=True) for f in self.notch])
        for k in ("l_freq", "h_freq", "resample"):
            object.__setattr__(self, k, _num(w, k, getattr(self, k), positive=True, optional=True))
        for k in ("car", "detect_bads", "demean", "drop_extreme", "keep_soz"):
            _check_type(w, k, getattr(self, k), (bool,), "true or false")


@dataclass(frozen=True)
class WindowSpec:
    length: float = 1.0
    step: float | None = None
    history: object = "window"
    _where: str = field(default="[windows]", repr=False)

    def __post_init__(self):
        w = self._where
        object.__setattr__(self, "length", _num(w, "length", self.length, positive=True))
        object.__setattr__(self, "step", _num(w, "step", self.step, positive=True, optional=True))
        if self.history != "window":
            if isinstance(self.history, str):
                raise PipelineError(f'{w}: history must be seconds or "window", got {self.history!r}')
            object.__setattr__(self, "history", _num(w, "history", self.history, nonneg=True))


def _memory(where, value):
    return as_memory(value, key=f"{where}: memory", error=PipelineError)


@dataclass(frozen=True)
class EstimateSpec:
    estimator: str = "profile"
    memory: object = None
    alpha_max: float | None = None
    unknown_inputs: bool = False
    lam: float | None = None
    lam_scale: float | None = None
    ci: bool = True
    quality: dict | None = None
    coupling: str | None = None
    _where: str = field(default="[estimate]", repr=False)

    def __post_init__(self):
        w = self._where
        _check_type(w, "estimator", self.estimator, (str,), '"profile" or "wavelet"')
        if self.estimator not in ("profile", "wavelet"):
            raise PipelineError(f'{w}: estimator must be "profile" or "wavelet", got {self.estimator!r}')
        if self.memory is not None and self.memory != "full":  # None: the estimator's default
            _memory(w, self.memory)
        if self.coupling is not None:
            from ..estimation.coupling import COUPLINGS
            _check_type(w, "coupling", self.coupling, (str,), " or ".join(f'"{c}"' for c in COUPLINGS))
            if self.coupling not in COUPLINGS:
                raise PipelineError(f"{w}: coupling must be one of {', '.join(repr(c) for c in COUPLINGS)}, "
                                    f"got {self.coupling!r}")
        if self.alpha_max is None:
            from ..estimation.profile import DEFAULT_ALPHA_MAX
            object.__setattr__(self, "alpha_max", DEFAULT_ALPHA_MAX)
        object.__setattr__(self, "alpha_max", _num(w, "alpha_max", self.alpha_max, positive=True))
        for k in ("unknown_inputs", "ci"):
            _check_type(w, k, getattr(self, k), (bool,), "true or false")
        object.__setattr__(self, "lam", _num(w, "lam", self.lam, positive=True, optional=True))
        if self.lam_scale is None:
            from ..estimation.window import DEFAULT_LAM_SCALE
            object.__setattr__(self, "lam_scale", DEFAULT_LAM_SCALE)
        object.__setattr__(self, "lam_scale", _num(w, "lam_scale", self.lam_scale, positive=True))
        if self.quality is not None:
            _check_type(w, "quality", self.quality, (dict,), "a table {low_r2, persistence, hf_score}")
            allowed = {"low_r2", "persistence", "hf_score"}
            bad = sorted(set(self.quality) - allowed)
            if bad:
                raise PipelineError(f"{w}: quality: unknown key(s) {', '.join(bad)} (allowed: {', '.join(sorted(allowed))})")
            for k, v in self.quality.items():
                _num(w, f"quality.{k}", v)

    @property
    def thresholds(self):
        from ..estimation.window import QualityThresholds
        return QualityThresholds(**(self.quality or {}))


def _point_or_range(w, k, v):
    """A time point (number) or a range [start, stop] (s from the onset)."""
    if v is None:
        return None
    if isinstance(v, list):
        if len(v) != 2:
            raise PipelineError(f"{w}: {k} must be a number or [start, stop], got {v!r}")
        a, b = (_num(w, k, x) for x in v)
        if not a < b:
            raise PipelineError(f"{w}: {k} must have start < stop, got {v!r}")
        return [a, b]
    return _num(w, k, v)


@dataclass(frozen=True)
class SelectSpec:
    """Pre-ictal / ictal models: ranges by default (:data:`ecogsteer.estimation.selection.PRE_ICTAL_RANGE`)."""

    pre: object = None
    ictal: object = None
    pre_range: list | None = None
    ictal_range: list | None = None
    how: str = "median"
    _where: str = field(default="[select]", repr=False)

    def __post_init__(self):
        w = self._where
        for k in ("pre", "ictal", "pre_range", "ictal_range"):
            v = getattr(self, k)
            if k.endswith("_range") and v is not None:
                _check_type(w, k, v, (list,), "a list [start, stop] in seconds from the onset")
                if len(v) != 2:
                    raise PipelineError(f"{w}: {k} must be [start, stop], got {v!r}")
            object.__setattr__(self, k, _point_or_range(w, k, v))
        for k in ("pre", "ictal"):
            if getattr(self, k) is not None and getattr(self, f"{k}_range") is not None:
                raise PipelineError(f"{w}: give {k} or {k}_range, not both")
        if self.how not in ("median", "mean"):
            raise PipelineError(f'{w}: how must be "median" or "mean", got {self.how!r}')

    def at(self, which: str):
        """The point (float) or range (tuple) for ``"pre"``/``"ictal"``; None: the default range."""
        v = getattr(self, which) if getattr(self, which) is not None else getattr(self, f"{which}_range")
        return tuple(v) if isinstance(v, list) else v


def _band(w, text):
    if not isinstance(text, str):
        raise PipelineError(f'{w}: bands must be strings "none" or "L-H" (Hz), got {text!r}')
    if text.strip().lower() == "none":
        return None
    try:
        lo, hi = (float(v) for v in text.split("-"))
    except ValueError:
        raise PipelineError(f'{w}: band {text!r} must be "none" or "L-H" in Hz, e.g. "1-40"') from None
    if not 0 < lo < hi:
        raise PipelineError(f"{w}: band {text!r} must have 0 < L < H")
    return (lo, hi)


@dataclass(frozen=True)
class SensitivitySpec:
    """Sensitivity of the pre-ictal → ictal change of α to the estimator, band-pass and window length."""

    enabled: bool = True
    estimators: list = field(default_factory=lambda: ["profile", "wavelet"])
    bands: list = field(default_factory=lambda: ["none", "1-40"])
    windows: list | None = None
    _where: str = field(default="[sensitivity]", repr=False)

    def __post_init__(self):
        w = self._where
        _check_type(w, "enabled", self.enabled, (bool,), "true or false")
        _check_type(w, "estimators", self.estimators, (list,), 'a list of "profile"/"wavelet"')
        for e in self.estimators:
            if e not in ("profile", "wavelet"):
                raise PipelineError(f'{w}: estimators must be "profile" or "wavelet", got {e!r}')
        _check_type(w, "bands", self.bands, (list,), 'a list of "none" or "L-H"')
        object.__setattr__(self, "bands", [_band(w, b) for b in self.bands])
        if self.windows is not None:
            _check_type(w, "windows", self.windows, (list,), "a list of window lengths (s)")
            object.__setattr__(self, "windows", [_num(w, "windows", v, positive=True) for v in self.windows])


_STEER_SOURCES = ("selected", "paper:toy", "paper:hup64", "inline")
_STATES = ("pre", "ictal", "zeros", "ones")
#: Largest topology network: the generator shrinks A until the exact stability test passes, a cost that
#: grows like n⁴ (measured: 1 s at n = 15, 7 s at 40, 109 s at 80).
MAX_TOPOLOGY_NODES = 100
#: Longest [scenarios] horizon: the four scenarios cost O(T²) simulations (measured: 4.7 s at T = 400).
MAX_SCENARIO_HORIZON = 2000


#: Horizon of a ``[[steer]]`` problem between models selected from a recording without ``horizon``/``horizon_seconds``.
DEFAULT_HORIZON_SECONDS = 1.0


@dataclass(frozen=True)
class SteerSpec:
    name: str = "steering"
    source: str = "selected"
    reverse: bool = False
    horizon: int | None = None
    horizon_seconds: float | None = None
    sweep: bool = False
    memory: object = "full"
    method: str = "min-energy"
    x0: object = None
    xd: object = None
    seed: int = 0
    n: int = 15
    constraints: dict | None = None
    network: dict | None = None
    target: dict | None = None
    state: dict | None = None
    inputs: list | None = None
    _where: str = field(default="[[steer]]", repr=False)

    def steps(self, sfreq=None) -> int:
        """The horizon ``T`` in steps: ``horizon``, else ``round(horizon_seconds × sfreq)``.

        Without either, models selected from a recording are steered over
        :data:`DEFAULT_HORIZON_SECONDS` (1 s: closed-loop stimulation works over
        seconds); the paper's networks keep their horizons (toy 150, HUP64
        100, topologies 60 steps).
        """
        if self.horizon is not None:
            return int(self.horizon)
        if self.source != "selected":
            return 60 if self.source.startswith("topology:") else (150 if self.source == "paper:toy" else 100)
        if not sfreq:
            raise PipelineError(f"{self._where}: the horizon in seconds needs the recording's sampling rate")
        s = DEFAULT_HORIZON_SECONDS if self.horizon_seconds is None else self.horizon_seconds
        return max(1, int(round(s * float(sfreq))))

    def __post_init__(self):
        w = self._where
        check_name(self.name, f"{w}: name", PipelineError)  # becomes DIR/<name>/
        _check_type(w, "source", self.source, (str,), "a string")
        ok = self.source in _STEER_SOURCES or (self.source.startswith("topology:"))
        if not ok:
            raise PipelineError(f"{w}: source must be one of {', '.join(_STEER_SOURCES)} or "
                                f"topology:<erdos_renyi|barabasi_albert|watts_strogatz>, got {self.source!r}")
        if self.source.startswith("topology:"):
            from ..datasets.topologies import KINDS
            if self.source.split(":", 1)[1] not in KINDS:
                raise PipelineError(f"{w}: unknown topology in source {self.source!r} (use {', '.join(KINDS)})")
        check_bool(self.reverse, f"{w}: reverse", PipelineError)
        check_bool(self.sweep, f"{w}: sweep", PipelineError)
        if self.sweep and self.source != "selected":
            raise PipelineError(f'{w}: sweep (horizons of 0.1 to 10 s) needs the sampling rate of a recording '
                                f'(source = "selected"), not source = {show(self.source)}')
        if self.horizon is not None:
            _check_type(w, "horizon", self.horizon, (int,), "a positive integer")
            if self.horizon < 1:
                raise PipelineError(f"{w}: horizon must be >= 1")
        if self.horizon_seconds is not None:
            if self.horizon is not None:
                raise PipelineError(f"{w}: give horizon (steps) or horizon_seconds, not both")
            object.__setattr__(self, "horizon_seconds", _num(w, "horizon_seconds", self.horizon_seconds,
                                                             positive=True))
            if self.source != "selected":
                raise PipelineError(f'{w}: horizon_seconds needs the sampling rate of a recording (source = '
                                    f'"selected"); source = {show(self.source)} has none: give horizon in steps')
        object.__setattr__(self, "memory", _memory(w, self.memory))
        _check_type(w, "method", self.method, (str,), '"min-energy" or "qp"')
        if self.method not in ("min-energy", "qp"):
            raise PipelineError(f'{w}: method must be "min-energy" or "qp", got {show(self.method)}')
        for k in ("x0", "xd"):
            v = getattr(self, k)
            if isinstance(v, list):
                if any(isinstance(x, list) for x in v):
                    raise PipelineError(f"{w}: {k} must be a flat list of numbers, got a nested list")
                check_numbers(v, f"{w}: {k}", PipelineError)
                if self.source == "paper:hup64" and len(v) != 6:
                    raise PipelineError(f"{w}: {k} must have 6 entries for source = \"paper:hup64\", got {len(v)}")
            elif v is not None and (not isinstance(v, str) or v not in _STATES):
                raise PipelineError(f'{w}: {k} must be "pre", "ictal", "zeros", "ones" or a list of numbers, '
                                    f"got {show(v)}")
            elif v in ("pre", "ictal") and self.source != "selected":
                raise PipelineError(f'{w}: {k} = "{v}" needs source = "selected" (a model selected from data)')
        for k in ("n", "seed"):
            _check_type(w, k, getattr(self, k), (int,), "an integer")
        if not 5 <= self.n <= MAX_TOPOLOGY_NODES:
            raise PipelineError(f"{w}: n must lie in 5 … {MAX_TOPOLOGY_NODES} (topology networks), got {self.n}")
        if self.seed < 0:
            raise PipelineError(f"{w}: seed must be >= 0, got {self.seed}")
        if self.constraints is not None:
            if not isinstance(self.constraints, dict):
                raise PipelineError(f"{w}: constraints must be a table [steer.constraints], got "
                                    f"{show(self.constraints)}")
            from ..core.problem import QPConstraints
            allowed = {"u_max", "u_tilde_max", "x_max", "objective"}
            unknown = sorted(set(self.constraints) - allowed)
            if unknown:
                raise PipelineError(f"{w}: unknown key(s) constraints.{listing(unknown)} "
                                    f"(allowed: {', '.join(sorted(allowed))})")
            try:
                QPConstraints(**self.constraints)
            except ProblemError as exc:
                raise PipelineError(f"{w}: {exc}") from None
        if self.inputs is not None:
            _check_type(w, "inputs", self.inputs, (list,), "a list of channel names")
            for c in self.inputs:
                _check_type(w, "inputs", c, (str,), "a list of channel names")
            if not self.inputs:
                raise PipelineError(f"{w}: inputs must name at least one channel")
            dup = sorted({c for c in self.inputs if self.inputs.count(c) > 1})
            if dup:
                raise PipelineError(f"{w}: inputs names a channel more than once: {', '.join(dup)}")
            if self.source != "selected":
                raise PipelineError(f'{w}: inputs (actuated channels) is only used with source = "selected"; '
                                    "the other sources define their own B")
        given = [k for k in ("network", "target", "state") if getattr(self, k) is not None]
        if self.source != "inline" and given:
            raise PipelineError(f"{w}: [steer.{given[0]}] applies only to source = \"inline\"")
        if self.source == "inline":
            if not (self.network and self.target and self.state):
                raise PipelineError(f"{w}: source = \"inline\" needs [steer.network], [steer.target] and "
                                    "[steer.state]")
            from ..core.problem import problem_from_dict
            try:  # validated now, not after the estimation stage
                problem_from_dict(self.inline_dict(), source=w, name=self.name)
            except ProblemError as exc:
                raise PipelineError(str(exc)) from None

    def inline_dict(self) -> dict:
        """The problem-file form of a ``source = "inline"`` table."""
        d = {"horizon": self.horizon or 100, "memory": "full" if self.memory is None else self.memory,
             "method": self.method, "network": self.network, "target": self.target, "state": self.state}
        if self.constraints:
            d["constraints"] = self.constraints
        return d


@dataclass(frozen=True)
class ControlSpec:
    """The ``[control]`` stage: network-control metrics of each recording's pre-ictal model."""

    metrics: list = field(default_factory=lambda: ["average", "modal", "energy"])
    actuators: int = 4
    objective: str = "logdet"
    horizon: float = 0.1
    memory: object = "full"
    map: bool = True
    map_energies: bool = True
    permutations: int = 10_000
    seed: int = 0
    energy_max_channels: int = 16
    _where: str = field(default="[control]", repr=False)

    def __post_init__(self):
        from .control import METRICS, OBJECTIVES

        w = self._where
        _check_type(w, "metrics", self.metrics, (list,), f"a list of {', '.join(map(repr, METRICS))}")
        for m in self.metrics:
            if m not in METRICS:
                raise PipelineError(f"{w}: metrics: unknown metric {show(m)} (known: {', '.join(METRICS)})")
        if "average" not in self.metrics:
            raise PipelineError(f'{w}: metrics must include "average" (the per-electrode table is built on it)')
        for k in ("actuators", "permutations", "seed", "energy_max_channels"):
            _check_type(w, k, getattr(self, k), (int,), "a non-negative integer")
            if getattr(self, k) < 0:
                raise PipelineError(f"{w}: {k} must be >= 0, got {getattr(self, k)}")
        if self.permutations < 1:
            raise PipelineError(f"{w}: permutations must be >= 1, got {self.permutations}")
        _check_type(w, "objective", self.objective, (str,), f"one of {', '.join(OBJECTIVES)}")
        if self.objective not in OBJECTIVES:
            raise PipelineError(f"{w}: objective must be one of {', '.join(OBJECTIVES)}, got {show(self.objective)}")
        if self.objective == "energy" and "energy" not in self.metrics:
            raise PipelineError(f'{w}: objective = "energy" needs "energy" in metrics')
        object.__setattr__(self, "horizon", _num(w, "horizon", self.horizon, positive=True))
        object.__setattr__(self, "memory", _memory(w, self.memory))
        for k in ("map", "map_energies"):
            _check_type(w, k, getattr(self, k), (bool,), "true or false")


@dataclass(frozen=True)
class ScenarioSpec:
    horizon: int = 100
    switch: int = 15
    _where: str = field(default="[scenarios]", repr=False)

    def __post_init__(self):
        for k in ("horizon", "switch"):
            _check_type(self._where, k, getattr(self, k), (int,), "a positive integer")
        if not 0 < self.switch < self.horizon:
            raise PipelineError(f"{self._where}: switch must lie in (0, horizon)")
        if self.horizon > MAX_SCENARIO_HORIZON:
            raise PipelineError(f"{self._where}: horizon must be <= {MAX_SCENARIO_HORIZON} (the scenarios cost "
                                f"O(T²) simulations), got {self.horizon}")


@dataclass(frozen=True)
class OutputSpec:
    rerun: str = "save"
    rerun_url: str | None = None
    report: bool = True
    pdf: bool = False
    keep_identifiers: bool = False
    layout: str = "flat"
    _where: str = field(default="[output]", repr=False)

    def __post_init__(self):
        _check_type(self._where, "rerun", self.rerun, (str,), "save, spawn, connect or off")
        if self.rerun not in ("save", "spawn", "connect", "off"):
            raise PipelineError(f'{self._where}: rerun must be save, spawn, connect or off, got {show(self.rerun)}')
        if self.rerun_url is not None:
            _check_type(self._where, "rerun_url", self.rerun_url, (str,), "a URL string")
        if self.layout not in ("flat", "bids"):
            raise PipelineError(f'{self._where}: layout must be "flat" or "bids", got {show(self.layout)}')
        for k in ("report", "pdf", "keep_identifiers"):
            _check_type(self._where, k, getattr(self, k), (bool,), "true or false")


#: Most local Dask worker processes (a LocalCluster of more would only thrash this machine).
MAX_WORKERS = 256


@dataclass(frozen=True)
class CohortSpec:
    parallel: str = "serial"
    workers: int = 2
    chunk_windows: int = 32
    scheduler: str | None = None
    fail_fast: bool = False
    _where: str = field(default="[cohort]", repr=False)

    def __post_init__(self):
        _check_type(self._where, "parallel", self.parallel, (str,), '"serial", "processes" or "dask"')
        if self.parallel not in ("serial", "processes", "dask"):
            raise PipelineError(f'{self._where}: parallel must be "serial", "processes" or "dask", got '
                                f'{show(self.parallel)}')
        for k in ("workers", "chunk_windows"):
            v = getattr(self, k)
            _check_type(self._where, k, v, (int,), "a positive integer")
            if v < 1:
                raise PipelineError(f"{self._where}: {k} must be >= 1")
        if self.workers > MAX_WORKERS:
            raise PipelineError(f"{self._where}: workers must be <= {MAX_WORKERS} (local worker processes), "
                                f"got {self.workers}")
        if self.scheduler is not None:
            _check_type(self._where, "scheduler", self.scheduler, (str,), "an address string")
        _check_type(self._where, "fail_fast", self.fail_fast, (bool,), "true or false")


@dataclass(frozen=True)
class Pipeline:
    """A validated pipeline file."""

    name: str
    path: Path
    description: str = ""
    recordings: tuple = ()
    simulate: SimulateSpec | None = None
    preprocess: PreprocessSpec = field(default_factory=PreprocessSpec)
    windows: WindowSpec = field(default_factory=WindowSpec)
    estimate: EstimateSpec = field(default_factory=EstimateSpec)
    select: SelectSpec = field(default_factory=SelectSpec)
    sensitivity: SensitivitySpec = field(default_factory=SensitivitySpec)
    steer: tuple = ()
    control: ControlSpec | None = None
    scenarios: ScenarioSpec | None = None
    output: OutputSpec = field(default_factory=OutputSpec)
    cohort: CohortSpec = field(default_factory=CohortSpec)

    @property
    def has_data(self) -> bool:
        return bool(self.recordings) or self.simulate is not None

    def resolve(self, p: str) -> Path:
        """A path in the pipeline file, relative to the file's folder."""
        q = Path(p).expanduser()
        return q if q.is_absolute() else (self.path.parent / q)


_TOP = {"name", "description", "recordings", "simulate", "preprocess", "windows", "estimate", "select",
        "sensitivity", "steer", "control", "scenarios", "output", "cohort"}


def pipeline_from_dict(d: dict, path: Path) -> Pipeline:
    """Validate the dictionary form of a pipeline file."""
    where = str(path)
    unknown = sorted(set(d) - _TOP)
    if unknown:
        raise PipelineError(f"{where}: unknown key(s) {listing(unknown)} (allowed: {', '.join(sorted(_TOP))})")
    try:
        name = d.get("name", path.stem)
        _check_type(where, "name", name, (str,), "a string")
        _check_type(where, "description", d.get("description", ""), (str,), "a string")
        recs = d.get("recordings", [])
        if isinstance(recs, dict):
            recs = [recs]
        if not isinstance(recs, list):
            raise PipelineError(f"{where}: recordings must be an array of tables [[recordings]]")
        recordings = tuple(_table(f"{where} [[recordings]] #{i + 1}", RecordingSpec, r) for i, r in enumerate(recs))
        if recordings and "simulate" in d:
            raise PipelineError(f"{where}: give either [[recordings]] or [simulate], not both")
        steer = d.get("steer", [])
        if isinstance(steer, dict):
            steer = [steer]
        if not isinstance(steer, list):
            raise PipelineError(f"{where}: steer must be an array of tables [[steer]]")
        steers = tuple(_table(f"{where} [[steer]] #{i + 1}", SteerSpec, s) for i, s in enumerate(steer))
        names = [s.name for s in steers]
        if len({n.lower() for n in names}) != len(names):  # folder names, also on case-insensitive disks
            raise PipelineError(f"{where}: [[steer]] names must be unique, got {listing(names)}")
        p = Pipeline(
            name=name, path=path, description=str(d.get("description", "")),
            recordings=recordings,
            simulate=_table(f"{where} [simulate]", SimulateSpec, d["simulate"]) if "simulate" in d else None,
            preprocess=_table(f"{where} [preprocess]", PreprocessSpec, d.get("preprocess")),
            windows=_table(f"{where} [windows]", WindowSpec, d.get("windows")),
            estimate=_table(f"{where} [estimate]", EstimateSpec, d.get("estimate")),
            select=_table(f"{where} [select]", SelectSpec, d.get("select")),
            sensitivity=_table(f"{where} [sensitivity]", SensitivitySpec, d.get("sensitivity")),
            steer=steers,
            control=_table(f"{where} [control]", ControlSpec, d["control"]) if "control" in d else None,
            scenarios=_table(f"{where} [scenarios]", ScenarioSpec, d["scenarios"]) if "scenarios" in d else None,
            output=_table(f"{where} [output]", OutputSpec, d.get("output")),
            cohort=_table(f"{where} [cohort]", CohortSpec, d.get("cohort")),
        )
    except TypeError as exc:  # wrong value types deep inside a table
        raise PipelineError(f"{where}: {exc}") from None
    rec_names = [recording_name(r) for r in p.recordings]
    if len({n.lower() for n in rec_names}) != len(rec_names):
        dup = sorted({n for n in rec_names if [m.lower() for m in rec_names].count(n.lower()) > 1})
        raise PipelineError(f"{where}: two [[recordings]] would share the output folder {listing(dup)}; "
                            "give each a distinct name = \"...\"")
    if p.control is not None and not p.has_data:
        raise PipelineError(f"{where}: [control] needs [[recordings]] or [simulate] (it analyses the pre-ictal "
                            "model selected from the data)")
    if any(s.source == "selected" for s in p.steer) and not p.has_data:
        raise PipelineError(f"{where}: [[steer]] source = \"selected\" needs [[recordings]] or [simulate]")
    for r in (r for r in p.recordings if r.path is not None):  # a dataset is checked when fetched
        if not p.resolve(r.path).exists():
            raise PipelineError(f"{where}: recording not found: {r.path} (resolved to {p.resolve(r.path)})")
        check_input_file(p.resolve(r.path), f"{where}: recording", PipelineError, allow_dir=True)
    return p


def load_pipeline(path) -> Pipeline:
    """Read and validate a pipeline TOML file."""
    path = Path(path)
    d = loads_toml(read_config_text(path, "pipeline file", PipelineError), str(path), PipelineError)
    return pipeline_from_dict(d, path)


def recording_name(spec) -> str:
    """The folder name of a recording's outputs: ``name``, or one derived from the file name."""
    from ..safety import safe_name

    if spec.name is not None:
        return spec.name
    dataset = getattr(spec, "dataset", None)  # a registered dataset instead of a path
    return safe_name(dataset if dataset else Path(spec.path).name.split(".")[0])
