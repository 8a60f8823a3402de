"""The planar vehicle: the model (A-1), cascaded control (A-2) and LQR (A-3).

Each problem's functions are compared with values tabulated from the instructor's
solution (``tests/data/a1.npz`` ...: inputs and outputs, no formulas), so that a test of
A-2 never runs your A-1 model: a controller is checked along a reference closed loop by
*teacher forcing* (the vehicle is put in the state the reference went through, and the
controller must answer the reference's command). Noise is checked by its statistics.
"""
import numpy as np
import pytest
import scipy.linalg

from aerial_mobility import Quadrotor_2D
from aerial_mobility.quadrotor_2d import lqr_hover_model
from feedback import (ATOL, RTOL, check_call, check_calls, check_sequence, describe, fail,
                      noise_statistics, run_sequence, table)
from sequence import Sequence, value

GAIN_NAMES = ("K_P", "K_D", "K_Ptau", "K_Dtau")
STATE = ("u", "p", "v", "theta", "omega")


def quiet(robot):
    robot.sigma_t = robot.sigma_r = 0.0
    return robot


def put(robot, x):
    """Put the vehicle in the tabulated state x = [p, v, theta, omega]."""
    robot.p, robot.v = np.array(x[0:2]), np.array(x[2:4])
    robot.theta, robot.omega = float(x[4]), float(x[5])


def state(x):
    return dict(p=x[0:2], v=x[2:4], theta=x[4], omega=x[5])


def set_gains(robot, gains):
    for name, value in zip(GAIN_NAMES, gains):
        setattr(robot, name, float(value))


def after_step(got, want_x, want_u):
    """``got``: {name: value} of the state after a step (see ``record_state``)."""
    return [("u (clipped, stored)", got["u"], want_u), ("p", got["p"], want_x[0:2]),
            ("v", got["v"], want_x[2:4]), ("theta", got["theta"], want_x[4]),
            ("omega", got["omega"], want_x[5])]


# Every run below is one Sequence: recorded, run at once (one round trip under the
# grader), compared afterwards.
def put_ops(seq, x):
    """Record: put the vehicle in the tabulated state x = [p, v, theta, omega]."""
    seq.put(p=np.array(x[0:2]), v=np.array(x[2:4]), theta=float(x[4]), omega=float(x[5]))


def record_state(seq, names=STATE):
    """Record reads of ``names``; after the run, ``values(results, refs)`` gives them."""
    return {name: seq.get(name) for name in names}


def values(results, refs):
    return {name: value(results, ref) for name, ref in refs.items()}


def gain_ops(seq, gains):
    seq.put(**{name: float(value) for name, value in zip(GAIN_NAMES, gains)})


# ------------------------------------------------------------------
@pytest.mark.A1(weight=0.75)
def test_a1_one_step_from_tabulated_states():
    """Noise off: one step from 40 states (hover among them), rotor forces in and out of
    [umin, umax], dt = 0.01 s and, from state 8 on, 0.02 s and 0.005 s, and another mass
    and inertia for some: one vehicle, dt, m and J changed between the calls."""
    data = table("A-1")
    robot = Quadrotor_2D()
    seq, refs = Sequence(robot), []
    seq.put(sigma_t=0.0, sigma_r=0.0)
    cases = list(zip(data["step_x"], data["step_u"], data["step_dt"], data["step_m"],
                     data["step_J"]))
    for k, (x, u, dt, m, J) in enumerate(cases):
        seq.mark(f"tabulated state {k}")
        seq.put(dt=float(dt), m=float(m), J=float(J))
        put_ops(seq, x)
        seq.call("dynamics", u.copy() if k % 2 else [float(u[0]), float(u[1])])
        refs.append(record_state(seq))
    results = run_sequence(seq)
    for k, (x, u, dt, m, J) in enumerate(cases):
        check_call("Quadrotor_2D.dynamics", dict(**state(x), u=u, dt=dt, m=m, J=J, noise="off"),
                   after_step(values(results, refs[k]), data["step_after"][k],
                              data["step_applied"][k]), where=f" (tabulated state {k})")


