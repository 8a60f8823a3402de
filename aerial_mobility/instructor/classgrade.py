"""Grade a whole class: every submission in parallel, a gradebook, a class report, nothing lost.

    python -m aerial_mobility.instructor.grade SUBMISSIONS --class --out DIR
        [--workers N] [--hidden [PATH]] [--force] [--user NAME | --as-root]
        [--time-limit S] [--test-time-limit S]

SUBMISSIONS is a Gradescope export (one folder ``submission_<id>/`` per submission and
``submission_metadata.yml`` naming its submitters) or simply one folder per student. Each
submission is graded by :func:`grade.grade` (its own copy, HOME and TMPDIR, the unprivileged
user where root) in one of N worker processes; each worker grades its submissions in turn.

DIR receives, each file written atomically as soon as it is known:

- ``<id>/results.json``: the per-test results as ``grade --json`` writes them, plus a
  ``class`` record (status, reason, the content hash that decides re-grading, seconds);
- ``grades.csv``: one row per submission in a stable order (by id);
- ``REPORT.md`` and ``points.png`` (at the end): points per problem, the tests failed most
  often with their first failure message, the submissions that could not be fully graded.

A rerun grades only what has no result for the same content hash (the student's files, the
tests, the reference and the grader's options): killed at any moment, even with SIGKILL, a
rerun finishes the class and writes the same ``grades.csv``; ``--force`` regrades everything.
"""
import argparse
import contextlib
import csv
import ctypes
import hashlib
import importlib.metadata
import io
import json
import math
import os
import re
import selectors
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from inspect import signature
from pathlib import Path

from ..course.files import atomic_path, atomic_write
from . import forkserver
from . import grading as grade
from ..problems import POINTS, PUBLIC_POINTS

ROOT = grade.ROOT
METADATA = "submission_metadata.yml"
DEFAULT_TIME_LIMIT = 600.0         # seconds per submission in a class (grade's own: 1800)
RESULTS = "results.json"
WORK = ".work"                     # DIR/.work: the workers' logs

# The statuses, most severe first: a submission gets the first rule that applies.
GRADER_ERROR = "grader error"      # no grade could be given (the reason says why): no points
TIMED_OUT = "timed out"            # the grade reached --time-limit: the tests that finished count
NO_IMPORT = "does not import"      # the student's package fails to import (syntax error, an
#                                    exception at import): graded tests could not be collected
MISSING = "missing files"          # a student file is absent or not a regular file: its
#                                    problems are graded as not implemented, the rest as usual
GRADED = "graded"                  # every graded test ran
STATUSES = (GRADER_ERROR, TIMED_OUT, NO_IMPORT, MISSING, GRADED)


class ClassError(Exception):
    """The class cannot be graded as asked (bad folder, bad metadata); one line."""


# ---------------------------------------------------------------- metadata
class MetadataError(ClassError):
    pass


_ESCAPES = {"n": "\n", "t": "\t", "r": "\r", "0": "\0", '"': '"', "\\": "\\", "/": "/",
            " ": " ", "e": "\x1b", "a": "\a", "b": "\b", "f": "\f", "v": "\v"}


def _unquote(text, where):
    """A YAML scalar as text: quoted ('..' or "..") or plain (``~``/``null``/empty: None)."""
    text = text.strip()
    if text[:1] == "'":
        if len(text) < 2 or text[-1] != "'":
            raise MetadataError(f"{where}: unterminated quoted value {text[:40]!r}")
        return text[1:-1].replace("''", "'")
    if text[:1] == '"':
        if len(text) < 2 or text[-1] != '"':
            raise MetadataError(f"{where}: unterminated quoted value {text[:40]!r}")
        return re.sub(r'\\(x[0-9a-fA-F]{2}|u[0-9a-fA-F]{4}|U[0-9a-fA-F]{8}|.)',
                      lambda m: (chr(int(m.group(1)[1:], 16)) if len(m.group(1)) > 1
                                 else _ESCAPES.get(m.group(1), m.group(1))), text[1:-1])
    if text in ("", "~", "null", "Null", "NULL"):
        return None
    if text == "[]":
        return []
    if text == "{}":
        return {}
    return text


