"""The tracker registry: how an experiment builds, trains and checks each tracker.

A :class:`TrackerSpec` says how to make one kind of tracker for one test trip
(``build``, given a :class:`BuildContext`), how to train it for a batch of runs
when it learns (``train``, given a :class:`TrainContext`, returning one
:class:`~mentaltrack.tasks.store.Trained` per run) and how to check a
configuration before any work (``check``). :func:`tracker_specs` gives the
library's own trackers; :func:`resolve_specs` adds a user's and checks the
configuration against them.

Each spec carries a ``version`` that binds what it computed in an output
folder (:mod:`~mentaltrack.tasks.store`): a record or model written for
another version of the tracker is recomputed with one warning, never used.
The library's trackers carry an explicit version, bumped by hand when their
behaviour changes; a user's tracker, by default, a hash of its code
(:func:`code_version`).
"""

from __future__ import annotations

import collections
import functools
import hashlib
import inspect
import os
import sys
import types
import warnings
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics import Abilities
from mentaltrack.sensors import Camera, Odometry
from mentaltrack.tasks.config import ExperimentConfig, instruments, json_ready
from mentaltrack.tasks.store import PLAIN_DATA, ModelCodec, Trained
from mentaltrack.trackers.base import MentalTracker

__all__ = [
    "EXTRA_TRACKER_NAMES",
    "BuildContext",
    "TrainContext",
    "TrackerSpec",
    "tracker_specs",
    "resolve_specs",
    "code_version",
    "LEARNED_PAIR",
    "ROLLOUT_MODEL",
    "ELMAN_MODEL",
    "MEMORY_TRACKER_NAMES",
    "STREAM_STEPS",
]

#: Further trackers that can be named but are not run by default.
EXTRA_TRACKER_NAMES: tuple[str, ...] = ("servo", "ukf", "learned-rollout", "elman",
                                        "elman-full")
#: The learned trackers with a memory (DESIGN section 8): their one-step networks are the
#: ``learned`` tracker's, so each differs from it in its memory only.
MEMORY_TRACKER_NAMES: tuple[str, ...] = ("learned-rollout", "elman", "elman-full")
#: Smallest measurement noise given to a filter (a filter needs R > 0), rad or m.
_NOISE_FLOOR = 1e-6


@dataclass(frozen=True)
class BuildContext:
    """What a tracker builder is given to make one tracker for one test trip.

    Attributes
    ----------
    config : ExperimentConfig
        The experiment.
    abilities : Abilities
        The stage's abilities (under the locomotion switch); the tracker's
        ``abilities`` must equal them.
    stage : int
        Stage number.
    run : int
        Run index.
    camera : Camera
        The camera of the test (field of view, noise).
    odometry : Odometry
        The actuation noise of the test.
    model : object or None
        The trained model of this (stage, run) for a learning tracker, else None.
    options : dict
        ``config.tracker_options`` for this tracker (may be empty).
    rng : numpy.random.Generator
        A generator for the tracker of this trip (e.g. a stochastic tracker's
        own noise), seeded from its own stream, ``run_seed(config, name,
        stage, run, purpose="build")``: independent of the trip's camera and
        actuation noise, the same for the same (tracker, stage, run).
    dt : float
        The robot's time step, s (``config.robot.dt``); the trip refuses a
        tracker built for another.
    """

    config: ExperimentConfig
    abilities: Abilities
    stage: int
    run: int
    camera: Camera
    odometry: Odometry
    model: Any
    options: dict
    rng: np.random.Generator
    dt: float


@dataclass(frozen=True)
class TrainContext:
    """What a trainer is given to train one stage for a batch of runs.

    Attributes
    ----------
    config : ExperimentConfig
        The experiment (``training`` holds the hyperparameters).
    abilities : Abilities
        Abilities to train in.
    stage : int
        Stage number trained (0 for the all-at-once training).
    runs : tuple of int
        Run indices of the batch.
    seeds : tuple of numpy.random.SeedSequence
        One independent stream per run, same order.
    init : tuple or None
        Each run's starting model (the previous stage's, staged curriculum),
        or None to start from scratch.
    options : dict
        ``config.tracker_options`` for this tracker.
    """

    config: ExperimentConfig
    abilities: Abilities
    stage: int
    runs: tuple[int, ...]
    seeds: tuple[np.random.SeedSequence, ...]
    init: tuple[Any, ...] | None
    options: dict


