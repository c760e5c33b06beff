"""
hardware_bridge end to end in mock-CAN mode, in-process and as the installed executable.

In-process with the fixture `ros`; as a subprocess with the installed mock.yaml.

Stated tolerances (mock: drive lag 20 ms, encoders every 50 ms, 14-bit encoders):
- following a 0.5 Hz, 0.2 rad sine: |measured - command| <= 0.15 rad (rms <= 0.05 rad) once
  the measurement is aligned by its delay (fitted, <= 0.15 s: drive lag + encoder period +
  publish timer; compared at the publish stamps, what is left is the encoder sample's age
  and thread scheduling: typically 0.004-0.02 rad on a quiet 2-core machine, 0.1 rad when
  it does four times the work it has cores for);
- at rest after the last command: within 2 encoder counts (0.8 mrad) of it;
- joint_states every 50 ms: the configured period (within a factor of 2: how closely it is
  held is speed, measured by the bench).
"""

import itertools
import math
import re
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_support import installed_config, NodeProcess, SimulatedRobot, socketcan_available
from ros_support import wait_for
from sensor_msgs.msg import JointState
from snake_path_follower.hardware.bus_config import BusConfig
from snake_path_follower.hardware.drive_master import IDLE
from snake_path_follower.hardware.mock_robot import MockRobot
from snake_path_follower.nodes.conversions import stamp_seconds
from snake_path_follower.nodes.hardware_bridge import HardwareBridge
from snake_path_follower.nodes.robot_parameters import LATCHED_DESCRIPTION
from snake_path_follower.robot_description import ENTRIES as ROBOT_ENTRIES, RobotDescription
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

NAMES = [f'joint_{i}_{a}' for i in range(1, 7) for a in ('pitch', 'yaw')]
# The robot's YAML with the mock overlay, as the README starts the bridge in mock mode.
MOCK = [installed_config('robot.yaml'), installed_config('mock.yaml')]
_channels = itertools.count()


@pytest.fixture
def bridges(ros):
    """
    Start in-process bridges, each with a simulated robot on a virtual channel of its own.

    Unit-level: bridge and simulation share this process. The installed executables below
    run them as on a robot, in two processes on a udp_multicast bus.
    """
    started = []

    def start(**overrides):
        settings = {'interface': 'virtual', 'channel': f'bridge_{next(_channels)}',
                    **overrides}
        robot = MockRobot(BusConfig.from_dict(settings)).start()
        # Robot entries are the bridge's robot.* parameters (the robot description).
        node = HardwareBridge(context=ros.context, parameter_overrides=[
            Parameter(f'robot.{k}' if k in ROBOT_ENTRIES else k, value=v)
            for k, v in {'auto_enable': True, **settings}.items() if not k.startswith('mock_')])
        started.append((node, robot))
        ros.add_node(node)
        wait_for(lambda: node.master.snapshot().motion_allowed, 10.0, what='drives enabled')
        return node, robot
    yield start
    for node, robot in started:
        ros.remove_node(node)
        node.destroy_node()
        robot.stop()


def status(recording, name):
    """Latest DiagnosticStatus called `name` (or None)."""
    for msg in reversed(recording.messages):
        for item in msg.status:
            if item.name == name:
                return item
    return None


def values(item):
    return {kv.key: kv.value for kv in item.values}


def joint_command(ros, positions, velocities=None, names=None):
    msg = JointState()
    msg.header.stamp = ros.node.get_clock().now().to_msg()
    msg.name = list(names or NAMES)
    msg.position = [float(p) for p in positions]
    msg.velocity = [float(v) for v in (velocities if velocities is not None else [])]
    return msg


class CommandStream:
    """Publishes a commanded trajectory q(t) from a harness timer, as the planner would."""

    def __init__(self, ros, trajectory, period=0.05, feed=None):
        self.ros, self.trajectory, self.period, self.feed = ros, trajectory, period, feed
        self.joints = ros.publisher(JointState, 'joint_commands')
        self.feeds = ros.publisher(JointState, 'feed_command')
        ros.wait_for_subscribers(self.joints)
        ros.wait_for_subscribers(self.feeds)
        self.start = time.monotonic()
        self.sent = 0
        self.timer = ros.node.create_timer(period, self._publish)

    def _publish(self):
        t = time.monotonic() - self.start + self.period  # position to reach one period on
        q = self.trajectory(t)
        velocity = (q - self.trajectory(t - self.period)) / self.period
        self.joints.publish(joint_command(self.ros, q, velocity))
        if self.feed is not None:
            x = self.feed(t)
            msg = joint_command(self.ros, [x], [(x - self.feed(t - self.period)) / self.period],
                                ['feed'])
            self.feeds.publish(msg)
        self.sent += 1

    def stop(self):
        self.ros.node.destroy_timer(self.timer)


