"""Save and load trained networks: one file, written atomically, checked on reading.

The library's checksummed archive (:func:`encode_archive`, :func:`decode_archive`)
is a NumPy ``.npz`` file without pickles:

- ``header``: UTF-8 JSON (a ``uint8`` array) with the format name and version,
  the library version that wrote it, whatever the format describes, and a
  SHA-256 digest (``sha256``) that covers **the header itself and every
  array** (name, dtype, shape and bytes);
- any number of named numeric or bool arrays.

:func:`save_pairs` writes any number of :class:`~mentaltrack.learners.LearnedPair`
(the runs of a batch) in it, format ``mentaltrack.learned-pairs`` version 2:
the header holds the architecture (:class:`NetworkSpec`), each run's
abilities, target and desired bearing and optional training hyperparameters;
the arrays are ``forward_weights`` (R, P_f), ``inverse_weights`` (R, P_i) and
the five scaling arrays (R, ...) (:func:`pairs_to_arrays`). Files of version 1,
whose digest covered the arrays only, are still read, with a warning.

Writing goes to a temporary file in the destination's folder, flushed to disk,
then renamed over the destination (``os.replace``): a reader never sees half a
file. Reading checks the format, the digest (a damaged or edited file is
refused), the shapes against the architecture, and -- when one is given --
that the architecture is the one expected; every failure is a ``ValueError``
naming the file and what is wrong. Nothing read is ever unpickled
(``allow_pickle=False``).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import warnings
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mentaltrack.dynamics import Abilities
from mentaltrack.learners.models import LearnedPair
from mentaltrack.learners.networks import NetworkSpec, Scaling

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "save_pairs",
    "load_pairs",
    "read_header",
    "pairs_to_arrays",
    "pairs_from_arrays",
    "encode_archive",
    "decode_archive",
    "archive_digest",
]

#: Format name written in every file's header.
FORMAT = "mentaltrack.learned-pairs"
#: Version of the format written; version 1 (digest of the arrays only) is still read.
FORMAT_VERSION = 2

_ARRAYS = ("forward_weights", "inverse_weights", "input_offset", "input_scale",
           "output_offset", "output_scale", "constant")
#: dtype kinds an archive may hold: bool, integers, floats.
_KINDS = "biuf"


def archive_digest(header: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> str:
    """SHA-256 of an archive's header (without its ``sha256`` entry) and arrays.

    Parameters
    ----------
    header : dict
        JSON-ready header; a ``sha256`` entry is left out of the digest.
    arrays : dict of str to numpy.ndarray
        The archive's arrays (any order: they are digested by sorted name).

    Returns
    -------
    str
        64 hexadecimal digits.

    Notes
    -----
    The digest reads the canonical JSON of the header (sorted keys, no
    spaces), then for each array its name, dtype (``dtype.str``), shape and
    C-ordered bytes, so that a change to any of them changes the digest.
    """
    h = hashlib.sha256()
    rest = {k: v for k, v in header.items() if k != "sha256"}
    h.update(json.dumps(rest, sort_keys=True, separators=(",", ":")).encode("utf-8"))
    for name in sorted(arrays):
        a = np.asarray(arrays[name])
        h.update(f"\0{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes(order="C"))
    return h.hexdigest()


def encode_archive(header: Mapping[str, Any], arrays: Mapping[str, Any]) -> bytes:
    """The bytes of a checksummed archive (an ``.npz`` without pickles).

    Parameters
    ----------
    header : dict
        JSON-ready description; it should name its ``format`` and
        ``format_version``. Its ``sha256`` entry is set here.
    arrays : dict of str to array_like
        Numeric or bool arrays; ``"header"`` is not a valid name.

    Returns
    -------
    bytes
        The archive, to be written in one go (e.g. atomically): the ``.npz``
        of ``numpy.savez``, with every member dated 1980-01-01 so that the
        same content gives the same bytes.

    Raises
    ------
    TypeError
        When an array is not numeric or bool, or a name is not a str.
    ValueError
        When the header is not JSON-ready or a name is ``"header"``.
    """
    if not isinstance(header, Mapping):
        raise TypeError(f"header must be a dict, got {type(header).__name__}")
    if not isinstance(arrays, Mapping):
        raise TypeError(f"arrays must be a dict, got {type(arrays).__name__}")
    arrs: dict[str, np.ndarray] = {}
    for name, value in arrays.items():
        if not isinstance(name, str) or not name:
            raise TypeError(f"arrays must have non-empty str names, got {name!r}")
        if name == "header":
            raise ValueError("arrays must not have the name 'header' (it holds the header)")
        a = np.array(value, order="C")  # a copy, of any shape (0-d included)
        if a.dtype.kind not in _KINDS:
            raise TypeError(f"arrays[{name!r}] must be numeric or bool, got dtype {a.dtype}")
        arrs[name] = a
    head = dict(header)
    head.pop("sha256", None)
    try:
        head["sha256"] = archive_digest(head, arrs)
        text = json.dumps(head, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"header must hold JSON values only: {exc}") from exc
    members = {"header": np.frombuffer(text.encode("utf-8"), dtype=np.uint8), **arrs}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name, a in members.items():  # what np.savez writes, without its clock
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, a, allow_pickle=False)
    return buf.getvalue()


def _parse_archive(data: bytes, name: str, what: str = "mentaltrack archive"
                   ) -> tuple[dict, dict[str, np.ndarray]]:
    """Header and arrays of an archive, unchecked (no pickles: ``allow_pickle=False``)."""
    try:
        loaded = np.load(io.BytesIO(data), allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise ValueError(f"an .npy {type(loaded).__name__}, not an .npz archive")
        with loaded as npz:
            contents = {k: npz[k] for k in npz.files}
    except Exception as exc:  # any parse failure of foreign bytes: zip, npy, a pickle refused
        why = ("it holds pickled data, which is never loaded" if "pickle" in str(exc)
               else f"{type(exc).__name__}: {exc}")
        raise ValueError(f"{name} is not a readable {what} (corrupt or not npz: {why})"
                         ) from None
    if "header" not in contents:
        raise ValueError(f"{name} is not a {what}: it has no header")
    raw = contents.pop("header")
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise ValueError(f"{name} has a corrupt header (dtype {raw.dtype}, shape {raw.shape})")
    try:
        header = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{name} has a corrupt header: {exc}") from None
    if not isinstance(header, dict):
        raise ValueError(f"{name} has a corrupt header (a JSON {type(header).__name__})")
    bad = [k for k, a in contents.items() if a.dtype.kind not in _KINDS]
    if bad:
        raise ValueError(f"{name} is corrupt: arrays {bad} are not numeric")
    return header, contents


def _check_format(header: dict, name: str, fmt: str, versions: Sequence[int]) -> None:
    if header.get("format") != fmt:
        raise ValueError(f"{name} is not a {fmt} file (format {header.get('format')!r})")
    if header.get("format_version") not in versions:
        want = " or ".join(str(v) for v in versions)
        raise ValueError(f"{name} has format version {header.get('format_version')!r}; this "
                         f"library reads version {want}")


def decode_archive(data: bytes, name: str, *, format: str, versions: Sequence[int]
                   ) -> tuple[dict, dict[str, np.ndarray]]:
    """Read and check the bytes of an archive written by :func:`encode_archive`.

    Parameters
    ----------
    data : bytes
        The file's content.
    name : str
        The file's name, for error messages.
    format : str
        The ``format`` its header must name.
    versions : sequence of int
        The ``format_version`` values accepted.

    Returns
    -------
    header : dict
        The header (with its ``sha256``).
    arrays : dict of str to numpy.ndarray
        The arrays.

    Raises
    ------
    ValueError
        When the bytes are not an archive, the format or version differ, or
        the digest does not match the header and arrays (a damaged or edited
        file).
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"data must be bytes, got {type(data).__name__}")
    header, arrays = _parse_archive(bytes(data), name)
    _check_format(header, name, format, versions)
    if header.get("sha256") != archive_digest(header, arrays):
        raise ValueError(f"{name} is corrupt: its header and arrays do not match the digest "
                         "in its header")
    return header, arrays


