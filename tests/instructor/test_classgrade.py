"""Grading a whole class: student text as data in every output (grades.csv, REPORT.md, the
terminal), real exports (long and unicode ids, duplicate keys, folded YAML), a cache that
keeps only what it can trust, and a small class graded end to end (a rerun, an edited
result, a kill and resume)."""
import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import unicodedata
from pathlib import Path

import numpy as np
import pytest
import yaml

from aerial_mobility.instructor import grading
from aerial_mobility.instructor.classgrade import (cache, gradebook, job, report,
                                                   submissions)
from aerial_mobility.instructor.gradescope import export
from aerial_mobility.problems import POINTS, PUBLIC_POINTS

from conftest import ROOT

#: Seconds per submission: never reached by these submissions (none of them loops).
TIME_LIMIT = 600
STUDENT = [Path(rel) for rel in grading.student_files()]
Q2D = next(p for p in STUDENT if p.name == "quadrotor_2d.py")
FORMULA = ("=", "+", "-", "@", "\t", "\r", "\n")
#: What a student may type as a name, an email, a folder or an exception message.
HOSTILE = ['=HYPERLINK("http://evil.example/?"&A1,"click")', "+1+1", "-2+3+cmd|' /C calc'!A0",
           "@SUM(A1:A9)", "\tTAB first", "\rCR first", "lone\rCR", "two\r\n# a heading",
           "<script>alert(1)</script>", '<img src=x onerror="alert(1)">',
           "[click](javascript:alert(1))", "\x1b]0;pwned\x07\x1b[31mred\x1b[0m", "nul\x00byte",
           "bidi \u202eexe.txt", "| a | cell |", "*bold* _em_ `code` ~~s~~"]
LONG_ID = "9" * 240                      # as long as submission_<id> lets a folder name be
UNICODE_ID = "é²😀"                      # '²' is a digit to str.isdigit, not to int()


# ---------------------------------------------------------------- records to write
def grade_of(outcomes, reasons=None, hidden=False):
    """A Grade with one test per problem carrying its points (outcome per problem)."""
    points = POINTS if hidden else PUBLIC_POINTS
    tests = [grading.TestResult(f"tests/test_{p}.py::test_it", p, float(points[p]), hidden,
                                outcomes.get(p, "passed"), (reasons or {}).get(p, ""))
             for p in POINTS]
    return grading.Grade(tests, grading.score(tests, hidden), hidden)


def record(sub, outcomes=(), reasons=None, status=job.GRADED, reason=""):
    result = grade_of({p: "failed" for p in outcomes}, reasons)
    return job.record_of(sub, job.Inspection("key", [], []), status, reason, result, 1.0)


def control_characters(text):
    return [c for c in text if c != "\n" and unicodedata.category(c) in ("Cc", "Cf", "Cs")]


