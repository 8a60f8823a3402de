"""Vectorised vehicles: N independent copies stepped together in numpy.

The student-facing scalar classes stay the readable reference; this module is
the fast path for statistics (several seeds, gain sweeps). ``tests/instructor/test_batch.py``
checks that a batch run equals N scalar runs to 1e-10 for every controller, which keeps the
two from drifting apart.

Layout (chosen for speed; issue 14): every state is kept *component-major*, one contiguous
row of N numbers per component -- ``_p`` is ``(3, N)``, ``_q`` ``(4, N)``, ``_R`` ``(3, 3, N)``
-- so a step works on whole contiguous rows, never splits or re-stacks arrays, and writes the
small products (the rotor matrix, the quaternion product, ``R(q)``, the attitude error) out
component by component instead of calling ``@`` or ``einsum`` (no BLAS in the step: it would
spread two tiny products over every core). The public attributes keep the scalar classes'
shapes: ``p`` is ``(N, 3)`` (a transposed view), ``R`` ``(N, 3, 3)``, ``u`` ``(N, 4)``.

Gains shared by every copy are kept as Python floats, per-copy gains as ``(N,)`` arrays; the
same expressions serve both.

Noise: a batch draws its ``(k, N)`` normals per step from its own generator (seeded with an
int or a ``numpy.random.SeedSequence``), so its noise is not the scalar seeds' noise
(statistically the same); pass ``noise=`` to inject a given sequence instead.

This module is the instructor's fast path and is left out of the student
release (it contains every control law); there :mod:`aerial_mobility.course.batch`
falls back to looping over the student's own scalar vehicles.
"""
import math

import numpy as np

from ..math_utils import R_to_euler_rpy
from ..quadrotor import Quadrotor
from ..quadrotor import diverged as spatial_diverged
from ..quadrotor_2d import Quadrotor_2D
from ..quadrotor_2d import diverged as planar_diverged

GAINS = ("K_P", "K_D", "K_Ptau", "K_Dtau")


class _Mixer:
    """``y = M x`` for a small constant matrix ``M`` and rows ``x[j]`` of N numbers, written out.

    The rotor matrices have one magnitude per row (``B``) or per column (``B^-1``):
    ``|M_ij| = r_i c_j``. Then ``y_i = r_i sum_j sign(M_ij) (c_j x_j)``: one scaling per input
    and per output, only additions and subtractions in between (scalings by 1 are skipped).
    Any other matrix is summed term by term.
    """

    def __init__(self, M):
        M = np.asarray(M, dtype=float)
        A = np.abs(M)
        r = A.max(axis=1)
        c = np.divide(A, r[:, None], out=np.zeros_like(A), where=r[:, None] > 0).max(axis=0)
        if np.allclose(A, np.outer(r, c), rtol=1e-12, atol=0):
            self.rows = [[(j, math.copysign(1.0, M[i, j])) for j in range(M.shape[1])
                          if M[i, j] != 0] for i in range(M.shape[0])]
            self.scale_in, self.scale_out = c.tolist(), r.tolist()
        else:
            self.rows = [[(j, float(M[i, j])) for j in range(M.shape[1]) if M[i, j] != 0]
                         for i in range(M.shape[0])]
            self.scale_in = self.scale_out = None

    def __call__(self, x, out):
        """Write ``M x`` into ``out`` (k, N); ``x`` is a sequence of rows."""
        if self.scale_in is not None:
            x = [row if s == 1.0 else s * row for row, s in zip(x, self.scale_in)]
        for i, terms in enumerate(self.rows):
            y = out[i]
            if not terms:
                y[...] = 0.0
                continue
            (j, s), rest = terms[0], terms[1:]
            if self.scale_in is None:
                np.multiply(x[j], s, out=y)
                for j, s in rest:
                    y += s * x[j]
                continue
            if rest and (s > 0 or rest[0][1] > 0):         # the first two terms in one call
                (k, t), rest = rest[0], rest[1:]
                if s > 0:
                    (np.add if t > 0 else np.subtract)(x[j], x[k], out=y)
                else:
                    np.subtract(x[k], x[j], out=y)
            else:
                np.copyto(y, x[j]) if s > 0 else np.negative(x[j], out=y)
            for j, s in rest:
                (np.add if s > 0 else np.subtract)(y, x[j], out=y)
            if self.scale_out[i] != 1.0:
                y *= self.scale_out[i]
        return out


