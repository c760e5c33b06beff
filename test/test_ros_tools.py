"""
What ROS tools see: the installed RViz view matches what the nodes publish, and more.

The view's fixed frame, topics and QoS; the planner's diagnostics name the node as their
hardware_id; the README's `ros2 topic pub` path matches the planner's QoS and is accepted.

The markers are taken from a real planner following a path, so the view is checked against
what the planner sends (frame, namespaces), not against a copy of its names.
"""

import os
import re

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import numpy as np
from ros_support import installed_config, LATCHED_PATH, wait_for
from snake_path_follower.nodes.conversions import path_message_points
from snake_path_follower.nodes.path_publisher import path_message
from snake_path_follower.nodes.planner import Planner
from visualization_msgs.msg import MarkerArray
import yaml


def displays(view):
    return {display['Class']: display for display in view['Visualization Manager']['Displays']}


def test_the_view_matches_the_planners_frame_topics_and_marker_namespaces(ros):
    with open(installed_config('snake.rviz')) as stream:
        view = yaml.safe_load(stream)
    shown = displays(view)
    planner = ros.add_node(Planner(context=ros.context))  # the default name and topics
    markers = ros.record(MarkerArray, '/planner/markers')
    paths = ros.publisher(Path, '/path', LATCHED_PATH)
    ros.wait_for_subscribers(paths)
    points = np.column_stack([np.linspace(0.0, 0.3, 61), np.zeros(61), np.zeros(61)])
    paths.publish(path_message(points, 'snake_base', ros.node.get_clock().now().to_msg()))
    wait_for(lambda: any(m.markers for m in markers.messages), 10.0, what='planner markers')
    sent = next(m for m in markers.messages if m.markers).markers

    fixed_frame = view['Visualization Manager']['Global Options']['Fixed Frame']
    assert fixed_frame == planner.get_parameter('frame_id').value
    assert {marker.header.frame_id for marker in sent} == {fixed_frame}
    marker_display = shown['rviz_default_plugins/MarkerArray']
    assert marker_display['Topic']['Value'] == '/planner/markers'
    assert set(marker_display['Namespaces']) == {marker.ns for marker in sent}
    assert all(marker_display['Namespaces'].values())
    # The desired path is latched: the view subscribes as the planner does, or it never
    # matches path_publisher's publisher (and shows nothing).
    path_display = shown['rviz_default_plugins/Path']
    assert path_display['Topic']['Value'] == '/path'
    assert path_display['Topic']['Durability Policy'] == 'Transient Local'
    assert path_display['Topic']['Reliability Policy'] == 'Reliable'


def test_the_planners_diagnostics_name_the_node_not_a_frame(ros):
    # rqt_robot_monitor and the diagnostic aggregator group by hardware_id.
    ros.add_node(Planner(context=ros.context, namespace='/arm_2'))
    diagnostics = ros.record(DiagnosticArray, '/arm_2/diagnostics')
    wait_for(lambda: diagnostics.messages, 10.0, what='planner diagnostics')
    assert {status.hardware_id for msg in diagnostics.messages for status in msg.status} == {
        'planner'}


def test_the_readmes_topic_pub_path_is_one_the_planner_accepts():
    readme = open(os.path.join(os.path.dirname(__file__), '..', 'README.md')).read()
    command = re.search(r'ros2 topic pub (.*?)"(\{header.*?\})"', readme, re.S)
    assert command, 'the README shows a ros2 topic pub line for a Path'
    options, fields = command.group(1), yaml.safe_load(command.group(2))
    # The QoS the planner's latched subscription needs to match.
    assert '--qos-durability transient_local' in options
    assert '--qos-reliability reliable' in options and '/path nav_msgs/msg/Path' in options
    msg = Path()
    msg.header.frame_id = fields['header']['frame_id']
    for entry in fields['poses']:
        pose = PoseStamped()
        position = entry['pose']['position']
        pose.pose.position.x, pose.pose.position.y = position['x'], position['y']
        pose.pose.position.z = position['z']
        msg.poses.append(pose)
    points = path_message_points(msg, 'snake_base')
    assert len(points) >= 2 and np.allclose(points[0], 0.0)  # starts at the tip
