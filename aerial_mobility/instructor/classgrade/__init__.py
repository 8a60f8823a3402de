"""Runs in the grader (root or the instructor): grade a whole class.

    python -m aerial_mobility.instructor.grade SUBMISSIONS --class --out DIR [...]

Every submission in parallel (:mod:`.pool`, with :mod:`.forkserver` sharing the imports),
one submission's job (:mod:`.job`), the stored grades a rerun keeps (:mod:`.cache`), the
gradebook (:mod:`.gradebook`), the report and progress lines (:mod:`.report`), student
text as data (:mod:`.text`), the submissions (:mod:`.submissions`, the Gradescope metadata
through ``gradescope.export``), the class (:mod:`.run`) and its command line (:mod:`.cli`).
Nothing is imported here: the workers run ``python -m ...classgrade.pool``.
"""


def main(argv=None):
    """``grade SUBMISSIONS --class ...``: the class's own parser, then :func:`cli.main`."""
    import sys
    from . import cli
    argv = sys.argv[1:] if argv is None else list(argv)
    return cli.main(cli.parser().parse_args(argv))
