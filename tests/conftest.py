"""Shared helpers: run the two scripts as a student would (in a scratch directory), the
problem markers (weights, time limits, problems not started) and the results channel that
``python -m aerial_mobility.check`` and the grader read. The grader adds its own plugin
(the sandbox, the grade's records: ``aerial_mobility/instructor/grading/plugin.py``)."""
import importlib.machinery
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------- the project's own package
class _PinnedPackage:
    """Import ``aerial_mobility`` and every module of it from ROOT, never from another
    installed copy (an editable install elsewhere would otherwise supply the modules that
    ROOT lacks, e.g. the instructor-only ones in a student release)."""

    @classmethod
    def find_spec(cls, fullname, path=None, target=None):
        if fullname != "aerial_mobility" and not fullname.startswith("aerial_mobility."):
            return None
        parent = fullname.rpartition(".")[0]
        where = [str(ROOT)] if not parent else [str(ROOT / Path(*parent.split(".")))]
        spec = importlib.machinery.PathFinder.find_spec(fullname, where)
        if spec is None:
            raise ModuleNotFoundError(f"No module named {fullname!r} in {ROOT}", name=fullname)
        return spec


if str(ROOT) not in sys.path[:1]:
    sys.path.insert(0, str(ROOT))
sys.meta_path.insert(0, _PinnedPackage)
#: The grader's plugin (loaded by the grader only, with -p): present under the grader.
GRADING_PLUGIN = "am_grading_plugin"


def run_script(script, *args, cwd, timeout=300):
    """Run ``python <script> args`` with ``cwd`` as working directory; stdin closed."""
    extra = os.environ.get("PYTHONPATH")
    env = dict(os.environ, MPLBACKEND="Agg",
               PYTHONPATH=os.pathsep.join([str(ROOT)] + ([extra] if extra else [])))
    env.pop("DISPLAY", None)
    proc = subprocess.run([sys.executable, str(ROOT / script), *map(str, args)],
                          cwd=cwd, env=env, capture_output=True, text=True,
                          stdin=subprocess.DEVNULL, timeout=timeout)
    sys.stderr.write(proc.stderr)          # captured by pytest: shown (and parsed) on failure
    return proc


@pytest.fixture
def run(tmp_path):
    """``run("2d.py", "2", "--no-vis")`` -> CompletedProcess, working in tmp_path."""
    return lambda script, *args, **kw: run_script(script, *args, cwd=tmp_path, **kw)


