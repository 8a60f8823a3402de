"""Runs in the grader (root or the instructor): a grade as Gradescope's ``results.json``.

Gradescope reads ``/autograder/results/results.json``: the total ``score`` and ``tests``, a
list of ``{name, score, max_score, output, visibility}``; hidden tests are shown after the
due date. (Reading a Gradescope export of a whole class: :mod:`.export`.)
"""
from ...problems import POINTS, PUBLIC_POINTS


def as_gradescope(result):
    """Gradescope's results.json: one entry per test, hidden tests shown after the due date."""
    tests = []
    for t in sorted(result.tests, key=lambda t: (list(POINTS).index(t.problem), t.nodeid)):
        scale = POINTS[t.problem] / (POINTS[t.problem] if result.hidden
                                     else PUBLIC_POINTS[t.problem])
        entry = {"name": f"{t.problem}: {t.nodeid}", "max_score": round(t.weight * scale, 4),
                 "score": round(t.weight * scale, 4) if t.outcome == "passed" else 0.0,
                 "output": t.reason or t.outcome,
                 "visibility": "after_due_date" if t.hidden else "visible"}
        if t.outcome == "skipped":
            entry["max_score"] = 0.0
            entry["output"] = "skipped: " + t.reason
        tests.append(entry)
    return {"score": result.total, "tests": tests,
            "output": "\n".join(result.notes) if result.notes else ""}