def _split_key(content):
    """``(key, rest)`` of a mapping line ``key: value`` / ``key:``, or None (not a mapping)."""
    if content[:1] in "'\"":
        quote = content[0]
        end = content.find(quote, 1)
        while quote == "'" and end != -1 and content[end + 1:end + 2] == "'":
            end = content.find(quote, end + 2)
        if end == -1 or content[end + 1:end + 2] != ":":
            return None
        rest = content[end + 2:]
        return (content[:end + 1], rest) if rest[:1] in ("", " ") else None
    start = 1 if content.startswith(":") else 0      # a Ruby symbol: ":name: value"
    cut = content.find(": ", start)
    if cut == -1:
        return (content[:-1], "") if content.endswith(":") and len(content) > 1 else None
    return content[:cut], content[cut + 1:]


def parse_metadata(text, name=METADATA):
    """Parse the YAML subset Gradescope writes (``submission_metadata.yml``).

    Gradescope's export is Ruby's YAML dump: block mappings and block sequences (also at
    the key's own indentation), Ruby-symbol keys (``:name:``), plain, single- and
    double-quoted scalars, ``[]``/``{}``; block scalars (``|``, ``>``) are kept as text.
    Scalars stay strings (``None`` for null): a sid like ``'007'`` is not a number. No YAML
    library is needed for this subset (and PyYAML would be a new run-time dependency).
    Raises :class:`MetadataError` naming the line of anything else.
    """
    lines = []                                   # (line number, indent, content)
    for number, raw in enumerate(text.splitlines(), 1):
        if "\t" in raw[:len(raw) - len(raw.lstrip())]:
            raise MetadataError(f"{name} line {number}: a tab in the indentation")
        content = raw.strip()
        if not content or content.startswith("#") or content in ("---", "..."):
            continue
        lines.append([number, len(raw) - len(raw.lstrip(" ")), content])

    def where(i):
        return f"{name} line {lines[i][0] if i < len(lines) else len(text.splitlines())}"

    def item_start(content):
        return content == "-" or content.startswith("- ")

    def block(i, indent):
        """The node whose lines start at ``i`` with this indent; returns (value, next i)."""
        return sequence(i, indent) if item_start(lines[i][2]) else mapping(i, indent)

    def nested(i, indent, in_sequence=False):
        """The value of a key whose own line ends with ':' (next lines, deeper)."""
        if i < len(lines) and lines[i][1] > indent:
            return block(i, lines[i][1])
        if not in_sequence and i < len(lines) and lines[i][1] == indent \
                and item_start(lines[i][2]):
            return sequence(i, indent)           # "key:\n- item": a list at the key's indent
        return None, i

    def scalar(i, indent, first):
        """A scalar starting on line i-1 (text ``first``), continued on deeper lines."""
        parts = [first]
        if first.strip() in ("|", "|-", "|+", ">", ">-", ">+"):
            parts = []
            while i < len(lines) and lines[i][1] > indent:
                parts.append(lines[i][2])
                i += 1
            return ("\n" if first.strip()[0] == "|" else " ").join(parts), i
        while i < len(lines) and lines[i][1] > indent and (
                _open_quote(" ".join(parts)) or _split_key(lines[i][2]) is None):
            parts.append(lines[i][2])            # a long value folded onto the next lines
            i += 1
        return _unquote(" ".join(parts), where(i - 1)), i

    def mapping(i, indent):
        out = {}
        while i < len(lines) and lines[i][1] == indent and not item_start(lines[i][2]):
            split = _split_key(lines[i][2])
            if split is None:
                raise MetadataError(f"{where(i)}: expected 'key: value', got "
                                    f"{lines[i][2][:40]!r}")
            key = _unquote(split[0], where(i))
            rest = split[1].strip()
            if rest:
                out[key], i = scalar(i + 1, indent, rest)
            else:
                out[key], i = nested(i + 1, indent)
        if i < len(lines) and lines[i][1] > indent:
            raise MetadataError(f"{where(i)}: unexpected indentation")
        return out, i

    def sequence(i, indent):
        out = []
        while i < len(lines) and lines[i][1] == indent and item_start(lines[i][2]):
            content = lines[i][2][1:]
            rest = content.lstrip(" ")
            column = indent + 1 + len(content) - len(rest)
            if not rest:
                value, i = nested(i + 1, indent, in_sequence=True)
            elif _split_key(rest) is not None and rest[:1] not in "[{":
                lines[i] = [lines[i][0], column, rest]   # "- key: v" opens a mapping there
                value, i = mapping(i, column)
            else:
                value, i = scalar(i + 1, indent, rest)
            out.append(value)
        if i < len(lines) and lines[i][1] > indent:
            raise MetadataError(f"{where(i)}: unexpected indentation")
        return out, i

    if not lines:
        return {}
    value, end = block(0, lines[0][1])
    if end < len(lines):
        raise MetadataError(f"{where(end)}: unexpected indentation")
    if not isinstance(value, dict):
        raise MetadataError(f"{name}: expected a mapping of submissions at the top")
    return value


