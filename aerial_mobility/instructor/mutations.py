"""The mistakes students make, as source patches of the solution, and the grades they get.

    python -m aerial_mobility.instructor.mutations [--only NAME ... | --own] [--markdown PATH]

Each entry of :data:`CATALOGUE` patches the instructor's solution (exact text, which must
occur once) and is graded with the hidden tests; the same run gives the grade of the public
tests alone (what ``python -m aerial_mobility.check`` shows the student). A *mistake* must
lose at least half of its problem's points at the hidden grade and at least a quarter with
the public tests only; a *rewrite* (a correct solution written differently, drawing the
noise in another order included) must keep them all; outside its own problem an entry may
cost at most 1 point, and no hidden test of another problem may fail (every test takes the
reference, or values tabulated from it, for the other problems' functions). The script
prints the table and, per problem, how many mistakes lose a quarter (public) and half
(hidden); it exits 1 if an entry breaks a rule. About 20-60 s per entry; the test suite
checks only a few.
"""
import argparse
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from . import grading as grade

F2D, F3D, FTRAJ = ("aerial_mobility/quadrotor_2d.py", "aerial_mobility/quadrotor.py",
                   "aerial_mobility/trajectories.py")


@dataclass
class Mutation:
    name: str
    problem: str
    kind: str                 # "mistake" or "rewrite"
    what: str
    patches: tuple            # ((file, old, new), ...)


def M(name, problem, what, *patches):
    return Mutation(name, problem, "mistake", what, patches)


def C(name, problem, what, *patches):
    return Mutation(name, problem, "rewrite", what, patches)


