"""Hidden tests of Part A: reference values at random states, closed loops, properties.

Each problem: its functions against the instructor's reference at many random states
(edge cases included), a closed loop that uses the reference for the other problems'
functions (with noise, seeded, and a reset in the middle), and a property.
"""
import math

import numpy as np
import pytest

from hidden_support import (STATE_2D, check, compare_runs, fly, fly_law, fly_model,
                            mismatches, noise_check, quiet, random_gains, ref_2d, ref_traj,
                            student_2d, student_traj)

S, R = student_2d.Quadrotor_2D, ref_2d.Quadrotor_2D
G = 9.81


def set_state(robot, rng):
    robot.p, robot.v = rng.uniform(-2, 2, 2), rng.uniform(-3, 3, 2)
    robot.theta, robot.omega = rng.uniform(-1.2, 1.2), rng.uniform(-5, 5)


def twins(seed, cls_a=S, cls_b=R):
    a, b = cls_a(seed=seed), cls_b(seed=seed)
    return a, b


# ------------------------------------------------------------------
@pytest.mark.A1(weight=1.5)
def test_a1_dynamics_matches_the_reference_at_random_states():
    """Noise off (the noise is tested by its statistics: a model may draw it in any order)."""
    rng = np.random.default_rng(101)
    out = []
    for i in range(60):
        stu, ref = (quiet(robot) for robot in twins(i))
        state = np.random.default_rng(1000 + i)
        set_state(stu, state)
        set_state(ref, np.random.default_rng(1000 + i))
        u = rng.uniform(-0.1, 0.35, 2)               # in and out of [umin, umax]
        stu.dynamics(u.copy() if i % 2 else list(u))
        ref.dynamics(u.copy())
        for name in ("p", "v", "theta", "omega", "u", "t"):
            out.append(mismatches(f"Quadrotor_2D.dynamics: {name} (state {i})",
                                  getattr(stu, name), getattr(ref, name)))
        out.append("" if stu.step == ref.step else "Quadrotor_2D.dynamics: step not counted")
    check(out)


@pytest.mark.A1(weight=1.25)
def test_a1_closed_loop_with_the_reference_controller():
    """The student's model under the reference cascaded law, noise off, a reset in the
    middle and a tilted, spinning start."""
    def control(robot, k, t):
        p_d = np.array([1.0, 1.0]) if k < 150 else np.array([-0.5, 0.3])
        return robot.cascaded_control(p_d, np.zeros(2), np.zeros(2))

    runs = []
    for cls in (S, R):
        robot, law = quiet(cls(seed=5)), quiet(R())
        first = fly_model(robot, law, control, 250, STATE_2D)
        robot.reset(seed=6)
        robot.theta, robot.omega = 0.4, -2.0
        runs.append(np.vstack([first, fly_model(robot, law, control, 150, STATE_2D)]))
    check([compare_runs("A-1 model under the reference cascaded control", *runs)])


@pytest.mark.A1(weight=3.75, timeout=300)
def test_a1_noise_statistics_at_random_states():
    """Noise on, other sigmas and seeds: p, theta, u as the noise-free reference; v and
    omega the reference plus independent normal noise of standard deviation dt sigma."""
    rng = np.random.default_rng(111)
    states, inputs = [], []
    for _ in range(6):
        x = S()
        set_state(x, rng)
        states.append((x.p, x.v, x.theta, x.omega))
        inputs.append(rng.uniform(-0.1, 0.35, 2))
    sigma_t, sigma_r = 0.3, 0.45

    def make():
        robot = S(seed=77)
        robot.sigma_t, robot.sigma_r = sigma_t, sigma_r
        return robot

    def put(robot, x):
        robot.p, robot.v, robot.theta, robot.omega = np.array(x[0]), np.array(x[1]), x[2], x[3]

    def split(robot):
        return (np.r_[robot.p, robot.theta, robot.u], np.r_[robot.v, robot.omega])
    noise_check("Quadrotor_2D.dynamics", make, R, put, states, inputs, 250,
                (0.01 * sigma_t, 0.01 * sigma_t, 0.01 * sigma_r), ("v[0]", "v[1]", "omega"),
                split)


