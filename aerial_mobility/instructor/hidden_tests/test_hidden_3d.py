"""Hidden tests of Part B: reference values at random states, closed loops, properties.

As in Part A: one student vehicle per test whose gains, parameters and time step change
between the calls; the reference's closed loops with the student's function
teacher-forced along them; every run of the student's vehicle one Sequence. B-2's cases
stay in the homework's domain: f_d points up (e3 . z_d^E > 0; rotors only push).
"""
import math

import numpy as np
import pytest

from am_reference.math_utils import quat_multiply, quat_to_R
from hidden_support import (STATE_3D, Sequence, Steps, check, fail, force_law, force_model,
                            law_departs, mismatches, model_departs, noise_check, quiet,
                            random_gains, random_rotation, ref_3d, ref_traj, reference_loop,
                            run, student_3d, student_traj, value, values)

R = ref_3d.Quadrotor
ZERO = np.zeros(3)
G = 9.81
DT_NOISE = 0.02          # the noise tests' time step: the noise and the step scale with dt
MODEL_READ = ("p", "v", "R", "omega")              # R, not q: q and -q are one attitude


def S(seed=None):
    """The student's vehicle (its module imported on first use)."""
    return student_3d.Quadrotor(seed=seed)


def random_state(rng, spin=4.0):
    q = random_rotation(rng)
    return dict(p=rng.uniform(-2, 2, 3), v=rng.uniform(-3, 3, 3), q=q, R=quat_to_R(q),
                omega=rng.uniform(-spin, spin, 3))


