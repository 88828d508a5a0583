"""Tests of the sensors: camera (field of view, occlusion, noise), association, odometry.

Expected values come from the geometry (bearings and angular radii computed
here by hand), from the seeded noise's sample statistics against the
configured standard deviations (tolerances from the standard errors), and from
the true slot identities of a simulated trip.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mentaltrack.dynamics import PAN, TURRET, RobotModel, RobotParams, point_in_next_frame
from mentaltrack.sensors import (
    Camera,
    Detections,
    LabelledObservation,
    Odometry,
    associate,
    label_initial,
)
from mentaltrack.tasks import ThreeCupsScene

FOV = math.radians(48.8)


def _at(bearings_deg, ranges) -> np.ndarray:
    """Landmarks seen from the origin, heading +x, at the given bearings (positive right)."""
    b = np.radians(bearings_deg)
    r = np.asarray(ranges, dtype=float)
    return np.stack([r * np.cos(-b), r * np.sin(-b)], axis=-1)


def _camera(landmarks, **kwargs) -> Camera:
    model = RobotModel(RobotParams(), np.asarray(landmarks, dtype=float), landmark_height=0.8)
    return Camera(model, **kwargs)


def _silent(landmarks, **kwargs) -> Camera:
    return _camera(landmarks, bearing_noise=0.0, range_noise=0.0, elevation_noise=0.0, **kwargs)


X0 = np.zeros(6)


# ================================================================ visibility
def test_cups_outside_the_field_of_view_are_not_seen():
    half = math.degrees(FOV / 2)
    bearings = [0.0, half - 0.5, -(half - 0.5), half + 0.5, -(half + 0.5), 120.0]
    cam = _silent(_at(bearings, [2.0] * 6), cup_radius=0.0)
    assert cam.visible(X0).tolist() == [True, True, True, False, False, False]
    det = cam.observe(X0, np.random.default_rng(0))
    assert det.count == 3
    np.testing.assert_allclose(det.bearing[:3], np.radians(sorted(bearings[:3])), atol=1e-12)
    # the same cups once the gaze turns 90 deg left: all out of view, nothing returned
    x = X0.copy()
    x[PAN] = math.pi / 2
    det = cam.observe(x, np.random.default_rng(0))
    assert det.count == 0 and not det.valid.any()
    assert not det.bearing.any() and not det.range.any() and not det.elevation.any()


def test_cups_outside_the_vertical_field_of_view_are_not_seen():
    cam = _silent(_at([0.0, 5.0], [2.0, 2.0]))
    x = X0.copy()
    x[5] = -math.radians(25.0)  # tilted down: the rims 2 m away are above the view
    e = cam.model.elevation(x)
    assert (np.abs(e) > cam.vertical_field_of_view / 2).all()
    assert not cam.visible(x).any()
    assert cam.visible(X0).all()


def test_a_cup_exactly_behind_another_is_hidden():
    cam = _silent(_at([0.0, 0.0, 10.0], [1.5, 3.0, 2.0]))
    assert cam.visible(X0).tolist() == [True, False, True]
    det = cam.observe(X0, np.random.default_rng(1))
    assert det.count == 2
    np.testing.assert_allclose(det.range[:2], [1.5, 2.0], atol=1e-12)


@pytest.mark.parametrize("margin, hidden", [(-1e-4, True), (1e-4, False)])
def test_occlusion_is_overlap_of_the_angular_radii(margin, hidden):
    radius, r_near, r_far = 0.04, 1.5, 3.0
    overlap = math.asin(radius / r_near) + math.asin(radius / r_far)
    sep = math.degrees(overlap + margin)
    cam = _silent(_at([0.0, sep], [r_near, r_far]), cup_radius=radius)
    assert cam.visible(X0).tolist() == [True, not hidden]
    # whichever slot it sits in, the nearer cup is never hidden
    cam2 = _silent(_at([sep, 0.0], [r_far, r_near]), cup_radius=radius)
    assert cam2.visible(X0).tolist() == [not hidden, True]


def test_every_crossover_on_the_circle_hides_a_cup():
    """At the scene's occlusion directions, facing the centre, the camera sees two cups."""
    scene = ThreeCupsScene()
    model = scene.robot_model()
    cam = Camera(model, scene.cup_radius)
    directions = scene.occlusion_directions()
    assert directions.size == 6
    for a in directions:
        x = np.zeros(6)
        x[:2] = scene.circle_radius * np.array([math.cos(a), math.sin(a)])
        x[2] = a + math.pi  # facing the centre
        assert cam.visible(x).sum() == 2, math.degrees(a)


