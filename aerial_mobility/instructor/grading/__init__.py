"""Runs in the grader (root or the instructor): one grade, the instructor's tests on one submission.

The stages, each a module: :mod:`.intake` (the student's files, as data), :mod:`.staging`
(the grade's folders), :mod:`.run` (the graded pytest, with the grading plugin
:mod:`.plugin`), :mod:`.results` (the results channel read and scored). :mod:`.nowork`
builds trivial submissions (no points for no work). Every graded test has a weight; a
problem's weights add up to its points (public + hidden); without the hidden tests the
public weights are scaled to the problem's points.
"""
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

from .. import release
from ...problems import POINTS, PUBLIC_POINTS
from ..sandbox import account, limits
from ..sandbox.imports import FAILURES_FILE
from ..sandbox.config import DEFAULT_TIME_LIMIT
from .intake import ROOT, find_submitted, read_submitted, student_files
from .options import GradeError, GradeOptions
from .results import Grade, TestResult, as_json, collect_results, format_grade, score
from .run import run_graded
from .staging import HIDDEN_TESTS, build_copy, give_jail_to, worker_config

__all__ = ["grade", "DEFAULT_TIME_LIMIT", "Grade", "TestResult", "GradeError", "GradeOptions", "HIDDEN_TESTS",
           "POINTS", "PUBLIC_POINTS", "ROOT", "as_json", "format_grade", "find_submitted",
           "read_submitted", "student_files", "release"]


def unisolated_note():
    import pwd
    try:
        name = pwd.getpwuid(os.getuid()).pw_name
    except KeyError:
        name = str(os.getuid())
    return (f"the student's code ran unisolated as the grader's user {name} (not root: no "
            "user of its own, no jail, no network namespace)")


def grade(submission, hidden=None, unisolated=False, time_limit=DEFAULT_TIME_LIMIT,
          test_time_limit=None):
    """Grade ``submission``; ``hidden`` is the hidden tests' folder (or None). Returns a Grade.

    The tests run in a trusted test process; the student's code in workers of its own
    (:mod:`aerial_mobility.instructor.sandbox`), as root under a fresh uid in a jail. Not
    root, the grade needs ``unisolated=True`` and says so in its notes. Safe to run in
    several processes at once (each grade has its own directory and uid)."""
    options = GradeOptions(hidden=hidden, unisolated=unisolated, time_limit=time_limit,
                           test_time_limit=test_time_limit,
                           keep=bool(os.environ.get("AM_GRADE_KEEP")))
    return grade_with(submission, options)


def grade_with(submission, options):
    """:func:`grade` with its :class:`GradeOptions`."""
    submission = Path(submission)
    if not submission.is_dir():
        raise GradeError(f"{submission} is not a directory")
    submission = submission.resolve()
    hidden = options.hidden
    isolated = os.geteuid() == 0
    if not isolated and not options.unisolated:
        raise GradeError("not root: the student's code cannot run as a user of its own; "
                         "grade as root, or pass --unisolated to let it run as the grader's "
                         "own user")
    top = Path(tempfile.mkdtemp(prefix="am_grade_"))
    uid = bounds = None
    try:
        project, jail, notes = build_copy(top, submission, hidden)
        if isolated:
            uid = account.allocate_uid()
            give_jail_to(jail, uid)
            bounds = limits.Bounds()           # the grade as a whole (or the fallback)
            if not bounds.grouped:
                notes.append(bounds.describe())
        else:
            notes.insert(0, unisolated_note())
        config = worker_config(project, top, jail, uid, options.time_limit, bounds,
                               served=options.served)
        (top / "trusted" / "sandbox.json").write_text(config.to_json())
        records, tail, timed_out = run_graded(project, top, hidden is not None,
                                              options.time_limit, options.test_time_limit,
                                              account.lock_path(uid) if isolated else None,
                                              bounds)
        tests, finished = collect_results(records, project, hidden is not None, tail, timed_out)
        for r in records:
            notes += [n for n in r.get("sandbox_notes", []) if isinstance(n, str)]
        failures = top / "trusted" / FAILURES_FILE      # written by the test processes
        if failures.exists():
            notes += [f"{why}: only the tests that use it failed"
                      for why in json.loads(failures.read_text()).values()]
        if not finished and not timed_out:
            notes.append("the test process ended before its end (a crash?): tests without "
                         "a result count as failed")
        if timed_out:
            counted = " of CPU time" if bounds is not None and bounds.cpu_file() else ""
            notes.append(f"the grade stopped at its time limit of {options.time_limit:g} s"
                         f"{counted}")
        isolation = {"uid": uid, "isolated": isolated}
        if bounds is not None:
            isolation.update(bounds=bounds.kind, cpu_seconds=bounds.cpu_seconds(),
                             memory_peak=bounds.memory_peak())
        return Grade(tests, score(tests, hidden is not None), hidden is not None, notes,
                     isolation)
    finally:
        if uid is not None:
            try:
                account.kill_uid(uid)
                account.remove_files_of(uid)
            except OSError as exc:                     # one line, never a traceback
                raise GradeError(f"the student's processes could not be ended ({exc})") \
                    from None
            finally:
                account.release_uid(uid)
                if bounds is not None:
                    bounds.close()
        if options.keep:                              # debugging the grader: keep its files
            print(f"grade: kept {top}", file=sys.stderr)
        else:
            shutil.rmtree(top, ignore_errors=True)
