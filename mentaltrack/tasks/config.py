"""Everything that decides the result of an experiment: :class:`ExperimentConfig`.

One frozen :class:`ExperimentConfig` holds the scene, the robot, the noise, the
number of runs and the seed, the trackers and stages, the training
hyperparameters and the variant switches of the beyond-the-paper experiments.
This module also derives what follows from a configuration alone: the
abilities of a stage under the locomotion switch (:func:`stage_abilities`),
the independent random stream of every job (:func:`run_seed`) and the test's
instruments (:func:`instruments`).

Randomness: every job draws from its own stream, ``SeedSequence(seed,
spawn_key=(tracker code, purpose, stage, run))`` (purpose 0 the test trip, 1
the training, 2 the tracker's own generator), so a run's result does not
depend on which other runs exist, nor on the order in which they are run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mentaltrack.dynamics import Abilities, RobotParams, stage
from mentaltrack.dynamics._validation import (
    check_angle,
    check_angle_std,
    check_int,
    check_interval,
    check_nonnegative,
)
from mentaltrack.sensors import Camera, Odometry
from mentaltrack.tasks.scene import Scene, ThreeCupsScene

__all__ = [
    "TRACKER_NAMES",
    "LOCOMOTION_MODES",
    "CURRICULA",
    "LEARNING_LOOPS",
    "PRESET_NAMES",
    "QUICK_TRAINING",
    "QUICK_ONLINE_TRAINING",
    "QUICK_MEMORY_OPTIONS",
    "RECORD_FORMAT",
    "ExperimentConfig",
    "stage_abilities",
    "run_seed",
    "instruments",
    "json_ready",
]

#: Trackers the library runs by default, in their default order.
TRACKER_NAMES: tuple[str, ...] = ("learned", "ekf", "mpc", "still")
#: Values of :attr:`ExperimentConfig.locomotion`.
LOCOMOTION_MODES: tuple[str, ...] = ("paper", "active", "passive")
#: Values of :attr:`ExperimentConfig.curriculum`.
CURRICULA: tuple[str, ...] = ("staged", "independent", "all_at_once")

#: Values of :attr:`ExperimentConfig.learning`.
LEARNING_LOOPS: tuple[str, ...] = ("online", "scripted")
#: Values of :attr:`ExperimentConfig.preset` (:data:`mentaltrack.learners.PRESETS`).
PRESET_NAMES: tuple[str, ...] = ("paper", "library")

#: The online training budget of :meth:`ExperimentConfig.quick` (the CI smoke run).
QUICK_ONLINE_TRAINING: dict = {
    "teacher": {"forward_stop": {"max_steps": 2500}, "inverse_stop": {"max_steps": 1500}},
}
#: The scripted training budget of :meth:`ExperimentConfig.quick` (``learning="scripted"``).
QUICK_TRAINING: dict = {
    "teacher": {"forward_stop": {"max_steps": 3000}, "inverse_stop": {"max_steps": 1500}},
    "experience": {"n_episodes": 4, "n_steps": 800},
}

#: The memory trackers' budgets in :meth:`ExperimentConfig.quick` (``tracker_options``
#: of those named): a short stream, a few optimiser steps on short windows.
QUICK_MEMORY_OPTIONS: dict = {
    "learned-rollout": {"teacher": {"steps": 30, "horizon": 10}, "stream_steps": 600},
    "elman": {"teacher": {"steps": 30, "max_length": 32}, "stream_steps": 600},
    "elman-full": {"teacher": {"steps": 30, "max_length": 32}, "stream_steps": 600},
}

#: Version of the on-disk run records (2: checksummed and bound, see tasks.store); part
#: of the config key.
RECORD_FORMAT = 2
_PURPOSES = {"test": 0, "train": 1, "build": 2}


def json_ready(value: Any, name: str) -> Any:
    """A deep copy of ``value`` made of dict/list/str/int/float/bool/None only.

    Parameters
    ----------
    value : object
        Nested dicts (str keys), lists, tuples, numbers, str, bool and None.
    name : str
        The parameter's name, for error messages.

    Returns
    -------
    object
        The copy (tuples as lists, NumPy scalars as Python numbers).

    Raises
    ------
    TypeError
        When ``value`` holds anything else, or a dict with a non-str key.
    ValueError
        When it holds a NaN.
    """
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
            out[k] = json_ready(v, f"{name}[{k!r}]")
        return out
    if isinstance(value, (list, tuple)):
        return [json_ready(v, f"{name}[{i}]") for i, v in enumerate(value)]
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
    scene : Scene
        Cups and test locations: any :class:`~mentaltrack.tasks.Scene` of
        ``m >= 2`` cups (default the paper's :class:`~mentaltrack.tasks.ThreeCupsScene`).
    robot : RobotParams
        Robot parameters (``dt``, rate and joint limits).
    steps_per_location : int
        Control steps between consecutive test locations (>= 1).
    field_of_view : float
        Horizontal field of view of the camera, rad, in (0, 2 pi).
    bearing_noise : float
        Camera bearing (and elevation) noise, standard deviation, rad, in
        [0, 1] (a larger value is refused as degrees given by mistake).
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
    learning : {"online", "scripted"}
        How the learned tracker learns: ``"online"`` (default; in the loop,
        from the stream of its own behaviour, :mod:`mentaltrack.learners.online`)
        or ``"scripted"`` (offline, from experience recorded beforehand with a
        scripted servo, :func:`mentaltrack.learners.generate_experience`).
    preset : {"paper", "library"}
        The learned tracker's hyperparameters (:data:`mentaltrack.learners.PRESETS`):
        ``"paper"`` (default; the plain 6-15-3 / 5-15-1 networks, plain SGD,
        one sample a step, the performance error, the stop rule in rad²) or
        ``"library"`` (shortcut and residual networks, Adam on minibatches of
        32, the predicted performance error, the stop rule in scaled units).
        ``training["teacher"]`` changes hyperparameters on top of it.
    curriculum : str
        How learning trackers are trained across stages: ``"staged"`` (stage
        ``k`` starts from stage ``k-1``'s weights, the paper's development),
        ``"independent"`` (each stage from scratch in its own abilities) or
        ``"all_at_once"`` (one training from scratch with every ability, that
        of stage 3, tested in every stage).
    training : dict
        Hyperparameters of the learning trackers' training (JSON values),
        passed to their trainer; empty means the preset's. For the learned
        tracker: ``{"teacher": {...}, "experience": {...}}``, the teacher's
        changes on top of the preset (a stop rule as a dict of the fields
        that change) and the fields of the experience
        (:class:`~mentaltrack.learners.OnlineExperience` online,
        :class:`~mentaltrack.learners.ExperienceConfig` scripted).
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
    scene: Scene = field(default_factory=ThreeCupsScene)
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
    learning: str = "online"
    preset: str = "paper"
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
            if not n.replace("_", "").replace("-", "").isalnum() or n[0] == "-":
                raise ValueError(f"trackers must be names of letters, digits, '_' and '-' (not "
                                 f"first), got {n!r}")
        set_("trackers", names)
        if isinstance(self.stages, (str, bytes)) or not isinstance(self.stages, Sequence):
            raise TypeError(f"stages must be a sequence of 1, 2, 3, got {self.stages!r}")
        stages = tuple(check_int("stages", s) for s in self.stages)
        if not stages or len(set(stages)) != len(stages) or not set(stages) <= {1, 2, 3}:
            raise ValueError(f"stages must be distinct values from (1, 2, 3), got {self.stages!r}")
        set_("stages", tuple(sorted(stages)))
        if not isinstance(self.scene, Scene):
            raise TypeError(f"scene must be a Scene, got {type(self.scene).__name__}")
        if not isinstance(self.robot, RobotParams):
            raise TypeError(f"robot must be a RobotParams, got {type(self.robot).__name__}")
        check_int("steps_per_location", self.steps_per_location, minimum=1)
        set_("steps_per_location", int(self.steps_per_location))
        # the trip round the circle must be within the base's speed limits
        self.scene.circle_locomotion(self.steps_per_location, self.robot.dt, self.robot)
        check_angle("field_of_view", self.field_of_view)  # names degrees given by mistake
        set_("field_of_view", check_interval("field_of_view", self.field_of_view, 0.0, 2 * math.pi))
        set_("bearing_noise", check_angle_std("bearing_noise", self.bearing_noise))
        for name in ("range_noise", "speed_noise", "turn_noise"):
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
            m = self.scene.n_cups
            if not 0 <= lm < m:
                raise ValueError(f"landmark must be None or a cup index in [0, {m}), got {lm}")
            set_("landmark", lm)
        if self.curriculum not in CURRICULA:
            raise ValueError(f"curriculum must be one of {CURRICULA}, got {self.curriculum!r}")
        if self.learning not in LEARNING_LOOPS:
            raise ValueError(f"learning must be one of {LEARNING_LOOPS}, got {self.learning!r}")
        if self.preset not in PRESET_NAMES:
            raise ValueError(f"preset must be one of {PRESET_NAMES}, got {self.preset!r}")
        if not isinstance(self.training, Mapping):
            raise TypeError(f"training must be a dict, got {type(self.training).__name__}")
        set_("training", json_ready(self.training, "training"))
        if not isinstance(self.tracker_options, Mapping):
            raise TypeError(
                f"tracker_options must be a dict, got {type(self.tracker_options).__name__}"
            )
        opts = json_ready(self.tracker_options, "tracker_options")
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
        on :data:`QUICK_ONLINE_TRAINING` (online) or :data:`QUICK_TRAINING`
        (scripted), the memory trackers named on
        :data:`QUICK_MEMORY_OPTIONS`: a fraction of the paper's budget -- it
        runs, it does not reproduce the paper.

        Parameters
        ----------
        **changes
            Fields to set on top of the quick defaults.

        Returns
        -------
        ExperimentConfig
        """
        learning = changes.get("learning", "online")
        quick = QUICK_TRAINING if learning == "scripted" else QUICK_ONLINE_TRAINING
        base: dict[str, Any] = dict(runs=2, steps_per_location=10, training=quick)
        named = changes.get("trackers", TRACKER_NAMES)
        memory = {k: v for k, v in QUICK_MEMORY_OPTIONS.items() if k in tuple(named)}
        if memory:
            base["tracker_options"] = memory
        base.update(changes)
        return cls(**base)

    def to_dict(self) -> dict:
        """JSON-ready description (infinite floats as ``"inf"``/``"-inf"``).

        Returns
        -------
        dict
            Every field; ``scene`` as :meth:`Scene.to_dict`, ``robot`` as a dict of
            its fields.
        """
        d = _dataclass_dict(self)
        d["trackers"] = list(self.trackers)
        d["stages"] = list(self.stages)
        d["scene"] = self.scene.to_dict()
        d["robot"] = _dataclass_dict(self.robot)
        return _encode(json_ready(_encode(d), "config"))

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
            d["scene"] = Scene.from_dict(d["scene"])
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
    purpose : {"test", "train", "build"}
        The test trip, the training, or the tracker built for the trip
        (``BuildContext.rng``) of that (tracker, stage, run).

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
    if purpose not in _PURPOSES:
        raise ValueError(f"purpose must be one of {tuple(_PURPOSES)}, got {purpose!r}")
    p = _PURPOSES[purpose]
    return np.random.SeedSequence(config.seed, spawn_key=(_code(tracker), p, s, r))


def instruments(config: ExperimentConfig) -> tuple[Camera, Odometry]:
    """The camera and the odometry of the configuration's trips and training.

    Parameters
    ----------
    config : ExperimentConfig
        Supplies the scene, the robot, the field of view and the noise levels.

    Returns
    -------
    camera : Camera
        Field of view ``config.field_of_view``; bearing and elevation noise
        ``config.bearing_noise`` (rad), range noise ``config.range_noise`` (m).
    odometry : Odometry
        Actuation noise ``config.speed_noise`` (m/s) and ``config.turn_noise`` (rad/s).
    """
    if not isinstance(config, ExperimentConfig):
        raise TypeError(f"config must be an ExperimentConfig, got {type(config).__name__}")
    camera = Camera(
        config.scene.robot_model(config.robot),
        config.scene.cup_radius,
        field_of_view=config.field_of_view,
        bearing_noise=config.bearing_noise,
        range_noise=config.range_noise,
        elevation_noise=config.bearing_noise,
    )
    return camera, Odometry(config.speed_noise, config.turn_noise)


