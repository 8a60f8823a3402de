"""Runs in the grader (root or the instructor): the results channel read, checked and scored.

The graded pytest (its conftest and the grading plugin) writes one JSON object per line on
the pipe named by :data:`CHANNEL_ENV`: ``collected`` (every graded test with its problem and
weight), one record per test phase (``nodeid``, ``when``, ``outcome``, ``reason``), the
sandbox's notes, and at the end where each module was imported from (``done``). Nothing the
student's code says is in it: the records are the test process's. This module is the one
reader; the score comes from the collection and the weights, never from a record's say-so.
"""
import json
import os
import select
import time
from dataclasses import dataclass, field
from pathlib import Path

from ...problems import POINTS, PUBLIC_POINTS
from .options import GradeError

#: The environment variable of the results pipe's file descriptor (the writer: conftest).
CHANNEL_ENV = "AM_GRADE_FD"
#: At most this many seconds per graded test (set from --test-time-limit).
LIMIT_ENV = "AM_GRADE_TEST_LIMIT"


@dataclass
class TestResult:
    nodeid: str
    problem: str
    weight: float
    hidden: bool
    outcome: str = "failed"           # passed / failed / skipped
    reason: str = ""


@dataclass
class Grade:
    tests: list
    rows: list
    hidden: bool
    notes: list = field(default_factory=list)
    isolation: dict = field(default_factory=dict)   # uid, isolated

    @property
    def total(self):
        return round(sum(r["points"] for r in self.rows), 2)


def read_channel(fd, deadline, stop=None):
    """Every line the graded pytest writes on the pipe, until EOF, the deadline or (looked
    at each second) ``stop()``."""
    data, timed_out = b"", False
    with os.fdopen(fd, "rb", buffering=0) as pipe:
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or (stop is not None and stop()):
                timed_out = True
                break
            ready, _, _ = select.select([pipe], [], [], min(left, 1.0))
            if ready:
                chunk = pipe.read(65536)
                if not chunk:
                    break
                data += chunk
    return data.decode("utf-8", "replace").splitlines(), timed_out


def parse_records(lines):
    """The records of the channel's lines (each a JSON object, else the grade is refused)."""
    records = []
    for line in lines:
        try:
            record = json.loads(line)
        except ValueError:
            raise GradeError("the results channel carries something that is not a result "
                             f"({line[:60]!r})") from None
        if not isinstance(record, dict):
            raise GradeError("the results channel carries something that is not a result")
        records.append(record)
    return records


def collect_results(records, project, hidden, tail, timed_out):
    """Check the records against the collection and turn them into :class:`TestResult`."""
    collected = [r["collected"] for r in records if "collected" in r]
    if len(collected) != 1:
        raise GradeError("the graded tests could not be collected: " + " | ".join(tail))
    tests = {}
    for nodeid, info in collected[0].items():
        if info.get("problem") not in POINTS or not isinstance(info.get("weight"), (int, float)):
            raise GradeError(f"collected test {nodeid} has no problem or weight")
        tests[nodeid] = TestResult(nodeid, info["problem"], float(info["weight"]),
                                   nodeid.startswith("tests/hidden/"))
    seen = {}
    for r in records:
        if "nodeid" not in r:
            continue
        if r["nodeid"] not in tests:
            raise GradeError(f"a result for {r['nodeid']!r}, which was not collected")
        seen.setdefault(r["nodeid"], []).append(r)
    for nodeid, test in tests.items():
        phases = seen.get(nodeid, [])
        outcomes = {p.get("outcome") for p in phases}
        if not phases or not outcomes <= {"passed", "failed", "skipped"}:
            test.outcome, test.reason = "failed", (
                "time limit of the whole grade reached" if timed_out
                else "no result (the test process ended during this test)")
        elif "failed" in outcomes:
            test.outcome = "failed"
            test.reason = next(p.get("reason", "") for p in phases if p.get("outcome") == "failed")
        elif "skipped" in outcomes:
            test.outcome = "skipped"
            test.reason = next(p.get("reason", "") for p in phases if p.get("outcome") == "skipped")
        elif any(p.get("when") == "call" for p in phases):
            test.outcome = "passed"
        else:
            test.outcome, test.reason = "failed", "no result for the test itself"
    finals = [r for r in records if r.get("done")]
    if finals:
        package = (project / "aerial_mobility").resolve()
        for name, path in sorted(finals[-1].get("modules", {}).items()):
            if path is None or package not in Path(path).resolve().parents:
                raise GradeError(f"the tests imported {name} from {path}, not from the "
                                 f"graded copy {package}")
    return list(tests.values()), bool(finals)


def score(tests, hidden):
    """Rows ``{problem, passed, failed, skipped, total, points, max_points, failures}``."""
    rows = []
    for problem, points in POINTS.items():
        mine = [t for t in tests if t.problem == problem]
        expected = points if hidden else PUBLIC_POINTS[problem]
        weights = sum(t.weight for t in mine)
        if weights > expected + 1e-9:
            raise GradeError(f"the weights of {problem}'s tests add up to {weights:g}, "
                             f"more than its {expected:g} points")
        missing = expected - weights          # tests that could not even be collected
        earned = sum(t.weight for t in mine if t.outcome == "passed")
        skipped = sum(t.weight for t in mine if t.outcome == "skipped")
        base = expected - skipped
        value = points * earned / base if base > 0 else 0.0
        failures = [f"{t.nodeid}: {t.reason or t.outcome}" for t in mine if t.outcome != "passed"]
        if missing > 1e-9:
            failures.append(f"{missing:g} points of tests could not be collected "
                            "(an import error in the submission?)")
        rows.append({"problem": problem, "passed": sum(t.outcome == "passed" for t in mine),
                     "failed": sum(t.outcome == "failed" for t in mine),
                     "skipped": sum(t.outcome == "skipped" for t in mine), "total": len(mine),
                     "points": round(value, 2), "max_points": points, "failures": failures})
    return rows


def format_grade(result):
    lines = ["problem  passed  failed  skipped  points",
             "-------  ------  ------  -------  ------------"]
    for r in result.rows:
        lines.append(f"{r['problem']:7s}  {r['passed']:>6d}  {r['failed']:>6d}  {r['skipped']:>7d}"
                     f"  {r['points']:5.1f} / {r['max_points']:<3d}")
    lines.append(f"{'total':7s}  {'':6s}  {'':6s}  {'':7s}  {result.total:5.1f} / "
                 f"{sum(POINTS.values())}")
    if not result.hidden:
        lines.append("(public tests only, scaled to each problem's points; the hidden tests "
                     f"carry {sum(POINTS.values()) - sum(PUBLIC_POINTS.values()):g} of the "
                     f"{sum(POINTS.values())} points)")
    for r in result.rows:
        if r["failures"]:
            lines.append(f"\n{r['problem']}: {len(r['failures'])} not passed")
            lines += ["  " + f.replace("\n", "\n    ") for f in r["failures"]]
    lines += [f"note: {n}" for n in result.notes]
    return "\n".join(lines)


def as_json(result):
    return {"problems": [{k: v for k, v in r.items()} for r in result.rows],
            "total": result.total, "max_total": sum(POINTS.values()), "hidden": result.hidden,
            "tests": [t.__dict__ for t in result.tests], "notes": result.notes}
