"""The gymnasium environment ``mentaltrack/ThreeCups-v0`` and the tracker policy.

- ``gymnasium.utils.env_checker.check_env`` passes in every stage, with and
  without vision;
- a :class:`TrackerPolicy` gives exactly the choices, the gaze rates and the
  trip of ``mental_tracking_trip`` on the same seed (np.array_equal), for the
  learned, EKF and servo trackers in stages 1-3;
- registration happens on ``import mentaltrack.tasks``, imports neither the
  environment's module nor gymnasium when gymnasium is missing, and
  ``mentaltrack --help`` imports no gymnasium.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import mentaltrack.tasks  # noqa: E402,F401  (registers the environment)
from mentaltrack.dynamics import stage  # noqa: E402
from mentaltrack.tasks import (  # noqa: E402
    ThreeCupsEnv,
    ThreeCupsScene,
    TrackerPolicy,
    mental_tracking_trip,
    run_policy,
)
from mentaltrack.tasks.environment import ENV_ID  # noqa: E402
from mentaltrack.trackers import EKFTracker, LearnedTracker, ServoTracker  # noqa: E402

SCENE = ThreeCupsScene()
STEPS = 10


def _learned(number: int) -> LearnedTracker:
    path = Path(__file__).with_name("_factory_learned.py")
    spec = importlib.util.spec_from_file_location("mentaltrack_factory_learned_env", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return LearnedTracker(module.trained_pairs()[number])


TRACKERS = {
    "ekf": lambda k: EKFTracker(stage(k)),
    "servo": lambda k: ServoTracker(stage(k)),
    "learned": _learned,
}


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized:UserWarning")  # advice only:
@pytest.mark.filterwarnings("ignore:.*is -?infinity:UserWarning")  # unbounded turret and range
@pytest.mark.parametrize("vision", [False, True])
@pytest.mark.parametrize("number", [1, 2, 3])
def test_check_env_passes(number, vision):
    env = gymnasium.make(ENV_ID, stage=number, vision=vision,
                         steps_per_location=STEPS).unwrapped
    assert isinstance(env, ThreeCupsEnv) and env.vision == vision
    check_env(env)  # raises on any breach of the API
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs) and info["location"] == 0
    assert obs["frame"] == 1 and obs["visible"].any()  # the labelled first frame


@pytest.mark.parametrize("name", sorted(TRACKERS))
@pytest.mark.parametrize("number", [1, 2, 3])
def test_the_tracker_policy_gives_exactly_the_trip(name, number):
    tracker = TRACKERS[name](number)
    env = gymnasium.make(ENV_ID, stage=number, steps_per_location=STEPS)
    policy = TrackerPolicy(tracker, target=SCENE.target)
    for seed in (0, 7):
        trip = mental_tracking_trip(tracker, SCENE, np.random.default_rng(seed),
                                    steps_per_location=STEPS)
        episode = run_policy(env, policy, seed=seed)
        assert np.array_equal(episode.chosen, trip.chosen), (seed, episode.chosen, trip.chosen)
        assert np.array_equal(episode.gaze_rates, trip.gaze_rates)
        model = SCENE.robot_model()
        want = -np.abs(model.bearing(trip.states[1:])[:, SCENE.target])
        assert np.array_equal(episode.rewards, want)


@pytest.mark.parametrize("name", ["ekf", "servo"])
def test_with_vision_the_policy_follows_the_trip_where_association_is_unambiguous(name):
    tracker = TRACKERS[name](3)
    env = ThreeCupsEnv(stage=3, vision=True, steps_per_location=STEPS)
    trip = mental_tracking_trip(tracker, SCENE, np.random.default_rng(3), vision=True,
                                steps_per_location=STEPS)
    episode = run_policy(env, TrackerPolicy(tracker), seed=3)
    assert np.array_equal(episode.chosen, trip.chosen)
    np.testing.assert_allclose(episode.gaze_rates, trip.gaze_rates, rtol=0, atol=1e-12)


def test_locomotion_switch_and_episode_shape():
    passive = ThreeCupsEnv(stage=3, locomotion="passive", steps_per_location=STEPS)
    active = ThreeCupsEnv(stage=1, locomotion="active", steps_per_location=STEPS)
    assert not passive.abilities.self_locomotion and active.abilities.self_locomotion
    obs, _ = passive.reset(seed=0)
    assert not obs["efference_copy"].any()  # carried: no efference copy
    obs, _ = active.reset(seed=0)
    assert obs["efference_copy"][0] > 0.0
    steps, locations, done = 0, [], False
    while not done:
        obs, reward, done, truncated, info = active.step(np.zeros(1))
        steps += 1
        locations += [info["location"]] if "location" in info else []
        assert reward <= 0.0 and not truncated and obs["frame"] == 0
    assert steps == active.n_steps == SCENE.n_locations * STEPS
    assert locations == list(range(1, SCENE.n_locations))
    with pytest.raises(RuntimeError, match="reset"):
        active.step(np.zeros(1))


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [({"stage": 4}, ValueError, "stage"), ({"stage": "3"}, TypeError, "stage"),
     ({"vision": 1}, TypeError, "vision"), ({"locomotion": "walk"}, ValueError, "locomotion"),
     ({"steps_per_location": 0}, ValueError, "steps_per_location"),
     ({"steps_per_location": 2}, ValueError, "beyond the limits"),
     ({"range_gate": -1.0}, ValueError, "range_gate")],
)
def test_bad_arguments_are_refused(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        ThreeCupsEnv(**kwargs)


def test_bad_actions_are_refused():
    env = ThreeCupsEnv(steps_per_location=STEPS)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan]))
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"stage": 2})
    with pytest.raises(TypeError, match="tracker"):
        TrackerPolicy("ekf")


def _python(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_registration_on_import_without_importing_the_environment():
    code = ("import sys, gymnasium, mentaltrack.tasks\n"
            "print('mentaltrack/ThreeCups-v0' in gymnasium.registry,"
            " 'mentaltrack.tasks.environment' in sys.modules)")
    assert _python(code) == "True False"


def test_without_gymnasium_the_import_still_works_and_the_names_say_what_is_missing():
    code = ("import sys\n"
            "sys.modules['gymnasium'] = None  # as if it were not installed\n"
            "import mentaltrack.tasks as t\n"
            "try:\n"
            "    t.ThreeCupsEnv\n"
            "except ImportError as exc:\n"
            "    print('rl' in str(exc))\n")
    assert _python(code) == "True"


def test_the_cli_help_imports_no_gymnasium():
    code = ("import sys\n"
            "from mentaltrack import cli\n"
            "try:\n"
            "    cli.main(['--help'])\n"
            "except SystemExit:\n"
            "    pass\n"
            "print('gymnasium' in sys.modules, 'mentaltrack.tasks' in sys.modules)")
    assert _python(code).splitlines()[-1] == "False False"
