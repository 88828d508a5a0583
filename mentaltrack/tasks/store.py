"""What an output folder holds: run records, trained models, atomic writes.

Layout of a folder ``DIR`` (see :class:`Store`):

- ``DIR/runs/<config key>/config.json`` -- the configuration of the records beside it;
- ``DIR/runs/<config key>/<tracker>-stage<k>-run<r>.json`` -- one
  :class:`RunRecord` per finished test trip;
- ``DIR/models/<training key>/<tracker>-model-stage<s>-run<r>.pkl`` -- one
  :class:`Trained` per trained (stage, run) of a learning tracker (``s = 0``
  for the all-at-once training);
- the outputs of a command (``summary.json``, ``choices.csv``, figures) at the top.

Every file is written atomically (:func:`atomic_write`: a temporary file in the
same folder, then ``os.replace``), so an interrupted run never leaves a
half-written file; a damaged record is recomputed.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mentaltrack.tasks.config import RECORD_FORMAT, ExperimentConfig

__all__ = [
    "RunRecord",
    "Trained",
    "Store",
    "atomic_write",
    "check_output_dir",
]

_UMASK = os.umask(0)
os.umask(_UMASK)


@dataclass(frozen=True)
class Trained:
    """One run's outcome of training one stage.

    Attributes
    ----------
    model : object
        The trained model (picklable), given to the builder as ``model``.
    info : dict
        JSON-ready training facts; ``"steps"`` (int, the training steps taken
        in this stage) is used for steps to criterion.
    """

    model: Any
    info: dict


@dataclass(frozen=True)
class RunRecord:
    """The result of one test trip: one (tracker, stage, run).

    Attributes
    ----------
    tracker : str
        Tracker name.
    stage : int
        Stage number.
    run : int
        Run index.
    chosen : numpy.ndarray of int, shape (n_locations,)
        Cup chosen at each location.
    view : numpy.ndarray, shape (n_locations, 3)
        True bearing of every cup in the real field of view at each
        location, rad, positive to the right (figures 6 and 7).
    belief : numpy.ndarray, shape (n_locations, 3)
        The tracker's believed bearings at each location, rad.
    visible : numpy.ndarray of bool, shape (n_locations, 3)
        Whether each cup is in view and not hidden at each location.
    failed_steps : int
        Steps at which the tracker fell back to a safe command (``ok`` false).
    training : dict or None
        Training facts of a learning tracker: ``{"stage": info, "chain":
        [info, ...]}`` (the stages trained to get this model, in order).
    """

    tracker: str
    stage: int
    run: int
    chosen: np.ndarray
    view: np.ndarray
    belief: np.ndarray
    visible: np.ndarray
    failed_steps: int
    training: dict | None = None

    @property
    def filename(self) -> str:
        """``<tracker>-stage<k>-run<r>.json``."""
        return _record_name(self.tracker, self.stage, self.run)

    def to_json(self) -> str:
        """The record as JSON text (floats written exactly, by ``repr``).

        Returns
        -------
        str
        """
        d = {
            "format": RECORD_FORMAT,
            "tracker": self.tracker,
            "stage": self.stage,
            "run": self.run,
            "chosen": self.chosen.tolist(),
            "view": self.view.tolist(),
            "belief": self.belief.tolist(),
            "visible": self.visible.tolist(),
            "failed_steps": self.failed_steps,
            "training": self.training,
        }
        return json.dumps(d, sort_keys=True) + "\n"

    @classmethod
    def from_json(cls, text: str) -> RunRecord:
        """Read a record written by :meth:`to_json`.

        Parameters
        ----------
        text : str
            The JSON text.

        Returns
        -------
        RunRecord
        """
        d = json.loads(text)
        if d.get("format") != RECORD_FORMAT:
            raise ValueError(f"record format must be {RECORD_FORMAT}, got {d.get('format')!r}")
        return cls(
            tracker=str(d["tracker"]),
            stage=int(d["stage"]),
            run=int(d["run"]),
            chosen=np.asarray(d["chosen"], dtype=np.int64),
            view=np.asarray(d["view"], dtype=float),
            belief=np.asarray(d["belief"], dtype=float),
            visible=np.asarray(d["visible"], dtype=bool),
            failed_steps=int(d["failed_steps"]),
            training=d["training"],
        )


def _record_name(tracker: str, stage_: int, run: int) -> str:
    return f"{tracker}-stage{stage_}-run{run}.json"


def atomic_write(path: str | os.PathLike, data: str | bytes) -> None:
    """Write a file atomically: a temporary file in the same folder, then ``os.replace``.

    Parameters
    ----------
    path : str or path-like
        Destination; its folder must exist.
    data : str or bytes
        Content (``str`` is written as UTF-8).
    """
    path = Path(path)
    if not isinstance(data, (str, bytes, bytearray, memoryview)):
        raise TypeError(f"data must be str or bytes, got {type(data).__name__}")
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual permissions
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def check_output_dir(out: str | os.PathLike, *, create: bool = True) -> Path:
    """Make sure ``out`` is (or can be made) a writable folder, leaving nothing behind on failure.

    Parameters
    ----------
    out : str or path-like
        Output folder.
    create : bool
        Create the folder (and missing parents) if it does not exist. With
        ``False`` nothing is created: the nearest existing parent is checked
        to be a writable folder instead.

    Returns
    -------
    pathlib.Path
        The folder.

    Raises
    ------
    ValueError
        When ``out`` is a file, or the folder cannot be created or written.
    """
    if not isinstance(out, (str, os.PathLike)):
        raise TypeError(f"out must be a path, got {type(out).__name__} {out!r}")
    if not isinstance(create, (bool, np.bool_)):
        raise TypeError(f"create must be a bool, got {create!r}")
    path = Path(out)
    if not str(out):
        raise ValueError("out must be a folder, got ''")
    if path.exists() and not path.is_dir():
        raise ValueError(f"out must be a folder, got {str(path)!r}, which is a file")
    created: list[Path] = []
    try:
        missing = []
        p = path.absolute()
        while not p.exists():
            missing.append(p)
            p = p.parent
        if not p.is_dir():
            raise NotADirectoryError(20, f"{str(p)!r} is not a folder")
        if create:
            for p in reversed(missing):
                p.mkdir()
                created.append(p)
            fd, probe = tempfile.mkstemp(prefix=".probe.", dir=path)
            os.close(fd)
            os.unlink(probe)
        else:
            os.rmdir(tempfile.mkdtemp(prefix=".probe.", dir=p))
    except OSError as exc:
        for p in reversed(created):
            try:
                p.rmdir()
            except OSError:
                pass
        raise ValueError(
            f"out must be a writable folder, got {str(path)!r} ({exc.strerror or exc})"
        ) from None
    return path


def _model_name(tracker: str, trained_stage: int, run: int) -> str:
    return f"{tracker}-model-stage{trained_stage}-run{run}.pkl"


@dataclass(frozen=True)
class Store:
    """The part of an output folder that belongs to one configuration.

    Parameters
    ----------
    root : pathlib.Path
        The output folder (it exists).
    config : ExperimentConfig
        The configuration whose records and models are read and written.

    Notes
    -----
    Records live in ``root/runs/<config.key()>/``, trained models in
    ``root/models/<config.training_key()>/`` (variants that differ only in the
    test share their training). Use :meth:`open` to make one.
    """

    root: Path
    config: ExperimentConfig

    @classmethod
    def open(cls, out: str | os.PathLike, config: ExperimentConfig) -> Store:
        """The store of ``config`` in the folder ``out`` (created if missing).

        Parameters
        ----------
        out : str or path-like
            Output folder.
        config : ExperimentConfig
            The configuration.

        Returns
        -------
        Store
        """
        if not isinstance(config, ExperimentConfig):
            raise TypeError(f"config must be an ExperimentConfig, got {type(config).__name__}")
        return cls(check_output_dir(out), config)

    @property
    def runs_dir(self) -> Path:
        """Folder of this configuration's run records."""
        return self.root / "runs" / self.config.key()

    @property
    def models_dir(self) -> Path:
        """Folder of this configuration's trained models."""
        return self.root / "models" / self.config.training_key()

    def load_records(self, wanted: Iterable[tuple[str, int, int]]) -> dict:
        """The finished records among ``wanted`` (damaged ones are left out, to be recomputed).

        Parameters
        ----------
        wanted : iterable of (str, int, int)
            ``(tracker, stage, run)`` keys.

        Returns
        -------
        dict
            ``{(tracker, stage, run): RunRecord}`` for the records found intact.
        """
        found = {}
        for key in wanted:
            p = self.runs_dir / _record_name(*key)
            try:
                text = p.read_text(encoding="utf-8")
            except FileNotFoundError:
                continue
            try:
                rec = RunRecord.from_json(text)
            except (ValueError, KeyError, TypeError):
                continue  # a damaged record is recomputed
            if (rec.tracker, rec.stage, rec.run) == key:
                found[key] = rec
        return found

    def open_runs(self) -> None:
        """Create the records' folder and write its ``config.json`` once."""
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        cfg_path = self.runs_dir / "config.json"
        if not cfg_path.exists():
            atomic_write(cfg_path,
                         json.dumps(self.config.to_dict(), indent=1, sort_keys=True) + "\n")

    def save_record(self, record: RunRecord) -> None:
        """Write one record atomically.

        Parameters
        ----------
        record : RunRecord
            A finished test trip.
        """
        atomic_write(self.runs_dir / record.filename, record.to_json())

    def load_models(self, tracker: str, keys: Iterable[tuple[int, int]]) -> dict:
        """The trained models among ``keys`` (damaged ones are left out, to be trained again).

        Parameters
        ----------
        tracker : str
            Tracker name.
        keys : iterable of (int, int)
            ``(stage trained, run)``, stage 0 for the all-at-once training.

        Returns
        -------
        dict
            ``{(stage, run): Trained}`` for the models found.
        """
        import pickle

        found = {}
        for s, r in keys:
            try:
                obj = pickle.loads((self.models_dir / _model_name(tracker, s, r)).read_bytes())
            except FileNotFoundError:
                continue
            except Exception:  # a damaged cache entry is trained again
                continue
            if isinstance(obj, Trained):
                found[(s, r)] = obj
        return found

    def save_models(self, tracker: str, trained: Mapping[tuple[int, int], Trained]) -> None:
        """Write trained models atomically.

        Parameters
        ----------
        tracker : str
            Tracker name.
        trained : dict
            ``{(stage trained, run): Trained}``.
        """
        import pickle

        if not trained:
            return
        self.models_dir.mkdir(parents=True, exist_ok=True)
        for (s, r), t in trained.items():
            atomic_write(self.models_dir / _model_name(tracker, s, r),
                         pickle.dumps(t, protocol=pickle.HIGHEST_PROTOCOL))