def upright(rng):
    """A random attitude within 60 degrees of level: {q, R}."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0, math.pi / 3)
    yaw = rng.uniform(-math.pi, math.pi)
    q_tilt = np.r_[math.cos(angle / 2), math.sin(angle / 2) * axis]
    q_yaw = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    q = quat_multiply(q_yaw, q_tilt)
    return dict(q=q, R=quat_to_R(q))


def set_attributes(robot, values_by_name):
    for name, value in values_by_name.items():
        setattr(robot, name, value.copy() if isinstance(value, np.ndarray) else value)


def same_sign(q, want):
    q = np.asarray(q, dtype=float)
    return q if q.shape != np.shape(want) or np.dot(q, want) >= 0 else -q


# ------------------------------------------------------------------ B-1
@pytest.mark.B1(weight=2.5)
def test_b1_dynamics_matches_the_reference_at_random_states():
    """Noise off (the noise is tested by its statistics: a model may draw it in any order);
    one vehicle, dt changed between the calls."""
    rng = np.random.default_rng(111)
    seq, refs, wants = Sequence(S(seed=0)), [], []
    seq.put(sigma_t=0.0, sigma_r=0.0)
    for i in range(50):
        d = rng.uniform(-1, 1, 3) if i % 2 else np.zeros(3)
        x = random_state(np.random.default_rng(1100 + i))
        u = rng.uniform(-0.05, 0.17, 4)                      # in and out of [umin, umax]
        dt = (0.01, 0.02, 0.005)[i % 3]
        m = 0.031 if i % 4 == 2 else 0.027
        ref = quiet(R(seed=i))
        set_attributes(ref, dict(x, d=d, dt=dt, m=m, t=0.1 * i, step=i))
        ref.dynamics(u.copy())
        wants.append({name: np.array(getattr(ref, name), dtype=float)
                      for name in ("p", "v", "omega", "u", "t", "q", "R")})
        seq.mark(f"state {i}")
        seq.put(**x, d=d, dt=dt, m=m, t=0.1 * i, step=i)
        seq.call("dynamics", u.copy() if i % 2 else list(u))
        refs.append({name: seq.get(name) for name in wants[-1]})
    results = run(seq, " (noise off)")
    out = []
    for i, (ref, want) in enumerate(zip(refs, wants)):
        got = values(results, ref)
        got["q"] = same_sign(got["q"], want["q"])
        for name in ("p", "v", "omega", "u", "t", "q", "R"):
            out.append(mismatches(f"Quadrotor.dynamics: {name} (state {i}, dt = "
                                  f"{(0.01, 0.02, 0.005)[i % 3]})", got[name], want[name]))
    check(out)


@pytest.mark.B1(weight=1.5, timeout=120)
def test_b1_closed_loop_with_the_reference_controller():
    """The reference closed loop on the spiral with the yaw ramp (noise off, disturbance
    on), then a reset and a spinning start: the student's model, put in each state, must
    step to the next."""
    spiral = ref_traj.Spiral(ref_traj.YawRamp(math.pi / 3, 3.0))
    ref = spiral.update(0.01 * np.arange(300))

    def control(robot, k, t):
        return robot.cascaded_control(ref.p[k], ref.v[k], ref.a[k], ref.yaw[k])

    model = quiet(R(seed=41))
    first = reference_loop(model, control, 300, STATE_3D,
                           lambda t: np.array([0.5, math.sin(t), 1.0]))
    model.reset(seed=42)
    model.omega, model.dt = np.array([1.0, -2.0, 0.5]), 0.005     # and another time step
    second = reference_loop(model, control, 150, STATE_3D, lambda t: ZERO.copy())
    seq = Sequence(S(seed=41))
    seq.put(sigma_t=0.0, sigma_r=0.0)
    refs = force_model(seq, first, STATE_3D, "the spiral run", read=MODEL_READ)
    seq.call("reset", seed=42)
    seq.put(sigma_t=0.0, sigma_r=0.0, dt=0.005)
    refs2 = force_model(seq, second, STATE_3D, "the run after reset(seed=42)", read=MODEL_READ)
    results = run(seq, " (noise off)")
    check([model_departs("B-1 model along the reference spiral run (disturbance on)", results,
                         refs, first, MODEL_READ),
           model_departs("B-1 model along the run after the reset (spinning start)", results,
                         refs2, second, MODEL_READ)])


@pytest.mark.B1(weight=6, timeout=300)
def test_b1_noise_statistics_at_random_states():
    """Noise on, other sigmas and seeds, dt = 0.02 s, a disturbance: p, q, R, u as the noise-free
    reference; v and omega the reference plus independent normal noise of standard
    deviation dt sigma, drawn from self.rng (reset(seed) replays it)."""
    rng = np.random.default_rng(222)
    states, inputs = [], []
    for i in range(6):
        x = random_state(rng)
        states.append((x["p"], x["v"], x["q"], x["omega"],
                       rng.uniform(-1, 1, 3) if i % 2 else ZERO))
        inputs.append(rng.uniform(-0.05, 0.17, 4))
    sigma_t, sigma_r = 0.3, 0.45

    def make():
        robot = S(seed=78)
        robot.sigma_t, robot.sigma_r, robot.dt = sigma_t, sigma_r, DT_NOISE
        return robot

    def make_reference():
        robot = R()
        robot.dt = DT_NOISE
        return robot

    def put(target, x):
        state = dict(p=np.array(x[0]), v=np.array(x[1]), q=np.array(x[2]),
                     R=quat_to_R(np.array(x[2])), omega=np.array(x[3]), d=np.array(x[4]))
        if isinstance(target, Steps):
            target.put(**state)
        else:
            set_attributes(target, state)

    def split(got):
        q = np.asarray(got["q"], dtype=float)
        return (np.r_[got["p"], q * np.sign(q[0]), np.ravel(got["R"]), got["u"]],
                np.r_[got["v"], got["omega"]])
    noise_check("Quadrotor.dynamics", make, make_reference, put, states, inputs, 250,
                (DT_NOISE * sigma_t,) * 3 + (DT_NOISE * sigma_r,) * 3,
                ("v[0]", "v[1]", "v[2]", "omega[0]", "omega[1]", "omega[2]"), split, seed=78)


@pytest.mark.B1(weight=0.5)
def test_b1_thrust_along_body_z_and_gyroscopic_coupling():
    rng = np.random.default_rng(12)
    attitude = upright(rng)
    seq = Sequence(S())
    seq.put(sigma_t=0.0, sigma_r=0.0, **attitude)
    seq.mark("one step with 0.1 N per rotor")
    seq.call("dynamics", np.full(4, 0.1))
    v = seq.get("v")
    seq.call("reset")
    seq.put(sigma_t=0.0, sigma_r=0.0, omega=np.array([3.0, 2.0, 1.0]))
    seq.mark("one torque-free step at omega = [3, 2, 1]")
    seq.call("dynamics", np.full(4, 0.027 * G / 4))        # hover input: no torque
    omega = seq.get("omega")
    results = run(seq, " (noise off)")
    expected_v = 0.01 * (np.array([0, 0, -G]) + 0.4 / 0.027 * attitude["R"][:, 2])
    J, w = np.diag([8.571710e-5, 8.655602e-5, 15.261652e-5]), np.array([3.0, 2.0, 1.0])
    expected = w + 0.01 * np.linalg.solve(J, -np.cross(w, J @ w))
    check([mismatches("v after one step (thrust along R e3)", results[v.index], expected_v),
           mismatches("omega after one torque-free step (Euler's equation)",
                      results[omega.index], expected)])


# ------------------------------------------------------------------ B-2
def f_d(x, gains, p_d, v_d, a_d):
    return (np.array([0.0, 0.0, G]) + a_d - gains["K_P"] * (x["p"] - p_d)
            - gains["K_D"] * (x["v"] - v_d))


def thrust_torques(label, got, want):
    """B-2's command compared as [T, tau] = B u (which of them differs), then as u."""
    B = R().B
    arr = np.asarray(got, dtype=float)
    if arr.shape != (4,) or not np.all(np.isfinite(arr)):
        return mismatches(label + ": u", got, want)
    T, tau = B @ arr, B @ np.asarray(want, dtype=float)
    return (mismatches(label + ": the thrust T = (B u)[0]", T[0], tau[0])
            or mismatches(label + ": the torques tau = (B u)[1:4]", T[1:], tau[1:])
            or mismatches(label + ": u", got, want))


