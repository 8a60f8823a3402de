"""meshcat animation of a question's runs: watch, export to HTML, take snapshots.

One scene for both vehicles. The quadrotor is drawn from meshcat primitives
(a body and four arms in the run's colour, four rotor discs and a red front marker),
magnified by one stated factor for the whole animation (the key says it: the real one,
9.2 cm motor to motor, would be a dot on metre-sized trajectories), so that it stands
for the same size at every time. A black scale bar of a stated length, fixed to the
camera and scaled with the framing, measures the picture at every time.
The planar vehicle is the same model seen from the side: its (x, y) plane is
drawn as the world x-z plane with the camera looking along +y.

Each run of a question gets its own scene path ``/runs/<variant>`` (vehicle,
desired trajectory as a grey line, actual path as a trail in the run's colour);
all runs play together in one animation at real time, and each can be shown or
hidden with its checkbox in the viewer's "Scene" menu. What the animation shows
is what was flown, when it was flown, at its true scale:

- the trail at time t is the path flown up to t: one line per run, of which the
  animation draws the points of every step up to t (:func:`build_scene`);
- the camera is orthographic, the 2D grid lies in the vehicle's plane: grid squares
  measure metres where the vehicle flies (:func:`add_camera`, :func:`add_grid`);
- the framing follows the flight: at every step the scene is moved and scaled so that
  the path flown so far fills the frame (:func:`framing`);
- runs whose flown paths coincide (within ``COINCIDE`` at every time) are drawn
  ``RUN_OFFSET`` apart to the picture's right (or up), and their key entries say so
  (:func:`run_offsets`); nothing else (numbers, JSON, figures) is shifted;
- a key fixed to the camera names each run's colour (:func:`add_key`); the HTML
  export and the snapshots show the animation's time (:data:`TIME_LABEL`).

The live viewer, the ``--html`` export and the ``--snapshots`` (that HTML rendered
by headless Chromium) get the same commands.

The meshcat server is a subprocess listening on 127.0.0.1 only; :func:`session`
guarantees it never outlives this process (normal exit, exceptions, Ctrl-C,
SIGHUP, SIGQUIT, SIGTERM and, on Linux, SIGKILL), and every wait on it is bounded.

Why one file of about 950 lines (over the project's ~600): it has one concern, the meshcat
scene of a question's runs, and every part serves that scene: the server section starts
and stops the one process the scene is sent to (what it runs is ``meshcat_server.py``,
a file of its own because it is another process); the scene section builds it; the
snapshots are that scene's HTML rendered by Chromium; the front end picks among viewer,
HTML and snapshots. They share the scene's vocabulary (frame size, scale, the run
colours of :mod:`.plotting`, the key). The section rules below (server, scene,
snapshots, front end) are the seams along which it would split, the server first
(``tests/test_architecture.py`` would then place the new module in a layer).
"""
import contextlib
import ctypes
import math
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
from .plotting import FIGURE_DIR, PALETTE, run_color_int
from .runs import run_label
from .tables import file_list, wrap

ARM = 0.0325                          # arm offset of the model (m), as the vehicles'
COLORS = tuple(run_color_int(i) for i in range(len(PALETTE)))   # the figures' run colours
FRAME_STRIDE = 1                      # one animation keyframe per simulation step (100 fps)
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
    dark = body                        # the whole vehicle in its run's colour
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


