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
    """Maximum overshoot ``(peak - target)/|step|`` in percent, as ``control.step_info``.

    The peak is the furthest point in the step's direction; a response that
    never passes the target has no overshoot: 0, never a negative number.
    ``None`` for a zero step.
    """
    y = np.asarray(y, dtype=float)
    y0 = y[0] if y0 is None else y0
    step = target - y0
    if step == 0:
        return None
    direction = np.sign(step)
    return float(100.0 * max(np.max(direction * (y - target)), 0.0) / abs(step))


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


def tilt_angle(q):
    """Tilt (rad): the angle between body z and world z of unit quaternion(s) ``[w, x, y, z]``.

    ``cos(tilt) = R[2, 2] = 1 - 2 (x^2 + y^2)``, so ``tilt = 2 asin(sqrt(x^2 + y^2))`` (this form
    keeps its precision at small angles, where ``arccos(R[2, 2])`` loses half the digits).
    """
    q = np.asarray(q, dtype=float)
    return _tilt_from_s(q[..., 1] ** 2 + q[..., 2] ** 2)


def _tilt_from_s(s):
    """``2 asin(sqrt(s))`` with ``s = x^2 + y^2`` of a unit quaternion (clipped to [0, 1])."""
    return 2.0 * np.arcsin(np.sqrt(np.clip(s, 0.0, 1.0)))


def peak_attitude(theta=None, omega=None, quaternion=None):
    """The peak-attitude metric (A-3's discussion of the Q weights; 3D: how far it tilts).

    2D (``theta``, ``omega`` given, (N,)): ``{"theta": max |theta| (rad), "omega": max |omega|
    (rad/s)}``; 3D (``quaternion`` (N, 4)): ``{"tilt": max tilt (rad)}``, the tilt being the
    angle between body z and world z (:func:`tilt_angle`). ``None`` without signals.
    """
    if quaternion is not None:
        q = np.asarray(quaternion, dtype=float)
        return {"tilt": float(_tilt_from_s(np.max(q[:, 1] ** 2 + q[:, 2] ** 2)))}
    if theta is None:
        return None
    return {"theta": float(np.max(np.abs(theta))), "omega": float(np.max(np.abs(omega)))}


