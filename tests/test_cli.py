"""Each question end to end, as a student or the CI runs it."""
import json

import pytest

EXPECTED_RUNS = {("2d.py", 2): 4, ("2d.py", 3): 8, ("2d.py", 4): 3, ("2d.py", 5): 6,
                 ("quadrotor.py", 2): 6, ("quadrotor.py", 3): 10}


def check_json(path, script, question, n_runs):
    data = json.loads(path.read_text())
    assert isinstance(data, list) and len(data) == n_runs
    axes = ["x", "y"] if script == "2d.py" else ["x", "y", "z"]
    for entry in data:
        assert {"question", "variant", "params", "metrics"} <= set(entry)
        assert entry["question"] == question
        m = entry["metrics"]
        assert set(m["rise_time"]) == set(axes) and set(m["overshoot_pct"]) == set(axes)
        assert set(m["rmse"]) == set(axes) | {"combined"}
        assert isinstance(m["energy"], float) and m["energy"] > 0
        assert 0 < m["rmse"]["combined"] < 1.5
    return data


# each question end to end flies several problems' functions together: not graded (a slip
# in one problem must not cost points in another); skipped until those problems are done
NEEDS = {("2d.py", 2): ("A1", "A2"), ("2d.py", 3): ("A1", "A2", "A3"),
         ("2d.py", 4): ("A1", "A2", "A4", "A5"), ("2d.py", 5): ("A1", "A2", "A5"),
         ("quadrotor.py", 2): ("B1", "B2"), ("quadrotor.py", 3): ("B1", "B2", "B3")}


@pytest.mark.parametrize("script, question", [
    pytest.param(*key, marks=pytest.mark.uses(*NEEDS[key]), id=f"{key[0]}-{key[1]}")
    for key in sorted(EXPECTED_RUNS)])
def test_question_runs_end_to_end(run, tmp_path, script, question):
    out = tmp_path / "runs.json"
    proc = run(script, question, "--no-vis", "--no-plot", "--json", out)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    data = check_json(out, script, question, EXPECTED_RUNS[script, question])
    for entry in data:                                    # every run is a row of the table
        assert entry["variant"] in proc.stdout


def test_same_seed_prints_the_same_and_another_seed_differs(run):
    a = run("2d.py", "2", "--no-vis", "--no-plot", "--setpoint", "1", "0.5")
    b = run("2d.py", "2", "--no-vis", "--no-plot", "--setpoint", "1", "0.5")
    c = run("2d.py", "2", "--no-vis", "--no-plot", "--setpoint", "1", "0.5", "--seed", "5")
    assert a.returncode == b.returncode == c.returncode == 0
    assert a.stdout == b.stdout
    assert a.stdout.split("\n", 1)[1] != c.stdout.split("\n", 1)[1]


def test_zero_step_axis_shows_a_dash_and_null(run, tmp_path):
    out = tmp_path / "r.json"
    proc = run("2d.py", "2", "--no-vis", "--no-plot", "--setpoint", "1", "0", "--json", out)
    assert proc.returncode == 0
    [entry] = json.loads(out.read_text())
    assert entry["metrics"]["rise_time"]["y"] is None
    assert entry["metrics"]["overshoot_pct"]["y"] is None
    assert entry["metrics"]["rise_time"]["x"] > 0
    assert "—" in proc.stdout


def test_variant_options_select_one_run(run, tmp_path):
    out = tmp_path / "r.json"
    proc = run("quadrotor.py", "3", "--no-vis", "--no-plot", "--task", "spiral", "--controller",
               "l1", "--disturbance", "time", "--As", "-2", "--lpf-alpha", "0.5", "--json", out)
    assert proc.returncode == 0, proc.stderr
    [entry] = json.loads(out.read_text())
    assert entry["params"]["A_s"] == -2 and entry["params"]["lpf_alpha"] == 0.5
    assert entry["params"]["controller"] == "l1"


