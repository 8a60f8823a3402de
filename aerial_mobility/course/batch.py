"""Batch runs of an experiment: N copies (seeds, gain-grid cells) at once.

With :mod:`aerial_mobility.instructor.vectorized` present (the instructor's tree) the
copies are stepped together in numpy arrays; without it (the student
release) they are run one after the other on the scalar vehicles, with seeds
``seed, seed + 1, ...`` -- slower, same interface, and then the numbers are
exactly those of the single runs with those seeds.
"""
import numpy as np

from .. import metrics
from .runs import AXES, DISTURBANCES, make_robot
from .simulation import CONTROLLERS, sample_reference, simulate

try:
    from ..instructor import vectorized
except ImportError:           # the student release: no vectorised control laws
    vectorized = None


class BatchLog:
    """Samples of a batch run: ``p[k, i]`` is copy i before step k (like ``RunLog``)."""

    def __init__(self, t, ref, p, u, u_cmd, diverged_step):
        self.t, self.ref, self.p, self.u, self.u_cmd = t, ref, p, u, u_cmd
        self.diverged_step = diverged_step          # (N,) step of divergence, -1 if none


class ScalarLoop:
    """The batch interface over N scalar vehicles (used where ``vectorized`` is absent).

    Copy i is ``make_robot(run, seed + i)`` with copy i's gains.
    """

    def __init__(self, run, n, seed=None, gains=None):
        self.n, self.run = n, run
        self.robots = [make_robot(run, None if seed is None else seed + i) for i in range(n)]
        for name, values in (gains or {}).items():
            values = np.broadcast_to(np.asarray(values, dtype=float), (n,))
            for robot, value in zip(self.robots, values):
                setattr(robot, name, float(value))
        self.dt = self.robots[0].dt

    def _each(name):
        """An attribute read from the first vehicle and set on all of them."""
        return property(lambda self: getattr(self.robots[0], name),
                        lambda self, value: [setattr(r, name, value) for r in self.robots])

    sigma_t = _each("sigma_t")
    sigma_r = _each("sigma_r")


def make_batch(run, n, seed=None, noise=None, gains=None):
    """The batch vehicle of an :class:`~aerial_mobility.course.experiments.Run`: ``n`` copies with
    the run's settings, optionally overriding gains with (N,) arrays."""
    if vectorized is None:
        if noise is not None:
            raise ValueError("injected noise needs aerial_mobility.instructor.vectorized")
        return ScalarLoop(run, n, seed, gains)
    if run.vehicle == "2d":
        batch = vectorized.Quadrotor2DBatch(n, seed, noise)
    else:
        adaptive = run.controller if run.controller in ("integral", "l1") else "integral"
        batch = vectorized.QuadrotorBatch(n, seed, noise, adaptive=adaptive)
    settings = dict(run.settings)
    if "Q_lqr" in settings or "R_lqr" in settings:
        batch.set_lqr(settings.pop("Q_lqr", batch._proto.Q_lqr),
                      settings.pop("R_lqr", batch._proto.R_lqr))
    if "A_s" in settings or "lpf_alpha" in settings:
        batch.set_l1(settings.pop("A_s", batch._proto.A_s),
                     settings.pop("lpf_alpha", batch._proto.lpf_alpha))
    theta0 = settings.pop("theta", None)
    batch.set_gains(**settings)
    if gains:
        batch.set_gains(**gains)
    if theta0 is not None:
        batch.theta = np.full(n, float(theta0))
    return batch


def _loop(run, loop, steps):
    """Run the copies of a :class:`ScalarLoop` one by one with :func:`simulate`."""
    dim, n_u = len(AXES[run.vehicle]), (2 if run.vehicle == "2d" else 4)
    p = np.full((steps, loop.n, dim), np.nan)
    u, u_cmd = np.full((steps, loop.n, n_u), np.nan), np.full((steps, loop.n, n_u), np.nan)
    diverged_step = np.full(loop.n, -1)
    for i, robot in enumerate(loop.robots):
        log = simulate(robot, CONTROLLERS[run.vehicle, run.controller], run.trajectory,
                       run.total_time, DISTURBANCES[run.disturbance])
        k = len(log.t)
        p[:k, i], u[:k, i], u_cmd[:k, i] = log.p, log.u, log.u_cmd
        if log.diverged:
            diverged_step[i] = k
    return p, u, u_cmd, diverged_step


def simulate_batch(run, n, seed=None, noise=None, gains=None, batch=None):
    """Simulate ``n`` copies of ``run`` together (the batch counterpart of ``execute``).

    Parameters
    ----------
    run : experiments.Run
    n : int
        Number of copies (seeds, gain-grid cells, ...).
    seed : int or None
        Seed of the batch's noise generator.
    noise : callable ``step -> (velocity draws, rate draws)`` or None
        Injected noise (used by the agreement test).
    gains : dict of name -> (N,) array, optional
        Per-copy gains (gain sweeps).
    batch : a batch from :func:`make_batch`, optional (instead of the four above)

    Returns
    -------
    BatchLog
    """
    batch = batch or make_batch(run, n, seed, noise, gains)
    n = batch.n
    steps = int(run.total_time / batch.dt + 1)
    t = np.arange(steps) * batch.dt
    ref, d = sample_reference(run.trajectory, DISTURBANCES[run.disturbance], t)
    if isinstance(batch, ScalarLoop):
        return BatchLog(t, ref, *_loop(run, batch, steps))
    control = CONTROLLERS[run.vehicle, run.controller]   # the scalar dispatch serves both
    dim, n_u = (2, 2) if run.vehicle == "2d" else (3, 4)
    p, u, u_cmd = np.empty((steps, n, dim)), np.empty((steps, n, n_u)), np.empty((steps, n, n_u))
    diverged_step = np.full(n, -1)
    with np.errstate(all="ignore"):                 # diverged copies may produce NaN
        for k in range(steps):
            p[k] = batch.p
            if d is not None:
                batch.d = np.broadcast_to(d[k], (n, 3))
            u_cmd[k] = control(batch, ref, k)
            batch.dynamics(u_cmd[k])
            u[k] = batch.u
            newly = batch.diverged() & (diverged_step < 0)
            diverged_step[newly] = k + 1
    return BatchLog(t, ref, p, u, u_cmd, diverged_step)


def batch_metrics(run, blog):
    """Per-copy metric dictionaries (``None`` for a copy that diverged)."""
    axes = AXES[run.vehicle]
    out = []
    for i in range(blog.p.shape[1]):
        if blog.diverged_step[i] >= 0:
            out.append(None)
            continue
        out.append(metrics.run_metrics(blog.t, blog.p[:, i], blog.ref.p, blog.u[:, i], axes,
                                       run.trajectory.step_target, blog.u_cmd[:, i]))
    return out