CATALOGUE = [
    # ----------------------------------------------------------------
    M("a1_noise_sqrt_dt", "A-1", "velocity noise scaled by sqrt(dt) (SDE habit) instead of dt",
      (F2D, "self.dt * self.sigma_t * self.rng.standard_normal(2)",
       "np.sqrt(self.dt) * self.sigma_t * self.rng.standard_normal(2)")),
    M("a1_noise_on_position", "A-1", "translational noise added to p instead of v",
      (F2D, "self.p = self.p + self.dt * pdot",
       "self.p = self.p + self.dt * pdot + self.dt * self.sigma_t * self.rng.standard_normal(2)"),
      (F2D, "self.v = self.v + self.dt * vdot + self.dt * self.sigma_t * self.rng.standard_normal(2)",
       "self.v = self.v + self.dt * vdot")),
    C("a1_noise_order", "A-1", "omega's noise drawn before v's (another order, the same distribution)",
      (F2D, "        self.p = self.p + self.dt * pdot\n",
       "        n_omega = self.rng.standard_normal()\n        self.p = self.p + self.dt * pdot\n"),
      (F2D, "+ self.dt * self.sigma_r * self.rng.standard_normal())",
       "+ self.dt * self.sigma_r * n_omega)")),
    M("a1_clip_forgotten", "A-1", "rotor forces not clipped",
      (F2D, "self.u = np.minimum(np.maximum(u, self.umin), self.umax)      # clip to the rotor limits\n        T, tau = self.B @ self.u",
       "self.u = np.asarray(u, dtype=float)\n        T, tau = self.B @ self.u")),
    M("a1_stored_unclipped", "A-1", "clipped force applied, but the unclipped one stored in u",
      (F2D, "self.u = np.minimum(np.maximum(u, self.umin), self.umax)      # clip to the rotor limits\n        T, tau = self.B @ self.u",
       "u_applied = np.minimum(np.maximum(u, self.umin), self.umax)\n        self.u = np.asarray(u, dtype=float)\n        T, tau = self.B @ u_applied")),
    M("a1_thrust_sign", "A-1", "sign slip in the thrust direction (+sin theta)",
      (F2D, "np.array([-np.sin(self.theta), np.cos(self.theta)]))",
       "np.array([np.sin(self.theta), np.cos(self.theta)]))")),
    M("a1_semi_implicit", "A-1", "theta advanced before the acceleration is computed",
      (F2D, "        pdot = self.v                                          # p' = v\n",
       "        self.theta = self.theta + self.dt * self.omega\n        pdot = self.v\n"),
      (F2D, "        self.theta = self.theta + self.dt * thetadot\n", "")),
    M("a1_missing_dt", "A-1", "dt missing in the angular-velocity update",
      (F2D, "self.omega = (self.omega + self.dt * omegadot", "self.omega = (self.omega + omegadot")),
    C("a1_rewrite_components", "A-1", "np.clip, math.sin/cos and the update written per component",
      (F2D, "self.u = np.minimum(np.maximum(u, self.umin), self.umax)      # clip to the rotor limits",
       "self.u = np.clip(np.asarray(u, dtype=float), self.umin, self.umax)"),
      (F2D, "vdot = (np.array([0.0, -self.g])\n                + T / self.m * np.array([-np.sin(self.theta), np.cos(self.theta)]))",
       "import math\n        s, c = math.sin(self.theta), math.cos(self.theta)\n        vdot = np.array([-T / self.m * s, T / self.m * c - self.g])")),
    # ----------------------------------------------------------------
    M("a2_arctan", "A-2", "theta_d with arctan(f_x/f_y) instead of atan2 (wrong by pi when f_y < 0)",
      (F2D, "theta_d = -np.arctan2(f_d[0], f_d[1])", "theta_d = -np.arctan(f_d[0] / f_d[1])")),
    M("a2_theta_d_sign", "A-2", "sign slip in theta_d",
      (F2D, "theta_d = -np.arctan2(f_d[0], f_d[1])", "theta_d = np.arctan2(f_d[0], f_d[1])")),
    M("a2_thrust_norm", "A-2", "thrust m |f_d| instead of its projection on the body axis",
      (F2D, "T = self.m * (-np.sin(self.theta) * f_d[0] + np.cos(self.theta) * f_d[1])",
       "T = self.m * np.linalg.norm(f_d)")),
    M("a2_no_gravity", "A-2", "gravity feed-forward [0, g] dropped from f_d",
      (F2D, "f_d = (np.array([0.0, self.g]) + a_d", "f_d = (a_d")),
    M("a2_no_a_d", "A-2", "acceleration feed-forward a_d dropped",
      (F2D, "f_d = (np.array([0.0, self.g]) + a_d", "f_d = (np.array([0.0, self.g])")),
    M("a2_velocity_sign", "A-2", "sign slip in the velocity term",
      (F2D, "- self.K_P * (self.p - p_d) - self.K_D * (self.v - v_d))",
       "- self.K_P * (self.p - p_d) - self.K_D * (v_d - self.v))")),
    M("a2_no_inertia", "A-2", "torque without the inertia J",
      (F2D, "tau = self.J * (-self.K_Ptau", "tau = (-self.K_Ptau")),
    M("a2_gains_swapped", "A-2", "K_Ptau and K_Dtau swapped",
      (F2D, "tau = self.J * (-self.K_Ptau * (self.theta - theta_d)\n                        - self.K_Dtau * (self.omega - omega_d) + tau_d)",
       "tau = self.J * (-self.K_Dtau * (self.theta - theta_d)\n                        - self.K_Ptau * (self.omega - omega_d) + tau_d)")),
    C("a2_rewrite_math", "A-2", "math.atan2(-f_x, f_y), np.dot, np.linalg.solve(B, .)",
      (F2D, "T = self.m * (-np.sin(self.theta) * f_d[0] + np.cos(self.theta) * f_d[1])",
       "T = self.m * np.dot([-np.sin(self.theta), np.cos(self.theta)], f_d)"),
      (F2D, "theta_d = -np.arctan2(f_d[0], f_d[1])", "import math\n        theta_d = math.atan2(-f_d[0], f_d[1])"),
      (F2D, "return self.B_inv @ np.array([T, tau])                            # u = B^-1 [T, tau]",
       "return np.linalg.solve(self.B, np.array([T, tau]))")),
    # ----------------------------------------------------------------
    M("a3_A_sign", "A-3", "sign slip in the linear model: vx' = +g theta",
      (F2D, "A[2, 4] = -g ", "A[2, 4] = g ")),
    M("a3_B_swapped", "A-3", "input columns swapped in B",
      (F2D, "B[3, 0] = B[5, 1] = 1.0", "B[3, 1] = B[5, 0] = 1.0")),
    M("a3_no_gravity", "A-3", "hover thrust m g not added back: T = m U[0]",
      (F2D, "T = self.m * (U[0] + self.g)", "T = self.m * U[0]")),
    M("a3_no_inertia", "A-3", "tau = U[1] without J",
      (F2D, "tau = self.J * U[1]", "tau = U[1]")),
    M("a3_setpoint_ignored", "A-3", "U = -K x (the setpoint left out)",
      (F2D, "U = -self.K_lqr @ (x - x_d)", "U = -self.K_lqr @ x")),
    M("a3_state_order", "A-3", "state vector in the order [x, vx, y, vy, ...]",
      (F2D, "x = np.array([self.p[0], self.p[1], self.v[0], self.v[1], self.theta, self.omega])\n        x_d = np.array([p_d[0], p_d[1], 0.0, 0.0, 0.0, 0.0])",
       "x = np.array([self.p[0], self.v[0], self.p[1], self.v[1], self.theta, self.omega])\n        x_d = np.array([p_d[0], 0.0, p_d[1], 0.0, 0.0, 0.0])")),
    C("a3_rewrite_riccati", "A-3", "K from scipy.linalg.solve_continuous_are (cached per Q, R), A and B as literals",
      (F2D, "A = np.zeros((6, 6))\n    A[0, 2] = A[1, 3] = A[4, 5] = 1.0   # p' = v, theta' = omega\n    A[2, 4] = -g                        # vx' = -g theta (small angle)\n    B = np.zeros((6, 2))\n    B[3, 0] = B[5, 1] = 1.0             # vy' = T/m - g, omega' = tau/J\n    return A, B",
       "A = np.array([[0, 0, 1, 0, 0, 0], [0, 0, 0, 1, 0, 0], [0, 0, 0, 0, -g, 0],\n                  [0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 1], [0, 0, 0, 0, 0, 0]], dtype=float)\n    B = np.array([[0, 0], [0, 0], [0, 0], [1, 0], [0, 0], [0, 1]], dtype=float)\n    return A, B"),
      (F2D, "U = -self.K_lqr @ (x - x_d)                       # U = -K (x - x_d)",
       "import scipy.linalg\n        key = (self.Q_lqr.tobytes(), self.R_lqr.tobytes())\n        if getattr(self, '_are_key', None) != key:\n            A, B = lqr_hover_model(self.g)\n            P = scipy.linalg.solve_continuous_are(A, B, self.Q_lqr, self.R_lqr)\n            self._K_are, self._are_key = np.linalg.solve(self.R_lqr, B.T @ P), key\n        U = -self._K_are @ (x - x_d)")),
    # ----------------------------------------------------------------
    M("a4_chain_rule", "A-4", "inner derivative of cos(2t + pi/2) forgotten in v_y",
      (FTRAJ, "v = _stack(np.cos(t), -np.sin(phase))", "v = _stack(np.cos(t), -0.5 * np.sin(phase))")),
    M("a4_accel_sign", "A-4", "sign slip in a_x",
      (FTRAJ, "a = _stack(-np.sin(t), -2 * np.cos(phase))", "a = _stack(np.sin(t), -2 * np.cos(phase))")),
    M("a4_phase", "A-4", "phase 2t - pi/2 instead of 2t + pi/2",
      (FTRAJ, "phase = 2 * t + np.pi / 2", "phase = 2 * t - np.pi / 2")),
    M("a4_jerk_sign", "A-4", "sign slip in the jerk",
      (FTRAJ, "j = _stack(-np.cos(t), 4 * np.sin(phase))", "j = _stack(np.cos(t), 4 * np.sin(phase))")),
    M("a4_snap_factor", "A-4", "snap factor 4 instead of 8",
      (FTRAJ, "s = _stack(np.sin(t), 8 * np.cos(phase))", "s = _stack(np.sin(t), 4 * np.cos(phase))")),
    C("a4_rewrite_identity", "A-4", "cos(2t + pi/2) = -sin 2t written out",
      (FTRAJ, "phase = 2 * t + np.pi / 2\n        p = _stack(np.sin(t), 0.5 * np.cos(phase))\n        v = _stack(np.cos(t), -np.sin(phase))\n        a = _stack(-np.sin(t), -2 * np.cos(phase))\n        j = _stack(-np.cos(t), 4 * np.sin(phase))\n        s = _stack(np.sin(t), 8 * np.cos(phase))",
       "p = _stack(np.sin(t), -0.5 * np.sin(2 * t))\n        v = _stack(np.cos(t), -np.cos(2 * t))\n        a = _stack(-np.sin(t), 2 * np.sin(2 * t))\n        j = _stack(-np.cos(t), 4 * np.cos(2 * t))\n        s = _stack(np.sin(t), -8 * np.sin(2 * t))")),
    # ----------------------------------------------------------------
    M("a5_rhs_off_by_one", "A-5", "index slip in the right-hand side: s'(1) = 1 instead of s(1) = 1",
      (FTRAJ, "    values[4] = 1.0\n    return np.linalg.solve(conditions, values)",
       "    values[5] = 1.0\n    return np.linalg.solve(conditions, values)")),
    C("a5_rewrite_powers", "A-5", "end conditions with i**k (equivalent to the falling factorials given the lower ones)",
      (FTRAJ, "conditions[4 + k] = [_falling(i, k) for i in range(9)]",
       "conditions[4 + k] = [float(i) ** k for i in range(9)]")),
    M("a5_boundary_swapped", "A-5", "four conditions at the end and five at the start (snap at 0)",
      (FTRAJ, "for k in range(4):                      # s^(k)(0) = k! c_k = 0 for k = 0..3",
       "for k in range(5):"),
      (FTRAJ, "for k in range(5):                      # s(1) = 1 and s^(k)(1) = 0 for k = 1..4\n        conditions[4 + k] = [_falling(i, k) for i in range(9)]\n    values[4] = 1.0",
       "for k in range(4):\n        conditions[5 + k] = [_falling(i, k) for i in range(9)]\n    values[5] = 1.0")),
    M("a5_theta_sign", "A-5", "sign slip in the flat theta",
      (FTRAJ, "theta = -np.arctan2(y[..., 0], y[..., 1])", "theta = np.arctan2(y[..., 0], y[..., 1])")),
    M("a5_gravity_sign", "A-5", "a + g_vec instead of a - g_vec",
      (FTRAJ, "f = a - np.array([0.0, -g])", "f = a + np.array([0.0, -g])")),
    M("a5_omega_sign", "A-5", "sign slip in omega_d",
      (FTRAJ, "omega_d = -np.sum(j * x, axis=-1) / thrust", "omega_d = np.sum(j * x, axis=-1) / thrust")),
    M("a5_no_coriolis", "A-5", "the 2 (j . y) omega_d term of tau_d dropped",
      (FTRAJ, "tau_d = -(np.sum(s * x, axis=-1) + 2 * np.sum(j * y, axis=-1) * omega_d) / thrust",
       "tau_d = -np.sum(s * x, axis=-1) / thrust")),
    M("a5_tau_sign", "A-5", "sign slip in tau_d",
      (FTRAJ, "tau_d = -(np.sum(s * x, axis=-1)", "tau_d = (np.sum(s * x, axis=-1)")),
    M("a5_open_loop", "A-2", "A-5 flown open loop from the flatness inputs (no attitude feedback when tau_d is given)",
      (F2D, "        return self.B_inv @ np.array([T, tau])                            # u = B^-1 [T, tau]",
       "        if omega_d or tau_d:\n            tau = self.J * tau_d                 # fly the flatness torque\n        return self.B_inv @ np.array([T, tau])")),
    M("a5_omega_d_dropped", "A-2", "A-5's omega_d feed-forward dropped in the attitude loop",
      (F2D, "- self.K_Dtau * (self.omega - omega_d) + tau_d)", "- self.K_Dtau * self.omega + tau_d)")),
    C("a5_rewrite_scipy", "A-5", "scipy.linalg.solve, numpy Polynomial derivatives, math on the flat outputs",
      (FTRAJ, "    for k in range(5):                      # s(1) = 1 and s^(k)(1) = 0 for k = 1..4\n        conditions[4 + k] = [_falling(i, k) for i in range(9)]\n    values[4] = 1.0\n    return np.linalg.solve(conditions, values)",
       "    from numpy.polynomial import Polynomial\n    import scipy.linalg\n    for k in range(5):\n        conditions[4 + k] = [Polynomial([0] * i + [1]).deriv(k)(1.0) for i in range(9)]\n    values[4] = 1.0\n    return scipy.linalg.solve(conditions, values)"),
      (FTRAJ, "theta = -np.arctan2(y[..., 0], y[..., 1])", "theta = np.arctan2(-y[..., 0], y[..., 1])")),
    # ---------------------------------------------------------------- B-1
    M("b1_left_multiply", "B-1", "quaternion multiplied on the left (world-frame rate)",
      (F3D, "self.q = quat_integrate(self.q, self.omega, self.dt)    # q (x) exp([0, omega dt/2])",
       "from .math_utils import quat_exp, quat_multiply\n        q = quat_multiply(quat_exp(self.omega * self.dt / 2), self.q)\n        self.q = q / np.linalg.norm(q)")),
    M("b1_half_angle", "B-1", "exp([0, omega dt]) without the 1/2",
      (F3D, "quat_integrate(self.q, self.omega, self.dt)", "quat_integrate(self.q, self.omega, 2 * self.dt)")),
    M("b1_wrong_frame", "B-1", "thrust along R^T e3 (row instead of column)",
      (F3D, "(T / self.m) * self.R[:, 2] + self.d", "(T / self.m) * self.R[2, :] + self.d")),
    M("b1_gyro_sign", "B-1", "sign slip in Euler's equation (+ omega x J omega)",
      (F3D, "tau - cross(self.omega, self.J @ self.omega)", "tau + cross(self.omega, self.J @ self.omega)")),
    M("b1_no_disturbance", "B-1", "the disturbance d left out of v'",
      (F3D, "(T / self.m) * self.R[:, 2] + self.d", "(T / self.m) * self.R[:, 2]")),
    M("b1_noise_sqrt_dt", "B-1", "angular noise scaled by sqrt(dt)",
      (F3D, "+ self.dt * self.sigma_r * self.rng.standard_normal(3))",
       "+ np.sqrt(self.dt) * self.sigma_r * self.rng.standard_normal(3))")),
    M("b1_stale_R", "B-1", "R not updated from the new q",
      (F3D, "        self.R = quat_to_R(self.q)\n", "")),
    M("b1_clip_forgotten", "B-1", "rotor forces not clipped",
      (F3D, "self.u = np.minimum(np.maximum(u, self.umin), self.umax)      # clip to the rotor limits",
       "self.u = np.asarray(u, dtype=float)")),
    C("b1_rewrite_scipy", "B-1", "scipy Rotation for q and R, np.cross, np.linalg.solve(J, .)",
      (F3D, "omegadot = self.J_inv @ (tau - cross(self.omega, self.J @ self.omega))",
       "omegadot = np.linalg.solve(self.J, tau - np.cross(self.omega, self.J @ self.omega))"),
      (F3D, "self.q = quat_integrate(self.q, self.omega, self.dt)    # q (x) exp([0, omega dt/2])\n        self.R = quat_to_R(self.q)",
       "from scipy.spatial.transform import Rotation\n        rot = (Rotation.from_quat(self.q, scalar_first=True)\n               * Rotation.from_rotvec(self.omega * self.dt))\n        self.q = rot.as_quat(scalar_first=True)\n        self.R = rot.as_matrix()")),
    # ---------------------------------------------------------------- B-2
    M("b2_world_tilt_then_yaw", "B-2", "tilt computed in the world frame, then yawed (R_AE R_EB^W)",
      (F3D, "z_d_E = R_AE.T @ z_d ", "z_d_E = z_d ")),
    M("b2_error_order", "B-2", "R_e = R^T R_d instead of R_d^T R",
      (F3D, "R_e = R_d.T @ self.R", "R_e = self.R.T @ R_d")),
    M("b2_tilt_sign", "B-2", "tilt by -rho",
      (F3D, "R_EB = axis_angle_to_R(n / n_norm, rho)", "R_EB = axis_angle_to_R(n / n_norm, -rho)")),
    M("b2_yaw_sign", "B-2", "yaw rotation by -yaw_d",
      (F3D, "R_AE = rot_z(yaw_d)", "R_AE = rot_z(-yaw_d)")),
    M("b2_gyro_sign", "B-2", "sign slip in the gyroscopic compensation",
      (F3D, "tau = self.J @ alpha + cross(self.omega, self.J @ self.omega)",
       "tau = self.J @ alpha - cross(self.omega, self.J @ self.omega)")),
    M("b2_thrust_norm", "B-2", "thrust m |f_d| instead of (R e3) . f_d",
      (F3D, "T = self.m * (self.R[:, 2] @ f_d)", "T = self.m * norm(f_d)")),
    M("b2_no_a_d", "B-2", "acceleration feed-forward a_d dropped",
      (F3D, "f_d = (-self.gravity + a_d", "f_d = (-self.gravity")),
    M("b2_spiral_chain_rule", "B-2", "spiral v_x without the factor 2",
      (FTRAJ, "v = _stack(2 * np.cos(2 * t), -2 * np.sin(2 * t), 0.5 + 0 * t)",
       "v = _stack(np.cos(2 * t), -2 * np.sin(2 * t), 0.5 + 0 * t)")),
    C("b2_rewrite_world_tilt", "B-2", "R_d = R_EB^W R_AE with the tilt in the world frame, via scipy's rotvec",
      (F3D, "z_d_E = R_AE.T @ z_d                                            # z_d in the yawed frame E\n        n = cross(E3, z_d_E)                                            # tilt axis (frame E)\n        n_norm = norm(n)\n        if n_norm > 1e-12:\n            rho = math.asin(min(n_norm, 1.0))\n            R_EB = axis_angle_to_R(n / n_norm, rho)                     # tilt e3 onto z_d_E\n        else:                                    # f_d along e3: no tilt, no division by 0\n            R_EB = np.eye(3)\n        R_d = R_AE @ R_EB ",
       "from scipy.spatial.transform import Rotation\n        n = np.cross(E3, z_d)\n        n_norm = np.linalg.norm(n)\n        tilt = (Rotation.from_rotvec(n / n_norm * math.asin(min(n_norm, 1.0))).as_matrix()\n                if n_norm > 1e-12 else np.eye(3))\n        R_d = tilt @ R_AE ")),
    # ---------------------------------------------------------------- B-3
    M("b3_commanded_thrust", "B-3", "L1 predictor driven by the commanded thrust, not the applied one",
      (F3D, "T_applied = self.B[0] @ np.minimum(np.maximum(u, self.umin), self.umax)",
       "T_applied = self.B[0] @ u")),
    M("b3_sum_not_integral", "B-3", "position error summed without dt",
      (F3D, "self.int_e_p = self.int_e_p + (self.p - p_d) * self.dt",
       "self.int_e_p = self.int_e_p + (self.p - p_d)")),
    M("b3_integral_sign", "B-3", "integral of p_d - p (sign slip)",
      (F3D, "self.int_e_p = self.int_e_p + (self.p - p_d) * self.dt",
       "self.int_e_p = self.int_e_p + (p_d - self.p) * self.dt")),
    M("b3_integral_kept_across_reset", "B-3", "the integral in an attribute reset() does not know",
      (F3D, "self.int_e_p = self.int_e_p + (self.p - p_d) * self.dt\n        self.d_hat = self.K_I * self.int_e_p",
       "self._acc = getattr(self, '_acc', np.zeros(3)) + (self.p - p_d) * self.dt\n        self.d_hat = self.K_I * self._acc")),
    M("b3_v_hat_kept_across_reset", "B-3", "the predictor state in an attribute reset() does not know",
      (F3D, "d_new = self._l1_gain * (self.v_hat - self.v)",
       "d_new = self._l1_gain * (getattr(self, '_vh', np.zeros(3)) - self.v)"),
      (F3D, "+ self.d_hat + self.A_s * (self.v_hat - self.v))\n        self.v_hat = self.v_hat + self.dt * v_hat_dot",
       "+ self.d_hat + self.A_s * (getattr(self, '_vh', np.zeros(3)) - self.v))\n        self._vh = getattr(self, '_vh', np.zeros(3)) + self.dt * v_hat_dot")),
    M("b3_l1_gain_sign", "B-3", "sign slip in the adaptation gain",
      (F3D, "self._l1_gain = -self.A_s * e / math.expm1(", "self._l1_gain = self.A_s * e / math.expm1(")),
    M("b3_lpf_swapped", "B-3", "low-pass weights swapped (alpha on the new estimate)",
      (F3D, "self.d_hat = self.lpf_alpha * self.d_hat + (1.0 - self.lpf_alpha) * d_new",
       "self.d_hat = (1.0 - self.lpf_alpha) * self.d_hat + self.lpf_alpha * d_new")),
    M("b3_predictor_no_d_hat", "B-3", "d_hat left out of the predictor",
      (F3D, "+ self.d_hat + self.A_s * (self.v_hat - self.v))", "+ self.A_s * (self.v_hat - self.v))")),
    M("b3_predictor_error_sign", "B-3", "A_s (v - v_hat) instead of A_s (v_hat - v)",
      (F3D, "self.A_s * (self.v_hat - self.v))", "self.A_s * (self.v - self.v_hat))")),
    C("b3_rewrite_expm", "B-3", "the L1 gain as a matrix with scipy.linalg.expm, the integral in place",
      (F3D, "        if self._l1_gain is None:\n            e = math.exp(self.A_s * self.dt)            # expm1: e - 1 without cancellation\n            self._l1_gain = -self.A_s * e / math.expm1(self.A_s * self.dt)   # -(e^{A_s dt} - I)^-1 A_s e^{A_s dt}\n        d_new = self._l1_gain * (self.v_hat - self.v)",
       "        import scipy.linalg\n        A_s = self.A_s * np.eye(3)\n        E = scipy.linalg.expm(A_s * self.dt)\n        d_new = -np.linalg.solve(E - np.eye(3), A_s @ E) @ (self.v_hat - self.v)"),
      (F3D, "self.int_e_p = self.int_e_p + (self.p - p_d) * self.dt",
       "self.int_e_p += (self.p - p_d) * self.dt")),
]


