"""Benchmark: today's batch step against the new one, 1 and 2 workers, side by side in one run.

    python benchmarks/bench_batch.py            # N = 10 000 and 100 000
    python benchmarks/bench_batch.py --quick    # small, for a smoke check

The step is one 3D ``cascaded_control`` (setpoint [1, 1, 1], yaw 0.5 rad) plus one
``dynamics`` with noise, for N copies:

- **today**: :mod:`reference_batch`, the frozen copy of the step before issue 14 (state as
  (N, k) arrays, one array of N copies);
- **new, 1 worker / 2 workers**: :mod:`aerial_mobility.instructor.vectorized` in chunks of
  at most ``batch.CHUNK`` copies (``batch.chunk_bounds``) stepped by
  :func:`aerial_mobility.course.batch.run_parallel` in this process (1 worker) or two worker
  processes (start-up and the chunks' round trip included).

This machine is a shared VM whose speed drifts between seconds, so the variants are measured
in turn, several rounds, and the best round of each is kept (the ratios compare like with
like). It also checks that both steps give the same states on the same injected noise.
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import reference_batch  # noqa: E402  (today's step, frozen)

from aerial_mobility.course import batch as batch_module  # noqa: E402
from aerial_mobility.instructor import vectorized  # noqa: E402

P_D, ZERO, YAW = np.array([1.0, 1.0, 1.0]), np.zeros(3), 0.5


def step(vehicle):
    vehicle.dynamics(vehicle.cascaded_control(P_D, ZERO, ZERO, YAW))


def chunks_of(n, chunk, seed=0, noise=None):
    bounds = batch_module.chunk_bounds(n, chunk)
    make = lambda lo, hi: vectorized.QuadrotorBatch(
        hi - lo, seed, None if noise is None else (lambda k: tuple(x[lo:hi] for x in noise(k))))
    return [make(lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:])]


def time_reference(n, steps):
    vehicle = reference_batch.QuadrotorBatch(n, seed=0)
    step(vehicle)                                        # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        step(vehicle)
    return n * steps / (time.perf_counter() - t0)


def _steps(vehicle, steps):
    """A worker's job: one chunk through ``steps`` steps."""
    for _ in range(steps):
        step(vehicle)


def time_chunks(n, steps, workers, chunk):
    """Throughput of the chunks of N copies stepped by ``batch.run_parallel`` (wall time,
    including the worker processes' start and the chunks' round trip)."""
    vehicles = chunks_of(n, chunk)
    for vehicle in vehicles:
        step(vehicle)                                    # warm-up
    t0 = time.perf_counter()
    batch_module.run_parallel(_steps, [(v, steps) for v in vehicles], workers)
    return n * steps / (time.perf_counter() - t0)


def agreement(n=300, steps=200):
    """Max |difference| of p, q, omega between today's step and the new one (same noise)."""
    rng = np.random.default_rng(1)
    draws = rng.standard_normal((steps, 2, n, 3))
    noise = lambda k: (draws[k, 0], draws[k, 1])
    old = reference_batch.QuadrotorBatch(n, noise=noise)
    new = chunks_of(n, 128, noise=noise)
    for _ in range(steps):
        step(old)
        for vehicle in new:
            step(vehicle)
    cat = lambda name: np.concatenate([getattr(v, name) for v in new])
    return max(np.abs(old.p - cat("p")).max(), np.abs(old.q - cat("q")).max(),
               np.abs(old.omega - cat("omega")).max())


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, one round")
    parser.add_argument("--chunk", type=int, default=batch_module.CHUNK,
                        help=f"copies per chunk (default {batch_module.CHUNK})")
    parser.add_argument("--rounds", type=int, default=3, help="measurement rounds (3)")
    args = parser.parse_args()
    sizes = (2000,) if args.quick else (10_000, 100_000)
    rounds = 1 if args.quick else args.rounds
    work = 200_000 if args.quick else 5_000_000              # vehicle-steps per measurement
    print(f"3D cascaded step + dynamics, chunks of at most {args.chunk}, best of {rounds} rounds, "
          f"M vehicle-steps/s (x today's)")
    print(f"same injected noise, today's step vs the new: max |difference| {agreement():.1e}")
    print(f"{'N':>8}  {'today (1 core)':>15}  {'new, 1 worker':>15}  {'new, 2 workers':>15}")
    for n in sizes:
        steps = max(200, work // n)              # the same run length for both sizes
        best = {"today": 0.0, 1: 0.0, 2: 0.0}
        for _ in range(rounds):
            best["today"] = max(best["today"], time_reference(n, steps))
            for workers in (1, 2):
                best[workers] = max(best[workers], time_chunks(n, steps, workers, args.chunk))
        cells = [f"{best['today'] / 1e6:6.2f}".rjust(15)]
        cells += [f"{best[w] / 1e6:6.2f} ({best[w] / best['today']:.1f}x)".rjust(15)
                  for w in (1, 2)]
        print(f"{n:>8}  " + "  ".join(cells))


if __name__ == "__main__":
    main()
