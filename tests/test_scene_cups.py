"""Scenes of any number of cups (``mentaltrack.tasks.Scene``), through the whole pipeline.

Oracles: the geometry's egocentric prediction against the robot model's camera
with the head frozen, and occlusions against ray casting (as for three cups,
now for random layouts of 2 to 6 cups); the paper's preset against the same
cups given as a plain ``Scene`` (the same trips bit for bit); a hand-written
still-head tracker, which must choose exactly the egocentric prediction; and a
four-cup square through ``reproduce`` (train, test, score, figures, folder).
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from test_scene import egocentric_by_camera, frozen_head_states, occluded_by_ray_casting

from mentaltrack import cli
from mentaltrack.dynamics import stage, wrap_angle
from mentaltrack.sensors import Camera
from mentaltrack.tasks import (
    ExperimentConfig,
    Scene,
    ThreeCupsScene,
    TrackerSpec,
    mental_tracking_trip,
    reproduce,
)
from mentaltrack.tasks.scene import default_labels
from mentaltrack.trackers import EKFTracker, TrackerStep

SQUARE = Scene(cups=[[0.25, 0.25], [-0.25, 0.25], [-0.25, -0.25], [0.25, -0.25]], target=1)


@st.composite
def scenes(draw, m_min=2, m_max=6):
    """Random layouts of m cups inside the circle, no two touching."""
    m = draw(st.integers(m_min, m_max))
    radius = draw(st.floats(0.8, 3.0))
    pts = []
    for _ in range(m):
        r = draw(st.floats(0.0, 0.6)) * radius
        a = draw(st.floats(-math.pi, math.pi))
        pts.append([r * math.cos(a), r * math.sin(a)])
    cups = np.array(pts)
    gap = np.linalg.norm(cups[:, None] - cups[None], axis=-1)[np.triu_indices(m, 1)].min()
    assume(gap > 0.05)
    return Scene(cups=cups, target=draw(st.integers(0, m - 1)),
                 cup_radius=draw(st.floats(0.0, 0.45)) * gap, circle_radius=radius,
                 n_locations=draw(st.integers(3, 30)),
                 start_angle=draw(st.floats(-math.pi, math.pi)))


def _tie_free(scene):
    ang = scene.view_angles()
    dist = np.sort(np.abs(wrap_angle(ang - ang[0, scene.target])), axis=-1)
    return bool((dist[:, 1] - dist[:, 0] > 1e-9).all())


# --------------------------------------------------------------- geometry
@given(scene=scenes())
def test_egocentric_prediction_is_what_the_frozen_head_sees(scene):
    assume(_tie_free(scene))
    pred = scene.egocentric_prediction
    assert pred.shape == (scene.n_locations,) and pred[0] == scene.target
    assert set(pred.tolist()) <= set(range(scene.n_cups))
    got = egocentric_by_camera(scene, frozen_head_states(scene), scene.robot_model())
    np.testing.assert_array_equal(got, pred)
    assert scene.egocentric_rate == np.mean(pred == scene.target)


@given(scene=scenes(m_max=5))
def test_occlusions_agree_with_ray_casting(scene):
    got = scene.occluded()
    for k in range(0, scene.n_locations, 3):
        p = scene.locations[k]
        # skip near-grazing lines of sight, where the discretised rays are not an oracle
        d = scene.cups - p
        ang = np.arctan2(d[:, 1], d[:, 0])
        half = np.arcsin(np.clip(scene.cup_radius / np.linalg.norm(d, axis=-1), 0, 1))
        i, j = np.triu_indices(scene.n_cups, 1)
        margin = np.abs(np.abs(wrap_angle(ang[i] - ang[j])) - (half[i] + half[j]))
        assume(margin.min() > 1e-3)
        assert got[k] == occluded_by_ray_casting(scene.cups, scene.cup_radius, p, 20_000)


@given(scene=scenes())
def test_two_crossovers_per_pair_of_cups(scene):
    dirs = scene.occlusion_directions()
    m = scene.n_cups
    assert dirs.shape == (m * (m - 1),)
    assert np.all(np.diff(dirs) >= 0) and dirs[0] >= -math.pi and dirs[-1] < math.pi


def test_the_preset_is_the_same_scene_as_its_cups():
    three = ThreeCupsScene(side=0.6, target=2, n_locations=24)
    plain = Scene(cups=three.cups, labels=("A", "B", "C"), target=2, n_locations=24)
    assert isinstance(three, Scene) and three.n_cups == 3 and three.labels == ("A", "B", "C")
    assert three != plain  # another class, another description
    for attr in ("egocentric_prediction", "locations", "facing"):
        np.testing.assert_array_equal(getattr(three, attr), getattr(plain, attr))
    np.testing.assert_array_equal(three.occluded(), plain.occluded())
    np.testing.assert_array_equal(three.occlusion_directions(), plain.occlusion_directions())
    # the same trip, bit for bit
    camera = Camera(three.robot_model(), three.cup_radius)
    a = mental_tracking_trip(EKFTracker.from_camera(stage(3), camera), three,
                             np.random.default_rng(5))
    b = mental_tracking_trip(EKFTracker.from_camera(stage(3), camera), plain,
                             np.random.default_rng(5))
    assert np.array_equal(a.states, b.states) and np.array_equal(a.chosen, b.chosen)


def test_descriptions_round_trip_and_the_preset_keeps_its_form():
    three = ThreeCupsScene()
    assert three.to_dict() == {"side": 0.5, "cup_radius": 0.04, "cup_height": 0.8,
                               "circle_radius": 1.5, "n_locations": 20,
                               "orientation": math.radians(150.0), "start_angle": -math.pi / 2,
                               "target": 0}
    assert ExperimentConfig().to_dict()["scene"] == three.to_dict()  # config keys unchanged
    for scene in (three, SQUARE, ThreeCupsScene(side=0.7, target=2)):
        back = Scene.from_dict(json.loads(json.dumps(scene.to_dict())))
        assert back == scene and hash(back) == hash(scene) and type(back) is type(scene)
    cfg = ExperimentConfig(scene=SQUARE)
    assert ExperimentConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert cfg.key() != ExperimentConfig().key()
    assert dataclasses.replace(three, side=0.6) == ThreeCupsScene(side=0.6)
    assert repr(SQUARE).startswith("Scene(cups=[[0.25, 0.25], [-0.25, 0.25]")
    with pytest.raises(ValueError, match=r"data has unknown Scene field\(s\) \['side'\]"):
        Scene.from_dict({"cups": [[0, 0], [1, 0]], "side": 1.0, "circle_radius": 2.0})


def test_default_labels():
    assert default_labels(4) == ("A", "B", "C", "D")
    assert default_labels(27)[-1] == "cup26"
    assert SQUARE.labels == ("A", "B", "C", "D")


@pytest.mark.parametrize(
    ("kwargs", "exc", "pattern"),
    [
        ({"cups": [[0.0, 0.0]]}, ValueError, r"^cups must hold at least 2 cups"),
        ({"cups": [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]}, ValueError, r"^cups must have shape"),
        ({"cups": [[0.0, math.nan], [0.3, 0.0]]}, ValueError, r"^cups must be finite"),
        ({"cups": [[0.0, 0.0], [0.05, 0.0]]}, ValueError,
         r"^cup_radius must be < half the smallest distance between cups, 0\.025 m \(cups A "
         r"and B"),
        ({"cups": [[0.0, 0.0], [1.5, 0.0]]}, ValueError, r"^circle_radius must exceed"),
        ({"labels": ("A", "A")}, ValueError, r"^labels must be 2 distinct non-empty names"),
        ({"labels": "AB"}, TypeError, r"^labels must be a sequence of str"),
        ({"target": 2}, ValueError, r"^target must be a cup index in \[0, 2\), got 2"),
        ({"start_angle": 270.0}, ValueError, r"^start_angle .*degrees by mistake"),
    ],
)
def test_scene_rejects_bad_parameters(kwargs, exc, pattern):
    base = {"cups": [[0.3, 0.0], [-0.3, 0.0]]}
    with pytest.raises(exc, match=pattern):
        Scene(**{**base, **kwargs})


@pytest.mark.parametrize(
    ("call", "exc", "pattern"),
    [
        (lambda s: s.view_angles([[0.0, math.nan]]), ValueError, r"^points must be finite"),
        (lambda s: s.view_angles([0.0, 1.0, 2.0]), ValueError, r"^points must have shape"),
        (lambda s: s.view_angles(facing=np.zeros(3)), ValueError,
         r"^facing must have the shape of the viewpoints \(20,\)"),
        (lambda s: s.view_angles(facing=[math.inf] * 20), ValueError, r"^facing must be finite"),
        (lambda s: s.cup_ranges("x"), TypeError, r"^points must be a real array"),
        (lambda s: s.occluded([[math.nan, 0.0]]), ValueError, r"^points must be finite"),
        (lambda s: s.robot_model({"dt": 0.1}), TypeError, r"^params must be a RobotParams"),
        (lambda s: s.circle_locomotion(10, 0.1, "fast"), TypeError, r"^params must be a Robot"),
        (lambda s: s.rest_state(20), ValueError, r"^location must be in \[0, 20\)"),
    ],
)
def test_scene_methods_check_their_inputs(call, exc, pattern):
    """Issue 12 item 10: NaN passed through, shapes gave NumPy's broadcasting errors."""
    for scene in (ThreeCupsScene(), SQUARE):
        with pytest.raises(exc, match=pattern):
            call(scene)


