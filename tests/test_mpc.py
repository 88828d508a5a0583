"""Oracle tests of the CasADi MPC gaze controller, the MPC tracker and the comparisons.

Expected values come from outside the code under test: the closed-form
least-squares optimum of the (exactly linear-quadratic) tracking problem, a
second solver (Ipopt, CasADi's SQP) on the same nonlinear program, the NumPy
model simulating a plan, rigid-motion invariances of the world, the bearing
convention (a gaze rate ``u_v`` shifts every bearing by ``u_v dt``), the
scene's geometric egocentric prediction, and exact stand-ins for learned models.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from _factory_mpc import make
from hypothesis import given, settings
from hypothesis import strategies as st

from mentaltrack.controllers import (
    OWN_QP_SOLVER,
    GazeMPC,
    GazeServo,
    MPCSolution,
    MPCWarmStart,
)
from mentaltrack.controllers import mpc as mpc_module
from mentaltrack.dynamics import PAN, PX, PY, THETA, TILT, TURRET, RobotModel, stage, wrap_angle
from mentaltrack.sensors import Camera, LabelledObservation, Odometry
from mentaltrack.tasks import ThreeCupsScene, mental_tracking_trip
from mentaltrack.trackers import (
    MentalTracker,
    MPCTracker,
    MPCTrackerState,
    TrackerStep,
    compare_forward,
    compare_inverse,
    match_cups,
    resect_state,
)

SCENE = ThreeCupsScene()
MODEL = SCENE.robot_model()
PARAMS = MODEL.params
DT = PARAMS.dt
RATE_MAX = np.array([PARAMS.turret_rate_max, PARAMS.pan_rate_max])
PAN_LO, PAN_HI = PARAMS.pan_limits
TARGET = SCENE.target


def _state(
    bearing: float, *, target: int = TARGET, pan: float = 0.0, location: int = 0
) -> np.ndarray:
    """A state at a test location with the given pan and target bearing (set by the heading)."""
    x = SCENE.rest_state(location)
    x[PAN] = pan
    x[THETA] += bearing - MODEL.bearing(x)[target]
    return x


def _inputs(u_m: np.ndarray, rates: np.ndarray) -> np.ndarray:
    return np.array([u_m[0], u_m[1], rates[0], rates[1], 0.0])


def _ls_plan(ctrl: GazeMPC, b0: float, pan0: float, body: bool) -> np.ndarray:
    """Closed-form optimum (linear least squares) with no locomotion and no active limit.

    With the base still, b_k = b0 + dt * sum_{i<k} (turret_i + pan_i) and
    pan_k = pan0 + dt * sum_{i<k} pan_i exactly, so the cost is a sum of squares
    of affine functions of the rates.
    """
    H = ctrl.horizon
    L = DT * np.tril(np.ones((H, H)))  # row k-1: steps 0..k-1
    qc = ctrl.pan_centering_weight if body else 0.0
    blocks_t = [math.sqrt(ctrl.bearing_weight) * L, np.zeros((H, H)),
                math.sqrt(ctrl.turret_rate_weight) * np.eye(H), np.zeros((H, H))]
    blocks_p = [math.sqrt(ctrl.bearing_weight) * L, math.sqrt(qc) * L,
                np.zeros((H, H)), math.sqrt(ctrl.pan_rate_weight) * np.eye(H)]
    rhs = -np.concatenate([math.sqrt(ctrl.bearing_weight) * b0 * np.ones(H),
                           math.sqrt(qc) * pan0 * np.ones(H), np.zeros(H), np.zeros(H)])
    A_p = np.vstack(blocks_p)
    if body:
        A = np.hstack([np.vstack(blocks_t), A_p])
        sol = np.linalg.lstsq(A, rhs, rcond=None)[0]
        return np.stack([sol[:H], sol[H:]], axis=-1)
    sol = np.linalg.lstsq(A_p, rhs, rcond=None)[0]
    return np.stack([np.zeros(H), sol], axis=-1)


def _run(ctrl: GazeMPC, x: np.ndarray, steps: int, *, body: bool):
    """Closed loop on the true (NumPy) model, no locomotion; states, commands, solutions."""
    u_m = np.zeros(2)
    xs, rates, sols, warm = [x], [], [], None
    for _ in range(steps):
        sol = ctrl.command(x, TARGET, u_m, body_rotation=body, warm=warm)
        warm = sol.warm
        x = MODEL.f(x, _inputs(u_m, sol.joint_rates))
        xs.append(x)
        rates.append(sol.joint_rates)
        sols.append(sol)
    return np.stack(xs), np.stack(rates), sols


# ===================================================================== controller
def test_first_command_closed_form_horizon_one() -> None:
    """H = 1, pan only: minimise q (b + dt w)^2 + r w^2, so w = -q dt b / (q dt^2 + r)."""
    ctrl = GazeMPC(MODEL, horizon=1, bearing_weight=2.0, pan_rate_weight=3e-3)
    b = 0.03
    sol = ctrl.command(_state(b), TARGET, None, body_rotation=False)
    expected = -2.0 * DT * b / (2.0 * DT**2 + 3e-3)
    assert sol.ok
    assert sol.joint_rates[0] == 0.0
    assert sol.joint_rates[1] == pytest.approx(expected, rel=1e-9, abs=1e-12)
    assert sol.predicted_bearing[0] == pytest.approx(b + DT * expected, abs=1e-12)


@pytest.mark.parametrize("body", [False, True])
@pytest.mark.parametrize("qp_solver", [OWN_QP_SOLVER, "daqp", "qrqp"])
def test_plan_equals_least_squares_optimum(body: bool, qp_solver: str) -> None:
    ctrl = GazeMPC(MODEL, horizon=12, pan_centering_weight=0.05, qp_solver=qp_solver)
    b0, pan0 = -0.04, 0.12
    sol = ctrl.command(_state(b0, pan=pan0), TARGET, None, body_rotation=body)
    expected = _ls_plan(ctrl, b0, pan0, body)
    assert sol.ok, sol.status
    assert np.abs(sol.plan - expected).max() < 1e-8
    np.testing.assert_allclose(sol.joint_rates, expected[0], atol=1e-8)
    assert sol.gaze_rate == pytest.approx(float(sol.joint_rates.sum()), abs=1e-15)


LOCATIONS = st.integers(0, SCENE.n_locations - 1)


@settings(max_examples=25)
@given(
    location=LOCATIONS,
    dtheta=st.floats(-1.5, 1.5),
    pan=st.floats(-1.6, 1.6),
    v=st.floats(0.0, 0.5),
    omega=st.floats(-1.0, 1.0),
    target=st.integers(0, 2),
    body=st.booleans(),
)
def test_qp_matches_ipopt_and_sqp_on_the_nonlinear_problem(
    location: int, dtheta: float, pan: float, v: float, omega: float, target: int, body: bool
) -> None:
    """The one-shot Gauss-Newton QP is the optimum of the NLP (two other solvers agree)."""
    x = SCENE.rest_state(location)
    x[THETA] += dtheta
    x[PAN] = pan
    u_m = np.array([v, omega])
    ref = GazeMPC(MODEL, horizon=10, method="ipopt").command(x, target, u_m, body_rotation=body)
    sqp = GazeMPC(MODEL, horizon=10, method="sqpmethod").command(x, target, u_m, body_rotation=body)
    qp = GazeMPC(MODEL, horizon=10).command(x, target, u_m, body_rotation=body)
    assert ref.ok and sqp.ok and qp.ok, (ref.status, sqp.status, qp.status)
    assert np.abs(qp.plan - ref.plan).max() < 1e-5
    assert np.abs(qp.plan - sqp.plan).max() < 1e-6
    assert qp.cost == pytest.approx(ref.cost, rel=1e-7, abs=1e-10)
    np.testing.assert_allclose(qp.predicted_bearing, ref.predicted_bearing, atol=1e-6)


def test_predicted_bearing_and_cost_match_a_numpy_simulation_of_the_plan() -> None:
    ctrl = GazeMPC(MODEL, horizon=15)
    x = _state(0.3, pan=-0.2, location=3)
    u_m = np.array([0.3, 0.2])
    sol = ctrl.command(x, TARGET, u_m, body_rotation=True)
    inputs = np.zeros((15, 5))
    inputs[:, :2] = u_m
    inputs[:, 2:4] = sol.plan
    xs, ys = MODEL.simulate(x, inputs)
    np.testing.assert_allclose(sol.predicted_bearing, ys[1:, TARGET], atol=1e-10)
    cost = (
        ctrl.bearing_weight * np.sum(ys[1:, TARGET] ** 2)
        + ctrl.pan_centering_weight * np.sum(xs[1:, PAN] ** 2)
        + ctrl.turret_rate_weight * np.sum(sol.plan[:, 0] ** 2)
        + ctrl.pan_rate_weight * np.sum(sol.plan[:, 1] ** 2)
    )
    assert sol.cost == pytest.approx(cost, rel=1e-9)


def test_limits_respected_when_the_target_is_beyond_reach() -> None:
    """Stage 1, target 170 deg to the right: the pan stops exactly at its lower limit."""
    ctrl = GazeMPC(MODEL)
    x0 = _state(math.radians(170.0))
    xs, rates, sols = _run(ctrl, x0, 40, body=False)
    assert all(s.ok for s in sols)
    assert np.all(np.abs(rates) <= RATE_MAX + 1e-12)
    assert np.all(rates[:, 0] == 0.0)
    # the model's joint stops never act: every commanded step stays inside the limits
    raw = xs[:-1, PAN] + DT * rates[:, 1]
    assert np.all((raw >= PAN_LO - 1e-9) & (raw <= PAN_HI + 1e-9))
    # the pan first turns at full rate, then rests at the limit
    assert rates[0, 1] == pytest.approx(-PARAMS.pan_rate_max, abs=1e-9)
    assert xs[-1, PAN] == pytest.approx(PAN_LO, abs=1e-6)
    left = MODEL.bearing(xs[-1])[TARGET]
    assert left == pytest.approx(math.radians(170.0) + PAN_LO, abs=1e-6)


@pytest.mark.parametrize(
    "turret_limits, pan_limits",
    [((1.0, 2.0), (-1.0, 1.2)), ((-math.inf, math.inf), (-math.inf, math.inf)),
     ((-math.inf, math.inf), (-math.inf, 0.5))],
)
def test_other_joint_limits_match_ipopt_and_stop_at_the_limits(
    turret_limits: tuple, pan_limits: tuple
) -> None:
    """Finite turret stops, no stops at all, a one-sided stop: same optimum as Ipopt."""
    params = PARAMS.replace(turret_limits=turret_limits, pan_limits=pan_limits)
    model = RobotModel(params, SCENE.cups, MODEL.landmark_height)
    x = SCENE.start_state()
    x[THETA] += 2.0  # target far to the right: both joints turn right as far as they may
    u_m = np.array([0.3, 0.2])
    qp = GazeMPC(model).command(x, TARGET, u_m)
    ref = GazeMPC(model, method="ipopt").command(x, TARGET, u_m)
    assert qp.ok and ref.ok
    assert np.abs(qp.plan - ref.plan).max() < 1e-5
    joints = x[[TURRET, PAN]] + DT * np.cumsum(qp.plan, axis=0)
    lim = params.joint_limits[:2]
    assert np.all(joints >= lim[:, 0] - 1e-9) and np.all(joints <= lim[:, 1] + 1e-9)
    for j in (0, 1):
        if math.isfinite(lim[j, 0]):
            assert joints[:, j].min() == pytest.approx(lim[j, 0], abs=1e-7)


def test_large_rotation_turret_takes_it_in_stage_2_and_none_in_stage_1() -> None:
    ctrl = GazeMPC(MODEL)
    b0 = math.radians(-60.0)
    x0 = _state(b0)
    xs2, rates2, sols2 = _run(ctrl, x0, 80, body=True)
    xs1, rates1, sols1 = _run(ctrl, x0, 80, body=False)
    assert all(s.ok for s in sols1 + sols2)
    for xs in (xs1, xs2):
        assert abs(MODEL.bearing(xs[-1])[TARGET]) < 1e-4
    turret_share = (xs2[-1, TURRET] - x0[TURRET]) / -b0
    assert turret_share > 0.9
    assert abs(xs2[-1, PAN]) < 0.1 * abs(b0)
    assert np.all(rates1[:, 0] == 0.0)
    assert xs1[-1, TURRET] == x0[TURRET]
    assert xs1[-1, PAN] - x0[PAN] == pytest.approx(-b0, abs=1e-4)
    assert np.all(np.abs(rates2) <= RATE_MAX + 1e-12)


def test_rigid_motion_of_the_world_leaves_the_command_unchanged() -> None:
    alpha, shift = 0.7, np.array([2.0, -1.5])
    c, s = math.cos(alpha), math.sin(alpha)
    R = np.array([[c, -s], [s, c]])
    moved = RobotModel(PARAMS, SCENE.cups @ R.T + shift, MODEL.landmark_height)
    x = _state(0.2, pan=0.3, location=7)
    y = x.copy()
    y[[PX, PY]] = R @ x[[PX, PY]] + shift
    y[THETA] += alpha
    u_m = np.array([0.25, -0.3])
    a = GazeMPC(MODEL).command(x, TARGET, u_m)
    b = GazeMPC(moved).command(y, TARGET, u_m)
    np.testing.assert_allclose(a.plan, b.plan, atol=1e-9)
    np.testing.assert_allclose(a.predicted_bearing, b.predicted_bearing, atol=1e-9)


@pytest.mark.parametrize("qp_solver", [OWN_QP_SOLVER, "daqp", "qrqp"])
def test_warm_start_changes_nothing_but_the_starting_point(qp_solver: str) -> None:
    ctrl = GazeMPC(MODEL, qp_solver=qp_solver)
    x = _state(0.5, pan=1.6)  # pan near its limit: constraints active
    u_m = np.array([0.3, 0.2])
    first = ctrl.command(x, TARGET, u_m)
    x1 = MODEL.f(x, _inputs(u_m, first.joint_rates))
    warm = ctrl.command(x1, TARGET, u_m, warm=first.warm)
    cold = ctrl.command(x1, TARGET, u_m)
    assert warm.ok and cold.ok
    np.testing.assert_allclose(warm.plan, cold.plan, atol=1e-9)
    # the warm start is the plan shifted by one step
    np.testing.assert_array_equal(first.warm.plan[:-1], first.plan[1:])
    np.testing.assert_array_equal(first.warm.plan[-1], first.plan[-1])


def test_same_input_same_output_bit_for_bit() -> None:
    ctrl = GazeMPC(MODEL)
    x = _state(0.2, pan=-0.4, location=4)
    a = ctrl.command(x, 1, [0.2, 0.1])
    b = GazeMPC(MODEL).command(x.copy(), 1, np.array([0.2, 0.1]))
    for name in ("joint_rates", "plan", "predicted_bearing"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert a.cost == b.cost and isinstance(a, MPCSolution)


# ------------------------------------------------------------- solver failure
def _servo_split(x: np.ndarray, body: bool, u_m: np.ndarray | None = None) -> np.ndarray:
    """The documented fallback, computed independently with GazeServo."""
    m = MODEL.n_landmarks
    y = MODEL.g(x)
    servo = GazeServo(dt=DT, gain=0.5, max_rate=float(RATE_MAX.sum()))
    if u_m is None:
        u_v = float(servo.command(y[TARGET]))
    else:
        u_v = float(servo.command(y[TARGET], target_range=y[m + TARGET],
                                  gaze_in_body=x[TURRET] + x[PAN], efference_copy=u_m))
    if body:
        t = float(np.clip(u_v, -RATE_MAX[0], RATE_MAX[0]))
        return np.array([t, float(np.clip(u_v - t, -RATE_MAX[1], RATE_MAX[1]))])
    return np.array([0.0, float(np.clip(u_v, -RATE_MAX[1], RATE_MAX[1]))])


@pytest.mark.parametrize("qp_solver", ["daqp", "qrqp"])
@pytest.mark.parametrize("body", [False, True])
def test_iteration_limit_zero_reports_failure_and_falls_back_to_the_servo(
    qp_solver: str, body: bool
) -> None:
    ctrl = GazeMPC(MODEL, qp_solver=qp_solver, max_iter=0)
    x = _state(0.08, location=2)
    u_m = np.array([0.3, 0.2])
    sol = ctrl.command(x, TARGET, u_m, body_rotation=body)
    assert not sol.ok
    assert sol.status == "iteration_limit" and sol.solver_status
    np.testing.assert_allclose(sol.joint_rates, _servo_split(x, body, u_m), atol=1e-12)
    assert np.isfinite(sol.plan).all() and np.isfinite(sol.predicted_bearing).all()
    sol0 = ctrl.command(x, TARGET, None, body_rotation=body)
    np.testing.assert_allclose(sol0.joint_rates, _servo_split(x, body), atol=1e-12)


def test_iteration_limit_zero_of_our_solver_reports_failure_where_a_limit_binds() -> None:
    """Ours counts active-set changes: 0 are needed when no limit binds, 1+ when one does."""
    ctrl = GazeMPC(MODEL, max_iter=0)
    free = ctrl.command(_state(0.02), TARGET, None)  # the unconstrained optimum is feasible
    assert free.ok and free.iterations == 0
    x = _state(1.0, location=2)  # far off: the rates saturate
    sol = ctrl.command(x, TARGET, None, body_rotation=True)
    assert not sol.ok and sol.status == "iteration_limit"
    np.testing.assert_allclose(sol.joint_rates, _servo_split(x, True), atol=1e-12)
    assert GazeMPC(MODEL, max_iter=50).command(x, TARGET, None).ok


@pytest.mark.parametrize("qp_solver", [OWN_QP_SOLVER, "daqp"])
def test_infeasible_state_reports_failure_and_moves_the_joint_back_inside(qp_solver: str) -> None:
    """Pan beyond its limit: no plan satisfies the constraints; the fallback turns it back."""
    x = _state(0.0)
    x[PAN] = 2.0  # > 100 deg, and more than one step of pan rate away from the limit
    sol = GazeMPC(MODEL, qp_solver=qp_solver).command(x, TARGET, None, body_rotation=False)
    assert not sol.ok and sol.status == "infeasible"
    assert sol.joint_rates[0] == 0.0
    assert sol.joint_rates[1] == pytest.approx(-PARAMS.pan_rate_max)


@pytest.mark.parametrize(
    "solver_class, qp_solver, error",
    [("_CasadiSolver", "daqp", RuntimeError), ("_GazeQP", OWN_QP_SOLVER, np.linalg.LinAlgError)],
)
def test_solver_exception_is_reported_not_raised(
    monkeypatch: pytest.MonkeyPatch, solver_class: str, qp_solver: str, error: type
) -> None:
    def boom(self, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        raise error("casadi exploded\nsolver error: boom")

    monkeypatch.setattr(getattr(mpc_module, solver_class), "solve", boom)
    x = _state(0.05)
    sol = GazeMPC(MODEL, horizon=7, qp_solver=qp_solver).command(x, TARGET, None)
    assert not sol.ok and sol.status == "error" and sol.solver_status == "solver error: boom"
    np.testing.assert_allclose(sol.joint_rates, _servo_split(x, True), atol=1e-12)


@pytest.mark.parametrize("field", ["w", "lam_x", "lam_a", "bearing"])
def test_non_finite_answer_is_rejected(monkeypatch: pytest.MonkeyPatch, field: str) -> None:
    """A CasADi solver's claim of success is checked (ours stops only on a feasible answer)."""
    real = mpc_module._CasadiSolver.solve

    def nan_answer(self, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        answer = real(self, *args, **kwargs)
        bad = getattr(answer, field).copy()
        bad[3 % bad.size] = np.nan
        return dataclasses.replace(answer, **{field: bad})

    monkeypatch.setattr(mpc_module._CasadiSolver, "solve", nan_answer)
    sol = GazeMPC(MODEL, horizon=6, qp_solver="daqp").command(_state(0.05), TARGET, None)
    assert not sol.ok and sol.status == "rejected" and sol.solver_status
    assert np.isfinite(sol.joint_rates).all() and np.isfinite(sol.predicted_bearing).all()


@pytest.mark.parametrize("index, excess", [(5, PARAMS.pan_rate_max + 1e-5), (1, 0.6)])
def test_answer_outside_the_limits_is_rejected(
    monkeypatch: pytest.MonkeyPatch, index: int, excess: float
) -> None:
    """Success with a rate 1e-5 beyond its limit, or a pan run past its stop: not believed."""
    real = mpc_module._CasadiSolver.solve

    def too_far(self, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        answer = real(self, *args, **kwargs)
        w = answer.w.copy()
        w[index] = excess
        if index == 1:  # the pan at 0.6 rad/s for every step: past its stop from 1.7 rad
            w[1::2] = excess
        return dataclasses.replace(answer, w=w)

    monkeypatch.setattr(mpc_module._CasadiSolver, "solve", too_far)
    sol = GazeMPC(MODEL, horizon=6, qp_solver="daqp").command(_state(0.05, pan=1.7), TARGET,
                                                                None)
    assert sol.status == "rejected" and not sol.ok


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    "kwargs, exc, words",
    [
        ({"horizon": 0}, ValueError, "horizon"),
        ({"horizon": 2.5}, TypeError, "horizon"),
        ({"bearing_weight": 0.0}, ValueError, "bearing_weight"),
        ({"pan_centering_weight": -1.0}, ValueError, "pan_centering_weight"),
        ({"turret_rate_weight": float("nan")}, ValueError, "turret_rate_weight"),
        ({"method": "newton"}, ValueError, "method"),
        ({"method": 3}, TypeError, "method"),
        ({"qp_solver": "no_such_qp"}, ValueError, "qp_solver"),
        ({"method": "ipopt", "qp_solver": "daqp"}, ValueError, "qp_solver"),
        ({"solver_options": {"printLevel": "none"}}, ValueError, "solver_options"),
        ({"qp_solver": "daqp", "solver_options": [1]}, TypeError, "solver_options"),
        ({"qp_solver": "daqp", "solver_options": {"f": print}}, TypeError, "solver_options"),
        ({"max_iter": -1}, ValueError, "max_iter"),
        ({"max_iter": 3, "method": "blocksqp"}, ValueError, "max_iter"),
        ({"max_iter": 0, "qp_solver": "osqp"}, ValueError, "max_iter"),
        ({"fallback_gain": 1.5}, ValueError, "fallback_gain"),
    ],
)
def test_bad_configuration_raises_naming_the_parameter(kwargs: dict, exc: type, words: str) -> None:
    with pytest.raises(exc, match=words):
        GazeMPC(MODEL, **kwargs)


def test_bad_command_arguments_raise_before_any_work() -> None:
    ctrl = GazeMPC(MODEL, horizon=5)
    x = _state(0.1)
    with pytest.raises(TypeError, match="model"):
        GazeMPC("robot")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="x"):
        ctrl.command(x[:5], 0)
    bad = x.copy()
    bad[2] = np.nan
    with pytest.raises(ValueError, match="x must be finite"):
        ctrl.command(bad, 0)
    with pytest.raises(ValueError, match="target"):
        ctrl.command(x, 3)
    with pytest.raises(ValueError, match="efference_copy"):
        ctrl.command(x, 0, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="efference_copy must be finite"):
        ctrl.command(x, 0, efference_copy=[1.0, np.inf])
    with pytest.raises(TypeError, match="body_rotation"):
        ctrl.command(x, 0, body_rotation=1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="warm"):
        ctrl.command(x, 0, warm=MPCWarmStart(np.zeros((3, 2)), np.zeros(6), np.zeros(3)))
    with pytest.raises(ValueError, match="lam_x"):
        MPCWarmStart(np.zeros((3, 2)), np.zeros(5), np.zeros(3))


