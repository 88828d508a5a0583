"""Oracle tests of the three-cups scene (``mentaltrack.tasks.scene``).

The egocentric predictions and occlusions are derived a second way here: by
driving the robot model round the circle with its head frozen and reading the
camera's bearings, and by casting rays against the cups' discs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from mentaltrack.dynamics import PAN, PX, PY, THETA, TURRET, RobotModel, RobotParams, wrap_angle
from mentaltrack.tasks import CUP_LABELS, ThreeCupsScene

STEPS = 15


# ------------------------------------------------------------------ helpers


def simulate_frozen_head(scene, steps_per_location=STEPS, params=None):
    """Drive the robot round the circle from the start state, head frozen.

    Returns the simulated states at every test location, shape (n, 6), and the
    model used.
    """
    model = scene.robot_model(params)
    u_m = scene.circle_locomotion(steps_per_location, model.dt)
    u = np.zeros((u_m.shape[0], 5))
    u[:, :2] = u_m  # no turret, pan or tilt motion
    xs, _ = model.simulate(scene.start_state(), u)
    return xs[::steps_per_location][: scene.n_locations], model


def egocentric_by_camera(scene, xs, model):
    """At each location, the cup nearest the centre of view (smallest |bearing|)."""
    return np.argmin(np.abs(model.bearing(xs)), axis=-1)


def frozen_head_states(scene):
    """States at every location with the pan held at its start value (no simulation)."""
    pan0 = scene.start_state()[PAN]
    xs = np.stack([scene.rest_state(k) for k in range(scene.n_locations)])
    xs[:, PAN] = pan0
    return xs


def occluded_by_ray_casting(cups, radius, point, n_rays=100_000):
    """Whether some ray from ``point`` passes through two cups' discs."""
    phi = np.linspace(-math.pi, math.pi, n_rays, endpoint=False)
    dirs = np.stack([np.cos(phi), np.sin(phi)], -1)
    rel = cups - point
    along = dirs @ rel.T
    perp = np.abs(dirs[:, :1] * rel[:, 1] - dirs[:, 1:] * rel[:, 0])
    hit = (along > 0) & (perp <= radius)
    return bool((hit.sum(axis=1) >= 2).any())


geometries = st.builds(
    lambda side, frac, gap, n, o, s0, t: ThreeCupsScene(
        side=side,
        cup_radius=frac * side,
        circle_radius=side / math.sqrt(3.0) + frac * side + gap,
        n_locations=n,
        orientation=o,
        start_angle=s0,
        target=t,
    ),
    side=st.floats(0.1, 2.0),
    frac=st.floats(0.0, 0.3),
    gap=st.floats(0.05, 5.0),
    n=st.integers(3, 40),
    o=st.floats(-math.pi, math.pi),
    s0=st.floats(-math.pi, math.pi),
    t=st.integers(0, 2),
)


def _tie_free(scene):
    """True when no egocentric choice is a near tie (so argmin is well defined)."""
    ang = scene.view_angles()
    dist = np.sort(np.abs(wrap_angle(ang - ang[0, scene.target])), axis=-1)
    return bool((dist[:, 1] - dist[:, 0] > 1e-9).all())


# ------------------------------------------------------------ geometry


@given(scene=geometries)
def test_cups_and_locations_geometry(scene):
    c = scene.cups
    assert c.shape == (3, 2)
    d = np.linalg.norm(c[:, None] - c[None], axis=-1)
    np.testing.assert_allclose(d[np.triu_indices(3, 1)], scene.side, rtol=1e-12)
    np.testing.assert_allclose(c.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(math.atan2(c[0, 1], c[0, 0]) - scene.orientation), 0.0,
                               atol=1e-12)
    e1, e2 = c[1] - c[0], c[2] - c[0]
    assert e1[0] * e2[1] - e1[1] * e2[0] > 0  # counter-clockwise order
    p = scene.locations
    assert p.shape == (scene.n_locations, 2)
    np.testing.assert_allclose(np.linalg.norm(p, axis=-1), scene.circle_radius, rtol=1e-12)
    ang = np.arctan2(p[:, 1], p[:, 0])
    steps = wrap_angle(np.diff(np.r_[ang, ang[0]]))
    np.testing.assert_allclose(steps, 2 * math.pi / scene.n_locations, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(ang[0] - scene.start_angle), 0.0, atol=1e-12)


