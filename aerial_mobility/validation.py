"""Checks shared by the Python API (attribute setters) and the command line.

Each function returns the cleaned value or raises ``ValueError`` with a message
that names the argument at fault, so the CLI can print it as one line.
"""
import math

import numpy as np

#: Longest simulated horizon accepted (s). At dt = 0.01 s this is 60 001 steps,
#: about a few seconds of computing per run; longer runs are almost always a typo.
MAX_TOTAL_TIME = 600.0


def finite_float(name, value):
    """A finite float, or ``ValueError`` naming ``name``."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {x}")
    return x


def gain(name, value):
    """A finite, non-negative gain."""
    x = finite_float(name, value)
    if x < 0:
        raise ValueError(f"{name} must be non-negative, got {x:g}")
    return x


def total_time(value, name="total_time"):
    """A horizon in (0, MAX_TOTAL_TIME] seconds."""
    x = finite_float(name, value)
    if not 0 < x <= MAX_TOTAL_TIME:
        raise ValueError(f"{name} must be in (0, {MAX_TOTAL_TIME:g}] s, got {x:g}")
    return x


def weight_matrix(name, value, n, definite):
    """A symmetric ``n x n`` weight; a 1-D value is taken as the diagonal.

    ``definite=True`` asks for positive definite (R of LQR), otherwise positive
    semidefinite (Q of LQR).
    """
    M = np.array(value, dtype=float)
    if M.ndim == 1:
        M = np.diag(M)
    if M.shape != (n, n):
        raise ValueError(f"{name} must be {n}x{n} (or {n} diagonal values), got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{name} must be finite")
    if not np.allclose(M, M.T, rtol=0, atol=1e-12 * max(1.0, np.abs(M).max())):
        raise ValueError(f"{name} must be symmetric")
    smallest = np.linalg.eigvalsh(M).min()
    if definite and smallest <= 0:
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue {smallest:g})")
    if not definite and smallest < 0:
        raise ValueError(f"{name} must be positive semidefinite (smallest eigenvalue {smallest:g})")
    return M


def in_interval(name, value, low, high, low_open=False, high_open=False):
    """A finite float in the interval given; the message shows the interval."""
    x = finite_float(name, value)
    ok_low = x > low if low_open else x >= low
    ok_high = x < high if high_open else x <= high
    if not (ok_low and ok_high):
        interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise ValueError(f"{name} must be in {interval}, got {x:g}")
    return x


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
