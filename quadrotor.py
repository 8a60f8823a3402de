"""Part B of the assignment: the 3D quadrotor. Run ``python quadrotor.py --help``."""
import sys

from aerial_mobility.course.cli import main

if __name__ == "__main__":
    sys.exit(main("3d"))
