"""Long occlusions (``mentaltrack.tasks.occlusion``).

Oracles and invariances:

- the first loop of a blind trip of several loops is the test trip, choice
  for choice (the same closed loop and the same noise), and the sweep's first
  loop is ``run_experiment``'s stage-3 record;
- the EKF's bearing standard deviation is the Monte Carlo spread of the
  bearing under its covariance, and its belief error stays within its
  predicted 95% band about as often as a calibrated band does;
- the null tracker is egocentric at every loop: its correct rate is the
  geometry's egocentric rule, whatever the blind time;
- a random path is seeded, within the robot's limits, away from the cups;
- the sweep is resumable, a damaged record is recomputed with a warning, and
  bad arguments are refused before any work.
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from mentaltrack.dynamics import RobotParams, base_frame, stage
from mentaltrack.sensors import Camera
from mentaltrack.tasks import ExperimentConfig, ThreeCupsScene, mental_tracking_trip
from mentaltrack.tasks.experiment import run_experiment
from mentaltrack.tasks.occlusion import (
    BAND_Z,
    OcclusionRecord,
    blind_loops,
    random_path,
    random_path_trip,
    run_occlusion,
)
from mentaltrack.tasks.store import DamagedFileWarning
from mentaltrack.trackers import EKFState, EKFTracker, StillTracker

SCENE = ThreeCupsScene()
PARAMS = RobotParams()


def _ekf() -> EKFTracker:
    return EKFTracker.from_camera(stage(3), Camera(SCENE.robot_model(PARAMS), SCENE.cup_radius))


@pytest.mark.parametrize("make", [_ekf, lambda: StillTracker(stage(3))])
def test_the_first_loop_is_the_test_trip(make):
    one = mental_tracking_trip(make(), SCENE, np.random.default_rng(5), steps_per_location=10)
    many = blind_loops(make(), SCENE, np.random.default_rng(5), loops=3, steps_per_location=10)
    n = SCENE.n_locations
    assert many.chosen.shape == (3 * n,) and many.target_error.shape == (3 * n * 10 + 1,)
    np.testing.assert_array_equal(many.chosen[:n], one.chosen)
    true = SCENE.robot_model(PARAMS).bearing(one.states)[:, SCENE.target]
    np.testing.assert_array_equal(many.target_error[: len(true)],
                                  (one.beliefs[:, SCENE.target] - true + math.pi)
                                  % (2 * math.pi) - math.pi)
    assert many.blind.all()


def test_bearing_std_is_the_spread_of_the_bearing_under_the_covariance():
    g = np.random.default_rng(1)
    mean = g.normal(0.0, 1.5, 6)
    a = g.normal(size=(6, 6))
    cov = (a @ a.T + np.eye(6)) * 1e-6
    state = EKFState(mean, cov, np.array([0.4, -0.2]), 0)
    draws = g.multivariate_normal(mean, cov, 20000)
    bearings = np.array([base_frame.hx(x, state.gaze_in_body)[:3] for x in draws])
    np.testing.assert_allclose(state.bearing_std(), bearings.std(axis=0), rtol=0.03)
    at_camera = EKFState(np.r_[0.0, 0.0, mean[2:]], cov, np.zeros(2), 0)
    assert math.isinf(at_camera.bearing_std()[0])


def test_the_ekf_band_grows_and_holds_its_belief_error():
    errs, bands = [], []
    for seed in range(6):
        trip = blind_loops(_ekf(), SCENE, np.random.default_rng(seed), loops=2,
                           steps_per_location=10)
        assert trip.band is not None and (trip.band > 0).all()
        errs.append(np.abs(trip.target_error[1:]))
        bands.append(trip.band)
    band = np.median(bands, axis=0)
    assert band[-1] > 2 * band[0]  # dead reckoning: the band widens with the blind time
    inside = float(np.mean(np.array(errs) <= np.array(bands)))
    assert 0.8 <= inside <= 1.0, inside  # about 95%: the band is the EKF's calibrated spread
    assert blind_loops(StillTracker(stage(3)), SCENE, np.random.default_rng(0), loops=1,
                       steps_per_location=10).band is None


def test_random_paths_are_seeded_within_limits_and_away_from_the_cups():
    a = random_path(SCENE, np.random.default_rng(3), segments=3)
    b = random_path(SCENE, np.random.default_rng(3), segments=3)
    np.testing.assert_array_equal(a.locomotion, b.locomotion)
    assert not np.array_equal(a.locomotion, random_path(SCENE, np.random.default_rng(4),
                                                        segments=3).locomotion)
    assert (np.abs(a.locomotion[:, 0]) <= PARAMS.v_max).all()
    assert (np.abs(a.locomotion[:, 1]) <= PARAMS.omega_max).all()
    assert a.segments.shape == (3, 2) and a.segments[0, 0] == 0
    for first, end in a.segments:
        assert not a.vision[first:end].any()
        assert 200 <= end - first <= 600  # 20-60 s at dt = 0.1 s
    assert a.vision[a.segments[0, 1] : a.segments[1, 0]].all()
    model = SCENE.robot_model(PARAMS)
    x = SCENE.start_state()
    r = []
    for u in a.locomotion:
        x = model.f(x, np.r_[u, 0.0, 0.0, 0.0])
        r.append(math.hypot(*(x[:2] - SCENE.cups.mean(axis=0))))
    assert 0.9 < min(r) and max(r) < 2.1
    with pytest.raises(ValueError, match="radius_range"):
        random_path(SCENE, np.random.default_rng(0), radius_range=(0.2, 1.0))
    with pytest.raises(ValueError, match="speed_range"):
        random_path(SCENE, np.random.default_rng(0), speed_range=(0.1, 5.0))
    with pytest.raises(TypeError, match="blind_seconds"):
        random_path(SCENE, np.random.default_rng(0), blind_seconds=3.0)


def test_a_random_path_trip_chooses_at_the_end_of_each_blind_segment():
    hits = []
    for seed in range(3):
        path = random_path(SCENE, np.random.default_rng(seed), segments=3,
                           blind_seconds=(10.0, 20.0))
        trip = random_path_trip(_ekf(), SCENE, path, np.random.default_rng(seed + 10))
        np.testing.assert_array_equal(trip.choice_steps, path.choice_steps)
        np.testing.assert_array_equal(trip.blind, ~path.vision)
        hits += (trip.chosen == SCENE.target).tolist()
        # with the cups seen again the EKF corrects its belief: small at each glimpse's end
        for (_, end), (nxt, _) in zip(path.segments[:-1], path.segments[1:], strict=True):
            assert abs(trip.target_error[nxt]) < abs(trip.target_error[end]) + 0.01
    assert np.mean(hits) >= 0.8
    with pytest.raises(TypeError, match="path"):
        random_path_trip(_ekf(), SCENE, "a path", np.random.default_rng(0))


# ------------------------------------------------------------------ the sweep
def _config(**changes) -> ExperimentConfig:
    return ExperimentConfig.quick(**{"trackers": ("still", "ekf"), **changes})


def test_the_sweeps_first_loop_is_the_experiments_stage_3(tmp_path):
    cfg = _config(trackers=("learned", "still", "ekf"))
    occ = run_occlusion(cfg, tmp_path, loops=(1, 2), n_jobs=1)
    models = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "models").rglob("*.npz")}
    assert {f"learned-model-stage{s}-run{r}.npz" for s in (1, 2, 3) for r in (0, 1)} == set(
        models)
    exp = run_experiment(cfg.replace(stages=(3,)), tmp_path, n_jobs=1)
    # the experiment found the trained models the occlusion stored, and trained nothing
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "models").rglob("*.npz")} == models
    n = cfg.scene.n_locations
    for name in cfg.trackers:
        for r in range(cfg.runs):
            np.testing.assert_array_equal(occ.record(name, r).chosen[:n],
                                          exp.record(name, 3, r).chosen)
        assert occ.summaries[name].correct[0].mean == exp.summaries[name][3].correct.mean


def test_the_null_tracker_is_the_egocentric_rule_at_every_loop():
    res = run_occlusion(_config(), loops=(1, 2, 3), n_jobs=1)
    scene = res.config.scene
    keep = ~scene.occluded()
    ego = float(np.mean(scene.egocentric_prediction[keep] == scene.target))
    s = res.summaries["still"]
    assert [r.mean for r in s.correct_unoccluded] == [ego] * 3
    assert [r.mean for r in s.correct] == [scene.egocentric_rate] * 3
    e = res.summaries["ekf"]
    assert e.belief_error_median[0] < e.belief_error_median[-1] < 5.0
    # with vision during the move the null tracker still holds its head: still egocentric;
    # the EKF tracks what it sees
    assert s.seen_correct.mean == scene.egocentric_rate and e.seen_correct.mean >= 0.9
    assert s.memory is None
    assert len(res.ekf_band) == 3 and res.ekf_band[0] < res.ekf_band[-1]


def test_the_sweep_resumes_and_recomputes_a_damaged_record(tmp_path):
    cfg = _config(trackers=("still",))
    first = run_occlusion(cfg, tmp_path, loops=(1, 2), n_jobs=1)
    assert set(first.computed) == {("still", 0), ("still", 1), ("ekf", 0), ("ekf", 1)}
    again = run_occlusion(cfg, tmp_path, loops=(1, 2), n_jobs=1)
    assert again.computed == () and list(again.summaries) == ["still"]
    path = next(tmp_path.rglob("still-occlusion-run1.json"))
    doc = json.loads(path.read_text())
    doc["content"]["chosen"][0] = 2
    path.write_text(json.dumps(doc))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        third = run_occlusion(cfg, tmp_path, loops=(1, 2), n_jobs=1)
    assert any(issubclass(w.category, DamagedFileWarning) for w in caught)
    assert third.computed == (("still", 1),)
    for a, b in zip(first.records, third.records, strict=True):
        assert a.to_dict() == b.to_dict()
    # another number of loops is another trip: its own records
    assert len(run_occlusion(cfg, tmp_path, loops=(1,), n_jobs=1).computed) == 4


def test_outputs_follow_the_documented_format(tmp_path):
    from mentaltrack.tasks.occlusion import occlusion

    res = occlusion(_config(), tmp_path / "o", loops=(1, 2), n_jobs=1)
    data = json.loads((tmp_path / "o" / "occlusion.json").read_text())
    assert set(data) >= {"loops", "trackers", "ekf_band_deg", "config", "seconds"}
    assert data["loops"] == [1, 2] and len(data["ekf_band_deg"]) == 2
    for name in ("still", "ekf"):
        t = data["trackers"][name]
        assert set(t["correct"]) == {"mean", "lo", "hi"} and len(t["correct"]["mean"]) == 2
        assert set(t["belief_error_deg"]) == {"median", "p90"} and t["runs"] == 2
        assert set(t["with_vision"]) == {"correct", "correct_unoccluded"}
        for lo, m, hi in zip(t["correct"]["lo"], t["correct"]["mean"], t["correct"]["hi"],
                             strict=True):
            assert 0 <= lo <= m <= hi <= 1
    assert data["seconds"] >= res.seconds
    rows = (tmp_path / "o" / "occlusion.csv").read_text().splitlines()
    assert rows[0].startswith("tracker,run,vision,loop,location,step")
    assert len(rows) == 1 + 2 * 2 * (2 + 1) * res.config.scene.n_locations
    assert (tmp_path / "o" / "occlusion.png").stat().st_size > 10_000
    assert (tmp_path / "o" / "occlusion.manifest.json").is_file()


@pytest.mark.parametrize("loops,error", [((0,), ValueError), ((1, 1), ValueError),
                                         ("1,2", TypeError), ((), ValueError),
                                         ((1.5,), TypeError)])
def test_bad_loops_are_refused_before_any_work(tmp_path, loops, error):
    with pytest.raises(error, match="loops"):
        run_occlusion(_config(), tmp_path / "never", loops=loops)
    assert not (tmp_path / "never").exists()


def test_records_are_checked_against_their_trip():
    rec = OcclusionRecord("ekf", 0, 1, np.zeros(20, np.int64), np.zeros(201), np.ones(200), 0,
                          np.zeros(20, np.int64))
    d = rec.to_dict()
    assert OcclusionRecord.from_dict(d, n_choices=20, n_steps=200, n_cups=3).to_dict() == d
    for field, value in [("chosen", [0] * 19), ("chosen", [3] * 20),
                         ("target_error", [0.0] * 200), ("band", [-1.0] * 200),
                         ("run", -1), ("training", 3), ("seen_chosen", [0] * 19)]:
        with pytest.raises(ValueError, match="record"):
            OcclusionRecord.from_dict({**d, field: value}, n_choices=20, n_steps=200, n_cups=3)
    assert BAND_Z == pytest.approx(1.96, abs=1e-3)
