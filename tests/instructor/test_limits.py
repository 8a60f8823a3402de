"""The bounds of one grade as a whole (instructor/sandbox/limits.py): memory, processes, CPU
time and disk of a process and all its children together. The cgroup tests need root and a
writable cgroup tree, and skip with the reason otherwise; the fallback's arithmetic does not."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from aerial_mobility.instructor.sandbox import limits

MiB = 1 << 20


def _groups_or_skip(**kw):
    if os.geteuid() != 0:
        pytest.skip("needs root (control groups and mounts)")
    bounds = limits.Bounds(**kw)
    if not bounds.grouped:
        pytest.skip(f"no usable control groups here: {bounds.why}")
    return bounds


class Child:
    """A Python child that waits for one byte on stdin (so that it is in the groups before
    it does anything), runs ``code``, and prints one JSON line; killed by process group."""

    def __init__(self, code, bounds=None):
        script = "import sys\nsys.stdin.buffer.read(1)\n" + textwrap.dedent(code)
        self.proc = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, start_new_session=True)
        if bounds is not None:
            bounds.enter(self.proc.pid)

    def run(self, timeout=120):
        try:
            out, _ = self.proc.communicate(b"g", timeout=timeout)
        finally:
            self.stop()
        return json.loads(out.decode().strip().splitlines()[-1])

    def stop(self):
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()


# Three children of 100 MiB each, one after the other: each reports on its own pipe once
# it holds its memory (or dies, or gets MemoryError). Then the parent asks each one in turn
# to read its memory back and answer: a child the bound killed never answers (its pipe
# ends when it has exited), however late its exit comes. (Looking at the children at once,
# with waitpid(WNOHANG), counted a victim still on its way out as alive: the kernel frees
# a killed process's memory, and so lets the third child go on, before that process ends;
# on a busy machine that gap was long enough, 2 runs of 9 with three suites at once.)
HOLDERS = """
import json, os
status = []
kids = []
for i in range(3):
    r, w = os.pipe()                       # child -> parent: h, m, then its answer
    ask_r, ask_w = os.pipe()               # parent -> child: the question
    pid = os.fork()
    if pid == 0:
        os.close(r)
        os.close(ask_w)
        try:
            block = b"\\1" * (100 << 20)          # written, so resident
            os.write(w, b"h")
        except MemoryError:
            os.write(w, b"m")
            os._exit(3)
        os.read(ask_r, 1)                  # the question (or the parent gone: EOF)
        os.write(w, b"a" if sum(block[::4096]) == len(block) // 4096 else b"?")
        os._exit(0)
    os.close(w)
    os.close(ask_r)
    said = os.read(r, 1)
    kids.append((pid, r, ask_w))
    status.append(said.decode() or "died")
alive, killed = 0, 0
for pid, r, ask_w in kids:
    try:
        os.write(ask_w, b"?")
    except BrokenPipeError:                # it has exited already
        pass
    if os.read(r, 1) == b"a":              # blocks until it answers or has exited
        alive += 1
    _, code = os.waitpid(pid, 0)
    if os.WIFSIGNALED(code) and os.WTERMSIG(code) == 9:
        killed += 1
print(json.dumps({"status": status, "alive": alive, "killed": killed}), flush=True)
"""


def test_memory_is_bounded_for_all_children_together():
    bounds = _groups_or_skip(memory=256 * MiB, pids=16)
    try:
        child = Child(HOLDERS, bounds)
        result = child.run()
        peak = bounds.memory_peak()
    finally:
        assert bounds.close()
    # each child alone is far below the bound; the three together are not
    assert result["alive"] <= 2, result
    assert result["killed"] + result["status"].count("m") >= 1, result
    assert peak is not None and 200 * MiB <= peak <= 256 * MiB, peak


FORKS = """
import json, os
r, w = os.pipe()
made, error = 0, None
for _ in range(100):
    try:
        pid = os.fork()
    except OSError as exc:
        error = exc.errno
        break
    if pid == 0:
        os.close(w)
        os.read(r, 1)                  # until the parent closes the pipe
        os._exit(0)
    made += 1
os.close(w)
for _ in range(made):
    os.wait()
print(json.dumps({"made": made, "errno": error}), flush=True)
"""


def test_a_fork_of_many_stops_at_the_pids_bound():
    import errno
    bounds = _groups_or_skip(pids=8)
    try:
        result = Child(FORKS, bounds).run()
    finally:
        assert bounds.close()
    assert result == {"made": 7, "errno": errno.EAGAIN}         # 8 with the parent


def test_cpu_time_of_the_children_is_counted():
    bounds = _groups_or_skip()
    code = """
    import json, os, time
    pid = os.fork()
    if pid == 0:
        while time.process_time() < 0.3:
            pass
        os._exit(0)
    os.waitpid(pid, 0)
    print(json.dumps({"child": os.times().children_user + os.times().children_system}))
    """
    try:
        before = bounds.cpu_seconds()
        result = Child(code, bounds).run()
        after = bounds.cpu_seconds()
    finally:
        assert bounds.close()
    assert before is not None and before < 0.05
    assert after - before >= result["child"] * 0.99 and result["child"] >= 0.29


def test_close_kills_what_is_left_and_removes_the_groups():
    bounds = _groups_or_skip()
    dirs = sorted(set(bounds.dirs.values()))
    assert dirs and all(os.path.isdir(d) for d in dirs)
    child = Child("import os, time\nif os.fork() == 0:\n    os.setsid()\ntime.sleep(600)\n",
                  bounds)
    child.proc.stdin.write(b"g")
    child.proc.stdin.flush()
    try:
        for _ in range(3000):                      # the grandchild is in the groups too
            if len(bounds.processes()) == 2:
                break
            time.sleep(0.02)
        assert len(bounds.processes()) == 2
        assert bounds.close()
    finally:
        child.stop()
    assert not any(os.path.exists(d) for d in dirs)
    assert bounds.processes() == []


TMPFS = """
import ctypes, errno, json, os
libc = ctypes.CDLL(None, use_errno=True)
assert libc.unshare(0x00020000) == 0                   # CLONE_NEWNS
assert libc.mount(None, b"/", None, 16384 | (1 << 18), None) == 0   # MS_REC | MS_PRIVATE
from aerial_mobility.instructor.sandbox import jail, limits
jail.mount_tmpfs(TARGET, limits.tmpfs_options(12345, 12345, disk=4 << 20))
info = os.stat(TARGET)
written, error = 0, None
try:
    with open(os.path.join(TARGET, "big"), "wb") as f:
        for _ in range(8):
            f.write(b"x" * (1 << 20))
            f.flush()
            written += 1 << 20
except OSError as exc:
    error = exc.errno
print(json.dumps({"written": written, "errno": error, "enospc": errno.ENOSPC,
                  "uid": info.st_uid, "mode": info.st_mode & 0o777}), flush=True)
"""


def test_the_jail_tmp_is_a_size_limited_private_tmpfs(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("needs root (a mount namespace and a mount)")
    target = tmp_path / "tmp"
    target.mkdir()
    result = Child(f"TARGET = {str(target)!r}\n" + TMPFS).run()
    assert result["errno"] == result["enospc"]
    assert result["written"] <= 4 << 20
    assert (result["uid"], result["mode"]) == (12345, 0o700)
    assert os.listdir(target) == []            # private: gone with the child's namespace


def test_the_fallback_fits_the_bounds_and_says_so():
    bounds = limits.Bounds(mounts=[], own={})
    assert bounds.kind == "rlimits" and not bounds.grouped and bounds.procs_files() == []
    rl = bounds.rlimits()
    assert rl["RLIMIT_NPROC"] * rl["RLIMIT_AS"] + limits.DISK <= limits.MEMORY
    assert rl["RLIMIT_FSIZE"] + bounds.tmpfs_size() == limits.DISK       # log + /tmp
    assert f"size={bounds.tmpfs_size()}," in bounds.config(1234)["tmpfs"]
    assert rl["RLIMIT_NPROC"] >= 2 and rl["RLIMIT_AS"] >= 768 * MiB   # numpy + scipy fit
    note = bounds.describe()
    assert note.startswith("no control groups") and "4 processes of 960 MiB" in note
    assert bounds.cpu_seconds() is None and bounds.close()


def test_the_fallback_clock_counts_the_worker_and_the_test_process():
    child = subprocess.Popen([sys.executable, "-c", "import time\nwhile time.process_time()"
                              " < 0.3: pass\ninput()"], stdin=subprocess.PIPE,
                             start_new_session=True)
    try:
        clock = limits.CpuClock({"cpu": None}, lambda: child.pid)
        start = clock.seconds()
        seen = start
        for _ in range(2000):
            seen = clock.seconds()
            if seen - start >= 0.25:
                break
            time.sleep(0.01)
        assert seen - start >= 0.25
    finally:
        os.killpg(child.pid, signal.SIGKILL)
        child.wait()
    assert clock.seconds() >= seen                     # a worker gone still counts


def test_read_cpu_reads_both_formats(tmp_path):
    (tmp_path / "cpuacct.usage").write_text("2500000000\n")
    (tmp_path / "cpu.stat").write_text("usage_usec 1500000\nuser_usec 1000000\n")
    assert limits.read_cpu(str(tmp_path / "cpuacct.usage")) == 2.5
    assert limits.read_cpu(str(tmp_path / "cpu.stat")) == 1.5
    assert limits.read_cpu(None) is None and limits.read_cpu(str(tmp_path / "no")) is None


class Stop(Exception):
    pass


def _stop(what):
    raise Stop(what)


class FrozenClock:
    """A clock that never moves: what a process blocked (or asleep) shows."""
    def seconds(self):
        return 0.0


def test_the_watchdog_stops_at_cpu_seconds_not_at_the_wall_clock():
    clock = limits.CpuClock({"cpu": None})         # this process's own CPU
    start = time.process_time()
    with pytest.raises(Stop, match="cpu"):
        with limits.watchdog(clock, 0.3, _stop, wall=3600):
            while True:
                pass
    assert time.process_time() - start >= 0.3
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)


def test_the_watchdog_lets_a_slow_neighbour_be_and_stops_only_what_is_stuck():
    before = signal.getsignal(signal.SIGALRM)
    with limits.watchdog(FrozenClock(), 0.1, _stop, wall=3600):
        time.sleep(1.0)                           # 1 s of wall, no CPU: goes on
    with pytest.raises(Stop, match="wall"):
        with limits.watchdog(FrozenClock(), 0.1, _stop, wall=0.5):
            time.sleep(60)                         # stuck: stopped by the wall clock
    assert signal.getsignal(signal.SIGALRM) is before


def test_a_watchdog_inside_another_hands_the_ticks_back():
    clock = limits.CpuClock({"cpu": None})
    with pytest.raises(Stop, match="outer cpu"):
        with limits.watchdog(clock, 0.3, lambda what: _stop("outer " + what), wall=3600):
            with limits.watchdog(clock, 100, _stop, wall=3600):
                pass
            while True:
                pass
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)


def test_the_v2_layout_on_a_delegated_tree(tmp_path):
    """cgroup v2 (not on this machine: a tree of plain files stands for it): the grade's
    group counts the CPU, its student/ child bounds memory and processes, test/ holds the
    test process; each process enters through cgroup.procs."""
    (tmp_path / "cgroup.controllers").write_text("cpuset cpu io memory pids\n")
    (tmp_path / "cgroup.subtree_control").write_text("cpu memory pids\n")
    bounds = limits.Bounds(memory=3 << 30, pids=40, mounts=[(str(tmp_path), "cgroup2", set())],
                           own={"": "/"})
    assert bounds.kind == "cgroup v2" and bounds.grouped, bounds.why
    grade = tmp_path / bounds.name
    assert (grade / "cgroup.subtree_control").read_text() == "+cpu +memory +pids"
    assert (grade / "student" / "memory.max").read_text() == str(3 << 30)
    assert (grade / "student" / "pids.max").read_text() == "40"
    assert bounds.procs_files() == [str(grade / "student" / "cgroup.procs")]
    assert bounds.grade_procs_files() == [str(grade / "test" / "cgroup.procs")]
    assert bounds.cpu_file() == str(grade / "cpu.stat")
    bounds.enter(4321).enter(1234, student=False)
    assert (grade / "student" / "cgroup.procs").read_text() == "4321"
    assert (grade / "test" / "cgroup.procs").read_text() == "1234"
    (grade / "cpu.stat").write_text("usage_usec 2000000\n")
    assert limits.CpuClock(bounds.config()).seconds() == 2.0    # the test process is in it


def test_v2_is_not_taken_where_it_has_no_memory_controller(tmp_path):
    (tmp_path / "cgroup.controllers").write_text("")         # a hybrid system's cgroup2
    (tmp_path / "cgroup.subtree_control").write_text("")
    bounds = limits.Bounds(mounts=[(str(tmp_path), "cgroup2", set())], own={"": "/"})
    assert bounds.kind == "rlimits"
    assert sorted(os.listdir(tmp_path)) == ["cgroup.controllers", "cgroup.subtree_control"]
