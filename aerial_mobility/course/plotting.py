"""The assignment's figure panels, saved under ``figures/``: one figure per run, ready to paste.

Every figure has a title in words (:func:`figure_title`: part and question,
controller, trajectory, the parameters that differ), units on every axis, the
desired quantities dashed in black (each on the panel of its own axis, so that
the dashed lines of a [1, 1] setpoint do not hide each other), and legends
above the panels, outside the data.

2D: x and y (with rise time and overshoot marked on setpoints), the x-y path,
velocity, rotor forces, theta with the reference's attitude, omega, and the
position error. 3D: x, y and z, velocity, rotor forces, the 3D path,
roll/pitch/yaw with the desired yaw, body rates, and for question 3 (B-3) the
disturbance d against its estimate d_hat per axis.

Speed (issue 18): each kind of figure (2D; 3D; 3D with the B-3 row) has a fixed
layout in inches (no layout engine), is drawn once per save, and is reused for every
run of that kind in a process (:class:`_Template`); text is rendered once per
process; :class:`Drawer` draws a question's figures in worker processes while the
next run simulates. ``benchmarks/bench_figures.py`` measures the cost.

Figures are always written to a file; a window opens only when asked and a
display exists, so headless runs never block.

Why one file of about 1,200 lines (over the project's ~600): it is the one place of the
figures' shared math (RULES: "plotting ... lives in one place"), and its parts share one
look (palette, fonts, the 6.5 in layout in inches, titles in words), one text cache
and fixed-layout templates: the per-run figures, the comparison figure of each
question and the sweep heat map must read alike, so they are drawn with the same private
helpers. ``tests/test_architecture.py`` places every module of the package in a layer and
has no place for a second plotting module; the sections below (the look, titles, layout,
panels, figures, comparisons, sweeps) are the seams along which it would split.
"""
import functools
import math
import os
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import matplotlib.colors
import numpy as np

from .. import math_utils as mu
from .files import atomic_path
from .runs import DEFAULT_TOTAL_TIME, GAIN_NAMES, run_label

FIGURE_DIR = Path("figures")

# ------------------------------------------------------------------- the look
# What a reader must find the same everywhere (issue 27): the column width and the
# smallest font the figures are drawn for, a colour-blind-safe palette (the run colours of
# the comparison figures are those of the meshcat key), the gains' symbols.
COLUMN = 6.5            # in: the text column a figure is pasted into (drawn at this width)
MIN_POINTS = 7.0        # pt: no text smaller once the figure is scaled to the column
FONT = {"title": 8.5, "label": 8.0, "tick": 7.5, "legend": 7.5, "footer": 7.5}   # pt

# Okabe & Ito's colour-blind-safe palette (Color Universal Design) without its yellow (too
# light on white): blue, vermillion, bluish green, orange, reddish purple, sky blue, black;
# then Paul Tol's wine, olive and indigo for the questions of nine and ten runs (B-3).
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#E69F00", "#CC79A7", "#56B4E9", "#000000",
           "#882255", "#999933", "#332288")
AXIS_COLORS = PALETTE[:3]                 # x, y, z
ROTOR_COLORS = PALETTE[:4]                # u1 ... u4 (also told apart by dashes)
ROTOR_DASHES = ("-", (0, (4, 1.5)), (0, (1.5, 1)), (0, (6, 1.5, 1.5, 1.5)))
MARK_COLOR = "#D55E00"                    # overshoot marks, divergence footer

#: The gains as mathtext symbols.
SYMBOLS = {"K_P": "$K_P$", "K_D": "$K_D$", "K_Ptau": r"$K_{P\tau}$", "K_Dtau": r"$K_{D\tau}$",
           "K_I": "$K_I$"}


def run_color(i):
    """The colour of the ``i``-th run of a question: its lines in the comparison figure
    and its vehicle, trail and key swatch in meshcat."""
    return PALETTE[i % len(PALETTE)]


def run_color_int(i):
    """:func:`run_color` as meshcat's integer ``0xRRGGBB``."""
    return int(run_color(i)[1:], 16)

DPI = 150                    # PNG pixels per inch: 975 px across the 6.5 in column
PNG_LEVEL = 1                # zlib level: the fastest; files about 10 % larger than at 6
DESIRED = dict(color="black", linestyle=(0, (5, 3)), linewidth=1.1)    # every desired quantity
REFERENCE = dict(color="#777777", linestyle=(0, (1, 1.5)), linewidth=1.1)  # a reference's own
DASHES = ((0, (5, 3)), (0, (2, 2)), (0, (7, 2, 1, 2)))                  # per axis, where they share a panel
PART = {"2d": "A", "3d": "B"}
CONTROLLER_WORDS = {"cascaded": "cascaded control", "lqr": "LQR", "integral":
                    "integral adaptive control", "l1": "L1 adaptive control"}


def display_available():
    """True when a GUI window can be opened (an X11/Wayland display, or macOS/Windows)."""
    if os.name == "nt" or os.uname().sysname == "Darwin":
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def use_backend(show):
    """Pick a GUI backend only when showing is asked for and possible, else Agg."""
    if not (show and display_available()):
        matplotlib.use("Agg")


def _pyplot():
    import matplotlib.pyplot as plt   # imported late: the backend is chosen first
    return plt


# ------------------------------------------------------------------- titles
def _num(value):
    return f"{value:g}"


def _vector(values):
    return "[" + ", ".join(_num(float(v)) for v in values) + "]"


def _angle(value):
    """An angle as a student writes it: 'pi/3' where it is one, else '0.5 rad'."""
    for k in (1, 2, 3, 4, 6, 8, 12):
        for sign in (1, -1):
            if abs(value - sign * math.pi / k) < 1e-3:
                return ("-" if sign < 0 else "") + (r"\pi" if k == 1 else rf"\pi/{k}")
    return f"{value:g}" + r"\,\mathrm{rad}"


def _seconds(value):
    """A horizon as the assignment writes it: '2 pi s', else '2 s' (3 significant digits)."""
    for k in (1, 2, 3, 4):
        if math.isclose(value, k * math.pi, rel_tol=1e-4):
            return f"{k if k > 1 else ''}π s"
    return f"{value:.3g} s"


def _trajectory_words(run):
    params = run.params
    if "setpoint" in params:
        return f"setpoint {_vector(params['setpoint'])}"
    task = params.get("task")
    if task == "setpoint":
        return f"setpoint {_vector(run.trajectory.step_target)}"
    if task == "spiral":
        return "spiral"
    reference = params.get("reference")
    if reference == "full":
        return "figure-8 with $p_d$, $v_d$, $a_d$"
    if isinstance(reference, str) and reference.startswith("without"):
        return "figure-8 " + " ".join(f"${w}$" if "_" in w else w for w in reference.split())
    if reference == "poly":
        return "rest-to-rest polynomial [0, 0] to [1, 0]"
    if reference == "naive":
        return "naive reference $p_d = [t/T, 0]$"
    return None


def _parameter_words(run, omit=()):
    """The parameters of ``run.params`` in words, in the order they are stored."""
    words = []
    for key, value in run.params.items():
        if (key in ("controller", "setpoint", "task", "reference", "total_time")
                or key in GAIN_NAMES):
            continue          # in the controller / trajectory words, or part of 'gains'
        if key == "gains":
            shown = [f"{SYMBOLS[name]}={_num(g)}" for name, g in zip(GAIN_NAMES, value)
                     if name not in omit]
            if shown:
                words.append("gains " + " ".join(shown))
        elif key == "feedforward":
            words.append(r"flatness feed-forward $\omega_d$, $\tau_d$" if value == "flat"
                         else r"$\omega_d = \tau_d = 0$")
        elif key == "T":
            words.append(f"T = {_seconds(value)}")
        elif key == "yaw":
            words.append(r"$\psi_d = 0$" if value == "zero" else
                         r"$\psi_d = (t/T)\,\pi/3$")
        elif key == "theta0":
            if value:
                words.append(r"$\theta_0 = " + _angle(value) + "$")
        elif key in ("Q", "R"):
            words.append(f"{key} = diag{_vector(value)}")
        elif key == "disturbance":
            words.append({"constant": "constant disturbance d = [0.5, 0.5, 1] m/s²",
                          "time": "disturbance d = [0.5, sin t, cos(√2 t)] m/s²",
                          "none": "no disturbance"}.get(value, f"disturbance {value}"))
        elif key == "K_I":
            if "K_I" not in omit:
                words.append(f"$K_I$ = {_num(value)} 1/s³")
        elif key == "A_s":
            words.append(f"$A_s$ = {_num(value)} I")
        elif key == "lpf_alpha":
            words.append(rf"low-pass $\alpha$ = {_num(value)}")
        elif key not in omit:
            words.append(f"{key} = {_vector(value) if isinstance(value, (list, tuple)) else value}")
    if "T" not in run.params and not math.isclose(run.total_time, DEFAULT_TOTAL_TIME[run.vehicle],
                                                  rel_tol=1e-6):
        words.append(f"$T$ = {_seconds(run.total_time)}")
    return words


