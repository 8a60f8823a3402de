"""Runs as root, in the grader (the groups) and in the trusted test process (the CPU clock and
the watchdog of its time limits): one grade's bounds as a whole — memory, processes, CPU time and
disk of the worker and of every process it starts, together.

Per-process rlimits bound one process: 64 processes of 4 GiB each are 256 GiB. A grade is
therefore put in control groups of its own where the machine has them:

- **cgroup v1** (separate ``memory``, ``pids``, ``cpuacct`` hierarchies): the grade's groups
  are made under the grader's own group in each hierarchy;
- **cgroup v2** (one unified hierarchy whose controllers include ``memory`` and ``pids``):
  one group under the grader's own, where that group delegates those controllers.

The groups cap the sum over the worker and all its children at :data:`MEMORY` bytes
(``memory.limit_in_bytes`` / ``memory.max``; the tmpfs pages written count too) and
:data:`PIDS` tasks, share the CPU as one (``cpu``, where there: a grade of 60 busy processes
weighs as much as one process beside it), and count their CPU time (``cpuacct.usage`` / ``cpu.stat``), which the
test process compares with each test's time limit (:class:`CpuClock`, :func:`watchdog`): a
busy neighbour slows a grade down without costing it a point, and the wall clock stops only
what is stuck (:data:`STUCK_FACTOR` times the limit without using it up).

Where neither is usable (a container without a writable cgroup tree) the grade falls back
to per-process limits whose product fits: :data:`FALLBACK_PIDS` processes (the grade's uid
is its own, so ``RLIMIT_NPROC`` counts exactly its processes) of
``(MEMORY - DISK) / FALLBACK_PIDS`` bytes of address space each; the CPU time is then the
worker's own and its reaped children's (``/proc/PID/stat``). :meth:`Bounds.describe` names
what holds, for the grade's notes.

Disk: the jail's ``/tmp`` is a private tmpfs (:func:`tmpfs_options`, mounted by
``jail.mount_tmpfs`` in the worker's mount namespace), the only place in the jail the
student's code can write; with the workers' log (:data:`LOG` bytes, ``RLIMIT_FSIZE``) it
makes :data:`DISK` bytes in all.

Standard library only: the worker (as root, before it drops to the grade's uid) reads the
files named by :meth:`Bounds.config` to enter the groups; it never imports this module.

>>> bounds = Bounds()                       # doctest: +SKIP
>>> bounds.enter(pid); bounds.cpu_seconds(); bounds.close()
"""
import contextlib
import os
import re
import secrets
import signal
import threading
import time

MEMORY = 4 << 30          # bytes held by one grade's processes in all (tmpfs pages included)
PIDS = 64                 # processes and threads of one grade in all
DISK = 256 << 20          # bytes one grade can write in all: its /tmp and its workers' log
LOG = 64 << 20            # of which the workers' log (stdout, stderr: RLIMIT_FSIZE caps it)
DISK_INODES = 8192        # files and folders in that /tmp
FALLBACK_PIDS = 4         # without cgroups: processes of the grade's uid ...
#: ... and the address space of each, so that processes x address space + /tmp fit MEMORY.
FALLBACK_MEMORY = (MEMORY - DISK) // FALLBACK_PIDS
PREFIX = "am_grade_"      # the groups' names: am_grade_<grader pid>_<random>
GiB, MiB = 1 << 30, 1 << 20
STUCK_FACTOR = 3          # a time limit's wall clock: this many times its CPU seconds
TICK = 0.5                # seconds between two looks of the watchdog


def _size(n):
    return f"{n / GiB:g} GiB" if n >= GiB else f"{n / MiB:g} MiB"


def _read(path):
    with open(path) as f:
        return f.read()


def _write(path, text):
    with open(path, "w") as f:
        f.write(text)


def _mounts():
    """``[(mount point, fstype, options)]`` of the cgroup file systems."""
    found = []
    try:
        lines = _read("/proc/self/mounts").splitlines()
    except OSError:
        return found
    for line in lines:
        parts = line.split()
        if len(parts) >= 4 and parts[2] in ("cgroup", "cgroup2"):
            found.append((parts[1].replace("\\040", " "), parts[2], set(parts[3].split(","))))
    return found


def _own_groups():
    """``{controller: path}`` of this process's groups ('' for the v2 hierarchy)."""
    groups = {}
    try:
        lines = _read("/proc/self/cgroup").splitlines()
    except OSError:
        return groups
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) == 3:
            for controller in parts[1].split(",") if parts[1] else [""]:
                groups[controller] = parts[2]
    return groups


