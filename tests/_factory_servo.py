"""Factory of proportional-servo mental trackers for the tracker conformance suite.

``make(stage)`` returns the :class:`mentaltrack.trackers.ServoTracker` of the
paper's stage 1, 2 or 3 with the default robot and gain.
"""

from __future__ import annotations

from mentaltrack.dynamics import stage as stage_abilities
from mentaltrack.trackers import MentalTracker, ServoTracker

NAME = "servo"


def make(stage: int) -> MentalTracker:
    """The proportional gaze-servo tracker of one developmental stage.

    Parameters
    ----------
    stage : int
        1, 2 or 3.

    Returns
    -------
    MentalTracker
        A :class:`ServoTracker` with default parameters.
    """
    return ServoTracker(stage_abilities(stage))
