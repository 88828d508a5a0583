"""A stale cache is never used silently: tracker versions bind records and models.

Oracles: a tracker written to a module file, imported, run on a folder, then
*edited* and reloaded must have every one of its runs recomputed (and its
models trained again) on the same folder, with one warning, and give exactly
what a fresh folder gives with the edited code; the other trackers' runs are
reused. :func:`code_version` is checked against the edits it must see (a
method of the class a lambda builds, a helper it calls, a constant, a
partial's argument) and the ones it must not (none: the same code in another
process gives the same version), including a class whose source Python cannot
find (a notebook's).
"""

from __future__ import annotations

import functools
import importlib
import json
import subprocess
import sys
import textwrap
import types
import warnings
from pathlib import Path

import pytest
from test_experiment import SPECS, DeadReckoner, build_dr, small

from mentaltrack.tasks import experiment, registry
from mentaltrack.tasks.experiment import run_experiment
from mentaltrack.tasks.registry import TrackerSpec, code_version, tracker_specs
from mentaltrack.tasks.store import DamagedFileWarning, StaleFileWarning, Store

pytestmark = pytest.mark.filterwarnings("ignore:specs .* are not named in config.trackers")

ROOT = Path(__file__).resolve().parent.parent

# A learning tracker of a user, as a module: the model is the share of the
# efference copy it believes (GAIN), its dead reckoning is DeadReckoner's.
USER_TRACKER = '''
from dataclasses import dataclass

from mentaltrack.tasks import TrackerSpec
from mentaltrack.tasks.store import Trained
from test_experiment import DeadReckoner

GAIN = {gain}


def train(ctx):
    return [Trained(GAIN, {{"steps": 10}}) for _ in ctx.runs]


@dataclass(frozen=True)
class Mine(DeadReckoner):
    name: str = "mine"

    def step(self, state, efference_copy, observation):
        {step}


SPEC = TrackerSpec("mine", build=lambda ctx: Mine(ctx.abilities, ctx.dt, scale=ctx.model),
                   train=train)
'''
STEP = "return DeadReckoner.step(self, state, efference_copy, observation)"


def _write_module(folder: Path, name: str, gain: float = 1.0, step: str = STEP) -> Path:
    path = folder / f"{name}.py"
    path.write_text(USER_TRACKER.format(gain=gain, step=step))
    return path


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """Import (and re-import) a module written to ``tmp_path/mods``; no bytecode cache."""
    mods = tmp_path / "mods"
    mods.mkdir()
    monkeypatch.syspath_prepend(str(mods))
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    names = []

    def load(name: str, **kw):
        _write_module(mods, name, **kw)
        importlib.invalidate_caches()
        if name in sys.modules:
            return importlib.reload(sys.modules[name])
        names.append(name)
        return importlib.import_module(name)

    yield load
    for n in names:
        sys.modules.pop(n, None)


