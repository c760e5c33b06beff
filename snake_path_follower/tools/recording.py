"""
rosbag2 recordings in MCAP, written and read with the `rosbags` library (no ROS imports).

A bag written here is what `ros2 bag record -s mcap` writes on Jazzy: metadata version 9, every
topic with its type, its RIHS01 type hash, the QoS its publishers offered (so `ros2 bag play`
replays a latched path latched), and the full message definition in the MCAP schema (so
Foxglove and `ros2 bag info` need no message packages to open it). The messages are stored as
the CDR bytes that came off the wire; nothing is converted on the way in.

The definitions and hashes come from rosbags' Jazzy type store; a test checks the hashes
against the ones Fast DDS announces for the live topics.
"""

from dataclasses import dataclass, field
import json
import os

from rosbags.interfaces import (
    Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores
import yaml

BAG_VERSION = 9  # the rosbag2 metadata version Jazzy writes
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
RUN_INFO_PREFIX = 'snake_path_follower.'  # custom_data keys of the run's own facts


def known_type(msgtype):
    """Tell whether `msgtype` ('pkg/msg/Name') has a definition to record it with."""
    return msgtype in TYPESTORE.fielddefs


def offered_qos(history, depth, reliability, durability, deadline_ns, lifespan_ns,
                liveliness, lease_duration_ns, avoid_ros_namespace_conventions=False):
    """Return a publisher's QoS for the metadata, from rmw's enum values and nanoseconds."""
    def duration(nanoseconds):
        return QosTime(*divmod(int(nanoseconds), 1_000_000_000))

    return Qos(QosHistory(int(history)), int(depth), QosReliability(int(reliability)),
               QosDurability(int(durability)), duration(deadline_ns), duration(lifespan_ns),
               QosLiveliness(int(liveliness)), duration(lease_duration_ns),
               bool(avoid_ros_namespace_conventions))


class BagWriter:
    """A rosbag2 directory being written; one connection per topic, CDR bytes in."""

    def __init__(self, path):
        self.path = str(path)
        self._writer = Writer(path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections = {}

    def has_topic(self, topic):
        return topic in self._connections

    def add_topic(self, topic, msgtype, qos_profiles=()):
        """Add a topic of a type the type store knows (see known_type)."""
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(
                topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=list(qos_profiles))

    def write(self, topic, log_time_ns, data):
        """Store one serialized message (CDR bytes as received) at its receive time."""
        self._writer.write(self._connections[topic], int(log_time_ns), bytes(data))

    def set_run_info(self, **info):
        """Keep facts of the run (JSON values) in the bag's custom_data."""
        for key, value in info.items():
            self._writer.set_custom_data(RUN_INFO_PREFIX + key, json.dumps(value))

    def close(self):
        """Write the MCAP summary and metadata.yaml; the bag is complete only after this."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None


@dataclass
class Recording:
    """What a bag holds, deserialized: per topic its type and (log time ns, message) pairs."""

    types: dict = field(default_factory=dict)
    messages: dict = field(default_factory=dict)
    run_info: dict = field(default_factory=dict)
    start_ns: int = 0

    def count(self, topic):
        return len(self.messages.get(topic, ()))


def run_info(path):
    """Return the run's facts kept by set_run_info, from the bag's metadata.yaml."""
    with open(os.path.join(path, 'metadata.yaml')) as stream:
        metadata = yaml.safe_load(stream)['rosbag2_bagfile_information']
    return {key[len(RUN_INFO_PREFIX):]: json.loads(value)
            for key, value in (metadata.get('custom_data') or {}).items()
            if key.startswith(RUN_INFO_PREFIX)}


def read_bag(path):
    """Read a rosbag2 directory (MCAP or SQLite 3) into a Recording."""
    recording = Recording(run_info=run_info(path))
    with Reader(path) as reader:
        recording.start_ns = reader.start_time if reader.message_count else 0
        for connection in reader.connections:
            recording.types[connection.topic] = connection.msgtype
            recording.messages.setdefault(connection.topic, [])
        for connection, log_time, data in reader.messages():
            recording.messages[connection.topic].append(
                (log_time, TYPESTORE.deserialize_cdr(data, connection.msgtype)))
    return recording
