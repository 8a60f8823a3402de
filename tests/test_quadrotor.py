"""The 3D vehicle: the model (B-1), cascaded control on SO(3) (B-2), the disturbance
estimators of adaptive control (B-3).

As in Part A, each problem's functions are compared with values tabulated from the
instructor's solution (``tests/data/b1.npz`` ...), a controller by teacher forcing along
a reference run, the estimators along a reference run with a reset in the middle; noise
by its statistics. A test of B-3 never runs your B-1 model or your B-2 controller.
"""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aerial_mobility import Quadrotor
from feedback import (ATOL, RTOL, check_call, check_calls, check_sequence, describe, fail,
                      noise_statistics, run_sequence, table)
from sequence import Sequence, value

ZERO = np.zeros(3)
GAIN_NAMES = ("K_P", "K_D", "K_Ptau", "K_Dtau")
STATE = ("u", "p", "v", "q", "R", "omega")
ARM, T2T = 0.0325, 0.006
B_3D = np.array([[1.0, 1, 1, 1], [-ARM, -ARM, ARM, ARM], [-ARM, ARM, ARM, -ARM],
                 [-T2T, T2T, -T2T, T2T]])         # [T, tau] = B u (SPEC section 1)


def quiet(robot):
    robot.sigma_t = robot.sigma_r = 0.0
    return robot


def quat_to_R(q):
    """The rotation matrix of a unit quaternion [w, x, y, z] (given: not a problem)."""
    from aerial_mobility.math_utils import quat_to_R as convert
    return convert(np.asarray(q, dtype=float))


def put(robot, x):
    """Put the vehicle in the tabulated state x = [p, v, q, omega] (and R = R(q))."""
    robot.p, robot.v = np.array(x[0:3]), np.array(x[3:6])
    robot.q = np.array(x[6:10])
    robot.R = quat_to_R(x[6:10])
    robot.omega = np.array(x[10:13])


def state(x):
    return dict(p=x[0:3], v=x[3:6], q=x[6:10], omega=x[10:13])


def same_sign(q, want):
    """q or -q, whichever is closer to ``want`` (the same attitude)."""
    q = np.asarray(q, dtype=float)
    return q if q.shape != np.shape(want) or np.dot(q, want) >= 0 else -q


def after_step(got, want_x, want_u):
    """``got``: {name: value} of the state after a step (see ``record_state``)."""
    return [("u (clipped, stored)", got["u"], want_u), ("p", got["p"], want_x[0:3]),
            ("v", got["v"], want_x[3:6]),
            ("q (up to sign)", same_sign(got["q"], want_x[6:10]), want_x[6:10]),
            ("R (= R(q))", got["R"], quat_to_R(want_x[6:10])),
            ("omega", got["omega"], want_x[10:13])]


# Every run below is one Sequence: recorded, run at once (one round trip under the
# grader), compared afterwards.
def put_ops(seq, x):
    """Record: put the vehicle in the tabulated state x = [p, v, q, omega] (and R = R(q))."""
    seq.put(p=np.array(x[0:3]), v=np.array(x[3:6]), q=np.array(x[6:10]),
            R=quat_to_R(x[6:10]), omega=np.array(x[10:13]))


def record_state(seq, names=STATE):
    return {name: seq.get(name) for name in names}


def values(results, refs):
    return {name: value(results, ref) for name, ref in refs.items()}


def gain_ops(seq, gains):
    seq.put(**{name: float(value) for name, value in zip(GAIN_NAMES, gains)})


def control_quantities(got, want):
    """B-2's output compared as the thrust T and the torques tau it asks for
    (``[T, tau] = B u``), then as the rotor forces u themselves."""
    arr = np.asarray(got, dtype=float) if np.shape(got) == (4,) else None
    if arr is None or not np.all(np.isfinite(arr)):
        return [("u", got, want)]
    T, tau = B_3D @ arr, B_3D @ np.asarray(want, dtype=float)
    return [("the thrust T = (B u)[0]", T[0], tau[0]),
            ("the torques tau = (B u)[1:4]", T[1:], tau[1:]), ("u", got, want)]


