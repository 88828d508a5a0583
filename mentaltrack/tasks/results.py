"""What an experiment gives: :class:`ExperimentResult` and its tables.

An :class:`ExperimentResult` holds the configuration, every
:class:`~mentaltrack.tasks.store.RunRecord` and the per-stage summaries; it
renders the content of ``summary.json`` (:meth:`ExperimentResult.summary_dict`)
and of ``choices.csv`` (:meth:`ExperimentResult.choices_csv`), and a tidy
pandas data frame (:meth:`ExperimentResult.to_frame`). It is made by the sweep
(:func:`~mentaltrack.tasks.run_experiment`) or read back from an output folder
without computing anything (:meth:`ExperimentResult.load`). The figures
(:mod:`mentaltrack.tasks.figures`) read it; nothing here runs an experiment.

Stages are numbers (``3``) in Python, in ``choices.csv`` and in the data
frame; ``summary.json`` keys them ``"stage3"`` because JSON keys are text. The
methods that take a stage accept both forms (:func:`stage_number`).
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from mentaltrack.tasks.config import ExperimentConfig
from mentaltrack.tasks.scoring import summarise_choices
from mentaltrack.tasks.store import RunRecord

__all__ = ["ExperimentResult", "stage_number"]

_STAGE_KEY = re.compile(r"stage([0-9]+)")


def stage_number(stage: int | str) -> int:
    """A stage as its number, from either form: ``3`` or ``"stage3"``.

    Parameters
    ----------
    stage : int or str
        A stage number, or a stage key of ``summary.json`` (``"stage<k>"``).

    Returns
    -------
    int
        The stage number (not checked against an experiment's stages).

    Raises
    ------
    TypeError
        When ``stage`` is neither an integer nor a str.
    ValueError
        When a str is not of the form ``"stage<k>"``.
    """
    if isinstance(stage, str):
        m = _STAGE_KEY.fullmatch(stage)
        if m is None:
            raise ValueError(f"stage must be a number or a key 'stage<k>' such as 'stage3', got "
                             f"{stage!r}")
        return int(m.group(1))
    if isinstance(stage, (bool, np.bool_)) or not isinstance(stage, (int, np.integer)):
        raise TypeError(f"stage must be an int or a key 'stage<k>', got {stage!r}")
    return int(stage)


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
    versions : dict of str to str or None
        Each tracker's :attr:`TrackerSpec.version
        <mentaltrack.tasks.TrackerSpec.version>`, the version that computed
        its records (None: written before trackers had versions).

    Notes
    -----
    Make one with :func:`~mentaltrack.tasks.run_experiment`,
    :meth:`from_records` (scores given records) or :meth:`load` (reads a
    folder).
    """

    config: ExperimentConfig
    records: tuple[RunRecord, ...]
    summaries: dict
    computed: tuple[tuple[str, int, int], ...]
    seconds: float
    versions: dict = field(default_factory=dict)

    @classmethod
    def from_records(
        cls,
        config: ExperimentConfig,
        records: Iterable[RunRecord],
        *,
        computed: Iterable[tuple[str, int, int]] = (),
        seconds: float = 0.0,
        versions: Mapping[str, str | None] | None = None,
    ) -> ExperimentResult:
        """Score the records of an experiment into a result.

        Parameters
        ----------
        config : ExperimentConfig
            The experiment.
        records : iterable of RunRecord
            One per (tracker, stage, run) of the configuration, ordered by
            tracker (as in ``config.trackers``), stage and run.
        computed : iterable of (str, int, int)
            The ``(tracker, stage, run)`` computed by the call that made them.
        seconds : float
            Wall time, s.
        versions : dict of str to str or None, optional
            Each tracker's version (default: none known).

        Returns
        -------
        ExperimentResult
            With ``summaries`` scored by
            :func:`~mentaltrack.tasks.scoring.summarise_choices` per tracker and
            stage.

        Raises
        ------
        ValueError
            When the records are not those of the configuration, in order.
        """
        if not isinstance(config, ExperimentConfig):
            raise TypeError(f"config must be an ExperimentConfig, got {type(config).__name__}")
        from mentaltrack.dynamics._validation import check_nonnegative

        seconds = check_nonnegative("seconds", seconds)
        if versions is not None and not (isinstance(versions, Mapping) and all(
                isinstance(v, str) or v is None for v in versions.values())):
            raise TypeError(f"versions must map tracker names to version strings (or None), "
                            f"got {versions!r:.200}")
        if isinstance(records, (str, bytes)) or not isinstance(records, Iterable):
            raise TypeError(f"records must be an iterable of RunRecord, got "
                            f"{type(records).__name__}")
        records = tuple(records)
        if not all(isinstance(r, RunRecord) for r in records):
            raise TypeError("records must be RunRecord objects, got "
                            f"{sorted({type(r).__name__ for r in records})}")
        wanted = [(n, k, r) for n in config.trackers for k in config.stages
                  for r in range(config.runs)]
        got = [(r.tracker, r.stage, r.run) for r in records]
        if got != wanted:
            raise ValueError(f"records must be the {len(wanted)} (tracker, stage, run) of the "
                             f"configuration in order, starting {wanted[:3]}, got {len(got)} "
                             f"starting {got[:3]}")
        scene = config.scene
        by_key = dict(zip(got, records, strict=True))
        summaries: dict = {}
        for name in config.trackers:
            summaries[name] = {}
            for k in config.stages:
                chosen = np.stack([by_key[(name, k, r)].chosen for r in range(config.runs)])
                summaries[name][k] = summarise_choices(
                    chosen, scene.target, scene.egocentric_prediction, scene.occluded(),
                    n_cups=scene.n_cups,
                )
        return cls(config=config, records=records, summaries=summaries,
                   computed=tuple((n, k, r) for n, k, r in computed), seconds=seconds,
                   versions=dict(versions or {}))

    def record(self, tracker: str, stage: int, run: int) -> RunRecord:
        """The record of one (tracker, stage, run).

        Parameters
        ----------
        tracker : str
            Tracker name.
        stage : int or str
            Stage number, or its ``summary.json`` key (``"stage3"``).
        run : int
            Run index.

        Returns
        -------
        RunRecord
        """
        stage = stage_number(stage)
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
        stage : int or str
            Stage number, or its ``summary.json`` key (``"stage3"``).

        Returns
        -------
        numpy.ndarray of int
        """
        stage = stage_number(stage)
        rows = [r.chosen for r in self.records if r.tracker == tracker and r.stage == stage]
        if not rows:
            raise KeyError(f"no records for tracker={tracker!r}, stage={stage!r}")
        return np.stack(rows)

    def stage_summary(self, tracker: str, stage: int | str) -> Any:
        """The summary of one tracker at one stage.

        Parameters
        ----------
        tracker : str
            Tracker name.
        stage : int or str
            Stage number, or its ``summary.json`` key (``"stage3"``).

        Returns
        -------
        StageSummary
            ``summaries[tracker][stage]``
            (:class:`~mentaltrack.tasks.scoring.StageSummary`).
        """
        k = stage_number(stage)
        try:
            return self.summaries[tracker][k]
        except KeyError:
            raise KeyError(f"no summary for tracker={tracker!r}, stage={stage!r}: the result "
                           f"has trackers {self.config.trackers} and stages "
                           f"{self.config.stages}") from None

    def summary_dict(self) -> dict:
        """The content of ``summary.json``.

        Returns
        -------
        dict
            ``scene``, ``egocentric_rate_geometry``, ``trackers``, ``config``,
            ``seconds`` (see :doc:`/data_dictionary`); ``trackers`` is keyed
            ``"stage<k>"`` per tracker, beside ``tracker_versions``. For a
            tracker that learns, each stage also holds ``training``: ``forward_steps`` and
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
            "tracker_versions": {n: self.versions.get(n) for n in self.config.trackers},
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


    #: The columns of :meth:`to_frame`, in order.
    FRAME_COLUMNS: ClassVar[tuple[str, ...]] = (
        "tracker", "stage", "run", "location", "cup", "label", "chosen", "target",
        "egocentric", "occluded", "visible", "true_bearing", "believed_bearing",
    )

    def to_frame(self) -> Any:
        """The result as tidy data: one row per (tracker, stage, run, location, cup).

        Returns
        -------
        pandas.DataFrame
            ``len(records) * n_locations * n_cups`` rows, in the order of
            ``records``, then locations, then cups, with the columns
            (:attr:`FRAME_COLUMNS`):

            - ``tracker`` (str), ``stage`` (int, the number: ``3``, not
              ``"stage3"``), ``run`` (int), ``location`` (int, 0 = the start),
              ``cup`` (int, the cup's index) and ``label`` (str, e.g. ``"A"``);
            - ``chosen`` (bool): this cup was chosen at this location;
            - ``target`` (bool): this cup is the target;
            - ``egocentric`` (bool): this cup is the egocentric prediction
              at this location;
            - ``occluded`` (bool): at this location one cup hides another (the
              same for every cup of the location);
            - ``visible`` (bool): this cup is in the real field of view and
              not hidden, at the end of the move to this location;
            - ``true_bearing`` (float, rad, positive to the right): the cup's
              true bearing in the real field of view there;
            - ``believed_bearing`` (float, rad): the tracker's believed
              bearing of the cup there.

        Raises
        ------
        ImportError
            When pandas is not installed (``pip install 'mentaltrack[pandas]'``).

        Notes
        -----
        Exactly one cup per (tracker, stage, run, location) is ``chosen``, so
        the rate of correct choices per location is
        ``df[df.chosen].groupby(["tracker", "stage", "location"]).target.mean()``,
        and the egocentric agreement over the locations without occlusion
        ``df[df.chosen & ~df.occluded].groupby(["tracker", "stage"]).egocentric.mean()``.
        """
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("ExperimentResult.to_frame needs pandas: pip install "
                              "'mentaltrack[pandas]' (or pip install pandas)") from None
        scene = self.config.scene
        n_loc, m = scene.n_locations, scene.n_cups
        n_rec = len(self.records)
        per_record = n_loc * m
        loc = np.repeat(np.arange(n_loc), m)
        cup = np.tile(np.arange(m), n_loc)
        if n_rec:
            chosen = np.stack([r.chosen for r in self.records])          # (R, L)
            view = np.stack([r.view for r in self.records])              # (R, L, m)
            belief = np.stack([r.belief for r in self.records])
            visible = np.stack([r.visible for r in self.records])
        else:
            chosen = np.zeros((0, n_loc), dtype=np.int64)
            view = belief = np.zeros((0, n_loc, m))
            visible = np.zeros((0, n_loc, m), dtype=bool)
        ego = np.asarray(scene.egocentric_prediction)[loc]
        occ = np.asarray(scene.occluded())[loc]
        columns = {
            "tracker": np.repeat(np.array([r.tracker for r in self.records], dtype=object),
                                 per_record),
            "stage": np.repeat(np.array([r.stage for r in self.records], dtype=np.int64),
                               per_record),
            "run": np.repeat(np.array([r.run for r in self.records], dtype=np.int64),
                             per_record),
            "location": np.tile(loc, n_rec).astype(np.int64),
            "cup": np.tile(cup, n_rec).astype(np.int64),
            "label": np.tile(np.array(scene.labels, dtype=object)[cup], n_rec),
            "chosen": (chosen[:, loc] == cup).reshape(-1),
            "target": np.tile(cup == scene.target, n_rec),
            "egocentric": np.tile(ego == cup, n_rec),
            "occluded": np.tile(occ, n_rec).astype(bool),
            "visible": visible.reshape(-1).astype(bool),
            "true_bearing": view.reshape(-1).astype(float),
            "believed_bearing": belief.reshape(-1).astype(float),
        }
        frame = pd.DataFrame(columns, columns=list(self.FRAME_COLUMNS))
        for k in ("tracker", "label"):
            frame[k] = frame[k].astype(str)
        return frame

    @classmethod
    def load(cls, out: str | os.PathLike, config: ExperimentConfig | None = None
             ) -> ExperimentResult:
        """Read the result kept in an output folder, computing nothing.

        Parameters
        ----------
        out : str or path-like
            An output folder of :func:`~mentaltrack.tasks.reproduce` (or of
            :func:`~mentaltrack.tasks.run_experiment`, with ``config``).
        config : ExperimentConfig, optional
            The experiment to read. Default: the one of the folder's
            ``summary.json`` (``mentaltrack reproduce``'s output, checked
            against ``reproduce.manifest.json``). Give it to read the records
            of a :func:`~mentaltrack.tasks.run_experiment` or
            :func:`~mentaltrack.tasks.run_variants` call.

        Returns
        -------
        ExperimentResult
            The configuration's records as the folder holds them, scored;
            ``computed`` is empty, ``seconds`` the wall time ``summary.json``
            recorded (0 with ``config``) and ``versions`` the tracker versions
            that wrote the records. No trip is run, nothing is trained, and
            nothing in the folder is written.

        Raises
        ------
        FileNotFoundError
            When the folder, its ``reproduce`` manifest or ``summary.json``
            (without ``config``), or any record of the configuration is
            missing; the message names what is missing.
        DamagedFileError
            When a file read is damaged or foreign (a checksum that does not
            match, a record of another run ...): an error here, since a reader
            recomputes nothing (:class:`~mentaltrack.tasks.store.DamagedFileError`).
        ValueError
            When the records are not those behind ``summary.json``: written by
            another version of a tracker, or scored otherwise (the folder's
            records changed after its outputs were written), or when one
            tracker's records come from different versions.
        FolderInUseError
            When a process is writing the folder
            (:class:`~mentaltrack.tasks.store.FolderInUseError`).

        Notes
        -----
        The store is opened read-only (``Store.open(out, readonly=True)``):
        it takes the folder's lock shared, and every record's checksum and
        binding is verified. Scoring the records is arithmetic, so the
        summaries are recomputed from them and, when ``summary.json`` was
        read, must equal its ``trackers`` entry exactly.
        """
        from mentaltrack.tasks.store import Store

        if config is not None and not isinstance(config, ExperimentConfig):
            raise TypeError(f"config must be an ExperimentConfig or None, got "
                            f"{type(config).__name__}")
        with Store.open(out, readonly=True) as store:
            summary = None
            if config is None:
                try:
                    raw = store.read_output("reproduce", "summary.json")
                except FileNotFoundError as exc:
                    raise FileNotFoundError(
                        f"{exc}; give config= to read the records of a run_experiment call"
                    ) from None
                summary = _summary_json(raw, store.root)
                try:
                    config = ExperimentConfig.from_dict(summary["config"])
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"{os.path.join(store.root, 'summary.json')}: its config "
                                     f"cannot be read by this mentaltrack ({exc})") from None
            wanted = [(n, k, r) for n in config.trackers for k in config.stages
                      for r in range(config.runs)]
            found = store.read_records(config, wanted)
            runs_dir = store.runs_dir(config)
            missing = [store.record_path(config, *w) for w in wanted if w not in found]
        if missing:
            shown = ", ".join(str(p) for p in missing[:3])
            more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
            raise FileNotFoundError(
                f"{str(out)!r} is incomplete: {len(missing)} of the {len(wanted)} records of its "
                f"configuration are missing: {shown}{more} (run the experiment again on the "
                "folder to complete it)")
        versions: dict[str, str | None] = {}
        for name in config.trackers:
            seen = sorted({found[w][1] for w in wanted if w[0] == name}, key=str)
            if len(seen) > 1:
                raise ValueError(
                    f"the records of tracker {name!r} in {str(runs_dir)!r} were written by "
                    f"different versions of it, {seen}: run the experiment again on the folder "
                    "(it recomputes the stale ones)")
            versions[name] = seen[0]
        result = cls.from_records(config, [found[w][0] for w in wanted], versions=versions,
                                  seconds=0.0 if summary is None else summary["seconds"])
        if summary is not None:
            _check_agrees(result, summary, store.root)
        return result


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