def _run(cfg, out, specs):
    """Run on ``out``; return the result and the store's warnings."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run_experiment(cfg, out, specs=specs, n_jobs=1)
    return res, [w for w in caught if issubclass(w.category, DamagedFileWarning)]


def _folder_bytes(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.startswith(".")}


# ------------------------------------------------------------ the must-show
def test_editing_a_user_tracker_between_two_runs_recomputes_its_runs(tmp_path, user_module):
    cfg = small(runs=2, trackers=("mine", "dr"), stages=(1, 3))
    out = tmp_path / "out"
    mod = user_module("user_tracker_i15")
    first, warned = _run(cfg, out, {"mine": mod.SPEC, "dr": SPECS["dr"]})
    assert len(first.computed) == 8 and not warned
    assert first.versions["mine"] == mod.SPEC.version
    assert first.versions["mine"].startswith("source-")

    # unchanged code, reloaded: the same version, nothing recomputed
    mod = user_module("user_tracker_i15")
    again, warned = _run(cfg, out, {"mine": mod.SPEC, "dr": SPECS["dr"]})
    assert again.computed == () and not warned

    # the tracker's step edited (it now ignores the efference copy): every run of
    # it is recomputed, its models trained again; the other tracker's runs are reused
    old_version = mod.SPEC.version
    mod = user_module("user_tracker_i15", step=STEP.replace("efference_copy,", "None,"))
    assert mod.SPEC.version != old_version
    edited, warned = _run(cfg, out, {"mine": mod.SPEC, "dr": SPECS["dr"]})
    assert set(edited.computed) == {("mine", k, r) for k in (1, 3) for r in range(2)}
    assert len(warned) == 1, [str(w.message) for w in warned]  # one line for the tracker
    assert issubclass(warned[0].category, StaleFileWarning)
    text = str(warned[0].message)
    # stages 1 and 3 tested, 1, 2 and 3 trained (the staged curriculum), 2 runs
    assert "4 records and 6 trained models of tracker 'mine' were written" in text
    assert str(out / "runs" / cfg.key()) in text and str(out / "models") in text
    assert old_version in text and mod.SPEC.version in text
    # the stale cache would have been wrong science: stage 3 is no longer allocentric
    assert first.summaries["mine"][3].correct.mean > 0.9
    assert edited.summaries["mine"][3].correct.mean < 0.6
    # and the folder now holds exactly what a fresh folder holds with the edited code
    fresh, _ = _run(cfg, tmp_path / "fresh", {"mine": mod.SPEC, "dr": SPECS["dr"]})
    assert [r.to_json() for r in edited.records] == [r.to_json() for r in fresh.records]
    assert _folder_bytes(out / "runs") == _folder_bytes(tmp_path / "fresh" / "runs")
    assert _folder_bytes(out / "models") == _folder_bytes(tmp_path / "fresh" / "models")


def test_editing_only_the_trainer_s_constant_trains_again(tmp_path, user_module):
    cfg = small(runs=1, trackers=("mine",), stages=(3,))
    mod = user_module("user_tracker_gain_i15", gain=1.0)
    first, _ = _run(cfg, tmp_path, {"mine": mod.SPEC})
    mod = user_module("user_tracker_gain_i15", gain=0.25)
    second, warned = _run(cfg, tmp_path, {"mine": mod.SPEC})
    assert second.computed == (("mine", 3, 0),) and len(warned) == 1
    assert "1 record and 3 trained models of tracker 'mine'" in str(warned[0].message)
    assert second.records[0].training != first.records[0].training or \
        second.summaries["mine"][3].correct.mean < first.summaries["mine"][3].correct.mean


def test_a_library_tracker_s_version_bump_recomputes_only_it(tmp_path, monkeypatch):
    cfg = small(runs=1, trackers=("ekf", "dr"), stages=(3,))
    run_experiment(cfg, tmp_path, specs={"dr": SPECS["dr"]}, n_jobs=1)
    res, warned = _run(cfg, tmp_path, {"dr": SPECS["dr"]})
    assert res.computed == () and not warned
    monkeypatch.setattr(registry, "LIBRARY_VERSIONS", {**registry.LIBRARY_VERSIONS, "ekf": "2"})
    assert tracker_specs()["ekf"].version == "2"
    res, warned = _run(cfg, tmp_path, {"dr": SPECS["dr"]})
    assert res.computed == (("ekf", 3, 0),)
    assert len(warned) == 1
    assert "1 record of tracker 'ekf' was written by its version '1', not the current '2'; it " \
        "is recomputed" in str(warned[0].message)


def test_records_written_before_versions_are_stale(tmp_path):
    from mentaltrack.learners.io import archive_digest

    cfg = small(runs=2, trackers=("dr",), stages=(3,))
    first = run_experiment(cfg, tmp_path, specs=SPECS, n_jobs=1)
    for r in range(2):  # as the store of the previous release wrote them: no version bound
        path = tmp_path / "runs" / cfg.key() / f"dr-stage3-run{r}.json"
        doc = json.loads(path.read_text())
        del doc["binding"]["version"]
        doc.pop("sha256")
        doc["sha256"] = archive_digest(doc, {})
        path.write_text(json.dumps(doc, sort_keys=True) + "\n")
    res, warned = _run(cfg, tmp_path, SPECS)
    assert len(res.computed) == 2 and len(warned) == 1
    assert "2 records of tracker 'dr'" in str(warned[0].message)
    assert "none (an older mentaltrack)" in str(warned[0].message)
    assert [r.to_json() for r in res.records] == [r.to_json() for r in first.records]


def test_a_record_of_another_run_is_still_damaged_not_stale(tmp_path):
    cfg = small(runs=2, trackers=("dr",), stages=(3,))
    run_experiment(cfg, tmp_path, specs=SPECS, n_jobs=1)
    runs = tmp_path / "runs" / cfg.key()
    (runs / "dr-stage3-run1.json").write_bytes((runs / "dr-stage3-run0.json").read_bytes())
    res, warned = _run(cfg, tmp_path, SPECS)
    assert res.computed == (("dr", 3, 1),) and len(warned) == 1
    assert not issubclass(warned[0].category, StaleFileWarning)
    assert "belongs to" in str(warned[0].message)


# --------------------------------------------------------------- TrackerSpec
def test_library_trackers_carry_explicit_versions():
    specs = tracker_specs()
    assert {n: s.version for n, s in specs.items()} == dict(registry.LIBRARY_VERSIONS)
    assert all(not s.version.startswith("source-") for s in specs.values())


def test_an_explicit_version_is_kept_and_a_bad_one_refused():
    assert TrackerSpec("x", build_dr, version="2.1").version == "2.1"
    for bad in ("", "  ", 3, "a\nb", "x" * 201):
        with pytest.raises(TypeError, match="version must be"):
            TrackerSpec("x", build_dr, version=bad)


def test_the_default_version_is_the_code_version_of_the_spec_s_functions():
    spec = TrackerSpec("x", build_dr)
    assert spec.version == code_version(build_dr)
    learner = SPECS["gain"]
    assert learner.version == code_version(learner.build, learner.train)
    assert learner.version != code_version(learner.build)


# -------------------------------------------------------------- code_version
def test_code_version_is_the_same_in_another_process():
    script = textwrap.dedent("""
        import sys
        sys.path.insert(0, "tests")
        from test_experiment import SPECS
        print(" ".join(SPECS[n].version for n in sorted(SPECS)))
    """)
    runs = [subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                           text=True, check=True, env={"PYTHONHASHSEED": str(seed),
                                                       "PATH": "/usr/bin:/bin"}).stdout
            for seed in (1, 2)]
    here = " ".join(SPECS[n].version for n in sorted(SPECS))
    assert runs[0].strip() == runs[1].strip() == here


def _module(folder: Path, name: str, source: str) -> types.ModuleType:
    """Import ``source`` as the module file ``folder/<name>.py`` (fresh each time)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.py"
    path.write_text(textwrap.dedent(source))
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses and inspect look the module up
    try:
        spec.loader.exec_module(mod)
    finally:
        del sys.modules[name]
    return mod


