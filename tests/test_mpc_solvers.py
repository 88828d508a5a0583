"""Oracle tests of the MPC's solvers: ours against CasADi's, the KKT conditions by hand.

The library's own QP solver (dense Goldfarb--Idnani on the condensed QP) is
checked against three outside references: CasADi's ``daqp`` on the QP that
CasADi builds symbolically from the robot's own CasADi functions (random
states, active rate and joint limits, infeasible states, warm starts), the
Karush--Kuhn--Tucker conditions of a QP assembled here by hand from the NumPy
model, and every other CasADi plugin of the build. The must-show of the issue
-- osqp and qpOASES give daqp's first command to 1e-6 on the benchmark's closed
loop -- runs the benchmark's own loop.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mentaltrack.controllers import (
    CASADI_QP_SOLVERS,
    MPC_STATUSES,
    OWN_QP_SOLVER,
    GazeMPC,
)
from mentaltrack.controllers import mpc as mpc_module
from mentaltrack.dynamics import PAN, THETA, TURRET, RobotModel, stage, wrap_angle
from mentaltrack.tasks import ThreeCupsScene, mental_tracking_trip
from mentaltrack.trackers import MPCTracker

SCENE = ThreeCupsScene()
MODEL = SCENE.robot_model()
PARAMS = MODEL.params
DT = PARAMS.dt
TARGET = SCENE.target
#: The same robot with turret stops, so that both joints' angle limits can bind.
STOPS = RobotModel(PARAMS.replace(turret_limits=(-2.0, 2.5)), SCENE.cups, MODEL.landmark_height)
MODELS = {"nomad": MODEL, "turret_stops": STOPS}
BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_mpc.py"


def _bench_module():  # noqa: ANN202
    """``benchmarks/bench_mpc.py`` as a module (registered, for its dataclasses)."""
    if "bench_mpc" not in sys.modules:
        spec = importlib.util.spec_from_file_location("bench_mpc", BENCH)
        module = importlib.util.module_from_spec(spec)
        sys.modules["bench_mpc"] = module
        spec.loader.exec_module(module)
    return sys.modules["bench_mpc"]


def _state(
    location: int, dtheta: float, pan: float, turret: float | None = None
) -> np.ndarray:
    """The rest state at a location, turned by ``dtheta``, with the given joint angles."""
    x = SCENE.rest_state(location)
    x[THETA] += dtheta
    x[PAN] = pan
    if turret is not None:
        x[TURRET] = turret
    return x


def _assert_same_solution(a, b, *, multipliers: bool) -> None:  # noqa: ANN001
    assert a.status == b.status, (a.status, a.solver_status, b.status, b.solver_status)
    if not a.ok:
        return
    np.testing.assert_allclose(a.plan, b.plan, atol=1e-9, rtol=0)
    assert np.abs(wrap_angle(a.predicted_bearing - b.predicted_bearing)).max() < 1e-9
    assert a.cost == pytest.approx(b.cost, rel=1e-9, abs=1e-12)
    if multipliers:
        for name in ("lam_x", "lam_a"):
            ma, mb = getattr(a.warm, name), getattr(b.warm, name)
            np.testing.assert_allclose(ma, mb, atol=1e-6 * (1.0 + np.abs(mb).max()), rtol=0)


# ------------------------------------------------------- ours against CasADi daqp
@settings(max_examples=200)
@given(
    model=st.sampled_from(sorted(MODELS)),
    location=st.integers(0, SCENE.n_locations - 1),
    dtheta=st.floats(-3.1, 3.1),
    turret=st.floats(-2.2, 2.7),
    pan=st.floats(-2.1, 2.1),
    v=st.floats(0.0, 0.6),
    omega=st.floats(-1.2, 1.2),
    target=st.integers(0, 2),
    body=st.booleans(),
    horizon=st.sampled_from([1, 4, 20]),
)
def test_goldfarb_idnani_equals_casadi_daqp(
    model: str, location: int, dtheta: float, turret: float, pan: float, v: float,
    omega: float, target: int, body: bool, horizon: int,
) -> None:
    """Same status, plan, bearings, cost and multipliers, cold and then warm-started.

    The states reach every case: the target anywhere (rates saturating), the pan
    and turret near or beyond their stops (angle limits binding, or no plan
    feasible), locomotion beyond its limits (clipped alike).
    """
    robot = MODELS[model]
    ours = GazeMPC(robot, horizon=horizon)
    ref = GazeMPC(robot, horizon=horizon, qp_solver="daqp")
    x = _state(location, dtheta, pan, turret)
    u_m = np.array([v, omega])
    # turret stops with a fixed turret: the split of the multipliers is not unique
    unique = body or model == "nomad"
    a = ours.command(x, target, u_m, body_rotation=body)
    b = ref.command(x, target, u_m, body_rotation=body)
    _assert_same_solution(a, b, multipliers=unique)
    if not a.ok:
        return
    x1 = robot.f(x, np.array([v, omega, *a.joint_rates, 0.0]))
    a1 = ours.command(x1, target, u_m, body_rotation=body, warm=a.warm)
    b1 = ref.command(x1, target, u_m, body_rotation=body, warm=b.warm)
    _assert_same_solution(a1, b1, multipliers=unique)
    # a warm start changes the work, not the answer -- unless the target is near
    # +-pi, where the bearing is unwrapped along the warm plan: a turn under way
    # goes on round the same way, where a cold start takes the shorter way
    cold = ours.command(x1, target, u_m, body_rotation=body)
    if max(np.abs(a1.predicted_bearing).max(), np.abs(cold.predicted_bearing).max()) < 3.0:
        np.testing.assert_allclose(a1.plan, cold.plan, atol=1e-12, rtol=0)


def test_the_random_states_reach_active_and_infeasible_limits() -> None:
    """The cases the property test claims to cover do occur (by the same strategies)."""
    rng = np.random.default_rng(0)
    seen = {"rate": 0, "pan": 0, "infeasible": 0, "free": 0}
    ctrl = GazeMPC(MODEL)
    for _ in range(200):
        x = _state(int(rng.integers(20)), rng.uniform(-3.1, 3.1), rng.uniform(-2.1, 2.1))
        sol = ctrl.command(x, TARGET, np.array([0.3, 0.2]))
        if sol.status == "infeasible":
            seen["infeasible"] += 1
        elif np.any(sol.warm.lam_a != 0.0):
            seen["pan"] += 1
        elif np.any(sol.warm.lam_x != 0.0):
            seen["rate"] += 1
        else:
            seen["free"] += 1
    assert min(seen.values()) >= 5, seen


# --------------------------------------------------------- the KKT conditions by hand
def _qp_by_hand(ctrl: GazeMPC, x: np.ndarray, u_m: np.ndarray, body: bool):  # noqa: ANN202
    """Residuals ``A w + c`` of the cost and the pan rows, from the NumPy model alone."""
    H = ctrl.horizon
    inputs = np.zeros((H, 5))
    inputs[:, :2] = u_m
    _, ys = MODEL.simulate(x, inputs)  # the head still: the bearing along the base's path
    b0 = ys[1:, TARGET]
    L = DT * np.tril(np.ones((H, H)))
    gaze = np.zeros((H, 2 * H))
    gaze[:, 0::2] = gaze[:, 1::2] = L
    pan = np.zeros((H, 2 * H))
    pan[:, 1::2] = L
    qc = ctrl.pan_centering_weight if body else 0.0
    A = np.vstack([math.sqrt(ctrl.bearing_weight) * gaze, math.sqrt(qc) * pan,
                   math.sqrt(ctrl.turret_rate_weight) * np.eye(2 * H)[0::2],
                   math.sqrt(ctrl.pan_rate_weight) * np.eye(2 * H)[1::2]])
    c = np.concatenate([math.sqrt(ctrl.bearing_weight) * b0,
                        math.sqrt(qc) * np.full(H, x[PAN]), np.zeros(2 * H)])
    return A, c, pan


@settings(max_examples=40)
@given(
    location=st.integers(0, SCENE.n_locations - 1),
    dtheta=st.floats(-2.0, 2.0),
    pan=st.floats(-1.7, 1.7),
    v=st.floats(0.0, 0.5),
    omega=st.floats(-1.0, 1.0),
    body=st.booleans(),
)
def test_the_answer_satisfies_the_kkt_conditions_of_the_qp_built_by_hand(
    location: int, dtheta: float, pan: float, v: float, omega: float, body: bool
) -> None:
    """Stationarity, feasibility, complementarity and the multipliers' signs (CasADi's)."""
    ctrl = GazeMPC(MODEL, horizon=12)
    x = _state(location, dtheta, pan)
    u_m = np.array([v, omega])
    sol = ctrl.command(x, TARGET, u_m, body_rotation=body)
    assert sol.ok, sol.status
    A, c, P = _qp_by_hand(ctrl, x, u_m, body)
    w, lam_x, lam_a = sol.plan.ravel(), sol.lam_x, sol.lam_a
    gradient = 2.0 * A.T @ (A @ w + c)
    np.testing.assert_allclose(gradient + lam_x + P.T @ lam_a, 0.0, atol=1e-9)
    ub = np.tile([PARAMS.turret_rate_max if body else 0.0, PARAMS.pan_rate_max], 12)
    pan_path = x[PAN] + P @ w
    lo, hi = PARAMS.pan_limits
    assert np.all(np.abs(w) <= ub + 1e-12)
    assert np.all((pan_path >= lo - 1e-12) & (pan_path <= hi + 1e-12))
    # a multiplier is nonzero only at its limit, positive at the upper, negative at the lower
    free_rates = np.abs(w) < ub - 1e-9
    assert np.all(lam_x[free_rates] == 0.0)
    assert np.all(np.abs(w[lam_x > 0.0] - ub[lam_x > 0.0]) < 1e-9)
    assert np.all(np.abs(w[lam_x < 0.0] + ub[lam_x < 0.0]) < 1e-9)
    assert np.all(lam_a[(pan_path > lo + 1e-9) & (pan_path < hi - 1e-9)] == 0.0)
    assert np.all(np.abs(pan_path[lam_a > 0.0] - hi) < 1e-9)
    assert np.all(np.abs(pan_path[lam_a < 0.0] - lo) < 1e-9)
    # the warm start carries them, shifted by one step
    np.testing.assert_array_equal(sol.warm.lam_x[:-2], lam_x[2:])
    np.testing.assert_array_equal(sol.warm.lam_a[:-1], lam_a[1:])


# ------------------------------------------------------------ every CasADi solver
ALL_CASADI = [{"qp_solver": q} for q in CASADI_QP_SOLVERS] + [
    {"method": "sqpmethod"}, {"method": "ipopt"},
    {"method": "sqpmethod", "solver_options": {"qpsol": "daqp"}},
]


def _ids(kw: dict) -> str:
    return "-".join(str(v) if not isinstance(v, dict) else "qpsol_" + v["qpsol"]
                    for v in kw.values())


@pytest.mark.parametrize("kwargs", ALL_CASADI, ids=_ids)
def test_every_casadi_solver_gives_our_answer(kwargs: dict) -> None:
    """Free, rate-saturated and pan-limited problems, stage 1 and stage 3, to 1e-6."""
    cases = [  # (location, dtheta, pan, body)
        (3, 0.05, 0.1, True), (7, 1.2, 0.0, True), (11, -0.8, 1.6, True),
        (0, 0.4, 1.65, False), (15, -2.5, -1.7, False),
    ]
    ours, theirs = GazeMPC(MODEL, horizon=15), GazeMPC(MODEL, horizon=15, **kwargs)
    u_m = np.array([0.3, 0.2])
    for location, dtheta, pan, body in cases:
        x = _state(location, dtheta, pan, turret=0.0)
        a = ours.command(x, TARGET, u_m, body_rotation=body)
        b = theirs.command(x, TARGET, u_m, body_rotation=body)
        if kwargs == {"qp_solver": "qrqp"} and (location, body) == (15, False):
            # every variable at a bound or stop (30 active limits, 30 rates): qrqp's
            # sparse QR gives up where the dual active-set methods do not
            assert b.status == "failed" and "search direction" in b.solver_status
            continue
        assert a.ok and b.ok, (b.status, b.solver_status)
        np.testing.assert_allclose(b.plan, a.plan, atol=1e-6, rtol=0)


def test_osqp_and_qpoases_give_daqps_first_command_on_the_benchmark_loop() -> None:
    """The must-show: the benchmark's closed loop (H = 20, 300 steps), driven by daqp.

    Ours and Ipopt are held to the same 1e-6 on the same loop (the speed target's
    agreement condition).
    """
    bench = _bench_module()
    solvers = {
        "daqp": {"qp_solver": "daqp"},
        "osqp": {"qp_solver": "osqp"},
        "qpoases": {"qp_solver": "qpoases"},
        "ours": {},
        "ipopt": {"method": "ipopt"},
    }
    res = bench.closed_loop(20, 300, solvers)
    daqp = np.asarray(res["daqp"].first)
    assert daqp.shape == (300, 2) and np.abs(daqp).max() > 0.1  # the loop does turn the head
    for name, r in res.items():
        assert r.failures == 0 and r.limits_kept, name
        gap = np.abs(np.asarray(r.first) - daqp).max()
        assert gap < 1e-6, (name, gap)


# ----------------------------------------------------------------------- statuses
@pytest.mark.parametrize("kwargs", [{}] + ALL_CASADI[:-1], ids=lambda kw: _ids(kw) or "ours")
def test_every_solver_reports_an_infeasible_state_in_the_one_vocabulary(kwargs: dict) -> None:
    x = _state(0, 0.0, 2.0)  # the pan beyond its stop by more than a step can mend
    sol = GazeMPC(MODEL, **kwargs).command(x, TARGET, None, body_rotation=False)
    assert not sol.ok and sol.status in MPC_STATUSES and sol.status != "solved"
    assert isinstance(sol.solver_status, str) and sol.solver_status
    assert sol.joint_rates[1] == pytest.approx(-PARAMS.pan_rate_max)
    assert np.all(sol.lam_x == 0.0) and np.all(sol.lam_a == 0.0)
    # the solvers that can prove infeasibility say so
    plugin = kwargs.get("qp_solver", kwargs.get("method", OWN_QP_SOLVER))
    if plugin in (OWN_QP_SOLVER, "daqp", "osqp", "qpoases", "proxqp", "highs", "ipopt"):
        assert sol.status == "infeasible", sol.solver_status


@pytest.mark.parametrize(
    "kwargs",
    [{"max_iter": 0}, {"qp_solver": "daqp", "max_iter": 0}, {"qp_solver": "qpoases", "max_iter": 0},
     {"qp_solver": "osqp", "max_iter": 1}, {"qp_solver": "hpipm", "max_iter": 1},
     {"qp_solver": "proxqp", "max_iter": 0}, {"method": "ipopt", "max_iter": 0},
     {"qp_solver": "osqp", "solver_options": {"osqp": {"max_iter": 1}}}],
    ids=lambda kw: "-".join(f"{k}={v}" for k, v in kw.items()),
)
def test_an_iteration_limit_is_reported_as_such(kwargs: dict) -> None:
    """``max_iter`` and a plugin option passed through reach the solver and name the failure."""
    x = _state(2, 1.0, 0.0)  # far off: the rates saturate
    sol = GazeMPC(MODEL, **kwargs).command(x, TARGET, np.array([0.3, 0.2]))
    assert sol.status == "iteration_limit", sol.solver_status
    assert not sol.ok and np.isfinite(sol.joint_rates).all()


def test_solver_options_are_merged_over_the_defaults_key_by_key() -> None:
    base = {"error_on_fail": False, "osqp": {"verbose": False, "eps_abs": 1e-12}}
    merged = mpc_module._merge(base, {"osqp": {"eps_abs": 1e-9, "max_iter": 5}, "x": [1]})
    assert merged == {"error_on_fail": False, "x": [1],
                      "osqp": {"verbose": False, "eps_abs": 1e-9, "max_iter": 5}}
    assert base["osqp"] == {"verbose": False, "eps_abs": 1e-12}  # not modified
    # and they reach the plugin: a looser OSQP is measurably less exact, not silent
    x = _state(4, 0.0, 0.05)  # no limit binds
    exact = GazeMPC(MODEL, qp_solver="daqp").command(x, TARGET, None)
    loose = GazeMPC(MODEL, qp_solver="osqp",
                    solver_options={"osqp": {"eps_abs": 1e-3, "eps_rel": 1e-3}}).command(
        x, TARGET, None)
    tight = GazeMPC(MODEL, qp_solver="osqp").command(x, TARGET, None)
    assert loose.ok and tight.ok
    assert np.abs(tight.plan - exact.plan).max() < 1e-7 < np.abs(loose.plan - exact.plan).max()


# ------------------------------------------------------------------- the tracker
def test_the_tracker_uses_our_solver_and_gives_daqps_trip() -> None:
    tracker = MPCTracker(GazeMPC(MODEL), stage(3))
    assert tracker.controller.qp_solver == OWN_QP_SOLVER
    reference = MPCTracker(GazeMPC(MODEL, qp_solver="daqp"), stage(3))
    a = mental_tracking_trip(tracker, SCENE, np.random.default_rng(3))
    b = mental_tracking_trip(reference, SCENE, np.random.default_rng(3))
    np.testing.assert_array_equal(a.chosen, b.chosen)
    np.testing.assert_allclose(a.states, b.states, atol=1e-9, rtol=0)
    assert a.ok.all() and b.ok.all()
