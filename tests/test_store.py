"""Tests of the output folder (``mentaltrack.tasks.store``): data, never code.

Oracles: a folder computed once is the reference; every damaged, foreign or
planted file must be reported with one warning naming it and recomputed, so
that the records and models end *byte-identical* to the reference; a planted
pickle must never run (its ``__reduce__`` would write a marker file). The
lock is checked with a second process holding it; the commit of outputs by
interrupting it before and after its commit point.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
from test_experiment import SPECS, TRAIN_CALLS, small

from mentaltrack.tasks.experiment import estimate_resources, run_experiment
from mentaltrack.tasks.registry import TrackerSpec
from mentaltrack.tasks.reproduction import reproduce
from mentaltrack.tasks.store import (
    PLAIN_DATA,
    DamagedFileWarning,
    FolderInUseError,
    ModelCodec,
    RunRecord,
    Store,
    Trained,
)

ROOT = Path(__file__).resolve().parent.parent


class Planted:
    """A pickle whose loading writes a marker file (it must never be loaded)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (Path(self.marker).write_text, ("unpickled: code ran",))


def _tree(folder: Path, sub: str) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted((folder / sub).rglob("*")) if p.is_file()}


def _resume(cfg, out, specs=SPECS):
    """Run again; return the result and the warnings naming a file of ``out``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run_experiment(cfg, out, specs=specs, n_jobs=1)
    named = [w for w in caught if str(out) in str(w.message)]
    assert all(issubclass(w.category, DamagedFileWarning) for w in named)
    return res, [str(w.message) for w in named]


def _model(out, cfg, name):
    """The model file ``<name>.*`` of the configuration (whatever its suffix)."""
    (path,) = (out / "models" / cfg.training_key()).glob(name + ".*")
    return path


@pytest.fixture
def folder(tmp_path):
    """A finished folder of the stand-in learner and a dead reckoner, and its bytes."""
    cfg = small(runs=2, trackers=("gain", "dr"), stages=(1, 3))
    out = tmp_path / "out"
    first = run_experiment(cfg, out, specs=SPECS, n_jobs=1)
    return cfg, out, first, _tree(out, "runs"), _tree(out, "models")


# --------------------------------------------------------------- no pickles
def test_a_planted_pickle_never_runs(folder, tmp_path):
    cfg, out, first, runs0, models0 = folder
    marker = tmp_path / "marker"
    import pickle

    bomb = pickle.dumps(Planted(marker))
    runs = out / "runs" / cfg.key()
    targets = [_model(out, cfg, "gain-model-stage1-run0"),
               _model(out, cfg, "gain-model-stage3-run0"),
               runs / "gain-stage3-run0.json", runs / "dr-stage1-run1.json"]
    for p in targets:
        p.write_bytes(bomb)
    legacy = targets[0].with_suffix(".pkl")  # where the first version kept its pickled models
    if legacy != targets[0]:
        legacy.write_bytes(bomb)
    TRAIN_CALLS.clear()
    res, warned = _resume(cfg, out)
    assert not marker.exists(), "a file of the folder was unpickled"
    assert len(warned) == len(targets)
    assert all(any(str(p) in w for w in warned) for p in targets)
    assert [r.to_json() for r in res.records] == [r.to_json() for r in first.records]
    assert _tree(out, "runs") == runs0
    legacy.unlink()
    assert _tree(out, "models") == models0


# ----------------------------------------------------------- damaged records
def _rewrite_record(path: Path, change) -> None:
    """Edit a record's content and recompute its checksum (a plausible, consistent file)."""
    from mentaltrack.learners.io import archive_digest

    doc = json.loads(path.read_text())
    change(doc.get("content", doc))
    if "sha256" in doc:
        doc["sha256"] = archive_digest(doc, {})
    path.write_text(json.dumps(doc, sort_keys=True))


def _edit_without_checksum(path: Path) -> None:
    doc = json.loads(path.read_text())
    content = doc.get("content", doc)
    content["chosen"][3] = (content["chosen"][3] + 1) % 3
    path.write_text(json.dumps(doc, sort_keys=True))


