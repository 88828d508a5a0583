"""The paper's figures 5-7 and a comparison of the trackers, with matplotlib.

Figures are built on :class:`matplotlib.figure.Figure` directly (no pyplot,
no global state, the Agg renderer), and written atomically as PNG: rendered in
memory, then written to a temporary file beside the destination and moved into
place with ``os.replace``. matplotlib is imported inside the functions.

- :func:`figure_choice_rates` -- figure 5: the rate of choosing each cup per
  stage, with chance and the geometry's egocentric rate drawn;
- :func:`figure_view` -- figures 6 and 7: the angular position of each cup in
  the field of view against the location, at the end of a stage;
- :func:`figure_trackers` -- the trackers side by side: agreement with the
  egocentric and with the allocentric prediction per stage.
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from mentaltrack.tasks.results import ExperimentResult
from mentaltrack.tasks.store import atomic_write
from mentaltrack.tasks.scene import CUP_LABELS

__all__ = [
    "CUP_COLOURS",
    "figure_choice_rates",
    "figure_view",
    "figure_trackers",
    "save_figure",
    "write_figures",
    "default_tracker",
]

#: Colour of each cup: the target (A by default) black, as in the paper's figure 5.
CUP_COLOURS: tuple[str, ...] = ("#111111", "#d95f02", "#1b9e77")
_TRACKER_COLOURS = ("#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860")


def _check_result(result: Any) -> ExperimentResult:
    if not isinstance(result, ExperimentResult):
        raise TypeError(f"result must be an ExperimentResult, got {type(result).__name__}")
    return result


def default_tracker(result: ExperimentResult) -> str:
    """The tracker the paper's figures show: ``"learned"`` if it was run, else the first.

    Parameters
    ----------
    result : ExperimentResult
        An experiment's result.

    Returns
    -------
    str
    """
    trackers = _check_result(result).config.trackers
    return "learned" if "learned" in trackers else trackers[0]


def _pick(result: ExperimentResult, tracker: str | None) -> str:
    name = default_tracker(result) if tracker is None else tracker
    if name not in result.config.trackers:
        raise ValueError(f"tracker must be one of {result.config.trackers}, got {tracker!r}")
    return name


def _new_figure(width: float, height: float) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=110, layout="constrained")


def _cup_colours(target: int) -> list[str]:
    """Target black, the other two in order."""
    others = iter(CUP_COLOURS[1:])
    return [CUP_COLOURS[0] if j == target else next(others) for j in range(3)]


def _cup_names(target: int) -> list[str]:
    return [f"{lab} (target)" if j == target else lab for j, lab in enumerate(CUP_LABELS)]


def figure_choice_rates(result: ExperimentResult, tracker: str | None = None) -> Any:
    """Figure 5: rate of choosing each cup after each stage.

    Parameters
    ----------
    result : ExperimentResult
        An experiment's result.
    tracker : str, optional
        Tracker shown (default :func:`default_tracker`).

    Returns
    -------
    matplotlib.figure.Figure
        Grouped bars (A, B, C) per stage: mean over runs with 95% intervals;
        horizontal lines at chance (1/3) and at the geometry's egocentric rate
        (the correct rate of a purely egocentric chooser).
    """
    result = _check_result(result)
    name = _pick(result, tracker)
    scene = result.config.scene
    stages = result.config.stages
    fig = _new_figure(6.4, 4.2)
    ax = fig.add_subplot()
    width = 0.26
    colours = _cup_colours(scene.target)
    x = np.arange(len(stages))
    for j, lab in enumerate(_cup_names(scene.target)):
        rates = [result.summaries[name][k].p[j] for k in stages]
        mean = np.array([r.mean for r in rates])
        err = np.array([[r.mean - r.low for r in rates], [r.high - r.mean for r in rates]])
        ax.bar(x + (j - 1) * width, mean, width, yerr=err, capsize=3, color=colours[j],
               edgecolor="black", linewidth=0.6, label=f"cup {lab}",
               error_kw={"elinewidth": 0.8, "ecolor": "#555555"})
    ax.axhline(1 / 3, color="grey", linestyle=":", linewidth=1.2, label="chance (1/3)")
    ax.axhline(scene.egocentric_rate, color="#7570b3", linestyle="--", linewidth=1.2,
               label=f"egocentric rule correct ({scene.egocentric_rate:.0%})")
    ax.set_xticks(x, [f"stage {k}" for k in stages])
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("rate of choice")
    runs = result.config.runs
    ax.set_title(f"Figure 5 - choice rates, {name} tracker ({runs} run{'s' * (runs > 1)}, "
                 "95% intervals)", fontsize=10)
    ax.legend(fontsize=8, loc="upper left", ncols=2, frameon=False)
    ax.grid(axis="y", alpha=0.3)
    return fig


def _circular_mean(a: np.ndarray, axis: int = 0) -> np.ndarray:
    return np.arctan2(np.sin(a).mean(axis=axis), np.cos(a).mean(axis=axis))


def figure_view(result: ExperimentResult, stage: int, tracker: str | None = None) -> Any:
    """Figures 6 and 7: angular position of each cup in view against the location.

    Parameters
    ----------
    result : ExperimentResult
        An experiment's result.
    stage : int
        The stage at whose end the test was run (1 for figure 6, 3 for figure 7).
    tracker : str, optional
        Tracker shown (default :func:`default_tracker`).

    Returns
    -------
    matplotlib.figure.Figure
        For each cup, its bearing in the real field of view (deg, negative
        left, positive right, as the paper) at each location: the circular mean
        over runs, with the range over runs shaded. Occluded locations are
        shaded grey, the field of view's edges dashed, and the cup chosen most
        often at each location is written above the plot.
    """
    result = _check_result(result)
    name = _pick(result, tracker)
    if stage not in result.config.stages:
        raise ValueError(f"stage must be one of {result.config.stages}, got {stage!r}")
    scene = result.config.scene
    recs = [r for r in result.records if r.tracker == name and r.stage == stage]
    view = np.stack([r.view for r in recs])  # (runs, n, 3)
    chosen = np.stack([r.chosen for r in recs])  # (runs, n)
    n = view.shape[1]
    loc = np.arange(n)
    deg = np.degrees
    fig = _new_figure(7.2, 4.4)
    ax = fig.add_subplot()
    for k in np.flatnonzero(scene.occluded()):
        ax.axvspan(k - 0.5, k + 0.5, color="#bbbbbb", alpha=0.35, linewidth=0,
                   label="a cup hidden by another" if k == np.flatnonzero(scene.occluded())[0]
                   else None)
    half = math.degrees(result.config.field_of_view / 2)
    ax.axhline(0, color="black", linewidth=0.8)
    for s in (-1, 1):
        ax.axhline(s * half, color="grey", linestyle="--", linewidth=0.9,
                   label="edge of the field of view" if s > 0 else None)
    colours = _cup_colours(scene.target)
    for j, lab in enumerate(_cup_names(scene.target)):
        mean = deg(_circular_mean(view[:, :, j]))
        if view.shape[0] > 1:
            ax.fill_between(loc, deg(view[:, :, j].min(axis=0)), deg(view[:, :, j].max(axis=0)),
                            color=colours[j], alpha=0.15, linewidth=0)
        ax.plot(loc, mean, marker="o", markersize=4, color=colours[j], label=f"cup {lab}")
    counts = np.stack([(chosen == j).sum(axis=0) for j in range(3)])  # (3, n)
    top = counts.argmax(axis=0)
    for k in range(n):
        ax.annotate(CUP_LABELS[top[k]], (k, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(0, 2), textcoords="offset points", ha="center", va="bottom",
                    fontsize=8, color=colours[top[k]], fontweight="bold")
    ax.set_xlim(-0.5, n - 0.5)
    ax.set_xticks(loc)
    ax.set_xlabel(f"robot location (1/{n} of the circle; 0 = start); "
                  "letters above: the cup chosen in most runs")
    ax.set_ylabel("angular position in view (deg; - left, + right)")
    fig_no = {1: 6, 3: 7}.get(stage)
    title = f"Figure {fig_no} - " if fig_no else ""
    runs = view.shape[0]
    ax.set_title(f"{title}cups in view at the end of stage {stage}, {name} tracker "
                 f"(mean of {runs} run{'s' * (runs > 1)})", fontsize=10, pad=14)
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncols=5,
               fontsize=8, frameon=False)
    ax.grid(alpha=0.25)
    return fig


def figure_trackers(result: ExperimentResult) -> Any:
    """The trackers compared: agreement with each prediction, per stage.

    Parameters
    ----------
    result : ExperimentResult
        An experiment's result.

    Returns
    -------
    matplotlib.figure.Figure
        Two panels of grouped bars (one bar per tracker, one group per stage):
        agreement with the egocentric prediction and with the allocentric one
        (the target), over the non-occluded (location, run) pairs, means over
        runs with 95% intervals. The allocentric panel marks what a purely
        egocentric chooser scores there, and chance.
    """
    result = _check_result(result)
    scene = result.config.scene
    stages = result.config.stages
    names = result.config.trackers
    fig = _new_figure(9.0, 3.9)
    axes = fig.subplots(1, 2, sharey=True)
    width = 0.8 / len(names)
    x = np.arange(len(stages))
    keep = ~scene.occluded()
    ego_correct = float(np.mean(scene.egocentric_prediction[keep] == scene.target))
    for ax, attr, title in (
        (axes[0], "agree_egocentric", "agreement with the egocentric prediction"),
        (axes[1], "agree_allocentric", "agreement with the allocentric prediction (correct)"),
    ):
        for i, name in enumerate(names):
            rates = [getattr(result.summaries[name][k], attr) for k in stages]
            mean = np.array([r.mean for r in rates])
            err = np.array([[r.mean - r.low for r in rates], [r.high - r.mean for r in rates]])
            ax.bar(x + (i - (len(names) - 1) / 2) * width, mean, width, yerr=err, capsize=3,
                   color=_TRACKER_COLOURS[i % len(_TRACKER_COLOURS)], edgecolor="black",
                   linewidth=0.6, label=name, error_kw={"elinewidth": 0.8, "ecolor": "#555555"})
        ax.set_xticks(x, [f"stage {k}" for k in stages])
        ax.set_title(title, fontsize=10)
        ax.set_ylim(0, 1.08)
        ax.grid(axis="y", alpha=0.3)
    axes[1].axhline(ego_correct, color="#7570b3", linestyle="--", linewidth=1.2,
                    label=f"egocentric rule ({ego_correct:.0%})")
    axes[1].axhline(1 / 3, color="grey", linestyle=":", linewidth=1.2, label="chance (1/3)")
    axes[0].set_ylabel("rate (non-occluded locations)")
    handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels), fontsize=8,
               frameon=False)
    runs = result.config.runs
    fig.suptitle(f"Mental trackers compared ({runs} run{'s' * (runs > 1)}, 95% intervals)",
                 fontsize=11)
    return fig


def save_figure(fig: Any, path: str | os.PathLike) -> None:
    """Write a figure as PNG atomically (temporary file in the same folder, then ``os.replace``).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str or path-like
        Destination ``.png``; its folder must exist.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not isinstance(fig, Figure):
        raise TypeError(f"fig must be a matplotlib Figure, got {type(fig).__name__}")
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    atomic_write(path, buf.getvalue())