def _open_quote(text):
    """Does ``text`` start a quoted scalar that is not closed yet?"""
    text = text.strip()
    if text[:1] not in ("'", '"'):
        return False
    body = text[1:]
    if text[0] == "'":
        return not body.replace("''", "").endswith("'")
    return not re.sub(r"\\.", "", body).endswith('"')


def _field(entry, name):
    """``entry[':name']`` (Gradescope's Ruby symbol) or ``entry['name']``, as text."""
    for key in (":" + name, name):
        if isinstance(entry, dict) and entry.get(key) is not None:
            return str(entry[key])
    return ""


# ---------------------------------------------------------------- discovery
@dataclass
class Submission:
    id: str
    path: Path = None                      # None: listed in the metadata, no folder
    names: list = field(default_factory=list)
    emails: list = field(default_factory=list)
    sids: list = field(default_factory=list)

    @property
    def who(self):
        return "; ".join(self.names)


def _sort_key(ident):
    return [(0, int(part), "") if part.isdigit() else (1, 0, part)
            for part in re.split(r"(\d+)", ident) if part]


_SAFE_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._@+-]*")


def discover(submissions, out=None):
    """The submissions under ``submissions``, sorted by id (natural order)."""
    root = Path(submissions)
    if not root.is_dir():
        raise ClassError(f"{submissions} is not a directory")
    root = root.resolve()
    out = Path(out).resolve() if out is not None else None
    folders = {}
    for child in sorted(root.iterdir()):
        if child.name.startswith((".", "__")) or not child.is_dir() or child.is_symlink():
            continue
        if out is not None and (child == out or child in out.parents):
            continue                           # the output folder inside SUBMISSIONS
        folders[child.name] = child
    metadata = root / METADATA
    found = []
    if metadata.is_file():
        try:
            text = metadata.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ClassError(f"{metadata} cannot be read ({exc})") from None
        entries = parse_metadata(text)
        for key, entry in entries.items():
            match = re.fullmatch(r"submission_(\d+)", str(key))
            if match is None:
                raise MetadataError(f"{METADATA}: {key!r} is not a submission_<id> entry")
            people = entry.get(":submitters") or entry.get("submitters") or [] \
                if isinstance(entry, dict) else []
            people = [p for p in people if isinstance(p, dict)]
            found.append(Submission(match.group(1), folders.pop(key, None),
                                    [_field(p, "name") for p in people],
                                    [_field(p, "email") for p in people],
                                    [_field(p, "sid") for p in people]))
        for name, path in folders.items():          # a folder the metadata does not list
            match = re.fullmatch(r"submission_(\d+)", name)
            found.append(Submission(match.group(1) if match else name, path))
    else:
        found = [Submission(name, path) for name, path in folders.items()]
    if not found:
        raise ClassError(f"{submissions} holds no submission folders")
    for sub in found:
        if not _SAFE_ID.fullmatch(sub.id):
            raise ClassError(f"submission folder {sub.id!r}: use letters, digits and . _ @ + -")
    ids = [s.id for s in found]
    if len(set(ids)) != len(ids):
        raise ClassError("two submissions share the id "
                         f"{next(i for i in ids if ids.count(i) > 1)!r}")
    return sorted(found, key=lambda s: _sort_key(s.id))


# ---------------------------------------------------------------- content hash
def _hash_tree(digest, root, paths):
    for path in paths:
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")


def grader_key(hidden, options):
    """What every grade of this class depends on besides the student's files: the tests,
    the reference and the grader (this tree's package and tests), the hidden tests, the
    options and the versions of Python and the packages."""
    digest = hashlib.sha256()
    files = sorted(p for p in (ROOT / "aerial_mobility").rglob("*.py")
                   if "__pycache__" not in p.parts)
    files += sorted(p for p in (ROOT / "tests").rglob("*.py")
                    if "__pycache__" not in p.parts and grade.release.INSTRUCTOR_DIR
                    not in p.relative_to(ROOT).parts)
    files += [ROOT / n for n in ("2d.py", "quadrotor.py", "pyproject.toml")]
    _hash_tree(digest, ROOT, files)
    if hidden is not None:
        hidden = Path(hidden)
        _hash_tree(digest, hidden, sorted(p for p in hidden.rglob("*.py")
                                          if "__pycache__" not in p.parts))
    versions = {name: importlib.metadata.version(name)
                for name in ("numpy", "scipy", "control", "matplotlib", "pytest")}
    digest.update(json.dumps([sys.version, versions, hidden is not None, options],
                             sort_keys=True).encode())
    return digest.hexdigest()


