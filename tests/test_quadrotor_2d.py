"""The planar vehicle: model, hover, actuation, LQR gain, attribute checks."""
import numpy as np
import pytest
import scipy.linalg

from aerial_mobility import Quadrotor_2D
from aerial_mobility.quadrotor_2d import lqr_hover_model


def quiet(robot):
    robot.sigma_t = robot.sigma_r = 0.0
    return robot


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


@pytest.mark.A1(weight=0.5)
def test_hover_with_noise_off_stays_at_hover():
    r = quiet(Quadrotor_2D())
    for _ in range(500):
        r.dynamics(r.u)
    np.testing.assert_allclose(r.p, 0, atol=1e-12)
    np.testing.assert_allclose(r.v, 0, atol=1e-12)
    assert abs(r.theta) < 1e-12 and abs(r.omega) < 1e-12


@pytest.mark.parametrize("controller", [
    pytest.param(lambda r: r.cascaded_control(np.zeros(2), np.zeros(2), np.zeros(2)),
                 marks=pytest.mark.A2(weight=1.5), id="cascaded"),
    pytest.param(lambda r: r.linear_control(np.zeros(2)), marks=pytest.mark.A3(weight=0.5), id="lqr")])
def test_hover_controllers_keep_hover(controller):
    r = quiet(Quadrotor_2D())
    for _ in range(200):
        r.dynamics(controller(r))
    np.testing.assert_allclose(r.p, 0, atol=1e-10)
    np.testing.assert_allclose(r.u, [r.m * r.g / 2] * 2, rtol=1e-12)


@pytest.mark.A1(weight=0.5)
def test_dynamics_clips_and_stores_u():
    r = quiet(Quadrotor_2D())
    r.dynamics([-1.0, 10.0])
    np.testing.assert_array_equal(r.u, [0.0, r.umax])


@pytest.mark.A1(weight=0.5)
def test_same_seed_same_noise_and_reset():
    a, b = Quadrotor_2D(seed=7), Quadrotor_2D(seed=7)
    for _ in range(50):
        a.dynamics(a.u)
        b.dynamics(b.u)
    np.testing.assert_array_equal(a.p, b.p)
    assert a.p[1] != 0.0                                 # noise is on by default
    a.reset(seed=7)
    assert a.step == 0 and np.all(a.p == 0)
    a.dynamics(a.u)
    c = Quadrotor_2D(seed=7)
    c.dynamics(c.u)
    np.testing.assert_array_equal(a.v, c.v)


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


@pytest.mark.A3(weight=1)
def test_lqr_gain_equals_an_independent_riccati_solution():
    r = Quadrotor_2D()
    r.Q_lqr = np.diag([3.0, 5.0, 1.0, 2.0, 0.5, 0.2])
    r.R_lqr = np.diag([0.7, 0.01])
    A, B = numerical_hover_model()
    P = scipy.linalg.solve_continuous_are(A, B, r.Q_lqr, r.R_lqr)
    K = np.linalg.solve(r.R_lqr, B.T @ P)
    np.testing.assert_allclose(r.K_lqr, K, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(lqr_hover_model(9.81)[0], A, atol=1e-6)
    np.testing.assert_allclose(lqr_hover_model(9.81)[1], B, atol=1e-6)


@pytest.mark.A3(weight=0.5)
def test_lqr_gain_is_computed_once_per_weights(solver_calls):
    """No Riccati solve per step (control.lqr or scipy's solver): only when Q, R change."""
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


@pytest.mark.A3(weight=0.5)
def test_weights_without_a_stabilising_gain_are_refused_when_set():
    r = Quadrotor_2D()
    K = r.K_lqr.copy()
    with pytest.raises(ValueError, match="no stabilising LQR gain"):
        r.Q_lqr = np.diag([0.0, 1, 1, 1, 1, 1])         # x itself unseen
    np.testing.assert_array_equal(r.Q_lqr, np.diag(Quadrotor_2D.DEFAULT_Q))   # unchanged
    np.testing.assert_array_equal(r.K_lqr, K)
    r.Q_lqr = np.diag([10.0, 10, 0, 0, 0, 0])           # semidefinite but detectable: fine
    assert np.all(np.linalg.eigvals(lqr_hover_model(r.g)[0]
                                    - lqr_hover_model(r.g)[1] @ r.K_lqr).real < 0)
