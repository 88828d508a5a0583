"""Oracle tests of the robot model ``mentaltrack.dynamics.model`` and its backends.

Every expected value here is computed independently of the code under test:
finite differences, CasADi's automatic derivatives, an RK4 integration of the
continuous-time field, the textbook arc formula, NumPy's own ``sinc``, a
rigid-motion symmetry, or a hand computation.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from mentaltrack.dynamics import (
    INPUT_NAMES,
    OMEGA,
    PAN,
    PAN_RATE,
    PX,
    PY,
    STATE_NAMES,
    THETA,
    TILT,
    TILT_RATE,
    TURRET,
    TURRET_RATE,
    RobotModel,
    RobotParams,
    V,
    wrap_angle,
)
from mentaltrack.dynamics.backends import SINC_SERIES_BELOW, CasadiOps, NumpyOps, TorchOps

# --------------------------------------------------------------------------- fixtures

#: Non-unit parameters, every rate limit different, finite turret stops.
PARAMS_A = RobotParams(
    dt=0.37,
    v_max=0.8,
    omega_max=1.7,
    turret_rate_max=0.6,
    pan_rate_max=2.1,
    tilt_rate_max=0.45,
    turret_limits=(-2.5, 2.5),
    pan_limits=(-1.2, 1.4),
    tilt_limits=(-0.3, 0.5),
    camera_height=1.3,
)
#: Short step, unlimited turret, landmarks *above* the camera (positive elevation).
PARAMS_B = RobotParams(
    dt=0.05,
    v_max=0.35,
    omega_max=0.9,
    turret_rate_max=1.3,
    pan_rate_max=0.7,
    tilt_rate_max=1.1,
    pan_limits=(-0.9, 0.6),
    tilt_limits=(-0.4, 0.2),
    camera_height=0.75,
)


def _model_a() -> RobotModel:
    lm = np.random.default_rng(11).uniform(-3.0, 3.0, size=(4, 2))
    return RobotModel(PARAMS_A, lm, landmark_height=0.2)


def _model_b() -> RobotModel:
    lm = np.random.default_rng(12).uniform(-2.0, 2.0, size=(3, 2))
    return RobotModel(PARAMS_B, lm, landmark_height=1.6)


MODELS = {"A": _model_a(), "B": _model_b()}


@pytest.fixture(params=sorted(MODELS))
def model(request) -> RobotModel:
    return MODELS[request.param]


JOINTS = ((TURRET, TURRET_RATE), (PAN, PAN_RATE), (TILT, TILT_RATE))


def draw_states(rng, model, n, *, min_range=0.4, wrap_margin=0.05, joint_margin=0.05):
    """Random states with joints so far inside their stops that no input within
    its rate limit reaches them, no landmark closer than ``min_range`` and no
    bearing within ``wrap_margin`` of the +/-pi cut."""
    p = model.params
    out = []
    while len(out) < n:
        x = np.empty((4 * n, 6))
        x[:, PX:PY + 1] = rng.uniform(-3.0, 3.0, size=(4 * n, 2))
        x[:, THETA] = rng.uniform(-4.0, 4.0, size=4 * n)
        for k, (i, j) in enumerate(JOINTS):
            lo, hi = p.joint_limits[k]
            reach = p.rate_limits[j] * p.dt + joint_margin
            lo = max(lo, -3.0) + reach
            hi = min(hi, 3.0) - reach
            x[:, i] = rng.uniform(lo, hi, size=4 * n)
        d = model.landmarks[None] - x[:, None, :2]
        ok = np.linalg.norm(d, axis=-1).min(axis=-1) > min_range
        b = model.bearing(x)
        ok &= (np.abs(b) < math.pi - wrap_margin).all(axis=-1)
        out.extend(x[ok])
    return np.array(out[:n])


def draw_inputs(rng, model, n, fraction=0.8):
    """Random inputs strictly inside ``fraction`` of every rate limit."""
    lim = model.params.rate_limits
    return rng.uniform(-fraction, fraction, size=(n, 5)) * lim


def fd_jacobian(fun, z, h=1e-6):
    """Central finite-difference Jacobian of a batched ``fun``: (B, n) -> (B, k)."""
    cols = []
    for i in range(z.shape[-1]):
        e = np.zeros(z.shape[-1])
        e[i] = h
        cols.append((fun(z + e) - fun(z - e)) / (2.0 * h))
    return np.stack(cols, axis=-1)


def casadi_jacobians(model):
    """CasADi automatic Jacobians of the graph built by ``casadi_functions``."""
    f_fun, g_fun = model.casadi_functions("SX")
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 5)
    xn = f_fun(x, u)
    y = g_fun(x)
    jf = ca.Function("jf", [x, u], [ca.jacobian(xn, x), ca.jacobian(xn, u)])
    jg = ca.Function("jg", [x], [ca.jacobian(y, x)])
    return jf, jg


def rot(beta):
    c, s = math.cos(beta), math.sin(beta)
    return np.array([[c, -s], [s, c]])


def arc_step(x, v, w, dt):
    """Textbook unicycle arc (valid for w != 0), independent of the sinc form."""
    th = x[..., THETA]
    px = x[..., PX] + v / w * (np.sin(th + w * dt) - np.sin(th))
    py = x[..., PY] - v / w * (np.cos(th + w * dt) - np.cos(th))
    return px, py, th + w * dt


def small_omegas(dt):
    """Turn rates at and around the series branch of ``sinc`` (|omega dt / 2| < 1e-4)."""
    w_switch = 2.0 * SINC_SERIES_BELOW / dt
    vals = [0.0, 1e-12, 1e-9, 1e-7, 1e-5, 0.5 * w_switch, w_switch * (1 - 1e-9), w_switch,
            w_switch * (1 + 1e-9), 3.0 * w_switch]
    return np.array(vals + [-v for v in vals[1:]])


# ------------------------------------------------------------ 1. Jacobians


def test_jacobians_match_finite_differences_and_casadi(model):
    rng = np.random.default_rng(1)
    n = 30
    x = draw_states(rng, model, n)
    u = draw_inputs(rng, model, n)
    Fx, Fu, Hx = model.Fx(x, u), model.Fu(x, u), model.Hx(x)
    assert Fx.shape == (n, 6, 6) and Fu.shape == (n, 6, 5)
    assert Hx.shape == (n, 3 * model.n_landmarks, 6)

    np.testing.assert_allclose(Fx, fd_jacobian(lambda z: model.f(z, u), x), atol=1e-6, rtol=0)
    np.testing.assert_allclose(Fu, fd_jacobian(lambda z: model.f(x, z), u), atol=1e-6, rtol=0)
    np.testing.assert_allclose(Hx, fd_jacobian(model.g, x), atol=1e-6, rtol=0)

    jf, jg = casadi_jacobians(model)
    for b in range(n):
        ax, au = (np.array(a) for a in jf(x[b], u[b]))
        np.testing.assert_allclose(Fx[b], ax, atol=1e-10, rtol=0)
        np.testing.assert_allclose(Fu[b], au, atol=1e-10, rtol=0)
        np.testing.assert_allclose(Hx[b], np.array(jg(x[b])), atol=1e-10, rtol=0)


def test_jacobians_in_the_small_omega_branch(model):
    """Fu/Fx near and at omega = 0 (series branch of sinc) against FD and CasADi."""
    rng = np.random.default_rng(2)
    omegas = small_omegas(model.dt)
    n = omegas.size
    x = draw_states(rng, model, n)
    u = draw_inputs(rng, model, n)
    u[:, OMEGA] = omegas
    assert np.any(np.abs(0.5 * model.dt * omegas) < SINC_SERIES_BELOW)
    assert np.any(np.abs(0.5 * model.dt * omegas) > SINC_SERIES_BELOW)
    Fx, Fu = model.Fx(x, u), model.Fu(x, u)
    np.testing.assert_allclose(Fx, fd_jacobian(lambda z: model.f(z, u), x), atol=1e-6, rtol=0)
    np.testing.assert_allclose(Fu, fd_jacobian(lambda z: model.f(x, z), u), atol=1e-6, rtol=0)
    jf, _ = casadi_jacobians(model)
    for b in range(n):
        ax, au = (np.array(a) for a in jf(x[b], u[b]))
        np.testing.assert_allclose(Fx[b], ax, atol=1e-12, rtol=0)
        np.testing.assert_allclose(Fu[b], au, atol=1e-12, rtol=0)


def test_omega_derivative_at_exactly_zero_has_closed_form(model):
    """At omega = 0: d px+/d omega = -v dt^2 sin(theta) / 2, d py+/d omega = v dt^2 cos(theta) / 2.

    (``sinc'(0) = 0``, so only the heading term survives.)
    """
    rng = np.random.default_rng(3)
    x = draw_states(rng, model, 10)
    u = draw_inputs(rng, model, 10)
    u[:, OMEGA] = 0.0
    dt, v, th = model.dt, u[:, V], x[:, THETA]
    Fu = model.Fu(x, u)
    np.testing.assert_allclose(Fu[:, PX, OMEGA], -0.5 * v * dt**2 * np.sin(th), atol=1e-15)
    np.testing.assert_allclose(Fu[:, PY, OMEGA], 0.5 * v * dt**2 * np.cos(th), atol=1e-15)
    np.testing.assert_allclose(Fu[:, PX, V], dt * np.cos(th), atol=1e-15)
    np.testing.assert_allclose(Fu[:, PY, V], dt * np.sin(th), atol=1e-15)
    np.testing.assert_allclose(Fu[:, THETA, OMEGA], dt, atol=1e-15)
    assert np.isfinite(model.Fx(x, u)).all()


def _one_sided(fun, z, i, h, sign):
    e = np.zeros(z.shape[-1])
    e[i] = sign * h
    return (fun(z + e) - fun(z)) / (sign * h)


@pytest.mark.parametrize("j", range(5), ids=INPUT_NAMES)
@pytest.mark.parametrize("sign", (1.0, -1.0), ids=("high", "low"))
def test_input_beyond_rate_limit_has_zero_jacobian(model, j, sign):
    rng = np.random.default_rng(4)
    x = draw_states(rng, model, 5)
    u = draw_inputs(rng, model, 5, fraction=0.5)
    lim = model.params.rate_limits[j]
    h = 1e-6
    f_u = lambda z: model.f(x, z)  # noqa: E731

    # strictly beyond the limit: both sides saturated
    u[:, j] = sign * 1.5 * lim
    Fu = model.Fu(x, u)
    assert np.all(Fu[..., j] == 0.0)
    np.testing.assert_array_equal(_one_sided(f_u, u, j, h, sign), 0.0)
    np.testing.assert_allclose(Fu, fd_jacobian(f_u, u), atol=1e-6, rtol=0)
    # the state Jacobian is that of the clipped input
    np.testing.assert_allclose(
        model.Fx(x, u), fd_jacobian(lambda z: model.f(z, u), x), atol=1e-6, rtol=0
    )

    # exactly on the limit: the branch in force is the saturated one, which is
    # the one-sided derivative in the saturated direction; inward it is not 0
    u[:, j] = sign * lim
    Fu = model.Fu(x, u)
    assert np.all(Fu[..., j] == 0.0)
    np.testing.assert_array_equal(_one_sided(f_u, u, j, h, sign), 0.0)
    inward = _one_sided(f_u, u, j, h, -sign)
    assert np.abs(inward).max() > 1e-3
    u_in = u.copy()
    u_in[:, j] = sign * lim * (1 - 1e-3)
    np.testing.assert_allclose(inward, model.Fu(x, u_in)[..., j], atol=1e-5)


@pytest.mark.parametrize("k", range(3), ids=("turret", "pan", "tilt"))
@pytest.mark.parametrize("side", (0, 1), ids=("low", "high"))
def test_joint_stop_has_zero_jacobian(k, side):
    model = MODELS["A"]  # all three joints limited
    i, j = JOINTS[k]
    p = model.params
    rng = np.random.default_rng(5)
    x = draw_states(rng, model, 6)
    u = draw_inputs(rng, model, 6, fraction=0.5)
    stop = p.joint_limits[k, side]
    sign = 1.0 if side == 1 else -1.0
    h = 1e-6

    # a joint 0.01 rad from its stop, driven into it by half its rate limit
    x[:, i] = stop - sign * 0.01
    u[:, j] = sign * 0.5 * p.rate_limits[j]
    xn = model.f(x, u)
    np.testing.assert_array_equal(xn[:, i], stop)
    Fx, Fu = model.Fx(x, u), model.Fu(x, u)
    assert np.all(Fx[:, i, :] == 0.0) and np.all(Fu[:, i, :] == 0.0)
    np.testing.assert_allclose(Fx, fd_jacobian(lambda z: model.f(z, u), x), atol=1e-6, rtol=0)
    np.testing.assert_allclose(Fu, fd_jacobian(lambda z: model.f(x, z), u), atol=1e-6, rtol=0)
    np.testing.assert_array_equal(_one_sided(lambda z: model.f(z, u), x, i, h, sign)[:, i], 0.0)
    np.testing.assert_array_equal(_one_sided(lambda z: model.f(x, z), u, j, h, sign)[:, i], 0.0)

    # resting on the stop, no rate: the saturated branch is in force at either stop
    # (one-sided derivative outward is 0, the Jacobian says 0)
    x[:, i] = stop
    u[:, j] = 0.0
    Fx, Fu = model.Fx(x, u), model.Fu(x, u)
    np.testing.assert_array_equal(Fx[:, i, i], 0.0)
    np.testing.assert_array_equal(Fu[:, i, j], 0.0)
    np.testing.assert_array_equal(_one_sided(lambda z: model.f(z, u), x, i, h, sign)[:, i], 0.0)
    np.testing.assert_array_equal(_one_sided(lambda z: model.f(x, z), u, j, h, sign)[:, i], 0.0)

    # resting on the stop and driven away from it: free again (inward derivative)
    x[:, i] = stop
    u[:, j] = -sign * 0.5 * p.rate_limits[j]
    Fx, Fu = model.Fx(x, u), model.Fu(x, u)
    np.testing.assert_array_equal(Fx[:, i, i], 1.0)
    np.testing.assert_array_equal(Fu[:, i, j], p.dt)
    np.testing.assert_allclose(
        _one_sided(lambda z: model.f(z, u), x, i, h, -sign)[:, i], 1.0, atol=1e-8
    )


def test_unlimited_turret_never_saturates():
    model = MODELS["B"]
    x = np.zeros((3, 6))
    x[:, TURRET] = [-1e3, 0.0, 1e3]
    u = np.zeros((3, 5))
    u[:, TURRET_RATE] = 0.9 * model.params.turret_rate_max
    np.testing.assert_allclose(
        model.f(x, u)[:, TURRET], x[:, TURRET] + u[:, TURRET_RATE] * model.dt
    )
    np.testing.assert_array_equal(model.Fx(x, u)[:, TURRET, TURRET], 1.0)


# -------------------------------------------- 2. exact discretisation, omega -> 0


def test_zoh_step_equals_fine_rk4_of_continuous_field(model):
    rng = np.random.default_rng(6)
    n = 16
    x0 = draw_states(rng, model, n)
    u = draw_inputs(rng, model, n)
    u[0, OMEGA], u[1, OMEGA], u[2, OMEGA] = 0.0, 1e-6, -1e-6
    steps = 2000
    h = model.dt / steps
    x = x0.copy()
    for _ in range(steps):
        k1 = model.continuous(x, u)
        k2 = model.continuous(x + 0.5 * h * k1, u)
        k3 = model.continuous(x + 0.5 * h * k2, u)
        k4 = model.continuous(x + h * k3, u)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(model.f(x0, u), x, atol=1e-9, rtol=0)


def test_step_equals_textbook_arc_formula(model):
    rng = np.random.default_rng(7)
    x = draw_states(rng, model, 20)
    u = draw_inputs(rng, model, 20)
    u[:4, OMEGA] = [1e-5, -1e-5, 1e-3, -1e-3]
    xn = model.f(x, u)
    px, py, th = arc_step(x, u[:, V], u[:, OMEGA], model.dt)
    np.testing.assert_allclose(xn[:, PX], px, atol=1e-9, rtol=0)
    np.testing.assert_allclose(xn[:, PY], py, atol=1e-9, rtol=0)
    np.testing.assert_allclose(xn[:, THETA], th, atol=1e-12, rtol=0)
    np.testing.assert_allclose(xn[:, 3:], x[:, 3:] + model.dt * u[:, 2:], atol=1e-12, rtol=0)


def test_straight_step_at_zero_omega(model):
    rng = np.random.default_rng(8)
    x = draw_states(rng, model, 10)
    u = draw_inputs(rng, model, 10)
    u[:, OMEGA] = 0.0
    xn = model.f(x, u)
    d = u[:, V] * model.dt
    np.testing.assert_allclose(xn[:, PX], x[:, PX] + d * np.cos(x[:, THETA]), atol=1e-15)
    np.testing.assert_allclose(xn[:, PY], x[:, PY] + d * np.sin(x[:, THETA]), atol=1e-15)
    np.testing.assert_array_equal(xn[:, THETA], x[:, THETA])


def test_step_is_continuous_and_smooth_in_omega_through_zero(model):
    rng = np.random.default_rng(9)
    x = draw_states(rng, model, 1)[0]
    u0 = draw_inputs(rng, model, 1)[0]
    u0[OMEGA] = 0.0
    dt, v = model.dt, abs(u0[V])
    f0 = model.f(x, u0)
    dfdw0 = model.Fu(x, u0)[:, OMEGA]
    for w in (1e-12, 1e-9, 1e-7, 1e-5, 1e-4):
        for s in (1.0, -1.0):
            u = u0.copy()
            u[OMEGA] = s * w
            # first-order Taylor expansion around 0; remainder bounded by v dt^3 w^2
            np.testing.assert_allclose(
                model.f(x, u), f0 + s * w * dfdw0, atol=1e-14 + v * dt**3 * w**2, rtol=0
            )
            # derivative continuity: Fu(w) -> Fu(0) linearly (d Fu / d omega is
            # at most dt^2 / 2 in the v column and v dt^3 in the omega column)
            np.testing.assert_allclose(
                model.Fu(x, u), model.Fu(x, u0), atol=1e-14 + dt**2 * (0.5 + v * dt) * w, rtol=0
            )
    # across the series/exact switch of sinc the value and slope do not jump
    w_switch = 2.0 * SINC_SERIES_BELOW / dt
    lo, hi = u0.copy(), u0.copy()
    lo[OMEGA], hi[OMEGA] = w_switch * (1 - 1e-12), w_switch * (1 + 1e-12)
    # the two sides differ by Fu (hi - lo) (the omega step itself), and by nothing more
    step = model.Fu(x, lo) @ (hi - lo)
    np.testing.assert_allclose(model.f(x, hi) - model.f(x, lo), step, atol=1e-15, rtol=0)
    # (the closed-form sinc' just above the switch loses ~8 digits to cancellation:
    # absolute error ~2e-12 in sinc', ~1e-14 in Fu, see test_sinc_backends_match_numpy_sinc)
    np.testing.assert_allclose(model.Fu(x, lo), model.Fu(x, hi), atol=1e-13, rtol=0)


def test_sinc_backends_match_numpy_sinc():
    a = np.concatenate([
        np.array([0.0, 1e-300, 1e-12, 1e-8, 5e-5, 9.99999e-5, 1e-4, 1.00001e-4, 3e-4, 1e-2]),
        np.linspace(-3.0, 3.0, 61),
    ])
    a = np.concatenate([a, -a])
    ref = np.sinc(a / np.pi)  # NumPy's normalised sinc: sin(pi t) / (pi t)
    np.testing.assert_allclose(NumpyOps.sinc(a), ref, rtol=1e-15, atol=0)
    np.testing.assert_allclose(TorchOps().sinc(torch.tensor(a)).numpy(), ref, rtol=1e-15, atol=0)
    cs = CasadiOps()
    np.testing.assert_allclose(
        np.array([float(cs.sinc(ca.DM(t))) for t in a]), ref, rtol=1e-15, atol=0
    )
    # derivative against the closed form away from 0 and the Taylor series near 0
    big = np.abs(a) > 1e-2
    closed = np.where(big, (a * np.cos(a) - np.sin(a)) / np.where(big, a * a, 1.0), 0.0)
    series = -a / 3 + a**3 / 30 - a**5 / 840
    np.testing.assert_allclose(NumpyOps.dsinc(a), np.where(big, closed, series), atol=1e-15)
    # accuracy of sinc' where its closed form suffers cancellation (just above the switch)
    a = np.geomspace(SINC_SERIES_BELOW, 0.1, 500)
    series = -a / 3 + a**3 / 30 - a**5 / 840 + a**7 / 45360
    np.testing.assert_allclose(NumpyOps.dsinc(a), series, atol=5e-12, rtol=0)
    np.testing.assert_allclose(NumpyOps.dsinc(-a), -series, atol=5e-12, rtol=0)


# ------------------------------------------------- 3. backends agree


def _wrapped_close(a, b, atol):
    assert np.abs(wrap_angle(np.asarray(a) - np.asarray(b))).max() <= atol


def test_numpy_casadi_torch_agree_on_f_and_g(model):
    rng = np.random.default_rng(10)
    n = 40
    x = draw_states(rng, model, n)
    # include saturated inputs and joints driven into their stops: clip semantics must agree
    u = rng.uniform(-1.5, 1.5, size=(n, 5)) * model.params.rate_limits
    u[:5, OMEGA] = [0.0, 1e-9, -1e-9, 1e-5, -1e-5]
    x[5, PAN] = model.params.pan_limits[1] - 1e-3
    u[5, PAN_RATE] = model.params.pan_rate_max
    m = model.n_landmarks

    fn, gn = model.f(x, u), model.g(x)
    for sym in ("SX", "MX"):
        f_fun, g_fun = model.casadi_functions(sym)
        fc = np.array(f_fun.map(n)(x.T, u.T)).T
        gc = np.array(g_fun.map(n)(x.T)).T
        np.testing.assert_allclose(fc, fn, atol=1e-12, rtol=0)
        _wrapped_close(gc[:, :m], gn[:, :m], 1e-12)
        np.testing.assert_allclose(gc[:, m:], gn[:, m:], atol=1e-12, rtol=0)

    xt, ut = torch.tensor(x, dtype=torch.float64), torch.tensor(u, dtype=torch.float64)
    ft, gt = model.f(xt, ut), model.g(xt)
    assert isinstance(ft, torch.Tensor) and ft.dtype == torch.float64 and ft.shape == (n, 6)
    assert gt.shape == (n, 3 * m)
    np.testing.assert_allclose(ft.numpy(), fn, atol=1e-12, rtol=0)
    _wrapped_close(gt.numpy()[:, :m], gn[:, :m], 1e-12)
    np.testing.assert_allclose(gt.numpy()[:, m:], gn[:, m:], atol=1e-12, rtol=0)


def _torch_batched_jacobian(fun, z):
    """d fun(z)[b, i] / d z[b, :], for a fun acting independently on each batch row."""
    z = z.detach().clone().requires_grad_(True)
    out = fun(z)
    rows = [
        torch.autograd.grad(out[:, i].sum(), z, retain_graph=True)[0] for i in range(out.shape[1])
    ]
    return torch.stack(rows, dim=1).numpy()


def test_torch_gradients_equal_analytic_jacobians(model):
    rng = np.random.default_rng(11)
    n = 30
    x = draw_states(rng, model, n)
    u = draw_inputs(rng, model, n)
    u[:4, OMEGA] = [0.0, 1e-9, -1e-6, 1e-5]
    xt, ut = torch.tensor(x), torch.tensor(u)
    np.testing.assert_allclose(
        _torch_batched_jacobian(lambda z: model.f(z, ut), xt), model.Fx(x, u), atol=1e-9, rtol=0
    )
    np.testing.assert_allclose(
        _torch_batched_jacobian(lambda z: model.f(xt, z), ut), model.Fu(x, u), atol=1e-9, rtol=0
    )
    np.testing.assert_allclose(_torch_batched_jacobian(model.g, xt), model.Hx(x), atol=1e-9, rtol=0)


def test_torch_gradient_at_zero_omega_is_finite(model):
    x = torch.tensor([0.3, -0.2, 0.7, 0.1, 0.05, 0.02], dtype=torch.float64, requires_grad=True)
    u = torch.tensor([0.2, 0.0, 0.1, -0.1, 0.05], dtype=torch.float64, requires_grad=True)
    y = model.g(model.f(x, u)).sum() + model.f(x, u).sum()
    y.backward()
    assert torch.isfinite(x.grad).all() and torch.isfinite(u.grad).all()
    gu = torch.autograd.functional.jacobian(lambda z: model.f(x.detach(), z), u.detach())
    np.testing.assert_allclose(gu.numpy(), model.Fu(x.detach().numpy(), u.detach().numpy()),
                               atol=1e-12, rtol=0)


# ------------------------------------------------------- shapes and contract


def test_batch_broadcasting_and_names():
    model = MODELS["A"]
    rng = np.random.default_rng(12)
    x = draw_states(rng, model, 12).reshape(4, 3, 6)
    u = draw_inputs(rng, model, 3)
    m = model.n_landmarks
    xn = model.f(x, u)
    assert xn.shape == (4, 3, 6)
    assert model.g(x).shape == (4, 3, 3 * m)
    assert model.Fx(x, u).shape == (4, 3, 6, 6)
    assert model.Fu(x, u).shape == (4, 3, 6, 5)
    assert model.Hx(x).shape == (4, 3, 3 * m, 6)
    for a in range(4):
        for b in range(3):
            np.testing.assert_array_equal(xn[a, b], model.f(x[a, b], u[b]))
    np.testing.assert_array_equal(model.bearing(x), model.g(x)[..., :m])
    np.testing.assert_array_equal(model.range(x), model.g(x)[..., m:2 * m])
    np.testing.assert_array_equal(model.elevation(x), model.g(x)[..., 2 * m:])
    assert STATE_NAMES == ("px", "py", "theta", "turret", "pan", "tilt")
    assert len(model.output_names) == 3 * m
    assert model.output_names[0] == "bearing_0" and model.output_names[-1] == f"elevation_{m - 1}"
    # f and g are pure: inputs untouched
    x_copy = x.copy()
    model.f(x, u)
    model.g(x)
    np.testing.assert_array_equal(x, x_copy)


def test_sensation_by_hand():
    """A landmark ahead-right of a robot heading east: bearing +pi/4 (positive to the right)."""
    p = RobotParams(camera_height=1.3)
    model = RobotModel(p, [[1.0, -1.0], [2.0, 0.0]], landmark_height=0.2)
    x = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.1])
    y = model.g(x)
    np.testing.assert_allclose(y[:2], [math.pi / 4, 0.0], atol=1e-15)
    np.testing.assert_allclose(y[2:4], [math.sqrt(2.0), 2.0], atol=1e-15)
    np.testing.assert_allclose(
        y[4:], [math.atan2(-1.1, math.sqrt(2.0)) - 0.1, math.atan2(-1.1, 2.0) - 0.1], atol=1e-15
    )
    # turning the gaze left (counter-clockwise) by turret + pan = pi/4 moves both
    # landmarks pi/4 further to the right
    x2 = x.copy()
    x2[TURRET], x2[PAN] = 0.5, math.pi / 4 - 0.5
    np.testing.assert_allclose(model.bearing(x2), [math.pi / 2, math.pi / 4], atol=1e-15)
    np.testing.assert_allclose(model.gaze_direction(x2), math.pi / 4, atol=1e-15)


# ------------------------------------------------ 4. python-control export


def test_iosystem_response_equals_simulate():
    import control

    model = MODELS["A"]
    rng = np.random.default_rng(13)
    N = 25
    U = rng.uniform(-1.2, 1.2, size=(N, 5)) * model.params.rate_limits  # some saturate
    U[3, OMEGA] = 0.0
    x0 = draw_states(rng, model, 1)[0]
    xs, ys = model.simulate(x0, U)
    assert xs.shape == (N + 1, 6) and ys.shape == (N + 1, 3 * model.n_landmarks)

    sys = model.to_iosystem(name="nomad")
    assert sys.dt == model.dt == 0.37
    assert sys.name == "nomad"
    assert (sys.ninputs, sys.noutputs, sys.nstates) == (5, 3 * model.n_landmarks, 6)
    T = np.arange(N + 1) * model.dt
    Uc = np.vstack([U, np.zeros((1, 5))]).T  # the last input does not affect x[N], y[N]
    resp = control.input_output_response(sys, T, Uc, X0=x0)
    np.testing.assert_allclose(resp.time, T, rtol=0, atol=1e-12)
    assert list(resp.state_labels) == list(STATE_NAMES)
    assert list(resp.input_labels) == list(INPUT_NAMES)
    assert list(resp.output_labels) == list(model.output_names)
    np.testing.assert_allclose(resp.states, xs.T, atol=1e-12, rtol=0)
    np.testing.assert_allclose(resp.outputs, ys.T, atol=1e-12, rtol=0)
    # and simulate is the plain recursion x[n+1] = f(x[n], u[n])
    x = x0
    for k in range(N):
        x = model.f(x, U[k])
        np.testing.assert_array_equal(xs[k + 1], x)


# -------------------------------------------------- 5. rigid-motion invariance


@given(
    beta=st.floats(-math.pi, math.pi),
    tx=st.floats(-5.0, 5.0),
    ty=st.floats(-5.0, 5.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_rigid_transform_leaves_g_unchanged_and_commutes_with_f(beta, tx, ty, seed):
    rng = np.random.default_rng(seed)
    base = MODELS["A"]
    x = draw_states(rng, base, 6)
    u = draw_inputs(rng, base, 6)
    R, t = rot(beta), np.array([tx, ty])
    moved = RobotModel(base.params, base.landmarks @ R.T + t, base.landmark_height)
    xm = x.copy()
    xm[:, :2] = x[:, :2] @ R.T + t
    xm[:, THETA] += beta
    m = base.n_landmarks
    y, ym = base.g(x), moved.g(xm)
    _wrapped_close(ym[:, :m], y[:, :m], 1e-9)
    np.testing.assert_allclose(ym[:, m:], y[:, m:], atol=1e-9, rtol=0)
    # equivariance of the step: move-then-step == step-then-move
    xn, xmn = base.f(x, u), moved.f(xm, u)
    np.testing.assert_allclose(xmn[:, :2], xn[:, :2] @ R.T + t, atol=1e-9, rtol=0)
    np.testing.assert_allclose(xmn[:, THETA], xn[:, THETA] + beta, atol=1e-9, rtol=0)
    np.testing.assert_allclose(xmn[:, 3:], xn[:, 3:], atol=0, rtol=0)


@given(seed=st.integers(0, 2**32 - 1))
def test_mirror_flips_bearing_sign(seed):
    """Reflecting the world in the x axis (and every angle) negates every bearing."""
    rng = np.random.default_rng(seed)
    base = MODELS["B"]
    x = draw_states(rng, base, 6, joint_margin=0.0)
    x[:, 3:5] = rng.uniform(-0.5, 0.5, size=(6, 2))  # keep in the symmetric part of the limits
    flip = np.array([1.0, -1.0])
    mirrored = RobotModel(base.params, base.landmarks * flip, base.landmark_height)
    xm = x.copy()
    xm[:, PY] *= -1
    xm[:, THETA:PAN + 1] *= -1
    m = base.n_landmarks
    y, ym = base.g(x), mirrored.g(xm)
    _wrapped_close(ym[:, :m], -y[:, :m], 1e-12)
    np.testing.assert_allclose(ym[:, m:], y[:, m:], atol=1e-12)


# ------------------------------------------------------------- 9. bad input


def test_f_g_jacobians_reject_bad_shapes_and_values():
    model = MODELS["A"]
    good_x, good_u = np.zeros(6), np.zeros(5)
    calls = {
        "f": lambda x, u: model.f(x, u),
        "Fx": lambda x, u: model.Fx(x, u),
        "Fu": lambda x, u: model.Fu(x, u),
        "continuous": lambda x, u: model.continuous(x, u),
        "g": lambda x, u: model.g(x),
        "Hx": lambda x, u: model.Hx(x),
    }
    for name, call in calls.items():
        with pytest.raises(ValueError, match=r"^x must have shape \(\.\.\., 6\)"):
            call(np.zeros(5), good_u)
        with pytest.raises(ValueError, match=r"^x must have shape"):
            call(np.zeros((3, 7)), good_u)
        for bad in (math.nan, math.inf, -math.inf):
            x = good_x.copy()
            x[2] = bad
            with pytest.raises(ValueError, match=r"^x must be finite"):
                call(x, good_u)
        if name in ("g", "Hx"):
            continue
        with pytest.raises(ValueError, match=r"^u must have shape \(\.\.\., 5\)"):
            call(good_x, np.zeros((2, 4)))
        for bad in (math.nan, math.inf):
            u = good_u.copy()
            u[1] = bad
            with pytest.raises(ValueError, match=r"^u must be finite"):
                call(good_x, u)
    with pytest.raises(TypeError, match=r"^x must be a real array"):
        model.g(["a"] * 6)
    with pytest.raises(ValueError, match=r"^x must be a CasADi column of length 6"):
        model.f(ca.SX.sym("x", 5), ca.SX.sym("u", 5))
    with pytest.raises(ValueError, match=r"^u must be a CasADi column of length 5"):
        model.f(ca.SX.sym("x", 6), ca.SX.sym("u", 4))
    with pytest.raises(ValueError, match=r"^x must have shape \(\.\.\., 6\)"):
        model.g(torch.zeros(3, 5, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"^x0 must have shape"):
        model.simulate(np.zeros(5), np.zeros((3, 5)))
    with pytest.raises(ValueError, match=r"^inputs must have shape"):
        model.simulate(np.zeros(6), np.zeros(5))
    with pytest.raises(ValueError, match=r"^inputs must be finite"):
        model.simulate(np.zeros(6), np.full((3, 5), np.nan))
    with pytest.raises(ValueError, match="symbolic"):
        model.casadi_functions("DM")


@pytest.mark.parametrize(
    "kwargs, exc, name",
    [
        ({"dt": 0.0}, ValueError, "dt"),
        ({"dt": -0.1}, ValueError, "dt"),
        ({"dt": math.nan}, ValueError, "dt"),
        ({"dt": "0.1"}, TypeError, "dt"),
        ({"v_max": 0.0}, ValueError, "v_max"),
        ({"v_max": -1.0}, ValueError, "v_max"),
        ({"omega_max": -1.0}, ValueError, "omega_max"),
        ({"turret_rate_max": 0.0}, ValueError, "turret_rate_max"),
        ({"pan_rate_max": math.inf}, ValueError, "pan_rate_max"),
        ({"tilt_rate_max": -2.0}, ValueError, "tilt_rate_max"),
        ({"pan_limits": (1.0, 1.0)}, ValueError, "pan_limits"),
        ({"pan_limits": (1.0, -1.0)}, ValueError, "pan_limits"),
        ({"tilt_limits": (0.0, math.nan)}, ValueError, "tilt_limits"),
        ({"turret_limits": (math.inf, math.inf)}, ValueError, "turret_limits"),
        ({"turret_limits": 3.0}, TypeError, "turret_limits"),
        ({"camera_height": math.inf}, ValueError, "camera_height"),
    ],
)
def test_params_reject_bad_values(kwargs, exc, name):
    with pytest.raises(exc, match=rf"^{name} "):
        RobotParams(**kwargs)
    with pytest.raises(exc, match=rf"^{name} "):
        RobotParams().replace(**kwargs)


def test_model_rejects_bad_construction():
    with pytest.raises(TypeError, match="params"):
        RobotModel(params={"dt": 0.1}, landmarks=np.zeros((1, 2)))
    with pytest.raises(ValueError, match=r"^landmarks must have shape"):
        RobotModel(landmarks=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"^landmarks must have 2 dimension"):
        RobotModel(landmarks=np.zeros(2))
    with pytest.raises(ValueError, match=r"^landmarks must be finite"):
        RobotModel(landmarks=[[0.0, math.nan]])
    with pytest.raises(ValueError, match=r"^landmark_height must be finite"):
        RobotModel(landmarks=[[1.0, 0.0]], landmark_height=math.inf)
    with pytest.raises(TypeError, match="no parameter"):
        RobotParams().replace(dtt=0.2)


def test_params_and_model_are_immutable():
    p = RobotParams()
    with pytest.raises(AttributeError):
        p.dt = 0.2  # type: ignore[misc]
    model = RobotModel(p, [[1.0, 0.0]])
    with pytest.raises(ValueError):
        model.landmarks[0, 0] = 5.0
    assert p.replace(dt=0.2).dt == 0.2 and p.dt == 0.1


def test_model_without_landmarks_has_empty_sensation():
    """The default model has no landmarks: g is an empty last axis, simulate still works."""
    model = RobotModel()
    assert model.n_landmarks == 0 and model.output_names == ()
    x = np.zeros((3, 6))
    assert model.g(x).shape == (3, 0)
    assert model.Hx(x).shape == (3, 0, 6)
    assert model.g(torch.zeros(2, 6, dtype=torch.float64)).shape == (2, 0)
    _, g_fun = model.casadi_functions()
    assert g_fun(np.zeros(6)).shape == (0, 1)
    xs, ys = model.simulate(np.zeros(6), np.full((4, 5), 0.1))
    assert xs.shape == (5, 6) and ys.shape == (5, 0)


# ---------------- the NumPy paths of f and sinc equal the equations written once
def test_numpy_f_equals_the_generic_equations_bit_for_bit():
    from mentaltrack.dynamics.backends import NumpyOps
    from mentaltrack.dynamics.model import N_INPUTS as nu
    from mentaltrack.dynamics.model import N_STATES as nx
    from mentaltrack.dynamics.model import _join, _split

    model = RobotModel(landmarks=np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]))
    rng = np.random.default_rng(7)

    def generic(x, u):
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x, u = np.broadcast_to(x, batch + (nx,)), np.broadcast_to(u, batch + (nu,))
        return _join(model._next_components(NumpyOps, _split(x, nx, "x"), _split(u, nu, "u")), x)

    for shape in [(), (1,), (5,), (3, 4), (400,)]:
        x = rng.normal(size=shape + (nx,)) * 2.0  # beyond the pan and tilt limits too
        u = rng.normal(size=shape + (nu,)) * 2.0  # beyond the rate limits too
        u[..., 1] *= (rng.random(shape) < 0.5) * rng.choice([1.0, 1e-3], shape)  # omega 0, small
        got, want = model.f(x, u), generic(x, u)
        assert got.shape == want.shape and got.dtype == want.dtype
        assert np.array_equal(got, want)
    x, u = rng.normal(size=nx), rng.normal(size=(4, nu))  # one state, a batch of inputs
    assert np.array_equal(model.f(x, u), generic(x, u))


def test_numpy_sinc_branches_equal_the_blended_formula():
    from mentaltrack.dynamics.backends import NumpyOps, _sinc_series

    def blended(a):
        a = np.asarray(a, dtype=float)
        small = np.abs(a) < SINC_SERIES_BELOW
        safe = np.where(small, 1.0, a)
        return np.where(small, _sinc_series(a), np.sin(safe) / safe)

    rng = np.random.default_rng(8)
    for a in [0.0, 1e-3, 0.5, np.zeros(3), rng.normal(size=7) * SINC_SERIES_BELOW,
              rng.normal(size=(3, 4)),
              np.array(2.0), np.array([0.0, 0.7])]:
        got, want = NumpyOps.sinc(a), blended(a)
        assert type(got) is type(want) and got.shape == want.shape
        assert np.array_equal(got, want)
