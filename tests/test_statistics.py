"""--seeds, --sweep and the report: statistics over seeds, run as batches."""
import json
import re

import numpy as np
import pytest

from aerial_mobility.course import experiments as ex


def test_seeds_give_mean_and_std(run, tmp_path):
    out = tmp_path / "s.json"
    proc = run("2d.py", "2", "--no-vis", "--no-plot", "--seeds", "8", "--json", out)
    assert proc.returncode == 0, proc.stderr
    assert "±" in proc.stdout and "8 seeds from 0" in proc.stdout
    data = json.loads(out.read_text())
    assert len(data) == 4
    for entry in data:
        assert entry["seeds"] == 8 and entry["seeds_diverged"] == 0
        assert entry["metrics_std"]["rmse"]["combined"] > 0
        rise_y = entry["metrics"]["rise_time"]["y"]
        assert (rise_y is None) if "setpoint_1_0" in entry["variant"] else rise_y > 0
    # the seed mean is close to a single run's value (noise moves it by a few percent)
    single = ex.execute(ex.q2_2d((1.0, 1.0)), seed=0).metrics["rmse"]["combined"]
    assert abs(data[0]["metrics"]["rmse"]["combined"] - single) < 0.05 * single


def test_sweep_heat_map_and_best_cell(run, tmp_path):
    out = tmp_path / "sweep.json"
    proc = run("quadrotor.py", "2", "--task", "spiral", "--no-vis", "--sweep", "K_P=2:8:3",
               "K_D=2:6:3", "--seeds", "3", "--json", out)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert len(data) == 9 and all(e["seeds"] == 3 for e in data)
    assert {"question", "variant", "params", "metrics", "metrics_std"} <= set(data[0])
    k_p = sorted({e["params"]["K_P"] for e in data})
    k_d = sorted({e["params"]["K_D"] for e in data})
    assert k_p == [2.0, 5.0, 8.0] and k_d == [2.0, 4.0, 6.0]
    mean = np.array([[next(e["metrics"]["rmse"]["combined"] for e in data
                           if e["params"]["K_P"] == p and e["params"]["K_D"] == d)
                      for d in k_d] for p in k_p])
    # stiffer position gains track the spiral better (K_D = 4 column)
    assert mean[2, 1] < mean[1, 1] < mean[0, 1]
    i, j = np.unravel_index(np.argmin(mean), mean.shape)
    best = re.search(r"best cell: K_P = ([\d.]+), K_D = ([\d.]+): RMSE ([\d.]+) ± ", proc.stdout)
    assert best, proc.stdout
    assert float(best.group(1)) == k_p[i]
    assert float(best.group(2)) == k_d[j]
    assert abs(float(best.group(3)) - mean[i, j]) < 1e-3
    heat_maps = list((tmp_path / "figures").glob("*sweep_K_P_K_D_rmse.png"))
    assert len(heat_maps) == 1 and heat_maps[0].stat().st_size > 10_000


def test_setpoint_sweep_compares_rise_time(run, tmp_path):
    proc = run("2d.py", "2", "--no-vis", "--no-plot", "--sweep", "K_P=2:8:4", "--seeds", "2")
    assert proc.returncode == 0, proc.stderr
    assert "rise time" in proc.stdout and "K_P = 8" in proc.stdout


def test_without_the_vectorised_module_the_batch_loops_over_scalar_seeds(monkeypatch):
    """The student release has no aerial_mobility.instructor.vectorized: --seeds and --sweep still work."""
    from aerial_mobility.course import batch as batch_module
    from aerial_mobility.course.batch import simulate_batch
    monkeypatch.setattr(batch_module, "vectorized", None)
    run = ex.q3_3d("setpoint", "l1", "time", total_time=2.0)
    summary = ex.execute_seeds(run, 3, seed=5)
    singles = [ex.execute(run, seed=5 + i).metrics["rmse"]["combined"] for i in range(3)]
    assert summary.metrics["rmse"]["combined"] == pytest.approx(np.mean(singles), rel=1e-12)
    assert summary.std["rmse"]["combined"] == pytest.approx(np.std(singles), rel=1e-9)
    blog = simulate_batch(ex.q2_2d((1.0, 1.0)), 3, seed=0,
                          gains={"K_Ptau": [150, 0.5, 150], "K_Dtau": [25, 0.0, 25]}, keep_log=True)
    assert list(blog.diverged_step >= 0) == [False, True, False]
    assert blog.p.shape == (629, 3, 2) and np.isnan(blog.p[-1, 1]).all()
