"""
Planner node: follows nav_msgs/Path input with the joint-limited follow-the-leader method.

A thin adapter between ROS and `PlannerSession` (planner_session.py, no ROS), which owns the
core library's PathFollower and the state machine.

Subscribes:
    path              nav_msgs/Path in `frame_id` (latched publishers accepted)
    robot_description std_msgs/String (latched), joint_states sensor_msgs/JointState: the
                      robot as the bridge knows it (nodes/planner_robot.py); nothing is
                      commanded until it matches and agrees (`require_robot`)
    path              nav_msgs/Path in `frame_id`, from latched (transient local) and volatile
                      publishers alike: two subscriptions, a message delivered on both counts
                      once
Publishes, one of each per step while a motion is on (following, paused: hold, retracting):
    joint_commands    sensor_msgs/JointState joint_<i>_pitch, joint_<i>_yaw (rad, rad/s)
    feed_command      sensor_msgs/JointState `feed` (m, m/s)
and
    diagnostics       diagnostic_msgs/DiagnosticArray, status `<node name>: planner`, message =
                      state (idle / following / paused / done / retracting / blocked /
                      error); blocked: ERROR with where and why (blocked_*); on every
                      change, every 0.1 s at most while moving, every 1 s otherwise
    ~/markers         visualization_msgs/MarkerArray: path, body, joints, and the preview's
                      forecast (followable part green, first blocked point red)
Services (std_srvs/Trigger): ~/pause, ~/resume, ~/retract, ~/reset.
Parameters: the robot description `robot.*` (read-only; nodes/robot_parameters.py) and the
planner's own, see config/robot.yaml; invalid values are refused with the reason.

Threads: the callbacks (step timer, path and robot subscriptions, services, reports) are all
short and run one at a time in a single-threaded executor. The work on a path (joining,
resampling, the dry run of the whole of it) runs in the path thread (path_intake.py), so it
never delays a step and a newer path supersedes a waiting one. A path that starts a motion
gets its first step computed and published by the path thread at once, so the first command
follows the path by about one step's compute time.
"""

import functools
import math
import time
import traceback
from typing import Any

from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from nav_msgs.msg import Path
import numpy as np
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.node import Node
from sensor_msgs.msg import JointState
from snake_path_follower.nodes.conversions import (
    DuplicateDeliveries, FEED_JOINT, interleave, joint_names, joint_state, path_key,
    PathMessageError, serialized_path_points)
from snake_path_follower.nodes.planner_robot import RobotLink
from snake_path_follower.nodes.qos import LATCHED_PATH, VOLATILE_PATH
from snake_path_follower.nodes.robot_parameters import declare_robot_description
from snake_path_follower.nodes.spin import PARAMETER_ERRORS, run_node
from snake_path_follower.planning.path_intake import PathIntake
from snake_path_follower.planning.planner_session import (
    BLOCKED, ConfigError, ERROR, PlannerConfig, PlannerSession, Stats)
from snake_path_follower.planning.supervision import ERROR as ROBOT_ERROR, WARN as ROBOT_WARN
from snake_path_follower.robot_description import DescriptionError, PLANNING_ENTRIES
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

DEFAULTS = PlannerConfig()
REPORT_PERIOD = 1.0  # s: diagnostics while nothing moves
STEP_REPORT_PERIOD = 0.1  # s: diagnostics while moving at most this often (and on changes)
MARKER_PERIOD = 0.1  # s: markers at most this often
LOG_THROTTLE = 1.0  # s: path accepted/rejected log lines at most this often


def _range(low, high):
    return [FloatingPointRange(from_value=float(low), to_value=float(high))]


