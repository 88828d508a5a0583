"""What the trained networks achieve, against the analytic model (the issue's "must show").

- Trained on stage-3 experience, the forward model predicts held-out bearings
  with RMSE below 1 degree against the analytic ``g(f(x, u))``.
- The trained stage-3 inverse model, driving the real head and body while the
  robot moves, keeps the target within 2 degrees of the centre of view
  (median over a held-out trajectory).
- The NumPy evaluation of a pair and its PyTorch modules agree.

One network pair is trained for the module (stage 3, a reduced budget: a few
seconds); the held-out data come from other seeds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mentaltrack.dynamics import PAN, TURRET, stage
from mentaltrack.learners import DistalTeacher, ExperienceConfig, StopRule, generate_experience
from mentaltrack.sensors import Camera, label_initial
from mentaltrack.tasks import ThreeCupsScene
from mentaltrack.trackers import LearnedTracker

SCENE = ThreeCupsScene()
MODEL = SCENE.robot_model()


BUDGET = dict(forward_stop=StopRule(max_steps=15_000, units="scaled"),
              inverse_stop=StopRule(max_steps=5_000, units="scaled"))


@pytest.fixture(scope="module")
def experience():
    return generate_experience(MODEL, 3, [0], ExperienceConfig(n_episodes=32, n_steps=300))


@pytest.fixture(scope="module")
def pair(experience):
    return DistalTeacher(**BUDGET).fit(experience).pairs_[0]


@pytest.fixture(scope="module")
def held_out():
    return generate_experience(MODEL, 3, [1000], ExperienceConfig(n_episodes=4, n_steps=400))


def test_forward_model_predicts_held_out_bearings_within_one_degree(pair, held_out):
    x = held_out.states[0]  # (E, T + 1, 6)
    b = MODEL.bearing(x)
    u = np.concatenate([held_out.executed[0],
                        stage(3).joint_rates(held_out.gaze_rate[0]),
                        np.zeros(held_out.gaze_rate[0].shape + (1,))], axis=-1)
    analytic = MODEL.bearing(MODEL.f(x[:, :-1], u))  # g(f(x, u)), the model's answer
    np.testing.assert_allclose(analytic, b[:, 1:], atol=1e-12)  # the recorded outcome
    seen = held_out.visible[0][:, :-1].all(-1)  # where the network has its three inputs
    pred = pair.predict_bearings(b[:, :-1], held_out.locomotion[0], held_out.gaze_rate[0])
    err = pred - analytic
    rmse = math.degrees(float(np.sqrt(np.mean(err[seen] ** 2))))
    # not knowing the motion (predicting the gaze rotation only) is far worse
    gaze_only = b[:, :-1] + held_out.gaze_rate[0][..., None] * MODEL.dt
    rmse0 = math.degrees(float(np.sqrt(np.mean((gaze_only - analytic)[seen] ** 2))))
    assert rmse < 1.0, f"forward-model RMSE {rmse:.3f} deg"
    assert rmse < 0.5 * rmse0, (rmse, rmse0)


def _track(pair, locomotion, rng, x0):
    """Visual tracking with the inverse model on the real robot, camera on."""
    camera = Camera(MODEL)
    ab = stage(3)
    x = x0.copy()
    target = []
    tracker = LearnedTracker(pair)
    obs = label_initial(camera.observe(x, rng), MODEL.bearing(x))
    state = tracker.reset(obs, x[[TURRET, PAN]], 0)
    for u_m in locomotion:
        out = tracker.step(state, u_m, obs)
        x = MODEL.f(x, np.concatenate([u_m, ab.joint_rates(out.gaze_rate), [0.0]]))
        obs = label_initial(camera.observe(x, rng), MODEL.bearing(x))
        state = out.state
        target.append(MODEL.bearing(x)[0])
    return np.degrees(np.abs(np.array(target)))


def test_inverse_model_keeps_the_target_centred_while_moving(pair, held_out, experience):
    rng = np.random.default_rng(5)
    # a held-out random, smooth locomotion, and the test trip round the circle
    for e in range(2):
        err = _track(pair, held_out.locomotion[0, e], rng, held_out.states[0, e, 0])
        assert np.median(err) < 2.0, f"median |target bearing| {np.median(err):.2f} deg"
    trip = SCENE.circle_locomotion(15, MODEL.dt)
    err = _track(pair, trip, rng, SCENE.start_state())
    assert np.median(err) < 2.0, f"median |target bearing| {np.median(err):.2f} deg"
    # the performance-error variant (the world in the loop) learns the same skill
    perf = DistalTeacher(distal_error="performance", **BUDGET).fit(experience).pairs_[0]
    assert np.array_equal(perf.forward_weights, pair.forward_weights)
    err = _track(perf, trip, rng, SCENE.start_state())
    assert np.median(err) < 2.0, f"median |target bearing| {np.median(err):.2f} deg (performance)"
    # without its commands (gaze held) the target would leave the centre
    held = MODEL.bearing(MODEL.simulate(SCENE.start_state(),
                                        np.c_[trip, np.zeros((len(trip), 3))])[0])[:, 0]
    assert np.median(np.degrees(np.abs(held))) > 2.0


def test_numpy_pair_and_torch_modules_agree(pair, held_out):
    torch = pytest.importorskip("torch")
    y = held_out.bearings[0, 0, :50]
    u_m = held_out.locomotion[0, 0, :50]
    u_v = held_out.gaze_rate[0, 0, :50]
    fwd, inv = pair.forward_module(), pair.inverse_module()
    with torch.no_grad():
        yt = fwd(torch.tensor(y), torch.tensor(u_m), torch.tensor(u_v)).numpy()
        ut = inv(torch.tensor(y), torch.tensor(u_m)).numpy()
    np.testing.assert_allclose(pair.predict_bearings(y, u_m, u_v), yt, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(pair.command(y, u_m), ut, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(fwd.flat_weights(), pair.forward_weights)
    np.testing.assert_array_equal(inv.flat_weights(), pair.inverse_weights)


def test_predictions_do_not_depend_on_the_batch_they_are_in(pair, held_out):
    y = held_out.bearings[0, 1, :40]
    u_m = held_out.locomotion[0, 1, :40]
    u_v = held_out.gaze_rate[0, 1, :40]
    whole = pair.predict_bearings(y, u_m, u_v)
    assert whole.shape == (40, 3)
    rows = np.stack([pair.predict_bearings(y[i], u_m[i], u_v[i]) for i in range(40)])
    np.testing.assert_allclose(rows, whole, rtol=0, atol=1e-15)
    grid = pair.predict_bearings(y.reshape(4, 10, 3), u_m.reshape(4, 10, 2), u_v.reshape(4, 10))
    np.testing.assert_allclose(grid.reshape(40, 3), whole, rtol=0, atol=1e-15)
    np.testing.assert_allclose(pair.command(y, u_m)[7], pair.command(y[7], u_m[7]), atol=1e-15)
    big = pair.predict_bearings(np.full((5, 3), 3.1), np.zeros((5, 2)), np.full(5, 5.0))
    assert (np.abs(big) <= math.pi).all(), "beliefs stay wrapped"
