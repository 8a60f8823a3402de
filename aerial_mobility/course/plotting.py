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

Figures are always written to a file; a window opens only when asked and a
display exists, so headless runs never block.
"""
import math
import os
import textwrap
from pathlib import Path

import matplotlib
import matplotlib.colors
import numpy as np

from .files import atomic_path
from .runs import DEFAULT_TOTAL_TIME, GAIN_NAMES

FIGURE_DIR = Path("figures")
DPI = 100
AXIS_COLORS = ("tab:blue", "tab:orange", "tab:green")
ROTOR_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red")
DESIRED = dict(color="black", linestyle=(0, (5, 3)), linewidth=1.2)    # every desired quantity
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
                return ("-" if sign < 0 else "") + ("pi" if k == 1 else f"pi/{k}")
    return f"{value:g} rad"


def _seconds(value):
    """A horizon as the assignment writes it: '2 pi s', else '2 s' (3 significant digits)."""
    for k in (1, 2, 3, 4):
        if math.isclose(value, k * math.pi, rel_tol=1e-4):
            return f"{k if k > 1 else ''} pi s".lstrip()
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
        return "figure-8 with p_d, v_d, a_d"
    if isinstance(reference, str) and reference.startswith("without"):
        return f"figure-8 {reference}"
    if reference == "poly":
        return "rest-to-rest polynomial [0, 0] to [1, 0]"
    if reference == "naive":
        return "naive reference p_d = [t/T, 0]"
    return None


def _parameter_words(run, omit=()):
    """The parameters of ``run.params`` in words, in the order they are stored."""
    words = []
    for key, value in run.params.items():
        if (key in ("controller", "setpoint", "task", "reference", "total_time")
                or key in GAIN_NAMES):
            continue          # in the controller / trajectory words, or part of 'gains'
        if key == "gains":
            shown = [f"{name}={_num(g)}" for name, g in zip(GAIN_NAMES, value) if name not in omit]
            if shown:
                words.append("gains " + " ".join(shown))
        elif key == "feedforward":
            words.append("flatness feed-forward omega_d, tau_d" if value == "flat"
                         else "omega_d = tau_d = 0")
        elif key == "T":
            words.append(f"T = {_seconds(value)}")
        elif key == "yaw":
            words.append("yaw_d = 0" if value == "zero" else "yaw_d = (t/total_time) pi/3")
        elif key == "theta0":
            if value:
                words.append(f"theta0 = {_angle(value)}")
        elif key in ("Q", "R"):
            words.append(f"{key} = diag{_vector(value)}")
        elif key == "disturbance":
            words.append({"constant": "constant disturbance d = [0.5, 0.5, 1] m/s²",
                          "time": "disturbance d = [0.5, sin t, cos(√2 t)] m/s²",
                          "none": "no disturbance"}.get(value, f"disturbance {value}"))
        elif key == "K_I":
            if "K_I" not in omit:
                words.append(f"K_I = {_num(value)} 1/s³")
        elif key == "A_s":
            words.append(f"A_s = {_num(value)} I")
        elif key == "lpf_alpha":
            words.append(f"low-pass alpha = {_num(value)}")
        elif key not in omit:
            words.append(f"{key} = {_vector(value) if isinstance(value, (list, tuple)) else value}")
    if "T" not in run.params and not math.isclose(run.total_time, DEFAULT_TOTAL_TIME[run.vehicle],
                                                  rel_tol=1e-6):
        words.append(f"total_time = {_seconds(run.total_time)}")
    return words


def figure_title(run, omit=()):
    """The title of a run's figure in words, from the Run's fields.

    ``'Part A-2, cascaded control: setpoint [1, 1], gains K_P=6 K_D=4 K_Ptau=150 K_Dtau=25'``.
    Parameters named in ``omit`` (the swept gains of a heat map) are left out.
    """
    words = [w for w in [_trajectory_words(run)] + _parameter_words(run, omit) if w]
    return (f"Part {PART[run.vehicle]}-{run.question}, "
            f"{CONTROLLER_WORDS.get(run.controller, run.controller)}: " + ", ".join(words))


def _metrics_line(result):
    m = result.metrics
    if m is None or m.get("energy") is None:
        return ""
    axes = [a for a in m["rmse"] if a != "combined"]
    text = ("RMSE " + ", ".join(f"{a} {m['rmse'][a]:.3g}" for a in axes)
            + f" m (combined {m['rmse']['combined']:.3g} m); average control energy "
            f"{m['energy']:.3g} N²")
    if m.get("saturation"):
        text += f"; a rotor saturated in {100 * m['saturation']:.2g} % of the steps"
    return text


# ------------------------------------------------------------------ panels
def _legend(ax, ncol=3):
    """The legend above the panel, outside the data."""
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=ncol, fontsize="small",
              frameon=False, borderaxespad=0.1, handlelength=2.6, columnspacing=1.2)


def _time_axes(ax, ylabel):
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)


def _step_marks(ax, t, y, target, y0, rise, over, color):
    """Shade the 10 %-90 % rise and mark the peak with its overshoot (metrics from the run)."""
    step = target - y0
    if rise is not None:
        t10 = t[np.flatnonzero((y - y0) / step >= 0.1)[0]]
        ax.axvspan(t10, t10 + rise, color=color, alpha=0.15, lw=0,
                   label=f"rise time {rise:.2f} s (10 %-90 %)")
    if over is not None:
        k = int(np.argmax(np.sign(step) * (y - target)))
        ax.plot(t[k], y[k], "v" if step < 0 else "^", color="crimson", markersize=7,
                label=f"max overshoot {over:.1f} %")


def _position_panel(ax, result, i, name):
    run, log = result.run, result.log
    ax.plot(log.t, log.p[:, i], color=AXIS_COLORS[i], label=f"{name}")
    ax.plot(log.t, log.ref.p[:, i], label=f"{name}_d (desired)", **DESIRED)
    target = getattr(run.trajectory, "step_target", None)
    if target is not None and result.metrics and len(log.t):
        _step_marks(ax, log.t, log.p[:, i], target[i], log.p[0, i],
                    result.metrics["rise_time"].get(name), result.metrics["overshoot_pct"].get(name),
                    AXIS_COLORS[i])
    _time_axes(ax, f"{name} (m)")
    _legend(ax, ncol=2)


def _vector_panel(ax, t, values, names, ylabel, desired=None, colors=AXIS_COLORS):
    for i, name in enumerate(names):
        ax.plot(t, values[:, i], color=colors[i], label=name)
    if desired is not None and np.any(desired != 0):
        for i, name in enumerate(names):
            ax.plot(t, desired[:, i], color=colors[i], linestyle=DASHES[i % 3], linewidth=1.2,
                    alpha=0.9, label=f"{name}_d")
    _time_axes(ax, ylabel)
    _legend(ax, ncol=len(names) * (1 + (desired is not None and np.any(desired != 0))))


def _rotor_panel(ax, log, planar):
    from .. import Quadrotor, Quadrotor_2D
    vehicle = Quadrotor_2D() if planar else Quadrotor()
    n = log.u.shape[1]
    for i in range(n):
        ax.plot(log.t, log.u[:, i], color=ROTOR_COLORS[i], linewidth=1.0, label=f"u{i + 1}")
    for k, limit in enumerate((vehicle.umin, vehicle.umax)):
        ax.axhline(limit, color="gray", linestyle=":", linewidth=1.0,
                   label="rotor limits" if k else None)
    _time_axes(ax, "rotor force (N)")
    _legend(ax, ncol=n + 1)


def _reference_theta(log, g):
    """The reference's flatness attitude ``theta = -atan2(a_x, a_y + g)`` (None in a release
    whose A-5 stub is not done yet)."""
    from ..trajectories import flatness_2d
    ref = log.ref
    zero = np.zeros_like(ref.a)
    try:
        theta, _, _ = flatness_2d(ref.a, zero if ref.j is None else ref.j,
                                  zero if ref.s is None else ref.s, g)
    except NotImplementedError:
        return None
    return np.asarray(theta)


def _theta_panels(ax_theta, ax_omega, result):
    from .. import Quadrotor_2D
    log = result.log
    ax_theta.plot(log.t, log.attitude, color="tab:purple", label="theta")
    theta_ref = _reference_theta(log, Quadrotor_2D().g)
    if theta_ref is not None:
        ax_theta.plot(log.t, theta_ref, label="theta of the reference, -atan2(a_x,d, a_y,d + g)",
                      **DESIRED)
    _time_axes(ax_theta, "theta (rad)")
    _legend(ax_theta, ncol=2)
    ax_omega.plot(log.t, log.omega, color="tab:brown", label="omega")
    omega_d = np.broadcast_to(log.ref.omega_d, log.t.shape)
    if np.any(omega_d != 0):
        ax_omega.plot(log.t, omega_d, label="omega_d (flatness feed-forward)", **DESIRED)
    _time_axes(ax_omega, "omega (rad/s)")
    _legend(ax_omega, ncol=2)


def _desired_path(ax, p_d):
    """The desired path dashed; a setpoint (a constant reference) as a cross."""
    if np.ptp(p_d, axis=0).max() == 0:
        ax.plot(*[[v] for v in p_d[0]], "x", color="black", markersize=10, mew=2,
                label="setpoint (desired)")
    else:
        ax.plot(*p_d.T, label="desired", **DESIRED)


def _path_2d(ax, log):
    ax.plot(log.p[:, 0], log.p[:, 1], color="tab:blue", label="flown")
    _desired_path(ax, log.ref.p)
    ax.plot(*log.p[0], "o", color="tab:green", label="start")
    ax.plot(*log.p[-1], "s", color="tab:red", label="end")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    _legend(ax, ncol=4)


def _path_3d(ax, log):
    p, p_d = log.p, log.ref.p
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:blue", label="flown")
    _desired_path(ax, p_d)
    ax.plot(*[[v] for v in p[0]], "o", color="tab:green", label="start")
    ax.plot(*[[v] for v in p[-1]], "s", color="tab:red", label="end")
    both = np.concatenate([p, p_d])
    ax.set_box_aspect(np.maximum(np.ptp(both, axis=0), 0.4 * np.ptp(both, axis=0).max()),
                      zoom=0.85)
    from matplotlib.ticker import MaxNLocator
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(4))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.view_init(elev=25, azim=-60)
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=4, fontsize="small",
              frameon=False)


def _disturbance_panels(axs, result):
    log = result.log
    d = np.zeros((len(log.t), 3)) if log.d is None else log.d     # the d the run applied
    for i, (ax, name) in enumerate(zip(axs, "xyz")):
        ax.plot(log.t, log.d_hat[:, i], color=AXIS_COLORS[i], label=f"d_hat_{name} (estimate)")
        ax.plot(log.t, d[:, i], label=f"d_{name} (true)", **DESIRED)
        _time_axes(ax, f"d_{name} (m/s²)")
        _legend(ax, ncol=2)


# ------------------------------------------------------------------ figures
def shows_disturbance(run):
    """B-3 runs (adaptive control, or any run with a disturbance) get the d / d_hat panels."""
    return run.vehicle == "3d" and (run.controller in ("integral", "l1")
                                    or run.disturbance != "none")


def run_figure(result):
    """The figure of one :class:`~aerial_mobility.course.experiments.Result` (not saved)."""
    plt = _pyplot()
    run, log = result.run, result.log
    planar = run.vehicle == "2d"
    extra = shows_disturbance(run)
    rows = 3 + extra
    fig = plt.figure(figsize=(14, 3.1 * rows + 0.9), layout="constrained")
    grid = fig.add_gridspec(rows, 3)
    names = ("x", "y") if planar else ("x", "y", "z")
    for i, name in enumerate(names):
        _position_panel(fig.add_subplot(grid[0, i]), result, i, name)
    _vector_panel(fig.add_subplot(grid[1, 0]), log.t, log.v, [f"v{a}" for a in names],
                  "velocity (m/s)", log.ref.v)
    _rotor_panel(fig.add_subplot(grid[1, 1]), log, planar)
    if planar:
        _path_2d(fig.add_subplot(grid[0:2, 2]), log)
        _theta_panels(fig.add_subplot(grid[2, 0]), fig.add_subplot(grid[2, 1]), result)
        ax = fig.add_subplot(grid[2, 2])
        ax.plot(log.t, np.linalg.norm(log.p - log.ref.p, axis=1), color="tab:red",
                label="|p - p_d|")
        _time_axes(ax, "position error (m)")
        _legend(ax)
    else:
        _path_3d(fig.add_subplot(grid[1:3, 2], projection="3d"), log)
        ax = fig.add_subplot(grid[2, 0])
        for i, name in enumerate(("roll", "pitch", "yaw")):
            ax.plot(log.t, log.attitude[:, i], color=AXIS_COLORS[i], label=name)
        ax.plot(log.t, np.broadcast_to(log.ref.yaw, log.t.shape), label="yaw_d (desired)",
                **DESIRED)
        _time_axes(ax, "angle (rad)")
        _legend(ax, ncol=4)
        _vector_panel(fig.add_subplot(grid[2, 1]), log.t, log.omega,
                      ["omega_x", "omega_y", "omega_z"], "body rate (rad/s)")
        if extra:
            _disturbance_panels([fig.add_subplot(grid[3, i]) for i in range(3)], result)
    title = "\n".join(textwrap.wrap(figure_title(run), 120))
    fig.suptitle(title, fontsize="large", fontweight="bold")
    if log.diverged:
        fig.text(0.5, 0.0, log.diverged, ha="center", va="bottom", color="crimson")
    else:
        fig.supxlabel(_metrics_line(result), fontsize="medium")
    return fig


def figure_path(run, directory=FIGURE_DIR):
    return Path(directory) / f"{'2d' if run.vehicle == '2d' else '3d'}_q{run.question}_{run.variant}.png"


def save(fig, path, close=False):
    """Write ``fig`` as PNG atomically (a failure leaves the old file or none); close it
    when asked or when no window can show it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI)
    if close or matplotlib.get_backend().lower() == "agg":
        _pyplot().close(fig)
    return path


