"""The memory models: rollout training (BPTT) and the Elman forward model.

Oracles:

- the gradient of the K-step rollout loss (PyTorch autograd, back-propagation
  through time) equals central finite differences of the same loss computed
  by a second implementation (NumPy, :meth:`LearnedPair.predict_bearings`
  iterated), through a 3-step rollout; the gradient that stops at each step
  (no back-propagation through time) does not;
- an Elman network built from a feed-forward forward model, with the mask all
  ones and the context unused, *is* that model (a construction, exact);
- the Elman loss of PyTorch equals the NumPy recurrence of
  :meth:`ElmanNetwork.step`, and its gradient equals finite differences;
- a run's trained weights are the same alone or in a batch, and twice;
- windows never cross the start of an episode.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mentaltrack.dynamics import RobotParams, stage, wrap_angle
from mentaltrack.learners import (
    DistalTeacher,
    ElmanModel,
    ElmanNetwork,
    ElmanSpec,
    ElmanTeacher,
    LearnedPair,
    NetworkSpec,
    OnlineExperience,
    OnlineLearning,
    RolloutModel,
    RolloutTeacher,
    Scaling,
    Sequences,
    StopRule,
    World,
    length_schedule,
    rollout_loss,
)
from mentaltrack.tasks import ThreeCupsScene

torch = pytest.importorskip("torch")

PARAMS = RobotParams()
FOV = math.radians(48.8)


def _pair(seed: int, residual: bool, shortcut: bool) -> LearnedPair:
    spec = NetworkSpec(residual=residual, shortcut=shortcut)
    g = np.random.default_rng(seed)
    wf = spec.forward_layout.init(g)
    if shortcut:  # the shortcut starts at zero: give it weight so that it is tested
        wf = wf + g.normal(0.0, 0.1, wf.shape)
    sc = Scaling.from_limits(3, PARAMS, FOV, residual=residual)
    return LearnedPair(spec, wf, spec.inverse_layout.init(g), sc, stage(3))


def _sequences(seed: int, runs: int = 2, rows: int = 40, link_every: int = 13) -> Sequences:
    g = np.random.default_rng(seed)
    link = np.ones(rows, dtype=bool)
    link[link_every - 1 :: link_every] = False
    link[-1] = False
    return Sequences(
        g.normal(0.0, 0.3, (runs, rows, 3)),
        g.random((runs, rows, 3)) < 0.8,
        g.normal(0.0, 0.2, (runs, rows, 2)),
        g.normal(0.0, 0.3, (runs, rows)),
        link,
    )


def _numpy_rollout_loss(pair: LearnedPair, weights: np.ndarray, window: dict, r: int) -> float:
    """The rollout loss of run ``r`` by iterating ``LearnedPair.predict_bearings`` (NumPy)."""
    p = pair.with_weights(weights, pair.inverse_weights)
    y = window["bearing"][r, :, 0]
    k_steps = window["gaze_rate"].shape[-1]
    total = np.zeros(y.shape[0])
    for k in range(k_steps):
        y = p.predict_bearings(y, window["efference_copy"][r, :, k], window["gaze_rate"][r, :, k])
        e = wrap_angle(y - window["bearing"][r, :, k + 1])
        v = window["visible"][r, :, k + 1]
        total += (v * e * e).sum(-1) / np.maximum(v.sum(-1), 1)
    return float((total / k_steps).mean())


@pytest.mark.parametrize("residual,shortcut", [(False, False), (True, True), (False, True)])
def test_rollout_gradient_equals_finite_differences_through_a_3_step_rollout(residual, shortcut):
    pairs = [_pair(1, residual, shortcut), _pair(2, residual, shortcut)]
    seq = _sequences(3)
    g = np.random.default_rng(4)
    starts = seq.starts(3)
    window = seq.windows(np.stack([starts[g.integers(0, starts.size, 5)] for _ in pairs]), 3)
    theta = np.stack([p.forward_weights for p in pairs])
    w = torch.tensor(theta, requires_grad=True)
    loss = rollout_loss(pairs, w, window)
    loss.sum().backward()
    grad = w.grad.numpy()
    # the two implementations agree on the loss itself
    for r in range(2):
        assert loss[r].item() == pytest.approx(_numpy_rollout_loss(pairs[r], theta[r], window, r),
                                               rel=1e-12)
    # central finite differences of the NumPy loss, every weight of run 0
    h = 1e-6
    fd = np.empty(theta.shape[1])
    for i in range(theta.shape[1]):
        up, down = theta[0].copy(), theta[0].copy()
        up[i] += h
        down[i] -= h
        fd[i] = (_numpy_rollout_loss(pairs[0], up, window, 0)
                 - _numpy_rollout_loss(pairs[0], down, window, 0)) / (2 * h)
    scale = np.abs(fd).max()
    assert scale > 1e-4
    np.testing.assert_allclose(grad[0], fd, rtol=1e-5, atol=1e-7 * scale)
    # run 1's gradient is its own (the batch does not mix runs)
    assert not np.allclose(grad[0], grad[1])
    # without back-propagation through time (each step's input detached) it is another gradient
    from mentaltrack.learners.rollout import _forward, _torch_scaling

    w2 = torch.tensor(theta, requires_grad=True)
    sc = _torch_scaling(pairs, w2.dtype)
    y = torch.as_tensor(window["bearing"][:, :, 0])
    total = 0.0
    for k in range(3):
        y = _forward(pairs, w2, sc, y.detach(), torch.as_tensor(window["efference_copy"][:, :, k]),
                     torch.as_tensor(window["gaze_rate"][:, :, k]))
        e = wrap_angle(y - torch.as_tensor(window["bearing"][:, :, k + 1]))
        v = torch.as_tensor(window["visible"][:, :, k + 1], dtype=w2.dtype)
        total = total + (v * e * e).sum(-1) / v.sum(-1).clamp(min=1.0)
    (total / 3).mean(-1).sum().backward()
    assert np.abs(w2.grad.numpy()[0] - fd).max() > 1e-3 * scale


def test_rollout_of_one_step_is_the_one_step_error():
    pair = _pair(5, False, False)
    seq = _sequences(6, runs=1)
    starts = seq.starts(1)[None, :8]
    window = seq.windows(starts, 1)
    loss = rollout_loss([pair], torch.tensor(pair.forward_weights[None]), window).item()
    pred = pair.predict_bearings(window["bearing"][0, :, 0], window["efference_copy"][0, :, 0],
                                 window["gaze_rate"][0, :, 0])
    e = wrap_angle(pred - window["bearing"][0, :, 1])
    v = window["visible"][0, :, 1]
    assert loss == pytest.approx(float(((v * e * e).sum(-1) / np.maximum(v.sum(-1), 1)).mean()),
                                 rel=1e-12)


def test_windows_stay_in_one_episode_and_carry_the_rows():
    seq = _sequences(7, rows=40, link_every=13)
    for k in (1, 5, 12):
        for n in seq.starts(k):
            assert seq.link[n : n + k].all()
    assert seq.starts(12).size == 3 and seq.starts(13).size == 0
    w = seq.windows(seq.starts(5)[None, :2].repeat(2, axis=0), 5)
    n = seq.starts(5)[1]
    np.testing.assert_array_equal(w["bearing"][1, 1], seq.bearing[1, n : n + 6])
    np.testing.assert_array_equal(w["gaze_rate"][0, 1], seq.gaze_rate[0, n : n + 5])
    with pytest.raises(ValueError, match="starts"):
        seq.windows(np.array([[11], [11]]), 5)  # crosses the end of the first episode
    with pytest.raises(ValueError, match="link"):
        Sequences(seq.bearing, seq.visible, seq.efference_copy, seq.gaze_rate,
                  np.ones(40, dtype=bool))


def test_sequences_from_experience_and_from_stream():
    from mentaltrack.learners import ExperienceConfig, generate_experience

    model = ThreeCupsScene().robot_model()
    exp = generate_experience(model, [1, 3], [0, 1], ExperienceConfig(n_episodes=2, n_steps=20))
    seq = Sequences.from_experience(exp)
    assert seq.n_rows == 42 and seq.starts(20).tolist() == [0, 21]
    np.testing.assert_array_equal(seq.efference_copy[0], 0.0)  # stage 1: carried, no copy
    np.testing.assert_array_equal(seq.efference_copy[1, :20], exp.locomotion[1, 0])
    np.testing.assert_array_equal(seq.bearing[1, 21:], exp.bearings[1, 1])


def _online(runs: int = 2):
    model = ThreeCupsScene().robot_model()
    teacher = DistalTeacher.preset("paper", forward_stop=StopRule(max_steps=60),
                                   inverse_stop=StopRule(max_steps=40))
    world = World(model, 3, list(range(runs)), OnlineExperience(episode_steps=50))
    return teacher, world


def test_a_trained_robot_acts_on_without_learning():
    teacher, world = _online()
    loop = OnlineLearning(teacher, world)
    state = loop.advance(loop.start())
    assert state.done
    after, stream = loop.record(state, 120, learn=False)
    assert stream.steps.tolist() == list(range(state.step, state.step + 120))
    np.testing.assert_array_equal(after.forward_weights, state.forward_weights)
    np.testing.assert_array_equal(after.inverse_weights, state.inverse_weights)
    np.testing.assert_array_equal(after.steps, state.steps)
    assert set(stream.driver.ravel()) == {"inverse"}
    assert stream.restart.sum() == 120 // 50  # episodes of 50 steps go on
    again = loop.record(state, 120, learn=False)[1]  # the state was not changed: same stream
    np.testing.assert_array_equal(again.bearing, stream.bearing)
    seq = Sequences.from_stream(stream)
    assert seq.n_rows == 120 and not seq.link[-1]
    with pytest.raises(ValueError, match="steps"):
        loop.record(state, None, learn=False)
    with pytest.raises(TypeError, match="learn"):
        loop.record(state, 3, learn="no")


def test_rollout_teacher_is_batch_independent_and_deterministic():
    seq = _sequences(8, runs=3, rows=60, link_every=30)
    pairs = [_pair(i, False, False) for i in range(3)]
    kw = dict(horizon=4, steps=15, batch_size=4)
    all3 = RolloutTeacher(**kw).fit(seq, pairs, [10, 11, 12])
    one = RolloutTeacher(**kw).fit(
        Sequences(seq.bearing[1:2], seq.visible[1:2], seq.efference_copy[1:2],
                  seq.gaze_rate[1:2], seq.link), pairs[1:2], [11])
    np.testing.assert_array_equal(one.pairs_[0].forward_weights, all3.pairs_[1].forward_weights)
    again = RolloutTeacher(**kw).fit(seq, pairs, [10, 11, 12])
    for a, b in zip(all3.pairs_, again.pairs_, strict=True):
        np.testing.assert_array_equal(a.forward_weights, b.forward_weights)
        # the inverse model is not changed
    for p, q in zip(pairs, all3.pairs_, strict=True):
        np.testing.assert_array_equal(p.inverse_weights, q.inverse_weights)
        assert not np.array_equal(p.forward_weights, q.forward_weights)
    assert all3.result_.curve.shape == (3, 1)
    model = RolloutModel(pairs[0], all3.pairs_[0])
    assert model.pair.spec == model.base.spec
    with pytest.raises(ValueError, match="inverse model"):
        RolloutModel(pairs[0], pairs[1])


def test_rollout_teacher_refuses_bad_hyperparameters_before_work():
    seq = _sequences(9)
    pairs = [_pair(0, False, False)] * 2
    for kw, word in [({"horizon": 0}, "horizon"), ({"lr": -1.0}, "lr"),
                     ({"betas": (0.9, 1.5)}, "betas"), ({"horizon": 50}, "horizon"),
                     ({"max_grad_norm": 0.0}, "max_grad_norm"), ({"steps": 1.5}, "steps")]:
        with pytest.raises((ValueError, TypeError), match=word):
            RolloutTeacher(**kw).fit(seq, pairs, [0, 1])
    with pytest.raises(ValueError, match="seeds"):
        RolloutTeacher().fit(seq, pairs, [0])
    with pytest.raises(ValueError, match="no hyperparameter"):
        RolloutTeacher().set_params(k=3)


# ------------------------------------------------------------------ Elman
@pytest.mark.parametrize("shortcut", [False, True])
def test_elman_with_mask_ones_and_context_unused_is_the_feed_forward_model(shortcut):
    """A construction: not a tolerance on training."""
    pair = _pair(11, False, shortcut)
    net = ElmanNetwork.from_forward_model(pair)
    assert net.spec == ElmanSpec(3, 15, "tanh", shortcut)
    _, w_h, _ = net.spec.views(net.weights)
    assert not w_h.any()  # the hidden state is unused
    g = np.random.default_rng(12)
    y = g.normal(0.0, 0.4, (50, 3))
    u_m, u_v = g.normal(0.0, 0.2, (50, 2)), g.normal(0.0, 0.3, 50)
    for hidden in (np.zeros((50, 15)), g.normal(0.0, 1.0, (50, 15))):
        _, pred = net.step(hidden, y, np.ones((50, 3), dtype=bool), u_m, u_v)
        np.testing.assert_allclose(pred, pair.predict_bearings(y, u_m, u_v), rtol=0,
                                   atol=1e-14)
    # with context weights the hidden state matters: the reduction is not a coincidence
    theta = np.array(net.weights)
    theta[net.spec.sizes[0] : sum(net.spec.sizes[:2])] = g.normal(0.0, 0.3, 15 * 15)
    other = ElmanNetwork(net.spec, theta, net.scaling)
    _, pred = other.step(g.normal(0.0, 1.0, (50, 15)), y, np.ones((50, 3), dtype=bool), u_m,
                         u_v)
    assert np.abs(pred - pair.predict_bearings(y, u_m, u_v)).max() > 1e-3
    with pytest.raises(ValueError, match="residual"):
        ElmanNetwork.from_forward_model(_pair(1, True, True))


def _elman_numpy_loss(net: ElmanNetwork, window: dict, see: np.ndarray, r: int) -> float:
    b_all = window["bearing"][r]
    v_all = window["visible"][r]
    length = window["gaze_rate"].shape[-1]
    h = np.zeros((b_all.shape[0], net.spec.hidden))
    total = np.zeros(b_all.shape[0])
    for k in range(length):
        shown = (k < see[r])[:, None] & v_all[:, k]
        h, pred = net.step(h, b_all[:, k], shown, window["efference_copy"][r, :, k],
                           window["gaze_rate"][r, :, k])
        e = wrap_angle(pred - b_all[:, k + 1])
        v = v_all[:, k + 1]
        total += (v * e * e).sum(-1) / np.maximum(v.sum(-1), 1)
    return float((total / length).mean())


def test_elman_loss_is_the_numpy_recurrence_and_its_gradient_is_finite_differences():
    from mentaltrack.learners.elman import _window_loss

    spec = ElmanSpec(hidden=6)
    sc = Scaling.from_limits(3, PARAMS, FOV, residual=False)
    g = np.random.default_rng(13)
    theta = np.stack([spec.init(g) for _ in range(2)])
    for r in range(2):  # the shortcut starts at zero: give it weight so that it is tested
        _, _, w_o = spec.views(theta[r])
        w_o[spec.hidden : spec.hidden + spec.n_in] += g.normal(0.0, 0.1, (spec.n_in, 3))
    seq = _sequences(14)
    starts = seq.starts(4)
    window = seq.windows(np.stack([starts[g.integers(0, starts.size, 3)] for _ in range(2)]), 4)
    see = np.array([[1, 2, 4], [1, 1, 3]])
    w = torch.tensor(theta, requires_grad=True)
    loss = _window_loss(spec, sc, w, window, see)
    loss.sum().backward()
    nets = [ElmanNetwork(spec, theta[r], sc) for r in range(2)]
    for r in range(2):
        assert loss[r].item() == pytest.approx(_elman_numpy_loss(nets[r], window, see, r),
                                               rel=1e-12)
    h = 1e-6
    fd = np.empty(spec.size)
    for i in range(spec.size):
        up, down = theta[1].copy(), theta[1].copy()
        up[i] += h
        down[i] -= h
        fd[i] = (_elman_numpy_loss(ElmanNetwork(spec, up, sc), window, see, 1)
                 - _elman_numpy_loss(ElmanNetwork(spec, down, sc), window, see, 1)) / (2 * h)
    scale = np.abs(fd).max()
    np.testing.assert_allclose(w.grad.numpy()[1], fd, rtol=1e-5, atol=1e-7 * scale)


def test_length_schedules():
    small = length_schedule(12, 8, 64)
    assert small.tolist() == [8, 8, 8, 16, 16, 16, 32, 32, 32, 64, 64, 64]
    assert length_schedule(5, 8, 64, "full").tolist() == [64] * 5
    assert length_schedule(3, 10, 25).tolist() == [10, 20, 25]
    with pytest.raises(ValueError, match="start"):
        length_schedule(3, 9, 8)
    with pytest.raises(ValueError, match="schedule"):
        length_schedule(3, 1, 8, "big")


def test_elman_teacher_starting_small_full_and_equal_frames():
    seq = _sequences(15, runs=2, rows=80, link_every=40)
    sc = Scaling.from_limits(3, PARAMS, FOV, residual=False)
    kw = dict(hidden=5, start_length=4, max_length=32, steps=8, batch_size=3, record_every=2)
    small = ElmanTeacher(**kw).fit(seq, sc, [1, 2])
    assert small.result_.lengths.tolist() == [4, 8, 16, 32]
    full = ElmanTeacher(schedule="full", **kw).fit(seq, sc, [1, 2])
    assert full.result_.lengths.tolist() == [32] * 4 and full.result_.steps == 8
    equal = ElmanTeacher(schedule="full", equal_frames=True, **kw).fit(seq, sc, [1, 2])
    frames = (4 + 4 + 8 + 8 + 16 + 16 + 32 + 32)
    assert equal.result_.steps == round(frames / 32)
    # a run alone gets its weights of the batch, bit for bit; the same seeds the same weights
    alone = ElmanTeacher(**kw).fit(Sequences(seq.bearing[1:], seq.visible[1:],
                                             seq.efference_copy[1:], seq.gaze_rate[1:],
                                             seq.link), sc, [2])
    np.testing.assert_array_equal(alone.networks_[0].weights, small.networks_[1].weights)
    again = ElmanTeacher(**kw).fit(seq, sc, [1, 2])
    np.testing.assert_array_equal(again.networks_[0].weights, small.networks_[0].weights)
    # warm start from init continues from those weights
    cont = ElmanTeacher(**kw).fit(seq, sc, [1, 2], init=small.networks_)
    assert not np.array_equal(cont.networks_[0].weights, small.networks_[0].weights)
    with pytest.raises(ValueError, match="init"):
        ElmanTeacher(**{**kw, "hidden": 6}).fit(seq, sc, [1, 2], init=small.networks_)


def test_elman_teacher_refuses_bad_hyperparameters_before_work():
    seq = _sequences(16)
    sc = Scaling.from_limits(3, PARAMS, FOV, residual=False)
    for kw, word in [({"schedule": "big"}, "schedule"), ({"start_length": 0}, "start_length"),
                     ({"start_length": 9, "max_length": 8}, "start_length"),
                     ({"vision_steps": (3, 1)}, "vision_steps"), ({"hidden": 0}, "hidden"),
                     ({"start_length": 20}, "start_length"), ({"lr": 0.0}, "lr"),
                     ({"equal_frames": 1}, "equal_frames")]:
        with pytest.raises((ValueError, TypeError), match=word):
            ElmanTeacher(**kw).fit(seq, sc, [0, 1])
    with pytest.raises(ValueError, match="scaling"):
        ElmanTeacher().fit(seq, Scaling.from_limits(2, PARAMS, FOV, residual=False), [0, 1])


def test_elman_model_checks_its_parts():
    pair = _pair(0, False, False)
    net = ElmanNetwork(ElmanSpec(), ElmanSpec().init(np.random.default_rng(0)),
                       Scaling.from_limits(3, PARAMS, FOV, residual=False))
    assert ElmanModel(pair, net).network is net
    with pytest.raises(TypeError, match="network"):
        ElmanModel(pair, pair)
    with pytest.raises(ValueError, match="weights"):
        ElmanNetwork(ElmanSpec(), np.zeros(3), net.scaling)
    with pytest.raises(ValueError, match="visible"):
        net.step(net.initial_hidden(), np.zeros(3), np.ones(3), np.zeros(2), 0.0)
