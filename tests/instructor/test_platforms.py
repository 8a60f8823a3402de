"""It runs where it says it runs: the README's commands, CI, the supported Pythons, the
Gradescope bundle's set-up (instructor-side: left out of the student release, which has
neither CI nor this README). (.ci/pythons.py runs the quick suite on the lowest and newest
Python found, and the bundle's setup.sh and run_autograder on a fake root.)"""
import ast
import re
import shutil
import subprocess
import sys

import pytest

from aerial_mobility.instructor.gradescope import bundle as gradescope

from conftest import ROOT

README = ROOT / "README.md"
CI = ROOT / ".ci" / "run"


def readme_commands():
    """The two commands of the README's "Two commands" section (its bash blocks)."""
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## Two commands"):].split("\n## ", 1)[0]
    return re.findall(r"```bash\n(.*?)\n```", section, re.S)


def test_the_two_commands_make_and_use_a_venv():
    commands = readme_commands()
    assert len(commands) == 2, commands
    for command in commands:
        assert "\n" not in command
        assert command.startswith("python3 -m venv .venv && . .venv/bin/activate && pip install ")
    assert commands[1].endswith('pip install -e ".[test]" && pytest')


def test_ci_runs_exactly_the_readme_test_command():
    text = CI.read_text(encoding="utf-8")
    test_command = readme_commands()[1]
    runs = [line for line in text.splitlines() if test_command in line]
    assert len(runs) == 1 and not runs[0].lstrip().startswith("#"), runs
    assert "pythons.py check" in text.split(test_command, 1)[1]     # the stage comes after
    if shutil.which("bash"):
        assert subprocess.run(["bash", "-n", str(CI)]).returncode == 0


def test_pyproject_reads_the_same_with_and_without_tomllib(monkeypatch):
    """Python 3.10 has no tomllib: the bundle's fallback must read what tomllib reads."""
    if gradescope.tomllib is None:
        pytest.skip("no tomllib on this Python (3.10): nothing to compare the fallback with")
    with_tomllib = gradescope.read_project(ROOT)
    monkeypatch.setattr(gradescope, "tomllib", None)
    assert gradescope.read_project(ROOT) == with_tomllib
    assert with_tomllib["requires-python"] == ">=3.10"
    assert {"numpy>=1.23.5", "scipy>=1.14", "control>=0.10"} <= set(with_tomllib["dependencies"])


def test_setup_sh_never_needs_a_system_wide_pip():
    setup = gradescope.setup_sh(ROOT)
    pips = [line for line in setup.splitlines() if re.search(r"\bpip\b", line)
            and not line.lstrip().startswith("#")]
    assert pips and all(line.startswith('"$ROOT/venv/bin/python" -m pip install ')
                        for line in pips), pips
    assert '-m venv --clear "$ROOT/venv"' in setup
    assert "sys.version_info < (3, 10)" in setup                       # requires-python
    for name in gradescope.read_project(ROOT)["dependencies"]:
        assert f"'{name}'" in setup
    run = gradescope.RUN_AUTOGRADER
    assert 'PYTHON="${AUTOGRADER_PYTHON:-$ROOT/venv/bin/python}"' in run
    if shutil.which("bash"):
        for text in (setup, run):
            assert subprocess.run(["bash", "-n"], input=text, text=True).returncode == 0


def test_setup_sh_refuses_a_python_older_than_requires_python(tmp_path):
    """Run up to the version check only (the venv and pip lines never run): an old
    interpreter is named in one line and setup.sh stops with status 1."""
    if shutil.which("bash") is None:
        pytest.skip("no bash")
    old = tmp_path / "python3"
    old.write_text("#!/bin/sh\ncase \"$*\" in\n  -V*) echo 'Python 3.9.18' ;;\n"
                   "  *'sys.version_info <'*) exit 1 ;;\n  *) exit 0 ;;\nesac\n")
    old.chmod(0o755)
    script = tmp_path / "setup.sh"
    script.write_text(gradescope.setup_sh(ROOT))
    proc = subprocess.run(["bash", str(script)], capture_output=True, text=True, timeout=60,
                          env={"PATH": "/usr/bin:/bin", "AUTOGRADER_ROOT": str(tmp_path),
                               "AUTOGRADER_BASE_PYTHON": str(old)})
    assert proc.returncode == 1
    assert "Python 3.9.18 is too old: aerial_mobility needs Python >= 3.10" in proc.stderr
    assert not (tmp_path / "venv").exists()


def python_files():
    folders = [ROOT / "aerial_mobility", ROOT / "tests", ROOT / ".ci"]
    files = [p for f in folders if f.is_dir() for p in f.rglob("*.py")]
    return files + [p for p in (ROOT / "2d.py", ROOT / "quadrotor.py") if p.exists()]


def test_no_syntax_newer_than_the_lowest_supported_python():
    lowest = gradescope.minimum_python(ROOT)
    assert lowest == (3, 10)
    for path in python_files():
        ast.parse(path.read_text(encoding="utf-8"), str(path), feature_version=lowest)


NEWER_MODULES = {"tomllib": (3, 11)}       # standard modules newer than Python 3.10


def test_modules_newer_than_the_lowest_python_are_imported_only_with_a_fallback():
    """``import tomllib`` only inside a try (or through pytest.importorskip)."""
    for path in python_files():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        guarded = {id(n) for t in ast.walk(tree) if isinstance(t, ast.Try)
                   for s in t.body for n in ast.walk(s)}
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                if (name or "").split(".")[0] in NEWER_MODULES:
                    assert id(node) in guarded, f"{path}:{node.lineno}: unguarded import {name}"


def test_this_python_is_supported():
    assert sys.version_info[:2] >= gradescope.minimum_python(ROOT)


def test_the_readme_states_the_floors_pyproject_declares():
    text = " ".join(README.read_text(encoding="utf-8").split())
    project = gradescope.read_project(ROOT)
    lowest = "%d.%d" % gradescope.minimum_python(ROOT)
    assert f"Needs Python {lowest} or newer" in text
    for requirement in project["dependencies"]:
        name, floor = requirement.split(">=")
        assert f"{name} >= {floor}" in text, requirement


def test_a_deprecation_in_own_code_fails_the_suite_and_a_third_party_one_does_not(tmp_path):
    """pyproject.toml's filterwarnings, tried on a scratch test file."""
    (tmp_path / "test_warnings.py").write_text(
        "import warnings\n"
        "def warn_from(module):\n"
        "    exec('import warnings; warnings.warn(\"old\", DeprecationWarning)',"
        " {'__name__': module})\n"
        "def test_own():\n    warn_from('aerial_mobility.course.plotting')\n"
        "def test_own_test():\n    warnings.warn('old', DeprecationWarning)\n"
        "def test_third_party():\n    warn_from('numpy.linalg')\n")
    proc = subprocess.run([sys.executable, "-m", "pytest", "-c", str(ROOT / "pyproject.toml"),
                           "--rootdir", str(tmp_path), "-p", "no:cacheprovider", "-q", "-rA",
                           str(tmp_path / "test_warnings.py")],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    outcomes = {name: outcome for outcome, name in
                re.findall(r"^(PASSED|FAILED) \S+::(\w+)", proc.stdout, re.M)}
    assert outcomes == {"test_own": "FAILED", "test_own_test": "FAILED",
                        "test_third_party": "PASSED"}, proc.stdout
