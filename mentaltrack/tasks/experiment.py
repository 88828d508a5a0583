"""The sweep of an experiment: train, test and score every (tracker, stage, run).

:func:`run_experiment` carries out an :class:`~mentaltrack.tasks.config.ExperimentConfig`:

1. every tracker that learns (the Jordan--Rumelhart ``learned`` tracker) is
   trained, per run and per stage, following the curriculum, batched over runs
   (the learners guarantee that a batch gives each run exactly the weights it
   gets alone);
2. every (tracker, stage, run) is one independent *test trip* round the
   circle of locations without vision (:func:`evaluate_run`, on
   :func:`~mentaltrack.tasks.protocol.mental_tracking_trip`); the trips of
   one tracker and stage are stepped for a batch of runs at once
   (:func:`evaluate_runs`, exactly each run's result alone), one joblib job
   per batch -- on the local cores by default, on a cluster with joblib's
   Dask backend;
3. the choices are scored (:mod:`mentaltrack.tasks.scoring`) into an
   :class:`~mentaltrack.tasks.results.ExperimentResult`.

With an output folder, each finished (tracker, stage, run) is written to the
folder's :class:`~mentaltrack.tasks.store.Store` as soon as it is done; a rerun
loads those and computes only what is missing, and gives the same result bit
for bit. Before any work, the arguments are checked and the memory and disk
the sweep needs are estimated (:func:`estimate_resources`): a sweep this
machine cannot hold is refused with one line, before anything is created.
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from collections.abc import Mapping, Sequence
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mentaltrack.dynamics._validation import check_int
from mentaltrack.sensors import Camera, Odometry
from mentaltrack.tasks.config import (
    ExperimentConfig,
    instruments,
    json_ready,
    run_seed,
    stage_abilities,
)
from mentaltrack.tasks.protocol import mental_tracking_trips
from mentaltrack.tasks.registry import BuildContext, TrackerSpec, TrainContext, resolve_specs
from mentaltrack.tasks.results import ExperimentResult
from mentaltrack.tasks.scoring import choose
from mentaltrack.tasks.store import RunRecord, Store, Trained, check_output_dir
from mentaltrack.trackers.base import MentalTracker

__all__ = [
    "build_tracker",
    "evaluate_run",
    "evaluate_runs",
    "run_experiment",
    "ResourceEstimate",
    "estimate_resources",
    "check_resources",
]


def build_tracker(
    config: ExperimentConfig, spec: TrackerSpec, stage: int, run: int, model: Any = None
) -> tuple[MentalTracker, Camera, Odometry]:
    """The tracker of one (stage, run), built as the experiment builds it for a trip.

    Parameters
    ----------
    config : ExperimentConfig
        The experiment.
    spec : TrackerSpec
        The tracker to build.
    stage : int
        Stage number (1, 2 or 3).
    run : int
        Run index.
    model : object, optional
        The trained model for a learning tracker.

    Returns
    -------
    tracker : MentalTracker
        ``spec.build`` of the stage's abilities, the test's instruments and
        ``config.tracker_options[spec.name]``, with its own generator
        (``run_seed(config, name, stage, run, purpose="build")``).
    camera : Camera
        The test's camera.
    odometry : Odometry
        The test's actuation noise.

    Raises
    ------
    TypeError, ValueError
        For a bad argument, or a builder that does not return a
        :class:`~mentaltrack.trackers.MentalTracker` of the stage's abilities.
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
    return tracker, camera, odometry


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
        It is :func:`evaluate_runs` of one run.
    """
    k, (r,) = _check_run_arguments(config, spec, stage, [run])
    return evaluate_runs(config, spec, k, [r], None if model is None else [model],
                         None if training is None else [training])[0]


def _check_run_arguments(config: Any, spec: Any, stage: Any, runs: Any) -> tuple[int, list[int]]:
    if not isinstance(config, ExperimentConfig):
        raise TypeError(f"config must be an ExperimentConfig, got {type(config).__name__}")
    if not isinstance(spec, TrackerSpec):
        raise TypeError(f"spec must be a TrackerSpec, got {type(spec).__name__}")
    k = check_int("stage", stage)
    if k not in (1, 2, 3):
        raise ValueError(f"stage must be 1, 2 or 3, got {k}")
    if not isinstance(runs, (list, tuple)) or not runs:
        raise TypeError(f"runs must be a non-empty list or tuple of run indices, got {runs!r:.80}")
    name = "run" if len(runs) == 1 else "runs[{}]"
    checked = [check_int(name.format(i), r, minimum=0) for i, r in enumerate(runs)]
    if len(set(checked)) != len(checked):
        raise ValueError(f"runs must not repeat a run, got {checked}")
    return k, checked


def evaluate_runs(
    config: ExperimentConfig,
    spec: TrackerSpec,
    stage: int,
    runs: Sequence[int],
    models: Sequence[Any] | None = None,
    trainings: Sequence[dict | None] | None = None,
) -> tuple[RunRecord, ...]:
    """The test trips of one tracker at one stage for a batch of runs, stepped at once, scored.

    Parameters
    ----------
    config : ExperimentConfig
        The experiment.
    spec : TrackerSpec
        The tracker to build (one per run).
    stage : int
        Stage number (1, 2 or 3).
    runs : sequence of int
        Run indices (distinct, >= 0).
    models : sequence, optional
        The trained model of each run, for a learning tracker.
    trainings : sequence of dict or None, optional
        Training facts to keep in each run's record.

    Returns
    -------
    tuple of RunRecord
        One per run, in the order of ``runs``; each exactly (bit for bit) the
        record :func:`evaluate_run` gives for that run alone: the trips are
        :func:`~mentaltrack.tasks.protocol.mental_tracking_trips`, each run
        with its own tracker and its own random streams.
    """
    k, runs = _check_run_arguments(config, spec, stage, runs)
    for name, given in (("models", models), ("trainings", trainings)):
        if given is not None and (not isinstance(given, (list, tuple)) or len(given) != len(runs)):
            raise TypeError(f"{name} must be None or a list or tuple of {len(runs)} (one per run), "
                            f"got {given!r:.80}")
    models = [None] * len(runs) if models is None else list(models)
    trainings = [None] * len(runs) if trainings is None else list(trainings)
    trackers = []
    for r, model in zip(runs, models, strict=True):
        tracker, camera, odometry = build_tracker(config, spec, k, r, model)
        trackers.append(tracker)
    rngs = [np.random.default_rng(run_seed(config, spec.name, k, r)) for r in runs]
    scene = config.scene
    trips = mental_tracking_trips(
        trackers,
        scene,
        rngs,
        params=config.robot,
        camera=camera,
        odometry=odometry,
        steps_per_location=config.steps_per_location,
        vision=config.vision_during_move,
    )
    return tuple(_record(config, spec, k, r, trip, camera, training)
                 for r, trip, training in zip(runs, trips, trainings, strict=True))


def _record(config: ExperimentConfig, spec: TrackerSpec, k: int, r: int, trip: Any,
            camera: Any, training: dict | None) -> RunRecord:
    """The scored record of one trip."""
    scene = config.scene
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
) -> tuple[dict[tuple[int, int], tuple[Any, dict]], dict[tuple[int, int], tuple]]:
    """Train what ``want`` needs and ``cached`` lacks.

    Returns ``(models, new)``: ``models[(k, r)] = (model, training dict)`` for
    every wanted (stage tested, run), and ``new[(s, r)] = (arrays, meta, info)``
    the trainings made here (``s`` the stage trained, 0 for all at once),
    encoded by the spec's codec. Every model used -- for the test and as the
    next stage's start -- is ``decode(encode(model))``, exactly what a later
    call loads from the folder.
    """
    opts = dict(config.tracker_options.get(spec.name, {}))
    if spec.train is None:
        raise TypeError(f"tracker {spec.name!r} does not learn (its spec has no train)")
    codec = spec.model_codec
    have: dict[tuple[int, int], Trained] = dict(cached)
    new: dict[tuple[int, int], tuple] = {}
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
            info = json_ready(dict(t.info), "Trained.info")
            model, arrays, meta = codec.round_trip(t.model)
            have[(s, r)] = Trained(model, info)
            new[(s, r)] = (arrays, meta, info)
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
    caller: int | None = None,
) -> dict:
    """Train a batch of runs and test the (stage, run) pairs in ``want``, a stage at a time."""
    _exit_with_parent(caller)
    models, new = _train_chain(config, spec, want, cached)
    recs: list[RunRecord] = []
    for k in dict.fromkeys(k for k, _ in want):
        runs = [r for k2, r in want if k2 == k]
        recs += evaluate_runs(config, spec, k, runs, [models[(k, r)][0] for r in runs],
                              [models[(k, r)][1] for r in runs])
    return {"tracker": spec.name, "records": recs, "trained": new}


def _test_batch(config: ExperimentConfig, spec: TrackerSpec, k: int, runs: tuple[int, ...],
                caller: int | None = None) -> dict:
    """Test a batch of runs at one stage of a tracker that does not learn."""
    _exit_with_parent(caller)
    return {"tracker": spec.name, "records": list(evaluate_runs(config, spec, k, list(runs))),
            "trained": {}}


_WATCHING: list[int] = []  # the caller watched by this worker process (at most one)


def _exit_with_parent(caller: int | None) -> None:
    """In a worker process started by the caller, exit as soon as the caller dies.

    A process pool's workers (loky) otherwise outlive a caller killed with
    SIGKILL for minutes, holding its stdout. Only a direct child of the
    caller watches: not the caller itself, not a thread, not a remote worker.
    """
    if caller is None or os.getpid() == caller or _WATCHING or os.getppid() != caller:
        return
    _WATCHING.append(caller)

    def watch() -> None:
        while os.getppid() == caller:
            time.sleep(0.2)
        os._exit(1)

    threading.Thread(target=watch, name="mentaltrack-exit-with-parent", daemon=True).start()


#: little more than one run, so small sweeps train in one batch.
_MIN_BATCH = 4
#: At most this many runs in one training batch: it bounds a batch's memory
#: whatever the number of runs (a batch gives each run what it gets alone).
_MAX_BATCH = 16


def _chunks(items: Sequence, n: int) -> list[tuple]:
    n = max(1, min(n, len(items) // _MIN_BATCH), -(-len(items) // _MAX_BATCH))
    return [tuple(items[i::n]) for i in range(n)]


#: At most this many runs in one job of test trips (stepped at once,
#: :func:`evaluate_runs`): jobs worth starting, enough of them to keep every
#: core busy to the end, and a bounded loss when a sweep is interrupted.
_TRIP_BATCH = 8


def _trip_batches(runs: Sequence[int]) -> list[tuple[int, ...]]:
    """``runs`` in as few batches of at most :data:`_TRIP_BATCH` as can be, of equal sizes."""
    n = -(-len(runs) // _TRIP_BATCH)
    return [tuple(runs[i::n]) for i in range(n)]


# ---------------------------------------------------------------- resources
#: Estimated bytes kept in memory by the sweep per (tracker, stage, run), and
#: per location of it (measured: about 2.8 kB for a record of 20 locations).
_TRIP_MEMORY = (2048, 128)
#: Estimated bytes of a record file, and per location (about 4 kB at 20
#: locations, with a learning tracker's training facts).
_TRIP_DISK = (4096, 128)
#: Estimated bytes of a trained model file (the learned pair's: about 6 kB).
_MODEL_DISK = 16384


@dataclass(frozen=True)
class ResourceEstimate:
    """What a sweep needs, estimated before any work (:func:`estimate_resources`).

    Attributes
    ----------
    trips : int
        Test trips, one per (tracker, stage, run).
    trainings : int
        Trainings of learning trackers, one per (tracker, stage trained, run).
    memory_bytes : int
        Memory the records take in the calling process at the end, bytes.
    disk_bytes : int
        Size of the records and models written to an output folder, bytes.
    """

    trips: int
    trainings: int
    memory_bytes: int
    disk_bytes: int


def estimate_resources(
    config: ExperimentConfig, specs: Mapping[str, TrackerSpec] | None = None
) -> ResourceEstimate:
    """Estimate the memory and disk a sweep needs (without allocating any of it).

    Parameters
    ----------
    config : ExperimentConfig
        The experiment.
    specs : dict of str to TrackerSpec, optional
        Trackers beyond the library's, to tell which learn.

    Returns
    -------
    ResourceEstimate

    Notes
    -----
    The records of every trip are kept in memory until the sweep is scored;
    a training batch holds at most 16 runs whatever ``config.runs``, so its
    memory does not grow with the number of runs and is not counted.
    """
    available = resolve_specs(config, specs)
    trips = len(config.trackers) * len(config.stages) * config.runs
    per_run = {"staged": max(config.stages), "independent": len(config.stages),
               "all_at_once": 1}[config.curriculum]
    learners = sum(1 for n in config.trackers if available[n].train is not None)
    trainings = learners * per_run * config.runs
    n = config.scene.n_locations
    return ResourceEstimate(
        trips=trips,
        trainings=trainings,
        memory_bytes=trips * (_TRIP_MEMORY[0] + _TRIP_MEMORY[1] * n),
        disk_bytes=trips * (_TRIP_DISK[0] + _TRIP_DISK[1] * n) + trainings * _MODEL_DISK,
    )


def _bytes(n: float) -> str:
    """A size in the largest binary unit below it, e.g. ``'7.6 GiB'``."""
    units = ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB", "ZiB")
    i = 0
    while n >= 1024 and i < len(units) - 1:
        n /= 1024
        i += 1
    return f"{n:.0f} B" if i == 0 else f"{n:.1f} {units[i]}"


def _physical_memory() -> int | None:
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):  # pragma: no cover - not POSIX
        return None


def check_resources(
    config: ExperimentConfig | Sequence[ExperimentConfig],
    out: str | os.PathLike | None = None,
    specs: Mapping[str, TrackerSpec] | None = None,
) -> ResourceEstimate:
    """Refuse, before any work, a sweep this machine cannot hold.

    Parameters
    ----------
    config : ExperimentConfig or sequence of ExperimentConfig
        The experiment, or the experiments of one sweep (their needs add up:
        :func:`~mentaltrack.tasks.run_variants` keeps every result).
    out : str or path-like, optional
        The output folder (or where it will be created): the free space of
        its disk must hold the records and models.
    specs : dict of str to TrackerSpec, optional
        Trackers beyond the library's.

    Returns
    -------
    ResourceEstimate
        The estimate (summed over the experiments), when it fits.

    Raises
    ------
    ValueError
        Naming ``runs`` when the records would not fit in this machine's
        physical memory, or in the free space of ``out``'s disk.
    """
    if isinstance(config, ExperimentConfig):
        configs = [config]
    elif isinstance(config, Sequence) and not isinstance(config, str):
        configs = list(config)
    else:
        configs = []
    if not configs or not all(isinstance(c, ExperimentConfig) for c in configs):
        raise TypeError(f"config must be an ExperimentConfig or a sequence of them, got "
                        f"{config!r:.200}")
    parts = [estimate_resources(c, specs) for c in configs]
    est = ResourceEstimate(*(sum(getattr(e, f) for e in parts) for f in
                             ("trips", "trainings", "memory_bytes", "disk_bytes")))
    runs = configs[0].runs
    what = f"{runs} runs give {est.trips} test trips"
    mem = _physical_memory()
    if mem is not None and est.memory_bytes > mem:
        fit = max(1, runs * mem // max(est.memory_bytes, 1))
        raise ValueError(
            f"runs must be at most about {fit} on this machine, got {runs}: {what}, whose "
            f"records would take about {_bytes(est.memory_bytes)} of memory, and it has "
            f"{_bytes(mem)}"
        )
    if out is not None:
        p = Path(out).absolute()
        while not p.exists() and p != p.parent:
            p = p.parent
        try:
            free: int | None = shutil.disk_usage(p).free
        except OSError:
            free = None
        if free is not None and est.disk_bytes > free:
            fit = max(1, runs * free // max(est.disk_bytes, 1))
            raise ValueError(
                f"runs must be at most about {fit} for the free space of {str(out)!r}, got "
                f"{runs}: {what}, whose records and models would take about "
                f"{_bytes(est.disk_bytes)}, and {_bytes(free)} is free"
            )
    return est


def _check_arguments(
    config: Any,
    out: Any,
    specs: Mapping[str, TrackerSpec] | None,
    n_jobs: Any,
    backend: Any,
    progress: Any,
) -> tuple[dict[str, TrackerSpec], int | None]:
    """Every check of :func:`run_experiment`, before any work: ``(specs, n_jobs)``."""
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
    if out is not None and not isinstance(out, Store):
        check_output_dir(out, create=False)
    check_resources(config, out.root if isinstance(out, Store) else out, specs)
    return available, n_jobs


def run_experiment(
    config: ExperimentConfig,
    out: str | os.PathLike | Store | None = None,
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
    out : str, path-like or Store, optional
        Output folder (or its open :class:`~mentaltrack.tasks.store.Store`).
        Finished runs are kept in ``out/runs/<config.key()>/`` and reused by
        a later call; without it nothing is written. The folder is locked for
        the call: another process gets
        :class:`~mentaltrack.tasks.store.FolderInUseError`.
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

    Raises
    ------
    ValueError, TypeError
        For a bad argument, or a sweep too large for this machine
        (:func:`check_resources`), before anything is created.

    Notes
    -----
    Jobs: a vectorised training batch costs little more than one run, so
    each learning tracker is trained in as few batches of at most 16 runs (a
    batch's memory stays bounded) as can be when trackers that do not learn
    are in the sweep too; with learners alone, in as many batches as there
    are jobs, but not in batches of fewer than 4 runs. Each batch runs the
    whole curriculum and then its test trips. The trips of a tracker that
    does not learn are one job per stage and batch of at most 8 runs
    (:func:`evaluate_runs`), dispatched after the trainings: the trainings
    start first, and the trips fill the other workers and then every worker
    as the trainings end. Records are
    written by the calling process as results arrive, so an interrupted call
    keeps every finished run. Trained models are kept too (as arrays plus
    JSON, by the spec's :class:`~mentaltrack.tasks.store.ModelCodec`, in
    ``out/models/<config.training_key()>/<tracker>-model-stage<s>-run<r>.npz``,
    ``s = 0`` for all at once): a rerun trains only what is missing, and
    variants that differ only in the test share their training. A damaged
    record or model is recomputed with a
    :class:`~mentaltrack.tasks.store.DamagedFileWarning`. Records and models
    are bound to the tracker's :attr:`TrackerSpec.version
    <mentaltrack.tasks.TrackerSpec.version>` (by default, for a user's
    tracker, a hash of its code): those of another version are recomputed,
    with one :class:`~mentaltrack.tasks.store.StaleFileWarning` per tracker.
    Worker processes exit when the calling process dies.
    """
    t0 = time.perf_counter()
    available, n_jobs = _check_arguments(config, out, specs, n_jobs, backend, progress)
    if out is None:
        return _sweep(config, None, available, n_jobs, backend, progress, t0)
    with Store.open(out.root if isinstance(out, Store) else out) as store:
        return _sweep(config, store, available, n_jobs, backend, progress, t0)


