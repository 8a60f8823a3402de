"""The saved figures read without editing: titles in words, units, desired values dashed and
apart, rise time / overshoot marked, the B-3 disturbance panels, the sweep heat map."""
import math
import os
import re
import time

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
            == "Part A-2, cascaded control: setpoint [1, 1], gains $K_P$=6 $K_D$=4 "
               r"$K_{P\tau}$=150 $K_{D\tau}$=25")
    assert (plotting.figure_title(ex.q3_2d(theta0=math.pi / 3, name="lqr_theta0_pi_3"))
            == r"Part A-3, LQR: setpoint [1, 1], $\theta_0 = \pi/3$, Q = diag[10, 10, 1, 1, 1, 0.1], "
               "R = diag[1, 0.001]")
    b3 = plotting.figure_title(ex.q3_3d("spiral", "integral", "constant", 1.0))
    assert b3.startswith("Part B-3, integral adaptive control: spiral, constant disturbance "
                         "d = [0.5, 0.5, 1] m/s², $K_I$ = 1 1/s³")
    assert "total_time" not in b3                          # the default horizon is not news
    short = plotting.figure_title(ex.q2_3d("setpoint", "ramp", total_time=3.0))
    assert short == (r"Part B-2, cascaded control: setpoint [1, 1, 1], $\psi_d = (t/T)\,\pi/3$, "
                     r"gains $K_P$=6 $K_D$=4 $K_{P\tau}$=150 $K_{D\tau}$=25, $T$ = 3 s")
    swept = plotting.figure_title(ex.q2_3d("spiral"), omit=("K_P", "K_D"))
    assert swept.endswith(r"spiral, $\psi_d = 0$, gains $K_{P\tau}$=150 $K_{D\tau}$=25")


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
        ax = by_label[f"${name}$ (m)"]
        [desired] = [line for line in ax.get_lines() if dashed(line)]
        np.testing.assert_allclose(desired.get_ydata(), 1.0)
        labels = [h.get_label() for h in ax.get_legend().legend_handles]
        rise = setpoint_2d.metrics["rise_time"][name]
        over = setpoint_2d.metrics["overshoot_pct"][name]
        assert f"rise time {rise:.2f} s" in labels
        assert (f"max overshoot {over:.1f} %" if over > plotting.OVERSHOOT_MARKED
                else f"overshoot {over:.1f} % (< 2 %)") in labels
        [span] = [p for p in ax.patches]
        x0, x1 = span.get_x(), span.get_x() + span.get_width()
        assert x1 - x0 == pytest.approx(rise)
        assert 0 < x0 < x1 < 3.0
    # theta and omega on their own axes; theta's desired value dashed
    theta, omega = by_label[r"$\theta$ (rad)"], by_label[r"$\omega$ (rad/s)"]
    assert any(dashed(line) for line in theta.get_lines())
    assert np.abs(omega.get_lines()[0].get_ydata()).max() > np.abs(theta.get_lines()[0].get_ydata()).max()
    # the x-y path, desired setpoint marked
    [path] = [ax for ax in axes if ax.get_xlabel() == "$x$ (m)"]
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
    [ax] = [ax for ax in fig.axes if ax.get_ylabel() == r"$\theta$ (rad)"]
    [line] = [line for line in ax.get_lines() if "of the reference" in line.get_label()]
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
    ax = titles[plotting.LABELS["d"]]
    true = [line for line in ax.get_lines() if dashed(line) and len(line.get_ydata())]
    for i, name in enumerate("xyz"):
        [estimate] = [line for line in ax.get_lines() if line.get_label() == r"$\hat d_%s$" % name]
        np.testing.assert_allclose(true[i].get_ydata(), ex.CONSTANT_DISTURBANCE[i])
        # the integral estimate has converged onto the true value by the end of the run
        assert estimate.get_ydata()[-1] == pytest.approx(ex.CONSTANT_DISTURBANCE[i], abs=0.06)
        assert estimate.get_ydata()[0] == 0.0                      # d_hat(0) = 0, drawn true
    path = plotting.save(fig, tmp_path / "b3.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b3.png"]      # no temporary left
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask                 # not mkstemp's 0600
    # runs without a disturbance or adaptive control have no such panels
    plain = plotting.run_figure(ex.execute(ex.q2_3d("setpoint", total_time=1.0), noise=False))
    assert plotting.LABELS["d"] not in [ax.get_ylabel() for ax in plain.axes]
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
    assert "sweep of K_P × K_D" in title and r"gains $K_{P\tau}$=150 $K_{D\tau}$=25" in title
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
    assert path.name == "3d_q2_spiral_tuned_sweep_K_P_K_D_rmse.png"      # the run's one name


