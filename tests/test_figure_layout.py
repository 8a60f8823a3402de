"""Every axis label of every kind of figure lies inside the figure (nothing clipped at an
edge once saved): the run figures (2D; 3D; 3D with the B-3 row, setpoint and trajectory,
whose 3D path panels have different boxes), the comparison figures and the sweep figures;
and so does every line of every figure's title."""
import matplotlib

matplotlib.use("Agg")

from types import SimpleNamespace

import numpy as np
import pytest

from aerial_mobility.course import experiments as ex
from aerial_mobility.course import plotting, sweep

SHORT = 2.0                          # s: a short horizon draws the same layout, faster


def short(run):
    return ex.replace(run, total_time=SHORT)


def executed(vehicle, question, **options):
    return ex.execute(short(ex.question_runs(vehicle, question, options)[0]), seed=0)


def question(vehicle, number):
    return [ex.execute(short(run), seed=0) for run in ex.question_runs(vehicle, number)]


FIGURES = {
    "2d setpoint": lambda: plotting.run_figure(executed("2d", 2)),
    "2d figure-8": lambda: plotting.run_figure(executed("2d", 4)),
    "2d polynomial": lambda: plotting.run_figure(ex.execute(ex.q5_2d("poly", "flat"), seed=0)),
    "3d setpoint": lambda: plotting.run_figure(executed("3d", 2, task="setpoint")),
    "3d spiral": lambda: plotting.run_figure(
        ex.execute(ex.question_runs("3d", 2, {"task": "spiral"})[0], seed=0)),
    "3d+d setpoint": lambda: plotting.run_figure(
        executed("3d", 3, task="setpoint", controller="l1", disturbance="time")),
    "3d+d spiral": lambda: plotting.run_figure(
        executed("3d", 3, task="spiral", controller="integral", disturbance="constant")),
    "compare 2d q2": lambda: plotting.compare_figure(question("2d", 2)),
    "compare 3d q2": lambda: plotting.compare_figure(question("3d", 2)),
    "compare 3d q3": lambda: plotting.compare_figure(question("3d", 3)),
    "sweep one gain": lambda: plotting.sweep_figure(
        sweep.run_sweep(ex.q2_3d("spiral", total_time=1.0),
                        [sweep.Axis("K_P", np.array([2.0, 6.0]))], 1, 0, "rmse"),
        ex.q2_3d("spiral")),
    "sweep two gains": lambda: plotting.sweep_figure(
        sweep.run_sweep(ex.q2_2d((1.0, 1.0), total_time=1.0),
                        [sweep.Axis("K_P", np.array([4.0, 6.0])),
                         sweep.Axis("K_D", np.array([3.0, 4.0]))], 1, 0, "rise_time"),
        ex.q2_2d((1.0, 1.0))),
}


def axis_labels(fig):
    """(panel, label Text) of every axis label with text: x, y (and z of a 3D panel)."""
    labels = []
    for ax in fig.axes:
        axes = (ax.xaxis, ax.yaxis) + ((ax.zaxis,) if ax.name == "3d" else ())
        labels += [(ax.get_ylabel() or ax.name, axis.label) for axis in axes
                   if axis.label.get_visible() and axis.label.get_text()]
    return labels


@pytest.mark.parametrize("kind", FIGURES)
def test_every_axis_label_lies_inside_the_figure(kind):
    fig = FIGURES[kind]()
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    labels = axis_labels(fig)
    panels = [ax for ax in fig.axes if ax.name != "3d" and ax.get_label() != "<colorbar>"]
    assert len(labels) >= 2 * len(panels), kind                # an x and a y label each
    if any(ax.name == "3d" for ax in fig.axes):
        assert {label.get_text() for _, label in labels} >= {"$x$ (m)", "$y$ (m)", "$z$ (m)"}
    edge = fig.bbox
    for panel, label in labels:
        box = label.get_window_extent(renderer)
        assert box.width > 0 and box.height > 0, (kind, panel, label.get_text())
        assert (box.x0 >= edge.x0 and box.y0 >= edge.y0 and box.x1 <= edge.x1
                and box.y1 <= edge.y1), (kind, panel, label.get_text(), box.extents,
                                         edge.extents)


def every_question():
    return [(vehicle, n) for vehicle in ex.QUESTIONS for n in ex.QUESTIONS[vehicle] if n > 1]


@pytest.mark.parametrize("vehicle, number", every_question())
def test_every_title_fits_the_figures_width(vehicle, number):
    """Each line of every run figure's title and of the question's comparison figure's
    title, drawn in the title font at the figures' width, lies inside the figure with a
    margin of 0.05 in at both edges (a line of wide letters under the character count
    reached both edges)."""
    runs = ex.question_runs(vehicle, number)
    titles = [plotting.title_lines(run) for run in runs]
    titles.append(plotting.compare_title([SimpleNamespace(run=run) for run in runs]))
    for text in titles:
        fig = plotting._new_figure(plotting.FIG_WIDTH, 1.0)
        fig.set_dpi(plotting.DPI)
        title = fig.suptitle(text, y=0.95, va="top", fontsize=plotting.FONT["title"],
                             fontweight="bold")
        fig.canvas.draw()
        box = title.get_window_extent(fig.canvas.get_renderer())
        margin = 0.05 * plotting.DPI
        assert box.x0 >= margin and box.x1 <= fig.bbox.x1 - margin, (text, box.extents)