_sum = np.add.reduce          # sum over the components (axis 0), without ndarray.sum's wrapper


def _pairs(w):
    """``[wy wz, wz wx, wx wy]`` of rows ``w`` (3, N): the products in Euler's equation."""
    out = np.empty_like(w)
    np.multiply(w[1], w[2], out=out[0])
    np.multiply(w[2], w[0], out=out[1])
    np.multiply(w[0], w[1], out=out[2])
    return out


def _cross(a, b):
    """``a x b`` of rows (3, N), written out."""
    out = np.empty_like(a)
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        np.multiply(a[j], b[k], out=out[i])
        out[i] -= a[k] * b[j]
    return out


# cos x and sin(x)/x as polynomials in x^2 (highest power first): for |x| <= 0.1 the next
# terms are below 3e-17, so they equal numpy's cos and sin to the last bit or so
COS_TAYLOR = (1 / 40320, -1 / 720, 1 / 24, -1 / 2, 1.0)
SINC_TAYLOR = (1 / 362880, -1 / 5040, 1 / 120, -1 / 6, 1.0)


def _horner(coefficients, s):
    """The polynomial ``coefficients`` (highest power first) at ``s``, by Horner's rule."""
    out = s * coefficients[0]
    for c in coefficients[1:-1]:
        out += c
        out *= s
    out += coefficients[-1]
    return out


def _gain(value, n, name):
    """A gain as a float (shared by every copy) or an (N,) array; checked like the scalar ones."""
    value = np.broadcast_to(np.asarray(value, dtype=float), (n,))
    if not np.all(np.isfinite(value)) or np.any(value < 0):
        raise ValueError(f"{name} must be finite and non-negative")
    return float(value[0]) if n and np.all(value == value[0]) else value.copy()


def _column(x, k):
    """A reference (k,) -- the same for every copy -- or (N, k) as rows: (k, 1) or (k, N)."""
    x = np.asarray(x, dtype=float)
    return x.reshape(k, 1) if x.ndim == 1 else x.T


