"""meshcat: what the animation shows (trail, framing, key, scale), offline HTML and snapshots.

The scene is read back from the commands meshcat receives: those sent to the live viewer
(a recording window, no server) and those replayed in the ``--html`` export (the real
server); the snapshots are that HTML rendered by headless Chromium. The animation is
evaluated as three.js does (key times in float32, scaled by 1/fps; a discrete track holds
its last key at or before t; the others interpolate linearly). The server's lifecycle is
tested in test_viewer_lifecycle.py.
"""
import base64
import io
import math
import re
import sys

import numpy as np
import pytest
import umsgpack

from aerial_mobility.course import cli
from aerial_mobility.course import experiments as ex
from aerial_mobility.course import visualize as vz

XML_NAMESPACE = "http://www.w3.org/1999/xhtml"
W, H = vz.FRAME_SIZE
needs_chromium = pytest.mark.skipif(
    vz.find_chromium() is None, reason="Chromium is not installed (apt-get install -y chromium)")


# ------------------------------------------------------------ reading the scene back
class Recorder:
    """A meshcat window that keeps every command as the server receives it."""

    def __init__(self):
        self.commands = []

    def send(self, command):
        self.commands.append(umsgpack.unpackb(umsgpack.packb(command.lower())))


def sent(results):
    """The commands the live viewer gets for ``results``."""
    from meshcat import Visualizer
    window = Recorder()
    vz.build_scene(Visualizer(window=window), results)
    return window.commands


def html_commands(html):
    return [umsgpack.unpackb(base64.b64decode(b64)) for b64 in
            re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)', html)]


def floats(attribute):
    """A packed float32 attribute as an (n, itemSize) array."""
    return np.frombuffer(attribute["array"].data, np.float32).reshape(-1, attribute["itemSize"])


def drawn_object(commands, path):
    [c] = [c for c in commands if c["type"] == "set_object" and c["path"] == path]
    return c["object"]


def line_points(commands, path):
    obj = drawn_object(commands, path)
    return floats(obj["geometries"][0]["data"]["attributes"]["position"]).astype(float)


def tracks(commands):
    """{clip path: {track name: (times in s, values, discrete)}} of the animation."""
    [animation] = [c for c in commands if c["type"] == "set_animation"]
    clips = {}
    for a in animation["animations"]:
        clip = a["clip"]
        scale = 1.0 / clip["fps"]
        clips[a["path"]] = {
            t["name"]: ((np.float32([k["time"] for k in t["keys"]]).astype(float) * scale)
                        .astype(np.float32).astype(float),
                        np.array([k["value"] for k in t["keys"]], dtype=float),
                        t.get("interpolation") == vz.DISCRETE or t["type"] == "boolean")
            for t in clip["tracks"]}
    return clips


def value_at(track, t):
    times, values, discrete = track
    i = int(np.searchsorted(times, t, side="right")) - 1     # last key at or before t
    if i < 0:
        return values[0]
    if discrete or i == len(times) - 1:
        return values[i]
    f = (t - times[i]) / (times[i + 1] - times[i])
    return values[i] * (1 - f) + values[i + 1] * f


