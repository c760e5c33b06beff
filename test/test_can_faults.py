"""
The fault table of the bridge, row by row, on the CAN protocol (doc/hardware_bridge.md).

Each row: the fault starts while commands stream; the master reports the node (or the bus)
and the cause within two 50 ms periods (timed on the SteppedRig's simulated clock, so a slow
machine does not change the answer), holds every drive (no target changes), logs it once,
stays in the fault while the cause lasts, and clears (motion possible again) only once the
cause is gone. SYNC send errors need the master's own SYNC producer: that row runs in real
time (Rig) with generous bounds.
"""

import logging
import math
import struct

import can
from can.interfaces.virtual import VirtualBus
from can_rig import FlakyBus, Rig, SteppedRig
import numpy as np
import pytest
from ros_support import wait_for
from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.drive_master import SETTLE_TIMEOUT

DETECTION = 0.1  # s: two 50 ms heartbeat / encoder periods


class FailingRpdoBus(VirtualBus):
    """Sends of the master's RPDOs fail (transmit queue full) while `failing` is set."""

    failing = False

    def send(self, msg, timeout=None):
        if self.failing and msg.arbitration_id & 0x780 == ol.RPDO1_BASE:
            raise can.CanOperationError('Transmit buffer full (simulated)', 105)
        super().send(msg, timeout)


class FailingSyncBus(VirtualBus):
    """Sends of SYNC fail while `failing` is set (the master's periodic SYNC task)."""

    failing = False

    def send(self, msg, timeout=None):
        if self.failing and msg.arbitration_id == ol.SYNC_COB_ID:
            raise can.CanOperationError('Transmit buffer full (simulated)', 105)
        super().send(msg, timeout)


class DroppingBus(VirtualBus):
    """The master's receive side loses one drive's TPDO (COB-ID 0x18C) while `dropping`."""

    dropping = False

    def _recv_internal(self, timeout):
        msg, filtered = super()._recv_internal(timeout)
        if msg is not None and self.dropping and msg.arbitration_id == ol.TPDO1_BASE + 12:
            return None, filtered
        return msg, filtered


def _emcy(rig, node_id, code):
    rig._sync_bus.send(can.Message(arbitration_id=ol.EMCY_BASE + node_id,
                                   data=struct.pack('<HB5s', code, 1 if code else 0, b''),
                                   is_extended_id=False))


def _command(rig, k):
    q = np.zeros(12)
    q[0] = 0.1 * math.sin(0.05 * k)
    rig.generator.command_joints(q, np.zeros(12), now=rig.sim())


def _targets(rig):
    return [struct.unpack('<Hl', rig.recorder.of(d.rpdo_cob_id)[-1][1])[1]
            for d in rig.config.drives]


def _fault_message(rig, node_id):
    snapshot = rig.master.snapshot()
    if node_id is None:
        return '; '.join(snapshot.bus_faults)
    node = next(n for n in snapshot.nodes if n.node_id == node_id)
    return node.message if node.health != 'ok' else ''


# name, node id (None: the bus), cause, cure, expected message, how it clears
ROWS = {
    'lost heartbeat': (7, lambda r: r.mock.stop_heartbeat(7), lambda r: r.mock.restore(7),
                       'heartbeat lost'),
    'silent encoder': (34, lambda r: r.mock.silence_encoder(34), lambda r: r.mock.restore(34),
                       'no TPDO'),
    'EMCY from a drive': (5, lambda r: _emcy(r, 5, 0x4310), lambda r: _emcy(r, 5, 0),
                          'EMCY 0x4310'),
    'EMCY from an encoder module': (33, lambda r: _emcy(r, 33, 0x5000),
                                    lambda r: _emcy(r, 33, 0), 'EMCY 0x5000'),
    'drive FAULT': (19, lambda r: r.mock.inject_fault(19, 0x2310),
                    lambda r: r.master.enable(True), 'FAULT'),
    'TPDO silence': (12, lambda r: setattr(DroppingBus, 'dropping', True),
                     lambda r: setattr(DroppingBus, 'dropping', False), 'no TPDO'),
    'RPDO send errors': (None, lambda r: setattr(FailingRpdoBus, 'failing', True),
                         lambda r: setattr(FailingRpdoBus, 'failing', False),
                         'RPDO sends failing'),
    'bus off': (None, lambda r: setattr(FlakyBus, 'failing', True),
                lambda r: setattr(FlakyBus, 'failing', False), 'RPDO sends failing'),
}