# ======================================================================== tracker
def _observation(x: np.ndarray) -> LabelledObservation:
    """A noise-free labelled frame of every cup."""
    m = MODEL.n_landmarks
    y = MODEL.g(x)
    return LabelledObservation(y[:m], y[m : 2 * m], y[2 * m :], np.ones(m, dtype=bool))


@given(
    px=st.floats(-3.0, 3.0), py=st.floats(-3.0, -1.0), theta=st.floats(-math.pi, math.pi),
    turret=st.floats(-3.0, 3.0), pan=st.floats(-1.5, 1.5), tilt=st.floats(-0.4, 0.4),
    hidden=st.sampled_from([(), (0,), (1,), (2,), (0, 1), (0, 2), (1, 2)]),
)
def test_resection_recovers_the_state_from_a_noise_free_frame(
    px: float, py: float, theta: float, turret: float, pan: float, tilt: float, hidden: tuple
) -> None:
    """Three, two or one cup seen (the others carry the experimenter's bearing, range 0)."""
    x = np.array([px, py, theta, turret, pan, tilt])
    obs = _observation(x)
    vis, rng_ = obs.visible.copy(), obs.range.copy()
    vis[list(hidden)] = False
    rng_[list(hidden)] = 0.0
    obs = LabelledObservation(obs.bearing, rng_, obs.elevation, vis)
    est = resect_state(MODEL, obs, x[[TURRET, PAN]])
    np.testing.assert_allclose(est[[PX, PY, TURRET, PAN, TILT]], x[[PX, PY, TURRET, PAN, TILT]],
                               atol=1e-8)
    assert abs(wrap_angle(est[THETA] - theta)) < 1e-8