class View:
    """The orthographic camera the commands set up, and the scene's framing at time t."""

    def __init__(self, commands):
        camera = drawn_object(commands, "/Cameras/default/rotated")["object"]
        assert camera["type"] == "OrthographicCamera"
        [position] = [c["value"] for c in commands if c["type"] == "set_property"
                      and c["path"] == "/Cameras/default/rotated/<object>"
                      and c["property"] == "position"]
        eye = np.array([position[0], -position[2], position[1]])   # meshcat's y-up frame
        forward = -eye / np.linalg.norm(eye)                         # it looks at the origin
        self.right = np.cross(forward, [0.0, 0.0, 1.0])
        self.right /= np.linalg.norm(self.right)
        self.up = np.cross(self.right, forward)
        self.left, self.top = camera["left"], camera["top"]
        self.height = camera["top"] - camera["bottom"]
        self.width = W * self.height / H             # meshcat fits the frustum to the window
        self.framing = tracks(commands)["/meshcat"]
        key = [c for c in commands if c["type"] == "set_object"
               and c["path"] == "/Cameras/default/rotated/<object>/key"]
        self.key = None
        if key:
            box = key[0]["object"]["geometries"][0]
            [move] = [c["matrix"] for c in commands if c["type"] == "set_transform"
                      and c["path"] == "/Cameras/default/rotated/<object>/key"]
            x, y = move[12], move[13]                                # column-major 4x4
            half = np.array([box["width"], box["height"]]) / 2
            # [[left, top], [right, bottom]] in px
            self.key = self.camera_to_pixels(np.array([[x - half[0], y + half[1]],
                                                       [x + half[0], y - half[1]]]))

    def camera_to_pixels(self, uv):
        return np.column_stack([(uv[:, 0] - self.left) / self.width * W,
                                (self.top - uv[:, 1]) / self.height * H])

    def scale(self, t):
        return value_at(self.framing[".scale"], t)[0]

    def pixels(self, points, t):
        """Pixel (column, row) of world points at time t."""
        q = self.scale(t) * np.reshape(points, (-1, 3)) + value_at(self.framing[".position"], t)
        return self.camera_to_pixels(np.column_stack([q @ self.right, q @ self.up]))


def run_offset(commands, variant):
    """The shift (world frame, m) a run's whole scene is drawn with (none if not sent)."""
    moves = [c["matrix"] for c in commands if c["type"] == "set_transform"
             and c["path"] == f"/meshcat/runs/{variant}"]
    assert len(moves) <= 1
    return np.array(moves[0][12:15], dtype=float) if moves else np.zeros(3)   # column-major


def trail_at(commands, clips, variant, t):
    """The trail's drawn points at time t (world frame)."""
    base = f"/meshcat/runs/{variant}"
    n = value_at(clips[base + "/trail/<object>"][".geometry[drawRange].count"], t)
    return line_points(commands, base + "/trail")[:int(n)]


# ------------------------------------------------------------------- the trail
@pytest.fixture(scope="module")
def html():
    """The offline HTML of a short 3D setpoint run."""
    result = ex.execute(ex.q2_3d("setpoint", total_time=3.0), noise=False)
    with vz.session() as vis:
        vz.build_scene(vis, [result])
        return result, vz.offline_html(vis)


def test_html_is_offline_and_holds_the_animation(html):
    result, page = html
    urls = set(re.findall(r"https?://[^\s\"'<>()]+", page))
    assert urls <= {XML_NAMESPACE}, urls - {XML_NAMESPACE}
    assert "new MeshCat.Viewer" in page
    commands = html_commands(page)
    assert commands[-1]["type"] == "set_animation"          # bound once everything is drawn
    base = "/meshcat/runs/setpoint_yaw_zero_T3"   # 3 s: not the default horizon
    clips = tracks(commands)
    times = clips[base + "/quad"][".position"][0]
    assert len(times) == 301 and times[-1] == pytest.approx(3.0)   # 3 s at real time, 100 fps
    drawn = {c["path"] for c in commands if c["type"] == "set_object"}
    assert {base + "/quad/body", base + "/quad/front", base + "/trail", base + "/desired"} <= drawn
    assert sum(p.startswith(base + "/quad/rotor") for p in drawn) == 4
    assert sum(p.startswith(base + "/quad/arm") for p in drawn) == 4


@pytest.fixture(scope="module")
def planar_sent():
    result = ex.execute(ex.q2_2d((1.0, 1.0), total_time=3.0))
    return result, sent([result])


TRAIL_TIMES = (0.0, 0.005, 0.37, 1.0, 1.234, 2.0, 2.999, 3.0)


