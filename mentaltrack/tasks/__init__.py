"""The three-cups task: scene geometry, protocol, experiments and scoring.

- :class:`ThreeCupsScene` -- cups, test locations, egocentric predictions (``scene``);
- :func:`mental_tracking_trip` -- the closed loop of one test trip (``protocol``);
- :func:`choose`, :func:`summarise_choices` -- choices and their summaries (``scoring``);
- :class:`ExperimentConfig`, :func:`run_experiment`, :func:`reproduce` -- the
  resumable sweep over trackers, stages and runs (``experiment``);
- :func:`run_variants` -- the beyond-the-paper variants (``variants``).
"""

from mentaltrack.tasks.experiment import (
    ExperimentConfig,
    ExperimentResult,
    RunRecord,
    TrackerSpec,
    reproduce,
    run_experiment,
)
from mentaltrack.tasks.protocol import TripResult, mental_tracking_trip
from mentaltrack.tasks.scene import CUP_LABELS, ThreeCupsScene
from mentaltrack.tasks.scoring import Rate, StageSummary, choose, summarise_choices
from mentaltrack.tasks.variants import Variant, run_variants, variant_grid

__all__ = [
    "ThreeCupsScene",
    "CUP_LABELS",
    "TripResult",
    "mental_tracking_trip",
    "Rate",
    "StageSummary",
    "choose",
    "summarise_choices",
    "ExperimentConfig",
    "ExperimentResult",
    "RunRecord",
    "TrackerSpec",
    "reproduce",
    "run_experiment",
    "Variant",
    "run_variants",
    "variant_grid",
]
