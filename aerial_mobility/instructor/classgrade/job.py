"""Runs in the grader (root or the instructor): one submission's job in a class.

What the trusted side sees of a submission before it runs (:func:`inspect`: the content
hash of its student files, what is missing, what does not compile; no code is run), the
grade itself (:func:`grade_one`, through the single grade), and what the class makes of it:
a status with its reason (:func:`classify`) in the submission's record (:func:`record_of`,
the ``results.json`` of DIR/<id>/).
"""
import hashlib
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from .. import grading
from ...problems import POINTS, PUBLIC_POINTS

# The statuses, most severe first: a submission gets the first rule that applies.
GRADER_ERROR = "grader error"      # no grade could be given (the reason says why): no points
TIMED_OUT = "timed out"            # the grade reached --time-limit: the tests that finished count
NO_IMPORT = "does not import"      # the student's package fails to import (syntax error, an
#                                    exception at import): graded tests could not be collected
MISSING = "missing files"          # a student file is absent or not a regular file: its
#                                    problems are graded as not implemented, the rest as usual
GRADED = "graded"                  # every graded test ran
STATUSES = (GRADER_ERROR, TIMED_OUT, NO_IMPORT, MISSING, GRADED)
DEFAULT_TIME_LIMIT = 600.0         # seconds per submission in a class (the single grade's: 1800)


@dataclass
class Inspection:
    """What the trusted side sees of a submission before it is graded (no code is run)."""
    key: str
    missing: list          # reasons: "aerial_mobility/quadrotor.py not submitted"
    syntax: list           # "aerial_mobility/quadrotor.py line 12: invalid syntax"
    error: str = ""        # the submission cannot be graded at all (ambiguous files)


def student_files():
    return grading.student_files()


def inspect(sub, key, into=None):
    """The content hash of ``sub``'s student files with ``key`` and what is wrong with them.

    A student file that is not a regular file (a directory of that name, a symbolic link, a
    device) counts as missing; two files of one name make the submission ambiguous (an
    error). With ``into``, the files found are written there (the copy that is graded: the
    bytes hashed are the bytes graded)."""
    digest = hashlib.sha256(key.encode())
    missing, syntax, error = [], [], ""
    for rel in student_files():
        digest.update(rel.encode() + b"\0")
        if sub.path is None:
            missing.append(f"no folder for submission {sub.id} in the export")
            digest.update(b"<no folder>\0")
            break
        try:
            found = grading.find_submitted(sub.path, rel)
            data = None if found is None else grading.read_submitted(found, sub.path)
        except (grading.GradeError, OSError) as exc:
            text = str(exc) if isinstance(exc, grading.GradeError) else \
                f"{rel} cannot be read ({exc.strerror})"
            if "submit one" in text:                     # several files of that name
                error = text
                digest.update(b"<ambiguous>\0")
            else:
                missing.append(text.replace(": refused", ""))
                digest.update(b"<not a regular file>\0")
            continue
        if found is None:
            dirs = [p for p in [sub.path / rel, *sub.path.rglob(Path(rel).name)] if p.is_dir()]
            missing.append(f"{rel} is a directory, not a file" if dirs
                           else f"{rel} not submitted")
            digest.update(b"<directory>\0" if dirs else b"<missing>\0")
            continue
        digest.update(hashlib.sha256(data).digest())
        if into is not None:
            (Path(into) / rel).parent.mkdir(parents=True, exist_ok=True)
            (Path(into) / rel).write_bytes(data)
        try:
            compile(data, rel, "exec", dont_inherit=True)    # parsed only, never run
        except SyntaxError as exc:
            syntax.append(f"{rel} line {exc.lineno}: {exc.msg}")
        except (ValueError, MemoryError, RecursionError) as exc:
            syntax.append(f"{rel}: {type(exc).__name__}")
    return Inspection(digest.hexdigest(), missing, syntax, error)


# ---------------------------------------------------------------- the statuses
def expected_points(hidden):
    return sum((POINTS if hidden else PUBLIC_POINTS).values())