def tmpfs_options(uid, gid, disk=DISK, inodes=DISK_INODES):
    """The mount options of the jail's ``/tmp``: ``disk`` bytes, private to ``uid``."""
    return f"size={int(disk)},nr_inodes={int(inodes)},mode=0700,uid={int(uid)},gid={int(gid)}"


class Bounds:
    """The bounds of one grade. ``Bounds(memory, pids, disk)`` makes the groups (or settles
    on the fallback); :meth:`enter` puts a process in them (its children follow);
    :meth:`close` kills what is left in them and removes them.

    ``kind`` is ``"cgroup v1"``, ``"cgroup v2"`` or ``"rlimits"``; ``why`` says why the
    groups could not be used (for the notes)."""

    def __init__(self, memory=MEMORY, pids=PIDS, disk=DISK, mounts=None, own=None):
        self.memory, self.pids, self.disk = int(memory), int(pids), int(disk)
        self.kind, self.dirs, self.why = "rlimits", {}, ""
        self.name = f"{PREFIX}{os.getpid()}_{secrets.token_hex(4)}"
        mounts = _mounts() if mounts is None else mounts
        own = _own_groups() if own is None else own
        problems = []
        for make in (self._make_v1, self._make_v2):
            try:
                if make(mounts, own):
                    break
            except OSError as exc:
                problems.append(f"{exc.strerror or exc} ({exc.filename or make.__name__})")
                self._remove()
                self.dirs = {}
        else:
            self.why = "; ".join(problems) or "no cgroup hierarchy with memory and pids"

    # ------------------------------------------------------------ making the groups
    def _make_v1(self, mounts, own):
        points = {}
        for point, fstype, options in mounts:
            if fstype == "cgroup":
                for controller in ("memory", "pids", "cpuacct", "cpu"):
                    if controller in options and controller not in points:
                        points[controller] = point
        if "memory" not in points or "pids" not in points:
            return False
        for controller, point in points.items():
            parent = os.path.join(point, own.get(controller, "/").lstrip("/"))
            _sweep(parent)
            path = os.path.join(parent, self.name)
            if path in self.dirs.values():          # co-mounted (cpu,cpuacct): one group
                self.dirs[controller] = path
                continue
            try:
                os.mkdir(path, 0o700)
            except OSError:
                if controller in ("memory", "pids"):
                    raise
                continue                            # no fair share or CPU count: fine
            self.dirs[controller] = path
        _write(os.path.join(self.dirs["memory"], "memory.limit_in_bytes"), str(self.memory))
        swap = os.path.join(self.dirs["memory"], "memory.memsw.limit_in_bytes")
        if os.path.exists(swap):                   # memory + swap: no escape into swap
            _write(swap, str(self.memory))
        _write(os.path.join(self.dirs["pids"], "pids.max"), str(self.pids))
        self.kind = "cgroup v1"
        return True

    def _make_v2(self, mounts, own):
        point = next((p for p, fstype, _ in mounts if fstype == "cgroup2"), None)
        if point is None:
            return False
        parent = os.path.join(point, own.get("", "/").lstrip("/"))
        wanted = {"memory", "pids"}
        available = set(_read(os.path.join(parent, "cgroup.controllers")).split())
        if not wanted <= available:
            return False                            # e.g. a hybrid system's empty v2 tree
        control = os.path.join(parent, "cgroup.subtree_control")
        missing = wanted - set(_read(control).split())
        if missing:                                 # EBUSY where the parent has processes
            _write(control, " ".join(f"+{c}" for c in sorted(missing)))
        if "cpu" in available and "cpu" not in _read(control).split():
            try:                                    # a fair share of the CPU: optional
                _write(control, "+cpu")
            except OSError:
                pass
        _sweep(parent)
        grade = os.path.join(parent, self.name)      # the grade: student/ and test/ in it
        os.mkdir(grade, 0o700)
        self.dirs = {"cpuacct": grade}
        wanted |= {"cpu"} & set(_read(control).split())
        _write(os.path.join(grade, "cgroup.subtree_control"),
               " ".join(f"+{c}" for c in sorted(wanted)))
        path = os.path.join(grade, "student")
        os.mkdir(path, 0o700)
        self.dirs.update(memory=path, pids=path)
        os.mkdir(os.path.join(grade, "test"), 0o700)
        self.dirs["test"] = os.path.join(grade, "test")
        _write(os.path.join(path, "memory.max"), str(self.memory))
        if os.path.exists(os.path.join(path, "memory.swap.max")):
            _write(os.path.join(path, "memory.swap.max"), "0")
        _write(os.path.join(path, "pids.max"), str(self.pids))
        self.kind = "cgroup v2"
        return True

    # ------------------------------------------------------------ using them
    @property
    def grouped(self):
        """Do control groups bound the grade as a whole?"""
        return self.kind != "rlimits"

    def procs_files(self):
        """The files the student's process (the worker) writes its pid to, to enter the
        groups: bounded memory and processes, its CPU counted with the grade's."""
        keys = ("memory", "pids") + (("cpuacct", "cpu") if self.kind == "cgroup v1" else ())
        return sorted({os.path.join(self.dirs[k], "cgroup.procs") for k in keys
                       if k in self.dirs})

    def grade_procs_files(self):
        """The files the grade's trusted test process writes its pid to: its CPU counted
        (and shared fairly) with the student's, its memory not bounded with theirs."""
        keys = ("test",) if self.kind == "cgroup v2" else ("cpuacct", "cpu")
        return sorted({os.path.join(self.dirs[k], "cgroup.procs") for k in keys
                       if k in self.dirs})

    def cpu_file(self):
        """The file that counts the groups' CPU time (or None)."""
        if self.kind == "cgroup v1" and "cpuacct" in self.dirs:
            return os.path.join(self.dirs["cpuacct"], "cpuacct.usage")
        if self.kind == "cgroup v2":
            return os.path.join(self.dirs["cpuacct"], "cpu.stat")
        return None

    def enter(self, pid, student=True):
        """Put process ``pid`` (and so every process it starts from now on) in the student's
        groups, or (``student=False``) in the grade's that only count and share the CPU."""
        for path in self.procs_files() if student else self.grade_procs_files():
            _write(path, str(int(pid)))
        return self

    def rlimits(self):
        """Per-process limits (``resource`` names) to go with the groups, or the fallback."""
        if self.grouped:
            return {"RLIMIT_AS": self.memory, "RLIMIT_NPROC": self.pids, "RLIMIT_FSIZE": LOG}
        return {"RLIMIT_AS": FALLBACK_MEMORY, "RLIMIT_NPROC": FALLBACK_PIDS,
                "RLIMIT_FSIZE": LOG}

    def tmpfs_size(self):
        """The bytes of the jail's /tmp: what the log leaves of the disk bound."""
        return max(self.disk - LOG, 1 << 20)

    def config(self, uid=None, gid=None):
        """What the test process and the worker need to know (plain JSON data): the groups'
        files, and the options of the tmpfs of the student ``uid`` (``jail.mount_tmpfs``)."""
        found = {"kind": self.kind, "procs": self.procs_files(), "cpu": self.cpu_file(),
                 "test_procs": self.grade_procs_files()}
        if uid is not None:
            found["tmpfs"] = tmpfs_options(uid, uid if gid is None else gid, self.tmpfs_size())
        return found

    def cpu_seconds(self):
        """CPU seconds used by the groups' processes so far (None without a CPU count)."""
        return read_cpu(self.cpu_file())

    def memory_peak(self):
        """The most bytes the groups held at once (None where not counted)."""
        path = self.dirs.get("memory")
        if path is None:
            return None
        for name in ("memory.max_usage_in_bytes", "memory.peak"):
            try:
                return int(_read(os.path.join(path, name)).split()[0])
            except (OSError, ValueError, IndexError):
                continue
        return None

    def processes(self):
        """The pids in the groups now (the student's and the grade's)."""
        found = set()
        for path in {os.path.join(d, "cgroup.procs") for d in self.dirs.values()}:
            try:
                found.update(int(p) for p in _read(path).split())
            except (OSError, ValueError):
                pass
        return sorted(found)

    def kill(self):
        """SIGKILL every process in the groups (each checked to be in them through a pidfd,
        so that a pid reused meanwhile is never signalled)."""
        kill_file = os.path.join(self.dirs.get("cpuacct", ""), "cgroup.kill")
        if self.kind == "cgroup v2" and os.path.exists(kill_file):
            try:
                _write(kill_file, "1")
                return
            except OSError:
                pass
        marker = "/" + self.name + "/"
        for pid in self.processes():
            try:
                fd = os.pidfd_open(pid)
            except OSError:
                continue
            try:
                if any(marker in line + "/" for line in
                       _read(f"/proc/{pid}/cgroup").splitlines()):
                    signal.pidfd_send_signal(fd, signal.SIGKILL)
            except OSError:
                pass
            finally:
                os.close(fd)

    def close(self, limit=10.0):
        """Kill what is left in the groups and remove them; True when none is left."""
        deadline = time.monotonic() + limit
        while self.dirs:
            self.kill()
            self._remove()
            if not self.dirs or time.monotonic() > deadline:
                break
            time.sleep(0.02)
        return not self.dirs

    def _remove(self):
        for controller, path in reversed(list(self.dirs.items())):     # inner groups first
            try:
                os.rmdir(path)
            except FileNotFoundError:
                pass
            except OSError:
                continue
            del self.dirs[controller]

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def describe(self):
        """One line for the grade's notes: what bounds the grade as a whole."""
        disk = (f"/tmp a private tmpfs of {_size(self.tmpfs_size())} (with the log, "
                f"{_size(self.disk)} written in all)")
        if self.grouped:
            return (f"the student's processes were bounded together ({self.kind}): "
                    f"{_size(self.memory)} of memory, {self.pids} processes, CPU time "
                    f"counted for the time limits; {disk}")
        return (f"no control groups ({self.why}): the student's code ran with at most "
                f"{FALLBACK_PIDS} processes of {_size(FALLBACK_MEMORY)} address space each; "
                f"{disk}; time limits count the worker's own CPU time")


