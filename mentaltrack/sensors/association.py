"""Data association: keeping the identities of identical cups from frame to frame.

The cups look alike, so a detection carries no name. The robot keeps each cup's
identity (its *slot*: A, B, C) by visual tracking: each frame's detections are
matched to the slots' predicted bearings by the assignment of least total
squared bearing error, each pair's cost capped at the gate: up to
:data:`ENUMERATED_CUPS` cups by scoring every one of the ``m!`` assignments
(at most 24, one NumPy reduction, without importing SciPy), beyond that by an
optimal linear assignment, :func:`scipy.optimize.linear_sum_assignment`
(polynomial in ``m``, where scoring all ``m!`` assignments is not). A slot
matched to no detection, or to one farther than ``gate``, keeps its predicted
bearing and is marked not visible for that frame.

The identities are given once, at the start, by the experimenter's labelling
(:func:`label_initial`), exactly as the paper labels the target at location 0.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics._validation import check_array, check_positive
from mentaltrack.dynamics.model import wrap_angle
from mentaltrack.sensors.camera import Detections

__all__ = ["LabelledObservation", "associate", "label_initial", "check_observation"]

#: Up to this many cups, :func:`associate` scores every assignment (4! = 24).
ENUMERATED_CUPS = 4
#: Every assignment of ``m`` slots, shape (m!, m), for m = 1 .. ENUMERATED_CUPS.
_PERMUTATIONS = {m: np.array(list(itertools.permutations(range(m))), dtype=np.intp)
                 for m in range(1, ENUMERATED_CUPS + 1)}


@dataclass(frozen=True)
class LabelledObservation:
    """Per-cup sensation after data association (slot order = cup identity).

    Attributes
    ----------
    bearing : numpy.ndarray, shape (..., m)
        Bearing of each cup, rad, positive to the right; for a cup not seen this
        frame, the bearing carried from the prediction.
    range : numpy.ndarray, shape (..., m)
        Range of each cup, m; the carried value where not seen.
    elevation : numpy.ndarray, shape (..., m)
        Elevation of each cup, rad; the carried value where not seen.
    visible : numpy.ndarray of bool, shape (..., m)
        Whether each cup was matched to a detection this frame.
    """

    bearing: np.ndarray
    range: np.ndarray
    elevation: np.ndarray
    visible: np.ndarray

    @property
    def n_cups(self) -> int:
        """Number of cup slots ``m``."""
        return int(self.bearing.shape[-1])




def check_observation(name: str, observation: Any, m: int) -> LabelledObservation:
    """Check that ``observation`` is one labelled frame of ``m`` cups.

    Parameters
    ----------
    name : str
        Parameter name used in error messages.
    observation : LabelledObservation
        The frame to check.
    m : int
        Number of cup slots expected.

    Returns
    -------
    LabelledObservation
        The frame with float64 bearing, range and elevation of shape (m,) and a
        bool ``visible`` of shape (m,).

    Raises
    ------
    TypeError
        When ``observation`` is not a :class:`LabelledObservation`.
    ValueError
        When an array has the wrong shape, is not finite, or ``visible`` is not bool.
    """
    if not isinstance(observation, LabelledObservation):
        raise TypeError(
            f"{name} must be a LabelledObservation, got {type(observation).__name__}"
        )
    b = check_array(f"{name}.bearing", observation.bearing, last=(m,), ndim=1)
    r = check_array(f"{name}.range", observation.range, last=(m,), ndim=1)
    e = check_array(f"{name}.elevation", observation.elevation, last=(m,), ndim=1)
    vis = np.asarray(observation.visible)
    if vis.dtype != np.bool_ or vis.shape != (m,):
        raise ValueError(
            f"{name}.visible must be a bool array of shape ({m},), got dtype {vis.dtype} and"
            f" shape {vis.shape}"
        )
    return LabelledObservation(b, r, e, vis)


def associate(
    detections: Detections,
    predicted: LabelledObservation,
    *,
    gate: float = math.radians(8.0),
    range_gate: float | None = None,
) -> LabelledObservation:
    """Match unlabelled detections to cup slots.

    Parameters
    ----------
    detections : Detections
        One frame, arrays of shape (..., m).
    predicted : LabelledObservation
        Each slot's predicted sensation for this frame (typically last frame's,
        shifted by the known gaze rotation), shape (..., m).
    gate : float
        Largest bearing error, rad, at which a detection may continue a slot.
    range_gate : float, optional
        Largest range error, m, at which a detection may continue a slot whose
        predicted range is known (> 0). At a crossover the two cups' bearings
        coincide while their ranges differ, so bearings alone cannot tell them
        apart. ``None`` (default): ranges are not used.

    Returns
    -------
    LabelledObservation
        Shape (..., m): matched slots take the detection, the others keep the
        prediction and are marked not visible.
    """
    if not isinstance(detections, Detections):
        raise TypeError(f"detections must be Detections, got {type(detections).__name__}")
    if not isinstance(predicted, LabelledObservation):
        raise TypeError(
            f"predicted must be a LabelledObservation, got {type(predicted).__name__}"
        )
    gate = check_positive("gate", gate)
    if range_gate is not None:
        range_gate = check_positive("range_gate", range_gate)
    pb = check_array("predicted.bearing", predicted.bearing)
    m = pb.shape[-1] if pb.ndim else 0
    if pb.ndim == 0 or detections.bearing.shape != pb.shape:
        raise ValueError(
            f"detections and predicted must have the same shape, got {detections.bearing.shape}"
            f" and {pb.shape}"
        )
    for k in ("range", "elevation", "visible"):
        if np.shape(getattr(predicted, k)) != pb.shape:
            raise ValueError(f"predicted.{k} must have the shape of predicted.bearing "
                             f"{pb.shape}, got {np.shape(getattr(predicted, k))}")
    # cost[..., s, p]: slot s continued by detection p, capped at gate**2 (what an
    # unmatched slot costs); padding costs gate**2 too
    err2 = wrap_angle(detections.bearing[..., None, :] - pb[..., :, None]) ** 2
    if range_gate is not None:
        pr = check_array("predicted.range", predicted.range)[..., :, None]
        far = (pr > 0) & (np.abs(detections.range[..., None, :] - pr) > range_gate)
        err2 = np.where(far, np.inf, err2)
    cost = np.where(detections.valid[..., None, :], np.minimum(err2, gate * gate), gate * gate)
    choice = _least_cost_assignment(cost.reshape(-1, m, m))  # (frames, m)
    frames = np.arange(choice.shape[0])[:, None]
    take = lambda a: a.reshape(-1, m)[frames, choice].reshape(pb.shape)  # noqa: E731
    b, r, e, ok = (take(a) for a in (detections.bearing, detections.range,
                                     detections.elevation, detections.valid))
    ok = ok & (wrap_angle(b - pb) ** 2 < gate * gate)
    if range_gate is not None:
        ok = ok & ~((predicted.range > 0) & (np.abs(r - predicted.range) > range_gate))
    return LabelledObservation(
        bearing=np.where(ok, b, pb),
        range=np.where(ok, r, predicted.range),
        elevation=np.where(ok, e, predicted.elevation),
        visible=ok,
    )


def _least_cost_assignment(cost: np.ndarray) -> np.ndarray:
    """For each cost matrix ``cost[i]`` (slot, detection), the detection of each slot.

    Shape (n, m, m) in, (n, m) out: ``choice[i, s]`` is the detection of slot
    ``s`` in an assignment of least total cost. Up to :data:`ENUMERATED_CUPS`
    cups every assignment is scored (ties go to the first in lexicographic
    order); beyond, :func:`scipy.optimize.linear_sum_assignment`. The two agree
    wherever the least cost is reached by one assignment only. Exact ties
    between assignments come, for noisy detections, from detections moved
    among slots whose costs are all capped at the gate: :func:`associate`
    marks those slots not visible whichever assignment it takes, so its frame
    is the same (``tests/test_sensors.py`` checks both against SciPy's).
    """
    n, m, _ = cost.shape
    perms = _PERMUTATIONS.get(m)
    if perms is not None:
        # totals[i, p]: the cost of assignment p, slot s <- detection perms[p, s]
        totals = cost[:, np.arange(m), perms].sum(axis=-1)
        return perms[np.argmin(totals, axis=-1)]
    from scipy.optimize import linear_sum_assignment

    choice = np.empty((n, m), dtype=np.intp)
    for i, c in enumerate(cost):
        rows, cols = linear_sum_assignment(c)
        choice[i, rows] = cols
    return choice


def label_initial(detections: Detections, true_bearing: Any) -> LabelledObservation:
    """The experimenter's labelling: give each detection its cup's identity.

    Parameters
    ----------
    detections : Detections
        The first frame, shape (..., m).
    true_bearing : array_like, shape (..., m)
        Noise-free bearings of the cups in slot order (from the scene), rad.

    Returns
    -------
    LabelledObservation
        Detections put in slot order; a cup not seen keeps its true bearing and
        is marked not visible.
    """
    if not isinstance(detections, Detections):
        raise TypeError(f"detections must be Detections, got {type(detections).__name__}")
    tb = check_array("true_bearing", true_bearing)
    if tb.shape != detections.bearing.shape:
        raise ValueError(
            f"true_bearing must have the shape of detections.bearing "
            f"{detections.bearing.shape} (one bearing per cup), got shape {tb.shape}"
        )
    zeros = np.zeros_like(tb)
    return associate(
        detections,
        LabelledObservation(tb, zeros, zeros, np.ones(tb.shape, dtype=bool)),
        gate=math.radians(20.0),
    )
