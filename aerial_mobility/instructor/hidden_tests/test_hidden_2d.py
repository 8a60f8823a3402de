"""Hidden tests of Part A: reference values at random states, closed loops, properties.

Each problem: its functions against the instructor's reference at many random states
(edge cases included; one vehicle whose gains, weights and time step change between the
calls), the reference's closed loops with the student's function teacher-forced along
them (a reset and changed settings in the middle), and a property. Every run of the
student's vehicle is one Sequence (one round trip under the grader).
"""
import math

import numpy as np
import pytest

from hidden_support import (STATE_2D, Sequence, Steps, check, compare_runs, fail, fly,
                            force_law, force_model, law_departs, mismatches, model_departs, noise_check,
                            quiet, random_gains, ref_2d, ref_traj, reference_loop, run,
                            student_2d, student_traj, values)

R = ref_2d.Quadrotor_2D
G = 9.81
DT_NOISE = 0.02          # the noise tests' time step: the noise and the step scale with dt


def S(seed=None):
    """The student's vehicle (its module imported on first use)."""
    return student_2d.Quadrotor_2D(seed=seed)


def random_state(rng):
    return dict(p=rng.uniform(-2, 2, 2), v=rng.uniform(-3, 3, 2), theta=rng.uniform(-1.2, 1.2),
                omega=rng.uniform(-5, 5))


def set_state(robot, rng):
    for name, value in random_state(rng).items():
        setattr(robot, name, value)


# ------------------------------------------------------------------
@pytest.mark.A1(weight=1.5)
def test_a1_dynamics_matches_the_reference_at_random_states():
    """Noise off (the noise is tested by its statistics: a model may draw it in any order);
    one vehicle, dt (and for some m and J) changed between the calls."""
    rng = np.random.default_rng(101)
    seq, refs, wants = Sequence(S(seed=0)), [], []
    seq.put(sigma_t=0.0, sigma_r=0.0)
    for i in range(60):
        x = random_state(np.random.default_rng(1000 + i))
        u = rng.uniform(-0.1, 0.35, 2)               # in and out of [umin, umax]
        dt = (0.01, 0.02, 0.005)[i % 3]
        params = dict(m=0.031, J=9.2e-5) if i % 4 == 2 else dict(m=0.027, J=8.571710e-5)
        ref = quiet(R(seed=i))
        ref.dt = dt
        for name, value in {**x, **params}.items():
            setattr(ref, name, value)
        ref.t, ref.step = 0.1 * i, i
        ref.dynamics(u.copy())
        wants.append({name: getattr(ref, name) for name in ("p", "v", "theta", "omega", "u", "t")})
        wants[-1]["step"] = ref.step
        seq.mark(f"state {i}")
        seq.put(dt=dt, **params, **x, t=0.1 * i, step=i)
        seq.call("dynamics", u.copy() if i % 2 else list(u))
        refs.append({name: seq.get(name) for name in wants[-1]})
    results = run(seq, " (noise off)")
    out = []
    for i, (ref, want) in enumerate(zip(refs, wants)):
        got = values(results, ref)
        for name in ("p", "v", "theta", "omega", "u", "t"):
            out.append(mismatches(f"Quadrotor_2D.dynamics: {name} (state {i}, dt = "
                                  f"{(0.01, 0.02, 0.005)[i % 3]})", got[name], want[name]))
        out.append("" if got["step"] == want["step"] else
                   f"Quadrotor_2D.dynamics: step not counted (state {i})")
    check(out)


def cascaded_setpoints(robot, k, t):
    p_d = np.array([1.0, 1.0]) if k < 150 else np.array([-0.5, 0.3])
    return robot.cascaded_control(p_d, np.zeros(2), np.zeros(2))


