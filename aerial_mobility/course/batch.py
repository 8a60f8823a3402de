"""Batch runs of an experiment: N copies (seeds, gain-grid cells) at once.

With :mod:`aerial_mobility.instructor.vectorized` present (the instructor's tree) the
copies are stepped together in numpy arrays; without it (the student
release) they are run one after the other on the scalar vehicles, with seeds
``seed, seed + 1, ...`` -- slower, same interface, and then the numbers are
exactly those of the single runs with those seeds.

How a large batch runs (issue 14):

- **Chunks.** The copies are split into chunks of at most :data:`CHUNK` copies (equal
  lengths, :func:`chunk_bounds`), each its own batch vehicle: its arrays stay in the core's cache, and its noise
  comes from its own stream, ``SeedSequence(seed).spawn(...)`` child number c for chunk c.
  So copy i's numbers depend on the seed and on N, never on how the chunks are scheduled.
- **Both cores.** With :data:`WORKERS` > 1 the chunks are stepped in that many worker
  processes (each takes the next chunk, steps it through the run and sends back its metrics
  and final state). Threads would share one interpreter: numpy releases the GIL inside each
  call, but the step is a few hundred calls of microseconds, and handing the GIL back and
  forth between two threads after every one made two threads slower than one here. No
  BLAS call is made in the step.
- **Metrics as the batch runs.** Each chunk accumulates the metrics sample by sample
  (:class:`~aerial_mobility.metrics.RunningMetrics`): memory is O(N), whatever the horizon.
  ``keep_log=True`` also keeps every sample (tests, or to draw the copies).
"""
import concurrent.futures
import multiprocessing
import os

import numpy as np

from .. import metrics
from .runs import AXES, DISTURBANCES, make_robot
from .simulation import CONTROLLERS, sample_reference, simulate

try:
    from ..instructor import vectorized
except ImportError:           # the student release: no vectorised control laws
    vectorized = None
_package = lambda module_file: os.path.dirname(os.path.dirname(os.path.abspath(module_file)))
if vectorized is not None and _package(vectorized.__file__) != _package(__file__):
    vectorized = None         # another tree's (an editable install's): not this tree's laws

CHUNK = 5000                  # most copies per chunk: rows of <= 40 kB, a working set near the 2 MB L2
WORKERS = min(2, os.cpu_count() or 1)


class BatchLog:
    """What a batch run returns.

    ``metrics`` holds one :func:`~aerial_mobility.metrics.run_metrics` dictionary per copy
    (``None`` for a copy that diverged), ``diverged_step`` (N,) the step after which copy i
    was seen diverged (-1 if never). With ``keep_log`` the samples too: ``p[k, i]`` is copy i
    before step k (like ``RunLog``), ``u``/``u_cmd`` the forces applied/commanded at step k,
    ``attitude`` the peak-attitude signals (2D ``theta``, ``omega``; 3D ``quaternion``);
    otherwise those are ``None``.
    """

    def __init__(self, t, ref, diverged_step, metrics, p=None, u=None, u_cmd=None,
                 attitude=None):
        self.t, self.ref, self.p, self.u, self.u_cmd = t, ref, p, u, u_cmd
        self.diverged_step = diverged_step
        self.metrics = metrics
        self.attitude = attitude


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


