"""
The checks every commanded step passes: joint limits, continuity, and a corridor about the path.

A step goes from the last commanded arrangement to a candidate (the follower's next step, as it
would be commanded). It may be commanded only if

    joint_limit            every joint's bending is within its cone limit;
    max_tip_deviation      the tip is within this distance of the path;
    max_body_deviation     every body point (sampled along the links) is within this of it;
    max_joint_speed        no joint angle (pitch or yaw) changes by more than this x step period;
    max_body_point_speed   no body point moves by more than this x step period.

A body point between two joint points moves by the same fraction of their displacements (the
links are rigid and keep their lengths), so its displacement is at most the larger of theirs:
checking the joint points checks the whole body. The first bound a candidate breaks is
returned as a `Violation` that says where and by how much; the caller does not command the
step (the planner holds the last one and stops: nothing is improvised).

numpy only, no ROS: the planner session uses it per step, the tests use it as the judge.
"""

from dataclasses import dataclass
import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from snake_path_follower.core.kinematics import bending_of, clamp_to_cone, forward_kinematics

if TYPE_CHECKING:  # the follower is passed in, never imported here at run time
    from snake_path_follower.core.follower import Arrangement, PathFollower

# Bending angles within this of the limit count as on it (rounding of the geometry), rad.
LIMIT_SLACK = 1e-9
# Steps within this of a continuity bound count as within it (rounding), rad or m.
STEP_SLACK = 1e-12

# Defaults for the paper's hardware (one step of 5 mm every 0.2 s): the S-bend, the helices and
# the sinusoid change a joint by at most 0.036 rad and move a joint point by at most 7.4 mm per
# step (0.18 rad/s, 0.037 m/s), their body stays 34 mm from the path and the tip 0.01 mm.
# About five times that: room for a demo run four times faster, none for a jump.
DEFAULT_MAX_JOINT_SPEED = 1.0
DEFAULT_MAX_BODY_POINT_SPEED = 0.2
DEFAULT_MAX_TIP_DEVIATION = 0.005
DEFAULT_MAX_BODY_DEVIATION = 0.05

BOUNDS = ('joint_limit', 'max_tip_deviation', 'max_body_deviation', 'max_joint_speed',
          'max_body_point_speed')


@dataclass(frozen=True)
class SafetyLimits:
    """The bounds of one step (SI: rad, m; the speeds as bounds per step)."""

    joint_limits: tuple
    max_joint_step: float
    max_point_step: float
    max_tip_deviation: float
    max_body_deviation: float
    # For the messages: the speeds and the period the step bounds come from.
    max_joint_speed: float = math.nan
    max_body_point_speed: float = math.nan
    step_period: float = math.nan

    @classmethod
    def from_speeds(cls, joint_limits: npt.ArrayLike, *, max_joint_speed: float,
                    max_body_point_speed: float, step_period: float,
                    max_tip_deviation: float, max_body_deviation: float) -> 'SafetyLimits':
        """Return the limits of a step of `step_period` s at the given speeds (rad/s, m/s)."""
        return cls(tuple(float(v) for v in np.reshape(joint_limits, -1)),
                   float(max_joint_speed) * float(step_period),
                   float(max_body_point_speed) * float(step_period),
                   float(max_tip_deviation), float(max_body_deviation),
                   float(max_joint_speed), float(max_body_point_speed), float(step_period))


@dataclass(frozen=True)
class Body:
    """An arrangement as commanded: joint angles (n,) rad, joint points ((n+1) x 3) m."""

    pitch: np.ndarray
    yaw: np.ndarray
    points: np.ndarray
    tip_deviation: float = 0.0
    body_deviation: float = 0.0


@dataclass(frozen=True)
class Violation:
    """The first bound a step would break: which, where, and by how much."""

    bound: str        # one of BOUNDS (the parameter's name)
    joint: int        # joint 1..n from the base (0: the bound is not about one joint)
    value: float      # what the step would need (rad, m; per step for the speeds)
    limit: float      # the bound (same unit)
    unit: str         # 'rad' or 'm'
    what: str         # the need in words, e.g. 'yaw of joint 3 by 0.5236 rad in one step'

    def describe(self) -> str:
        """Return the violation in one line a user can act on."""
        return f'the next step would {self.what}, beyond {self.bound} ({self._limit_text()})'

    def _limit_text(self):
        if self.bound == 'joint_limit':
            return f'{math.degrees(self.limit):.2f} deg'
        if self.bound in ('max_tip_deviation', 'max_body_deviation'):
            return f'{self.limit * 1e3:.1f} mm'
        return f'{self.limit:.4g} {self.unit} per step'


