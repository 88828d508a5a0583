"""Gaze controllers: the proportional servo and the model-predictive controller."""

from mentaltrack.controllers.mpc import (
    CASADI_QP_SOLVERS,
    MPC_STATUSES,
    OWN_QP_SOLVER,
    GazeMPC,
    MPCSolution,
    MPCWarmStart,
)
from mentaltrack.controllers.servo import GazeServo

__all__ = [
    "GazeServo",
    "GazeMPC",
    "MPCSolution",
    "MPCWarmStart",
    "MPC_STATUSES",
    "OWN_QP_SOLVER",
    "CASADI_QP_SOLVERS",
]
