"""Metrics on hand-made signals whose answers are known in closed form."""
import math

import control
import numpy as np
import pytest

from aerial_mobility import metrics

DT = 0.001
T = np.arange(0, 10, DT)


def test_rise_time_of_a_first_order_step_is_tau_ln_9():
    tau = 0.5
    y = 2.0 * (1 - np.exp(-T / tau))                     # step of height 2
    assert metrics.rise_time(T, y, 2.0) == pytest.approx(tau * math.log(9), abs=2 * DT)
    # same sampled definition as python-control
    assert metrics.rise_time(T, y, 2.0) == pytest.approx(
        control.step_info(y, T, yfinal=2.0)["RiseTime"], abs=1e-12)


def test_rise_time_relative_to_the_start_and_for_a_negative_step():
    y = 3.0 - 2.0 * (1 - np.exp(-T))                     # from 3 down to 1
    assert metrics.rise_time(T, y, 1.0) == pytest.approx(math.log(9), abs=2 * DT)
    # it never passes the target: no overshoot (0, as control.step_info), never negative
    assert metrics.overshoot_pct(y, 1.0) == 0.0
    assert metrics.overshoot_pct(y + 0.1 * np.exp(-(T - 4) ** 2), 1.0) == 0.0   # a bump, still above
    rising = 1 - np.exp(-T)                              # overdamped, never reaches 1
    assert metrics.overshoot_pct(rising, 1.0) == 0.0 == control.step_info(
        rising, T, yfinal=1.0)["Overshoot"]


def test_overshoot_of_a_second_order_step():
    zeta, wn = 0.3, 4.0
    sys = control.tf([wn**2], [1, 2 * zeta * wn, wn**2])
    _, y = control.step_response(sys, T)
    expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))   # 37.23 %
    assert metrics.overshoot_pct(y, 1.0) == pytest.approx(expected, abs=0.01)
    assert metrics.overshoot_pct(y, 1.0) == pytest.approx(
        control.step_info(y, T, yfinal=1.0)["Overshoot"], abs=1e-9)


def test_zero_step_and_unreached_step_give_none():
    y = np.zeros_like(T)
    assert metrics.rise_time(T, y, 0.0) is None
    assert metrics.overshoot_pct(y, 0.0) is None
    assert metrics.rise_time(T, 0.5 * np.ones_like(T) * (T > 1), 1.0) is None  # never 90 %
    assert metrics.overshoot_pct(0.5 * (T > 1), 1.0) == 0.0                # never reached


def test_energy_rmse_and_saturation():
    u = np.tile([0.3, 0.4], (10, 1))
    assert metrics.control_energy(u) == pytest.approx(0.25)
    p = np.zeros((4, 2))
    p_d = np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 2.0], [-1.0, 2.0]])
    per_axis, combined = metrics.rmse(p, p_d)
    np.testing.assert_allclose(per_axis, [1.0, math.sqrt(2)])
    assert combined == pytest.approx(math.sqrt(3))
    cmd = np.array([[0.1, 0.2], [0.5, 0.2], [0.1, -0.1], [0.1, 0.2]])
    applied = np.clip(cmd, 0.0, 0.3)
    assert metrics.saturation_fraction(cmd, applied) == pytest.approx(0.5)


def test_run_metrics_marks_zero_step_axes():
    t = np.arange(0, 3, 0.01)
    x = 1 - np.exp(-2 * t)
    p = np.column_stack([x, 0 * t])
    m = metrics.run_metrics(t, p, np.tile([1.0, 0.0], (len(t), 1)), np.ones((len(t), 2)),
                            ("x", "y"), step_target=np.array([1.0, 0.0]))
    assert m["rise_time"]["y"] is None and m["overshoot_pct"]["y"] is None
    assert m["rise_time"]["x"] == pytest.approx(math.log(9) / 2, abs=0.011)
    assert m["energy"] == pytest.approx(2.0)
    assert set(m["rmse"]) == {"x", "y", "combined"}


def test_peak_attitude_2d_and_the_tilt_of_known_rotations():
    theta = np.array([0.1, -0.7, 0.3])
    omega = np.array([-2.0, 1.5, 0.0])
    assert metrics.peak_attitude(theta, omega) == {"theta": 0.7, "omega": 2.0}
    half = lambda angle: (math.cos(angle / 2), math.sin(angle / 2))
    c, s = half(0.4)
    assert metrics.tilt_angle([c, s, 0.0, 0.0]) == pytest.approx(0.4, abs=1e-15)    # roll
    c, s = half(1.2)
    assert metrics.tilt_angle([c, 0.0, 0.0, s]) == 0.0                              # yaw only
    c, s = half(0.7)
    r = s / math.sqrt(2)
    assert metrics.tilt_angle([c, r, r, 0.0]) == pytest.approx(0.7, abs=1e-15)
    # yaw 1.0 then pitch 0.5 (q = q_z (x) q_y): the tilt is the pitch
    (cz, sz), (cy, sy) = half(1.0), half(0.5)
    q = [cz * cy, -sz * sy, cz * sy, sz * cy]
    assert metrics.tilt_angle(q) == pytest.approx(0.5, abs=1e-15)
    # small angles keep their precision (arccos(R22) would not)
    c, s = half(1e-9)
    assert metrics.tilt_angle([c, s, 0.0, 0.0]) == pytest.approx(1e-9, rel=1e-12)
    qs = np.array([[1.0, 0.0, 0.0, 0.0], [c, s, 0.0, 0.0], q])
    assert metrics.peak_attitude(quaternion=qs)["tilt"] == pytest.approx(0.5, abs=1e-15)