@dataclass(frozen=True)
class TrackerSpec:
    """How the experiment makes one kind of tracker.

    Parameters
    ----------
    name : str
        Tracker name (as in ``ExperimentConfig.trackers``).
    build : callable
        ``build(ctx: BuildContext) -> MentalTracker`` for one test trip.
    train : callable or None
        For a learning tracker, ``train(ctx: TrainContext) -> list[Trained]``,
        one per run of the batch; it must give each run the same result
        whatever the batch. None for a tracker that does not learn.
    check : callable or None
        ``check(config: ExperimentConfig) -> None``, raising ``ValueError`` or
        ``TypeError`` when the configuration does not suit this tracker
        (e.g. unknown ``training`` entries); called before any work.
    codec : ModelCodec or None
        How the trained models (``Trained.model``) are stored as arrays plus
        JSON in an output folder and rebuilt; None means
        :data:`~mentaltrack.tasks.store.PLAIN_DATA` (the model is plain data:
        arrays, numbers, str, lists, dicts ...). Never pickled.
    version : str or None
        The version of the tracker's behaviour. The records and models it
        writes to an output folder are bound to it: one written for another
        version is stale, recomputed with one
        :class:`~mentaltrack.tasks.store.StaleFileWarning`, never used. None
        (the default) stands for :func:`code_version` of ``build``, ``train``,
        ``check`` and the codec's functions, ``"source-<16 hex digits>"``,
        computed here: a change to the code of the tracker changes it. Give a
        version of your own (e.g. ``"2"``) to decide by hand what counts as a
        change -- the library's trackers do.

    Notes
    -----
    After construction ``version`` always holds a str. The default follows
    the code it can see (:func:`code_version`): it misses a change to data
    files the tracker reads, to installed packages, or to code reached only
    through another module's attribute (``helpers.f()``); a tracker that
    depends on those should be given an explicit version.
    """

    name: str
    build: Callable[[BuildContext], MentalTracker]
    train: Callable[[TrainContext], Sequence[Trained]] | None = None
    check: Callable[[ExperimentConfig], None] | None = None
    codec: ModelCodec | None = None
    # None (the default): the code's version, computed by __post_init__; once built, a str
    version: str = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"name must be a non-empty str, got {self.name!r}")
        if not callable(self.build):
            raise TypeError(f"build must be callable, got {self.build!r}")
        if self.train is not None and not callable(self.train):
            raise TypeError(f"train must be callable or None, got {self.train!r}")
        if self.check is not None and not callable(self.check):
            raise TypeError(f"check must be callable or None, got {self.check!r}")
        if self.codec is not None and not isinstance(self.codec, ModelCodec):
            raise TypeError(f"codec must be a ModelCodec or None, got {self.codec!r}")
        if self.version is None:
            roots: list[Callable[..., object] | None] = [self.build, self.train, self.check]
            if self.codec is not None:
                roots += [self.codec.encode, self.codec.decode]
            object.__setattr__(self, "version", code_version(*(f for f in roots if f)))
        elif not isinstance(self.version, str) or not self.version.strip() or (
                not self.version.isprintable()) or len(self.version) > 200:
            raise TypeError(f"version must be a non-empty printable str of at most 200 "
                            f"characters, or None, got {self.version!r:.80}")

    @property
    def model_codec(self) -> ModelCodec:
        """The codec of the trained models: ``codec``, or
        :data:`~mentaltrack.tasks.store.PLAIN_DATA` when it is None."""
        return PLAIN_DATA if self.codec is None else self.codec


def tracker_specs() -> dict[str, TrackerSpec]:
    """The library's trackers as :class:`TrackerSpec` (imports nothing heavy).

    Returns
    -------
    dict of str to TrackerSpec
        ``learned``, ``ekf``, ``mpc``, ``servo``, ``still`` (the null tracker:
        the head keeps still relative to the body), ``ukf`` (the
        dead-reckoning tracker on filterpy's UnscentedKalmanFilter) and the
        learned trackers with a memory: ``learned-rollout`` (the learned
        networks, the forward model then trained on K-step rollouts of
        itself), ``elman`` (an Elman recurrent forward model trained
        "starting small") and ``elman-full`` (the same, trained on full-length
        windows from the start).

    Notes
    -----
    The memory trackers train, per stage, the ``learned`` tracker's networks
    exactly (the same seeds: the one-step networks of ``learned``), let the
    trained robot act, without learning, for ``stream_steps`` steps in a
    world of its own while it records its stream (online; the scripted loop's
    recorded experience otherwise), and train their memory on it with their
    own streams.
    ``tracker_options[name]`` may hold ``"teacher"`` (hyperparameters of the
    :class:`~mentaltrack.learners.RolloutTeacher` or
    :class:`~mentaltrack.learners.ElmanTeacher`) and ``"stream_steps"``
    (default :data:`STREAM_STEPS`).
    """
    v = LIBRARY_VERSIONS
    return {
        "learned": TrackerSpec("learned", _learned_build, _learned_train, _learned_check,
                               LEARNED_PAIR, version=v["learned"]),
        "ekf": TrackerSpec("ekf", _ekf_build, version=v["ekf"]),
        "mpc": TrackerSpec("mpc", _mpc_build, version=v["mpc"]),
        "servo": TrackerSpec("servo", _servo_build, version=v["servo"]),
        "still": TrackerSpec("still", _still_build, version=v["still"]),
        "ukf": TrackerSpec("ukf", _ukf_build, version=v["ukf"]),
        "learned-rollout": TrackerSpec("learned-rollout", _rollout_build, _rollout_train,
                                       _memory_check, ROLLOUT_MODEL,
                                       version=v["learned-rollout"]),
        "elman": TrackerSpec("elman", _elman_build, _elman_train, _memory_check, ELMAN_MODEL,
                             version=v["elman"]),
        "elman-full": TrackerSpec(
            "elman-full", functools.partial(_elman_build, name="elman-full"),
            functools.partial(_elman_train, name="elman-full"), _memory_check, ELMAN_MODEL,
            version=v["elman-full"]),
    }


#: The versions of the library's trackers (:attr:`TrackerSpec.version`). Bump
#: a tracker's version by hand in the change that alters what it computes
#: (its trips, or its training): the records and models of the old version in
#: every output folder are then recomputed, with one warning, instead of being
#: reused (CONTRIBUTING.md).
LIBRARY_VERSIONS: Mapping[str, str] = types.MappingProxyType({
    "learned": "1",
    "ekf": "1",
    "mpc": "1",
    "servo": "1",
    "still": "1",
    "ukf": "1",
    # 2: each run's products summed elementwise (a batch equals each run alone, bit for bit)
    "learned-rollout": "2",
    "elman": "2",
    "elman-full": "2",
})


