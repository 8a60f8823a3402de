"""Benchmark: a class on two workers against the same submissions graded one by one.

    python benchmarks/bench_classgrade.py                     # 40 submissions, --hidden
    python benchmarks/bench_classgrade.py --n 12 --quick      # public tests only

The class: the solution, the release (a student who did nothing) and N - 2 entries of the
mistakes catalogue (``instructor/mutations.py``: realistic mistakes and correct rewrites),
one folder per student. It is cut into rounds of ``--round`` submissions; each round is
graded by both sides, one right after the other, the side that goes first alternating
from round to round (so that a change of the machine's load falls on both):

- **class**: ``grade ROUND --class --out DIR --workers W --force`` (the pool and the fork
  server; a fresh class per round, so its start-up and its last, lone grade are paid once
  per round, not once per class: the ratio is if anything too high);
- **one by one**: ``grade SUB --json PATH`` (this tree's single grade) on each submission of
  the round in turn.

Printed: wall and CPU seconds per side (CPU: ``cpu_count``, every process each command
started, the graded ones included), the ratio class / one by one, the load average around
each round, and whether both sides gave every submission the same total.
"""
import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from aerial_mobility.instructor import mutations  # noqa: E402
from aerial_mobility.instructor.grading import student_files  # noqa: E402

import cpu_count  # noqa: E402  (benchmarks/, next to this script)

GRADE = [sys.executable, "-m", "aerial_mobility.instructor.grade"]


def build_class(folder, n):
    """The solution, the release and n - 2 catalogue entries spread over every problem."""
    release = folder.parent / "release"
    subprocess.run(GRADE[:2] + ["aerial_mobility.instructor.release", str(release)],
                   cwd=ROOT, check=True, capture_output=True)
    catalogue = mutations.CATALOGUE
    chosen = catalogue[::max(1, len(catalogue) // max(1, n - 2))][:n - 2]
    mutations.apply(mutations.Mutation("solution", "", "", "", ()), folder / "s00_solution")
    for rel in student_files():
        (folder / "s01_release" / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(release / rel, folder / "s01_release" / rel)
    names = ["s00_solution", "s01_release"]
    for k, m in enumerate(chosen, 2):
        names.append(f"s{k:02d}_{m.name}")
        mutations.apply(m, folder / names[-1])
    return names


def one_by_one(folder, names, hidden, top):
    """The single grade on each submission in turn: (wall s, CPU s, {name: total})."""
    totals, wall, used = {}, 0.0, 0.0
    for name in names:
        target = top / f"{name}.json"
        proc, seconds, cpu = cpu_count.run(GRADE + [str(folder / name), "--json", str(target)]
                                           + (["--hidden"] if hidden else []), cwd=ROOT,
                                           capture_output=True, text=True)
        wall, used = wall + seconds, used + cpu
        totals[name] = json.loads(target.read_text())["total"] if proc.returncode == 0 \
            else None
    return wall, used, totals


def class_grade(folder, out, workers, hidden, secret):
    args = GRADE + [str(folder), "--class", "--out", str(out), "--workers", str(workers),
                    "--force", "--secret-file", str(secret)] + (["--hidden"] if hidden else [])
    proc, seconds, used = cpu_count.run(args, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode not in (0, 1):
        raise SystemExit(f"the class grade failed: {proc.stderr.strip()[-300:]}")
    with open(out / "grades.csv", newline="") as f:
        totals = {r["id"]: float(r["total"]) if r["total"] else None for r in csv.DictReader(f)}
    return seconds, used, totals


def main():
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--n", type=int, default=40, help="submissions (default 40)")
    parser.add_argument("--round", type=int, default=8, help="submissions per round "
                                                             "(default 8)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="public tests only")
    args = parser.parse_args()
    hidden = not args.quick
    top = Path(tempfile.mkdtemp(prefix="bench_classgrade_"))
    try:
        names = build_class(top / "all", args.n)
        print(f"{len(names)} submissions in rounds of {args.round}, {args.workers} workers, "
              f"hidden tests {'on' if hidden else 'off'}, {os.cpu_count()} cores, load "
              f"{os.getloadavg()[0]:.1f}", flush=True)
        sides = {"class": [0.0, 0.0], "one by one": [0.0, 0.0]}
        totals = {"class": {}, "one by one": {}}
        loads = [os.getloadavg()[0]]
        for k in range(0, len(names), args.round):
            chunk = names[k:k + args.round]
            folder = top / f"round{k}"
            for name in chunk:
                shutil.copytree(top / "all" / name, folder / name)
            order = ("class", "one by one") if (k // args.round) % 2 == 0 else \
                ("one by one", "class")
            for side in order:
                if side == "class":
                    wall, used, got = class_grade(folder, top / f"out{k}", args.workers,
                                                  hidden, top / "secret")
                else:
                    wall, used, got = one_by_one(folder, chunk, hidden, top)
                sides[side][0] += wall
                sides[side][1] += used
                totals[side].update(got)
                print(f"  round {k // args.round + 1} ({len(chunk)}): {side}: {wall:.0f} s, "
                      f"{used:.0f} CPU s, load {os.getloadavg()[0]:.1f}", flush=True)
            loads.append(os.getloadavg()[0])
        differ = [n for n in names if totals["class"].get(n) is None
                  or totals["one by one"].get(n) is None
                  or abs(totals["class"][n] - totals["one by one"][n]) > 1e-6]
        print()
        print("| side | wall s | wall s per submission | CPU s per submission |")
        print("|---|---|---|---|")
        for side, (wall, used) in sides.items():
            label = f"class, {args.workers} workers" if side == "class" else side
            print(f"| {label} | {wall:.0f} | {wall / len(names):.1f} | "
                  f"{used / len(names):.1f} |")
        ratio = sides["class"][0] / sides["one by one"][0]
        print(f"\nclass / one by one: {ratio:.3f} wall (target <= 1/3), "
              f"{sides['class'][1] / sides['one by one'][1]:.3f} CPU; load average "
              f"{min(loads):.1f} to {max(loads):.1f} "
              f"(1-minute, sampled around each round); {cpu_count.HOW}")
        print(f"totals equal on both sides: {len(names) - len(differ)} of {len(names)}"
              + (f" (differ: {', '.join(differ)})" if differ else ""))
        return 0 if not differ else 1
    finally:
        shutil.rmtree(top, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
