"""
Measurements shared by the benchmarks: deviation from the ideal path, bending, timing summaries.

Deviations are measured here, independently of the follower's own bookkeeping, against the
dense ideal path of the scenario (not the target points the follower sees), extended by the
feed axis behind the entry point, where the part of the body not yet fed in lies.
"""

import math

import numpy as np
from scipy.spatial import cKDTree

# Points per link at which the body's distance from the path is sampled (the envelope).
BODY_SAMPLES_PER_LINK = 24


class PathDistance:
    """Exact distance of points from a dense polyline, fast through a k-d tree of its vertices."""

    def __init__(self, dense_points, feed_axis_length):
        """dense_points: K x 3 ideal path from the origin; feed_axis_length: m behind it."""
        dense = np.asarray(dense_points, dtype=float)
        step = float(np.median(np.linalg.norm(np.diff(dense, axis=0), axis=1)))
        # The feed axis, sampled as densely as the path so the tree's neighbours stay local.
        count = max(2, int(math.ceil(feed_axis_length / step)) + 1)
        behind = np.zeros((count, 3))
        behind[:, 0] = np.linspace(-feed_axis_length, 0.0, count)
        self.vertices = np.vstack([behind[:-1], dense])
        self._tree = cKDTree(self.vertices)
        self._starts = self.vertices[:-1]
        self._segments = np.diff(self.vertices, axis=0)
        self._seg_sq = np.maximum(np.einsum('ij,ij->i', self._segments, self._segments), 1e-300)

    def distances(self, points, neighbours=8):
        """Distances (M,) of points (M x 3) from the polyline."""
        points = np.atleast_2d(np.asarray(points, dtype=float))
        _, nearest = self._tree.query(points, k=neighbours)
        # The segments on either side of the nearest vertices; on a smooth path sampled far
        # finer than its radius of curvature the foot of the perpendicular is on one of them.
        candidates = np.concatenate([nearest - 1, nearest], axis=1)
        candidates = np.clip(candidates, 0, len(self._segments) - 1)
        starts = self._starts[candidates]
        segments = self._segments[candidates]
        rel = points[:, None, :] - starts
        t = np.clip(np.einsum('mkj,mkj->mk', rel, segments) / self._seg_sq[candidates], 0, 1)
        gaps = rel - t[:, :, None] * segments
        return np.sqrt(np.min(np.einsum('mkj,mkj->mk', gaps, gaps), axis=1))


def body_samples(points, per_link=BODY_SAMPLES_PER_LINK):
    """Points along every link of a polyline body ((n+1) x 3 joints -> (n * per_link + 1) x 3)."""
    points = np.asarray(points, dtype=float)
    fractions = np.arange(per_link) / per_link
    along = points[:-1, None, :] + fractions[None, :, None] * np.diff(points, axis=0)[:, None]
    return np.vstack([along.reshape(-1, 3), points[-1:]])


def bending_angles(points):
    """Angles (n,) between consecutive links; the first against the feed axis (+x)."""
    points = np.asarray(points, dtype=float)
    links = np.diff(points, axis=0)
    links = links / np.linalg.norm(links, axis=1, keepdims=True)
    previous = np.vstack([[1.0, 0.0, 0.0], links[:-1]])
    cosines = np.clip(np.einsum('ij,ij->i', previous, links), -1.0, 1.0)
    return np.arccos(cosines)


def deviation_summary(distance, arrangements_points):
    """
    Deviation figures of a run: max tip deviation, envelope (max body deviation), max angle.

    arrangements_points: sequence of (n+1) x 3 joint points, one per step.
    """
    if len(arrangements_points) == 0:
        return {'tip_deviation_max_mm': None, 'tip_deviation_mean_mm': None,
                'body_deviation_max_mm': None, 'max_angle_deg': None}
    stacked = np.asarray(arrangements_points, dtype=float)
    tips = distance.distances(stacked[:, -1])
    samples = np.vstack([body_samples(points) for points in stacked])
    body = distance.distances(samples)
    angles = np.array([np.max(bending_angles(points)) for points in stacked])
    return {
        'tip_deviation_max_mm': 1e3 * float(np.max(tips)),
        'tip_deviation_mean_mm': 1e3 * float(np.mean(tips)),
        'body_deviation_max_mm': 1e3 * float(np.max(body)),
        'max_angle_deg': math.degrees(float(np.max(angles))),
    }


def time_summary(seconds):
    """Median, p95, mean and max of durations, in milliseconds."""
    if len(seconds) == 0:
        return {'median_ms': None, 'p95_ms': None, 'mean_ms': None, 'max_ms': None,
                'samples': 0}
    ms = 1e3 * np.asarray(seconds, dtype=float)
    return {
        'median_ms': float(np.median(ms)),
        'p95_ms': float(np.percentile(ms, 95)),
        'mean_ms': float(np.mean(ms)),
        'max_ms': float(np.max(ms)),
        'samples': int(ms.size),
    }
