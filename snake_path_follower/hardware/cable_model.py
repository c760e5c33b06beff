"""
Cable kinematics of the snake: joint angles <-> lengths of the driving cables (numpy only).

Geometry (axis convention of `snake_path_follower.core.kinematics`):
    Section (link) i is bent by three cables, 120 deg apart, anchored at the section's end disk.
    They run back to the actuation pack through the holes of every disk before it, so the
    cables of section i cross joints 1..i. Cable k of section i sits at the angle
    psi = section_phase[i] + k * 2 pi / 3 about the link x axis (psi = 0 on the link's +y axis,
    growing towards +z), at the radius hole_radius[i]; the holes of all disks are aligned, so the
    cable keeps the same (radius, psi) in every link frame.

    Joint j has a disk on each side, disk_offset[j] = h from the joint centre: the hole before the
    joint is q_before = (-h, r cos psi, r sin psi) in link j-1's frame (the base frame for j = 1),
    the hole after it q_after = (+h, r cos psi, r sin psi) in link j's frame. Across the joint the
    cable is the straight segment between the two holes, of length

        |J_j q_after - q_before|,   J_j = Rz(yaw_j) Ry(pitch_j)  (kinematics.joint_rotation)

    which depends on joint j's own angles only (a universal joint has no roll). For a bend by
    theta in the plane of the cable this is 2 |h cos(theta / 2) - r sin(theta / 2)| (minus on
    the inside of the bend), and 2 h when straight.

    Between the joints the cable runs straight inside a link, which does not depend on the
    angles: in link j from its proximal disk (+h_j after joint j) to its distal disk (-h_(j+1)
    before joint j+1; the tip link's end disk uses h_n). A cable's length is measured from the
    hole of the base disk before joint 1 to its anchor on section i's end disk, so the straight
    length of section i's cables is L_1 + ... + L_i + h_1 - h_(i+1) (the distance of section i's
    end disk from the base disk, for equal disk offsets).

Servo and feed scaling (see ServoScaling, FeedScaling) turn length changes and the feed
position into drive counts; DriveLimits clamps counts to a drive's travel.
"""

import math
from typing import Tuple

import numpy as np
from numpy.typing import ArrayLike

from snake_path_follower.core.kinematics import joint_rotation

CABLES_PER_SECTION = 3
# Paper hardware (section 2 of the seed paper): 6 sections of 185 mm.
DEFAULT_LINK_LENGTH = 0.185


def _per_section(value, n_sections, name, positive=True):
    """Broadcast a scalar or (n,) parameter to a float array of shape (n,), validated."""
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        array = np.full(n_sections, float(array))
    if array.shape != (n_sections,):
        raise ValueError(
            f'{name} must be a scalar or have one value per section ({n_sections}), '
            f'got shape {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{name} must be finite, got {array}')
    if positive and np.any(array <= 0.0):
        raise ValueError(f'{name} must be positive, got {array}')
    return array


def _crossing_lengths(pitch, yaw, radius, offset, cos_psi, sin_psi):
    """
    Length of cable segments across joints, and its derivatives by pitch and yaw.

    All arguments broadcast against each other. Returns (length, d length / d pitch,
    d length / d yaw). Written out component by component (J q_after with
    J = Rz(yaw) Ry(pitch)) so that it vectorises without building rotation matrices.
    """
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rc = radius * cos_psi
    rs = radius * sin_psi
    # Ry(pitch) q_after, then Rz(yaw) of that.
    ax = cp * offset + sp * rs
    az = -sp * offset + cp * rs
    ux = cy * ax - sy * rc
    uy = sy * ax + cy * rc
    # Segment vector d = J q_after - q_before.
    dx = ux + offset
    dy = uy - rc
    dz = az - rs
    length = np.sqrt(dx * dx + dy * dy + dz * dz)
    # d(J q_after)/d pitch = Rz(yaw) (az, 0, -ax); d/d yaw = (-uy, ux, 0).
    d_pitch = (dx * cy * az + dy * sy * az - dz * ax) / length
    d_yaw = (-dx * uy + dy * ux) / length
    return length, d_pitch, d_yaw


