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


def test_hover_with_noise_off_stays_at_hover():
    r = quiet(Quadrotor_2D())
    for _ in range(500):
        r.dynamics(r.u)
    np.testing.assert_allclose(r.p, 0, atol=1e-12)
    np.testing.assert_allclose(r.v, 0, atol=1e-12)
    assert abs(r.theta) < 1e-12 and abs(r.omega) < 1e-12
    # and the hover controllers keep it there
    for control in (lambda: r.cascaded_control(np.zeros(2), np.zeros(2), np.zeros(2)),
                    lambda: r.linear_control(np.zeros(2))):
        for _ in range(200):
            r.dynamics(control())
        np.testing.assert_allclose(r.p, 0, atol=1e-10)


def test_dynamics_clips_and_stores_u():
    r = quiet(Quadrotor_2D())
    r.dynamics([-1.0, 10.0])
    np.testing.assert_array_equal(r.u, [0.0, r.umax])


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


def test_lqr_gain_equals_an_independent_riccati_solution():
    r = Quadrotor_2D()
    r.Q_lqr = np.diag([3.0, 5.0, 1.0, 2.0, 0.5, 0.2])
    r.R_lqr = np.diag([0.7, 0.01])
    # independent construction of the hover model, straight from the assignment
    g = 9.81
    A = np.zeros((6, 6))
    A[0, 2] = A[1, 3] = A[4, 5] = 1
    A[2, 4] = -g
    B = np.zeros((6, 2))
    B[3, 0] = B[5, 1] = 1
    P = scipy.linalg.solve_continuous_are(A, B, r.Q_lqr, r.R_lqr)
    K = np.linalg.solve(r.R_lqr, B.T @ P)
    np.testing.assert_allclose(r.K_lqr, K, rtol=1e-8, atol=1e-10)
    np.testing.assert_array_equal(lqr_hover_model(g)[0], A)


def test_lqr_gain_is_computed_once_per_weights(monkeypatch):
    import control
    calls = []
    real = control.lqr
    monkeypatch.setattr(control, "lqr", lambda *a: calls.append(1) or real(*a))
    r = quiet(Quadrotor_2D())
    for _ in range(100):
        r.dynamics(r.linear_control(np.ones(2)))
    assert len(calls) == 1
    r.R_lqr = [2.0, 0.01]
    r.dynamics(r.linear_control(np.ones(2)))
    r.dynamics(r.linear_control(np.ones(2)))
    assert len(calls) == 2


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


def test_undetectable_Q_is_reported_when_the_gain_is_needed():
    r = Quadrotor_2D()
    r.Q_lqr = np.diag([0.0, 1, 1, 1, 1, 1])             # x itself unseen: no stabilising gain
    with pytest.raises(ValueError, match="no stabilising LQR gain"):
        r.linear_control(np.ones(2))
