"""The 3D quadrotor of Part B (z up) with cascaded and adaptive controllers.

State: position ``p``, velocity ``v`` (world frame), attitude quaternion ``q``
``[w, x, y, z]`` with its rotation matrix ``R`` (body to world), body-frame
angular velocity ``omega``.

Student-facing: the model (B-1), cascaded control on SO(3) (B-2) and the two
disturbance estimators of adaptive control (B-3) are the assignment's "..."
parts; each method's docstring gives its problem, the equations and a hint.
This file mirrors the planar :mod:`aerial_mobility.quadrotor_2d`.
"""
import math

import numpy as np

from . import validation
from .math_utils import (R_to_euler_rpy, axis_angle_to_R, cross, norm, quat_integrate,
                         quat_to_R, rot_z, vee)
from .validation import Gain, Horizon

E3 = np.array([0.0, 0.0, 1.0])
ZERO3 = np.zeros(3)


class Quadrotor:
    """3D quadrotor (Crazyflie-sized), forward-Euler simulation.

    Parameters
    ----------
    seed : int or None
        Seed of the vehicle's own ``numpy.random.Generator`` (process noise).

    Attributes
    ----------
    p, v : ndarray (3,)
        Position (m) and velocity (m/s), world frame.
    q : ndarray (4,)
        Attitude quaternion ``[w, x, y, z]``; ``R`` (3x3) is the same attitude.
    omega : ndarray (3,)
        Angular velocity (rad/s), body frame.
    euler_rpy : ndarray (3,)
        Roll, pitch, yaw (rad) of ``R``.
    u : ndarray (4,)
        Rotor forces (N) applied in the last step, after clipping.
    d, d_hat : ndarray (3,)
        Disturbance acceleration (m/s^2) added to v' and its estimate.
    """

    K_P = Gain()      # position, 1/s^2 (hint range 1-10)
    K_D = Gain()      # velocity, 1/s (hint range 1-10)
    K_Ptau = Gain()   # attitude, 1/s^2 (hint range 10-200)
    K_Dtau = Gain()   # attitude rate, 1/s (hint range 10-200)
    total_time = Horizon()   # horizon of a run, s, in (0, 600]
    K_I = Gain()      # integral of position error, 1/s^3 (adaptive = "integral")

    DEFAULT_GAINS = dict(K_P=6.0, K_D=4.0, K_Ptau=150.0, K_Dtau=25.0, K_I=4.0)
    ADAPTIVE_METHODS = ("integral", "l1")

    def __init__(self, seed=None):
        self.m = 0.027                                     # mass, kg
        self.J = np.diag([8.571710e-5, 8.655602e-5, 15.261652e-5])   # inertia, kg m^2
        self.J_inv = np.linalg.inv(self.J)
        self.arm = 0.0325                                  # arm length, m
        self.t2t = 0.006                                   # thrust-to-torque ratio, m
        self.g = 9.81                                      # gravity, m/s^2
        self.gravity = np.array([0.0, 0.0, -self.g])       # gravity vector, m/s^2
        self.dt = 0.01                                     # time step, s
        self.sigma_t = 0.25                                # velocity noise
        self.sigma_r = 0.25                                # angular-velocity noise
        self.umin = 0.0                                    # rotor force limits, N
        self.umax = 0.012 * self.g
        a, k = self.arm, self.t2t
        self.B = np.array([[1.0, 1.0, 1.0, 1.0],
                           [-a, -a, a, a],
                           [-a, a, a, -a],
                           [-k, k, -k, k]])                # [T, tau_x, tau_y, tau_z] = B u
        self.B_inv = np.linalg.inv(self.B)
        self.total_time = 3 * np.pi      # horizon, s (total_step follows it)

        for name, value in self.DEFAULT_GAINS.items():
            setattr(self, name, value)
        self.adaptive = "integral"
        self.A_s = -0.5          # L1 predictor pole a_s (1/s), A_s = a_s I, must be < 0
        self.lpf_alpha = 0.3     # L1 low-pass coefficient in [0, 1)
        self.reset(seed)

    def reset(self, seed=None):
        """Back to the initial state: at rest at the origin, level, hover input.

        The estimators start again too: ``d_hat``, ``int_e_p`` and ``v_hat`` are zero.

        Parameters
        ----------
        seed : int or None
            Reseeds the noise generator; ``reset()`` without one keeps drawing from
            the current stream.
        """
        if seed is not None or not hasattr(self, "rng"):
            self.rng = np.random.default_rng(seed)
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.a = np.zeros(3)
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.R = np.eye(3)
        self.omega = np.zeros(3)
        self.u = np.full(4, self.m * self.g / 4)
        self.d = np.zeros(3)
        self.d_hat = np.zeros(3)
        self.int_e_p = np.zeros(3)        # integral of the position error (m s)
        self.v_hat = np.zeros(3)          # L1 velocity predictor state (m/s)
        self.t = 0.0
        self.step = 0

    @property
    def euler_rpy(self):
        """Roll, pitch, yaw (rad) of ``R`` (computed when read)."""
        return R_to_euler_rpy(self.R)

    @property
    def total_step(self):
        """Samples of a run: ``int(total_time/dt + 1)`` (follows ``total_time``)."""
        return int(self.total_time / self.dt + 1)

    # -- settable parameters with checks (not on the per-step path) --
    @property
    def adaptive(self):
        """Disturbance estimator of ``adaptive_control``: "integral" or "l1"."""
        return self._adaptive

    @adaptive.setter
    def adaptive(self, value):
        if value not in self.ADAPTIVE_METHODS:
            raise validation.InvalidValue(
                "adaptive", f"adaptive must be one of {self.ADAPTIVE_METHODS}, got {value!r}")
        self._adaptive = value

    @property
    def A_s(self):
        """L1 predictor pole a_s (1/s); the predictor matrix is ``a_s I``."""
        return self._A_s

    @A_s.setter
    def A_s(self, value):
        a_s = validation.finite_float("A_s", value)
        if a_s >= 0:
            raise validation.InvalidValue("A_s", f"A_s must be negative (a stable predictor), "
                                                 f"got {a_s:g}")
        self._A_s = a_s
        self._l1_gain = None          # recomputed once by _l1_update for the new A_s

    @property
    def lpf_alpha(self):
        """L1 low-pass coefficient: ``d_hat = alpha d_hat + (1 - alpha) d_new``."""
        return self._lpf_alpha

    @lpf_alpha.setter
    def lpf_alpha(self, value):
        self._lpf_alpha = validation.in_interval("lpf_alpha", value, 0.0, 1.0, high_open=True)

    # ------------------------------------------------------------------ model
    def dynamics(self, u):
        """Problem B-1: advance the 3D model by one forward-Euler step of ``dt``.

        With ``[T, tau_x, tau_y, tau_z] = B u`` (u clipped to [umin, umax] first, and stored):

        - ``p' = v`` (world frame)
        - ``v' = [0, 0, -g] + R [0, 0, T/m] + d`` (world frame; ``d`` the disturbance)
        - ``omega' = J^-1 (tau - omega x J omega)`` (body frame, Euler's equation)

        then ``p += dt v``, ``v += dt v' + dt sigma_t n3``,
        ``q = q (x) exp([0, omega dt / 2])`` (right multiplication: body-frame rate),
        ``R = R(q)``, ``omega += dt omega' + dt sigma_r n3`` (three standard normal
        draws for v first, then three for omega); ``self.a = v'``.

        Hint: every derivative from the state *before* the step (the reference
        printout depends on it); the quaternion helpers are in ``math_utils``.

        Parameters
        ----------
        u : array_like (4,)
            Rotor forces, N.
        """
        u = validation.rotor_forces(u, 4)
        # BEGIN SOLUTION
        self.u = np.minimum(np.maximum(u, self.umin), self.umax)      # clip to the rotor limits
        wrench = self.B @ self.u                     # [T, tau] = B u
        T, tau = wrench[0], wrench[1:]

        pdot = self.v                                                 # p' = v
        vdot = self.gravity + (T / self.m) * self.R[:, 2] + self.d   # R [0,0,T/m] = (T/m) R e3
        omegadot = self.J_inv @ (tau - cross(self.omega, self.J @ self.omega))   # Euler's eq.

        self.p = self.p + self.dt * pdot
        self.v = self.v + self.dt * vdot + self.dt * self.sigma_t * self.rng.standard_normal(3)
        self.q = quat_integrate(self.q, self.omega, self.dt)    # q (x) exp([0, omega dt/2])
        self.R = quat_to_R(self.q)
        self.omega = (self.omega + self.dt * omegadot
                      + self.dt * self.sigma_r * self.rng.standard_normal(3))
        self.a = vdot
        # END SOLUTION
        self.t += self.dt
        self.step += 1

    # ------------------------------------------------------------ controllers
    def cascaded_control(self, p_d, v_d, a_d, yaw_d):
        """Problem B-2: cascaded control, position loop then attitude loop on SO(3).

        - ``f_d = [0, 0, g] + a_d - K_P (p - p_d) - K_D (v - v_d)`` (desired acceleration)
        - ``T = m (R e3) . f_d`` (its projection on the body z axis)
        - desired attitude ``R_d = R_AE R_EB``: ``R_AE`` = rotation about z by ``yaw_d``
          (world A from the yawed frame E); ``z_d = f_d/|f_d|``, ``z_d^E = R_AE^T z_d``,
          ``n = e3 x z_d^E``, ``rho = asin |n|``, ``R_EB`` = rotation about ``n/|n|``
          by ``rho`` (identity when ``|n| = 0``), so that ``R_d e3 = z_d``. Domain:
          ``rho = asin |n|`` holds while f_d points up in frame E (``e3 . z_d^E > 0``,
          the vehicle's working range: rotors only push); ``rho = atan2(|n|, e3 . z_d^E)``
          agrees there and stays true beyond. Graded cases keep f_d up.
        - ``R_e = R_d^T R``, ``alpha = -K_Ptau vee(R_e - R_e^T) - K_Dtau (omega - omega_d)
          + alpha_d`` (here ``omega_d = alpha_d = 0``)
        - ``tau = J alpha + omega x J omega``, ``u = B^-1 [T, tau]``

        Hint: tilt in the yawed frame E, not in the world frame: ``R_AE R_EB`` with a
        world-frame tilt puts the thrust axis off ``f_d`` by the yaw. Guard
        ``|n| = 0`` (no division by zero).

        Reference: T. Lee, M. Leok, N. H. McClamroch, "Geometric tracking control of a
        quadrotor UAV on SE(3)", IEEE CDC 2010 (the attitude error on SO(3)).

        Parameters
        ----------
        p_d, v_d, a_d : array_like (3,)
            Desired position (m), velocity (m/s), acceleration (m/s^2), world frame.
        yaw_d : float, rad
            Desired yaw.

        Returns
        -------
        u : ndarray (4,)
            Rotor forces, N (not clipped: ``dynamics`` clips).
        """
        # BEGIN SOLUTION
        f_d = (-self.gravity + a_d
               - self.K_P * (self.p - p_d) - self.K_D * (self.v - v_d))   # desired accel.
        T = self.m * (self.R[:, 2] @ f_d)                                 # thrust on body z

        z_d = f_d / norm(f_d)                                           # desired thrust axis
        R_AE = rot_z(yaw_d)                                             # yaw: world A <- frame E
        z_d_E = R_AE.T @ z_d                                            # z_d in the yawed frame E
        n = cross(E3, z_d_E)                                            # tilt axis (frame E)
        n_norm = norm(n)
        if n_norm > 1e-12:
            rho = math.asin(min(n_norm, 1.0))
            R_EB = axis_angle_to_R(n / n_norm, rho)                     # tilt e3 onto z_d_E
        else:                                    # f_d along e3: no tilt, no division by 0
            R_EB = np.eye(3)
        R_d = R_AE @ R_EB                                               # R_d e3 = z_d

        R_e = R_d.T @ self.R
        omega_d = alpha_d = ZERO3                                          # no rate feed-forward
        alpha = -self.K_Ptau * vee(R_e - R_e.T) - self.K_Dtau * (self.omega - omega_d) + alpha_d
        tau = self.J @ alpha + cross(self.omega, self.J @ self.omega)     # gyroscopic term
        return self.B_inv @ np.array([T, tau[0], tau[1], tau[2]])        # u = B^-1 [T, tau]
        # END SOLUTION

    def adaptive_control(self, p_d, v_d, a_d, yaw_d):
        """Problem B-3: cascaded control with the disturbance estimate removed.

        ``self.adaptive`` picks the estimator: "integral" (:meth:`_integral_update`)
        or "l1" (:meth:`_l1_update`, :meth:`_l1_predict`). The law is the cascaded
        one with ``f_d`` reduced by ``d_hat``: ``cascaded_control(p_d, v_d, a_d - d_hat, yaw_d)``.

        Parameters
        ----------
        p_d, v_d, a_d : array_like (3,)
            Desired position (m), velocity (m/s), acceleration (m/s^2), world frame.
        yaw_d : float, rad
            Desired yaw.

        Returns
        -------
        u : ndarray (4,)
            Rotor forces, N.
        """
        if self.adaptive == "integral":
            self._integral_update(p_d)
        else:
            self._l1_update()
        u = self.cascaded_control(p_d, v_d, a_d - self.d_hat, yaw_d)   # f_d - d_hat
        if self.adaptive == "l1":
            self._l1_predict(u)
        return u

    def _integral_update(self, p_d):
        """Problem B-3 (integral): ``d_hat = K_I * integral of (p - p_d) dt``.

        Accumulate ``e_p dt`` each step in ``self.int_e_p`` (m s), then
        ``d_hat = K_I int_e_p`` (m/s^2; ``K_I`` in 1/s^3). A plain sum of ``e_p``
        without ``dt`` is the same with ``K_I = K_sum / dt``. ``reset()`` clears it.

        Parameters
        ----------
        p_d : array_like (3,)
            Desired position, m, world frame.
        """
        # BEGIN SOLUTION
        self.int_e_p = self.int_e_p + (self.p - p_d) * self.dt
        self.d_hat = self.K_I * self.int_e_p
        # END SOLUTION

    def _l1_update(self):
        """Problem B-3 (L1): piecewise-constant adaptation law and low-pass filter.

        - ``d_new = -(e^{A_s dt} - I)^-1 A_s e^{A_s dt} (v_hat - v)``
        - ``d_hat = alpha d_hat + (1 - alpha) d_new`` (``alpha = lpf_alpha``)

        With ``A_s = a_s I`` the matrix gain is the scalar
        ``-a_s e^{a_s dt} / (e^{a_s dt} - 1)``: compute it once (cache it in
        ``self._l1_gain``), not every step; ``math.expm1`` gives ``e^x - 1`` without
        cancellation for small ``a_s dt``. ``d_hat``, ``v_hat`` in m/s^2 and m/s, world frame.

        Reference: N. Hovakimyan, C. Cao, "L1 Adaptive Control Theory", SIAM 2010
        (piecewise-constant adaptation law); Z. Wu et al., "L1 Quad: L1 adaptive
        augmentation of geometric control for agile quadrotors", 2023.
        """
        # BEGIN SOLUTION
        if self._l1_gain is None:
            e = math.exp(self.A_s * self.dt)            # expm1: e - 1 without cancellation
            self._l1_gain = -self.A_s * e / math.expm1(self.A_s * self.dt)   # -(e^{A_s dt} - I)^-1 A_s e^{A_s dt}
        d_new = self._l1_gain * (self.v_hat - self.v)
        self.d_hat = self.lpf_alpha * self.d_hat + (1.0 - self.lpf_alpha) * d_new
        # END SOLUTION

    def _l1_predict(self, u):
        """Problem B-3 (L1): one Euler step of the velocity predictor.

        ``v_hat' = [0, 0, -g] + (T/m) R e3 + d_hat + A_s (v_hat - v)``,
        ``v_hat += dt v_hat'``, with ``T`` the thrust the rotors actually produce
        (``u`` clipped to [umin, umax], as ``dynamics`` will apply it).

        Hint: not the commanded thrust: with the command the predictor diverges
        whenever a rotor saturates.

        Parameters
        ----------
        u : ndarray (4,)
            Rotor forces commanded this step, N.
        """
        # BEGIN SOLUTION
        T_applied = self.B[0] @ np.minimum(np.maximum(u, self.umin), self.umax)   # clipped
        v_hat_dot = (self.gravity + (T_applied / self.m) * self.R[:, 2]
                     + self.d_hat + self.A_s * (self.v_hat - self.v))
        self.v_hat = self.v_hat + self.dt * v_hat_dot
        # END SOLUTION

    # ------------------------------ course machinery (not part of the assignment)
    #: The state a run's log samples before every step.
    LOGGED = ("p", "v", "q", "omega", "d_hat")

    @staticmethod
    def log_record(samples):
        """A run log's fields from the logged samples (:data:`LOGGED`)."""
        return {"p": samples["p"], "v": samples["v"], "omega": samples["omega"],
                "attitude": R_to_euler_rpy(quat_to_R(samples["q"])),
                "quaternion": samples["q"], "d_hat": samples["d_hat"]}

    def divergence(self):
        """Why the state can no longer be simulated, or None (see :func:`diverged`)."""
        if not diverged(self.p, self.v, self.q, self.omega, self.R[2, 2]):
            return None
        for name in ("p", "v", "q", "omega"):
            if not np.all(np.isfinite(getattr(self, name))):
                return f"{name} is not finite"
        if self.R[2, 2] < 0:
            return f"flipped over: body z points down (R[2,2] = {self.R[2, 2]:.3g})"
        return "the state is beyond floating-point range"


def diverged(p, v, q, omega, R22):
    """True where the state is not finite or the vehicle flipped (body z down: R[2,2] < 0).

    For one vehicle (``R22`` a float) or a batch (leading axis N): the scalar
    simulation and the batch use this one test.
    """
    if np.ndim(R22) == 0:            # one vehicle: a sum of Python floats is the cheapest test
        total = sum(p.tolist()) + sum(v.tolist()) + sum(q.tolist()) + sum(omega.tolist())
        return not math.isfinite(total) or R22 < 0
    finite = (np.isfinite(p).all(-1) & np.isfinite(v).all(-1) & np.isfinite(q).all(-1)
              & np.isfinite(omega).all(-1))
    return ~finite | (R22 < 0)
