"""Command-line interface: ``ecogsteer steer | estimate | control | run``.

Invalid input exits with status 2 and one line naming the problem; no traceback.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
import threading
import warnings
from pathlib import Path

from . import __version__

log = logging.getLogger("ecogsteer")

#: Options that must be > 0 (float or int), and >= 0.
_POSITIVE = {"window", "step", "sfreq", "resample", "alpha_max", "horizon", "workers", "n_channels", "l_freq",
             "h_freq", "notch", "lam", "horizon_seconds", "actuators", "permutations", "energy_max_channels"}
_NON_NEGATIVE = {"onset", "offset", "t_min", "t_max", "seed"}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one clear line, exit 2
        self.exit(2, f"ecogsteer: error: {message}\n")


def _cmd_steer(args) -> int:
    from .errors import ProblemError
    from .safety import check_input_file

    # a missing or unreadable file is reported before NumPy, SciPy and Numba load (issue 23: <= 0.15 s)
    check_input_file(args.problem, "problem file", ProblemError)
    from .core.design import steer
    from .core.problem import load_problem
    from .io.results import write_steering

    from .atomic import ResultSet, output_lock
    from .safety import check_memory, steering_memory

    problem = load_problem(args.problem)
    check_memory(steering_memory(problem.network.n, problem.network.p, problem.horizon, problem.method),
                 f"{args.problem}: steering over horizon = {problem.horizon} ({problem.network.n} states, "
                 f"{problem.network.p} inputs, method {problem.method})")
    with output_lock(args.out, "ecogsteer steer") as out, ResultSet(out, "steer") as rs:
        result = steer(problem)
        write_steering(rs.staging, result)
    s = result.summary
    for line in steer_report_lines(problem.name, s):
        _say(line)
    _say(f"  -> {Path(args.out) / 'steering.npz'}, {Path(args.out) / 'summary.json'}")
    return 0


def _g(v, fmt=".3g"):
    return "n/a" if v is None else format(v, fmt)


def steer_report_lines(name, s) -> list[str]:
    """What ``ecogsteer steer`` prints: status, verified error, amplification, feedback, then the message."""
    def sec(steps):
        return (f" ({steps / s['sfreq']:.3g} s)" if s.get("sfreq") and steps is not None else "")
    ver = s.get("verification", {})
    lines = [f"{name}: status={s['status']} final_error={_g(s['final_error'])} "
             f"(relative {_g(s['final_error_relative'])}, tolerance {s.get('tolerance', 0):g}, "
             f"verified in double-double to {_g(ver.get('accuracy_relative'), '.1g')}) "
             f"rank={s['reachability_rank']} horizon={s['horizon']}{sec(s['horizon'])}"]
    orig = s.get("amplification_original")
    if orig:
        growth = "beyond 1e308" if orig["growth_overflows"] else _g(orig["growth"])
        ef = orig["e_folding_steps"]
        lines.append(f"  original network amplifies by {growth} over the horizon"
                     + (f", e-folding {ef:.3g} steps{sec(ef)}" if ef else "")
                     + f"; open-loop floor {_g(s.get('open_loop_limit_relative'), '.2g')}"
                     + (f"; longest accurate open-loop horizon {s['longest_accurate_horizon']} steps"
                        f"{sec(s['longest_accurate_horizon'])}" if s.get("longest_accurate_horizon") is not None else ""))
    if s.get("feedback"):
        fb = s["feedback"]
        lines.append(f"  feedback form: status={fb['status']} final_error relative {_g(fb['final_error_relative'])}, "
                     f"closed-loop amplification {_g(fb['amplification'])}")
    if s["status"] != "ok":
        lines.append(f"  {s['message']}")
    return lines


def _say(text: str) -> None:
    """Print one line of results (user names inside are escaped for the terminal)."""
    from .safety import escape_controls

    print(escape_controls(text))


def _default_workers() -> int:
    """CPUs this process may run on (the affinity mask, else ``os.cpu_count()``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _positive_workers(n: int) -> int:
    if n < 1:
        raise ValueError(f"--workers must be at least 1, got {n}")
    return n


def _cmd_estimate(args) -> int:
    from .atomic import ResultSet, output_lock
    from .pipeline.estimate import write_estimates

    recording = args.recording
    if args.allow_external or args.export_problem:  # opened here (see below); channels are selected by it
        from .io.recording import read_recording
        recording = read_recording(args.recording, channels=args.channels, n_channels=args.n_channels,
                                   onset=args.onset, offset=args.offset, sfreq=args.sfreq, soz=args.soz,
                                   allow_external=args.allow_external)
    # --allow-external: estimate_recording's own reader follows no links out of the folder;
    # --export-problem: the selection needs an onset: say so before estimating, not after
    if args.export_problem and recording.onset is None:
        from .errors import SelectionError

        raise SelectionError(f"--export-problem needs a seizure onset, but {Path(args.recording).name} has "
                             "none (no annotation or BIDS event): pass --onset SECONDS")
    pre, ictal = _point_or_range(args.pre, "--pre"), _point_or_range(args.ictal, "--ictal")
    with output_lock(args.out, "ecogsteer estimate") as out, ResultSet(out, "estimate") as rs:
        # the windows' results go to disk as they are fitted (hidden: not part of the set), so that a
        # recording longer than memory is estimated in bounded memory; an error leaves nothing behind
        with rs.scratch(".windows-") as spill:
            result = _estimate(args, recording, args.memory, spill_dir=spill)
            if args.export_problem:  # select before writing
                import warnings

                from .estimation.selection import export_problem, select_models

                pre_m, ictal_m = select_models(result, pre=pre, ictal=ictal)
            if args.layout == "bids":
                from .io.bids import bids_entities, write_estimate_derivatives

                ent = bids_entities(args.recording, subject=args.subject, session=args.session)
                with rs.scratch(".flat-") as flat:
                    staged = write_estimate_derivatives(rs.staging, ent, write_estimates(flat, result))
                staged = {"estimates": staged["estimates"]}
            else:
                staged = write_estimates(rs.staging, result)
            summary = _estimate_summary(args, result)
    files = {k: Path(args.out) / v.relative_to(rs.staging) for k, v in staged.items()}
    if args.export_problem:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # printed below, once
            path = export_problem(args.export_problem, pre_m, ictal_m, horizon=args.horizon,
                                  name=Path(args.export_problem).stem)  # states in ecogsteer.units.STEERING_UNITS
        from .core.problem import INLINE_CHANNELS

        beside = f" (arrays in {path.with_suffix('.npz').name})" if pre_m.alpha.size > INLINE_CHANNELS else ""
        _say(f"steering problem (pre-ictal: {pre_m.description} -> ictal: {ictal_m.description}; "
             f"states in µV): {path}{beside}")
        for w in pre_m.warnings + ictal_m.warnings:
            print(f"warning: {w}", file=sys.stderr)
    _say(summary + f" -> {files['estimates']}")
    return 0


def _estimate_summary(args, result) -> str:
    """The line ``ecogsteer estimate`` prints (without the output path)."""
    import numpy as np

    a = result.alpha
    q = result.flagged
    return (f"{Path(args.recording).name}: {result.n_windows} windows x {a.shape[1]} channels, "
            f"alpha {a.min():.3f} … {a.max():.3f}, median R² {float(np.median(result.r2_overall)):.3f}; "
            f"flagged channel-windows: {int(q.sum())} of {q.size} "
            f"({int(result.flag('ambiguous').sum())} with a two-valued alpha); "
            f"bad channels: {', '.join(result.bad_channels) or 'none'}"
            + (f"; kept despite detection: {', '.join(result.kept_channels)}" if result.kept_channels else "")
            + (f"; onset zone: {', '.join(result.soz_channels)}" if result.soz_channels else ""))


def _estimate(args, recording, memory_text, memory_flag: str = "--memory", spill_dir=None):
    """``estimate_recording`` with the options of ``_add_estimate_arguments`` (``recording``: a path or opened)."""
    from .estimation.profile import DEFAULT_ALPHA_MAX
    from .estimation.window import DEFAULT_LAM_SCALE
    from .preprocessing.preprocess import Preprocessing
    from .pipeline.estimate import estimate_recording

    prep = Preprocessing(notch=args.notch, l_freq=args.l_freq, h_freq=args.h_freq, car=args.car,
                         resample_to=args.resample, detect_bads=not args.keep_bads, demean=True,
                         drop_extreme=args.drop_extreme, keep_soz=not args.drop_soz)
    memory = None if memory_text is None else ("full" if memory_text == "full" else _int(memory_text, memory_flag))
    opened = recording is not args.recording
    return estimate_recording(
        recording, window=args.window, step=args.step,
        channels=None if opened else args.channels, n_channels=None if opened else args.n_channels,
        estimator=args.estimator, memory=memory, history=_history(args.history), preprocessing=prep,
        onset=args.onset, offset=args.offset, sfreq=args.sfreq, t_min=args.t_min, t_max=args.t_max,
        alpha_max=DEFAULT_ALPHA_MAX if args.alpha_max is None else args.alpha_max,
        unknown_inputs=args.unknown_inputs, lam=args.lam,
        lam_scale=DEFAULT_LAM_SCALE if args.lam_scale is None else args.lam_scale,
        soz=None if opened else args.soz, ci=not args.no_ci, progress=not args.no_progress, parallel="auto",
        coupling=args.coupling,
        workers=_default_workers() if args.workers is None else _positive_workers(args.workers), spill_dir=spill_dir)


def _cmd_control(args) -> int:
    from .atomic import ResultSet, output_lock
    from .pipeline.control import DEFAULT_HORIZON_SECONDS, analyse_estimates, analyse_problem, write_control

    memory = None if args.memory in (None, "full") else _int(args.memory, "--memory")
    metrics = ["average"] + ([] if args.no_modal else ["modal"]) + ([] if args.no_energy else ["energy"])
    common = dict(actuators=args.actuators, objective=args.objective, metrics=metrics,
                  n_permutations=args.permutations, seed=args.seed, energy_max_channels=args.energy_max_channels)
    src = Path(args.recording)
    if src.suffix.lower() in (".toml", ".json"):
        from .core.problem import load_problem

        for flag, v in (("--horizon-seconds", args.horizon_seconds), ("--pre", args.pre), ("--ictal", args.ictal),
                        ("--no-map", args.no_map or None)):
            if v is not None:
                raise ValueError(f"{flag} applies to a recording, not to a problem file ({src.name})")
        problem = load_problem(src)
        soz = args.soz
        if soz is not None:
            names = [f"x{i + 1}" for i in range(problem.network.n)]
            unknown = [c for c in soz if c not in names]
            if unknown:
                raise ValueError(f"--soz: {unknown[0]!r} is not a state of {src.name} (names x1 … x{len(names)})")
        analysis = analyse_problem(problem, horizon=args.horizon,
                                   memory="problem" if args.memory is None else memory, onset_zone=soz, **common)
    else:
        if args.horizon is not None and args.horizon_seconds is not None:
            raise ValueError("give --horizon (steps) or --horizon-seconds, not both")
        result = _estimate(args, args.recording, args.estimate_memory, "--estimate-memory")
        if result.onset is None:
            raise ValueError(f"{src.name} has no seizure onset (no annotation or BIDS event): pass --onset SECONDS "
                             "(the pre-ictal and ictal models are selected around it)")
        hs = None if args.horizon is not None else (args.horizon_seconds or DEFAULT_HORIZON_SECONDS)
        analysis = analyse_estimates(result, horizon_seconds=hs, horizon=args.horizon,
                                     pre=_point_or_range(args.pre, "--pre"),
                                     ictal=_point_or_range(args.ictal, "--ictal"), time_resolved=not args.no_map,
                                     map_energies=not args.no_map_energies, memory=memory, **common)
    with output_lock(args.out, "ecogsteer control") as out, ResultSet(out, "control") as rs:
        write_control(rs.staging, analysis)
    for line in control_report_lines(src.name, analysis):
        _say(line)
    _say(f"  -> {Path(args.out) / 'control.csv'}, {Path(args.out) / 'control.npz'}, "
         f"{Path(args.out) / 'control.json'}")
    return 0


def control_report_lines(name, a) -> list[str]:
    """What ``ecogsteer control`` prints: the horizon, the top electrodes, the set, the onset-zone AUC."""
    import numpy as np

    top = np.argsort(-a.average)[:3]
    sec = f" ({a.horizon_seconds:.3g} s)" if a.horizon_seconds else ""
    lines = [f"{name}: {a.n} electrodes, horizon {a.horizon} steps{sec}; highest average controllability: "
             + ", ".join(f"{a.channels[i]} {a.average[i]:.3g}" for i in top)]
    if a.modal is None:
        lines.append(f"  modal controllability not written: {a.missing.get('modal_controllability')}")
    if a.energies is not None:
        lines.append(f"  single-electrode steering energies verified for {int(a.energies['verified'].sum())} "
                     f"of {a.n} electrodes")
    if a.selection is not None:
        s = a.selection
        gap = "" if s.gap is None else f", greedy gap at k = {len(s.chosen)}: {float(s.gap[-1]):.3g}"
        lines.append(f"  actuators (greedy {s.objective}, k = {len(s.chosen)}): "
                     + ", ".join(a.channels[i] for i in s.chosen) + gap)
    for col, st in a.onset_stats.items():
        lines.append(f"  onset zone vs others, {col}: AUC {st.auc:.3f}, permutation p = {st.p_value:.3g} "
                     f"({st.n_onset} vs {st.n_other} electrodes; exploratory)")
    return lines


def _history(text):
    if text == "window":
        return "window"
    try:
        return float(text)
    except ValueError:
        raise ValueError(f'--history must be seconds or "window", got {text!r}') from None


def _point_or_range(values, option):
    if values is None:
        return None
    if len(values) not in (1, 2):
        raise ValueError(f"{option} takes one time (a single window) or two (a range), got {len(values)}")
    return float(values[0]) if len(values) == 1 else (float(values[0]), float(values[1]))


def _int(text, option):
    try:
        return int(text)
    except ValueError:
        raise ValueError(f'{option} must be "full" or an integer, got {text!r}') from None


def _add_estimate_arguments(e, *, steering: bool = True) -> None:
    """The options of ``ecogsteer estimate``; ``steering=False`` (``ecogsteer control``): without the
    problem export, the layout and ``--memory``/``--horizon`` (which ``control`` uses for the control model)."""
    e.add_argument("--window", type=float, default=1.0, help="window length in seconds (default 1)")
    e.add_argument("--step", type=float, default=None, help="step between windows in seconds (default: window)")
    e.add_argument("--channels", nargs="+", default=None, metavar="NAME", help="use exactly these channels")
    e.add_argument("--n-channels", type=int, default=None, metavar="N", help="use the first N good channels")
    e.add_argument("--estimator", choices=("profile", "wavelet"), default="profile",
                   help="profile likelihood (default, consistent) or Reed/Gupta's Haar wavelet slope")
    e.add_argument("--coupling", choices=("auto", "ridge", "lasso", "uncoupled", "ls"), default=None,
                   help="estimator of A given alpha: auto (default with --estimator profile: the ridge path from "
                        "least squares to no coupling, penalty by forward validation), ridge, lasso, uncoupled or "
                        "ls (least squares, Reed et al.; default with --estimator wavelet)")
    e.add_argument("--memory" if steering else "--estimate-memory", default=None,
                   help='GL lags of the estimation: "full" or an integer (default: estimator default)')
    e.add_argument("--history", default="window",
                   help='seconds of preceding samples used as memory, or "window" (default: as long as the '
                        'window, where the recording has them; 0: none, as Reed et al.)')
    e.add_argument("--alpha-max", type=float, default=None, help="upper end of the alpha search (profile; default 2.5)")
    e.add_argument("--unknown-inputs", action="store_true", help="also estimate sparse unknown inputs (LASSO)")
    e.add_argument("--lam", type=float, default=None,
                   help="absolute LASSO weight, in the data's units (0.5: the published code); default: "
                        "scale-free, --lam-scale x the robust SD of the residuals")
    e.add_argument("--lam-scale", type=float, default=None, metavar="C",
                   help="scale-free LASSO weight lambda = C x residual SD (default 3)")
    e.add_argument("--no-ci", action="store_true", help="skip the profile-likelihood intervals")
    e.add_argument("--onset", type=float, default=None, help="seizure onset in seconds (overrides the file)")
    e.add_argument("--offset", type=float, default=None, help="seizure offset in seconds")
    e.add_argument("--sfreq", type=float, default=None, help="sampling rate, for .mat files without Fs")
    e.add_argument("--t-min", type=float, default=None, help="analyse from this time (s)")
    e.add_argument("--t-max", type=float, default=None, help="analyse up to this time (s)")
    e.add_argument("--notch", type=float, nargs="+", default=None, metavar="HZ", help="notch frequencies")
    e.add_argument("--l-freq", type=float, default=None, help="band-pass low edge (Hz)")
    e.add_argument("--h-freq", type=float, default=None, help="band-pass high edge (Hz)")
    e.add_argument("--car", action="store_true", help="common-average reference")
    e.add_argument("--resample", type=float, default=None, metavar="HZ", help="resample to this rate")
    e.add_argument("--keep-bads", action="store_true", help="do not drop flat/implausible channels "
                                                               "(non-finite ones are always dropped)")
    e.add_argument("--drop-extreme", action="store_true",
                   help="also drop channels of extreme (but plausible) amplitude (default: reported, kept)")
    e.add_argument("--soz", nargs="+", default=None, metavar="NAME",
                   help="seizure-onset-zone channels (default: the file's labels, e.g. .rda sozNames)")
    e.add_argument("--drop-soz", action="store_true",
                   help="let bad-channel detection drop onset-zone channels (default: kept and reported)")
    e.add_argument("--allow-external", action="store_true",
                   help="follow links out of the recording's folder (BrainVision DataFile, HDF5 external links)")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    e.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes for long recordings (from 256 windows on; default: the CPUs "
                        "available; 1: serial)")
    e.add_argument("--pre", type=float, nargs="+", default=None, metavar="S",
                   help="pre-ictal model: a range START STOP from the onset (s; default -60 -10: the median of "
                        "its unflagged windows), or one time (a single window, e.g. the paper's -12)")
    e.add_argument("--ictal", type=float, nargs="+", default=None, metavar="S",
                   help="ictal model: a range (default 10 50, clipped to the offset) or one time (the paper's 48)")
    if not steering:
        return
    e.add_argument("--export-problem", default=None, metavar="FILE",
                   help="also write the pre-ictal -> ictal steering problem (.toml/.json) for `ecogsteer steer`")
    e.add_argument("--horizon", type=int, default=100, help="horizon T of the exported problem (default 100)")
    e.add_argument("--layout", choices=("flat", "bids"), default="flat",
                   help="flat: files in --out (default); bids: --out is a BIDS root, files go to "
                        "OUT/derivatives/ecogsteer/sub-*/[ses-*/]ieeg/..._desc-dtlfon_*")
    e.add_argument("--subject", default=None, help="BIDS subject label (--layout bids; default: from the file name)")
    e.add_argument("--session", default=None, help="BIDS session label (--layout bids)")


def _cmd_run(args) -> int:
    from .pipeline.run import run_from_args

    return run_from_args(args)


def _add_run_arguments(parser) -> None:
    """Options of ``ecogsteer run`` (here, not in :mod:`ecogsteer.pipeline.run`: every command builds
    the whole parser, and importing the pipeline modules costs ~40 ms of each ``ecogsteer steer``)."""
    parser.add_argument("--rerun", nargs="+", metavar="MODE", default=None,
                        help="save (default: DIR/recording.rrd) | spawn | connect URL | off")
    parser.add_argument("--parallel", choices=("serial", "processes", "dask"), default=None,
                        help="per-window estimation serially, on --workers local processes, or on Dask "
                             "distributed (a LocalCluster, or --scheduler)")
    parser.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler (implies "
                        "--parallel dask)")
    parser.add_argument("--workers", type=int, default=None, help="local worker processes (processes, or the "
                        "LocalCluster of dask)")
    parser.add_argument("--pdf", action="store_true", default=None, help="also write report.pdf")
    parser.add_argument("--no-report", action="store_true", help="skip the HTML report")
    parser.add_argument("--no-cache", action="store_true", help="recompute every window")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--fail-fast", action="store_true",
                        help="stop at the first recording that cannot be analysed (default: a cohort goes on, "
                             "lists the failed recordings in run.json and the report, and exits with status 3)")
    parser.add_argument("--layout", choices=("flat", "bids"), default=None,
                        help="flat: every output in DIR (default); bids: DIR is a BIDS root, results go to "
                             "DIR/derivatives/ecogsteer/sub-*/[ses-*/]ieeg/..._desc-dtlfon_*")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="ecogsteer", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"ecogsteer {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging, and the traceback of an error")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("steer", help="design the inputs that steer one network into another")
    s.add_argument("problem", help="steering problem (.toml or .json, see contracts)")
    s.add_argument("--out", required=True, help="output folder for steering.npz and summary.json")
    s.set_defaults(func=_cmd_steer, _parser=s)

    e = sub.add_parser("estimate", help="fit one fractional-order network per window of a recording")
    e.add_argument("recording", help="EDF/BDF, BrainVision .vhdr, FIF, BIDS iEEG path, or .mat")
    e.add_argument("--out", required=True, help="output folder for estimates.npz and windows.csv")
    _add_estimate_arguments(e)
    e.set_defaults(func=_cmd_estimate, _parser=e)

    c = sub.add_parser("control", help="per-electrode controllability, steering energies, actuator sets and "
                                       "onset-zone statistics of a problem's network or a recording's models")
    c.add_argument("recording", metavar="RECORDING|PROBLEM",
                   help="a steering problem (.toml/.json: metrics of its [network], energies into its [target]) "
                        "or a recording (estimated first; the pre-ictal model, energies into the ictal model)")
    c.add_argument("--out", required=True, help="output folder for control.csv, control.npz and control.json")
    c.add_argument("--horizon", type=int, default=None, metavar="T",
                   help="horizon in steps (default: the problem's; recordings: --horizon-seconds)")
    c.add_argument("--horizon-seconds", type=float, default=None, metavar="S",
                   help="recordings: horizon in seconds, T = round(S x sampling rate) (default 0.1)")
    c.add_argument("--memory", default=None,
                   help='memory J of the control model: "full" (default for recordings) or an integer number of '
                        "lags (default for a problem: its memory)")
    c.add_argument("--actuators", type=int, default=4, metavar="K",
                   help="choose K electrodes by greedy selection (default 4, at most the number of electrodes)")
    c.add_argument("--objective", choices=("logdet", "trace", "lambda_min", "energy"), default="logdet",
                   help="of the actuator selection: maximise log det / trace / lambda_min of the Gramian, or "
                        "minimise the steering energy into the target (default logdet)")
    c.add_argument("--no-modal", action="store_true", help="skip modal controllability (it needs every mode)")
    c.add_argument("--no-energy", action="store_true", help="skip the single-electrode steering energies")
    c.add_argument("--energy-max-channels", type=int, default=16, metavar="N",
                   help="single-electrode steering energies only up to N channels (default 16: each is a full "
                        "design, and one input rarely reaches an arbitrary state of many channels)")
    c.add_argument("--no-map", action="store_true", help="recordings: skip the time-resolved map")
    c.add_argument("--no-map-energies", action="store_true",
                   help="recordings: the map without each window's energies into the ictal model and back")
    c.add_argument("--permutations", type=int, default=10_000, help="of the onset-zone p-values (default 10000)")
    c.add_argument("--seed", type=int, default=0, help="of the sampled permutations (default 0)")
    _add_estimate_arguments(c, steering=False)
    c.set_defaults(func=_cmd_control, _parser=c)

    r = sub.add_parser("run", help="run a pipeline (.toml) from data to steering, report and Rerun log")
    r.add_argument("pipeline", help="pipeline file, e.g. pipelines/demo.toml")
    r.add_argument("--out", required=True, help="output folder")
    _add_run_arguments(r)
    r.set_defaults(func=_cmd_run, _parser=r)
    for cmd in (s, e, c, r):  # -v also after the command name (the hint of the one-line errors says "-v")
        cmd.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                         help="debug logging, and the traceback of an error")
    return p


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every cleanup (staging folders, partial files, locks) runs."""


def _on_sigterm(signum, frame):
    raise _Terminated()


class _SafeFormatter(logging.Formatter):
    """Log lines with control characters escaped and a bounded length (user data appear in messages)."""

    def format(self, record):
        from .safety import terminal_line

        return terminal_line(super().format(record), limit=2000)


_PACKAGE = str(Path(__file__).resolve().parent)


def _showwarning(message, category, filename, lineno, file=None, line=None, *, verbose=False):
    """ecogsteer's own warnings as one log line; third-party ones (numpy RuntimeWarnings…) only with -v."""
    own = str(Path(filename).resolve()).startswith(_PACKAGE)
    if own or verbose:
        name = category.__name__ if verbose else "warning"
        logging.getLogger("ecogsteer").warning("%s: %s", name, message)


