"""
Convert between ROS messages and the arrays of the core library (no node state).

Shared by the nodes: a nav_msgs/Path becomes an N x 3 array of positions in metres, joint
angles become sensor_msgs/JointState commands with the names of the ROS interface
(`joint_<i>_pitch`, `joint_<i>_yaw` for i = 1..n from the base, then `feed`).
"""

from collections import deque

import numpy as np
from sensor_msgs.msg import JointState
from snake_path_follower.core.kinematics import joint_names  # noqa: F401 (re-exported)

FEED_JOINT = 'feed'


class PathMessageError(ValueError):
    """A nav_msgs/Path that cannot be used as it is; the message says why."""


def path_to_array(msg):
    """Positions of a nav_msgs/Path as an N x 3 float array (m); orientations are ignored."""
    points = np.empty((len(msg.poses), 3))
    for row, pose in enumerate(msg.poses):
        position = pose.pose.position
        points[row] = (position.x, position.y, position.z)
    return points


def check_path_frame(msg, frame_id):
    """
    Raise PathMessageError unless the path and every stamped pose are in `frame_id`.

    An empty frame on a pose means "the path's frame" (nav2 planners leave it so); an empty
    frame on the path itself is refused, since no frame can be assumed safely. A leading '/'
    (ROS 1 style) names the same frame, as in tf2.
    """
    if not msg.header.frame_id:
        raise PathMessageError(f"path has an empty frame_id (expected '{frame_id}')")
    if msg.header.frame_id.lstrip('/') != frame_id.lstrip('/'):
        raise PathMessageError(
            f"path is in frame '{msg.header.frame_id}', expected '{frame_id}' "
            '(transform it first or set the frame_id parameter)')
    for index, pose in enumerate(msg.poses):
        if pose.header.frame_id and pose.header.frame_id.lstrip('/') != frame_id.lstrip('/'):
            raise PathMessageError(
                f"pose {index} is in frame '{pose.header.frame_id}', expected '{frame_id}'")


def path_message_points(msg, frame_id):
    """Check a nav_msgs/Path and return its positions (N x 3); PathMessageError says why not."""
    check_path_frame(msg, frame_id)
    if not msg.poses:
        raise PathMessageError('path is empty (no poses)')
    points = path_to_array(msg)
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise PathMessageError(
            f'path has {int(bad.sum())} pose(s) with NaN or infinite positions '
            f'(first at index {int(np.argmax(bad))})')
    return points


def path_key(msg):
    """
    Return a cheap identity of a nav_msgs/Path: stamp, frame, size and a few positions.

    Enough to tell the two deliveries of one message (two subscriptions) from two messages;
    O(1) whatever the number of poses.
    """
    poses = msg.poses
    picks = tuple((p.pose.position.x, p.pose.position.y, p.pose.position.z)
                  for p in (poses[:1] + poses[len(poses) // 2:len(poses) // 2 + 1] + poses[-1:]))
    stamp = msg.header.stamp
    return (stamp.sec, stamp.nanosec, msg.header.frame_id, len(poses), picks)


class DuplicateDeliveries:
    """
    Tell the second delivery of one message over two subscriptions from a new message.

    A latched publisher matches both of the planner's path subscriptions, so each of its
    messages arrives twice, once on each; a message sent again (even identical) arrives
    again on both. `is_duplicate(key, source)` is True only for the first arrival on the
    *other* subscription of a key seen recently, so every message counts once.
    """

    def __init__(self, memory=8):
        """Remember the last `memory` unmatched deliveries (two bursts may interleave)."""
        self._unmatched = deque(maxlen=memory)

    def is_duplicate(self, key, source):
        """Return True if this delivery repeats a message just seen on the other source."""
        for entry in self._unmatched:
            if entry[0] == key and entry[1] != source:
                self._unmatched.remove(entry)
                return True
        self._unmatched.append((key, source))
        return False


def interleave(pitch, yaw):
    """Per-section pitch and yaw (n,) as the 2 n list pitch_1, yaw_1, pitch_2, ... (floats)."""
    values = np.empty(2 * len(pitch))
    values[0::2] = pitch
    values[1::2] = yaw
    return [float(v) for v in values]


def joint_state(names, positions, velocities, stamp):
    """Return a stamped sensor_msgs/JointState with positions and velocities (no efforts)."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    msg.position = [float(v) for v in positions]
    msg.velocity = [float(v) for v in velocities]
    return msg
