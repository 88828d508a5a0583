"""The three-cups task: scene geometry, protocol, experiments and scoring."""

from mentaltrack.tasks.scene import CUP_LABELS, ThreeCupsScene

__all__ = ["ThreeCupsScene", "CUP_LABELS"]
from mentaltrack.tasks.protocol import TripResult, mental_tracking_trip  # noqa: E402

__all__ += ["TripResult", "mental_tracking_trip"]