def classify(result, inspection, hidden):
    """``(status, reason)`` of a finished grade (the rules in :data:`STATUSES`)."""
    notes = list(result.notes)
    if any("time limit" in n for n in notes) or any(
            t.reason == "time limit of the whole grade reached" for t in result.tests):
        return TIMED_OUT, next((n for n in notes if "time limit" in n),
                               "the grade reached its time limit")
    collected = sum(t.weight for t in result.tests)
    if inspection.syntax or collected < expected_points(hidden) - 1e-9:
        missing = expected_points(hidden) - collected
        detail = "; ".join(inspection.syntax) or "the tests could not import the package"
        return NO_IMPORT, f"{detail} ({missing:g} points of tests could not be collected)"
    if inspection.missing:
        return MISSING, "; ".join(inspection.missing) + ": graded as not implemented"
    return GRADED, ""


def zero_problems():
    return [{"problem": p, "points": 0.0, "max_points": m} for p, m in POINTS.items()]


def record_of(sub, inspection, status, reason, result=None, seconds=0.0, hidden=False):
    """The ``results.json`` of one submission (not signed yet: see ``cache.sign``)."""
    body = grading.as_json(result) if result is not None else {
        "problems": [], "total": None, "max_total": sum(POINTS.values()), "hidden": hidden,
        "tests": [], "notes": []}
    if status in (MISSING, TIMED_OUT) and result is None:     # nothing graded: zeros
        body["problems"] = zero_problems()
        body["total"] = 0.0
    body["class"] = {"id": sub.id, "names": sub.names, "emails": sub.emails, "sids": sub.sids,
                     "key": inspection.key, "status": status, "reason": reason,
                     "seconds": round(seconds, 2)}
    return body


def rescore(tests, hidden):
    """``(problems, total)`` recomputed from a record's tests, as the grade scores them."""
    results = [grading.TestResult(t["nodeid"], t["problem"], float(t["weight"]),
                                  bool(t["hidden"]), t["outcome"], t.get("reason", ""))
               for t in tests]
    rows = grading.score(results, hidden)
    problems = [{"problem": r["problem"], "points": r["points"]} for r in rows]
    return problems, round(sum(r["points"] for r in rows), 2)


def grade_options(options):
    """The single grade's :class:`grading.GradeOptions` for the class's ``options``."""
    return grading.GradeOptions(hidden=options["hidden"], unisolated=options["unisolated"],
                                time_limit=options["time_limit"],
                                test_time_limit=options["test_time_limit"],
                                served=bool(options.get("served")))


def grade_one(sub, inspection, options):
    """Grade one submission (the single grade); returns its ``results.json`` record."""
    hidden = options["hidden"] is not None
    if inspection.error:
        return record_of(sub, inspection, GRADER_ERROR, inspection.error, hidden=hidden)
    if sub.path is None:
        return record_of(sub, inspection, MISSING, "; ".join(inspection.missing),
                         hidden=hidden)
    start = time.monotonic()
    staging = None
    try:
        # the id is in no temporary name: any id a folder can hold (255 bytes) is graded
        staging = Path(tempfile.mkdtemp(prefix="am_class_"))
        inspection = inspect(sub, options["key"], staging)   # what is graded is what is hashed
        if inspection.error:
            return record_of(sub, inspection, GRADER_ERROR, inspection.error, hidden=hidden)
        result = grading.grade_with(staging, grade_options(options))
    except grading.GradeError as exc:
        seconds = time.monotonic() - start
        if seconds >= options["time_limit"]:        # stopped before the tests were collected
            return record_of(sub, inspection, TIMED_OUT,
                             f"the grade reached its time limit of {options['time_limit']:g} s "
                             "before the tests were collected (an endless loop at import?)",
                             seconds=seconds, hidden=hidden)
        return record_of(sub, inspection, GRADER_ERROR, str(exc), seconds=seconds,
                         hidden=hidden)
    except (OSError, ValueError, RuntimeError, grading.release.ReleaseError) as exc:
        return record_of(sub, inspection, GRADER_ERROR, f"{type(exc).__name__}: {exc}",
                         seconds=time.monotonic() - start, hidden=hidden)
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
    status, reason = classify(result, inspection, hidden)
    return record_of(sub, inspection, status, reason, result, time.monotonic() - start)