@pytest.mark.A1(weight=0.5)
def test_a1_free_fall_and_spin_up_with_noise_off():
    robot = quiet(S())
    for _ in range(100):
        robot.dynamics(np.zeros(2))                  # rotors off: free fall
    check([mismatches("free fall v", robot.v, [0.0, -G], rtol=1e-9),
           mismatches("free fall p", robot.p, [0.0, -G * 0.01 * 0.01 * 99 * 100 / 2],
                      rtol=1e-9)])
    robot = quiet(S())
    u = np.array([0.0, robot.umax])                  # one rotor: pure torque + thrust
    robot.dynamics(u)
    tau = robot.arm * robot.umax
    check([mismatches("omega after one step", robot.omega, robot.dt * tau / robot.J),
           mismatches("theta after one step", robot.theta, 0.0)])


# ------------------------------------------------------------------
def random_demands(rng, i):
    p_d, v_d, a_d = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2), rng.uniform(-3, 3, 2)
    if i % 3 == 0:
        a_d[1] = rng.uniform(-40, -15)               # f_d,y < 0: atan2, not arctan
    return p_d, v_d, a_d


@pytest.mark.A2(weight=3)
def test_a2_cascaded_control_matches_the_reference_at_random_states():
    rng = np.random.default_rng(202)
    out = []
    for i in range(60):
        stu, ref = S(), R()
        gains = random_gains(rng)
        for robot in (stu, ref):
            set_state(robot, np.random.default_rng(2000 + i))
            for k, v in gains.items():
                setattr(robot, k, v)
        p_d, v_d, a_d = random_demands(rng, i)
        ff = (rng.uniform(-3, 3), rng.uniform(-30, 30)) if i % 2 else ()   # A-5's omega_d, tau_d
        out.append(mismatches(f"Quadrotor_2D.cascaded_control (state {i}"
                              f"{', with omega_d, tau_d' if ff else ''})",
                              stu.cascaded_control(p_d.copy(), v_d.copy(), a_d.copy(), *ff),
                              ref.cascaded_control(p_d, v_d, a_d, *ff)))
    check(out)


@pytest.mark.A2(weight=3)
def test_a2_closed_loop_on_the_reference_model():
    def control(robot, k, t):
        if k < 200:
            return robot.cascaded_control(np.array([1.0, 1.0]), np.zeros(2), np.zeros(2))
        return robot.cascaded_control(np.array([math.sin(t), 0.3]),
                                      np.array([math.cos(t), 0.0]),
                                      np.array([-math.sin(t), -14.0]))   # f_d,y < 0 for a moment

    flat = ref_traj.FlatFeedforward(ref_traj.RestToRest(2.0), G).update(0.01 * np.arange(201))

    def with_feedforward(robot, k, t):                       # A-5's run: omega_d, tau_d given
        return robot.cascaded_control(flat.p[k], flat.v[k], flat.a[k], float(flat.omega_d[k]),
                                      float(flat.tau_d[k]))

    runs = []
    for cls in (S, R):
        model, robot = R(seed=8), cls()
        first = fly_law(model, robot, control, 200, STATE_2D)
        model.reset(seed=9)
        robot.reset()
        second = fly_law(model, robot, lambda r, k, t: control(r, 200 + k, t), 12, STATE_2D)
        model.reset(seed=10)
        robot.reset()
        runs.append(np.vstack([first, second, fly_law(model, robot, with_feedforward, 201,
                                                      STATE_2D)]))
    check([compare_runs("A-2 cascaded control on the reference model (setpoint, f_d,y < 0, "
                        "A-5's polynomial with feed-forward)", *runs)])


@pytest.mark.A2(weight=1, timeout=300)
def test_a2_setpoints_are_reached_from_random_starts():
    rng = np.random.default_rng(7)
    for i in range(3):
        model, robot = quiet(R()), S()
        set_state(model, rng)
        model.theta, model.omega = 0.3 * model.theta, 0.3 * model.omega
        p_d = rng.uniform(-1, 1, 2)
        fly_law(model, robot, lambda r, k, t: r.cascaded_control(p_d, np.zeros(2), np.zeros(2)),
                600, STATE_2D)
        assert np.linalg.norm(model.p - p_d) < 1e-3, f"setpoint {p_d} not reached: {model.p}"


