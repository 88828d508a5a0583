"""Training machinery: the stop rule, batch == alone bit for bit, curricula, warm starts.

Oracles: a scripted kernel whose errors are known (the stop rule and the loss
curves are exact functions of them); runs trained alone (a batch must give the
same weights, compared with ``np.array_equal``); function preservation of the
re-scaled weights (hypothesis).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mentaltrack.dynamics import stage
from mentaltrack.learners import (
    DistalTeacher,
    ExperienceConfig,
    LearnedPair,
    NetworkSpec,
    Scaling,
    StopRule,
    _fused,
    generate_experience,
    rescale_weights,
    train_stages,
)
from mentaltrack.tasks import ThreeCupsScene

MODEL = ThreeCupsScene().robot_model()
TINY = ExperienceConfig(n_episodes=3, n_steps=120)


def _teacher(**kw):
    base = dict(forward_stop=StopRule(threshold=0.05, patience=5, max_steps=300, units="scaled"),
                inverse_stop=StopRule(threshold=2e-3, patience=5, max_steps=300, units="scaled"),
                record_every=50)
    base.update(kw)
    return DistalTeacher(**base)


# ------------------------------------------------------------------ stop rule
class _Scripted:
    """A kernel whose per-run error at each step is scripted."""

    def __init__(self, script):
        self.script = np.asarray(script, dtype=float)
        self.step = 0
        self.seen = []

    def __call__(self, theta, grad, runs, idx):
        grad[...] = 0.0
        self.seen.append(runs.copy())
        err = self.script[runs, self.step]
        self.step += 1
        return err


def _run_script(script, threshold=1.0, patience=3, max_steps=12, record_every=4):
    R = len(script)
    kernel = _Scripted(script)
    gens = [np.random.default_rng(r) for r in range(R)]
    out = _fused.run_phase(
        kernel, np.zeros((R, 2)), np.full(R, 5), gens, batch_size=2, max_steps=max_steps,
        threshold=threshold, patience=patience,
        make_optimizer=lambda s, d: _fused.SGD(s, d, 0.0), lr=0.1, schedule="constant",
        record_every=record_every, progress=False, label="scripted")
    return out, kernel


def test_stop_rule_counts_consecutive_steps_below_threshold():
    hi, lo = 2.0, 0.5
    script = [
        [lo] * 12,                               # below from the start: stops after 3
        [hi, lo, lo, hi, lo, lo, lo] + [hi] * 5,  # the streak restarts after a miss: stops at 7
        [hi, lo] * 6,                            # never 3 in a row: the whole budget
        [lo, lo, 1.0, lo, lo, lo] + [lo] * 6,    # "below" is strict: 1.0 breaks the streak
    ]
    out, kernel = _run_script(script)
    assert out.steps.tolist() == [3, 7, 12, 6]
    assert out.converged.tolist() == [True, True, False, True]
    np.testing.assert_allclose(out.final_error, [lo, lo, np.mean([lo, hi, lo]), lo])
    # a stopped run leaves the batch; the others go on
    assert [len(r) for r in kernel.seen] == [4, 4, 4, 3, 3, 3, 2, 1, 1, 1, 1, 1]


def test_loss_curve_is_the_block_mean_and_nan_after_the_stop():
    script = np.array([[3.0, 2.0, 2.0, 0.1, 0.1, 0.1, 9, 9, 9, 9, 9, 9],
                       [5.0, 4.0, 3.0, 2.0, 1.5, 1.5, 1.5, 1.5, 3.0, 3.0, 3.0, 3.0]])
    out, _ = _run_script(script, threshold=1.0, patience=3, max_steps=12, record_every=4)
    assert out.steps.tolist() == [6, 12]
    np.testing.assert_allclose(out.curve[0, :2], [np.mean(script[0, :4]), np.mean(script[0, 4:6])])
    assert np.isnan(out.curve[0, 2])
    np.testing.assert_allclose(out.curve[1], script[1].reshape(3, 4).mean(axis=1))


def test_a_non_finite_error_raises():
    script = [[1.0, np.nan, 1.0, 1.0]]
    with pytest.raises(FloatingPointError, match="run"):
        _run_script(script, max_steps=4, record_every=1)


# ------------------------------------------------------- batch == alone
@pytest.fixture(scope="module")
def batch():
    seeds = list(range(10))
    abilities = [stage(3 if s % 2 else 1) for s in seeds]
    exp = generate_experience(MODEL, abilities, seeds, TINY)
    return exp, _teacher().fit(exp)


def test_a_batch_of_ten_runs_gives_the_weights_of_each_run_alone(batch):
    exp, teacher = batch
    steps = teacher.result_.steps
    assert len(set(steps[:, 0].tolist())) > 1, "runs should stop at different steps here"
    for r in range(exp.n_runs):
        alone_exp = generate_experience(MODEL, exp.abilities[r], [r], TINY)
        for name in ("states", "bearings", "visible", "locomotion", "executed", "gaze_rate"):
            assert np.array_equal(getattr(alone_exp, name)[0], getattr(exp, name)[r]), name
        alone = _teacher().fit(alone_exp)
        assert np.array_equal(alone.forward_weights_[0], teacher.forward_weights_[r])
        assert np.array_equal(alone.inverse_weights_[0], teacher.inverse_weights_[r])
        assert np.array_equal(alone.result_.steps[0], steps[r])
        assert alone.pairs_[0].scaling.same_as(teacher.pairs_[r].scaling)


def test_same_seed_same_result_and_another_seed_another(batch):
    exp, teacher = batch
    again = _teacher().fit(exp)
    assert np.array_equal(again.forward_weights_, teacher.forward_weights_)
    assert np.array_equal(again.inverse_weights_, teacher.inverse_weights_)
    assert not np.array_equal(teacher.forward_weights_[1], teacher.forward_weights_[3])


def test_fit_returns_self_with_learned_attributes(batch):
    exp, teacher = batch
    assert teacher.n_runs_ == exp.n_runs == len(teacher.pairs_)
    assert teacher.forward_weights_.shape == (10, NetworkSpec().forward_layout.size)
    assert teacher.inverse_weights_.shape == (10, NetworkSpec().inverse_layout.size)
    res = teacher.result_
    assert res.forward.curve.shape == (10, 6)  # ceil(300 / 50): fixed by the hyperparameters
    assert res.n_samples.shape == (10, 2) and (res.n_samples > 0).all()
    for p, a in zip(teacher.pairs_, exp.abilities, strict=True):
        assert p.abilities == a
    t = _teacher()
    assert t.fit(exp.select([0])) is t
    with pytest.raises(AttributeError, match="not fitted"):
        _teacher().save("never-written.npz")


def test_the_efference_copy_reaches_only_self_locomoting_runs(batch):
    exp, teacher = batch
    eff = exp.efference
    for r, a in enumerate(exp.abilities):
        if a.self_locomotion:
            assert np.array_equal(eff[r], exp.locomotion[r])
        else:
            assert not eff[r].any()
            # a forward model without efference copy has constant locomotion inputs
            assert teacher.pairs_[r].scaling.constant[3:5].all()


# ----------------------------------------------------------- rescaling
def _random_scaling(rng, m=3, constant=None):
    return Scaling(rng.normal(0, 0.3, m + 3), rng.uniform(0.05, 2.0, m + 3),
                   rng.normal(0, 0.01, m), rng.uniform(0.01, 0.1, m), constant)


@given(seed=st.integers(0, 2**31 - 1), residual=st.booleans(), shortcut=st.booleans())
def test_rescaled_weights_compute_the_same_function(seed, residual, shortcut):
    rng = np.random.default_rng(seed)
    spec = NetworkSpec(residual=residual, shortcut=shortcut, hidden=6, inverse_hidden=4)
    old, new = _random_scaling(rng), _random_scaling(rng)
    wf = spec.forward_layout.init(rng) + 0.1 * rng.standard_normal(spec.forward_layout.size)
    wi = spec.inverse_layout.init(rng) + 0.1 * rng.standard_normal(spec.inverse_layout.size)
    a = LearnedPair(spec, wf, wi, old, stage(3))
    b = LearnedPair(spec, *rescale_weights(spec, wf, wi, old, new), new, stage(3))
    y = rng.normal(0, 0.2, (20, 3))
    u_m = rng.normal(0, 0.3, (20, 2))
    u_v = rng.normal(0, 0.3, 20)
    np.testing.assert_allclose(b.predict_bearings(y, u_m, u_v), a.predict_bearings(y, u_m, u_v),
                               rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(b.command(y, u_m), a.command(y, u_m), rtol=1e-9, atol=1e-12)


def test_an_input_that_never_varied_keeps_its_weights_and_the_old_function():
    rng = np.random.default_rng(11)
    spec = NetworkSpec()
    const = np.array([False, False, False, True, True, False])
    old = _random_scaling(rng, constant=const)
    new = _random_scaling(rng)
    wf, wi = spec.forward_layout.init(rng), spec.inverse_layout.init(rng)
    wf2, wi2 = rescale_weights(spec, wf, wi, old, new)
    w1_old, _ = spec.forward_layout.views(wf)
    w1_new, _ = spec.forward_layout.views(wf2)
    assert np.array_equal(w1_new[3:5], w1_old[3:5])  # fresh-strength connections
    a = LearnedPair(spec, wf, wi, old, stage(3))
    b = LearnedPair(spec, wf2, wi2, new, stage(3))
    y = rng.normal(0, 0.2, (10, 3))
    u_m = np.broadcast_to(old.input_offset[3:5], (10, 2))  # the value it always had
    u_v = rng.normal(0, 0.3, 10)
    np.testing.assert_allclose(b.predict_bearings(y, u_m, u_v), a.predict_bearings(y, u_m, u_v),
                               rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(b.command(y, u_m), a.command(y, u_m), rtol=1e-9, atol=1e-12)


# ------------------------------------------------------------- curricula
def test_independent_stages_in_one_batch_equal_each_stage_alone():
    t = _teacher()
    both = train_stages(MODEL, [4, 5], stages=(1, 3), schedule="independent", teacher=t,
                        config=TINY)
    alone = train_stages(MODEL, [5], stages=(3,), schedule="independent", teacher=t, config=TINY)
    assert both.stages == (1, 3) and both.n_seeds == 2
    assert np.array_equal(both.pairs[3][1].forward_weights, alone.pairs[3][0].forward_weights)
    assert np.array_equal(both.pairs[3][1].inverse_weights, alone.pairs[3][0].inverse_weights)
    assert both.pairs[1][0].abilities == stage(1) and both.pairs[3][0].abilities == stage(3)
    assert both.steps().shape == (2, 2, 2)


def test_curriculum_starts_each_stage_from_the_previous_one():
    from mentaltrack.learners.curriculum import stage_seed

    t = _teacher()
    cur = train_stages(MODEL, [7], stages=(1, 2), schedule="curriculum", teacher=t, config=TINY)
    ss = np.random.SeedSequence(7)
    e1 = generate_experience(MODEL, stage(1), [stage_seed(ss, 1)], TINY)
    e2 = generate_experience(MODEL, stage(2), [stage_seed(ss, 2)], TINY)
    p1 = _teacher().fit(e1).pairs_
    p2 = _teacher().fit(e2, init=p1).pairs_
    scratch = _teacher().fit(e2).pairs_
    assert np.array_equal(cur.pairs[2][0].forward_weights, p2[0].forward_weights)
    assert not np.array_equal(p2[0].forward_weights, scratch[0].forward_weights)
    # all at once: stage 3 only, from fresh weights
    once = train_stages(MODEL, [7], schedule="all_at_once", teacher=t, config=TINY)
    assert once.stages == (3,) and once.pairs[3][0].abilities == stage(3)


def test_warm_start_one_keeps_the_previous_networks_exactly():
    t = _teacher(forward_stop=StopRule(max_steps=1), inverse_stop=StopRule(max_steps=1),
                 forward_lr=1e-300, inverse_lr=1e-300, dtype="float64", warm_start=1.0,
                 optimizer="sgd", momentum=0.0)
    exp = generate_experience(MODEL, 3, [1], TINY)
    prev = _teacher().fit(generate_experience(MODEL, 3, [2], TINY)).pairs_
    nxt = t.fit(exp, init=prev).pairs_[0]
    y = np.random.default_rng(0).normal(0, 0.2, (5, 3))
    u = np.zeros((5, 2)) + [0.2, 0.1]
    np.testing.assert_allclose(nxt.predict_bearings(y, u, 0.1), prev[0].predict_bearings(y, u, 0.1),
                               rtol=1e-9, atol=1e-12)


def test_n_jobs_does_not_change_the_result():
    t = _teacher()
    one = train_stages(MODEL, [0, 1, 2], stages=(3,), schedule="independent", teacher=t,
                       config=TINY, n_jobs=1)
    two = train_stages(MODEL, [0, 1, 2], stages=(3,), schedule="independent", teacher=t,
                       config=TINY, n_jobs=2)
    for a, b in zip(one.pairs[3], two.pairs[3], strict=True):
        assert np.array_equal(a.forward_weights, b.forward_weights)
        assert np.array_equal(a.inverse_weights, b.inverse_weights)
    assert np.array_equal(one.results[3].steps, two.results[3].steps)


def test_performance_error_variant_trains():
    exp = generate_experience(MODEL, 3, [3], TINY)
    pred = _teacher().fit(exp)
    perf = _teacher(distal_error="performance").fit(exp)
    assert np.array_equal(perf.forward_weights_, pred.forward_weights_)  # same forward phase
    assert not np.array_equal(perf.inverse_weights_, pred.inverse_weights_)
    assert np.isfinite(perf.result_.inverse.final_error).all()


# ------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "kwargs, exc, name",
    [
        (dict(hidden=0), ValueError, "hidden"),
        (dict(activation="relu"), ValueError, "activation"),
        (dict(optimizer="lbfgs"), ValueError, "optimizer"),
        (dict(forward_lr=-1.0), ValueError, "forward_lr"),
        (dict(inverse_lr=math.nan), ValueError, "inverse_lr"),
        (dict(batch_size=0), ValueError, "batch_size"),
        (dict(distal_error="oracle"), ValueError, "distal_error"),
        (dict(warm_start=1.5), ValueError, "warm_start"),
        (dict(momentum=1.0), ValueError, "momentum"),
        (dict(dtype="float16"), ValueError, "dtype"),
        (dict(scaling="minmax"), ValueError, "scaling"),
        (dict(forward_stop=5), TypeError, "forward_stop"),
        (dict(progress="yes"), TypeError, "progress"),
        (dict(residual=1), TypeError, "residual"),
        (dict(phases="alternating"), ValueError, "phases"),
        (dict(babble_std=-0.1), ValueError, "babble_std"),
        (dict(babble_tau=0.0), ValueError, "babble_tau"),
        (dict(explore_std=math.inf), ValueError, "explore_std"),
        (dict(replay=0), ValueError, "replay"),
        (dict(range_gate=-1.0), ValueError, "range_gate"),
        (dict(betas=(0.9,)), TypeError, "betas"),
    ],
)
@pytest.mark.parametrize("loop", ["scripted", "online"])
def test_bad_hyperparameters_raise_at_fit_naming_the_parameter(kwargs, exc, name, loop):
    """scikit-learn's convention: __init__ stores, fit checks -- before any work."""
    from mentaltrack.learners import World

    teacher = DistalTeacher(**kwargs)  # stores, checks nothing
    assert all(getattr(teacher, k) is v for k, v in kwargs.items())
    data = (generate_experience(MODEL, 3, [0], TINY) if loop == "scripted"
            else World(MODEL, 3, [0]))
    with pytest.raises(exc, match=name):
        teacher.fit(data)
    assert not hasattr(teacher, "pairs_")


