"""
Kinematics of a chain of universal joints on a feed axis.

Axis convention (REP 103, shared by the planner, the cable model and the encoders):
    The base frame is the `snake_base` frame: the feed axis is +x, the entry point is the origin.
    Every link has a frame whose x axis points along the link, from joint a_i to a_(i+1).
    Joint i (at a_i) turns link i-1's frame (the base frame for i = 1) into link i's frame by

        R_i = R_(i-1) @ Rz(yaw_i) @ Ry(pitch_i)

    so yaw is the rotation about the previous link's z axis (left/right in the base's xy plane
    for a straight body) and pitch is the rotation about the yoke's new y axis (positive pitch
    turns the link towards -z, as REP 103's right-hand rule gives). A universal joint has no
    roll, so the link frames are fully determined by the angles.
    The bending angle of joint i, the angle between consecutive links, is
    arccos(cos(pitch_i) * cos(yaw_i)); the cone joint limit bounds it.
"""

from collections.abc import Sequence
import math

import numpy as np
import numpy.typing as npt


def joint_rotation(pitch: float, yaw: float) -> np.ndarray:
    """Rotation matrix Rz(yaw) @ Ry(pitch) of one universal joint (3 x 3)."""
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array([
        [cy * cp, -sy, cy * sp],
        [sy * cp, cy, sy * sp],
        [-sp, 0.0, cp],
    ])


def _as_chain_points(points):
    """Return `points` as a float ((n+1), 3) array with n >= 1, or raise ValueError."""
    array = np.asarray(points, dtype=float)
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] < 2:
        raise ValueError(f'joint points must be an (n+1) x 3 array with n >= 1, got shape '
                         f'{array.shape}')
    return array


def forward_kinematics(base_displacement: float, pitch: npt.ArrayLike, yaw: npt.ArrayLike,
                       link_lengths: npt.ArrayLike) -> np.ndarray:
    """
    Return the joint points a_1..a_(n+1) ((n+1) x 3, m) of an arrangement.

    The first joint point is a_1 = (base_displacement - sum(link_lengths), 0, 0): the base
    displacement is the feed travel from the start, where the straight body's tip is at the
    origin. Link i runs along the x axis of R_i = R_(i-1) Rz(yaw_i) Ry(pitch_i), R_0 = I.
    """
    lengths = np.asarray(link_lengths, dtype=float).reshape(-1)
    pitch = np.asarray(pitch, dtype=float).reshape(-1)
    yaw = np.asarray(yaw, dtype=float).reshape(-1)
    n = lengths.size
    if pitch.size != n or yaw.size != n:
        raise ValueError(f'forward_kinematics: {n} links need {n} pitch and yaw angles, got '
                         f'{pitch.size} and {yaw.size}')
    points = np.zeros((n + 1, 3))
    points[0, 0] = float(base_displacement) - float(lengths.sum())
    rotation = np.eye(3)
    for i in range(n):
        rotation = rotation @ joint_rotation(pitch[i], yaw[i])
        points[i + 1] = points[i] + lengths[i] * rotation[:, 0]
    return points


def chain_angles(points: Sequence[Sequence[float]]
                 ) -> tuple[list[float], list[float], list[float]]:
    """
    Return (pitch, yaw, bending) lists of floats for joint points given as 3-tuples.

    The inverse kinematics of the universal-joint chain in plain Python floats (the
    follower's per-step path; `inverse_kinematics` wraps it). Joint i's link direction u in
    the previous link's frame is (cos y cos p, sin y cos p, -sin p), so yaw = atan2(u_y, u_x)
    and pitch = atan2(-u_z, hypot(u_x, u_y)); at pitch = +-90 deg yaw is undefined and 0 is
    used. Yaw is in (-pi, pi], pitch in [-pi/2, pi/2].
    """
    # Frame axes of the previous link (columns of R_(i-1)), starting with the base frame.
    xx, xy, xz = 1.0, 0.0, 0.0
    yx, yy, yz = 0.0, 1.0, 0.0
    zx, zy, zz = 0.0, 0.0, 1.0
    pitch, yaw, bending = [], [], []
    hypot, atan2 = math.hypot, math.atan2
    px, py, pz = points[0]
    for qx, qy, qz in points[1:]:
        dx, dy, dz = qx - px, qy - py, qz - pz
        px, py, pz = qx, qy, qz
        norm = math.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / norm, dy / norm, dz / norm
        # The link direction in the previous link's frame.
        ux = xx * dx + xy * dy + xz * dz
        uy = yx * dx + yy * dy + yz * dz
        uz = zx * dx + zy * dy + zz * dz
        horizontal = hypot(ux, uy)
        pitch.append(atan2(-uz, horizontal))
        bending.append(atan2(hypot(uy, uz), ux))
        # cos/sin of the angles straight from u (no trigonometry needed for the frame).
        if horizontal > 1e-15:
            yaw.append(atan2(uy, ux))
            cy, sy = ux / horizontal, uy / horizontal
        else:
            yaw.append(0.0)
            cy, sy = 1.0, 0.0
        cp, sp = horizontal, -uz
        # R_i = R_(i-1) Rz(y) Ry(p): new y axis = -sy X + cy Y; new z = cy sp X + sy sp Y + cp Z.
        ny = (-sy * xx + cy * yx, -sy * xy + cy * yy, -sy * xz + cy * yz)
        nz = (cy * sp * xx + sy * sp * yx + cp * zx, cy * sp * xy + sy * sp * yy + cp * zy,
              cy * sp * xz + sy * sp * yz + cp * zz)
        xx, xy, xz = dx, dy, dz
        yx, yy, yz = ny
        zx, zy, zz = nz
    return pitch, yaw, bending


