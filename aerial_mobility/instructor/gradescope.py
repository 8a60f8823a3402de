"""The Gradescope autograder bundle: a zip with ``setup.sh``, ``run_autograder`` and the source.

    python -m aerial_mobility.instructor.gradescope BUNDLE.zip
    (or: python -m aerial_mobility.instructor.release OUTDIR --gradescope-bundle BUNDLE.zip)

Gradescope unpacks the bundle into ``/autograder/source``, runs ``setup.sh`` once to build
the image (it installs the dependencies of ``pyproject.toml``), and for every submission
runs ``run_autograder``: the grader with the hidden tests on ``/autograder/submission``,
results in ``/autograder/results/results.json``. ``AUTOGRADER_ROOT`` (default
``/autograder``), ``AUTOGRADER_PYTHON`` (default ``python3``) and ``AM_GRADE_OPTIONS``
(extra grader options) let the bundle be tried locally on a fake root.
"""
import argparse
import sys
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: What the bundle carries: the instructor's project (solution, hidden tests, grader).
SOURCES = ("aerial_mobility", "tests", "2d.py", "quadrotor.py", "pyproject.toml")

SETUP_SH = """#!/usr/bin/env bash
# Gradescope: build the autograder image (runs once, as root).
set -euo pipefail
if ! command -v python3 >/dev/null || ! python3 -m pip --version >/dev/null 2>&1; then
    apt-get update && apt-get install -y python3 python3-pip
fi
python3 -m pip install --no-cache-dir {requirements}
"""

RUN_AUTOGRADER = """#!/usr/bin/env bash
# Gradescope: grade /autograder/submission with the hidden tests (runs per submission).
set -uo pipefail
ROOT="${AUTOGRADER_ROOT:-/autograder}"
PYTHON="${AUTOGRADER_PYTHON:-python3}"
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


def requirements(root=ROOT):
    """The run-time and test dependencies from pyproject.toml (one shell-quoted word each)."""
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    names = list(project["dependencies"]) + list(project["optional-dependencies"]["test"])
    if any("'" in n for n in names):
        raise ValueError("a dependency with a quote in pyproject.toml")
    return " ".join(f"'{n}'" for n in names)


def write_bundle(path, root=ROOT):
    """Write the autograder zip to ``path``; returns the number of source files."""
    path = Path(path)
    files = []
    for name in SOURCES:
        src = root / name
        candidates = [src] if src.is_file() else sorted(src.rglob("*"))
        files += [f for f in candidates if f.is_file() and "__pycache__" not in f.parts
                  and not f.name.endswith(".pyc") and ".egg-info" not in str(f)]
    from ..course.files import atomic_path
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as bundle:
            for name, text in (("setup.sh", SETUP_SH.format(requirements=requirements(root))),
                               ("run_autograder", RUN_AUTOGRADER)):
                info = zipfile.ZipInfo(name)
                info.external_attr = 0o755 << 16              # executable
                bundle.writestr(info, text)
            for f in files:
                bundle.write(f, f.relative_to(root).as_posix())
    return len(files)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m aerial_mobility.instructor.gradescope",
                                     description=__doc__.strip().splitlines()[0])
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