def test_default_scene_layout():
    """Defaults: start south of the table; B in front, A (the target) leftmost."""
    scene = ThreeCupsScene()
    assert CUP_LABELS == ("A", "B", "C") and scene.target == 0 and scene.n_locations == 20
    model = scene.robot_model()
    x0 = scene.rest_state(0)
    np.testing.assert_allclose(x0[:2], [0.0, -scene.circle_radius], atol=1e-12)
    np.testing.assert_allclose(model.gaze_direction(x0), math.pi / 2, atol=1e-12)  # north
    b, r = model.bearing(x0), model.range(x0)
    assert np.argmin(r) == 1
    assert np.argmin(b) == scene.target  # leftmost: bearings are positive to the right
    assert b[0] < 0 < b[2]


@given(scene=geometries, k=st.integers(0, 39))
def test_rest_state_faces_the_centre_and_start_state_centres_the_target(scene, k):
    k = k % scene.n_locations
    centre = RobotModel(RobotParams(), [[0.0, 0.0]])
    x = scene.rest_state(k)
    np.testing.assert_allclose(centre.bearing(x), 0.0, atol=1e-9)
    np.testing.assert_allclose(x[:2], scene.locations[k], atol=1e-12)
    model = scene.robot_model()
    # the bearings at rest are the scene's view angles
    np.testing.assert_allclose(
        wrap_angle(model.bearing(x) - scene.view_angles()[k]), 0.0, atol=1e-9
    )
    np.testing.assert_allclose(model.range(x), scene.cup_ranges()[k], atol=1e-12)
    x0 = scene.start_state()
    np.testing.assert_allclose(model.bearing(x0)[scene.target], 0.0, atol=1e-12)


# ----------------------------------------------------------- occlusion


def test_default_geometry_has_six_occlusion_directions_where_two_cups_line_up():
    scene = ThreeCupsScene()
    dirs = scene.occlusion_directions()
    assert dirs.shape == (6,)
    assert np.all(np.diff(dirs) > 0) and dirs[0] >= -math.pi and dirs[-1] < math.pi
    model = scene.robot_model()
    for a in dirs:
        x = np.zeros(6)
        x[:2] = scene.circle_radius * np.array([math.cos(a), math.sin(a)])
        x[THETA] = a + math.pi  # look at the centre
        b = model.bearing(x)
        seps = [abs(wrap_angle(b[i] - b[j])) for i, j in ((0, 1), (0, 2), (1, 2))]
        assert min(seps) < 1e-9  # two cup centres exactly behind one another
        assert sorted(seps)[1] > 1e-3  # and only two
    # the triangle's 3-fold symmetry: rotating the directions by 120 deg maps the set to itself
    turned = np.sort(wrap_angle(dirs + 2 * math.pi / 3))
    np.testing.assert_allclose(turned, dirs, atol=1e-12)


@given(scene=geometries)
def test_six_occlusion_directions_for_any_triangle_inside_the_circle(scene):
    dirs = scene.occlusion_directions()
    assert dirs.shape == (6,)
    c, R = scene.cups, scene.circle_radius
    for a in dirs:
        p = R * np.array([math.cos(a), math.sin(a)])
        cross = []
        for i, j in ((0, 1), (0, 2), (1, 2)):
            (ax, ay), (bx, by) = c[i] - p, c[j] - p
            cross.append(abs(ax * by - ay * bx))
        assert min(cross) < 1e-9 * max(1.0, R * R)


def test_default_occluded_locations_are_those_nearest_the_occlusion_directions():
    scene = ThreeCupsScene()
    occ = scene.occluded()
    assert occ.shape == (20,) and occ.dtype == bool
    assert occ.sum() == 6
    loc_ang = scene.location_angles
    nearest = {
        int(np.argmin(np.abs(wrap_angle(loc_ang - a)))) for a in scene.occlusion_directions()
    }
    assert set(np.flatnonzero(occ)) == nearest
    # second, independent derivation: cast rays against the cups' discs
    by_rays = [occluded_by_ray_casting(scene.cups, scene.cup_radius, p) for p in scene.locations]
    np.testing.assert_array_equal(occ, by_rays)


@pytest.mark.parametrize("cup_radius", (0.0, 0.01, 0.1, 0.2))
def test_occlusion_grows_with_cup_radius_as_ray_casting_says(cup_radius):
    scene = ThreeCupsScene(cup_radius=cup_radius)
    by_rays = [occluded_by_ray_casting(scene.cups, cup_radius, p) for p in scene.locations]
    if cup_radius == 0.0:
        assert not any(by_rays)
    np.testing.assert_array_equal(scene.occluded(), by_rays)


