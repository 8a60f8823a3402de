"""Benchmark: the scalar step and the batch simulator, measured side by side in one run.

    python benchmarks/bench_step.py            # full sizes (N = 10000)
    python benchmarks/bench_step.py --quick    # smaller, for a smoke check

Reports the median microseconds of one scalar step (one ``cascaded_control``
plus one ``dynamics``) for both vehicles, the batch throughput in
vehicle-steps per second, and the batch / scalar-loop ratio.
"""
import argparse
import statistics
import time

import numpy as np

from aerial_mobility import Quadrotor, Quadrotor_2D
from aerial_mobility.instructor.vectorized import Quadrotor2DBatch, QuadrotorBatch


def scalar_step_median(robot, step, n_steps):
    """Median wall time (s) of one step over a run of ``n_steps`` steps."""
    robot.reset(seed=0)
    times = []
    for _ in range(n_steps):
        t0 = time.perf_counter()
        step(robot)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def batch_step_time(batch, step, n_steps):
    """Mean wall time (s) of one batch step over ``n_steps`` steps."""
    t0 = time.perf_counter()
    for _ in range(n_steps):
        step(batch)
    return (time.perf_counter() - t0) / n_steps


def interleaved(scalar, batch, step, steps, batch_steps, repeats):
    """Scalar and batch measured in alternation; the least-disturbed block of each.

    This machine is a shared VM whose speed drifts by tens of percent between
    seconds, so both sides are measured repeatedly in turn and the best of each
    is kept (the ratio compares like with like).
    """
    step(batch)                                        # warm-up
    best_scalar, best_batch = float("inf"), float("inf")
    for _ in range(repeats):
        best_scalar = min(best_scalar, scalar_step_median(scalar, step, steps))
        best_batch = min(best_batch, batch_step_time(batch, step, batch_steps))
    return best_scalar, batch.n / best_batch


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes")
    parser.add_argument("-n", type=int, default=10000, help="batch size (default 10000)")
    args = parser.parse_args()
    n = 2000 if args.quick else args.n
    steps, repeats = (200, 3) if args.quick else (943, 5)

    p3, z3 = np.array([1.0, 1.0, 1.0]), np.zeros(3)
    p2, z2 = np.array([1.0, 1.0]), np.zeros(2)
    step3 = lambda r: r.dynamics(r.cascaded_control(p3, z3, z3, 0.0))
    step2 = lambda r: r.dynamics(r.cascaded_control(p2, z2, z2))

    rows = []
    for name, scalar, batch, step in (
            ("3D", Quadrotor(), QuadrotorBatch(n, seed=0), step3),
            ("2D", Quadrotor_2D(), Quadrotor2DBatch(n, seed=0), step2)):
        median, rate = interleaved(scalar, batch, step, steps, 50, repeats)
        rows.append((name, median, rate))
    for name, median, _ in rows:
        print(f"scalar step, {name} cascaded_control + dynamics: median {median * 1e6:6.1f} us")
    for name, median, rate in rows:
        print(f"batch {name} cascaded, N = {n}: {rate / 1e6:5.2f} M vehicle-steps/s = "
              f"{rate * median:4.0f}x the scalar loop ({1 / median / 1e3:.1f} k steps/s)")


if __name__ == "__main__":
    main()