_TRAINING_KEYS = ("teacher", "experience")


def _pair_encode(pair: Any) -> tuple[dict, dict]:
    from mentaltrack.learners import LearnedPair
    from mentaltrack.learners.io import pairs_to_arrays

    if not isinstance(pair, LearnedPair):
        raise TypeError(f"the learned tracker's model must be a LearnedPair, got "
                        f"{type(pair).__name__}")
    return pairs_to_arrays([pair])


def _pair_decode(arrays: Any, meta: dict) -> Any:
    from mentaltrack.learners.io import pairs_from_arrays

    pairs = pairs_from_arrays(arrays, meta, name="the learned model")
    if len(pairs) != 1:
        raise ValueError(f"the learned model must hold 1 pair, got {len(pairs)}")
    return pairs[0]


#: The codec of the learned tracker's models: one
#: :class:`~mentaltrack.learners.LearnedPair` as the arrays and JSON of
#: :func:`mentaltrack.learners.io.pairs_to_arrays` (the format of
#: :func:`~mentaltrack.learners.save_pairs`).
LEARNED_PAIR = ModelCodec("learned-pair", _pair_encode, _pair_decode)


def _rollout_encode(model: Any) -> tuple[dict, dict]:
    from mentaltrack.learners import RolloutModel
    from mentaltrack.learners.io import pairs_to_arrays

    if not isinstance(model, RolloutModel):
        raise TypeError(f"the learned-rollout tracker's model must be a RolloutModel, got "
                        f"{type(model).__name__}")
    return pairs_to_arrays([model.base, model.pair])


def _rollout_decode(arrays: Any, meta: dict) -> Any:
    from mentaltrack.learners import RolloutModel
    from mentaltrack.learners.io import pairs_from_arrays

    pairs = pairs_from_arrays(arrays, meta, name="the learned-rollout model")
    if len(pairs) != 2:
        raise ValueError(f"the learned-rollout model must hold 2 pairs, got {len(pairs)}")
    return RolloutModel(*pairs)


#: The codec of the ``learned-rollout`` tracker's models: a
#: :class:`~mentaltrack.learners.RolloutModel` as two pairs (the one-step networks,
#: then the rollout-trained ones) in the format of :data:`LEARNED_PAIR`.
ROLLOUT_MODEL = ModelCodec("rollout-model", _rollout_encode, _rollout_decode)

_SCALING_ARRAYS = ("input_offset", "input_scale", "output_offset", "output_scale", "constant")


def _elman_encode(model: Any) -> tuple[dict, dict]:
    from mentaltrack.learners import ElmanModel
    from mentaltrack.learners.io import pairs_to_arrays

    if not isinstance(model, ElmanModel):
        raise TypeError(f"the Elman tracker's model must be an ElmanModel, got "
                        f"{type(model).__name__}")
    base, meta = pairs_to_arrays([model.base])
    net = model.network
    arrays = {f"base_{k}": v for k, v in base.items()}
    arrays["elman_weights"] = np.asarray(net.weights)
    arrays.update({f"elman_{k}": np.asarray(getattr(net.scaling, k)) for k in _SCALING_ARRAYS})
    return arrays, {"base": meta, "elman": net.spec.to_dict()}


def _elman_decode(arrays: Any, meta: dict) -> Any:
    from mentaltrack.learners import ElmanModel, ElmanNetwork, ElmanSpec, Scaling
    from mentaltrack.learners.io import pairs_from_arrays

    base = pairs_from_arrays({k[5:]: v for k, v in arrays.items() if k.startswith("base_")},
                             meta["base"], name="the Elman model")
    if len(base) != 1:
        raise ValueError(f"the Elman model must hold 1 pair, got {len(base)}")
    scaling = Scaling(*(arrays[f"elman_{k}"] for k in _SCALING_ARRAYS))
    network = ElmanNetwork(ElmanSpec(**meta["elman"]), arrays["elman_weights"], scaling)
    return ElmanModel(base[0], network)


#: The codec of the ``elman`` and ``elman-full`` trackers' models: an
#: :class:`~mentaltrack.learners.ElmanModel` as the one-step pair (arrays
#: ``base_*``, the format of :data:`LEARNED_PAIR`) and the Elman network
#: (``elman_weights`` and its scaling ``elman_*``, the architecture in JSON).
ELMAN_MODEL = ModelCodec("elman-model", _elman_encode, _elman_decode)