def _summary_json(raw: bytes, root: os.PathLike) -> dict:
    """``summary.json``'s content, with the entries :meth:`ExperimentResult.load` reads."""
    where = os.path.join(root, "summary.json")
    try:
        summary = json.loads(raw.decode("utf-8"))
    except ValueError as exc:
        raise ValueError(f"{where} is not JSON text ({exc})") from None
    need = ("config", "trackers", "seconds")
    if not isinstance(summary, dict) or any(k not in summary for k in need):
        raise ValueError(f"{where} must be an object with the entries {need}")
    return summary


def _check_agrees(result: ExperimentResult, summary: dict, root: os.PathLike) -> None:
    """Refuse records that are not the ones behind ``summary.json``."""
    where = os.path.join(root, "summary.json")
    stored = summary.get("tracker_versions")
    if isinstance(stored, dict):
        differ = {n: (stored.get(n), v) for n, v in result.versions.items()
                  if stored.get(n) != v}
        if differ:
            detail = "; ".join(f"{n!r}: records by {v!r}, summary by {s!r}"
                               for n, (s, v) in differ.items())
            raise ValueError(
                f"the records of {where}'s configuration were written by other tracker versions "
                f"than the summary ({detail}): the records changed after its outputs were "
                "written; run reproduce again on the folder")
    mine, theirs = result.summary_dict()["trackers"], summary["trackers"]
    if not isinstance(theirs, dict):
        raise ValueError(f"{where}'s trackers must be an object, got {theirs!r:.80}")

    def text(d: Any, name: str, key: str) -> str:  # JSON text: NaN equals NaN, floats exact
        entry = d.get(name, {})
        return json.dumps(entry.get(key) if isinstance(entry, dict) else entry, sort_keys=True)

    bad = sorted(f"{n}.{k}" for n in set(mine) | set(theirs)
                 for k in set(mine.get(n, {})) | set(theirs.get(n, {}) or {})
                 if text(mine, n, k) != text(theirs, n, k))
    if bad:
        raise ValueError(
            f"{where} does not agree with the records of its configuration (at {bad[:4]}): the "
            "records changed after its outputs were written; run reproduce again on the folder")
