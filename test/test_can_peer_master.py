"""
The simulated devices against a master that is not ours, and our master against the standard.

1. canopen's own CiA 402 master (BaseNode402), as a Python user drives a servo with it, takes a
   simulated drive from power-up to OPERATION ENABLED, moves it in CSP, faults it, resets the
   fault and quick-stops it: once with every access by SDO, once by PDO (the statusword in the
   TPDO, controlword and target in an RPDO sent every SYNC period).
2. Our master (DriveMaster) against the same devices: the controlwords it sends and the states
   the drives report are judged against the CiA 402 state transitions written out below from
   the standard, not against what the simulation accepts; its SDO configuration against the
   CiA 301 PDO rules.
3. The simulated drive alone, under random sequences of controlwords, faults, SYNCs and quick
   stop options (hypothesis): every state change is one the same table allows.
Sequences are judged, not timing: every wait has a generous deadline.
"""

import itertools
import struct
import threading

from can_rig import SteppedRig
import canopen
from canopen.profiles.p402 import BaseNode402
from hypothesis import given, settings, strategies as st
import pytest
from ros_support import wait_for
from snake_path_follower.hardware import eds_files
from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.bus_config import BusConfig
from snake_path_follower.hardware.mock_robot import MockRobot
from snake_path_follower.hardware.simulated.drive import Cia402Drive

_channels = itertools.count()
TIMEOUT = 10.0  # s: generous, for a machine doing twice the work it has cores for

# --- CiA 402 (IEC 61800-7-201), written from the standard's tables ---------------------------
SOD, RTSO, SO, OE = 'SWITCH ON DISABLED', 'READY TO SWITCH ON', 'SWITCHED ON', 'OPERATION ENABLED'
QSA, FRA, FAULT = 'QUICK STOP ACTIVE', 'FAULT REACTION ACTIVE', 'FAULT'
STATUSWORD_STATES = ((0x4F, 0x40, SOD), (0x6F, 0x21, RTSO), (0x6F, 0x23, SO), (0x6F, 0x27, OE),
                     (0x6F, 0x07, QSA), (0x4F, 0x0F, FRA), (0x4F, 0x08, FAULT),
                     (0x4F, 0x00, 'NOT READY TO SWITCH ON'))
# Device control commands: (mask, value) over bits 7, 3, 2, 1, 0 of the controlword.
COMMANDS = (('shutdown', 0x87, 0x06), ('switch on', 0x8F, 0x07), ('disable voltage', 0x82, 0x00),
            ('quick stop', 0x86, 0x02), ('disable operation', 0x8F, 0x07),
            ('enable operation', 0x8F, 0x0F), ('fault reset', 0x80, 0x80))
# (state, command) -> state after it: transitions 2-12, 15, 16 (16 only with 0x605A = 5..8).
TRANSITIONS = {
    (SOD, 'shutdown'): RTSO,                                                # 2
    (RTSO, 'switch on'): SO, (RTSO, 'enable operation'): OE,                # 3 (+ 4)
    (SO, 'enable operation'): OE,                                           # 4
    (OE, 'disable operation'): SO,                                          # 5
    (SO, 'shutdown'): RTSO,                                                 # 6
    (RTSO, 'disable voltage'): SOD, (RTSO, 'quick stop'): SOD,              # 7
    (OE, 'shutdown'): RTSO,                                                 # 8
    (OE, 'disable voltage'): SOD,                                           # 9
    (SO, 'disable voltage'): SOD, (SO, 'quick stop'): SOD,                  # 10
    (OE, 'quick stop'): QSA,                                                # 11
    (QSA, 'disable voltage'): SOD,                                          # 12
    (FAULT, 'fault reset'): SOD,                                            # 15
    (QSA, 'enable operation'): OE,                                          # 16
}
AUTOMATIC = {(QSA, SOD), (FRA, FAULT)} | {(s, FRA) for s in (SOD, RTSO, SO, OE, QSA)} \
    | {(s, FAULT) for s in (SOD, RTSO, SO, OE, QSA)}  # 12 (ramp done), 13, 14


def state_of(statusword):
    return next(state for mask, value, state in STATUSWORD_STATES if statusword & mask == value)


def commands_of(controlword, previous):
    """Every reading the standard allows (switch on / disable operation share a code)."""
    names = {name for name, mask, value in COMMANDS
             if controlword & mask == value and name != 'fault reset'}
    if controlword & 0x80:
        names = {'fault reset'} if not previous & 0x80 else set()
    return names


