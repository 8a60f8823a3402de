"""Runs in the trusted test process: the small API of the sandbox (the grading plugin's).

The grade runs two processes. The test process (pytest: the tests, the reference, the
assertions, the results) never imports the student's files: :func:`install` puts an import
hook first that gives it proxies of the student's modules (:mod:`.proxies`), which forward
every read, write and call to a worker (:mod:`.client` starts it; :mod:`.worker` is its
code; :mod:`.jail` isolates it as root; :mod:`.protocol` is what they say). The grader
(root) allocates the grade's uid (:mod:`.account`) and writes the worker's settings
(:mod:`.config`).

Files by who runs them: ``protocol`` both sides; ``config`` the grader; ``jail`` root in
the worker; ``worker`` and ``steps`` the untrusted worker; ``client``, ``proxies`` and this
file the test process; ``account`` root in the grader. The worker loads the package from its folder under
a private name without running this file (:data:`.client.BOOT`).
"""
from .client import STATS, active, count_calls, new_scope, notes, shutdown
from .protocol import ProtocolError, StudentError, WorkerError
from .proxies import install

__all__ = ["STATS", "active", "count_calls", "install", "new_scope", "notes",
           "shutdown", "ProtocolError", "StudentError", "WorkerError"]
