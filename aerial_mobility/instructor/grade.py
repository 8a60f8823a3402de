"""Grade a submission: the instructor's tests on the student's code, weighted per problem.

    python -m aerial_mobility.instructor.grade [SUBMISSION] [--hidden [PATH]]
        [--json PATH] [--gradescope PATH] [--user NAME | --as-root]

SUBMISSION is a student project (or just its files, as Gradescope lays an upload out);
only the files that hold the student's functions are taken from it. They are graded in a
throw-away copy of the student release (the instructor's public tests, conftest and
machinery) with its own HOME and TMPDIR; ``--hidden`` adds the hidden tests (default:
``aerial_mobility/instructor/hidden_tests``) and the instructor's reference implementation.
Every graded test has a weight; a problem's weights add up to its points (public + hidden);
without the hidden tests the public weights are scaled to the problem's points.
"""
import argparse
import contextlib
import json
import os
import pwd
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import release
from .points import POINTS, PUBLIC_POINTS

ROOT = release.ROOT
HIDDEN_TESTS = ROOT / "aerial_mobility" / "instructor" / "hidden_tests"
REFERENCE_NAME = "am_reference"
DEFAULT_TIME_LIMIT = 1800.0        # the whole grade (each test has its own limit too)
UNPRIVILEGED_USER = "nobody"


class GradeError(Exception):
    """The grade cannot be given (bad submission path, tests not runnable, tampering)."""


def marker(problem):
    return problem.replace("-", "")


def student_files(root=ROOT):
    """The files of the student's functions (those with solution blocks), relative paths."""
    return sorted({b.path for b in release.all_blocks(root)})


# ----------------------------------------------------------------- the copy
def find_submitted(submission, rel):
    """The submitted file for ``rel`` ('aerial_mobility/quadrotor.py'), or None.

    Looks for SUBMISSION/rel, then for one file of that name (under an 'aerial_mobility'
    folder or anywhere) in the upload, as Gradescope keeps a student's folders.
    """
    direct = submission / rel
    if direct.is_file():
        return direct
    name = Path(rel).name
    candidates = [p for p in sorted(submission.rglob(name)) if p.is_file()
                  and "__pycache__" not in p.parts and "instructor" not in p.parts
                  and "tests" not in p.relative_to(submission).parts]
    in_package = [p for p in candidates if p.parent.name == "aerial_mobility"]
    for group in (in_package, candidates):
        if len(group) == 1:
            return group[0]
        if len(group) > 1:
            raise GradeError(f"{submission} holds {len(group)} files named {name} "
                             f"({', '.join(str(p.relative_to(submission)) for p in group[:3])})"
                             "; submit one")
    return None


SITECUSTOMIZE = '''"""Grading: every aerial_mobility module comes from the graded copy."""
import importlib.machinery, sys
_ROOT = {root!r}
class _Pinned:
    @classmethod
    def find_spec(cls, fullname, path=None, target=None):
        if fullname != "aerial_mobility" and not fullname.startswith("aerial_mobility."):
            return None
        parent = fullname.rpartition(".")[0]
        where = [_ROOT] if not parent else [_ROOT + "/" + parent.replace(".", "/")]
        spec = importlib.machinery.PathFinder.find_spec(fullname, where)
        if spec is None:
            raise ModuleNotFoundError("No module named %r in %s" % (fullname, _ROOT), name=fullname)
        return spec
sys.meta_path.insert(0, _Pinned)
'''


def _copy_tree(src, dst):
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.pyc",
                                                            release.INSTRUCTOR_DIR))


