"""Save and load: one file, atomic, bit-exact round trip, clear errors on bad files."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import mentaltrack
from mentaltrack.dynamics import stage
from mentaltrack.learners import (
    DistalTeacher,
    LearnedPair,
    NetworkSpec,
    Scaling,
    load_pairs,
    save_pairs,
)
from mentaltrack.learners import io as lio


def _pair(seed=0, spec=None, stage_no=3):
    spec = spec or NetworkSpec()
    rng = np.random.default_rng(seed)
    sc = Scaling(rng.normal(0, 0.1, 6), rng.uniform(0.1, 1, 6), np.zeros(3),
                 rng.uniform(0.01, 0.1, 3), np.array([0, 0, 0, 1, 1, 0], dtype=bool))
    return LearnedPair(spec, rng.standard_normal(spec.forward_layout.size),
                       rng.standard_normal(spec.inverse_layout.size), sc, stage(stage_no), 0,
                       0.01)


def test_round_trip_is_bit_exact(tmp_path):
    pairs = [_pair(0), _pair(1, stage_no=1)]
    path = tmp_path / "nets.npz"
    save_pairs(path, pairs, hyperparameters={"hidden": 15, "note": "test"})
    back = load_pairs(path)
    assert len(back) == 2
    for a, b in zip(pairs, back, strict=True):
        assert a.spec == b.spec and a.abilities == b.abilities
        assert (a.target, a.desired_bearing) == (b.target, b.desired_bearing)
        assert np.array_equal(a.forward_weights, b.forward_weights)
        assert np.array_equal(a.inverse_weights, b.inverse_weights)
        assert a.scaling.same_as(b.scaling)
        y = np.array([[0.01, -0.1, 0.12]])
        assert np.array_equal(a.predict_bearings(y, [[0.2, 0.1]], [0.05]),
                              b.predict_bearings(y, [[0.2, 0.1]], [0.05]))
    header = lio.read_header(path)
    assert header["library_version"] == mentaltrack.__version__
    assert header["hyperparameters"] == {"hidden": 15, "note": "test"}
    assert header["spec"] == NetworkSpec().to_dict()
    single = tmp_path / "one.npz"
    pairs[0].save(single)
    assert np.array_equal(LearnedPair.load(single).forward_weights, pairs[0].forward_weights)
    with pytest.raises(ValueError, match="expected exactly 1"):
        LearnedPair.load(path)


def test_teacher_save_keeps_its_hyperparameters(tmp_path):
    from mentaltrack.learners import ExperienceConfig, StopRule, generate_experience
    from mentaltrack.tasks import ThreeCupsScene

    exp = generate_experience(ThreeCupsScene().robot_model(), 3, [0],
                              ExperienceConfig(n_episodes=1, n_steps=60))
    t = DistalTeacher(hidden=5, forward_stop=StopRule(max_steps=5),
                      inverse_stop=StopRule(max_steps=5)).fit(exp)
    t.save(tmp_path / "t.npz")
    h = lio.read_header(tmp_path / "t.npz")
    assert h["hyperparameters"]["hidden"] == 5
    assert h["hyperparameters"]["forward_stop"]["max_steps"] == 5
    got = load_pairs(tmp_path / "t.npz", spec=t.spec())
    assert np.array_equal(got[0].forward_weights, t.forward_weights_[0])


def test_a_file_for_another_architecture_is_refused(tmp_path):
    path = tmp_path / "nets.npz"
    save_pairs(path, [_pair()])
    with pytest.raises(ValueError, match="architecture"):
        load_pairs(path, spec=NetworkSpec(hidden=20))
    with pytest.raises(ValueError, match="architecture"):
        LearnedPair.load(path, spec=NetworkSpec(shortcut=False))


def test_the_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "nets.npz"
    save_pairs(path, [_pair(0)])
    before = path.read_bytes()

    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(lio.os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        save_pairs(path, [_pair(1)])
    assert path.read_bytes() == before, "a failed write must leave the old file intact"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nets.npz"], "no temporary left over"


def _damage(path: Path, where: float) -> None:
    data = bytearray(path.read_bytes())
    i = int(len(data) * where)
    data[i] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("where", [0.3, 0.6, 0.9])
def test_a_damaged_file_is_refused(tmp_path, where):
    path = tmp_path / "nets.npz"
    save_pairs(path, [_pair(), _pair(2)])
    _damage(path, where)
    with pytest.raises(ValueError, match=str(path.name)):
        load_pairs(path)


def test_truncated_and_foreign_files_are_refused(tmp_path):
    path = tmp_path / "nets.npz"
    save_pairs(path, [_pair()])
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="not a readable"):
        load_pairs(path)
    text = tmp_path / "notes.npz"
    text.write_text("hello")
    with pytest.raises(ValueError, match="not a readable"):
        load_pairs(text)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ValueError, match="no header"):
        load_pairs(other)
    with pytest.raises(FileNotFoundError):
        load_pairs(tmp_path / "missing.npz")


def _rewrite_header(path: Path, change, *, redigest=False) -> None:
    import json

    with np.load(path) as d:
        arrays = {k: d[k] for k in d.files}
    header = json.loads(arrays.pop("header").tobytes())
    change(header)
    if redigest:  # a consistent file, as a later or earlier writer would make it
        header["sha256"] = lio.archive_digest(header, arrays)
    np.savez(path, header=np.frombuffer(json.dumps(header).encode(), np.uint8), **arrays)


def test_header_checks(tmp_path):
    path = tmp_path / "nets.npz"
    save_pairs(path, [_pair()])
    _rewrite_header(path, lambda h: h.update(format_version=99))
    with pytest.raises(ValueError, match="format version 99"):
        load_pairs(path)
    save_pairs(path, [_pair()])
    _rewrite_header(path, lambda h: h.update(format="something-else"))
    with pytest.raises(ValueError, match="not a mentaltrack.learned-pairs file"):
        load_pairs(path)
    save_pairs(path, [_pair()])
    _rewrite_header(path, lambda h: h.update(sha256="0" * 64))
    with pytest.raises(ValueError, match="digest"):
        load_pairs(path)
    save_pairs(path, [_pair()])
    _rewrite_header(path, lambda h: h["spec"].update(hidden=14), redigest=True)
    with pytest.raises(ValueError, match="does not match its architecture"):
        load_pairs(path)
    save_pairs(path, [_pair()])
    _rewrite_header(path, lambda h: h.update(library_version="0.0.1"), redigest=True)
    with pytest.warns(UserWarning, match="0.0.1"):
        load_pairs(path)


@pytest.mark.parametrize("edit", [
    lambda h: h["runs"][0].update(target=1),
    lambda h: h["runs"][0].update(desired_bearing=0.02),
    lambda h: h["runs"][0]["abilities"].update(self_locomotion=False),
    lambda h: h["runs"][0]["abilities"].update(body_share=0.25),
    lambda h: h["spec"].update(hidden=14),
    lambda h: h.update(library_version="0.0.1"),
    lambda h: h.update(hyperparameters={"lr": 1.0}),
], ids=["target", "desired_bearing", "abilities", "body_share", "spec", "version", "hyper"])
def test_an_edited_header_is_refused_by_the_digest(tmp_path, edit):
    path = tmp_path / "nets.npz"
    save_pairs(path, [_pair()])
    _rewrite_header(path, edit)
    with pytest.raises(ValueError, match="do not match the digest"):
        load_pairs(path)


def test_a_changed_weight_is_refused(tmp_path):
    import json

    path = tmp_path / "nets.npz"
    save_pairs(path, [_pair()])
    with np.load(path) as d:
        arrays = {k: d[k] for k in d.files}
    arrays["forward_weights"] = arrays["forward_weights"].copy()
    arrays["forward_weights"][0, 3] = np.nextafter(arrays["forward_weights"][0, 3], np.inf)
    header = arrays.pop("header")
    assert json.loads(header.tobytes())["format_version"] == 2
    np.savez(path, header=header, **arrays)
    with pytest.raises(ValueError, match="do not match the digest"):
        load_pairs(path)


def test_version_1_files_are_still_read_with_a_warning(tmp_path):
    import json

    path = tmp_path / "nets.npz"
    pair = _pair(4)
    save_pairs(path, [pair])
    with np.load(path) as d:
        arrays = {k: d[k] for k in d.files}
    header = json.loads(arrays.pop("header").tobytes())
    header["format_version"] = 1
    header["sha256"] = lio._digest_v1(arrays)
    np.savez(path, header=np.frombuffer(json.dumps(header).encode(), np.uint8), **arrays)
    with pytest.warns(UserWarning, match="version 1"):
        back = load_pairs(path)
    assert np.array_equal(back[0].forward_weights, pair.forward_weights)


def test_a_pickle_is_never_loaded(tmp_path):
    import pickle

    marker = tmp_path / "marker"
    path = tmp_path / "nets.npz"
    path.write_bytes(pickle.dumps(_Planted(str(marker))))
    with pytest.raises(ValueError, match="not a readable"):
        load_pairs(path)
    np.save(path.with_suffix(".npy"), np.array([_Planted(str(marker))], dtype=object),
            allow_pickle=True)
    path.write_bytes(path.with_suffix(".npy").read_bytes())
    with pytest.raises(ValueError, match="not a readable"):
        load_pairs(path)
    assert not marker.exists()


class _Planted:
    """Writes a marker file when unpickled."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path(self.marker).write_text, ("unpickled",))