@pytest.mark.B2(weight=6)
def test_b2_cascaded_control_and_spiral_match_the_reference():
    """60 states within 60 degrees of level, gains changed between the calls of one
    vehicle; f_d up in every case (every fifth straight up: |n| = 0)."""
    rng = np.random.default_rng(222)
    redraw = np.random.default_rng(223)
    seq, refs, wants = Sequence(S()), [], []
    for i in range(60):
        gains = random_gains(rng)
        state = np.random.default_rng(2200 + i)
        x = random_state(state)
        x.update(upright(state))
        p_d = rng.uniform(-0.8, 0.8, 3)
        v_d, a_d = rng.uniform(-1, 1, 3), rng.uniform(-3, 3, 3)
        if i % 5 == 0:                                      # f_d straight up: no tilt
            p_d[:2], v_d[:2], a_d[:2] = x["p"][:2], x["v"][:2], 0.0
        while f_d(x, gains, p_d, v_d, a_d)[2] <= 0.2 * np.linalg.norm(f_d(x, gains, p_d, v_d, a_d)):
            p_d[2] = redraw.uniform(x["p"][2] - 0.8, x["p"][2] + 0.8)   # the homework's
            v_d[2] = redraw.uniform(x["v"][2] - 1.0, x["v"][2] + 1.0)   # domain: f_d up
            a_d[2] = redraw.uniform(0.0, 3.0)
        yaw_d = rng.uniform(-math.pi, math.pi)
        params = (dict(m=0.031, J=np.diag([9.0e-5, 9.1e-5, 16.0e-5])) if i % 4 == 2 else
                  dict(m=0.027, J=np.diag([8.571710e-5, 8.655602e-5, 15.261652e-5])))
        ref = R()
        set_attributes(ref, {**x, **gains, **params})
        wants.append(ref.cascaded_control(p_d, v_d, a_d, yaw_d))
        seq.mark(f"state {i}")
        seq.put(**x, **gains, **params)
        refs.append(seq.call("cascaded_control", p_d.copy(), v_d.copy(), a_d.copy(), yaw_d))
    results = run(seq)
    out = [thrust_torques(f"Quadrotor.cascaded_control (state {i})", results[r.index], want)
           for i, (r, want) in enumerate(zip(refs, wants))]
    t = rng.uniform(0, 10, 40)
    for name in "pva":
        out.append(mismatches(f"Spiral.update: {name}", getattr(student_traj.Spiral().update(t), name),
                              getattr(ref_traj.Spiral().update(t), name)))
        out.append(mismatches(f"Spiral.update (scalar t): {name}",
                              getattr(student_traj.Spiral().update(1.3), name),
                              getattr(ref_traj.Spiral().update(1.3), name)))
    check(out)


