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

import numpy as np


def joint_rotation(pitch, yaw):
    """Rotation matrix Rz(yaw) @ Ry(pitch) of one universal joint (3 x 3)."""
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array([
        [cy * cp, -sy, cy * sp],
        [sy * cp, cy, sy * sp],
        [-sp, 0.0, cp],
    ])