def _learned_setup(config: ExperimentConfig) -> tuple[Any, Any]:
    """The learned tracker's DistalTeacher and experience configuration, checked.

    The teacher is ``config.preset`` with ``config.training["teacher"]``
    changed on top of it (a stop rule given as a dict changes only the fields
    it names); the experience is an ``OnlineExperience`` (online) or an
    ``ExperienceConfig`` (scripted) of ``config.training["experience"]``.
    """
    from mentaltrack.learners import (
        PRESETS,
        DistalTeacher,
        ExperienceConfig,
        OnlineExperience,
        StopRule,
    )

    training = config.training
    unknown = sorted(set(training) - set(_TRAINING_KEYS))
    if unknown:
        raise ValueError(
            f"training must have only the keys {_TRAINING_KEYS} for the learned tracker, "
            f"got {unknown}"
        )
    preset = PRESETS[config.preset]
    teacher = dict(training.get("teacher", {}))
    for k in ("forward_stop", "inverse_stop"):
        if isinstance(teacher.get(k), dict):
            base = preset.get(k, StopRule()).to_dict()
            teacher[k] = StopRule(**{**base, **teacher[k]})
    if "betas" in teacher:
        teacher["betas"] = tuple(teacher["betas"])
    teacher.setdefault("progress", False)
    experience = dict(training.get("experience", {}))
    experience.setdefault("target", config.scene.target)  # centre the scene's target
    if "radius_range" in experience:
        experience["radius_range"] = tuple(experience["radius_range"])
    online = config.learning == "online"
    try:
        built = DistalTeacher.preset(config.preset, **teacher)
        exp = (OnlineExperience if online else ExperienceConfig)(**experience)
    except TypeError as exc:
        raise TypeError(f"training has a bad entry: {exc}") from None
    # scikit-learn's convention: hyperparameters are checked at fit; check them now
    built._resolve(config.scene.robot_model(config.robot).n_landmarks, config.scene.target,
                   online=online)
    return built, exp


def _learned_check(config: ExperimentConfig) -> None:
    _learned_setup(config)


def _learned_data(config: ExperimentConfig, abilities: Abilities, seeds: Sequence[Any]
                  ) -> tuple[Any, Any]:
    """The learned tracker's teacher and what it learns from, for a batch of runs.

    Online (``config.learning == "online"``) a
    :class:`~mentaltrack.learners.World` of the runs; scripted, their
    experience generated beforehand. (``tasks.development`` advances the same
    world in steps.)
    """
    from mentaltrack.learners import World, generate_experience

    teacher, exp_config = _learned_setup(config)
    camera, odometry = instruments(config)
    model = config.scene.robot_model(config.robot)
    if config.learning == "online":
        return teacher, World(model, abilities, list(seeds), exp_config, camera=camera,
                              odometry=odometry)
    return teacher, generate_experience(model, abilities, list(seeds), exp_config,
                                        camera=camera, odometry=odometry)


def _learned_fit(cfg: ExperimentConfig, abilities: Abilities,
                 seeds: Sequence[np.random.SeedSequence], init: Sequence[Any] | None
                 ) -> tuple[Any, Any]:
    """The distal teacher fitted for a batch of runs, and its World or Experience."""
    teacher, data = _learned_data(cfg, abilities, seeds)
    teacher.fit(data, init=None if init is None else list(init))
    return teacher, data


#: The last few distal-teacher fits of this process, by what decides them (see
#: :func:`_shared_fit`): a pure computation's results, kept so that the memory trackers
#: of a sweep do not train the ``learned`` tracker's networks again in the same process.
_FITS: collections.OrderedDict = collections.OrderedDict()
_FITS_KEPT = 3


def _shared_fit(cfg: ExperimentConfig, abilities: Abilities,
                seeds: Sequence[np.random.SeedSequence], init: Sequence[Any] | None,
                stream_steps: int = 0) -> tuple[Any, Any, Any]:
    """:func:`_learned_fit` (and the trained robot's stream), computed once per process.

    The fit is a pure function of the configuration's training fields, the
    abilities, the seeds and the starting networks, so its result is looked
    up by them (the starting networks by their weights' digest); the stream of
    ``stream_steps`` steps of the trained robots (online, :func:`_acting_stream`)
    is kept with it.
    Returns ``(teacher, data, stream or None)``; callers only read them.
    """
    from mentaltrack.learners.io import archive_digest, pairs_to_arrays

    digest = None if init is None else archive_digest({}, pairs_to_arrays(list(init))[0])
    key = (cfg.training_key(), repr(abilities),
           tuple((s.entropy, tuple(s.spawn_key)) for s in seeds), digest)
    hit = _FITS.get(key)
    if hit is None:
        hit = {"fit": _learned_fit(cfg, abilities, seeds, init), "streams": {}}
        _FITS[key] = hit
        while len(_FITS) > _FITS_KEPT:
            _FITS.popitem(last=False)
    _FITS.move_to_end(key)
    teacher, data = hit["fit"]
    stream = None
    if stream_steps and cfg.learning == "online":
        if stream_steps not in hit["streams"]:
            hit["streams"][stream_steps] = _acting_stream(teacher, data, stream_steps)
        stream = hit["streams"][stream_steps]
    return teacher, data, stream


#: The stream of the trained robot's own world (derived_seed purpose of each run's seed).
_ACTING_STREAM = 40


def _acting_stream(teacher: Any, world: Any, steps: int) -> Any:
    """The trained robots acting, without learning, for ``steps`` steps in worlds of their own.

    Each run's world is drawn from its own seed (a stream of its own), so a
    run's stream does not depend on when the other runs of its batch stopped
    learning; the networks are the trained ones exactly (``warm_start=1``).
    """
    import dataclasses

    from mentaltrack.learners import DistalTeacher, OnlineLearning, derived_seed

    acting = DistalTeacher(**{**teacher.get_params(), "warm_start": 1.0})
    own = dataclasses.replace(world, seeds=tuple(derived_seed(s, _ACTING_STREAM)
                                                 for s in world.seeds))
    loop = OnlineLearning(acting, own, teacher.pairs_)
    return loop.record(loop.start(), steps, learn=False)[1]


