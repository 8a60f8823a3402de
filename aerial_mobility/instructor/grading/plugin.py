"""Runs in the trusted test process (the graded pytest): the grader's pytest plugin.

Loaded by the grader only (``-p am_grading_plugin``, this file copied next to the sandbox
package into the grade's ``pin/``); the students' ``tests/conftest.py`` knows nothing of
it. It puts the sandbox's import hook in place (the student's modules are proxies of a
worker), starts a new callback scope per test, fails a graded test that the code under test
skipped, and at the end adds the sandbox's notes and where every module was imported from
to the results channel (conftest's writer, registered as the plugin ``am_results``).
Standard library, pytest and the sandbox package only.
"""
import os
import signal
import sys

import pytest

import am_sandbox
from am_sandbox import limits, proxies

NAME = "am_grading_plugin"   # its name as a plugin (conftest asks for it by this name)


def send(config, **record):
    """A record on the results channel (conftest's writer)."""
    writer = config.pluginmanager.get_plugin("am_results")
    if writer is not None:
        writer.send(**record)


def pytest_configure(config):
    am_sandbox.install()                  # first in sys.meta_path (again)


def count_calls(names):
    """The ``solver_calls`` fixture's counter: the worker counts (see the sandbox)."""
    return am_sandbox.count_calls(names)


def pytest_runtest_setup(item):
    am_sandbox.new_scope()                # callbacks only for objects this test makes


def pytest_runtest_teardown(item):
    if os.environ.get("AM_SANDBOX_STATS"):
        with open(os.environ["AM_SANDBOX_STATS"], "a") as f:
            print(f"{item.nodeid}: {dict(am_sandbox.STATS)}", file=f)
        am_sandbox.STATS.clear()


@pytest.hookimpl(hookwrapper=True, trylast=True)
def pytest_runtest_call(item):
    """A graded test's time limit counts CPU seconds (the test process's and the student's
    processes', :func:`am_sandbox.proxies.cpu_clock`), so a busy machine costs no points.
    Innermost wrapper: conftest's has armed its alarm for the limit; a watchdog takes the
    alarm over and calls conftest's handler (which ends the test) once the limit's CPU
    seconds are used, or once the test is stuck (``limits.STUCK_FACTOR`` times the limit
    of wall clock)."""
    left, _ = signal.getitimer(signal.ITIMER_REAL)
    alarm = signal.getsignal(signal.SIGALRM)
    if left <= 0 or not callable(alarm):
        yield
        return
    with limits.watchdog(proxies.cpu_clock(), left, lambda what: alarm(signal.SIGALRM, None),
                         restore=False):
        yield


@pytest.hookimpl(hookwrapper=True, trylast=True)
def pytest_runtest_makereport(item, call):
    """pytest.skip from graded code (the student's, through a proxy) is a failure. Innermost
    wrapper: conftest's sees (and sends) the report as changed here."""
    outcome = yield
    report = outcome.get_result()
    channel = item.config.pluginmanager.get_plugin("am_results")
    markers = channel.problem_markers if channel is not None else ()
    graded = any(m.name in markers for m in item.iter_markers())
    if graded and report.when == "call" and report.skipped:
        report.outcome = "failed"
        report.longrepr = "skipped during the test (pytest.skip in the code under test?): failed"


@pytest.hookimpl(tryfirst=True)
def pytest_unconfigure(config):
    """The results are all sent (the session's summary is written too): the channel closes
    first, so that the grader, which reads it to its end, need not wait for pytest's own
    cleanup (a garbage collection, the interpreter's teardown) before it ends the process."""
    sys.stdout.flush()
    sys.stderr.flush()
    channel = config.pluginmanager.get_plugin("am_results")
    if channel is not None:
        channel.close()


@pytest.hookimpl(tryfirst=True)
def pytest_sessionfinish(session):
    """For the grader: the sandbox's notes, and where each module of the package came from."""
    send(session.config, sandbox_notes=am_sandbox.notes())
    am_sandbox.shutdown()
    modules = {name: getattr(module, "__file__", None) for name, module in list(sys.modules.items())
               if name == "aerial_mobility" or name.startswith("aerial_mobility.")}
    send(session.config, modules=modules, done=True)
