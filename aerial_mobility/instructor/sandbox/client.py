"""Runs in the trusted test process: the session with the worker (start, requests, callbacks).

:func:`client` is the current worker's :class:`Client`, started on demand (and again after
a crash or a time limit, at most :data:`.config.MAX_RESTARTS` times). A request is one
message; while it waits, the client serves the worker's callbacks (overridden reference
methods, objects of the test). Every wait is bounded; a worker that breaks the protocol,
ends or hangs is killed and the call fails with :class:`.protocol.WorkerError`. Answers are
data: an exception in the student's code becomes a builtin exception only for a short list
of plain types (:data:`.protocol.PLAIN_ERRORS`), else :class:`.protocol.StudentError`.
"""
import os
import signal
import socket
import subprocess
import sys
import types
import weakref

import numpy as np

from .config import CONFIG_ENV, MAX_RESTARTS, WorkerConfig
from .protocol import (PLAIN_ERRORS, STUB, Channel, Codec, Key, Op, ProtocolError,
                       StudentError, Tag, WorkerError, _encode_state)

#: The worker's first code: this package from its folder under a private name, without
#: its ``__init__`` (the test process's side), gone from sys.modules before the student's
#: code runs; then :func:`.worker.main`.
BOOT = ("import importlib, sys, types\n"
        "package = types.ModuleType('am_sandbox')\n"
        "package.__path__ = [sys.argv[1]]\n"
        "sys.modules['am_sandbox'] = package\n"
        "main = importlib.import_module('am_sandbox.worker').main\n"
        "for name in [n for n in sys.modules if n.split('.')[0] == 'am_sandbox']:\n"
        "    del sys.modules[name]\n"
        "del package\n"
        "main(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))\n")
_STATE = {"client": None, "config": None, "generation": 0, "restarts": 0, "scope": 0,
          "tokens": {}, "refs": {}, "notes": [], "factory": None}


def active():
    """Is this process a test process under the grader (student code behind proxies)?"""
    return os.environ.get(CONFIG_ENV) is not None


def config():
    """The grade's :class:`.config.WorkerConfig` (read once)."""
    if _STATE["config"] is None:
        _STATE["config"] = WorkerConfig.load()
    return _STATE["config"]


def notes():
    """What the workers said about their isolation (e.g. no network namespace)."""
    return list(_STATE["notes"])