@pytest.mark.uses("A1", "A2", "B1", "B2")
@pytest.mark.parametrize("source", ["html", "sent"])
def test_the_trail_at_t_is_the_path_flown_up_to_t(source, html, planar_sent):
    """In the --html export (3D) and in the commands the live viewer gets (2D): at each time
    the trail's drawn points are the logged positions of every sample at or before t, and
    the vehicle is between the trail's end and the next sample (on the end at whole steps)."""
    if source == "html":
        result, page = html
        commands = html_commands(page)
        world = result.log.p
    else:
        result, commands = planar_sent
        world = np.column_stack([result.log.p[:, 0], np.zeros(len(result.log.p)),
                                 result.log.p[:, 1]])        # planar (x, y) drawn as (x, 0, y)
    clips = tracks(commands)
    variant = result.run.variant
    quad = clips[f"/meshcat/runs/{variant}/quad"][".position"]
    for t in TRAIL_TIMES:
        flown = int(np.sum(result.log.t <= t + 1e-9))        # samples 0 .. k with t_k <= t
        trail = trail_at(commands, clips, variant, t)
        assert len(trail) == flown, (t, len(trail), flown)
        np.testing.assert_allclose(trail, world[:flown], atol=1e-6)
        vehicle = value_at(quad, t)
        end = world[flown - 1]
        step = world[min(flown, len(world) - 1)] - end
        assert np.linalg.norm(vehicle - end) <= np.linalg.norm(step) + 1e-6, t
        if abs(t - round(t / 0.01) * 0.01) < 1e-9:          # on a step: exactly on the trail's end
            np.testing.assert_allclose(vehicle, end, atol=1e-6)


def test_poses_put_the_planar_vehicle_in_the_xz_plane():
    result = ex.execute(ex.q2_2d((1.0, 1.0), total_time=1.0), noise=False)
    T = vz.poses(result.log, planar=True)
    k = 40
    np.testing.assert_allclose(T[k, :3, 3], [result.log.p[k, 0], 0.0, result.log.p[k, 1]])
    body_x = T[k, :3, 0]          # ccw theta in (x, y) = tilt in world (x, z)
    theta = result.log.attitude[k]
    np.testing.assert_allclose(body_x, [np.cos(theta), 0.0, np.sin(theta)], atol=1e-12)
    assert T.dtype == np.float64


# ----------------------------------------------------------------- the framing
QUESTIONS = [pytest.param("2d", q, marks=pytest.mark.uses("A1", "A2", "A3", "A4", "A5"),
                          id=f"A-{q}") for q in (2, 3, 4, 5)]
QUESTIONS += [pytest.param("3d", q, marks=pytest.mark.uses("B1", "B2", "B3"), id=f"B-{q}")
              for q in (2, 3)]


@pytest.mark.parametrize("vehicle, question", QUESTIONS)
def test_every_question_keeps_the_flown_path_in_view_and_fills_the_frame(vehicle, question):
    """All runs of a question, as `python 2d.py N` / `python quadrotor.py N` animate them: at
    every whole second and at the end, every run's trail (the path flown so far), its whole
    desired path and its vehicle are inside the 960 x 720 frame and clear of the key, and
    the bounding box of the flown and desired paths spans at least half of the shorter side
    of the frame below the key."""
    results = [ex.execute(run) for run in ex.question_runs(vehicle, question)]
    commands = sent(results)
    view, clips = View(commands), tracks(commands)
    horizon = max(r.log.t[-1] for r in results)
    fills = []
    for t in [*range(1, math.floor(horizon) + 1), horizon]:
        shift = {r.run.variant: run_offset(commands, r.run.variant) for r in results}
        flown = np.concatenate([view.pixels(trail_at(commands, clips, r.run.variant, t)
                                            + shift[r.run.variant], t) for r in results])
        desired = np.concatenate([view.pixels(line_points(
            commands, f"/meshcat/runs/{r.run.variant}/desired") + shift[r.run.variant], t)
            for r in results])
        vehicles = np.concatenate([view.pixels(value_at(
            clips[f"/meshcat/runs/{r.run.variant}/quad"][".position"], t)
            + shift[r.run.variant], t) for r in results])
        size = value_at(clips[f"/meshcat/runs/{results[0].run.variant}/quad"][".scale"], t)[0]
        pad = vz.VEHICLE_RADIUS * size * view.scale(t) / view.height * H   # drawn radius (px)
        assert pad > 20                                          # a vehicle one can see
        inside = np.concatenate([flown, desired, vehicles - pad, vehicles + pad])
        assert inside.min() >= 0 and (inside <= [W, H]).all(), (t, inside.min(0), inside.max(0))
        (key_left, key_top), (key_right, key_bottom) = view.key
        paths = np.concatenate([flown, desired])
        under_key = (paths[:, 0] < key_right) & (paths[:, 1] < key_bottom)
        assert not under_key.any(), f"t = {t}: a path runs under the key"
        box = paths.max(axis=0) - paths.min(axis=0)
        fills.append(box.max() / min(W, H - key_bottom))        # the frame below the key
        assert fills[-1] >= 0.5, f"t = {t:g} s: the paths span {box} px"
    print(f"{vehicle} {question}: the paths span {min(fills):.2f} to {max(fills):.2f} "
          "of the shorter side")


