"""Factory of EKF mental trackers for the tracker conformance suite.

``make(stage)`` returns the :class:`mentaltrack.trackers.EKFTracker` of the
paper's stage 1, 2 or 3 with the default robot, camera noise and odometry.
"""

from __future__ import annotations

from mentaltrack.dynamics import stage as stage_abilities
from mentaltrack.trackers import EKFTracker, MentalTracker

NAME = "ekf"


def make(stage: int) -> MentalTracker:
    """The EKF dead-reckoning tracker of one developmental stage.

    Parameters
    ----------
    stage : int
        1, 2 or 3.

    Returns
    -------
    MentalTracker
        An :class:`EKFTracker` with default parameters.
    """
    return EKFTracker(stage_abilities(stage))
