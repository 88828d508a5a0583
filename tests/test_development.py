"""Developmental trajectories (``mentaltrack.tasks.development``, issue 10).

Oracles: the last checkpoint of every condition against the end-of-training
test of ``run_experiment`` (what ``reproduce`` gives) for the same
configuration, seed and run, bit for bit; every checkpoint against the online
loop rebuilt by hand and advanced to it (the staged curriculum's stages
included); a run in a batch against the run alone; checkpoint 0 against the
loop's fresh networks; the transition rule on hand-made rates; a resumed sweep
against the first; damaged units recomputed.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from mentaltrack.learners import Maturation, OnlineLearning
from mentaltrack.tasks.config import ExperimentConfig, run_seed, stage_abilities
from mentaltrack.tasks.development import (
    DEVELOPMENT_CONDITIONS,
    DevelopmentConfig,
    DevelopmentResult,
    DevelopmentRun,
    _trajectory,
    evaluate_checkpoints,
    figure_development,
    figure_transitions,
    run_development,
    train_checkpointed,
    transition_step,
    write_development,
)
from mentaltrack.tasks.experiment import evaluate_run, run_experiment
from mentaltrack.tasks.registry import LEARNED_PAIR, _learned_data, tracker_specs
from mentaltrack.tasks.scoring import Rate, summarise_choices
from mentaltrack.tasks.store import DamagedFileWarning, Store

TINY = {"teacher": {"forward_stop": {"max_steps": 300}, "inverse_stop": {"max_steps": 200}},
        "experience": {"episode_steps": 100}}
BASE = ExperimentConfig.quick(runs=2, training=TINY)
MATURATION = Maturation(body_midpoint=100.0, self_midpoint=200.0, width=40.0)
CFG = DevelopmentConfig(base=BASE, n_checkpoints=6, first_checkpoint=20, maturation=MATURATION)
RECORD_FIELDS = ("chosen", "view", "belief", "visible", "failed_steps")


@pytest.fixture(scope="module")
def checkpointed():
    """Every condition of CFG, runs 0 and 1 in one batch: networks and test records."""
    out = {}
    for cond in DEVELOPMENT_CONDITIONS:
        trained = train_checkpointed(CFG, cond, [0, 1])
        out[cond] = [(t, evaluate_checkpoints(CFG, t)) for t in trained]
    return out


@pytest.fixture(scope="module")
def sweep():
    """Three conditions of CFG swept (no folder)."""
    return run_development(CFG.replace(conditions=("passive-tracking", "gradual", "staged")),
                           n_jobs=1)


def _weights(pair):
    return pair.forward_weights, pair.inverse_weights


def _same(a, b):
    return all(np.array_equal(x, y) for x, y in zip(_weights(a), _weights(b), strict=True))


# ------------------------------------------------------------ configuration
def test_each_condition_is_an_experiment_configuration():
    staged = CFG.condition_config("staged")
    assert staged == BASE.replace(curriculum="staged", trackers=("learned",), stages=(3,))
    once = BASE.replace(curriculum="all_at_once", trackers=("learned",), stages=(3,))
    # the paper's own training, all abilities at once: the configuration stays itself
    assert CFG.condition_config("active-tracking").key() == once.key()
    exp = {c: CFG.condition_config(c).training["experience"] for c in DEVELOPMENT_CONDITIONS}
    assert exp["active-still"] == {"episode_steps": 100, "gaze": "still"}
    assert exp["passive-tracking"] == {"episode_steps": 100, "locomotion": "passive"}
    assert exp["passive-still"] == {"episode_steps": 100, "locomotion": "passive",
                                    "gaze": "still"}
    assert exp["gradual"]["maturation"] == MATURATION.to_dict()
    teacher = CFG.condition_config("gradual").training["teacher"]
    assert teacher["forward_stop"]["max_steps"] == 900
    assert teacher["inverse_stop"]["max_steps"] == 600
    keys = {CFG.unit_key(c) for c in DEVELOPMENT_CONDITIONS}
    assert len(keys) == len(DEVELOPMENT_CONDITIONS)
    assert all(CFG.condition_config(c).seed == BASE.seed for c in DEVELOPMENT_CONDITIONS)


def test_checkpoints_are_log_spaced_from_zero_to_the_budget():
    assert CFG.budget() == 3 * (300 + 200)
    steps = CFG.checkpoint_steps()
    assert steps == (0, 20, 59, 173, 510, 1500)
    ratios = np.diff(np.log(steps[1:]))
    np.testing.assert_allclose(ratios, ratios[0], rtol=0.02)
    default = DevelopmentConfig()
    assert default.budget() == 300_000 and len(default.checkpoint_steps()) == 12
    assert default.checkpoint_steps()[:2] == (0, 100) and default.checkpoint_steps()[-1] == 300_000


def test_to_dict_round_trips():
    d = json.loads(json.dumps(CFG.to_dict()))
    assert DevelopmentConfig.from_dict(d) == CFG
    assert d["checkpoints"] == list(CFG.checkpoint_steps()) and d["budget"] == 1500


# ------------------------------------------------------------ the key oracle
@pytest.mark.parametrize("condition", DEVELOPMENT_CONDITIONS)
def test_the_last_checkpoint_is_reproduces_end_of_training_test(condition, checkpointed):
    result = run_experiment(CFG.condition_config(condition), n_jobs=1)
    for r, (trained, records) in enumerate(checkpointed[condition]):
        ref = result.record("learned", 3, r)
        last = records[-1]
        for f in RECORD_FIELDS:
            assert np.array_equal(getattr(last, f), getattr(ref, f)), (condition, r, f)
        # the experience the sweep reports is the training's own count
        chain = ref.training["chain"]
        assert trained.training["experience"] == sum(i["steps"] for i in chain)
        assert [t["steps"] for t in trained.training["trainings"]] == [i["steps"] for i in chain]


# ------------------------------------------------------------ the checkpoints
def _loop(cfg, s, run, init=None):
    teacher, world = _learned_data(cfg, stage_abilities(cfg, 3 if s == 0 else s),
                                   [run_seed(cfg, "learned", s, run, purpose="train")])
    return OnlineLearning(teacher, world, init)


def test_each_checkpoint_is_the_loop_advanced_to_it_single_training(checkpointed):
    cfg = CFG.condition_config("gradual")
    trained, _ = checkpointed["gradual"][0]
    loop = _loop(cfg, 0, 0)
    start = loop.start()
    end = loop.advance(start)
    took = int(loop.experience(end)[0])
    assert took > MATURATION.mature_step(100)  # the stop rule waited for maturity
    for e, pair in zip(trained.steps, trained.pairs, strict=True):
        want = loop.pairs(loop.advance(start, e) if e < took else end)[0]
        assert _same(pair, want), e


def test_each_checkpoint_is_the_loop_advanced_to_it_staged():
    """A dense grid of checkpoints falls in every stage: each is its stage's loop at its step."""
    dense = CFG.replace(n_checkpoints=40, first_checkpoint=5)
    (trained,) = train_checkpointed(dense, "staged", [1])
    cfg = dense.condition_config("staged")
    assert set(trained.trained_stage) == {1, 2, 3}
    offset, init = 0, None
    for k, fact in zip((1, 2, 3), trained.training["trainings"], strict=True):
        assert fact["stage"] == k and fact["start"] == offset
        loop = _loop(cfg, k, 1, init)
        start = loop.start()
        end = loop.advance(start)
        assert int(loop.experience(end)[0]) == fact["steps"]
        for e, pair, s in zip(trained.steps, trained.pairs, trained.trained_stage, strict=True):
            if offset <= e < offset + fact["steps"]:
                assert s == k
                assert _same(pair, loop.pairs(loop.advance(start, e - offset))[0]), (k, e)
        offset += fact["steps"]
        init = [LEARNED_PAIR.round_trip(loop.pairs(end)[0])[0]]
    for e, pair in zip(trained.steps, trained.pairs, strict=True):
        if e >= offset:
            assert _same(pair, init[0])
    assert trained.training["experience"] == offset


