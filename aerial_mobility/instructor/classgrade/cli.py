"""Runs in the grader (root or the instructor): the class grade's command line.

    python -m aerial_mobility.instructor.grade SUBMISSIONS --class --out DIR
        [--workers N] [--hidden [PATH]] [--force] [--unisolated] [--time-limit S]
        [--test-time-limit S] [--secret-file PATH] [--no-fork-server]

The single grade's command line adds the class's options with :func:`add_arguments` and
hands ``--class`` to :func:`main`. Bad input is one line on stderr and exit status 2; a
class with a grader error exits 1; every student-supplied string printed is escaped.
"""
import argparse
import os
import signal
import sys
from pathlib import Path

from . import job
from .run import grade_class
from .submissions import ClassError
from .text import terminal

DEFAULT_WORKERS = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") \
    else os.cpu_count() or 1


def add_arguments(parser):
    """The class's options on ``parser`` (those the single grade already has are kept)."""
    have = parser._option_string_actions

    def add(flag, **kw):
        if flag not in have:
            parser.add_argument(flag, **kw)
    add("--class", dest="klass", action="store_true",
        help="grade every submission under SUBMISSIONS (a Gradescope export or one folder "
             "per student) into --out DIR")
    add("--out", metavar="DIR", help="--class: where grades.csv, REPORT.md and "
                                     "DIR/<id>/results.json go")
    add("--workers", type=int, default=DEFAULT_WORKERS,
        help="--class: submissions graded at once (default: the cores, %(default)s)")
    add("--force", action="store_true",
        help="--class: regrade every submission, even those already graded")
    add("--secret-file", metavar="PATH",
        help="--class: the key that signs stored results, kept outside DIR (default: "
             "$XDG_CONFIG_HOME or ~/.config, aerial_mobility/classgrade.key; made if absent)")
    add("--no-fork-server", dest="fork_server", action="store_false",
        help="--class: start every Python afresh (slower; see classgrade/forkserver.py)")
    add("--hidden", nargs="?", const=str(job.grading.HIDDEN_TESTS), metavar="PATH",
        help="also run the hidden tests (default folder: %(const)s)")
    add("--unisolated", action="store_true",
        help="not root: let the student's code run as the grader's own user")
    add("--time-limit", type=float, metavar="S",
        help=f"seconds per submission (--class default {job.DEFAULT_TIME_LIMIT:g})")
    add("--test-time-limit", type=float, metavar="S", help="at most S seconds per graded test")
    return parser


def _forward_signals():
    def handler(signum, frame):
        raise KeyboardInterrupt(signal.Signals(signum).name)
    for name in ("SIGTERM", "SIGINT", "SIGHUP"):
        signal.signal(getattr(signal, name), handler)


def error(message):
    print(f"grade: error: {terminal(message)}", file=sys.stderr)
    return 2


def main(args):
    """Grade the class ``args`` describe (parsed with :func:`add_arguments`); exit status."""
    if not getattr(args, "out", None):
        return error("--class needs --out DIR")
    if args.workers < 1:
        return error("argument --workers: must be at least 1")
    time_limit = job.DEFAULT_TIME_LIMIT if args.time_limit is None else args.time_limit
    if not time_limit > 0 or not (args.test_time_limit is None or args.test_time_limit > 0):
        return error("--time-limit and --test-time-limit must be positive")
    _forward_signals()
    try:
        subs, records = grade_class(args.submission, args.out, args.workers, args.hidden,
                                    args.force, time_limit, args.test_time_limit,
                                    args.fork_server, args.unisolated, args.secret_file)
    except (ClassError, job.grading.GradeError) as exc:
        return error(str(exc))
    except OSError as exc:
        return error(f"{exc.filename or ''}: {exc.strerror}")
    except KeyboardInterrupt as exc:
        name = str(exc) if str(exc) in ("SIGTERM", "SIGINT", "SIGHUP") else "SIGINT"
        print(f"grade: interrupted ({name}): the graded processes were stopped; rerun the "
              "same command to finish the class", file=sys.stderr)
        return 128 + signal.Signals[name].value
    counts = {s: sum(r["class"]["status"] == s for r in records.values()) for s in job.STATUSES}
    print("class: " + ", ".join(f"{n} {s}" for s, n in counts.items() if n)
          + f"; {terminal(Path(args.out) / 'grades.csv')}, "
            f"{terminal(Path(args.out) / 'REPORT.md')}")
    return 1 if counts[job.GRADER_ERROR] else 0


def parser():
    """The class's own parser (the single grade's command line builds its own)."""
    p = argparse.ArgumentParser(prog="python -m aerial_mobility.instructor.grade SUBMISSIONS "
                                     "--class", description="Grade a whole class.")
    p.add_argument("submission", help="a Gradescope export or one folder per student")
    return add_arguments(p)
