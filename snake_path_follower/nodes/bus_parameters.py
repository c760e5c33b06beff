"""
The CAN side's settings as ROS parameters, for every node that opens the bus.

`hardware.bus_config.DEFAULTS` is the one list of settings; a node declares one read-only
parameter per entry it uses (same names, flat, with the description) and builds the validated
`BusConfig` from their values. The hardware bridge and the simulated robot read the same
parameters from the same YAML, so the two cannot describe different robots by accident.
"""

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from snake_path_follower.hardware.bus_config import BusConfig, DEFAULTS

# Settings only the simulated robot uses (its physics); the bridge does not declare them.
MOCK_ONLY = tuple(name for name in DEFAULTS if name.startswith('mock_'))


def _plain(value):
    """ROS parameter value -> plain Python (arrays become lists)."""
    if isinstance(value, (str, bool, int, float)) or value is None:
        return value
    return list(value)


def declare_bus_config(node: Node, *, simulated: bool = False) -> BusConfig:
    """Declare the bus parameters on `node`; return the validated BusConfig (ConfigError)."""
    names = [name for name in DEFAULTS if simulated or name not in MOCK_ONLY]
    for name in names:
        default, description = DEFAULTS[name]
        node.declare_parameter(name, default, ParameterDescriptor(
            description=description, read_only=True, dynamic_typing=True))
    return BusConfig.from_dict({name: _plain(node.get_parameter(name).value) for name in names})
