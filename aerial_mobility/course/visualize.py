"""meshcat animation of a question's runs: watch, export to HTML, take snapshots.

One scene for both vehicles. The quadrotor is drawn from meshcat primitives
(a body, four arms, four rotor discs and a red front marker), enlarged
``VEHICLE_SCALE`` times so that it is visible on metre-sized trajectories.
The planar vehicle is the same model seen from the side: its (x, y) plane is
drawn as the world x-z plane with the camera looking along +y.

The camera frames the whole question: every run's flown and desired path and a
grid just larger than them (:func:`set_camera`), seen in a three-quarter view
(3D) or face-on (2D), so that the vehicle is in the picture at every time, in
the live viewer, the ``--html`` export and the ``--snapshots``.

Each run of a question gets its own scene path ``/runs/<variant>`` (vehicle,
desired trajectory as a grey line, actual path as a coloured trail); all runs
play together in one animation at real time, and each can be shown or hidden
with its checkbox in the viewer's "Scene" menu.

The meshcat server is a subprocess listening on 127.0.0.1 only; :func:`session`
guarantees it never outlives this process (normal exit, exceptions, Ctrl-C,
SIGHUP, SIGQUIT, SIGTERM and, on Linux, SIGKILL), and every wait on it is bounded.
"""
import contextlib
import ctypes
import os
import queue
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ..math_utils import quat_to_R
from .files import atomic_path, atomic_write
from .plotting import FIGURE_DIR

VEHICLE_SCALE = 5.0
ARM = 0.0325 * VEHICLE_SCALE          # drawn arm offset (m)
COLORS = (0xff6a00, 0x1f77b4, 0x2ca02c, 0x9467bd, 0x8c564b, 0xe377c2, 0x17becf,
          0xbcbd22, 0x7f7f7f, 0xd62728)
FRAME_STRIDE = 1                      # one animation keyframe per simulation step (100 fps)
TRAIL_STEPS = 20                      # the trail grows in pieces of 20 steps (0.2 s)
CHROMIUM_CANDIDATES = ("chromium", "chromium-browser", "google-chrome")


class VisualizerUnavailable(RuntimeError):
    """meshcat could not start (ports taken, server crashed, ...)."""
    what = "could not start"


class ViewerNotResponding(VisualizerUnavailable):
    """The meshcat server did not become ready, or stopped answering, in time."""
    what = "server not responding"


# ------------------------------------------------------------------ server
# Every wait on the server is bounded: START_TIMEOUT for its two URL lines,
# REPLY_TIMEOUT for each answer on the zmq socket; then the run goes on without it.
START_TIMEOUT = 10.0                  # s (importing meshcat alone takes ~0.7 s)
REPLY_TIMEOUT = 5.0                   # s
POLL_INTERVAL = 0.1                   # s: how often a wait checks that the server still runs
SERVER_SCRIPT = Path(__file__).with_name("meshcat_server.py")
STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGHUP", "SIGQUIT", "SIGTERM")
                     if hasattr(signal, name))
PR_SET_PDEATHSIG = 1                  # <linux/prctl.h>


