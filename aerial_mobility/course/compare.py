"""Runs in the scripts' process (or a figure worker): one figure per question with every
run overlaid, ``figures/<2d|3d>_q<N>_compare.<ext>`` (issue 27).

Every question of the assignment is a comparison (tuned against soft gains, R x 0.1
against x 10, with and without a_d, integral against L1 ...): this figure puts the
quantities the question is about on shared axes, each run in its colour of the
meshcat key (:func:`~.style.run_color`, by its place in the question), labelled in
words (:func:`~.style.run_label`):

- the position per axis over time (each run's desired position dashed in its colour,
  or once in black where every run has the same);
- the tracking error ``|p - p_d|`` over time;
- the path (2D x-y; 3D seen from above, x-y, and from the side, x-z);
- for B-3, the estimate ``d_hat`` per axis (its 0.1 s mean) against the true ``d``
  (dashed black).

The code follows the pattern of the run figures (:mod:`.plotting`): the data are the
Results already computed; this module only draws them, in a fixed layout in inches.
"""
from pathlib import Path

import numpy as np

from . import plotting as pl
from .style import FONT, run_color, run_label

TITLE_BAND = 0.42            # in: two title lines
KEY_ROW = 0.16               # in per row of the run key


def _places(results):
    vehicle = results[0].run.vehicle
    if vehicle == "2d":
        places = {"x": (0, 0), "y": (0, 1), "path": (1, 0), "error": (1, 1)}
    else:
        places = {"x": (0, 0), "y": (0, 1), "z": (1, 0), "error": (1, 1),
                  "top": (2, 0), "side": (2, 1)}
        if any(pl.shows_disturbance(r.run) for r in results):
            places.update({"dx": (3, 0), "dy": (3, 1), "dz": (4, 0), "d_error": (4, 1)})
    return places


_WORDS = (("theta0", "θ₀"), ("2 pi", "2π"), ("pi/3", "π/3"), ("omega_d", "ω_d"),
          ("tau_d", "τ_d"), ("sqrt(2)", "√2"), ("yaw_d", "ψ_d"))


def title(results):
    from .experiments import QUESTIONS
    run = results[0].run
    text = QUESTIONS[run.vehicle][run.question][0].split(" ", 1)[1]
    for word, symbol in _WORDS:
        text = text.replace(word, symbol)
    import textwrap
    head = f"Part {pl.PART[run.vehicle]}-{run.question}, the {len(results)} runs compared: "
    return "\n".join(textwrap.wrap(head + text, pl.TITLE_CHARACTERS)[:2])


