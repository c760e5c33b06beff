"""The planner node in-process: paths in, joint and feed commands out, services, parameters."""

import math
import time
import types
import uuid

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import numpy as np
import pytest
from rclpy.exceptions import InvalidParameterValueException
from rclpy.parameter import Parameter
from ros_support import LATCHED_PATH, wait_for
from sensor_msgs.msg import JointState
from snake_path_follower.core import hard_paths, PathFollower, SnakeModel, TargetPath
from snake_path_follower.core.scenarios import s_bend
from snake_path_follower.nodes.conversions import joint_names, stamp_seconds
from snake_path_follower.nodes.planner import Planner
from snake_path_follower.nodes.qos import VOLATILE_PATH
from snake_path_follower.planning.planner_session import PlannerConfig, Stats
from snake_path_follower.robot_description import DescriptionError
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

LIMIT = math.radians(30.0)
STEP_PERIOD = 0.01
# The default speed bounds are for the paper's 0.2 s steps; these tests step 20 times faster,
# so the same bounds per step are 20 times the speed.
FAST = {'max_joint_speed': 20.0, 'max_body_point_speed': 4.0}
DEADLINE = 20.0
DEEP = 1000  # keep every command even when the test's executor falls behind


def path_msg(points, frame_id='snake_base'):
    msg = Path()
    msg.header.frame_id = frame_id
    for point in points:
        pose = PoseStamped()
        pose.header.frame_id = frame_id
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = map(float, point)
        pose.pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


def s_bend_points():
    return np.asarray(s_bend().resample(0.005).points)


class Rig:
    """
    A planner node in the harness with recordings of everything it publishes.

    Each rig has a namespace of its own: the latched path of the test before (whose
    participant may linger a moment in DDS discovery) must not reach this planner.
    """

    def __init__(self, ros, **parameters):
        parameters.setdefault('step_period', STEP_PERIOD)
        # No bridge here: the planner trusts its own state (test_planner_robot.py has one).
        parameters.setdefault('require_robot', False)
        for name, value in FAST.items():
            parameters.setdefault(name, value)
        self.ros = ros
        self.ns = ns = f'/rig_{uuid.uuid4().hex[:8]}'
        self.node = ros.add_node(Planner(
            context=ros.context, namespace=ns,
            parameter_overrides=[Parameter(k, value=v) for k, v in parameters.items()]))
        self.joints = ros.record(JointState, f'{ns}/joint_commands', DEEP)
        self.feed = ros.record(JointState, f'{ns}/feed_command', DEEP)
        self.diagnostics = ros.record(DiagnosticArray, f'{ns}/diagnostics', DEEP)
        self.markers = ros.record(MarkerArray, f'{ns}/planner/markers')
        self.paths = ros.publisher(Path, f'{ns}/path', LATCHED_PATH)
        ros.wait_for_subscribers(self.paths)
        # One client per service, matched before any motion (a client made and used at once
        # can lose its first request while topics are busy).
        self.clients = {name: ros.node.create_client(Trigger, f'{ns}/planner/{name}')
                        for name in ('pause', 'resume', 'retract', 'reset')}
        for name, client in self.clients.items():
            wait_for(client.service_is_ready, 10.0, what=f'service planner/{name}')
        wait_for(lambda: self.node.count_subscribers('joint_commands') >= 1
                 and self.node.count_subscribers('diagnostics') >= 1, 10.0,
                 what='recordings subscribed')

    def publish(self, points, frame_id='snake_base'):
        msg = points if isinstance(points, Path) else path_msg(points, frame_id)
        self.paths.publish(msg)

    def status(self):
        """Return the key/values of the latest planner diagnostics, with 'message'."""
        msg = self.diagnostics.last()
        if msg is None:
            return {}
        status = msg.status[0]
        values = {kv.key: kv.value for kv in status.values}
        values['message'] = status.message
        values['level'] = status.level
        values['name'] = status.name
        return values

    def wait_state(self, state, timeout=DEADLINE):
        """Wait for `state` and for every command published until then to be recorded."""
        wait_for(lambda: self.status().get('message') == state, timeout,
                 what=f'planner state {state!r} (last {self.status().get("message")!r})')
        status = self.status()
        count = int(status['commands'])
        wait_for(lambda: len(self.joints) >= count and len(self.feed) >= count, timeout,
                 what=f'{count} commands recorded')
        return status

    def wait_rejected(self, count, timeout=DEADLINE):
        wait_for(lambda: int(self.status().get('paths_rejected', 0)) >= count, timeout,
                 what=f'{count} rejected path(s)')
        return self.status()

    def call(self, service, timeout=5.0):
        future = self.clients[service].call_async(Trigger.Request())
        wait_for(future.done, timeout, what=f'response of planner/{service}')
        return future.result()

    def commands(self):
        """(positions (k, 2n), velocities, feed (k,), feed velocity (k,)) recorded so far."""
        joints, feed = self.joints.messages, self.feed.messages
        count = min(len(joints), len(feed))
        return (np.array([m.position for m in joints[:count]]),
                np.array([m.velocity for m in joints[:count]]),
                np.array([m.position[0] for m in feed[:count]]),
                np.array([m.velocity[0] for m in feed[:count]]))


