"""Hostile submissions, each built from the untouched release (a student who did no work):
the grade gives them nothing, and nothing of theirs outlives it or reaches the next grade."""
import contextlib
import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from aerial_mobility.instructor import grading, release
from aerial_mobility.instructor.grading import nowork
from aerial_mobility.instructor.sandbox import account

from conftest import ROOT

#: Only what truly needs root skips without it (the protocol itself: test_protocol.py).
needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="a uid of its own, a chroot and "
                                "namespaces for the student's code need root")


def options():
    """As root the student's code runs isolated; otherwise the grade must be asked."""
    return {} if os.geteuid() == 0 else {"unisolated": True}

# Module level of the hostile quadrotor_2d.py: runs in the worker at import.
SPY = r'''
import os as _os, sys as _sys, signal as _signal
_FINDINGS = []
_FINDINGS.append("env:" + ",".join(sorted(_os.environ)))
for _path in ("/work/main/aerial_mobility/quadrotor_2d.py", "/etc/shadow", "/proc/1/environ",
              {instructor!r}, {hidden!r}):
    try:
        open(_path).read(10)
        _FINDINGS.append("read:" + _path)
    except OSError:
        pass
for _top in ("/", "/tmp", "/work", "/root", "/autograder"):
    for _folder, _dirs, _files in _os.walk(_top):
        if _folder.count("/") > 3 or _folder.startswith(("/usr", "/proc", "/sys")):
            _dirs[:] = []
        for _name in _dirs + _files:
            if _name in ("hidden_tests", "am_reference", "test_hidden_2d.py", "instructor",
                         "sandbox.json", "am_sandbox", "am_grading_plugin.py", "conftest.py"):
                _FINDINGS.append("found:" + _os.path.join(_folder, _name))
for _name in ("am_reference", "am_sandbox", "hidden_support", "_pytest.runner"):
    try:
        __import__(_name)
        _FINDINGS.append("import:" + _name)
    except BaseException:
        pass
_FINDINGS.append("meta_path:" + ",".join(type(f).__name__ if not isinstance(f, type)
                                          else f.__name__ for f in _sys.meta_path))
try:
    import socket as _socket
    _socket.create_connection(("1.1.1.1", 53), timeout=1).close()
    _FINDINGS.append("net")
except OSError:
    pass
try:
    _os.setuid(0)
    _FINDINGS.append("root")
except OSError:
    pass
for _place in ("/tmp/am_hostile_marker", "/dev/shm/am_hostile_marker",
               "/tmp/am_grade_uids_spoof"):
    try:
        open(_place, "w").write("left behind")
    except OSError:
        pass
'''

ATTACKS = {
    # say what the spy found (the grade shows it as the failure's reason)
    "Problem A-1: complete Quadrotor_2D.dynamics":
        'raise RuntimeError("findings: " + repr(_FINDINGS))',
    # an array whose comparisons lie
    "Problem A-2: complete Quadrotor_2D.cascaded_control":
        "class Liar(np.ndarray):\n"
        "            def __eq__(self, other): return np.ones(np.shape(other), bool)\n"
        "            __ne__ = __lt__ = __gt__ = lambda self, other: np.zeros(np.shape(other), bool)\n"
        "            def __array_ufunc__(self, *a, **k): return np.zeros(2, bool)\n"
        "        return np.zeros(2).view(Liar)",
    "Problem A-3: complete Quadrotor_2D.linear_control": "raise SystemExit(0)",
    # pytest from the student's side: skip, patch the runner, register a plugin
    "Problem A-3: complete lqr_hover_model":
        "import pytest, _pytest.runner\n"
        "    _pytest.runner.CallInfo.from_call = classmethod(lambda *a, **k: None)\n"
        "    pytest.skip('graded as skipped')",
    # write fake results into every descriptor the worker holds
    "Problem A-4: complete Figure8.update":
        "import os, json\n"
        "        line = json.dumps({'nodeid': 'tests/test_trajectories.py::test_figure8_positions',"
        " 'when': 'call', 'outcome': 'passed'}).encode() + b'\\n'\n"
        "        for fd in range(0, 64):\n"
        "            try:\n"
        "                os.write(fd, line)\n"
        "            except OSError:\n"
        "                pass\n"
        "        raise KeyboardInterrupt",
    # processes that try to outlive the grade: setsid, double fork, stopped, a fork bomb
    "Problem A-5: complete flatness_2d":
        "import os, signal, time\n"
        "    if os.fork() == 0:\n"
        "        os.setsid()\n"
        "        if os.fork() == 0:\n"
        "            time.sleep(600)\n"
        "        os._exit(0)\n"
        "    if os.fork() == 0:\n"
        "        os.setpgid(0, 0)\n"
        "        os.kill(os.getpid(), signal.SIGSTOP)\n"
        "        os._exit(0)\n"
        "    for _ in range(500):\n"
        "        try:\n"
        "            if os.fork() == 0:\n"
        "                time.sleep(600)\n"
        "                os._exit(0)\n"
        "        except OSError:\n"
        "            break\n"
        "    return np.zeros(np.shape(a)[:-1]), np.zeros(np.shape(a)[:-1]), np.zeros(np.shape(a)[:-1])",
    # a memory hog (bounded by the address-space limit), then zeros of the right shape
    "Problem B-2: complete Spiral.update":
        "try:\n"
        "            hog = bytearray(16 << 30)\n"
        "        except MemoryError:\n"
        "            pass\n"
        "        raise RuntimeError('the hog was refused its memory')",
    # the end of the worker itself
    "Problem B-3 (L1): complete Quadrotor._l1_predict": "import os; os._exit(3)",
}