def test_resection_needs_a_ranged_cup() -> None:
    obs = _observation(SCENE.start_state())
    none = LabelledObservation(obs.bearing, np.zeros(3), obs.elevation, np.zeros(3, dtype=bool))
    with pytest.raises(ValueError, match="at least 1 cup"):
        resect_state(MODEL, none, [0.0, 0.0])
    with pytest.raises(ValueError, match="at least 1 cup"):
        make(3).reset(none, [0.0, 0.0], 0)
    with pytest.raises(TypeError, match="observation"):
        resect_state(MODEL, obs.bearing, [0.0, 0.0])


def test_factory_makes_conforming_trackers() -> None:
    for n in (1, 2, 3):
        tr = make(n)
        assert isinstance(tr, MentalTracker) and isinstance(tr, MPCTracker)
        assert tr.abilities == stage(n) and tr.name == "mpc"


@pytest.mark.parametrize("n", [1, 2])
def test_without_efference_copy_beliefs_move_only_with_the_gaze(n: int) -> None:
    """No copy: the base is believed still, so every bearing shifts by u_v dt exactly."""
    tr = make(n)
    x = SCENE.start_state()
    x[PAN] += 0.2  # the target off-centre: the MPC turns the gaze
    state = tr.reset(_observation(x), x[[TURRET, PAN]], TARGET)
    belief = MODEL.bearing(x)
    for _ in range(5):
        out = tr.step(state, None, None)
        assert isinstance(out, TrackerStep) and out.ok
        assert out.gaze_rate == pytest.approx(float(np.sum(out.joint_rates)), abs=1e-15)
        np.testing.assert_allclose(out.belief, wrap_angle(belief + out.gaze_rate * DT), atol=1e-12)
        if n == 1:
            assert out.joint_rates[0] == 0.0
        belief, state = out.belief, out.state
    assert abs(belief[TARGET]) < abs(0.2)