def test_occlusion_is_monotone_in_cup_radius():
    prev = np.zeros(20, dtype=bool)
    for rc in (0.0, 0.02, 0.04, 0.08, 0.12, 0.2):
        occ = ThreeCupsScene(cup_radius=rc).occluded()
        assert np.all(occ >= prev)
        prev = occ
    assert prev.all() or prev.sum() > 6


# ------------------------------------------------ egocentric predictions


def test_default_egocentric_rate_by_simulating_the_robot():
    scene = ThreeCupsScene()
    xs, model = simulate_frozen_head(scene)
    # the locomotion keeps the base on the circle and lands on every test location
    np.testing.assert_allclose(xs[:, [PX, PY]], scene.locations, atol=1e-9)
    np.testing.assert_allclose(xs[:, TURRET], scene.rest_state(0)[TURRET], atol=0)
    chosen = egocentric_by_camera(scene, xs, model)
    assert chosen[0] == scene.target
    np.testing.assert_array_equal(scene.egocentric_prediction, chosen)
    rate = float(np.mean(chosen == scene.target))
    assert scene.egocentric_rate == rate
    # cross-check of the computed value with the paper's "7 of 20"
    assert np.sum(chosen == scene.target) == 7 and scene.n_locations == 20


def test_simulated_predictions_do_not_depend_on_the_control_step():
    scene = ThreeCupsScene(side=0.7, circle_radius=2.0, orientation=0.4, target=2)
    # (circle_locomotion does not know the robot's limits: keep v within v_max, else the
    # speed saturates and the base leaves the circle)
    fast = RobotParams(dt=0.25, v_max=1.0)
    assert scene.circle_locomotion(4, fast.dt)[0, 0] < fast.v_max
    a, model_a = simulate_frozen_head(scene, 4, fast)
    b, model_b = simulate_frozen_head(scene, 31, RobotParams(dt=0.05))
    np.testing.assert_allclose(a[:, :2], scene.locations, atol=1e-9)
    np.testing.assert_allclose(a[:, :2], b[:, :2], atol=1e-9)
    np.testing.assert_array_equal(
        egocentric_by_camera(scene, a, model_a), scene.egocentric_prediction
    )
    np.testing.assert_array_equal(
        egocentric_by_camera(scene, b, model_b), scene.egocentric_prediction
    )


@given(scene=geometries)
def test_egocentric_prediction_properties(scene):
    assume(_tie_free(scene))
    pred = scene.egocentric_prediction
    n = scene.n_locations
    assert pred.shape == (n,) and set(np.unique(pred)) <= {0, 1, 2}
    assert pred[0] == scene.target
    rate = scene.egocentric_rate
    assert 0.0 < rate <= 1.0
    assert rate == np.sum(pred == scene.target) / n
    np.testing.assert_array_equal(scene.allocentric_prediction, np.full(n, scene.target))
    # second derivation: the camera of the model with the head frozen
    model = scene.robot_model()
    np.testing.assert_array_equal(
        egocentric_by_camera(scene, frozen_head_states(scene), model), pred
    )


@given(scene=geometries, m=st.integers(1, 13))
def test_rate_is_one_third_when_locations_share_the_triangle_symmetry(scene, m):
    """With n = 3 m locations, location k + m sees the view of k with cups relabelled
    i -> i + 1, so exactly one location of each such triple picks the target."""
    scene = ThreeCupsScene(
        side=scene.side, cup_radius=scene.cup_radius, circle_radius=scene.circle_radius,
        n_locations=3 * m, orientation=scene.orientation, start_angle=scene.start_angle,
        target=scene.target,
    )
    assume(_tie_free(scene))
    pred = scene.egocentric_prediction
    np.testing.assert_array_equal(pred[m:], (pred[:-m] + 1) % 3)
    assert scene.egocentric_rate == pytest.approx(1.0 / 3.0, abs=1e-15)
    occ = scene.occluded()
    np.testing.assert_array_equal(occ[m:], occ[:-m])


def test_default_scene_with_21_locations_has_rate_one_third():
    assert ThreeCupsScene().egocentric_rate != ThreeCupsScene(n_locations=21).egocentric_rate
    assert ThreeCupsScene(n_locations=21).egocentric_rate == pytest.approx(1 / 3, abs=1e-15)


@given(scene=geometries, beta=st.floats(-math.pi, math.pi), scale=st.floats(0.2, 5.0))
def test_predictions_are_invariant_to_rotation_and_scale(scene, beta, scale):
    assume(_tie_free(scene))
    turned = ThreeCupsScene(
        side=scene.side * scale, cup_radius=scene.cup_radius * scale,
        circle_radius=scene.circle_radius * scale, n_locations=scene.n_locations,
        orientation=scene.orientation + beta, start_angle=scene.start_angle + beta,
        target=scene.target, cup_height=scene.cup_height,
    )
    np.testing.assert_array_equal(turned.egocentric_prediction, scene.egocentric_prediction)
    np.testing.assert_allclose(wrap_angle(turned.view_angles() - scene.view_angles()), 0.0,
                               atol=1e-9)