def inverse_kinematics(points: npt.ArrayLike) -> tuple[float, np.ndarray, np.ndarray]:
    """
    Return (base_displacement, pitch (n,), yaw (n,)) of joint points ((n+1) x 3, m).

    The inverse of `forward_kinematics`: the link lengths are the distances between
    consecutive points, a_1 must lie on the feed axis (ValueError if it is more than 1e-9 m
    off), and base_displacement = a_1.x + total length.
    """
    array = _as_chain_points(points)
    if abs(array[0, 1]) > 1e-9 or abs(array[0, 2]) > 1e-9:
        raise ValueError(f'inverse_kinematics: a_1 {array[0]} is not on the feed axis (+x)')
    lengths = np.linalg.norm(np.diff(array, axis=0), axis=1)
    if np.any(lengths <= 0.0):
        raise ValueError('inverse_kinematics: two consecutive joint points coincide')
    pitch, yaw, _ = chain_angles(array.tolist())
    return float(array[0, 0] + lengths.sum()), np.array(pitch), np.array(yaw)


def bending_angles(points: npt.ArrayLike) -> np.ndarray:
    """
    Return the bending angle of every joint (n,), rad, of joint points ((n+1) x 3).

    Joint 1's angle is that of link 1 against the feed axis (+x); joint i's is the angle
    between links i-1 and i (eq 12 of the paper), computed with atan2 for accuracy near 0.
    """
    array = _as_chain_points(points)
    links = np.diff(array, axis=0)
    previous = np.vstack([[1.0, 0.0, 0.0], links[:-1]])
    cross = np.linalg.norm(np.cross(previous, links), axis=1)
    dot = np.einsum('ij,ij->i', previous, links)
    return np.arctan2(cross, dot)


def bending_of(pitch: npt.ArrayLike, yaw: npt.ArrayLike) -> np.ndarray:
    """Return the bending angle arccos(cos(pitch) cos(yaw)) of universal joints (rad)."""
    return np.arccos(np.clip(np.cos(pitch) * np.cos(yaw), -1.0, 1.0))


def clamp_to_cone(pitch: npt.ArrayLike, yaw: npt.ArrayLike, limits: npt.ArrayLike
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Scale each joint's (pitch, yaw) towards zero until its bending is within its cone limit.

    Returns (pitch, yaw, clamped) where clamped is a bool array of the joints changed. The
    direction of bending is kept; a bisection on the common scale keeps the result inside the
    cone (the planner's output guard, the bridge's command clamp and the SQP baseline share it).
    """
    pitch = np.array(pitch, dtype=float)
    yaw = np.array(yaw, dtype=float)
    limits = np.broadcast_to(np.asarray(limits, dtype=float), pitch.shape)
    over = bending_of(pitch, yaw) > limits
    if over.any():
        p, y, limit = pitch[over], yaw[over], limits[over]
        low, high = np.zeros(len(p)), np.ones(len(p))
        for _ in range(60):
            mid = 0.5 * (low + high)
            inside = bending_of(mid * p, mid * y) <= limit
            low = np.where(inside, mid, low)
            high = np.where(inside, high, mid)
        pitch[over], yaw[over] = low * p, low * y
    return pitch, yaw, over


# The name of the feed axis in the ROS interface (sensor_msgs/JointState), after the joints'.
FEED_JOINT = 'feed'


def joint_names(n_sections: int) -> list[str]:
    """
    Return the names of the 2 n joint axes in command order: joint_1_pitch, joint_1_yaw, ...

    The names the planner commands and the bridge measures (sensor_msgs/JointState).
    """
    names = []
    for i in range(1, n_sections + 1):
        names += [f'joint_{i}_pitch', f'joint_{i}_yaw']
    return names
