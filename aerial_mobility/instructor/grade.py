"""Runs in the grader (root or the instructor): the one command line, a submission or a class.

    python -m aerial_mobility.instructor.grade [SUBMISSION] [--hidden [PATH]]
        [--json PATH] [--gradescope PATH] [--unisolated] [--time-limit S] [--test-time-limit S]
    python -m aerial_mobility.instructor.grade SUBMISSIONS --class --out DIR ...

SUBMISSION is a student project (or just its files, as Gradescope lays an upload out);
only the files that hold the student's functions are taken from it. They are graded in a throw-away copy of the student release (the
instructor's public tests and machinery) with its own HOME and TMPDIR; ``--hidden`` adds the
hidden tests (default: ``aerial_mobility/instructor/hidden_tests``) and the instructor's
reference implementation. The grade itself: :mod:`.grading`; a class: :mod:`.classgrade`.
"""
import argparse
import json
import os
import signal
import sys
from pathlib import Path

from . import classgrade, release
from ..course.files import atomic_write
from .gradescope.results import as_gradescope
from .grading import (DEFAULT_TIME_LIMIT, HIDDEN_TESTS, GradeError, as_json, format_grade,
                      grade, student_files)

__all__ = ["main", "student_files"]      # student_files: still read by the class tests


def check_output_path(option, value):
    """An output file's directory must exist (checked before any grading)."""
    path = Path(value)
    if value == "" or path.is_dir():
        raise GradeError(f"{option} {value!r} is a directory, not a file")
    if not path.parent.is_dir():
        raise GradeError(f"{option} {value}: the directory {path.parent} does not exist")
    if not os.access(path.parent, os.W_OK):
        raise GradeError(f"{option} {value}: the directory {path.parent} is not writable")
    return path


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--class" in argv:                    # the whole class (classgrade builds on grading)
        return classgrade.main(argv)
    parser = argparse.ArgumentParser(prog="python -m aerial_mobility.instructor.grade",
                                     description="Grade a submission, or a whole class "
                                                 "(--class).")
    parser.add_argument("submission", nargs="?", default=".",
                        help="the student's project or uploaded files (default .)")
    parser.add_argument("--hidden", nargs="?", const=str(HIDDEN_TESTS), metavar="PATH",
                        help="also run the hidden tests (default folder: %(const)s)")
    parser.add_argument("--json", metavar="PATH", help="also write the grade as JSON")
    parser.add_argument("--gradescope", metavar="PATH",
                        help="also write Gradescope's results.json format")
    parser.add_argument("--unisolated", action="store_true",
                        help="not root: let the student's code run as the grader's own user "
                             "(said in the results); as root the code always runs isolated")
    parser.add_argument("--time-limit", type=float, default=DEFAULT_TIME_LIMIT,
                        help="seconds for the whole grade (default %(default)g)")
    parser.add_argument("--test-time-limit", type=float, metavar="S",
                        help="at most S seconds per graded test (default: each test's own, "
                             "60 s unless it says otherwise)")
    args = parser.parse_args(argv)
    try:
        outputs = [(check_output_path(f"--{name}", value), render)
                   for name, value, render in (("json", args.json, as_json),
                                               ("gradescope", args.gradescope, as_gradescope))
                   if value is not None]
        result = grade(args.submission, args.hidden, args.unisolated, args.time_limit,
                       args.test_time_limit)
    except (GradeError, release.ReleaseError) as exc:   # e.g. run from an installed copy
        print(f"grade: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        name = str(exc) if str(exc) in ("SIGTERM", "SIGINT", "SIGHUP") else "SIGINT"
        print(f"grade: interrupted ({name}): the graded tests were stopped", file=sys.stderr)
        return 128 + signal.Signals[name].value
    print(format_grade(result))
    for path, render in outputs:
        try:
            atomic_write(path, json.dumps(render(result), indent=2) + "\n")
        except OSError as exc:
            print(f"grade: error: cannot write {path}: {exc.strerror}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
