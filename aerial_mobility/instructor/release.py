"""Write the student release: the same project with every solution block replaced by a stub.

    python -m aerial_mobility.instructor.release OUTDIR [--force]

Solution code is marked in the source with ``# BEGIN SOLUTION`` / ``# END SOLUTION``
(nbgrader's convention). Each block must sit in a function whose docstring names
its problem ("Problem A-2: ..."); in the release the block becomes

    raise NotImplementedError("Problem A-2: complete Quadrotor_2D.cascaded_control")

Instructor-only files (the vectorised batch code, which holds every control law,
its agreement test, the report test, this tool and its test, benchmarks) are left
out; everything else is copied, and the README is replaced by one for students.
"""
import argparse
import ast
import re
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

BEGIN, END = "# BEGIN SOLUTION", "# END SOLUTION"
PROBLEM = re.compile(r"Problem ([AB]-\d)(?: \(([^)]+)\))?")
ROOT = Path(__file__).resolve().parents[2]

INCLUDE = ("aerial_mobility", "tests", "2d.py", "quadrotor.py", "pyproject.toml")
#: Directories named so hold instructor-only code and tests; the release leaves them out.
INSTRUCTOR_DIR = "instructor"


class MarkerError(ValueError):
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
    lines = Path(path).read_text(encoding="utf-8").splitlines(keepends=True)
    for block in sorted(blocks, key=lambda b: b.begin, reverse=True):
        marker = lines[block.begin - 1]
        indent = marker[:len(marker) - len(marker.lstrip())]
        lines[block.begin - 1:block.end] = [
            f"{indent}# TODO {block.placeholder} (the assignment's '...')\n",
            f"{indent}raise NotImplementedError({block.placeholder!r})\n"]
    return "".join(lines)


def release_line(block, file_blocks):
    """The line of ``block``'s ``raise`` in the stubbed file (earlier blocks shrink to 2 lines)."""
    shift = sum((b.end - b.begin + 1) - 2 for b in file_blocks if b.begin < block.begin)
    return block.begin - shift + 1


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

## Set up

```bash
pip install -e ".[test]"
```

## What to complete

| problem | function | file |
|---|---|---|
{rows}

Each function's docstring states the problem, the equations and a hint. Run a question with
`python 2d.py N` / `python quadrotor.py N` (N = 1 is the model printout to compare with the
assignment sheet); `--help` lists every option. A question whose function is not completed
yet stops with one line naming the problem, the function and the file:line to edit.

## Check your work

- one problem: `pytest -m A2` (markers A1 ... A5, B1 ... B3); an unfinished problem's tests
  report "Problem A-2 not implemented yet".
- everything: `pytest` (the points per problem: A-1 to A-5: 10 each; B-1 15, B-2 20, B-3 15).
- the tests without a marker check the tools around your code (metrics, maths, command line);
  they pass from the start.

Figures are saved under `figures/`; the meshcat animation opens in the browser (`--no-vis`
to skip it). `--seeds N` and `--sweep` run several seeds or a gain grid one after the other
on your vehicles.
"""


def write_release(out, force=False, root=ROOT):
    """Write the student project to ``out``; return the list of blocks replaced."""
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not force:
        raise FileExistsError(f"{out} is not empty (use --force to overwrite it)")
    blocks = all_blocks(root)                      # raises MarkerError before writing
    if force and out.exists():
        shutil.rmtree(out)
    by_file = _by_file(blocks)
    for rel in project_files(root):
        target = out / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        if rel in by_file:
            target.write_text(stub_source(root / rel, by_file[rel]), encoding="utf-8")
        else:
            shutil.copy2(root / rel, target)
    (out / "figures").mkdir(exist_ok=True)
    (out / "figures" / ".gitkeep").touch()
    rows = []
    for b in sorted(blocks, key=lambda b: (b.problem, b.path, b.begin)):
        if not rows or rows[-1][:2] != (b.problem, b.function):
            rows.append((b.problem, b.function, f"`{b.path}:{release_line(b, by_file[b.path])}`"))
    (out / "README.md").write_text(STUDENT_README.format(
        rows="\n".join(f"| {p} | `{f}` | {where} |" for p, f, where in rows)), encoding="utf-8")
    return blocks


def fill_in(out, root=ROOT):
    """Put the solution blocks back into a release at ``out`` (the round trip of the tests).

    Returns the number of blocks restored.
    """
    out = Path(out)
    restored = 0
    for rel, blocks in _by_file(all_blocks(root)).items():
        target = out / rel
        text = target.read_text(encoding="utf-8")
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
        target.write_text(text, encoding="utf-8")
    return restored


def _by_file(blocks):
    by_file = {}
    for b in blocks:
        by_file.setdefault(b.path, []).append(b)
    return by_file


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m aerial_mobility.instructor.release",
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument("outdir", help="directory to write the student project to")
    parser.add_argument("--force", action="store_true", help="overwrite a non-empty OUTDIR")
    parser.add_argument("--gradescope-bundle", metavar="ZIP",
                        help="also write the Gradescope autograder bundle (see gradescope.py)")
    args = parser.parse_args(argv)
    try:
        blocks = write_release(args.outdir, args.force)
    except (FileExistsError, MarkerError) as exc:
        print(f"release: error: {exc}", file=sys.stderr)
        return 2
    problems = sorted({b.problem.split(" ")[0] for b in blocks})
    print(f"student release written to {args.outdir}: {len(blocks)} solution blocks replaced "
          f"({', '.join(problems)})")
    if args.gradescope_bundle:
        from . import gradescope
        return gradescope.main([args.gradescope_bundle])
    return 0


if __name__ == "__main__":
    sys.exit(main())