def build_copy(top, submission, hidden):
    """Lay out the throw-away copy under ``top``; returns (project dir, notes)."""
    project = top / "project"
    release.write_release(project)
    notes = []
    for rel in student_files():
        found = find_submitted(submission, rel)
        if found is None:
            notes.append(f"{rel} not found in the submission: its problems are graded as "
                         "not implemented")
            continue
        shutil.copyfile(found, project / rel)
    if hidden is not None:
        shutil.copytree(hidden, project / "tests" / "hidden",
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        reference = top / "reference" / REFERENCE_NAME
        _copy_tree(ROOT / "aerial_mobility", reference)
    pin = top / "pin"
    pin.mkdir()
    (pin / "sitecustomize.py").write_text(SITECUSTOMIZE.format(root=str(project)))
    for name in ("home", "tmp"):
        (top / name).mkdir()
    return project, notes


# ------------------------------------------------------------ who runs it
def resolve_user(user, as_root):
    """The (uid, gid, name) to run the graded tests as, or None (the grader's own user)."""
    if as_root or os.geteuid() != 0:
        if user and os.geteuid() != 0:
            raise GradeError("--user needs the grader to run as root")
        return None
    name = user or UNPRIVILEGED_USER
    try:
        entry = pwd.getpwnam(name)
    except KeyError:
        raise GradeError(f"no user {name!r} to run the graded tests as (--user)") from None
    if entry.pw_uid == 0:
        raise GradeError(f"--user {name} is root; choose an unprivileged user")
    return entry.pw_uid, entry.pw_gid, name


def _reachable_tmp():
    """A temporary directory whose ancestors everyone may traverse (for the switched user)."""
    for candidate in (tempfile.gettempdir(), "/tmp", "/var/tmp"):
        path = Path(candidate).resolve()
        if path.is_dir() and all(p.stat().st_mode & 0o001 for p in [path, *path.parents]):
            return str(path)
    raise GradeError("no temporary directory the unprivileged user can reach")


def drop_privileges(ids):
    """A ``preexec_fn``: become the unprivileged user (after the new session is made)."""
    def switch():
        os.setgroups([])
        os.setgid(ids[1])
        os.setuid(ids[0])
        os.umask(0o022)
    return switch


def hand_over(top, project, ids):
    """Sources read-only for the graded user, HOME and TMPDIR its own."""
    for path in [top, *top.rglob("*")]:
        os.chown(path, 0, 0, follow_symlinks=False)
        if not path.is_symlink():
            path.chmod(0o755 if path.is_dir() else 0o644)
    for name in ("home", "tmp"):
        os.chown(top / name, ids[0], ids[1])
        (top / name).chmod(0o700)


def check_interpreter(ids, env):
    """The unprivileged user must be able to run this Python with its packages."""
    try:
        proc = subprocess.run([sys.executable, "-c", "import numpy, scipy, control, pytest"],
                              env=env, preexec_fn=drop_privileges(ids), capture_output=True,
                              text=True, stdin=subprocess.DEVNULL, timeout=120, cwd="/")
        failed = proc.returncode != 0
        last = (proc.stderr.strip().splitlines() or ["exit status %d" % proc.returncode])[-1]
    except OSError as exc:
        failed, last = True, exc.strerror
    if failed:
        raise GradeError(f"the graded tests run as user {ids[2]!r}, who cannot run "
                         f"{sys.executable} with its packages ({last}); install Python where "
                         "that user can read it, pick another with --user, or grade with "
                         "--as-root (graded code can then write wherever root can)")


def unprivileged_python_works(user=UNPRIVILEGED_USER):
    """Can ``user`` run this Python and its packages? (False when not root.)"""
    if os.geteuid() != 0:
        return False
    try:
        check_interpreter(resolve_user(user, False), {"PATH": os.environ.get("PATH", "")})
    except GradeError:
        return False
    return True


# ---------------------------------------------------------------- running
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

    @property
    def total(self):
        return round(sum(r["points"] for r in self.rows), 2)


@contextlib.contextmanager
def _forwarding_signals(proc_holder):
    """SIGTERM / SIGINT / SIGHUP to the grader end the graded process group first."""
    def handler(signum, frame):
        proc = proc_holder.get("proc")
        if proc is not None and proc.poll() is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)
        raise KeyboardInterrupt(signal.Signals(signum).name)

    names = ("SIGTERM", "SIGINT", "SIGHUP")
    previous = {}
    for name in names:
        sig = getattr(signal, name)
        previous[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _read_channel(fd, proc, deadline):
    """Every line the graded pytest writes on the pipe, until EOF or the deadline."""
    data, timed_out = b"", False
    with os.fdopen(fd, "rb", buffering=0) as pipe:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                timed_out = True
                break
            ready, _, _ = select.select([pipe], [], [], min(left, 1.0))
            if ready:
                chunk = pipe.read(65536)
                if not chunk:
                    break
                data += chunk
    return data.decode("utf-8", "replace").splitlines(), timed_out


def run_graded(project, top, hidden, ids, time_limit, test_time_limit=None):
    """Run the graded pytest; returns (records, log tail, timed out)."""
    selection = " or ".join(marker(p) for p in POINTS)
    paths = ["tests"] + (["tests/hidden"] if hidden else [])
    read_fd, write_fd = os.pipe()
    pythonpath = [str(project), str(top / "pin")] + ([str(top / "reference")] if hidden else [])
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(top / "home"),
           "TMPDIR": str(top / "tmp"), "PYTHONPATH": os.pathsep.join(pythonpath),
           "MPLBACKEND": "Agg", "PYTHONDONTWRITEBYTECODE": "1", "PYTHONHASHSEED": "0",
           "LC_ALL": "C.UTF-8", "AM_GRADE_FD": str(write_fd)}
    if test_time_limit is not None:
        env["AM_GRADE_TEST_LIMIT"] = str(test_time_limit)
    if ids is not None:
        check_interpreter(ids, {k: v for k, v in env.items() if k != "AM_GRADE_FD"})
    log_path = top / "pytest.log"
    holder = {}
    with open(log_path, "w") as log, _forwarding_signals(holder):
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                 "--continue-on-collection-errors", "-o", "addopts=", "-m", selection,
                 "--rootdir", str(project), *paths],
                cwd=project, env=env, stdin=subprocess.DEVNULL, stdout=log,
                stderr=subprocess.STDOUT, pass_fds=(write_fd,), start_new_session=True,
                preexec_fn=drop_privileges(ids) if ids is not None else None)
        finally:
            os.close(write_fd)
        holder["proc"] = proc
        try:
            lines, timed_out = _read_channel(read_fd, proc, time.monotonic() + time_limit)
        finally:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)        # and whatever it left running
            proc.wait()
    tail = log_path.read_text(errors="replace").strip().splitlines()[-5:]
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
    return records, tail, timed_out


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


