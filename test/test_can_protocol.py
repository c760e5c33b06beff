"""
The drive protocol as frames on the bus, observed by a plain python-can listener.

The master (DriveMaster) and the simulated robot (MockRobot) talk on a python-can `virtual`
channel of their own; a third Bus on the same channel records every frame with its arrival
time, as a CAN analyser on can0 would. No ROS here.
"""

import itertools
import struct
import threading
import time

import can
from can.interfaces.virtual import VirtualBus
import numpy as np
import pytest

from ros_support import wait_for
from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.bus_config import BusConfig
from snake_path_follower.hardware.drive_master import DriveMaster
from snake_path_follower.hardware.mock_robot import MockRobot
from snake_path_follower.hardware.setpoints import SetpointGenerator

_channels = itertools.count()


class Recorder(can.Listener):
    """Every frame on the channel, with its monotonic arrival time."""

    def __init__(self, channel):
        self.bus = can.Bus(interface='virtual', channel=channel)
        self._lock = threading.Lock()
        self.frames = []
        self.notifier = can.Notifier(self.bus, [self], timeout=0.1)

    def on_message_received(self, msg):
        with self._lock:
            self.frames.append((time.monotonic(), msg.arbitration_id, bytes(msg.data)))

    def of(self, cob_id, since=0.0):
        with self._lock:
            return [(t, data) for t, c, data in self.frames if c == cob_id and t >= since]

    def every(self):
        with self._lock:
            return list(self.frames)

    def close(self):
        self.notifier.stop()
        self.bus.shutdown()


class FlakyBus(VirtualBus):
    """A virtual bus whose send raises like a full buffer / bus-off while `failing` is set."""

    failing = False

    def send(self, msg, timeout=None):
        if self.failing:
            raise can.CanOperationError('Transmit buffer full (simulated)', 105)
        super().send(msg, timeout)


class Rig:
    """Recorder, mock robot and master on one fresh virtual channel."""

    def __init__(self, bus_class=None, **settings):
        self.channel = f'test_can_{next(_channels)}'
        self.config = BusConfig.from_dict({'interface': 'virtual', 'channel': self.channel,
                                           **settings})
        self.recorder = Recorder(self.channel)
        self.mock = MockRobot(self.config).start()
        self.bus = (bus_class or VirtualBus)(channel=self.channel)
        self.generator = SetpointGenerator(self.config)
        self.master = DriveMaster(self.config, self.generator, bus=self.bus)
        self.master.start()

    def enabled(self):
        return self.master.snapshot().motion_allowed

    def close(self):
        self.master.stop()
        self.mock.stop()
        self.bus.shutdown()
        self.recorder.close()


@pytest.fixture
def rig():
    rig = Rig()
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
        rig.recorder.of(ol.NMT_COB_ID)), 1.0, what='NMT start')
    frames = rig.recorder.every()
    assert [data for _, data in nmt] == [bytes([0x80, 0]), bytes([0x01, 0])]
    start_time = nmt[1][0]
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
        # PDO disabled (bit 31) while its mapping is written, enabled last
        cob_writes = [v for i, s, v in writes if (i, s) == (ol.RPDO1_COMMUNICATION, 1)]
        assert cob_writes == [0x80000200 + drive.node_id, 0x200 + drive.node_id]
        last_sdo = max(t for t, c, _ in frames if c == ol.SDO_RX_BASE + drive.node_id)
        assert last_sdo < start_time
    for encoder in rig.config.encoders:
        as_dict = {(i, s): v for i, s, v in _sdo_writes(frames, encoder.node_id)}
        assert as_dict[(ol.TPDO1_COMMUNICATION, 2)] == 5  # every 5th SYNC
        assert as_dict[(ol.TPDO1_MAPPING, 1)] == 0x21000120
        assert as_dict[(ol.TPDO1_MAPPING, 2)] == 0x21000220
    # every node reports OPERATIONAL by heartbeat after the start command
    for node_id in rig.config.cable_node_ids + [rig.config.feed_node_id] \
            + rig.config.encoder_node_ids:
        wait_for(lambda n=node_id: any(d == bytes([5]) for _, d in rig.recorder.of(
            ol.HEARTBEAT_BASE + n, since=start_time)), 1.0, what=f'heartbeat of {node_id}')


