"""Oracle tests of ``mentaltrack.dynamics.relative`` (world points in the moving base frame).

The oracle is the world-frame step :meth:`RobotModel.f`: a world point expressed
in the body frame of the next state must equal :func:`point_in_next_frame`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from mentaltrack.dynamics import (
    PX,
    PY,
    THETA,
    RobotModel,
    RobotParams,
    base_displacement,
    point_in_next_frame,
    point_jacobians,
)
from mentaltrack.dynamics.backends import SINC_SERIES_BELOW

DT = 0.37
PARAMS = RobotParams(dt=DT, v_max=0.8, omega_max=1.7, camera_height=1.3)
MODEL = RobotModel(PARAMS, np.zeros((0, 2)))


def rot(beta):
    c, s = np.cos(beta), np.sin(beta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def to_body(x, P):
    """World points P (..., k, 2) in the base frame of states x (..., 6)."""
    d = P - x[..., None, :2]
    c, s = np.cos(x[..., THETA])[..., None], np.sin(x[..., THETA])[..., None]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


def small_omegas():
    w = 2.0 * SINC_SERIES_BELOW / DT
    vals = [0.0, 1e-12, 1e-9, 1e-6, 0.5 * w, w * (1 - 1e-9), w * (1 + 1e-9), 2.0 * w]
    return np.array(vals + [-v for v in vals[1:]])


def draw(rng, n, k=3):
    x = np.zeros((n, 6))
    x[:, :2] = rng.uniform(-3, 3, size=(n, 2))
    x[:, THETA] = rng.uniform(-4, 4, size=n)
    u_m = rng.uniform(-0.9, 0.9, size=(n, 2)) * PARAMS.rate_limits[:2]
    P = rng.uniform(-4, 4, size=(n, k, 2))
    return x, u_m, P


def _next_world_state(x, u_m):
    u = np.zeros(x.shape[:-1] + (5,))
    u[..., :2] = u_m
    return MODEL.f(x, u)


@pytest.mark.parametrize("small", (False, True), ids=("random_omega", "small_omega"))
def test_point_in_next_frame_is_the_relative_form_of_f(small):
    rng = np.random.default_rng(21)
    n = 40
    x, u_m, P = draw(rng, n)
    if small:
        w = small_omegas()
        u_m[: w.size, 1] = w
    q = to_body(x, P)
    q_next = point_in_next_frame(q, u_m, DT)
    assert q_next.shape == (n, 3, 2)
    oracle = to_body(_next_world_state(x, u_m), P)
    np.testing.assert_allclose(q_next, oracle, atol=1e-12, rtol=0)


def test_base_displacement_is_f_from_the_origin_and_the_arc_formula():
    rng = np.random.default_rng(22)
    n = 30
    u_m = rng.uniform(-0.9, 0.9, size=(n, 2)) * PARAMS.rate_limits[:2]
    u_m[:3, 1] = [0.0, 1e-9, -1e-7]
    dx, dy, dth = base_displacement(u_m[:, 0], u_m[:, 1], DT)
    xn = _next_world_state(np.zeros((n, 6)), u_m)
    np.testing.assert_allclose(np.stack([dx, dy, dth], -1), xn[:, [PX, PY, THETA]], atol=1e-15)
    v, w = u_m[3:, 0], u_m[3:, 1]
    np.testing.assert_allclose(dx[3:], v / w * np.sin(w * DT), atol=1e-12)
    np.testing.assert_allclose(dy[3:], v / w * (1 - np.cos(w * DT)), atol=1e-12)
    np.testing.assert_allclose(dy[0], 0.0, atol=0)
    np.testing.assert_allclose(dx[0], u_m[0, 0] * DT, atol=1e-16)


def test_base_displacement_backends_agree():
    import casadi as ca

    v, w = 0.31, -0.77
    ref = np.array(base_displacement(np.array(v), np.array(w), DT), dtype=float)
    tor = base_displacement(torch.tensor(v, dtype=torch.float64),
                            torch.tensor(w, dtype=torch.float64), DT)
    cas = base_displacement(ca.DM(v), ca.DM(w), DT)
    np.testing.assert_allclose([float(t) for t in tor], ref, atol=1e-15)
    np.testing.assert_allclose([float(t) for t in cas], ref, atol=1e-15)


def fd(fun, z, h=1e-6):
    cols = []
    for i in range(z.shape[-1]):
        e = np.zeros(z.shape[-1])
        e[i] = h
        cols.append((fun(z + e) - fun(z - e)) / (2 * h))
    return np.stack(cols, -1)


@pytest.mark.parametrize("small", (False, True), ids=("random_omega", "small_omega"))
def test_point_jacobians_equal_finite_differences(small):
    rng = np.random.default_rng(23)
    n = 30
    _, u_m, P = draw(rng, n, k=1)
    q = P[:, 0, :]
    if small:
        w = small_omegas()
        u_m[: w.size, 1] = w
    Fq, Fm = point_jacobians(q, u_m, DT)
    assert Fq.shape == (n, 2, 2) and Fm.shape == (n, 2, 2)
    step = lambda qq, uu: point_in_next_frame(qq[..., None, :], uu, DT)[..., 0, :]  # noqa: E731
    np.testing.assert_allclose(Fq, fd(lambda z: step(z, u_m), q), atol=1e-6, rtol=0)
    np.testing.assert_allclose(Fm, fd(lambda z: step(q, z), u_m), atol=1e-6, rtol=0)
    # Fq is the rotation by -omega dt
    np.testing.assert_allclose(Fq, rot(-u_m[:, 1] * DT), atol=1e-15)


def test_point_jacobians_against_torch_autograd():
    rng = np.random.default_rng(24)
    n = 20
    _, u_m, P = draw(rng, n, k=1)
    u_m[:3, 1] = [0.0, 1e-9, -1e-5]
    q = P[:, 0, :]
    Fq, Fm = point_jacobians(q, u_m, DT)

    # the same map, written out in torch via base_displacement (which is backend-generic)
    def step_t(qq, uu):
        dx, dy, dth = base_displacement(uu[:, 0], uu[:, 1], DT)
        c, s = torch.cos(dth), torch.sin(dth)
        rx, ry = qq[:, 0] - dx, qq[:, 1] - dy
        return torch.stack([c * rx + s * ry, -s * rx + c * ry], -1)

    qt = torch.tensor(q, requires_grad=True)
    ut = torch.tensor(u_m, requires_grad=True)
    out = step_t(qt, ut)
    for i in range(2):
        gq, gu = torch.autograd.grad(out[:, i].sum(), (qt, ut), retain_graph=True)
        assert torch.isfinite(gu).all()
        np.testing.assert_allclose(gq.numpy(), Fq[:, i, :], atol=1e-12)
        np.testing.assert_allclose(gu.numpy(), Fm[:, i, :], atol=1e-12)


def test_dead_reckoning_round_the_circle_returns_points_home():
    """A full lap at constant (v, omega) brings the base back to its pose: points return."""
    rng = np.random.default_rng(25)
    q0 = rng.uniform(-3, 3, size=(5, 2))
    N = 40
    omega = 2 * math.pi / (N * DT)
    u_m = np.array([0.6 * omega * 1.1, omega])  # any v: a circle of radius v / omega
    q = q0.copy()
    for _ in range(N):
        q = point_in_next_frame(q, u_m, DT)
    np.testing.assert_allclose(q, q0, atol=1e-11)
    # half a lap: the base has moved by the diameter 2 v / omega, heading reversed
    q = q0.copy()
    for _ in range(N // 2):
        q = point_in_next_frame(q, u_m, DT)
    r = u_m[0] / omega
    expected = -(q0 - np.array([0.0, 2 * r]))
    np.testing.assert_allclose(q, expected, atol=1e-11)


@given(seed=st.integers(0, 2**32 - 1), steps=st.integers(1, 25))
def test_multi_step_dead_reckoning_equals_simulate(seed, steps):
    rng = np.random.default_rng(seed)
    x0, _, P = draw(rng, 1, k=4)
    x0, P = x0[0], P[0]
    u = np.zeros((steps, 5))
    u[:, :2] = rng.uniform(-0.9, 0.9, size=(steps, 2)) * PARAMS.rate_limits[:2]
    xs, _ = MODEL.simulate(x0, u)
    q = to_body(x0, P)
    for k in range(steps):
        q = point_in_next_frame(q, u[k, :2], DT)
    np.testing.assert_allclose(q, to_body(xs[-1], P), atol=1e-10)


def test_broadcasting_matches_per_sample_loop():
    rng = np.random.default_rng(26)
    q = rng.uniform(-2, 2, size=(4, 3, 2))
    u_m = rng.uniform(-0.5, 0.5, size=(4, 2))
    out = point_in_next_frame(q, u_m, DT)
    for b in range(4):
        np.testing.assert_array_equal(out[b], point_in_next_frame(q[b], u_m[b], DT))
    # one command for many points, one point (k = 1) for many commands
    one = point_in_next_frame(q[0], u_m[0], DT)
    np.testing.assert_allclose(one, out[0], atol=0)
    many = point_in_next_frame(q[0, :1], u_m, DT)
    assert many.shape == (4, 1, 2)
    Fq, Fm = point_jacobians(q[0, 0], u_m, DT)
    assert Fq.shape == Fm.shape == (4, 2, 2)


def test_relative_rejects_bad_input():
    q, u_m = np.zeros((3, 2)), np.array([0.1, 0.2])
    with pytest.raises(ValueError, match=r"^q must have shape \(\.\.\., k, 2\)"):
        point_in_next_frame(np.zeros(2), u_m, DT)
    with pytest.raises(ValueError, match=r"^q must have shape"):
        point_in_next_frame(np.zeros((3, 3)), u_m, DT)
    with pytest.raises(ValueError, match=r"^u_m must have shape"):
        point_in_next_frame(q, np.zeros(3), DT)
    with pytest.raises(ValueError, match=r"^q must be finite"):
        point_in_next_frame(np.full((1, 2), np.nan), u_m, DT)
    with pytest.raises(ValueError, match=r"^u_m must be finite"):
        point_in_next_frame(q, np.array([np.inf, 0.0]), DT)
    for dt in (0.0, -0.1):
        with pytest.raises(ValueError, match=r"^dt must be > 0"):
            point_in_next_frame(q, u_m, dt)
        with pytest.raises(ValueError, match=r"^dt must be > 0"):
            point_jacobians(q[0], u_m, dt)
    with pytest.raises(ValueError, match=r"^dt must be finite"):
        point_in_next_frame(q, u_m, math.nan)
    with pytest.raises(ValueError, match=r"^q must have shape"):
        point_jacobians(np.zeros(3), u_m, DT)
    with pytest.raises(ValueError, match=r"^u_m must have shape"):
        point_jacobians(q[0], np.zeros((2, 4)), DT)