@pytest.mark.A1(weight=1.25)
def test_a1_closed_loop_with_the_reference_controller():
    """The reference closed loop (cascaded law, noise off; then a reset, a tilted, spinning
    start and dt = 0.005 s): the student's model, put in each state, must step to the next."""
    model = quiet(R(seed=5))
    first = reference_loop(model, cascaded_setpoints, 250, STATE_2D)
    model.reset(seed=6)
    model.theta, model.omega, model.dt = 0.4, -2.0, 0.005     # and another time step
    second = reference_loop(model, lambda r, k, t: cascaded_setpoints(r, 150 + k, t), 150,
                            STATE_2D)
    seq = Sequence(S(seed=5))
    seq.put(sigma_t=0.0, sigma_r=0.0)
    refs = force_model(seq, first, STATE_2D, "the setpoint run")
    seq.call("reset", seed=6)
    seq.put(sigma_t=0.0, sigma_r=0.0, dt=0.005)
    refs2 = force_model(seq, second, STATE_2D, "the run after reset(seed=6)")
    results = run(seq, " (noise off)")
    check([model_departs("A-1 model along the reference cascaded run", results, refs, first,
                         STATE_2D),
           model_departs("A-1 model along the run after the reset (tilted, spinning start)",
                         results, refs2, second, STATE_2D)])


@pytest.mark.A1(weight=3.75, timeout=300)
def test_a1_noise_statistics_at_random_states():
    """Noise on, other sigmas and seeds, dt = 0.02 s: p, theta, u as the noise-free reference; v and
    omega the reference plus independent normal noise of standard deviation dt sigma,
    drawn from self.rng (reset(seed) replays it)."""
    rng = np.random.default_rng(111)
    states, inputs = [], []
    for _ in range(6):
        x = random_state(rng)
        states.append((x["p"], x["v"], x["theta"], x["omega"]))
        inputs.append(rng.uniform(-0.1, 0.35, 2))
    sigma_t, sigma_r = 0.3, 0.45

    def make():
        robot = S(seed=77)
        robot.sigma_t, robot.sigma_r, robot.dt = sigma_t, sigma_r, DT_NOISE
        return robot

    def make_reference():
        robot = R()
        robot.dt = DT_NOISE
        return robot

    def put(target, x):
        state = dict(p=np.array(x[0]), v=np.array(x[1]), theta=float(x[2]), omega=float(x[3]))
        if isinstance(target, Steps):
            target.put(**state)
        else:
            for name, value in state.items():
                setattr(target, name, value)

    def split(got):
        return (np.r_[got["p"], got["theta"], got["u"]], np.r_[got["v"], got["omega"]])
    noise_check("Quadrotor_2D.dynamics", make, make_reference, put, states, inputs, 250,
                (DT_NOISE * sigma_t, DT_NOISE * sigma_t, DT_NOISE * sigma_r), ("v[0]", "v[1]", "omega"),
                split, seed=77)


@pytest.mark.A1(weight=0.5)
def test_a1_free_fall_and_spin_up_with_noise_off():
    seq = Sequence(S())
    seq.put(sigma_t=0.0, sigma_r=0.0)
    for k in range(100):
        seq.mark(f"free-fall step {k}")
        seq.call("dynamics", np.zeros(2))            # rotors off: free fall
    v, p = seq.get("v"), seq.get("p")
    seq.call("reset")
    seq.put(sigma_t=0.0, sigma_r=0.0)
    umax = 0.024 * G
    seq.mark("one step with one rotor at umax")
    seq.call("dynamics", np.array([0.0, umax]))      # one rotor: pure torque + thrust
    omega, theta = seq.get("omega"), seq.get("theta")
    results = run(seq, " (noise off)")
    tau = 0.0325 * umax
    check([mismatches("free fall v", results[v.index], [0.0, -G], rtol=1e-9),
           mismatches("free fall p", results[p.index], [0.0, -G * 0.01 * 0.01 * 99 * 100 / 2],
                      rtol=1e-9),
           mismatches("omega after one step", results[omega.index], 0.01 * tau / 8.571710e-5),
           mismatches("theta after one step", results[theta.index], 0.0)])


