"""Bad input and blow-ups: one clear line, exit status 2 (or 3 for a diverged run), no traceback."""
import dataclasses
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aerial_mobility import Quadrotor, Quadrotor_2D
from aerial_mobility.course import cli

# (script, arguments, text the one-line message must contain)
BAD_INVOCATIONS = [
    ("2d", ["7"], "question"),
    ("2d", ["two"], "question"),
    ("2d", [], "question"),
    ("3d", ["4"], "question"),
    ("3d", ["0"], "question"),
    ("2d", ["2", "--gains", "1", "2"], "--gains"),
    ("2d", ["2", "--gains", "1", "2", "3", "4", "5"], "--gains"),
    ("2d", ["2", "--setpoint", "1"], "--setpoint"),
    ("2d", ["3", "--Q", "1", "1", "1", "1", "1"], "--Q"),
    ("2d", ["3", "--R", "1"], "--R"),
    ("2d", ["2", "--gains", "1", "2", "x", "4"], "--gains"),
    ("2d", ["2", "--gains", "1", "nan", "3", "4"], "--gains"),
    ("2d", ["2", "--setpoint", "inf", "1"], "--setpoint"),
    ("2d", ["2", "--gains", "-1", "2", "3", "4"], "--gains: K_P"),
    ("3d", ["2", "--gains", "1", "2", "3", "-4"], "--gains: K_Dtau"),
    ("2d", ["2", "--total-time", "0"], "--total-time"),
    ("2d", ["2", "--total-time", "-3"], "--total-time"),
    ("3d", ["2", "--total-time", "1e6"], "--total-time"),
    ("2d", ["3", "--Q", "1", "1", "1", "1", "1", "-1"], "--Q"),
    ("2d", ["3", "--R", "1", "0"], "--R"),
    ("3d", ["3", "--controller", "l1", "--As", "0.5"], "--As"),
    ("3d", ["3", "--controller", "l1", "--lpf-alpha", "1"], "--lpf-alpha"),
    ("3d", ["3", "--controller", "l1", "--lpf-alpha", "-0.1"], "--lpf-alpha"),
    ("3d", ["3", "--ki", "-1"], "--ki"),
    ("2d", ["2", "--Q", "1", "1", "1", "1", "1", "1"], "question 3"),
    ("2d", ["4", "--reference", "poly"], "question 5"),
    ("2d", ["1", "--gains", "1", "2", "3", "4"], "question 2"),
    ("3d", ["2", "--ki", "2"], "question 3"),
    ("3d", ["3", "--yaw", "ramp"], "question 2"),
    ("2d", ["2", "--json", "/nonexistent-dir/out.json"], "--json"),
    ("3d", ["2", "--html", "/nonexistent-dir/a.html"], "--html"),
    ("2d", ["2", "--json", "/"], "--json"),
    ("3d", ["3", "--controller", "pid"], "--controller"),
    ("3d", ["3", "--disturbance", "wind"], "--disturbance"),
    ("3d", ["3", "--controller", "integral", "--As", "-1"], "--As"),
    ("3d", ["3", "--controller", "l1", "--ki", "2"], "--ki"),
    ("2d", ["3", "--controller", "cascaded", "--Q", "1", "1", "1", "1", "1", "1"], "--Q"),
    ("2d", ["3", "--theta0", "2"], "--theta0"),
    ("2d", ["2", "--seed", "-1"], "--seed"),
    ("2d", ["2", "--snapshots", "100"], "--snapshots"),
    ("2d", ["2", "--no-vis", "--snapshots", "1"], "--snapshots"),
    ("2d", ["2", "--unknown"], "--unknown"),
    ("2d", ["2", "--sweep", "K_X=1:2:3"], "--sweep"),
    ("2d", ["2", "--sweep", "K_P=1:2"], "--sweep"),
    ("2d", ["2", "--sweep", "K_P=1:2:0"], "--sweep"),
    ("2d", ["2", "--sweep", "K_P=1:2:3", "K_P=1:2:3"], "--sweep"),
    ("2d", ["3", "--sweep", "K_P=1:2:3"], "--sweep"),
    ("3d", ["2", "--sweep", "K_I=1:2:3"], "--sweep"),
    ("3d", ["2", "--sweep", "K_P=1:10:200", "K_D=1:10:200"], "--sweep"),
    ("2d", ["2", "--seeds", "0"], "--seeds"),
]


@pytest.mark.parametrize("vehicle, argv, named", BAD_INVOCATIONS,
                         ids=[f"{v}:{' '.join(a)}" for v, a, _ in BAD_INVOCATIONS])
