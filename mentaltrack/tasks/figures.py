"""The paper's figures 5-7 and a comparison of the trackers, with matplotlib, ready for a paper.

Every figure function draws into an ``ax=`` (or ``fig=``) it is given -- so a
figure can be a panel of the user's own layout -- or into a new figure, and
returns the :class:`~matplotlib.figure.Figure` that holds it. No figure carries
a title: :func:`figure_caption` gives the caption to set under it. Colours are
the Okabe-Ito palette (colour-blind safe, :data:`OKABE_ITO`), and every series
also has its own hatching (bars) or marker (lines), so that the trackers and
the cups stay distinguishable in greyscale. Figures are built on
:class:`matplotlib.figure.Figure` directly (no pyplot, no global state) and
written atomically by :func:`save_figure`, as PNG, PDF or SVG by the file's
extension. matplotlib is imported inside the functions.

- :func:`figure_choice_rates` -- figure 5: the rate of choosing each cup per
  stage, with chance and the geometry's egocentric rate drawn;
- :func:`figure_view` -- figures 6 and 7: the angular position of each cup in
  the field of view against the location, at the end of a stage;
- :func:`figure_trackers` -- the trackers side by side: agreement with the
  egocentric and with the allocentric prediction per stage.

Two reference lines are both "the egocentric rule's correct rate" but measured
over different locations: over all of them in figure 5 (7 of 20, 35%, with the
paper's geometry), over the non-occluded ones in the trackers' comparison
(where the agreements are scored: 4 of 14, 29%). Each line's label says which.
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from mentaltrack.tasks.results import ExperimentResult, stage_number
from mentaltrack.tasks.store import atomic_write

__all__ = [
    "OKABE_ITO",
    "CUP_COLOURS",
    "TRACKER_COLOURS",
    "TRACKER_HATCHES",
    "CUP_MARKERS",
    "FIGURE_FORMATS",
    "figure_choice_rates",
    "figure_view",
    "figure_trackers",
    "figure_caption",
    "save_figure",
    "write_figures",
    "default_tracker",
]

#: The Okabe-Ito palette (Okabe & Ito 2008): black, orange, sky blue, bluish
#: green, yellow, blue, vermillion, reddish purple.
OKABE_ITO: tuple[str, ...] = (
    "#000000", "#E69F00", "#56B4E9", "#009E73", "#F0E442", "#0072B2", "#D55E00", "#CC79A7",
)
#: Colours of the cups: the target black (as in the paper's figure 5), the others
#: in this order (cycled beyond 8 cups).
CUP_COLOURS: tuple[str, ...] = OKABE_ITO
#: Markers of the cups, in the order of :data:`CUP_COLOURS` (the target first).
CUP_MARKERS: tuple[str, ...] = ("o", "s", "^", "D", "v", "P", "X", "*")
#: Colours of the trackers, in the order of ``config.trackers`` (cycled).
TRACKER_COLOURS: tuple[str, ...] = (
    "#0072B2", "#E69F00", "#009E73", "#CC79A7", "#D55E00", "#56B4E9", "#F0E442",
)
#: Hatching of the trackers' bars, in the same order (cycled): with the colours
#: gone (greyscale print) the trackers stay apart.
TRACKER_HATCHES: tuple[str, ...] = ("", "///", "...", "xxx", "\\\\\\", "+++", "ooo")
#: File formats of :func:`save_figure`, by extension.
FIGURE_FORMATS: tuple[str, ...] = ("png", "pdf", "svg")

# Metadata left out so that the same figure gives the same bytes (no dates, versions).
_METADATA = {
    "png": {"Software": None},
    "pdf": {"Creator": None, "Producer": None, "CreationDate": None},
    "svg": {"Creator": None, "Date": None},
}
_EGO_STYLE = {"color": "#555555", "linestyle": "--", "linewidth": 1.2}
_CHANCE_STYLE = {"color": "#999999", "linestyle": ":", "linewidth": 1.2}
_ERROR_KW = {"elinewidth": 0.8, "ecolor": "#333333"}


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


def _pick_stage(result: ExperimentResult, stage: Any) -> int:
    """The stage as its number (``3`` or ``"stage3"``), one of the result's stages."""
    try:
        k = stage_number(stage)
    except (TypeError, ValueError):
        k = None
    if k is None or k not in result.config.stages:
        raise ValueError(f"stage must be one of {result.config.stages} (or 'stage<k>'), got "
                         f"{stage!r}")
    return k