PARAMETERS = {
    # name: (default, descriptor)
    'iteration_tolerance': (DEFAULTS.iteration_tolerance, ParameterDescriptor(
        description='the limit is met when every angle is within joint_limit and the '
                    'repositioned joints sit at joint_limit - tolerance (rad)',
        floating_point_range=_range(1e-9, 0.1))),
    'max_iterations': (DEFAULTS.max_iterations, ParameterDescriptor(
        description='bound on the repositioning passes of one step (then reported as not '
                    'converged, commands still within the limits)',
        integer_range=[IntegerRange(from_value=1, to_value=100000, step=1)])),
    'interpolation': (DEFAULTS.interpolation, ParameterDescriptor(
        description='how a joint point is placed between target points',
        additional_constraints='triangle or proportional')),
    'use_joint_limits': (DEFAULTS.use_joint_limits, ParameterDescriptor(
        description='run the joint-limit repositioning (off: the unlimited method; the '
                    'published commands are still clamped into the limit)')),
    'sampling_interval': (DEFAULTS.sampling_interval, ParameterDescriptor(
        description='equal-chord spacing of the target points (m)',
        floating_point_range=_range(1e-5, 1.0),
        additional_constraints='at most half the shortest link')),
    'feed_step': (DEFAULTS.feed_step, ParameterDescriptor(
        description='feed advance per step (m); feed speed = feed_step / step_period',
        floating_point_range=_range(1e-5, 1.0),
        additional_constraints='at most half the shortest link')),
    'step_period': (DEFAULTS.step_period, ParameterDescriptor(
        description='time between two commands (s)',
        floating_point_range=_range(1e-3, 10.0))),
    'frame_id': (DEFAULTS.frame_id, ParameterDescriptor(
        description='frame of the paths and markers: feed axis +x, entry point at the origin',
        additional_constraints='non-empty, no spaces')),
    'path_tolerance': (DEFAULTS.path_tolerance, ParameterDescriptor(
        description='largest distance (m) from the tip to a new path for it to be joined',
        floating_point_range=_range(1e-6, 1.0))),
    'infeasible_path': (DEFAULTS.infeasible_path, ParameterDescriptor(
        description='what a path gets that the preview finds cannot be followed to its end: '
                    'follow (up to the last safe step, then blocked) or reject (up front)',
        additional_constraints='follow or reject')),
    'max_path_poses': (DEFAULTS.max_path_poses, ParameterDescriptor(
        description='largest number of poses a path may have; a larger one is rejected '
                    'with the reason before it is read',
        integer_range=[IntegerRange(from_value=2, to_value=100_000_000, step=1)])),
    'max_joint_speed': (DEFAULTS.max_joint_speed, ParameterDescriptor(
        description='largest speed of any joint angle (rad/s): no two consecutive commands '
                    'differ by more than this x step_period; a step that would is not '
                    'commanded (blocked)',
        floating_point_range=_range(1e-6, 100.0))),
    'max_body_point_speed': (DEFAULTS.max_body_point_speed, ParameterDescriptor(
        description='largest speed of any body point (m/s), as max_joint_speed',
        floating_point_range=_range(1e-6, 100.0))),
    'max_tip_deviation': (DEFAULTS.max_tip_deviation, ParameterDescriptor(
        description='corridor: largest distance of the tip from the path (m); a step beyond '
                    'it is not commanded (blocked)',
        floating_point_range=_range(1e-6, 10.0),
        additional_constraints='not while the body is out')),
    'max_body_deviation': (DEFAULTS.max_body_deviation, ParameterDescriptor(
        description='corridor: largest distance of any body point from the path (m)',
        floating_point_range=_range(1e-6, 10.0),
        additional_constraints='not while the body is out')),
}


