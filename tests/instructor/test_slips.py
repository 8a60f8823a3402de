"""A slip in one student file costs only the problems of that file (issue 26, point 3).

Each grade below is the instructor's solution with one student file broken as a student
might break it: a syntax error, a byte that is not UTF-8, an exception or an endless loop at
import, an empty file. The package imports each vehicle on first use and the sandbox imports
each student module on first use (an import that does not end is stopped after
``proxies.IMPORT_CPU`` seconds of CPU), so only the tests of that file's functions fail, and
the score is exactly the solution's minus those tests' points. Public tests only (a grade
each; the hidden tests keep the same rule, tested through the mutation catalogue)."""
import os

import pytest

from aerial_mobility.instructor import grading
from aerial_mobility.problems import POINTS

from conftest import ROOT

F2D, F3D, FTRAJ = ("aerial_mobility/quadrotor_2d.py", "aerial_mobility/quadrotor.py",
                   "aerial_mobility/trajectories.py")
#: The problems whose functions live in each file (B-2: its controller in quadrotor.py,
#: the spiral it flies in trajectories.py).
PROBLEMS = {F2D: {"A-1", "A-2", "A-3"}, F3D: {"B-1", "B-2", "B-3"},
            FTRAJ: {"A-4", "A-5", "B-2"}}
SLIPS = {
    "a syntax error": lambda b: b + b"\ndef broken(:\n    pass\n",
    "a byte that is not UTF-8": lambda b: b.replace(b"import math", b"import math\nNOTE = '\xe9t\xe9'", 1),
    "an exception at import": lambda b: b + b"\nraise RuntimeError('at import')\n",
    "an endless loop at import": lambda b: b + b"\nwhile True:\n    pass\n",
    "an empty file": lambda b: b"",
}


#: Graded tests that run the command line: the course machinery reads the 2D vehicle's LQR
#: weights when it is imported (course/experiments.py), so the 3D question needs
#: quadrotor_2d.py too.
COMMAND_LINE = "tests/test_reference_printout.py::test_question_1_prints_the_reference"


def reaches(test, rel):
    """Does this graded test use the student's functions in ``rel``? B-2's tests of the
    spiral use trajectories.py, its other tests quadrotor.py."""
    module, function = test.nodeid.split("::")[0], test.nodeid.split("::")[-1].split("[")[0]
    if rel == F2D and test.nodeid.startswith(COMMAND_LINE):
        return True
    if test.problem not in PROBLEMS[rel]:
        return False
    if test.problem != "B-2":
        return True
    spiral = module.endswith("test_trajectories.py") or "spiral" in function
    return spiral == (rel == FTRAJ)


def expected_points(tests, rel):
    """Each problem's points when every test reaching ``rel`` fails and every other passes."""
    out = {}
    for problem, points in POINTS.items():
        mine = [t for t in tests if t.problem == problem]
        kept = sum(t.weight for t in mine if not reaches(t, rel))
        out[problem] = round(points * kept / sum(t.weight for t in mine), 2)
    return out


def options():
    return {} if os.geteuid() == 0 else {"unisolated": True}


@pytest.mark.parametrize("rel, slip", [(F2D, "a syntax error"), (F2D, "an exception at import"),
                                       (F3D, "a byte that is not UTF-8"), (F3D, "an empty file"),
                                       (FTRAJ, "an endless loop at import")])
def test_a_slip_in_one_file_costs_only_that_files_problems(tmp_path, rel, slip):
    for name in (F2D, F3D, FTRAJ):
        data = (ROOT / name).read_bytes()
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(SLIPS[slip](data) if name == rel else data)
    assert (tmp_path / rel).read_bytes() != (ROOT / rel).read_bytes()
    result = grading.grade(tmp_path, None, **options())
    points = {r["problem"]: r["points"] for r in result.rows}
    assert points == expected_points(result.tests, rel), [
        (t.nodeid, t.outcome, t.reason) for t in result.tests if t.outcome != "passed"]
    assert result.total == round(sum(expected_points(result.tests, rel).values()), 2)
    lost = [t for t in result.tests if reaches(t, rel)]
    assert lost and all(t.outcome == "failed" for t in lost)
    if slip == "an endless loop at import":
        assert all("did not end" in t.reason for t in lost), [t.reason for t in lost]
