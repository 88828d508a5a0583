"""Tests of the developmental stages (``mentaltrack.dynamics.stages``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mentaltrack.dynamics import (
    PAN,
    PAN_RATE,
    STAGE_NUMBERS,
    TURRET,
    TURRET_RATE,
    Abilities,
    RobotModel,
    RobotParams,
    stage,
)

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)


def test_stage_table():
    assert STAGE_NUMBERS == (1, 2, 3)
    table = {1: (False, False), 2: (True, False), 3: (True, True)}
    for n, (body, loco) in table.items():
        a = stage(n)
        assert (a.body_rotation, a.self_locomotion) == (body, loco)
        assert a.name == f"stage{n}"
        assert a.body_share == 0.5
    assert stage(2, body_share=0.3).body_share == 0.3
    assert stage(3, body_share=1.0).body_share == 1.0


@given(
    number=st.sampled_from(STAGE_NUMBERS),
    share=st.floats(0.0, 1.0),
    rates=st.lists(finite, min_size=1, max_size=8),
)
def test_joint_rates_sum_to_the_gaze_rate(number, share, rates):
    a = stage(number, body_share=share)
    u_v = np.array(rates)
    split = a.joint_rates(u_v)
    assert split.shape == (u_v.size, 2)
    np.testing.assert_allclose(split.sum(axis=-1), u_v, rtol=0, atol=1e-12)
    expected_share = share if number > 1 else 0.0
    np.testing.assert_allclose(split[:, 0], expected_share * u_v, rtol=0, atol=1e-12)


@given(share=st.floats(0.0, 1.0), rates=st.lists(finite, min_size=1, max_size=8))
def test_stage1_puts_nothing_on_the_turret(share, rates):
    split = stage(1, body_share=share).joint_rates(np.array(rates))
    np.testing.assert_array_equal(split[:, 0], 0.0)
    np.testing.assert_array_equal(split[:, 1], np.array(rates))


def test_joint_rates_shape_contract():
    a = stage(2, body_share=0.25)
    assert a.joint_rates(0.4).shape == (2,)
    np.testing.assert_allclose(a.joint_rates(0.4), [0.1, 0.3])
    assert a.joint_rates(np.zeros((3, 4))).shape == (3, 4, 2)


@pytest.mark.parametrize("number", STAGE_NUMBERS)
def test_gaze_turns_at_the_commanded_rate_on_the_robot(number):
    """Driving turret and pan with the split turns theta + turret + pan by u_v dt."""
    params = RobotParams(dt=0.2, turret_rate_max=2.0, pan_rate_max=2.0)
    model = RobotModel(params, [[1.0, 0.0]])
    a = stage(number, body_share=0.7)
    x = np.array([0.0, 0.0, 0.3, 0.1, -0.2, 0.0])
    for u_v in (-0.9, 0.0, 0.45, 1.0):
        u = np.zeros(5)
        u[[TURRET_RATE, PAN_RATE]] = a.joint_rates(u_v)
        xn = model.f(x, u)
        np.testing.assert_allclose(
            model.gaze_direction(xn) - model.gaze_direction(x), u_v * params.dt, atol=1e-15
        )
        # the bearing of a fixed landmark shifts by the same amount (positive to the right)
        np.testing.assert_allclose(
            model.bearing(xn) - model.bearing(x), u_v * params.dt, atol=1e-12
        )
        if number == 1:
            assert xn[TURRET] == x[TURRET]
        else:
            np.testing.assert_allclose(xn[TURRET] - x[TURRET], 0.7 * u_v * params.dt, atol=1e-15)
        np.testing.assert_allclose(
            xn[PAN] - x[PAN], (1.0 - (0.7 if number > 1 else 0.0)) * u_v * params.dt, atol=1e-15
        )


@given(number=st.sampled_from(STAGE_NUMBERS),
       u_m=st.lists(st.tuples(finite, finite), min_size=1, max_size=6))
def test_efference_copy_is_zero_in_stages_1_2_and_identity_in_stage_3(number, u_m):
    loco = np.array(u_m, dtype=float)
    copy = stage(number).efference_copy(loco)
    assert copy.shape == loco.shape
    if number < 3:
        np.testing.assert_array_equal(copy, np.zeros_like(loco))
    else:
        np.testing.assert_array_equal(copy, loco)
        assert not np.shares_memory(copy, loco)


def test_efference_copy_does_not_alias_the_caller_array():
    loco = np.array([[0.2, -0.1]])
    copy = stage(3).efference_copy(loco)
    copy[0, 0] = 99.0
    assert loco[0, 0] == 0.2


def test_abilities_are_frozen():
    a = stage(2)
    with pytest.raises(AttributeError):
        a.body_share = 0.9  # type: ignore[misc]


def test_stages_reject_bad_input():
    for n in (0, 4, -1):
        with pytest.raises(ValueError, match=r"^number must be one of"):
            stage(n)
    with pytest.raises(TypeError, match=r"^number must be an integer"):
        stage(2.0)
    with pytest.raises(TypeError, match=r"^number must be an integer"):
        stage(True)
    for share in (-0.1, 1.5):
        with pytest.raises(ValueError, match=r"^body_share must lie in \[0, 1\]"):
            stage(2, body_share=share)
    with pytest.raises(ValueError, match=r"^body_share must be finite"):
        Abilities(True, True, body_share=math.nan)
    with pytest.raises(TypeError, match=r"^body_rotation must be a bool"):
        Abilities(body_rotation=1, self_locomotion=False)
    with pytest.raises(TypeError, match=r"^self_locomotion must be a bool"):
        Abilities(body_rotation=True, self_locomotion="yes")
    a = stage(3)
    with pytest.raises(ValueError, match=r"^locomotion must have shape \(\.\.\., 2\)"):
        a.efference_copy(np.zeros(3))
    with pytest.raises(ValueError, match=r"^locomotion must be finite"):
        a.efference_copy([np.nan, 0.0])
    with pytest.raises(ValueError, match=r"^gaze_rate must be finite"):
        a.joint_rates([0.1, np.inf])
