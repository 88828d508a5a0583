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
- :func:`run_variants` -- the beyond-the-paper variants (``variants``);
- :func:`develop`, :func:`run_development`, :class:`DevelopmentConfig` --
  development over experience: the test at checkpoints during learning, per
  training condition (``development``);
- :func:`blind_loops`, :func:`random_path`, :func:`random_path_trip`,
  :func:`run_occlusion` -- long occlusions: blind trips of several loops and
  random paths, against the EKF's information bound (``occlusion``);
- :class:`ThreeCupsEnv` -- the trip as a gymnasium environment, registered as
  ``mentaltrack/ThreeCups-v0``, and :class:`TrackerPolicy` -- any tracker as its
  policy (``environment``; needs gymnasium, the ``rl`` extra, and is imported
  on first use).
"""

import importlib.util
from typing import TYPE_CHECKING, Any

from mentaltrack.tasks.config import ExperimentConfig
from mentaltrack.tasks.development import DevelopmentConfig, develop, run_development
from mentaltrack.tasks.experiment import run_experiment
from mentaltrack.tasks.occlusion import (
    BlindTrip,
    RandomPath,
    blind_loops,
    random_path,
    random_path_trip,
    run_occlusion,
)
from mentaltrack.tasks.protocol import TripResult, mental_tracking_trip
from mentaltrack.tasks.registry import TrackerSpec
from mentaltrack.tasks.reproduction import reproduce
from mentaltrack.tasks.results import ExperimentResult
from mentaltrack.tasks.scene import CUP_LABELS, Scene, ThreeCupsScene
from mentaltrack.tasks.scoring import Rate, StageSummary, choose, summarise_choices
from mentaltrack.tasks.store import RunRecord, Store
from mentaltrack.tasks.variants import Variant, run_variants, variant_grid

if TYPE_CHECKING:
    from mentaltrack.tasks.environment import Episode, ThreeCupsEnv, TrackerPolicy, run_policy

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
    "DevelopmentConfig",
    "develop",
    "run_development",
    "BlindTrip",
    "RandomPath",
    "blind_loops",
    "random_path",
    "random_path_trip",
    "run_occlusion",
    "ThreeCupsEnv",
    "TrackerPolicy",
    "Episode",
    "run_policy",
]
_ENVIRONMENT = ("ThreeCupsEnv", "TrackerPolicy", "Episode", "run_policy")


def __getattr__(name: str) -> Any:
    """The gymnasium environment's names, imported on first use (gymnasium is optional)."""
    if name in _ENVIRONMENT:
        try:
            from mentaltrack.tasks import environment
        except ImportError as exc:
            raise ImportError(
                f"mentaltrack.tasks.{name} needs gymnasium: pip install 'mentaltrack[rl]'"
            ) from exc
        return getattr(environment, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _register_environment() -> None:
    """Register ``mentaltrack/ThreeCups-v0`` with gymnasium, if gymnasium is installed.

    The environment's module (and so the library behind it) is imported by
    gymnasium only when the environment is made.
    """
    if importlib.util.find_spec("gymnasium") is None:
        return
    from gymnasium.envs.registration import register, registry

    if "mentaltrack/ThreeCups-v0" not in registry:
        register(id="mentaltrack/ThreeCups-v0",
                 entry_point="mentaltrack.tasks.environment:ThreeCupsEnv")


_register_environment()