def mean_period(arrivals):
    """Mean period as the slope of arrival time over message index (least squares)."""
    return float(np.polyfit(np.arange(len(arrivals)), arrivals, 1)[0])


def sine(t):
    q = np.zeros(12)
    wave = 0.2 * math.sin(math.pi * t)  # 0.5 Hz
    q[0], q[5], q[10] = wave, -wave, 0.5 * wave  # pitch 1, yaw 3, pitch 6
    return q


def test_measured_joint_states_follow_the_commands_every_50_ms(settled_heap, ros, bridges):
    states = ros.record(JointState, 'joint_states')
    # This test is about tracking: stale timeouts with room for a busy 2-core test machine
    # (the mock runs in this process); the fault tests below use the defaults.
    bridge, _ = bridges(heartbeat_timeout=0.2, encoder_timeout=0.2, drive_timeout=0.2)
    stream = CommandStream(ros, lambda t: sine(max(t, 0.0)), feed=lambda t: 0.02 * max(t, 0.0))
    wait_for(lambda: stream.sent >= 50, 10.0, what='2.5 s of commands')
    stream.stop()
    start = stream.start
    messages = states.messages
    arrivals = np.array(states.arrival_times)
    # when the bridge published each message, on this clock (stamps are the bridge's ROS
    # time, the same clock as the harness node's): no transport jitter in the comparison
    offset = time.monotonic() - ros.node.get_clock().now().nanoseconds * 1e-9
    published = np.array([stamp_seconds(m.header.stamp) + offset for m in messages])
    measured = np.array([m.position for m in messages])
    assert list(messages[-1].name) == NAMES + ['feed']
    moving = (published > start + 0.5) & (published < start + 2.4)
    errors = {}
    for delay in np.arange(0.0, 0.155, 0.005):
        expected = np.array([sine(t - start - delay) for t in published[moving]])
        errors[delay] = measured[moving, :12] - expected
    delay = min(errors, key=lambda d: np.sqrt(np.mean(errors[d] ** 2)))
    worst, rms = np.max(np.abs(errors[delay])), np.sqrt(np.mean(errors[delay][:, 0] ** 2))
    print(f'tracking: max error {worst:.4f} rad, rms (joint 1 pitch) {rms:.4f} rad with the '
          f'measurement {delay * 1e3:.0f} ms behind the command')
    # Generous for a machine doing twice the work it has cores for, where this process (the
    # bridge, the simulated robot and the harness share it) can stall for 100-200 ms: what
    # fails is a bridge that does not follow (an error of the order of the 0.2 rad amplitude).
    # The tracking figures of a healthy run are the demo's and the bench's.
    assert worst <= 0.15 and rms <= 0.05
    feed = measured[moving, 12]
    assert np.allclose(feed, 0.02 * (published[moving] - start - delay), atol=2e-3)
    # period of joint_states: as published (stamps); arrival adds this busy process's own
    # scheduling to the jitter, reported beside it
    periods = np.diff(published[published > start])
    mean, p99 = mean_period(published[published > start]), np.percentile(
        np.abs(periods - 0.05), 99)
    arrival_p99 = np.percentile(np.abs(np.diff(arrivals[arrivals > start]) - 0.05), 99)
    print(f'joint_states arrival p99 jitter {arrival_p99 * 1e3:.2f} ms')
    print(f'joint_states period: mean {mean * 1e3:.2f} ms, p99 jitter {p99 * 1e3:.2f} ms '
          f'({len(periods)} periods)')
    # The configured period, not another rate: the bridge's timer runs at it, and the messages
    # never come faster. How closely a busy machine holds it (a mean above it, the jitter) is
    # the machine's speed, measured by the bench.
    assert bridge._state_timer.timer_period_ns == 50_000_000
    assert mean >= 0.9 * 0.05
    # at rest after the last command: measured settles on the last setpoint (2 encoder counts)
    wait_for(lambda: np.max(np.abs(np.array(states.last().position[:12])
                                   - bridge.generator.position)) <= 2 / 2607.6
             and np.max(np.abs(states.last().velocity[:12])) == 0.0, 2.0,
             what='joints at rest on the last setpoint')


