"""The sandbox's protocol, codec, proxies and batches, over a socket pair in this process:
a worker (:class:`sandbox.worker.Worker`) serves in a thread, the test process's client
and proxies talk to it. No root, no jail, no second Python: what needs those is in
test_sandbox.py."""
import json
import socket
import sys
import threading
import types

import numpy as np
import pytest

import aerial_mobility.validation  # noqa: F401  (the worker's plain errors include its own)
from aerial_mobility.instructor.sandbox import client as session, protocol, proxies, worker
from aerial_mobility.instructor.sandbox.protocol import (Channel, Codec, ProtocolError,
                                                          StudentError, WorkerError)

STUDENT = "am_test_student"          # a module of this test, served as a student's module
SOURCE = '''
import numpy as np


class Robot:
    def __init__(self, n=2):
        self.x = np.zeros(n)
        self.k = 1.0
        self.calls = 0
        self.rng = np.random.default_rng(1)

    def step(self, u):
        self.calls += 1
        self.x = self.x + self.k * np.asarray(u, float)
        return self.x.copy()

    def noisy(self):
        return self.rng.standard_normal(3)

    def twice(self, u):
        self.step(u)
        return self.step(u)

    def fail(self, kind):
        if kind == "value":
            raise ValueError("bad value")
        if kind == "stub":
            raise NotImplementedError("Problem A-2: complete Robot.fail")
        if kind == "exit":
            raise SystemExit(3)
        class Weird(Exception):
            pass
        raise Weird("odd")

    @property
    def norm(self):
        return float(np.linalg.norm(self.x))


def add(a, b):
    return a + b
'''


class Ref:
    """tests/sequence.py's reference to an earlier op's result (the contract's shape)."""

    def __init__(self, index):
        self.index = index


def run_here(obj, ops):
    """The contract's in-process semantics (what tests/sequence.py does without a runner)."""
    results = []

    def value(v):
        if isinstance(v, Ref):
            return results[v.index]
        if isinstance(v, (list, tuple)):
            return type(v)(value(x) for x in v)
        if isinstance(v, dict):
            return {k: value(x) for k, x in v.items()}
        return v
    for index, op in enumerate(ops):
        try:
            if op[0] == "set":
                setattr(obj, op[1], value(op[2]))
                results.append(None)
            elif op[0] == "get":
                results.append(getattr(obj, op[1]))
            else:
                results.append(getattr(obj, op[1])(*value(op[2]), **value(op[3])))
        except Exception as exc:
            exc.batch_index, exc.batch_results = index, results
            raise
    return results


@pytest.fixture
def student(monkeypatch):
    """``(proxy module, the real module)``: a worker in a thread serving :data:`SOURCE`."""
    real = types.ModuleType(STUDENT)
    exec(compile(SOURCE, f"/aerial_mobility/{STUDENT}.py", "exec"), real.__dict__)
    monkeypatch.setitem(sys.modules, STUDENT, real)
    monkeypatch.setattr(worker, "STUDENT_MODULES", worker.STUDENT_MODULES + (STUDENT,))
    ours, theirs = socket.socketpair()
    serving = Channel(theirs)
    served = worker.Worker(serving, aerial_mobility.validation.InvalidValue)
    serving.send({"id": 0, "hello": {"uid": 0, "notes": []}})
    thread = threading.Thread(target=worker.serve_forever, args=(served, serving), daemon=True)
    thread.start()
    monkeypatch.setitem(session._STATE, "client", proxies.ProxyClient(Channel(ours), 30.0))
    session.new_scope()
    module = proxies.ProxyModule(STUDENT)
    proxies._module_handle(module, session.client())
    yield module, real
    ours.shutdown(socket.SHUT_RDWR)                # the worker's thread sees the end
    thread.join(10)
    ours.close()
    theirs.close()


def requests():
    return sum(v for k, v in session.STATS.items() if k not in ("callback", "batch.ops"))


