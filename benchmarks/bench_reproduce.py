"""Benchmark of ``mentaltrack reproduce``: the README's main job and the CI smoke run.

Times, as a user runs them (a fresh interpreter each, a fresh output folder),
in one sitting:

1. ``mentaltrack reproduce`` with its defaults (10 runs, every default
   tracker, all local cores) -- target at most 5 s on 2 cores; the paper's
   result is checked on its ``summary.json``
   (:func:`mentaltrack.tasks.scoring.paper_claims`);
2. the same with ``--jobs 1`` -- the baseline: the ratio 2 / 1 is the
   speed-up of the parallel sweep;
3. the defaults again with the trained models kept but every run record and
   output removed -- everything but the training (the learners' share is
   1 minus 3, the rest is the sweep's);
4. the defaults again on the folder of 1 -- every run is reused (resume);
5. ``reproduce --quick`` (its default is one job) against 2 s, and with
   ``--jobs 2``, the ratio the speed-up of two jobs.

Prints each wall time, its ratio to the target and the speed-ups. Usage::

    python benchmarks/bench_reproduce.py [--skip-baseline] [--skip-quick]
        [--trackers learned,ekf,mpc] [--profile]

``--profile`` also prints the top lines of a cProfile of the defaults with
``--jobs 1`` in this process (cumulative time).

Issue 14, item 1 (the defaults in 5 s, ``--quick`` in 2 s): not met. Same
sitting, the branch point (main at cfd7ee3) then this work, load average at
the start of each as printed (another engineer's mypy and pytest shared the
2 cores throughout; ``vmstat`` showed both busy with none of this work
running, so wall times wander by a factor 2 between minutes):

- ``bench_reproduce.py``, load 2.18 then 1.75: defaults 7.73 -> 7.46 s,
  ``--jobs 1`` 11.85 -> 10.76 s, models kept 6.52 -> 7.59 s, all runs kept
  2.27 -> 2.44 s, ``--quick`` 6.11 -> 5.58 s, ``--quick`` models kept
  3.48 -> 4.19 s;
- the defaults, the two alternated three times (load 5.1-7.1): wall 30.3,
  26.5, 23.2 s -> 18.3, 18.0, 19.2 s; CPU (user + sys, workers included)
  21.0, 18.2, 17.2 s -> 12.1, 12.0, 13.4 s; ``--quick`` (load 5.1): wall
  7.9, 5.9, 5.9 s -> 5.3, 5.4, 5.5 s, CPU 7.3, 5.4, 5.3 s -> 4.8, 4.8, 5.1 s.

- later, alternated four times more (load 2.5-5.0 and rising): wall 28.3,
  21.9, 23.4, 30.7 s -> 19.3, 14.7, 20.7, 25.1 s; CPU 27.1, 21.2, 22.6,
  29.8 s -> 18.6, 14.3, 19.8, 22.5 s. A ``bench_reproduce.py`` pair in
  between (load 1.4 then 2.4, the other work starting again during the
  second) gave the reverse, 11.4 -> 14.8 s for the defaults: one pair of
  runs says nothing on this machine; the alternated ones, where each pair
  shares its minute, always favour this work (wall ratio 0.68-0.84).
  The models-kept and all-kept rows went the wrong way within that noise
  (neither path changed but for the sweep's order and the faster trips).
- ``--profile`` (cProfile of the defaults with ``--jobs 1``, load 5, 18.1 s
  inflated): trips 10.9 s (``EKFTracker.step`` 9 000 calls 4.55 s, of it
  filterpy's import 1.75 s; ``MPCTracker.step`` 9 000 calls 3.57 s, of it
  ``GazeMPC.command`` 2.15 s), training ``online._advance`` 3.54 s (one batch
  of 10 runs), ``write_figures`` 2.27 s (``savefig`` 1.2 s), ``check_array``
  321 000 calls 1.43 s; ``scipy.optimize`` is no longer imported.

What changed, all with the outputs identical (records, models, choices.csv,
the four PNGs, summary.json but its ``seconds``, for the defaults,
``--quick`` and ``--learning scripted``):

- ``associate`` scores the 3! (up to 4! = 24) assignments in one NumPy
  reduction instead of importing ``scipy.optimize`` (0.4 s in every process
  that labels a first frame or trains) for ``linear_sum_assignment``; SciPy
  beyond 4 cups. It takes the matched detections by one fancy index (it
  called ``take_along_axis`` four times a frame).
- ``RobotModel.f`` on NumPy works on whole arrays (72 -> 32 us for one
  state; 15 300 calls), ``sinc`` computes only the branch every argument
  takes, ``_join`` stacks without broadcasting equal shapes.
- ``LearnedTracker.step`` calls the pair's unchecked paths on the arrays it
  has checked (a learned trip of 5 runs at stage 3: 0.43 -> 0.18 s).
- the sweep trains a learner in one batch when trips of trackers that do not
  learn can fill the other worker: 10 runs cost 3.3 s in one batch, 5.6 s in
  two of 5, and the EKF's stage-3 trips then import filterpy in one worker,
  not both (timeline, load 1.5: the training ends at 4.3 s while the other
  worker steps the EKF's 30 trips, both share the MPC's, the sweep ends at
  6.1 s).
- the trips write the robots' inputs in place.

What remains (the timeline of this work's defaults, load 1.5, 7.5 s in
all): 0.54 s to the first job (interpreter, numpy, mentaltrack, the pool's
workers); the learned tracker's job 3.8 s (its training about 3.3 s: ~1 800
steps of the online loop on a vectorised batch, each a few dozen small NumPy
calls -- association, the stop rules' book-keeping, the two networks' passes
-- then its 30 trips); the EKF's trips 3.8 s (stages 1-2 1.0 s; stage 3 2.8 s,
of it filterpy's import about 0.9 s -- ``filterpy.kalman`` imports
``filterpy.stats``, which imports ``scipy.stats`` -- and a fresh filterpy
filter, ``Fu``, ``Fx`` and ``fx`` at every step); the MPC's 3.0 s (about 250
us a step: the condensed QP, the warm-start and solution objects, ``f`` and
the bearings); the still tracker's 0.4 s; then 1.4 s after the sweep for the
summary and the figures (four PNGs with constrained layout, 0.8-0.95 s, and
matplotlib's import 0.3 s; their bytes are part of the output, so their
rendering was left alone). So 0.54 + 11.0 / 2 + 1.4 = 7.4 s: the work in the
pool must shrink by about 5 s of CPU for 5 s. ``--quick`` runs in one process:
start-up 0.4 s, filterpy 0.65 s, figures and matplotlib 1.2 s are 2.25 s
before any training or trip. Meeting 5 s and 2 s needs the EKF's predictions
without filterpy's import (its ``predict`` is ``x = fx(x)``, ``P = F P F^T +
Q``), an online loop at half its cost per step, and the same figures drawn
for less -- changes of design, not of speed alone.

Where the time went before (profile and timeline, 2 shared cores, load 1-3 from other
work; main's learning loop, before issue 9's online loop):

- before this round's work (main at the branch point): defaults 17.4 s wall,
  31.6 s CPU; ``--jobs 1`` 32.6 s under cProfile: training 16.5 s
  (``learners._fused.run_phase`` 14.0 s; its batches of 5 and 10 runs cost
  12.3 and 15.7 s: vectorised, a batch costs little more than one run), 90
  test trips 13.2 s, of which ``RobotModel.f`` 4.6 s (37 500 calls, 55 us
  each for one state, 70 us for ten), ``MPCTracker.step`` 3.7 s,
  ``EKFTracker.step`` 2.9 s, ``LearnedTracker.step`` 1.7 s; figures 2.0 s
  (``savefig`` of 4 PNGs 1.1 s, matplotlib's import 0.45 s); imports 2.3 s
  (filterpy 0.63 s through scipy.stats, scipy.optimize 0.54 s for the
  assignment solver, matplotlib 0.5 s; torch, control and casadi are not
  imported by ``reproduce``); the store's JSON, checksums and renames of
  90 records and 30 models about 0.1 s.
- trips one at a time: per step of a trip (single-run calls, no load)
  ``model.f`` 55 us, ``model.bearing`` 62 us (it computed ``g`` whole),
  ``odometry.move`` 9 us, the harness's checks 5 us, the tracker's step
  (EKF stage 3 about 250 us in filterpy and base-frame functions; MPC 250
  us, of it 86 us in the QP; learned 107 us).
- the process pool: two training batches of 5 runs filled both cores first,
  then 60 single-trip jobs; a worker imports numpy, joblib and mentaltrack
  (0.3 s) and, for an EKF trip of stage 3, filterpy (0.65 s).
- after: trips of one tracker and stage are stepped for up to 8 runs at
  once (one ``model.f`` for all; 10 runs of a stage: EKF 0.17-0.47 s, MPC
  0.45 s, against 0.28-0.88 s and 0.58 s one run at a time, same process),
  ``model.bearing`` computes bearings only (29 us instead of 61),
  ``check_array`` takes a float64 array as it is; the sweep trains on every
  core, then tests on every core, trips in jobs of up to 8 runs (a timeline:
  both training batches of 5 runs end together, the 12 trip jobs follow on
  both workers). Keeping one core for the tests while the other trains all
  10 runs was tried and dropped: in its timeline the testing worker was done
  after 10.3 s and idle until the training ended at 20.7 s (main's learner,
  load 3).
- sittings after, all on a loaded machine (the load average of the other
  engineers' work rose from 1.9 to 4.8 during them; no two agree to better
  than a factor 2): with the core kept for the tests, defaults 20.1 s (4.0x
  the target) and ``--jobs 1`` 24.8 s (1.23x), then 31.5 and 26.9 s (0.85x);
  models kept (no training) 7.2 s, all runs kept 1.6 s; ``--quick`` 4.4 s
  (2.2x its target), models kept 3.2 s, ``--quick --jobs 2`` slower than one
  job (5.9 against 5.3 s: two workers' start-up). With main's learner the
  training is the critical path (about 13 s of the defaults' 20 s): 5 s
  cannot be met. Issue 9's online loop trains the 3 stages x 10 runs in
  about 3 s in one process (5 runs 2.0 s); what is left then is the trips
  (about 5 s of CPU over the two cores for the EKF and MPC, the trackers'
  own steps: filterpy, the QP and their per-step checks), the figures (1 s:
  matplotlib's import 0.45 s, 4 PNGs 0.5 s) and start-up (0.3 s per
  interpreter, filterpy 0.65 s in the worker that steps the EKF in stage 3).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from mentaltrack.tasks.scoring import paper_claims  # noqa: E402

QUICK_TARGET_S = 2.0
DEFAULT_TARGET_S = 5.0


def timed(args: list[str], out: Path) -> float:
    """Wall time of one ``mentaltrack reproduce`` in a fresh interpreter, s."""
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


def keep_models_only(folder: Path, into: Path) -> None:
    """Copy ``folder``'s trained models (only) into a fresh folder ``into``."""
    into.mkdir()
    if (folder / "models").is_dir():
        shutil.copytree(folder / "models", into / "models")