class Planner(Node):
    """Turns nav_msgs/Path input into joint and feed commands within the joint limits."""

    EXECUTOR_THREADS = 1  # every callback is short (see the module's docstring)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('planner', **kwargs)
        # The robot: the same `robot.*` parameters, by the same rules, as the bridge's.
        self._description = declare_robot_description(self)
        for name, (default, descriptor) in PARAMETERS.items():
            self.declare_parameter(name, default, descriptor)
        # Raises ConfigError (caught in main) when the values given at start cannot be used.
        self._session = PlannerSession(self._config_from_parameters())
        self._session.warm_up()
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._intake = PathIntake(self._take_path, self._on_path_error,
                                  name=f'{self.get_name()}_paths')

        self._joint_publisher = self.create_publisher(JointState, 'joint_commands', 10)
        self._feed_publisher = self.create_publisher(JointState, 'feed_command', 10)
        self._diagnostics_publisher = self.create_publisher(
            DiagnosticArray, 'diagnostics', 10)
        self._marker_publisher = self.create_publisher(MarkerArray, '~/markers', 10)
        # Latched and volatile publishers alike (qos.py); the second delivery is dropped.
        self._deliveries = DuplicateDeliveries()
        for source, qos in (('latched', LATCHED_PATH), ('volatile', VOLATILE_PATH)):
            self.create_subscription(Path, 'path', functools.partial(self._on_path, source),
                                     qos, raw=True)
        for name, handler in (('~/pause', self._session.pause),
                              ('~/resume', self._session.resume),
                              ('~/retract', self._session.retract),
                              ('~/reset', self._session.reset)):
            self.create_service(Trigger, name, functools.partial(self._on_trigger, handler))
        self._step_timer = self.create_timer(self._session.config.step_period, self._on_step)
        self.create_timer(REPORT_PERIOD, self._publish_diagnostics)
        self.create_timer(MARKER_PERIOD, self._publish_markers)
        # Last of __init__'s subscriptions: the interlock is on before anything can move.
        self._robot = RobotLink(self, self._session, self._description)
        self._marker_version: int | None = None
        # The path's points and their marker points.
        self._marker_path: tuple[np.ndarray | None, list[Point]] = (None, [])
        self._diagnostics_sent = -math.inf
        # (the session's Stats, its blocks) logged; the same for its failed steps.
        self._blocks_logged: tuple[Stats | None, int] = (None, 0)
        self._errors_logged: tuple[Stats | None, int] = (None, 0)
        self.first_command_latency = math.nan
        self._status_name = f'{self.get_name()}: planner'
        config = self._session.config
        self.get_logger().info(
            f'{len(config.link_lengths)} sections, {config.total_length:.3f} m, joint limits '
            f'{_degrees(config.joint_limits)} deg, step {config.feed_step * 1e3:.2f} mm '
            f'every {config.step_period:.3f} s, paths in {config.frame_id!r}')

    @property
    def session(self) -> PlannerSession:
        return self._session

    # ---------------------------------------------------------------- parameters

    def _config_from_parameters(self):
        values = {name: self.get_parameter(name).value for name in PARAMETERS}
        values.update({name: getattr(self._description, name) for name in PLANNING_ENTRIES})
        return DEFAULTS.updated(values).check()

    def _on_set_parameters(self, parameters):
        values = {p.name: p.value for p in parameters if p.name in PARAMETERS}
        if not values:
            return SetParametersResult(successful=True)
        old = self._session.config
        try:
            candidate = old.updated(values)
        except (ConfigError, TypeError, ValueError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        reason = self._session.reconfigure(candidate)
        if reason:
            self.get_logger().warning(f'parameters refused: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        if candidate.step_period != old.step_period:
            self._step_timer.timer_period_ns = int(round(candidate.step_period * 1e9))
        self.get_logger().info(
            'parameters set: ' + ', '.join(f'{k}={v}' for k, v in values.items()))
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------- paths and steps

    def _on_path(self, source, data):
        if self._robot.defer_path((source, data), lambda args: self._on_path(*args)):
            return  # a journal is being compared with the robot: the path waits for it
        # Serialized (raw): the positions are read from the bytes (conversions.py), not
        # through a Python object per pose. The rest of the work is the path thread's.
        if self._deliveries.is_duplicate(path_key(data), source):
            return
        received = time.perf_counter()
        config = self._session.config
        try:
            points = serialized_path_points(data, config.frame_id, config.max_path_poses)
        except PathMessageError as error:
            self._report_path(self._session.reject(str(error)), 0)
            return
        if self._intake.offer((points, received)):
            self._session.supersede()
            self.get_logger().info('a path waiting to be taken up was superseded by a newer '
                                   'one', throttle_duration_sec=LOG_THROTTLE)

    def _take_path(self, item):
        """In the path thread: join, preview and hand over one path (the newest)."""
        points, received = item

        def emit_first(command):
            # A motion's first step: at once, and the step period restarts from now.
            self._step_timer.reset()
            self._publish_command(command)
            self.first_command_latency = time.perf_counter() - received

        try:
            result = self._session.submit_path(points, emit=emit_first,
                                               newer_waiting=self._intake.newer_waiting)
        except Exception as error:  # noqa: B902 - a bad path must never stop the node
            # Not the path's fault (submit_path says why a path is refused): a bug, so the
            # traceback goes to the log (throttled, as paths may come at 10 Hz); diagnostics
            # keep the one-line reason.
            self.get_logger().error(f'path not usable, unexpected failure:\n{_traceback(error)}',
                                    throttle_duration_sec=LOG_THROTTLE)
            result = self._session.reject(f'path not usable: {type(error).__name__}: {error}')
        self._robot.write_journal()
        self._report_path(result, len(points))

    def _on_path_error(self, error):
        self.get_logger().error(f'path thread: {type(error).__name__}: {error}\n'
                                f'{_traceback(error)}')

    def _report_path(self, result, poses):
        if result.accepted:
            status = self._session.status()
            # Throttled: online planners re-send paths often; diagnostics count every one.
            self.get_logger().info(
                f'path of {poses} poses accepted ({status.path_length:.3f} m '
                f'to follow), {status.state}', throttle_duration_sec=LOG_THROTTLE)
        elif result.superseded:
            self.get_logger().info(f'path of {poses} poses superseded by a newer one while '
                                   'it was checked', throttle_duration_sec=LOG_THROTTLE)
        else:
            self.get_logger().warning(f'path rejected: {result.reason}',
                                      throttle_duration_sec=LOG_THROTTLE)
        self._log_stops()
        self._publish_diagnostics()

    def destroy_node(self) -> None:
        self._intake.stop()
        return super().destroy_node()

    def _on_step(self):
        state = self._session.state
        command = self._session.step(emit=self._publish_command)
        if self._session.state != state:
            self._log_stops()
        self._robot.write_journal()  # after the command: off its way, the step still known
        if command is not None and (
                self._session.state != state
                or time.monotonic() - self._diagnostics_sent >= STEP_REPORT_PERIOD):
            self._publish_diagnostics()

    def _log_stops(self):
        """Log each stop at a step that was not safe to take, and each failed step, once."""
        stats = self._session.stats
        # Counted per Stats: a reset starts new ones, whose first block is logged again.
        logged_stats, logged = self._blocks_logged
        if stats.blocks and (stats is not logged_stats or stats.blocks > logged):
            self._blocks_logged = (stats, stats.blocks)
            block = stats.block
            if block is not None:
                self.get_logger().error(block.message)
        logged_stats, logged = self._errors_logged
        if stats.errors and (stats is not logged_stats or stats.errors > logged):
            self._errors_logged = (stats, stats.errors)
            self.get_logger().error(f'{stats.error}\n{stats.error_traceback}')

    def _publish_command(self, command):
        stamp = self.get_clock().now().to_msg()
        self._joint_publisher.publish(joint_state(
            _names(len(command.pitch)), interleave(command.pitch, command.yaw),
            interleave(command.pitch_velocity, command.yaw_velocity), stamp))
        self._feed_publisher.publish(joint_state(
            [FEED_JOINT], [command.feed], [command.feed_velocity], stamp))

    # ---------------------------------------------------------------- services

    def _on_trigger(self, handler, request, response):
        response.success, response.message = handler()
        if response.success:
            self.get_logger().info(response.message)
        else:
            self.get_logger().warning(response.message)
        self._publish_diagnostics()
        return response

    # ---------------------------------------------------------------- reports

    def _publish_diagnostics(self):
        status = self._session.status()
        stats = status.stats
        rejected_last = stats.last_rejected_at > stats.last_accepted_at
        level = DiagnosticStatus.OK
        robot_level, robot_values = self._robot.report()
        if status.state in (ERROR, BLOCKED) or robot_level == ROBOT_ERROR:
            level = DiagnosticStatus.ERROR
        elif (rejected_last or not stats.converged or stats.clamped_steps
              or robot_level == ROBOT_WARN):
            level = DiagnosticStatus.WARN
        values = {
            'state': status.state,
            'paused_from': status.resume_state,
            'stop_reason': status.stop_reason,
            'progress': f'{status.progress:.4f}',
            'tip_arc_length_m': f'{status.tip_arc_length:.6f}',
            'path_length_m': f'{status.path_length:.6f}',
            'feed_m': f'{status.feed:.6f}',
            'feed_stroke_m': f'{status.stroke:.6f}',
            'tip_deviation_m': f'{stats.tip_deviation:.6g}',
            'body_deviation_m': f'{stats.body_deviation:.6g}',
            'max_tip_deviation_m': f'{stats.max_tip_deviation:.6g}',
            'max_body_deviation_m': f'{stats.max_body_deviation:.6g}',
            'iterations': str(stats.iterations),
            'total_iterations': str(stats.total_iterations),
            'converged': str(stats.converged).lower(),
            'unconverged_steps': str(stats.unconverged_steps),
            'compute_time_ms': f'{stats.compute_time * 1e3:.4f}',
            'max_compute_time_ms': f'{stats.max_compute_time * 1e3:.4f}',
            'mean_compute_time_ms': f'{stats.total_compute_time / max(stats.steps, 1) * 1e3:.4f}',
            'first_command_latency_ms': f'{self.first_command_latency * 1e3:.4f}',
            'steps': str(stats.steps),
            'commands': str(stats.commands),
            'max_bending_rad': f'{stats.max_bending:.6f}',
            'clamped_steps': str(stats.clamped_steps),
            'max_joint_change_rad': f'{stats.max_joint_change:.6g}',
            'paths_accepted': str(stats.paths_accepted),
            'paths_rejected': str(stats.paths_rejected),
            'paths_superseded': str(stats.paths_superseded),
            'last_rejected_path': stats.last_rejected,
            'error': stats.error,
            **robot_values,
            'blocks': str(stats.blocks),
        }
        forecast = status.forecast
        if forecast is not None:
            values.update({
                'forecast': forecast.describe(),
                'forecast_followable': str(forecast.followable).lower(),
                'forecast_followable_to_m': f'{forecast.followable_to:.6f}',
                'forecast_tip_deviation_max_m': f'{forecast.tip_deviation_max:.6g}',
                'forecast_body_deviation_max_m': f'{forecast.body_deviation_max:.6g}',
                'forecast_stop_reason': forecast.stop_reason,
                'forecast_blocked_at_m': f'{forecast.blocked_at:.6f}',
            })
        block = stats.block
        if block is not None:
            values.update({
                'blocked_reason': block.message,
                'blocked_bound': block.violation.bound,
                'blocked_arc_length_m': f'{block.arc_length:.6f}',
                'blocked_joint': str(block.violation.joint or block.needed_joint),
                'blocked_value': f'{block.violation.value:.6g}',
                'blocked_limit': f'{block.violation.limit:.6g}',
                'blocked_needed_bend_rad': f'{block.needed_bend:.6f}',
                'blocked_needed_bend_joint': str(block.needed_joint),
            })
        self._diagnostics_sent = time.monotonic()
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status.append(DiagnosticStatus(
            level=level, name=self._status_name, message=status.state,
            hardware_id=self.get_name(),  # the planner is software: no device, its node
            values=[KeyValue(key=k, value=v) for k, v in values.items()]))
        self._diagnostics_publisher.publish(msg)

    def _path_marker_points(self, points):
        """Return the path's marker points, converted once per path (it may have 100 000)."""
        if self._marker_path[0] is not points:
            self._marker_path = (points, _points(points))
        return self._marker_path[1]

    def _publish_markers(self):
        status = self._session.status()
        if status.version == self._marker_version:
            return
        self._marker_version = status.version
        header_stamp = self.get_clock().now().to_msg()
        frame = self._session.config.frame_id
        markers = MarkerArray()
        followable, blocked = _forecast_points(status)
        specs = (
            ('path', Marker.LINE_STRIP, status.path_points, 0.003, (0.2, 0.6, 1.0, 0.8)),
            ('body', Marker.LINE_STRIP, status.body_points, 0.012, (1.0, 0.55, 0.1, 1.0)),
            ('joints', Marker.SPHERE_LIST, status.body_points, 0.025, (0.9, 0.1, 0.1, 1.0)),
            # The preview: the part that can be followed (green), the first blocked point (red).
            ('forecast_followable', Marker.LINE_STRIP, followable, 0.006, (0.1, 0.8, 0.2, 0.9)),
            ('forecast_blocked', Marker.SPHERE_LIST, blocked, 0.03, (1.0, 0.0, 0.0, 1.0)),
        )
        for marker_id, (ns, kind, points, width, rgba) in enumerate(specs):
            marker = Marker()
            marker.header.frame_id = frame
            marker.header.stamp = header_stamp
            marker.ns, marker.id, marker.type = ns, marker_id, kind
            marker.action = Marker.ADD if len(points) else Marker.DELETE
            marker.pose.orientation.w = 1.0
            marker.scale.x = marker.scale.y = marker.scale.z = width
            marker.color.r, marker.color.g, marker.color.b, marker.color.a = rgba
            marker.lifetime = Duration()
            marker.points = self._path_marker_points(points) if ns == 'path' else _points(
                points)
            markers.markers.append(marker)
        self._marker_publisher.publish(markers)


def _degrees(limits):
    """Joint limits for the log: one figure when all are alike."""
    values = sorted({round(math.degrees(v), 2) for v in limits})
    return f'{values[0]:.2f}' if len(values) == 1 else '[' + ', '.join(
        f'{math.degrees(v):.2f}' for v in limits) + ']'


def _traceback(error):
    """Return the traceback of an exception caught elsewhere, as the interpreter prints it."""
    return ''.join(traceback.format_exception(type(error), error, error.__traceback__))


def _forecast_points(status):
    """Return (the followable part of the path, [the first blocked point]) of the forecast."""
    forecast, path = status.forecast, status.path_points
    if forecast is None or len(path) < 2:
        return path[:0], path[:0]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    followable = path[arc <= forecast.followable_to + 1e-9]
    blocked = (np.asarray([forecast.blocked_point]) if forecast.blocked_point is not None
               else path[:0])
    return followable, blocked


def _points(points):
    return [Point(x=x, y=y, z=z) for x, y, z in np.asarray(points, dtype=float).tolist()]


@functools.lru_cache(maxsize=8)
def _names(n_sections):
    return tuple(joint_names(n_sections))


def main(args: list[str] | None = None) -> int:
    return run_node(Planner, 'planner', args, start_errors={
        (ConfigError, DescriptionError, *PARAMETER_ERRORS): 'invalid parameters'})


if __name__ == '__main__':
    raise SystemExit(main())