def _die_with_parent():
    """A ``preexec_fn`` giving the child SIGKILL when its parent dies (Linux), else None.

    The parent-death signal survives ``exec``; it covers the parent being killed
    with SIGKILL, where no handler of ours runs. The C function is looked up
    before the fork, so the child only makes two system calls.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def preexec():
        prctl(PR_SET_PDEATHSIG, ctypes.c_ulong(signal.SIGKILL), ctypes.c_ulong(0),
              ctypes.c_ulong(0), ctypes.c_ulong(0))
        if os.getppid() != parent:        # the parent died before prctl: go now
            os._exit(1)

    return preexec


class _BoundedSocket:
    """meshcat's zmq REQ socket, with every send and receive bounded in time.

    meshcat 0.3.2 blocks in ``socket.recv()`` for as long as the server does not
    answer (forever when it hangs or died). Here each wait polls in short steps,
    gives up after ``timeout`` seconds and stops at once when the server has exited.
    """

    def __init__(self, socket, proc, timeout):
        self.socket, self.proc, self.timeout = socket, proc, timeout

    def _wait(self, event):
        deadline = time.monotonic() + self.timeout
        while not self.socket.poll(int(POLL_INTERVAL * 1000), event):
            if self.proc.poll() is not None:
                raise ViewerNotResponding(f"it exited with status {self.proc.returncode}")
            if time.monotonic() > deadline:
                raise ViewerNotResponding(f"no answer within {self.timeout:g} s")

    def send(self, data, *args, **kwargs):
        import zmq
        self._wait(zmq.POLLOUT)
        return self.socket.send(data, zmq.NOBLOCK)

    def send_multipart(self, frames, *args, **kwargs):
        import zmq
        self._wait(zmq.POLLOUT)
        return self.socket.send_multipart(frames, zmq.NOBLOCK)

    def recv(self, *args, **kwargs):
        import zmq
        self._wait(zmq.POLLIN)
        return self.socket.recv(zmq.NOBLOCK)

    def close(self):
        self.socket.close(linger=0)


def _server_window(proc, zmq_url, web_url):
    """A ``meshcat.visualizer.ViewerWindow`` on our server, through a bounded socket."""
    import zmq
    from meshcat.visualizer import ViewerWindow

    class Window(ViewerWindow):
        def __init__(self):               # meshcat's would start a server or ask for the URL
            self.server_proc, self.zmq_url, self.web_url = proc, zmq_url, web_url
            self.connect_zmq()

        def connect_zmq(self):
            socket = self.context.socket(zmq.REQ)
            socket.setsockopt(zmq.LINGER, 0)  # never block the exit on unsent commands
            socket.connect(self.zmq_url)
            self.zmq_socket = _BoundedSocket(socket, proc, REPLY_TIMEOUT)

    return Window()


def _read_urls(proc, timeout):
    """The server's ``zmq_url`` and ``web_url`` lines, waiting at most ``timeout`` s."""
    lines = queue.Queue()

    def pump():                           # a thread: reading a pipe with a deadline, portably
        for raw in proc.stdout:
            lines.put(raw.decode(errors="replace").strip())
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    urls, deadline = {}, time.monotonic() + timeout
    while len(urls) < 2:
        try:
            line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            raise ViewerNotResponding(f"not ready after {timeout:g} s") from None
        if line is None:
            try:
                proc.wait(timeout=POLL_INTERVAL * 10)
            except subprocess.TimeoutExpired:
                pass
            raise VisualizerUnavailable(_last_line(proc.stderr)
                                        or f"the server exited with status {proc.returncode}")
        key, _, value = line.partition("=")
        if key in ("zmq_url", "web_url"):
            urls[key] = value
    return urls["zmq_url"], urls["web_url"]


def _last_line(file):
    """The last non-empty line of the server's stderr, an error's prefix dropped."""
    file.seek(0)
    lines = [line.strip() for line in file.read().decode(errors="replace").splitlines()]
    last = next((line for line in reversed(lines) if line), "")
    kind, _, message = last.partition(": ")
    return message if kind.endswith(("Error", "Exception")) and message else last


def start_visualizer():
    """Start our meshcat server and connect to it; raise :class:`VisualizerUnavailable`.

    The server (:mod:`.meshcat_server`) listens on 127.0.0.1 only, stays in this
    process's group (a Ctrl-C or a hang-up of the terminal reaches it too) and dies
    with this process, however it ends (see :func:`_die_with_parent`).
    """
    try:
        import meshcat
    except ImportError as exc:
        raise VisualizerUnavailable(str(exc)) from None
    env = dict(os.environ)                # meshcat found where this process found it
    site = os.path.dirname(os.path.dirname(os.path.abspath(meshcat.__file__)))
    env["PYTHONPATH"] = os.pathsep.join(p for p in (site, env.get("PYTHONPATH")) if p)
    stderr = tempfile.TemporaryFile()     # unnamed: gone when closed; never a full pipe
    try:
        proc = subprocess.Popen([sys.executable, "-u", str(SERVER_SCRIPT),
                                 "--parent", str(os.getpid())],
                                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=stderr, env=env, preexec_fn=_die_with_parent())
    except OSError as exc:
        stderr.close()
        raise VisualizerUnavailable(str(exc)) from None
    proc.stderr = stderr
    try:
        zmq_url, web_url = _read_urls(proc, START_TIMEOUT)
        return meshcat.Visualizer(window=_server_window(proc, zmq_url, web_url))
    except VisualizerUnavailable:
        _stop(proc)
        raise
    except Exception as exc:              # noqa: BLE001 -- any failure: no animation
        _stop(proc)
        reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise VisualizerUnavailable(reason) from None
    except BaseException:                 # Ctrl-C, a stop signal: no server left behind
        _stop(proc)
        raise


