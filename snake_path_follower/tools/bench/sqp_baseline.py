"""
The numerical baseline of the paper (its section 4): one SQP solve per feed step.

Every step the base is at the displacement the feed gives it, and a sequential quadratic
programme (scipy's SLSQP) chooses the joint angles (pitch_i, yaw_i) that minimise the deviation
of the joint points from the target path, the tip's deviation weighted more (the paper weights
it "to reduce the end positioning error"), under the joint limits (cone: the bending angle
arccos(cos pitch cos yaw) <= Phi_m, written as cos pitch cos yaw >= cos Phi_m). The link
lengths hold by construction (the joints are placed by forward kinematics). Each solve is
warm-started from the previous step's angles.

Two formulations, on the same chain, path and distance code:
- SqpFollower: the sum of squared distances of a_2..a_(n+1) from the path (smooth), the tip's
  term weighted by tip_weight. A stronger optimiser than the paper's: gradients either exact
  (analytic Jacobian of the chain: the strongest baseline) or by finite differences.
- PaperSqpFollower: the paper's own formulation (section 4.1: "the maximum distance between
  the joints of the manipulator and ideal path is used to build the objective function", the
  tip's distance "weighted by a factor"): minimise max_i d_i + w d_tip, in the epigraph form
  SLSQP can take (minimise t + w d_tip subject to d_i <= t for every joint), variables the
  joint angles and t, every derivative by finite differences (scipy's default when no jac is
  given, as MATLAB's fmincon without gradients). This is the baseline the paper's figures
  (230 ms per step, 1.3 mm tip deviation) and the issue's targets refer to.
The path is the target polyline with the feed axis behind the entry point, where the joints
not yet fed in lie. Each solve is warm-started from the previous step's angles.

scipy is a benchmark-only dependency: it is imported here, never by the core library.
"""

from dataclasses import dataclass
import math

import numpy as np
from scipy.optimize import minimize

from snake_path_follower.core.kinematics import clamp_to_cone, joint_rotation

# Objective in dm^2: SLSQP starts from an identity Hessian, so its first step is the gradient
# itself; in dm^2 that step is a sane fraction of a radian for centimetre deviations (in mm^2 it
# is thousands of radians and the line search gives up), and ftol = 1e-14 dm^2 still means
# deviations resolved to about 10 nm.
OBJECTIVE_SCALE = 1e2
# The paper's formulation is in metres; SLSQP's ftol of 1e-9 m = 1e-6 mm, the size of fmincon's
# default tolerances in the paper's millimetres (an assumption: the paper gives none). Its cost
# per step hardly depends on it (1e-10..1e-7 m measured): the kink of w d_tip at d_tip = 0, the
# optimum, ends most solves on a failed line search, not on ftol.
PAPER_TOLERANCE = 1e-9


@dataclass(frozen=True)
class SqpStep:
    """Result of one SQP step."""

    points: np.ndarray        # (n+1) x 3 joint points a_1..a_(n+1)
    pitch: np.ndarray         # (n,) rad
    yaw: np.ndarray           # (n,) rad
    iterations: int           # SLSQP iterations
    evaluations: int          # objective evaluations (finite differences included)
    success: bool             # SLSQP's own verdict
    message: str


def chain_points(base_displacement, pitch, yaw, link_lengths):
    """
    Joint points a_1..a_(n+1) of the chain, and the world rotation axes of every joint.

    base_displacement: feed travel from the start (the core's convention: a_1 is at
    x = base_displacement - total length, so 0 is the straight body with its tip at the origin).

    Returns (points (n+1) x 3, pitch_axes n x 3, yaw_axes n x 3): turning joint j's pitch
    (or yaw) by d turns every point beyond it by d about that axis through a_j.
    """
    n = len(link_lengths)
    points = np.zeros((n + 1, 3))
    points[0, 0] = base_displacement - float(np.sum(link_lengths))
    pitch_axes = np.empty((n, 3))
    yaw_axes = np.empty((n, 3))
    rotation = np.eye(3)
    for j in range(n):
        # Yaw turns about the previous link's z axis, pitch about the yoke's new y axis.
        yaw_axes[j] = rotation[:, 2]
        cy, sy = math.cos(yaw[j]), math.sin(yaw[j])
        pitch_axes[j] = rotation[:, 0] * -sy + rotation[:, 1] * cy
        rotation = rotation @ joint_rotation(pitch[j], yaw[j])
        points[j + 1] = points[j] + rotation[:, 0] * link_lengths[j]
    return points, pitch_axes, yaw_axes


