"""
The master's life cycle as frames on the bus: configure, activate, deactivate, close (no ROS).

What each step may send is the subject: configure only NMT and SDO (no SYNC, no RPDO, so
nothing can move), activate the cyclic traffic, deactivate a SHUTDOWN to every drive at the
target it holds, after which the control cycle answers no SYNC. Stepped rigs (simulated time,
the test sends the SYNCs) except where the master's own SYNC is the subject.
"""

import logging

from can.interfaces.virtual import VirtualBus
from can_rig import DeafBus, Rig, SteppedRig
import numpy as np
import pytest
from ros_support import wait_for
from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.drive_master import DriveMaster
from snake_path_follower.hardware.setpoints import SetpointGenerator


@pytest.fixture
def stepped():
    rig = SteppedRig(start=False)
    yield rig
    rig.close()


def _rpdos(rig, since=0):
    """(node id, controlword, target) of every RPDO on the bus from frame `since` on."""
    ids = {d.rpdo_cob_id: d.node_id for d in rig.config.drives}
    frames = []
    for _, cob_id, data in rig.recorder.every()[since:]:
        if cob_id in ids:
            frames.append((ids[cob_id], *ol.DRIVE_RPDO.unpack_from(data)))
    return frames


def _kill(master, bus):
    """Make a master vanish as a SIGKILLed process does: not one more frame from it."""
    master._stop.set()
    master.network.notifier.stop(1.0)  # its receive thread first: it would read a closed bus
    bus.shutdown()


def _heartbeats_seen(rig, count):
    """Return True once every node's heartbeat was on the bus at least `count` times."""
    nodes = [d.node_id for d in rig.config.drives] + [e.node_id for e in rig.config.encoders]
    return all(rig.recorder.count(ol.HEARTBEAT_BASE + n) >= count for n in nodes)


def test_configure_sends_no_sync_and_no_rpdo_until_activate():
    rig = Rig(start=False)  # the master is its own SYNC producer here
    try:
        rig.master.configure()
        assert rig.master.configured and not rig.master.active
        # Time passes as the nodes' heartbeats say (50 ms each): ten of them from every node.
        wait_for(lambda: _heartbeats_seen(rig, 10), 10.0, what='ten heartbeats of every node')
        assert rig.recorder.count(ol.SYNC_COB_ID) == 0
        assert _rpdos(rig) == []
        assert [data for _, data in rig.recorder.of(ol.NMT_COB_ID)] == [
            bytes([ol.NMT_PRE_OPERATIONAL, 0])]
        # Inactive, the master still watches the nodes: configured, heartbeat, no fault.
        wait_for(lambda: all(n.health == 'ok' and n.message.startswith('inactive')
                             for n in rig.master.snapshot().nodes), 5.0,
                 what='every node ok (inactive)')
        assert all(rig.mock.drive_state(d.node_id) == ol.SWITCH_ON_DISABLED
                   for d in rig.config.drives)
        rig.master.activate()
        assert rig.master.active
        wait_for(lambda: rig.recorder.count(ol.SYNC_COB_ID) >= 3 and len(_rpdos(rig)) >=
                 3 * len(rig.config.drives), 5.0, what='SYNC and RPDOs once active')
        assert bytes([ol.NMT_START, 0]) in [data for _, data in rig.recorder.of(ol.NMT_COB_ID)]
        rig.master.enable(True)
        wait_for(rig.enabled, 5.0, what='drives enabled once active')
    finally:
        rig.close()


def test_activate_before_configure_is_refused(stepped):
    with pytest.raises(RuntimeError, match='not configured'):
        stepped.master.activate()
    assert stepped.recorder.count(ol.NMT_COB_ID) == 0 and _rpdos(stepped) == []


def test_deactivate_holds_and_shuts_every_drive_down_and_answers_no_more_syncs(stepped):
    rig = stepped
    rig.master.configure()
    rig.master.activate()
    rig.enable()
    rig.sync(5)
    held = list(rig.master._targets)
    deactivated = len(rig.recorder.every())  # the answer to the last SYNC is in (sync())
    rig.master.deactivate()
    assert rig.master.configured and not rig.master.active
    shutdown = wait_for(lambda: (lambda f: f if len(f) == len(rig.config.drives) else None)(
        _rpdos(rig, since=deactivated)), 5.0, what='one SHUTDOWN RPDO per drive')
    assert [(cw, target) for _, cw, target in shutdown] == [(ol.CW_SHUTDOWN, t) for t in held]
    # A synchronous RPDO acts at the next SYNC (here the test's): every drive is disabled.
    rig.sync(answered=False)
    wait_for(lambda: all(rig.mock.drive_state(d.node_id) == ol.READY_TO_SWITCH_ON
                         for d in rig.config.drives), 5.0, what='every drive READY TO SWITCH ON')
    # The drives answer further SYNCs (still NMT operational); the master sends nothing back.
    answers = rig.recorder.count(rig.config.drives[-1].tpdo_cob_id)
    rig.sync(3, answered=False)
    wait_for(lambda: rig.recorder.count(rig.config.drives[-1].tpdo_cob_id) >= answers + 3, 5.0,
             what='the drives answering the SYNCs')
    assert len(_rpdos(rig, since=deactivated)) == len(rig.config.drives)
    assert not rig.master.snapshot().motion_allowed
    # Active again: enabled from where the drives are, nothing jumps.
    rig.master.activate()
    rig.enable()
    assert all(rig.mock.drive_state(d.node_id) == ol.OPERATION_ENABLED
               for d in rig.config.drives)
    assert list(rig.master._targets) == held


