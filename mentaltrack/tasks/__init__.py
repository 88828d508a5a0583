"""The three-cups task: scene geometry, protocol, experiments and scoring."""

from mentaltrack.tasks.scene import CUP_LABELS, ThreeCupsScene

__all__ = ["ThreeCupsScene", "CUP_LABELS"]
from mentaltrack.tasks.protocol import TripResult, mental_tracking_trip  # noqa: E402

__all__ += ["TripResult", "mental_tracking_trip"]
from mentaltrack.tasks.experiment import (  # noqa: E402
    ExperimentConfig,
    ExperimentResult,
    RunRecord,
    TrackerSpec,
    reproduce,
    run_experiment,
)
from mentaltrack.tasks.scoring import Rate, StageSummary, choose, summarise_choices  # noqa: E402
from mentaltrack.tasks.variants import Variant, run_variants, variant_grid  # noqa: E402

__all__ += [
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
