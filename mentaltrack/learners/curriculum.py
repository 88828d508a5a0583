"""The developmental stages trained independently, as a curriculum, or all at once.

:func:`train_stages` generates each stage's experience and trains the networks
of every (stage, seed) with one :class:`~mentaltrack.learners.DistalTeacher`:

``"independent"``
    Every stage from fresh weights, all stages and seeds in *one* batch.
``"curriculum"``
    Stage 1, then stage 2 starting from each run's stage-1 networks, then
    stage 3 from stage 2 (the paper's development; each stage on its own new
    experience).
``"all_at_once"``
    Only stage 3 -- every ability from the start -- from fresh weights: the
    comparison a follow-up report of the same group draws (learning was easier
    staged than all at once).

Each (stage, seed) draws its experience and its training streams from
``derived_seed(seed, 100 + stage)``, so a run's networks do not depend on which
other runs are trained, nor on ``n_jobs`` (runs split over processes with
joblib).

``learning="online"`` trains each stage in a
:class:`~mentaltrack.learners.online.World` instead (the robot learns from
its own behaviour); ``learning="scripted"`` (default) on experience generated
beforehand.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics import RobotModel, stage
from mentaltrack.dynamics._validation import check_int, check_interval
from mentaltrack.learners.experience import (
    ExperienceConfig,
    as_seed_sequences,
    derived_seed,
    generate_experience,
)
from mentaltrack.learners.models import LearnedPair
from mentaltrack.learners.online import OnlineExperience, World
from mentaltrack.learners.training import DistalTeacher, PhaseResult, TrainingResult
from mentaltrack.sensors import Camera, Odometry

__all__ = ["SCHEDULES", "StageTraining", "train_stages", "stage_seed"]

#: Values of ``train_stages(schedule=...)``.
SCHEDULES: tuple[str, ...] = ("independent", "curriculum", "all_at_once")


def stage_seed(seed: np.random.SeedSequence, number: int) -> np.random.SeedSequence:
    """The stream of one stage of one run: ``derived_seed(seed, 100 + number)``.

    Parameters
    ----------
    seed : numpy.random.SeedSequence
        The run's seed.
    number : int
        Stage number.

    Returns
    -------
    numpy.random.SeedSequence
    """
    return derived_seed(seed, 100 + check_int("number", number, minimum=0))


@dataclass(frozen=True)
class StageTraining:
    """The networks of every (stage, seed), and how training went.

    Attributes
    ----------
    schedule : str
        One of :data:`SCHEDULES`.
    stages : tuple of int
        Stages trained, in training order.
    n_seeds : int
        Runs per stage.
    pairs : dict of int to tuple of LearnedPair
        ``pairs[k][i]``: the networks of stage ``k``, seed ``i``.
    results : dict of int to TrainingResult
        Training facts per stage (arrays over the seeds).
    experience_time : float
        Seconds spent generating experience (summed over jobs; online, the
        world's simulation is part of training).
    training_time : float
        Seconds spent training (summed over jobs).
    wall_time : float
        Seconds for the whole call.
    cpu_time : float
        CPU seconds of the busiest job (what the call takes on idle cores,
        without process start-up).
    """

    schedule: str
    stages: tuple[int, ...]
    n_seeds: int
    pairs: dict
    results: dict
    experience_time: float
    training_time: float
    wall_time: float
    cpu_time: float

    def steps(self) -> np.ndarray:
        """Training steps taken, shape (n_stages, n_seeds, 2) (forward, inverse).

        Returns
        -------
        numpy.ndarray of int
        """
        return np.stack([self.results[k].steps for k in self.stages])


def _data(model: RobotModel, abilities: Any, seeds: list, config: Any, camera: Camera | None,
          odometry: Odometry | None) -> Any:
    """The experience of a batch: a World to act in (online) or recorded (scripted)."""
    if isinstance(config, OnlineExperience):
        # (World's defaults, spelt out: its fields are typed as once built, never None)
        return World(model, abilities, seeds, config,
                     camera=Camera(model) if camera is None else camera,
                     odometry=Odometry() if odometry is None else odometry)
    return generate_experience(model, abilities, seeds, config, camera=camera,
                               odometry=odometry)


def _chunk_train(model: RobotModel, seeds: tuple, stages: tuple[int, ...], schedule: str,
                 teacher: DistalTeacher, config: Any, camera: Camera | None,
                 odometry: Odometry | None, body_share: float) -> tuple:
    c0 = time.process_time()
    pairs: dict[int, tuple[LearnedPair, ...]] = {}
    results: dict[int, TrainingResult] = {}
    t_exp = t_fit = 0.0
    if schedule == "independent":
        runs = [(k, s) for k in stages for s in seeds]
        t0 = time.perf_counter()
        exp = _data(model, [stage(k, body_share=body_share) for k, _ in runs],
                    [stage_seed(s, k) for k, s in runs], config, camera, odometry)
        t_exp += time.perf_counter() - t0
        teacher.fit(exp)
        t_fit += teacher.fit_time_
        n = len(seeds)
        for i, k in enumerate(stages):
            idx = list(range(i * n, (i + 1) * n))
            pairs[k] = tuple(teacher.pairs_[j] for j in idx)
            results[k] = teacher.result_.select(idx)
        return pairs, results, t_exp, t_fit, time.process_time() - c0
    prev: tuple[LearnedPair, ...] | None = None
    for k in stages:
        t0 = time.perf_counter()
        exp = _data(model, stage(k, body_share=body_share), [stage_seed(s, k) for s in seeds],
                    config, camera, odometry)
        t_exp += time.perf_counter() - t0
        teacher.fit(exp, init=prev if schedule == "curriculum" else None)
        t_fit += teacher.fit_time_
        pairs[k] = teacher.pairs_
        results[k] = teacher.result_
        prev = teacher.pairs_
    return pairs, results, t_exp, t_fit, time.process_time() - c0


def _cat_phase(parts: list[PhaseResult]) -> PhaseResult:
    return PhaseResult(
        np.concatenate([p.steps for p in parts]), np.concatenate([p.converged for p in parts]),
        np.concatenate([p.final_error for p in parts]), np.concatenate([p.curve for p in parts]),
        parts[0].record_every, float(max(p.wall_time for p in parts)),
    )


def train_stages(
    model: RobotModel,
    seeds: Any,
    *,
    stages: Sequence[int] = (1, 2, 3),
    schedule: str = "curriculum",
    teacher: DistalTeacher | None = None,
    config: ExperienceConfig | OnlineExperience | None = None,
    camera: Camera | None = None,
    odometry: Odometry | None = None,
    body_share: float = 0.5,
    n_jobs: int = 1,
) -> StageTraining:
    """Train the networks of every developmental stage for several seeds.

    Parameters
    ----------
    model : RobotModel
        The robot and cups.
    seeds : int, numpy.random.SeedSequence, or sequence of those
        One seed per run.
    stages : sequence of int
        Stages to train, from (1, 2, 3); ignored by ``"all_at_once"``, which
        trains stage 3 only.
    schedule : {"independent", "curriculum", "all_at_once"}
        How the stages relate (module docstring).
    teacher : DistalTeacher, optional
        Hyperparameters (default ``DistalTeacher()``); copies of it are
        fitted, it is left unchanged.
    config : ExperienceConfig or OnlineExperience, optional
        Experience of every stage: recorded beforehand (an ``ExperienceConfig``,
        default ``ExperienceConfig()``: the scripted loop) or met online (an
        ``OnlineExperience``: each stage learns in a
        :class:`~mentaltrack.learners.online.World`).
    camera : Camera, optional
        Camera of the experience (default ``Camera(model)``).
    odometry : Odometry, optional
        Actuation noise (default ``Odometry()``).
    body_share : float
        Synergy share of the turret in stages 2-3, in [0, 1].
    n_jobs : int
        Processes (joblib) to split the seeds over; the result does not
        depend on it.

    Returns
    -------
    StageTraining
    """
    t0 = time.perf_counter()
    if not isinstance(model, RobotModel):
        raise TypeError(f"model must be a RobotModel, got {type(model).__name__}")
    ss = as_seed_sequences(seeds)
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")
    if schedule == "all_at_once":
        order: tuple[int, ...] = (3,)
    else:
        if isinstance(stages, (str, bytes)) or not isinstance(stages, Sequence):
            raise TypeError(f"stages must be a sequence of 1, 2, 3, got {stages!r}")
        got = [check_int("stages", k) for k in stages]
        if not got or len(set(got)) != len(got) or not set(got) <= {1, 2, 3}:
            raise ValueError(f"stages must be distinct values from (1, 2, 3), got {stages!r}")
        order = tuple(sorted(got))
    teacher = DistalTeacher() if teacher is None else teacher
    if not isinstance(teacher, DistalTeacher):
        raise TypeError(f"teacher must be a DistalTeacher, got {type(teacher).__name__}")
    config = ExperienceConfig() if config is None else config
    if not isinstance(config, (ExperienceConfig, OnlineExperience)):
        raise TypeError(f"config must be an ExperienceConfig or an OnlineExperience, got "
                        f"{type(config).__name__}")
    check_interval("body_share", body_share, 0.0, 1.0, closed=(True, True))
    n_jobs = check_int("n_jobs", n_jobs, minimum=1)
    n_jobs = min(n_jobs, len(ss))
    chunks = [tuple(ss[i::n_jobs]) for i in range(n_jobs)]
    positions = [list(range(i, len(ss), n_jobs)) for i in range(n_jobs)]
    args = (order, schedule)
    clones = [DistalTeacher(**teacher.get_params()) for _ in chunks]
    if n_jobs == 1:
        outs = [_chunk_train(model, chunks[0], *args, clones[0], config, camera, odometry,
                             body_share)]
    else:
        from joblib import Parallel, delayed

        outs = Parallel(n_jobs=n_jobs)(
            delayed(_chunk_train)(model, c, *args, t, config, camera, odometry, body_share)
            for c, t in zip(chunks, clones, strict=True)
        )
    pairs: dict[int, tuple[LearnedPair, ...]] = {}
    results: dict[int, TrainingResult] = {}
    inverse = np.argsort(np.concatenate(positions))
    for k in order:
        flat = [p for out in outs for p in out[0][k]]
        pairs[k] = tuple(flat[i] for i in inverse)
        fwd = _cat_phase([out[1][k].forward for out in outs])
        inv = _cat_phase([out[1][k].inverse for out in outs])
        ns = np.concatenate([out[1][k].n_samples for out in outs])
        runs = inverse.tolist()
        results[k] = TrainingResult(fwd.select(runs), inv.select(runs), ns[inverse])
    return StageTraining(
        schedule, order, len(ss), pairs, results,
        float(sum(o[2] for o in outs)), float(sum(o[3] for o in outs)),
        time.perf_counter() - t0, float(max(o[4] for o in outs)),
    )
