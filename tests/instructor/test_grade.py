"""The grader: weights, hidden tests, time limits, attribution, isolation, Gradescope."""
import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from aerial_mobility.instructor import grading, mutations, release
from aerial_mobility.instructor.gradescope import bundle as gradescope

from conftest import ROOT


def options():
    """As root the student's code runs isolated; otherwise the grade must be asked to run
    it unisolated."""
    return {} if os.geteuid() == 0 else {"unisolated": True}


def cli_options():
    return "" if os.geteuid() == 0 else "--unisolated"


def graded(tmp_path, *names, extra=(), hidden=grading.HIDDEN_TESTS, **kw):
    """The grade (hidden tests on unless told) of the solution with these catalogue entries
    applied."""
    by_name = {m.name: m for m in mutations.CATALOGUE}
    patches = tuple(extra) + sum((by_name[n].patches for n in names), ())
    mutations.apply(mutations.Mutation("mixed", "", "", "", patches), tmp_path)
    start = time.monotonic()
    result = grading.grade(tmp_path, hidden, **kw, **options())
    return result, time.monotonic() - start


def test_an_endless_loop_loses_its_tests_and_the_grade_ends(tmp_path):
    """The release with an endless loop in A-4's stub, 2 s per test, public tests: each of
    A-4's tests loses its time limit (the other stubs fail at once), and the grade ends."""
    release.write_release(tmp_path)
    traj = tmp_path / "aerial_mobility" / "trajectories.py"
    traj.write_text(traj.read_text().replace(
        "raise NotImplementedError('Problem A-4: complete Figure8.update')",
        "while True:\n            pass"))
    result = grading.grade(tmp_path, test_time_limit=2, **options())
    a4 = [t for t in result.tests if t.problem == "A-4"]
    assert result.total == 0 and len(a4) == 3, grading.format_grade(result)
    assert all(t.reason == "time limit of 2 s reached (an endless loop?)" for t in a4), \
        [t.reason for t in a4]


def test_a_mistake_costs_its_own_problem_only_and_a_rewrite_nothing(tmp_path):
    """The L1 predictor on the commanded thrust (B-3) with LQR from scipy's Riccati (A-3)."""
    result, _ = graded(tmp_path, "b3_commanded_thrust", "a3_rewrite_riccati")
    points = {r["problem"]: r["points"] for r in result.rows}
    assert points["B-3"] <= grading.POINTS["B-3"] / 2
    assert {p: v for p, v in points.items() if p != "B-3"} == {
        p: v for p, v in grading.POINTS.items() if p != "B-3"}
    assert result.hidden and result.total == 100 - (15 - points["B-3"])
    weights = {p: sum(t.weight for t in result.tests if t.problem == p) for p in grading.POINTS}
    assert weights == grading.POINTS                             # public + hidden = points
    text = grading.format_grade(result)
    assert "B-3: " in text and "test_b3_closed_loops" in text and "departs from the reference" in text


def test_every_catalogue_entry_patches_the_current_solution(tmp_path):
    kinds = {}
    for m in mutations.CATALOGUE:
        mutations.apply(m, tmp_path / m.name)
        kinds.setdefault(m.problem, set()).add(m.kind)
    assert all(kinds[p] == {"mistake", "rewrite"} for p in grading.POINTS), kinds