def _target_axes(ax: Any, width: float, height: float) -> tuple[Any, Any]:
    """``(figure, axes)``: the given axes and the figure holding it, or a new figure."""
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    if ax is None:
        fig = Figure(figsize=(width, height), dpi=110, layout="constrained")
        return fig, fig.add_subplot()
    if not isinstance(ax, Axes):
        raise TypeError(f"ax must be a matplotlib Axes or None, got {type(ax).__name__}")
    return ax.figure.figure, ax  # the figure of a subfigure's axes is the subfigure's root


def _target_figure(fig: Any, width: float, height: float) -> tuple[Any, Any]:
    """``(root figure, figure or subfigure to draw in)``, a new figure when ``fig`` is None."""
    from matplotlib.figure import Figure, FigureBase

    if fig is None:
        new = Figure(figsize=(width, height), dpi=110, layout="constrained")
        return new, new
    if not isinstance(fig, FigureBase):
        raise TypeError(f"fig must be a matplotlib Figure or SubFigure or None, got "
                        f"{type(fig).__name__}")
    return fig.figure, fig  # a subfigure's ``figure`` is its root figure


def _cup_styles(target: int, m: int) -> tuple[list[str], list[str], list[str]]:
    """Colours, markers and hatches of ``m`` cups, the target taking the first of each."""
    order = [target] + [j for j in range(m) if j != target]
    colours, markers, hatches = [""] * m, [""] * m, [""] * m
    for rank, j in enumerate(order):
        colours[j] = CUP_COLOURS[rank % len(CUP_COLOURS)]
        markers[j] = CUP_MARKERS[rank % len(CUP_MARKERS)]
        hatches[j] = TRACKER_HATCHES[rank % len(TRACKER_HATCHES)]
    return colours, markers, hatches


def _cup_names(labels: tuple[str, ...], target: int) -> list[str]:
    return [f"{lab} (target)" if j == target else lab for j, lab in enumerate(labels)]


def _ego_reference(result: ExperimentResult, over: str) -> tuple[float, str]:
    """The egocentric rule's correct rate over all or the non-occluded locations, and its label."""
    scene = result.config.scene
    hit = scene.egocentric_prediction == scene.target
    if over == "all":
        rate = float(hit.mean())
        where = f"all {scene.n_locations} locations"
    else:
        keep = ~scene.occluded()
        rate = float(hit[keep].mean())
        where = f"the {int(keep.sum())} non-occluded locations"
    return rate, f"egocentric rule correct, over {where} ({rate:.0%})"


def _bars(ax: Any, x: np.ndarray, rates: list, width: float, **style: Any) -> None:
    mean = np.array([r.mean for r in rates])
    err = np.array([[r.mean - r.low for r in rates], [r.high - r.mean for r in rates]])
    ax.bar(x, mean, width, yerr=err, capsize=3, edgecolor="black", linewidth=0.6,
           error_kw=_ERROR_KW, **style)


def figure_choice_rates(
    result: ExperimentResult, tracker: str | None = None, *, ax: Any = None
) -> Any:
    """Figure 5: rate of choosing each cup after each stage.

    Parameters
    ----------
    result : ExperimentResult
        An experiment's result.
    tracker : str, optional
        Tracker shown (default :func:`default_tracker`).
    ax : matplotlib.axes.Axes, optional
        Axes to draw into (default: a new figure, 6.4 x 4.2 in).

    Returns
    -------
    matplotlib.figure.Figure
        The figure holding the axes. Grouped bars (one per cup, black the
        target, each cup hatched differently) per stage: mean over runs with
        95% intervals; horizontal lines at chance (1/m) and at the geometry's
        egocentric rate over all locations (the correct rate of a purely
        egocentric chooser). No title: see :func:`figure_caption`.
    """
    result = _check_result(result)
    name = _pick(result, tracker)
    fig, ax = _target_axes(ax, 6.4, 4.2)
    scene = result.config.scene
    stages = result.config.stages
    m = scene.n_cups
    width = 0.8 / m
    colours, _, hatches = _cup_styles(scene.target, m)
    x = np.arange(len(stages))
    for j, lab in enumerate(_cup_names(scene.labels, scene.target)):
        rates = [result.summaries[name][k].p[j] for k in stages]
        _bars(ax, x + (j - (m - 1) / 2) * width, rates, width, color=colours[j],
              hatch=hatches[j], label=f"cup {lab}")
    ego, ego_label = _ego_reference(result, "all")
    ax.axhline(1 / m, label=f"chance (1/{m})", **_CHANCE_STYLE)
    ax.axhline(ego, label=ego_label, **_EGO_STYLE)
    ax.set_xticks(x, [f"stage {k}" for k in stages])
    ax.set_ylim(0, 1.05)
    ax.set_ylabel(f"rate of choice ({name} tracker)")
    ax.legend(fontsize=8, loc="upper left", ncols=2, frameon=False)
    ax.grid(axis="y", alpha=0.3)
    return fig


