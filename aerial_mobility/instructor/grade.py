"""Grade a submission: the instructor's tests on the student's code, weighted per problem.

    python -m aerial_mobility.instructor.grade [SUBMISSION] [--hidden [PATH]]
        [--json PATH] [--gradescope PATH] [--unisolated]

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
import stat
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import release, sandbox
from .points import POINTS, PUBLIC_POINTS

ROOT = release.ROOT
HIDDEN_TESTS = ROOT / "aerial_mobility" / "instructor" / "hidden_tests"
REFERENCE_NAME = "am_reference"
DEFAULT_TIME_LIMIT = 1800.0        # the whole grade (each test has its own limit too)
WORKER_MEMORY = 4 << 30            # bytes of address space for one worker
WORKER_PROCESSES = 64              # processes (and threads) of the grade's uid
WORKER_FILE_SIZE = 64 << 20        # bytes of one file the student's code writes


class GradeError(Exception):
    """The grade cannot be given (bad submission path, tests not runnable, tampering)."""


def marker(problem):
    return problem.replace("-", "")


def student_files(root=ROOT):
    """The files of the student's functions (those with solution blocks), relative paths."""
    return sorted({b.path for b in release.all_blocks(root)})


# ----------------------------------------------------------------- the copy
MAX_FILE = 1 << 20                 # bytes of one submitted file


def _refuse_special(path, submission):
    """A symlink, device, FIFO or directory where a file should be: one line naming it."""
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return False
    kind = ("a symbolic link" if stat.S_ISLNK(info.st_mode) else "a directory"
            if stat.S_ISDIR(info.st_mode) else None if stat.S_ISREG(info.st_mode)
            else "a device, FIFO or socket")
    if kind:
        raise GradeError(f"{path.relative_to(submission)} in the submission is {kind}, not "
                         "a regular file: refused")
    return True


def find_submitted(submission, rel):
    """The submitted file for ``rel`` ('aerial_mobility/quadrotor.py'), or None.

    Looks for SUBMISSION/rel, then for one file of that name (under an 'aerial_mobility'
    folder or anywhere) in the upload, as Gradescope keeps a student's folders. Symbolic
    links are never followed: one named like a student file (or its folder) is refused.
    """
    direct = submission / rel
    for parent in list(reversed(Path(rel).parents))[1:]:
        if (submission / parent).is_symlink():
            raise GradeError(f"{parent} in the submission is a symbolic link, not a "
                             "directory: refused")
    if _refuse_special(direct, submission):
        return direct
    name = Path(rel).name
    candidates = []
    for folder, dirs, files in os.walk(submission, followlinks=False):
        here = Path(folder)
        skip = {"__pycache__", release.INSTRUCTOR_DIR, ".git"}
        if here == submission:
            skip.add("tests")
        for d in dirs:
            if d == "aerial_mobility" and (here / d).is_symlink():
                raise GradeError(f"{(here / d).relative_to(submission)} in the submission is "
                                 "a symbolic link, not a directory: refused")
        dirs[:] = [d for d in dirs if d not in skip and not (here / d).is_symlink()]
        if name in files or name in dirs:
            if _refuse_special(here / name, submission):
                candidates.append(here / name)
    candidates.sort()
    in_package = [p for p in candidates if p.parent.name == "aerial_mobility"]
    for group in (in_package, candidates):
        if len(group) == 1:
            return group[0]
        if len(group) > 1:
            raise GradeError(f"{submission} holds {len(group)} files named {name} "
                             f"({', '.join(str(p.relative_to(submission)) for p in group[:3])})"
                             "; submit one")
    return None


