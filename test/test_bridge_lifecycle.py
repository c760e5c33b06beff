"""
The managed bridge over the real lifecycle services, as `ros2 lifecycle set` drives it.

The installed hardware_bridge (autostart false) and the simulated robot run as processes of
their own on a udp_multicast bus (ros_support.SimulatedRobot); the test calls
/hardware_bridge/change_state and get_state (lifecycle_msgs). What the simulated robot says on
`diagnostics` (`mock_robot: robot`: its SYNC count and its drives' CiA 402 states) shows what
reached the drives; the bridge's own status says its lifecycle state.
"""


from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
import pytest
from ros_support import installed_config, NodeProcess, SimulatedRobot, socketcan_available
from ros_support import wait_for
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool

BRIDGE = 'hardware_bridge: bridge'
ROBOT = 'mock_robot: robot'
NAMES = [f'joint_{i}_{a}' for i in range(1, 7) for a in ('pitch', 'yaw')]
TRANSITIONS = {'configure': Transition.TRANSITION_CONFIGURE,
               'activate': Transition.TRANSITION_ACTIVATE,
               'deactivate': Transition.TRANSITION_DEACTIVATE,
               'cleanup': Transition.TRANSITION_CLEANUP,
               'unconfigured_shutdown': Transition.TRANSITION_UNCONFIGURED_SHUTDOWN,
               'inactive_shutdown': Transition.TRANSITION_INACTIVE_SHUTDOWN,
               'active_shutdown': Transition.TRANSITION_ACTIVE_SHUTDOWN}


def _values(item):
    return {kv.key: kv.value for kv in item.values}


def _latest(recording, name, since=0):
    """Values of the latest status `name` among the messages from index `since` on."""
    for msg in reversed(recording.messages[since:]):
        for item in msg.status:
            if item.name == name:
                return {**_values(item), '_message': item.message, '_level': item.level}
    return None


class Managed:
    """The bridge process, its lifecycle services and what diagnostics say."""

    def __init__(self, ros, simulated, diagnostics):
        self.ros, self.simulated, self.diagnostics = ros, simulated, diagnostics
        self.bridge = simulated.bridge

    def state(self):
        return self.ros.call(GetState, '/hardware_bridge/get_state',
                             timeout=20.0).current_state.label

    def change(self, transition):
        request = ChangeState.Request(transition=Transition(id=TRANSITIONS[transition]))
        # configure takes SDO round trips to 25 nodes: generous on a busy machine
        return self.ros.call(ChangeState, '/hardware_bridge/change_state', request,
                             timeout=30.0).success

    def go(self, transition, goal):
        """Take `transition`; check the state it ends in, by service and on diagnostics."""
        assert self.change(transition), f'{transition} failed:\n{self.bridge.output()}'
        assert self.state() == goal
        return self.wait_status(lambda v: v['lifecycle_state'] == goal, f'bridge {goal}')

    def wait_status(self, predicate, what, name=BRIDGE, since=0, timeout=20.0):
        """Wait for a status `name` (from message `since` on) whose values satisfy predicate."""
        try:
            return wait_for(lambda: (lambda v: v if v is not None and predicate(v) else None)(
                _latest(self.diagnostics, name, since)), timeout, what=what)
        except AssertionError as error:
            raise AssertionError(f'{error}; last: {_latest(self.diagnostics, name)}\n'
                                 f'{self.bridge.output()}') from None

    def robot_after_now(self, predicate, what):
        """Wait for a simulated-robot status published after now (every 2 s) to satisfy it."""
        return self.wait_status(predicate, what, name=ROBOT, since=len(self.diagnostics))

    def drives_disabled(self):
        return self.robot_after_now(lambda v: v['enabled_drives'] == '0',
                                    'no simulated drive OPERATION ENABLED')


@pytest.fixture
def managed(ros):
    diagnostics = ros.record(DiagnosticArray, 'diagnostics')
    with SimulatedRobot(bridge_parameters={'autostart': False}) as simulated:
        managed = Managed(ros, simulated, diagnostics)
        managed.wait_status(lambda v: v['lifecycle_state'] == 'unconfigured',
                            'bridge unconfigured')
        yield managed


