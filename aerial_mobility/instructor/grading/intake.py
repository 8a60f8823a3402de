"""Runs in the grader (root or the instructor): the intake of a submission.

Only the files that hold the student's functions are taken, each a regular file (never
through a symbolic link; a FIFO, device or directory named like one is refused in one line),
at most :data:`.sandbox.config.MAX_FILE` bytes. They are read as data: nothing of the
submission runs here.
"""
import os
import stat
from pathlib import Path

from .. import release
from ..sandbox.config import MAX_FILE
from .options import GradeError

ROOT = release.ROOT


def student_files(root=ROOT):
    """The files of the student's functions (those with solution blocks), relative paths."""
    return sorted({b.path for b in release.all_blocks(root)})


def _refuse_special(path, submission):
    """A symlink, device, FIFO or directory where a file should be: one line naming it."""
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return False
    kind = ("a symbolic link" if stat.S_ISLNK(info.st_mode) else "a directory"
            if stat.S_ISDIR(info.st_mode) else None if stat.S_ISREG(info.st_mode)
            else "a device, FIFO or socket")
    if kind:
        raise GradeError(f"{path.relative_to(submission)} in the submission is {kind}, not "
                         "a regular file: refused")
    return True


def find_submitted(submission, rel):
    """The submitted file for ``rel`` ('aerial_mobility/quadrotor.py'), or None.

    Looks for SUBMISSION/rel, then for one file of that name (under an 'aerial_mobility'
    folder or anywhere) in the upload, as Gradescope keeps a student's folders. Symbolic
    links are never followed: one named like a student file (or its folder) is refused.
    """
    direct = submission / rel
    for parent in list(reversed(Path(rel).parents))[1:]:
        if (submission / parent).is_symlink():
            raise GradeError(f"{parent} in the submission is a symbolic link, not a "
                             "directory: refused")
    if _refuse_special(direct, submission):
        return direct
    name = Path(rel).name
    candidates = []
    for folder, dirs, files in os.walk(submission, followlinks=False):
        here = Path(folder)
        skip = {"__pycache__", release.INSTRUCTOR_DIR, ".git"}
        if here == submission:
            skip.add("tests")
        for d in dirs:
            if d == "aerial_mobility" and (here / d).is_symlink():
                raise GradeError(f"{(here / d).relative_to(submission)} in the submission is "
                                 "a symbolic link, not a directory: refused")
        dirs[:] = [d for d in dirs if d not in skip and not (here / d).is_symlink()]
        if name in files or name in dirs:
            if _refuse_special(here / name, submission):
                candidates.append(here / name)
    candidates.sort()
    in_package = [p for p in candidates if p.parent.name == "aerial_mobility"]
    for group in (in_package, candidates):
        if len(group) == 1:
            return group[0]
        if len(group) > 1:
            raise GradeError(f"{submission} holds {len(group)} files named {name} "
                             f"({', '.join(str(p.relative_to(submission)) for p in group[:3])})"
                             "; submit one")
    return None


def read_submitted(path, submission):
    """The bytes of one submitted file: a regular file (never through a link), size-limited."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError as exc:
        raise GradeError(f"{path.relative_to(submission)} in the submission cannot be read "
                         f"({exc.strerror}): refused") from None
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
            raise GradeError(f"{path.relative_to(submission)} in the submission is not a "
                             "regular file: refused")
        data = f.read(MAX_FILE + 1)
    if len(data) > MAX_FILE:
        raise GradeError(f"{path.relative_to(submission)} in the submission is larger than "
                         f"{MAX_FILE // 1024} KiB: refused")
    return data


def submitted_texts(submission):
    """``({rel: bytes}, notes)``: the student's files found in ``submission``."""
    texts, notes = {}, []
    for rel in student_files():
        found = find_submitted(submission, rel)
        if found is None:
            notes.append(f"{rel} not found in the submission: its problems are graded as "
                         "not implemented")
            continue
        texts[rel] = read_submitted(found, submission)
    return texts, notes
