"""One conformance suite for every mental tracker (the ``MentalTracker`` contract).

Every ``tests/_factory_*.py`` module is collected (by glob, imported by path, no
conftest needed). Each exposes ``make(stage: int) -> MentalTracker`` and
optionally ``NAME``; the tests are parametrised over (factory, stage 1-3) and
check what ``mentaltrack/trackers/base.py`` and CONTRIBUTING promise:

- it is a ``MentalTracker`` whose ``abilities`` are the stage's;
- ``reset`` returns a state; ``step`` with the efference copy present or absent
  and the observation present or absent returns a ``TrackerStep`` whose
  ``joint_rates`` (2,) are finite and sum to ``gaze_rate``, whose ``belief`` (3,)
  is finite and wrapped, and whose state the next step accepts; stage 1 never
  moves the turret;
- ``step`` mutates neither the tracker, nor the state, nor its inputs;
- the same inputs give bit-identical outputs on two fresh instances, on two
  calls with the same state, and whatever was computed in between;
- a malformed efference copy (wrong shape, NaN, inf) raises ``ValueError``.

A factory that fails to import fails its own tests, not the collection.
"""

from __future__ import annotations

import functools
import importlib.util
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

from mentaltrack.dynamics import PAN, TURRET, Abilities
from mentaltrack.sensors import Camera, LabelledObservation, label_initial
from mentaltrack.tasks import ThreeCupsScene
from mentaltrack.trackers import MentalTracker, TrackerStep

HERE = Path(__file__).resolve().parent
FACTORY_FILES = sorted(HERE.glob("_factory_*.py"))
STAGES = (1, 2, 3)
N_CUPS = 3


def _factory_id(path: Path) -> str:
    return path.stem[len("_factory_") :]


