"""The student release and the grader (instructor tree only; left out of the release)."""
import json
import os
import xml.etree.ElementTree as ET
import shutil
import subprocess
import sys

import pytest

from aerial_mobility import problems
from aerial_mobility.instructor import grading, release


from conftest import ROOT

ALL_PROBLEMS = " or ".join(problems.marker(p) for p in problems.PROBLEMS)


@pytest.fixture(scope="module")
def student(tmp_path_factory):
    out = tmp_path_factory.mktemp("student")
    blocks = release.write_release(out, force=True)
    return out, blocks


def run_pytest(project):
    """All tests of ``project`` with its package: {nodeid: outcome}, and the graded nodeids."""
    env = dict(os.environ, PYTHONPATH=str(project), MPLBACKEND="Agg")
    env.pop("DISPLAY", None)
    report = project / "junit.xml"
    subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests",
                    "--junitxml", str(report)], cwd=project, env=env, capture_output=True,
                   text=True, timeout=900, stdin=subprocess.DEVNULL)
    outcomes = {}
    for case in ET.parse(report).getroot().iter("testcase"):
        nodeid = case.get("classname").replace(".", "/") + ".py::" + case.get("name")
        kinds = {child.tag for child in case}
        outcomes[nodeid] = ("failed" if kinds & {"failure", "error"} else
                            "skipped" if "skipped" in kinds else "passed")
    report.unlink()
    collect = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                              "--collect-only", "-m", ALL_PROBLEMS, "tests"], cwd=project,
                             env=env, capture_output=True, text=True, timeout=300)
    graded = {line.strip() for line in collect.stdout.splitlines() if "::" in line}
    return outcomes, graded


def test_every_problem_has_a_marked_block_and_a_docstring():
    blocks = release.all_blocks()
    assert {b.problem.split(" ")[0] for b in blocks} == set(grading.POINTS)
    assert {"B-3 (integral)", "B-3 (L1)"} <= {b.problem for b in blocks}
    names = {b.function for b in blocks}
    assert {"Quadrotor_2D.dynamics", "Quadrotor_2D.cascaded_control",
            "Quadrotor_2D.linear_control", "Quadrotor.dynamics", "Quadrotor.cascaded_control",
            "Quadrotor._integral_update", "Quadrotor._l1_update", "Figure8.update",
            "Spiral.update", "rest_to_rest_coefficients", "flatness_2d"} <= names


def test_release_has_no_solution_line_and_imports(student):
    out, blocks = student
    release_lines = set()
    for path in out.rglob("*"):
        if path.is_file() and path.suffix in (".py", ".md", ".toml"):
            release_lines |= {line.strip() for line in path.read_text().splitlines()}
    leaked = [(b.path, line.strip()) for b in blocks for line in b.lines
              if any(c.isalnum() for c in line) and not line.strip().startswith("#")
              and line.strip() in release_lines]
    assert leaked == []
    assert not (out / "aerial_mobility" / "instructor").exists()
    assert not (out / "tests" / "instructor").exists()
    code = ("from aerial_mobility import Quadrotor_2D, Quadrotor; import aerial_mobility.course.cli, "
            "aerial_mobility.course.report; Quadrotor_2D(); Quadrotor()")
    proc = subprocess.run([sys.executable, "-c", code], cwd=out, capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=str(out)))
    assert proc.returncode == 0, proc.stderr
    readme = (out / "README.md").read_text()
    assert "Please only complete the '...' parts" in readme and "pytest -m A2" in readme


def test_a_missing_stub_is_one_line_with_problem_function_and_place(student):
    out, _ = student
    proc = subprocess.run([sys.executable, "2d.py", "2", "--no-vis", "--no-plot"], cwd=out,
                          capture_output=True, text=True, stdin=subprocess.DEVNULL,
                          env=dict(os.environ, PYTHONPATH=str(out), MPLBACKEND="Agg"))
    assert proc.returncode == 1
    [line] = proc.stderr.strip().splitlines()
    assert "Traceback" not in proc.stderr
    assert line.startswith("2d.py: Problem A-2: complete Quadrotor_2D.cascaded_control (")
    where = line.rsplit("(", 1)[1].rstrip(")")
    path, number = where.split(":")
    stub_line = (out / path).read_text().splitlines()[int(number) - 1]
    assert "raise NotImplementedError('Problem A-2" in stub_line


