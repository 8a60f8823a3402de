"""Grade a (student) project: run its tagged tests and score each problem.

    python -m aerial_mobility.instructor.grade [PROJECT_DIR] [--json PATH]

Runs ``pytest -m "A1 or ... or B3"`` inside PROJECT_DIR (default: the current
directory) with that project's own package first on the path -- nothing outside
the project is executed -- and prints one row per problem: tests passed, and
points = the assignment's points x the fraction of that problem's tests passed.
Only the automatically checkable part of each problem is scored.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

POINTS = {"A-1": 10, "A-2": 10, "A-3": 10, "A-4": 10, "A-5": 10,
          "B-1": 15, "B-2": 20, "B-3": 15}


def marker(problem):
    return problem.replace("-", "")


def run_tests(project, timeout=900):
    """Run the project's problem tests; return the results its conftest writes."""
    project = Path(project).resolve()
    if not (project / "tests").is_dir() or not (project / "aerial_mobility").is_dir():
        raise FileNotFoundError(f"{project} has no tests/ and aerial_mobility/ (not a project)")
    with tempfile.TemporaryDirectory(prefix="am_grade_") as tmp:
        results_file = Path(tmp) / "results.json"
        env = dict(os.environ, PYTHONPATH=str(project), AM_GRADE_RESULTS=str(results_file),
                   MPLBACKEND="Agg")
        env.pop("DISPLAY", None)
        selection = " or ".join(marker(p) for p in POINTS)
        proc = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", selection,
             "tests"], cwd=project, env=env, capture_output=True, text=True,
            stdin=subprocess.DEVNULL, timeout=timeout)
        if not results_file.exists() or proc.returncode not in (0, 1):
            # 0: all passed, 1: some failed; anything else (e.g. a collection error) means
            # the tests could not be run as a whole
            tail = (proc.stdout + proc.stderr).strip().splitlines()[-3:]
            raise RuntimeError(f"the tests could not run (pytest exit {proc.returncode}): "
                               + " | ".join(tail))
        data = json.loads(results_file.read_text())
    if Path(data["package"]) != project / "aerial_mobility":
        raise RuntimeError(f"the tests imported aerial_mobility from {data['package']}, "
                           f"not from the project {project}")
    return data["results"]


def score(results):
    """Rows ``{problem, passed, total, points, max_points}`` in the assignment's order."""
    rows = []
    for problem, points in POINTS.items():
        outcomes = [r["outcome"] for r in results.values() if marker(problem) in r["markers"]]
        passed = sum(o == "passed" for o in outcomes)
        total = len(outcomes)
        earned = round(points * passed / total, 2) if total else 0.0
        rows.append({"problem": problem, "passed": passed, "total": total,
                     "points": earned, "max_points": points})
    return rows


def format_rows(rows):
    lines = ["problem  tests passed  points", "-------  ------------  ------------"]
    for r in rows:
        lines.append(f"{r['problem']:7s}  {r['passed']:>4d} / {r['total']:<5d}  "
                     f"{r['points']:5.1f} / {r['max_points']:<3d}")
    total = sum(r["points"] for r in rows)
    lines.append(f"{'total':7s}  {'':12s}  {total:5.1f} / {sum(POINTS.values())}")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m aerial_mobility.instructor.grade",
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument("project", nargs="?", default=".", help="project directory (default .)")
    parser.add_argument("--json", metavar="PATH", help="also write the scores as JSON")
    args = parser.parse_args(argv)
    try:
        rows = score(run_tests(args.project))
    except (FileNotFoundError, RuntimeError, subprocess.TimeoutExpired) as exc:
        print(f"grade: error: {exc}", file=sys.stderr)
        return 2
    print(format_rows(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"problems": rows, "total": sum(r["points"] for r in rows),
             "max_total": sum(POINTS.values())}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
