"""Runs in the untrusted worker: a batch's steps operation (:data:`.protocol.Batch.STEPS`).

A run of like steps arrives as one operation: a program of set / call / get whose values
are columns (value k at step k). The worker loops over the steps itself and answers with
each read's and call's n values. Its semantics are those of tests/sequence.py's
``run_in_process``: every value a step receives is a fresh copy (a numpy scalar a plain
number), every result a snapshot taken when it ran.
"""
import numpy as np

from .protocol import DTYPES, MAX_STEPS, Batch, Encoded, ProtocolError


class StepRunner:
    """The steps operation, for the :class:`.worker.Worker` (its ``decode``, ``encode`` and
    ``set_attribute``)."""

    def run_steps(self, target, op):
        """A steps op (:data:`.protocol.Batch.STEPS`): n times its program, value k of each
        column at step k (a fresh copy); per program entry its n results, each a snapshot
        taken when it ran. An exception at step k of entry j: :class:`StepFailure`."""
        if len(op) != 3 or type(op[1]) is not int or not 0 <= op[1] <= MAX_STEPS or \
                not isinstance(op[2], list):
            raise ProtocolError("a malformed steps operation")
        n, program = op[1], []          # [(kind, name, columns, keyword columns)]
        for entry in op[2]:
            if not isinstance(entry, list) or len(entry) < 2 or not isinstance(entry[1], str):
                raise ProtocolError("a malformed steps operation")
            kind, name = entry[0], entry[1]
            if kind == Batch.SET and len(entry) == 3:
                columns, keywords = [self.decode(entry[2])], {}
            elif kind == Batch.CALL and len(entry) == 4:
                columns, keywords = self.decode(entry[2]), self.decode(entry[3])
                if not isinstance(columns, list) or not isinstance(keywords, dict) or \
                        not all(isinstance(k, str) for k in keywords):
                    raise ProtocolError("malformed arguments")
            elif kind == Batch.GET and len(entry) == 2:
                columns, keywords = [], {}
            else:
                raise ProtocolError("a malformed steps operation")
            for column in columns + list(keywords.values()):
                if not (type(column) is list or type(column) is np.ndarray and column.ndim) \
                        or len(column) != n:
                    raise ProtocolError("a column of a steps operation without n values")
            program.append((kind, name, columns, keywords))
        out = [None if kind == Batch.SET else [] for kind, *_ in program]
        for k in range(n):
            for j, (kind, name, columns, keywords) in enumerate(program):
                try:
                    if kind == Batch.SET:
                        self.set_attribute(target, name, _fresh(columns[0][k]))
                        continue
                    if kind == Batch.CALL:
                        value = getattr(target, name)(
                            *[_fresh(c[k]) for c in columns],
                            **{key: _fresh(c[k]) for key, c in keywords.items()})
                    else:
                        value = getattr(target, name)
                    out[j].append(self.snapshot(value))
                except ProtocolError:
                    raise
                except BaseException as exc:         # SystemExit, KeyboardInterrupt too
                    raise StepFailure(exc, k, j) from None
        return out

    def snapshot(self, value):
        """A result as it is now: a plain array copied, a plain value as it is, anything
        else encoded at once."""
        t = type(value)
        if t is np.ndarray and value.dtype.kind in DTYPES:
            return value.copy()
        if t is float or t is int or t is bool or t is str or value is None:
            return value
        return Encoded(self.encode(value))


class StepFailure(Exception):
    """Step ``step`` of a steps op raised ``exc`` in program entry ``part``."""

    def __init__(self, exc, step, part):
        super().__init__(step)
        self.exc, self.step, self.part = exc, step, part


def _fresh(value):
    """Value k of a column as a step receives it (as tests/sequence.py passes it): an array
    copied, a numpy scalar as a plain number."""
    if type(value) is np.ndarray:
        return value.copy()
    if isinstance(value, np.generic):
        return value.item()
    return value
