"""Command-line interface: ``ecogsteer steer | estimate | run``.

Invalid input exits with status 2 and one line naming the problem; no traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from . import __version__

log = logging.getLogger("ecogsteer")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one clear line, exit 2
        self.exit(2, f"ecogsteer: error: {message}\n")


def _cmd_steer(args) -> int:
    from .design import steer
    from .problem import load_problem
    from .results import write_steering

    problem = load_problem(args.problem)
    result = steer(problem)
    write_steering(args.out, result)
    s = result.summary
    print(f"{problem.name}: status={s['status']} final_error={s['final_error']:.3g} "
          f"rank={s['reachability_rank']} -> {Path(args.out) / 'steering.npz'}")
    return 0


def _cmd_estimate(args) -> int:
    from .workflow import estimate_from_args

    return estimate_from_args(args)


def _cmd_run(args) -> int:
    from .runner import run_from_args

    return run_from_args(args)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="ecogsteer", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"ecogsteer {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("steer", help="design the inputs that steer one network into another")
    s.add_argument("problem", help="steering problem (.toml or .json, see contracts)")
    s.add_argument("--out", required=True, help="output folder for steering.npz and summary.json")
    s.set_defaults(func=_cmd_steer)

    e = sub.add_parser("estimate", help="fit one fractional-order network per window of a recording")
    e.add_argument("recording", help="EDF/BDF, BrainVision .vhdr, FIF, BIDS iEEG path, or .mat")
    e.add_argument("--out", required=True, help="output folder for estimates.npz and windows.csv")
    try:
        from .workflow import add_estimate_arguments
    except ImportError:  # estimation workflow not available
        add_estimate_arguments = None
    if add_estimate_arguments is not None:
        add_estimate_arguments(e)
    e.set_defaults(func=_cmd_estimate)

    r = sub.add_parser("run", help="run a pipeline (.toml) from data to steering, report and Rerun log")
    r.add_argument("pipeline", help="pipeline file, e.g. pipelines/demo.toml")
    r.add_argument("--out", required=True, help="output folder")
    try:
        from .runner import add_run_arguments
    except ImportError:
        add_run_arguments = None
    if add_run_arguments is not None:
        add_run_arguments(r)
    r.set_defaults(func=_cmd_run)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("ecogsteer: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as exc:  # invalid input: one line, no traceback
        if args.verbose:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"ecogsteer: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
