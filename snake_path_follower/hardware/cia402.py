"""
The CiA 402 state machine as the master walks it by PDO: state decoding and each drive's command.

Pure functions, no bus and no threads: the master's control cycle calls them once per drive
and SYNC. The statusword table is canopen's own (`canopen.profiles.p402.State402.SW_MASK`),
not a copy; the state names are canopen's too (object_layout's constants spell the same
strings). canopen's BaseNode402 setters are not used to walk the states: they block for SDO
round trips and walk one drive at a time, where the master walks 19 drives at once, one
transition per SYNC, by the controlword in each drive's RPDO.
"""

from typing import Optional, Tuple

from canopen.profiles.p402 import State402

from snake_path_follower.hardware import object_layout as ol

FAULT_STATES = (ol.FAULT, ol.FAULT_REACTION_ACTIVE)

# The layout's names are canopen's: a rename on either side fails here, at import.
if set(State402.SW_MASK) != set(ol.STATUSWORD_OF_STATE):
    raise ImportError('CiA 402 state names of object_layout and canopen differ')


def decode_state(statusword: int) -> str:
    """Return the CiA 402 state name of a statusword (canopen's table; UNKNOWN if none)."""
    for state, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return state
    return ol.UNKNOWN


def state_of(statusword: Optional[int]) -> str:
    """Return the state of a statusword, UNKNOWN while none was received."""
    return ol.UNKNOWN if statusword is None else decode_state(statusword)


def is_fault(state: str) -> bool:
    """Say whether a drive in `state` is in FAULT or reacting to one."""
    return state in FAULT_STATES


def next_controlword(state: str, goal: str, previous_controlword: int = 0) -> int:
    """
    Return the controlword that moves a drive in `state` one transition towards `goal`.

    Sent in the RPDO every control period while the statusword (TPDO) is watched, this walks
    all drives through the state machine at once, one transition per period: enabled =
    SWITCH ON DISABLED -> shutdown -> READY TO SWITCH ON -> switch on -> SWITCHED ON -> enable
    operation -> OPERATION ENABLED; a FAULT is reset by a rising edge of bit 7 (the controlword
    alternates 0x00 / 0x80); QUICK STOP ACTIVE is left through disable voltage.
    disabled = shutdown (READY TO SWITCH ON, power stage off); quick_stop = quick stop command
    from OPERATION ENABLED (the drive then ramps down and goes to SWITCH ON DISABLED).
    """
    if goal == ol.GOAL_QUICK_STOP:
        if state in (ol.OPERATION_ENABLED, ol.QUICK_STOP_ACTIVE):
            return ol.CW_QUICK_STOP
        return ol.CW_DISABLE_VOLTAGE
    if is_fault(state):
        if goal != ol.GOAL_ENABLED or state == ol.FAULT_REACTION_ACTIVE:
            return ol.CW_DISABLE_VOLTAGE
        # Rising edge on bit 7: alternate between 0 and fault reset.
        if previous_controlword & ol.CW_BIT_FAULT_RESET:
            return ol.CW_DISABLE_VOLTAGE
        return ol.CW_FAULT_RESET
    if goal == ol.GOAL_DISABLED:
        if state == ol.QUICK_STOP_ACTIVE:
            return ol.CW_QUICK_STOP  # let the ramp finish; the drive then disables itself
        return ol.CW_SHUTDOWN
    # goal enabled
    if state == ol.SWITCH_ON_DISABLED:
        return ol.CW_SHUTDOWN
    if state == ol.READY_TO_SWITCH_ON:
        return ol.CW_SWITCH_ON
    if state in (ol.SWITCHED_ON, ol.OPERATION_ENABLED):
        return ol.CW_ENABLE_OPERATION
    if state == ol.QUICK_STOP_ACTIVE:
        return ol.CW_DISABLE_VOLTAGE
    return ol.CW_SHUTDOWN  # NOT READY TO SWITCH ON / UNKNOWN: wait in a harmless command


def drive_command(state: str, goal: str, fault_reset_armed: bool, previous_controlword: int,
                  previous_target: Optional[int], position: Optional[int],
                  commanded: Optional[float], ramp_step: float) -> Optional[Tuple[int, int]]:
    """
    Return one drive's (controlword, target position) for this SYNC, None to send it nothing.

    Nothing is sent to a drive whose position is unknown (no TPDO of this session yet): any
    target would be a guess, and a drive another master left OPERATION ENABLED acts on it at
    the next SYNC (a restarted bridge's guessed 0 once sent the feed drive home).
    `commanded` (counts) is the setpoint while motion is allowed, else None: then a drive in
    OPERATION ENABLED holds its last target, and any other drive's target follows its actual
    `position` in steps of at most `ramp_step` counts (a drive that moved far, or a target left
    ahead by a stop, never makes a jump on the bus). A drive in FAULT is reset only while the
    reset is armed (by an enable), else it is walked to the disabled goal. A drive is enabled
    only once its target is where it is (switch on until then).
    """
    if position is None:
        return None
    if is_fault(state) and not fault_reset_armed:
        goal = ol.GOAL_DISABLED
    controlword = next_controlword(state, goal, previous_controlword)
    if commanded is not None:
        target = ol.clamp_int32(commanded)
    elif state == ol.OPERATION_ENABLED and previous_target is not None:
        target = previous_target  # hold the last target
    elif previous_target is None:
        target = position  # the first target of this session: where the drive is
    else:
        target = int(previous_target + max(-ramp_step, min(ramp_step,
                                                           position - previous_target)))
    if controlword == ol.CW_ENABLE_OPERATION and state != ol.OPERATION_ENABLED \
            and target != position:
        controlword = ol.CW_SWITCH_ON  # enable once the target is where the drive is
    return controlword, target
