"""Reference trajectories and the 2D differential-flatness feed-forward.

A trajectory answers ``update(t)`` with a :class:`Reference`: desired position
``p``, velocity ``v``, acceleration ``a`` and, where defined, jerk ``j`` and
snap ``s`` (all world frame, SI units), plus the desired yaw for 3D.
Each works for a scalar time or an array of times (then every field gets a
leading time axis), so the plots and metrics can sample a whole run at once.
"""
import math
from dataclasses import dataclass

import numpy as np


@dataclass
class Reference:
    """Desired state at one time (or at a vector of times)."""
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray = None
    s: np.ndarray = None
    yaw: float = 0.0
    omega_d: float = 0.0      # 2D attitude-rate feed-forward (rad/s)
    tau_d: float = 0.0        # 2D angular-acceleration feed-forward (rad/s^2)


def _stack(*components):
    """Stack per-axis components (scalars or arrays over time) on the last axis."""
    return np.stack(np.broadcast_arrays(*components), axis=-1).astype(float)


class Setpoint:
    """Constant position ``p`` with zero derivatives; ``yaw`` constant or a callable of t."""

    def __init__(self, p, yaw=0.0):
        self.p = np.asarray(p, dtype=float)
        self.yaw = yaw
        self.step_target = self.p

    def update(self, t):
        zero = np.zeros_like(self.p) + 0.0 * np.asarray(t, dtype=float)[..., None]
        yaw = self.yaw(t) if callable(self.yaw) else self.yaw
        return Reference(self.p + zero, zero, zero, zero, zero, yaw)


class YawRamp:
    """Yaw growing linearly from 0 to ``final`` (rad) over ``duration`` (s)."""

    def __init__(self, final, duration):
        self.final, self.duration = final, duration

    def __call__(self, t):
        return (np.asarray(t, dtype=float) / self.duration) * self.final


class Figure8:
    """The 2D figure-8 of A-4: ``p = [sin t, 0.5 cos(2t + pi/2)]``."""
    step_target = None

    def update(self, t):
        """Problem A-4: the figure-8 and its derivatives at ``t``.

        - ``p_d = [sin t, 0.5 cos(2t + pi/2)]``
        - ``v_d = [cos t, -sin(2t + pi/2)]``, ``a_d = [-sin t, -2 cos(2t + pi/2)]``
        - jerk ``j`` and snap ``s``: two more derivatives (A-5's flatness needs them)

        Hint: differentiate with respect to time (chain rule on ``2t + pi/2``).

        Parameters
        ----------
        t : float or ndarray (N,)
            Time, s.

        Returns
        -------
        Reference
            ``p`` (m), ``v`` (m/s), ``a`` (m/s^2), ``j`` (m/s^3), ``s`` (m/s^4), world
            frame, each of shape (2,) or (N, 2) (axes last).
        """
        t = np.asarray(t, dtype=float)
        # BEGIN SOLUTION
        phase = 2 * t + np.pi / 2
        p = _stack(np.sin(t), 0.5 * np.cos(phase))
        v = _stack(np.cos(t), -np.sin(phase))
        a = _stack(-np.sin(t), -2 * np.cos(phase))
        j = _stack(-np.cos(t), 4 * np.sin(phase))
        s = _stack(np.sin(t), 8 * np.cos(phase))
        # END SOLUTION
        return Reference(p, v, a, j, s)


class Spiral:
    """The 3D spiral of B-2: ``p = [sin 2t, cos 2t - 1, 0.5 t]``."""

    step_target = None

    def __init__(self, yaw=0.0):
        self.yaw = yaw

    def update(self, t):
        """Problem B-2: the spiral and its derivatives at ``t``.

        - ``p_d = [sin 2t, cos 2t - 1, 0.5 t]``
        - ``v_d = [2 cos 2t, -2 sin 2t, 0.5]``, ``a_d = [-4 sin 2t, -4 cos 2t, 0]``

        Hint: differentiate with respect to time; the yaw is ``self.yaw`` (a number,
        or a function of t such as the ramp).

        Parameters
        ----------
        t : float or ndarray (N,)
            Time, s.

        Returns
        -------
        Reference
            ``p`` (m), ``v`` (m/s), ``a`` (m/s^2), world frame, (3,) or (N, 3); ``yaw`` (rad).
        """
        t = np.asarray(t, dtype=float)
        # BEGIN SOLUTION
        p = _stack(np.sin(2 * t), np.cos(2 * t) - 1, 0.5 * t)
        v = _stack(2 * np.cos(2 * t), -2 * np.sin(2 * t), 0.5 + 0 * t)
        a = _stack(-4 * np.sin(2 * t), -4 * np.cos(2 * t), 0 * t)
        # END SOLUTION
        yaw = self.yaw(t) if callable(self.yaw) else self.yaw
        return Reference(p, v, a, yaw=yaw)


def rest_to_rest_coefficients():
    """Problem A-5: the degree-8 rest-to-rest polynomial ``s(tau) = sum_i c_i tau^i``.

    Nine boundary conditions on [0, 1], for nine coefficients:

    - ``s(0) = 0`` and ``s'(0) = s''(0) = s'''(0) = 0`` (at rest at the start)
    - ``s(1) = 1`` and ``s'(1) = s''(1) = s'''(1) = s''''(1) = 0`` (at rest at the end)

    Hint: the k-th derivative of ``tau^i`` at ``tau = 1`` is ``i (i-1) ... (i-k+1)``;
    write each condition as one linear equation in ``c_0 .. c_8`` and solve the 9x9
    system. Over ``T`` seconds the trajectory is ``p(t) = p_0 + s(t/T) (p_1 - p_0)``.

    Returns
    -------
    c : ndarray (9,)
        ``c_0 .. c_8`` (dimensionless).
    """
    # BEGIN SOLUTION
    conditions, values = np.zeros((9, 9)), np.zeros(9)
    for k in range(4):                      # s^(k)(0) = k! c_k = 0 for k = 0..3
        conditions[k, k] = math.factorial(k)
    for k in range(5):                      # s(1) = 1 and s^(k)(1) = 0 for k = 1..4
        conditions[4 + k] = [_falling(i, k) for i in range(9)]
    values[4] = 1.0
    return np.linalg.solve(conditions, values)
    # END SOLUTION