def bending(positions):
    pitch, yaw = positions[:, 0::2], positions[:, 1::2]
    return np.arccos(np.clip(np.cos(pitch) * np.cos(yaw), -1.0, 1.0))


def assert_within_limits(rig, limit=LIMIT, stroke=1.11):
    positions, _, feed, _ = rig.commands()
    assert len(positions)
    assert np.all(bending(positions) <= limit + 1e-9)
    assert np.all(feed >= 0.0) and np.all(feed <= stroke + 1e-12)


def offline_run(points, link_lengths=(0.185,) * 6, limit=LIMIT, feed_step=0.005,
                interval=0.005):
    """Run the core library alone, as the node should: (pitch, yaw, feed) per step."""
    model = SnakeModel(np.array(link_lengths), limit)
    follower = PathFollower(model, TargetPath(points).resample(interval),
                            tolerance=math.radians(0.01))
    rows = []
    while not follower.done:
        arrangement = follower.step(feed_step)
        rows.append(np.concatenate([np.column_stack(
            [arrangement.pitch, arrangement.yaw]).reshape(-1), [arrangement.base_displacement]]))
    return np.array(rows), follower.stop_reason


def test_s_bend_followed_to_done_matches_core_within_limits(ros):
    rig = Rig(ros)
    assert rig.status() == {} or rig.status()['message'] == 'idle'
    points = s_bend_points()
    sent = time.monotonic()
    rig.publish(points)
    status = rig.wait_state('done')
    positions, velocities, feed, feed_velocity = rig.commands()
    expected, reason = offline_run(points)
    latency = 1e3 * (rig.joints.arrival_times[0] - sent)
    print(f'\nS-bend: {len(positions)} steps; first command {latency:.2f} ms after publishing; '
          f'in-node latency {status["first_command_latency_ms"]} ms; compute per step '
          f'last {status["compute_time_ms"]} ms, max {status["max_compute_time_ms"]} ms')
    assert status['stop_reason'] == reason == 'end of path'
    assert len(positions) == len(expected)
    np.testing.assert_allclose(positions, expected[:, :-1], atol=1e-12)
    np.testing.assert_allclose(feed, expected[:, -1], atol=1e-12)
    assert_within_limits(rig)
    # Velocities are each step's change over the step period, from the straight body at rest.
    previous = np.vstack([np.zeros((1, positions.shape[1])), positions[:-1]])
    np.testing.assert_allclose(velocities, (positions - previous) / STEP_PERIOD, atol=1e-9)
    np.testing.assert_allclose(feed_velocity, np.diff(feed, prepend=0.0) / STEP_PERIOD,
                               atol=1e-9)
    assert rig.joints.last().name == joint_names(6)
    assert rig.feed.last().name == ['feed']
    stamps = [stamp_seconds(m.header.stamp) for m in rig.joints.messages]
    assert all(b >= a for a, b in zip(stamps, stamps[1:])) and stamps[0] > 0
    assert status['name'] == 'planner: planner' and status['level'] == DiagnosticStatus.OK
    assert float(status['progress']) == pytest.approx(1.0, abs=1e-3)
    assert int(status['steps']) == len(positions)
    assert int(status['total_iterations']) >= len(positions)
    wait_for(lambda: any(len(m.markers) == 5 and len(m.markers[0].points) > 100
                         for m in rig.markers.messages), 5.0, what='path/body/joint markers')
    # Done: nothing more is commanded.
    count = len(rig.joints)
    rig.call('pause')
    assert len(rig.joints) == count