# ------------------------------------------------------------------
def random_demands(rng, i):
    p_d, v_d, a_d = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2), rng.uniform(-3, 3, 2)
    if i % 3 == 0:
        a_d[1] = rng.uniform(-40, -15)               # f_d,y < 0: atan2, not arctan
    return p_d, v_d, a_d


@pytest.mark.A2(weight=3)
def test_a2_cascaded_control_matches_the_reference_at_random_states():
    """One vehicle, its gains (and for some m and J) changed between the calls."""
    rng = np.random.default_rng(202)
    seq, refs, wants, labels = Sequence(S()), [], [], []
    for i in range(60):
        gains = random_gains(rng)
        x = random_state(np.random.default_rng(2000 + i))
        p_d, v_d, a_d = random_demands(rng, i)
        ff = (rng.uniform(-3, 3), rng.uniform(-30, 30)) if i % 2 else ()   # A-5's omega_d, tau_d
        params = dict(m=0.031, J=9.2e-5) if i % 4 == 2 else dict(m=0.027, J=8.571710e-5)
        ref = R()
        for name, value in {**x, **gains, **params}.items():
            setattr(ref, name, value)
        wants.append(ref.cascaded_control(p_d, v_d, a_d, *ff))
        seq.mark(f"state {i}")
        seq.put(**x, **gains, **params)
        refs.append(seq.call("cascaded_control", p_d.copy(), v_d.copy(), a_d.copy(), *ff))
        labels.append(f"Quadrotor_2D.cascaded_control (state {i}"
                      f"{', with omega_d, tau_d' if ff else ''})")
    results = run(seq)
    check([mismatches(label, results[ref.index], want)
           for label, ref, want in zip(labels, refs, wants)])


def a2_demand(k, t):
    if k < 200:
        return np.array([1.0, 1.0]), np.zeros(2), np.zeros(2)
    return (np.array([math.sin(t), 0.3]), np.array([math.cos(t), 0.0]),
            np.array([-math.sin(t), -14.0]))         # f_d,y < 0 for a moment


A2_GAINS = (dict(K_P=6.0, K_D=4.0, K_Ptau=150.0, K_Dtau=25.0),
            dict(K_P=3.0, K_D=7.0, K_Ptau=90.0, K_Dtau=40.0),
            dict(K_P=8.0, K_D=2.5, K_Ptau=180.0, K_Dtau=20.0))


@pytest.mark.A2(weight=3)
def test_a2_closed_loop_on_the_reference_model():
    """Teacher forcing along three reference runs on one student vehicle, gains changed
    between them: a setpoint; f_d,y < 0; A-5's polynomial with omega_d, tau_d."""
    flat = ref_traj.FlatFeedforward(ref_traj.RestToRest(2.0), G).update(0.01 * np.arange(201))
    legs = []
    for leg, (seed, n, demand) in enumerate((
            (8, 200, lambda k, t: a2_demand(k, t) + (0.0, 0.0)),
            (9, 12, lambda k, t: a2_demand(200 + k, t) + (0.0, 0.0)),
            (10, 201, lambda k, t: (flat.p[k], flat.v[k], flat.a[k], float(flat.omega_d[k]),
                                    float(flat.tau_d[k]))))):
        model = R(seed=seed)
        for name, value in A2_GAINS[leg].items():
            setattr(model, name, value)
        log = reference_loop(model, lambda r, k, t, demand=demand: r.cascaded_control(*demand(k, t)),
                             n, STATE_2D)
        legs.append((log, demand))
    seq, all_refs = Sequence(S()), []
    for leg, (log, demand) in enumerate(legs):
        seq.call("reset")
        seq.put(**A2_GAINS[leg])
        all_refs.append(force_law(
            seq, log, STATE_2D,
            lambda q, k, e, demand=demand: q.call("cascaded_control",
                                                  *[np.array(v) if np.ndim(v) else v
                                                    for v in demand(k, e["before"]["t"])]),
            f"leg {leg + 1}"))
    results = run(seq)
    names = ("the setpoint run", "the run with f_d,y < 0", "A-5's polynomial with feed-forward")
    check([law_departs(f"A-2 cascaded control along the reference's {name} (gains "
                       f"{A2_GAINS[leg]})", results, refs, log)
           for leg, (name, refs, (log, _)) in enumerate(zip(names, all_refs, legs))])