@pytest.mark.parametrize('row', list(ROWS))
def test_fault_table_row(row, caplog):
    node_id, cause, cure, expected = ROWS[row]
    bus_class = {'RPDO send errors': FailingRpdoBus, 'bus off': FlakyBus,
                 'TPDO silence': DroppingBus}.get(row, VirtualBus)
    rig = SteppedRig(bus_class=bus_class)
    caplog.set_level(logging.INFO, logger='snake_path_follower.hardware.drive_master')
    try:
        rig.sync(20)
        rig.enable()
        for k in range(20):
            _command(rig, k)
            rig.sync()
        assert rig.enabled()
        sending = node_id is not None
        caplog.clear()
        injected = rig.sim()
        cause(rig)
        for k in range(int(round(DETECTION / rig.period)) + 1):
            if _fault_message(rig, node_id):
                break
            _command(rig, k)
            rig.sync(answered=sending)
        detected = rig.sim() - injected
        message = _fault_message(rig, node_id)
        assert expected in message, f'{row}: {message!r} after {detected * 1e3:.0f} ms'
        print(f'{row}: detected after {detected * 1e3:.0f} ms of bus time: {message}')
        assert detected <= DETECTION + 1e-9
        assert not rig.master.snapshot().motion_allowed
        if sending:  # every drive holds: no target changes while commands keep coming
            rig.sync()
            held = _targets(rig)
            for k in range(30):
                _command(rig, k)
                rig.sync()
            enabled = [i for i, s in enumerate(rig.master.snapshot().drive_state)
                       if s == ol.OPERATION_ENABLED]
            now = _targets(rig)
            assert all(now[i] == held[i] for i in enabled)
        else:
            rig.sync(30, answered=False)
        assert expected in _fault_message(rig, node_id), 'the fault lasts while its cause does'
        assert not rig.master.snapshot().motion_allowed
        name = (f'(node {node_id})' if node_id is not None else 'CAN bus fault')
        lines = [r for r in caplog.records if r.levelno >= logging.ERROR
                 and name in r.getMessage()]  # (a starved simulated robot logs its own)
        assert len(lines) == 1, [r.getMessage() for r in lines]  # logged once
        cure(rig)
        rig.sync_until(rig.enabled, 50, f'{row}: motion possible again after the cure')
        assert not _fault_message(rig, node_id)
        info = [r.getMessage() for r in caplog.records if r.levelno == logging.INFO]
        assert any('back' in m or 'succeed again' in m for m in info), info
    finally:
        FailingRpdoBus.failing = FlakyBus.failing = DroppingBus.dropping = False
        rig.close()


def test_an_encoder_emcy_blocks_motion_until_the_encoder_clears_it_and_enable_says_so():
    rig = SteppedRig()
    try:
        rig.sync(20)
        rig.enable()
        _emcy(rig, 33, 0x5000)
        rig.sync(3)
        rig.master.enable(True)  # a fault reset cannot clear an encoder module's error
        rig.sync(20)
        assert not rig.enabled()
        assert 'joint_1: fault: EMCY 0x5000' in rig.master.motion_blockers()
        _emcy(rig, 33, 0)
        rig.sync_until(rig.enabled, 10, 'motion after the encoder cleared its EMCY')
        assert rig.master.motion_blockers() == ''
    finally:
        rig.close()


def test_a_drive_that_never_reaches_its_held_target_is_a_fault_after_the_settle_timeout(
        caplog):
    rig = SteppedRig()
    caplog.set_level(logging.INFO, logger='snake_path_follower.hardware.drive_master')
    try:
        def command(k):  # joint 1 bends in pitch and yaw: every one of its cables moves
            q = np.zeros(12)
            q[0] = q[1] = 0.2 * math.sin(0.05 * k)
            rig.generator.command_joints(q, np.zeros(12), now=rig.sim())

        rig.sync(20)
        rig.enable()
        for k in range(20):
            command(k)
            rig.sync()
        rig.mock.jam(1)  # joint 1's first cable stops; its target runs on
        for k in range(20, 40):
            command(k)
            rig.sync()
        # A hold (another node lost and back): the motion restarts only once every drive
        # is at the target it holds, which the jammed one never reaches.
        rig.mock.stop_heartbeat(7)
        rig.sync_until(lambda: not rig.enabled(), 20, 'the hold')
        rig.mock.restore(7)
        rig.sync_until(lambda: 'settling' in rig.master.snapshot().hold_reason, 50,
                       'settling after the hold')
        started = rig.sim()
        rig.sync_until(lambda: rig.master.snapshot().settle_fault, 300, 'the settle fault')
        waited = rig.sim() - started
        assert SETTLE_TIMEOUT < waited <= SETTLE_TIMEOUT + 3 * rig.period + 1e-9
        snapshot = rig.master.snapshot()
        assert 'cable_1_0' in snapshot.settle_fault and not snapshot.motion_allowed
        assert 'did not reach' in rig.master.motion_blockers()
        rig.sync(10)
        errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR
                  and 'did not reach' in r.getMessage()]
        assert len(errors) == 1, errors  # logged once
        rig.mock.restore(1)
        rig.sync_until(rig.enabled, 200, 'motion once the drive reaches its target')
        assert rig.master.snapshot().settle_fault == ''
        assert any('fault over' in r.getMessage() for r in caplog.records)
    finally:
        rig.close()


