"""The package's imports run one way: script -> front end -> jobs -> experiments ->
simulation -> vehicles / metrics / trajectories, and for the instructor: command line ->
class grade -> single grade -> sandbox -> protocol; no cycle (seen or hidden: importing
``a.b.c`` runs ``a.b`` too, and no module is loaded by a name built at run time), no import
back up."""
import ast
from pathlib import Path

from conftest import ROOT

PACKAGE = ROOT / "aerial_mobility"

#: Layer of each module (a module imports only modules of lower layers).
LAYERS = {
    "validation": 0, "math_utils": 0, "metrics": 0, "check": 1,
    "trajectories": 1, "quadrotor_2d": 1, "quadrotor": 1,
    "course.files": 0, "course.runs": 2, "course.simulation": 2, "course.tables": 3,
    "course.batch": 3, "course.experiments": 4, "course.sweep": 5, "course.plotting": 5,
    "course.visualize": 6, "course.jobs": 7, "course.cli": 8, "course.report": 8,
    "instructor.vectorized": 3,
    "course.meshcat_server": 0,          # run as a file by visualize: the server process
    # the instructor's grader, by trust level (first lines of its files)
    "problems": 0, "instructor.release": 2, "instructor.mutations": 9,
    "instructor.make_public_data": 3,
    "instructor.sandbox.protocol": 0, "instructor.sandbox.config": 0,
    "instructor.sandbox.jail": 0, "instructor.sandbox.account": 0,
    "instructor.sandbox.limits": 0, "instructor.sandbox.imports": 1,
    "instructor.sandbox.steps": 1, "instructor.sandbox.worker": 2,
    "instructor.sandbox.client": 1,
    "instructor.sandbox.proxies": 2, "instructor.sandbox": 3,
    "instructor.grading.plugin": 0,      # loaded by file name in the test process
    "instructor.grading.options": 4, "instructor.grading.intake": 5,
    "instructor.grading.results": 5, "instructor.grading.staging": 6,
    "instructor.grading.run": 7, "instructor.grading": 8, "instructor.grading.nowork": 9,
    "instructor.gradescope": 0, "instructor.gradescope.bundle": 1,
    "instructor.gradescope.results": 1, "instructor.gradescope.__main__": 2,
    "instructor.gradescope.export": 1,
    "instructor.classgrade.text": 0, "instructor.classgrade.forkserver": 0,
    "instructor.classgrade.submissions": 2, "instructor.classgrade.job": 9,
    "instructor.classgrade.cache": 10, "instructor.classgrade.gradebook": 10,
    "instructor.classgrade.report": 10, "instructor.classgrade.pool": 11,
    "instructor.classgrade.run": 12, "instructor.classgrade.cli": 13,
    "instructor.classgrade": 14, "instructor.grade": 15,
}


def module_name(path):
    rel = path.relative_to(PACKAGE).with_suffix("")
    return ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)


def imports(path):
    """Package modules ``path`` imports (anywhere in the file, functions included)."""
    name = module_name(path)
    package = name.split(".")[:-1] if path.name != "__init__.py" else name.split(".")
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            elif (node.module or "").startswith("aerial_mobility"):
                target = node.module[len("aerial_mobility."):]
            else:
                continue
            for alias in node.names:         # `from . import experiments` names a module
                sub = f"{target}.{alias.name}".strip(".")
                found.add(sub if (PACKAGE / (sub.replace(".", "/") + ".py")).exists()
                          else target)
        elif isinstance(node, ast.Import):
            found |= {a.name[len("aerial_mobility."):] for a in node.names
                      if a.name.startswith("aerial_mobility.")}
    for target in list(found):               # importing a.b.c runs the packages a.b, a
        parts = target.split(".")
        for n in range(1, len(parts)):
            parent = ".".join(parts[:n])
            if not (name + ".").startswith(parent + "."):     # not our own package
                found.add(parent)
    return {f for f in found if f and f != name}


def graph():
    return {module_name(p): imports(p) for p in PACKAGE.rglob("*.py")
            if module_name(p) and not module_name(p).endswith("__init__")}


def test_every_module_has_a_layer_and_imports_only_below_it():
    g = graph()
    unplaced = [m for m in g if m not in LAYERS and not m.startswith("instructor.hidden_tests")
                and m not in ("course", "instructor")]
    assert unplaced == []
    upward = [(m, t) for m, targets in g.items() if m in LAYERS for t in targets
              if t in LAYERS and LAYERS[t] >= LAYERS[m]
              and not (m == "course.batch" and t.startswith("instructor"))]   # optional
    assert upward == []


def test_no_module_is_loaded_by_a_name_built_at_run_time():
    """``importlib.import_module(__package__ + ".x")`` hides an import from the graph."""
    hidden = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(
                    node.func, "id", None)) in ("import_module", "__import__") and node.args:
                text = ast.unparse(node.args[0])
                if module_name(path) == "instructor.sandbox.worker":
                    continue            # the release's modules in the student's worker
                if "__package__" in text or "__name__" in text or "aerial_mobility" in text:
                    hidden.append(f"{module_name(path)}: {ast.unparse(node)}")
    assert hidden == []


def test_no_import_cycle():
    g = graph()
    state = {}

    def visit(m, stack):
        state[m] = "open"
        for t in g.get(m, ()):
            assert state.get(t) != "open", " -> ".join(stack + [m, t])
            if t not in state:
                visit(t, stack + [m])
        state[m] = "done"

    for m in g:
        if m not in state:
            visit(m, [])


def test_student_facing_code_knows_nothing_of_the_machinery():
    g = graph()
    for m in ("quadrotor_2d", "quadrotor", "trajectories", "math_utils", "metrics", "validation"):
        assert {t for t in g[m] if t.startswith(("course", "instructor"))} == set(), m
    course = {m: t for m, t in g.items() if m.startswith("course.")}
    reaching_up = {m for m, t in course.items() if any(x.startswith("instructor") for x in t)}
    assert reaching_up <= {"course.batch"}        # the optional fast path (absent in a release)
    assert not any("course.cli" in t for t in g.values())       # nothing imports the front end
