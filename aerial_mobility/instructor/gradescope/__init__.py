"""Every Gradescope format in one place: the autograder bundle (:mod:`.bundle`), a grade as
``results.json`` (:mod:`.results`), a class's export (:mod:`.export`).

    python -m aerial_mobility.instructor.gradescope BUNDLE.zip
"""
