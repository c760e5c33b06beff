"""
hardware_bridge with the closed loop on the joint encoders, in-process in mock-CAN mode.

The mock's cables stretch (mock_cable_elasticity 0.1: the joints settle 10 % short open loop);
with closed_loop the published joint_states come within 2 % of the command and the bridge
status reports the correction (closed_loop_max_correction_rad, about p * 0.1 / 0.9).
"""

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.parameter import Parameter
from ros_support import wait_for
from sensor_msgs.msg import JointState
from snake_path_follower.hardware.bus_config import BusConfig
from snake_path_follower.hardware.mock_robot import MockRobot
from snake_path_follower.nodes.hardware_bridge import HardwareBridge

NAMES = [f'joint_{i}_{a}' for i in range(1, 7) for a in ('pitch', 'yaw')]
POSE = np.array([0.3, 0.1, -0.2, 0.2, 0.25, -0.15, 0.1, 0.3, -0.3, 0.05, 0.2, -0.1])


def bridge_status(recording):
    for msg in reversed(recording.messages):
        for item in msg.status:
            if item.name == 'hardware_bridge: bridge':
                return {kv.key: kv.value for kv in item.values}
    return None


def test_closed_loop_in_the_bridge_removes_the_stretch_and_reports_the_correction(ros):
    states = ros.record(JointState, 'joint_states')
    diagnostics = ros.record(DiagnosticArray, 'diagnostics')
    params = {'interface': 'virtual', 'channel': 'bridge_joint_loop', 'closed_loop': True}
    robot = MockRobot(BusConfig.from_dict({**params, 'mock_cable_elasticity': 0.1})).start()
    bridge = HardwareBridge(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in {**params, 'auto_enable': True}.items()])
    ros.add_node(bridge)
    commands = ros.publisher(JointState, 'joint_commands')
    try:
        wait_for(lambda: bridge.master.snapshot().motion_allowed, 3.0, what='drives enabled')
        ros.wait_for_subscribers(commands)

        def publish():  # the planner's 0.2 s steps, always the same pose
            msg = JointState()
            msg.header.stamp = ros.node.get_clock().now().to_msg()
            msg.name = NAMES
            msg.position = [float(p) for p in POSE]
            msg.velocity = [0.0] * 12
            commands.publish(msg)
        timer = ros.node.create_timer(0.2, publish)

        def error():
            last = states.last()
            if last is None:
                return np.inf
            return np.max(np.abs(np.array(last.position[:12]) - POSE)) / np.max(np.abs(POSE))
        wait_for(lambda: error() < 0.02, 10.0, what='joint_states within 2 % of the command')
        expected = np.max(np.abs(POSE)) * 0.1 / 0.9
        status = wait_for(lambda: (lambda v: v if v and abs(float(
            v['closed_loop_max_correction_rad']) - expected) < 0.005 else None)(
                bridge_status(diagnostics)), 3.0, what='the correction in the bridge status')
        assert status['closed_loop'] == 'true'
        assert status['closed_loop_corrections_at_bound'] == '0'
        assert float(status['closed_loop_max_error_rad']) < 0.02 * np.max(np.abs(POSE))
        ros.node.destroy_timer(timer)
    finally:
        ros.remove_node(bridge)
        bridge.destroy_node()
        robot.stop()