def _stop(proc):
    """Kill the server (it keeps nothing worth a graceful end) and reap it."""
    if proc.poll() is None:
        proc.kill()
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:     # unkillable (uninterruptible sleep): not waited for
        pass
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()


def stop_visualizer(vis):
    """Stop the server and close the socket (there is no ``vis.close()`` in meshcat 0.3.2)."""
    window = vis.window
    proc = getattr(window, "server_proc", None)
    if proc is not None:
        _stop(proc)
    socket = getattr(window, "zmq_socket", None)
    if socket is not None:
        socket.close()


def _exit_on_signal(signum, frame):
    raise SystemExit(128 + signum)        # the shell's convention: 129 hang-up, 143 SIGTERM


@contextlib.contextmanager
def session():
    """A meshcat visualizer whose server never outlives the block.

    SIGHUP, SIGQUIT and SIGTERM end the process with status 128 + signum after
    stopping the server; Ctrl-C raises KeyboardInterrupt as usual; an exception
    stops it on the way out; SIGKILL is covered by the parent-death signal.
    """
    main = threading.current_thread() is threading.main_thread()
    previous = {s: signal.signal(s, _exit_on_signal) for s in STOP_SIGNALS} if main else {}
    try:
        vis = start_visualizer()          # handlers first: no window without them
        try:
            yield vis
        finally:
            stop_visualizer(vis)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)


# ------------------------------------------------------------------- scene
def add_vehicle(vis, color):
    """Draw a quadrotor from primitives under ``vis`` (body frame: x forward, z up)."""
    import meshcat.geometry as g
    import meshcat.transformations as tf
    body = g.MeshLambertMaterial(color=color)
    dark = g.MeshLambertMaterial(color=0x333333)
    rotor = g.MeshLambertMaterial(color=0x555555, opacity=0.6, transparent=True)
    vis["body"].set_object(g.Box([0.6 * ARM, 0.6 * ARM, 0.25 * ARM]), body)
    for i, (x, y) in enumerate(((ARM, -ARM), (-ARM, -ARM), (-ARM, ARM), (ARM, ARM))):
        length = np.hypot(x, y)
        arm = vis[f"arm{i + 1}"]
        arm.set_object(g.Box([length, 0.12 * ARM, 0.08 * ARM]), dark)
        arm.set_transform(tf.translation_matrix([x / 2, y / 2, 0.0])
                          @ tf.rotation_matrix(np.arctan2(y, x), [0, 0, 1]))
        disc = vis[f"rotor{i + 1}"]
        disc.set_object(g.Cylinder(0.05 * ARM, 0.55 * ARM), rotor)
        # meshcat cylinders lie along y: turn the disc flat, lift it onto the arm tip
        disc.set_transform(tf.translation_matrix([x, y, 0.1 * ARM])
                           @ tf.rotation_matrix(np.pi / 2, [1, 0, 0]))
    vis["front"].set_object(g.Sphere(0.18 * ARM), g.MeshLambertMaterial(color=0xff0000))
    vis["front"].set_transform(tf.translation_matrix([0.45 * ARM, 0.0, 0.05 * ARM]))


def add_line(vis, points, color, width=2):
    import meshcat.geometry as g
    pts = np.ascontiguousarray(np.asarray(points, dtype=np.float32).T)
    vis.set_object(g.Line(g.PointsGeometry(pts), g.LineBasicMaterial(color=color,
                                                                     linewidth=width)))