@pytest.mark.A1(weight=1.25)
def test_a1_noise_enters_the_velocities_with_the_assignments_statistics():
    """Noise on (sigma_t = 0.4, sigma_r = 0.15 here, seeded): 1200 single steps from 8
    tabulated states. p and theta must be the noise-free values; v and omega the
    noise-free values plus independent normal noise of standard deviation dt sigma. The
    noise comes from the vehicle's own generator ``self.rng``: the same seed (at
    construction or by ``reset(seed)``) gives the same draws, another seed other draws."""
    data = table("A-1")
    per_state, states = 150, 8
    robot = Quadrotor_2D(seed=2024)
    seq, refs = Sequence(robot), []
    seq.put(sigma_t=0.4, sigma_r=0.15)
    loop = seq.steps()                       # the steps below: one op, as columns
    for i in range(states):
        for n in range(per_state):
            loop.step(f"noisy step {n} from tabulated state {i}")
            put_ops(loop, data["step_x"][i])
            loop.call("dynamics", data["step_u"][i].copy())
            refs.append(record_state(loop))
    replays = {}
    for seed in (2024, 2025):                # reset(seed): the same stream again, or another
        seq.call("reset", seed=seed)
        seq.put(sigma_t=0.4, sigma_r=0.15)
        replays[seed] = []
        loop = seq.steps()
        for n in range(5):
            loop.step(f"step {n} from hover after reset(seed={seed})")
            put_ops(loop, data["step_x"][0])
            loop.call("dynamics", data["step_u"][0].copy())
            replays[seed].append(record_state(loop, ("v", "omega")))
    twin = Quadrotor_2D(seed=2024)
    twin_seq, twin_refs = Sequence(twin), []
    twin_seq.put(sigma_t=0.4, sigma_r=0.15)
    loop = twin_seq.steps()
    for n in range(5):
        loop.step(f"step {n} from hover of a second Quadrotor_2D(seed=2024)")
        put_ops(loop, data["step_x"][0])
        loop.call("dynamics", data["step_u"][0].copy())
        twin_refs.append(record_state(loop, ("v", "omega")))
    results, twin_results = run_sequence(seq), run_sequence(twin_seq)

    gots = [values(results, ref) for ref in refs]
    cases = []                               # (inputs, quantities, where, rtol, atol)
    for j, got in enumerate(gots):
        i, n = divmod(j, per_state)
        x, u, want, want_u = (data["step_x"][i], data["step_u"][i], data["step_after"][i],
                              data["step_applied"][i])
        inputs = dict(**state(x), u=u, noise="on")
        if n == 0:
            cases.append((inputs, [("u (clipped, stored)", got["u"], want_u),
                                   ("p (no noise on p)", got["p"], want[0:2]),
                                   ("theta (no noise on theta)", got["theta"], want[4])],
                          f" (tabulated state {i})", RTOL, ATOL))
        cases.append((inputs, [("v", got["v"], want[2:4]), ("omega", got["omega"], want[5])],
                      f" (tabulated state {i}, noisy step {n})", 0.0, 1e300))
    check_calls("Quadrotor_2D.dynamics", cases)
    residuals, origin, first = [], [], []
    for j, got in enumerate(gots):
        i, n = divmod(j, per_state)
        want = data["step_after"][i]
        residuals.append(np.r_[np.asarray(got["v"], dtype=float) - want[2:4],
                               float(got["omega"]) - want[5]])
        origin.append(i)
        if i == 0 and n < 5:
            first.append(np.r_[got["v"], got["omega"]])
    at, why = noise_statistics(np.array(residuals), np.array(origin),
                               ("v[0]", "v[1]", "omega"), (0.01 * 0.4, 0.01 * 0.4, 0.01 * 0.15))
    if why:
        where = (f" at tabulated state {at} ({describe(**state(data['step_x'][at]), u=data['step_u'][at])})"
                 if at is not None else "")
        fail(f"Quadrotor_2D.dynamics with noise on (seed 2024, sigma_t = 0.4, sigma_r = 0.15){where}: "
             f"{why}. Expected: v += dt v' + dt sigma_t n, omega += dt omega' + dt sigma_r n, "
             "n standard normal draws from self.rng.")
    draws = {"a second Quadrotor_2D(seed=2024)": [values(twin_results, r) for r in twin_refs],
             "reset(seed=2024)": [values(results, r) for r in replays[2024]]}
    for how, got in draws.items():
        for n in range(5):
            now = np.r_[got[n]["v"], got[n]["omega"]]
            if not np.array_equal(now, first[n]):
                fail(f"Quadrotor_2D.dynamics: after {how}, step {n} from hover draws other "
                     f"noise than the first vehicle with that seed (v, omega = {now}, first "
                     f"vehicle {first[n]}): draw the noise from self.rng.")
    other = [np.r_[g["v"], g["omega"]] for g in (values(results, r) for r in replays[2025])]
    if all(np.array_equal(a, b) for a, b in zip(other, first)):
        fail("Quadrotor_2D.dynamics: after reset(seed=2025) the five steps from hover draw "
             "exactly the noise of seed 2024: draw the noise from self.rng (reset(seed) "
             "reseeds it).")