def write_figures(
    result: ExperimentResult, out: str | os.PathLike, *, tracker: str | None = None
) -> list[Path]:
    """Write ``figure5.png``, ``figure6.png``, ``figure7.png`` and ``trackers.png``.

    Parameters
    ----------
    result : ExperimentResult
        An experiment's result.
    out : str or path-like
        Existing output folder.
    tracker : str, optional
        Tracker of figures 5-7 (default :func:`default_tracker`).

    Returns
    -------
    list of pathlib.Path
        The files written. Figure 6 needs stage 1 and figure 7 stage 3; a
        figure whose stage was not run is not written.
    """
    result = _check_result(result)
    folder = Path(out)
    if not folder.is_dir():
        raise ValueError(f"out must be an existing folder, got {str(out)!r}")
    written = []
    jobs = [("figure5.png", lambda: figure_choice_rates(result, tracker))]
    if 1 in result.config.stages:
        jobs.append(("figure6.png", lambda: figure_view(result, 1, tracker)))
    if 3 in result.config.stages:
        jobs.append(("figure7.png", lambda: figure_view(result, 3, tracker)))
    jobs.append(("trackers.png", lambda: figure_trackers(result)))
    for fname, make in jobs:
        save_figure(make(), folder / fname)
        written.append(folder / fname)
    return written
