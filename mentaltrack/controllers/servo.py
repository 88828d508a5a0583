"""Proportional gaze servo, with feed-forward of the efference copy when there is one.

The simplest visual-tracking controller: turn the gaze so that a fraction
``gain`` of the target's bearing error is removed each step. With an efference
copy of the locomotion and the target's range, it first predicts where the
target will appear after the base has moved (the exact relative motion of
:func:`mentaltrack.dynamics.point_in_next_frame`) and servoes on that prediction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics import point_in_next_frame
from mentaltrack.dynamics._validation import check_array, check_interval, check_positive

__all__ = ["GazeServo"]


@dataclass(frozen=True)
class GazeServo:
    """Proportional gaze servo ``u_v = -gain * b_pred / dt``.

    Parameters
    ----------
    dt : float
        Control period, s.
    gain : float
        Fraction of the predicted bearing error removed per step, in (0, 1].
    max_rate : float
        Largest gaze rate commanded, rad/s (the output is clipped to it).

    Notes
    -----
    With target bearing :math:`b` (positive to the right, so that a gaze rate
    :math:`u_v` changes it by :math:`u_v\\,dt`), the servo commands

    .. math::  u_v = -\\frac{g}{dt}\\,\\hat b^+,

    where :math:`\\hat b^+ = b` without an efference copy, and with one,
    :math:`\\hat b^+` is the bearing the target would have after the base's
    motion :math:`(v, \\omega)` with the gaze held fixed relative to the base:
    the target point :math:`q = r(\\cos\\beta, \\sin\\beta)`, :math:`\\beta =
    \\gamma_b - b` (:math:`\\gamma_b` = turret + pan), is moved into the next base
    frame and :math:`\\hat b^+ = \\operatorname{wrap}(\\gamma_b -
    \\operatorname{atan2}(q^+_y, q^+_x))`.
    """

    dt: float = 0.1
    gain: float = 0.5
    max_rate: float = 2.0

    def __post_init__(self) -> None:
        check_positive("dt", self.dt)
        check_interval("gain", self.gain, 0.0, 1.0, closed=(False, True))
        check_positive("max_rate", self.max_rate)

    def predicted_bearing(
        self, bearing: Any, target_range: Any, gaze_in_body: Any, efference_copy: Any
    ) -> np.ndarray:
        """Bearing of the target after the base's motion, gaze fixed on the base.

        Parameters
        ----------
        bearing : array_like, shape (...)
            Current target bearing, rad.
        target_range : array_like, shape (...)
            Current target range, m (> 0).
        gaze_in_body : array_like, shape (...)
            Gaze direction relative to the base, turret + pan, rad.
        efference_copy : array_like, shape (..., 2)
            Locomotion ``(v, omega)`` about to be executed.

        Returns
        -------
        numpy.ndarray, shape (...)
            Predicted bearing, rad.
        """
        b = check_array("bearing", bearing)
        r = check_array("target_range", target_range)
        gb = check_array("gaze_in_body", gaze_in_body)
        beta = gb - b
        q = np.stack([r * np.cos(beta), r * np.sin(beta)], axis=-1)[..., None, :]
        q1 = point_in_next_frame(q, efference_copy, self.dt)[..., 0, :]
        pred = gb - np.arctan2(q1[..., 1], q1[..., 0])
        return (pred + math.pi) % (2 * math.pi) - math.pi

    def command(
        self,
        bearing: Any,
        *,
        target_range: Any = None,
        gaze_in_body: Any = None,
        efference_copy: Any = None,
    ) -> np.ndarray:
        """Gaze rate that servoes the target towards the centre of view.

        Parameters
        ----------
        bearing : array_like, shape (...)
            Target bearing, rad (positive to the right).
        target_range : array_like, shape (...), optional
            Target range, m; needed with ``efference_copy``.
        gaze_in_body : array_like, shape (...), optional
            Turret + pan, rad; needed with ``efference_copy``.
        efference_copy : array_like, shape (..., 2), optional
            Locomotion about to be executed; ``None`` for no feed-forward.

        Returns
        -------
        numpy.ndarray, shape (...)
            ``u_v``, rad/s, clipped to ``[-max_rate, max_rate]``.
        """
        b = check_array("bearing", bearing)
        if efference_copy is not None:
            if target_range is None or gaze_in_body is None:
                raise ValueError(
                    "target_range and gaze_in_body are required with efference_copy, got "
                    f"target_range={target_range!r}, gaze_in_body={gaze_in_body!r}"
                )
            b = self.predicted_bearing(b, target_range, gaze_in_body, efference_copy)
        return np.clip(-self.gain * b / self.dt, -self.max_rate, self.max_rate)