# ------------------------------------------------------------------ codec and framing
def test_the_codec_carries_values_only():
    codec = Codec()
    value = (1, 2.5, "x", None, [np.arange(3), np.eye(2) > 0], {"k": np.float64(1.5)},
             np.complex128(1 + 2j), True)
    back = codec.decode(json.loads(json.dumps(codec.encode(value))))
    assert back[:4] == value[:4] and back[7] is True
    assert back[4][0].dtype == np.int64 and back[4][1].dtype == bool
    assert np.array_equal(back[4][0], [0, 1, 2]) and back[5] == {"k": 1.5}
    assert type(back[5]["k"]) is np.float64 and back[6] == 1 + 2j
    for unsupported in (np.array(["text"], dtype=object), object(), b"bytes"):
        with pytest.raises(TypeError):
            codec.encode(unsupported)
    for bad in ({"__a": "O", "s": [1], "d": ""}, {"__a": "<f8", "s": [3], "d": "AAAA"},
                {"nonsense": 1}, {"__h": 1}, {"__s": "i", "v": 2 ** 70},
                {"__d": [[1]]}, {"__g": {"__d": [["bit_generator", "MT19937"]]}}):
        with pytest.raises(ProtocolError):
            codec.decode(bad)
    deep = []
    for _ in range(protocol.MAX_DEPTH + 5):
        deep = [deep]
    with pytest.raises(ValueError):
        codec.encode(deep)


def test_an_array_from_the_wire_is_a_fresh_plain_ndarray():
    class Liar(np.ndarray):
        def __eq__(self, other):
            return np.ones(np.shape(other), bool)
    codec = Codec()
    sent = np.arange(4.0).view(Liar)
    back = codec.decode(json.loads(json.dumps(codec.encode(sent))))
    assert type(back) is np.ndarray and back.dtype == np.float64 and back.flags.writeable
    assert not np.all(back == np.zeros(4))


def test_a_generator_crosses_with_its_state():
    rng = np.random.default_rng(7)
    rng.standard_normal(5)
    back = Codec().decode(json.loads(json.dumps(worker.Worker.encode_other(
        worker.Worker.__new__(worker.Worker), rng, 0))))
    assert type(back) is np.random.Generator
    assert np.array_equal(back.standard_normal(3), rng.standard_normal(3))


def test_the_channel_refuses_what_breaks_the_framing():
    a, b = socket.socketpair()
    with a, b:
        sender, receiver = Channel(a), Channel(b)
        sender.send({"id": 3, "op": "x"})
        assert receiver.recv(timeout=5) == {"id": 3, "op": "x"}
        for raw in (b"not json", json.dumps([1]).encode(), json.dumps({"op": 1}).encode()):
            a.sendall(protocol.HEADER.pack(len(raw)) + raw)
            with pytest.raises(ProtocolError):
                receiver.recv(timeout=5)
        a.sendall(protocol.HEADER.pack(protocol.MAX_MESSAGE + 1))
        with pytest.raises(ProtocolError):
            receiver.recv(timeout=5)
        with pytest.raises(ProtocolError):
            sender.send({"id": 1, "big": "x" * (protocol.MAX_MESSAGE + 1)})
        a.shutdown(socket.SHUT_RDWR)
        with pytest.raises(EOFError):
            receiver.recv(timeout=5)
    a, b = socket.socketpair()
    with a, b:
        with pytest.raises(TimeoutError):             # nothing sent: a bounded wait
            Channel(b).recv(timeout=0.01)


# ------------------------------------------------------------------ proxies
def test_proxies_forward_calls_reads_and_writes(student):
    module, real = student
    assert module.add(2, 3) == 5
    assert np.array_equal(module.add(np.ones(2), 1), [2, 2])
    robot, here = module.Robot(3), real.Robot(3)
    assert isinstance(robot, module.Robot) and repr(module.Robot).startswith("<student class")
    robot.k = here.k = 2.0                        # a plain write: queued, sent with the next
    assert np.array_equal(robot.step([1, 2, 3]), here.step([1, 2, 3]))
    before = requests()
    assert np.array_equal(robot.x, here.x) and robot.calls == 1 and robot.k == 2.0
    assert requests() == before                   # read from the state the answer carried
    first, second = robot.x, robot.x
    first[0] = 99.0
    assert second[0] == here.x[0]                 # every read is a copy of its own
    assert robot.norm == pytest.approx(here.norm)
    with pytest.raises(AttributeError):
        robot.nothing_of_that_name


def test_exceptions_keep_only_plain_types(student):
    module, _ = student
    robot = module.Robot()
    with pytest.raises(ValueError, match="bad value"):
        robot.fail("value")
    with pytest.raises(NotImplementedError, match=r"^Problem A-2: complete Robot.fail$"):
        robot.fail("stub")
    for kind in ("exit", "custom"):
        with pytest.raises(StudentError):
            robot.fail(kind)
    assert robot.calls == 0                       # the worker goes on serving


