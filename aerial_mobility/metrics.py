"""Performance metrics of Part A/B (one place; used by tables, JSON and tests).

Signals are sampled arrays over time (first axis). Metrics that only make
sense for a step (rise time, overshoot) return ``None`` for an axis whose step
is zero; the tables show that as '—'.
"""
import numpy as np

RISE_LIMITS = (0.1, 0.9)


def rise_time(t, y, target, y0=None, limits=RISE_LIMITS):
    """Time from the first 10 % to the first 90 % crossing of the step.

    Same definition as ``control.step_info`` (first samples at or beyond each
    threshold, no interpolation), but relative to the start value ``y0``
    (default ``y[0]``) and ``None`` when the step is zero or the response never
    reaches the upper threshold.

    Parameters
    ----------
    t : array_like (N,)
        Sample times (s).
    y : array_like (N,)
        Response.
    target : float
        Commanded final value.
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    y0 = y[0] if y0 is None else y0
    step = target - y0
    if step == 0:
        return None
    progress = (y - y0) / step                   # 0 at the start, 1 at the target
    lower = np.flatnonzero(progress >= limits[0])
    upper = np.flatnonzero(progress >= limits[1])
    if upper.size == 0:
        return None
    return float(t[upper[0]] - t[lower[0]])


def overshoot_pct(y, target, y0=None):
    """Signed maximum overshoot ``(peak - target)/|step|`` in percent.

    The peak is the furthest point in the step's direction; a response that
    never reaches the target gives a negative number. ``None`` for a zero step.
    """
    y = np.asarray(y, dtype=float)
    y0 = y[0] if y0 is None else y0
    step = target - y0
    if step == 0:
        return None
    direction = np.sign(step)
    return float(100.0 * np.max(direction * (y - target)) / abs(step))


def control_energy(u):
    """Average control energy: mean over samples of ``|u|^2`` (u: rotor forces, N)."""
    u = np.asarray(u, dtype=float)
    return float(np.mean(np.sum(u * u, axis=-1)))


def rmse(p, p_d):
    """Per-axis RMSE ``sqrt(mean((p - p_d)^2))`` and the combined
    ``sqrt(sum of squared per-axis RMSE)``. Returns ``(per_axis, combined)``."""
    e = np.asarray(p, dtype=float) - np.asarray(p_d, dtype=float)
    per_axis = np.sqrt(np.mean(e * e, axis=0))
    return per_axis, float(np.sqrt(np.sum(per_axis**2)))


def saturation_fraction(u_command, u_applied):
    """Fraction of steps in which any rotor was clipped (command != applied force)."""
    clipped = np.any(np.asarray(u_command) != np.asarray(u_applied), axis=-1)
    return float(np.mean(clipped))


def run_metrics(t, p, p_d, u, axes, step_target=None, u_command=None):
    """All metrics of one run as the JSON/table dictionary.

    Parameters
    ----------
    t : (N,) times; p, p_d : (N, n) actual and desired positions; u : (N, k)
    rotor forces applied; axes : axis names ("x", "y"[, "z"]); step_target :
    (n,) or None -- the commanded final position for step-like tasks
    (setpoints, rest-to-rest); rise time and overshoot are ``None`` without it;
    u_command : (N, k) the commanded forces, for the saturation fraction.
    """
    per_axis, combined = rmse(p, p_d)
    rise, over = {}, {}
    for i, name in enumerate(axes):
        if step_target is None:
            rise[name] = over[name] = None
        else:
            rise[name] = rise_time(t, p[:, i], step_target[i], y0=p[0, i])
            over[name] = overshoot_pct(p[:, i], step_target[i], y0=p[0, i])
    return {
        "rise_time": rise,
        "overshoot_pct": over,
        "rmse": {**{name: float(v) for name, v in zip(axes, per_axis)}, "combined": combined},
        "energy": control_energy(u),
        "saturation": None if u_command is None else saturation_fraction(u_command, u),
    }


def aggregate(runs):
    """Mean and standard deviation, over runs, of every metric.

    Parameters
    ----------
    runs : list of metric dictionaries (as :func:`run_metrics` returns), ``None``
        for a run that diverged.

    Returns
    -------
    mean, std : dict
        Shaped like one run's metrics; an entry is ``None`` where no finished
        run has a value (a zero-step axis, or every run diverged).
    n_finished : int
    """
    finished = [m for m in runs if m is not None]

    def reduce(values, fn):
        values = [v for v in values if v is not None]
        return float(fn(values)) if values else None

    def over_runs(fn):
        if not finished:
            return None
        return {key: ({axis: reduce([m[key][axis] for m in finished], fn) for axis in value}
                      if isinstance(value, dict) else reduce([m[key] for m in finished], fn))
                for key, value in finished[0].items()}

    return over_runs(np.mean), over_runs(np.std), len(finished)