class Client(Codec):
    """The test process's side of one worker."""

    def __init__(self, channel=None, reply_limit=None):
        """Start a worker (the grade's :func:`config`), or, given ``channel``, talk to one
        that is there already (the protocol's tests: a worker in a thread)."""
        self.generation = _STATE["generation"] = _STATE["generation"] + 1
        self.proc = None
        if channel is None:
            cfg = config()
            reply_limit = cfg.reply_limit
            channel = Channel(self.start(cfg))
        self.reply_limit = float(reply_limit)
        self.channel = channel
        self.next_id = 1
        self.cache = weakref.WeakValueDictionary()
        self.strong = {}
        self.released = []
        self.pending = []                     # attribute writes not sent yet
        self.lent = {}                        # (handle, name) -> a Generator read from a state
        self.epoch = 0                        # bumped whenever the worker may have run code
        self.allow_refs = True
        self.batch_ref = None                 # in a batch: (the Ref class, the op's index)
        self.dead = None
        try:
            hello = self.channel.recv(timeout=self.reply_limit)
        except Exception as exc:
            self.kill(f"the student's process did not start ({exc})")
            raise WorkerError(self.dead) from None
        except BaseException:                 # a time limit meanwhile: that is what it was
            self.kill("the student's process was stopped while it started")
            raise
        info = hello.get(Key.HELLO) if isinstance(hello, dict) else None
        if not isinstance(info, dict):
            self.kill("the student's process did not start")
            raise WorkerError(self.dead)
        for note in info.get(Key.NOTES, []):
            if isinstance(note, str) and note not in _STATE["notes"]:
                _STATE["notes"].append(note[:300])

    def start(self, cfg):
        """The worker process (a fresh Python, its own session); returns our socket."""
        ours, theirs = socket.socketpair()
        env = {"PATH": "/usr/bin:/bin", "LC_ALL": "C.UTF-8", "OMP_NUM_THREADS": "1",
               "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        with open(cfg.log, "ab") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-I", "-c", BOOT, cfg.code, cfg.to_json(),
                 str(theirs.fileno()), "0" if cfg.served else str(os.getpid())],
                pass_fds=(theirs.fileno(),),
                close_fds=True, stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env,
                cwd=cfg.home, start_new_session=True)
        theirs.close()
        return ours

    def kill(self, why):
        self.dead = why
        if self.proc is not None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            self.proc.wait()
        self.channel.sock.close()

    # -- values (the proxies' kinds: :class:`.proxies.ProxyClient`)
    def encode_other(self, x, depth):
        if self.allow_refs and not isinstance(x, (type, types.ModuleType)):
            token = f"o{_STATE['scope']}:{len(_STATE['refs'])}"
            _STATE["refs"][token] = x
            return {Tag.TEST_OBJECT: token, Key.CALLABLE: callable(x)}
        raise TypeError(f"a {type(x).__name__} cannot be passed to the student's code")

    def decode_other(self, v, depth):
        if Tag.TEST_OBJECT in v:
            if v[Tag.TEST_OBJECT] not in _STATE["refs"]:
                raise ProtocolError("an unknown object of the test")
            return _STATE["refs"][v[Tag.TEST_OBJECT]]
        raise ProtocolError("a value of unknown kind")

    def install_state(self, proxy, state):
        """Keep the state of ``proxy`` the worker sent (the proxies' side does)."""
        return None

    def raise_error(self, info):
        if not isinstance(info, dict):
            raise ProtocolError("a malformed error")
        name, message = str(info.get(Key.TYPE, "?"))[:100], str(info.get(Key.MESSAGE, ""))[:2000]
        where = info.get(Key.WHERE)
        suffix = f" [{where}]" if isinstance(where, str) and where else ""
        if info.get(Key.PLAIN) is True:
            if name == "NotImplementedError" and STUB.match(message):
                raise NotImplementedError(message)
            if name == "InvalidValue":
                from aerial_mobility.validation import InvalidValue
                raise InvalidValue(str(info.get(Key.ATTRIBUTE, ""))[:200], message)
            if name in PLAIN_ERRORS:
                raise PLAIN_ERRORS[name](message + suffix)
        raise StudentError(f"{name}: {message}{suffix}")

    # -- the loop
    def request(self, op, target=None, **fields):
        if self.dead:
            raise WorkerError(self.dead)
        message = {Key.OP: op, Key.ID: self.next_id, **fields}
        self.next_id += 1
        key = f"{op}:{fields.get('name')}" if op == Op.GETATTR else op
        STATS[key] = STATS.get(key, 0) + 1
        if self.released:
            message[Key.RELEASED], self.released = self.released, []
        self.flush(message)
        settings = np.geterr()
        if settings != _DEFAULT_ERR:
            message[Key.NUMPY] = settings
        try:
            self.channel.send(message)
            ok, value = self.wait(message[Key.ID], op, target)
        except (ProtocolError, EOFError, TimeoutError, OSError) as exc:
            self.kill(f"the student's process failed: {exc}")
            raise WorkerError(self.dead) from None
        except BaseException as exc:     # a time limit in the middle: out of step, so ended
            self.kill(f"the student's process was stopped ({type(exc).__name__})")
            raise
        if not ok:
            raise value
        return value

    def flush(self, message):
        """Queued attribute writes (and the state of lent generators) go with ``message``."""
        for (h, name), generator in self.lent.items():
            self.pending.append([h, name, {Tag.GENERATOR: _encode_state(generator.bit_generator.state)}])
        self.lent.clear()
        if self.pending:
            message[Key.SETS], self.pending = self.pending, []

    def wait(self, ident, op, target=None):
        """``(True, value)`` or ``(False, exception to raise)`` for the answer to ``ident``,
        serving the worker's callbacks meanwhile."""
        while True:
            message = self.channel.recv(timeout=self.reply_limit)
            if Key.OP in message:
                STATS["callback"] = STATS.get("callback", 0) + 1
                self.epoch += 1
                if Key.STATE in message:
                    self.install_state(_STATE["tokens"].get(message.get(Key.TOKEN)),
                                       self.decode(message[Key.STATE]))
                reply = self.callback(message)
                self.flush(reply)
                self.channel.send(reply)
                continue
            if message[Key.ID] != ident:
                raise ProtocolError("an answer out of turn")
            if op != Op.STATE and not message.get(Key.PURE):
                self.epoch += 1
            if Key.STATE in message and Key.ERROR not in message:
                state = self.decode(message[Key.STATE])
                if message.get(Key.STATE_OF) == Key.RESULT_STATE:
                    value = self.decode(message.get(Key.RESULT))
                    self.install_state(value, state)
                    return True, value
                self.install_state(target, state)
            if Key.ERROR in message:
                try:
                    self.raise_error(message[Key.ERROR])
                except ProtocolError:
                    raise
                except Exception as exc:
                    if Key.INDEX in message:              # a batch: op k raised
                        index, results = message[Key.INDEX], message.get(Key.RESULTS)
                        if type(index) is not int or not isinstance(results, list) or \
                                len(results) != index:
                            raise ProtocolError("a malformed failure of a batch") from None
                        exc.batch_index, exc.batch_results = index, self.decode(results)
                        step, part = message.get(Key.STEP), message.get(Key.PART)
                        if step is not None or part is not None:     # in a steps op
                            if type(step) is not int or type(part) is not int:
                                raise ProtocolError("a malformed failure of a batch") \
                                    from None
                            exc.batch_step, exc.batch_part = step, part
                    return False, exc
            return True, self.decode(message.get(Key.RESULT))

    def callback(self, message):
        """The worker asks for an overridden method of an object made in this test."""
        ident = message[Key.ID]
        if message.get(Key.OP) != Op.CALLBACK:
            raise ProtocolError("a request the worker may not make")
        name = message.get(Key.NAME)
        if Key.REF in message:                          # an object the test passed
            target = _STATE["refs"].get(message.get(Key.REF))
            if target is None or not isinstance(name, str) or (
                    name.startswith("_") and name != "__call__"):
                return _refused(ident)
        else:                                         # an overridden method
            target = _STATE["tokens"].get(message.get(Key.TOKEN))
            if target is None or name not in getattr(target, "_am_ov", ()):
                return _refused(ident)
        args, kwargs = self.decode(message.get(Key.ARGS, [])), self.decode(message.get(Key.KWARGS))
        if kwargs is None:
            kwargs = {}
        if not isinstance(args, list) or not isinstance(kwargs, dict) or \
                not all(isinstance(k, str) for k in kwargs):
            raise ProtocolError("malformed callback arguments")
        try:
            if Key.REF in message:
                if name == "__call__":
                    result = target(*args, **kwargs)
                else:
                    result = getattr(target, name)
                    self.allow_refs = callable(result)      # a method: callable in turn
            else:
                result = getattr(type(target), name)(target, *args, **kwargs)
                self.allow_refs = False
            try:
                return {Key.ID: ident, Key.RESULT: self.encode(result)}
            finally:
                self.allow_refs = True
        except Exception as exc:
            return {Key.ID: ident, Key.ERROR: {Key.TYPE: type(exc).__name__, Key.MESSAGE: str(exc)[:2000],
                                       Key.PLAIN: type(exc) in PLAIN_ERRORS.values()}}


