"""Factory of the null tracker for the tracker conformance suite.

``make(stage)`` returns the :class:`mentaltrack.trackers.StillTracker` of the
paper's stage 1, 2 or 3.
"""

from __future__ import annotations

from mentaltrack.dynamics import stage as stage_abilities
from mentaltrack.trackers import MentalTracker, StillTracker

NAME = "still"


def make(stage: int) -> MentalTracker:
    """The null tracker of one developmental stage.

    Parameters
    ----------
    stage : int
        1, 2 or 3.

    Returns
    -------
    MentalTracker
        A :class:`StillTracker`.
    """
    return StillTracker(stage_abilities(stage))
