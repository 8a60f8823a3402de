"""What the figures cost: each command with its figures against the same command without,
and the report against the report of commit cf26c80 (before issue 18), side by side.

    python benchmarks/bench_figures.py [--reps 5] [--report-reps 2] [--no-report]
                                       [--against REV]

Every command runs as a fresh process in a scratch folder (its figures go there, never
under this tree's figures/), the commands of one comparison interleaved, ``--reps`` times;
the script prints each command's median wall time and the ratios of the medians.
Targets (issues 18 and 27): ``2d.py 2 --no-vis`` and ``quadrotor.py 3 --no-vis`` at most 2x
the same command with ``--no-plot``; the comparison figure of a question
(``figures/<2d|3d>_q<N>_compare``) adds no wall time to ``2d.py 2 --no-vis`` (the main
job; within 5 %, the spread of one run): the command with it against the same without it,
both through a ``python -c`` wrapper that sets ``plotting.COMPARE_FIGURE``; the report
with ``--seeds 20`` at most 1/3 of cf26c80's.

``--against REV`` also runs both scripts' commands with their figures from commit REV
(e.g. the one before a change to the figures), alternating with this tree's: what the
change saved. The old report and REV run from ``git archive`` unpacked into the scratch
folder (nothing is checked out in this tree). Load from other processes slows both sides of a ratio alike
only if it is steady: run it on a quiet machine and look at the spread it prints.
"""
import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OLD_COMMIT = "cf26c80"


def timed(command, cwd, pythonpath):
    """Wall and CPU time (s; CPU: user + system of the command and its workers) of
    ``command`` run in ``cwd`` with ``PYTHONPATH=pythonpath``."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY",
                                                            "MPLBACKEND")}
    env["PYTHONPATH"] = str(pythonpath)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(command, cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True)
    elapsed = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if done.returncode not in (0, 3):
        sys.exit(f"bench_figures: {' '.join(map(str, command))} failed "
                 f"({done.returncode}): {done.stderr.strip().splitlines()[-1:]}")
    return elapsed, cpu


def compare(name, commands, reps, scratch):
    """Run ``commands`` (label -> (argv, pythonpath)) interleaved ``reps`` times."""
    times = {label: [] for label in commands}
    cpus = {label: [] for label in commands}
    for rep in range(reps):
        for label, (argv, path) in commands.items():
            cwd = scratch / f"{name}-{label}-{rep}".replace(" ", "_")
            cwd.mkdir()
            wall, cpu = timed(argv, cwd, path)
            times[label].append(wall)
            cpus[label].append(cpu)
    medians = {label: statistics.median(t) for label, t in times.items()}
    for label, t in times.items():
        print(f"  {label:28s} wall median {medians[label]:6.2f} s (min {min(t):.2f}, max "
              f"{max(t):.2f}, {len(t)} runs); CPU median {statistics.median(cpus[label]):6.2f} s")
    cpu = {label: statistics.median(c) for label, c in cpus.items()}
    first, second = list(commands)
    print(f"  CPU ratio {first} / {second}: {cpu[first] / cpu[second]:.2f}")
    ratios = [a / b for a, b in zip(times[first], times[second])]
    print(f"  wall ratio of each alternating pair: {', '.join(f'{r:.2f}' for r in ratios)}")
    return medians


def wrapped(script, args, compare):
    """``python -c`` running ``script`` with ``args`` as the script would run, the
    comparison figure on or off (:data:`~aerial_mobility.course.plotting.COMPARE_FIGURE`)."""
    code = ("import runpy, sys\n"
            "from aerial_mobility.course import plotting\n"
            f"plotting.COMPARE_FIGURE = {bool(compare)}\n"
            f"sys.argv = {[str(script)] + list(args)!r}\n"
            f"runpy.run_path({str(script)!r}, run_name='__main__')\n")
    return [sys.executable, "-c", code]


def unpacked(rev, folder):
    """``git archive rev`` of this repository unpacked into ``folder`` (returned)."""
    folder.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=5, help="runs of each script command (5)")
    parser.add_argument("--report-reps", type=int, default=2, help="runs of each report (2)")
    parser.add_argument("--no-report", action="store_true", help="skip the report comparison")
    parser.add_argument("--against", metavar="REV",
                        help="also time the scripts with their figures against commit REV")
    args = parser.parse_args()
    py = sys.executable
    print(f"bench_figures: {os.cpu_count()} cores, load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())} at the start")
    with tempfile.TemporaryDirectory(prefix="bench-figures-") as tmp:
        scratch = Path(tmp)
        ratios = {}
        for script, q in (("2d.py", "2"), ("quadrotor.py", "3")):
            base = [py, str(ROOT / script), q, "--no-vis"]
            print(f"python {script} {q} --no-vis, with and without figures:")
            m = compare(f"{script}{q}", {"figures": (base, ROOT),
                                         "--no-plot": (base + ["--no-plot"], ROOT)},
                        args.reps, scratch)
            ratios[f"{script} {q}: figures / --no-plot"] = (m["figures"] / m["--no-plot"], 2.0)
        script, q = ROOT / "2d.py", "2"
        print(f"python 2d.py {q} --no-vis, with and without the comparison figure:")
        m = compare("compare", {"with compare": (wrapped(script, [q, "--no-vis"], True), ROOT),
                                "without compare": (wrapped(script, [q, "--no-vis"], False),
                                                    ROOT)},
                    args.reps, scratch)
        ratios["2d.py 2: with / without compare"] = (m["with compare"] / m["without compare"],
                                                     1.05)
        if args.against:
            tree = unpacked(args.against, scratch / "against-tree")
            for script, q in (("2d.py", "2"), ("quadrotor.py", "3")):
                print(f"python {script} {q} --no-vis, this tree against {args.against}:")
                m = compare(f"against-{script}{q}",
                            {"this tree": ([py, str(ROOT / script), q, "--no-vis"], ROOT),
                             args.against: ([py, str(tree / script), q, "--no-vis"], tree)},
                            args.reps, scratch)
                ratios[f"{script} {q}: this tree / {args.against}"] = (
                    m["this tree"] / m[args.against], 1.0)
        if not args.no_report:
            old = unpacked(OLD_COMMIT, scratch / "old-tree")
            report = [py, "-m", "aerial_mobility.course.report", "--seeds", "20",
                      "--out", "out/REPORT.md"]
            print("python -m aerial_mobility.course.report --seeds 20:")
            m = compare("report", {"this tree": (report, ROOT),
                                   f"commit {OLD_COMMIT}": (report, old)},
                        args.report_reps, scratch)
            ratios["report: this tree / cf26c80"] = (m["this tree"] / m[f"commit {OLD_COMMIT}"],
                                                     1 / 3)
    print("ratios of the medians (target):")
    for label, (ratio, target) in ratios.items():
        print(f"  {label:40s} {ratio:5.2f}  (at most {target:.2f}: "
              f"{'met' if ratio <= target else 'NOT met'})")
    print(f"load average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
