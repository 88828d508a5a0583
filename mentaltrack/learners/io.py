"""Save and load trained networks: one file, written atomically, checked on reading.

A file holds any number of :class:`~mentaltrack.learners.LearnedPair` (the runs
of a batch) as a NumPy ``.npz`` archive without pickles:

- ``header``: UTF-8 JSON with the format name and version, the library
  version that wrote it, the architecture (:class:`NetworkSpec`), each run's
  abilities, target and desired bearing, optional training hyperparameters,
  and a SHA-256 digest of the arrays;
- the arrays: ``forward_weights`` (R, P_f), ``inverse_weights`` (R, P_i) and
  the five scaling arrays (R, ...).

Writing goes to a temporary file in the destination's folder, flushed to disk,
then renamed over the destination (``os.replace``): a reader never sees half a
file. Reading checks the format, the digest (a damaged file is refused), the
shapes against the architecture, and -- when one is given -- that the
architecture is the one expected; every failure is a ``ValueError`` naming the
file and what is wrong.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import warnings
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mentaltrack.dynamics import Abilities
from mentaltrack.learners.models import LearnedPair
from mentaltrack.learners.networks import NetworkSpec, Scaling

__all__ = ["FORMAT", "FORMAT_VERSION", "save_pairs", "load_pairs", "read_header"]

#: Format name written in every file's header.
FORMAT = "mentaltrack.learned-pairs"
#: Version of the format; a file of another version is refused.
FORMAT_VERSION = 1

_ARRAYS = ("forward_weights", "inverse_weights", "input_offset", "input_scale",
           "output_offset", "output_scale", "constant")


def _digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in _ARRAYS:
        a = np.ascontiguousarray(arrays[k], dtype="<f8")
        h.update(k.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_pairs(path: Any, pairs: Sequence[LearnedPair], *, hyperparameters: dict | None = None
               ) -> None:
    """Write trained pairs to one file, atomically.

    Parameters
    ----------
    path : str or path-like
        Destination; its folder must exist. ``.npz`` is the natural suffix.
    pairs : sequence of LearnedPair
        One or more pairs with the same architecture.
    hyperparameters : dict, optional
        JSON-ready training hyperparameters to keep with the weights.
    """
    from mentaltrack import __version__

    dest = Path(os.fspath(path))
    pairs = tuple(pairs)
    if not pairs or not all(isinstance(p, LearnedPair) for p in pairs):
        raise TypeError(f"pairs must be a non-empty sequence of LearnedPair, got {pairs!r:.200}")
    spec = pairs[0].spec
    if any(p.spec != spec for p in pairs):
        raise ValueError("pairs must share one architecture (spec) to be saved in one file")
    if hyperparameters is not None and not isinstance(hyperparameters, dict):
        raise TypeError(f"hyperparameters must be a dict or None, got {hyperparameters!r}")
    if not dest.parent.is_dir():
        raise ValueError(f"path's folder {str(dest.parent)!r} does not exist")
    arrays = {
        "forward_weights": np.stack([p.forward_weights for p in pairs]),
        "inverse_weights": np.stack([p.inverse_weights for p in pairs]),
        "input_offset": np.stack([p.scaling.input_offset for p in pairs]),
        "input_scale": np.stack([p.scaling.input_scale for p in pairs]),
        "output_offset": np.stack([p.scaling.output_offset for p in pairs]),
        "output_scale": np.stack([p.scaling.output_scale for p in pairs]),
        "constant": np.stack([p.scaling.constant for p in pairs]),
    }
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "library_version": __version__,
        "spec": spec.to_dict(),
        "n_runs": len(pairs),
        "runs": [
            {
                "abilities": {
                    "body_rotation": bool(p.abilities.body_rotation),
                    "self_locomotion": bool(p.abilities.self_locomotion),
                    "body_share": float(p.abilities.body_share),
                    "name": p.abilities.name,
                },
                "target": p.target,
                "desired_bearing": p.desired_bearing,
            }
            for p in pairs
        ],
        "hyperparameters": hyperparameters,
        "sha256": _digest(arrays),
    }
    try:
        text = json.dumps(header, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"hyperparameters must hold JSON values only: {exc}") from exc
    buf = io.BytesIO()
    np.savez(buf, header=np.frombuffer(text.encode("utf-8"), dtype=np.uint8), **arrays)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(buf.getvalue())
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _open(path: Any) -> tuple[dict, dict[str, np.ndarray]]:
    p = os.fspath(path)
    try:
        with np.load(p, allow_pickle=False) as data:
            contents = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as exc:
        raise ValueError(f"{p} is not a readable {FORMAT} file (corrupt or not npz): "
                         f"{exc}") from exc
    if "header" not in contents:
        raise ValueError(f"{p} is not a {FORMAT} file: it has no header")
    try:
        header = json.loads(contents.pop("header").tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p} has a corrupt header: {exc}") from exc
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise ValueError(f"{p} is not a {FORMAT} file (format {header.get('format')!r})"
                         if isinstance(header, dict) else f"{p} has a corrupt header")
    if header.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{p} has format version {header.get('format_version')!r}; this "
                         f"library reads version {FORMAT_VERSION}")
    missing = [k for k in _ARRAYS if k not in contents]
    if missing:
        raise ValueError(f"{p} is corrupt: arrays {missing} are missing")
    if header.get("sha256") != _digest(contents):
        raise ValueError(f"{p} is corrupt: its arrays do not match the digest in its header")
    return header, contents


def read_header(path: Any) -> dict:
    """The header of a file written by :func:`save_pairs` (checked like :func:`load_pairs`).

    Parameters
    ----------
    path : str or path-like
        The file.

    Returns
    -------
    dict
        Format, versions, architecture, runs and hyperparameters.
    """
    return _open(path)[0]


def load_pairs(path: Any, *, spec: NetworkSpec | None = None) -> tuple[LearnedPair, ...]:
    """Read the pairs written by :func:`save_pairs`.

    Parameters
    ----------
    path : str or path-like
        The file.
    spec : NetworkSpec, optional
        The architecture expected; a file made for another one raises
        ``ValueError``.

    Returns
    -------
    tuple of LearnedPair
        In the order they were saved.
    """
    from mentaltrack import __version__

    p = os.fspath(path)
    if spec is not None and not isinstance(spec, NetworkSpec):
        raise TypeError(f"spec must be a NetworkSpec or None, got {type(spec).__name__}")
    header, arrays = _open(path)
    try:
        file_spec = NetworkSpec(**header["spec"])
        runs = header["runs"]
        n = int(header["n_runs"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{p} has a corrupt header: {exc}") from exc
    if spec is not None and file_spec != spec:
        raise ValueError(f"{p} holds networks of architecture {file_spec}, expected {spec}")
    m = file_spec.n_cups
    want = {
        "forward_weights": (n, file_spec.forward_layout.size),
        "inverse_weights": (n, file_spec.inverse_layout.size),
        "input_offset": (n, m + 3),
        "input_scale": (n, m + 3),
        "output_offset": (n, m),
        "output_scale": (n, m),
        "constant": (n, m + 3),
    }
    if arrays["constant"].dtype != np.bool_:
        raise ValueError(f"{p} is corrupt: 'constant' must be a bool array, got "
                         f"{arrays['constant'].dtype}")
    for k, shape in want.items():
        if arrays[k].shape != shape:
            raise ValueError(f"{p} does not match its architecture: {k} has shape "
                             f"{arrays[k].shape}, expected {shape}")
    if not isinstance(runs, list) or len(runs) != n:
        raise ValueError(f"{p} has a corrupt header: {n} runs announced, {len(runs)} described")
    if header.get("library_version") != __version__:
        warnings.warn(f"{p} was written by mentaltrack {header.get('library_version')}, "
                      f"this is {__version__}", stacklevel=2)
    out = []
    for i, run in enumerate(runs):
        try:
            ab = Abilities(**run["abilities"])
            sc = Scaling(arrays["input_offset"][i], arrays["input_scale"][i],
                         arrays["output_offset"][i], arrays["output_scale"][i],
                         arrays["constant"][i])
            out.append(LearnedPair(file_spec, arrays["forward_weights"][i],
                                   arrays["inverse_weights"][i], sc, ab, run["target"],
                                   run["desired_bearing"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{p} has a corrupt entry for run {i}: {exc}") from exc
    return tuple(out)
