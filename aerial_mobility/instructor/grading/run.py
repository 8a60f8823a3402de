"""Runs in the grader (root or the instructor): the graded pytest, the trusted test process.

It runs in the grade's copy with the grading plugin (:mod:`.plugin`, as ``-p``), an
environment of its own and a results pipe (:data:`.results.CHANNEL_ENV`); the student's code
runs in the workers that process starts. SIGTERM, SIGINT and SIGHUP to the grader end it first.

As root the test process is PID 1 of a PID namespace of its own (:data:`LAUNCH`): when it
ends, or when the grader dies (even by SIGKILL: a parent-death signal, checked after the
fork), every process it started ends with it (the scripts its tests run, the workers, the
student's processes in their own namespaces inside).
"""
import contextlib
import ctypes
import os
import re
import signal
import subprocess
import sys
import time

from ...problems import PROBLEMS, marker
from ..sandbox import limits
from ..sandbox.config import CONFIG_ENV
from .results import CHANNEL_ENV, LIMIT_ENV, parse_records, read_channel
from .staging import PLUGIN_NAME


#: ``python -c LAUNCH TOP LOCK FD ARGS...``: the launcher (in the grader's namespace) makes
#: a PID namespace whose init is the test process (``pytest.main(ARGS)``) and waits for it,
#: holding nothing of the results pipe FD (its end is the test process's closing it).
#: SIGUSR1 (the grader has the results): it ends the test process and reaps it, then ends,
#: so that nothing is left for a subreaper to adopt.
#: The grader's death reaches it as SIGTERM (set before the exec and checked): it ends the
#: test process (so its whole namespace), removes the grade's folder TOP and the uid's
#: lock LOCK ("-": none) and ends. Not root, or no PID namespace: pytest runs right here.
LAUNCH = """
import ctypes, os, select, shutil, signal, sys
top, lock, channel, args = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4:]
libc = ctypes.CDLL(None, use_errno=True)
if os.geteuid() != 0 or libc.unshare(0x20000000) != 0:       # CLONE_NEWPID
    import pytest
    sys.exit(int(pytest.main(args)))
alive_r, alive_w = os.pipe()
child = os.fork()
if child == 0:                                               # PID 1: the test process
    os.close(alive_w)
    libc.prctl(1, signal.SIGKILL, 0, 0, 0)                   # PR_SET_PDEATHSIG
    if select.select([alive_r], [], [], 0)[0]:               # the launcher is gone
        os._exit(1)
    os.close(alive_r)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    import pytest
    sys.exit(int(pytest.main(args)))
os.close(alive_r)
def finished(signum, frame):                                 # SIGUSR1: the results are in
    try:
        os.kill(child, signal.SIGKILL)
        os.waitpid(child, 0)
    except OSError:
        pass
    os._exit(0)
signal.signal(signal.SIGUSR1, finished)
os.close(channel)
def orphaned(signum, frame):                                 # the grader died
    os.kill(child, signal.SIGKILL)
    os.waitpid(child, 0)
    shutil.rmtree(top, ignore_errors=True)
    if lock != "-":
        try:
            os.unlink(lock)
        except OSError:
            pass
    os._exit(1)
signal.signal(signal.SIGTERM, orphaned)
while True:
    try:
        _, status = os.waitpid(child, 0)
        break
    except InterruptedError:
        continue
os._exit(os.waitstatus_to_exitcode(status) & 0xFF)
"""
_PRCTL = ctypes.CDLL(None, use_errno=True).prctl
#: A problem's marker in a test file's text (``@pytest.mark.A2(weight=...)``).
GRADED_MARK = re.compile(r"\bmark\.(?:%s)\b" % "|".join(marker(p) for p in PROBLEMS))


def graded_test_files(folders):
    """The test files (``test_*.py``) in ``folders`` that hold graded tests, a problem's
    marker in their text: only they are collected (importing the others, the tests of
    the figures, the viewer and the command line, costs a second or two a grade)."""
    return [path for folder in folders for path in sorted(folder.glob("test_*.py"))
            if GRADED_MARK.search(path.read_text(encoding="utf-8", errors="replace"))]


