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

A run of many like steps is one op, ``seq.steps()``, recorded step by step; every step
records the same operations (with other values), and they run as one op whose values
travel as columns (the grader's worker loops over the steps itself)::

    steps = seq.steps()
    for k, (x, u) in enumerate(zip(states, inputs)):
        steps.step(f"step {k}")            # its label in a failure's message
        steps.put(p=x[0:2], v=x[2:4])
        steps.call("dynamics", u)
        after.append(steps.get("p"))       # a Ref to p after step k
    results = seq.run()
    value(results, after[-1])              # p after the last step

An exception at step k of a steps op also carries ``exc.batch_step = k`` and
``exc.batch_part`` (which of the step's operations raised).
"""
import copy

import numpy as np


class Ref:
    """The result of op number ``index`` of a sequence; in a steps op, of entry ``part`` of
    its program at step ``step`` (such a Ref is read with :func:`value`, not passed on)."""
    __slots__ = ("index", "part", "step")

    def __init__(self, index, part=None, step=None):
        self.index = int(index)
        self.part = None if part is None else int(part)
        self.step = None if step is None else int(step)

    def __repr__(self):
        if self.part is None:
            return f"Ref({self.index})"
        return f"Ref({self.index}, part={self.part}, step={self.step})"


def value(results, ref):
    """What ``ref`` stands for in the ``results`` of a run."""
    if ref.part is None:
        return results[ref.index]
    return results[ref.index][ref.part][ref.step]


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
        if value.part is not None:
            raise ValueError(f"{value!r}: the results of a steps op are read, not passed on")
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
            elif op[0] == "steps":
                out = _run_steps(obj, op[1], _resolve(op[2], raw))
            else:
                raise ValueError(f"unknown sequence op {op[0]!r}")
        except Exception as exc:
            exc.batch_index, exc.batch_results = index, results[:index]
            raise
        raw.append(out)
        results.append(out if op[0] == "steps" else _fresh(out))     # steps: copies already
    return results


def _run_steps(obj, n, program):
    """The steps op: ``n`` times the ``program``, value k of every column at step k."""
    out = [None if entry[0] == "set" else [] for entry in program]
    for k in range(n):
        for j, entry in enumerate(program):
            try:
                if entry[0] == "set":
                    setattr(obj, entry[1], _fresh(entry[2][k]))
                elif entry[0] == "call":
                    args = [_fresh(column[k]) for column in entry[2]]
                    kwargs = {key: _fresh(column[k]) for key, column in entry[3].items()}
                    out[j].append(_fresh(getattr(obj, entry[1])(*args, **kwargs)))
                else:
                    out[j].append(_fresh(getattr(obj, entry[1])))
            except Exception as exc:
                exc.batch_step, exc.batch_part = k, j
                raise
    return out


class Steps:
    """One steps op (:meth:`Sequence.steps`), recorded step by step: ``step()`` begins the
    next step, then set / put / call / get as on the Sequence. Every step must record the
    same operations (the values may differ); they run as one op whose values travel as
    columns (value k at step k)."""

    def __init__(self, index):
        self.index = index
        self.recorded = []        # per step: [(kind, name, args, kwargs) or (kind, name, value)]
        self.labels = []
        self._current = None      # the step being recorded

    def step(self, label=None):
        """Begin the next step (``label``: what it is called in a failure's message)."""
        self._current = []
        self.recorded.append(self._current)
        self.labels.append(label)

    def _add(self, entry):
        if self._current is None:
            raise ValueError("a steps op records its operations after step()")
        self._current.append(entry)
        return Ref(self.index, len(self._current) - 1, len(self.recorded) - 1)

    def set(self, name, value):
        """``setattr(obj, name, value)`` at this step."""
        if self._current is None:
            raise ValueError("a steps op records its operations after step()")
        self._current.append(("set", str(name), value))

    def put(self, **attributes):
        """Set several attributes, in the order given."""
        for name, value in attributes.items():
            self.set(name, value)

    def call(self, method, *args, **kwargs):
        """``getattr(obj, method)(*args, **kwargs)`` at this step; a Ref to its result."""
        return self._add(("call", str(method), list(args), dict(kwargs)))

    def get(self, name):
        """``getattr(obj, name)`` at this step; a Ref to the value."""
        return self._add(("get", str(name)))

    def op(self):
        """``("steps", n, program)``: the program of step 0 with a column per value."""
        def shape(entries):
            return [(e[0], e[1], len(e[2]), tuple(e[3])) if e[0] == "call" else e[:2]
                    for e in entries]
        first = self.recorded[0] if self.recorded else []
        expected = shape(first)
        for k, entries in enumerate(self.recorded):
            if shape(entries) != expected:
                raise ValueError(f"step {k} of a steps op records other operations than "
                                 "its step 0")
        program = []
        for j, e in enumerate(first):
            if e[0] == "set":
                program.append(("set", e[1], [s[j][2] for s in self.recorded]))
            elif e[0] == "call":
                program.append(("call", e[1],
                                [[s[j][2][i] for s in self.recorded] for i in range(len(e[2]))],
                                {key: [s[j][3][key] for s in self.recorded] for key in e[3]}))
            else:
                program.append(("get", e[1]))
        return ("steps", len(self.recorded), program)


class Sequence:
    """Operations on ``obj`` recorded now, run at once by ``run()`` (see the module)."""

    def __init__(self, obj):
        self.obj = obj
        self.ops = []
        self._marks = []          # [(first op index, label)] in order
        self._step_labels = {}    # {index of a steps op: its steps' labels}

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

    def steps(self):
        """One op of like steps (see the module): the :class:`Steps` to record them on."""
        steps = Steps(len(self.ops))
        self.ops.append(steps)
        return steps

    def mark(self, label):
        """The ops recorded from here on belong to ``label`` (a step number, a case...)."""
        self._marks.append((len(self.ops), label))

    def label_of(self, index, step=None):
        """The label of the mark op ``index`` follows (None before any mark); of step
        ``step`` of a steps op, its own label."""
        labels = self._step_labels.get(index)
        if step is not None and labels and 0 <= step < len(labels) and labels[step] is not None:
            return labels[step]
        label = None
        for start, name in self._marks:
            if start > index:
                break
            label = name
        return label

    def where(self, exc):
        """The label of the op that raised ``exc`` (None if it did not come from a run)."""
        index = getattr(exc, "batch_index", None)
        return None if index is None else self.label_of(index, getattr(exc, "batch_step", None))

    def run(self):
        """Run every recorded op: one result per op (None for a set)."""
        for index, op in enumerate(self.ops):          # a steps op: as its program now
            if isinstance(op, Steps):
                self._step_labels[index] = op.labels
                self.ops[index] = op.op()
        ops = self.ops
        runner = getattr(type(self.obj), "__am_batch__", None)
        if runner is None:
            return run_in_process(self.obj, ops)
        return runner(self.obj, ops, Ref)