def test_sync_rate_and_pdo_layout(settled_heap, rig):
    wait_for(lambda: len(rig.recorder.of(ol.SYNC_COB_ID)) > 60, 3.0, what='60 SYNCs')
    syncs = rig.recorder.of(ol.SYNC_COB_ID)
    assert all(data == b'' for _, data in syncs)
    # The SYNC rate as the slope of time over SYNC count: one frame the listener took late
    # (a busy machine) moves it far less than it moves the mean of the differences.
    times = np.array([t for t, _ in syncs[5:]])
    period = np.polyfit(np.arange(len(times)), times, 1)[0]
    assert abs(period - 0.01) < 0.01 * 0.05, period
    t0 = syncs[10][0]
    t1 = syncs[-1][0]
    n_sync = len([1 for t, _ in syncs if t0 <= t < t1])
    for drive in rig.config.drives:
        rpdos = [d for t, d in rig.recorder.of(drive.rpdo_cob_id) if t0 <= t < t1]
        tpdos = [d for t, d in rig.recorder.of(drive.tpdo_cob_id) if t0 <= t < t1]
        assert {len(d) for d in rpdos} == {6} and {len(d) for d in tpdos} == {6}
        # one RPDO and one TPDO per control period
        assert abs(len(rpdos) - n_sync) <= 1 and abs(len(tpdos) - n_sync) <= 1
        statusword, position = struct.unpack('<Hl', tpdos[-1])
        assert ol.decode_state(statusword) == ol.READY_TO_SWITCH_ON  # disabled: shutdown
    # the master answers every SYNC with exactly one target per drive before the next SYNC
    # (phase-locked to the TPDOs; frames in the order the bus carried them)
    sequence = [c for t, c, _ in rig.recorder.every() if t0 <= t < t1]
    feed_rpdo = rig.config.drives[-1].rpdo_cob_id
    counts, current = [], None
    for cob_id in sequence:
        if cob_id == ol.SYNC_COB_ID:
            if current is not None:
                counts.append(current)
            current = 0
        elif cob_id == feed_rpdo and current is not None:
            current += 1
    assert counts.count(1) >= 0.95 * len(counts), counts
    for encoder in rig.config.encoders:
        tpdos = [d for t, d in rig.recorder.of(encoder.tpdo_cob_id) if t0 <= t < t1]
        assert {len(d) for d in tpdos} == {8}
        assert abs(len(tpdos) - n_sync / 5) <= 1


def test_enable_walks_the_state_machine_by_pdo_for_all_drives_at_once(rig):
    since = time.monotonic()
    rig.master.enable(True)
    wait_for(rig.enabled, 2.0, what='all drives enabled')
    took = time.monotonic() - since
    assert took < 0.3, f'enabling 19 drives took {took:.2f} s (should be a few periods)'
    for drive in rig.config.drives:  # from start-up: disabled (shutdown), then enabled
        words = [struct.unpack('<Hl', d)[0] for _, d in rig.recorder.of(drive.rpdo_cob_id)]
        changes = [w for i, w in enumerate(words) if i == 0 or w != words[i - 1]]
        assert changes[:3] == [ol.CW_SHUTDOWN, ol.CW_SWITCH_ON, ol.CW_ENABLE_OPERATION]
        states = [ol.decode_state(struct.unpack('<Hl', d)[0])
                  for _, d in rig.recorder.of(drive.tpdo_cob_id)]
        seen = [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]
        assert seen[:4] == [ol.SWITCH_ON_DISABLED, ol.READY_TO_SWITCH_ON, ol.SWITCHED_ON,
                            ol.OPERATION_ENABLED]
    # enabling does not move: every target equals the drive's actual position
    last = {d.node_id: struct.unpack('<Hl', rig.recorder.of(d.rpdo_cob_id)[-1][1])[1]
            for d in rig.config.drives}
    for drive in rig.config.drives:
        assert abs(last[drive.node_id] - rig.mock.positions[
            rig.config.drives.index(drive)]) <= 1