@dataclass
class Inspection:
    """What the trusted side sees of a submission before it is graded (no code is run)."""
    key: str
    missing: list          # reasons: "aerial_mobility/quadrotor.py not submitted"
    syntax: list           # "aerial_mobility/quadrotor.py line 12: invalid syntax"
    error: str = ""        # the submission cannot be graded at all (ambiguous files)


def _read_regular(path):
    """The bytes of a regular file, never through a symbolic link (grade's own reader when
    it has one: size-limited)."""
    if hasattr(grade, "read_submitted"):
        return grade.read_submitted(path, path.parent)
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    with os.fdopen(fd, "rb") as f:
        return f.read()


def inspect(sub, key, into=None):
    """The content hash of ``sub``'s student files with ``key`` and what is wrong with them.

    A student file that is not a regular file (a directory of that name, a symbolic link, a
    device) counts as missing; two files of one name make the submission ambiguous (an
    error). With ``into``, the files found are written there (the copy that is graded: the
    bytes hashed are the bytes graded)."""
    digest = hashlib.sha256(key.encode())
    missing, syntax, error = [], [], ""
    for rel in grade.student_files():
        digest.update(rel.encode() + b"\0")
        if sub.path is None:
            missing.append(f"no folder for submission {sub.id} in the export")
            digest.update(b"<no folder>\0")
            break
        try:
            found = grade.find_submitted(sub.path, rel)
            data = None if found is None else _read_regular(found)
        except (grade.GradeError, OSError) as exc:
            text = str(exc) if isinstance(exc, grade.GradeError) else \
                f"{rel} cannot be read ({exc.strerror})"
            if "submit one" in text:                     # several files of that name
                error = text
                digest.update(b"<ambiguous>\0")
            else:
                missing.append(text.replace(": refused", ""))
                digest.update(b"<not a regular file>\0")
            continue
        if found is None:
            dirs = [p for p in [sub.path / rel, *sub.path.rglob(Path(rel).name)] if p.is_dir()]
            missing.append(f"{rel} is a directory, not a file" if dirs
                           else f"{rel} not submitted")
            digest.update(b"<directory>\0" if dirs else b"<missing>\0")
            continue
        digest.update(hashlib.sha256(data).digest())
        if into is not None:
            (Path(into) / rel).parent.mkdir(parents=True, exist_ok=True)
            (Path(into) / rel).write_bytes(data)
        try:
            compile(data, rel, "exec", dont_inherit=True)    # parsed only, never run
        except SyntaxError as exc:
            syntax.append(f"{rel} line {exc.lineno}: {exc.msg}")
        except (ValueError, MemoryError, RecursionError) as exc:
            syntax.append(f"{rel}: {type(exc).__name__}")
    return Inspection(digest.hexdigest(), missing, syntax, error)


# ---------------------------------------------------------------- the statuses
def _expected(hidden):
    return sum((POINTS if hidden else PUBLIC_POINTS).values())


def classify(result, inspection, hidden):
    """``(status, reason)`` of a finished :class:`grade.Grade` (rules in :data:`STATUSES`)."""
    notes = list(result.notes)
    if any("time limit" in n for n in notes) or any(
            t.reason == "time limit of the whole grade reached" for t in result.tests):
        return TIMED_OUT, next((n for n in notes if "time limit" in n),
                               "the grade reached its time limit")
    collected = sum(t.weight for t in result.tests)
    if inspection.syntax or collected < _expected(hidden) - 1e-9:
        missing = _expected(hidden) - collected
        detail = "; ".join(inspection.syntax) or "the tests could not import the package"
        return NO_IMPORT, f"{detail} ({missing:g} points of tests could not be collected)"
    if inspection.missing:
        return MISSING, "; ".join(inspection.missing) + ": graded as not implemented"
    return GRADED, ""


def record_of(sub, inspection, status, reason, result=None, seconds=0.0):
    """The ``results.json`` of one submission."""
    body = grade.as_json(result) if result is not None else {
        "problems": [], "total": None, "max_total": sum(POINTS.values()), "tests": [],
        "notes": []}
    if status in (MISSING, TIMED_OUT) and result is None:     # nothing graded: zeros
        body["problems"] = [{"problem": p, "points": 0.0, "max_points": m}
                            for p, m in POINTS.items()]
        body["total"] = 0.0
    body["class"] = {"id": sub.id, "names": sub.names, "emails": sub.emails, "sids": sub.sids,
                     "key": inspection.key, "status": status, "reason": reason,
                     "seconds": round(seconds, 2)}
    return body


