"""Mental trackers: one protocol, three implementations over one model."""

from mentaltrack.trackers.base import MentalTracker, TrackerStep

__all__ = ["MentalTracker", "TrackerStep"]
