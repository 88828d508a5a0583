"""What an output folder holds, and the only code that writes it.

Layout of a folder ``DIR`` (see :class:`Store`; :doc:`/output_folder` explains it
for users):

- ``DIR/.mentaltrack.lock`` -- the folder's lock: one process at a time
  writes the folder (:meth:`Store.open`); it holds the holder's process id;
- ``DIR/runs/<config key>/config.json`` -- the configuration of the records
  beside it (for the reader; nothing trusts it);
- ``DIR/runs/<config key>/<tracker>-stage<k>-run<r>.json`` -- one
  :class:`RunRecord` per finished test trip, as JSON (format
  ``mentaltrack.run-record``);
- ``DIR/models/<training key>/<tracker>-model-stage<s>-run<r>.npz`` -- one
  :class:`Trained` per trained (stage, run) of a learning tracker (``s = 0``
  for the all-at-once training), as a checksummed archive of arrays plus JSON
  (format ``mentaltrack.model``; :func:`mentaltrack.learners.io.encode_archive`);
- ``DIR/development/<unit key>/<condition>-run<r>.json`` -- one finished
  (condition, run) unit of ``mentaltrack develop``, as checksummed JSON
  (format ``mentaltrack.development-run``, :mod:`mentaltrack.tasks.development`);
- the outputs of each command (``summary.json``, ``choices.csv``, figures,
  ``variants.json`` ...) at the top, with ``DIR/<command>.manifest.json``, the
  digest of each of them, written last (:meth:`Store.commit`).

What a folder holds is data, never code: nothing is unpickled, archives are
read with ``allow_pickle=False``, and a model is rebuilt from its arrays and
JSON by the :class:`ModelCodec` of the tracker that trained it.

Every record and model carries a SHA-256 digest of its whole content and its
*binding*: the configuration key, tracker, stage and run it belongs to, and
the version of the tracker that computed it. On reading, a file that is
unreadable, not UTF-8, not the expected JSON or archive, of another format,
fails its digest, is bound to another (key, tracker, stage, run), or whose
content does not fit the configuration (e.g. a ``chosen`` of the wrong
length), is *damaged*: it is reported with one :class:`DamagedFileWarning`
naming it and recomputed, never used and never a crash. Something that is
not a regular file in a record's or model's place (a folder, say) is moved
aside to ``<name>.damaged`` first. One bound to the same run by another
version of its tracker is *stale*: recomputed too, with one
:class:`StaleFileWarning` per tracker. A store opened to read only
(:meth:`Store.open` with ``readonly=True``) writes nothing, shares the lock
with other readers, and raises :class:`DamagedFileError` instead of
recomputing. The digests detect damage and mix-ups, not a forger who
recomputes them; since nothing is unpickled, a forged file can change numbers
but cannot run code.

Every file is written atomically (:func:`atomic_write`: a temporary file in
the same folder, flushed, then ``os.replace``), so an interrupted run never
leaves half a file. The outputs of a command are published as one commit:
written into a staging folder, which is renamed to ``DIR/.commit-<command>``
(the commit point), then moved into place, the old manifest removed first and
the new one moved last. A commit interrupted after its commit point is
finished by the next :meth:`Store.open`; one interrupted before it is thrown
away, leaving the previous outputs and their manifest as they were. So a
manifest present means every output it lists is of the same commit
(:meth:`Store.verify_outputs` checks them).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shutil
import sys
import tempfile
import threading
import warnings
import weakref
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mentaltrack.tasks.config import RECORD_FORMAT, ExperimentConfig

__all__ = [
    "RunRecord",
    "Trained",
    "ModelCodec",
    "PLAIN_DATA",
    "Store",
    "Commit",
    "FolderInUseError",
    "DamagedFileWarning",
    "StaleFileWarning",
    "DamagedFileError",
    "atomic_write",
    "check_output_dir",
]

_UMASK = os.umask(0)
os.umask(_UMASK)

#: Format names of the files the store writes.
_RECORD_KIND = "mentaltrack.run-record"
_MODEL_KIND = "mentaltrack.model"
_MODEL_VERSION = 1
_MANIFEST_KIND = "mentaltrack.outputs"
_MANIFEST_VERSION = 1
_LOCK_NAME = ".mentaltrack.lock"
#: The temporary files of :func:`atomic_write` (``mkstemp``: 8 random characters).
_TEMPORARY = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$")
#: The largest JSON file read (a record is a few kB): larger ones are damaged.
_MAX_JSON_BYTES = 64 * 2**20
#: Accept a record or model written by any version of its tracker (a reader's choice).
_ANY_VERSION = object()


class DamagedFileWarning(UserWarning):
    """A file of an output folder was damaged or foreign; it is recomputed, never used."""


class StaleFileWarning(DamagedFileWarning):
    """Records or models of an output folder were written by another version of their tracker.

    They are recomputed, never used (:attr:`TrackerSpec.version
    <mentaltrack.tasks.TrackerSpec.version>`). A subclass of
    :class:`DamagedFileWarning`, so that what reports or filters damaged files
    reports or filters stale ones too.
    """


class DamagedFileError(ValueError):
    """A file of an output folder is damaged or foreign where nothing may be recomputed.

    Raised by a store opened read-only (:meth:`Store.open` with
    ``readonly=True``, as :meth:`ExperimentResult.load
    <mentaltrack.tasks.ExperimentResult.load>` does) instead of a
    :class:`DamagedFileWarning`.
    """


class FolderInUseError(RuntimeError):
    """Another process holds the output folder's lock."""