# The view: an orthographic camera (no perspective: one metre is as long everywhere in
# the picture, and the grid squares measure metres), looking at the origin from
# CAMERA_DISTANCE along VIEW_2D or VIEW_3D. Its frustum is fixed in camera units
# (HALF_HEIGHT up and down, 4:3 wide); the framing is done by moving and scaling the
# scene (the node /meshcat, with every run and the grid) at every step, so that the
# path flown so far, the reference so far and the drawn vehicles fill the frame below
# the key. The frame only grows: what has been flown stays in the picture.
FRAME_SIZE = (960, 720)               # px: the snapshots, and the window shape the frame is
#                                       fitted for (meshcat keeps the left edge and the height
#                                       of the view; a wider window shows more on the right)
HALF_HEIGHT = 1.0                     # orthographic frustum: top = 1, bottom = -1 (camera units)
HALF_WIDTH = HALF_HEIGHT * FRAME_SIZE[0] / FRAME_SIZE[1]
CAMERA_DISTANCE = 100.0               # camera units from the origin, far from the scaled scene
VIEW_3D = (-1.0, -1.4, 1.1)          # three-quarter view: from front-left, above (world frame)
VIEW_2D = (0.0, -1.0, 0.0)            # the planar x-z plane seen face-on, looking along +y
VEHICLE_RADIUS = 1.6 * ARM            # the model's radius: arm tip plus rotor disc (m)
VEHICLE_ON_SCREEN = 0.14              # its drawn radius at most (camera units: 50 px of 720)
GOAL_RADIUS = 0.02                    # m: the goal's ball (the reference's last point)
GOAL_ON_SCREEN = 0.018                # its drawn radius (camera units: 6.5 px of 720)
MIN_SPAN = 0.6                        # m: the framed box is at least this wide and high
EDGE = 0.04                           # camera units kept free at the frame's edges
GRID_CELL = 0.5                       # grid spacing (m)
GRID_BEHIND = 0.01                    # 2D: the grid lies just behind the vehicle's plane (m)
BACKGROUND = [1.0, 1.0, 1.0]          # white: the grid and the key read as on paper
KEY_FONT = 10                         # pt (1 pt = 1.39 px of the 960 x 720 frame)
KEY_ROWS = 4                          # the key's entries fill columns of at most 4
#: The key's last lines: the vehicle's drawn scale and the scale bar's length.
KEY_NOTES = lambda magnify, bar: [f"vehicle drawn {magnify}× its size (9.2 cm motor to motor)",
                                  f"black bar: {bar}"]
SCALE_BAR_PX = 5                      # the scale bar's thickness (px of 720, at least)
TRAIL_OFFSETS = ((1, 0), (-1, 0), (0, 1), (0, -1))   # px: the trail drawn 3 px wide
COINCIDE = 0.05                       # m: runs flown this close at every time coincide ...
RUN_OFFSET = 0.3                      # m: ... and are drawn this far apart (right or up)
TIME_LABEL_PX = 30                    # height of the snapshot's time label (px)
DISCRETE = 2300                       # three.js InterpolateDiscrete: a key holds until the next


def view_basis(planar):
    """Unit vectors (world frame) ``w`` (origin to camera), ``right`` and ``up`` of the view;
    up is world z (meshcat's orbit camera keeps world z up)."""
    w = np.asarray(VIEW_2D if planar else VIEW_3D, dtype=float)
    w = w / np.linalg.norm(w)
    right = np.cross(-w, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right)
    return w, right, np.cross(right, -w)


def scene_points(results, planar, offsets=None):
    """Every run's flown and desired positions in the world frame (m), ``(N, 3)``, each
    run shifted by its drawn offset (:func:`run_offsets`)."""
    offsets = np.zeros((len(results), 3)) if offsets is None else offsets
    return np.concatenate([world_points(p, planar) + o for r, o in zip(results, offsets)
                           for p in (r.log.p, r.log.ref.p)])


def run_offsets(results, planar):
    """The shift (world frame, m) each run is drawn with, ``(n, 3)``: a run whose flown
    path is within ``COINCIDE`` of an earlier run's at every common time is drawn
    ``RUN_OFFSET`` further than the last run it coincides with, to the picture's right,
    or up where its path spans less height than width (a shift along a path would not
    part it), so that runs flying the same path are told apart; the others are not
    shifted."""
    _, right, up = view_basis(planar)
    shifts = np.zeros((len(results), 3))
    for i, a in enumerate(results):
        q = world_points(a.log.p, planar)
        aside = up if np.ptp(q @ up) < np.ptp(q @ right) else right
        for j in range(i):
            b = results[j]
            n = min(len(a.log.p), len(b.log.p))
            if (np.linalg.norm(a.log.p[:n] - b.log.p[:n], axis=1).max() < COINCIDE
                    and np.linalg.norm(shifts[j]) + RUN_OFFSET > np.linalg.norm(shifts[i])):
                shifts[i] = shifts[j] + RUN_OFFSET * aside
    return shifts