@pytest.mark.A2(weight=1, timeout=300)
def test_a2_setpoints_are_reached_from_random_starts():
    """Teacher forcing along reference runs to random setpoints from random starts (the
    reference reaches each within 1 mm)."""
    rng = np.random.default_rng(7)
    seq, legs = Sequence(S()), []
    for i in range(3):
        model = quiet(R())
        set_state(model, rng)
        model.theta, model.omega = 0.3 * model.theta, 0.3 * model.omega
        p_d = rng.uniform(-1, 1, 2)
        log = reference_loop(model, lambda r, k, t, p_d=p_d: r.cascaded_control(
            p_d, np.zeros(2), np.zeros(2)), 600, STATE_2D)
        if np.linalg.norm(model.p - p_d) >= 1e-3:
            fail(f"the reference does not reach the setpoint {p_d}: a broken hidden test")
        refs = force_law(seq, log, STATE_2D, lambda q, k, e, p_d=p_d: q.call(
            "cascaded_control", p_d.copy(), np.zeros(2), np.zeros(2)), f"the run to {p_d}")
        legs.append((p_d, refs, log))
    results = run(seq)
    check([law_departs(f"A-2 cascaded control on the way to the setpoint {p_d}", results, refs,
                       log) for p_d, refs, log in legs])


# ------------------------------------------------------------------
def random_weights(rng):
    return (np.diag(rng.uniform(0.5, 20, 6)), np.diag(rng.uniform(0.01, 2, 2)))


@pytest.mark.A3(weight=3, timeout=300)
def test_a3_lqr_model_and_control_match_the_reference_at_random_states():
    """lqr_hover_model at three g; linear_control of one vehicle whose weights change
    every five calls."""
    rng = np.random.default_rng(303)
    out = []
    for g in (9.81, 3.7, 24.8):
        for name, got, want in zip("AB", student_2d.lqr_hover_model(g), ref_2d.lqr_hover_model(g)):
            out.append(mismatches(f"lqr_hover_model({g}) {name}", got, want))
    check(out)
    seq, refs, wants, labels = Sequence(S()), [], [], []
    for i in range(12):
        Q, W = random_weights(rng)
        ref = R()
        ref.Q_lqr, ref.R_lqr = Q, W
        seq.mark(f"weights {i}: Q = diag{tuple(np.diag(Q).round(3))}, "
                 f"R = diag{tuple(np.diag(W).round(3))}")
        seq.call("set_lqr_weights", Q, W)
        for j in range(5):
            x = random_state(np.random.default_rng(3000 + 10 * i + j))
            p_d = rng.uniform(-2, 2, 2)
            for name, value in x.items():
                setattr(ref, name, value)
            wants.append(ref.linear_control(p_d))
            seq.put(**x)
            refs.append(seq.call("linear_control", p_d.copy()))
            labels.append(f"Quadrotor_2D.linear_control (weights {i}, state {j})")
    results = run(seq)
    check([mismatches(label, results[r.index], want, rtol=1e-6, atol=1e-9)
           for label, r, want in zip(labels, refs, wants)])


A3_WEIGHTS = ((np.diag([5.0, 8, 1, 1, 2, 0.2]), np.diag([0.5, 0.01])),
              (np.diag([1.0, 2, 0.5, 0.5, 4, 1]), np.diag([2.0, 0.05])))


