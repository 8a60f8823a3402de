"""Benchmark: a class graded by ``grade --class`` against today's command one by one, side by side.

    python benchmarks/bench_classgrade.py                 # 40 submissions, 2 workers, --hidden
    python benchmarks/bench_classgrade.py --n 6 --quick   # a smoke check (public tests only)

The class: the solution, the release (a student who did nothing) and N - 2 entries of the
mistakes catalogue (``instructor/mutations.py``: realistic mistakes and correct rewrites,
each a different submission), in one folder per student.

- **one by one**: commit cf26c80's ``python -m aerial_mobility.instructor.grade SUB --hidden``
  (the tree at that commit, from ``git archive``), one submission after the other
  (``--baseline-sample K``: K of them, evenly spread, and the total scaled by N / K);
- **class**: this tree's ``grade CLASS --class --out DIR --workers W --hidden --force``.

Both grade the same submissions with the same tests; the script checks they give the same
totals. Per-submission cost: wall and CPU seconds (this process's children, all waited for:
the graded processes included) of one by one, of the class, and of the class with every
Python started afresh (``--no-fork-server``) on two submissions with one worker: the
difference is the start-up that the fork server shares.
"""
import argparse
import csv
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from aerial_mobility.instructor import grade, mutations  # noqa: E402

BASELINE_COMMIT = "cf26c80"


def nobody_runs_python():
    """Can the unprivileged user run this Python? (If not, cf26c80's grade needs --as-root.)"""
    import pwd
    entry = pwd.getpwnam("nobody")

    def drop():
        os.setgroups([])
        os.setgid(entry.pw_gid)
        os.setuid(entry.pw_uid)
    try:
        return subprocess.run([sys.executable, "-c", "import numpy"], preexec_fn=drop,
                              cwd="/", capture_output=True).returncode == 0
    except OSError:
        return False


AS_ROOT = os.geteuid() == 0 and not nobody_runs_python()
#: Today's class grade takes --as-root like cf26c80's; the sandboxed grade needs no option.
CLASS_AS_ROOT = AS_ROOT and "as_root" in __import__("inspect").signature(grade.grade).parameters