#: Entries written from first principles for issue 17 (what the physics, the noise's
#: statistics, resets, clipping and feed-forward allow to go wrong), not from the list above.
OWN = [
    # ----------------------------------------------------------------
    M("a1_sigma_swapped", "A-1", "velocity noise scaled by sigma_r instead of sigma_t",
      (F2D, "self.dt * self.sigma_t * self.rng.standard_normal(2)",
       "self.dt * self.sigma_r * self.rng.standard_normal(2)")),
    M("a1_one_draw_for_both_axes", "A-1", "one normal draw added to both velocity components",
      (F2D, "self.dt * self.sigma_t * self.rng.standard_normal(2)",
       "self.dt * self.sigma_t * self.rng.standard_normal()")),
    M("a1_uniform_noise", "A-1", "uniform noise on [-1, 1] instead of a standard normal draw",
      (F2D, "self.dt * self.sigma_t * self.rng.standard_normal(2)",
       "self.dt * self.sigma_t * self.rng.uniform(-1.0, 1.0, 2)")),
    M("a1_symplectic_theta", "A-1", "theta advanced with the new omega (semi-implicit Euler)",
      (F2D, "thetadot = self.omega", "thetadot = self.omega + self.dt * tau / self.J")),
    M("a1_B_transposed", "A-1", "[T, tau] = B^T u",
      (F2D, "T, tau = self.B @ self.u", "T, tau = self.B.T @ self.u")),
    M("a1_upper_clip_only", "A-1", "rotor forces clipped at umax only (negative forces kept)",
      (F2D, "self.u = np.minimum(np.maximum(u, self.umin), self.umax)",
       "self.u = np.minimum(np.asarray(u, dtype=float), self.umax)")),
    # ----------------------------------------------------------------
    M("a2_no_tau_d", "A-2", "A-5's angular-acceleration feed-forward tau_d left out",
      (F2D, "- self.K_Dtau * (self.omega - omega_d) + tau_d)",
       "- self.K_Dtau * (self.omega - omega_d))")),
    M("a2_thrust_fy", "A-2", "thrust m f_d,y (the vertical component) instead of the projection",
      (F2D, "T = self.m * (-np.sin(self.theta) * f_d[0] + np.cos(self.theta) * f_d[1])",
       "T = self.m * f_d[1]")),
    M("a2_no_v_d", "A-2", "velocity feed-forward v_d left out (K_D v)",
      (F2D, "- self.K_D * (self.v - v_d))", "- self.K_D * self.v)")),
    # ----------------------------------------------------------------
    C("a3_gain_every_step", "A-3", "control.lqr solved in every call (slow, against the hint, but right)",
      (F2D, "U = -self.K_lqr @ (x - x_d)                       # U = -K (x - x_d)",
       "import control\n        K, _, _ = control.lqr(*lqr_hover_model(self.g), self.Q_lqr, self.R_lqr)\n"
       "        U = -np.asarray(K) @ (x - x_d)")),
    M("a3_error_sign", "A-3", "U = -K (x_d - x) (error the wrong way round)",
      (F2D, "U = -self.K_lqr @ (x - x_d)", "U = -self.K_lqr @ (x_d - x)")),
    M("a3_angle_sign_in_state", "A-3", "theta and omega entered with the opposite sign in x",
      (F2D, "self.v[0], self.v[1], self.theta, self.omega])",
       "self.v[0], self.v[1], -self.theta, -self.omega])")),
    # ----------------------------------------------------------------
    M("a4_vx_sign", "A-4", "sign slip in v_x (d/dt sin t = -cos t)",
      (FTRAJ, "v = _stack(np.cos(t), -np.sin(phase))", "v = _stack(-np.cos(t), -np.sin(phase))")),
    M("a4_amplitude", "A-4", "the 0.5 of p_y dropped (derivatives kept)",
      (FTRAJ, "p = _stack(np.sin(t), 0.5 * np.cos(phase))", "p = _stack(np.sin(t), np.cos(phase))")),
    # ----------------------------------------------------------------
    M("a5_thrust_fy", "A-5", "T/m = (a - g_vec)_y (small-angle habit) instead of |a - g_vec|",
      (FTRAJ, "thrust = np.linalg.norm(f, axis=-1)", "thrust = f[..., 1]")),
    M("a5_body_x_sign", "A-5", "body x axis [cos theta, -sin theta]",
      (FTRAJ, "x = np.stack([np.cos(theta), np.sin(theta)], axis=-1)",
       "x = np.stack([np.cos(theta), -np.sin(theta)], axis=-1)")),
    C("a5_rewrite_unit_start", "A-5", "start conditions as c_k = 0 (no factorials: the same equations)",
      (FTRAJ, "conditions[k, k] = math.factorial(k)", "conditions[k, k] = 1.0")),
    # ---------------------------------------------------------------- B-1
    M("b1_sigma_swapped", "B-1", "velocity noise scaled by sigma_r instead of sigma_t",
      (F3D, "self.dt * self.sigma_t * self.rng.standard_normal(3)",
       "self.dt * self.sigma_r * self.rng.standard_normal(3)")),
    M("b1_noise_on_position", "B-1", "translational noise added to p instead of v",
      (F3D, "self.p = self.p + self.dt * pdot",
       "self.p = self.p + self.dt * pdot + self.dt * self.sigma_t * self.rng.standard_normal(3)"),
      (F3D, "self.v = self.v + self.dt * vdot + self.dt * self.sigma_t * self.rng.standard_normal(3)",
       "self.v = self.v + self.dt * vdot")),
    M("b1_J_not_inverted", "B-1", "omega' = J (tau - omega x J omega)",
      (F3D, "omegadot = self.J_inv @ (tau", "omegadot = self.J @ (tau")),
    M("b1_new_omega_in_q", "B-1", "q integrated with the updated omega",
      (F3D, "self.q = quat_integrate(self.q, self.omega, self.dt)",
       "self.q = quat_integrate(self.q, self.omega + self.dt * omegadot, self.dt)")),
    C("b1_noise_order", "B-1", "omega's noise drawn before v's (another order, the same distribution)",
      (F3D, "        self.p = self.p + self.dt * pdot\n",
       "        n_omega = self.rng.standard_normal(3)\n        self.p = self.p + self.dt * pdot\n"),
      (F3D, "+ self.dt * self.sigma_r * self.rng.standard_normal(3))",
       "+ self.dt * self.sigma_r * n_omega)")),
    # ---------------------------------------------------------------- B-2
    M("b2_vee_sign", "B-2", "attitude error vee(R_e^T - R_e) (sign)",
      (F3D, "vee(R_e - R_e.T)", "vee(R_e.T - R_e)")),
    M("b2_no_gyroscopic_term", "B-2", "the gyroscopic feed-forward omega x J omega left out",
      (F3D, "tau = self.J @ alpha + cross(self.omega, self.J @ self.omega)", "tau = self.J @ alpha")),
    M("b2_no_guard", "B-2", "no guard for |n| = 0 (NaN when f_d is vertical)",
      (F3D, "if n_norm > 1e-12:", "if True:")),
    M("b2_spiral_ay_sign", "B-2", "sign slip in the spiral's a_y",
      (FTRAJ, "a = _stack(-4 * np.sin(2 * t), -4 * np.cos(2 * t), 0 * t)",
       "a = _stack(-4 * np.sin(2 * t), 4 * np.cos(2 * t), 0 * t)")),
    M("b2_thrust_fz", "B-2", "thrust m f_d,z instead of (R e3) . f_d",
      (F3D, "T = self.m * (self.R[:, 2] @ f_d)", "T = self.m * f_d[2]")),
    # ---------------------------------------------------------------- B-3
    M("b3_previous_thrust", "B-3", "L1 predictor driven by the last step's applied thrust (self.u)",
      (F3D, "T_applied = self.B[0] @ np.minimum(np.maximum(u, self.umin), self.umax)",
       "T_applied = self.B[0] @ self.u")),
    M("b3_gain_without_exp", "B-3", "adaptation gain -a_s / (e^{a_s dt} - 1), without e^{a_s dt}",
      (F3D, "self._l1_gain = -self.A_s * e / math.expm1(", "self._l1_gain = -self.A_s / math.expm1(")),
    M("b3_no_lowpass", "B-3", "d_hat = d_new (the low-pass filter left out)",
      (F3D, "self.d_hat = self.lpf_alpha * self.d_hat + (1.0 - self.lpf_alpha) * d_new",
       "self.d_hat = d_new")),
    M("b3_proportional", "B-3", "d_hat = K_I (p - p_d): the error itself, not its integral",
      (F3D, "self.d_hat = self.K_I * self.int_e_p", "self.d_hat = self.K_I * (self.p - p_d)")),
    M("b3_predictor_without_dt", "B-3", "v_hat += v_hat' (dt left out of the predictor step)",
      (F3D, "self.v_hat = self.v_hat + self.dt * v_hat_dot", "self.v_hat = self.v_hat + v_hat_dot")),
    C("b3_gain_every_step", "B-3", "the L1 gain recomputed in every call (no cache)",
      (F3D, "if self._l1_gain is None:", "if True:")),
]
CATALOGUE += OWN


