"""
CAN traces: every frame sent and received, in python-can's formats, read back frame by frame.

TracedBus on python-can's `virtual` interface with a second bus as the other side, in each
documented format; then the bridge with `can_trace_file` and a simulated robot (in-process,
on a virtual channel; the demo's test reads a trace taken on udp_multicast), whose trace
must hold the whole CANopen conversation: NMT, the SDO configuration of all 25 nodes (requests
sent, responses received), SYNC, the RPDOs out and the TPDOs and heartbeats in.
"""

import itertools
import time

import can
import pytest
from rclpy.parameter import Parameter
from ros_support import wait_for
from snake_path_follower.hardware.bus_config import BusConfig, ConfigError
from snake_path_follower.hardware.can_trace import check_trace_file, TracedBus
from snake_path_follower.hardware.mock_robot import MockRobot
from snake_path_follower.nodes.hardware_bridge import HardwareBridge

_channels = itertools.count()


def frames(filename):
    """(id, data, direction) of every frame in a trace, in order, read by python-can."""
    return [(msg.arbitration_id, bytes(msg.data), 'rx' if msg.is_rx else 'tx')
            for msg in can.LogReader(str(filename))]


@pytest.mark.parametrize('suffix', ['.log', '.asc', '.blf'])
def test_sent_and_received_frames_come_back_in_order_with_their_direction(tmp_path, suffix):
    channel = f'trace_{next(_channels)}'
    peer = can.Bus(interface='virtual', channel=channel)
    trace = tmp_path / f'trace{suffix}'
    bus = TracedBus(can.Bus(interface='virtual', channel=channel), str(trace))
    expected = []
    try:
        for index in range(3):
            peer.send(can.Message(arbitration_id=0x181 + index, data=[index, 0xAA],
                                  is_extended_id=False))
            assert bus.recv(1.0).arbitration_id == 0x181 + index
            expected.append((0x181 + index, bytes([index, 0xAA]), 'rx'))
            bus.send(can.Message(arbitration_id=0x201 + index, data=[0x0F, 0, index],
                                 is_extended_id=False))
            assert peer.recv(1.0).arbitration_id == 0x201 + index
            expected.append((0x201 + index, bytes([0x0F, 0, index]), 'tx'))
        # Periodic frames (SYNC) go through the traced send as well.
        task = bus.send_periodic(can.Message(arbitration_id=0x80, data=[],
                                             is_extended_id=False), 0.01)
        wait_for(lambda: bus.frames >= 9, 5.0, what='three SYNCs traced')
        task.stop()
    finally:
        bus.shutdown()
        peer.shutdown()
    read = frames(trace)
    assert read[:6] == expected
    syncs = read[6:]
    assert len(syncs) >= 3 and set(syncs) == {(0x80, b'', 'tx')}
    assert bus.frames == len(read)


@pytest.mark.parametrize('name, reason', [
    ('trace.txt', 'must end in .log, .asc, .blf'),
    ('/no/such/folder/trace.log', 'does not exist'),
])
def test_a_trace_name_it_cannot_write_is_refused(name, reason):
    with pytest.raises(ValueError, match=reason):
        check_trace_file(name)


def test_the_bridge_traces_the_whole_canopen_conversation(ros, tmp_path):
    trace = tmp_path / 'bridge.log'
    settings = {'interface': 'virtual', 'channel': f'trace_{next(_channels)}'}
    robot = MockRobot(BusConfig.from_dict(settings)).start()
    node = HardwareBridge(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in {
            **settings, 'auto_enable': True, 'can_trace_file': str(trace)}.items()])
    ros.add_node(node)
    try:
        wait_for(lambda: node.master.snapshot().motion_allowed, 10.0, what='drives enabled')
        time.sleep(0.3)  # a few control cycles with enabled drives
    finally:
        ros.remove_node(node)
        node.destroy_node()
        robot.stop()
    read = frames(trace)
    drives = [d.node_id for d in node.config.drives]
    nodes = drives + [e.node_id for e in node.config.encoders]
    seen = set(read)
    ids = {(cob_id, direction) for cob_id, _, direction in read}
    # NMT pre-operational, then start, to all nodes: sent, in that order.
    nmt = [data for cob_id, data, direction in read if cob_id == 0 and direction == 'tx']
    assert nmt[:1] == [bytes([0x80, 0])] and bytes([0x01, 0]) in nmt
    for node_id in nodes:
        assert (0x600 + node_id, 'tx') in ids, f'no SDO request to node {node_id}'
        assert (0x580 + node_id, 'rx') in ids, f'no SDO response from node {node_id}'
        assert (0x700 + node_id, 'rx') in ids, f'no heartbeat from node {node_id}'
        assert (0x180 + node_id, 'rx') in ids, f'no TPDO from node {node_id}'
    for node_id in drives:
        assert (0x200 + node_id, 'tx') in ids, f'no RPDO to drive {node_id}'
    assert (0x80, b'', 'tx') in seen
    # The configuration came before the first SYNC: every SDO exchange precedes it.
    first_sync = next(i for i, (cob_id, _, _) in enumerate(read) if cob_id == 0x80)
    assert all(i < first_sync for i, (cob_id, _, _) in enumerate(read)
               if 0x600 < cob_id < 0x680)


def test_the_bridge_refuses_a_trace_it_cannot_write(ros, tmp_path):
    with pytest.raises(ConfigError, match='must end in'):
        HardwareBridge(context=ros.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in {
                'interface': 'virtual', 'channel': f'trace_{next(_channels)}',
                'can_trace_file': str(tmp_path / 'trace.pcap')}.items()])
