"""CI's multi-Python stage: the quick suite on the lowest and the newest Python found.

    python3 .ci/pythons.py prepare STAGE    # make the venvs (.ci/run: while the main suite runs)
    python3 .ci/pythons.py check STAGE      # run the quick suites and the Gradescope bundle

The interpreters are looked for in ~/.pyenv/versions/* and as python3.X on PATH; the
supported ones are the versions pyproject.toml's classifiers name (from requires-python up).

- floors: the lowest supported Python (if it is requires-python's own version) in a venv
  with every dependency at ``==floor.*``, the project installed as the README says
  (``pip install -e ".[test]"``), then the quick suite;
- newest: the newest supported Python found, in a venv with the newest releases, the quick
  suite;
- bundle: the Gradescope bundle, built by the floors venv, unpacked on a fake root; its
  ``setup.sh`` builds its own venv from the lowest supported Python found, and its
  ``run_autograder`` must score the solution 100 and the student release 0.

One line says which supported Python was skipped because it is absent. The stage's
interpreter needs only the standard library (Python >= 3.10 syntax).
"""
import glob
import json
import os
import re
import shutil
import stat
import subprocess
import sys
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The quick suite: model printouts, both vehicles, metrics, trajectories, the figures'
#: layout (text positions move between matplotlib releases), the release, the platform
#: checks. The release's two slow tests (the student release's whole suite, and
#: its grading) are left out: the stage grades the release and the solution itself, with
#: the bundle on the lowest Python.
QUICK = ["tests/test_reference_printout.py", "tests/test_quadrotor_2d.py",
         "tests/test_quadrotor.py", "tests/test_metrics.py", "tests/test_trajectories.py",
         "tests/test_math_utils.py", "tests/test_figure_layout.py",
         "tests/instructor/test_release.py",
         "tests/instructor/test_platforms.py",
         "--deselect", "tests/instructor/test_release.py::"
         "test_in_the_release_infrastructure_passes_and_exactly_the_problem_tests_fail",
         "--deselect", "tests/instructor/test_release.py::"
         "test_grade_command_on_the_release_prints_the_table_reasons_and_json"]
#: On the newest Python also pytest's own Gradescope round trip (run_autograder with it).
QUICK_NEWEST = QUICK + [
    "tests/instructor/test_grade.py::test_the_gradescope_bundle_grades_a_round_trip_submission"]
INSTALL_TIMEOUT = 900          # s, one venv's pip install (a cold cache downloads ~150 MB)
SUITE_TIMEOUT = 900            # s, one quick suite or one graded submission


def load_gradescope():
    """gradescope/bundle.py (reads pyproject.toml on any supported Python), without the package."""
    import importlib.util
    spec = importlib.util.spec_from_file_location(
        "am_gradescope", ROOT / "aerial_mobility" / "instructor" / "gradescope" / "bundle.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def supported_versions():
    """The (major, minor) versions the classifiers name, from requires-python up."""
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    named = {(int(a), int(b)) for a, b in
             re.findall(r'"Programming Language :: Python :: (\d+)\.(\d+)"', text)}
    floor = load_gradescope().minimum_python(ROOT)
    versions = sorted(v for v in named if v >= floor)
    if not versions or versions[0] != floor:
        raise SystemExit(f"pythons: pyproject.toml's classifiers must name Python "
                         f"{floor[0]}.{floor[1]} (requires-python) and up")
    return versions


def floor_constraints():
    """Every dependency of pyproject.toml at its floor: ``name>=X`` -> ``name==X.*``."""
    project = load_gradescope().read_project(ROOT)
    lines = []
    for requirement in project["dependencies"] + project["test"]:
        found = re.fullmatch(r"\s*([A-Za-z0-9_.-]+)\s*>=\s*([0-9.]+)\s*", requirement)
        if not found:
            raise SystemExit(f"pythons: {requirement!r} has no plain '>=' floor")
        lines.append(f"{found.group(1)}=={found.group(2)}.*")
    return "\n".join(lines) + "\n"


def find_interpreters():
    """{(major, minor): path} of every CPython found that can make a venv."""
    candidates = sorted(glob.glob(os.path.expanduser("~/.pyenv/versions/*/bin/python3")))
    for folder in os.environ.get("PATH", "").split(os.pathsep):
        candidates += sorted(glob.glob(os.path.join(folder, "python3.[0-9]*")))
    found = {}
    for exe in candidates:
        if not re.search(r"python3(\.\d+)?$", exe) or not os.access(exe, os.X_OK):
            continue
        try:
            proc = subprocess.run(
                [exe, "-c", "import sys, venv, ensurepip; print(*sys.version_info[:2])"],
                capture_output=True, text=True, timeout=30, stdin=subprocess.DEVNULL)
        except (OSError, subprocess.TimeoutExpired):
            continue
        if proc.returncode == 0:               # a pyenv shim of an inactive version fails
            version = tuple(int(x) for x in proc.stdout.split())
            found.setdefault(version, exe)
    return found


def plan():
    """What the stage runs: {"floors": exe|None, "newest": exe|None, "bundle": exe|None}
    and the one line that says what it skipped."""
    versions = supported_versions()
    found = find_interpreters()
    present = [v for v in versions if v in found]
    name = lambda v: "%d.%d" % v                                     # noqa: E731
    absent = [name(v) for v in versions if v not in found]
    jobs = {"floors": found[versions[0]] if versions[0] in found else None,
            "newest": found[present[-1]] if present else None,
            "bundle": found[present[0]] if present else None}
    ran = []
    if jobs["floors"]:
        ran.append(f"{name(versions[0])} with the floors")
    if jobs["newest"]:
        ran.append(f"{name(present[-1])} with the newest releases")
    line = ("multi-Python: ran " + (" and ".join(ran) or "nothing")
            + (f"; the bundle's setup.sh on {name(present[0])}" if present else "")
            + "; skipped, interpreter absent: " + (", ".join(absent) or "none")
            + f" (supported: {name(versions[0])}-{name(versions[-1])}; found: "
            + (", ".join(name(v) for v in sorted(found)) or "none") + ")")
    return jobs, line


# ------------------------------------------------------------------ helpers
def log_run(args, log, timeout, **kw):
    """Run ``args`` with its output appended to ``log``; returns (exit status, seconds)."""
    start = time.monotonic()
    with open(log, "a") as out:
        out.write("$ " + " ".join(map(str, args)) + "\n")
        out.flush()
        try:
            status = subprocess.run(list(map(str, args)), stdout=out, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, timeout=timeout, **kw).returncode
        except subprocess.TimeoutExpired:
            out.write(f"timed out after {timeout} s\n")
            status = 124
    return status, time.monotonic() - start


def copy_project(target):
    """The project's files (tracked and new, not ignored) copied to ``target``."""
    proc = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                          cwd=ROOT, capture_output=True, text=True)
    names = proc.stdout.split("\0") if proc.returncode == 0 else []
    if not names:
        shutil.copytree(ROOT, target, ignore=shutil.ignore_patterns(
            ".git", ".venv", "__pycache__", "*.egg-info"))
        return
    for name in filter(None, names):
        src = ROOT / name
        if src.is_file():
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target / name)


