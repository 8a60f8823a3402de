"""The assignment's problems and their points: the one list (it ships with the release).

The tests' markers (``tests/conftest.py``: ``@pytest.mark.A2(weight=...)``), the student's
``check`` and the grader all take the problems from here. Standard library only, and nothing
of the package: conftest loads this file by its path (importing the package would import
the student's files).
"""
POINTS = {"A-1": 10, "A-2": 10, "A-3": 10, "A-4": 10, "A-5": 10,
          "B-1": 15, "B-2": 20, "B-3": 15}
#: Points carried by the public tests (the student release's); the hidden tests carry the rest.
PUBLIC_POINTS = {"A-1": 3, "A-2": 3, "A-3": 3, "A-4": 3, "A-5": 3,
                 "B-1": 4.5, "B-2": 6, "B-3": 4.5}
PROBLEMS = tuple(POINTS)


def marker(problem):
    """The pytest marker of a problem: 'A2' for 'A-2'."""
    return problem.replace("-", "")
