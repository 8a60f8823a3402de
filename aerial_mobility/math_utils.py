"""Quaternion and rotation helpers (one place for all rotation math).

Conventions: quaternions are ``[w, x, y, z]`` (scalar first, Hamilton product),
rotation matrices map body-frame vectors to the world frame, angular velocity
is expressed in the body frame, Euler angles are roll-pitch-yaw with
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (scipy's extrinsic ``'xyz'``).

Every function takes one quaternion/vector/matrix or a batch with a leading
axis (``(N, 4)``, ``(N, 3)``, ``(N, 3, 3)``), so the scalar vehicle and the batch
simulator share the same formulas. The formulas are written on components:
for a single item those are Python floats (fast: a few microseconds per call,
which keeps the per-step cost of the scalar simulation low), for a batch they
are arrays.
"""
import math

import numpy as np


def _parts(a):
    """Components along the last axis: floats for one item, arrays for a batch."""
    a = np.asarray(a, dtype=float)
    return a.tolist() if a.ndim == 1 else list(np.moveaxis(a, -1, 0))


def _matrix_parts(M):
    """The nine entries of one 3x3 matrix (row-major) or of a batch ``(N, 3, 3)``."""
    M = np.asarray(M, dtype=float)
    if M.ndim == 2:
        return M.ravel().tolist()
    return list(np.moveaxis(M.reshape(M.shape[:-2] + (9,)), -1, 0))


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


def norm(a):
    """Euclidean norm over the last axis."""
    a = np.asarray(a, dtype=float)
    return math.sqrt(a @ a) if a.ndim == 1 else np.sqrt(np.einsum('...i,...i->...', a, a))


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


def quat_multiply(q1, q2):
    """Hamilton product ``q1 (x) q2``."""
    return _join(_multiply_parts(_parts(q1), _parts(q2)))


def quat_conjugate(q):
    """Conjugate ``[w, -x, -y, -z]`` (the inverse of a unit quaternion)."""
    return np.asarray(q, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_exp(v):
    """Exponential of the pure quaternion ``[0, v]``: ``[cos|v|, sin|v| v/|v|]``.

    For ``v = 0`` this is ``[1, 0, 0, 0]``; ``sin|v|/|v|`` is replaced by its
    Taylor series near zero, so nothing is divided by zero.
    """
    return _join(_exp_parts(*_parts(v)))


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


def quat_rotate(q, v):
    """Rotate vector(s) ``v`` by unit quaternion(s) ``q``: ``R(q) v``."""
    return np.einsum('...ij,...j->...i', quat_to_R(q), np.asarray(v, dtype=float))


def hat(v):
    """Skew-symmetric matrix with ``hat(a) @ b == cross(a, b)``."""
    x, y, z = _parts(v)
    zero = 0.0 * x
    return _join([zero, -z, y, z, zero, -x, -y, x, zero], (3, 3))


def vee(S):
    """Inverse of :func:`hat`: the vector ``[S32, S13, S21]`` of a skew matrix."""
    _, _, s13, s21, _, _, _, s32, _ = _matrix_parts(S)
    return _join([s32, s13, s21])


def axis_angle_to_R(axis, angle):
    """Rodrigues' formula: rotation about the unit ``axis`` by ``angle`` (rad).

    ``R = I + sin(angle) K + (1 - cos(angle)) K^2`` with ``K = hat(axis)``.
    """
    x, y, z = _parts(axis)
    m = _math(x)
    s, c1 = m.sin(angle), 1.0 - m.cos(angle)
    xy, xz, yz, sx, sy, sz = c1 * x * y, c1 * x * z, c1 * y * z, s * x, s * y, s * z
    return _join([1 - c1 * (y * y + z * z), xy - sz, xz + sy,
                  xy + sz, 1 - c1 * (x * x + z * z), yz - sx,
                  xz - sy, yz + sx, 1 - c1 * (x * x + y * y)],
                 (3, 3))


def rot_z(yaw):
    """Rotation about the world z axis by ``yaw`` (rad); ``yaw`` scalar or ``(N,)``."""
    if isinstance(yaw, (float, int)) or np.ndim(yaw) == 0:
        c, s = math.cos(yaw), math.sin(yaw)
        zero, one = 0.0, 1.0
    else:
        c, s = np.cos(yaw), np.sin(yaw)
        zero, one = np.zeros_like(c), np.ones_like(c)
    return _join([c, -s, zero, s, c, zero, zero, zero, one], (3, 3))


def R_to_euler_rpy(R):
    """Roll, pitch, yaw (rad) of ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r00, _, _, r10, _, _, r20, r21, r22 = _matrix_parts(R)
    m = _math(r00)
    if m is math:
        pitch = -math.asin(max(-1.0, min(1.0, r20)))
    else:
        pitch = -np.arcsin(np.clip(r20, -1.0, 1.0))
    return _join([m.atan2(r21, r22) if m is math else np.arctan2(r21, r22), pitch,
                  m.atan2(r10, r00) if m is math else np.arctan2(r10, r00)])