# ------------------------------------------------------------------ B-1
@pytest.mark.B1(weight=1.25)
def test_b1_one_step_from_tabulated_states():
    """Noise off: one step from 40 states (any attitude, spinning), a disturbance d on
    half of them, rotor forces in and out of [umin, umax], dt = 0.01 s and, from state 8
    on, 0.02 s and 0.005 s: one vehicle, its time step changed between the calls."""
    data = table("B-1")
    seq, refs = Sequence(Quadrotor()), []
    seq.put(sigma_t=0.0, sigma_r=0.0)
    cases = list(zip(data["step_x"], data["step_d"], data["step_u"], data["step_dt"],
                     data["step_m"]))
    for k, (x, d, u, dt, m) in enumerate(cases):
        seq.mark(f"tabulated state {k}")
        seq.put(dt=float(dt), m=float(m))
        put_ops(seq, x)
        seq.set("d", d.copy())
        seq.call("dynamics", u.copy() if k % 2 else [float(c) for c in u])
        refs.append(record_state(seq))
    results = run_sequence(seq)
    for k, (x, d, u, dt, m) in enumerate(cases):
        check_call("Quadrotor.dynamics", dict(**state(x), d=d, u=u, dt=dt, m=m, noise="off"),
                   after_step(values(results, refs[k]), data["step_after"][k],
                              data["step_applied"][k]), where=f" (tabulated state {k})")


@pytest.mark.B1(weight=1.5, timeout=120)
def test_b1_noise_enters_the_velocities_with_the_assignments_statistics():
    """Noise on (sigma_t = 0.4, sigma_r = 0.15 here, seeded): 1200 single steps from 8
    tabulated states. p, q and R must be the noise-free values; v and omega the noise-free
    values plus independent normal noise of standard deviation dt sigma. The noise comes
    from the vehicle's own generator ``self.rng``: the same seed (at construction or by
    ``reset(seed)``) gives the same draws, another seed other draws."""
    data = table("B-1")
    per_state, states = 150, 8
    seq, refs = Sequence(Quadrotor(seed=2025)), []
    seq.put(sigma_t=0.4, sigma_r=0.15)
    loop = seq.steps()                     # the steps below: one op, as columns
    for i in range(states):
        for n in range(per_state):
            loop.step(f"noisy step {n} from tabulated state {i}")
            put_ops(loop, data["step_x"][i])
            loop.set("d", data["step_d"][i].copy())
            loop.call("dynamics", data["step_u"][i].copy())
            refs.append(record_state(loop))
    replays = {}
    for seed in (2025, 2026):
        seq.call("reset", seed=seed)
        seq.put(sigma_t=0.4, sigma_r=0.15)
        replays[seed] = []
        loop = seq.steps()
        for n in range(5):
            loop.step(f"step {n} from tabulated state 0 after reset(seed={seed})")
            put_ops(loop, data["step_x"][0])
            loop.set("d", data["step_d"][0].copy())
            loop.call("dynamics", data["step_u"][0].copy())
            replays[seed].append(record_state(loop, ("v", "omega")))
    twin_seq, twin_refs = Sequence(Quadrotor(seed=2025)), []
    twin_seq.put(sigma_t=0.4, sigma_r=0.15)
    loop = twin_seq.steps()
    for n in range(5):
        loop.step(f"step {n} from tabulated state 0 of a second Quadrotor(seed=2025)")
        put_ops(loop, data["step_x"][0])
        loop.set("d", data["step_d"][0].copy())
        loop.call("dynamics", data["step_u"][0].copy())
        twin_refs.append(record_state(loop, ("v", "omega")))
    results, twin_results = run_sequence(seq), run_sequence(twin_seq)

    gots = [values(results, ref) for ref in refs]
    cases = []                             # (inputs, quantities, where, rtol, atol)
    for j, got in enumerate(gots):
        i, n = divmod(j, per_state)
        x, d, u, want = data["step_x"][i], data["step_d"][i], data["step_u"][i], data["step_after"][i]
        inputs = dict(**state(x), d=d, u=u, noise="on")
        if n == 0:
            cases.append((inputs, [("u (clipped, stored)", got["u"], data["step_applied"][i]),
                                   ("p (no noise on p)", got["p"], want[0:3]),
                                   ("q (no noise on q)", same_sign(got["q"], want[6:10]),
                                    want[6:10]),
                                   ("R (= R(q))", got["R"], quat_to_R(want[6:10]))],
                          f" (tabulated state {i})", RTOL, ATOL))
        cases.append((inputs, [("v", got["v"], want[3:6]), ("omega", got["omega"], want[10:13])],
                      f" (tabulated state {i}, noisy step {n})", 0.0, 1e300))
    check_calls("Quadrotor.dynamics", cases)
    residuals, origin, first = [], [], []
    for j, got in enumerate(gots):
        i, n = divmod(j, per_state)
        want = data["step_after"][i]
        residuals.append(np.r_[np.asarray(got["v"], dtype=float) - want[3:6],
                               np.asarray(got["omega"], dtype=float) - want[10:13]])
        origin.append(i)
        if i == 0 and n < 5:
            first.append(np.r_[got["v"], got["omega"]])
    names = ("v[0]", "v[1]", "v[2]", "omega[0]", "omega[1]", "omega[2]")
    at, why = noise_statistics(np.array(residuals), np.array(origin), names,
                               (0.004,) * 3 + (0.0015,) * 3)
    if why:
        where = (f" at tabulated state {at} ({describe(**state(data['step_x'][at]), u=data['step_u'][at])})"
                 if at is not None else "")
        fail(f"Quadrotor.dynamics with noise on (seed 2025, sigma_t = 0.4, sigma_r = 0.15){where}: "
             f"{why}. Expected: v += dt v' + dt sigma_t n3, omega += dt omega' + dt sigma_r n3, "
             "n3 standard normal draws from self.rng.")
    draws = {"a second Quadrotor(seed=2025)": [values(twin_results, r) for r in twin_refs],
             "reset(seed=2025)": [values(results, r) for r in replays[2025]]}
    for how, got in draws.items():
        for n in range(5):
            if not np.array_equal(np.r_[got[n]["v"], got[n]["omega"]], first[n]):
                fail(f"Quadrotor.dynamics: after {how}, step {n} from tabulated state 0 draws "
                     "other noise than the first vehicle with that seed: draw the noise from "
                     "self.rng.")
    other = [np.r_[g["v"], g["omega"]] for g in (values(results, r) for r in replays[2026])]
    if all(np.array_equal(a, b) for a, b in zip(other, first)):
        fail("Quadrotor.dynamics: after reset(seed=2026) the five steps draw exactly the "
             "noise of seed 2025: draw the noise from self.rng (reset(seed) reseeds it).")