# ------------------------------------------------------------------ records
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

    def to_dict(self) -> dict:
        """The record as JSON-ready values (arrays as nested lists).

        Returns
        -------
        dict
            ``tracker, stage, run, chosen, view, belief, visible,
            failed_steps, training``.
        """
        return {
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

    @classmethod
    def from_dict(cls, data: Any, *, n_locations: int | None = None, n_cups: int = 3
                  ) -> RunRecord:
        """Rebuild a record from :meth:`to_dict`, checking every field.

        Parameters
        ----------
        data : dict
            As written by :meth:`to_dict`.
        n_locations : int, optional
            The number of locations the record must have (any when None).
        n_cups : int
            The number of cups.

        Returns
        -------
        RunRecord

        Raises
        ------
        ValueError
            When a field is missing, of the wrong type or shape, or out of
            range (a ``chosen`` index outside the cups, a non-finite bearing).
        """
        if not isinstance(data, dict):
            raise ValueError(f"record must be a JSON object, got a {type(data).__name__}")
        want = {"tracker", "stage", "run", "chosen", "view", "belief", "visible",
                "failed_steps", "training"}
        if set(data) - {"format"} != want:
            raise ValueError(f"record must have the fields {sorted(want)}, got {sorted(data)}")
        tracker = data["tracker"]
        if not isinstance(tracker, str) or not tracker:
            raise ValueError(f"record's tracker must be a name, got {tracker!r}")
        ints = {}
        for k in ("stage", "run", "failed_steps"):
            v = data[k]
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"record's {k} must be an integer >= 0, got {v!r}")
            ints[k] = v
        chosen = _list_array("chosen", data["chosen"], np.int64, 1)
        n = chosen.shape[0] if n_locations is None else n_locations
        if chosen.shape != (n,):
            raise ValueError(f"record's chosen must have {n} entries, got shape {chosen.shape}")
        if ((chosen < 0) | (chosen >= n_cups)).any():
            raise ValueError(f"record's chosen must be cup indices 0..{n_cups - 1}")
        arrays = {}
        for k, dtype in (("view", float), ("belief", float), ("visible", bool)):
            a = _list_array(k, data[k], dtype, 2)
            if a.shape != (n, n_cups):
                raise ValueError(f"record's {k} must have shape ({n}, {n_cups}), got {a.shape}")
            if dtype is float and not np.isfinite(a).all():
                raise ValueError(f"record's {k} must be finite")
            arrays[k] = a
        training = data["training"]
        if training is not None and not isinstance(training, dict):
            raise ValueError(f"record's training must be an object or null, got {training!r:.80}")
        return cls(tracker, ints["stage"], ints["run"], chosen, arrays["view"],
                   arrays["belief"], arrays["visible"], ints["failed_steps"], training)

    def to_json(self) -> str:
        """The record as JSON text (floats written exactly, by ``repr``).

        Returns
        -------
        str
            :meth:`to_dict` with ``"format"``: :data:`RECORD_FORMAT`.
        """
        return json.dumps({"format": RECORD_FORMAT, **self.to_dict()}, sort_keys=True) + "\n"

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

        Raises
        ------
        ValueError
            When the text is not JSON, not of format :data:`RECORD_FORMAT`, or
            a field is wrong (see :meth:`from_dict`).
        """
        if not isinstance(text, str):
            raise TypeError(f"text must be a str, got {type(text).__name__}")
        try:
            d = json.loads(text)
        except ValueError as exc:
            raise ValueError(f"text must be a record's JSON, got invalid JSON ({exc})") from None
        if not isinstance(d, dict) or d.get("format") != RECORD_FORMAT:
            got = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise ValueError(f"text must be a record of format {RECORD_FORMAT}, got format "
                             f"{got!r}")
        try:
            return cls.from_dict(d)
        except ValueError as exc:
            raise ValueError(f"text holds a bad record: {exc}") from None


def _list_array(name: str, value: Any, dtype: Any, ndim: int) -> np.ndarray:
    """A JSON nested list as an array of ``dtype`` (no silent casts of bools or floats)."""
    try:
        a = np.array(value)
    except ValueError as exc:  # ragged
        raise ValueError(f"record's {name} must be a regular array: {exc}") from None
    kinds = {np.int64: "i", float: "if", bool: "b"}[dtype]
    if a.ndim != ndim or (a.size and a.dtype.kind not in kinds):
        raise ValueError(f"record's {name} must be a {ndim}-d array of {np.dtype(dtype).name}, "
                         f"got dtype {a.dtype} and shape {a.shape}")
    return a.astype(dtype)


def _record_name(tracker: str, stage_: int, run: int) -> str:
    return f"{tracker}-stage{stage_}-run{run}.json"


def _model_name(tracker: str, trained_stage: int, run: int) -> str:
    return f"{tracker}-model-stage{trained_stage}-run{run}.npz"


# ------------------------------------------------------------------- models
@dataclass(frozen=True)
class Trained:
    """One run's outcome of training one stage.

    Attributes
    ----------
    model : object
        The trained model, given to the builder as ``model``. It is stored as
        arrays plus JSON by the tracker's :class:`ModelCodec`: by default
        (:data:`PLAIN_DATA`) it must be plain data -- NumPy arrays and scalars,
        numbers, str, bool, None, and lists, tuples and str-keyed dicts of
        them.
    info : dict
        JSON-ready training facts; ``"steps"`` (int, the training steps taken
        in this stage) is used for steps to criterion.
    """

    model: Any
    info: dict


@dataclass(frozen=True)
class ModelCodec:
    """How a tracker's trained model becomes arrays plus JSON, and back.

    Parameters
    ----------
    name : str
        Name written in each model file; a file written by another codec is
        damaged for this one.
    encode : callable
        ``encode(model) -> (arrays, meta)``: a dict of str to numeric or bool
        NumPy arrays and a JSON-ready dict.
    decode : callable
        ``decode(arrays, meta) -> model``, the inverse of ``encode``; it
        raises ``ValueError`` (or ``TypeError``/``KeyError``) on a content it
        cannot rebuild from.

    Notes
    -----
    The experiment uses ``decode(encode(model))`` for the test and for the
    next stage's start even when the model is fresh from training, so a run
    resumed from the folder is bit for bit the run computed at once.
    """

    name: str
    encode: Callable[[Any], tuple[Mapping[str, np.ndarray], dict]]
    decode: Callable[[Mapping[str, np.ndarray], dict], Any]

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"name must be a non-empty str, got {self.name!r}")
        for k in ("encode", "decode"):
            if not callable(getattr(self, k)):
                raise TypeError(f"{k} must be callable, got {getattr(self, k)!r}")

    def round_trip(self, model: Any) -> tuple[Any, dict[str, np.ndarray], dict]:
        """Encode a model and decode it again.

        Parameters
        ----------
        model : object
            A trained model.

        Returns
        -------
        model : object
            ``decode(encode(model))``.
        arrays : dict of str to numpy.ndarray
            The encoded arrays (read-only copies).
        meta : dict
            The encoded JSON (a deep copy made of JSON values only).

        Raises
        ------
        TypeError
            When ``encode`` gives something else than arrays plus JSON.
        """
        out = self.encode(model)
        if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[0], Mapping)
                and isinstance(out[1], Mapping)):
            raise TypeError(f"the {self.name!r} codec's encode must return (arrays, meta), got "
                            f"{str(out)[:200]}")
        arrays = {}
        for k, v in out[0].items():
            a = np.array(v)
            if not isinstance(k, str) or a.dtype.kind not in "biuf":
                raise TypeError(f"the {self.name!r} codec's arrays must be numeric NumPy arrays "
                                f"with str names, got {k!r}: dtype {a.dtype}")
            a.setflags(write=False)
            arrays[k] = a
        try:
            meta = json.loads(json.dumps(dict(out[1])))
        except (TypeError, ValueError) as exc:
            raise TypeError(f"the {self.name!r} codec's meta must hold JSON values only: "
                            f"{exc}") from None
        return self.decode(arrays, meta), arrays, meta


def _encode_plain(value: Any, arrays: dict, where: str) -> Any:
    if value is None or isinstance(value, (bool, str)):
        return {"json": value}
    if isinstance(value, int) and not isinstance(value, bool):
        return {"json": value}
    if isinstance(value, float):
        if not math.isfinite(value):
            raise TypeError(f"{where} must hold finite floats outside arrays, got {value!r} "
                            "(put it in a NumPy array)")
        return {"json": value}
    if isinstance(value, (np.ndarray, np.generic)):
        a = np.asarray(value)
        if a.dtype.kind not in "biuf":
            raise TypeError(f"{where} must hold numeric or bool arrays, got dtype {a.dtype}")
        name = f"a{len(arrays)}"
        arrays[name] = np.array(a, order="C")
        return {"scalar" if isinstance(value, np.generic) else "array": name}
    if isinstance(value, (list, tuple)):
        items = [_encode_plain(v, arrays, f"{where}[{i}]") for i, v in enumerate(value)]
        return {"tuple" if isinstance(value, tuple) else "list": items}
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{where} must have str keys, got {k!r}")
            out[k] = _encode_plain(v, arrays, f"{where}[{k!r}]")
        return {"dict": out}
    raise TypeError(
        f"{where} must be plain data (NumPy arrays and scalars, numbers, str, bool, None, and "
        f"lists, tuples and str-keyed dicts of them), got {type(value).__name__}; give the "
        "TrackerSpec a ModelCodec to store other models"
    )


def _decode_plain(node: Any, arrays: Mapping[str, np.ndarray]) -> Any:
    if not isinstance(node, dict) or len(node) != 1:
        raise ValueError(f"plain-data node must be a one-entry object, got {node!r:.80}")
    (tag, v), = node.items()
    if tag == "json":
        if v is not None and not isinstance(v, (bool, int, float, str)):
            raise ValueError(f"plain-data value must be a JSON scalar, got {v!r:.80}")
        return v
    if tag in ("array", "scalar"):
        if not isinstance(v, str) or v not in arrays:
            raise ValueError(f"plain-data array {v!r:.80} is missing")
        a = np.array(arrays[v])
        return a[()] if tag == "scalar" else a
    if tag in ("list", "tuple"):
        if not isinstance(v, list):
            raise ValueError(f"plain-data {tag} must be a JSON list")
        items = [_decode_plain(x, arrays) for x in v]
        return tuple(items) if tag == "tuple" else items
    if tag == "dict":
        if not isinstance(v, dict):
            raise ValueError("plain-data dict must be a JSON object")
        return {k: _decode_plain(x, arrays) for k, x in v.items()}
    raise ValueError(f"plain-data node has an unknown tag {tag!r:.40}")


def _plain_encode(model: Any) -> tuple[dict[str, np.ndarray], dict]:
    arrays: dict[str, np.ndarray] = {}
    tree = _encode_plain(model, arrays, "Trained.model")
    return arrays, {"tree": tree}


def _plain_decode(arrays: Mapping[str, np.ndarray], meta: dict) -> Any:
    if not isinstance(meta, dict) or set(meta) != {"tree"}:
        raise ValueError("plain-data meta must be {'tree': ...}")
    return _decode_plain(meta["tree"], arrays)


#: The codec of a :class:`TrackerSpec <mentaltrack.tasks.TrackerSpec>` that gives
#: none: the model is plain data (NumPy arrays and scalars, numbers, str, bool,
#: None, and lists, tuples and str-keyed dicts of them), stored exactly, types
#: included.
PLAIN_DATA = ModelCodec("plain-data", _plain_encode, _plain_decode)


# -------------------------------------------------------------- file writes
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


def _fsync_dir(path: Path) -> None:
    """Make the renames inside a folder durable (where the OS allows it)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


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


