"""Trajectories: boundary conditions, derivatives, flatness feed-forward.

The tabulated comparisons come first in each problem (their messages name the function,
its input and the quantity that differs); the properties after them.
"""
import math

import numpy as np
import pytest

import importlib
from feedback import check_call, describe, fail, fmt, table


class _Trajectories:
    """The student's trajectories.py, imported when a test first uses it (a slip there is a
    failed test of its own problems with its message, never a collection error)."""

    def __getattr__(self, name):
        return getattr(importlib.import_module("aerial_mobility.trajectories"), name)


traj_module = _Trajectories()


@pytest.mark.A4(weight=1.5)
def test_figure8_matches_the_tabulated_values():
    """p, v, a, jerk and snap at 40 times (t = 0 and pi/2 among them), as an array of times."""
    data = table("A-4")
    ref = traj_module.Figure8().update(data["t"].copy())
    check_call("Figure8().update", dict(t=data["t"]),
               [(name, getattr(ref, name), data[name]) for name in "pvajs"])


@pytest.mark.A4(weight=0.75)
def test_figure8_at_one_time():
    data = table("A-4")
    for k in (0, 1, 7):
        ref = traj_module.Figure8().update(float(data["t"][k]))
        check_call("Figure8().update (scalar t)", dict(t=data["t"][k]),
                   [(name, getattr(ref, name), data[name][k]) for name in "pvajs"])


@pytest.mark.A5(weight=1.25)
def test_flatness_matches_the_tabulated_values():
    """40 accelerations (a quarter with the thrust pointing down), jerks and snaps."""
    data = table("A-5")
    a, j, s = data["a"], data["j"], data["s"]
    theta, omega_d, tau_d = traj_module.flatness_2d(a.copy(), j.copy(), s.copy(), 9.81)
    check_call("flatness_2d", dict(a=a, j=j, s=s, g=9.81),
               [("theta", theta, data["theta"]), ("omega_d", omega_d, data["omega_d"]),
                ("tau_d", tau_d, data["tau_d"])])
    for k in (0, 3):
        got = traj_module.flatness_2d(a[k].copy(), j[k].copy(), s[k].copy(), 9.81)
        check_call("flatness_2d (one sample)", dict(a=a[k], j=j[k], s=s[k], g=9.81),
                   [(name, value, data[name][k]) for name, value in
                    zip(("theta", "omega_d", "tau_d"), got)])


@pytest.mark.parametrize("T", [2.0, 2 * math.pi])
@pytest.mark.A5(weight=0.75)
def test_polynomial_meets_its_nine_boundary_conditions(T):
    traj = traj_module.RestToRest(T)
    names = ("p", "v", "a", "jerk", "snap")
    at_start = [float(traj.scalar(0.0, k)) for k in range(4)]       # p, v, a, jerk at 0
    at_end = [float(traj.scalar(T, k)) for k in range(5)]           # p, v, a, jerk, snap at T
    check_call(f"RestToRest({T:g}).scalar (the polynomial from rest_to_rest_coefficients)",
               dict(t=0.0), [(f"{names[k]}(0)", at_start[k], 0.0) for k in range(4)],
               atol=1e-12)
    check_call(f"RestToRest({T:g}).scalar (the polynomial from rest_to_rest_coefficients)",
               dict(t=T), [(f"{names[k]}(T)", at_end[k], [1, 0, 0, 0, 0][k]) for k in range(5)],
               atol=1e-9)
    ref = traj.update(np.linspace(0.0, T, 401))
    x = np.asarray(ref.p, dtype=float)[:, 0]
    back = np.flatnonzero(np.diff(x) < -1e-12)
    if back.size:
        fail(f"RestToRest({T:g}).update: p_x goes back between t = {T * back[0] / 400:.3f} s "
             f"and {T * (back[0] + 1) / 400:.3f} s ({fmt(x[back[0]])} -> {fmt(x[back[0] + 1])}): "
             "rest to rest without going back.")
    check_call(f"RestToRest({T:g}).update", dict(t="401 times from 0 to T"),
               [("p_x at 0 and T", x[[0, -1]], [0.0, 1.0]),
                ("p_y", np.asarray(ref.p, dtype=float)[:, 1], np.zeros(401))], atol=1e-12)


def _finite_difference(f, t, h=1e-5):
    return (f(t + h) - f(t - h)) / (2 * h)


@pytest.mark.parametrize("make, label, dim", [   # built in the test: a stub must not break collection
    pytest.param(lambda: traj_module.Figure8(), "Figure8()", 2, marks=pytest.mark.A4(weight=0.75), id="figure8"),
    pytest.param(lambda: traj_module.Spiral(), "Spiral()", 3, marks=pytest.mark.B2(weight=0.5), id="spiral"),
    # RestToRest's derivatives are given code (consistent for any coefficients): not graded
    pytest.param(lambda: traj_module.RestToRest(2.0), "RestToRest(2)", 2, marks=pytest.mark.uses("A5"), id="poly2"),
    pytest.param(lambda: traj_module.RestToRest(2 * math.pi), "RestToRest(2 pi)", 2, marks=pytest.mark.uses("A5"),
                 id="poly2pi")])
