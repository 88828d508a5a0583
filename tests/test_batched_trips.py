"""A batch of test trips stepped at once gives every run exactly its trip alone.

- ``mental_tracking_trips`` against ``mental_tracking_trip`` run by run
  (np.array_equal on every field), for every library tracker in stage 3 (an
  efference copy, the turret) and in stage 1 with vision (association at every
  step), and for a batch in any order;
- ``evaluate_runs`` against ``evaluate_run``: the same records, field by field;
- the batch refuses what would tie two runs together (a shared generator or
  tracker), names the run of a bad step, and checks its arguments first;
- ``model.f`` over a stack of states is row by row its single-state call (the
  property the batched trip rests on), on random states and inputs.
"""

from __future__ import annotations

import dataclasses
import re

import _factory_ekf
import _factory_learned
import _factory_mpc
import _factory_servo
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mentaltrack.dynamics import stage as stage_abilities
from mentaltrack.tasks import ExperimentConfig, ThreeCupsScene, TrackerSpec, mental_tracking_trip
from mentaltrack.tasks.experiment import evaluate_run, evaluate_runs
from mentaltrack.tasks.protocol import TripResult, mental_tracking_trips
from mentaltrack.tasks.registry import tracker_specs
from mentaltrack.trackers import TrackerStep

SCENE = ThreeCupsScene()
STEPS = 10
FACTORIES = {"ekf": _factory_ekf.make, "mpc": _factory_mpc.make, "servo": _factory_servo.make,
             "learned": _factory_learned.make}
FIELDS = [f.name for f in dataclasses.fields(TripResult)]


def _assert_same_trip(a: TripResult, b: TripResult) -> None:
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if name == "info":  # each step's TrackerStep.info: dicts of numbers and arrays
            assert len(x) == len(y), name
            for step, (dx, dy) in enumerate(zip(x, y, strict=True)):
                assert dx.keys() == dy.keys(), (name, step)
                for key in dx:
                    assert np.array_equal(dx[key], dy[key]), (name, step, key)
            continue
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y), name


# stage 3: an efference copy and the turret; stage 1 with vision: association every step
CASES = [(name, k, vision) for name in sorted(FACTORIES) for k, vision in ((3, False), (1, True))]


@pytest.mark.parametrize(("name", "k", "vision"), CASES)
def test_a_batch_gives_each_run_its_trip_alone(name, k, vision):
    seeds = [11, 3]
    kw = dict(steps_per_location=STEPS, vision=vision)
    alone = [mental_tracking_trip(FACTORIES[name](k), SCENE, np.random.default_rng(s), **kw)
             for s in seeds]
    batch = mental_tracking_trips([FACTORIES[name](k) for _ in seeds], SCENE,
                                  [np.random.default_rng(s) for s in seeds], **kw)
    assert len(batch) == len(seeds)
    for a, b in zip(alone, batch, strict=True):
        _assert_same_trip(a, b)
    # the runs differ (the check is not between copies of one trip)
    assert not np.array_equal(batch[0].states, batch[1].states)


def test_the_order_and_size_of_the_batch_do_not_matter():
    seeds = [5, 6, 7, 8]
    kw = dict(steps_per_location=STEPS)
    forward = mental_tracking_trips([_factory_ekf.make(3) for _ in seeds], SCENE,
                                    [np.random.default_rng(s) for s in seeds], **kw)
    backward = mental_tracking_trips([_factory_ekf.make(3) for _ in seeds[::-1]], SCENE,
                                     [np.random.default_rng(s) for s in seeds[::-1]], **kw)
    pair = mental_tracking_trips([_factory_ekf.make(3) for _ in seeds[1:3]], SCENE,
                                 [np.random.default_rng(s) for s in seeds[1:3]], **kw)
    for a, b in zip(forward, backward[::-1], strict=True):
        _assert_same_trip(a, b)
    for a, b in zip(forward[1:3], pair, strict=True):
        _assert_same_trip(a, b)


def test_evaluate_runs_gives_the_records_of_evaluate_run():
    cfg = ExperimentConfig.quick(trackers=("ekf", "mpc"))
    specs = tracker_specs()
    for name, k in (("ekf", 3), ("mpc", 1)):
        batch = evaluate_runs(cfg, specs[name], k, [2, 0, 5],
                              trainings=[{"n": 2}, None, {"n": 5}])
        assert [r.run for r in batch] == [2, 0, 5]
        for rec, r, info in zip(batch, [2, 0, 5], [{"n": 2}, None, {"n": 5}], strict=True):
            alone = evaluate_run(cfg, specs[name], k, r, training=info)
            for f in dataclasses.fields(alone):
                x, y = getattr(alone, f.name), getattr(rec, f.name)
                if isinstance(x, np.ndarray):
                    assert x.dtype == y.dtype and np.array_equal(x, y), f.name
                else:
                    assert x == y, f.name


