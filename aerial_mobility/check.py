"""Check your work: the public tests of each problem, one line per problem.

    python -m aerial_mobility.check [PROBLEM ...]        e.g. A-1 B2 (default: all)

Runs the public tests of the named problems (the ``tests/`` folder next to this package)
and prints, per problem, the public points earned, "not started" while its functions still
raise ``NotImplementedError``, and the first thing to fix in a failing one: the function,
its input (state, time, gains), the first quantity that differs, expected against got.
It exits with status 0 whatever the score (2 only when the tests cannot be run).

The public tests carry part of each problem's points; the hidden tests used at grading
check the same functions at other states, gains and times and carry the rest. A problem
that passes every public test here has no kind of mistake left that the hidden tests
look for.
"""
import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from .problems import PROBLEMS

ROOT = Path(__file__).resolve().parents[1]


def problem_name(text):
    """'A-1' from 'A-1', 'A1', 'a1'; None if it names no problem."""
    match = re.fullmatch(r"\s*([ABab])-?(\d)\s*", text)
    name = f"{match.group(1).upper()}-{match.group(2)}" if match else None
    return name if name in PROBLEMS else None


def run_tests(problems, root=ROOT):
    """Run the public tests of ``problems``; the records the conftest sends (see there)."""
    tests = root / "tests"
    markers = [f"mark.{p.replace('-', '')}(" for p in problems]
    files = [str(path) for path in sorted(tests.glob("test_*.py"))      # the files with
             if any(m in path.read_text(encoding="utf-8") for m in markers)]   # these tests
    if not files:
        raise RuntimeError(f"no public tests in {tests} (run this in the project you were given)")
    read_fd, write_fd = os.pipe()
    env = dict(os.environ, AM_GRADE_FD=str(write_fd), AM_CHECK="1", MPLBACKEND="Agg")
    env.pop("AM_GRADING", None)
    selection = " or ".join(p.replace("-", "") for p in problems)
    with tempfile.TemporaryFile() as log:
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "addopts=",
                 "--continue-on-collection-errors",
                 "--rootdir", str(root), "-m", selection, *files],
                cwd=root, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                pass_fds=(write_fd,))
        finally:
            os.close(write_fd)
        with os.fdopen(read_fd, "r", encoding="utf-8", errors="replace") as channel:
            lines = channel.read().splitlines()
        proc.wait()
        log.seek(0)
        tail = log.read().decode("utf-8", "replace").strip().splitlines()[-3:]
    records = []
    for line in lines:
        try:
            records.append(json.loads(line))
        except ValueError:
            continue
    if not any("collected" in r for r in records):
        raise RuntimeError("the tests could not be collected: " + " | ".join(tail))
    return records


def summarize(records, problems):
    """``[(problem, line)]``: one line per problem."""
    collected = next(r["collected"] for r in records if "collected" in r)
    results = {}
    for r in records:
        if "nodeid" in r:
            results.setdefault(r["nodeid"], []).append(r)
    lines = []
    for problem in problems:
        mine = {nodeid: info for nodeid, info in collected.items() if info["problem"] == problem}
        total = sum(info["weight"] for info in mine.values())
        if not mine:
            lines.append((problem, "no public tests"))
            continue
        outcome, failures, skipped = {}, [], []
        for nodeid in mine:
            phases = results.get(nodeid, [])
            kinds = {p.get("outcome") for p in phases}
            if "failed" in kinds or not phases:
                first = next((p for p in phases if p.get("outcome") == "failed"), {})
                failures.append((nodeid, first.get("message") or first.get("reason")
                                 or "no result (the test process ended during this test)"))
                outcome[nodeid] = "failed"
            elif "skipped" in kinds:
                skipped.append(next(p.get("message") or p.get("reason", "") for p in phases))
                outcome[nodeid] = "skipped"
            else:
                outcome[nodeid] = "passed"
        earned = sum(info["weight"] for n, info in mine.items() if outcome[n] == "passed")
        if skipped and len(skipped) == len(mine) and "not started" in skipped[0]:
            lines.append((problem, "not started" + _complete(skipped[0])))
            continue
        score = f"{earned:g} / {total:g}"
        if not failures and not skipped:
            lines.append((problem, f"{score}  all {len(mine)} public tests pass"))
        elif not failures:
            lines.append((problem, f"{score}  {len(skipped)} skipped: {skipped[0]}"))
        else:
            nodeid, message = failures[0]
            name = nodeid.split("::", 1)[-1]
            more = f" (and {len(failures) - 1} more failing)" if len(failures) > 1 else ""
            lines.append((problem, f"{score}  {name}{more}: {message}"))
    return lines


def _complete(reason):
    match = re.search(r"\(complete (.*)\)\s*$", reason)
    return f" (complete {match.group(1)})" if match else ""


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m aerial_mobility.check",
                                     description=__doc__.strip().splitlines()[0],
                                     epilog="Problems: " + " ".join(PROBLEMS) +
                                     " (A1 and a1 work too). Exit status 0 whatever the score.")
    parser.add_argument("problems", nargs="*", metavar="PROBLEM",
                        help="the problems to check (default: all)")
    args = parser.parse_args(argv)
    chosen = []
    for text in args.problems:
        name = problem_name(text)
        if name is None:
            parser.error(f"argument PROBLEM: no problem {text!r} (choose from {', '.join(PROBLEMS)})")
        if name not in chosen:
            chosen.append(name)
    problems = [p for p in PROBLEMS if p in chosen] if chosen else list(PROBLEMS)
    try:
        records = run_tests(problems)
    except (OSError, RuntimeError) as exc:
        print(f"check: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("check: interrupted", file=sys.stderr)
        return 130
    print("Public tests, per problem (they carry part of each problem's points; the hidden "
          "tests at grading check the same functions at other states, gains and times):")
    for problem, line in summarize(records, problems):
        text = f"{problem}  {line}"
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
