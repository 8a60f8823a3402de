"""Runs as root, in the grader: the grade's own uid (allocate, kill its processes, remove its
files, release it).

A uid in :data:`UID_RANGE` with no account and no process is locked for one grade by a file
made with O_EXCL in a private directory of root (:data:`UID_LOCKS`), so concurrent grades
never share one. At the end every process of that uid is killed, and its files in the shared
temporary places are removed.
"""
import os
import signal
import time

UID_RANGE = (1_200_000, 1_900_000)
UID_LOCKS = "/tmp/.am_grade_uids"


def processes_of(uid):
    """The living pids whose real, effective or saved uid is ``uid`` (from /proc). A zombie
    (state Z: dead, waiting for a parent to reap it, which may be a subreaper that never
    does) is no survivor."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/status") as f:
                for line in f:
                    if line.startswith("State:") and line.split()[1:2] == ["Z"]:
                        break
                    if line.startswith("Uid:"):
                        if str(uid) in line.split()[1:4]:
                            found.append(int(entry))
                        break
        except OSError:
            pass
    return found


def reap_adopted(uid):
    """Reap this process's zombie children of ``uid`` (processes of the grade it adopted as
    a subreaper); returns their pids."""
    reaped = []
    try:
        children = {int(c) for task in os.listdir("/proc/self/task")
                    for c in open(f"/proc/self/task/{task}/children").read().split()}
    except OSError:
        return reaped
    for pid in sorted(children):
        try:
            with open(f"/proc/{pid}/status") as f:
                status = f.read()
        except OSError:
            continue
        fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
        if fields.get("State", "").split()[:1] == ["Z"] and \
                str(uid) in fields.get("Uid", "").split()[:3]:
            try:
                os.waitpid(pid, os.WNOHANG)
                reaped.append(pid)
            except ChildProcessError:
                pass
    return reaped


def _lock_dir():
    try:
        os.mkdir(UID_LOCKS, 0o700)
    except FileExistsError:
        pass
    info = os.lstat(UID_LOCKS)
    import stat
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != 0 or info.st_mode & 0o077:
        raise OSError(f"{UID_LOCKS} is not a private directory of root")
    return UID_LOCKS


def allocate_uid(rng=None):
    """A uid for one grade: no account, no process, and a lock file only this grade made."""
    import pwd
    import random
    rng = rng or random.SystemRandom()
    locks = _lock_dir()
    for _ in range(1000):
        uid = rng.randrange(*UID_RANGE)
        try:
            pwd.getpwuid(uid)
            continue
        except KeyError:
            pass
        path = os.path.join(locks, str(uid))
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            try:
                with open(path) as f:
                    owner = int(f.read().strip() or 0)
                if owner and not os.path.exists(f"/proc/{owner}"):
                    os.unlink(path)                 # a crashed grade's lock
            except (OSError, ValueError):
                pass
            continue
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
        if processes_of(uid):
            os.unlink(path)
            continue
        return uid
    raise OSError("no free uid for the grade")


def lock_path(uid):
    """The lock file of a uid allocated to a grade."""
    return os.path.join(UID_LOCKS, str(uid))


def release_uid(uid):
    try:
        os.unlink(lock_path(uid))
    except FileNotFoundError:
        pass


def kill_uid(uid, limit=10.0):
    """SIGKILL every process of ``uid`` until none is left (setsid, double fork, stopped:
    all of them); returns how many were found."""
    if uid == 0 or uid == os.getuid():
        raise ValueError("refusing to kill the grader's own uid")
    deadline, seen = time.monotonic() + limit, set()
    while True:
        reap_adopted(uid)
        pids = processes_of(uid)
        if not pids:
            return len(seen)
        seen.update(pids)
        pid = os.fork()
        if pid == 0:                                 # kill(-1) as that uid: all of them
            try:
                os.setgroups([])
                os.setresgid(65534, 65534, 65534)
                os.setresuid(uid, uid, uid)
                os.kill(-1, signal.SIGKILL)
            finally:
                os._exit(0)
        os.waitpid(pid, 0)
        for p in pids:
            try:
                os.kill(p, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        if time.monotonic() > deadline:
            raise OSError(f"processes of uid {uid} survive: {sorted(pids)[:5]}")
        time.sleep(0.02)


def remove_files_of(uid, places=("/tmp", "/var/tmp", "/dev/shm")):
    """Remove what ``uid`` left in the shared temporary places; returns the paths removed."""
    import shutil
    import stat
    removed = []

    def walk(directory, depth):
        try:
            entries = list(os.scandir(directory))
        except OSError:
            return
        for entry in entries:
            try:
                info = entry.stat(follow_symlinks=False)
            except OSError:
                continue
            if info.st_uid == uid:
                if stat.S_ISDIR(info.st_mode):
                    shutil.rmtree(entry.path, ignore_errors=True)
                else:
                    try:
                        os.unlink(entry.path)
                    except OSError:
                        continue
                removed.append(entry.path)
            elif stat.S_ISDIR(info.st_mode) and info.st_mode & 0o002 and depth < 3:
                walk(entry.path, depth + 1)            # world-writable: may hold its files
    for place in places:
        if os.path.isdir(place):
            walk(place, 0)
    return removed
