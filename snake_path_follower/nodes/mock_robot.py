"""
Simulated robot: the snake's CAN drives and encoder modules, in a process of their own.

A thin rclpy adapter around `hardware.mock_robot.MockRobot` (no ROS there). It opens the bus
the configuration names (`udp_multicast` in config/mock.yaml, so the bridge in another process
talks to it exactly as it talks to the robot on can0) and simulates the 19 CiA 402 drives and 6
encoder modules behind it; its physics (drive lag, speed, cable elasticity) come from the
`mock_*` parameters.
    parameters  the robot description (`robot.*`, the `/**:` section of config/robot.yaml)
                and the bridge's CAN parameters (`hardware.bus_config.DEFAULTS`, read from
                the same YAML) plus mock_lag, mock_speed_factor, mock_cable_elasticity
    subscribes  ~/inject (std_msgs/String): fault injection from outside the process, one
                command per message: `stop_heartbeat <node id>`, `silence_encoder <node id>`,
                `inject_fault <node id> [EMCY code]`, `restore [<node id>]` (no id: all)
    publishes   diagnostics: `mock_robot: robot`, the faults injected now, the SYNCs seen and
                the simulated drives' states (on every change and every 2 s)
"""

import threading

import can
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.bus_config import ConfigError
from snake_path_follower.hardware.can_bus import device_filters, open_bus
from snake_path_follower.hardware.mock_robot import MockRobot
from snake_path_follower.nodes.bus_parameters import declare_bus_config
from snake_path_follower.nodes.spin import PARAMETER_ERRORS, run_node
from snake_path_follower.robot_description import DescriptionError
from std_msgs.msg import String

NODE_NAME = 'mock_robot'
DIAGNOSTICS_PERIOD = 2.0


# command -> (fewest, most arguments, the kind of device its node id must name)
INJECTIONS = {'stop_heartbeat': (1, 1, 'node'), 'silence_encoder': (1, 1, 'encoder'),
              'inject_fault': (1, 2, 'drive'), 'jam': (1, 1, 'drive'), 'reboot': (1, 1, 'node'),
              'restore': (0, 1, 'node')}


def parse_injection(text, node_ids):
    """
    Parse one fault command; return (method name, arguments) or raise ValueError with why.

    node_ids: {'drive': ids, 'encoder': ids} of the robot (a command for an id it lacks, or
    for a device of the wrong kind, is refused).
    """
    words = text.split()
    if not words or words[0] not in INJECTIONS:
        raise ValueError(f'unknown command {text!r}; expected one of: ' + ', '.join(INJECTIONS))
    low, high, kind = INJECTIONS[words[0]]
    if not low <= len(words) - 1 <= high:
        raise ValueError(f'{words[0]} takes {low} to {high} argument(s), got {len(words) - 1}')
    try:
        arguments = [int(word, 0) for word in words[1:]]
    except ValueError:
        raise ValueError(f'arguments must be integers (node id, EMCY code): {text!r}') from None
    allowed = set().union(*node_ids.values()) if kind == 'node' else set(node_ids[kind])
    if arguments and arguments[0] not in allowed:
        raise ValueError(f'no {"node" if kind == "node" else kind} {arguments[0]} on this '
                         f'robot ({kind} ids: {sorted(allowed)})')
    if len(arguments) == 2 and not 0 < arguments[1] <= 0xFFFF:
        raise ValueError(f'EMCY code must be 0x0001..0xFFFF, got {words[2]}')
    return words[0], arguments


class MockRobotNode(Node):
    """The simulated drives and encoders on the configured CAN bus, faults by topic."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.config = declare_bus_config(self, simulated=True)
        c = self.config
        self._node_ids = {'drive': set(c.cable_node_ids) | {c.feed_node_id},
                          'encoder': set(c.encoder_node_ids)}
        self._lock = threading.Lock()
        self._faults = {}  # node id -> what was injected
        self._last_rejection = ''
        bus = open_bus(c.interface, c.channel, c.bitrate, c.udp_port)
        bus.set_filters(device_filters(c))
        self.robot = MockRobot(c, bus=bus)
        self.robot.start()
        self._diagnostics = self.create_publisher(DiagnosticArray, 'diagnostics', 10)
        self.create_subscription(String, '~/inject', self._on_inject, 10)
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics)
        self._stopped = False
        self.context.on_shutdown(self._stop_robot)
        self.get_logger().info(
            f'simulating {len(c.drives)} drives and {len(c.encoders)} encoder modules on '
            f'{c.interface}:{c.channel}' + (f' port {c.udp_port}' if c.interface ==
                                            'udp_multicast' else '')
            + f' (lag {c.mock_lag * 1e3:g} ms, speed x{c.mock_speed_factor:g}, '
            f'cable elasticity {c.mock_cable_elasticity:g})')

    def _on_inject(self, msg):
        try:
            method, arguments = parse_injection(msg.data, self._node_ids)
            getattr(self.robot, method)(*arguments)
        except (KeyError, ValueError) as error:
            with self._lock:
                self._last_rejection = str(error)
            self.get_logger().error(f'fault injection refused, nothing changed: {error}')
            self._publish_diagnostics()
            return
        with self._lock:
            if method == 'restore':
                if arguments:
                    self._faults.pop(arguments[0], None)
                else:
                    self._faults.clear()
            elif method != 'reboot':  # a reboot is over once the device has booted
                self._faults[arguments[0]] = msg.data.strip()
        self.get_logger().warning(f'injected: {msg.data.strip()}')
        self._publish_diagnostics()

    def _publish_diagnostics(self):
        with self._lock:
            faults = dict(self._faults)
            rejection = self._last_rejection
        status = DiagnosticStatus(
            name=f'{NODE_NAME}: robot', hardware_id='simulated robot',
            level=DiagnosticStatus.WARN if faults else DiagnosticStatus.OK,
            message=('faults injected: ' + '; '.join(faults.values())) if faults
            else 'simulating, no fault injected')
        states = [self.robot.drive_state(d.node_id) for d in self.config.drives]
        counted = {state: states.count(state) for state in sorted(set(states))}
        status.values = [KeyValue(key='faults', value=str(len(faults))),
                         KeyValue(key='syncs', value=str(self.robot.syncs)),
                         # the simulated drives' CiA 402 states, e.g. 'READY TO SWITCH ON: 19'
                         KeyValue(key='drive_states', value=', '.join(
                             f'{state}: {count}' for state, count in counted.items())),
                         KeyValue(key='enabled_drives',
                                  value=str(counted.get(ol.OPERATION_ENABLED, 0))),
                         KeyValue(key='last_rejection', value=rejection)]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics.publish(array)

    def _stop_robot(self):
        with self._lock:
            stopped, self._stopped = self._stopped, True
        if not stopped:
            self.robot.stop()
            self.robot.bus.shutdown()

    def destroy_node(self):
        """Stop the simulated devices and close the bus before the node goes."""
        self._stop_robot()
        return super().destroy_node()


def main(args=None):
    return run_node(MockRobotNode, NODE_NAME, args, start_errors={
        (ConfigError, DescriptionError, *PARAMETER_ERRORS): 'invalid parameters',
        (OSError, can.CanError): 'cannot open the CAN bus',
    })


if __name__ == '__main__':
    raise SystemExit(main())