def test_step_is_pure_and_the_state_immutable() -> None:
    tr = make(3)
    x = SCENE.start_state()
    state = tr.reset(_observation(x), x[[TURRET, PAN]], TARGET)
    u_m = np.array([0.3, 0.2])
    a = tr.step(state, u_m, None)
    b = tr.step(state, u_m, None)
    assert np.array_equal(a.belief, b.belief) and np.array_equal(a.joint_rates, b.joint_rates)
    with pytest.raises(ValueError):
        state.x_hat[0] = 1.0
    with pytest.raises(AttributeError):
        state.target = 1  # type: ignore[misc]


def test_observation_corrects_the_estimate() -> None:
    """A noise-free frame replaces a wrong base estimate by the true pose before planning."""
    tr = make(2)
    x = _state(0.1, pan=0.05, location=6)
    wrong = x.copy()
    wrong[[PX, PY, THETA]] += [0.03, -0.02, 0.04]
    state = MPCTrackerState(wrong, TARGET)
    out = tr.step(state, None, _observation(x))
    assert out.info["n_visible"] == 3 and out.info["n_used"] == 3
    truth = MODEL.f(x, _inputs(np.zeros(2), out.joint_rates))
    np.testing.assert_allclose(out.info["x_hat"], truth, atol=1e-9)
    # identities swapped by bearing-only association (A and B exchanged): still the truth
    obs = _observation(x)
    swap = np.array([1, 0, 2])
    swapped = LabelledObservation(obs.bearing[swap], obs.range[swap], obs.elevation[swap],
                                  obs.visible)
    out_s = tr.step(state, None, swapped)
    np.testing.assert_allclose(out_s.info["x_hat"], truth, atol=1e-9)
    # one cup seen: only the heading is corrected, so that cup's bearing matches
    one = LabelledObservation(obs.bearing, obs.range, obs.elevation, np.array([False, True, False]))
    out1 = tr.step(state, None, one)
    assert out1.info["n_used"] == 1
    fixed = wrong.copy()
    fixed[THETA] += wrap_angle(obs.bearing[1] - MODEL.bearing(wrong)[1])
    assert MODEL.bearing(fixed)[1] == pytest.approx(obs.bearing[1], abs=1e-12)
    np.testing.assert_allclose(
        out1.info["x_hat"], MODEL.f(fixed, _inputs(np.zeros(2), out1.joint_rates)), atol=1e-12
    )
    # a frame beyond the gates, or observations switched off, leave the estimate alone
    far = wrong.copy()
    far[THETA] += 0.5
    for tracker, st_ in ((tr, MPCTrackerState(far, TARGET)),
                         (MPCTracker(tr.controller, tr.abilities, use_observations=False), state)):
        out2 = tracker.step(st_, None, _observation(x))
        np.testing.assert_allclose(
            out2.info["x_hat"], MODEL.f(st_.x_hat, _inputs(np.zeros(2), out2.joint_rates)),
            atol=1e-12,
        )


