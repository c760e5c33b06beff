"""
Target paths: validated polylines, equal-chord resampling and local distance queries.

A path is a polyline of points in metres. The follower walks along it by arc length, so every
query here that runs once per step has a local form (a hint arc length, a window of segments)
whose cost does not depend on the number of points; the global forms are for one-off use.
"""

import math

import numpy as np
import numpy.typing as npt

from snake_path_follower.core.joint_search import triangle_point

# Consecutive points closer than this (m) are one point: a repeated sample, not a segment.
REPEAT_DISTANCE = 1e-12


class PathError(ValueError):
    """An invalid path, with a message that says what to change."""


def _as_points(points, name='path'):
    """Return `points` as a float (N, 3) array, or raise PathError saying what is wrong."""
    try:
        array = np.array(points, dtype=float)
    except (TypeError, ValueError) as error:
        raise PathError(f'{name}: points must be numbers, an N x 3 array in metres ({error})')
    if array.ndim != 2 or array.shape[1] != 3:
        raise PathError(f'{name}: points must be an N x 3 array in metres, got shape '
                        f'{array.shape}')
    bad = ~np.isfinite(array).all(axis=1)
    if bad.any():
        raise PathError(f'{name}: point {int(np.argmax(bad))} is not finite (NaN or inf); '
                        f'every coordinate must be a finite number of metres')
    return array


def _drop_repeats(points):
    """Drop every point that repeats the one kept before it."""
    if len(points) < 2:
        return points
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], steps > REPEAT_DISTANCE])
    if keep.all():
        return points
    # A run of repeats: compare with the last kept point, not the previous sample.
    kept = [points[0]]
    for point in points[1:]:
        if np.linalg.norm(point - kept[-1]) > REPEAT_DISTANCE:
            kept.append(point)
    return np.array(kept)


