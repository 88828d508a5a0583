"""The three-cups experiment end to end: training, test trips, scoring, resumable records.

One :class:`ExperimentConfig` holds everything that decides a result: the
scene, the robot, noise, the number of runs and the seed, the trackers and
stages, the training hyperparameters, and the *variant switches* of the
beyond-the-paper experiments (who produces the locomotion, vision during the
move, a distinctive landmark cup, the curriculum). :func:`run_experiment`
carries it out:

1. every tracker that learns (the Jordan--Rumelhart ``learned`` tracker) is
   trained, per run and per stage, following the curriculum, batched over runs
   (the learners guarantee that a batch gives each run exactly the weights it
   gets alone);
2. every (tracker, stage, run) is one independent *test trip* round the
   circle of locations without vision (:func:`mental_tracking_trip`), run as a
   joblib job -- on the local cores by default, on a cluster with joblib's
   Dask or Ray backend;
3. the choices are scored (:mod:`mentaltrack.tasks.scoring`).

Each finished (tracker, stage, run) is written atomically to
``DIR/runs/<config key>/<tracker>-stage<k>-run<r>.json`` as soon as it is done;
a rerun loads those and computes only what is missing, and gives the same
result bit for bit. :func:`reproduce` adds the paper's outputs:
``summary.json``, ``choices.csv`` and the figures.

Randomness: every job draws from its own stream, ``SeedSequence(seed,
spawn_key=(tracker code, purpose, stage, run))``, so a run's result does not
depend on which other runs exist, nor on the order in which they are run.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import tempfile
import time
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mentaltrack.dynamics import Abilities, RobotParams, stage
from mentaltrack.dynamics._validation import (
    check_int,
    check_interval,
    check_nonnegative,
)
from mentaltrack.sensors import Camera, Odometry
from mentaltrack.tasks.protocol import mental_tracking_trip
from mentaltrack.tasks.scene import CUP_LABELS, ThreeCupsScene
from mentaltrack.tasks.scoring import choose, summarise_choices
from mentaltrack.trackers.base import MentalTracker

__all__ = [
    "TRACKER_NAMES",
    "QUICK_TRAINING",
    "LOCOMOTION_MODES",
    "CURRICULA",
    "ExperimentConfig",
    "TrackerSpec",
    "BuildContext",
    "TrainContext",
    "Trained",
    "RunRecord",
    "ExperimentResult",
    "tracker_specs",
    "stage_abilities",
    "run_seed",
    "evaluate_run",
    "run_experiment",
    "write_outputs",
    "reproduce",
    "check_output_dir",
    "atomic_write",
]

#: Trackers the library provides, in their default order.
TRACKER_NAMES: tuple[str, ...] = ("learned", "ekf", "mpc")
#: Further trackers that can be named but are not run by default.
EXTRA_TRACKER_NAMES: tuple[str, ...] = ("servo",)
#: Values of :attr:`ExperimentConfig.locomotion`.
LOCOMOTION_MODES: tuple[str, ...] = ("paper", "active", "passive")
#: Values of :attr:`ExperimentConfig.curriculum`.
CURRICULA: tuple[str, ...] = ("staged", "independent", "all_at_once")

#: The training budget of :meth:`ExperimentConfig.quick` (the CI smoke run).
QUICK_TRAINING: dict = {
    "teacher": {"forward_stop": {"max_steps": 3000}, "inverse_stop": {"max_steps": 1500}},
    "experience": {"n_episodes": 4, "n_steps": 800},
}

#: Version of the on-disk run records; part of the config key.
RECORD_FORMAT = 1
_EVAL, _TRAIN = 0, 1
#: Smallest measurement noise given to a filter (a filter needs R > 0), rad or m.
_NOISE_FLOOR = 1e-6
_UMASK = os.umask(0)
os.umask(_UMASK)


# ===================================================================== config
def _json_ready(value: Any, name: str) -> Any:
    """A deep copy of ``value`` made of dict/list/str/int/float/bool/None only."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isnan(v):
            raise ValueError(f"{name} must not hold NaN")
        return v
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{name} must have str keys, got {k!r}")
            out[k] = _json_ready(v, f"{name}[{k!r}]")
        return out
    if isinstance(value, (list, tuple)):
        return [_json_ready(v, f"{name}[{i}]") for i, v in enumerate(value)]
    raise TypeError(
        f"{name} must hold only JSON values (dict, list, str, number, bool, None), got "
        f"{type(value).__name__} {value!r}"
    )