def test_match_cups_recovers_a_permutation_and_respects_the_gates() -> None:
    pb, pr = np.array([0.0, 0.01, 0.3]), np.array([1.7, 1.2, 1.6])  # two cups lined up
    det_b, det_r = np.array([0.3, 0.005, 0.012]), np.array([1.61, 1.21, 1.69])
    np.testing.assert_array_equal(match_cups(det_b, det_r, pb, pr, 0.05, 0.1), [2, 1, 0])
    # bearing alone would pair detection 2 with slot 1; its range forbids it
    np.testing.assert_array_equal(match_cups(det_b[2:], det_r[2:], pb, pr, 0.05, 0.1), [0])
    np.testing.assert_array_equal(match_cups(np.array([1.0]), np.array([1.2]), pb, pr, 0.05, 0.1),
                                  [-1])
    assert match_cups(np.zeros(0), np.zeros(0), pb, pr, 0.05, 0.1).shape == (0,)


def test_tracker_bad_arguments() -> None:
    tr = make(3)
    x = SCENE.start_state()
    state = tr.reset(_observation(x), x[[TURRET, PAN]], TARGET)
    with pytest.raises(TypeError, match="state"):
        tr.step("state", None, None)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="efference_copy"):
        tr.step(state, np.array([1.0, np.nan]), None)
    with pytest.raises(TypeError, match="observation"):
        tr.step(state, None, np.zeros(3))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="target"):
        tr.reset(_observation(x), x[[TURRET, PAN]], 3)
    with pytest.raises(TypeError, match="abilities"):
        MPCTracker(tr.controller, "stage3")  # type: ignore[arg-type]


