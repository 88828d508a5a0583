"""Mental trackers: one protocol, three implementations over one model."""

from mentaltrack.trackers.base import MentalTracker, TrackerStep

__all__ = ["MentalTracker", "TrackerStep"]
from mentaltrack.trackers.mpc import (  # noqa: E402
    MPCTracker,
    MPCTrackerState,
    match_cups,
    resect_state,
)

__all__ += ["MPCTracker", "MPCTrackerState", "match_cups", "resect_state"]
from mentaltrack.trackers.compare import (  # noqa: E402
    ForwardComparison,
    InverseComparison,
    compare_forward,
    compare_inverse,
)

__all__ += ["ForwardComparison", "InverseComparison", "compare_forward", "compare_inverse"]
from mentaltrack.trackers.ekf import EKFState, EKFTracker  # noqa: E402
from mentaltrack.trackers.servo import (  # noqa: E402
    ServoState,
    ServoTracker,
    integrate_joints,
    max_gaze_rate,
)

__all__ += [
    "EKFTracker",
    "EKFState",
    "ServoTracker",
    "ServoState",
    "integrate_joints",
    "max_gaze_rate",
]
from mentaltrack.trackers.learned import LearnedTracker  # noqa: E402

__all__ += ["LearnedTracker"]
