"""What the robot senses: the camera (identical cups), data association, odometry."""

from mentaltrack.sensors.association import (
    LabelledObservation,
    associate,
    check_observation,
    label_initial,
)
from mentaltrack.sensors.camera import Camera, Detections
from mentaltrack.sensors.odometry import Movement, Odometry

__all__ = [
    "Camera",
    "Detections",
    "LabelledObservation",
    "associate",
    "label_initial",
    "check_observation",
    "Odometry",
    "Movement",
]
