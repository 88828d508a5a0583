"""The learned mental tracker: what each step computes, stages, relabelling, light imports.

The protocol itself (shapes, immutability, determinism, bad efference copies)
is checked for every tracker by ``test_tracker_conformance.py`` through
``tests/_factory_learned.py``; here, what is particular to the learned one.
"""

from __future__ import annotations

import importlib.util
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mentaltrack.dynamics import PAN, TURRET, RobotParams, stage
from mentaltrack.sensors import Camera, LabelledObservation, label_initial
from mentaltrack.tasks import ThreeCupsScene
from mentaltrack.trackers import LearnedTracker, MentalTracker
from mentaltrack.trackers.learned import LearnedTrackerState
from mentaltrack.trackers.servo import max_gaze_rate

SCENE = ThreeCupsScene()
MODEL = SCENE.robot_model()


def _factory():
    path = Path(__file__).resolve().parent / "_factory_learned.py"
    spec = importlib.util.spec_from_file_location("learned_factory_for_tests", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def pairs():
    return _factory().trained_pairs()


@pytest.fixture(scope="module")
def first():
    rng = np.random.default_rng(3)
    x = SCENE.start_state()
    return x, label_initial(Camera(MODEL).observe(x, rng), MODEL.bearing(x))


def test_a_step_is_the_inverse_then_the_forward_model(pairs, first):
    x, obs = first
    pair = pairs[3]
    tr = LearnedTracker(pair)
    assert isinstance(tr, MentalTracker) and tr.abilities == pair.abilities
    state = tr.reset(obs, x[[TURRET, PAN]], 0)
    u_m = np.array([0.3, 0.2])
    out = tr.step(state, u_m, None)
    u_v = pair.command(obs.bearing, u_m)
    assert out.gaze_rate == float(u_v)
    np.testing.assert_array_equal(out.belief, pair.predict_bearings(obs.bearing, u_m, u_v))
    np.testing.assert_array_equal(out.joint_rates, stage(3).joint_rates(u_v))
    np.testing.assert_array_equal(out.state.belief, out.belief)
    # the next step starts from the belief
    out2 = tr.step(out.state, u_m, None)
    np.testing.assert_array_equal(
        out2.belief, pair.predict_bearings(out.belief, u_m, pair.command(out.belief, u_m)))


@pytest.mark.parametrize("k", [1, 2])
def test_without_self_locomotion_the_efference_copy_does_not_reach_the_networks(pairs, first, k):
    x, obs = first
    tr = LearnedTracker(pairs[k])
    state = tr.reset(obs, x[[TURRET, PAN]], 0)
    a = tr.step(state, np.array([0.3, 0.2]), None)
    b = tr.step(state, None, None)
    assert a.gaze_rate == b.gaze_rate
    np.testing.assert_array_equal(a.belief, b.belief)
    if k == 1:
        assert a.joint_rates[0] == 0.0
    # the stage-3 networks in a passive stage: same, the copy is dropped
    passive = LearnedTracker(pairs[3], abilities=stage(2))
    s = passive.reset(obs, x[[TURRET, PAN]], 0)
    np.testing.assert_array_equal(passive.step(s, np.array([0.3, 0.2]), None).belief,
                                  passive.step(s, None, None).belief)


def test_visible_cups_take_the_observation_the_others_the_belief(pairs, first):
    x, obs = first
    tr = LearnedTracker(pairs[3])
    state = LearnedTrackerState(np.array([0.01, 0.1, 0.2]), 0)
    seen = LabelledObservation(np.array([0.02, 0.5, 0.25]), obs.range, obs.elevation,
                               np.array([True, False, True]))
    other = LabelledObservation(np.array([0.02, -0.7, 0.25]), obs.range, obs.elevation,
                                np.array([True, False, True]))
    u_m = np.array([0.2, 0.1])
    a, b = tr.step(state, u_m, seen), tr.step(state, u_m, other)
    np.testing.assert_array_equal(a.belief, b.belief)  # the hidden cup's reading is ignored
    y = np.array([0.02, 0.1, 0.25])
    np.testing.assert_array_equal(a.belief, tr.pair.predict_bearings(
        y, u_m, tr.pair.command(y, u_m)))
    assert a.info["n_visible"] == 2


def test_another_target_is_a_cyclic_relabelling(pairs, first):
    x, obs = first
    tr = LearnedTracker(pairs[3])
    u_m = np.array([0.25, 0.15])
    base = tr.step(LearnedTrackerState(obs.bearing, 0), u_m, None)
    for t in (1, 2):
        moved = np.roll(obs.bearing, t)  # cup j now sits in slot j + t
        out = tr.step(LearnedTrackerState(moved, t), u_m, None)
        np.testing.assert_array_equal(out.belief, np.roll(base.belief, t))
        assert out.gaze_rate == base.gaze_rate


def test_the_command_is_clipped_to_what_the_synergy_realises(pairs):
    tr = LearnedTracker(pairs[1], params=RobotParams(pan_rate_max=0.2))
    out = tr.step(LearnedTrackerState(np.array([0.6, 0.7, 0.8]), 0), None, None)
    limit = max_gaze_rate(stage(1), RobotParams(pan_rate_max=0.2))
    assert abs(out.gaze_rate) == pytest.approx(limit) and out.info["clipped"]
    assert math.isclose(float(out.joint_rates.sum()), out.gaze_rate)


def test_bad_arguments_raise(pairs, first):
    x, obs = first
    tr = LearnedTracker(pairs[3])
    with pytest.raises(TypeError, match="pair"):
        LearnedTracker("not a pair")
    with pytest.raises(TypeError, match="abilities"):
        LearnedTracker(pairs[3], abilities=3)
    with pytest.raises(TypeError, match="state"):
        tr.step((0.0, 0.0, 0.0), None, None)
    with pytest.raises(ValueError, match="target"):
        tr.reset(obs, x[[TURRET, PAN]], 3)
    with pytest.raises(ValueError, match="joints"):
        tr.reset(obs, np.zeros(3), 0)
    with pytest.raises(TypeError, match="observation"):
        tr.reset(obs.bearing, x[[TURRET, PAN]], 0)
    with pytest.raises(ValueError, match="efference_copy"):
        tr.step(tr.reset(obs, x[[TURRET, PAN]], 0), np.array([np.nan, 0.0]), None)


def test_importing_the_learners_and_the_tracker_does_not_import_torch():
    code = ("import sys, mentaltrack.learners, mentaltrack.trackers.learned; "
            "sys.exit(1 if 'torch' in sys.modules else 0)")
    done = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).parents[1])
    assert done.returncode == 0


@pytest.mark.parametrize("k", [1, 2, 3])
def test_the_pairs_unchecked_paths_equal_the_checked_ones_bit_for_bit(pairs, k):
    pair = pairs[k]
    rng = np.random.default_rng(40 + k)
    for lead in [(), (1,), (7,)]:
        y = rng.uniform(-1.5, 1.5, lead + (3,))
        u = rng.uniform(-0.4, 0.4, lead + (2,))
        v = rng.uniform(-2.0, 2.0, lead)
        np.testing.assert_array_equal(pair._command(y, u), pair.command(y, u))
        want = pair.predict_bearings(y, u, v)
        np.testing.assert_array_equal(pair._predict_bearings(y, u, v), want)
        if lead == ():  # the tracker passes its command as a float
            np.testing.assert_array_equal(pair._predict_bearings(y, u, float(v)), want)
