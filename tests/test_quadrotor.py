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

from aerial_mobility import Quadrotor
from feedback import check_call, check_sequence, describe, fail, noise_statistics, table

ZERO = np.zeros(3)
GAIN_NAMES = ("K_P", "K_D", "K_Ptau", "K_Dtau")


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


def after_step(robot, want_x, want_u):
    q = robot.q
    return [("u (clipped, stored)", robot.u, want_u), ("p", robot.p, want_x[0:3]),
            ("v", robot.v, want_x[3:6]), ("q (up to sign)", same_sign(q, want_x[6:10]), want_x[6:10]),
            ("R (= R(q))", robot.R, quat_to_R(want_x[6:10])), ("omega", robot.omega, want_x[10:13])]


def set_gains(robot, gains):
    for name, value in zip(GAIN_NAMES, gains):
        setattr(robot, name, float(value))


# ------------------------------------------------------------------ B-1
@pytest.mark.B1(weight=1.25)
def test_b1_one_step_from_tabulated_states():
    """Noise off: one step from 40 states (any attitude, spinning), a disturbance d on
    half of them, rotor forces in and out of [umin, umax]."""
    data = table("B-1")
    for k, (x, d, u) in enumerate(zip(data["step_x"], data["step_d"], data["step_u"])):
        robot = quiet(Quadrotor())
        put(robot, x)
        robot.d = d.copy()
        robot.dynamics(u.copy() if k % 2 else [float(c) for c in u])
        check_call("Quadrotor.dynamics", dict(**state(x), d=d, u=u, noise="off"),
                   after_step(robot, data["step_after"][k], data["step_applied"][k]),
                   where=f" (tabulated state {k})")


@pytest.mark.B1(weight=1.5, timeout=120)
def test_b1_noise_enters_the_velocities_with_the_assignments_statistics():
    """Noise on (sigma_t = 0.4, sigma_r = 0.15 here, seeded): 1200 single steps from 8
    tabulated states. p, q and R must be the noise-free values; v and omega the noise-free
    values plus independent normal noise of standard deviation dt sigma."""
    data = table("B-1")
    per_state, states = 150, 8
    robot = Quadrotor(seed=2025)
    robot.sigma_t, robot.sigma_r = 0.4, 0.15
    residuals, origin, first = [], [], []
    for i in range(states):
        x, d, u, want = data["step_x"][i], data["step_d"][i], data["step_u"][i], data["step_after"][i]
        for n in range(per_state):
            put(robot, x)
            robot.d = d.copy()
            robot.dynamics(u.copy())
            v, omega = np.asarray(robot.v), np.asarray(robot.omega)
            if n == 0:
                check_call("Quadrotor.dynamics", dict(**state(x), d=d, u=u, noise="on"),
                           [("u (clipped, stored)", robot.u, data["step_applied"][i]),
                            ("p (no noise on p)", robot.p, want[0:3]),
                            ("q (no noise on q)", same_sign(robot.q, want[6:10]), want[6:10]),
                            ("R (= R(q))", robot.R, quat_to_R(want[6:10]))],
                           where=f" (tabulated state {i})")
            residuals.append(np.r_[v - want[3:6], omega - want[10:13]])
            origin.append(i)
            if i == 0 and n < 5:
                first.append(np.r_[v, omega])
    names = ("v[0]", "v[1]", "v[2]", "omega[0]", "omega[1]", "omega[2]")
    at, why = noise_statistics(np.array(residuals), np.array(origin), names,
                               (0.004,) * 3 + (0.0015,) * 3)
    if why:
        where = (f" at tabulated state {at} ({describe(**state(data['step_x'][at]), u=data['step_u'][at])})"
                 if at is not None else "")
        fail(f"Quadrotor.dynamics with noise on (seed 2025, sigma_t = 0.4, sigma_r = 0.15){where}: "
             f"{why}. Expected: v += dt v' + dt sigma_t n3, omega += dt omega' + dt sigma_r n3, "
             "n3 standard normal draws from self.rng.")
    for twin, how in ((Quadrotor(seed=2025), "Quadrotor(seed=2025)"), (robot, "reset(seed=2025)")):
        if twin is robot:
            robot.reset(seed=2025)
        twin.sigma_t, twin.sigma_r = 0.4, 0.15
        for n in range(5):
            put(twin, data["step_x"][0])
            twin.d = data["step_d"][0].copy()
            twin.dynamics(data["step_u"][0].copy())
            if not np.array_equal(np.r_[twin.v, twin.omega], first[n]):
                fail(f"Quadrotor.dynamics: after {how}, step {n} from hover draws other noise "
                     "than the first vehicle with that seed: draw the noise from self.rng.")


