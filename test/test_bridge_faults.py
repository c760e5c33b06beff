"""
The fault table and the event log as a user sees them: the installed executables in mock mode.

mock_robot and hardware_bridge run as two processes on a udp_multicast bus (config/mock.yaml);
faults come in by the `mock_robot/inject` topic, as an operator would inject them. What is
judged is what ROS shows (diagnostics, ~/enable's answers) and what the bridge logs; the timing
of the detection is the CAN tests' (test_can_faults.py), here only that it comes promptly.
"""

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import pytest
from ros_support import SimulatedRobot, wait_for
from sensor_msgs.msg import JointState
from snake_path_follower.nodes.mock_robot import parse_injection
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

BRIDGE = 'hardware_bridge: bridge'


def _status(msg, name):
    return next((s for s in msg.status if s.name == name), None)


def _latest(recording, name):
    for msg in reversed(recording.messages):
        item = _status(msg, name)
        if item is not None:
            return item
    return None


def _values(item):
    return {kv.key: kv.value for kv in item.values}


@pytest.fixture
def robot_and_bridge(ros):
    with SimulatedRobot() as simulated:
        robot, bridge = simulated.robot, simulated.bridge
        diagnostics = ros.record(DiagnosticArray, 'diagnostics')
        try:
            wait_for(lambda: (lambda s: s is not None
                              and _values(s)['motion_allowed'] == 'true')(
                _latest(diagnostics, BRIDGE)), 30.0, what='bridge enabled')
        except AssertionError as error:
            last = _latest(diagnostics, BRIDGE)
            raise AssertionError(f'{error}; last bridge status: '
                                 f'{None if last is None else last.message}\n'
                                 f'{bridge.output()}\n{robot.output()}') from None
        inject = ros.publisher(String, 'mock_robot/inject')
        ros.wait_for_subscribers(inject)
        yield robot, bridge, diagnostics, inject


def test_idle_is_ok_and_diagnostics_come_at_most_twice_a_second(ros, robot_and_bridge):
    _, bridge, diagnostics, _ = robot_and_bridge
    time.sleep(1.0)  # past the start-up changes
    count = len(diagnostics)
    start = time.monotonic()
    time.sleep(4.0)
    elapsed = time.monotonic() - start
    bridge_statuses = [_status(m, BRIDGE) for m in diagnostics.messages[count:]]
    bridge_statuses = [s for s in bridge_statuses if s is not None]  # not mock_robot's
    rate = len(bridge_statuses) / elapsed
    # every 0.5 s, plus one per change: none when idle, unless the loaded machine starves the
    # simulated robot (its real silences are reported, each a change)
    changes = sum(1 for a, b in zip(bridge_statuses, bridge_statuses[1:])
                  if (a.level, a.message) != (b.level, b.message))
    print(f'idle bridge diagnostics: {rate:.2f} messages/s, {changes} changes')
    assert len(bridge_statuses) <= 2.0 * elapsed + 1 + changes
    healthy = [s for s in bridge_statuses if not _values(s)['unhealthy_nodes']]
    assert healthy and all(s.level == DiagnosticStatus.OK and 'idle' in s.message
                           for s in healthy), [(s.level, s.message) for s in healthy]