B2_GAINS = (dict(K_P=6.0, K_D=4.0, K_Ptau=150.0, K_Dtau=25.0),
            dict(K_P=4.0, K_D=6.0, K_Ptau=100.0, K_Dtau=40.0),
            dict(K_P=5.0, K_D=5.0, K_Ptau=120.0, K_Dtau=30.0))


def force_b2(seq, legs):
    """Teacher forcing of cascaded_control along the reference runs ``legs`` ([(log, demand,
    gains, label)]), a reset and the leg's gains before each."""
    all_refs = []
    for log, demand, gains, label in legs:
        seq.call("reset")
        seq.put(**gains)
        all_refs.append(force_law(seq, log, STATE_3D, lambda q, k, e, demand=demand: q.call(
            "cascaded_control", *[np.array(v, dtype=float) if np.ndim(v) else float(v)
                                  for v in demand(k)]), label))
    return all_refs


def b2_departs(label, results, refs, log):
    """law_departs for B-2, saying at the first departing step which of T and tau differs."""
    why = law_departs(label, results, refs, log)
    if not why:
        return ""
    for k, ((command, _), entry) in enumerate(zip(refs, log)):
        step = thrust_torques(f"{label}: at step {k} (t = {entry['before']['t']:.2f} s)",
                              value(results, command), entry["u"])
        if step:
            return step
    return why


@pytest.mark.B2(weight=6, timeout=120)
def test_b2_closed_loop_on_the_reference_model():
    """Teacher forcing along three reference runs on one student vehicle, gains changed
    between them: the student's spiral with the yaw ramp, a yawed setpoint, straight up."""
    t = 0.01 * np.arange(300)
    yaw = ref_traj.YawRamp(math.pi / 3, 3.0)(t)            # the ramp (given code)
    spiral = student_traj.Spiral().update(t.copy())       # the student's spiral (B-2)
    p, v, a = (np.asarray(getattr(spiral, name), dtype=float) for name in "pva")
    if p.shape != (300, 3) or v.shape != (300, 3) or a.shape != (300, 3):
        fail(f"Spiral.update(300 times): p, v, a of shapes {p.shape}, {v.shape}, {a.shape}, "
             "expected (300, 3)")
    demands = (lambda k: (p[k], v[k], a[k], float(yaw[k])),
               lambda k: (np.ones(3), ZERO, ZERO, 0.8),
               lambda k: (np.array([0, 0, 1.0]), ZERO, ZERO, 0.0))
    legs = []
    for leg, (seed, n, demand) in enumerate(zip((51, 52, 53), (300, 200, 100), demands)):
        model = R(seed=seed)
        if leg == 2:
            quiet(model)                              # straight up: f_d vertical, |n| = 0
        set_attributes(model, B2_GAINS[leg])
        log = reference_loop(model, lambda r, k, t, demand=demand: r.cascaded_control(
            *demand(k)), n, STATE_3D)
        legs.append((log, demand, B2_GAINS[leg], f"leg {leg + 1}"))
    seq = Sequence(S())
    all_refs = force_b2(seq, legs)
    results = run(seq)
    names = ("the spiral with the yaw ramp", "the yawed setpoint", "straight up")
    check([b2_departs(f"B-2 cascaded control along the reference's {name} (gains {gains})",
                      results, refs, log)
           for name, refs, (log, _, gains, _) in zip(names, all_refs, legs)])