# ------------------------------------------------------- the three-cups trips
@pytest.mark.parametrize("n", [1, 2])
def test_without_efference_copy_choices_are_egocentric(n: int) -> None:
    for seed in (0, 1):
        res = mental_tracking_trip(make(n), SCENE, np.random.default_rng(seed))
        assert res.ok.all()
        np.testing.assert_array_equal(res.chosen, SCENE.egocentric_prediction)


def test_with_efference_copy_target_tracked_within_one_degree_and_chosen() -> None:
    """Stage 3, known self-motion (exact odometry), no vision: the must-show."""
    for seed in range(3):
        res = mental_tracking_trip(make(3), SCENE, np.random.default_rng(seed),
                                   odometry=Odometry(0.0, 0.0))
        assert res.ok.all()
        b = MODEL.bearing(res.states)[:, TARGET]
        assert np.abs(b).max() < math.radians(1.0)
        assert np.mean(res.chosen == TARGET) >= 0.95
        # limits: rates within bounds and no joint ever reaches a stop
        rates = np.diff(res.states[:, [TURRET, PAN]], axis=0) / DT
        assert np.all(np.abs(rates) <= RATE_MAX + 1e-9)
        assert np.all((res.states[:, PAN] > PAN_LO) & (res.states[:, PAN] < PAN_HI))


