"""Runs in the instructor's shell: ``python -m aerial_mobility.instructor.gradescope BUNDLE.zip``."""
import sys

from .bundle import main

sys.exit(main())
