"""Hidden tests of Part B: reference values at random states, closed loops, properties."""
import math

import numpy as np
import pytest

from hidden_support import (STATE_3D, check, compare_runs, fly_law, fly_model, mismatches,
                            noise_check, quiet, random_gains, random_rotation, ref_3d,
                            ref_traj, student_3d, student_traj)
from am_reference.math_utils import quat_to_R

S, R = student_3d.Quadrotor, ref_3d.Quadrotor
ZERO = np.zeros(3)


def set_state(robot, rng, spin=4.0):
    robot.p, robot.v = rng.uniform(-2, 2, 3), rng.uniform(-3, 3, 3)
    robot.q = random_rotation(rng)
    robot.R = quat_to_R(robot.q)
    robot.omega = rng.uniform(-spin, spin, 3)


def upright(robot, rng):
    """A random attitude within 60 degrees of level (the desired thrust axis points up)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0, math.pi / 3)
    yaw = rng.uniform(-math.pi, math.pi)
    q_tilt = np.r_[math.cos(angle / 2), math.sin(angle / 2) * axis]
    q_yaw = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    from am_reference.math_utils import quat_multiply
    robot.q = quat_multiply(q_yaw, q_tilt)
    robot.R = quat_to_R(robot.q)


def same_attitude(label, a, b):
    sign = 1.0 if np.dot(a.q, b.q) >= 0 else -1.0           # q and -q are one attitude
    return [mismatches(label + ": q", sign * np.asarray(a.q), b.q),
            mismatches(label + ": R", a.R, b.R)]


# ------------------------------------------------------------------ B-1
@pytest.mark.B1(weight=2.5)
def test_b1_dynamics_matches_the_reference_at_random_states():
    """Noise off (the noise is tested by its statistics: a model may draw it in any order)."""
    rng = np.random.default_rng(111)
    out = []
    for i in range(50):
        stu, ref = quiet(S(seed=i)), quiet(R(seed=i))
        d = rng.uniform(-1, 1, 3) if i % 2 else np.zeros(3)
        for robot in (stu, ref):
            set_state(robot, np.random.default_rng(1100 + i))
            robot.d = d.copy()
        u = rng.uniform(-0.05, 0.17, 4)                      # in and out of [umin, umax]
        stu.dynamics(u.copy() if i % 2 else list(u))
        ref.dynamics(u.copy())
        for name in ("p", "v", "omega", "u", "t"):
            out.append(mismatches(f"Quadrotor.dynamics: {name} (state {i})",
                                  getattr(stu, name), getattr(ref, name)))
        out += same_attitude(f"Quadrotor.dynamics (state {i})", stu, ref)
    check(out)


@pytest.mark.B1(weight=1.5, timeout=120)
def test_b1_closed_loop_with_the_reference_controller():
    """The student's model under the reference cascaded law: noise off, disturbance on,
    then a reset and a spinning start."""
    spiral = ref_traj.Spiral(ref_traj.YawRamp(math.pi / 3, 3.0))
    ref = spiral.update(0.01 * np.arange(300))

    def control(robot, k, t):
        return robot.cascaded_control(ref.p[k], ref.v[k], ref.a[k], ref.yaw[k])

    names = ("p", "v", "R", "omega")                 # R, not q: q and -q are one attitude
    runs = []
    for cls in (S, R):
        robot, law = quiet(cls(seed=41)), quiet(R())
        first = fly_model(robot, law, control, 300, names,
                          lambda t: np.array([0.5, math.sin(t), 1.0]))
        robot.reset(seed=42)
        robot.omega = np.array([1.0, -2.0, 0.5])
        runs.append(np.vstack([first, fly_model(robot, law, control, 150, names)]))
    check([compare_runs("B-1 model under the reference cascaded control", *runs)])


@pytest.mark.B1(weight=6, timeout=300)
def test_b1_noise_statistics_at_random_states():
    """Noise on, other sigmas and seeds, a disturbance: p, q, R, u as the noise-free
    reference; v and omega the reference plus independent normal noise of standard
    deviation dt sigma."""
    rng = np.random.default_rng(222)
    states, inputs = [], []
    for i in range(6):
        x = S()
        set_state(x, rng)
        states.append((x.p, x.v, x.q, x.omega, rng.uniform(-1, 1, 3) if i % 2 else ZERO))
        inputs.append(rng.uniform(-0.05, 0.17, 4))
    sigma_t, sigma_r = 0.3, 0.45

    def make():
        robot = S(seed=78)
        robot.sigma_t, robot.sigma_r = sigma_t, sigma_r
        return robot

    def put(robot, x):
        robot.p, robot.v, robot.q = np.array(x[0]), np.array(x[1]), np.array(x[2])
        robot.R, robot.omega, robot.d = quat_to_R(np.array(x[2])), np.array(x[3]), np.array(x[4])

    def split(robot):
        q = np.asarray(robot.q, dtype=float)
        return (np.r_[robot.p, q * np.sign(q[0]), np.ravel(robot.R), robot.u],
                np.r_[robot.v, robot.omega])
    noise_check("Quadrotor.dynamics", make, R, put, states, inputs, 250,
                (0.01 * sigma_t,) * 3 + (0.01 * sigma_r,) * 3,
                ("v[0]", "v[1]", "v[2]", "omega[0]", "omega[1]", "omega[2]"), split)


@pytest.mark.B1(weight=0.5)
def test_b1_thrust_along_body_z_and_gyroscopic_coupling():
    rng = np.random.default_rng(12)
    robot = quiet(S())
    upright(robot, rng)
    R0 = robot.R.copy()
    u = np.full(4, 0.1)
    robot.dynamics(u)
    expected_v = robot.dt * (np.array([0, 0, -robot.g]) + 0.4 / robot.m * R0[:, 2])
    check([mismatches("v after one step (thrust along R e3)", robot.v, expected_v)])
    robot = quiet(S())
    robot.omega = np.array([3.0, 2.0, 1.0])
    robot.dynamics(robot.u)                                 # hover input: no torque
    J, w = robot.J, np.array([3.0, 2.0, 1.0])
    expected = w + robot.dt * np.linalg.solve(J, -np.cross(w, J @ w))
    check([mismatches("omega after one torque-free step (Euler's equation)", robot.omega,
                      expected)])


# ------------------------------------------------------------------ B-2
@pytest.mark.B2(weight=6)
def test_b2_cascaded_control_and_spiral_match_the_reference():
    rng = np.random.default_rng(222)
    out = []
    for i in range(60):
        stu, ref = S(), R()
        gains = random_gains(rng)
        for robot in (stu, ref):
            state = np.random.default_rng(2200 + i)
            set_state(robot, state)
            upright(robot, state)
            for k, v in gains.items():
                setattr(robot, k, v)
        p_d = rng.uniform(-0.8, 0.8, 3)
        v_d, a_d = rng.uniform(-1, 1, 3), rng.uniform(-3, 3, 3)
        if i % 5 == 0:                                      # f_d straight up: no tilt
            p_d[:2], v_d[:2], a_d[:2] = stu.p[:2], stu.v[:2], 0.0
        yaw_d = rng.uniform(-math.pi, math.pi)
        out.append(mismatches(f"Quadrotor.cascaded_control (state {i})",
                              stu.cascaded_control(p_d.copy(), v_d.copy(), a_d.copy(), yaw_d),
                              ref.cascaded_control(p_d, v_d, a_d, yaw_d)))
    t = rng.uniform(0, 10, 40)
    for name in "pva":
        out.append(mismatches(f"Spiral.update: {name}", getattr(student_traj.Spiral().update(t), name),
                              getattr(ref_traj.Spiral().update(t), name)))
        out.append(mismatches(f"Spiral.update (scalar t): {name}",
                              getattr(student_traj.Spiral().update(1.3), name),
                              getattr(ref_traj.Spiral().update(1.3), name)))
    check(out)


@pytest.mark.B2(weight=6, timeout=120)
def test_b2_closed_loop_on_the_reference_model():
    t = 0.01 * np.arange(300)
    yaw = ref_traj.YawRamp(math.pi / 3, 3.0)(t)            # the ramp (given code)
    runs = []
    for traj_module, cls in ((student_traj, S), (ref_traj, R)):
        ref = traj_module.Spiral().update(t.copy())
        p, v, a = (np.asarray(getattr(ref, name), dtype=float) for name in "pva")

        def control(robot, k, time, p=p, v=v, a=a):
            return robot.cascaded_control(p[k], v[k], a[k], float(yaw[k]))

        model, robot = R(seed=51), cls()
        first = fly_law(model, robot, control, 300, STATE_3D)
        model.reset(seed=52)
        robot.reset()
        second = fly_law(model, robot,
                         lambda r, k, time: r.cascaded_control(np.ones(3), ZERO, ZERO, 0.8),
                         200, STATE_3D)
        model.reset(seed=53)
        quiet(model)                                  # straight up: f_d vertical, |n| = 0
        robot.reset()
        third = fly_law(model, robot, lambda r, k, time: r.cascaded_control(
            np.array([0, 0, 1.0]), ZERO, ZERO, 0.0), 100, STATE_3D)
        runs.append(np.vstack([first, second, third]))
    check([compare_runs("B-2 spiral with yaw ramp, then a yawed setpoint, then straight up",
                        *runs)])


@pytest.mark.B2(weight=2, timeout=300)
def test_b2_yawed_setpoints_are_reached_on_the_reference_model():
    rng = np.random.default_rng(9)
    for _ in range(2):
        model, robot = quiet(R()), S()
        p_d, yaw_d = rng.uniform(-1, 1, 3), rng.uniform(-1.0, 1.0)
        fly_law(model, robot, lambda r, k, t: r.cascaded_control(p_d, ZERO, ZERO, yaw_d), 1200,
                STATE_3D)
        assert np.linalg.norm(model.p - p_d) < 2e-3, f"setpoint {p_d} not reached: {model.p}"
        yaw = math.atan2(model.R[1, 0], model.R[0, 0])
        assert abs(math.remainder(yaw - yaw_d, 2 * math.pi)) < 1e-3, f"yaw {yaw} != {yaw_d}"


# ------------------------------------------------------------------ B-3
def estimator_run(cls, method, seed, steps, rng_inputs):
    """The estimator methods alone, called as adaptive_control calls them, with a reset."""
    robot = cls(seed=seed)
    robot.adaptive = method
    robot.K_I, robot.A_s, robot.lpf_alpha = 2.5, -1.5, 0.4
    rng = np.random.default_rng(rng_inputs)
    out = []
    for k in range(steps):
        if k == steps // 2:
            robot.reset()
        robot.p, robot.v = rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3)
        upright(robot, rng)
        p_d = rng.uniform(-1, 1, 3)
        u = rng.uniform(-0.05, 0.2, 4)                      # saturating commands included
        if method == "integral":
            cls._integral_update(robot, p_d)
        else:
            cls._l1_update(robot)
            cls._l1_predict(robot, u)
        out.append(np.array(robot.d_hat, dtype=float).copy())
    return np.array(out)


@pytest.mark.B3(weight=4.5)
def test_b3_estimators_match_the_reference_at_random_states():
    out = []
    for method in ("integral", "l1"):
        got, want = (estimator_run(cls, method, 3, 40, 333) for cls in (S, R))
        name = "_integral_update" if method == "integral" else "_l1_update/_l1_predict"
        out.append(compare_runs(f"Quadrotor.{name}: d_hat", got, want, rtol=1e-7, atol=1e-10))
    check(out)


def adaptive_law(model, method, demand):
    """adaptive_control with the student's estimator and the reference cascaded law: the
    estimator's update, the reference law on f_d - d_hat (on the model's state, which the
    student's vehicle was just put in), then the L1 predictor with that command."""
    def control(robot, k, t):
        p_d, v_d, a_d = demand(k)
        if method == "integral":
            robot._integral_update(p_d)
        else:
            robot._l1_update()
        d_hat = np.asarray(robot.d_hat, dtype=float)
        u = R.cascaded_control(model, p_d, v_d, a_d - d_hat, 0.0)
        if method == "l1":
            robot._l1_predict(u)
        return u
    return control


