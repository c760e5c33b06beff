"""Node health bookkeeping of the master (`hardware.node_health`): pure, on a test clock."""

from can_rig import SimClock
from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.bus_config import BusConfig
from snake_path_follower.hardware.node_health import ERROR, NodeHealth, OK

CONFIG = BusConfig.from_dict({})
ENABLED = ol.STATUSWORD_OF_STATE[ol.OPERATION_ENABLED]


def _healthy(clock, active=True, answered=1):
    """Every node configured, heard and answering SYNC `answered` at the clock's time."""
    health = NodeHealth(CONFIG, clock, bus_time=False)
    for node in health.nodes:
        node.configured = True
        health.heartbeat(node, ol.NMT_STATE_OPERATIONAL, clock())
    for node in health.drives:
        health.drive_tpdo(node, ENABLED, 0, clock(), answered)
    for node in health.encoders:
        health.encoder_tpdo(node, 0, 0, clock(), answered)
    return health


def _judge(health, clock, answered=1, active=True, started_at=0.0):
    return health.judge(clock(), active, answered, started_at)


def test_every_node_heard_and_answering_is_ok():
    clock = SimClock()
    health = _healthy(clock)
    changed, events = _judge(health, clock)
    assert changed and len(events) == len(health.nodes)
    assert all(n.health == 'ok' and n.level == OK for n in health.nodes)
    assert health.drives[0].message == 'operation enabled'
    assert not _judge(health, clock)[0], 'no change, nothing changed'


def test_a_lost_heartbeat_turns_the_node_stale_after_the_timeout_only():
    clock = SimClock()
    health = _healthy(clock)
    _judge(health, clock)
    clock.advance(CONFIG.heartbeat_timeout * 0.9)
    for node in health.nodes[1:]:
        health.heartbeat(node, ol.NMT_STATE_OPERATIONAL, clock())
    assert health.nodes[0].health == 'ok' and not _judge(health, clock)[0]
    clock.advance(CONFIG.heartbeat_timeout * 0.2)
    changed, _ = _judge(health, clock)
    assert changed and health.nodes[0].health == 'stale'
    assert health.nodes[0].message == 'stale: heartbeat lost' and health.nodes[0].level == ERROR
    assert health.largest_frame_gap > 0.0


def test_missing_tpdos_are_counted_in_answered_syncs():
    clock = SimClock()
    health = _healthy(clock)
    syncs = round(CONFIG.encoder_timeout / CONFIG.control_period)
    encoder = health.encoders[0]
    assert _judge(health, clock, answered=1 + syncs)[1] and encoder.health == 'ok'
    _judge(health, clock, answered=2 + syncs)
    assert encoder.health == 'stale' and encoder.message == 'stale: no TPDO'
    health.encoder_tpdo(encoder, 1, 2, clock(), 2 + syncs)
    _judge(health, clock, answered=2 + syncs)
    assert encoder.health == 'ok' and (encoder.previous_pitch, encoder.pitch) == (0, 1)


def test_faults_by_emcy_and_statusword_and_their_reset():
    clock = SimClock()
    health = _healthy(clock)
    drive = health.drives[3]
    health.emcy(drive, 0x2310, clock())
    _judge(health, clock)
    assert drive.health == 'fault' and drive.message == 'fault: EMCY 0x2310'
    health.drive_tpdo(drive, ol.STATUSWORD_OF_STATE[ol.FAULT], 0, clock(), 1)
    _judge(health, clock)
    assert drive.message == 'fault: FAULT, EMCY 0x2310'
    health.emcy(drive, 0x0000, clock())
    health.drive_tpdo(drive, ENABLED, 0, clock(), 1)
    _judge(health, clock)
    assert drive.health == 'ok'


def test_a_boot_up_unconfigures_the_node():
    clock = SimClock()
    health = _healthy(clock)
    node = health.encoders[2]
    assert not health.heartbeat(node, ol.NMT_STATE_OPERATIONAL, clock())
    assert health.heartbeat(node, ol.NMT_STATE_BOOTUP, clock())
    assert node.boots == 1 and not node.configured
    _judge(health, clock)
    assert node.health == 'stale' and 'booted' in node.message


def test_grace_after_start_inactive_nodes_and_late_judgements():
    clock = SimClock()
    health = NodeHealth(CONFIG, clock, bus_time=False)
    for node in health.nodes:
        node.configured = True
    _judge(health, clock, started_at=clock())
    assert all(n.health == 'ok' and n.message == 'waiting for heartbeat' for n in health.nodes)
    health = _healthy(clock)
    _judge(health, clock, active=False)
    assert health.drives[0].message == 'inactive, operation enabled'
    # a judgement long after the last one is late: it turns no healthy node stale
    health = _healthy(clock)
    _judge(health, clock)
    clock.advance(CONFIG.heartbeat_timeout * 2)
    _judge(health, clock)
    assert health.late_cycles == 1 and all(n.health == 'ok' for n in health.nodes)
    clock.advance(CONFIG.control_period)
    _judge(health, clock)
    assert all(n.health == 'stale' for n in health.nodes)


def test_frames_are_timed_by_their_stamps_on_the_bus_clock():
    clock = SimClock()
    health = NodeHealth(CONFIG, clock, bus_time=False)
    assert health.frame_time(123.0) == clock()  # a test clock: as seen
    health = NodeHealth(CONFIG, bus_time=True)
    assert health.frame_time(None) == health.newest_frame == health.newest_seen
