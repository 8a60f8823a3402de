"""Runs in the grader (root or the instructor): which stored grades a rerun may keep.

A submission's **key** is a SHA-256 of its student files (``job.inspect``) and of
:func:`grader_key`: every file of the grader's tree that decides a grade (the package:
the grader, the reference, the hidden tests; the tests with their data, ``*.npz`` and
``stubs.json``; the scripts and ``pyproject.toml``), the hidden tests' folder, the options
and the versions of Python and of the packages the tests use. A rerun keeps a stored
``results.json`` only if (:func:`cached_record`):

- its key is this key, its id this submission's, its status a grade (an error is retried);
- its points are what its tests score: the total and each problem's points recomputed from
  the tests' weights and outcomes, as the grade scores them;
- it carries an HMAC-SHA256 of its content under the class's **secret**, a random key kept
  outside DIR (:func:`secret_path`: ``$XDG_CONFIG_HOME/aerial_mobility/classgrade.key``,
  by default under the invoking user's ``~/.config``, 0600, made on first use; or
  ``--secret-file``). DIR is the folder that gets shared, copied, zipped and handed to
  teaching assistants; the secret stays with the account that grades, so a record edited
  or written in DIR (or a DIR from elsewhere) is regraded, not believed.
"""
import hashlib
import hmac
import importlib.metadata
import json
import os
import secrets
import sys
from pathlib import Path

from ...course.files import atomic_write
from . import job
from .submissions import ClassError

ROOT = job.grading.ROOT
#: The packages whose versions decide a grade (the tests' numbers and the machinery).
VERSIONS = ("numpy", "scipy", "control", "matplotlib", "pytest", "hypothesis")
SECRET_BYTES = 32
SIGNATURE = "signature"


# ---------------------------------------------------------------- the key
def _files(top, skip=()):
    return sorted(p for p in Path(top).rglob("*") if p.is_file() and "__pycache__" not in p.parts
                  and p.suffix != ".pyc" and not any(s in p.relative_to(top).parts
                                                     for s in skip))


def _hash_tree(digest, root, paths):
    for path in paths:
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(hashlib.sha256(path.read_bytes()).digest())


def grader_key(hidden, options):
    """What every grade of this class depends on besides the student's files."""
    digest = hashlib.sha256()
    files = _files(ROOT / "aerial_mobility")
    files += _files(ROOT / "tests", skip=(job.grading.release.INSTRUCTOR_DIR,))
    files += [ROOT / n for n in ("2d.py", "quadrotor.py", "pyproject.toml")]
    _hash_tree(digest, ROOT, files)
    if hidden is not None:
        digest.update(b"hidden\0")
        _hash_tree(digest, Path(hidden), _files(hidden))
    versions = {name: importlib.metadata.version(name) for name in VERSIONS}
    digest.update(json.dumps([sys.version, versions, hidden is not None, options],
                             sort_keys=True).encode())
    return digest.hexdigest()


# ---------------------------------------------------------------- the secret
def secret_path(option=None):
    """``option``, or the invoking user's ``$XDG_CONFIG_HOME/aerial_mobility/classgrade.key``."""
    if option:
        return Path(option).expanduser().absolute()
    config = os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config"
    return Path(config).absolute() / "aerial_mobility" / "classgrade.key"


def load_secret(path, out=None, create=True):
    """The secret's bytes (made, 0600, if absent and ``create``); refused inside ``out``."""
    path = Path(path)
    if out is not None:
        top = Path(out).resolve()
        where = path.parent.resolve() / path.name
        if where == top or top in where.parents:
            raise ClassError(f"--secret-file {path} is inside --out {out}: keep the secret "
                             "outside the folder of results")
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except FileNotFoundError:
        if not create:
            raise ClassError(f"the class's secret {path} is gone") from None
        try:
            path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
        except FileExistsError:
            return load_secret(path, out, create=False)      # another class made it first
        except OSError as exc:
            raise ClassError(f"the class's secret {path} cannot be made ({exc.strerror})") \
                from None
        with os.fdopen(fd, "wb") as f:
            f.write(secrets.token_bytes(SECRET_BYTES))
        return load_secret(path, out, create=False)
    except OSError as exc:
        raise ClassError(f"the class's secret {path} cannot be read ({exc.strerror})") \
            from None
    with os.fdopen(fd, "rb") as f:
        data = f.read(4096)
    if len(data) < 16:
        raise ClassError(f"the class's secret {path} is shorter than 16 bytes")
    return data


# ---------------------------------------------------------------- records
def _mac(record, secret):
    body = {k: v for k, v in record.items() if k != SIGNATURE}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return "hmac-sha256:" + hmac.new(secret, text.encode(), hashlib.sha256).hexdigest()


def sign(record, secret):
    """``record`` with its HMAC (a new dict)."""
    return {**{k: v for k, v in record.items() if k != SIGNATURE},
            SIGNATURE: _mac(record, secret)}


def store_record(path, record, secret):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, json.dumps(sign(record, secret), indent=2) + "\n")


def read_record(path):
    try:
        record = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def points_hold(record):
    """Are the record's points what its tests score (total = sum over its tests' weights)?"""
    try:
        problems = {p["problem"]: float(p["points"]) for p in record["problems"]}
        total = float(record["total"])
        if record["tests"]:
            hidden = record["hidden"]
            if not isinstance(hidden, bool):
                return False
            scored, scored_total = job.rescore(record["tests"], hidden)
            scored = {p["problem"]: p["points"] for p in scored}
        else:                                # nothing ran (no folder, timed out): zeros
            scored, scored_total = {p: 0.0 for p in job.POINTS}, 0.0
    except (KeyError, TypeError, ValueError, AttributeError, job.grading.GradeError):
        return False
    return set(problems) == set(scored) and abs(total - scored_total) <= 1e-6 \
        and all(abs(problems[p] - scored[p]) <= 1e-6 for p in scored)


def verified_record(path, key, secret, ident=None):
    """The stored record at ``path`` if it is this grade's, signed and scored right."""
    record = read_record(path)
    if record is None or not isinstance(record.get(SIGNATURE), str) \
            or not hmac.compare_digest(record[SIGNATURE], _mac(record, secret)):
        return None
    info = record.get("class")
    if not isinstance(info, dict) or info.get("key") != key \
            or (ident is not None and info.get("id") != ident) \
            or info.get("status") not in job.STATUSES:
        return None
    return record if info["status"] == job.GRADER_ERROR or points_hold(record) else None


def cached_record(path, key, secret, ident=None):
    """The stored record at ``path`` if a rerun may keep it (the rules above), else None:
    a grader error is retried, never kept."""
    record = verified_record(path, key, secret, ident)
    return None if record is None or record["class"]["status"] == job.GRADER_ERROR \
        else record