class Chunks:
    """N copies as consecutive chunks of batch vehicles, used like one batch vehicle.

    Setting ``sigma_t``/``sigma_r`` sets every chunk; ``set_gains``, ``set_l1`` and
    ``set_lqr`` take per-copy values for all N copies; reading a state (``p``, ``q``,
    ``theta``, ...) gives all N copies, chunks concatenated.
    """

    def __init__(self, vehicles):
        self.__dict__["vehicles"] = vehicles
        self.__dict__["bounds"] = np.cumsum([0] + [v.n for v in vehicles])
        self.__dict__["n"] = int(self.bounds[-1])
        self.__dict__["dt"] = vehicles[0].dt

    def _slices(self, value):
        """Copy i's value for each chunk: a per-copy (N, ...) array, a list, or one value."""
        if isinstance(value, (list, tuple)) and len(value) == self.n and np.ndim(value) != 1:
            return [value[lo:hi] for lo, hi in zip(self.bounds[:-1], self.bounds[1:])]
        array = np.asarray(value)
        if array.ndim >= 1 and array.shape[0] == self.n and self.n > 1:
            return [array[lo:hi] for lo, hi in zip(self.bounds[:-1], self.bounds[1:])]
        return [value] * len(self.vehicles)

    def set_gains(self, **gains):
        for name, value in gains.items():
            for vehicle, part in zip(self.vehicles, self._slices(value)):
                vehicle.set_gains(**{name: part})

    def set_l1(self, A_s, lpf_alpha):
        for vehicle, a, alpha in zip(self.vehicles, self._slices(A_s), self._slices(lpf_alpha)):
            vehicle.set_l1(a, alpha)

    def set_lqr(self, Q_list, R_list):
        # one (Q, R) for all (a diagonal or a matrix), or a list of one per copy
        single = lambda x: np.ndim(x[0]) == 0 or np.ndim(x) == 2
        split = lambda x: [x] * len(self.vehicles) if single(x) else self._slices(list(x))
        Qs, Rs = split(Q_list), split(R_list)
        for vehicle, Q, R in zip(self.vehicles, Qs, Rs):
            vehicle.set_lqr(Q, R)

    def __getattr__(self, name):
        parts = [getattr(v, name) for v in self.vehicles]
        if isinstance(parts[0], np.ndarray) and parts[0].ndim >= 1:
            return np.concatenate(parts)
        return parts[0]

    def __setattr__(self, name, value):
        for vehicle in self.vehicles:
            setattr(vehicle, name, value)


def _noise_slice(noise, lo, hi):
    """Injected noise ``step -> (N, k) draws`` restricted to copies lo..hi."""
    return lambda step: tuple(np.asarray(x)[lo:hi] for x in noise(step))