def test_the_gradescope_bundle_grades_a_round_trip_submission(tmp_path):
    """run_autograder on a fake /autograder: the student's project as Gradescope lays it out."""
    root = tmp_path / "autograder"
    bundle = tmp_path / "autograder.zip"
    proc = subprocess.run([sys.executable, "-m", "aerial_mobility.instructor.release",
                           str(tmp_path / "release"), "--gradescope-bundle", str(bundle)],
                          cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    with zipfile.ZipFile(bundle) as z:
        names = set(z.namelist())
        assert {"setup.sh", "run_autograder", "pyproject.toml",
                "aerial_mobility/instructor/grade.py",
                "aerial_mobility/instructor/hidden_tests/test_hidden_2d.py"} <= names
        assert z.getinfo("run_autograder").external_attr >> 16 & 0o111
        setup = z.read("setup.sh").decode()
        z.extractall(root / "source")
    assert "pip install" in setup and "'control>=0.10'" in setup and "'pytest>=7'" in setup
    submission = root / "submission" / "my-project"            # a student's folder, uploaded
    release.write_release(submission)
    assert release.fill_in(submission) == len(release.all_blocks())
    env = dict(os.environ, AUTOGRADER_ROOT=str(root), AUTOGRADER_PYTHON=sys.executable,
               AM_GRADE_OPTIONS=cli_options())
    proc = subprocess.run(["bash", str(root / "source" / "run_autograder")], env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    results = json.loads((root / "results" / "results.json").read_text())
    assert results["score"] == 100
    assert sum(t["max_score"] for t in results["tests"]) == pytest.approx(100)
    assert all({"name", "score", "max_score", "output", "visibility"} <= set(t)
               for t in results["tests"])
    hidden = [t for t in results["tests"] if "tests/hidden/" in t["name"]]
    assert hidden and all(t["visibility"] == "after_due_date" for t in hidden)


def test_a_failed_autograder_run_still_writes_results(tmp_path):
    root = tmp_path / "autograder"
    (root / "submission").mkdir(parents=True)
    (root / "source" / "aerial_mobility").mkdir(parents=True)      # a broken bundle (cwd is
    (root / "source" / "aerial_mobility" / "__init__.py").write_text(  # first on the path,
        "raise ImportError('a broken aerial_mobility bundle')\n")       # whatever is installed)
    (root / "source" / "run_autograder").write_text(gradescope.RUN_AUTOGRADER)
    env = dict(os.environ, AUTOGRADER_ROOT=str(root), AUTOGRADER_PYTHON=sys.executable,
               AM_GRADE_OPTIONS=cli_options())
    env.pop("PYTHONPATH", None)
    proc = subprocess.run(["bash", str(root / "source" / "run_autograder")], env=env,
                          capture_output=True, text=True, timeout=60, cwd=root)
    assert proc.returncode != 0
    results = json.loads((root / "results" / "results.json").read_text())
    assert results["score"] == 0 and "aerial_mobility" in results["output"]


@pytest.mark.parametrize("args, named", [
    (["--json", "/nonexistent-dir/g.json"], "--json"),
    (["--gradescope", "/nonexistent-dir/r.json"], "--gradescope"),
    (["--json", "/"], "--json"),
    (["--hidden", "/nonexistent-dir"], "hidden tests"),
    (["/nonexistent-submission"], "not a directory"),
])
def test_bad_outputs_are_refused_before_grading(args, named, tmp_path):
    start = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "aerial_mobility.instructor.grade", *args],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert proc.returncode == 2 and proc.stdout == ""
    [line] = proc.stderr.strip().splitlines()
    assert line.startswith("grade: error:") and named in line
    assert time.monotonic() - start < 30                      # nothing was graded


def children(pid):
    """Direct children of a process this test started (from /proc)."""
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(c) for c in path.read_text().split()] if path.exists() else []


