"""
The paper's paths as dense ideal polylines, placed at the entry point heading +x.

Every scenario returns a TargetPath sampled at equal arc length (default 0.1 mm), whose first
point is the origin (the entry point) and whose first tangent is +x (the feed axis), so the
straight body on the feed axis enters it without a kink. These are the IDEAL curves that
deviations are measured against; the follower is given a coarser resampling of them
(e.g. `s_bend().resample(0.005)`, the paper's 5 mm target points).

The paper gives the helices and the sinusoid in mm without a parameter range or a placement;
here each is shifted so its first point is the origin, rotated so its tangent there is +x (the
rotation that turns the tangent onto +x about their common normal) and cut at the arc length
`length` (default 0.95 m, within the reach of the 6 x 185 mm = 1.11 m body, so the tip can
reach the end within the base stroke). The conic helix starts at t = 2.6, the others at t = 0.
"""

from collections.abc import Callable
import math

import numpy as np

from snake_path_follower.core.path import TargetPath

# Sampling of the ideal curves (m); a 5 mm target chord on R = 300 mm has a 0.0104 mm sagitta,
# so the ideal curve has to be much finer than that for deviations to mean anything.
IDEAL_SPACING = 1e-4
DEFAULT_LENGTH = 0.95
S_BEND_RADIUS = 0.3
# Where the conic helix is entered (see conic_helix).
CONIC_HELIX_T_START = 2.6


def s_bend(spacing: float = IDEAL_SPACING, radius: float = S_BEND_RADIUS) -> TargetPath:
    """
    Return the paper's S-bend: two opposite 90-degree arcs of `radius` in the xy plane.

    The first arc starts at the origin tangent to +x (centre (0, R)); the second ends at
    (2R, 2R) heading +x (centre (2R, R)). Length pi R (0.942 m for R = 0.3 m).
    """
    quarter = 0.5 * math.pi * radius
    count = max(2, int(math.ceil(quarter / spacing)) + 1)
    angle = np.linspace(0.0, 0.5 * math.pi, count)
    first = np.column_stack([radius * np.sin(angle), radius * (1.0 - np.cos(angle)),
                             np.zeros(count)])
    second = np.column_stack([2.0 * radius - radius * np.cos(angle),
                              radius + radius * np.sin(angle), np.zeros(count)])
    return TargetPath(np.vstack([first, second[1:]]))


def _rotation_onto_x(tangent):
    """Return the rotation matrix that turns unit `tangent` onto +x about their normal."""
    t = np.asarray(tangent, dtype=float)
    t = t / np.linalg.norm(t)
    x = np.array([1.0, 0.0, 0.0])
    axis = np.cross(t, x)
    s = np.linalg.norm(axis)
    c = float(np.dot(t, x))
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([-1.0, -1.0, 1.0])
    k = axis / s
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * cross + (1.0 - c) * cross @ cross


def _place(curve, length, spacing, t_start=0.0, t_max=40.0, samples=200001):
    """
    Return the dense TargetPath of `curve(t)` (mm) for t from `t_start`, placed and cut.

    The curve is sampled finely, cut where its arc length reaches `length` (m), resampled at
    equal arc length `spacing`, shifted so t = t_start is the origin and rotated so the
    tangent there is +x.
    """
    t = np.linspace(t_start, t_start + t_max, samples)
    points = curve(t) * 1e-3
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    if arc[-1] < length:
        raise ValueError(f'curve shorter than {length} m for t <= {t_max}')
    count = int(math.ceil(length / spacing)) + 1
    wanted = np.linspace(0.0, length, count)
    dense = np.column_stack([np.interp(wanted, arc, points[:, i]) for i in range(3)])
    dense -= points[0]
    tangent = points[1] - points[0]
    return TargetPath(dense @ _rotation_onto_x(tangent).T)


def conic_helix(spacing: float = IDEAL_SPACING, length: float = DEFAULT_LENGTH,
                t_start: float = CONIC_HELIX_T_START) -> TargetPath:
    """
    Return the conic helix of eq 20 (mm): x = 60t sin(pi t/15), y = 24t, z = 60t cos.

    Its curvature falls with t (R = 166 mm at t = 0). The paper's Table 2 gives 38.15 deg as
    the largest bend of the 6 x 185 mm body without limits; entered at t = 0 it would be
    53.5 deg (and too tight to follow within 30 deg), so the curve is taken from
    t_start = 2.6, where following it without limits gives 38.2 deg.
    """
    def curve(t):
        return np.column_stack([60.0 * t * np.sin(math.pi * t / 15.0), 24.0 * t,
                                60.0 * t * np.cos(math.pi * t / 15.0)])
    return _place(curve, length, spacing, t_start=t_start)


def sinusoid(spacing: float = IDEAL_SPACING, length: float = DEFAULT_LENGTH) -> TargetPath:
    """Return the sinusoid of eq 21 (mm): x = 0, y = 30t, z = 95 sin(pi t/15)."""
    def curve(t):
        return np.column_stack([np.zeros_like(t), 30.0 * t, 95.0 * np.sin(math.pi * t / 15.0)])
    return _place(curve, length, spacing)


def second_helix(spacing: float = IDEAL_SPACING, length: float = DEFAULT_LENGTH
                 ) -> TargetPath:
    """Return the helix of eq 22 (mm): x = 90t sin(pi t/20), y = 24t, z = 90t cos(pi t/20)."""
    def curve(t):
        return np.column_stack([90.0 * t * np.sin(math.pi * t / 20.0), 24.0 * t,
                                90.0 * t * np.cos(math.pi * t / 20.0)])
    return _place(curve, length, spacing)


SCENARIOS: dict[str, Callable[..., TargetPath]] = {
    's_bend': s_bend,
    'conic_helix': conic_helix,
    'sinusoid': sinusoid,
    'second_helix': second_helix,
}
