"""The 3D vehicle: parameters, hover, yaw, integral and L1 adaptive control."""
import math

import numpy as np
import pytest

from aerial_mobility import Quadrotor
from aerial_mobility.course import experiments as ex

ZERO = np.zeros(3)


def quiet(robot):
    robot.sigma_t = robot.sigma_r = 0.0
    return robot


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


@pytest.mark.B1(weight=1.5)
def test_hover_holds_with_noise_off():
    r = quiet(Quadrotor())
    for _ in range(300):
        r.dynamics(r.u)
    np.testing.assert_allclose(r.p, 0, atol=1e-12)


@pytest.mark.B2(weight=0.5)
def test_cascaded_control_holds_hover():
    r = quiet(Quadrotor())
    for _ in range(300):                              # |n| = 0: vertical f_d, no NaN
        r.dynamics(r.cascaded_control(ZERO, ZERO, ZERO, 0.0))
    assert np.all(np.isfinite(r.p)) and np.allclose(r.p, 0, atol=1e-10)
    np.testing.assert_allclose(r.q, [1, 0, 0, 0], atol=1e-10)


@pytest.mark.B2(weight=0.5)
def test_pure_vertical_commands_do_not_divide_by_zero():
    r = quiet(Quadrotor())
    with np.errstate(all="raise"):
        u = r.cascaded_control(np.array([0, 0, 1.0]), ZERO, ZERO, 0.0)
    assert np.all(np.isfinite(u)) and u.sum() > r.m * r.g


@pytest.mark.B2(weight=0.5)
def test_yaw_only_setpoint_turns_about_z_without_moving():
    r = quiet(Quadrotor())
    for _ in range(400):
        r.dynamics(r.cascaded_control(ZERO, ZERO, ZERO, 0.5))
    roll, pitch, yaw = r.euler_rpy
    assert yaw == pytest.approx(0.5, abs=1e-3)
    assert abs(roll) < 1e-9 and abs(pitch) < 1e-9
    np.testing.assert_allclose(r.p[:2], 0, atol=1e-9)
    # the yaw torque saturates the rotors for a moment (the thrust dips): millimetres in z
    assert abs(r.p[2]) < 2e-3


@pytest.mark.B2(weight=0.5)
def test_setpoint_is_reached():
    r = quiet(Quadrotor())
    p_d = np.array([1.0, 1.0, 1.0])
    for _ in range(600):
        r.dynamics(r.cascaded_control(p_d, ZERO, ZERO, 0.0))
    np.testing.assert_allclose(r.p, p_d, atol=1e-3)


@pytest.mark.B3(weight=1)
def test_integral_control_removes_the_constant_disturbance_offset():
    integral = ex.execute(ex.q3_3d("setpoint", "integral", "constant"), noise=False)
    cascaded = ex.execute(ex.q3_3d("setpoint", "cascaded", "constant"), noise=False)
    target = np.ones(3)
    err_integral = np.linalg.norm(integral.log.p[-1] - target)
    err_cascaded = np.linalg.norm(cascaded.log.p[-1] - target)
    assert err_integral < 0.01
    # plain cascaded control settles at the offset d / K_P = [0.5, 0.5, 1] / 6
    np.testing.assert_allclose(cascaded.log.p[-1] - target, np.array([0.5, 0.5, 1.0]) / 6,
                               atol=2e-3)
    assert err_cascaded > 0.15
    # the estimate converges to the disturbance itself
    np.testing.assert_allclose(integral.log.d_hat[-1], [0.5, 0.5, 1.0], atol=0.02)


@pytest.mark.B3(weight=1)
def test_l1_beats_integral_on_the_spiral_with_time_variant_disturbance():
    results = {c: ex.execute(ex.q3_3d("spiral", c, "time"), seed=11) for c in ("integral", "l1")}
    for r in results.values():
        assert r.diverged is None
        assert np.all(np.isfinite(r.log.p)) and np.all(np.isfinite(r.log.quaternion))
    assert results["l1"].metrics["rmse"]["combined"] < results["integral"].metrics["rmse"]["combined"]


@pytest.mark.B3(weight=1)
def test_l1_estimate_tracks_the_disturbance():
    result = ex.execute(ex.q3_3d("setpoint", "l1", "time"), noise=False)
    d = ex.time_variant_disturbance(result.log.t)
    late = result.log.t > 2.0
    assert np.max(np.abs(result.log.d_hat[late] - d[late])) < 0.2


@pytest.mark.B3(weight=0.5)
def test_best_ki_is_the_lowest_spiral_rmse_of_the_three():
    rmse = {ki: ex.execute(ex.q3_3d("spiral", "integral", "constant", ki)).metrics["rmse"]["combined"]
            for ki in ex.KI_VALUES}
    assert min(rmse, key=rmse.get) == ex.BEST_KI, rmse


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


@pytest.mark.B2(weight=0.25)
@pytest.mark.parametrize("seed", range(6))
def test_desired_attitude_puts_the_thrust_axis_on_f_d_whatever_the_yaw(seed):
    """SPEC section 3: R_d e3 = z_d. At an attitude whose body z is already z_d, the
    attitude error is a pure yaw error, so the roll and pitch torques vanish."""
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(seed)
    r = quiet(Quadrotor())
    p_d = rng.uniform(-1.0, 1.0, 3)                 # f_d = g e3 + K_P p_d: tilted
    yaw_d = rng.uniform(-3.0, 3.0)
    f_d = np.array([0.0, 0.0, r.g]) + r.K_P * p_d
    z_d = f_d / np.linalg.norm(f_d)
    tilt = Rotation.align_vectors([z_d], [[0.0, 0.0, 1.0]])[0]       # some R with R e3 = z_d
    R = (tilt * Rotation.from_euler("z", rng.uniform(-3.0, 3.0))).as_matrix()
    np.testing.assert_allclose(R[:, 2], z_d, atol=1e-12)
    r.R = R
    r.q = Rotation.from_matrix(R).as_quat(scalar_first=True)
    u = r.cascaded_control(p_d, ZERO, ZERO, yaw_d)
    tau = r.B[1:3] @ u
    np.testing.assert_allclose(tau, 0.0, atol=1e-12)
    assert abs(r.B[3] @ u) > 1e-7                   # the yaw error still acts (about z)
