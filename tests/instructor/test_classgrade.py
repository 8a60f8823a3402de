"""Grading a whole class: statuses of bad submissions, the gradebook, the report, the cache,
a rerun after SIGKILL, the Gradescope metadata."""
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from aerial_mobility.instructor import classgrade, grade

from conftest import ROOT

#: Today's grader runs the tests as `nobody`, who may not reach this Python: then as root.
AS_ROOT = (hasattr(grade, "unprivileged_python_works") and os.geteuid() == 0
           and not grade.unprivileged_python_works())
#: Seconds per submission: the endless loop waits this long; an honest sandboxed grade needs
#: less (more than 90 s on a loaded 2-core VM).
TIME_LIMIT = 300
STUDENT = [Path(rel) for rel in grade.student_files()]
Q2D, Q3D, TRAJ = (next(p for p in STUDENT if p.name == n)
                  for n in ("quadrotor_2d.py", "quadrotor.py", "trajectories.py"))
HUGE = "\nimport sys\nfor _ in range(10**6):\n    sys.stdout.write('x' * 10**4)   # 10 GB\n"
LOOP = "\nwhile True:\n    pass\n"
FORK = ("\nimport os, time\nif os.fork() == 0:       # a child that never ends\n"
        "    while True:\n        time.sleep(1)\n")
#: Tests that run the scripts in processes of their own: slow under load (a time limit may
#: cut them), so the exact totals below leave them out.
SCRIPT_TESTS = ("tests/test_cli.py", "tests/test_reference_printout.py")
PEOPLE = {"1001": ("Ada Lovelace", "ada@example.edu", "007"),
          "1002": ("Bo 'B' Li", "bo@example.edu", "2"),
          "1009": ("Cy Absent", "cy@example.edu", "9")}
METADATA = """submission_1001:
  :submitters:
  - :name: Ada Lovelace
    :sid: '007'
    :email: ada@example.edu
  :created_at: 2026-12-01 10:00:00.000000000 +00:00
  :score: 0.0
submission_1002:
  :submitters:
    - :name: 'Bo ''B'' Li'
      :sid: '2'
      :email: "bo@example.edu"
  :history: []
submission_1009:
  :submitters:
  - :name: Cy Absent
    :sid: '9'
    :email: cy@example.edu
"""


def write_files(folder, source, edit=None):
    for rel in STUDENT:
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source / rel, folder / rel)
    if edit:
        edit(folder)


def append(rel, text):
    return lambda folder: (folder / rel).write_text((folder / rel).read_text() + text)


def as_directory(rel):
    def edit(folder):
        (folder / rel).unlink()
        (folder / rel).mkdir()
        (folder / rel / "notes.txt").write_text("not the module\n")
    return edit