# -------------------------------------------------------------------- lock
class _FolderLock:
    """An advisory lock on ``DIR/.mentaltrack.lock``, re-entrant within a process.

    Exclusive for a writer; shared for readers (:meth:`Store.open` with
    ``readonly=True``), which exclude writers but not each other.
    """

    _held: dict[str, list] = {}  # real path -> [fd or None, count, pid, shared]
    _guard = threading.Lock()

    @classmethod
    def acquire(cls, root: Path, timeout: float | None, *, shared: bool = False
                ) -> tuple[str, bool]:
        """Take the lock of ``root``: ``(key, first)``, ``first`` when not already held here."""
        import time

        key = os.path.realpath(root)
        with cls._guard:
            entry = cls._held.get(key)
            if entry is not None and entry[2] == os.getpid():
                if entry[3] and not shared:
                    raise FolderInUseError(
                        f"{str(root)!r} is open read-only in this process; close that store "
                        "before writing the folder")
                entry[1] += 1
                return key, False
        path = Path(key) / _LOCK_NAME
        fd: int | None = None
        if shared:  # a reader creates nothing: the folder's lock if it has one, else none
            for flags in (os.O_RDWR, os.O_RDONLY):
                try:
                    fd = os.open(path, flags)
                    break
                except OSError:
                    continue
        else:
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~_UMASK)
            except OSError as exc:
                raise ValueError(f"out must be a writable folder: cannot open its lock "
                                 f"{str(path)!r} ({exc.strerror or exc})") from None
        deadline = None if timeout is None else time.monotonic() + timeout
        while fd is not None:
            if _try_lock(fd, shared):
                break
            if deadline is not None and time.monotonic() >= deadline:
                try:
                    holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
                except OSError:
                    holder = ""
                os.close(fd)
                who = f"process {holder}" if holder.isdigit() else "another process"
                raise FolderInUseError(
                    f"{str(root)!r} is in use by {who} (mentaltrack); wait for it to finish or "
                    "give another output folder"
                )
            time.sleep(0.05)
        if fd is not None and not shared:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        with cls._guard:
            cls._held[key] = [fd, 1, os.getpid(), shared]
        return key, True

    @classmethod
    def release(cls, key: str) -> None:
        """Release one acquisition of the lock ``key``."""
        with cls._guard:
            entry = cls._held.get(key)
            if entry is None or entry[2] != os.getpid():
                return
            entry[1] -= 1
            if entry[1] > 0:
                return
            del cls._held[key]
        fd, shared = entry[0], entry[3]
        if fd is None:
            return
        if not shared:
            try:
                os.ftruncate(fd, 0)
            except OSError:
                pass
        _unlock(fd)
        os.close(fd)


# (a platform check, not try/except ImportError: type checkers then read only the
# current platform's branch, as msvcrt's names exist only in its Windows stubs)
if sys.platform == "win32":  # pragma: no cover - Windows
    import msvcrt

    def _try_lock(fd: int, shared: bool = False) -> bool:  # no shared locks: exclusive
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True

    def _unlock(fd: int) -> None:
        msvcrt.locking(fd, msvcrt.LK_UNLCK, 1)