BASE = textwrap.dedent("""
    from dataclasses import dataclass

    LIMIT = {limit}

    def helper(x):
        return {helper}

    @dataclass(frozen=True)
    class Tracker:
        abilities: object
        name: str = "t"

        def step(self, state, efference_copy, observation):
            return helper(state) + LIMIT
""")


def _lambda_version(tmp_path, n: int, **fill) -> str:
    parts = {"limit": 1.0, "helper": "x", **fill}
    mod = _module(tmp_path / str(n), "cv_mod", BASE.format(**parts) +
                  "\nbuild = lambda ctx: Tracker(ctx.abilities)\n")
    return code_version(mod.build)


def test_code_version_sees_the_class_a_lambda_builds_its_helpers_and_constants(tmp_path):
    ref = _lambda_version(tmp_path, 0)
    assert _lambda_version(tmp_path, 1) == ref  # the same module, from another folder
    assert _lambda_version(tmp_path, 2, helper="2 * x") != ref  # a helper the class calls
    assert _lambda_version(tmp_path, 3, limit=2.0) != ref  # a module constant it uses
    edited = BASE.replace("+ LIMIT", "- LIMIT")
    mod = _module(tmp_path / "4", "cv_mod", edited.format(limit=1.0, helper="x") +
                  "\nbuild = lambda ctx: Tracker(ctx.abilities)\n")
    assert code_version(mod.build) != ref  # a method of the class built


