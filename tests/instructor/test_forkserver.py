"""The class grade's fork server: a launch through it is the launch a fresh interpreter would
make (path, isolation, exit status), and nothing it starts outlives whoever started it."""
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from aerial_mobility.instructor.classgrade import forkserver

SHOW = "import json, sys; print(json.dumps([sys.path, 'numpy' in sys.modules]))"


@pytest.fixture(scope="module")
def server():
    with forkserver.ForkServer() as fs:
        yield fs


def launch(python, *args, **kw):
    return subprocess.run([python, *args], capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL, **kw)


def gone(pid, seconds=60):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return True                # a zombie: dead, its parent not reaping yet
        except FileNotFoundError:
            return True
        time.sleep(0.1)
    return False


def test_a_launch_has_the_path_of_a_fresh_interpreter(server, tmp_path):
    import json
    env = dict(os.environ, PYTHONPATH=str(tmp_path / "on the path"))
    real = launch(sys.executable, "-c", SHOW, cwd=tmp_path, env=env)
    served = launch(server.python, "-c", SHOW, cwd=tmp_path, env=env)
    assert real.returncode == served.returncode == 0, served.stderr
    real_path, real_numpy = json.loads(real.stdout)
    served_path, served_numpy = json.loads(served.stdout)
    assert served_path == real_path and served_path[:2] == ["", str(tmp_path / "on the path")]
    assert (real_numpy, served_numpy) == (False, True)       # served: the imports shared
    show = SHOW.replace("sys.path,", "sys.path, sys.executable,")
    real = launch(sys.executable, "-I", "-c", show, cwd=tmp_path, env=env)
    isolated = launch(server.python, "-I", "-c", show, cwd=tmp_path, env=env)
    assert real.returncode == isolated.returncode == 0, isolated.stderr
    real_path, real_python, real_numpy = json.loads(real.stdout)
    served_path, served_python, served_numpy = json.loads(isolated.stdout)
    # -I (the sandbox's worker): the path and interpreter of a fresh isolated one, neither
    # PYTHONPATH nor the folder on it; the imports shared
    assert (served_path, served_python) == (real_path, real_python) == (real_path, sys.executable)
    assert str(tmp_path / "on the path") not in served_path and "" not in served_path
    assert (real_numpy, served_numpy) == (False, True)


@pytest.mark.skipif(os.geteuid() != 0, reason="a PID namespace of its own needs root")
def test_from_a_pid_namespace_of_its_own_only_the_sandbox_worker_is_served(server, tmp_path):
    """The graded test process is PID 1 of its own namespace: its workers (``python -I``)
    start through the server, every other run stays a child that ends with the namespace."""
    import json
    inner = textwrap.dedent(f"""
        import ctypes, json, os, subprocess, sys
        assert ctypes.CDLL(None, use_errno=True).unshare(0x20000000) == 0   # CLONE_NEWPID
        child = os.fork()
        if child == 0:                       # PID 1 of the new namespace
            out = [json.loads(subprocess.run([{server.python!r}, *args, {SHOW!r}],
                                             capture_output=True, text=True).stdout)[1]
                   for args in (["-c"], ["-I", "-c"])]
            print(json.dumps([os.getpid()] + out), flush=True)
            os._exit(0)
        os.waitpid(child, 0)
    """)
    done = launch(sys.executable, "-c", inner, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == [1, False, True]        # -c: fresh; -I: served


def test_exit_status_and_signals_are_the_runs(server, tmp_path):
    assert launch(server.python, "-c", "raise SystemExit(7)").returncode == 7
    killed = launch(server.python, "-c", "import os, signal; os.kill(os.getpid(), 15)")
    assert killed.returncode == -signal.SIGTERM


def test_a_run_dies_with_its_launcher(server, tmp_path):
    pidfile = tmp_path / "pid"
    launcher = textwrap.dedent(f"""
        import subprocess, time
        subprocess.Popen([{server.python!r}, "-c",
                          "import os, time; open({str(pidfile)!r}, 'w').write(str(os.getpid()));"
                          " time.sleep(600)"], start_new_session=True)
        time.sleep(600)
        """)
    proc = subprocess.Popen([sys.executable, "-c", launcher], start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not pidfile.exists() or not pidfile.read_text():
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        run = int(pidfile.read_text())
        assert not gone(run, seconds=0.5)
        os.killpg(proc.pid, signal.SIGKILL)            # the launcher only (its client is in
        proc.wait()                                    # a session of its own)
        assert gone(run)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()


def test_the_server_removes_its_folder_when_the_class_is_killed(tmp_path):
    holder = textwrap.dedent("""
        import sys, time
        from aerial_mobility.instructor.classgrade import forkserver
        fs = forkserver.ForkServer()
        print(fs.folder, fs.proc.pid, flush=True)
        time.sleep(600)
        """)
    proc = subprocess.Popen([sys.executable, "-c", holder], stdout=subprocess.PIPE, text=True,
                            start_new_session=True, env=dict(os.environ, TMPDIR=str(tmp_path)),
                            cwd=Path(forkserver.__file__).parents[3])
    try:
        folder, pid = proc.stdout.readline().split()
        assert Path(folder).parent == tmp_path and Path(folder, "socket").exists()
        os.killpg(proc.pid, signal.SIGKILL)            # the class, by SIGKILL
        proc.wait()
        assert gone(int(pid))
        assert not Path(folder).exists()
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
        proc.stdout.close()