RECORD_DAMAGE = {
    "not UTF-8": lambda p: p.write_bytes(b"\xff\xfe\x00garbage\x80"),
    "a JSON list": lambda p: p.write_text("[1, 2, 3]"),
    "a JSON number": lambda p: p.write_text("42"),
    "JSON null": lambda p: p.write_text("null"),
    "empty": lambda p: p.write_bytes(b""),
    "truncated": lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]),
    "chosen of the wrong length": lambda p: _rewrite_record(
        p, lambda c: c.update(chosen=c["chosen"][:-1])),
    "chosen out of range": lambda p: _rewrite_record(p, lambda c: c["chosen"].__setitem__(0, 7)),
    "a NaN bearing": lambda p: _rewrite_record(p, lambda c: c["view"][0].__setitem__(0, None)),
    "bools for ints": lambda p: _rewrite_record(p, lambda c: c.update(failed_steps=True)),
    "a folder": lambda p: (p.unlink(), p.mkdir(), (p / "x").write_text("x")),
    "edited, checksum kept": _edit_without_checksum,
    "another format": lambda p: p.write_text(json.dumps({"format": 1, "tracker": "dr"})),
}


@pytest.mark.parametrize("how", sorted(RECORD_DAMAGE))
def test_a_damaged_record_is_recomputed_with_one_warning(folder, how):
    cfg, out, first, runs0, _ = folder
    path = out / "runs" / cfg.key() / "dr-stage3-run1.json"
    RECORD_DAMAGE[how](path)
    res, warned = _resume(cfg, out)
    assert res.computed == (("dr", 3, 1),)
    assert len(warned) == 1 and str(path) in warned[0], warned
    assert path.read_bytes() == runs0[str(path.relative_to(out))]
    if how == "a folder":
        assert (path.parent / (path.name + ".damaged") / "x").read_text() == "x"


def test_a_record_of_another_run_or_configuration_is_foreign(folder):
    cfg, out, first, runs0, _ = folder
    runs = out / "runs" / cfg.key()
    # another run's record copied under this one's name
    (runs / "dr-stage3-run1.json").write_bytes((runs / "dr-stage3-run0.json").read_bytes())
    # the same (tracker, stage, run) of another configuration
    other = cfg.replace(seed=7, trackers=("dr",), stages=(1,), runs=1)
    run_experiment(other, out, specs=SPECS, n_jobs=1)
    (runs / "dr-stage1-run0.json").write_bytes(
        (out / "runs" / other.key() / "dr-stage1-run0.json").read_bytes())
    res, warned = _resume(cfg, out)
    assert set(res.computed) == {("dr", 3, 1), ("dr", 1, 0)}
    assert len(warned) == 2 and all("belongs to" in w for w in warned)
    mine = f"runs/{cfg.key()}/"
    assert {k: v for k, v in _tree(out, "runs").items() if k.startswith(mine)} == {
        k: v for k, v in runs0.items() if k.startswith(mine)}


# ------------------------------------------------------------ damaged models
def _rewrite_model(path: Path, change, *, redigest: bool) -> None:
    from mentaltrack.learners.io import archive_digest

    with np.load(path) as d:
        arrays = {k: d[k] for k in d.files}
    header = json.loads(arrays.pop("header").tobytes())
    change(header, arrays)
    if redigest:
        header["sha256"] = archive_digest(header, arrays)
    np.savez(path, header=np.frombuffer(json.dumps(header).encode(), np.uint8), **arrays)


def _bump(arrays, name):
    a = arrays[name].copy()
    a.flat[0] = np.nextafter(a.flat[0], np.inf)
    arrays[name] = a


def _bump_gain(header, arrays):
    node = header["meta"]["model"]["tree"]  # the stand-in's model: one float, in the JSON
    node["json"] = float(np.nextafter(node["json"], np.inf))


MODEL_DAMAGE = {
    "garbage": lambda p: p.write_bytes(b"garbage"),
    "truncated": lambda p: p.write_bytes(p.read_bytes()[:100]),
    "empty": lambda p: p.write_bytes(b""),
    "an .npy": lambda p: p.write_bytes(_npy_bytes()),
    "a plain npz": lambda p: p.write_bytes(_plain_npz()),
    "a folder": lambda p: (p.unlink(), p.mkdir()),
    "one number changed": lambda p: _rewrite_model(p, _bump_gain, redigest=False),
    "its description edited": lambda p: _rewrite_model(
        p, lambda h, a: h["meta"]["info"].update(steps=1), redigest=False),
    "another codec": lambda p: _rewrite_model(
        p, lambda h, a: h["meta"].update(codec="learned-pair"), redigest=True),
    "a malformed tree": lambda p: _rewrite_model(
        p, lambda h, a: h["meta"]["model"].update(tree={"bogus": 1}), redigest=True),
}


