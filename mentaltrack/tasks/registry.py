"""The tracker registry: how an experiment builds, trains and checks each tracker.

A :class:`TrackerSpec` says how to make one kind of tracker for one test trip
(``build``, given a :class:`BuildContext`), how to train it for a batch of runs
when it learns (``train``, given a :class:`TrainContext`, returning one
:class:`~mentaltrack.tasks.store.Trained` per run) and how to check a
configuration before any work (``check``). :func:`tracker_specs` gives the
library's own trackers; :func:`resolve_specs` adds a user's and checks the
configuration against them.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics import Abilities
from mentaltrack.sensors import Camera, Odometry
from mentaltrack.tasks.config import ExperimentConfig, instruments
from mentaltrack.tasks.store import PLAIN_DATA, ModelCodec, Trained
from mentaltrack.trackers.base import MentalTracker

__all__ = [
    "EXTRA_TRACKER_NAMES",
    "BuildContext",
    "TrainContext",
    "TrackerSpec",
    "tracker_specs",
    "resolve_specs",
    "LEARNED_PAIR",
]

#: Further trackers that can be named but are not run by default.
EXTRA_TRACKER_NAMES: tuple[str, ...] = ("servo", "ukf")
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
    """

    name: str
    build: Callable[[BuildContext], MentalTracker]
    train: Callable[[TrainContext], Sequence[Trained]] | None = None
    check: Callable[[ExperimentConfig], None] | None = None
    codec: ModelCodec | None = None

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
        the head keeps still relative to the body) and ``ukf`` (the
        dead-reckoning tracker on filterpy's UnscentedKalmanFilter).
    """
    return {
        "learned": TrackerSpec("learned", _learned_build, _learned_train, _learned_check,
                               LEARNED_PAIR),
        "ekf": TrackerSpec("ekf", _ekf_build),
        "mpc": TrackerSpec("mpc", _mpc_build),
        "servo": TrackerSpec("servo", _servo_build),
        "still": TrackerSpec("still", _still_build),
        "ukf": TrackerSpec("ukf", _ukf_build),
    }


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


def _learned_train(ctx: TrainContext) -> list[Trained]:
    """Distal-teacher training of one stage for a batch of runs (NumPy, vectorised).

    Online (``config.learning == "online"``) the networks learn in a
    :class:`~mentaltrack.learners.World` of the batch's runs; scripted, on
    experience generated for them beforehand.
    """
    cfg = ctx.config
    teacher, data = _learned_data(cfg, ctx.abilities, ctx.seeds)
    teacher.fit(data, init=None if ctx.init is None else list(ctx.init))
    res, ref = teacher.result_, teacher.reference_errors_
    out = []
    for i, pair in enumerate(teacher.pairs_):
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
        out.append(Trained(pair, info))
    return out


def _still_build(ctx: BuildContext) -> MentalTracker:
    from mentaltrack.trackers.still import StillTracker

    return StillTracker(ctx.abilities, **ctx.options)


def _learned_build(ctx: BuildContext) -> MentalTracker:
    from mentaltrack.trackers.learned import LearnedTracker

    return LearnedTracker(ctx.model, abilities=ctx.abilities, params=ctx.config.robot,
                          **ctx.options)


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
        if available[name].check is not None:
            available[name].check(config)
    return available