# ---------------------------------------------------------------- 26.1: outputs are data
def test_grades_csv_is_data_one_row_per_submission(tmp_path):
    subs = [submissions.Submission(h.strip("\x00") if k % 2 else f"s{k}", None, [h], [h],
                                   [h]) for k, h in enumerate(HOSTILE)]
    records = {s.id: job.record_of(s, job.Inspection("k", [s.names[0]], []), job.MISSING,
                                   s.names[0]) for s in subs}
    gradebook.write_grades(tmp_path, subs, records)
    with open(tmp_path / "grades.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert len(rows) == 1 + len(subs) and rows[0] == gradebook.HEADER
    for row, sub in zip(rows[1:], subs):
        assert len(row) == len(gradebook.HEADER)
        assert not any(field.startswith(FORMULA) for field in row), row
        name, reason = row[1], row[-1]
        assert name == reason
        if sub.names[0] == HOSTILE[0]:
            assert name == "'" + HOSTILE[0]            # OWASP: a leading '
        assert row[0] == ("'" if sub.id.startswith(FORMULA) else "") + sub.id.replace(
            "\x1b", "\\x1b").replace("\x07", "\\x07").replace("\u202e", "\\u202e")
    by_name = {sub.names[0]: row[1] for sub, row in zip(subs, rows[1:])}
    assert by_name["lone\rCR"] == "lone\rCR"           # kept, quoted: still one row
    assert by_name["\rCR first"] == "'\rCR first"
    assert by_name["nul\x00byte"] == "nul\\x00byte"
    assert by_name[HOSTILE[11]] == "\\x1b]0;pwned\\x07\\x1b[31mred\\x1b[0m"
    with open(tmp_path / "grades.csv") as f:           # universal newlines: the same rows
        assert len(list(csv.DictReader(f))) == len(subs)


def test_report_escapes_student_text_and_says_whose_message_it_is(tmp_path):
    evil = "0" + HOSTILE[0]                            # sorts first: its message would lead
    honest = ["s1", "s2", "s3"]
    subs = [submissions.Submission(i, None, [n], [], []) for i, n in
            zip([evil, *honest, "s9"], [HOSTILE[8], "Ada", "Bo", "Cy", HOSTILE[7]])]
    common = "A-1: Quadrotor_2D.dynamics: v differs at step 3: expected 1.0, got 2.0"
    records = {evil: record(subs[0], ["A-1", "B-2"], {"A-1": HOSTILE[9] + HOSTILE[10],
                                                      "B-2": HOSTILE[11]})}
    for sub in subs[1:4]:
        records[sub.id] = record(sub, ["A-1"], {"A-1": common})
    records["s9"] = job.record_of(subs[4], job.Inspection("k", [], []), job.MISSING,
                                  " ".join(HOSTILE))
    report.write_report(tmp_path, subs, records, tmp_path / "<b>class", False)
    text = (tmp_path / "REPORT.md").read_text()
    assert control_characters(text) == []
    assert "<" not in text and ">" not in text and "](javascript" not in text
    assert [line for line in text.splitlines() if line.startswith("#")] == [
        "# Class grade: &lt;b&gt;class", "## The tests failed most often",
        "## Submissions not fully graded"]
    tables, run = [], []                               # cells: unescaped pipes only
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            run.append(len(re.findall(r"(?<!\\)\|", line)))
        elif run:
            tables.append(run)
            run = []
    assert [len(set(t)) for t in tables] == [1, 1, 1], tables
    rows = [line for line in text.splitlines() if "test\\_A\\-1" in line]
    assert len(rows) == 1
    assert "expected 1\\.0, got 2\\.0" in rows[0] and "| 4 |" in rows[0]
    assert rows[0].endswith("| 3 of 4, the first s1 |")
    [b2] = [line for line in text.splitlines() if "test\\_B\\-2" in line]
    assert b2.endswith(" only |") and "| submission 0=HYPERLINK\\(&quot;http" in b2
    bad = text.split("## Submissions not fully graded")[1]
    assert "| s9 | two  \\# a heading | missing files |" in bad


def test_progress_lines_print_control_characters_escaped(capsys):
    sub = submissions.Submission("\x1b[2J" + UNICODE_ID, None, [HOSTILE[11]], [], [])
    report.progress(3, 7, sub, job.record_of(sub, job.Inspection("k", [], []), job.MISSING,
                                             "folder " + HOSTILE[5] + "\r\x1b[1A"))
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and control_characters(out) == []
    assert out.startswith("[3/7] \\x1b[2J" + UNICODE_ID + " (\\x1b]0;pwned\\x07")
    assert out.rstrip("\n").endswith("\\x0d\\x1b[1A")


# ---------------------------------------------------------------- 26.4: real exports
RUBY = """submission_1001:
  :submitters:
  - :name: Ada Lovelace
    :sid: '007'
    :email: ada@example.edu
  :created_at: 2026-12-01 10:00:00.000000000 +00:00
  :score: 0.0
submission_1002:
  :submitters:
    - :name: 'Bo ''B'' Li'
      :sid: 007
      :email: "bo\\u00e9@example.edu"
  :history: []
submission_1003:
  :submitters:
  - :name: No
    :sid: '1e3'
    :email:
  :results:
    :output: >-
      two
      lines
"""


def test_metadata_is_read_by_yaml_s_safe_loader_folded_and_quoted():
    data = export.parse(RUBY)
    assert export.submitters(data["submission_1001"]) == [
        ("Ada Lovelace", "ada@example.edu", "007")]
    assert export.submitters(data["submission_1002"]) == [
        ("Bo 'B' Li", "boé@example.edu", "007")]        # plain 007 stays text
    assert export.submitters(data["submission_1003"]) == [("No", "", "1e3")]
    assert data["submission_1003"][":results"][":output"] == "two lines"
    tagged = export.parse("submission_1: !ruby/hash:Hash\n  :submitters:\n  - !ruby/object:U\n"
                          "    :name: !!python/object/apply:os.system ['echo no']\n")
    assert export.submitters(tagged["submission_1"]) == [("['echo no']", "", "")]  # data only
    long_name = "Ada " + " ".join(f"#tag{k}" for k in range(12)) + ": 'q' \"d\" é"
    for name in (long_name, long_name + " \x1b[31m\t"):          # single, double quoted
        folded = yaml.safe_dump({"submission_7": {":submitters": [{":name": name}]}},
                                width=30, allow_unicode=True)
        assert re.search(r"\n +(\\ )?#tag", folded)    # an emitter's continuation lines
        assert export.submitters(export.parse(folded)["submission_7"])[0][0] == name


@pytest.mark.parametrize("text, named", [
    ("submission_1: {}\nsubmission_2: {}\nsubmission_1:\n  :score: 1\n",
     "'submission_1' appears twice (lines 1 and 3)"),
    ("submission_1:\n  :submitters:\n  - :name: A\n    :sid: '1'\n    :name: B\n",
     "':name' appears twice (lines 3 and 5)"),
    ("submission_1:\n  :submitters: [\n", "line 3"),
    ("- submission_1\n", "a mapping of submissions"),
    ("grades: {}\n", "'grades' is not a submission_<id> entry"),
    ("submission_.work: {}\n", "'.work': an id must be a folder name"),
    ("submission_grades.csv: {}\n", "'grades.csv': the name of a file of --out DIR"),
])
def test_bad_metadata_refuses_the_class_in_one_line(tmp_path, text, named):
    (tmp_path / "class").mkdir()
    (tmp_path / "class" / export.NAME).write_text(text)
    proc = class_command(tmp_path / "class", tmp_path / "out", tmp_path / "key")
    assert proc.returncode == 2 and proc.stdout == ""
    [line] = proc.stderr.strip().splitlines()
    assert line.startswith("grade: error:") and named in line, line


def test_any_id_a_folder_can_hold_in_natural_order(tmp_path, capsys):
    for name in ("zoe", "al10", "al9", "x²", ".hidden", UNICODE_ID, LONG_ID, "=1+1"):
        (tmp_path / "class" / name).mkdir(parents=True)
    os.mkdir(os.fsencode(tmp_path / "class") + b"/not\xffutf8")
    subs = submissions.discover(tmp_path / "class", tmp_path / "class" / "out")
    assert [s.id for s in subs] == [LONG_ID, "=1+1", "al9", "al10", "not\udcffutf8", "x²",
                                    "zoe", UNICODE_ID]
    records = {s.id: job.record_of(s, job.Inspection("k", [], []), job.MISSING, s.id)
               for s in subs}
    for sub in subs:                                   # each output takes every id
        report.progress(1, len(subs), sub, records[sub.id])
    gradebook.write_grades(tmp_path, subs, records)
    report.write_report(tmp_path, subs, records, tmp_path / "class", False)
    with open(tmp_path / "grades.csv", newline="", encoding="utf-8") as f:
        ids = [row["id"] for row in csv.DictReader(f)]
    assert ids == [LONG_ID, "'=1+1", "al9", "al10", "not\\udcffutf8", "x²", "zoe", UNICODE_ID]
    assert "| notutf8 |" in (tmp_path / "REPORT.md").read_text()
    assert "not\\udcffutf8: missing files" in capsys.readouterr().out
    (tmp_path / "export" / f"submission_{LONG_ID}").mkdir(parents=True)
    (tmp_path / "export" / export.NAME).write_text(
        f"submission_{UNICODE_ID}: {{}}\nsubmission_{LONG_ID}:\n  :submitters: []\n")
    subs = submissions.discover(tmp_path / "export")
    assert [s.id for s in subs] == [LONG_ID, UNICODE_ID]
    assert subs[0].path.name == f"submission_{LONG_ID}" and subs[1].path is None


# ---------------------------------------------------------------- 26.5: the cache
def test_the_key_covers_tests_data_stubs_reference_grader_options(tmp_path, monkeypatch):
    tree = tmp_path / "tree"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "instructor")
    shutil.copytree(ROOT / "aerial_mobility", tree / "aerial_mobility",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    shutil.copytree(ROOT / "tests", tree / "tests", ignore=ignore)
    for name in ("2d.py", "quadrotor.py", "pyproject.toml", "README.md"):
        shutil.copyfile(ROOT / name, tree / name)
    monkeypatch.setattr(cache, "ROOT", tree)
    key = cache.grader_key(None, {"time_limit": 60})
    assert key == cache.grader_key(None, {"time_limit": 60}) and len(key) == 64
    data = tree / "tests" / "data"
    npz = sorted(data.glob("*.npz"))[0]
    original = npz.read_bytes()
    with np.load(npz, allow_pickle=False) as arrays:
        changed = {k: arrays[k] for k in arrays.files}
    first = next(k for k, v in changed.items() if v.dtype.kind == "f" and v.size)
    changed[first] = changed[first] + 1e-3            # the tabulated answers change
    np.savez(npz, **changed)
    keys = {"npz": cache.grader_key(None, {"time_limit": 60})}
    npz.write_bytes(original)
    assert cache.grader_key(None, {"time_limit": 60}) == key
    edits = {"stubs": data / "stubs.json", "reference": tree / "aerial_mobility" / "quadrotor.py",
             "grader": tree / "aerial_mobility" / "instructor" / "grading" / "results.py",
             "tests": tree / "tests" / "feedback.py"}
    for name, path in edits.items():
        before = path.read_bytes()
        path.write_bytes(before + b"\n")
        keys[name] = cache.grader_key(None, {"time_limit": 60})
        path.write_bytes(before)
    keys["options"] = cache.grader_key(None, {"time_limit": 61})
    keys["hidden"] = cache.grader_key(grading.HIDDEN_TESTS, {"time_limit": 60})
    assert all(k != key for k in keys.values()) and len(set(keys.values())) == len(keys), keys
    (tree / "README.md").write_text("decides no grade\n")
    assert cache.grader_key(None, {"time_limit": 60}) == key


def test_the_content_hash_covers_the_students_files_only(tmp_path):
    sub = submissions.Submission("s", tmp_path / "s")
    write_files(sub.path, ROOT)
    first = job.inspect(sub, "key")
    assert not first.missing and not first.syntax and not first.error
    assert job.inspect(sub, "other key").key != first.key
    (sub.path / "notes.txt").write_text("not graded\n")     # a file the grade does not take
    assert job.inspect(sub, "key").key == first.key
    (sub.path / Q2D).write_text((sub.path / Q2D).read_text() + "\ndef broken(:\n")
    second = job.inspect(sub, "key")
    assert second.key != first.key and second.syntax[0].startswith(f"{Q2D.as_posix()} line")
    (sub.path / Q2D).unlink()
    (sub.path / Q2D).mkdir()
    assert job.inspect(sub, "key").missing == [
        f"{Q2D.as_posix()} in the submission is a directory, not a regular file"]
    shutil.rmtree(sub.path / Q2D)
    assert job.inspect(sub, "key").missing == [f"{Q2D.as_posix()} not submitted"]
    for where in ("a", "b"):
        write_files(sub.path / where, ROOT)
    assert "submit one" in job.inspect(sub, "key").error


def test_a_stored_grade_is_kept_only_signed_and_scored_right(tmp_path):
    secret = cache.load_secret(tmp_path / "cfg" / "classgrade.key")
    assert (tmp_path / "cfg" / "classgrade.key").stat().st_mode & 0o777 == 0o600
    assert cache.load_secret(tmp_path / "cfg" / "classgrade.key") == secret   # made once
    sub = submissions.Submission("s1", None)
    path = tmp_path / "out" / "s1" / "results.json"
    honest = record(sub, ["A-1", "B-3"], {"A-1": "expected 1, got 2"})
    cache.store_record(path, honest, secret)
    kept = cache.cached_record(path, "key", secret, "s1")
    assert kept is not None and kept["total"] == honest["total"] == 100 - 10 - 15
    assert cache.cached_record(path, "another key", secret, "s1") is None
    assert cache.cached_record(path, "key", secret, "s2") is None

    def edited(change, resign=None):
        data = json.loads(path.read_text())
        change(data)
        if resign is not None:
            data = cache.sign(data, resign)
        path.with_name("edited.json").write_text(json.dumps(data))
        return cache.cached_record(path.with_name("edited.json"), "key", secret, "s1")

    def full_marks(data):
        data["total"] = 100.0
        for p in data["problems"]:
            p["points"] = p["max_points"]
    assert edited(lambda d: None) is not None          # unchanged: kept
    assert edited(full_marks) is None                  # edited in DIR: the HMAC says so
    assert edited(full_marks, resign=b"x" * 32) is None            # not the class's key
    assert edited(full_marks, resign=secret) is None   # signed, but not what the tests score

    def all_passed(data):
        full_marks(data)
        for t in data["tests"]:
            t["outcome"], t["reason"] = "passed", ""
    assert edited(all_passed, resign=b"y" * 32) is None
    assert edited(all_passed, resign=secret)["total"] == 100     # only the key makes it
    with pytest.raises(submissions.ClassError, match="outside the folder of results"):
        cache.load_secret(tmp_path / "out" / "key", tmp_path / "out")


def test_statuses_follow_the_first_rule_that_applies():
    inspection = job.Inspection("k", [], [])
    timed = grade_of({"A-1": "failed"}, {"A-1": "time limit of the whole grade reached"})
    assert job.classify(timed, inspection, False)[0] == job.TIMED_OUT
    short = grade_of({})
    short.tests = [t for t in short.tests if t.problem != "B-2"]
    status, reason = job.classify(short, inspection, False)
    assert status == job.NO_IMPORT and f"{PUBLIC_POINTS['B-2']:g} points" in reason
    missing = job.Inspection("k", ["aerial_mobility/trajectories.py not submitted"], [])
    assert job.classify(grade_of({}), missing, False)[0] == job.MISSING
    assert job.classify(grade_of({}), inspection, False) == (job.GRADED, "")


# ---------------------------------------------------------------- a class, end to end
def write_files(folder, source, edit=None):
    for rel in STUDENT:
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source / rel, folder / rel)
    if edit:
        edit(folder)