@pytest.mark.A1(weight=0.5)
def test_a1_replays_the_inputs_of_a_reference_run():
    """Noise off: the commands of a reference closed loop applied open loop, 200 steps from
    rest, then reset() and 150 steps from a tilted start; every state after each step."""
    data = table("A-1")
    robot = Quadrotor_2D()
    lengths = data["replay_lengths"].astype(int)
    seq, refs = Sequence(robot), []
    seq.put(sigma_t=0.0, sigma_r=0.0)
    for run_index, start in enumerate(data["replay_starts"]):
        seq.call("reset")
        put_ops(seq, start)
        offset = int(lengths[:run_index].sum())
        loop = seq.steps()
        for k in range(int(lengths[run_index])):
            loop.step(f"step {k} (t = {k * 0.01:.2f} s) of run {run_index + 1}")
            loop.call("dynamics", data["replay_u"][offset + k].copy())
            refs.append(record_state(loop))
    results = run_sequence(seq)
    for run_index, start in enumerate(data["replay_starts"]):
        offset = int(lengths[:run_index].sum())

        def steps(offset=offset, n=int(lengths[run_index])):
            for k in range(n):
                u, want = data["replay_u"][offset + k], data["replay_after"][offset + k]
                yield (k * 0.01, dict(u=u), after_step(values(results, refs[offset + k]),
                                                       want[0:6], want[6:8]))
        check_sequence("Quadrotor_2D.dynamics", f"(run {run_index + 1}: from "
                       f"{describe(**state(start))}, noise off, inputs replayed)", steps())


# ------------------------------------------------------------------
def demands(d):
    return dict(p_d=d[0:2], v_d=d[2:4], a_d=d[4:6], omega_d=d[6], tau_d=d[7])


def by_default(d):
    """Does the demand row d leave omega_d and tau_d at their defaults (0)?"""
    return d[6] == 0 and d[7] == 0


def command_op(seq, d):
    """Record the call of cascaded_control for the demand row d; a Ref to its u."""
    if by_default(d):                          # the defaults omega_d = tau_d = 0
        return seq.call("cascaded_control", d[0:2].copy(), d[2:4].copy(), d[4:6].copy())
    return seq.call("cascaded_control", d[0:2].copy(), d[2:4].copy(), d[4:6].copy(),
                    float(d[6]), float(d[7]))


@pytest.mark.A2(weight=1.5)
def test_a2_cascaded_control_at_tabulated_states():
    """60 states, gains in the hint ranges, demands with f_d,y < 0 and with A-5's
    feed-forward omega_d, tau_d: one vehicle, its gains (and for some m and J) changed
    between the calls."""
    data = table("A-2")
    seq, refs = Sequence(Quadrotor_2D()), []
    for k in range(len(data["x"])):
        seq.mark(f"tabulated case {k}")
        seq.put(m=float(data["m"][k]), J=float(data["J"][k]))
        put_ops(seq, data["x"][k])
        gain_ops(seq, data["gains"][k])
        refs.append(command_op(seq, data["demands"][k]))
    results = run_sequence(seq)
    for k in range(len(data["x"])):
        check_call("Quadrotor_2D.cascaded_control",
                   dict(**state(data["x"][k]), **dict(zip(GAIN_NAMES, data["gains"][k])),
                        **demands(data["demands"][k]), m=data["m"][k], J=data["J"][k]),
                   [("u", results[refs[k].index], data["u"][k])], where=f" (tabulated case {k})")