def _plain_npz():
    import io

    buf = io.BytesIO()
    np.savez(buf, a=np.zeros(3))
    return buf.getvalue()


def _npy_bytes():
    import io

    buf = io.BytesIO()
    np.save(buf, np.zeros(3))
    return buf.getvalue()


@pytest.mark.parametrize("how", sorted(MODEL_DAMAGE))
def test_a_damaged_model_is_trained_again_with_one_warning(folder, how):
    cfg, out, first, runs0, models0 = folder
    path = _model(out, cfg, "gain-model-stage2-run0")
    MODEL_DAMAGE[how](path)
    (out / "runs" / cfg.key() / "gain-stage3-run0.json").unlink()  # needs stage 2's model
    TRAIN_CALLS.clear()
    res, warned = _resume(cfg, out)
    assert [(s, runs) for s, runs, _ in TRAIN_CALLS] == [(2, (0,))]  # stage 3's is intact
    assert len(warned) == 1 and str(path) in warned[0], warned
    assert res.record("gain", 3, 0).to_json() == first.record("gain", 3, 0).to_json()
    assert path.read_bytes() == models0[str(path.relative_to(out))]


def test_a_model_of_another_run_is_foreign(folder):
    cfg, out, first, runs0, models0 = folder
    _model(out, cfg, "gain-model-stage1-run1").write_bytes(
        _model(out, cfg, "gain-model-stage1-run0").read_bytes())
    for p in (out / "runs" / cfg.key()).glob("gain-*-run1.json"):
        p.unlink()
    TRAIN_CALLS.clear()
    res, warned = _resume(cfg, out)
    assert len(warned) == 1 and "belongs to" in warned[0] and "run1" in warned[0]
    assert [(s, runs) for s, runs, _ in TRAIN_CALLS] == [(1, (1,))]
    assert [r.to_json() for r in res.records] == [r.to_json() for r in first.records]


def test_a_learned_pair_with_an_edited_header_or_weight_is_trained_again(tmp_path):
    from test_experiment import TINY_ONLINE

    cfg = small(runs=1, trackers=("learned",), stages=(1,), training=TINY_ONLINE)
    out = tmp_path / "out"
    first = run_experiment(cfg, out, n_jobs=1)
    path = _model(out, cfg, "learned-model-stage1-run0")
    good = path.read_bytes()
    rec = out / "runs" / cfg.key() / "learned-stage1-run0.json"
    for change in (lambda h, a: h["meta"]["model"]["runs"][0].update(target=1),
                   lambda h, a: h["meta"]["model"]["runs"][0].update(desired_bearing=0.1),
                   lambda h, a: h["meta"]["model"]["runs"][0]["abilities"].update(
                       self_locomotion=True),
                   lambda h, a: _bump(a, "forward_weights")):
        path.write_bytes(good)
        _rewrite_model(path, change, redigest=False)
        rec.unlink()
        res, warned = _resume(cfg, out, specs=None)
        assert len(warned) == 1 and "digest" in warned[0], warned
        assert path.read_bytes() == good
        assert res.records[0].to_json() == first.records[0].to_json()


# ---------------------------------------------------------------- the codec
@pytest.mark.parametrize("model", [
    1.5, 3, None, True, "text", np.float32(2.5), np.int16(-3), np.arange(4.0),
    np.zeros((2, 3), dtype=bool), [1, 2.5, "x"], (1, (2, 3)),
    {"w": np.ones(3), "meta": {"n": 3, "names": ("a", "b")}, "flag": False},
])
def test_plain_data_round_trips_exactly_with_its_types(model):
    back, arrays, meta = PLAIN_DATA.round_trip(model)
    assert type(back) is type(model)
    if isinstance(model, dict):
        assert back.keys() == model.keys()
        assert np.array_equal(back["w"], model["w"]) and back["meta"] == model["meta"]
        assert type(back["meta"]["names"]) is tuple
    elif isinstance(model, np.ndarray):
        assert back.dtype == model.dtype and np.array_equal(back, model)
    else:
        assert back == model
        if isinstance(model, np.generic):
            assert back.dtype == model.dtype


@pytest.mark.parametrize("model, match", [
    (object(), "plain data"), ({1: 2}, "str keys"), (float("nan"), "finite"),
    (np.array(["a"]), "numeric"), (lambda: 0, "plain data"),
])
def test_plain_data_refuses_what_it_cannot_store(model, match):
    with pytest.raises(TypeError, match=match):
        PLAIN_DATA.round_trip(model)