def test_the_batch_refuses_what_ties_runs_together():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="rngs must be distinct"):
        mental_tracking_trips([_factory_servo.make(1), _factory_servo.make(1)], SCENE,
                              [rng, rng], steps_per_location=STEPS)
    tracker = _factory_servo.make(1)
    with pytest.raises(ValueError, match="trackers must be distinct"):
        mental_tracking_trips([tracker, tracker], SCENE,
                              [np.random.default_rng(0), np.random.default_rng(1)],
                              steps_per_location=STEPS)
    with pytest.raises(TypeError, match=r"rngs must be a list or tuple of 2 generators"):
        mental_tracking_trips([_factory_servo.make(1), _factory_servo.make(1)], SCENE,
                              [np.random.default_rng(0)], steps_per_location=STEPS)
    with pytest.raises(TypeError, match="trackers must be a non-empty list"):
        mental_tracking_trips([], SCENE, [], steps_per_location=STEPS)
    with pytest.raises(TypeError, match=re.escape("rngs[1] must be a numpy.random.Generator")):
        mental_tracking_trips([_factory_servo.make(1), _factory_servo.make(1)], SCENE,
                              [np.random.default_rng(0), 1], steps_per_location=STEPS)
    with pytest.raises(TypeError, match=re.escape("trackers[0] must implement MentalTracker")):
        mental_tracking_trips([object(), _factory_servo.make(1)], SCENE,
                              [np.random.default_rng(0), np.random.default_rng(1)],
                              steps_per_location=STEPS)


@dataclasses.dataclass(frozen=True)
class _BadAt:
    """A still head whose belief goes wrong (degrees) at step ``at``."""

    abilities: object
    at: int
    name: str = "bad"

    def reset(self, observation, joints, target):
        return (0, np.array(observation.bearing))

    def step(self, state, efference_copy, observation):
        n, belief = state
        shown = np.degrees(belief) if n >= self.at else belief
        return TrackerStep(state=(n + 1, belief), gaze_rate=0.0, joint_rates=np.zeros(2),
                           belief=shown)


def test_a_bad_step_names_its_run_in_the_batch():
    ab = stage_abilities(1)
    trackers = [_BadAt(ab, 1000), _BadAt(ab, 7)]
    with pytest.raises(ValueError, match=re.escape("tracker 'bad' (run 1 of the batch) at step 7")):
        mental_tracking_trips(trackers, SCENE, [np.random.default_rng(0),
                                                np.random.default_rng(1)],
                              steps_per_location=STEPS)
    # alone, the message is the single trip's
    with pytest.raises(ValueError, match=re.escape("tracker 'bad' at step 7 of the trip")):
        mental_tracking_trip(_BadAt(ab, 7), SCENE, np.random.default_rng(1),
                             steps_per_location=STEPS)


def test_evaluate_runs_checks_its_runs():
    cfg = ExperimentConfig.quick(trackers=("servo",))
    spec = TrackerSpec("servo", lambda ctx: _factory_servo.make(ctx.stage))
    with pytest.raises(ValueError, match="runs must not repeat a run"):
        evaluate_runs(cfg, spec, 1, [0, 0])
    with pytest.raises(ValueError, match=re.escape("runs[1] must be >= 0")):
        evaluate_runs(cfg, spec, 1, [0, -1])
    with pytest.raises(TypeError, match="models must be None or a list or tuple of 2"):
        evaluate_runs(cfg, spec, 1, [0, 1], models=[None])
    with pytest.raises(TypeError, match="runs must be a non-empty list"):
        evaluate_runs(cfg, spec, 1, [])


_FINITE = st.floats(-3.0, 3.0, allow_nan=False)


@given(st.lists(st.tuples(st.lists(_FINITE, min_size=6, max_size=6),
                          st.lists(_FINITE, min_size=5, max_size=5)), min_size=1, max_size=9))
def test_f_over_a_stack_is_f_of_each_row(rows):
    model = SCENE.robot_model()
    x = np.array([r[0] for r in rows])
    u = np.array([r[1] for r in rows])
    u[:, 0] *= 0.1  # some rows at v ~ 0, omega ~ 0 (the sinc's series branch)
    u[::2, 1] *= 1e-4
    stacked = model.f(x, u)
    for i in range(len(rows)):
        assert np.array_equal(stacked[i], model.f(x[i], u[i]))
    assert np.array_equal(model.bearing(x), np.stack([model.bearing(xi) for xi in x]))