def test_a_run_in_a_batch_is_the_run_alone(checkpointed):
    (alone,) = train_checkpointed(CFG, "passive-still", [1])
    batched, records = checkpointed["passive-still"][1]
    assert all(_same(a, b) for a, b in zip(alone.pairs, batched.pairs, strict=True))
    again = evaluate_checkpoints(CFG, alone)
    assert all(np.array_equal(a.chosen, b.chosen) for a, b in zip(again, records, strict=True))


def test_checkpoint_zero_is_the_untrained_networks_tested_like_the_others(checkpointed):
    for cond in DEVELOPMENT_CONDITIONS:
        cfg = CFG.condition_config(cond)
        for r, (trained, records) in enumerate(checkpointed[cond]):
            s = 1 if cond == "staged" else 0
            assert trained.steps[0] == 0 and trained.trained_stage[0] == s
            fresh = _loop(cfg, s, r).pairs(_loop(cfg, s, r).start())[0]
            assert _same(trained.pairs[0], fresh)
            ref = evaluate_run(cfg, tracker_specs()["learned"], 3, r, model=trained.pairs[0])
            assert np.array_equal(records[0].chosen, ref.chosen)
    # the conditions share their streams: before the gaze condition acts they coincide
    a, b = checkpointed["active-tracking"][0][0], checkpointed["active-still"][0][0]
    assert _same(a.pairs[0], b.pairs[0]) and _same(a.pairs[1], b.pairs[1])


