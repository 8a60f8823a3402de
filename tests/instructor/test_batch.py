"""The batch simulator equals N scalar runs (same injected noise) for every controller."""
import math

import numpy as np
import pytest

from aerial_mobility.course import experiments as ex
from aerial_mobility.course.batch import batch_metrics, make_batch, simulate_batch
from aerial_mobility.course.simulation import CONTROLLERS, simulate

N = 64
STEPS = 250


class InjectedNoise:
    """Stands in for a scalar vehicle's Generator: hands out copy i's pre-drawn normals."""

    def __init__(self, v_draws, w_draws, i):
        self.v, self.w, self.i = v_draws, w_draws, i
        self.calls = 0

    def standard_normal(self, size=None):
        step, second = divmod(self.calls, 2)
        self.calls += 1
        source = self.w if second else self.v
        value = source[step, self.i]
        return float(value[0]) if size is None else value[:size].copy()


def random_gains(rng, n):
    return {"K_P": rng.uniform(2, 8, n), "K_D": rng.uniform(2, 6, n),
            "K_Ptau": rng.uniform(80, 160, n), "K_Dtau": rng.uniform(20, 30, n)}


def scalar_states(run, gains, v_draws, w_draws, i, extra=None):
    robot = ex.make_robot(run, seed=0)
    for name, values in gains.items():
        setattr(robot, name, values[i])
    for name, values in (extra or {}).items():
        setattr(robot, name, values[i])
    robot.rng = InjectedNoise(v_draws, w_draws, i)
    log = simulate(robot, CONTROLLERS[run.vehicle, run.controller], run.trajectory,
                   run.total_time, ex.DISTURBANCES[run.disturbance])
    return robot, log


CASES = {
    "2d-cascaded": ex.q4_2d(total_time=(STEPS - 1) * 0.01),
    "2d-cascaded-flatness": ex.q5_2d("poly", "flat", total_time=(STEPS - 1) * 0.01),
    "2d-lqr": ex.q3_2d(setpoint=(1.0, 0.5), total_time=(STEPS - 1) * 0.01),
    "3d-cascaded": ex.q2_3d("spiral", "ramp", total_time=(STEPS - 1) * 0.01),
    "3d-integral": ex.q3_3d("setpoint", "integral", "time", total_time=(STEPS - 1) * 0.01),
    "3d-l1": ex.q3_3d("spiral", "l1", "time", total_time=(STEPS - 1) * 0.01),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_batch_equals_scalar_runs(case):
    run = CASES[case]
    rng = np.random.default_rng(42)
    dim = 2 if run.vehicle == "2d" else 3
    v_draws = rng.standard_normal((STEPS, N, dim))
    w_draws = rng.standard_normal((STEPS, N, 1 if dim == 2 else 3))
    extra = {}
    if run.controller == "lqr":
        gains = {}
        Qs = [np.diag([rng.uniform(1, 20), rng.uniform(1, 20), 1, 1, rng.uniform(0.5, 2), 0.1])
              for _ in range(N)]
        extra["Q_lqr"] = Qs
    else:
        gains = random_gains(rng, N)
    if run.controller == "integral":
        gains["K_I"] = rng.uniform(0.5, 5, N)
    batch = make_batch(run, N, noise=lambda step: (v_draws[step], w_draws[step]), gains=gains)
    if run.controller == "l1":
        extra = {"A_s": -rng.uniform(0.2, 3, N), "lpf_alpha": rng.uniform(0, 0.9, N)}
        batch.set_l1(extra["A_s"], extra["lpf_alpha"])
    if run.controller == "lqr":
        batch.set_lqr(Qs, run.settings["R_lqr"])
    blog = simulate_batch(run, N, batch=batch, keep_log=True)
    assert np.all(blog.diverged_step < 0)
    for i in range(N):
        robot, log = scalar_states(run, gains, v_draws, w_draws, i, extra)
        np.testing.assert_allclose(blog.p[:, i], log.p, rtol=0, atol=1e-10)
        np.testing.assert_allclose(blog.u[:, i], log.u, rtol=0, atol=1e-10)
        np.testing.assert_allclose(batch.p[i], robot.p, rtol=0, atol=1e-10)
        np.testing.assert_allclose(batch.v[i], robot.v, rtol=0, atol=1e-10)
        np.testing.assert_allclose(batch.omega[i], robot.omega, rtol=0, atol=1e-10)
        if run.vehicle == "2d":
            assert batch.theta[i] == pytest.approx(robot.theta, abs=1e-10)
        else:
            np.testing.assert_allclose(batch.q[i], robot.q, rtol=0, atol=1e-10)
            np.testing.assert_allclose(batch.R[i], robot.R, rtol=0, atol=1e-10)
            np.testing.assert_allclose(batch.d_hat[i], robot.d_hat, rtol=0, atol=1e-10)
            np.testing.assert_allclose(batch.v_hat[i], robot.v_hat, rtol=0, atol=1e-10)


def test_batch_statistics_match_scalar_statistics():
    """Different noise streams, same distribution: seed means agree within their spread."""
    run = ex.q2_2d((1.0, 1.0))
    batch = [m["rmse"]["combined"] for m in batch_metrics(run, simulate_batch(run, 40, seed=1))]
    scalar = [ex.execute(run, seed=s).metrics["rmse"]["combined"] for s in range(40)]
    spread = math.hypot(np.std(batch), np.std(scalar)) / math.sqrt(40)
    assert abs(np.mean(batch) - np.mean(scalar)) < 4 * spread + 1e-4


def test_batch_marks_diverged_copies_and_keeps_the_others():
    run = ex.q2_2d((1.0, 1.0))
    blog = simulate_batch(run, 4, seed=0, gains={"K_Ptau": [150, 0.5, 150, 0.5],
                                                 "K_Dtau": [25, 0.0, 25, 0.0]})
    assert list(blog.diverged_step >= 0) == [False, True, False, True]
    m = batch_metrics(run, blog)
    assert m[1] is None and m[0]["rmse"]["combined"] > 0