#: How the grade is run as root: options of grade.grade() passed on when it takes them.
RUN_AS = ("user", "as_root", "unisolated")


def grade_options(options):
    """The keyword arguments of :func:`grade.grade` for the class's ``options``."""
    takes = signature(grade.grade).parameters
    kwargs = {"hidden": options["hidden"], "time_limit": options["time_limit"],
              "test_time_limit": options["test_time_limit"]}
    for name in RUN_AS:
        if options.get(name) and name not in takes:
            raise ClassError(f"--{name.replace('_', '-')}: this grader has no such option")
        if name in takes and options.get(name) is not None:
            kwargs[name] = options[name]
    return kwargs


def grade_one(sub, inspection, options):
    """Grade one submission with :func:`grade.grade`; returns its ``results.json`` record."""
    if inspection.error:
        return record_of(sub, inspection, GRADER_ERROR, inspection.error)
    if sub.path is None:
        return record_of(sub, inspection, MISSING, "; ".join(inspection.missing))
    start = time.monotonic()
    staging = Path(tempfile.mkdtemp(prefix=f"am_class_{sub.id}_"))
    try:
        inspection = inspect(sub, options["key"], staging)   # what is graded is what is hashed
        if inspection.error:
            return record_of(sub, inspection, GRADER_ERROR, inspection.error)
        result = grade.grade(staging, **grade_options(options))
    except grade.GradeError as exc:
        seconds = time.monotonic() - start
        if seconds >= options["time_limit"]:        # stopped before the tests were collected
            return record_of(sub, inspection, TIMED_OUT,
                             f"the grade reached its time limit of {options['time_limit']:g} s "
                             "before the tests were collected (an endless loop at import?)",
                             seconds=seconds)
        return record_of(sub, inspection, GRADER_ERROR, str(exc), seconds=seconds)
    except (OSError, ValueError, RuntimeError, grade.release.ReleaseError) as exc:
        return record_of(sub, inspection, GRADER_ERROR, f"{type(exc).__name__}: {exc}",
                         seconds=time.monotonic() - start)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    status, reason = classify(result, inspection, options["hidden"] is not None)
    return record_of(sub, inspection, status, reason, result, time.monotonic() - start)


# ---------------------------------------------------------------- the workers
def _die_with_parent():
    """Linux: SIGTERM when the class process dies (even by SIGKILL), so that the grade in
    progress stops its graded processes (grade's signal forwarding) and the worker ends."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)          # PR_SET_PDEATHSIG


#: Limits of every process a grade starts (inherited from the worker): files, hard (10 GB of
#: output stops at 256 MiB with "File too large", not on a full disk), and memory, soft only
#: (the sandbox raises its worker's own limit; the trusted processes keep this one).
RESOURCE_LIMITS = {"RLIMIT_FSIZE": (256 << 20, "hard"), "RLIMIT_AS": (3 << 30, "soft")}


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


def worker_main(parent, python=None):
    """A worker: one job (a JSON line) at a time on stdin, one reply line on stdout.

    ``python``: the fork server's client, used for every Python the grade starts."""
    _die_with_parent()
    if os.getppid() != parent:
        return 0                                             # the class already ended
    if python:
        sys.executable = python
    limit_resources()

    def stop(signum, frame):
        raise KeyboardInterrupt(signal.Signals(signum).name)
    for name in ("SIGTERM", "SIGINT", "SIGHUP"):
        signal.signal(getattr(signal, name), stop)
    replies = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)                                            # stray prints go to the log
    try:
        for line in sys.stdin:
            job = json.loads(line)
            sub = Submission(job["id"], Path(job["path"]) if job["path"] else None,
                             job["names"], job["emails"], job["sids"])
            inspection = Inspection(**job["inspection"])
            options = job["options"]
            record = grade_one(sub, inspection, options)
            store_record(Path(job["out"]), record)
            replies.write(json.dumps({"id": sub.id}) + "\n")
    except KeyboardInterrupt:
        return 130
    return 0


