"""The researchers' harness: what the test trip checks, and what a tracker builder is given.

- every step's ``TrackerStep`` is checked by the trip, with errors naming the
  tracker and the step (joint rates that do not sum to the gaze rate, a turret
  turning without body rotation, a belief of the wrong shape or in degrees);
- a tracker built for another ``dt`` than the trip's is refused at reset;
- angle parameters given in degrees by mistake are refused, naming the mistake;
  efference copies beyond the locomotion limits are refused;
- ``BuildContext`` carries the robot's ``dt`` and a generator of its own stream;
  ``step`` before ``reset`` says so; a spec given but not run is warned about.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace

import numpy as np
import pytest

from mentaltrack.dynamics import PAN, TURRET, Abilities, RobotParams, stage
from mentaltrack.sensors import Camera, Odometry
from mentaltrack.tasks import ExperimentConfig, ThreeCupsScene, TrackerSpec, mental_tracking_trip
from mentaltrack.tasks.config import run_seed
from mentaltrack.tasks.experiment import evaluate_run, run_experiment
from mentaltrack.tasks.protocol import check_tracker_step, tracker_dt
from mentaltrack.tasks.registry import resolve_specs
from mentaltrack.trackers import (
    EKFTracker,
    LearnedTracker,
    ServoTracker,
    TrackerStep,
    check_efference_limits,
)

SCENE = ThreeCupsScene()
STEPS = 10  # steps per location of the trips here


@dataclass(frozen=True)
class Scripted:
    """A tracker that centres nothing and returns what it is told to, from step ``at`` on.

    Before step ``at`` it returns a correct still-head step (belief = the first
    frame's bearings); from ``at`` on, the fields in ``bad`` replace those.
    """

    abilities: Abilities
    bad: tuple = ()
    at: int = 0
    name: str = "scripted"

    def reset(self, observation, joints, target):
        return (0, np.array(observation.bearing))

    def step(self, state, efference_copy, observation):
        n, belief = state
        out = TrackerStep(state=(n + 1, belief), gaze_rate=0.0, joint_rates=np.zeros(2),
                          belief=belief)
        return replace(out, **dict(self.bad)) if n >= self.at else out


def trip(tracker, **kw):
    return mental_tracking_trip(tracker, SCENE, np.random.default_rng(3),
                                steps_per_location=STEPS, **kw)


def refused(tracker, exc, *patterns):
    """Run a trip that must fail; every pattern must be in the message."""
    with pytest.raises(exc) as info:
        trip(tracker)
    text = str(info.value)
    for p in patterns:
        assert re.search(p, text), f"{p!r} not in {text!r}"
    return text


# ------------------------------------------------------- what a step returns
def test_the_correct_scripted_tracker_runs_and_is_egocentric():
    out = trip(Scripted(stage(1)))
    # the head stays still: the choice is the egocentric prediction (oracle of the scene)
    assert out.ok.all() and out.chosen.shape == (SCENE.n_locations,)
    assert np.array_equal(out.chosen, SCENE.egocentric_prediction)


def test_joint_rates_that_do_not_sum_to_the_gaze_rate_are_refused():
    """Today only joint_rates move the head: a gaze rate with zero joint rates is egocentric."""
    bad = Scripted(stage(3), bad=(("gaze_rate", 0.2),), at=7)
    text = refused(bad, ValueError, r"tracker 'scripted'", r"at step 7 ",
                   r"must sum to gaze_rate = 0\.2 rad/s")
    assert "\n" not in text


def test_a_turret_turning_in_stage_1_is_refused_and_allowed_in_stage_2():
    rates = (("gaze_rate", 0.1), ("joint_rates", np.array([0.1, 0.0])))
    refused(Scripted(stage(1), bad=rates, at=4), ValueError, r"at step 4 ",
            r"turn the turret at 0\.1 rad/s", r"no body rotation")
    trip(Scripted(stage(2), bad=rates))  # the body serves the gaze in stage 2: allowed


def test_a_belief_in_degrees_is_refused_naming_degrees():
    deg = np.degrees(SCENE.view_angles()[0])  # within +/-30: what a degree-minded tracker gives
    refused(Scripted(stage(3), bad=(("belief", deg),)), ValueError,
            r"belief must be bearings in rad within \[-pi, pi\]", r"degrees")


@pytest.mark.parametrize("size", [2, 4])
def test_a_belief_of_the_wrong_shape_is_refused(size):
    refused(Scripted(stage(3), bad=(("belief", np.zeros(size)),)), ValueError,
            rf"belief must have shape \(3,\) \(one bearing per cup\), got shape \({size},\)")


@pytest.mark.parametrize(
    ("bad", "exc", "pattern"),
    [
        ((("joint_rates", np.zeros(3)),), ValueError, r"joint_rates must have shape \(2,\)"),
        ((("joint_rates", "fast"),), TypeError, r"joint_rates must be a real array"),
        ((("joint_rates", np.array([math.nan, 0.0])),), ValueError, r"must be finite"),
        ((("gaze_rate", math.inf), ("joint_rates", np.array([0.0, math.inf]))), ValueError,
         r"must be finite"),
        ((("gaze_rate", "0.1"),), TypeError, r"gaze_rate must be a real number"),
        ((("belief", np.array([0.1, math.nan, 0.2])),), ValueError, r"belief must be finite"),
        ((("belief", np.array([0.1, 4.0, 0.2])),), ValueError, r"within \[-pi, pi\]"),
        ((("ok", "yes"),), TypeError, r"ok must be a bool"),
    ],
)
def test_every_malformed_field_is_refused(bad, exc, pattern):
    refused(Scripted(stage(3), bad=bad), exc, r"tracker 'scripted' at step 0 ", pattern)


def test_a_step_that_returns_something_else_is_refused():
    @dataclass(frozen=True)
    class Tuple(Scripted):
        def step(self, state, efference_copy, observation):
            return 0.0, np.zeros(2), state[1]

    refused(Tuple(stage(1)), TypeError, r"step must return a TrackerStep, got tuple")


def test_bearings_at_plus_and_minus_pi_and_lists_are_accepted():
    """pi and -pi are one direction (arctan2 returns pi); lists are arrays too."""
    out = TrackerStep(state=None, gaze_rate=0.3, joint_rates=[0.1, 0.2],
                      belief=[-math.pi, 0.0, math.pi])
    assert check_tracker_step(out, 3, stage(3)) is out
    with pytest.raises(ValueError, match="turn the turret"):
        check_tracker_step(out, 3, stage(1))
    with pytest.raises(TypeError, match="abilities must be an Abilities"):
        check_tracker_step(out, 3, "stage 1")


def test_the_library_trackers_pass_every_check_over_a_trip():
    """The real trackers' steps obey the contract (a trip would stop otherwise)."""
    for k in (1, 2, 3):
        for tracker in (ServoTracker(stage(k)),
                        EKFTracker.from_camera(stage(k), Camera(SCENE.robot_model(),
                                                                SCENE.cup_radius))):
            res = trip(tracker)
            turret = np.diff(res.states[:, TURRET])
            if k == 1:
                assert np.all(turret == 0.0)


# ------------------------------------------------------------------- the dt
def test_a_tracker_built_for_another_dt_is_refused_naming_both():
    """Issue 12 item 3: an EKF for dt = 0.05 on the default trip chose AAAAAAAAAAAABBBBBBBC."""
    tracker = EKFTracker(stage(3), params=RobotParams(dt=0.05))
    with pytest.raises(ValueError, match=r"tracker 'ekf' was built for dt=0\.05 s, but the trip "
                                         r"steps the robot with dt=0\.1 s"):
        trip(tracker)
    # the same tracker on a trip of its own dt runs
    res = mental_tracking_trip(tracker, SCENE, np.random.default_rng(0),
                               params=RobotParams(dt=0.05), steps_per_location=20)
    assert res.chosen.shape == (20,)


def test_the_library_trackers_expose_their_dt():
    from _factory_mpc import make as make_mpc

    p = RobotParams(dt=0.05)
    assert ServoTracker(stage(2), params=p).dt == 0.05
    assert tracker_dt(ServoTracker(stage(2), params=p)) == 0.05
    assert tracker_dt(EKFTracker(stage(2), params=p)) == 0.05
    assert tracker_dt(make_mpc(2)) == 0.1
    assert tracker_dt(Scripted(stage(1))) is None  # says nothing: not checked


def test_a_learned_tracker_exposes_its_dt_and_asks_for_reset():
    from _factory_learned import trained_pairs

    pair = trained_pairs()[3]
    tracker = LearnedTracker(pair, params=RobotParams(dt=0.2))
    assert tracker.dt == 0.2 == tracker_dt(tracker)
    with pytest.raises(TypeError, match=r"call reset\(\) first"):
        tracker.step(None, None, None)
    state = LearnedTracker(pair).reset(*_first_frame())
    with pytest.raises(ValueError, match=r"efference_copy must be within the locomotion limits"):
        LearnedTracker(pair).step(state, np.array([5.0, 0.0]), None)


def _first_frame():
    model = SCENE.robot_model()
    x0 = SCENE.start_state()
    from mentaltrack.sensors import label_initial

    obs = label_initial(Camera(model, SCENE.cup_radius).observe(x0, np.random.default_rng(0)),
                        model.bearing(x0))
    return obs, x0[[TURRET, PAN]], SCENE.target


def test_servo_step_before_reset_and_beyond_the_limits():
    tracker = ServoTracker(stage(3))
    with pytest.raises(TypeError, match=r"state must be a ServoState \(call reset\(\) first\)"):
        tracker.step(None, None, None)
    state = tracker.reset(*_first_frame())
    with pytest.raises(ValueError, match=r"v_max=0\.5 m/s .* got \(1e\+200, 0\)"):
        tracker.step(state, np.array([1e200, 0.0]), None)
    tracker.step(state, np.array([0.5, -1.0]), None)  # at the limits: fine


# ----------------------------------------------------------- the trip's inputs
@pytest.mark.parametrize(
    ("kwargs", "exc", "pattern"),
    [
        ({"camera": "x"}, TypeError, r"camera must be a Camera or None, got str"),
        ({"odometry": 0.1}, TypeError, r"odometry must be an Odometry or None, got float"),
        ({"params": {"dt": 0.1}}, TypeError, r"params must be a RobotParams or None"),
        ({"vision": 1}, TypeError, r"vision must be a bool"),
        ({"range_gate": -1.0}, ValueError, r"range_gate must be > 0"),
        ({"camera": Camera(ThreeCupsScene(side=0.6).robot_model(), 0.04)}, ValueError,
         r"camera must look at the scene's cups"),
    ],
)
def test_trip_arguments_are_checked_before_any_work(kwargs, exc, pattern):
    with pytest.raises(exc, match=pattern):
        trip(Scripted(stage(1)), **kwargs)


# ------------------------------------------------------------------ units
@pytest.mark.parametrize(
    ("make", "pattern"),
    [
        (lambda: ThreeCupsScene(start_angle=-90), r"start_angle must be an angle in rad .* "
                                                  r"got -90.*degrees by mistake\? "
                                                  r"math\.radians\(-90\) = -1\.5708 rad"),
        (lambda: ThreeCupsScene(orientation=150), r"orientation .*math\.radians\(150\) = 2\.61799"),
        (lambda: RobotParams(pan_limits=(-100, 100)), r"pan_limits \(low\) .*degrees by mistake"),
        (lambda: RobotParams(tilt_limits=(-25.0, 25.0)), r"tilt_limits \(low\) .*degrees"),
        (lambda: Camera(SCENE.robot_model(), 0.04, bearing_noise=2.0),
         r"bearing_noise must be a standard deviation in rad <= 1 \(57\.3 deg\), got 2\.0 "
         r"\(degrees by mistake\? math\.radians\(2\) = 0\.0349066 rad\)"),
        (lambda: Camera(SCENE.robot_model(), 0.04, field_of_view=48.8),
         r"field_of_view .*degrees by mistake"),
        (lambda: ExperimentConfig(bearing_noise=2.0), r"^bearing_noise .*degrees by mistake"),
        (lambda: ExperimentConfig(field_of_view=48.8), r"^field_of_view .*degrees by mistake"),
    ],
)
def test_angles_given_in_degrees_are_refused_naming_the_mistake(make, pattern):
    with pytest.raises(ValueError, match=pattern):
        make()


def test_angles_in_radians_near_the_bounds_are_accepted():
    RobotParams(pan_limits=(-math.pi, math.pi), turret_limits=(-2 * math.pi, 2 * math.pi))
    ThreeCupsScene(start_angle=-2 * math.pi, orientation=6.0)
    Camera(SCENE.robot_model(), 0.04, bearing_noise=1.0)


def test_efference_copies_beyond_the_limits_are_refused():
    p = RobotParams()
    with pytest.raises(ValueError, match=r"^command must be within the rate limits"):
        Odometry().move([0.6, 0.0], True, np.random.default_rng(0), params=p)
    with pytest.raises(ValueError, match=r"omega_max=1 rad/s"):
        Odometry().move([[0.1, 0.0], [0.1, -1.5]], False, np.random.default_rng(0), params=p)
    move = Odometry().move([0.5, -1.0], True, np.random.default_rng(0), params=p)
    assert np.array_equal(move.efference_copy, [0.5, -1.0])
    with pytest.raises(ValueError, match=r"got \(0\.1, 2\)"):
        check_efference_limits([0.1, 2.0], p)
    # the trip's own locomotion is checked against the limits before it starts
    with pytest.raises(ValueError, match=r"beyond the limits v_max"):
        mental_tracking_trip(Scripted(stage(3)), SCENE, np.random.default_rng(0),
                             steps_per_location=2)


# ----------------------------------------------------- what a builder is given
SEEN: list = []


@dataclass(frozen=True)
class Noisy(Scripted):
    """Draws from the generator its builder was given (a stochastic tracker)."""

    draws: tuple = ()


def build_noisy(ctx):
    draws = tuple(ctx.rng.standard_normal(3).tolist())
    SEEN.append((ctx.stage, ctx.run, ctx.dt, draws))
    return Noisy(ctx.abilities, name="noisy", draws=draws)


def test_build_context_carries_dt_and_a_generator_of_its_own_stream():
    cfg = ExperimentConfig(runs=2, steps_per_location=15, trackers=("noisy",),
                           robot=RobotParams(dt=0.08), stages=(1, 3))
    spec = TrackerSpec("noisy", build_noisy)
    SEEN.clear()
    rec = evaluate_run(cfg, spec, 3, 1)
    (k, r, dt, draws), = SEEN
    assert (k, r, dt) == (3, 1, 0.08)
    want = np.random.default_rng(run_seed(cfg, "noisy", 3, 1, purpose="build"))
    assert draws == tuple(want.standard_normal(3).tolist())
    trip_draws = np.random.default_rng(run_seed(cfg, "noisy", 3, 1)).standard_normal(3)
    assert not np.allclose(draws, trip_draws)  # not the trip's stream
    # same (tracker, stage, run): same generator, same record, bit for bit
    again = evaluate_run(cfg, spec, 3, 1)
    assert SEEN[1][3] == draws and np.array_equal(again.view, rec.view)
    run_experiment(cfg, specs={"noisy": spec}, n_jobs=1, backend="threading")
    assert len({s[3] for s in SEEN[2:]}) == 4  # four (stage, run): four streams


def test_a_spec_not_named_in_the_config_is_warned_about():
    cfg = ExperimentConfig(runs=1, trackers=("ekf",))
    with pytest.warns(UserWarning, match=r"specs \['noisy'\] are not named in config\.trackers"):
        resolve_specs(cfg, {"noisy": TrackerSpec("noisy", build_noisy)})
    with pytest.raises(ValueError, match=r"specs must map each spec's own name to it, got 'x'"):
        resolve_specs(cfg.replace(trackers=("x",)), {"x": TrackerSpec("noisy", build_noisy)})
