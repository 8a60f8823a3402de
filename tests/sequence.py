"""One round trip per sequence: record operations on one object, then run them all.

Runs in the test process (ships with the public tests; imports nothing of the grader).
A test of a run records what it does to the vehicle (set an attribute, call a method,
read an attribute), then runs the whole record at once and compares afterwards::

    seq = Sequence(robot)
    for k, (x, u) in enumerate(zip(states, inputs)):
        seq.mark(k)                        # op indices from here on belong to step k
        seq.set("p", x[0:2])
        seq.call("dynamics", u)
        after = seq.get("p")               # a Ref: "the result of this op"
    results = seq.run()                    # one list entry per op (None for a set)
    results[after.index]                   # p after the last step

A value or argument (nested in lists, tuples, dicts) may be a ``Ref`` to an earlier op:
``u = seq.call("cascaded_control", ...); seq.call("dynamics", u)`` is a closed loop.

When ``type(obj)`` has an ``__am_batch__`` (the grader's proxy of an object that lives in
a sandboxed process), ``run`` is ONE request: ``type(obj).__am_batch__(obj, ops, Ref)``.
Otherwise the ops run here, with the same semantics: every value the object receives is a
fresh copy, every result is a snapshot taken when its op ran (a later op that changes an
array in place does not change an earlier result), a Ref passes the op's own result. If op
k raises, ``run`` raises that same exception with ``exc.batch_index = k`` and
``exc.batch_results = results[:k]``; ``Sequence.where(exc)`` says which step it was.
"""
import copy

import numpy as np


class Ref:
    """The result of op number ``index`` of a sequence."""
    __slots__ = ("index",)

    def __init__(self, index):
        self.index = int(index)

    def __repr__(self):
        return f"Ref({self.index})"


def _fresh(value):
    """What the receiving side gets: a copy (arrays, lists, dicts, tuples), never the original."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple, dict)):
        return copy.deepcopy(value)
    return value


def _resolve(value, raw):
    """``value`` with every Ref(k) replaced by the raw result of op k."""
    if isinstance(value, Ref):
        return raw[value.index]
    if isinstance(value, list):
        return [_resolve(v, raw) for v in value]
    if isinstance(value, tuple):
        return tuple(_resolve(v, raw) for v in value)
    if isinstance(value, dict):
        return {k: _resolve(v, raw) for k, v in value.items()}
    if isinstance(value, np.ndarray) and value.dtype == object:
        return np.array([_resolve(v, raw) for v in value.ravel()],
                        dtype=object).reshape(value.shape)
    return value


def run_in_process(obj, ops):
    """Execute ``ops`` on ``obj`` here (see the module docstring): the results list."""
    raw, results = [], []
    for index, op in enumerate(ops):
        try:
            if op[0] == "set":
                setattr(obj, op[1], _fresh(_resolve(op[2], raw)))
                out = None
            elif op[0] == "call":
                args = [_fresh(_resolve(a, raw)) for a in op[2]]
                kwargs = {k: _fresh(_resolve(v, raw)) for k, v in op[3].items()}
                out = getattr(obj, op[1])(*args, **kwargs)
            elif op[0] == "get":
                out = getattr(obj, op[1])
            else:
                raise ValueError(f"unknown sequence op {op[0]!r}")
        except Exception as exc:
            exc.batch_index, exc.batch_results = index, results[:index]
            raise
        raw.append(out)
        results.append(_fresh(out))
    return results


class Sequence:
    """Operations on ``obj`` recorded now, run at once by ``run()`` (see the module)."""

    def __init__(self, obj):
        self.obj = obj
        self.ops = []
        self._marks = []          # [(first op index, label)] in order

    def _add(self, op):
        self.ops.append(op)
        return Ref(len(self.ops) - 1)

    def set(self, name, value):
        """``setattr(obj, name, value)``."""
        return self._add(("set", str(name), value))

    def call(self, method, *args, **kwargs):
        """``getattr(obj, method)(*args, **kwargs)``; a Ref to its result."""
        return self._add(("call", str(method), list(args), dict(kwargs)))

    def get(self, name):
        """``getattr(obj, name)``; a Ref to the value when the op runs."""
        return self._add(("get", str(name)))

    def put(self, **attributes):
        """Set several attributes, in the order given."""
        for name, value in attributes.items():
            self.set(name, value)

    def mark(self, label):
        """The ops recorded from here on belong to ``label`` (a step number, a case...)."""
        self._marks.append((len(self.ops), label))

    def label_of(self, index):
        """The label of the mark op ``index`` follows (None before any mark)."""
        label = None
        for start, name in self._marks:
            if start > index:
                break
            label = name
        return label

    def where(self, exc):
        """The label of the op that raised ``exc`` (None if it did not come from a run)."""
        index = getattr(exc, "batch_index", None)
        return None if index is None else self.label_of(index)

    def run(self):
        """Run every recorded op: one result per op (None for a set)."""
        runner = getattr(type(self.obj), "__am_batch__", None)
        if runner is None:
            return run_in_process(self.obj, self.ops)
        return runner(self.obj, self.ops, Ref)