@pytest.mark.B1(weight=0.75)
def test_b1_replays_the_inputs_of_a_reference_run():
    """Noise off, disturbance d = [0.5, sin t, 1]: the commands of a reference run on the
    spiral with the yaw ramp applied open loop, 300 steps, reset(), 150 more."""
    data = table("B-1")
    robot = quiet(Quadrotor())
    lengths = data["replay_lengths"].astype(int)
    for run in range(len(lengths)):
        robot.reset()
        offset = int(lengths[:run].sum())

        def steps(offset=offset, n=int(lengths[run])):
            for k in range(n):
                u, d = data["replay_u"][offset + k], data["replay_d"][offset + k]
                want = data["replay_after"][offset + k]
                robot.d = d.copy()
                robot.dynamics(u.copy())
                yield (k * 0.01, dict(u=u, d=d), after_step(robot, want[0:13], want[13:17]))
        check_sequence("Quadrotor.dynamics", f"(run {run + 1} from rest, noise off, inputs "
                       "replayed)", steps())


# ------------------------------------------------------------------ B-2
def demands(d):
    return dict(p_d=d[0:3], v_d=d[3:6], a_d=d[6:9], yaw_d=d[9])


def command(robot, d):
    return robot.cascaded_control(d[0:3].copy(), d[3:6].copy(), d[6:9].copy(), float(d[9]))


@pytest.mark.B2(weight=1.75)
def test_b2_cascaded_control_at_tabulated_states():
    """60 states within 60 degrees of level, any yaw, gains in the hint ranges; every fifth
    with f_d straight up (no tilt: |n| = 0)."""
    data = table("B-2")
    for k in range(len(data["x"])):
        robot = Quadrotor()
        put(robot, data["x"][k])
        set_gains(robot, data["gains"][k])
        with np.errstate(divide="raise", invalid="raise"):
            u = command(robot, data["demands"][k])
        check_call("Quadrotor.cascaded_control",
                   dict(**state(data["x"][k]), **dict(zip(GAIN_NAMES, data["gains"][k])),
                        **demands(data["demands"][k])),
                   [("u", u, data["u"][k])], where=f" (tabulated case {k})")