# ----------------------------------------------------------------- grading
# A test of a student problem carries its marker with an explicit weight (points):
#     @pytest.mark.A2(weight=1.5)           optional: timeout=SECONDS (default below)
# `pytest -m A2` checks Problem A-2. Markers go only on tests of the student's own
# functions; tests of the tools around them (meshcat, terminals, Chromium, the command
# line) carry none. An unmarked test that needs a problem not implemented yet is skipped.
def _problems():
    """``aerial_mobility/problems.py`` (the one list of problems), loaded by its path: importing
    the package would import the student's files before any test runs."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("_am_problems",
                                                  ROOT / "aerial_mobility" / "problems.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


PROBLEMS = _problems()
PROBLEM_MARKERS = tuple(PROBLEMS.marker(p) for p in PROBLEMS.PROBLEMS)
DEFAULT_TIMEOUT = 60.0            # seconds per graded test (an endless loop loses that test)
STUB = re.compile(r"Problem ([AB]-\d)(?: \(([^)]+)\))?: complete ([\w.]+)(?: \(([^)]+)\))?")
#: Set by the grader: the file descriptor of its results pipe.
CHANNEL_ENV = "AM_GRADE_FD"
#: Set by the grader (--test-time-limit): at most this many seconds per graded test.
LIMIT_ENV = "AM_GRADE_TEST_LIMIT"
#: Set by ``python -m aerial_mobility.check``: results on the channel, but a student's run
#: (problems not started are skipped, failures carry their whole message).
CHECK_ENV = "AM_CHECK"
#: The stubs of each problem in the student release (tests/data/stubs.json).
STUBS_FILE = ROOT / "tests" / "data" / "stubs.json"


class TestTimeLimit(BaseException):
    """A graded test ran past its time limit (a BaseException, so that neither the test
    nor hypothesis takes it for an ordinary failure to retry)."""


def problem_of(item):
    """``(marker name, weight, timeout)`` of a graded test, or None."""
    marks = [m for m in item.iter_markers() if m.name in PROBLEM_MARKERS]
    if not marks:
        return None
    if len({m.name for m in marks}) > 1:
        raise pytest.UsageError(f"{item.nodeid}: graded for several problems "
                                f"{sorted({m.name for m in marks})}")
    mark = marks[0]
    weight = mark.kwargs.get("weight", mark.args[0] if mark.args else None)
    if not isinstance(weight, (int, float)) or weight <= 0:
        raise pytest.UsageError(f"{item.nodeid}: @pytest.mark.{mark.name} needs a positive "
                                "weight, e.g. @pytest.mark.A2(weight=1.5)")
    limit = float(mark.kwargs.get("timeout", DEFAULT_TIMEOUT))
    cap = os.environ.get(LIMIT_ENV)              # the grader may shorten every limit
    return mark.name, float(weight), min(limit, float(cap)) if cap else limit


def pytest_configure(config):
    config.addinivalue_line("markers", "uses(*problems): an ungraded test that needs these "
                                       "problems' functions (skipped while they are stubs)")
    config.addinivalue_line("markers", "slow: an end-to-end check of minutes (run by the "
                                       "plain `pytest` like every other test)")
    for name in PROBLEM_MARKERS:
        config.addinivalue_line(
            "markers", f"{name}(weight, timeout=None): a test of Problem {name[0]}-{name[1]} "
                       "worth `weight` points")
    fd = os.environ.pop(CHANNEL_ENV, None)        # not passed on to the scripts tests run
    checking = os.environ.pop(CHECK_ENV, None) == "1"
    config.stash[_GRADING] = (fd is not None or bool(os.environ.get("AM_GRADING"))) and not checking
    config.stash[_CHECKING] = checking
    if fd is not None:
        _grading_profile()
        config.pluginmanager.register(ResultsChannel(fd), "am_results")


def pytest_unconfigure(config):
    channel = config.pluginmanager.get_plugin("am_results")
    if channel is not None:
        channel.close()


class ResultsChannel:
    """The one writer of the results channel: one JSON object per line on the grader's (or
    ``check``'s) pipe. The grader's plugin writes through it too (plugin ``am_results``)."""

    problem_markers = PROBLEM_MARKERS    # for the grader's plugin: which tests are graded

    def __init__(self, fd):
        self.file = os.fdopen(int(fd), "w", buffering=1)
        os.set_inheritable(self.file.fileno(), False)

    def send(self, **record):
        if not self.file.closed:
            self.file.write(json.dumps(record) + "\n")

    def close(self):
        self.file.close()


_GRADING = pytest.StashKey[bool]()
_CHECKING = pytest.StashKey[bool]()
_NOT_STARTED = pytest.StashKey[dict]()
_WAITING = pytest.StashKey[set]()


def _grading_profile():
    """Under the grader, hypothesis skips its 'explain' phase: it re-runs a failing test under
    a tracer to annotate the failure (on a stub, 85 % of the grade's time); the outcome and
    the shrunk example, hence the reason, are the same."""
    try:
        from hypothesis import Phase, settings
    except ImportError:
        return
    settings.register_profile("am_grading", phases=[p for p in Phase if p.name != "explain"])
    settings.load_profile("am_grading")


def _send(config, **record):
    channel = config.pluginmanager.get_plugin("am_results")
    if channel is not None:
        channel.send(**record)


def _unfinished_problems():
    """Problems whose stubs are still in the package ('A-2', ...), read from the sources."""
    found = set()
    for path in (ROOT / "aerial_mobility").glob("*.py"):
        for match in re.finditer(r'raise NotImplementedError\([\'"]Problem ([AB]-\d)',
                                 path.read_text(encoding="utf-8")):
            found.add(match.group(1))
    return found


def not_started_problems():
    """``{problem: 'complete F in FILE, ...'}`` for each problem whose every stub still
    raises (read from the student's sources; a student's run only, never a grade)."""
    import json
    try:
        stubs = json.loads(STUBS_FILE.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    texts, found = {}, {}
    for problem, entries in stubs.items():
        for entry in entries:
            if entry["file"] not in texts:
                try:
                    texts[entry["file"]] = (ROOT / entry["file"]).read_text(encoding="utf-8")
                except OSError:
                    texts[entry["file"]] = ""
        if entries and all(f"raise NotImplementedError({e['placeholder']!r})" in texts[e["file"]]
                           or f'raise NotImplementedError("{e["placeholder"]}")' in texts[e["file"]]
                           for e in entries):
            found[problem] = ", ".join(f"{e['function']} in {e['file']}" for e in entries)
    return found


def pytest_collection_modifyitems(config, items):
    unfinished = None
    not_started = {} if config.stash.get(_GRADING, False) else not_started_problems()
    config.stash[_NOT_STARTED] = {}
    for item in items:
        info = problem_of(item)                    # a graded test without weight: usage error
        if info and f"{info[0][0]}-{info[0][1]}" in not_started:
            problem = f"{info[0][0]}-{info[0][1]}"
            config.stash[_NOT_STARTED].setdefault(problem, [not_started[problem], 0])[1] += 1
            item.add_marker(pytest.mark.skip(
                reason=f"Problem {problem} not started (complete {not_started[problem]})"))
            continue
        uses = item.get_closest_marker("uses")     # an ungraded test that needs these problems
        if uses is not None:
            unfinished = _unfinished_problems() if unfinished is None else unfinished
            missing = [f"{p[0]}-{p[1]}" for p in uses.args if f"{p[0]}-{p[1]}" in unfinished]
            if missing:
                item.add_marker(pytest.mark.skip(
                    reason=f"needs Problem {', '.join(missing)} (not implemented yet)"))


def pytest_collection_finish(session):
    graded = {}
    for item in session.items:
        info = problem_of(item)
        if info:
            graded[item.nodeid] = {"problem": f"{info[0][0]}-{info[0][1]}", "weight": info[1]}
    _send(session.config, collected=graded)


@pytest.fixture
def solver_calls(monkeypatch, pytestconfig):
    """``solver_calls("control.lqr", ...)`` -> a function returning how many top-level calls
    of these library functions the student's code made since (the worker counts them when
    graded; here they are patched with monkeypatch)."""
    def start(*names):
        grader = pytestconfig.pluginmanager.get_plugin(GRADING_PLUGIN)
        if grader is not None:
            return grader.count_calls(names)
        import importlib
        calls, depth = [], [0]
        for dotted in names:
            module_name, _, attr = dotted.rpartition(".")
            module = importlib.import_module(module_name)
            real = getattr(module, attr)

            def counted(*args, _real=real, **kwargs):
                if depth[0] == 0:                  # control.lqr calls scipy's solver inside
                    calls.append(1)
                depth[0] += 1
                try:
                    return _real(*args, **kwargs)
                finally:
                    depth[0] -= 1
            monkeypatch.setattr(module, attr, counted)
        return lambda: len(calls)
    return start


def _alarm(signum, frame):
    raise TestTimeLimit("time limit reached")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    """A graded test gets its own time limit (SIGALRM; the main thread only)."""
    info = problem_of(item)
    if info is None or not hasattr(signal, "setitimer"):
        yield
        return
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, info[2], 1.0)   # again every 1 s if swallowed
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


#: At most this many characters of a failure's reason go to the results (the grade, its
#: JSON and Gradescope); a longer one is cut at the end of a paragraph (or of a line).
REASON_LIMIT = 8000


def _reason(report):
    """What the failure says, whole: the paragraph(s) the test's own message formats
    (``pytest.fail(..., pytrace=False)``, a skip's reason), or an assertion's "E" lines; cut
    only at a paragraph's (or a line's) end past :data:`REASON_LIMIT` characters."""
    if isinstance(report.longrepr, tuple):             # a skip: (file, line, reason)
        text = str(report.longrepr[2]).removeprefix("Skipped: ")
    else:
        text = str(report.longrepr) if report.longrepr is not None else ""
        lines = [line[1:].strip() for line in text.splitlines() if line.startswith("E ")]
        if lines:
            text = "\n".join(lines)
    text = text.strip()
    if len(text) <= REASON_LIMIT:
        return text
    cut = text.rfind("\n\n", 0, REASON_LIMIT)
    cut = cut if cut > 0 else text.rfind("\n", 0, REASON_LIMIT)
    cut = cut if cut > 0 else REASON_LIMIT
    return text[:cut].rstrip() + f"\n(... {len(text) - cut} more characters)"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A test that hits a stub reports 'Problem A-2 not implemented yet' as its reason;
    an ungraded one (a test of the tools around the student's code) is then skipped."""
    outcome = yield
    report = outcome.get_result()
    info = problem_of(item)
    if report.failed and call.excinfo is not None:
        if call.excinfo.errisinstance(TestTimeLimit):
            report.longrepr = (f"time limit of {info[2]:g} s reached (an endless loop?)"
                               if info else "time limit reached")
        else:
            text = "\n".join([str(call.excinfo.value), str(report.longrepr)]
                             + [content for _, content in report.sections])
            match = STUB.search(text)
            if match:
                where = f", {match.group(4)}" if match.group(4) else ""
                reason = (f"Problem {match.group(1)} not implemented yet "
                          f"(complete {match.group(3)}{where})")
                if info is None:
                    report.outcome = "skipped"
                    report.longrepr = (str(item.path), item.location[1] or 0,
                                       f"Skipped: needs {reason}")
                else:
                    report.longrepr = reason
    if info and (report.when == "call" or (report.when == "setup" and not report.passed)
                 or (report.when == "teardown" and report.failed)):
        record = dict(nodeid=item.nodeid, when=report.when, outcome=report.outcome,
                      reason="" if report.passed else _reason(report))
        if item.config.stash.get(_CHECKING, False) and not report.passed:
            record["message"] = _message(report)
        _send(item.config, **record)


