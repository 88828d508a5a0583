"""Tests of the beyond-the-paper sweep (``mentaltrack.tasks.variants``).

Oracles: the stand-in trackers of ``test_experiment`` (a still head, a perfect
dead reckoner, a stand-in learner), whose behaviour under each switch is
known: a dead reckoner is allocentric exactly when its locomotion is active;
a landmark at the target is always chosen where it is visible; three staged
trainings of the stand-in learner take more steps than one and end better.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_experiment import SPECS, small

from mentaltrack.tasks.experiment import run_experiment
from mentaltrack.tasks.reproduction import reproduce
from mentaltrack.tasks.variants import (
    FAMILIES,
    Variant,
    VariantsResult,
    figure_variants,
    run_variants,
    variant_grid,
    write_variants,
)

# SPECS holds more trackers than most configurations name: that is deliberate here
pytestmark = pytest.mark.filterwarnings("ignore:specs .* are not named in config.trackers")


def test_grid_families_and_changes():
    base = small(trackers=("dr", "gain"))
    grid = variant_grid(base, SPECS)
    assert [v.family for v in grid] == ["curriculum"] * 2 + ["locomotion"] * 4 + ["landmark"] * 3
    cur = [v for v in grid if v.family == "curriculum"]
    assert all(v.changes["trackers"] == ("gain",) for v in cur)  # only the learner
    assert {v.changes["curriculum"] for v in cur} == {"staged", "all_at_once"}
    loco = {(v.changes["locomotion"], v.changes["vision_during_move"]) for v in grid
            if v.family == "locomotion"}
    assert loco == {("active", False), ("active", True), ("passive", False), ("passive", True)}
    assert [v.changes["landmark"] for v in grid if v.family == "landmark"] == [None, 0, 1]
    for v in grid:
        v.config(base)  # every variant is a valid configuration
    no_learner = variant_grid(small(trackers=("dr",)), SPECS)
    assert "curriculum" not in {v.family for v in no_learner}
    assert FAMILIES == ("curriculum", "locomotion", "landmark")


def test_variant_validation():
    with pytest.raises(ValueError, match="family"):
        Variant("colour", "x", {})
    with pytest.raises(TypeError, match="changes"):
        Variant("landmark", "x", [])
    with pytest.raises(ValueError, match="landmark"):
        Variant("landmark", "x", {"landmark": 7}).config(small())
    with pytest.raises(TypeError, match="variants"):
        run_variants(small(), variants=("x",))


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("variants")
    base = small(runs=2, trackers=("still", "dr", "gain"), speed_noise=0.0, turn_noise=0.0)
    return out, base, run_variants(base, out, specs=SPECS, n_jobs=1)


def test_locomotion_switch_decides_dead_reckoning(sweep):
    _, _, res = sweep
    for vision in ("no vision", "vision"):
        active = res.row("locomotion", f"active, {vision}", "dr", 3)
        passive = res.row("locomotion", f"passive, {vision}", "dr", 3)
        assert active.agree_allocentric.mean == pytest.approx(1.0)
        assert passive.agree_egocentric.mean == pytest.approx(1.0)
    still = res.row("locomotion", "active, no vision", "still", 3)
    assert still.agree_egocentric.mean == pytest.approx(1.0)  # no tracking at all


def test_landmark_at_the_target_is_chosen_where_visible(sweep):
    _, base, res = sweep
    i = [v.name for v in res.variants].index("target")
    r = res.results[i]
    for rec in r.records:
        seen = rec.visible[:, base.scene.target]
        assert (rec.chosen[seen] == base.scene.target).all()
    none = res.row("landmark", "none", "still", 1)
    target = res.row("landmark", "target", "still", 1)
    assert none.correct.mean == pytest.approx(base.scene.egocentric_rate)
    assert target.correct.mean > 0.7 > none.correct.mean


def test_curriculum_steps_and_score(sweep):
    _, _, res = sweep
    staged = res.row("curriculum", "staged", "gain", 3)
    at_once = res.row("curriculum", "all at once", "gain", 3)
    assert staged.cumulative_training_steps > 2 * at_once.cumulative_training_steps > 0
    assert at_once.training_steps == at_once.cumulative_training_steps
    assert staged.correct.mean > at_once.correct.mean


def test_rows_are_the_experiments_summaries(sweep):
    _, _, res = sweep
    assert len(res.rows) == sum(len(r.config.trackers) * len(r.config.stages)
                                for r in res.results)
    for v, r in zip(res.variants, res.results, strict=True):
        for name, by_stage in r.summaries.items():
            for k, s in by_stage.items():
                row = res.row(v.family, v.name, name, k)
                assert row.correct == s.correct and row.n_runs == s.n_runs


def test_sweep_is_resumable_and_shares_the_papers_runs(sweep):
    out, base, res = sweep
    again = run_variants(base, out, specs=SPECS, n_jobs=1)
    assert all(r.computed == () for r in again.results)
    assert [row.to_dict() for row in again.rows] == [row.to_dict() for row in res.rows]
    # the paper's configuration (landmark "none") is reproduce's: nothing to compute
    paper = run_experiment(base, out, specs=SPECS, n_jobs=1)
    assert paper.computed == ()


def test_write_variants(sweep, tmp_path):
    _, _, res = sweep
    data = write_variants(res, tmp_path)
    on_disk = json.loads((tmp_path / "variants.json").read_text())
    assert on_disk == json.loads(json.dumps(data))
    assert set(on_disk) == {"base", "variants", "rows", "seconds"}
    assert len(on_disk["rows"]) == len(res.rows)
    assert {v["key"] for v in on_disk["variants"]} == {r.config.key() for r in res.results}
    assert (tmp_path / "variants.png").read_bytes()[:4] == b"\x89PNG"
    fig = figure_variants(res)
    assert len(fig.axes) == 3
    with pytest.raises(TypeError, match="VariantsResult"):
        figure_variants("x")
    assert isinstance(res, VariantsResult)


def test_variant_runs_reuse_a_reproduce_folder(tmp_path):
    base = small(runs=1, trackers=("dr",))
    reproduce(base, tmp_path, specs=SPECS, n_jobs=1)
    lm = [v for v in variant_grid(base, SPECS) if v.name == "none"]
    res = run_variants(base, tmp_path, variants=tuple(lm), specs=SPECS, n_jobs=1)
    assert res.results[0].computed == ()
    np.testing.assert_array_equal(res.results[0].chosen("dr", 3), np.zeros((1, 20), int))