def test_sigterm_to_the_grader_ends_the_graded_tests(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    extra = cli_options().split()
    proc = subprocess.Popen([sys.executable, "-m", "aerial_mobility.instructor.grade", str(ROOT),
                             *extra], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline, pytest_pid = time.monotonic() + 120, None
        while time.monotonic() < deadline and pytest_pid is None:
            for child in children(proc.pid):        # the launcher; pytest is its child (as
                try:                                # root: PID 1 of its namespace) or itself
                    if b"am_grading_plugin" in Path(f"/proc/{child}/cmdline").read_bytes():
                        pytest_pid = (children(child) if os.geteuid() == 0 else [child])[0]
                except (OSError, IndexError):
                    pass
            time.sleep(0.1)
        assert pytest_pid, "the grader never started its tests"
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 128 + signal.SIGTERM
    assert err.strip().splitlines() == ["grade: interrupted (SIGTERM): the graded tests were stopped"]
    assert not Path(f"/proc/{pytest_pid}").exists() or \
        Path(f"/proc/{pytest_pid}/stat").read_text().split()[2] == "Z"


# ---------------------------------------------------------- the checks, one by one
def records(extra=(), modules=None, project=Path("/x/project")):
    collected = {"tests/test_a.py::t1": {"problem": "A-1", "weight": 1.0},
                 "tests/test_a.py::t2": {"problem": "A-1", "weight": 2.0}}
    out = [{"collected": collected},
           {"nodeid": "tests/test_a.py::t1", "when": "call", "outcome": "passed", "reason": ""}]
    out += list(extra)
    out.append({"done": True, "modules": modules if modules is not None else
                {"aerial_mobility": str(project / "aerial_mobility" / "__init__.py")}})
    return out


def test_a_test_without_a_result_counts_as_failed_and_strangers_are_refused():
    tests, finished = grading.collect_results(records(), Path("/x/project"), False, [], False)
    by_id = {t.nodeid: t for t in tests}
    assert finished and by_id["tests/test_a.py::t1"].outcome == "passed"
    assert by_id["tests/test_a.py::t2"].outcome == "failed"
    assert "no result" in by_id["tests/test_a.py::t2"].reason
    with pytest.raises(grading.GradeError, match="not collected"):
        grading.collect_results(records([{"nodeid": "tests/x.py::fake", "outcome": "passed"}]),
                              Path("/x/project"), False, [], False)
    with pytest.raises(grading.GradeError, match="imported aerial_mobility.instructor.vectorized "
                                               "from /work/main"):
        grading.collect_results(records(modules={
            "aerial_mobility.instructor.vectorized": "/work/main/aerial_mobility/v.py"}),
            Path("/x/project"), False, [], False)


def test_a_skipped_test_is_reported_as_skipped_and_not_counted_against():
    tests = [grading.TestResult("a", "A-1", 1.0, False, "passed"),
             grading.TestResult("b", "A-1", 2.0, False, "skipped", "no Chromium")]
    [a1] = [r for r in grading.score(tests, hidden=False) if r["problem"] == "A-1"]
    assert a1["skipped"] == 1 and a1["failed"] == 0
    assert a1["points"] == pytest.approx(10 * 1.0 / (grading.PUBLIC_POINTS["A-1"] - 2.0))


def test_results_json_carries_the_whole_paragraph_check_prints(tmp_path):
    """A failing submission (A-1: the noise on p instead of v): each failed test's reason in
    the grade's JSON and Gradescope's output is the whole paragraph `check` prints for it."""
    from aerial_mobility import check
    submission = tmp_path / "sub"
    release.write_release(submission)
    by_name = {m.name: m for m in mutations.CATALOGUE}
    mutations.apply(by_name["a1_noise_on_position"], submission)
    report, scores = tmp_path / "grade.json", tmp_path / "results.json"
    proc = subprocess.run([sys.executable, "-m", "aerial_mobility.instructor.grade",
                           str(submission), "--json", str(report), "--gradescope", str(scores),
                           *cli_options().split()],
                          capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert proc.returncode == 0, proc.stderr
    failed = {t["nodeid"]: t["reason"] for t in json.loads(report.read_text())["tests"]
              if t["problem"] == "A-1" and t["outcome"] == "failed"}
    outputs = {e["name"].split(": ", 1)[1]: e["output"]
               for e in json.loads(scores.read_text())["tests"]}
    printed = {r["nodeid"]: r["message"] for r in check.run_tests(["A-1"], root=submission)
               if r.get("outcome") == "failed" and r.get("message")}
    assert failed and set(failed) == set(printed)
    assert any(len(reason) > 200 for reason in failed.values())       # no 200-character tail
    for nodeid, reason in failed.items():
        assert outputs[nodeid] == reason
        assert " ".join(reason.split()) == " ".join(printed[nodeid].split()), nodeid


def test_only_the_files_of_graded_tests_are_collected_and_they_hold_every_graded_test():
    """The grade collects the test files with a problem's marker (the others, the tests of
    figures, viewer and command line, cost a second or two a grade to import): every test a
    problem's marker selects in the public tests lies in one of them."""
    from aerial_mobility.instructor.grading.run import graded_test_files
    from aerial_mobility.problems import PROBLEMS, marker
    selection = " or ".join(marker(p) for p in PROBLEMS)
    listed = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
         "-o", "addopts=", "-m", selection, "tests", "--ignore=tests/instructor"],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert listed.returncode == 0, listed.stdout[-2000:]
    selected = {line.split("::")[0] for line in listed.stdout.splitlines() if "::" in line}
    graded = {str(p.relative_to(ROOT)) for p in graded_test_files([ROOT / "tests"])}
    assert selected and selected <= graded, (selected, graded)
    assert "tests/test_plotting.py" not in graded and "tests/test_cli.py" not in graded
    hidden = graded_test_files([grading.HIDDEN_TESTS])
    assert sorted(p.name for p in hidden) == sorted(
        p.name for p in grading.HIDDEN_TESTS.glob("test_*.py"))
