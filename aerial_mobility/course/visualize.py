"""meshcat animation of a question's runs: watch, export to HTML, take snapshots.

One scene for both vehicles. The quadrotor is drawn from meshcat primitives
(a body, four arms, four rotor discs and a red front marker), enlarged
``VEHICLE_SCALE`` times so that it is visible on metre-sized trajectories.
The planar vehicle is the same model seen from the side: its (x, y) plane is
drawn as the world x-z plane with the camera looking along +y.

Each run of a question gets its own scene path ``/runs/<variant>`` (vehicle,
desired trajectory as a grey line, actual path as a coloured trail); all runs
play together in one animation at real time, and each can be shown or hidden
with its checkbox in the viewer's "Scene" menu.

The meshcat server is a subprocess; :func:`session` guarantees it is stopped
on normal exit, Ctrl-C and exceptions.
"""
import contextlib
import io
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from ..math_utils import quat_to_R
from .files import atomic_write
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


# ------------------------------------------------------------------ server
def start_visualizer():
    """Start a meshcat server subprocess; raise :class:`VisualizerUnavailable`."""
    import meshcat
    noise = io.StringIO()
    try:
        with contextlib.redirect_stdout(noise):     # meshcat prints its URL itself
            return meshcat.Visualizer()
    except Exception as exc:                        # noqa: BLE001 -- any failure: no animation
        reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise VisualizerUnavailable(reason) from None


def stop_visualizer(vis):
    """Terminate the server subprocess (there is no ``vis.close()`` in meshcat 0.3.2)."""
    proc = getattr(vis.window, "server_proc", None)
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@contextlib.contextmanager
def session():
    """A meshcat visualizer whose server never outlives the block (SIGTERM included)."""
    vis = start_visualizer()
    previous = signal.getsignal(signal.SIGTERM)

    def on_term(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, on_term)
    try:
        yield vis
    finally:
        signal.signal(signal.SIGTERM, previous)
        stop_visualizer(vis)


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


def set_camera(vis, planar):
    """Place the camera; it looks at the world origin, where every run starts.

    The position is given in meshcat's y-up frame ``/Cameras/default/rotated``:
    world (x, y, z) = (x, -z, y) there. The planar scene is seen face-on from -y.
    """
    position = [0.0, 0.0, 3.0] if planar else [-2.6, 2.4, 3.4]
    vis["/Cameras/default/rotated/<object>"].set_property("position", position)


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
    set_camera(vis, planar)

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
    with tempfile.TemporaryDirectory(prefix="am_snapshot_") as tmp:
        page_file = Path(tmp) / "scene.html"
        page_file.write_text(page, encoding="utf-8")
        cmd = [chromium, "--headless", "--no-sandbox", "--enable-unsafe-swiftshader",
               "--disable-gpu", "--disable-background-networking", "--no-first-run",
               "--disable-component-update", "--disable-sync", "--hide-scrollbars",
               f"--user-data-dir={tmp}/profile", f"--window-size={size[0]},{size[1]}",
               "--virtual-time-budget=3000", f"--screenshot={path}", page_file.as_uri()]
        proc = subprocess.run(cmd, capture_output=True, timeout=timeout)
    if not path.exists():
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
        print(f"meshcat could not start ({exc}); continuing without animation", file=err)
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


def wait_for_enter(out):
    """Keep the server up until Enter or Ctrl-C; never waits without a terminal."""
    import sys
    if not sys.stdin or not sys.stdin.isatty():
        print("meshcat: stdin is not a terminal, not waiting (the server stops now)", file=out)
        return
    try:
        input("Press Enter (or Ctrl-C) to stop the meshcat server... ")
    except (EOFError, KeyboardInterrupt):
        print(file=out)