def nearest_on_polyline(points, vertices):
    """
    Nearest points on a polyline (exact, brute force over all segments).

    points: M x 3; vertices: K x 3. Returns (nearest M x 3, squared distances M).
    """
    starts = vertices[:-1]
    segments = vertices[1:] - starts
    seg_sq = np.einsum('ij,ij->i', segments, segments)
    rel = points[:, None, :] - starts[None, :, :]
    t = np.clip(np.einsum('mkj,kj->mk', rel, segments) / seg_sq, 0.0, 1.0)
    feet = starts[None, :, :] + t[:, :, None] * segments[None, :, :]
    gaps = points[:, None, :] - feet
    dist_sq = np.einsum('mkj,mkj->mk', gaps, gaps)
    best = np.argmin(dist_sq, axis=1)
    rows = np.arange(len(points))
    return feet[rows, best], dist_sq[rows, best]


class SqpFollower:
    """Follow a path by one SLSQP solve per feed step, summed squared distances (stronger)."""

    def __init__(self, link_lengths, joint_limit, target_points, *, use_joint_limits=True,
                 tip_weight=10.0, gradients='analytic', tolerance=1e-14, max_iterations=200):
        """
        Set up the follower; the body starts straight with its tip at the path's start.

        link_lengths: (n,) m. joint_limit: cone half-angle (rad, scalar or (n,)).
        target_points: K x 3, starting at the origin tangent to +x (the feed axis).
        gradients: 'analytic' (exact) or 'numeric' (finite differences, as in the paper).
        """
        if gradients not in ('analytic', 'numeric'):
            raise ValueError(f"gradients must be 'analytic' or 'numeric', got {gradients!r}")
        self.link_lengths = np.asarray(link_lengths, dtype=float)
        self.n = len(self.link_lengths)
        self.joint_limit = np.broadcast_to(np.asarray(joint_limit, dtype=float), (self.n,))
        self.use_joint_limits = use_joint_limits
        self.tip_weight = float(tip_weight)
        self.gradients = gradients
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        total = float(np.sum(self.link_lengths))
        targets = np.asarray(target_points, dtype=float)
        # The feed axis behind the entry point: where the joints not yet fed in are.
        behind = np.array([[-2.0 * total - 1.0, 0.0, 0.0]])
        self.vertices = np.vstack([behind, targets])
        self.weights = np.ones(self.n)
        self.weights[-1] = self.tip_weight
        self.angles = np.zeros(2 * self.n)
        self.base_displacement = 0.0
        bounds = None
        constraints = ()
        if use_joint_limits:
            limit = self.joint_limit
            bounds = [(-lim, lim) for lim in np.concatenate([limit, limit])]
            cos_limit = np.cos(limit)
            constraints = ({
                'type': 'ineq',
                'fun': lambda x: (np.cos(x[:self.n]) * np.cos(x[self.n:]) - cos_limit),
                'jac': self._limit_jacobian,
            },)
        self.bounds = bounds
        self.constraints = constraints
        self._evaluations = 0

    def _limit_jacobian(self, x):
        """Jacobian of cos(pitch_i) cos(yaw_i) - cos(limit) by (pitch, yaw): n x 2n."""
        n = self.n
        cp, sp = np.cos(x[:n]), np.sin(x[:n])
        cy, sy = np.cos(x[n:]), np.sin(x[n:])
        jac = np.zeros((n, 2 * n))
        jac[np.arange(n), np.arange(n)] = -sp * cy
        jac[np.arange(n), n + np.arange(n)] = -cp * sy
        return jac

    def _objective(self, x, with_gradient):
        """Weighted squared distance of the joints from the path (and its gradient)."""
        self._evaluations += 1
        n = self.n
        points, pitch_axes, yaw_axes = chain_points(
            self.base_displacement, x[:n], x[n:], self.link_lengths)
        moving = points[1:]
        feet, dist_sq = nearest_on_polyline(moving, self.vertices)
        value = OBJECTIVE_SCALE * float(np.dot(self.weights, dist_sq))
        if not with_gradient:
            return value
        # d dist_sq_k / d point_k = 2 (a_k - foot_k) (the foot moves along the path only).
        pull = 2.0 * OBJECTIVE_SCALE * self.weights[:, None] * (moving - feet)  # n x 3
        # d a_k / d angle_j = axis_j x (a_k - a_j) for joint j before point k (j < k + 1).
        arms = moving[None, :, :] - points[:n, None, :]                # j x k x 3
        before = np.tril(np.ones((n, n), dtype=bool)).T[:, :, None]   # joint j moves point k>=j
        grad_pitch = np.sum(np.where(before, np.cross(pitch_axes[:, None, :], arms), 0.0)
                            * pull[None], axis=(1, 2))
        grad_yaw = np.sum(np.where(before, np.cross(yaw_axes[:, None, :], arms), 0.0)
                          * pull[None], axis=(1, 2))
        return value, np.concatenate([grad_pitch, grad_yaw])

    def step(self, base_displacement):
        """Solve for the arrangement with the base fed in by base_displacement (m, as the core)."""
        self.base_displacement = float(base_displacement)
        self._evaluations = 0
        result, angles = self._solve()
        if self.use_joint_limits:
            # SLSQP may end a hair outside an active constraint; the arrangement published
            # must respect the limit, so pull every joint back onto its cone.
            angles = self._onto_cone(angles)
        self.angles = angles
        points, _, _ = chain_points(self.base_displacement, angles[:self.n], angles[self.n:],
                                    self.link_lengths)
        return SqpStep(points=points, pitch=angles[:self.n].copy(), yaw=angles[self.n:].copy(),
                       iterations=int(result.nit), evaluations=self._evaluations,
                       success=bool(result.success), message=str(result.message))

    def _solve(self):
        """Run SLSQP from the previous angles; return (scipy result, angles (2n,))."""
        if self.gradients == 'analytic':
            fun, jac = (lambda x: self._objective(x, True)), True
        else:
            fun, jac = (lambda x: self._objective(x, False)), None
        result = minimize(fun, self.angles, jac=jac, method='SLSQP', bounds=self.bounds,
                          constraints=self.constraints,
                          options={'ftol': self.tolerance, 'maxiter': self.max_iterations})
        return result, np.asarray(result.x, dtype=float)

    def _onto_cone(self, angles):
        """Scale joints whose bending exceeds the limit back onto it (same bending direction)."""
        pitch, yaw, _ = clamp_to_cone(angles[:self.n], angles[self.n:], self.joint_limit)
        return np.concatenate([pitch, yaw])


