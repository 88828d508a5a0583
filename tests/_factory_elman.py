"""Factory of Elman mental trackers for the tracker conformance suite.

``make(stage)`` returns a :class:`mentaltrack.trackers.ElmanTracker` on a
random Elman network (its context weights non-zero, so the hidden state
matters) and the random one-step networks of that stage: the suite checks the
protocol, not the accuracy (``tests/test_learners_memory.py`` and the
occlusion tests check what the networks compute).
"""

from __future__ import annotations

import math

import numpy as np

from mentaltrack.dynamics import RobotParams
from mentaltrack.dynamics import stage as stage_abilities
from mentaltrack.learners import (
    ElmanModel,
    ElmanNetwork,
    ElmanSpec,
    LearnedPair,
    NetworkSpec,
    Scaling,
)
from mentaltrack.trackers import ElmanTracker, MentalTracker

NAME = "elman"


def make(stage: int) -> MentalTracker:
    """The Elman tracker of one developmental stage (random networks, seeded).

    Parameters
    ----------
    stage : int
        1, 2 or 3.

    Returns
    -------
    MentalTracker
        An :class:`ElmanTracker`.
    """
    g = np.random.default_rng(100 + stage)
    params = RobotParams()
    spec = NetworkSpec(residual=False, shortcut=False)
    scaling = Scaling.from_limits(3, params, math.radians(48.8), residual=False)
    pair = LearnedPair(spec, spec.forward_layout.init(g), spec.inverse_layout.init(g), scaling,
                       stage_abilities(stage))
    espec = ElmanSpec(hidden=8)
    net = ElmanNetwork(espec, espec.init(g), scaling)
    return ElmanTracker(ElmanModel(pair, net), params=params)
