"""
Iterative path following with joint limits (the paper's section 3), step by step.

Each step the base advances by a feed increment; then, from the base outward, every next
joint point is the first point of the path at the link's length from the previous one
(`find_next_joint`: the triangle solution of section 3.2 or the proportional approximation of
3.3). With joint limits, a joint whose bending angle exceeds its limit Phi_m is repaired by
`reposition_pair` (section 3.4): the far point goes back onto the path at the chord that gives
exactly the setting angle Phi = Phi_m - delta, the joint itself to the apex of that triangle,
on the side of its old position (eq 17's cross product taken in the order that keeps the apex
on the path's side; the printed order zig-zags the body). Repositioning disturbs the joint
before, so passes are repeated (section 3.5) on a path made of the current joint points and
the target points beyond the tip, until every angle is within its limit.

What the paper leaves open, and how it is handled here:
    * The working path is the feed axis (the -x side, longer than the body) followed by the
      user's path from the origin, and beyond its end a straight continuation of its last
      segment (so a trial step past the end is well defined; the tip never stays there).
    * Joint 1 sits at a_1, fixed on the base, and bends against the feed axis. It cannot be
      repositioned like the others; when it exceeds its limit, a_2 is turned onto the cone
      of the setting angle about +x, in the plane of +x and the found a_2 (`clamp_first`).
    * Passes are bounded (`max_iterations`). If the passes do not converge, or the path gives
      no point at a link's length (a path too tight to follow), the body is rebuilt from the
      base outward with every link turned towards the path but clamped onto its joint's cone
      (so it is within the limits by construction) and the arrangement says
      `converged=False`; its deviations say how far off the path it had to go.
    * Work per step is local: every search starts where the joint was (its previous arc
      length, moved on by the base's advance) and predicts the crossing by a secant step on
      arc length (core/joint_search.py), so it examines a few vertices whatever the sampling
      density; it grows with the number of sections, not with the number of target points.
      The deviations against the reference path are measured when first read (same values,
      but a step costs only the arrangement).
    * The tip stops at the end of the path or when the base reaches its feed stroke
      (whichever comes first); at the end, the last increment is shortened so that the tip
      lands on the path's end ('end of path' only when the tip is then on the end; 'off the
      path' when its nearest path point is beyond the end but the tip is not near it).
    * `converged` means on the path: the passes met the limits (`limits_met`) and the tip
      and body are within `tip_tolerance` / `body_tolerance` of the reference.
    * Retracting (negative increments) retraces the path and stops at the entry point, the
      straight body with its tip at the origin.

The module is over 500 lines because `PathFollower` is the paper's method as one class: the
step, the repositioning passes, the clamped rebuild and the landing at the path's end work on
one per-step solution and on the same arc-length hints, and read best side by side. What
stands alone is in modules of its own already (joint_search.py, kinematics.py, path.py).
"""

import copy
from dataclasses import dataclass, fields
import math

import numpy as np
import numpy.typing as npt

from snake_path_follower.core.joint_search import (
    JointSearch, NoPointAtLength, Point, vertex_beyond)
from snake_path_follower.core.kinematics import chain_angles
from snake_path_follower.core.model import SnakeModel
from snake_path_follower.core.path import PathError, TargetPath

INTERPOLATIONS = ('triangle', 'proportional')
DEFAULT_MAX_ITERATIONS = 100
# A joint counts as over its limit only above limit - LIMIT_MARGIN (rad), so the angles of an
# accepted arrangement are strictly within the limits despite rounding.
LIMIT_MARGIN = 1e-9
# Samples per link for the body deviation (the chord's largest distance from a circular
# arc is at its middle, which is sampled since the count is even).
SAMPLES_PER_LINK = 16
# The tip lands on the path's end to this arc length (m).
END_TOLERANCE = 1e-10
# How far (m) the tip and any body point may be from the path for an arrangement to count as
# on it (`converged`): the planner's corridor defaults (planning/planner_session.py).
DEFAULT_TIP_TOLERANCE = 0.005
DEFAULT_BODY_TOLERANCE = 0.05
_END_SEARCH_STEPS = 60