# ------------------------------------------------------------------
def random_weights(rng):
    return (np.diag(rng.uniform(0.5, 20, 6)), np.diag(rng.uniform(0.01, 2, 2)))


@pytest.mark.A3(weight=3, timeout=300)
def test_a3_lqr_model_and_control_match_the_reference_at_random_states():
    rng = np.random.default_rng(303)
    out = []
    for g in (9.81, 3.7, 24.8):
        for name, got, want in zip("AB", student_2d.lqr_hover_model(g), ref_2d.lqr_hover_model(g)):
            out.append(mismatches(f"lqr_hover_model({g}) {name}", got, want))
    for i in range(12):
        stu, ref = S(), R()
        Q, W = random_weights(rng)
        for robot in (stu, ref):
            robot.Q_lqr, robot.R_lqr = Q, W
        for j in range(5):
            for robot in (stu, ref):
                set_state(robot, np.random.default_rng(3000 + 10 * i + j))
            p_d = rng.uniform(-2, 2, 2)
            out.append(mismatches(f"Quadrotor_2D.linear_control (weights {i}, state {j})",
                                  stu.linear_control(p_d.copy()), ref.linear_control(p_d),
                                  rtol=1e-6, atol=1e-9))
    check(out)


@pytest.mark.A3(weight=3, timeout=120)
def test_a3_closed_loop_on_the_reference_model():
    def control(robot, k, t):
        return robot.linear_control(np.array([1.0, 1.0]) if k < 200 else np.array([-1.0, 0.5]))

    runs = []
    for cls in (S, R):
        model, robot = R(seed=13), cls()
        robot.Q_lqr, robot.R_lqr = np.diag([5.0, 8, 1, 1, 2, 0.2]), np.diag([0.5, 0.01])
        first = fly_law(model, robot, control, 200, STATE_2D)
        model.reset(seed=14)
        robot.reset()
        model.theta = math.pi / 4                            # a large initial angle
        runs.append(np.vstack([first, fly_law(model, robot, lambda r, k, t: control(r, 200 + k, t),
                                              200, STATE_2D)]))
    check([compare_runs("A-3 LQR on the reference model", *runs, rtol=1e-5, atol=1e-7)])


@pytest.mark.A3(weight=1)
def test_a3_gain_is_optimal_for_the_students_own_model():
    """K stabilises the student's model and no other gain does better (Riccati's P)."""
    import scipy.linalg
    robot = S()
    robot.Q_lqr, robot.R_lqr = np.diag([2.0, 3, 1, 1, 1, 0.1]), np.diag([1.0, 0.01])
    A, B = student_2d.lqr_hover_model(robot.g)
    K = np.asarray(robot.K_lqr)
    assert np.linalg.eigvals(A - B @ K).real.max() < 0, "A - B K is not stable"
    P = scipy.linalg.solve_continuous_are(A, B, robot.Q_lqr, robot.R_lqr)
    np.testing.assert_allclose(K, np.linalg.solve(robot.R_lqr, B.T @ P), rtol=1e-6, atol=1e-8)


# ------------------------------------------------------------------
def compare_references(label, got, want, fields):
    return [mismatches(f"{label}: {f}", getattr(got, f), getattr(want, f)) for f in fields]


@pytest.mark.A4(weight=3)
def test_a4_figure8_matches_the_reference_at_random_times():
    rng = np.random.default_rng(404)
    t = rng.uniform(0, 4 * math.pi, 50)
    out = compare_references("Figure8.update(t array)", student_traj.Figure8().update(t.copy()),
                             ref_traj.Figure8().update(t), "pvajs")
    out += compare_references("Figure8.update(scalar t)", student_traj.Figure8().update(float(t[3])),
                              ref_traj.Figure8().update(float(t[3])), "pvajs")
    check(out)


