"""Vectorised vehicles: N independent copies stepped together in numpy.

The student-facing scalar classes stay the readable reference; this module is
the fast path for statistics (several seeds, gain sweeps). Every state has a
leading batch axis, every gain is an array of shape ``(N,)``, and the rotation
math is the same :mod:`~aerial_mobility.math_utils` functions the scalar
vehicles use. ``tests/test_batch.py`` checks that a batch run equals N scalar
runs to 1e-10 for every controller, which keeps the two from drifting apart.

Noise: a batch draws ``(N, k)`` normals per step from its own generator, so its
noise is not the scalar seeds' noise (statistically the same); pass
``noise=`` to inject a given sequence instead.

This module is the instructor's fast path and is left out of the student
release (it contains every control law); there :mod:`aerial_mobility.course.batch`
falls back to looping over the student's own scalar vehicles.
"""
import numpy as np

from ..math_utils import R_to_euler_rpy, cross, quat_integrate, quat_to_R
from ..quadrotor import Quadrotor
from ..quadrotor_2d import Quadrotor_2D

GAINS = ("K_P", "K_D", "K_Ptau", "K_Dtau")


def _col(x):
    """(N,) -> (N, 1), to scale rows of an (N, k) array."""
    return x[:, None]


def _dot(a, b):
    """Row-wise dot product of (N, k) arrays."""
    return np.einsum("ni,ni->n", a, b)


def _norm(a):
    """Row-wise Euclidean norm of an (N, k) array."""
    return np.sqrt(_dot(a, a))


def _desired_attitude(z_d, yaw):
    """``R_d = R_AE R_EB`` of the cascaded law (``Quadrotor.cascaded_control``), for a batch.

    ``R_AE = rot_z(yaw)``; ``R_EB`` is the rotation about ``n = e3 x z_d^E`` by
    ``rho = asin|n|`` with ``z_d^E = R_AE^T z_d`` (the tilt seen in the yawed frame). With
    ``sin(rho) K = hat(n)`` and ``(1 - cos rho) K^2 = hat(n)^2 / (1 + cos rho)``
    Rodrigues' formula becomes ``I + hat(n) + hat(n)^2 / (1 + c)``,
    ``c = cos(asin|n|) = sqrt(1 - |n|^2)``; it is the identity when ``|n| = 0``
    (no division by zero). Returns ``R_d`` (N, 3, 3).
    """
    cy, sy = np.cos(yaw), np.sin(yaw)
    # z_d in the yawed frame E: z_d^E = R_AE^T z_d (the tilt is computed there)
    zx = cy * z_d[:, 0] + sy * z_d[:, 1]
    zy = -sy * z_d[:, 0] + cy * z_d[:, 1]
    c = np.sqrt(np.maximum(0.0, 1.0 - (zx * zx + zy * zy)))
    h = 1.0 / (1.0 + c)
    # rows of R_EB
    r0 = (1.0 - h * zx * zx, -h * zx * zy, zx)
    r1 = (-h * zx * zy, 1.0 - h * zy * zy, zy)
    R_d = np.empty((len(zx), 3, 3))
    for j in range(3):                        # R_AE = rot_z(yaw) mixes the first two rows
        R_d[:, 0, j] = cy * r0[j] - sy * r1[j]
        R_d[:, 1, j] = sy * r0[j] + cy * r1[j]
    R_d[:, 2, 0], R_d[:, 2, 1], R_d[:, 2, 2] = -zx, -zy, c      # R_AE leaves row 2 alone
    return R_d


def _attitude_error(R_d, R):
    """``vee(R_e - R_e^T)`` with ``R_e = R_d^T R``, from the six off-diagonal entries only.

    ``R_e[i, j]`` is column i of ``R_d`` dotted with column j of ``R``.
    """
    def entry(i, j):
        return np.einsum("nk,nk->n", R_d[:, :, i], R[:, :, j])
    return np.column_stack([entry(2, 1) - entry(1, 2), entry(0, 2) - entry(2, 0),
                            entry(1, 0) - entry(0, 1)])


