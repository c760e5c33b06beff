"""Forward and inverse kinematics of the universal-joint chain, bending angles."""

import math

import numpy as np
import pytest

from snake_path_follower.core import (bending_angles, forward_kinematics, inverse_kinematics,
                                      joint_rotation, SnakeModel)


def test_straight_arrangement_lies_on_the_feed_axis():
    lengths = [0.1, 0.2, 0.3]
    points = forward_kinematics(0.25, np.zeros(3), np.zeros(3), lengths)
    np.testing.assert_allclose(points, [[-0.35, 0, 0], [-0.25, 0, 0], [-0.05, 0, 0],
                                        [0.25, 0, 0]], atol=1e-15)
    np.testing.assert_allclose(SnakeModel(lengths, 0.5).straight_points(0.25), points,
                               atol=1e-15)


def test_axis_convention_yaw_turns_left_and_pitch_turns_down():
    points = forward_kinematics(1.0, [0.0], [math.pi / 2], [1.0])
    np.testing.assert_allclose(points[1] - points[0], [0.0, 1.0, 0.0], atol=1e-15)
    points = forward_kinematics(1.0, [math.pi / 2], [0.0], [1.0])
    np.testing.assert_allclose(points[1] - points[0], [0.0, 0.0, -1.0], atol=1e-15)
    np.testing.assert_allclose(joint_rotation(0.3, 0.4) @ joint_rotation(0.3, 0.4).T,
                               np.eye(3), atol=1e-15)


def test_ik_fk_round_trip_random_chains():
    rng = np.random.default_rng(7)
    for n in (1, 2, 6, 40):
        lengths = rng.uniform(0.05, 0.3, n)
        pitch = rng.uniform(-1.2, 1.2, n)
        yaw = rng.uniform(-2.5, 2.5, n)
        d = rng.uniform(0.0, 1.0)
        points = forward_kinematics(d, pitch, yaw, lengths)
        np.testing.assert_allclose(np.linalg.norm(np.diff(points, axis=0), axis=1), lengths,
                                   atol=1e-12)
        d2, pitch2, yaw2 = inverse_kinematics(points)
        assert d2 == pytest.approx(d, abs=1e-12)
        again = forward_kinematics(d2, pitch2, yaw2, lengths)
        np.testing.assert_allclose(again, points, atol=1e-9)
        # The bending angle of a universal joint: arccos(cos p cos y).
        np.testing.assert_allclose(bending_angles(points),
                                   np.arccos(np.cos(pitch) * np.cos(yaw)), atol=1e-9)


def test_ik_rejects_a_first_point_off_the_feed_axis():
    with pytest.raises(ValueError, match='feed axis'):
        inverse_kinematics([[0.0, 0.1, 0.0], [1.0, 0.1, 0.0]])


def test_bending_angles_of_a_known_chain():
    points = [[-1, 0, 0], [0, 0, 0], [1, 1, 0], [1, 2, 0]]
    np.testing.assert_allclose(np.degrees(bending_angles(points)), [0.0, 45.0, 45.0])
