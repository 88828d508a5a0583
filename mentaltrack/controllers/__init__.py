"""Gaze controllers: the proportional servo and the CasADi MPC."""

from mentaltrack.controllers.mpc import GazeMPC, MPCSolution, MPCWarmStart
from mentaltrack.controllers.servo import GazeServo

__all__ = ["GazeServo", "GazeMPC", "MPCSolution", "MPCWarmStart"]