def _learned_train(ctx: TrainContext) -> list[Trained]:
    """Distal-teacher training of one stage for a batch of runs (NumPy, vectorised).

    Online (``config.learning == "online"``) the networks learn in a
    :class:`~mentaltrack.learners.World` of the batch's runs; scripted, on
    experience generated for them beforehand.
    """
    teacher, _, _ = _shared_fit(ctx.config, ctx.abilities, ctx.seeds, ctx.init)
    return [Trained(p, info) for p, info in zip(teacher.pairs_, _learned_infos(ctx, teacher),
                                                strict=True)]


def _learned_infos(ctx: TrainContext, teacher: Any) -> list[dict]:
    """The training facts of each run of a fitted teacher."""
    cfg = ctx.config
    res, ref = teacher.result_, teacher.reference_errors_
    out = []
    for i, _pair in enumerate(teacher.pairs_):
        fwd, inv = int(res.forward.steps[i]), int(res.inverse.steps[i])
        info = {
            "steps": fwd + inv,
            "forward_steps": fwd,
            "inverse_steps": inv,
            "forward_converged": bool(res.forward.converged[i]),
            "inverse_converged": bool(res.inverse.converged[i]),
            "forward_error": float(res.forward.final_error[i]),
            "inverse_error": float(res.inverse.final_error[i]),
            "stage": ctx.stage,
            "learning": cfg.learning,
            "preset": cfg.preset,
            "stop_units": [teacher.forward_stop.units, teacher.inverse_stop.units],
            "stop_rules": [teacher.forward_stop.to_dict(), teacher.inverse_stop.to_dict()],
        }
        if ref is not None:
            info.update(identity_error=float(ref["identity"][i]),
                        noise_floor=float(ref["noise_floor"]))
        out.append(info)
    return out


# ------------------------------------------------------------ memory trackers
#: World steps the trained robot acts on, recording its stream, before a memory is
#: trained on it (online learning; 10 episodes of the default 500 steps).
STREAM_STEPS = 5000
_MEMORY_KEYS = ("teacher", "stream_steps")


def _memory_options(name: str, options: Mapping[str, Any]) -> tuple[Any, int]:
    """The memory trainer of tracker ``name`` and its stream's length, checked."""
    from mentaltrack.dynamics._validation import check_int
    from mentaltrack.learners import ElmanTeacher, RolloutTeacher

    unknown = sorted(set(options) - set(_MEMORY_KEYS))
    if unknown:
        raise ValueError(f"tracker_options[{name!r}] must have only the keys {_MEMORY_KEYS}, "
                         f"got {unknown}")
    params = dict(options.get("teacher", {}))
    if not isinstance(params, dict):
        raise TypeError(f"tracker_options[{name!r}]['teacher'] must be a dict, got {params!r}")
    if name == "learned-rollout":
        cls: Any = RolloutTeacher
    else:
        cls = ElmanTeacher
        if name == "elman-full":
            params = {"schedule": "full", "equal_frames": True, **params}
    for k in ("betas", "vision_steps"):
        if isinstance(params.get(k), list):
            params[k] = tuple(params[k])
    try:
        teacher = cls(**params)
    except TypeError as exc:
        raise TypeError(f"tracker_options[{name!r}]['teacher'] has a bad entry: {exc}") from None
    teacher._check() if name == "learned-rollout" else teacher._check(1)  # before any work
    steps = check_int(f"tracker_options[{name!r}]['stream_steps']",
                      options.get("stream_steps", STREAM_STEPS), minimum=1)
    return teacher, steps


def _memory_check(config: ExperimentConfig) -> None:
    _learned_setup(config)
    for name in MEMORY_TRACKER_NAMES:
        if name in config.trackers:
            _memory_options(name, config.tracker_options.get(name, {}))


def _memory_base(ctx: TrainContext, name: str) -> tuple[Any, list[Trained], Any]:
    """The ``learned`` tracker's networks of this stage, their training facts and the stream.

    The networks are trained on ``learned``'s own seeds from the base of the
    previous stage's model, so they are ``learned``'s, bit for bit.
    """
    from mentaltrack.learners import Sequences
    from mentaltrack.tasks.config import run_seed

    cfg = ctx.config
    teacher_m, stream_steps = _memory_options(name, ctx.options)
    seeds = [run_seed(cfg, "learned", ctx.stage, r, purpose="train") for r in ctx.runs]
    init = None if ctx.init is None else [m.base for m in ctx.init]
    teacher, data, stream = _shared_fit(cfg, ctx.abilities, seeds, init, stream_steps)
    infos = _learned_infos(ctx, teacher)
    if cfg.learning == "online":
        sequences = Sequences.from_stream(stream)
    else:
        sequences = Sequences.from_experience(data)
    return teacher_m, [Trained(p, i) for p, i in zip(teacher.pairs_, infos, strict=True)], \
        sequences


def _rollout_train(ctx: TrainContext) -> list[Trained]:
    """The learned networks of the stage, the forward model then trained on K-step rollouts."""
    from mentaltrack.learners import RolloutModel

    teacher, base, sequences = _memory_base(ctx, "learned-rollout")
    teacher.fit(sequences, [t.model for t in base], list(ctx.seeds))
    res = teacher.result_
    out = []
    for i, t in enumerate(base):
        info = dict(t.info, memory={
            "kind": "rollout", "horizon": res.horizon, "steps": res.steps,
            "stream_rows": sequences.n_rows, "initial_loss": float(res.initial_loss[i]),
            "final_loss": float(res.final_loss[i]),
            "teacher": json_ready(teacher.get_params(), "teacher")})
        out.append(Trained(RolloutModel(t.model, teacher.pairs_[i]), info))
    return out


