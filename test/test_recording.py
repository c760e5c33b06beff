"""
rosbag2 recordings: what TopicRecorder writes is a Jazzy bag that the rosbags reader opens.

Real rclpy publishers, real discovery; the bag is read back with the library itself (not
with the package's own reader), so the test sees what `ros2 bag info` and Foxglove see:
every topic with its type, its count, the type hash Fast DDS announces for the live topic,
the full message definition, and the QoS a latched topic needs to be replayed latched.
"""

from nav_msgs.msg import Path
import numpy as np
import rclpy
from rclpy.qos import QoSProfile
from ros_support import LATCHED_PATH, wait_for
from rosbags.interfaces import QosDurability
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import JointState
from snake_path_follower.nodes.path_publisher import path_message
from snake_path_follower.tools.recording import BagWriter, read_bag
from snake_path_follower.tools.topic_recorder import TopicRecorder
import yaml

JAZZY = get_typestore(Stores.ROS2_JAZZY)


def test_every_topic_is_recorded_with_its_type_hash_definition_and_qos(ros, tmp_path):
    # A latched path that exists before the recorder does, and a stream it subscribes early.
    path_publisher = ros.publisher(Path, 'path', LATCHED_PATH)
    points = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.05, 0.0]])
    path_publisher.publish(path_message(points, 'snake_base', ros.node.get_clock().now().to_msg()))
    states = ros.publisher(JointState, 'joint_states')

    recorder_node = ros.add_node(rclpy.create_node('bag_recorder', context=ros.context))
    bag = tmp_path / 'bag'
    recorder = TopicRecorder(recorder_node, BagWriter(bag), [
        ('/joint_states', 'sensor_msgs/msg/JointState', QoSProfile(depth=100))])
    ros.wait_for_subscribers(states)
    for index in range(25):
        states.publish(JointState(name=['joint_1_pitch', 'feed'],
                                  position=[0.01 * index, 0.002 * index]))
    wait_for(lambda: recorder.counts().get('/joint_states', 0) == 25
             and recorder.counts().get('/path', 0) == 1, 10.0, what='the messages in the bag')
    live_hashes = {topic: str(recorder_node.get_publishers_info_by_topic(topic)[0]
                              .topic_type_hash) for topic in ('/path', '/joint_states')}
    recorder.close()

    metadata = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert metadata['version'] == 9 and metadata['storage_identifier'] == 'mcap'
    topics = {entry['topic_metadata']['name']: entry['topic_metadata']
              for entry in metadata['topics_with_message_count']}
    for topic, live_hash in live_hashes.items():
        assert topics[topic]['type_description_hash'] == live_hash
    with Reader(bag) as reader:
        connections = {c.topic: c for c in reader.connections}
        assert connections['/path'].msgtype == 'nav_msgs/msg/Path'
        assert connections['/joint_states'].msgtype == 'sensor_msgs/msg/JointState'
        assert connections['/path'].msgcount == 1
        assert connections['/joint_states'].msgcount == 25
        # The full definition, its dependencies included, as Foxglove needs it.
        assert 'MSG: geometry_msgs/PoseStamped' in connections['/path'].msgdef.data
        # Published latched, so ros2 bag play publishes it latched again.
        qos = connections['/path'].ext.offered_qos_profiles
        assert qos and all(p.durability == QosDurability.TRANSIENT_LOCAL for p in qos)
        positions = [JAZZY.deserialize_cdr(data, c.msgtype).position[0]
                     for c, _, data in reader.messages([connections['/joint_states']])]
    np.testing.assert_allclose(positions, 0.01 * np.arange(25))
    path = read_bag(bag).messages['/path'][0][1]
    np.testing.assert_allclose([[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                                for p in path.poses], points)


def test_run_info_and_messages_come_back_from_the_bag(tmp_path):
    writer = BagWriter(tmp_path / 'bag')
    writer.set_run_info(path='s_bend', link_lengths=[0.185] * 6, speedup=4.0)
    msg = JAZZY.types['sensor_msgs/msg/JointState'](
        header=JAZZY.types['std_msgs/msg/Header'](
            stamp=JAZZY.types['builtin_interfaces/msg/Time'](sec=3, nanosec=5), frame_id=''),
        name=['feed'], position=np.array([0.25]), velocity=np.array([0.1]),
        effort=np.array([], dtype=float))
    writer.add_topic('/feed_command', 'sensor_msgs/msg/JointState')
    for index in range(3):
        writer.write('/feed_command', 1_000 + index, JAZZY.serialize_cdr(
            msg, 'sensor_msgs/msg/JointState'))
    writer.close()
    recording = read_bag(tmp_path / 'bag')
    assert recording.run_info == {'path': 's_bend', 'link_lengths': [0.185] * 6,
                                  'speedup': 4.0}
    assert recording.types == {'/feed_command': 'sensor_msgs/msg/JointState'}
    assert recording.count('/feed_command') == 3 and recording.start_ns == 1_000
    assert [t for t, _ in recording.messages['/feed_command']] == [1_000, 1_001, 1_002]
    assert recording.messages['/feed_command'][0][1].position[0] == 0.25
