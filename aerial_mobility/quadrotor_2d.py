"""The planar quadrotor of Part A (x horizontal, y up) and its controllers.

Students: please only complete the parts between ``# BEGIN SOLUTION`` and
``# END SOLUTION`` (they are the "..." parts of the assignment).
"""
import numpy as np

from . import validation
from .validation import Gain


def lqr_hover_model(g):
    """Problem A-3: the hover linearisation, state [x, y, vx, vy, theta, omega].

    Hint: linearise the planar model around hover (theta small, T = m g); the
    inputs are ``[T/m - g, tau/J]`` (m/s^2, rad/s^2). Returns ``(A, B)``.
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
    """``K`` of ``control.lqr`` on the hover model; ``ValueError`` if it does not stabilise."""
    import control   # imported on first use: python-control takes ~1 s to import
    A, B = lqr_hover_model(g)
    try:
        K, _, _ = control.lqr(A, B, Q, R)
    except Exception as exc:  # python-control raises several types here
        raise ValueError(f"Q_lqr/R_lqr give no stabilising LQR gain: {exc}") from None
    K = np.asarray(K)
    slowest = np.linalg.eigvals(A - B @ K).real.max()
    if slowest > -1e-9:   # a state Q does not weigh is left unstabilised
        raise ValueError("Q_lqr/R_lqr give no stabilising LQR gain: closed-loop eigenvalue "
                         f"with real part {slowest:.3g} >= 0 (weigh every state in Q)")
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
        self.total_time = 2 * np.pi
        self.total_step = int(self.total_time / self.dt + 1)

        for name, value in self.DEFAULT_GAINS.items():
            setattr(self, name, value)
        self._Q_lqr = validation.weight_matrix("Q_lqr", self.DEFAULT_Q, 6, definite=False)
        self._R_lqr = validation.weight_matrix("R_lqr", self.DEFAULT_R, 2, definite=True)
        self._K_lqr = None
        self.reset(seed)

    def reset(self, seed=None):
        """Back to the initial state (hover input at rest at the origin).

        A ``seed`` reseeds the noise generator; ``reset()`` without one keeps
        drawing from the current stream.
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

    # -- LQR weights: validated, and the gain is recomputed once per change --
    @property
    def Q_lqr(self):
        """State weight (6x6, positive semidefinite) of the LQR of A-3."""
        return self._Q_lqr

    @Q_lqr.setter
    def Q_lqr(self, value):
        self._set_weights(validation.weight_matrix("Q_lqr", value, 6, definite=False),
                          self._R_lqr)

    @property
    def R_lqr(self):
        """Input weight (2x2, positive definite) of the LQR of A-3."""
        return self._R_lqr

    @R_lqr.setter
    def R_lqr(self, value):
        self._set_weights(self._Q_lqr,
                          validation.weight_matrix("R_lqr", value, 2, definite=True))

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
        """Problem A-1: advance the planar model by one Euler step of ``dt``.

        Hint: every derivative is computed from the state before the step,
        then all states are advanced; noise enters the velocity (two draws)
        and then the angular velocity (one draw).

        Parameters
        ----------
        u : array_like (2,)
            Rotor forces (N); clipped to [umin, umax] and stored in ``self.u``.
        """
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
        """Problem A-2: cascaded (position, then attitude) controller.

        Hint: the position loop gives a desired acceleration ``f_d``; its
        direction sets the desired angle ``theta_d``, its projection on the
        body axis the thrust; the attitude loop turns ``theta_d`` into a torque.
        ``omega_d`` and ``tau_d`` (rad/s, rad/s^2) are the feed-forward of A-5.

        Returns
        -------
        u : ndarray (2,)
            Rotor forces (N), ``u = B^-1 [T, tau]``.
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
        """Problem A-3: LQR on the hover linearisation, setpoint ``p_d``.

        Hint: build A and B of the linear model around hover, get K from
        ``control.lqr(A, B, Q, R)`` once (``self.K_lqr`` caches it), then
        ``U = -K (x - x_d)``, ``T = m (U[0] + g)``, ``tau = J U[1]``.
        """
        # BEGIN SOLUTION
        x = np.array([self.p[0], self.p[1], self.v[0], self.v[1], self.theta, self.omega])
        x_d = np.array([p_d[0], p_d[1], 0.0, 0.0, 0.0, 0.0])
        U = -self.K_lqr @ (x - x_d)                       # U = -K (x - x_d)
        T = self.m * (U[0] + self.g)
        tau = self.J * U[1]
        return self.B_inv @ np.array([T, tau])
        # END SOLUTION
