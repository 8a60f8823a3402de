"""The planar quadrotor of Part A (x horizontal, y up) and its controllers.

Student-facing: the model (A-1), cascaded control (A-2) and LQR (A-3) are the
assignment's "..." parts. Each method's docstring gives its problem, the
equations and a hint; state and parameters are plain attributes, as in the
starter code. The 3D vehicle (:mod:`aerial_mobility.quadrotor`) mirrors this file.
"""
import math

import numpy as np

from . import validation
from .validation import Gain, Horizon, InvalidValue


def lqr_hover_model(g):
    """Problem A-3: the planar model linearised around hover.

    State ``x = [x, y, vx, vy, theta, omega]``, input ``U = [T/m - g, tau/J]``.
    Around hover (theta small, T = m g): ``x' = vx``, ``y' = vy``,
    ``vx' = -g theta``, ``vy' = T/m - g``, ``theta' = omega``, ``omega' = tau/J``,
    i.e. ``x_dot = A x + B U`` with ``A[0,2] = A[1,3] = A[4,5] = 1``,
    ``A[2,4] = -g``, ``B[3,0] = B[5,1] = 1``.

    Parameters
    ----------
    g : float
        Gravity, m/s^2.

    Returns
    -------
    A : ndarray (6, 6)
    B : ndarray (6, 2)
        Input matrix for ``U`` (m/s^2, rad/s^2).
    """
    # BEGIN SOLUTION
    A = np.zeros((6, 6))
    A[0, 2] = A[1, 3] = A[4, 5] = 1.0   # p' = v, theta' = omega
    A[2, 4] = -g                        # vx' = -g theta (small angle)
    B = np.zeros((6, 2))
    B[3, 0] = B[5, 1] = 1.0             # vy' = T/m - g, omega' = tau/J
    return A, B
    # END SOLUTION


def lqr_gain(g, Q, R):
    """The LQR gain of the hover model (``control.lqr``), checked to stabilise it.

    Parameters
    ----------
    g : float
        Gravity, m/s^2.
    Q : ndarray (6, 6)
        State weight (positive semidefinite).
    R : ndarray (2, 2)
        Input weight (positive definite).

    Returns
    -------
    K : ndarray (2, 6)
        ``U = -K (x - x_d)``.

    Raises
    ------
    InvalidValue
        (named ``Q_lqr/R_lqr``) when the weights give no stabilising gain.
    """
    import control   # imported on first use: python-control takes ~1 s to import
    A, B = lqr_hover_model(g)
    try:
        K, _, _ = control.lqr(A, B, Q, R)
    except Exception as exc:  # python-control raises several types here
        raise InvalidValue("Q_lqr/R_lqr", f"Q_lqr/R_lqr give no stabilising LQR gain: {exc}") from None
    K = np.asarray(K)
    slowest = np.linalg.eigvals(A - B @ K).real.max()
    if slowest > -1e-9:   # a state Q does not weigh is left unstabilised
        raise InvalidValue("Q_lqr/R_lqr", "Q_lqr/R_lqr give no stabilising LQR gain: closed-"
                           f"loop eigenvalue with real part {slowest:.3g} >= 0 (weigh every "
                           "state in Q)")
    return K