def _circular_mean(a: np.ndarray, axis: int = 0) -> np.ndarray:
    return np.arctan2(np.sin(a).mean(axis=axis), np.cos(a).mean(axis=axis))


def figure_view(
    result: ExperimentResult, stage: int, tracker: str | None = None, *, ax: Any = None
) -> Any:
    """Figures 6 and 7: angular position of each cup in view against the location.

    Parameters
    ----------
    result : ExperimentResult
        An experiment's result.
    stage : int or str
        The stage at whose end the test was run (1 for figure 6, 3 for figure 7;
        ``"stage3"`` is accepted too).
    tracker : str, optional
        Tracker shown (default :func:`default_tracker`).
    ax : matplotlib.axes.Axes, optional
        Axes to draw into (default: a new figure, 7.2 x 4.4 in).

    Returns
    -------
    matplotlib.figure.Figure
        The figure holding the axes. For each cup, its bearing in the real
        field of view (deg, negative left, positive right, as the paper) at
        each location: the circular mean over runs (a line with the cup's own
        marker), with the range over runs shaded. Occluded locations are shaded
        grey, the field of view's edges dashed, and the cup chosen most often
        at each location is written above the plot. No title: see
        :func:`figure_caption`.
    """
    result = _check_result(result)
    name = _pick(result, tracker)
    k_stage = _pick_stage(result, stage)
    fig, ax = _target_axes(ax, 7.2, 4.4)
    scene = result.config.scene
    recs = [r for r in result.records if r.tracker == name and r.stage == k_stage]
    view = np.stack([r.view for r in recs])  # (runs, n, m)
    chosen = np.stack([r.chosen for r in recs])  # (runs, n)
    n, m = view.shape[1], view.shape[2]
    loc = np.arange(n)
    deg = np.degrees
    occluded = np.flatnonzero(scene.occluded())
    for hidden in occluded:
        ax.axvspan(hidden - 0.5, hidden + 0.5, color="#bbbbbb", alpha=0.35, linewidth=0,
                   label="a cup hidden by another" if hidden == occluded[0] else None)
    half = math.degrees(result.config.field_of_view / 2)
    ax.axhline(0, color="black", linewidth=0.8)
    for s in (-1, 1):
        ax.axhline(s * half, color="grey", linestyle="--", linewidth=0.9,
                   label="edge of the field of view" if s > 0 else None)
    colours, markers, _ = _cup_styles(scene.target, m)
    for j, lab in enumerate(_cup_names(scene.labels, scene.target)):
        mean = deg(_circular_mean(view[:, :, j]))
        if view.shape[0] > 1:
            ax.fill_between(loc, deg(view[:, :, j].min(axis=0)), deg(view[:, :, j].max(axis=0)),
                            color=colours[j], alpha=0.15, linewidth=0)
        ax.plot(loc, mean, marker=markers[j], markersize=4.5, color=colours[j],
                markeredgecolor="black", markeredgewidth=0.4, label=f"cup {lab}")
    counts = np.stack([(chosen == j).sum(axis=0) for j in range(m)])  # (m, n)
    top = counts.argmax(axis=0)
    for k in range(n):
        ax.annotate(scene.labels[top[k]], (k, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(0, 2), textcoords="offset points", ha="center", va="bottom",
                    fontsize=8, color="black" if top[k] == scene.target else "#555555",
                    fontweight="bold")
    ax.set_xlim(-0.5, n - 0.5)
    ax.set_xticks(loc)
    ax.set_xlabel(f"robot location (1/{n} of the circle; 0 = start); "
                  "letters above: the cup chosen in most runs")
    ax.set_ylabel(f"angular position in view (deg; - left, + right)\n{name} tracker, "
                  f"end of stage {k_stage}", fontsize=9)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncols=min(5, m + 3),
              fontsize=8, frameon=False)
    ax.grid(alpha=0.25)
    return fig