else:  # POSIX
    import fcntl

    def _try_lock(fd: int, shared: bool = False) -> bool:
        try:
            fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        return True

    def _unlock(fd: int) -> None:
        fcntl.flock(fd, fcntl.LOCK_UN)


# -------------------------------------------------------------------- store
class Store:
    """An output folder, locked for this process: its records, models and outputs.

    Make one with :meth:`open` (a context manager; :meth:`close` releases the
    lock). Records and models are read and written per configuration; the
    outputs of a command are published with :meth:`commit`.

    Parameters
    ----------
    root : pathlib.Path
        The folder.
    lock_key : str
        The lock held (from :meth:`open`).
    readonly : bool
        A reader's store (from ``open(..., readonly=True)``): it writes
        nothing, and a damaged or foreign file is a :class:`DamagedFileError`.

    Notes
    -----
    Records of a configuration live in ``root/runs/<config.key()>/``, its
    trained models in ``root/models/<config.training_key()>/`` (variants that
    differ only in the test share their training). See the module docstring
    for the formats, the checks on reading and the commit of outputs.
    """

    def __init__(self, root: Path, lock_key: str, readonly: bool = False) -> None:
        self._root = Path(root)
        self._lock_key = lock_key
        self._readonly = bool(readonly)
        self._finalizer = weakref.finalize(self, _FolderLock.release, lock_key)
        self._configs: set[str] = set()  # configuration keys whose config.json is checked
        self._stale: list[tuple[Path, Any]] = []  # (file, its version) left out as stale
        self._stale_batch: dict | None = None  # tracker -> what to report, in a batch

    @classmethod
    def open(cls, out: str | os.PathLike, *, timeout: float | None = 0.0,
             readonly: bool = False) -> Store:
        """Lock the folder ``out`` (created if missing) and finish or discard an interrupted commit.

        Parameters
        ----------
        out : str or path-like
            Output folder.
        timeout : float or None
            Seconds to wait for another process's lock: 0 (default) fails at
            once, None waits for ever. The same process may open a folder it
            holds again (the lock counts; only the first open recovers).
        readonly : bool
            Open an existing folder to read it only: the lock is shared (other
            readers may hold it too, a writer may not; a folder without a lock
            file, such as a copy without its hidden files, is read without
            one), nothing is created, recovered or written, and a damaged or
            foreign file raises :class:`DamagedFileError` instead of being
            recomputed.

        Returns
        -------
        Store

        Raises
        ------
        FolderInUseError
            When another process holds the folder's lock after ``timeout``
            (for a reader: a writer holds it).
        ValueError
            When ``out`` is not a writable folder (with ``readonly``: not a
            folder).
        FileNotFoundError
            With ``readonly``, when ``out`` does not exist.
        """
        if timeout is not None:
            from mentaltrack.dynamics._validation import check_nonnegative

            timeout = check_nonnegative("timeout", timeout)
        if not isinstance(readonly, (bool, np.bool_)):
            raise TypeError(f"readonly must be a bool, got {readonly!r}")
        if readonly:
            if not isinstance(out, (str, os.PathLike)):
                raise TypeError(f"out must be a path, got {type(out).__name__} {out!r}")
            if not str(out):
                raise ValueError("out must be a folder, got ''")
            root = Path(out)
            if not root.exists():
                raise FileNotFoundError(f"out must be an existing folder to read, got "
                                        f"{str(root)!r}, which does not exist")
            if not root.is_dir():
                raise ValueError(f"out must be a folder, got {str(root)!r}, which is a file")
            key, _ = _FolderLock.acquire(root, timeout, shared=True)
            return cls(root, key, readonly=True)
        root = check_output_dir(out)
        key, first = _FolderLock.acquire(root, timeout)
        store = cls(root, key)
        if first:  # a nested open (same process) must not touch a commit in progress
            try:
                store._recover()
            except BaseException:
                store.close()
                raise
        return store

    def close(self) -> None:
        """Release the folder's lock (once per :meth:`open`)."""
        self._finalizer()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def root(self) -> Path:
        """The output folder."""
        return self._root

    @property
    def readonly(self) -> bool:
        """Whether the store was opened to read only (``open(..., readonly=True)``)."""
        return self._readonly

    def _check_open(self) -> None:
        if not self._finalizer.alive:
            raise ValueError(f"the store of {str(self._root)!r} is closed")

    def _check_writable(self) -> None:
        self._check_open()
        if self._readonly:
            raise ValueError(f"the store of {str(self._root)!r} is open read-only")

    # ------------------------------------------------------------ recovery
    def _recover(self) -> None:
        """Finish a commit past its commit point, discard staging and temporaries."""
        for journal in sorted(self._root.glob(".commit-*")):
            if journal.is_dir():
                _finish_commit(self._root, journal, journal.name[len(".commit-"):])
        for staging in self._root.glob(".staging-*"):
            shutil.rmtree(staging, ignore_errors=True)
        for folder in (*self._root.glob("runs/*"), *self._root.glob("models/*"),
                       *self._root.glob("development/*")):
            if folder.is_dir():
                for tmp in folder.iterdir():
                    if _TEMPORARY.match(tmp.name) and tmp.is_file():
                        tmp.unlink(missing_ok=True)

    # ---------------------------------------------------------- places
    def runs_dir(self, config: ExperimentConfig) -> Path:
        """Folder of a configuration's run records.

        Parameters
        ----------
        config : ExperimentConfig
            The configuration.

        Returns
        -------
        pathlib.Path
            ``root/runs/<config.key()>``.
        """
        return self._root / "runs" / _check_config(config).key()

    def record_path(self, config: ExperimentConfig, tracker: str, stage: int, run: int) -> Path:
        """Where the record of one (tracker, stage, run) of a configuration is kept.

        Parameters
        ----------
        config : ExperimentConfig
            The configuration.
        tracker : str
            Tracker name.
        stage : int
            Stage number.
        run : int
            Run index.

        Returns
        -------
        pathlib.Path
            ``root/runs/<config.key()>/<tracker>-stage<k>-run<r>.json``.
        """
        return self.runs_dir(config) / _record_name(tracker, stage, run)

    def models_dir(self, config: ExperimentConfig) -> Path:
        """Folder of a configuration's trained models.

        Parameters
        ----------
        config : ExperimentConfig
            The configuration.

        Returns
        -------
        pathlib.Path
            ``root/models/<config.training_key()>``.
        """
        return self._root / "models" / _check_config(config).training_key()

    def _folder(self, path: Path) -> Path:
        """Create ``path`` (and parents under root), moving aside what is not a folder."""
        self._check_writable()
        rel = path.relative_to(self._root)
        p = self._root
        for part in rel.parts:
            p = p / part
            if p.exists() and not p.is_dir():
                self._damaged(p, "is not a folder")
            p.mkdir(exist_ok=True)
        return path

    # ------------------------------------------------------- generic data
    def _damaged(self, path: Path, reason: str) -> None:
        if self._readonly:
            raise DamagedFileError(f"{path}: {reason}; a reader does not recompute it (run the "
                                   "command that wrote the folder again to repair it)")
        moved = ""
        if path.is_symlink() or path.exists() and not path.is_file():
            moved = f" (moved aside to {_move_aside(path).name})"
        warnings.warn(DamagedFileWarning(f"{path}: {reason}; it is recomputed{moved}"),
                      stacklevel=3)

    def _read_bytes(self, path: Path, limit: int | None) -> bytes | None:
        """The bytes of a file, None when missing; damaged when not a regular file."""
        if not path.exists() and not path.is_symlink():
            return None
        if not path.is_file():
            self._damaged(path, "is not a regular file")
            return None
        try:
            if limit is not None and path.stat().st_size > limit:
                self._damaged(path, f"is larger than {limit} bytes")
                return None
            return path.read_bytes()
        except OSError as exc:
            self._damaged(path, f"cannot be read ({exc.strerror or exc})")
            return None

    def write_json(self, path: str | os.PathLike, kind: str, binding: Mapping[str, Any],
                   content: Any, *, version: int = 1) -> None:
        """Write JSON data with its binding and digest, atomically.

        Parameters
        ----------
        path : str or path-like
            Where, relative to the folder (its folders are created).
        kind : str
            Format name, checked on reading.
        binding : dict
            JSON-ready facts the content belongs to (e.g. configuration key,
            tracker, stage, run), checked on reading.
        content : object
            JSON-ready content.
        version : int
            Format version, checked on reading.
        """
        from mentaltrack.learners.io import archive_digest

        self._check_writable()
        dest = self._root / path
        self._folder(dest.parent)
        doc = {"format": kind, "format_version": version, "binding": dict(binding),
               "content": content}
        doc["sha256"] = archive_digest(doc, {})
        atomic_write(dest, json.dumps(doc, sort_keys=True) + "\n")

    def read_json(self, path: str | os.PathLike, kind: str, binding: Mapping[str, Any], *,
                  version: int = 1) -> Any:
        """Read what :meth:`write_json` wrote, or None when it is missing or damaged.

        Parameters
        ----------
        path : str or path-like
            Where, relative to the folder.
        kind : str
            The format name it must have.
        binding : dict
            The binding it must have.
        version : int
            The format version it must have.

        Returns
        -------
        object or None
            The content; None when the file is missing, or damaged (then a
            :class:`DamagedFileWarning` names it).
        """
        p = self._root / path
        doc = self._read_json_doc(p, kind, version)
        if doc is None or not self._bound(p, doc["binding"], binding):
            return None
        return doc["content"]

    def _read_json_doc(self, p: Path, kind: str, version: int) -> dict | None:
        """A JSON document of :meth:`write_json` whose format and digest are right, or None."""
        from mentaltrack.learners.io import archive_digest

        self._check_open()
        raw = self._read_bytes(p, _MAX_JSON_BYTES)
        if raw is None:
            return None
        try:
            doc = json.loads(raw.decode("utf-8"))
        except UnicodeDecodeError:
            self._damaged(p, "is not UTF-8 text")
            return None
        except ValueError as exc:
            self._damaged(p, f"is not JSON ({exc})")
            return None
        if not isinstance(doc, dict):
            self._damaged(p, f"is a JSON {type(doc).__name__}, not a {kind} object")
            return None
        if doc.get("format") != kind or doc.get("format_version") != version:
            self._damaged(p, f"is not a {kind} file of version {version} (format "
                          f"{doc.get('format')!r:.60}, version {doc.get('format_version')!r:.20})")
            return None
        if set(doc) != {"format", "format_version", "binding", "content", "sha256"}:
            self._damaged(p, f"has unexpected fields {sorted(doc)}")
            return None
        if doc["sha256"] != archive_digest(doc, {}):
            self._damaged(p, "does not match its checksum (edited or damaged)")
            return None
        return doc

    def _bound(self, p: Path, found: Any, binding: Mapping[str, Any],
               tracker_version: Any = None) -> bool:
        """Whether a file's binding is ``binding`` (and, unless None, ``tracker_version``).

        A file bound to the same (key, tracker, stage, run) but another
        version of the tracker is *stale*: noted in ``self._stale`` (reported
        by :meth:`_warn_stale`), not damaged. ``tracker_version`` is
        :data:`_ANY_VERSION` to accept any.
        """
        want = _jsonish(binding)
        if tracker_version is not None and isinstance(found, dict):
            theirs = found.get("version")
            rest = {k: v for k, v in found.items() if k != "version"}
            if rest == want and (tracker_version is _ANY_VERSION or theirs == tracker_version):
                return True
            if rest == want:
                self._stale.append((p, theirs))
                return False
        elif found == want:
            return True
        self._damaged(p, f"belongs to {found!r:.200}, not {dict(binding)!r:.200}")
        return False

    def _warn_stale(self, what: str, tracker: str, version: str) -> None:
        """Report the stale files noted since the last call: one :class:`StaleFileWarning`.

        ``what`` names one file (``"record"``). Within :meth:`batch_stale_warnings`
        the report waits for the end of the block.
        """
        stale, self._stale = self._stale, []
        if not stale:
            return
        batch = {} if self._stale_batch is None else self._stale_batch
        entry = batch.setdefault(tracker, {"counts": {}, "found": set(), "folders": set(),
                                           "version": version})
        entry["counts"][what] = entry["counts"].get(what, 0) + len(stale)
        entry["found"].update(v for _, v in stale)
        entry["folders"].update(str(f.parent) for f, _ in stale)
        if self._stale_batch is None:
            _emit_stale(batch)

    @contextlib.contextmanager
    def batch_stale_warnings(self) -> Iterator[Store]:
        """A block whose stale files are reported at its end, once per tracker.

        :func:`~mentaltrack.tasks.run_experiment` loads a tracker's records and
        then its models in several batches; within this block they give one
        :class:`StaleFileWarning` per tracker, naming every count (``"4 records
        and 6 trained models of tracker 'mine' ..."``).

        Yields
        ------
        Store
            This store.
        """
        if self._stale_batch is not None:  # nested: the outer block reports
            yield self
            return
        self._stale_batch = {}
        try:
            yield self
        finally:
            batch, self._stale_batch = self._stale_batch, None
            _emit_stale(batch)

    def write_arrays(self, path: str | os.PathLike, kind: str, binding: Mapping[str, Any],
                     arrays: Mapping[str, np.ndarray], meta: Any, *, version: int = 1) -> None:
        """Write arrays plus JSON with their binding, as one checksummed archive, atomically.

        Parameters
        ----------
        path : str or path-like
            Where, relative to the folder (its folders are created).
        kind : str
            Format name, checked on reading.
        binding : dict
            JSON-ready facts the content belongs to, checked on reading.
        arrays : dict of str to numpy.ndarray
            Numeric or bool arrays.
        meta : object
            JSON-ready description.
        version : int
            Format version, checked on reading.
        """
        from mentaltrack import __version__
        from mentaltrack.learners.io import encode_archive

        self._check_writable()
        dest = self._root / path
        self._folder(dest.parent)
        header = {"format": kind, "format_version": version, "library_version": __version__,
                  "binding": dict(binding), "meta": meta}
        atomic_write(dest, encode_archive(header, arrays))

    def read_arrays(self, path: str | os.PathLike, kind: str, binding: Mapping[str, Any], *,
                    version: int = 1) -> tuple[dict[str, np.ndarray], Any] | None:
        """Read what :meth:`write_arrays` wrote, or None when it is missing or damaged.

        Parameters
        ----------
        path : str or path-like
            Where, relative to the folder.
        kind : str
            The format name it must have.
        binding : dict
            The binding it must have.
        version : int
            The format version it must have.

        Returns
        -------
        (dict of str to numpy.ndarray, object) or None
            The arrays and the JSON description; None when the file is
            missing or damaged (then a :class:`DamagedFileWarning` names it).
        """
        p = self._root / path
        got = self._read_archive(p, kind, version)
        if got is None or not self._bound(p, got[0].get("binding"), binding):
            return None
        return got[1], got[0].get("meta")

    def _read_archive(self, p: Path, kind: str, version: int
                      ) -> tuple[dict, dict[str, np.ndarray]] | None:
        """The header and arrays of an archive of :meth:`write_arrays` (digest right), or None."""
        from mentaltrack.learners.io import decode_archive

        self._check_open()
        raw = self._read_bytes(p, None)
        if raw is None:
            return None
        try:
            return decode_archive(raw, str(p), format=kind, versions=(version,))
        except ValueError as exc:
            self._damaged(p, str(exc).removeprefix(f"{p} "))
            return None

    # ----------------------------------------------------------- records
    def load_records(self, config: ExperimentConfig, wanted: Iterable[tuple[str, int, int]],
                     versions: Mapping[str, str] | None = None) -> dict:
        """The finished records among ``wanted``; damaged and stale ones are left out.

        Parameters
        ----------
        config : ExperimentConfig
            The configuration.
        wanted : iterable of (str, int, int)
            ``(tracker, stage, run)`` keys.
        versions : dict of str to str, optional
            The current version of each tracker of ``wanted``
            (:attr:`TrackerSpec.version <mentaltrack.tasks.TrackerSpec.version>`):
            a record written by another version is *stale*, left out to be
            recomputed, with one :class:`StaleFileWarning` per tracker. None
            accepts any version.

        Returns
        -------
        dict
            ``{(tracker, stage, run): RunRecord}`` for the records found intact
            (and of the current version).
        """
        wanted = list(wanted)
        if versions is not None:
            versions = _check_versions(versions, {t for t, _, _ in wanted})
        found = {}
        for tracker in dict.fromkeys(t for t, _, _ in wanted):
            want = _ANY_VERSION if versions is None else versions[tracker]
            mine = [w for w in wanted if w[0] == tracker]
            found.update({w: rec for w, (rec, _) in self._records(config, mine, want).items()})
            if versions is not None:
                self._warn_stale("record", tracker, versions[tracker])
        return found

    def read_records(self, config: ExperimentConfig, wanted: Iterable[tuple[str, int, int]]
                     ) -> dict:
        """The records among ``wanted`` with the version of the tracker that wrote each.

        Parameters
        ----------
        config : ExperimentConfig
            The configuration.
        wanted : iterable of (str, int, int)
            ``(tracker, stage, run)`` keys.

        Returns
        -------
        dict
            ``{(tracker, stage, run): (RunRecord, version)}`` for the records
            found intact, whatever their version (``None`` for a record written
            before trackers had versions). Damaged ones are left out with a
            :class:`DamagedFileWarning` -- or raise :class:`DamagedFileError`
            when the store is read-only.
        """
        return self._records(config, list(wanted), _ANY_VERSION)

    def _records(self, config: ExperimentConfig, wanted: list, want: Any) -> dict:
        runs_dir = self.runs_dir(config)
        if not runs_dir.is_dir():
            return {}
        key = config.key()
        scene = config.scene
        found = {}
        for t, k, r in wanted:
            path = runs_dir / _record_name(t, k, r)
            doc = self._read_json_doc(path, _RECORD_KIND, RECORD_FORMAT)
            if doc is None or not self._bound(path, doc["binding"], _binding(key, t, k, r), want):
                continue
            try:
                rec = RunRecord.from_dict(doc["content"], n_locations=scene.n_locations,
                                          n_cups=scene.n_cups)
            except ValueError as exc:
                self._damaged(path, f"is not a valid record ({exc})")
                continue
            if (rec.tracker, rec.stage, rec.run) != (t, k, r):
                self._damaged(path, f"holds the record of {(rec.tracker, rec.stage, rec.run)}")
                continue
            found[(t, k, r)] = (rec, doc["binding"].get("version"))
        return found

    def save_record(self, config: ExperimentConfig, record: RunRecord, *, version: str) -> None:
        """Write one record atomically (and the records folder's ``config.json`` once).

        Parameters
        ----------
        config : ExperimentConfig
            The configuration it belongs to.
        record : RunRecord
            A finished test trip.
        version : str
            The version of the tracker that made it (it binds the record).
        """
        if not isinstance(record, RunRecord):
            raise TypeError(f"record must be a RunRecord, got {type(record).__name__}")
        version = _check_version(version)
        runs_dir = self._folder(self.runs_dir(config))
        if config.key() not in self._configs:
            cfg_path = runs_dir / "config.json"
            text = json.dumps(config.to_dict(), indent=1, sort_keys=True) + "\n"
            if cfg_path.is_symlink() or cfg_path.exists() and not cfg_path.is_file():
                self._damaged(cfg_path, "is not a regular file")
            if not cfg_path.is_file() or cfg_path.read_bytes() != text.encode():
                atomic_write(cfg_path, text)
            self._configs.add(config.key())
        binding = _binding(config.key(), record.tracker, record.stage, record.run)
        self.write_json((runs_dir / record.filename).relative_to(self._root), _RECORD_KIND,
                        {**binding, "version": version}, record.to_dict(), version=RECORD_FORMAT)

    # ------------------------------------------------------------ models
    def load_models(self, config: ExperimentConfig, tracker: str,
                    keys: Iterable[tuple[int, int]], codec: ModelCodec = PLAIN_DATA, *,
                    version: str | None = None) -> dict:
        """The trained models among ``keys``; damaged and stale ones are left out (trained again).

        Parameters
        ----------
        config : ExperimentConfig
            The configuration.
        tracker : str
            Tracker name.
        keys : iterable of (int, int)
            ``(stage trained, run)``, stage 0 for the all-at-once training.
        codec : ModelCodec
            How the tracker's models are rebuilt.
        version : str, optional
            The tracker's current version: a model trained by another is
            stale, left out with one :class:`StaleFileWarning`. None accepts
            any version.

        Returns
        -------
        dict
            ``{(stage, run): Trained}`` for the models found intact, rebuilt
            by ``codec``.
        """
        if not isinstance(codec, ModelCodec):
            raise TypeError(f"codec must be a ModelCodec, got {type(codec).__name__}")
        if version is not None:
            version = _check_version(version)
        models_dir = self.models_dir(config)
        if not models_dir.is_dir():
            return {}
        key = config.training_key()
        want = _ANY_VERSION if version is None else version
        found = {}
        for s, r in keys:
            path = models_dir / _model_name(tracker, s, r)
            got = self._read_archive(path, _MODEL_KIND, _MODEL_VERSION)
            if got is None or not self._bound(path, got[0].get("binding"),
                                              _binding(key, tracker, s, r), want):
                continue
            meta = got[0].get("meta")
            if not (isinstance(meta, dict) and set(meta) == {"codec", "model", "info"}
                    and isinstance(meta["info"], dict)):
                self._damaged(path, "has a malformed description")
                continue
            if meta["codec"] != codec.name:
                self._damaged(path, f"was written by the codec {meta['codec']!r:.60}, not "
                              f"{codec.name!r}")
                continue
            try:
                model = codec.decode(got[1], meta["model"])
            except (ValueError, TypeError, KeyError, IndexError) as exc:
                self._damaged(path, f"cannot be rebuilt by the {codec.name!r} codec ({exc})")
                continue
            found[(s, r)] = Trained(model, meta["info"])
        if version is not None:
            self._warn_stale("trained model", tracker, version)
        return found

    def save_models(self, config: ExperimentConfig, tracker: str,
                    trained: Mapping[tuple[int, int], Trained | tuple[dict, dict, dict]],
                    codec: ModelCodec = PLAIN_DATA, *, version: str) -> None:
        """Write trained models atomically, one file each.

        Parameters
        ----------
        config : ExperimentConfig
            The configuration.
        tracker : str
            Tracker name.
        trained : dict
            ``{(stage trained, run): Trained}``, or ``{(stage, run): (arrays,
            meta, info)}`` already encoded by ``codec``.
        codec : ModelCodec
            How the tracker's models are encoded.
        version : str
            The version of the tracker that trained them (it binds each model).
        """
        if not isinstance(codec, ModelCodec):
            raise TypeError(f"codec must be a ModelCodec, got {type(codec).__name__}")
        version = _check_version(version)
        if not trained:
            return
        key = config.training_key()
        models_dir = self._folder(self.models_dir(config))
        for (s, r), t in trained.items():
            if isinstance(t, Trained):
                _, arrays, meta = codec.round_trip(t.model)
                info = t.info
            else:
                arrays, meta, info = t
            self.write_arrays((models_dir / _model_name(tracker, s, r)).relative_to(self._root),
                              _MODEL_KIND, {**_binding(key, tracker, s, r), "version": version},
                              arrays, {"codec": codec.name, "model": meta, "info": info},
                              version=_MODEL_VERSION)

    # ----------------------------------------------------------- outputs
    def commit(self, command: str) -> Commit:
        """Start publishing a command's outputs as one commit.

        Parameters
        ----------
        command : str
            The command's name (letters, digits, ``-`` and ``_``): it names
            the manifest ``<command>.manifest.json``.

        Returns
        -------
        Commit
            A context manager: write the outputs into it; they are published
            together when the ``with`` block ends without an exception, and
            thrown away otherwise.
        """
        self._check_writable()
        return Commit(self, command)

    def manifest(self, command: str) -> dict | None:
        """The manifest of a command's last commit, or None if there is none (or it is damaged).

        Parameters
        ----------
        command : str
            The command's name.

        Returns
        -------
        dict or None
            ``{"files": {name: {"sha256": ..., "bytes": ...}}, ...}``.
        """
        _check_command(command)
        return self.read_json(f"{command}.manifest.json", _MANIFEST_KIND,
                              {"command": command}, version=_MANIFEST_VERSION)

    def read_output(self, command: str, name: str) -> bytes:
        """One output of a command's last commit, checked against the commit's manifest.

        Parameters
        ----------
        command : str
            The command's name (``"reproduce"``, ``"variants"`` ...).
        name : str
            The output's file name (e.g. ``"summary.json"``).

        Returns
        -------
        bytes
            The file's content, whose SHA-256 digest and size are the
            manifest's.

        Raises
        ------
        FileNotFoundError
            When the folder holds no manifest of ``command`` (the command
            never finished here), the manifest lists no ``name``, the file is
            missing, or the commit was interrupted while its outputs were
            moved into place.
        DamagedFileError
            When the file or the manifest is damaged (edited, truncated, of
            another command); nothing is recomputed.
        """
        import hashlib

        _check_command(command)
        if not isinstance(name, str):
            raise TypeError(f"name must be a file name (str), got {type(name).__name__}")
        if not name or Path(name).name != name:
            raise ValueError(f"name must be a plain file name, got {name!r}")
        self._check_open()
        root = str(self._root)
        if (self._root / f".commit-{command}").is_dir():
            raise FileNotFoundError(
                f"{root!r}: the last {command} commit was interrupted while its outputs were "
                "moved into place; open the folder for writing once (run a mentaltrack "
                "command on it, or Store.open) to finish it")
        man = self.manifest(command)
        if man is None:
            raise FileNotFoundError(f"{root!r} holds no {command}.manifest.json: `{command}` "
                                    "has not finished writing its outputs there")
        files = man.get("files") if isinstance(man, dict) else None
        facts = files.get(name) if isinstance(files, dict) else None
        if not isinstance(facts, dict):
            raise FileNotFoundError(f"{root!r}: the {command} manifest lists no {name!r}")
        p = self._root / name
        if not p.is_file():
            raise FileNotFoundError(f"{str(p)!r} is missing (the {command} manifest lists it)")
        data = p.read_bytes()
        if hashlib.sha256(data).hexdigest() != facts.get("sha256"):
            raise DamagedFileError(f"{p}: does not match the digest in {command}.manifest.json "
                                   "(edited or damaged since the command wrote it)")
        return data

    def verify_outputs(self, command: str) -> tuple[str, ...]:
        """The outputs of a command that do not match its manifest.

        Parameters
        ----------
        command : str
            The command's name.

        Returns
        -------
        tuple of str
            Names of the files missing or changed since the commit (empty:
            every output is the commit's).

        Raises
        ------
        FileNotFoundError
            When the command has no (intact) manifest in this folder.
        """
        import hashlib

        man = self.manifest(command)
        if man is None:
            raise FileNotFoundError(f"{str(self._root)!r} holds no intact manifest of "
                                    f"{command!r}")
        bad = []
        for name, facts in sorted(man["files"].items()):
            p = self._root / name
            try:
                data = p.read_bytes()
            except OSError:
                bad.append(name)
                continue
            if hashlib.sha256(data).hexdigest() != facts.get("sha256"):
                bad.append(name)
        return tuple(bad)


