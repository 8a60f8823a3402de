"""Shared helpers: run the two scripts as a student would (in a scratch directory)."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_script(script, *args, cwd, timeout=300):
    """Run ``python <script> args`` with ``cwd`` as working directory; stdin closed."""
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    env.pop("DISPLAY", None)
    return subprocess.run([sys.executable, str(ROOT / script), *map(str, args)],
                          cwd=cwd, env=env, capture_output=True, text=True,
                          stdin=subprocess.DEVNULL, timeout=timeout)


@pytest.fixture
def run(tmp_path):
    """``run("2d.py", "2", "--no-vis")`` -> CompletedProcess, working in tmp_path."""
    return lambda script, *args, **kw: run_script(script, *args, cwd=tmp_path, **kw)