def apply(mutation, out, root=grade.ROOT):
    """Write the student files with ``mutation`` applied under ``out`` (a submission)."""
    texts = {rel: (root / rel).read_text() for rel in grade.student_files(root)}
    for rel, old, new in mutation.patches:
        count = texts[rel].count(old)
        if count != 1:
            raise ValueError(f"{mutation.name}: the text to patch occurs {count} times in {rel}: "
                             f"{old[:60]!r}")
        texts[rel] = texts[rel].replace(old, new)
    for rel, text in texts.items():
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_text(text)
    return out


def grade_mutation(mutation, **options):
    """The :class:`grade.Grade` of the solution with ``mutation`` applied (hidden tests on)."""
    with tempfile.TemporaryDirectory(prefix="am_mutation_") as tmp:
        return grade.grade(apply(mutation, Path(tmp)), grade.HIDDEN_TESTS, **options)


def public_points(result):
    """``{problem: points}`` of the same run with the public tests only (the practice grade
    a student sees with ``check``: public weights scaled to the problem's points)."""
    rows = grade.score([t for t in result.tests if not t.hidden], hidden=False)
    return {r["problem"]: r["points"] for r in rows}


def verdict(mutation, result, baseline):
    """'' if the entry behaves as it must, else why not.

    A mistake loses at least half of its problem at the hidden grade and at least a
    quarter with the public tests alone (so that it shows before the deadline); a rewrite
    keeps every point of both; outside its problem an entry costs at most 1 point, and no
    hidden test of another problem may fail (tests use the reference, or tabulated
    reference values, for the other problems' functions).
    """
    points = {r["problem"]: r["points"] for r in result.rows}
    public = public_points(result)
    own, full = points[mutation.problem], grade.POINTS[mutation.problem]
    charged = sorted({t.problem for t in result.tests if t.hidden and t.outcome != "passed"
                      and t.problem != mutation.problem})
    if charged:
        return f"hidden tests of {', '.join(charged)} fail too"
    outside = sum(baseline[p] - v for p, v in points.items() if p != mutation.problem)
    if outside > 1 + 1e-9:
        return f"costs {outside:g} points outside {mutation.problem}"
    if mutation.kind == "mistake" and own > full / 2:
        return f"keeps {own:g} of {full} points"
    if mutation.kind == "mistake" and public[mutation.problem] > 0.75 * full:
        return f"public tests alone keep {public[mutation.problem]:g} of {full} points"
    if mutation.kind == "rewrite" and (own < full or public[mutation.problem] < full):
        return f"loses {full - min(own, public[mutation.problem]):g} points"
    return ""