@pytest.mark.B2(weight=2, timeout=300)
def test_b2_yawed_setpoints_are_reached_on_the_reference_model():
    """Teacher forcing along reference runs to random yawed setpoints (the reference reaches
    each within 2 mm and 1 mrad of yaw)."""
    rng = np.random.default_rng(9)
    legs, targets = [], []
    for leg in range(2):
        model = quiet(R())
        p_d, yaw_d = rng.uniform(-1, 1, 3), rng.uniform(-1.0, 1.0)
        set_attributes(model, B2_GAINS[leg + 1])
        log = reference_loop(model, lambda r, k, t, p_d=p_d, yaw_d=yaw_d: r.cascaded_control(
            p_d, ZERO, ZERO, yaw_d), 1200, STATE_3D)
        yaw = math.atan2(model.R[1, 0], model.R[0, 0])
        if (np.linalg.norm(model.p - p_d) >= 2e-3
                or abs(math.remainder(yaw - yaw_d, 2 * math.pi)) >= 1e-3):
            fail(f"the reference does not reach {p_d}, yaw {yaw_d}: a broken hidden test")
        legs.append((log, lambda k, p_d=p_d, yaw_d=yaw_d: (p_d, ZERO, ZERO, yaw_d),
                     B2_GAINS[leg + 1], f"the run to {p_d.round(3)}, yaw {yaw_d:.3f}"))
        targets.append((p_d, yaw_d))
    seq = Sequence(S())
    all_refs = force_b2(seq, legs)
    results = run(seq)
    check([b2_departs(f"B-2 cascaded control on the way to {p_d.round(3)} with yaw {yaw_d:.3f}",
                      results, refs, log)
           for (p_d, yaw_d), refs, (log, *_) in zip(targets, all_refs, legs)])


# ------------------------------------------------------------------ B-3
#: Settings of the estimators' runs, changed at each reset: K_I, A_s, lpf_alpha, dt
#: (dt before A_s: the reference caches its L1 gain until A_s is set).
B3_SETTINGS = ((2.5, -1.5, 0.4, 0.01), (4.0, -2.5, 0.2, 0.005), (1.5, -0.8, 0.6, 0.02))


def settings(row):
    K_I, A_s, lpf_alpha, dt = row
    return dict(K_I=K_I, dt=dt, A_s=A_s, lpf_alpha=lpf_alpha)


