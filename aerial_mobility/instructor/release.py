"""Write the student release: the same project with every solution block replaced by a stub.

    python -m aerial_mobility.instructor.release OUTDIR [--force]

Solution code is marked in the source with ``# BEGIN SOLUTION`` / ``# END SOLUTION``
(nbgrader's convention). Each block must sit in a function whose docstring names
its problem ("Problem A-2: ..."); in the release the block becomes

    raise NotImplementedError("Problem A-2: complete Quadrotor_2D.cascaded_control")

Instructor-only files (every folder named ``instructor``: the vectorised batch code,
which holds every control law, this tool, the grader and their tests) are left out;
everything else is copied, and the README is replaced by one for students.

The release never deletes or damages the instructor's work:

- it runs only from the instructor's source tree (``pyproject.toml``, ``tests/``,
  ``2d.py``, ``quadrotor.py`` next to the package), never from an installed copy;
- OUTDIR must not be the project, lie inside it or contain it (symlinks resolved),
  and must be a directory if it exists;
- a non-empty OUTDIR is replaced only with ``--force``, and only if a previous
  release wrote it (its stamp file ``.aerial_mobility_release``) and it holds no ``.git``;
- every check runs and every source is read before anything is written; the release
  is written into a temporary sibling of OUTDIR and swapped in at the end, so a
  failure (a full disk, say) leaves the old release, or nothing.
"""
import argparse
import ast
import contextlib
import os
import re
import secrets
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from ..course.files import atomic_write

BEGIN, END = "# BEGIN SOLUTION", "# END SOLUTION"
PROBLEM = re.compile(r"Problem ([AB]-\d)(?: \(([^)]+)\))?")
ROOT = Path(__file__).resolve().parents[2]

INCLUDE = ("aerial_mobility", "tests", "2d.py", "quadrotor.py", "pyproject.toml")
#: Directories named so hold instructor-only code and tests; the release leaves them out.
INSTRUCTOR_DIR = "instructor"
#: What sits next to the package in a source tree (and not in an installed copy).
PROJECT_TREE = {"pyproject.toml": "file", "tests": "dir", "2d.py": "file", "quadrotor.py": "file"}

#: The stamp of a release: ``--force`` replaces only a directory that holds it.
RELEASE_STAMP = ".aerial_mobility_release"
RELEASE_FORMAT = 1
STAMP_LINE = re.compile(r"aerial_mobility student release (\d+)")
#: The sentence telling students to edit "between the markers", which the release removes.
BETWEEN_MARKERS = re.compile(
    r"between\s+(`*)#?\s*BEGIN(?: SOLUTION)?`*\s+and(\s+)`*#?\s*END SOLUTION`*")
MARKER_MENTION = re.compile(r"BEGIN SOLUTION|END SOLUTION")


class ReleaseError(ValueError):
    """A refusal, found before anything was written; the message is one line."""


class MarkerError(ReleaseError):
    """An unbalanced marker or a block without a problem; the message has file:line."""


@dataclass
class Block:
    path: str            # relative to the project root
    begin: int           # line numbers (1-based) of the markers
    end: int
    problem: str         # "A-2" or "B-3 (integral)"
    function: str        # "Quadrotor_2D.cascaded_control"
    lines: list          # the solution lines between the markers

    @property
    def placeholder(self):
        return f"Problem {self.problem}: complete {self.function}"