def _title_parts(run, omit=()):
    """``('Part A-2, cascaded control:', ['setpoint [1, 1]', 'gains K_P=6 ...'])``."""
    words = [w for w in [_trajectory_words(run)] + _parameter_words(run, omit) if w]
    return (f"Part {PART[run.vehicle]}-{run.question}, "
            f"{CONTROLLER_WORDS.get(run.controller, run.controller)}:", words)


def figure_title(run, omit=()):
    """The title of a run's figure in words, from the Run's fields.

    ``'Part A-2, cascaded control: setpoint [1, 1], gains K_P=6 K_D=4 K_Ptau=150 K_Dtau=25'``.
    Parameters named in ``omit`` (the swept gains of a heat map) are left out.
    """
    head, words = _title_parts(run, omit)
    return head + " " + ", ".join(words)


def _metrics_line(result):
    m = result.metrics
    if m is None or m.get("energy") is None:
        return ""
    axes = [a for a in m["rmse"] if a != "combined"]
    text = ("RMSE " + ", ".join(f"{a} {m['rmse'][a]:.4f}" for a in axes)
            + f" m (combined {m['rmse']['combined']:.4f} m); energy {m['energy']:.4f} N²")
    if m.get("saturation"):
        text += f"; saturated {100 * m['saturation']:.1f} % of steps"
    return text


# ------------------------------------------------------------------- layout
# A fixed layout, in inches, the same for every figure of a kind: computed once, never
# by a layout engine at draw time (constrained layout was most of a figure's time).
# Figures are drawn at the width of a text column (COLUMN = 6.5 in) with fonts of
# at least MIN_POINTS there: pasted at that width, nothing needs scaling.
FIG_WIDTH = COLUMN                 # in
LEFT, RIGHT, TOP, BOTTOM = 0.70, 0.12, 0.52, 0.3   # in: y labels (d-hat's accent); title; footer
COL_GAP = 0.68                     # in between the two columns: the right panel's y label
LEGEND_BAND, PANEL, TICK_BAND = 0.36, 0.92, 0.34  # in per row: legend, axes, x ticks + label
ROW = LEGEND_BAND + PANEL + TICK_BAND
COLUMNS = 2
PANEL_WIDTH = (FIG_WIDTH - LEFT - RIGHT - (COLUMNS - 1) * COL_GAP) / COLUMNS
LEGEND_FONT = FONT["legend"]       # pt: legends are sized from it
MEAN_WINDOW = 0.1                  # s: the moving mean drawn over noisy rotor forces and d_hat
OVERSHOOT_MARKED = 2.0             # %: a smaller peak is noise on a settled response: not marked
PATH_ZOOM = 0.9                    # the 3D path box's zoom in its panel (0.8 where squat)
PATH_SHIFT = 0.32                  # in: the 3D path panel reaches into the column gap
TITLE_CHARACTERS = 96              # a title line (bold, FONT["title"]) fits the figure's width
TITLE_WIDTH = FIG_WIDTH - 0.2      # in: and so does its measured width (wide letters)

#: The axis labels (mathtext symbols, units in parentheses).
LABELS = {"time": "time (s)", "x": "$x$ (m)", "y": "$y$ (m)", "z": "$z$ (m)",
          "v": "velocity (m/s)", "u": "rotor force (N)", "theta": r"$\theta$ (rad)",
          "omega": r"$\omega$ (rad/s)", "error": r"$|p - p_d|$ (m)",
          "attitude": "attitude (rad)", "yaw": r"yaw $\psi$ (rad)",
          "rate": r"$\omega$ (rad/s)", "d": r"$d$, $\hat d$ (m/s²)",
          "d_error": r"$\hat d - d$ (m/s²)"}


def _height(rows):
    return TOP + rows * ROW + BOTTOM


def _rect(rows, row, col, rowspan=1, colspan=1, legend=True, top=TOP):
    """``[x0, y0, w, h]`` (figure fractions) of a panel; ``legend=False`` also gives it
    the legend band above and the tick band below (the 3D path)."""
    height = top + rows * ROW + BOTTOM
    upper = top + row * ROW + (LEGEND_BAND if legend else 0.0)
    bottom = top + (row + rowspan) * ROW - (TICK_BAND if legend else 0.0)
    x0 = LEFT + col * (PANEL_WIDTH + COL_GAP)
    width = colspan * PANEL_WIDTH + (colspan - 1) * COL_GAP
    return [x0 / FIG_WIDTH, 1 - bottom / height, width / FIG_WIDTH, (bottom - upper) / height]


_MATH_WORDS = {r"\theta": "θ", r"\omega": "ω", r"\tau": "τ", r"\psi": "ψ", r"\hat": "",
               r"\pi": "π", r"\times": "×", r"\,": " "}


def plain(text):
    """``text`` with its mathtext markup removed (what a reader sees): for widths."""
    for word, char in _MATH_WORDS.items():
        text = text.replace(word, char)
    return "".join(c for c in text if c not in "${}_^\\")


@functools.lru_cache(maxsize=None)
def _text_width(text, points=LEGEND_FONT, weight="normal"):
    """Width (in) of ``text`` (mathtext markup dropped) in the font of ``points`` and
    ``weight`` (the legend font unless told), measured with the font itself."""
    from matplotlib.font_manager import FontProperties, findfont, get_font
    font = get_font(findfont(FontProperties(weight=weight)))
    font.set_size(points, 72)
    font.set_text(plain(text), 0.0)
    return font.get_width_height()[0] / 64 / 72


def _too_long(line):
    """Whether a comparison figure's title line (words, few symbols) is over
    :data:`TITLE_CHARACTERS` as a reader sees them or over the figure's width in the bold
    title font (a line of wide letters is, under 96 characters)."""
    return (len(plain(line)) > TITLE_CHARACTERS
            or _text_width(line, FONT["title"], "bold") > TITLE_WIDTH)


def _break_lines(head, pieces, too_long):
    """``head`` and then ``pieces`` joined by spaces, a new line before each piece that
    would make its line ``too_long`` (never one right after ``head``)."""
    lines, line = [], head
    for piece in pieces:
        if too_long(f"{line} {piece}") and line != head:
            lines.append(line)
            line = piece
        else:
            line = f"{line} {piece}"
    return "\n".join(lines + [line])


def _columns(labels, width):
    """The most legend columns (fewest rows) whose width fits ``width`` (in).

    A legend fills its columns top to bottom, the first ``n % ncol`` columns one entry
    longer (matplotlib's rule); a column is as wide as its longest entry (handle 1.8 em,
    pad 0.6 em, the text), columns 1 em apart."""
    em = LEGEND_FONT / 72
    entry = [2.8 * em + 1.12 * _text_width(s) for s in labels]
    for ncol in range(len(labels), 1, -1):
        rows, long = divmod(len(labels), ncol)
        sizes = [rows + 1] * long + [rows] * (ncol - long)
        starts = np.cumsum([0] + sizes)
        columns = [entry[a:b] for a, b in zip(starts[:-1], starts[1:])]
        if sum(max(c) for c in columns) + (ncol - 1) * em + 0.4 * em <= width:
            return ncol
    return 1


def legend_rows(labels, width):
    """How many rows a legend of ``labels`` takes in ``width`` inches."""
    return math.ceil(len(labels) / _columns(labels, width)) if labels else 0


# ------------------------------------------------------------------ panels
def _legend(ax, room=None):
    """The legend above the panel, outside the data, as many columns as fit its width."""
    handles, labels = ax.get_legend_handles_labels()
    room = _legend_room(ax) if room is None else room
    ax.legend(handles, labels, loc="lower left", bbox_to_anchor=(0.0, 1.0),
              ncol=_columns(labels, room), fontsize=LEGEND_FONT, frameon=False,
              borderaxespad=0.15, handlelength=1.8, columnspacing=1.0, handletextpad=0.6,
              labelspacing=0.25, borderpad=0.2)


def _legend_room(ax):
    """Inches from the panel's left edge to the next panel's legend (or the figure's edge)."""
    fig_width = ax.figure.get_size_inches()[0]
    left = ax.get_position().x0 * fig_width
    if left + PANEL_WIDTH + COL_GAP < fig_width - RIGHT:     # short of the next legend
        return PANEL_WIDTH + COL_GAP - 0.04
    return fig_width - left - 0.12