def class_command(export_dir, out, key, *extra, wait=True, tmp=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if tmp is not None:
        env["TMPDIR"] = str(tmp)
    args = [sys.executable, "-m", "aerial_mobility.instructor.grade", str(export_dir),
            "--class", "--out", str(out), "--secret-file", str(key), "--time-limit",
            str(TIME_LIMIT), *extra]
    if not wait:
        return subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
    return subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=1800)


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


NAME_1001 = '=HYPERLINK(\\"http://evil.example\\",\\"click\\") \\e]0;pwned\\a'   # YAML's escapes
NAME_LONG = "Long " + " ".join(f"#part{k}" for k in range(20))


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    """A Gradescope export of four graded the way the instructor would: the solution under
    hostile names, the release (a student who did nothing) under a 240-character id, the
    solution with a syntax error in its 2D file under a unicode id, and a submission the
    metadata lists without a folder."""
    top = tmp_path_factory.mktemp("class")
    (top / "tmp").mkdir()
    release = top / "release"
    proc = subprocess.run([sys.executable, "-m", "aerial_mobility.instructor.release",
                           str(release)], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    exp = top / "export"
    write_files(exp / "submission_1001" / "my-project", ROOT)
    write_files(exp / f"submission_{LONG_ID}", release)
    write_files(exp / f"submission_{UNICODE_ID}" / "=cmd|x", ROOT,
                lambda f: (f / Q2D).write_text((f / Q2D).read_text() + "\ndef broken(:\n"))
    metadata = yaml.safe_dump({
        "submission_1001": {":submitters": [{":name": "placeholder", ":sid": "=1+1",
                                             ":email": "@SUM(1)"}]},
        f"submission_{LONG_ID}": {":submitters": [{":name": NAME_LONG, ":sid": "007"}]},
        f"submission_{UNICODE_ID}": {":submitters": [{":name": "<script>x</script>"}]},
        "submission_1009": {":submitters": [{":name": "Cy Absent"}]}},
        width=40, allow_unicode=True)
    metadata = metadata.replace("placeholder", f'"{NAME_1001}"')
    (exp / export.NAME).write_text(metadata)
    out = top / "out"
    proc = class_command(exp, out, top / "key", "--workers", "2", tmp=top / "tmp")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with open(out / "grades.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return {"top": top, "export": exp, "out": out, "proc": proc, "key": top / "key",
            "rows": {r["id"]: r for r in rows}, "order": [r["id"] for r in rows]}


def test_a_class_with_hostile_names_long_and_unicode_ids(graded):
    rows, proc = graded["rows"], graded["proc"]
    assert graded["order"] == ["1001", "1009", LONG_ID, UNICODE_ID]
    assert {i: r["status"] for i, r in rows.items()} == {
        "1001": "graded", "1009": "missing files", LONG_ID: "graded",
        UNICODE_ID: "does not import"}
    assert float(rows["1001"]["total"]) == 100 and float(rows[LONG_ID]["total"]) == 0
    slip = rows[UNICODE_ID]
    # a syntax error in quadrotor_2d.py costs exactly the problems of that file (A-1..A-3)
    assert {p: float(slip[p]) for p in POINTS} == {
        p: (0.0 if p in ("A-1", "A-2", "A-3") else float(points)) for p, points in POINTS.items()}
    assert float(slip["total"]) == 70 and "line" in slip["reason"]
    assert float(rows["1009"]["total"]) == 0 and "no folder" in rows["1009"]["reason"]
    assert rows["1001"]["name"] == "'" + '=HYPERLINK("http://evil.example","click") ' \
        "\\x1b]0;pwned\\x07"
    assert (rows["1001"]["sid"], rows["1001"]["email"]) == ("'=1+1", "'@SUM(1)")
    assert rows[LONG_ID]["name"] == NAME_LONG and rows[LONG_ID]["sid"] == "007"
    assert control_characters(proc.stdout) == [] and "\\x1b]0;pwned" in proc.stdout
    assert "4 submissions, 0 already graded, 4 to grade (1 with no code to run) on 2 " \
        "workers" in proc.stdout
    assert not list((graded["top"] / "tmp").iterdir())          # nothing left in its TMPDIR
    text = (graded["out"] / "REPORT.md").read_text()
    assert control_characters(text) == [] and "<" not in text
    for ident in rows:
        path = graded["out"] / ident / "results.json"
        stored = json.loads(path.read_text())
        assert stored["signature"].startswith("hmac-sha256:")
        secret = cache.load_secret(graded["key"], create=False)
        assert cache.cached_record(path, stored["class"]["key"], secret, ident) is not None
    assert not mine(graded["top"])                     # nothing left running


def test_a_rerun_grades_nothing_and_writes_the_same_gradebook(graded):
    before = (graded["out"] / "grades.csv").read_bytes()
    proc = class_command(graded["export"], graded["out"], graded["key"], tmp=graded["top"] / "tmp")
    assert proc.returncode == 0, proc.stderr
    assert "4 already graded, 0 to grade" in proc.stdout
    assert not list((graded["top"] / "tmp").iterdir())
    assert (graded["out"] / "grades.csv").read_bytes() == before


def test_an_edited_result_is_regraded(graded, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(graded["out"], out)
    for ident in ("1009", UNICODE_ID):                 # no folder; a syntax error
        path = out / ident / "results.json"
        data = json.loads(path.read_text())
        data["total"] = 100.0
        for p in data["problems"]:
            p["points"] = p["max_points"]
        path.write_text(json.dumps(data))
    proc = class_command(graded["export"], out, graded["key"], tmp=graded["top"] / "tmp")
    assert proc.returncode == 0, proc.stderr
    assert "2 already graded, 2 to grade (1 with no code to run) on 1 workers" in proc.stdout
    assert (out / "grades.csv").read_bytes() == (graded["out"] / "grades.csv").read_bytes()


def test_killed_mid_class_a_rerun_grades_only_what_is_missing(graded, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(graded["out"], out)
    (out / UNICODE_ID / "results.json").unlink()
    (out / "grades.csv").unlink()
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    proc = class_command(graded["export"], out, graded["key"], wait=False, tmp=tmp)
    deadline = time.monotonic() + 900
    while not list(tmp.glob("am_grade_*")):            # its grade has started
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)                # the class process, mid-class
    proc.communicate()
    finished = (out / UNICODE_ID / "results.json").exists()
    deadline = time.monotonic() + 60                   # its workers stop their grades
    while (mine(tmp) or mine(out) or list(tmp.iterdir())) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not mine(tmp) and not mine(out) and not list(tmp.iterdir())
    rerun = class_command(graded["export"], out, graded["key"], tmp=tmp)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{3 + finished} already graded, {1 - finished} to grade" in rerun.stdout
    assert (out / "grades.csv").read_bytes() == (graded["out"] / "grades.csv").read_bytes()
    assert not list(tmp.iterdir())


def test_bad_input_is_one_line(tmp_path):
    (tmp_path / "class" / "s1").mkdir(parents=True)
    cases = [((tmp_path / "nope", tmp_path / "o", tmp_path / "key"), "not a directory"),
             ((tmp_path / "class", tmp_path / "o", tmp_path / "o" / "key"),
              "outside the folder of results"),
             ((tmp_path / "class", tmp_path / "o", tmp_path / "key", "--workers", "0"),
              "--workers"),
             ((tmp_path / "class", tmp_path / "o", tmp_path / "key", "--user", "nobody"),
              "unrecognized arguments: --user")]
    for args, named in cases:
        proc = class_command(*args)
        assert proc.returncode == 2 and proc.stdout == ""
        [line] = proc.stderr.strip().splitlines()[-1:]
        assert named in line, proc.stderr