def read_submitted(path, submission):
    """The bytes of one submitted file: a regular file (never through a link), size-limited."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError as exc:
        raise GradeError(f"{path.relative_to(submission)} in the submission cannot be read "
                         f"({exc.strerror}): refused") from None
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
            raise GradeError(f"{path.relative_to(submission)} in the submission is not a "
                             "regular file: refused")
        data = f.read(MAX_FILE + 1)
    if len(data) > MAX_FILE:
        raise GradeError(f"{path.relative_to(submission)} in the submission is larger than "
                         f"{MAX_FILE // 1024} KiB: refused")
    return data


SITECUSTOMIZE = '''"""Grading: every aerial_mobility module comes from the graded copy; the student's
modules are proxies of a worker process (am_sandbox)."""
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
import am_sandbox
am_sandbox.install()
'''


def _copy_tree(src, dst):
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.pyc",
                                                            release.INSTRUCTOR_DIR))


def build_copy(top, submission, hidden):
    """Lay out the grade under ``top`` (root's or the grader's, 0700): ``trusted/``, the
    copy the tests run in (the release with its stubs where the student's files go, the
    hidden tests, the reference, the proxies), and ``jail/``, the worker's (the release's
    package with the student's files, a private tmp). Returns (project, jail, notes)."""
    texts, notes = {}, []
    for rel in student_files():
        found = find_submitted(submission, rel)
        if found is None:
            notes.append(f"{rel} not found in the submission: its problems are graded as "
                         "not implemented")
            continue
        texts[rel] = read_submitted(found, submission)
    trusted = top / "trusted"
    project = trusted / "project"
    release.write_release(project)
    if hidden is not None:
        shutil.copytree(hidden, project / "tests" / "hidden",
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        _copy_tree(ROOT / "aerial_mobility", trusted / "reference" / REFERENCE_NAME)
    pin = trusted / "pin"
    pin.mkdir()
    (pin / "sitecustomize.py").write_text(SITECUSTOMIZE.format(root=str(project)))
    shutil.copyfile(Path(__file__).with_name("sandbox.py"), pin / "am_sandbox.py")
    for name in ("home", "tmp"):
        (trusted / name).mkdir()
    jail = top / "jail"
    package = jail / "pkg" / "aerial_mobility"
    package.mkdir(parents=True)
    for path in (project / "aerial_mobility").glob("*.py"):
        (package / path.name).write_bytes(texts.get(f"aerial_mobility/{path.name}",
                                                    path.read_bytes()))
    (jail / "tmp").mkdir()
    return project, jail, notes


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
    isolation: dict = field(default_factory=dict)   # uid, isolated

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


def sandbox_config(project, top, jail, uid, time_limit):
    """The worker's settings (read by the test process, which starts the workers)."""
    student = {Path(rel).name for rel in student_files()}
    preload = sorted(p.stem for p in (project / "aerial_mobility").glob("*.py")
                     if p.name not in student and p.name != "__init__.py")
    isolated = uid is not None
    limits = {"RLIMIT_AS": WORKER_MEMORY, "RLIMIT_NPROC": WORKER_PROCESSES,
              "RLIMIT_FSIZE": WORKER_FILE_SIZE, "RLIMIT_CPU": int(time_limit) + 60,
              "RLIMIT_NOFILE": 256, "RLIMIT_CORE": 0}
    return {"jail": str(jail), "uid": uid if isolated else os.getuid(),
            "gid": uid if isolated else os.getgid(), "isolated": isolated,
            "limits": limits, "preload": preload,
            "home": str(jail / "tmp"), "log": str(top / "trusted" / "worker.log"),
            "sandbox_py": str(top / "trusted" / "pin" / "am_sandbox.py"),
            "project": str(project), "reply_limit": time_limit}


def run_graded(project, top, hidden, time_limit, test_time_limit=None):
    """Run the graded pytest (the trusted test process); returns (records, log tail,
    timed out). The student's code runs in the workers that process starts."""
    selection = " or ".join(marker(p) for p in POINTS)
    paths = ["tests"] + (["tests/hidden"] if hidden else [])
    read_fd, write_fd = os.pipe()
    trusted = top / "trusted"
    pythonpath = [str(project), str(trusted / "pin")] + (
        [str(trusted / "reference")] if hidden else [])
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(trusted / "home"),
           "TMPDIR": str(trusted / "tmp"), "PYTHONPATH": os.pathsep.join(pythonpath),
           "MPLBACKEND": "Agg", "PYTHONDONTWRITEBYTECODE": "1", "PYTHONHASHSEED": "0",
           "LC_ALL": "C.UTF-8", "AM_GRADE_FD": str(write_fd),
           sandbox.CONFIG_ENV: str(trusted / "sandbox.json")}
    if test_time_limit is not None:
        env["AM_GRADE_TEST_LIMIT"] = str(test_time_limit)
    log_path = trusted / "pytest.log"
    holder = {}
    with open(log_path, "w") as log, _forwarding_signals(holder):
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                 "--continue-on-collection-errors", "-o", "addopts=", "-m", selection,
                 "--rootdir", str(project), *paths],
                cwd=project, env=env, stdin=subprocess.DEVNULL, stdout=log,
                stderr=subprocess.STDOUT, pass_fds=(write_fd,), start_new_session=True)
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
    submission = Path(submission)
    if not submission.is_dir():
        raise GradeError(f"{submission} is not a directory")
    submission = submission.resolve()
    if hidden is not None:
        hidden = Path(hidden).resolve()
        if not hidden.is_dir() or not any(hidden.glob("test_*.py")):
            raise GradeError(f"{hidden} holds no hidden tests (test_*.py)")
    isolated = os.geteuid() == 0
    if not isolated and not unisolated:
        raise GradeError("not root: the student's code cannot run as a user of its own; "
                         "grade as root, or pass --unisolated to let it run as the grader's "
                         "own user")
    top = Path(tempfile.mkdtemp(prefix="am_grade_"))
    uid = None
    try:
        project, jail, notes = build_copy(top, submission, hidden)
        if isolated:
            uid = sandbox.allocate_uid()
            for path in [jail, *jail.rglob("*")]:
                path.chmod(0o755 if path.is_dir() else 0o644)
            os.chown(jail / "tmp", uid, uid)
            (jail / "tmp").chmod(0o700)
        else:
            notes.insert(0, unisolated_note())
        config = sandbox_config(project, top, jail, uid, time_limit)
        (top / "trusted" / "sandbox.json").write_text(json.dumps(config))
        records, tail, timed_out = run_graded(project, top, hidden is not None, time_limit,
                                              test_time_limit)
        tests, finished = collect_results(records, project, hidden is not None, tail, timed_out)
        for r in records:
            notes += [n for n in r.get("sandbox_notes", []) if isinstance(n, str)]
        if not finished and not timed_out:
            notes.append("the test process ended before its end (a crash?): tests without "
                         "a result count as failed")
        if timed_out:
            notes.append(f"the grade stopped at its time limit of {time_limit:g} s")
        return Grade(tests, score(tests, hidden is not None), hidden is not None, notes,
                     {"uid": uid, "isolated": isolated})
    finally:
        if uid is not None:
            try:
                sandbox.kill_uid(uid)
                sandbox.remove_files_of(uid)
            finally:
                sandbox.release_uid(uid)
        if os.environ.get("AM_GRADE_KEEP"):           # debugging the grader: keep its files
            print(f"grade: kept {top}", file=sys.stderr)
        else:
            shutil.rmtree(top, ignore_errors=True)