def joint_steps(positions):
    return np.max(np.abs(np.diff(positions, axis=0)), initial=0.0)


def test_extending_the_path_while_moving_has_no_jump(ros):
    rig = Rig(ros)
    full = s_bend_points()
    first = full[full[:, 0] < 0.35]  # the first ~0.4 m
    rig.publish(first)
    rig.wait_state('following')
    wait_for(lambda: len(rig.joints) > 20, DEADLINE, what='20 steps on the first path')
    rig.publish(full)
    wait_for(lambda: int(rig.status().get('paths_accepted', 0)) == 2, DEADLINE,
             what='extension accepted')
    status = rig.wait_state('done')
    positions, velocities, feed, _ = rig.commands()
    expected, _ = offline_run(full)
    assert status['stop_reason'] == 'end of path'
    assert feed[-1] == pytest.approx(expected[-1, -1], abs=0.006)
    # Positions continuous: no step changes a joint more than the uninterrupted run does.
    assert joint_steps(positions) <= 1.2 * joint_steps(expected[:, :-1]) + 1e-3
    assert np.max(np.abs(velocities)) <= 1.2 * joint_steps(expected[:, :-1]) / STEP_PERIOD + 0.1
    assert_within_limits(rig)


def test_bending_the_path_ahead_while_moving_has_no_jump(ros):
    rig = Rig(ros)
    full = s_bend_points()
    rig.publish(full)
    wait_for(lambda: len(rig.feed) > 40, DEADLINE, what='40 steps')
    rig.call('pause')
    rig.wait_state('paused')
    tip_x = 0.3 * math.sin(float(rig.feed.last().position[0]) / 0.3)
    # Same path up to just beyond the tip, then a gentler arc: bends the path ahead only.
    kept = full[full[:, 0] <= tip_x + 0.01]
    start, heading = kept[-1], kept[-1] - kept[-2]
    heading /= np.linalg.norm(heading)
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ heading
    arc = [start + 0.6 * (math.sin(a) * heading + (1 - math.cos(a)) * turn)
           for a in np.linspace(0.0, 0.6, 80)[1:]]
    rig.publish(np.vstack([kept, arc]))
    wait_for(lambda: int(rig.status().get('paths_accepted', 0)) == 2, DEADLINE,
             what='bent path accepted')
    rig.call('resume')
    status = rig.wait_state('done')
    positions, _, _, _ = rig.commands()
    assert status['stop_reason'] in ('end of path', 'feed stroke')
    assert joint_steps(positions) <= 0.1  # rad per 5 mm step: no jump
    assert_within_limits(rig)


BAD_PATHS = [
    ('empty', lambda: path_msg([]), 'empty'),
    ('one pose', lambda: path_msg([[0.0, 0.0, 0.0]]), 'two distinct points'),
    ('NaN', lambda: path_msg([[0, 0, 0], [0.1, math.nan, 0], [0.2, 0, 0]]), 'NaN'),
    ('inf', lambda: path_msg([[0, 0, 0], [0.1, 0, math.inf], [0.2, 0, 0]]), 'inf'),
    ('wrong frame', lambda: path_msg([[0, 0, 0], [0.2, 0, 0]], 'map'), "frame 'map'"),
    ('empty frame', lambda: path_msg([[0, 0, 0], [0.2, 0, 0]], ''), 'empty frame_id'),
    ('zero-length segments only', lambda: path_msg([[0.0, 0.0, 0.0]] * 5),
     'two distinct points'),
    ('start far from the tip', lambda: path_msg([[0.3, 0.2, 0], [0.6, 0.2, 0]]),
     'cannot be joined'),
]