class _Batch:
    """What both batch vehicles share: parameters copied from the scalar class, gains, noise."""

    SCALAR = None
    EXTRA_GAINS = ()
    N_NOISE = (0, 0)             # normals per copy and step: velocity, angular velocity

    def __init__(self, n, seed=None, noise=None):
        proto = self.SCALAR()
        self.n = int(n)
        for name in ("m", "J", "g", "dt", "sigma_t", "sigma_r", "umin", "umax", "B", "B_inv",
                     "arm"):
            setattr(self, name, getattr(proto, name))
        for name in GAINS + self.EXTRA_GAINS:
            setattr(self, name, float(getattr(proto, name)))
        self.rng = np.random.default_rng(seed)
        self.noise = noise          # None, or callable(step) -> (velocity draws, rate draws)
        self._proto = proto
        self._mix = _Mixer(self.B)              # [T, tau] = B u
        self._unmix = _Mixer(self.B_inv)        # u = B^-1 [T, tau]
        self._draw = np.empty((sum(self.N_NOISE), self.n))

    def set_gains(self, **gains):
        """Set gains, each a scalar or an array of shape (N,); checked like the scalar ones."""
        for name, value in gains.items():
            setattr(self, name, _gain(value, self.n, name))

    def _draws(self):
        """This step's normals, (k_v + k_w, N): the velocity's rows first, then the rates'.

        Drawn by Box-Muller from single-precision uniforms (numpy's float32 ``log``, ``sin`` and
        ``cos`` are vectorised: twice as fast as ``standard_normal``, which cost as much as the
        rest of the step): exact normals, at float32 resolution, tails cut beyond 5.7 sigma
        (probability 1e-8). Injected noise (``noise=``) is used as given.
        """
        out = self._draw
        if self.noise is not None:
            v, w = self.noise(self.step)
            k = self.N_NOISE[0]
            out[:k], out[k:] = np.asarray(v).T, np.asarray(w).T
            return out
        flat = out.reshape(-1)
        half = (flat.size + 1) // 2
        u = self.rng.random((2, half), dtype=np.float32)
        radius = np.sqrt(np.float32(-2.0) * np.log1p(-u[0]))     # 1 - u in (0, 1]
        angle = np.float32(2.0 * math.pi) * u[1]
        np.multiply(radius, np.cos(angle), out=flat[:half])
        np.multiply(radius[:flat.size - half], np.sin(angle[:flat.size - half]), out=flat[half:])
        return out

    def _clip(self, u):
        """The rotor forces clipped to the limits, into ``self._u`` (k, N)."""
        np.maximum(np.asarray(u).T, self.umin, out=self._u)
        return np.minimum(self._u, self.umax, out=self._u)

    # the state in the scalar classes' shapes: (N, k) views of the (k, N) rows
    p = property(lambda self: self._p.T, lambda self, x: self._p.__setitem__(..., np.asarray(x).T))
    v = property(lambda self: self._v.T, lambda self, x: self._v.__setitem__(..., np.asarray(x).T))
    a = property(lambda self: self._a.T)
    u = property(lambda self: self._u.T)