@pytest.mark.B3(weight=4.5, timeout=300)
def test_b3_closed_loops_on_the_reference_model_and_controller():
    spiral = ref_traj.Spiral().update(0.01 * np.arange(400))

    def demand(k):
        if k < 250:
            return np.array([2.0, 2.0, 3.0]), ZERO, ZERO
        return spiral.p[k], spiral.v[k], spiral.a[k]

    def disturbance(t):
        return np.array([0.5, math.sin(t), math.cos(math.sqrt(2) * t)])

    out = []
    for method in ("integral", "l1"):
        runs = []
        for cls in (S, R):
            model, robot = R(seed=61), cls()
            robot.adaptive = method
            control = adaptive_law(model, method, demand)
            first = fly_law(model, robot, control, 400, STATE_3D, disturbance, extra=("d_hat",))
            model.reset(seed=62)
            robot.reset()
            runs.append(np.vstack([first, fly_law(model, robot, control, 150, STATE_3D,
                                                  disturbance, extra=("d_hat",))]))
        out.append(compare_runs(f"B-3 {method} on a saturating setpoint and the spiral, "
                                "with a reset", *runs))
    check(out)


@pytest.mark.B3(weight=1.5, timeout=300)
def test_b3_estimates_converge_to_a_constant_disturbance():
    d = np.array([0.5, -0.4, 1.0])
    for method, steps in (("integral", 1200), ("l1", 600)):
        model, robot = quiet(R()), S()
        robot.adaptive = method
        control = adaptive_law(model, method, lambda k: (np.ones(3), ZERO, ZERO))
        fly_law(model, robot, control, steps, STATE_3D, lambda t: d)
        d_hat = np.asarray(robot.d_hat, dtype=float)
        assert np.linalg.norm(d_hat - d) < 0.05, f"{method}: d_hat = {d_hat}"
        assert np.linalg.norm(model.p - np.ones(3)) < 0.02, f"{method}: p = {model.p}"