def test_standardising_needs_recorded_experience():
    from mentaltrack.learners import World

    with pytest.raises(ValueError, match="scaling"):
        DistalTeacher(scaling="standardize").fit(World(MODEL, 3, [0]))


@pytest.mark.parametrize(
    "kwargs, name",
    [(dict(threshold=0.0), "threshold"), (dict(patience=0), "patience"),
     (dict(max_steps=0), "max_steps"), (dict(units="deg2"), "units")],
)
def test_bad_stop_rule_raises(kwargs, name):
    with pytest.raises(ValueError, match=name):
        StopRule(**kwargs)


def test_fit_checks_its_arguments():
    exp = generate_experience(MODEL, 3, [0], TINY)
    with pytest.raises(TypeError, match="experience"):
        _teacher().fit("not an experience")
    with pytest.raises(TypeError, match="init"):
        _teacher().fit(exp, init=[None])
    other = LearnedPair(NetworkSpec(hidden=3), np.zeros(NetworkSpec(hidden=3).forward_layout.size),
                        np.zeros(NetworkSpec().inverse_layout.size),
                        Scaling(np.zeros(6), np.ones(6), np.zeros(3), np.ones(3)), stage(3))
    with pytest.raises(ValueError, match="architecture"):
        _teacher().fit(exp, init=[other])
    with pytest.raises(ValueError, match="target"):
        _teacher(target=3).fit(exp)
    with pytest.raises(ValueError, match="schedule"):
        train_stages(MODEL, [0], schedule="random")
    with pytest.raises(ValueError, match="stages"):
        train_stages(MODEL, [0], stages=(0, 1))


