"""Runs in the instructor's shell: the Gradescope autograder bundle (``setup.sh``, ``run_autograder``, the source).

    python -m aerial_mobility.instructor.gradescope BUNDLE.zip
    (or: python -m aerial_mobility.instructor.release OUTDIR --gradescope-bundle BUNDLE.zip)

Gradescope unpacks the bundle into ``/autograder/source``, runs ``setup.sh`` once to build
the image, and for every submission runs ``run_autograder``: the grader with the hidden
tests on ``/autograder/submission``, results in ``/autograder/results/results.json``.

``setup.sh`` makes a virtual environment of its own, ``/autograder/venv``, and installs
the dependencies of ``pyproject.toml`` there: it never needs a system-wide pip (which an
image that marks its Python as externally managed refuses). It builds the venv from the
image's ``python3`` (Ubuntu 22.04's is 3.10, the lowest this project supports) and
installs Debian's ``python3-venv`` first if the venv module is missing.
``run_autograder`` grades with that venv's Python.

Tried locally on a fake root: ``AUTOGRADER_ROOT`` (default ``/autograder``),
``AUTOGRADER_BASE_PYTHON`` (setup.sh: the Python to build the venv from, default
``python3``), ``AUTOGRADER_PYTHON`` (run_autograder: the Python to grade with, default
the venv's) and ``AM_GRADE_OPTIONS`` (extra grader options). ``setup.sh`` passes pip's own
settings through (``PIP_CONSTRAINT``, ``PIP_INDEX_URL``, ...).

This module runs on every Python the project supports (>= 3.10: no ``tomllib`` there).
"""
import argparse
import ast
import re
import sys
import zipfile
from pathlib import Path

try:
    import tomllib                                       # Python 3.11+
except ModuleNotFoundError:                              # Python 3.10: see read_project
    tomllib = None

ROOT = Path(__file__).resolve().parents[3]
#: What the bundle carries: the instructor's project (solution, hidden tests, grader).
SOURCES = ("aerial_mobility", "tests", "2d.py", "quadrotor.py", "pyproject.toml")

SETUP_SH = """#!/usr/bin/env bash
# Gradescope: build the autograder image (runs once, as root). The dependencies go into a
# venv of its own (run_autograder grades with it): no system-wide pip is ever needed.
set -euo pipefail
ROOT="${{AUTOGRADER_ROOT:-/autograder}}"
BASE="${{AUTOGRADER_BASE_PYTHON:-python3}}"
if ! command -v "$BASE" >/dev/null || ! "$BASE" -c 'import ensurepip, venv' 2>/dev/null; then
    # Debian/Ubuntu ship the venv module (and ensurepip) as a package of its own
    apt-get update && apt-get install -y python3 python3-venv
fi
if ! "$BASE" -c 'import sys; sys.exit(sys.version_info < {minimum!r})'; then
    echo "setup.sh: $("$BASE" -V 2>&1) is too old: aerial_mobility needs Python >= \
{minimum_text} (choose a newer Gradescope base image)" >&2
    exit 1
fi
"$BASE" -m venv --clear "$ROOT/venv"
"$ROOT/venv/bin/python" -m pip install --no-cache-dir {requirements}
"$ROOT/venv/bin/python" -c 'import numpy, scipy, control, matplotlib, meshcat, pytest'
"""

RUN_AUTOGRADER = """#!/usr/bin/env bash
# Gradescope: grade /autograder/submission with the hidden tests (runs per submission).
set -uo pipefail
ROOT="${AUTOGRADER_ROOT:-/autograder}"
PYTHON="${AUTOGRADER_PYTHON:-$ROOT/venv/bin/python}"      # the venv setup.sh made
mkdir -p "$ROOT/results"
cd "$ROOT/source" || exit 2
# shellcheck disable=SC2086
"$PYTHON" -m aerial_mobility.instructor.grade "$ROOT/submission" --hidden \\
    --gradescope "$ROOT/results/results.json" ${AM_GRADE_OPTIONS:-} 2>"$ROOT/results/grade.err"
status=$?
cat "$ROOT/results/grade.err" >&2
if [ "$status" -ne 0 ]; then
    # the grade could not be given: say why to the student instead of a silent failure
    "$PYTHON" - "$ROOT/results/results.json" "$ROOT/results/grade.err" <<'EOF'
import json, sys
message = open(sys.argv[2]).read().strip() or "the autograder failed"
json.dump({"score": 0.0, "output": message, "tests": []}, open(sys.argv[1], "w"))
EOF
fi
exit "$status"
"""