def test_each_derivative_is_the_derivative_of_the_one_before(make, label, dim):
    traj = make()
    t = np.linspace(0.1, 1.9, 37)
    names = ["p", "v", "a", "j", "s"] if traj.update(0.0).j is not None else ["p", "v", "a"]
    ref = traj.update(t)
    where = f"{label}.update with t = 37 times from 0.1 to 1.9 s"
    for name in names:
        value = np.asarray(getattr(ref, name), dtype=float)
        if value.shape != (len(t), dim):
            fail(f"{where}: {name} has shape {value.shape}, expected ({len(t)}, {dim}) "
                 "(one row per time, one column per axis).")
        if not np.all(np.isfinite(value)):
            fail(f"{where}: {name} is not finite ({fmt(value)}).")
    if np.ptp(np.asarray(ref.p, dtype=float), axis=0).max() <= 0.05:
        fail(f"{where}: p does not move ({fmt(ref.p)}).")
    for lower, higher in zip(names, names[1:]):
        fd = _finite_difference(lambda x, name=lower: getattr(traj.update(x), name), t)
        check_call(f"{label}.update", dict(t="37 times from 0.1 to 1.9 s"),
                   [(f"{higher} (expected: the time derivative of {lower}, by central "
                     "differences)", getattr(ref, higher), fd)], rtol=0.0, atol=1e-4)


@pytest.mark.A5(weight=0.25)
def test_flatness_at_hover_and_in_a_steady_turn():
    got = traj_module.flatness_2d(np.zeros(2), np.zeros(2), np.zeros(2), 9.81)
    check_call("flatness_2d (hover)", dict(a=np.zeros(2), j=np.zeros(2), s=np.zeros(2), g=9.81),
               [(name, value, 0.0) for name, value in zip(("theta", "omega_d", "tau_d"), got)],
               atol=0.0)
    # a pure sideways acceleration a tilts the thrust: theta = -atan2(a_x, g)
    theta, _, _ = traj_module.flatness_2d(np.array([9.81, 0.0]), np.zeros(2), np.zeros(2), 9.81)
    check_call("flatness_2d (a sideways acceleration)", dict(a=[9.81, 0.0], j=np.zeros(2),
                                                           s=np.zeros(2), g=9.81),
               [("theta (= -atan2(a_x, a_y + g))", theta, -math.pi / 4)], rtol=1e-9)


@pytest.mark.uses("A5")
def test_flatness_is_consistent_with_the_angle_it_implies():
    """omega_d and tau_d are the first and second derivative of the flat theta(t) (not
    graded: a function that returns a's, j's and s's x components is consistent too)."""
    traj, g = traj_module.RestToRest(2.0), 9.81
    t = np.linspace(0.2, 1.8, 33)
    theta_of = lambda x: traj_module.flatness_2d(traj.update(x).a, traj.update(x).j, traj.update(x).s, g)[0]
    omega_of = lambda x: traj_module.flatness_2d(traj.update(x).a, traj.update(x).j, traj.update(x).s, g)[1]
    theta, omega_d, tau_d = (np.asarray(x, dtype=float) for x in
                             traj_module.flatness_2d(traj.update(t).a, traj.update(t).j, traj.update(t).s, g))
    assert all(np.all(np.isfinite(x)) for x in (theta, omega_d, tau_d)), "not finite"
    assert np.ptp(theta) > 0.01, "the flat attitude does not move along the polynomial"
    np.testing.assert_allclose(_finite_difference(theta_of, t), omega_d, atol=1e-5)
    np.testing.assert_allclose(_finite_difference(omega_of, t), tau_d, atol=1e-4)


@pytest.mark.uses("A1", "A2", "A5")
def test_flatness_feedforward_halves_the_rmse_of_the_two_second_run():
    """A-5 flown with your model and controller (not graded): with noise on and a fixed
    seed, feed-forward cuts the RMSE at least two-fold."""
    from aerial_mobility.course import experiments as ex
    flat = ex.execute(ex.q5_2d("poly", "flat", 2.0), seed=3)
    zero = ex.execute(ex.q5_2d("poly", "zero", 2.0), seed=3)
    rmse_flat, rmse_zero = flat.metrics["rmse"]["combined"], zero.metrics["rmse"]["combined"]
    assert rmse_flat * 2 <= rmse_zero, (rmse_flat, rmse_zero)


def test_setpoint_and_naive_references():
    ref = traj_module.NaiveLine(2.0).update(np.array([0.0, 1.0]))
    np.testing.assert_allclose(ref.p, [[0, 0], [0.5, 0]])
    np.testing.assert_allclose(ref.v, [[0.5, 0], [0.5, 0]])
    ref = traj_module.Setpoint([1.0, 0.0]).update(np.arange(3.0))
    assert ref.p.shape == (3, 2) and np.all(ref.v == 0)