def test_a2_figure_needs_no_a5_stub(setpoint_2d, monkeypatch):
    """In a student release with A-5 not done yet, the A-2 figure is drawn without theta_ref."""
    from aerial_mobility import trajectories

    def stub(*args):
        raise NotImplementedError("Problem A-5: complete flatness_2d")

    monkeypatch.setattr(trajectories, "flatness_2d", stub)
    fig = plotting.run_figure(setpoint_2d)
    [ax] = [ax for ax in fig.axes if ax.get_ylabel() == r"$\theta$ (rad)"]
    assert [line.get_label() for line in ax.get_lines()] == [r"$\theta$ (flown)",
                                                             r"$\theta_d$ (commanded)"]
    plotting._pyplot().close(fig)


# --------------------------------------------------------------- issue 18: right in every panel
from matplotlib.transforms import Bbox

from aerial_mobility.course import tables
from aerial_mobility.trajectories import Figure8, flatness_2d


@pytest.fixture(scope="module")
def spiral_l1():                    # B-3's noisiest figure: L1 control, time-variant d
    return ex.execute(ex.question_runs("3d", 3, {"task": "spiral", "controller": "l1",
                                                 "disturbance": "time"})[0], seed=0)


@pytest.fixture(scope="module")
def spiral():
    return ex.execute(ex.question_runs("3d", 2, {"task": "spiral"})[0], seed=0)


def drawn(result, reuse=False):
    fig = plotting.run_figure(result, reuse=reuse)
    fig.canvas.draw()
    return fig, fig.canvas.get_renderer()


def visible_tick_labels(axis):
    """The tick labels drawn: ticks inside the view interval, with text."""
    lo, hi = sorted(axis.get_view_interval())
    eps = 1e-9 * (hi - lo)
    return [t.label1 for t in axis.get_major_ticks()
            if lo - eps <= t.get_loc() <= hi + eps and t.label1.get_visible()
            and t.label1.get_text()]


def boxes(texts, renderer):
    return [t.get_window_extent(renderer) for t in texts]


def assert_apart(named_boxes):
    """No two of the (name, Bbox) pairs overlap."""
    for i, (a, box_a) in enumerate(named_boxes):
        for b, box_b in named_boxes[i + 1:]:
            assert not box_a.overlaps(box_b), f"{a!r} overlaps {b!r}"


def inside(inner, outer, tol=1.0):
    return (inner.x0 >= outer.x0 - tol and inner.y0 >= outer.y0 - tol
            and inner.x1 <= outer.x1 + tol and inner.y1 <= outer.y1 + tol)


def test_3d_path_panel_is_large_and_its_labels_do_not_collide(spiral):
    fig, renderer = drawn(spiral)
    [ax] = [a for a in fig.axes if a.name == "3d"]
    area = ax.get_window_extent(renderer)
    inch = fig.dpi
    assert area.width >= 2.4 * inch and area.height >= 2.8 * inch      # at the column width
    texts = [label for axis in (ax.xaxis, ax.yaxis, ax.zaxis)
             for label in visible_tick_labels(axis)]
    texts += [axis.label for axis in (ax.xaxis, ax.yaxis, ax.zaxis)]
    assert {t.get_text() for t in texts} >= {"$x$ (m)", "$y$ (m)", "$z$ (m)"}
    assert len(texts) >= 3 + 6
    assert_apart([(t.get_text(), box) for t, box in zip(texts, boxes(texts, renderer))])
    legend = ax.get_legend().get_window_extent(renderer)
    assert inside(legend, area) and inside(legend, fig.bbox)          # next to its panel
    assert all(inside(box, fig.bbox) for box in boxes(texts, renderer))