def cpu():
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def build_class(folder, n):
    """The solution, the release and n - 2 catalogue entries spread over every problem."""
    release = folder.parent / "release"
    subprocess.run([sys.executable, "-m", "aerial_mobility.instructor.release", str(release)],
                   cwd=ROOT, check=True, capture_output=True)
    catalogue = mutations.CATALOGUE
    step = max(1, len(catalogue) // max(1, n - 2))
    chosen = catalogue[::step][:n - 2]
    names = []
    mutations.apply(mutations.Mutation("solution", "", "", "", ()), folder / "s00_solution")
    names.append("s00_solution")
    for rel in grade.student_files():
        (folder / "s01_release" / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(release / rel, folder / "s01_release" / rel)
    names.append("s01_release")
    for k, m in enumerate(chosen, 2):
        name = f"s{k:02d}_{m.name}"
        mutations.apply(m, folder / name)
        names.append(name)
    return names


def baseline_tree(top):
    tree = top / "baseline"
    tree.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", BASELINE_COMMIT],
                             check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    return tree


def one_by_one(tree, folder, names, hidden, top):
    """Today's command on each submission in turn: {name: (seconds, total)}."""
    out = {}
    env = dict(os.environ, PYTHONPATH=str(tree))
    for name in names:
        target = top / f"{name}.json"
        args = [sys.executable, "-m", "aerial_mobility.instructor.grade", str(folder / name),
                "--json", str(target)] + (["--hidden"] if hidden else []) \
            + (["--as-root"] if AS_ROOT else [])
        start = time.monotonic()
        proc = subprocess.run(args, cwd=tree, env=env, capture_output=True, text=True)
        seconds = time.monotonic() - start
        total = json.loads(target.read_text())["total"] if proc.returncode == 0 else None
        out[name] = (seconds, total)
        print(f"  one by one: {name}: {total} in {seconds:.1f} s", flush=True)
    return out


def class_grade(folder, out, workers, hidden, *extra):
    args = [sys.executable, "-m", "aerial_mobility.instructor.grade", str(folder), "--class",
            "--out", str(out), "--workers", str(workers), "--force", *extra] \
        + (["--hidden"] if hidden else []) + (["--as-root"] if CLASS_AS_ROOT else [])
    c0, start = cpu(), time.monotonic()
    proc = subprocess.run(args, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                          capture_output=True, text=True)
    seconds, used = time.monotonic() - start, cpu() - c0
    if proc.returncode not in (0, 1):
        raise SystemExit(f"the class grade failed: {proc.stderr.strip()[-300:]}")
    rows = {r["id"]: r for r in csv.DictReader((out / "grades.csv").open())}
    return seconds, used, rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--n", type=int, default=40, help="submissions (default 40)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--baseline-sample", type=int, metavar="K",
                        help="grade only K submissions one by one and scale the total")
    parser.add_argument("--quick", action="store_true", help="public tests only")
    args = parser.parse_args()
    hidden = not args.quick
    top = Path(tempfile.mkdtemp(prefix="bench_classgrade_"))
    try:
        folder = top / "class"
        names = build_class(folder, args.n)
        tree = baseline_tree(top)
        print(f"{len(names)} submissions, hidden tests {'on' if hidden else 'off'}, "
              f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}", flush=True)

        print(f"class: {args.workers} workers ...", flush=True)
        class_seconds, class_cpu, rows = class_grade(folder, top / "out", args.workers, hidden)
        print(f"  {class_seconds:.0f} s, {class_cpu:.0f} CPU s", flush=True)

        sample = names if not args.baseline_sample else \
            names[::max(1, len(names) // args.baseline_sample)][:args.baseline_sample]
        print(f"one by one ({BASELINE_COMMIT}'s command): {len(sample)} submissions ...",
              flush=True)
        c0 = cpu()
        single = one_by_one(tree, folder, sample, hidden, top)
        single_cpu = cpu() - c0
        single_seconds = sum(s for s, _ in single.values()) * len(names) / len(sample)

        print("per-submission cost, 1 worker, 2 submissions: fork server / fresh Pythons ...",
              flush=True)
        pair = top / "pair"
        pair.mkdir()
        for name in names[:2]:
            shutil.copytree(folder / name, pair / name)
        forked = class_grade(pair, top / "pair_forked", 1, hidden)
        fresh = class_grade(pair, top / "pair_fresh", 1, hidden, "--no-fork-server")
        start = time.monotonic()
        c0 = cpu()
        probe = subprocess.run([sys.executable, "-c", "import numpy, scipy, scipy.linalg, "
                                "scipy.signal, control, matplotlib.pyplot, pytest, hypothesis"],
                               capture_output=True)
        imports = (time.monotonic() - start, cpu() - c0)
        assert probe.returncode == 0

        mismatched = [n for n, (_, total) in single.items()
                      if total is None or rows[n]["total"] == ""
                      or abs(float(rows[n]["total"]) - total) > 1e-6]
        ratio = class_seconds / single_seconds
        print()
        print("| | wall s | wall s per submission | CPU s per submission |")
        print("|---|---|---|---|")
        print(f"| one by one ({BASELINE_COMMIT}) | {single_seconds:.0f}"
              f"{' (scaled from %d)' % len(sample) if len(sample) < len(names) else ''} | "
              f"{single_seconds / len(names):.1f} | {single_cpu / len(sample):.1f} |")
        print(f"| class, {args.workers} workers | {class_seconds:.0f} | "
              f"{class_seconds / len(names):.1f} | {class_cpu / len(names):.1f} |")
        print(f"| class, 1 worker, fork server (2 subs) | {forked[0]:.0f} | {forked[0] / 2:.1f}"
              f" | {forked[1] / 2:.1f} |")
        print(f"| class, 1 worker, fresh Pythons (2 subs) | {fresh[0]:.0f} | {fresh[0] / 2:.1f}"
              f" | {fresh[1] / 2:.1f} |")
        print(f"\nclass / one by one: {ratio:.2f} (target <= 0.33); a fresh Python's imports "
              f"(numpy, scipy, control, matplotlib, pytest, hypothesis): {imports[1]:.1f} CPU s, "
              f"{imports[0]:.1f} s")
        statuses = {}
        for r in rows.values():
            statuses[r["status"]] = statuses.get(r["status"], 0) + 1
        print(f"class statuses: {statuses}; totals equal to one by one's: "
              f"{len(single) - len(mismatched)} of {len(single)}"
              + (f" (differ: {', '.join(mismatched)})" if mismatched else ""))
        return 0 if not mismatched else 1
    finally:
        shutil.rmtree(top, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
