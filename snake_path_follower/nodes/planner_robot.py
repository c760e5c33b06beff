"""
The planner's link to the robot: description check, joint_states agreement, journal (ROS).

A part of the planner node kept in its own file (the logic is ROS-free, in planning/:
supervision.py, journal.py, PlannerSession.interlock / replay / restore).
With `require_robot` (the default):
    subscribes  robot_description (std_msgs/String, latched; from the hardware_bridge)
                joint_states (sensor_msgs/JointState; measured joints and feed)
    parameters  joint_tolerance (rad), feed_tolerance (m): the measured pose agrees with
                the planner's; joint_states_timeout (s): then "robot not responding";
                journal_path ('' = $ROS_HOME/snake_path_follower/<node>_journal.json)
Every 0.1 s and on every joint_states it judges the robot (supervision.RobotWatch) and sets
or lifts the session's interlock, logging each change once; it writes the journal before
every command that changes the pose and after every change of state; at start it reads the
journal and, once the robot reports a pose that matches it, comes up paused at that pose.
"""

import math
import threading
import time
from typing import Any, Callable

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState
from snake_path_follower.nodes.robot_parameters import LATCHED_DESCRIPTION, TOPIC
from snake_path_follower.planning import supervision
from snake_path_follower.planning.journal import default_path, Journal, JournalError
from snake_path_follower.planning.planner_session import IDLE, MOVING, PlannerSession
from snake_path_follower.planning.supervision import Pose, RobotWatch
from snake_path_follower.robot_description import RobotDescription
from std_msgs.msg import String

CHECK_PERIOD = 0.1  # s between judgements besides every joint_states


def _range(low, high):
    return [FloatingPointRange(from_value=float(low), to_value=float(high))]


PARAMETERS = {
    'require_robot': (True, ParameterDescriptor(
        description="command nothing until the bridge's robot_description matches and "
                    'joint_states agree (false: open loop, tests and offline use only; no '
                    'journal then)', read_only=True)),
    'joint_tolerance': (supervision.JOINT_TOLERANCE, ParameterDescriptor(
        description='the measured pose agrees when every joint angle is within this of the '
                    "planner's (rad)", read_only=True, floating_point_range=_range(1e-4, 0.5))),
    'feed_tolerance': (supervision.FEED_TOLERANCE, ParameterDescriptor(
        description='... and the feed within this (m)', read_only=True,
        floating_point_range=_range(1e-5, 0.1))),
    'joint_states_timeout': (supervision.JOINT_STATES_TIMEOUT, ParameterDescriptor(
        description='no joint_states for this long: pause, ERROR robot not responding (s)',
        read_only=True, floating_point_range=_range(0.05, 60.0))),
    'journal_path': ('', ParameterDescriptor(
        description='journal file; empty: $ROS_HOME/snake_path_follower/<node>_journal.json',
        read_only=True)),
}


