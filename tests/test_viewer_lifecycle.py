"""The meshcat server: never outlives its script, never blocks it, listens on loopback only.

The script under test is a small viewer script (``VIEWER``): it calls
``visualize.present`` as the command line does, with a scene of 60 meshcat boxes in
place of the simulated runs, so that these tests need none of the student's code
(they pass in the student release too).

Every process here is started with ``start_new_session=True`` and killed by process
group in a ``finally``. The tests look only at processes they started: the script,
and the server found as the script's child in /proc. Waits are polls with a
deadline; a missed deadline is an assertion. Failures are emulated locally: a fake
interpreter (``sys.executable``, which starts the server, pointed at a shell script)
that never answers or exits at once, and the real server killed or stopped while
the animation is sent.
"""
import json
import os
import re
import select
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from aerial_mobility.course import visualize as vz
from conftest import ROOT

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="reads /proc and uses Linux process controls")

DEADLINE = 60                         # s: generous, for a loaded 2-core machine
NOT_RESPONDING = re.compile(r"^meshcat server not responding \((.+)\); "
                            r"continuing without animation$")

VIEWER = """
import sys, types
from aerial_mobility.course import visualize as vz


def boxes(vis, results):
    \"\"\"The scene: 60 commands, like a short animation; returns its duration (s).\"\"\"
    import meshcat.geometry as g
    vis.delete()
    for i in range(60):
        vis["boxes"][f"{i:02d}"].set_object(g.Box([0.1, 0.1, 0.1]))
    return 1.0


vz.build_scene = boxes
# SETUP
wait = "--no-wait" not in sys.argv
html = sys.argv[-1] if sys.argv[-1].endswith(".html") else None
run = types.SimpleNamespace(log=types.SimpleNamespace(t=[0.0]))
ok = vz.present([run], html=html, wait=wait)
print("the run goes on", flush=True)
sys.exit(0 if ok else 1)
"""


def viewer(tmp_path, setup="", fake_python=None):
    """Write ``VIEWER`` with ``setup`` run first; return its path.

    ``fake_python``: a shell script body; ``sys.executable`` (the interpreter that
    starts the meshcat server) is pointed at it.
    """
    lines = []
    if fake_python is not None:
        fake = tmp_path / "fake_python"
        fake.write_text("#!/bin/sh\n" + fake_python + "\n")
        fake.chmod(0o755)
        lines.append(f"sys.executable = {str(fake)!r}")
    lines.append(textwrap.dedent(setup))
    path = tmp_path / "viewer.py"
    path.write_text(VIEWER.replace("# SETUP", "\n".join(lines)))
    return path


# ------------------------------------------------------------------ /proc
def stat(pid):
    """(state, ppid, start time) of ``pid``, or None when it does not exist."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()
    return fields[0], int(fields[1]), int(fields[19])


def alive(process):
    """``process`` = (pid, start time): still running (a zombie has ended)?"""
    pid, start = process
    s = stat(pid)
    return s is not None and s[2] == start and s[0] != "Z"


def meshcat_children(pid):
    """[(pid, start time)] of the meshcat servers whose parent is ``pid``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        s = stat(entry.name)
        try:
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if s is not None and s[1] == pid and s[0] != "Z" and b"meshcat" in cmdline:
            found.append((int(entry.name), s[2]))
    return found


def poll(condition, what, timeout=DEADLINE):
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"{what} (after {timeout} s)"
        select.select([], [], [], 0.05)           # one polling step


