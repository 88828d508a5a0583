"""Figures for a paper (``mentaltrack.tasks.figures``).

Each figure function draws into the axes (or figure) it is given and returns
the figure that holds it, with no title; ``save_figure`` writes PNG, PDF and SVG
by the extension (checked by the files' magic bytes), deterministically; the
trackers stay apart without colour (hatching); the two egocentric reference
lines say what they are measured over, and their values are the geometry's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.figure import Figure
from test_experiment import SPECS

from mentaltrack.tasks import ExperimentConfig, run_experiment
from mentaltrack.tasks.figures import (
    FIGURE_FORMATS,
    OKABE_ITO,
    figure_caption,
    figure_choice_rates,
    figure_trackers,
    figure_view,
    save_figure,
    write_figures,
)

MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "pdf": b"%PDF-", "svg": b"<?xml"}


@pytest.fixture(scope="module")
def result():
    """Three trackers (two the tests' own: the figures know no tracker by name), 2 runs."""
    cfg = ExperimentConfig(runs=2, steps_per_location=10, trackers=("still", "dr", "ekf"))
    return run_experiment(cfg, specs={n: SPECS[n] for n in ("still", "dr")}, n_jobs=1)


def _all_titles(fig):
    titles = [ax.get_title() for ax in fig.get_axes()]
    sup = fig._suptitle.get_text() if fig._suptitle is not None else ""
    return [t for t in [*titles, sup] if t]


def test_figures_draw_into_the_given_axes_and_return_its_figure(result):
    fig = Figure(figsize=(12, 4))
    left, right = fig.subplots(1, 2)
    assert figure_choice_rates(result, "dr", ax=left) is fig
    assert figure_view(result, 3, "ekf", ax=right) is fig
    m, stages = result.config.scene.n_cups, len(result.config.stages)
    assert len(left.patches) == m * stages  # one bar per cup and stage
    assert len(right.get_lines()) >= m  # one line per cup
    assert _all_titles(fig) == []
    # into a subfigure: the root figure is returned
    sub = Figure().subfigures(1, 2)
    assert figure_trackers(result, fig=sub[1]) is sub[1].figure
    with pytest.raises(TypeError, match="ax must be a matplotlib Axes or None, got Figure"):
        figure_choice_rates(result, ax=fig)
    with pytest.raises(TypeError, match="fig must be a matplotlib Figure or SubFigure"):
        figure_trackers(result, fig=left)


def test_new_figures_have_no_baked_in_title(result):
    for fig in (figure_choice_rates(result), figure_view(result, 1), figure_trackers(result)):
        assert _all_titles(fig) == []


@pytest.mark.parametrize("fmt", FIGURE_FORMATS)
def test_save_figure_writes_the_format_of_the_extension(result, tmp_path, fmt):
    """Issue 12 item 10: ``save_figure(fig, "out.pdf")`` wrote PNG bytes."""
    fig = figure_trackers(result)
    path = save_figure(fig, tmp_path / f"out.{fmt}")
    data = path.read_bytes()
    assert data.startswith(MAGIC[fmt])
    if fmt == "svg":
        assert b"<svg" in data[:2000]
    # same figure, same bytes (no dates, no random ids)
    assert save_figure(figure_trackers(result), tmp_path / f"again.{fmt}").read_bytes() == data
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left


def test_save_figure_refuses_what_it_cannot_write(result, tmp_path):
    fig = figure_trackers(result)
    with pytest.raises(ValueError, match=r"path must end in one of \('\.png', '\.pdf', '\.svg'\)"):
        save_figure(fig, tmp_path / "out.jpg")
    with pytest.raises(TypeError, match="fig must be a matplotlib Figure"):
        save_figure("fig", tmp_path / "out.png")
    with pytest.raises(ValueError, match="dpi must be > 0"):
        save_figure(fig, tmp_path / "out.png", dpi=0)
    small = save_figure(fig, tmp_path / "a.png", dpi=50).stat().st_size
    assert save_figure(fig, tmp_path / "b.png", dpi=200).stat().st_size > small


def test_write_figures_in_every_format(result, tmp_path):
    written = write_figures(result, tmp_path, formats=FIGURE_FORMATS)
    assert sorted(p.name for p in written) == sorted(
        f"{s}.{f}" for s in ("figure5", "figure6", "figure7", "trackers") for f in FIGURE_FORMATS)
    for p in written:
        assert p.read_bytes().startswith(MAGIC[p.suffix[1:]])
    with pytest.raises(ValueError, match="formats must be a non-empty tuple"):
        write_figures(result, tmp_path, formats=("jpg",))


def test_trackers_stay_apart_in_greyscale(result):
    fig = figure_trackers(result)
    ax = fig.get_axes()[0]
    stages = len(result.config.stages)
    bars = ax.patches
    by_tracker = [bars[i * stages:(i + 1) * stages] for i in range(len(result.config.trackers))]
    hatches = [b[0].get_hatch() or "" for b in by_tracker]
    assert len(set(hatches)) == len(hatches)  # every tracker its own hatching
    colours = {tuple(np.round(b[0].get_facecolor()[:3], 3)) for b in by_tracker}
    okabe = {tuple(np.round(np.array([int(c[i:i + 2], 16) for i in (1, 3, 5)]) / 255, 3))
             for c in OKABE_ITO}
    assert colours <= okabe and len(colours) == len(hatches)


def test_reference_lines_say_what_they_are_measured_over(result):
    scene = result.config.scene
    hit = scene.egocentric_prediction == scene.target
    keep = ~scene.occluded()
    over_all, over_kept = hit.mean(), hit[keep].mean()
    assert (round(over_all, 2), round(over_kept, 2)) == (0.35, 0.29)  # the paper's geometry
    labels5 = figure_choice_rates(result).get_axes()[0].get_legend_handles_labels()[1]
    assert "egocentric rule correct, over all 20 locations (35%)" in labels5
    line5 = [ln for ln in figure_choice_rates(result).get_axes()[0].get_lines()
             if ln.get_label().startswith("egocentric")]
    assert line5[0].get_ydata()[0] == over_all
    axes = figure_trackers(result).get_axes()
    labels = axes[1].get_legend_handles_labels()[1]
    assert f"egocentric rule correct, over the {int(keep.sum())} non-occluded locations (29%)" \
        in labels
    line = [ln for ln in axes[1].get_lines() if ln.get_label().startswith("egocentric")]
    assert math.isclose(line[0].get_ydata()[0], over_kept)


def test_captions_give_the_numbers_behind_the_lines(result):
    text = figure_caption(result, "choice_rates", tracker="ekf")
    assert "ekf tracker" in text and "2 runs" in text and "(35%)" in text and "1/3" in text
    assert "(29%)" in figure_caption(result, "trackers")
    assert "end of stage 3" in figure_caption(result, "view", tracker="dr", stage=3)
    with pytest.raises(ValueError, match="stage is required"):
        figure_caption(result, "view")
    with pytest.raises(ValueError, match="figure must be one of"):
        figure_caption(result, "figure5")
    with pytest.raises(ValueError, match="stage must be one of"):
        figure_view(result, True)