def shift_words(shift, planar):
    """The key's words for a run's drawn shift: ", drawn 0.3 m right" ('' if none)."""
    _, right, up = view_basis(planar)
    words = [f"{d:g} m {name}" for d, name in ((round(float(shift @ right), 6), "right"),
                                                 (round(float(shift @ up), 6), "up")) if d]
    return ", drawn " + " and ".join(words) if words else ""


def add_grid(vis, points, planar, cell=GRID_CELL):
    """A grid sized to the scene: the floor z = min(0, lowest point) (3D), or the planar
    x-z plane itself (2D, GRID_BEHIND behind the paths), with lines every ``cell`` metres
    on whole multiples of ``cell``. Returns the segments' end points ``(M, 3)``."""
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
                                  g.LineBasicMaterial(color=0xb8b8b8)))
    return np.array(segments)


def _running_box(values):
    """Running minimum and maximum over the first axis (the bounding box so far)."""
    return np.minimum.accumulate(values, axis=0), np.maximum.accumulate(values, axis=0)


def framing(results, planar, steps, key_height=0.0, offsets=None):
    """Scale and offset of the scene at the given steps: ``(scale (n,), position (n, 3))``.

    At step k the box framed holds, in the view plane, every run's flown positions up to
    step k (a run that ended stays at its last sample), its start and its whole desired
    path, at least
    ``MIN_SPAN`` wide and high. It is scaled to fill the frame below the key
    (``key_height`` camera units at the top), less ``EDGE`` at the edges and the drawn
    vehicle's radius ``VEHICLE_ON_SCREEN`` around it, and centred there. A world point
    ``p`` is drawn at ``scale * p + position`` (camera units; the camera looks at the
    origin). The box only grows, so the scale only decreases. Each run is framed where it
    is drawn, shifted by its row of ``offsets`` (:func:`run_offsets`).
    """
    w, right, up = view_basis(planar)
    basis = np.stack([right, up, w])                         # rows: view coordinates
    offsets = np.zeros((len(results), 3)) if offsets is None else offsets
    lows, highs = [], []
    for r, o in zip(results, offsets):
        q = (world_points(r.log.p, planar) + o) @ basis.T        # (N, 3) view coordinates
        low, high = _running_box(q[np.minimum(np.arange(steps[-1] + 1), len(q) - 1)])
        lows.append(low[steps])
        highs.append(high[steps])
        d = (np.concatenate([world_points(r.log.ref.p, planar),
                             world_points(r.log.p[:1], planar)]) + o) @ basis.T
        lows.append(np.broadcast_to(d.min(axis=0), (len(steps), 3)))  # the whole desired
        highs.append(np.broadcast_to(d.max(axis=0), (len(steps), 3)))  # path and the start
    low, high = np.min(lows, axis=0), np.max(highs, axis=0)
    centre = (low + high) / 2
    span = np.maximum(high - low, MIN_SPAN)
    width = 2 * (HALF_WIDTH - EDGE - VEHICLE_ON_SCREEN)
    height = 2 * (HALF_HEIGHT - EDGE - VEHICLE_ON_SCREEN) - key_height
    scale = np.minimum(width / span[:, 0], height / span[:, 1])
    middle = np.array([0.0, -key_height / 2, 0.0])               # of the free frame
    position = (middle - scale[:, None] * centre) @ basis         # back to world axes
    return scale, position


def add_camera(vis, planar):
    """The orthographic camera: frustum fixed, looking at the origin along the view."""
    import meshcat.geometry as g
    camera = vis["/Cameras/default/rotated"]
    camera.set_object(g.OrthographicCamera(left=-HALF_WIDTH, right=HALF_WIDTH,
                                           top=HALF_HEIGHT, bottom=-HALF_HEIGHT,
                                           near=CAMERA_DISTANCE / 10, far=CAMERA_DISTANCE * 10))
    # the camera lives in meshcat's y-up frame: world (x, y, z) = (x, -z, y) there
    x, y, z = CAMERA_DISTANCE * view_basis(planar)[0]
    camera["<object>"].set_property("position", [x, z, -y])