def _elman_train(ctx: TrainContext, name: str = "elman") -> list[Trained]:
    """The learned networks of the stage and an Elman forward model trained on the stream."""
    from mentaltrack.learners import ElmanModel, Scaling

    teacher, base, sequences = _memory_base(ctx, name)
    cfg = ctx.config
    scaling = Scaling.from_limits(cfg.scene.n_cups, cfg.robot, cfg.field_of_view,
                                  residual=False)
    init = None if ctx.init is None else [m.network for m in ctx.init]
    teacher.fit(sequences, scaling, list(ctx.seeds), init=init)
    res = teacher.result_
    out = []
    for i, t in enumerate(base):
        info = dict(t.info, memory={
            "kind": "elman", "schedule": res.schedule, "steps": res.steps,
            "stream_rows": sequences.n_rows, "longest_window": int(res.lengths.max()),
            "final_loss": float(res.final_loss[i]),
            "teacher": json_ready(teacher.get_params(), "teacher")})
        out.append(Trained(ElmanModel(t.model, teacher.networks_[i]), info))
    return out


def _still_build(ctx: BuildContext) -> MentalTracker:
    from mentaltrack.trackers.still import StillTracker

    return StillTracker(ctx.abilities, **ctx.options)


def _learned_build(ctx: BuildContext) -> MentalTracker:
    from mentaltrack.trackers.learned import LearnedTracker

    return LearnedTracker(ctx.model, abilities=ctx.abilities, params=ctx.config.robot,
                          **ctx.options)


def _rollout_build(ctx: BuildContext) -> MentalTracker:
    from mentaltrack.trackers.learned import LearnedTracker

    return LearnedTracker(ctx.model.pair, abilities=ctx.abilities, params=ctx.config.robot,
                          name="learned-rollout")


def _elman_build(ctx: BuildContext, name: str = "elman") -> MentalTracker:
    from mentaltrack.trackers.elman import ElmanTracker

    return ElmanTracker(ctx.model, abilities=ctx.abilities, params=ctx.config.robot, name=name)


def _ekf_build(ctx: BuildContext, filter: str = "ekf") -> MentalTracker:
    from mentaltrack.trackers.ekf import EKFTracker

    cfg = ctx.config
    kwargs: dict[str, Any] = dict(
        params=cfg.robot,
        n_cups=cfg.scene.n_cups,
        odometry=ctx.odometry,
        bearing_noise=max(cfg.bearing_noise, _NOISE_FLOOR),
        range_noise=max(cfg.range_noise, _NOISE_FLOOR),
        filter=filter,
    )
    kwargs.update(ctx.options)
    return EKFTracker(ctx.abilities, **kwargs)


def _ukf_build(ctx: BuildContext) -> MentalTracker:
    return _ekf_build(ctx, filter="ukf")


def _mpc_build(ctx: BuildContext) -> MentalTracker:
    from mentaltrack.controllers.mpc import GazeMPC
    from mentaltrack.trackers.mpc import MPCTracker

    options = dict(ctx.options)
    tracker_kw = {k: options.pop(k) for k in ("use_observations",) if k in options}
    model = ctx.config.scene.robot_model(ctx.config.robot)
    return MPCTracker(GazeMPC(model, **options), ctx.abilities, **tracker_kw)


def _servo_build(ctx: BuildContext) -> MentalTracker:
    from mentaltrack.trackers.servo import ServoTracker

    options = {"n_cups": ctx.config.scene.n_cups, **ctx.options}
    return ServoTracker(ctx.abilities, params=ctx.config.robot, **options)


def resolve_specs(
    config: ExperimentConfig, specs: Mapping[str, TrackerSpec] | None = None
) -> dict[str, TrackerSpec]:
    """The specs of the configuration's trackers, checked against the configuration.

    Parameters
    ----------
    config : ExperimentConfig
        Names the trackers (``config.trackers``).
    specs : dict of str to TrackerSpec, optional
        Trackers to use in addition to (or instead of) the library's, by name.

    Returns
    -------
    dict of str to TrackerSpec
        Every available spec (the library's, updated with ``specs``).

    Raises
    ------
    ValueError
        When ``config.trackers`` or ``config.tracker_options`` names an
        unknown tracker, a spec is given under another name than its own, or
        a spec's ``check`` refuses the configuration.
    TypeError
        When ``specs`` is not a mapping of names to :class:`TrackerSpec`.

    Warns
    -----
    UserWarning
        When ``specs`` holds a tracker that ``config.trackers`` does not name
        (it will not run).
    """
    if not isinstance(config, ExperimentConfig):
        raise TypeError(f"config must be an ExperimentConfig, got {type(config).__name__}")
    available = tracker_specs()
    if specs is not None:
        if not isinstance(specs, Mapping) or not all(
            isinstance(v, TrackerSpec) for v in specs.values()
        ):
            raise TypeError(f"specs must map names to TrackerSpec, got {specs!r:.200}")
        for key, spec in specs.items():
            if key != spec.name:
                raise ValueError(f"specs must map each spec's own name to it, got {key!r} for "
                                 f"the spec named {spec.name!r}")
        unused = [n for n in specs if n not in config.trackers]
        if unused:
            warnings.warn(
                f"specs {unused} are not named in config.trackers {config.trackers}: they will "
                "not run (add them to config.trackers)", UserWarning, stacklevel=3,
            )
        available.update(specs)
    unknown = [n for n in config.trackers if n not in available]
    if unknown:
        raise ValueError(
            f"config.trackers must name known trackers {sorted(available)}, got unknown {unknown}"
        )
    unknown = sorted(n for n in config.tracker_options if n not in available)
    if unknown:
        raise ValueError(
            f"config.tracker_options must name known trackers {sorted(available)}, got options "
            f"for unknown {unknown}"
        )
    for name in config.trackers:
        check = available[name].check
        if check is not None:
            check(config)
    return available