@given(scene=geometries)
def test_relabelling_the_target_rotates_the_predictions(scene):
    """Target t with cups at o + 120 i is the target-0 scene with cups at o + 120 t, relabelled."""
    t = scene.target
    base = ThreeCupsScene(
        side=scene.side, cup_radius=scene.cup_radius, circle_radius=scene.circle_radius,
        n_locations=scene.n_locations,
        orientation=float(wrap_angle(scene.orientation + 2 * math.pi * t / 3)),  # within one turn
        start_angle=scene.start_angle, target=0,
    )
    assume(_tie_free(scene) and _tie_free(base))
    np.testing.assert_array_equal(scene.egocentric_prediction, (base.egocentric_prediction + t) % 3)
    assert scene.egocentric_rate == base.egocentric_rate


@given(scene=geometries)
def test_refining_the_circle_keeps_the_old_locations_predictions(scene):
    fine = ThreeCupsScene(
        side=scene.side, cup_radius=scene.cup_radius, circle_radius=scene.circle_radius,
        n_locations=2 * scene.n_locations, orientation=scene.orientation,
        start_angle=scene.start_angle, target=scene.target,
    )
    assume(_tie_free(scene) and _tie_free(fine))
    np.testing.assert_array_equal(fine.egocentric_prediction[::2], scene.egocentric_prediction)


# ------------------------------------------------------ circle locomotion


@pytest.mark.parametrize("steps, dt", [(1, 0.5), (7, 0.13), (15, 0.1)])
def test_circle_locomotion_commands(steps, dt):
    scene = ThreeCupsScene(circle_radius=2.2, n_locations=12)
    u = scene.circle_locomotion(steps, dt)
    assert u.shape == (12 * steps, 2)
    np.testing.assert_array_equal(u, np.broadcast_to(u[0], u.shape))
    v, w = u[0]
    np.testing.assert_allclose(v, w * scene.circle_radius, rtol=1e-15)
    np.testing.assert_allclose(w * dt * u.shape[0], 2 * math.pi, rtol=1e-15)


# --------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "kwargs, exc, pattern",
    [
        ({"side": -0.5}, ValueError, r"^side must be > 0"),
        ({"side": 0.0}, ValueError, r"^side must be > 0"),
        ({"side": math.nan}, ValueError, r"^side must be finite"),
        ({"cup_radius": -0.01}, ValueError, r"^cup_radius must be >= 0"),
        ({"cup_radius": 0.25}, ValueError,
         r"^cup_radius must be < half the smallest distance between cups, 0.25 m"),
        ({"circle_radius": -1.5}, ValueError, r"^circle_radius must be > 0"),
        ({"circle_radius": 0.3}, ValueError, r"^circle_radius must exceed"),
        ({"cup_height": math.inf}, ValueError, r"^cup_height must be finite"),
        ({"n_locations": 2}, ValueError, r"^n_locations must be >= 3"),
        ({"n_locations": 20.0}, TypeError, r"^n_locations must be an integer"),
        ({"target": 3}, ValueError, r"^target must be a cup index in \[0, 3\)"),
        ({"target": -1}, ValueError, r"^target must be a cup index in \[0, 3\)"),
        ({"target": True}, TypeError, r"^target must be an integer"),
        ({"orientation": math.inf}, ValueError, r"^orientation must be finite"),
        ({"start_angle": "north"}, TypeError, r"^start_angle must be a real number"),
    ],
)
def test_scene_rejects_bad_parameters(kwargs, exc, pattern):
    with pytest.raises(exc, match=pattern):
        ThreeCupsScene(**kwargs)


def test_scene_methods_reject_bad_arguments():
    scene = ThreeCupsScene()
    with pytest.raises(ValueError, match=r"^location must be in \[0, 20\)"):
        scene.rest_state(20)
    with pytest.raises(ValueError, match=r"^location must be in"):
        scene.rest_state(-1)
    with pytest.raises(TypeError, match=r"^location must be an integer"):
        scene.rest_state(1.0)
    with pytest.raises(ValueError, match=r"^steps_per_location must be >= 1"):
        scene.circle_locomotion(0, 0.1)
    for dt in (0.0, -0.1):
        with pytest.raises(ValueError, match=r"^dt must be > 0"):
            scene.circle_locomotion(15, dt)