def test_code_version_of_partials_bound_methods_and_callable_objects():
    assert code_version(functools.partial(build_dr, 1)) != code_version(
        functools.partial(build_dr, 2))
    assert code_version(functools.partial(build_dr)) != code_version(build_dr)
    # a bound method: its function, its class and its instance's constant attributes
    assert code_version(DeadReckoner(None).step) == code_version(DeadReckoner(None).step)
    assert code_version(DeadReckoner(None).step) != code_version(
        DeadReckoner(None, scale=0.5).step)
    assert code_version(DeadReckoner(None).step) != code_version(DeadReckoner(None).reset)

    class Builder:  # a callable object as the builder
        def __init__(self, gain):
            self.gain = gain

        def __call__(self, ctx):
            return DeadReckoner(ctx.abilities, scale=self.gain)

    assert code_version(Builder(1.0)) == code_version(Builder(1.0))
    assert code_version(Builder(1.0)) != code_version(Builder(0.5))
    assert code_version(len) == code_version(len)  # a built-in: named, not read
    assert registry._code_parts([len]) == ["uses builtins.len"]


def test_code_version_of_a_class_without_source_falls_back_to_its_methods(tmp_path):
    """A class of a notebook: ``__main__`` has no file, so inspect cannot find the class.

    The methods' source is found (IPython keeps each cell's text in linecache,
    as done here); without it the compiled code is read.
    """
    import inspect
    import linecache

    def notebook(n: int, body: str, *, keep_cell: bool) -> type:
        cell = textwrap.dedent(f"""
            class Head:
                gain = 1.0

                def step(self, state):
                    return {body}
        """)
        filename = f"<ipython-input-{n}>"
        if keep_cell:
            linecache.cache[filename] = (len(cell), None, cell.splitlines(True), filename)
        main = types.ModuleType("nb_main")  # no __file__, like a kernel's __main__
        sys.modules[main.__name__] = main
        try:
            exec(compile(cell, filename, "exec"), main.__dict__)
        finally:
            del sys.modules[main.__name__]
        return main.Head

    for keep in (True, False):
        a = notebook(10 + keep, "state", keep_cell=keep)
        with pytest.raises((OSError, TypeError)):
            inspect.getsource(a)
        b = notebook(20 + keep, "state", keep_cell=keep)
        c = notebook(30 + keep, "2 * state", keep_cell=keep)
        assert code_version(a) == code_version(b)
        assert code_version(a) != code_version(c)
    text = "\n".join(registry._code_parts([notebook(40, "state", keep_cell=True)]))
    assert "def step(self, state)" in text  # the method's source, from the cell


def test_code_version_stops_at_library_code():
    parts = registry._code_parts([build_dr])
    assert any(p.startswith("class test_experiment.DeadReckoner") for p in parts)
    assert any(p == "uses mentaltrack.dynamics.relative.point_in_next_frame" for p in parts)
    assert not any("def point_in_next_frame" in p for p in parts)


# --------------------------------------------------------------- read-only
def test_a_read_only_store_writes_nothing_and_refuses_writes(tmp_path):
    cfg = small(runs=1, trackers=("dr",), stages=(3,))
    run_experiment(cfg, tmp_path, specs=SPECS, n_jobs=1)
    before = _folder_bytes(tmp_path)
    with Store.open(tmp_path, readonly=True) as store:
        found = store.read_records(cfg, [("dr", 3, 0)])
        (rec, version), = found.values()
        assert version == SPECS["dr"].version
        with pytest.raises(ValueError, match="read-only"):
            store.save_record(cfg, rec, version="x")
        with pytest.raises(ValueError, match="read-only"):
            store.commit("reproduce")
        with pytest.raises(FileNotFoundError, match="holds no reproduce.manifest.json"):
            store.read_output("reproduce", "summary.json")
    assert _folder_bytes(tmp_path) == before
    (tmp_path / ".mentaltrack.lock").unlink()  # a copy without its hidden files
    with Store.open(tmp_path, readonly=True) as store:
        assert len(store.read_records(cfg, [("dr", 3, 0)])) == 1
    assert not (tmp_path / ".mentaltrack.lock").exists()  # a reader creates nothing
    with pytest.raises(FileNotFoundError, match="does not exist"):
        Store.open(tmp_path / "nowhere", readonly=True)
    assert not (tmp_path / "nowhere").exists()