def test_figures_are_saved_with_question_and_variant_names(run, tmp_path):
    proc = run("2d.py", "4", "--no-vis", "--format", "png", "pdf", "--dpi", "100")
    assert proc.returncode == 0, proc.stderr
    names = sorted(p.name for p in (tmp_path / "figures").glob("*.png"))
    assert names == ["2d_q4_compare.png", "2d_q4_figure8_full.png",
                     "2d_q4_figure8_without_a_d.png", "2d_q4_figure8_without_a_d_and_v_d.png"]
    assert all((tmp_path / "figures" / n).stat().st_size > 20_000 for n in names)
    assert all((tmp_path / "figures" / n).with_suffix(".pdf").read_bytes()[:5] == b"%PDF-"
               for n in names)
    from PIL import Image
    assert Image.open(tmp_path / "figures" / names[0]).size[0] == 650     # 6.5 in at 100 dpi
    assert "figures (png, pdf) in figures/: 2d_q4_figure8_full, " in proc.stdout


def test_3d_figure_is_named_by_variant(run, tmp_path):
    proc = run("quadrotor.py", "2", "--no-vis", "--task", "spiral", "--gains", "5", "3", "100", "20")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "figures" / "3d_q2_spiral_gains_5_3_100_20.png").exists()


def test_help_explains_every_question(run):
    proc = run("2d.py", "--help")
    assert proc.returncode == 0
    for text in ("A-1", "A-2", "A-3", "A-4", "A-5", "--gains", "--seed", "--no-vis", "--json"):
        assert text in proc.stdout
    proc = run("quadrotor.py", "--help")
    for text in ("B-1", "B-2", "B-3", "--As", "--lpf-alpha", "--disturbance"):
        assert text in proc.stdout


def line_widths(text):
    return max(len(line) for line in text.splitlines())


@pytest.mark.parametrize("columns", ["80", "200"])
def test_every_line_fits_the_terminal_and_120_columns(run, monkeypatch, columns):
    monkeypatch.setenv("COLUMNS", columns)
    width = min(120, int(columns))
    for script in ("2d.py", "quadrotor.py"):
        proc = run(script, "--help")
        assert proc.returncode == 0 and line_widths(proc.stdout) <= width, script
    proc = run("quadrotor.py", "3", "--no-vis", "--total-time", "0.3")
    assert proc.returncode == 0, proc.stderr
    assert line_widths(proc.stdout) <= width
    assert "units: m, s, rad, rad/s, N" in proc.stdout
    assert "(deg)" not in proc.stdout and "peak tilt (rad)" in proc.stdout
    proc = run("2d.py", "--dpi", "5", "2")
    assert proc.returncode == 2 and line_widths(proc.stderr) <= 200
    assert "--dpi" in proc.stderr and "Traceback" not in proc.stderr


def test_each_table_column_has_one_precision_and_every_parameter_a_unit(run):
    import re
    proc = run("quadrotor.py", "3", "--no-vis", "--no-plot", "--total-time", "1")
    assert proc.returncode == 0, proc.stderr
    blocks = proc.stdout.split("\n\n")
    tables = [b.splitlines() for b in blocks if "---" in b]
    assert tables
    for lines in tables:
        header, rule, rows = lines[0], lines[1], lines[2:]
        starts = [m.start() for m in re.finditer(r"-+", rule)]
        ends = [m.end() for m in re.finditer(r"-+", rule)]
        names = [header[a:b].strip() for a, b in zip(starts, ends)]
        for j, name in enumerate(names[1:], start=1):
            cells = [row[starts[j]:ends[j]].strip() for row in rows]
            numbers = [c for c in cells if re.fullmatch(r"-?\d+(\.\d+)?", c)]
            decimals = {len(c.split(".")[1]) if "." in c else 0 for c in numbers}
            assert len(decimals) <= 1, (name, cells)               # one precision per column
            assert all(c == "—" or c in numbers or not re.search(r"\d", c) or c.startswith("[")
                       for c in cells), (name, cells)
            if numbers or any(c.startswith("[") for c in cells):
                assert re.search(r"\(.+\)$", name), name            # a unit on every number column