# --- 1. canopen's BaseNode402 as the master ---------------------------------------------------
class PeerBus:
    """The simulated robot and a plain canopen network with one BaseNode402 on a channel."""

    def __init__(self, node_id):
        self.channel = f'test_peer_{next(_channels)}'
        self.config = BusConfig.from_dict({'interface': 'virtual', 'channel': self.channel})
        self.mock = MockRobot(self.config).start()
        self.network = canopen.Network()
        self.network.connect(interface='virtual', channel=self.channel)
        self.node = BaseNode402(node_id, canopen.import_od(str(eds_files.DRIVE_EDS), node_id))
        # BaseNode402's deadlines, generous (TIMEOUT_RESET_FAULT is a wait, not a deadline)
        for name in ('TIMEOUT_SWITCH_OP_MODE', 'TIMEOUT_SWITCH_STATE_FINAL',
                     'TIMEOUT_SWITCH_STATE_SINGLE', 'TIMEOUT_CHECK_TPDO'):
            setattr(self.node, name, TIMEOUT)
        self.node.sdo.RESPONSE_TIMEOUT = 2.0
        self.network.add_node(self.node)
        self.index = [d.node_id for d in self.config.drives].index(node_id)

    def close(self):
        for pdo in self.node.rpdo.values():
            pdo.stop()
        self.network.sync.stop()
        self.network.disconnect()
        self.mock.stop()


@pytest.fixture
def peer():
    bus = PeerBus(node_id=1)
    yield bus
    bus.close()


def test_canopen_base_node_402_by_sdo_enables_moves_faults_resets_and_quick_stops(peer):
    node, sdo = peer.node, peer.node.sdo
    assert state_of(sdo[ol.STATUSWORD].raw) == SOD  # power-up, read by SDO
    assert node.state == SOD  # BaseNode402 falls back to SDO: no TPDO set up
    with pytest.raises(canopen.SdoAbortedError) as refused:
        sdo[ol.MODES_OF_OPERATION].raw = 1  # profile position: not offered by this drive
    assert refused.value.code == 0x06090030
    node.op_mode = 'CYCLIC SYNCHRONOUS POSITION'  # checks 0x6502, writes 0x6060, reads 0x6061
    assert sdo[ol.MODES_OF_OPERATION_DISPLAY].raw == 8
    node.nmt.state = 'OPERATIONAL'
    peer.network.sync.start(peer.config.control_period)  # CSP: the drive's cycle is the SYNC
    node.state = OE  # 0x06, 0x07, 0x0F by SDO; each one acts at once
    assert node.state == OE and sdo[ol.STATUSWORD].raw & ol.SW_FOLLOWS_TARGET
    start = sdo[ol.POSITION_ACTUAL_VALUE].raw
    sdo[ol.TARGET_POSITION].raw = start + 3000
    wait_for(lambda: abs(sdo[ol.POSITION_ACTUAL_VALUE].raw - (start + 3000)) <= 1, TIMEOUT,
             what='position actual at the CSP target')
    # software position limit: a target beyond 0x607D:02 stops at the limit, bit 11 set
    sdo[ol.SOFTWARE_POSITION_LIMIT][2].raw = start + 4000
    sdo[ol.TARGET_POSITION].raw = start + 9000
    wait_for(lambda: abs(sdo[ol.POSITION_ACTUAL_VALUE].raw - (start + 4000)) <= 1, TIMEOUT,
             what='position stopped at the software limit')
    assert sdo[ol.STATUSWORD].raw & ol.SW_INTERNAL_LIMIT_ACTIVE
    assert abs(sdo[ol.POSITION_ACTUAL_VALUE].raw - (start + 4000)) <= 1
    # fault: EMCY, error register, error code, FAULT; then BaseNode402's own fault reset
    peer.mock.inject_fault(1, 0x2310)
    emcy = node.emcy.wait(0x2310, timeout=TIMEOUT)
    assert emcy is not None and emcy.register == 1
    assert node.state == FAULT
    assert sdo[ol.ERROR_REGISTER].raw == 1 and sdo[ol.ERROR_CODE].raw == 0x2310
    node.reset_from_fault()  # rising edge of bit 7, then on to OPERATION ENABLED
    assert node.state == OE
    assert sdo[ol.ERROR_REGISTER].raw == 0 and sdo[ol.ERROR_CODE].raw == 0
    assert node.emcy.log[-1].code == 0  # EMCY error reset
    # quick stop, option 6: ramp, then stay in QUICK STOP ACTIVE; enable operation leaves it
    sdo[ol.QUICK_STOP_OPTION_CODE].raw = 6
    node.state = QSA
    held = sdo[ol.POSITION_ACTUAL_VALUE].raw
    syncs = peer.mock.syncs
    wait_for(lambda: peer.mock.syncs >= syncs + 10, TIMEOUT, what='10 SYNCs')
    assert node.state == QSA and sdo[ol.POSITION_ACTUAL_VALUE].raw == held
    node.state = OE  # transition 16
    # quick stop, option 2: ramp, then SWITCH ON DISABLED by itself
    sdo[ol.QUICK_STOP_OPTION_CODE].raw = 2
    node.controlword = 0x02
    wait_for(lambda: node.state == SOD, TIMEOUT, what='SWITCH ON DISABLED after the ramp')
    with pytest.raises(canopen.SdoAbortedError) as refused:
        sdo[ol.QUICK_STOP_OPTION_CODE].raw = 9
    assert refused.value.code in (0x06090030, 0x06090031)