def read_project(root=ROOT):
    """The ``[project]`` table's dependencies, test extra and requires-python.

    Returns ``{"dependencies": [...], "test": [...], "requires-python": ">=3.10"}``.
    Python 3.10 has no ``tomllib``: there the two arrays and the one string are read as
    the literals they are (this project's pyproject.toml writes them that way; a test
    checks that both readings agree)."""
    text = (Path(root) / "pyproject.toml").read_text(encoding="utf-8")
    if tomllib is not None:
        project = tomllib.loads(text)["project"]
        return {"dependencies": list(project["dependencies"]),
                "test": list(project["optional-dependencies"]["test"]),
                "requires-python": project["requires-python"]}

    def value(key, section):
        table = re.search(rf"^\[{re.escape(section)}\]$(.*?)(?=^\[|\Z)", text, re.M | re.S)
        body = re.sub(r'("[^"\n]*")|#[^\n]*', lambda m: m.group(1) or "",
                      table.group(1) if table else "")          # comments out, strings kept
        found = re.search(rf'^{re.escape(key)}\s*=\s*(\[(?:[^\]"]|"[^"\n]*")*\]|"[^"\n]*")',
                          body, re.M)
        if not found:
            raise ValueError(f"pyproject.toml: no {key} in [{section}]")
        return ast.literal_eval(found.group(1))

    return {"dependencies": value("dependencies", "project"),
            "test": value("test", "project.optional-dependencies"),
            "requires-python": value("requires-python", "project")}


def minimum_python(root=ROOT):
    """The lowest supported Python as a tuple, from requires-python (``">=3.10"``)."""
    spec = read_project(root)["requires-python"]
    found = re.fullmatch(r"\s*>=\s*(\d+)\.(\d+)\s*", spec)
    if not found:
        raise ValueError(f"pyproject.toml: requires-python {spec!r} is not '>=X.Y'")
    return int(found.group(1)), int(found.group(2))


def requirements(root=ROOT):
    """The run-time and test dependencies from pyproject.toml (one shell-quoted word each)."""
    project = read_project(root)
    names = project["dependencies"] + project["test"]
    if any("'" in n for n in names):
        raise ValueError("a dependency with a quote in pyproject.toml")
    return " ".join(f"'{n}'" for n in names)


def setup_sh(root=ROOT):
    """The text of setup.sh for the project at ``root``."""
    minimum = minimum_python(root)
    return SETUP_SH.format(requirements=requirements(root), minimum=minimum,
                           minimum_text="%d.%d" % minimum)


def write_bundle(path, root=ROOT):
    """Write the autograder zip to ``path``; returns the number of source files."""
    path = Path(path)
    files = []
    for name in SOURCES:
        src = root / name
        candidates = [src] if src.is_file() else sorted(src.rglob("*"))
        files += [f for f in candidates if f.is_file() and "__pycache__" not in f.parts
                  and not f.name.endswith(".pyc") and ".egg-info" not in str(f)]
    from ...course.files import atomic_path
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as bundle:
            for name, text in (("setup.sh", setup_sh(root)),
                               ("run_autograder", RUN_AUTOGRADER)):
                info = zipfile.ZipInfo(name)
                info.external_attr = 0o755 << 16              # executable
                bundle.writestr(info, text)
            for f in files:
                bundle.write(f, f.relative_to(root).as_posix())
    return len(files)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m aerial_mobility.instructor.gradescope",
                                     description="Write the Gradescope autograder bundle "
                                                 "(setup.sh, run_autograder, the source).")
    parser.add_argument("bundle", help="the zip to write (e.g. autograder.zip)")
    args = parser.parse_args(argv)
    target = Path(args.bundle)
    if target.is_dir() or not target.parent.is_dir():
        print(f"gradescope: error: {args.bundle}: not a file in an existing directory",
              file=sys.stderr)
        return 2
    try:
        count = write_bundle(target)
    except OSError as exc:
        print(f"gradescope: error: cannot write {args.bundle}: {exc.strerror}", file=sys.stderr)
        return 2
    print(f"Gradescope autograder bundle written to {args.bundle} ({count} source files, "
          "setup.sh, run_autograder)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
