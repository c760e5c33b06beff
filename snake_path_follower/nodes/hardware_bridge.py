"""
Hardware bridge: planner commands -> CiA 402 cable and feed drives over CANopen, and back.

A thin rclpy adapter around `hardware.drive_master.DriveMaster` (the CAN side has no ROS):
    subscribes  joint_commands (JointState joint_<i>_pitch/_yaw), feed_command (JointState feed)
    publishes   joint_states (JointState: measured joints from the encoders, feed from its drive,
                with velocities) every `joint_states_period` (50 ms), stamped when published
                (the encoder sample it carries is at most one encoder period older);
                diagnostics (DiagnosticArray): `hardware_bridge: bridge`, then one status per
                drive and encoder (ok / stale / fault), at once on every change and every
                `diagnostics_period`
                robot_description (std_msgs/String, latched): the robot description it runs
                with, as JSON (robot_description.RobotDescription.to_json)
    services    ~/enable (std_srvs/SetBool: success only once motion is possible, else what
                blocks it), ~/quick_stop (std_srvs/Trigger),
                ~/zero (std_srvs/Trigger: the current pose is the straight pose; refused
                unless every joint's encoders read a bending below `zero_tolerance`)
Diagnostics levels: OK following commands or idle without any; WARN not enabled, settling,
or a clamp of a command beyond the limits within the last second; ERROR any node fault or
bus fault (the events themselves are logged once by the CAN side, `hardware.drive_master`).
Closed loop on the joint encoders (`closed_loop`, off on the robot): see `hardware.joint_loop`;
its correction is reported in the bridge status (`closed_loop_max_correction_rad`, ...).
Parameters: the robot description `robot.*` (nodes/robot_parameters.py, the `/**:` section
of config/robot.yaml, shared with the planner and the simulated robot),
`hardware.bus_config.DEFAULTS` (one ROS parameter per entry, read-only) plus
`zero_tolerance`, `joint_states_period`, `diagnostics_period`; defaults in config/robot.yaml
(the robot: socketcan, can0, 1 Mbit/s). config/mock.yaml points the same bridge at the
simulated robot (`mock_robot`, a process of its own) on a udp_multicast bus: only the
configuration differs.
"""

import threading
import time

import can
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState
from snake_path_follower.hardware.bus_config import ConfigError
from snake_path_follower.hardware.can_trace import check_trace_file, open_traced_bus
from snake_path_follower.hardware.drive_master import DriveMaster, IDLE
from snake_path_follower.hardware.eds_check import check_config
from snake_path_follower.hardware.setpoints import (
    CommandError, parse_command, SetpointGenerator)
from snake_path_follower.nodes.bus_parameters import declare_bus_config
from snake_path_follower.nodes.robot_parameters import (
    LATCHED_DESCRIPTION, TOPIC as DESCRIPTION_TOPIC)
from snake_path_follower.nodes.spin import PARAMETER_ERRORS, run_node
from snake_path_follower.robot_description import DescriptionError
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

NODE_NAME = 'hardware_bridge'
# ~/zero: the largest bending (rad) the encoders may read for the pose to count as straight.
ZERO_TOLERANCE = 0.035
ENABLE_WAIT = 2.0  # s that ~/enable waits for motion to become possible


class _Log:
    """%-style logging calls of the CAN side, onto an rclpy logger."""

    def __init__(self, logger):
        self._logger = logger

    def _format(self, message, args):
        return message % args if args else message

    def info(self, message, *args):
        self._logger.info(self._format(message, args))

    def warning(self, message, *args):
        self._logger.warning(self._format(message, args))

    def error(self, message, *args):
        self._logger.error(self._format(message, args))

    def exception(self, message, *args):
        import traceback
        self._logger.error(self._format(message, args) + '\n' + traceback.format_exc())