def _refused(ident):
    return {Key.ID: ident, Key.ERROR: {Key.TYPE: "RuntimeError", Key.PLAIN: True,
                               Key.MESSAGE: "callback refused (not an object of this test)"}}


STATS = {}          # requests by kind (sent by this test process)
_DEFAULT_ERR = {"divide": "warn", "over": "warn", "under": "ignore", "invalid": "warn"}


def client():
    """The current worker (started, or restarted after a failure, on demand)."""
    current = _STATE["client"]
    if current is None or current.dead:
        if _STATE["restarts"] >= MAX_RESTARTS:
            raise WorkerError(f"the student's process failed {MAX_RESTARTS} times: "
                              "no more attempts")
        _STATE["restarts"] += 1
        _STATE["client"] = current = _STATE["factory"]()
    return current


def shutdown():
    current = _STATE["client"]
    if current is not None and not current.dead:
        current.kill("shut down")
    _STATE["client"] = None


def new_scope():
    """A new test: callbacks for objects of the previous tests are refused from now on."""
    _STATE["scope"] += 1
    _STATE["tokens"].clear()
    _STATE["refs"].clear()


def count_calls(names):
    """Count the worker's top-level calls of library functions (``names``: 'control.lqr',
    ...) from now on; returns a function that reads the count. The student's own process
    counts: a property of the student's code it could misreport, never a verdict."""
    client().request(Op.SPY, names=[str(n) for n in names])

    def read():
        value = client().request(Op.SPY_READ)
        return value if type(value) is int else 0
    return read