def _message(report):
    """The failure's message for ``check``: the first paragraph of the reason, or the
    assertion's 'E' lines (at most 1000 characters)."""
    if isinstance(report.longrepr, tuple):             # a skip: (file, line, reason)
        return str(report.longrepr[2]).removeprefix("Skipped: ")[:1000]
    text = str(report.longrepr) if report.longrepr is not None else ""
    lines = [l[1:].strip() for l in text.splitlines() if l.startswith("E ")]
    if not lines:
        lines = text.strip().split("\n\n")[0].splitlines()
    return " ".join(l.strip() for l in lines if l.strip())[:1000]


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """One line per problem not started (its tests are skipped, not failed)."""
    for problem, (functions, count) in sorted(config.stash.get(_NOT_STARTED, {}).items()):
        tests = f"its {count} tests" if count != 1 else "its test"
        terminalreporter.write_line(f"Problem {problem}: not started, {tests} skipped "
                                    f"(complete {functions})")
    waiting = set()
    for report in terminalreporter.stats.get("skipped", []):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else ""
        if "needs Problem" in reason:
            waiting.add(report.nodeid)
            found = re.findall(r"[AB]-\d", reason)
            config.stash.setdefault(_WAITING, set()).update(found)
    if waiting:
        terminalreporter.write_line(
            f"{len(waiting)} tests of the tools around your code wait for problems not done yet "
            f"({', '.join(sorted(config.stash.get(_WAITING, set())))})")