def test_an_untrained_learned_tracker_is_not_allocentric_in_stage_3():
    """Checkpoint 0 of the default configuration, 10 runs: egocentric rule or chance, no better."""
    cfg = DevelopmentConfig().condition_config("staged")
    scene = cfg.scene
    spec = tracker_specs()["learned"]
    for s in (0, 1):  # the single trainings' and the staged curriculum's fresh networks
        teacher, world = _learned_data(cfg, stage_abilities(cfg, 3), [
            run_seed(cfg, "learned", s, r, purpose="train") for r in range(10)])
        loop = OnlineLearning(teacher, world)
        pairs = loop.pairs(loop.start())
        chosen = np.stack([evaluate_run(cfg, spec, 3, r, model=p).chosen
                           for r, p in enumerate(pairs)])
        correct = summarise_choices(chosen, scene.target, scene.egocentric_prediction,
                                    scene.occluded()).correct
        ego, chance = scene.egocentric_rate, 1 / scene.n_cups
        assert correct.low <= ego <= correct.high or correct.low <= chance <= correct.high, (
            s, correct)
        assert correct.low <= ego  # its interval is not clear of the egocentric rule


# ------------------------------------------------------------ transitions
def _rates(lows):
    return [Rate(min(1.0, lo + 0.1), lo, min(1.0, lo + 0.2)) for lo in lows]


def test_the_transition_is_the_first_checkpoint_from_which_the_interval_stays_clear():
    steps = [0, 10, 30, 100, 300]
    assert transition_step(steps, _rates([0.1, 0.4, 0.2, 0.4, 0.5]), 0.35) == 100
    assert transition_step(steps, _rates([0.5, 0.6, 0.7, 0.8, 0.9]), 0.35) == 0
    assert transition_step(steps, _rates([0.5, 0.6, 0.7, 0.8, 0.3]), 0.35) is None
    assert transition_step(steps, _rates([0.1, 0.2, 0.2, 0.2, 0.35]), 0.35) is None  # not clear
    with pytest.raises(ValueError, match="same non-zero length"):
        transition_step(steps, _rates([0.1]), 0.35)
    with pytest.raises(ValueError, match="threshold"):
        transition_step(steps, _rates([0.1] * 5), 1.5)


def _unit(cond, run, hits, steps):
    """A unit choosing the target at the first `hits[c]` of 20 locations, else cup 1."""
    chosen = np.ones((len(steps), 20), np.int64)
    for c, h in enumerate(hits):
        chosen[c, :h] = 0
    return DevelopmentRun(cond, run, tuple(steps), chosen, np.zeros(len(steps), np.int64),
                          (0,) * len(steps), {"experience": 100, "trainings": []})


def test_transitions_per_run_their_quartiles_and_the_pooled_one():
    steps = (0, 10, 100, 1000)
    cfg = DevelopmentConfig.quick()
    units = ([_unit("gradual", 0, [7, 20, 20, 20], steps)]        # from 10
             + [_unit("gradual", r, [7, 7, 20, 20], steps) for r in (1, 2)]   # from 100
             + [_unit("gradual", 3, [7, 7, 7, 20], steps)]        # from 1000
             + [_unit("gradual", 4, [7, 7, 7, 7], steps)])         # never
    t = _trajectory(cfg, "gradual", units)
    assert t.run_transitions == (10, 100, 100, 1000, None)
    assert (t.transition.median, t.transition.low, t.transition.high) == (100, 100, 1000)
    assert t.transition.transitioned == 4 and t.transition.runs == 5
    # from 100 on, 3 of 5 runs always right (74%): the interval over runs and locations clears
    # 35%; at 10 one run (48%) does not
    assert t.pooled_transition == 100
    assert t.correct[1].low <= 0.35 < t.correct[2].low
    never = _trajectory(cfg, "gradual", [_unit("gradual", r, [7, 7, 7, 7], steps)
                                         for r in range(3)])
    assert never.transition is None and never.pooled_transition is None
    assert never.correct[0].mean == pytest.approx(0.35)


