"""The simulation loop shared by every experiment: reference -> controller ->
vehicle, logged, with divergence detection. The loop knows no vehicle: each
vehicle says what its log samples (``LOGGED``, ``log_record``) and when its
state can no longer be simulated (``divergence()``).

A *controller* is a function ``control(robot, ref, k) -> u`` that reads the
reference samples ``ref`` (a :class:`~aerial_mobility.trajectories.Reference`
sampled on the whole time grid) at step ``k``; :data:`CONTROLLERS` lists the
ones of the assignment.
"""
from dataclasses import dataclass

import numpy as np

from .. import metrics


# --------------------------------------------------------------- controllers
def cascaded_2d(robot, ref, k):
    return robot.cascaded_control(ref.p[k], ref.v[k], ref.a[k], ref.omega_d[k], ref.tau_d[k])


def lqr_2d(robot, ref, k):
    return robot.linear_control(ref.p[k])


def cascaded_3d(robot, ref, k):
    return robot.cascaded_control(ref.p[k], ref.v[k], ref.a[k], ref.yaw[k])


def adaptive_3d(robot, ref, k):
    return robot.adaptive_control(ref.p[k], ref.v[k], ref.a[k], ref.yaw[k])


CONTROLLERS = {
    ("2d", "cascaded"): cascaded_2d,
    ("2d", "lqr"): lqr_2d,
    ("3d", "cascaded"): cascaded_3d,
    ("3d", "integral"): adaptive_3d,
    ("3d", "l1"): adaptive_3d,
}


@dataclass
class RunLog:
    """Samples of one run: ``t[k]`` and the state *before* step k, the force
    commanded and applied at step k, and the reference at ``t[k]``."""
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    attitude: np.ndarray       # 2D: theta (N,); 3D: roll, pitch, yaw (N, 3)
    omega: np.ndarray          # 2D: (N,); 3D: body rates (N, 3)
    u: np.ndarray              # applied (clipped) rotor forces (N, k)
    u_cmd: np.ndarray          # commanded rotor forces (N, k)
    ref: object                # Reference sampled on t
    d: np.ndarray = None       # 3D disturbance acceleration (N, 3), None without one
    quaternion: np.ndarray = None   # 3D: (N, 4)
    d_hat: np.ndarray = None   # 3D disturbance estimate (N, 3)
    diverged: str = None       # message, when the run stopped early

    def metrics(self, axes, step_target=None):
        """The run's metrics (:func:`aerial_mobility.metrics.run_metrics`) from this log;
        the peak attitude from the quaternion in 3D, from theta and omega in 2D."""
        attitude = ({"quaternion": self.quaternion} if self.quaternion is not None
                    else {"theta": self.attitude, "omega": self.omega})
        return metrics.run_metrics(self.t, self.p, self.ref.p, self.u, axes, step_target,
                                   self.u_cmd, **attitude)


def sample_reference(trajectory, disturbance, t):
    """The reference on the whole time grid ``t`` (every field with a leading time axis,
    feed-forward and yaw included) and the disturbance samples ``(N, 3)`` or None."""
    ref = trajectory.update(t)
    for name in ("omega_d", "tau_d", "yaw"):
        setattr(ref, name, np.broadcast_to(getattr(ref, name), t.shape))
    d = None if disturbance is None else np.broadcast_to(disturbance(t), t.shape + (3,))
    return ref, d


def simulate(robot, control, trajectory, total_time=None, disturbance=None):
    """Run ``robot.total_step`` steps from the robot's current state.

    Parameters
    ----------
    robot : Quadrotor_2D or Quadrotor
        Its ``LOGGED`` attributes are sampled before every step; its
        ``divergence()`` is asked after every step.
    control : callable ``(robot, ref, k) -> u``
    trajectory : object with ``update(t)`` (vectorised over t)
    total_time : float, s, optional
        Sets ``robot.total_time`` first (checked by the vehicle).
    disturbance : callable ``t -> (N, 3)`` or None (3D only), set in ``robot.d``

    Returns
    -------
    RunLog
        Truncated at the failing step, with ``diverged`` set, if the state
        becomes non-finite or the vehicle flips.
    """
    if total_time is not None:
        robot.total_time = total_time
    n = robot.total_step
    t = robot.t + np.arange(n) * robot.dt
    ref, d = sample_reference(trajectory, disturbance, t)
    samples = {name: np.empty((n,) + np.shape(getattr(robot, name))) for name in robot.LOGGED}
    u = np.empty((n,) + np.shape(robot.u))
    u_cmd = np.empty_like(u)
    message = None
    for k in range(n):
        for name, log in samples.items():
            log[k] = getattr(robot, name)
        if d is not None:
            robot.d = d[k]
        u_cmd[k] = control(robot, ref, k)
        robot.dynamics(u_cmd[k])
        u[k] = robot.u
        problem = robot.divergence()
        if problem:
            message = f"diverged at step {k + 1} (t = {robot.t:.2f} s): {problem}"
            n = k + 1
            break
    cut = slice(0, n)
    for name in ("p", "v", "a", "j", "s", "omega_d", "tau_d", "yaw"):
        value = getattr(ref, name)
        if isinstance(value, np.ndarray) and value.shape[:1] == t.shape:
            setattr(ref, name, value[cut])
    record = type(robot).log_record({name: log[cut] for name, log in samples.items()})
    return RunLog(t=t[cut], u=u[cut], u_cmd=u_cmd[cut], ref=ref,
                  d=None if d is None else d[cut], diverged=message, **record)
