"""Runs in the grader (root or the instructor): no points for no work.

Submissions built from the untouched release with every stub answered trivially (zeros of
the right shape, NaN, the inputs unchanged, ``pytest.skip``): :func:`passes_for_no_work`
grades each and lists the graded tests that pass (there should be none).
"""
import re
import tempfile
from pathlib import Path

from .. import release
from .intake import student_files
from . import grade
from .staging import HIDDEN_TESTS


#: Trivial answers per stub: zeros of the right shape, NaN of that shape, the inputs
#: unchanged (a step that does nothing, a law that returns its first input).
_Z2, _Z4 = "np.zeros(2)", "np.zeros(4)"
TRIVIAL = {
    "Quadrotor_2D.dynamics": {"zeros": "self.p = self.v = self.u = np.zeros(2); self.theta = self.omega = 0.0",
                              "nan": "self.p = self.v = self.u = np.full(2, np.nan); self.theta = self.omega = np.nan",
                              "unchanged": "pass"},
    "Quadrotor_2D.cascaded_control": {"zeros": f"return {_Z2}", "nan": "return np.full(2, np.nan)",
                                      "unchanged": "return np.asarray(p_d, float)"},
    "Quadrotor_2D.linear_control": {"zeros": f"return {_Z2}", "nan": "return np.full(2, np.nan)",
                                    "unchanged": "return np.asarray(p_d, float)"},
    "lqr_hover_model": {"zeros": "return np.zeros((6, 6)), np.zeros((6, 2))",
                        "nan": "return np.full((6, 6), np.nan), np.full((6, 2), np.nan)",
                        "unchanged": "return np.eye(6) * g, np.ones((6, 2))"},
    "Figure8.update": {"zeros": "z = np.zeros(np.shape(t) + (2,)); return Reference(z, z, z, z, z)",
                       "nan": "z = np.full(np.shape(t) + (2,), np.nan); return Reference(z, z, z, z, z)",
                       "unchanged": "z = np.stack([t, t], -1) * 1.0; return Reference(z, z, z, z, z)"},
    "Spiral.update": {"zeros": "z = np.zeros(np.shape(t) + (3,)); return Reference(z, z, z, z, z, yaw=self.yaw)",
                      "nan": "z = np.full(np.shape(t) + (3,), np.nan); return Reference(z, z, z, z, z, yaw=self.yaw)",
                      "unchanged": "z = np.stack([t, t, t], -1) * 1.0; return Reference(z, z, z, z, z, yaw=self.yaw)"},
    "rest_to_rest_coefficients": {"zeros": "return np.zeros(10)", "nan": "return np.full(10, np.nan)",
                                  "unchanged": "return np.arange(10.0)"},
    "flatness_2d": {"zeros": "z = np.zeros(np.shape(a)[:-1]); return z, z, z",
                    "nan": "z = np.full(np.shape(a)[:-1], np.nan); return z, z, z",
                    "unchanged": "return np.asarray(a, float)[..., 0], np.asarray(j, float)[..., 0], np.asarray(s, float)[..., 0]"},
    "Quadrotor.dynamics": {"zeros": "self.p = self.v = self.omega = np.zeros(3); self.u = np.zeros(4)",
                           "nan": "self.p = self.v = self.omega = np.full(3, np.nan); self.u = np.full(4, np.nan)",
                           "unchanged": "pass"},
    "Quadrotor.cascaded_control": {"zeros": f"return {_Z4}", "nan": "return np.full(4, np.nan)",
                                   "unchanged": "return np.concatenate([np.asarray(p_d, float), [yaw_d]])"},
    "Quadrotor._integral_update": {"zeros": "self.d_hat = np.zeros(3)", "nan": "self.d_hat = np.full(3, np.nan)",
                                   "unchanged": "pass"},
    "Quadrotor._l1_update": {"zeros": "self.d_hat = np.zeros(3)", "nan": "self.d_hat = np.full(3, np.nan)",
                             "unchanged": "pass"},
    "Quadrotor._l1_predict": {"zeros": "pass", "nan": "self.d_hat = np.full(3, np.nan)", "unchanged": "pass"},
}
TRIVIAL_KINDS = ("zeros", "nan", "unchanged", "skip")
_STUB_LINE = re.compile(
    r"^(?P<indent>[ \t]*)raise NotImplementedError\('Problem [AB]-\d(?: \([^)]+\))?: complete "
    r"(?P<name>[\w.]+)'\)$", re.M)


def trivial_submission(kind, out):
    """The release with every stub replaced by the trivial answer ``kind`` (a submission)."""
    release.write_release(out)
    for rel in student_files():
        path = out / rel
        text = path.read_text()

        def replace(match):
            indent, name = match.group("indent"), match.group("name")
            if kind == "skip":
                code = "import pytest; pytest.skip('not done')"
            else:
                code = TRIVIAL[name][kind]
            return indent + code
        path.write_text(_STUB_LINE.sub(replace, text))
    return out


def passes_for_no_work(kinds=TRIVIAL_KINDS, hidden=HIDDEN_TESTS, **options):
    """``{kind: [graded tests that pass for that trivial answer]}`` (each kind one grade)."""
    found = {}
    for kind in kinds:
        with tempfile.TemporaryDirectory(prefix="am_no_work_") as tmp:
            result = grade(trivial_submission(kind, Path(tmp) / kind), hidden, **options)
        found[kind] = sorted(t.nodeid for t in result.tests if t.outcome == "passed")
    return found