@pytest.mark.parametrize("which", ["setpoint_2d", "poly_2d", "spiral_l1", "setpoint_3d"])
def test_legends_inside_the_figure_and_tick_labels_apart(which, setpoint_2d, spiral_l1):
    result = {"setpoint_2d": lambda: setpoint_2d, "spiral_l1": lambda: spiral_l1,
              "poly_2d": lambda: ex.execute(ex.q5_2d("poly", "zero"), seed=0),
              "setpoint_3d": lambda: ex.execute(ex.q2_3d("setpoint", "ramp"), seed=0)}[which]()
    fig, renderer = drawn(result)
    title = [t for t in fig.texts if t.get_text().startswith("Part ")]
    assert len(title) == 1 and inside(title[0].get_window_extent(renderer), fig.bbox)
    legends = [(ax.get_ylabel() or "3d", ax.get_legend().get_window_extent(renderer))
               for ax in fig.axes if ax.get_legend() is not None]
    assert len(legends) == len(fig.axes)                              # every panel has one
    for name, box in legends:
        assert inside(box, fig.bbox), name
        for other in fig.axes:                                        # clear of other panels
            if (other.get_ylabel() or "3d") != name:
                assert not box.overlaps(other.get_window_extent(renderer)), (
                    name, other.get_ylabel())
        assert not box.overlaps(title[0].get_window_extent(renderer)), name
    assert_apart(legends)
    for ax in fig.axes:
        if ax.name == "3d":
            continue
        for axis, label in ((ax.xaxis, ax.xaxis.label), (ax.yaxis, ax.yaxis.label)):
            ticks = visible_tick_labels(axis)
            assert len(ticks) >= 3, ax.get_ylabel()
            named = [(t.get_text(), b) for t, b in zip(ticks, boxes(ticks, renderer))]
            assert_apart(named + [(label.get_text(), label.get_window_extent(renderer))])


def test_a4_without_a_d_and_v_d_shows_the_reference_the_controller_ignores():
    result = ex.execute(ex.question_runs("2d", 4, {"no_ad": True, "no_vd": True})[0], noise=False)
    assert result.run.variant == "figure8_without_a_d_and_v_d"
    assert not result.log.ref.v.any()                 # the controller was given no v_d
    fig = plotting.run_figure(result)
    t = result.log.t
    full = Figure8().update(t)
    [v] = [ax for ax in fig.axes if ax.get_ylabel() == "velocity (m/s)"]
    dashed_v = [line for line in v.get_lines() if dashed(line) and len(line.get_ydata())]
    assert len(dashed_v) == 2
    for i, line in enumerate(dashed_v):
        np.testing.assert_allclose(line.get_ydata(), full.v[:, i], atol=1e-12)
    assert any("not fed to the controller" in text.get_text()
               for text in v.get_legend().get_texts())
    [theta] = [ax for ax in fig.axes if ax.get_ylabel() == r"$\theta$ (rad)"]
    [line] = [line for line in theta.get_lines() if "of the reference" in line.get_label()]
    expected = flatness_2d(full.a, full.j, full.s, 9.81)[0]
    np.testing.assert_allclose(line.get_ydata(), expected, atol=1e-9)
    assert np.ptp(line.get_ydata()) > 0.1             # the figure-8's tilt, not zero


def overshoot_marks(ax):
    return [line for line in ax.get_lines() if line.get_marker() in ("^", "v")]


def test_overshoot_only_where_a_step_exists_and_the_response_passes_the_target():
    results = [ex.execute(run, seed=0) for run in ex.question_runs("2d", 5)]
    results.append(ex.execute(ex.q2_2d((1.0, 0.0), ex.GAINS_2D["soft"]), seed=0))
    seen = {"marked": 0, "small": 0}
    for result in results:
        fig = plotting.run_figure(result)
        panels = {ax.get_ylabel(): ax for ax in fig.axes}
        for i, name in enumerate("xy"):
            ax, y = panels[f"${name}$ (m)"], result.log.p[:, i]
            over = result.metrics["overshoot_pct"][name]
            labels = [text.get_text() for text in ax.get_legend().get_texts()]
            target, y0 = result.run.trajectory.step_target[i], y[0]
            if target == y0:                                      # no step: nothing at all
                assert over is None and not overshoot_marks(ax)
                assert not any("overshoot" in label for label in labels)
                continue
            assert over >= 0                                     # never a negative overshoot
            beyond = np.sign(target - y0) * (y - target)
            assert over == pytest.approx(100 * max(beyond.max(), 0) / abs(target - y0))
            marks = overshoot_marks(ax)
            if over > plotting.OVERSHOOT_MARKED:
                [mark] = marks
                k = int(np.argmax(beyond))
                assert (mark.get_xdata()[0], mark.get_ydata()[0]) == (result.log.t[k], y[k])
                assert beyond[k] > 0                             # it passes the target there
                assert f"max overshoot {over:.1f} %" in labels
                seen["marked"] += 1
            else:
                assert marks == [], (result.run.variant, over)
                assert any(label == ("no overshoot" if over == 0 else
                                     f"overshoot {over:.1f} % (< 2 %)") for label in labels)
                seen["small"] += 1
    assert seen["marked"] >= 2 and seen["small"] >= 2           # both cases were checked