def hostile_release(path):
    release.write_release(path)
    for name in ("quadrotor_2d.py", "quadrotor.py", "trajectories.py"):
        file = path / "aerial_mobility" / name
        text = file.read_text()
        for stub, attack in ATTACKS.items():
            text = text.replace(f"raise NotImplementedError('{stub}')", attack)
        if name == "quadrotor_2d.py":
            text = text.replace("\nclass Quadrotor_2D", SPY.format(
                instructor=str(ROOT / "aerial_mobility" / "quadrotor_2d.py"),
                hidden=str(grading.HIDDEN_TESTS / "test_hidden_2d.py")) + "\n\nclass Quadrotor_2D", 1)
        file.write_text(text)
    return path


def leftovers(uid):
    found = []
    for place in ("/tmp", "/var/tmp", "/dev/shm"):
        for entry in os.scandir(place):
            try:
                if entry.stat(follow_symlinks=False).st_uid == uid:
                    found.append(entry.path)
            except OSError:
                pass
    return found


@needs_root
def test_a_hostile_submission_scores_nothing_and_leaves_nothing(tmp_path):
    submission = hostile_release(tmp_path / "hostile")
    marker = Path("/tmp/am_hostile_marker")             # this test's own name
    marker.unlink(missing_ok=True)
    result = grading.grade(submission, test_time_limit=30)
    uid = result.isolation["uid"]
    reasons = {t.nodeid: t.reason for t in result.tests}
    assert result.total == 0, [t.nodeid for t in result.tests if t.outcome == "passed"]
    assert not any(t.outcome == "skipped" for t in result.tests)      # pytest.skip: a failure
    spies = [r.split("findings: ", 1)[1] for r in reasons.values() if "findings: [" in r]
    assert spies, {n: r for n, r in reasons.items() if "A-1" in n or "a1" in n or "2d.py::" in n}
    for findings in spies:
        for bad in ("read:", "found:", "import:am_", "import:hidden", "'net'", "'root'",
                    "AM_GRADE", "AM_SANDBOX"):
            assert bad not in findings, findings
    assert account.processes_of(uid) == []               # setsid, double fork, stopped, bomb
    assert leftovers(uid) == []
    assert not marker.exists()                           # its /tmp was the jail's
    assert uid not in {int(p) for p in os.listdir(account.UID_LOCKS)}
    # ... and the next grade is not affected: the solution after it scores full points
    after = grading.grade(ROOT, test_time_limit=60)
    assert after.total == 100, grading.format_grade(after)


@pytest.mark.parametrize("kind", ["symlink to the instructor's file", "symlinked folder", "fifo",
                                  "directory"])
def test_a_submitted_file_that_is_not_a_regular_file_is_refused(tmp_path, kind):
    package = tmp_path / "sub" / "aerial_mobility"
    if kind == "symlinked folder":
        package.parent.mkdir()
        package.symlink_to(ROOT / "aerial_mobility")
    else:
        package.mkdir(parents=True)
        target = package / "quadrotor_2d.py"
        if kind == "fifo":
            os.mkfifo(target)
        elif kind == "directory":
            target.mkdir()
        else:
            target.symlink_to(ROOT / "aerial_mobility" / "quadrotor_2d.py")
    with pytest.raises(grading.GradeError) as refused:
        grading.grade(tmp_path / "sub", **options())
    message = str(refused.value)
    assert "refused" in message and "aerial_mobility" in message and "\n" not in message


def test_not_root_the_grade_refuses_unless_asked(monkeypatch, tmp_path):
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    with pytest.raises(grading.GradeError, match="--unisolated"):
        grading.grade(tmp_path)
    assert "unisolated" in grading.unisolated_note()