def _check_command(command: Any) -> str:
    if not isinstance(command, str) or not command or not command.replace("-", "").replace(
            "_", "").isalnum():
        raise ValueError(f"command must be a name of letters, digits, '-' and '_', got "
                         f"{command!r}")
    return command


def _check_config(config: Any) -> ExperimentConfig:
    if not isinstance(config, ExperimentConfig):
        raise TypeError(f"config must be an ExperimentConfig, got {type(config).__name__}")
    return config


def _emit_stale(batch: Mapping[str, dict]) -> None:
    """One :class:`StaleFileWarning` per tracker of a batch of stale files."""
    for tracker, e in batch.items():
        total = sum(e["counts"].values())
        counts = " and ".join(f"{n} {what}{'s' if n > 1 else ''}"
                              for what, n in e["counts"].items())
        found = sorted({"none (an older mentaltrack)" if v is None else repr(v)
                        for v in e["found"]}, key=str)
        many = total > 1
        warnings.warn(StaleFileWarning(
            f"{', '.join(sorted(e['folders']))}: {counts} of tracker {tracker!r} "
            f"{'were' if many else 'was'} written by its version {', '.join(found)}, not the "
            f"current {e['version']!r}; {'they are' if many else 'it is'} recomputed"
        ), stacklevel=4)