def listening_addresses(pid):
    """Local addresses of the TCP sockets in LISTEN state that ``pid`` holds."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    addresses = []
    for table, decode in (("tcp", decode_ipv4), ("tcp6", decode_ipv6)):
        path = Path(f"/proc/{pid}/net/{table}")
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            local, state, inode = fields[1], fields[3], fields[9]
            if state == "0A" and inode in inodes:           # 0A: TCP_LISTEN
                host, port = local.split(":")
                addresses.append((decode(host), int(port, 16)))
    return addresses


def decode_ipv4(hex_host):
    return ".".join(str(b) for b in reversed(bytes.fromhex(hex_host)))


def decode_ipv6(hex_host):
    import ipaddress
    raw = bytes.fromhex(hex_host)
    return str(ipaddress.IPv6Address(b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))))


# ---------------------------------------------------------- the script on a terminal
class OnTerminal:
    """``python viewer.py`` on a pseudo-terminal, in its own session."""

    def __init__(self, tmp_path, argv):
        import pty
        self.master, slave = pty.openpty()
        env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
        env.pop("DISPLAY", None)
        self.proc = subprocess.Popen([sys.executable, *map(str, argv)], cwd=tmp_path, env=env,
                                     stdin=slave, stdout=slave, stderr=slave,
                                     start_new_session=True)
        os.close(slave)
        self.output, self.servers = b"", []

    def read_until(self, marker):
        deadline = time.monotonic() + DEADLINE
        while marker not in self.output:
            assert time.monotonic() < deadline, self.output.decode(errors="replace")
            if not self.read(0.2):
                assert marker in self.output, self.output.decode(errors="replace")

    def read(self, timeout):
        """Read what is there; False at end of output."""
        ready, _, _ = select.select([self.master], [], [], timeout)
        if ready:
            try:
                chunk = os.read(self.master, 4096)
            except OSError:                       # EIO: the script has closed the terminal
                return False
            self.output += chunk
            return bool(chunk)
        return True

    def wait(self):
        """Exit status, reading the output to its end."""
        deadline = time.monotonic() + DEADLINE
        while self.read(0.2) and time.monotonic() < deadline:
            pass
        try:
            return self.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            raise AssertionError("the script did not end: "
                                 + self.output.decode(errors="replace")) from None

    def at_prompt(self):
        """Wait for the prompt; return the server (pid, start time) the script started."""
        self.read_until(b"Press Enter")
        self.servers = meshcat_children(self.proc.pid)
        assert len(self.servers) == 1, "one server should run while waiting"
        return self.servers[0]

    def close(self):
        for pid, start in [(self.proc.pid, None)] + self.servers:
            try:
                if start is None:
                    os.killpg(pid, signal.SIGKILL)
                elif alive((pid, start)):
                    os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.proc.wait(timeout=DEADLINE)
        os.close(self.master)


@pytest.fixture
def terminal(tmp_path):
    sessions = []

    def start(*argv):
        sessions.append(OnTerminal(tmp_path, argv))
        return sessions[-1]

    yield start
    for session in sessions:
        session.close()


def test_server_listens_on_loopback_only_and_enter_stops_it(terminal, tmp_path):
    script = terminal(viewer(tmp_path))
    server = script.at_prompt()
    addresses = listening_addresses(server[0])
    assert len(addresses) >= 2, addresses                 # the web page and the zmq socket
    assert {host for host, _ in addresses} <= {"127.0.0.1", "::1"}, addresses
    port = int(re.search(rb"http://127\.0\.0\.1:(\d+)/static/", script.output).group(1))
    assert port in {p for _, p in addresses}
    os.write(script.master, b"\n")
    assert script.wait() == 0
    poll(lambda: not alive(server), "the server outlived Enter")


def test_ctrl_c_while_waiting_stops_the_server(terminal, tmp_path):
    """One SIGINT to the script the moment the prompt shows: a normal end, server stopped."""
    script = terminal(viewer(tmp_path))
    server = script.at_prompt()
    os.kill(script.proc.pid, signal.SIGINT)               # the script alone, not its group
    assert script.wait() == 0                             # Ctrl-C at the prompt is a normal end
    assert b"the run goes on" in script.output
    poll(lambda: not alive(server), "the server outlived Ctrl-C")
    assert b"Traceback" not in script.output


@pytest.mark.parametrize("signum", [signal.SIGHUP, signal.SIGQUIT, signal.SIGTERM],
                         ids=lambda s: signal.Signals(s).name)
def test_stop_signal_while_waiting_stops_the_server(terminal, tmp_path, signum):
    """Terminal closed (SIGHUP), SIGQUIT, SIGTERM: status 128 + signum, no server left."""
    script = terminal(viewer(tmp_path))
    server = script.at_prompt()
    os.kill(script.proc.pid, signum)
    assert script.wait() == 128 + signum
    poll(lambda: not alive(server), f"the server outlived {signal.Signals(signum).name}")
    assert b"Traceback" not in script.output


def test_killed_script_leaves_no_server(terminal, tmp_path):
    """SIGKILL runs no handler of the script: the server must end by itself."""
    script = terminal(viewer(tmp_path))
    server = script.at_prompt()
    os.kill(script.proc.pid, signal.SIGKILL)
    assert script.wait() == -signal.SIGKILL
    poll(lambda: not alive(server), "the server outlived its killed script")


# ------------------------------------------------- the script under a subreaper
REAPER = """
import ctypes, json, os, signal, subprocess, sys, time
# PR_SET_CHILD_SUBREAPER: every orphaned descendant becomes our child
ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)
report, timeout, argv = sys.argv[1], float(sys.argv[2]), sys.argv[3:]
script = subprocess.Popen(argv)
started = time.monotonic()
try:
    status = script.wait(timeout=timeout)
except subprocess.TimeoutExpired:
    script.kill()
    status = script.wait()
    status = "timeout"
elapsed = time.monotonic() - started

def left():
    while True:                                       # reap the ended
        try:
            if os.waitpid(-1, os.WNOHANG)[0] == 0:
                break
        except ChildProcessError:
            break
    pids = []
    for entry in os.listdir("/proc"):
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        if int(fields[1]) == os.getpid() and fields[0] != "Z":
            pids.append((int(entry), cmd))
    return pids

deadline = time.monotonic() + 5                       # a server may take a moment to end
while left() and time.monotonic() < deadline:
    time.sleep(0.05)
