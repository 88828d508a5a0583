"""Gaze controllers: proportional servo and CasADi MPC."""

from mentaltrack.controllers.servo import GazeServo

__all__ = ["GazeServo"]
from mentaltrack.controllers.mpc import GazeMPC, MPCSolution, MPCWarmStart  # noqa: E402

__all__ += ["GazeMPC", "MPCSolution", "MPCWarmStart"]
