"""
The robot description as ROS parameters: `robot.<name>`, declared the same way by every node.

Every node that works with the robot (planner, hardware_bridge) declares one read-only
parameter per `robot_description.ENTRIES` entry, so that the `robot:` block of the `/**:`
section of config/robot.yaml reaches all of them, and builds its RobotDescription from them
by the description's one set of rules. The bridge publishes what it runs with on the latched
topic `robot_description` (std_msgs/String, JSON of `RobotDescription.to_json`).
"""

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from snake_path_follower.robot_description import (
    ENTRIES, PARAMETER_PREFIX, RobotDescription)

TOPIC = 'robot_description'
# Latched: a planner started after the bridge still gets the description.
LATCHED_DESCRIPTION = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)


def plain_value(value):
    """ROS parameter value -> plain Python (arrays become lists)."""
    if isinstance(value, (str, bool, int, float)) or value is None:
        return value
    return list(value)


def declare_robot_description(node):
    """
    Declare the `robot.*` parameters on `node` and return the validated RobotDescription.

    Raises robot_description.DescriptionError (a ValueError) naming the entry when the
    values cannot be used; the node's main reports it as invalid parameters.
    """
    for name, entry in ENTRIES.items():
        node.declare_parameter(PARAMETER_PREFIX + name, entry['default'], ParameterDescriptor(
            description=f'robot description: {entry["description"]}', read_only=True,
            dynamic_typing=True))
    values = {name: plain_value(node.get_parameter(PARAMETER_PREFIX + name).value)
              for name in ENTRIES}
    return RobotDescription.from_values(values)