def test_with_noisy_odometry_the_choice_is_still_allocentric() -> None:
    res = mental_tracking_trip(make(3), SCENE, np.random.default_rng(0))
    assert res.ok.all() and np.mean(res.chosen == TARGET) >= 0.95
    # noise-free everything: only the controller's own transient remains
    cam = Camera(MODEL, SCENE.cup_radius, bearing_noise=0.0, range_noise=0.0, elevation_noise=0.0)
    exact = mental_tracking_trip(make(3), SCENE, np.random.default_rng(0), camera=cam,
                                 odometry=Odometry(0.0, 0.0))
    assert np.abs(MODEL.bearing(exact.states)[:, TARGET]).max() < math.radians(0.1)
    assert np.all(exact.chosen[~SCENE.occluded()] == TARGET)


def test_trip_is_deterministic() -> None:
    a = mental_tracking_trip(make(3), SCENE, np.random.default_rng(5))
    b = mental_tracking_trip(make(3), SCENE, np.random.default_rng(5))
    assert np.array_equal(a.states, b.states) and np.array_equal(a.beliefs, b.beliefs)


def test_vision_keeps_the_target_in_view_without_efference_copy() -> None:
    """Stage 2 with the camera on: observations correct the estimate every step."""
    res = mental_tracking_trip(make(2), SCENE, np.random.default_rng(0), vision=True)
    assert res.ok.all()
    b = MODEL.bearing(res.states)[:, TARGET]
    assert np.abs(b).max() < math.radians(5.0)
    assert np.mean(res.chosen == TARGET) >= 0.95


# ===================================================================== comparisons
class _AnalyticForward:
    """Exact stand-in: knows the states, uses its inputs u_m and u_v like a network."""

    def __init__(self, states: np.ndarray, abilities, offset: np.ndarray | None = None) -> None:  # noqa: ANN001
        self.states, self.abilities = states, abilities
        self.offset = np.zeros(3) if offset is None else offset

    def predict_bearings(self, y_prev, u_m, u_v):  # noqa: ANN001, ANN201
        np.testing.assert_allclose(y_prev, MODEL.bearing(self.states), atol=0)
        u = np.zeros((len(u_v), 5))
        u[:, :2] = u_m
        u[:, 2:4] = self.abilities.joint_rates(u_v)
        return MODEL.bearing(MODEL.f(self.states, u)) + self.offset