class RobotLink:
    """Watches the robot for the planner node and keeps its journal."""

    def __init__(self, node: Node, session: PlannerSession, description: RobotDescription,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """Declare the parameters and, with require_robot, subscribe and read the journal."""
        self._node = node
        self._session = session
        self._clock = clock
        for name, (default, descriptor) in PARAMETERS.items():
            node.declare_parameter(name, default, descriptor)
        value = lambda name: node.get_parameter(name).value  # noqa: E731
        self.enabled = bool(value('require_robot'))
        self.watch = RobotWatch(description, joint_tolerance=value('joint_tolerance'),
                                feed_tolerance=value('feed_tolerance'),
                                timeout=value('joint_states_timeout'), clock=clock)
        self.verdict = supervision.Verdict()
        self.journal: Journal | None = None  # one whenever require_robot is true
        self.journal_status = 'off (require_robot false)'
        self.journal_note = ''  # what became of the journal found at start (kept for reports)
        self._pending: dict[str, Any] | None = None  # a journal record waiting for the pose
        # (path message, handler) that came while one was pending
        self._deferred: tuple[Any, Callable[[Any], None]] | None = None
        self._written_version: int | None = None
        self._write_lock = threading.Lock()
        self._last_motion = -math.inf
        self._rewind_tried: int | None = None
        self._last_seen_feed: float | None = None  # the measured feed when last well
        if not self.enabled:
            return
        # Before any callback can start a motion: nothing moves until the robot is known.
        self._apply(supervision.Verdict('waiting for the robot description on '
                                        'robot_description', supervision.WARN))
        path = value('journal_path') or default_path(node.get_name())
        self.journal = Journal(path, description.fingerprint())
        self._read_journal()
        group = MutuallyExclusiveCallbackGroup()
        node.create_subscription(String, TOPIC, self._on_description, LATCHED_DESCRIPTION,
                                 callback_group=group)
        node.create_subscription(JointState, 'joint_states', self._on_joint_states, 10,
                                 callback_group=group)
        node.create_timer(CHECK_PERIOD, self._check, callback_group=group)

    # ---------------------------------------------------------------- journal

    def _journal(self) -> Journal:
        """Return the journal: there is one whenever a record can be pending."""
        assert self.journal is not None, 'no journal (require_robot is false)'
        return self.journal

    def _read_journal(self):
        if not self._journal().exists():
            self.journal_status = f'none yet ({self._journal().path})'
            return
        try:
            record = self._journal().read()
            if record.get('state') == IDLE or record.get('path') is None:
                self.journal_status = f'read: idle, nothing to restore ({self._journal().path})'
                return
            self._pending = record
            self._session.replay(record)  # refused now if it does not fit this planner
        except (JournalError, ValueError, KeyError, TypeError) as error:
            self._refuse(f'journal {self._journal().path} refused: {error}')
            return
        self.journal_status = (f'motion at feed {record["feed"]:.4f} m ({record["state"]}) '
                               'waiting for the robot to compare')
        self._node.get_logger().info(f'journal {self._journal().path}: {self.journal_status}')

    def defer_path(self, msg: Any, handler: Callable[[Any], None]) -> bool:
        """
        Keep a path that comes while a journal waits for the robot; True when kept.

        The journal's motion comes first (a latched path would otherwise start a new motion
        from the entry point with the body out); the last path kept is handed to `handler`
        once the journal is restored (joined to its motion) or refused.
        """
        if self._pending is None:
            return False
        self._deferred = (msg, handler)
        return True

    def _hand_deferred(self):
        deferred, self._deferred = self._deferred, None
        if deferred is not None:
            msg, handler = deferred
            handler(msg)

    def _refuse(self, reason):
        self._pending = None
        try:
            kept = self._journal().set_aside()
            reason += f'; kept as {kept}'
        except OSError as error:
            reason += f'; could not be set aside: {error}'
        self.journal_status = reason
        self.journal_note = reason
        self._node.get_logger().error(
            reason + '. Nothing is restored; nothing moves while the measured pose does not '
            "agree with the planner's (see the README: recovery after a crash)")

    def _try_restore(self):
        """
        With the robot known: take the journal over if the measured pose is on its motion.

        A robot whose planner died stops near the last command, which may be a step or two
        beyond the journal (written just after each command) or between two steps (the
        drives hold where their setpoint is). So the journal's motion is replayed to the
        measured feed, if that is within two steps of the journal's, and every joint of
        that arrangement must agree with the measured angles.
        """
        record = self._pending
        measured = self.watch.measured
        # Called only with a record pending and joint_states fresh (so a measured pose).
        assert record is not None and measured is not None
        config = self._session.config
        reach = 2.0 * config.feed_step + self.watch.feed_tolerance
        pose = None
        if abs(measured.feed - record['feed']) > reach:
            disagreement = (f'measured feed {measured.feed:.4f} m is more than two steps from '
                            f"the journal's {record['feed']:.4f} m")
        else:
            feed = min(max(measured.feed, 0.0), config.stroke)
            follower, path, arrangement = self._session.replay(record, feed=feed)
            disagreement = self.watch.disagreement(Pose(*self._session.replayed_pose(
                arrangement)))
            # Held where the robot is (not where the replay says, a few counts off), so that
            # the restart moves nothing; the next step starts from there.
            pose = self._session.held_pose(measured.pitch, measured.yaw, measured.feed)
        if disagreement:
            self._refuse(f'journal {self._journal().path} refused: it does not match the robot: '
                         + disagreement.replace("the planner's", "the journal's"))
            return
        self._pending = None
        success, message = self._session.restore(record, follower, path, arrangement, pose)
        self.journal_status = self.journal_note = message
        if success:
            self._node.get_logger().warning(
                f'{message}: nothing moves by itself; call ~/resume to go on along the path '
                'or ~/retract to bring the body home along the traversed path')
        else:
            self._node.get_logger().error(message)

    def _rewind(self):
        """
        Go on from where the robot is: a motion held by the interlock, the robot back behind.

        The planner commands until it notices the robot gone (joint_states_timeout), so the
        robot may stand a few steps back along the motion: between where it was last seen
        and the last command. If the motion, replayed to the measured feed, agrees with every
        measured joint, the planner holds the measured pose and goes on from there; otherwise
        the disagreement stands (someone moved the robot). Tried once per measured pose.
        (Bounded by what the robot reported, not by time: a loaded computer notices late.)
        """
        measured = self.watch.measured
        assert measured is not None  # called only with joint_states fresh
        key = round(measured.feed / self.watch.feed_tolerance)
        if key == self._rewind_tried:
            return False
        self._rewind_tried = key
        record, _ = self._session.journal_record()
        config = self._session.config
        # Drives that lose their bridge stop between the robot's last report and the last
        # command: never behind where the robot was last seen, never beyond the commands.
        tolerance = self.watch.feed_tolerance
        if record['path'] is None or self._last_seen_feed is None or not (
                self._last_seen_feed - tolerance <= measured.feed <= record['feed'] + tolerance):
            return False
        feed = min(max(measured.feed, 0.0), config.stroke)
        follower, path, arrangement = self._session.replay(record, feed=feed)
        if self.watch.disagreement(Pose(*self._session.replayed_pose(arrangement))):
            return False
        pose = self._session.held_pose(measured.pitch, measured.yaw, measured.feed)
        success, message = self._session.rewind(record, follower, path, arrangement, pose)
        if success:
            self._node.get_logger().warning(
                f'the robot is back {record["feed"] - feed:.4f} m behind the last command, '
                f'on the motion: {message}')
        return success

    def write_journal(self) -> None:
        """Write the journal when the session changed (before a command goes out, too)."""
        if self.journal is None or self._pending is not None:
            return
        if self.verdict.reason and self._session.state == IDLE:
            return  # an idle planner that cannot command has nothing a restart would need
        # The record first (the session's lock, re-entrant in the step thread), then the
        # file's lock: the other order could deadlock against a step emitting a command.
        record, version = self._session.journal_record()
        with self._write_lock:
            if self._written_version is not None and version <= self._written_version:
                return  # this or a newer state is on disk already
            try:
                self.journal.write(record)
            except OSError as error:
                self.journal_status = f'cannot be written: {error}'
                self._node.get_logger().error(
                    f'journal {self.journal.path}: {self.journal_status}',
                    throttle_duration_sec=5.0)
                return
            self._written_version = version
            self.journal_status = f'written ({self.journal.path})'

    # ---------------------------------------------------------------- the robot

    def _on_description(self, msg):
        before = self.watch.description_problem
        problem = self.watch.on_description(msg.data)
        if problem != before and not problem:
            self._node.get_logger().info("robot description matches the hardware_bridge's")
        self._check()  # a problem is logged there, once, as the reason nothing moves

    def _on_joint_states(self, msg):
        self.watch.on_joint_states(list(msg.name), list(msg.position))
        self._check()

    def _check(self):
        status = self._session.status()
        now = self._clock()
        if status.state in MOVING:
            self._last_motion = now
        at_rest = status.state not in MOVING and now - self._last_motion >= \
            supervision.SETTLE_TIME
        if self._pending is not None:
            if self.watch.description_problem != '' or not self.watch.fresh():
                self._apply(self.watch.verdict(None, check_pose=False))
                return
            self._try_restore()
            status = self._session.status()
        planned = Pose(status.pitch, status.yaw, status.feed)
        config = self._session.config
        allowance = self.watch.feed_tolerance + config.feed_step * max(
            supervision.FOLLOW_STEPS, supervision.FOLLOW_TIME / config.step_period)
        verdict = self.watch.verdict(planned, check_pose=at_rest, follow_allowance=allowance)
        if (at_rest and verdict.level == supervision.ERROR and status.held
                and self.watch.fresh() and self._rewind()):
            status = self._session.status()
            planned = Pose(status.pitch, status.yaw, status.feed)
            verdict = self.watch.verdict(planned, check_pose=at_rest,
                                         follow_allowance=allowance)
        self._apply(verdict)
        if self._pending is None:
            self._hand_deferred()
        self.write_journal()

    def _apply(self, verdict):
        previous = self.verdict
        if not verdict.reason:
            self._rewind_tried = None  # all well again: a later stop may rewind once more
        if not verdict.reason and self.watch.measured is not None:
            # Where the robot was last seen while all was well (not a robot seen since, in
            # a disagreement or between two silences: a rewind goes no farther back).
            self._last_seen_feed = self.watch.measured.feed
        self.verdict = verdict
        self._session.interlock(verdict.reason)
        if verdict.reason == previous.reason:
            return
        logger = self._node.get_logger()
        if not verdict.reason:
            logger.info('robot reports and agrees: commanding again' if previous.reason
                        else 'robot reports and agrees')
        elif verdict.reason.split(':')[0] == previous.reason.split(':')[0] and \
                verdict.level == previous.level:
            return  # the same condition with new figures (e.g. its age): logged once
        elif verdict.level == supervision.ERROR:
            logger.error(verdict.reason)
        else:
            logger.warning(verdict.reason)

    # ---------------------------------------------------------------- reports

    def report(self) -> tuple[str, dict[str, str]]:
        """(level, values) for the planner's diagnostics."""
        if not self.enabled:
            return supervision.OK, {'robot': 'not watched (require_robot false)',
                                    'journal': self.journal_status}
        verdict = self.verdict
        measured = self.watch.measured
        values = {
            'robot': verdict.reason or 'ok',
            'measured_pose': supervision.format_pose(measured) if measured else '',
            'journal': self.journal_status,
            'journal_at_start': self.journal_note,
        }
        return verdict.level, values
