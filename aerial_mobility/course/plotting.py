"""The assignment's figure panels, saved under ``figures/``.

2D: position (desired dashed), velocity, control, theta/omega.
3D: position (desired dashed), velocity, control, roll/pitch/yaw, angular rate.
Figures are always written to a file; a window opens only when asked and a
display exists, so headless runs never block.
"""
import os
from pathlib import Path

import matplotlib
import matplotlib.colors

FIGURE_DIR = Path("figures")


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


def _axis_lines(ax, t, values, names, desired=None, ylabel=""):
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:red")
    for i, name in enumerate(names):
        ax.plot(t, values[:, i], color=colors[i], label=name)
        if desired is not None:
            ax.plot(t, desired[:, i], "--", color=colors[i], label=f"{name} desired")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small", ncol=2)


def plot_run(result, directory=FIGURE_DIR):
    """Draw the panels of one :class:`~aerial_mobility.course.experiments.Result`; return the PNG path."""
    plt = _pyplot()
    import numpy as np
    run, log = result.run, result.log
    planar = run.vehicle == "2d"
    axes_names = ("x", "y") if planar else ("x", "y", "z")
    n_panels = 4 if planar else 5
    fig, axs = plt.subplots(n_panels, 1, sharex=True, figsize=(8, 2.2 * n_panels))
    _axis_lines(axs[0], log.t, log.p, axes_names, log.ref.p, "position (m)")
    _axis_lines(axs[1], log.t, log.v, [f"v{a}" for a in axes_names], None, "velocity (m/s)")
    _axis_lines(axs[2], log.t, log.u, [f"u{i + 1}" for i in range(log.u.shape[1])], None,
                "rotor force (N)")
    if planar:
        _axis_lines(axs[3], log.t, np.column_stack([log.attitude, log.omega]),
                    ["theta (rad)", "omega (rad/s)"], None, "attitude")
    else:
        _axis_lines(axs[3], log.t, log.attitude, ["roll", "pitch", "yaw"], None, "angle (rad)")
        _axis_lines(axs[4], log.t, log.omega, ["wx", "wy", "wz"], None, "body rate (rad/s)")
    axs[-1].set_xlabel("time (s)")
    title = f"{'2d.py' if planar else 'quadrotor.py'} question {run.question}: {run.variant}"
    if log.diverged:
        title += f"\n{log.diverged}"
    axs[0].set_title(title, fontsize="medium")
    fig.tight_layout()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{'2d' if planar else '3d'}_q{run.question}_{run.variant}.png"
    fig.savefig(path, dpi=90)
    if matplotlib.get_backend().lower() == "agg":
        plt.close(fig)
    return path


def show():
    """Open the windows of all figures (only called with ``--show`` and a display)."""
    _pyplot().show()


def plot_sweep(result, run, directory=FIGURE_DIR):
    """Heat map (two gains) or curve (one gain) of a sweep's mean metric; return the path."""
    import numpy as np
    plt = _pyplot()
    label = {"rmse": "mean RMSE (m)", "rise_time": "mean rise time (s)",
             "overshoot": "mean max overshoot (%)"}[result.metric]
    fig, ax = plt.subplots(figsize=(7, 5.5))
    best = result.best()
    if len(result.axes) == 2:
        a, b = result.axes
        data = np.ma.masked_invalid(result.mean)
        positive = data.count() and data.min() > 0
        norm = matplotlib.colors.LogNorm() if positive and data.max() > 10 * data.min() else None
        image = ax.pcolormesh(b.values, a.values, data, shading="nearest", cmap="viridis",
                              norm=norm)
        fig.colorbar(image, ax=ax, label=label)
        ax.set_xlabel(b.name)
        ax.set_ylabel(a.name)
        if best is not None:
            ax.plot(b.values[best[1]], a.values[best[0]], "r*", markersize=14, label="best")
            ax.legend(loc="upper right")
        if np.isnan(result.mean).any():
            ax.text(0.01, 0.01, "blank: every seed diverged", transform=ax.transAxes,
                    fontsize="small")
    else:
        (a,) = result.axes
        ax.errorbar(a.values, result.mean, yerr=result.std, marker="o", capsize=3)
        ax.set_xlabel(a.name)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    ax.set_title(f"question {run.question}, {run.variant}: sweep over {result.n_seeds} seeds",
                 fontsize="medium")
    fig.tight_layout()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    names = "_".join(a.name for a in result.axes)
    path = directory / f"{run.vehicle}_q{run.question}_{run.variant}_sweep_{names}_{result.metric}.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