def test_get_and_set_params_roundtrip():
    t = DistalTeacher(hidden=9, batch_size=4)
    params = t.get_params()
    assert params["hidden"] == 9 and params["batch_size"] == 4
    clone = DistalTeacher(**params)
    assert clone.get_params() == params
    assert t.set_params(hidden=11) is t and t.hidden == 11
    with pytest.raises(ValueError, match="no hyperparameter"):
        t.set_params(colour="red")
    t.set_params(hidden=-2)  # stored as given; fit refuses it
    with pytest.raises(ValueError, match="hidden"):
        t.fit(generate_experience(MODEL, 3, [0], TINY))


def test_divergence_raises_instead_of_returning_nan():
    exp = generate_experience(MODEL, 3, [0], TINY)
    with pytest.raises(FloatingPointError, match="learning rate"):
        with np.errstate(over="ignore", invalid="ignore"):
            _teacher(optimizer="sgd", forward_lr=1e12, momentum=0.0, dtype="float64").fit(exp)


def test_progress_bar_can_be_shown(capsys):
    exp = generate_experience(MODEL, 3, [0], TINY)
    t = _teacher(progress=True, forward_stop=StopRule(max_steps=120),
                 inverse_stop=StopRule(max_steps=60))
    t.fit(exp)
    assert "forward model" in capsys.readouterr().err


