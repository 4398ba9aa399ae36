"""Dynamics: the compiled roll-out equals the step equations (docs/model.md §1.3); limits
and signs."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim import DEFAULT_CONFIG
from oracles import integrate, slip_angle, step
from sim.dynamics import action_table, rollout

CFG = DEFAULT_CONFIG
ACC, STEER = action_table(CFG)


def test_action_table_order_matches_model():
    # 0-2 slow down, 3-5 hold, 6-8 speed up; each right, straight, left.
    assert ACC.tolist() == [-0.3] * 3 + [0.0] * 3 + [0.3] * 3
    assert np.allclose(np.degrees(STEER), [-1, 0, 1] * 3)


@given(x=st.floats(-40, 40), y=st.floats(-40, 40), v=st.floats(0, 2.25),
       phi=st.floats(-7, 7), beta=st.floats(-0.05, 0.05),
       v_max=st.sampled_from([1.5, 2.25]))
def test_rollout_equals_step_by_step_integration(x, y, v, phi, beta, v_max):
    v = min(v, v_max)
    state = np.array([x, y, v, phi, beta])
    roll = rollout(state, ACC, STEER, v_max, 50, CFG.dt, CFG.vehicle)
    for k in range(9):
        ref = integrate(state, ACC[k], STEER[k], v_max, 50, CFG.dt, CFG.vehicle)
        assert np.abs(roll.points[k] - ref[:, :2]).max() <= 1e-9
        assert np.abs(roll.headings[k] - ref[:, 3]).max() <= 1e-9
        assert np.abs(roll.final[k] - ref[-1]).max() <= 1e-9


def test_speeds_respect_limits():
    for v_max in (1.5, 2.25):
        state = np.array([0.0, 32.5, 0.5, math.pi, 0.0])
        for _ in range(12):  # 30 s of flat-out acceleration
            roll = rollout(state, ACC, STEER, v_max, 50, CFG.dt, CFG.vehicle)
            assert (roll.final[:, 2] >= 0).all() and (roll.final[:, 2] <= v_max + 1e-12).all()
            state = roll.final[7]
        assert state[2] == pytest.approx(v_max)
        for _ in range(12):
            state = rollout(state, ACC, STEER, v_max, 50, CFG.dt, CFG.vehicle).final[1]
        assert state[2] == 0.0


def test_positive_steering_turns_left():
    state = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    roll = rollout(state, ACC, STEER, 2.25, 50, CFG.dt, CFG.vehicle)
    left, straight, right = roll.final[5], roll.final[4], roll.final[3]
    assert slip_angle(math.radians(1), CFG.vehicle) > 0
    assert left[3] > 0 and left[4] > 0 and roll.points[5, -1, 1] > 0
    assert right[3] < 0 and roll.points[3, -1, 1] < 0
    assert straight[3] == 0 and np.allclose(roll.points[4, :, 1], 0)


def test_step_uses_previous_slip_for_position():
    s = step(np.array([0.0, 0.0, 1.0, 0.0, 0.0]), 0.0, math.radians(1), 2.25, 0.05, CFG.vehicle)
    assert s[1] == 0.0 and s[3] == 0.0 and s[4] > 0  # first step still straight