def test_in_the_release_infrastructure_passes_and_the_problem_tests_are_skipped(student):
    """Graded tests of problems not started are skipped (one line per problem); the others
    pass, or are skipped when they need a problem not implemented yet (or Chromium): never
    a failure, with or without Chromium."""
    out, _ = student
    outcomes, graded = run_pytest(out)
    problem = {k: o for k, o in outcomes.items() if k in graded}
    infra = {k: o for k, o in outcomes.items() if k not in graded}
    assert len(problem) > 30 and len(infra) > 60 and len(graded) == len(problem)
    assert [k for k, o in infra.items() if o == "failed"] == []
    assert sum(o == "passed" for o in infra.values()) > 60
    assert [k for k, o in problem.items() if o != "skipped"] == []


def test_failing_stub_tests_say_which_problem(student):
    out, _ = student
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "-m", "A2", "tests/test_quadrotor_2d.py"], cwd=out,
                          capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=str(out), MPLBACKEND="Agg"))
    assert ("Problem A-2: not started, its 4 tests skipped (complete "
            "Quadrotor_2D.cascaded_control in aerial_mobility/quadrotor_2d.py)") in proc.stdout
    assert "failed" not in proc.stdout


def grade_options():
    """As root the student's code is always isolated; otherwise say it may run unisolated."""
    return [] if os.geteuid() == 0 else ["--unisolated"]


def test_grade_command_on_the_release_prints_the_table_reasons_and_json(student, tmp_path):
    out, _ = student
    report = tmp_path / "grade.json"
    proc = subprocess.run([sys.executable, "-m", "aerial_mobility.instructor.grade", str(out),
                           "--json", str(report), *grade_options()],
                          capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert proc.returncode == 0, proc.stderr
    assert "0.0 / 100" in proc.stdout and "public tests only" in proc.stdout
    assert "A-2: 4 not passed" in proc.stdout
    assert "Problem A-2 not implemented yet (complete Quadrotor_2D.cascaded_control" in proc.stdout
    data = json.loads(report.read_text())
    assert data["total"] == 0 and data["max_total"] == 100 and data["hidden"] is False
    assert [p["problem"] for p in data["problems"]] == list(grading.POINTS)
    assert all(p["points"] == 0 and p["failed"] == p["total"] > 0 for p in data["problems"])
    weights = {p: sum(t["weight"] for t in data["tests"] if t["problem"] == p) for p in grading.POINTS}
    assert weights == grading.PUBLIC_POINTS
    assert all(t["reason"].startswith("Problem ") and "not implemented yet" in t["reason"]
               for t in data["tests"])


def test_release_refuses_a_non_empty_outdir_and_unbalanced_markers(tmp_path):
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep.txt").write_text("x")
    proc = subprocess.run([sys.executable, "-m", "aerial_mobility.instructor.release", str(busy)],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2 and "--force" in proc.stderr
    assert (busy / "keep.txt").exists()
    broken = tmp_path / "broken"
    for rel in release.project_files():
        (broken / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, broken / rel)
    path = broken / "aerial_mobility" / "trajectories.py"
    lines = path.read_text().splitlines(keepends=True)
    end = next(i for i, l in enumerate(lines) if l.strip() == release.END)
    del lines[end]
    path.write_text("".join(lines))
    with pytest.raises(release.MarkerError, match=r"aerial_mobility/trajectories.py:\d+: "
                                                  r"# BEGIN SOLUTION"):
        release.write_release(tmp_path / "never", root=broken)
    assert not (tmp_path / "never").exists()


def test_check_prints_one_line_per_problem_and_exits_0(student):
    """`python -m aerial_mobility.check`: "not started" in the release, points when done,
    exit 0 whatever the score; a problem that does not exist is a usage error."""
    out, _ = student
    env = dict(os.environ, PYTHONPATH=str(out), MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "aerial_mobility.check", "A-2", "b3"], cwd=out,
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[1:] == ["A-2  not started (complete Quadrotor_2D.cascaded_control in "
                         "aerial_mobility/quadrotor_2d.py)",
                         "B-3  not started (complete Quadrotor._integral_update in "
                         "aerial_mobility/quadrotor.py, Quadrotor._l1_update in "
                         "aerial_mobility/quadrotor.py, Quadrotor._l1_predict in "
                         "aerial_mobility/quadrotor.py)"]
    proc = subprocess.run([sys.executable, "-m", "aerial_mobility.check", "A-4"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, MPLBACKEND="Agg"))
    assert proc.returncode == 0 and proc.stdout.strip().splitlines()[1:] == [
        "A-4  3 / 3  all 3 public tests pass"], proc.stdout + proc.stderr
    proc = subprocess.run([sys.executable, "-m", "aerial_mobility.check", "C-9"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "no problem 'C-9'" in proc.stderr
