"""Benchmark: the EKF tracker's step against filterpy's bare predict + update.

All sides solve the same problem, timed in the same run with their rounds
interleaved (fair when other processes load the machine): three cups (state
dimension 6), all visible (measurement dimension 6: three bearings, three
ranges), one update and one predict per step. The filterpy baselines call
``ExtendedKalmanFilter.predict`` and ``update`` directly on a filter they own,
with the measurement function, its Jacobian and the bearing-wrapping residual
of the tracker (so the difference is the tracker's own work):

``bare``
    the literal baseline: a fixed ``F`` and ``Q``, ``predict()``, ``update()``;
``bare + motion model``
    the same calls with ``F``, ``B`` and ``Q`` computed each step from the
    efference copy by the exact relative-motion model (the part of the work a
    filterpy user of this model cannot avoid).

The tracker's step adds argument checks, the gaze command, the joint
integration, the belief, the symmetrised read-only covariance and the
immutable results. Target: ``EKFTracker.step`` <= 1.5x the bare baseline.

Run as ``python benchmarks/bench_ekf.py`` (``--repeat``/``--number`` change the
sampling: best of ``repeat`` rounds of ``number`` calls).
"""

from __future__ import annotations

import argparse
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
from mentaltrack.tasks import ThreeCupsScene
from mentaltrack.trackers.ekf import (
    EKFTracker,
    _h_jacobian,
    _hx,
    _relative_motion,
    _wrapped_residual,
)

TARGET = 1.5


def _problem():
    scene = ThreeCupsScene()
    model = scene.robot_model()
    camera = Camera(model, scene.cup_radius)
    rng = np.random.default_rng(0)
    x = scene.start_state()
    obs = label_initial(camera.observe(x, rng), model.bearing(x))
    if not obs.visible.all():
        raise RuntimeError("the benchmark expects all three cups visible at the start")
    tracker = EKFTracker.from_camera(stage(3), camera)
    state = tracker.reset(obs, x[[TURRET, PAN]], scene.target)
    u_m = scene.circle_locomotion(15, model.dt)[0]
    return tracker, state, obs, u_m


def _baselines(tracker, state, obs, u_m):
    from filterpy.kalman import ExtendedKalmanFilter

    n = state.mean.shape[0]
    m = n // 2
    ekf = ExtendedKalmanFilter(dim_x=n, dim_z=n)
    F_fixed = np.eye(n)
    Q_fixed = 1e-6 * np.eye(n)
    R = np.diag([tracker.bearing_noise**2] * m + [tracker.range_noise**2] * m)
    z = np.concatenate([obs.bearing, obs.range]).reshape(n, 1)
    idx = tuple(range(m))
    gb = state.gaze_in_body
    x0 = state.mean.reshape(n, 1).copy()
    P0 = np.array(state.covariance)
    v, w = u_m.tolist()
    dt = tracker.params.dt
    scale = tuple(np.sqrt(np.diag(tracker.odometry.covariance)).tolist())
    F_index = np.array(
        [(i + a) * n + i + b for i in range(0, n, 2) for a in (0, 1) for b in (0, 1)]
    )

    def bare():
        ekf.x, ekf.P = x0, P0
        ekf.F, ekf.Q = F_fixed, Q_fixed
        ekf.predict()
        ekf.update(z, _h_jacobian, _hx, R=R, args=(idx,), hx_args=(gb, idx),
                   residual=_wrapped_residual)

    def bare_model():
        ekf.x, ekf.P = x0, P0
        ekf.update(z, _h_jacobian, _hx, R=R, args=(idx,), hx_args=(gb, idx),
                   residual=_wrapped_residual)
        c, sn, ox, oy, G = _relative_motion(ekf.x.ravel().tolist(), v, w, dt, scale)
        F = np.zeros(n * n)
        F[F_index] = [c, sn, -sn, c] * m
        ekf.F = F.reshape(n, n)
        ekf.B = np.array([ox, oy] * m).reshape(n, 1)
        Gs = np.array(G).reshape(n, 2)
        ekf.Q = Gs @ Gs.T
        ekf.predict(u=1.0)

    def bare_predict():
        ekf.x, ekf.P = x0, P0
        ekf.F, ekf.Q = F_fixed, Q_fixed
        ekf.B = 0
        ekf.predict()

    return bare, bare_model, bare_predict


def _best(funs, repeat: int, number: int) -> list[float]:
    """Best time per call of each function, their rounds interleaved."""
    for f in funs:
        f()
    times = [[] for _ in funs]
    for _ in range(repeat):
        for f, t in zip(funs, times, strict=True):
            t.append(timeit.timeit(f, number=number))
    return [min(t) / number for t in times]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=60)
    parser.add_argument("--number", type=int, default=300)
    args = parser.parse_args(argv)
    tracker, state, obs, u_m = _problem()
    bare, bare_model, bare_predict = _baselines(tracker, state, obs, u_m)
    step_obs = lambda: tracker.step(state, u_m, obs)  # noqa: E731
    step_blind = lambda: tracker.step(state, u_m, None)  # noqa: E731
    t_step, t_bare, t_model, t_blind, t_pred = _best(
        [step_obs, bare, bare_model, step_blind, bare_predict], args.repeat, args.number
    )
    us = 1e6
    print("EKF step, 3 cups, all visible (state dim 6, measurement dim 6)")
    print(f"  EKFTracker.step(state, u_m, observation)   {t_step * us:7.1f} us")
    print(f"  filterpy bare predict() + update()          {t_bare * us:7.1f} us"
          f"   ratio {t_step / t_bare:5.2f}x")
    print(f"  filterpy bare + motion model (F, B, Q)      {t_model * us:7.1f} us"
          f"   ratio {t_step / t_model:5.2f}x")
    print("EKF step without an observation (predict only)")
    print(f"  EKFTracker.step(state, u_m, None)           {t_blind * us:7.1f} us")
    print(f"  filterpy bare predict()                     {t_pred * us:7.1f} us"
          f"   ratio {t_blind / t_pred:5.2f}x")
    ratio = t_step / t_bare
    verdict = "met" if ratio <= TARGET else "NOT met"
    print(f"target: EKFTracker.step <= {TARGET}x filterpy bare predict + update: "
          f"{verdict} ({ratio:.2f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