def cascade(mutation, result, baseline):
    """Points lost in other problems."""
    lost = {r["problem"]: baseline[r["problem"]] - r["points"] for r in result.rows
            if r["problem"] != mutation.problem and r["points"] < baseline[r["problem"]]}
    return ", ".join(f"{p} -{v:g}" for p, v in lost.items()) or "-"


def figures(results):
    """Per problem, over its mistakes: how many lose at least a quarter with the public tests
    only, and at least half at the hidden grade (``results``: [(mutation, grade result)])."""
    lines = ["| problem | mistakes | lose >= 1/4, public tests only | lose >= 1/2, hidden grade |",
             "|---|---:|---:|---:|"]
    for problem, full in grade.POINTS.items():
        mine = [(m, r) for m, r in results if m.kind == "mistake" and m.problem == problem]
        if not mine:
            continue
        public = sum(public_points(r)[problem] <= 0.75 * full for _, r in mine)
        hidden = sum({x["problem"]: x["points"] for x in r.rows}[problem] <= full / 2
                     for _, r in mine)
        lines.append(f"| {problem} | {len(mine)} | {public} | {hidden} |")
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m aerial_mobility.instructor.mutations",
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument("--only", nargs="+", metavar="NAME", help="grade only these entries")
    parser.add_argument("--own", action="store_true",
                        help="grade only the entries written from first principles (OWN)")
    parser.add_argument("--markdown", metavar="PATH", help="also write the table as Markdown")
    parser.add_argument("--unisolated", action="store_true", help="passed on to the grader")
    args = parser.parse_args(argv)
    names = {m.name for m in CATALOGUE}
    unknown = sorted(set(args.only or ()) - names)
    if unknown:
        print(f"mutations: error: no entry {', '.join(unknown)}", file=sys.stderr)
        return 2
    pool = OWN if args.own else CATALOGUE
    entries = [m for m in pool if not args.only or m.name in args.only]
    options = {"unisolated": args.unisolated}
    try:
        with tempfile.TemporaryDirectory(prefix="am_solution_") as tmp:
            base = grade.grade(apply(Mutation("solution", "", "", "", ()), Path(tmp)),
                               grade.HIDDEN_TESTS, **options)
    except grade.GradeError as exc:
        print(f"mutations: error: {exc}", file=sys.stderr)
        return 2
    baseline = {r["problem"]: r["points"] for r in base.rows}
    rows = ["| entry | kind | problem | what | points before | hidden grade | public tests "
            "only | other problems | total | verdict |", "|---|---|---|---|---|---|---|---|---|---|"]
    print(f"solution: {base.total:g} / 100")
    bad, results = 0, []
    for m in entries:
        result = grade_mutation(m, **options)
        results.append((m, result))
        points = {r["problem"]: r["points"] for r in result.rows}
        why = verdict(m, result, baseline)
        bad += bool(why)
        what = m.what.replace("|", "\\|")
        line = (f"| {m.name} | {m.kind} | {m.problem} | {what} | {baseline[m.problem]:g} / "
                f"{grade.POINTS[m.problem]} | {points[m.problem]:g} | "
                f"{public_points(result)[m.problem]:g} | {cascade(m, result, baseline)}"
                f" | {result.total:g} | {why or 'ok'} |")
        rows.append(line)
        print(line, flush=True)
    summary = figures(results)
    print("\n".join(summary))
    if args.markdown:
        from ..course.files import atomic_write
        atomic_write(args.markdown, "\n".join(rows + [""] + summary) + "\n")
    print(f"{len(entries) - bad} of {len(entries)} entries as they must be")
    return 1 if bad else 0

if __name__ == "__main__":
    sys.exit(main())
