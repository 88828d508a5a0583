"""``mentaltrack reproduce``: the paper's three-cups experiment end to end.

:func:`reproduce` checks its arguments, locks the output folder, runs the sweep
(:func:`~mentaltrack.tasks.experiment.run_experiment`) and then
:func:`write_outputs`: the figures 5-7 and the trackers' comparison,
``choices.csv`` and ``summary.json``, published as one commit of the folder's
:class:`~mentaltrack.tasks.store.Store` (manifest ``reproduce.manifest.json``).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping

from mentaltrack.dynamics._validation import check_nonnegative
from mentaltrack.tasks.config import ExperimentConfig
from mentaltrack.tasks.experiment import _check_arguments, run_experiment
from mentaltrack.tasks.registry import TrackerSpec
from mentaltrack.tasks.results import ExperimentResult
from mentaltrack.tasks.store import Store

__all__ = ["write_outputs", "reproduce"]


def write_outputs(
    result: ExperimentResult,
    out: str | os.PathLike | Store,
    *,
    tracker: str | None = None,
    started: float | None = None,
) -> dict:
    """Write the four figures, ``choices.csv`` and ``summary.json`` as one commit.

    Parameters
    ----------
    result : ExperimentResult
        What :func:`run_experiment` returned.
    out : str, path-like or Store
        Output folder (created if missing), or its open store.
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
        The summary written. The outputs are published together with their
        manifest ``reproduce.manifest.json``, written last
        (:meth:`Store.commit <mentaltrack.tasks.store.Store.commit>`): an
        interrupted call leaves the previous outputs whole.
    """
    if not isinstance(result, ExperimentResult):
        raise TypeError(f"result must be an ExperimentResult, got {type(result).__name__}")
    if tracker is not None and tracker not in result.config.trackers:
        raise ValueError(f"tracker must be one of {result.config.trackers}, got {tracker!r}")
    if started is not None:
        check_nonnegative("started", started)
    from mentaltrack.tasks import figures

    with Store.open(out.root if isinstance(out, Store) else out) as store:
        with store.commit("reproduce") as commit:
            figures.write_figures(result, commit.folder, tracker=tracker)
            commit.write("choices.csv", result.choices_csv())
            summary = result.summary_dict()
            if started is not None:
                summary["seconds"] = time.perf_counter() - started
            commit.write("summary.json", json.dumps(summary, indent=1, sort_keys=True) + "\n")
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
        ``figure6.png``, ``figure7.png``, ``trackers.png``,
        ``reproduce.manifest.json``, ``runs/`` and ``models/`` (see
        :mod:`mentaltrack.tasks.store`). It is locked for the call.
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

    Raises
    ------
    ValueError, TypeError
        For a bad argument or a sweep too large for this machine, before
        anything is created.
    FolderInUseError
        When another process holds the folder
        (:class:`~mentaltrack.tasks.store.FolderInUseError`).

    Notes
    -----
    ``summary.json`` holds ``scene`` (``cups`` [[x, y], ...], ``labels``,
    ``target``, ``cup_radius``, ``field_of_view`` in rad, ``locations``
    [[x, y, facing], ...] with ``facing`` the world direction of the gaze at
    rest), the geometry's ``egocentric_rate_geometry``, ``trackers`` (per
    tracker and ``stage<k>``: ``p_<label>`` for every cup -- ``p_A, p_B, p_C``
    for three -- ``correct, agree_egocentric, agree_allocentric`` as means
    over runs, ``n`` runs, ``n_choices``, ``n_scored`` and their ``ci95``),
    ``config`` and ``seconds`` (wall time of the whole call, outputs included).
    """
    t0 = time.perf_counter()
    config = ExperimentConfig() if config is None else config
    _check_arguments(config, out, specs, n_jobs, backend, progress)  # before creating anything
    with Store.open(out) as store:
        result = run_experiment(
            config, store, specs=specs, n_jobs=n_jobs, backend=backend, progress=progress
        )
        write_outputs(result, store, started=t0)
    return result