@pytest.mark.parametrize('node_id, answered_at_start', [(1, True), (33, True), (7, False)])
def test_a_node_that_boots_after_its_configuration_is_configured_again(
        node_id, answered_at_start, caplog):
    # A device powered up late or power-cycled is back at its EDS defaults: no heartbeat,
    # no PDOs. Before, the master kept 'stale: heartbeat lost' for ever (seen at start-up
    # of the simulated robot in its own process, about 1 in 4 on a loaded machine).
    rig = SteppedRig()
    caplog.set_level(logging.INFO, logger='snake_path_follower.hardware.drive_master')
    try:
        rig.sync(20)
        rig.enable()
        if not answered_at_start:  # as if its SDO configuration had failed at start
            status = next(n for n in rig.master.drives if n.node_id == node_id)
            status.configured, status.config_error = False, 'SDO configuration failed'
            rig.sync_until(lambda: not rig.enabled(), 5, 'held for the unconfigured node')
        caplog.clear()
        rig.mock.reboot(node_id)

        def configured_again():
            return any('configured again' in r.getMessage() for r in caplog.records)

        # Seen as a fault while it is configured again, unless that took less than a cycle.
        rig.sync_until(lambda: _fault_message(rig, node_id) or configured_again(), 5,
                       'the boot-up reported')
        message = _fault_message(rig, node_id)
        if message:
            assert 'booted' in message or 'not operational' in message or \
                'SDO configuration failed' in message, message
            assert not rig.master.snapshot().motion_allowed
        rig.sync_until(rig.enabled, 100, 'motion possible again once it is configured')
        assert not _fault_message(rig, node_id)
        node = next(n for n in rig.master.snapshot().nodes if n.node_id == node_id)
        assert node.configured and node.nmt_state == ol.NMT_STATE_OPERATIONAL
        said = [r.getMessage() for r in caplog.records if f'(node {node_id})' in r.getMessage()]
        assert any('configured again' in m for m in said), said
    finally:
        rig.close()


@pytest.mark.filterwarnings('ignore::pytest.PytestUnhandledThreadExceptionWarning')
def test_sync_send_errors_are_counted_reported_and_logged_once(caplog):
    rig = Rig(bus_class=FailingSyncBus)
    caplog.set_level(logging.INFO)
    try:
        rig.master.enable(True)
        wait_for(rig.enabled, 10.0, what='enabled')
        caplog.clear()
        FailingSyncBus.failing = True
        wait_for(lambda: rig.master.snapshot().sync_errors > 50, 10.0,
                 what='SYNC send errors counted')
        snapshot = rig.master.snapshot()
        assert any('SYNC send failing' in f for f in snapshot.bus_faults)
        assert not snapshot.motion_allowed
        errors = [r for r in caplog.records if r.levelno >= logging.ERROR
                  and r.name.startswith('snake_path_follower')]
        # the bus fault, and the TPDOs that stop without SYNC (one line per cause and cycle
        # in which nodes time out): a few lines for 50+ failing periods, not one per period
        assert len(errors) <= 4, [r.getMessage() for r in errors]
        assert not [r for r in caplog.records if r.name.startswith('can')
                    and r.levelno >= logging.ERROR], 'python-can tracebacks every period'
        assert not [r for r in caplog.records if 'restarted' in r.getMessage()]
        FailingSyncBus.failing = False
        wait_for(rig.enabled, 10.0, what='motion possible again after the errors')
        assert not rig.master.snapshot().bus_faults
    finally:
        FailingSyncBus.failing = False
        rig.close()
