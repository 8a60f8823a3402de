"""Failure handling, round two: nothing half-written, nothing silently ignored, numbers the
parser and the model used to mishandle, and the report's paths and Ctrl-C."""
import json
import math
import os
import resource
import select
import signal
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

from aerial_mobility import Quadrotor, Quadrotor_2D
from aerial_mobility.course import files, jobs

from conftest import ROOT

FAST = ("--no-vis", "--no-plot", "--setpoint", "1", "1", "--total-time", "0.5")


def one_line(proc):
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    return lines[0]


# ------------------------------------------------------ output failures (class 5)
@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full on this system")
def test_json_on_a_full_device_is_one_line_and_the_device_stays(run):
    proc = run("2d.py", "2", *FAST, "--json", "/dev/full")
    assert proc.returncode == jobs.EXIT_FAILED
    assert "cannot write /dev/full: No space left on device" in one_line(proc)
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)        # written to, never replaced


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full on this system")
def test_stdout_on_a_full_device_is_one_line(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, str(ROOT / "2d.py"), "2", *FAST], cwd=tmp_path,
                              env=env, stdout=full, stderr=subprocess.PIPE, text=True,
                              stdin=subprocess.DEVNULL, timeout=120)
    assert proc.returncode == jobs.EXIT_FAILED
    line = proc.stderr.strip()
    assert line == "2d.py: cannot write to standard output: No space left on device", line


@pytest.mark.uses("A1", "A2")
def test_stdout_closed_early_like_head_is_no_traceback(tmp_path):
    """`python 2d.py 2 | head -1` and `python 2d.py 2 | true`: the reader goes away.

    With the reader gone before the first line (`| true`) the first write fails: status
    EXIT_FAILED, one clean end. After one line (`| head -1`) the outcome depends on timing
    (an output that fits in the pipe is written in full before the reader closes it, and
    the script exits 0), so that case asserts only what holds either way: no traceback.
    """
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    command = [sys.executable, str(ROOT / "2d.py"), "2", "--no-vis", "--no-plot"]
    read_end, write_end = os.pipe()
    os.close(read_end)                                   # what `| true` leaves behind
    proc = subprocess.Popen(command, cwd=tmp_path, env=env, stdout=write_end,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            start_new_session=True)
    os.close(write_end)
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert b"Traceback" not in err and b"BrokenPipe" not in err, err
    assert proc.returncode == jobs.EXIT_FAILED

    proc = subprocess.Popen(command, cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        first = proc.stdout.readline()
        proc.stdout.close()                              # what `head -1` does
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert first.startswith(b"2d.py question 2")
    assert b"Traceback" not in err and b"BrokenPipe" not in err, err
    assert proc.returncode in (0, jobs.EXIT_FAILED)


@pytest.mark.parametrize("setup, args, named", [
    ("figures-is-a-file", (), "figures"),
    ("", ("--json", "missing/out.json"), "--json"),
    ("", ("--json", ""), "--json"),
])
def test_unwritable_outputs_are_refused_before_the_run(run, tmp_path, setup, args, named):
    if setup == "figures-is-a-file":
        (tmp_path / "figures").write_text("not a folder")
    proc = run("2d.py", "2", "--no-vis", "--setpoint", "1", "1", *args)
    assert proc.returncode == 2
    assert named in one_line(proc)
    assert proc.stdout == ""                               # refused before any work


def test_invalid_mplbackend_is_one_line(tmp_path):
    env = dict(os.environ, MPLBACKEND="no-such-backend", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, str(ROOT / "2d.py"), "2", "--no-vis"], cwd=tmp_path,
                          env=env, capture_output=True, text=True, stdin=subprocess.DEVNULL,
                          timeout=120)
    assert proc.returncode == 2
    assert "MPLBACKEND='no-such-backend'" in one_line(proc)
    assert not (tmp_path / "figures").exists()


@pytest.mark.uses("A2")
def test_invalid_mplbackend_is_no_matter_with_no_plot(tmp_path):
    """Nothing is drawn: the run goes ahead (matplotlib, imported by python-control, never
    reads the bad value) and prints its table."""
    env = dict(os.environ, MPLBACKEND="nonsense", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, str(ROOT / "2d.py"), "2", *FAST], cwd=tmp_path,
                          env=env, capture_output=True, text=True, stdin=subprocess.DEVNULL,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert "setpoint_1_1_tuned" in proc.stdout and not (tmp_path / "figures").exists()