def figure_trackers(result: ExperimentResult, *, fig: Any = None) -> Any:
    """The trackers compared: agreement with each prediction, per stage.

    Parameters
    ----------
    result : ExperimentResult
        An experiment's result (any trackers, in the order of ``config.trackers``).
    fig : matplotlib.figure.Figure or matplotlib.figure.SubFigure, optional
        Where to draw the two panels (default: a new figure, 9.0 x 3.9 in).

    Returns
    -------
    matplotlib.figure.Figure
        The figure holding the panels. Two panels of grouped bars (one bar per
        tracker, each with its own colour and hatching; one group per stage):
        agreement with the egocentric prediction and with the allocentric one
        (the target), over the non-occluded (location, run) pairs, means over
        runs with 95% intervals. The allocentric panel marks what a purely
        egocentric chooser scores there (over the non-occluded locations), and
        chance. No title: see :func:`figure_caption`.
    """
    result = _check_result(result)
    root, where = _target_figure(fig, 9.0, 3.9)
    stages = result.config.stages
    names = result.config.trackers
    m = result.config.scene.n_cups
    axes = where.subplots(1, 2, sharey=True)
    width = 0.8 / len(names)
    x = np.arange(len(stages))
    for ax, attr, what in (
        (axes[0], "agree_egocentric", "agreement with the egocentric prediction"),
        (axes[1], "agree_allocentric", "agreement with the allocentric prediction (correct)"),
    ):
        for i, name in enumerate(names):
            rates = [getattr(result.summaries[name][k], attr) for k in stages]
            _bars(ax, x + (i - (len(names) - 1) / 2) * width, rates, width,
                  color=TRACKER_COLOURS[i % len(TRACKER_COLOURS)],
                  hatch=TRACKER_HATCHES[i % len(TRACKER_HATCHES)], label=name)
        ax.set_xticks(x, [f"stage {k}" for k in stages])
        ax.set_xlabel(what, fontsize=9)
        ax.set_ylim(0, 1.08)
        ax.grid(axis="y", alpha=0.3)
    ego, ego_label = _ego_reference(result, "non-occluded")
    axes[1].axhline(ego, label=ego_label, **_EGO_STYLE)
    axes[1].axhline(1 / m, label=f"chance (1/{m})", **_CHANCE_STYLE)
    axes[0].set_ylabel("rate (non-occluded locations)")
    handles, labels = axes[1].get_legend_handles_labels()
    where.legend(handles, labels, loc="outside lower center", ncols=min(len(labels), 5),
                 fontsize=8, frameon=False)
    return root


def figure_caption(
    result: ExperimentResult,
    figure: str,
    *,
    tracker: str | None = None,
    stage: int | None = None,
) -> str:
    """A caption for one of the figures, with the numbers behind its reference lines.

    Parameters
    ----------
    result : ExperimentResult
        The result the figure shows.
    figure : {"choice_rates", "view", "trackers"}
        Which figure: :func:`figure_choice_rates`, :func:`figure_view` or
        :func:`figure_trackers`.
    tracker : str, optional
        The tracker shown (figures ``choice_rates`` and ``view``; default
        :func:`default_tracker`).
    stage : int or str, optional
        The stage shown (figure ``view``, required there; ``3`` or ``"stage3"``).

    Returns
    -------
    str
        One paragraph: what is plotted, over how many runs, what the intervals
        and the reference lines are (the egocentric rate over the locations it
        is measured on).
    """
    result = _check_result(result)
    runs = result.config.runs
    over = f"{runs} run{'s' * (runs > 1)}"
    m = result.config.scene.n_cups
    if figure == "choice_rates":
        name = _pick(result, tracker)
        ego, _ = _ego_reference(result, "all")
        n = result.config.scene.n_locations
        return (f"Rate of choosing each cup after each stage, {name} tracker: mean over {over} "
                f"with 95% intervals, over all {n} test locations. Dotted: chance (1/{m}); "
                f"dashed: the correct rate of the egocentric rule over all {n} locations "
                f"({ego:.0%}).")
    if figure == "view":
        name = _pick(result, tracker)
        if stage is None:
            raise ValueError("stage is required for the 'view' figure, got None")
        k = _pick_stage(result, stage)
        return (f"Angular position of each cup in the real field of view at each test location "
                f"at the end of stage {k}, {name} tracker: circular mean over {over}, shaded "
                "their range; grey bands: locations where one cup hides another; dashed: the "
                "edges of the field of view; letters: the cup chosen in most runs (the cup "
                "nearest the centre of view).")
    if figure == "trackers":
        ego, _ = _ego_reference(result, "non-occluded")
        keep = int((~result.config.scene.occluded()).sum())
        return (f"Agreement of each tracker's choices with the egocentric prediction (left) and "
                f"with the allocentric one, the target (right), per stage, over the {keep} "
                f"non-occluded locations: mean over {over} with 95% intervals. Dashed: the "
                f"egocentric rule's correct rate over the same {keep} locations ({ego:.0%}); "
                f"dotted: chance (1/{m}).")
    raise ValueError(f"figure must be one of ('choice_rates', 'view', 'trackers'), got {figure!r}")