def _falling(i, k):
    """``d^k/dtau^k tau^i`` at tau = 1: the falling factorial i (i-1) ... (i-k+1)."""
    return float(np.prod(np.arange(i - k + 1, i + 1))) if i >= k else 0.0


class RestToRest:
    """Degree-8 polynomial from ``start`` to ``end`` in ``duration`` seconds (A-5).

    Along the straight line ``start + s(t/T) (end - start)``; held at ``end``
    after ``T``. Supplies p, v, a, jerk and snap.
    """

    def __init__(self, duration, start=(0.0, 0.0), end=(1.0, 0.0)):
        self.T = float(duration)
        self.start = np.asarray(start, dtype=float)
        self.delta = np.asarray(end, dtype=float) - self.start
        self.step_target = np.asarray(end, dtype=float)
        c = rest_to_rest_coefficients()
        # derivative k of s(tau), as polynomial coefficients (highest first, for polyval)
        self._derivs = [np.polyder(c[::-1], k) if k else c[::-1] for k in range(5)]

    def scalar(self, t, k):
        """k-th time derivative of the scalar profile at ``t``."""
        tau = np.clip(np.asarray(t, dtype=float) / self.T, 0.0, 1.0)
        value = np.polyval(self._derivs[k], tau) / self.T**k   # chain rule: d/dt = (1/T) d/dtau
        return value

    def update(self, t):
        p, v, a, j, s = (self.start * (k == 0) + self.scalar(t, k)[..., None] * self.delta
                         for k in range(5))
        return Reference(p, v, a, j, s)


class NaiveLine:
    """The naive reference of A-5: ``p = [t/T, 0]``, ``v = [1/T, 0]`` (no smoothness)."""

    def __init__(self, duration):
        self.T = float(duration)
        self.step_target = np.array([1.0, 0.0])

    def update(self, t):
        t = np.asarray(t, dtype=float)
        zero = 0.0 * t
        p = _stack(t / self.T, zero)
        v = _stack(1.0 / self.T + zero, zero)
        return Reference(p, v, _stack(zero, zero), _stack(zero, zero), _stack(zero, zero))


def flatness_2d(a, j, s, g):
    """Problem A-5: feed-forward ``(theta, omega_d, tau_d)`` of the planar quadrotor.

    Differential flatness: the thrust direction ``y = (a - g_vec)/|a - g_vec|``
    with ``g_vec = [0, -g]``; ``theta = -atan2(y_x, y_y)``; ``T/m = (a - g_vec) . y``;
    body x axis ``x = [cos theta, sin theta]``; ``omega_d = -(j . x)/(T/m)``;
    ``tau_d = -(s . x + 2 (j . y) omega_d)/(T/m)`` (an angular acceleration).

    Reference: D. Mellinger, V. Kumar, "Minimum snap trajectory generation and control
    for quadrotors", ICRA 2011 (differential flatness of the quadrotor).

    Hint: ``T/m = |a - g_vec|``; mind the sign of ``theta = -atan2(y_x, y_y)``
    (the body x axis is then ``[cos theta, sin theta]``).

    Parameters
    ----------
    a, j, s : array_like (..., 2)
        Acceleration (m/s^2), jerk (m/s^3) and snap (m/s^4) of the reference, world frame.
    g : float
        Gravity (m/s^2).

    Returns
    -------
    theta : ndarray (...), rad
        The attitude that points the thrust along ``a - g_vec``.
    omega_d : ndarray (...), rad/s
        Its rate.
    tau_d : ndarray (...), rad/s^2
        Its angular acceleration (the ``tau_d`` argument of ``cascaded_control``).
    """
    # BEGIN SOLUTION
    a, j, s = (np.asarray(x, dtype=float) for x in (a, j, s))
    f = a - np.array([0.0, -g])
    thrust = np.linalg.norm(f, axis=-1)                 # T/m = (a - g_vec) . y = |a - g_vec|
    y = f / thrust[..., None]
    theta = -np.arctan2(y[..., 0], y[..., 1])
    x = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    omega_d = -np.sum(j * x, axis=-1) / thrust
    tau_d = -(np.sum(s * x, axis=-1) + 2 * np.sum(j * y, axis=-1) * omega_d) / thrust
    return theta, omega_d, tau_d
    # END SOLUTION


class WithoutTerms:
    """A trajectory with some reference terms set to zero (A-4: no a_d, no v_d)."""

    def __init__(self, trajectory, terms):
        self.trajectory, self.terms = trajectory, tuple(terms)
        self.step_target = trajectory.step_target

    def update(self, t):
        ref = self.trajectory.update(t)
        for name in self.terms:
            setattr(ref, name, np.zeros_like(getattr(ref, name)))
        return ref


class FlatFeedforward:
    """A 2D trajectory with the flatness feed-forward ``omega_d, tau_d`` filled in (A-5)."""

    def __init__(self, trajectory, g):
        self.trajectory, self.g = trajectory, g
        self.step_target = trajectory.step_target

    def update(self, t):
        ref = self.trajectory.update(t)
        _, ref.omega_d, ref.tau_d = flatness_2d(ref.a, ref.j, ref.s, self.g)
        return ref