def profile(extra: list[str]) -> None:
    """Print the top lines of a cProfile of the defaults with one job, in this process."""
    import cProfile
    import io
    import pstats

    from mentaltrack.cli import main as cli_main

    with tempfile.TemporaryDirectory() as tmp:
        pr = cProfile.Profile()
        pr.enable()
        cli_main(["reproduce", "--out", tmp, "--no-progress", "--jobs", "1", *extra])
        pr.disable()
    buf = io.StringIO()
    pstats.Stats(pr, stream=buf).sort_stats("cumulative").print_stats(25)
    print(buf.getvalue())


def main() -> None:
    """Run the benchmark and print the results."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--skip-baseline", action="store_true", help="skip the --jobs 1 baseline")
    p.add_argument("--skip-quick", action="store_true", help="skip the --quick runs")
    p.add_argument("--trackers", default=None, help="trackers to run (default: the CLI's)")
    p.add_argument("--profile", action="store_true", help="print a profile of --jobs 1")
    a = p.parse_args()
    extra = ["--trackers", a.trackers] if a.trackers else []
    print(f"cores: {os.cpu_count()}, python {sys.version.split()[0]}, load average "
          f"{os.getloadavg()[0]:.2f} at the start (other processes share the cores)")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        full = timed(extra, tmp / "full")
        print(f"reproduce (defaults)           {full:6.2f} s   ratio to the "
              f"{DEFAULT_TARGET_S:.0f} s target {full / DEFAULT_TARGET_S:.2f}")
        summary = json.loads((tmp / "full" / "summary.json").read_text())
        for c in paper_claims(summary):
            print(f"    {'ok  ' if c.ok else 'FAIL'} {c.tracker:8s} stage {c.stage}  "
                  f"{c.text:28s} measured {c.value:.3f}")
        if not a.skip_baseline:
            base = timed(["--jobs", "1", *extra], tmp / "baseline")
            print(f"reproduce --jobs 1             {base:6.2f} s   speed-up of the default "
                  f"jobs {base / full:.2f}x")
        keep_models_only(tmp / "full", tmp / "untrained")
        rest = timed(extra, tmp / "untrained")
        print(f"reproduce, models kept         {rest:6.2f} s   everything but the training: "
              f"the training took about {max(full - rest, 0.0):.2f} s of the defaults' wall")
        again = timed(extra, tmp / "full")
        print(f"reproduce, all runs kept       {again:6.2f} s   ratio to the first run "
              f"{again / full:.2f}")
        if not a.skip_quick:
            quick = timed(["--quick", *extra], tmp / "quick")
            print(f"reproduce --quick (1 job)      {quick:6.2f} s   ratio to the "
                  f"{QUICK_TARGET_S:.0f} s target {quick / QUICK_TARGET_S:.2f}")
            quick2 = timed(["--quick", "--jobs", "2", *extra], tmp / "quick2")
            print(f"reproduce --quick --jobs 2     {quick2:6.2f} s   speed-up of two jobs "
                  f"{quick / quick2:.2f}x")
            keep_models_only(tmp / "quick", tmp / "quick-untrained")
            qrest = timed(["--quick", *extra], tmp / "quick-untrained")
            print(f"reproduce --quick, models kept {qrest:6.2f} s   everything but the "
                  f"training")
    if a.profile:
        profile(extra)


if __name__ == "__main__":
    main()