class CableModel:
    """Exact cable lengths of a snake whose sections are each bent by three cables."""

    def __init__(self, n_sections: int, hole_radius: ArrayLike, disk_offset: ArrayLike,
                 section_phase: ArrayLike, link_lengths: ArrayLike = DEFAULT_LINK_LENGTH) -> None:
        """
        Build the model; parameters are scalars (all sections alike) or one value per section.

        n_sections: number of sections (= joints).
        hole_radius: radius of the circle of section i's cable holes (m), the same in every
            disk the cables pass.
        disk_offset: distance of the disk faces from the centre of joint j, on each side (m).
        section_phase: angle of section i's cable 0 about the link x axis (rad, from +y to +z).
        link_lengths: joint-to-joint length of each link (m); only the constant straight parts
            of the cables depend on it, never a length change.
        """
        n_sections = int(n_sections)
        if n_sections < 1:
            raise ValueError(f'n_sections must be at least 1, got {n_sections}')
        self.n_sections = n_sections
        self.hole_radius = _per_section(hole_radius, n_sections, 'hole_radius')
        self.disk_offset = _per_section(disk_offset, n_sections, 'disk_offset')
        self.section_phase = _per_section(section_phase, n_sections, 'section_phase',
                                          positive=False)
        self.link_lengths = _per_section(link_lengths, n_sections, 'link_lengths')
        offsets_after = np.append(self.disk_offset[1:], self.disk_offset[-1])
        if np.any(self.link_lengths < self.disk_offset + offsets_after):
            raise ValueError('every link must be at least as long as its two disk offsets')
        # psi[i, k]: angle of cable k of section i.
        self.cable_angles = (self.section_phase[:, None]
                             + np.arange(CABLES_PER_SECTION)[None, :] * 2.0 * np.pi / 3.0)
        self._cos_psi = np.cos(self.cable_angles)
        self._sin_psi = np.sin(self.cable_angles)
        # crosses[j, i]: the cables of section i cross joint j (j <= i).
        self._crosses = np.tril(np.ones((n_sections, n_sections), dtype=bool)).T
        # Per (joint j, section i, cable k): the radius of section i's cables, offset of joint j.
        self._radius_jik = np.broadcast_to(self.hole_radius[None, :, None],
                                           (n_sections, n_sections, CABLES_PER_SECTION))
        self._offset_jik = np.broadcast_to(self.disk_offset[:, None, None],
                                           (n_sections, n_sections, CABLES_PER_SECTION))
        # Straight parts inside the links (constant): section i's cable runs through links
        # 1..i, from each link's proximal disk to its distal disk.
        interior = self.link_lengths - self.disk_offset - offsets_after
        self._interior_lengths = np.cumsum(interior)
        self._straight = (np.cumsum(2.0 * self.disk_offset) + self._interior_lengths)[:, None] \
            * np.ones(CABLES_PER_SECTION)

    def straight_lengths(self) -> np.ndarray:
        """Lengths of all cables (n, 3) when the body is straight (m)."""
        return self._straight.copy()

    def crossing_length(self, joint: int, section: int, cable: int, pitch: float,
                        yaw: float) -> float:
        """Length of one cable's segment across one joint, by rotation matrix (reference)."""
        r = self.hole_radius[section]
        h = self.disk_offset[joint]
        psi = self.cable_angles[section, cable]
        q_after = np.array([h, r * math.cos(psi), r * math.sin(psi)])
        q_before = np.array([-h, r * math.cos(psi), r * math.sin(psi)])
        return float(np.linalg.norm(joint_rotation(pitch, yaw) @ q_after - q_before))

    def cable_lengths(self, pitch: ArrayLike, yaw: ArrayLike) -> np.ndarray:
        """
        Lengths of all cables (m) for the joint angles.

        pitch, yaw: (..., n) rad. Returns (..., n, 3): [..., i, k] is cable k of section i.
        """
        pitch = np.asarray(pitch, dtype=float)
        yaw = np.asarray(yaw, dtype=float)
        if pitch.shape[-1:] != (self.n_sections,) or yaw.shape[-1:] != (self.n_sections,):
            raise ValueError(
                f'pitch and yaw need {self.n_sections} angles each, got shapes '
                f'{pitch.shape} and {yaw.shape}')
        # [..., j, i, k]: segment of cable (i, k) across joint j.
        segments, _, _ = _crossing_lengths(
            pitch[..., :, None, None], yaw[..., :, None, None],
            self._radius_jik, self._offset_jik, self._cos_psi[None], self._sin_psi[None])
        crossing = np.sum(np.where(self._crosses[:, :, None], segments, 0.0), axis=-3)
        return crossing + self._interior_lengths[:, None]

    def length_changes(self, pitch: ArrayLike, yaw: ArrayLike) -> np.ndarray:
        """Cable lengths minus their straight lengths (..., n, 3); negative = pulled in."""
        return self.cable_lengths(pitch, yaw) - self._straight

    def joint_angles(self, lengths: ArrayLike, tolerance: float = 1e-13,
                     max_iterations: int = 20) -> Tuple[np.ndarray, np.ndarray]:
        """
        Joint angles (pitch, yaw), each (n,), from the lengths of all cables (n, 3).

        Solved from the base outward: section 1's cables cross joint 1 only, so its two angles
        follow from three lengths (Gauss-Newton, least squares when the lengths disagree, e.g.
        stretched cables); then joint 1's now known share is taken off the lengths of every
        later section's cables, which leaves section 2's cables with joint 2 alone, and so on.
        Raises ValueError if a joint does not converge (lengths no joint angle can produce).
        """
        lengths = np.asarray(lengths, dtype=float)
        n = self.n_sections
        if lengths.shape != (n, CABLES_PER_SECTION):
            raise ValueError(f'lengths must have shape ({n}, 3), got {lengths.shape}')
        if not np.all(np.isfinite(lengths)):
            raise ValueError('cable lengths must be finite')
        # remaining[i, k]: what of cable (i, k) is still unexplained by the joints solved so far.
        remaining = lengths - self._interior_lengths[:, None]
        pitch = np.zeros(n)
        yaw = np.zeros(n)
        for j in range(n):
            pitch[j], yaw[j] = self._solve_joint(
                j, remaining[j], tolerance, max_iterations)
            if j + 1 < n:
                later, _, _ = _crossing_lengths(
                    pitch[j], yaw[j], self.hole_radius[j + 1:, None], self.disk_offset[j],
                    self._cos_psi[j + 1:], self._sin_psi[j + 1:])
                remaining[j + 1:] -= later
        return pitch, yaw

    def _solve_joint(self, joint, crossing, tolerance, max_iterations):
        """Gauss-Newton for one joint's (pitch, yaw) from its section's 3 crossing lengths."""
        r = float(self.hole_radius[joint])
        h = float(self.disk_offset[joint])
        cos_psi = self._cos_psi[joint].tolist()
        sin_psi = self._sin_psi[joint].tolist()
        targets = crossing.tolist()
        # Small-angle start: delta length_k ~ r (pitch sin psi_k - yaw cos psi_k); with three
        # cables 120 deg apart the least-squares solution is the first Fourier coefficient.
        pitch = sum((t - 2.0 * h) * s for t, s in zip(targets, sin_psi)) * 2.0 / (3.0 * r)
        yaw = -sum((t - 2.0 * h) * c for t, c in zip(targets, cos_psi)) * 2.0 / (3.0 * r)
        # Scalar maths: three cables are far too few for numpy's per-call overhead to pay off.
        for _ in range(max_iterations):
            cp, sp = math.cos(pitch), math.sin(pitch)
            cy, sy = math.cos(yaw), math.sin(yaw)
            jtj00 = jtj01 = jtj11 = jtr0 = jtr1 = 0.0
            for c, s, target in zip(cos_psi, sin_psi, targets):
                rc, rs = r * c, r * s
                ax = cp * h + sp * rs
                az = -sp * h + cp * rs
                ux = cy * ax - sy * rc
                uy = sy * ax + cy * rc
                dx, dy, dz = ux + h, uy - rc, az - rs
                length = math.sqrt(dx * dx + dy * dy + dz * dz)
                g_pitch = (dx * cy * az + dy * sy * az - dz * ax) / length
                g_yaw = (dy * ux - dx * uy) / length
                residual = length - target
                jtj00 += g_pitch * g_pitch
                jtj01 += g_pitch * g_yaw
                jtj11 += g_yaw * g_yaw
                jtr0 += g_pitch * residual
                jtr1 += g_yaw * residual
            det = jtj00 * jtj11 - jtj01 * jtj01
            if not det > 0.0:
                break
            step_pitch = (jtj11 * jtr0 - jtj01 * jtr1) / det
            step_yaw = (jtj00 * jtr1 - jtj01 * jtr0) / det
            pitch -= step_pitch
            yaw -= step_yaw
            if abs(step_pitch) < tolerance and abs(step_yaw) < tolerance:
                return pitch, yaw
        raise ValueError(
            f'cable lengths of section {joint + 1} match no angles of joint {joint + 1} '
            f'(Gauss-Newton did not converge)')


