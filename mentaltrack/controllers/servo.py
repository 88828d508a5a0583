"""Proportional gaze servo, with feed-forward of the efference copy when there is one.

The simplest visual-tracking controller: turn the gaze so that a fraction
``gain`` of the target's bearing error is removed each step. With an efference
copy of the locomotion and the target's range, it first predicts where the
target will appear after the base has moved (the exact relative motion of
:func:`mentaltrack.dynamics.point_in_next_frame`) and servoes on that prediction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics import (
    PAN,
    TURRET,
    Abilities,
    RobotModel,
    RobotParams,
    point_in_next_frame,
    wrap_angle,
)
from mentaltrack.dynamics._validation import check_array, check_int, check_interval, check_positive
from mentaltrack.dynamics.model import _iosystem_params, _robot_params_for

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
        gb = check_array("gaze_in_body", gaze_in_body)
        q1 = self._moved(bearing, target_range, gb, efference_copy)
        return wrap_angle(gb - np.arctan2(q1[..., 1], q1[..., 0]))

    def predicted_range(
        self, bearing: Any, target_range: Any, gaze_in_body: Any, efference_copy: Any
    ) -> np.ndarray:
        """Range of the target after the base's motion (the companion of :meth:`predicted_bearing`).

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
            Predicted range :math:`\\|q^+\\|`, m.
        """
        q1 = self._moved(bearing, target_range, gaze_in_body, efference_copy)
        return np.hypot(q1[..., 0], q1[..., 1])

    def _moved(self, bearing: Any, target_range: Any, gaze_in_body: Any, efference_copy: Any
               ) -> np.ndarray:
        """The target point in the next base frame, shape (..., 2) (see Notes of the class)."""
        b = check_array("bearing", bearing)
        r = check_array("target_range", target_range)
        beta = check_array("gaze_in_body", gaze_in_body) - b
        q = np.stack([r * np.cos(beta), r * np.sin(beta)], axis=-1)[..., None, :]
        return point_in_next_frame(q, efference_copy, self.dt)[..., 0, :]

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

    # ------------------------------------------------------- mental tracking
    def _belief_step(
        self,
        bearing: np.ndarray,
        target_range: np.ndarray,
        joints: np.ndarray,
        efference_copy: np.ndarray | None,
        target: int,
        abilities: Abilities,
        params: RobotParams,
    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One step of the servo on a belief of every cup (the servo tracker's arithmetic).

        Returns the gaze rate, the joint rates (synergy), the joint angles
        after them (as :meth:`RobotModel.f` integrates them), and the believed
        bearings and ranges of the next frame. Used by
        :class:`mentaltrack.trackers.ServoTracker` and :meth:`to_iosystem`.
        """
        gb = float(joints[0] + joints[1])
        if efference_copy is None:
            u_v = float(self.command(bearing[target]))
            b_next, r_next = bearing, target_range
        else:
            u_v = float(self.command(bearing[target], target_range=target_range[target],
                                     gaze_in_body=gb, efference_copy=efference_copy))
            b_next = self.predicted_bearing(bearing, target_range, gb, efference_copy)
            r_next = self.predicted_range(bearing, target_range, gb, efference_copy)
        rates = abilities.joint_rates(u_v)
        head = np.zeros(6)
        head[[TURRET, PAN]] = joints
        joints_next = RobotModel(params).f(head, np.r_[0.0, 0.0, rates, 0.0])[[TURRET, PAN]]
        turned = float(joints_next[0] + joints_next[1]) - gb
        return u_v, rates, joints_next, wrap_angle(b_next + turned), r_next

    def to_iosystem(
        self,
        abilities: Abilities,
        params: RobotParams | None = None,
        *,
        n_cups: int = 3,
        target: int = 0,
        name: str = "servo",
    ) -> Any:
        """The servo as a mental tracker, a discrete-time python-control ``NonlinearIOSystem``.

        Its state is the belief of :class:`mentaltrack.trackers.ServoTracker`,
        so that ``control.interconnect`` closes the loop with
        :meth:`mentaltrack.dynamics.RobotModel.to_iosystem` (the signals
        ``turret_rate`` and ``pan_rate`` connect by name) and
        ``input_output_response`` gives the states of
        :func:`mentaltrack.tasks.mental_tracking_trip` without vision.

        Parameters
        ----------
        abilities : Abilities
            The stage: the synergy of the gaze, and whether the efference copy
            reaches the servo (``self_locomotion``; otherwise it is ignored, as
            the trip gives none).
        params : RobotParams, optional
            The robot's limits for the joint integration (default
            ``RobotParams(dt=self.dt)``); its ``dt`` must be :attr:`dt`.
        n_cups : int
            Number of cups ``m``.
        target : int
            Slot of the target cup.
        name : str
            System name.

        Returns
        -------
        control.NonlinearIOSystem
            States ``bearing_0..m-1`` (rad), ``range_0..m-1`` (m), ``turret``,
            ``pan`` (rad); inputs ``efference_v`` (m/s), ``efference_omega``
            (rad/s); outputs ``turret_rate``, ``pan_rate`` (rad/s); sampling
            time :attr:`dt`. Its ``params`` are the robot's, honoured as in
            :meth:`RobotModel.to_iosystem`.

        Notes
        -----
        One update is one step of :class:`mentaltrack.trackers.ServoTracker`
        without an observation: the command :meth:`command` on the believed
        target (with the efference copy's feed-forward in ``self_locomotion``),
        the belief carried by :meth:`predicted_bearing` and
        :meth:`predicted_range` and turned by the head's own rotation. The
        output is the command's split over turret and pan.
        """
        import control

        if not isinstance(abilities, Abilities):
            raise TypeError(f"abilities must be an Abilities, got {type(abilities).__name__}")
        base = RobotParams(dt=self.dt) if params is None else params
        if not isinstance(base, RobotParams):
            raise TypeError(f"params must be a RobotParams or None, got {type(base).__name__}")
        if base.dt != self.dt:
            raise ValueError(f"params.dt must be the servo's dt {self.dt:g}, got {base.dt:g}")
        m = check_int("n_cups", n_cups, minimum=1)
        t = check_int("target", target, minimum=0)
        if t >= m:
            raise ValueError(f"target must be < n_cups {m}, got {t}")

        def belief_step(x: np.ndarray, u: np.ndarray, p: dict) -> tuple:
            x = np.asarray(x, dtype=float)
            ec = np.asarray(u, dtype=float) if abilities.self_locomotion else None
            robot = _robot_params_for(p, base, name)
            return self._belief_step(x[:m], x[m : 2 * m], x[2 * m :], ec, t, abilities, robot)

        def updfcn(t_: float, x: np.ndarray, u: np.ndarray, p: dict) -> np.ndarray:
            _, _, joints, bearing, ranges = belief_step(x, u, p)
            return np.concatenate([bearing, ranges, joints])

        def outfcn(t_: float, x: np.ndarray, u: np.ndarray, p: dict) -> np.ndarray:
            return belief_step(x, u, p)[1]

        return control.NonlinearIOSystem(
            updfcn,
            outfcn,
            inputs=["efference_v", "efference_omega"],
            outputs=["turret_rate", "pan_rate"],
            states=[f"bearing_{j}" for j in range(m)] + [f"range_{j}" for j in range(m)]
            + ["turret", "pan"],
            dt=self.dt,
            name=name,
            params=_iosystem_params(base),
        )
