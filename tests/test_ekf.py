"""Oracle tests of the EKF dead-reckoning tracker and the servo baseline.

Every expected value is computed independently of the code under test:

- the motion kernel against :func:`point_in_next_frame` / :func:`point_jacobians`;
  the measurement Jacobian against finite differences;
- a whole EKF step against a direct NumPy implementation of the same equations
  written here, with its Jacobians from CasADi's automatic differentiation of
  the textbook arc formula, and the joints integrated by ``RobotModel.f``;
- filter consistency by the normalised estimation error squared (NEES) over
  100 seeded Monte-Carlo runs against the chi-square band -- and the same test
  rejecting a filter with the wrong noise, so that it can fail;
- the three-cups trip: with an efference copy (stage 3) the target is chosen,
  without one (stages 1-2) the choice is the scene's egocentric prediction.
"""

from __future__ import annotations

import functools
import math
import pickle
import subprocess
import sys
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from mentaltrack.controllers import GazeServo
from mentaltrack.dynamics import (
    PAN,
    PX,
    PY,
    THETA,
    TURRET,
    RobotModel,
    RobotParams,
    point_in_next_frame,
    stage,
)
from mentaltrack.sensors import Camera, LabelledObservation, Odometry
from mentaltrack.tasks import ThreeCupsScene, mental_tracking_trip
from mentaltrack.trackers import (
    EKFState,
    EKFTracker,
    ServoState,
    ServoTracker,
    integrate_joints,
    max_gaze_rate,
)

M = 3


