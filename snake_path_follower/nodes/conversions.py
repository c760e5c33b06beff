"""
Convert between ROS messages and the arrays of the core library (no node state).

Shared by the nodes: a nav_msgs/Path becomes an N x 3 array of positions in metres, joint
angles become sensor_msgs/JointState commands with the names of the ROS interface
(`joint_<i>_pitch`, `joint_<i>_yaw` for i = 1..n from the base, then `feed`).
"""

from collections import deque
import struct
from typing import Any

from nav_msgs.msg import Path
import numpy as np
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from snake_path_follower.core.kinematics import (  # noqa: F401 (re-exported)
    FEED_JOINT, joint_names)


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
    check_frames(msg.header.frame_id, [pose.header.frame_id for pose in msg.poses], frame_id)


def check_frames(path_frame, pose_frames, frame_id):
    """Raise PathMessageError unless the path's frame and the poses' are `frame_id`."""
    if not path_frame:
        raise PathMessageError(f"path has an empty frame_id (expected '{frame_id}')")
    if path_frame.lstrip('/') != frame_id.lstrip('/'):
        raise PathMessageError(
            f"path is in frame '{path_frame}', expected '{frame_id}' "
            '(transform it first or set the frame_id parameter)')
    for index, pose_frame in enumerate(pose_frames):
        if pose_frame and pose_frame.lstrip('/') != frame_id.lstrip('/'):
            raise PathMessageError(
                f"pose {index} is in frame '{pose_frame}', expected '{frame_id}'")


def path_message_points(msg, frame_id):
    """Check a nav_msgs/Path and return its positions (N x 3); PathMessageError says why not."""
    check_path_frame(msg, frame_id)
    if not msg.poses:
        raise PathMessageError('path is empty (no poses)')
    return _checked_points(path_to_array(msg))


def _checked_points(points):
    if not len(points):
        raise PathMessageError('path is empty (no poses)')
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise PathMessageError(
            f'path has {int(bad.sum())} pose(s) with NaN or infinite positions '
            f'(first at index {int(np.argmax(bad))})')
    return points


class PathTooLarge(PathMessageError):
    """A path with more poses than the planner takes (max_path_poses)."""


def serialized_path_points(data, frame_id, max_poses):
    """
    Return the positions (N x 3, m) of a serialized nav_msgs/Path, checked as path_message_points.

    The planner subscribes to paths serialized (raw): rclpy's conversion of a Path makes a
    Python object per pose (about 2 s for 100 000 poses, in the executor before any check),
    so the positions are read straight from the CDR bytes with numpy when every pose has the
    same layout (the same frame_id length: always so in practice), and the message is
    converted the usual way otherwise. The pose count is read first: a path over
    `max_poses` is refused (PathTooLarge) before anything else is done with it.
    """
    data = bytes(data)
    if len(data) < 16 or data[0:2] != b'\x00\x01':
        # Not little-endian CDR (or not a Path): the general conversion decides.
        return _converted_path_points(data, frame_id, max_poses)
    try:
        frame, count, first, rest = _path_layout(data)
    except (struct.error, ValueError, UnicodeDecodeError):
        return _converted_path_points(data, frame_id, max_poses)
    _check_size(count, max_poses)
    if count == 0 or rest is None:
        return _converted_path_points(data, frame_id, max_poses)
    check_frames(frame, [], frame_id)
    first_frame, first_position = first
    offset, stride, name_length, position_offset, name = rest
    others = count - 1
    # Annotated for numpy 1.26's stubs (Ubuntu 24.04's numpy), which cannot infer them.
    lengths: np.ndarray = np.ndarray((others,), '<u4', data, offset + 8, (stride,))
    names: np.ndarray = np.ndarray((others, name_length), np.uint8, data, offset + 12,
                                   (stride, 1))
    if np.any(lengths != name_length + 1) or np.any(names != np.frombuffer(name, np.uint8)):
        return _converted_path_points(data, frame_id, max_poses)
    points = np.empty((count, 3))
    points[0] = first_position
    points[1:] = np.ndarray((others, 3), '<f8', data, offset + position_offset, (stride, 8))
    check_frames(frame, [first_frame, name.decode()], frame_id)
    return _checked_points(points)


def _path_layout(data):
    """Return (frame, count, (first pose's frame, position), rest layout or None) of CDR."""
    def aligned(position, size):
        relative = position - 4  # CDR aligns relative to the end of the encapsulation header
        return position + (-relative % size)

    def string(position):
        (length,) = struct.unpack_from('<I', data, position)
        if length < 1:
            raise ValueError('string without its terminator')
        text = data[position + 4:position + 3 + length].decode()
        return text, position + 4 + length

    position = 4 + 8  # encapsulation, header.stamp
    frame, position = string(position)
    position = aligned(position, 4)
    (count,) = struct.unpack_from('<I', data, position)
    position += 4
    if count == 0:
        return frame, 0, None, None
    # The first pose (its start may be aligned differently from the others).
    first_frame, after = string(aligned(position, 4) + 8)
    doubles = aligned(after, 8)
    first_position = struct.unpack_from('<3d', data, doubles)
    position = doubles + 56
    if count == 1:
        return frame, 1, (first_frame, first_position), None
    # The second pose: every later one has its layout if their frame_ids are as long.
    offset = aligned(position, 4)
    name, after = string(offset + 8)
    doubles = aligned(after, 8)
    stride = doubles + 56 - offset
    # The end: the last pose, then at most the padding to a multiple of 4 bytes.
    if not 0 <= len(data) - (offset + stride * (count - 1)) < 4 or stride % 8:
        return frame, count, (first_frame, first_position), None
    encoded = name.encode()
    layout = (offset, stride, len(encoded), doubles - offset, encoded)
    return frame, count, (first_frame, first_position), layout


def _converted_path_points(data, frame_id, max_poses):
    msg = deserialize_message(data, Path)
    _check_size(len(msg.poses), max_poses)
    return path_message_points(msg, frame_id)


def _check_size(count, max_poses):
    if count > max_poses:
        raise PathTooLarge(f'path has {count} poses, more than max_path_poses ({max_poses}); '
                           'resample it before sending (the planner uses one point every '
                           'sampling_interval)')


def path_key(data):
    """
    Return a cheap identity of a serialized nav_msgs/Path: its size and a few slices.

    Enough to tell the two deliveries of one message (two subscriptions) from two messages
    (the stamp and the first poses are at the start, the last pose at the end); O(1)
    whatever the number of poses.
    """
    data = bytes(data)
    middle = len(data) // 2
    return (len(data), data[:160], data[middle:middle + 64], data[-64:])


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
        self._unmatched: deque[tuple[Any, Any]] = deque(maxlen=memory)  # (key, source)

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


def stamp_seconds(stamp):
    """Return a builtin_interfaces/Time (a header stamp) in seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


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
