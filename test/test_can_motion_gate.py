"""The motion decision of the master's control cycle (`hardware.motion_gate`), no bus."""

import logging

import numpy as np
from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.event_log import EventLog
from snake_path_follower.hardware.motion_gate import hold_reason, MotionGate, SETTLE_TIMEOUT

NAMES = ['a', 'b', 'c']
STEP = np.array([10.0, 10.0, 10.0])


def _gate():
    return MotionGate(NAMES, STEP, EventLog(logging.getLogger('test_motion_gate'), lambda: 0.0))


def test_motion_needs_the_goal_enabled_drives_healthy_nodes_and_no_bus_fault():
    gate = _gate()
    on = (ol.GOAL_ENABLED, True, [], [], True, [0, 0, 0], [0, 0, 0])
    assert gate.allows(0.0, *on) == (True, '', '')
    assert not gate.allows(0.0, ol.GOAL_DISABLED, *on[1:])[0]
    assert not gate.allows(0.0, ol.GOAL_ENABLED, False, *on[2:])[0]
    assert not gate.allows(0.0, ol.GOAL_ENABLED, True, ['a stale'], *on[3:])[0]
    assert not gate.allows(0.0, ol.GOAL_ENABLED, True, [], ['SYNC send failing'], *on[4:])[0]


def test_a_motion_start_waits_for_the_drives_to_settle_then_it_is_a_fault():
    gate = _gate()
    start = (ol.GOAL_ENABLED, True, [], [], False)
    assert gate.allows(0.0, *start, [0, 0, 0], [4, -5, 0]) == (True, '', '')  # half a step
    motion, settling, fault = gate.allows(0.0, *start, [0, None, 0], [6, 0, 0])
    assert not motion and fault == ''
    assert settling == 'holding: drives settling on their targets: a (+6 counts), ' \
        'b (no target yet)'
    motion, settling, fault = gate.allows(SETTLE_TIMEOUT + 0.1, *start, [0, 0, 0], [6, 0, 0])
    assert not motion and 'did not reach their held targets' in fault
    assert settling == 'holding: ' + fault
    assert gate.allows(SETTLE_TIMEOUT + 0.2, *start, [0, 0, 0], [0, 0, 0]) == (True, '', '')


def test_hold_reasons_in_order_of_precedence():
    assert hold_reason(ol.GOAL_QUICK_STOP, ['bus'], ['a stale'], False, 's', 'p') == \
        'drives quick_stop'
    assert hold_reason(ol.GOAL_ENABLED, ['bus'], ['a stale'], False, 's', 'p') == 'holding: bus'
    assert hold_reason(ol.GOAL_ENABLED, [], ['a stale'], False, 's', 'p') == 'holding: a stale'
    assert hold_reason(ol.GOAL_ENABLED, [], [], False, 's', 'p') == 'enabling drives'
    assert hold_reason(ol.GOAL_ENABLED, [], [], True, 's', 'p') == 's'
    assert hold_reason(ol.GOAL_ENABLED, [], [], True, '', 'p') == 'p'