@dataclass(frozen=True)
class Arrangement:
    """
    One arrangement of the manipulator (SI units; angles in rad).

    Fields:
        base_displacement: feed travel of the base from its start, m (a_1.x = d - length).
        points: joint points a_1..a_(n+1) ((n+1) x 3, m); the last is the tip.
        pitch: (n,) pitch of every universal joint (kinematics.py's convention).
        yaw: (n,) yaw of every universal joint.
        bending: (n,) bending angle of every joint (joint 1 against the feed axis).
        iterations: passes over the chain this step took (1 without any repositioning).
        converged: the arrangement is the method's answer AND on the path: the passes met
            every joint limit (`limits_met`), the tip is within the follower's
            `tip_tolerance` of the reference path and every body point within its
            `body_tolerance`. An arrangement off the path is never called converged.
        tip_deviation: distance of the tip from the reference path, m.
        body_deviation: largest distance of any body point (sampled along the links) from
            the reference path, m.
        tip_arc_length: arc length of the tip along the path from its start, m.
        limits_met: the repositioning passes brought every joint within its limit (the
            paper's stopping rule; False: the bounded fallback clamped the body onto the
            limits). On a path too tight to follow this can be True with the body far off
            the path (the later passes run on the joint points themselves): `converged`
            is the flag that says "on the path".
    """

    base_displacement: float
    points: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    bending: np.ndarray
    iterations: int
    converged: bool
    tip_deviation: float
    body_deviation: float
    tip_arc_length: float
    limits_met: bool = True


_DEFERRED = ('tip_deviation', 'body_deviation', 'converged')


class _MeasuredOnRead(Arrangement):
    """
    An Arrangement whose deviations are measured the first time one is read.

    Measuring the body against a dense reference costs more than computing the arrangement,
    and many callers (a benchmark, a trial step) never read it. The values are the same as if
    measured eagerly; copying or pickling gives a plain Arrangement. `converged` depends on
    the deviations, so it is worked out with them.
    """

    def __getattr__(self, name):
        """Measure the deviations (and so `converged`) on first access."""
        if name in _DEFERRED:
            measure = self.__dict__.get('_measure')
            if measure is not None:
                hints, (tip_tolerance, body_tolerance) = self.__dict__['_hints']
                tip, body = measure(self.points, hints)
                converged = (self.__dict__['limits_met'] and tip <= tip_tolerance
                             and body <= body_tolerance)
                object.__setattr__(self, 'tip_deviation', tip)
                object.__setattr__(self, 'body_deviation', body)
                object.__setattr__(self, 'converged', converged)
                del self.__dict__['_measure']
                return self.__dict__[name]
        raise AttributeError(name)

    def __reduce__(self):
        """Pickle and copy as a plain Arrangement (measured)."""
        return (Arrangement, tuple(getattr(self, f.name) for f in fields(Arrangement)))


def _deferred_arrangement(measure, hints, **values):
    # Filled in directly rather than through the frozen dataclass's __init__ (which sets
    # every field by object.__setattr__, then the deferred ones would be deleted again):
    # the same instance dictionary, at a tenth of the cost of a step's output.
    arrangement = object.__new__(_MeasuredOnRead)
    arrangement.__dict__.update(values, _measure=measure, _hints=hints)
    return arrangement


def reposition_pair(walker: JointSearch, a0: Point, k0: int, a1: Point, hint_k: int, l1: float,
                    l2: float, cos_phi: float, sin_phi: float) -> tuple[Point, Point, int]:
    """
    Return (a1', a2', k2): joints a_n, a_(n+1) moved so joint n bends by exactly Phi.

    `a0` (= a_(n-1), with segment `k0`) stays. a2' is the path point at the chord
    c = sqrt(l1^2 + l2^2 + 2 l1 l2 cos Phi) from a0 (eq 13); a1' is the apex of the triangle
    a0-a1'-a2' (eqs 14-18) in the plane of a0, a1, a2', on a1's side of the chord a0-a2'.
    """
    chord = math.sqrt(l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * cos_phi)
    (bx, by, bz), k2 = walker.find_next_joint(a0, chord, k0, hint_k)
    ax, ay, az = a0
    wx, wy, wz = bx - ax, by - ay, bz - az
    sin_beta = sin_phi * l2 / chord
    cos_beta = math.sqrt(max(0.0, 1.0 - sin_beta * sin_beta))
    lam = l1 * cos_beta / chord
    # Perpendicular from the chord towards the old joint: v - (v.w / w.w) w, i.e.
    # (w x v) x w up to a positive factor (the sign eq 17 needs).
    vx, vy, vz = a1[0] - ax, a1[1] - ay, a1[2] - az
    f = (vx * wx + vy * wy + vz * wz) / (chord * chord)
    kx, ky, kz = vx - f * wx, vy - f * wy, vz - f * wz
    norm = math.sqrt(kx * kx + ky * ky + kz * kz)
    if norm < 1e-12 * l1:
        # The old joint is on the chord (a straight pair): any side is as good; take one
        # perpendicular to the chord.
        kx, ky, kz = (-wy, wx, 0.0) if abs(wz) < 0.9 * chord else (0.0, -wz, wy)
        norm = math.sqrt(kx * kx + ky * ky + kz * kz)
    h = l1 * sin_beta / norm
    apex = (ax + lam * wx + h * kx, ay + lam * wy + h * ky, az + lam * wz + h * kz)
    return apex, (bx, by, bz), k2