# ------------------------------------------------------------ the sweep
def test_the_sweep_is_the_functions_resumable_and_recomputes_damaged_units(tmp_path,
                                                                          checkpointed):
    cfg = CFG.replace(conditions=("passive-still", "staged"))
    first = run_development(cfg, tmp_path, n_jobs=1)
    assert len(first.computed) == 4
    for u in first.runs:
        records = checkpointed[u.condition][u.run][1]
        assert np.array_equal(u.chosen, np.stack([r.chosen for r in records]))
    again = run_development(cfg, tmp_path, n_jobs=1)
    assert again.computed == ()
    a, b = first.to_dict(), again.to_dict()
    a.pop("seconds"), b.pop("seconds")
    assert a == b and first.to_csv() == again.to_csv()
    # damage: a changed byte, a file that is not one, a valid file of wrong content
    folder = tmp_path / "development" / cfg.unit_key("staged")
    unit = folder / "staged-run1.json"
    unit.write_text(unit.read_text().replace('"run": 1', '"run": 7'))
    other = tmp_path / "development" / cfg.unit_key("passive-still") / "passive-still-run0.json"
    other.unlink()
    other.mkdir()
    with Store.open(tmp_path) as store:
        store.write_json(f"development/{cfg.unit_key('staged')}/staged-run0.json",
                         "mentaltrack.development-run",
                         {"key": cfg.unit_key("staged"), "condition": "staged", "run": 0},
                         {"condition": "staged"})
    with pytest.warns(DamagedFileWarning) as caught:
        fixed = run_development(cfg, tmp_path, n_jobs=1)
    assert len(caught) == 3
    assert sorted(fixed.computed) == [("passive-still", 0), ("staged", 0), ("staged", 1)]
    c = fixed.to_dict()
    c.pop("seconds")
    assert c == a
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert run_development(cfg, tmp_path, n_jobs=1).computed == ()


