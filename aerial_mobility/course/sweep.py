"""Gain sweeps: a grid of one or two gains, each cell over several seeds, as one batch.

``python quadrotor.py 2 --task spiral --sweep K_P=1:10:10 K_D=1:10:10 --seeds 10``
simulates 10 x 10 x 10 copies together, draws a heat map of the mean metric and
prints the best cell with mean ± std.
"""
import warnings
from dataclasses import dataclass

import numpy as np

from .batch import batch_metrics, make_batch, simulate_batch
from .experiments import summarize_copies
from .runs import GAIN_NAMES

MAX_COPIES = 20000


@dataclass
class Axis:
    name: str
    values: np.ndarray


def parse_axis(text, allowed):
    """``"K_P=1:10:10"`` -> Axis('K_P', linspace(1, 10, 10)); ``ValueError`` naming the fault.

    A COUNT that alone is more copies than a sweep may have is refused before the
    values are made."""
    form = "NAME=START:STOP:COUNT"
    name, sep, spec = text.partition("=")
    if not sep or name not in allowed:
        raise ValueError(f"expected {form} with NAME one of {', '.join(allowed)}, got {text!r}")
    parts = spec.split(":")
    if len(parts) != 3:
        raise ValueError(f"expected {form}, got {text!r}")
    try:
        start, stop, count = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise ValueError(f"expected numbers in {form}, got {text!r}") from None
    if not (np.isfinite(start) and np.isfinite(stop)) or min(start, stop) < 0:
        raise ValueError(f"{name} values must be finite and non-negative, got {text!r}")
    if count < 1:
        raise ValueError(f"COUNT must be at least 1, got {text!r}")
    if count > MAX_COPIES:
        raise ValueError(f"{count} copies (cells x seeds) is more than {MAX_COPIES}")
    return Axis(name, np.linspace(start, stop, count))


def check_sweep(run, texts, n_seeds, metric=None):
    """The grid axes of ``texts`` (``NAME=START:STOP:COUNT``) and the metric for ``run``.

    ``metric`` defaults to rise time for setpoints and RMSE for trajectories.
    ``ValueError`` naming the fault (a gain the run's controller has not, too many
    copies, a metric the run does not define, ...). Returns ``(axes, metric)``.
    """
    stepped = run.trajectory.step_target is not None and run.question != 5
    metric = metric or ("rise_time" if stepped else "rmse")
    if metric != "rmse" and run.trajectory.step_target is None:
        raise ValueError(f"{metric} needs a step (a setpoint); this run tracks a trajectory: "
                         "use --sweep-metric rmse")
    if len(texts) > 2:
        raise ValueError(f"one or two gains, got {len(texts)}")
    allowed = GAIN_NAMES + (("K_I",) if run.vehicle == "3d" else ())
    axes = [parse_axis(text, allowed) for text in texts]      # nothing big is built yet
    copies = int(np.prod([len(a.values) for a in axes])) * n_seeds
    if copies > MAX_COPIES:
        raise ValueError(f"{copies} copies (cells x seeds) is more than {MAX_COPIES}")
    names = [a.name for a in axes]
    if len(set(names)) != len(names):
        raise ValueError("the two gains must differ")
    if run.controller == "lqr":
        raise ValueError("gains apply to --controller cascaded, not lqr")
    if "K_I" in names and run.controller != "integral":
        raise ValueError("K_I applies to question 3 with --controller integral")
    return axes, metric


def cell_value(m, metric):
    """The scalar a heat-map cell shows for one copy's metrics (None if undefined)."""
    if m is None:
        return None
    if metric == "rmse":
        return m["rmse"]["combined"]
    values = [v for v in m["rise_time" if metric == "rise_time" else "overshoot_pct"].values()
              if v is not None]
    if not values:
        return None
    return float(np.mean(values)) if metric == "rise_time" else float(max(values))


@dataclass
class SweepResult:
    axes: list
    metric: str
    mean: np.ndarray          # grid shape; NaN where every seed diverged
    std: np.ndarray
    diverged: np.ndarray      # seeds diverged per cell
    n_seeds: int
    summaries: list           # one experiments.Summary per cell (grid order), for JSON

    def best(self):
        """Grid index of the best cell: lowest RMSE / rise time, overshoot closest to 0."""
        score = np.abs(self.mean) if self.metric == "overshoot" else self.mean
        if np.all(np.isnan(score)):
            return None
        return np.unravel_index(np.nanargmin(score), score.shape)


def run_sweep(run, axes, n_seeds, seed, metric):
    """Simulate the grid of ``axes`` x ``n_seeds`` copies of ``run`` as one batch."""
    shape = tuple(len(a.values) for a in axes)
    grids = np.meshgrid(*[a.values for a in axes], indexing="ij")
    gains = {a.name: np.repeat(g.ravel(), n_seeds) for a, g in zip(axes, grids)}
    n = int(np.prod(shape)) * n_seeds
    batch = make_batch(run, n, seed, gains=gains)
    per_copy = batch_metrics(run, simulate_batch(run, n, batch=batch))
    values = np.full(shape + (n_seeds,), np.nan)
    summaries = []
    for cell, index in enumerate(np.ndindex(shape)):
        copies = per_copy[cell * n_seeds:(cell + 1) * n_seeds]
        values[index] = [np.nan if v is None else v for v in (cell_value(m, metric) for m in copies)]
        cell_run = run.with_gains(**{a.name: float(a.values[i]) for a, i in zip(axes, index)})
        summaries.append(summarize_copies(cell_run, copies))
    diverged = np.array([s.n_diverged for s in summaries]).reshape(shape)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)          # all-NaN cells
        mean, std = np.nanmean(values, -1), np.nanstd(values, -1)
    return SweepResult(axes, metric, mean, std, diverged, n_seeds, summaries)


def describe_best(result, unit):
    """The best cell in words; where no cell has a value, why (every copy diverged, or
    the metric is undefined in every copy that finished: a response that never reaches
    90 % of its step has no rise time)."""
    index = result.best()
    if index is None:
        copies, diverged = result.diverged.size * result.n_seeds, int(result.diverged.sum())
        if diverged == copies:
            return "sweep: every cell diverged"
        why = ("the response never reaches 90 % of its step" if result.metric == "rise_time"
               else f"the {result.metric} is undefined")
        return (f"sweep: no cell has a {result.metric.replace('_', ' ')}: in every copy that "
                f"finished ({copies - diverged} of {copies}) {why}; nothing to compare")
    where = ", ".join(f"{a.name} = {a.values[i]:.4g}" for a, i in zip(result.axes, index))
    label = {"rmse": "RMSE", "rise_time": "rise time", "overshoot": "overshoot"}[result.metric]
    return (f"best cell: {where}: {label} {result.mean[index]:.4g} ± {result.std[index]:.2g} "
            f"{unit} over {result.n_seeds} seeds ({result.diverged[index]} diverged)")
