"""Writing output files atomically: a failure leaves the old file or none, never half of one.

Every file the course machinery writes (JSON, figures, HTML, the report) goes
through :func:`atomic_write` or :func:`atomic_path`: the data is written to a
temporary file in the target's directory, flushed, and renamed over the target
(``os.replace`` is atomic on one file system).
"""
import contextlib
import os
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path next to ``path``; on success it replaces ``path``.

    On any exception the temporary file is removed and ``path`` is untouched. A
    ``path`` that exists and is not a regular file (a device such as /dev/null, a
    FIFO) is written directly, never replaced::

        with atomic_path("figures/a.png") as tmp:
            fig.savefig(tmp)
    """
    path = Path(path)
    if path.exists() and not path.is_file():     # /dev/null, /dev/stdout, a FIFO: never
        try:                                     # replace those, write to them directly
            yield path
        except OSError as exc:
            exc.filename = str(path)
            raise
        return
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp",
                               dir=path.parent if str(path.parent) else ".")
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)         # mkstemp makes it private (0600); give it a normal file's mode
    try:
        os.chmod(tmp, 0o666 & ~_umask())             # mkstemp makes 0600: as open() would
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            exc.filename = str(path)            # the message names the file, not the temp
        raise


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def make_dir_aside(target):
    """A new empty folder next to ``target`` (same file system), with the usual permissions;
    rename it onto ``target`` when it is complete."""
    target = Path(target)
    folder = Path(tempfile.mkdtemp(prefix=f".{target.name}-", dir=target.parent))
    os.chmod(folder, 0o777 & ~_umask())
    return folder


def atomic_write(path, text, encoding="utf-8"):
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding=encoding) as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())


def check_writable(path):
    """``ValueError`` saying why ``path`` cannot be written (checked before any work)."""
    if not str(path):
        raise ValueError("an empty path")
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise ValueError(f"{str(path)!r} is a directory")
    if not directory.is_dir():
        raise ValueError(f"directory {str(directory)!r} does not exist")
    if not os.access(directory, os.W_OK | os.X_OK):
        raise ValueError(f"directory {str(directory)!r} is not writable")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{str(path)!r} is not writable")


def check_directory(path):
    """``ValueError`` unless ``path`` is (or can be made as) a writable directory."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{str(path)!r} exists and is not a directory")
    parent = path if path.exists() else path.parent
    while not parent.exists():
        parent = parent.parent
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{str(parent)!r} is not writable")


def check_backend():
    """``ValueError`` if ``MPLBACKEND`` names no matplotlib backend (matplotlib would
    fail with a traceback the moment it is imported)."""
    name = os.environ.pop("MPLBACKEND", None)
    if name is None:                # nothing to check (and matplotlib stays unimported:
        return                      # --no-plot never pays for it)
    try:
        import matplotlib.rcsetup
        matplotlib.rcsetup.validate_backend(name)
    except ValueError:
        raise ValueError(f"MPLBACKEND={name!r} is not a matplotlib backend (unset it, or "
                         "use e.g. MPLBACKEND=Agg)") from None
    finally:
        os.environ["MPLBACKEND"] = name


def available_memory():
    """Bytes of memory the machine can still give (``MemAvailable``), or None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check_memory(needed, what):
    """``ValueError`` naming the size when ``needed`` bytes exceed what the machine has."""
    available = available_memory()
    if available is not None and needed > 0.8 * available:
        raise ValueError(f"{what} would need about {needed / 2**30:.1f} GiB of memory; this "
                         f"machine has {available / 2**30:.1f} GiB available")
