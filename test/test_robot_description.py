"""
One robot description: one set of rules, everything built from it, one YAML for every node.

Unit level: the rules (every entry, over random input), the exchange format, what is built from
the description (SnakeModel, cable model, BusConfig, the simulated robot). End to end with the
installed executables: one change in a YAML overlay (a seventh section, a tighter limit for
joint 3) reaches the planner, the bridge and the simulated robot (mock_robot, a process of its
own on the bridge's bus).
"""

import math
import os

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from ros_support import installed_config, NodeProcess, private_bus, wait_for
from sensor_msgs.msg import JointState
from snake_path_follower.hardware.bus_config import BusConfig, ConfigError
from snake_path_follower.hardware.mock_robot import MockRobot
from snake_path_follower.nodes.robot_parameters import LATCHED_DESCRIPTION
from snake_path_follower.planning.planner_session import PlannerConfig
from snake_path_follower.robot_description import (
    DescriptionError, ENTRIES, from_params_files, params_file_values,
    RobotDescription)
from std_msgs.msg import String
import yaml

DEADLINE = 30.0


def test_defaults_are_the_paper_robot_and_every_entry_is_in_the_yaml():
    robot = RobotDescription.from_values({})
    assert robot.link_lengths == (0.185,) * 6
    assert robot.joint_limits == pytest.approx((math.radians(30.0),) * 6)
    assert robot.stroke == pytest.approx(1.11)
    assert len(robot.cable_directions) == 18 and len(robot.encoder_zero_offsets) == 12
    with open(installed_config('robot.yaml')) as stream:
        document = yaml.safe_load(stream)
    assert set(document['/**']['ros__parameters']['robot']) == set(ENTRIES)
    # The YAML holds the defaults: the installed file and the code describe the same robot.
    assert from_params_files([installed_config('robot.yaml')], 'planner') == robot


def test_round_trip_through_json_and_plain_values():
    robot = RobotDescription.from_values({'joint_limits': [0.5, 0.4, 0.3, 0.2, 0.1, 0.05]})
    assert RobotDescription.from_json(robot.to_json()) == robot
    assert RobotDescription.from_values(robot.to_dict()) == robot
    assert robot.fingerprint() != RobotDescription.from_values({}).fingerprint()


@pytest.mark.parametrize('values, word', [
    ({'link_lengths': []}, 'link_lengths'),
    ({'link_lengths': [0.185, -0.1]}, 'link_lengths'),
    ({'joint_limits': [math.pi / 2]}, 'joint_limits'),
    ({'joint_limits': [0.5, 0.5]}, 'joint_limits'),
    ({'feed_stroke': 2.0}, 'feed_stroke'),
    ({'feed_travel': [0.0, 1.0]}, 'feed_travel'),  # less than the 1.11 m feed range
    ({'cable_node_ids': list(range(1, 18))}, 'cable_node_ids'),
    ({'feed_node_id': 1}, 'node ids'),
    ({'cable_directions': [2]}, 'cable_directions'),
    ({'hole_radius': 0.0}, 'hole_radius'),
    ({'gear_ratio': 'ten'}, 'gear_ratio'),
    ({'tpdo_cob_base': 0x200}, 'COB-ID'),
    ({'link_length': [0.2]}, 'unknown'),
])
def test_unusable_entries_are_refused_with_the_name(values, word):
    with pytest.raises(DescriptionError, match=word):
        RobotDescription.from_values(values)
    with pytest.raises(ConfigError, match=word):
        BusConfig.from_dict(values)


limits = st.lists(st.floats(-1.0, 3.0) | st.just(math.nan), min_size=1, max_size=8)
lengths = st.lists(st.floats(-0.5, 12.0) | st.just(math.nan), min_size=0, max_size=8)


@settings(max_examples=200, deadline=None)
@given(lengths, limits, st.floats(-0.5, 5.0))
def test_planner_and_bridge_refuse_exactly_the_same_robots(link_lengths, joint_limits, stroke):
    """One set of rules: the planner's configuration and the description agree on any input."""
    # The drive train out of the way (ids, travel, disks fit any of these robots).
    values = {'link_lengths': link_lengths, 'joint_limits': joint_limits,
              'feed_stroke': stroke, 'feed_travel': [-0.01, 200.0], 'disk_offset': 1e-4,
              'section_phase': [0.0], 'cable_node_ids': list(range(1, 3 * len(link_lengths) + 1)),
              'feed_node_id': 100, 'encoder_node_ids': list(range(101, 101 + len(link_lengths)))}
    try:
        RobotDescription.from_values(values)
        description_ok = True
    except DescriptionError:
        description_ok = False
    planner = PlannerConfig(link_lengths=tuple(link_lengths), joint_limits=tuple(joint_limits),
                            feed_stroke=stroke, sampling_interval=5e-4, feed_step=5e-4)
    assert (not planner.problems()) == description_ok, planner.problems()


