"""meshcat: offline HTML and snapshots (the server's lifecycle: test_viewer_lifecycle.py)."""
import re
import base64
import sys

import umsgpack

import numpy as np
import pytest

from aerial_mobility.course import cli
from aerial_mobility.course import experiments as ex
from aerial_mobility.course import visualize as vz


XML_NAMESPACE = "http://www.w3.org/1999/xhtml"


@pytest.fixture(scope="module")
def html():
    """The offline HTML of a short 3D setpoint run."""
    result = ex.execute(ex.q2_3d("setpoint", total_time=3.0), noise=False)
    with vz.session() as vis:
        vz.build_scene(vis, [result])
        return vz.offline_html(vis)


def test_html_is_offline_and_holds_the_animation(html):
    urls = set(re.findall(r"https?://[^\s\"'<>()]+", html))
    assert urls <= {XML_NAMESPACE}, urls - {XML_NAMESPACE}
    assert "new MeshCat.Viewer" in html
    commands = [umsgpack.unpackb(base64.b64decode(b64))
                for b64 in re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)', html)]
    [animation] = [c for c in commands if c["type"] == "set_animation"]
    base = "/meshcat/runs/setpoint_yaw_zero_T3"   # 3 s: not the default horizon
    clips = {a["path"]: a["clip"] for a in animation["animations"]}
    keys = clips[base + "/quad"]["tracks"][0]["keys"]
    trail = sorted(p for p in clips if p.startswith(base + "/trail/"))
    assert len(trail) == 15                                   # 300 steps in pieces of 20
    last = clips[trail[-1]]["tracks"][0]
    assert last["type"] == "boolean" and [k["value"] for k in last["keys"]] == [False, True]
    assert len(keys) == 301 and clips[base + "/quad"]["fps"] == pytest.approx(100.0)   # 3 s, real time
    drawn = {c["path"] for c in commands if c["type"] == "set_object"}
    assert {base + "/quad/body", base + "/quad/front", base + "/trail/000000", base + "/desired"} <= drawn
    assert sum(p.startswith(base + "/quad/rotor") for p in drawn) == 4
    assert sum(p.startswith(base + "/quad/arm") for p in drawn) == 4


def test_poses_put_the_planar_vehicle_in_the_xz_plane():
    result = ex.execute(ex.q2_2d((1.0, 1.0), total_time=1.0), noise=False)
    T = vz.poses(result.log, planar=True)
    k = 40
    np.testing.assert_allclose(T[k, :3, 3], [result.log.p[k, 0], 0.0, result.log.p[k, 1]])
    body_x = T[k, :3, 0]          # ccw theta in (x, y) = tilt in world (x, z)
    theta = result.log.attitude[k]
    np.testing.assert_allclose(body_x, [np.cos(theta), 0.0, np.sin(theta)], atol=1e-12)
    assert T.dtype == np.float64


@pytest.mark.skipif(vz.find_chromium() is None,
                    reason="Chromium is not installed (apt-get install -y chromium)")
def test_three_snapshots_differ_and_show_the_vehicle(html, tmp_path):
    import matplotlib.image
    images, orange_counts = [], []
    for t in (0.2, 1.0, 2.5):
        path = vz.snapshot(html, t, tmp_path / f"snap_{t}.png")
        img = matplotlib.image.imread(path)[..., :3]
        images.append(img)
        # the first run's body is orange (0xff6a00): it must be on screen
        r, g, b = img[..., 0], img[..., 1], img[..., 2]
        orange = (r > 0.6) & (g > 0.2) & (g < 0.55) & (b < 0.25)
        assert orange.sum() > 30, f"vehicle not visible at t = {t}"
        orange_counts.append(int(orange.sum()))
        assert img.std() > 0.05                               # not a blank canvas
    for i in range(3):
        for j in range(i + 1, 3):
            assert np.abs(images[i] - images[j]).mean() > 1e-4, (i, j)
    # the trail (the run's colour too) grows behind the vehicle
    assert orange_counts[0] < orange_counts[2]


def test_camera_fit_keeps_every_path_point_in_the_frame_and_fills_it():
    """Without Chromium too: seen through the fitted camera (a pinhole with meshcat's 75 deg
    vertical field of view, 4:3), every flown and desired point of question 2 lies inside the
    frame, and the paths fill it (the frame is not much larger than needed)."""
    results = [ex.execute(run, noise=False) for run in (ex.q2_3d("setpoint", total_time=4.0),
                                                         ex.q2_3d("spiral"))]
    points = vz.scene_points(results, planar=False)
    assert points[:, 2].max() > 4.5                      # the spiral's top is in the set
    direction = np.array(vz.VIEW_3D) / np.linalg.norm(vz.VIEW_3D)
    target, d = vz.fit_view(points, direction, pad=0.0)
    camera = target + d * direction
    forward = -direction
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = points - camera
    depth = rel @ forward
    assert depth.min() > 0                               # all in front of the camera
    tan_v = np.tan(np.radians(75.0) / 2)
    x, y = (rel @ right) / depth / (tan_v * 4 / 3), (rel @ up) / depth / tan_v   # -1..1 = frame
    assert np.abs(x).max() < 1 and np.abs(y).max() < 1
    assert max(np.abs(x).max(), np.abs(y).max()) > 0.85
    assert abs(y.max() + y.min()) < 0.05                 # centred vertically


def orange_pixels(img):
    """Mask of the first run's colour (0xff6a00, shaded by the lights) in an RGB image."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r > 0.6) & (g > 0.2) & (g < 0.55) & (b < 0.25)


def vehicle_only_html(results):
    """The offline HTML of ``results`` with every trail hidden: the only pixels in the
    first run's colour are then its vehicle's body."""
    with vz.session() as vis:
        vz.build_scene(vis, results)
        for r in results:
            vis["runs"][r.run.variant]["trail"].set_property("visible", False)
        return vz.offline_html(vis)


@pytest.mark.skipif(vz.find_chromium() is None,
                    reason="Chromium is not installed (apt-get install -y chromium)")
@pytest.mark.parametrize("task, times", [("spiral", (1.0, 4.0, 8.0)), ("setpoint", (1.0, 4.0, 8.0))])
def test_camera_keeps_the_vehicle_in_the_picture(task, times, tmp_path):
    """`quadrotor.py 2 --task spiral --snapshots 1 4 8` (and the setpoint): the vehicle is in
    every snapshot, away from the border, at a size one can see."""
    import matplotlib.image
    html = vehicle_only_html([ex.execute(ex.q2_3d(task))])
    counts = {}
    for t in times:
        img = matplotlib.image.imread(vz.snapshot(html, t, tmp_path / f"{task}_{t}.png"))[..., :3]
        rows, cols = np.nonzero(orange_pixels(img))
        counts[t] = len(rows)
        assert len(rows) > 20, f"{task}: vehicle not visible at t = {t} s ({len(rows)} pixels)"
        height, width = img.shape[:2]
        assert 0.02 * height < rows.mean() < 0.98 * height, (task, t, rows.mean())
        assert 0.02 * width < cols.mean() < 0.98 * width, (task, t, cols.mean())
    print(f"{task}: vehicle pixels at t = " + ", ".join(f"{t:g} s: {n}" for t, n in counts.items()))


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