def test_canopen_base_node_402_by_pdo_enables_moves_faults_resets_and_quick_stops(peer):
    node = peer.node
    node.nmt.state = 'PRE-OPERATIONAL'
    node.setup_402_state_machine()  # reads the PDO configuration by SDO, TPDO statusword
    assert ol.STATUSWORD in node.tpdo_values and ol.CONTROLWORD in node.rpdo_pointers
    node.op_mode = 'CYCLIC SYNCHRONOUS POSITION'
    node.sdo[ol.QUICK_STOP_OPTION_CODE].raw = 6
    rpdo = node.rpdo_pointers[ol.CONTROLWORD].pdo_parent
    start = node.sdo[ol.POSITION_ACTUAL_VALUE].raw
    node.rpdo_pointers[ol.TARGET_POSITION].raw = start  # a CSP master sends actual to enable
    node.nmt.state = 'OPERATIONAL'
    period = peer.config.control_period
    rpdo.start(period)
    peer.network.sync.start(period)
    wait_for(lambda: node.tpdo_values[ol.STATUSWORD], TIMEOUT, what='TPDO with the statusword')
    assert node.state == SOD
    node.state = OE  # controlwords in the RPDO, states from the TPDO
    node.rpdo_pointers[ol.TARGET_POSITION].raw = start - 2500
    wait_for(lambda: abs(node.tpdo_values[ol.POSITION_ACTUAL_VALUE] - (start - 2500)) <= 1,
             TIMEOUT, what='TPDO position at the CSP target')
    assert abs(peer.mock.positions[peer.index] - (start - 2500)) < 2  # counts are rounded
    assert node.sdo[ol.STATUSWORD].raw == node.tpdo_values[ol.STATUSWORD]  # one statusword
    peer.mock.inject_fault(1, 0x5530)
    assert node.emcy.wait(0x5530, timeout=TIMEOUT) is not None
    wait_for(lambda: node.state == FAULT, TIMEOUT, what='FAULT in the TPDO')
    node.reset_from_fault()
    assert node.state == OE
    node.state = QSA
    held = node.tpdo_values[ol.POSITION_ACTUAL_VALUE]
    node.rpdo_pointers[ol.TARGET_POSITION].raw = start + 5000  # ignored while quick-stopped
    for _ in range(10):
        node.check_statusword()
    assert node.state == QSA and node.tpdo_values[ol.POSITION_ACTUAL_VALUE] == held
    node.state = SOD  # disable voltage (12)
    assert peer.mock.drive_state(1) == SOD


