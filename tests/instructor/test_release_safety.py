"""The release never deletes or damages the instructor's work, and reads right to a student.

Every test works in its own temporary directory. Refusals near a project are tried on a
copy of the project (``project`` below: the release command run from the copy releases
the copy); the real tree is only read.
"""
import errno
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from aerial_mobility.instructor import grading, release

from conftest import ROOT

ENV = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", MPLBACKEND="Agg")
SKIP = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", ".pytest_cache")


def tree(path):
    """``{relative path: bytes}`` of every file under ``path`` (symlinks as their target)."""
    path = Path(path)
    return {p.relative_to(path).as_posix(): (p.read_bytes() if not p.is_symlink()
                                              else os.readlink(p).encode())
            for p in sorted(path.rglob("*")) if p.is_file() or p.is_symlink()}


@pytest.fixture
def project(tmp_path):
    """A copy of the project (with a stand-in .git) in ``tmp_path/project``."""
    copy = tmp_path / "project"
    for name in ("aerial_mobility", "tests"):
        shutil.copytree(ROOT / name, copy / name, ignore=SKIP)
    for name in ("2d.py", "quadrotor.py", "pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, copy / name)
    (copy / ".git").mkdir()
    (copy / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    return copy


def release_cli(package_dir, *args, cwd=None):
    """``python -m aerial_mobility.instructor.release args`` with the package of ``package_dir``."""
    return subprocess.run([sys.executable, "-m", "aerial_mobility.instructor.release", *args],
                          cwd=cwd or package_dir, capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL, env=dict(ENV, PYTHONPATH=str(package_dir)))


def assert_refused(proc, *fragments):
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    [line] = proc.stderr.splitlines()
    assert line.startswith("release: error: ") and "Traceback" not in proc.stderr
    for fragment in fragments:
        assert fragment in line
    return line


def previous_release(project, out):
    """Write a release of ``project`` to ``out`` with the command, as an instructor would."""
    proc = release_cli(project, str(out))
    assert proc.returncode == 0, proc.stderr
    assert (out / release.RELEASE_STAMP).read_text().startswith("aerial_mobility student release 1\n")
    return tree(out)


# ------------------------------------------------------------ OUTDIR refusals
# Each case makes, next to the project copy ``p``, what OUTDIR names and returns OUTDIR.
def _symlink(link, to):
    link.symlink_to(to)
    return link


def _file(path):
    path.write_text("my notes")
    return path


def _dir(path, stamp=None):
    path.mkdir()
    (path / "thesis.tex").write_text("mine")
    if stamp is not None:
        (path / release.RELEASE_STAMP).write_text(stamp + "\n")
    return path


def _stamp_dir(path):
    path.mkdir()
    (path / release.RELEASE_STAMP).mkdir()
    return path


CASES = {   # name: (make OUTDIR, --force, what the one line says)
    "the project": (lambda p: ".", True, "is the project"),
    "the package": (lambda p: "aerial_mobility", True, "lies inside the project"),
    "a new dir inside": (lambda p: "tests/x", False, "lies inside the project"),
    "the project's parent": (lambda p: p.parent, True, "contains the project"),
    "a symlink to the project": (lambda p: _symlink(p.parent / "alias", p), True,
                                 "is the project"),
    "under a symlink into it": (lambda p: _symlink(p.parent / "link", p / "tests") / "rel",
                                False, "lies inside the project"),
    "a file": (lambda p: _file(p.parent / "notes.txt"), True, "exists and is not a directory"),
    "under a file": (lambda p: _file(p.parent / "notes.txt") / "out", False,
                     "is not a directory"),
    "a release, no --force": (lambda p: _dir(p.parent / "busy", "aerial_mobility student "
                                             "release 1"), False,
                              "holds a previous release (use --force to replace it)"),
    "non-empty, no --force": (lambda p: _dir(p.parent / "mine"), False,
                              "is not empty and was not written by the release"),
    "non-empty, no stamp": (lambda p: _dir(p.parent / "mine"), True,
                            "was not written by the release"),
    "a forged stamp": (lambda p: _dir(p.parent / "forged", "rm -rf please"), True,
                       "is not a release stamp"),
    "a stamp that is a directory": (lambda p: _stamp_dir(p.parent / "odd"), True,
                                    "cannot read the release stamp"),
    "an empty name": (lambda p: "", True, "OUTDIR is empty"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_refusals_are_one_line_exit_2_and_change_nothing(project, case):
    make, force, message = CASES[case]
    outdir = str(make(project))
    before_project, before_around = tree(project), tree(project.parent)
    proc = release_cli(project, outdir, *(["--force"] if force else []))
    line = assert_refused(proc, message)
    if case in ("the project", "a symlink to the project"):
        assert str(project.resolve()) in line          # the copy was the project released
    assert tree(project) == before_project
    assert tree(project.parent) == before_around     # nothing written, nothing removed
    assert not (project / "tests" / "x").exists()


def test_force_refuses_a_release_that_holds_a_git(project, tmp_path):
    out = tmp_path / "student"
    previous_release(project, out)
    (out / ".git").mkdir()
    (out / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    before = tree(out)
    assert_refused(release_cli(project, str(out), "--force"), "holds a .git")
    assert tree(out) == before


def test_the_api_refuses_too_before_reading_anything(project):
    with pytest.raises(release.ReleaseError, match="lies inside the project"):
        release.write_release(project / "aerial_mobility", force=True, root=project)
    assert (project / "aerial_mobility" / "quadrotor.py").is_file()


def test_an_installed_copy_without_the_source_tree_refuses_and_writes_nothing(tmp_path):
    site = tmp_path / "site-packages"
    shutil.copytree(ROOT / "aerial_mobility", site / "aerial_mobility", ignore=SKIP)
    before = tree(tmp_path)
    proc = release_cli(site, str(tmp_path / "student"), cwd=tmp_path)
    line = assert_refused(proc, "is not inside a project tree", "pyproject.toml", "2d.py")
    assert str(site / "aerial_mobility") in line
    assert tree(tmp_path) == before and not (tmp_path / "student").exists()


# ------------------------------------------------------------ what --force may do
def test_force_replaces_a_previous_release_and_nothing_else(project, tmp_path):
    out = tmp_path / "student"
    first = previous_release(project, out)
    (out / "stale.txt").write_text("from last year")
    (out / "README.md").write_text("edited")
    proc = release_cli(project, str(out), "--force")
    assert proc.returncode == 0, proc.stderr
    assert "13 solution blocks replaced" in proc.stdout
    assert tree(out) == first                        # the stale file and the edit are gone
    assert sorted(p.name for p in tmp_path.iterdir()) == ["project", "student"]


def test_an_empty_or_new_nested_outdir_is_written_without_force(project, tmp_path):
    (tmp_path / "empty").mkdir()
    for out in (tmp_path / "empty", tmp_path / "a" / "b" / "c"):
        proc = release_cli(project, str(out))
        assert proc.returncode == 0, proc.stderr
        assert (out / "aerial_mobility" / "quadrotor.py").is_file()
        assert (out / release.RELEASE_STAMP).is_file()
        umask = os.umask(0)
        os.umask(umask)
        assert out.stat().st_mode & 0o777 == 0o777 & ~umask    # not mkdtemp's private 0o700


# ------------------------------------------------------------ failures while writing
def test_a_full_disk_mid_write_leaves_the_old_release(project, tmp_path, monkeypatch, capsys):
    out = tmp_path / "student"
    before = previous_release(project, out)
    written = []
    real_write = release._write_file

    def write_until_full(path, data, mode):
        if len(written) == 5:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        written.append(path)
        real_write(path, data, mode)

    monkeypatch.setattr(release, "_write_file", write_until_full)
    status = release.main([str(out), "--force"], root=project)
    err = capsys.readouterr().err
    assert status == 1 and len(written) == 5
    [line] = err.splitlines()
    assert line.startswith("release: error: writing the release failed (")
    assert "No space left on device" in line and f"{out} is as it was" in line
    assert tree(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["project", "student"]


def test_a_read_only_place_is_one_line_and_writes_nothing(project, tmp_path, monkeypatch, capsys):
    def read_only(*args, dir=None, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(dir))

    monkeypatch.setattr(release.tempfile, "mkdtemp", read_only)
    status = release.main([str(tmp_path / "ro" / "student")], root=project)
    [line] = capsys.readouterr().err.splitlines()
    assert status == 1 and "Read-only file system" in line
    assert not (tmp_path / "ro" / "student").exists()


def test_a_failed_swap_puts_the_old_release_back(project, tmp_path, monkeypatch, capsys):
    out = tmp_path / "student"
    before = previous_release(project, out)
    renames = []
    real_rename = os.rename

    def rename(src, dst):
        renames.append((Path(src).name, Path(dst).name))
        if Path(dst) == out.resolve() and len(renames) == 2:          # the new release into place
            raise OSError(errno.EIO, os.strerror(errno.EIO), str(dst))
        real_rename(src, dst)

    monkeypatch.setattr(release.os, "rename", rename)
    assert release.main([str(out), "--force"], root=project) == 1
    assert "Input/output error" in capsys.readouterr().err
    assert renames[0][0] == "student" and renames[2] == (renames[0][1], "student")
    assert tree(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["project", "student"]


# ------------------------------------------------------------ what a student reads
@pytest.fixture(scope="module")
def student(tmp_path_factory):
    out = tmp_path_factory.mktemp("release") / "student"
    return out, release.write_release(out)


def test_no_shipped_file_mentions_the_removed_markers(student):
    out, _ = student
    mentions = [(rel, n) for rel, data in tree(out).items()
                for n, line in enumerate(data.decode("utf-8", "replace").splitlines(), 1)
                if "BEGIN SOLUTION" in line or "END SOLUTION" in line]
    assert mentions == []
    for rel in ("aerial_mobility/quadrotor_2d.py", "aerial_mobility/quadrotor.py"):
        assert "BEGIN SOLUTION" not in (out / rel).read_text().split('"""')[1]


def test_the_marker_sentence_is_reworded_and_any_other_mention_refused(project, tmp_path):
    two_lines = ('Students: please only complete the parts between ``# BEGIN SOLUTION`` and\n'
                 '``# END SOLUTION`` (they are the "..." parts of the assignment).\n')
    assert release.reword_markers(two_lines) == (
        'Students: please only complete the parts that raise\n'
        '``NotImplementedError`` (they are the "..." parts of the assignment).\n')
    assert release.reword_markers("edit between BEGIN and END SOLUTION.") == \
        "edit that raise NotImplementedError."
    path = project / "aerial_mobility" / "metrics.py"
    lines = path.read_text().splitlines(keepends=True)
    lines.insert(3, "# keep the BEGIN SOLUTION markers balanced\n")
    path.write_text("".join(lines))
    with pytest.raises(release.MarkerError, match=r"^aerial_mobility/metrics.py:4: mentions"):
        release.write_release(tmp_path / "never", root=project)
    assert not (tmp_path / "never").exists()


def test_the_student_readme_lists_functions_files_and_points_without_line_numbers(student):
    out, blocks = student
    readme = (out / "README.md").read_text()
    assert re.search(r"\.py:\d", readme) is None
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in readme.splitlines()
            if re.match(r"\| [AB]-\d", line)]
    listed = {(problem, function.strip("`"), path.strip("`")) for problem, _, function, path in rows}
    assert listed == {(b.problem, b.function, b.path) for b in blocks}
    points = {problem.split(" ")[0]: int(p) for problem, p, _, _ in rows if p}
    assert points == grading.POINTS                  # once per problem, as the grader scores it
    assert f"| total | {sum(grading.POINTS.values())} |" in readme


def test_the_release_installs_only_packages_it_ships(student):
    out, _ = student
    tomllib = pytest.importorskip("tomllib")      # Python 3.11+
    config = tomllib.loads((out / "pyproject.toml").read_text())
    include = config["tool"]["setuptools"]["packages"]["find"]["include"]   # discovery
    setuptools = pytest.importorskip("setuptools")
    packages = setuptools.find_namespace_packages(str(out), include=include)
    assert "aerial_mobility" in packages and "aerial_mobility.course" in packages
    assert [p for p in packages if "instructor" in p] == []
    assert [p for p in packages if not (out / p.replace(".", "/") / "__init__.py").is_file()] == []
    assert "." in config["tool"]["pytest"]["ini_options"]["pythonpath"]


def test_a_bare_pytest_in_the_release_imports_the_students_package(student, tmp_path):
    out, _ = student
    runner = tmp_path / "pytest_script.py"                  # as the `pytest` console script:
    runner.write_text("import sys, pytest\nstatus = pytest.main()\n"       # cwd not on sys.path
                      "print('modules from', sorted({m.__file__.rsplit('/aerial_mobility/', 1)[0]\n"
                      "    for n, m in sys.modules.items() if n.startswith('aerial_mobility')}))\n"
                      "sys.exit(status)\n")
    env = dict(ENV, PYTHONPATH=str(ROOT))                  # another copy on the path
    proc = subprocess.run([sys.executable, str(runner), "-q", "-p", "no:cacheprovider",
                           "tests/test_metrics.py"], cwd=out, env=env, capture_output=True,
                          text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stdout[-2000:]
    assert f"modules from [{str(out.resolve())!r}]" in proc.stdout, proc.stdout[-500:]


def test_stub_failures_that_check_an_exit_status_name_their_problem(student):
    out, _ = student
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs",
         "tests/test_errors.py::test_ctrl_c_during_a_run_ends_with_one_line",
         "tests/test_visualize.py::"
         "test_meshcat_failing_to_start_is_reported_once_and_the_run_completes"],
        cwd=out, env=dict(ENV, PYTHONPATH=str(out)), capture_output=True, text=True,
        timeout=300, stdin=subprocess.DEVNULL)
    # ungraded tests that need unfinished problems are skipped, naming them
    skipped = [l for l in proc.stdout.splitlines() if l.startswith("SKIPPED")]
    assert len(skipped) == 2 and "failed" not in proc.stdout, proc.stdout[-3000:]
    assert "needs Problem B-1, B-2 (not implemented yet)" in proc.stdout
    assert "needs Problem A-1, A-2 (not implemented yet)" in proc.stdout
    assert "assert 1 ==" not in proc.stdout