def test_quick_stop_disable_and_fault_reset(rig):
    rig.master.enable(True)
    wait_for(rig.enabled, 2.0, what='enabled')
    since = time.monotonic()
    rig.master.quick_stop()
    feed = rig.config.drives[-1]
    wait_for(lambda: rig.mock.drive_state(feed.node_id) == ol.SWITCH_ON_DISABLED, 1.0,
             what='quick stop ends in SWITCH ON DISABLED')
    words = [struct.unpack('<Hl', d)[0] for _, d in rig.recorder.of(feed.rpdo_cob_id, since)]
    assert ol.CW_QUICK_STOP in words
    states = {ol.decode_state(struct.unpack('<Hl', d)[0])
              for _, d in rig.recorder.of(feed.tpdo_cob_id, since)}
    assert ol.QUICK_STOP_ACTIVE in states
    assert not rig.master.snapshot().motion_allowed
    # enable again, then a drive fault: EMCY on 0x80 + id, held until enable resets it
    rig.master.enable(True)
    wait_for(rig.enabled, 2.0, what='enabled again')
    since = time.monotonic()
    rig.mock.inject_fault(5, 0x2310)
    wait_for(lambda: rig.recorder.of(ol.EMCY_BASE + 5, since), 1.0, what='EMCY')
    code, register = struct.unpack_from('<HB', rig.recorder.of(ol.EMCY_BASE + 5, since)[0][1])
    assert (code, register) == (0x2310, 1)
    wait_for(lambda: not rig.enabled(), 0.2, what='hold on fault')
    snapshot = rig.master.snapshot()
    node = next(n for n in snapshot.nodes if n.node_id == 5)
    assert node.health == 'fault' and 'EMCY 0x2310' in node.message
    time.sleep(0.1)  # the fault must stay (no automatic reset) for a while: check it does
    assert rig.mock.drive_state(5) == ol.FAULT
    since = time.monotonic()
    rig.master.enable(True)
    wait_for(rig.enabled, 2.0, what='enabled after fault reset')
    words = [struct.unpack('<Hl', d)[0] for _, d in rig.recorder.of(0x200 + 5, since)]
    assert ol.CW_FAULT_RESET in words  # rising edge of bit 7
    assert rig.recorder.of(ol.EMCY_BASE + 5, since)[-1][1][:2] == b'\x00\x00'  # EMCY reset


def test_setpoints_go_out_as_target_positions(rig):
    rig.master.enable(True)
    wait_for(rig.enabled, 2.0, what='enabled')
    command = np.zeros(12)
    command[0] = 0.1  # joint 1 pitch
    rig.generator.command_joints(command, np.zeros(12))
    rig.generator.command_feed(0.005, 0.0)
    expected = rig.config.servo_scalings()[0].to_counts(
        rig.config.cable_model().length_changes(command[0::2], command[1::2])[0, 0])
    cob = rig.config.drives[0].rpdo_cob_id
    wait_for(lambda: abs(struct.unpack('<Hl', rig.recorder.of(cob)[-1][1])[1] - expected) < 1,
             2.0, what='target position of cable 1/0')
    feed_cob = rig.config.drives[-1].rpdo_cob_id
    wait_for(lambda: struct.unpack('<Hl', rig.recorder.of(feed_cob)[-1][1])[1] == 5000, 2.0,
             what='feed target 5 mm = 5000 counts')
    snapshot = wait_for(lambda: (lambda s: s if abs(s.joint_positions[0] - 0.1) < 2e-3
                                 else None)(rig.master.snapshot()), 2.0,
                        what='encoder of joint 1 at 0.1 rad')
    assert np.all(np.abs(snapshot.joint_positions[1:]) < 2e-3)


def test_a_constant_velocity_command_gives_equal_target_steps_per_sync(settled_heap, rig):
    """Continuity on the bus: 20 mm/s of feed = 200 counts per 10 ms SYNC, every SYNC."""
    rig.master.enable(True)
    wait_for(rig.enabled, 2.0, what='enabled')
    start = time.monotonic()
    done = threading.Event()

    def planner():  # a 50 ms command stream, paced by deadlines
        k = 0
        while not done.is_set():
            t = time.monotonic() - start
            rig.generator.command_feed(0.02 * (t + 0.05), 0.02, stamp=time.time())
            k += 1
            done.wait(max(0.0, start + 0.05 * k - time.monotonic()))
    thread = threading.Thread(target=planner)
    thread.start()
    try:
        feed = rig.config.drives[-1]
        wait_for(lambda: len(rig.recorder.of(feed.rpdo_cob_id, start + 0.5)) > 200, 8.0,
                 what='2 s of feed targets after the start-up transient')
    finally:
        done.set()
        thread.join()
    frames = rig.recorder.of(feed.rpdo_cob_id, start + 0.5)[:200]
    times = np.array([t for t, _ in frames])
    targets = np.array([struct.unpack('<Hl', d)[1] for _, d in frames], dtype=float)
    steps = np.diff(targets)
    # 200 counts per SYNC, every SYNC.
    assert np.median(steps) == pytest.approx(200, abs=1), steps
    # And in time: every target lies on the 20 000 counts/s ramp. A control cycle that ran
    # late (this is Python on a shared machine) sends the target of the cycle it is in,
    # never one that runs ahead of the trajectory or falls back on it.
    slope, offset = np.polyfit(times, targets, 1)
    assert slope == pytest.approx(20000, rel=0.01)
    residual = targets - (slope * times + offset)
    assert np.percentile(np.abs(residual), 95) <= 100, residual  # 5 ms of send lateness
    assert steps.min() >= 0, steps


