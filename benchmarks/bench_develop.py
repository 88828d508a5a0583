"""Benchmark of ``mentaltrack develop``, against ``mentaltrack reproduce`` in the same run.

Times, as a user runs them (a fresh interpreter each, a fresh output folder):

1. ``mentaltrack develop --quick`` -- target at most 15 s on 2 cores (the CI run);
2. ``mentaltrack reproduce --quick`` -- its baseline: the ratio 1 / 2;
3. ``mentaltrack develop`` with its defaults (10 runs, every condition, 12
   checkpoints) -- target at most 120 s on 2 cores;
4. ``mentaltrack reproduce`` with its defaults -- the baseline: the ratio 3 / 4
   (what developing costs beside the end-state experiment);
5. ``develop`` again on the folder of 3 -- every unit is reused (resume).

Each time is the wall time and the CPU time of the command's process and its
workers (``resource.getrusage(RUSAGE_CHILDREN)``): on a machine shared with other
work the wall time grows while the CPU time stays put, so both are printed,
and the ratios are taken between commands run in the same sitting. Usage::

    python benchmarks/bench_develop.py [--skip-defaults] [--jobs N]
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
DEFAULT_TARGET_S = 120.0


def timed(command: str, args: list[str], out: Path) -> tuple[float, float]:
    """Wall and CPU seconds of one ``mentaltrack`` command in a fresh interpreter."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("OMP_NUM_THREADS", "1")
    cmd = [sys.executable, "-m", "mentaltrack.cli", command, "--out", str(out), "--no-progress",
           *args]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    print("   ", proc.stdout.strip().splitlines()[0])
    return wall, cpu


def main() -> None:
    """Run the benchmark and print the results."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--skip-defaults", action="store_true",
                   help="time the --quick runs only")
    p.add_argument("--jobs", default=None, help="--jobs of the default runs (default: the CLI's)")
    a = p.parse_args()
    jobs = ["--jobs", a.jobs] if a.jobs else []
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"cores: {os.cpu_count()}, load average {load:.1f}, python {sys.version.split()[0]}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        dq = timed("develop", ["--quick"], tmp / "dq")
        rq = timed("reproduce", ["--quick"], tmp / "rq")
        print(f"develop --quick     {dq[0]:7.1f} s wall {dq[1]:7.1f} s cpu   ratio to the "
              f"{QUICK_TARGET_S:.0f} s target {dq[0] / QUICK_TARGET_S:.2f}")
        print(f"reproduce --quick   {rq[0]:7.1f} s wall {rq[1]:7.1f} s cpu   develop/reproduce "
              f"{dq[0] / rq[0]:.2f} (wall), {dq[1] / rq[1]:.2f} (cpu)")
        if a.skip_defaults:
            return
        dd = timed("develop", jobs, tmp / "dd")
        rd = timed("reproduce", jobs, tmp / "rd")
        print(f"develop (defaults)  {dd[0]:7.1f} s wall {dd[1]:7.1f} s cpu   ratio to the "
              f"{DEFAULT_TARGET_S:.0f} s target {dd[0] / DEFAULT_TARGET_S:.2f}")
        print(f"reproduce (defaults){rd[0]:7.1f} s wall {rd[1]:7.1f} s cpu   develop/reproduce "
              f"{dd[0] / rd[0]:.2f} (wall), {dd[1] / rd[1]:.2f} (cpu)")
        again = timed("develop", jobs, tmp / "dd")
        print(f"develop, units kept {again[0]:7.1f} s wall {again[1]:7.1f} s cpu   ratio to the "
              f"first run {again[0] / dd[0]:.2f}")


if __name__ == "__main__":
    main()