def test_transitions_in_both_orders_and_nothing_moves_while_inactive(ros, managed):
    states = ros.record(JointState, 'joint_states')
    assert managed.state() == 'unconfigured'
    assert not managed.change('activate')  # not from unconfigured: refused, nothing changes
    assert managed.state() == 'unconfigured'
    status = managed.go('configure', 'inactive')
    assert 'nothing sent' in status['_message']
    # configure, cleanup, configure: the bus closed and opened again, every node configured
    managed.go('cleanup', 'unconfigured')
    managed.go('configure', 'inactive')
    managed.wait_status(lambda v: v['unhealthy_nodes'] == '', 'every node configured (inactive)')
    # Inactive: no SYNC reaches the robot, commands are ignored and counted, enable refused.
    syncs = managed.robot_after_now(lambda v: True, 'a simulated-robot status')['syncs']
    commands = ros.publisher(JointState, 'joint_commands')
    ros.wait_for_subscribers(commands)
    command = JointState(name=NAMES, position=[0.1] * 12, velocity=[0.0] * 12)
    commands.publish(command)
    managed.wait_status(lambda v: int(v['ignored_commands']) >= 1, 'the command ignored')
    response = ros.call(SetBool, '/hardware_bridge/enable', SetBool.Request(data=True))
    assert not response.success and 'inactive, not active' in response.message
    later = managed.robot_after_now(lambda v: True, 'a later simulated-robot status')
    assert later['syncs'] == syncs and later['enabled_drives'] == '0'
    assert len(states) == 0  # no joint_states while not active
    # activate, deactivate, activate: drives enabled (auto_enable, mock.yaml), then disabled
    managed.go('activate', 'active')
    managed.wait_status(lambda v: v['motion_allowed'] == 'true', 'drives enabled')
    wait_for(lambda: len(states) > 0, 10.0, what='joint_states once active')
    managed.robot_after_now(lambda v: v['enabled_drives'] == '19', 'every drive enabled')
    managed.go('deactivate', 'inactive')
    managed.drives_disabled()
    assert 'deactivate: SHUTDOWN (power stage off) sent to every drive (19)' in \
        managed.bridge.output()
    managed.go('activate', 'active')
    managed.wait_status(lambda v: v['motion_allowed'] == 'true', 'drives enabled again')
    managed.go('deactivate', 'inactive')
    managed.go('cleanup', 'unconfigured')
    managed.go('configure', 'inactive')
    managed.go('activate', 'active')
    managed.wait_status(lambda v: v['motion_allowed'] == 'true', 'drives enabled at last')
    managed.go('active_shutdown', 'finalized')
    managed.drives_disabled()
    code = managed.bridge.stop()
    output = managed.bridge.output()
    assert code == 0, output
    for transition, goal in [('configure', 'inactive'), ('activate', 'active'),
                             ('deactivate', 'inactive'), ('cleanup', 'unconfigured'),
                             ('shutdown', 'finalized')]:
        assert f'{transition}: ' in output and f'now {goal}' in output, (transition, output)
    # each transition logged once: three configures, three activates
    assert output.count('now active') == 3 and output.count('configure: CAN') == 3, output


@pytest.mark.parametrize('path', [[], ['configure'], ['configure', 'activate']],
                         ids=['unconfigured', 'inactive', 'active'])
def test_shutdown_from_every_state_leaves_the_drives_disabled(ros, managed, path):
    goals = {'configure': 'inactive', 'activate': 'active'}
    for transition in path:
        managed.go(transition, goals[transition])
    was = goals[path[-1]] if path else 'unconfigured'
    if was == 'active':
        managed.wait_status(lambda v: v['motion_allowed'] == 'true', 'drives enabled')
    managed.go(f'{was}_shutdown', 'finalized')
    status = managed.wait_status(lambda v: v['lifecycle_state'] == 'finalized',
                                 'bridge finalized')
    assert 'drives disabled' in status['_message']
    managed.drives_disabled()
    output = managed.bridge.output()
    assert f'shutdown: from {was}' in output, output
    # Active, every drive was sent SHUTDOWN at its target. Inactive, none had reported a
    # position by PDO (no SYNC yet): none was sent a guessed target. Unconfigured, no bus.
    said = {'unconfigured': None, 'inactive': '0 of 19 drives', 'active': 'every drive (19)'}[was]
    assert ('shutdown: SHUTDOWN (power stage off) sent to' in output) == (said is not None), \
        output
    assert said is None or f'shutdown: SHUTDOWN (power stage off) sent to {said}' in output, \
        output
    assert managed.bridge.stop() == 0, managed.bridge.output()


@pytest.mark.skipif(socketcan_available(), reason='this machine has SocketCAN: can0 may exist')
def test_a_configure_that_cannot_open_the_bus_fails_and_stays_unconfigured(ros):
    with NodeProcess('hardware_bridge', [installed_config('robot.yaml')],
                     {'autostart': False}) as process:
        # Up and discovered (its status heard) before its services are called.
        diagnostics = ros.record(DiagnosticArray, 'diagnostics')
        wait_for(lambda: (_latest(diagnostics, BRIDGE) or {}).get('lifecycle_state') ==
                 'unconfigured', 30.0, what=f'bridge unconfigured\n{process.output()}')
        request = ChangeState.Request(transition=Transition(id=Transition.TRANSITION_CONFIGURE))
        assert not ros.call(ChangeState, '/hardware_bridge/change_state', request,
                            timeout=30.0).success
        assert ros.call(GetState, '/hardware_bridge/get_state',
                        timeout=20.0).current_state.label == 'unconfigured'
        assert 'configure failed, still unconfigured: cannot open the CAN bus: cannot open ' \
            "socketcan channel 'can0'" in process.output(), process.output()
        assert process.alive()
        assert process.stop() == 0, process.output()