def check_step(limits: SafetyLimits, previous: Body, candidate: Body) -> Violation | None:
    """
    Return the first Violation of the step `previous` -> `candidate` (Body), or None.

    The order is the order of BOUNDS: the limits, the corridor, then continuity.
    """
    bending = bending_of(candidate.pitch, candidate.yaw)
    over = bending - np.asarray(limits.joint_limits)
    worst = int(np.argmax(over))
    if over[worst] > LIMIT_SLACK:
        return Violation('joint_limit', worst + 1, float(bending[worst]),
                         limits.joint_limits[worst], 'rad',
                         f'bend joint {worst + 1} by {math.degrees(bending[worst]):.2f} deg')
    if candidate.tip_deviation > limits.max_tip_deviation:
        return Violation('max_tip_deviation', len(bending), float(candidate.tip_deviation),
                         limits.max_tip_deviation, 'm',
                         f'put the tip {candidate.tip_deviation * 1e3:.1f} mm off the path')
    if candidate.body_deviation > limits.max_body_deviation:
        return Violation('max_body_deviation', 0, float(candidate.body_deviation),
                         limits.max_body_deviation, 'm',
                         f'put the body {candidate.body_deviation * 1e3:.1f} mm off the path')
    changes = np.abs(np.column_stack([candidate.pitch - previous.pitch,
                                      candidate.yaw - previous.yaw]))
    row, column = np.unravel_index(int(np.argmax(changes)), changes.shape)
    if changes[row, column] > limits.max_joint_step + STEP_SLACK:
        axis = ('pitch', 'yaw')[column]
        return Violation('max_joint_speed', int(row) + 1, float(changes[row, column]),
                         limits.max_joint_step, 'rad',
                         f'change the {axis} of joint {row + 1} by '
                         f'{changes[row, column]:.4f} rad in one step')
    moves = np.linalg.norm(np.asarray(candidate.points) - np.asarray(previous.points), axis=1)
    point = int(np.argmax(moves))
    if moves[point] > limits.max_point_step + STEP_SLACK:
        name = 'the tip' if point == len(moves) - 1 else f'joint point {point + 1}'
        return Violation('max_body_point_speed', point + 1 if point < len(moves) - 1 else 0,
                         float(moves[point]), limits.max_point_step, 'm',
                         f'move {name} by {moves[point] * 1e3:.1f} mm in one step')
    return None


def commanded_body(arrangement: 'Arrangement', follower: 'PathFollower',
                   joint_limit: npt.ArrayLike, link_lengths: npt.ArrayLike) -> Body:
    """
    Return the Body a step would command: the arrangement after the cone clamp.

    When the clamp changes nothing (the method's limits hold) that is the arrangement; when
    it does (the plain method, rounding), the body is rebuilt from the clamped angles and
    measured against the path again, so what is judged is what is commanded.
    """
    pitch, yaw, clamped = clamp_to_cone(arrangement.pitch, arrangement.yaw, joint_limit)
    if not clamped.any():
        return Body(pitch, yaw, np.asarray(arrangement.points), float(arrangement.tip_deviation),
                    float(arrangement.body_deviation))
    points = forward_kinematics(arrangement.base_displacement, pitch, yaw, link_lengths)
    tip, body = follower.deviation(points)
    return Body(pitch, yaw, points, tip, body)


def evaluate_step(follower: 'PathFollower', increment: float, limits: SafetyLimits,
                  previous: Body, joint_limit: npt.ArrayLike
                  ) -> tuple['Arrangement', 'PathFollower', Body, Violation | None]:
    """
    Return (arrangement, stepped follower, Body as commanded, Violation or None) of one step.

    The follower does not move (the step runs on a copy). One definition for the planner's
    steps and for its preview, so the forecast is what the follow will do.
    """
    arrangement, trial = follower.stepped(increment)
    body = commanded_body(arrangement, trial, joint_limit, follower.model.link_lengths)
    violation = check_step(limits, previous, body)
    if violation is None and trial.stop_reason in ('end of path', 'off the path'):
        # The end only with the tip, as commanded, on it: the core judged its own
        # arrangement, which the clamp may have moved.
        end = np.asarray(trial.path.points[-1])
        distance = float(np.linalg.norm(np.asarray(body.points[-1]) - end))
        if trial.stop_reason == 'off the path' or distance > limits.max_tip_deviation:
            violation = Violation(
                'max_tip_deviation', len(body.pitch), distance, limits.max_tip_deviation, 'm',
                f'stop the tip {distance * 1e3:.1f} mm from the end of the path, its nearest '
                'path point past the end')
    return arrangement, trial, body, violation
