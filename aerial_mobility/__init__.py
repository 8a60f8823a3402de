"""aerial_mobility: quadrotor modeling and control for teaching.

>>> from aerial_mobility import Quadrotor_2D, Quadrotor

Each vehicle is imported on first use (PEP 562's module ``__getattr__``):
``from aerial_mobility import Quadrotor`` imports ``quadrotor.py`` only, so a mistake in one
of your files (a syntax error, say) shows up where that file is used, and the other vehicle
still works.
"""
__all__ = ["Quadrotor_2D", "Quadrotor"]
__version__ = "0.1.0"


def __getattr__(name):
    if name == "Quadrotor_2D":
        from .quadrotor_2d import Quadrotor_2D as value
    elif name == "Quadrotor":
        from .quadrotor import Quadrotor as value
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value            # imported once: later reads are plain lookups
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