class Quadrotor2DBatch(_Batch):
    """N planar quadrotors: ``p, v (N, 2)``, ``theta, omega (N,)``, ``u (N, 2)``."""

    SCALAR = Quadrotor_2D
    N_NOISE = (2, 1)

    def __init__(self, n, seed=None, noise=None):
        super().__init__(n, seed, noise)
        self._K = self._proto.K_lqr.reshape(2, 6, 1).copy()     # (2, 6, 1) or (2, 6, N)
        self._wrench = np.empty((2, self.n))
        self._x = np.empty((6, self.n))
        self.reset()

    def reset(self):
        n = self.n
        self._p, self._v, self._a = np.zeros((2, n)), np.zeros((2, n)), np.zeros((2, n))
        self.theta, self.omega = np.zeros(n), np.zeros(n)
        self._u = np.full((2, n), self.m * self.g / 2)
        self.t, self.step = 0.0, 0

    def set_lqr(self, Q_list, R_list):
        """One (Q, R) per copy (or one for all); each gain from the scalar vehicle's check."""
        Q_list = [Q_list] * self.n if np.ndim(Q_list[0]) == 0 or np.ndim(Q_list) == 2 else Q_list
        R_list = [R_list] * self.n if np.ndim(R_list[0]) == 0 or np.ndim(R_list) == 2 else R_list
        cache, gains = {}, []
        for Q, R in zip(Q_list, R_list):
            key = (np.asarray(Q, float).tobytes(), np.asarray(R, float).tobytes())
            if key not in cache:
                robot = Quadrotor_2D()
                robot.set_lqr_weights(Q, R)
                cache[key] = robot.K_lqr
            gains.append(cache[key])
        K = np.stack(gains, axis=-1)                          # (2, 6, N)
        self._K = K[:, :, :1].copy() if len(cache) == 1 else K

    def dynamics(self, u):
        """Mirrors :meth:`Quadrotor_2D.dynamics` (A-1) for N copies."""
        u = self._clip(u)
        T, tau = self._mix(u, self._wrench)                   # [T, tau] = B u
        theta = self.theta
        Tm = T * (1.0 / self.m)
        vdot = self._a                                        # v' = [0, -g] + (T/m) [-sin, cos]
        np.multiply(np.sin(theta), Tm, out=vdot[0])
        np.negative(vdot[0], out=vdot[0])
        np.multiply(np.cos(theta), Tm, out=vdot[1])
        vdot[1] -= self.g
        omegadot = tau * (1.0 / self.J)
        draw = self._draws()
        dt = self.dt
        self._p += dt * self._v
        self._v += dt * vdot
        if self.sigma_t:
            self._v += (dt * self.sigma_t) * draw[:2]
        self.theta = theta + dt * self.omega
        self.omega = self.omega + dt * omegadot
        if self.sigma_r:
            self.omega += (dt * self.sigma_r) * draw[2]
        self.t += dt
        self.step += 1

    def _rotors(self, T, tau):
        """``u = B^-1 [T, tau]`` as an (N, 2) view."""
        return self._unmix((T, tau), np.empty((2, self.n))).T

    def cascaded_control(self, p_d, v_d, a_d, omega_d=0.0, tau_d=0.0):
        """Mirrors :meth:`Quadrotor_2D.cascaded_control` (A-2) for N copies."""
        f_d = (_column(a_d, 2) + np.array([[0.0], [self.g]])
               - self.K_P * (self._p - _column(p_d, 2)) - self.K_D * (self._v - _column(v_d, 2)))
        s, c = np.sin(self.theta), np.cos(self.theta)
        T = self.m * (c * f_d[1] - s * f_d[0])
        theta_d = -np.arctan2(f_d[0], f_d[1])
        tau = self.J * (-self.K_Ptau * (self.theta - theta_d)
                        - self.K_Dtau * (self.omega - omega_d) + tau_d)
        return self._rotors(T, tau)

    def linear_control(self, p_d):
        """Mirrors :meth:`Quadrotor_2D.linear_control` (A-3) for N copies."""
        x = self._x                                           # x - x_d = [p - p_d, v, theta, omega]
        np.subtract(self._p, _column(p_d, 2), out=x[:2])
        x[2:4], x[4], x[5] = self._v, self.theta, self.omega
        U = np.add.reduce(self._K * x, axis=1)                         # K (x - x_d); input = -that
        T = self.m * (self.g - U[0])
        tau = -self.J * U[1]
        return self._rotors(T, tau)

    def flip_free(self):
        """(N,) mask of copies neither flipped (|theta| > pi/2) nor non-finite in theta (cheap)."""
        return np.abs(self.theta) <= np.pi / 2

    def diverged(self):
        """(N,) mask: the planar vehicle's own test (:func:`quadrotor_2d.diverged`)."""
        return planar_diverged(self._p.T, self._v.T, self.theta, self.omega)

    def peak_signals(self):
        """What the peak-attitude metric takes the maximum of: |theta| (rad), |omega| (rad/s)."""
        return {"theta": np.abs(self.theta), "omega": np.abs(self.omega)}