def moving_mean(y, n):
    """Centred mean over ``2 (n // 2) + 1`` samples along the first axis; near the ends
    the window shrinks symmetrically, so the first and last samples are the samples
    themselves (d_hat(0) = 0 stays 0; a rotor saturated at t = 0 shows)."""
    y = np.asarray(y, dtype=float)
    c = np.concatenate([np.zeros((1,) + y.shape[1:]), np.cumsum(y, axis=0)])
    k = np.arange(len(y))
    half = np.minimum(np.minimum(k, len(y) - 1 - k), n // 2)
    lo, hi = k - half, k + half + 1
    return (c[hi] - c[lo]) / (hi - lo).reshape((-1,) + (1,) * (y.ndim - 1))


def _window(t):
    dt = t[1] - t[0] if len(t) > 1 else 0.01
    return max(1, int(round(MEAN_WINDOW / dt)))


def _noisy(ax, t, y, color, label, **style):
    """A noisy signal: the raw samples faint, their moving mean solid (labelled)."""
    ax.plot(t, y, color=color, linewidth=0.5, alpha=0.3)
    ax.plot(t, moving_mean(y, _window(t)), color=color, linewidth=1.1, label=label, **style)


def _step_marks(ax, t, y, target, y0, rise, over, color):
    """Shade the 10 %-90 % rise and mark the peak with its overshoot (metrics from the run).

    The peak is marked only where the response passes the target by more than
    :data:`OVERSHOOT_MARKED` percent: smaller peaks are noise on a settled response."""
    step = target - y0
    if rise is not None:
        t10 = t[np.flatnonzero((y - y0) / step >= 0.1)[0]]
        ax.axvspan(t10, t10 + rise, color=color, alpha=0.15, lw=0,
                   label=f"rise time {rise:.2f} s")
    if over is None:
        return
    if over > OVERSHOOT_MARKED:
        k = int(np.argmax(np.sign(step) * (y - target)))
        ax.plot(t[k], y[k], "v" if step < 0 else "^", color="black", markersize=5,
                label=f"max overshoot {over:.1f} %")
    else:
        text = ("no overshoot" if over == 0 else
                f"overshoot {over:.1f} % (< {OVERSHOOT_MARKED:g} %)")
        ax.plot([], [], " ", label=text)


def _position_panel(ax, result, ref, i, name):
    run, log = result.run, result.log
    ax.plot(log.t, log.p[:, i], color=AXIS_COLORS[i], label=f"${name}$")
    ax.plot(log.t, ref.p[:, i], label=f"${name}_d$, desired", **DESIRED)
    target = getattr(run.trajectory, "step_target", None)
    if target is not None and result.metrics and len(log.t):
        _step_marks(ax, log.t, log.p[:, i], target[i], log.p[0, i],
                    result.metrics["rise_time"].get(name), result.metrics["overshoot_pct"].get(name),
                    AXIS_COLORS[i])
    _legend(ax)


def _vector_panel(ax, t, values, names, desired=None, note=None):
    for i, name in enumerate(names):
        ax.plot(t, values[:, i], color=AXIS_COLORS[i], label=name)
    if desired is not None and np.any(desired != 0):
        for i, name in enumerate(names):
            ax.plot(t, desired[:, i], color=AXIS_COLORS[i], linestyle=DASHES[0],
                    linewidth=1.0, alpha=0.9)
        ax.plot([], [], label="dashed: desired", **DESIRED)
        if note:
            ax.plot([], [], " ", label=note)
    _legend(ax)


def fitted_limits(values, marks=(), margin=0.06):
    """``(low, high)`` that fit ``values`` (with a margin), and the ``marks`` inside it."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    low, high = (float(values.min()), float(values.max())) if values.size else (0.0, 1.0)
    span = max(high - low, 1e-3 * max(abs(high), abs(low), 1e-3))
    low, high = low - margin * span, high + margin * span
    return (low, high), [m for m in marks if low <= m <= high]


def _rotor_panel(ax, log, limits):
    """Each rotor's force as its 0.1 s mean (raw samples faint: with noise and adaptive
    control they would merge into one band); the axis fits the forces and marks the
    rotor limits that lie in its range."""
    for i in range(log.u.shape[1]):
        _noisy(ax, log.t, log.u[:, i], ROTOR_COLORS[i], f"$u_{i + 1}$",
               linestyle=ROTOR_DASHES[i])
    ax.plot([], [], color="gray", linewidth=0.5, alpha=0.5, label="raw")
    (low, high), shown = fitted_limits(log.u, limits)
    for k, limit in enumerate(shown):
        ax.axhline(limit, color="black", linestyle=":", linewidth=0.9,
                   label="rotor limit" if k == 0 else None)
    ax.set_ylim(low, high)
    ax.set_autoscaley_on(False)
    _legend(ax)


def _reference_theta(ref, g):
    """The reference's flatness attitude ``theta = -atan2(a_x, a_y + g)`` (None in a release
    whose A-5 stub is not done yet)."""
    from ..trajectories import flatness_2d
    zero = np.zeros_like(ref.a)
    try:
        theta, _, _ = flatness_2d(ref.a, zero if ref.j is None else ref.j,
                                  zero if ref.s is None else ref.s, g)
    except NotImplementedError:
        return None
    return np.asarray(theta)


def _theta_panels(ax_theta, ax_omega, result, ref, dropped):
    from .. import Quadrotor_2D
    log = result.log
    ax_theta.plot(log.t, log.attitude, color=PALETTE[4], label=r"$\theta$ (flown)")
    commanded = commanded_attitude(result.run, log)
    if commanded is not None:
        ax_theta.plot(log.t, commanded, label=r"$\theta_d$ (commanded)", **DESIRED)
    theta_ref = _reference_theta(ref, Quadrotor_2D().g)
    if theta_ref is not None:
        label = (r"$\theta$ of the reference (its $a_d$ not fed)" if "a" in dropped
                 else r"$\theta$ of the reference")
        ax_theta.plot(log.t, theta_ref, label=label, **REFERENCE)
    _legend(ax_theta)
    ax_omega.plot(log.t, log.omega, color=PALETTE[4], label=r"$\omega$")
    omega_d = np.broadcast_to(log.ref.omega_d, log.t.shape)
    if np.any(omega_d != 0):
        ax_omega.plot(log.t, omega_d, label=r"$\omega_d$ (flatness feed-forward)", **DESIRED)
    _legend(ax_omega)


def _attitude_panels(ax_att, result):
    """Roll and pitch flown (solid) against those of the commanded R_d (dashed); yaw
    against yaw_d (dashed)."""
    log = result.log
    commanded = commanded_attitude(result.run, log)
    for i, name in enumerate(("roll", "pitch")):
        ax_att.plot(log.t, log.attitude[:, i], color=AXIS_COLORS[i], label=name)
        if commanded is not None:
            ax_att.plot(log.t, commanded[:, i], color=AXIS_COLORS[i], linestyle=DASHES[0],
                        linewidth=1.0)
    ax_att.plot(log.t, log.attitude[:, 2], color=AXIS_COLORS[2], label="yaw")
    ax_att.plot(log.t, np.broadcast_to(log.ref.yaw, log.t.shape), color=AXIS_COLORS[2],
                linestyle=DASHES[0], linewidth=1.0)
    ax_att.plot([], [], label=r"dashed: commanded ($R_d$, $\psi_d$)", **DESIRED)
    _legend(ax_att)


def commanded_attitude(run, log):
    """The attitude the cascade's outer loop commanded at each sample, from the logged
    state and reference: 2D ``theta_d = -atan2(f_d,x, f_d,y)``, 3D roll, pitch and yaw of
    ``R_d = R_AE R_EB`` (N, 3) (SPEC section 3; ``f_d`` reduced by the ``d_hat`` the adaptive
    law used). None for LQR, which commands no attitude, or an empty log."""
    from .. import Quadrotor, Quadrotor_2D
    from .runs import make_robot
    if run.controller == "lqr" or not len(log.t):
        return None
    robot = make_robot(run)
    ref = log.ref
    e_p, e_v = log.p - ref.p, log.v - ref.v
    if isinstance(robot, Quadrotor_2D):
        f_d = np.array([0.0, robot.g]) + ref.a - robot.K_P * e_p - robot.K_D * e_v
        return -np.arctan2(f_d[:, 0], f_d[:, 1])
    assert isinstance(robot, Quadrotor)
    f_d = np.array([0.0, 0.0, robot.g]) + ref.a - robot.K_P * e_p - robot.K_D * e_v
    if run.controller in ("integral", "l1") and log.d_hat is not None:
        used = np.concatenate([log.d_hat[1:], log.d_hat[-1:]])    # updated, then used
        f_d = f_d - used
    # numpy only (math_utils), not scipy's Rotation: importing scipy.spatial took 0.4 s
    # in every figure worker
    yaw = np.broadcast_to(np.asarray(ref.yaw, dtype=float), log.t.shape)
    z_d = f_d / np.linalg.norm(f_d, axis=1, keepdims=True)
    R_AE = mu.rot_z(yaw)
    z_E = np.einsum("nji,nj->ni", R_AE, z_d)                   # R_AE^T z_d
    n = mu.cross(np.broadcast_to([0.0, 0.0, 1.0], z_E.shape), z_E)
    norm_n = np.linalg.norm(n, axis=1, keepdims=True)
    rho = np.arctan2(norm_n[:, 0], z_E[:, 2])
    axis = np.divide(n, norm_n, out=np.zeros_like(n), where=norm_n > 1e-12)
    return mu.R_to_euler_rpy(R_AE @ mu.axis_angle_to_R(axis, rho))    # R_d = R_AE R_EB


def _desired_path(ax, p_d, label="desired"):
    """The desired path dashed; a setpoint (a constant reference) as a cross."""
    if np.ptp(p_d, axis=0).max() == 0:
        ax.plot(*[[v] for v in p_d[0]], "x", color="black", markersize=7, mew=1.5,
                label="setpoint (desired)")
    else:
        ax.plot(*p_d.T, label=label, **DESIRED)


def _path_2d(ax, log):
    ax.plot(log.p[:, 0], log.p[:, 1], color=PALETTE[0], label="flown")
    _desired_path(ax, log.ref.p)
    ax.plot(*log.p[0], "o", color="black", markerfacecolor="white", markersize=5,
            label="start")
    ax.plot(*log.p[-1], "s", color="black", markersize=4, label="end")
    _legend(ax)


def _path_3d(ax, log):
    p, p_d = log.p, log.ref.p
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color=PALETTE[0], label="flown")
    _desired_path(ax, p_d)
    ax.plot(*[[v] for v in p[0]], "o", color="black", markerfacecolor="white", markersize=5,
            label="start")
    ax.plot(*[[v] for v in p[-1]], "s", color="black", markersize=4, label="end")
    both = np.concatenate([p, p_d])
    low, high = both.min(axis=0), both.max(axis=0)
    span = np.maximum(high - low, 0.3 * (high - low).max() + 1e-9)
    centre = (low + high) / 2
    for setter, c, s in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, span):
        setter(c - 0.55 * s, c + 0.55 * s)
    # A tall box (the spiral) is limited by the panel's height; a squat one (a setpoint's
    # cube) by its width, where the z label, right of the box, would leave the figure.
    ax.set_box_aspect(span, zoom=PATH_ZOOM if span[2] >= 1.5 * span[:2].max() else 0.8)
    handles, labels = ax.get_legend_handles_labels()
    ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 1.0),
              ncol=_columns(labels, PANEL_WIDTH),
              fontsize=LEGEND_FONT, frameon=False, borderaxespad=0.0, columnspacing=1.0,
              handlelength=1.8)


def _error_panel(ax, log, axes):
    """The tracking error: its norm in black, each axis's error faint in its colour."""
    e = log.p - log.ref.p
    for i, name in enumerate(axes):
        ax.plot(log.t, np.abs(e[:, i]), color=AXIS_COLORS[i], linewidth=0.8, alpha=0.8,
                label=f"$|{name} - {name}_d|$")
    ax.plot(log.t, np.linalg.norm(e, axis=1), color="black", linewidth=1.2, label="$|p - p_d|$")
    _legend(ax)