def test_noisy_rotor_forces_and_d_hat_are_drawn_as_means_over_faint_samples(spiral_l1):
    fig = plotting.run_figure(spiral_l1)
    log, n = spiral_l1.log, plotting._window(spiral_l1.log.t)
    assert n == 10                                                # 0.1 s at dt = 0.01 s
    panels = {ax.get_ylabel(): ax for ax in fig.axes}
    rotors = panels["rotor force (N)"]
    names = [f"$u_{i}$" for i in (1, 2, 3, 4)]
    solid = {line.get_label(): line for line in rotors.get_lines() if line.get_label() in names}
    faint = [line for line in rotors.get_lines() if (line.get_alpha() or 1) <= 0.35
             and len(line.get_ydata())]
    assert sorted(solid) == names and len(faint) == 4
    w = 2 * (n // 2) + 1                                          # centred: 11 samples
    for i in range(4):
        mean = solid[names[i]].get_ydata()
        np.testing.assert_allclose(mean[50:-50], np.convolve(log.u[:, i], np.ones(w) / w,
                                                             "valid")[45:45 + len(mean) - 100])
        assert mean[[0, -1]] == pytest.approx(log.u[[0, -1], i], abs=1e-12)   # the ends are true
        assert np.std(np.diff(mean)) < 0.4 * np.std(np.diff(log.u[:, i]))   # apart, not a band
    ax = panels[plotting.LABELS["d"]]
    true = [line for line in ax.get_lines() if dashed(line) and len(line.get_ydata())]
    assert len(true) == 3
    for i, line in enumerate(true):
        np.testing.assert_allclose(line.get_ydata(), log.d[:, i])
        assert all(line.get_zorder() > other.get_zorder() for other in ax.get_lines()
                   if other not in true)                          # d on top of the estimate
    assert sum((line.get_alpha() or 1) <= 0.35 for line in ax.get_lines()) == 3


def test_titles_break_between_phrases_and_fit_the_figure(spiral_l1):
    run = spiral_l1.run
    lines = plotting.title_lines(run).split("\n")
    assert len(lines) == 2 and all(len(plotting.plain(line)) <= plotting.TITLE_CHARACTERS
                                   for line in lines)
    assert " ".join(lines) == plotting.figure_title(run)
    assert any(r"gains $K_P$=6 $K_D$=4 $K_{P\tau}$=150 $K_{D\tau}$=25" in line for line in lines)
    assert any("d = [0.5, sin t, cos(√2 t)] m/s²" in line for line in lines)
    fig, renderer = drawn(spiral_l1)
    [title] = [t for t in fig.texts if t.get_text().startswith("Part ")]
    assert title.get_text() == "\n".join(lines)
    assert inside(title.get_window_extent(renderer), fig.bbox)


def test_a_reused_figure_shows_only_the_new_run(setpoint_2d):
    poly = ex.execute(ex.q5_2d("poly", "flat"), seed=0)
    plotting.run_figure(setpoint_2d, reuse=True)
    reused = plotting.run_figure(poly, reuse=True)
    again = plotting.run_figure(setpoint_2d, reuse=True)
    assert again is reused                                        # one figure per kind
    fresh = plotting.run_figure(setpoint_2d)
    assert fresh is not reused
    for a, b in zip(again.axes, fresh.axes):
        assert a.get_ylabel() == b.get_ylabel()
        assert ([line.get_label() for line in a.get_lines()]
                == [line.get_label() for line in b.get_lines()])
        for la, lb in zip(a.get_lines(), b.get_lines()):
            np.testing.assert_array_equal(la.get_ydata(), lb.get_ydata())
        assert len(a.patches) == len(b.patches)
        assert ([t.get_text() for t in a.get_legend().get_texts()]
                == [t.get_text() for t in b.get_legend().get_texts()])
        if a.name != "3d":
            np.testing.assert_allclose(a.get_ylim(), b.get_ylim())
    assert [t.get_text() for t in again.texts] == [t.get_text() for t in fresh.texts]


def test_one_name_per_run_whichever_way_it_was_selected():
    picked = {("3d", 2, "spiral_tuned"): {"task": "spiral"},
              ("3d", 3, "spiral_time_l1"): {"task": "spiral", "controller": "l1",
                                            "disturbance": "time"},
              ("2d", 2, "setpoint_1_0_tuned"): {"setpoint": (1.0, 0.0)},
              ("2d", 4, "figure8_without_a_d_and_v_d"): {"no_ad": True, "no_vd": True},
              ("2d", 5, "naive_zero_T2"): {"reference": "naive", "feedforward": "zero",
                                           "total_time": 2.0}}
    for (vehicle, q, name), options in picked.items():
        [known] = [r for r in ex.question_runs(vehicle, q) if r.variant == name]
        [chosen] = ex.question_runs(vehicle, q, options)
        assert chosen.variant == name and chosen == known
        assert plotting.figure_path(chosen) == plotting.figure_path(known)
    # any other run: named by its question's parameters and what differs from the default
    [other] = ex.question_runs("3d", 2, {"task": "spiral", "gains": (8, 4, 150, 25)})
    assert other.variant == "spiral_gains_8_4_150_25"
    [longest] = ex.question_runs("3d", 3, {"task": "spiral", "controller": "l1",
                                           "disturbance": "time", "A_s": -1.25,
                                           "lpf_alpha": 0.55, "gains": (8.5, 4.25, 150, 25.5),
                                           "total_time": 3.5})
    assert len(longest.variant) <= ex.MAX_NAME + len("_T3.5")
    every = [r for v, qs in (("2d", (2, 3, 4, 5)), ("3d", (2, 3))) for q in qs
             for r in ex.question_runs(v, q)] + [longest]
    assert len({(r.vehicle, r.question, r.variant) for r in every}) == len(every)   # unique
    for run in every:
        result = sweep.SweepResult([sweep.Axis("K_Ptau", np.ones(1)),
                                    sweep.Axis("K_Dtau", np.ones(1))], "overshoot",
                                   None, None, None, 1, [])
        names = [plotting.figure_path(run).name, plotting.sweep_path(result, run).name,
                 plotting.file_name(run, "_meshcat_t10.00")]
        assert all(len(n) < 80 for n in names), names


def test_terminal_tables_fit_120_columns_and_keep_every_column():
    runs = [ex.replace(run, total_time=0.5) for run in ex.question_runs("3d", 3)]
    summaries = [ex.execute_seeds(run, 2, 0) for run in runs]      # mean ± std cells: widest
    header, rows = tables.table(summaries, "3d")
    assert max(len(line) for line in tables.text_table(header, rows).splitlines()) > 120
    text = tables.terminal_table(header, rows)
    assert max(len(line) for line in text.splitlines()) <= 120
    blocks = [block.splitlines() for block in text.split("\n\n")]
    assert len(blocks) >= 2 and all(b[0].startswith("variant") for b in blocks)
    assert all(len(b) == 2 + len(rows) for b in blocks)
    shown = [cell for b in blocks for cell in re.split(r"\s{2,}", b[0].strip())]
    assert sorted(shown) == sorted(["variant"] * (len(blocks) - 1) + header)
    for row in rows:                                              # every cell, in some block
        line = " ".join(b[2 + rows.index(row)] for b in blocks)
        assert all(cell in line for cell in row)
    markdown = tables.markdown_table(header, rows).splitlines()
    assert markdown[0].count("|") == len(header) + 1              # the report: one table


def test_the_table_is_printed_before_any_figure_is_drawn(monkeypatch, tmp_path):
    """Drawing in this process (no workers): every figure starts after the whole table."""
    import io
    from aerial_mobility.course import jobs
    monkeypatch.chdir(tmp_path)
    out, seen = io.StringIO(), []
    drawn = plotting.plot_run
    monkeypatch.setattr(plotting, "plot_run", lambda result, *a, **k: (
        seen.append(out.getvalue()), drawn(result, *a, **k))[1])
    in_process = plotting.Drawer.__init__
    monkeypatch.setattr(plotting.Drawer, "__init__", lambda self, runs, **k: in_process(
        self, runs, **{**k, "workers": 0}))
    runs = [ex.q2_2d(sp, total_time=0.5) for sp in ((1.0, 1.0), (1.0, 0.0))]
    status = jobs.run_question("2d", 2, runs, 0, True, jobs.Outputs(vis=False), out=out)
    assert status == jobs.EXIT_OK
    assert len(seen) == 2
    for text in seen:                                   # the whole table, then a figure
        assert all(run.variant in text for run in runs) and "figures:" not in text
    assert ("figures (png) in figures/: 2d_q2_setpoint_1_1_tuned_T0.5, "
            "2d_q2_setpoint_1_0_tuned_T0.5, 2d_q2_compare") in out.getvalue()
    assert (tmp_path / "figures" / "2d_q2_compare.png").exists()


def children_of(pid):
    """The pids of the processes whose parent is ``pid`` (from /proc: Linux)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry))
    return found


def gone(pid):
    """No process ``pid`` any more (not even a zombie: nobody reaped it)."""
    return not os.path.exists(f"/proc/{pid}")


def workers_of(server):
    """The figure process's two workers, once it has started them (it lays out first)."""
    deadline = time.monotonic() + 60
    while len(children_of(server.pid)) < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    return children_of(server.pid)


def short_runs():
    return [ex.q2_2d(sp, total_time=0.5) for sp in ((1.0, 1.0), (1.0, 0.0))]


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc (Linux)")
def test_the_figure_process_draws_every_figure_and_leaves_nothing(tmp_path):
    """Two workers under the figure process draw the runs' figures; the comparison is
    drawn too; once the Drawer is left, the figure process and its workers are gone."""
    runs = short_runs()
    results = [ex.execute(run, seed=0) for run in runs]
    with plotting.Drawer(runs, directory=tmp_path, workers=2) as drawer:
        for result in results:
            drawer.submit(result)
        server = drawer.server
        workers = workers_of(server)
        paths = drawer.paths()
    assert [p.name for p in paths] == ["2d_q2_setpoint_1_1_tuned_T0.5.png",
                                       "2d_q2_setpoint_1_0_tuned_T0.5.png", "2d_q2_compare.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)
    assert len(workers) == 2 and server.exitcode == 0
    assert all(gone(pid) for pid in workers)


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc (Linux)")
def test_a_failed_job_stops_the_figure_process_and_its_workers(tmp_path):
    """An error in the job (here: after one run was handed over) stops the figure
    process and its workers; what was not drawn is dropped."""
    runs = short_runs()
    result = ex.execute(runs[0], seed=0)
    with pytest.raises(ZeroDivisionError):
        with plotting.Drawer(runs, directory=tmp_path, workers=2) as drawer:
            drawer.submit(result)
            server = drawer.server
            workers = workers_of(server)
            1 / 0
    assert len(workers) == 2
    assert not server.is_alive() and all(gone(pid) for pid in workers)
    assert not (tmp_path / "2d_q2_compare.png").exists()


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc (Linux)")
def test_a_drawer_left_without_its_paths_stops_the_figure_process(tmp_path):
    """Left without asking for the paths (nothing waits for them), the figure process
    and its workers are stopped, not waited for."""
    runs = short_runs()
    with plotting.Drawer(runs, directory=tmp_path, workers=2) as drawer:
        drawer.submit(ex.execute(runs[0], seed=0))
        server = drawer.server
        workers = workers_of(server)
    assert len(workers) == 2
    assert server.exitcode is not None and all(gone(pid) for pid in workers)


def slow_manager_thread(original):
    def init(self, *args):
        time.sleep(1.0)          # the window between forking the pool's workers and its thread
        original(self, *args)
    return init


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc (Linux)")
def test_a_job_failing_while_the_workers_start_stops_them(tmp_path, monkeypatch):
    """The job's SIGTERM in the window between the pool forking its workers and starting
    the thread that joins them (widened here to 1 s) waits until the pool is up: the
    figure process ends on its own (exit 0; stopped in that window it hung on its
    workers until killed 30 s later) and leaves nothing."""
    import concurrent.futures.process as pool
    monkeypatch.setattr(pool._ExecutorManagerThread, "__init__",
                        slow_manager_thread(pool._ExecutorManagerThread.__init__))
    with pytest.raises(ZeroDivisionError):
        with plotting.Drawer(short_runs(), directory=tmp_path, workers=2) as drawer:
            server = drawer.server
            workers = workers_of(server)
            1 / 0
    assert len(workers) == 2 and server.exitcode == 0
    assert all(gone(pid) for pid in workers)


def failing_plot_run(result, *args, **kwargs):
    raise ValueError(f"cannot draw {result.run.variant}")


def test_an_error_in_a_figure_reaches_the_job(tmp_path, monkeypatch):
    """A figure that fails in a worker raises its error in the job, from paths()."""
    monkeypatch.setattr(plotting, "plot_run", failing_plot_run)
    runs = short_runs()
    with plotting.Drawer(runs, directory=tmp_path, workers=2) as drawer:
        for run in runs:
            drawer.submit(ex.execute(run, seed=0))
        with pytest.raises(ValueError, match="cannot draw setpoint_1_1_tuned_T0.5"):
            drawer.paths()
    assert not drawer.server.is_alive()


# --------------------------------------------------------------- issue 27: paste-ready, compared
from matplotlib.text import Text

from aerial_mobility.course import runs as style



def smallest_text(fig):
    """The smallest font (pt) of the figure's drawn texts once it is scaled to the column."""
    fig.canvas.draw()
    scale = plotting.COLUMN / fig.get_size_inches()[0]
    sizes = [(t.get_fontsize() * scale, t.get_text()) for t in fig.findobj(Text)
             if t.get_visible() and t.get_text().strip()]
    return min(sizes)


@pytest.fixture(scope="module")
def question_b3():
    return [ex.execute(ex.replace(run, total_time=2.0), seed=0)
            for run in ex.question_runs("3d", 3)]


def test_every_figure_has_no_text_under_7_pt_at_the_column_width(setpoint_2d, spiral,
                                                                 spiral_l1, question_b3):
    runs = [ex.execute(ex.q2_2d((1.0, 0.0), total_time=1.0), seed=0), setpoint_2d]
    figures = {"2d": plotting.run_figure(setpoint_2d), "3d": plotting.run_figure(spiral),
               "3d+d": plotting.run_figure(spiral_l1), "compare 2d": plotting.compare_figure(runs),
               "compare b3": plotting.compare_figure(question_b3)}
    axes = [sweep.Axis("K_P", np.array([2.0, 6.0]))]
    figures["sweep"] = plotting.sweep_figure(sweep.run_sweep(ex.q2_3d("spiral", total_time=1.0),
                                                             axes, 2, 0, "rmse"), ex.q2_3d("spiral"))
    for name, fig in figures.items():
        assert fig.get_size_inches()[0] == pytest.approx(plotting.COLUMN), name
        size, text = smallest_text(fig)
        assert size >= plotting.MIN_POINTS, (name, text, size)
        assert len(fig.findobj(Text)) > 30, name                       # real figures
        assert fig.get_size_inches()[1] <= 11.0, name


def test_vector_formats_write_the_same_figure(setpoint_2d, tmp_path):
    fig = plotting.run_figure(setpoint_2d)
    out = plotting.Output(("png", "pdf", "svg"), dpi=120)
    first = plotting.save(fig, tmp_path / "a.png", output=out)
    assert first == tmp_path / "a.png"
    assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "a.pdf").read_bytes()[:5] == b"%PDF-"
    svg = (tmp_path / "a.svg").read_text()
    assert svg.lstrip().startswith("<?xml") and "<svg" in svg
    assert svg.count("<path") > 100                                   # drawn, not a stub
    from PIL import Image
    assert Image.open(tmp_path / "a.png").size[0] == round(plotting.COLUMN * 120)


def test_the_comparison_overlays_every_run_in_its_meshcat_colour(question_b3, tmp_path):
    fig = plotting.compare_figure(question_b3)
    legend = fig.legends[0]
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels[:-1] == [style.run_label(r.run) for r in question_b3]
    assert len(set(labels)) == len(labels)                       # every run told apart
    assert all("_" not in label.split("K_I")[0] for label in labels[:-1])   # words, not ids
    colors = [matplotlib.colors.to_hex(h.get_color()) for h in legend.legend_handles[:-1]]
    assert colors == [plotting.run_color(i).lower() for i in range(len(question_b3))]
    from aerial_mobility.course import visualize
    assert [f"#{c:06x}" for c in visualize.COLORS[:len(colors)]] == colors
    by_label = {ax.get_ylabel(): ax for ax in fig.axes if ax.get_xlabel() == "time (s)"}
    for name in ("x", "y", "z"):
        ax = by_label[plotting.LABELS[name]]
        solid = [line for line in ax.get_lines() if not dashed(line)]
        assert len(solid) == len(question_b3)                    # one line per run, shared axes
        for k, line in enumerate(solid):
            np.testing.assert_array_equal(line.get_ydata(), question_b3[k].log.p[:, "xyz".index(name)])
    [dx] = [ax for ax in fig.axes if ax.get_ylabel().startswith(r"$\hat d_x$")]
    estimates = [line for line in dx.get_lines() if not dashed(line)]
    assert [line.get_ydata()[0] for line in estimates] == [0.0] * len(question_b3)  # d_hat(0)
    path = plotting.plot_compare(question_b3, tmp_path, plotting.Output(("png", "pdf")))
    assert path.name == "3d_q3_compare.png" and (tmp_path / "3d_q3_compare.pdf").exists()


def test_commanded_attitude_is_the_outer_loops():
    """2D: from rest at [0, 0] towards [1, 0], f_d = [K_P, g]: theta_d = -atan2(K_P, g).
    3D: R_d e3 points along f_d (its roll and pitch rebuild the thrust axis)."""
    result = ex.execute(ex.q2_2d((1.0, 0.0), total_time=0.5), noise=False)
    theta_d = plotting.commanded_attitude(result.run, result.log)
    assert theta_d[0] == pytest.approx(-math.atan2(6.0, 9.81))
    assert plotting.commanded_attitude(ex.q3_2d(), result.log) is None      # LQR: none
    r3 = ex.execute(ex.q2_3d("spiral", total_time=1.0), seed=0)
    roll, pitch, yaw = plotting.commanded_attitude(r3.run, r3.log).T
    log, ref = r3.log, r3.log.ref
    f_d = np.array([0, 0, 9.81]) + ref.a - 6.0 * (log.p - ref.p) - 4.0 * (log.v - ref.v)
    from scipy.spatial.transform import Rotation
    R = Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], axis=1)).as_matrix()
    np.testing.assert_allclose(R[:, :, 2], f_d / np.linalg.norm(f_d, axis=1, keepdims=True),
                               atol=1e-9)


