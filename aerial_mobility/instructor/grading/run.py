"""Runs in the grader (root or the instructor): the graded pytest, the trusted test process.

It runs in the grade's copy with the grading plugin (:mod:`.plugin`, as ``-p``), an
environment of its own and a results pipe (:data:`.results.CHANNEL_ENV`); the student's code
runs in the workers that process starts. SIGTERM, SIGINT and SIGHUP to the grader end it first.
"""
import contextlib
import os
import signal
import subprocess
import sys
import time

from ..points import POINTS
from ..sandbox.config import CONFIG_ENV
from .results import CHANNEL_ENV, LIMIT_ENV, parse_records, read_channel
from .staging import PLUGIN_NAME


def marker(problem):
    return problem.replace("-", "")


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
           "LC_ALL": "C.UTF-8", CHANNEL_ENV: str(write_fd),
           CONFIG_ENV: str(trusted / "sandbox.json")}
    if test_time_limit is not None:
        env[LIMIT_ENV] = str(test_time_limit)
    log_path = trusted / "pytest.log"
    holder = {}
    with open(log_path, "w") as log, _forwarding_signals(holder):
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                 "-p", PLUGIN_NAME, "--continue-on-collection-errors", "-o", "addopts=",
                 "-m", selection,
                 "--rootdir", str(project), *paths],
                cwd=project, env=env, stdin=subprocess.DEVNULL, stdout=log,
                stderr=subprocess.STDOUT, pass_fds=(write_fd,), start_new_session=True)
        finally:
            os.close(write_fd)
        holder["proc"] = proc
        try:
            lines, timed_out = read_channel(read_fd, time.monotonic() + time_limit)
        finally:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)        # and whatever it left running
            proc.wait()
    tail = log_path.read_text(errors="replace").strip().splitlines()[-5:]
    return parse_records(lines), tail, timed_out