def segment_distances(query: np.ndarray, starts: np.ndarray, directions: np.ndarray,
                      lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each query point to its own segment (all arrays row-aligned)."""
    relative = query - starts
    along = np.clip(np.einsum('ij,ij->i', relative, directions), 0.0, lengths)
    return np.linalg.norm(relative - along[:, None] * directions, axis=1), along


class TargetPath:
    """
    A validated polyline (N x 3, metres) that the manipulator is to follow.

    Consecutive repeated points are dropped. PathError is raised for NaN/inf, a wrong shape, or
    fewer than two distinct points.
    """

    def __init__(self, points: npt.ArrayLike) -> None:
        """Validate `points` (N x 3, m) and precompute the arc lengths."""
        array = _drop_repeats(_as_points(points))
        if len(array) < 2:
            raise PathError('path: needs at least two distinct points (got '
                            f'{len(array)} after dropping repeated points)')
        array.setflags(write=False)
        self._points = array
        steps = np.diff(array, axis=0)
        lengths = np.linalg.norm(steps, axis=1)
        self._segment_lengths = lengths
        self._directions = steps / lengths[:, None]
        arc = np.concatenate([[0.0], np.cumsum(lengths)])
        arc.setflags(write=False)
        self._arc = arc

    # ------------------------------------------------------------------ properties

    @property
    def points(self) -> np.ndarray:
        """Return the path's points, N x 3 in m (read-only)."""
        return self._points

    @property
    def arc_lengths(self) -> np.ndarray:
        """Return the arc length of every point from the first (N,), m."""
        return self._arc

    @property
    def length(self) -> float:
        """Return the total arc length, m."""
        return float(self._arc[-1])

    @property
    def segment_lengths(self) -> np.ndarray:
        """Return the length of every segment (N - 1,), m."""
        return self._segment_lengths

    @property
    def directions(self) -> np.ndarray:
        """Return the unit direction of every segment (N - 1, 3)."""
        return self._directions

    def __len__(self):
        """Return the number of points."""
        return len(self._points)

    def __repr__(self):
        """Return a short description."""
        return f'TargetPath({len(self._points)} points, {self.length:.4f} m)'

    # ------------------------------------------------------------------ geometry

    def point_at(self, arc_length: float) -> np.ndarray:
        """Return the point at `arc_length` (m) along the path, clipped to its ends."""
        s = min(max(float(arc_length), 0.0), self.length)
        k = int(np.searchsorted(self._arc, s, side='right')) - 1
        k = min(max(k, 0), len(self._segment_lengths) - 1)
        return self._points[k] + (s - self._arc[k]) * self._directions[k]

    def resample(self, interval: float) -> 'TargetPath':
        """
        Return a path through points at equal chord `interval` (m) along this one.

        Each point is the first point of this polyline, beyond the previous one, at straight
        distance `interval` from it (the paper's equal chord length); the last point is this
        path's end, closer than `interval` to the one before it.
        """
        interval = float(interval)
        if not math.isfinite(interval) or interval <= 0.0:
            raise PathError(f'resample: interval must be a positive number of metres, got '
                            f'{interval}')
        xs, ys, zs = (self._points[:, i].tolist() for i in range(3))
        last = len(xs) - 1
        r2 = interval * interval
        out = [(xs[0], ys[0], zs[0])]
        ax, ay, az = out[0]
        k = 0  # the next vertex to test is k + 1; the crossing is beyond (ax, ay, az)
        px, py, pz = ax, ay, az  # inside end of the current candidate segment
        while True:
            found = False
            while k < last:
                qx, qy, qz = xs[k + 1], ys[k + 1], zs[k + 1]
                dx, dy, dz = qx - ax, qy - ay, qz - az
                if dx * dx + dy * dy + dz * dz >= r2:
                    found = True
                    break
                px, py, pz = qx, qy, qz
                k += 1
            if not found:
                break
            # Exit point of the sphere on segment (p, q): the root nearest q, as for a joint.
            ax, ay, az = triangle_point(ax, ay, az, px, py, pz, qx, qy, qz,
                                        dx * dx + dy * dy + dz * dz, r2)
            out.append((ax, ay, az))
            px, py, pz = ax, ay, az
        end = (xs[last], ys[last], zs[last])
        if math.dist(end, out[-1]) > interval * 1e-9:
            out.append(end)
        else:
            out[-1] = end
        return TargetPath(np.array(out))

    def _project_all(self, point):
        """Return (distances, along) of `point` to every segment."""
        point = np.asarray(point, dtype=float).reshape(3)
        count = len(self._segment_lengths)
        return segment_distances(np.broadcast_to(point, (count, 3)), self._points[:-1],
                                 self._directions, self._segment_lengths)

    def nearest(self, point: npt.ArrayLike, hint: float | None = None,
                window: float | None = None) -> tuple[float, float]:
        """
        Return (arc_length, distance) of the path point nearest to `point`.

        Without `hint` every segment is searched. With `hint` (an arc length, m) only the
        segments within `window` (m, default 0.05) of it are, so the cost is local.
        """
        point = np.asarray(point, dtype=float).reshape(3)
        if hint is None:
            distances, along = self._project_all(point)
            k = int(np.argmin(distances))
            return float(self._arc[k] + along[k]), float(distances[k])
        window = 0.05 if window is None else float(window)
        lo, hi = self.segment_window(hint - window, hint + window)
        distances, along = segment_distances(
            np.broadcast_to(point, (hi - lo, 3)), self._points[lo:hi], self._directions[lo:hi],
            self._segment_lengths[lo:hi])
        k = int(np.argmin(distances))
        return float(self._arc[lo + k] + along[k]), float(distances[k])

    def segment_window(self, start_arc: float, end_arc: float) -> tuple[int, int]:
        """Return the segment index range [lo, hi) that covers arc lengths start..end (m)."""
        count = len(self._segment_lengths)
        lo = int(np.searchsorted(self._arc, start_arc, side='right')) - 1
        hi = int(np.searchsorted(self._arc, end_arc, side='left')) + 1
        lo = min(max(lo, 0), count - 1)
        hi = min(max(hi, lo + 1), count)
        return lo, hi

    def distance_to(self, point: npt.ArrayLike) -> float:
        """Return the distance (m) of `point` from the path (every segment searched)."""
        return self.nearest(point)[1]

    def distances_near(self, query: npt.ArrayLike, hints: npt.ArrayLike, iterations: int = 4
                       ) -> tuple[np.ndarray, np.ndarray]:
        """
        Return (distances, arc_lengths) of many points, each searched near its hint.

        `query` (M, 3) and `hints` (M,) arc lengths (m). Each point's nearest segment is found
        by projecting onto the segment at the hint and moving along the path (a few Newton
        steps on arc length), then the neighbouring segments are checked too. The cost is
        O(M log N): local, as long as each hint is near its point (a few cm on a smooth path).
        """
        query = np.asarray(query, dtype=float).reshape(-1, 3)
        s = np.asarray(hints, dtype=float).reshape(-1)
        count = len(self._segment_lengths)
        arc = self._arc
        for _ in range(iterations):
            k = np.clip(np.searchsorted(arc, s, side='right') - 1, 0, count - 1)
            along = np.einsum('ij,ij->i', query - self._points[k], self._directions[k])
            s = np.clip(arc[k] + along, 0.0, arc[-1])
        k = np.clip(np.searchsorted(arc, s, side='right') - 1, 0, count - 1)
        best = np.full(len(query), np.inf)
        best_arc = s.copy()
        for offset in (-1, 0, 1):
            j = np.clip(k + offset, 0, count - 1)
            distance, along = segment_distances(query, self._points[j], self._directions[j],
                                                self._segment_lengths[j])
            better = distance < best
            best = np.where(better, distance, best)
            best_arc = np.where(better, arc[j] + along, best_arc)
        return best, best_arc

    def splice(self, new_path: 'TargetPath', at_arc_length: float, tolerance: float
               ) -> 'TargetPath':
        """
        Return this path up to `at_arc_length`, then `new_path` from its nearest point.

        The join is `self.point_at(at_arc_length)`; `new_path` continues from its point
        nearest to the join. PathError if that point is farther than `tolerance` (m) from it.
        """
        if not isinstance(new_path, TargetPath):
            new_path = TargetPath(new_path)
        s = min(max(float(at_arc_length), 0.0), self.length)
        join = self.point_at(s)
        arc, distance = new_path.nearest(join)
        if distance > tolerance:
            raise PathError(f'splice: the new path passes {distance:.4f} m from the join at '
                            f'arc length {s:.4f} m ({join[0]:.4f}, {join[1]:.4f}, '
                            f'{join[2]:.4f}) m, farther than the tolerance {tolerance} m')
        kept = self._points[self._arc < s]
        start = new_path.point_at(arc)
        ahead = new_path.points[new_path.arc_lengths > arc]
        return TargetPath(np.vstack([kept, join[None, :], start[None, :], ahead]))
