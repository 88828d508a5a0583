"""What an experiment gives: :class:`ExperimentResult` and its tables.

An :class:`ExperimentResult` holds the configuration, every
:class:`~mentaltrack.tasks.store.RunRecord` and the per-stage summaries; it
renders the content of ``summary.json`` (:meth:`ExperimentResult.summary_dict`)
and of ``choices.csv`` (:meth:`ExperimentResult.choices_csv`). The figures
(:mod:`mentaltrack.tasks.figures`) read it; nothing here runs an experiment.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mentaltrack.tasks.config import ExperimentConfig
from mentaltrack.tasks.store import RunRecord

__all__ = ["ExperimentResult"]


@dataclass(frozen=True)
class ExperimentResult:
    """The outcome of :func:`run_experiment`.

    Attributes
    ----------
    config : ExperimentConfig
        The experiment.
    records : tuple of RunRecord
        Every (tracker, stage, run), ordered by tracker (as in the config),
        stage and run.
    summaries : dict
        ``{tracker: {stage: StageSummary}}``.
    computed : tuple of tuple
        The ``(tracker, stage, run)`` computed by this call (the others were
        loaded from disk).
    seconds : float
        Wall time of the call, s.
    """

    config: ExperimentConfig
    records: tuple[RunRecord, ...]
    summaries: dict
    computed: tuple[tuple[str, int, int], ...]
    seconds: float

    def record(self, tracker: str, stage: int, run: int) -> RunRecord:
        """The record of one (tracker, stage, run).

        Parameters
        ----------
        tracker : str
            Tracker name.
        stage : int
            Stage number.
        run : int
            Run index.

        Returns
        -------
        RunRecord
        """
        for rec in self.records:
            if (rec.tracker, rec.stage, rec.run) == (tracker, stage, run):
                return rec
        raise KeyError(f"no record for tracker={tracker!r}, stage={stage!r}, run={run!r}")

    def chosen(self, tracker: str, stage: int) -> np.ndarray:
        """Choices of one tracker at one stage, shape (runs, n_locations).

        Parameters
        ----------
        tracker : str
            Tracker name.
        stage : int
            Stage number.

        Returns
        -------
        numpy.ndarray of int
        """
        rows = [r.chosen for r in self.records if r.tracker == tracker and r.stage == stage]
        if not rows:
            raise KeyError(f"no records for tracker={tracker!r}, stage={stage!r}")
        return np.stack(rows)

    def summary_dict(self) -> dict:
        """The content of ``summary.json``.

        Returns
        -------
        dict
            ``scene``, ``egocentric_rate_geometry``, ``trackers``, ``config``,
            ``seconds`` (see :func:`reproduce`). For a tracker that learns,
            each stage also holds ``training``: ``forward_steps`` and
            ``inverse_steps`` (``{"median", "min", "max"}`` over runs of the
            steps each network trained in that stage), ``forward_converged``
            and ``inverse_converged`` (runs that met the stop rule before the
            budget), ``runs``, the stop rules' ``units`` and ``stop_rules``
            (threshold, patience, budget), and -- online --
            ``reference_errors`` (``identity``, the median error of predicting
            no change, and ``noise_floor``, the camera noise of two frames,
            rad², beside the rule's 0.0005) and ``forward_error`` (the median
            final error, rad²).
        """
        scene = self.config.scene
        trackers = {
            name: {f"stage{k}": s.to_dict(scene.labels) for k, s in by_stage.items()}
            for name, by_stage in self.summaries.items()
        }
        steps = _training_steps(self.records)
        if steps:
            for name, by_stage in steps.items():
                for k, value in by_stage.items():
                    trackers[name][f"stage{k}"]["training_steps"] = value
        for name, by_stage in _training_block(self.records).items():
            for k, value in by_stage.items():
                trackers[name][f"stage{k}"]["training"] = value
        locs = scene.locations
        return {
            "scene": {
                "cups": scene.cups.tolist(),
                "labels": list(scene.labels),
                "target": scene.target,
                "cup_radius": scene.cup_radius,
                "field_of_view": self.config.field_of_view,
                "locations": [[*xy, float(f)] for xy, f in
                              zip(locs.tolist(), scene.facing, strict=True)],
                "egocentric": scene.egocentric_prediction.tolist(),
                "occluded": scene.occluded().tolist(),
            },
            "egocentric_rate_geometry": scene.egocentric_rate,
            "trackers": trackers,
            "config": self.config.to_dict(),
            "seconds": self.seconds,
        }

    def choices_csv(self) -> str:
        """The content of ``choices.csv``: one row per (tracker, stage, run, location).

        Returns
        -------
        str
            Columns ``tracker, stage, run, location, chosen, target, egocentric,
            occluded`` (cups as indices; ``occluded`` as 0/1).
        """
        scene = self.config.scene
        ego = scene.egocentric_prediction
        occ = scene.occluded()
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["tracker", "stage", "run", "location", "chosen", "target", "egocentric",
                    "occluded"])
        for rec in self.records:
            for k, c in enumerate(rec.chosen.tolist()):
                w.writerow([rec.tracker, rec.stage, rec.run, k, c, scene.target, int(ego[k]),
                            int(occ[k])])
        return buf.getvalue()


def _spread(values: list) -> dict:
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "min": float(a.min()), "max": float(a.max())}


def _training_block(records: Sequence[RunRecord]) -> dict:
    """Per tracker and stage: steps of each network, runs that met the stop rule."""
    acc: dict[str, dict[int, list]] = {}
    for rec in records:
        t = rec.training
        if not t or not isinstance(t.get("stage"), dict) or "forward_steps" not in t["stage"]:
            continue
        acc.setdefault(rec.tracker, {}).setdefault(rec.stage, []).append(t["stage"])
    out: dict = {}
    for name, by_stage in acc.items():
        out[name] = {}
        for k, infos in by_stage.items():
            block = {
                "forward_steps": _spread([i["forward_steps"] for i in infos]),
                "inverse_steps": _spread([i["inverse_steps"] for i in infos]),
                "forward_converged": int(sum(bool(i["forward_converged"]) for i in infos)),
                "inverse_converged": int(sum(bool(i["inverse_converged"]) for i in infos)),
                "runs": len(infos),
            }
            if "stop_units" in infos[0]:
                block["units"] = list(infos[0]["stop_units"])
            if "stop_rules" in infos[0]:
                block["stop_rules"] = [dict(r) for r in infos[0]["stop_rules"]]
            if all("identity_error" in i for i in infos):
                block["reference_errors"] = {
                    "identity": float(np.median([i["identity_error"] for i in infos])),
                    "noise_floor": float(infos[0]["noise_floor"]),
                }
                block["forward_error"] = float(np.median([i["forward_error"] for i in infos]))
            out[name][k] = block
    return out


def _training_steps(records: Sequence[RunRecord]) -> dict:
    """Mean steps to criterion per tracker and stage: {"stage": ..., "cumulative": ...}."""
    acc: dict[str, dict[int, list]] = {}
    for rec in records:
        t = rec.training
        if not t or not isinstance(t.get("stage"), dict) or "steps" not in t["stage"]:
            continue
        here = float(t["stage"]["steps"])
        total = float(sum(float(i.get("steps", 0)) for i in t.get("chain", [])))
        acc.setdefault(rec.tracker, {}).setdefault(rec.stage, []).append((here, total))
    return {
        name: {
            k: {
                "stage_mean": float(np.mean([a for a, _ in v])),
                "cumulative_mean": float(np.mean([b for _, b in v])),
            }
            for k, v in by_stage.items()
        }
        for name, by_stage in acc.items()
    }
