"""Oracle tests of the three-cups scoring (``mentaltrack.tasks.scoring``).

The choice rule is checked against the protocol's own ``argmin |view|`` and
against invariances (a rotation error of the belief cancels on a landmark);
the rates against direct counting; the t interval against scipy.stats' t
distribution (a second implementation).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mentaltrack.dynamics import stage
from mentaltrack.tasks import ThreeCupsScene, mental_tracking_trip
from mentaltrack.tasks.scoring import (
    Rate,
    choose,
    mean_interval,
    rate_interval,
    summarise_choices,
)
from mentaltrack.trackers.servo import ServoTracker


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


angles = hnp.arrays(float, (7, 3), elements=st.floats(-3.0, 3.0))
# views whose three cups are apart (real cups never share a bearing exactly)
distinct = st.builds(
    lambda a, d1, d2: _wrap(np.stack([a, a + d1, a - d2], axis=-1)),
    hnp.arrays(float, 7, elements=st.floats(-3.0, 3.0)),
    hnp.arrays(float, 7, elements=st.floats(0.01, 2.5)),
    hnp.arrays(float, 7, elements=st.floats(0.01, 2.5)),
)
small = st.floats(-0.5, 0.5)


# ------------------------------------------------------------------ choose
@given(angles)
def test_choice_without_landmark_is_the_cup_nearest_the_centre(view):
    np.testing.assert_array_equal(choose(view), np.argmin(np.abs(view), axis=-1))


def test_choice_matches_the_protocols_choice_on_a_real_trip():
    scene = ThreeCupsScene()
    for k in (1, 3):
        trip = mental_tracking_trip(ServoTracker(stage(k)), scene, np.random.default_rng(k))
        np.testing.assert_array_equal(choose(trip.view), trip.chosen)
        # the belief is irrelevant without a landmark
        np.testing.assert_array_equal(choose(trip.view, trip.beliefs[trip.location_steps]),
                                      trip.chosen)


@given(distinct, hnp.arrays(float, (7, 3), elements=small), st.integers(0, 2))
def test_landmark_at_the_target_is_always_chosen(view, noise, target):
    belief = view + noise  # any belief whatever
    chosen = choose(view, belief, target=target, landmark=target)
    np.testing.assert_array_equal(chosen, np.full(7, target))


@given(angles, st.floats(-1.0, 1.0), st.integers(0, 2), st.integers(0, 2))
def test_landmark_cancels_a_rotation_error_of_the_belief(view, delta, target, landmark):
    # separate the cups so the target is the unique nearest to its own bearing
    view = view.copy()
    view[:, 1] = _wrap(view[:, 0] + 0.7)
    view[:, 2] = _wrap(view[:, 0] - 0.9)
    belief = _wrap(view + delta)  # the belief is rotated by delta: an error of the head
    chosen = choose(view, belief, target=target, landmark=landmark)
    np.testing.assert_array_equal(chosen, np.full(7, target))
    # without the landmark the same belief error makes the paper's rule pick
    # the cup nearest the centre, whatever the belief
    np.testing.assert_array_equal(choose(view, belief, target=target),
                                  np.argmin(np.abs(view), axis=-1))


@given(angles, hnp.arrays(float, (7, 3), elements=small), st.integers(0, 2))
def test_a_hidden_landmark_falls_back_to_the_paper_rule(view, noise, landmark):
    hidden = np.zeros(7, dtype=bool)
    chosen = choose(view, view + noise, target=0, landmark=landmark, landmark_visible=hidden)
    np.testing.assert_array_equal(chosen, np.argmin(np.abs(view), axis=-1))


def test_choice_shapes_follow_the_leading_axes():
    v = np.zeros((4, 5, 3))
    v[..., 1] = 0.2
    v[..., 0] = 0.3
    v[..., 2] = -0.25
    assert choose(v).shape == (4, 5)
    assert (choose(v) == 1).all()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(view=np.zeros(3), target=3), "target must be in"),
        (dict(view=np.zeros(3), landmark=5, belief=np.zeros(3)), "landmark must be None"),
        (dict(view=np.zeros(3), landmark=1), "belief is required"),
        (dict(view=np.zeros(3), landmark=1, belief=np.zeros(2)), "belief must have the shape"),
        (dict(view=np.zeros((2, 3)), landmark=1, belief=np.zeros((2, 3)),
              landmark_visible=np.ones(3, dtype=bool)), "landmark_visible must be"),
        (dict(view=[np.nan, 0.0, 0.0]), "view must be finite"),
        (dict(view=0.0), "view must have shape"),
    ],
)
def test_choice_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        choose(**kwargs)


# ----------------------------------------------------------- mean_interval
@given(hnp.arrays(float, st.integers(2, 30), elements=st.floats(0.0, 1.0)))
def test_interval_agrees_with_scipy_stats(p):
    from scipy import stats

    r = mean_interval(p)
    assert r.mean == pytest.approx(p.mean(), abs=1e-12)
    sd = p.std(ddof=1)
    if sd > 1e-12:
        lo, hi = stats.t.interval(0.95, p.size - 1, loc=p.mean(), scale=sd / math.sqrt(p.size))
    else:
        lo = hi = p.mean()
    assert r.low == pytest.approx(max(0.0, lo), abs=1e-9)
    assert r.high == pytest.approx(min(1.0, hi), abs=1e-9)
    assert 0.0 <= r.low <= r.mean <= r.high <= 1.0


def test_interval_of_one_run_is_uninformative_and_of_equal_runs_is_a_point():
    assert mean_interval([0.4]) == Rate(0.4, 0.0, 1.0)
    assert mean_interval([0.25, 0.25, 0.25]) == Rate(0.25, 0.25, 0.25)


def test_interval_known_value():
    # two runs 0.2 and 0.4: mean 0.3, s = 0.1414, t(0.975, 1) = 12.706 -> clipped
    r = mean_interval([0.2, 0.4])
    assert (r.low, r.high) == (0.0, 1.0)
    # ten runs alternating 0.3/0.4: s = 0.0527, t(0.975, 9) = 2.2622 -> +/- 0.0377
    r = mean_interval([0.3, 0.4] * 5)
    assert r.mean == pytest.approx(0.35)
    assert r.high - r.mean == pytest.approx(2.2621571627 * np.std([0.3, 0.4] * 5, ddof=1)
                                            / math.sqrt(10), rel=1e-9)


@pytest.mark.parametrize("bad, err", [([], ValueError), ([1.2], ValueError), ([-0.1], ValueError),
                                      ([[0.1]], ValueError), ([np.nan], ValueError),
                                      ("x", TypeError)])
def test_interval_rejects_bad_input(bad, err):
    with pytest.raises(err, match="per_run"):
        mean_interval(bad)


# -------------------------------------------------------- summarise_choices
def test_summary_counts_by_hand():
    chosen = np.array([[0, 1, 2, 0], [0, 0, 0, 0]])
    ego = np.array([0, 1, 1, 2])
    occ = np.array([False, False, True, False])
    s = summarise_choices(chosen, 0, ego, occ)
    assert [r.mean for r in s.p] == [pytest.approx(0.75), pytest.approx(0.125),
                                     pytest.approx(0.125)]
    assert s.correct == s.p[0]
    # run 0 agrees with ego at locations 0, 1 of {0, 1, 3}; run 1 at location 0
    assert s.agree_egocentric.mean == pytest.approx((2 / 3 + 1 / 3) / 2)
    assert s.agree_allocentric.mean == pytest.approx((2 / 3 + 1) / 2)
    assert (s.n_runs, s.n_choices, s.n_scored) == (2, 8, 6)
    d = s.to_dict()
    assert set(d) >= {"p_A", "p_B", "p_C", "agree_egocentric", "agree_allocentric", "n", "ci95"}
    assert d["n"] == 2 and d["p_A"] == pytest.approx(0.75)
    assert d["ci95"]["p_A"] == [s.p[0].low, s.p[0].high]


@given(
    hnp.arrays(np.int64, st.tuples(st.integers(1, 6), st.just(9)), elements=st.integers(0, 2)),
    hnp.arrays(np.int64, 9, elements=st.integers(0, 2)),
    hnp.arrays(bool, 9),
    st.integers(0, 2),
)
def test_summary_equals_pooled_rates_and_ignores_run_order(chosen, ego, occ, target):
    occ = occ.copy()
    occ[0] = False  # keep one location to score
    s = summarise_choices(chosen, target, ego, occ)
    keep = ~occ
    assert sum(r.mean for r in s.p) == pytest.approx(1.0)
    assert s.agree_egocentric.mean == pytest.approx(np.mean(chosen[:, keep] == ego[keep]))
    assert s.agree_allocentric.mean == pytest.approx(np.mean(chosen[:, keep] == target))
    assert s.correct.mean == pytest.approx(np.mean(chosen == target))
    flipped = summarise_choices(chosen[::-1], target, ego, occ)
    assert flipped.agree_egocentric.mean == pytest.approx(s.agree_egocentric.mean)
    assert flipped.p[1].low == pytest.approx(s.p[1].low)


@pytest.mark.parametrize(
    "args, match",
    [
        ((np.zeros(4, int), 0, np.zeros(4, int), np.zeros(4, bool)), "chosen must be"),
        ((np.zeros((2, 4)), 0, np.zeros(4, int), np.zeros(4, bool)), "chosen must be"),
        ((np.zeros((2, 4), int), 0, np.zeros(3, int), np.zeros(4, bool)), "egocentric must be"),
        ((np.zeros((2, 4), int), 0, np.zeros(4, int), np.zeros(4)), "occluded must be"),
        ((np.full((2, 4), 3), 0, np.zeros(4, int), np.zeros(4, bool)), "cup indices"),
        ((np.zeros((2, 4), int), 0, np.zeros(4, int), np.ones(4, bool)), "at least one"),
    ],
)
def test_summary_rejects_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        summarise_choices(*args)


# ------------------------------------------------- rate_interval (issue 9, item 5)
Z = 1.959963984540054


def _wilson(p, n):
    c = (p + Z * Z / (2 * n)) / (1 + Z * Z / n)
    h = Z / (1 + Z * Z / n) * math.sqrt(p * (1 - p) / n + Z * Z / (4 * n * n))
    return c - h, c + h


def test_rate_interval_is_not_a_point_when_every_run_agrees():
    """Ten runs with the same 7 of 20: the t interval over runs is a point; this is not."""
    one = np.zeros(20, bool)
    one[[0, 3, 5, 8, 11, 14, 17]] = True
    table = np.tile(one, (10, 1))
    assert mean_interval(table.mean(axis=1)) == Rate(0.35, 0.35, 0.35)  # the old lie
    r = rate_interval(table)
    assert r.mean == pytest.approx(0.35)
    # every run agrees: the locations are the independent units, n_eff = L - 1
    assert (r.low, r.high) == pytest.approx(_wilson(0.35, 19))
    assert r.high - r.low > 0.3


def test_rate_interval_of_all_equal_choices_counts_the_locations():
    r = rate_interval(np.ones((10, 14), bool))
    assert r.high == 1.0 and r.low == pytest.approx(14 / (14 + Z * Z))
    r0 = rate_interval(np.zeros((10, 14), bool))
    assert r0.low == 0.0 and r0.high == pytest.approx(1 - 14 / (14 + Z * Z))


def test_rate_interval_of_independent_choices_is_wilsons_on_all_of_them():
    """No run or location effect: the variance components give n_eff close to R L."""
    rng = np.random.default_rng(5)
    x = rng.random((40, 50)) < 0.3
    r = rate_interval(x)
    lo, hi = _wilson(x.mean(), x.size)
    assert r.low == pytest.approx(lo, abs=0.01) and r.high == pytest.approx(hi, abs=0.01)


def _coverage(interval, sd_run, sd_loc, sims=300, runs=10, locs=20, mu=-0.6, seed=0):
    rng = np.random.default_rng(seed)
    expit = lambda z: 1 / (1 + np.exp(-z))  # noqa: E731
    big = rng.standard_normal((2, 400_000))
    truth = expit(mu + sd_run * big[0] + sd_loc * big[1]).mean()
    hits = 0
    for _ in range(sims):
        a = sd_run * rng.standard_normal((runs, 1))
        b = sd_loc * rng.standard_normal((1, locs))
        x = rng.random((runs, locs)) < expit(mu + a + b)
        r = interval(x)
        hits += r.low <= truth <= r.high
    return hits / sims


@pytest.mark.parametrize("sd_run, sd_loc", [(0.0, 0.0), (1.0, 0.0), (0.0, 1.5), (1.0, 1.0)])
def test_rate_interval_covers_the_rate_of_new_runs_at_new_locations(sd_run, sd_loc):
    """Two-way random model (runs and locations both sampled): nominal 95% coverage."""
    assert _coverage(rate_interval, sd_run, sd_loc) >= 0.9


def test_the_t_interval_over_runs_misses_the_spread_of_the_locations():
    """Why the interval changed: with locations that differ, the old one undercovers."""
    old = lambda x: mean_interval(x.mean(axis=1))  # noqa: E731
    assert _coverage(old, 0.0, 3.0) < 0.6 < 0.9 <= _coverage(rate_interval, 0.0, 3.0)


@pytest.mark.parametrize("bad, err", [(np.zeros(5, bool), ValueError),
                                      (np.zeros((0, 3), bool), ValueError),
                                      (np.zeros((2, 3)), ValueError)])
def test_rate_interval_rejects_bad_input(bad, err):
    with pytest.raises(err, match="outcomes"):
        rate_interval(bad)


def test_summary_counts_the_misses_and_where_they_are():
    chosen = np.array([[0, 1, 2, 0], [1, 0, 0, 0]])
    occ = np.array([False, False, True, False])
    s = summarise_choices(chosen, 0, np.array([0, 1, 1, 2]), occ)
    assert (s.misses, s.misses_at_crossovers) == (3, 1)
    assert s.to_dict()["misses"] == {"total": 3, "at_crossovers": 1, "elsewhere": 2}