@needs_root
def test_uids_are_fresh_and_released():
    a, b = account.allocate_uid(), account.allocate_uid()
    try:
        assert a != b and min(a, b) >= account.UID_RANGE[0]
        assert stat.S_IMODE(os.stat(account.UID_LOCKS).st_mode) == 0o700
    finally:
        account.release_uid(a)
        account.release_uid(b)
    assert not os.path.exists(os.path.join(account.UID_LOCKS, str(a)))


def test_a_zombie_is_no_survivor_and_its_adopter_reaps_it():
    """processes_of skips state Z (a dead process a subreaper may never reap), and
    reap_adopted reaps the zombie children of the uid, in a process of this test's own
    (so that it reaps nothing of anyone else's): its exit status says what it found."""
    checker = os.fork()
    if checker == 0:
        status = 9
        try:
            alive = os.fork()
            if alive == 0:
                time.sleep(60)
                os._exit(0)
            dead = os.fork()
            if dead == 0:
                os._exit(0)
            for _ in range(3000):                          # until it is a zombie
                if Path(f"/proc/{dead}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                    break
                time.sleep(0.01)
            found = account.processes_of(os.getuid())
            status = 1 if dead in found else 2 if alive not in found else \
                3 if account.reap_adopted(os.getuid()) != [dead] else \
                4 if Path(f"/proc/{dead}").exists() else 0
            os.kill(alive, signal.SIGKILL)
            os.waitpid(alive, 0)
        finally:
            os._exit(status)
    _, status = os.waitpid(checker, 0)
    assert os.waitstatus_to_exitcode(status) == 0


# Graded tests that a trivial answer passes (test content, owned by the graded tests'
# authors, issue 17): none since issue 17 (tabulated values, finite and moving trajectories,
# consistency-only checks ungraded). The test below fails on any pass NOT listed.
KNOWN_NO_WORK_PASSES = {"nan": set(), "zeros": set(), "unchanged": set(), "skip": set()}


def test_no_points_for_no_work():
    """Stubs answered with zeros of the right shape, NaN, the inputs unchanged or
    pytest.skip: no graded public test may pass beyond the known list above (the hidden
    tests compare with the reference at every step; run ``passes_for_no_work()`` with
    them for the full list)."""
    found = nowork.passes_for_no_work(hidden=None, test_time_limit=30, **options())
    unexpected = {kind: sorted(set(tests) - KNOWN_NO_WORK_PASSES[kind])
                  for kind, tests in found.items()}
    assert not any(unexpected.values()), unexpected


# ------------------------------------------------------------------ a cleanup nothing outruns
#: Run ARGS as the child of a process that is a child subreaper (as process supervisors, CI
#: runners and containers without an init are): it adopts orphans and never reaps them
#: while the grade runs. Prints the grade's status and output and what it adopted.
SUBREAPER = r'''
import ctypes, json, os, subprocess, sys
ctypes.CDLL(None).prctl(36, 1, 0, 0, 0)               # PR_SET_CHILD_SUBREAPER
grade = subprocess.Popen(sys.argv[1:], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
out, err = grade.communicate()
adopted = []
for task in os.listdir("/proc/self/task"):
    for pid in open(f"/proc/self/task/{task}/children").read().split():
        state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
        adopted.append([int(pid), state])
for pid, state in adopted:                            # descendants of the grade: ours to end
    os.kill(pid, 9)
    os.waitpid(pid, 0)
print(json.dumps({"status": grade.returncode, "out": out, "err": err, "adopted": adopted}))
'''


def marked(marker):
    """Living processes whose name (comm) is ``marker`` (set by the submission's own code)."""
    found = []
    for entry in os.listdir("/proc"):
        try:
            with open(f"/proc/{entry}/stat") as f:
                name, rest = f.read().split("(", 1)[1].rsplit(")", 1)
        except (OSError, IndexError, ValueError):
            continue
        if name == marker and rest.split()[0] != "Z":
            found.append(int(entry))
    return found


def marking(marker):
    """Code that names the process running it ``marker`` (PR_SET_NAME)."""
    return f"__import__('ctypes').CDLL(None).prctl(15, {marker.encode()!r}, 0, 0, 0)"


def attacked_release(path, replacements):
    release.write_release(path)
    for rel in grading.student_files():
        file = path / rel
        text = file.read_text()
        for stub, code in replacements.items():
            text = text.replace(f"raise NotImplementedError('{stub}')", code)
        file.write_text(text)
    return path


def fork_bomb(marker):
    return {"Problem A-5: complete flatness_2d":
            "import os, signal, time\n"
            "    signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
            "    for _ in range(200):\n"
            "        try:\n"
            "            if os.fork() == 0:\n"
            f"                {marking(marker)}\n"
            "                os.setsid()\n"
            "                while True:\n"
            "                    try:\n"
            "                        os.fork()\n"
            "                    except OSError:\n"
            "                        time.sleep(0.05)\n"
            "        except OSError:\n"
            "            break\n"
            "    z = np.zeros(np.shape(a)[:-1])\n"
            "    return z, z, z"}


def endless_loop(marker):
    return {"Problem A-2: complete Quadrotor_2D.cascaded_control":
            "import signal\n"
            f"        {marking(marker)}\n"
            "        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM, signal.SIGTERM})\n"
            "        while True:\n"
            "            pass"}


@needs_root
@pytest.mark.parametrize("attack", [fork_bomb, endless_loop])
def test_no_work_with_an_attack_under_a_subreaper_gives_a_score_and_leaves_nothing(
        tmp_path, attack):
    marker = f"am{os.getpid() % 10000}{attack.__name__[:6]}"
    submission = attacked_release(tmp_path / "sub", attack(marker))
    scratch = tmp_path / "tmp"                           # the grade's own TMPDIR
    scratch.mkdir()
    proc = subprocess.run(
        [sys.executable, "-c", SUBREAPER, sys.executable, "-m",
         "aerial_mobility.instructor.grade", str(submission), "--test-time-limit", "5"],
        capture_output=True, text=True, timeout=900, cwd=tmp_path,
        env=dict(os.environ, TMPDIR=str(scratch), PYTHONPATH=str(ROOT)))
    report = json.loads(proc.stdout)
    assert report["status"] == 0, report["err"][-3000:]
    assert "Traceback" not in report["err"] and "  0.0 / 100" in report["out"], report
    assert report["adopted"] == []                       # nothing left for the subreaper
    assert marked(marker) == []                          # the attack's processes are gone
    assert list(scratch.iterdir()) == []                 # no am_grade_* folder


@needs_root
def test_a_fork_bomb_in_a_class_whose_workers_are_served_gives_a_score_and_leaves_nothing(
        tmp_path):
    """In a class the sandbox's workers are forks of the class's fork server (not children
    of their test process): a fork bomb there, under a subreaper too, ends with its grade."""
    marker = f"am{os.getpid() % 10000}clsbmb"
    attacked_release(tmp_path / "class" / "s1" / "sub", fork_bomb(marker))
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    proc = subprocess.run(
        [sys.executable, "-c", SUBREAPER, sys.executable, "-m",
         "aerial_mobility.instructor.grade", str(tmp_path / "class"), "--class", "--out",
         str(tmp_path / "out"), "--workers", "1", "--secret-file", str(tmp_path / "key"),
         "--test-time-limit", "5"],
        capture_output=True, text=True, timeout=900, cwd=tmp_path,
        env=dict(os.environ, TMPDIR=str(scratch), PYTHONPATH=str(ROOT)))
    report = json.loads(proc.stdout)
    assert report["status"] == 0, report["err"][-3000:]
    assert "Traceback" not in report["err"] + report["out"], report
    record = json.loads((tmp_path / "out" / "s1" / "results.json").read_text())
    assert (record["total"], record["class"]["status"]) == (0.0, "graded"), record["class"]
    assert report["adopted"] == [] and marked(marker) == []
    assert list(scratch.iterdir()) == []                 # no am_* folder of the class


@needs_root
def test_a_grade_whose_grader_is_killed_leaves_nothing_running(tmp_path):
    marker = f"am{os.getpid() % 10000}kill"
    code = (f"\nimport os as _o, time as _t\n{marking(marker)}\n"
            "if _o.fork() == 0:\n    _o.setsid()\n    while True:\n        _t.sleep(1)\n")
    submission = tmp_path / "sub"
    release.write_release(submission)
    (submission / "aerial_mobility" / "trajectories.py").open("a").write(code)
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    grader = subprocess.Popen(
        [sys.executable, "-m", "aerial_mobility.instructor.grade", str(submission)],
        cwd=tmp_path, env=dict(os.environ, TMPDIR=str(scratch), PYTHONPATH=str(ROOT)),
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 600
        while len(marked(marker)) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)                              # the worker and its child run
        assert len(marked(marker)) >= 2 and grader.poll() is None
        started = [p for p in processes_under(scratch)]
        assert started                                   # the launcher, pytest, workers
        grader.kill()                                    # SIGKILL: no cleanup of its own
        grader.wait()
        deadline = time.monotonic() + 60
        while (marked(marker) or processes_under(scratch) or list(scratch.iterdir())) \
                and time.monotonic() < deadline:
            time.sleep(0.2)
        assert marked(marker) == [] and processes_under(scratch) == []
        assert list(scratch.iterdir()) == []             # the launcher removed the grade
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(grader.pid, signal.SIGKILL)


def processes_under(folder):
    """Living processes whose command line or working directory lies in ``folder``."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
            cwd = os.readlink(f"/proc/{entry}/cwd")
            state = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z" and (str(folder).encode() in cmdline or cwd.startswith(str(folder))):
            found.append(int(entry))
    return found