@pytest.mark.B1(weight=0.75)
def test_b1_replays_the_inputs_of_a_reference_run():
    """Noise off, disturbance d = [0.5, sin t, 1]: the commands of a reference run on the
    spiral with the yaw ramp applied open loop, 300 steps, reset(), 150 more."""
    data = table("B-1")
    lengths = data["replay_lengths"].astype(int)
    seq, refs = Sequence(Quadrotor()), []
    seq.put(sigma_t=0.0, sigma_r=0.0)
    for run_index in range(len(lengths)):
        seq.call("reset")
        offset = int(lengths[:run_index].sum())
        loop = seq.steps()
        for k in range(int(lengths[run_index])):
            loop.step(f"step {k} (t = {k * 0.01:.2f} s) of run {run_index + 1}")
            loop.set("d", data["replay_d"][offset + k].copy())
            loop.call("dynamics", data["replay_u"][offset + k].copy())
            refs.append(record_state(loop))
    results = run_sequence(seq)
    for run_index in range(len(lengths)):
        offset = int(lengths[:run_index].sum())

        def steps(offset=offset, n=int(lengths[run_index])):
            for k in range(n):
                u, d = data["replay_u"][offset + k], data["replay_d"][offset + k]
                want = data["replay_after"][offset + k]
                yield (k * 0.01, dict(u=u, d=d), after_step(values(results, refs[offset + k]),
                                                            want[0:13], want[13:17]))
        check_sequence("Quadrotor.dynamics", f"(run {run_index + 1} from rest, noise off, "
                       "inputs replayed)", steps())