def key_image(labels, colors, dpi=200):
    """The key (a swatch of each run's colour and its name, then the notes of
    :data:`KEY_NOTES`) as a PNG; returns
    ``(png bytes, (width, height) in px of the 960 x 720 frame)``.

    Entries fill columns of ``KEY_ROWS``; fewer columns when the key would be wider than
    two thirds of the frame.
    """
    import io
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    frame_dpi = 100                                  # 1 inch = 100 px of the frame
    handles = [Line2D([], [], color=f"#{c:06x}", lw=4) for c in colors]
    handles += [Line2D([], [], color="none"),                 # the notes: vehicle, scale bar
                Line2D([], [], color="black", lw=3)][:len(labels) - len(colors)]
    ncol = -(-len(labels) // KEY_ROWS)
    while True:
        fig = Figure(figsize=(FRAME_SIZE[0] / frame_dpi, FRAME_SIZE[1] / frame_dpi),
                     dpi=frame_dpi)
        FigureCanvasAgg(fig)
        legend = fig.legend(handles, labels, loc="upper left", ncol=ncol, fontsize=KEY_FONT,
                            frameon=True, framealpha=0.9, edgecolor="#999999",
                            borderaxespad=0.2, handlelength=1.6, columnspacing=1.2)
        fig.canvas.draw()
        box = legend.get_window_extent()                     # px of the frame
        if box.width <= FRAME_SIZE[0] * 2 / 3 or ncol == 1:
            break
        ncol -= 1
    inches = box.transformed(fig.dpi_scale_trans.inverted()).padded(0.06)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, bbox_inches=inches, transparent=True)
    return buffer.getvalue(), (inches.width * frame_dpi, inches.height * frame_dpi)


def add_key(vis, labels, colors):
    """The key as a picture fixed to the camera, at the frame's top-left corner; it faces
    the camera whichever way the view is turned. Returns its height in camera units."""
    import meshcat.geometry as g
    png, (width, height) = key_image(labels, colors)
    unit = 2 * HALF_HEIGHT / FRAME_SIZE[1]                  # camera units per frame pixel
    w, h = width * unit, height * unit
    texture = g.ImageTexture(image=g.PngImage(png))
    material = g.MeshBasicMaterial(map=texture, transparent=True, side=0,   # front face only
                                   depthTest=False, depthWrite=False)
    key = vis["/Cameras/default/rotated/<object>/key"]       # a child of the camera
    key.set_object(g.Box([w, h, 1e-4]), material)
    key.set_transform(_translation([-HALF_WIDTH + EDGE / 2 + w / 2,
                                    HALF_HEIGHT - EDGE / 2 - h / 2, -CAMERA_DISTANCE / 5]))
    return max(h, TIME_LABEL_PX * unit) + EDGE / 2


def nice_below(value):
    """The largest of 1, 1.5, 2, 3, 5, 7.5 x 10^k at most ``value`` (> 0)."""
    k = math.floor(math.log10(value))
    return max(m * 10.0 ** k for m in (1, 1.5, 2, 3, 5, 7.5) if m * 10.0 ** k <= value * (1 + 1e-9))


def add_scale_bar(vis, length, scale, anim):
    """A black bar of ``length`` metres fixed to the camera at the frame's bottom-left,
    its drawn length animated with the framing's ``scale`` (n,): at every time it is as
    long as ``length`` metres of the picture plane (orthographic view: any length
    parallel to the screen)."""
    import meshcat.geometry as g
    unit = 2 * HALF_HEIGHT / FRAME_SIZE[1]                  # camera units per frame pixel
    bar = vis["/Cameras/default/rotated/<object>/scale_bar"]
    bar.set_object(g.Box([length, SCALE_BAR_PX * unit, 1e-4]),
                   g.MeshBasicMaterial(color=0x000000, depthTest=False, depthWrite=False))
    longest = length * float(np.max(scale))
    bar.set_transform(_translation([-HALF_WIDTH + EDGE + longest / 2,
                                    -HALF_HEIGHT + EDGE + SCALE_BAR_PX * unit,
                                    -CAMERA_DISTANCE / 5]))
    _track(anim, bar, "scale", "vector3",
           np.column_stack([scale, np.ones_like(scale), np.ones_like(scale)]))