class _Batch:
    """What both batch vehicles share: parameters copied from the scalar class, gains, noise."""

    SCALAR = None
    EXTRA_GAINS = ()

    def __init__(self, n, seed=None, noise=None):
        proto = self.SCALAR()
        self.n = int(n)
        for name in ("m", "J", "g", "dt", "sigma_t", "sigma_r", "umin", "umax", "B", "B_inv",
                     "arm"):
            setattr(self, name, getattr(proto, name))
        for name in GAINS + self.EXTRA_GAINS:
            setattr(self, name, np.full(self.n, float(getattr(proto, name))))
        self.rng = np.random.default_rng(seed)
        self.noise = noise          # None, or callable(step) -> (velocity draws, rate draws)
        self._proto = proto
        self._B_T = np.ascontiguousarray(self.B.T)            # u @ B^T = (B u) per row
        self._B_inv_T = np.ascontiguousarray(self.B_inv.T)

    def set_gains(self, **gains):
        """Set gains, each a scalar or an array of shape (N,); checked like the scalar ones."""
        for name, value in gains.items():
            value = np.broadcast_to(np.asarray(value, dtype=float), (self.n,)).copy()
            if not np.all(np.isfinite(value)) or np.any(value < 0):
                raise ValueError(f"{name} must be finite and non-negative")
            setattr(self, name, value)

    def _draws(self, k_v, k_w):
        if self.noise is not None:
            return self.noise(self.step)
        return (self.rng.standard_normal((self.n, k_v)), self.rng.standard_normal((self.n, k_w)))


class Quadrotor2DBatch(_Batch):
    """N planar quadrotors: ``p, v (N, 2)``, ``theta, omega (N,)``, ``u (N, 2)``."""

    SCALAR = Quadrotor_2D

    def __init__(self, n, seed=None, noise=None):
        super().__init__(n, seed, noise)
        self._K = np.broadcast_to(self._proto.K_lqr, (self.n, 2, 6)).copy()
        self.reset()

    def reset(self):
        n = self.n
        self.p, self.v, self.a = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2))
        self.theta, self.omega = np.zeros(n), np.zeros(n)
        self.u = np.full((n, 2), self.m * self.g / 2)
        self.t, self.step = 0.0, 0

    def set_lqr(self, Q_list, R_list):
        """One (Q, R) per copy (or one for all); each gain from the scalar vehicle's check."""
        Q_list = [Q_list] * self.n if np.ndim(Q_list[0]) == 0 or np.ndim(Q_list) == 2 else Q_list
        R_list = [R_list] * self.n if np.ndim(R_list[0]) == 0 or np.ndim(R_list) == 2 else R_list
        cache = {}
        for i, (Q, R) in enumerate(zip(Q_list, R_list)):
            key = (np.asarray(Q, float).tobytes(), np.asarray(R, float).tobytes())
            if key not in cache:
                robot = Quadrotor_2D()
                robot.Q_lqr, robot.R_lqr = Q, R
                cache[key] = robot.K_lqr
            self._K[i] = cache[key]

    def dynamics(self, u):
        self.u = np.minimum(np.maximum(u, self.umin), self.umax)
        wrench = self.u @ self._B_T
        T, tau = wrench[:, 0], wrench[:, 1]
        vdot = np.column_stack([-np.sin(self.theta), np.cos(self.theta)]) * _col(T / self.m)
        vdot[:, 1] -= self.g
        omegadot = tau / self.J
        n_v, n_w = self._draws(2, 1)
        self.p = self.p + self.dt * self.v
        self.v = self.v + self.dt * vdot + self.dt * self.sigma_t * n_v
        self.theta = self.theta + self.dt * self.omega
        self.omega = self.omega + self.dt * omegadot + self.dt * self.sigma_r * n_w[:, 0]
        self.a = vdot
        self.t += self.dt
        self.step += 1

    def cascaded_control(self, p_d, v_d, a_d, omega_d=0.0, tau_d=0.0):
        f_d = (np.array([0.0, self.g]) + a_d
               - _col(self.K_P) * (self.p - p_d) - _col(self.K_D) * (self.v - v_d))
        T = self.m * (-np.sin(self.theta) * f_d[:, 0] + np.cos(self.theta) * f_d[:, 1])
        theta_d = -np.arctan2(f_d[:, 0], f_d[:, 1])
        tau = self.J * (-self.K_Ptau * (self.theta - theta_d)
                        - self.K_Dtau * (self.omega - omega_d) + tau_d)
        return np.column_stack([T, tau]) @ self._B_inv_T

    def linear_control(self, p_d):
        x = np.column_stack([self.p, self.v, self.theta, self.omega])
        x_d = np.zeros_like(x)
        x_d[:, :2] = p_d
        U = -np.einsum("nij,nj->ni", self._K, x - x_d)
        T = self.m * (U[:, 0] + self.g)
        tau = self.J * U[:, 1]
        return np.column_stack([T, tau]) @ self._B_inv_T

    def diverged(self):
        """(N,) mask: non-finite state or |theta| > pi/2."""
        finite = (np.isfinite(self.p).all(1) & np.isfinite(self.v).all(1)
                  & np.isfinite(self.theta) & np.isfinite(self.omega))
        return ~finite | (np.abs(self.theta) > np.pi / 2)


