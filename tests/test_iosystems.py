"""python-control closed loops: the robot with a mental tracker, against the library's own trip.

- ``control.interconnect`` of ``RobotModel.to_iosystem()`` with
  ``GazeServo.to_iosystem()`` (the servo tracker's belief as state) or
  ``LearnedTracker.to_iosystem()`` gives, through ``input_output_response``,
  exactly the robot states of ``mental_tracking_trip`` on the same seed (the
  trip's odometry noise is drawn again from the same stream and fed in as the
  executed locomotion);
- ``params`` are honoured (the same response as systems built from the changed
  ``RobotParams``) or refused with ``ValueError`` (an unknown name, a new
  ``dt``), never ignored.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from mentaltrack.dynamics import RobotParams, stage
from mentaltrack.sensors import Camera, Odometry
from mentaltrack.tasks import ThreeCupsScene, mental_tracking_trip
from mentaltrack.trackers import LearnedTracker, ServoTracker

control = pytest.importorskip("control")

SCENE = ThreeCupsScene()
STEPS = 10  # steps per location: a short trip (200 steps), the whole circle


def _learned_pairs() -> dict:
    """The conformance suite's trained pairs (tests/_factory_learned.py, trained once)."""
    path = Path(__file__).with_name("_factory_learned.py")
    spec = importlib.util.spec_from_file_location("mentaltrack_factory_learned_io", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.trained_pairs()


def _trip_inputs(tracker, seed: int, params: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    """The trip's exogenous inputs, drawn as ``mental_tracking_trip`` draws them.

    Returns the time points and ``U`` (rows: v, omega executed; efference v, omega; tilt rate).
    """
    model = SCENE.robot_model(params)
    camera, odometry = Camera(model, SCENE.cup_radius), Odometry()
    rng = np.random.default_rng(seed)
    camera.observe(SCENE.start_state(), rng)  # the first frame's noise comes first
    locomotion = SCENE.circle_locomotion(STEPS, model.dt, params)
    rows = []
    for u_m in locomotion:
        move = odometry.move(u_m, tracker.abilities.self_locomotion, rng)
        rows.append(np.r_[move.executed, u_m, 0.0])
    U = np.vstack(rows + [np.zeros(5)]).T  # the last input acts after the last state
    return np.arange(U.shape[1]) * model.dt, U


def _first_state(tracker, seed: int, params: RobotParams):
    """The tracker's state at reset on the trip's first frame."""
    from mentaltrack.dynamics import PAN, TURRET
    from mentaltrack.sensors import label_initial

    model = SCENE.robot_model(params)
    x0 = SCENE.start_state()
    obs = label_initial(Camera(model, SCENE.cup_radius).observe(x0, np.random.default_rng(seed)),
                        model.bearing(x0))
    return x0, tracker.reset(obs, x0[[TURRET, PAN]], SCENE.target)


def _closed_loop(robot_sys, tracker_sys):
    name = tracker_sys.name
    return control.interconnect(
        [robot_sys, tracker_sys],
        inplist=["robot.v", "robot.omega", f"{name}.efference_v", f"{name}.efference_omega",
                 "robot.tilt_rate"],
        outlist=[f"robot.{y}" for y in robot_sys.output_labels]
        + [f"{name}.turret_rate", f"{name}.pan_rate"],
        name="closed_loop",
    )


def _servo_system(tracker: ServoTracker, params: RobotParams):
    return tracker.servo.to_iosystem(tracker.abilities, params, n_cups=3, target=SCENE.target)


@pytest.mark.parametrize("number", [1, 2, 3])
def test_servo_closed_loop_is_the_trip(number):
    params = RobotParams()
    tracker = ServoTracker(stage(number))
    seed = 10 + number
    trip = mental_tracking_trip(tracker, SCENE, np.random.default_rng(seed),
                                steps_per_location=STEPS)
    x0, s0 = _first_state(tracker, seed, params)
    T, U = _trip_inputs(tracker, seed, params)
    loop = _closed_loop(SCENE.robot_model(params).to_iosystem(), _servo_system(tracker, params))
    X0 = np.r_[x0, s0.bearing, s0.range, s0.joints]
    resp = control.input_output_response(loop, T, U, X0)
    assert np.array_equal(resp.states[:6].T, trip.states)
    assert np.array_equal(resp.outputs[-2:, :-1].sum(axis=0), trip.gaze_rates)
    # the believed bearings are the tracker's beliefs (the servo's first m states)
    assert np.array_equal(resp.states[6:9, 1:].T, trip.beliefs[1:])


@pytest.mark.parametrize("number", [1, 3])
def test_learned_closed_loop_is_the_trip(number):
    params = RobotParams()
    tracker = LearnedTracker(_learned_pairs()[number])
    seed = 20 + number
    trip = mental_tracking_trip(tracker, SCENE, np.random.default_rng(seed),
                                steps_per_location=STEPS)
    x0, s0 = _first_state(tracker, seed, params)
    T, U = _trip_inputs(tracker, seed, params)
    loop = _closed_loop(SCENE.robot_model(params).to_iosystem(),
                        tracker.to_iosystem(target=SCENE.target))
    resp = control.input_output_response(loop, T, U, np.r_[x0, s0.belief])
    assert np.array_equal(resp.states[:6].T, trip.states)
    assert np.array_equal(resp.states[6:, 1:].T, trip.beliefs[1:])
    if number == 3:  # the efference copy matters: without it the trip differs
        blind = resp.states[:6].T
        U0 = U.copy()
        U0[2:] = 0.0
        other = control.input_output_response(loop, T, U0, np.r_[x0, s0.belief]).states[:6].T
        assert not np.array_equal(other, blind)


def test_params_are_honoured_as_a_system_built_with_them():
    changed = RobotParams(turret_rate_max=0.02, pan_rate_max=0.03, v_max=0.49)
    diff = {"turret_rate_max": 0.02, "pan_rate_max": 0.03, "v_max": 0.49}
    tracker = LearnedTracker(_learned_pairs()[3])
    seed = 5
    x0, s0 = _first_state(tracker, seed, RobotParams())
    T, U = _trip_inputs(tracker, seed, RobotParams())
    X0 = np.r_[x0, s0.belief]
    default = _closed_loop(SCENE.robot_model().to_iosystem(), tracker.to_iosystem(target=0))
    built = _closed_loop(SCENE.robot_model(changed).to_iosystem(),
                         LearnedTracker(tracker.pair, params=changed).to_iosystem(target=0))
    want = control.input_output_response(built, T, U, X0)
    got = control.input_output_response(default, T, U, X0, params=diff)
    assert np.array_equal(got.states, want.states)
    plain = control.input_output_response(default, T, U, X0)
    assert not np.array_equal(plain.states, want.states)  # the change matters here
    # the servo's system too
    servo = ServoTracker(stage(2))
    xs0, ss0 = _first_state(servo, seed, RobotParams())
    Xs0 = np.r_[xs0, ss0.bearing, ss0.range, ss0.joints]
    a = control.input_output_response(
        _closed_loop(SCENE.robot_model().to_iosystem(), _servo_system(servo, RobotParams())),
        T, U, Xs0, params=diff)
    b = control.input_output_response(
        _closed_loop(SCENE.robot_model(changed).to_iosystem(),
                     servo.servo.to_iosystem(servo.abilities, changed, target=0)),
        T, U, Xs0)
    assert np.array_equal(a.states, b.states)


@pytest.mark.parametrize(
    "params, match",
    [({"vmax": 0.2}, r"must be RobotParams fields .*\['vmax'\]"),
     ({"gain": 0.3}, "gain"),
     ({"dt": 0.05}, r"params\['dt'\].*cannot change the step"),
     ({"v_max": -1.0}, "v_max must be > 0")],
)
def test_params_that_cannot_be_used_raise(params, match):
    model = SCENE.robot_model()
    robot = model.to_iosystem()
    T = np.arange(4) * model.dt
    U = np.zeros((5, 4))
    with pytest.raises(ValueError, match=match):
        control.input_output_response(robot, T, U, SCENE.start_state(), params=params)
    servo = ServoTracker(stage(3))
    loop = _closed_loop(robot, _servo_system(servo, RobotParams()))
    with pytest.raises(ValueError, match=match):
        control.input_output_response(loop, T, np.zeros((5, 4)), np.zeros(14), params=params)


def test_the_same_dt_is_accepted_and_bad_construction_refused():
    model = SCENE.robot_model()
    T = np.arange(3) * model.dt
    resp = control.input_output_response(model.to_iosystem(), T, np.zeros((5, 3)),
                                         SCENE.start_state(), params={"dt": model.dt})
    assert np.array_equal(resp.states[:, -1], SCENE.start_state())
    servo = ServoTracker(stage(1)).servo
    with pytest.raises(ValueError, match="params.dt"):
        servo.to_iosystem(stage(1), RobotParams(dt=0.2))
    with pytest.raises(TypeError, match="abilities"):
        servo.to_iosystem("stage 1")
    with pytest.raises(ValueError, match="target"):
        servo.to_iosystem(stage(1), n_cups=3, target=3)
    with pytest.raises(ValueError, match="target"):
        LearnedTracker(_learned_pairs()[1]).to_iosystem(target=3)