def _check_version(version: Any) -> str:
    if not isinstance(version, str) or not version:
        raise TypeError(f"version must be a non-empty str (the tracker's TrackerSpec.version), "
                        f"got {version!r:.80}")
    return version


def _check_versions(versions: Any, trackers: set) -> dict:
    """``versions`` as a dict of tracker name to a version str, covering ``trackers``."""
    if not isinstance(versions, Mapping) or not all(
            isinstance(v, str) and v for v in versions.values()):
        raise TypeError(f"versions must map tracker names to version strings, got "
                        f"{versions!r:.200}")
    missing = sorted(set(trackers) - set(versions))
    if missing:
        raise ValueError(f"versions must give the version of every tracker, got none for "
                         f"{missing}")
    return dict(versions)


def _binding(key: str, tracker: str, stage_: int, run: int) -> dict:
    return {"key": key, "tracker": tracker, "stage": int(stage_), "run": int(run)}


def _jsonish(value: Mapping[str, Any]) -> Any:
    return json.loads(json.dumps(dict(value)))


class Commit:
    """The outputs of one command, published together (see :meth:`Store.commit`).

    Parameters
    ----------
    store : Store
        The open store.
    command : str
        The command's name.

    Notes
    -----
    :attr:`folder` is a staging folder inside the output folder: write each
    output there (:meth:`write`, or any writer given the folder). At the end
    of the ``with`` block the manifest is written into it, the staging folder
    is renamed to ``.commit-<command>`` (the commit point), and its files are
    moved into the output folder: the old manifest removed first, the new one
    moved last.
    """

    def __init__(self, store: Store, command: str) -> None:
        self._store = store
        self._command = _check_command(command)
        self._folder = Path(tempfile.mkdtemp(prefix=f".staging-{command}-", dir=store.root))
        self._done = False

    @property
    def folder(self) -> Path:
        """The staging folder to write the outputs into."""
        return self._folder

    def write(self, name: str, data: str | bytes) -> Path:
        """Write one output into the staging folder.

        Parameters
        ----------
        name : str
            File name (no folder).
        data : str or bytes
            Content (``str`` as UTF-8).

        Returns
        -------
        pathlib.Path
            Where it was staged.
        """
        if not isinstance(name, str) or not name or Path(name).name != name or \
                name.startswith("."):
            raise ValueError(f"name must be a plain file name, got {name!r}")
        path = self._folder / name
        atomic_write(path, data)
        return path

    def __enter__(self) -> Commit:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if self._done:
            return
        self._done = True
        if exc_type is not None:
            shutil.rmtree(self._folder, ignore_errors=True)
            return
        self.publish()

    def publish(self) -> None:
        """Publish the staged outputs (called at the end of the ``with`` block)."""
        import hashlib

        from mentaltrack import __version__
        from mentaltrack.learners.io import archive_digest

        self._done = True
        root = self._store.root
        manifest = f"{self._command}.manifest.json"
        files = {}
        for p in sorted(self._folder.iterdir()):
            if p.name.startswith("."):
                continue  # a writer's temporary
            if not p.is_file() or p.name == manifest:
                raise ValueError(f"a commit holds plain files other than {manifest}, got "
                                 f"{p.name!r}")
            data = p.read_bytes()
            files[p.name] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
        doc = {"format": _MANIFEST_KIND, "format_version": _MANIFEST_VERSION,
               "binding": {"command": self._command},
               "content": {"command": self._command, "library_version": __version__,
                           "files": files}}
        doc["sha256"] = archive_digest(doc, {})
        atomic_write(self._folder / manifest, json.dumps(doc, sort_keys=True, indent=1) + "\n")
        _fsync_dir(self._folder)
        journal = root / f".commit-{self._command}"
        if journal.exists():  # another commit of this command, interrupted: finish it first
            _finish_commit(root, journal, self._command)
        os.rename(self._folder, journal)  # the commit point
        _fsync_dir(root)
        _finish_commit(root, journal, self._command)


def _move_aside(path: Path) -> Path:
    """Rename ``path`` to ``<name>.damaged`` (or ``.damaged<n>``, the first free name)."""
    aside = path.with_name(path.name + ".damaged")
    n = 1
    while aside.exists() or aside.is_symlink():
        aside = path.with_name(f"{path.name}.damaged{n}")
        n += 1
    os.replace(path, aside)
    return aside


def _finish_commit(root: Path, journal: Path, command: str) -> None:
    """Move a committed journal's files into place: old manifest out first, new one last."""
    manifest = f"{command}.manifest.json"
    if not (journal / manifest).is_file():  # not a complete commit: nothing to publish
        shutil.rmtree(journal, ignore_errors=True)
        return
    (root / manifest).unlink(missing_ok=True)
    for p in sorted(journal.iterdir()):
        if p.name != manifest and p.is_file() and not p.name.startswith("."):
            target = root / p.name
            if target.is_dir() and not target.is_symlink():
                _move_aside(target)
            os.replace(p, target)
    os.replace(journal / manifest, root / manifest)
    _fsync_dir(root)
    shutil.rmtree(journal, ignore_errors=True)