def run_metrics(t, p, p_d, u, axes, step_target=None, u_command=None, theta=None, omega=None,
                quaternion=None):
    """All metrics of one run as the JSON/table dictionary.

    Parameters
    ----------
    t : (N,) times; p, p_d : (N, n) actual and desired positions; u : (N, k)
    rotor forces applied; axes : axis names ("x", "y"[, "z"]); step_target :
    (n,) or None -- the commanded final position for step-like tasks
    (setpoints, rest-to-rest); rise time and overshoot are ``None`` without it;
    u_command : (N, k) the commanded forces, for the saturation fraction;
    theta, omega : (N,) the 2D attitude (rad) and rate (rad/s), or quaternion : (N, 4) the 3D
    attitude, for the peak attitude (:func:`peak_attitude`; ``None`` without them).
    Every signal is sampled like ``p``: the state before step k, at ``t[k]``.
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
        "peak_attitude": peak_attitude(theta, omega, quaternion),
    }


class RunningMetrics:
    """:func:`run_metrics` for N copies, accumulated sample by sample as a batch runs.

    One pass, O(N) memory: nothing per step is kept (running sums for RMSE and energy, a
    count for saturation, running maxima for overshoot and the peak attitude, the first
    crossing steps for rise time). The per-sample arithmetic is that of the functions above
    (the same thresholds, the same ``(y - y0) / step``), so the results equal
    :func:`run_metrics` on the logged run -- to round-off in the sums, exactly for the
    crossings and maxima (``tests/instructor/test_running_metrics.py`` checks it).

    Parameters
    ----------
    t : (S,) sample times (s); p_d : (S, n) desired positions (the same for every copy)
    axes : axis names; step_target : (n,) or None (as in :func:`run_metrics`)
    n : number of copies; peaks : names of the peak-attitude entries, ``("theta", "omega")``
    (2D: the signals are |theta|, |omega|) or ``("tilt",)`` (3D: the signal is ``x^2 + y^2`` of
    the quaternion, turned into the angle at the end)

    For each sample k call :meth:`sample` with the state before step k -- component-major
    ``p`` (n, N) and ``peak``, a dict name -> (N,) -- then :meth:`forces` with the forces
    applied and commanded at step k, ``u`` and ``u_command`` (k, N).
    """

    def __init__(self, t, p_d, axes, step_target, n, peaks):
        self.t, self.p_d, self.axes, self.n = t, np.asarray(p_d, dtype=float), axes, n
        dim = len(axes)
        self.target = None if step_target is None else np.asarray(step_target, float)[:, None]
        self.samples = 0
        self.sq_err = np.zeros((dim, n))
        self.energy = np.zeros(n)
        self.saturated = np.zeros(n)
        self.peaks = {name: np.full(n, -np.inf) for name in peaks}
        self.first = None                      # first step at or beyond 10 % / 90 %, -1 before

    def sample(self, k, p, peak):
        e = p - self.p_d[k][:, None]
        self.sq_err += e * e
        for name, value in peak.items():
            np.maximum(self.peaks[name], value, out=self.peaks[name])
        if self.target is not None:
            self._step_response(k, p)
        self.samples += 1

    def forces(self, u, u_command):
        self.energy += (u * u).sum(axis=0)
        self.saturated += (u_command != u).any(axis=0)

    def _step_response(self, k, p):
        if self.first is None:                 # the first sample is the start value y0
            self.y0 = p.copy()
            self.step = self.target - self.y0
            self.direction = np.sign(self.step)
            self.furthest = np.full(p.shape, -np.inf)
            self.first = [np.full(p.shape, -1) for _ in RISE_LIMITS]
            self.pending = True
        np.maximum(self.furthest, self.direction * (p - self.target), out=self.furthest)
        if self.pending:
            with np.errstate(divide="ignore", invalid="ignore"):
                progress = (p - self.y0) / self.step        # 0 at the start, 1 at the target
            for limit, first in zip(RISE_LIMITS, self.first):
                np.copyto(first, k, where=(first < 0) & (progress >= limit))
            if k % 32 == 0:                     # every crossing found: stop looking
                self.pending = not all((first >= 0).all() for first in self.first)

    def results(self, finished=None):
        """One :func:`run_metrics` dictionary per copy (``None`` where ``finished`` is False)."""
        n, axes = self.samples, self.axes
        per_axis = np.sqrt(self.sq_err / n)
        combined = np.sqrt((per_axis ** 2).sum(axis=0))
        energy, saturation = self.energy / n, self.saturated / n
        peaks = {name: (_tilt_from_s(v) if name == "tilt" else v) for name, v in self.peaks.items()}
        rise = over = None
        if self.target is not None:
            lower, upper = self.first
            reached = (upper >= 0) & (self.step != 0)
            rise = np.where(reached, self.t[np.maximum(upper, 0)] - self.t[np.maximum(lower, 0)],
                            np.nan)
            with np.errstate(divide="ignore", invalid="ignore"):
                over = np.where(self.step != 0,
                                100.0 * np.maximum(self.furthest, 0.0) / np.abs(self.step), np.nan)
        number = lambda x: None if np.isnan(x) else float(x)
        out = []
        for i in range(self.n):
            if finished is not None and not finished[i]:
                out.append(None)
                continue
            out.append({
                "rise_time": {a: None if rise is None else number(rise[j, i])
                              for j, a in enumerate(axes)},
                "overshoot_pct": {a: None if over is None else number(over[j, i])
                                  for j, a in enumerate(axes)},
                "rmse": {**{a: float(per_axis[j, i]) for j, a in enumerate(axes)},
                         "combined": float(combined[i])},
                "energy": float(energy[i]),
                "saturation": float(saturation[i]),
                "peak_attitude": {name: float(v[i]) for name, v in peaks.items()},
            })
        return out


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
