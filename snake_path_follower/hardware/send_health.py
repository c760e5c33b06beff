"""
The CAN master's sends: errors counted and retried, and the bus faults they make (no ROS).

A CAN send error (`can.CanError`: bus off, full transmit queue) is counted and the frame
retried; the node never crashes on one. SYNC or RPDO sends failing for `FAILING_CYCLES` control
periods are a bus fault (the master holds every drive) until they succeed again. Thread-safe:
python-can's SYNC thread, the control thread, the configurer and the caller's thread all report
here. Its lock is a leaf of the master's lock order: held only inside these methods, never
while calling out (logging and sending happen outside it).
"""

from dataclasses import dataclass
import logging
import threading
import time
from typing import Any, Callable, List, Optional, Sequence, Tuple

import can
import canopen

from snake_path_follower.hardware.event_log import EventLog

FAILING_CYCLES = 2  # control periods of failing SYNC/RPDO sends that make a bus fault


@dataclass(frozen=True)
class SendCounts:
    """The sends' part of a Snapshot: error counts, the last error, bus faults."""

    send_errors: int
    last_send_error: str
    sync_errors: int
    rpdo_errors: int
    bus_faults: List[str]


class SendHealth:
    """Send error counts and bus faults of one master session."""

    def __init__(self, control_period: float, clock: Callable[[], float],
                 events: EventLog) -> None:
        """Count on `clock`; log through `events`."""
        self._period = control_period
        self._clock = clock
        self._events = events
        self._lock = threading.Lock()
        self._send_errors = 0
        self._last_send_error = ''
        self._sync_errors = 0
        self._sync_error_time: Optional[float] = None
        self._rpdo_errors = 0
        self._rpdo_failing = 0  # consecutive cycles with an RPDO that could not be sent
        self._faults: List[str] = []

    def reset(self) -> None:
        """Forget the faults of the last session (the counts go on: they are diagnostics)."""
        with self._lock:
            self._faults = []
            self._sync_error_time = None
            self._rpdo_failing = 0

    # --- reports -------------------------------------------------------------------------
    def sync_error(self, error: Exception) -> bool:
        """python-can's SYNC thread met a send error: count it, keep sending (True)."""
        now = self._clock()
        with self._lock:
            self._sync_errors += 1
            self._send_errors += 1
            self._last_send_error = f'SYNC: {error}'
            self._sync_error_time = now
        return True

    def error(self, text: str, log: bool = True) -> None:
        """Count a failed send of any frame; log it (at most every REPEAT_LOG) if `log`."""
        with self._lock:
            self._send_errors += 1
            self._last_send_error = text
            count = self._send_errors
        if log:
            self._events.event('send error', logging.ERROR, 'CAN send failed (%d so far, '
                               'retrying): %s', count, text)

    # --- sending -------------------------------------------------------------------------
    def send_frames(self, network: canopen.Network, frames: Sequence[Tuple[int, bytes]]) -> None:
        """Send one cycle's RPDOs; a failed one is retried once, then counted as lost."""
        failed = []
        for cob_id, data in frames:
            try:
                network.send_message(cob_id, data)
            except can.CanError as error:
                failed.append((cob_id, data, error))
        lost = 0
        for cob_id, data, _ in failed:  # one retry in this cycle; the next cycle sends anew
            try:
                network.send_message(cob_id, data)
            except can.CanError as error:
                lost += 1
                self.error(f'RPDO 0x{cob_id:03X}: {error}', log=False)
        with self._lock:
            self._rpdo_errors += lost
            self._rpdo_failing = self._rpdo_failing + 1 if lost else 0

    def retrying(self, what: str, send: Callable[[], Any], attempts: int = 5) -> bool:
        """Send by `send()` (an NMT command, a SYNC), retried on can.CanError; True if sent."""
        for attempt in range(attempts):
            try:
                send()
                return True
            except can.CanError as error:
                self.error(f'{what}: {error}')
                time.sleep(0.01 * (attempt + 1))
        return False

    # --- judgement -----------------------------------------------------------------------
    def update(self, now: float) -> bool:
        """Judge the bus faults (once per control cycle); True when one began or ended."""
        faults = []
        with self._lock:
            sync_error = self._sync_error_time
            sync_errors, rpdo_errors = self._sync_errors, self._rpdo_errors
            rpdo_failing = self._rpdo_failing
            last = self._last_send_error
            had_faults = bool(self._faults)
        if sync_error is not None and now - sync_error <= FAILING_CYCLES * self._period:
            faults.append(f'SYNC send failing ({sync_errors} errors; bus off or '
                          f'transmit queue full?): {last}')
        if rpdo_failing >= FAILING_CYCLES:
            faults.append(f'RPDO sends failing for {rpdo_failing} cycles ({rpdo_errors} '
                          f'lost; bus off or transmit queue full?): {last}')
        if faults:
            self._events.event('bus fault', logging.ERROR, 'CAN bus fault, holding every '
                               'drive: %s', '; '.join(faults))
        elif had_faults:
            self._events.end('bus fault', 'CAN sends succeed again')
        with self._lock:
            self._faults = faults
        return bool(faults) != had_faults

    def faults(self) -> List[str]:
        """Return the bus faults of the last judgement ('SYNC send failing: ...', ...)."""
        with self._lock:
            return list(self._faults)

    def counts(self) -> SendCounts:
        """Return the Snapshot fields of the sends: error counts, last error, bus faults."""
        with self._lock:
            return SendCounts(self._send_errors, self._last_send_error, self._sync_errors,
                              self._rpdo_errors, list(self._faults))