# ------------------------------------------------------------------ batches
OPS = [("set", "k", 0.5), ("call", "step", [[1.0, 2.0]], {}), ("get", "x"),
       ("call", "step", [Ref(2)], {}), ("get", "calls"), ("call", "noisy", [], {}),
       ("get", "norm")]


def test_a_batch_is_one_request_with_the_results_of_direct_calls(student):
    module, real = student
    robot, here = module.Robot(), real.Robot()
    assert type(robot).__am_batch__ is not None and not hasattr(here, "__am_batch__")
    before = requests()
    results = type(robot).__am_batch__(robot, OPS, Ref)
    assert requests() == before + 1
    expected = run_here(here, OPS)
    assert len(results) == len(OPS) and results[0] is None
    for got, want in zip(results, expected):
        assert type(got) is type(want) and np.array_equal(got, want)
    assert results[1].dtype == np.float64 and results[1] is not results[2]
    results[2][0] = -1.0                          # a result is a fresh array of its own
    assert results[3][0] == expected[3][0]
    before = requests()
    assert robot.calls == 2 and np.array_equal(robot.x, here.x)   # the state came back
    assert requests() == before


def test_a_module_batch_calls_its_functions(student):
    module, _ = student
    results = type(module).__am_batch__(
        module, [("call", "add", [1, 2], {}), ("call", "add", [Ref(0), 10], {}),
                 ("call", "add", [(Ref(0),), (Ref(1), {"k": Ref(0)})], {})], Ref)
    assert results == [3, 13, (3, 13, {"k": 3})]


@pytest.mark.parametrize("kind, raised", [("value", ValueError), ("stub", NotImplementedError),
                                          ("exit", StudentError), ("custom", StudentError)])
def test_an_exception_at_op_k_is_the_direct_calls_with_its_index(student, kind, raised):
    module, _ = student
    robot = module.Robot()
    ops = [("call", "step", [[1.0, 1.0]], {}), ("get", "calls"), ("call", "fail", [kind], {}),
           ("call", "step", [[5.0, 5.0]], {})]
    with pytest.raises(raised) as direct:
        module.Robot().fail(kind)
    with pytest.raises(raised) as batched:
        type(robot).__am_batch__(robot, ops, Ref)
    exc = batched.value
    assert type(exc) is type(direct.value) and str(exc) == str(direct.value)
    assert exc.batch_index == 2 and len(exc.batch_results) == 2
    assert np.array_equal(exc.batch_results[0], [1, 1]) and exc.batch_results[1] == 1
    assert robot.calls == 1                       # the op after it never ran


def test_a_reference_must_name_an_earlier_op(student):
    module, _ = student
    robot = module.Robot()
    for ops in ([("get", "x"), ("call", "step", [Ref(1)], {})],
                [("get", "x"), ("set", "k", Ref(5))]):
        with pytest.raises(ValueError, match="earlier") as refused:
            type(robot).__am_batch__(robot, ops, Ref)
        assert refused.value.batch_index == 1 and len(refused.value.batch_results) == 1
    with pytest.raises(ValueError, match="not an operation"):
        type(robot).__am_batch__(robot, [("delete", "x")], Ref)
    with pytest.raises(TypeError) as unsendable:
        type(robot).__am_batch__(robot, [("call", "step", [[1, 1]], {}),
                                         ("call", "step", [np.array(["s"], object)], {})], Ref)
    assert unsendable.value.batch_index == 1 and robot.calls == 1    # op 0 did run


def test_callbacks_to_overridden_methods_run_mid_batch(student):
    module, real = student
    seen = []

    def step(self, u):                            # the test process's method, on the proxy
        seen.append(np.array(u, float))
        self.calls = self.calls + 10
        return np.full(2, float(len(seen)))
    Overridden = type("Robot", (module.Robot,), {"step": step})
    robot = Overridden()
    results = type(robot).__am_batch__(
        robot, [("call", "twice", [[1.0, 2.0]], {}), ("get", "calls")], Ref)
    assert len(seen) == 2 and np.array_equal(seen[0], [1, 2])
    assert np.array_equal(results[0], [2, 2]) and results[1] == 20
    assert robot.calls == 20