class Quadrotor_2D:
    """Planar quadrotor: two rotors on an arm, forward-Euler simulation.

    Parameters
    ----------
    seed : int or None
        Seed of the vehicle's own ``numpy.random.Generator`` (process noise).

    Attributes
    ----------
    p, v, a : ndarray (2,)
        Position (m), velocity (m/s), last acceleration (m/s^2), world frame.
    theta, omega : float
        Pitch angle (rad, counter-clockwise) and its rate (rad/s).
    u : ndarray (2,)
        Rotor forces (N) applied in the last step, after clipping.
    t, step : float, int
        Simulated time (s) and number of steps taken.
    """

    # Gains of the cascaded controller (settable, checked non-negative and finite).
    K_P = Gain()      # position, 1/s^2 (hint range 1-10)
    K_D = Gain()      # velocity, 1/s (hint range 1-10)
    K_Ptau = Gain()   # attitude, 1/s^2 (hint range 10-200)
    K_Dtau = Gain()   # attitude rate, 1/s (hint range 10-200)
    total_time = Horizon()   # horizon of a run, s, in (0, 600]

    #: Defaults that track well: position loop well damped, attitude loop fast.
    DEFAULT_GAINS = dict(K_P=6.0, K_D=4.0, K_Ptau=150.0, K_Dtau=25.0)
    #: LQR weights on [x, y, vx, vy, theta, omega] and on [T/m - g, tau/J].
    DEFAULT_Q = (10.0, 10.0, 1.0, 1.0, 1.0, 0.1)
    DEFAULT_R = (1.0, 0.001)

    def __init__(self, seed=None):
        # Physical parameters
        self.m = 0.027            # mass, kg
        self.J = 8.571710e-5      # moment of inertia, kg m^2
        self.arm = 0.0325         # arm length, m
        self.g = 9.81             # gravity, m/s^2
        self.dt = 0.01            # time step, s
        self.sigma_t = 0.25       # velocity noise, m/s^2 per unit normal draw
        self.sigma_r = 0.25       # angular-velocity noise, rad/s^2 per draw
        self.umin = 0.0           # rotor force limits, N
        self.umax = 0.024 * self.g
        self.B = np.array([[1.0, 1.0],
                           [-self.arm, self.arm]])   # [T, tau] = B u
        self.B_inv = np.linalg.inv(self.B)
        self.total_time = 2 * np.pi      # horizon, s (total_step follows it)

        for name, value in self.DEFAULT_GAINS.items():
            setattr(self, name, value)
        self._Q_lqr = validation.weight_matrix("Q_lqr", self.DEFAULT_Q, 6, definite=False)
        self._R_lqr = validation.weight_matrix("R_lqr", self.DEFAULT_R, 2, definite=True)
        self._K_lqr = None
        self.reset(seed)

    def reset(self, seed=None):
        """Back to the initial state: at rest at the origin, level, hover input.

        Parameters
        ----------
        seed : int or None
            Reseeds the noise generator; ``reset()`` without one keeps drawing from
            the current stream.
        """
        if seed is not None or not hasattr(self, "rng"):
            self.rng = np.random.default_rng(seed)
        self.p = np.zeros(2)
        self.v = np.zeros(2)
        self.a = np.zeros(2)
        self.theta = 0.0
        self.omega = 0.0
        self.u = np.full(2, self.m * self.g / 2)
        self.t = 0.0
        self.step = 0

    @property
    def total_step(self):
        """Samples of a run: ``int(total_time/dt + 1)`` (follows ``total_time``)."""
        return int(self.total_time / self.dt + 1)

    # -- LQR weights: validated, and the gain is recomputed once per change --
    @property
    def Q_lqr(self):
        """State weight (6x6, positive semidefinite) of the LQR of A-3."""
        return self._Q_lqr

    @Q_lqr.setter
    def Q_lqr(self, value):
        self.set_lqr_weights(value, self._R_lqr)

    @property
    def R_lqr(self):
        """Input weight (2x2, positive definite) of the LQR of A-3."""
        return self._R_lqr

    @R_lqr.setter
    def R_lqr(self, value):
        self.set_lqr_weights(self._Q_lqr, value)

    def set_lqr_weights(self, Q, R):
        """Set both LQR weights at once (one gain computation; refused together)."""
        self._set_weights(validation.weight_matrix("Q_lqr", Q, 6, definite=False),
                          validation.weight_matrix("R_lqr", R, 2, definite=True))

    def _set_weights(self, Q, R):
        """New weights and their gain; weights without a stabilising gain are refused."""
        try:
            K = lqr_gain(self.g, Q, R)
        except NotImplementedError:   # student release before A-3: computed when needed
            K = None
        self._Q_lqr, self._R_lqr, self._K_lqr = Q, R, K

    @property
    def K_lqr(self):
        """LQR gain (2x6) for the current weights, from ``control.lqr`` (computed once)."""
        if self._K_lqr is None:
            self._K_lqr = lqr_gain(self.g, self._Q_lqr, self._R_lqr)
        return self._K_lqr

    # ------------------------------------------------------------------ model
    def dynamics(self, u):
        """Problem A-1: advance the planar model by one forward-Euler step of ``dt``.

        With ``[T, tau] = B u`` (u clipped to [umin, umax] first, and stored):

        - ``p' = v``
        - ``v' = [0, -g] + (T/m) [-sin theta, cos theta]``
        - ``theta' = omega``
        - ``omega' = tau / J``

        then ``p += dt p'``, ``v += dt v' + dt sigma_t n2``, ``theta += dt theta'``,
        ``omega += dt omega' + dt sigma_r n1`` (n2, n1 standard normal draws from
        ``self.rng``: v's two first, then omega's one); ``self.a = v'``.

        Hint: every derivative is computed from the state *before* the step,
        then all states are advanced (the reference printout depends on it).

        Parameters
        ----------
        u : array_like (2,)
            Rotor forces, N.
        """
        u = validation.rotor_forces(u, 2)
        # BEGIN SOLUTION
        self.u = np.minimum(np.maximum(u, self.umin), self.umax)      # clip to the rotor limits
        T, tau = self.B @ self.u                               # [T, tau] = B u

        pdot = self.v                                          # p' = v
        vdot = (np.array([0.0, -self.g])
                + T / self.m * np.array([-np.sin(self.theta), np.cos(self.theta)]))
        thetadot = self.omega                                  # theta' = omega
        omegadot = tau / self.J                                # omega' = tau / J

        self.p = self.p + self.dt * pdot
        self.v = self.v + self.dt * vdot + self.dt * self.sigma_t * self.rng.standard_normal(2)
        self.theta = self.theta + self.dt * thetadot
        self.omega = (self.omega + self.dt * omegadot
                      + self.dt * self.sigma_r * self.rng.standard_normal())
        self.a = vdot
        # END SOLUTION
        self.t += self.dt
        self.step += 1

    # ------------------------------------------------------------ controllers
    def cascaded_control(self, p_d, v_d, a_d, omega_d=0., tau_d=0.):
        """Problem A-2: cascaded control, position loop then attitude loop.

        - ``f_d = [0, g] + a_d - K_P (p - p_d) - K_D (v - v_d)`` (desired acceleration)
        - ``T = m [-sin theta, cos theta] . f_d`` (its projection on the body axis)
        - ``theta_d = -atan2(f_d,x, f_d,y)`` (the body axis along ``f_d``)
        - ``tau = J (-K_Ptau (theta - theta_d) - K_Dtau (omega - omega_d) + tau_d)``
        - ``u = B^-1 [T, tau]``

        Hint: use ``atan2``, not ``arctan(f_x / f_y)``, which is wrong by pi when
        ``f_d,y < 0``. ``omega_d`` and ``tau_d`` are the flatness feed-forward of A-5.

        Parameters
        ----------
        p_d, v_d, a_d : array_like (2,)
            Desired position (m), velocity (m/s), acceleration (m/s^2), world frame.
        omega_d : float, rad/s
            Desired angular velocity (feed-forward).
        tau_d : float, rad/s^2
            Desired angular acceleration (feed-forward).

        Returns
        -------
        u : ndarray (2,)
            Rotor forces, N (not clipped: ``dynamics`` clips).
        """
        # BEGIN SOLUTION
        f_d = (np.array([0.0, self.g]) + a_d
               - self.K_P * (self.p - p_d) - self.K_D * (self.v - v_d))   # desired accel.
        T = self.m * (-np.sin(self.theta) * f_d[0] + np.cos(self.theta) * f_d[1])
        theta_d = -np.arctan2(f_d[0], f_d[1])                             # thrust along f_d
        tau = self.J * (-self.K_Ptau * (self.theta - theta_d)
                        - self.K_Dtau * (self.omega - omega_d) + tau_d)
        return self.B_inv @ np.array([T, tau])                            # u = B^-1 [T, tau]
        # END SOLUTION

    def linear_control(self, p_d):
        """Problem A-3: LQR on the hover linearisation (:func:`lqr_hover_model`).

        - ``x = [x, y, vx, vy, theta, omega]``, ``x_d = [p_d, 0, 0, 0, 0]``
        - ``U = -K (x - x_d)`` with ``K`` from ``control.lqr(A, B, Q_lqr, R_lqr)``
        - ``T = m (U[0] + g)``, ``tau = J U[1]``, ``u = B^-1 [T, tau]``

        Hint: ``K`` depends only on the weights: compute it once, not every step
        (``self.K_lqr`` caches it).

        Parameters
        ----------
        p_d : array_like (2,)
            Setpoint, m, world frame.

        Returns
        -------
        u : ndarray (2,)
            Rotor forces, N.
        """
        # BEGIN SOLUTION
        x = np.array([self.p[0], self.p[1], self.v[0], self.v[1], self.theta, self.omega])
        x_d = np.array([p_d[0], p_d[1], 0.0, 0.0, 0.0, 0.0])
        U = -self.K_lqr @ (x - x_d)                       # U = -K (x - x_d)
        T = self.m * (U[0] + self.g)
        tau = self.J * U[1]
        return self.B_inv @ np.array([T, tau])
        # END SOLUTION

    # ------------------------------ course machinery (not part of the assignment)
    #: The state a run's log samples before every step.
    LOGGED = ("p", "v", "theta", "omega")

    @staticmethod
    def log_record(samples):
        """A run log's fields from the logged samples (:data:`LOGGED`)."""
        return {"p": samples["p"], "v": samples["v"], "attitude": samples["theta"],
                "omega": samples["omega"]}

    def divergence(self):
        """Why the state can no longer be simulated, or None (see :func:`diverged`)."""
        if not diverged(self.p, self.v, self.theta, self.omega):
            return None
        for name in ("p", "v", "theta", "omega"):
            if not np.all(np.isfinite(getattr(self, name))):
                return f"{name} is not finite"
        if abs(self.theta) > math.pi / 2:
            return f"flipped over: |theta| = {abs(self.theta):.3g} rad > pi/2"
        return "the state is beyond floating-point range"


def diverged(p, v, theta, omega):
    """True where the planar state is not finite or the vehicle flipped (|theta| > pi/2).

    For one vehicle (p, v (2,), floats) or a batch (leading axis N): the scalar
    simulation and the batch use this one test.
    """
    if np.ndim(theta) == 0:          # one vehicle: a sum of Python floats is the cheapest test
        finite = math.isfinite(sum(p.tolist()) + sum(v.tolist()) + theta + omega)
        return not finite or abs(theta) > math.pi / 2   # (a finite overflow of the sum is
    finite = (np.isfinite(p).all(-1) & np.isfinite(v).all(-1)   # caught as not finite)
              & np.isfinite(theta) & np.isfinite(omega))
    return ~finite | (np.abs(theta) > np.pi / 2)
