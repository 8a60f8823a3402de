"""tests/sequence.py: the recorder of a run, and its in-process semantics (the grader's
``__am_batch__`` must give the same results: CONTRACT.md)."""
import numpy as np
import pytest

from sequence import Ref, Sequence, run_in_process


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