def make_venv(stage, job, base, constraints=None):
    """stage/JOB/venv from ``base`` with the project installed as the README installs it."""
    work = stage / job
    copy_project(work / "src")
    log = stage / f"{job}.log"
    status, _ = log_run([base, "-m", "venv", work / "venv"], log, 120)
    # --no-compile: the byte-code of numpy, scipy, matplotlib (~20 s of CPU) would compete
    # with the main suite; Python compiles what the quick suite imports
    args = [work / "venv" / "bin" / "python", "-m", "pip", "install", "--no-compile",
            "-e", ".[test]"]
    if constraints:
        (stage / "floors.txt").write_text(constraints)
        args += ["-c", stage / "floors.txt"]
    if status == 0:
        status, _ = log_run(args, log, INSTALL_TIMEOUT, cwd=work / "src")
    if status == 0:
        log_run([work / "venv" / "bin" / "python", "-m", "pip", "list"], log, 60)
    return status


def prepare_bundle(stage, base):
    """The bundle and the release built by the floors venv, setup.sh on a fake root."""
    log = stage / "bundle.log"
    python = stage / "floors" / "venv" / "bin" / "python"
    src = stage / "floors" / "src"
    status, _ = log_run([python, "-m", "aerial_mobility.instructor.release",
                         stage / "release", "--gradescope-bundle", stage / "autograder.zip"],
                        log, 300, cwd=src)
    if status:
        return status
    root = stage / "autograder"
    with zipfile.ZipFile(stage / "autograder.zip") as bundle:
        bundle.extractall(root / "source")
    for name in ("setup.sh", "run_autograder"):      # zipfile drops the modes: as Gradescope
        path = root / "source" / name                 # does not, restore them
        path.chmod(path.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    env = dict(os.environ, AUTOGRADER_ROOT=str(root), AUTOGRADER_BASE_PYTHON=str(base))
    status, seconds = log_run([root / "source" / "setup.sh"], log, INSTALL_TIMEOUT,
                              cwd=root / "source", env=env)
    with open(log, "a") as out:
        out.write(f"setup.sh: exit {status} in {seconds:.0f} s\n")
    return status


def prepare(stage):
    """Make the venvs and run the bundle's setup.sh: two jobs side by side (mostly network)."""
    import threading
    jobs, _ = plan()
    results = {}

    def floors():
        start = time.monotonic()
        results["floors"] = make_venv(stage, "floors", jobs["floors"], floor_constraints())
        results["floors_s"] = time.monotonic() - start
        if results["floors"] == 0 and jobs["bundle"]:
            start = time.monotonic()
            results["bundle"] = prepare_bundle(stage, jobs["bundle"])
            results["bundle_s"] = time.monotonic() - start

    def newest():
        start = time.monotonic()
        results["newest"] = make_venv(stage, "newest", jobs["newest"])
        results["newest_s"] = time.monotonic() - start

    threads = [threading.Thread(target=f) for f, job in ((floors, "floors"), (newest, "newest"))
               if jobs[job]]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    (stage / "prepare.json").write_text(json.dumps(results))
    return 0


# ------------------------------------------------------------------ check
def graded_score(stage, submission):
    """run_autograder on the fake root for ``submission``: (score, exit status, seconds)."""
    root = stage / "autograder"
    if (root / "submission").exists():
        shutil.rmtree(root / "submission")
    shutil.copytree(submission, root / "submission")
    shutil.rmtree(root / "results", ignore_errors=True)
    env = dict(os.environ, AUTOGRADER_ROOT=str(root), AM_GRADE_OPTIONS="")
    env.pop("AUTOGRADER_PYTHON", None)                         # the venv setup.sh made
    status, seconds = log_run([root / "source" / "run_autograder"], stage / "bundle.log",
                              SUITE_TIMEOUT, cwd=root / "source", env=env)
    try:
        score = json.loads((root / "results" / "results.json").read_text())["score"]
    except (OSError, ValueError, KeyError):
        score = None
    return score, status, seconds


def check(stage):
    jobs, line = plan()
    prepared = json.loads((stage / "prepare.json").read_text())
    failures = []
    for job in ("floors", "newest"):
        if jobs[job] and prepared.get(job) != 0:
            failures.append(f"{job}: the venv could not be made (pip install), see below")
            print(f"--- {job}.log (tail)\n" + tail(stage / f"{job}.log"))
        elif jobs[job]:
            print(f"{job}: venv made in {prepared[job + '_s']:.0f} s")
    if jobs["bundle"] and prepared.get("floors") == 0:
        if prepared.get("bundle") != 0:
            failures.append("bundle: setup.sh failed, see below")
            print("--- bundle.log (tail)\n" + tail(stage / "bundle.log"))
        else:
            print(f"bundle: built, setup.sh made its venv in {prepared['bundle_s']:.0f} s")

    suites = {}
    for job in ("floors", "newest"):
        if jobs[job] and prepared.get(job) == 0:
            work = stage / job
            env = dict(os.environ, MPLBACKEND="Agg")
            env.pop("DISPLAY", None)
            out = open(stage / f"{job}.quick.log", "w")
            tests = QUICK_NEWEST if job == "newest" else QUICK
            suites[job] = (subprocess.Popen(
                [work / "venv" / "bin" / "python", "-m", "pytest", "-q", "-p", "no:cacheprovider",
                 *tests], cwd=work / "src", env=env, stdout=out, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL), out, time.monotonic())
    for job, (proc, out, start) in suites.items():
        try:
            status = proc.wait(timeout=SUITE_TIMEOUT)
        except subprocess.TimeoutExpired:
            proc.kill()
            status = proc.wait()
        out.close()
        last = tail(stage / f"{job}.quick.log", 1)
        print(f"{job}: quick suite {last} ({time.monotonic() - start:.0f} s)")
        if status != 0:
            failures.append(f"{job}: the quick suite failed")
            print(f"--- {job}.quick.log (tail)\n" + tail(stage / f"{job}.quick.log", 40))

    if jobs["bundle"] and prepared.get("bundle") == 0:
        solution = stage / "solution"
        shutil.copytree(stage / "release", solution)
        subprocess.run([stage / "floors" / "venv" / "bin" / "python", "-c",
                        "import sys; from aerial_mobility.instructor import release; "
                        "release.fill_in(sys.argv[1])", solution],
                       cwd=stage / "floors" / "src", check=True)
        for what, submission, expected in (("solution", solution, 100),
                                           ("release", stage / "release", 0)):
            score, status, seconds = graded_score(stage, submission)
            print(f"bundle: run_autograder scored the {what} {score} (expected {expected}; "
                  f"exit {status}; {seconds:.0f} s)")
            if score != expected:
                failures.append(f"bundle: the {what} scored {score}, not {expected}")
                print("--- bundle.log (tail)\n" + tail(stage / "bundle.log", 30))
    print(line)
    for failure in failures:
        print("FAILED " + failure)
    return 1 if failures else 0


def tail(path, lines=20):
    try:
        text = Path(path).read_text(errors="replace").rstrip().splitlines()
    except OSError:
        return "(no log)"
    return "\n".join(text[-lines:])


def main(argv):
    if len(argv) != 2 or argv[0] not in ("prepare", "check", "plan"):
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        print(__doc__.strip().splitlines()[3], file=sys.stderr)
        return 2
    stage = Path(argv[1]).resolve()
    stage.mkdir(parents=True, exist_ok=True)
    if argv[0] == "plan":
        print(plan()[1])
        return 0
    return prepare(stage) if argv[0] == "prepare" else check(stage)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
