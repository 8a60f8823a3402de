"""Runs in the trusted test process: the student's modules imported on first use.

A proxy module (:class:`.proxies.ProxyModule`) asks the worker to import its file only when
one of its names is first used, not at the import statement, and :func:`load` bounds that
import by :data:`IMPORT_CPU` seconds of CPU (:mod:`.limits`): an endless loop at import costs
the grade seconds, not its time limit. A failure is recorded once for the whole grade
(``import_failures.json`` beside the sandbox configuration, so the command-line tests'
processes see it too) and raised again, at once, wherever the module is used. A name that
cannot be had is an :class:`Unusable`: ``from aerial_mobility.quadrotor import Quadrotor``
works, its first real use fails, so a slip in one student file costs only the tests that
use that file.
"""
import json
import os

from . import limits
from .config import CONFIG_ENV
from .protocol import Op, StudentError

FAILURES_FILE = "import_failures.json"     # beside the configuration: the grade's record
IMPORT_CPU = 10.0       # seconds of CPU the import of one student module may take
IMPORT_WALL = 60.0      # ... and of wall clock where it is stuck (asleep, blocked)


class ImportTimeLimit(BaseException):
    """The import of a student module ran past :data:`IMPORT_CPU` (or :data:`IMPORT_WALL`)."""


def _import_limit(what):
    raise ImportTimeLimit(what)


_FAILED = {}            # module name -> why it does not import (this process's record)


def _failures_file():
    """The grade's record of student modules that do not import (shared with the test
    processes of the command-line tests: each failure waited for once per grade)."""
    if CONFIG_ENV not in os.environ:
        return None
    return os.path.join(os.path.dirname(os.path.abspath(os.environ[CONFIG_ENV])),
                        FAILURES_FILE)


def _import_failure(name):
    if name in _FAILED or _failures_file() is None:
        return _FAILED.get(name)
    try:
        with open(_failures_file()) as f:
            found = json.load(f).get(name)
    except (OSError, ValueError, AttributeError):
        return None
    return found if isinstance(found, str) else None


def _record_failure(name, message):
    _FAILED[name] = message
    path = _failures_file()
    if path is None:
        return
    try:
        with open(path) as f:
            known = json.load(f)
    except (OSError, ValueError):
        known = {}
    known[name] = message
    with open(path + f".{os.getpid()}", "w") as f:
        json.dump(known, f)
    os.replace(path + f".{os.getpid()}", path)


class Unusable:
    """A name of a student module that cannot be had (the module does not import, or does
    not define it). ``from aerial_mobility.quadrotor import Quadrotor`` still works, and so
    do its attributes (``Quadrotor.DEFAULT_Q``: another Unusable); the first real use (a
    call, a subclass, an iteration, arithmetic, an array, an isinstance) raises why, so only
    the code that uses that file fails."""

    def __init__(self, module, name, kind, message):
        object.__setattr__(self, "_am_why", (module, name, kind, message))

    def _am_fail(self, *args, **kwargs):
        raise self._am_why[2](self._am_why[3])

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        module, owner, kind, message = self._am_why
        return Unusable(module, f"{owner}.{name}", kind, message)

    def __bool__(self):                # truth tests probe, they do not use (no __len__)
        return True

    def __repr__(self):
        return f"<student name {self._am_why[0]}.{self._am_why[1]}: {self._am_why[3][:80]}>"


for _name in ("call", "mro_entries", "instancecheck", "subclasscheck", "iter", "len",
              "getitem", "setitem", "contains", "setattr", "float", "int", "index", "complex",
              "array", "enter", "neg", "pos", "abs", "add", "radd", "sub", "rsub", "mul",
              "rmul", "matmul", "rmatmul", "truediv", "rtruediv", "pow", "rpow", "lt", "le",
              "gt", "ge"):
    setattr(Unusable, f"__{_name}__", Unusable._am_fail)


def load(c, name, clock):
    """The student module ``name`` imported in worker ``c`` (its proxy), within
    :data:`IMPORT_CPU` seconds of ``clock`` (the grade's CPU). A failure (a syntax error, an exception, an endless
    loop at import, the worker's end) is kept for the grade, and every later use raises it
    at once as a :class:`StudentError`."""
    failure = _import_failure(name)
    if failure is None:
        try:
            with limits.watchdog(clock, IMPORT_CPU, _import_limit, wall=IMPORT_WALL):
                remote = c.request(Op.IMPORT, name=name)
        except ImportTimeLimit as exc:
            what = f"{IMPORT_CPU:g} s of CPU time" if str(exc) == "cpu" \
                else f"{IMPORT_WALL:g} s"
            failure = f"importing {name} did not end within {what} (an endless loop?)"
        except Exception as exc:                 # SyntaxError, ..., the worker's end
            what = str(exc) if isinstance(exc, StudentError) else \
                f"{type(exc).__name__}: {exc}"
            failure = f"{name} could not be imported: {what}"
        else:
            return remote
        _record_failure(name, failure)
    raise StudentError(failure)
