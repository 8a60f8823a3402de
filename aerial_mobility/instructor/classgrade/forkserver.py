"""Runs in the grader (root or the instructor), as a server of its own: Python start-up paid
once per class, a server that holds the heavy imports and forks (each fork becomes its client).

A class grade starts a few hundred Pythons (each graded pytest, and the scripts its tests
run), and most of each one's cost is importing numpy, scipy, control, matplotlib, pytest
and hypothesis. The server imports those once (and nothing of ``aerial_mobility``: no
student's or instructor's code, no test) and forks a fresh process for every launch.

A launch goes through a client, a small script the worker sets as ``sys.executable`` (so
``[sys.executable, "-m", "pytest", ...]`` and a test's ``[sys.executable, "2d.py", ...]``
both reach it). The client sends its arguments, environment and open descriptors over a
Unix socket and waits; the server's *monitor* (a fork per launch) takes from the kernel,
never from the client, who the client is (``SO_PEERCRED``), its working directory, umask,
groups and resource limits (``/proc``, ``prlimit``), and refuses a client in another root
or namespace (a chroot or a container: no way out of a jail). The *runner* (a fork of the
monitor) becomes that process: the client's uid, gid, groups, limits, umask, directory,
environment and descriptors, a path built as a fresh interpreter builds it (and its
``sitecustomize``), default signal handlers; then it runs ``-m module``, ``-c code`` or a
script as ``__main__``. The client relays signals to it and exits with its status; the
client passes SIGTERM on and, if the run has not ended 10 s later, ends; its parent-death
signal is SIGTERM (when its launcher dies, the run is told as it would be if it were the
launcher's own child with that signal, and may clean up). When the client dies (the grade
killed its process group, or it gave up) the monitor kills the runner's process group;
when the runner ends, whatever it left in its group is killed.
The sandbox's worker (``python -I -c CODE``) is served too, as a fresh *isolated*
interpreter would start: the path without PYTHONPATH or a folder of the caller's, the real
interpreter as ``sys.executable``; it then enters its jail as it would fresh (the server
holds nothing a student could use: third-party modules only). It is the one launch served
to a client in a PID namespace of its own (the graded test process, PID 1 of its own): the
other runs of such a client must stay its children and end with its namespace, so they go
to the real interpreter. A client in another root or other namespaces (a jail) is refused.
Anything else (other interpreter options, a server that is gone) makes the client
``exec`` the real interpreter: a launch never fails for want of the server.
"""
import array
import contextlib
import json
import os
import resource
import select
import signal
import socket
import struct
import sys
import tempfile

PRELOAD = ("numpy", "numpy.linalg", "numpy.random", "scipy", "scipy.linalg", "scipy.signal",
           "scipy.integrate", "scipy.spatial.transform", "scipy.stats", "control", "matplotlib",
           "matplotlib.pyplot", "matplotlib.figure", "matplotlib.font_manager", "pytest",
           "_pytest.python", "_pytest.capture", "_pytest.junitxml", "hypothesis",
           "hypothesis.strategies", "hypothesis.extra.numpy", "meshcat", "json", "argparse",
           "subprocess", "tempfile", "shutil", "runpy")
LIMITS = [getattr(resource, n) for n in ("RLIMIT_AS", "RLIMIT_CORE", "RLIMIT_CPU",
                                         "RLIMIT_DATA", "RLIMIT_FSIZE", "RLIMIT_NOFILE",
                                         "RLIMIT_NPROC", "RLIMIT_STACK") if hasattr(resource, n)]
HEADER = struct.Struct("!I")
MAX_REQUEST = 16 << 20
MAX_FDS = 64