# =================================================================== noise
def test_same_seed_same_frame_and_different_seed_different_frame():
    scene = ThreeCupsScene()
    cam = Camera(scene.robot_model(), scene.cup_radius)
    x = scene.start_state()
    a = cam.observe(x, np.random.default_rng(42))
    b = cam.observe(x, np.random.default_rng(42))
    c = cam.observe(x, np.random.default_rng(43))
    for field in ("bearing", "range", "elevation", "valid"):
        assert np.array_equal(getattr(a, field), getattr(b, field))
    assert not np.array_equal(a.bearing, c.bearing)
    assert not np.array_equal(a.range, c.range)


def test_noise_statistics_match_the_configured_standard_deviations():
    n = 20000
    sb, sr, se = 0.01, 0.02, 0.005
    cam = _camera(_at([-15.0, 0.0, 15.0], [1.5, 2.0, 2.5]),
                  bearing_noise=sb, range_noise=sr, elevation_noise=se)
    x = np.tile(X0, (n, 1))
    det = cam.observe(x, np.random.default_rng(7))
    assert det.valid.all()
    truth = cam.model.g(X0)  # cups in slot order are already sorted left to right
    for got, want, sigma in ((det.bearing, truth[:3], sb), (det.range, truth[3:6], sr),
                             (det.elevation, truth[6:], se)):
        err = got - want
        assert np.all(np.abs(err.mean(axis=0)) < 5 * sigma / math.sqrt(n)), err.mean(axis=0)
        assert np.all(np.abs(err.std(axis=0) - sigma) < 5 * sigma / math.sqrt(2 * n))
        corr = np.corrcoef(err.T)[np.triu_indices(3, 1)]
        assert np.all(np.abs(corr) < 5 / math.sqrt(n)), corr