def _disturbance_panels(ax_d, ax_err, log):
    """d_hat per axis (its 0.1 s mean; raw faint) under the true d, dashed on top; and
    the estimate's error d_hat - d."""
    d = np.zeros((len(log.t), 3)) if log.d is None else log.d     # the d the run applied
    for i, name in enumerate("xyz"):
        _noisy(ax_d, log.t, log.d_hat[:, i], AXIS_COLORS[i], r"$\hat d_%s$" % name)
        ax_d.plot(log.t, d[:, i], color=AXIS_COLORS[i], zorder=3,
                  linestyle=DESIRED["linestyle"], linewidth=1.3)
        ax_err.plot(log.t, moving_mean(log.d_hat[:, i] - d[:, i], _window(log.t)),
                    color=AXIS_COLORS[i], linewidth=1.1, label=r"$\hat d_%s - d_%s$" % (name, name))
    ax_d.plot([], [], label="dashed: true $d$", **DESIRED)
    ax_d.plot([], [], color="gray", linewidth=0.5, alpha=0.5, label="raw")
    _legend(ax_d)
    ax_err.axhline(0.0, color="black", linewidth=0.6)
    _legend(ax_err)


def _figure_reference(run, log):
    """The reference the figure shows: the full one, also where the run's controller was
    given it without some terms (A-4 without a_d / v_d: the dropped terms still exist)."""
    from ..trajectories import WithoutTerms
    if isinstance(run.trajectory, WithoutTerms) and len(log.t):
        return run.trajectory.trajectory.update(log.t), run.trajectory.terms
    return log.ref, ()


# ------------------------------------------------------------------ figures
def shows_disturbance(run):
    """B-3 runs (adaptive control, or any run with a disturbance) get the d / d_hat panels."""
    return run.vehicle == "3d" and (run.controller in ("integral", "l1")
                                    or run.disturbance != "none")


_TEXT_IMAGES = {}                   # (text, font, antialiased, dpi) -> its rendered image


def _cached_draw_text(renderer, gc, x, y, s, prop, angle, ismath=False, mtext=None):
    """``RendererAgg.draw_text`` with each string rendered once per process and then
    blitted: tick labels, axis labels and legend entries repeat in every panel and every
    run, and shaping and rendering them was most of a figure's drawing time. This is the
    one-image text path of matplotlib <= 3.10; where it does not apply (TeX, another
    matplotlib) the stock method draws. Math text is matplotlib's own rendering, kept as
    an image where matplotlib (3.11) draws it glyph by glyph at every draw
    (:func:`_math_image`)."""
    from matplotlib.backends.backend_agg import RendererAgg, get_hinting_flag
    try:
        if ismath and not hasattr(RendererAgg, "_draw_text_glyphs_and_boxes"):
            raise TypeError("math text: <= 3.10 draws it as one image already")
        if ismath not in (False, True):
            raise TypeError("TeX")
        key = (s, hash(prop), gc.get_antialiased(), renderer.dpi, ismath)
        image = _TEXT_IMAGES.get(key)
        if image is None and ismath:
            image = _TEXT_IMAGES[key] = _math_image(renderer, gc, s, prop)
        elif image is None:
            font = renderer._prepare_font(prop)
            font.set_text(s, 0, flags=get_hinting_flag())
            font.draw_glyphs_to_bitmap(antialiased=gc.get_antialiased())
            offset = font.get_bitmap_offset()
            image = _TEXT_IMAGES[key] = (np.array(font.get_image()), font.get_descent() / 64,
                                         offset[0] / 64, offset[1] / 64)
        bitmap, descent, xo, yo = image
        rad = math.radians(angle)
        cos, sin = math.cos(rad), math.sin(rad)
        if ismath:      # (xo, yo): the origin from the image's bottom-left corner (y up)
            x, y = x - (xo * cos - yo * sin), y + (xo * sin + yo * cos) - 1
            xo = yo = 0.0
        renderer._renderer.draw_text_image(bitmap, round(x + xo + descent * sin),
                                           round(y + yo + descent * cos) + 1, angle, gc)
    except (AttributeError, TypeError, ValueError):
        RendererAgg.draw_text(renderer, gc, x, y, s, prop, angle, ismath, mtext)


MATH_MARGIN = 2                     # px of blank around a math text's image


def _math_image(renderer, gc, s, prop):
    """Math text ``s`` drawn once by matplotlib (its own parse, the one its layout uses)
    into a blank canvas of its size: (coverage bitmap, 0, x and y of the text's origin
    from the image's bottom-left corner, y up), the origin ``MATH_MARGIN`` px inside."""
    from matplotlib.backends.backend_agg import RendererAgg
    width, height, descent = renderer.get_text_width_height_descent(s, prop, ismath=True)
    m = MATH_MARGIN
    scratch = RendererAgg(math.ceil(width) + 2 * m, math.ceil(height) + 2 * m, renderer.dpi)
    scratch.mathtext_parser = renderer.mathtext_parser      # its cache holds the parse
    ink = scratch.new_gc()
    ink.set_foreground("black")
    ink.set_antialiased(gc.get_antialiased())
    baseline = scratch.height - m - descent
    RendererAgg.draw_mathtext(scratch, ink, m, baseline, s, prop, 0)
    ink.restore()
    coverage = np.array(np.asarray(scratch.buffer_rgba())[..., 3])
    return coverage, 0.0, m, scratch.height - baseline