def test_everything_is_built_from_the_description():
    limits = [0.5] * 6
    limits[2] = 0.2
    robot = RobotDescription.from_values({'joint_limits': limits, 'feed_stroke': 0.9})
    model = robot.snake_model()
    assert model.joint_limits.tolist() == limits and model.feed_stroke == 0.9
    config = BusConfig.from_description(robot, {'interface': 'virtual', 'channel': 'unused'})
    assert config.robot is robot and config.joint_limits.tolist() == limits
    assert config.cable_model().straight_lengths().shape == (6, 3)
    assert [d.node_id for d in config.drives] == list(robot.cable_node_ids) + [19]
    mock = MockRobot(config, channel='description_test', interface='virtual')
    try:
        assert [e.node_id for e in config.encoders] == list(robot.encoder_node_ids)
        assert mock.model.n_sections == 6
    finally:
        mock.stop()


def test_params_files_merge_like_ros(tmp_path):
    overlay = tmp_path / 'overlay.yaml'
    overlay.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'robot': {
        'feed_stroke': 0.5}}}}))
    files = [installed_config('robot.yaml'), installed_config('mock.yaml'), str(overlay)]
    bridge = params_file_values(files, 'hardware_bridge')
    assert bridge['interface'] == 'udp_multicast' and bridge['auto_enable'] is True
    assert bridge['robot.feed_stroke'] == 0.5
    assert 'auto_enable' not in params_file_values(files, 'planner')
    assert from_params_files(files, 'planner').feed_stroke == 0.5


def seventh_section_overlay(folder):
    """Write a YAML overlay that adds a seventh section and limits joint 3 to 10 deg."""
    limits = [math.radians(30.0)] * 7
    limits[2] = math.radians(10.0)
    robot = {
        'link_lengths': [0.185] * 7,
        'joint_limits': limits,
        'section_phase': [i * 2.0 * math.pi / 21.0 for i in range(7)],
        'cable_node_ids': list(range(1, 22)),
        'feed_node_id': 22,
        'encoder_node_ids': list(range(33, 40)),
        'feed_travel': [-0.01, 1.4],
    }
    path = os.path.join(folder, 'seven.yaml')
    with open(path, 'w') as stream:
        yaml.safe_dump({'/**': {'ros__parameters': {'robot': robot}}}, stream)
    return path, limits


def joint_names(n):
    return [f'joint_{i}_{axis}' for i in range(1, n + 1) for axis in ('pitch', 'yaw')]


def test_one_yaml_change_reaches_both_nodes_and_the_simulated_robot(ros, tmp_path):
    overlay, limits = seventh_section_overlay(str(tmp_path))
    ns = f'/seven_{os.getpid()}'  # away from the other tests' nodes in this ROS domain
    remap = ['--ros-args', '-r', f'__ns:={ns}']
    states = ros.record(JointState, f'{ns}/joint_states')
    descriptions = ros.record(String, f'{ns}/robot_description', LATCHED_DESCRIPTION)
    commands = ros.publisher(JointState, f'{ns}/joint_commands')
    robot, mock = installed_config('robot.yaml'), installed_config('mock.yaml')
    bus = private_bus()
    with NodeProcess('mock_robot', [robot, mock, overlay], bus, args=remap) as simulation, \
            NodeProcess('hardware_bridge', [robot, mock, overlay], {
                **bus, 'auto_enable': True}, args=remap) as bridge, \
            NodeProcess('planner', [robot, overlay], {
                'journal_path': str(tmp_path / 'journal.json')}, args=remap) as planner:
        simulation.wait_for_output('simulating', DEADLINE)
        # The simulated robot got the seventh section: 21 cable drives + the feed, 7 encoders.
        assert 'simulating 22 drives and 7 encoder modules' in simulation.output()
        wait_for(lambda: descriptions.last() is not None, DEADLINE,
                 what=f'robot_description\n{bridge.output()}')
        published = RobotDescription.from_json(descriptions.last().data)
        assert published.n_sections == 7 and published.joint_limits == pytest.approx(limits)
        # The simulated robot has seven encoder modules: joint_states name 14 joints + feed.
        wait_for(lambda: states.last() is not None and list(states.last().name)
                 == joint_names(7) + ['feed'], DEADLINE, what='joint_states of 7 joints')
        wait_for(lambda: 'robot reports and agrees' in planner.output(), DEADLINE,
                 what=f'planner accepts the bridge\n{planner.output()}')
        assert '7 sections, 1.295 m' in planner.output()
        # The bridge and its simulated robot keep joint 3 within its own limit of 10 deg.
        ros.wait_for_subscribers(commands)
        msg = JointState(name=joint_names(7))
        msg.position = [0.0] * 14
        msg.position[5] = 0.4  # joint 3 yaw: 23 deg, beyond joint 3's limit only
        msg.position[1] = 0.4  # joint 1 yaw: within joint 1's limit
        msg.velocity = [0.0] * 14
        # The planner commands nothing here (no path): this test is the only publisher.

        def at_target():
            msg.header.stamp = ros.node.get_clock().now().to_msg()
            commands.publish(msg)  # a command stream, as the planner's, until it is there
            return abs(states.last().position[1] - 0.4) < 0.01
        wait_for(at_target, DEADLINE, interval=0.05, what='joint 1 at 0.4 rad')
        joint_3 = states.last().position[5]
        assert joint_3 == pytest.approx(limits[2], abs=0.01)
        assert np.all(np.isfinite(states.last().position))