def clamp_first(a1: Point, a2: Point, length: float, cos_phi: float, sin_phi: float) -> Point:
    """Return a2 turned onto the cone of half-angle Phi about +x at a1 (joint 1's limit)."""
    dy, dz = a2[1] - a1[1], a2[2] - a1[2]
    side = math.hypot(dy, dz)
    if side < 1e-15:
        dy, dz, side = 1.0, 0.0, 1.0
    r = length * sin_phi / side
    return (a1[0] + length * cos_phi, a1[1] + r * dy, a1[2] + r * dz)


def _clamp_direction(px, py, pz, ux, uy, uz, cos_limit, cos_phi, sin_phi):
    """Return unit direction u turned onto the cone (Phi) about unit p if it is outside."""
    c = px * ux + py * uy + pz * uz
    if c >= cos_limit:
        return ux, uy, uz
    wx, wy, wz = ux - c * px, uy - c * py, uz - c * pz
    w = math.sqrt(wx * wx + wy * wy + wz * wz)
    if w < 1e-15:
        # u is opposite to p: bend in any plane.
        wx, wy, wz = (-py, px, 0.0) if abs(pz) < 0.9 else (0.0, -pz, py)
        w = math.sqrt(wx * wx + wy * wy + wz * wz)
    return (cos_phi * px + sin_phi * wx / w, cos_phi * py + sin_phi * wy / w,
            cos_phi * pz + sin_phi * wz / w)


class _Solution:
    """One computed arrangement, in plain Python (accepted or a trial)."""

    __slots__ = ('d', 'points', 'iterations', 'converged', 'tip_arc', 'arcs', 'own',
                 'arc_segments')

    def __init__(self, d, points, iterations, converged, tip_arc, arcs, own,
                 arc_segments=None):
        self.d = d
        self.points = points
        self.iterations = iterations
        self.converged = converged
        self.tip_arc = tip_arc  # along the working path
        self.arcs = arcs  # pass-1 arc of every joint point: next step's search hints
        self.own = own
        # The base segment each of `arcs` was measured on (None: unknown).
        self.arc_segments = arc_segments