@pytest.mark.A4(weight=3)
def test_a4_closed_loop_with_the_reference_vehicle_and_feedforward():
    """The figure-8 flown by the reference vehicle (jerk and snap drive the feed-forward)."""
    runs = []
    for traj_module in (student_traj, ref_traj):
        traj = ref_traj.FlatFeedforward(traj_module.Figure8(), G)
        robot = quiet(R(seed=21))
        t = robot.dt * np.arange(320)
        ref = traj.update(t)

        def control(r, k, ref=ref):
            return r.cascaded_control(ref.p[k % 320], ref.v[k % 320], ref.a[k % 320],
                                      ref.omega_d[k % 320], ref.tau_d[k % 320])
        runs.append(fly(robot, control, 320))
    check([compare_runs("A-4 figure-8 on the reference vehicle", *runs)])


@pytest.mark.A4(weight=1)
def test_a4_figure8_is_periodic_and_starts_where_it_should():
    traj = student_traj.Figure8()
    a, b = traj.update(np.array([0.3, 1.1])), traj.update(np.array([0.3, 1.1]) + 2 * math.pi)
    check(compare_references("Figure8 after one period", a, b, "pvajs"))
    start = traj.update(0.0)
    check([mismatches("Figure8 p(0)", start.p, [0.0, 0.0]),
           mismatches("Figure8 v(0)", start.v, [1.0, -1.0])])


# ------------------------------------------------------------------
def random_flat_inputs(rng, n):
    a = rng.uniform(-8, 8, (n, 2))
    a[::4, 1] = rng.uniform(-30, -12, len(a[::4]))           # thrust pointing down
    return a, rng.uniform(-20, 20, (n, 2)), rng.uniform(-60, 60, (n, 2))


@pytest.mark.A5(weight=3)
def test_a5_polynomial_and_flatness_match_the_reference():
    rng = np.random.default_rng(505)
    out = [mismatches("rest_to_rest_coefficients", student_traj.rest_to_rest_coefficients(),
                      ref_traj.rest_to_rest_coefficients(), atol=1e-9)]
    a, j, s = random_flat_inputs(rng, 40)
    got = student_traj.flatness_2d(a.copy(), j.copy(), s.copy(), G)
    want = ref_traj.flatness_2d(a, j, s, G)
    out += [mismatches(f"flatness_2d {name}", x, y) for name, x, y in
            zip(("theta", "omega_d", "tau_d"), got, want)]
    got = student_traj.flatness_2d(a[1], j[1], s[1], G)
    out += [mismatches(f"flatness_2d (one sample) {name}", x, y) for name, x, y in
            zip(("theta", "omega_d", "tau_d"), got, ref_traj.flatness_2d(a[1], j[1], s[1], G))]
    check(out)


@pytest.mark.A5(weight=3)
def test_a5_closed_loop_on_the_polynomial_with_flatness_feedforward():
    runs = []
    for traj_module, cls in ((student_traj, R), (ref_traj, R)):     # the reference vehicle
        for T, end in ((2.0, (1.0, 0.0)), (2 * math.pi, (1.0, 0.6))):   # and a climb
            traj = traj_module.FlatFeedforward(traj_module.RestToRest(T, end=end), G)
            robot = quiet(cls(seed=31))
            n = int(T / robot.dt + 1)
            ref = traj.update(robot.dt * np.arange(n))

            def control(r, k, ref=ref):
                return r.cascaded_control(ref.p[k], ref.v[k], ref.a[k], ref.omega_d[k],
                                          ref.tau_d[k])
            runs.append(fly(robot, control, min(n, 320)))
    check([compare_runs("A-5 polynomial with feed-forward, T = 2", runs[0], runs[2]),
           compare_runs("A-5 polynomial with feed-forward, T = 2 pi, to [1, 0.6]", runs[1], runs[3])])


@pytest.mark.A5(weight=1)
def test_a5_polynomial_is_smooth_rest_to_rest_at_any_duration():
    c = student_traj.rest_to_rest_coefficients()
    s = np.polynomial.Polynomial(c)
    for k in range(4):
        assert abs(s.deriv(k)(0.0) if k else s(0.0)) < 1e-9, f"s^({k})(0) != 0"
    assert abs(s(1.0) - 1) < 1e-9 and all(abs(s.deriv(k)(1.0)) < 1e-8 for k in range(1, 5))
    tau = np.linspace(0, 1, 201)
    assert np.all(np.diff(s(tau)) >= -1e-12), "the profile goes back"
