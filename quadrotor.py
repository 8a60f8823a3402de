"""Part B of the assignment: the 3D quadrotor. Run ``python quadrotor.py --help``."""
import sys

from aerial_mobility.course.cli import run

if __name__ == "__main__":
    sys.exit(run("3d"))
