"""
What the planner knows about the robot before it commands anything (no ROS).

`RobotWatch` keeps the bridge's robot description, the measured pose from `joint_states` and
when it last came, and gives a `Verdict`: '' when the planner may command, otherwise the
reason it must not, at the level it is reported at:

- no description from the bridge yet (WARN), or one that differs from the planner's (ERROR,
  naming every differing entry with both values);
- no `joint_states` yet (WARN), or none for `timeout` seconds (ERROR "robot not responding");
- the robot at rest and its measured pose not agreeing with the planner's (ERROR, with the
  measured pose and what to do): every joint angle within `joint_tolerance` (rad) and the
  feed within `feed_tolerance` (m) of the planner's last command. While the snake moves the
  measured pose lags the commands by about one step, so agreement is judged at rest only
  (`check_pose`, decided by the planner node after SETTLE_TIME without motion commands).

The planner turns a reason into `PlannerSession.interlock`: nothing is commanded, a motion
pauses and goes on by itself once the verdict is clear again. Time comes from an injected
clock (tests drive it by hand).
"""

from dataclasses import dataclass
import math
import time

import numpy as np

from snake_path_follower.core.kinematics import FEED_JOINT, joint_names
from snake_path_follower.robot_description import (
    describe_differences, DescriptionError, RobotDescription)

OK, WARN, ERROR = 'ok', 'warn', 'error'
# Defaults of the planner's parameters (documented in config/robot.yaml and the README).
JOINT_TOLERANCE = 0.035  # rad (2 deg)
FEED_TOLERANCE = 0.002  # m
JOINT_STATES_TIMEOUT = 0.5  # s (10 joint_states periods of the bridge)
# At rest for this long (s) after the last motion command, the measured pose must agree.
SETTLE_TIME = 1.0
NOT_RESPONDING = 'robot not responding'
NOT_FOLLOWING = 'robot does not follow the commands'
# While moving, the measured feed may lag the commands by this many steps (drive lag, one
# command period, the encoder sample) before the robot counts as not following.
FOLLOW_STEPS = 4
FOLLOW_TIME = 0.5  # s of commanded motion, whichever allows more
# Only a recent report (s) tells whether the robot follows (a stale one: not responding).
FRESH = 0.1


@dataclass(frozen=True)
class Verdict:
    """'' (command) or why not, the level to report it at, and the measured pose if any."""

    reason: str = ''
    level: str = OK
    measured: tuple | None = None  # (pitch (n,), yaw (n,), feed) or None


@dataclass(frozen=True)
class Pose:
    """A pose of the snake: joint angles (rad) and feed (m)."""

    pitch: np.ndarray
    yaw: np.ndarray
    feed: float


