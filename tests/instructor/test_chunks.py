"""Chunked batches on worker processes: the numbers do not depend on the number of workers."""
import numpy as np

from aerial_mobility.course import batch as batch_module
from aerial_mobility.course import experiments as ex
from aerial_mobility.course.batch import make_batch, simulate_batch


def test_results_are_identical_whatever_the_number_of_workers(monkeypatch):
    monkeypatch.setattr(batch_module, "CHUNK", 16)
    run = ex.q3_3d("setpoint", "l1", "time", total_time=1.5)
    gains = {"K_P": np.linspace(2, 9, 50)}
    batches = [make_batch(run, 50, seed=3, gains=gains) for _ in range(3)]
    results = [simulate_batch(run, 50, batch=b, workers=w) for b, w in zip(batches, (1, 2, 3))]
    for other, batch in zip(results[1:], batches[1:]):
        assert other.metrics == results[0].metrics               # exactly, every copy
        assert np.array_equal(other.diverged_step, results[0].diverged_step)
        assert np.array_equal(batch.p, batches[0].p)             # the final states come back
        assert np.array_equal(batch.d_hat, batches[0].d_hat)
    assert batches[0].p.min() > 0.4                              # they did fly towards [1, 1, 1]


def test_each_chunk_draws_its_own_noise_from_the_seed(monkeypatch):
    monkeypatch.setattr(batch_module, "CHUNK", 16)
    run = ex.q2_2d((1.0, 1.0), total_time=1.0)
    batch = make_batch(run, 40, seed=5)
    assert [v.n for v in batch.vehicles] == [13, 13, 14]          # equal lengths, at most 16
    rmse = [m["rmse"]["combined"] for m in simulate_batch(run, 40, batch=batch).metrics]
    again = [m["rmse"]["combined"] for m in simulate_batch(run, 40, seed=5).metrics]
    other = [m["rmse"]["combined"] for m in simulate_batch(run, 40, seed=6).metrics]
    assert rmse == again and rmse != other
    assert len(set(rmse)) == 40                                  # no two copies share noise