rotor_forces = st.lists(st.floats(-0.5, 0.5, allow_nan=False), min_size=4, max_size=4)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(rotor_forces, min_size=1, max_size=40), st.integers(0, 2**32 - 1))
@pytest.mark.B1(weight=0.5)
def test_random_rotor_inputs_keep_the_quaternion_unit_and_u_clipped(inputs, seed):
    """Noise on, any rotor forces: q stays a unit quaternion, R = R(q) a rotation, u the
    input clipped to [umin, umax]."""
    seq, refs = Sequence(Quadrotor(seed=seed)), []
    loop = seq.steps()
    for k, u in enumerate(inputs):
        loop.step(f"step {k}")
        loop.call("dynamics", np.array(u))
        refs.append(record_state(loop, ("q", "R", "u")))
    results = run_sequence(seq, f" (seed {seed}, noise on, random rotor forces)")
    umax = 0.012 * 9.81
    cases = []                             # (inputs, quantities, where, rtol, atol)
    for k, (u, ref) in enumerate(zip(inputs, refs)):
        got = values(results, ref)
        q, R = got["q"], got["R"]
        where = f" (seed {seed}, noise on, step {k} of {len(inputs)} random inputs)"
        cases.append((dict(u=u), [("q", q, np.zeros(4)), ("R", R, np.eye(3))], where, 0.0,
                      1e300))
        if np.shape(q) != (4,) or np.shape(R) != (3, 3):
            break                          # check_calls names it, before the values below
        q, R = np.asarray(q, dtype=float), np.asarray(R, dtype=float)
        cases.append((dict(u=u), [("|q| (a unit quaternion)", np.linalg.norm(q), 1.0),
                                  ("R R^T (R = R(q) a rotation)", R @ R.T, np.eye(3)),
                                  ("det R", np.linalg.det(R), 1.0),
                                  ("u (clipped, stored)", got["u"], np.clip(u, 0.0, umax))],
                      where, 0.0, 1e-9))
    check_calls("Quadrotor.dynamics", cases)


# ------------------------------------------------------------------ B-2
def demands(d):
    return dict(p_d=d[0:3], v_d=d[3:6], a_d=d[6:9], yaw_d=d[9])


def command_op(seq, d):
    return seq.call("cascaded_control", d[0:3].copy(), d[3:6].copy(), d[6:9].copy(), float(d[9]))


@pytest.mark.B2(weight=1.75)
def test_b2_cascaded_control_at_tabulated_states():
    """60 states within 60 degrees of level, any yaw, gains in the hint ranges, f_d
    pointing up (the homework's domain: rotors only push); every fifth with f_d straight
    up (no tilt: |n| = 0). One vehicle, its gains (and for some m and J) changed between
    the calls."""
    data = table("B-2")
    seq, refs = Sequence(Quadrotor()), []
    for k in range(len(data["x"])):
        seq.mark(f"tabulated case {k}")
        seq.put(m=float(data["m"][k]), J=data["J"][k].copy())
        put_ops(seq, data["x"][k])
        gain_ops(seq, data["gains"][k])
        refs.append(command_op(seq, data["demands"][k]))
    with np.errstate(divide="raise", invalid="raise"):
        results = run_sequence(seq)
    for k in range(len(data["x"])):
        check_call("Quadrotor.cascaded_control",
                   dict(**state(data["x"][k]), **dict(zip(GAIN_NAMES, data["gains"][k])),
                        **demands(data["demands"][k]), m=data["m"][k],
                        J_diag=np.diag(data["J"][k])),
                   control_quantities(results[refs[k].index], data["u"][k]),
                   where=f" (tabulated case {k})")


@pytest.mark.B2(weight=0.75)
@pytest.mark.parametrize("run_name", ["spiral_yaw_ramp", "yawed_setpoint"])
def test_b2_cascaded_control_along_a_reference_closed_loop(run_name):
    """Teacher forcing: the states of a reference run (the spiral with the yaw ramp; the
    setpoint [1, 1, 1] with yaw 0.8), default gains, noise off."""
    data = table("B-2")
    xs, ds, us = (data[f"loop_{run_name}_{key}"] for key in ("x", "demands", "u"))
    seq, refs = Sequence(Quadrotor()), []
    loop = seq.steps()
    for k, (x, d) in enumerate(zip(xs, ds)):
        loop.step(f"step {k} (t = {k * 0.01:.2f} s) of the {run_name} run")
        put_ops(loop, x)
        refs.append(command_op(loop, d))
    results = run_sequence(seq)

    def steps():
        for k, (x, d, want) in enumerate(zip(xs, ds, us)):
            yield (k * 0.01, dict(**state(x), **demands(d)),
                   control_quantities(value(results, refs[k]), want))
    check_sequence("Quadrotor.cascaded_control", f"{run_name} run (K_P 6, K_D 4, K_Ptau 150, "
                   "K_Dtau 25)", steps(), rtol=1e-7, atol=1e-10)