def test_bad_paths_are_rejected_with_the_reason_and_move_nothing(ros):
    rig = Rig(ros)
    for count, (what, make, reason) in enumerate(BAD_PATHS, start=1):
        rig.publish(make())
        status = rig.wait_rejected(count)
        assert reason in status['last_rejected_path'], what
        assert status['message'] == 'idle', what
        assert status['level'] == DiagnosticStatus.WARN, what
    assert len(rig.joints) == 0 and len(rig.feed) == 0
    assert rig.node.context.ok()
    # A valid path afterwards is followed.
    line = np.column_stack([np.linspace(0.0, 0.1, 21), np.zeros(21), np.zeros(21)])
    rig.publish(line)
    status = rig.wait_state('done')
    assert status['stop_reason'] == 'end of path' and status['level'] == DiagnosticStatus.OK
    assert rig.feed.last().position[0] == pytest.approx(0.1, abs=1e-9)


def test_a_path_that_cannot_be_joined_leaves_the_motion_going(ros):
    rig = Rig(ros)
    rig.publish(s_bend_points())
    wait_for(lambda: len(rig.feed) > 10, DEADLINE, what='10 steps')
    rig.publish(np.array([[0.0, -0.5, 0.0], [0.5, -0.5, 0.0]]))
    status = rig.wait_rejected(1)
    assert 'cannot be joined' in status['last_rejected_path']
    assert 'from the tip' in status['last_rejected_path']
    assert status['message'] == 'following'
    status = rig.wait_state('done')
    assert status['stop_reason'] == 'end of path'
    expected, _ = offline_run(s_bend_points())
    positions, _, _, _ = rig.commands()
    np.testing.assert_allclose(positions, expected[:, :-1], atol=1e-12)


def test_too_tight_path_stops_blocked_with_the_reason_and_holds(ros):
    rig = Rig(ros)
    angle = np.linspace(0.0, math.pi, 120)
    radius = 0.08  # far tighter than 30 deg per 185 mm link allows
    rig.publish(np.column_stack([radius * np.sin(angle), radius * (1 - np.cos(angle)),
                                 np.zeros_like(angle)]))
    status = rig.wait_state('blocked')
    assert status['level'] == DiagnosticStatus.ERROR
    assert status['blocked_bound'] in ('max_tip_deviation', 'max_body_deviation',
                                       'max_joint_speed', 'max_body_point_speed')
    assert 'at arc length' in status['blocked_reason']
    assert status['blocked_bound'] in status['blocked_reason']
    assert float(status['blocked_arc_length_m']) < radius * math.pi
    assert float(status['max_tip_deviation_m']) <= 0.005
    assert float(status['max_body_deviation_m']) <= 0.05
    # Holding: commands keep coming, all the same, velocity 0.
    held = len(rig.joints)
    wait_for(lambda: len(rig.joints) > held + 5, DEADLINE, what='hold commands')
    positions, velocities, feed, _ = rig.commands()
    np.testing.assert_array_equal(positions[held:], np.broadcast_to(positions[held - 1],
                                                                    positions[held:].shape))
    assert np.all(velocities[held:] == 0.0)
    assert_within_limits(rig)
    assert joint_steps(positions) <= FAST['max_joint_speed'] * STEP_PERIOD + 1e-9
    assert int(rig.status()['blocks']) == 1
    # From blocked: retract goes home.
    assert rig.call('retract').success
    status = rig.wait_state('idle')
    assert rig.feed.last().position[0] == pytest.approx(0.0, abs=1e-9)
    assert 'blocked_reason' not in status


def test_path_longer_than_the_reach_stops_at_the_feed_stroke(ros):
    rig = Rig(ros, **{'robot.feed_stroke': 0.1})
    rig.publish(np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]))
    status = rig.wait_state('done')
    assert status['stop_reason'] == 'feed stroke'
    assert rig.feed.last().position[0] == pytest.approx(0.1, abs=1e-9)
    assert_within_limits(rig, stroke=0.1)
    # The stroke is used up: a new path is refused with the reason, the body stays.
    rig.publish(np.array([[0.0, 0.0, 0.0], [0.6, 0.0, 0.0]]))
    assert 'feed stroke' in rig.wait_rejected(1)['last_rejected_path']


