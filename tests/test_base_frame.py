"""Oracle tests of the dead-reckoning model in filterpy's form (``dynamics.base_frame``).

- ``fx`` and ``hx`` against the robot model itself: the true cups seen from
  ``RobotModel.f(x, u)`` are ``fx`` of the true cups seen from ``x``, and their
  bearings and ranges are the rows of ``RobotModel.g``;
- ``Fx``, ``Fu`` and ``HJacobian`` against central finite differences;
- ``residual_z`` and ``z_mean`` across the +-pi cut;
- the layouts filterpy uses (1-D for the UKF, a column for the EKF) and batch
  axes give the same numbers;
- the functions plug into filterpy's filters unchanged.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mentaltrack.dynamics import PAN, THETA, TURRET, RobotParams, base_frame
from mentaltrack.tasks import ThreeCupsScene

finite = dict(allow_nan=False, allow_infinity=False)
SCENE = ThreeCupsScene()
MODEL = SCENE.robot_model()


def wrap(a):
    return (np.asarray(a, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


robot_states = st.tuples(
    st.floats(-1.5, 1.5, **finite), st.floats(-1.5, 1.5, **finite),
    st.floats(-4.0, 4.0, **finite), st.floats(-3.0, 3.0, **finite),
    st.floats(-1.5, 1.5, **finite), st.floats(-0.3, 0.3, **finite),
).map(np.array)
commands = st.tuples(
    st.floats(-0.5, 0.5, **finite),
    st.one_of(st.floats(-1.0, 1.0, **finite), st.floats(-1e-7, 1e-7, **finite)),
).map(np.array)


@settings(max_examples=60, deadline=None)
@given(x=robot_states, u_m=commands)
def test_fx_is_the_robot_model_seen_from_the_base(x, u_m):
    q = base_frame.cups_in_base_frame(x, SCENE.cups)
    x_next = MODEL.f(x, np.r_[u_m, 0.0, 0.0, 0.0])
    want = base_frame.cups_in_base_frame(x_next, SCENE.cups)
    np.testing.assert_allclose(base_frame.fx(q, MODEL.dt, u_m), want, rtol=0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(x=robot_states)
def test_hx_is_the_bearing_and_range_rows_of_g(x):
    q = base_frame.cups_in_base_frame(x, SCENE.cups)
    y = MODEL.g(x)
    gb = x[TURRET] + x[PAN]
    z = base_frame.hx(q, gb)
    np.testing.assert_allclose(wrap(z[:3] - y[:3]), 0.0, atol=1e-12)
    np.testing.assert_allclose(z[3:], y[3:6], rtol=0, atol=1e-12)
    assert ((-math.pi <= z[:3]) & (z[:3] < math.pi)).all()
    # a subset, in the order asked for, by indices or by a mask
    np.testing.assert_array_equal(base_frame.hx(q, gb, (2, 0)), z[[2, 0, 5, 3]])
    np.testing.assert_array_equal(base_frame.hx(q, gb, np.array([True, False, True])),
                                  z[[0, 2, 3, 5]])


def _random_state(seed: int, m: int = 3):
    rng = np.random.default_rng(seed)
    ang = rng.uniform(-math.pi, math.pi, m)
    r = rng.uniform(0.5, 2.5, m)
    return np.stack([r * np.cos(ang), r * np.sin(ang)], -1).ravel(), rng


def _central(fun, x, h=1e-6):
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((fun(x + e) - fun(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("seed", range(8))
def test_motion_jacobians_equal_finite_differences(seed):
    x, rng = _random_state(seed, m=1 + seed % 4)
    u_m = np.array([rng.uniform(-0.5, 0.5), [0.0, 1e-9, rng.uniform(-1, 1)][seed % 3]])
    dt = 0.1
    F = base_frame.Fx(x, dt, u_m)
    np.testing.assert_allclose(F, _central(lambda s: base_frame.fx(s, dt, u_m), x), atol=1e-9)
    G = base_frame.Fu(x, dt, u_m)
    assert G.shape == (x.size, 2)
    np.testing.assert_allclose(G, _central(lambda u: base_frame.fx(x, dt, u), u_m), atol=1e-8)
    # the motion is affine in the state: fx(x) = F x + fx(0)
    np.testing.assert_allclose(base_frame.fx(x, dt, u_m), F @ x + base_frame.fx(0 * x, dt, u_m),
                               rtol=0, atol=1e-14)


@pytest.mark.parametrize("visible", [None, (0,), (2,), (1, 0), (0, 2), (2, 1, 0)])
def test_measurement_jacobian_equals_finite_differences(visible):
    x, _ = _random_state(len(visible or ()) + 10)
    H = base_frame.HJacobian(x, visible)
    k = 3 if visible is None else len(visible)
    assert H.shape == (2 * k, 6)
    # away from the +-pi cut of every bearing, finite differences need no wrap
    fd = _central(lambda s: base_frame.hx(s, 0.3 + math.pi, visible), x)
    np.testing.assert_allclose(wrap(H - fd), 0.0, atol=1e-7)


def test_measurement_jacobian_refuses_a_cup_at_the_camera():
    x = np.array([0.0, 0.0, 1.0, 0.5, 1.0, -0.5])
    with pytest.raises(ValueError, match="range 0"):
        base_frame.HJacobian(x, (0, 1))
    assert base_frame.HJacobian(x, (1, 2)).shape == (4, 6)  # that cup not measured: fine


def test_residual_wraps_the_bearings_only():
    a = np.array([math.pi - 0.01, 0.2 + 4 * math.pi, 5.0, 3.0])
    b = np.array([-math.pi + 0.01, 0.1, 1.0, 2.5])
    np.testing.assert_allclose(base_frame.residual_z(a, b), [-0.02, 0.1, 4.0, 0.5], atol=1e-12)
    col = base_frame.residual_z(a[:, None], b[:, None])
    assert col.shape == (4, 1) and np.array_equal(col[:, 0], base_frame.residual_z(a, b))
    with pytest.raises(ValueError, match="same shape"):
        base_frame.residual_z(a[:, None], b)
    with pytest.raises(ValueError, match="bearings, ranges"):
        base_frame.residual_z(a[:3], b[:3])


def test_z_mean_averages_bearings_on_the_circle():
    rng = np.random.default_rng(3)
    w = rng.uniform(0.5, 1.5, 7)
    w[0] = -2.0  # Merwe weights may be negative
    w /= w.sum()
    # bearings of two cups a few mrad apart: the first straddles the +-pi cut
    unwrapped = np.stack([math.pi + rng.uniform(-0.005, 0.005, 7),
                          0.4 + rng.uniform(-0.005, 0.005, 7)], axis=-1)
    r = rng.uniform(1.0, 2.0, (7, 2))
    mean = base_frame.z_mean(np.c_[wrap(unwrapped), r], w)
    # a small spread: the circular mean is the linear mean of the unwrapped angles
    np.testing.assert_allclose(wrap(mean[:2] - w @ unwrapped), 0.0, atol=1e-6)
    assert abs(mean[0]) > 3.0  # near +-pi, not near 0 as a plain average would give
    np.testing.assert_allclose(mean[2:], w @ r, rtol=1e-14)
    with pytest.raises(ValueError, match="Wm"):
        base_frame.z_mean(np.c_[unwrapped, r], w[:-1])


def test_filterpy_layouts_and_batch_axes_give_the_same_numbers():
    xs = np.stack([_random_state(s)[0] for s in range(4)])
    u = np.array([[0.3, 0.5], [0.1, -0.2], [0.0, 0.0], [-0.4, 1.0]])
    gb = np.array([0.1, -2.0, 3.0, 0.5])
    batch = {"fx": base_frame.fx(xs, 0.1, u), "hx": base_frame.hx(xs, gb, (1, 2)),
             "Fx": base_frame.Fx(xs, 0.1, u), "Fu": base_frame.Fu(xs, 0.1, u),
             "H": base_frame.HJacobian(xs, (1, 2))}
    for i in range(4):
        col = xs[i][:, None]
        np.testing.assert_array_equal(base_frame.fx(col, 0.1, u[i])[:, 0], batch["fx"][i])
        np.testing.assert_array_equal(base_frame.hx(col, gb[i], (1, 2))[:, 0], batch["hx"][i])
        np.testing.assert_array_equal(base_frame.fx(xs[i], 0.1, u[i]), batch["fx"][i])
        np.testing.assert_array_equal(base_frame.Fx(col, 0.1, u[i]), batch["Fx"][i])
        np.testing.assert_array_equal(base_frame.Fu(col, 0.1, u[i]), batch["Fu"][i])
        np.testing.assert_array_equal(base_frame.HJacobian(col, (1, 2)), batch["H"][i])


@pytest.mark.parametrize(
    "call, exc, match",
    [
        (lambda: base_frame.fx(np.zeros(5), 0.1, [0.1, 0.0]), ValueError, "x must have shape"),
        (lambda: base_frame.fx(np.zeros(6), 0.0, [0.1, 0.0]), ValueError, "dt"),
        (lambda: base_frame.fx(np.zeros(6), 0.1, [0.1]), ValueError, "efference_copy"),
        (lambda: base_frame.fx(np.full(6, np.nan), 0.1, [0.1, 0.0]), ValueError, "x must be"),
        (lambda: base_frame.Fx(np.zeros(6), 0.1, "fast"), TypeError, "efference_copy"),
        (lambda: base_frame.hx(np.ones(6), 0.0, (0, 3)), ValueError, "visible"),
        (lambda: base_frame.hx(np.ones(6), 0.0, (1, 1)), ValueError, "distinct"),
        (lambda: base_frame.hx(np.ones(6), 0.0, np.ones(2, bool)), ValueError, "visible"),
        (lambda: base_frame.hx(np.ones(6), 0.0, [0.5]), TypeError, "visible"),
        (lambda: base_frame.hx(np.ones(6), np.inf), ValueError, "gaze_in_body"),
        (lambda: base_frame.cups_in_base_frame(np.zeros(5), SCENE.cups), ValueError, "state"),
    ],
)
def test_bad_input_is_refused_naming_the_parameter(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def test_the_functions_plug_into_filterpy_unchanged():
    """filterpy's EKF and UKF, built from these functions alone, track the cups of a trip."""
    from filterpy.kalman import (
        ExtendedKalmanFilter,
        MerweScaledSigmaPoints,
        UnscentedKalmanFilter,
    )

    params = RobotParams()
    x_robot = SCENE.start_state()
    truth = base_frame.cups_in_base_frame(x_robot, SCENE.cups)
    rng = np.random.default_rng(5)
    P0 = 0.05**2 * np.eye(6)
    start = truth + rng.multivariate_normal(np.zeros(6), P0)
    R = np.diag([1e-3**2] * 3 + [1e-2**2] * 3)
    ukf = UnscentedKalmanFilter(6, 6, params.dt, base_frame.hx, base_frame.fx,
                                MerweScaledSigmaPoints(6, 0.1, 2.0, 0.0),
                                z_mean_fn=base_frame.z_mean, residual_z=base_frame.residual_z)
    ekf = ExtendedKalmanFilter(6, 6)
    ukf.x, ukf.P, ukf.Q = start.copy(), P0.copy(), 1e-8 * np.eye(6)
    ekf.x, ekf.P, ekf.Q = start[:, None].copy(), P0.copy(), 1e-8 * np.eye(6)
    u_m = SCENE.circle_locomotion(15, params.dt)[0]
    for _ in range(30):
        x_robot = MODEL.f(x_robot, np.r_[u_m, 0.0, 0.0, 0.0])
        truth = base_frame.cups_in_base_frame(x_robot, SCENE.cups)
        ukf.predict(efference_copy=u_m)
        ekf.F = base_frame.Fx(ekf.x, params.dt, u_m)
        ekf.x = base_frame.fx(ekf.x, params.dt, u_m)
        ekf.P = ekf.F @ ekf.P @ ekf.F.T + ekf.Q
        gb = x_robot[TURRET] + x_robot[PAN]
        z = base_frame.hx(truth, gb) + rng.normal(0.0, [1e-3] * 3 + [1e-2] * 3)
        ukf.update(z, R=R, gaze_in_body=gb)
        ekf.update(z[:, None], base_frame.HJacobian, base_frame.hx, R=R, hx_args=(gb,),
                   residual=base_frame.residual_z)
    assert ekf.x.shape == (6, 1) and ukf.x.shape == (6,)
    for est, P in ((ukf.x, ukf.P), (ekf.x[:, 0], ekf.P)):
        err = est - truth
        assert err @ np.linalg.solve(P, err) < 22.5  # chi2(6) at 99.9 %
        assert np.abs(err).max() < 0.02
    assert x_robot[THETA] != SCENE.start_state()[THETA]  # the robot did move