def _sweep(
    config: ExperimentConfig,
    store: Store | None,
    available: Mapping[str, TrackerSpec],
    n_jobs: int | None,
    backend: str | None,
    progress: bool,
    t0: float,
) -> ExperimentResult:
    """The sweep of :func:`run_experiment`, its arguments checked."""
    wanted = [(n, k, r) for n in config.trackers for k in config.stages for r in range(config.runs)]

    import joblib
    from tqdm import tqdm

    ctx = joblib.parallel_config(backend=backend) if backend is not None else nullcontext()
    computed: list[tuple[str, int, int]] = []
    caller = os.getpid()
    # stale records and models: one warning per tracker, before any work
    loading = nullcontext() if store is None else store.batch_stale_warnings()
    with ctx:
        with loading:
            done: dict = {}
            if store is not None:
                done = store.load_records(config, wanted,
                                          {n: available[n].version for n in config.trackers})
            missing = [w for w in wanted if w not in done]
            jobs_n = n_jobs if n_jobs is not None else -1
            width = max(1, int(joblib.effective_n_jobs(jobs_n)))
            tasks, trips = [], []  # training batches first: they take longest
            training: list[str] = []  # one entry per training batch still running
            # a training batch costs little more than one run (the defaults' learned
            # tracker: 10 runs 3.3 s, 5 runs 2.8 s): while trips of trackers that do not
            # learn can fill the other workers, each learner trains in as few batches as
            # it can; only a sweep of learners alone spreads them over the workers
            fill = any(available[n].train is None for n, _, _ in missing)
            for name in config.trackers:
                spec = available[name]
                mine = [(k, r) for (n, k, r) in missing if n == name]
                if not mine:
                    continue
                if spec.train is None:
                    for k in dict.fromkeys(k for k, _ in mine):
                        for batch in _trip_batches([r for k2, r in mine if k2 == k]):
                            trips.append(joblib.delayed(_test_batch)(config, spec, k, batch,
                                                                     caller))
                else:
                    runs = sorted({r for _, r in mine})
                    for chunk in _chunks(runs, 1 if fill else width):
                        want = tuple((k, r) for k, r in mine if r in chunk)
                        keys = sorted({(s, r) for k, r in want for s in _trained_stages(config, k)})
                        cached = ({} if store is None else
                                  store.load_models(config, name, keys, spec.model_codec,
                                                    version=spec.version))
                        tasks.append(joblib.delayed(_train_and_test)(config, spec, want, cached,
                                                                     caller))
                        training.append(name)
            tasks += trips
        parallel = joblib.Parallel(n_jobs=jobs_n, return_as="generator_unordered")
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
                        spec = available[job["tracker"]]
                        store.save_models(config, spec.name, job["trained"], spec.model_codec,
                                          version=spec.version)
                    for rec in job["records"]:
                        key = (rec.tracker, rec.stage, rec.run)
                        if store is not None:
                            store.save_record(config, rec, version=available[rec.tracker].version)
                        done[key] = rec
                        computed.append(key)
                        bar.update(1)
    order = {w: i for i, w in enumerate(wanted)}
    return ExperimentResult.from_records(
        config,
        [done[w] for w in wanted],
        computed=sorted(computed, key=order.__getitem__),
        seconds=time.perf_counter() - t0,
        versions={n: available[n].version for n in config.trackers},
    )
