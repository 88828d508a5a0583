"""Results as data: :meth:`ExperimentResult.load` and :meth:`ExperimentResult.to_frame`.

Oracles: a folder written by ``reproduce`` is read back with the sweep, the
trips and the training patched to raise (nothing may be computed) and every
write of the store patched to raise (nothing may be written); the loaded
result must render ``choices.csv`` and ``summary.json`` byte for byte as they
are in the folder, and its tidy frame must give the same per-location correct
rates as ``choices.csv`` read with the csv module. An incomplete or damaged
folder is an error naming what is missing or damaged, never a recomputation.
"""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from test_experiment import SPECS, TRAIN_CALLS, small

import mentaltrack.tasks.experiment as experiment
import mentaltrack.tasks.protocol as protocol
from mentaltrack.tasks import ExperimentConfig, Scene
from mentaltrack.tasks.experiment import run_experiment
from mentaltrack.tasks.registry import TrackerSpec
from mentaltrack.tasks.reproduction import reproduce
from mentaltrack.tasks.results import ExperimentResult, stage_number
from mentaltrack.tasks.store import (
    DamagedFileError,
    FolderInUseError,
    StaleFileWarning,
    Store,
    atomic_write,
)

pytestmark = pytest.mark.filterwarnings("ignore:specs .* are not named in config.trackers")
pd = pytest.importorskip("pandas")

ROOT = Path(__file__).resolve().parent.parent


