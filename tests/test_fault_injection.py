"""Fault injection: ``reproduce`` killed with SIGKILL, and its folder damaged, ends as if untouched.

The oracle is an uninterrupted run of the same small configuration (the EKF,
the servo and the learned tracker with a tiny training budget). A run is
killed with SIGKILL just before or just after a rename of a file into the
output folder -- the moments at which a file appears or changes -- at points
drawn from a seeded generator; the resumed folder must then be byte-identical
to the oracle, except for the timing fields (``seconds`` in ``summary.json``
and that file's digest in the manifest). Then every record and model file is
damaged, in each of the ways of ``tests/test_store.py``, and a resume must
report each file once and end byte-identical again. Last, the worker
processes of a killed ``--jobs 2`` run must exit with it.
"""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from test_store import RECORD_DAMAGE, Planted, _npy_bytes, _plain_npz, _rewrite_model

from mentaltrack.tasks.store import DamagedFileWarning, Store

ROOT = Path(__file__).resolve().parent.parent

CONFIG = textwrap.dedent("""
    from mentaltrack.tasks.config import ExperimentConfig

    TINY = {"teacher": {"forward_stop": {"max_steps": 150}, "inverse_stop": {"max_steps": 80},
                        "record_every": 50},
            "experience": {"episode_steps": 150}}  # the default, online loop

    def config(runs=2):
        return ExperimentConfig.quick(trackers=("ekf", "servo", "learned"), runs=runs,
                                      training=TINY)
""")

# Runs reproduce; SIGKILLs itself at the n-th rename into the folder (0: never),
# just before it ("before") or just after it ("after").
RUNNER = CONFIG + textwrap.dedent("""
    import os, signal, sys

    out, kill_at, when, runs = sys.argv[1], int(sys.argv[2]), sys.argv[3], int(sys.argv[4])
    root = os.path.realpath(out)
    count = [0]

    def counting(real):
        def rename(src, dst, *args, **kw):
            inside = os.path.realpath(os.fspath(dst)).startswith(root + os.sep)
            if inside:
                count[0] += 1
                if count[0] == kill_at and when == "before":
                    os.kill(os.getpid(), signal.SIGKILL)
            real(src, dst, *args, **kw)
            if inside and count[0] == kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
        return rename

    os.replace, os.rename = counting(os.replace), counting(os.rename)
    from mentaltrack.tasks.reproduction import reproduce

    reproduce(config(runs), out, n_jobs=1)
    print("renames", count[0])
""")


def _run(out, kill_at=0, when="after", runs=2):
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-c", RUNNER, str(out), str(kill_at), when,
                           str(runs)], capture_output=True, text=True, cwd=ROOT, env=env,
                          timeout=300)


def _snapshot(folder: Path) -> dict:
    """Every file's bytes, the timing fields left out; damaged files moved aside left out."""
    snap = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        if ".damaged" in rel or not p.is_file():
            continue
        data = p.read_bytes()
        if rel == "summary.json":
            d = json.loads(data)
            d.pop("seconds")
            data = json.dumps(d, sort_keys=True).encode()
        elif rel == "reproduce.manifest.json":
            d = json.loads(data)
            d["content"]["files"]["summary.json"] = "timing"
            d.pop("sha256")
            data = json.dumps(d, sort_keys=True).encode()
        snap[rel] = data
    return snap


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference") / "out"
    proc = _run(out)
    assert proc.returncode == 0, proc.stderr
    renames = int(proc.stdout.split("renames")[1])
    snap = _snapshot(out)
    assert any(k.startswith("models/") for k in snap) and "summary.json" in snap
    return out, renames, snap


def test_killed_at_seeded_points_then_resumed_ends_byte_identical(reference, tmp_path):
    ref, renames, want = reference
    rng = np.random.default_rng(20240611)
    out = tmp_path / "out"
    kills = 0
    for _ in range(3):  # three kills in a row, each at a fresh point of its own run
        at, when = int(rng.integers(1, renames + 1)), str(rng.choice(["before", "after"]))
        proc = _run(out, at, when)
        if proc.returncode == 0:  # the work left was done before the point was reached
            break
        assert proc.returncode == -signal.SIGKILL, proc.stderr
        kills += 1
    assert kills >= 2
    proc = _run(out)
    assert proc.returncode == 0, proc.stderr
    assert _snapshot(out) == want
    with Store.open(out) as store:
        assert store.verify_outputs("reproduce") == ()


#: Renames of the commit of reproduce's outputs: 7 staged writes (4 figures,
#: choices.csv, summary.json, the manifest), the staging folder's rename (the
#: commit point), then 7 moves into place (the manifest last).
_COMMIT_RENAMES = 15


def test_killed_while_publishing_the_outputs_never_shows_a_mixed_set(reference, tmp_path):
    ref, _, want = reference
    old = tmp_path / "old"
    assert _run(old, runs=1).returncode == 0  # the previous outputs: one run each
    old_outputs = {k: v for k, v in _snapshot(old).items() if "/" not in k}
    new_outputs = {k: v for k, v in want.items() if "/" not in k}
    assert old_outputs != new_outputs
    # every record and model of two runs there already: a rerun only publishes outputs
    subprocess.run(["cp", "-a", str(ref / "runs"), str(ref / "models"), str(old)], check=True)
    rng = np.random.default_rng(7)
    for at in sorted(rng.choice(np.arange(1, _COMMIT_RENAMES + 1), size=3, replace=False)):
        folder = tmp_path / f"killed-at-{at}"
        subprocess.run(["cp", "-a", str(old), str(folder)], check=True)
        proc = _run(folder, int(at), str(rng.choice(["before", "after"])))
        assert proc.returncode == -signal.SIGKILL, proc.stderr
        outputs = {k: v for k, v in _snapshot(folder).items() if "/" not in k}
        if "reproduce.manifest.json" in outputs:  # one whole set: the old or the new
            assert outputs in (old_outputs, new_outputs)
            with Store.open(folder) as store:  # (this open may finish the commit)
                assert store.verify_outputs("reproduce") == ()
        else:  # past the commit point, moving in: the next open finishes the commit
            assert (folder / ".commit-reproduce").is_dir()
        assert _run(folder).returncode == 0
        assert _snapshot(folder) == want


