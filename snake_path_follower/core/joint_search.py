"""
The search for the next joint point along a polyline (the paper's section 3.2 and 3.3).

From a joint point `a`, the next joint is the first point of the path beyond `a` at the link's
length L from it: the first crossing of the path with the sphere of radius L about `a`, found
on the segment p-q whose p is inside the sphere and q outside, and placed on it by the
triangle solution (eqs 1-4, `triangle_point`) or the proportional approximation (eqs 5-11,
`proportional_point`).

The search is the follower's hot loop, so it is written in scalar arithmetic and predicts
rather than walks: from where the joint was (a hint), a secant step on arc length lands on
the crossing's segment in one or two steps whatever the sampling density (`JointSearch`).
Where it cannot bracket the crossing it walks from the hint, galloping and bisecting. Its
answer is the same as a plain scan from `a` along every vertex (test/test_core_joint_search.py
checks that on random paths with random hints).
"""

from bisect import bisect_right
import copy
import math
from typing import Sequence

# A point (x, y, z), m, in the scalar arithmetic of the search.
Point = tuple[float, float, float]
# Most path arc length one link may span, in link lengths: a chord subtending 180 deg of a
# circle spans pi/2 = 1.57 times its length of arc, one within any cone limit below 90 deg
# at most 1.11 times.
ARC_RATIO = 1.5
# Segments the search examines to predict a crossing (secant steps) before it walks.
_PREDICTIONS = 3
# Vertices either side of a predicted vertex that a local bisection covers.
_NEAR_VERTICES = 4


def vertex_beyond(arc: Sequence[float], s: float, k: int) -> int:
    """
    Return the first vertex whose arc length (in the sorted list `arc`) exceeds `s`.

    `k` is a segment near the answer (e.g. where the point was before it moved): from its
    length the vertex is predicted (exact on an equal-chord path) and confirmed by a
    bisection over a few vertices around the prediction, so the cost does not grow with the
    number of points; a full bisection (O(log N), C-level, but one cache miss per level on a
    long path) is left for a missed prediction, as on a path of very unequal segments.
    """
    last = len(arc) - 1
    if 0 <= k < last:
        near = k + 1 + int((s - arc[k]) / (arc[k + 1] - arc[k]))
        lo = near - _NEAR_VERTICES if near > _NEAR_VERTICES else 0
        hi = near + _NEAR_VERTICES if near + _NEAR_VERTICES < last else last
        if lo < hi and arc[lo] <= s < arc[hi]:
            return bisect_right(arc, s, lo, hi)
    return bisect_right(arc, s)


class NoPointAtLength(Exception):
    """No path point at a link's length: the path is too tight (or ends) there."""