def test_pdo_mapping_follows_the_cia_301_rules():
    """A mapping changes only while its PDO is disabled and sub-index 0 is 0."""
    bus = PeerBus(node_id=2)
    try:
        sdo = bus.node.sdo
        with pytest.raises(canopen.SdoAbortedError) as refused:
            sdo[ol.TPDO1_MAPPING][1].raw = ol.mapping_entry(ol.ERROR_CODE, 0, 16)
        assert refused.value.code == 0x08000022  # the PDO exists (COB-ID bit 31 clear)
        with pytest.raises(canopen.SdoAbortedError) as refused:
            sdo[ol.TPDO1_COMMUNICATION][1].raw = 0x190  # a new COB-ID while it exists
        assert refused.value.code == 0x06090030
        sdo[ol.TPDO1_COMMUNICATION][1].raw = 0x182 | ol.PDO_COB_ID_INVALID
        with pytest.raises(canopen.SdoAbortedError):
            sdo[ol.TPDO1_MAPPING][1].raw = ol.mapping_entry(ol.ERROR_CODE, 0, 16)  # 0:0 != 0
        sdo[ol.TPDO1_MAPPING][0].raw = 0
        with pytest.raises(canopen.SdoAbortedError) as refused:
            sdo[ol.TPDO1_MAPPING][1].raw = ol.mapping_entry(ol.QUICK_STOP_OPTION_CODE, 0, 16)
        assert refused.value.code == 0x06040041  # not mappable
        with pytest.raises(canopen.SdoAbortedError) as refused:
            sdo[ol.TPDO1_MAPPING][1].raw = ol.mapping_entry(ol.STATUSWORD, 0, 32)
        assert refused.value.code == 0x06040041  # wrong length
        for sub, index in enumerate((ol.POSITION_ACTUAL_VALUE, ol.POSITION_ACTUAL_VALUE,
                                     ol.POSITION_ACTUAL_VALUE), start=1):
            sdo[ol.TPDO1_MAPPING][sub].raw = ol.mapping_entry(index, 0, 32)
        with pytest.raises(canopen.SdoAbortedError) as refused:
            sdo[ol.TPDO1_MAPPING][0].raw = 3  # 96 bits
        assert refused.value.code == 0x06040042
        # a mapping of its own: error code + statusword, sent on every SYNC once valid
        sdo[ol.TPDO1_MAPPING][1].raw = ol.mapping_entry(ol.ERROR_CODE, 0, 16)
        sdo[ol.TPDO1_MAPPING][2].raw = ol.mapping_entry(ol.STATUSWORD, 0, 16)
        sdo[ol.TPDO1_MAPPING][0].raw = 2
        sdo[ol.TPDO1_COMMUNICATION][1].raw = 0x182
        bus.node.tpdo.read()
        bus.node.nmt.state = 'OPERATIONAL'
        bus.network.sync.start(bus.config.control_period)
        tpdo = bus.node.tpdo[1]
        assert tpdo.wait_for_reception(TIMEOUT) is not None
        assert len(tpdo.data) == 4
        assert state_of(tpdo['Statusword'].raw) == SOD and tpdo['Error code'].raw == 0
        # an RPDO shorter than its mapping is not processed: EMCY 0x8210
        bus.network.send_message(0x202, b'\x06\x00')
        assert bus.node.emcy.wait(0x8210, timeout=TIMEOUT) is not None
        assert bus.mock.drive_state(2) == SOD
        # STOPPED: no SDO answer, no PDO
        bus.node.nmt.state = 'STOPPED'
        bus.node.sdo.RESPONSE_TIMEOUT = 0.3
        with pytest.raises(canopen.SdoCommunicationError):
            sdo[ol.STATUSWORD].raw
    finally:
        bus.close()


# --- 2. our master, judged by the standard ---------------------------------------------------
def _bus_order(rig, drive):
    """('cw', controlword, target) and ('sw', statusword, position) of one drive, bus order."""
    events = []
    for _, cob_id, data in rig.recorder.every():
        if cob_id == drive.rpdo_cob_id:
            events.append(('cw',) + struct.unpack('<Hl', data))
        elif cob_id == drive.tpdo_cob_id:
            events.append(('sw',) + struct.unpack('<Hl', data))
    return events


