"""Argument checks shared by the whole library, and read-only result arrays.

Every public entry point validates its inputs *before* doing any work and raises
a :class:`ValueError` or :class:`TypeError` that names the parameter, the value
it got and what was expected.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

_F64 = np.dtype(np.float64)

__all__ = [
    "check_positive",
    "check_nonnegative",
    "check_finite_scalar",
    "check_interval",
    "check_array",
    "check_batch",
    "check_int",
    "check_angle",
    "check_angle_std",
    "frozen_array",
]

#: One turn, rad: the largest magnitude an angle parameter (a direction, a joint
#: limit, a field of view) may have. A larger value is almost surely in degrees.
ANGLE_BOUND = 2.0 * math.pi
#: Largest standard deviation of an angle's noise, rad (57.3 deg): beyond it the
#: angle is spread over the whole circle; a larger value is almost surely in degrees.
ANGLE_STD_MAX = 1.0


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def check_finite_scalar(name: str, value: Any) -> float:
    """Return ``value`` as a float, or raise if it is not a finite real number."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(
            f"{name} must be a real number, got {_short(value)} ({type(value).__name__})"
        )
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def check_positive(name: str, value: Any) -> float:
    """Return ``value`` as a float, or raise unless it is finite and > 0."""
    value = check_finite_scalar(name, value)
    if value <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return value


def check_nonnegative(name: str, value: Any) -> float:
    """Return ``value`` as a float, or raise unless it is finite and >= 0."""
    value = check_finite_scalar(name, value)
    if value < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return value


def check_interval(
    name: str, value: Any, lo: float, hi: float, *, closed: tuple[bool, bool] = (False, False)
) -> float:
    """Return ``value`` as a float, or raise unless it lies in the interval (lo, hi).

    ``closed`` says whether each end belongs to the interval.
    """
    value = check_finite_scalar(name, value)
    ok_lo = value >= lo if closed[0] else value > lo
    ok_hi = value <= hi if closed[1] else value < hi
    if not (ok_lo and ok_hi):
        left = "[" if closed[0] else "("
        right = "]" if closed[1] else ")"
        raise ValueError(f"{name} must lie in {left}{lo:g}, {hi:g}{right}, got {value!r}")
    return value


def check_int(name: str, value: Any, *, minimum: int | None = None) -> int:
    """Return ``value`` as an int, or raise unless it is an integer >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {_short(value)} ({type(value).__name__})")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value


def check_array(
    name: str,
    value: Any,
    *,
    last: tuple[int, ...] | None = None,
    ndim: int | None = None,
    allow_nan: bool = False,
) -> np.ndarray:
    """Return ``value`` as a float64 array after checking its shape and values.

    Parameters
    ----------
    name : str
        Parameter name used in the error message.
    value : array_like
        The argument.
    last : tuple of int, optional
        Required trailing shape (leading batch axes are free).
    ndim : int, optional
        Required number of dimensions.
    allow_nan : bool
        Whether NaN entries are accepted (inf never is).
    """
    if type(value) is np.ndarray and value.dtype == _F64:  # the common case: as it is
        arr = value
    else:
        try:
            raw = np.asarray(value)
        except (TypeError, ValueError) as exc:  # ragged nested lists
            raise TypeError(f"{name} must be a real array, got {_short(value)}") from exc
        if raw.dtype.kind not in "iuf":  # no bools, strings, complex numbers or objects
            raise TypeError(
                f"{name} must be a real array, got {_short(value)} (dtype {raw.dtype})"
            )
        arr = raw.astype(float, copy=False)
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimension(s), got shape {arr.shape}")
    if last is not None:
        k = len(last)
        if arr.ndim < k or arr.shape[arr.ndim - k :] != tuple(last):
            want = "(..., " + ", ".join(str(n) for n in last) + ")"
            raise ValueError(f"{name} must have shape {want}, got shape {arr.shape}")
    if not allow_nan and np.isfinite(arr).all():
        return arr  # the common case, in one ufunc and one reduction
    bad = np.isinf(arr) if allow_nan else ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"{name} must be finite, got {arr[idx]!r} at index {idx} (shape {arr.shape})"
        )
    return arr


def _degrees_hint(value: float) -> str:
    """The hint ``" (degrees by mistake? math.radians(v) = r rad)"``, or ``""`` beyond 720."""
    if abs(value) > 720.0:
        return ""
    return f" (degrees by mistake? math.radians({value:g}) = {math.radians(value):.6g} rad)"


def check_angle(name: str, value: Any, *, bound: float = ANGLE_BOUND) -> float:
    """Return an angle in rad as a float, or raise unless finite with ``|value| <= bound``.

    The bound (one turn by default) catches angles given in degrees: the
    message names the likely mistake and the value in rad.
    """
    value = check_finite_scalar(name, value)
    if abs(value) > bound:
        raise ValueError(
            f"{name} must be an angle in rad within [-{bound:.6g}, {bound:.6g}], got "
            f"{value!r}{_degrees_hint(value)}"
        )
    return value


def check_angle_std(name: str, value: Any, *, maximum: float = ANGLE_STD_MAX) -> float:
    """Return the standard deviation of an angle's noise, rad, or raise unless in [0, maximum].

    Above ``maximum`` (1 rad = 57.3 deg by default) the noise covers the whole
    circle: the value is refused as degrees given by mistake, with the value in rad.
    """
    value = check_nonnegative(name, value)
    if value > maximum:
        raise ValueError(
            f"{name} must be a standard deviation in rad <= {maximum:g} "
            f"({math.degrees(maximum):.1f} deg), got {value!r}{_degrees_hint(value)}"
        )
    return value


def check_batch(core: dict[str, int], **arrays: np.ndarray) -> tuple[int, ...]:
    """Return the broadcast batch shape of ``arrays``, or raise naming them.

    Parameters
    ----------
    core : dict of str to int
        Number of trailing (core) axes of each array, by name (default 1).
    **arrays : numpy.ndarray
        The arrays, by parameter name.
    """
    shapes = {n: a.shape[: a.ndim - core.get(n, 1)] for n, a in arrays.items()}
    batch = max(shapes.values(), key=len)
    if all(s == batch or s == () for s in shapes.values()):  # the common cases, fast
        return batch
    try:
        return tuple(np.broadcast_shapes(*shapes.values()))
    except ValueError:
        got = " and ".join(f"{n} {arrays[n].shape}" for n in shapes)
        raise ValueError(
            f"{' and '.join(shapes)} must have batch shapes that broadcast together, got {got}"
        ) from None


def frozen_array(value: Any, dtype: Any = float) -> np.ndarray:
    """Return a read-only copy of ``value`` (for arrays held by immutable results).

    Parameters
    ----------
    value : array_like
        The data.
    dtype : numpy dtype
        Element type of the copy.
    """
    out = np.array(value, dtype=dtype)
    out.setflags(write=False)
    return out