def test_noiseless_camera_returns_the_model_sensation():
    scene = ThreeCupsScene()
    model = scene.robot_model()
    cam = Camera(model, scene.cup_radius, bearing_noise=0.0, range_noise=0.0,
                 elevation_noise=0.0)
    x = scene.start_state()
    det = cam.observe(x, np.random.default_rng(0))
    order = np.argsort(model.bearing(x))
    np.testing.assert_allclose(det.bearing, model.bearing(x)[order], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(det.range, model.range(x)[order])


# ========================================================= detection format
@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_detections_are_sorted_padded_and_of_fixed_shape(k):
    bearings = [12.0, -8.0, 3.0, 60.0, -70.0, 100.0]
    cups = bearings[:k] + bearings[3 : 3 + 3 - k]  # k inside the view, the rest outside
    cam = _camera(_at(cups, [1.5, 2.0, 2.5]))
    det = cam.observe(X0, np.random.default_rng(k))
    assert isinstance(det, Detections)
    for field in ("bearing", "range", "elevation", "valid"):
        assert getattr(det, field).shape == (3,)
    assert det.valid.tolist() == [True] * k + [False] * (3 - k)
    assert np.all(np.diff(det.bearing[:k]) > 0)
    assert not det.bearing[k:].any() and not det.range[k:].any()
    assert not det.elevation[k:].any()
    # batched frames keep the same per-frame layout
    batch = cam.observe(np.tile(X0, (4, 2, 1)), np.random.default_rng(k))
    assert batch.bearing.shape == (4, 2, 3) and batch.count.shape == (4, 2)
    assert (batch.count == k).all()


def test_detections_carry_no_identity():
    """Permuting the cups' slots leaves a (noise-free) frame unchanged."""
    cups = _at([12.0, -8.0, 3.0], [1.5, 2.0, 2.5])
    a = _silent(cups).observe(X0, np.random.default_rng(0))
    b = _silent(cups[[2, 0, 1]]).observe(X0, np.random.default_rng(0))
    for field in ("bearing", "range", "elevation", "valid"):
        assert np.array_equal(getattr(a, field), getattr(b, field))


# ============================================================= association
def _predict(obs: LabelledObservation, gaze_in_body: float, u_m, dt: float):
    """Each slot moved by the known locomotion (what a tracker with an efference copy does)."""
    beta = gaze_in_body - obs.bearing
    q = np.stack([obs.range * np.cos(beta), obs.range * np.sin(beta)], axis=-1)
    q1 = point_in_next_frame(q, u_m, dt)
    b = (gaze_in_body - np.arctan2(q1[:, 1], q1[:, 0]) + math.pi) % (2 * math.pi) - math.pi
    return LabelledObservation(b, np.hypot(q1[:, 0], q1[:, 1]), obs.elevation, obs.visible)


def _circle_trip(seed: int, range_gate):
    """Drive once round the circle (self-produced, noisy wheels), associating every frame.

    Returns the number of steps at which some cup was hidden and the number of
    (step, visible slot) pairs whose bearing is not its own cup's.
    """
    scene = ThreeCupsScene()
    model = scene.robot_model()
    cam = Camera(model, scene.cup_radius)
    odometry = Odometry()
    rng = np.random.default_rng(seed)
    x = scene.rest_state(0)
    obs = label_initial(cam.observe(x, rng), model.bearing(x))
    assert obs.visible.all()
    tolerance = 6 * cam.bearing_noise + 1e-3  # noise plus one step of odometry error
    hidden = wrong = 0
    for u in scene.circle_locomotion(15, model.dt):
        move = odometry.move(u, True, rng)
        gaze = x[TURRET] + x[PAN]
        x = model.f(x, np.r_[move.executed, 0.0, 0.0, 0.0])
        predicted = _predict(obs, gaze, move.efference_copy, model.dt)
        obs = associate(cam.observe(x, rng), predicted, range_gate=range_gate)
        truth = model.bearing(x)
        hidden += int(not obs.visible.all())
        wrong += int((obs.visible & (np.abs(obs.bearing - truth) > tolerance)).sum())
    return hidden, wrong, obs, model.bearing(x)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_association_keeps_identities_through_the_crossovers_of_a_trip(seed):
    hidden, wrong, last, truth = _circle_trip(seed, range_gate=0.25)
    assert hidden > 30, "the trip must pass through crossovers"
    assert wrong == 0
    assert last.visible.all()
    np.testing.assert_allclose(last.bearing, truth, atol=0.01)


def test_bearing_alone_confuses_the_cups_at_a_crossover():
    """Why the range gate: at a crossover two cups share a bearing but not a range."""
    wrong = [_circle_trip(seed, range_gate=None)[1] for seed in (0, 1, 2)]
    assert max(wrong) > 0, wrong


def test_association_follows_a_known_gaze_rotation():
    cups = _at([-12.0, 0.0, 12.0], [1.5, 2.0, 2.5])
    cam = _camera(cups, cup_radius=0.04)
    rng = np.random.default_rng(3)
    obs = label_initial(cam.observe(X0, rng), cam.model.bearing(X0))
    turn = math.radians(12.0)  # the cups' spacing, more than the association gate (8 deg)
    x = X0.copy()
    x[PAN] = turn  # gaze turned left: every bearing grows by the turn
    truth = cam.model.bearing(x)
    det = cam.observe(x, rng)
    shifted = LabelledObservation(obs.bearing + turn, obs.range, obs.elevation, obs.visible)
    kept = associate(det, shifted)
    assert kept.visible.all()
    np.testing.assert_allclose(kept.bearing, truth, atol=5 * cam.bearing_noise)
    # without the known rotation, slots 1 and 2 take their left neighbours' cups
    lost = associate(det, obs)
    assert lost.visible.tolist() == [False, True, True]
    np.testing.assert_allclose(lost.bearing[1:], truth[:2], atol=5 * cam.bearing_noise)


def test_association_range_gate_rejects_a_detection_at_the_wrong_range():
    det = Detections(np.array([0.0, 0.0, 0.0]), np.array([2.0, 0.0, 0.0]), np.zeros(3),
                     np.array([True, False, False]))
    pred = LabelledObservation(np.array([0.001, -0.5, 0.5]), np.array([1.5, 2.0, 2.0]),
                               np.zeros(3), np.ones(3, bool))
    assert associate(det, pred).visible.tolist() == [True, False, False]
    assert not associate(det, pred, range_gate=0.25).visible.any()
    assert associate(det, pred, range_gate=0.6).visible.tolist() == [True, False, False]
    unknown = LabelledObservation(pred.bearing, np.zeros(3), np.zeros(3), np.ones(3, bool))
    assert associate(det, unknown, range_gate=0.25).visible.tolist() == [True, False, False]


def test_label_initial_puts_detections_in_slot_order():
    cups = _at([7.0, -11.0, 2.0, 80.0], [1.5, 2.0, 2.5, 1.8])  # the last one out of view
    cam = _camera(cups)
    truth = cam.model.bearing(X0)
    det = cam.observe(X0, np.random.default_rng(5))
    lab = label_initial(det, truth)
    assert lab.visible.tolist() == [True, True, True, False]
    np.testing.assert_allclose(lab.bearing[:3], truth[:3], atol=5 * cam.bearing_noise)
    np.testing.assert_allclose(lab.range[:3], cam.model.range(X0)[:3], atol=5 * cam.range_noise)
    assert lab.bearing[3] == truth[3] and lab.range[3] == 0.0


# ================================================================ odometry
def test_executed_motion_has_the_configured_covariance():
    n = 40000
    odo = Odometry(speed_noise=0.03, turn_noise=0.01)
    command = np.tile([0.3, -0.2], (n, 1))
    move = odo.move(command, True, np.random.default_rng(11))
    err = move.executed - command
    cov = np.cov(err.T)
    want = odo.covariance
    np.testing.assert_array_equal(want, np.diag([0.03**2, 0.01**2]))
    se_var = np.sqrt(2.0 / n) * np.diag(want)
    assert np.all(np.abs(np.diag(cov) - np.diag(want)) < 5 * se_var)
    assert abs(cov[0, 1]) < 5 * 0.03 * 0.01 / math.sqrt(n)
    assert np.all(np.abs(err.mean(axis=0)) < 5 * np.sqrt(np.diag(want) / n))


def test_efference_copy_exists_only_for_self_produced_motion():
    odo = Odometry()
    command = np.array([0.2, 0.1])
    passive = odo.move(command, False, np.random.default_rng(0))
    active = odo.move(command, True, np.random.default_rng(0))
    assert passive.efference_copy is None
    assert np.array_equal(active.efference_copy, command)
    assert active.efference_copy is not command
    # the wheels do the same either way: who commands does not change the physics
    assert np.array_equal(passive.executed, active.executed)
    assert not np.array_equal(active.executed, command)


def test_odometry_same_seed_same_motion():
    odo = Odometry()
    a = odo.move([0.2, 0.1], True, np.random.default_rng(9)).executed
    b = odo.move([0.2, 0.1], True, np.random.default_rng(9)).executed
    c = odo.move([0.2, 0.1], True, np.random.default_rng(10)).executed
    assert np.array_equal(a, b) and not np.array_equal(a, c)


# ============================================================== bad input
@pytest.mark.parametrize(
    "kwargs, exc, name",
    [
        ({"field_of_view": 0.0}, ValueError, "field_of_view"),
        ({"field_of_view": 2 * math.pi}, ValueError, "field_of_view"),
        ({"field_of_view": -0.5}, ValueError, "field_of_view"),
        ({"field_of_view": float("nan")}, ValueError, "field_of_view"),
        ({"field_of_view": "wide"}, TypeError, "field_of_view"),
        ({"vertical_field_of_view": math.pi}, ValueError, "vertical_field_of_view"),
        ({"bearing_noise": -0.1}, ValueError, "bearing_noise"),
        ({"range_noise": -0.1}, ValueError, "range_noise"),
        ({"elevation_noise": float("inf")}, ValueError, "elevation_noise"),
        ({"cup_radius": -0.01}, ValueError, "cup_radius"),
    ],
)
def test_camera_rejects_bad_parameters(kwargs, exc, name):
    with pytest.raises(exc, match=name):
        _camera(_at([0.0], [2.0]), **kwargs)


def test_camera_and_association_reject_bad_arguments():
    cam = _camera(_at([0.0, 5.0, -5.0], [2.0, 2.0, 2.0]))
    with pytest.raises(TypeError, match="model"):
        Camera("robot")
    for rng in (np.random.RandomState(0), 42, None):
        with pytest.raises(TypeError, match="rng"):
            cam.observe(X0, rng)
    with pytest.raises(ValueError, match="x"):
        cam.observe(np.zeros(5), np.random.default_rng(0))
    det = cam.observe(X0, np.random.default_rng(0))
    pred = label_initial(det, cam.model.bearing(X0))
    with pytest.raises(TypeError, match="detections"):
        associate(pred, pred)
    with pytest.raises(TypeError, match="predicted"):
        associate(det, det)
    with pytest.raises(ValueError, match="gate"):
        associate(det, pred, gate=0.0)
    with pytest.raises(ValueError, match="range_gate"):
        associate(det, pred, range_gate=-1.0)
    short = LabelledObservation(np.zeros(2), np.zeros(2), np.zeros(2), np.ones(2, bool))
    with pytest.raises(ValueError, match="same shape"):
        associate(det, short)


@pytest.mark.parametrize(
    "kwargs, name",
    [({"speed_noise": -1.0}, "speed_noise"), ({"turn_noise": float("nan")}, "turn_noise")],
)
def test_odometry_rejects_bad_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        Odometry(**kwargs)


def test_odometry_rejects_bad_arguments():
    odo = Odometry()
    with pytest.raises(TypeError, match="rng"):
        odo.move([0.1, 0.0], True, np.random.RandomState(0))
    with pytest.raises(TypeError, match="self_produced"):
        odo.move([0.1, 0.0], 1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="command"):
        odo.move([0.1, 0.0, 0.0], True, np.random.default_rng(0))
    with pytest.raises(ValueError, match="command"):
        odo.move([0.1, np.nan], True, np.random.default_rng(0))


# -------------------------------------- association: an assignment solver, any m
def _associate_by_enumeration(det, pred, gate, range_gate=None):
    """The first version's association: every permutation scored (the oracle, m <= 6).

    Returns the output and whether the least cost was reached by one output only.
    """
    import itertools

    from mentaltrack.dynamics import wrap_angle

    pb = np.asarray(pred.bearing)
    m = pb.shape[-1]
    perms = np.array(list(itertools.permutations(range(m))))
    err2 = wrap_angle(det.bearing[perms] - pb[None, :]) ** 2
    if range_gate is not None:
        pr = np.asarray(pred.range)[None, :]
        far = (pr > 0) & (np.abs(det.range[perms] - pr) > range_gate)
        err2 = np.where(far, np.inf, err2)
    cost = np.where(det.valid[perms], np.minimum(err2, gate * gate), gate * gate).sum(axis=-1)
    outs = []
    for p in np.flatnonzero(cost <= cost.min() + 1e-12):
        c = perms[p]
        b, r, e, ok = det.bearing[c], det.range[c], det.elevation[c], det.valid[c]
        ok = ok & (wrap_angle(b - pb) ** 2 < gate * gate)
        if range_gate is not None:
            ok = ok & ~((pred.range > 0) & (np.abs(r - pred.range) > range_gate))
        outs.append((np.where(ok, b, pb), np.where(ok, r, pred.range),
                     np.where(ok, e, pred.elevation), ok))
    unique = all(all(np.array_equal(a, b) for a, b in zip(o, outs[0], strict=True))
                 for o in outs)
    return outs[0], unique


def _frame(rng, m, spread):
    pb = rng.uniform(-spread, spread, m)
    pr = rng.uniform(0.5, 3.0, m) * (rng.random(m) < 0.8)  # some ranges unknown (0)
    valid = rng.random(m) < 0.8
    db = np.where(valid, pb[rng.permutation(m)] + rng.normal(0, 0.1, m), 0.0)
    dr = np.where(valid, rng.uniform(0.5, 3.0, m), 0.0)
    order = np.argsort(np.where(valid, db, np.inf), kind="stable")
    det = Detections(db[order], dr[order], 0.01 * db[order], valid[order])
    pred = LabelledObservation(pb, pr, np.zeros(m), np.ones(m, dtype=bool))
    return det, pred


@pytest.mark.parametrize("m", [1, 2, 3, 4, 5, 6])
def test_association_equals_scoring_every_assignment(m):
    rng = np.random.default_rng(100 + m)
    n_compared = 0
    for i in range(60):
        det, pred = _frame(rng, m, spread=0.3 if i % 2 else 1.0)
        for gate, rg in ((math.radians(8.0), None), (0.2, 0.5), (0.05, None)):
            want, unique = _associate_by_enumeration(det, pred, gate, rg)
            if not unique:  # two assignments tie: either is optimal
                continue
            got = associate(det, pred, gate=gate, range_gate=rg)
            n_compared += 1
            for a, b in zip((got.bearing, got.range, got.elevation, got.visible), want,
                            strict=True):
                assert np.array_equal(a, b)
    assert n_compared > 150


@pytest.mark.parametrize("m", [10, 12, 40])
def test_association_of_many_cups_recovers_a_known_permutation(m):
    # the first version enumerated m! assignments: 7 s and 1.45 GB at m = 10, out of memory at 11
    rng = np.random.default_rng(m)
    pb = np.sort(rng.uniform(-1.0, 1.0, m))
    pb += np.arange(m) * 0.05  # well separated: the true assignment is the only good one
    perm = rng.permutation(m)
    det = Detections(pb[perm] + rng.normal(0, 0.002, m), np.ones(m), np.zeros(m),
                     np.ones(m, dtype=bool))
    pred = LabelledObservation(pb, np.ones(m), np.zeros(m), np.ones(m, dtype=bool))
    got = associate(det, pred, gate=0.02)
    assert got.visible.all()
    assert np.array_equal(got.bearing, det.bearing[np.argsort(perm)])


def test_association_is_batched_over_leading_axes():
    rng = np.random.default_rng(3)
    frames = [_frame(rng, 3, 0.5) for _ in range(6)]
    stack = lambda xs: np.stack(xs).reshape(2, 3, -1)  # noqa: E731
    det = Detections(*(stack([getattr(d, k) for d, _ in frames])
                       for k in ("bearing", "range", "elevation", "valid")))
    pred = LabelledObservation(*(stack([getattr(p, k) for _, p in frames])
                                 for k in ("bearing", "range", "elevation", "visible")))
    got = associate(det, pred, range_gate=0.4)
    for i, (d, p) in enumerate(frames):
        one = associate(d, p, range_gate=0.4)
        assert np.array_equal(got.bearing.reshape(6, 3)[i], one.bearing)
        assert np.array_equal(got.visible.reshape(6, 3)[i], one.visible)


# ------------- association: the enumeration up to 4 cups agrees with SciPy's solver
@pytest.mark.parametrize("m", [1, 2, 3, 4])
def test_enumerated_assignment_equals_linear_sum_assignment(m):
    from scipy.optimize import linear_sum_assignment

    from mentaltrack.sensors.association import _least_cost_assignment

    rng = np.random.default_rng(200 + m)
    # continuous costs, capped like associate's: one least-cost assignment
    cost = np.minimum(rng.random((500, m, m)), 0.6)
    got = _least_cost_assignment(cost)
    for c, g in zip(cost, got, strict=True):
        rows, cols = linear_sum_assignment(c)
        if np.sum(c == 0.6) <= 1:  # no tie between capped entries
            assert np.array_equal(g, cols)
        assert c[np.arange(m), g].sum() == c[rows, cols].sum()
    # small integer costs: many ties, and the enumeration's total is still the least
    cost = rng.integers(0, 3, (500, m, m)).astype(float)
    got = _least_cost_assignment(cost)
    for c, g in zip(cost, got, strict=True):
        rows, cols = linear_sum_assignment(c)
        assert sorted(g.tolist()) == list(range(m))
        assert c[np.arange(m), g].sum() == c[rows, cols].sum()


@pytest.mark.parametrize("m", [1, 2, 3, 4])
def test_enumerated_association_equals_scipys_frame_for_frame(m, monkeypatch):
    from mentaltrack.sensors import association

    rng = np.random.default_rng(300 + m)
    frames = [_frame(rng, m, spread=(0.05, 0.3, 1.0)[i % 3]) for i in range(300)]
    settings = ((math.radians(8.0), None), (0.2, 0.5), (0.05, None), (0.01, 0.1))
    got = [associate(d, p, gate=g, range_gate=rg) for d, p in frames for g, rg in settings]
    monkeypatch.setattr(association, "_PERMUTATIONS", {})  # SciPy's solver for every m
    want = [associate(d, p, gate=g, range_gate=rg) for d, p in frames for g, rg in settings]
    n_partly_seen = 0
    for a, b in zip(got, want, strict=True):
        for k in ("bearing", "range", "elevation", "visible"):
            assert np.array_equal(getattr(a, k), getattr(b, k)), k
        n_partly_seen += bool(m > 1 and a.visible.any() and not a.visible.all())
    assert m == 1 or n_partly_seen > 100  # capped slots (ties among them) were exercised
