"""Path messages to arrays and joint commands to JointState: the checks a path goes through."""

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from snake_path_follower.nodes import conversions
from snake_path_follower.nodes.conversions import (
    DuplicateDeliveries, interleave, joint_names, joint_state, path_key, path_message_points,
    PathMessageError, PathTooLarge, serialized_path_points)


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


def test_a_message_delivered_on_both_subscriptions_counts_once():
    deliveries = DuplicateDeliveries()
    first = path_key(serialize_message(path([[0, 0, 0], [1, 0, 0]])))
    second = path_key(serialize_message(path([[0, 0, 0]])))
    # A latched publisher: each message on both subscriptions, in either order.
    assert not deliveries.is_duplicate(first, 'latched')
    assert deliveries.is_duplicate(first, 'volatile')
    assert not deliveries.is_duplicate(second, 'volatile')
    assert deliveries.is_duplicate(second, 'latched')
    # The same message sent again is new again; a volatile publisher's repeats all count.
    assert not deliveries.is_duplicate(first, 'latched')
    assert deliveries.is_duplicate(first, 'volatile')
    assert not deliveries.is_duplicate(first, 'volatile')
    assert not deliveries.is_duplicate(first, 'volatile')
    # Two bursts interleaved: L1 L2 V1 V2.
    third = path_key(serialize_message(path([[0, 0, 0], [2, 0, 0]])))
    fresh = DuplicateDeliveries()
    assert [fresh.is_duplicate(k, s) for k, s in ((first, 'latched'), (third, 'latched'),
                                                  (first, 'volatile'), (third, 'volatile'))] \
        == [False, False, True, True]


@pytest.mark.parametrize('frame', ['snake_base', '', '/snake_base', 'map', 'abc'])
@pytest.mark.parametrize('count', [0, 1, 2, 3, 50])
@pytest.mark.parametrize('pose_frames', ['same', 'empty', 'mixed'])
def test_serialized_paths_read_as_the_converted_message(frame, count, pose_frames):
    rng = np.random.default_rng(count)
    points = rng.normal(size=(count, 3))
    if count > 2:
        points[1, 2] = math.nan if frame == 'abc' else points[1, 2]
    msg = path(points, frame, pose_frame={'same': None, 'empty': ''}.get(pose_frames, ''))
    if pose_frames == 'mixed':
        for pose in msg.poses[::2]:
            pose.header.frame_id = 'snake_base'
    try:
        expected, error = path_message_points(msg, 'snake_base'), None
    except PathMessageError as caught:
        expected, error = None, str(caught)
    try:
        got, got_error = serialized_path_points(serialize_message(msg), 'snake_base', 100), None
    except PathMessageError as caught:
        got, got_error = None, str(caught)
    assert got_error == error
    if expected is not None:
        np.testing.assert_array_equal(got, expected)


def test_a_long_path_is_read_from_its_bytes_and_an_oversized_one_refused_first(monkeypatch):
    points = np.column_stack([np.linspace(0.0, 1.0, 2000), np.zeros(2000), np.zeros(2000)])
    data = serialize_message(path(points))
    # The bytes are read directly: the per-pose conversion is not used at all.
    monkeypatch.setattr(conversions, '_converted_path_points', None)
    np.testing.assert_array_equal(serialized_path_points(data, 'snake_base', 2000), points)
    with pytest.raises(PathTooLarge, match='2000 poses, more than max_path_poses \\(1999\\)'):
        serialized_path_points(data, 'snake_base', 1999)
