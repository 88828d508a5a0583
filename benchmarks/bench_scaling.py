"""Benchmark: how ``mentaltrack reproduce`` grows with the number of runs.

For each number of runs (default 10, 20, 40 and 80) it times ``mentaltrack
reproduce --runs N`` in a fresh interpreter and a fresh output folder, on the
default process pool (all local cores), and measures the peak memory of the
whole process tree (the command, its workers and their children), sampled
every 50 ms: the sum over the processes of their proportional set size (PSS:
a page shared by k processes counts 1/k in each, so shared libraries are not
counted once per worker), or of their resident set size where PSS cannot be
read. Then it runs the largest number again on a local Dask cluster of 2
workers (``--backend dask --jobs 2``) against the default pool.

It prints a table (runs, wall time, peak memory, time and memory per run) and
the fitted exponents ``b`` of ``time ~ a * runs**b`` and ``memory ~ a *
runs**b`` (least squares on the logarithms); growth at most linear means
``b <= 1.1``. A fixed cost (start-up, imports, figures) pulls ``b`` below 1,
so the table also gives the marginal time per added run between consecutive
rows. Usage::

    python benchmarks/bench_scaling.py [--runs 10,20,40,80] [--quick] [--skip-dask]

``--quick`` scales the CI smoke configuration instead (``reproduce --quick``,
short trips, a small training budget). Needs psutil (installed with the
``distributed`` extra, as Dask is).

One sitting (main's learning loop; 2 cores shared with other work, load
average 1.8 at the start and up to 5.6 during it)::

     runs   wall s  peak MiB   s/run  MiB/run  marginal s/run
       10    24.83       307   2.483    30.67
       20    59.05       353   2.953    17.64           3.422
       40   107.78       401   2.695    10.02           2.436
       80   180.20       519   2.252     6.48           1.810
    fitted exponent of time   against runs:  0.94
    fitted exponent of memory against runs:  0.25
    80 runs on a local Dask cluster of 2 workers: 148.23 s, 559 MiB; default
    pool 180.20 s, 519 MiB (Dask / pool: time 0.82x, memory 1.08x)

Memory is mostly the interpreters (about 300 MiB for the command and two
workers); the rest grows with the size of a training batch (5 runs at 10
runs, 16 at 80), which is bounded at 16 runs, and trip jobs hold at most 8
runs, so the peak levels off; the records kept are about 3 kB a trip.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
TARGET_EXPONENT = 1.1


def _tree_memory(proc: object) -> int:
    """Memory of a process and its descendants now, bytes (PSS, else RSS)."""
    import psutil

    total = 0
    try:
        procs = [proc, *proc.children(recursive=True)]
    except psutil.Error:
        return 0
    for p in procs:
        try:
            try:
                total += p.memory_full_info().pss
            except (AttributeError, psutil.AccessDenied):
                total += p.memory_info().rss
        except psutil.Error:  # gone meanwhile
            continue
    return total


def run(runs: int, out: Path, extra: list[str]) -> tuple[float, int]:
    """Wall time (s) and peak memory of the process tree (bytes) of one ``reproduce``."""
    import psutil

    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "mentaltrack.cli", "reproduce", "--out", str(out),
           "--no-progress", "--runs", str(runs), *extra]
    peak = [0]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    watched = psutil.Process(proc.pid)
    done = threading.Event()

    def sample() -> None:
        while not done.is_set():
            peak[0] = max(peak[0], _tree_memory(watched))
            done.wait(0.05)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    stdout, stderr = proc.communicate()
    seconds = time.perf_counter() - t0
    done.set()
    sampler.join()
    if proc.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{stderr[-3000:]}")
    return seconds, peak[0]


def exponent(x: list[float], y: list[float]) -> float:
    """The slope ``b`` of ``log y = log a + b log x`` by least squares."""
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def main() -> None:
    """Run the benchmark and print the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", default="10,20,40,80", help="comma-separated numbers of runs")
    p.add_argument("--quick", action="store_true", help="scale the --quick configuration")
    p.add_argument("--skip-dask", action="store_true", help="skip the Dask cluster run")
    a = p.parse_args()
    sizes = sorted(int(s) for s in a.runs.split(","))
    if len(sizes) < 2 or sizes[0] < 1:
        p.error(f"--runs must name at least two numbers >= 1, got {a.runs!r}")
    extra = ["--quick", "--jobs", "-1"] if a.quick else []
    print(f"cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.2f} at the start (the "
          f"cores are shared with other work); configuration: "
          f"{'--quick' if a.quick else 'defaults'}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            seconds, peak = run(n, Path(tmp) / f"runs{n}", extra)
            rows.append((n, seconds, peak))
            print(f"  measured {n} runs: {seconds:.2f} s, {peak / 2**20:.0f} MiB", flush=True)
        dask = None
        if not a.skip_dask:
            dask = run(sizes[-1], Path(tmp) / "dask", [*extra, "--backend", "dask", "--jobs", "2"])
    print()
    print(f"{'runs':>5} {'wall s':>8} {'peak MiB':>9} {'s/run':>7} {'MiB/run':>8} "
          f"{'marginal s/run':>15}")
    for i, (n, seconds, peak) in enumerate(rows):
        marginal = "" if i == 0 else (
            f"{(seconds - rows[i - 1][1]) / (n - rows[i - 1][0]):15.3f}")
        print(f"{n:5d} {seconds:8.2f} {peak / 2**20:9.0f} {seconds / n:7.3f} "
              f"{peak / 2**20 / n:8.2f} {marginal}")
    runs = [r[0] for r in rows]
    b_time = exponent(runs, [r[1] for r in rows])
    b_mem = exponent(runs, [r[2] for r in rows])
    for what, b in (("time", b_time), ("memory", b_mem)):
        verdict = "at most linear" if b <= TARGET_EXPONENT else "FASTER than linear"
        print(f"fitted exponent of {what:6s} against runs: {b:5.2f} ({verdict}; target <= "
              f"{TARGET_EXPONENT})")
    if dask is not None:
        n, seconds, peak = rows[-1]
        print(f"{n} runs on a local Dask cluster of 2 workers: {dask[0]:.2f} s, "
              f"{dask[1] / 2**20:.0f} MiB; default pool {seconds:.2f} s, {peak / 2**20:.0f} MiB"
              f" (Dask / pool: time {dask[0] / seconds:.2f}x, memory "
              f"{dask[1] / max(peak, 1):.2f}x)")
    if not all(math.isfinite(r[1]) for r in rows):
        sys.exit(1)


if __name__ == "__main__":
    main()