# --------------------------------------------------------------- damage
def _copy_from(ref_path: Path):
    def damage(p: Path) -> None:
        p.write_bytes(ref_path.read_bytes())
    return damage


def _record_ways(ref: Path, cfg_key: str, marker: Path) -> list:
    other = ref / "runs" / cfg_key / "ekf-stage1-run0.json"
    ways = [RECORD_DAMAGE[k] for k in sorted(RECORD_DAMAGE)]
    ways.append(lambda p: p.write_bytes(pickle.dumps(Planted(marker))))
    ways.append(_copy_from(other))  # another run's record under this name
    return ways


def _model_ways(ref: Path, train_key: str, marker: Path) -> list:
    other = ref / "models" / train_key / "learned-model-stage1-run0.npz"

    def bump(h, a):
        w = a["forward_weights"].copy()
        w[0, 3] = np.nextafter(w[0, 3], np.inf)
        a["forward_weights"] = w

    return [
        lambda p: p.write_bytes(b"garbage"),
        lambda p: p.write_bytes(p.read_bytes()[:100]),
        lambda p: p.write_bytes(b""),
        lambda p: p.write_bytes(_npy_bytes()),
        lambda p: p.write_bytes(_plain_npz()),
        lambda p: (p.unlink(), p.mkdir()),
        lambda p: p.write_bytes(pickle.dumps(Planted(marker))),
        lambda p: _rewrite_model(p, bump, redigest=False),  # one weight changed
        lambda p: _rewrite_model(p, lambda h, a: h["meta"]["model"]["runs"][0].update(
            target=1), redigest=False),
        lambda p: _rewrite_model(p, lambda h, a: h["meta"]["model"]["runs"][0].update(
            desired_bearing=0.05), redigest=False),
        lambda p: _rewrite_model(p, lambda h, a: h["meta"]["model"]["runs"][0]["abilities"]
                                 .update(body_share=0.1), redigest=False),
        lambda p: _rewrite_model(p, lambda h, a: h["meta"].update(codec="plain-data"),
                                 redigest=True),
        _copy_from(other),  # another run's (or stage's) model under this name
    ]


def test_every_record_and_model_damaged_in_every_way_is_recomputed(reference, tmp_path):
    ref, _, want = reference
    marker = tmp_path / "marker"
    sys.path.insert(0, str(ROOT))
    namespace: dict = {}
    exec(CONFIG, namespace)  # the configuration of the reference, built here  # noqa: S102
    cfg = namespace["config"]()
    from mentaltrack.tasks.reproduction import reproduce

    out = tmp_path / "out"
    subprocess.run(["cp", "-a", str(ref), str(out)], check=True)
    records = sorted((out / "runs" / cfg.key()).glob("*-run*.json"))
    models = sorted((out / "models" / cfg.training_key()).glob("*.npz"))
    assert len(records) == 18 and len(models) == 6
    rways = _record_ways(ref, cfg.key(), marker)
    mways = _model_ways(ref, cfg.training_key(), marker)
    used_r: set = set()
    used_m: set = set()
    rounds = 0
    while len(used_r) < len(rways) or len(used_m) < len(mways):
        for i, p in enumerate(records):
            k = (i + rounds * len(records)) % len(rways)
            used_r.add(k)
            rways[k](p)
        for i, p in enumerate(models):
            k = (i + rounds * len(models)) % len(mways)
            if p.name == "learned-model-stage1-run0.npz" and k == len(mways) - 1:
                k = 0  # its own bytes are not damage
            used_m.add(k)
            mways[k](p)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            reproduce(cfg, out, n_jobs=1)
        named = [str(w.message) for w in caught if issubclass(w.category, DamagedFileWarning)]
        for p in (*records, *models):
            assert sum(str(p) in w for w in named) == 1, (p, named)
        assert len(named) == len(records) + len(models)
        assert _snapshot(out) == want
        rounds += 1
    assert not marker.exists(), "a file of the folder was unpickled"
    assert rounds >= 2


# ------------------------------------------------------- workers and parent
def _children(pid: int) -> list[int]:
    kids = []
    for t in os.listdir(f"/proc/{pid}/task"):
        try:
            kids += [int(k) for k in Path(f"/proc/{pid}/task/{t}/children").read_text().split()]
        except OSError:
            pass
    return kids


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_workers_exit_with_a_killed_parent(tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "mentaltrack.cli", "reproduce", "--out", str(out), "--jobs", "2",
         "--trackers", "ekf,mpc", "--runs", "8", "--no-progress"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT, env=env)
    try:
        workers: list[int] = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # until two workers have delivered a record
            workers = [k for k in _children(proc.pid)
                       if "popen_loky" in Path(f"/proc/{k}/cmdline").read_text()]
            runs = out / "runs"
            if len(workers) >= 2 and runs.is_dir() and len(list(runs.rglob("*-run*.json"))) >= 2:
                break
            time.sleep(0.1)
        assert len(workers) >= 2, "no loky workers seen"
    finally:
        proc.kill()
        proc.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.1)
    alive = [w for w in workers if _alive(w)]
    for w in alive:  # do not leave them behind if the test fails
        os.kill(w, signal.SIGKILL)
    assert alive == [], "worker processes outlived their killed parent"
