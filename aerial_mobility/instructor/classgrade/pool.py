"""Runs in the grader (root or the instructor): N worker processes grading in turn.

The class process keeps a :class:`Pool` of workers (``python -m
aerial_mobility.instructor.classgrade.pool --worker PARENT [CLIENT]``), each in a session
of its own, each taking one job (a JSON line) at a time on stdin, grading it with
``job.grade_one``, storing the signed record itself and answering one line. A worker dies
with the class (the parent-death signal: SIGTERM, with which it stops its grade's
processes first); a job whose worker died is recorded as a grader error by the class and
the worker replaced. Whatever a grade raises, the worker stores a record saying so and
takes the next job: a submission never kills its worker.
"""
import contextlib
import ctypes
import json
import os
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

from . import cache, job
from .submissions import Submission

ROOT = job.grading.ROOT

#: Limits of every process a grade starts (inherited from the worker): files, hard (10 GB of
#: output stops at 256 MiB with "File too large", not on a full disk), and memory, soft only
#: (the sandbox raises its worker's own limit; the trusted processes keep this one).
RESOURCE_LIMITS = {"RLIMIT_FSIZE": (256 << 20, "hard"), "RLIMIT_AS": (3 << 30, "soft")}


def _die_with_parent():
    """Linux: SIGTERM when the class process dies (even by SIGKILL), so that the grade in
    progress stops its graded processes (the grade's signal forwarding) and the worker ends."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)          # PR_SET_PDEATHSIG


def limit_resources():
    import resource
    for name, (value, kind_of) in RESOURCE_LIMITS.items():
        kind = getattr(resource, name, None)
        if kind is None:
            continue
        soft, hard = resource.getrlimit(kind)
        value = value if hard == resource.RLIM_INFINITY else min(value, hard)
        resource.setrlimit(kind, (value, value if kind_of == "hard" else hard))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)            # EFBIG, not a killed grade


def run_job(request, served=False):
    """Grade one job and store its signed record; never raises for a submission's sake.
    ``served``: ``sys.executable`` is the fork server's client."""
    sub = Submission(request["id"], Path(request["path"]) if request["path"] else None,
                     request["names"], request["emails"], request["sids"])
    inspection = job.Inspection(**request["inspection"])
    secret = cache.load_secret(request["secret"], create=False)
    start = time.monotonic()
    try:
        record = job.grade_one(sub, inspection, dict(request["options"], served=served))
    except Exception as exc:                                 # a grader bug: one line, go on
        record = job.record_of(sub, inspection, job.GRADER_ERROR,
                               f"the grader failed: {type(exc).__name__}: {exc}",
                               seconds=time.monotonic() - start,
                               hidden=request["options"]["hidden"] is not None)
        import traceback
        traceback.print_exc()                                # to the worker's log
    cache.store_record(Path(request["out"]), record, secret)


def worker_main(parent, python=None):
    """A worker: one job at a time on stdin, one reply line on stdout.

    ``python``: the fork server's client, used for every Python the grade starts."""
    _die_with_parent()
    if os.getppid() != parent:
        return 0                                             # the class already ended
    if python:
        sys.executable = python
    limit_resources()

    names = ("SIGTERM", "SIGINT", "SIGHUP")

    def stop(signum, frame):            # once: the parent-death signal comes again for each
        for name in names:              # thread of the dying class process, and a repeat
            signal.signal(getattr(signal, name), signal.SIG_IGN)   # must not cut the
        raise KeyboardInterrupt(signal.Signals(signum).name)       # grade's cleanup short
    for name in names:
        signal.signal(getattr(signal, name), stop)
    replies = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)                                            # stray prints go to the log
    try:
        for line in sys.stdin:
            request = json.loads(line)
            run_job(request, served=bool(python))
            replies.write(json.dumps({"id": request["id"]}) + "\n")
    except KeyboardInterrupt:
        return 130
    return 0


class Pool:
    """N worker processes, each in a session of its own: killing the class's process group
    leaves them their SIGTERM (the parent-death signal), with which each stops its grade's
    processes first."""

    def __init__(self, count, logs, python=None):
        self.logs = logs
        self.python = python
        self.selector = selectors.DefaultSelector()
        self.workers = [self._start(n) for n in range(count)]

    def _start(self, number):
        log = open(self.logs / f"worker{number}.log", "a")
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(ROOT)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])))
        proc = subprocess.Popen(
            [sys.executable, "-m", __name__, "--worker", str(os.getpid())]
            + ([self.python] if self.python else []),
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log,
            text=True, bufsize=1, cwd=ROOT, env=env, start_new_session=True)
        log.close()
        worker = {"number": number, "proc": proc, "job": None}
        self.selector.register(proc.stdout, selectors.EVENT_READ, worker)
        return worker

    def idle(self):
        return [w for w in self.workers if w["job"] is None]

    def busy(self):
        return [w for w in self.workers if w["job"] is not None]

    def send(self, worker, request):
        worker["job"] = request
        worker["proc"].stdin.write(json.dumps(request) + "\n")
        worker["proc"].stdin.flush()

    def wait(self):
        """``(job, finished)`` pairs: finished False if the worker died during the job."""
        done = []
        for key, _ in self.selector.select(timeout=5.0):
            worker = key.data
            line = worker["proc"].stdout.readline()
            request, worker["job"] = worker["job"], None
            if line:
                done.append((request, True))
                continue
            self.selector.unregister(worker["proc"].stdout)  # it died: replace it
            worker["proc"].wait()
            self.workers[self.workers.index(worker)] = self._start(worker["number"])
            if request is not None:
                done.append((request, False))
        return done

    def close(self, terminate=False):
        for worker in self.workers:
            with contextlib.suppress(OSError):
                if terminate:
                    worker["proc"].send_signal(signal.SIGTERM)
                worker["proc"].stdin.close()
        deadline = time.monotonic() + 30
        for worker in self.workers:
            try:
                worker["proc"].wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                worker["proc"].kill()
                worker["proc"].wait()
            worker["proc"].stdout.close()
        self.selector.close()


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:
        sys.exit(worker_main(int(sys.argv[2]), *sys.argv[3:4]))
    sys.exit("usage: python -m aerial_mobility.instructor.classgrade.pool --worker PARENT "
             "[PYTHON] (started by the class grade)")