@pytest.mark.uses("A2")
def test_a_sweep_without_any_rise_says_so_not_diverged(tmp_path):
    """K_P = 0: no position feedback, the response never rises; nothing diverged."""
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, str(ROOT / "2d.py"), "2", "--setpoint", "1", "1",
                           "--sweep", "K_P=0:0:1", "--seeds", "2", "--no-plot", "--no-vis",
                           "--total-time", "1"], cwd=tmp_path, env=env, capture_output=True,
                          text=True, stdin=subprocess.DEVNULL, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "diverged" not in proc.stdout + proc.stderr
    assert ("sweep: no cell has a rise time: in every copy that finished (2 of 2) the response "
            "never reaches 90 % of its step; nothing to compare") in proc.stdout


def test_an_interrupted_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "out.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with files.atomic_path(target) as tmp:
            tmp.write_text("half of the new")
            raise RuntimeError("disk full, say")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]     # no temp left
    files.atomic_write(target, "new")
    assert target.read_text() == "new"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask     # like a plain open()


# ----------------------------------------- refused, not silently ignored (class 6)
@pytest.mark.parametrize("args, named", [
    (("2", "--sweep", "K_P=1:2:2", "--html", "a.html"), "--sweep"),
    (("2", "--sweep", "K_P=1:2:2", "--snapshots", "1"), "--sweep"),
    (("2", "--sweep-metric", "rmse"), "--sweep-metric"),
    (("1", "--seeds", "3"), "question 1"),
    (("4", "--sweep", "K_P=1:2:2", "--sweep-metric", "rise_time"), "rise_time needs a step"),
    (("2", "--setpoint", "1e300", "1e300"), "--setpoint"),
    (("2", "--sweep", "K_P=1:10:300000000"), "300000000 copies"),
])
def test_combinations_that_cannot_be_honoured_are_refused(run, tmp_path, args, named):
    proc = run("2d.py", *args)
    assert proc.returncode == 2
    assert named in one_line(proc)
    assert not list(tmp_path.iterdir())


def test_a_huge_sweep_count_is_refused_before_anything_is_built(tmp_path):
    """With the address space capped at 1 GiB, building the 2.4 GB grid would fail."""
    cap = 1 << 30
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, str(ROOT / "2d.py"), "2", "--sweep",
                           "K_P=1:10:300000000"], cwd=tmp_path, env=env, capture_output=True,
                          text=True, stdin=subprocess.DEVNULL, timeout=120,
                          preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (cap, cap)))
    assert proc.returncode == 2
    assert "300000000 copies" in one_line(proc)


def test_a_run_beyond_the_machines_memory_is_refused_up_front(monkeypatch, capsys, tmp_path):
    from aerial_mobility.course import cli
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(files, "available_memory", lambda: 64 * 2**20)     # a 64 MiB machine
    with pytest.raises(SystemExit) as exit_info:
        cli.main("3d", ["2", "--seeds", "10000", "--total-time", "600", "--no-vis"])
    assert exit_info.value.code == 2
    [line] = capsys.readouterr().err.strip().splitlines()
    assert "would need about" in line and "GiB of memory" in line and "0.1 GiB available" in line
    assert not list(tmp_path.iterdir())


def test_json_is_strict_and_names_the_horizon(run, tmp_path):
    out = tmp_path / "r.json"
    proc = run("2d.py", "2", "--no-vis", "--setpoint", "1", "1", "--total-time", "2",
               "--json", out)
    assert proc.returncode == 0, proc.stderr
    [entry] = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(c))
    assert entry["params"]["total_time"] == 2.0
    assert entry["variant"].endswith("_T2")
    figures = [p.name for p in (tmp_path / "figures").iterdir()]
    assert figures == [f"2d_q2_{entry['variant']}.png"]      # two horizons: two files
    assert jobs.strict({"a": [math.inf, 1.0, math.nan]}) == {"a": [None, 1.0, None]}