class PathFollower:
    """
    Step a snake manipulator along a target path (the paper's method, bounded).

    The arguments:
        model: the SnakeModel.
        path: the TargetPath, starting at the origin (the entry point).
        interpolation: 'triangle' (section 3.2) or 'proportional' (3.3).
        use_joint_limits: reposition and iterate (3.4, 3.5); False: the plain method.
        tolerance: delta, rad: joints are repositioned to Phi_m - delta.
        max_iterations: most passes over the chain per step.
        reference: the path the deviations are measured against (default: `path`), e.g. a
            dense ideal curve; it must start at the origin as `path` does.
        tip_tolerance, body_tolerance: how far (m) the tip and any body point may be from
            the reference for an arrangement to count as on the path (`converged`, and
            'end of path' only with the tip within tip_tolerance of the path's end).
    """

    def __init__(self, model: SnakeModel, path: TargetPath, *, interpolation: str = 'triangle',
                 use_joint_limits: bool = True, tolerance: float = math.radians(0.01),
                 max_iterations: int = DEFAULT_MAX_ITERATIONS,
                 reference: TargetPath | None = None,
                 tip_tolerance: float = DEFAULT_TIP_TOLERANCE,
                 body_tolerance: float = DEFAULT_BODY_TOLERANCE) -> None:
        """Set up the working path and put the straight body at the start."""
        if not isinstance(model, SnakeModel):
            raise TypeError('model must be a SnakeModel')
        if interpolation not in INTERPOLATIONS:
            raise ValueError(f'interpolation must be one of {INTERPOLATIONS}, got '
                             f'{interpolation!r}')
        tolerance = float(tolerance)
        if not (0.0 < tolerance < float(np.min(model.joint_limits))):
            raise ValueError(f'tolerance must be in (0, smallest joint limit), got {tolerance}')
        if int(max_iterations) < 1:
            raise ValueError('max_iterations must be at least 1')
        for name, value in (('tip_tolerance', tip_tolerance),
                            ('body_tolerance', body_tolerance)):
            if not (math.isfinite(float(value)) and float(value) > 0.0):
                raise ValueError(f'{name} must be a positive number of metres, got {value}')
        self.tip_tolerance = float(tip_tolerance)
        self.body_tolerance = float(body_tolerance)
        self.model = model
        self.interpolation = interpolation
        self.use_joint_limits = bool(use_joint_limits)
        self.tolerance = tolerance
        self.max_iterations = int(max_iterations)
        self._lengths = [float(x) for x in model.link_lengths]
        limits = [float(x) for x in model.joint_limits]
        self._cos_check = [math.cos(x - LIMIT_MARGIN) for x in limits]
        self._cos_phi = [math.cos(x - tolerance) for x in limits]
        self._sin_phi = [math.sin(x - tolerance) for x in limits]
        self._max_d = min(model.feed_stroke, model.total_length)
        self.visits = 0
        self._set_path(path, reference)
        self.reset()

    # ------------------------------------------------------------------ set-up

    def _set_path(self, path, reference):
        if not isinstance(path, TargetPath):
            path = TargetPath(path)
        if np.linalg.norm(path.points[0]) > 1e-9:
            raise PathError(f'path must start at the entry point (the origin), starts at '
                            f'{path.points[0]}')
        if reference is not None and not isinstance(reference, TargetPath):
            reference = TargetPath(reference)
        if reference is not None and np.linalg.norm(reference.points[0]) > 1e-6:
            raise PathError('reference must start at the entry point (the origin)')
        total = self.model.total_length
        spacing = float(np.median(path.segment_lengths))
        spacing = min(spacing, min(self._lengths) / 10.0)
        # Feed axis behind the origin, uniform, longer than the body (a_1 >= -total).
        behind = int(math.ceil(total / spacing)) + 4
        axis = np.zeros((behind, 3))
        axis[:, 0] = -spacing * np.arange(behind, 0, -1)
        # Beyond the end: the last segment continued, long enough for a whole body.
        direction = path.directions[-1]
        ahead = int(math.ceil(total / spacing)) + 4
        extension = path.points[-1] + spacing * np.arange(1, ahead + 1)[:, None] * direction
        work = np.vstack([axis, path.points, extension])
        # The vertices as (x, y, z) tuples: one lookup per vertex, and its coordinates side by
        # side in memory (on a long path, per-coordinate lists cost a cache miss each).
        self._vertices = [tuple(row) for row in work.tolist()]
        steps = np.linalg.norm(np.diff(work, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(steps)])
        self._arc = arc.tolist()
        self._origin = behind
        self._origin_arc = self._arc[behind]
        self._end_arc = self._arc[behind + len(path) - 1]
        self._end_point = tuple(float(v) for v in path.points[-1])
        self._axis_start = float(work[0, 0])
        self._axis_spacing = spacing
        # Strides of at most 1/8 link: far below any feature the links could follow.
        stride = int(min(self._lengths) / (8.0 * float(np.median(steps))))
        self._walker = JointSearch(self._vertices, self._arc,
                                   self.interpolation == 'proportional',
                                   min(max(stride, 1), 256))
        self.path = path
        self.reference = reference if reference is not None else path
        ref_axis = np.array([[-(total + 1.0), 0.0, 0.0]])
        self._reference_work = TargetPath(np.vstack([ref_axis, self.reference.points]))
        self._reference_offset = total + 1.0

    def copy(self) -> 'PathFollower':
        """
        Return an independent follower in the same state, in O(1).

        Cheap because a step replaces the follower's state objects (the solution, the
        arrangement, the working path) instead of changing them in place: keep it so. The
        one object a step changes in place is the joint search (the view of the path it is
        set to), so each copy gets its own: copies may step in different threads (the
        planner steps one while its path thread previews another).
        """
        twin = copy.copy(self)
        twin._walker = self._walker.copy()
        return twin

    def reset(self) -> None:
        """Put the straight body back at the start (base displacement 0)."""
        n = len(self._lengths)
        arcs = [self._origin_arc - self.model.total_length + sum(self._lengths[:i])
                for i in range(n + 1)]
        self._state = _Solution(0.0, None, 0, True, self._origin_arc, arcs, None)
        self._state = self._solve(0.0, self._state)
        self.done = False
        self.stop_reason = ''
        self.arrangement = self._arrangement(self._state)

    def replace_path(self, path: TargetPath) -> None:
        """
        Follow `path` from now on; it must contain the traversed part (TargetPath.splice).

        The body stays where it is and the arc lengths carry over (the traversed part is the
        same); the deviations are measured against the new path from now on. PathError if
        the tip is more than 1 mm farther from the new path than from the old one.
        """
        if not isinstance(path, TargetPath):
            path = TargetPath(path)
        state = self._state
        tip = state.points[-1]
        tip_arc = state.tip_arc - self._origin_arc
        if tip_arc > 0.0:
            new = path.nearest(tip, hint=tip_arc)[1]
            old = self.path.nearest(tip, hint=tip_arc)[1]
            if new > old + 1e-3:
                raise PathError(f'replace_path: the new path passes {new:.4f} m from the tip '
                                f'(the old one {old:.4f} m); it must contain the traversed '
                                f'part (see TargetPath.splice)')
        relative = [s - self._origin_arc for s in state.arcs]
        self._set_path(path, None)
        self._state = _Solution(state.d, state.points, state.iterations, state.converged,
                                tip_arc + self._origin_arc,
                                [s + self._origin_arc for s in relative], state.own)
        if self.stop_reason in ('end of path', 'off the path'):
            self.done = False
            self.stop_reason = ''
        self.arrangement = self._arrangement(self._state)

    # ------------------------------------------------------------------ stepping

    def step(self, feed_increment: float) -> Arrangement:
        """
        Advance the base by `feed_increment` (m; negative retracts) and return the result.

        The base stays within [0, feed stroke]; the tip stops at the end of the path, where
        the increment is shortened so that the tip lands on it. `done` and `stop_reason` say
        when a step was cut short ('end of path', 'feed stroke' or 'entry point'); a step in
        the other direction clears them. 'off the path': the tip's nearest path point is
        beyond the end but the tip is not within `tip_tolerance` of the end (the body could
        not follow a path that turns back); never reported as the end of the path.
        """
        increment = float(feed_increment)
        if not math.isfinite(increment):
            raise ValueError(f'feed_increment must be finite, got {feed_increment}')
        start = self._state
        target = start.d + increment
        reason = ''
        if increment > 0.0 and target >= self._max_d:
            target, reason = self._max_d, 'feed stroke'
        elif increment < 0.0 and target <= 0.0:
            target, reason = 0.0, 'entry point'
        solution = self._solve(target, start)
        if increment > 0.0 and solution.tip_arc > self._end_arc + END_TOLERANCE:
            # The tip's arc length is that of its nearest path point: a body far off the
            # path (a path that turns back on itself) can be "beyond the end" without the
            # tip being anywhere near it. Only a tip on the end is the end of the path; a
            # tip far from it is not landed (the search would cost dozens of solutions).
            reason = 'off the path'
            near = self.tip_tolerance + 2.0 * increment
            if math.dist(solution.points[-1], self._end_point) <= near:
                solution = self._land_at_end(start, solution)
                if math.dist(solution.points[-1], self._end_point) <= self.tip_tolerance:
                    reason = 'end of path'
        self._state = solution
        self.done = bool(reason)
        self.stop_reason = reason
        self.arrangement = self._arrangement(solution)
        return self.arrangement

    def stepped(self, feed_increment: float) -> tuple[Arrangement, 'PathFollower']:
        """
        Return (arrangement, follower): one step computed on a copy; this one does not move.

        The planner evaluates every step this way, checks it, and adopts the copy only if the
        step is safe to command (O(1) copy, the same work as `step`).
        """
        trial = self.copy()
        return trial.step(feed_increment), trial

    def deviation(self, points: npt.ArrayLike) -> tuple[float, float]:
        """
        Return the (tip, body) distances (m) of joint points ((n+1) x 3) from the reference.

        For a candidate body near the current arrangement (e.g. the joint angles as commanded
        after a clamp, by forward kinematics): the search starts at the current arrangement's
        arc lengths. The distances are to actual path points, so they are never below the
        true distance from the path (a search that misses the nearest point overestimates).
        """
        state = self._state
        hints = (state.arcs, state.tip_arc, self._origin_arc, self._reference_offset)
        return self._measure(np.asarray(points, dtype=float), hints)

    def unlimited_bending(self, base_displacement: float) -> np.ndarray | None:
        """
        Return the bending (n,) rad the plain method needs with the base at that displacement.

        Every joint point on the path, no limits: what it takes to stay on the path there
        (for reports on a path too tight to follow). None where the path has no point at a
        link's length from the joint before (it coils tighter than a link).
        """
        fork = self.copy()
        fork.use_joint_limits = False
        arrangement = fork.arrangement_at(base_displacement)
        return np.asarray(arrangement.bending) if arrangement.limits_met else None

    def arrangement_at(self, base_displacement: float) -> Arrangement:
        """
        Return the arrangement for the base at `base_displacement` without moving there.

        The searches start from the current arrangement, so the displacement should be near
        the current one (it is what one step computes, for timing the method alone).
        """
        return self._arrangement(self._solve(float(base_displacement), self._state))

    def _land_at_end(self, start, beyond):
        """Return the solution between `start` and `beyond` whose tip is at the path's end."""
        end = self._end_arc
        lo, f_lo = start, start.tip_arc - end
        if f_lo > END_TOLERANCE:
            lo = self._solve(0.0, start)
            f_lo = lo.tip_arc - end
        if f_lo >= -END_TOLERANCE:
            return lo
        hi, f_hi = beyond, beyond.tip_arc - end
        side = 0
        best = hi
        for _ in range(_END_SEARCH_STEPS):
            # Illinois regula falsi: bracketed, superlinear on the smooth parts.
            d = (lo.d * f_hi - hi.d * f_lo) / (f_hi - f_lo)
            if not lo.d < d < hi.d:
                d = 0.5 * (lo.d + hi.d)
            trial = self._solve(d, start)
            f = trial.tip_arc - end
            if f > 0.0:
                hi, f_hi, best = trial, f, trial
                if side == 1:
                    f_lo *= 0.5
                side = 1
            else:
                lo, f_lo = trial, f
                if side == -1:
                    f_hi *= 0.5
                side = -1
            if abs(f) <= END_TOLERANCE or hi.d - lo.d < 1e-14:
                return trial if f <= END_TOLERANCE else best
        return lo

    # ------------------------------------------------------------------ the method

    def _base_point(self, d):
        x = d - self.model.total_length
        k = int((x - self._axis_start) / self._axis_spacing)
        k = min(max(k, 0), self._origin - 1)
        return (x, 0.0, 0.0), k

    def _solve(self, d, previous):
        """Return the _Solution for the base at `d`, searching from `previous`."""
        lengths = self._lengths
        n = len(lengths)
        walker = self._walker
        walker.use_base()
        a1, k1 = self._base_point(d)
        shift = d - previous.d
        arc_list = self._arc
        # Each joint is expected where it was, moved on by the base's advance.
        segments = previous.arc_segments or [-1] * (n + 1)
        hints = [vertex_beyond(arc_list, s + shift, k) for s, k in zip(previous.arcs, segments)]
        points = [a1] + [None] * n
        own = [k1] + [0] * n
        arcs = [0.0] * (n + 1)
        arcs[0] = arc_list[0] + (a1[0] - self._axis_start)
        arc_segments = [k1] + [-1] * n
        visits_before = walker.visits
        try:
            if not self.use_joint_limits:
                tip_k = self._plain_pass(points, own, arcs, hints)
                arc_segments = own
                iterations, converged = 1, True
            else:
                iterations, converged, tip_k = self._iterate(points, own, arcs, hints,
                                                             arc_segments)
        except NoPointAtLength:
            walker.use_base()
            own[0] = k1
            tip_k = self._clamped_follow(points, own, hints)
            iterations, converged = self.max_iterations, False
        walker.use_base()
        self.visits += walker.visits - visits_before
        tip_arc = self._arc_of(points[n], tip_k)
        return _Solution(d, points, iterations, converged, tip_arc, arcs, own, arc_segments)

    def _arc_on(self, point, k, own_k):
        """Return the arc length of `point`, found on base segment k (cheap, no search)."""
        px, py, pz = point
        if k > own_k:
            # On the path segment (k, k + 1): measured from vertex k.
            vx, vy, vz = self._vertices[k]
            return self._arc[k] + math.sqrt((px - vx) ** 2 + (py - vy) ** 2 + (pz - vz) ** 2)
        # On the piece from the previous joint to vertex k + 1: measured back from k + 1.
        j = k + 1
        vx, vy, vz = self._vertices[j]
        return self._arc[j] - math.sqrt((px - vx) ** 2 + (py - vy) ** 2 + (pz - vz) ** 2)

    def _arc_of(self, point, k):
        """Return the arc length (working path) of the path point nearest `point`, near k."""
        vertices, arc = self._vertices, self._arc
        last = len(vertices) - 2
        best, best_arc = math.inf, arc[min(max(k, 0), last)]
        lo, hi = max(k - 1, 0), min(k + 2, last)
        px, py, pz = point
        sx, sy, sz = vertices[lo]
        for j in range(lo, hi + 1):
            tx, ty, tz = vertices[j + 1]
            ex, ey, ez = tx - sx, ty - sy, tz - sz
            g2 = ex * ex + ey * ey + ez * ez
            t = ((px - sx) * ex + (py - sy) * ey + (pz - sz) * ez) / g2
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            dx, dy, dz = sx + t * ex - px, sy + t * ey - py, sz + t * ez - pz
            dist = dx * dx + dy * dy + dz * dz
            if dist < best:
                best, best_arc = dist, arc[j] + t * math.sqrt(g2)
            sx, sy, sz = tx, ty, tz
        return best_arc

    def _plain_pass(self, points, own, arcs, hints):
        """Find every joint point on the path, base outward (no limits); return tip's k."""
        find = self._walker.find_next_joint
        arc_on = self._arc_on
        lengths = self._lengths
        for i in range(len(lengths)):
            point, k = find(points[i], lengths[i], own[i], hints[i + 1])
            points[i + 1] = point
            arcs[i + 1] = arc_on(point, k, own[i])
            own[i + 1] = k
        return own[-1]

    def _iterate(self, points, own, arcs, hints, arc_segments):
        """
        Run the passes of sections 3.4-3.5 in place; return (passes, converged, tip's k).

        `arcs` and `arc_segments` receive pass 1's arc length of every joint point and the
        base segment it is on (the next step's search hints).

        Pass 1 runs on the base path. Each further pass runs on G_a (the current joint points,
        then the base path beyond the tip) and starts at the first joint over its limit:
        before it, a pass on G_a would find every joint point where it already is.
        """
        walker = self._walker
        find = walker.find_next_joint
        arc_on = self._arc_on
        lengths = self._lengths
        cos_check, cos_phi, sin_phi = self._cos_check, self._cos_phi, self._sin_phi
        n = len(lengths)
        start = 0
        passes = 0
        q = 0
        while True:
            passes += 1
            first_pass = passes == 1
            for i in range(start, n):
                if first_pass:
                    point, k = find(points[i], lengths[i], own[i], hints[i + 1])
                    arcs[i + 1] = arc_on(point, k, own[i])
                    points[i + 1] = point
                    own[i + 1] = k
                elif i > start:
                    # On G_a the old point i + 1 is vertex i + 1: start the walk there.
                    points[i + 1], own[i + 1] = find(points[i], lengths[i], own[i], i + 2)
                # Joint i (at points[i]) between link i - 1 (the feed axis for i = 0) and i.
                a, b = points[i], points[i + 1]
                if i == 0:
                    if b[0] - a[0] < lengths[0] * cos_check[0]:
                        points[1] = clamp_first(a, b, lengths[0], cos_phi[0], sin_phi[0])
                    continue
                z = points[i - 1]
                (zx, zy, zz), (ax, ay, az), (bx, by, bz) = z, a, b
                dot = (ax - zx) * (bx - ax) + (ay - zy) * (by - ay) + (az - zz) * (bz - az)
                if dot < lengths[i - 1] * lengths[i] * cos_check[i]:
                    apex, far, k2 = reposition_pair(
                        walker, z, own[i - 1], a, own[i + 1] + 1, lengths[i - 1], lengths[i],
                        cos_phi[i], sin_phi[i])
                    points[i] = apex
                    points[i + 1] = far
                    # own[i] stays the segment of the old point, next to the apex.
                    own[i + 1] = k2
                    if first_pass:
                        arcs[i + 1] = arc_on(far, k2, own[i - 1])
            if first_pass:
                arc_segments[:] = own
            # Where the tip is on the base path: G_a continues beyond it.
            tip_k = walker.to_base(own[n])
            if tip_k is not None:
                q = tip_k + 1
            else:
                tip_k = q - 1
            violated = self._first_violation(points, start - 1 if start > 0 else 0)
            if violated < 0:
                return passes, True, tip_k
            if passes >= self.max_iterations:
                self._clamp_in_place(points)
                return passes, False, tip_k
            walker.use_prefix(list(points), q)
            own[:] = range(n + 1)
            start = violated

    def _first_violation(self, points, first):
        """
        Return the first joint over its limit (-1: none), checking from joint `first` on.

        After a pass that started at joint `start`, joints before start - 1 have not moved
        (nor have their neighbours) and were within their limits: checking from start - 1
        on finds the same joint.
        """
        lengths, cos_check = self._lengths, self._cos_check
        if first == 0:
            a, b = points[0], points[1]
            if b[0] - a[0] < lengths[0] * cos_check[0]:
                return 0
            first = 1
        for i in range(first, len(lengths)):
            (zx, zy, zz), (ax, ay, az), (bx, by, bz) = points[i - 1], points[i], points[i + 1]
            dot = (ax - zx) * (bx - ax) + (ay - zy) * (by - ay) + (az - zz) * (bz - az)
            if dot < lengths[i - 1] * lengths[i] * cos_check[i]:
                return i
        return -1

    def _clamp_in_place(self, points):
        """
        Turn every link onto its joint's cone, base outward, keeping the others' headings.

        Rebuilds the points by forward kinematics from the clamped directions, so the body
        is within the limits whatever it was.
        """
        lengths, cos_check, cos_phi, sin_phi = (self._lengths, self._cos_check, self._cos_phi,
                                                self._sin_phi)
        px, py, pz = 1.0, 0.0, 0.0
        old = list(points)
        x, y, z = old[0]
        for i, length in enumerate(lengths):
            ox, oy, oz = old[i]
            qx, qy, qz = old[i + 1]
            ux, uy, uz = qx - ox, qy - oy, qz - oz
            norm = math.sqrt(ux * ux + uy * uy + uz * uz)
            ux, uy, uz = _clamp_direction(px, py, pz, ux / norm, uy / norm, uz / norm,
                                          cos_check[i], cos_phi[i], sin_phi[i])
            x, y, z = x + length * ux, y + length * uy, z + length * uz
            points[i + 1] = (x, y, z)
            px, py, pz = ux, uy, uz

    def _clamped_follow(self, points, own, hints):
        """Rebuild the body base outward: each link towards the path, clamped to its cone."""
        find = self._walker.find_next_joint
        lengths, cos_check, cos_phi, sin_phi = (self._lengths, self._cos_check, self._cos_phi,
                                                self._sin_phi)
        px, py, pz = 1.0, 0.0, 0.0
        for i, length in enumerate(lengths):
            x, y, z = points[i]
            try:
                (tx, ty, tz), k = find(points[i], length, own[i], hints[i + 1])
                ux, uy, uz = tx - x, ty - y, tz - z
                norm = math.sqrt(ux * ux + uy * uy + uz * uz)
                ux, uy, uz = ux / norm, uy / norm, uz / norm
            except NoPointAtLength:
                # Nothing of the path at this distance: carry straight on.
                ux, uy, uz, k = px, py, pz, own[i]
            ux, uy, uz = _clamp_direction(px, py, pz, ux, uy, uz, cos_check[i], cos_phi[i],
                                          sin_phi[i])
            points[i + 1] = (x + length * ux, y + length * uy, z + length * uz)
            own[i + 1] = k
            px, py, pz = ux, uy, uz
        return own[-1]

    # ------------------------------------------------------------------ output

    def _arrangement(self, solution):
        points = solution.points
        pitch, yaw, bending = chain_angles(points)
        # The measuring hints (arc lengths along the reference) are worked out when measured;
        # the offsets between the two paths are taken now (replace_path changes them).
        hints = ((solution.arcs, solution.tip_arc, self._origin_arc, self._reference_offset),
                 (self.tip_tolerance, self.body_tolerance))
        return _deferred_arrangement(
            self._measure, hints,
            base_displacement=solution.d,
            points=np.array(points),
            pitch=np.array(pitch),
            yaw=np.array(yaw),
            bending=np.array(bending),
            iterations=solution.iterations,
            limits_met=solution.converged,
            tip_arc_length=solution.tip_arc - self._origin_arc)

    def _measure(self, points, hints):
        """
        Return (tip, body) deviation of joint points from the reference path (m).

        `hints` is (arcs, tip_arc, origin, reference_offset): the joint points' arc lengths
        along the working path (the tip's exact), the origin's, and where the origin is along
        the measuring reference.
        """
        arcs, tip_arc, origin, reference_offset = hints
        hints = [s - origin + reference_offset for s in arcs]
        hints[-1] = tip_arc - origin + reference_offset
        points = np.asarray(points)
        hints = np.asarray(hints)
        t = np.arange(SAMPLES_PER_LINK) / SAMPLES_PER_LINK
        starts = points[:-1]
        links = np.diff(points, axis=0)
        samples = (starts[:, None, :] + t[None, :, None] * links[:, None, :]).reshape(-1, 3)
        sample_hints = (hints[:-1, None] + t[None, :] * np.diff(hints)[:, None]).reshape(-1)
        samples = np.vstack([samples, points[-1:]])
        sample_hints = np.concatenate([sample_hints, hints[-1:]])
        distances, _ = self._reference_work.distances_near(samples, sample_hints)
        return float(distances[-1]), float(distances.max())
