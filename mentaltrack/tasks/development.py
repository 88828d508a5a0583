"""``mentaltrack develop``: development as a process, measured over experience.

The paper scores the end of each stage; its discussion makes claims about the
*process* -- self-locomotion with visual tracking accelerates spatial
development, and motor and spatial development interact gradually (Thelen &
Smith). This module measures the process (DESIGN section 7): the robot learns
online (:mod:`mentaltrack.learners.online`), and at log-spaced amounts of
experience -- checkpoint 0, the untrained networks, included -- a frozen copy
of its networks takes the standard three-cups test (stage 3: self-produced
locomotion, no vision, :func:`~mentaltrack.tasks.experiment.evaluate_run`),
without learning during the test.

The conditions (:data:`DEVELOPMENT_CONDITIONS`), each one
:class:`~mentaltrack.tasks.config.ExperimentConfig`
(:meth:`DevelopmentConfig.condition_config`), so that its last checkpoint *is*
the end-of-training test ``mentaltrack reproduce`` gives for it:

``active-tracking``, ``active-still``, ``passive-tracking``, ``passive-still``
    The training conditions of Acredolo, Adams & Goodwyn (1984): one training
    from fresh weights with the body serving the gaze (stage 3's joints), the
    locomotion during training self-produced (``active``: an efference copy
    reaches the networks) or an external agent's (``passive``), crossed with
    the gaze during the moves: the robot's own visual tracking
    (``tracking``) or the head held still relative to the body (``still``:
    the target drifts out of view). Vision stays on during training.
``gradual``
    One continuous learning run in which the body's share of the gaze and
    the share of self-produced locomotion grow with experience along a
    logistic curve (:class:`~mentaltrack.learners.Maturation`,
    :data:`DEFAULT_MATURATION`), on the staged curriculum's total budget.
``staged``
    The paper's curriculum, stage 1 -> 2 -> 3, each stage from the previous
    weights and trained until its stop rule; its experience is the sum of
    each run's steps in the stages before.

The data flow, top to bottom:

1. :func:`train_checkpointed` -- for one condition and a batch of runs, the
   online loop of each training is advanced to each checkpoint in turn (the
   loop's state can be advanced, kept and continued bit for bit), where the
   networks of every run are kept;
2. :func:`evaluate_checkpoints` -- each kept pair takes the test trip
   (:func:`~mentaltrack.tasks.experiment.evaluate_run`, the same streams as
   ``reproduce``'s); a pair equal to the previous checkpoint's (the run had
   stopped learning) reuses its trip;
3. :func:`run_development` -- every (condition, run) unit, in parallel jobs,
   each written to the folder's :class:`~mentaltrack.tasks.store.Store` as it
   finishes (``DIR/development/<key>/<condition>-run<r>.json``: resumable,
   damaged units recomputed with a warning), then scored per checkpoint
   (:func:`~mentaltrack.tasks.scoring.summarise_choices`) into trajectories
   and transition points (:func:`transition_step`);
4. :func:`write_development` -- ``development.json``, ``development.csv``,
   ``development.png`` and ``conditions.png``, published as one commit.

:func:`develop` is the whole command.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import time
import warnings
from collections.abc import Mapping, Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mentaltrack.dynamics._validation import check_int
from mentaltrack.learners import Maturation, OnlineExperience
from mentaltrack.tasks.config import ExperimentConfig, run_seed, stage_abilities
from mentaltrack.tasks.experiment import (
    _chunks,
    _exit_with_parent,
    check_resources,
    evaluate_run,
)
from mentaltrack.tasks.registry import (
    LIBRARY_VERSIONS,
    _learned_data,
    _learned_setup,
    resolve_specs,
)
from mentaltrack.tasks.scoring import Rate, rate_interval, summarise_choices
from mentaltrack.tasks.store import DamagedFileWarning, RunRecord, Store, check_output_dir

__all__ = [
    "DEVELOPMENT_CONDITIONS",
    "DEFAULT_MATURATION",
    "TEST_STAGE",
    "DevelopmentConfig",
    "CheckpointedRun",
    "DevelopmentRun",
    "Transition",
    "Trajectory",
    "DevelopmentResult",
    "train_checkpointed",
    "evaluate_checkpoints",
    "transition_step",
    "run_development",
    "figure_development",
    "figure_transitions",
    "write_development",
    "develop",
]

#: The conditions, in the order they are run and drawn.
DEVELOPMENT_CONDITIONS: tuple[str, ...] = (
    "active-tracking", "active-still", "passive-tracking", "passive-still", "gradual", "staged",
)
#: The stage of the test trip at every checkpoint: self-produced locomotion, no vision.
TEST_STAGE = 3
#: The ``gradual`` condition's maturation: the body's share of the gaze half grown at 2 000
#: world steps, self-produced locomotion at 2 600, each rising from 10% to 90% over about
#: 2 200 steps (4.4 widths of 500, four episodes): half way where, on average, the default
#: run's ``staged`` curriculum moves to stage 2 and to stage 3 (``docs/results/default``:
#: after 1 968 and 2 585 steps), so that the two differ in how the abilities change
#: (smoothly or at once), not when.
DEFAULT_MATURATION = Maturation(body_midpoint=2000.0, self_midpoint=2600.0, width=500.0)

_TRACKER = "learned"
_UNIT_KIND = "mentaltrack.development-run"
_UNIT_VERSION = 1
#: The conditions' training experience: (locomotion, gaze) during training.
_EXPERIENCE = {
    "active-tracking": (None, "tracking"),
    "active-still": (None, "still"),
    "passive-tracking": ("passive", "tracking"),
    "passive-still": ("passive", "still"),
}
_STAGES = (1, 2, 3)


# ============================================================== configuration
@dataclass(frozen=True)
class DevelopmentConfig:
    """Everything that decides a development sweep.

    Parameters
    ----------
    base : ExperimentConfig
        The experiment whose learned tracker develops (runs, seed, scene,
        robot, noise, preset, training budget ...). Its ``learning`` must be
        ``"online"`` (the checkpoints advance the online loop), and its test
        the standard one: ``locomotion="paper"``, ``vision_during_move=False``,
        no ``landmark``. Its ``trackers``, ``stages`` and ``curriculum`` are
        set by each condition (:meth:`condition_config`).
    conditions : tuple of str
        Conditions to run, from :data:`DEVELOPMENT_CONDITIONS` (drawn in that
        order).
    n_checkpoints : int
        Checkpoints, checkpoint 0 included (>= 2): 0, then log-spaced from
        ``first_checkpoint`` to the budget (:meth:`checkpoint_steps`).
    first_checkpoint : int
        The first checkpoint after 0, world steps (>= 1).
    maturation : Maturation or dict
        The ``gradual`` condition's curves (default :data:`DEFAULT_MATURATION`).

    Notes
    -----
    The budget is the staged curriculum's total: per stage, the forward and
    the inverse model's step budgets of ``base``'s teacher, three stages. The
    ``gradual`` condition gets the same (three times each network's budget,
    in one training); the four training conditions, one training, get one
    stage's. The checkpoints go up to the budget for every condition, so a
    run that stopped learning earlier shows its final networks there.
    """

    base: ExperimentConfig = field(default_factory=ExperimentConfig)
    conditions: tuple[str, ...] = DEVELOPMENT_CONDITIONS
    n_checkpoints: int = 12
    first_checkpoint: int = 100
    maturation: Maturation = DEFAULT_MATURATION

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        b = self.base
        if not isinstance(b, ExperimentConfig):
            raise TypeError(f"base must be an ExperimentConfig, got {type(b).__name__}")
        if b.learning != "online":
            raise ValueError(f"base.learning must be 'online' (the checkpoints advance the online "
                             f"loop), got {b.learning!r}")
        for name, value, want in (("locomotion", b.locomotion, "paper"),
                                  ("vision_during_move", b.vision_during_move, False),
                                  ("landmark", b.landmark, None)):
            if value != want:
                raise ValueError(f"base.{name} must be {want!r} (the conditions set the training; "
                                 f"the test trip is the standard one), got {value!r}")
        if isinstance(self.conditions, str) or not isinstance(self.conditions, Sequence):
            raise TypeError(f"conditions must be a sequence of names, got {self.conditions!r}")
        names = tuple(self.conditions)
        bad = [n for n in names if n not in DEVELOPMENT_CONDITIONS]
        if not names or bad or len(set(names)) != len(names):
            raise ValueError(f"conditions must be distinct names from {DEVELOPMENT_CONDITIONS}, "
                             f"got {self.conditions!r}")
        set_("conditions", tuple(n for n in DEVELOPMENT_CONDITIONS if n in names))
        set_("n_checkpoints", check_int("n_checkpoints", self.n_checkpoints, minimum=2))
        set_("first_checkpoint", check_int("first_checkpoint", self.first_checkpoint, minimum=1))
        if isinstance(self.maturation, Mapping):
            try:
                set_("maturation", Maturation(**self.maturation))
            except TypeError as exc:
                raise TypeError(f"maturation has a bad entry: {exc}") from None
        if not isinstance(self.maturation, Maturation):
            raise TypeError(f"maturation must be a Maturation or a dict of its fields, got "
                            f"{type(self.maturation).__name__}")
        _learned_setup(b)  # the training entries, checked before any work
        if self.first_checkpoint >= self.budget():
            raise ValueError(f"first_checkpoint must be below the budget {self.budget()}, got "
                             f"{self.first_checkpoint}")

    @classmethod
    def quick(cls, **changes: Any) -> DevelopmentConfig:
        """The CI smoke sweep: :meth:`ExperimentConfig.quick` (2 runs, small budget), 8 checkpoints.

        Parameters
        ----------
        **changes
            Fields to set on top (``base`` replaces the quick base).

        Returns
        -------
        DevelopmentConfig
        """
        base: dict[str, Any] = dict(base=ExperimentConfig.quick(), n_checkpoints=8)
        base.update(changes)
        return cls(**base)

    def replace(self, **changes: Any) -> DevelopmentConfig:
        """A copy with some fields changed (validated again).

        Parameters
        ----------
        **changes
            New values of fields of :class:`DevelopmentConfig`.

        Returns
        -------
        DevelopmentConfig
        """
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise TypeError(f"DevelopmentConfig has no field(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------ budgets
    def _budgets(self) -> tuple[int, int]:
        teacher, _ = _learned_setup(self.base)
        return teacher.forward_stop.max_steps, teacher.inverse_stop.max_steps

    def budget(self) -> int:
        """The staged curriculum's total step budget, world steps.

        Returns
        -------
        int
            ``3 * (forward max_steps + inverse max_steps)`` of ``base``'s teacher.
        """
        return len(_STAGES) * sum(self._budgets())

    def checkpoint_steps(self) -> tuple[int, ...]:
        """The checkpoints, world steps of experience.

        Returns
        -------
        tuple of int
            0, then ``n_checkpoints - 1`` steps log-spaced from
            ``first_checkpoint`` to :meth:`budget` (rounded; repeats dropped).
        """
        steps = np.rint(np.geomspace(self.first_checkpoint, self.budget(),
                                     self.n_checkpoints - 1)).astype(np.int64)
        return (0, *(int(s) for s in np.unique(steps)))

    # ---------------------------------------------------------- conditions
    def condition_config(self, condition: str) -> ExperimentConfig:
        """The experiment of one condition: ``reproduce`` with it gives the last checkpoint.

        Parameters
        ----------
        condition : str
            One of :data:`DEVELOPMENT_CONDITIONS`.

        Returns
        -------
        ExperimentConfig
            ``base`` with the learned tracker only, tested in stage 3, and:
            ``staged`` the staged curriculum; every other condition one
            training (``curriculum="all_at_once"``, stage 3's abilities) whose
            online experience (``training["experience"]``) sets the
            locomotion and the gaze of the training conditions, or the
            ``gradual`` maturation with each network's budget three times
            ``base``'s (the staged total).
        """
        if condition not in DEVELOPMENT_CONDITIONS:
            raise ValueError(f"condition must be one of {DEVELOPMENT_CONDITIONS}, got "
                             f"{condition!r}")
        b = self.base
        common: dict[str, Any] = {"trackers": (_TRACKER,), "stages": (TEST_STAGE,)}
        if condition == "staged":
            return b.replace(curriculum="staged", **common)
        training = json.loads(json.dumps(b.training))
        experience = dict(training.get("experience", {}))
        defaults = OnlineExperience()
        if condition == "gradual":
            wanted: dict[str, Any] = {"maturation": self.maturation.to_dict()}
            teacher = dict(training.get("teacher", {}))
            for key, steps in zip(("forward_stop", "inverse_stop"), self._budgets(), strict=True):
                rule = teacher.get(key, {})
                rule = rule if isinstance(rule, dict) else {}
                teacher[key] = {**rule, "max_steps": len(_STAGES) * steps}
            training["teacher"] = teacher
        else:
            locomotion, gaze = _EXPERIENCE[condition]
            wanted = {"locomotion": locomotion, "gaze": gaze}
        for k, v in wanted.items():  # only what differs: the paper's own configuration stays itself
            if k in experience or getattr(defaults, k) != v:
                experience[k] = v
        if experience:
            training["experience"] = experience
        return b.replace(curriculum="all_at_once", training=training, **common)

    def unit_key(self, condition: str) -> str:
        """Stable 16-hex-digit hash naming one condition's units in an output folder.

        Parameters
        ----------
        condition : str
            One of :data:`DEVELOPMENT_CONDITIONS`.

        Returns
        -------
        str
            SHA-256 (truncated) of the condition, its configuration's
            :meth:`~mentaltrack.tasks.ExperimentConfig.key` (the library
            version included) and the checkpoints.
        """
        text = json.dumps({"condition": condition, "config": self.condition_config(condition).key(),
                           "checkpoints": list(self.checkpoint_steps()), "test": TEST_STAGE},
                          sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def to_dict(self) -> dict:
        """JSON-ready description.

        Returns
        -------
        dict
            ``base`` (:meth:`ExperimentConfig.to_dict`), ``conditions``,
            ``n_checkpoints``, ``first_checkpoint``, ``maturation``,
            ``checkpoints`` and ``budget``.
        """
        return {"base": self.base.to_dict(), "conditions": list(self.conditions),
                "n_checkpoints": self.n_checkpoints, "first_checkpoint": self.first_checkpoint,
                "maturation": self.maturation.to_dict(),
                "checkpoints": list(self.checkpoint_steps()), "budget": self.budget()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> DevelopmentConfig:
        """Rebuild a configuration from :meth:`to_dict`'s output.

        Parameters
        ----------
        data : dict
            As written by :meth:`to_dict` (e.g. the ``config`` of ``development.json``).

        Returns
        -------
        DevelopmentConfig
        """
        if not isinstance(data, Mapping):
            raise TypeError(f"data must be a dict, got {type(data).__name__}")
        d = {k: v for k, v in data.items() if k not in ("checkpoints", "budget")}
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"data has unknown field(s) {sorted(unknown)}")
        if "base" in d:
            d["base"] = ExperimentConfig.from_dict(d["base"])
        if "conditions" in d:
            d["conditions"] = tuple(d["conditions"])
        return cls(**d)


def _trainings(config: ExperimentConfig) -> list[tuple[int, Any]]:
    """The trainings behind a condition's stage-3 model: ``(stage trained, abilities)``.

    As the sweep trains them (``experiment._trained_stages``): stages 1, 2, 3
    for the staged curriculum, one all-at-once training (stage 0, stage 3's
    abilities) otherwise.
    """
    if config.curriculum == "staged":
        return [(k, stage_abilities(config, k)) for k in _STAGES]
    return [(0, stage_abilities(config, TEST_STAGE))]


# ============================================================== 1. training
@dataclass(frozen=True, eq=False)
class CheckpointedRun:
    """One run's networks at every checkpoint of one condition.

    Attributes
    ----------
    condition : str
        The condition.
    run : int
        Run index.
    steps : tuple of int
        The checkpoints, world steps of experience.
    pairs : tuple of LearnedPair
        The networks at each checkpoint (frozen copies; after the run stopped
        learning, its final networks).
    trained_stage : tuple of int
        The training each checkpoint's networks come from: the stage (1-3)
        of the staged curriculum, 0 for a single training.
    training : dict
        JSON-ready facts: ``experience`` (world steps the run learnt for, in
        all), and per training (``trainings``) its ``stage``, ``start``
        (experience before it), ``steps``, ``forward_steps``,
        ``inverse_steps``, ``forward_converged``, ``inverse_converged``.
    """

    condition: str
    run: int
    steps: tuple[int, ...]
    pairs: tuple[Any, ...]
    trained_stage: tuple[int, ...]
    training: dict


def train_checkpointed(config: DevelopmentConfig, condition: str, runs: Sequence[int]
                       ) -> tuple[CheckpointedRun, ...]:
    """Train a condition for a batch of runs, keeping the networks at every checkpoint.

    Parameters
    ----------
    config : DevelopmentConfig
        The sweep.
    condition : str
        One of ``config.conditions``' names (:data:`DEVELOPMENT_CONDITIONS`).
    runs : sequence of int
        Run indices (distinct, >= 0); trained in one vectorised batch, each
        run exactly as alone.

    Returns
    -------
    tuple of CheckpointedRun
        One per run, in the order of ``runs``.

    Notes
    -----
    Each training is the :class:`~mentaltrack.learners.OnlineLearning` loop of
    the learned tracker's trainer (``registry._learned_data``: the same world,
    seeds and teacher as ``reproduce``), advanced from one checkpoint to the
    next (:meth:`~mentaltrack.learners.OnlineLearning.advance` is bit for bit
    the same in one call or in pieces), then to its end. A run's experience in
    a training is the world steps until both its networks stopped
    (:meth:`~mentaltrack.learners.OnlineLearning.experience`); the staged
    curriculum's stage ``k`` begins at the sum of the run's steps in the
    stages before (a checkpoint exactly there takes stage ``k``'s starting
    networks). Every model that is kept or passed on is
    ``decode(encode(model))`` of the tracker's codec, as the sweep does.
    """
    from mentaltrack.learners import OnlineLearning
    from mentaltrack.tasks.registry import LEARNED_PAIR

    if not isinstance(config, DevelopmentConfig):
        raise TypeError(f"config must be a DevelopmentConfig, got {type(config).__name__}")
    cfg = config.condition_config(condition)
    if isinstance(runs, (str, bytes)) or not isinstance(runs, Sequence):
        raise TypeError(f"runs must be a sequence of run indices, got {runs!r}")
    runs = tuple(check_int(f"runs[{i}]", r, minimum=0) for i, r in enumerate(runs))
    if not runs or len(set(runs)) != len(runs):
        raise ValueError(f"runs must be distinct run indices, got {runs!r}")
    ckpts = config.checkpoint_steps()
    R, C = len(runs), len(ckpts)
    kept: list[list[tuple[Any, int] | None]] = [[None] * C for _ in range(R)]
    facts: list[list[dict]] = [[] for _ in range(R)]
    offset = np.zeros(R, np.int64)  # each run's experience before this training
    plan = _trainings(cfg)
    init = None
    for n_training, (s, abilities) in enumerate(plan):
        seeds = [run_seed(cfg, _TRACKER, s, r, purpose="train") for r in runs]
        teacher, world = _learned_data(cfg, abilities, seeds)
        loop = OnlineLearning(teacher, world, init)
        state = loop.start()
        # the local steps at which some run needs its networks: checkpoints not yet taken
        wanted: dict[int, list[tuple[int, int]]] = {}
        for i in range(R):
            for c, e in enumerate(ckpts):
                if kept[i][c] is None and e >= offset[i]:
                    wanted.setdefault(int(e - offset[i]), []).append((i, c))
        snapshots: dict[tuple[int, int], Any] = {}
        for j in sorted(wanted):
            if j > state.step:
                state = loop.advance(state, j - state.step)
            if state.step < j:  # every run stopped before j: what follows is their final state
                break
            pairs = loop.pairs(state)
            for i, c in wanted[j]:
                snapshots[(i, c)] = LEARNED_PAIR.round_trip(pairs[i])[0]
        state = loop.advance(state)  # to the end of this training
        took = loop.experience(state)
        final = tuple(LEARNED_PAIR.round_trip(p)[0] for p in loop.pairs(state))
        res = loop.result(state)
        last = n_training == len(plan) - 1
        for i in range(R):
            for c, e in enumerate(ckpts):
                if kept[i][c] is not None or e < offset[i]:
                    continue
                if e - offset[i] < took[i]:
                    kept[i][c] = (snapshots[(i, c)], s)
                elif last:
                    kept[i][c] = (final[i], s)
            facts[i].append({
                "stage": s, "start": int(offset[i]), "steps": int(took[i]),
                "forward_steps": int(res.forward.steps[i]),
                "inverse_steps": int(res.inverse.steps[i]),
                "forward_converged": bool(res.forward.converged[i]),
                "inverse_converged": bool(res.inverse.converged[i]),
            })
        offset = offset + took
        init = final
    out = []
    for i, r in enumerate(runs):
        got = [k for k in kept[i] if k is not None]
        if len(got) != C:
            raise RuntimeError(f"run {r}: {C - len(got)} of the {C} checkpoints kept no networks")
        out.append(CheckpointedRun(
            condition=condition, run=r, steps=ckpts,
            pairs=tuple(p for p, _ in got),
            trained_stage=tuple(int(s) for _, s in got),
            training={"experience": int(offset[i]), "trainings": facts[i]},
        ))
    return tuple(out)


# ============================================================== 2. the tests
def _same_networks(a: Any, b: Any) -> bool:
    """Whether two learned pairs compute the same function (same weights and scaling)."""
    if a is b:
        return True
    sa, sb = a.scaling, b.scaling
    return (a.spec == b.spec and a.target == b.target and a.desired_bearing == b.desired_bearing
            and np.array_equal(a.forward_weights, b.forward_weights)
            and np.array_equal(a.inverse_weights, b.inverse_weights)
            and all(np.array_equal(getattr(sa, k), getattr(sb, k))
                    for k in ("input_offset", "input_scale", "output_offset", "output_scale")))


def evaluate_checkpoints(config: DevelopmentConfig, trained: CheckpointedRun
                     ) -> tuple[RunRecord, ...]:
    """The standard test trip of every checkpoint's frozen networks.

    Parameters
    ----------
    config : DevelopmentConfig
        The sweep.
    trained : CheckpointedRun
        One run's networks (:func:`train_checkpointed`).

    Returns
    -------
    tuple of RunRecord
        One per checkpoint: :func:`~mentaltrack.tasks.experiment.evaluate_run`
        of the condition's configuration, stage 3, the run, the checkpoint's
        networks -- the trip's streams are the run's own, the same at every
        checkpoint (so the last checkpoint is ``reproduce``'s test). A
        checkpoint whose networks equal the previous one's reuses its record.
    """
    if not isinstance(config, DevelopmentConfig):
        raise TypeError(f"config must be a DevelopmentConfig, got {type(config).__name__}")
    if not isinstance(trained, CheckpointedRun):
        raise TypeError(f"trained must be a CheckpointedRun, got {type(trained).__name__}")
    cfg = config.condition_config(trained.condition)
    spec = resolve_specs(cfg)[_TRACKER]
    records: list[RunRecord] = []
    for n, pair in enumerate(trained.pairs):
        if n and _same_networks(pair, trained.pairs[n - 1]):
            records.append(records[-1])
        else:
            records.append(evaluate_run(cfg, spec, TEST_STAGE, trained.run, model=pair))
    return tuple(records)


# ============================================================== 3. the sweep
@dataclass(frozen=True)
class DevelopmentRun:
    """What one (condition, run) unit keeps: its test choices at every checkpoint.

    Attributes
    ----------
    condition : str
        The condition.
    run : int
        Run index.
    steps : tuple of int
        The checkpoints, world steps of experience.
    chosen : numpy.ndarray of int, shape (n_checkpoints, n_locations)
        The cup chosen at each test location, per checkpoint.
    failed_steps : numpy.ndarray of int, shape (n_checkpoints,)
        Steps of each test trip at which the tracker fell back to a safe command.
    trained_stage : tuple of int
        The training of each checkpoint's networks (staged: 1-3; else 0).
    training : dict
        As :attr:`CheckpointedRun.training`.
    """

    condition: str
    run: int
    steps: tuple[int, ...]
    chosen: np.ndarray
    failed_steps: np.ndarray
    trained_stage: tuple[int, ...]
    training: dict

    def to_dict(self) -> dict:
        """JSON-ready form (arrays as lists).

        Returns
        -------
        dict
        """
        return {"condition": self.condition, "run": self.run, "steps": list(self.steps),
                "chosen": self.chosen.tolist(), "failed_steps": self.failed_steps.tolist(),
                "trained_stage": list(self.trained_stage), "training": self.training}

    @classmethod
    def from_dict(cls, data: Any, *, steps: Sequence[int], n_locations: int, n_cups: int
                  ) -> DevelopmentRun:
        """Rebuild a unit from :meth:`to_dict`, checking it fits the sweep.

        Parameters
        ----------
        data : dict
            As written by :meth:`to_dict`.
        steps : sequence of int
            The checkpoints it must have.
        n_locations : int
            Test locations.
        n_cups : int
            Cups.

        Returns
        -------
        DevelopmentRun

        Raises
        ------
        ValueError
            When a field is missing or does not fit (shapes, cup indices,
            checkpoints).
        """
        want = {"condition", "run", "steps", "chosen", "failed_steps", "trained_stage",
                "training"}
        if not isinstance(data, dict) or set(data) != want:
            got = sorted(data) if isinstance(data, dict) else type(data).__name__
            raise ValueError(f"unit must have the fields {sorted(want)}, got {got}")
        if data["condition"] not in DEVELOPMENT_CONDITIONS:
            raise ValueError(f"unit's condition must be a condition, got {data['condition']!r:.40}")
        run = data["run"]
        if isinstance(run, bool) or not isinstance(run, int) or run < 0:
            raise ValueError(f"unit's run must be an integer >= 0, got {run!r:.40}")
        if data["steps"] != list(steps):
            raise ValueError("unit's steps are not the sweep's checkpoints")
        c = len(steps)
        try:
            chosen = np.array(data["chosen"])
            failed = np.array(data["failed_steps"])
            stages = np.array(data["trained_stage"])
        except ValueError as exc:  # ragged
            raise ValueError(f"unit's arrays must be regular: {exc}") from None
        if chosen.shape != (c, n_locations) or (chosen.size and chosen.dtype.kind != "i"):
            raise ValueError(f"unit's chosen must be integers of shape ({c}, {n_locations}), got "
                             f"{chosen.dtype} {chosen.shape}")
        if ((chosen < 0) | (chosen >= n_cups)).any():
            raise ValueError(f"unit's chosen must be cup indices 0..{n_cups - 1}")
        for name, a in (("failed_steps", failed), ("trained_stage", stages)):
            if a.shape != (c,) or a.dtype.kind != "i" or (a < 0).any():
                raise ValueError(f"unit's {name} must be {c} integers >= 0")
        if not isinstance(data["training"], dict):
            raise ValueError("unit's training must be an object")
        return cls(data["condition"], run, tuple(steps), chosen.astype(np.int64),
                   failed.astype(np.int64), tuple(int(s) for s in stages), data["training"])


def _unit(trained: CheckpointedRun, records: Sequence[RunRecord]) -> DevelopmentRun:
    return DevelopmentRun(
        condition=trained.condition, run=trained.run, steps=trained.steps,
        chosen=np.stack([r.chosen for r in records]).astype(np.int64),
        failed_steps=np.array([r.failed_steps for r in records], dtype=np.int64),
        trained_stage=trained.trained_stage, training=trained.training,
    )


def _job(config: DevelopmentConfig, condition: str, runs: tuple[int, ...],
         caller: int | None = None) -> list[DevelopmentRun]:
    """Train one condition for a batch of runs and test every checkpoint (a joblib job)."""
    _exit_with_parent(caller)
    return [_unit(t, evaluate_checkpoints(config, t))
            for t in train_checkpointed(config, condition, runs)]


@dataclass(frozen=True)
class Transition:
    """When a condition's runs became allocentric: their transition points' spread.

    Attributes
    ----------
    median : int
        The median run's transition, world steps (the lower median: a
        checkpoint some run has).
    low, high : int or None
        The 25th and 75th percentiles over runs (lower ones), world steps;
        ``high`` None when more than a quarter of the runs never transitioned.
    transitioned : int
        Runs that transitioned.
    runs : int
        Runs.
    """

    median: int
    low: int
    high: int | None
    transitioned: int
    runs: int

    def to_dict(self) -> dict:
        """``{"median", "lo", "hi", "transitioned", "runs"}`` (JSON-ready).

        Returns
        -------
        dict
        """
        return {"median": self.median, "lo": self.low, "hi": self.high,
                "transitioned": self.transitioned, "runs": self.runs}


@dataclass(frozen=True)
class Trajectory:
    """One condition's development: rates per checkpoint and its transition point.

    Attributes
    ----------
    condition : str
        The condition.
    steps : tuple of int
        The checkpoints, world steps of experience.
    correct : tuple of Rate
        Per checkpoint, the rate of choosing the target over all locations and
        runs, with its 95% interval (:func:`~mentaltrack.tasks.scoring.rate_interval`).
    agree_egocentric : tuple of Rate
        Per checkpoint, the agreement with the egocentric prediction over the
        non-occluded locations.
    run_transitions : tuple of int or None
        Each run's transition point (:func:`transition_step` on its own
        correct rate and interval, over the locations), None if it never
        transitioned.
    transition : Transition or None
        The runs' transition points, None when the median run never
        transitioned.
    pooled_transition : int or None
        :func:`transition_step` of the condition's rate over runs and
        locations (the interval over runs clear of the egocentric rate).
    n_runs : int
        Runs.
    experience : tuple of int
        Each run's experience, world steps it learnt for in all.
    """

    condition: str
    steps: tuple[int, ...]
    correct: tuple[Rate, ...]
    agree_egocentric: tuple[Rate, ...]
    run_transitions: tuple[int | None, ...]
    transition: Transition | None
    pooled_transition: int | None
    n_runs: int
    experience: tuple[int, ...]


def transition_step(steps: Sequence[int], rates: Sequence[Rate], threshold: float) -> int | None:
    """The first checkpoint from which a rate stays above a threshold, its interval clear of it.

    Parameters
    ----------
    steps : sequence of int
        The checkpoints, world steps (one per rate).
    rates : sequence of Rate
        The rate at each checkpoint, with its 95% interval.
    threshold : float
        The rate to clear (the egocentric rule's correct rate), in [0, 1].

    Returns
    -------
    int or None
        ``steps[c]`` for the smallest ``c`` such that ``rates[c'].low >
        threshold`` for every ``c' >= c``; None when the last checkpoint's
        interval does not clear it.
    """
    if len(steps) != len(rates) or not rates:
        raise ValueError(f"steps and rates must have the same non-zero length, got {len(steps)} "
                         f"and {len(rates)}")
    if not all(isinstance(r, Rate) for r in rates):
        raise TypeError("rates must be Rate objects")
    from mentaltrack.dynamics._validation import check_interval

    t = check_interval("threshold", threshold, 0.0, 1.0, closed=(True, True))
    at = None
    for c in range(len(rates) - 1, -1, -1):
        if rates[c].low > t:
            at = int(steps[c])
        else:
            break
    return at


def _quantile(values: Sequence[float], q: float) -> float:
    """The lower ``q``-quantile (a value of ``values``; ``inf`` for never)."""
    return float(np.quantile(np.asarray(values, dtype=float), q, method="inverted_cdf"))


def _trajectory(config: DevelopmentConfig, condition: str, units: Sequence[DevelopmentRun]
                ) -> Trajectory:
    scene = config.base.scene
    ego_rate = scene.egocentric_rate
    chosen = np.stack([u.chosen for u in units])  # (runs, checkpoints, locations)
    steps = units[0].steps
    summaries = [summarise_choices(chosen[:, c], scene.target, scene.egocentric_prediction,
                                   scene.occluded(), n_cups=scene.n_cups)
                 for c in range(len(steps))]
    correct = tuple(s.correct for s in summaries)
    per_run = tuple(transition_step(steps, [rate_interval(chosen[r, c][None] == scene.target)
                                            for c in range(len(steps))], ego_rate)
                    for r in range(len(units)))
    never = [math.inf if t is None else float(t) for t in per_run]
    median = _quantile(never, 0.5)
    transition = None
    if math.isfinite(median):
        high = _quantile(never, 0.75)
        transition = Transition(int(median), int(_quantile(never, 0.25)),
                                int(high) if math.isfinite(high) else None,
                                sum(t is not None for t in per_run), len(units))
    return Trajectory(
        condition=condition, steps=steps, correct=correct,
        agree_egocentric=tuple(s.agree_egocentric for s in summaries),
        run_transitions=per_run, transition=transition,
        pooled_transition=transition_step(steps, correct, ego_rate), n_runs=len(units),
        experience=tuple(int(u.training["experience"]) for u in units),
    )


@dataclass(frozen=True)
class DevelopmentResult:
    """The outcome of :func:`run_development`.

    Attributes
    ----------
    config : DevelopmentConfig
        The sweep.
    runs : tuple of DevelopmentRun
        Every (condition, run), by condition (in ``config.conditions``' order)
        then run.
    trajectories : dict of str to Trajectory
        Per condition.
    computed : tuple of (str, int)
        The (condition, run) units computed by this call (the others were
        loaded from the folder).
    seconds : float
        Wall time of the call, s.
    """

    config: DevelopmentConfig
    runs: tuple[DevelopmentRun, ...]
    trajectories: dict
    computed: tuple[tuple[str, int], ...]
    seconds: float

    def to_dict(self) -> dict:
        """The content of ``development.json``.

        Returns
        -------
        dict
            ``checkpoints`` (world steps), ``egocentric_rate_geometry``,
            ``chance``, ``test_stage``, ``conditions`` -- per condition
            ``correct`` and ``agree_egocentric`` (``{"mean", "lo", "hi"}``, one
            entry per checkpoint), ``transition_steps`` (:class:`Transition`
            as ``{"median", "lo", "hi", "transitioned", "runs"}``, or null),
            ``transition_pooled_steps``, ``run_transition_steps``, ``runs``,
            ``experience`` (``{"median", "min", "max"}`` world steps learnt),
            ``config_key`` and ``config`` (its
            :class:`~mentaltrack.tasks.ExperimentConfig`), and for ``staged``
            ``stage_starts`` (the mean experience at which each stage began)
            -- then ``config`` (this sweep's) and ``seconds``.
        """
        scene = self.config.base.scene
        out: dict[str, Any] = {
            "checkpoints": list(self.config.checkpoint_steps()),
            "egocentric_rate_geometry": scene.egocentric_rate,
            "chance": 1.0 / scene.n_cups,
            "test_stage": TEST_STAGE,
            "conditions": {},
        }
        for name, t in self.trajectories.items():
            cfg = self.config.condition_config(name)
            exp = np.array(t.experience, dtype=float)
            out["conditions"][name] = {
                "correct": _rates(t.correct),
                "agree_egocentric": _rates(t.agree_egocentric),
                "transition_steps": None if t.transition is None else t.transition.to_dict(),
                "transition_pooled_steps": t.pooled_transition,
                "run_transition_steps": list(t.run_transitions),
                "runs": t.n_runs,
                "experience": {"median": float(np.median(exp)), "min": float(exp.min()),
                               "max": float(exp.max())},
                "config_key": cfg.key(),
                "config": cfg.to_dict(),
            }
            if name == "staged":
                starts = np.array([[tr["start"] for tr in u.training["trainings"]]
                                   for u in self.runs if u.condition == name], dtype=float)
                out["conditions"][name]["stage_starts"] = {
                    f"stage{k}": float(np.mean(starts[:, i])) for i, k in enumerate(_STAGES)}
        out["config"] = self.config.to_dict()
        out["seconds"] = self.seconds
        return out

    def to_csv(self) -> str:
        """The content of ``development.csv``: one row per (condition, run, checkpoint).

        Returns
        -------
        str
            Columns ``condition, run, checkpoint, steps, correct,
            agree_egocentric``: the run's correct rate over all locations and
            its egocentric agreement over the non-occluded ones.
        """
        scene = self.config.base.scene
        keep = ~scene.occluded()
        ego = scene.egocentric_prediction
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["condition", "run", "checkpoint", "steps", "correct", "agree_egocentric"])
        for u in self.runs:
            for c, s in enumerate(u.steps):
                ch = u.chosen[c]
                w.writerow([u.condition, u.run, c, s, repr(float((ch == scene.target).mean())),
                            repr(float((ch[keep] == ego[keep]).mean()))])
        return buf.getvalue()


def _rates(rates: Sequence[Rate]) -> dict:
    return {"mean": [r.mean for r in rates], "lo": [r.low for r in rates],
            "hi": [r.high for r in rates]}


def _unit_path(config: DevelopmentConfig, condition: str, run: int) -> str:
    return f"development/{config.unit_key(condition)}/{condition}-run{run}.json"


def _binding(config: DevelopmentConfig, condition: str, run: int) -> dict:
    """What a unit is bound to, the learned tracker's version included (another
    version's unit is recomputed)."""
    return {"key": config.unit_key(condition), "condition": condition, "run": int(run),
            "version": LIBRARY_VERSIONS[_TRACKER]}


def _damaged(store: Store, config: DevelopmentConfig, condition: str, run: int, reason: str
             ) -> None:
    path = store.root / _unit_path(config, condition, run)
    warnings.warn(DamagedFileWarning(f"{path}: {reason}; it is recomputed"), stacklevel=3)


def _load_units(store: Store, config: DevelopmentConfig, wanted: Sequence[tuple[str, int]]
                ) -> dict:
    """The intact units among ``wanted``; damaged ones are left out (warned), to be recomputed."""
    scene = config.base.scene
    steps = config.checkpoint_steps()
    found = {}
    for name, r in wanted:
        content = store.read_json(_unit_path(config, name, r), _UNIT_KIND,
                                  _binding(config, name, r), version=_UNIT_VERSION)
        if content is None:
            continue
        try:
            unit = DevelopmentRun.from_dict(content, steps=steps, n_locations=scene.n_locations,
                                            n_cups=scene.n_cups)
        except ValueError as exc:
            _damaged(store, config, name, r, f"is not a valid development unit ({exc})")
            continue
        if (unit.condition, unit.run) != (name, r):
            _damaged(store, config, name, r, f"holds the unit of {(unit.condition, unit.run)}")
            continue
        found[(name, r)] = unit
    return found


def _check_arguments(config: Any, out: Any, n_jobs: Any, backend: Any, progress: Any
                     ) -> int | None:
    """Every check of :func:`run_development`, before any work: ``n_jobs``."""
    if not isinstance(config, DevelopmentConfig):
        raise TypeError(f"config must be a DevelopmentConfig, got {type(config).__name__}")
    if n_jobs is not None:
        n_jobs = check_int("n_jobs", n_jobs)
        if n_jobs == 0:
            raise ValueError("n_jobs must be a non-zero integer (-1 for all cores), got 0")
    if backend is not None and not isinstance(backend, str):
        raise TypeError(f"backend must be a str or None, got {backend!r}")
    if not isinstance(progress, (bool, np.bool_)):
        raise TypeError(f"progress must be a bool, got {progress!r}")
    if out is not None and not isinstance(out, Store):
        check_output_dir(out, create=False)
    configs = [config.condition_config(n) for n in config.conditions]
    for cfg in configs:
        resolve_specs(cfg)
    check_resources(configs, out.root if isinstance(out, Store) else out)
    return n_jobs


def run_development(
    config: DevelopmentConfig | None = None,
    out: str | os.PathLike | Store | None = None,
    *,
    n_jobs: int | None = None,
    backend: str | None = None,
    progress: bool = False,
) -> DevelopmentResult:
    """Every condition's development: train with checkpoints, test, score.

    Parameters
    ----------
    config : DevelopmentConfig, optional
        The sweep (default ``DevelopmentConfig()``: 10 runs, every condition).
    out : str, path-like or Store, optional
        Output folder (or its open store): each finished (condition, run) is
        kept in ``out/development/<unit key>/`` and reused by a later call;
        without it nothing is written. The folder is locked for the call.
    n_jobs : int, optional
        Parallel jobs; default all local cores (``-1``), or what an enclosing
        ``joblib.parallel_config`` says when ``backend`` is None.
    backend : str, optional
        A joblib backend (``"loky"``, ``"threading"``, ``"dask"``).
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    DevelopmentResult

    Raises
    ------
    ValueError, TypeError
        For a bad argument, or a sweep too large for this machine, before
        anything is created.

    Notes
    -----
    Jobs: each condition's runs are trained in batches (at least 4 runs, at
    most 16, as many batches as jobs), each batch followed by its test trips.
    Units are written by the calling process as they arrive, so an interrupted
    call keeps every finished one, and a rerun computes only what is missing
    and gives the same result bit for bit. A damaged unit is recomputed with a
    :class:`~mentaltrack.tasks.store.DamagedFileWarning`. The unit keys cover
    the configuration and the library's version, not the code.
    """
    t0 = time.perf_counter()
    config = DevelopmentConfig() if config is None else config
    n_jobs = _check_arguments(config, out, n_jobs, backend, progress)
    if out is None:
        return _sweep(config, None, n_jobs, backend, progress, t0)
    with Store.open(out.root if isinstance(out, Store) else out) as store:
        return _sweep(config, store, n_jobs, backend, progress, t0)


def _sweep(config: DevelopmentConfig, store: Store | None, n_jobs: int | None,
           backend: str | None, progress: bool, t0: float) -> DevelopmentResult:
    """The sweep of :func:`run_development`, its arguments checked."""
    import joblib
    from tqdm import tqdm

    wanted = [(n, r) for n in config.conditions for r in range(config.base.runs)]
    done: dict = {} if store is None else _load_units(store, config, wanted)
    missing = [w for w in wanted if w not in done]
    computed: list[tuple[str, int]] = []
    caller = os.getpid()
    ctx = joblib.parallel_config(backend=backend) if backend is not None else nullcontext()
    with ctx:
        jobs_n = n_jobs if n_jobs is not None else -1
        width = max(1, int(joblib.effective_n_jobs(jobs_n)))
        # the longest trainings first: the gradual and staged conditions
        order = sorted(config.conditions, key=lambda n: n not in ("gradual", "staged"))
        tasks = []
        for name in order:
            runs = [r for n, r in missing if n == name]
            for chunk in (_chunks(runs, width) if runs else []):
                tasks.append(joblib.delayed(_job)(config, name, chunk, caller))
        with tqdm(total=len(missing), desc="mentaltrack develop", unit="run",
                  disable=not progress, leave=False) as bar:
            if tasks:
                parallel = joblib.Parallel(n_jobs=jobs_n, return_as="generator_unordered")
                for units in parallel(tasks):
                    for unit in units:
                        key = (unit.condition, unit.run)
                        if store is not None:
                            store.write_json(_unit_path(config, *key), _UNIT_KIND,
                                             _binding(config, *key), unit.to_dict(),
                                             version=_UNIT_VERSION)
                        done[key] = unit
                        computed.append(key)
                        bar.update(1)
    units = tuple(done[w] for w in wanted)
    trajectories = {name: _trajectory(config, name, [u for u in units if u.condition == name])
                    for name in config.conditions}
    rank = {w: i for i, w in enumerate(wanted)}
    return DevelopmentResult(config, units, trajectories,
                             tuple(sorted(computed, key=rank.__getitem__)),
                             time.perf_counter() - t0)


# ============================================================== 4. the outputs
#: Line markers of the conditions (greyscale-safe), in the order of DEVELOPMENT_CONDITIONS.
_MARKERS = ("o", "s", "^", "v", "D", "P")


def _style(name: str) -> dict:
    from mentaltrack.tasks.figures import TRACKER_COLOURS

    i = DEVELOPMENT_CONDITIONS.index(name)
    return {"color": TRACKER_COLOURS[i % len(TRACKER_COLOURS)], "marker": _MARKERS[i],
            "linestyle": "--" if name.endswith("-still") else "-"}


def _check_result(result: Any) -> DevelopmentResult:
    if not isinstance(result, DevelopmentResult):
        raise TypeError(f"result must be a DevelopmentResult, got {type(result).__name__}")
    return result


def figure_development(result: DevelopmentResult, *, fig: Any = None) -> Any:
    """Correct rate and egocentric agreement against experience, one line per condition.

    Parameters
    ----------
    result : DevelopmentResult
        What :func:`run_development` returned.
    fig : matplotlib.figure.Figure or matplotlib.figure.SubFigure, optional
        Where to draw the two panels (default: a new figure, 10 x 4.4 in).

    Returns
    -------
    matplotlib.figure.Figure
        Left: the correct rate (target chosen, all locations) at each
        checkpoint, the mean over runs with its 95% interval as a band, the
        egocentric rule's correct rate (dashed) and chance (dotted) drawn;
        the pooled transition point of each condition that has one is
        marked on the axis, and the experience at which the median run
        stopped learning by a triangle at the top. Right: the agreement with the egocentric
        prediction (non-occluded locations). Experience on a symmetric-log
        axis (linear below the first checkpoint, so that checkpoint 0 shows).
        Colours from the Okabe-Ito palette, a marker per condition, dashed
        lines for the ``still`` gaze. No title.
    """
    result = _check_result(result)
    from mentaltrack.tasks.figures import _CHANCE_STYLE, _EGO_STYLE, _target_figure

    root, where = _target_figure(fig, 10.0, 4.4)
    axes = where.subplots(1, 2, sharex=True)
    scene = result.config.base.scene
    ego, chance = scene.egocentric_rate, 1.0 / scene.n_cups
    for ax, what, label in ((axes[0], "correct", "correct (target chosen, all locations)"),
                            (axes[1], "agree_egocentric",
                             "agreement with the egocentric prediction\n(non-occluded locations)")):
        for name, t in result.trajectories.items():
            rates = getattr(t, what)
            x = np.array(t.steps, dtype=float)
            st = _style(name)
            ax.fill_between(x, [r.low for r in rates], [r.high for r in rates],
                            color=st["color"], alpha=0.10, linewidth=0)
            ax.plot(x, [r.mean for r in rates], markersize=4, markeredgecolor="black",
                    markeredgewidth=0.4, label=name, **st)
            if what == "correct" and t.pooled_transition is not None:
                ax.plot([t.pooled_transition], [0.0], marker=st["marker"], color=st["color"],
                        markersize=8, markeredgecolor="black", clip_on=False, linestyle="none")
            # where the median run stopped learning: the line is flat from there on
            ax.plot([float(np.median(t.experience))], [1.0], marker="v", color=st["color"],
                    markersize=7, markeredgecolor="black", markeredgewidth=0.4,
                    linestyle="none", clip_on=False)
        if what == "correct":
            ax.plot([], [], marker="v", color="white", markeredgecolor="black", linestyle="none",
                    label="learning stopped (median run)")
            ax.axhline(ego, label=f"egocentric rule correct, over all {scene.n_locations} "
                       f"locations ({ego:.0%})", **_EGO_STYLE)
            ax.axhline(chance, label=f"chance (1/{scene.n_cups})", **_CHANCE_STYLE)
        ax.set_xscale("symlog", linthresh=result.config.first_checkpoint, linscale=0.5)
        ax.set_xlim(0, result.config.budget() * 1.05)
        ax.set_ylim(0, 1.02)
        ax.set_ylabel(label, fontsize=9)
        ax.set_xlabel("experience (world steps of learning; symmetric-log axis)", fontsize=9)
        ax.grid(alpha=0.25)
    handles, labels = axes[0].get_legend_handles_labels()
    where.legend(handles, labels, loc="outside lower center", ncols=4, fontsize=8, frameon=False)
    return root


def figure_transitions(result: DevelopmentResult, *, ax: Any = None) -> Any:
    """The transition point of each condition, with its spread over runs.

    Parameters
    ----------
    result : DevelopmentResult
        What :func:`run_development` returned.
    ax : matplotlib.axes.Axes, optional
        Axes to draw into (default: a new figure, 6.4 x 3.6 in).

    Returns
    -------
    matplotlib.figure.Figure
        One row per condition: the median run's transition (a large marker)
        with the interquartile range over runs (a bar; to the budget's edge,
        with an arrow, when more than a quarter never transition), each run's
        own (small dots), the pooled transition (a cross), "never" where the
        median run never transitions, and the range of experience at which
        the runs stopped learning (a grey line). Experience on a log axis. No
        title.
    """
    result = _check_result(result)
    from mentaltrack.tasks.figures import _target_axes

    fig, ax = _target_axes(ax, 6.4, 3.6)
    names = list(result.trajectories)
    budget = float(result.config.budget())
    lo_edge = max(1.0, result.config.first_checkpoint / 2)
    for y, name in enumerate(names):
        t = result.trajectories[name]
        st = _style(name)
        # when the runs stopped learning (no transition can come after)
        exp = np.maximum(np.array(t.experience, dtype=float), lo_edge)
        ax.plot([exp.min(), exp.max()], [y + 0.32, y + 0.32], color="#999999", linewidth=1.5,
                solid_capstyle="butt", label="learning stopped (runs' range)" if y == 0 else None)
        runs = [s for s in t.run_transitions if s is not None]
        if runs:
            ax.plot(np.maximum(runs, lo_edge), np.full(len(runs), y + 0.18), ".",
                    color=st["color"], markersize=4, alpha=0.8)
        if t.transition is None:
            ax.annotate(f"median run: never ({len(runs)} of {t.n_runs} runs transitioned)",
                        (budget, y - 0.2), ha="right", va="center", fontsize=8)
        else:
            tr = t.transition
            hi = budget if tr.high is None else tr.high
            ax.plot([max(tr.low, lo_edge), max(hi, lo_edge)], [y, y], color=st["color"],
                    linewidth=3, alpha=0.6, solid_capstyle="butt")
            ax.plot([max(tr.median, lo_edge)], [y], marker=st["marker"], color=st["color"],
                    markersize=9, markeredgecolor="black", linestyle="none")
            if tr.high is None:
                ax.annotate("", (budget, y), (budget / 3, y),
                            arrowprops={"arrowstyle": "->", "color": st["color"]})
        if t.pooled_transition is not None:
            ax.plot([max(t.pooled_transition, lo_edge)], [y - 0.18], "x", color="black",
                    markersize=6)
    ax.set_xscale("log")
    ax.set_xlim(lo_edge / 1.5, budget * 1.5)
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_ylim(len(names) - 0.5, -0.5)
    ax.set_xlabel("transition point (world steps of experience): median run, quartiles, runs "
                  "(dots), pooled (x)", fontsize=8)
    ax.grid(axis="x", alpha=0.25)
    ax.legend(fontsize=7, loc="upper left", frameon=False)
    return fig


def write_development(result: DevelopmentResult, out: str | os.PathLike | Store) -> dict:
    """Write ``development.json``, ``development.csv``, ``development.png`` and ``conditions.png``.

    Parameters
    ----------
    result : DevelopmentResult
        What :func:`run_development` returned.
    out : str, path-like or Store
        Output folder (created if missing), or its open store.

    Returns
    -------
    dict
        The content of ``development.json``. The four files are published
        together with their manifest ``develop.manifest.json``, written last
        (:meth:`Store.commit <mentaltrack.tasks.store.Store.commit>`).
    """
    result = _check_result(result)
    from mentaltrack.tasks.figures import save_figure

    data = result.to_dict()
    with Store.open(out.root if isinstance(out, Store) else out) as store:
        with store.commit("develop") as commit:
            save_figure(figure_development(result), commit.folder / "development.png")
            save_figure(figure_transitions(result), commit.folder / "conditions.png")
            commit.write("development.csv", result.to_csv())
            commit.write("development.json", json.dumps(data, indent=1, sort_keys=True) + "\n")
    return data


def develop(
    config: DevelopmentConfig | None = None,
    out: str | os.PathLike = "mentaltrack-out",
    *,
    n_jobs: int | None = None,
    backend: str | None = None,
    progress: bool = False,
) -> DevelopmentResult:
    """The whole ``mentaltrack develop``: :func:`run_development`, then :func:`write_development`.

    Parameters
    ----------
    config : DevelopmentConfig, optional
        Default ``DevelopmentConfig()`` (10 runs, every condition).
    out : str or path-like
        Output folder: ``development.json``, ``development.csv``,
        ``development.png``, ``conditions.png``, ``develop.manifest.json`` and
        ``development/``. It is locked for the call.
    n_jobs : int, optional
        Parallel jobs (default all local cores).
    backend : str, optional
        joblib backend.
    progress : bool
        Show a progress bar.

    Returns
    -------
    DevelopmentResult
        ``seconds`` (and ``development.json``'s) is the wall time of the call
        up to the writing of the outputs.

    Raises
    ------
    ValueError, TypeError
        For a bad argument or a sweep too large for this machine, before
        anything is created.
    FolderInUseError
        When another process holds the folder
        (:class:`~mentaltrack.tasks.store.FolderInUseError`).
    """
    t0 = time.perf_counter()
    config = DevelopmentConfig() if config is None else config
    _check_arguments(config, out, n_jobs, backend, progress)  # before creating anything
    with Store.open(out) as store:
        result = run_development(config, store, n_jobs=n_jobs, backend=backend,
                                 progress=progress)
        result = dataclasses.replace(result, seconds=time.perf_counter() - t0)
        write_development(result, store)
    return result
