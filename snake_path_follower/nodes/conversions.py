"""
Convert between ROS messages and the arrays of the core library (no node state).

Shared by the nodes: a nav_msgs/Path becomes an N x 3 array of positions in metres, joint
angles become sensor_msgs/JointState commands with the names of the ROS interface
(`joint_<i>_pitch`, `joint_<i>_yaw` for i = 1..n from the base, then `feed`).
"""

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
    # + 0.0 turns numpy's -0.0 (e.g. a zero velocity of a joint that moved down) into 0.0,
    # which is what `ros2 topic echo` and a reader of the commands expect to see.
    msg.position = [float(v) + 0.0 for v in positions]
    msg.velocity = [float(v) + 0.0 for v in velocities]
    return msg