def test_a_lost_node_is_an_error_enable_says_what_blocks_and_every_event_is_logged(
        ros, robot_and_bridge):
    robot, bridge, diagnostics, inject = robot_and_bridge
    injected = time.monotonic()
    inject.publish(String(data='stop_heartbeat 7'))
    drive = 'hardware_bridge: drive cable_3_0'
    wait_for(lambda: (lambda s: s is not None and s.level == DiagnosticStatus.ERROR
                      and 'heartbeat lost' in s.message)(_latest(diagnostics, drive)), 5.0,
             what='cable_3_0 ERROR heartbeat lost')
    print(f'heartbeat lost: ERROR on diagnostics {1e3 * (time.monotonic() - injected):.0f} ms '
          'after the injection was published')
    item = _latest(diagnostics, BRIDGE)
    assert item.level == DiagnosticStatus.ERROR and 'cable_3_0' in item.message
    response = ros.call(SetBool, '/hardware_bridge/enable', SetBool.Request(data=True))
    assert not response.success
    assert 'cable_3_0: stale: heartbeat lost' in response.message, response.message
    time.sleep(1.0)  # the fault lasts: logged once, not every cycle
    # (a loaded machine may starve mock_robot's heartbeat thread: all its nodes go silent for
    # real, reported on lines of their own; this node's injected loss is one line)
    assert bridge.output().count('cable_3_0 (node 7) stale: heartbeat lost') == 1, \
        bridge.output()
    inject.publish(String(data='restore 7'))
    wait_for(lambda: (lambda s: s is not None and s.level == DiagnosticStatus.OK)(
        _latest(diagnostics, BRIDGE)), 5.0, what='bridge OK again')
    response = ros.call(SetBool, '/hardware_bridge/enable', SetBool.Request(data=True))
    assert response.success, response.message
    # a drive fault: ERROR until ~/enable resets it, which then answers success
    inject.publish(String(data='inject_fault 19 0x2310'))
    feed = 'hardware_bridge: drive feed'
    wait_for(lambda: (lambda s: s is not None and s.level == DiagnosticStatus.ERROR
                      and 'FAULT' in s.message)(_latest(diagnostics, feed)),
             5.0, what='feed drive ERROR FAULT')
    response = ros.call(SetBool, '/hardware_bridge/enable', SetBool.Request(data=True))
    assert response.success, response.message
    assert ros.call(Trigger, '/hardware_bridge/quick_stop').success
    wait_for(lambda: 'quick stop' in bridge.output(), 5.0, what='quick stop logged')
    response = ros.call(SetBool, '/hardware_bridge/enable', SetBool.Request(data=True))
    assert response.success, response.message
    assert ros.call(SetBool, '/hardware_bridge/enable', SetBool.Request(data=False)).success
    code = bridge.stop()
    output = bridge.output()
    assert code == 0, output
    for event in ('enable: fault reset and enable every drive', 'all 19 drives OPERATION ENABLED',
                  'cable_3_0 (node 7) stale: heartbeat lost: holding every drive',
                  'cable_3_0 (node 7) back', 'feed (node 19) fault',
                  'quick stop: every drive stops', 'disable: every drive',
                  'shutdown: SHUTDOWN (power stage off) sent to every drive (19)'):
        assert event in output, f'{event!r} not logged:\n{output}'
    assert output.count('\n') < 150, f'too many log lines for a few events:\n{output}'


def test_absurd_command_velocities_move_nothing_past_the_command(ros, robot_and_bridge):
    """The issue's case on ROS: feed 0.05 m at +1000 m/s went to 0.365 m, then stuck."""
    _, _, diagnostics, _ = robot_and_bridge
    states = ros.record(JointState, 'joint_states')
    feed = ros.publisher(JointState, 'feed_command')
    ros.wait_for_subscribers(feed)

    wanted = {}

    def command():
        # Sent again every 0.1 s, as a planner's stream is: a single command would time out
        # (command_timeout 0.5 s) before a busy machine has moved the feed all the way.
        if wanted:
            msg = JointState(name=['feed'], position=[wanted['position']],
                             velocity=[wanted['velocity']])
            msg.header.stamp = ros.node.get_clock().now().to_msg()
            feed.publish(msg)

    timer = ros.node.create_timer(0.1, command)
    try:
        wanted.update(position=0.05, velocity=1000.0)
        wait_for(lambda: len(states) and abs(states.last().position[-1] - 0.05) < 1e-4, 20.0,
                 what='feed at 0.05 m')
        settled = len(states)
        wait_for(lambda: len(states) >= settled + 20, 20.0, what='1 s of joint_states more')
        assert max(m.position[-1] for m in states.messages) <= 0.05 + 1e-4
        wanted.update(position=0.0, velocity=-100.0)
        wait_for(lambda: abs(states.last().position[-1]) < 1e-4, 20.0, what='feed back at 0')
        assert min(m.position[-1] for m in states.messages) >= -1e-4
    finally:
        ros.node.destroy_timer(timer)
    wait_for(lambda: (lambda s: s is not None and int(
        _values(s)['clamped_command_velocity']) >= 2)(_latest(diagnostics, BRIDGE)),
        3.0, what='both clamps reported')


@pytest.mark.parametrize('text, reason', [
    ('inject_fault 33', 'no drive 33'),          # an encoder module: no CiA 402 fault
    ('silence_encoder 7', 'no encoder 7'),       # a drive has no encoder TPDO
    ('stop_heartbeat 99', 'no node 99'),
    ('reboot', 'takes 1 to 1'),
    ('inject_fault 5 0x10000', 'EMCY code'),
    ('explode 5', 'unknown command'),
])
def test_fault_commands_that_cannot_apply_are_refused_with_the_reason(text, reason):
    ids = {'drive': {1, 5, 7, 19}, 'encoder': {33, 34}}
    with pytest.raises(ValueError, match=reason):
        parse_injection(text, ids)
    assert parse_injection('inject_fault 5 0x2310', ids) == ('inject_fault', [5, 0x2310])
    assert parse_injection('reboot 33', ids) == ('reboot', [33])