@pytest.mark.B2(weight=0.1875)
@pytest.mark.parametrize("seed", range(4))
def test_desired_attitude_puts_the_thrust_axis_on_f_d_whatever_the_yaw(seed):
    """SPEC section 3: R_d e3 = z_d. At an attitude whose body z is already z_d, the
    attitude error is a pure yaw error, so the roll and pitch torques vanish."""
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(seed)
    r = quiet(Quadrotor())
    p_d = rng.uniform(-1.0, 1.0, 3)                 # f_d = g e3 + K_P p_d: tilted
    yaw_d = rng.uniform(-3.0, 3.0)
    f_d = np.array([0.0, 0.0, 9.81]) + 6.0 * p_d
    z_d = f_d / np.linalg.norm(f_d)
    tilt = Rotation.align_vectors([z_d], [[0.0, 0.0, 1.0]])[0]       # some R with R e3 = z_d
    R = (tilt * Rotation.from_euler("z", rng.uniform(-3.0, 3.0))).as_matrix()
    r.R = R
    r.q = Rotation.from_matrix(R).as_quat(scalar_first=True)
    u = np.asarray(r.cascaded_control(p_d, ZERO, ZERO, yaw_d), dtype=float)
    B = np.asarray(r.B)
    tau = B[1:3] @ u
    if not (np.all(np.isfinite(u)) and np.allclose(tau, 0.0, atol=1e-12)
            and abs(B[3] @ u) > 1e-7 and B[0] @ u > 0):
        fail(f"Quadrotor.cascaded_control with {describe(p=ZERO, v=ZERO, omega=ZERO, R=R, p_d=p_d, yaw_d=yaw_d)}"
             f" (body z already along f_d/|f_d|): u = {u}, roll/pitch torques {tau} (expected 0: "
             "R_d e3 must be z_d whatever the yaw), yaw torque "
             f"{B[3] @ u if np.all(np.isfinite(u)) else u} (expected non-zero).")


@pytest.mark.B2(weight=1.5)
def test_spiral_matches_the_tabulated_values():
    data = table("B-2")
    from aerial_mobility.trajectories import Spiral
    t = data["spiral_t"]
    ref = Spiral().update(t.copy())
    check_call("Spiral().update", dict(t=t), [(name, getattr(ref, name), data[f"spiral_{name}"])
                                              for name in "pva"])
    for k in (1, 5):
        one = Spiral().update(float(t[k]))
        check_call("Spiral().update (scalar t)", dict(t=t[k]),
                   [(name, getattr(one, name), data[f"spiral_{name}"][k]) for name in "pva"])


# ------------------------------------------------------------------ B-3
def settings_text(row):
    K_I, A_s, lpf_alpha, dt = row
    return f"K_I = {K_I:g}, A_s = {A_s:g}, lpf_alpha = {lpf_alpha:g}, dt = {dt:g}"


def estimator_run(data, method):
    """Teacher forcing of the estimator methods along a reference run of adaptive_control,
    one Sequence: the vehicle is put in the state (and last applied u) of each step, the
    estimator is called as adaptive_control calls it, and d_hat is read after its update.
    At each reset() the run's K_I, dt, A_s and lpf_alpha change (dt before A_s). Returns
    the check_sequence steps."""
    x_all, reset, settings = data[f"{method}_x"], data[f"{method}_reset"], data["settings"]
    seq = Sequence(Quadrotor())
    seq.set("adaptive", method)
    refs, times, runs = [], [], []
    k_run, run_index = 0, -1
    for k in range(len(x_all)):
        if reset[k]:
            run_index += 1
            K_I, A_s, lpf_alpha, dt = (float(v) for v in settings[run_index])
            seq.call("reset")
            seq.put(K_I=K_I, dt=dt, A_s=A_s, lpf_alpha=lpf_alpha)
            loop = seq.steps()                 # the run's steps: one op
            k_run = 0
        dt = float(settings[run_index][3])
        t = dt * k_run
        loop.step(f"step {k_run} (t = {t:.3f} s) of run {run_index + 1} "
                  f"({settings_text(settings[run_index])})")
        put_ops(loop, x_all[k])
        loop.put(u=data[f"{method}_last_u"][k].copy(), t=t, step=k_run)
        if method == "integral":
            loop.call("_integral_update", data[f"{method}_p_d"][k].copy())
        else:
            loop.call("_l1_update")
        refs.append(loop.get("d_hat"))
        if method == "l1":
            loop.call("_l1_predict", data[f"{method}_u"][k].copy())
        times.append(t)
        runs.append(run_index)
        k_run += 1
    results = run_sequence(seq)

    def steps():
        for k in range(len(x_all)):
            inputs = dict(**state(x_all[k]))
            if method == "integral":
                inputs["p_d"] = data[f"{method}_p_d"][k]
            else:
                inputs["then _l1_predict(u)"] = data[f"{method}_u"][k]
            inputs["run"] = f"{runs[k] + 1} ({settings_text(settings[runs[k]])})"
            yield (times[k], inputs, [("d_hat", value(results, refs[k]), data[f"{method}_d_hat"][k])])
    return steps()


