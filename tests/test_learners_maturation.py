"""Training conditions and gradual development in the online loop (issue 10).

Oracles: the curves against their closed forms and a brute-force search of the
mature step; the world's per-episode shares against the curves evaluated at
each episode's start; who moves the robot against the efference copy it gets;
the stop rule's start at maturity against a loop without maturation; the
loop's ``experience`` against stepping it one step at a time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mentaltrack.dynamics import stage
from mentaltrack.learners import (
    DistalTeacher,
    Maturation,
    OnlineExperience,
    OnlineLearning,
    StopRule,
    World,
)
from mentaltrack.tasks import ThreeCupsScene

MODEL = ThreeCupsScene().robot_model()
SHORT = OnlineExperience(episode_steps=50)


def _sigmoid(z):
    return 1.0 / (1.0 + math.exp(-z))


@pytest.mark.parametrize("m, w", [(0.0, 10.0), (300.0, 40.0), (2000.0, 500.0)])
def test_the_logistic_starts_at_zero_and_is_the_shifted_logistic(m, w):
    mat = Maturation(body_midpoint=m, self_midpoint=m, width=w)
    s = np.array([0.0, 1.0, m, m + w, 5 * m + 10 * w])
    s0 = _sigmoid(-m / w)
    want = [(_sigmoid((x - m) / w) - s0) / (1 - s0) for x in s]
    np.testing.assert_allclose(mat.progress(s, m), want, rtol=0, atol=1e-12)
    assert mat.progress(0.0, m) == 0.0
    grid = np.linspace(0, 10 * (m + w), 500)
    assert np.all(np.diff(mat.progress(grid, m)) >= 0)  # it grows


def test_linear_and_step_curves():
    lin = Maturation(100.0, 200.0, width=50.0, curve="linear")
    np.testing.assert_allclose(lin.progress([0, 50, 75, 100, 150, 400], 100.0),
                               [0, 0, 0.25, 0.5, 1, 1])
    step = Maturation(100.0, 200.0, width=50.0, curve="step")
    np.testing.assert_array_equal(step.progress([0, 99, 100, 1000], 100.0), [0, 0, 1, 1])


@pytest.mark.parametrize("curve", ["logistic", "linear", "step"])
@pytest.mark.parametrize("T", [50, 500])
def test_mature_step_is_the_first_episode_start_with_both_curves_mature(curve, T):
    mat = Maturation(body_midpoint=400.0, self_midpoint=900.0, width=120.0, curve=curve)
    got = mat.mature_step(T)
    n = 0
    while not all(mat.progress(n * T, m) >= 1 - mat.tolerance for m in (400.0, 900.0)):
        n += 1
    assert got == n * T


def test_shares_follow_the_mature_abilities():
    mat = Maturation(100.0, 300.0, width=30.0)
    p_self, body = mat.shares(np.array([0, 100, 10_000]), [stage(1), stage(2), stage(3)])
    # stage 1 never gets a body share nor self-locomotion; stage 2 no self-locomotion
    np.testing.assert_array_equal(p_self[:2], 0.0)
    assert body[0] == 0.0 and body[1] == pytest.approx(0.5 * mat.progress(100, 100.0))
    assert p_self[2] == pytest.approx(1.0) and body[2] == pytest.approx(0.5)


def test_the_world_draws_the_matured_shares_at_each_episode_start():
    mat = Maturation(body_midpoint=60.0, self_midpoint=110.0, width=20.0)
    world = World(MODEL, 3, list(range(40)), OnlineExperience(episode_steps=50, maturation=mat))
    ws, sensed = world.start()
    starts, shares, own = [], [], []
    for n in range(300):
        if n % 50 == 0:
            starts.append(n)
            shares.append(sensed.body_share.copy())
            own.append(sensed.self_produced.copy())
        ws, sensed = world.step(ws, np.zeros(40))
    for s, b, o in zip(starts, shares, own, strict=True):
        p_self, body = mat.shares(np.full(40, s), world.abilities)
        np.testing.assert_array_equal(b, body)
        # who moves: one draw per run and episode, with probability p_self
        p = p_self[0]
        assert abs(o.mean() - p) <= 4 * math.sqrt(p * (1 - p) / 40) + 1e-12, (s, o.mean(), p)
    assert not own[0].any() and own[-1].all() and shares[0].max() == 0.0
    assert 0.2 < own[2].mean() < 0.9  # half way (c(100) = 0.38): some runs move themselves
    assert world.mature_step == mat.mature_step(50)


def test_who_moves_the_robot_while_it_learns():
    passive = World(MODEL, stage(3), [0, 1], OnlineExperience(episode_steps=50,
                                                                 locomotion="passive"))
    active = World(MODEL, stage(1), [0, 1], OnlineExperience(episode_steps=50,
                                                                locomotion="active"))
    assert all(not a.self_locomotion and a.body_rotation for a in passive.abilities)
    assert all(a.self_locomotion and not a.body_rotation for a in active.abilities)
    (wp, sp), (wa, sa) = passive.start(), active.start()
    for _ in range(10):
        np.testing.assert_array_equal(sp.efference_copy, 0.0)
        np.testing.assert_array_equal(sa.efference_copy, wa.episode.locomotion[:, wa.step])
        wp, sp = passive.step(wp, np.zeros(2))
        wa, sa = active.step(wa, np.zeros(2))
    assert np.abs(wa.episode.locomotion).max() > 0
    # the same seeds drive the same path, whoever moves the robot
    np.testing.assert_array_equal(wp.episode.base, wa.episode.base)


def _loose(max_steps=400):
    """A stop rule every step meets: a network stops after `patience` learning steps."""
    rule = StopRule(threshold=1e3, patience=5, max_steps=max_steps)
    return DistalTeacher.preset("paper", forward_stop=rule, inverse_stop=rule)


def test_no_network_stops_before_the_abilities_are_mature():
    mat = Maturation(body_midpoint=60.0, self_midpoint=110.0, width=20.0)
    config = OnlineExperience(episode_steps=50, maturation=mat)
    world = World(MODEL, 3, [3, 4], config)
    mature = world.mature_step
    assert mature == 250  # c_self(200) = sigma(4.5) = 0.989 < 0.99; c_self(250) = sigma(7)
    loop = OnlineLearning(_loose(), world)
    s = loop.advance(loop.start())
    # forward: counts 5 steps from the mature step on (a cup is seen at every step here)
    assert s.steps[:, 0].tolist() == [mature + 5] * 2 and s.converged.all()
    plain = OnlineLearning(_loose(), World(MODEL, 3, [3, 4], SHORT))
    p = plain.advance(plain.start())
    assert p.steps[:, 0].tolist() == [5, 5]
    # the budget applies throughout: with a budget below maturity, it is the budget
    short = OnlineLearning(_loose(max_steps=120), world)
    q = short.advance(short.start())
    assert q.steps.tolist() == [[120, 120]] * 2 and not q.converged.any()


def test_a_maturing_world_without_maturation_is_the_plain_world_bit_for_bit():
    """A maturation already complete at step 0 (step curve at 0): the same weights as none."""
    done = Maturation(body_midpoint=0.0, self_midpoint=0.0, width=1.0, curve="step")
    t = DistalTeacher.preset("paper", forward_stop=StopRule(max_steps=120),
                             inverse_stop=StopRule(max_steps=80))
    a = OnlineLearning(t, World(MODEL, 3, [5], OnlineExperience(episode_steps=50,
                                                                 maturation=done)))
    b = OnlineLearning(t, World(MODEL, 3, [5], SHORT))
    sa, sb = a.advance(a.start()), b.advance(b.start())
    np.testing.assert_array_equal(sa.forward_weights, sb.forward_weights)
    np.testing.assert_array_equal(sa.inverse_weights, sb.inverse_weights)


@pytest.mark.parametrize("phases", ["sequential", "concurrent"])
def test_experience_is_the_step_at_which_each_run_stopped(phases):
    t = DistalTeacher.preset("paper", forward_stop=StopRule(max_steps=90),
                             inverse_stop=StopRule(max_steps=60, patience=3, threshold=5e-3),
                             phases=phases)
    loop = OnlineLearning(t, World(MODEL, [1, 3, 3], [0, 1, 2], SHORT))
    s = loop.start()
    stopped = [None] * 3
    while not s.done:
        s = loop.advance(s, 1)
        for r in range(3):
            if stopped[r] is None and not s.active[r].any():
                stopped[r] = s.step
        np.testing.assert_array_equal(
            loop.experience(s), [s.step if x is None else x for x in stopped])
    assert loop.experience(s).tolist() == stopped
    with pytest.raises(TypeError, match="state"):
        loop.experience("state")


def test_bad_arguments_name_the_parameter():
    for kw, exc, word in [
        (dict(body_midpoint=-1.0, self_midpoint=1.0), ValueError, "body_midpoint"),
        (dict(body_midpoint=1.0, self_midpoint=math.nan), ValueError, "self_midpoint"),
        (dict(body_midpoint=1.0, self_midpoint=1.0, width=0.0), ValueError, "width"),
        (dict(body_midpoint=1.0, self_midpoint=1.0, curve="cubic"), ValueError, "curve"),
        (dict(body_midpoint=1.0, self_midpoint=1.0, tolerance=1.0), ValueError, "tolerance"),
        (dict(body_midpoint="1", self_midpoint=1.0), TypeError, "body_midpoint"),
    ]:
        with pytest.raises(exc, match=word):
            Maturation(**kw)
    with pytest.raises(ValueError, match="locomotion"):
        OnlineExperience(locomotion="walk")
    with pytest.raises(TypeError, match="maturation"):
        OnlineExperience(maturation=3)
    with pytest.raises(TypeError, match="maturation"):
        OnlineExperience(maturation={"body_midpoint": 1.0, "speed": 2})
    assert OnlineExperience(maturation={"body_midpoint": 1.0, "self_midpoint": 2.0}
                            ).maturation == Maturation(1.0, 2.0)
    with pytest.raises(ValueError, match="schedule"):
        World(MODEL, 3, [0], OnlineExperience(maturation=Maturation(1.0, 2.0)),
              schedule=lambda s: (0.0, 0.0))


def test_to_dict_round_trips():
    mat = Maturation(10.0, 20.0, width=5.0, curve="linear")
    assert Maturation(**mat.to_dict()) == mat
    exp = OnlineExperience(locomotion="passive", maturation=mat)
    d = exp.to_dict()
    assert d["maturation"] == mat.to_dict() and d["locomotion"] == "passive"
    assert OnlineExperience(**{**d, "radius_range": tuple(d["radius_range"])}) == exp
