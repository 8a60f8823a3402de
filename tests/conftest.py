"""Shared helpers: run the two scripts as a student would (in a scratch directory)."""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_script(script, *args, cwd, timeout=300):
    """Run ``python <script> args`` with ``cwd`` as working directory; stdin closed."""
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    env.pop("DISPLAY", None)
    proc = subprocess.run([sys.executable, str(ROOT / script), *map(str, args)],
                          cwd=cwd, env=env, capture_output=True, text=True,
                          stdin=subprocess.DEVNULL, timeout=timeout)
    sys.stderr.write(proc.stderr)          # captured by pytest: shown (and parsed) on failure
    return proc


@pytest.fixture
def run(tmp_path):
    """``run("2d.py", "2", "--no-vis")`` -> CompletedProcess, working in tmp_path."""
    return lambda script, *args, **kw: run_script(script, *args, cwd=tmp_path, **kw)


# ----------------------------------------------------------------- grading
# Tests of a student problem carry its marker (A1 ... B3): `pytest -m A2` checks Problem A-2.
# A test may rely on earlier problems too (A-2's tests fly the A-1 model).
PROBLEM_MARKERS = ("A1", "A2", "A3", "A4", "A5", "B1", "B2", "B3")
STUB = re.compile(r"Problem ([AB]-\d)(?: \(([^)]+)\))?: complete ([\w.]+)(?: \(([^)]+)\))?")


def pytest_configure(config):
    for name in PROBLEM_MARKERS:
        config.addinivalue_line("markers", f"{name}: a test of Problem {name[0]}-{name[1]}")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A test that hits a stub reports 'Problem A-2 not implemented yet' as its reason."""
    outcome = yield
    report = outcome.get_result()
    if report.failed and call.excinfo is not None:
        text = "\n".join([str(call.excinfo.value), str(report.longrepr)]
                         + [content for _, content in report.sections])
        match = STUB.search(text)
        if match:
            where = f", {match.group(4)}" if match.group(4) else ""
            report.longrepr = (f"Problem {match.group(1)} not implemented yet "
                               f"(complete {match.group(3)}{where})")
    if report.when == "call" or (report.when == "setup" and not report.passed):
        results = item.config.stash.setdefault(_RESULTS, {})
        markers = [m.name for m in item.iter_markers() if m.name in PROBLEM_MARKERS]
        results[item.nodeid] = {"markers": markers, "outcome": report.outcome}


_RESULTS = pytest.StashKey[dict]()


def pytest_sessionfinish(session):
    """With AM_GRADE_RESULTS set (by `python -m aerial_mobility.instructor.grade`), write the outcomes."""
    path = os.environ.get("AM_GRADE_RESULTS")
    if not path:
        return
    import aerial_mobility
    package = Path(aerial_mobility.__file__).resolve().parent
    data = {"package": str(package), "project": str(ROOT),
            "results": session.config.stash.get(_RESULTS, {})}
    Path(path).write_text(json.dumps(data))