def add_trail(vis, points, color):
    """The actual path as pieces of ``TRAIL_STEPS`` steps, hidden until flown.

    Returns ``[(name, first step)]``; the animation makes each piece visible at its
    first step, so the trail grows behind the vehicle.
    """
    pieces = []
    for start in range(0, max(len(points) - 1, 1), TRAIL_STEPS):
        name = f"{start:06d}"
        add_line(vis[name], points[start:start + TRAIL_STEPS + 1], color, 2)
        vis[name].set_property("visible", start == 0)
        pieces.append((name, start))
    return pieces


def world_points(p, planar):
    """Positions in the 3D world: the planar (x, y) is drawn as (x, 0, y)."""
    p = np.asarray(p, dtype=float)
    return np.column_stack([p[:, 0], np.zeros(len(p)), p[:, 1]]) if planar else p


def poses(log, planar):
    """4x4 homogeneous transforms (float64) of the vehicle at every logged sample."""
    n = len(log.t)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = world_points(log.p, planar)
    if planar:
        # planar theta turns the body counter-clockwise in (x, y) = world (x, z):
        # a rotation about world y by -theta
        c, s = np.cos(log.attitude), np.sin(log.attitude)
        T[:, 0, 0], T[:, 0, 2], T[:, 2, 0], T[:, 2, 2] = c, -s, s, c
    else:
        T[:, :3, :3] = quat_to_R(log.quaternion)
    return T


CAMERA_FOV = 75.0                     # meshcat 0.3.2's default camera: vertical field of view (deg)
MIN_ASPECT = 4 / 3                    # the frame is fitted for windows at least this wide (960 x 720)
VEHICLE_RADIUS = 1.6 * ARM            # drawn vehicle: arm tip plus rotor disc (m)
FRAME_MARGIN = 1.08                   # room around the fitted box (fraction of the view)
VIEW_3D = (-1.0, -1.4, 1.1)          # three-quarter view: from front-left, above (world frame)
VIEW_2D = (0.0, -1.0, 0.0)            # the planar x-z plane seen face-on, looking along +y
GRID_CELL = 0.5                       # grid spacing (m)
GRID_BEHIND = 0.5                     # 2D: the grid wall stands this far behind the x-z plane (m)


def scene_points(results, planar):
    """Every run's flown and desired positions in the world frame (m), ``(N, 3)``."""
    return np.concatenate([world_points(p, planar) for r in results
                           for p in (r.log.p, r.log.ref.p)])


def _view_basis(direction):
    """Unit vectors ``w`` (target to camera), ``right`` and ``up`` of a camera along ``direction``
    whose up is world z (meshcat's orbit camera keeps world z up)."""
    w = np.asarray(direction, dtype=float)
    w = w / np.linalg.norm(w)
    right = np.cross(-w, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right)
    return w, right, np.cross(right, -w)


def camera_distance(points, target, direction, pad=VEHICLE_RADIUS, fov=CAMERA_FOV,
                    aspect=MIN_ASPECT, margin=FRAME_MARGIN):
    """Distance from ``target`` along ``direction`` at which every point is in view.

    A point ``q`` (relative to the target) is seen at depth ``d - q.w`` with offsets
    ``q.right`` and ``q.up``; it is inside the frustum when each offset (plus ``pad``: the
    drawn vehicle's radius around a position, a scalar or one per point) is at most
    ``tan(half angle)`` times the depth. The smallest ``d`` that holds for all points is
    the fit.
    """
    w, right, up = _view_basis(direction)
    tan_v = np.tan(np.radians(fov) / 2) / margin
    tan_h = tan_v * aspect
    q = np.asarray(points, dtype=float) - target
    need = q @ w + np.maximum((np.abs(q @ right) + pad) / tan_h, (np.abs(q @ up) + pad) / tan_v)
    return float(max(need.max(), 0.5))


def fit_view(points, direction, pad=VEHICLE_RADIUS, passes=3):
    """``(target, distance)`` of a camera along ``direction`` that frames ``points``.

    Starts at the centre of the points' bounding box and moves the target sideways
    (along the view's right and up) until the points' image is centred, refitting the
    distance each time.
    """
    points = np.asarray(points, dtype=float)
    w, right, up = _view_basis(direction)
    target = (points.min(axis=0) + points.max(axis=0)) / 2
    for _ in range(passes):
        d = camera_distance(points, target, direction, pad)
        q = points - target
        depth = d - q @ w
        sx, sy = (q @ right) / depth, (q @ up) / depth      # image coordinates (tan of angle)
        target = target + d * ((sx.max() + sx.min()) / 2 * right + (sy.max() + sy.min()) / 2 * up)
    return target, camera_distance(points, target, direction, pad)