def _sweep(parent):
    """Remove the empty groups of grades whose grader is gone (killed before its close)."""
    pattern = re.compile(re.escape(PREFIX) + r"(\d+)_[0-9a-f]+$")
    try:
        entries = os.listdir(parent)
    except OSError:
        return
    for entry in entries:
        match = pattern.match(entry)
        if match and not os.path.exists(f"/proc/{match.group(1)}"):
            for path in ("student", "test", ""):       # v2: the inner groups first
                try:
                    os.rmdir(os.path.join(parent, entry, path))
                except OSError:
                    pass


def read_cpu(path):
    """CPU seconds from ``cpuacct.usage`` (ns) or ``cpu.stat`` (``usage_usec``); None if
    ``path`` is None or unreadable."""
    if not path:
        return None
    try:
        text = _read(path)
    except OSError:
        return None
    if path.endswith("cpu.stat"):
        for line in text.splitlines():
            key, _, value = line.partition(" ")
            if key == "usage_usec":
                return int(value) / 1e6
        return None
    try:
        return int(text.strip()) / 1e9
    except ValueError:
        return None


def process_cpu(pid):
    """CPU seconds of process ``pid`` and of its children it has reaped (/proc/PID/stat);
    None when it is gone."""
    try:
        text = _read(f"/proc/{int(pid)}/stat")
    except OSError:
        return None
    fields = text.rpartition(")")[2].split()
    ticks = sum(int(x) for x in fields[11:15])       # utime stime cutime cstime
    return ticks / os.sysconf("SC_CLK_TCK")


