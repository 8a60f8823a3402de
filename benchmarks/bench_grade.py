"""Benchmark: a hidden grade of the solution, sandboxed now against cf26c80's unsandboxed one.

    python benchmarks/bench_grade.py [--pairs N] [--baseline DIR]

- **now**: this tree's ``python -m aerial_mobility.instructor.grade ROOT --hidden`` (as root:
  the student's code in a jailed worker of its own uid, the tests in the trusted process);
- **cf26c80**: the same command in the tree at commit cf26c80 (from ``git archive``, or
  ``--baseline DIR``), which ran the tests and the student's code in one process (as root:
  with its ``--as-root``, which runs them as root rather than as ``nobody``).

The two sides alternate (now, cf26c80, cf26c80, now, ...), N pairs; the script prints each
run's wall and CPU seconds (``cpu_count``: every process the command started) with the load
average, then both medians and their ratio (target: now / cf26c80 <= 1.2). Both must score 100.
"""
import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import cpu_count  # benchmarks/, next to this script

ROOT = Path(__file__).resolve().parents[1]
BASELINE_COMMIT = "cf26c80"


def baseline_tree(folder):
    """The project at cf26c80 under ``folder`` (git archive)."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", BASELINE_COMMIT],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


def run(tree, extra):
    """One grade of ``tree``'s own solution: (wall s, CPU s, total points, load before)."""
    load = os.getloadavg()[0]
    proc, wall, cpu = cpu_count.run(
        [sys.executable, "-m", "aerial_mobility.instructor.grade", str(tree), "--hidden",
         *extra], cwd=tree, capture_output=True, text=True,
        env=dict(os.environ, PYTHONPATH=str(tree)), timeout=3600)
    found = re.search(r"^total\s+([\d.]+) / 100", proc.stdout, re.M)
    if proc.returncode != 0 or not found:
        raise SystemExit(f"bench_grade: the grade of {tree} failed:\n{proc.stderr[-2000:]}")
    return wall, cpu, float(found.group(1)), load


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--pairs", type=int, default=3, help="runs of each side (default 3)")
    parser.add_argument("--baseline", metavar="DIR",
                        help=f"the tree at {BASELINE_COMMIT} (default: git archive to a "
                             "temporary folder)")
    args = parser.parse_args(argv)
    if args.pairs < 1:
        parser.error("--pairs must be at least 1")
    with tempfile.TemporaryDirectory(prefix="am_bench_grade_") as tmp:
        old = Path(args.baseline) if args.baseline else baseline_tree(Path(tmp))
        old_extra = ["--as-root"] if os.geteuid() == 0 else []     # its tests as root
        sides = {"now": (ROOT, []), BASELINE_COMMIT: (old, old_extra)}
        times = {name: [] for name in sides}
        for i in range(args.pairs):
            order = list(sides) if i % 2 == 0 else list(reversed(sides))
            for name in order:
                wall, cpu, total, load = run(*sides[name])
                times[name].append((wall, cpu))
                print(f"pair {i + 1} {name:8s} {wall:7.1f} s wall {cpu:7.1f} s CPU  "
                      f"total {total:g}  load {load:.1f}", flush=True)
                if total != 100:
                    raise SystemExit(f"bench_grade: {name} scored the solution {total}, not 100")
    medians = {name: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v))
               for name, v in times.items()}
    for name, (wall, cpu) in medians.items():
        print(f"median {name:8s} {wall:7.1f} s wall {cpu:7.1f} s CPU")
    now, old = medians["now"], medians[BASELINE_COMMIT]
    print(f"ratio now / {BASELINE_COMMIT}: {now[0] / old[0]:.2f} wall, {now[1] / old[1]:.2f} CPU "
          f"(target <= 1.2); load average {os.getloadavg()[0]:.1f} at the end; "
          f"{cpu_count.HOW}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
