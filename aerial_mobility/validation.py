"""Checks shared by the Python API (attribute setters) and the command line.

Each function returns the cleaned value or raises :class:`InvalidValue` (a
``ValueError``) whose message names the argument at fault and whose ``name`` is
that argument, so the command line can print it as one line under the option
that carried the value.
"""
import ast
import math
import operator

import numpy as np

#: Longest simulated horizon accepted (s). At dt = 0.01 s this is 60 001 steps,
#: about a few seconds of computing per run; longer runs are almost always a typo.
MAX_TOTAL_TIME = 600.0


class InvalidValue(ValueError):
    """A value the model refuses; ``name`` is the attribute or argument it was given as."""

    def __init__(self, name, message):
        super().__init__(message)
        self.name = name


def finite_float(name, value):
    """A finite float, or :class:`InvalidValue` naming ``name``."""
    try:
        x = float(value)
    except OverflowError:                 # e.g. 10**400: an int too large for a float
        raise InvalidValue(name, f"{name} must be finite, got an integer of "
                                 f"{len(str(abs(value)))} digits") from None
    except (TypeError, ValueError):
        raise InvalidValue(name, f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise InvalidValue(name, f"{name} must be finite, got {x}")
    return x


_OPERATORS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
              ast.Div: operator.truediv, ast.USub: operator.neg, ast.UAdd: operator.pos}


def number(text, name="value"):
    """A finite number from text: ``1.5``, ``-1e-3``, or an expression of numbers and
    ``pi`` with + - * / and parentheses (``pi/3``, ``-2*pi/5``)."""
    def value(node):
        if isinstance(node, ast.Constant) and type(node.value) in (int, float):
            return node.value
        if isinstance(node, ast.Name) and node.id == "pi":
            return math.pi
        if isinstance(node, ast.BinOp) and type(node.op) in _OPERATORS:
            return _OPERATORS[type(node.op)](value(node.left), value(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _OPERATORS:
            return _OPERATORS[type(node.op)](value(node.operand))
        raise InvalidValue(name, f"{name} must be a number, got {text!r}")
    try:
        return finite_float(name, value(ast.parse(str(text).strip(), mode="eval").body))
    except (SyntaxError, ZeroDivisionError, OverflowError, RecursionError, MemoryError):
        raise InvalidValue(name, f"{name} must be a number, got {text!r}") from None


def gain(name, value):
    """A finite, non-negative gain."""
    x = finite_float(name, value)
    if x < 0:
        raise InvalidValue(name, f"{name} must be non-negative, got {x:g}")
    return x


def total_time(value, name="total_time"):
    """A horizon in (0, MAX_TOTAL_TIME] seconds."""
    x = finite_float(name, value)
    if not 0 < x <= MAX_TOTAL_TIME:
        raise InvalidValue(name, f"{name} must be in (0, {MAX_TOTAL_TIME:g}] s, got {x:g}")
    return x


def weight_matrix(name, value, n, definite):
    """A symmetric ``n x n`` weight; a 1-D value is taken as the diagonal.

    ``definite=True`` asks for positive definite (R of LQR), otherwise positive
    semidefinite (Q of LQR).
    """
    try:
        M = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise InvalidValue(name, f"{name} must be numbers, got {value!r}") from None
    if M.ndim == 1:
        M = np.diag(M)
    if M.shape != (n, n):
        raise InvalidValue(name, f"{name} must be {n}x{n} (or {n} diagonal values), got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise InvalidValue(name, f"{name} must be finite")
    if not np.allclose(M, M.T, rtol=0, atol=1e-12 * max(1.0, np.abs(M).max())):
        raise InvalidValue(name, f"{name} must be symmetric")
    smallest = np.linalg.eigvalsh(M).min()
    if definite and smallest <= 0:
        raise InvalidValue(name, f"{name} must be positive definite (smallest eigenvalue {smallest:g})")
    if not definite and smallest < 0:
        raise InvalidValue(name, f"{name} must be positive semidefinite (smallest eigenvalue {smallest:g})")
    return M


def in_interval(name, value, low, high, low_open=False, high_open=False):
    """A finite float in the interval given; the message shows the interval."""
    x = finite_float(name, value)
    ok_low = x > low if low_open else x >= low
    ok_high = x < high if high_open else x <= high
    if not (ok_low and ok_high):
        interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise InvalidValue(name, f"{name} must be in {interval}, got {x:g}")
    return x


def rotor_forces(u, n):
    """``u`` as a float array of shape (n,): the rotor forces of one step (N)."""
    u = np.asarray(u, dtype=float)
    if u.shape != (n,):
        raise InvalidValue("u", f"u must be {n} rotor forces, shape ({n},), got shape {u.shape}")
    return u


class Gain:
    """A settable, validated gain attribute (non-negative, finite float).

    Used as a class attribute: ``K_P = Gain()``. Reading costs one attribute
    lookup; the check runs only when the value is set.
    """

    def __set_name__(self, owner, name):
        self.name = name
        self.slot = "_" + name

    def __get__(self, obj, objtype=None):
        if obj is None:
            return self
        return getattr(obj, self.slot)

    def __set__(self, obj, value):
        setattr(obj, self.slot, gain(self.name, value))


class Horizon(Gain):
    """The settable horizon ``total_time`` (s, in (0, MAX_TOTAL_TIME]) of a vehicle."""

    def __set__(self, obj, value):
        setattr(obj, self.slot, total_time(value, self.name))