class QuadrotorBatch(_Batch):
    """N 3D quadrotors: ``p, v, omega (N, 3)``, ``q (N, 4)``, ``R (N, 3, 3)``, ``u (N, 4)``."""

    SCALAR = Quadrotor
    EXTRA_GAINS = ("K_I",)

    def __init__(self, n, seed=None, noise=None, adaptive="integral"):
        super().__init__(n, seed, noise)
        self.J_diag = np.diag(self.J).copy()
        self.J_inv_diag = np.diag(self._proto.J_inv).copy()
        self.gravity = np.array([0.0, 0.0, -self.g])
        self.adaptive = adaptive
        self.set_l1(self._proto.A_s, self._proto.lpf_alpha)
        self.reset()

    def reset(self):
        n = self.n
        self.p, self.v, self.a = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        self.q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        self.R = np.tile(np.eye(3), (n, 1, 1))
        self.omega = np.zeros((n, 3))
        self.u = np.full((n, 4), self.m * self.g / 4)
        self.d, self.d_hat = np.zeros((n, 3)), np.zeros((n, 3))
        self.int_e_p, self.v_hat = np.zeros((n, 3)), np.zeros((n, 3))
        self.t, self.step = 0.0, 0

    @property
    def euler_rpy(self):
        return R_to_euler_rpy(self.R)

    def set_l1(self, A_s, lpf_alpha):
        """L1 parameters per copy, checked by the scalar vehicle's setters."""
        A_s = np.broadcast_to(np.asarray(A_s, dtype=float), (self.n,)).copy()
        lpf_alpha = np.broadcast_to(np.asarray(lpf_alpha, dtype=float), (self.n,)).copy()
        check = Quadrotor()
        for a, alpha in set(zip(A_s.tolist(), lpf_alpha.tolist())):
            check.A_s, check.lpf_alpha = a, alpha
        self.A_s, self.lpf_alpha = A_s, lpf_alpha
        e = np.exp(A_s * self.dt)
        self._l1_gain = -A_s * e / (e - 1.0)

    def dynamics(self, u):
        self.u = np.minimum(np.maximum(u, self.umin), self.umax)
        wrench = self.u @ self._B_T
        T, tau = wrench[:, 0], wrench[:, 1:]
        vdot = self.gravity + _col(T / self.m) * self.R[:, :, 2] + self.d
        omegadot = self.J_inv_diag * (tau - cross(self.omega, self.J_diag * self.omega))
        n_v, n_w = self._draws(3, 3)
        self.p = self.p + self.dt * self.v
        self.v = self.v + self.dt * vdot + self.dt * self.sigma_t * n_v
        self.q = quat_integrate(self.q, self.omega, self.dt)
        self.R = quat_to_R(self.q)
        self.omega = self.omega + self.dt * omegadot + self.dt * self.sigma_r * n_w
        self.a = vdot
        self.t += self.dt
        self.step += 1

    def cascaded_control(self, p_d, v_d, a_d, yaw_d):
        f_d = (-self.gravity + a_d
               - _col(self.K_P) * (self.p - p_d) - _col(self.K_D) * (self.v - v_d))
        T = self.m * _dot(self.R[:, :, 2], f_d)
        z_d = f_d / _col(_norm(f_d))
        R_d = _desired_attitude(z_d, np.broadcast_to(yaw_d, (self.n,)))
        alpha = (-_col(self.K_Ptau) * _attitude_error(R_d, self.R)
                 - _col(self.K_Dtau) * self.omega)
        tau = self.J_diag * alpha - cross(self.J_diag * self.omega, self.omega)
        return np.column_stack([T, tau]) @ self._B_inv_T

    def adaptive_control(self, p_d, v_d, a_d, yaw_d):
        if self.adaptive == "integral":
            self.int_e_p = self.int_e_p + (self.p - p_d) * self.dt
            self.d_hat = _col(self.K_I) * self.int_e_p
        else:
            d_new = _col(self._l1_gain) * (self.v_hat - self.v)
            alpha = _col(self.lpf_alpha)
            self.d_hat = alpha * self.d_hat + (1.0 - alpha) * d_new
        u = self.cascaded_control(p_d, v_d, a_d - self.d_hat, yaw_d)
        if self.adaptive == "l1":
            T_applied = np.minimum(np.maximum(u, self.umin), self.umax) @ self.B[0]
            v_hat_dot = (self.gravity + _col(T_applied / self.m) * self.R[:, :, 2]
                         + self.d_hat + _col(self.A_s) * (self.v_hat - self.v))
            self.v_hat = self.v_hat + self.dt * v_hat_dot
        return u

    def diverged(self):
        """(N,) mask: non-finite state or body z pointing down."""
        finite = (np.isfinite(self.p).all(1) & np.isfinite(self.v).all(1)
                  & np.isfinite(self.q).all(1) & np.isfinite(self.omega).all(1))
        return ~finite | (self.R[:, 2, 2] < 0)