def test_code_version_refuses_what_is_not_code():
    with pytest.raises(TypeError, match="args must be callables .* at position 1"):
        code_version(build_dr, 3)


def test_many_training_batches_still_give_one_warning(tmp_path, user_module):
    """16 runs in 2 jobs: the models are loaded in two batches, the warning is one."""
    cfg = small(runs=16, trackers=("mine",), stages=(3,))
    mod = user_module("user_tracker_batches_i15", gain=1.0)
    run_experiment(cfg, tmp_path, specs={"mine": mod.SPEC}, n_jobs=1)
    mod = user_module("user_tracker_batches_i15", gain=0.5)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run_experiment(cfg, tmp_path, specs={"mine": mod.SPEC}, n_jobs=2,
                             backend="threading")
    stale = [w for w in caught if issubclass(w.category, StaleFileWarning)]
    assert len(res.computed) == 16 and len(stale) == 1
    assert "16 records and 48 trained models" in str(stale[0].message)
    assert len(experiment._chunks(list(range(16)), 2)) == 2  # two batches were loaded


def test_the_stale_warning_comes_before_any_work(tmp_path, user_module):
    cfg = small(runs=1, trackers=("mine",), stages=(3,))
    mod = user_module("user_tracker_before_i15")
    run_experiment(cfg, tmp_path, specs={"mine": mod.SPEC}, n_jobs=1)
    mod = user_module("user_tracker_before_i15", step="raise RuntimeError('an edit that fails')")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(RuntimeError, match="an edit that fails"):
            run_experiment(cfg, tmp_path, specs={"mine": mod.SPEC}, n_jobs=1)
    assert [issubclass(w.category, StaleFileWarning) for w in caught] == [True]


def test_a_module_edited_on_disk_but_not_reloaded_gets_a_version_of_its_own(tmp_path,
                                                                              user_module):
    """The code that runs is the old one: its records must never pass for the new code's."""
    path = tmp_path / "mods" / "user_tracker_stale_i15.py"

    def spec_of(mod):  # a spec made again from the module's objects in memory
        return TrackerSpec("mine", build=mod.SPEC.build, train=mod.SPEC.train).version

    cases = {  # an edit of a method's source, of a module constant, of a class attribute
        "method": (STEP.replace("efference_copy,", "None,"), 1.0, '"mine"'),
        "constant": (STEP, 0.5, '"mine"'),
        "class attribute": (STEP, 1.0, '"yours"'),
    }
    for what, (step, gain, name) in cases.items():
        old = user_module("user_tracker_stale_i15")
        v_old = spec_of(old)
        path.write_text(USER_TRACKER.format(gain=gain, step=step).replace('"mine"', name, 1))
        hybrid = spec_of(old)  # the file edited, the old code still running
        v_new = spec_of(user_module("user_tracker_stale_i15", gain=gain, step=step)
                        if name == '"mine"' else _reload_as_written(path))
        assert v_new != v_old, what
        assert hybrid != v_new, what
        if what == "constant":  # the source unchanged, the old value runs: the old version
            assert hybrid == v_old
        else:  # the source read is new, the code or value that runs old: neither version
            assert hybrid != v_old


def _reload_as_written(path: Path):
    """Reload the module of ``path`` with the file as it is now."""
    importlib.invalidate_caches()
    return importlib.reload(sys.modules[path.stem])