def test_a_custom_codec_stores_an_object_and_a_trainer_that_returns_code_is_refused(tmp_path):
    class Gain:
        def __init__(self, g):
            self.g = float(g)

    codec = ModelCodec("gain", lambda m: ({"g": np.array([m.g])}, {}),
                       lambda arrays, meta: Gain(arrays["g"][0]))

    def train(ctx):
        return [Trained(Gain(1.0 + ctx.stage), {"steps": 1}) for _ in ctx.runs]

    def build(ctx):
        import dataclasses

        return SPECS["gain"].build(dataclasses.replace(ctx, model=ctx.model.g))

    cfg = small(runs=1, trackers=("obj",), stages=(3,))
    spec = TrackerSpec("obj", build, train, codec=codec)
    a = run_experiment(cfg, tmp_path / "a", specs={"obj": spec}, n_jobs=1)
    (tmp_path / "a" / "runs" / cfg.key() / "obj-stage3-run0.json").unlink()
    b = run_experiment(cfg, tmp_path / "a", specs={"obj": spec}, n_jobs=1)
    assert a.records[0].to_json() == b.records[0].to_json()
    # without a codec, an object is not plain data: refused, with the way out named
    with pytest.raises(TypeError, match="ModelCodec"):
        run_experiment(cfg, tmp_path / "b", specs={"obj": TrackerSpec("obj", build, train)},
                       n_jobs=1)


# -------------------------------------------------------------------- lock
_HOLD = textwrap.dedent("""
    import sys, time
    from mentaltrack.tasks.store import Store
    with Store.open(sys.argv[1]):
        print("locked", flush=True)
        sys.stdin.readline()
""")


