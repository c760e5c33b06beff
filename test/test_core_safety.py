"""The step checks of core/safety.py: each bound caught, with where and by how much."""

import math

import numpy as np
import pytest
from snake_path_follower.core import forward_kinematics
from snake_path_follower.core.safety import Body, check_step, SafetyLimits

LENGTHS = np.full(4, 0.1)
LIMIT = math.radians(30.0)


def limits(**overrides):
    values = {'max_joint_speed': 1.0, 'max_body_point_speed': 0.1, 'step_period': 0.2,
              'max_tip_deviation': 0.005, 'max_body_deviation': 0.05}
    values.update(overrides)
    return SafetyLimits.from_speeds(np.full(4, LIMIT), **values)


def body(pitch, yaw, d=0.2, tip=0.0, spread=0.0):
    pitch, yaw = np.asarray(pitch, dtype=float), np.asarray(yaw, dtype=float)
    return Body(pitch, yaw, forward_kinematics(d, pitch, yaw, LENGTHS), tip, spread)


def test_step_bounds_follow_from_the_speeds_and_the_period():
    bounds = limits(step_period=0.05)
    assert bounds.max_joint_step == pytest.approx(0.05)
    assert bounds.max_point_step == pytest.approx(0.005)


def test_a_small_step_inside_the_corridor_passes():
    before = body([0.0, 0.1, 0.0, 0.0], [0.0] * 4)
    after = body([0.0, 0.15, 0.0, 0.0], [0.0] * 4, d=0.205, tip=0.001, spread=0.02)
    assert check_step(limits(), before, after) is None


@pytest.mark.parametrize('after, bound, joint', [
    (body([0.0, 0.0, 0.6, 0.0], [0.0] * 4), 'joint_limit', 3),
    (body([0.0] * 4, [0.0] * 4, tip=0.006), 'max_tip_deviation', 4),
    (body([0.0] * 4, [0.0] * 4, spread=0.051), 'max_body_deviation', 0),
    (body([0.0] * 4, [0.0, 0.0, 0.0, 0.25]), 'max_joint_speed', 4),
    (body([0.0] * 4, [0.0] * 4, d=0.23), 'max_body_point_speed', 1),
])
def test_each_bound_is_caught_and_named(after, bound, joint):
    before = body([0.0] * 4, [0.0] * 4)
    violation = check_step(limits(), before, after)
    assert violation is not None and violation.bound == bound
    assert violation.joint == joint
    assert violation.value > violation.limit
    assert bound in violation.describe()


def test_a_joint_speed_violation_says_which_axis_and_how_much():
    before = body([0.0] * 4, [0.0] * 4)
    violation = check_step(limits(), before, body([0.0, -0.21, 0.0, 0.0], [0.0] * 4))
    assert violation.bound == 'max_joint_speed' and violation.joint == 2
    assert violation.value == pytest.approx(0.21) and violation.limit == pytest.approx(0.2)
    assert 'pitch of joint 2 by 0.2100 rad' in violation.describe()


def test_body_points_between_joints_move_no_more_than_the_joint_points():
    # What lets the check look at the joint points only: rigid links, any motion.
    rng = np.random.default_rng(3)
    for _ in range(50):
        a = body(rng.uniform(-0.4, 0.4, 4), rng.uniform(-0.4, 0.4, 4), d=rng.uniform(0, 0.3))
        b = body(rng.uniform(-0.4, 0.4, 4), rng.uniform(-0.4, 0.4, 4), d=rng.uniform(0, 0.3))
        t = np.linspace(0.0, 1.0, 33)[:, None]
        inner = max(np.linalg.norm((a.points[i] + t * (a.points[i + 1] - a.points[i]))
                                   - (b.points[i] + t * (b.points[i + 1] - b.points[i])),
                                   axis=1).max() for i in range(4))
        assert inner <= np.linalg.norm(a.points - b.points, axis=1).max() + 1e-12