def _direction(direction):
    """Validate a drive direction (+1 or -1)."""
    if direction not in (1, -1):
        raise ValueError(f'direction must be +1 or -1, got {direction}')
    return int(direction)


class ServoScaling:
    """
    Cable length change <-> position counts of the servo that winds the cable on a pulley.

    counts = zero_offset + direction * counts_per_metre * (pretension - length_change)
    counts_per_metre = gear_ratio * counts_per_rev / (2 pi pulley_radius)

    length_change is the cable length minus its straight length (m), negative when the cable is
    pulled in; pulling the cable in raises the counts for direction +1. zero_offset is the
    count at which the cable is just taut with the body straight; pretension (m) is the extra
    cable taken up at a length change of zero, to keep every cable in tension. gear_ratio is
    motor turns per pulley turn, counts_per_rev counts per motor turn. Counts are returned as
    floats (exact round trip); round them (np.rint) where they go onto the bus.
    """

    def __init__(self, pulley_radius: float, gear_ratio: float, counts_per_rev: float,
                 direction: int = 1, zero_offset: float = 0.0, pretension: float = 0.0) -> None:
        """Store the drive train of one servo (see the class docstring for the formula)."""
        if not pulley_radius > 0.0 or not gear_ratio > 0.0 or not counts_per_rev > 0:
            raise ValueError('pulley_radius, gear_ratio and counts_per_rev must be positive')
        self.pulley_radius = float(pulley_radius)
        self.gear_ratio = float(gear_ratio)
        self.counts_per_rev = float(counts_per_rev)
        self.direction = _direction(direction)
        self.zero_offset = float(zero_offset)
        self.pretension = float(pretension)
        self.counts_per_metre = (self.gear_ratio * self.counts_per_rev
                                 / (2.0 * math.pi * self.pulley_radius))

    def to_counts(self, length_change: ArrayLike) -> np.ndarray:
        """Servo counts for a cable length change (m); arrays work element-wise."""
        taken_up = self.pretension - np.asarray(length_change, dtype=float)
        return self.zero_offset + self.direction * self.counts_per_metre * taken_up

    def to_length_change(self, counts: ArrayLike) -> np.ndarray:
        """Cable length change (m) for servo counts; the inverse of to_counts."""
        taken_up = (np.asarray(counts, dtype=float) - self.zero_offset) / (
            self.direction * self.counts_per_metre)
        return self.pretension - taken_up


