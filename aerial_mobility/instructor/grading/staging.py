"""Runs in the grader (root or the instructor): the grade's folders, laid out before it runs.

Under a private folder of the grade (``am_grade_*``): ``trusted/``, where the tests run (the
student release with its stubs where the student's files go, the hidden tests, the
reference, the sandbox's test-process side and the grading plugin in ``pin/``), and
``jail/``, the worker's (the release's package with the student's files, a private tmp).
"""
import os
import shutil
from pathlib import Path

from .. import release
from ..sandbox.config import WorkerConfig, rlimits
from .intake import ROOT, student_files, submitted_texts

HIDDEN_TESTS = ROOT / "aerial_mobility" / "instructor" / "hidden_tests"
REFERENCE_NAME = "am_reference"
SANDBOX_DIR = Path(__file__).resolve().parents[1] / "sandbox"
PLUGIN_FILE = Path(__file__).resolve().with_name("plugin.py")
#: The names the sandbox package and the plugin have in the test process (pin/).
SANDBOX_NAME, PLUGIN_NAME = "am_sandbox", "am_grading_plugin"

SITECUSTOMIZE = '''"""Grading: every aerial_mobility module comes from the graded copy; the student's
modules are proxies of a worker process (am_sandbox). Also in the scripts the tests run."""
import importlib.machinery, sys
_ROOT = {root!r}
class _Pinned:
    @classmethod
    def find_spec(cls, fullname, path=None, target=None):
        if fullname != "aerial_mobility" and not fullname.startswith("aerial_mobility."):
            return None
        parent = fullname.rpartition(".")[0]
        where = [_ROOT] if not parent else [_ROOT + "/" + parent.replace(".", "/")]
        spec = importlib.machinery.PathFinder.find_spec(fullname, where)
        if spec is None:
            raise ModuleNotFoundError("No module named %r in %s" % (fullname, _ROOT), name=fullname)
        return spec
sys.meta_path.insert(0, _Pinned)
import am_sandbox
am_sandbox.install()
'''


def _copy_tree(src, dst):
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.pyc",
                                                            release.INSTRUCTOR_DIR))


def build_copy(top, submission, hidden):
    """Lay out the grade under ``top`` (root's or the grader's, 0700). Returns
    (project, jail, notes)."""
    texts, notes = submitted_texts(submission)
    trusted = top / "trusted"
    project = trusted / "project"
    release.write_release(project)
    if hidden is not None:
        shutil.copytree(hidden, project / "tests" / "hidden",
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        _copy_tree(ROOT / "aerial_mobility", trusted / "reference" / REFERENCE_NAME)
    pin = trusted / "pin"
    pin.mkdir()
    (pin / "sitecustomize.py").write_text(SITECUSTOMIZE.format(root=str(project)))
    shutil.copytree(SANDBOX_DIR, pin / SANDBOX_NAME,
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    shutil.copyfile(PLUGIN_FILE, pin / f"{PLUGIN_NAME}.py")
    for name in ("home", "tmp"):
        (trusted / name).mkdir()
    jail = top / "jail"
    package = jail / "pkg" / "aerial_mobility"
    package.mkdir(parents=True)
    for path in (project / "aerial_mobility").glob("*.py"):
        (package / path.name).write_bytes(texts.get(f"aerial_mobility/{path.name}",
                                                    path.read_bytes()))
    (jail / "tmp").mkdir()
    return project, jail, notes


def give_jail_to(jail, uid):
    """As root: the jail readable by all, its tmp the grade uid's own."""
    for path in [jail, *jail.rglob("*")]:
        path.chmod(0o755 if path.is_dir() else 0o644)
    os.chown(jail / "tmp", uid, uid)
    (jail / "tmp").chmod(0o700)


def worker_config(project, top, jail, uid, time_limit, bounds=None, served=False):
    """The worker's settings (read by the test process, which starts the workers);
    ``bounds``: the grade's :class:`..sandbox.limits.Bounds` (and the rlimits with them);
    ``served``: the workers start through the class's fork server."""
    student = {Path(rel).name for rel in student_files()}
    preload = sorted(p.stem for p in (project / "aerial_mobility").glob("*.py")
                     if p.name not in student and p.name != "__init__.py")
    isolated = uid is not None
    return WorkerConfig(
        jail=str(jail), uid=uid if isolated else os.getuid(),
        gid=uid if isolated else os.getgid(), isolated=isolated,
        limits={**rlimits(time_limit), **(bounds.rlimits() if bounds else {})},
        preload=tuple(preload), home=str(jail / "tmp"), log=str(top / "trusted" / "worker.log"),
        code=str(top / "trusted" / "pin" / SANDBOX_NAME), project=str(project),
        reply_limit=time_limit, bounds=bounds.config(uid, uid) if bounds else {},
        served=served)
