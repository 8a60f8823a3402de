"""Runs in the grader (root or the instructor): ``grades.csv``, the class's gradebook.

One row per submission finished so far, in the order of the submissions (by id): id, name,
email, sid, the points of each problem, total, status, reason. Every field is data, never a
formula (:func:`text.csv_cell`: OWASP's leading ``'``), and a field holding a line ending
is quoted, so ``csv.reader`` reads exactly one row per submission back.
"""
import csv
import io

from ...course.files import atomic_write
from ...problems import POINTS
from .job import GRADER_ERROR
from .text import csv_cell

HEADER = ["id", "name", "email", "sid", *POINTS, "total", "status", "reason"]


def number(value):
    if value is None:
        return ""
    return f"{round(float(value), 2):.2f}".rstrip("0").rstrip(".")


def rows(subs, records):
    """The gradebook's rows (as written, neutralised), header first."""
    out = [HEADER]
    for sub in subs:
        record = records.get(sub.id)
        if record is None:
            continue
        points = {p["problem"]: p["points"] for p in record["problems"]}
        error = record["class"]["status"] == GRADER_ERROR
        out.append([csv_cell(v) for v in (
            sub.id, sub.who, "; ".join(sub.emails), "; ".join(sub.sids),
            *["" if error else number(points.get(p)) for p in POINTS],
            "" if error else number(record["total"]), record["class"]["status"],
            record["class"]["reason"])])
    return out


def write_grades(out, subs, records):
    """``out/grades.csv`` of the submissions finished so far, in the order of ``subs``."""
    text = io.StringIO()
    csv.writer(text, lineterminator="\r\n").writerows(rows(subs, records))
    atomic_write(out / "grades.csv", text.getvalue())