@functools.cache
def _load(path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"mentaltrack_factory_{_factory_id(path)}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not callable(getattr(module, "make", None)):
        raise TypeError(f"{path.name} must define make(stage) -> MentalTracker")
    return module


@dataclass(frozen=True)
class Case:
    name: str
    stage: int
    make: Callable[[], Any]


@pytest.fixture(
    params=[(p, s) for p in FACTORY_FILES for s in STAGES],
    ids=[f"{_factory_id(p)}-stage{s}" for p in FACTORY_FILES for s in STAGES],
)
def case(request) -> Case:
    path, stage = request.param
    module = _load(path)
    return Case(getattr(module, "NAME", _factory_id(path)), stage, lambda: module.make(stage))


# ------------------------------------------------------------------ scenario
@functools.cache
def _scenario() -> dict:
    """A labelled first frame at location 0, a later frame, and a locomotion command."""
    scene = ThreeCupsScene()
    model = scene.robot_model()
    camera = Camera(model, scene.cup_radius)
    rng = np.random.default_rng(20240611)
    x0 = scene.start_state()
    first = label_initial(camera.observe(x0, rng), model.bearing(x0))
    u_m = scene.circle_locomotion(15, model.dt)[0]
    x1 = model.f(x0, np.r_[u_m, 0.0, 0.0, 0.0])
    later = label_initial(camera.observe(x1, rng), model.bearing(x1))
    assert first.visible.all() and later.visible.all()
    return {
        "first": first,
        "later": later,
        "joints": x0[[TURRET, PAN]],
        "target": scene.target,
        "u_m": u_m,
    }


def _copy_obs(obs: LabelledObservation) -> LabelledObservation:
    return LabelledObservation(
        obs.bearing.copy(), obs.range.copy(), obs.elevation.copy(), obs.visible.copy()
    )


def _inputs(with_ec: bool, with_obs: bool) -> tuple[np.ndarray | None, LabelledObservation | None]:
    sc = _scenario()
    return (sc["u_m"].copy() if with_ec else None), (_copy_obs(sc["later"]) if with_obs else None)


def _reset(tracker: Any) -> Any:
    sc = _scenario()
    return tracker.reset(_copy_obs(sc["first"]), sc["joints"].copy(), sc["target"])


COMBOS = [(ec, obs) for ec in (True, False) for obs in (True, False)]
COMBO_IDS = [f"{'ec' if ec else 'no_ec'}-{'obs' if obs else 'no_obs'}" for ec, obs in COMBOS]

#: A sequence that visits every combination, twice, in a mixed order.
SEQUENCE = [(True, True), (True, False), (False, True), (False, False),
            (True, False), (False, False), (True, True), (False, True)]


def _run(tracker: Any, sequence: list[tuple[bool, bool]]) -> list[TrackerStep]:
    state = _reset(tracker)
    outs = []
    for with_ec, with_obs in sequence:
        ec, obs = _inputs(with_ec, with_obs)
        out = tracker.step(state, ec, obs)
        outs.append(out)
        state = out.state
    return outs


def _key(out: TrackerStep) -> tuple:
    """Everything a step returns that the protocol fixes, as exact bytes."""
    return (
        float(out.gaze_rate).hex(),
        np.asarray(out.joint_rates, dtype=float).tobytes(),
        np.asarray(out.belief, dtype=float).tobytes(),
        bool(out.ok),
    )


def _snapshot(obj: Any, depth: int = 0, path: frozenset = frozenset()) -> Any:
    """A deep, comparable image of an object's data (arrays by value, opaque leaves by id)."""
    if isinstance(obj, np.ndarray):
        return ("ndarray", obj.dtype.str, obj.shape, obj.tobytes())
    if isinstance(obj, np.generic):
        return ("numpy", obj.dtype.str, obj.tobytes())
    if isinstance(obj, float):
        return ("float", obj.hex())
    if obj is None or isinstance(obj, (bool, int, complex, str, bytes)):
        return obj
    if type(obj).__module__.startswith("torch") and hasattr(obj, "detach"):
        t = obj.detach().cpu()
        return ("tensor", str(t.dtype), tuple(t.shape), t.numpy().tobytes())
    if id(obj) in path or depth > 8:
        return ("ref", id(obj))
    path = path | {id(obj)}
    if isinstance(obj, dict):
        return ("dict", tuple((repr(k), _snapshot(v, depth + 1, path)) for k, v in obj.items()))
    if isinstance(obj, (list, tuple, set, frozenset)):
        items = obj if not isinstance(obj, (set, frozenset)) else sorted(obj, key=repr)
        return (type(obj).__name__, tuple(_snapshot(v, depth + 1, path) for v in items))
    try:
        attrs = vars(obj)
    except TypeError:
        return ("ref", id(obj))
    return (type(obj).__name__, tuple(
        (k, _snapshot(v, depth + 1, path)) for k, v in sorted(attrs.items())
    ))


def _public_snapshot(obj: Any) -> Any:
    """Snapshot of the public attributes (private workspaces are allowed to change)."""
    return tuple(
        (k, _snapshot(v)) for k, v in sorted(vars(obj).items()) if not k.startswith("_")
    )


def _check_step(out: Any, stage: int) -> None:
    assert isinstance(out, TrackerStep), type(out)
    assert isinstance(out.gaze_rate, (float, np.floating)), type(out.gaze_rate)
    assert math.isfinite(out.gaze_rate)
    rates = out.joint_rates
    assert isinstance(rates, np.ndarray) and np.issubdtype(rates.dtype, np.floating)
    assert rates.shape == (2,)
    assert np.isfinite(rates).all()
    assert math.isclose(float(rates.sum()), float(out.gaze_rate), rel_tol=1e-9, abs_tol=1e-12)
    if stage == 1:
        assert rates[0] == 0.0, "stage 1 moves the head only: no turret rate"
    belief = out.belief
    assert isinstance(belief, np.ndarray) and belief.shape == (N_CUPS,)
    assert np.isfinite(belief).all()
    assert (np.abs(belief) <= math.pi).all(), "beliefs are bearings wrapped to [-pi, pi]"
    assert isinstance(out.ok, (bool, np.bool_))
    assert isinstance(out.info, dict)
    assert out.state is not None


# --------------------------------------------------------------------- tests
def test_the_classical_factories_are_collected():
    names = {_factory_id(p) for p in FACTORY_FILES}
    assert {"ekf", "servo"} <= names, names


def test_is_a_mental_tracker_of_its_stage(case):
    tracker = case.make()
    assert isinstance(tracker, MentalTracker)
    assert isinstance(tracker.name, str) and tracker.name
    assert isinstance(tracker.abilities, Abilities)
    assert bool(tracker.abilities.body_rotation) is (case.stage >= 2)
    assert bool(tracker.abilities.self_locomotion) is (case.stage == 3)


@pytest.mark.parametrize("with_ec, with_obs", COMBOS, ids=COMBO_IDS)
def test_step_contract(case, with_ec, with_obs):
    tracker = case.make()
    state = _reset(tracker)
    assert state is not None
    for _ in range(3):  # the returned state feeds the next step
        ec, obs = _inputs(with_ec, with_obs)
        out = tracker.step(state, ec, obs)
        _check_step(out, case.stage)
        state = out.state


def test_states_chain_across_mixed_steps(case):
    for out in _run(case.make(), SEQUENCE):
        _check_step(out, case.stage)


def test_step_mutates_neither_tracker_nor_state_nor_inputs(case):
    tracker = case.make()
    before = _public_snapshot(tracker)
    sc = _scenario()
    first, joints, u_m = _copy_obs(sc["first"]), sc["joints"].copy(), sc["u_m"].copy()
    later = _copy_obs(sc["later"])
    state = tracker.reset(first, joints, sc["target"])
    state_before = _snapshot(state)
    out = tracker.step(state, u_m, later)
    tracker.step(out.state, None, None)
    tracker.step(state, None, later)
    assert _snapshot(state) == state_before, "step changed the state it was given"
    assert _public_snapshot(tracker) == before, "step changed the tracker"
    assert np.array_equal(u_m, sc["u_m"])
    assert np.array_equal(joints, sc["joints"])
    for got, want in ((first, sc["first"]), (later, sc["later"])):
        for field in ("bearing", "range", "elevation", "visible"):
            assert np.array_equal(getattr(got, field), getattr(want, field)), field


def test_same_inputs_give_bit_identical_outputs(case):
    a, b = case.make(), case.make()
    keys_a = [_key(o) for o in _run(a, SEQUENCE)]
    keys_b = [_key(o) for o in _run(b, SEQUENCE)]
    assert keys_a == keys_b, "two fresh instances disagree"
    assert [_key(o) for o in _run(a, SEQUENCE)] == keys_a, "a second run on one instance differs"


def test_step_depends_on_its_arguments_only(case):
    """The same (state, inputs) give the same step, whatever ran in between."""
    tracker = case.make()
    state = _reset(tracker)
    ec, obs = _inputs(True, True)
    first = _key(tracker.step(state, ec, obs))
    other = tracker.step(state, None, None)  # something else on the same instance
    tracker.step(other.state, *_inputs(False, True))
    assert _key(tracker.step(state, ec, obs)) == first


@pytest.mark.parametrize(
    "bad",
    [np.zeros(3), np.zeros((1, 2)), np.zeros(()), np.array([np.nan, 0.1]),
     np.array([0.2, np.inf])],
    ids=["shape3", "shape1x2", "scalar", "nan", "inf"],
)
def test_bad_efference_copy_raises_value_error(case, bad):
    tracker = case.make()
    state = _reset(tracker)
    with pytest.raises(ValueError, match="efference_copy"):
        tracker.step(state, bad, None)
    with pytest.raises(ValueError, match="efference_copy"):
        tracker.step(state, bad, _inputs(False, True)[1])