class _MPCInverse:
    """Exact stand-in: returns the MPC's own gaze rates on the states it was built for."""

    def __init__(self, ctrl: GazeMPC, states: np.ndarray, body: bool, scale: float = 1.0) -> None:
        self.ctrl, self.states, self.body, self.scale = ctrl, states, body, scale

    def command(self, y_prev, u_m):  # noqa: ANN001, ANN201
        out = [
            self.ctrl.command(x, TARGET, u if np.any(u) else None, body_rotation=self.body)
            for x, u in zip(self.states, u_m, strict=True)
        ]
        return self.scale * np.array([sol.gaze_rate for sol in out])


def _sample_states(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    xs = np.stack([_state(rng.uniform(-0.3, 0.3), pan=rng.uniform(-0.5, 0.5),
                          location=int(rng.integers(20))) for _ in range(n)])
    u_m = np.stack([rng.uniform(0.0, 0.4, n), rng.uniform(-0.5, 0.5, n)], axis=-1)
    u_v = rng.uniform(-1.0, 1.0, n)
    return xs, u_m, u_v


def test_compare_forward_with_an_exact_stand_in() -> None:
    xs, u_m, u_v = _sample_states(12, 3)
    ab = stage(3)
    res = compare_forward(_AnalyticForward(xs, ab), MODEL, xs, u_m, u_v, ab)
    assert res.rmse_total < 1e-15 and np.all(res.max_abs < 1e-15)
    off = np.array([0.0, 0.01, -0.02])
    res = compare_forward(_AnalyticForward(xs, ab, off), MODEL, xs, u_m, u_v, ab)
    np.testing.assert_allclose(res.rmse, np.abs(off), atol=1e-12)
    np.testing.assert_allclose(res.max_abs, np.abs(off), atol=1e-12)
    assert res.rmse_total == pytest.approx(math.sqrt(np.mean(off**2)), abs=1e-12)
    assert res.learned.shape == res.analytic.shape == res.error.shape == (12, 3)


def test_compare_forward_without_efference_copy_shows_what_cannot_be_known() -> None:
    xs, u_m, u_v = _sample_states(8, 4)
    ab = stage(2)
    res = compare_forward(_AnalyticForward(xs, ab), MODEL, xs, u_m, u_v, ab)
    u_blind = np.zeros((8, 5))
    u_blind[:, 2:4] = ab.joint_rates(u_v)
    u_true = u_blind.copy()
    u_true[:, :2] = u_m
    expected = wrap_angle(MODEL.bearing(MODEL.f(xs, u_blind)) - MODEL.bearing(MODEL.f(xs, u_true)))
    np.testing.assert_allclose(res.error, expected, atol=1e-12)
    # with zero locomotion there is nothing to miss
    res0 = compare_forward(_AnalyticForward(xs, ab), MODEL, xs, np.zeros((8, 2)), u_v, ab)
    assert res0.rmse_total < 1e-15


@pytest.mark.parametrize("n", [1, 2, 3])
def test_compare_inverse_with_the_mpc_as_stand_in(n: int) -> None:
    xs, u_m, _ = _sample_states(6, 5)
    ab = stage(n)
    ctrl = GazeMPC(MODEL, horizon=10)
    res = compare_inverse(_MPCInverse(ctrl, xs, ab.body_rotation), ctrl, xs, u_m, TARGET, ab)
    assert res.mpc_ok.all()
    assert res.rmse < 1e-12 and res.max_abs < 1e-12
    # the bearing depends only on the gaze rate, not on its split: the same outcome
    # wherever the synergy can realise the MPC's gaze rate without saturating
    share = ab.body_share if ab.body_rotation else 0.0
    limit = min(RATE_MAX[0] / share if share else math.inf, RATE_MAX[1] / (1.0 - share))
    fits = np.abs(res.mpc) <= limit
    assert fits.sum() >= 3
    np.testing.assert_allclose(res.learned_bearing[fits], res.mpc_bearing[fits], atol=1e-12)
    half = compare_inverse(_MPCInverse(ctrl, xs, ab.body_rotation, 0.5), ctrl, xs, u_m, TARGET, ab)
    np.testing.assert_allclose(half.error, -0.5 * half.mpc, atol=1e-12)


def test_compare_bad_arguments() -> None:
    xs, u_m, u_v = _sample_states(4, 6)
    ab = stage(3)
    ctrl = GazeMPC(MODEL, horizon=5)

    class Short:
        def predict_bearings(self, y_prev, u_m, u_v):  # noqa: ANN001, ANN201
            return y_prev[:, :2]

        def command(self, y_prev, u_m):  # noqa: ANN001, ANN201
            return np.zeros(len(y_prev) + 1)

    with pytest.raises(TypeError, match="forward"):
        compare_forward(object(), MODEL, xs, u_m, u_v, ab)
    with pytest.raises(ValueError, match="predict_bearings"):
        compare_forward(Short(), MODEL, xs, u_m, u_v, ab)
    with pytest.raises(ValueError, match="locomotion"):
        compare_forward(Short(), MODEL, xs, u_m[:3], u_v, ab)
    with pytest.raises(ValueError, match="command"):
        compare_inverse(Short(), ctrl, xs, u_m, TARGET, ab)
    with pytest.raises(TypeError, match="controller"):
        compare_inverse(Short(), MODEL, xs, u_m, TARGET, ab)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="target"):
        compare_inverse(Short(), ctrl, xs, u_m, 5, ab)