def _judge(events):
    """Check the conversation with one drive against the standard; return states seen."""
    reported = []  # states from the TPDOs so far
    sent = []  # controlwords sent, changes only
    previous = None  # last controlword sent
    last_position = None
    seen = []
    for kind, word, value in events:
        if kind == 'sw':
            state = state_of(word)
            if reported and state != reported[-1]:
                change = (reported[-1], state)
                # caused by one of the last two commands sent (the last may not have acted)
                commanded = any(TRANSITIONS.get((change[0], name)) == state
                                for before, word_sent in list(zip([0] + sent, sent))[-2:]
                                for name in commands_of(word_sent, before))
                assert commanded or change in AUTOMATIC, f'state change {change} not in CiA 402'
            if not reported or state != reported[-1]:
                seen.append(state)
            reported.append(state)
            last_position = value
            continue
        assert word & ~0x8F == 0, f'controlword 0x{word:04X}: bits outside the commands'
        names = commands_of(word, previous if previous is not None else 0)
        if word != previous:
            sent.append(word)
        if word != (previous or 0) and reported:  # 0: the controlword at power-up
            # A new command must be a transition of the standard from a state the master saw
            # (the newest TPDO may have come after the master's cycle began: the last two).
            recent = reported[-2:]
            valid = any((state, name) in TRANSITIONS for state in recent for name in names)
            low_phase = word & 0x80 == 0 and FAULT in recent  # fault reset: edge from 0
            assert valid or low_phase, (f'controlword 0x{word:04X} ({names}) after '
                                        f'{recent}: no CiA 402 transition')
            if 'enable operation' in names and OE not in recent:
                assert value == last_position, 'enable operation must not move the drive'
        previous = word
    return seen


def _last_state(rig, drive):
    return state_of(struct.unpack('<Hl', rig.recorder.of(drive.tpdo_cob_id)[-1][1])[0])


def test_our_master_speaks_cia_402_as_the_standard_writes_it():
    rig = SteppedRig()  # the test steps the SYNC: the same sequence on any machine
    feed = rig.config.drives[-1]
    try:
        assert all(n.configured for n in rig.master.snapshot().nodes)
        assert not [d for _, c, d in rig.recorder.every()
                    if ol.SDO_TX_BASE < c < ol.SDO_TX_BASE + 0x80 and d[0] == 0x80], \
            'a device refused a configuration write (SDO abort)'
        rig.sync(3)
        rig.enable(max_syncs=50)
        rig.generator.command_feed(0.002, 0.0)  # a move, so that holds and targets differ
        rig.sync(20)
        rig.master.quick_stop()
        rig.sync_until(lambda: _last_state(rig, feed) == SOD, 50, 'quick stop done')
        rig.enable(max_syncs=50)
        rig.mock.inject_fault(feed.node_id, 0x2310)
        rig.sync_until(lambda: _last_state(rig, feed) == FAULT, 50, 'FAULT reported')
        rig.sync(5)
        rig.enable(max_syncs=50)  # with the fault reset
        rig.master.enable(False)
        rig.sync_until(lambda: all(_last_state(rig, d) == RTSO for d in rig.config.drives), 50,
                       'all drives disabled')
    finally:
        rig.close()
    for drive in rig.config.drives:
        seen = _judge(_bus_order(rig, drive))
        assert seen[:4] == [SOD, RTSO, SO, OE], (drive.name, seen)
        assert seen[-1] == RTSO
    feed_seen = _judge(_bus_order(rig, feed))
    assert [s for s in feed_seen if s in (QSA, FAULT)] == [QSA, FAULT]


def test_the_judge_fails_a_master_or_a_drive_that_leaves_the_standard():
    good = [('sw', 0x0260, 0), ('cw', 0x06, 0), ('sw', 0x0231, 0), ('cw', 0x07, 0),
            ('sw', 0x0233, 0), ('cw', 0x0F, 0), ('sw', 0x1237, 0)]
    assert _judge(good) == [SOD, RTSO, SO, OE]
    skipping = [('sw', 0x0260, 0), ('cw', 0x0F, 0), ('sw', 0x0260, 0)]  # enable from SOD
    with pytest.raises(AssertionError, match='no CiA 402 transition'):
        _judge(skipping)
    jumping = [('sw', 0x0260, 0), ('cw', 0x06, 0), ('sw', 0x1237, 0)]  # SOD -> OE on shutdown
    with pytest.raises(AssertionError, match='not in CiA 402'):
        _judge(jumping)
    moving = good[:5] + [('cw', 0x0F, 50)]  # enable with a target that is not the position
    with pytest.raises(AssertionError, match='must not move'):
        _judge(moving)