def _encode(value: Any) -> Any:
    """JSON encoding with non-finite floats as the strings 'inf' / '-inf'."""
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if isinstance(value, dict):
        return {k: _encode(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_encode(v) for v in value]
    return value


def _dataclass_dict(obj: Any) -> dict:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


@dataclass(frozen=True)
class ExperimentConfig:
    """Everything that decides the result of a three-cups experiment.

    Parameters
    ----------
    runs : int
        Number of independent runs (seeds) per tracker and stage (>= 1).
    seed : int
        Root seed (>= 0); every job's stream is derived from it.
    trackers : tuple of str
        Trackers to run (names from :data:`TRACKER_NAMES` or given to
        :func:`run_experiment` as ``specs``).
    stages : tuple of int
        Developmental stages to test, from (1, 2, 3).
    scene : ThreeCupsScene
        Cups and test locations.
    robot : RobotParams
        Robot parameters (``dt``, rate and joint limits).
    steps_per_location : int
        Control steps between consecutive test locations (>= 1).
    field_of_view : float
        Horizontal field of view of the camera, rad, in (0, 2 pi).
    bearing_noise : float
        Camera bearing (and elevation) noise, standard deviation, rad.
    range_noise : float
        Camera range noise, standard deviation, m.
    speed_noise, turn_noise : float
        Actuation noise of the base (:class:`Odometry`), m/s and rad/s.
    body_share : float
        Synergy share of the turret in stages 2-3, in [0, 1].
    locomotion : str
        Who produces the locomotion: ``"paper"`` (the stage decides: external
        in stages 1-2, self-produced in stage 3), ``"active"`` (always the
        robot: an efference copy exists) or ``"passive"`` (always an external
        agent). Applies to training and test alike.
    vision_during_move : bool
        Whether the camera stays on during the test trip (visual tracking);
        the paper's test is without.
    landmark : int or None
        Index of a distinctive cup whose identity the camera recognises, or
        ``None`` (all cups identical, the paper). See
        :func:`mentaltrack.tasks.scoring.choose`.
    curriculum : str
        How learning trackers are trained across stages: ``"staged"`` (stage
        ``k`` starts from stage ``k-1``'s weights, the paper's development),
        ``"independent"`` (each stage from scratch in its own abilities) or
        ``"all_at_once"`` (one training from scratch with every ability, that
        of stage 3, tested in every stage).
    training : dict
        Hyperparameters of the learning trackers' training (JSON values),
        passed to their trainer; empty means the trainer's defaults.
    tracker_options : dict
        Per-tracker options, ``{name: {option: value}}`` (JSON values), passed
        to that tracker's builder.

    Notes
    -----
    :meth:`key` is a stable hash of the fields that change a run's result (all
    but ``runs``, ``trackers`` and ``stages``, which only select runs), so
    records of different configurations never mix on disk while a larger
    sweep reuses the runs of a smaller one.
    """

    runs: int = 10
    seed: int = 0
    trackers: tuple[str, ...] = TRACKER_NAMES
    stages: tuple[int, ...] = (1, 2, 3)
    scene: ThreeCupsScene = field(default_factory=ThreeCupsScene)
    robot: RobotParams = field(default_factory=RobotParams)
    steps_per_location: int = 15
    field_of_view: float = math.radians(48.8)
    bearing_noise: float = math.radians(0.2)
    range_noise: float = 0.01
    speed_noise: float = 0.005
    turn_noise: float = 0.005
    body_share: float = 0.5
    locomotion: str = "paper"
    vision_during_move: bool = False
    landmark: int | None = None
    curriculum: str = "staged"
    training: dict = field(default_factory=dict)
    tracker_options: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_int("runs", self.runs, minimum=1)
        check_int("seed", self.seed, minimum=0)
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        set_("runs", int(self.runs))
        set_("seed", int(self.seed))
        if isinstance(self.trackers, str) or not isinstance(self.trackers, Sequence):
            raise TypeError(f"trackers must be a sequence of names, got {self.trackers!r}")
        names = tuple(self.trackers)
        if not names or not all(isinstance(n, str) and n for n in names):
            raise ValueError(f"trackers must be non-empty names, got {self.trackers!r}")
        if len(set(names)) != len(names):
            raise ValueError(f"trackers must not repeat a name, got {self.trackers!r}")
        for n in names:
            if not n.replace("_", "").isalnum():
                raise ValueError(f"trackers must be names of letters, digits and '_', got {n!r}")
        set_("trackers", names)
        if isinstance(self.stages, (str, bytes)) or not isinstance(self.stages, Sequence):
            raise TypeError(f"stages must be a sequence of 1, 2, 3, got {self.stages!r}")
        stages = tuple(check_int("stages", s) for s in self.stages)
        if not stages or len(set(stages)) != len(stages) or not set(stages) <= {1, 2, 3}:
            raise ValueError(f"stages must be distinct values from (1, 2, 3), got {self.stages!r}")
        set_("stages", tuple(sorted(stages)))
        if not isinstance(self.scene, ThreeCupsScene):
            raise TypeError(f"scene must be a ThreeCupsScene, got {type(self.scene).__name__}")
        if not isinstance(self.robot, RobotParams):
            raise TypeError(f"robot must be a RobotParams, got {type(self.robot).__name__}")
        check_int("steps_per_location", self.steps_per_location, minimum=1)
        set_("steps_per_location", int(self.steps_per_location))
        # the trip round the circle must be within the base's speed limits
        self.scene.circle_locomotion(self.steps_per_location, self.robot.dt, self.robot)
        set_("field_of_view", check_interval("field_of_view", self.field_of_view, 0.0, 2 * math.pi))
        for name in ("bearing_noise", "range_noise", "speed_noise", "turn_noise"):
            set_(name, check_nonnegative(name, getattr(self, name)))
        set_("body_share", check_interval("body_share", self.body_share, 0, 1, closed=(True, True)))
        if self.locomotion not in LOCOMOTION_MODES:
            raise ValueError(
                f"locomotion must be one of {LOCOMOTION_MODES}, got {self.locomotion!r}"
            )
        if not isinstance(self.vision_during_move, (bool, np.bool_)):
            raise TypeError(f"vision_during_move must be a bool, got {self.vision_during_move!r}")
        set_("vision_during_move", bool(self.vision_during_move))
        if self.landmark is not None:
            lm = check_int("landmark", self.landmark)
            if not 0 <= lm < 3:
                raise ValueError(f"landmark must be None or a cup index 0, 1, 2, got {lm}")
            set_("landmark", lm)
        if self.curriculum not in CURRICULA:
            raise ValueError(f"curriculum must be one of {CURRICULA}, got {self.curriculum!r}")
        if not isinstance(self.training, Mapping):
            raise TypeError(f"training must be a dict, got {type(self.training).__name__}")
        set_("training", _json_ready(self.training, "training"))
        if not isinstance(self.tracker_options, Mapping):
            raise TypeError(
                f"tracker_options must be a dict, got {type(self.tracker_options).__name__}"
            )
        opts = _json_ready(self.tracker_options, "tracker_options")
        for k, v in opts.items():
            if not isinstance(v, dict):
                raise TypeError(f"tracker_options[{k!r}] must be a dict, got {v!r}")
        set_("tracker_options", opts)

    # ---------------------------------------------------------------- forms
    def replace(self, **changes: Any) -> ExperimentConfig:
        """A copy with some fields changed (validated again).

        Parameters
        ----------
        **changes
            New values of fields of :class:`ExperimentConfig`.

        Returns
        -------
        ExperimentConfig
        """
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise TypeError(f"ExperimentConfig has no field(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)

    @classmethod
    def quick(cls, **changes: Any) -> ExperimentConfig:
        """The CI smoke configuration: 2 runs, shorter trips, a small training budget.

        Trips take 10 steps between locations (the fewest within the default
        speed limit ``v_max``) instead of 15, and the learned tracker trains
        on :data:`QUICK_TRAINING` (a fraction of the paper's budget: it runs,
        it does not reproduce the paper).

        Parameters
        ----------
        **changes
            Fields to set on top of the quick defaults.

        Returns
        -------
        ExperimentConfig
        """
        base: dict[str, Any] = dict(runs=2, steps_per_location=10, training=QUICK_TRAINING)
        base.update(changes)
        return cls(**base)

    def to_dict(self) -> dict:
        """JSON-ready description (infinite floats as ``"inf"``/``"-inf"``).

        Returns
        -------
        dict
            Every field; ``scene`` and ``robot`` as dicts of their fields.
        """
        d = _dataclass_dict(self)
        d["trackers"] = list(self.trackers)
        d["stages"] = list(self.stages)
        d["scene"] = _dataclass_dict(self.scene)
        d["robot"] = _dataclass_dict(self.robot)
        return _encode(_json_ready(_encode(d), "config"))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ExperimentConfig:
        """Rebuild a configuration from :meth:`to_dict`'s output.

        Parameters
        ----------
        data : dict
            As written by :meth:`to_dict` (e.g. the ``config`` of ``summary.json``).

        Returns
        -------
        ExperimentConfig
        """
        if not isinstance(data, Mapping):
            raise TypeError(f"data must be a dict, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"data has unknown field(s) {sorted(unknown)}")
        d = dict(data)
        if "scene" in d:
            d["scene"] = ThreeCupsScene(**d["scene"])
        if "robot" in d:
            robot = dict(d["robot"])
            for k, v in robot.items():
                if isinstance(v, list):
                    robot[k] = tuple(float(x) for x in v)
            d["robot"] = RobotParams(**robot)
        for k in ("trackers", "stages"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)

    def key(self) -> str:
        """Stable 16-hex-digit hash naming this configuration's run records.

        Returns
        -------
        str
            SHA-256 (truncated) of the canonical JSON of every field except
            ``runs``, ``trackers`` and ``stages``, with the library version and
            the record format.
        """
        return self._hash(("runs", "trackers", "stages"))

    def training_key(self) -> str:
        """Stable hash naming the trained models of this configuration.

        Returns
        -------
        str
            As :meth:`key`, leaving out also the fields that only concern the
            test trip (``steps_per_location``, ``vision_during_move``,
            ``landmark``): variants that differ only there share their
            training.
        """
        return self._hash(("runs", "trackers", "stages", "steps_per_location",
                           "vision_during_move", "landmark"))

    def _hash(self, leave_out: tuple[str, ...]) -> str:
        from mentaltrack import __version__

        d = self.to_dict()
        for k in leave_out:
            d.pop(k)
        d["_format"] = RECORD_FORMAT
        d["_version"] = __version__
        text = json.dumps(d, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def stage_abilities(config: ExperimentConfig, number: int) -> Abilities:
    """The abilities of a stage under the configuration's locomotion switch.

    Parameters
    ----------
    config : ExperimentConfig
        Supplies ``body_share`` and ``locomotion``.
    number : int
        Stage 1, 2 or 3.

    Returns
    -------
    Abilities
        :func:`mentaltrack.dynamics.stage` with ``self_locomotion`` forced on
        (``"active"``) or off (``"passive"``) unless ``locomotion == "paper"``.
    """
    if not isinstance(config, ExperimentConfig):
        raise TypeError(f"config must be an ExperimentConfig, got {type(config).__name__}")
    a = stage(number, body_share=config.body_share)
    if config.locomotion == "paper":
        return a
    return Abilities(a.body_rotation, config.locomotion == "active", a.body_share, a.name)


def _code(name: str) -> int:
    return zlib.crc32(name.encode("utf-8"))


def run_seed(
    config: ExperimentConfig, tracker: str, stage: int, run: int, *, purpose: str = "test"
) -> np.random.SeedSequence:
    """The independent random stream of one job.

    Parameters
    ----------
    config : ExperimentConfig
        Supplies the root ``seed``.
    tracker : str
        Tracker name.
    stage : int
        Stage number (0 for a training that serves every stage).
    run : int
        Run index (>= 0).
    purpose : {"test", "train"}
        The test trip or the training of that (tracker, stage, run).

    Returns
    -------
    numpy.random.SeedSequence
        ``SeedSequence(seed, spawn_key=(crc32(tracker), purpose, stage, run))``.
    """
    if not isinstance(config, ExperimentConfig):
        raise TypeError(f"config must be an ExperimentConfig, got {type(config).__name__}")
    if not isinstance(tracker, str):
        raise TypeError(f"tracker must be a str, got {tracker!r}")
    s = check_int("stage", stage, minimum=0)
    r = check_int("run", run, minimum=0)
    if purpose not in ("test", "train"):
        raise ValueError(f"purpose must be 'test' or 'train', got {purpose!r}")
    p = _EVAL if purpose == "test" else _TRAIN
    return np.random.SeedSequence(config.seed, spawn_key=(_code(tracker), p, s, r))


# ===================================================================== specs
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
    """

    config: ExperimentConfig
    abilities: Abilities
    stage: int
    run: int
    camera: Camera
    odometry: Odometry
    model: Any
    options: dict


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
class Trained:
    """One run's outcome of training one stage.

    Attributes
    ----------
    model : object
        The trained model (picklable), given to the builder as ``model``.
    info : dict
        JSON-ready training facts; ``"steps"`` (int, the training steps taken
        in this stage) is used for steps to criterion.
    """

    model: Any
    info: dict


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
    """

    name: str
    build: Callable[[BuildContext], MentalTracker]
    train: Callable[[TrainContext], Sequence[Trained]] | None = None
    check: Callable[[ExperimentConfig], None] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"name must be a non-empty str, got {self.name!r}")
        if not callable(self.build):
            raise TypeError(f"build must be callable, got {self.build!r}")
        if self.train is not None and not callable(self.train):
            raise TypeError(f"train must be callable or None, got {self.train!r}")
        if self.check is not None and not callable(self.check):
            raise TypeError(f"check must be callable or None, got {self.check!r}")


def tracker_specs() -> dict[str, TrackerSpec]:
    """The library's trackers as :class:`TrackerSpec` (imports nothing heavy).

    Returns
    -------
    dict of str to TrackerSpec
        ``learned``, ``ekf``, ``mpc`` and ``servo``.
    """
    return {
        "learned": TrackerSpec("learned", _learned_build, _learned_train, _learned_check),
        "ekf": TrackerSpec("ekf", _ekf_build),
        "mpc": TrackerSpec("mpc", _mpc_build),
        "servo": TrackerSpec("servo", _servo_build),
    }


_TRAINING_KEYS = ("teacher", "experience")


def _learned_setup(training: Mapping[str, Any]) -> tuple[Any, Any]:
    """``config.training`` as a DistalTeacher and an ExperienceConfig (validated)."""
    from mentaltrack.learners import DistalTeacher, ExperienceConfig, StopRule

    unknown = sorted(set(training) - set(_TRAINING_KEYS))
    if unknown:
        raise ValueError(
            f"training must have only the keys {_TRAINING_KEYS} for the learned tracker, "
            f"got {unknown}"
        )
    teacher = dict(training.get("teacher", {}))
    for k in ("forward_stop", "inverse_stop"):
        if isinstance(teacher.get(k), dict):
            teacher[k] = StopRule(**teacher[k])
    if "betas" in teacher:
        teacher["betas"] = tuple(teacher["betas"])
    teacher.setdefault("progress", False)
    experience = dict(training.get("experience", {}))
    if "radius_range" in experience:
        experience["radius_range"] = tuple(experience["radius_range"])
    try:
        return DistalTeacher(**teacher), ExperienceConfig(**experience)
    except TypeError as exc:
        raise TypeError(f"training has a bad entry: {exc}") from None


def _learned_check(config: ExperimentConfig) -> None:
    _learned_setup(config.training)


def _learned_train(ctx: TrainContext) -> list[Trained]:
    """Distal-teacher training of one stage for a batch of runs (NumPy, vectorised)."""
    from mentaltrack.learners import generate_experience

    cfg = ctx.config
    teacher, exp_config = _learned_setup(cfg.training)
    camera, odometry = _test_instruments(cfg)
    model = cfg.scene.robot_model(cfg.robot)
    exp = generate_experience(model, ctx.abilities, list(ctx.seeds), exp_config,
                              camera=camera, odometry=odometry)
    teacher.fit(exp, init=None if ctx.init is None else list(ctx.init))
    res = teacher.result_
    out = []
    for i, pair in enumerate(teacher.pairs_):
        fwd, inv = int(res.forward.steps[i]), int(res.inverse.steps[i])
        out.append(Trained(pair, {
            "steps": fwd + inv,
            "forward_steps": fwd,
            "inverse_steps": inv,
            "forward_converged": bool(res.forward.converged[i]),
            "inverse_converged": bool(res.inverse.converged[i]),
            "forward_error": float(res.forward.final_error[i]),
            "inverse_error": float(res.inverse.final_error[i]),
            "stage": ctx.stage,
        }))
    return out


def _learned_build(ctx: BuildContext) -> MentalTracker:
    from mentaltrack.trackers.learned import LearnedTracker

    return LearnedTracker(ctx.model, abilities=ctx.abilities, params=ctx.config.robot,
                          **ctx.options)


def _ekf_build(ctx: BuildContext) -> MentalTracker:
    from mentaltrack.trackers.ekf import EKFTracker

    cfg = ctx.config
    kwargs: dict[str, Any] = dict(
        params=cfg.robot,
        odometry=ctx.odometry,
        bearing_noise=max(cfg.bearing_noise, _NOISE_FLOOR),
        range_noise=max(cfg.range_noise, _NOISE_FLOOR),
    )
    kwargs.update(ctx.options)
    return EKFTracker(ctx.abilities, **kwargs)


def _mpc_build(ctx: BuildContext) -> MentalTracker:
    from mentaltrack.controllers.mpc import GazeMPC
    from mentaltrack.trackers.mpc import MPCTracker

    options = dict(ctx.options)
    tracker_kw = {k: options.pop(k) for k in ("use_observations",) if k in options}
    model = ctx.config.scene.robot_model(ctx.config.robot)
    return MPCTracker(GazeMPC(model, **options), ctx.abilities, **tracker_kw)


def _servo_build(ctx: BuildContext) -> MentalTracker:
    from mentaltrack.trackers.servo import ServoTracker

    return ServoTracker(ctx.abilities, params=ctx.config.robot, **ctx.options)


# =================================================================== records
@dataclass(frozen=True)
class RunRecord:
    """The result of one test trip: one (tracker, stage, run).

    Attributes
    ----------
    tracker : str
        Tracker name.
    stage : int
        Stage number.
    run : int
        Run index.
    chosen : numpy.ndarray of int, shape (n_locations,)
        Cup chosen at each location.
    view : numpy.ndarray, shape (n_locations, 3)
        True bearing of every cup in the real field of view at each
        location, rad, positive to the right (figures 6 and 7).
    belief : numpy.ndarray, shape (n_locations, 3)
        The tracker's believed bearings at each location, rad.
    visible : numpy.ndarray of bool, shape (n_locations, 3)
        Whether each cup is in view and not hidden at each location.
    failed_steps : int
        Steps at which the tracker fell back to a safe command (``ok`` false).
    training : dict or None
        Training facts of a learning tracker: ``{"stage": info, "chain":
        [info, ...]}`` (the stages trained to get this model, in order).
    """

    tracker: str
    stage: int
    run: int
    chosen: np.ndarray
    view: np.ndarray
    belief: np.ndarray
    visible: np.ndarray
    failed_steps: int
    training: dict | None = None

    @property
    def filename(self) -> str:
        """``<tracker>-stage<k>-run<r>.json``."""
        return _record_name(self.tracker, self.stage, self.run)

    def to_json(self) -> str:
        """The record as JSON text (floats written exactly, by ``repr``).

        Returns
        -------
        str
        """
        d = {
            "format": RECORD_FORMAT,
            "tracker": self.tracker,
            "stage": self.stage,
            "run": self.run,
            "chosen": self.chosen.tolist(),
            "view": self.view.tolist(),
            "belief": self.belief.tolist(),
            "visible": self.visible.tolist(),
            "failed_steps": self.failed_steps,
            "training": self.training,
        }
        return json.dumps(d, sort_keys=True) + "\n"

    @classmethod
    def from_json(cls, text: str) -> RunRecord:
        """Read a record written by :meth:`to_json`.

        Parameters
        ----------
        text : str
            The JSON text.

        Returns
        -------
        RunRecord
        """
        d = json.loads(text)
        if d.get("format") != RECORD_FORMAT:
            raise ValueError(f"record format must be {RECORD_FORMAT}, got {d.get('format')!r}")
        return cls(
            tracker=str(d["tracker"]),
            stage=int(d["stage"]),
            run=int(d["run"]),
            chosen=np.asarray(d["chosen"], dtype=np.int64),
            view=np.asarray(d["view"], dtype=float),
            belief=np.asarray(d["belief"], dtype=float),
            visible=np.asarray(d["visible"], dtype=bool),
            failed_steps=int(d["failed_steps"]),
            training=d["training"],
        )


def _record_name(tracker: str, stage_: int, run: int) -> str:
    return f"{tracker}-stage{stage_}-run{run}.json"


# ================================================================= file I/O
def atomic_write(path: str | os.PathLike, data: str | bytes) -> None:
    """Write a file atomically: a temporary file in the same folder, then ``os.replace``.

    Parameters
    ----------
    path : str or path-like
        Destination; its folder must exist.
    data : str or bytes
        Content (``str`` is written as UTF-8).
    """
    path = Path(path)
    if not isinstance(data, (str, bytes, bytearray, memoryview)):
        raise TypeError(f"data must be str or bytes, got {type(data).__name__}")
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual permissions
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def check_output_dir(out: str | os.PathLike, *, create: bool = True) -> Path:
    """Make sure ``out`` is (or can be made) a writable folder, leaving nothing behind on failure.

    Parameters
    ----------
    out : str or path-like
        Output folder.
    create : bool
        Create the folder (and missing parents) if it does not exist. With
        ``False`` nothing is created: the nearest existing parent is checked
        to be a writable folder instead.

    Returns
    -------
    pathlib.Path
        The folder.

    Raises
    ------
    ValueError
        When ``out`` is a file, or the folder cannot be created or written.
    """
    if not isinstance(out, (str, os.PathLike)):
        raise TypeError(f"out must be a path, got {type(out).__name__} {out!r}")
    if not isinstance(create, (bool, np.bool_)):
        raise TypeError(f"create must be a bool, got {create!r}")
    path = Path(out)
    if not str(out):
        raise ValueError("out must be a folder, got ''")
    if path.exists() and not path.is_dir():
        raise ValueError(f"out must be a folder, got {str(path)!r}, which is a file")
    created: list[Path] = []
    try:
        missing = []
        p = path.absolute()
        while not p.exists():
            missing.append(p)
            p = p.parent
        if not p.is_dir():
            raise NotADirectoryError(20, f"{str(p)!r} is not a folder")
        if create:
            for p in reversed(missing):
                p.mkdir()
                created.append(p)
            fd, probe = tempfile.mkstemp(prefix=".probe.", dir=path)
            os.close(fd)
            os.unlink(probe)
        else:
            os.rmdir(tempfile.mkdtemp(prefix=".probe.", dir=p))
    except OSError as exc:
        for p in reversed(created):
            try:
                p.rmdir()
            except OSError:
                pass
        raise ValueError(
            f"out must be a writable folder, got {str(path)!r} ({exc.strerror or exc})"
        ) from None
    return path


def _load_records(folder: Path, wanted: Iterable[tuple[str, int, int]]) -> dict:
    found = {}
    for key in wanted:
        p = folder / _record_name(*key)
        try:
            text = p.read_text(encoding="utf-8")
        except FileNotFoundError:
            continue
        try:
            rec = RunRecord.from_json(text)
        except (ValueError, KeyError, TypeError):
            continue  # a damaged record is recomputed
        if (rec.tracker, rec.stage, rec.run) == key:
            found[key] = rec
    return found


# =============================================================== running
def _test_instruments(config: ExperimentConfig) -> tuple[Camera, Odometry]:
    camera = Camera(
        config.scene.robot_model(config.robot),
        config.scene.cup_radius,
        field_of_view=config.field_of_view,
        bearing_noise=config.bearing_noise,
        range_noise=config.range_noise,
        elevation_noise=config.bearing_noise,
    )
    return camera, Odometry(config.speed_noise, config.turn_noise)


def evaluate_run(
    config: ExperimentConfig,
    spec: TrackerSpec,
    stage: int,
    run: int,
    model: Any = None,
    training: dict | None = None,
) -> RunRecord:
    """One test trip of one tracker at one stage, scored.

    Parameters
    ----------
    config : ExperimentConfig
        The experiment.
    spec : TrackerSpec
        The tracker to build.
    stage : int
        Stage number (1, 2 or 3).
    run : int
        Run index; with ``config.seed`` it names the trip's random stream.
    model : object, optional
        The trained model for a learning tracker.
    training : dict, optional
        Training facts to keep in the record.

    Returns
    -------
    RunRecord
        Deterministic: the same arguments give the same record bit for bit.
    """
    if not isinstance(config, ExperimentConfig):
        raise TypeError(f"config must be an ExperimentConfig, got {type(config).__name__}")
    if not isinstance(spec, TrackerSpec):
        raise TypeError(f"spec must be a TrackerSpec, got {type(spec).__name__}")
    k = check_int("stage", stage)
    if k not in (1, 2, 3):
        raise ValueError(f"stage must be 1, 2 or 3, got {k}")
    r = check_int("run", run, minimum=0)
    abilities = stage_abilities(config, k)
    camera, odometry = _test_instruments(config)
    ctx = BuildContext(
        config, abilities, k, r, camera, odometry, model,
        dict(config.tracker_options.get(spec.name, {})),
    )
    tracker = spec.build(ctx)
    if not isinstance(tracker, MentalTracker):
        raise TypeError(f"the {spec.name!r} builder must return a MentalTracker, got {tracker!r}")
    if tracker.abilities.self_locomotion != abilities.self_locomotion or (
        tracker.abilities.body_rotation != abilities.body_rotation
    ):
        raise ValueError(
            f"the {spec.name!r} builder must return a tracker with abilities {abilities}, got "
            f"{tracker.abilities}"
        )
    rng = np.random.default_rng(run_seed(config, spec.name, k, r))
    scene = config.scene
    trip = mental_tracking_trip(
        tracker,
        scene,
        rng,
        params=config.robot,
        camera=camera,
        odometry=odometry,
        steps_per_location=config.steps_per_location,
        vision=config.vision_during_move,
    )
    at = trip.location_steps
    belief = np.asarray(trip.beliefs[at], dtype=float)
    visible = camera.visible(trip.states[at])
    if not (np.isfinite(trip.view).all() and np.isfinite(belief).all()):
        raise FloatingPointError(
            f"tracker {spec.name!r} produced non-finite bearings at stage {k}, run {r}"
        )
    lm = config.landmark
    chosen = choose(
        trip.view,
        belief,
        target=scene.target,
        landmark=lm,
        landmark_visible=None if lm is None else visible[:, lm],
    )
    return RunRecord(
        tracker=spec.name,
        stage=k,
        run=r,
        chosen=chosen.astype(np.int64),
        view=np.asarray(trip.view, dtype=float),
        belief=belief,
        visible=visible,
        failed_steps=int((~trip.ok).sum()),
        training=training,
    )


def _trained_stages(config: ExperimentConfig, k: int) -> list[int]:
    """The trainings (by stage trained; 0 = all at once) behind the model tested at stage ``k``."""
    if config.curriculum == "all_at_once":
        return [0]
    if config.curriculum == "independent":
        return [k]
    return list(range(1, k + 1))


def _train_chain(
    config: ExperimentConfig,
    spec: TrackerSpec,
    want: tuple[tuple[int, int], ...],
    cached: Mapping[tuple[int, int], Trained],
) -> tuple[dict, dict]:
    """Train what ``want`` needs and ``cached`` lacks.

    Returns ``(models, new)``: ``models[(k, r)] = (model, training dict)`` for
    every wanted (stage tested, run), and ``new[(s, r)]`` the trainings made
    here (``s`` the stage trained, 0 for all at once).
    """
    opts = dict(config.tracker_options.get(spec.name, {}))
    if spec.train is None:
        raise TypeError(f"tracker {spec.name!r} does not learn (its spec has no train)")
    have: dict[tuple[int, int], Trained] = dict(cached)
    new: dict[tuple[int, int], Trained] = {}
    needed = sorted({(s, r) for k, r in want for s in _trained_stages(config, k)})
    for s in sorted({s for s, _ in needed}):
        runs = tuple(r for s2, r in needed if s2 == s and (s, r) not in have)
        if not runs:
            continue
        abilities = stage_abilities(config, 3 if s == 0 else s)
        init = None
        if config.curriculum == "staged" and s > 1:
            init = tuple(have[(s - 1, r)].model for r in runs)
        seeds = tuple(run_seed(config, spec.name, s, r, purpose="train") for r in runs)
        ctx = TrainContext(config, abilities, s, runs, seeds, init, opts)
        out = list(spec.train(ctx))
        if len(out) != len(runs) or not all(isinstance(t, Trained) for t in out):
            raise TypeError(
                f"the {spec.name!r} trainer must return one Trained per run ({len(runs)}), got "
                f"{str(out)[:200]}"
            )
        for r, t in zip(runs, out, strict=True):
            t = Trained(t.model, _json_ready(dict(t.info), "Trained.info"))
            have[(s, r)] = new[(s, r)] = t
    models = {}
    for k, r in want:
        chain = [have[(s, r)] for s in _trained_stages(config, k)]
        models[(k, r)] = (chain[-1].model, {"stage": chain[-1].info,
                                            "chain": [t.info for t in chain]})
    return models, new


def _train_and_test(
    config: ExperimentConfig,
    spec: TrackerSpec,
    want: tuple[tuple[int, int], ...],
    cached: Mapping[tuple[int, int], Trained],
) -> tuple[list[RunRecord], dict]:
    """Train a batch of runs and test the (stage, run) pairs in ``want``."""
    models, new = _train_chain(config, spec, want, cached)
    recs = [evaluate_run(config, spec, k, r, *models[(k, r)]) for k, r in want]
    return {"tracker": spec.name, "records": recs, "trained": new}


def _model_name(tracker: str, trained_stage: int, run: int) -> str:
    return f"{tracker}-model-stage{trained_stage}-run{run}.pkl"


def _load_models(folder: Path | None, tracker: str, keys: Iterable[tuple[int, int]]) -> dict:
    import pickle

    found = {}
    if folder is None:
        return found
    for s, r in keys:
        try:
            obj = pickle.loads((folder / _model_name(tracker, s, r)).read_bytes())
        except FileNotFoundError:
            continue
        except Exception:  # a damaged cache entry is trained again
            continue
        if isinstance(obj, Trained):
            found[(s, r)] = obj
    return found


#: Fewest runs worth a training batch of their own: a vectorised batch costs
#: little more than one run, so small sweeps train in one batch.
_MIN_BATCH = 4


def _chunks(items: Sequence, n: int) -> list[tuple]:
    n = max(1, min(n, len(items) // _MIN_BATCH))
    return [tuple(items[i::n]) for i in range(n)]


@dataclass(frozen=True)
class ExperimentResult:
    """The outcome of :func:`run_experiment`.

    Attributes
    ----------
    config : ExperimentConfig
        The experiment.
    records : tuple of RunRecord
        Every (tracker, stage, run), ordered by tracker (as in the config),
        stage and run.
    summaries : dict
        ``{tracker: {stage: StageSummary}}``.
    computed : tuple of tuple
        The ``(tracker, stage, run)`` computed by this call (the others were
        loaded from disk).
    seconds : float
        Wall time of the call, s.
    """

    config: ExperimentConfig
    records: tuple[RunRecord, ...]
    summaries: dict
    computed: tuple[tuple[str, int, int], ...]
    seconds: float

    def record(self, tracker: str, stage: int, run: int) -> RunRecord:
        """The record of one (tracker, stage, run).

        Parameters
        ----------
        tracker : str
            Tracker name.
        stage : int
            Stage number.
        run : int
            Run index.

        Returns
        -------
        RunRecord
        """
        for rec in self.records:
            if (rec.tracker, rec.stage, rec.run) == (tracker, stage, run):
                return rec
        raise KeyError(f"no record for tracker={tracker!r}, stage={stage!r}, run={run!r}")

    def chosen(self, tracker: str, stage: int) -> np.ndarray:
        """Choices of one tracker at one stage, shape (runs, n_locations).

        Parameters
        ----------
        tracker : str
            Tracker name.
        stage : int
            Stage number.

        Returns
        -------
        numpy.ndarray of int
        """
        rows = [r.chosen for r in self.records if r.tracker == tracker and r.stage == stage]
        if not rows:
            raise KeyError(f"no records for tracker={tracker!r}, stage={stage!r}")
        return np.stack(rows)

    def summary_dict(self) -> dict:
        """The content of ``summary.json``.

        Returns
        -------
        dict
            ``scene``, ``egocentric_rate_geometry``, ``trackers``, ``config``,
            ``seconds`` (see :func:`reproduce`).
        """
        scene = self.config.scene
        trackers = {
            name: {f"stage{k}": s.to_dict(CUP_LABELS) for k, s in by_stage.items()}
            for name, by_stage in self.summaries.items()
        }
        steps = _training_steps(self.records)
        if steps:
            for name, by_stage in steps.items():
                for k, value in by_stage.items():
                    trackers[name][f"stage{k}"]["training_steps"] = value
        locs = scene.locations
        return {
            "scene": {
                "cups": scene.cups.tolist(),
                "labels": list(CUP_LABELS),
                "target": scene.target,
                "cup_radius": scene.cup_radius,
                "field_of_view": self.config.field_of_view,
                "locations": [[*xy, float(f)] for xy, f in
                              zip(locs.tolist(), scene.facing, strict=True)],
                "egocentric": scene.egocentric_prediction.tolist(),
                "occluded": scene.occluded().tolist(),
            },
            "egocentric_rate_geometry": scene.egocentric_rate,
            "trackers": trackers,
            "config": self.config.to_dict(),
            "seconds": self.seconds,
        }

    def choices_csv(self) -> str:
        """The content of ``choices.csv``: one row per (tracker, stage, run, location).

        Returns
        -------
        str
            Columns ``tracker, stage, run, location, chosen, target, egocentric,
            occluded`` (cups as indices; ``occluded`` as 0/1).
        """
        scene = self.config.scene
        ego = scene.egocentric_prediction
        occ = scene.occluded()
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["tracker", "stage", "run", "location", "chosen", "target", "egocentric",
                    "occluded"])
        for rec in self.records:
            for k, c in enumerate(rec.chosen.tolist()):
                w.writerow([rec.tracker, rec.stage, rec.run, k, c, scene.target, int(ego[k]),
                            int(occ[k])])
        return buf.getvalue()


def _training_steps(records: Sequence[RunRecord]) -> dict:
    """Mean steps to criterion per tracker and stage: {"stage": ..., "cumulative": ...}."""
    acc: dict[str, dict[int, list]] = {}
    for rec in records:
        t = rec.training
        if not t or not isinstance(t.get("stage"), dict) or "steps" not in t["stage"]:
            continue
        here = float(t["stage"]["steps"])
        total = float(sum(float(i.get("steps", 0)) for i in t.get("chain", [])))
        acc.setdefault(rec.tracker, {}).setdefault(rec.stage, []).append((here, total))
    return {
        name: {
            k: {
                "stage_mean": float(np.mean([a for a, _ in v])),
                "cumulative_mean": float(np.mean([b for _, b in v])),
            }
            for k, v in by_stage.items()
        }
        for name, by_stage in acc.items()
    }


def run_experiment(
    config: ExperimentConfig,
    out: str | os.PathLike | None = None,
    *,
    specs: Mapping[str, TrackerSpec] | None = None,
    n_jobs: int | None = None,
    backend: str | None = None,
    progress: bool = False,
) -> ExperimentResult:
    """Train, test and score every (tracker, stage, run) of an experiment.

    Parameters
    ----------
    config : ExperimentConfig
        The experiment.
    out : str or path-like, optional
        Output folder. Finished runs are kept in ``out/runs/<config.key()>/``
        and reused by a later call; without it nothing is written.
    specs : dict of str to TrackerSpec, optional
        Trackers to use in addition to (or instead of) the library's
        (:func:`tracker_specs`), by name.
    n_jobs : int, optional
        Parallel jobs; default all local cores (``-1``) -- or what an enclosing
        ``joblib.parallel_config`` says, when ``backend`` is None.
    backend : str, optional
        A joblib backend (``"loky"``, ``"threading"``, ``"dask"``, ``"ray"``
        once registered); default the enclosing ``joblib.parallel_config``, or
        loky.
    progress : bool
        Show tqdm progress bars on stderr.

    Returns
    -------
    ExperimentResult

    Notes
    -----
    Jobs: each learning tracker is trained in as many batches of runs as
    there are jobs, but not in batches of fewer than 4 runs (a vectorised
    batch costs little more than one run); each batch runs the whole
    curriculum and then its test trips. Every other (tracker, stage, run) is
    one job. Records are written
    by the calling process as results arrive, so an interrupted call keeps
    every finished run. Trained models are kept too (pickled, in
    ``out/models/<config.training_key()>/<tracker>-model-stage<s>-run<r>.pkl``,
    ``s = 0`` for all at once): a rerun trains only what is missing, and
    variants that differ only in the test share their training. The keys
    cover the configuration and the library's version, not the code: after
    changing a tracker's code, use a fresh ``out`` (or delete ``out/runs`` and
    ``out/models``).
    """
    t0 = time.perf_counter()
    if not isinstance(config, ExperimentConfig):
        raise TypeError(f"config must be an ExperimentConfig, got {type(config).__name__}")
    available = tracker_specs()
    if specs is not None:
        if not isinstance(specs, Mapping) or not all(
            isinstance(v, TrackerSpec) for v in specs.values()
        ):
            raise TypeError(f"specs must map names to TrackerSpec, got {specs!r:.200}")
        available.update(specs)
    unknown = [n for n in config.trackers if n not in available]
    if unknown:
        raise ValueError(
            f"config.trackers must name known trackers {sorted(available)}, got unknown {unknown}"
        )
    for name in config.trackers:
        if available[name].check is not None:
            available[name].check(config)
    if n_jobs is not None:
        n_jobs = check_int("n_jobs", n_jobs)
        if n_jobs == 0:
            raise ValueError("n_jobs must be a non-zero integer (-1 for all cores), got 0")
    if backend is not None and not isinstance(backend, str):
        raise TypeError(f"backend must be a str or None, got {backend!r}")
    if not isinstance(progress, (bool, np.bool_)):
        raise TypeError(f"progress must be a bool, got {progress!r}")
    folder = model_dir = None
    if out is not None:
        root = check_output_dir(out)
        folder = root / "runs" / config.key()
        model_dir = root / "models" / config.training_key()

    wanted = [(n, k, r) for n in config.trackers for k in config.stages for r in range(config.runs)]
    done: dict = {}
    if folder is not None:
        done = _load_records(folder, wanted)
        folder.mkdir(parents=True, exist_ok=True)
        cfg_path = folder / "config.json"
        if not cfg_path.exists():
            atomic_write(cfg_path, json.dumps(config.to_dict(), indent=1, sort_keys=True) + "\n")
    missing = [w for w in wanted if w not in done]

    import joblib
    from tqdm import tqdm

    ctx = joblib.parallel_config(backend=backend) if backend is not None else nullcontext()
    computed: list[tuple[str, int, int]] = []
    with ctx:
        jobs_n = n_jobs if n_jobs is not None else -1
        parallel = joblib.Parallel(n_jobs=jobs_n, return_as="generator_unordered")
        width = max(1, int(joblib.effective_n_jobs(jobs_n)))
        tasks = []
        training: list[str] = []  # one entry per training batch still running
        for name in config.trackers:
            spec = available[name]
            mine = [(k, r) for (n, k, r) in missing if n == name]
            if not mine:
                continue
            if spec.train is None:
                tasks += [joblib.delayed(_test_one)(config, spec, k, r) for k, r in mine]
            else:
                runs = sorted({r for _, r in mine})
                for chunk in _chunks(runs, width):
                    want = tuple((k, r) for k, r in mine if r in chunk)
                    keys = {(s, r) for k, r in want for s in _trained_stages(config, k)}
                    cached = _load_models(model_dir, name, keys)
                    tasks.append(joblib.delayed(_train_and_test)(config, spec, want, cached))
                    training.append(name)
        with tqdm(total=len(missing), desc="mentaltrack runs", unit="run",
                  disable=not progress, leave=False) as bar:
            if training:
                bar.set_postfix_str(f"training {', '.join(dict.fromkeys(training))}")
            if tasks:
                for job in parallel(tasks):
                    if job["tracker"] in training:
                        training.remove(job["tracker"])
                        bar.set_postfix_str(
                            f"training {', '.join(dict.fromkeys(training))}" if training else ""
                        )
                    if model_dir is not None and job["trained"]:
                        import pickle

                        model_dir.mkdir(parents=True, exist_ok=True)
                        for (s, r), t in job["trained"].items():
                            atomic_write(model_dir / _model_name(job["tracker"], s, r),
                                         pickle.dumps(t, protocol=pickle.HIGHEST_PROTOCOL))
                    for rec in job["records"]:
                        key = (rec.tracker, rec.stage, rec.run)
                        if folder is not None:
                            atomic_write(folder / rec.filename, rec.to_json())
                        done[key] = rec
                        computed.append(key)
                        bar.update(1)
    records = tuple(done[w] for w in wanted)
    scene = config.scene
    summaries: dict = {}
    for name in config.trackers:
        summaries[name] = {}
        for k in config.stages:
            chosen = np.stack([done[(name, k, r)].chosen for r in range(config.runs)])
            summaries[name][k] = summarise_choices(
                chosen, scene.target, scene.egocentric_prediction, scene.occluded()
            )
    return ExperimentResult(
        config=config,
        records=records,
        summaries=summaries,
        computed=tuple(sorted(computed, key=wanted.index)),
        seconds=time.perf_counter() - t0,
    )


def _test_one(config: ExperimentConfig, spec: TrackerSpec, k: int, r: int) -> dict:
    return {"tracker": spec.name, "records": [evaluate_run(config, spec, k, r)], "trained": {}}


# ================================================================= outputs
def write_outputs(
    result: ExperimentResult,
    out: str | os.PathLike,
    *,
    tracker: str | None = None,
    started: float | None = None,
) -> dict:
    """Write the four figures, ``choices.csv`` and ``summary.json``, each atomically.

    Parameters
    ----------
    result : ExperimentResult
        What :func:`run_experiment` returned.
    out : str or path-like
        Output folder (created if missing).
    tracker : str, optional
        Tracker shown in figures 5-7; default ``"learned"`` if it was run,
        else the first tracker.
    started : float, optional
        ``time.perf_counter()`` at the start of the whole job: ``seconds`` is
        then the wall time from it to the summary's writing; default
        ``result.seconds``.

    Returns
    -------
    dict
        The summary written. ``summary.json`` is written last, so its presence
        means every output is complete.
    """
    if not isinstance(result, ExperimentResult):
        raise TypeError(f"result must be an ExperimentResult, got {type(result).__name__}")
    if tracker is not None and tracker not in result.config.trackers:
        raise ValueError(f"tracker must be one of {result.config.trackers}, got {tracker!r}")
    folder = check_output_dir(out)
    from mentaltrack.tasks import figures

    figures.write_figures(result, folder, tracker=tracker)
    atomic_write(folder / "choices.csv", result.choices_csv())
    summary = result.summary_dict()
    if started is not None:
        summary["seconds"] = time.perf_counter() - check_nonnegative("started", started)
    atomic_write(folder / "summary.json", json.dumps(summary, indent=1, sort_keys=True) + "\n")
    return summary


def reproduce(
    config: ExperimentConfig | None = None,
    out: str | os.PathLike = "mentaltrack-out",
    *,
    specs: Mapping[str, TrackerSpec] | None = None,
    n_jobs: int | None = None,
    backend: str | None = None,
    progress: bool = False,
) -> ExperimentResult:
    """The paper's experiment end to end: :func:`run_experiment` then :func:`write_outputs`.

    Parameters
    ----------
    config : ExperimentConfig, optional
        Default ``ExperimentConfig()`` (10 runs, every tracker, stages 1-3).
    out : str or path-like
        Output folder: ``summary.json``, ``choices.csv``, ``figure5.png``,
        ``figure6.png``, ``figure7.png``, ``trackers.png`` and ``runs/``.
    specs : dict of str to TrackerSpec, optional
        Extra or replacement trackers (see :func:`run_experiment`).
    n_jobs : int, optional
        Parallel jobs (default all local cores).
    backend : str, optional
        joblib backend (see :func:`run_experiment`).
    progress : bool
        Show progress bars.

    Returns
    -------
    ExperimentResult

    Notes
    -----
    ``summary.json`` holds ``scene`` (``cups`` [[x, y], ...], ``target``,
    ``cup_radius``, ``field_of_view`` in rad, ``locations`` [[x, y, facing],
    ...] with ``facing`` the world direction of the gaze at rest), the
    geometry's ``egocentric_rate_geometry``, ``trackers`` (per tracker and
    ``stage<k>``: ``p_A, p_B, p_C, correct, agree_egocentric,
    agree_allocentric`` as means over runs, ``n`` runs, ``n_choices``,
    ``n_scored`` and their ``ci95``), ``config`` and ``seconds`` (wall time of
    the whole call, outputs included).
    """
    t0 = time.perf_counter()
    config = ExperimentConfig() if config is None else config
    if not isinstance(config, ExperimentConfig):
        raise TypeError(f"config must be an ExperimentConfig, got {type(config).__name__}")
    check_output_dir(out)
    result = run_experiment(
        config, out, specs=specs, n_jobs=n_jobs, backend=backend, progress=progress
    )
    write_outputs(result, out, started=t0)
    return result
