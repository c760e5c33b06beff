"""
A simulated CiA 402 servo drive in cyclic synchronous position mode (CSP, mode 8).

The device state machine of CiA 402 (IEC 61800-7-201), driven by the controlword (0x6040)
however it arrives: written by SDO it acts at once, mapped into a synchronous RPDO it acts at
the SYNC that latches it. The statusword (0x6041) is kept in the object dictionary, so an SDO
read and the TPDO carry the same word. Transitions (numbers of the standard):
    power-up: 0, 1 -> SWITCH ON DISABLED
    2 shutdown, 3 switch on, 4 enable operation (3 + 4 at once from READY TO SWITCH ON),
    5 disable operation, 6 / 8 shutdown, 7 / 9 / 10 / 12 disable voltage (7 and 10 also on
    quick stop), 11 quick stop from OPERATION ENABLED, 13 + 14 fault -> FAULT (the fault
    reaction of this drive, with no inertia, ends at once), 15 fault reset (rising edge of
    bit 7) -> SWITCH ON DISABLED, 16 enable operation in QUICK STOP ACTIVE (options 5-8).
A controlword that is none of the standard's commands (bit 7 set outside FAULT) changes nothing.
Quick stop (0x605A): 0 disables at once; 1-4 hold position for a ramp of
QUICK_STOP_RAMP_SYNCS SYNCs, then SWITCH ON DISABLED; 5-8 the same ramp, then stay in QUICK
STOP ACTIVE. The ramp is counted in SYNCs: in this simulation the SYNC is the drive's cycle.
Modes: 0x6060 accepts the modes 0x6502 advertises (CSP only) and 0 (no mode), anything else is
refused with SDO abort 0x06090030; 0x6061 follows at once. Only in OPERATION ENABLED and mode
CSP does the drive follow 0x607A (statusword bit 12 then set), cut to the software position
limits 0x607D (bit 11 set while cut). On entering OPERATION ENABLED the drive takes its actual
position as target, so that enabling never moves it. Fault: EMCY with the code, error register
0x1001 = 1 (generic error), error code 0x603F; fault reset clears them and sends EMCY 0000.
"""

from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.simulated.device import (
    ABORT_INVALID_VALUE, SdoAbortedError, SimulatedDevice)

QUICK_STOP_RAMP_SYNCS = 3
QUICK_STOP_AND_STAY = range(5, 9)

# Device control commands (CiA 402 table): which command a controlword is.
DISABLE_VOLTAGE = 'disable voltage'
QUICK_STOP = 'quick stop'
SHUTDOWN = 'shutdown'
SWITCH_ON = 'switch on'
ENABLE_OPERATION = 'enable operation'


def command_of(controlword):
    """Return the device control command of a controlword (bits 0-3; bit 7: fault reset)."""
    if not controlword & ol.CW_BIT_ENABLE_VOLTAGE:
        return DISABLE_VOLTAGE
    if not controlword & ol.CW_BIT_QUICK_STOP:
        return QUICK_STOP
    if not controlword & ol.CW_BIT_SWITCH_ON:
        return SHUTDOWN
    if not controlword & ol.CW_BIT_ENABLE_OPERATION:
        return SWITCH_ON
    return ENABLE_OPERATION


