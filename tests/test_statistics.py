"""--seeds, --sweep and the report: statistics over seeds, run as batches."""
import json
import re

import numpy as np

from aerial_mobility import experiments as ex
from aerial_mobility import report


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
    mean = np.array(data["mean"], dtype=float)
    assert mean.shape == (3, 3) and data["axes"]["K_P"] == [2.0, 5.0, 8.0]
    # stiffer position gains track the spiral better (K_D = 4 column)
    assert mean[2, 1] < mean[1, 1] < mean[0, 1]
    i, j = np.unravel_index(np.argmin(mean), mean.shape)
    best = re.search(r"best cell: K_P = ([\d.]+), K_D = ([\d.]+): RMSE ([\d.]+) ± ", proc.stdout)
    assert best, proc.stdout
    assert float(best.group(1)) == data["axes"]["K_P"][i]
    assert float(best.group(2)) == data["axes"]["K_D"][j]
    assert abs(float(best.group(3)) - mean[i, j]) < 1e-3
    heat_maps = list((tmp_path / "figures").glob("*sweep_K_P_K_D_rmse.png"))
    assert len(heat_maps) == 1 and heat_maps[0].stat().st_size > 10_000


def test_setpoint_sweep_compares_rise_time(run, tmp_path):
    proc = run("2d.py", "2", "--no-vis", "--no-plot", "--sweep", "K_P=2:8:4", "--seeds", "2")
    assert proc.returncode == 0, proc.stderr
    assert "rise time" in proc.stdout and "K_P = 8" in proc.stdout


def test_report_has_every_question_in_order(tmp_path):
    out = report.build_report(2, tmp_path / "REPORT.md", progress=open("/dev/null", "w"))
    text = out.read_text()
    headings = re.findall(r"^## `(\S+) (\d)`", text, flags=re.M)
    assert headings == [("2d.py", "1"), ("2d.py", "2"), ("2d.py", "3"), ("2d.py", "4"),
                        ("2d.py", "5"), ("quadrotor.py", "1"), ("quadrotor.py", "2"),
                        ("quadrotor.py", "3")]
    for q in (2, 3, 4, 5):
        for r in ex.all_runs_2d(q):
            assert f"| {r.variant} |" in text
    links = re.findall(r"\]\((report/[^)]+\.png)\)", text)
    assert len(links) == 36
    assert all((tmp_path / link).exists() for link in links)
    assert "0.31243824161106704" in text                  # the 2D printout is included
