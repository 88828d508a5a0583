"""Training experience: geometry of the locomotion, association, stages, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mentaltrack.dynamics import PX, PY, THETA, TURRET, stage
from mentaltrack.learners import ExperienceConfig, as_seed_sequences, derived_seed
from mentaltrack.learners import generate_experience as gen
from mentaltrack.sensors import Camera, LabelledObservation, Odometry, associate
from mentaltrack.tasks import ThreeCupsScene

SCENE = ThreeCupsScene()
MODEL = SCENE.robot_model()
SMALL = ExperienceConfig(n_episodes=4, n_steps=150)


def test_without_actuation_noise_every_episode_stays_on_its_circle_heading_along_it():
    exp = gen(MODEL, 2, [0, 1], SMALL, odometry=Odometry(0.0, 0.0))
    x = exp.states
    c = MODEL.landmarks.mean(axis=0)
    radius = np.hypot(x[..., PX] - c[0], x[..., PY] - c[1])
    np.testing.assert_allclose(radius, np.broadcast_to(radius[..., :1], radius.shape), rtol=1e-9)
    lo, hi = SMALL.radius_range
    assert ((radius >= lo) & (radius <= hi)).all()
    angle = np.arctan2(x[..., PY] - c[1], x[..., PX] - c[0])
    tangent = (x[..., THETA] - angle - math.pi / 2 + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(tangent, 0.0, atol=1e-9)
    # u_m = (s, s / radius): on the circle; the speed within the limits
    v, w = exp.locomotion[..., 0], exp.locomotion[..., 1]
    np.testing.assert_allclose(w * radius[..., :-1], v, rtol=1e-12, atol=1e-15)
    assert (np.abs(v) <= MODEL.params.v_max).all()


def test_locomotion_is_symmetric_both_directions_equally():
    exp = gen(MODEL, 3, list(range(6)), ExperienceConfig(n_episodes=16, n_steps=400))
    v = exp.locomotion[..., 0]
    # stationary OU: zero mean; the episode means are independent draws
    ep_means = v.mean(axis=-1).ravel()
    se = ep_means.std() / math.sqrt(ep_means.size)
    assert abs(ep_means.mean()) < 4 * se
    assert 0.15 < v.std() < 0.3  # about speed_std = 0.25
    assert 0.4 < (v > 0).mean() < 0.6


def test_stage_decides_the_gaze_actuators():
    exp = gen(MODEL, [1, 2], [3, 3], SMALL, odometry=Odometry(0.0, 0.0))
    turret = exp.states[..., TURRET]
    assert np.array_equal(turret[0], np.full_like(turret[0], math.pi / 2)), "stage 1: head only"
    assert np.ptp(turret[1]) > 0.01, "stage 2: the body serves the gaze too"
    # the gaze command stays within what the synergy realises
    for r, a in enumerate(exp.abilities):
        share = a.body_share if a.body_rotation else 0.0
        lim = min([MODEL.params.pan_rate_max / (1 - share)]
                  + ([MODEL.params.turret_rate_max / share] if share else []))
        assert np.abs(exp.gaze_rate[r]).max() <= lim


def test_the_target_is_tracked():
    exp = gen(MODEL, 3, [0], SMALL)
    b = MODEL.bearing(exp.states[0])[..., 0]
    assert np.median(np.abs(b)) < math.radians(3.0)
    assert np.abs(b).max() < math.radians(10.0)


def test_labels_are_what_association_against_the_model_gives():
    """y is associate(camera.observe(x), predicted=g(x)): exactly, with a noise-free camera."""
    camera = Camera(MODEL, bearing_noise=0.0, range_noise=0.0, elevation_noise=0.0)
    exp = gen(MODEL, 3, [2], SMALL, camera=camera)
    x = exp.states[0]
    y = MODEL.g(x)
    m = MODEL.n_landmarks
    predicted = LabelledObservation(y[..., :m], y[..., m : 2 * m], y[..., 2 * m :],
                                    np.ones(x.shape[:-1] + (m,), dtype=bool))
    ref = associate(camera.observe(x, np.random.default_rng(0)), predicted)
    np.testing.assert_array_equal(exp.visible[0], ref.visible)
    np.testing.assert_array_equal(exp.bearings[0], ref.bearing)
    assert not exp.visible[0].all(), "the episodes cross occlusions"
    # with camera noise, the labels stay within the noise of the truth
    noisy = gen(MODEL, 3, [2], SMALL)
    err = np.where(noisy.visible[0], noisy.bearings[0] - MODEL.bearing(noisy.states[0]), 0.0)
    assert np.abs(err).max() < 8 * Camera(MODEL).bearing_noise


def test_a_run_alone_equals_the_same_run_in_a_batch():
    batch = gen(MODEL, [1, 3, 2, 3], [5, 6, 7, 8], SMALL)
    alone = gen(MODEL, stage(2), [7], SMALL)
    for name in ("states", "bearings", "visible", "locomotion", "executed", "gaze_rate"):
        assert np.array_equal(getattr(batch, name)[2], getattr(alone, name)[0]), name
    sub = batch.select([2])
    assert np.array_equal(sub.states, alone.states) and sub.abilities == alone.abilities
    # the same seed shares locomotion across stages (common random numbers) ...
    s1, s3 = gen(MODEL, [1, 3], [9, 9], SMALL, odometry=Odometry(0.0, 0.0)).locomotion
    assert np.array_equal(s1, s3)
    # ... and another seed differs
    assert not np.array_equal(batch.locomotion[1], batch.locomotion[3])


def test_seeds_and_streams():
    a = as_seed_sequences([1, np.random.SeedSequence(2)])
    assert [s.entropy for s in a] == [1, 2]
    s = np.random.SeedSequence(4, spawn_key=(1,))
    d = derived_seed(s, 3)
    assert d.spawn_key == (1, 3) and d.entropy == 4
    assert derived_seed(s, 3).generate_state(2).tolist() == d.generate_state(2).tolist()
    assert s.n_children_spawned == 0, "deriving a stream must not change the run's seed"


@pytest.mark.parametrize(
    "kwargs, name",
    [(dict(n_episodes=0), "n_episodes"), (dict(n_steps=1), "n_steps"),
     (dict(radius_range=(2.0, 1.0)), "radius_range"), (dict(radius_range=(0.0, 1.0)), "radius"),
     (dict(speed_std=-0.1), "speed_std"), (dict(speed_tau=0.0), "speed_tau"),
     (dict(explore_std=math.inf), "explore_std"), (dict(servo_gain=0.0), "servo_gain"),
     (dict(target=-1), "target")],
)
def test_bad_config_raises(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ExperienceConfig(**kwargs)


def test_bad_arguments_raise():
    with pytest.raises(TypeError, match="model"):
        gen("robot", 3, [0], SMALL)
    with pytest.raises(ValueError, match="seeds"):
        gen(MODEL, 3, [], SMALL)
    with pytest.raises(ValueError, match="seeds"):
        gen(MODEL, 3, [-1], SMALL)
    with pytest.raises(ValueError, match="one entry per seed"):
        gen(MODEL, [1, 2], [0], SMALL)
    with pytest.raises(TypeError, match="abilities"):
        gen(MODEL, "stage3", [0], SMALL)
    with pytest.raises(TypeError, match="camera"):
        gen(MODEL, 3, [0], SMALL, camera="eye")
    with pytest.raises(ValueError, match="target"):
        gen(MODEL, 3, [0], ExperienceConfig(n_episodes=1, n_steps=5, target=3))
    with pytest.raises(ValueError, match="runs"):
        gen(MODEL, 3, [0], SMALL).select([1])