_FONT_HEIGHTS = {}                  # (font, dpi) -> (ascent, descent, line gap) in pixels


def _font_height_metrics(renderer, prop):
    """The font's ascent, descent and line gap (px) that matplotlib >= 3.11 reads from
    the font's tables for every text it lays out, read once per font and size."""
    from matplotlib.font_manager import fontManager, get_font
    key = (hash(prop), renderer.dpi)
    if key not in _FONT_HEIGHTS:
        try:
            font = get_font(fontManager._find_fonts_by_props(prop))
            table = font.get_sfnt_table("OS/2") or {}
            scale = prop.get_size_in_points() * renderer.dpi / 72 / font.get_sfnt_table(
                "head")["unitsPerEm"]
            _FONT_HEIGHTS[key] = (table["sTypoAscender"] * scale,
                                  -table["sTypoDescender"] * scale,
                                  table["sTypoLineGap"] * scale)
        except (AttributeError, KeyError, TypeError):
            _FONT_HEIGHTS[key] = (None, None, None)      # matplotlib measures the font
    return _FONT_HEIGHTS[key]


def _new_figure(width, height, pyplot=False, layout=None):
    """A figure of ``width`` x ``height`` in; through pyplot only when it is to be shown,
    else on an Agg canvas of its own (no pyplot import) that renders text once."""
    if pyplot:
        return _pyplot().figure(figsize=(width, height), layout=layout)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    class Canvas(FigureCanvasAgg):
        def get_renderer(self, *args, **kwargs):
            renderer = super().get_renderer(*args, **kwargs)
            if "draw_text" not in vars(renderer):
                renderer.draw_text = functools.partial(_cached_draw_text, renderer)
                renderer._get_font_height_metrics = functools.partial(_font_height_metrics,
                                                                      renderer)
            return renderer

    fig = Figure(figsize=(width, height), layout=layout)
    Canvas(fig)
    return fig


#: Panel places per figure kind: name -> (row, column[, rowspan, colspan]); the y label.
PLACES = {
    "2d": {"x": (0, 0), "y": (0, 1), "v": (1, 0), "u": (1, 1), "theta": (2, 0),
           "omega": (2, 1), "path": (3, 0), "error": (3, 1)},
    "3d": {"x": (0, 0), "y": (0, 1), "z": (1, 0), "error": (1, 1), "v": (2, 0), "u": (2, 1),
           "attitude": (3, 0), "path": (3, 1, 2), "rate": (4, 0)},
}
PLACES["3d+d"] = {**PLACES["3d"], "d": (5, 0), "d_error": (5, 1)}
AXIS_LABELS = {**LABELS, "v": "velocity (m/s)", "path": None}


def _apply_fonts():
    """Every text of the figures at least :data:`~.style.MIN_POINTS` at the column width."""
    matplotlib.rcParams.update({
        "font.size": FONT["label"], "axes.labelsize": FONT["label"],
        "axes.titlesize": FONT["title"], "xtick.labelsize": FONT["tick"],
        "ytick.labelsize": FONT["tick"], "legend.fontsize": FONT["legend"],
        "figure.titlesize": FONT["title"], "mathtext.default": "it",
        "xtick.major.pad": 2.0, "ytick.major.pad": 2.0, "axes.labelpad": 2.0})


class _Template:
    """The panels of one kind of run figure (2D; 3D; 3D with the B-3 disturbance row), laid
    out once: axes, labels, grids and tick locators. :meth:`clear` removes one run's data
    so that the next run of a question is drawn into the same figure."""

    def __init__(self, kind, pyplot=False):
        from matplotlib.ticker import MaxNLocator
        _apply_fonts()
        self.kind = kind
        places = PLACES[kind]
        rows = 1 + max(place[0] for place in places.values())
        self.fig = fig = _new_figure(FIG_WIDTH, _height(rows), pyplot)
        fig.set_dpi(DPI)
        ax = {}
        for name, (row, col, *span) in places.items():
            rect = _rect(rows, row, col, *span)
            if name == "path" and kind != "2d":
                x0, y0, w, h = _rect(rows, row, col, *span, legend=False)
                ax["path"] = path = fig.add_axes([x0 - PATH_SHIFT / FIG_WIDTH, y0,
                                                  w + 0.05, h], projection="3d")
                for axis, label in zip((path.xaxis, path.yaxis, path.zaxis), "xyz"):
                    axis.set_major_locator(MaxNLocator(3))
                    axis.set_label_text(f"${label}$ (m)")
                    axis.set_tick_params(labelsize=FONT["tick"], pad=0)
                    axis.labelpad = 7 if label == "y" else 2
                path.view_init(elev=25, azim=-60)
            elif name == "path":
                ax["path"] = fig.add_axes(rect, xlabel=LABELS["x"], ylabel=LABELS["y"])
                _fixed_labels(ax["path"], rect, fig)
                ax["path"].grid(True, alpha=0.3)
                ax["path"].set_aspect("equal", adjustable="datalim")
                ax["path"].xaxis.set_major_locator(MaxNLocator(5))
                ax["path"].yaxis.set_major_locator(MaxNLocator(4))
            else:
                ax[name] = self._time_axes(rect, LABELS[name])
        self.axes = ax
        self.title = fig.suptitle(" ", y=1 - 0.06 / _height(rows), va="top",
                                  fontsize=FONT["title"], fontweight="bold")
        self.footer = fig.text(0.5, 0.05 / _height(rows), "", ha="center", va="bottom",
                               fontsize=FONT["footer"])

    def _time_axes(self, rect, ylabel):
        return time_axes(self.fig, rect, ylabel)

    def clear(self):
        """Remove the previous run's lines, spans, markers and legends."""
        for ax in self.axes.values():
            for artist in [*ax.lines, *ax.patches, *ax.collections, *ax.texts]:
                artist.remove()
            if ax.get_legend() is not None:
                ax.get_legend().remove()
            if ax.name != "3d":
                ax.set_autoscaley_on(True)
        self.title.set_text("")
        self.footer.set_text("")


def time_axes(fig, rect, ylabel):
    """A panel over time at ``rect``: grid, at most 5 y ticks, labels at fixed places."""
    from matplotlib.ticker import MaxNLocator
    ax = fig.add_axes(rect, xlabel="time (s)", ylabel=ylabel)
    ax.grid(True, alpha=0.3)
    ax.yaxis.set_major_locator(MaxNLocator(5))
    ax.xaxis.set_major_locator(MaxNLocator(6, integer=True))
    _fixed_labels(ax, rect, fig)
    return ax


def _fixed_labels(ax, rect, fig):
    """Axis labels at a fixed distance from the panel (in), not placed by measuring the
    tick labels at every draw: the x label under the tick band, the y label left of
    tick labels of up to 6 characters."""
    width, height = fig.get_size_inches()
    ax.xaxis.set_label_coords(0.5, -0.2 / (rect[3] * height))
    ax.yaxis.set_label_coords(-0.5 / (rect[2] * width), 0.5)


_TEMPLATES = {}                     # kind -> _Template: one per process, reused run after run


def _kind(run):
    return "2d" if run.vehicle == "2d" else "3d+d" if shows_disturbance(run) else "3d"


def run_figure(result, reuse=False, pyplot=False):
    """The figure of one :class:`~aerial_mobility.course.experiments.Result` (not saved).

    ``reuse``: draw into this process's figure of the same kind (the previous run's
    data is removed), instead of making a new one; ``pyplot``: a figure pyplot manages
    (to be shown in a window)."""
    from .. import Quadrotor, Quadrotor_2D
    kind = _kind(result.run)
    if reuse and not pyplot and kind in _TEMPLATES:
        template = _TEMPLATES[kind]
        template.clear()
    else:
        template = _Template(kind, pyplot)
        if reuse and not pyplot:
            _TEMPLATES[kind] = template
    run, log, ax = result.run, result.log, template.axes
    ref, dropped = _figure_reference(run, log)
    planar = run.vehicle == "2d"
    names = ("x", "y") if planar else ("x", "y", "z")
    for i, name in enumerate(names):
        _position_panel(ax[name], result, ref, i, name)
    _vector_panel(ax["v"], log.t, log.v, [f"$v_{a}$" for a in names], ref.v,
                  "($v_d$ not fed to the controller)" if "v" in dropped else None)
    vehicle = Quadrotor_2D() if planar else Quadrotor()
    _rotor_panel(ax["u"], log, (vehicle.umin, vehicle.umax))
    _error_panel(ax["error"], log, names)
    if planar:
        _path_2d(ax["path"], log)
        _theta_panels(ax["theta"], ax["omega"], result, ref, dropped)
    else:
        _path_3d(ax["path"], log)
        _attitude_panels(ax["attitude"], result)
        _vector_panel(ax["rate"], log.t, log.omega, [r"$\omega_%s$" % a for a in "xyz"])
        if template.kind == "3d+d":
            _disturbance_panels(ax["d"], ax["d_error"], log)
    for a in ax.values():
        if a.name != "3d":
            a.relim()
            a.autoscale_view()
    template.title.set_text(title_lines(run))
    if log.diverged:
        template.footer.set_text(log.diverged)
        template.footer.set_color(MARK_COLOR)
    else:
        template.footer.set_text(_metrics_line(result))
        template.footer.set_color("black")
    return template.fig