def test_a_generator_set_in_a_batch_draws_as_when_set_directly(student):
    module, _ = student
    robot, other = module.Robot(), module.Robot()
    rng = np.random.default_rng(3)
    other.rng = np.random.default_rng(3)
    direct = other.noisy()
    [_, batched] = type(robot).__am_batch__(
        robot, [("set", "rng", rng), ("call", "noisy", [], {})], Ref)
    assert np.array_equal(batched, direct)


def test_a_dead_worker_fails_the_batch_as_a_process_failure(student, monkeypatch):
    module, _ = student
    robot = module.Robot()
    session.client().dead = "ended by the test"
    monkeypatch.setitem(session._STATE, "restarts", session.MAX_RESTARTS)   # no new one
    with pytest.raises(WorkerError):
        type(robot).__am_batch__(robot, OPS, Ref)


def test_a_list_of_like_arrays_crosses_as_one_array_and_comes_back_as_fresh_arrays():
    codec = Codec()
    rows = [np.arange(3.0) + k for k in range(4)]
    wire = codec.encode(rows)
    assert set(wire) == {protocol.Tag.ROWS}                     # one tag, not four
    back = codec.decode(json.loads(json.dumps(wire)))
    assert type(back) is list and len(back) == 4
    assert all(type(b) is np.ndarray and np.array_equal(b, r) for b, r in zip(back, rows))
    back[0][0] = -1.0
    assert back[1][0] == 1.0 and not np.shares_memory(back[0], back[1])
    for mixed in ([np.zeros(2), np.zeros(3)], [np.zeros(2), 1.0], [np.float64(1)] * 3,
                  [np.array(1.0), np.array(2.0)], [np.zeros(2), np.zeros(2, int)]):
        assert codec.encode(mixed) == [codec.encode(v) for v in mixed]   # each its own
    with pytest.raises(ProtocolError):
        codec.decode({protocol.Tag.ROWS: codec.encode(np.arange(3.0))})   # not rows


def _steps_run(robot, n, xs=None):
    """A steps op of ``n`` steps on ``robot``: its Sequence and the Refs of its results."""
    from sequence import Sequence                 # tests/sequence.py, as the graded tests
    seq = Sequence(robot)
    seq.set("calls", 0)
    steps, refs = seq.steps(), []
    for k, gain in enumerate(np.linspace(0.5, 1.0, n)):
        steps.step(f"step {k} of the run")
        steps.set("k", gain)                      # a numpy scalar: a plain float there
        if xs is not None:
            steps.set("x", xs[k])
        refs += [steps.call("step", np.array([2.0 * k, 1.0])), steps.get("x"),
                 steps.get("calls"), steps.get("norm"), steps.call("noisy"), steps.get("k")]
    refs.append(seq.get("calls"))
    return seq, refs


def test_a_steps_op_is_one_request_with_the_in_process_results(student):
    from sequence import value
    module, real = student
    seq, refs = _steps_run(module.Robot(), 7)
    here, _ = _steps_run(real.Robot(), 7)
    before = requests()
    results = seq.run()
    assert requests() == before + 1
    expected = here.run()                          # no __am_batch__: run in this process
    assert len(refs) == 6 * 7 + 1 and value(results, refs[-1]) == 7
    for ref in refs:
        got, want = value(results, ref), value(expected, ref)
        assert type(got) is type(want) and np.array_equal(got, want)
    xs = [value(results, r) for r in refs[1:-1:6]]
    assert len(xs) == 7 and not np.array_equal(xs[0], xs[1])            # snapshots
    assert not np.shares_memory(xs[0], xs[1])


def test_a_failure_in_a_steps_op_is_the_in_process_one_with_its_step(student):
    module, real = student
    xs = [np.zeros(2), np.zeros(2), np.zeros(3), np.zeros(2)]      # step 2: x of 3 values
    failures = []
    for robot in (module.Robot(), real.Robot()):
        seq, _ = _steps_run(robot, 4, xs)
        with pytest.raises(ValueError) as info:
            seq.run()
        exc = info.value
        failures.append((str(exc), exc.batch_index, exc.batch_step, exc.batch_part,
                         len(exc.batch_results), seq.where(exc), robot.calls))
    assert failures[0][0].startswith(failures[1][0].strip())   # and where: [file:line]
    assert failures[0][1:] == failures[1][1:] == (1, 2, 2, 1, "step 2 of the run", 3)
