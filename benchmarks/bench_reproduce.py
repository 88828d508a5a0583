"""Benchmark of ``mentaltrack reproduce``: the README's main job and the CI smoke run.

Times, as a user runs them (a fresh interpreter each, a fresh output folder):

1. ``mentaltrack reproduce --quick`` -- target at most 10 s on 2 cores;
2. ``mentaltrack reproduce`` with its defaults (10 runs, every tracker) --
   target at most 60 s on 2 cores; the paper's result is checked on its
   ``summary.json`` (:func:`mentaltrack.tasks.scoring.paper_claims`);
3. the same defaults with ``--jobs 1`` -- the baseline, measured in the same
   run: the ratio 3 / 2 is the speed-up of the parallel sweep;
4. the defaults again on the folder of 2 -- every run is reused (resume).

Prints each wall time, its ratio to the target and the speed-up. Usage::

    python benchmarks/bench_reproduce.py [--skip-baseline] [--trackers learned,ekf,mpc]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from mentaltrack.tasks.scoring import paper_claims  # noqa: E402

QUICK_TARGET_S = 10.0
DEFAULT_TARGET_S = 60.0


def timed(args: list[str], out: Path) -> float:
    """Wall time of one ``mentaltrack`` command in a fresh interpreter, s."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "mentaltrack.cli", "reproduce", "--out", str(out),
           "--no-progress", *args]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    print("   ", proc.stdout.strip().splitlines()[0])
    return seconds


def main() -> None:
    """Run the benchmark and print the results."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--skip-baseline", action="store_true", help="skip the --jobs 1 baseline")
    p.add_argument("--trackers", default=None, help="trackers to run (default: the CLI's)")
    a = p.parse_args()
    extra = ["--trackers", a.trackers] if a.trackers else []
    print(f"cores: {os.cpu_count()}, python {sys.version.split()[0]}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        quick = timed(["--quick", *extra], tmp / "quick")
        print(f"reproduce --quick         {quick:7.1f} s   ratio to the {QUICK_TARGET_S:.0f} s "
              f"target {quick / QUICK_TARGET_S:.2f}")
        full = timed(extra, tmp / "full")
        print(f"reproduce (defaults)      {full:7.1f} s   ratio to the {DEFAULT_TARGET_S:.0f} s "
              f"target {full / DEFAULT_TARGET_S:.2f}")
        summary = json.loads((tmp / "full" / "summary.json").read_text())
        for c in paper_claims(summary):
            print(f"    {'ok  ' if c.ok else 'FAIL'} {c.tracker:8s} stage {c.stage}  "
                  f"{c.text:28s} measured {c.value:.3f}")
        if not a.skip_baseline:
            base = timed(["--jobs", "1", *extra], tmp / "baseline")
            print(f"reproduce --jobs 1        {base:7.1f} s   speed-up of the default jobs "
                  f"{base / full:.2f}x")
        again = timed(extra, tmp / "full")
        print(f"reproduce, all runs kept  {again:7.1f} s   ratio to the first run "
              f"{again / full:.2f}")


if __name__ == "__main__":
    main()