# ------------------------------------------------------------- coinciding runs
@pytest.mark.uses("B1", "B2")
def test_runs_flying_the_same_path_are_drawn_apart_and_the_key_says_so(monkeypatch):
    """B-2's six runs: with and without the yaw ramp, the setpoint and the tuned spiral fly
    the same path (within vz.COINCIDE at every time); in the commands the live viewer gets,
    the second of each pair is drawn vz.RUN_OFFSET to the picture's right of the first, its
    key entry says "drawn 0.3 m right", the others are not shifted, and the positions sent
    (trail, vehicle) stay the logged ones. A-5's level paths are parted upwards instead. A
    single run is never shifted."""
    keys, key_image = [], vz.key_image
    monkeypatch.setattr(vz, "key_image", lambda labels, *a, **k: (keys.append(labels),
                                                                    key_image(labels, *a, **k))[1])
    results = [ex.execute(run) for run in ex.question_runs("3d", 2)]
    commands = sent(results)
    view = View(commands)
    shift = {r.run.variant: run_offset(commands, r.run.variant) for r in results}
    pairs = [("setpoint_yaw_zero", "setpoint_yaw_ramp"), ("spiral_tuned", "spiral_yaw_ramp")]
    by_variant = {r.run.variant: r for r in results}
    for first, second in pairs:
        a, b = by_variant[first].log.p, by_variant[second].log.p
        n = min(len(a), len(b))
        assert np.linalg.norm(a[:n] - b[:n], axis=1).max() < vz.COINCIDE   # they coincide
        np.testing.assert_allclose(shift[second] - shift[first], vz.RUN_OFFSET * view.right,
                                   atol=1e-12)
        np.testing.assert_allclose(shift[first], 0.0)
    assert vz.RUN_OFFSET == 0.3
    shifted = {v for v, o in shift.items() if np.linalg.norm(o) > 0}
    assert shifted == {"setpoint_yaw_ramp", "spiral_yaw_ramp"}
    clips = tracks(commands)
    for r in results:                        # the numbers sent are the logged positions
        base = f"/meshcat/runs/{r.run.variant}"
        np.testing.assert_allclose(line_points(commands, base + "/trail"), r.log.p, atol=1e-6)
        flown = clips[base + "/quad"][".position"][1][:len(r.log.p)]
        np.testing.assert_allclose(flown, r.log.p[:len(flown)], atol=1e-6)
    keyed = dict(zip((r.run.variant for r in results), keys[0][:len(results)]))
    for variant, label in keyed.items():
        assert label.endswith(", drawn 0.3 m right") == (variant in shifted), label
    flat = [ex.execute(run) for run in ex.question_runs("2d", 5)]   # along x
    flat_commands = sent(flat)
    flat_shift = {r.run.variant: run_offset(flat_commands, r.run.variant) for r in flat}
    moved = {v: o for v, o in flat_shift.items() if np.linalg.norm(o) > 0}
    assert set(moved) == {"poly_zero_T6.28"}           # coincides with poly_flat_T6.28
    np.testing.assert_allclose(moved["poly_zero_T6.28"], vz.RUN_OFFSET * View(flat_commands).up,
                               atol=1e-12)                   # up: across the level path
    single = ex.execute(ex.q2_3d("setpoint", total_time=1.0), noise=False)
    single_commands = sent([single])
    np.testing.assert_allclose(run_offset(single_commands, single.run.variant), 0.0)
    assert not [c for c in single_commands if c["type"] == "set_transform"
                and c["path"].startswith("/meshcat/runs/") and c["path"].count("/") == 3]