leftovers = left()
for pid, _ in leftovers:
    os.kill(pid, signal.SIGKILL)
left()
with open(report, "w") as f:
    json.dump({"status": status, "elapsed": elapsed, "left": leftovers}, f)
"""


def run_reaped(tmp_path, argv, timeout=DEADLINE):
    """Run ``argv`` (stdin closed) under a subreaper that reports what outlived it.

    Returns (stdout, stderr, report): report["status"] is the exit status or
    "timeout", report["left"] the descendants still running after the script ended
    (killed by the reaper).
    """
    reaper, report = tmp_path / "reaper.py", tmp_path / "reaper.json"
    reaper.write_text(REAPER)
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    env.pop("DISPLAY", None)
    proc = subprocess.Popen([sys.executable, str(reaper), str(report), str(timeout),
                             sys.executable, *map(str, argv)],
                            cwd=tmp_path, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout + 30)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
    return out, err, json.loads(report.read_text())


def test_cli_with_visualisation_and_no_wait_leaves_no_server(tmp_path):
    out = tmp_path / "q.html"
    stdout, stderr, report = run_reaped(tmp_path, [viewer(tmp_path), "--no-wait", out])
    assert report["status"] == 0, stderr
    assert "meshcat: open http://127.0.0.1:" in stdout
    assert out.stat().st_size > 100_000 and out.read_text().count('fetch("data:') >= 60
    assert report["left"] == []


def test_exception_in_the_session_stops_the_server(tmp_path):
    script = tmp_path / "boom.py"
    script.write_text("from aerial_mobility.course import visualize as vz\n"
                      "with vz.session() as vis:\n"
                      "    print('server', vis.window.server_proc.pid, flush=True)\n"
                      "    raise RuntimeError('boom')\n")
    stdout, stderr, report = run_reaped(tmp_path, [script])
    assert stdout.startswith("server ")
    assert report["status"] == 1 and "RuntimeError: boom" in stderr
    assert report["left"] == []


def test_server_failing_to_start_is_one_line_and_the_run_goes_on(tmp_path):
    fake = ('echo "Exception: Could not find an available port in the range: [7000, 8000)" >&2\n'
            "exit 1")
    stdout, stderr, report = run_reaped(tmp_path, [viewer(tmp_path, fake_python=fake),
                                                   "--no-wait"])
    assert report["status"] == 0, stderr
    assert stderr.strip().splitlines() == [
        "meshcat could not start (Could not find an available port in the range: "
        "[7000, 8000)); continuing without animation"]
    assert "the run goes on" in stdout
    assert report["left"] == []


def test_server_that_never_becomes_ready_does_not_block(tmp_path):
    """A server that never prints its URLs: a bounded wait, one line, the run completes."""
    script = viewer(tmp_path, "vz.START_TIMEOUT = 2.0", fake_python="exec sleep 60")
    stdout, stderr, report = run_reaped(tmp_path, [script, "--no-wait"])
    assert report["status"] == 0, stderr
    [line] = stderr.strip().splitlines()
    assert NOT_RESPONDING.match(line).group(1) == "not ready after 2 s", line
    assert "the run goes on" in stdout
    assert report["left"] == []                               # the fake server was stopped


@pytest.mark.parametrize("fault, reason",
                         [("SIGKILL", "it exited with status -9"),
                          ("SIGSTOP", f"no answer within {vz.REPLY_TIMEOUT:g} s")],
                         ids=["server-dies", "server-hangs"])
def test_server_failing_while_the_animation_is_sent_does_not_block(tmp_path, fault, reason):
    """The real server killed (or frozen) at the 10th scene command, with --no-wait.

    The reply timeout stays the default: a shorter one could expire on a loaded
    machine before the fault.
    """
    setup = f"""
    import os, signal
    from pathlib import Path
    from meshcat.visualizer import ViewerWindow
    send, calls = ViewerWindow.send, []

    def servers():
        for entry in Path("/proc").iterdir():
            try:
                ppid = int(entry.joinpath("stat").read_text().rsplit(")", 1)[1].split()[1])
                if ppid == os.getpid() and b"meshcat" in entry.joinpath("cmdline").read_bytes():
                    yield int(entry.name)
            except (OSError, ValueError):
                pass

    def faulty_send(self, command):
        calls.append(command)
        if len(calls) == 10:                              # mid-scene: 61 commands
            for pid in servers():
                os.kill(pid, signal.{fault})
                print("fault:", pid, flush=True)
        return send(self, command)

    ViewerWindow.send = faulty_send
    """
    stdout, stderr, report = run_reaped(tmp_path, [viewer(tmp_path, setup), "--no-wait"])
    assert "fault:" in stdout, stdout                     # the server was hit mid-scene
    assert report["status"] == 0, stderr
    [line] = stderr.strip().splitlines()
    assert NOT_RESPONDING.match(line).group(1) == reason, line
    assert "the run goes on" in stdout
    assert report["left"] == []
