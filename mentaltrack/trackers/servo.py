"""The simplest classical mental tracker: a proportional gaze servo on the believed target.

:class:`ServoTracker` wraps :class:`mentaltrack.controllers.GazeServo`. Its
belief is the last labelled frame: the bearing and range of every cup. Each step

1. cups seen in the current frame take their observed bearing and range; the
   others keep the belief carried from the previous step;
2. the servo commands the gaze rate from the believed target bearing -- with the
   efference copy (and the believed range) it servoes on the bearing the target
   will have after the base's motion (feed-forward), without one on the bearing
   itself;
3. the belief is carried to the next step: with an efference copy every cup is
   moved through the exact relative motion of the base
   (:meth:`GazeServo.predicted_bearing`, :func:`mentaltrack.dynamics.point_in_next_frame`);
   without one the cups are assumed to stay where they are relative to the body
   (all that a passively carried robot can assume); in both cases the head's own
   rotation is added.

Without vision and without an efference copy the servo therefore centres the
believed target once and then holds the gaze still relative to the body: it
searches egocentrically. With an efference copy it dead-reckons every cup and
searches allocentrically.

The module also holds the two pieces of head proprioception shared with
:mod:`mentaltrack.trackers.ekf`: the largest gaze rate the stage's synergy can
realise without saturating a joint (:func:`max_gaze_rate`), and the integration
of the joint-rate commands into the believed joint angles, exactly as
:meth:`mentaltrack.dynamics.RobotModel.f` integrates them (:func:`integrate_joints`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mentaltrack.controllers import GazeServo
from mentaltrack.dynamics import Abilities, RobotParams
from mentaltrack.dynamics._validation import (
    check_array,
    check_int,
    check_interval,
    check_positive,
    frozen_array,
)
from mentaltrack.sensors import LabelledObservation
from mentaltrack.trackers.base import TrackerStep

__all__ = [
    "ServoTracker",
    "ServoState",
    "max_gaze_rate",
    "integrate_joints",
    "check_efference_limits",
]

_TWO_PI = 2.0 * math.pi




def max_gaze_rate(abilities: Abilities, params: RobotParams) -> float:
    """Largest gaze rate the stage's synergy realises with no joint at its rate limit.

    Parameters
    ----------
    abilities : Abilities
        The stage: which joints serve the gaze and the turret's share.
    params : RobotParams
        The robot's rate limits.

    Returns
    -------
    float
        ``u_max``, rad/s.

    Notes
    -----
    With turret share :math:`s` (0 when the body does not serve the gaze) the
    turret turns at :math:`s\\,u_v` and the pan at :math:`(1 - s)\\,u_v`, so

    .. math::

        u_{max} = \\min\\left(\\frac{\\dot\\phi_{max}}{s},
        \\frac{\\dot\\psi_{max}}{1 - s}\\right),

    a term being left out when its denominator is zero.
    """
    if not isinstance(abilities, Abilities):
        raise TypeError(f"abilities must be an Abilities, got {type(abilities).__name__}")
    if not isinstance(params, RobotParams):
        raise TypeError(f"params must be a RobotParams, got {type(params).__name__}")
    share = abilities.body_share if abilities.body_rotation else 0.0
    limits = []
    if share > 0.0:
        limits.append(params.turret_rate_max / share)
    if share < 1.0:
        limits.append(params.pan_rate_max / (1.0 - share))
    return float(min(limits))


def integrate_joints(joints: Any, joint_rates: Any, params: RobotParams) -> np.ndarray:
    """Turret and pan angles after one step of the given rate commands.

    Parameters
    ----------
    joints : array_like, shape (2,)
        Turret and pan angles, rad.
    joint_rates : array_like, shape (2,)
        Commanded turret and pan rates, rad/s.
    params : RobotParams
        Rate limits, angle limits and step ``dt``.

    Returns
    -------
    numpy.ndarray, shape (2,)
        The new angles, rad (read-only).

    Notes
    -----
    The same operations, in the same order, as the joint rows of
    :meth:`mentaltrack.dynamics.RobotModel.f`: each rate is clipped to its
    limit, integrated over ``dt`` and the angle stopped at its limits, so a
    tracker that integrates its own commands knows its head angles exactly.
    """
    if not isinstance(params, RobotParams):
        raise TypeError(f"params must be a RobotParams, got {type(params).__name__}")
    j = check_array("joints", joints, last=(2,), ndim=1)
    r = check_array("joint_rates", joint_rates, last=(2,), ndim=1)
    return _integrate_joints(float(j[0]), float(j[1]), float(r[0]), float(r[1]), params)


def _integrate_joints(
    turret: float, pan: float, turret_rate: float, pan_rate: float, p: RobotParams
) -> np.ndarray:
    """Unchecked :func:`integrate_joints` on floats (the trackers' inner loop)."""
    dt, rt_max, rp_max = p.dt, p.turret_rate_max, p.pan_rate_max
    (lo_t, hi_t), (lo_p, hi_p) = p.turret_limits, p.pan_limits
    rt = -rt_max if turret_rate < -rt_max else (rt_max if turret_rate > rt_max else turret_rate)
    rp = -rp_max if pan_rate < -rp_max else (rp_max if pan_rate > rp_max else pan_rate)
    t = turret + rt * dt
    a = pan + rp * dt
    t = lo_t if t < lo_t else (hi_t if t > hi_t else t)
    a = lo_p if a < lo_p else (hi_p if a > hi_p else a)
    out = np.array([t, a])
    out.setflags(write=False)
    return out




_F64 = np.dtype(np.float64)
_BOOL = np.dtype(np.bool_)


def _clean_list(a: Any, shape: tuple[int]) -> list[float] | None:
    """Fast path: ``a`` as a list if it is a finite float64 ndarray of ``shape``, else None."""
    if type(a) is np.ndarray and a.dtype is _F64 and a.shape == shape:
        values = a.tolist()
        if math.isfinite(sum(values)):
            return values
    return None


def _observation_lists(
    name: str, observation: Any, m: int
) -> tuple[LabelledObservation, list[float], list[float], list[bool]]:
    """Check one labelled frame of ``m`` cups; return it and its fields as lists.

    Bearings and ranges must be finite float arrays of shape (m,), ranges of
    visible cups > 0, and the visibility a bool array of shape (m,); otherwise
    TypeError/ValueError naming the offending field. The frame returned has
    float64 arrays (the input itself when it already had).
    """
    if not isinstance(observation, LabelledObservation):
        raise TypeError(
            f"{name} must be a LabelledObservation, got {type(observation).__name__}"
        )
    shape = (m,)
    b, r, vis = observation.bearing, observation.range, observation.visible
    b_list, r_list = _clean_list(b, shape), _clean_list(r, shape)
    clean = b_list is not None and r_list is not None
    if b_list is None or r_list is None:  # (not clean, spelt so that the lists narrow)
        b = check_array(f"{name}.bearing", b, last=shape, ndim=1)
        r = check_array(f"{name}.range", r, last=shape, ndim=1)
        b_list, r_list = b.tolist(), r.tolist()
    if type(vis) is not np.ndarray or vis.dtype is not _BOOL or vis.shape != shape:
        vis = np.asarray(vis)
        if vis.dtype != np.bool_ or vis.shape != shape:
            raise ValueError(
                f"{name}.visible must be a bool array of shape {shape}, got dtype {vis.dtype}"
                f" and shape {vis.shape}"
            )
        clean = False
    vis_list = vis.tolist()
    if min(r_list) <= 0.0 and any(
        seen and rj <= 0.0 for seen, rj in zip(vis_list, r_list, strict=True)
    ):
        raise ValueError(f"{name}.range must be > 0 for visible cups, got {r_list!r}")
    if not clean:
        elevation = np.asarray(observation.elevation, dtype=float)
        observation = LabelledObservation(b, r, elevation, vis)
    return observation, b_list, r_list, vis_list


def _check_observation(name: str, observation: Any, m: int) -> LabelledObservation:
    """Check that ``observation`` is one labelled frame of ``m`` cups (see
    :func:`_observation_lists`) and return it with float64 arrays."""
    return _observation_lists(name, observation, m)[0]


def check_efference_limits(efference_copy: Any, params: RobotParams) -> None:
    """Refuse an efference copy beyond the robot's locomotion limits.

    Parameters
    ----------
    efference_copy : array_like, shape (2,)
        ``(v, omega)``, m/s and rad/s, already checked finite.
    params : RobotParams
        Supplies ``v_max`` and ``omega_max``.

    Raises
    ------
    ValueError
        When ``|v| > v_max`` or ``|omega| > omega_max``: the wheels would
        saturate, so the copy would report a motion that is not made.
    """
    v, omega = (float(a) for a in efference_copy)
    if abs(v) > params.v_max or abs(omega) > params.omega_max:
        raise ValueError(
            f"efference_copy must be within the locomotion limits |v| <= v_max="
            f"{params.v_max:g} m/s and |omega| <= omega_max={params.omega_max:g} rad/s, got "
            f"({v:.6g}, {omega:.6g})"
        )


def _check_efference_copy(efference_copy: Any) -> np.ndarray | None:
    """``None``, or the efference copy as a finite float array of shape (2,) (else raise)."""
    if efference_copy is None or _clean_list(efference_copy, (2,)) is not None:
        return efference_copy
    return check_array("efference_copy", efference_copy, last=(2,), ndim=1)


@dataclass(frozen=True, eq=False)
class ServoState:
    """Memory of a :class:`ServoTracker` between steps (immutable).

    Parameters
    ----------
    bearing : numpy.ndarray, shape (m,)
        Believed bearing of every cup for the coming frame, rad, positive to the
        right.
    range : numpy.ndarray, shape (m,)
        Believed range of every cup, m (> 0).
    joints : numpy.ndarray, shape (2,)
        Believed turret and pan angles, rad (the integral of the tracker's own
        joint-rate commands).
    target : int
        Slot of the target cup.
    """

    bearing: np.ndarray
    range: np.ndarray
    joints: np.ndarray
    target: int

    def __post_init__(self) -> None:
        b = check_array("bearing", self.bearing, ndim=1)
        m = b.shape[0]
        r = check_array("range", self.range, last=(m,), ndim=1)
        if (r <= 0).any():
            raise ValueError(f"range must be > 0, got {r!r}")
        j = check_array("joints", self.joints, last=(2,), ndim=1)
        t = check_int("target", self.target, minimum=0)
        if t >= m:
            raise ValueError(f"target must be < the number of cups {m}, got {t}")
        object.__setattr__(self, "bearing", frozen_array(b))
        object.__setattr__(self, "range", frozen_array(r))
        object.__setattr__(self, "joints", frozen_array(j))
        object.__setattr__(self, "target", t)


@dataclass(frozen=True)
class ServoTracker:
    """Proportional gaze servo with efference-copy feed-forward, as a mental tracker.

    Parameters
    ----------
    abilities : Abilities
        The developmental stage (:func:`mentaltrack.dynamics.stage`): which
        joints serve the gaze.
    params : RobotParams
        The robot: step ``dt``, joint rate and angle limits.
    gain : float
        Fraction of the (predicted) target bearing removed per step, in (0, 1].
    max_rate : float or None
        Largest gaze rate commanded, rad/s; ``None`` (default) takes the
        largest rate the stage's synergy realises without saturating a joint
        (:func:`max_gaze_rate`).
    default_range : float
        Range assumed for a cup whose range is unknown at :meth:`reset` (not
        seen in the first frame), m.
    n_cups : int
        Number of cup slots ``m`` in every observation.
    name : str
        Short name used in results.

    Notes
    -----
    With believed bearings :math:`b`, ranges :math:`r`, gaze in body
    :math:`\\gamma_b` = turret + pan and efference copy :math:`u_m` the command is
    :meth:`GazeServo.command`, :math:`u_v = -\\frac{g}{dt}\\hat b^+_t` (clipped), and
    the belief carried to the next frame is

    .. math::

        b^+_j = \\operatorname{wrap}\\big(\\hat b^+_j + (\\gamma_b^+ - \\gamma_b)\\big),

    with :math:`\\hat b^+_j` the bearing after the base's motion with the gaze
    held on the base (:meth:`GazeServo.predicted_bearing`), or :math:`b_j` itself
    without an efference copy, and :math:`\\gamma_b^+` the gaze in body after the
    head has turned (:func:`integrate_joints`).
    """

    abilities: Abilities
    params: RobotParams = field(default_factory=RobotParams)
    gain: float = 0.5
    max_rate: float | None = None
    default_range: float = 1.5
    n_cups: int = 3
    name: str = "servo"

    def __post_init__(self) -> None:
        if not isinstance(self.abilities, Abilities):
            raise TypeError(f"abilities must be an Abilities, got {type(self.abilities).__name__}")
        if not isinstance(self.params, RobotParams):
            raise TypeError(f"params must be a RobotParams, got {type(self.params).__name__}")
        object.__setattr__(
            self, "gain", check_interval("gain", self.gain, 0.0, 1.0, closed=(False, True))
        )
        if self.max_rate is not None:
            object.__setattr__(self, "max_rate", check_positive("max_rate", self.max_rate))
        object.__setattr__(
            self, "default_range", check_positive("default_range", self.default_range)
        )
        object.__setattr__(self, "n_cups", check_int("n_cups", self.n_cups, minimum=1))
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a str, got {self.name!r}")

    @property
    def dt(self) -> float:
        """The time step the tracker is built for, s (``params.dt``)."""
        return self.params.dt

    @property
    def servo(self) -> GazeServo:
        """The wrapped :class:`~mentaltrack.controllers.GazeServo` (rate-limited for the stage)."""
        limit = max_gaze_rate(self.abilities, self.params)
        rate = limit if self.max_rate is None else min(self.max_rate, limit)
        return GazeServo(dt=self.params.dt, gain=self.gain, max_rate=rate)

    def reset(self, observation: LabelledObservation, joints: Any, target: int) -> ServoState:
        """Start from the labelled first frame.

        Parameters
        ----------
        observation : LabelledObservation
            The first frame, shape (m,), cups labelled.
        joints : array_like, shape (2,)
            Turret and pan angles at the start, rad.
        target : int
            Slot of the target cup.

        Returns
        -------
        ServoState
            Belief = the frame's bearings and ranges; a cup not seen keeps the
            frame's carried bearing and, when its carried range is not > 0,
            ``default_range``.
        """
        m = self.n_cups
        obs = _check_observation("observation", observation, m)
        j = check_array("joints", joints, last=(2,), ndim=1)
        t = check_int("target", target, minimum=0)
        if t >= m:
            raise ValueError(f"target must be < the number of cups {m}, got {t}")
        r = np.where(obs.range > 0.0, obs.range, self.default_range)
        return ServoState(obs.bearing, r, j, t)

    def step(
        self,
        state: ServoState,
        efference_copy: np.ndarray | None,
        observation: LabelledObservation | None,
    ) -> TrackerStep:
        """Servo the gaze on the believed target and carry the belief one step.

        Parameters
        ----------
        state : ServoState
            From :meth:`reset` or the previous step.
        efference_copy : numpy.ndarray of shape (2,), or None
            Locomotion ``(v, omega)`` about to be executed, m/s and rad/s,
            within ``params.v_max`` and ``params.omega_max``; ``None`` when
            moved passively.
        observation : LabelledObservation or None
            The current labelled frame, shape (m,), or ``None`` without vision.

        Returns
        -------
        TrackerStep
            ``state`` a new :class:`ServoState`; ``belief`` the bearings, shape
            (m,), expected after this step's motion; ``info`` holds
            ``"range"`` (shape (m,), m) and ``"n_visible"``.
        """
        if not isinstance(state, ServoState):
            raise TypeError(f"state must be a ServoState (call reset() first), got "
                            f"{type(state).__name__}")
        m = self.n_cups
        if state.bearing.shape != (m,):
            raise ValueError(
                f"state must hold {m} cups, got bearing of shape {state.bearing.shape}"
            )
        u_m = _check_efference_copy(efference_copy)
        if u_m is not None:
            check_efference_limits(u_m, self.params)
        b, r = state.bearing, state.range
        n_visible = 0
        if observation is not None:
            obs = _check_observation("observation", observation, m)
            b = np.where(obs.visible, obs.bearing, b)
            r = np.where(obs.visible, obs.range, r)
            n_visible = int(obs.visible.sum())
        u_v, rates, joints, belief, r_next = self.servo._belief_step(
            b, r, state.joints, u_m, state.target, self.abilities, self.params
        )
        belief = frozen_array(belief)
        new = ServoState(belief, r_next, joints, state.target)
        return TrackerStep(
            state=new,
            gaze_rate=u_v,
            joint_rates=frozen_array(rates),
            belief=belief,
            ok=True,
            info={"range": new.range, "n_visible": n_visible},
        )