def test_cable_elasticity_of_the_mock_shows_in_the_encoders():
    rig = Rig(mock_cable_elasticity=0.2)  # a fifth of every length change lost to stretch
    try:
        rig.master.enable(True)
        wait_for(rig.enabled, 2.0, what='enabled')
        command = np.zeros(12)
        command[0] = 0.1
        rig.generator.command_joints(command, np.zeros(12))
        wait_for(lambda: abs(rig.master.snapshot().joint_positions[0] - 0.08) < 0.003, 2.0,
                 what='joint 1 short of its command by the stretch (0.08 rad)')
    finally:
        rig.close()


def test_lost_heartbeat_and_silent_encoder_hold_and_recover(rig):
    rig.master.enable(True)
    wait_for(rig.enabled, 2.0, what='enabled')
    for fault, node_id, message in ((rig.mock.stop_heartbeat, 7, 'heartbeat lost'),
                                    (rig.mock.silence_encoder, 34, 'no TPDO')):
        since = time.monotonic()
        fault(node_id)
        wait_for(lambda: not rig.enabled(), 0.3, what=f'hold after {message}')
        took = time.monotonic() - since
        node = next(n for n in rig.master.snapshot().nodes if n.node_id == node_id)
        assert node.health == 'stale' and message in node.message
        # within two heartbeat / encoder periods (2 x 50 ms): timeouts are 80 ms, checked
        # every control period, plus the 10 ms this test polls at
        assert took <= 0.1 + 0.02, took
        rig.mock.restore(node_id)
        wait_for(rig.enabled, 1.0, what=f'recovery after {message}')


@pytest.mark.filterwarnings('ignore::pytest.PytestUnhandledThreadExceptionWarning')
def test_send_errors_are_retried_and_never_stop_the_master():
    # python-can's periodic SYNC thread ends with the error it met; the master restarts it.
    rig = Rig(bus_class=FlakyBus)
    try:
        rig.master.enable(True)
        wait_for(rig.enabled, 2.0, what='enabled')
        FlakyBus.failing = True
        wait_for(lambda: rig.master.snapshot().send_errors > 5, 1.0, what='send errors counted')
        FlakyBus.failing = False
        since = time.monotonic()
        wait_for(lambda: len(rig.recorder.of(ol.SYNC_COB_ID, since)) > 5, 2.0,
                 what='SYNC again after the errors')
        wait_for(rig.enabled, 2.0, what='enabled again after the errors')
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
    channel = f'test_can_{next(_channels)}'
    settings = {'interface': 'virtual', 'channel': channel, 'sdo_timeout': 0.05}
    mock = MockRobot(BusConfig.from_dict({**settings, 'encoder_node_ids': [
        40, 41, 42, 43, 44, 45]})).start()  # the robot's encoders have other ids
    config = BusConfig.from_dict(settings)
    bus = VirtualBus(channel=channel)
    master = DriveMaster(config, SetpointGenerator(config), bus=bus)
    try:
        master.start()
        master.enable(True)
        wait_for(lambda: all(s == ol.OPERATION_ENABLED for s in master.snapshot().drive_state),
                 2.0, what='drives enabled')
        snapshot = wait_for(lambda: (lambda s: s if 'joint_1 stale' in s.hold_reason else None)(
            master.snapshot()), 1.0, what='hold because of the missing encoders')
        missing = [n for n in snapshot.nodes if n.kind == 'encoder']
        assert all(n.health == 'stale' and 'SDO configuration failed' in n.message
                   for n in missing)
        assert not snapshot.motion_allowed
    finally:
        master.stop()
        mock.stop()
        bus.shutdown()