def _snapshot(folder: Path) -> dict:
    """Every file of the folder: its bytes and its modification time."""
    return {str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """A ``reproduce`` folder: a learner, two stand-ins and the library's EKF, 3 runs."""
    out = tmp_path_factory.mktemp("reproduce")
    cfg = small(runs=3, trackers=("gain", "dr", "still", "ekf"), stages=(1, 2, 3))
    result = reproduce(cfg, out, specs=SPECS, n_jobs=1)
    return cfg, out, result


def _forbid_computing(monkeypatch):
    """Make every way of computing or writing raise."""
    def refuse(*args, **kwargs):
        raise AssertionError("ExperimentResult.load computed or wrote something")

    for name in ("run_experiment", "_sweep", "evaluate_run", "evaluate_runs", "_train_and_test",
                 "_test_batch", "mental_tracking_trips"):
        monkeypatch.setattr(experiment, name, refuse)
    for name in ("mental_tracking_trip", "mental_tracking_trips"):
        monkeypatch.setattr(protocol, name, refuse)
    for name in ("save_record", "save_models", "write_json", "write_arrays", "commit",
                 "_recover"):
        monkeypatch.setattr(Store, name, refuse)
    import mentaltrack.tasks.store as store

    monkeypatch.setattr(store, "atomic_write", refuse)


@pytest.fixture
def nothing_computed(monkeypatch):
    """Nothing may be computed or written in the test (and the learner is never trained)."""
    _forbid_computing(monkeypatch)
    TRAIN_CALLS.clear()
    yield
    assert TRAIN_CALLS == []


def _csv_rates(text: str) -> dict:
    """Per (tracker, stage, location) correct rate over runs, from choices.csv's text."""
    hits: dict = {}
    for row in csv.DictReader(io.StringIO(text)):
        key = (row["tracker"], int(row["stage"]), int(row["location"]))
        hits.setdefault(key, []).append(row["chosen"] == row["target"])
    return {k: float(np.mean(v)) for k, v in hits.items()}


# ------------------------------------------------------------ the must-show
def test_load_to_frame_gives_choices_csv_s_per_location_correct_rates_without_computing(
        folder, nothing_computed):
    cfg, out, _ = folder
    before = _snapshot(out)
    frame = ExperimentResult.load(out).to_frame()
    rates = frame[frame.chosen].groupby(["tracker", "stage", "location"]).target.mean()
    want = _csv_rates((out / "choices.csv").read_text())
    assert len(rates) == len(want) == 4 * 3 * 20
    assert {k: float(v) for k, v in rates.items()} == want
    assert _snapshot(out) == before  # not a byte, not a time stamp changed


def test_a_loaded_result_renders_the_folder_s_outputs_byte_for_byte(folder, nothing_computed):
    cfg, out, computed = folder
    loaded = ExperimentResult.load(out)
    assert loaded.config == cfg and loaded.computed == ()
    assert [r.to_json() for r in loaded.records] == [r.to_json() for r in computed.records]
    assert loaded.choices_csv() == (out / "choices.csv").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert json.dumps(loaded.summary_dict(), indent=1, sort_keys=True) + "\n" == \
        (out / "summary.json").read_text()
    assert loaded.seconds == summary["seconds"]
    assert loaded.versions == computed.versions == {n: SPECS[n].version if n in SPECS else "1"
                                                    for n in cfg.trackers}
    assert summary["tracker_versions"] == loaded.versions


# ------------------------------------------------------------------ frame
def test_the_frame_is_tidy_and_holds_every_record_exactly(folder):
    cfg, out, result = folder
    frame = result.to_frame()
    m, n = cfg.scene.n_cups, cfg.scene.n_locations
    assert tuple(frame.columns) == ExperimentResult.FRAME_COLUMNS
    assert len(frame) == len(result.records) * n * m
    assert not frame.duplicated(["tracker", "stage", "run", "location", "cup"]).any()
    assert (frame.groupby(["tracker", "stage", "run", "location"]).chosen.sum() == 1).all()
    for col, kind in (("stage", "i"), ("run", "i"), ("location", "i"), ("cup", "i"),
                      ("chosen", "b"), ("target", "b"), ("egocentric", "b"),
                      ("occluded", "b"), ("visible", "b"), ("true_bearing", "f"),
                      ("believed_bearing", "f")):
        assert frame[col].dtype.kind == kind, col
    assert frame.stage.unique().tolist() == [1, 2, 3]  # numbers, not "stage1"
    for rec in result.records[::7]:
        rows = frame[(frame.tracker == rec.tracker) & (frame.stage == rec.stage)
                     & (frame.run == rec.run)]
        np.testing.assert_array_equal(rows.true_bearing.to_numpy().reshape(n, m), rec.view)
        np.testing.assert_array_equal(rows.believed_bearing.to_numpy().reshape(n, m),
                                      rec.belief)
        np.testing.assert_array_equal(rows.visible.to_numpy().reshape(n, m), rec.visible)
        np.testing.assert_array_equal(rows[rows.chosen].cup.to_numpy(), rec.chosen)
    one = frame[(frame.tracker == "dr") & (frame.stage == 3) & (frame.run == 0)]
    np.testing.assert_array_equal(one[one.egocentric].cup, cfg.scene.egocentric_prediction)
    np.testing.assert_array_equal(one[one.cup == 0].occluded, cfg.scene.occluded())
    assert one[one.target].label.unique().tolist() == [cfg.scene.labels[cfg.scene.target]]


def test_the_frame_s_rates_equal_the_summaries(folder):
    cfg, out, result = folder
    frame = result.to_frame()
    picked = frame[frame.chosen]
    for (name, k), rows in picked.groupby(["tracker", "stage"]):
        s = result.stage_summary(name, k)
        assert rows.target.mean() == pytest.approx(s.correct.mean, abs=1e-12)
        scored = rows[~rows.occluded]
        assert scored.egocentric.mean() == pytest.approx(s.agree_egocentric.mean, abs=1e-12)


def test_a_four_cup_result_has_four_rows_per_location(tmp_path):
    scene = Scene(cups=[(0.25, 0.25), (-0.25, 0.25), (-0.25, -0.25), (0.25, -0.25)],
                  labels=("A", "B", "C", "D"), target=1)
    cfg = small(runs=1, trackers=("dr",), stages=(3,), scene=scene)
    reproduce(cfg, tmp_path, specs=SPECS, n_jobs=1)
    # its records are reused (they were recomputed, as damaged, when read for 3 cups)
    assert run_experiment(cfg, tmp_path, specs=SPECS, n_jobs=1).computed == ()
    frame = ExperimentResult.load(tmp_path).to_frame()
    assert len(frame) == 20 * 4 and set(frame.label) == {"A", "B", "C", "D"}
    assert frame[frame.target].cup.unique().tolist() == [1]
    want = _csv_rates((tmp_path / "choices.csv").read_text())
    got = frame[frame.chosen].groupby(["tracker", "stage", "location"]).target.mean()
    assert {k: float(v) for k, v in got.items()} == want


def test_an_empty_result_gives_an_empty_frame_of_the_same_columns():
    cfg = small(runs=1, trackers=("dr",), stages=(3,))
    empty = ExperimentResult(cfg, (), {}, (), 0.0)
    frame = empty.to_frame()
    assert len(frame) == 0 and tuple(frame.columns) == ExperimentResult.FRAME_COLUMNS


def test_to_frame_without_pandas_says_how_to_install_it(folder, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ImportError, match=r"mentaltrack\[pandas\]"):
        folder[2].to_frame()


# -------------------------------------------------------------- stage keys
def test_both_stage_forms_are_accepted_where_a_stage_is_taken(folder):
    result = folder[2]
    np.testing.assert_array_equal(result.chosen("dr", "stage3"), result.chosen("dr", 3))
    assert result.record("dr", "stage1", 0) is result.record("dr", 1, 0)
    assert result.stage_summary("ekf", "stage2") is result.summaries["ekf"][2]
    assert stage_number(np.int64(2)) == 2
    for bad, exc in (("3", ValueError), ("Stage3", ValueError), ("stage", ValueError),
                     (True, TypeError), (3.0, TypeError), (None, TypeError)):
        with pytest.raises(exc, match="stage must be"):
            stage_number(bad)
    with pytest.raises(KeyError, match="no summary"):
        result.stage_summary("dr", "stage9")
    from mentaltrack.tasks.figures import figure_caption

    assert figure_caption(result, "view", tracker="dr", stage="stage3") == \
        figure_caption(result, "view", tracker="dr", stage=3)
    with pytest.raises(ValueError, match="stage must be one of"):
        figure_caption(result, "view", tracker="dr", stage="stage4")


# ------------------------------------------------------- without summary.json
def test_load_with_a_config_reads_a_run_experiment_folder(tmp_path, monkeypatch):
    cfg = small(runs=2, trackers=("dr",), stages=(1, 3))
    run_experiment(cfg, tmp_path, specs=SPECS, n_jobs=1)
    _forbid_computing(monkeypatch)
    with pytest.raises(FileNotFoundError, match="give config="):
        ExperimentResult.load(tmp_path)
    loaded = ExperimentResult.load(tmp_path, config=cfg)
    assert loaded.seconds == 0.0 and loaded.versions == {"dr": SPECS["dr"].version}
    assert len(loaded.to_frame()) == 2 * 2 * 20 * 3
    with pytest.raises(FileNotFoundError, match="4 of the 8 records"):  # a larger sweep
        ExperimentResult.load(tmp_path, config=cfg.replace(trackers=("dr", "still")))


# ------------------------------------------------------ incomplete, damaged
def _copy(folder, tmp_path) -> Path:
    import shutil

    dest = tmp_path / "copy"
    shutil.copytree(folder[1], dest)
    return dest


def test_a_missing_record_is_named(folder, tmp_path, nothing_computed):
    out = _copy(folder, tmp_path)
    cfg = folder[0]
    gone = out / "runs" / cfg.key() / "ekf-stage2-run1.json"
    gone.unlink()
    with pytest.raises(FileNotFoundError, match="1 of the 36 records") as info:
        ExperimentResult.load(out)
    assert str(gone) in str(info.value)
    assert not gone.exists()  # and not recomputed


def test_a_damaged_record_is_an_error_and_stays_as_it_is(folder, tmp_path, nothing_computed):
    out = _copy(folder, tmp_path)
    path = out / "runs" / folder[0].key() / "dr-stage3-run2.json"
    doc = json.loads(path.read_text())
    doc["content"]["chosen"][5] = (doc["content"]["chosen"][5] + 1) % 3  # digest not redone
    path.write_text(json.dumps(doc))
    damaged = path.read_bytes()
    with pytest.raises(DamagedFileError, match="does not match its checksum") as info:
        ExperimentResult.load(out)
    assert str(path) in str(info.value)
    assert path.read_bytes() == damaged


def test_a_record_of_another_run_is_an_error(folder, tmp_path, nothing_computed):
    out = _copy(folder, tmp_path)
    runs = out / "runs" / folder[0].key()
    (runs / "dr-stage3-run2.json").write_bytes((runs / "dr-stage3-run1.json").read_bytes())
    with pytest.raises(DamagedFileError, match="belongs to"):
        ExperimentResult.load(out)


def test_an_edited_summary_or_a_missing_manifest_is_an_error(folder, tmp_path,
                                                             nothing_computed):
    out = _copy(folder, tmp_path)
    summary = out / "summary.json"
    summary.write_text(summary.read_text().replace('"n": 3', '"n": 4', 1))
    with pytest.raises(DamagedFileError, match="reproduce.manifest.json"):
        ExperimentResult.load(out)
    (out / "reproduce.manifest.json").unlink()
    with pytest.raises(FileNotFoundError, match="holds no reproduce.manifest.json"):
        ExperimentResult.load(out)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        ExperimentResult.load(tmp_path / "nowhere")
    assert not (tmp_path / "nowhere").exists()


def test_records_recomputed_after_the_summary_are_refused(folder, tmp_path):
    """The summary's records replaced by those of an edited tracker: load must not mix them."""
    out = _copy(folder, tmp_path)
    cfg = folder[0]

    def build_other(ctx):  # another tracker's code under the name "still"
        return SPECS["dr"].build(ctx)

    other = {"still": TrackerSpec("still", build_other)}
    with pytest.warns(StaleFileWarning, match="3 records of tracker 'still'"):
        run_experiment(cfg.replace(trackers=("still",), runs=1), out, specs=other, n_jobs=1)
    with pytest.raises(ValueError, match="different versions"):
        ExperimentResult.load(out)
    with pytest.warns(StaleFileWarning, match="6 records of tracker 'still'"):
        run_experiment(cfg.replace(trackers=("still",)), out, specs=other, n_jobs=1)
    with pytest.raises(ValueError, match="other tracker versions than the summary"):
        ExperimentResult.load(out)


def test_records_that_do_not_score_to_the_summary_are_refused(folder, tmp_path):
    out = _copy(folder, tmp_path)
    with Store.open(out) as store:  # an honest rewrite, of another content, by the store
        rec = ExperimentResult.load(out).record("dr", 3, 0)
        from dataclasses import replace

        store.save_record(folder[0], replace(rec, chosen=(rec.chosen + 1) % 3),
                          version=SPECS["dr"].version)
    with pytest.raises(ValueError, match=r"does not agree with the records .*dr\.stage3"):
        ExperimentResult.load(out)


def test_load_while_a_process_writes_the_folder_is_refused(folder, tmp_path):
    out = _copy(folder, tmp_path)
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(f"""
            import sys, time
            from mentaltrack.tasks.store import Store
            with Store.open({str(out)!r}):
                print("held", flush=True)
                sys.stdin.read()
        """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FolderInUseError, match=f"process {holder.pid}"):
            ExperimentResult.load(out)
    finally:
        holder.stdin.close()
        holder.wait(timeout=30)
    assert len(ExperimentResult.load(out).records) == 36


def test_two_readers_share_the_folder_and_a_writer_waits_for_them(folder, tmp_path):
    out = _copy(folder, tmp_path)
    with Store.open(out, readonly=True), Store.open(out, readonly=True):
        reader = subprocess.run(
            [sys.executable, "-c", "from mentaltrack.tasks.results import ExperimentResult; "
             f"print(len(ExperimentResult.load({str(out)!r}).records))"],
            capture_output=True, text=True, check=True)
        assert reader.stdout.strip() == "36"
        writer = subprocess.run(
            [sys.executable, "-c", "from mentaltrack.tasks.store import Store; "
             f"Store.open({str(out)!r})"], capture_output=True, text=True)
        assert writer.returncode != 0 and "FolderInUseError" in writer.stderr
        with pytest.raises(FolderInUseError, match="open read-only in this process"):
            Store.open(out)
    Store.open(out).close()  # the readers gone, a writer gets it


def test_load_checks_its_arguments(folder):
    with pytest.raises(TypeError, match="config must be an ExperimentConfig"):
        ExperimentResult.load(folder[1], config={"runs": 1})
    with pytest.raises(TypeError, match="out must be a path"):
        ExperimentResult.load(3)
    with pytest.raises(ValueError, match="out must be a folder"):
        ExperimentResult.load(folder[1] / "summary.json")


def test_an_interrupted_commit_is_named_not_finished_by_a_reader(folder, tmp_path):
    out = _copy(folder, tmp_path)
    journal = out / ".commit-reproduce"
    journal.mkdir()
    atomic_write(journal / "reproduce.manifest.json", "{}")
    with pytest.raises(FileNotFoundError, match="interrupted"):
        ExperimentResult.load(out)
    assert journal.is_dir()


def test_from_records_refuses_records_of_another_configuration(folder):
    cfg, _, result = folder
    with pytest.raises(ValueError, match="records must be the 36"):
        ExperimentResult.from_records(cfg, result.records[:-1])
    with pytest.raises(TypeError, match="config must be"):
        ExperimentResult.from_records("cfg", result.records)
    again = ExperimentResult.from_records(cfg, result.records)
    assert again.summary_dict()["trackers"] == result.summary_dict()["trackers"]
    assert isinstance(ExperimentConfig.from_dict(again.summary_dict()["config"]),
                      ExperimentConfig)