def test_malformed_commands_are_rejected_and_nothing_moves(ros, bridges):
    diagnostics = ros.record(DiagnosticArray, 'diagnostics')
    states = ros.record(JointState, 'joint_states')
    bridge, _ = bridges()
    publisher = ros.publisher(JointState, 'joint_commands')
    ros.wait_for_subscribers(publisher)
    bad = [
        (joint_command(ros, [0.1] * 12, names=NAMES[:-1] + ['joint_7_yaw']), 'unknown joint'),
        (joint_command(ros, [0.1] * 11), '12 names but 11 positions'),
        (joint_command(ros, [0.1] * 11 + [math.nan]), 'finite'),
    ]
    for count, (msg, reason) in enumerate(bad, start=1):
        publisher.publish(msg)
        wait_for(lambda c=count: bridge._rejected >= c, 2.0, what=f'rejection: {reason}')
        item = wait_for(lambda c=count: (lambda s: s if s and values(s)['rejected_commands']
                                         == str(c) else None)(
            status(diagnostics, 'hardware_bridge: bridge')), 2.0, what='diagnostics update')
        assert reason in values(item)['last_rejection']
    wait_for(lambda: len(states) > 5, 2.0, what='joint_states')
    assert np.all(np.abs(np.array(states.last().position)) < 1e-3)
    assert bridge.generator.status().joint_command_age is None  # no segment was started


@pytest.mark.parametrize('fault, node_id, name, message', [
    ('stop_heartbeat', 7, 'hardware_bridge: drive cable_3_0', 'heartbeat lost'),
    ('silence_encoder', 34, 'hardware_bridge: encoder joint_2', 'no TPDO'),
    ('inject_fault', 19, 'hardware_bridge: drive feed', 'FAULT'),
])
def test_faults_give_diagnostics_error_and_hold_then_recover(ros, bridges, fault, node_id, name,
                                                             message):
    diagnostics = ros.record(DiagnosticArray, 'diagnostics')
    states = ros.record(JointState, 'joint_states')
    bridge, robot = bridges()
    stream = CommandStream(ros, lambda t: sine(max(t, 0.0)) * min(t, 1.0))
    wait_for(lambda: abs(states.last().position[0]) > 0.02 if len(states) else False, 3.0,
             what='joints moving')
    injected = time.monotonic()
    getattr(robot, fault)(node_id)

    def error_reported():
        item = status(diagnostics, name)
        return item is not None and item.level == DiagnosticStatus.ERROR and message in \
            item.message
    wait_for(error_reported, 1.0, what=f'{name} ERROR ({message})')
    took = time.monotonic() - injected
    print(f'{fault}: diagnostics ERROR after {took * 1e3:.0f} ms')
    # Detection within the timeout plus one control period is proven on simulated time
    # (test_can_protocol.py); here, in real time on a possibly busy machine, only that the
    # ERROR reaches diagnostics promptly.
    assert took <= 1.0, took
    bridge_status = status(diagnostics, 'hardware_bridge: bridge')
    assert bridge_status.level == DiagnosticStatus.ERROR
    # hold: the setpoints stand still although commands keep coming
    held = bridge.generator.counts()
    count = stream.sent
    wait_for(lambda: stream.sent >= count + 4, 2.0, what='more commands')
    assert np.array_equal(bridge.generator.counts(), held)
    assert not bridge.master.snapshot().motion_allowed
    if fault == 'inject_fault':
        response = ros.call(SetBool, '/hardware_bridge/enable', SetBool.Request(data=True))
        assert response.success, response.message
    else:
        robot.restore(node_id)
    wait_for(lambda: (lambda s: s is not None and s.level == DiagnosticStatus.OK)(
        status(diagnostics, name)), 2.0, what=f'{name} OK again')
    wait_for(lambda: not np.array_equal(bridge.generator.counts(), held), 2.0,
             what='following again')
    stream.stop()