def wrap(a):
    return (np.asarray(a, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


# ======================================================= filterpy's boundary
finite = dict(allow_nan=False, allow_infinity=False)


def test_filterpy_broadcasts_a_1d_measurement_which_the_tracker_never_passes():
    """Why the tracker passes ``z`` as a column: filterpy silently mis-broadcasts a 1-D one."""
    from filterpy.kalman import ExtendedKalmanFilter

    ekf = ExtendedKalmanFilter(dim_x=2, dim_z=2)
    ekf.x = np.array([[1.0], [2.0]])
    ekf.P = np.eye(2)
    hj = lambda x: np.eye(2)  # noqa: E731
    hx = lambda x: x  # noqa: E731
    ekf.update(np.array([1.5, 2.5]), hj, hx, R=np.eye(2))
    assert ekf.x.shape == (2, 2), "filterpy changed: the 1-D z pitfall is gone"
    ekf.x = np.array([[1.0], [2.0]])
    ekf.P = np.eye(2)
    ekf.update(np.array([[1.5], [2.5]]), hj, hx, R=np.eye(2))
    np.testing.assert_allclose(ekf.x.ravel(), [1.25, 2.25])


# ================================================ EKF step = direct NumPy EKF
@functools.cache
def _casadi_models(dt: float):
    """The textbook arc motion and the measurement, with CasADi automatic Jacobians."""
    q = ca.SX.sym("q", 2)
    u = ca.SX.sym("u", 2)
    th = u[1] * dt
    # chord of the arc of radius v/omega (omega != 0 in these tests)
    d = ca.vertcat(u[0] / u[1] * ca.sin(th), u[0] / u[1] * (1 - ca.cos(th)))
    rel = q - d
    q_next = ca.vertcat(ca.cos(th) * rel[0] + ca.sin(th) * rel[1],
                        -ca.sin(th) * rel[0] + ca.cos(th) * rel[1])
    motion = ca.Function("motion", [q, u], [q_next, ca.jacobian(q_next, q),
                                            ca.jacobian(q_next, u)])
    gb = ca.SX.sym("gb")
    meas = ca.vertcat(gb - ca.atan2(q[1], q[0]), ca.sqrt(q[0] ** 2 + q[1] ** 2))
    measure = ca.Function("measure", [q, gb], [meas, ca.jacobian(meas, q)])
    return motion, measure


def _measure(tracker: EKFTracker, x: np.ndarray, gb: float, idx: np.ndarray):
    """h(x) (bearings, then ranges of the cups ``idx``) and its Jacobian, from CasADi."""
    _, measure = _casadi_models(tracker.params.dt)
    k, n = idx.size, x.size
    h = np.zeros(2 * k)
    H = np.zeros((2 * k, n))
    for a, j in enumerate(idx):
        val, jac = measure(x[2 * j : 2 * j + 2], gb)
        val, jac = np.array(val).ravel(), np.array(jac)
        h[a], h[k + a] = wrap(val[0]), val[1]
        H[a, 2 * j : 2 * j + 2] = jac[0]
        H[k + a, 2 * j : 2 * j + 2] = jac[1]
    return h, H


def _move(tracker: EKFTracker, x: np.ndarray, ec):
    """The cups after the arc motion ``ec``, and the Jacobians F (state) and G (command)."""
    motion, _ = _casadi_models(tracker.params.dt)
    n = x.size
    F, G, x_next = np.zeros((n, n)), np.zeros((n, 2)), np.zeros(n)
    for j in range(n // 2):
        qn, jq, ju = (np.array(a) for a in motion(x[2 * j : 2 * j + 2], ec))
        x_next[2 * j : 2 * j + 2] = qn.ravel()
        F[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = jq
        G[2 * j : 2 * j + 2] = ju
    return x_next, F, G


def _measurement_noise(tracker: EKFTracker, k: int) -> np.ndarray:
    return np.diag(np.r_[np.full(k, tracker.bearing_noise**2), np.full(k, tracker.range_noise**2)])


def _reference_gaze(tracker: EKFTracker, state: EKFState, x: np.ndarray):
    """Gaze at the predicted target within the stage's rate limits; joints; belief."""
    ab, p = tracker.abilities, tracker.params
    share = ab.body_share if ab.body_rotation else 0.0
    limits = [p.pan_rate_max / (1 - share)] + ([p.turret_rate_max / share] if share else [])
    t = state.target
    err = wrap(math.atan2(x[2 * t + 1], x[2 * t]) - state.joints.sum())
    u_v = float(np.clip(tracker.gain * err / p.dt, -min(limits), min(limits)))
    rates = ab.joint_rates(u_v)
    robot = np.zeros(6)
    robot[[TURRET, PAN]] = state.joints
    joints = RobotModel(p).f(robot, np.r_[0.0, 0.0, rates, 0.0])[[TURRET, PAN]]
    belief = wrap(joints.sum() - np.arctan2(x[1::2], x[0::2]))
    return joints, u_v, rates, belief


def reference_step(tracker: EKFTracker, state: EKFState, ec, obs):
    """The EKF equations of the tracker's docstring, written directly in NumPy."""
    n = 2 * tracker.n_cups
    x = np.array(state.mean, dtype=float)
    P = np.array(state.covariance, dtype=float)
    gb = state.joints.sum()
    if obs is not None and np.any(obs.visible):
        idx = np.flatnonzero(obs.visible)
        k = idx.size
        h, H = _measure(tracker, x, gb, idx)
        y = np.r_[obs.bearing[idx], obs.range[idx]] - h
        y[:k] = wrap(y[:k])
        R = _measurement_noise(tracker, k)
        S = H @ P @ H.T + R
        K = np.linalg.solve(S, H @ P).T  # P H^T S^-1 (S, P symmetric)
        x = x + K @ y
        A = np.eye(n) - K @ H
        P = A @ P @ A.T + K @ R @ K.T
    if ec is None:
        P = P + (tracker.passive_process_std**2 + tracker.process_floor) * np.eye(n)
    else:
        x, F, G = _move(tracker, x, ec)
        P = F @ P @ F.T + G @ tracker.odometry.covariance @ G.T + tracker.process_floor * np.eye(n)
    P = 0.5 * (P + P.T)
    return (x, P, *_reference_gaze(tracker, state, x))


def _merwe(tracker: EKFTracker, x: np.ndarray, P: np.ndarray):
    """Van der Merwe's scaled sigma points of (x, P) and their weights, written out."""
    n = x.size
    alpha, beta, kappa = tracker.sigma_points
    lam = alpha**2 * (n + kappa) - n
    L = np.linalg.cholesky((n + lam) * P)  # columns: the spread directions
    sigmas = np.vstack([x, x + L.T, x - L.T])
    Wm = np.full(2 * n + 1, 0.5 / (n + lam))
    Wc = Wm.copy()
    Wm[0] = lam / (n + lam)
    Wc[0] = Wm[0] + 1.0 - alpha**2 + beta
    return sigmas, Wm, Wc


def reference_ukf_step(tracker: EKFTracker, state: EKFState, ec, obs):
    """The unscented filter of the tracker's docstring, written directly in NumPy."""
    n = 2 * tracker.n_cups
    x = np.array(state.mean, dtype=float)
    P = np.array(state.covariance, dtype=float)
    gb = state.joints.sum()
    if obs is not None and np.any(obs.visible):
        idx = np.flatnonzero(obs.visible)
        k = idx.size
        sigmas, Wm, Wc = _merwe(tracker, x, P)
        Z = np.array([_measure(tracker, s, gb, idx)[0] for s in sigmas])
        zp = np.r_[np.arctan2(Wm @ np.sin(Z[:, :k]), Wm @ np.cos(Z[:, :k])), Wm @ Z[:, k:]]
        dz = Z - zp
        dz[:, :k] = wrap(dz[:, :k])
        S = (Wc[:, None] * dz).T @ dz + _measurement_noise(tracker, k)
        Pxz = (Wc[:, None] * (sigmas - x)).T @ dz
        K = Pxz @ np.linalg.inv(S)
        y = np.r_[obs.bearing[idx], obs.range[idx]] - zp
        y[:k] = wrap(y[:k])
        x = x + K @ y
        P = P - K @ S @ K.T
    if ec is None:
        P = P + (tracker.passive_process_std**2 + tracker.process_floor) * np.eye(n)
    else:
        _, _, G = _move(tracker, x, ec)
        sigmas, Wm, Wc = _merwe(tracker, x, P)
        moved = np.array([_move(tracker, s, ec)[0] for s in sigmas])
        x = Wm @ moved
        d = moved - x
        P = (Wc[:, None] * d).T @ d + G @ tracker.odometry.covariance @ G.T
        P = P + tracker.process_floor * np.eye(n)
    P = 0.5 * (P + P.T)
    return (x, P, *_reference_gaze(tracker, state, x))


def _random_case(seed: int, m: int = M):
    """A random tracker of ``m`` cups, state, efference copy and (partial) observation."""
    rng = np.random.default_rng(seed)
    M = m  # the module's M, for this case
    tracker = EKFTracker(
        stage(1 + seed % 3),
        odometry=Odometry(rng.uniform(0.001, 0.05), rng.uniform(0.001, 0.05)),
        bearing_noise=rng.uniform(0.001, 0.02),
        range_noise=rng.uniform(0.005, 0.05),
        passive_process_std=rng.uniform(0.0, 0.05),
        process_floor=[0.0, 1e-9][seed % 2],
        gain=rng.uniform(0.2, 1.0),
        n_cups=M,
    )
    ang = rng.uniform(-2.5, 2.5, M)
    r = rng.uniform(0.6, 2.5, M)
    mean = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=-1).ravel()
    A = rng.normal(size=(2 * M, 2 * M)) * 0.03
    cov = A @ A.T + 1e-4 * np.eye(2 * M)
    joints = np.array([rng.uniform(-3.0, 3.0), rng.uniform(-1.6, 1.6)])
    if seed % 7 == 3:  # pan at its stop: the believed joint must stop there too
        joints[1] = tracker.params.pan_limits[1] - 1e-3
    state = EKFState(mean, cov, joints, int(rng.integers(M)))
    ec = None
    if seed % 4 != 0:
        omega = rng.uniform(0.05, 0.9) * rng.choice([-1.0, 1.0])
        ec = np.array([rng.uniform(-0.45, 0.45), omega])
    visible = [np.ones(M, bool), np.zeros(M, bool), np.array([True, False, True]),
               np.array([False, True, False]), np.array([False, False, True])][seed % 5]
    if M != 3:
        visible = [np.ones(M, bool), np.zeros(M, bool), np.arange(M) % 2 == 0][seed // 3 % 3]
    gb = joints.sum()
    q = mean.reshape(M, 2) + rng.normal(size=(M, 2)) * 0.05
    bearing = wrap(gb - np.arctan2(q[:, 1], q[:, 0]))
    if seed % 6 == 1:  # observed across the +-pi cut from the prediction
        bearing = wrap(bearing + 2 * math.pi - 1e-9) + 2 * math.pi * (-1.0) ** np.arange(M)
    obs = None
    if seed % 3 != 2:
        obs = LabelledObservation(bearing, np.hypot(q[:, 0], q[:, 1]), np.zeros(M), visible)
    return tracker, state, ec, obs


@pytest.mark.parametrize("seed", range(36))
def test_step_equals_direct_numpy_ekf(seed):
    tracker, state, ec, obs = _random_case(seed)
    out = tracker.step(state, ec, obs)
    x, P, joints, u_v, rates, belief = reference_step(tracker, state, ec, obs)
    assert out.ok
    np.testing.assert_allclose(out.state.mean, x, rtol=0, atol=1e-10)
    scale = np.abs(P).max()
    np.testing.assert_allclose(out.state.covariance, P, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(out.state.joints, joints, rtol=0, atol=1e-12)
    assert out.gaze_rate == pytest.approx(u_v, abs=1e-10)
    np.testing.assert_allclose(out.joint_rates, rates, rtol=0, atol=1e-10)
    np.testing.assert_allclose(out.belief, belief, rtol=0, atol=1e-10)
    assert out.info["n_visible"] == (0 if obs is None else int(obs.visible.sum()))
    assert out.state.validate() is out.state  # built unchecked, but a valid state


@pytest.mark.parametrize(  # all / none / every other cup seen, with and without motion
    "m, seed", [(1, 1), (1, 4), (2, 7), (2, 13), (4, 7), (4, 10), (5, 25), (5, 2)]
)
def test_step_equals_direct_numpy_ekf_for_other_numbers_of_cups(m, seed):
    tracker, state, ec, obs = _random_case(seed, m)
    out = tracker.step(state, ec, obs)
    x, P, joints, u_v, rates, belief = reference_step(tracker, state, ec, obs)
    assert out.ok and out.state.mean.shape == (2 * m,) and out.belief.shape == (m,)
    np.testing.assert_allclose(out.state.mean, x, rtol=0, atol=1e-10)
    np.testing.assert_allclose(out.state.covariance, P, rtol=0, atol=1e-10 * np.abs(P).max())
    np.testing.assert_allclose(out.state.joints, joints, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.belief, belief, rtol=0, atol=1e-10)
    assert out.state.validate() is out.state


@pytest.mark.parametrize("seed", range(36))
def test_ukf_step_equals_direct_numpy_unscented_filter(seed):
    tracker, state, ec, obs = _random_case(seed)
    tracker = replace(tracker, filter="ukf", name=None)
    assert tracker.name == "ukf"
    out = tracker.step(state, ec, obs)
    x, P, joints, u_v, rates, belief = reference_ukf_step(tracker, state, ec, obs)
    assert out.ok
    np.testing.assert_allclose(out.state.mean, x, rtol=0, atol=1e-10)
    np.testing.assert_allclose(out.state.covariance, P, rtol=0, atol=1e-9 * np.abs(P).max())
    np.testing.assert_allclose(out.state.joints, joints, rtol=0, atol=1e-12)
    assert out.gaze_rate == pytest.approx(u_v, abs=1e-9)
    np.testing.assert_allclose(out.belief, belief, rtol=0, atol=1e-9)


@pytest.mark.parametrize("seed", [2, 6, 9, 14])  # motion without a frame: the filters agree
def test_ukf_prediction_equals_the_ekf_one_as_the_motion_is_affine(seed):
    tracker, state, ec, _ = _random_case(seed)
    assert ec is not None
    a = tracker.step(state, ec, None)
    b = replace(tracker, filter="ukf").step(state, ec, None)
    np.testing.assert_allclose(b.state.mean, a.state.mean, rtol=0, atol=1e-12)
    scale = np.abs(a.state.covariance).max()
    np.testing.assert_allclose(b.state.covariance, a.state.covariance, rtol=0, atol=1e-10 * scale)


def test_ukf_and_ekf_updates_agree_when_the_covariance_is_small():
    """With little uncertainty the measurement is nearly linear over the sigma points."""
    tracker, state, ec, obs = _random_case(10)
    small = EKFState(state.mean, 1e-8 * np.eye(6), state.joints, state.target)
    a = tracker.step(small, ec, obs)
    b = replace(tracker, filter="ukf").step(small, ec, obs)
    np.testing.assert_allclose(b.state.mean, a.state.mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.state.covariance, a.state.covariance, rtol=1e-4, atol=1e-14)


# ================================================= efference copies out of range
@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_an_efference_copy_beyond_the_rate_limits_is_refused(name):
    """Issue 12: ``step(state, [1e200, 0], None)`` returned an infinite covariance, ok=True."""
    tracker = EKFTracker(stage(3), filter=name)
    obs = LabelledObservation(np.array([-0.2, 0.0, 0.2]), np.ones(3), np.zeros(3), np.ones(3, bool))
    state = tracker.reset(obs, np.zeros(2), 0)
    p = tracker.params
    for bad in ([1e200, 0.0], [0.0, -1e200], [p.v_max * (1 + 1e-12), 0.0],
                [0.0, p.omega_max * (1 + 1e-12)]):
        with pytest.raises(ValueError, match=r"efference_copy must lie within the rate limits"):
            tracker.step(state, bad, None)
    at_limits = tracker.step(state, [-p.v_max, p.omega_max], None)  # the limits themselves run
    assert at_limits.ok and np.isfinite(at_limits.state.covariance).all()


def test_a_state_whose_prediction_overflows_is_refused():
    tracker = EKFTracker(stage(3))
    huge = EKFState(np.full(6, 1.7e308), np.eye(6), np.zeros(2), 0)
    with np.errstate(over="ignore", invalid="ignore"):
        with pytest.raises(ValueError, match="state: its prediction is not finite"):
            tracker.step(huge, np.array([0.0, 1.0]), None)


def test_bearing_may_be_given_modulo_two_pi():
    tracker, state, ec, obs = _random_case(10)
    assert obs is not None and obs.visible.all() and ec is not None
    shifted = LabelledObservation(obs.bearing + 2 * math.pi * np.array([1, -2, 3]), obs.range,
                                  obs.elevation, obs.visible)
    a, b = tracker.step(state, ec, obs), tracker.step(state, ec, shifted)
    np.testing.assert_allclose(a.state.mean, b.state.mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.state.covariance, b.state.covariance, rtol=0, atol=1e-15)


# ============================================================== reset, predict
def test_reset_places_cups_from_bearing_and_range_with_camera_covariance():
    tracker = EKFTracker(stage(3), bearing_noise=0.01, range_noise=0.03)
    joints = np.array([1.2, -0.3])
    bearing, rng_ = np.array([-0.2, 0.05, 0.3]), np.array([1.3, 1.8, 1.5])
    obs = LabelledObservation(bearing, rng_, np.zeros(3), np.ones(3, bool))
    state = tracker.reset(obs, joints, 2)
    beta = joints.sum() - bearing
    np.testing.assert_allclose(state.positions, np.c_[rng_ * np.cos(beta), rng_ * np.sin(beta)],
                               atol=1e-15)
    np.testing.assert_allclose(state.bearings(), bearing, atol=1e-12)
    for j in range(3):  # J diag(sb^2, sr^2) J^T with J by central differences
        f = lambda b, r: r * np.array([np.cos(joints.sum() - b), np.sin(joints.sum() - b)])  # noqa: E731
        h = 1e-6
        J = np.c_[(f(bearing[j] + h, rng_[j]) - f(bearing[j] - h, rng_[j])) / (2 * h),
                  (f(bearing[j], rng_[j] + h) - f(bearing[j], rng_[j] - h)) / (2 * h)]
        want = J @ np.diag([0.01**2, 0.03**2]) @ J.T
        block = state.covariance[2 * j : 2 * j + 2, 2 * j : 2 * j + 2]
        np.testing.assert_allclose(block, want, rtol=1e-6, atol=1e-14)
    off = state.covariance.copy()
    for j in range(3):
        off[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = 0
    assert not off.any()
    assert state.target == 2
    assert not state.mean.flags.writeable and not state.covariance.flags.writeable


def test_reset_gives_an_unseen_cup_a_vague_prior():
    tracker = EKFTracker(stage(2), unseen_range=2.0, unseen_std=0.7)
    obs = LabelledObservation(np.array([0.1, -0.4, 0.2]), np.array([1.5, 0.0, 1.7]), np.zeros(3),
                              np.array([True, False, True]))
    state = tracker.reset(obs, np.zeros(2), 0)
    np.testing.assert_allclose(np.hypot(*state.positions[1]), 2.0)
    np.testing.assert_allclose(state.bearings()[1], -0.4)
    np.testing.assert_allclose(state.covariance[2:4, 2:4], 0.49 * np.eye(2))


def test_without_efference_copy_the_mean_stays_and_the_covariance_grows():
    tracker, state, _, _ = _random_case(7)
    out = tracker.step(state, None, None)
    assert np.array_equal(out.state.mean, state.mean)
    q = tracker.passive_process_std**2 + tracker.process_floor
    np.testing.assert_allclose(out.state.covariance, state.covariance + q * np.eye(6), atol=1e-15)


def test_with_efference_copy_the_mean_moves_by_the_exact_relative_motion():
    tracker, state, _, _ = _random_case(9)
    u_m = np.array([0.3, 0.0])  # straight on: omega = 0 exactly
    out = tracker.step(state, u_m, None)
    want = point_in_next_frame(state.positions, u_m, tracker.params.dt)
    np.testing.assert_allclose(out.state.positions, want, atol=1e-14)


def test_a_failed_update_is_skipped_and_flagged():
    """A cup estimated exactly at the camera gives a singular measurement Jacobian."""
    tracker = EKFTracker(stage(3))
    mean = np.array([0.0, 0.0, 1.5, 0.2, 1.4, -0.3])
    state = EKFState(mean, 1e-4 * np.eye(6), np.array([1.5, 0.0]), 1)
    obs = LabelledObservation(np.zeros(3), np.ones(3), np.zeros(3), np.ones(3, bool))
    bad = tracker.step(state, np.array([0.2, 0.1]), obs)
    blind = tracker.step(state, np.array([0.2, 0.1]), None)
    assert not bad.ok and blind.ok
    assert np.array_equal(bad.state.mean, blind.state.mean)
    assert np.array_equal(bad.belief, blind.belief)


# ===================================================== NEES by Monte Carlo
def _true_frame(x, model, camera, rng) -> LabelledObservation:
    """Camera noise on the true sensation, identities known (association is tested elsewhere)."""
    y = model.g(x)
    eps = rng.standard_normal(2 * M)
    return LabelledObservation(
        wrap(y[:M] + camera.bearing_noise * eps[:M]),
        y[M : 2 * M] + camera.range_noise * eps[M:],
        y[2 * M :],
        camera.visible(x),
    )


def _true_positions(x, cups) -> np.ndarray:
    d = cups - x[[PX, PY]]
    c, s = math.cos(x[THETA]), math.sin(x[THETA])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=-1).ravel()


def _monte_carlo_nees(
    n_runs: int, steps: int, noise_scale: float = 1.0, filter_name: str = "ekf"
) -> np.ndarray:
    """NEES of every run at every step: noisy odometry (self-produced), camera 10 on / 10 off.

    The filter's R is the camera's noise times ``noise_scale`` (1: consistent).
    Also checks, at every step, that the covariance is symmetric positive
    definite and that the tracker's head angles equal the robot's.
    """
    scene = ThreeCupsScene()
    model = scene.robot_model()
    camera = Camera(model, scene.cup_radius)
    odometry = Odometry(speed_noise=0.02, turn_noise=0.02)
    tracker = EKFTracker(
        stage(3), params=model.params, odometry=odometry,
        bearing_noise=camera.bearing_noise * noise_scale,
        range_noise=camera.range_noise * noise_scale,
        filter=filter_name,
    )
    locomotion = scene.circle_locomotion(12, model.dt)[:steps]
    nees = np.empty((n_runs, steps + 1))
    for run in range(n_runs):
        rng = np.random.default_rng([2024, run])
        x = scene.start_state()
        state = tracker.reset(_true_frame(x, model, camera, rng), x[[TURRET, PAN]], scene.target)
        for n in range(steps + 1):
            P = state.covariance
            assert np.array_equal(P, P.T), "covariance not symmetric"
            np.linalg.cholesky(P)  # raises unless positive definite
            state.validate()  # the constructor's checks, on the state as the step built it
            assert np.array_equal(state.joints, x[[TURRET, PAN]]), "head angles drifted"
            e = state.mean - _true_positions(x, scene.cups)
            nees[run, n] = e @ np.linalg.solve(P, e)
            if n == steps:
                break
            move = odometry.move(locomotion[n], True, rng)
            frame = _true_frame(x, model, camera, rng) if (n // 10) % 2 == 0 else None
            out = tracker.step(state, move.efference_copy, frame)
            assert out.ok
            x = model.f(x, np.r_[move.executed, out.joint_rates, 0.0])
            state = out.state
    return nees


def test_nees_is_inside_the_chi_square_band_over_100_runs():
    n_runs, steps = 100, 150
    nees = _monte_carlo_nees(n_runs, steps)
    anees = nees.mean(axis=0)  # average over runs at each step: chi2(6 N) / N
    dof = 2 * M * n_runs
    lo, hi = stats.chi2.ppf([0.025, 0.975], dof) / n_runs
    # the average over steps of correlated per-step means varies less than one of them
    assert lo < anees.mean() < hi, (lo, anees.mean(), hi)
    inside = (anees > lo) & (anees < hi)
    assert inside.mean() >= 0.8, inside.mean()
    # no single step outside the family-wise (Bonferroni) 95% band
    blo, bhi = stats.chi2.ppf([0.025 / anees.size, 1 - 0.025 / anees.size], dof) / n_runs
    assert ((anees > blo) & (anees < bhi)).all(), (anees.min(), anees.max(), blo, bhi)


def test_ukf_nees_is_inside_the_chi_square_band():
    n_runs, steps = 20, 100
    anees = _monte_carlo_nees(n_runs, steps, filter_name="ukf").mean(axis=0)
    lo, hi = stats.chi2.ppf([0.025, 0.975], 2 * M * n_runs) / n_runs
    assert lo < anees.mean() < hi, (lo, anees.mean(), hi)
    assert ((anees > lo) & (anees < hi)).mean() >= 0.8


@pytest.mark.parametrize("noise_scale, side", [(0.5, "above"), (2.0, "below")])
def test_nees_rejects_a_filter_with_the_wrong_measurement_noise(noise_scale, side):
    n_runs = 30
    anees = _monte_carlo_nees(n_runs, 60, noise_scale).mean(axis=0)
    lo, hi = stats.chi2.ppf([0.025, 0.975], 2 * M * n_runs) / n_runs
    assert (anees.mean() > hi) if side == "above" else (anees.mean() < lo), anees.mean()


# ========================================================== three-cups trips
CLASSICAL = {
    "ekf": EKFTracker,
    "ukf": functools.partial(EKFTracker, filter="ukf"),
    "servo": ServoTracker,
}


@pytest.mark.parametrize("name", sorted(CLASSICAL))
def test_with_efference_copy_the_target_is_chosen(name):
    """Stage 3 (self-locomotion): allocentric search."""
    scene = ThreeCupsScene()
    tracker = CLASSICAL[name](stage(3))
    clear = ~scene.occluded()
    hits = []
    for seed in range(5):
        trip = mental_tracking_trip(tracker, scene, np.random.default_rng(seed))
        assert trip.ok.all()
        chosen = trip.chosen
        # wherever no cup hides another, every choice is the target
        assert (chosen[clear] == scene.target).all(), (seed, chosen)
        hits.append(chosen == scene.target)
    rate = np.mean(hits)
    assert rate >= 0.95, rate
    assert rate > scene.egocentric_rate + 0.5


@pytest.mark.parametrize("name", sorted(CLASSICAL))
@pytest.mark.parametrize("number", [1, 2])
def test_without_efference_copy_the_choice_is_egocentric(name, number):
    """Stages 1-2 (carried): the gaze stays put on the body, so the choice is egocentric."""
    scene = ThreeCupsScene()
    tracker = CLASSICAL[name](stage(number))
    for seed in range(3):
        trip = mental_tracking_trip(tracker, scene, np.random.default_rng(seed))
        assert np.array_equal(trip.chosen, scene.egocentric_prediction), (seed, trip.chosen)
    assert np.mean(trip.chosen == scene.target) == pytest.approx(scene.egocentric_rate)


# ============================================================ construction
@pytest.mark.parametrize(
    "kwargs, exc, name",
    [
        ({"bearing_noise": 0.0}, ValueError, "bearing_noise"),
        ({"range_noise": -1.0}, ValueError, "range_noise"),
        ({"passive_process_std": -0.1}, ValueError, "passive_process_std"),
        ({"process_floor": float("nan")}, ValueError, "process_floor"),
        ({"gain": 0.0}, ValueError, "gain"),
        ({"gain": 1.5}, ValueError, "gain"),
        ({"n_cups": 0}, ValueError, "n_cups"),
        ({"n_cups": 2.0}, TypeError, "n_cups"),
        ({"unseen_std": 0.0}, ValueError, "unseen_std"),
        ({"odometry": "none"}, TypeError, "odometry"),
        ({"params": {}}, TypeError, "params"),
    ],
)
def test_ekf_rejects_bad_parameters(kwargs, exc, name):
    with pytest.raises(exc, match=name):
        EKFTracker(stage(3), **kwargs)


def test_ekf_rejects_bad_arguments():
    tracker = EKFTracker(stage(3))
    good = LabelledObservation(np.zeros(3), np.ones(3), np.zeros(3), np.ones(3, bool))
    with pytest.raises(TypeError, match="abilities"):
        EKFTracker(3)
    with pytest.raises(ValueError, match="target"):
        tracker.reset(good, np.zeros(2), 3)
    with pytest.raises(ValueError, match="joints"):
        tracker.reset(good, np.zeros(3), 0)
    with pytest.raises(TypeError, match="observation"):
        tracker.reset((np.zeros(3),), np.zeros(2), 0)
    state = tracker.reset(good, np.zeros(2), 0)
    with pytest.raises(TypeError, match="state"):
        tracker.step(ServoState(np.zeros(3), np.ones(3), np.zeros(2), 0), None, None)
    bad_shape = LabelledObservation(np.zeros(4), np.ones(4), np.zeros(4), np.ones(4, bool))
    with pytest.raises(ValueError, match="observation.bearing"):
        tracker.step(state, None, bad_shape)
    nan = LabelledObservation(np.array([0.0, np.nan, 0.0]), np.ones(3), np.zeros(3),
                              np.ones(3, bool))
    with pytest.raises(ValueError, match="observation.bearing"):
        tracker.step(state, None, nan)
    not_bool = LabelledObservation(np.zeros(3), np.ones(3), np.zeros(3), np.ones(3))
    with pytest.raises(ValueError, match="observation.visible"):
        tracker.step(state, None, not_bool)
    zero_range = LabelledObservation(np.zeros(3), np.array([1.0, 0.0, 1.0]), np.zeros(3),
                                     np.ones(3, bool))
    with pytest.raises(ValueError, match="observation.range"):
        tracker.step(state, None, zero_range)
    with pytest.raises(ValueError, match="covariance"):
        EKFState(np.zeros(6), np.eye(4), np.zeros(2), 0)
    with pytest.raises(ValueError, match="covariance must be symmetric"):
        EKFState(np.zeros(6), np.eye(6) + np.diag(np.ones(5), 1) * 0.1, np.zeros(2), 0)
    with pytest.raises(ValueError, match="covariance must be positive definite"):
        EKFState(np.zeros(6), np.diag([1.0, 1.0, 1.0, 0.0, 1.0, 1.0]), np.zeros(2), 0)
    with pytest.raises(ValueError, match="target"):
        EKFState(np.zeros(6), np.eye(6), np.zeros(2), 3)
    with pytest.raises(ValueError, match="mean"):
        EKFState(np.zeros(5), np.eye(5), np.zeros(2), 0)


@pytest.mark.parametrize("seed", [1, 2, 5, 10, 13, 22])
def test_lists_and_float32_give_the_numbers_of_float64_arrays(seed):
    """Inputs are converted exactly: lists of floats and float32 frames give the same numbers."""
    tracker, state, ec, obs = _random_case(seed)
    want = tracker.step(state, ec, obs)
    slow_ec = None if ec is None else ec.tolist()
    slow_obs = None
    if obs is not None:
        slow_obs = LabelledObservation(obs.bearing.tolist(), obs.range.tolist(),
                                       obs.elevation.tolist(), obs.visible.copy())
    got = tracker.step(state, slow_ec, slow_obs)
    for a, b in ((got.state.mean, want.state.mean), (got.state.covariance, want.state.covariance),
                 (got.state.joints, want.state.joints), (got.belief, want.belief),
                 (got.joint_rates, want.joint_rates)):
        assert np.array_equal(a, b)
    if obs is not None:  # float32 arrays: the full checks convert them exactly
        obs32 = LabelledObservation(obs.bearing.astype(np.float32), obs.range.astype(np.float32),
                                    obs.elevation, obs.visible)
        obs64 = LabelledObservation(obs32.bearing.astype(float), obs32.range.astype(float),
                                    obs.elevation, obs.visible)
        assert np.array_equal(tracker.step(state, ec, obs32).state.covariance,
                              tracker.step(state, ec, obs64).state.covariance)


@pytest.mark.parametrize(
    "ec, match",
    [
        (np.array([0.1, np.nan]), "efference_copy"),
        (np.array([np.inf, 0.1]), "efference_copy"),
        (np.array([0.1, 0.2, 0.3]), "efference_copy"),
        (np.array([[0.1, 0.2]]), "efference_copy"),
        (np.array([0.1, -np.inf]), "efference_copy"),
    ],
)
def test_bad_efference_copy_raises_whatever_its_dtype(ec, match):
    tracker, state, _, obs = _random_case(10)
    for bad in (ec, ec.astype(np.float32)):
        with pytest.raises(ValueError, match=match):
            tracker.step(state, bad, obs)


def test_bad_observation_raises_naming_the_field():
    tracker, state, ec, _ = _random_case(10)
    good = dict(bearing=np.zeros(3), range=np.ones(3), elevation=np.zeros(3),
                visible=np.ones(3, bool))
    cases = [
        (dict(range=np.array([1.0, np.inf, 1.0])), "observation.range"),
        (dict(bearing=np.array([0.0, 0.0, -np.inf])), "observation.bearing"),
        (dict(range=np.array([1.0, -1.0, 1.0])), "observation.range"),
        (dict(visible=np.ones(3, np.int8)), "observation.visible"),
        (dict(visible=np.ones(4, bool)), "observation.visible"),
        (dict(bearing=np.zeros((1, 3))), "observation.bearing"),
    ]
    for change, match in cases:
        obs = LabelledObservation(**{**good, **change})
        with pytest.raises(ValueError, match=match):
            tracker.step(state, ec, obs)
    # a cup not seen may carry a zero range (the full path; still accepted)
    unseen = LabelledObservation(**{**good, "range": np.array([1.0, 0.0, 1.0]),
                                    "visible": np.array([True, False, True])})
    assert tracker.step(state, ec, unseen).info["n_visible"] == 2


def test_step_results_are_read_only_and_fresh():
    tracker, state, ec, obs = _random_case(10)
    a = tracker.step(state, ec, obs)
    arrays = (a.state.mean, a.state.covariance, a.state.joints, a.joint_rates, a.belief)
    for arr in arrays:
        assert not arr.flags.writeable
        with pytest.raises(ValueError):
            arr[...] = 0.0
    b = tracker.step(state, ec, obs)  # a second step neither shares nor changes them
    for x, y in zip(arrays, (b.state.mean, b.state.covariance, b.state.joints, b.joint_rates,
                             b.belief), strict=True):
        assert np.array_equal(x, y) and not np.shares_memory(x, y)
    assert a.info["covariance"] is a.state.covariance


def test_validate_rejects_what_the_constructor_rejects():
    tracker, state, ec, obs = _random_case(10)
    out = tracker.step(state, ec, obs).state
    assert out.validate() is out
    bad_cov = out.covariance.copy()
    bad_cov[0, 0] = -1.0
    bad_cov.setflags(write=False)
    for change, match in [
        (dict(covariance=bad_cov), "positive definite"),
        (dict(mean=np.r_[out.mean[:-1], np.nan]), "mean"),
        (dict(target=3), "target"),
        (dict(joints=np.zeros(2)), "joints must be read-only"),
    ]:
        broken = object.__new__(EKFState)
        object.__setattr__(broken, "__dict__", {**vars(out), **change})
        with pytest.raises(ValueError, match=match):
            broken.validate()


def test_from_camera_takes_the_camera_noise_and_robot():
    scene = ThreeCupsScene()
    model = scene.robot_model(RobotParams(dt=0.05))
    camera = Camera(model, bearing_noise=0.003, range_noise=0.02)
    tracker = EKFTracker.from_camera(stage(3), camera, gain=0.5)
    assert (tracker.bearing_noise, tracker.range_noise) == (0.003, 0.02)
    assert tracker.params.dt == 0.05 and tracker.gain == 0.5 and tracker.n_cups == 3
    with pytest.raises(TypeError, match="camera"):
        EKFTracker.from_camera(stage(3), model)


@pytest.mark.parametrize("seed", [4, 5, 10])  # no motion; motion, no frame; motion and frame
def test_tracker_pickles_and_compares_by_parameters(seed):
    tracker, state, ec, obs = _random_case(seed)
    tracker.step(state, ec, obs)  # a used workspace is pickled too
    clone = pickle.loads(pickle.dumps(tracker))
    assert clone == tracker and hash(clone) == hash(tracker)
    for _ in range(2):  # the clone's scratch arrays work (views of its own, not copies)
        a, b = tracker.step(state, ec, obs), clone.step(state, ec, obs)
        assert np.array_equal(a.state.mean, b.state.mean)
        assert np.array_equal(a.state.covariance, b.state.covariance)
        assert np.array_equal(a.belief, b.belief)
        state = a.state


def test_importing_the_trackers_does_not_import_filterpy():
    code = "import sys, mentaltrack.trackers; print('filterpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ==================================================== head proprioception
@given(
    joints=st.tuples(st.floats(-4.0, 4.0, **finite), st.floats(-2.0, 2.0, **finite)),
    rates=st.tuples(st.floats(-3.0, 3.0, **finite), st.floats(-3.0, 3.0, **finite)),
)
def test_integrate_joints_is_the_robot_model(joints, rates):
    params = RobotParams(turret_limits=(-3.0, 3.0))
    x = np.zeros(6)
    x[[TURRET, PAN]] = joints
    want = RobotModel(params).f(x, np.r_[0.0, 0.0, rates, 0.0])[[TURRET, PAN]]
    assert np.array_equal(integrate_joints(joints, rates, params), want)


@pytest.mark.parametrize("number, share", [(1, 0.5), (2, 0.5), (3, 0.2), (3, 0.9), (2, 1.0)])
def test_max_gaze_rate_is_the_largest_rate_no_joint_saturates(number, share):
    ab, p = stage(number, body_share=share), RobotParams()
    u = max_gaze_rate(ab, p)
    lim = np.array([p.turret_rate_max, p.pan_rate_max])
    assert (np.abs(ab.joint_rates(u)) <= lim * (1 + 1e-12)).all()
    assert (np.abs(ab.joint_rates(u * (1 + 1e-9))) > lim).any()


# ============================================================ the servo baseline
def _servo_case(seed: int):
    rng = np.random.default_rng(100 + seed)
    tracker = ServoTracker(stage(1 + seed % 3), gain=rng.uniform(0.2, 1.0))
    state = ServoState(rng.uniform(-0.4, 0.4, M), rng.uniform(0.8, 2.0, M),
                       np.array([rng.uniform(-2, 2), rng.uniform(-1, 1)]), int(rng.integers(M)))
    return tracker, state


@pytest.mark.parametrize("seed", range(6))
def test_servo_commands_the_gaze_servo_and_carries_the_belief(seed):
    tracker, state = _servo_case(seed)
    ec = np.array([0.3, 0.4 - 0.15 * seed])
    gb = state.joints.sum()
    servo = GazeServo(tracker.params.dt, tracker.gain, max_gaze_rate(tracker.abilities,
                                                                    tracker.params))
    t = state.target
    for u_m in (ec, None):
        out = tracker.step(state, u_m, None)
        if u_m is None:
            want_u = servo.command(state.bearing[t])
            moved = state.bearing
        else:
            want_u = servo.command(state.bearing[t], target_range=state.range[t],
                                   gaze_in_body=gb, efference_copy=u_m)
            moved = servo.predicted_bearing(state.bearing, state.range, gb, u_m)
        assert out.gaze_rate == pytest.approx(float(want_u), abs=1e-12)
        turned = integrate_joints(state.joints, out.joint_rates, tracker.params).sum() - gb
        np.testing.assert_allclose(out.belief, wrap(moved + turned), atol=1e-12)


def test_servo_takes_the_observed_cups_and_keeps_the_others():
    tracker, state = _servo_case(1)
    obs = LabelledObservation(np.array([0.05, -0.3, 0.2]), np.array([1.1, 1.2, 1.3]),
                              np.zeros(3), np.array([True, False, True]))
    out = tracker.step(state, None, obs)
    turned = out.state.joints.sum() - state.joints.sum()
    want = wrap(np.where(obs.visible, obs.bearing, state.bearing) + turned)
    np.testing.assert_allclose(out.belief, want, atol=1e-12)
    np.testing.assert_allclose(out.state.range, np.where(obs.visible, obs.range, state.range))
