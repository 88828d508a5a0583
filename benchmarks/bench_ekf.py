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

The tracker's step calls the same ``update`` (filterpy's, with the same three
functions) and computes the linear prediction itself (the motion model is
affine); it adds the argument checks, the motion model, the gaze command, the
joint integration, the belief, the symmetrised read-only covariance and the
immutable results. Before timing, the tracker's step is checked to give the
numbers of ``bare + motion model`` (the same problem). Every call of every side
starts from the same state, so all rounds do identical work.

Target: ``EKFTracker.step`` <= 1.5x the bare baseline, judged on the best round
of each (the least disturbed by other processes); the median round is printed
too.

Run as ``python benchmarks/bench_ekf.py`` (``--repeat``/``--number`` change the
sampling: ``repeat`` interleaved rounds of ``number`` calls each).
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
        ekf.F, ekf.B, ekf.Q = F_fixed, 0, Q_fixed
        ekf.predict()
        ekf.update(z, _h_jacobian, _hx, R=R, args=(idx,), hx_args=(gb, idx),
                   residual=_wrapped_residual)

    def bare_model():
        """Update, then the exact motion model through F, B, Q and filterpy's predict."""
        ekf.x, ekf.P = x0, P0
        ekf.update(z, _h_jacobian, _hx, R=R, args=(idx,), hx_args=(gb, idx),
                   residual=_wrapped_residual)
        c, sn, ox, oy, G, _ = _relative_motion(ekf.x.ravel().tolist(), v, w, dt, scale)
        F = np.zeros(n * n)
        F[F_index] = [c, sn, -sn, c] * m
        ekf.F = F.reshape(n, n)
        ekf.B = np.array([ox, oy] * m).reshape(n, 1)
        Gs = np.array(G).reshape(n, 2)
        ekf.Q = Gs @ Gs.T
        ekf.predict(u=1.0)
        return ekf.x, ekf.P

    def bare_predict():
        ekf.x, ekf.P = x0, P0
        ekf.F, ekf.Q = F_fixed, Q_fixed
        ekf.B = 0
        ekf.predict()

    return bare, bare_model, bare_predict


def _same_problem(tracker, state, obs, u_m, bare_model) -> None:
    """The tracker's step and ``bare + motion model`` compute the same estimate."""
    out = tracker.step(state, u_m, obs)
    x, P = bare_model()
    scale = float(np.abs(P).max())
    if not (
        np.allclose(out.state.mean, x.ravel(), rtol=0, atol=1e-12)
        and np.allclose(out.state.covariance, 0.5 * (P + P.T), rtol=0, atol=1e-12 * scale)
    ):
        raise RuntimeError("the tracker and the filterpy baseline solve different problems")


def _timings(funs, repeat: int, number: int) -> list[np.ndarray]:
    """Time per call of each function in each of ``repeat`` interleaved rounds, s."""
    for f in funs:
        f()
    times = [[] for _ in funs]
    for _ in range(repeat):
        for f, t in zip(funs, times, strict=True):
            t.append(timeit.timeit(f, number=number) / number)
    return [np.array(t) for t in times]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=60)
    parser.add_argument("--number", type=int, default=300)
    args = parser.parse_args(argv)
    tracker, state, obs, u_m = _problem()
    bare, bare_model, bare_predict = _baselines(tracker, state, obs, u_m)
    _same_problem(tracker, state, obs, u_m, bare_model)
    step_obs = lambda: tracker.step(state, u_m, obs)  # noqa: E731
    step_blind = lambda: tracker.step(state, u_m, None)  # noqa: E731
    t_step, t_bare, t_model, t_blind, t_pred = _timings(
        [step_obs, bare, bare_model, step_blind, bare_predict], args.repeat, args.number
    )
    us = 1e6

    def row(label: str, t: np.ndarray, tracker_t: np.ndarray | None = None) -> str:
        """Best and median time; with ``tracker_t``, the tracker's time over this one."""
        text = f"  {label:42s} {t.min() * us:7.1f} us (median {np.median(t) * us:7.1f})"
        if tracker_t is not None:
            text += (f"   ratio {tracker_t.min() / t.min():5.2f}x"
                     f" (median {np.median(tracker_t) / np.median(t):5.2f}x)")
        return text

    print(f"{args.repeat} interleaved rounds of {args.number} calls: best round (median round)")
    print("EKF step, 3 cups, all visible (state dim 6, measurement dim 6)")
    print(row("EKFTracker.step(state, u_m, observation)", t_step))
    print(row("filterpy bare predict() + update()", t_bare, t_step))
    print(row("filterpy bare + motion model (F, B, Q)", t_model, t_step))
    print("EKF step without an observation (predict only)")
    print(row("EKFTracker.step(state, u_m, None)", t_blind))
    print(row("filterpy bare predict()", t_pred, t_blind))
    ratio = t_step.min() / t_bare.min()
    verdict = "met" if ratio <= TARGET else "NOT met"
    print(f"target: EKFTracker.step <= {TARGET}x filterpy bare predict + update: "
          f"{verdict} ({ratio:.2f}x; median round {np.median(t_step) / np.median(t_bare):.2f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