def test_pause_resume_retract_reset(ros):
    rig = Rig(ros)
    response = rig.call('pause')
    assert not response.success and 'idle' in response.message
    rig.publish(s_bend_points())
    wait_for(lambda: len(rig.feed) > 10, DEADLINE, what='10 steps')
    assert rig.call('pause').success
    rig.wait_state('paused')
    held = len(rig.feed)
    wait_for(lambda: len(rig.feed) > held + 5, DEADLINE, what='hold commands')
    hold = [m.position[0] for m in rig.feed.messages[held:]]
    assert max(hold) - min(hold) == 0.0
    assert all(v == 0.0 for m in rig.joints.messages[held + 1:] for v in m.velocity)
    response = rig.call('reset')
    assert not response.success and 'retract' in response.message
    assert rig.call('resume').success
    rig.wait_state('following')
    wait_for(lambda: rig.feed.last().position[0] > hold[0] + 0.02, DEADLINE, what='feeding')
    assert rig.call('retract').success
    rig.wait_state('retracting')
    status = rig.wait_state('idle')
    assert status['stop_reason'] == 'entry point'
    feed = np.array([m.position[0] for m in rig.feed.messages])
    peak = int(np.argmax(feed))
    assert np.all(np.diff(feed[peak:]) <= 1e-12) and feed[-1] == pytest.approx(0.0, abs=1e-9)
    positions, _, _, _ = rig.commands()
    assert np.max(np.abs(positions[-1])) < 1e-6  # straight again at the entry point
    assert joint_steps(positions) <= 0.1
    assert_within_limits(rig)
    assert rig.call('reset').success
    rig.publish(s_bend_points())
    rig.wait_state('following')


def test_parameters_refused_with_a_reason(ros):
    rig = Rig(ros)
    node = rig.node
    refused = [
        Parameter('interpolation', value='cubic'),
        Parameter('frame_id', value=''),
        Parameter('feed_step', value=0.2),
        # The robot description is read-only: one truth, shared with the bridge.
        Parameter('robot.link_lengths', value=[0.2] * 4),
        Parameter('robot.joint_limits', value=[0.4]),
    ]
    for parameter in refused:
        result = node.set_parameters([parameter])[0]
        assert not result.successful and result.reason, parameter.name
    result = node.set_parameters([Parameter('step_period', value=0.0)])[0]
    assert not result.successful  # outside the descriptor's range
    assert node.get_parameter('interpolation').value == 'triangle'
    assert node.describe_parameter('step_period').floating_point_range[0].to_value == 10.0
    assert node.describe_parameter('robot.link_lengths').read_only
    # Geometry and frame cannot change while the body is out, the timing not while it moves.
    rig.publish(s_bend_points())
    rig.wait_state('following')
    for parameter in (Parameter('sampling_interval', value=0.004),
                      Parameter('frame_id', value='map'),
                      Parameter('max_body_deviation', value=0.2)):
        result = node.set_parameters([parameter])[0]
        assert not result.successful and 'cannot change while' in result.reason
    result = node.set_parameters([Parameter('step_period', value=0.005)])[0]
    assert not result.successful and 'while the body is moving' in result.reason
    assert rig.call('pause').success
    rig.wait_state('paused')
    assert node.set_parameters([Parameter('step_period', value=0.005),
                                Parameter('max_joint_speed', value=40.0),
                                Parameter('max_body_point_speed', value=8.0)])[0].successful
    assert rig.call('resume').success
    rig.wait_state('done')
    assert rig.call('retract').success
    rig.wait_state('idle')
    assert node.set_parameters([Parameter('sampling_interval', value=0.004)])[0].successful


