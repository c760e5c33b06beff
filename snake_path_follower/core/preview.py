"""
A dry run of a whole path before (or while) it is followed: how far it can be followed, safely.

`preview` steps a copy of the follower from where the motion is to the end of the path (or
the feed stroke), judging every step with `safety.evaluate_step`, the planner's own
definition of a step. The forecast is therefore what the follow will do, step for step, as
long as nothing else changes (a new path, a pause does not change it, a parameter may):
followable to arc length s, the largest tip and body deviation on the way, and the first
step that would break a bound, with why. numpy only, no ROS; the planner runs it in its path
thread (planning/path_intake.py), never in the step timer.
"""

from dataclasses import dataclass
import math
from typing import Callable, TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from snake_path_follower.core import safety

if TYPE_CHECKING:  # the follower imports nothing of this module: no cycle at run time
    from snake_path_follower.core.follower import PathFollower

CANCELLED = 'cancelled'  # the stop_reason of a dry run stopped by its caller


@dataclass(frozen=True)
class Forecast:
    """What following a path will do (SI: m)."""

    followable: bool            # reaches the path's end (or the feed stroke) within bounds
    followable_to: float        # tip arc length (m) the follow gets to
    path_length: float          # m
    steps: int                  # safe steps forecast
    tip_deviation_max: float    # m, over those steps
    body_deviation_max: float   # m
    stop_reason: str            # 'end of path', 'feed stroke', 'blocked: <bound>', 'cancelled'
    violation: safety.Violation | None = None  # the first step not taken (None: followable)
    blocked_at: float = math.nan         # tip arc length (m) that step would go to
    blocked_point: tuple | None = None     # the path point there (x, y, z), m

    def describe(self) -> str:
        """Return the forecast in one line."""
        if self.stop_reason == CANCELLED:
            return 'preview cancelled (a newer path arrived)'
        head = (f'followable to arc length {self.followable_to:.4f} m of '
                f'{self.path_length:.4f} m in {self.steps} steps (tip within '
                f'{self.tip_deviation_max * 1e3:.2f} mm, body within '
                f'{self.body_deviation_max * 1e3:.1f} mm of the path)')
        if self.violation is None:
            return f'{head}, to the {self.stop_reason}'
        return (f'{head}; then blocked at arc length {self.blocked_at:.4f} m: '
                f'{self.violation.describe()}')


def preview(follower: 'PathFollower', limits: safety.SafetyLimits, joint_limit: np.ndarray,
            previous: safety.Body, feed_step: float, *, max_steps: int | None = None,
            cancelled: Callable[[], bool] | None = None,
            start_arc: float | None = None) -> Forecast:
    """
    Return the Forecast of following `follower`'s path from its state on, forward.

    previous: the Body last commanded (continuity is judged from it). cancelled: a callable
    polled every step; when it returns True the run stops with stop_reason 'cancelled'.
    start_arc: the tip's arc length as the caller reports it now (default: the follower's
    arrangement's), where the forecast stands if not even one step can be taken. The
    follower itself does not move (every step runs on a copy).
    """
    path_length = follower.path.length
    stroke = min(follower.model.feed_stroke, follower.model.total_length)
    if max_steps is None:
        max_steps = int(math.ceil(stroke / feed_step)) + 2
    current = follower
    tip_arc = float(follower.arrangement.tip_arc_length if start_arc is None else start_arc)
    tip_max = body_max = 0.0
    steps = 0
    while steps < max_steps:
        if cancelled is not None and cancelled():
            return Forecast(False, tip_arc, path_length, steps, tip_max, body_max, CANCELLED)
        arrangement, trial, body, violation = safety.evaluate_step(
            current, feed_step, limits, previous, joint_limit)
        if violation is not None:
            blocked_at = min(max(float(arrangement.tip_arc_length), tip_arc), path_length)
            point = tuple(float(v) for v in current.path.point_at(blocked_at))
            return Forecast(False, tip_arc, path_length, steps, tip_max, body_max,
                            f'blocked: {violation.bound}', violation, blocked_at, point)
        steps += 1
        current, previous = trial, body
        tip_arc = float(arrangement.tip_arc_length)
        tip_max = max(tip_max, body.tip_deviation)
        body_max = max(body_max, body.body_deviation)
        if trial.done:
            break
    reason = current.stop_reason if current.done else 'step limit'
    return Forecast(current.done, tip_arc, path_length, steps, tip_max, body_max, reason)


def body_of(pitch: npt.ArrayLike, yaw: npt.ArrayLike, points: npt.ArrayLike) -> safety.Body:
    """Return the safety.Body of a commanded arrangement (copies of the arrays)."""
    return safety.Body(np.array(pitch), np.array(yaw), np.array(points))