def title_lines(run, width=TITLE_CHARACTERS, omit=()):
    """:func:`figure_title` on lines of at most ``width`` characters as a reader sees
    them, broken only between its phrases (never inside 'gains K_P = 6 ...' or a vector).
    (``tests/test_figure_layout.py`` checks that every run's lines fit the figure.)"""
    head, words = _title_parts(run, omit)
    pieces = [word + ("," if i < len(words) - 1 else "") for i, word in enumerate(words)]
    return _break_lines(head, pieces, lambda line: len(plain(line)) > width)


def figure_path(run, directory=FIGURE_DIR):
    return Path(directory) / file_name(run)


def file_name(run, suffix="", ext="png"):
    """``<2d|3d>_q<N>_<variant><suffix>.png``: the name of a run's files (figures, heat
    maps, meshcat snapshots), the same however the run was selected."""
    return f"{run.vehicle}_q{run.question}_{run.variant}{suffix}.{ext}"


FORMATS = ("png", "pdf", "svg")


@dataclass(frozen=True)
class Output:
    """How figures are written: the formats (the same figure in each) and the PNG dpi."""
    formats: tuple = ("png",)
    dpi: float = DPI


def save(fig, path, close=False, output=Output()):
    """Write ``fig`` in each format of ``output`` (``path`` with that suffix) atomically
    (a failure leaves the old file or none); close it when asked or when no window can
    show it. Returns the path of the first format."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    written = []
    for ext in output.formats:
        target = path.with_suffix("." + ext)
        kwargs = ({"dpi": output.dpi, "pil_kwargs": {"compress_level": PNG_LEVEL}}
                  if ext == "png" else {"metadata": {"Date": None}} if ext == "pdf" else
                  {"metadata": {"Date": None}})
        with atomic_path(target) as tmp:
            if ext == "png" and fig.dpi == output.dpi and isinstance(fig.canvas, FigureCanvasAgg):
                fig.canvas.draw()             # what savefig draws, without Pillow's encoder
                Path(tmp).write_bytes(png_bytes(np.asarray(fig.canvas.buffer_rgba()),
                                                output.dpi))
            else:
                fig.savefig(tmp, format=ext, **kwargs)
        written.append(target)
    if (close or matplotlib.get_backend().lower() == "agg") and "matplotlib.pyplot" in sys.modules:
        _pyplot().close(fig)          # a no-op for a figure pyplot does not manage
    return written[0]


def png_bytes(rgba, dpi):
    """The PNG file of an RGBA image ``(rows, columns, 4)`` of uint8: every row unfiltered,
    zlib at :data:`PNG_LEVEL`, with the resolution (pHYs) and matplotlib's Software text,
    as savefig writes it. Pillow's encoder, which savefig uses, searched a filter for
    every row: a third of a figure's time, for files 3 % larger than these."""
    import struct
    import zlib

    def chunk(tag, data):
        return (struct.pack(">I", len(data)) + tag + data
                + struct.pack(">I", zlib.crc32(tag + data)))

    rows, columns, _ = rgba.shape
    raw = np.zeros((rows, 1 + 4 * columns), np.uint8)          # byte 0: filter 0 (none)
    raw[:, 1:] = rgba.reshape(rows, 4 * columns)
    per_metre = round(dpi / 0.0254)
    software = f"Software\0Matplotlib version{matplotlib.__version__}, https://matplotlib.org/"
    return b"".join([b"\x89PNG\r\n\x1a\n",
                     chunk(b"IHDR", struct.pack(">IIBBBBB", columns, rows, 8, 6, 0, 0, 0)),
                     chunk(b"pHYs", struct.pack(">IIB", per_metre, per_metre, 1)),
                     chunk(b"tEXt", software.encode("latin-1")),
                     chunk(b"IDAT", zlib.compress(raw, PNG_LEVEL)),
                     chunk(b"IEND", b"")])


def plot_run(result, directory=FIGURE_DIR, show=False, output=Output()):
    """Draw and save the figure of one Result; return the path of its first format.
    Without ``show`` the figure of the previous run of the same kind is reused."""
    return save(run_figure(result, reuse=not show, pyplot=show),
                figure_path(result.run, directory), output=output)


def plot_compare(results, directory=FIGURE_DIR, output=Output()):
    """Draw and save a question's comparison figure (:func:`compare_figure`); return its path."""
    return save(compare_figure(results), compare_path(results, directory), close=True,
                output=output)


def show():
    """Open the windows of all figures (only called with ``--show`` and a display)."""
    _pyplot().show()


def _quiet_worker():
    """Figure workers leave Ctrl-C to the main process (one line, no worker tracebacks),
    open their own font files (:func:`own_fonts`) and end with the process that forked
    them, if that one is killed (nothing would give them work, or stop them, again)."""
    import signal
    import threading
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)         # not the figure process's handler
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
    use_backend(show=False)
    own_fonts()
    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="parent watch", daemon=True).start()


def own_fonts():
    """Forget the font objects inherited through fork: FreeType reads glyphs from the font
    file lazily, and forked processes share the open file's offset, so two workers
    reading glyphs at once can read each other's bytes ('FT_Load_Glyph ... invalid
    outline', matplotlib issue #13723). Fonts (and the parsed math text holding them) are
    opened again in this process; the rendered-text cache holds bitmaps only."""
    from matplotlib import font_manager, mathtext
    for cached in (getattr(font_manager, "_get_font", None),
                   getattr(mathtext.MathTextParser, "_parse_cached", None)):
        if hasattr(cached, "cache_clear"):         # private: absent in another matplotlib
            cached.cache_clear()


def prepare(runs):
    """Make and draw once the figures of the kinds of ``runs`` (fonts, axes, the axes'
    text), before worker processes are forked: every worker inherits them."""
    for kind in {_kind(run) for run in runs}:
        if kind not in _TEMPLATES:
            _TEMPLATES[kind] = _Template(kind)
            _TEMPLATES[kind].fig.canvas.draw()


#: Whether a :class:`Drawer` draws the question's comparison figure when not told:
#: always, for the scripts; ``benchmarks/bench_figures.py`` sets it False (in the process it
#: starts) to measure what the comparison figure adds to the main job.
COMPARE_FIGURE = True