def test_an_interrupted_sweep_keeps_its_finished_units_and_resumes_bit_for_bit(
        tmp_path, monkeypatch, sweep):
    import mentaltrack.tasks.development as development

    job, calls = development._job, []

    def interrupted(*args, **kwargs):
        calls.append(args[1])
        if len(calls) == 2:
            raise KeyboardInterrupt
        return job(*args, **kwargs)

    cfg = sweep.config
    monkeypatch.setattr(development, "_job", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_development(cfg, tmp_path, n_jobs=1)
    monkeypatch.setattr(development, "_job", job)
    kept = sorted(p.name for p in (tmp_path / "development").rglob("*.json"))
    assert kept == [f"{calls[0]}-run0.json", f"{calls[0]}-run1.json"]
    resumed = run_development(cfg, tmp_path, n_jobs=1)
    assert len(resumed.computed) == 4 and all(c != calls[0] for c, _ in resumed.computed)
    a, b = resumed.to_dict(), sweep.to_dict()
    a.pop("seconds"), b.pop("seconds")
    assert a == b


def test_the_outputs(tmp_path, checkpointed, sweep):
    cfg = sweep.config
    result = sweep
    data = write_development(result, tmp_path)
    for name in ("development.json", "development.csv", "development.png", "conditions.png"):
        assert (tmp_path / name).is_file(), name
    with Store.open(tmp_path) as store:
        assert store.verify_outputs("develop") == ()
    assert json.loads((tmp_path / "development.json").read_text()) == json.loads(
        json.dumps(data))
    n = len(cfg.checkpoint_steps())
    assert data["checkpoints"] == list(cfg.checkpoint_steps())
    assert data["egocentric_rate_geometry"] == pytest.approx(0.35)
    assert list(data["conditions"]) == ["passive-tracking", "gradual", "staged"]
    for cond, block in data["conditions"].items():
        for what in ("correct", "agree_egocentric"):
            assert all(len(block[what][k]) == n for k in ("mean", "lo", "hi"))
        assert block["runs"] == 2
        t = block["transition_steps"]
        assert t is None or set(t) == {"median", "lo", "hi", "transitioned", "runs"}
        assert ExperimentConfig.from_dict(block["config"]) == cfg.condition_config(cond)
        chosen = np.stack([r.chosen for r in
                           [recs[-1] for _, recs in checkpointed[cond]]])
        scene = BASE.scene
        s = summarise_choices(chosen, scene.target, scene.egocentric_prediction, scene.occluded())
        assert block["correct"]["mean"][-1] == s.correct.mean
        assert block["correct"]["lo"][-1] == s.correct.low
    assert DevelopmentConfig.from_dict(data["config"]) == cfg
    rows = (tmp_path / "development.csv").read_text().splitlines()
    assert rows[0] == "condition,run,checkpoint,steps,correct,agree_egocentric"
    assert len(rows) == 1 + 3 * 2 * n
    cond, run, c, steps, correct, _ = rows[-1].split(",")
    u = result.runs[-1]
    assert (cond, int(run), int(c), int(steps)) == (u.condition, u.run, n - 1, u.steps[-1])
    assert float(correct) == (u.chosen[-1] == 0).mean()


def test_figures_draw_every_condition(sweep):
    from matplotlib.figure import Figure

    names = ["passive-tracking", "gradual", "staged"]
    fig = figure_development(sweep)
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    for ax in fig.axes:
        assert ax.get_xscale() == "symlog"
        assert {ln.get_label() for ln in ax.get_lines()} >= set(names)
    host = Figure()
    ax = host.add_subplot()
    assert figure_transitions(sweep, ax=ax) is host
    assert [t.get_text() for t in ax.get_yticklabels()] == names
    with pytest.raises(TypeError, match="result"):
        figure_development("result")
    with pytest.raises(TypeError, match="result"):
        write_development("result", "x")


# ------------------------------------------------------------ bad input
def test_bad_configurations_name_the_parameter(tmp_path):
    for kw, exc, word in [
        (dict(base=ExperimentConfig(learning="scripted")), ValueError, "base.learning"),
        (dict(base=ExperimentConfig(locomotion="active")), ValueError, "base.locomotion"),
        (dict(base=ExperimentConfig(vision_during_move=True)), ValueError,
         "base.vision_during_move"),
        (dict(base=ExperimentConfig(landmark=1)), ValueError, "base.landmark"),
        (dict(base="paper"), TypeError, "base"),
        (dict(conditions=("staged", "nope")), ValueError, "conditions"),
        (dict(conditions=("staged", "staged")), ValueError, "conditions"),
        (dict(conditions="staged"), TypeError, "conditions"),
        (dict(n_checkpoints=1), ValueError, "n_checkpoints"),
        (dict(first_checkpoint=0), ValueError, "first_checkpoint"),
        (dict(first_checkpoint=10**9), ValueError, "first_checkpoint"),
        (dict(maturation="logistic"), TypeError, "maturation"),
        (dict(maturation={"body_midpoint": 1.0}), TypeError, "maturation"),
        (dict(base=ExperimentConfig(training={"teacher": {"nope": 1}})), TypeError, "training"),
    ]:
        with pytest.raises(exc, match=word):
            DevelopmentConfig(**kw)
    with pytest.raises(ValueError, match="condition"):
        train_checkpointed(CFG, "crawling", [0])
    for runs, exc in (([], ValueError), ([0, 0], ValueError), (["0"], TypeError),
                      ([-1], ValueError), ("01", TypeError)):
        with pytest.raises(exc, match="runs"):
            train_checkpointed(CFG, "staged", runs)
    with pytest.raises(TypeError, match="config"):
        train_checkpointed(BASE, "staged", [0])
    with pytest.raises(TypeError, match="trained"):
        evaluate_checkpoints(CFG, "trained")
    with pytest.raises(ValueError, match="n_jobs"):
        run_development(CFG, n_jobs=0)
    afile = tmp_path / "a-file"
    afile.write_text("x")
    with pytest.raises(ValueError, match="out"):
        run_development(CFG, afile / "sub")
    with pytest.raises(ValueError, match="runs"):
        run_development(CFG.replace(base=BASE.replace(runs=10**12)), tmp_path / "big")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]


def test_a_unit_is_checked_on_reading():
    steps = CFG.checkpoint_steps()
    good = _unit("staged", 0, [7] * len(steps), steps).to_dict()
    kw = dict(steps=steps, n_locations=20, n_cups=3)
    assert DevelopmentRun.from_dict(json.loads(json.dumps(good)), **kw).run == 0
    for change in ({"chosen": [[0] * 20] * (len(steps) - 1)}, {"chosen": [[3] * 20] * len(steps)},
                   {"steps": list(steps[:-1])}, {"run": -1}, {"condition": "x"},
                   {"failed_steps": [0.5] * len(steps)}, {"training": []}):
        with pytest.raises(ValueError, match="unit"):
            DevelopmentRun.from_dict({**good, **change}, **kw)
    with pytest.raises(ValueError, match="fields"):
        DevelopmentRun.from_dict({"run": 0}, **kw)


def test_result_type():
    assert DevelopmentResult.__dataclass_params__.frozen