@pytest.mark.B3(weight=1.25)
def test_b3_integral_estimator_along_a_reference_run():
    """_integral_update along a reference run (a saturating setpoint, then the spiral,
    disturbance [0.5, sin t, cos(sqrt 2 t)], K_I = 2.5); reset() after 300 steps, then
    K_I = 5 and dt = 0.005 s."""
    data = table("B-3")
    check_sequence("Quadrotor._integral_update",
                   "integral run (reset() at step 300, then other K_I and dt)",
                   estimator_run(data, "integral"), rtol=1e-7, atol=1e-10)


@pytest.mark.B3(weight=1.75, timeout=120)
def test_b3_l1_estimator_along_a_reference_run():
    """_l1_update, then _l1_predict(u) with the command u of the step, along a reference
    run (rotors saturated at the start; A_s = -1.5, lpf_alpha = 0.4); reset() after 300
    steps, then A_s = -3, lpf_alpha = 0.1 and dt = 0.005 s."""
    data = table("B-3")
    check_sequence("Quadrotor._l1_update/_l1_predict",
                   "L1 run (reset() at step 300, then other A_s, lpf_alpha and dt)",
                   estimator_run(data, "l1"), rtol=1e-7, atol=1e-10)


@pytest.mark.B3(weight=0.5)
def test_b3_integral_estimate_of_a_constant_error():
    """A constant position error e for n steps: d_hat = K_I n dt e; after reset() it starts
    again from zero."""
    seq, refs = Sequence(Quadrotor()), []
    seq.put(adaptive="integral", K_I=3.0)
    e = np.array([0.2, -0.1, 0.4])
    for n in range(1, 41):
        seq.mark(f"call {n}")
        if n == 21:
            seq.call("reset")
        seq.set("p", np.array(e))
        seq.call("_integral_update", np.zeros(3))
        refs.append(seq.get("d_hat"))
    results = run_sequence(seq)
    for n in range(1, 41):
        steps = n if n < 21 else n - 20
        check_call("Quadrotor._integral_update", dict(p=e, p_d=ZERO, K_I=3.0, calls=steps,
                                                     after_reset=n >= 21),
                   [("d_hat", results[refs[n - 1].index], 3.0 * steps * 0.01 * e)])


@pytest.mark.B3(weight=1.0)
def test_b3_l1_estimate_of_a_constant_disturbance():
    """The L1 estimator alone on a vehicle hovering under a constant disturbance d (the
    state it would fly through, given step by step: v grows by dt d): d_hat -> d
    (within 5 %: the one-step lag of the piecewise-constant law leaves about 2 %)."""
    seq = Sequence(Quadrotor())
    seq.put(adaptive="l1", A_s=-2.0, lpf_alpha=0.3)
    d = np.array([0.3, -0.2, 0.5])
    hover = np.full(4, 0.027 * 9.81 / 4)
    v = np.zeros(3)
    loop = seq.steps()
    for k in range(300):
        loop.step(f"step {k} (t = {0.01 * k:.2f} s)")
        loop.set("v", v.copy())
        loop.call("_l1_update")
        loop.call("_l1_predict", hover)
        v = v + 0.01 * d                             # what the hover thrust and d do
    d_hat = seq.get("d_hat")
    got = np.asarray(run_sequence(seq, " (hover thrust, constant disturbance)")[d_hat.index], dtype=float)
    if not (got.shape == (3,) and np.all(np.isfinite(got)) and np.linalg.norm(got - d) < 0.05 * np.linalg.norm(d)):
        fail(f"Quadrotor._l1_update/_l1_predict at hover under a constant disturbance "
             f"{describe(d=d, A_s=-2.0, lpf_alpha=0.3)} (hover thrust, v growing by dt d per step): "
             f"after 300 steps {describe(d_hat=got)}, expected d within 5 %.")


