"""
Paths that a snake of the paper's kind cannot follow to the end (dense polylines).

The cases the safety checks are built and tested against (tests, bench).

Each starts at the origin heading +x unless it says otherwise, sampled every
`spacing` m (resample them as any path):

    u_turn            straight, then a half circle of radius 10 mm back the way it came
    zig_zag           3D, a 90-degree corner every 20 mm after a straight lead-in
    reversing         straight out, then straight back along itself (a cusp at the tip)
    heading_back      leaves the entry point along -x, behind the body
    conic_helix_t0    the paper's eq 20 entered at t = 0 (R = 166 mm, too tight for 30 deg)
    random_curvy      a smooth random 3D curve whose curvature reaches `max_curvature`
"""

import math

import numpy as np

from snake_path_follower.core import scenarios
from snake_path_follower.core.path import TargetPath

SPACING = 1e-4


def _polyline(corners, spacing):
    """Return the TargetPath through `corners` sampled every `spacing` m along each side."""
    corners = np.asarray(corners, dtype=float)
    pieces = [corners[:1]]
    for a, b in zip(corners[:-1], corners[1:]):
        count = max(1, int(math.ceil(np.linalg.norm(b - a) / spacing)))
        t = np.arange(1, count + 1)[:, None] / count
        pieces.append(a + t * (b - a))
    return TargetPath(np.vstack(pieces))


def u_turn(radius: float = 0.01, lead: float = 0.3, back: float = 0.3,
           spacing: float = SPACING) -> TargetPath:
    """Return `lead` m along +x, a half circle of `radius` (turning +y), `back` m along -x."""
    count = max(8, int(math.ceil(math.pi * radius / spacing)))
    angle = np.linspace(0.0, math.pi, count + 1)[1:]
    turn = np.column_stack([lead + radius * np.sin(angle), radius * (1.0 - np.cos(angle)),
                            np.zeros_like(angle)])
    straight = _polyline([[0.0, 0.0, 0.0], [lead, 0.0, 0.0]], spacing).points
    home = _polyline([[lead, 2.0 * radius, 0.0], [lead - back, 2.0 * radius, 0.0]],
                     spacing).points[1:]
    return TargetPath(np.vstack([straight, turn, home]))


def zig_zag(side: float = 0.02, lead: float = 0.2, corners: int = 30,
            spacing: float = SPACING) -> TargetPath:
    """Return a lead-in of `lead` m along +x, then `corners` sides of `side` m at 90 deg in 3D."""
    cycle = ([0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0],
             [0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0])
    points = [np.zeros(3), np.array([lead, 0.0, 0.0])]
    for i in range(corners):
        points.append(points[-1] + side * np.asarray(cycle[i % len(cycle)]))
    return _polyline(points, spacing)


def reversing(out: float = 0.4, back: float = 0.3, spacing: float = SPACING) -> TargetPath:
    """Return `out` m along +x, then `back` m straight back along itself."""
    return _polyline([[0.0, 0.0, 0.0], [out, 0.0, 0.0], [out - back, 0.0, 0.0]], spacing)


def heading_back(length: float = 0.4, spacing: float = SPACING) -> TargetPath:
    """Return a path that leaves the entry point along -x (where the body is)."""
    return _polyline([[0.0, 0.0, 0.0], [-length, 0.0, 0.0]], spacing)


def conic_helix_t0(spacing: float = SPACING) -> TargetPath:
    """Return the conic helix of eq 20 entered at t = 0 (scenarios.conic_helix(t_start=0))."""
    return scenarios.conic_helix(spacing=spacing, t_start=0.0)


def random_curvy(seed: int, max_curvature: float = 40.0, length: float = 0.9,
                 spacing: float = SPACING) -> TargetPath:
    """
    Return a smooth random 3D curve from the origin heading +x, curvature up to the bound.

    The curvature (1/m) varies smoothly along the curve between 0 and `max_curvature`, the
    bending plane turns at random: integrated as a space curve, so the bound is exact.
    """
    rng = np.random.default_rng(seed)
    count = int(math.ceil(length / spacing))
    s = np.linspace(0.0, length, count + 1)
    waves = rng.uniform(2.0, 12.0, 3)
    phases = rng.uniform(0.0, 2.0 * math.pi, 3)
    curvature = max_curvature * 0.5 * (1.0 + np.sin(waves[0] * s + phases[0]))
    torsion = 20.0 * np.sin(waves[1] * s + phases[1]) * np.cos(waves[2] * s + phases[2])
    tangent, normal = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    points = np.zeros((count + 1, 3))
    for i in range(count):
        binormal = np.cross(tangent, normal)
        tangent, normal = (tangent + spacing * curvature[i] * normal,
                           normal + spacing * (-curvature[i] * tangent
                                               + torsion[i] * binormal))
        tangent /= np.linalg.norm(tangent)
        normal -= np.dot(normal, tangent) * tangent
        normal /= np.linalg.norm(normal)
        points[i + 1] = points[i] + spacing * tangent
    return TargetPath(points)


HARD_PATHS = {
    'u_turn': u_turn,
    'zig_zag': zig_zag,
    'reversing': reversing,
    'heading_back': heading_back,
    'conic_helix_t0': conic_helix_t0,
}