class Pool:
    """N worker processes (``python -m aerial_mobility.instructor.classgrade --worker``), each
    in a session of its own: killing the class's process group leaves them their SIGTERM
    (the parent-death signal), with which each stops its grade's processes first."""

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
            [sys.executable, "-m", "aerial_mobility.instructor.classgrade", "--worker",
             str(os.getpid())] + ([self.python] if self.python else []),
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

    def send(self, worker, job):
        worker["job"] = job
        worker["proc"].stdin.write(json.dumps(job) + "\n")
        worker["proc"].stdin.flush()

    def wait(self):
        """``(job, finished)`` pairs: finished False if the worker died during the job."""
        done = []
        for key, _ in self.selector.select(timeout=5.0):
            worker = key.data
            line = worker["proc"].stdout.readline()
            job, worker["job"] = worker["job"], None
            if line:
                done.append((job, True))
                continue
            self.selector.unregister(worker["proc"].stdout)  # it died: replace it
            worker["proc"].wait()
            self.workers[self.workers.index(worker)] = self._start(worker["number"])
            if job is not None:
                done.append((job, False))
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


# ---------------------------------------------------------------- gradebook
def _number(value):
    if value is None:
        return ""
    return f"{round(float(value), 2):.2f}".rstrip("0").rstrip(".")


def write_grades(out, subs, records):
    """``grades.csv`` of the submissions finished so far, in the order of ``subs``."""
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(["id", "name", "email", "sid", *POINTS, "total", "status", "reason"])
    for sub in subs:
        record = records.get(sub.id)
        if record is None:
            continue
        points = {p["problem"]: p["points"] for p in record["problems"]}
        error = record["class"]["status"] == GRADER_ERROR
        writer.writerow([sub.id, sub.who, "; ".join(sub.emails), "; ".join(sub.sids),
                         *["" if error else _number(points.get(p)) for p in POINTS],
                         "" if error else _number(record["total"]), record["class"]["status"],
                         record["class"]["reason"]])
    atomic_write(out / "grades.csv", text.getvalue())


def _histograms(path, records):
    """``points.png``: one histogram per problem and one of the totals."""
    from matplotlib.figure import Figure          # no pyplot: no backend, no display
    panels = [(p, m) for p, m in POINTS.items()] + [("total", sum(POINTS.values()))]
    columns = 3
    rows = math.ceil(len(panels) / columns)
    fig = Figure(figsize=(10, 2.6 * rows), layout="constrained")
    axes = fig.subplots(rows, columns, squeeze=False).ravel()
    for ax, (problem, top) in zip(axes, panels):
        values = [r["total"] if problem == "total" else
                  next(p["points"] for p in r["problems"] if p["problem"] == problem)
                  for r in records]
        ax.hist(values, bins=[top * k / 10 for k in range(11)], color="tab:blue",
                edgecolor="white")
        ax.set_xlim(0, top)
        ax.set_title(f"{problem} ({top:g} points)", fontsize=10)
        ax.set_xlabel("points")
        ax.set_ylabel("submissions")
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    fig.suptitle(f"Points per problem, {len(records)} graded submissions")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")


def _cell(text):
    return str(text).replace("|", "\\|").replace("\n", " ")


