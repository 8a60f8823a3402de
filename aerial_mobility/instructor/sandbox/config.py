"""Runs in the grader (trusted): the worker's settings as one typed record, every limit here.

The grader writes a :class:`WorkerConfig` to the grade's folder (``sandbox.json``, named by
:data:`CONFIG_ENV` in the test process's environment); the test process passes it on to each
worker it starts (as JSON on the worker's command line). The worker only reads it: nothing
in it comes from the student. Standard library only (the worker loads this file too).
"""
import dataclasses
import json
import os

#: The environment variable holding the path of the grade's sandbox configuration.
CONFIG_ENV = "AM_SANDBOX"

# ---------------------------------------------------------------- limits (all of them)
WORKER_MEMORY = 4 << 30            # bytes of address space for one worker process
WORKER_PROCESSES = 64              # processes (and threads) of the grade's uid
WORKER_FILE_SIZE = 64 << 20        # bytes of one file the student's code writes
WORKER_FILES = 256                 # open descriptors of one worker process
CPU_MARGIN = 60                    # seconds of CPU beyond the grade's time limit
DEFAULT_REPLY_LIMIT = 600.0        # seconds the test process waits for one reply
MAX_RESTARTS = 20                  # workers started by one test process
MAX_FILE = 1 << 20                 # bytes of one submitted file (the grade's intake)
DEFAULT_TIME_LIMIT = 1800.0        # seconds of the whole grade


def rlimits(time_limit):
    """The worker's resource limits (``resource.RLIMIT_*`` names, soft = hard)."""
    return {"RLIMIT_AS": WORKER_MEMORY, "RLIMIT_NPROC": WORKER_PROCESSES,
            "RLIMIT_FSIZE": WORKER_FILE_SIZE, "RLIMIT_CPU": int(time_limit) + CPU_MARGIN,
            "RLIMIT_NOFILE": WORKER_FILES, "RLIMIT_CORE": 0}


@dataclasses.dataclass(frozen=True)
class WorkerConfig:
    """Where and how the student's code runs."""
    jail: str                      # the worker's root: pkg/aerial_mobility (the student's
                                   # package), tmp/ (its private /tmp)
    uid: int                       # the grade's own uid (the grader's own when unisolated)
    gid: int
    isolated: bool                 # root: namespaces, chroot, rlimits, the uid drop
    limits: dict                   # resource.RLIMIT_* name -> value (:func:`rlimits`)
    preload: tuple                 # the release's own modules, imported before the student's
    home: str                      # the worker's working directory when unisolated
    log: str                       # the workers' stdout and stderr (a file of the grade)
    code: str                      # the folder of this package (the worker loads it from there)
    project: str                   # the graded copy (the test process's project)
    reply_limit: float = DEFAULT_REPLY_LIMIT    # seconds for one answer of the worker
    bounds: dict = dataclasses.field(default_factory=dict)   # the grade's groups, as
                                   # :meth:`.limits.Bounds.config` (empty: none)
    served: bool = False           # workers start through the class's fork server
                                   # (classgrade/forkserver.py): its imports are shared

    def to_json(self):
        return json.dumps(dataclasses.asdict(self))

    @classmethod
    def from_json(cls, text):
        data = json.loads(text)
        fields = {f.name: f.type for f in dataclasses.fields(cls)}
        if not isinstance(data, dict) or set(data) - set(fields):
            raise ValueError("a sandbox configuration with unknown fields")
        data["preload"] = tuple(data.get("preload", ()))
        config = cls(**data)
        for name in ("jail", "home", "log", "code", "project"):
            if not isinstance(getattr(config, name), str):
                raise ValueError(f"sandbox configuration: {name} is not a path")
        if not all(isinstance(v, int) for v in config.limits.values()):
            raise ValueError("sandbox configuration: a limit that is not an integer")
        return config

    @classmethod
    def load(cls, path=None):
        """The configuration the grader wrote (default: the file :data:`CONFIG_ENV` names)."""
        with open(path or os.environ[CONFIG_ENV]) as f:
            return cls.from_json(f.read())