def plot_run(result, directory=FIGURE_DIR):
    """Draw and save the figure of one Result; return the PNG path."""
    return save(run_figure(result), figure_path(result.run, directory))


def show():
    """Open the windows of all figures (only called with ``--show`` and a display)."""
    _pyplot().show()


# ------------------------------------------------------------------- sweeps
def _edges(values):
    """Cell edges around sorted centre ``values`` (a single value gets +-10 %, at least 0.5)."""
    values = np.asarray(values, dtype=float)
    if len(values) == 1:
        half = max(0.1 * abs(values[0]), 0.5)
        return np.array([values[0] - half, values[0] + half])
    mid = (values[1:] + values[:-1]) / 2
    return np.concatenate([[2 * values[0] - mid[0]], mid, [2 * values[-1] - mid[-1]]])


def sweep_figure(result, run):
    """The heat map (two gains) or curve (one gain) of a sweep's mean metric (not saved)."""
    plt = _pyplot()
    from matplotlib.patches import Patch, Rectangle
    from matplotlib.lines import Line2D
    label = {"rmse": "mean RMSE (m)", "rise_time": "mean rise time (s)",
             "overshoot": "mean max overshoot (%)"}[result.metric]
    names = [a.name for a in result.axes]
    metric_words = {"rmse": "RMSE", "rise_time": "rise time", "overshoot": "max overshoot"}[
        result.metric]
    unit = {"rmse": "m", "rise_time": "s", "overshoot": "%"}[result.metric]
    fig, ax = plt.subplots(figsize=(8, 6.6), layout="constrained")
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
                    va="center", fontsize="small", color="white",
                    bbox=dict(boxstyle="round,pad=0.15", fc="crimson", ec="none", alpha=0.8))
        if result.diverged.any():
            handles.append(Patch(fill=False, hatch="///", edgecolor="crimson",
                                 label=f"k/{n}: k of {n} seeds diverged (blank: all; the mean is "
                                       "over the others)"))
        if best is not None:
            ax.plot(b.values[best[1]], a.values[best[0]], "*", color="red", markersize=16,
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
                        fontsize="x-small", color="crimson")
        if best is not None:
            (k,) = best
            ax.plot(a.values[k], result.mean[k], "*", color="red", markersize=16)
            handles.append(Line2D([], [], marker="*", color="red", linestyle="none",
                                  markersize=14, label=f"best: {a.name} = {a.values[k]:.3g}: "
                                                       f"{metric_words} {result.mean[k]:.3g} {unit}"))
    if handles:
        fig.legend(handles=handles, loc="outside lower center", fontsize="small", frameon=False)
    base = figure_title(run, omit=names)
    title = ("\n".join(textwrap.wrap(base, 80)) + f"\nsweep of {' × '.join(names)}: mean {metric_words} "
             f"over {n} seed{'s' if n > 1 else ''} per cell")
    ax.set_title(title, fontsize="medium")
    return fig


def _gain_unit(name):
    return {"K_P": "1/s²", "K_D": "1/s", "K_Ptau": "1/s²", "K_Dtau": "1/s", "K_I": "1/s³"}.get(
        name, "-")


def sweep_path(result, run, directory=FIGURE_DIR):
    names = "_".join(a.name for a in result.axes)
    return (Path(directory)
            / f"{run.vehicle}_q{run.question}_{run.variant}_sweep_{names}_{result.metric}.png")


def plot_sweep(result, run, directory=FIGURE_DIR):
    """Draw and save a sweep's heat map or curve; return the PNG path."""
    return save(sweep_figure(result, run), sweep_path(result, run, directory), close=True)
