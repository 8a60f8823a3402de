"""Part A of the assignment: the planar quadrotor. Run ``python 2d.py --help``."""
import sys

from aerial_mobility.course.cli import run

if __name__ == "__main__":
    sys.exit(run("2d"))