class QuadrotorBatch(_Batch):
    """N 3D quadrotors: ``p, v, omega (N, 3)``, ``q (N, 4)``, ``R (N, 3, 3)``, ``u (N, 4)``."""

    SCALAR = Quadrotor
    EXTRA_GAINS = ("K_I",)
    N_NOISE = (3, 3)

    def __init__(self, n, seed=None, noise=None, adaptive="integral"):
        super().__init__(n, seed, noise)
        self.J_diag = np.diag(self.J).copy()
        self._J_col = self.J_diag.reshape(3, 1)
        Jx, Jy, Jz = self.J_diag.tolist()
        # w x (J w) = gyro * [wy wz, wz wx, wx wy] (Euler's equation; (J w) x w is minus that)
        self._gyro = np.array([[Jz - Jy], [Jx - Jz], [Jy - Jx]])
        self._J_inv_col = np.diag(self._proto.J_inv).reshape(3, 1).copy()
        self.gravity = np.array([0.0, 0.0, -self.g])
        self._gravity_col = self.gravity.reshape(3, 1)
        self.adaptive = adaptive
        self._wrench = np.empty((4, self.n))
        self.set_l1(self._proto.A_s, self._proto.lpf_alpha)
        self.reset()

    def reset(self):
        n = self.n
        self._p, self._v, self._a = np.zeros((3, n)), np.zeros((3, n)), np.zeros((3, n))
        self._q = np.zeros((4, n))
        self._q[0] = 1.0
        self._R = np.zeros((3, 3, n))
        for i in range(3):
            self._R[i, i] = 1.0
        self._omega = np.zeros((3, n))
        self._u = np.full((4, n), self.m * self.g / 4)
        self._d = None                                        # None, or (3, 1) / (3, N)
        self._d_hat, self._int_e_p, self._v_hat = np.zeros((3, n)), np.zeros((3, n)), np.zeros((3, n))
        self.t, self.step = 0.0, 0

    q = property(lambda self: self._q.T, lambda self, x: self._q.__setitem__(..., np.asarray(x).T))
    omega = property(lambda self: self._omega.T,
                     lambda self, x: self._omega.__setitem__(..., np.asarray(x).T))
    R = property(lambda self: np.moveaxis(self._R, -1, 0))
    d_hat = property(lambda self: self._d_hat.T)
    int_e_p = property(lambda self: self._int_e_p.T)
    v_hat = property(lambda self: self._v_hat.T)

    @property
    def d(self):
        """The disturbance acceleration (N, 3) (m/s^2); set it as (3,) or (N, 3)."""
        return np.broadcast_to(0.0 if self._d is None else self._d.T, (self.n, 3))

    @d.setter
    def d(self, value):
        value = np.asarray(value, dtype=float)
        self._d = None if not value.any() else _column(value, 3)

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
        e = np.exp(A_s * self.dt)
        gain = -A_s * e / (e - 1.0)
        shared = self.n and np.all(A_s == A_s[0]) and np.all(lpf_alpha == lpf_alpha[0])
        self.A_s, self.lpf_alpha, self._l1_gain = ((float(A_s[0]), float(lpf_alpha[0]),
                                                    float(gain[0])) if shared
                                                   else (A_s, lpf_alpha, gain))

    def dynamics(self, u):
        """Mirrors :meth:`Quadrotor.dynamics` (B-1) for N copies."""
        u = self._clip(u)
        wrench = self._mix(u, self._wrench)                   # [T, tau] = B u
        T, tau = wrench[0], wrench[1:]
        R, w, dt = self._R, self._omega, self.dt
        vdot = self._a                                        # v' = [0, 0, -g] + (T/m) R e3 + d
        np.multiply(R[:, 2], T * (1.0 / self.m), out=vdot)
        vdot[2] -= self.g
        if self._d is not None:
            vdot += self._d
        # omega' = J^-1 (tau - omega x J omega)
        omegadot = (tau - self._gyro * _pairs(w)) * self._J_inv_col
        draw = self._draws()
        self._p += dt * self._v
        self._v += dt * vdot
        if self.sigma_t:
            self._v += (dt * self.sigma_t) * draw[:3]
        self._integrate_attitude(dt)
        w += dt * omegadot
        if self.sigma_r:
            w += (dt * self.sigma_r) * draw[3:]
        self.t += dt
        self.step += 1

    def _integrate_attitude(self, dt):
        """``q = q (x) exp([0, omega dt / 2])`` (body rate: right multiplication), then R(q)."""
        q, R, w = self._q, self._R, self._omega
        # exp([0, h]) = [cos|h|, sinc|h| h] with h = omega dt / 2
        s = _sum(w * w)
        s *= (0.5 * dt) ** 2                                  # |h|^2
        if s.max() <= 0.01:        # |h| <= 0.1: Taylor series, to 1 ulp, twice cheaper
            cos, sinc = _horner(COS_TAYLOR, s), _horner(SINC_TAYLOR, s)
        else:
            angle = np.sqrt(s)
            cos = np.cos(angle)
            sinc = np.sin(angle) / np.maximum(angle, 1e-300)
            small = angle <= 1e-8
            sinc[small] = 1.0 - s[small] / 6.0                # no 0 / 0
        e = (sinc * (0.5 * dt)) * w                           # sinc|h| h
        qv = q[1:]
        new = q * cos                                         # [w c, v c]
        new[0] -= _sum(qv * e)                        # - v . e
        new[1:] += q[0] * e                                   # + w e
        new[1:] += _cross(qv, e)                               # + v x e
        new *= 1.0 / np.sqrt(_sum(new * new))         # remove round-off drift
        self._q = q = new
        # R(q), products written out with the doubled vector part t = 2 [x, y, z]
        w, x, y, z = q
        t = 2.0 * q[1:]
        wt = w * t                                            # 2wx, 2wy, 2wz
        vt = q[1:] * t                                        # 2xx, 2yy, 2zz
        xy, xz, yz = x * t[1], x * t[2], y * t[2]             # 2xy, 2xz, 2yz
        np.add(vt[1], vt[2], out=R[0, 0])
        np.add(vt[0], vt[2], out=R[1, 1])
        np.add(vt[0], vt[1], out=R[2, 2])
        for i in range(3):
            np.subtract(1.0, R[i, i], out=R[i, i])
        np.subtract(xy, wt[2], out=R[0, 1])
        np.add(xy, wt[2], out=R[1, 0])
        np.add(xz, wt[1], out=R[0, 2])
        np.subtract(xz, wt[1], out=R[2, 0])
        np.subtract(yz, wt[0], out=R[1, 2])
        np.add(yz, wt[0], out=R[2, 1])

    def cascaded_control(self, p_d, v_d, a_d, yaw_d):
        """Mirrors :meth:`Quadrotor.cascaded_control` (B-2) for N copies."""
        return self._cascaded(_column(p_d, 3), _column(v_d, 3), _column(a_d, 3), yaw_d)

    def _cascaded(self, p_d, v_d, a_d, yaw_d):
        """The cascaded law with the references as columns (3, 1) or rows (3, N)."""
        R = self._R
        # desired acceleration f_d = [0, 0, g] + a_d - K_P (p - p_d) - K_D (v - v_d), the
        # reference terms first (one column when the gains are shared)
        f_d = a_d - self._gravity_col + self.K_P * p_d + self.K_D * v_d
        f_d = f_d - self.K_P * self._p
        f_d -= self.K_D * self._v
        T = self.m * _sum(R[:, 2] * f_d)              # thrust on body z: m (R e3) . f_d
        z_d = f_d * (1.0 / np.sqrt(_sum(f_d * f_d)))  # desired thrust axis
        alpha = self._attitude_error(z_d, yaw_d)
        alpha *= -self.K_Ptau                                 # -K_Ptau vee(R_e - R_e^T)
        alpha -= self.K_Dtau * self._omega                    #  - K_Dtau omega
        w = self._omega
        tau = self._J_col * alpha + self._gyro * _pairs(w)  # J a - (J w) x w
        return self._unmix((T, tau[0], tau[1], tau[2]), np.empty((4, self.n))).T

    def _attitude_error(self, z_d, yaw_d):
        """``vee(R_e - R_e^T)`` with ``R_e = R_d^T R``, ``R_d = R_AE R_EB`` (SPEC section 3).

        ``R_AE = rot_z(yaw_d)``; ``R_EB`` is the rotation about ``n = e3 x z_d^E`` by
        ``rho = asin|n|`` with ``z_d^E = R_AE^T z_d`` (the tilt seen in the yawed frame). With
        ``sin(rho) K = hat(n)`` and ``(1 - cos rho) K^2 = hat(n)^2 / (1 + cos rho)`` Rodrigues'
        formula becomes ``R_EB = I + hat(n) + h hat(n)^2``, ``h = 1 / (1 + c)``,
        ``c = cos(asin|n|) = |z_d,z|`` (the identity when ``|n| = 0``: no division by zero).

        With ``M = R_AE^T R`` (so ``R_e = R_EB^T M``), ``hat(n)^2 = n n^T - |n|^2 I`` and
        ``vee(hat(n) M + M^T hat(n)) = tr(M) n - M n`` this is, without forming ``R_d``::

            vee(R_e - R_e^T) = a - tr(M) n + M n + h (M^T n x n - |n|^2 a),  a = vee(M - M^T)

        with ``n = (-z_y, z_x, 0)`` in components of ``z_d^E``.
        """
        R = self._R
        if np.ndim(yaw_d) == 0 and yaw_d == 0.0:             # R_AE = I
            zx, zy, M = z_d[0], z_d[1], R
        else:
            trig = math if np.ndim(yaw_d) == 0 else np
            cy, sy = trig.cos(yaw_d), trig.sin(yaw_d)
            zx, zy = cy * z_d[0] + sy * z_d[1], cy * z_d[1] - sy * z_d[0]    # z_d^E
            M = np.empty_like(R)                                             # R_AE^T R
            M[0] = cy * R[0] + sy * R[1]
            M[1] = cy * R[1] - sy * R[0]
            M[2] = R[2]
        h = 1.0 / (1.0 + np.abs(z_d[2]))
        a = np.empty((3, self.n))                             # a = vee(M - M^T)
        np.subtract(M[2, 1], M[1, 2], out=a[0])
        np.subtract(M[0, 2], M[2, 0], out=a[1])
        np.subtract(M[1, 0], M[0, 1], out=a[2])
        err = zx * M[:, 1]                                    # a + M n, n = (-zy, zx, 0)
        err -= zy * M[:, 0]
        err += a
        trace = M[0, 0] + M[1, 1]
        trace += M[2, 2]
        err[0] += trace * zy                                  # - tr(M) n
        err[1] -= trace * zx
        m = zx * M[1]                                         # m = M^T n
        m -= zy * M[0]
        nn = zx * zx + zy * zy                                # |n|^2
        g = a * -nn                                           # m x n - |n|^2 a
        g[0] -= m[2] * zx
        g[1] -= m[2] * zy
        g[2] += m[0] * zx
        g[2] += m[1] * zy
        g *= h
        err += g
        return err

    def adaptive_control(self, p_d, v_d, a_d, yaw_d):
        """Mirrors :meth:`Quadrotor.adaptive_control` with ``_integral_update``, ``_l1_update`` and ``_l1_predict`` (B-3) for N copies."""
        p_d = _column(p_d, 3)
        if self.adaptive == "integral":
            self._int_e_p += (self._p - p_d) * self.dt
            self._d_hat = self.K_I * self._int_e_p
        else:
            d_new = self._l1_gain * (self._v_hat - self._v)
            self._d_hat = self.lpf_alpha * self._d_hat + (1.0 - self.lpf_alpha) * d_new
        u = self._cascaded(p_d, _column(v_d, 3), _column(a_d, 3) - self._d_hat, yaw_d)
        if self.adaptive == "l1":
            T_applied = self._mix(np.clip(u.T, self.umin, self.umax), np.empty((4, self.n)))[0]
            v_hat_dot = (self._R[:, 2] * (T_applied * (1.0 / self.m)) + self._d_hat
                         + self.A_s * (self._v_hat - self._v))
            v_hat_dot[2] -= self.g
            self._v_hat += self.dt * v_hat_dot
        return u

    def flip_free(self):
        """(N,) mask of copies whose body z points up (False also where R is not finite; cheap)."""
        return self._R[2, 2] >= 0

    def diverged(self):
        """(N,) mask: the 3D vehicle's own test (:func:`quadrotor.diverged`)."""
        return spatial_diverged(self._p.T, self._v.T, self._q.T, self._omega.T, self._R[2, 2])

    def peak_signals(self):
        """What the peak-attitude metric takes the maximum of: ``x^2 + y^2`` of the quaternion
        (``sin^2`` of half the tilt; see :func:`aerial_mobility.metrics.tilt_angle`)."""
        return {"tilt": self._q[1] * self._q[1] + self._q[2] * self._q[2]}
