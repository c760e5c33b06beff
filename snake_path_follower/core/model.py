"""The manipulator model: sections on a feed axis, with a cone joint limit at every joint."""

import math

import numpy as np
import numpy.typing as npt


class SnakeModel:
    """
    A chain of `n` sections on a feed axis (+x) with a cone limit on every joint.

    The arguments:
        link_lengths: (n,) section lengths, m (1 to a few hundred sections, each > 0).
        joint_limits: cone half-angle of the bending angle, rad; one value for every joint or
            (n,) values, joint 1 (on the base, against the feed axis) first. Each in (0, pi).
        feed_stroke: how far the base can travel along +x, m (default: the total length).

    The base displacement d is how far the base has travelled from its start: the first joint
    point is a_1 = (d - total_length, 0, 0), so at d = 0 the straight body lies on the feed axis
    with its tip at the entry point (the origin).
    """

    def __init__(self, link_lengths: npt.ArrayLike, joint_limits: npt.ArrayLike,
                 feed_stroke: float | None = None) -> None:
        """Validate and store the section lengths, joint limits and feed stroke."""
        lengths = np.array(link_lengths, dtype=float).reshape(-1)
        if lengths.size < 1:
            raise ValueError('SnakeModel: needs at least one section')
        if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0.0):
            raise ValueError(f'SnakeModel: every link length must be a positive number of '
                             f'metres, got {lengths}')
        limits = np.array(joint_limits, dtype=float).reshape(-1)
        if limits.size == 1:
            limits = np.full(lengths.size, limits[0])
        if limits.size != lengths.size:
            raise ValueError(f'SnakeModel: joint_limits must be one value or one per joint '
                             f'({lengths.size}), got {limits.size}')
        if not np.all(np.isfinite(limits)) or np.any(limits <= 0.0) or np.any(
                limits >= math.pi):
            raise ValueError(f'SnakeModel: every joint limit must be in (0, pi) rad, got '
                             f'{limits}')
        total = float(lengths.sum())
        stroke = total if feed_stroke is None else float(feed_stroke)
        if not math.isfinite(stroke) or stroke <= 0.0:
            raise ValueError(f'SnakeModel: feed_stroke must be a positive number of metres, '
                             f'got {feed_stroke}')
        lengths.setflags(write=False)
        limits.setflags(write=False)
        self._lengths = lengths
        self._limits = limits
        self._total = total
        self._stroke = stroke

    @classmethod
    def uniform(cls, n_sections: int, link_length: float, joint_limit: float,
                feed_stroke: float | None = None) -> 'SnakeModel':
        """Return a model of `n_sections` equal sections with one joint limit."""
        return cls(np.full(int(n_sections), float(link_length)), joint_limit, feed_stroke)

    @property
    def link_lengths(self) -> np.ndarray:
        """Return the section lengths (n,), m (read-only)."""
        return self._lengths

    @property
    def joint_limits(self) -> np.ndarray:
        """Return the cone joint limit of every joint (n,), rad (read-only)."""
        return self._limits

    @property
    def n_sections(self) -> int:
        """Return the number of sections (= joints)."""
        return int(self._lengths.size)

    @property
    def total_length(self) -> float:
        """Return the total body length, m."""
        return self._total

    @property
    def feed_stroke(self) -> float:
        """Return the travel of the base along the feed axis, m."""
        return self._stroke

    def base_point(self, base_displacement: float) -> np.ndarray:
        """Return the first joint point a_1 for the base at `base_displacement` (m)."""
        return np.array([float(base_displacement) - self._total, 0.0, 0.0])

    def straight_points(self, base_displacement: float) -> np.ndarray:
        """Return the joint points ((n+1) x 3) of the straight body on the feed axis."""
        x = float(base_displacement) - self._total + np.concatenate(
            [[0.0], np.cumsum(self._lengths)])
        points = np.zeros((x.size, 3))
        points[:, 0] = x
        return points

    def __repr__(self):
        """Return a short description."""
        return (f'SnakeModel({self.n_sections} sections, {self._total:.4f} m, '
                f'limits {np.degrees(self._limits.min()):.2f}-'
                f'{np.degrees(self._limits.max()):.2f} deg, stroke {self._stroke:.4f} m)')
