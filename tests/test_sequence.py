"""tests/sequence.py: the recorder of a run, and its in-process semantics (the grader's
``__am_batch__`` must give the same results: tests/instructor/test_protocol.py)."""
import numpy as np
import pytest

from sequence import Ref, Sequence, run_in_process, value


class Counter:
    def __init__(self):
        self.x = np.zeros(2)
        self.calls = 0

    def bump(self, by):
        self.x += by                     # in place: an earlier read must not change
        self.calls += 1
        return self.x

    def scale(self, v, factor=1.0):
        v *= factor                      # mutates its argument: the caller's must not change
        return v

    def echo(self, value):
        return value

    def fail_at(self, n):
        if self.calls >= n:
            raise ValueError(f"calls = {self.calls}")
        return self.calls


def test_results_are_snapshots_and_refs_pass_results_on():
    c = Counter()
    seq = Sequence(c)
    seq.set("calls", 0)
    first = seq.call("bump", np.ones(2))
    seq.call("bump", np.ones(2))
    x = seq.get("x")
    doubled = seq.call("scale", x, factor=2.0)           # a Ref as an argument
    nested = seq.call("echo", [first])                    # nested in a list
    results = seq.run()
    assert len(results) == len(seq.ops) and results[0] is None
    np.testing.assert_array_equal(results[first.index], [1.0, 1.0])   # as it was then
    np.testing.assert_array_equal(results[x.index], [2.0, 2.0])
    np.testing.assert_array_equal(results[doubled.index], [4.0, 4.0])
    np.testing.assert_array_equal(c.x, [2.0, 2.0])        # scale got a copy of x
    np.testing.assert_array_equal(results[nested.index][0], [2.0, 2.0])  # the raw result:
    assert c.calls == 2                                   # the object it returned, now


def test_arguments_reach_the_object_as_copies():
    c = Counter()
    v = np.array([1.0, 2.0])
    seq = Sequence(c)
    seq.call("scale", v, factor=3.0)
    seq.run()
    np.testing.assert_array_equal(v, [1.0, 2.0])


def test_an_exception_carries_its_op_and_the_results_before_it():
    c = Counter()
    seq = Sequence(c)
    for k in range(4):
        seq.mark(f"step {k}")
        seq.call("bump", 1.0)
        seq.call("fail_at", 3)
    with pytest.raises(ValueError, match="calls = 3") as info:
        seq.run()
    assert info.value.batch_index == 5
    assert len(info.value.batch_results) == 5
    assert seq.where(info.value) == "step 2"
    assert seq.label_of(0) == "step 0" and Sequence(c).label_of(0) is None


def test_a_type_with_am_batch_gets_one_request():
    calls = []

    class Remote:
        @staticmethod
        def __am_batch__(obj, ops, ref_type):
            calls.append((obj, list(ops), ref_type))
            return ["done"] * len(ops)

    obj = Remote()
    seq = Sequence(obj)
    seq.set("a", 1)
    r = seq.call("f", Ref(0), k=2)
    assert seq.run() == ["done", "done"]
    [(got_obj, ops, ref_type)] = calls
    assert got_obj is obj and ref_type is Ref
    assert ops == [("set", "a", 1), ("call", "f", [ops[1][2][0]], {"k": 2})]
    assert isinstance(ops[1][2][0], Ref) and ops[1][2][0].index == 0 and r.index == 1


def test_unknown_ops_are_refused():
    with pytest.raises(ValueError, match="unknown sequence op") as info:
        run_in_process(Counter(), [("delete", "x")])
    assert info.value.batch_index == 0


def test_a_steps_op_runs_its_program_per_step_with_fresh_values():
    c = Counter()
    by = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    seq = Sequence(c)
    steps = seq.steps()
    kinds, bumped, xs = [], [], []
    for k in range(3):
        steps.step()
        steps.set("calls", np.int64(10 * (k + 1)))        # a numpy int...
        kinds.append(steps.call("echo", np.int64(10 * (k + 1))))
        bumped.append(steps.call("bump", by[k]))
        xs.append(steps.get("x"))
    after = seq.get("calls")
    results = seq.run()
    assert len(results) == 2 and results[after.index] == 31
    assert [value(results, r) for r in kinds] == [10, 20, 30]     # ...is a plain int there
    assert all(type(value(results, r)) is int for r in kinds)
    want = np.cumsum(by, axis=0)
    for refs in (bumped, xs):                             # snapshots, not the one array
        np.testing.assert_array_equal([value(results, r) for r in refs], want)
    np.testing.assert_array_equal(by, [[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])   # copies went in
    assert seq.ops[0][0] == "steps" and seq.ops[0][1] == 3 and results[0][0] is None


def test_a_failure_in_a_steps_op_says_its_step_and_entry():
    c = Counter()
    seq = Sequence(c)
    seq.call("bump", 0.0)
    steps = seq.steps()
    for k in range(5):
        steps.step(f"step {k} of the run")
        steps.call("bump", 1.0)
        steps.call("fail_at", 3)
    with pytest.raises(ValueError, match="calls = 3") as info:
        seq.run()
    exc = info.value
    assert (exc.batch_index, exc.batch_step, exc.batch_part) == (1, 1, 1)
    assert len(exc.batch_results) == 1 and c.calls == 3
    assert seq.where(exc) == "step 1 of the run"


def test_every_step_of_a_steps_op_records_the_same_operations_and_results_are_read_only():
    seq = Sequence(Counter())
    steps = seq.steps()
    with pytest.raises(ValueError, match="after step()"):
        steps.get("x")
    steps.step()
    steps.call("bump", 1.0)
    steps.step()
    steps.call("bump", by=1.0)
    with pytest.raises(ValueError, match="step 1 of a steps op records other operations"):
        seq.run()
    seq = Sequence(Counter())
    steps = seq.steps()
    steps.step()
    x = steps.get("x")
    seq.call("echo", x)                                   # a step's result is read only
    with pytest.raises(ValueError, match="read, not passed on"):
        seq.run()