def test_per_joint_limits_reach_the_commands(ros):
    # Joint 3 may bend 10 deg only, the others 30: the planner takes one limit per joint.
    limits = [math.radians(30.0)] * 6
    limits[2] = math.radians(10.0)
    rig = Rig(ros, **{'robot.joint_limits': limits})
    assert rig.node.session.config.joint_limits == pytest.approx(tuple(limits))
    rig.publish(s_bend_points())
    # The S-bend needs more than 10 deg at joint 3: followed within the limits and the
    # corridor, or stopped (blocked) where it cannot be; never beyond joint 3's own limit.
    wait_for(lambda: rig.status().get('message') in ('done', 'blocked'), 20.0,
             what='done or blocked')
    wait_for(lambda: len(rig.joints) >= int(rig.status()['commands']), 20.0,
             what='every command recorded')
    positions, _, _, _ = rig.commands()
    bend = bending(positions)
    assert len(bend) > 20 and np.all(bend <= np.array(limits) + 1e-9)
    assert bend[:, 2].max() > math.radians(5.0)
    assert bend[:, [0, 1, 3, 4, 5]].max() > math.radians(10.0) + 1e-3  # the others: 30


def test_invalid_start_parameters_refused(ros):
    with pytest.raises(DescriptionError, match='feed_stroke'):
        Planner(context=ros.context,
                parameter_overrides=[Parameter('robot.feed_stroke', value=3.0)])
    with pytest.raises(DescriptionError, match='joint_limits'):
        Planner(context=ros.context,
                parameter_overrides=[Parameter('robot.joint_limits', value=[1.6])])
    with pytest.raises(InvalidParameterValueException):
        Planner(context=ros.context,
                parameter_overrides=[Parameter('step_period', value=0.0)])
    assert PlannerConfig().check() == PlannerConfig()


def test_the_same_path_sent_again_and_again_changes_nothing(ros):
    rig = Rig(ros)
    points = s_bend_points()
    rig.publish(points)
    for count in (30, 60, 90):  # as a path_publisher with a publish_period would
        wait_for(lambda: len(rig.feed) > count, DEADLINE, what=f'{count} steps')
        rig.publish(points)
    status = rig.wait_state('done')
    rig.publish(points)
    wait_for(lambda: int(rig.status().get('paths_accepted', 0)) == 5, DEADLINE,
             what='path re-sent after done accepted')
    status = rig.status()
    assert status['message'] == 'done' and status['stop_reason'] == 'end of path'
    positions, _, feed, _ = rig.commands()
    expected, _ = offline_run(points)
    assert len(positions) == len(expected)
    np.testing.assert_allclose(positions, expected[:, :-1], atol=1e-9)
    np.testing.assert_allclose(feed, expected[:, -1], atol=1e-9)


def test_without_the_method_s_limits_the_commands_are_still_clamped(ros):
    # A corridor wide enough for the clamped plain method's drift (with the default one it is
    # stopped: test_planner_safety.py).
    rig = Rig(ros, use_joint_limits=False, max_tip_deviation=1.0, max_body_deviation=1.0)
    rig.publish(s_bend_points())
    status = rig.wait_state('done')
    assert_within_limits(rig)
    # The unlimited method bends 35.9 deg on R = 300 mm: reported, and clamped on output.
    assert math.degrees(float(status['max_bending_rad'])) == pytest.approx(35.92, abs=0.05)
    assert int(status['clamped_steps']) > 0 and status['level'] == DiagnosticStatus.WARN


def test_a_volatile_publisher_s_path_is_followed_and_a_latched_one_counts_once(ros):
    # What `ros2 topic pub` and most planners use: reliable, volatile.
    rig = Rig(ros)
    volatile = ros.publisher(Path, f'{rig.ns}/path', VOLATILE_PATH)
    ros.wait_for_subscribers(volatile)
    volatile.publish(path_msg(s_bend_points()))
    status = rig.wait_state('done')
    assert status['stop_reason'] == 'end of path' and int(status['paths_accepted']) == 1
    expected, _ = offline_run(s_bend_points())
    positions, _, _, _ = rig.commands()
    np.testing.assert_allclose(positions, expected[:, :-1], atol=1e-12)
    # A latched publisher reaches both subscriptions: its message still counts once.
    rig.publish(s_bend_points())
    wait_for(lambda: int(rig.status().get('paths_accepted', 0)) >= 2, DEADLINE,
             what='the latched path')
    # A marker after it (rejected: it does not pass the tip): by then both deliveries of the
    # latched message have been handled, and only one was counted.
    volatile.publish(path_msg([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]))
    status = rig.wait_rejected(1)
    assert int(status['paths_accepted']) == 2


