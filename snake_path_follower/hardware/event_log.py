"""
The CAN master's event log: each event once, a fault that lasts again every `REPEAT_LOG` seconds.

Events (enable, disable, quick stop, drives enabled, hold begins and ends and why, node lost and
back, fault and clear, bus faults, shutdown) are logged at INFO for operation and WARNING/ERROR
for faults. Called from the master's threads without its state lock held (logging handlers may
block); two threads logging under different keys at once is harmless.
"""

import logging
from typing import Any, Callable, Dict, Iterable, List, Optional, Tuple

IDLE = 'idle: no command, holding'  # the normal state between command streams (not a fault)
REPEAT_LOG = 10.0  # s between log lines of a fault that lasts


class EventLog:
    """Log lines of the master's events, timed by the master's clock."""

    def __init__(self, logger: Any, clock: Callable[[], float]) -> None:
        """Log to `logger` (info, warning, error as logging.Logger's); `clock` times repeats."""
        self.log = logger
        self._clock = clock
        self._logged: Dict[str, float] = {}  # event key -> time it was last logged

    def reset(self) -> None:
        """Forget every event (a new session)."""
        self._logged = {}

    def event(self, key: str, level: int, message: str, *args: object) -> None:
        """Log an event; a key logged before is repeated only after REPEAT_LOG seconds."""
        now = self._clock()
        last = self._logged.get(key)
        if last is not None and now - last < REPEAT_LOG:
            return
        self._logged[key] = now
        {logging.INFO: self.log.info, logging.WARNING: self.log.warning}.get(
            level, self.log.error)(message, *args)

    def end(self, key: str, message: str, *args: object) -> None:
        """Say once, at INFO, that the fault logged under `key` is over."""
        if self._logged.pop(key, None) is not None:
            self.log.info(message, *args)

    def nodes(self, events: Iterable[Tuple[object, str, str]]) -> None:
        """
        Log nodes lost and back, one line per cause and judgement.

        `events` are (NodeStatus, health, message). A fault is logged once (again after
        REPEAT_LOG while it lasts); nodes that fail alike at once (a SYNC that stopped
        silences every TPDO) share a line.
        """
        now = self._clock()
        lost: Dict[str, List[str]] = {}
        back: Dict[str, List[str]] = {}
        for node, health, message in events:
            key = f'node {node.node_id}'  # type: ignore[attr-defined]
            label = f'{node.name} (node {node.node_id})'  # type: ignore[attr-defined]
            if health != 'ok':
                last = self._logged.get(key)
                if last is None or now - last >= REPEAT_LOG:
                    self._logged[key] = now
                    lost.setdefault(message, []).append(label)
            elif self._logged.pop(key, None) is not None:
                back.setdefault(message, []).append(label)
        for message, labels in lost.items():
            self.log.error('%s %s: holding every drive', listed(labels), message)
        for message, labels in back.items():
            self.log.info('%s back: %s', listed(labels), message)

    def hold(self, before: Optional[str], reason: str) -> None:
        """Hold begins, changes or ends: one INFO line (the faults behind it log their own)."""
        if reason == '':
            self.log.info('following commands' + (f' (was: {before})' if before else ''))
        elif reason == IDLE:
            self.log.info('%s', reason)
        else:
            self.log.info('%s', reason if reason.startswith('holding') else
                          f'holding: {reason}')


def listed(labels: List[str], most: int = 6) -> str:
    """Return 'a, b and 3 more' for log lines about many nodes."""
    if len(labels) <= most:
        return ', '.join(labels)
    return ', '.join(labels[:most]) + f' and {len(labels) - most} more'
