"""Trajectories: boundary conditions, derivatives, flatness feed-forward."""
import math

import numpy as np
import pytest

from aerial_mobility.course import experiments as ex
from aerial_mobility.trajectories import (Figure8, NaiveLine, RestToRest, Setpoint, Spiral,
                                          flatness_2d)


@pytest.mark.parametrize("T", [2.0, 2 * math.pi])
@pytest.mark.A5(weight=0.5)
def test_polynomial_meets_its_nine_boundary_conditions(T):
    traj = RestToRest(T)
    at_start = [float(traj.scalar(0.0, k)) for k in range(4)]       # p, v, a, jerk at 0
    at_end = [float(traj.scalar(T, k)) for k in range(5)]           # p, v, a, jerk, snap at T
    np.testing.assert_allclose(at_start, [0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(at_end, [1, 0, 0, 0, 0], atol=1e-9)
    ref = traj.update(np.linspace(0.0, T, 401))
    assert np.all(np.diff(ref.p[:, 0]) >= -1e-12)         # rest to rest without going back
    np.testing.assert_allclose(ref.p[[0, -1], 0], [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(ref.p[:, 1], 0.0)


def _finite_difference(f, t, h=1e-5):
    return (f(t + h) - f(t - h)) / (2 * h)


@pytest.mark.parametrize("make", [   # built in the test: a stub must not break collection
    pytest.param(Figure8, marks=pytest.mark.A4(weight=1), id="figure8"),
    pytest.param(Spiral, marks=pytest.mark.B2(weight=0.5), id="spiral"),
    pytest.param(lambda: RestToRest(2.0), marks=pytest.mark.A5(weight=0.25), id="poly2"),
    pytest.param(lambda: RestToRest(2 * math.pi), marks=pytest.mark.A5(weight=0.25), id="poly2pi")])
def test_each_derivative_is_the_derivative_of_the_one_before(make):
    traj = make()
    t = np.linspace(0.1, 1.9, 37)
    names = ["p", "v", "a", "j", "s"] if traj.update(0.0).j is not None else ["p", "v", "a"]
    for lower, higher in zip(names, names[1:]):
        fd = _finite_difference(lambda x, name=lower: getattr(traj.update(x), name), t)
        np.testing.assert_allclose(fd, getattr(traj.update(t), higher), atol=1e-4,
                                   err_msg=f"d{lower}/dt")


@pytest.mark.A4(weight=1)
def test_figure8_positions():
    ref = Figure8().update(np.array([0.0, math.pi / 2]))
    np.testing.assert_allclose(ref.p, [[0.0, 0.5 * math.cos(math.pi / 2)],
                                       [1.0, 0.5 * math.cos(3 * math.pi / 2)]], atol=1e-15)
    np.testing.assert_allclose(ref.v[0], [1.0, -1.0], atol=1e-15)


@pytest.mark.B2(weight=0.5)
def test_spiral_positions():
    ref = Spiral().update(math.pi / 4)
    np.testing.assert_allclose(ref.p, [1.0, -1.0, math.pi / 8], atol=1e-15)
    np.testing.assert_allclose(ref.v, [0.0, -2.0, 0.5], atol=1e-15)


def test_setpoint_and_naive_references():
    ref = NaiveLine(2.0).update(np.array([0.0, 1.0]))
    np.testing.assert_allclose(ref.p, [[0, 0], [0.5, 0]])
    np.testing.assert_allclose(ref.v, [[0.5, 0], [0.5, 0]])
    ref = Setpoint([1.0, 0.0]).update(np.arange(3.0))
    assert ref.p.shape == (3, 2) and np.all(ref.v == 0)


@pytest.mark.A5(weight=0.5)
def test_flatness_at_hover_and_in_a_steady_turn():
    theta, omega_d, tau_d = flatness_2d(np.zeros(2), np.zeros(2), np.zeros(2), 9.81)
    assert theta == 0 and omega_d == 0 and tau_d == 0
    # a pure sideways acceleration a tilts the thrust: theta = -atan2(a_x, g)
    theta, _, _ = flatness_2d(np.array([9.81, 0.0]), np.zeros(2), np.zeros(2), 9.81)
    assert theta == pytest.approx(-math.pi / 4)


@pytest.mark.A5(weight=0.5)
def test_flatness_is_consistent_with_the_angle_it_implies():
    """omega_d and tau_d are the first and second derivative of the flat theta(t)."""
    traj, g = RestToRest(2.0), 9.81
    t = np.linspace(0.2, 1.8, 33)
    theta_of = lambda x: flatness_2d(traj.update(x).a, traj.update(x).j, traj.update(x).s, g)[0]
    omega_of = lambda x: flatness_2d(traj.update(x).a, traj.update(x).j, traj.update(x).s, g)[1]
    _, omega_d, tau_d = flatness_2d(traj.update(t).a, traj.update(t).j, traj.update(t).s, g)
    np.testing.assert_allclose(_finite_difference(theta_of, t), omega_d, atol=1e-5)
    np.testing.assert_allclose(_finite_difference(omega_of, t), tau_d, atol=1e-4)


@pytest.mark.A5(weight=0.25)
def test_flatness_feedforward_halves_the_rmse_of_the_two_second_run():
    """A-5: with noise on and a fixed seed, feed-forward cuts the RMSE at least two-fold."""
    flat = ex.execute(ex.q5_2d("poly", "flat", 2.0), seed=3)
    zero = ex.execute(ex.q5_2d("poly", "zero", 2.0), seed=3)
    rmse_flat, rmse_zero = flat.metrics["rmse"]["combined"], zero.metrics["rmse"]["combined"]
    assert rmse_flat * 2 <= rmse_zero, (rmse_flat, rmse_zero)