def _translation(p):
    T = np.eye(4)
    T[:3, 3] = p
    return T


class _DiscreteTrack:
    """A keyframe track whose value holds from one key to the next (three.js
    InterpolateDiscrete); meshcat's own tracks interpolate linearly.

    Each key after the first comes ``LEAD`` frames early: three.js keeps key times in
    float32, which puts a key at frame k (k dt s) up to 5e-7 s after k dt; so early, the
    value of step k holds at the time of step k itself.
    """
    LEAD = 1e-3                           # frames (10 us at 100 fps)

    def __init__(self, name, jstype, frames, values):
        from meshcat.animation import AnimationTrack
        frames = [f - self.LEAD if f > 0 else f for f in frames]
        self.track = AnimationTrack(name, jstype, frames, list(values))

    def lower(self):
        return dict(self.track.lower(), interpolation=DISCRETE)


def _clip(anim, vis):
    from meshcat.animation import AnimationClip
    return anim.clips.setdefault(vis.path, AnimationClip(fps=anim.default_framerate))


def _track(anim, vis, name, jstype, values, discrete=False):
    """One keyframe per frame: ``values[f]`` at frame f."""
    from meshcat.animation import AnimationTrack
    frames = list(range(len(values)))
    values = [v.tolist() if isinstance(v, np.ndarray) else v for v in values]
    track = (_DiscreteTrack if discrete else AnimationTrack)(name, jstype, frames, values)
    _clip(anim, vis).tracks[name] = track