def _functions(tree):
    """(first line, last line, qualified name, docstring) of every function in ``tree``."""
    out = []

    def visit(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                out.append((child.lineno, child.end_lineno, prefix + child.name,
                            ast.get_docstring(child) or ""))
                visit(child, prefix + child.name + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")
    visit(tree, "")
    return out


def find_blocks(path, root=ROOT):
    """The solution blocks of one file; :class:`MarkerError` if the markers are unbalanced."""
    rel = Path(path).resolve().relative_to(root).as_posix()
    text = Path(path).read_text(encoding="utf-8")
    lines = text.splitlines()
    blocks, start = [], None
    for number, line in enumerate(lines, 1):
        marker = line.strip()
        if marker == BEGIN:
            if start is not None:
                raise MarkerError(f"{rel}:{number}: {BEGIN} inside the block opened at line {start}")
            start = number
        elif marker == END:
            if start is None:
                raise MarkerError(f"{rel}:{number}: {END} without {BEGIN}")
            blocks.append((start, number))
            start = None
    if start is not None:
        raise MarkerError(f"{rel}:{start}: {BEGIN} is never closed by {END}")
    if not blocks:
        return []
    functions = _functions(ast.parse(text))
    found = []
    for begin, end in blocks:
        enclosing = [f for f in functions if f[0] < begin <= f[1]]
        if not enclosing:
            raise MarkerError(f"{rel}:{begin}: solution block outside a function")
        _, _, name, doc = max(enclosing, key=lambda f: f[0])        # innermost
        match = PROBLEM.search(doc)
        if not match:
            raise MarkerError(f"{rel}:{begin}: the docstring of {name} names no problem "
                              "('Problem A-1' ... 'Problem B-3')")
        problem = match.group(1) + (f" ({match.group(2)})" if match.group(2) else "")
        found.append(Block(rel, begin, end, problem, name, lines[begin:end - 1]))
    return found


def stub_source(path, blocks):
    """The file's text with each block replaced by its ``raise NotImplementedError``."""
    return stub_text(Path(path).read_text(encoding="utf-8"), blocks)


def stub_text(text, blocks):
    """``text`` (one file's source) with each of its ``blocks`` replaced by a stub."""
    lines = text.splitlines(keepends=True)
    for block in sorted(blocks, key=lambda b: b.begin, reverse=True):
        marker = lines[block.begin - 1]
        indent = marker[:len(marker) - len(marker.lstrip())]
        lines[block.begin - 1:block.end] = [
            f"{indent}# TODO {block.placeholder} (the assignment's '...')\n",
            f"{indent}raise NotImplementedError({block.placeholder!r})\n"]
    return "".join(lines)


def rewordings(text):
    """``(original, reworded)`` of each sentence of ``text`` about editing between the markers.

    Students complete the stubs, not "the parts between the markers" (those are gone).
    """
    pairs = []
    for match in BETWEEN_MARKERS.finditer(text):
        quote, space = match.group(1), match.group(2)
        space = space[space.rindex("\n"):] if "\n" in match.group(0) else " "
        pairs.append((match.group(0), f"that raise{space}{quote}NotImplementedError{quote}"))
    return pairs


def reword_markers(text):
    """``text`` with :func:`rewordings` applied."""
    for original, reworded in rewordings(text):
        text = text.replace(original, reworded, 1)
    return text


def student_pyproject(text):
    """``pyproject.toml`` without the ``instructor`` packages that the release leaves out."""
    def drop(match):
        try:
            names = ast.literal_eval(match.group(2))
        except (ValueError, SyntaxError):
            return match.group(0)
        kept = [n for n in names if INSTRUCTOR_DIR not in str(n).split(".")]
        return match.group(1) + "[" + ", ".join(f'"{n}"' for n in kept) + "]"
    return re.sub(r"^(\s*packages\s*=\s*)(\[[^\]]*\])", drop, text, flags=re.M)


def project_files(root=ROOT):
    """Every file of the release, relative to ``root`` (sources, tests, scripts, pyproject)."""
    files = []
    for name in INCLUDE:
        path = root / name
        candidates = [path] if path.is_file() else sorted(path.rglob("*"))
        for f in candidates:
            rel = f.relative_to(root).as_posix()
            if f.is_file() and "__pycache__" not in rel and INSTRUCTOR_DIR not in rel.split("/") \
                    and not rel.endswith((".pyc", ".egg-info")) and ".egg-info/" not in rel:
                files.append(rel)
    return files


def all_blocks(root=ROOT):
    """Every solution block of the project, in file order."""
    return [b for rel in project_files(root) if rel.endswith(".py")
            for b in find_blocks(root / rel, root)]


STUDENT_README = """# aerial_mobility — student release

Quadrotor modeling and control: the planar quadrotor (Part A, `2d.py`) and the 3D
quadrotor (Part B, `quadrotor.py`). **Please only complete the '...' parts**: each is a
`raise NotImplementedError("Problem ...")` line in the functions below. Everything else
already works and should not need changing.

## Check your work: `python -m aerial_mobility.check`

Python 3.10 or newer; the command makes a virtual environment `.venv` and installs into it
(on Debian/Ubuntu, if it says "ensurepip is not available": `sudo apt-get install python3-venv`).
In a new shell, `. .venv/bin/activate` first.

```bash
python3 -m venv .venv && . .venv/bin/activate && pip install -e ".[test]"   # once
python -m aerial_mobility.check           # every problem, one line each
python -m aerial_mobility.check A-2       # one problem (A-1 ... A-5, B-1 ... B-3)
```

It runs the public tests and prints one line per problem: the public points earned
(`A-1  3 / 3  all 5 public tests pass`), `not started` while the problem's functions still
raise `NotImplementedError`, or the first thing to fix: the function, the input it was
given (state, time, gains), the first quantity that differs, expected against got, and for
a run the step at which it departs from the reference. Your functions are compared with
values tabulated from the reference solution (`tests/data/`), one problem at a time: a
slip in A-1 never shows up in A-2's line. The public tests carry part of each problem's
points; the hidden tests used at grading check the same functions at other states, gains
and times, so a problem whose public tests all pass has no kind of mistake left that the
grade looks for. It always exits with status 0.

## What to complete

| problem | points | function to complete | file |
|---|---:|---|---|
{rows}

Each function's docstring states the problem, the equations and a hint. Run a question with
`python 2d.py N` / `python quadrotor.py N` (N = 1 is the model printout to compare with the
assignment sheet); `--help` lists every option. A question whose function is not completed
yet stops with one line naming the problem, the function and the file:line to edit.

## The tests with pytest

- `pytest -m A2` runs one problem's tests (markers A1 ... A5, B1 ... B3), `pytest` all of
  them; a problem not started is skipped with one line (`Problem A-2: not started ...`).
- the tests without a marker check the tools around your code (metrics, maths, command
  line) and whole runs of the questions; those that need a problem you have not done yet
  are skipped until you have.

Figures are saved under `figures/`; the meshcat animation opens in the browser (`--no-vis`
to skip it). `--seeds N` and `--sweep` run several seeds or a gain grid one after the other
on your vehicles.
"""


def student_readme(blocks):
    """The student README: per problem, its points and the functions to complete, by file.

    No line numbers: they go stale as soon as a student edits a file.
    """
    from ..problems import POINTS
    order = {problem: i for i, problem in enumerate(POINTS)}
    rows, seen, listed = [], set(), set()
    for b in sorted(blocks, key=lambda b: (order.get(b.problem.split(" ")[0], len(order)),
                                           b.path, b.begin)):
        if (b.problem, b.function) in listed:
            continue
        listed.add((b.problem, b.function))
        base = b.problem.split(" ")[0]
        points = "" if base in seen else POINTS.get(base, "—")
        seen.add(base)
        rows.append(f"| {b.problem} | {points} | `{b.function}` | `{b.path}` |")
    rows.append(f"| total | {sum(POINTS.values())} | | |")
    return STUDENT_README.format(rows="\n".join(rows))


def check_project(root=ROOT):
    """``root``, resolved, if it is a source tree; :class:`ReleaseError` for an installed copy."""
    root = Path(root).resolve()
    missing = [name + ("/" if kind == "dir" else "") for name, kind in PROJECT_TREE.items()
               if not ((root / name).is_dir() if kind == "dir" else (root / name).is_file())]
    if not (root / "aerial_mobility").is_dir():
        missing.insert(0, "aerial_mobility/")
    if missing:
        raise ReleaseError(
            f"{root / 'aerial_mobility'} is not inside a project tree (no {', '.join(missing)} "
            "next to it: an installed copy?); run the release from the instructor's source "
            "checkout (e.g. after `pip install -e .` there)")
    return root


def _same(a, b):
    """Whether the (resolved) paths ``a`` and ``b`` name the same file or directory."""
    if a == b:
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def read_stamp(directory):
    """The format number in ``directory``'s release stamp; :class:`ReleaseError` without one."""
    stamp = Path(directory) / RELEASE_STAMP
    try:
        first = stamp.read_text(encoding="utf-8").split("\n", 1)[0].strip()
    except FileNotFoundError:
        raise ReleaseError(
            f"{directory} was not written by the release (it has no {RELEASE_STAMP}); --force "
            "replaces only a previous release: remove it yourself or choose another OUTDIR"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ReleaseError(f"cannot read the release stamp {stamp} "
                           f"({getattr(exc, 'strerror', None) or exc}); "
                           f"--force does not replace {directory}") from None
    match = STAMP_LINE.fullmatch(first)
    if not match:
        raise ReleaseError(f"{stamp} is not a release stamp (its first line is not "
                           f"'aerial_mobility student release N'); --force does not replace "
                           f"{directory}")
    return int(match.group(1))


def check_outdir(out, force=False, root=ROOT):
    """The resolved directory to write the release to, after every safety check.

    Refuses (:class:`ReleaseError`) an OUTDIR that is the project ``root``, lies inside it
    or contains it (symlinks resolved), that exists and is not a directory, or that is not
    empty -- unless ``force`` is given and a previous release wrote it (its stamp) and it
    holds no ``.git``. Changes nothing.
    """
    if str(out) == "":
        raise ReleaseError("OUTDIR is empty")
    root = Path(root).resolve()
    target = Path(out).resolve()
    if _same(target, root):
        raise ReleaseError(f"OUTDIR {out} is the project {root} itself; "
                           "write the release outside the project")
    if any(_same(parent, root) for parent in target.parents):
        raise ReleaseError(f"OUTDIR {out} lies inside the project {root}; "
                           "write the release outside the project")
    if any(_same(target, parent) for parent in root.parents):
        raise ReleaseError(f"OUTDIR {out} contains the project {root}; "
                           "write the release to a directory of its own")
    existing = next(p for p in (target, *target.parents) if p.exists())
    if not existing.is_dir():
        raise ReleaseError(f"OUTDIR {out} exists and is not a directory" if existing == target
                           else f"OUTDIR {out}: {existing} is not a directory")
    if existing != target:
        return target                                  # a new directory
    try:
        entries = {p.name for p in target.iterdir()}
    except OSError as exc:
        raise ReleaseError(f"cannot list OUTDIR {out} ({exc.strerror})") from None
    if entries and not force:
        if RELEASE_STAMP in entries:
            raise ReleaseError(f"OUTDIR {out} holds a previous release (use --force to "
                               "replace it)")
        raise ReleaseError(f"OUTDIR {out} is not empty and was not written by the release: "
                           "choose another OUTDIR (--force replaces only a previous release)")
    if entries:
        read_stamp(target)
        if ".git" in entries:
            raise ReleaseError(f"OUTDIR {out} holds a .git (your work, not the release's); "
                               "--force does not replace it: choose another OUTDIR")
    return target


def student_files(blocks, root=ROOT):
    """``{relative path: (bytes, mode)}`` of the release's project files, read and checked.

    Stubs replace the solution blocks; the sentence about editing between the markers is
    reworded and any other mention of them is a :class:`MarkerError` (file:line);
    ``pyproject.toml`` loses the instructor packages.
    """
    by_file = _by_file(blocks)
    files = {}
    for rel in project_files(root):
        try:
            data = (root / rel).read_bytes()
            mode = (root / rel).stat().st_mode & 0o777
        except OSError as exc:
            raise ReleaseError(f"cannot read {rel} ({exc.strerror})") from None
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:                     # a binary file: copied as it is
            files[rel] = (data, mode)
            continue
        if rel in by_file:
            text = stub_text(text, by_file[rel])
        if rel == "pyproject.toml":
            text = student_pyproject(text)
        text = reword_markers(text)
        for number, line in enumerate(text.splitlines(), 1):
            if MARKER_MENTION.search(line):
                raise MarkerError(f"{rel}:{number}: mentions the solution markers, which the "
                                  "release removes; reword it for students")
        files[rel] = (text.encode("utf-8"), mode)
    return files


def write_release(out, force=False, root=ROOT):
    """Write the student project to ``out``; return the list of blocks replaced.

    Every check (:func:`check_project`, :func:`check_outdir`, the markers) runs and every
    source is read before anything is written; a refusal raises :class:`ReleaseError`
    (:class:`MarkerError` for the markers). The release is built in a temporary sibling
    of ``out`` and swapped in at the end, so on a failure (an ``OSError``: a full disk, a
    read-only place) ``out`` is as it was.
    """
    root = check_project(root)
    target = check_outdir(out, force, root)
    blocks = all_blocks(root)                      # raises MarkerError before writing
    files = student_files(blocks, root)
    files["README.md"] = (student_readme(blocks).encode("utf-8"), 0o644)
    files["figures/.gitkeep"] = (b"", 0o644)
    files[RELEASE_STAMP] = (f"aerial_mobility student release {RELEASE_FORMAT}\n"
                            "Written by `python -m aerial_mobility.instructor.release`; "
                            "its --force replaces this directory.\n".encode("utf-8"), 0o644)
    with _staged(target) as stage:
        for rel, (data, mode) in files.items():
            _write_file(stage / rel, data, mode)
    return blocks


def _write_file(path, data, mode):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    os.chmod(path, mode)


@contextlib.contextmanager
def _staged(target):
    """Yield a new directory beside ``target``; when the block succeeds it replaces ``target``.

    On any exception the new directory is removed and ``target`` is as it was.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.new-", dir=target.parent))
    try:
        yield stage
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(stage, 0o777 & ~umask)                # mkdtemp made it private
        if not target.exists():
            os.rename(stage, target)
            return
        old = target.parent / f".{target.name}.old-{secrets.token_hex(4)}"
        os.rename(target, old)
        try:
            os.rename(stage, target)
        except BaseException:
            os.rename(old, target)
            raise
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise


def fill_in(out, root=ROOT):
    """Put the solution blocks (and the sentences about the markers the release reworded)
    back into a release at ``out`` (the round trip of the tests).

    Returns the number of blocks restored.
    """
    out = Path(out)
    restored = 0
    for rel, blocks in _by_file(all_blocks(root)).items():
        target = out / rel
        text = target.read_text(encoding="utf-8")
        for original, reworded in rewordings((root / rel).read_text(encoding="utf-8")):
            text = text.replace(reworded, original, 1)
        for block in blocks:
            stub = re.compile(rf"^([ \t]*)# TODO {re.escape(block.placeholder)} .*\n"
                              rf"[ \t]*raise NotImplementedError\({re.escape(repr(block.placeholder))}\)\n",
                              re.M)
            match = stub.search(text)
            if match is None:
                raise MarkerError(f"{rel}: no stub for {block.placeholder}")
            indent = match.group(1)
            solution = f"{indent}{BEGIN}\n" + "".join(l + "\n" for l in block.lines) + f"{indent}{END}\n"
            text = text[:match.start()] + solution + text[match.end():]
            restored += 1
        atomic_write(target, text)
    return restored


def _by_file(blocks):
    by_file = {}
    for b in blocks:
        by_file.setdefault(b.path, []).append(b)
    return by_file


def build_parser():
    parser = argparse.ArgumentParser(
        prog="python -m aerial_mobility.instructor.release",
        description=__doc__.strip().splitlines()[0],
        epilog="OUTDIR must lie outside the project. An existing, non-empty OUTDIR is replaced "
               "only with --force, and only if a previous release wrote it.")
    parser.add_argument("outdir", metavar="OUTDIR",
                        help="directory to write the student project to (outside the project)")
    parser.add_argument("--force", action="store_true",
                        help=f"replace OUTDIR if a previous release wrote it (its {RELEASE_STAMP})")
    parser.add_argument("--gradescope-bundle", metavar="ZIP",
                        help="also write the Gradescope autograder bundle (see gradescope/bundle.py)")
    return parser


def main(argv=None, root=None):
    """The command line; ``root`` (default: this source tree) is the project to release."""
    args = build_parser().parse_args(argv)
    try:
        blocks = write_release(args.outdir, args.force, root=ROOT if root is None else root)
    except ReleaseError as exc:                      # a refusal: nothing was written
        print(f"release: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:                           # a read-only place, a full disk, ...
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"release: error: writing the release failed ({where}{exc.strerror or exc}); "
              f"{args.outdir} is as it was", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"release: interrupted; {args.outdir} is as it was", file=sys.stderr)
        return 130
    problems = sorted({b.problem.split(" ")[0] for b in blocks})
    print(f"student release written to {args.outdir}: {len(blocks)} solution blocks replaced "
          f"({', '.join(problems)})")
    if args.gradescope_bundle:
        from .gradescope import bundle
        return bundle.main([args.gradescope_bundle])
    return 0


if __name__ == "__main__":
    sys.exit(main())