def _digest_v1(arrays: dict[str, np.ndarray]) -> str:
    """The digest of format version 1: the seven arrays only, as float64."""
    h = hashlib.sha256()
    for k in _ARRAYS:
        a = np.ascontiguousarray(arrays[k], dtype="<f8")
        h.update(k.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def pairs_to_arrays(pairs: Sequence[LearnedPair]) -> tuple[dict[str, np.ndarray], dict]:
    """Trained pairs as arrays plus a JSON description (what :func:`save_pairs` stores).

    Parameters
    ----------
    pairs : sequence of LearnedPair
        One or more pairs with the same architecture.

    Returns
    -------
    arrays : dict of str to numpy.ndarray
        ``forward_weights`` (R, P_f), ``inverse_weights`` (R, P_i),
        ``input_offset``, ``input_scale``, ``constant`` (R, m + 3),
        ``output_offset``, ``output_scale`` (R, m); ``constant`` is bool.
    meta : dict
        JSON-ready: ``spec`` (the architecture), ``n_runs`` and ``runs`` (each
        run's ``abilities``, ``target`` and ``desired_bearing``).
    """
    pairs = tuple(pairs) if isinstance(pairs, Sequence) else ()
    if not pairs or not all(isinstance(p, LearnedPair) for p in pairs):
        raise TypeError(f"pairs must be a non-empty sequence of LearnedPair, got {pairs!r:.200}")
    spec = pairs[0].spec
    if any(p.spec != spec for p in pairs):
        raise ValueError("pairs must share one architecture (spec) to be saved in one file")
    arrays = {
        "forward_weights": np.stack([p.forward_weights for p in pairs]),
        "inverse_weights": np.stack([p.inverse_weights for p in pairs]),
        "input_offset": np.stack([p.scaling.input_offset for p in pairs]),
        "input_scale": np.stack([p.scaling.input_scale for p in pairs]),
        "output_offset": np.stack([p.scaling.output_offset for p in pairs]),
        "output_scale": np.stack([p.scaling.output_scale for p in pairs]),
        "constant": np.stack([p.scaling.constant for p in pairs]).astype(bool),
    }
    meta = {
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
    }
    return arrays, meta


def pairs_from_arrays(arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any], *,
                      name: str = "the pairs", spec: NetworkSpec | None = None
                      ) -> tuple[LearnedPair, ...]:
    """Rebuild the pairs of :func:`pairs_to_arrays` (checked against their architecture).

    Parameters
    ----------
    arrays : dict of str to numpy.ndarray
        As returned by :func:`pairs_to_arrays`.
    meta : dict
        As returned by :func:`pairs_to_arrays` (a file's header will do).
    name : str
        Where they come from, for error messages.
    spec : NetworkSpec, optional
        The architecture expected.

    Returns
    -------
    tuple of LearnedPair
        In the order they were stored.

    Raises
    ------
    ValueError
        When the description is incomplete, an array's shape does not match
        the architecture, or the architecture is not ``spec``.
    """
    if spec is not None and not isinstance(spec, NetworkSpec):
        raise TypeError(f"spec must be a NetworkSpec or None, got {type(spec).__name__}")
    if not isinstance(arrays, Mapping) or not isinstance(meta, Mapping):
        raise TypeError("arrays and meta must be dicts")
    missing = [k for k in _ARRAYS if k not in arrays]
    if missing:
        raise ValueError(f"{name} is corrupt: arrays {missing} are missing")
    try:
        file_spec = NetworkSpec(**meta["spec"])
        runs = meta["runs"]
        n = meta["n_runs"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n_runs must be an integer >= 1, got {n!r}")
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{name} has a corrupt header: {exc}") from None
    if spec is not None and file_spec != spec:
        raise ValueError(f"{name} holds networks of architecture {file_spec}, expected {spec}")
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
        raise ValueError(f"{name} is corrupt: 'constant' must be a bool array, got "
                         f"{arrays['constant'].dtype}")
    for k, shape in want.items():
        if arrays[k].shape != shape:
            raise ValueError(f"{name} does not match its architecture: {k} has shape "
                             f"{arrays[k].shape}, expected {shape}")
    if not isinstance(runs, list) or len(runs) != n:
        raise ValueError(f"{name} has a corrupt header: {n} runs announced, "
                         f"{len(runs) if isinstance(runs, list) else runs!r} described")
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
            raise ValueError(f"{name} has a corrupt entry for run {i}: {exc}") from None
    return tuple(out)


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

    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or path-like, got {type(path).__name__}")
    dest = Path(os.fspath(path))
    arrays, meta = pairs_to_arrays(pairs)
    if hyperparameters is not None and not isinstance(hyperparameters, dict):
        raise TypeError(f"hyperparameters must be a dict or None, got {hyperparameters!r}")
    if not dest.parent.is_dir():
        raise ValueError(f"path's folder {str(dest.parent)!r} does not exist")
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "library_version": __version__,
        **meta,
        "hyperparameters": hyperparameters,
    }
    try:
        json.dumps(header, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"hyperparameters must hold JSON values only: {exc}") from None
    data = encode_archive(header, arrays)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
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
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or path-like, got {type(path).__name__}")
    p = os.fspath(path)
    with open(p, "rb") as fh:  # FileNotFoundError passes through
        data = fh.read()
    header, contents = _parse_archive(data, p, f"{FORMAT} file")
    _check_format(header, p, FORMAT, (1, FORMAT_VERSION))
    if header["format_version"] == 1:
        missing = [k for k in _ARRAYS if k not in contents]
        if missing:
            raise ValueError(f"{p} is corrupt: arrays {missing} are missing")
        if header.get("sha256") != _digest_v1(contents):
            raise ValueError(f"{p} is corrupt: its arrays do not match the digest in its header")
        warnings.warn(f"{p} is in format version 1, whose digest does not cover its header; "
                      "save it again to protect the header too", stacklevel=3)
    elif header.get("sha256") != archive_digest(header, contents):
        raise ValueError(f"{p} is corrupt: its header and arrays do not match the digest in "
                         "its header")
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

    if spec is not None and not isinstance(spec, NetworkSpec):
        raise TypeError(f"spec must be a NetworkSpec or None, got {type(spec).__name__}")
    header, arrays = _open(path)
    pairs = pairs_from_arrays(arrays, header, name=os.fspath(path), spec=spec)
    if header.get("library_version") != __version__:
        warnings.warn(f"{os.fspath(path)} was written by mentaltrack "
                      f"{header.get('library_version')}, this is {__version__}", stacklevel=2)
    return pairs
