"""Beyond the paper, on the same machinery: curriculum, locomotion x vision, landmark.

Each variant is the paper's experiment (:func:`run_experiment`) with some
fields of :class:`ExperimentConfig` changed -- parameters of the task and of
the training, never a new code path:

``curriculum``
    The paper's staged development (stage 1 -> 2 -> 3, each from the previous
    weights) against all abilities at once (stage 3's, from scratch), for the
    trackers that learn: steps to criterion (cumulative over the stages
    trained) and the final, stage-3 score. A follow-up report by the authors'
    group states that learning was easier staged.
``locomotion``
    After Acredolo, Adams & Goodwyn (1984): active (self-produced, an
    efference copy exists) against passive (carried) locomotion, each with and
    without visual tracking during the move, with the body serving the gaze
    (stage 3's joints; training and test under the same locomotion).
``landmark``
    After Acredolo (1979): a distinctive cup whose identity the camera sees --
    none (the paper), the target itself, or another cup -- in every stage. The
    choice is anchored on it (:func:`mentaltrack.tasks.scoring.choose`).

Every variant keeps its runs under ``DIR/runs/<its config key>/``, so the
sweep is resumable, and the paper's configuration shares its runs with
``mentaltrack reproduce --out DIR``.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.tasks.config import ExperimentConfig
from mentaltrack.tasks.experiment import _check_arguments, check_resources, run_experiment
from mentaltrack.tasks.registry import TrackerSpec, tracker_specs
from mentaltrack.tasks.results import ExperimentResult
from mentaltrack.tasks.scoring import Rate
from mentaltrack.tasks.store import Store

__all__ = [
    "FAMILIES",
    "Variant",
    "VariantRow",
    "VariantsResult",
    "variant_grid",
    "run_variants",
    "write_variants",
    "figure_variants",
]

#: The families of variants, in the order they are run and drawn.
FAMILIES: tuple[str, ...] = ("curriculum", "locomotion", "landmark")


@dataclass(frozen=True)
class Variant:
    """One experiment of the sweep: the base configuration with some fields changed.

    Parameters
    ----------
    family : str
        One of :data:`FAMILIES`.
    name : str
        Short label (unique within the family), e.g. ``"passive, vision"``.
    changes : dict
        Fields of :class:`ExperimentConfig` to change (JSON values), including
        ``trackers`` and ``stages`` when the variant needs fewer.
    """

    family: str
    name: str
    changes: dict

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"family must be one of {FAMILIES}, got {self.family!r}")
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"name must be a non-empty str, got {self.name!r}")
        if not isinstance(self.changes, Mapping):
            raise TypeError(f"changes must be a dict, got {type(self.changes).__name__}")

    def config(self, base: ExperimentConfig) -> ExperimentConfig:
        """The variant's configuration.

        Parameters
        ----------
        base : ExperimentConfig
            The configuration it changes.

        Returns
        -------
        ExperimentConfig
        """
        if not isinstance(base, ExperimentConfig):
            raise TypeError(f"base must be an ExperimentConfig, got {type(base).__name__}")
        return base.replace(**dict(self.changes))


def variant_grid(
    base: ExperimentConfig, specs: Mapping[str, TrackerSpec] | None = None
) -> tuple[Variant, ...]:
    """The default sweep over the three families.

    Parameters
    ----------
    base : ExperimentConfig
        The paper's configuration to vary (its trackers, runs, seed, ...).
    specs : dict of str to TrackerSpec, optional
        Trackers beyond the library's, to tell which of ``base.trackers`` learn.

    Returns
    -------
    tuple of Variant
        ``curriculum``: ``staged`` and ``all at once``, stage 3, the learning
        trackers only (left out when none learns); ``locomotion``: ``active`` /
        ``passive`` x ``no vision`` / ``vision``, stage 3; ``landmark``:
        ``none``, ``target`` and ``other`` (the cup after the target), every
        stage of ``base``.
    """
    if not isinstance(base, ExperimentConfig):
        raise TypeError(f"base must be an ExperimentConfig, got {type(base).__name__}")
    known = tracker_specs()
    if specs:
        known.update(specs)
    learners = tuple(n for n in base.trackers if n in known and known[n].train is not None)
    out: list[Variant] = []
    if learners:
        for name, cur in (("staged", "staged"), ("all at once", "all_at_once")):
            out.append(Variant("curriculum", name,
                               {"curriculum": cur, "trackers": learners, "stages": (3,)}))
    for loco in ("active", "passive"):
        for vision in (False, True):
            out.append(Variant(
                "locomotion", f"{loco}, {'vision' if vision else 'no vision'}",
                {"locomotion": loco, "vision_during_move": vision, "stages": (3,)},
            ))
    target = base.scene.target
    other = (target + 1) % base.scene.n_cups
    for name, lm in (("none", None), ("target", target), ("other", other)):
        out.append(Variant("landmark", name, {"landmark": lm}))
    return tuple(out)


@dataclass(frozen=True)
class VariantRow:
    """One (variant, tracker, stage) of the sweep.

    Attributes
    ----------
    family : str
        The variant's family.
    variant : str
        The variant's name.
    tracker : str
        Tracker name.
    stage : int
        Stage number.
    correct : Rate
        Rate of choosing the target over all locations.
    agree_egocentric : Rate
        Agreement with the egocentric prediction (non-occluded locations).
    agree_allocentric : Rate
        Agreement with the allocentric prediction (non-occluded locations).
    training_steps : float or None
        Mean training steps of this stage's training, for a learning tracker.
    cumulative_training_steps : float or None
        Mean training steps of every stage trained to get this model (steps
        to criterion of the whole curriculum).
    n_runs : int
        Runs behind the rates.
    """

    family: str
    variant: str
    tracker: str
    stage: int
    correct: Rate
    agree_egocentric: Rate
    agree_allocentric: Rate
    training_steps: float | None
    cumulative_training_steps: float | None
    n_runs: int

    def to_dict(self) -> dict:
        """JSON-ready form (rates as ``{"mean", "ci95"}``).

        Returns
        -------
        dict
        """
        return {
            "family": self.family,
            "variant": self.variant,
            "tracker": self.tracker,
            "stage": self.stage,
            "correct": self.correct.to_dict(),
            "agree_egocentric": self.agree_egocentric.to_dict(),
            "agree_allocentric": self.agree_allocentric.to_dict(),
            "training_steps": self.training_steps,
            "cumulative_training_steps": self.cumulative_training_steps,
            "n": self.n_runs,
        }


@dataclass(frozen=True)
class VariantsResult:
    """The outcome of :func:`run_variants`.

    Attributes
    ----------
    base : ExperimentConfig
        The configuration varied.
    variants : tuple of Variant
        The variants run, in order.
    rows : tuple of VariantRow
        One per (variant, tracker, stage).
    results : tuple of ExperimentResult
        Each variant's full result, same order as ``variants``.
    seconds : float
        Wall time, s.
    """

    base: ExperimentConfig
    variants: tuple[Variant, ...]
    rows: tuple[VariantRow, ...]
    results: tuple[ExperimentResult, ...]
    seconds: float

    def to_dict(self) -> dict:
        """The content of ``variants.json``.

        Returns
        -------
        dict
            ``base`` (the configuration), ``variants`` (family, name, changes,
            config key), ``rows`` and ``seconds``.
        """
        return {
            "base": self.base.to_dict(),
            "variants": [
                {"family": v.family, "name": v.name,
                 "changes": json.loads(json.dumps(dict(v.changes))),
                 "key": r.config.key()}
                for v, r in zip(self.variants, self.results, strict=True)
            ],
            "rows": [row.to_dict() for row in self.rows],
            "seconds": self.seconds,
        }

    def row(self, family: str, variant: str, tracker: str, stage: int) -> VariantRow:
        """The row of one (variant, tracker, stage).

        Parameters
        ----------
        family : str
            Family of the variant.
        variant : str
            Name of the variant.
        tracker : str
            Tracker name.
        stage : int
            Stage number.

        Returns
        -------
        VariantRow
        """
        for r in self.rows:
            if (r.family, r.variant, r.tracker, r.stage) == (family, variant, tracker, stage):
                return r
        raise KeyError(f"no row ({family!r}, {variant!r}, {tracker!r}, {stage!r})")


def _rows(variant: Variant, result: ExperimentResult) -> list[VariantRow]:
    rows = []
    for name, by_stage in result.summaries.items():
        for k, s in by_stage.items():
            recs = [r for r in result.records if r.tracker == name and r.stage == k]
            here = [float(r.training["stage"]["steps"]) for r in recs
                    if r.training and "steps" in r.training.get("stage", {})]
            total = [float(sum(float(i.get("steps", 0)) for i in r.training.get("chain", [])))
                     for r in recs if r.training]
            rows.append(VariantRow(
                family=variant.family,
                variant=variant.name,
                tracker=name,
                stage=k,
                correct=s.correct,
                agree_egocentric=s.agree_egocentric,
                agree_allocentric=s.agree_allocentric,
                training_steps=float(np.mean(here)) if here else None,
                cumulative_training_steps=float(np.mean(total)) if total else None,
                n_runs=s.n_runs,
            ))
    return rows


def run_variants(
    base: ExperimentConfig,
    out: str | os.PathLike | Store | None = None,
    *,
    variants: tuple[Variant, ...] | None = None,
    specs: Mapping[str, TrackerSpec] | None = None,
    n_jobs: int | None = None,
    backend: str | None = None,
    progress: bool = False,
) -> VariantsResult:
    """Run a sweep of variants of an experiment.

    Parameters
    ----------
    base : ExperimentConfig
        The configuration to vary.
    out : str, path-like or Store, optional
        Output folder for the run records (resumable), or its open store;
        nothing written without. It is locked for the call.
    variants : tuple of Variant, optional
        The sweep (default :func:`variant_grid`).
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
    VariantsResult
    """
    t0 = time.perf_counter()
    if not isinstance(base, ExperimentConfig):
        raise TypeError(f"base must be an ExperimentConfig, got {type(base).__name__}")
    grid = variant_grid(base, specs) if variants is None else tuple(variants)
    if not grid or not all(isinstance(v, Variant) for v in grid):
        raise TypeError(f"variants must be a non-empty tuple of Variant, got {variants!r:.200}")
    configs = [v.config(base) for v in grid]  # validates every variant before any work
    for cfg in configs:
        _check_arguments(cfg, out, specs, n_jobs, backend, progress)
    check_resources(configs, out.root if isinstance(out, Store) else out, specs)  # all together
    results, rows = [], []
    from contextlib import nullcontext

    from tqdm import tqdm

    pairs = list(zip(grid, configs, strict=True))
    with nullcontext() if out is None else Store.open(
            out.root if isinstance(out, Store) else out) as store:
        for v, cfg in tqdm(pairs, desc="mentaltrack variants", unit="variant",
                           disable=not progress):
            mine = None if specs is None else {n: sp for n, sp in specs.items()
                                               if n in cfg.trackers}
            res = run_experiment(cfg, store, specs=mine, n_jobs=n_jobs, backend=backend,
                                 progress=progress)
            results.append(res)
            rows += _rows(v, res)
    return VariantsResult(base, grid, tuple(rows), tuple(results), time.perf_counter() - t0)


def figure_variants(result: VariantsResult, *, fig: Any = None) -> Any:
    """The sweep in one figure: one panel per family present.

    Parameters
    ----------
    result : VariantsResult
        What :func:`run_variants` returned.
    fig : matplotlib.figure.Figure or matplotlib.figure.SubFigure, optional
        Where to draw the panels (default: a new figure).

    Returns
    -------
    matplotlib.figure.Figure
        Bars of the correct rate (mean over runs, 95% intervals) per variant
        and tracker; the curriculum panel writes the mean cumulative training
        steps on each bar; the landmark panel groups by tracker and stage.
    """
    if not isinstance(result, VariantsResult):
        raise TypeError(f"result must be a VariantsResult, got {type(result).__name__}")
    from mentaltrack.tasks.figures import TRACKER_COLOURS, TRACKER_HATCHES, _target_figure

    fams = [f for f in FAMILIES if any(r.family == f for r in result.rows)]
    root, fig = _target_figure(fig, 4.6 * len(fams) + 0.6, 5.0)
    axes = np.atleast_1d(fig.subplots(1, len(fams), sharey=True))
    ego = result.base.scene.egocentric_rate
    for ax, fam in zip(axes, fams, strict=False):
        rows = [r for r in result.rows if r.family == fam]
        names = list(dict.fromkeys(v.name for v in result.variants if v.family == fam))
        groups: list[tuple[str, int]] | list[str]
        if fam == "landmark":
            groups = list(dict.fromkeys((r.tracker, r.stage) for r in rows))
            labels = [f"{t}\nstage {k}" for t, k in groups]
            series = names
        else:
            groups = names
            labels = names
            series = list(dict.fromkeys(r.tracker for r in rows))

        def get(g: Any, s: str, rows: list = rows, fam: str = fam) -> list:
            if fam == "landmark":
                return [r for r in rows if (r.tracker, r.stage) == g and r.variant == s]
            return [r for r in rows if r.variant == g and r.tracker == s]
        width = 0.8 / max(1, len(series))
        x = np.arange(len(groups))
        for i, s in enumerate(series):
            mean, lo, hi, steps = [], [], [], []
            for g in groups:
                hit = get(g, s)
                if hit:  # a missing (variant, tracker) leaves a gap: a zero bar, no error bar
                    c = hit[0].correct
                    mean.append(c.mean)
                    lo.append(c.mean - c.low)
                    hi.append(c.high - c.mean)
                    steps.append(hit[0].cumulative_training_steps)
                else:
                    mean.append(0.0)
                    lo.append(0.0)
                    hi.append(0.0)
                    steps.append(None)
            xs = x + (i - (len(series) - 1) / 2) * width
            bars = ax.bar(xs, mean, width, yerr=[lo, hi], capsize=3, edgecolor="black",
                          linewidth=0.6, color=TRACKER_COLOURS[i % len(TRACKER_COLOURS)],
                          hatch=TRACKER_HATCHES[i % len(TRACKER_HATCHES)],
                          label=f"landmark: {s}" if fam == "landmark" else s,
                          error_kw={"elinewidth": 0.8, "ecolor": "#555555"})
            if fam == "curriculum":
                for b, st in zip(bars, steps, strict=True):
                    if st is not None:
                        ax.annotate(f"{st:,.0f} steps", (b.get_x() + b.get_width() / 2, 0.02),
                                    ha="center", va="bottom", fontsize=7, rotation=90,
                                    color="white")
        ax.axhline(ego, color="#555555", linestyle="--", linewidth=1.1,
                   label=f"egocentric rule correct, over all {result.base.scene.n_locations} "
                   f"locations ({ego:.0%})")
        ax.axhline(1 / result.base.scene.n_cups, color="grey", linestyle=":", linewidth=1.1,
                   label="chance")
        ax.set_xticks(x, labels, fontsize=8)
        ax.set_ylim(0, 1.08)
        ax.grid(axis="y", alpha=0.3)
        title = {"curriculum": "curriculum (stage 3)",
                 "locomotion": "locomotion x vision during the move (stage 3)",
                 "landmark": "a distinctive landmark cup"}[fam]
        ax.set_title(title, fontsize=10)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16 if fam == "landmark"
                  else -0.09), ncols=3, frameon=False)
    axes[0].set_ylabel("correct (target chosen)")
    fig.suptitle(f"Variants beyond the paper ({result.base.runs} runs, 95% intervals)",
                 fontsize=11)
    return root


def write_variants(result: VariantsResult, out: str | os.PathLike | Store) -> dict:
    """Write ``variants.json`` and ``variants.png`` as one commit.

    Parameters
    ----------
    result : VariantsResult
        What :func:`run_variants` returned.
    out : str, path-like or Store
        Output folder (created if missing), or its open store.

    Returns
    -------
    dict
        The content of ``variants.json``. Both files are published together
        with their manifest ``variants.manifest.json``, written last
        (:meth:`Store.commit <mentaltrack.tasks.store.Store.commit>`).
    """
    if not isinstance(result, VariantsResult):
        raise TypeError(f"result must be a VariantsResult, got {type(result).__name__}")
    from mentaltrack.tasks.figures import save_figure

    data = result.to_dict()
    with Store.open(out.root if isinstance(out, Store) else out) as store:
        with store.commit("variants") as commit:
            save_figure(figure_variants(result), commit.folder / "variants.png")
            commit.write("variants.json", json.dumps(data, indent=1, sort_keys=True) + "\n")
    return data
