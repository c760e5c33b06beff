"""
QoS profiles shared by the nodes, so publishers and subscribers always match.

A path is state, not a stream: it is published latched (transient local, reliable, depth 1)
so that a planner started after the publisher still gets it.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

LATCHED_PATH = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)