# ---------------------------------------------- not graded: the vehicle and its runs
def test_parameters_and_actuation_are_the_assignments():
    r = Quadrotor()
    np.testing.assert_allclose(np.diag(r.J), [8.571710e-5, 8.655602e-5, 15.261652e-5])
    a, k = 0.0325, 0.006
    np.testing.assert_allclose(r.B, [[1, 1, 1, 1], [-a, -a, a, a], [-a, a, a, -a],
                                     [-k, k, -k, k]])
    np.testing.assert_allclose(r.B @ r.B_inv, np.eye(4), atol=1e-12)
    assert r.umax == pytest.approx(0.012 * 9.81)
    np.testing.assert_allclose(r.u, [0.027 * 9.81 / 4] * 4)
    np.testing.assert_array_equal(r.q, [1, 0, 0, 0])
    np.testing.assert_array_equal(r.R, np.eye(3))
    assert r.total_step == int(3 * math.pi / 0.01 + 1)


def test_adaptive_parameters_are_checked():
    r = Quadrotor()
    with pytest.raises(ValueError, match="negative"):
        r.A_s = 0.5
    with pytest.raises(ValueError, match=r"\[0, 1\)"):
        r.lpf_alpha = 1.0
    with pytest.raises(ValueError, match="integral"):
        r.adaptive = "pid"
    with pytest.raises(ValueError, match="non-negative"):
        r.K_I = -2


@pytest.mark.uses("B1", "B2")
def test_yaw_only_setpoint_turns_about_z_without_moving():
    r = quiet(Quadrotor())
    seq = Sequence(r)
    for _ in range(400):                         # a closed loop of your functions: one run
        seq.call("dynamics", seq.call("cascaded_control", ZERO, ZERO, ZERO, 0.5))
    rpy, p = seq.get("euler_rpy"), seq.get("p")
    results = run_sequence(seq)
    roll, pitch, yaw = results[rpy.index]
    p = results[p.index]
    assert yaw == pytest.approx(0.5, abs=1e-3)
    assert abs(roll) < 1e-9 and abs(pitch) < 1e-9
    np.testing.assert_allclose(p[:2], 0, atol=1e-9)
    assert abs(p[2]) < 2e-3        # the yaw torque saturates the rotors for a moment


@pytest.mark.uses("B1", "B2", "B3")
def test_integral_control_removes_the_constant_disturbance_offset():
    """Your whole B-3 run (model, controller, estimator together): not graded."""
    from aerial_mobility.course import experiments as ex
    integral = ex.execute(ex.q3_3d("setpoint", "integral", "constant"), noise=False)
    cascaded = ex.execute(ex.q3_3d("setpoint", "cascaded", "constant"), noise=False)
    target = np.ones(3)
    assert np.linalg.norm(integral.log.p[-1] - target) < 0.01
    # plain cascaded control settles at the offset d / K_P = [0.5, 0.5, 1] / 6
    np.testing.assert_allclose(cascaded.log.p[-1] - target, np.array([0.5, 0.5, 1.0]) / 6,
                               atol=2e-3)
    np.testing.assert_allclose(integral.log.d_hat[-1], [0.5, 0.5, 1.0], atol=0.02)


@pytest.mark.uses("B1", "B2", "B3")
def test_l1_estimate_tracks_the_time_variant_disturbance():
    from aerial_mobility.course import experiments as ex
    result = ex.execute(ex.q3_3d("setpoint", "l1", "time"), noise=False)
    d = ex.time_variant_disturbance(result.log.t)
    late = result.log.t > 2.0
    assert np.max(np.abs(result.log.d_hat[late] - d[late])) < 0.2
