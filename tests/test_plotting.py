"""The saved figures read without editing: titles in words, units, desired values dashed and
apart, rise time / overshoot marked, the B-3 disturbance panels, the sweep heat map."""
import math
import os

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

from aerial_mobility.course import experiments as ex
from aerial_mobility.course import plotting, sweep


def dashed(line):
    return line.get_linestyle() not in ("-", "None", "")


def data_axes(fig):
    """Every panel except colour bars."""
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]


@pytest.fixture(scope="module")
def setpoint_2d():                  # flies Problem A-2's controller: used by A2 tests only
    return ex.execute(ex.q2_2d((1.0, 1.0), name="setpoint_1_1_tuned"), noise=False)


def test_titles_are_words_built_from_the_run():
    assert (plotting.figure_title(ex.q2_2d((1.0, 1.0), name="setpoint_1_1_tuned"))
            == "Part A-2, cascaded control: setpoint [1, 1], gains K_P=6 K_D=4 K_Ptau=150 K_Dtau=25")
    assert (plotting.figure_title(ex.q3_2d(theta0=math.pi / 3, name="lqr_theta0_pi_3"))
            == "Part A-3, LQR: setpoint [1, 1], theta0 = pi/3, Q = diag[10, 10, 1, 1, 1, 0.1], "
               "R = diag[1, 0.001]")
    b3 = plotting.figure_title(ex.q3_3d("spiral", "integral", "constant", 1.0))
    assert b3.startswith("Part B-3, integral adaptive control: spiral, constant disturbance "
                         "d = [0.5, 0.5, 1] m/s², K_I = 1 1/s³")
    assert "total_time" not in b3                          # the default horizon is not news
    short = plotting.figure_title(ex.q2_3d("setpoint", "ramp", total_time=3.0))
    assert short == ("Part B-2, cascaded control: setpoint [1, 1, 1], yaw_d = (t/total_time) pi/3, "
                     "gains K_P=6 K_D=4 K_Ptau=150 K_Dtau=25, total_time = 3 s")
    swept = plotting.figure_title(ex.q2_3d("spiral"), omit=("K_P", "K_D"))
    assert swept.endswith("spiral, yaw_d = 0, gains K_Ptau=150 K_Dtau=25")


def test_2d_setpoint_figure_has_units_apart_desired_lines_and_step_marks(setpoint_2d):
    fig = plotting.run_figure(setpoint_2d)
    fig.canvas.draw()
    axes = data_axes(fig)
    assert fig.get_suptitle().startswith("Part A-2, cascaded control: setpoint [1, 1]")
    for ax in axes:                                        # units on every axis
        assert "(" in ax.get_xlabel() and "(" in ax.get_ylabel(), (ax.get_xlabel(), ax.get_ylabel())
    by_label = {ax.get_ylabel(): ax for ax in axes if ax.get_xlabel() == "time (s)"}
    # each position axis on its own panel, its setpoint dashed there (not hidden by the other)
    for i, name in enumerate("xy"):
        ax = by_label[f"{name} (m)"]
        [desired] = [line for line in ax.get_lines() if dashed(line)]
        np.testing.assert_allclose(desired.get_ydata(), 1.0)
        labels = [h.get_label() for h in ax.get_legend().legend_handles]
        rise = setpoint_2d.metrics["rise_time"][name]
        over = setpoint_2d.metrics["overshoot_pct"][name]
        assert f"rise time {rise:.2f} s (10 %-90 %)" in labels
        assert f"max overshoot {over:.1f} %" in labels
        [span] = [p for p in ax.patches]
        x0, x1 = span.get_x(), span.get_x() + span.get_width()
        assert x1 - x0 == pytest.approx(rise)
        assert 0 < x0 < x1 < 3.0
    # theta and omega on their own axes; theta's desired value dashed
    theta, omega = by_label["theta (rad)"], by_label["omega (rad/s)"]
    assert any(dashed(line) for line in theta.get_lines())
    assert np.abs(omega.get_lines()[0].get_ydata()).max() > np.abs(theta.get_lines()[0].get_ydata()).max()
    # the x-y path, desired setpoint marked
    [path] = [ax for ax in axes if ax.get_xlabel() == "x (m)"]
    assert "setpoint (desired)" in [h.get_label() for h in path.get_legend().legend_handles]
    # legends never cover data: each lies outside its panel's plotting area
    for ax in axes:
        legend = ax.get_legend()
        if legend is not None:
            box, area = legend.get_window_extent(), ax.get_window_extent()
            assert box.y0 >= area.y1 - 1, ax.get_ylabel()
    plotting._pyplot().close(fig)


