"""Benchmark of ``mentaltrack occlusion``: the long-occlusion sweep and its CI smoke run.

Times, as a user runs them (a fresh interpreter each, a fresh output folder):

1. ``mentaltrack occlusion --quick`` -- target at most 15 s on 2 cores;
2. ``mentaltrack occlusion`` with its defaults (10 runs, seven trackers, loops
   1, 2, 3, 5, the memory trackers trained per stage) -- target at most 180 s
   on 2 cores;
3. ``mentaltrack reproduce`` with its defaults -- the baseline, measured in the
   same sitting: the ratio 2 / 3 is what the long occlusions cost against the
   paper's experiment on this machine as it is now;
4. the occlusion defaults again on the folder of 2 -- every trip is reused.

Prints each wall time (and the CPU time of the child), its ratio to the target
and to the baseline. On a machine shared with other work the wall times are
inflated; the ratio to the baseline of the same sitting is the comparable
number. Usage::

    python benchmarks/bench_occlusion.py [--skip-baseline] [--jobs N]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
QUICK_TARGET_S = 15.0
DEFAULT_TARGET_S = 180.0


def timed(command: str, args: list[str], out: Path) -> tuple[float, float]:
    """Wall and CPU time (user + system of the child) of one ``mentaltrack`` command, s."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "mentaltrack.cli", command, "--out", str(out),
           "--no-progress", *args]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    seconds = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    print("   ", proc.stdout.strip().splitlines()[0])
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return seconds, cpu


def main() -> None:
    """Run the benchmark and print the results."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--skip-baseline", action="store_true", help="skip reproduce's baseline")
    p.add_argument("--jobs", type=int, default=None, help="--jobs of the default runs")
    a = p.parse_args()
    jobs = ["--jobs", str(a.jobs)] if a.jobs else []
    print(f"cores: {os.cpu_count()}, python {sys.version.split()[0]}, load average "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        quick, quick_cpu = timed("occlusion", ["--quick"], tmp / "quick")
        print(f"occlusion --quick          {quick:7.1f} s (cpu {quick_cpu:6.1f} s)   ratio to "
              f"the {QUICK_TARGET_S:.0f} s target {quick / QUICK_TARGET_S:.2f}")
        full, full_cpu = timed("occlusion", jobs, tmp / "full")
        print(f"occlusion (defaults)       {full:7.1f} s (cpu {full_cpu:6.1f} s)   ratio to "
              f"the {DEFAULT_TARGET_S:.0f} s target {full / DEFAULT_TARGET_S:.2f}")
        if not a.skip_baseline:
            base, base_cpu = timed("reproduce", jobs, tmp / "reproduce")
            print(f"reproduce (defaults)       {base:7.1f} s (cpu {base_cpu:6.1f} s)   "
                  f"occlusion / reproduce {full / base:.2f} (wall), {full_cpu / base_cpu:.2f} "
                  "(cpu)")
        again, _ = timed("occlusion", jobs, tmp / "full")
        print(f"occlusion, all trips kept  {again:7.1f} s   ratio to the first run "
              f"{again / full:.2f}")
    print(f"load average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