class FeedScaling:
    """
    Feed (base) position <-> counts of the linear feed drive.

    counts = zero_offset + direction * counts_per_metre * x, x the base displacement along the
    feed axis (m, +x of snake_base).
    """

    def __init__(self, counts_per_metre: float, direction: int = 1,
                 zero_offset: float = 0.0) -> None:
        """Store the feed drive's scale."""
        if not counts_per_metre > 0.0:
            raise ValueError('counts_per_metre must be positive')
        self.counts_per_metre = float(counts_per_metre)
        self.direction = _direction(direction)
        self.zero_offset = float(zero_offset)

    def to_counts(self, x: ArrayLike) -> np.ndarray:
        """Feed drive counts for the base displacement x (m)."""
        return self.zero_offset + self.direction * self.counts_per_metre * np.asarray(
            x, dtype=float)

    def to_position(self, counts: ArrayLike) -> np.ndarray:
        """Return the base displacement (m) for feed drive counts; the inverse of to_counts."""
        return (np.asarray(counts, dtype=float) - self.zero_offset) / (
            self.direction * self.counts_per_metre)

    def to_velocity(self, count_change: float, interval: float) -> float:
        """Return the feed velocity (m/s) of a change of counts over `interval` seconds."""
        return count_change / (self.direction * self.counts_per_metre) / interval