# ------------------------------------------------------ no points for no work
#: Trivial answers per stub: zeros of the right shape, NaN of that shape, the inputs
#: unchanged (a step that does nothing, a law that returns its first input).
_Z2, _Z4 = "np.zeros(2)", "np.zeros(4)"
TRIVIAL = {
    "Quadrotor_2D.dynamics": {"zeros": "self.p = self.v = self.u = np.zeros(2); self.theta = self.omega = 0.0",
                              "nan": "self.p = self.v = self.u = np.full(2, np.nan); self.theta = self.omega = np.nan",
                              "unchanged": "pass"},
    "Quadrotor_2D.cascaded_control": {"zeros": f"return {_Z2}", "nan": "return np.full(2, np.nan)",
                                      "unchanged": "return np.asarray(p_d, float)"},
    "Quadrotor_2D.linear_control": {"zeros": f"return {_Z2}", "nan": "return np.full(2, np.nan)",
                                    "unchanged": "return np.asarray(p_d, float)"},
    "lqr_hover_model": {"zeros": "return np.zeros((6, 6)), np.zeros((6, 2))",
                        "nan": "return np.full((6, 6), np.nan), np.full((6, 2), np.nan)",
                        "unchanged": "return np.eye(6) * g, np.ones((6, 2))"},
    "Figure8.update": {"zeros": "z = np.zeros(np.shape(t) + (2,)); return Reference(z, z, z, z, z)",
                       "nan": "z = np.full(np.shape(t) + (2,), np.nan); return Reference(z, z, z, z, z)",
                       "unchanged": "z = np.stack([t, t], -1) * 1.0; return Reference(z, z, z, z, z)"},
    "Spiral.update": {"zeros": "z = np.zeros(np.shape(t) + (3,)); return Reference(z, z, z, z, z, yaw=self.yaw)",
                      "nan": "z = np.full(np.shape(t) + (3,), np.nan); return Reference(z, z, z, z, z, yaw=self.yaw)",
                      "unchanged": "z = np.stack([t, t, t], -1) * 1.0; return Reference(z, z, z, z, z, yaw=self.yaw)"},
    "rest_to_rest_coefficients": {"zeros": "return np.zeros(10)", "nan": "return np.full(10, np.nan)",
                                  "unchanged": "return np.arange(10.0)"},
    "flatness_2d": {"zeros": "z = np.zeros(np.shape(a)[:-1]); return z, z, z",
                    "nan": "z = np.full(np.shape(a)[:-1], np.nan); return z, z, z",
                    "unchanged": "return np.asarray(a, float)[..., 0], np.asarray(j, float)[..., 0], np.asarray(s, float)[..., 0]"},
    "Quadrotor.dynamics": {"zeros": "self.p = self.v = self.omega = np.zeros(3); self.u = np.zeros(4)",
                           "nan": "self.p = self.v = self.omega = np.full(3, np.nan); self.u = np.full(4, np.nan)",
                           "unchanged": "pass"},
    "Quadrotor.cascaded_control": {"zeros": f"return {_Z4}", "nan": "return np.full(4, np.nan)",
                                   "unchanged": "return np.concatenate([np.asarray(p_d, float), [yaw_d]])"},
    "Quadrotor._integral_update": {"zeros": "self.d_hat = np.zeros(3)", "nan": "self.d_hat = np.full(3, np.nan)",
                                   "unchanged": "pass"},
    "Quadrotor._l1_update": {"zeros": "self.d_hat = np.zeros(3)", "nan": "self.d_hat = np.full(3, np.nan)",
                             "unchanged": "pass"},
    "Quadrotor._l1_predict": {"zeros": "pass", "nan": "self.d_hat = np.full(3, np.nan)", "unchanged": "pass"},
}
TRIVIAL_KINDS = ("zeros", "nan", "unchanged", "skip")
_STUB_LINE = __import__("re").compile(
    r"^(?P<indent>[ \t]*)raise NotImplementedError\('Problem [AB]-\d(?: \([^)]+\))?: complete "
    r"(?P<name>[\w.]+)'\)$", __import__("re").M)


