"""Benchmark: the EKF's share of ``mentaltrack reproduce``, and its step against bare filterpy.

1. **Share of the default run** (the bar: under 15%). ``reproduce`` runs with its
   defaults (10 runs, every default tracker, stages 1-3) in this process with
   one job, in a fresh temporary folder, while the time spent inside
   ``EKFTracker.reset`` and ``EKFTracker.step`` is summed: the share is that
   sum over the wall time of the whole call (training, the other trackers,
   the figures and the outputs included), both measured in the same run. One
   job so that every call is timed here; with two jobs the work is the same,
   spread over two processes.
2. **Step against bare filterpy** (information, no target): one step of the
   tracker (update with three visible cups, then the prediction with an
   efference copy, the gaze and the immutable results) against the same
   filterpy calls made bare on a filter built once -- ``update`` with the same
   measurement functions and ``predict`` with the same ``F``, ``Q`` -- in
   interleaved rounds (fair when other processes load the machine). The ratio
   is the cost of the tracker's checks, fresh filters and results. The UKF's
   step is timed the same way.

Run as ``python benchmarks/bench_ekf.py`` (``--skip-share`` for part 2 only;
``--repeat``/``--number`` change the sampling of part 2).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

try:
    import mentaltrack  # noqa: F401
except ImportError:  # run from a source checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mentaltrack.dynamics import PAN, TURRET, base_frame, stage
from mentaltrack.sensors import Camera, label_initial
from mentaltrack.tasks import ExperimentConfig, ThreeCupsScene, reproduce
from mentaltrack.trackers import EKFTracker

SHARE_TARGET = 0.15


def ekf_share() -> tuple[float, float, int]:
    """Seconds inside the EKF, wall seconds of a default ``reproduce`` (one job), EKF calls."""
    spent = [0.0, 0]
    originals = {name: getattr(EKFTracker, name) for name in ("reset", "step")}

    def timed(method):
        def wrapper(self, *args, **kwargs):
            t0 = time.perf_counter()
            try:
                return method(self, *args, **kwargs)
            finally:
                spent[0] += time.perf_counter() - t0
                spent[1] += 1

        return wrapper

    for name, method in originals.items():
        setattr(EKFTracker, name, timed(method))
    try:
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            reproduce(ExperimentConfig(), out, n_jobs=1, progress=False)
            total = time.perf_counter() - t0
    finally:
        for name, method in originals.items():
            setattr(EKFTracker, name, method)
    return spent[0], total, spent[1]


def _problem(filter_name: str):
    scene = ThreeCupsScene()
    model = scene.robot_model()
    camera = Camera(model, scene.cup_radius)
    rng = np.random.default_rng(0)
    x = scene.start_state()
    obs = label_initial(camera.observe(x, rng), model.bearing(x))
    if not obs.visible.all():
        raise RuntimeError("the benchmark expects all three cups visible at the start")
    tracker = EKFTracker.from_camera(stage(3), camera, filter=filter_name)
    state = tracker.reset(obs, x[[TURRET, PAN]], scene.target)
    u_m = scene.circle_locomotion(15, model.dt)[0]
    return tracker, state, obs, u_m


def _bare_filterpy(tracker: EKFTracker, state, obs, u_m):
    """filterpy's EKF update + predict on a filter made once (the same problem as a step)."""
    from filterpy.kalman import ExtendedKalmanFilter

    n = state.mean.shape[0]
    m = n // 2
    ekf = ExtendedKalmanFilter(dim_x=n, dim_z=n)
    R = np.diag([tracker.bearing_noise**2] * m + [tracker.range_noise**2] * m)
    z = np.concatenate([obs.bearing, obs.range]).reshape(n, 1)
    seen = tuple(range(m))
    gb = state.gaze_in_body
    x0, P0 = state.mean.reshape(n, 1).copy(), np.array(state.covariance)
    dt = tracker.params.dt
    F = base_frame.Fx(x0, dt, u_m)
    moved = base_frame.fx(np.zeros(n), dt, u_m).reshape(n, 1)  # the motion is affine: F x + B

    def bare():
        ekf.x, ekf.P = x0, P0
        ekf.update(z, base_frame.HJacobian, base_frame.hx, R=R, args=(seen,),
                   hx_args=(gb, seen), residual=base_frame.residual_z)
        G = base_frame.Fu(ekf.x, dt, u_m)
        ekf.F, ekf.B, ekf.Q = F, moved, G @ tracker.odometry.covariance @ G.T
        ekf.predict(u=1.0)
        return ekf.x, ekf.P

    return bare


def _timings(funs, repeat: int, number: int) -> list[np.ndarray]:
    """Time per call of each function in each of ``repeat`` interleaved rounds, s."""
    for f in funs:
        f()
    times: list[list[float]] = [[] for _ in funs]
    for _ in range(repeat):
        for f, t in zip(funs, times, strict=True):
            t.append(timeit.timeit(f, number=number) / number)
    return [np.array(t) for t in times]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-share", action="store_true", help="skip the default reproduce")
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--number", type=int, default=100)
    args = parser.parse_args(argv)

    tracker, state, obs, u_m = _problem("ekf")
    bare = _bare_filterpy(tracker, state, obs, u_m)
    out = tracker.step(state, u_m, obs)
    x, P = bare()
    if not (np.allclose(out.state.mean, x.ravel(), rtol=0, atol=1e-12)
            and np.allclose(out.state.covariance, 0.5 * (P + P.T), rtol=0,
                            atol=1e-12 * np.abs(P).max())):
        raise RuntimeError("the tracker and bare filterpy solve different problems")
    ukf, ukf_state, _, _ = _problem("ukf")
    t_step, t_bare, t_ukf = _timings(
        [lambda: tracker.step(state, u_m, obs), bare, lambda: ukf.step(ukf_state, u_m, obs)],
        args.repeat, args.number,
    )
    us = 1e6
    print(f"{args.repeat} interleaved rounds of {args.number} calls: best round (median round)")
    print("one step, 3 cups all visible, with an efference copy (state dim 6, measurement dim 6)")
    for label, t in [("EKFTracker.step, filter='ekf'", t_step),
                     ("filterpy bare ExtendedKalmanFilter update + predict", t_bare),
                     ("EKFTracker.step, filter='ukf'", t_ukf)]:
        print(f"  {label:52s} {t.min() * us:7.1f} us (median {np.median(t) * us:7.1f})")
    print(f"  ratio EKF step / bare filterpy: {t_step.min() / t_bare.min():.2f}x "
          f"(median {np.median(t_step) / np.median(t_bare):.2f}x)")

    if not args.skip_share:
        print("\ndefault `reproduce` (10 runs, trackers learned, ekf, mpc; one job) ...",
              flush=True)
        ekf_s, total_s, calls = ekf_share()
        share = ekf_s / total_s
        verdict = "met" if share < SHARE_TARGET else "NOT met"
        print(f"  time in EKFTracker.reset/step: {ekf_s:.2f} s over {calls} calls "
              f"({ekf_s / calls * us:.0f} us a call)")
        print(f"  wall time of reproduce:        {total_s:.2f} s")
        print(f"  target: EKF share < {SHARE_TARGET:.0%} of reproduce: {verdict} ({share:.1%})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