def chunk_bounds(n, chunk=None):
    """Where the chunks of ``n`` copies start and end: ``ceil(n / CHUNK)`` chunks of equal
    length (within one), at most :data:`CHUNK` each -- a function of ``n`` alone."""
    count = max(1, -(-n // (chunk or CHUNK)))
    return [n * i // count for i in range(count + 1)]


def make_batch(run, n, seed=None, noise=None, gains=None):
    """The batch vehicle of an :class:`~aerial_mobility.course.experiments.Run`: ``n`` copies with
    the run's settings, optionally overriding gains with (N,) arrays.

    With the vectorised module: :class:`Chunks` (:func:`chunk_bounds`), chunk c's
    noise seeded with child c of ``SeedSequence(seed)``; without it: a :class:`ScalarLoop`.
    """
    if vectorized is None:
        if noise is not None:
            raise ValueError("injected noise needs aerial_mobility.instructor.vectorized")
        return ScalarLoop(run, n, seed, gains)
    bounds = chunk_bounds(n)
    streams = np.random.SeedSequence(seed).spawn(len(bounds) - 1)
    vehicles = []
    for lo, hi, stream in zip(bounds[:-1], bounds[1:], streams):
        part = None if noise is None else _noise_slice(noise, lo, hi)
        if run.vehicle == "2d":
            vehicles.append(vectorized.Quadrotor2DBatch(hi - lo, stream, part))
        else:
            adaptive = run.controller if run.controller in ("integral", "l1") else "integral"
            vehicles.append(vectorized.QuadrotorBatch(hi - lo, stream, part, adaptive=adaptive))
    batch = Chunks(vehicles)
    settings = dict(run.settings)
    proto = vehicles[0]._proto
    if "Q_lqr" in settings or "R_lqr" in settings:
        batch.set_lqr(settings.pop("Q_lqr", proto.Q_lqr), settings.pop("R_lqr", proto.R_lqr))
    if "A_s" in settings or "lpf_alpha" in settings:
        batch.set_l1(settings.pop("A_s", proto.A_s), settings.pop("lpf_alpha", proto.lpf_alpha))
    theta0 = settings.pop("theta", None)
    batch.set_gains(**settings)
    if gains:
        batch.set_gains(**gains)
    if theta0 is not None:
        for vehicle in vehicles:
            vehicle.theta = np.full(vehicle.n, float(theta0))
    return batch


def _loop(run, loop, steps, keep_log):
    """Run the copies of a :class:`ScalarLoop` one by one with :func:`simulate`."""
    axes = AXES[run.vehicle]
    dim, n_u = len(axes), (2 if run.vehicle == "2d" else 4)
    if keep_log:
        p = np.full((steps, loop.n, dim), np.nan)
        u, u_cmd = np.full((steps, loop.n, n_u), np.nan), np.full((steps, loop.n, n_u), np.nan)
    diverged_step, per_copy = np.full(loop.n, -1), []
    for i, robot in enumerate(loop.robots):
        log = simulate(robot, CONTROLLERS[run.vehicle, run.controller], run.trajectory,
                       run.total_time, DISTURBANCES[run.disturbance])
        k = len(log.t)
        if keep_log:
            p[:k, i], u[:k, i], u_cmd[:k, i] = log.p, log.u, log.u_cmd
        if log.diverged:
            diverged_step[i] = k
            per_copy.append(None)
        else:
            per_copy.append(log.metrics(axes, run.trajectory.step_target))
    if keep_log:
        return diverged_step, per_copy, dict(p=p, u=u, u_cmd=u_cmd)
    return diverged_step, per_copy, {}


def _run_chunk(run, vehicle, ref, d, t, keep_log):
    """Step one chunk through the whole run; returns ``(out, vehicle)``, ``out`` holding the
    chunk's per-copy metrics, divergence steps and, with ``keep_log``, its samples."""
    control = CONTROLLERS[run.vehicle, run.controller]   # the scalar dispatch serves both
    n, steps = vehicle.n, len(t)
    peaks = ("theta", "omega") if run.vehicle == "2d" else ("tilt",)
    running = metrics.RunningMetrics(t, ref.p, AXES[run.vehicle], run.trajectory.step_target,
                                     n, peaks)
    diverged_step = np.full(n, -1)
    log = None
    if keep_log:
        dim, n_u = vehicle._p.shape[0], vehicle._u.shape[0]
        log = dict(p=np.empty((steps, n, dim)), u=np.empty((steps, n, n_u)),
                   u_cmd=np.empty((steps, n, n_u)))
        log.update({"theta": np.empty((steps, n)), "omega": np.empty((steps, n))}
                   if run.vehicle == "2d" else {"quaternion": np.empty((steps, n, 4))})
    with np.errstate(all="ignore"):              # diverged copies may produce NaN
        for k in range(steps):
            if d is not None:
                vehicle.d = d[k]
            running.sample(k, vehicle._p, vehicle.peak_signals())
            if keep_log:
                log["p"][k] = vehicle.p
                if run.vehicle == "2d":
                    log["theta"][k], log["omega"][k] = vehicle.theta, vehicle.omega
                else:
                    log["quaternion"][k] = vehicle.q
            u_cmd = control(vehicle, ref, k)
            vehicle.dynamics(u_cmd)
            running.forces(vehicle._u, u_cmd.T)
            if keep_log:
                log["u"][k], log["u_cmd"][k] = vehicle.u, u_cmd
            ok = vehicle.flip_free()                 # cheap: flipped or not finite
            if not ok.all():
                diverged_step[~ok & (diverged_step < 0)] = k + 1
        late = vehicle.diverged() & (diverged_step < 0)    # anything the cheap test missed
    diverged_step[late] = steps
    out = dict(metrics=running.results(finished=diverged_step < 0),
               diverged_step=diverged_step, log=log)
    return out, vehicle


def _call(job):
    function, args = job
    return function(*args)


def run_parallel(function, jobs, workers=None):
    """``[function(*args) for args in jobs]``, in ``workers`` processes (default
    :data:`WORKERS`) when there are several jobs; results in the order of ``jobs``.

    Each job runs whole in one process, so its result does not depend on the number of
    workers. ``function`` and the arguments must pickle (worker processes are forked where
    the platform can, else spawned).
    """
    workers = min(WORKERS if workers is None else int(workers), len(jobs))
    if workers <= 1:
        return [function(*args) for args in jobs]
    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("fork" if "fork" in methods else None)
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
        return list(pool.map(_call, [(function, args) for args in jobs]))


def simulate_batch(run, n, seed=None, noise=None, gains=None, batch=None, keep_log=False,
                   workers=None):
    """Simulate ``n`` copies of ``run`` together (the batch counterpart of ``execute``).

    Parameters
    ----------
    run : experiments.Run
    n : int
        Number of copies (seeds, gain-grid cells, ...).
    seed : int or None
        Seed of the batch's noise streams.
    noise : callable ``step -> (velocity draws, rate draws)`` or None
        Injected noise, (N, k) arrays (used by the agreement tests).
    gains : dict of name -> (N,) array, optional
        Per-copy gains (gain sweeps).
    batch : a batch from :func:`make_batch`, optional (instead of the four above)
    keep_log : bool
        Keep every sample (memory N x steps); the metrics never need them.
    workers : int, optional
        Processes stepping the chunks (default :data:`WORKERS`; 1 with injected noise); the
        numbers do not depend on it.

    Returns
    -------
    BatchLog
    """
    batch = batch or make_batch(run, n, seed, noise, gains)
    steps = int(run.total_time / batch.dt + 1)
    t = np.arange(steps) * batch.dt
    ref, d = sample_reference(run.trajectory, DISTURBANCES[run.disturbance], t)
    if isinstance(batch, ScalarLoop):
        diverged_step, per_copy, log = _loop(run, batch, steps, keep_log)
        return BatchLog(t, ref, diverged_step, per_copy, **log)
    if any(vehicle.noise is not None for vehicle in batch.vehicles):
        workers = 1                               # injected noise is a local function
    results = run_parallel(_run_chunk, [(run, vehicle, ref, d, t, keep_log)
                                        for vehicle in batch.vehicles], workers)
    outs = [out for out, _ in results]
    batch.vehicles[:] = [vehicle for _, vehicle in results]   # the final states
    per_copy = [m for out in outs for m in out["metrics"]]
    diverged_step = np.concatenate([out["diverged_step"] for out in outs])
    if not keep_log:
        return BatchLog(t, ref, diverged_step, per_copy)
    joined = {name: np.concatenate([out["log"][name] for out in outs], axis=1)
              for name in outs[0]["log"]}
    attitude = {name: joined.pop(name) for name in ("theta", "omega", "quaternion")
                if name in joined}
    return BatchLog(t, ref, diverged_step, per_copy, attitude=attitude, **joined)


def batch_metrics(run, blog):
    """Per-copy metric dictionaries (``None`` for a copy that diverged), computed as it ran."""
    return blog.metrics


def logged_metrics(run, blog):
    """The same metrics computed afterwards from the samples of a ``keep_log=True`` run
    (today's computation, :func:`~aerial_mobility.metrics.run_metrics` per copy)."""
    axes = AXES[run.vehicle]
    out = []
    for i in range(blog.p.shape[1]):
        if blog.diverged_step[i] >= 0:
            out.append(None)
            continue
        attitude = {name: x[:, i] for name, x in (blog.attitude or {}).items()}
        out.append(metrics.run_metrics(blog.t, blog.p[:, i], blog.ref.p, blog.u[:, i], axes,
                                       run.trajectory.step_target, blog.u_cmd[:, i],
                                       **attitude))
    return out