def test_close_then_configure_again_configures_every_node_anew(stepped):
    rig = stepped
    rig.master.start()
    rig.enable()
    rig.master.close()
    assert not rig.master.configured
    requests = rig.recorder.count(ol.SDO_RX_BASE + rig.config.drives[0].node_id)
    rig.master.configure()
    assert rig.recorder.count(ol.SDO_RX_BASE + rig.config.drives[0].node_id) >= 2 * requests
    assert all(n.configured for n in rig.master.snapshot().nodes)
    rig.master.activate()
    rig.enable()


@pytest.mark.parametrize('active', [False, True])
def test_stop_sends_shutdown_to_every_drive_from_inactive_and_active(stepped, caplog, active):
    rig = stepped
    rig.master.configure()
    if active:
        rig.master.activate()
        rig.enable()
    since = len(rig.recorder.every())
    with caplog.at_level(logging.INFO, logger='snake_path_follower.hardware.drive_master'):
        rig.master.stop()
    assert not rig.master.configured
    if not active:
        # No SYNC yet, so no drive has said by PDO where it is: none is sent a guessed target
        # (each is NMT pre-operational since configure, where no PDO acts anyway).
        assert 'shutdown: SHUTDOWN (power stage off) sent to 0 of 19 drives' in caplog.text
        assert _rpdos(rig, since=since) == []
        return
    shutdown = wait_for(lambda: (lambda f: f if len(f) == len(rig.config.drives) else None)(
        _rpdos(rig, since=since)), 5.0, what='one SHUTDOWN RPDO per drive')
    assert {cw for _, cw, _ in shutdown} == {ol.CW_SHUTDOWN}
    assert 'shutdown: SHUTDOWN (power stage off) sent to every drive (19)' in caplog.text
    if active:
        rig.sync(answered=False)
        wait_for(lambda: all(rig.mock.drive_state(d.node_id) == ol.READY_TO_SWITCH_ON
                             for d in rig.config.drives), 5.0,
                 what='every drive READY TO SWITCH ON')


def test_a_new_master_moves_nothing_a_dead_master_left_enabled_until_it_commands(stepped):
    # A master SIGKILLed mid-motion says nothing: its drives stay OPERATION ENABLED (and NMT
    # operational) with the last target it sent, ahead of where they lag. When the next
    # master starts the SYNC, a drive would go on towards that target before the new master's
    # first RPDO can act (a synchronous RPDO acts at the next SYNC).
    rig = stepped
    rig.master.start()
    rig.enable()
    for k in range(30):  # the feed as fast as it may go: its drive lags its target
        if k % 5 == 0:
            rig.generator.command_feed(0.2, 0.15, now=rig.sim())
        rig.sync()
    target = _rpdos(rig)[-1][2]
    assert abs(target - rig.mock.positions[-1]) > 100, (target, rig.mock.positions[-1])
    _kill(rig.master, rig.bus)
    stood = rig.mock.positions.copy()

    since = len(rig.recorder.every())
    rig.bus = VirtualBus(channel=rig.channel)
    rig.generator = SetpointGenerator(rig.config)
    rig.master = DriveMaster(rig.config, rig.generator, bus=rig.bus, clock=rig.sim,
                             sync_producer=False)
    rig.master.start()
    # Nothing moves (by less than a count: the lag's last fraction towards a whole count).
    rig.sync(5)
    assert np.abs(rig.mock.positions - stood).max() < 1.0, rig.mock.positions - stood
    rig.enable()
    rig.sync(5)
    assert np.abs(rig.mock.positions - stood).max() < 1.0, rig.mock.positions - stood
    # Every target the new master sent is where its drive stood.
    for node_id, _, sent in _rpdos(rig, since=since):
        index = [d.node_id for d in rig.config.drives].index(node_id)
        assert abs(sent - stood[index]) < 1.0, (node_id, sent, stood[index])


@pytest.mark.parametrize('unheard_syncs', [1, 10])
def test_a_new_master_sends_a_drive_nothing_until_it_has_heard_where_it_is(
        stepped, unheard_syncs):
    # Seen after a bridge restart: the feed drive's first TPDO was not yet in the new master's
    # view. It sent that drive SHUTDOWN with a guessed target of 0, held that 0 as "the last
    # target" once the TPDO said the drive was still enabled (the dead master left it so), and
    # enabled it: the drive ran home. Here the new master misses the first TPDOs of a drive.
    rig = stepped
    rig.master.start()
    rig.enable()
    for k in range(20):
        if k % 5 == 0:
            rig.generator.command_feed(0.1, 0.05, now=rig.sim())
        rig.sync()
    _kill(rig.master, rig.bus)
    stood = rig.mock.positions.copy()
    assert np.abs(stood).min() > 100, stood  # a target of 0 would move every drive
    drive = rig.config.drives[0]
    since = len(rig.recorder.every())
    rig.bus = DeafBus(channel=rig.channel)
    rig.bus.deaf_to.add(drive.tpdo_cob_id)
    rig.generator = SetpointGenerator(rig.config)
    rig.master = DriveMaster(rig.config, rig.generator, bus=rig.bus, clock=rig.sim,
                             sync_producer=False)
    rig.master.start()
    rig.master.enable(True)
    rig.sync(unheard_syncs)
    assert [f for f in _rpdos(rig, since=since) if f[0] == drive.node_id] == []
    assert {f[0] for f in _rpdos(rig, since=since)} == \
        {d.node_id for d in rig.config.drives[1:]}  # the others are commanded as usual
    rig.bus.deaf_to.clear()
    rig.sync_until(rig.enabled, 20, 'all drives enabled')
    rig.sync(5)
    assert np.abs(rig.mock.positions - stood).max() < 1.0, rig.mock.positions - stood
    sent = [target for node_id, _, target in _rpdos(rig, since=since) if node_id == drive.node_id]
    assert sent and all(abs(t - stood[0]) < 1.0 for t in sent), (sent[:5], stood[0])
