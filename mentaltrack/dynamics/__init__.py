"""The robot model: state, input, exact discrete-time ``f``, sensation ``g``, Jacobians.

Everything else in :mod:`mentaltrack` stands on this subpackage; it imports
nothing from the rest of the library.
"""

from mentaltrack.dynamics.model import (
    INPUT_NAMES,
    OMEGA,
    PAN,
    PAN_RATE,
    PX,
    PY,
    STATE_NAMES,
    THETA,
    TILT,
    TILT_RATE,
    TURRET,
    TURRET_RATE,
    RobotModel,
    RobotParams,
    V,
    wrap_angle,
)
from mentaltrack.dynamics.relative import base_displacement, point_in_next_frame, point_jacobians
from mentaltrack.dynamics.stages import STAGE_NUMBERS, Abilities, stage

__all__ = [
    "RobotParams",
    "RobotModel",
    "Abilities",
    "stage",
    "STAGE_NUMBERS",
    "STATE_NAMES",
    "INPUT_NAMES",
    "PX",
    "PY",
    "THETA",
    "TURRET",
    "PAN",
    "TILT",
    "V",
    "OMEGA",
    "TURRET_RATE",
    "PAN_RATE",
    "TILT_RATE",
    "wrap_angle",
    "base_displacement",
    "point_in_next_frame",
    "point_jacobians",
]