# ------------------------------------------------------------- code version
#: At most this many functions and classes are read for one code version.
_MAX_CODE_OBJECTS = 256
_SCALARS = (bool, int, float, complex, str, bytes, type(None))


def code_version(*args: Any) -> str:
    """A version naming the code of callables and of the user code they reach.

    The default :attr:`TrackerSpec.version` of a user's tracker: a change to
    the code of its builder, trainer, checker, codec, of the tracker class
    the builder makes, or of the functions and classes they use, changes it.

    Parameters
    ----------
    *args : callable
        The objects whose code is named: functions, lambdas, classes,
        methods, ``functools.partial`` objects, callable instances.

    Returns
    -------
    str
        ``"source-"`` and the first 16 hexadecimal digits of a SHA-256 of
        what was read; the same code gives the same version in every process.

    Notes
    -----
    From the given objects the walk follows, breadth first, every function
    and class they reach *in user code* -- code outside the library, the
    standard library and installed packages (``site-packages``): the globals
    and closure variables each function's code names (so the class a builder
    makes, ``lambda ctx: MyTracker(...)``, is reached), its defaults, its
    return annotation, a class's bases and methods, a partial's function and
    arguments, a bound method's function and class (and the constant
    attributes of its instance, as of a callable instance). Of each it reads:

    1. the source (``inspect.getsource``), when it can be found: a
       module's file, or a notebook cell (IPython keeps the cells' text);
    2. for a function, also its compiled code -- the bytecode, names and
       constants of its code object, recursively, not its line numbers --
       so that a function whose source cannot be read (one made by
       ``exec``) is still named by its code, and a module edited on disk
       but not reloaded (the source new, the code that runs old) gets a
       version of its own, never the new code's; its default values and
       the constants it names enter by value;
    3. for a class, also the values of its plain attributes as they are in
       memory, by name (so a class whose source cannot be found, one
       defined in a notebook -- Python 3.11 finds no file for ``__main__``
       -- is still named); its methods are read as functions (their source
       comes from the notebook's cells).

    Library code, modules and objects other than functions and classes are
    named, not read: they are covered by the library's own version (which
    enters the configuration's key) or not at all. Numbers, strings and
    tuples of them that the code names as globals or closure variables enter
    by value; mutable data (lists, dicts, arrays) does not, since the
    experiment may mutate it. A walk stops after 256 objects.
    """
    for i, obj in enumerate(args):
        if not callable(obj):
            raise TypeError(f"args must be callables (functions, classes, methods ...), got "
                            f"{type(obj).__name__} at position {i}")
    text = "\n\x00".join(_code_parts(args))
    return "source-" + hashlib.sha256(text.encode("utf-8", "backslashreplace")).hexdigest()[:16]


def _code_parts(objects: Sequence[Any]) -> list[str]:
    """What :func:`code_version` reads, one text per object reached, in the walk's order."""
    parts: list[str] = []
    queue: deque = deque(objects)
    seen: list[Any] = []  # keeps every visited object alive, so ids stay unique
    ids: set[int] = set()
    while queue:
        obj = queue.popleft()
        if id(obj) in ids:
            continue
        ids.add(id(obj))
        seen.append(obj)
        if len(seen) > _MAX_CODE_OBJECTS:
            parts.append("(walk stopped)")
            break
        parts.append(_describe(obj, queue))
    return parts


def _describe(obj: Any, queue: deque) -> str:
    """What is read of one object of a :func:`code_version` walk; what it reaches is queued."""
    if isinstance(obj, functools.partial):
        queue.append(obj.func)
        for v in (*obj.args, *obj.keywords.values()):
            if _followable(v):
                queue.append(v)
        kw = sorted((k, _value_text(v)) for k, v in obj.keywords.items())
        return f"partial {[_value_text(a) for a in obj.args]} {kw}"
    if isinstance(obj, types.MethodType):
        queue.append(obj.__func__)
        owner = obj.__self__
        queue.append(owner if isinstance(owner, type) else type(owner))
        state = "" if isinstance(owner, type) else _instance_text(owner)
        return f"method {_name(obj.__func__)} of {state}"
    if isinstance(obj, (staticmethod, classmethod)):
        queue.append(obj.__func__)
        return "descriptor"
    if isinstance(obj, property):
        queue.extend(f for f in (obj.fget, obj.fset, obj.fdel) if f is not None)
        return "property"
    if not isinstance(obj, (types.FunctionType, type)):
        if callable(obj) and not isinstance(obj, types.BuiltinFunctionType) and \
                _is_user_code(type(obj)):
            queue.append(type(obj))  # a callable instance: its class
            return f"instance of {_name(type(obj))} {_instance_text(obj)}"
        return f"uses {_name(obj)}"
    if not _is_user_code(obj):
        return f"uses {_name(obj)}"
    if isinstance(obj, type):
        for base in obj.__mro__[1:]:
            if _is_user_code(base):
                queue.append(base)
        members = sorted(vars(obj).items())
        for _, v in members:
            if _followable(v):
                queue.append(v)  # the methods: their source, and what their code uses
        text = _source(obj)  # None for a class of a notebook (no file for __main__)
        attrs = [f"{k} = {_value_text(v)}" for k, v in members
                 if not (k.startswith("__") and k.endswith("__"))]  # as they are in memory
        return "\n".join([f"class {_name(obj)}", "(no source)" if text is None else text,
                          *attrs])
    constants = []
    for name, value in _references(obj):
        if _followable(value):
            queue.append(value)
        elif name is not None and _is_constant(value):
            constants.append(f"{name} = {_const_text(value)}")
    # the source, and the compiled code that runs: a module edited on disk but not
    # reloaded gives a version of its own, neither the old code's nor the new one's
    text = _source(obj)
    return "\n".join([f"function {_name(obj)}", "(no source)" if text is None else text,
                      _code_text(obj.__code__), *constants])


