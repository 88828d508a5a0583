"""Mental trackers: one protocol, three implementations over one model.

- :class:`MentalTracker` / :class:`TrackerStep` -- the protocol (``base``);
- :class:`LearnedTracker` -- the Jordan-Rumelhart forward/inverse pair (``learned``);
- :class:`ElmanTracker` -- an Elman recurrent forward model with the learned inverse
  model: its hidden state remembers the cups (``elman``);
- :class:`EKFTracker` -- dead reckoning of the cups in the base frame with filterpy's
  EKF or UKF (``ekf``);
- :class:`MPCTracker` -- the analytic model with an MPC gaze controller (``mpc``);
- :class:`ServoTracker` -- the proportional-servo baseline (``servo``);
- :class:`StillTracker` -- the null tracker: the head keeps still (``still``);
- :func:`compare_forward` / :func:`compare_inverse` -- learned models against the
  analytic model and the MPC on the same states (``compare``).
"""

from mentaltrack.trackers.base import MentalTracker, TrackerStep
from mentaltrack.trackers.compare import (
    ForwardComparison,
    InverseComparison,
    compare_forward,
    compare_inverse,
)
from mentaltrack.trackers.ekf import EKFState, EKFTracker
from mentaltrack.trackers.elman import ElmanTracker, ElmanTrackerState
from mentaltrack.trackers.learned import LearnedTracker
from mentaltrack.trackers.mpc import MPCTracker, MPCTrackerState, match_cups, resect_state
from mentaltrack.trackers.servo import (
    ServoState,
    ServoTracker,
    check_efference_limits,
    integrate_joints,
    max_gaze_rate,
)
from mentaltrack.trackers.still import StillTracker

__all__ = [
    "MentalTracker",
    "TrackerStep",
    "LearnedTracker",
    "ElmanTracker",
    "ElmanTrackerState",
    "EKFTracker",
    "EKFState",
    "MPCTracker",
    "MPCTrackerState",
    "match_cups",
    "resect_state",
    "ServoTracker",
    "ServoState",
    "StillTracker",
    "integrate_joints",
    "max_gaze_rate",
    "check_efference_limits",
    "ForwardComparison",
    "InverseComparison",
    "compare_forward",
    "compare_inverse",
]
