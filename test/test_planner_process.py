"""The installed `planner` executable end to end, started from the installed robot.yaml."""

import math
import os
import tempfile

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path
import numpy as np
from ros_support import installed_config, LATCHED_PATH, NodeProcess, wait_for
from sensor_msgs.msg import JointState
from snake_path_follower.core import hard_paths
from std_srvs.srv import Trigger
from test_planner_node import bending, FAST, offline_run, path_msg, s_bend_points
import yaml

DEADLINE = 30.0
DEEP = 1000  # keep every command even when the test's executor falls behind


def planner_status(recording, name='planner: planner'):
    for msg in reversed(recording.messages):
        for status in msg.status:
            if status.name == name:
                values = {kv.key: kv.value for kv in status.values}
                values['message'] = status.message
                return values
    return {}


def test_installed_config_holds_every_parameter_with_the_paper_defaults():
    with open(installed_config('robot.yaml')) as stream:
        document = yaml.safe_load(stream)
    parameters = document['planner']['ros__parameters']
    robot = document['/**']['ros__parameters']['robot']
    assert parameters['step_period'] == 0.2
    assert robot['link_lengths'] == [0.185] * 6
    assert robot['joint_limits'] == [math.radians(30.0)]
    assert robot['feed_stroke'] == 0.0
    assert parameters['frame_id'] == 'snake_base'
    assert {'iteration_tolerance', 'interpolation', 'use_joint_limits', 'sampling_interval',
            'feed_step', 'path_tolerance', 'max_joint_speed', 'max_body_point_speed',
            'max_tip_deviation', 'max_body_deviation', 'require_robot', 'joint_tolerance',
            'feed_tolerance', 'joint_states_timeout', 'journal_path'} <= set(parameters)
    assert parameters['require_robot'] is True


def test_follows_the_s_bend_from_the_installed_config_and_retracts(ros):
    joints = ros.record(JointState, 'joint_commands', DEEP)
    feed = ros.record(JointState, 'feed_command', DEEP)
    diagnostics = ros.record(DiagnosticArray, 'diagnostics', DEEP)
    paths = ros.publisher(Path, 'path', LATCHED_PATH)
    # No bridge in this test: open loop (test_planner_robot.py runs it with one).
    with NodeProcess('planner', params_files=[installed_config('robot.yaml')],
                     parameters={'step_period': 0.01, 'require_robot': False,
                                 **FAST}) as planner:
        wait_for(lambda: planner_status(diagnostics).get('message') == 'idle', DEADLINE,
                 what='planner up and idle')
        assert 'step 5.00 mm every 0.010 s' in planner.output()
        paths.publish(path_msg(s_bend_points()))
        wait_for(lambda: planner_status(diagnostics).get('message') == 'done', DEADLINE,
                 what='S-bend done')
        status = planner_status(diagnostics)
        wait_for(lambda: len(joints) >= int(status['commands']), DEADLINE,
                 what='every command recorded')
        assert status['stop_reason'] == 'end of path'
        positions = np.array([m.position for m in joints.messages])
        assert len(positions) == int(status['steps']) > 150
        assert np.all(bending(positions) <= math.radians(30.0) + 1e-9)
        expected, _ = offline_run(s_bend_points())
        np.testing.assert_allclose(positions, expected[:, :-1], atol=1e-12)
        assert feed.last().position[0] == expected[-1, -1]
        print(f'\nprocess: in-node latency {status["first_command_latency_ms"]} ms, compute '
              f'per step max {status["max_compute_time_ms"]} ms')
        response = ros.call(Trigger, 'planner/retract')
        assert response.success
        wait_for(lambda: planner_status(diagnostics).get('message') == 'idle', DEADLINE,
                 what='retracted')
        # Topics are not ordered against each other: the last feed commands may come later.
        wait_for(lambda: feed.last().position[0] == 0.0, DEADLINE, what='feed back at 0')
        assert planner.alive()
    assert planner.process.returncode == 0


def test_names_are_relative_so_they_can_be_remapped(ros):
    diagnostics = ros.record(DiagnosticArray, '/snake/diagnostics')
    with NodeProcess('planner', args=['--ros-args', '-r', '__ns:=/snake', '-r',
                                      '__node:=front'],
                     parameters={'step_period': 0.01, 'require_robot': False}):
        wait_for(lambda: planner_status(diagnostics, 'front: planner'), DEADLINE,
                 what='diagnostics of /snake/front')
        response = ros.call(Trigger, '/snake/front/pause')
        assert not response.success and 'idle' in response.message


def test_invalid_parameters_file_stops_at_start_with_the_reason():
    with tempfile.NamedTemporaryFile('w', suffix='.yaml', delete=False) as stream:
        yaml.safe_dump({'planner': {'ros__parameters': {
            'robot': {'link_lengths': [0.185, -0.1]}, 'interpolation': 'triangle'}}}, stream)
    try:
        with NodeProcess('planner', params_files=[stream.name]) as planner:
            planner.process.wait(DEADLINE)
            assert planner.process.returncode == 1
            assert 'link_lengths' in planner.output()
    finally:
        os.unlink(stream.name)


def test_a_u_turn_stops_blocked_logged_once_with_error_and_no_jump(ros):
    joints = ros.record(JointState, 'joint_commands', DEEP)
    diagnostics = ros.record(DiagnosticArray, 'diagnostics', DEEP)
    paths = ros.publisher(Path, 'path', LATCHED_PATH)
    u_turn = hard_paths.u_turn().resample(0.005).points
    with NodeProcess('planner', params_files=[installed_config('robot.yaml')],
                     parameters={'step_period': 0.01, 'require_robot': False,
                                 **FAST}) as planner:
        wait_for(lambda: planner_status(diagnostics).get('message') == 'idle', DEADLINE,
                 what='planner up and idle')
        paths.publish(path_msg(u_turn))
        wait_for(lambda: planner_status(diagnostics).get('message') == 'blocked', DEADLINE,
                 what='blocked at the U-turn')
        status = planner_status(diagnostics)
        # Held: commands keep coming while it is blocked.
        count = int(status['commands'])
        wait_for(lambda: len(joints) >= count + 20, DEADLINE, what='hold commands')
        assert 0.25 < float(status['blocked_arc_length_m']) < 0.3 + math.pi * 0.01
        assert status['blocked_bound'] in status['blocked_reason']
        positions = np.array([m.position for m in joints.messages])
        assert np.all(bending(positions) <= math.radians(30.0) + 1e-9)
        assert np.max(np.abs(np.diff(positions, axis=0))) <= FAST['max_joint_speed'] * 0.01
        assert np.all(positions[-10:] == positions[-1])
        # One stop, one ERROR line in the log (however many hold steps follow).
        wait_for(lambda: 'blocked while following' in planner.output(), DEADLINE,
                 what='the ERROR in the log')
        assert planner.output().count('blocked while following') == 1
        assert '[ERROR]' in planner.output()
        assert ros.call(Trigger, 'planner/retract').success
        wait_for(lambda: planner_status(diagnostics).get('message') == 'idle', DEADLINE,
                 what='retracted from blocked')
        # After a reset (new counters) the same stop is a new event: logged once again.
        assert ros.call(Trigger, 'planner/reset').success
        paths.publish(path_msg(u_turn))
        wait_for(lambda: planner.output().count('blocked while following') == 2, DEADLINE,
                 what='the second stop logged')
        assert planner.alive()
