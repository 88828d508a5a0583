"""The three-cups task: scene geometry, protocol, experiments and scoring."""

from mentaltrack.tasks.scene import CUP_LABELS, ThreeCupsScene

__all__ = ["ThreeCupsScene", "CUP_LABELS"]