@pytest.mark.B3(weight=4.5)
def test_b3_estimators_match_the_reference_at_random_states():
    """The estimator methods alone at random states, called as adaptive_control calls
    them, one vehicle per method; at each reset K_I, A_s, lpf_alpha and dt change."""
    out = []
    for method in ("integral", "l1"):
        rng = np.random.default_rng(333)
        ref = R(seed=3)
        ref.adaptive = method
        seq, refs, wants = Sequence(S(seed=3)), [], []
        seq.set("adaptive", method)
        for k in range(60):
            if k % 20 == 0:
                row = settings(B3_SETTINGS[k // 20])
                ref.reset()
                set_attributes(ref, row)
                seq.call("reset")
                seq.put(**row)
            x = dict(p=rng.uniform(-1, 1, 3), v=rng.uniform(-2, 2, 3), **upright(rng))
            p_d = rng.uniform(-1, 1, 3)
            u = rng.uniform(-0.05, 0.2, 4)                  # saturating commands included
            set_attributes(ref, x)
            seq.mark(f"call {k % 20} after reset {k // 20} ({B3_SETTINGS[k // 20]})")
            seq.put(**x)
            if method == "integral":
                R._integral_update(ref, p_d)
                seq.call("_integral_update", p_d.copy())
            else:
                R._l1_update(ref)
                R._l1_predict(ref, u)
                seq.call("_l1_update")
                seq.call("_l1_predict", u.copy())
            wants.append(np.array(ref.d_hat, dtype=float))
            refs.append(seq.get("d_hat"))
        results = run(seq)
        name = "_integral_update" if method == "integral" else "_l1_update/_l1_predict"
        out += [mismatches(f"Quadrotor.{name}: d_hat at call {k % 20} after reset {k // 20} "
                           f"(K_I, A_s, lpf_alpha, dt = {B3_SETTINGS[k // 20]})",
                           results[r.index], want)
                for k, (r, want) in enumerate(zip(refs, wants))]
    check(out)


def b3_demand(k, spiral):
    if k < 250:
        return np.array([2.0, 2.0, 3.0]), ZERO, ZERO
    return spiral.p[k], spiral.v[k], spiral.a[k]


def adaptive_reference_runs(method, legs, disturbance, noise=True):
    """Reference runs of adaptive_control (its estimator and law) on the reference model:
    ``legs`` [(seed, n, demand(k), settings row)], a reset between them. The logs carry
    d_hat after the estimator's update and p_d of each step."""
    logs = []
    for seed, n, demand, row in legs:
        model = R(seed=seed) if noise else quiet(R(seed=seed))
        model.adaptive = method
        set_attributes(model, settings(row))

        def law(r, k, t, demand=demand):
            return r.adaptive_control(*demand(k), 0.0)
        log = reference_loop(model, law, n, STATE_3D, disturbance, extra=("d_hat",))
        for k, entry in enumerate(log):
            entry["p_d"] = np.asarray(demand(k)[0], dtype=float)
        logs.append(log)
    return logs


def force_estimator(seq, method, logs, legs):
    """Teacher forcing of the student's estimator along reference adaptive runs: per step
    the reference's state and last u, the update, d_hat read, then (L1) the predictor with
    the reference's command. Returns per leg [(command-like Ref, {d_hat})]."""
    all_refs = []
    for log, (_, _, _, row) in zip(logs, legs):
        seq.call("reset")
        seq.put(**settings(row))

        def call(q, k, entry):
            if method == "integral":
                q.call("_integral_update", entry["p_d"])
            else:
                q.call("_l1_update")
            d_hat = q.get("d_hat")
            if method == "l1":
                q.call("_l1_predict", entry["u"])
            return d_hat
        refs = force_law(seq, log, STATE_3D, call, f"the run with {settings(row)}")
        all_refs.append(refs)
    return all_refs


def estimator_departs(label, results, refs, log):
    pairs = ([("d_hat", value(results, d_hat), entry["extra"]["d_hat"])]
             for (d_hat, _), entry in zip(refs, log))
    from hidden_support import departs
    return departs(label, pairs, log, rtol=1e-7, atol=1e-10)


@pytest.mark.B3(weight=4.5, timeout=300)
def test_b3_closed_loops_on_the_reference_model_and_controller():
    """The student's estimator teacher-forced along reference runs of adaptive_control (a
    saturating setpoint, then the spiral; time-variant disturbance), a reset and other
    K_I, A_s, lpf_alpha and dt in the middle."""
    spiral = ref_traj.Spiral().update(0.01 * np.arange(400))

    def disturbance(t):
        return np.array([0.5, math.sin(t), math.cos(math.sqrt(2) * t)])

    out = []
    for method in ("integral", "l1"):
        legs = ((61, 400, lambda k: b3_demand(k, spiral), B3_SETTINGS[0]),
                (62, 150, lambda k: b3_demand(k, spiral), B3_SETTINGS[1]))
        logs = adaptive_reference_runs(method, legs, disturbance)
        seq = Sequence(S())
        seq.set("adaptive", method)
        all_refs = force_estimator(seq, method, logs, legs)
        results = run(seq)
        for leg, (refs, log) in enumerate(zip(all_refs, logs)):
            out.append(estimator_departs(f"B-3 {method} along the reference adaptive run "
                                         f"{leg + 1} (K_I, A_s, lpf_alpha, dt = "
                                         f"{legs[leg][3]})", results, refs, log))
    check(out)


@pytest.mark.B3(weight=1.5, timeout=300)
def test_b3_estimates_converge_to_a_constant_disturbance():
    """Along the reference's adaptive run under a constant disturbance, the student's
    estimate ends within 0.05 of it."""
    d = np.array([0.5, -0.4, 1.0])
    for method, steps in (("integral", 1200), ("l1", 600)):
        legs = ((0, steps, lambda k: (np.ones(3), ZERO, ZERO), (4.0, -0.5, 0.3, 0.01)),)
        logs = adaptive_reference_runs(method, legs, lambda t: d, noise=False)
        seq = Sequence(S())
        seq.put(adaptive=method, sigma_t=0.0, sigma_r=0.0)
        refs = force_estimator(seq, method, logs, legs)[0]
        results = run(seq)
        d_hat = np.asarray(value(results, refs[-1][0]), dtype=float)
        if d_hat.shape != (3,) or not np.linalg.norm(d_hat - d) < 0.05:
            fail(f"Quadrotor ({method} estimator) along the reference adaptive run under the "
                 f"constant disturbance {d}: after {steps} steps d_hat = {d_hat}, expected "
                 "within 0.05 of d")