@pytest.mark.A2(weight=0.5)
@pytest.mark.parametrize("run_name", ["setpoint", "figure8", "poly_feedforward"])
def test_a2_cascaded_control_along_a_reference_closed_loop(run_name):
    """Teacher forcing: the states of a reference run (setpoint [1, 1]; the figure-8 with
    v_d, a_d; A-5's polynomial with omega_d, tau_d), noise off."""
    data = table("A-2")
    gains = data[f"loop_{run_name}_gains"]
    xs, ds, us = (data[f"loop_{run_name}_{key}"] for key in ("x", "demands", "u"))
    seq, refs = Sequence(Quadrotor_2D()), []
    gain_ops(seq, gains)
    loop = None
    for k, (x, d) in enumerate(zip(xs, ds)):
        if loop is None or by_default(d) != by_default(ds[k - 1]):
            loop = seq.steps()                 # a steps op per stretch of like calls
        loop.step(f"step {k} (t = {k * 0.01:.2f} s) of the {run_name} run")
        put_ops(loop, x)
        refs.append(command_op(loop, d))
    results = run_sequence(seq)

    def steps():
        for k, (x, d, want) in enumerate(zip(xs, ds, us)):
            yield (k * 0.01, dict(**state(x), **demands(d)), [("u", value(results, refs[k]), want)])
    check_sequence("Quadrotor_2D.cascaded_control",
                   f"{run_name} run ({describe(**dict(zip(GAIN_NAMES, gains)))})", steps(),
                   rtol=1e-7, atol=1e-10)


# ------------------------------------------------------------------
def numerical_hover_model(g=9.81, h=1e-6):
    """(A, B) of the hover linearisation, by central differences of the planar equations
    (SPEC section 1) written out here: independent of lqr_hover_model and of the A-1
    dynamics, so that this A-3 test checks A-3 alone. Inputs are [T/m - g, tau/J]."""
    def xdot(x, U):
        _, _, vx, vy, theta, omega = x
        thrust = U[0] + g                                   # T/m
        return np.array([vx, vy, -thrust * np.sin(theta), thrust * np.cos(theta) - g,
                         omega, U[1]])
    x0, U0 = np.zeros(6), np.zeros(2)
    jacobian_x = [(xdot(x0 + h * e, U0) - xdot(x0 - h * e, U0)) / (2 * h) for e in np.eye(6)]
    jacobian_u = [(xdot(x0, U0 + h * e) - xdot(x0, U0 - h * e)) / (2 * h) for e in np.eye(2)]
    return np.column_stack(jacobian_x), np.column_stack(jacobian_u)


@pytest.mark.A3(weight=0.5)
def test_lqr_gain_equals_an_independent_riccati_solution():
    """First the model: lqr_hover_model against the Jacobian of the planar equations (no
    weights set before it: a wrong A or B is reported as what it is). Then the gain."""
    A, B = numerical_hover_model()
    A_got, B_got = lqr_hover_model(9.81)
    check_call("lqr_hover_model", dict(g=9.81), [("A", A_got, A), ("B", B_got, B)],
               atol=1e-6)
    Q, R = np.diag([3.0, 5.0, 1.0, 2.0, 0.5, 0.2]), np.diag([0.7, 0.01])
    seq = Sequence(Quadrotor_2D())
    seq.mark("set_lqr_weights(Q, R) with the weights below")
    seq.call("set_lqr_weights", Q, R)
    K = seq.get("K_lqr")
    results = run_sequence(seq, f" with Q = diag{tuple(np.diag(Q))}, R = diag{tuple(np.diag(R))}")
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    check_call("Quadrotor_2D.K_lqr (from lqr_hover_model)", dict(Q=np.diag(Q), R=np.diag(R)),
               [("K_lqr", results[K.index], np.linalg.solve(R, B.T @ P))], rtol=1e-6, atol=1e-6)


