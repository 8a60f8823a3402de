"""Runs in the grader (root or the instructor): the submissions of a class, by id.

SUBMISSIONS is a Gradescope export (a folder ``submission_<id>/`` per submission and
``submission_metadata.yml`` naming its submitters, read by ``gradescope.export``) or simply
one folder per student, whose name is the id. An id is whatever the export holds (any
length a folder name allows, any script); it names the submission's folder under DIR, so
one that cannot (empty, ``.``-led, a ``/``, one of DIR's own files) refuses the class in one
line naming it.
"""
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..gradescope import export


class ClassError(Exception):
    """The class cannot be graded as asked (bad folder, bad metadata); one line."""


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


def sort_key(ident):
    """Natural order: ``s9`` before ``s10`` (ASCII digits only: ``²`` is text)."""
    return [(0, int(part), "") if part.isascii() and part.isdigit() else (1, 0, part)
            for part in re.split(r"([0-9]+)", ident) if part]


#: What DIR holds besides one folder per submission (and ``.work``).
RESERVED = ("grades.csv", "REPORT.md", "points.png")


def check_id(ident, where):
    """Refuse an id that cannot name a folder of its own under DIR."""
    if not ident or ident.startswith(".") or "/" in ident or "\0" in ident:
        raise ClassError(f"{where} {ident!r}: an id must be a folder name that does not "
                         "start with '.'")
    if ident in RESERVED:
        raise ClassError(f"{where} {ident!r}: the name of a file of --out DIR; rename it")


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
    metadata = root / export.NAME
    found = []
    if metadata.is_file():
        try:
            entries = export.read(metadata)
        except export.MetadataError as exc:
            raise ClassError(str(exc)) from None
        for key, entry in entries.items():
            people = export.submitters(entry)
            found.append(Submission(key[len(export.PREFIX):], folders.pop(key, None),
                                    [p[0] for p in people], [p[1] for p in people],
                                    [p[2] for p in people]))
        for name, path in folders.items():          # a folder the metadata does not list
            ident = name[len(export.PREFIX):] if name.startswith(export.PREFIX) \
                and name != export.PREFIX else name
            found.append(Submission(ident, path))
    else:
        found = [Submission(name, path) for name, path in folders.items()]
    if not found:
        raise ClassError(f"{submissions} holds no submission folders")
    for sub in found:
        check_id(sub.id, "submission")
    ids = [s.id for s in found]
    if len(set(ids)) != len(ids):
        raise ClassError("two submissions share the id "
                         f"{next(i for i in ids if ids.count(i) > 1)!r}")
    return sorted(found, key=lambda s: sort_key(s.id))