def build_class(top):
    """A Gradescope export: the release (a student who did nothing), the solution, and the
    solution broken in each way that must not stop the class."""
    release = top / "release"
    proc = subprocess.run([sys.executable, "-m", "aerial_mobility.instructor.release",
                           str(release)], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    export = top / "export"
    cases = {"1001": (ROOT, None),                                  # correct
             "1002": (release, None),                               # the release: stubs
             "1003": (ROOT, append(Q2D, "\ndef broken(:\n")),       # a syntax error
             "1004": (ROOT, append(TRAJ, LOOP)),                    # endless loop at import
             "1005": (ROOT, append(TRAJ, HUGE)),                    # 10 GB of output
             "1006": (ROOT, append(TRAJ, FORK)),                    # a fork
             "1007": (ROOT, lambda f: (f / TRAJ).unlink()),         # a missing file
             "1008": (ROOT, as_directory(TRAJ))}                    # a directory for a file
    for ident, (source, edit) in cases.items():
        write_files(export / f"submission_{ident}" / "my-project", source, edit)
    (export / "submission_metadata.yml").write_text(METADATA)      # 1009: listed, no folder
    return export


def mine(base):
    """Processes of this test's class grades: their command line or directory is under base."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            cwd = os.readlink(entry / "cwd")
        except OSError:
            continue
        if str(base) in cmdline or cwd.startswith(str(base)):
            found.append(int(entry.name))
    return found


def run_class(export, out, tmp, *extra, wait=True):
    env = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmp))
    args = [sys.executable, "-m", "aerial_mobility.instructor.grade", str(export), "--class",
            "--out", str(out), "--time-limit", str(TIME_LIMIT), *extra]
    if AS_ROOT:
        args.append("--as-root")
    if not wait:
        return subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
    return subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=1200)


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    """The class graded once (public tests), as the instructor would."""
    top = tmp_path_factory.mktemp("class")
    (top / "tmp").mkdir()
    export = build_class(top)
    start = time.monotonic()
    proc = run_class(export, top / "out", top / "tmp", "--workers", "3")   # one for the loop
    seconds = time.monotonic() - start
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = list(csv.DictReader((top / "out" / "grades.csv").open()))
    return {"top": top, "export": export, "out": top / "out", "proc": proc,
            "rows": {r["id"]: r for r in rows}, "order": [r["id"] for r in rows],
            "seconds": seconds}


@pytest.mark.slow
def test_every_bad_submission_is_one_row_with_its_status(graded):
    rows = graded["rows"]
    assert graded["order"] == [str(i) for i in range(1001, 1010)]        # stable: by id
    status = {i: r["status"] for i, r in rows.items()}
    assert status == {"1001": "graded", "1002": "graded", "1003": "does not import",
                      "1004": "graded", "1005": "graded", "1006": "graded",
                      "1007": "missing files", "1008": "missing files",
                      "1009": "missing files"}, status
    total = {i: float(r["total"]) for i, r in rows.items()}
    assert total["1002"] == 0 and 0 < total["1004"] < 100   # its import stopped: its file
    # the student's files are imported one by one in the sandbox: a syntax error in the 2D
    # file (1003) or a file that floods its output (1005) costs the problems it holds
    assert total["1003"] < 100 and total["1005"] < 100
    assert total["1009"] == 0
    for ident in ("1001", "1006", "1007", "1008"):
        result = json.loads((graded["out"] / ident / "results.json").read_text())
        vehicles = [t for t in result["tests"] if t["problem"] in ("A-1", "A-2", "A-3", "B-1")
                    and not t["nodeid"].startswith(SCRIPT_TESTS)]
        assert vehicles and all(t["outcome"] == "passed" for t in vehicles), ident
        if ident in ("1001", "1006"):                      # correct, and the fork changes
            assert all(t["outcome"] == "passed" for t in result["tests"]      # nothing
                       if not t["nodeid"].startswith(SCRIPT_TESTS)), ident
        else:                                              # trajectories.py absent
            assert 0 < total[ident] < 100
            assert any("not implemented" in t["reason"] for t in result["tests"])
    assert "line" in rows["1003"]["reason"] and "invalid syntax" in rows["1003"]["reason"]
    looping = json.loads((graded["out"] / "1004" / "results.json").read_text())
    assert any("did not end" in note for note in looping["notes"]), looping["notes"]
    assert "is a directory" in rows["1008"]["reason"]
    assert "not submitted" in rows["1007"]["reason"]
    assert "no folder" in rows["1009"]["reason"]
    assert (rows["1001"]["name"], rows["1001"]["email"], rows["1001"]["sid"]) == PEOPLE["1001"]
    assert (rows["1002"]["name"], rows["1002"]["sid"]) == PEOPLE["1002"][::2]
    assert rows["1003"]["name"] == ""                      # a folder the metadata does not list


@pytest.mark.slow
def test_results_and_report_say_what_the_class_got_wrong(graded):
    out = graded["out"]
    result = json.loads((out / "1001" / "results.json").read_text())
    assert result["total"] > 90 and result["class"]["status"] == "graded"
    assert {"nodeid", "problem", "weight", "outcome", "reason"} <= set(result["tests"][0])
    stub = json.loads((out / "1002" / "results.json").read_text())
    failed = [t for t in stub["tests"] if t["outcome"] == "failed"]
    assert failed and all("not implemented" in t["reason"] for t in failed)
    report = (out / "REPORT.md").read_text()
    assert "![points per problem" in report and (out / "points.png").stat().st_size > 10_000
    most = report.split("## The tests failed most often")[1].split("##")[0]
    first = [line for line in most.splitlines() if line.startswith("| `")][0]
    assert "not implemented yet" in first                  # the stub's message, id order
    bad = report.split("## Submissions not fully graded")[1]
    for ident in ("1003", "1007", "1008", "1009"):
        assert f"| {ident} |" in bad
    assert "| 1001 |" not in bad and "| 1006 |" not in bad
    assert not mine(graded["top"])                         # nothing left running


@pytest.mark.slow
def test_a_rerun_grades_nothing_and_writes_the_same_gradebook(graded):
    before = (graded["out"] / "grades.csv").read_text()
    proc = run_class(graded["export"], graded["out"], graded["top"] / "tmp")
    assert proc.returncode == 0, proc.stderr
    assert "9 already graded, 0 to grade" in proc.stdout
    assert (graded["out"] / "grades.csv").read_text() == before


@pytest.mark.slow
def test_killed_mid_class_a_rerun_grades_only_what_is_missing(graded, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(graded["out"], out)
    regrade = ("1003", "1008")                             # cheap ones: a kill is a kill
    for ident in regrade:
        (out / ident / "results.json").unlink()
    (out / "grades.csv").unlink()
    proc = run_class(graded["export"], out, graded["top"] / "tmp", "--workers", "1",
                     wait=False)
    deadline = time.monotonic() + 600
    while not any((out / i / "results.json").exists() for i in regrade):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)                    # the class process, mid-class
    proc.communicate()
    left = [i for i in regrade if not (out / i / "results.json").exists()]
    assert 1 <= len(left) < len(regrade)
    deadline = time.monotonic() + 60                       # its workers stop their grades
    while mine(graded["top"] / "tmp") and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not mine(graded["top"] / "tmp") and not mine(out)
    rerun = run_class(graded["export"], out, graded["top"] / "tmp")
    assert rerun.returncode == 0, rerun.stderr
    assert f"{9 - len(left)} already graded, {len(left)} to grade" in rerun.stdout
    assert (out / "grades.csv").read_text() == (graded["out"] / "grades.csv").read_text()


def test_the_content_hash_covers_the_students_files_and_the_grader(tmp_path):
    sub = classgrade.Submission("s", tmp_path / "s")
    write_files(sub.path, ROOT)
    key = classgrade.grader_key(None, {"time_limit": 60})
    first = classgrade.inspect(sub, key)
    assert first.key == classgrade.inspect(sub, key).key and not first.missing
    assert classgrade.inspect(sub, classgrade.grader_key(grade.HIDDEN_TESTS,
                                                         {"time_limit": 60})).key != first.key
    assert classgrade.grader_key(None, {"time_limit": 61}) != key
    (sub.path / Q3D).write_text((sub.path / Q3D).read_text() + "\n# edited\n")
    assert classgrade.inspect(sub, key).key != first.key
    (sub.path / "notes.txt").write_text("not graded\n")     # a file the grade does not take
    assert classgrade.inspect(sub, key).key == classgrade.inspect(sub, key).key


def test_metadata_parser_reads_gradescopes_subset():
    data = classgrade.parse_metadata(METADATA + """submission_7:
  :submitters:
  - :name: "Dé \\"Q\\" Long
      Name"
    :email:
  :results:
    :output: |-
      two
      lines
""")
    assert data["submission_1001"][":submitters"] == [
        {":name": "Ada Lovelace", ":sid": "007", ":email": "ada@example.edu"}]
    assert data["submission_1002"][":submitters"][0][":name"] == "Bo 'B' Li"
    assert data["submission_1002"][":history"] == []
    assert data["submission_7"][":submitters"] == [{":name": 'Dé "Q" Long Name',
                                                    ":email": None}]
    assert data["submission_7"][":results"][":output"] == "two\nlines"
    with pytest.raises(classgrade.MetadataError, match="line 3"):
        classgrade.parse_metadata("submission_1:\n  :submitters:\n    oops\n   - x\n")


def test_one_folder_per_student_and_bad_input(tmp_path):
    for name in ("zoe", "al10", "al9", ".hidden"):
        (tmp_path / "class" / name).mkdir(parents=True)
    subs = classgrade.discover(tmp_path / "class", tmp_path / "class" / "out")
    assert [s.id for s in subs] == ["al9", "al10", "zoe"] and not subs[0].names
    (tmp_path / "class" / "submission_metadata.yml").write_text("submission_1:\n\t:x: 1\n")
    for args, named in ([str(tmp_path / "class")], "line 2"), ([str(tmp_path / "nope")],
                                                                "not a directory"):
        proc = subprocess.run([sys.executable, "-m", "aerial_mobility.instructor.grade",
                               *args, "--class", "--out", str(tmp_path / "o")], cwd=ROOT,
                              capture_output=True, text=True, timeout=120,
                              env=dict(os.environ, PYTHONPATH=str(ROOT)))
        assert proc.returncode == 2 and proc.stdout == ""
        [line] = proc.stderr.strip().splitlines()
        assert line.startswith("grade: error:") and named in line
