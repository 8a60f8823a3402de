"""Runs as root, in the worker before it drops to the grade's uid: namespaces, jail, limits.

:func:`isolate` unshares the network, IPC and mount namespaces, mounts the Python
installation read-only into the jail, makes the jail ``/`` (chroot), sets the resource
limits (:mod:`.config`) and switches to the grade's own uid for good. Standard library only.
"""
import ctypes
import importlib
import os
import select
import signal
import sys

#: Preloaded where the Python installation cannot be mounted into the jail.
EXTRA_PRELOAD = ("control", "scipy.integrate", "scipy.optimize", "scipy.signal")
PR_SET_PDEATHSIG = 1
CLONE_NEWNS, CLONE_NEWNET, CLONE_NEWIPC, CLONE_NEWPID = (0x00020000, 0x40000000,
                                                         0x08000000, 0x20000000)
MS_RDONLY, MS_NOSUID, MS_NODEV, MS_REMOUNT, MS_BIND, MS_REC, MS_PRIVATE = (
    1, 2, 4, 32, 4096, 16384, 1 << 18)
MS_NOEXEC = 8


def _libc():
    return ctypes.CDLL(None, use_errno=True)


def _check(result, what):
    if result != 0:
        errno = ctypes.get_errno()
        raise OSError(errno, f"{what}: {os.strerror(errno)}")


def python_roots():
    """The directories the worker's Python needs (its installation and site-packages)."""
    roots = {os.path.realpath(p) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix)}
    for path in sys.path:
        real = os.path.realpath(path)
        if path and os.path.isdir(real) and ("site-packages" in real or "dist-packages" in real):
            roots.add(real)
    out = []
    for root in sorted(roots):
        if not any(root.startswith(other + os.sep) for other in out):
            out.append(root)
    return out


def own_pid_namespace(keep_fd):
    """As root: the rest of the worker runs as PID 2 of a PID namespace of its own, under a
    tiny init (PID 1) that reaps every orphan and ends when the worker ends; when the init
    ends, the kernel kills every process of the namespace (a setsid, a double fork, a fork
    bomb: all of them). This process stays outside, waits for the init and ends as it did;
    SIGKILL to it (the test process's kill) or its parent's death reaches the init through
    its parent-death signal. Returns the parent the worker must keep (1), or None where the
    kernel refuses a PID namespace (the worker then goes on here)."""
    libc = _libc()
    if libc.unshare(CLONE_NEWPID) != 0:
        return None
    alive_r, alive_w = os.pipe()                      # EOF: the outer process is gone
    init = os.fork()
    if init:                                          # outside: wait, end as the init did
        os.close(alive_r)
        os.close(keep_fd)
        while True:
            try:
                _, status = os.waitpid(init, 0)
                break
            except InterruptedError:
                continue
        os._exit(os.waitstatus_to_exitcode(status) & 0xFF)
    os.close(alive_w)                                 # PID 1 of the new namespace
    die_with_parent()
    if select.select([alive_r], [], [], 0)[0]:        # the outer process died before that
        os._exit(1)
    worker = os.fork()
    if worker:
        os.close(keep_fd)
        os.close(alive_r)
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGPIPE):
            signal.signal(sig, signal.SIG_IGN)
        while True:                                   # reap every orphan; end with the worker
            try:
                pid, status = os.wait()
            except InterruptedError:
                continue
            except ChildProcessError:
                os._exit(1)
            if pid == worker:
                os._exit(os.waitstatus_to_exitcode(status) & 0xFF)
    os.close(alive_r)
    die_with_parent(1)                                # the worker: PID 2, the init's child
    return 1


def mount_tmpfs(target, options):
    """As root, in a mount namespace of the worker's own: a tmpfs on ``target`` with
    ``options`` (:func:`.limits.tmpfs_options`: its size, its owner); it goes when the last
    process of the namespace does."""
    _check(_libc().mount(b"tmpfs", os.fsencode(target), b"tmpfs",
                         MS_NOSUID | MS_NODEV | MS_NOEXEC, options.encode()), "mount tmpfs")