def test_command_timeout_holds_and_services(ros, bridges):
    diagnostics = ros.record(DiagnosticArray, 'diagnostics')
    bridge, _ = bridges(command_timeout=0.2)
    publisher = ros.publisher(JointState, 'joint_commands')
    ros.wait_for_subscribers(publisher)
    q = np.zeros(12)
    q[2] = 0.02  # within zero_tolerance (0.035 rad): a small offset ~/zero may take out
    publisher.publish(joint_command(ros, q, np.zeros(12)))
    wait_for(lambda: abs(bridge.generator.position[2] - 0.02) < 1e-6, 2.0, what='command done')
    wait_for(lambda: bridge.master.snapshot().hold_reason == IDLE, 1.0,
             what='hold after command_timeout')
    response = ros.call(Trigger, '/hardware_bridge/quick_stop')
    assert response.success
    wait_for(lambda: all(s == 'SWITCH ON DISABLED' for s in bridge.master.snapshot().drive_state),
             1.0, what='quick stop: drives switch on disabled')
    wait_for(lambda: (lambda s: s is not None and values(s)['state'] == 'SWITCH ON DISABLED')(
        status(diagnostics, 'hardware_bridge: drive feed')), 2.0, what='drive state reported')
    response = ros.call(SetBool, '/hardware_bridge/enable', SetBool.Request(data=True))
    assert response.success, response.message
    # zero at the current pose: it becomes the straight pose (joint 2 pitch was 0.02 rad)
    response = ros.call(Trigger, '/hardware_bridge/zero')
    assert response.success, response.message
    wait_for(lambda: np.max(np.abs(bridge.master.snapshot().joint_positions)) <= 1 / 2607.6,
             1.0, what='encoders read zero (within a count) after zeroing')
    assert np.allclose(bridge.generator.position, 0.0)
    response = ros.call(SetBool, '/hardware_bridge/enable', SetBool.Request(data=False))
    assert response.success and 'disabled' in response.message


def test_installed_executables_bridge_and_simulated_robot_in_two_processes(ros):
    """As in mock mode on a robot's computer: mock_robot and the bridge on udp_multicast."""
    states = ros.record(JointState, 'joint_states')
    diagnostics = ros.record(DiagnosticArray, 'diagnostics')
    with SimulatedRobot() as simulated:
        robot, process = simulated.robot, simulated.bridge
        wait_for(lambda: (lambda s: s is not None and s.level != DiagnosticStatus.ERROR
                          and values(s)['motion_allowed'] == 'true')(
            status(diagnostics, 'hardware_bridge: bridge')), 30.0,
            what=f'bridge up and enabled by itself\n{process.output()}\n{robot.output()}')
        assert 'CAN udp_multicast:239.74.163.2' in process.output()
        statuses = {s.name for s in diagnostics.last().status}
        assert len([s for s in statuses if s.startswith('hardware_bridge: drive')]) == 19
        assert len([s for s in statuses if s.startswith('hardware_bridge: encoder')]) == 6
        stream = CommandStream(ros, lambda t: sine(max(t, 0.0)))
        wait_for(lambda: len(states) > 60, 10.0, what='60 joint_states')
        wait_for(lambda: abs(states.last().position[0]) > 0.05, 3.0, what='joint 1 moving')
        stream.stop()
        # as published by the other process (its stamps), not as this process got round
        # to receiving them
        arrivals = np.array([stamp_seconds(m.header.stamp) for m in states.messages[-60:]])
        periods = np.diff(arrivals)
        mean = mean_period(arrivals)
        print(f'subprocess joint_states: mean {mean * 1e3:.2f} ms, p99 jitter '
              f'{np.percentile(np.abs(periods - 0.05), 99) * 1e3:.2f} ms')
        # the configured period, not another rate (how closely: the bench's to measure)
        assert 0.5 * 0.05 <= mean <= 2.0 * 0.05
        # a fault injected into the other process from outside it, by topic
        inject = ros.publisher(String, 'mock_robot/inject')
        ros.wait_for_subscribers(inject)
        inject.publish(String(data='stop_heartbeat 7'))
        wait_for(lambda: (lambda s: s is not None and s.level == DiagnosticStatus.ERROR
                          and 'heartbeat lost' in s.message)(
            status(diagnostics, 'hardware_bridge: drive cable_3_0')), 10.0,
            what='the bridge to see the injected fault')
        inject.publish(String(data='restore 7'))
        wait_for(lambda: (lambda s: s is not None and s.level == DiagnosticStatus.OK)(
            status(diagnostics, 'hardware_bridge: drive cable_3_0')), 10.0,
            what='the drive back after restore')
        inject.publish(String(data='inject_fault 99'))  # no such node: refused, logged
        wait_for(lambda: 'no drive 99' in robot.output(), 10.0, what='the refusal logged')
        # an encoder module has no CiA 402 fault: refused (it used to raise in the robot)
        inject.publish(String(data='inject_fault 33'))
        wait_for(lambda: 'no drive 33' in robot.output(), 10.0, what='the refusal logged')
        assert process.alive() and robot.alive()
    assert process.process.returncode == 0, process.output()
    assert robot.process.returncode == 0, robot.output()


