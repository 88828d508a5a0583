"""Jordan--Rumelhart forward and inverse models and their distal-teacher training.

The learned half of the library (DESIGN section 2, "Networks"):

- :mod:`~mentaltrack.learners.experience` -- the training experience:
  locomotion round the cups while the target is visually tracked, per
  developmental stage, batched over runs (:func:`generate_experience`);
- :mod:`~mentaltrack.learners.networks` -- the architecture (the paper's
  6-15-3 forward and 5-15-1 inverse model by default, :class:`NetworkSpec`),
  the flat weight layout and the input/output :class:`Scaling`;
- :mod:`~mentaltrack.learners.online` -- online, closed-loop learning: the
  :class:`World` the robot acts in (it returns only what a robot senses) and
  the loop :class:`OnlineLearning`, whose state is explicit
  (:class:`OnlineState`) and whose stream can be recorded (:class:`Stream`);
  training conditions (:class:`OnlineExperience`: passive or active
  locomotion, gaze tracking or still) and gradual development
  (:class:`Maturation`);
- :mod:`~mentaltrack.learners.training` -- :class:`DistalTeacher`, the
  scikit-learn-style trainer: forward model first on its prediction error,
  then the inverse model through the frozen forward model, with the paper's
  stop rule (:class:`StopRule`), online in a :class:`World` or on recorded
  experience, many runs in one vectorised computation; the ``"paper"`` and
  ``"library"`` :data:`PRESETS`;
- :mod:`~mentaltrack.learners.models` -- :class:`LearnedPair`, one run's
  trained networks (NumPy evaluation, PyTorch modules on demand);
- :mod:`~mentaltrack.learners.curriculum` -- the stages trained
  independently, as a curriculum (1 -> 2 -> 3) or all at once
  (:func:`train_stages`);
- :mod:`~mentaltrack.learners.io` -- one-file, atomic save and load;
- :mod:`~mentaltrack.learners.sequences` -- the robot's own stream as
  stretches of consecutive steps (:class:`Sequences`), what the memory models
  learn from;
- :mod:`~mentaltrack.learners.rollout` -- the forward model trained on
  K-step rollouts of itself, back-propagation through time
  (:class:`RolloutTeacher`, :class:`RolloutModel`);
- :mod:`~mentaltrack.learners.elman` -- an Elman recurrent forward model
  whose hidden state remembers the cups, trained "starting small" or on full
  length (:class:`ElmanNetwork`, :class:`ElmanTeacher`, :class:`ElmanModel`).

The PyTorch modules :class:`ForwardModel` and :class:`InverseModel` are
imported on first use (``mentaltrack.learners.ForwardModel``), so importing
this package does not import PyTorch.
"""

from typing import TYPE_CHECKING, Any

from mentaltrack.learners.curriculum import SCHEDULES as CURRICULUM_SCHEDULES
from mentaltrack.learners.curriculum import StageTraining, train_stages
from mentaltrack.learners.elman import (
    ELMAN_SCHEDULES,
    ElmanModel,
    ElmanNetwork,
    ElmanResult,
    ElmanSpec,
    ElmanTeacher,
    length_schedule,
)
from mentaltrack.learners.experience import (
    Experience,
    ExperienceConfig,
    as_seed_sequences,
    derived_seed,
    gaze_limits,
    generate_experience,
)
from mentaltrack.learners.io import load_pairs, save_pairs
from mentaltrack.learners.models import LearnedPair, rescale_weights
from mentaltrack.learners.networks import ACTIVATIONS, Layout, NetworkSpec, Scaling
from mentaltrack.learners.online import (
    GAZE_CONDITIONS,
    LOCOMOTION_CONDITIONS,
    MATURATION_CURVES,
    Maturation,
    OnlineExperience,
    OnlineLearning,
    OnlineState,
    Sensed,
    Stream,
    World,
    WorldState,
)
from mentaltrack.learners.rollout import RolloutModel, RolloutResult, RolloutTeacher, rollout_loss
from mentaltrack.learners.sequences import Sequences
from mentaltrack.learners.training import (
    DISTAL_ERRORS,
    OPTIMIZERS,
    PHASES,
    PRESETS,
    SCHEDULES,
    STOP_UNITS,
    DistalTeacher,
    PhaseResult,
    StopRule,
    TrainingResult,
)

if TYPE_CHECKING:  # imported on first use at run time (__getattr__): PyTorch is heavy
    from mentaltrack.learners._torch import ForwardModel, InverseModel

__all__ = [
    "ACTIVATIONS",
    "CURRICULUM_SCHEDULES",
    "DISTAL_ERRORS",
    "ELMAN_SCHEDULES",
    "GAZE_CONDITIONS",
    "LOCOMOTION_CONDITIONS",
    "MATURATION_CURVES",
    "OPTIMIZERS",
    "PHASES",
    "PRESETS",
    "SCHEDULES",
    "STOP_UNITS",
    "DistalTeacher",
    "ElmanModel",
    "ElmanNetwork",
    "ElmanResult",
    "ElmanSpec",
    "ElmanTeacher",
    "Experience",
    "ExperienceConfig",
    "ForwardModel",
    "InverseModel",
    "LearnedPair",
    "Layout",
    "Maturation",
    "NetworkSpec",
    "OnlineExperience",
    "OnlineLearning",
    "OnlineState",
    "PhaseResult",
    "RolloutModel",
    "RolloutResult",
    "RolloutTeacher",
    "Scaling",
    "Sensed",
    "Sequences",
    "StageTraining",
    "StopRule",
    "Stream",
    "TrainingResult",
    "World",
    "WorldState",
    "as_seed_sequences",
    "derived_seed",
    "gaze_limits",
    "generate_experience",
    "length_schedule",
    "load_pairs",
    "rescale_weights",
    "rollout_loss",
    "save_pairs",
    "train_stages",
]

_TORCH_NAMES = ("ForwardModel", "InverseModel")


def __getattr__(name: str) -> Any:
    """Import the PyTorch modules on first use."""
    if name in _TORCH_NAMES:
        from mentaltrack.learners import _torch

        return getattr(_torch, name)
    raise AttributeError(f"module 'mentaltrack.learners' has no attribute {name!r}")