class Drawer:
    """Draws and saves the figures of a question's runs: in a figure process of their own
    while this process simulates (Linux, several runs, more than one core), else in this
    process when :meth:`paths` is asked (after the table is printed); then the question's
    comparison figure (``compare``, with two runs or more).

    The figure process (:func:`_serve`) is forked before anything is simulated. It lays the
    figures out (:func:`prepare`: importing matplotlib, the first draw) while this process
    simulates, then draws each run's figure in its two workers as the run arrives. (Laid
    out here instead, the simulation waited for the layout: 0.35 s of a B-3 job.)

    Use as a context manager: the figure process and its workers are stopped on leaving
    it, also on an error (what was not drawn yet is dropped).
    """

    def __init__(self, runs, directory=FIGURE_DIR, show=False, workers=None, output=Output(),
                 compare=None):
        compare = COMPARE_FIGURE if compare is None else compare
        cores = os.cpu_count() or 1
        show = show and display_available()
        if workers is None:
            workers = min(2, cores) if (len(runs) > 1 and not show and cores > 1
                                         and sys.platform.startswith("linux")) else 0
        self.directory, self.show, self.pending, self.server = directory, show, [], None
        self.reply, self.ended = None, False
        self.output, self.compare, self.results = output, compare and len(runs) > 1, []
        if workers:
            import multiprocessing
            context = multiprocessing.get_context("fork")
            self.conn, theirs = context.Pipe()
            self.server = context.Process(target=_serve, name="aerial_mobility figures",
                                          args=(theirs, self.conn, runs, directory, output,
                                                workers))
            self.server.start()
            self.started = time.monotonic()
            theirs.close()
            import queue
            import threading
            self.outbox = queue.SimpleQueue()
            self.sender = threading.Thread(target=self._send, name="figures", daemon=True)
            self.sender.start()

    def submit(self, result):
        self.results.append(result)
        if self.server is None:
            self.pending.append(result)
        else:
            self.outbox.put(result)

    def _send(self):
        """Hand each result to the figure process, from a thread of its own: a pickled
        Result (0.1-0.4 MB) is more than a pipe holds, and the simulation would wait
        until the figure process reads it, after its layout."""
        while True:
            item = self.outbox.get()
            try:
                self.conn.send(item)
            except OSError:                     # it ended: paths() tells why
                return
            if isinstance(item, tuple):         # ("end", whether it draws the comparison)
                return

    def paths(self):
        """The paths in the order the results were submitted, then the comparison
        figure's (waits for the figure process)."""
        if self.server is None:
            paths = [plot_run(r, self.directory, self.show, self.output) for r in self.pending]
            if self.compare:
                paths.append(plot_compare(self.results, self.directory, self.output))
            return paths
        # The comparison figure is drawn where a core is free: here while the figure
        # process still lays out, if the runs took less than LAYOUT_AHEAD (A-2: 0.06 s
        # of simulation against 0.3-0.4 s of layout; drawing here costs matplotlib's import
        # too); else there, while its workers draw the last runs' figures (B-3: 0.5 s of
        # simulation, 0.6 s of layout). Queued behind those it would add its whole time.
        here = (self.compare and time.monotonic() - self.started < LAYOUT_AHEAD
                and self._message(block=False) is None)
        self.outbox.put(("end", self.compare and not here))
        self.ended = True
        compare = [plot_compare(self.results, self.directory, self.output)] if here else []
        self.sender.join()
        return self._message(block=True) + compare

    def _message(self, block):
        """The figure process's paths once it sent them (None while it has not, or has
        only said it is ready without ``block``); its error is raised here."""
        while self.reply is None:
            while not self.conn.poll(0.2 if block else 0):
                if not block:
                    return None
                if not self.server.is_alive():
                    raise RuntimeError(f"the figure process ended (exit code "
                                       f"{self.server.exitcode}) before its figures were saved")
            kind, value = self.conn.recv()
            if kind == "error":
                raise value
            if kind == "paths":
                self.reply = value
            elif not block:
                return kind                     # "ready": laid out, its workers are up
        return self.reply

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.server is not None:
            if (exc[0] is not None or not self.ended) and self.server.is_alive():
                self.server.terminate()         # SIGTERM: it drops what is left, stops its workers
            self.server.join(SERVER_WAIT)
            if self.server.is_alive():
                self.server.kill()
                self.server.join()
            self.conn.close()
        return False


SERVER_WAIT = 30.0          # s: the figure process ends on its own well before (it is done)
LAYOUT_AHEAD = 0.2          # s: runs done sooner leave a core idle for the comparison here


def _serve(conn, ours, runs, directory, output, workers):
    """The figure process of a :class:`Drawer`: lay the figures of ``runs`` out and say
    ``("ready", None)``; draw each Result ``conn`` brings in ``workers`` forked workers,
    until ``("end", compare)`` comes; then the comparison figure here if ``compare``;
    reply ``("paths", paths)`` or ``("error", exception)``. SIGTERM (the job failed or
    was interrupted) drops the figures not begun; so does the job's end of the pipe
    closing (``ours``, inherited through fork, is closed here so that it can)."""
    import concurrent.futures
    import multiprocessing
    import signal

    def stop(signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)      # once: the workers are stopped
        raise SystemExit(0)

    ours.close()
    signal.signal(signal.SIGINT, signal.SIG_IGN)          # Ctrl-C is the main process's
    signal.signal(signal.SIGTERM, stop)
    use_backend(show=False)
    pool = None
    try:
        prepare(runs)
        # not while the pool starts: stopped between forking its workers and starting the
        # thread that joins them, it would leave them behind
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
        try:
            pool = concurrent.futures.ProcessPoolExecutor(
                workers, multiprocessing.get_context("fork"), initializer=_quiet_worker)
            pool.submit(int).result()                      # its workers and thread are up
        finally:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
        conn.send(("ready", None))
        pending, results = [], []
        while not isinstance(result := conn.recv(), tuple):
            results.append(result)
            pending.append(pool.submit(plot_run, result, directory, False, output))
        compare = [plot_compare(results, directory, output)] if result[1] else []
        reply = ("paths", [future.result() for future in pending] + compare)
    except (EOFError, SystemExit):
        reply = None                                       # nobody waits for the figures
    except Exception as exc:                               # noqa: BLE001 - raised there
        reply = ("error", exc)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=reply is None)
    if reply is not None:
        try:
            conn.send(reply)
        except OSError:                                    # nobody waits any more
            pass
        except Exception:                                  # noqa: BLE001 - an unpicklable error
            conn.send(("error", RuntimeError(f"figures: {reply[1]!r}")))


# ------------------------------------------------------------ comparisons
# One figure per question with every run overlaid, figures/<2d|3d>_q<N>_compare.<ext>
# (issue 27). Every question of the assignment is a comparison (tuned against soft gains,
# R x 0.1 against x 10, with and without a_d, integral against L1 ...): the quantities the
# question is about on shared axes, each run in its colour of the meshcat key
# (run_color, by its place in the question) and labelled in words (runs.run_label): the
# position per axis over time (each run's desired position dashed in its colour, or once in
# black where every run has the same), the tracking error |p - p_d|, the path (2D x-y; 3D
# from above, x-y, and from the side, x-z) and for B-3 the estimate d_hat per axis (its
# 0.1 s mean) against the true d (dashed black). Like the run figures, it only draws
# Results already computed, in a fixed layout in inches.
TITLE_LINE = 0.16            # in per title line
KEY_ROW = 0.16               # in per row of the run key


def _compare_places(results):
    vehicle = results[0].run.vehicle
    if vehicle == "2d":
        places = {"x": (0, 0), "y": (0, 1), "path": (1, 0), "error": (1, 1)}
    else:
        places = {"x": (0, 0), "y": (0, 1), "z": (1, 0), "error": (1, 1),
                  "top": (2, 0), "side": (2, 1)}
        if any(shows_disturbance(r.run) for r in results):
            places.update({"dx": (3, 0), "dy": (3, 1), "dz": (4, 0), "d_error": (4, 1)})
    return places


#: The question's words with their symbols typeset (mathtext; a $...$ span never breaks).
_WORDS = (("omega_d = tau_d = 0", r"$\omega_d = \tau_d = 0$"),
          ("at total_time 2 pi and 2", "at $T$ = 2π s and 2 s"),
          ("(t/total_time) pi/3", r"$(t/T)\,\pi/3$"), ("theta0 = pi/3", r"$\theta_0 = \pi/3$"),
          ("theta/omega", "θ/ω"), ("yaw_d", r"$\psi_d$"), ("a_d", "$a_d$"), ("v_d", "$v_d$"),
          ("K_I", "$K_I$"), ("sqrt(2)", "√2"), ("2 pi", "2π"), ("pi/3", "π/3"))


def compare_title(results):
    from .experiments import QUESTIONS
    run = results[0].run
    text = QUESTIONS[run.vehicle][run.question][0].split(" ", 1)[1]
    words = dict(_WORDS)
    text = re.sub("|".join(map(re.escape, words)), lambda m: words[m.group(0)], text)  # once
    head = f"Part {PART[run.vehicle]}-{run.question}, the {len(results)} runs compared:"
    words = re.findall(r"(?:\$[^$]*\$|\[[^]]*\]|\S)+", text)    # [a, b] or $...$: one word
    return _break_lines(head, words, _too_long)