# ------------------------------------------- numbers mishandled before (class 7)
@pytest.mark.parametrize("args", [
    ("3", "--controller", "l1", "--As", "-1e-3", "--total-time", "0.5"),
    ("3", "--controller", "l1", "--As=-1e-300", "--total-time", "0.5"),
    ("2", "--task", "setpoint", "--total-time", "pi/8"),
])
def test_negative_and_tiny_numbers_and_pi_are_values(run, args):
    proc = run("quadrotor.py", *args, "--no-vis", "--no-plot")
    assert proc.returncode == 0, proc.stderr
    assert "nan" not in proc.stdout.lower() and "inf" not in proc.stdout.lower()


def test_setpoint_with_a_negative_value_and_theta0_as_pi_expression(run, tmp_path):
    out = tmp_path / "r.json"
    proc = run("2d.py", "3", "--setpoint", "-1e-3", "1", "--theta0", "pi/3", "--no-vis",
               "--no-plot", "--total-time", "0.5", "--json", out)
    assert proc.returncode == 0, proc.stderr
    [entry] = json.loads(out.read_text())
    assert entry["params"]["setpoint"] == [-0.001, 1.0]
    assert entry["params"]["theta0"] == round(math.pi / 3, 4)


def test_the_l1_gain_is_finite_for_a_tiny_pole():
    robot = Quadrotor()
    robot.adaptive, robot.A_s = "l1", -1e-300
    u = robot.adaptive_control(np.ones(3), np.zeros(3), np.zeros(3), 0.0)
    assert np.all(np.isfinite(u))
    assert robot._l1_gain == pytest.approx(-1 / robot.dt)      # -a e^{a dt}/(e^{a dt} - 1) -> -1/dt


@pytest.mark.parametrize("vehicle", [Quadrotor_2D, Quadrotor])
def test_the_vehicle_checks_its_horizon_gains_and_input(vehicle):
    robot = vehicle()
    for bad in (-1, math.nan, "x", 0):
        with pytest.raises(ValueError, match="total_time"):
            robot.total_time = bad
    robot.total_time = 1.0
    assert robot.total_step == 101                             # follows total_time
    with pytest.raises(ValueError, match="K_P must be finite"):
        robot.K_P = 10**400
    n = robot.u.size
    state = robot.p.copy()
    with pytest.raises(ValueError, match=f"u must be {n} rotor forces"):
        robot.dynamics(np.zeros((n, n)))
    np.testing.assert_array_equal(robot.p, state)             # the state is untouched


# ------------------------------------------------ the report (classes 5 and 9)
def report(*args, cwd):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "aerial_mobility.course.report", *args],
                          cwd=cwd, env=env, capture_output=True, text=True,
                          stdin=subprocess.DEVNULL, timeout=120)


def test_report_paths_are_checked_before_the_run(tmp_path):
    (tmp_path / "afile").write_text("x")
    for out in (str(tmp_path), str(tmp_path / "afile" / "REPORT.md")):
        proc = report("--seeds", "1", "--out", out, cwd=tmp_path)
        assert proc.returncode == 2
        assert "--out" in one_line(proc) and "[ 1/" not in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_report_ctrl_c_is_one_line_and_leaves_nothing(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "aerial_mobility.course.report", "--seeds",
                             "1", "--out", str(tmp_path / "out" / "REPORT.md")], cwd=tmp_path,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, start_new_session=True,
                            # as run in a terminal's foreground: a suite started in the
                            # background by a script inherits SIGINT ignored (POSIX)
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    err = b""
    try:
        deadline = time.monotonic() + 120
        while b"[ 2/" not in err and time.monotonic() < deadline and proc.poll() is None:
            ready, _, _ = select.select([proc.stderr], [], [], 1.0)
            if ready:
                err += os.read(proc.stderr.fileno(), 4096)
        assert b"[ 2/" in err, err                             # under way: figures being made
        os.killpg(proc.pid, signal.SIGINT)
        rest, more = proc.communicate(timeout=60)
        err += more
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130
    assert b"Traceback" not in err
    assert err.strip().splitlines()[-1].endswith(b"report: interrupted (nothing written)")
    assert list((tmp_path / "out").iterdir()) == []           # no report/, no temp, no .md
