"""The simulation loop shared by every experiment: reference -> controller ->
vehicle, logged, with divergence detection.

A *controller* is a function ``control(robot, ref, k) -> u`` that reads the
reference samples ``ref`` (a :class:`~aerial_mobility.trajectories.Reference`
sampled on the whole time grid) at step ``k``; :data:`CONTROLLERS` lists the
ones of the assignment.
"""
import math
from dataclasses import dataclass, field

import numpy as np

from ..math_utils import R_to_euler_rpy, quat_to_R
from ..quadrotor_2d import Quadrotor_2D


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


class Diverged(Exception):
    """The state became non-finite or the vehicle flipped over."""


@dataclass
class RunLog:
    """Samples of one run: ``t[k]`` and the state *before* step k, the force
    commanded and applied at step k, and the reference at ``t[k]``."""
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    attitude: np.ndarray       # 2D: theta (N,); 3D: roll, pitch, yaw (N, 3)
    omega: np.ndarray          # 2D: (N,); 3D: body rates (N, 3)
    quaternion: np.ndarray     # 3D: (N, 4); 2D: None
    u: np.ndarray              # applied (clipped) rotor forces (N, k)
    u_cmd: np.ndarray          # commanded rotor forces (N, k)
    ref: object                # Reference sampled on t
    d_hat: np.ndarray = None   # 3D disturbance estimate (N, 3)
    diverged: str = None       # message, when the run stopped early
    extra: dict = field(default_factory=dict)


def check_state(robot):
    """Raise :class:`Diverged` naming the quantity when the state is unusable."""
    planar = isinstance(robot, Quadrotor_2D)
    values = (("p", robot.p), ("v", robot.v), ("theta" if planar else "q",
                                                robot.theta if planar else robot.q),
              ("omega", robot.omega))
    # one sum per step is enough to see a NaN or inf (a Python sum of the components is
    # the cheapest on these small arrays); the names are needed only then
    if not math.isfinite(sum(sum(np.ravel(value).tolist()) for _, value in values)):
        name = next(name for name, value in values if not np.all(np.isfinite(value)))
        raise Diverged(f"{name} is not finite")
    if planar:
        if abs(robot.theta) > math.pi / 2:
            raise Diverged(f"flipped over: |theta| = {abs(robot.theta):.3g} rad > pi/2")
    elif robot.R[2, 2] < 0:
        raise Diverged(f"flipped over: body z points down (R[2,2] = {robot.R[2, 2]:.3g})")


def sample_reference(trajectory, disturbance, t):
    """The reference on the whole time grid ``t`` (every field with a leading time axis,
    feed-forward and yaw included) and the disturbance samples ``(N, 3)`` or None."""
    ref = trajectory.update(t)
    for name in ("omega_d", "tau_d", "yaw"):
        setattr(ref, name, np.broadcast_to(getattr(ref, name), t.shape))
    d = None if disturbance is None else np.broadcast_to(disturbance(t), t.shape + (3,))
    return ref, d


def simulate(robot, control, trajectory, total_time, disturbance=None):
    """Run ``total_step = int(total_time/dt + 1)`` steps from the robot's current state.

    Parameters
    ----------
    robot : Quadrotor_2D or Quadrotor
    control : callable ``(robot, ref, k) -> u``
    trajectory : object with ``update(t)`` (vectorised over t)
    total_time : float (s)
    disturbance : callable ``t -> (N, 3)`` or None (3D only), set in ``robot.d``

    Returns
    -------
    RunLog
        Truncated at the failing step, with ``diverged`` set, if the state
        becomes non-finite or the vehicle flips.
    """
    n = int(total_time / robot.dt + 1)
    t = robot.t + np.arange(n) * robot.dt
    planar = isinstance(robot, Quadrotor_2D)
    ref, d = sample_reference(trajectory, disturbance, t)

    dim, n_u = (2, 2) if planar else (3, 4)
    p, v = np.empty((n, dim)), np.empty((n, dim))
    att = np.empty(n) if planar else np.empty((n, 3))
    om = np.empty(n) if planar else np.empty((n, 3))
    quat = None if planar else np.empty((n, 4))
    d_hat = None if planar else np.empty((n, 3))
    u, u_cmd = np.empty((n, n_u)), np.empty((n, n_u))
    message = None
    for k in range(n):
        p[k], v[k], om[k] = robot.p, robot.v, robot.omega
        if planar:
            att[k] = robot.theta
        else:
            quat[k] = robot.q
            if d is not None:
                robot.d = d[k]
        u_cmd[k] = control(robot, ref, k)
        robot.dynamics(u_cmd[k])
        u[k] = robot.u
        if not planar:
            d_hat[k] = robot.d_hat
        try:
            check_state(robot)
        except Diverged as exc:
            message = f"diverged at step {k + 1} (t = {robot.t:.2f} s): {exc}"
            n = k + 1
            break
    if not planar:
        att[:n] = R_to_euler_rpy(quat_to_R(quat[:n]))
        d_hat = d_hat[:n]
    cut = slice(0, n)
    for name in ("p", "v", "a", "j", "s", "omega_d", "tau_d", "yaw"):
        value = getattr(ref, name)
        if isinstance(value, np.ndarray) and value.shape[:1] == t.shape:
            setattr(ref, name, value[cut])
    return RunLog(t[cut], p[cut], v[cut], att[cut], om[cut], None if planar else quat[cut],
                  u[cut], u_cmd[cut], ref, d_hat, message)
