"""Path messages to arrays and joint commands to JointState: the checks a path goes through."""

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import numpy as np
import pytest
from snake_path_follower.nodes.conversions import (
    interleave, joint_names, joint_state, path_message_points, PathMessageError)


def path(points, frame='snake_base', pose_frame=None):
    msg = Path()
    msg.header.frame_id = frame
    for x, y, z in points:
        pose = PoseStamped()
        pose.header.frame_id = frame if pose_frame is None else pose_frame
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = x, y, z
        msg.poses.append(pose)
    return msg


def test_positions_in_order():
    points = path_message_points(path([(0, 0, 0), (0.1, 0.2, 0.3)]), 'snake_base')
    np.testing.assert_array_equal(points, [[0, 0, 0], [0.1, 0.2, 0.3]])


@pytest.mark.parametrize('msg, word', [
    (path([]), 'empty'),
    (path([(0, 0, 0)], frame=''), 'empty frame_id'),
    (path([(0, 0, 0)], frame='map'), "frame 'map'"),
    (path([(0, 0, 0), (1, 0, 0)], pose_frame='odom'), "pose 0 is in frame 'odom'"),
    (path([(0, 0, 0), (math.nan, 0, 0)]), 'NaN'),
    (path([(0, 0, 0), (0, -math.inf, 0)]), 'infinite'),
])
def test_unusable_messages_say_why(msg, word):
    with pytest.raises(PathMessageError, match=word):
        path_message_points(msg, 'snake_base')


def test_frames_as_tf2_reads_them():
    # Empty pose frames mean the path's frame; a leading slash names the same frame.
    assert len(path_message_points(path([(0, 0, 0), (1, 0, 0)], pose_frame=''), 'snake_base'))
    assert len(path_message_points(path([(0, 0, 0), (1, 0, 0)], frame='/snake_base'),
                                   'snake_base'))


def test_joint_commands_layout():
    assert joint_names(2) == ['joint_1_pitch', 'joint_1_yaw', 'joint_2_pitch', 'joint_2_yaw']
    assert interleave(np.array([1.0, 3.0]), np.array([2.0, 4.0])) == [1.0, 2.0, 3.0, 4.0]
    msg = joint_state(['feed'], [0.5], [0.1], Time(sec=3))
    assert msg.name == ['feed'] and list(msg.position) == [0.5] and list(msg.velocity) == [0.1]
    assert msg.header.stamp.sec == 3


def test_commands_carry_no_negative_zero():
    pitch, yaw = np.array([-0.0, 0.1]), np.array([0.0, -0.0])
    msg = joint_state(joint_names(2), interleave(pitch, yaw), interleave(-pitch * 0.0, yaw),
                      Time())
    assert list(msg.position) == [0.0, 0.0, 0.1, 0.0]
    assert all(math.copysign(1.0, v) == 1.0 for v in [*msg.position, *msg.velocity] if v == 0.0)
