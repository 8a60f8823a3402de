"""How long ``python -m aerial_mobility.check`` takes in the student release.

    python benchmarks/bench_check.py [--repeat N]

Writes a release to a temporary folder, fills the solution back in (what a student who
finished everything has) and times ``check A-1`` and the whole ``check`` there, N times
each: wall-clock and the CPU time of the child processes (user + system), with the load
average at the start, so that a slow run on a busy machine can be told from a slow check.
Targets (issue 17): ``check A-1`` under 5 s, the whole ``check`` under 60 s on two cores.
"""
import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from aerial_mobility.instructor import release  # noqa: E402


def timed(command, cwd):
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.monotonic()
    proc = subprocess.run(command, cwd=cwd, capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=str(cwd), MPLBACKEND="Agg"))
    wall = time.monotonic() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="am_bench_check_") as tmp:
        out = Path(tmp) / "release"
        release.write_release(out)
        release.fill_in(out)
        print(f"load average at start: {os.getloadavg()[0]:.2f} (cores: {os.cpu_count()})")
        for label, extra in (("check A-1", ["A-1"]), ("check (all)", [])):
            walls, cpus = [], []
            for _ in range(args.repeat):
                wall, cpu, proc = timed([sys.executable, "-m", "aerial_mobility.check", *extra], out)
                if proc.returncode != 0 or "/" not in proc.stdout:
                    print(proc.stdout, proc.stderr)
                    return 1
                walls.append(wall)
                cpus.append(cpu)
            print(f"{label:12s} wall min {min(walls):6.2f} s  median {sorted(walls)[len(walls) // 2]:6.2f} s"
                  f"   cpu min {min(cpus):6.2f} s")
        print(proc.stdout.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