def test_landmark_is_checked_against_the_scene():
    ExperimentConfig(scene=SQUARE, landmark=3)
    with pytest.raises(ValueError, match=r"landmark must be None or a cup index in \[0, 3\)"):
        ExperimentConfig(landmark=3)


# ------------------------------------------------------- the whole pipeline
@dataclasses.dataclass(frozen=True)
class StillHead:
    abilities: object
    name: str = "still"

    def reset(self, observation, joints, target):
        return np.array(observation.bearing)

    def step(self, state, efference_copy, observation):
        return TrackerStep(state=state, gaze_rate=0.0, joint_rates=np.zeros(2), belief=state)


def build_still(ctx):
    return StillHead(ctx.abilities)


@pytest.fixture(scope="module")
def square_run(tmp_path_factory):
    """The four-cup square through reproduce: training, trips, scoring, figures, folder."""
    out = tmp_path_factory.mktemp("square")
    cfg = ExperimentConfig.quick(scene=SQUARE, trackers=("learned", "ekf", "mpc", "still"))
    return out, reproduce(cfg, out, specs={"still": TrackerSpec("still", build_still)}, n_jobs=1)


def test_four_cups_through_reproduce(square_run):
    out, result = square_run
    m, n = SQUARE.n_cups, SQUARE.n_locations
    for rec in result.records:
        assert rec.view.shape == (n, m) and rec.belief.shape == (n, m)
        assert rec.chosen.min() >= 0 and rec.chosen.max() < m
    assert next(r for r in result.records if r.tracker == "learned").training is not None
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scene"]["labels"] == ["A", "B", "C", "D"]
    assert len(summary["scene"]["cups"]) == 4
    for name in result.config.trackers:
        for k in (1, 2, 3):
            s = summary["trackers"][name][f"stage{k}"]
            assert sum(s[f"p_{lab}"] for lab in "ABCD") == pytest.approx(1.0)
    assert {"figure5.png", "figure6.png", "figure7.png", "trackers.png", "choices.csv"} <= {
        p.name for p in out.iterdir()}
    rows = (out / "choices.csv").read_text().splitlines()
    assert len(rows) == 1 + 4 * 3 * result.config.runs * n
    # the still head chooses exactly the egocentric prediction in every stage (its oracle)
    for k in (1, 2, 3):
        assert np.array_equal(result.chosen("still", k),
                              np.tile(SQUARE.egocentric_prediction, (result.config.runs, 1)))
    # the EKF with an efference copy (stage 3) is allocentric, without (stages 1-2) not
    ekf = result.summaries["ekf"]
    assert ekf[3].correct.mean >= 0.9 > SQUARE.egocentric_rate + 0.5
    assert ekf[1].correct.mean <= SQUARE.egocentric_rate + 0.1


