"""Tests of the three-cups experiment machinery (``mentaltrack.tasks.config``, ``registry``,
``store``, ``results``, ``experiment``, ``reproduction``).

The oracles are stand-in trackers whose answers are known without running
them: a *still* tracker that never moves the head must choose exactly the
egocentric prediction at every location; a perfect *dead reckoner* (the exact
relative motion of :func:`point_in_next_frame`) must choose the target when it
has an efference copy. A stand-in *learner* checks the curriculum's plumbing.
Resumability is checked with a spy counting the trips actually run.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass

import numpy as np
import pytest

from mentaltrack.dynamics import Abilities, RobotParams, point_in_next_frame, stage
from mentaltrack.tasks import ThreeCupsScene
from mentaltrack.tasks.config import (
    CURRICULA,
    RECORD_FORMAT,
    TRACKER_NAMES,
    ExperimentConfig,
    run_seed,
    stage_abilities,
)
from mentaltrack.tasks.experiment import evaluate_run, run_experiment
from mentaltrack.tasks.registry import TrackerSpec, tracker_specs
from mentaltrack.tasks.reproduction import reproduce
from mentaltrack.tasks.results import ExperimentResult
from mentaltrack.tasks.store import RunRecord, Trained, atomic_write, check_output_dir
from mentaltrack.trackers import TrackerStep

# SPECS holds more trackers than most configurations name: that is deliberate here
pytestmark = pytest.mark.filterwarnings("ignore:specs .* are not named in config.trackers")


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


# ------------------------------------------------------------ stand-ins
@dataclass(frozen=True)
class StillTracker:
    """Never moves the head; believes the first frame forever."""

    abilities: Abilities
    name: str = "still"

    def reset(self, observation, joints, target):
        return np.array(observation.bearing, dtype=float)

    def step(self, state, efference_copy, observation):
        return TrackerStep(state=state, gaze_rate=0.0, joint_rates=np.zeros(2),
                           belief=state.copy())


@dataclass(frozen=True)
class DeadReckoner:
    """Exact dead reckoning of the cups in the base frame from the efference copy.

    ``scale`` multiplies the efference copy (1 = perfect); without a copy the
    cups do not move in its belief (egocentric).
    """

    abilities: Abilities
    dt: float = 0.1
    scale: float = 1.0
    max_rate: float = 1.0
    name: str = "dr"

    def reset(self, observation, joints, target):
        gb = float(joints[0] + joints[1])
        beta = gb - np.asarray(observation.bearing)
        r = np.asarray(observation.range)
        return (np.stack([r * np.cos(beta), r * np.sin(beta)], -1), gb, int(target))

    def step(self, state, efference_copy, observation):
        q, gb, t = state
        if efference_copy is not None:
            q = point_in_next_frame(q, self.scale * np.asarray(efference_copy), self.dt)
        rate = float(np.clip(_wrap(math.atan2(q[t, 1], q[t, 0]) - gb) / self.dt,
                             -self.max_rate, self.max_rate))
        gb2 = gb + rate * self.dt
        belief = _wrap(gb2 - np.arctan2(q[:, 1], q[:, 0]))
        return TrackerStep(state=(q, gb2, t), gaze_rate=rate,
                           joint_rates=self.abilities.joint_rates(rate), belief=belief)


def build_still(ctx):
    return StillTracker(ctx.abilities)


def build_dr(ctx):
    return DeadReckoner(ctx.abilities, ctx.config.robot.dt)


CALLS: list = []  # (tracker, stage, run) of every trip built in this process


def build_spy(ctx):
    CALLS.append((ctx.stage, ctx.run))
    return DeadReckoner(ctx.abilities, ctx.config.robot.dt)


TRAIN_CALLS: list = []  # (stage trained, runs, init) of every training in this process


def train_gain(ctx):
    """A stand-in learner: the model is a gain that grows by about 1 per stage trained."""
    TRAIN_CALLS.append((ctx.stage, ctx.runs, ctx.init))
    out = []
    for i, seed in enumerate(ctx.seeds):
        rng = np.random.default_rng(seed)
        g0 = 0.0 if ctx.init is None else ctx.init[i]
        gain = g0 + 1.0 + 0.01 * rng.random()
        out.append(Trained(model=gain, info={"steps": int(100 + rng.integers(50)),
                                             "stage": ctx.stage,
                                             "self_locomotion": ctx.abilities.self_locomotion}))
    return out


def build_gain(ctx):
    # scale of the efference copy: perfect once the gain reaches 3 (three stages)
    return DeadReckoner(ctx.abilities, ctx.config.robot.dt, scale=min(1.0, ctx.model / 3.0))


SPECS = {
    "still": TrackerSpec("still", build_still),
    "dr": TrackerSpec("dr", build_dr),
    "spy": TrackerSpec("spy", build_spy),
    "gain": TrackerSpec("gain", build_gain, train_gain),
}
NOISELESS = dict(speed_noise=0.0, turn_noise=0.0, bearing_noise=0.0, range_noise=0.0)


def small(**changes):
    base = dict(runs=2, steps_per_location=10, trackers=("still", "dr"))
    base.update(changes)
    return ExperimentConfig(**base)


# ----------------------------------------------------------------- oracles
@pytest.mark.parametrize("k", [1, 2, 3])
def test_still_tracker_chooses_exactly_the_egocentric_prediction(k):
    cfg = small(**NOISELESS)
    rec = evaluate_run(cfg, SPECS["still"], k, 0)
    np.testing.assert_array_equal(rec.chosen, cfg.scene.egocentric_prediction)


def test_still_tracker_is_egocentric_at_every_unoccluded_location_with_noise():
    cfg = small(runs=3, trackers=("still",))
    res = run_experiment(cfg, specs=SPECS, n_jobs=1)
    ego, occ = cfg.scene.egocentric_prediction, cfg.scene.occluded()
    for k in cfg.stages:
        np.testing.assert_array_equal(res.chosen("still", k)[:, ~occ],
                                      np.broadcast_to(ego[~occ], (3, int((~occ).sum()))))
        s = res.summaries["still"][k]
        assert s.agree_egocentric.mean == 1.0
        assert s.correct.mean == pytest.approx(cfg.scene.egocentric_rate, abs=0.1)


def test_dead_reckoner_is_egocentric_without_and_allocentric_with_an_efference_copy():
    cfg = small(runs=3, trackers=("dr",), **NOISELESS)
    res = run_experiment(cfg, specs=SPECS, n_jobs=1)
    np.testing.assert_array_equal(res.chosen("dr", 1)[0], cfg.scene.egocentric_prediction)
    np.testing.assert_array_equal(res.chosen("dr", 2)[0], cfg.scene.egocentric_prediction)
    np.testing.assert_array_equal(res.chosen("dr", 3), np.zeros((3, 20), dtype=int))
    assert res.summaries["dr"][3].agree_allocentric.mean == 1.0
    # the view of figure 7: the target stays at the centre of the field of view
    assert np.abs(res.record("dr", 3, 1).view[:, 0]).max() < 1e-6


def test_active_locomotion_gives_stage_1_an_efference_copy():
    cfg = small(runs=1, trackers=("dr",), stages=(1,), locomotion="active", **NOISELESS)
    assert stage_abilities(cfg, 1).self_locomotion and not stage_abilities(cfg, 1).body_rotation
    rec = evaluate_run(cfg, SPECS["dr"], 1, 0)
    np.testing.assert_array_equal(rec.chosen, np.zeros(20, dtype=int))
    passive = cfg.replace(locomotion="passive")
    assert not stage_abilities(passive, 3).self_locomotion
    np.testing.assert_array_equal(evaluate_run(passive, SPECS["dr"], 3, 0).chosen,
                                  cfg.scene.egocentric_prediction)


def test_landmark_at_the_target_rescues_the_still_tracker_where_it_is_visible():
    cfg = small(runs=1, trackers=("still",), stages=(1,), landmark=0, **NOISELESS)
    rec = evaluate_run(cfg, SPECS["still"], 1, 0)
    seen = rec.visible[:, 0]
    assert seen.sum() >= 14
    np.testing.assert_array_equal(rec.chosen[seen], 0)
    ego = cfg.scene.egocentric_prediction
    np.testing.assert_array_equal(rec.chosen[~seen], ego[~seen])  # no anchor: the paper's rule


def test_vision_during_the_move_reaches_the_tracker():
    seen = []

    def build(ctx):
        dr = DeadReckoner(ctx.abilities, ctx.config.robot.dt)

        class Peek:
            abilities, name = dr.abilities, "peek"

            def reset(self, *a):
                return dr.reset(*a)

            def step(self, state, e, obs):
                seen.append(obs is not None)
                return dr.step(state, e, obs)

        return Peek()

    spec = TrackerSpec("peek", build)
    evaluate_run(small(), spec, 3, 0)
    assert seen and not any(seen)
    seen.clear()
    evaluate_run(small(vision_during_move=True), spec, 3, 0)
    assert seen[1:] and all(seen[1:])


def test_builder_with_the_wrong_abilities_is_refused():
    spec = TrackerSpec("bad", lambda ctx: StillTracker(stage(3)))
    with pytest.raises(ValueError, match="abilities"):
        evaluate_run(small(), spec, 1, 0)
    with pytest.raises(TypeError, match="MentalTracker"):
        evaluate_run(small(), TrackerSpec("worse", lambda ctx: object()), 1, 0)


# -------------------------------------------------------------- the seeds
def test_a_run_does_not_depend_on_which_other_runs_exist():
    cfg = small(runs=4, trackers=("dr",))
    big = run_experiment(cfg, specs=SPECS, n_jobs=1)
    few = run_experiment(cfg.replace(runs=2, stages=(3,)), specs=SPECS, n_jobs=1)
    alone = evaluate_run(cfg, SPECS["dr"], 3, 1)
    for r in (0, 1):
        assert few.record("dr", 3, r).to_json() == big.record("dr", 3, r).to_json()
    assert alone.to_json() == big.record("dr", 3, 1).to_json()
    # distinct streams: another run, stage or seed gives another trip
    assert big.record("dr", 3, 0).to_json() != big.record("dr", 3, 1).to_json()
    other = run_experiment(cfg.replace(seed=1, runs=1, stages=(3,)), specs=SPECS, n_jobs=1)
    assert other.record("dr", 3, 0).to_json() != big.record("dr", 3, 0).to_json()


def test_run_seed_streams_are_distinct_and_reproducible():
    cfg = small()
    keys = [(t, k, r, p) for t in ("dr", "still") for k in (0, 1, 2, 3) for r in (0, 1, 7)
            for p in ("test", "train")]
    draws = {key: np.random.default_rng(run_seed(cfg, *key[:3], purpose=key[3])).integers(2**62)
             for key in keys}
    assert len(set(draws.values())) == len(keys)
    again = np.random.default_rng(run_seed(cfg, "dr", 3, 7)).integers(2**62)
    assert again == draws[("dr", 3, 7, "test")]
    with pytest.raises(ValueError, match="purpose"):
        run_seed(cfg, "dr", 1, 0, purpose="x")
    with pytest.raises(ValueError, match="run"):
        run_seed(cfg, "dr", 1, -1)


@pytest.mark.parametrize("backend, n_jobs", [("threading", 2), ("loky", 2)])
def test_parallel_backends_give_the_sequential_result(backend, n_jobs):
    cfg = small(runs=3, trackers=("dr", "gain"))
    seq = run_experiment(cfg, specs=SPECS, n_jobs=1)
    par = run_experiment(cfg, specs=SPECS, n_jobs=n_jobs, backend=backend)
    assert [r.to_json() for r in par.records] == [r.to_json() for r in seq.records]


def test_dask_backend_on_a_local_cluster_gives_the_sequential_result():
    distributed = pytest.importorskip("distributed")
    import joblib

    cfg = small(runs=2, trackers=("dr", "gain"), stages=(1, 3))
    seq = run_experiment(cfg, specs=SPECS, n_jobs=1)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        with distributed.Client(cluster):
            with joblib.parallel_config(backend="dask"):
                par = run_experiment(cfg, specs=SPECS)
            by_name = run_experiment(cfg, specs=SPECS, backend="dask")
    assert [r.to_json() for r in par.records] == [r.to_json() for r in seq.records]
    assert [r.to_json() for r in by_name.records] == [r.to_json() for r in seq.records]


# --------------------------------------------------------------- curriculum
@pytest.mark.parametrize("curriculum", CURRICULA)
def test_curriculum_plumbing(curriculum):
    cfg = small(runs=3, trackers=("gain",), curriculum=curriculum)
    res = run_experiment(cfg, specs=SPECS, n_jobs=1)
    for r in range(3):
        chains = [res.record("gain", k, r).training["chain"] for k in (1, 2, 3)]
        if curriculum == "staged":
            assert [len(c) for c in chains] == [1, 2, 3]
            assert [c[-1]["stage"] for c in chains] == [1, 2, 3]
            assert chains[2][:2] == chains[1] and chains[1][:1] == chains[0]
            assert [c[-1]["self_locomotion"] for c in chains] == [False, False, True]
        elif curriculum == "independent":
            assert [len(c) for c in chains] == [1, 1, 1]
            assert [c[0]["stage"] for c in chains] == [1, 2, 3]
        else:
            assert chains[0] == chains[1] == chains[2]
            assert len(chains[0]) == 1 and chains[0][0]["stage"] == 0
            assert chains[0][0]["self_locomotion"] is True  # all abilities: stage 3's
    # staged: the gain reaches ~3 in stage 3, so the stand-in dead-reckons perfectly
    stage3 = res.summaries["gain"][3].agree_allocentric.mean
    assert (stage3 > 0.9) == (curriculum == "staged")
    steps = res.summary_dict()["trackers"]["gain"]["stage3"]["training_steps"]
    assert steps["cumulative_mean"] >= steps["stage_mean"] > 0


def test_training_batches_do_not_change_a_run():
    cfg = small(runs=4, trackers=("gain",))
    one = run_experiment(cfg, specs=SPECS, n_jobs=1)
    two = run_experiment(cfg, specs=SPECS, n_jobs=2, backend="threading")  # 2 batches
    assert [r.to_json() for r in one.records] == [r.to_json() for r in two.records]


# ------------------------------------------------------------ resumability
def _outputs(folder):
    summary = json.loads((folder / "summary.json").read_text())
    summary.pop("seconds")
    files = {n: (folder / n).read_bytes() for n in
             ("choices.csv", "figure5.png", "figure6.png", "figure7.png", "trackers.png")}
    return summary, files


def test_rerun_after_an_interrupt_recomputes_only_the_missing_runs(tmp_path):
    cfg = small(runs=3, trackers=("spy", "gain"))
    CALLS.clear()
    first = reproduce(cfg, tmp_path, specs=SPECS, n_jobs=1)
    assert len(CALLS) == 9 and len(first.computed) == 18
    before = _outputs(tmp_path)
    runs_dir = tmp_path / "runs" / cfg.key()
    gone = [("spy", 2, 1), ("spy", 3, 0), ("gain", 3, 2)]
    for t, k, r in gone:
        (runs_dir / f"{t}-stage{k}-run{r}.json").unlink()
    kept = {p.name: p.stat().st_mtime_ns for p in runs_dir.glob("*-run*.json")}
    CALLS.clear()
    second = reproduce(cfg, tmp_path, specs=SPECS, n_jobs=1)
    assert sorted(CALLS) == [(2, 1), (3, 0)]
    assert set(second.computed) == set(gone)
    assert {p.name: p.stat().st_mtime_ns for p in runs_dir.glob("*-run*.json")
            if p.name in kept} == kept  # finished runs untouched
    assert _outputs(tmp_path) == before
    # a third call has nothing to do
    CALLS.clear()
    third = run_experiment(cfg, tmp_path, specs=SPECS, n_jobs=1)
    assert CALLS == [] and third.computed == ()


def test_trained_models_are_kept_and_only_missing_training_is_done(tmp_path):
    cfg = small(runs=3, trackers=("gain",))
    TRAIN_CALLS.clear()
    first = run_experiment(cfg, tmp_path, specs=SPECS, n_jobs=1)
    assert [(s, runs) for s, runs, _ in TRAIN_CALLS] == [(1, (0, 1, 2)), (2, (0, 1, 2)),
                                                         (3, (0, 1, 2))]
    runs_dir = tmp_path / "runs" / cfg.key()
    model_dir = tmp_path / "models" / cfg.training_key()
    assert len(list(model_dir.glob("gain-model-stage*-run*.npz"))) == 9
    # records lost, models kept: test again, train nothing
    for r in range(3):
        (runs_dir / f"gain-stage3-run{r}.json").unlink()
    TRAIN_CALLS.clear()
    second = run_experiment(cfg, tmp_path, specs=SPECS, n_jobs=1)
    assert TRAIN_CALLS == [] and len(second.computed) == 3
    # record and model of stage 3, run 1 lost: only that training, from stage 2's model
    (runs_dir / "gain-stage3-run1.json").unlink()
    (model_dir / "gain-model-stage3-run1.npz").unlink()
    TRAIN_CALLS.clear()
    third = run_experiment(cfg, tmp_path, specs=SPECS, n_jobs=1)
    assert [(s, runs) for s, runs, _ in TRAIN_CALLS] == [(3, (1,))]
    stage2_gain = first.record("gain", 2, 1)  # the init is run 1's stage-2 model
    assert TRAIN_CALLS[0][2][0] == pytest.approx(1.0 + 1.0, abs=0.03)
    assert stage2_gain.training["chain"] == third.record("gain", 3, 1).training["chain"][:2]
    assert [r.to_json() for r in third.records] == [r.to_json() for r in first.records]
    # a damaged model is trained again
    (runs_dir / "gain-stage1-run0.json").unlink()
    (model_dir / "gain-model-stage1-run0.npz").write_bytes(b"garbage")
    TRAIN_CALLS.clear()
    fourth = run_experiment(cfg, tmp_path, specs=SPECS, n_jobs=1)
    assert [(s, runs) for s, runs, _ in TRAIN_CALLS] == [(1, (0,))]
    assert fourth.record("gain", 1, 0).to_json() == first.record("gain", 1, 0).to_json()


def test_variants_of_the_test_share_the_training(tmp_path):
    cfg = small(runs=2, trackers=("gain",), stages=(3,))
    run_experiment(cfg, tmp_path, specs=SPECS, n_jobs=1)
    for other in (cfg.replace(landmark=1), cfg.replace(vision_during_move=True),
                  cfg.replace(steps_per_location=12)):
        assert other.training_key() == cfg.training_key() and other.key() != cfg.key()
        TRAIN_CALLS.clear()
        res = run_experiment(other, tmp_path, specs=SPECS, n_jobs=1)
        assert TRAIN_CALLS == [] and len(res.computed) == 2
    for other in (cfg.replace(curriculum="independent"), cfg.replace(locomotion="passive"),
                  cfg.replace(seed=5), cfg.replace(training={"a": 1})):
        assert other.training_key() != cfg.training_key()


def test_a_crash_keeps_finished_runs_and_writes_no_outputs(tmp_path):
    cfg = small(runs=3, trackers=("dr", "boom"))

    def boom(ctx):  # the last job (stage 3's batch of runs) crashes
        if ctx.run == 2 and ctx.stage == 3:
            raise RuntimeError("simulated crash")
        return DeadReckoner(ctx.abilities, ctx.config.robot.dt)

    specs = dict(SPECS, boom=TrackerSpec("boom", boom))
    with pytest.raises(RuntimeError, match="simulated crash"):
        reproduce(cfg, tmp_path, specs=specs, n_jobs=1)
    runs_dir = tmp_path / "runs" / cfg.key()
    names = sorted(p.name for p in runs_dir.iterdir())
    assert "dr-stage3-run2.json" in names and "boom-stage2-run1.json" in names
    assert not any(n.startswith("boom-stage3") for n in names)  # its batch did not finish
    assert not any(n.startswith(".") for n in names)  # no temporary file left
    assert not (tmp_path / "summary.json").exists()
    assert not (tmp_path / "choices.csv").exists()
    # the rerun, crash fixed, computes only the batch that crashed and equals a fresh run
    fixed = dict(SPECS, boom=TrackerSpec("boom", build_dr))
    rerun = reproduce(cfg, tmp_path, specs=fixed, n_jobs=1)
    # the fixed boom is another version of its code: all its runs are recomputed, and
    # only those (every run of dr finished before the crash)
    assert set(rerun.computed) == {("boom", k, r) for k in cfg.stages for r in range(3)}
    fresh = reproduce(cfg, tmp_path / "fresh", specs=fixed, n_jobs=1)
    assert [r.to_json() for r in rerun.records] == [r.to_json() for r in fresh.records]
    assert _outputs(tmp_path) == _outputs(tmp_path / "fresh")


def test_a_damaged_record_is_recomputed(tmp_path):
    cfg = small(runs=1, trackers=("dr",), stages=(3,))
    run_experiment(cfg, tmp_path, specs=SPECS, n_jobs=1)
    path = tmp_path / "runs" / cfg.key() / "dr-stage3-run0.json"
    good = path.read_text()
    path.write_text(good[: len(good) // 2])
    res = run_experiment(cfg, tmp_path, specs=SPECS, n_jobs=1)
    assert res.computed == (("dr", 3, 0),) and path.read_text() == good


def test_records_of_different_configurations_do_not_mix(tmp_path):
    a = small(runs=1, trackers=("dr",), stages=(3,))
    b = a.replace(steps_per_location=11)
    run_experiment(a, tmp_path, specs=SPECS, n_jobs=1)
    res = run_experiment(b, tmp_path, specs=SPECS, n_jobs=1)
    assert res.computed == (("dr", 3, 0),)
    assert {p.name for p in (tmp_path / "runs").iterdir()} == {a.key(), b.key()}


def test_same_seed_same_outputs_bit_for_bit(tmp_path):
    cfg = small(runs=2, trackers=("dr", "gain"))
    reproduce(cfg, tmp_path / "a", specs=SPECS, n_jobs=1)
    reproduce(cfg, tmp_path / "b", specs=SPECS, n_jobs=2, backend="threading")
    assert _outputs(tmp_path / "a") == _outputs(tmp_path / "b")


# ----------------------------------------------------------------- records
def test_record_json_round_trip_is_exact():
    rec = evaluate_run(small(), SPECS["dr"], 3, 1, training={"stage": {"steps": 3}})
    back = RunRecord.from_json(rec.to_json())
    for f in ("chosen", "view", "belief", "visible"):
        a, b = getattr(rec, f), getattr(back, f)
        assert a.dtype.kind == b.dtype.kind and a.shape == b.shape
        assert np.array_equal(a, b)
    assert back.to_json() == rec.to_json() and back.filename == "dr-stage3-run1.json"
    with pytest.raises(ValueError, match="format"):
        RunRecord.from_json(rec.to_json().replace(f'"format": {RECORD_FORMAT}', '"format": 99'))


# ------------------------------------------------------------------ config
def test_config_json_round_trip_and_key():
    cfg = ExperimentConfig(runs=3, robot=RobotParams(v_max=0.6),
                           scene=ThreeCupsScene(side=0.6), training={"lr": 0.1},
                           tracker_options={"mpc": {"horizon": 5}}, landmark=1)
    d = cfg.to_dict()
    text = json.dumps(d, allow_nan=False)  # strict JSON: no inf, no NaN
    back = ExperimentConfig.from_dict(json.loads(text))
    assert back == cfg and back.key() == cfg.key()
    assert d["robot"]["turret_limits"] == ["-inf", "inf"]


def test_config_key_ignores_only_the_selection_fields():
    cfg = ExperimentConfig()
    same = [cfg.replace(runs=3), cfg.replace(trackers=("ekf",)), cfg.replace(stages=(1,))]
    assert {c.key() for c in same} == {cfg.key()}
    changed = [
        cfg.replace(seed=1), cfg.replace(steps_per_location=17), cfg.replace(landmark=0),
        cfg.replace(curriculum="all_at_once"), cfg.replace(locomotion="active"),
        cfg.replace(vision_during_move=True), cfg.replace(training={"x": 1}),
        cfg.replace(tracker_options={"ekf": {"gain": 0.5}}), cfg.replace(speed_noise=0.0),
        cfg.replace(field_of_view=1.0), cfg.replace(body_share=0.25),
        cfg.replace(scene=ThreeCupsScene(circle_radius=2.0)),
        cfg.replace(robot=RobotParams(dt=0.2)),
    ]
    keys = [c.key() for c in changed]
    assert len(set(keys)) == len(keys) and cfg.key() not in keys


def test_config_does_not_share_the_callers_dicts():
    training = {"lr": [0.1]}
    cfg = ExperimentConfig(training=training)
    key = cfg.key()
    training["lr"].append(9)
    assert cfg.training == {"lr": [0.1]} and cfg.key() == key


@pytest.mark.parametrize(
    "changes, err, match",
    [
        (dict(runs=0), ValueError, "runs must be >= 1"),
        (dict(runs=2.0), TypeError, "runs must be an integer"),
        (dict(seed=-1), ValueError, "seed"),
        (dict(trackers="ekf"), TypeError, "trackers must be a sequence"),
        (dict(trackers=()), ValueError, "trackers must be non-empty"),
        (dict(trackers=("ekf", "ekf")), ValueError, "repeat"),
        (dict(trackers=("a/b",)), ValueError, "letters"),
        (dict(stages=(4,)), ValueError, "stages"),
        (dict(stages=(1, 1)), ValueError, "stages"),
        (dict(scene="x"), TypeError, "scene"),
        (dict(robot=None), TypeError, "robot"),
        (dict(steps_per_location=0), ValueError, "steps_per_location"),
        (dict(steps_per_location=5), ValueError, "steps_per_location=5"),  # too fast
        (dict(field_of_view=7.0), ValueError, "field_of_view"),
        (dict(speed_noise=-1.0), ValueError, "speed_noise"),
        (dict(bearing_noise=float("nan")), ValueError, "bearing_noise"),
        (dict(body_share=2.0), ValueError, "body_share"),
        (dict(locomotion="walk"), ValueError, "locomotion"),
        (dict(vision_during_move=1), TypeError, "vision_during_move"),
        (dict(landmark=3), ValueError, "landmark"),
        (dict(curriculum="x"), ValueError, "curriculum"),
        (dict(training=[1]), TypeError, "training"),
        (dict(training={"a": object()}), TypeError, "training"),
        (dict(training={"a": float("nan")}), ValueError, "training"),
        (dict(tracker_options={"ekf": 1}), TypeError, "tracker_options"),
    ],
)
def test_config_rejects_bad_values(changes, err, match):
    with pytest.raises(err, match=match):
        ExperimentConfig(**changes)


def test_run_experiment_rejects_bad_arguments_before_any_work(tmp_path):
    out = tmp_path / "never"
    with pytest.raises(ValueError, match="unknown"):
        run_experiment(small(trackers=("nope",)), out, specs=SPECS)
    with pytest.raises(ValueError, match="n_jobs"):
        run_experiment(small(), out, specs=SPECS, n_jobs=0)
    with pytest.raises(TypeError, match="specs"):
        run_experiment(small(), out, specs={"dr": build_dr})
    with pytest.raises(TypeError, match="config"):
        run_experiment({"runs": 1}, out)
    assert not out.exists()
    afile = tmp_path / "file"
    afile.write_text("x")
    with pytest.raises(ValueError, match="out must be a folder"):
        run_experiment(small(), afile, specs=SPECS)
    with pytest.raises(ValueError, match="writable"):
        run_experiment(small(), afile / "sub", specs=SPECS)


def test_library_tracker_names():
    assert TRACKER_NAMES == ("learned", "ekf", "mpc", "still")
    specs = tracker_specs()
    assert set(TRACKER_NAMES) <= set(specs) and specs["learned"].train is not None
    assert ExperimentConfig().trackers == TRACKER_NAMES


# --------------------------------------------------------------- file I/O
def test_atomic_write_replaces_whole_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "f.txt"
    atomic_write(p, "old")
    atomic_write(p, b"new")
    assert p.read_bytes() == b"new"
    assert [q.name for q in tmp_path.iterdir()] == ["f.txt"]
    mask = os.umask(0)
    os.umask(mask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~mask
    with pytest.raises(TypeError):
        atomic_write(p, 123)
    assert p.read_bytes() == b"new" and len(list(tmp_path.iterdir())) == 1


def test_check_output_dir(tmp_path):
    target = tmp_path / "a" / "b"
    assert check_output_dir(target, create=False) == target and not (tmp_path / "a").exists()
    assert check_output_dir(target).is_dir()
    (tmp_path / "f").write_text("")
    for bad in (tmp_path / "f", tmp_path / "f" / "x"):
        with pytest.raises(ValueError, match="out must be"):
            check_output_dir(bad)
        with pytest.raises(ValueError, match="out must be"):
            check_output_dir(bad, create=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "f"]


# -------------------------------------------------------------- outputs
def test_summary_and_choices_follow_the_documented_format(tmp_path):
    cfg = small(runs=2, trackers=("still", "dr"))
    res = reproduce(cfg, tmp_path, specs=SPECS, n_jobs=1)
    assert isinstance(res, ExperimentResult)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert set(s) >= {"scene", "egocentric_rate_geometry", "trackers", "config", "seconds"}
    assert s["seconds"] > 0
    sc = s["scene"]
    assert set(sc) >= {"cups", "target", "cup_radius", "field_of_view", "locations"}
    assert sc["field_of_view"] == pytest.approx(math.radians(48.8))
    assert len(sc["cups"]) == 3 and len(sc["locations"]) == 20
    assert s["egocentric_rate_geometry"] == pytest.approx(0.35)
    for name in ("still", "dr"):
        for k in (1, 2, 3):
            entry = s["trackers"][name][f"stage{k}"]
            assert set(entry) >= {"p_A", "p_B", "p_C", "agree_egocentric",
                                  "agree_allocentric", "n"}
            assert entry["n"] == 2
            assert entry["p_A"] + entry["p_B"] + entry["p_C"] == pytest.approx(1.0)
    assert ExperimentConfig.from_dict(s["config"]) == cfg
    # the egocentric choice recomputed from the summary's numbers alone: the cup
    # seen at the same angle from `facing` as the target was at location 0
    cups = np.array(sc["cups"])
    locs = np.array(sc["locations"])
    ang = _wrap(locs[:, 2, None] - np.arctan2(cups[None, :, 1] - locs[:, 1, None],
                                              cups[None, :, 0] - locs[:, 0, None]))
    ego = np.argmin(np.abs(_wrap(ang - ang[0, sc["target"]])), axis=1)
    assert np.mean(ego == sc["target"]) == pytest.approx(s["egocentric_rate_geometry"])
    lines = (tmp_path / "choices.csv").read_text().splitlines()
    assert lines[0] == "tracker,stage,run,location,chosen,target,egocentric,occluded"
    assert len(lines) == 1 + 2 * 3 * 2 * 20
    rows = [ln.split(",") for ln in lines[1:]]
    still1 = [r for r in rows if r[0] == "still" and r[1] == "1" and r[7] == "0"]
    assert still1 and all(r[4] == r[6] for r in still1)  # egocentric where unoccluded
    assert [int(r[6]) for r in rows[:20]] == ego.tolist()
    for name in ("figure5.png", "figure6.png", "figure7.png", "trackers.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------- the library's learned tracker
TINY = {"teacher": {"forward_stop": {"max_steps": 150}, "inverse_stop": {"max_steps": 80},
                    "record_every": 50},
        "experience": {"n_episodes": 1, "n_steps": 150}}
TINY_ONLINE = {"teacher": TINY["teacher"], "experience": {"episode_steps": 150}}


@pytest.mark.parametrize("learning", ["online", "scripted"])
def test_learned_tracker_batches_and_cache_do_not_change_a_run(tmp_path, learning):
    pytest.importorskip("mentaltrack.trackers.learned")
    cfg = small(runs=8, trackers=("learned",), stages=(1, 3), learning=learning,
                training=TINY if learning == "scripted" else TINY_ONLINE)
    one = run_experiment(cfg, tmp_path / "a", n_jobs=1)  # one batch of 8
    two = run_experiment(cfg, tmp_path / "b", n_jobs=2, backend="threading")  # two of 4
    assert [r.to_json() for r in one.records] == [r.to_json() for r in two.records]
    alone = run_experiment(cfg.replace(runs=1), n_jobs=1)  # run 0 trained alone
    assert alone.record("learned", 3, 0).to_json() == one.record("learned", 3, 0).to_json()
    chain = one.record("learned", 3, 5).training["chain"]
    assert [c["stage"] for c in chain] == [1, 2, 3]
    assert all(c["forward_steps"] <= 150 and c["inverse_steps"] <= 80 for c in chain)
    # records lost, models kept on disk (pickled LearnedPair): the same records
    for p in (tmp_path / "a" / "runs" / cfg.key()).glob("learned-stage3-*.json"):
        p.unlink()
    again = run_experiment(cfg, tmp_path / "a", n_jobs=1)
    assert len(again.computed) == 8
    assert [r.to_json() for r in again.records] == [r.to_json() for r in one.records]


@pytest.mark.parametrize(
    "training, err, match",
    [
        ({"nope": {}}, ValueError, "training must have only the keys"),
        ({"teacher": {"hidden": 0}}, ValueError, "hidden"),
        ({"teacher": {"colour": 1}}, TypeError, "training has a bad entry"),
        ({"experience": {"episode_steps": 1}}, ValueError, "episode_steps"),
        ({"experience": {"n_steps": 1}}, TypeError, "training has a bad entry"),  # online
        ({"experience": {"n_steps": 1}, "scripted": True}, ValueError, "n_steps"),
    ],
)
def test_learned_training_entries_are_checked_before_any_work(tmp_path, training, err, match):
    pytest.importorskip("mentaltrack.trackers.learned")
    out = tmp_path / "never"
    training = dict(training)
    learning = "scripted" if training.pop("scripted", False) else "online"
    with pytest.raises(err, match=match):
        run_experiment(small(trackers=("ekf", "learned"), training=training,
                             learning=learning), out)
    assert not out.exists()


def test_a_learner_trains_in_one_batch_while_trips_fill_the_other_workers():
    # a vectorised batch costs little more than one run: with trips of a tracker that does
    # not learn to fill the other worker, the learner is not split; alone, it is
    TRAIN_CALLS.clear()
    run_experiment(small(runs=8, trackers=("gain", "still"), stages=(1,)), specs=SPECS,
                   n_jobs=2, backend="threading")
    assert [runs for _, runs, _ in TRAIN_CALLS] == [tuple(range(8))]
    TRAIN_CALLS.clear()
    run_experiment(small(runs=8, trackers=("gain",), stages=(1,)), specs=SPECS, n_jobs=2,
                   backend="threading")
    assert sorted(runs for _, runs, _ in TRAIN_CALLS) == [(0, 2, 4, 6), (1, 3, 5, 7)]
