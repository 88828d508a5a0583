"""The null tracker ``still``: exactly egocentric without vision, in every stage.

Oracle: the scene's geometry. A head that never moves relative to the body
chooses, at every location where no cup hides another, the egocentric
prediction computed from the scene alone (ThreeCupsScene.egocentric_prediction).
"""

from __future__ import annotations

import numpy as np
import pytest

from mentaltrack.dynamics import stage
from mentaltrack.tasks import ThreeCupsScene, mental_tracking_trip
from mentaltrack.tasks.config import ExperimentConfig
from mentaltrack.tasks.experiment import run_experiment
from mentaltrack.trackers import StillTracker

SCENE = ThreeCupsScene()


@pytest.mark.parametrize("k", [1, 2, 3])
def test_still_is_exactly_egocentric_where_no_cup_hides_another(k):
    trip = mental_tracking_trip(StillTracker(stage(k)), SCENE, np.random.default_rng(k))
    keep = ~SCENE.occluded()
    np.testing.assert_array_equal(trip.chosen[keep], SCENE.egocentric_prediction[keep])
    np.testing.assert_array_equal(trip.gaze_rates, 0.0)
    assert (trip.beliefs == trip.beliefs[0]).all()  # its belief never changes


def test_still_is_a_library_tracker_run_by_default():
    cfg = ExperimentConfig(runs=3, trackers=("still",))
    assert "still" in ExperimentConfig().trackers
    res = run_experiment(cfg, n_jobs=1)
    for k in (1, 2, 3):
        s = res.summaries["still"][k]
        assert s.agree_egocentric.mean == 1.0
        assert s.correct.mean == pytest.approx(SCENE.egocentric_rate)
        # an interval, not a point: every run agrees, yet 14 locations are a sample
        assert s.agree_egocentric.low < 0.85 < s.agree_egocentric.high == 1.0


def test_still_checks_its_arguments():
    with pytest.raises(TypeError, match="abilities"):
        StillTracker("stage 1")
    t = StillTracker(stage(1))
    with pytest.raises(TypeError, match="observation"):
        t.reset("frame", np.zeros(2), 0)