class RobotWatch:
    """The robot as the planner sees it: description, measured pose, liveness."""

    def __init__(self, description, *, joint_tolerance=JOINT_TOLERANCE,
                 feed_tolerance=FEED_TOLERANCE, timeout=JOINT_STATES_TIMEOUT,
                 clock=time.monotonic):
        """Watch for `description`: the planner's own RobotDescription, the bridge's must match."""
        self.description = description
        self.joint_tolerance = float(joint_tolerance)
        self.feed_tolerance = float(feed_tolerance)
        self.timeout = float(timeout)
        self._clock = clock
        self._names = joint_names(description.n_sections) + [FEED_JOINT]
        self.bridge_description = None
        self.description_problem = None  # None: none heard yet; '' when it matches
        self.measured: Pose | None = None
        self.measured_at: float | None = None  # set together with measured
        self.joint_states_problem = ''

    # ---------------------------------------------------------------- input

    def on_description(self, text):
        """Take the bridge's description (JSON); return the problem ('' when it matches)."""
        try:
            theirs = RobotDescription.from_json(text)
        except DescriptionError as error:
            self.bridge_description = None
            self.description_problem = f"the bridge's robot_description is not usable: {error}"
            return self.description_problem
        self.bridge_description = theirs
        differences = self.description.differences(theirs)
        self.description_problem = '' if not differences else (
            "robot description differs from the hardware_bridge's in "
            f'{", ".join(name for name, _, _ in differences)}: '
            f'{describe_differences(differences)}; give both nodes the same robot YAML')
        return self.description_problem

    def on_joint_states(self, names, positions):
        """Take one measured joint_states message; return '' or why it was not used."""
        index = {name: i for i, name in enumerate(names)}
        missing = [name for name in self._names if name not in index]
        if missing or len(positions) != len(names):
            self.joint_states_problem = (
                f'joint_states without {", ".join(missing[:4])}' if missing
                else 'joint_states with a different number of names and positions')
            return self.joint_states_problem
        values = np.array([positions[index[name]] for name in self._names], dtype=float)
        if not np.all(np.isfinite(values)):
            self.joint_states_problem = 'joint_states with NaN or infinite positions ' \
                '(an encoder or the feed drive has not reported)'
            return self.joint_states_problem
        self.joint_states_problem = ''
        self.measured = Pose(values[0:-1:2].copy(), values[1:-1:2].copy(), float(values[-1]))
        self.measured_at = self._clock()
        return ''

    # ---------------------------------------------------------------- judgement

    def fresh(self):
        """Tell whether joint_states came within the timeout."""
        return self.measured_at is not None and \
            self._clock() - self.measured_at <= self.timeout

    def verdict(self, planned, check_pose=True, follow_allowance=None):
        """
        Tell whether the planner may command, for its pose `planned` (Pose).

        check_pose: compare the measured with the planned pose (the snake is at rest).
        follow_allowance: while it moves (check_pose False), how far (m) the measured feed may
        be from the commanded one before the robot counts as not following (None: no check).
        """
        measured = self._measured_tuple()
        if self.description_problem is None:
            return Verdict('waiting for the robot description on robot_description (is the '
                           'hardware_bridge running?)', WARN, measured)
        if self.description_problem:
            return Verdict(self.description_problem, ERROR, measured)
        if self.measured_at is None:
            why = f' ({self.joint_states_problem})' if self.joint_states_problem else ''
            return Verdict(f'waiting for joint_states from the robot{why}', WARN, None)
        age = self._clock() - self.measured_at
        if age > self.timeout:
            why = f'; last problem: {self.joint_states_problem}' \
                if self.joint_states_problem else ''
            return Verdict(f'{NOT_RESPONDING}: no joint_states for {age:.1f} s (timeout '
                           f'{self.timeout:g} s); paused until the robot reports again and '
                           f'agrees{why}', ERROR, measured)
        if check_pose:
            disagreement = self.disagreement(planned)
            if disagreement:
                return Verdict(disagreement, ERROR, measured)
        elif follow_allowance is not None and planned is not None and age <= FRESH and \
                self.measured is not None and \
                abs(self.measured.feed - planned.feed) > follow_allowance:
            return Verdict(f'{NOT_FOLLOWING}: measured feed {self.measured.feed:.4f} m, '
                           f'commanded {planned.feed:.4f} m (more than {follow_allowance:.4f} '
                           'm apart); paused until it agrees (drives not enabled? blocked?)',
                           ERROR, measured)
        return Verdict('', OK, measured)

    def disagreement(self, planned, measured=None):
        """'' when `measured` (default: the last joint_states) agrees with `planned`."""
        measured = measured or self.measured
        if measured is None:
            return 'no measured pose'
        off = []
        feed_error = measured.feed - planned.feed
        if abs(feed_error) > self.feed_tolerance:
            off.append(f'feed {measured.feed:.4f} m (planner {planned.feed:.4f} m)')
        for axis, got, want in (('pitch', measured.pitch, planned.pitch),
                                ('yaw', measured.yaw, planned.yaw)):
            for j in np.flatnonzero(np.abs(np.asarray(got) - np.asarray(want))
                                    > self.joint_tolerance):
                off.append(f'joint {j + 1} {axis} {got[j]:.4f} rad (planner {want[j]:.4f})')
        if not off:
            return ''
        return ("measured pose does not agree with the planner's (tolerance "
                f'{self.joint_tolerance:g} rad, {self.feed_tolerance:g} m): {"; ".join(off)}. '
                f'Measured: {format_pose(measured)}. Nothing moves: bring the snake to the '
                "planner's pose (or home: straight, feed 0) and reset, or restart the "
                'planner with the journal of this motion')

    def _measured_tuple(self):
        if self.measured is None:
            return None
        return (self.measured.pitch, self.measured.yaw, self.measured.feed)


def format_pose(pose):
    """Return the pose as one line: feed, then pitch/yaw of every joint (rad)."""
    joints = ', '.join(f'{p:.4f}/{y:.4f}' for p, y in zip(pose.pitch, pose.yaw))
    return f'feed {pose.feed:.4f} m, pitch/yaw [{joints}] rad'


def is_home(pose, joint_tolerance=JOINT_TOLERANCE, feed_tolerance=FEED_TOLERANCE):
    """Tell whether the pose is the retracted one: straight, feed 0."""
    return (abs(pose.feed) <= feed_tolerance
            and bool(np.all(np.abs(pose.pitch) <= joint_tolerance))
            and bool(np.all(np.abs(pose.yaw) <= joint_tolerance))
            and math.isfinite(pose.feed))