def compare_figure(results):
    """The comparison figure of one question's Results (not saved)."""
    _apply_fonts()
    places = _compare_places(results)
    rows = 1 + max(r for r, _ in places.values())
    labels = [run_label(r.run) for r in results]
    key_labels = labels + ["desired (dashed)"]
    key_rows = legend_rows(key_labels, FIG_WIDTH - 0.3)
    heading = compare_title(results)
    title_band = 0.1 + TITLE_LINE * (heading.count("\n") + 1)
    top = title_band + key_rows * KEY_ROW - 0.12     # the first row's legend band is free
    height = top + rows * ROW + BOTTOM
    fig = _new_figure(FIG_WIDTH, height)
    fig.set_dpi(DPI)
    axes = {}
    for name, (row, col) in places.items():
        rect = _rect(rows, row, col, top=top)
        if name in ("path", "top", "side"):
            xlabel, ylabel = {"path": ("x", "y"), "top": ("x", "y"), "side": ("x", "z")}[name]
            ax = fig.add_axes(rect, xlabel=LABELS[xlabel], ylabel=LABELS[ylabel])
            _fixed_labels(ax, rect, fig)
            ax.grid(True, alpha=0.3)
            ax.set_aspect("equal", adjustable="datalim")
        else:
            ylabel = {"error": LABELS["error"], "d_error": r"$|\hat d - d|$ (m/s²)"}.get(
                name, LABELS.get(name) or r"$\hat d_%s$, $d_%s$ (m/s²)" % (name[1], name[1]))
            ax = time_axes(fig, rect, ylabel)
        axes[name] = ax
    names = ("x", "y") if results[0].run.vehicle == "2d" else ("x", "y", "z")
    same_reference = all(r.log.ref.p.shape == results[0].log.ref.p.shape
                         and np.array_equal(r.log.ref.p, results[0].log.ref.p) for r in results)
    handles = []
    for k, (result, label) in enumerate(zip(results, labels)):
        log, color = result.log, run_color(k)
        desired = dict(DESIRED, color="black" if same_reference else color,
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
            window = _window(log.t)
            for i, name in enumerate("xyz"):
                axes[f"d{name}"].plot(log.t, moving_mean(log.d_hat[:, i], window),
                                      color=color, linewidth=1.0)
                axes[f"d{name}"].plot(log.t, d[:, i], zorder=3, **dict(DESIRED, linewidth=1.0))
            axes["d_error"].plot(log.t, moving_mean(np.linalg.norm(log.d_hat - d, axis=1),
                                                       window), color=color, linewidth=1.0)
    from matplotlib.lines import Line2D
    handles.append(Line2D([], [], **DESIRED))
    ncol = _columns(key_labels, FIG_WIDTH - 0.3)
    fig.legend(handles, key_labels, loc="upper left", ncol=ncol, frameon=False,
               bbox_to_anchor=(LEFT / FIG_WIDTH - 0.05, 1 - title_band / height),
               fontsize=LEGEND_FONT, handlelength=1.8, columnspacing=1.0,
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
    fig.suptitle(heading, y=1 - 0.05 / height, va="top", fontsize=FONT["title"],
                 fontweight="bold")
    return fig


def compare_path(results, directory=FIGURE_DIR):
    run = results[0].run
    return Path(directory) / f"{run.vehicle}_q{run.question}_compare.png"


# ------------------------------------------------------------------- sweeps
def _edges(values):
    """Cell edges around sorted centre ``values`` (a single value gets +-10 %, at least 0.5)."""
    values = np.asarray(values, dtype=float)
    if len(values) == 1:
        half = max(0.1 * abs(values[0]), 0.5)
        return np.array([values[0] - half, values[0] + half])
    mid = (values[1:] + values[:-1]) / 2
    return np.concatenate([[2 * values[0] - mid[0]], mid, [2 * values[-1] - mid[-1]]])


def sweep_figure(result, run, show=False):
    """The heat map (two gains) or curve (one gain) of a sweep's mean metric (not saved)."""
    from matplotlib.patches import Patch, Rectangle
    from matplotlib.lines import Line2D
    label = {"rmse": "mean RMSE (m)", "rise_time": "mean rise time (s)",
             "overshoot": "mean max overshoot (%)"}[result.metric]
    names = [a.name for a in result.axes]
    metric_words = {"rmse": "RMSE", "rise_time": "rise time", "overshoot": "max overshoot"}[
        result.metric]
    unit = {"rmse": "m", "rise_time": "s", "overshoot": "%"}[result.metric]
    _apply_fonts()
    fig = _new_figure(FIG_WIDTH, 5.6, pyplot=show, layout="constrained")
    ax = fig.add_subplot()
    best = result.best()
    n = result.n_seeds
    handles = []
    if len(result.axes) == 2:
        a, b = result.axes
        data = np.ma.masked_invalid(result.mean)
        positive = data.count() and data.min() > 0
        norm = matplotlib.colors.LogNorm() if positive and data.max() > 10 * data.min() else None
        image = ax.pcolormesh(_edges(b.values), _edges(a.values), data, cmap="viridis", norm=norm)
        bar = fig.colorbar(image, ax=ax, label=label)
        if norm is not None:                  # log scale: plain numbers, not 3 x 10^0
            from matplotlib.ticker import FormatStrFormatter
            bar.ax.yaxis.set_major_formatter(FormatStrFormatter("%.2g"))
            bar.ax.yaxis.set_minor_formatter(FormatStrFormatter("%.2g"))
        ax.set_xlabel(f"{b.name} ({_gain_unit(b.name)})")
        ax.set_ylabel(f"{a.name} ({_gain_unit(a.name)})")
        if len(b.values) <= 12:
            ax.set_xticks(b.values, [f"{v:.3g}" for v in b.values])
        if len(a.values) <= 12:
            ax.set_yticks(a.values, [f"{v:.3g}" for v in a.values])
        ea, eb = _edges(a.values), _edges(b.values)
        for i, j in zip(*np.nonzero(result.diverged)):
            ax.add_patch(Rectangle((eb[j], ea[i]), eb[j + 1] - eb[j], ea[i + 1] - ea[i],
                                   fill=False, hatch="///", edgecolor="crimson", lw=0.0))
            ax.text(b.values[j], a.values[i], f"{result.diverged[i, j]}/{n}", ha="center",
                    va="center", fontsize=FONT["legend"], color="white",
                    bbox=dict(boxstyle="round,pad=0.15", fc="crimson", ec="none", alpha=0.8))
        if result.diverged.any():
            handles.append(Patch(fill=False, hatch="///", edgecolor="crimson",
                                 label=f"k/{n}: k of {n} seeds diverged (blank: all; the mean is "
                                       "over the others)"))
        if best is not None:
            ax.plot(b.values[best[1]], a.values[best[0]], "*", color="red", markersize=12,
                    markeredgecolor="white")
            handles.append(Line2D([], [], marker="*", color="red", markeredgecolor="white",
                                  linestyle="none", markersize=14,
                                  label=f"best: {a.name} = {a.values[best[0]]:.3g}, "
                                        f"{b.name} = {b.values[best[1]]:.3g}: "
                                        f"{metric_words} {result.mean[best]:.3g} {unit}"))
    else:
        (a,) = result.axes
        ax.errorbar(a.values, result.mean, yerr=result.std, marker="o", capsize=3,
                    label=f"mean ± std over {n} seeds")
        ax.set_xlabel(f"{a.name} ({_gain_unit(a.name)})")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        handles = list(ax.get_legend_handles_labels()[0])
        for i in np.flatnonzero(result.diverged):
            y = result.mean[i] if np.isfinite(result.mean[i]) else np.nanmin(result.mean)
            ax.annotate(f"{result.diverged[i]}/{n} diverged", (a.values[i], y),
                        textcoords="offset points", xytext=(0, 10), ha="center",
                        fontsize=FONT["legend"], color="crimson")
        if best is not None:
            (k,) = best
            ax.plot(a.values[k], result.mean[k], "*", color="red", markersize=12)
            handles.append(Line2D([], [], marker="*", color="red", linestyle="none",
                                  markersize=14, label=f"best: {a.name} = {a.values[k]:.3g}: "
                                                       f"{metric_words} {result.mean[k]:.3g} {unit}"))
    if handles:
        fig.legend(handles=handles, loc="outside lower center", fontsize=FONT["legend"], frameon=False)
    title = (title_lines(run, 90, omit=names) + f"\nsweep of {' × '.join(names)}: mean {metric_words} "
             f"over {n} seed{'s' if n > 1 else ''} per cell")
    ax.set_title(title, fontsize=FONT["label"])
    return fig


def _gain_unit(name):
    return {"K_P": "1/s²", "K_D": "1/s", "K_Ptau": "1/s²", "K_Dtau": "1/s", "K_I": "1/s³"}.get(
        name, "-")


def sweep_path(result, run, directory=FIGURE_DIR):
    names = "_".join(a.name for a in result.axes)
    return Path(directory) / file_name(run, f"_sweep_{names}_{result.metric}")


def plot_sweep(result, run, directory=FIGURE_DIR, show=False, output=Output()):
    """Draw and save a sweep's heat map or curve; return the path of its first format."""
    show = show and display_available()
    return save(sweep_figure(result, run, show), sweep_path(result, run, directory),
                close=not show, output=output)