# --------------------------------------------------------------------- the key
def colour_pixels(img, color, tol=0.08):
    """Mask of the opaque pixels of an RGBA image within ``tol`` of ``color``."""
    rgb = np.array([(color >> 16) & 255, (color >> 8) & 255, color & 255]) / 255
    return (np.abs(img[..., :3] - rgb) < tol).all(axis=-1) & (img[..., 3] > 0.9)


@pytest.mark.uses("A1", "A2", "A3")
def test_the_live_viewer_gets_a_key_naming_each_runs_colour():
    """The key is fixed to the camera (it faces it, however the view is turned) and shows a
    swatch of every run's colour, as many as there are runs."""
    import matplotlib.image
    results = [ex.execute(run) for run in ex.question_runs("2d", 3)]
    commands = sent(results)
    key = drawn_object(commands, "/Cameras/default/rotated/<object>/key")
    [image] = key["images"]
    png = base64.b64decode(image["url"].split(",", 1)[1])
    img = matplotlib.image.imread(io.BytesIO(png), format="png")
    colours = [vz.COLORS[i % len(vz.COLORS)] for i in range(len(results))]
    assert len(set(colours)) == len(results) == 8
    counts = [int(colour_pixels(img, c).sum()) for c in colours]
    assert min(counts) > 100, counts
    assert key["materials"][0]["depthTest"] is False           # drawn over the scene
    # the run names are the scene paths a viewer ticks on and off
    assert {f"/meshcat/runs/{r.run.variant}/trail" for r in results} <= {
        c["path"] for c in commands if c["type"] == "set_object"}


