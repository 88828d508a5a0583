"""Factory of MPC mental trackers for the tracker conformance suite.

``make(stage)`` returns the :class:`mentaltrack.trackers.MPCTracker` of the
paper's stage 1, 2 or 3 on the default three-cups scene and robot.
"""

from __future__ import annotations

from mentaltrack.controllers import GazeMPC
from mentaltrack.dynamics import stage as stage_abilities
from mentaltrack.tasks import ThreeCupsScene
from mentaltrack.trackers import MentalTracker, MPCTracker


def make(stage: int) -> MentalTracker:
    """The MPC tracker of one developmental stage on the default scene.

    Parameters
    ----------
    stage : int
        1, 2 or 3.

    Returns
    -------
    MentalTracker
        An :class:`MPCTracker` with the default controller (horizon 20,
        Gauss-Newton QP solved by ``daqp``).
    """
    model = ThreeCupsScene().robot_model()
    return MPCTracker(GazeMPC(model), stage_abilities(stage))