def compare_figure(results):
    """The comparison figure of one question's Results (not saved)."""
    pl._apply_fonts()
    places = _places(results)
    rows = 1 + max(r for r, _ in places.values())
    labels = [run_label(r.run) for r in results]
    key_labels = labels + ["desired (dashed)"]
    key_rows = pl.legend_rows(key_labels, pl.FIG_WIDTH - 0.3)
    top = TITLE_BAND + key_rows * KEY_ROW - 0.12     # the first row's legend band is free
    height = top + rows * pl.ROW + pl.BOTTOM
    fig = pl._new_figure(pl.FIG_WIDTH, height)
    fig.set_dpi(pl.DPI)
    axes = {}
    for name, (row, col) in places.items():
        rect = pl._rect(rows, row, col, top=top)
        if name in ("path", "top", "side"):
            xlabel, ylabel = {"path": ("x", "y"), "top": ("x", "y"), "side": ("x", "z")}[name]
            ax = fig.add_axes(rect, xlabel=pl.LABELS[xlabel], ylabel=pl.LABELS[ylabel])
            pl._fixed_labels(ax, rect, fig)
            ax.grid(True, alpha=0.3)
            ax.set_aspect("equal", adjustable="datalim")
        else:
            ylabel = {"error": pl.LABELS["error"], "d_error": r"$|\hat d - d|$ (m/s²)"}.get(
                name, pl.LABELS.get(name) or r"$\hat d_%s$, $d_%s$ (m/s²)" % (name[1], name[1]))
            ax = pl.time_axes(fig, rect, ylabel)
        axes[name] = ax
    names = ("x", "y") if results[0].run.vehicle == "2d" else ("x", "y", "z")
    same_reference = all(r.log.ref.p.shape == results[0].log.ref.p.shape
                         and np.array_equal(r.log.ref.p, results[0].log.ref.p) for r in results)
    handles = []
    for k, (result, label) in enumerate(zip(results, labels)):
        log, color = result.log, run_color(k)
        desired = dict(pl.DESIRED, color="black" if same_reference else color,
                       linewidth=0.9 if same_reference else 0.8)
        draw_desired = not same_reference or k == 0
        [line] = axes[names[0]].plot(log.t, log.p[:, 0], color=color, linewidth=1.0, label=label)
        handles.append(line)
        for i, name in enumerate(names):
            if i:
                axes[name].plot(log.t, log.p[:, i], color=color, linewidth=1.0)
            if draw_desired:
                axes[name].plot(log.t, log.ref.p[:, i], **desired)
        axes["error"].plot(log.t, np.linalg.norm(log.p - log.ref.p, axis=1), color=color,
                           linewidth=1.0)
        for name, (a, b) in (("path", (0, 1)), ("top", (0, 1)), ("side", (0, 2))):
            if name in axes:
                axes[name].plot(log.p[:, a], log.p[:, b], color=color, linewidth=1.0)
                if draw_desired:
                    if np.ptp(log.ref.p, axis=0).max() == 0:
                        axes[name].plot(log.ref.p[0, a], log.ref.p[0, b], "x", color="black",
                                        markersize=6, mew=1.3)
                    else:
                        axes[name].plot(log.ref.p[:, a], log.ref.p[:, b], **desired)
        if "dx" in axes and log.d_hat is not None:
            d = np.zeros((len(log.t), 3)) if log.d is None else log.d
            window = pl._window(log.t)
            for i, name in enumerate("xyz"):
                axes[f"d{name}"].plot(log.t, pl.moving_mean(log.d_hat[:, i], window),
                                      color=color, linewidth=1.0)
                axes[f"d{name}"].plot(log.t, d[:, i], zorder=3, **dict(pl.DESIRED, linewidth=1.0))
            axes["d_error"].plot(log.t, pl.moving_mean(np.linalg.norm(log.d_hat - d, axis=1),
                                                       window), color=color, linewidth=1.0)
    from matplotlib.lines import Line2D
    handles.append(Line2D([], [], **pl.DESIRED))
    ncol = pl._columns(key_labels, pl.FIG_WIDTH - 0.3)
    fig.legend(handles, key_labels, loc="upper left", ncol=ncol, frameon=False,
               bbox_to_anchor=(pl.LEFT / pl.FIG_WIDTH - 0.05, 1 - TITLE_BAND / height),
               fontsize=pl.LEGEND_FONT, handlelength=1.8, columnspacing=1.0,
               handletextpad=0.6, labelspacing=0.25, borderaxespad=0.0, borderpad=0.0)
    for name, ax in axes.items():
        notes = {"error": "tracking error", "d_error": r"estimate error $|\hat d - d|$",
                 "top": "path, seen from above", "side": "path, seen from the side",
                 "path": "path"}
        if name in notes:
            ax.text(0.0, 1.02, notes[name], transform=ax.transAxes, fontsize=FONT["legend"],
                    va="bottom", ha="left")
        elif name.startswith("d"):
            ax.text(0.0, 1.02, r"estimate $\hat d_%s$ (0.1 s mean), true $d_%s$ dashed"
                    % (name[1], name[1]), transform=ax.transAxes, fontsize=FONT["legend"],
                    va="bottom", ha="left")
        else:
            ax.text(0.0, 1.02, f"position ${name}$", transform=ax.transAxes,
                    fontsize=FONT["legend"], va="bottom", ha="left")
        ax.relim()
        ax.autoscale_view()
    fig.suptitle(title(results), y=1 - 0.05 / height, va="top", fontsize=FONT["title"],
                 fontweight="bold")
    return fig


def compare_path(results, directory=pl.FIGURE_DIR):
    run = results[0].run
    return Path(directory) / f"{run.vehicle}_q{run.question}_compare.png"


def plot(results, directory=pl.FIGURE_DIR, output=pl.Output()):
    """Draw and save the comparison figure; return the path of its first format."""
    return pl.save(compare_figure(results), compare_path(results, directory), close=True,
                   output=output)
