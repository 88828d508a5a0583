"""The three-cups task: scene geometry, protocol, experiments and scoring.

- :class:`Scene` -- any cups, test locations, egocentric predictions; the paper's
  :class:`ThreeCupsScene` (``scene``);
- :func:`mental_tracking_trip` -- the closed loop of one test trip (``protocol``);
- :func:`choose`, :func:`summarise_choices` -- choices and their summaries (``scoring``);
- :class:`ExperimentConfig` -- everything that decides a result (``config``);
- :class:`TrackerSpec` -- how an experiment builds and trains a tracker (``registry``);
- :class:`RunRecord`, :class:`Store` -- what an output folder holds (``store``);
- :class:`ExperimentResult` -- records, summaries and tables (``results``);
- :func:`run_experiment` -- the resumable sweep over trackers, stages and runs (``experiment``);
- :func:`reproduce` -- the paper's experiment and its outputs (``reproduction``);
- :func:`run_variants` -- the beyond-the-paper variants (``variants``).
"""

from mentaltrack.tasks.config import ExperimentConfig
from mentaltrack.tasks.experiment import run_experiment
from mentaltrack.tasks.protocol import TripResult, mental_tracking_trip
from mentaltrack.tasks.registry import TrackerSpec
from mentaltrack.tasks.reproduction import reproduce
from mentaltrack.tasks.results import ExperimentResult
from mentaltrack.tasks.scene import CUP_LABELS, Scene, ThreeCupsScene
from mentaltrack.tasks.scoring import Rate, StageSummary, choose, summarise_choices
from mentaltrack.tasks.store import RunRecord, Store
from mentaltrack.tasks.variants import Variant, run_variants, variant_grid

__all__ = [
    "Scene",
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
    "Store",
    "TrackerSpec",
    "reproduce",
    "run_experiment",
    "Variant",
    "run_variants",
    "variant_grid",
]
