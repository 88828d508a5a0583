"""The online, closed-loop learning loop (mentaltrack.learners.online).

Oracles: the world against iterating the model's own ``f`` and ``g`` and the
camera's own ``observe``; a run alone against the same run in a batch, and an
interrupted loop against an uninterrupted one (``np.array_equal``); a world
that only replays what the robot sensed (the loop cannot read anything else);
a known inverse model whose commands are recovered from the recorded stream;
the gradients of the online kernels against PyTorch autograd.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mentaltrack.dynamics import PAN, TURRET, stage
from mentaltrack.learners import (
    DistalTeacher,
    OnlineExperience,
    OnlineLearning,
    OnlineState,
    Sensed,
    StopRule,
    World,
)
from mentaltrack.sensors import Camera
from mentaltrack.tasks import ThreeCupsScene

SCENE = ThreeCupsScene()
MODEL = SCENE.robot_model()
SHORT = OnlineExperience(episode_steps=60)


def _paper(**kw):
    base = dict(forward_stop=StopRule(max_steps=300), inverse_stop=StopRule(max_steps=200))
    base.update(kw)
    return DistalTeacher.preset("paper", **base)


def _library(**kw):
    base = dict(forward_stop=StopRule(max_steps=300, units="scaled"),
                inverse_stop=StopRule(max_steps=200, units="scaled"), batch_size=8, replay=500)
    base.update(kw)
    return DistalTeacher.preset("library", **base)


# ------------------------------------------------------------------ the world
def test_the_world_is_the_model_and_the_camera():
    """Base path, joints and detections: iterating RobotModel.f / g and Camera.observe."""
    world = World(MODEL, [stage(2), stage(3)], [4, 5], SHORT)
    ws, sensed = world.start()
    x = ws.state()
    rng = np.random.default_rng(0)
    for n in range(SHORT.episode_steps - 1):
        u_v = rng.uniform(-1.5, 1.5, 2)
        ep = ws.episode
        share = ep.body_share
        u = np.concatenate([ep.executed[:, n], (share * u_v)[:, None],
                            ((1 - share) * u_v)[:, None], np.zeros((2, 1))], axis=-1)
        x = MODEL.f(x, u)
        ws, sensed = world.step(ws, u_v)
        np.testing.assert_allclose(ws.state(), x, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(sensed.joints, x[:, [TURRET, PAN]])
        # the camera's own rule (Camera.observe) on the same noise
        z = ep.noise[:, n + 1]
        det = sensed.detections
        for r in range(2):
            ref = Camera(MODEL).observe(x[r], _Replay(z[r]))
            np.testing.assert_allclose(det.bearing[r], ref.bearing, rtol=0, atol=1e-9)
            np.testing.assert_allclose(det.range[r], ref.range, rtol=0, atol=1e-9)
            np.testing.assert_array_equal(det.valid[r], ref.valid)
    assert np.abs(ws.state()[:, :2] - ws.episode.base[:, 0, :2]).max() > 0.1  # it moved


class _Replay(np.random.Generator):
    """A Generator whose standard_normal returns given draws (the camera's noise)."""

    def __init__(self, z):
        super().__init__(np.random.PCG64(0))
        self._z = z

    def standard_normal(self, size=None, dtype=np.float64, out=None):
        return self._z.reshape(size)


def test_episodes_start_with_the_target_centred_and_labelled():
    world = World(MODEL, 1, [0, 1, 2], SHORT)
    ws, sensed = world.start()
    assert sensed.detections is None and sensed.restart is not None
    true = MODEL.bearing(ws.state())
    assert np.abs(true[:, 0]).max() < 1e-12  # the target centred
    np.testing.assert_allclose(sensed.restart.bearing, true, atol=0.02)
    for _ in range(SHORT.episode_steps):
        ws, sensed = world.step(ws, np.zeros(3))
    assert sensed.restart is not None and sensed.detections is not None
    assert ws.episode.start == SHORT.episode_steps


def test_the_efference_copy_exists_only_for_self_produced_locomotion():
    world = World(MODEL, [stage(1), stage(2), stage(3)], [0, 0, 0], SHORT)
    ws, sensed = world.start()
    for _ in range(5):
        np.testing.assert_array_equal(sensed.efference_copy[:2], 0.0)
        assert np.abs(sensed.efference_copy[2]).max() > 0
        np.testing.assert_array_equal(sensed.efference_copy[2], ws.episode.locomotion[2, ws.step])
        ws, sensed = world.step(ws, np.zeros(3))
    assert sensed.self_produced.tolist() == [False, False, True]
    # common random numbers: the same seed drives the same path in every stage
    np.testing.assert_array_equal(ws.episode.base[0], ws.episode.base[2])


def test_a_schedule_draws_who_moves_and_the_body_share_per_episode():
    seen = []

    def schedule(steps):
        seen.append(steps.copy())
        return np.where(steps < 60, 0.0, 1.0), np.full(steps.shape, 0.25)

    world = World(MODEL, 3, [0, 1], SHORT, schedule=schedule)
    ws, sensed = world.start()
    assert not sensed.self_produced.any() and np.all(sensed.body_share == 0.25)
    for _ in range(SHORT.episode_steps):
        ws, sensed = world.step(ws, np.zeros(2))
    assert sensed.self_produced.all() and [s.tolist() for s in seen] == [[0, 0], [60, 60]]
    with pytest.raises(ValueError, match="schedule"):
        World(MODEL, 3, [0], SHORT, schedule=lambda s: (2.0, 0.5)).start()


def test_world_arguments_are_checked():
    with pytest.raises(TypeError, match="model"):
        World("robot", 3, [0])
    with pytest.raises(TypeError, match="config"):
        World(MODEL, 3, [0], {"episode_steps": 10})
    with pytest.raises(ValueError, match="gaze_rate"):
        World(MODEL, 3, [0, 1]).step(World(MODEL, 3, [0, 1]).start()[0], np.zeros(3))
    with pytest.raises(ValueError, match="gaze"):
        OnlineExperience(gaze="wander")
    with pytest.raises(ValueError, match="episode_steps"):
        OnlineExperience(episode_steps=1)
    with pytest.raises(ValueError, match="radius_range"):
        OnlineExperience(radius_range=(2.0, 1.0))


# ------------------------------------------------------ batch, resume, record
@pytest.mark.parametrize("make", [_paper, _library], ids=["paper", "library"])
def test_a_run_alone_equals_the_run_in_a_batch(make):
    abilities = [stage(1), stage(3), stage(2), stage(3)]
    full = make().fit(World(MODEL, abilities, [0, 1, 2, 3], SHORT))
    for r in (0, 1, 3):
        alone = make().fit(World(MODEL, abilities[r], [r], SHORT))
        assert np.array_equal(alone.forward_weights_[0], full.forward_weights_[r])
        assert np.array_equal(alone.inverse_weights_[0], full.inverse_weights_[r])
        assert np.array_equal(alone.result_.steps[0], full.result_.steps[r])


@pytest.mark.parametrize("make", [_paper, _library], ids=["paper", "library"])
def test_an_interrupted_loop_continues_bit_for_bit(make):
    loop = OnlineLearning(make(phases="concurrent"), World(MODEL, [1, 3], [7, 8], SHORT))
    start = loop.start()
    a = loop.advance(loop.advance(start, 71), 150)
    b = loop.advance(start, 221)
    for name in ("forward_weights", "inverse_weights", "steps", "count", "memory_size"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.step == b.step == 221
    # the state given is left unchanged, so it can be continued again
    c = loop.advance(start, 221)
    assert np.array_equal(c.forward_weights, b.forward_weights)
    # advancing to the end equals fit
    end = loop.advance(b)
    fitted = make(phases="concurrent").fit(World(MODEL, [1, 3], [7, 8], SHORT))
    assert end.done and np.array_equal(end.forward_weights, fitted.forward_weights_)


class _ReplayWorld(World):
    """A world without any true state: it replays what the robot sensed, nothing else.

    Its state is a bare step counter; every command must be the one recorded; its
    model has the robot's parameters but cups somewhere else, so nothing of the
    scene's geometry is there to be read either.
    """

    def __init__(self, world, sensed, commands):
        from mentaltrack.dynamics import RobotModel

        for f in dataclasses.fields(World):
            object.__setattr__(self, f.name, getattr(world, f.name))
        elsewhere = RobotModel(world.model.params, np.array([[5.0, 1.0], [6.0, -2.0],
                                                             [7.0, 0.5]]))
        object.__setattr__(self, "model", elsewhere)
        object.__setattr__(self, "camera", dataclasses.replace(world.camera, model=elsewhere))
        object.__setattr__(self, "_sensed", sensed)
        object.__setattr__(self, "_commands", commands)

    def _episode(self, step):  # pragma: no cover - must never be reached
        raise AssertionError("the loop asked the replay world to simulate")

    def start(self):
        return 0, self._sensed[0]

    def step(self, state, gaze_rate):
        np.testing.assert_array_equal(gaze_rate, self._commands[state])
        return state + 1, self._sensed[state + 1]


class _Recorder(World):
    """The real world, keeping what it gives the robot and the commands it gets."""

    def __init__(self, world):
        for f in dataclasses.fields(World):
            object.__setattr__(self, f.name, getattr(world, f.name))
        for k in ("_wide", "_m", "_dt", "_half_fov", "_rate_max", "_joint_lo", "_joint_hi"):
            object.__setattr__(self, k, getattr(world, k))
        object.__setattr__(self, "log", ([], []))

    def start(self):
        ws, sensed = super().start()
        self.log[0].append(sensed)
        return ws, sensed

    def step(self, state, gaze_rate):
        ws, sensed = super().step(state, gaze_rate)
        self.log[0].append(sensed)
        self.log[1].append(np.array(gaze_rate))
        return ws, sensed


@pytest.mark.parametrize("learning", ["performance", "predicted"])
def test_the_loop_uses_only_what_the_robot_senses(learning):
    """Run against a world that holds nothing but the recorded Sensed: same weights."""
    world = World(MODEL, [stage(3), stage(1)], [3, 4], SHORT)
    recorder = _Recorder(world)
    teacher = _paper(distal_error=learning)
    real = teacher.fit(recorder)
    sensed, commands = recorder.log
    assert all(isinstance(s, Sensed) for s in sensed)
    replay = _ReplayWorld(world, sensed, commands)
    again = _paper(distal_error=learning).fit(replay)
    assert np.array_equal(again.forward_weights_, real.forward_weights_)
    assert np.array_equal(again.inverse_weights_, real.inverse_weights_)
    # what the robot sensed carries no true state: unlabelled detections, joints, copies
    names = {f.name for f in dataclasses.fields(Sensed)}
    assert names == {"detections", "joints", "efference_copy", "self_produced", "body_share",
                     "gaze_limit", "restart", "restart_joints"}


def test_the_gaze_during_learning_is_the_inverse_models_own_command():
    """A known inverse model, frozen, drives the gaze: its commands come back from the stream."""
    known = _paper().fit(World(MODEL, 3, [11], SHORT)).pairs_[0]
    teacher = _paper(phases="concurrent", explore_std=0.0, forward_lr=1e-300,
                     inverse_lr=1e-300, warm_start=1.0)
    loop = OnlineLearning(teacher, World(MODEL, 3, [12], SHORT), init=[known])
    state, stream = loop.record(loop.start(), 150)
    assert np.array_equal(state.inverse_weights[0], known.inverse_weights)  # frozen
    assert (stream.driver == "inverse").all() and stream.gaze_rate.shape == (1, 150)
    assert np.abs(stream.efference_copy).max() > 0  # stage 3: the efference copy is an input
    limit = World(MODEL, 3, [12]).gaze_limit(stage(3).body_share)
    recovered = np.clip(known.command(stream.bearing[0], stream.efference_copy[0]),
                        -limit, limit)
    np.testing.assert_allclose(stream.gaze_rate[0], recovered, rtol=0, atol=1e-12)
    np.testing.assert_allclose(stream.inverse_command[0], known.command(
        stream.bearing[0], stream.efference_copy[0]), rtol=0, atol=1e-12)
    # in phase 1 the gaze babbles: not the inverse model's
    loop = OnlineLearning(_paper(), World(MODEL, 3, [12], SHORT))
    _, stream = loop.record(loop.start(), 20)
    assert (stream.driver == "babble").all()
    assert not np.allclose(stream.gaze_rate, stream.inverse_command)


def test_with_the_head_still_the_gaze_stops_after_babbling():
    still = OnlineExperience(episode_steps=60, gaze="still")
    loop = OnlineLearning(_paper(forward_stop=StopRule(max_steps=30)),
                          World(MODEL, 3, [0], still))
    state, stream = loop.record(loop.start(), 50)
    assert (stream.driver[0, :30] == "babble").all() and (stream.driver[0, 30:] == "still").all()
    np.testing.assert_array_equal(stream.gaze_rate[0, 30:], 0.0)


def test_the_stop_rule_in_rad2_and_the_reference_errors():
    t = _paper(forward_stop=StopRule(max_steps=5000), inverse_stop=StopRule(max_steps=3000))
    t.fit(World(MODEL, 3, [0, 1], OnlineExperience()))
    res, ref = t.result_, t.reference_errors_
    assert res.forward.converged.all() and (res.forward.steps < 5000).all()
    # the error at the stop is what the rule asked, well above the camera's floor and well
    # below predicting no change
    assert (res.forward.final_error < 5e-4).all()
    assert ref["noise_floor"] == pytest.approx(2 * np.radians(0.2) ** 2)
    assert (ref["identity"] > 1.5 * 5e-4).all() and (ref["identity"] < 5e-3).all()
    # the inverse model's training starts where the forward model's ends
    assert (res.inverse.steps > 0).all() and res.inverse.converged.all()


def test_a_network_that_never_sees_its_target_never_stops_early():
    """A run whose camera sees nothing: no learning step, the budget ends the phase."""
    blind = Camera(MODEL, field_of_view=1e-6)
    t = _paper(forward_stop=StopRule(max_steps=40), inverse_stop=StopRule(max_steps=30))
    t.fit(World(MODEL, 3, [0], SHORT, camera=blind))
    assert t.result_.n_samples.tolist() == [[0, 0]]
    assert t.result_.steps.tolist() == [[40, 30]] and not t.result_.forward.converged.any()


def test_online_arguments_are_checked():
    with pytest.raises(TypeError, match="world"):
        OnlineLearning(_paper(), "world")
    with pytest.raises(TypeError, match="teacher"):
        OnlineLearning("teacher", World(MODEL, 3, [0]))
    loop = OnlineLearning(_paper(), World(MODEL, 3, [0]))
    with pytest.raises(TypeError, match="state"):
        loop.advance("state")
    with pytest.raises(ValueError, match="steps"):
        loop.advance(loop.start(), -1)
    with pytest.raises(ValueError, match="runs"):
        OnlineLearning(_paper(), World(MODEL, 3, [0, 1])).advance(loop.start(), 1)
    with pytest.raises(ValueError, match="replay"):
        OnlineLearning(_library(batch_size=64, replay=10), World(MODEL, 3, [0]))
    with pytest.raises(TypeError, match="init"):
        OnlineLearning(_paper(), World(MODEL, 3, [0]), init=[None])
    assert isinstance(loop.start(), OnlineState)


# ------------------------------------------------------------- the gradients
def _kernel_case(residual, shortcut, distal_error, seed=0):
    import torch

    t = DistalTeacher.preset("paper", residual=residual, shortcut=shortcut,
                             distal_error=distal_error)
    world = World(MODEL, 3, [seed])
    loop = OnlineLearning(t, world)
    rng = np.random.default_rng(seed)
    wf = loop.spec.forward_layout.init(rng)[None] + 0.3 * rng.standard_normal(
        (1, loop.spec.forward_layout.size))
    wi = loop.spec.inverse_layout.init(rng)[None] + 0.3 * rng.standard_normal(
        (1, loop.spec.inverse_layout.size))
    return torch, loop, wf, wi, rng


@pytest.mark.parametrize("residual, shortcut", [(False, False), (True, True)])
def test_the_forward_kernel_is_the_masked_squared_error_of_the_torch_module(residual, shortcut):
    torch, loop, wf, wi, rng = _kernel_case(residual, shortcut, "performance")
    k = loop._k
    y0 = rng.uniform(-0.4, 0.4, (1, 3))
    y1 = y0 + rng.normal(0, 0.05, (1, 3))
    vis0, vis1 = np.array([[True, True, False]]), np.array([[True, False, False]])
    x_i = k.inverse_inputs(y0, rng.normal(0, 0.2, (1, 2)))
    sample = k.sample(x_i, np.array([0.3]), y0, vis0, y1, vis1)
    step = k.forward(wf, sample[:, None])
    # autograd: only cup 0 (seen at both frames) counts
    pair = loop.pairs(_with_weights(loop, wf, wi))[0]
    fm = pair.forward_module()
    x = torch.tensor(sample[:, :6], requires_grad=False)
    target = torch.tensor(sample[:, 6:9])
    loss = ((fm.core(x) - target)[:, 0] ** 2).sum()
    loss.backward()
    np.testing.assert_allclose(step.grad[0], fm.flat_weights(grads=True), rtol=1e-10, atol=1e-12)
    assert step.learn.tolist() == [True]
    np.testing.assert_allclose(step.error, float(loss.detach()) * pair.scaling.output_scale[0] ** 2)


@pytest.mark.parametrize("distal_error", ["performance", "predicted"])
@pytest.mark.parametrize("residual, shortcut", [(False, False), (True, True)])
def test_the_inverse_kernel_is_the_distal_teachers_gradient(distal_error, residual, shortcut):
    torch, loop, wf, wi, rng = _kernel_case(residual, shortcut, distal_error)
    k = loop._k
    y0 = rng.uniform(-0.3, 0.3, (1, 3))
    u_m = rng.normal(0, 0.2, (1, 2))
    x_i = k.inverse_inputs(y0, u_m)
    y1 = y0 + 0.01
    vis = np.ones((1, 3), bool)
    sample = k.sample(x_i, np.array([0.1]), y0, vis, y1, vis)
    step = k.inverse(wi, wf, x_i, sample[:, None], y1, vis)
    pair = loop.pairs(_with_weights(loop, wf, wi))[0]
    fm, im = pair.forward_module(), pair.inverse_module()
    for p in fm.parameters():
        p.requires_grad_(False)
    y, um = torch.tensor(y0), torch.tensor(u_m)
    u = im(y, um)
    if distal_error == "predicted":
        e = fm(y, um, u)[:, 0] - pair.desired_bearing
        loss = (e / float(pair.scaling.output_scale[0])) ** 2
    else:  # the world's error is a constant; its gradient is carried by J = dF/du
        e_obs = (y1[0, 0] - pair.desired_bearing) / pair.scaling.output_scale[0]
        loss = 2 * e_obs * fm(y, um, u)[:, 0] / float(pair.scaling.output_scale[0])
    loss.sum().backward()
    np.testing.assert_allclose(step.grad[0], im.flat_weights(grads=True), rtol=1e-9, atol=1e-12)


def _with_weights(loop, wf, wi):
    s = loop.start()
    return dataclasses.replace(s, forward_weights=wf, inverse_weights=wi)


def test_torch_and_numpy_forward_models_agree_near_pi():
    """Issue 13: both wrap (or neither); here both do."""
    import torch

    pair = _library().fit(World(MODEL, 3, [0], SHORT)).pairs_[0]  # residual: y + change
    rng = np.random.default_rng(3)
    y = np.pi - rng.uniform(0, 0.02, (200, 3)) * rng.choice([-1, 1], (200, 1))
    y = (y + np.pi) % (2 * np.pi) - np.pi  # bearings just either side of +-pi
    u_m, u_v = rng.normal(0, 0.2, (200, 2)), rng.normal(0, 1.0, 200)
    ref = pair.predict_bearings(y, u_m, u_v)
    with torch.no_grad():
        out = pair.forward_module()(torch.tensor(y), torch.tensor(u_m), torch.tensor(u_v))
    d = np.abs(out.numpy() - ref)
    assert np.minimum(d, 2 * np.pi - d).max() < 1e-12  # the same angles...
    assert d.max() < 1e-12                              # ...in the same branch
    assert (np.abs(ref) <= np.pi).all()


# ------------------------------------------------------------------ the Must show
@pytest.mark.parametrize("k", [1, 2, 3])
def test_the_paper_preset_meets_the_criterion_in_rad2(k):
    """Default noise, 10 runs: the forward model meets 0.0005 rad² before the budget in >= 8."""
    t = DistalTeacher.preset("paper").fit(World(MODEL, stage(k), list(range(10))))
    res = t.result_
    assert res.forward.converged.sum() >= 8, res.forward.steps
    assert (res.forward.steps[res.forward.converged] < 50_000).all()
    assert (res.forward.final_error[res.forward.converged] < 5e-4).all()


def test_online_learning_shows_its_progress(capsys):
    _paper(progress=True, forward_stop=StopRule(max_steps=300)).fit(World(MODEL, 1, [0], SHORT))
    assert "online learning" in capsys.readouterr().err
