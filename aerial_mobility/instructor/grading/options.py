"""Runs in the grader (root or the instructor): what one grade is asked, and how it refuses.

One typed configuration handed from stage to stage (intake, staging, run, results) instead
of loose arguments and environment variables; each field has its default and its meaning.
"""
import dataclasses
from pathlib import Path
from typing import Optional

from ..sandbox.config import DEFAULT_TIME_LIMIT


class GradeError(Exception):
    """The grade cannot be given (bad submission path, tests not runnable, tampering); the
    message is one line."""


@dataclasses.dataclass(frozen=True)
class GradeOptions:
    #: The hidden tests' folder (its test_*.py run too, with the reference), or None.
    hidden: Optional[Path] = None
    #: Not root: let the student's code run as the grader's own user (said in the notes).
    unisolated: bool = False
    #: Seconds for the whole grade (the graded pytest is stopped then).
    time_limit: float = DEFAULT_TIME_LIMIT
    #: At most this many seconds per graded test (None: each test's own limit).
    test_time_limit: Optional[float] = None
    #: Keep the grade's folder (debugging the grader; printed on stderr).
    keep: bool = False
    #: In a class: ``sys.executable`` is the class's fork server's client
    #: (:mod:`..classgrade.forkserver`), through which the sandbox's workers start too.
    served: bool = False

    def __post_init__(self):
        if not self.time_limit > 0 or not (self.test_time_limit is None
                                           or self.test_time_limit > 0):
            raise GradeError("--time-limit and --test-time-limit must be positive")
        if self.hidden is not None:
            hidden = Path(self.hidden).resolve()
            if not hidden.is_dir() or not any(hidden.glob("test_*.py")):
                raise GradeError(f"{hidden} holds no hidden tests (test_*.py)")
            object.__setattr__(self, "hidden", hidden)