@pytest.mark.B2(weight=0.75)
@pytest.mark.parametrize("run", ["spiral_yaw_ramp", "yawed_setpoint"])
def test_b2_cascaded_control_along_a_reference_closed_loop(run):
    """Teacher forcing: the states of a reference run (the spiral with the yaw ramp; the
    setpoint [1, 1, 1] with yaw 0.8), default gains, noise off."""
    data = table("B-2")
    robot = Quadrotor()

    def steps():
        for k, (x, d, want) in enumerate(zip(data[f"loop_{run}_x"], data[f"loop_{run}_demands"],
                                             data[f"loop_{run}_u"])):
            put(robot, x)
            yield (k * 0.01, dict(**state(x), **demands(d)), [("u", command(robot, d), want)])
    check_sequence("Quadrotor.cascaded_control", f"{run} run (K_P 6, K_D 4, K_Ptau 150, "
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
def estimator_steps(robot, data, method):
    """Teacher forcing of the estimator methods along a reference run of adaptive_control:
    the vehicle is put in the state (and last applied u) of each step, the estimator is
    called as adaptive_control calls it, and d_hat is compared after its update."""
    x_all, reset = data[f"{method}_x"], data[f"{method}_reset"]
    k_run = 0
    for k in range(len(x_all)):
        if reset[k]:
            robot.reset()
            k_run = 0
        put(robot, x_all[k])
        robot.u = data[f"{method}_last_u"][k].copy()
        robot.t, robot.step = 0.01 * k_run, k_run
        p_d, u = data[f"{method}_p_d"][k], data[f"{method}_u"][k]
        if method == "integral":
            robot._integral_update(p_d.copy())
            inputs = dict(**state(x_all[k]), p_d=p_d)
        else:
            robot._l1_update()
            inputs = dict(**state(x_all[k]))
        got = robot.d_hat
        if method == "l1":
            robot._l1_predict(u.copy())
            inputs["then _l1_predict(u)"] = u
        yield (0.01 * k_run, dict(inputs, run=2 if k >= 300 else 1),
               [("d_hat", got, data[f"{method}_d_hat"][k])])
        k_run += 1


@pytest.mark.B3(weight=1.25)
def test_b3_integral_estimator_along_a_reference_run():
    """_integral_update along a reference run (a saturating setpoint, then the spiral,
    disturbance [0.5, sin t, cos(sqrt 2 t)], K_I = 2.5); reset() after 300 steps."""
    data = table("B-3")
    robot = Quadrotor()
    robot.adaptive = "integral"
    robot.K_I = float(data["settings"][0])
    check_sequence("Quadrotor._integral_update", "integral run (K_I = 2.5; reset() at step 300)",
                   estimator_steps(robot, data, "integral"), rtol=1e-7, atol=1e-10)


@pytest.mark.B3(weight=1.75, timeout=120)
def test_b3_l1_estimator_along_a_reference_run():
    """_l1_update, then _l1_predict(u) with the command u of the step, along a reference
    run (rotors saturated at the start; A_s = -1.5, lpf_alpha = 0.4); reset() after 300
    steps."""
    data = table("B-3")
    robot = Quadrotor()
    robot.adaptive = "l1"
    robot.A_s, robot.lpf_alpha = float(data["settings"][1]), float(data["settings"][2])
    check_sequence("Quadrotor._l1_update/_l1_predict",
                   "L1 run (A_s = -1.5, lpf_alpha = 0.4; reset() at step 300)",
                   estimator_steps(robot, data, "l1"), rtol=1e-7, atol=1e-10)


@pytest.mark.B3(weight=0.5)
def test_b3_integral_estimate_of_a_constant_error():
    """A constant position error e for n steps: d_hat = K_I n dt e; after reset() it starts
    again from zero."""
    robot = Quadrotor()
    robot.adaptive, robot.K_I = "integral", 3.0
    e = np.array([0.2, -0.1, 0.4])
    for n in range(1, 41):
        if n == 21:
            robot.reset()
        robot.p = np.array(e)
        robot._integral_update(np.zeros(3))
        steps = n if n < 21 else n - 20
        check_call("Quadrotor._integral_update", dict(p=e, p_d=ZERO, K_I=3.0, calls=steps,
                                                     after_reset=n >= 21),
                   [("d_hat", robot.d_hat, 3.0 * steps * 0.01 * e)])


@pytest.mark.B3(weight=1.0)
def test_b3_l1_estimate_of_a_constant_disturbance():
    """The L1 estimator alone on a vehicle hovering under a constant disturbance d (the
    state it would fly through, given step by step: v grows by dt d): d_hat -> d
    (within 5 %: the one-step lag of the piecewise-constant law leaves about 2 %)."""
    robot = Quadrotor()
    robot.adaptive, robot.A_s, robot.lpf_alpha = "l1", -2.0, 0.3
    d = np.array([0.3, -0.2, 0.5])
    hover = np.full(4, 0.027 * 9.81 / 4)
    v = np.zeros(3)
    for k in range(300):
        robot.v = v.copy()
        robot._l1_update()
        robot._l1_predict(hover)
        v = v + 0.01 * d                             # what the hover thrust and d do
    got = np.asarray(robot.d_hat, dtype=float)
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
    for _ in range(400):
        r.dynamics(r.cascaded_control(ZERO, ZERO, ZERO, 0.5))
    roll, pitch, yaw = r.euler_rpy
    assert yaw == pytest.approx(0.5, abs=1e-3)
    assert abs(roll) < 1e-9 and abs(pitch) < 1e-9
    np.testing.assert_allclose(r.p[:2], 0, atol=1e-9)
    assert abs(r.p[2]) < 2e-3        # the yaw torque saturates the rotors for a moment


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
