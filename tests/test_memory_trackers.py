"""The memory trackers: the Elman tracker's protocol, and the registry's memory trackers.

Oracles: an Elman tracker whose network is a feed-forward forward model
(:meth:`ElmanNetwork.from_forward_model`) is the learned tracker of the same
networks, step for step, while every cup is in view; the memory trackers'
one-step networks are the ``learned`` tracker's, bit for bit, in every stage
of the curriculum; what the folder keeps rebuilds the same models.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from mentaltrack.dynamics import RobotParams, stage
from mentaltrack.learners import (
    ElmanModel,
    ElmanNetwork,
    ElmanSpec,
    LearnedPair,
    NetworkSpec,
    RolloutModel,
    Scaling,
)
from mentaltrack.sensors import LabelledObservation
from mentaltrack.tasks import ExperimentConfig, run_experiment
from mentaltrack.tasks.config import QUICK_MEMORY_OPTIONS
from mentaltrack.tasks.registry import ELMAN_MODEL, ROLLOUT_MODEL, tracker_specs
from mentaltrack.tasks.store import DamagedFileWarning, Store
from mentaltrack.trackers import ElmanTracker, ElmanTrackerState, LearnedTracker

PARAMS = RobotParams()
SCALING = Scaling.from_limits(3, PARAMS, math.radians(48.8), residual=False)


def _pair(seed: int, shortcut: bool = False, target: int = 0) -> LearnedPair:
    spec = NetworkSpec(residual=False, shortcut=shortcut)
    g = np.random.default_rng(seed)
    return LearnedPair(spec, spec.forward_layout.init(g), spec.inverse_layout.init(g), SCALING,
                       stage(3), target)


def _frame(g: np.random.Generator, visible: np.ndarray | None = None) -> LabelledObservation:
    vis = np.ones(3, dtype=bool) if visible is None else visible
    return LabelledObservation(g.normal(0.0, 0.3, 3), np.full(3, 1.5), np.zeros(3), vis)


@pytest.mark.parametrize("target", [0, 1])
def test_elman_tracker_of_a_feed_forward_network_is_the_learned_tracker_in_view(target):
    pair = _pair(1, shortcut=True)
    learned = LearnedTracker(pair, params=PARAMS)
    elman = ElmanTracker(ElmanModel(pair, ElmanNetwork.from_forward_model(pair)), params=PARAMS)
    g = np.random.default_rng(2)
    first = _frame(g)
    s_l = learned.reset(first, np.zeros(2), target)
    s_e = elman.reset(first, np.zeros(2), target)
    for n in range(25):
        obs = None if n == 0 else _frame(g)  # the first step reads the reset's frame
        u_m = np.array([0.3, 0.2])
        a, b = learned.step(s_l, u_m, obs), elman.step(s_e, u_m, obs)
        assert a.gaze_rate == pytest.approx(b.gaze_rate, abs=1e-13)
        np.testing.assert_allclose(a.joint_rates, b.joint_rates, atol=1e-13)
        np.testing.assert_allclose(a.belief, b.belief, atol=1e-13)
        s_l, s_e = a.state, b.state
    # blind, the Elman network reads nothing of the belief: it is another tracker
    a, b = learned.step(s_l, u_m, None), elman.step(s_e, u_m, None)
    assert np.abs(a.belief - b.belief).max() > 1e-3


def test_elman_tracker_state_goes_in_and_comes_out():
    pair = _pair(3)
    spec = ElmanSpec(hidden=7)
    net = ElmanNetwork(spec, spec.init(np.random.default_rng(4)), SCALING)
    tracker = ElmanTracker(ElmanModel(pair, net), params=PARAMS)
    g = np.random.default_rng(5)
    s0 = tracker.reset(_frame(g), np.zeros(2), 0)
    assert isinstance(s0, ElmanTrackerState) and s0.frame is not None
    assert not s0.hidden.any() and not s0.hidden.flags.writeable
    out = tracker.step(s0, np.array([0.2, 0.1]), None)
    assert out.state.frame is None and out.state.hidden.any()
    again = tracker.step(s0, np.array([0.2, 0.1]), None)
    np.testing.assert_array_equal(out.state.hidden, again.state.hidden)  # s0 unchanged
    # the reset's frame is what the first step sees: without it the step is blind
    blind = tracker.step(ElmanTrackerState(s0.hidden, s0.belief, 0), np.array([0.2, 0.1]), None)
    assert not np.array_equal(blind.belief, out.belief)
    assert out.info["n_visible"] == 3 and blind.info["n_visible"] == 0
    with pytest.raises(TypeError, match="reset"):
        tracker.step(object(), None, None)
    with pytest.raises(ValueError, match="hidden"):
        tracker.step(ElmanTrackerState(np.zeros(3), s0.belief, 0), None, None)
    with pytest.raises(ValueError, match="target"):
        tracker.reset(_frame(g), np.zeros(2), 3)


# ------------------------------------------------------------------ registry
def _config(**changes) -> ExperimentConfig:
    base = dict(trackers=("learned", "learned-rollout", "elman", "elman-full"), stages=(2, 3))
    base.update(changes)
    return ExperimentConfig.quick(**base)


def test_memory_trackers_run_on_the_learned_trackers_networks(tmp_path):
    cfg = _config()
    assert set(cfg.tracker_options) == {"learned-rollout", "elman", "elman-full"}
    run_experiment(cfg, tmp_path, n_jobs=1)
    specs = tracker_specs()
    keys = [(s, r) for s in (1, 2, 3) for r in range(cfg.runs)]
    with Store.open(tmp_path) as store:
        models = {n: store.load_models(cfg, n, keys, specs[n].model_codec)
                  for n in cfg.trackers}
    for key in keys:
        learned = models["learned"][key].model
        for name in ("learned-rollout", "elman", "elman-full"):
            base = models[name][key].model.base
            np.testing.assert_array_equal(base.forward_weights, learned.forward_weights)
            np.testing.assert_array_equal(base.inverse_weights, learned.inverse_weights)
        roll = models["learned-rollout"][key].model
        assert isinstance(roll, RolloutModel)
        assert not np.array_equal(roll.pair.forward_weights, learned.forward_weights)
        info = models["elman-full"][key].info["memory"]
        assert info["schedule"] == "full" and info["kind"] == "elman"
        assert models["elman"][key].info["memory"]["schedule"] == "starting_small"
    e2, e3 = models["elman"][(2, 0)].model, models["elman"][(3, 0)].model
    assert not np.array_equal(e2.network.weights, e3.network.weights)


def test_a_memory_tracker_alone_gets_what_it_gets_beside_learned(tmp_path):
    from mentaltrack.tasks import registry

    together = run_experiment(_config(stages=(1,)), n_jobs=1)
    registry._FITS.clear()  # nothing kept from the run above
    alone = run_experiment(_config(stages=(1,), trackers=("elman",)), n_jobs=1)
    for r in range(2):
        assert alone.record("elman", 1, r).to_json() == together.record("elman", 1, r).to_json()


def test_memory_codecs_round_trip_and_refuse_other_models():
    pair = _pair(6)
    roll = RolloutModel(pair, pair.with_weights(pair.forward_weights * 1.01, pair.inverse_weights))
    back, arrays, meta = ROLLOUT_MODEL.round_trip(roll)
    np.testing.assert_array_equal(back.pair.forward_weights, roll.pair.forward_weights)
    spec = ElmanSpec(hidden=4, shortcut=False)
    el = ElmanModel(pair, ElmanNetwork(spec, spec.init(np.random.default_rng(7)), SCALING))
    back, arrays, meta = ELMAN_MODEL.round_trip(el)
    np.testing.assert_array_equal(back.network.weights, el.network.weights)
    assert back.network.spec == spec and back.network.scaling.same_as(SCALING)
    with pytest.raises(TypeError, match="ElmanModel"):
        ELMAN_MODEL.round_trip(pair)
    with pytest.raises(TypeError, match="RolloutModel"):
        ROLLOUT_MODEL.round_trip(el)
    meta["elman"]["hidden"] = 5  # another architecture than the weights
    with pytest.raises(ValueError, match="weights"):
        ELMAN_MODEL.decode(arrays, meta)


def test_a_damaged_memory_model_is_trained_again_with_a_warning(tmp_path):
    cfg = _config(trackers=("elman",), stages=(1,))
    first = run_experiment(cfg, tmp_path, n_jobs=1)
    path = next((tmp_path / "models").rglob("elman-model-stage1-run0.npz"))
    path.write_bytes(path.read_bytes()[:-40] + b"\0" * 40)
    for rec in (tmp_path / "runs").rglob("elman-stage1-run0.json"):
        rec.unlink()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        again = run_experiment(cfg, tmp_path, n_jobs=1)
    assert any(issubclass(w.category, DamagedFileWarning) and "elman-model" in str(w.message)
               for w in caught)
    assert again.record("elman", 1, 0).to_json() == first.record("elman", 1, 0).to_json()


@pytest.mark.parametrize("options,word", [
    ({"elman": {"teachr": {}}}, "tracker_options\\['elman'\\]"),
    ({"elman": {"teacher": {"hidden": 0}}}, "hidden"),
    ({"elman-full": {"teacher": {"schedule": "fast"}}}, "schedule"),
    ({"learned-rollout": {"teacher": {"horizon": -1}}}, "horizon"),
    ({"learned-rollout": {"teacher": {"K": 3}}}, "teacher"),
    ({"learned-rollout": {"stream_steps": 0}}, "stream_steps"),
])
def test_bad_memory_options_are_refused_before_any_work(options, word):
    cfg = ExperimentConfig(trackers=("learned-rollout", "elman", "elman-full"),
                           tracker_options=options)
    with pytest.raises((ValueError, TypeError), match=word):
        run_experiment(cfg, n_jobs=1)


def test_tracker_names_may_hold_hyphens_but_not_lead_with_one():
    assert ExperimentConfig(trackers=("learned-rollout",)).trackers == ("learned-rollout",)
    for bad in ("-elman", "el man", "elman!"):
        with pytest.raises(ValueError, match="trackers"):
            ExperimentConfig(trackers=(bad,))
    assert set(QUICK_MEMORY_OPTIONS) == {"learned-rollout", "elman", "elman-full"}
    assert ExperimentConfig.quick().tracker_options == {}  # the default quick run is unchanged