def trivial_submission(kind, out):
    """The release with every stub replaced by the trivial answer ``kind`` (a submission)."""
    release.write_release(out)
    for rel in student_files():
        path = out / rel
        text = path.read_text()

        def replace(match):
            indent, name = match.group("indent"), match.group("name")
            if kind == "skip":
                code = "import pytest; pytest.skip('not done')"
            else:
                code = TRIVIAL[name][kind]
            return indent + code
        path.write_text(_STUB_LINE.sub(replace, text))
    return out


def passes_for_no_work(kinds=TRIVIAL_KINDS, hidden=HIDDEN_TESTS, **options):
    """``{kind: [graded tests that pass for that trivial answer]}`` (each kind one grade)."""
    found = {}
    for kind in kinds:
        with tempfile.TemporaryDirectory(prefix="am_no_work_") as tmp:
            result = grade(trivial_submission(kind, Path(tmp) / kind), hidden, **options)
        found[kind] = sorted(t.nodeid for t in result.tests if t.outcome == "passed")
    return found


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
    if "--class" in argv:                    # the whole class: classgrade.py, which builds on
        import importlib                     # this module (handed over by name: no cycle)
        return importlib.import_module(__package__ + ".classgrade").main(argv)
    parser = argparse.ArgumentParser(prog="python -m aerial_mobility.instructor.grade",
                                     description=__doc__.strip().splitlines()[0])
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
    parser.add_argument("--as-root", action="store_true", help=argparse.SUPPRESS)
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