def build_scene(vis, results):
    """Draw every run and load one animation of all of them; return the duration (s).

    The animation has one keyframe per simulation step (``FRAME_STRIDE``): each vehicle's
    pose and size, each trail's length (a line of the whole flown path, of which the first
    k + 1 points are drawn from step k until step k + 1: the path flown up to that time)
    and the scene's framing (:func:`framing`).
    """
    import meshcat.transformations as tf
    import meshcat.geometry as g
    from meshcat.animation import Animation, js_quaternion
    planar = results[0].run.vehicle == "2d"
    vis.delete()
    vis["/Background"].set_property("top_color", BACKGROUND)
    vis["/Background"].set_property("bottom_color", BACKGROUND)
    vis["/Grid"].set_property("visible", False)        # meshcat's 20 m grid: see add_grid
    vis["/Axes"].set_property("visible", False)
    add_camera(vis, planar)
    colors = [COLORS[i % len(COLORS)] for i in range(len(results))]
    offsets = run_offsets(results, planar)
    labels = [run_label(r.run) + shift_words(o, planar) for r, o in zip(results, offsets)]
    dt = results[0].log.t[1] - results[0].log.t[0] if len(results[0].log.t) > 1 else 0.01
    n_frames = -(-max(len(r.log.t) for r in results) // FRAME_STRIDE)
    steps = np.arange(n_frames) * FRAME_STRIDE
    _, (_, key_px) = key_image(labels + KEY_NOTES("1", "1 m"), colors)   # its size only
    key_height = key_px * 2 * HALF_HEIGHT / FRAME_SIZE[1]
    key_height = max(key_height, TIME_LABEL_PX * 2 * HALF_HEIGHT / FRAME_SIZE[1]) + EDGE / 2
    scale, position = framing(results, planar, steps, key_height, offsets)
    magnify = nice_below(VEHICLE_ON_SCREEN / VEHICLE_RADIUS / scale.max())
    bar = nice_below(0.2 * 2 * HALF_WIDTH / scale[-1])       # a fifth of the frame, at most
    add_key(vis, labels + KEY_NOTES(f"{magnify:g}", f"{bar:g} m"), colors)
    pixel = 1.0 / (scale.min() * FRAME_SIZE[1] / (2 * HALF_HEIGHT))   # m per px, at most
    _, right, up = view_basis(planar)
    for result, color, shift in zip(results, colors, offsets):
        log, run_vis = result.log, vis["runs"][result.run.variant]
        if shift.any():                                      # the whole run drawn shifted
            run_vis.set_transform(tf.translation_matrix(shift))
        add_vehicle(run_vis["quad"], color)
        desired = world_points(log.ref.p, planar)
        add_line(run_vis["desired"], desired, 0x888888, 1)
        run_vis["goal"].set_object(g.Sphere(GOAL_RADIUS), g.MeshLambertMaterial(color=0x888888))
        run_vis["goal"].set_transform(tf.translation_matrix(desired[-1]))
        points = world_points(log.p, planar)
        add_line(run_vis["trail"], points, color, 2)
        for k, offset in enumerate(TRAIL_OFFSETS):          # widen the 1-px WebGL line
            add_line(run_vis["trail"][f"w{k}"], points + pixel * (offset[0] * right
                                                                  + offset[1] * up), color, 2)
    add_grid(vis["grid"], scene_points(results, planar, offsets), planar)

    anim = Animation(default_framerate=1.0 / (dt * FRAME_STRIDE))
    for result in results:
        run_vis = vis["runs"][result.run.variant]
        T = poses(result.log, planar)[np.minimum(steps, len(result.log.t) - 1)]
        _track(anim, run_vis["quad"], "position", "vector3", T[:, :3, 3])
        _track(anim, run_vis["quad"], "quaternion", "quaternion",
               [js_quaternion(m) for m in T])
        drawn = np.minimum(steps, len(result.log.t) - 1) + 1     # points 0..k at step k
        _track(anim, run_vis["trail"]["<object>"], "geometry[drawRange].count", "number",
               [int(n) for n in drawn], discrete=True)
        for k in range(len(TRAIL_OFFSETS)):
            _track(anim, run_vis["trail"][f"w{k}"]["<object>"], "geometry[drawRange].count",
                   "number", [int(n) for n in drawn], discrete=True)
    size = np.full((len(steps), 3), magnify)              # drawn at one stated scale
    goal = np.repeat((GOAL_ON_SCREEN / GOAL_RADIUS / scale)[:, None], 3, axis=1)
    for result in results:                        # vehicles and goals keep their size on screen
        _track(anim, vis["runs"][result.run.variant]["quad"], "scale", "vector3", size)
        _track(anim, vis["runs"][result.run.variant]["goal"], "scale", "vector3", goal)
    add_scale_bar(vis, bar, scale, anim)
    _track(anim, vis, "position", "vector3", position)
    _track(anim, vis, "scale", "vector3", np.repeat(scale[:, None], 3, axis=1))
    vis.set_animation(anim, play=True, repetitions=1)
    return (n_frames - 1) * dt * FRAME_STRIDE


TIME_LABEL = """
<div id="am-time" style="position: fixed; top: 6px; right: 10px; z-index: 10; padding: 2px 8px;
  font: 20px sans-serif; color: #222; background: rgba(255, 255, 255, 0.85);">t = 0.00 s</div>
<script>
  // aerial_mobility: the animation's time, shown at the top right
  (function () {
    var label = document.getElementById("am-time");
    function show() {
      var actions = viewer.animator.actions, t = 0;
      for (var i = 0; i < actions.length; i++) { t = Math.max(t, actions[i].time); }
      label.textContent = "t = " + t.toFixed(2) + " s";
      requestAnimationFrame(show);
    }
    requestAnimationFrame(show);
  })();
</script>
</body>"""


def offline_html(vis):
    """The scene and animation as one self-contained HTML file (three.js inlined), with
    the animation's time shown at the top right."""
    head, _, tail = vis.static_html().rpartition("</body>")
    return head + TIME_LABEL + tail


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
        viewer.animator.seek(0);
        viewer.animator.seek(%(time)r);
        viewer.set_dirty();
      }
    };
    document.querySelectorAll('.dg').forEach(function (e) { e.style.display = 'none'; });
  })();
