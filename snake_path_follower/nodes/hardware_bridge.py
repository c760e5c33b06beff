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
Managed (lifecycle) node, `ros2 lifecycle set /hardware_bridge <transition>`:
    configure   open the bus, configure every node by SDO (nothing cyclic sent)
    activate    NMT start, SYNC, control cycle; the drives are enabled by `auto_enable` at
                once, else by ~/enable
    deactivate  hold and disable every drive (SHUTDOWN at its target), SYNC and cycle stop
    cleanup     close the bus
    shutdown    from any state: drives disabled (SHUTDOWN, if the bus is open), bus closed
`autostart` (default true) runs configure and activate at start, as a plain node started.
Not active, commands are ignored and counted (`ignored_commands`), ~/enable, ~/quick_stop and
~/zero refused, joint_states not published; diagnostics go on (`lifecycle_state`, WARN).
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
The module is over 500 lines because it is one LifecycleNode class: its transitions, services,
subscriptions and diagnostics, each a thin call into the CAN side; they share the node's state
and lock.
"""

import threading
import time

import can
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from lifecycle_msgs.msg import Transition
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from snake_path_follower.hardware.bus_config import ConfigError
from snake_path_follower.hardware.can_trace import check_trace_file, open_traced_bus
from snake_path_follower.hardware.drive_master import DriveMaster, IDLE
from snake_path_follower.hardware.eds_check import check_config
from snake_path_follower.hardware.object_layout import OPERATION_ENABLED
from snake_path_follower.hardware.setpoints import (
    CommandError, parse_command, SetpointGenerator)
from snake_path_follower.nodes.bus_parameters import declare_bus_config
from snake_path_follower.nodes.conversions import FEED_JOINT, stamp_seconds
from snake_path_follower.nodes.robot_parameters import (
    LATCHED_DESCRIPTION, TOPIC as DESCRIPTION_TOPIC)
from snake_path_follower.nodes.spin import PARAMETER_ERRORS, run_node
from snake_path_follower.robot_description import DescriptionError
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

NODE_NAME = 'hardware_bridge'
UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED = 'unconfigured', 'inactive', 'active', 'finalized'
TRANSITION_LABELS = {value: name[len('TRANSITION_'):].lower() for name, value in
                     vars(Transition).items() if name.startswith('TRANSITION_')
                     and isinstance(value, int)}  # 3: 'activate'
TRANSITION_STATES = {'configure': 'configuring', 'activate': 'activating',
                     'deactivate': 'deactivating', 'cleanup': 'cleaningup',
                     'shutdown': 'shuttingdown'}  # lifecycle_msgs/State labels
# What the bridge status says in each lifecycle state but active.
STATE_MESSAGES = {
    UNCONFIGURED: 'unconfigured: CAN bus closed; configure, then activate',
    INACTIVE: 'inactive: nodes configured, nothing sent (no SYNC, no RPDO), drives disabled; '
              'activate to move',
    FINALIZED: 'finalized: drives disabled, CAN bus closed',
}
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


class HardwareBridge(LifecycleNode):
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

        self.declare_parameter('autostart', True, ParameterDescriptor(
            description='configure and activate at start (a launch-free `ros2 run`); false: '
                        'wait unconfigured for the lifecycle transitions', read_only=True))
        self._ignored = 0  # commands that came while not active
        self._state = UNCONFIGURED  # lifecycle state, as the transitions end
        self._transition_error = None

        check_config(self.config)  # the drives' EDS offer what the master needs, or no start
        self.generator = SetpointGenerator(self.config)
        # Optional CAN trace (hardware/can_trace.py): the master then runs on a traced bus,
        # opened at every configure (the file then holds the bus from that configure on).
        self.declare_parameter('can_trace_file', '', ParameterDescriptor(
            description='record every CAN frame into this file (.log candump, .asc, .blf); '
            "'' = no trace", read_only=True))
        trace = self.get_parameter('can_trace_file').value
        if trace:
            check_trace_file(trace, error=ConfigError)
        self.master = DriveMaster(
            self.config, self.generator, logger=_Log(self.get_logger()),
            bus_factory=(lambda: open_traced_bus(self.config, trace)) if trace else None)

        # joint_states: a lifecycle publisher, published only while active: only then do the
        # encoders and drives report (their TPDOs answer SYNC), so a message while inactive
        # would repeat an old pose as if measured now. diagnostics and robot_description are
        # plain publishers: the status (lifecycle state, node health) matters most while the
        # bridge is not active, and the robot description holds in every state.
        self._state_publisher = self.create_lifecycle_publisher(JointState, 'joint_states', 10)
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
        # when the control thread reports a change or a transition ends (they only set an
        # event, never publish), in every lifecycle state.
        self._diagnostics_period = self.get_parameter('diagnostics_period').value
        self._diagnostics_due = threading.Event()
        self._diagnostics_stop = threading.Event()
        self._diagnostics_thread = threading.Thread(
            target=self._diagnostics_loop, name='bridge_diagnostics', daemon=True)
        self.master.add_health_callback(lambda _snapshot: self._diagnostics_due.set())
        self._can_stopped = False
        self.context.on_shutdown(self._stop_can)  # also when the context goes first
        self._diagnostics_thread.start()
        # rclpy's change_state raises on a transition the current state does not have (and
        # then answers nothing); answer success false, as rclcpp does.
        self._service_change_state.callback = self._checked_change_state(
            self._service_change_state.callback)
        if self.get_parameter('autostart').value:
            # As `ros2 lifecycle set` would, one transition after the other; a failure ends
            # the start with its reason (run_node: exit 1), as a plain node's start did.
            for transition in (self.trigger_configure, self.trigger_activate):
                if transition() != TransitionCallbackReturn.SUCCESS:
                    error = self._transition_error or RuntimeError(
                        f'autostart: {transition.__name__} failed')
                    self._stop_can()
                    raise error

    # --- lifecycle -----------------------------------------------------------------------
    def _transition(self, name, action, goal):
        """
        Run a transition's `action`; log and report its end once, at INFO; return the code.

        A bus that cannot be opened or sent on is a FAILURE (the state stays); anything else
        an ERROR (on_error then disables the drives and closes the bus: unconfigured).
        """
        self._transition_error = None
        before = self._state
        # While it runs, the transition state ('configuring', ...): not active, so commands
        # are ignored and joint_states not published meanwhile.
        self._state = TRANSITION_STATES[name]
        try:
            detail = action(before)
        except (OSError, can.CanError) as error:
            self._transition_error = error
            self._state = before
            self.get_logger().error(f'{name} failed, still {before}: cannot open the CAN '
                                    f'bus: {error}' if name == 'configure' else
                                    f'{name} failed, still {before}: {error}')
            if name == 'configure':
                self.master.close()  # whatever was opened
            elif name == 'activate':
                self.master.deactivate()
            self._diagnostics_due.set()
            return TransitionCallbackReturn.FAILURE
        except Exception as error:  # noqa: B902 - reported; on_error takes it from here
            self._transition_error = error
            self._state = 'errorprocessing'
            self.get_logger().error(f'{name} failed: {error!r}')
            return TransitionCallbackReturn.ERROR
        self._state = goal
        self.get_logger().info(f'{name}: {detail}; now {goal}')
        self._diagnostics_due.set()
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state):
        """Open the bus and configure every node by SDO (nothing cyclic is sent)."""
        def configure(_before):
            self.master.configure()
            c = self.config
            configured = sum(n.configured for n in self.master.snapshot().nodes)
            return (f'CAN {c.interface}:{c.channel} at {c.bitrate} bit/s, {len(c.drives)} '
                    f'drives, {len(c.encoders)} encoders, SYNC every '
                    f'{c.control_period * 1e3:.1f} ms once active; {configured} of '
                    f'{len(c.drives) + len(c.encoders)} nodes configured by SDO')
        return self._transition('configure', configure, INACTIVE)

    def on_activate(self, state):
        """Start the nodes, the SYNC and the control cycle; enable the drives if auto_enable."""
        def activate(_before):
            if self.config.auto_enable:
                self.master.enable(True)  # the goal, before the first control cycle
            self.master.activate()
            super(HardwareBridge, self).on_activate(state)  # joint_states publisher on
            if self.config.auto_enable:
                return 'NMT start, SYNC and control cycle running; auto_enable: enabling ' \
                    'the drives'
            return 'NMT start, SYNC and control cycle running; drives disabled until ~/enable'
        return self._transition('activate', activate, ACTIVE)

    def on_deactivate(self, state):
        """Hold and disable every drive (SHUTDOWN); stop the SYNC and the control cycle."""
        def deactivate(_before):
            super(HardwareBridge, self).on_deactivate(state)
            self.master.deactivate()
            return 'drives disabled at their held targets, nothing sent'
        return self._transition('deactivate', deactivate, INACTIVE)

    def on_cleanup(self, state):
        """Close the bus."""
        def cleanup(_before):
            self.master.close()
            return 'CAN bus closed'
        return self._transition('cleanup', cleanup, UNCONFIGURED)

    def on_shutdown(self, state):
        """From any state: drives disabled (SHUTDOWN sent if the bus is open), bus closed."""
        def shutdown(was):
            if was == ACTIVE:
                super(HardwareBridge, self).on_deactivate(state)
            self.master.stop()  # logs 'shutdown: SHUTDOWN ... sent to ...' if configured
            return (f'from {was}: ' + ('drives disabled, CAN bus closed' if was != UNCONFIGURED
                                       else 'CAN bus closed, no drive was enabled'))
        return self._transition('shutdown', shutdown, FINALIZED)

    def on_error(self, state):
        """Disable the drives and close the bus after a failed transition: unconfigured."""
        try:
            super().on_deactivate(state)
            self.master.stop()
        except Exception as error:  # noqa: B902 - best effort; finalized then
            self.get_logger().error(f'error processing failed: {error!r}; finalized')
            self._state = FINALIZED
            return TransitionCallbackReturn.FAILURE
        self._state = UNCONFIGURED
        self.get_logger().info('error processing: drives disabled, CAN bus closed; now '
                               'unconfigured')
        self._diagnostics_due.set()
        return TransitionCallbackReturn.SUCCESS

    def _checked_change_state(self, change_state):
        def checked(request, response):
            try:
                return change_state(request, response)
            except Exception:  # noqa: B902 - rclpy's RCLError: no such transition
                response.success = False
                transition = request.transition.label or TRANSITION_LABELS.get(
                    request.transition.id, request.transition.id)
                self.get_logger().warning(f'transition {transition} refused: not possible '
                                          f'from {self._state}')
                return response
        return checked

    @property
    def lifecycle_state(self):
        """Return the lifecycle state the last transition ended in ('active', ...)."""
        return self._state

    # --- commands ------------------------------------------------------------------------
    def _reject(self, topic, reason):
        with self._lock:
            self._rejected += 1
            self._last_rejection = f'{topic}: {reason}'
        self.get_logger().warning(f'rejected {topic} command (nothing moves): {reason}',
                                  throttle_duration_sec=1.0)

    @staticmethod
    def _stamp(msg):
        stamp = stamp_seconds(msg.header.stamp)
        return stamp if stamp > 0 else None

    def _ignored_unless_active(self, topic):
        """Count and ignore a command that came while not active; True when ignored."""
        state = self._state
        if state == ACTIVE:
            return False
        with self._lock:
            self._ignored += 1
        self.get_logger().warning(f'ignored {topic} command (nothing moves): the bridge is '
                                  f'{state}, not active', throttle_duration_sec=1.0)
        return True

    def _on_joint_command(self, msg):
        if self._ignored_unless_active('joint_commands'):
            return
        try:
            position, velocity = parse_command(msg.name, msg.position, msg.velocity,
                                               self._joint_names)
        except CommandError as error:
            self._reject('joint_commands', str(error))
            return
        self.generator.command_joints(position, velocity, stamp=self._stamp(msg))

    def _on_feed_command(self, msg):
        if self._ignored_unless_active('feed_command'):
            return
        try:
            position, velocity = parse_command(msg.name, msg.position, msg.velocity, [FEED_JOINT])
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
        is OPERATION ENABLED. Refused unless active (inactive, every drive is disabled).
        """
        if self._refused_unless_active(response, 'enable' if request.data else 'disable'):
            return response
        self.master.enable(request.data)
        deadline = time.monotonic() + ENABLE_WAIT
        while time.monotonic() < deadline:
            snapshot = self.master.snapshot()
            if request.data and snapshot.motion_allowed:
                response.success = True
                response.message = 'drives enabled; motion possible'
                return response
            if not request.data and all(s != OPERATION_ENABLED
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
                d.name for d, s in zip(self.config.drives, states) if s == OPERATION_ENABLED))
        self.get_logger().warning(f'~/enable: {response.message}')
        return response

    def _refused_unless_active(self, response, what):
        """Fill `response` with the refusal of `what` unless active; True when refused."""
        state = self._state
        if state == ACTIVE:
            return False
        response.success = False
        response.message = (f'{what} refused: the bridge is {state}, not active (drives '
                            'disabled); activate it first')
        self.get_logger().warning(response.message)
        return True

    def _on_quick_stop(self, request, response):
        if self._refused_unless_active(response, 'quick stop'):
            return response
        self.master.quick_stop()
        response.success = True
        response.message = 'quick stop sent to every drive; enable to move again'
        return response

    def _on_zero(self, request, response):
        if self._refused_unless_active(response, 'zero'):
            return response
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
        if self._state != ACTIVE:
            return  # no fresh measurement (see the publisher); the lifecycle publisher is off
        snapshot = self.master.snapshot()
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = self._joint_names + [FEED_JOINT]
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
            lifecycle = self._state
            array.status.append(self._bridge_status(snapshot, lifecycle))
            if lifecycle in (UNCONFIGURED, FINALIZED):
                # The bus is closed: nothing is known of the nodes.
                self._diagnostics_publisher.publish(array)
                return
            for node, state in zip(snapshot.nodes, snapshot.drive_state + [None] * len(
                    snapshot.nodes)):
                array.status.append(self._node_status(node, state))
            self._diagnostics_publisher.publish(array)

    def _bridge_status(self, snapshot, lifecycle=ACTIVE):
        setpoints = snapshot.setpoints
        unhealthy = [n for n in snapshot.nodes if n.health != 'ok'] \
            if lifecycle in (INACTIVE, ACTIVE) else []
        with self._lock:
            rejected, last_rejection = self._rejected, self._last_rejection
            ignored = self._ignored
        if lifecycle != ACTIVE:
            level = DiagnosticStatus.ERROR if unhealthy else DiagnosticStatus.WARN
        elif unhealthy or snapshot.bus_faults or snapshot.settle_fault:
            level = DiagnosticStatus.ERROR
        elif not snapshot.motion_allowed or snapshot.hold_reason not in ('', IDLE) or \
                setpoints.clamped_recently:
            level = DiagnosticStatus.WARN
        else:
            level = DiagnosticStatus.OK  # following commands, or idle without any
        message = (STATE_MESSAGES.get(lifecycle, f'{lifecycle}: transition running')
                   if lifecycle != ACTIVE else snapshot.hold_reason or 'following commands')
        if unhealthy and lifecycle == INACTIVE:
            message += '; ' + ', '.join(f'{n.name} {n.health}' for n in unhealthy[:4])
        if setpoints.clamped_recently:
            message += f'; clamped: {setpoints.last_warning}'
        loop = setpoints.closed_loop
        if loop is not None and loop.at_bound:
            # The loop cannot remove the error of these channels: say so, never silently.
            level = max(level, DiagnosticStatus.WARN)
            message += (f'; closed loop: {loop.at_bound} correction(s) at the bound '
                        f'{self.config.closed_loop_max_correction:g} rad')
        values = {
            'lifecycle_state': lifecycle,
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
            'ignored_commands': str(ignored),  # came while not active
            'last_rejection': last_rejection,
            'last_clamp': setpoints.last_clamp,
            'command_period': f'{setpoints.command_period:.4f}',
        }
        for kind, count in setpoints.clamp_counts.items():
            values[f'clamped_{kind}'] = str(count)
        values['closed_loop'] = str(loop is not None).lower()
        if loop is not None:
            values['closed_loop_max_correction_rad'] = f'{loop.max_correction:.5f}'
            values['closed_loop_max_error_rad'] = f'{loop.max_error:.5f}'
            values['closed_loop_corrections_at_bound'] = str(loop.at_bound)
            values['closed_loop_limited_by_joint_limit'] = str(loop.limited)
            values['closed_loop_updates'] = str(loop.updates)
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
            self.master.stop()  # drives disabled in any state; closes a trace file too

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
