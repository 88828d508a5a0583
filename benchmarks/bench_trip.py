"""Benchmark: what the test trip's per-step checks of a tracker's result cost.

:func:`mentaltrack.tasks.mental_tracking_trip` checks every
:class:`~mentaltrack.trackers.TrackerStep` its tracker returns (joint rates,
their sum, the stage's turret, the belief's shape and range). The trip is on
the hot path of ``mentaltrack reproduce``, so the check must cost little
beside a step of the trip. Timed in the same run, rounds interleaved:

``check``
    the trip's check on one real step result of the EKF tracker (the cheapest
    library tracker, so the largest relative cost), per call;
``trip step``
    a whole trip of the EKF tracker in stage 3 (300 steps, checks included),
    per step.

Target: ``check`` <= 5% of ``trip step`` (best rounds; medians printed too).

Run as ``python benchmarks/bench_trip.py`` (``--repeat``/``--number`` change the
sampling).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import timeit
from pathlib import Path

import numpy as np

try:
    import mentaltrack  # noqa: F401
except ImportError:  # run from a source checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mentaltrack.dynamics import PAN, TURRET, stage
from mentaltrack.sensors import Camera, label_initial
from mentaltrack.tasks import ThreeCupsScene, mental_tracking_trip
from mentaltrack.tasks.protocol import _step_problem
from mentaltrack.trackers import EKFTracker

TARGET = 0.05
STEPS = 15


def main() -> None:
    """Run the benchmark and print the ratio."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=7, help="interleaved rounds")
    p.add_argument("--number", type=int, default=2000, help="checks per round")
    a = p.parse_args()
    scene = ThreeCupsScene()
    model = scene.robot_model()
    camera = Camera(model, scene.cup_radius)
    tracker = EKFTracker.from_camera(stage(3), camera)
    x = scene.start_state()
    obs = label_initial(camera.observe(x, np.random.default_rng(0)), model.bearing(x))
    state = tracker.reset(obs, x[[TURRET, PAN]], scene.target)
    out = tracker.step(state, scene.circle_locomotion(STEPS, model.dt)[0], None)
    if _step_problem(out, 3, True) is not None:
        raise RuntimeError("the EKF's step result should pass the check")
    n_steps = scene.n_locations * STEPS

    def check() -> None:
        _step_problem(out, 3, True)

    def trip() -> None:
        mental_tracking_trip(tracker, scene, np.random.default_rng(1), camera=camera,
                             steps_per_location=STEPS)

    checks, steps = [], []
    for _ in range(a.repeat):
        checks.append(timeit.timeit(check, number=a.number) / a.number)
        steps.append(timeit.timeit(trip, number=1) / n_steps)
    best = min(checks) / min(steps)
    print(f"check     : best {min(checks) * 1e6:6.2f} us, median "
          f"{statistics.median(checks) * 1e6:6.2f} us per step")
    print(f"trip step : best {min(steps) * 1e6:6.2f} us, median "
          f"{statistics.median(steps) * 1e6:6.2f} us per step (EKF, stage 3, checks included)")
    print(f"ratio check / trip step: {best:.3f} (best rounds; median "
          f"{statistics.median(checks) / statistics.median(steps):.3f}); target <= {TARGET}"
          f" -> {'ok' if best <= TARGET else 'MISSED'}")


if __name__ == "__main__":
    main()