def _check_args(parser, args) -> None:
    """Refuse non-finite and out-of-range option values before anything runs, naming the flag."""
    sub = getattr(args, "_parser", None)
    for a in (sub._actions if sub is not None else ()):
        v = getattr(args, a.dest, None)
        if not a.option_strings or v is None or a.type not in (float, int):
            continue
        flag = a.option_strings[-1]
        for x in (v if isinstance(v, list) else [v]):
            if a.type is float and not math.isfinite(x):
                parser.error(f"{flag} must be a finite number, got {x!r}")
            if a.dest in _POSITIVE and (x <= 0 if a.type is float else x < 1):
                parser.error(f"{flag} must be {'> 0' if a.type is float else '>= 1'}, got {x:g}")
            if a.dest in _NON_NEGATIVE and x < 0:
                parser.error(f"{flag} must be >= 0, got {x:g}")
    for key in ("out", "export_problem"):
        v = getattr(args, key, None)
        if v is not None and not v.strip():
            parser.error(f"--{key.replace('_', '-')} must name a path, got {v!r}")
    for key in ("memory", "estimate_memory"):
        mem = getattr(args, key, None)
        if mem is not None and mem != "full" and not (mem.isdigit() and mem.isascii()):
            parser.error(f'--{key.replace("_", "-")} must be "full" or a non-negative integer, got {mem!r}')
    hist = getattr(args, "history", None)
    if hist is not None and hist != "window":
        try:
            h = float(hist)
        except ValueError:
            h = float("nan")
        if not (math.isfinite(h) and h >= 0):
            parser.error(f'--history must be "window" or a number of seconds >= 0, got {hist!r}')