def grade(submission, hidden=None, user=None, as_root=False, time_limit=DEFAULT_TIME_LIMIT,
          test_time_limit=None):
    """Grade ``submission``; ``hidden`` is the hidden tests' folder (or None). Returns a Grade."""
    submission = Path(submission)
    if not submission.is_dir():
        raise GradeError(f"{submission} is not a directory")
    submission = submission.resolve()
    if hidden is not None:
        hidden = Path(hidden).resolve()
        if not hidden.is_dir() or not any(hidden.glob("test_*.py")):
            raise GradeError(f"{hidden} holds no hidden tests (test_*.py)")
    ids = resolve_user(user, as_root)
    top = Path(tempfile.mkdtemp(prefix="am_grade_", dir=_reachable_tmp() if ids else None))
    try:
        project, notes = build_copy(top, submission, hidden)
        if ids is not None:
            hand_over(top, project, ids)
        records, tail, timed_out = run_graded(project, top, hidden is not None, ids, time_limit,
                                              test_time_limit)
        tests, finished = collect_results(records, project, hidden is not None, tail, timed_out)
        if not finished and not timed_out:
            notes.append("the test process ended before its end (a crash?): tests without "
                         "a result count as failed")
        if timed_out:
            notes.append(f"the grade stopped at its time limit of {time_limit:g} s")
        return Grade(tests, score(tests, hidden is not None), hidden is not None, notes)
    finally:
        shutil.rmtree(top, ignore_errors=True)


# ---------------------------------------------------------------- output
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
            lines += [f"  {f}" for f in r["failures"]]
    lines += [f"note: {n}" for n in result.notes]
    return "\n".join(lines)


def as_json(result):
    return {"problems": [{k: v for k, v in r.items()} for r in result.rows],
            "total": result.total, "max_total": sum(POINTS.values()), "hidden": result.hidden,
            "tests": [t.__dict__ for t in result.tests], "notes": result.notes}


def as_gradescope(result):
    """Gradescope's results.json: one entry per test, hidden tests shown after the due date."""
    tests = []
    for t in sorted(result.tests, key=lambda t: (list(POINTS).index(t.problem), t.nodeid)):
        scale = POINTS[t.problem] / (POINTS[t.problem] if result.hidden
                                     else PUBLIC_POINTS[t.problem])
        entry = {"name": f"{t.problem}: {t.nodeid}", "max_score": round(t.weight * scale, 4),
                 "score": round(t.weight * scale, 4) if t.outcome == "passed" else 0.0,
                 "output": t.reason or t.outcome,
                 "visibility": "after_due_date" if t.hidden else "visible"}
        if t.outcome == "skipped":
            entry["max_score"] = 0.0
            entry["output"] = "skipped: " + t.reason
        tests.append(entry)
    return {"score": result.total, "tests": tests,
            "output": "\n".join(result.notes) if result.notes else ""}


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
    if "--class" in argv:                    # the whole class: classgrade.py
        from . import classgrade
        return classgrade.main(argv)
    parser = argparse.ArgumentParser(prog="python -m aerial_mobility.instructor.grade",
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument("submission", nargs="?", default=".",
                        help="the student's project or uploaded files (default .)")
    parser.add_argument("--hidden", nargs="?", const=str(HIDDEN_TESTS), metavar="PATH",
                        help="also run the hidden tests (default folder: %(const)s)")
    parser.add_argument("--json", metavar="PATH", help="also write the grade as JSON")
    parser.add_argument("--gradescope", metavar="PATH",
                        help="also write Gradescope's results.json format")
    parser.add_argument("--user", help=f"as root, run the graded tests as this user "
                                       f"(default {UNPRIVILEGED_USER})")
    parser.add_argument("--as-root", action="store_true",
                        help="as root, do not switch user (graded code can write anywhere)")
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
        if not args.time_limit > 0 or not (args.test_time_limit is None
                                            or args.test_time_limit > 0):
            raise GradeError("--time-limit and --test-time-limit must be positive")
        result = grade(args.submission, args.hidden, args.user, args.as_root, args.time_limit,
                       args.test_time_limit)
    except (GradeError, release.ReleaseError) as exc:   # e.g. run from an installed copy
        print(f"grade: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        name = str(exc) if str(exc) in ("SIGTERM", "SIGINT", "SIGHUP") else "SIGINT"
        print(f"grade: interrupted ({name}): the graded tests were stopped", file=sys.stderr)
        return 128 + signal.Signals[name].value
    print(format_grade(result))
    from ..course.files import atomic_write
    for path, render in outputs:
        try:
            atomic_write(path, json.dumps(render(result), indent=2) + "\n")
        except OSError as exc:
            print(f"grade: error: cannot write {path}: {exc.strerror}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
