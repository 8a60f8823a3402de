"""Runs as root, in the worker before it drops to the grade's uid: namespaces, jail, limits.

:func:`isolate` unshares the network, IPC and mount namespaces, mounts the Python
installation read-only into the jail, makes the jail ``/`` (chroot), sets the resource
limits (:mod:`.config`) and switches to the grade's own uid for good. Standard library only.
"""
import ctypes
import importlib
import os
import signal
import sys

#: Preloaded where the Python installation cannot be mounted into the jail.
EXTRA_PRELOAD = ("control", "scipy.integrate", "scipy.optimize", "scipy.signal")
PR_SET_PDEATHSIG = 1
CLONE_NEWNS, CLONE_NEWNET, CLONE_NEWIPC = 0x00020000, 0x40000000, 0x08000000
MS_RDONLY, MS_NOSUID, MS_NODEV, MS_REMOUNT, MS_BIND, MS_REC, MS_PRIVATE = (
    1, 2, 4, 32, 4096, 16384, 1 << 18)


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