class HardwareBridge(Node):
    """Bridges the planner's commands to the drives and the measured state back to ROS."""

    # The enable service waits (up to ENABLE_WAIT) for the drives: threads for the rest.
    EXECUTOR_THREADS = 4

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.config = declare_bus_config(self)  # with the robot description (config.robot)
        self.declare_parameter('zero_tolerance', ZERO_TOLERANCE, ParameterDescriptor(
            description='~/zero is refused unless every joint bending the encoders read is '
                        'below this (rad)', read_only=True,
            floating_point_range=[FloatingPointRange(from_value=1e-4, to_value=0.2)]))
        self._zero_tolerance = self.get_parameter('zero_tolerance').value
        self.declare_parameter('joint_states_period', 0.05, ParameterDescriptor(
            description='period of joint_states (s)', read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.001, to_value=10.0)]))
        self.declare_parameter('diagnostics_period', 0.5, ParameterDescriptor(
            description='period of diagnostics, besides every change (s)', read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.01, to_value=60.0)]))
        self._joint_names = self.config.joint_names
        self._rejected = 0
        self._last_rejection = ''
        self._lock = threading.Lock()
        self._diagnostics_lock = threading.Lock()
        self._last_levels = None

        check_config(self.config)  # the drives' EDS offer what the master needs, or no start
        self.generator = SetpointGenerator(self.config)
        # Optional CAN trace (hardware/can_trace.py): the master then runs on a traced bus.
        self.declare_parameter('can_trace_file', '', ParameterDescriptor(
            description='record every CAN frame into this file (.log candump, .asc, .blf); '
            "'' = no trace", read_only=True))
        trace = self.get_parameter('can_trace_file').value
        if trace:
            check_trace_file(trace, error=ConfigError)
        self._traced_bus = open_traced_bus(self.config, trace) if trace else None
        self.master = DriveMaster(self.config, self.generator, bus=self._traced_bus,
                                  logger=_Log(self.get_logger()))

        self._state_publisher = self.create_publisher(JointState, 'joint_states', 10)
        self._diagnostics_publisher = self.create_publisher(DiagnosticArray, 'diagnostics', 10)
        # What this bridge runs with, for the planner to compare before it commands anything.
        self._description_publisher = self.create_publisher(
            String, DESCRIPTION_TOPIC, LATCHED_DESCRIPTION)
        self._description_publisher.publish(String(data=self.config.robot.to_json()))
        commands = MutuallyExclusiveCallbackGroup()
        self.create_subscription(JointState, 'joint_commands', self._on_joint_command, 10,
                                 callback_group=commands)
        self.create_subscription(JointState, 'feed_command', self._on_feed_command, 10,
                                 callback_group=commands)
        services = ReentrantCallbackGroup()
        self.create_service(SetBool, '~/enable', self._on_enable, callback_group=services)
        self.create_service(Trigger, '~/quick_stop', self._on_quick_stop,
                            callback_group=services)
        self.create_service(Trigger, '~/zero', self._on_zero, callback_group=services)
        self._state_timer = self.create_timer(
            self.get_parameter('joint_states_period').value, self._publish_joint_states,
            callback_group=MutuallyExclusiveCallbackGroup())
        # Diagnostics go out from a thread of their own: every diagnostics_period, and at once
        # when the control thread reports a change (it only sets an event, never publishes).
        self._diagnostics_period = self.get_parameter('diagnostics_period').value
        self._diagnostics_due = threading.Event()
        self._diagnostics_stop = threading.Event()
        self._diagnostics_thread = threading.Thread(
            target=self._diagnostics_loop, name='bridge_diagnostics', daemon=True)

        self.master.start()
        self.master.add_health_callback(lambda _snapshot: self._diagnostics_due.set())
        self._diagnostics_thread.start()
        self._can_stopped = False
        self.context.on_shutdown(self._stop_can)  # also when the context goes first
        c = self.config
        self.get_logger().info(
            f'CAN {c.interface}:{c.channel} at {c.bitrate} bit/s, '
            f'{len(c.drives)} drives, {len(c.encoders)} encoders, SYNC every '
            f'{c.control_period * 1e3:.1f} ms')
        if c.auto_enable:
            self.master.enable(True)
            self.get_logger().info('auto_enable: enabling the drives')

    # --- commands ------------------------------------------------------------------------
    def _reject(self, topic, reason):
        with self._lock:
            self._rejected += 1
            self._last_rejection = f'{topic}: {reason}'
        self.get_logger().warning(f'rejected {topic} command (nothing moves): {reason}',
                                  throttle_duration_sec=1.0)

    @staticmethod
    def _stamp(msg):
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        return stamp if stamp > 0 else None

    def _on_joint_command(self, msg):
        try:
            position, velocity = parse_command(msg.name, msg.position, msg.velocity,
                                               self._joint_names)
        except CommandError as error:
            self._reject('joint_commands', str(error))
            return
        self.generator.command_joints(position, velocity, stamp=self._stamp(msg))

    def _on_feed_command(self, msg):
        try:
            position, velocity = parse_command(msg.name, msg.position, msg.velocity, ['feed'])
        except CommandError as error:
            self._reject('feed_command', str(error))
            return
        self.generator.command_feed(float(position[0]),
                                    None if velocity is None else float(velocity[0]),
                                    stamp=self._stamp(msg))

    # --- services ------------------------------------------------------------------------
    def _on_enable(self, request, response):
        """
        Answer success only when what was asked for holds, else say what is in the way.

        Enable: once motion is possible (every drive enabled, every node healthy, no bus
        fault); otherwise, after `ENABLE_WAIT`, what still blocks it. Disable: once no drive
        is OPERATION ENABLED.
        """
        self.master.enable(request.data)
        deadline = time.monotonic() + ENABLE_WAIT
        while time.monotonic() < deadline:
            snapshot = self.master.snapshot()
            if request.data and snapshot.motion_allowed:
                response.success = True
                response.message = 'drives enabled; motion possible'
                return response
            if not request.data and all(s != 'OPERATION ENABLED'
                                        for s in snapshot.drive_state):
                response.success = True
                response.message = 'drives disabled'
                return response
            time.sleep(0.01)
        response.success = False
        if request.data:
            response.message = ('enable requested, but motion is not possible: '
                                + self.master.motion_blockers())
        else:
            states = self.master.snapshot().drive_state
            response.message = ('timed out; still enabled: ' + ', '.join(
                d.name for d, s in zip(self.config.drives, states) if s == 'OPERATION ENABLED'))
        self.get_logger().warning(f'~/enable: {response.message}')
        return response

    def _on_quick_stop(self, request, response):
        self.master.quick_stop()
        response.success = True
        response.message = 'quick stop sent to every drive; enable to move again'
        return response

    def _on_zero(self, request, response):
        try:
            offsets = self.master.zero(tolerance=self._zero_tolerance)
        except RuntimeError as error:
            response.success = False
            response.message = str(error)
            self.get_logger().warning(f'zero refused: {error}')
            return response
        response.success = True
        response.message = ('zeroed at the current (straight) pose: cable_zero_offsets '
                            f'{[round(v) for v in offsets["cable_zero_offsets"]]}, '
                            'encoder_zero_offsets '
                            f'{[round(v) for v in offsets["encoder_zero_offsets"]]}')
        self.get_logger().info(response.message)
        return response

    # --- publishing ----------------------------------------------------------------------
    def _publish_joint_states(self):
        snapshot = self.master.snapshot()
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = self._joint_names + ['feed']
        msg.position = [float(v) for v in snapshot.joint_positions] + [snapshot.feed]
        msg.velocity = [float(v) for v in snapshot.joint_velocities] + [snapshot.feed_velocity]
        self._state_publisher.publish(msg)

    def _diagnostics_loop(self):
        while not self._diagnostics_stop.is_set():
            self._diagnostics_due.wait(self._diagnostics_period)
            self._diagnostics_due.clear()
            if self._diagnostics_stop.is_set() or not self.context.ok():
                return
            try:
                self._publish_diagnostics(self.master.snapshot())
            except Exception as error:  # noqa: B902 - e.g. the context went down meanwhile
                if self.context.ok():
                    self.get_logger().error(f'diagnostics not published: {error}')

    def _publish_diagnostics(self, snapshot):
        """Publish the bridge's status and one status per drive and encoder."""
        with self._diagnostics_lock:
            array = DiagnosticArray()
            array.header.stamp = self.get_clock().now().to_msg()
            array.status.append(self._bridge_status(snapshot))
            for node, state in zip(snapshot.nodes, snapshot.drive_state + [None] * len(
                    snapshot.nodes)):
                array.status.append(self._node_status(node, state))
            self._diagnostics_publisher.publish(array)

    def _bridge_status(self, snapshot):
        setpoints = snapshot.setpoints
        unhealthy = [n for n in snapshot.nodes if n.health != 'ok']
        with self._lock:
            rejected, last_rejection = self._rejected, self._last_rejection
        if unhealthy or snapshot.bus_faults or snapshot.settle_fault:
            level = DiagnosticStatus.ERROR
        elif not snapshot.motion_allowed or snapshot.hold_reason not in ('', IDLE) or \
                setpoints['clamped_recently']:
            level = DiagnosticStatus.WARN
        else:
            level = DiagnosticStatus.OK  # following commands, or idle without any
        message = snapshot.hold_reason or 'following commands'
        if setpoints['clamped_recently']:
            message += f'; clamped: {setpoints["last_warning"]}'
        loop = setpoints['closed_loop']
        if loop is not None and loop['at_bound']:
            # The loop cannot remove the error of these channels: say so, never silently.
            level = max(level, DiagnosticStatus.WARN)
            message += (f'; closed loop: {loop["at_bound"]} correction(s) at the bound '
                        f'{self.config.closed_loop_max_correction:g} rad')
        values = {
            'goal': snapshot.goal,
            'motion_allowed': str(snapshot.motion_allowed).lower(),
            'hold_reason': snapshot.hold_reason,
            'unhealthy_nodes': ', '.join(f'{n.name}: {n.message}' for n in unhealthy),
            'bus_faults': '; '.join(snapshot.bus_faults),
            'send_errors': str(snapshot.send_errors),
            'sync_send_errors': str(snapshot.sync_errors),
            'rpdo_send_errors': str(snapshot.rpdo_errors),
            'last_send_error': snapshot.last_send_error,
            'largest_receive_delay_ms': f'{snapshot.largest_receive_delay * 1e3:.1f}',
            'largest_heartbeat_gap_ms': f'{snapshot.largest_frame_gap * 1e3:.1f}',
            'sync_running': str(snapshot.sync_running).lower(),
            'late_control_cycles': str(snapshot.late_cycles),
            'rejected_commands': str(rejected),
            'last_rejection': last_rejection,
            'last_clamp': setpoints['last_clamp'],
            'command_period': f'{setpoints["command_period"]:.4f}',
        }
        for kind, count in setpoints['clamp_counts'].items():
            values[f'clamped_{kind}'] = str(count)
        values['closed_loop'] = str(loop is not None).lower()
        if loop is not None:
            values['closed_loop_max_correction_rad'] = f'{loop["max_correction"]:.5f}'
            values['closed_loop_max_error_rad'] = f'{loop["max_error"]:.5f}'
            values['closed_loop_corrections_at_bound'] = str(loop['at_bound'])
            values['closed_loop_limited_by_joint_limit'] = str(loop['limited'])
            values['closed_loop_updates'] = str(loop['updates'])
        return _status(f'{NODE_NAME}: bridge', level, message, 'hardware_bridge', values)

    def _node_status(self, node, state):
        level = (DiagnosticStatus.OK if node.health == 'ok' else DiagnosticStatus.ERROR)
        values = {'health': node.health, 'node_id': str(node.node_id)}
        if node.kind == 'drive':
            values['state'] = state or ''
            values['statusword'] = ('' if node.statusword is None
                                    else f'0x{node.statusword:04X}')
            values['position_counts'] = '' if node.position is None else str(node.position)
        else:
            values['pitch_counts'] = '' if node.pitch is None else str(node.pitch)
            values['yaw_counts'] = '' if node.yaw is None else str(node.yaw)
        values['emcy'] = f'0x{node.emcy_code:04X}'
        return _status(f'{NODE_NAME}: {node.kind} {node.name}', level, node.message,
                       f'canopen node {node.node_id}', values)

    def _stop_can(self):
        with self._lock:
            stopped, self._can_stopped = self._can_stopped, True
        if not stopped:
            self._diagnostics_stop.set()
            self._diagnostics_due.set()
            if self._diagnostics_thread.is_alive():
                self._diagnostics_thread.join(timeout=2.0)
            self.master.stop()
            if self._traced_bus is not None:
                self._traced_bus.shutdown()  # completes the trace file

    def destroy_node(self):
        """Disable the drives and stop the CAN side before the node goes."""
        self._stop_can()
        return super().destroy_node()


def _status(name, level, message, hardware_id, values):
    status = DiagnosticStatus()
    status.name = name
    status.level = level
    status.message = message
    status.hardware_id = hardware_id
    status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    return status


def main(args=None):
    return run_node(HardwareBridge, NODE_NAME, args, start_errors={
        (ConfigError, DescriptionError, *PARAMETER_ERRORS): 'invalid parameters',
        (OSError, can.CanError): 'cannot open the CAN bus',  # e.g. no can0, no SocketCAN
    })


if __name__ == '__main__':
    raise SystemExit(main())
