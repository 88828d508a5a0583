"""The learning loop and preset as configuration, command-line flags and summary facts."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mentaltrack import cli
from mentaltrack.learners import StopRule
from mentaltrack.tasks.config import (
    LEARNING_LOOPS,
    PRESET_NAMES,
    QUICK_ONLINE_TRAINING,
    QUICK_TRAINING,
    ExperimentConfig,
)
from mentaltrack.tasks.experiment import run_experiment
from mentaltrack.tasks.registry import _learned_setup

TINY = {"teacher": {"forward_stop": {"max_steps": 120}, "inverse_stop": {"max_steps": 60}},
        "experience": {"episode_steps": 50}}


def test_the_defaults_learn_online_with_the_papers_preset():
    cfg = ExperimentConfig()
    assert (cfg.learning, cfg.preset) == ("online", "paper")
    assert cli._LEARNING == LEARNING_LOOPS and cli._PRESETS == PRESET_NAMES
    teacher, exp = _learned_setup(cfg)
    assert teacher.batch_size == 1 and not teacher.residual and teacher.optimizer == "sgd"
    assert teacher.forward_stop == StopRule() and type(exp).__name__ == "OnlineExperience"
    assert ExperimentConfig().key() != ExperimentConfig(learning="scripted").key()


@pytest.mark.parametrize("field, value", [("learning", "offline"), ("preset", "mine")])
def test_bad_learning_and_preset_are_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ExperimentConfig(**{field: value})


def test_training_changes_go_on_top_of_the_preset():
    cfg = ExperimentConfig(preset="library", learning="scripted",
                           training={"teacher": {"forward_stop": {"max_steps": 100}}})
    teacher, exp = _learned_setup(cfg)
    assert teacher.forward_stop == StopRule(max_steps=100, units="scaled")  # library's units kept
    assert teacher.residual and teacher.batch_size == 32
    assert type(exp).__name__ == "ExperienceConfig"
    assert ExperimentConfig.quick().training == QUICK_ONLINE_TRAINING
    assert ExperimentConfig.quick(learning="scripted").training == QUICK_TRAINING


def test_bad_teacher_entries_are_refused_before_any_work(tmp_path):
    out = tmp_path / "out"
    for bad, name in (({"phases": "both"}, "phases"), ({"babble_std": -1.0}, "babble_std"),
                      ({"batch_size": 2, "replay": 1}, "replay")):
        cfg = ExperimentConfig.quick(trackers=("learned",), training={"teacher": bad})
        with pytest.raises(ValueError, match=name):
            run_experiment(cfg, out)
    assert not (out / "runs").exists() or not any((out / "runs").rglob("*.json"))


@pytest.mark.parametrize("argv, message", [
    (["--learning", "offline"], "--learning"), (["--preset", "mine"], "--preset")])
def test_the_cli_refuses_bad_flags_in_one_line(tmp_path, capsys, argv, message):
    code = cli.main(["reproduce", "--out", str(tmp_path / "o"), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0]
    assert not (tmp_path / "o").exists()


def test_the_cli_passes_learning_and_preset_on():
    args = cli.build_parser().parse_args(["reproduce", "--out", "x", "--learning", "scripted",
                                          "--preset", "library"])
    cfg = cli._config(args, {"trackers": ("learned",), "scene": None})
    assert (cfg.learning, cfg.preset) == ("scripted", "library")


def test_summary_reports_training_per_stage_from_the_records():
    cfg = ExperimentConfig.quick(runs=3, trackers=("learned", "still"), stages=(1, 3),
                                 training=TINY)
    res = run_experiment(cfg, n_jobs=1)
    summary = json.loads(json.dumps(res.summary_dict()))
    assert "training" not in summary["trackers"]["still"]["stage1"]
    for k in (1, 3):
        block = summary["trackers"]["learned"][f"stage{k}"]["training"]
        infos = [res.record("learned", k, r).training["stage"] for r in range(3)]
        steps = [i["forward_steps"] for i in infos]
        assert block["forward_steps"] == {"median": float(np.median(steps)),
                                          "min": float(min(steps)), "max": float(max(steps))}
        assert block["forward_converged"] == sum(i["forward_converged"] for i in infos)
        assert block["inverse_converged"] == sum(i["inverse_converged"] for i in infos)
        assert block["runs"] == 3 and block["units"] == ["rad2", "rad2"]
        assert block["stop_rules"][0]["max_steps"] == 120
        ref = block["reference_errors"]
        assert ref["noise_floor"] < 5e-4 < ref["identity"]
        assert max(steps) <= 120