class EncoderScaling:
    """
    Joint encoder counts <-> joint angles (rad), channels in planner order.

    angle = direction * (counts - zero_offset) / counts_per_rad, per channel (pitch_1, yaw_1,
    pitch_2, ...); the one place this conversion is written (master and simulated robot).
    """

    def __init__(self, counts_per_rad: float, directions: ArrayLike,
                 zero_offsets: ArrayLike) -> None:
        """Store the scale; `directions` and `zero_offsets` have one value per channel."""
        if not counts_per_rad > 0.0:
            raise ValueError('counts_per_rad must be positive')
        self.counts_per_rad = float(counts_per_rad)
        self.directions = np.asarray(directions, dtype=float)
        self.zero_offsets = np.asarray(zero_offsets, dtype=float)
        if self.directions.shape != self.zero_offsets.shape:
            raise ValueError('one direction and one zero offset per encoder channel')

    def to_angles(self, counts: ArrayLike) -> np.ndarray:
        """Return the joint angles (rad) of encoder counts (NaN stays NaN)."""
        return self.directions * (np.asarray(counts, dtype=float) - self.zero_offsets) \
            / self.counts_per_rad

    def to_counts(self, angles: ArrayLike) -> np.ndarray:
        """Return the encoder counts of joint angles (rad); the inverse of to_angles."""
        return self.zero_offsets + self.directions * np.asarray(angles, dtype=float) \
            * self.counts_per_rad

    def to_rates(self, count_changes: ArrayLike, intervals: np.ndarray) -> np.ndarray:
        """Return joint velocities (rad/s) of count changes over intervals (s); 0 where <= 0."""
        count_changes = np.asarray(count_changes, dtype=float)
        with np.errstate(invalid='ignore', divide='ignore'):
            rates = np.where(intervals > 0, self.directions * count_changes
                             / self.counts_per_rad / intervals, 0.0)
        return np.nan_to_num(rates)

    def rezeroed(self, counts: ArrayLike) -> 'EncoderScaling':
        """Return this scaling with `counts` as the new zero (angle 0 at these counts)."""
        return EncoderScaling(self.counts_per_rad, self.directions, counts)


class DriveLimits:
    """Travel limits of a drive in counts (scalars or arrays, element-wise)."""

    def __init__(self, min_counts: ArrayLike, max_counts: ArrayLike) -> None:
        """Store the limits; min must not exceed max."""
        self.min_counts = np.asarray(min_counts, dtype=float)
        self.max_counts = np.asarray(max_counts, dtype=float)
        if np.any(self.min_counts > self.max_counts):
            raise ValueError('min_counts must not exceed max_counts')

    def contains(self, counts: ArrayLike) -> np.ndarray:
        """Return True where counts are within the travel (inclusive)."""
        counts = np.asarray(counts, dtype=float)
        return (counts >= self.min_counts) & (counts <= self.max_counts)

    def clamp(self, counts: ArrayLike) -> np.ndarray:
        """Return the counts limited to the travel."""
        return np.clip(np.asarray(counts, dtype=float), self.min_counts, self.max_counts)