def _tied_to(parent, bounds=None):
    """Before the exec: SIGTERM when ``parent`` (the grader) dies; end if it is gone; in the
    grade's CPU groups (``bounds``: its CPU counted with the student's)."""
    def tie():
        _PRCTL(1, signal.SIGTERM, 0, 0, 0)              # PR_SET_PDEATHSIG
        if os.getppid() != parent:
            os._exit(1)
        if bounds is not None:
            bounds.enter(os.getpid(), student=False)
    return tie


@contextlib.contextmanager
def _forwarding_signals(proc_holder):
    """SIGTERM / SIGINT / SIGHUP to the grader end the graded process group first. The first
    one ends the grade: those signals are ignored from then on (not restored), so that a
    repeat cannot interrupt the grade's cleanup (a parent-death signal comes once per thread
    of a dying parent, as the kernel hands the grader from one to the next)."""
    fired = []

    def handler(signum, frame):
        fired.append(signum)
        for sig in previous:
            signal.signal(sig, signal.SIG_IGN)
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
        if not fired:
            for sig, old in previous.items():
                signal.signal(sig, old)


def _end(proc):
    """The results are in (or the grade stops): the launcher ends the test process and
    reaps it (SIGUSR1, without waiting for pytest's own cleanup; through the fork server's
    client, which passes it on), then whatever is left in its group is killed."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.kill(proc.pid, signal.SIGUSR1)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=10)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)                # and whatever it left running
    proc.wait()


def run_graded(project, top, hidden, time_limit, test_time_limit=None, lock=None,
               bounds=None):
    """Run the graded pytest (the trusted test process); returns (records, log tail,
    timed out). The student's code runs in the workers that process starts. ``lock``: the
    grade's uid lock (removed by the launcher if the grader dies). With ``bounds``' CPU
    count, ``time_limit`` counts the grade's CPU seconds (the wall clock stops it only
    at ``limits.STUCK_FACTOR`` times as many seconds: a busy machine costs no points)."""
    selection = " or ".join(marker(p) for p in PROBLEMS)
    folders = [project / "tests"] + ([project / "tests" / "hidden"] if hidden else [])
    paths = [str(p.relative_to(project)) for p in graded_test_files(folders)]
    read_fd, write_fd = os.pipe()
    trusted = top / "trusted"
    pythonpath = [str(project), str(trusted / "pin")] + (
        [str(trusted / "reference")] if hidden else [])
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(trusted / "home"),
           "TMPDIR": str(trusted / "tmp"), "PYTHONPATH": os.pathsep.join(pythonpath),
           "MPLBACKEND": "Agg", "PYTHONDONTWRITEBYTECODE": "1", "PYTHONHASHSEED": "0",
           "LC_ALL": "C.UTF-8", CHANNEL_ENV: str(write_fd),
           CONFIG_ENV: str(trusted / "sandbox.json")}
    if test_time_limit is not None:
        env[LIMIT_ENV] = str(test_time_limit)
    log_path = trusted / "pytest.log"
    holder = {}
    with open(log_path, "w") as log, _forwarding_signals(holder):
        try:
            proc = subprocess.Popen(
                [sys.executable, "-c", LAUNCH, str(top), str(lock or "-"), str(write_fd),
                 "-q", "--assert=plain", "-p", "no:cacheprovider", "-p", PLUGIN_NAME,
                 "--continue-on-collection-errors", "-o", "addopts=", "-m", selection,
                 "--rootdir", str(project), *paths],
                cwd=project, env=env, stdin=subprocess.DEVNULL, stdout=log,
                stderr=subprocess.STDOUT, pass_fds=(write_fd,), start_new_session=True,
                preexec_fn=_tied_to(os.getpid(), bounds))
        finally:
            os.close(write_fd)
        holder["proc"] = proc
        try:
            cpu = bounds.cpu_file() if bounds is not None else None
            if cpu:
                lines, timed_out = read_channel(
                    read_fd, time.monotonic() + limits.STUCK_FACTOR * time_limit,
                    stop=lambda: (limits.read_cpu(cpu) or 0.0) > time_limit)
            else:
                lines, timed_out = read_channel(read_fd, time.monotonic() + time_limit)
        finally:
            _end(proc)
    tail = log_path.read_text(errors="replace").strip().splitlines()[-5:]
    return parse_records(lines), tail, timed_out