def _followable(value: Any) -> bool:
    return isinstance(value, (types.FunctionType, types.MethodType, type, functools.partial,
                              staticmethod, classmethod, property)) or (
        callable(value) and not isinstance(value, (types.ModuleType, types.BuiltinFunctionType))
        and _is_user_code(type(value)))


def _references(fn: types.FunctionType) -> Iterator[tuple[str | None, Any]]:
    """The globals and closure variables a function's code names, its defaults and return type."""
    code = fn.__code__
    g = fn.__globals__
    for name in dict.fromkeys(_code_names(code)):
        if name in g:
            yield name, g[name]
    for name, cell in zip(code.co_freevars, fn.__closure__ or (), strict=False):
        try:
            yield name, cell.cell_contents
        except ValueError:  # an empty cell
            continue
    for i, v in enumerate(fn.__defaults__ or ()):
        yield f"__defaults__[{i}]", v
    for k, v in sorted((fn.__kwdefaults__ or {}).items()):
        yield k, v
    ret = getattr(fn, "__annotations__", {}).get("return")
    if isinstance(ret, str):
        ret = g.get(ret)
    if isinstance(ret, type):
        yield None, ret


def _code_names(code: types.CodeType) -> list[str]:
    names = list(code.co_names)
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            names += _code_names(c)
    return names


def _code_text(code: types.CodeType) -> str:
    """A code object as text (bytecode, names, constants; not line numbers)."""
    consts = [_code_text(c) if isinstance(c, types.CodeType) else _const_text(c)
              for c in code.co_consts]
    return (f"code {code.co_name} {code.co_code.hex()} names={code.co_names} "
            f"vars={code.co_varnames} free={code.co_freevars} consts={consts}")


def _const_text(value: Any) -> str:
    if isinstance(value, (tuple, frozenset)):
        items = [_const_text(v) for v in value]
        return f"{type(value).__name__}({sorted(items) if isinstance(value, frozenset) else items})"
    return repr(value) if isinstance(value, _SCALARS) else f"<{_name(type(value))}>"


def _instance_text(obj: Any) -> str:
    """An instance's attributes that are constants (numbers, str ...), by name."""
    try:
        attrs = dict(vars(obj))
    except TypeError:  # no __dict__ (slots)
        attrs = {k: getattr(obj, k) for k in getattr(type(obj), "__slots__", ())
                 if isinstance(k, str) and hasattr(obj, k)}
    return str(sorted((k, _const_text(v)) for k, v in attrs.items() if _is_constant(v)))


def _is_constant(value: Any) -> bool:
    if isinstance(value, tuple):
        return all(_is_constant(v) for v in value)
    return isinstance(value, _SCALARS)


def _value_text(value: Any) -> str:
    """A value as text that names no memory address."""
    if isinstance(value, (types.FunctionType, type)):
        return _name(value)
    if isinstance(value, (staticmethod, classmethod)):
        return f"{type(value).__name__} {_name(value.__func__)}"
    if isinstance(value, property):
        return "property"
    return _const_text(value)


def _name(obj: Any) -> str:
    qual = getattr(obj, "__qualname__", None) or type(obj).__qualname__
    return f"{getattr(obj, '__module__', None) or type(obj).__module__}.{qual}"


def _source(obj: Any) -> str | None:
    try:
        return inspect.getsource(obj)
    except Exception:  # no file (exec, a notebook's class), a built-in: read the code instead
        return None


@functools.cache
def _library_prefixes() -> tuple[str, ...]:
    """Folders of the standard library and of installed packages (not user code)."""
    import site
    import sysconfig

    paths = {sysconfig.get_paths().get(k) for k in ("stdlib", "platstdlib", "purelib",
                                                      "platlib")}
    try:
        paths.update(site.getsitepackages())
    except AttributeError:  # pragma: no cover - an old virtualenv's site module
        pass
    paths.add(site.getusersitepackages())
    return tuple(sorted(os.path.realpath(p) + os.sep for p in paths if p))


def _is_user_code(obj: Any) -> bool:
    """Whether a function or class is user code: not the library's, Python's or a package's."""
    mod = getattr(obj, "__module__", None)
    if not isinstance(mod, str):
        return False
    top = mod.partition(".")[0]
    if top == "mentaltrack":
        return False
    file = getattr(sys.modules.get(mod), "__file__", None)
    if isinstance(file, str):
        return not os.path.realpath(file).startswith(_library_prefixes())
    # no file: a built-in module, or a notebook's __main__ / a module made at run time
    return top != "builtins" and top not in sys.stdlib_module_names