</script>
</body>"""


def snapshot(html, time, path, chromium=None, size=FRAME_SIZE, timeout=90, scale=1.0):
    """Render ``html`` at simulated ``time`` (s) to the PNG ``path`` with headless Chromium,
    ``scale`` x ``size`` pixels (lines, text and the key scaled alike)."""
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
               f"--force-device-scale-factor={scale:g}",
               "--virtual-time-budget=3000", f"--screenshot={shot}", page_file.as_uri()]
        returncode, stderr = _run_chromium(cmd, timeout, tmp)
        if shot.stat().st_size == 0:          # atomic_path made it empty; Chromium wrote nothing
            last = stderr.decode(errors="replace").strip().splitlines()[-1:]
            raise RuntimeError(f"Chromium wrote no screenshot (exit {returncode})"
                               + (f": {last[0]}" if last else ""))
    return path


def _run_chromium(cmd, timeout, workdir):
    """Run Chromium in its own process group, killed as a group however it ends; raises
    ``subprocess.TimeoutExpired`` after ``timeout`` s.

    Its crash handler leaves the group (it forks twice, into a group of its own); with
    its configuration under ``workdir`` (XDG_CONFIG_HOME), it is found there and killed
    too. Nothing else names ``workdir``, a fresh temporary directory.
    """
    env = dict(os.environ, XDG_CONFIG_HOME=str(Path(workdir) / "config"))
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, env=env, start_new_session=True)
    try:
        _, stderr = proc.communicate(timeout=timeout)   # EOF once every helper has gone
        return proc.returncode, stderr
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        proc.wait()
        for pid in processes_naming(workdir):
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


def processes_naming(text):
    """PIDs of the running processes whose command line contains ``text`` (Linux /proc;
    elsewhere none are found)."""
    found, needle = [], str(text).encode()
    for entry in Path("/proc").glob("[0-9]*"):
        try:
            if needle in (entry / "cmdline").read_bytes():
                found.append(int(entry.name))
        except OSError:
            continue
    return found


def snapshot_paths(results, times, directory=FIGURE_DIR):
    run = results[0].run
    stem = f"{'2d' if run.vehicle == '2d' else '3d'}_q{run.question}"
    if len(results) == 1:
        stem += f"_{run.variant}"
    return [Path(directory) / f"{stem}_meshcat_t{t:.2f}.png" for t in times]


# ---------------------------------------------------------------- front end
def present(results, html=None, snapshots=(), wait=True, out=None, err=None, scale=1.0):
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
            return _present(vis, shown, html, tuple(snapshots), wait, out, err, scale)
    except VisualizerUnavailable as exc:
        print(wrap(f"meshcat {exc.what} ({exc}); continuing without animation"), file=err)
        return not (html or snapshots)


def _present(vis, results, html_path, snapshots, wait, out, err, scale=1.0):
    duration = build_scene(vis, results)
    print("\n" + wrap(f"meshcat: open {vis.url()} to watch the animation ({duration:.1f} s "
                      "at real time; replay with 'reset' and 'play' under Animations; each "
                      "run can be hidden under Scene > runs)"), file=out)
    ok = True
    html = offline_html(vis) if (html_path or snapshots) else None
    if html_path:
        atomic_write(html_path, html)
        print(wrap(f"meshcat: standalone HTML written to {html_path}"), file=out)
    if snapshots:
        try:
            paths = snapshot_paths(results, snapshots)
            paths[0].parent.mkdir(parents=True, exist_ok=True)
            for t, path in zip(snapshots, paths):
                snapshot(html, t, path, scale=scale)
            print(file_list("meshcat: snapshots", paths), file=out)
        except (FileNotFoundError, RuntimeError, subprocess.TimeoutExpired) as exc:
            print(wrap(f"--snapshots failed: {exc}"), file=err)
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