@pytest.mark.A3(weight=3, timeout=120)
def test_a3_closed_loop_on_the_reference_model():
    """Teacher forcing along two reference LQR runs on one student vehicle, weights changed
    between them (the second from theta = pi/4)."""
    legs = []
    for leg, (seed, p_d) in enumerate(((13, (1.0, 1.0)), (14, (-1.0, 0.5)))):
        model = R(seed=seed)
        model.Q_lqr, model.R_lqr = A3_WEIGHTS[leg]
        if leg:
            model.theta = math.pi / 4                # a large initial angle
        legs.append((np.array(p_d), reference_loop(
            model, lambda r, k, t, p_d=np.array(p_d): r.linear_control(p_d), 200, STATE_2D)))
    seq, all_refs = Sequence(S()), []
    for leg, (p_d, log) in enumerate(legs):
        seq.call("reset")
        seq.call("set_lqr_weights", *A3_WEIGHTS[leg])
        all_refs.append(force_law(seq, log, STATE_2D, lambda q, k, e, p_d=p_d: q.call(
            "linear_control", p_d.copy()), f"LQR run {leg + 1}"))
    results = run(seq)
    check([law_departs(f"A-3 LQR along the reference run {leg + 1} (Q = diag"
                       f"{tuple(np.diag(A3_WEIGHTS[leg][0]))}, R = diag"
                       f"{tuple(np.diag(A3_WEIGHTS[leg][1]))})", results, refs, log,
                       rtol=1e-6, atol=1e-9)
           for leg, (refs, (_, log)) in enumerate(zip(all_refs, legs))])


@pytest.mark.A3(weight=1)
def test_a3_gain_is_optimal_for_the_students_own_model():
    """K stabilises the student's model and no other gain does better (Riccati's P)."""
    import scipy.linalg
    Q, W = np.diag([2.0, 3, 1, 1, 1, 0.1]), np.diag([1.0, 0.01])
    A, B = (np.asarray(m, dtype=float) for m in student_2d.lqr_hover_model(9.81))
    seq = Sequence(S())
    seq.call("set_lqr_weights", Q, W)
    K_ref = seq.get("K_lqr")
    K = np.asarray(run(seq)[K_ref.index], dtype=float)
    if K.shape != (2, 6) or A.shape != (6, 6) or B.shape != (6, 2):
        fail(f"Quadrotor_2D.K_lqr: shape {K.shape} (A {A.shape}, B {B.shape}), expected "
             "(2, 6) ((6, 6), (6, 2))")
    if not np.linalg.eigvals(A - B @ K).real.max() < 0:
        fail("Quadrotor_2D.K_lqr: A - B K is not stable for lqr_hover_model(9.81)")
    P = scipy.linalg.solve_continuous_are(A, B, Q, W)
    check([mismatches("Quadrotor_2D.K_lqr against R^-1 B^T P of your own model", K,
                      np.linalg.solve(W, B.T @ P), rtol=1e-6, atol=1e-8)])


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
    c = np.asarray(student_traj.rest_to_rest_coefficients(), dtype=float)
    if c.ndim != 1 or not np.all(np.isfinite(c)):
        fail(f"rest_to_rest_coefficients: shape {c.shape} or not finite, expected 9 numbers")
    s = np.polynomial.Polynomial(c)
    for k in range(4):
        if abs(s.deriv(k)(0.0) if k else s(0.0)) >= 1e-9:
            fail(f"rest_to_rest_coefficients: the {k}th derivative at 0 is not 0")
    if abs(s(1.0) - 1) >= 1e-9 or any(abs(s.deriv(k)(1.0)) >= 1e-8 for k in range(1, 5)):
        fail("rest_to_rest_coefficients: s(1) = 1 with derivatives 1 to 4 zero at 1 does not hold")
    tau = np.linspace(0, 1, 201)
    if not np.all(np.diff(s(tau)) >= -1e-12):
        fail("rest_to_rest_coefficients: the profile goes back")
