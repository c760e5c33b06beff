"""
The drive protocol as frames on the bus, observed by a plain python-can listener.

The master (DriveMaster) and the simulated robot (MockRobot) talk on a python-can `virtual`
channel of their own; a third Bus on the same channel records every frame, as a CAN analyser
on can0 would. Most tests step simulated time SYNC by SYNC (`can_rig.SteppedRig`), so what they
judge (which frames answer which SYNC, how many periods a detection takes) does not depend on
the speed of the machine. No ROS here.
"""

import struct
import time

from can_rig import FlakyBus, PeriodicSendRecordingBus, Rig, SteppedRig
import numpy as np
import pytest
from ros_support import wait_for
from snake_path_follower.hardware import cia402, object_layout as ol
from snake_path_follower.hardware.bus_config import BusConfig


@pytest.fixture
def rig():
    rig = SteppedRig()
    yield rig
    rig.close()


def _sdo_writes(frames, node_id):
    """(index, subindex, value) of every expedited SDO download to node_id."""
    writes = []
    for _, cob_id, data in frames:
        if cob_id == ol.SDO_RX_BASE + node_id and data[0] & 0xE0 == 0x20:
            size = 4 - ((data[0] >> 2) & 0x3) if data[0] & 0x1 else 4
            index, sub = struct.unpack_from('<HB', data, 1)
            writes.append((index, sub, int.from_bytes(data[4:4 + size], 'little',
                                                      signed=False)))
    return writes


