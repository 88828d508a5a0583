"""The sweep of an experiment: train, test and score every (tracker, stage, run).

:func:`run_experiment` carries out an :class:`~mentaltrack.tasks.config.ExperimentConfig`:

1. every tracker that learns (the Jordan--Rumelhart ``learned`` tracker) is
   trained, per run and per stage, following the curriculum, batched over runs
   (the learners guarantee that a batch gives each run exactly the weights it
   gets alone);
2. every (tracker, stage, run) is one independent *test trip* round the
   circle of locations without vision (:func:`evaluate_run`, on
   :func:`~mentaltrack.tasks.protocol.mental_tracking_trip`), run as a joblib
   job -- on the local cores by default, on a cluster with joblib's Dask or
   Ray backend;
3. the choices are scored (:mod:`mentaltrack.tasks.scoring`) into an
   :class:`~mentaltrack.tasks.results.ExperimentResult`.

With an output folder, each finished (tracker, stage, run) is written to the
folder's :class:`~mentaltrack.tasks.store.Store` as soon as it is done; a rerun
loads those and computes only what is missing, and gives the same result bit
for bit.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from contextlib import nullcontext
from typing import Any

import numpy as np

from mentaltrack.dynamics._validation import check_int
from mentaltrack.tasks.config import (
    ExperimentConfig,
    instruments,
    json_ready,
    run_seed,
    stage_abilities,
)
from mentaltrack.tasks.protocol import mental_tracking_trip
from mentaltrack.tasks.registry import BuildContext, TrackerSpec, TrainContext, resolve_specs
from mentaltrack.tasks.results import ExperimentResult
from mentaltrack.tasks.scoring import choose, summarise_choices
from mentaltrack.tasks.store import RunRecord, Store, Trained
from mentaltrack.trackers.base import MentalTracker

__all__ = [
    "evaluate_run",
    "run_experiment",
]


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
    camera, odometry = instruments(config)
    ctx = BuildContext(
        config, abilities, k, r, camera, odometry, model,
        dict(config.tracker_options.get(spec.name, {})),
        rng=np.random.default_rng(run_seed(config, spec.name, k, r, purpose="build")),
        dt=config.robot.dt,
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
            t = Trained(t.model, json_ready(dict(t.info), "Trained.info"))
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


#: little more than one run, so small sweeps train in one batch.
_MIN_BATCH = 4


def _chunks(items: Sequence, n: int) -> list[tuple]:
    n = max(1, min(n, len(items) // _MIN_BATCH))
    return [tuple(items[i::n]) for i in range(n)]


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
    available = resolve_specs(config, specs)
    if n_jobs is not None:
        n_jobs = check_int("n_jobs", n_jobs)
        if n_jobs == 0:
            raise ValueError("n_jobs must be a non-zero integer (-1 for all cores), got 0")
    if backend is not None and not isinstance(backend, str):
        raise TypeError(f"backend must be a str or None, got {backend!r}")
    if not isinstance(progress, (bool, np.bool_)):
        raise TypeError(f"progress must be a bool, got {progress!r}")
    store = None if out is None else Store.open(out, config)

    wanted = [(n, k, r) for n in config.trackers for k in config.stages for r in range(config.runs)]
    done: dict = {}
    if store is not None:
        done = store.load_records(wanted)
        store.open_runs()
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
                    cached = {} if store is None else store.load_models(name, keys)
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
                    if store is not None:
                        store.save_models(job["tracker"], job["trained"])
                    for rec in job["records"]:
                        key = (rec.tracker, rec.stage, rec.run)
                        if store is not None:
                            store.save_record(rec)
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
                chosen, scene.target, scene.egocentric_prediction, scene.occluded(),
                n_cups=scene.n_cups,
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
