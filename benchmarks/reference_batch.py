"""Today's batch step, frozen: the reference the benchmark measures the new step against.

A verbatim copy of ``aerial_mobility/instructor/vectorized.py`` (and of the batch path of the
``math_utils`` helpers it calls) as of commit 6b58f19, before issue 14: state as ``(N, k)``
arrays, components taken apart with ``moveaxis`` and stacked again every step, products by
``einsum`` and ``@``. Only the benchmark imports it; do not improve it.
"""
import math

import numpy as np

from aerial_mobility.quadrotor import Quadrotor
from aerial_mobility.quadrotor_2d import Quadrotor_2D


def _parts(a):
    """Components along the last axis: floats for one item, arrays for a batch."""
    a = np.asarray(a, dtype=float)
    return a.tolist() if a.ndim == 1 else list(np.moveaxis(a, -1, 0))


def _join(parts, shape=None):
    """Inverse of :func:`_parts`; ``shape=(3, 3)`` builds matrices."""
    if isinstance(parts[0], float):
        out = np.array(parts)
        return out if shape is None else out.reshape(shape)
    out = np.stack(np.broadcast_arrays(*parts), axis=-1)
    return out if shape is None else out.reshape(out.shape[:-1] + shape)


def _math(x):
    """``math`` for floats, ``numpy`` for arrays (sqrt, sin, cos, atan2, asin)."""
    return math if isinstance(x, float) else np


def cross(a, b):
    """Cross product ``a x b`` of 3-vectors (``(3,)`` or ``(N, 3)``)."""
    a1, a2, a3 = _parts(a)
    b1, b2, b3 = _parts(b)
    return _join([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1])


def _multiply_parts(a, b):
    """Hamilton product on components ``[w, x, y, z]``."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return [w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2]


def _exp_parts(x, y, z):
    """``exp([0, v])`` on components: ``[cos|v|, sin|v| v/|v|]`` (``[1, 0, 0, 0]`` at 0)."""
    m = _math(x)
    angle = m.sqrt(x * x + y * y + z * z)
    if m is math:
        if math.isinf(angle):             # a diverged state: NaN, as numpy would give
            return [math.nan] * 4
        sinc = math.sin(angle) / angle if angle > 1e-8 else 1.0 - angle * angle / 6.0
    else:
        safe = np.where(angle > 1e-8, angle, 1.0)
        sinc = np.where(angle > 1e-8, np.sin(angle) / safe, 1.0 - angle * angle / 6.0)
    return [m.cos(angle), sinc * x, sinc * y, sinc * z]


def quat_integrate(q, omega, dt):
    """One step of the body-rate kinematics: ``q (x) exp([0, omega dt / 2])``.

    Right multiplication because ``omega`` is in the body frame. The product
    of unit quaternions is a unit quaternion; the result is re-normalised only
    to remove round-off drift.
    """
    half = 0.5 * dt
    wx, wy, wz = _parts(omega)
    w, x, y, z = _multiply_parts(_parts(q), _exp_parts(wx * half, wy * half, wz * half))
    n = _math(w).sqrt(w * w + x * x + y * y + z * z)
    return _join([w / n, x / n, y / n, z / n])


def quat_to_R(q):
    """Rotation matrix ``(3, 3)`` (or ``(N, 3, 3)``) of a unit quaternion."""
    w, x, y, z = _parts(q)
    xx, yy, zz, xy, xz, yz, wx, wy, wz = (x * x, y * y, z * z, x * y, x * z, y * z,
                                          w * x, w * y, w * z)
    return _join([1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
                  2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
                  2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)],
                 (3, 3))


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
        raise NotImplementedError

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
