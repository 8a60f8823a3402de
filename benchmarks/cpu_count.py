"""Shared by the benchmarks: the wall and CPU seconds of a command and all it starts.

``getrusage(RUSAGE_CHILDREN)`` counts only the processes somebody waited for. The grader
ends its test process and the student's worker with SIGKILL as soon as their results are
in, so their CPU time would be lost there. As root, where the ``cpuacct`` controller is
mounted (cgroup v1) or cgroup v2 is, each command runs in a control group of its own, made
under this process's own group: it counts every descendant (a grade's own groups are made
under the grader's, inside it). Elsewhere the count is getrusage's, and :data:`HOW` says so.
"""
import os
import resource
import secrets
import subprocess
import time


def _group_parent():
    """(folder under which to make a group, 'v1' or 'v2'), or None."""
    if os.geteuid() != 0:
        return None
    try:
        with open("/proc/self/cgroup") as f:
            own = dict(line.rstrip("\n").split(":", 2)[1:] for line in f if line.count(":") >= 2)
        with open("/proc/self/mounts") as f:
            mounts = [line.split() for line in f]
    except OSError:
        return None
    for _, point, fstype, options, *_ in mounts:
        if fstype == "cgroup" and "cpuacct" in options.split(","):
            for controllers, path in own.items():
                if "cpuacct" in controllers.split(","):
                    return os.path.join(point, path.lstrip("/")), "v1"
    for _, point, fstype, *_ in mounts:
        if fstype == "cgroup2" and "" in own:
            return os.path.join(point, own[""].lstrip("/")), "v2"
    return None


_PARENT = _group_parent()
HOW = ("CPU counted by a control group of its own per command" if _PARENT else
       "CPU from getrusage: processes the grader kills at their end are not counted")


def _read(folder, kind):
    if kind == "v1":
        with open(os.path.join(folder, "cpuacct.usage")) as f:
            return int(f.read()) / 1e9
    with open(os.path.join(folder, "cpu.stat")) as f:
        return next(int(line.split()[1]) for line in f if line.startswith("usage_usec")) / 1e6


def run(args, **kwargs):
    """``subprocess.run(args, **kwargs)``: (the CompletedProcess, wall s, CPU s)."""
    folder = None
    if _PARENT is not None:
        folder = os.path.join(_PARENT[0], f"am_bench_{os.getpid()}_{secrets.token_hex(4)}")
        try:
            os.mkdir(folder)
        except OSError:
            folder = None
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.monotonic()

    def enter():                                  # in the child, before the exec
        with open(os.path.join(folder, "cgroup.procs"), "w") as f:
            f.write(str(os.getpid()))
    try:
        proc = subprocess.run(args, preexec_fn=enter if folder else None, **kwargs)
        wall = time.monotonic() - start
        if folder is not None:
            cpu = _read(folder, _PARENT[1])
        else:
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    finally:
        if folder is not None:
            for _ in range(50):                   # its last processes may still be exiting
                try:
                    os.rmdir(folder)
                    break
                except OSError:
                    time.sleep(0.1)
    return proc, wall, cpu
