"""Metrics computed as the batch runs equal the metrics computed afterwards from its log."""
import math

import numpy as np
import pytest

from aerial_mobility.course import batch as batch_module
from aerial_mobility.course import experiments as ex
from aerial_mobility.course.batch import logged_metrics, simulate_batch

N = 40
T = 3.0

CASES = {
    # saturating rotors and a large initial angle: saturation and peak |theta| matter
    "2d-lqr-theta0": ex.q3_2d(setpoint=(1.0, 1.0), theta0=math.pi / 3, total_time=T),
    # a zero step on y: rise time and overshoot are None there
    "2d-cascaded-1-0": ex.q2_2d((1.0, 0.0), total_time=T),
    "3d-integral-time-disturbance": ex.q3_3d("setpoint", "integral", "time", total_time=T),
    "3d-spiral-yaw-ramp": ex.q2_3d("spiral", "ramp", total_time=T),
}


def injected(run, seed):
    rng = np.random.default_rng(seed)
    dim = 2 if run.vehicle == "2d" else 3
    steps = int(run.total_time / 0.01 + 1)
    v, w = rng.standard_normal((steps, N, dim)), rng.standard_normal((steps, N, dim if dim == 3 else 1))
    return lambda step: (v[step], w[step])


@pytest.mark.parametrize("case", sorted(CASES))
def test_online_metrics_equal_the_logged_computation(case, monkeypatch):
    monkeypatch.setattr(batch_module, "CHUNK", 16)             # three chunks of the batch
    run = CASES[case]
    gains = {"K_P": np.linspace(3, 8, N)} if run.controller != "lqr" else None
    blog = simulate_batch(run, N, noise=injected(run, 7), gains=gains, keep_log=True)
    online, logged = blog.metrics, logged_metrics(run, blog)
    assert len(online) == N and all(m is not None for m in online)
    for a, b in zip(online, logged):
        assert a.keys() == b.keys()
        for key in a:
            values = a[key] if isinstance(a[key], dict) else {"": a[key]}
            expected = b[key] if isinstance(b[key], dict) else {"": b[key]}
            assert values.keys() == expected.keys(), key
            for axis, value in values.items():
                if expected[axis] is None:
                    assert value is None, (key, axis)
                elif key == "rise_time":                        # the same crossing samples
                    assert value == expected[axis]
                else:
                    assert value == pytest.approx(expected[axis], rel=1e-12, abs=1e-15), (key, axis)
    if case == "2d-lqr-theta0":
        assert min(m["saturation"] for m in online) > 0
        assert min(m["peak_attitude"]["theta"] for m in online) >= math.pi / 3
    if case == "2d-cascaded-1-0":
        assert all(m["rise_time"]["y"] is None and m["rise_time"]["x"] > 0 for m in online)
    if run.vehicle == "3d":
        assert all(0 < m["peak_attitude"]["tilt"] < math.pi / 2 for m in online)


def test_diverged_copies_have_no_metrics_online_or_logged():
    run = ex.q2_2d((1.0, 1.0))
    blog = simulate_batch(run, 4, seed=0, gains={"K_Ptau": [150, 0.5, 150, 0.5],
                                                 "K_Dtau": [25, 0.0, 25, 0.0]}, keep_log=True)
    assert [m is None for m in blog.metrics] == [False, True, False, True]
    assert [m is None for m in logged_metrics(run, blog)] == [False, True, False, True]
