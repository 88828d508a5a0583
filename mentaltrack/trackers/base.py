"""The :class:`MentalTracker` protocol shared by the learned, EKF and MPC trackers.

A mental tracker keeps a belief of where the cups are in view while the robot
moves, and turns the head to keep the target centred. It is a pure object: its
evolving memory is a :class:`TrackerStep` ``state`` that goes into every call
and comes out of it; nothing is mutated.

Timing (the paper's notation). At step ``n`` the tracker is given the
observation ``y[n-1]`` (or ``None`` when vision is off or nothing is seen) and
the efference copy of the locomotion command ``u_m[n-1]`` about to be executed
(or ``None`` when an external agent moves the robot). It returns the gaze
command ``u_v[n-1]`` to be executed together with ``u_m[n-1]``, and its belief
``y+[n]`` of the cups' bearings once both have acted::

    obs = label_initial(camera.observe(x, rng), true_bearings)
    state = tracker.reset(obs, joints=x[[TURRET, PAN]], target=scene.target)
    for u_m in locomotion:
        out = tracker.step(state, efference_copy=u_m, observation=None)
        x = model.f(x, [*u_m, *out.joint_rates, 0.0])
        state = out.state
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from mentaltrack.dynamics import Abilities
from mentaltrack.sensors import LabelledObservation

__all__ = ["MentalTracker", "TrackerStep"]


@dataclass(frozen=True)
class TrackerStep:
    """Result of one :meth:`MentalTracker.step`.

    Attributes
    ----------
    state : object
        The tracker's new internal state (immutable), to pass to the next step.
    gaze_rate : float
        Visual-tracking command ``u_v``, rad/s: the rate of the gaze direction
        ``theta + turret + pan`` relative to the base (positive counter-clockwise).
    joint_rates : numpy.ndarray, shape (2,)
        Turret and pan rates that realise it, rad/s (their sum is
        ``gaze_rate``).
    belief : numpy.ndarray, shape (m,)
        Believed bearings of the cups after this step's motion, rad, positive to
        the right (slot order = cup identity).
    ok : bool
        False when the tracker could not compute its command normally (e.g. a
        solver failure) and returned a safe fallback instead.
    info : dict
        Tracker-specific diagnostics (e.g. solver status, covariance).
    """

    state: Any
    gaze_rate: float
    joint_rates: np.ndarray
    belief: np.ndarray
    ok: bool = True
    info: dict = field(default_factory=dict)


@runtime_checkable
class MentalTracker(Protocol):
    """What every mental tracker provides.

    Attributes
    ----------
    abilities : Abilities
        The developmental stage it acts in (which joints serve the gaze; whether
        efference copies exist).
    name : str
        Short name used in results (``"learned"``, ``"ekf"``, ``"mpc"``, ...).

    Notes
    -----
    Optionally, a tracker says which time step it was built for with a
    ``dt`` attribute, s (the library's trackers do, directly or through their
    ``params``); the test trip refuses one built for another step than the
    robot's. What moves the robot is only ``joint_rates``: the test trip
    checks every :class:`TrackerStep` (their sum is ``gaze_rate``, no turret
    rate without body rotation, a belief of shape (m,) in rad within
    [-pi, pi]; :func:`mentaltrack.tasks.protocol.check_tracker_step`).
    """

    # read-only properties: a frozen dataclass's fields satisfy them
    @property
    def abilities(self) -> Abilities:
        """The developmental stage the tracker acts in."""
        ...

    @property
    def name(self) -> str:
        """Short name used in results."""
        ...

    def reset(
        self, observation: LabelledObservation, joints: np.ndarray, target: int
    ) -> Any:
        """Start tracking from a labelled first observation.

        Parameters
        ----------
        observation : LabelledObservation
            The first frame, shape (m,), with the cups' identities labelled.
        joints : numpy.ndarray, shape (2,)
            Turret and pan angles at the start, rad (proprioception).
        target : int
            Slot of the target cup.

        Returns
        -------
        object
            The initial tracker state.
        """
        ...

    def step(
        self,
        state: Any,
        efference_copy: np.ndarray | None,
        observation: LabelledObservation | None,
    ) -> TrackerStep:
        """Advance one step.

        Parameters
        ----------
        state : object
            The state returned by :meth:`reset` or by the previous step.
        efference_copy : numpy.ndarray of shape (2,), or None
            The locomotion command ``(v, omega)`` about to be executed, when the
            robot produces it itself; ``None`` when it is moved passively.
        observation : LabelledObservation or None
            The current labelled frame, or ``None`` without vision.

        Returns
        -------
        TrackerStep
        """
        ...