def add_grid(vis, points, planar, cell=GRID_CELL):
    """A grid sized to the scene in place of meshcat's 20 m one: the floor z = 0 (3D), or a
    wall behind the planar x-z plane (2D), with lines every ``cell`` metres.

    (Headless Chromium drops every line of meshcat's big grid that reaches behind the
    camera, so snapshots showed only its far corner; a grid just larger than the scene is
    whole in view.) Returns the segments' end points ``(M, 3)``.
    """
    import meshcat.geometry as g
    low = np.floor(points.min(axis=0) / cell - 0.25) * cell
    high = np.ceil(points.max(axis=0) / cell + 0.25) * cell
    a_axis, b_axis = (0, 2) if planar else (0, 1)
    normal = 3 - a_axis - b_axis
    level = GRID_BEHIND if planar else min(0.0, points[:, 2].min())
    segments = []
    for fixed, other in ((a_axis, b_axis), (b_axis, a_axis)):
        for value in np.arange(low[fixed], high[fixed] + cell / 2, cell):
            for end in (low[other], high[other]):
                point = np.empty(3)
                point[fixed], point[other], point[normal] = value, end, level
                segments.append(point)
    vis.set_object(g.LineSegments(g.PointsGeometry(np.array(segments, dtype=np.float32).T),
                                  g.LineBasicMaterial(color=0xb0b0b0)))
    return np.array(segments)


def set_camera(vis, planar, points, also=()):
    """Frame ``points`` (world frame, m): every one, with the drawn vehicle around it, and the
    points ``also`` (the grid's line ends) stay in view; the camera orbits their middle.

    meshcat 0.3.2's orbit controls always look at the origin and cannot be moved from
    Python, so the scene is moved instead: the runs, the grid and the axes are shifted by
    minus the target (the world keeps its look; the origin of the view is the target).
    The camera is placed, at the distance that keeps every point in view, along a
    three-quarter view (3D) or along +y facing the planar x-z plane (2D). Its position is
    set in meshcat's y-up frame ``/Cameras/default/rotated``: world (x, y, z) = (x, -z, y)
    there. Returns the target (world frame).
    """
    import meshcat.transformations as tf
    direction = np.asarray(VIEW_2D if planar else VIEW_3D, dtype=float)
    direction = direction / np.linalg.norm(direction)
    also = np.reshape(np.asarray(also, dtype=float), (-1, 3))
    pad = np.r_[np.full(len(points), VEHICLE_RADIUS), np.zeros(len(also))]
    target, distance = fit_view(np.concatenate([points, also]), direction, pad)
    for path in ("runs", "grid", "/Axes"):
        vis[path].set_transform(tf.translation_matrix(-target))
    x, y, z = distance * direction
    vis["/Cameras/default/rotated/<object>"].set_property("position", [x, z, -y])
    return target