CLIENT = '''#!{python} -S
"""A Python launch served by the class grade's fork server (aerial_mobility/instructor/classgrade/forkserver.py)."""
import array, json, os, signal, socket, struct, sys
SOCKET, PYTHON = {socket!r}, {python!r}
args = sys.argv[1:]
def real():
    os.execv(PYTHON, [PYTHON] + args)
if not (args[:2] == ["-m", "pytest"] or args[:1] == ["-c"] and len(args) > 1
        or args[:2] == ["-I", "-c"] and len(args) > 2
        or args and args[0].endswith(".py") and not args[0].startswith("-")):
    real()
parent = os.getppid()
try:                                          # SIGTERM when its launcher dies: passed on to
    import ctypes                             # the run, which ends (see forward)
    ctypes.CDLL(None).prctl(1, int(signal.SIGTERM), 0, 0, 0)
except (OSError, AttributeError):
    pass
if os.getppid() != parent:
    os._exit(143)
try:
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    conn.connect(SOCKET)
except OSError:
    real()
fds = []
for name in os.listdir("/proc/self/fd"):
    fd = int(name)
    if fd != conn.fileno():
        try:
            os.fstat(fd)
            fds.append(fd)
        except OSError:
            pass
body = json.dumps({{"argv": args, "env": dict(os.environ), "fds": fds}}).encode()
try:
    conn.sendmsg([struct.pack("!I", len(body)) + body],
                 [(socket.SOL_SOCKET, socket.SCM_RIGHTS, array.array("i", fds))])
    stream = conn.makefile("rb")
    first = stream.readline().split()
except OSError:
    first = []
if first[:1] != [b"pid"]:
    conn.close()
    real()                                       # refused before anything ran
pid = int(first[1])
for fd in fds:                                # the run has its own copies: a pipe or socket
    if fd > 2:                                # it closes is closed (its reader sees the end)
        try:
            os.close(fd)
        except OSError:
            pass
def forward(signum, frame):
    try:
        os.kill(pid, signum)
    except OSError:
        pass
    if signum == signal.SIGTERM:              # the run has 10 s to end on its own (clean
        signal.alarm(10)                      # up); then this client ends, and the monitor
def give_up(signum, frame):                   # kills the run's process group
    os._exit(143)
signal.signal(signal.SIGALRM, give_up)
for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGQUIT, signal.SIGUSR1,
            signal.SIGUSR2):
    signal.signal(sig, forward)
while True:
    try:
        line = stream.readline().split()
        break
    except InterruptedError:
        continue
status = int(line[1]) if line[:1] == [b"exit"] else 255 << 8
if os.WIFSIGNALED(status):
    signal.signal(os.WTERMSIG(status), signal.SIG_DFL)
    os.kill(os.getpid(), os.WTERMSIG(status))
os._exit(os.waitstatus_to_exitcode(status) if os.WIFEXITED(status) else 255)
'''


# ------------------------------------------------------------------ the server
def _proc_status(pid, field):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return line.split(":", 1)[1].split()
    return []


PID_NAMESPACES = ("pid", "pid_for_children")


def _world_of(pid):
    """``"same"``: the client is in this server's root and namespaces; ``"own pids"``: the
    same but for a PID namespace of its own (the graded test process, PID 1 of its own);
    ``None``: another root or namespace (a jail, a container)."""
    try:
        if os.readlink(f"/proc/{pid}/root") != "/":
            return None
        pids_differ = False
        for ns in os.listdir("/proc/self/ns"):
            if os.readlink(f"/proc/{pid}/ns/{ns}") != os.readlink(f"/proc/self/ns/{ns}"):
                if ns not in PID_NAMESPACES:
                    return None
                pids_differ = True
    except OSError:
        return None
    return "own pids" if pids_differ else "same"


def _receive(conn):
    """The client's request and the descriptors it sent (``SCM_RIGHTS``)."""
    data, fds = b"", []
    while len(data) < HEADER.size or len(data) < HEADER.size + HEADER.unpack(
            data[:HEADER.size])[0]:
        chunk, ancillary, _, _ = conn.recvmsg(1 << 16, socket.CMSG_LEN(MAX_FDS * 4))
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
                received = array.array("i")
                received.frombytes(payload[:len(payload) - len(payload) % 4])
                fds += list(received)
        if not chunk:
            raise ConnectionError("the client left")
        data += chunk
        if len(data) >= HEADER.size and HEADER.unpack(data[:HEADER.size])[0] > MAX_REQUEST:
            raise ConnectionError("request too large")
    request = json.loads(data[HEADER.size:])
    if not isinstance(request, dict) or len(request.get("fds", [])) != len(fds):
        raise ConnectionError("malformed request")
    return request, fds