class PaperSqpFollower(SqpFollower):
    """
    Follow a path by the paper's own SQP: minimise max joint distance + w * tip distance.

    Epigraph form: variables x = (pitch (n), yaw (n), t); minimise t + w d_tip(x) subject to
    t - d_i(x) >= 0 for every joint a_2..a_(n+1) (the tip included) and, with limits, the cone
    cos pitch_i cos yaw_i >= cos Phi_m and the bounds |pitch_i|, |yaw_i| <= Phi_m; t >= 0. No
    derivative is given: SLSQP differences the objective and every constraint (2-point, step
    sqrt(machine eps)), as fmincon does without gradients. Warm start: the previous step's
    angles, t = their largest distance from the path (a feasible start).
    """

    def __init__(self, link_lengths, joint_limit, target_points, *, use_joint_limits=True,
                 tip_weight=10.0, tolerance=PAPER_TOLERANCE, max_iterations=200):
        """Set up as SqpFollower; the angles' bounds and cone are those of SqpFollower."""
        super().__init__(link_lengths, joint_limit, target_points,
                         use_joint_limits=use_joint_limits, tip_weight=tip_weight,
                         gradients='numeric', tolerance=tolerance,
                         max_iterations=max_iterations)
        n = self.n
        angle_bounds = self.bounds if self.bounds is not None else [(None, None)] * (2 * n)
        self.paper_bounds = list(angle_bounds) + [(0.0, None)]
        constraints = [{'type': 'ineq', 'fun': lambda x: x[-1] - self._distances(x)}]
        if use_joint_limits:
            cos_limit = np.cos(self.joint_limit)
            constraints.append({
                'type': 'ineq',
                'fun': lambda x: np.cos(x[:n]) * np.cos(x[n:2 * n]) - cos_limit,
            })
        self.paper_constraints = tuple(constraints)
        self.bound = 0.0          # t of the last solve: its largest joint distance (m)
        self._cache = {}

    def _distances(self, x):
        """
        Distances (n,) of a_2..a_(n+1) from the path for x = (pitch, yaw, t).

        The objective and the constraints are differenced at the same points, so each
        arrangement is computed once per step (cached on the angles' bytes).
        """
        key = x[:2 * self.n].tobytes()
        distances = self._cache.get(key)
        if distances is None:
            self._evaluations += 1
            n = self.n
            points, _, _ = chain_points(self.base_displacement, x[:n], x[n:2 * n],
                                        self.link_lengths)
            _, dist_sq = nearest_on_polyline(points[1:], self.vertices)
            distances = np.sqrt(dist_sq)
            self._cache[key] = distances
        return distances

    def _paper_objective(self, x):
        """Return t + w * d_tip (m)."""
        return float(x[-1] + self.tip_weight * self._distances(x)[-1])

    def _solve(self):
        """Run SLSQP on (angles, t) from the previous angles; return (result, angles (2n,))."""
        self._cache = {}
        start = np.append(self.angles, 0.0)
        start[-1] = float(np.max(self._distances(start)))
        result = minimize(self._paper_objective, start, method='SLSQP',
                          bounds=self.paper_bounds, constraints=self.paper_constraints,
                          options={'ftol': self.tolerance, 'maxiter': self.max_iterations})
        self._cache = {}
        x = np.asarray(result.x, dtype=float)
        self.bound = float(x[-1])
        return result, x[:2 * self.n].copy()