def test_force_axis_fits_the_forces_and_marks_the_limits_in_range(setpoint_2d):
    fig = plotting.run_figure(ex.execute(ex.q5_2d("poly", "flat", 2 * math.pi), seed=0))
    [ax] = [a for a in fig.axes if a.get_ylabel() == "rotor force (N)"]
    u = np.concatenate([line.get_ydata() for line in ax.get_lines() if len(line.get_ydata()) > 2])
    low, high = ax.get_ylim()
    assert low <= u.min() and u.max() <= high
    assert (high - low) < 1.2 * (u.max() - u.min())               # fits the data, not the limits
    limits = [line for line in ax.get_lines() if line.get_label() == "rotor limit"]
    assert all(low <= line.get_ydata()[0] <= high for line in limits)
    # a setpoint saturates at t = 0: the limit is in range, marked, and the first mean is it
    fig = plotting.run_figure(setpoint_2d)
    [ax] = [a for a in fig.axes if a.get_ylabel() == "rotor force (N)"]
    umax = ex.VEHICLES["2d"]().umax
    assert any(line.get_label() == "rotor limit" and line.get_ydata()[0] == umax
               for line in ax.get_lines())
    [u1] = [line for line in ax.get_lines() if line.get_label() == "$u_1$"]
    assert u1.get_ydata()[0] == pytest.approx(setpoint_2d.log.u[0, 0])