def _become(request, fds, who, base_path, client):
    """In the runner: become the client's process and run its command (never returns)."""
    code = 1
    try:
        os.setsid()
        pid, uid, gid = who["pid"], who["uid"], who["gid"]
        high = [os.dup(fd) for fd in fds]
        targets = list(request["fds"])
        keep = set(high)
        for fd in range(3, 1024):
            if fd not in keep:
                with contextlib.suppress(OSError):
                    os.close(fd)
        for fd in (0, 1, 2):
            if fd not in targets:
                os.close(fd)
        moved = []
        for fd in high:                               # out of the targets' way first
            moved.append(os.dup2(fd, 1000 + len(moved)))
            os.close(fd)
        for fd, target in zip(moved, targets):
            os.dup2(fd, target)
            os.close(fd)
        for kind, limit in who["limits"].items():
            resource.setrlimit(int(kind), tuple(limit))
        if os.geteuid() == 0:
            os.setgroups(who["groups"])
            os.setgid(gid)
            os.setuid(uid)
        os.umask(who["umask"])
        os.chdir(who["cwd"])
        signal.set_wakeup_fd(-1)
        for sig in range(1, signal.NSIG):
            with contextlib.suppress(OSError, ValueError, RuntimeError):
                signal.signal(sig, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for name in ("SIGPIPE", "SIGXFSZ"):
            signal.signal(getattr(signal, name), signal.SIG_IGN)
        env = {str(k): str(v) for k, v in request["env"].items()}
        os.environ.clear()
        os.environ.update(env)
        argv = [str(a) for a in request["argv"]]
        isolated = argv[0] == "-I"          # python -I -c CODE: the sandbox's worker
        if isolated:
            argv = argv[1:]
        if argv[0] == "-m":
            first = who["cwd"]
        elif argv[0] == "-c":
            first = ""
        else:
            first = os.path.dirname(os.path.abspath(argv[0]))
        extra = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
        sys.path[:] = list(base_path) if isolated else [first] + extra + base_path
        sys.path_importer_cache.clear()
        import importlib
        importlib.invalidate_caches()
        sys.dont_write_bytecode = bool(env.get("PYTHONDONTWRITEBYTECODE"))
        if not isolated:                  # the worker keeps the real interpreter's
            sys.executable = client       # (the client is outside its jail)
        tempfile.tempdir = None
        unbuffered = bool(env.get("PYTHONUNBUFFERED"))
        for stream, fd in ((sys.stdout, 1), (sys.stderr, 2)):
            with contextlib.suppress(Exception):
                stream.reconfigure(line_buffering=os.isatty(fd) or stream is sys.stderr,
                                   write_through=unbuffered)
        sys.modules.pop("sitecustomize", None)
        with contextlib.suppress(ImportError):
            import sitecustomize  # noqa: F401  (the grade's import pin, if on the path)
        import runpy
        try:
            if argv[0] == "-m":
                sys.argv = [argv[1]] + argv[2:]
                runpy.run_module(argv[1], run_name="__main__", alter_sys=True)
            elif argv[0] == "-c":
                sys.argv = ["-c"] + argv[2:]
                import types
                main = sys.modules["__main__"] = types.ModuleType("__main__")
                exec(compile(argv[1], "<string>", "exec"), vars(main))
            else:
                sys.argv = argv
                runpy.run_path(argv[0], run_name="__main__")
            code = 0
        except SystemExit as exc:
            if exc.code is None:
                code = 0
            elif isinstance(exc.code, int):
                code = exc.code & 0xFF
            else:
                print(exc.code, file=sys.stderr)
                code = 1
        except KeyboardInterrupt:
            code = -signal.SIGINT
        except BaseException:
            import traceback
            traceback.print_exc()
            code = 1
        with contextlib.suppress(BaseException):
            import atexit
            atexit._run_exitfuncs()
    except BaseException:
        import traceback
        with contextlib.suppress(BaseException):
            traceback.print_exc()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(BaseException):
            stream.flush()
    if code < 0:
        signal.signal(-code, signal.SIG_DFL)
        os.kill(os.getpid(), -code)
    os._exit(code)


def _children():
    found = []
    for task in os.listdir("/proc/self/task"):
        with contextlib.suppress(OSError):
            with open(f"/proc/self/task/{task}/children") as f:
                found += [int(p) for p in f.read().split()]
    return found


def _end_adopted():
    """The monitor is a child subreaper: what its run left (the worker's namespace init when
    the worker is killed, a script's orphans) is adopted by it, not by whoever adopts orphans
    above the class. End it and reap it, all of it (at most a few rounds)."""
    for _ in range(100):
        children = _children()
        if not children:
            return
        _signal_and_reap(children, signal.SIGKILL, len(children))


def _signal_and_reap(pids, sig, count=None):
    """Send ``sig`` to ``pids``, then reap ``count`` children (None: until none is left)."""
    for pid in pids:
        with contextlib.suppress(OSError):
            os.kill(pid, sig)
    reaped = 0
    while count is None or reaped < count:
        try:
            os.waitpid(-1, 0)
            reaped += 1
        except ChildProcessError:
            return
        except InterruptedError:
            continue


def _monitor(conn, base_path, client):
    """In the monitor (a fork per launch): check the client, start the runner, wait."""
    with contextlib.suppress(OSError, AttributeError):
        import ctypes
        ctypes.CDLL(None).prctl(36, 1, 0, 0, 0)          # PR_SET_CHILD_SUBREAPER
    conn.settimeout(10.0)
    try:
        pid, uid, gid = struct.unpack("3i", conn.getsockopt(
            socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i")))
        world = _world_of(pid)
        if world is None:
            os._exit(0)                                   # the client runs the real python
        request, fds = _receive(conn)
        if world != "same" and request.get("argv", [None])[0] != "-I":
            os._exit(0)     # from a PID namespace of its own, only the sandbox's worker:
            #                 the other runs must end with that namespace, as children do
        who = {"pid": pid, "uid": uid, "gid": gid,
               "groups": [int(g) for g in _proc_status(pid, "Groups")],
               "umask": int(_proc_status(pid, "Umask")[0], 8),
               "cwd": os.readlink(f"/proc/{pid}/cwd"),
               "limits": {str(r): resource.prlimit(pid, r) for r in LIMITS}}
    except (OSError, ValueError, ConnectionError, IndexError, struct.error):
        os._exit(0)
    conn.settimeout(None)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w, warn_on_full_buffer=False)
    signal.signal(signal.SIGCHLD, lambda *a: None)
    runner = os.fork()
    if runner == 0:
        conn.close()
        _become(request, fds, who, base_path, client)

    def end(signum, frame):                           # the server ends: so does the run
        with contextlib.suppress(OSError):
            os.killpg(runner, signal.SIGKILL)
        with contextlib.suppress(OSError):
            os.waitpid(runner, 0)
        _end_adopted()
        os._exit(0)
    signal.signal(signal.SIGTERM, end)
    for fd in fds:
        os.close(fd)
    status = None
    with contextlib.suppress(OSError):
        conn.sendall(b"pid %d\n" % runner)
    while status is None:
        done, raw = os.waitpid(runner, os.WNOHANG)
        if done:
            status = raw
            break
        ready, _, _ = select.select([conn, wake_r], [], [], 5.0)
        if wake_r in ready:
            with contextlib.suppress(OSError):
                os.read(wake_r, 512)
        if conn in ready:
            try:
                gone = conn.recv(1) == b""
            except OSError:
                gone = True
            if gone:                                  # the client was killed: so is the run
                with contextlib.suppress(OSError):
                    os.killpg(runner, signal.SIGKILL)
                _, status = os.waitpid(runner, 0)
                _end_adopted()
                os._exit(0)
    with contextlib.suppress(OSError):
        os.killpg(runner, signal.SIGKILL)             # what the run left in its group
    _end_adopted()                                    # and what it left to its monitor
    with contextlib.suppress(OSError):
        conn.sendall(b"exit %d\n" % status)
    os._exit(0)


def serve(folder, parent):
    """The server: it ends with the class (SIGTERM as its parent-death signal, or its
    parent gone) and removes its folder then, also when the class was killed."""
    def stop(signum, frame):            # once: a repeat (the parent-death signal comes for
        signal.signal(signal.SIGTERM, signal.SIG_IGN)   # each thread of the dying class)
        raise SystemExit(0)                             # must not cut the rmtree short
    signal.signal(signal.SIGTERM, stop)
    me = os.getpid()
    with contextlib.suppress(OSError, AttributeError):
        import ctypes
        ctypes.CDLL(None).prctl(1, int(signal.SIGTERM), 0, 0, 0)   # dies with the class
    try:
        if os.getppid() == parent:
            _serve(folder, parent)
    finally:
        if os.getpid() == me:
            _end_monitors()
            import shutil
            shutil.rmtree(folder, ignore_errors=True)


MONITORS = set()       # the server's monitors still running


def _end_monitors():
    """End the monitors (each ends its run) and reap every child, the ended ones too: a
    child left unreaped when the server ends would be adopted by a subreaper as a zombie."""
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    _signal_and_reap(MONITORS, signal.SIGTERM)


def _serve(folder, parent):
    """The server loop: preload, listen on ``folder/socket``, one monitor per connection."""
    base_path = [p for p in sys.path[1:]]
    import importlib
    for name in PRELOAD:
        with contextlib.suppress(Exception):
            importlib.import_module(name)
    with contextlib.suppress(Exception):
        import matplotlib.font_manager
        matplotlib.font_manager.fontManager.findfont("DejaVu Sans")
    for name in list(sys.modules):                    # nothing of the project's own code
        if name.split(".")[0] in ("aerial_mobility", "am_reference", "sitecustomize"):
            del sys.modules[name]
    client = os.path.join(folder, "python")
    path = os.path.join(folder, "socket")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(path)
    os.chmod(path, 0o666)
    server.listen(64)
    print("ready", flush=True)
    devnull = os.open(os.devnull, os.O_RDWR)
    os.dup2(devnull, 1)
    os.close(devnull)
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    while True:
        ready, _, _ = select.select([server], [], [], 1.0)
        with contextlib.suppress(ChildProcessError):
            while True:
                done, _ = os.waitpid(-1, os.WNOHANG)
                if not done:
                    break
                MONITORS.discard(done)
        if os.getppid() != parent:
            return
        if not ready:
            continue
        try:
            conn, _ = server.accept()
        except OSError:
            continue
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        monitor = os.fork()
        if monitor == 0:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            server.close()
            try:
                _monitor(conn, base_path, client)
            finally:
                os._exit(0)
        MONITORS.add(monitor)
        conn.close()


# ------------------------------------------------------------------ the class side
class ForkServer:
    """Start the server (``with ForkServer() as fs: ... fs.python``): a folder under the
    system's temporary directory (reachable by the unprivileged user) holds the socket and
    the client, ``fs.python``; set it as ``sys.executable`` where launches should use it."""

    def __init__(self, env=None):
        import subprocess
        self.folder = tempfile.mkdtemp(prefix="am_forkserver_")
        os.chmod(self.folder, 0o755)
        self.python = os.path.join(self.folder, "python")
        with open(self.python, "w") as f:
            f.write(CLIENT.format(python=sys.executable,
                                  socket=os.path.join(self.folder, "socket")))
        os.chmod(self.python, 0o755)
        home = os.path.join(self.folder, "home")
        os.mkdir(home)
        base = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": home,
                "MPLBACKEND": "Agg", "PYTHONHASHSEED": "0", "LC_ALL": "C.UTF-8",
                "PYTHONDONTWRITEBYTECODE": "1", "MPLCONFIGDIR": os.path.join(home, "mpl")}
        base.update(env or {})
        self.proc = subprocess.Popen(                 # by path: the package is never
            [sys.executable, os.path.abspath(__file__), self.folder,    # imported there
             str(os.getpid())], env=base, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            start_new_session=True, cwd=self.folder)
        ready = self.proc.stdout.readline()
        if ready.strip() != b"ready":
            self.close()
            raise RuntimeError("the fork server did not start")

    def close(self):
        """SIGTERM: the server ends its monitors, reaps them and removes its folder (a
        SIGKILL would leave its children to whoever adopts orphans); SIGKILL after 10 s."""
        with contextlib.suppress(OSError):
            self.proc.send_signal(signal.SIGTERM)
        import subprocess           # imported late (the server's own start stays light)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
        with contextlib.suppress(OSError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait()
        self.proc.stdout.close()
        import shutil
        shutil.rmtree(self.folder, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


if __name__ == "__main__":
    serve(sys.argv[1], int(sys.argv[2]))