class Cia402Drive(SimulatedDevice):
    """CiA 402 drive state machine and CSP setpoint handling; the motion is the owner's."""

    def __init__(self, node_id, object_dictionary, lock):
        self.state = ol.NOT_READY_TO_SWITCH_ON
        self._controlword = 0
        self._ramp = 0
        self._limited = False
        super().__init__(node_id, object_dictionary, lock)

    # --- profile hooks of SimulatedDevice ------------------------------------------------
    def reset_application(self):
        self.state = ol.SWITCH_ON_DISABLED  # transitions 0 and 1 need nothing from outside
        self._controlword = 0
        self._ramp = 0
        self._limited = False
        self.store(ol.MODES_OF_OPERATION_DISPLAY, 0, self.value(ol.MODES_OF_OPERATION, 0, 0))
        self._publish()

    def check_write(self, index, subindex, value):
        if index == ol.MODES_OF_OPERATION and not self.mode_supported(value):
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        if index == ol.QUICK_STOP_OPTION_CODE and value not in range(0, 9):
            raise SdoAbortedError(ABORT_INVALID_VALUE)

    def written(self, index, subindex, value):
        if index == ol.CONTROLWORD:
            self._on_controlword(value)
        elif index == ol.MODES_OF_OPERATION:
            self.store(ol.MODES_OF_OPERATION_DISPLAY, 0, value)
            self._publish()

    def mode_supported(self, mode):
        supported = self.value(ol.SUPPORTED_DRIVE_MODES, 0, 0)
        return mode == 0 or (1 <= mode <= 32 and bool(supported >> (mode - 1) & 1))

    # --- state machine -------------------------------------------------------------------
    def _on_controlword(self, controlword):
        previous, self._controlword = self._controlword, controlword
        state = self.state
        if state == ol.FAULT:
            if controlword & ol.CW_BIT_FAULT_RESET and not previous & ol.CW_BIT_FAULT_RESET:
                self._enter(ol.SWITCH_ON_DISABLED)  # 15
                self.store(ol.ERROR_CODE, 0, 0)
                self.send_emcy(0, 0)
            return
        if controlword & ol.CW_BIT_FAULT_RESET or state not in (
                ol.SWITCH_ON_DISABLED, ol.READY_TO_SWITCH_ON, ol.SWITCHED_ON,
                ol.OPERATION_ENABLED, ol.QUICK_STOP_ACTIVE):
            return
        command = command_of(controlword)
        option = self.value(ol.QUICK_STOP_OPTION_CODE, 0, ol.QUICK_STOP_RAMP_THEN_DISABLED)
        if command == DISABLE_VOLTAGE:
            if state != ol.SWITCH_ON_DISABLED:
                self._enter(ol.SWITCH_ON_DISABLED)  # 7, 9, 10, 12
        elif command == QUICK_STOP:
            if state in (ol.READY_TO_SWITCH_ON, ol.SWITCHED_ON):
                self._enter(ol.SWITCH_ON_DISABLED)  # 7, 10
            elif state == ol.OPERATION_ENABLED:
                if option == 0:
                    self._enter(ol.SWITCH_ON_DISABLED)  # 11 + 12: disable drive function
                else:
                    self._ramp = QUICK_STOP_RAMP_SYNCS
                    self._enter(ol.QUICK_STOP_ACTIVE)  # 11
        elif command == SHUTDOWN:
            if state in (ol.SWITCH_ON_DISABLED, ol.SWITCHED_ON, ol.OPERATION_ENABLED):
                self._enter(ol.READY_TO_SWITCH_ON)  # 2, 6, 8
        elif command == SWITCH_ON:
            if state in (ol.READY_TO_SWITCH_ON, ol.OPERATION_ENABLED):
                self._enter(ol.SWITCHED_ON)  # 3, 5
        elif state in (ol.READY_TO_SWITCH_ON, ol.SWITCHED_ON) or (
                state == ol.QUICK_STOP_ACTIVE and option in QUICK_STOP_AND_STAY):
            self._enter(ol.OPERATION_ENABLED)  # (3 +) 4, 16

    def _enter(self, state):
        if state == ol.OPERATION_ENABLED and self.state != ol.OPERATION_ENABLED:
            self.store(ol.TARGET_POSITION, 0, self.value(ol.POSITION_ACTUAL_VALUE, 0, 0))
        self.state = state
        self._publish()

    def _publish(self):
        statusword = ol.STATUSWORD_OF_STATE[self.state] | ol.SW_REMOTE
        if self.state == ol.OPERATION_ENABLED and self.csp_active():
            statusword |= ol.SW_FOLLOWS_TARGET
        if self._limited:
            statusword |= ol.SW_INTERNAL_LIMIT_ACTIVE
        self.store(ol.STATUSWORD, 0, statusword)

    def fault(self, code):
        """Fault the drive (transitions 13, 14): EMCY, 0x1001, 0x603F, FAULT."""
        with self.lock:
            self._enter(ol.FAULT)
            self.store(ol.ERROR_CODE, 0, code)
            self.send_emcy(code, 0x01)

    # --- cycle (called by the owner at every SYNC, after `sync_received`) -----------------
    def csp_active(self):
        return self.value(ol.MODES_OF_OPERATION_DISPLAY, 0, 0) == ol.MODE_CSP

    def sync_tick(self):
        """Advance the quick stop ramp by one SYNC."""
        if self.state == ol.QUICK_STOP_ACTIVE and self._ramp > 0:
            self._ramp -= 1
            option = self.value(ol.QUICK_STOP_OPTION_CODE, 0, ol.QUICK_STOP_RAMP_THEN_DISABLED)
            if self._ramp == 0 and option not in QUICK_STOP_AND_STAY:
                self._enter(ol.SWITCH_ON_DISABLED)  # 12: quick stop completed

    def setpoint(self):
        """Target the drive follows now (counts, cut to 0x607D), or None: it holds."""
        if self.state != ol.OPERATION_ENABLED or not self.csp_active():
            return None
        target = self.value(ol.TARGET_POSITION, 0, 0)
        low = self.value(ol.SOFTWARE_POSITION_LIMIT, 1, ol.INT32_MIN)
        high = self.value(ol.SOFTWARE_POSITION_LIMIT, 2, ol.INT32_MAX)
        limited = low < high and not low <= target <= high
        if limited:
            target = min(max(target, low), high)
        if limited != self._limited:
            self._limited = limited
            self._publish()
        return target

    def set_position(self, counts):
        """Set the motor's position (position actual value 0x6064)."""
        self.store(ol.POSITION_ACTUAL_VALUE, 0, ol.clamp_int32(counts))
