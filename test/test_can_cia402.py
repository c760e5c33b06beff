"""The CiA 402 decisions of the master (`hardware.cia402`): pure functions, no bus."""

from canopen.profiles.p402 import State402
from snake_path_follower.hardware import cia402, object_layout as ol


def test_state_decoding_and_controlword_walk():
    for state, word in ol.STATUSWORD_OF_STATE.items():
        assert cia402.decode_state(word) == state
        assert cia402.decode_state(word | ol.SW_REMOTE | ol.SW_TARGET_REACHED) == state
    walk = [ol.SWITCH_ON_DISABLED, ol.READY_TO_SWITCH_ON, ol.SWITCHED_ON, ol.OPERATION_ENABLED]
    assert [cia402.next_controlword(s, ol.GOAL_ENABLED) for s in walk] == [
        ol.CW_SHUTDOWN, ol.CW_SWITCH_ON, ol.CW_ENABLE_OPERATION, ol.CW_ENABLE_OPERATION]
    assert cia402.next_controlword(ol.FAULT, ol.GOAL_ENABLED, 0) == ol.CW_FAULT_RESET
    assert cia402.next_controlword(ol.FAULT, ol.GOAL_ENABLED, ol.CW_FAULT_RESET) == 0
    assert cia402.next_controlword(ol.FAULT, ol.GOAL_DISABLED, 0) == 0
    assert cia402.next_controlword(ol.OPERATION_ENABLED, ol.GOAL_QUICK_STOP) == ol.CW_QUICK_STOP


def test_the_table_is_canopens_and_every_statusword_has_one_state():
    for word in range(0x10000):
        matches = [s for s, (mask, value) in State402.SW_MASK.items() if word & mask == value]
        assert len(matches) <= 1
        assert cia402.decode_state(word) == (matches[0] if matches else ol.UNKNOWN)
    assert cia402.state_of(None) == ol.UNKNOWN
    # the layout's controlwords are canopen's commands
    assert (ol.CW_SHUTDOWN, ol.CW_SWITCH_ON, ol.CW_ENABLE_OPERATION, ol.CW_QUICK_STOP,
            ol.CW_DISABLE_VOLTAGE) == (State402.CW_SHUTDOWN, State402.CW_SWITCH_ON,
                                       State402.CW_OPERATION_ENABLED, State402.CW_QUICK_STOP,
                                       State402.CW_DISABLE_VOLTAGE)


def test_drive_command_follows_commands_and_holds_otherwise():
    enabled = ol.OPERATION_ENABLED
    # motion: the setpoint, rounded and clamped to I32
    assert cia402.drive_command(enabled, ol.GOAL_ENABLED, False, ol.CW_ENABLE_OPERATION, 10,
                                12, 99.6, 5.0) == (ol.CW_ENABLE_OPERATION, 100)
    assert cia402.drive_command(enabled, ol.GOAL_ENABLED, False, ol.CW_ENABLE_OPERATION, 10,
                                12, 1e12, 5.0)[1] == ol.INT32_MAX
    # no motion, enabled: hold the last target whatever the position
    assert cia402.drive_command(enabled, ol.GOAL_ENABLED, False, ol.CW_ENABLE_OPERATION, 10,
                                500, None, 5.0) == (ol.CW_ENABLE_OPERATION, 10)
    # not enabled: the target follows the position within the ramp step
    assert cia402.drive_command(ol.SWITCH_ON_DISABLED, ol.GOAL_DISABLED, False,
                                ol.CW_SHUTDOWN, 10, 500, None, 5.0) == (ol.CW_SHUTDOWN, 15)
    assert cia402.drive_command(ol.SWITCH_ON_DISABLED, ol.GOAL_DISABLED, False,
                                ol.CW_SHUTDOWN, 10, -500, None, 5.0) == (ol.CW_SHUTDOWN, 5)
    assert cia402.drive_command(ol.SWITCH_ON_DISABLED, ol.GOAL_DISABLED, False,
                                ol.CW_SHUTDOWN, 10, 12, None, 5.0) == (ol.CW_SHUTDOWN, 12)
    # first sight: the target is the position; nothing known: nothing sent
    assert cia402.drive_command(ol.SWITCH_ON_DISABLED, ol.GOAL_DISABLED, False, 0, None, 42,
                                None, 5.0) == (ol.CW_SHUTDOWN, 42)
    assert cia402.drive_command(ol.UNKNOWN, ol.GOAL_DISABLED, False, 0, None, None, None,
                                5.0) is None


def test_drive_command_enables_only_on_target_and_resets_faults_only_when_armed():
    # SWITCHED ON, target not yet at the position: switch on, not enable
    assert cia402.drive_command(ol.SWITCHED_ON, ol.GOAL_ENABLED, False, ol.CW_SWITCH_ON, 10,
                                30, None, 5.0) == (ol.CW_SWITCH_ON, 15)
    assert cia402.drive_command(ol.SWITCHED_ON, ol.GOAL_ENABLED, False, ol.CW_SWITCH_ON, 28,
                                30, None, 5.0) == (ol.CW_ENABLE_OPERATION, 30)
    # a fault is reset (rising edge of bit 7) only while armed
    assert cia402.drive_command(ol.FAULT, ol.GOAL_ENABLED, True, 0, 0, 0, None,
                                5.0)[0] == ol.CW_FAULT_RESET
    assert cia402.drive_command(ol.FAULT, ol.GOAL_ENABLED, True, ol.CW_FAULT_RESET, 0, 0,
                                None, 5.0)[0] == ol.CW_DISABLE_VOLTAGE
    assert cia402.drive_command(ol.FAULT, ol.GOAL_ENABLED, False, 0, 0, 0, None,
                                5.0)[0] == ol.CW_DISABLE_VOLTAGE
    assert cia402.is_fault(ol.FAULT_REACTION_ACTIVE) and not cia402.is_fault(ol.SWITCHED_ON)


def test_a_drive_whose_position_is_unknown_is_sent_nothing():
    # Seen after a bridge restart: the feed drive's first TPDO not yet in, its target a
    # guess (0), sent with SHUTDOWN and then held as "the last target" with ENABLE
    # OPERATION to a drive the dead master had left enabled: the drive ran home.
    for state in (ol.UNKNOWN, ol.OPERATION_ENABLED, ol.SWITCHED_ON, ol.READY_TO_SWITCH_ON,
                  ol.SWITCH_ON_DISABLED, ol.FAULT):
        for goal in (ol.GOAL_ENABLED, ol.GOAL_DISABLED, ol.GOAL_QUICK_STOP):
            for previous_target in (None, 0, 48800):
                assert cia402.drive_command(state, goal, True, 0, previous_target, None, None,
                                            196.0) is None, (state, goal, previous_target)
    # Its first TPDO in: the first target is where it is, whatever state it was left in.
    for state in (ol.OPERATION_ENABLED, ol.SWITCHED_ON):
        assert cia402.drive_command(state, ol.GOAL_ENABLED, False, 0, None, 48800, None,
                                    196.0) == (ol.CW_ENABLE_OPERATION, 48800)
