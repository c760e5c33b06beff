"""
Record every topic a node can see into a rosbag2 bag, as `ros2 bag record -a -s mcap` does.

The topics named at the start are subscribed at once (so the first messages of a run are not
lost to discovery); every other topic is subscribed as soon as the graph shows it. Messages
are taken raw (the CDR bytes off the wire) and stored at their receive time. A topic's
connection is written when its first message arrives, with the QoS its publishers offer then,
so `ros2 bag play` publishes a latched topic latched again.
"""

from functools import partial
import importlib
import threading

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from snake_path_follower.tools.recording import known_type, offered_qos

DISCOVERY_PERIOD = 0.2  # s between looks at the graph for new topics
DEPTH = 1000  # queue per topic: a slow write must not drop messages


def message_class(msgtype):
    """Return the rclpy message class of 'pkg/msg/Name'."""
    package, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


def subscription_qos(publishers):
    """Reliable unless a publisher is best effort; latched only if every publisher is."""
    profiles = [info.qos_profile for info in publishers]
    durable = bool(profiles) and all(
        p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
    reliable = all(p.reliability != ReliabilityPolicy.BEST_EFFORT for p in profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if durable else DurabilityPolicy.VOLATILE)


def publisher_qos(info):
    """Return a publisher's offered QoS as the bag's metadata keeps it."""
    qos = info.qos_profile
    return offered_qos(
        qos.history, qos.depth, qos.reliability, qos.durability, qos.deadline.nanoseconds,
        qos.lifespan.nanoseconds, qos.liveliness, qos.liveliness_lease_duration.nanoseconds,
        qos.avoid_ros_namespace_conventions)


class TopicRecorder:
    """Subscribes `node` to every topic and writes what arrives into a recording.BagWriter."""

    def __init__(self, node, writer, topics=()):
        """topics: (name, type, QoSProfile) to subscribe before their publishers appear."""
        self._node = node
        self._writer = writer
        self._lock = threading.Lock()
        self._closed = False
        self._subscriptions = {}
        self._counts = {}
        self.skipped = {}  # topic -> type that has no definition to record it with
        for name, msgtype, qos in topics:
            self._subscribe(name, msgtype, qos)
        self._timer = node.create_timer(DISCOVERY_PERIOD, self.discover)

    def topics(self):
        """Names of the topics subscribed so far."""
        return sorted(self._subscriptions)

    def discover(self):
        """Subscribe to every published topic of the graph not subscribed yet."""
        for name, types in self._node.get_topic_names_and_types():
            if name in self._subscriptions or name in self.skipped:
                continue
            if len(types) != 1 or not known_type(types[0]):
                self.skipped[name] = ', '.join(types)
                self._node.get_logger().warning(
                    f'not recording {name}: no single known message type ({self.skipped[name]})')
                continue
            publishers = self._node.get_publishers_info_by_topic(name)
            if publishers:  # a topic only subscribed so far: its QoS is not known yet
                self._subscribe(name, types[0], subscription_qos(publishers))

    def _subscribe(self, name, msgtype, qos):
        self._subscriptions[name] = self._node.create_subscription(
            message_class(msgtype), name, partial(self._on_message, name, msgtype), qos,
            raw=True)

    def _on_message(self, topic, msgtype, data):
        stamp = self._node.get_clock().now().nanoseconds
        with self._lock:
            if self._closed:
                return
            if not self._writer.has_topic(topic):
                offered = [publisher_qos(info)
                           for info in self._node.get_publishers_info_by_topic(topic)]
                self._writer.add_topic(topic, msgtype, offered)
            self._writer.write(topic, stamp, data)
            self._counts[topic] = self._counts.get(topic, 0) + 1

    def counts(self):
        """Messages written so far, per topic."""
        with self._lock:
            return dict(self._counts)

    def close(self):
        """Stop recording and complete the bag (idempotent); later messages are dropped."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self._writer.close()