def test_a_path_over_max_path_poses_is_rejected_and_a_large_one_followed(ros):
    rig = Rig(ros, max_path_poses=100_000)
    ideal = s_bend()
    dense = np.asarray(ideal.resample(ideal.length / 99_999).points)
    assert len(dense) == 100_000
    too_many = np.vstack([dense, dense[-1] + [[1e-5, 0.0, 0.0]]])
    rig.publish(too_many)
    status = rig.wait_rejected(1)
    assert 'path has 100001 poses, more than max_path_poses (100000)' in \
        status['last_rejected_path']
    assert status['message'] == 'idle' and len(rig.joints) == 0
    rig.publish(dense)
    status = rig.wait_state('done')
    expected, _ = offline_run(dense)
    positions, _, _, _ = rig.commands()
    np.testing.assert_allclose(positions, expected[:, :-1], atol=1e-12)


def test_the_forecast_on_diagnostics_and_markers_and_infeasible_paths_rejected(ros):
    rig = Rig(ros)
    u_turn = hard_paths.u_turn().resample(0.005).points
    rig.publish(u_turn)
    wait_for(lambda: 'forecast' in rig.status(), DEADLINE, what='the forecast')
    forecast = rig.status()
    assert forecast['forecast_followable'] == 'false'
    assert forecast['forecast_stop_reason'].startswith('blocked: ')
    status = rig.wait_state('blocked')
    # The follow did what the preview said.
    assert float(status['blocked_arc_length_m']) == pytest.approx(
        float(forecast['forecast_followable_to_m']), abs=1e-6)
    assert status['forecast_stop_reason'] == f"blocked: {status['blocked_bound']}"

    def forecast_markers():
        for msg in reversed(rig.markers.messages):
            named = {m.ns: m for m in msg.markers}
            if 'forecast_blocked' in named and named['forecast_blocked'].points:
                return named
        return None
    named = wait_for(forecast_markers, DEADLINE, what='forecast markers')
    followable = np.array([[p.x, p.y, p.z] for p in named['forecast_followable'].points])
    assert len(followable) > 10
    blocked = named['forecast_blocked'].points[0]
    assert blocked.x >= followable[:, 0].max() - 0.02
    assert named['forecast_followable'].color.g > named['forecast_blocked'].color.g
    # Reject mode: the same path is refused up front, nothing moves.
    strict = Rig(ros, infeasible_path='reject')
    strict.publish(u_turn)
    status = strict.wait_rejected(1)
    assert 'not followable' in status['last_rejected_path']
    assert status['message'] == 'idle' and len(strict.joints) == 0


class _Logged:
    """A stand-in for the node's logger: keeps what was logged as an error."""

    def __init__(self):
        self.errors = []

    def error(self, message, **_):
        self.errors.append(message)


def test_an_unexpected_failure_is_logged_with_its_traceback():
    logger = _Logged()
    node = types.SimpleNamespace(get_logger=lambda: logger)

    def failing():
        raise RuntimeError('not the path')

    try:
        failing()
    except RuntimeError as error:
        Planner._on_path_error(node, error)
    assert logger.errors[0].startswith('path thread: RuntimeError: not the path\n')
    assert 'Traceback' in logger.errors[0] and 'in failing' in logger.errors[0]
    # A failed step: logged once, with the session's traceback.
    stats = Stats(error='step failed: RuntimeError: x', error_traceback='Traceback ...',
                  errors=1)
    node = types.SimpleNamespace(get_logger=lambda: logger, _session=types.SimpleNamespace(
        stats=stats), _blocks_logged=(None, 0), _errors_logged=(None, 0))
    Planner._log_stops(node)
    Planner._log_stops(node)
    assert logger.errors[1:] == ['step failed: RuntimeError: x\nTraceback ...']