@pytest.mark.A3(weight=0.75)
def test_a3_lqr_gain_for_tabulated_weights():
    """One vehicle, its weights changed between the reads of K_lqr."""
    data = table("A-3")
    seq, refs = Sequence(Quadrotor_2D()), []
    for i, (Q, R) in enumerate(zip(data["Q"], data["R"])):
        seq.mark(f"set_lqr_weights(diag{tuple(Q)}, diag{tuple(R)})")
        seq.call("set_lqr_weights", np.diag(Q), np.diag(R))
        refs.append(seq.get("K_lqr"))
    results = run_sequence(seq)
    for i, (Q, R) in enumerate(zip(data["Q"], data["R"])):
        check_call("Quadrotor_2D.K_lqr (control.lqr on lqr_hover_model(g))",
                   dict(Q_diag=Q, R_diag=R), [("K_lqr", results[refs[i].index], data["K"][i])],
                   rtol=1e-6, atol=1e-8)


@pytest.mark.A3(weight=0.75)
def test_a3_linear_control_at_tabulated_states():
    """One vehicle; the weights change every five cases."""
    data = table("A-3")
    seq, refs = Sequence(Quadrotor_2D()), []
    for k in range(len(data["x"])):
        Q, R = data["Q"][k // 5], data["R"][k // 5]
        seq.mark(f"tabulated case {k}")
        if k % 5 == 0:
            seq.call("set_lqr_weights", np.diag(Q), np.diag(R))
        put_ops(seq, data["x"][k])
        refs.append(seq.call("linear_control", data["p_d"][k].copy()))
    results = run_sequence(seq)
    for k in range(len(data["x"])):
        Q, R = data["Q"][k // 5], data["R"][k // 5]
        check_call("Quadrotor_2D.linear_control",
                   dict(**state(data["x"][k]), p_d=data["p_d"][k], Q_diag=Q, R_diag=R),
                   [("u", results[refs[k].index], data["u"][k])], rtol=1e-6, atol=1e-9,
                   where=f" (tabulated case {k})")


@pytest.mark.A3(weight=0.75)
def test_a3_linear_control_along_a_reference_closed_loop():
    """Teacher forcing along a reference LQR run: setpoint [1, 1] from rest, then [-1, 0.5]
    from theta = pi/4 (noise off)."""
    data = table("A-3")
    seq, refs = Sequence(Quadrotor_2D()), []
    seq.call("set_lqr_weights", np.diag(data["loop_Q"]), np.diag(data["loop_R"]))
    loop = seq.steps()
    for k, (x, p_d) in enumerate(zip(data["loop_x"], data["loop_p_d"])):
        loop.step(f"step {k % 200} (t = {(k % 200) * 0.01:.2f} s) of LQR run {k // 200 + 1}")
        put_ops(loop, x)
        refs.append(loop.call("linear_control", p_d.copy()))
    results = run_sequence(seq)

    def steps():
        for k, (x, p_d, want) in enumerate(zip(data["loop_x"], data["loop_p_d"], data["loop_u"])):
            yield ((k % 200) * 0.01, dict(**state(x), p_d=p_d),
                   [("u", value(results, refs[k]), want)])
    check_sequence("Quadrotor_2D.linear_control",
                   f"LQR run (Q = diag{tuple(data['loop_Q'])}, R = diag{tuple(data['loop_R'])})",
                   steps(), rtol=1e-6, atol=1e-9)


@pytest.mark.A3(weight=0.25)
def test_weights_without_a_stabilising_gain_are_refused_when_set():
    r = Quadrotor_2D()
    K = r.K_lqr.copy()
    with pytest.raises(ValueError, match="no stabilising LQR gain"):
        r.Q_lqr = np.diag([0.0, 1, 1, 1, 1, 1])         # x itself unseen
    np.testing.assert_array_equal(r.Q_lqr, np.diag(Quadrotor_2D.DEFAULT_Q))   # unchanged
    np.testing.assert_array_equal(r.K_lqr, K)
    r.Q_lqr = np.diag([10.0, 10, 0, 0, 0, 0])           # semidefinite but detectable: fine
    A, B = lqr_hover_model(9.81)
    assert np.all(np.linalg.eigvals(np.asarray(A) - np.asarray(B) @ r.K_lqr).real < 0)


# --------------------------------------------- not graded: the vehicle and its tools
def test_parameters_are_the_assignments():
    r = Quadrotor_2D()
    assert (r.m, r.J, r.arm, r.g, r.dt) == (0.027, 8.571710e-5, 0.0325, 9.81, 0.01)
    assert (r.sigma_t, r.sigma_r, r.umin) == (0.25, 0.25, 0.0)
    assert r.umax == pytest.approx(0.024 * 9.81)
    assert r.total_step == int(2 * np.pi / 0.01 + 1) == 629
    np.testing.assert_allclose(r.u, [0.027 * 9.81 / 2] * 2)
    assert r.t == 0.0 and r.step == 0 and r.theta == 0.0


def test_B_and_its_inverse_are_consistent():
    r = Quadrotor_2D()
    np.testing.assert_allclose(r.B, [[1, 1], [-0.0325, 0.0325]])
    np.testing.assert_allclose(r.B @ r.B_inv, np.eye(2), atol=1e-15)
    T, tau = r.B @ np.array([0.1, 0.2])
    assert T == pytest.approx(0.3) and tau == pytest.approx(0.0325 * 0.1)


@pytest.mark.uses("A1", "A2", "A3")
@pytest.mark.parametrize("controller", [
    pytest.param(lambda seq: seq.call("cascaded_control", np.zeros(2), np.zeros(2), np.zeros(2)),
                 id="cascaded"),
    pytest.param(lambda seq: seq.call("linear_control", np.zeros(2)), id="lqr")])
def test_hover_controllers_keep_hover(controller):
    r = quiet(Quadrotor_2D())
    seq = Sequence(r)
    for _ in range(200):                        # a closed loop of your functions: one run
        seq.call("dynamics", controller(seq))
    p, u = seq.get("p"), seq.get("u")
    results = run_sequence(seq)
    np.testing.assert_allclose(results[p.index], 0, atol=1e-10)
    np.testing.assert_allclose(results[u.index], [r.m * r.g / 2] * 2, rtol=1e-12)


@pytest.mark.uses("A3")
def test_lqr_gain_is_computed_once_per_weights(solver_calls):
    """The hint of A-3: no Riccati solve per step (control.lqr or scipy's solver), only when
    Q, R change. Not graded (a slow controller is not a wrong one), but worth fixing."""
    count = solver_calls("control.lqr", "scipy.linalg.solve_continuous_are")
    r = quiet(Quadrotor_2D())
    r.linear_control(np.ones(2))                    # the first call may solve
    solves = count()
    for k in range(100):                            # the state moves, the weights do not
        r.p, r.theta = np.array([0.01 * k, 0.0]), 0.001 * k
        r.linear_control(np.ones(2))
    assert count() == solves
    r.R_lqr = [2.0, 0.01]
    r.linear_control(np.ones(2))
    solves = count()
    r.linear_control(np.ones(2))
    r.linear_control(np.ones(2))
    assert count() == solves


@pytest.mark.parametrize("name, value, reason", [
    ("Q_lqr", np.diag([1, 1, 1, 1, 1, -1.0]), "positive semidefinite"),
    ("R_lqr", np.diag([1.0, 0.0]), "positive definite"),
    ("R_lqr", [[1.0, 2.0], [0.0, 1.0]], "symmetric"),
    ("Q_lqr", np.eye(5), "6x6"),
    ("K_P", -1.0, "non-negative"),
    ("K_Dtau", float("nan"), "finite"),
    ("K_D", "fast", "number"),
])
def test_bad_attributes_raise_value_error_with_the_reason(name, value, reason):
    r = Quadrotor_2D()
    with pytest.raises(ValueError, match=reason):
        setattr(r, name, value)