def test_an_encoder_module_serves_a_plain_canopen_master():
    """SDO and TPDO carry the same angles; the TPDO goes out every Nth SYNC (type N)."""
    bus = PeerBus(node_id=1)
    try:
        node = canopen.RemoteNode(33, canopen.import_od(str(eds_files.ENCODER_EDS), 33))
        node.sdo.RESPONSE_TIMEOUT = 2.0
        bus.network.add_node(node)
        assert node.sdo[ol.DEVICE_TYPE].raw & 0xFFFF == 406  # the encoder profile's number
        node.sdo[ol.TPDO1_COMMUNICATION][2].raw = 3  # every 3rd SYNC
        node.tpdo.read()
        tpdo = node.tpdo[1]
        received = []
        tpdo.add_callback(lambda message: received.append(bytes(message.data)))
        node.nmt.state = 'OPERATIONAL'
        encoder = bus.mock.encoders[0]
        wait_for(lambda: encoder.nmt_state == ol.NMT_STATE_OPERATIONAL, TIMEOUT, what='started')
        for count in range(1, 33):  # SYNC by SYNC: 32 SYNCs after the start, TPDO at 3, 6, ...
            bus.network.send_message(ol.SYNC_COB_ID, b'')
            wait_for(lambda c=count: bus.mock.syncs >= c, TIMEOUT, what=f'SYNC {count}')
        wait_for(lambda: len(received) >= 10, TIMEOUT, what='ten TPDOs')
        assert len(received) == 10 and {len(data) for data in received} == {8}
        assert node.sdo[ol.JOINT_ANGLE][1].raw == tpdo[0].raw
        assert node.sdo[ol.JOINT_ANGLE][2].raw == tpdo[1].raw
        with pytest.raises(canopen.SdoAbortedError) as refused:
            node.sdo[ol.JOINT_ANGLE][1].raw = 5
        assert refused.value.code == 0x06010002  # read only
        node.sdo[ol.HEARTBEAT_PRODUCER_TIME].raw = 50
        assert node.nmt.wait_for_heartbeat(TIMEOUT) == 'OPERATIONAL'
        node.nmt.state = 'RESET'  # reset node: boot-up, PRE-OPERATIONAL, the EDS defaults
        node.nmt.wait_for_bootup(TIMEOUT)
        assert node.sdo[ol.TPDO1_COMMUNICATION][2].raw == 1
        assert node.sdo[ol.HEARTBEAT_PRODUCER_TIME].raw == 0
    finally:
        bus.close()


# --- 3. the simulated drive against the standard, over random commands ------------------------
_drive_channels = itertools.count()
STEPS = st.lists(st.one_of(
    st.tuples(st.just('controlword'), st.sampled_from(
        [0x00, 0x02, 0x06, 0x07, 0x0F, 0x80, 0x86, 0x8F, 0x04, 0x0B, 0x0E])),
    st.tuples(st.just('sync'), st.just(0)),
    st.tuples(st.just('fault'), st.just(0x2310)),
    st.tuples(st.just('quick stop option'), st.sampled_from([0, 2, 6])),
), min_size=1, max_size=40)


@settings(max_examples=60, deadline=None)
@given(steps=STEPS)
def test_the_simulated_drive_changes_state_only_as_cia_402_allows(steps):
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.02  # bounds the time disconnect() waits for its thread
    network.connect(interface='virtual', channel=f'test_drive_{next(_drive_channels)}')
    drive = Cia402Drive(5, canopen.import_od(str(eds_files.DRIVE_EDS), 5), threading.RLock())
    network.add_node(drive)
    try:
        drive.boot()
        assert drive.state == SOD  # power-up
        previous = 0
        for kind, value in steps:
            before = drive.state
            if kind == 'controlword':
                drive.set_data(ol.CONTROLWORD, 0, struct.pack('<H', value), check_writable=True)
                names = commands_of(value, previous)
                previous = value
                allowed = {TRANSITIONS[(before, n)] for n in names if (before, n) in TRANSITIONS}
            elif kind == 'sync':
                drive.sync_tick()
                allowed = {SOD} if before == QSA else set()  # 12: the ramp has ended
            elif kind == 'fault':
                drive.fault(value)
                allowed = {FAULT}
            else:
                drive.set_data(ol.QUICK_STOP_OPTION_CODE, 0, struct.pack('<h', value))
                allowed = set()
            option = drive.value(ol.QUICK_STOP_OPTION_CODE)
            if before == QSA and option not in range(5, 9):
                allowed.discard(OE)  # 16 only with options 5-8
            if before == OE and 'quick stop' in commands_of(value, 0) and option == 0:
                allowed.add(SOD)  # option 0: disable the drive function at once
            after = drive.state
            assert after == before or after in allowed, (before, kind, hex(value), after)
            assert state_of(drive.value(ol.STATUSWORD)) == after  # the OD says the same
            assert bool(drive.value(ol.ERROR_CODE)) == (after == FAULT)
    finally:
        network.disconnect()