# ------------------------------------------------------------------- snapshots
def orange_pixels(img):
    """Mask of the first run's colour (blue 0x0072b2, shaded by the lights) in an RGB
    image: neither the grey grid and desired path nor the black scale bar."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r < 0.3) & (b > 0.4) & (b - r > 0.3) & (g > 0.15) & (g < b)


def below_key(mask, view):
    mask = mask.copy()
    mask[:int(math.ceil(view.key[1][1])) + 1] = False
    return mask


def vehicle_only_html(results):
    """The offline HTML of ``results`` with every trail hidden: the only pixels in the
    first run's colour below the key are then its vehicle's body."""
    with vz.session() as vis:
        vz.build_scene(vis, results)
        for r in results:
            vis["runs"][r.run.variant]["trail"].set_property("visible", False)
        return vz.offline_html(vis)


def running_with(text):
    """PIDs of the processes whose command line names ``text`` (a unique temporary dir)."""
    from pathlib import Path
    found = []
    for entry in Path("/proc").glob("[0-9]*"):
        try:
            if text.encode() in (entry / "cmdline").read_bytes():
                found.append(int(entry.name))
        except OSError:
            pass
    return found


@needs_chromium
def test_three_snapshots_differ_and_show_the_vehicle(html, tmp_path, monkeypatch):
    """... and no Chromium process (its crash handler, which leaves the process group,
    included) outlives a snapshot."""
    import matplotlib.image
    import tempfile
    workdirs = []

    class Recorded(tempfile.TemporaryDirectory):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            workdirs.append(self.name)

    monkeypatch.setattr(vz.tempfile, "TemporaryDirectory", Recorded)
    _, page = html
    view = View(html_commands(page))
    images, orange_counts = [], []
    for t in (0.2, 1.0, 2.5):
        path = vz.snapshot(page, t, tmp_path / f"snap_{t}.png")
        if sys.platform.startswith("linux"):
            assert running_with(workdirs[-1]) == [], "a Chromium process outlived the snapshot"
        img = matplotlib.image.imread(path)[..., :3]
        images.append(img)
        orange = below_key(orange_pixels(img), view)      # the body and the trail
        assert orange.sum() > 30, f"vehicle not visible at t = {t}"
        orange_counts.append(int(orange.sum()))
        # not a blank canvas: grid, trail, vehicle, key and time label (about 0.9 % of a
        # white 960 x 720 frame at t = 0.2 s with this run's short key)
        assert (np.abs(img - 1.0).max(axis=-1) > 0.2).mean() > 0.004
    for i in range(3):
        for j in range(i + 1, 3):
            assert np.abs(images[i] - images[j]).mean() > 1e-4, (i, j)
    # the trail (the run's colour too) grows behind the vehicle
    assert orange_counts[0] < orange_counts[2]


def grid_lines(img, axis):
    """Pixel positions of the grid's lines (light neutral grey) across ``axis`` (0: the
    columns of vertical lines, 1: the rows of horizontal lines)."""
    rgb = img[..., :3]
    grey = ((np.ptp(rgb, axis=-1) < 0.04) & (rgb.mean(axis=-1) > 0.5)
            & (rgb.mean(axis=-1) < 0.9))
    share = grey.mean(axis=axis)                 # per column (axis 0) or per row (axis 1)
    on = np.flatnonzero(share > 0.3)
    lines, start = [], 0
    for i in range(1, len(on) + 1):
        if i == len(on) or on[i] != on[i - 1] + 1:
            run = on[start:i]
            lines.append(float(np.average(run, weights=share[run])))
            start = i
    return np.array(lines)


@needs_chromium
@pytest.mark.uses("A1", "A2")
def test_2d_snapshot_reads_the_settled_setpoint_against_the_grid(tmp_path):
    """`python 2d.py 2 --setpoint 1 1 --snapshots 5`: the view is orthographic and the grid
    lies in the vehicle's plane, so the grid's squares measure metres where the vehicle
    flies: read against the grid lines found in the picture, the settled vehicle is at
    [1, 1] within 2 % of the frame. The snapshot shows its time and the key."""
    import matplotlib.image
    result = ex.execute(ex.q2_2d((1.0, 1.0)))               # noise on, the default seed
    t = 5.0
    k = int(np.sum(result.log.t <= t + 1e-9)) - 1
    assert np.abs(result.log.p[k] - 1.0).max() < 0.02      # it has settled
    page = vehicle_only_html([result])
    view = View(html_commands(page))
    img = matplotlib.image.imread(vz.snapshot(page, t, tmp_path / "settled.png"))[..., :3]

    (left, top), (right, bottom) = view.key
    clear = img.copy()
    clear[:int(bottom) + 3, :int(right) + 3] = 1.0          # the key's frame is grey too
    columns, rows = grid_lines(clear, 0), grid_lines(clear, 1)
    assert len(columns) >= 3 and len(rows) >= 3, (columns, rows)
    # every line found is where a grid line k * 0.5 m projects, in x and in y alike
    values = np.arange(-4, 8) * vz.GRID_CELL
    predicted_x = view.pixels(np.column_stack([values, np.zeros_like(values),
                                               np.ones_like(values)]), t)[:, 0]
    predicted_y = view.pixels(np.column_stack([np.ones_like(values), np.zeros_like(values),
                                               values]), t)[:, 1]
    for found, predicted in ((columns, predicted_x), (rows, predicted_y)):
        assert np.abs(found[:, None] - predicted[None, :]).min(axis=1).max() < 2.0, found
    cell_px = np.diff(columns).mean()
    assert np.diff(rows).mean() == pytest.approx(cell_px, rel=0.01)   # squares are square
    x1 = columns[np.argmin(np.abs(columns - predicted_x[values == 1.0]))]
    y1 = rows[np.argmin(np.abs(rows - predicted_y[values == 1.0]))]

    body = below_key(orange_pixels(img), view)
    r, c = np.nonzero(body)
    assert len(r) > 20, len(r)
    assert abs(c.mean() - x1) <= 0.02 * W and abs(r.mean() - y1) <= 0.02 * H, (
        c.mean(), r.mean(), x1, y1)
    print(f"vehicle at ({c.mean():.1f}, {r.mean():.1f}) px, grid line x = 1 at {x1:.1f}, "
          f"y = 1 at {y1:.1f}; a 0.5 m square is {cell_px:.1f} px")

    # the key (the run's colour swatch) at the top left, the time at the top right
    (left, top), (right, bottom) = view.key
    key = img[int(top):int(bottom), int(left):int(right)]
    assert orange_pixels(key).sum() > 20
    label = img[:40, W - 200:]
    assert (label.mean(axis=-1) < 0.3).sum() > 50           # the text "t = 5.00 s"


@needs_chromium
@pytest.mark.uses("B1", "B2")
def test_camera_keeps_the_vehicle_in_the_picture(tmp_path):
    """`quadrotor.py 2 --task spiral --snapshots 1 4 8`: the vehicle is in every snapshot,
    away from the border, at a size one can see."""
    import matplotlib.image
    html = vehicle_only_html([ex.execute(ex.q2_3d("spiral"))])
    view = View(html_commands(html))
    counts = {}
    for t in (1.0, 4.0, 8.0):
        img = matplotlib.image.imread(vz.snapshot(html, t, tmp_path / f"spiral_{t}.png"))[..., :3]
        rows, cols = np.nonzero(below_key(orange_pixels(img), view))
        counts[t] = len(rows)
        assert len(rows) > 20, f"vehicle not visible at t = {t} s ({len(rows)} pixels)"
        assert 0.02 * H < rows.mean() < 0.98 * H, (t, rows.mean())
        assert 0.02 * W < cols.mean() < 0.98 * W, (t, cols.mean())
    print("spiral: vehicle pixels at t = " + ", ".join(f"{t:g} s: {n}" for t, n in counts.items()))


# ------------------------------------------------------------------ the front end
@pytest.mark.uses("A1", "A2")
def test_meshcat_failing_to_start_is_reported_once_and_the_run_completes(monkeypatch, capsys,
                                                                         tmp_path):
    import meshcat
    monkeypatch.chdir(tmp_path)

    def broken(*args, **kwargs):
        raise RuntimeError("Could not find an available port in the range: [7000, 8000)")

    monkeypatch.setattr(meshcat, "Visualizer", broken)
    status = cli.main("2d", ["2", "--no-plot", "--no-wait", "--setpoint", "1", "1",
                             "--total-time", "1"])
    captured = capsys.readouterr()
    sys.stderr.write(captured.err)   # in the release, a stub's one line names the problem
    assert status == 0
    assert captured.err.count("meshcat could not start") == 1
    assert "available port" in captured.err
    assert "setpoint_1_1" in captured.out                    # the table was printed


def test_snapshots_without_chromium_fail_in_one_line(monkeypatch, capsys, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(vz, "find_chromium", lambda: None)
    status = cli.main("2d", ["2", "--no-plot", "--no-wait", "--setpoint", "1", "1",
                             "--total-time", "1", "--snapshots", "0.5"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == cli.EXIT_FAILED
    assert len(err) == 1 and "apt-get install -y chromium" in err[0]


def test_the_server_replays_animations_after_the_objects_they_animate():
    """A browser connecting to the live viewer, and the --html export, get the scene in the
    order of meshcat's tree walk (root first, and the animation is stored at the root);
    our server moves every animation after all objects, properties and transforms."""
    from meshcat.servers.tree import SceneTree, find_node
    from aerial_mobility.course import meshcat_server
    tree = SceneTree()
    tree.animation = b"animation"
    find_node(tree, ["meshcat", "runs", "a", "trail"]).object = b"trail"
    find_node(tree, ["meshcat", "runs", "a", "trail"]).properties = [b"visible"]
    find_node(tree, ["Cameras", "default"]).transform = b"camera"
    replay = []
    for node in meshcat_server.animations_last(tree):
        replay += [x for x in (node.object, *node.properties, node.transform, node.animation)
                   if x is not None]
    assert replay == [b"trail", b"visible", b"camera", b"animation"]
