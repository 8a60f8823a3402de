"""Runs in the grader (root or the instructor): ``REPORT.md``, ``points.png``, progress lines.

What the class got, and got wrong, on one page: points per problem (a histogram each), the
tests failed most often, the submissions not fully graded. Every string a student supplied
(names, ids, reasons, failure messages) goes through :func:`text.markdown`: no HTML,
no link, no heading, no control character. A test's failure message is the one most of
its failing submissions share, said with how many share it and whose it is (a student's
own exception text can never stand as the class's message unattributed). Progress lines
go through :func:`text.terminal`.
"""
import math
from collections import Counter
from pathlib import Path

from ...course.files import atomic_path, atomic_write
from ...problems import POINTS
from .job import GRADED, GRADER_ERROR, STATUSES
from .text import markdown, terminal

MOST_FAILED = 15                   # tests listed
MESSAGE_CHARS = 300                # of one failure message in the table


def _problem_points(record, problem):
    return next(p["points"] for p in record["problems"] if p["problem"] == problem)


def histograms(path, records):
    """``points.png``: one histogram per problem and one of the totals."""
    from matplotlib.figure import Figure          # no pyplot: no backend, no display
    panels = list(POINTS.items()) + [("total", sum(POINTS.values()))]
    columns = 3
    rows = math.ceil(len(panels) / columns)
    fig = Figure(figsize=(10, 2.6 * rows), layout="constrained")
    axes = fig.subplots(rows, columns, squeeze=False).ravel()
    for ax, (problem, top) in zip(axes, panels):
        values = [r["total"] if problem == "total" else _problem_points(r, problem)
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


def _short(message):
    message = " ".join(str(message).split())
    return message if len(message) <= MESSAGE_CHARS else message[:MESSAGE_CHARS - 1] + "…"


def most_failed(subs, records):
    """``[(nodeid, problem, failed, message, sharing, first id)]``, most failed first: the
    message most of the failing submissions share (the earliest in id order on a tie), how
    many share it and the first submission (by id) that gave it."""
    failed = {}                                   # nodeid -> (problem, [(id, message)])
    for sub in subs:
        record = records.get(sub.id)
        if record is None or record["class"]["status"] == GRADER_ERROR:
            continue
        for test in record["tests"]:
            if test["outcome"] == "failed":
                failed.setdefault(test["nodeid"], (test["problem"], []))[1].append(
                    (sub.id, _short(test["reason"])))
    out = []
    for nodeid, (problem, seen) in failed.items():
        counts = Counter(m for _, m in seen)
        message = max(counts, key=lambda m: (counts[m], -next(
            k for k, (_, other) in enumerate(seen) if other == m)))
        first = next(i for i, m in seen if m == message)
        out.append((nodeid, problem, len(seen), message, counts[message], first))
    return sorted(out, key=lambda row: (-row[2], row[0]))[:MOST_FAILED]


def write_report(out, subs, records, submissions, hidden):
    """``REPORT.md`` (and ``points.png``): what the class got, and got wrong, on one page."""
    counts = {s: sum(r["class"]["status"] == s for r in records.values()) for s in STATUSES}
    graded = [records[s.id] for s in subs if s.id in records
              and records[s.id]["class"]["status"] != GRADER_ERROR]
    totals = sorted(r["total"] for r in graded)
    lines = [f"# Class grade: {markdown(Path(submissions).name)}", "",
             f"{len(records)} submissions: " + ", ".join(f"{n} {s}" for s, n in counts.items()
                                                          if n) + ".",
             ("Hidden tests on: public and hidden tests, " if hidden else
              "Public tests only (no --hidden), scaled to ") + f"{sum(POINTS.values())} points."]
    if totals:
        median = (totals[(len(totals) - 1) // 2] + totals[len(totals) // 2]) / 2
        lines.append(f"Total: mean {sum(totals) / len(totals):.1f}, median {median:g}, "
                     f"lowest {totals[0]:g}, highest {totals[-1]:g} (over {len(totals)} "
                     "submissions with a grade).")
        histograms(out / "points.png", graded)
        lines += ["", "![points per problem: a histogram each](points.png)", "",
                  "| problem | points | mean | full marks | zero |", "|---|---|---|---|---|"]
        for problem, top in POINTS.items():
            values = [_problem_points(r, problem) for r in graded]
            lines.append(f"| {problem} | {top:g} | {sum(values) / len(values):.1f} | "
                         f"{sum(v >= top - 1e-9 for v in values)} | "
                         f"{sum(v <= 1e-9 for v in values)} |")
    rows = most_failed(subs, records)
    lines += ["", "## The tests failed most often", ""]
    if rows:
        lines += [f"Out of {len(graded)} submissions with a grade. The message is the one "
                  "most of a test's failing submissions share: the column after it says how "
                  "many share it and the first of them (by id).", "",
                  "| test | problem | failed | most common failure message | given by |",
                  "|---|---|---|---|---|"]
        for nodeid, problem, count, message, sharing, first in rows:
            given = (f"{sharing} of {count}, the first {markdown(first)}" if sharing > 1
                     else f"submission {markdown(first)} only")
            lines.append(f"| {markdown(nodeid)} | {problem} | {count} | {markdown(message)} "
                         f"| {given} |")
    else:
        lines.append("No graded test failed.")
    lines += ["", "## Submissions not fully graded", ""]
    bad = [s for s in subs if s.id in records and records[s.id]["class"]["status"] != GRADED]
    if bad:
        lines += ["| id | name | status | reason |", "|---|---|---|---|"]
        lines += [f"| {markdown(s.id)} | {markdown(s.who)} | {records[s.id]['class']['status']}"
                  f" | {markdown(records[s.id]['class']['reason'])} |" for s in bad]
    else:
        lines.append("Every submission was graded.")
    atomic_write(out / "REPORT.md", "\n".join(lines) + "\n")


def progress(done, count, sub, record):
    """One line per finished submission, every student-supplied string escaped."""
    info = record["class"]
    total = "" if record["total"] is None else f" {record['total']:g} / {sum(POINTS.values())}"
    who = f" ({terminal(sub.who)})" if sub.who else ""
    reason = f": {terminal(info['reason'])}" if info["reason"] else ""
    print(f"[{done}/{count}] {terminal(sub.id)}{who}: {info['status']}{total} "
          f"({info['seconds']:.0f} s){reason}", flush=True)
