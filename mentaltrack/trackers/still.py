"""The null tracker: the head keeps still relative to the body; its belief never changes.

:class:`StillTracker` is the reference every other tracker should be read
against in stages 1-2 (DESIGN section 7, last point). Without an efference
copy and without vision no tracker can update its belief, so any tracker
that keeps its head still relative to its body chooses *exactly* the
egocentric prediction: the cup at the place in view where the target was at
location 0. A learned tracker that is egocentric in stages 1-2 has learnt
not to drift -- no more. With an efference copy (stage 3) the null tracker
stays egocentric, so it also marks what a tracker that ignores the copy
would score there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics import Abilities
from mentaltrack.dynamics._validation import check_array, check_int
from mentaltrack.sensors import LabelledObservation, check_observation
from mentaltrack.trackers.base import TrackerStep
from mentaltrack.trackers.learned import LearnedTrackerState

__all__ = ["StillTracker"]


@dataclass(frozen=True, eq=False)
class StillTracker:
    """Mental tracker that never moves its head relative to its body (the null tracker).

    Parameters
    ----------
    abilities : Abilities
        The stage it acts in (it uses no joint, so only for the protocol).
    name : str
        Name in results.

    Notes
    -----
    Every step returns the gaze rate 0, joint rates ``(0, 0)`` and the belief
    of :meth:`reset`, whatever the efference copy and the observation: the
    gaze direction relative to the base stays where it was at location 0.
    """

    abilities: Abilities
    name: str = "still"

    def __post_init__(self) -> None:
        if not isinstance(self.abilities, Abilities):
            raise TypeError(f"abilities must be an Abilities, got "
                            f"{type(self.abilities).__name__}")
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"name must be a non-empty str, got {self.name!r}")

    def reset(self, observation: LabelledObservation, joints: Any, target: int
              ) -> LearnedTrackerState:
        """Start from the labelled first frame.

        Parameters
        ----------
        observation : LabelledObservation
            The first frame, shape (m,), cups labelled.
        joints : array_like, shape (2,)
            Turret and pan angles at the start, rad (checked, not used).
        target : int
            Slot of the target cup.

        Returns
        -------
        LearnedTrackerState
            Belief = the frame's bearings (the same belief-and-target state as
            the learned tracker's).
        """
        if not isinstance(observation, LabelledObservation):
            raise TypeError(f"observation must be a LabelledObservation, got "
                            f"{type(observation).__name__}")
        obs = check_observation("observation", observation, observation.n_cups)
        check_array("joints", joints, last=(2,), ndim=1)
        t = check_int("target", target, minimum=0)
        if t >= obs.n_cups:
            raise ValueError(f"target must be < the number of cups {obs.n_cups}, got {t}")
        return LearnedTrackerState(obs.bearing, t)

    def step(self, state: LearnedTrackerState, efference_copy: np.ndarray | None,
             observation: LabelledObservation | None) -> TrackerStep:
        """One step: keep the head still, believe what was seen at the start.

        Parameters
        ----------
        state : LearnedTrackerState
            From :meth:`reset` or the previous step.
        efference_copy : numpy.ndarray of shape (2,), or None
            Locomotion about to be executed (checked, not used).
        observation : LabelledObservation or None
            The current frame (checked, not used).

        Returns
        -------
        TrackerStep
            ``gaze_rate`` 0, ``joint_rates`` ``(0, 0)``, ``belief`` unchanged.
        """
        if not isinstance(state, LearnedTrackerState):
            raise TypeError(f"state must be a LearnedTrackerState, got {type(state).__name__}")
        if efference_copy is not None:
            check_array("efference_copy", efference_copy, last=(2,), ndim=1)
        if observation is not None:
            check_observation("observation", observation, state.belief.shape[0])
        return TrackerStep(state=state, gaze_rate=0.0, joint_rates=np.zeros(2),
                           belief=state.belief, ok=True, info={})