class CpuClock:
    """CPU time spent on a grade, read in the test process: its own, plus the student's
    processes' (the groups' count, or without groups the current worker's own)."""

    def __init__(self, config, worker_pid=lambda: None):
        self.path = (config or {}).get("cpu")
        self.own = not (config or {}).get("test_procs")  # else this process is in the count
        self.worker_pid = worker_pid
        self.last = {}                           # pid -> its last CPU seen (fallback)
        self.spent = 0.0                         # CPU of workers gone (fallback)

    def seconds(self):
        own = time.process_time()
        grouped = read_cpu(self.path)
        if grouped is not None:
            return grouped + (own if self.own else 0.0)
        pid = self.worker_pid()
        if pid is not None:
            value = process_cpu(pid)
            if value is not None:
                for old in [p for p in self.last if p != pid]:
                    self.spent += self.last.pop(old)
                self.last[pid] = value
        return own + self.spent + sum(self.last.values())


@contextlib.contextmanager
def watchdog(clock, seconds, on_limit, wall=None, restore=True):
    """Call ``on_limit(what)`` (it raises) from SIGALRM once ``clock.seconds()`` has grown by
    more than ``seconds`` (what = "cpu") or, stuck, the wall clock by more than ``wall``
    (default :data:`STUCK_FACTOR` x ``seconds``; what = "wall"). The main thread only.
    Afterwards the SIGALRM handler is restored, and its timer too if ``restore`` (a watchdog
    inside another goes on with the outer one's ticks)."""
    if threading.current_thread() is not threading.main_thread():
        yield                                     # signals reach the main thread only
        return
    wall = STUCK_FACTOR * seconds if wall is None else wall
    start, began = clock.seconds(), time.monotonic()

    def look(signum, frame):
        if clock.seconds() - start > seconds:
            on_limit("cpu")
        elif time.monotonic() - began > wall:
            on_limit("wall")

    previous = signal.signal(signal.SIGALRM, look)
    outer = signal.setitimer(signal.ITIMER_REAL, TICK, TICK)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        if restore and outer[0] > 0:
            left = outer[0] - (time.monotonic() - began)
            signal.setitimer(signal.ITIMER_REAL, max(left, 0.01), outer[1])
