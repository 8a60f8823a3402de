"""The 3D quadrotor of Part B (z up) with cascaded and adaptive controllers.

State: position ``p``, velocity ``v`` (world frame), attitude quaternion ``q``
``[w, x, y, z]`` with its rotation matrix ``R`` (body to world), body-frame
angular velocity ``omega``.

Students: please only complete the parts between ``# BEGIN SOLUTION`` and
``# END SOLUTION`` (they are the "..." parts of the assignment).
"""
import math

import numpy as np

from . import validation
from .math_utils import (R_to_euler_rpy, axis_angle_to_R, cross, norm, quat_integrate,
                         quat_to_R, rot_z, vee)
from .validation import Gain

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
        self.total_time = 3 * np.pi
        self.total_step = int(self.total_time / self.dt + 1)

        for name, value in self.DEFAULT_GAINS.items():
            setattr(self, name, value)
        self.adaptive = "integral"
        self.A_s = -0.5          # L1 predictor pole a_s (1/s), A_s = a_s I, must be < 0
        self.lpf_alpha = 0.3     # L1 low-pass coefficient in [0, 1)
        self.reset(seed)

    def reset(self, seed=None):
        """Back to the initial state: at rest at the origin, level, hover input."""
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

    # -- settable parameters with checks (not on the per-step path) --
    @property
    def adaptive(self):
        """Disturbance estimator of ``adaptive_control``: "integral" or "l1"."""
        return self._adaptive

    @adaptive.setter
    def adaptive(self, value):
        if value not in self.ADAPTIVE_METHODS:
            raise ValueError(f"adaptive must be one of {self.ADAPTIVE_METHODS}, got {value!r}")
        self._adaptive = value

    @property
    def A_s(self):
        """L1 predictor pole a_s (1/s); the predictor matrix is ``a_s I``."""
        return self._A_s

    @A_s.setter
    def A_s(self, value):
        a_s = validation.finite_float("A_s", value)
        if a_s >= 0:
            raise ValueError(f"A_s must be negative (a stable predictor), got {a_s:g}")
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
        """Problem B-1: advance the 3D model by one Euler step of ``dt``.

        Hint: translational dynamics in the world frame, rotational dynamics in
        the body frame (Euler's equation); the quaternion is integrated by right
        multiplication with ``exp([0, omega dt / 2])``. Noise: three draws for
        the velocity, then three for the angular velocity.

        Parameters
        ----------
        u : array_like (4,)
            Rotor forces (N); clipped to [umin, umax] and stored in ``self.u``.
        """
        # BEGIN SOLUTION
        self.u = np.minimum(np.maximum(u, self.umin), self.umax)      # clip to the rotor limits
        wrench = self.B @ self.u                     # [T, tau] = B u
        T, tau = wrench[0], wrench[1:]

        vdot = self.gravity + (T / self.m) * self.R[:, 2] + self.d   # R [0,0,T/m] = (T/m) R e3
        omegadot = self.J_inv @ (tau - cross(self.omega, self.J @ self.omega))   # Euler

        self.p = self.p + self.dt * self.v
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
        """Problem B-2: cascaded controller on SO(3).

        Hint: desired acceleration ``f_d`` from the position loop; thrust is its
        projection on the body z axis; the desired attitude is ``R_d = R_AE R_EB``:
        ``R_AE`` yaws by ``yaw_d``, ``R_EB`` tilts e3 onto ``z_d = f_d/|f_d|`` seen in
        the yawed frame E (``z_d^E = R_AE^T z_d``), so that ``R_d e3 = z_d``; the attitude error
        ``vee(R_e - R_e^T)`` with ``R_e = R_d^T R`` drives the torque.

        Returns
        -------
        u : ndarray (4,)
            Rotor forces (N), ``u = B^-1 [T, tau]``.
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
        tau = self.J @ alpha - cross(self.J @ self.omega, self.omega)
        return self.B_inv @ np.array([T, tau[0], tau[1], tau[2]])        # u = B^-1 [T, tau]
        # END SOLUTION

    def adaptive_control(self, p_d, v_d, a_d, yaw_d):
        """Problem B-3: cascaded control with the disturbance estimate removed.

        ``self.adaptive`` picks the estimator: "integral" (``d_hat = K_I *
        integral of (p - p_d) dt``) or "l1" (piecewise-constant L1 adaptation
        with predictor pole ``A_s`` and low-pass ``lpf_alpha``). The law is the
        cascaded one with ``f_d`` reduced by ``d_hat``.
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
        """Problem B-3 (integral): accumulate the position error, scale by K_I."""
        # BEGIN SOLUTION
        self.int_e_p = self.int_e_p + (self.p - p_d) * self.dt
        self.d_hat = self.K_I * self.int_e_p
        # END SOLUTION

    def _l1_update(self):
        """Problem B-3 (L1): piecewise-constant adaptation law and low-pass filter.

        ``d_new = -(e^{A_s dt} - I)^-1 A_s e^{A_s dt} (v_hat - v)``, then
        ``d_hat = alpha d_hat + (1 - alpha) d_new``. With ``A_s = a_s I`` the
        matrix gain is the scalar ``-a_s e^{a_s dt} / (e^{a_s dt} - 1)``: compute it
        once (cache it in ``self._l1_gain``), not every step.
        """
        # BEGIN SOLUTION
        if self._l1_gain is None:
            e = math.exp(self.A_s * self.dt)
            self._l1_gain = -self.A_s * e / (e - 1.0)     # -(e^{A_s dt} - I)^-1 A_s e^{A_s dt}
        d_new = self._l1_gain * (self.v_hat - self.v)
        self.d_hat = self.lpf_alpha * self.d_hat + (1.0 - self.lpf_alpha) * d_new
        # END SOLUTION

    def _l1_predict(self, u):
        """Problem B-3 (L1): one Euler step of the velocity predictor.

        ``v_hat' = [0, 0, -g] + (T/m) R e3 + d_hat + A_s (v_hat - v)`` with the
        thrust the rotors actually produce (``u`` clipped, as ``dynamics``
        will apply it), not the command: with the command the predictor
        diverges whenever a rotor saturates.
        """
        # BEGIN SOLUTION
        T_applied = self.B[0] @ np.clip(u, self.umin, self.umax)
        v_hat_dot = (self.gravity + (T_applied / self.m) * self.R[:, 2]
                     + self.d_hat + self.A_s * (self.v_hat - self.v))
        self.v_hat = self.v_hat + self.dt * v_hat_dot
        # END SOLUTION
