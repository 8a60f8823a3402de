"""Runs in the grader and the instructor's shell: every Gradescope format in one place.

The autograder bundle (:mod:`.bundle`), a grade as ``results.json`` (:mod:`.results`), a
class's export (:mod:`.export`).

    python -m aerial_mobility.instructor.gradescope BUNDLE.zip
"""