def test_start_up_configures_every_node_by_sdo_then_starts_them(rig):
    nmt = wait_for(lambda: (lambda f: f if len(f) >= 2 else None)(
        rig.recorder.of(ol.NMT_COB_ID)), 5.0, what='NMT start')
    frames = rig.recorder.every()
    assert [data for _, data in nmt] == [bytes([0x80, 0]), bytes([0x01, 0])]
    started = max(i for i, (_, c, _) in enumerate(frames) if c == ol.NMT_COB_ID)
    for drive in rig.config.drives:
        writes = _sdo_writes(frames, drive.node_id)
        as_dict = {(i, s): v for i, s, v in writes}
        assert as_dict[(ol.MODES_OF_OPERATION, 0)] == 8
        assert as_dict[(ol.INTERPOLATION_TIME_PERIOD, 1)] == 10  # 10 * 10^-3 s = SYNC period
        assert as_dict[(ol.INTERPOLATION_TIME_PERIOD, 2)] == 0xFD  # -3 as I8
        assert as_dict[(ol.HEARTBEAT_PRODUCER_TIME, 0)] == 50
        assert as_dict[(ol.RPDO1_COMMUNICATION, 1)] == 0x200 + drive.node_id
        assert as_dict[(ol.TPDO1_COMMUNICATION, 1)] == 0x180 + drive.node_id
        assert as_dict[(ol.RPDO1_MAPPING, 1)] == 0x60400010
        assert as_dict[(ol.RPDO1_MAPPING, 2)] == 0x607A0020
        assert as_dict[(ol.TPDO1_MAPPING, 1)] == 0x60410010
        assert as_dict[(ol.TPDO1_MAPPING, 2)] == 0x60640020
        # PDO disabled (bit 31) while its mapping is written, enabled last. A configuration
        # whose SDO answer came late on a busy machine is written again from the start (the
        # master's retry): each attempt is the same pair.
        cob_writes = [v for i, s, v in writes if (i, s) == (ol.RPDO1_COMMUNICATION, 1)]
        pair = [0x80000200 + drive.node_id, 0x200 + drive.node_id]
        assert cob_writes and cob_writes == pair * (len(cob_writes) // 2), cob_writes
        last_sdo = max(i for i, (_, c, _) in enumerate(frames)
                       if c == ol.SDO_RX_BASE + drive.node_id)
        assert last_sdo < started
    for encoder in rig.config.encoders:
        as_dict = {(i, s): v for i, s, v in _sdo_writes(frames, encoder.node_id)}
        assert as_dict[(ol.TPDO1_COMMUNICATION, 2)] == 5  # every 5th SYNC
        assert as_dict[(ol.TPDO1_MAPPING, 1)] == 0x60200120  # CiA 406 multi-sensor position
        assert as_dict[(ol.TPDO1_MAPPING, 2)] == 0x60200220
    # every node reports OPERATIONAL by heartbeat after the start command
    for node_id in rig.config.cable_node_ids + [rig.config.feed_node_id] \
            + rig.config.encoder_node_ids:
        wait_for(lambda n=node_id: any(d == bytes([5]) for _, d in rig.recorder.of(
            ol.HEARTBEAT_BASE + n)), 5.0, what=f'heartbeat of {node_id}')


def _state(data):
    return cia402.decode_state(struct.unpack('<Hl', data)[0])


def _target(data):
    return struct.unpack('<Hl', data)[1]


def test_every_sync_is_answered_by_one_tpdo_and_one_rpdo_per_drive(rig):
    rig.sync(60)
    frames = rig.recorder.every()
    drives = rig.config.drives
    rpdo = {d.rpdo_cob_id: d for d in drives}
    tpdo = {d.tpdo_cob_id: d for d in drives}
    encoders = {e.tpdo_cob_id: e for e in rig.config.encoders}
    # Split the bus traffic at every SYNC: what lies between two SYNCs answers the first.
    periods, current = [], None
    for _, cob_id, data in frames:
        if cob_id == ol.SYNC_COB_ID:
            assert data == b''
            current = []
            periods.append(current)
        elif current is not None:
            current.append((cob_id, data))
    assert len(periods) == 60
    for k, period in enumerate(periods[1:-1], start=1):
        ids = [c for c, _ in period]
        # every drive answers with its TPDO, then the master sends one target to every drive
        assert sorted(c for c in ids if c in tpdo) == sorted(tpdo), f'SYNC {k}'
        assert sorted(c for c in ids if c in rpdo) == sorted(rpdo), f'SYNC {k}'
        assert all(len(d) == 6 for c, d in period if c in rpdo or c in tpdo)
        last_tpdo = max(i for i, c in enumerate(ids) if c in tpdo)
        first_rpdo = min(i for i, c in enumerate(ids) if c in rpdo)
        assert first_rpdo > last_tpdo, f'SYNC {k}: a target went out before the answers'
    # Encoder modules answer every 5th SYNC (transmission type 5), 8 bytes: pitch, yaw. They
    # answer after the drives, so an answer may reach the recorder after the next SYNC: count
    # it to the SYNC whose drive answers it follows (the feed drive's TPDO, sent last of them).
    answers, answer = {cob_id: [] for cob_id in encoders}, -1
    for _, cob_id, data in frames:
        if cob_id == drives[-1].tpdo_cob_id:
            answer += 1
        elif cob_id in encoders:
            answers[cob_id].append(answer)
            assert len(data) == 8
    for cob_id, answered in answers.items():
        assert len(answered) >= 10 and np.all(np.diff(answered) == 5), answered
    for drive in drives:  # disabled at start-up: the master keeps them at shutdown
        assert _state(rig.recorder.of(drive.tpdo_cob_id)[-1][1]) == ol.READY_TO_SWITCH_ON


def test_the_master_produces_sync_at_the_control_period():
    """
    The production path: the SYNC is python-can's periodic send (kernel-timed on SocketCAN).

    The test judges what the master asks of it, the frame and the period, and that the cycle
    runs on the SYNCs it sends. How punctually the sender keeps that period is the transport's
    and the machine's: a test cannot judge it without judging the machine (`make bench` measures
    it, as the jitter of joint_states).
    """
    rig = Rig(bus_class=PeriodicSendRecordingBus)
    try:
        wait_for(lambda: rig.recorder.count(ol.SYNC_COB_ID) > 20, 10.0, what='20 SYNCs')
        assert len(rig.bus.periodic_sends) == 1, rig.bus.periodic_sends
        message, period, task = rig.bus.periodic_sends[0]
        assert (message.arbitration_id, bytes(message.data), message.is_extended_id) == (
            ol.SYNC_COB_ID, b'', False)
        assert period == rig.config.control_period == 0.01
        assert task.period == period  # python-can took it as asked
        assert rig.master.snapshot().sync_running
        # the cycle runs on the drives' answers: targets keep coming as SYNCs do
        feed = rig.config.drives[-1]
        count = rig.recorder.count(feed.rpdo_cob_id)
        wait_for(lambda: rig.recorder.count(feed.rpdo_cob_id) > count + 20, 10.0,
                 what='20 more feed targets')
    finally:
        rig.close()


def test_enable_walks_the_state_machine_by_pdo_for_all_drives_at_once(rig):
    rig.sync(3)
    syncs = rig.enable()
    assert syncs <= 5, f'enabling 19 drives took {syncs} SYNCs (should be a few)'
    for drive in rig.config.drives:  # from start-up: disabled (shutdown), then enabled
        words = [struct.unpack('<Hl', d)[0] for _, d in rig.recorder.of(drive.rpdo_cob_id)]
        changes = [w for i, w in enumerate(words) if i == 0 or w != words[i - 1]]
        assert changes[:3] == [ol.CW_SHUTDOWN, ol.CW_SWITCH_ON, ol.CW_ENABLE_OPERATION]
        states = [_state(d) for _, d in rig.recorder.of(drive.tpdo_cob_id)]
        seen = [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]
        assert seen[:4] == [ol.SWITCH_ON_DISABLED, ol.READY_TO_SWITCH_ON, ol.SWITCHED_ON,
                            ol.OPERATION_ENABLED]
    # enabling does not move: every target equals the drive's actual position
    for i, drive in enumerate(rig.config.drives):
        assert abs(_target(rig.recorder.of(drive.rpdo_cob_id)[-1][1])
                   - rig.mock.positions[i]) <= 1


def test_quick_stop_disable_and_fault_reset(rig):
    rig.enable()
    since = rig.sim()
    rig.master.quick_stop()
    feed = rig.config.drives[-1]
    rig.sync_until(lambda: rig.mock.drive_state(feed.node_id) == ol.SWITCH_ON_DISABLED, 20,
                   'quick stop ends in SWITCH ON DISABLED')
    words = [struct.unpack('<Hl', d)[0] for _, d in rig.recorder.of(feed.rpdo_cob_id, since)]
    assert ol.CW_QUICK_STOP in words
    states = {_state(d) for _, d in rig.recorder.of(feed.tpdo_cob_id, since)}
    assert ol.QUICK_STOP_ACTIVE in states
    assert not rig.master.snapshot().motion_allowed
    # enable again, then a drive fault: EMCY on 0x80 + id, held until enable resets it
    rig.enable()
    since = rig.sim()
    rig.mock.inject_fault(5, 0x2310)
    wait_for(lambda: rig.recorder.of(ol.EMCY_BASE + 5, since), 5.0, what='EMCY')
    code, register = struct.unpack_from('<HB', rig.recorder.of(ol.EMCY_BASE + 5, since)[0][1])
    assert (code, register) == (0x2310, 1)
    assert rig.sync_until(lambda: not rig.enabled(), 2, 'hold on fault') <= 2
    node = next(n for n in rig.master.snapshot().nodes if n.node_id == 5)
    assert node.health == 'fault' and 'EMCY 0x2310' in node.message
    rig.sync(10)  # the fault stays (no automatic reset) for as long as nobody resets it
    assert rig.mock.drive_state(5) == ol.FAULT and not rig.enabled()
    since = rig.sim()
    rig.enable()
    words = [struct.unpack('<Hl', d)[0] for _, d in rig.recorder.of(0x200 + 5, since)]
    assert ol.CW_FAULT_RESET in words  # rising edge of bit 7
    assert rig.recorder.of(ol.EMCY_BASE + 5, since)[-1][1][:2] == b'\x00\x00'  # EMCY reset


def test_setpoints_go_out_as_target_positions(rig):
    rig.enable()
    command = np.zeros(12)
    command[0] = 0.1  # joint 1 pitch
    rig.generator.command_joints(command, np.zeros(12), now=rig.sim())
    rig.generator.command_feed(0.005, 0.0, now=rig.sim())
    expected = rig.config.servo_scalings()[0].to_counts(
        rig.config.cable_model().length_changes(command[0::2], command[1::2])[0, 0])
    cob = rig.config.drives[0].rpdo_cob_id
    feed_cob = rig.config.drives[-1].rpdo_cob_id
    rig.sync(40)  # 0.4 s: the 0.2 s segment, then the drives' lag
    assert abs(_target(rig.recorder.of(cob)[-1][1]) - expected) < 1
    assert _target(rig.recorder.of(feed_cob)[-1][1]) == 5000  # 5 mm = 5000 counts
    rig.sync_until(lambda: abs(rig.master.snapshot().joint_positions[0] - 0.1) < 2e-3, 50,
                   'encoder of joint 1 at 0.1 rad')
    assert np.all(np.abs(rig.master.snapshot().joint_positions[1:]) < 2e-3)


def test_a_constant_velocity_command_gives_equal_target_steps_per_sync(rig):
    """Continuity on the bus: 20 mm/s of feed = 200 counts per 10 ms SYNC, every SYNC."""
    rig.enable()
    start = rig.sim()
    feed = rig.config.drives[-1]
    for k in range(60):  # a 50 ms command stream (every 5th SYNC) for 3 s
        t = rig.sim() - start
        rig.generator.command_feed(0.02 * (t + 0.05), 0.02, now=rig.sim())
        rig.sync(5)
    frames = rig.recorder.of(feed.rpdo_cob_id, start + 0.5)  # after the start-up transient
    targets = np.array([_target(d) for _, d in frames], dtype=float)
    times = np.array([t for t, _ in frames])
    assert len(targets) >= 240
    # 200 counts per SYNC, every SYNC (rounding to whole counts aside): no ripple, no jump,
    # never backwards
    assert np.all(np.abs(np.diff(targets) - 200) <= 1), np.diff(targets)
    # and on the 20 000 counts/s ramp of the commands: a command is the position to reach one
    # command period after it, so the target sampled at time t is exactly 0.02 m/s * t
    assert np.allclose(targets, 1e6 * 0.02 * (times - start), atol=1)


def test_cable_elasticity_of_the_mock_shows_in_the_encoders():
    rig = SteppedRig(mock_cable_elasticity=0.2)  # a fifth of every length change lost
    try:
        rig.enable()
        command = np.zeros(12)
        command[0] = 0.1
        rig.generator.command_joints(command, np.zeros(12), now=rig.sim())
        rig.sync(60)
        assert abs(rig.master.snapshot().joint_positions[0] - 0.08) < 0.003, \
            'joint 1 short of its command by the stretch (0.08 rad)'
    finally:
        rig.close()


def test_lost_heartbeat_and_silent_encoder_hold_and_recover(rig):
    rig.sync(20)  # past the start-up grace, in which a node may still be silent
    rig.enable()
    c = rig.config
    for fault, node_id, cob_id, timeout, message in (
            (rig.mock.stop_heartbeat, 7, ol.HEARTBEAT_BASE + 7, c.heartbeat_timeout,
             'heartbeat lost'),
            (rig.mock.silence_encoder, 34, c.encoders[1].tpdo_cob_id, c.encoder_timeout,
             'no TPDO')):
        fault(node_id)
        rig.sync_until(lambda: not rig.enabled(), 50, f'hold after {message}')
        node = next(n for n in rig.master.snapshot().nodes if n.node_id == node_id)
        assert node.health == 'stale' and message in node.message
        # Within two 50 ms heartbeat / encoder periods of the node's last frame (timeouts of
        # 80 ms, then the next control cycle; one more period where this busy test process
        # handed the recorder the frame a SYNC before the master).
        last_frame = rig.recorder.of(cob_id)[-1][0]
        assert rig.sim() - last_frame <= timeout + 2 * c.control_period + 1e-9
        rig.mock.restore(node_id)
        rig.sync_until(rig.enabled, 30, f'recovery after {message}')


@pytest.mark.filterwarnings('ignore::pytest.PytestUnhandledThreadExceptionWarning')
def test_send_errors_are_retried_and_never_stop_the_master():
    # python-can's periodic SYNC thread ends with the error it met; the master restarts it.
    rig = Rig(bus_class=FlakyBus)
    try:
        rig.master.enable(True)
        wait_for(rig.enabled, 10.0, what='enabled')
        FlakyBus.failing = True
        wait_for(lambda: rig.master.snapshot().send_errors > 5, 10.0, what='send errors counted')
        FlakyBus.failing = False
        since = time.monotonic()
        wait_for(lambda: len(rig.recorder.of(ol.SYNC_COB_ID, since)) > 5, 10.0,
                 what='SYNC again after the errors')
        wait_for(rig.enabled, 10.0, what='enabled again after the errors')
        assert rig.master._thread.is_alive()
    finally:
        FlakyBus.failing = False
        rig.close()


def test_bus_load_of_the_default_layout():
    assert ol.frame_bits(0) == 55 and ol.frame_bits(6) == 115 and ol.frame_bits(8) == 135
    load = BusConfig.from_dict({}).bus_load()
    # 1 SYNC + 19 RPDO + 19 TPDO + 6/5 encoder TPDO + 25 heartbeats / 5 per 10 ms
    assert load['frames_per_cycle'] == pytest.approx(1 + 19 + 19 + 1.2 + 5)
    assert load['bits_per_cycle'] == pytest.approx(55 + 38 * 115 + 1.2 * 135 + 5 * 65)
    assert 0.45 < load['load'] < 0.52  # 10 ms leaves the bus about half free at 1 Mbit/s
    assert BusConfig.from_dict({'control_period': 0.005}).bus_load()['load'] > 0.9


def test_nodes_that_do_not_answer_are_reported_and_nothing_moves():
    # the robot's encoder modules have other ids than the configuration says
    # 0.15 s: short, for the six silent modules' timeouts; long enough that a loaded machine's
    # answers of the drives come in time (0.05 s once failed a drive beside two CPU hogs).
    rig = SteppedRig(sdo_timeout=0.15, mock_overrides={'encoder_node_ids': list(range(40, 46))})
    try:
        rig.master.enable(True)
        rig.sync_until(lambda: all(s == ol.OPERATION_ENABLED
                                   for s in rig.master.snapshot().drive_state), 20,
                       'drives enabled')
        rig.sync(20)
        snapshot = rig.master.snapshot()
        assert 'joint_1 stale' in snapshot.hold_reason
        missing = [n for n in snapshot.nodes if n.kind == 'encoder']
        assert all(n.health == 'stale' and 'SDO configuration failed' in n.message
                   for n in missing)
        assert not snapshot.motion_allowed
    finally:
        rig.close()


def test_tpdos_are_decoded_by_the_master_alone_heartbeats_and_emcys_by_canopen():
    rig = SteppedRig()
    try:
        network = rig.master.network
        for entry in rig.config.drives + rig.config.encoders:
            node = network[entry.node_id]
            tpdo = network.subscribers[entry.tpdo_cob_id]
            assert len(tpdo) == 1 and node.tpdo[1].on_message not in tpdo  # issue #13: CPU
            assert network.subscribers[ol.HEARTBEAT_BASE + entry.node_id] == [
                node.nmt.on_heartbeat]
            assert network.subscribers[ol.EMCY_BASE + entry.node_id] == [node.emcy.on_emcy]
        rig.sync(3)
        assert rig.master.snapshot().nodes[0].heartbeat_time is not None
        drive = rig.config.drives[4]
        rig.mock.inject_fault(drive.node_id, 0x2310)
        rig.sync_until(lambda: next(n for n in rig.master.snapshot().nodes
                                    if n.node_id == drive.node_id).emcy_code == 0x2310,
                       50, 'EMCY taken from the consumer of canopen')
        emcy = network[drive.node_id].emcy
        assert emcy.log == [] and emcy.active == []  # canopen keeps no EMCY for days
    finally:
        rig.close()
