"""Factory of learned mental trackers for the tracker conformance suite.

``make(stage)`` returns a :class:`mentaltrack.trackers.LearnedTracker` whose
networks were trained for that stage on a small experience (one seed, the
three stages in one batch, a reduced step budget: a few seconds, once per
session). The conformance suite checks the protocol, not the accuracy; the
accuracy is checked in ``tests/test_learners_accuracy.py`` and the benchmark.
"""

from __future__ import annotations

import functools

from mentaltrack.learners import DistalTeacher, ExperienceConfig, StopRule, train_stages
from mentaltrack.tasks import ThreeCupsScene
from mentaltrack.trackers import LearnedTracker, MentalTracker

NAME = "learned"


@functools.cache
def trained_pairs() -> dict:
    """The networks of stages 1-3 for seed 0, trained once per session.

    Returns
    -------
    dict of int to LearnedPair
    """
    model = ThreeCupsScene().robot_model()
    teacher = DistalTeacher(forward_stop=StopRule(max_steps=8000, units="scaled"),
                            inverse_stop=StopRule(max_steps=4000, units="scaled"))
    out = train_stages(model, [0], stages=(1, 2, 3), schedule="independent", teacher=teacher,
                       config=ExperienceConfig(n_episodes=8, n_steps=500))
    return {k: out.pairs[k][0] for k in (1, 2, 3)}


def make(stage: int) -> MentalTracker:
    """The learned tracker of one developmental stage.

    Parameters
    ----------
    stage : int
        1, 2 or 3.

    Returns
    -------
    MentalTracker
        A :class:`LearnedTracker` on networks trained in that stage.
    """
    return LearnedTracker(trained_pairs()[stage])
