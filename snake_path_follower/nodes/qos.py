"""
QoS profiles shared by the nodes, so publishers and subscribers always match.

A path is state, not a stream: it is published latched (transient local, reliable, depth 1)
so that a planner started after the publisher still gets it. Most other publishers of a
path (`ros2 topic pub`, third-party planners) use the default volatile durability, which a
transient-local subscription never matches; the planner therefore subscribes twice, with
LATCHED_PATH and with VOLATILE_PATH, and drops the second delivery of a message from a
latched publisher (which matches both).
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

LATCHED_PATH = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)
# The default publisher QoS (ros2 topic pub, rclpy and rclcpp defaults): reliable, volatile.
VOLATILE_PATH = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    durability=DurabilityPolicy.VOLATILE, reliability=ReliabilityPolicy.RELIABLE)