def _holder(out):
    proc = subprocess.Popen([sys.executable, "-c", _HOLD, str(out)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_process_on_the_folder_is_refused_before_any_work(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    holder = _holder(out)
    try:
        cfg = small(runs=1, trackers=("spy",), stages=(3,))
        from test_experiment import CALLS

        CALLS.clear()
        with pytest.raises(FolderInUseError, match=f"process {holder.pid}"):
            reproduce(cfg, out, specs=SPECS, n_jobs=1)
        assert CALLS == [] and sorted(p.name for p in out.iterdir()) == [".mentaltrack.lock"]
        proc = subprocess.run([sys.executable, "-m", "mentaltrack.cli", "reproduce", "--quick",
                               "--out", str(out), "--trackers", "ekf", "--no-progress"],
                              capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert proc.returncode == 2 and proc.stdout == ""
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "in use by process" in lines[0], proc.stderr
        # a waiting open gets the folder once the holder is done
        holder.stdin.write("\n")
        holder.stdin.flush()
        with Store.open(out, timeout=30) as store:
            assert store.root == out
    finally:
        holder.kill()
        holder.wait()


def test_the_lock_is_reentrant_within_a_process(tmp_path):
    with Store.open(tmp_path) as a, Store.open(tmp_path) as b:
        assert a.root == b.root
    with Store.open(tmp_path):  # released: open again
        pass
    proc = subprocess.run([sys.executable, "-c", _HOLD.replace(
        "sys.stdin.readline()", "pass"), str(tmp_path)], capture_output=True, text=True,
        cwd=ROOT, timeout=60)
    assert proc.returncode == 0 and "locked" in proc.stdout


# ------------------------------------------------------------------ commits
def _outputs(out):
    return {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.is_file()
            and not p.name.startswith(".")}


def test_outputs_commit_as_one(tmp_path, monkeypatch):
    import mentaltrack.tasks.store as st

    with Store.open(tmp_path) as store:
        with store.commit("demo") as c:
            c.write("a.txt", "old a")
            c.write("b.txt", "old b")
        old = _outputs(tmp_path)
        assert store.verify_outputs("demo") == ()

        # killed before the commit point: the old outputs stay whole
        real_rename = os.rename
        monkeypatch.setattr(st.os, "rename", lambda *a: (_ for _ in ()).throw(KeyboardInterrupt))
        with pytest.raises(KeyboardInterrupt), store.commit("demo") as c:
            c.write("a.txt", "new a")
            c.write("b.txt", "new b")
        monkeypatch.setattr(st.os, "rename", real_rename)
    assert _outputs(tmp_path) == old
    with Store.open(tmp_path) as store:  # the staging folder is thrown away
        assert not list(tmp_path.glob(".staging-*")) and store.verify_outputs("demo") == ()

        # killed after the commit point, one file moved: the next open finishes
        real_replace = os.replace
        moved = []

        def replace_once(src, dst):
            if Path(src).parent.name == ".commit-demo" and moved:
                raise KeyboardInterrupt
            real_replace(src, dst)
            if Path(dst).parent == tmp_path:
                moved.append(dst)

        monkeypatch.setattr(st.os, "replace", replace_once)
        with pytest.raises(KeyboardInterrupt), store.commit("demo") as c:
            c.write("a.txt", "new a")
            c.write("b.txt", "new b")
        monkeypatch.setattr(st.os, "replace", real_replace)
    mixed = _outputs(tmp_path)
    assert mixed["a.txt"] == b"new a" and mixed["b.txt"] == b"old b"
    assert "demo.manifest.json" not in mixed  # no manifest: the folder says it is mixed
    with Store.open(tmp_path) as store:
        assert store.verify_outputs("demo") == ()
        assert _outputs(tmp_path)["b.txt"] == b"new b"
        assert not list(tmp_path.glob(".commit-*"))
        (tmp_path / "b.txt").write_text("edited")
        assert store.verify_outputs("demo") == ("b.txt",)


def test_reproduce_publishes_a_manifest_of_its_outputs(tmp_path):
    cfg = small(runs=1, trackers=("dr",))
    reproduce(cfg, tmp_path, specs=SPECS, n_jobs=1)
    with Store.open(tmp_path) as store:
        assert store.verify_outputs("reproduce") == ()
        names = set(store.manifest("reproduce")["files"])
    assert names == {"summary.json", "choices.csv", "figure5.png", "figure6.png",
                     "figure7.png", "trackers.png"}


# ------------------------------------------------------- checks before work
def test_a_bad_configuration_creates_nothing(tmp_path):
    out = tmp_path / "never"
    for kw in (dict(config=small(trackers=("nope",))),
               dict(config=small(tracker_options={"nope": {"gain": 1}})),
               dict(config=small(), n_jobs=0),
               dict(config=small(runs=10**11))):
        cfg = kw.pop("config")
        with pytest.raises(ValueError):
            reproduce(cfg, out, specs=SPECS, **kw)
        assert not out.exists()


def test_resources_are_estimated_and_a_huge_sweep_refused(tmp_path):
    est = estimate_resources(small(runs=10, trackers=("dr", "gain")), SPECS)
    assert est.trips == 2 * 3 * 10 and est.trainings == 3 * 10
    assert 2 * 2**10 * 60 < est.memory_bytes < 2**20 and est.disk_bytes > est.memory_bytes
    big = small(runs=100_000_000_000)
    with pytest.raises(ValueError, match="runs must be at most about") as exc:
        run_experiment(big, tmp_path / "never", specs=SPECS)
    assert "100000000000" in str(exc.value) and not (tmp_path / "never").exists()
    proc = subprocess.run([sys.executable, "-m", "mentaltrack.cli", "reproduce", "--out",
                           str(tmp_path / "never"), "--runs", "100000000000"],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "argument --runs: runs must be at most" in proc.stderr
    assert not (tmp_path / "never").exists()


def test_tracker_options_for_an_unknown_tracker_are_refused():
    with pytest.raises(ValueError, match="tracker_options must name known trackers"):
        run_experiment(small(tracker_options={"ekff": {"bearing_noise": 0.1}}), specs=SPECS)


def test_record_from_dict_checks_every_field():
    rec = RunRecord("dr", 3, 0, np.zeros(20, np.int64), np.zeros((20, 3)), np.zeros((20, 3)),
                    np.ones((20, 3), bool), 0, None)
    d = rec.to_dict()
    assert RunRecord.from_dict(d, n_locations=20).to_json() == rec.to_json()
    for change, match in ((dict(stage="3"), "stage"), (dict(run=-1), "run"),
                          (dict(chosen=[0.5] * 20), "chosen"), (dict(visible=[[1] * 3] * 20),
                                                                "visible"),
                          (dict(training=[1]), "training"), (dict(tracker=""), "tracker")):
        with pytest.raises(ValueError, match=match):
            RunRecord.from_dict({**d, **change}, n_locations=20)
    with pytest.raises(ValueError, match="21 entries"):
        RunRecord.from_dict(d, n_locations=21)
