"""Run every benchmark, print the table and write ``benchmarks/results.md``.

Each benchmark times its baseline and ecogsteer in this process on the same
data (see the module docstrings of ``bench_*.py``).  If
``benchmarks/bench_estimation.py`` exists, its ``run()`` is called too; it
returns a list of :class:`common.Row` (or of dicts with the same fields).
"""

from __future__ import annotations

import common  # noqa: F401  (before NumPy)

import importlib.util
import os
import sys
import time
from pathlib import Path

from common import ROOT, Row, machine, table

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

MODULES = ["bench_steering", "bench_simulation", "bench_qp", "bench_verify", "bench_control", "bench_modes",
           "bench_rerun"]


def _rows(module_name):
    module = importlib.import_module(module_name)
    return [r if isinstance(r, Row) else Row(**r) for r in module.run()]


#: Heading of the section ``make bench`` rewrites; every other section of results.md (the measurements
#: written by hand for an issue, with their dates and load) is kept below it, in order.
_LAST = "## Last `make bench` run:"


def _with_history(last: str, previous: str) -> str:
    """results.md: the title, this run's section, then the previous file's other sections unchanged."""
    body = previous.split("\n", 1)[1] if previous.startswith("# ") else previous
    kept = [sec for sec in ("\n" + body).split("\n## ")[1:] if not ("## " + sec).startswith(_LAST)]
    return ("# ecogsteer benchmarks\n\n" + last.rstrip("\n") + "\n"
            + "".join("\n## " + sec.rstrip("\n") + "\n" for sec in kept))


def main():
    from ecogsteer.atomic import atomic_write_text

    t0 = time.perf_counter()
    info = machine()
    print("machine: " + ", ".join(f"{k} = {v}" for k, v in info.items()), flush=True)
    load_start = os.getloadavg()
    names = list(MODULES)
    if (HERE / "bench_estimation.py").exists() and importlib.util.find_spec("bench_estimation"):
        names.append("bench_estimation")
    names.append("bench_scaling")  # after bench_estimation: its duration curve uses the recording runs
    names.append("bench_faults")  # a cohort with faults injected (issue 22): throughput and peak memory
    rows = []
    for name in names:
        print(f"--- {name}", flush=True)
        rows += _rows(name)
    elapsed = time.perf_counter() - t0
    print()
    print(table(rows))
    notes = "\n".join(f"- **{r.name}**: {r.note}" for r in rows if r.note)
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    md = (f"{_LAST} {stamp}\n\n"
          "Baseline and ecogsteer timed in the same process on the same data "
          "(best of several runs after a warm-up).\n\n"
          + table(rows, markdown=True) + "\n\n" + notes + "\n\n"
          "Machine: " + "; ".join(f"{k}: {v}" for k, v in info.items())
          + f"; load average (1, 5, 15 min) at the start {', '.join(f'{v:.1f}' for v in load_start)}, "
            f"at the end {', '.join(f'{v:.1f}' for v in os.getloadavg())}"
          + f".\n\nTotal run time {elapsed:.0f} s.\n")
    scaling = HERE / "scaling.md"
    if scaling.exists():  # the cost curves (bench_scaling), with the figure beside them
        md += "\n### Cost curves\n\n" + scaling.read_text().split("\n", 2)[2].strip() + "\n"
    faults = HERE / "faults.md"
    if faults.exists():  # the cohort with faults injected (bench_faults), its failure rows
        md += "\n### Faults at scale\n\n" + faults.read_text().split("\n", 2)[2].strip() + "\n"
    path = ROOT / "benchmarks" / "results.md"
    path = atomic_write_text(path, _with_history(md, path.read_text() if path.exists() else ""))
    print(f"\nwrote {path.relative_to(ROOT)} ({elapsed:.0f} s)")
    return 0 if all(r.met for r in rows) else 1


if __name__ == "__main__":
    main()
    sys.exit(0)