def test_save_checks_its_arguments(tmp_path):
    with pytest.raises(TypeError, match="pairs"):
        save_pairs(tmp_path / "x.npz", [])
    with pytest.raises(ValueError, match="one architecture"):
        save_pairs(tmp_path / "x.npz", [_pair(), _pair(spec=NetworkSpec(hidden=3))])
    with pytest.raises(ValueError, match="folder"):
        save_pairs(tmp_path / "nowhere" / "x.npz", [_pair()])
    with pytest.raises(ValueError, match="JSON"):
        save_pairs(tmp_path / "x.npz", [_pair()], hyperparameters={"f": object()})
    assert not any(p.name.endswith(".tmp") for p in tmp_path.iterdir())
    assert os.listdir(tmp_path) == []


def test_pairs_and_trackers_pickle(tmp_path):
    import pickle

    from mentaltrack.trackers import LearnedTracker

    pair = _pair(3)
    back = pickle.loads(pickle.dumps(pair))
    y, u = np.array([0.02, -0.1, 0.15]), np.array([0.3, 0.2])
    assert np.array_equal(back.predict_bearings(y, u, 0.1), pair.predict_bearings(y, u, 0.1))
    tr = pickle.loads(pickle.dumps(LearnedTracker(pair)))
    s = tr.reset(_obs(y), np.zeros(2), 0)
    assert np.array_equal(tr.step(s, u, None).belief,
                          LearnedTracker(pair).step(s, u, None).belief)


def _obs(b):
    from mentaltrack.sensors import LabelledObservation

    ones = np.ones(3)
    return LabelledObservation(np.asarray(b, float), ones, 0 * ones, np.ones(3, dtype=bool))