def enter_groups(config):
    """As root, first of all: the worker (and so all it starts) in the grade's control
    groups (:mod:`.limits`: memory, processes and CPU of the student's code together)."""
    for path in config.bounds.get("procs", ()):
        with open(path, "w") as f:
            f.write(str(os.getpid()))


def isolate(config):
    """As root: no network, the jail as ``/``, the limits, then the grade's own uid."""
    libc = _libc()
    notes = []
    jail, uid, gid = config.jail, config.uid, config.gid
    if libc.unshare(CLONE_NEWNET | CLONE_NEWIPC) != 0:
        notes.append("no network namespace (unshare: %s): the student's code had the "
                     "network" % os.strerror(ctypes.get_errno()))
    mounted = False
    if libc.unshare(CLONE_NEWNS) == 0:
        _check(libc.mount(None, b"/", None, MS_REC | MS_PRIVATE, None), "mount private")
        try:                                 # /tmp: the only place it can write, bounded;
            mount_tmpfs(os.path.join(jail, "tmp"), config.bounds["tmpfs"])   # first, so
        except (OSError, KeyError) as exc:   # that a Python (a venv) under /tmp is bound
            notes.append(f"no private tmpfs for /tmp ({getattr(exc, 'strerror', exc)}): the "
                         "student's code could write to the host's disk (64 MiB per file)")
        for root in python_roots():
            target = os.path.join(jail, root.lstrip("/"))
            os.makedirs(target, mode=0o755, exist_ok=True)
            _check(libc.mount(root.encode(), target.encode(), None, MS_BIND | MS_REC, None),
                   f"bind {root}")
            _check(libc.mount(None, target.encode(), None,
                              MS_BIND | MS_REMOUNT | MS_RDONLY | MS_NOSUID | MS_NODEV, None),
                   f"read-only {root}")
        for name in ("usr", "bin", "lib", "lib64", "sbin", "etc/ld.so.cache"):
            source, target = "/" + name, os.path.join(jail, name)
            if os.path.islink(source) and not name.startswith("etc"):
                if not os.path.lexists(target):
                    os.symlink(os.readlink(source), target)
                continue
            if not os.path.exists(source):
                continue
            if os.path.isdir(source):
                os.makedirs(target, mode=0o755, exist_ok=True)
            else:
                os.makedirs(os.path.dirname(target), mode=0o755, exist_ok=True)
                if not os.path.lexists(target):
                    open(target, "a").close()
            _check(libc.mount(source.encode(), target.encode(), None, MS_BIND | MS_REC, None),
                   f"bind {source}")
            _check(libc.mount(None, target.encode(), None,
                              MS_BIND | MS_REMOUNT | MS_RDONLY | MS_NOSUID | MS_NODEV, None),
                   f"read-only {source}")
        mounted = True
    else:
        notes.append("no mount namespace: only the preloaded libraries can be imported")
        for name in EXTRA_PRELOAD:
            try:
                importlib.import_module(name)
            except ImportError:
                pass
    os.chroot(jail)
    os.chdir("/")
    import resource
    for name, value in config.limits.items():
        limit = getattr(resource, name)
        resource.setrlimit(limit, (value, value))
    os.setgroups([])
    os.setresgid(gid, gid, gid)
    os.setresuid(uid, uid, uid)
    if os.getuid() != uid or os.geteuid() != uid:
        raise OSError("the user switch did not hold")
    try:
        os.setuid(0)
    except PermissionError:
        pass
    else:
        raise OSError("the worker could become root again")
    os.chdir("/tmp")
    return notes, mounted


def die_with_parent(parent=None):
    """SIGKILL this process when its parent ends (cleared by a fork and by a change of uid:
    call again after each). ``parent``: the pid it must have, checked after the call (the
    parent may have died before it)."""
    try:
        _libc().prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass
    if parent is not None and os.getppid() != parent:
        os._exit(1)