def test_learned_networks_follow_the_number_of_cups():
    """m bearings + (v, omega) + u_v in, m out; trained to centre the scene's target."""
    from mentaltrack.tasks.config import run_seed, stage_abilities
    from mentaltrack.tasks.registry import TrainContext, tracker_specs

    cfg = ExperimentConfig.quick(scene=SQUARE)
    ctx = TrainContext(cfg, stage_abilities(cfg, 3), 3, (0,),
                       (run_seed(cfg, "learned", 3, 0, purpose="train"),), None, {})
    (trained,) = tracker_specs()["learned"].train(ctx)
    pair = trained.model
    assert pair.n_cups == 4 and pair.target == SQUARE.target
    assert pair.spec.forward_layout.n_in == 4 + 3 and pair.spec.forward_layout.n_out == 4
    assert pair.spec.inverse_layout.n_in == 4 + 2


def test_the_cli_takes_a_scene_file(tmp_path, capsys):
    path = tmp_path / "square.json"
    path.write_text(json.dumps(SQUARE.to_dict()))
    out = tmp_path / "out"
    code = cli.main(["reproduce", "--quick", "--trackers", "ekf", "--runs", "1", "--scene",
                     str(path), "--out", str(out), "--no-progress"])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scene"]["labels"] == ["A", "B", "C", "D"]
    assert summary["config"]["scene"] == SQUARE.to_dict()
    capsys.readouterr()
    for text, pattern in (
        ('{"cups": [[0, 0]]}', "cups must hold at least 2 cups"),
        ("not json", "is not JSON"),
        ('{"cups": [[0.3, 0], [-0.3, 0]], "colour": "red"}', "unknown Scene field"),
        ('{"cups": [[0.3, 0], [-0.3, 0]], "circle_radius": 4.0}', "bad configuration: "
                                                                  "steps_per_location=10"),
    ):
        path.write_text(text)
        bad = tmp_path / "bad"
        assert cli.main(["reproduce", "--quick", "--scene", str(path), "--out", str(bad)]) == 2
        err = capsys.readouterr().err
        assert pattern in err and err.count("\n") == 1 and not bad.exists()
    assert cli.main(["reproduce", "--scene", str(tmp_path / "none.json"), "--out", str(bad)]) == 2
    assert "cannot read" in capsys.readouterr().err