def build_scene(vis, results):
    """Draw every run and load one animation of all of them; return the duration (s)."""
    import meshcat.geometry as g
    import meshcat.transformations as tf
    from meshcat.animation import Animation
    planar = results[0].run.vehicle == "2d"
    vis.delete()
    trails = []
    for i, result in enumerate(results):
        log, color = result.log, COLORS[i % len(COLORS)]
        run_vis = vis["runs"][result.run.variant]
        add_vehicle(run_vis["quad"], color)
        desired = world_points(log.ref.p, planar)
        add_line(run_vis["desired"], desired, 0x888888, 1)
        run_vis["goal"].set_object(g.Sphere(0.02), g.MeshLambertMaterial(color=0x888888))
        run_vis["goal"].set_transform(tf.translation_matrix(desired[-1]))
        pieces = add_trail(run_vis["trail"], world_points(log.p, planar), color)
        trails.append((result.run.variant, pieces))
    points = scene_points(results, planar)
    vis["/Grid"].set_property("visible", False)        # meshcat's 20 m grid: see add_grid
    grid = add_grid(vis["grid"], points, planar)
    set_camera(vis, planar, points, also=grid)

    dt = results[0].log.t[1] - results[0].log.t[0] if len(results[0].log.t) > 1 else 0.01
    anim = Animation(default_framerate=1.0 / (dt * FRAME_STRIDE))
    transforms = [poses(r.log, planar) for r in results]
    n_frames = max(len(T) for T in transforms)
    for f, k in enumerate(range(0, n_frames, FRAME_STRIDE)):
        with anim.at_frame(vis, f) as frame:
            for result, T in zip(results, transforms):
                frame["runs"][result.run.variant]["quad"].set_transform(T[min(k, len(T) - 1)])
    for variant, pieces in trails:                # each piece appears when the vehicle starts it
        for name, start in pieces:
            for frame_index, visible in ((0, start == 0), (start // FRAME_STRIDE, True)):
                with anim.at_frame(vis, frame_index) as frame:
                    frame["runs"][variant]["trail"][name].set_property("visible", "boolean",
                                                                       visible)
    vis.set_animation(anim, play=True, repetitions=1)
    return (n_frames - 1) * dt


def offline_html(vis):
    """The scene and animation as one self-contained HTML file (three.js inlined)."""
    return vis.static_html()


# --------------------------------------------------------------- snapshots
def find_chromium():
    for name in CHROMIUM_CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


SEEK_SCRIPT = """
<script>
  // aerial_mobility snapshot: the scene's commands arrive asynchronously (fetch);
  // once all %(commands)d have been handled, stop the animation at one simulated time.
  (function () {
    var handled = 0;
    var handle = viewer.handle_command_bytearray.bind(viewer);
    viewer.handle_command_bytearray = function (data) {
      handle(data);
      handled += 1;
      if (handled === %(commands)d) {
        viewer.animator.pause();
        // through t = 0 first: the static page binds the animation before the trail
        // pieces are hidden, and three.js only writes a property when its value changes
        viewer.animator.seek(0);
        viewer.animator.seek(%(time)r);
        viewer.set_dirty();
      }
    };
    document.querySelectorAll('.dg').forEach(function (e) { e.style.display = 'none'; });
  })();
</script>
</body>"""


def snapshot(html, time, path, chromium=None, size=(960, 720), timeout=90):
    """Render ``html`` at simulated ``time`` (s) to the PNG ``path`` with headless Chromium."""
    chromium = chromium or find_chromium()
    if chromium is None:
        raise FileNotFoundError("no Chromium found: install the Debian package 'chromium' "
                                "(apt-get install -y chromium)")
    head, _, tail = html.rpartition("</body>")
    commands = html.count('fetch("data:')
    page = head + SEEK_SCRIPT % {"time": float(time), "commands": commands} + tail
    path = Path(path).resolve()
    with tempfile.TemporaryDirectory(prefix="am_snapshot_") as tmp, atomic_path(path) as shot:
        page_file = Path(tmp) / "scene.html"
        page_file.write_text(page, encoding="utf-8")
        cmd = [chromium, "--headless", "--no-sandbox", "--enable-unsafe-swiftshader",
               "--disable-gpu", "--disable-background-networking", "--no-first-run",
               "--disable-component-update", "--disable-sync", "--hide-scrollbars",
               f"--user-data-dir={tmp}/profile", f"--window-size={size[0]},{size[1]}",
               "--virtual-time-budget=3000", f"--screenshot={shot}", page_file.as_uri()]
        proc = subprocess.run(cmd, capture_output=True, timeout=timeout)
        if shot.stat().st_size == 0:          # atomic_path made it empty; Chromium wrote nothing
            last = proc.stderr.decode(errors="replace").strip().splitlines()[-1:]
            raise RuntimeError(f"Chromium wrote no screenshot (exit {proc.returncode})"
                               + (f": {last[0]}" if last else ""))
    return path


def snapshot_paths(results, times, directory=FIGURE_DIR):
    run = results[0].run
    stem = f"{'2d' if run.vehicle == '2d' else '3d'}_q{run.question}"
    if len(results) == 1:
        stem += f"_{run.variant}"
    return [Path(directory) / f"{stem}_meshcat_t{t:.2f}.png" for t in times]


# ---------------------------------------------------------------- front end
def present(results, html=None, snapshots=(), wait=True, out=None, err=None):
    """Animate ``results`` in meshcat; optionally export HTML and take snapshots.

    Parameters
    ----------
    results : list of experiments.Result
        The runs of one question (one vehicle), drawn together.
    html : str or Path, optional
        Write the animation as one offline HTML file there.
    snapshots : sequence of float, s
        Simulated times of PNG screenshots (saved under ``figures/``; needs Chromium).
    wait : bool
        Keep the server up until Enter (only on a terminal).
    out, err : text streams (default stdout, stderr)

    Returns
    -------
    bool
        False when a requested output (HTML, snapshots) could not be made.
    """
    import sys
    out, err = out or sys.stdout, err or sys.stderr
    shown = [r for r in results if len(r.log.t) > 0]
    if not shown:
        return True
    try:
        with session() as vis:
            return _present(vis, shown, html, tuple(snapshots), wait, out, err)
    except VisualizerUnavailable as exc:
        print(f"meshcat {exc.what} ({exc}); continuing without animation", file=err)
        return not (html or snapshots)


def _present(vis, results, html_path, snapshots, wait, out, err):
    duration = build_scene(vis, results)
    print(f"\nmeshcat: open {vis.url()} to watch the animation ({duration:.1f} s at real "
          "time; replay with 'reset' and 'play' under Animations; each run can be hidden "
          "under Scene > runs)", file=out)
    ok = True
    html = offline_html(vis) if (html_path or snapshots) else None
    if html_path:
        atomic_write(html_path, html)
        print(f"meshcat: standalone HTML written to {html_path}", file=out)
    if snapshots:
        try:
            paths = snapshot_paths(results, snapshots)
            paths[0].parent.mkdir(parents=True, exist_ok=True)
            for t, path in zip(snapshots, paths):
                snapshot(html, t, path)
            print("meshcat: snapshots " + ", ".join(str(p) for p in paths), file=out)
        except (FileNotFoundError, RuntimeError, subprocess.TimeoutExpired) as exc:
            print(f"--snapshots failed: {exc}", file=err)
            ok = False
    if wait:
        wait_for_enter(out)
    return ok


PROMPT = "Press Enter (or Ctrl-C) to stop the meshcat server... "


class _Interrupted(Exception):
    """Ctrl-C at the prompt (a private exception: not taken for a Ctrl-C during a run)."""


def _interrupt(signum, frame):
    raise _Interrupted


def wait_for_enter(out, stdin=None):
    """Keep the server up until Enter, end of input or Ctrl-C; never waits without a terminal.

    Not ``input()``: a SIGINT arriving just before it blocks in ``read`` is only
    handled at the next keystroke. Here the Ctrl-C handler is in place before the
    prompt is printed, and stdin is polled in steps of 0.25 s, so a signal is
    handled at once (or within one step) whenever it comes.
    """
    stdin = sys.stdin if stdin is None else stdin
    if not stdin or not stdin.isatty():
        print("meshcat: stdin is not a terminal, not waiting (the server stops now)", file=out)
        return
    main = threading.current_thread() is threading.main_thread()
    if os.name != "posix" or not main:    # no select() on a console; no handler off main
        try:
            input(PROMPT)
        except (EOFError, KeyboardInterrupt):
            print(file=out)
        return
    previous = signal.signal(signal.SIGINT, _interrupt)
    try:
        print(PROMPT, end="", file=out, flush=True)
        fd = stdin.fileno()
        while True:
            ready, _, _ = select.select([fd], [], [], 0.25)
            if ready:
                data = os.read(fd, 4096)
                if not data:              # Ctrl-D: end of input
                    print(file=out)
                    break
                if b"\n" in data or b"\r" in data:
                    break
    except _Interrupted:
        print(file=out)
    finally:
        signal.signal(signal.SIGINT, previous if previous is not None else signal.SIG_DFL)