def write_report(out, subs, records, submissions, hidden):
    """``REPORT.md`` (and ``points.png``): what the class got, and got wrong, on one page."""
    counts = {s: sum(r["class"]["status"] == s for r in records.values()) for s in STATUSES}
    graded = [records[s.id] for s in subs if s.id in records
              and records[s.id]["class"]["status"] != GRADER_ERROR]
    totals = sorted(r["total"] for r in graded)
    lines = [f"# Class grade: {Path(submissions).name}", "",
             f"{len(records)} submissions: " + ", ".join(f"{n} {s}" for s, n in counts.items()
                                                          if n) + ".",
             ("Hidden tests on: public and hidden tests, " if hidden else
              "Public tests only (no --hidden), scaled to ") + f"{sum(POINTS.values())} points."]
    if totals:
        median = (totals[(len(totals) - 1) // 2] + totals[len(totals) // 2]) / 2
        lines.append(f"Total: mean {sum(totals) / len(totals):.1f}, median {median:g}, "
                     f"lowest {totals[0]:g}, highest {totals[-1]:g} (over {len(totals)} "
                     "submissions with a grade).")
        _histograms(out / "points.png", graded)
        lines += ["", "![points per problem: a histogram each](points.png)", "",
                  "| problem | points | mean | full marks | zero |", "|---|---|---|---|---|"]
        for problem, top in POINTS.items():
            values = [next(p["points"] for p in r["problems"] if p["problem"] == problem)
                      for r in graded]
            lines.append(f"| {problem} | {top:g} | {sum(values) / len(values):.1f} | "
                         f"{sum(v >= top - 1e-9 for v in values)} | "
                         f"{sum(v <= 1e-9 for v in values)} |")
    failed = {}                                  # nodeid -> [count, problem, first message]
    for record in graded:
        for test in record["tests"]:
            if test["outcome"] == "failed":
                entry = failed.setdefault(test["nodeid"], [0, test["problem"], test["reason"]])
                entry[0] += 1
    top_failed = sorted(failed.items(), key=lambda kv: (-kv[1][0], kv[0]))[:15]
    lines += ["", "## The tests failed most often", ""]
    if top_failed:
        lines += [f"Out of {len(graded)} submissions with a grade; the message is the first "
                  "failing submission's (in id order).", "",
                  "| test | problem | failed | first failure message |", "|---|---|---|---|"]
        lines += [f"| `{_cell(nodeid)}` | {problem} | {count} | {_cell(message)} |"
                  for nodeid, (count, problem, message) in top_failed]
    else:
        lines.append("No graded test failed.")
    lines += ["", "## Submissions not fully graded", ""]
    bad = [s for s in subs if s.id in records and records[s.id]["class"]["status"] != GRADED]
    if bad:
        lines += ["| id | name | status | reason |", "|---|---|---|---|"]
        lines += [f"| {s.id} | {_cell(s.who)} | {records[s.id]['class']['status']} | "
                  f"{_cell(records[s.id]['class']['reason'])} |" for s in bad]
    else:
        lines.append("Every submission was graded.")
    atomic_write(out / "REPORT.md", "\n".join(lines) + "\n")


# ---------------------------------------------------------------- the class
def cached_record(path, key):
    """The stored record at ``path`` if it holds a grade for this content hash."""
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
        info = record["class"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if info.get("key") != key or info.get("status") not in STATUSES \
            or info["status"] == GRADER_ERROR:          # an error is retried, never kept
        return None
    return record


def _progress(done, count, sub, record):
    info = record["class"]
    total = "" if record["total"] is None else f" {record['total']:g} / {sum(POINTS.values())}"
    who = f" ({sub.who})" if sub.who else ""
    reason = f": {info['reason']}" if info["reason"] else ""
    print(f"[{done}/{count}] {sub.id}{who}: {info['status']}{total} "
          f"({info['seconds']:.0f} s){reason}", flush=True)


def grade_class(submissions, out, workers=None, hidden=None, force=False, user=None,
                as_root=False, time_limit=DEFAULT_TIME_LIMIT, test_time_limit=None,
                fork_server=True, unisolated=False):
    """Grade every submission under ``submissions`` into ``out``; returns the records by id."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ClassError(f"--out {out} is not a directory")
    subs = discover(submissions, out)
    if hidden is not None:
        hidden = Path(hidden).resolve()
        if not hidden.is_dir() or not any(hidden.glob("test_*.py")):
            raise ClassError(f"{hidden} holds no hidden tests (test_*.py)")
    if hasattr(grade, "resolve_user"):
        grade.resolve_user(user, as_root)                  # refuse a bad --user up front
    out.mkdir(parents=True, exist_ok=True)
    (out / WORK).mkdir(exist_ok=True)
    for stale in out.glob("*/.results.json.*"):            # a write cut by a kill
        stale.unlink(missing_ok=True)
    options = {"hidden": str(hidden) if hidden else None, "user": user, "as_root": as_root,
               "unisolated": unisolated, "time_limit": time_limit,
               "test_time_limit": test_time_limit}
    grade_options(options)                                  # refuse what the grader lacks
    key = options["key"] = grader_key(hidden, {k: v for k, v in options.items()
                                               if k != "hidden"})
    records, todo = {}, []
    for sub in subs:
        inspection = inspect(sub, key)
        record = None if force else cached_record(out / sub.id / RESULTS, inspection.key)
        if record is not None:
            records[sub.id] = record
        elif sub.path is None or inspection.error:         # nothing to run: decided here
            records[sub.id] = grade_one(sub, inspection, options)
            store_record(out / sub.id / RESULTS, records[sub.id])
        else:
            todo.append((sub, inspection))
    print(f"class: {len(subs)} submissions, {len(subs) - len(todo)} already graded, "
          f"{len(todo)} to grade on {min(workers, len(todo)) if todo else 0} workers",
          flush=True)
    write_grades(out, subs, records)
    by_id = {s.id: s for s in subs}
    if todo:
        server = forkserver.ForkServer() if fork_server else None
        pool = Pool(min(workers, len(todo)), out / WORK, server and server.python)
        done_count = len(subs) - len(todo)
        try:
            queue = list(todo)
            while queue or pool.busy():
                for worker in pool.idle():
                    if not queue:
                        break
                    sub, inspection = queue.pop(0)
                    pool.send(worker, {"id": sub.id, "path": str(sub.path) if sub.path else "",
                                       "names": sub.names, "emails": sub.emails,
                                       "sids": sub.sids, "inspection": inspection.__dict__,
                                       "options": options,
                                       "out": str((out / sub.id / RESULTS).resolve())})
                for job, finished in pool.wait():
                    sub = by_id[job["id"]]
                    record = cached_record(out / sub.id / RESULTS, job["inspection"]["key"]) \
                        if finished else None
                    if record is None:
                        record = _read(out / sub.id / RESULTS) if finished else None
                    if record is None:
                        record = record_of(sub, Inspection(**job["inspection"]), GRADER_ERROR,
                                           "the worker grading it ended (killed?)")
                        store_record(out / sub.id / RESULTS, record)
                    records[sub.id] = record
                    done_count += 1
                    _progress(done_count, len(subs), sub, record)
                    write_grades(out, subs, records)
        except BaseException:
            pool.close(terminate=True)
            raise
        else:
            pool.close()
        finally:
            if server is not None:
                server.close()
    write_grades(out, subs, records)
    write_report(out, subs, records, submissions, hidden is not None)
    return subs, records


def store_record(path, record):
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, json.dumps(record, indent=2) + "\n")


def _read(path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _forward_signals():
    def handler(signum, frame):
        raise KeyboardInterrupt(signal.Signals(signum).name)
    for name in ("SIGTERM", "SIGINT", "SIGHUP"):
        signal.signal(getattr(signal, name), handler)


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m aerial_mobility.instructor.grade SUBMISSIONS --class",
        description=__doc__.strip().splitlines()[0])
    parser.add_argument("submissions", help="a Gradescope export or one folder per student")
    parser.add_argument("--class", dest="klass", action="store_true",
                        help="grade every submission under SUBMISSIONS (this command)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="where grades.csv, REPORT.md and DIR/<id>/results.json go")
    parser.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0))
                        if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1,
                        help="submissions graded at once (default: the cores, %(default)s)")
    parser.add_argument("--hidden", nargs="?", const=str(grade.HIDDEN_TESTS), metavar="PATH",
                        help="also run the hidden tests (default folder: %(const)s)")
    parser.add_argument("--force", action="store_true",
                        help="regrade every submission, even those already graded")
    parser.add_argument("--user", help="as root, run the graded tests as this user")
    parser.add_argument("--as-root", action="store_true",
                        help="as root, do not switch user (graded code can write anywhere)")
    parser.add_argument("--unisolated", action="store_true",
                        help="grade without the sandbox where the grader has one and "
                             "cannot isolate (not root)")
    parser.add_argument("--time-limit", type=float, default=DEFAULT_TIME_LIMIT, metavar="S",
                        help="seconds per submission (default %(default)g)")
    parser.add_argument("--test-time-limit", type=float, metavar="S",
                        help="at most S seconds per graded test")
    parser.add_argument("--no-fork-server", dest="fork_server", action="store_false",
                        help="start every Python afresh (slower; see forkserver.py)")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error("argument --workers: must be at least 1")
    if not args.time_limit > 0 or not (args.test_time_limit is None or args.test_time_limit > 0):
        parser.error("--time-limit and --test-time-limit must be positive")
    _forward_signals()
    try:
        subs, records = grade_class(args.submissions, args.out, args.workers, args.hidden,
                                    args.force, args.user, args.as_root, args.time_limit,
                                    args.test_time_limit, args.fork_server, args.unisolated)
    except (ClassError, grade.GradeError) as exc:
        print(f"grade: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"grade: error: {exc.filename or ''}: {exc.strerror}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        name = str(exc) if str(exc) in ("SIGTERM", "SIGINT", "SIGHUP") else "SIGINT"
        print(f"grade: interrupted ({name}): the graded processes were stopped; rerun the "
              "same command to finish the class", file=sys.stderr)
        return 128 + signal.Signals[name].value
    counts = {s: sum(r["class"]["status"] == s for r in records.values()) for s in STATUSES}
    print("class: " + ", ".join(f"{n} {s}" for s, n in counts.items() if n)
          + f"; {Path(args.out) / 'grades.csv'}, {Path(args.out) / 'REPORT.md'}")
    return 1 if counts[GRADER_ERROR] else 0


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:
        sys.exit(worker_main(int(sys.argv[2]), *sys.argv[3:4]))
    sys.exit(main())
