"""Gaze controllers: proportional servo and CasADi MPC."""

from mentaltrack.controllers.servo import GazeServo

__all__ = ["GazeServo"]