def test_quick_presets_are_smaller_budgets():
    q, d = DistalTeacher.quick(), DistalTeacher()
    assert q.forward_stop.max_steps < StopRule().max_steps and q.inverse_stop.max_steps < 50_000
    assert d.forward_stop == StopRule(units="scaled") and DistalTeacher.quick(hidden=7).hidden == 7
    assert q.forward_stop.units == "scaled"  # the library's choices, a smaller budget
    e = ExperienceConfig.quick()
    assert e.n_episodes * e.n_steps < ExperienceConfig().n_episodes * ExperienceConfig().n_steps
    assert ExperienceConfig.quick(target=1).target == 1


def test_the_paper_preset_on_recorded_experience_batches_bit_for_bit_too():
    """The scripted loop with the paper's choices (SGD, one sample, the performance error)."""
    def paper():
        return DistalTeacher.preset("paper", forward_stop=StopRule(max_steps=4000),
                                    inverse_stop=StopRule(max_steps=1000))

    abilities = [stage(1), stage(3), stage(3)]
    exp = generate_experience(MODEL, abilities, [0, 1, 2], TINY)
    full = paper().fit(exp)
    assert full.result_.forward.converged.any()  # the rad² criterion can be met here
    for r in (0, 2):
        alone = paper().fit(generate_experience(MODEL, abilities[r], [r], TINY))
        assert np.array_equal(alone.forward_weights_[0], full.forward_weights_[r])
        assert np.array_equal(alone.inverse_weights_[0], full.inverse_weights_[r])
        assert np.array_equal(alone.result_.steps[0], full.result_.steps[r])