def test_figure8_theta_is_the_references_flatness_attitude():
    """theta_ref = -atan2(a_x, a_y + g) with the figure-8's own a_d (computed here by hand)."""
    result = ex.execute(ex.q4_2d(total_time=2.0), noise=False)
    fig = plotting.run_figure(result)
    [ax] = [ax for ax in fig.axes if ax.get_ylabel() == "theta (rad)"]
    [line] = [line for line in ax.get_lines() if dashed(line)]
    t = result.log.t
    a_x, a_y = -np.sin(t), -2 * np.cos(2 * t + np.pi / 2)
    np.testing.assert_allclose(line.get_ydata(), -np.arctan2(a_x, a_y + 9.81), atol=1e-12)
    assert np.ptp(line.get_ydata()) > 0.1                 # a real tilt, not a zero line
    plotting._pyplot().close(fig)


def test_b3_figure_shows_the_disturbance_against_its_estimate(tmp_path):
    result = ex.execute(ex.q3_3d("setpoint", "integral", "constant", 3.0, total_time=6.0),
                        noise=False)
    fig = plotting.run_figure(result)
    titles = {ax.get_ylabel(): ax for ax in data_axes(fig)}
    assert {"d_x (m/s²)", "d_y (m/s²)", "d_z (m/s²)"} <= set(titles)
    for i, name in enumerate("xyz"):
        ax = titles[f"d_{name} (m/s²)"]
        [true] = [line for line in ax.get_lines() if dashed(line)]
        [estimate] = [line for line in ax.get_lines() if not dashed(line)]
        np.testing.assert_allclose(true.get_ydata(), ex.CONSTANT_DISTURBANCE[i])
        # the integral estimate has converged onto the true value by the end of the run
        assert estimate.get_ydata()[-1] == pytest.approx(ex.CONSTANT_DISTURBANCE[i], abs=0.06)
    path = plotting.save(fig, tmp_path / "b3.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b3.png"]      # no temporary left
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask                 # not mkstemp's 0600
    # runs without a disturbance or adaptive control have no such panels
    plain = plotting.run_figure(ex.execute(ex.q2_3d("setpoint", total_time=1.0), noise=False))
    assert not any(ax.get_ylabel().startswith("d_") for ax in plain.axes)
    assert [ax.name for ax in plain.axes].count("3d") == 1          # the 3D path
    plotting._pyplot().close("all")


def test_sweep_heat_map_names_the_swept_gains_and_marks_diverged_and_best_cells(tmp_path):
    run = ex.q2_3d("spiral")
    axes = [sweep.Axis("K_P", np.array([2.0, 10.0])), sweep.Axis("K_D", np.array([0.5, 4.0]))]
    result = sweep.run_sweep(run, axes, 3, 0, "rmse")
    assert result.diverged.tolist() == [[0, 0], [3, 0]]    # K_P = 10, K_D = 0.5 diverges
    fig = plotting.sweep_figure(result, run)
    [ax] = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    title = ax.get_title()
    assert "sweep of K_P × K_D" in title and "gains K_Ptau=150 K_Dtau=25" in title
    assert "gains_6_4" not in title and "K_P=6" not in title
    hatched = [p for p in ax.patches if p.get_hatch()]
    assert len(hatched) == 1
    assert (hatched[0].get_x() < 0.5 < hatched[0].get_x() + hatched[0].get_width()
            and hatched[0].get_y() < 10 < hatched[0].get_y() + hatched[0].get_height())
    assert [t.get_text() for t in ax.texts] == ["3/3"]
    [star] = [line for line in ax.get_lines() if line.get_marker() == "*"]
    assert (star.get_xdata()[0], star.get_ydata()[0]) == (4.0, 10.0)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any(label.startswith(f"best: K_P = 10, K_D = 4: RMSE {result.mean[1, 1]:.3g} m")
               for label in labels)
    path = plotting.plot_sweep(result, run, tmp_path)
    assert path.name == "3d_q2_spiral_yaw_zero_gains_6_4_150_25_sweep_K_P_K_D_rmse.png"


def test_a2_figure_needs_no_a5_stub(setpoint_2d, monkeypatch):
    """In a student release with A-5 not done yet, the A-2 figure is drawn without theta_ref."""
    from aerial_mobility import trajectories

    def stub(*args):
        raise NotImplementedError("Problem A-5: complete flatness_2d")

    monkeypatch.setattr(trajectories, "flatness_2d", stub)
    fig = plotting.run_figure(setpoint_2d)
    [ax] = [ax for ax in fig.axes if ax.get_ylabel() == "theta (rad)"]
    assert [line.get_label() for line in ax.get_lines()] == ["theta"]
    plotting._pyplot().close(fig)