def save_figure(fig: Any, path: str | os.PathLike, *, dpi: float | None = None) -> Path:
    """Write a figure atomically, as PNG, PDF or SVG by the file's extension.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str or path-like
        Destination, ending ``.png``, ``.pdf`` or ``.svg`` (:data:`FIGURE_FORMATS`);
        its folder must exist. Rendered in memory, written to a temporary file
        beside it, then moved into place.
    dpi : float, optional
        Resolution of a PNG, dots per inch (default the figure's, 110); PDF
        and SVG are vector formats.

    Returns
    -------
    pathlib.Path
        The file written.

    Notes
    -----
    The files carry no date or software version, so that the same figure
    gives the same bytes (SVG ids are salted with a fixed string).
    """
    from matplotlib import rc_context
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not isinstance(fig, Figure):
        raise TypeError(f"fig must be a matplotlib Figure, got {type(fig).__name__}")
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or path-like, got {type(path).__name__}")
    target = Path(path)
    fmt = target.suffix.lower().removeprefix(".")
    if fmt not in FIGURE_FORMATS:
        raise ValueError(f"path must end in one of {tuple('.' + f for f in FIGURE_FORMATS)}, "
                         f"got {str(path)!r}")
    if dpi is not None:
        from mentaltrack.dynamics._validation import check_positive

        dpi = check_positive("dpi", dpi)
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    with rc_context({"svg.hashsalt": "mentaltrack", "hatch.linewidth": 0.6}):
        fig.savefig(buf, format=fmt, metadata=_METADATA[fmt], dpi=dpi or "figure")
    atomic_write(target, buf.getvalue())
    return target


def write_figures(
    result: ExperimentResult,
    out: str | os.PathLike,
    *,
    tracker: str | None = None,
    formats: tuple[str, ...] = ("png",),
) -> list[Path]:
    """Write ``figure5``, ``figure6``, ``figure7`` and ``trackers`` in each format.

    Parameters
    ----------
    result : ExperimentResult
        An experiment's result.
    out : str or path-like
        Existing output folder.
    tracker : str, optional
        Tracker of figures 5-7 (default :func:`default_tracker`).
    formats : tuple of str
        File formats, from :data:`FIGURE_FORMATS` (default PNG only).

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
    if isinstance(formats, str) or not formats or any(f not in FIGURE_FORMATS for f in formats):
        raise ValueError(f"formats must be a non-empty tuple from {FIGURE_FORMATS}, got "
                         f"{formats!r}")
    name = _pick(result, tracker)
    written = []
    jobs = [("figure5", lambda: figure_choice_rates(result, name))]
    if 1 in result.config.stages:
        jobs.append(("figure6", lambda: figure_view(result, 1, name)))
    if 3 in result.config.stages:
        jobs.append(("figure7", lambda: figure_view(result, 3, name)))
    jobs.append(("trackers", lambda: figure_trackers(result)))
    for stem, make in jobs:
        fig = make()
        for fmt in formats:
            written.append(save_figure(fig, folder / f"{stem}.{fmt}"))
    return written