def test_bad_invocation_exits_2_with_one_line(vehicle, argv, named, capsys, tmp_path,
                                              monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        cli.main(vehicle, argv)
    assert exit_info.value.code == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert named in lines[0]
    assert "Traceback" not in captured.err + captured.out
    assert not list(tmp_path.iterdir())               # nothing was run or written


def test_undetectable_Q_on_the_command_line(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main("2d", ["3", "--Q", "0", "1", "1", "1", "1", "1"])
    assert exit_info.value.code == 2
    [line] = capsys.readouterr().err.strip().splitlines()
    assert "--Q/--R" in line and "stabilising" in line


@pytest.mark.parametrize("script, args", [
    ("2d.py", ["2", "--gains", "1", "2"]),
    ("quadrotor.py", ["3", "--lpf-alpha", "1.5", "--controller", "l1"]),
    ("2d.py", ["9"]),
])
def test_bad_invocation_as_a_process(run, script, args):
    proc = run(script, *args)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert proc.stdout == ""


def test_diverging_run_is_reported_and_the_others_go_on(run, tmp_path):
    """Attitude gains far too low: the planar vehicle flips; named step, time, quantity."""
    out = tmp_path / "r.json"
    proc = run("2d.py", "2", "--no-vis", "--no-plot", "--gains", "6", "4", "0.5", "0",
               "--json", out)
    assert proc.returncode == cli.EXIT_DIVERGED
    assert "Traceback" not in proc.stderr
    [message] = [line for line in proc.stderr.splitlines() if "diverged" in line]
    assert "diverged at step" in message and "t = " in message and "theta" in message
    assert "DIVERGED" in proc.stdout
    [entry] = json.loads(out.read_text())
    assert entry["diverged"].startswith("diverged at step")
    assert entry["metrics"]["rmse"]["combined"] is None
    assert entry["metrics"]["energy"] is None
    assert all(v is None for v in entry["metrics"]["rise_time"].values())


def test_runaway_attitude_gains_stop_the_run_cleanly(run):
    proc = run("quadrotor.py", "2", "--no-vis", "--no-plot", "--task", "setpoint",
               "--gains", "10", "10", "200000", "0")
    assert proc.returncode == cli.EXIT_DIVERGED
    assert "Traceback" not in proc.stderr
    assert "diverged at step" in proc.stderr
    assert "nan" not in proc.stdout.lower()


def test_non_finite_state_names_step_time_and_quantity():
    from aerial_mobility.course.simulation import simulate
    from aerial_mobility.trajectories import Setpoint
    robot = Quadrotor(seed=0)

    def broken(robot, ref, k):                       # a controller that returns NaN at step 5
        return robot.u * (np.nan if k == 5 else 1.0)

    log = simulate(robot, broken, Setpoint([0.0, 0.0, 0.0]), 1.0)
    assert log.diverged == "diverged at step 6 (t = 0.06 s): v is not finite"
    assert len(log.t) == 6 and np.all(np.isfinite(log.p))


def test_one_diverged_run_does_not_stop_the_question(monkeypatch, capsys, tmp_path):
    from aerial_mobility.course import experiments as ex
    monkeypatch.chdir(tmp_path)
    original = ex.all_runs_2d

    def with_a_bad_run(question):
        runs = original(question)
        runs[1] = dataclasses.replace(runs[1], gains=(6.0, 4.0, 0.5, 0.0))
        return runs

    monkeypatch.setattr(ex, "all_runs_2d", with_a_bad_run)
    status = cli.main("2d", ["2", "--no-vis", "--no-plot", "--json", "all.json"])
    assert status == cli.EXIT_DIVERGED
    data = json.loads((tmp_path / "all.json").read_text())
    assert [e["diverged"] is not None for e in data] == [False, True, False, False]
    assert all(e["metrics"]["rmse"]["combined"] > 0 for e in data if not e["diverged"])


# B-1's property test of random rotor inputs is in test_quadrotor.py: this module imports
# the command line (every student file), a graded test here would reach files it does not grade.


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=2, max_size=2))
@pytest.mark.uses("A1")
def test_planar_dynamics_stores_the_clipped_u(u):
    robot = Quadrotor_2D(seed=0)
    robot.dynamics(np.array(u))
    assert np.all(robot.u >= robot.umin) and np.all(robot.u <= robot.umax)
    np.testing.assert_array_equal(robot.u, np.clip(u, robot.umin, robot.umax))


@pytest.mark.uses("B1", "B2")
def test_ctrl_c_during_a_run_ends_with_one_line(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time
    from conftest import ROOT
    proc = subprocess.Popen([sys.executable, str(ROOT / "quadrotor.py"), "2", "--task", "spiral",
                             "--total-time", "600", "--no-vis", "--no-plot"], cwd=tmp_path,
                            env=dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg"),
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            # as run in a terminal's foreground: a suite started in the
                            # background by a script inherits SIGINT ignored (POSIX)
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    # interrupt once the run is under way: 0.8 s of CPU is past the imports (~0.3 s) and
    # well before the end of the 60 001 steps (> 2 s)
    ticks = os.sysconf("SC_CLK_TCK")
    deadline = time.time() + 60
    while time.time() < deadline and proc.poll() is None:
        fields = open(f"/proc/{proc.pid}/stat").read().rsplit(")", 1)[1].split()
        if (int(fields[11]) + int(fields[12])) / ticks > 0.8:      # utime + stime
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    sys.stderr.write(err)        # in the release, a stub's one line names the problem in the report
    assert proc.returncode == 130
    assert err.strip() == "quadrotor.py: interrupted"