def cli_spelling(message: str, parser) -> str:
    """``message`` with the Python keyword spellings of the parser's options written as its flags.

    ``pass sfreq=`` becomes ``pass --sfreq``, ``sfreq=500 Hz`` becomes ``--sfreq 500 Hz`` and
    ``allow_external=True`` becomes ``--allow-external``, for every option of every sub-command.
    """
    import re

    flags = {}
    stack = [parser]
    while stack:
        p = stack.pop()
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                stack.extend(a.choices.values())
            elif a.option_strings and a.dest not in ("help", "version"):
                long = [o for o in a.option_strings if o.startswith("--")]
                if long:
                    flags[a.dest] = (long[0], a.nargs == 0)
    for dest, (flag, is_switch) in flags.items():
        if is_switch:
            message = re.sub(rf"(?<![\w.-]){dest}=True\b", flag, message)
        message = re.sub(rf"(?<![\w.-]){dest}=(?=[\w'\"\[.-])", f"{flag} ", message)
        message = re.sub(rf"(?<![\w.-]){dest}=", flag, message)
    return re.sub(r"(--[\w-]+); \1\b", r"\1", message)


def main(argv=None) -> int:
    """Run the command line; returns the exit status: 0 ok, 2 invalid input, 1 internal error, 3 ``run``
    completed but some recordings of the cohort failed (listed in ``run.json``), 130/143 stopped."""
    from .safety import terminal_line

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        _check_args(parser, args)
    except SystemExit as exc:  # usage errors (one line, status 2), --help, --version
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    handler = logging.StreamHandler()
    handler.setFormatter(_SafeFormatter("%(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, handlers=[handler])
    if not args.verbose:
        os.environ.setdefault("RUST_LOG", "off")  # Rerun's own log lines; its errors reach us as exceptions
    main_thread = hasattr(signal, "SIGTERM") and threading.current_thread() is threading.main_thread()
    old_term = signal.signal(signal.SIGTERM, _on_sigterm) if main_thread else None
    old_show = warnings.showwarning
    warnings.showwarning = lambda *a, **k: _showwarning(*a, **k, verbose=args.verbose)

    def fail(prefix, exc, hint=""):
        msg = cli_spelling(str(exc), parser) if str(exc) else type(exc).__name__
        print(f"ecogsteer: {prefix}: {terminal_line(msg)}{hint}", file=sys.stderr)

    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("ecogsteer: interrupted", file=sys.stderr)
        return 130
    except _Terminated:
        print("ecogsteer: terminated", file=sys.stderr)
        return 143
    except MemoryError as exc:
        if args.verbose:
            raise
        fail("error", f"out of memory{': ' + str(exc) if str(exc) else ''} (the request is too large for "
             "this machine)")
        return 2
    except (ValueError, OSError) as exc:  # invalid input (EcogsteerError is a ValueError): one line
        if args.verbose:
            raise
        fail("error", exc)
        return 2
    except Exception as exc:  # a bug: still one line, the traceback with -v
        if args.verbose:
            raise
        fail("internal error", f"{type(exc).__name__}: {exc}", " (rerun with -v for the traceback)")
        return 1
    finally:
        warnings.showwarning = old_show
        if main_thread:
            signal.signal(signal.SIGTERM, old_term)


if __name__ == "__main__":
    sys.exit(main())