class JointSearch:
    """
    The search for joint points along a polyline: the base working path or G_a.

    G_a (section 3.5) is the current joint points followed by the base path's vertices from
    index q on; it is addressed without copying: vertex k < m is joint point k, vertex k >= m
    is base vertex k - m + q.
    """

    def __init__(self, vertices: Sequence[Point], arc: Sequence[float], proportional: bool,
                 max_stride: float) -> None:
        self.vertices, self.arc = vertices, arc
        self.max_stride = max_stride
        self.last = len(vertices) - 1
        self.proportional = proportional
        self.visits = 0
        self.use_base()

    def copy(self) -> 'JointSearch':
        """Return a search of the same path with a state of its own (the path is shared)."""
        return copy.copy(self)  # its attributes are replaced, never changed in place

    def use_base(self) -> None:
        """Search the base working path."""
        self.prefix: Sequence[Point] = ()
        self.m = 0
        self.offset = 0

    def use_prefix(self, points: Sequence[Point], q: int) -> None:
        """Search G_a: `points` (the current joint points), then base vertices from `q`."""
        self.prefix = points
        self.m = len(points)
        self.offset = self.m - q

    def to_base(self, k: int) -> int | None:
        """Return the base index of view vertex `k` (None for a joint point of G_a)."""
        return k - self.offset if k >= self.m else None

    def find_next_joint(self, a: Point, length: float, own_k: int, hint_k: int
                        ) -> tuple[Point, int]:
        """
        Return (point, k): the first path point beyond `a` at distance `length`.

        `own_k` is the segment (start vertex, view index) on or next to which `a` lies: the
        polyline searched is `a`, vertex own_k + 1, own_k + 2, ... `hint_k` is the vertex
        expected just beyond the crossing (where it was last time, moved by what changed
        since). The point is on segment (k, k + 1), or on the segment from `a` to vertex
        k + 1 when k == own_k. Raises NoPointAtLength if no vertex within ARC_RATIO * length of arc
        is far enough.

        The crossing is predicted rather than walked to: from the segment at the hint, a
        secant step on the distance from `a` against arc length gives the crossing's arc
        length, and its vertex is looked up by bisection; on a smooth path one or two steps
        land on the crossing's segment whatever the sampling density, so the work per search
        does not grow with the number of points. Where the prediction cannot bracket the
        crossing (the distance not rising along the path, a joint point of G_a in the way,
        the ends of the path), the search walks from the hint instead (`_walk`).
        """
        vertices, arc, prefix, m, offset = (self.vertices, self.arc, self.prefix, self.m,
                                            self.offset)
        last = self.last + offset
        ax, ay, az = a
        r2 = length * length
        first = own_k + 1
        # A link spans at most ARC_RATIO times its length of path: a crossing farther along
        # means the path coils inside the sphere (too tight to follow, the link would cut
        # across it); the search gives up there instead of walking on.
        arc_stop = arc[(first if first > m else m) - offset] + ARC_RATIO * length
        k = hint_k if hint_k > first else first
        if k > last:
            k = last
        visits = 0
        found = False
        # The last move, in vertices: +-1 shares a vertex with the segment examined before
        # (q and p, set in the first round, which moves 0).
        moved = 0
        qx = qy = qz = qd2 = 0.0
        for _ in range(_PREDICTIONS):
            # Segment (p, q): q is vertex k, p vertex k - 1 or `a` itself when k == first.
            j = k - offset
            if moved == 1:
                px, py, pz, pd2 = qx, qy, qz, qd2
            elif moved == -1:
                qx, qy, qz, qd2 = px, py, pz, pd2
            if moved != -1:
                if k < m:
                    qx, qy, qz = prefix[k]
                else:
                    qx, qy, qz = vertices[j]
                dx, dy, dz = qx - ax, qy - ay, qz - az
                qd2 = dx * dx + dy * dy + dz * dz
                visits += 1
            if moved != 1:
                if k == first:
                    px, py, pz, pd2 = ax, ay, az, 0.0
                else:
                    if k - 1 < m:
                        px, py, pz = prefix[k - 1]
                    else:
                        px, py, pz = vertices[j - 1]
                    dx, dy, dz = px - ax, py - ay, pz - az
                    pd2 = dx * dx + dy * dy + dz * dz
                    visits += 1
            if pd2 < r2 <= qd2:
                found = True
                break
            if k >= m and k > first:
                # q on the base path, whose arc lengths are known: a secant step from q.
                p_dist = math.sqrt(pd2)
                q_dist = math.sqrt(qd2)
                rise = q_dist - p_dist
                if rise <= 0.0:
                    break
                if k > m:
                    run = arc[j] - arc[j - 1]
                else:
                    # p is G_a's last joint point (the old tip, on the base path before q).
                    run = math.sqrt((qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2)
                s = arc[j] + (length - q_dist) * run / rise
                # The first vertex beyond arc length s, on the base path beyond G_a's joints.
                guess = vertex_beyond(arc, s, j)
                if guess < m - offset:
                    guess = m - offset
                elif guess > self.last:
                    guess = self.last
                guess += offset
            else:
                # From `a` or a joint point of G_a: one vertex on (the points are far apart).
                guess = k + 1 if qd2 < r2 else k - 1
            if guess < first:
                guess = first
            elif guess > last:
                guess = last
            if guess == k:
                break
            moved = guess - k
            k = guess
        self.visits += visits
        if not found:
            px, py, pz, pd2, qx, qy, qz, qd2, k = self._walk(ax, ay, az, r2, first, hint_k,
                                                             arc_stop)
        elif k >= m and arc[k - offset] > arc_stop:
            raise NoPointAtLength()
        if self.proportional and pd2 > 1e-18 * r2:
            point = proportional_point(ax, ay, az, px, py, pz, pd2, qx, qy, qz, qd2, length)
        else:
            point = triangle_point(ax, ay, az, px, py, pz, qx, qy, qz, qd2, r2)
        return point, k - 1

    def _walk(self, ax, ay, az, r2, first, hint_k, arc_stop):
        """
        Return (p, pd2, q, qd2, k) by walking from the hint: q is the first vertex outside.

        The walk starts before the hint (stepping back while the vertex is outside the
        sphere), then walks forward to the first vertex outside, galloping on the base path.
        """
        vertices, arc, prefix, m, offset = (self.vertices, self.arc, self.prefix, self.m,
                                            self.offset)
        last = self.last + offset
        k = hint_k - 2 if hint_k - 2 > first else first
        if k > last:
            k = last if last > first else first
        visits = 0
        # Step back while the start vertex is outside the sphere (galloping on the base
        # path: any vertex inside will do as the start of the forward walk).
        back = 1
        while k > first:
            if k < m:
                vx, vy, vz = prefix[k]
            else:
                j = k - offset
                vx, vy, vz = vertices[j]
            dx, dy, dz = vx - ax, vy - ay, vz - az
            visits += 1
            if dx * dx + dy * dy + dz * dz < r2:
                break
            if k - back >= m and back < self.max_stride:
                back += back
            k = k - back if k - back > first and k - back >= m else k - 1
        # Walk forward to the first vertex outside, up to the arc length `arc_stop`.
        stop = bisect_right(arc, arc_stop) - 1 + offset
        if stop > last:
            stop = last
        px, py, pz = ax, ay, az
        pd2 = 0.0
        if k > first:
            if k - 1 < m:
                px, py, pz = prefix[k - 1]
            else:
                j = k - 1 - offset
                px, py, pz = vertices[j]
            dx, dy, dz = px - ax, py - ay, pz - az
            pd2 = dx * dx + dy * dy + dz * dz
            if pd2 >= r2:
                # Cannot happen after stepping back, but never interpolate outside-outside.
                px, py, pz, pd2 = ax, ay, az, 0.0
        # Gallop on the base path (doubling strides up to max_stride vertices, then bisect
        # back to the first vertex outside): on a densely sampled path the walk costs
        # O(log) vertices rather than one per vertex passed.
        stride = 1
        max_stride = self.max_stride
        inside = -1  # the last vertex found inside (-1: p is the start point, not a vertex)
        while True:
            if k > stop:
                self.visits += visits
                raise NoPointAtLength()
            if k < m:
                qx, qy, qz = prefix[k]
            else:
                j = k - offset
                qx, qy, qz = vertices[j]
            dx, dy, dz = qx - ax, qy - ay, qz - az
            qd2 = dx * dx + dy * dy + dz * dz
            visits += 1
            if qd2 >= r2:
                break
            px, py, pz, pd2 = qx, qy, qz, qd2
            inside = k
            if k >= m and stride < max_stride:
                stride += stride
            step = stride if k >= m else 1
            if k < stop < k + step:
                step = stop - k
            k += step
        if inside >= 0 and k - inside > 1:
            # Bisect (inside, k]: base vertices only (galloping never crosses the prefix).
            lo, hi = inside, k
            while hi - lo > 1:
                mid = (lo + hi) >> 1
                j = mid - offset
                vx, vy, vz = vertices[j]
                dx, dy, dz = vx - ax, vy - ay, vz - az
                d2 = dx * dx + dy * dy + dz * dz
                visits += 1
                if d2 >= r2:
                    hi, qx, qy, qz, qd2 = mid, vx, vy, vz, d2
                else:
                    lo, px, py, pz, pd2 = mid, vx, vy, vz, d2
            k = hi
        self.visits += visits
        return px, py, pz, pd2, qx, qy, qz, qd2, k


def triangle_point(ax: float, ay: float, az: float, px: float, py: float, pz: float,
                   qx: float, qy: float, qz: float, qd2: float, r2: float) -> Point:
    """
    Return the point of segment p-q at distance sqrt(r2) from a (eqs 1-4).

    p is inside the sphere, q outside: in triangle a-q-p, |a_n q| = p_(m+1) cos(phi) -
    sqrt(p_(m+1)^2 cos^2(phi) - p_(m+1)^2 + L^2) (eq 3), the root nearest q.
    """
    ex, ey, ez = px - qx, py - qy, pz - qz
    g = math.sqrt(ex * ex + ey * ey + ez * ez)
    if g == 0.0:
        return (qx, qy, qz)
    ex, ey, ez = ex / g, ey / g, ez / g
    # p_(m+1) cos(phi) = (a - q) . e
    c = (ax - qx) * ex + (ay - qy) * ey + (az - qz) * ez
    disc = c * c - qd2 + r2
    t = c - math.sqrt(disc) if disc > 0.0 else c
    if t < 0.0:
        t = 0.0
    elif t > g:
        t = g
    return (qx + t * ex, qy + t * ey, qz + t * ez)


def proportional_point(ax: float, ay: float, az: float, px: float, py: float, pz: float,
                       pd2: float, qx: float, qy: float, qz: float, qd2: float,
                       length: float) -> Point:
    """
    Return the joint point on p-q by proportional approximation (eqs 5-11).

    B = a + (p_m / p_(m+1)) (q - a) (eqs 5-6), A = p + lambda_2 (B - p) with lambda_2 =
    (L - p_m) / (p_(m+1) - p_m) (eqs 7-8). A stands for the point of the arc of radius p_m
    about a on the line a-a_n, so a_n = a + L (A - a) / |A - a| (eqs 9-10 with |aA| taken
    as measured, which keeps the link exactly L long).
    """
    pm = math.sqrt(pd2)
    pm1 = math.sqrt(qd2)
    lam1 = pm / pm1
    bx, by, bz = ax + lam1 * (qx - ax), ay + lam1 * (qy - ay), az + lam1 * (qz - az)
    lam2 = (length - pm) / (pm1 - pm)
    dx = px + lam2 * (bx - px) - ax
    dy = py + lam2 * (by - py) - ay
    dz = pz + lam2 * (bz - pz) - az
    scale = length / math.sqrt(dx * dx + dy * dy + dz * dz)
    return (ax + scale * dx, ay + scale * dy, az + scale * dz)
