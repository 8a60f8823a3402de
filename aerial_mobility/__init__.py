"""aerial_mobility: quadrotor modeling and control for teaching.

>>> from aerial_mobility import Quadrotor_2D, Quadrotor
"""
from .quadrotor_2d import Quadrotor_2D
from .quadrotor import Quadrotor

__all__ = ["Quadrotor_2D", "Quadrotor"]
__version__ = "0.1.0"
