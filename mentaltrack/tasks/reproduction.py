"""``mentaltrack reproduce``: the paper's three-cups experiment end to end.

:func:`reproduce` runs the sweep (:func:`~mentaltrack.tasks.experiment.run_experiment`)
and then :func:`write_outputs`: the figures 5-7 and the trackers' comparison,
``choices.csv`` and, last, ``summary.json``.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping

from mentaltrack.dynamics._validation import check_nonnegative
from mentaltrack.tasks.config import ExperimentConfig
from mentaltrack.tasks.experiment import run_experiment
from mentaltrack.tasks.registry import TrackerSpec
from mentaltrack.tasks.results import ExperimentResult
from mentaltrack.tasks.store import atomic_write, check_output_dir

__all__ = ["write_outputs", "reproduce"]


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
    if not isinstance(config, ExperimentConfig):
        raise TypeError(f"config must be an ExperimentConfig, got {type(config).__name__}")
    check_output_dir(out)
    result = run_experiment(
        config, out, specs=specs, n_jobs=n_jobs, backend=backend, progress=progress
    )
    write_outputs(result, out, started=t0)
    return result