@pytest.mark.skipif(socketcan_available(), reason='this machine has SocketCAN: can0 may exist')
def test_robot_config_without_socketcan_exits_with_the_reason():
    with NodeProcess('hardware_bridge', [installed_config('robot.yaml')]) as process:
        wait_for(lambda: not process.alive(), 20.0, what='exit without SocketCAN')
        assert process.process.returncode == 1
        assert "cannot open socketcan channel 'can0'" in process.output()


def test_invalid_parameters_exit_with_the_reason():
    with NodeProcess('hardware_bridge', MOCK, {'control_period': 0.0123456}) as process:
        wait_for(lambda: not process.alive(), 20.0, what='exit on invalid parameters')
        assert process.process.returncode == 1
        assert 'invalid parameters: control_period' in process.output()


def test_zero_at_a_bend_is_refused_with_the_measured_angles(ros, bridges):
    # Tried as a new user would: zero at a 0.3 rad bend, then command 0.5 rad. Zeroing there
    # would take the bend as straight and drive the joint 0.3 rad past its limit.
    bridge, _ = bridges()
    # A held command, sent again every 50 ms as a planner's stream is (a single command
    # would time out before a busy machine has moved the joint all the way).
    q = np.zeros(12)
    stream = CommandStream(ros, lambda t: q.copy())
    try:
        q[1] = 0.3  # joint 1 yaw
        wait_for(lambda: abs(bridge.master.snapshot().joint_positions[1] - 0.3) < 2e-3, 20.0,
                 what='joint 1 at 0.3 rad')
        response = ros.call(Trigger, '/hardware_bridge/zero')
        assert not response.success
        assert re.search(r'joint 1: pitch 0\.0000, yaw 0\.(29|30)\d\d \(bending',
                         response.message), response.message
        assert 'straighten the snake first' in response.message
        # The zero was kept: 0.5 rad commanded is 0.5 rad measured, within the 0.524 rad
        # limit (a zero taken at the bend would have put the joint at 0.8 rad).
        q[1] = 0.5
        wait_for(lambda: abs(bridge.master.snapshot().joint_positions[1] - 0.5) < 2e-3, 20.0,
                 what='joint 1 at 0.5 rad')
        assert bridge.master.snapshot().joint_positions[1] <= bridge.config.joint_limits[0]
        # Straight again (within zero_tolerance): zeroing is allowed.
        q[:] = 0.0
        wait_for(lambda: np.max(np.abs(bridge.master.snapshot().joint_positions)) < 2e-3,
                 20.0, what='straight')
    finally:
        stream.stop()
    assert ros.call(Trigger, '/hardware_bridge/zero').success


def test_bridge_publishes_its_robot_description_latched(ros, bridges):
    bridge, robot = bridges(joint_limits=[0.5, 0.5, 0.2, 0.5, 0.5, 0.5])
    # Subscribed after the bridge published: latched, it still arrives.
    descriptions = ros.record(String, 'robot_description', LATCHED_DESCRIPTION)
    wait_for(lambda: len(descriptions) > 0, 5.0, what='robot_description')
    published = RobotDescription.from_json(descriptions.last().data)
    assert published == bridge.config.robot and published.joint_limits[2] == 0.2
    assert robot.config.robot == published  # the simulated robot: the same description
