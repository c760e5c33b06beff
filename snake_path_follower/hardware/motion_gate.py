"""
When the drives may follow the setpoints, and what holds them otherwise (no ROS, no threads).

Motion only while the goal is 'enabled', every drive reports OPERATION ENABLED, every node is
healthy and the bus has no fault; a motion start also waits until every drive has reached the
target it holds (within half a period's step), so that the first new target is within the
per-cycle limit of the last one. A drive that does not get there in `SETTLE_TIMEOUT` (jammed,
or a position loop that does not follow without faulting itself) is a fault. The master's
control cycle calls `allows` once per SYNC under its `_control_lock`.
"""

import logging
from typing import List, Optional, Sequence, Tuple

import numpy as np

from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.event_log import EventLog

# s a motion start may wait for the drives to reach the targets they hold; longer is a fault
SETTLE_TIMEOUT = 2.0
SETTLING = 'holding: drives settling on their targets'


class MotionGate:
    """The motion decision of the control cycle and its settling state."""

    def __init__(self, drive_names: Sequence[str], max_target_step: np.ndarray,
                 events: EventLog) -> None:
        """Judge drives `drive_names` whose targets move at most `max_target_step` a period."""
        self._names = list(drive_names)
        self._max_step = max_target_step
        self._events = events
        self._settling_since: Optional[float] = None

    def reset(self) -> None:
        """Forget a settling in progress (a new session)."""
        self._settling_since = None

    def allows(self, now: float, goal: str, all_enabled: bool, unhealthy: Sequence[str],
               bus_faults: Sequence[str], was_allowed: bool,
               targets: Sequence[Optional[int]],
               positions: Sequence[Optional[int]]) -> Tuple[bool, str, str]:
        """
        Return (motion allowed, settling hold reason, settle fault) for this cycle.

        The settling reason and fault are '' unless a motion start waits for the drives.
        """
        motion = goal == ol.GOAL_ENABLED and all_enabled and not unhealthy and not bus_faults
        settling = ''
        if motion and not was_allowed:
            settling = self.unsettled(targets, positions)
            if settling:
                motion = False
        settling, fault = self._judge_settling(now, settling)
        return motion, settling, fault

    def unsettled(self, targets: Sequence[Optional[int]],
                  positions: Sequence[Optional[int]]) -> str:
        """Say which drives are still far from the target they hold ('' when none)."""
        far = []
        for i, name in enumerate(self._names):
            target, position = targets[i], positions[i]
            if target is None or position is None:
                far.append(f'{name} (no target yet)')
            elif abs(position - target) > 0.5 * self._max_step[i]:
                far.append(f'{name} ({position - target:+d} counts)')
        if not far:
            return ''
        return f'{SETTLING}: ' + ', '.join(far[:4]) + (
            f' and {len(far) - 4} more' if len(far) > 4 else '')

    def _judge_settling(self, now: float, settling: str) -> Tuple[str, str]:
        """Turn settling that lasts beyond SETTLE_TIMEOUT into a fault: (reason, fault)."""
        if not settling:
            self._events.end('settle', 'drives settled on their targets: fault over')
            self._settling_since = None
            return settling, ''
        if self._settling_since is None:
            self._settling_since = now
        if now - self._settling_since <= SETTLE_TIMEOUT:
            return settling, ''
        fault = settling.replace(
            SETTLING, f'drives did not reach their held targets in {SETTLE_TIMEOUT:g} s')
        self._events.event('settle', logging.ERROR, '%s: holding every drive (jammed, or a '
                           'position loop that does not follow)', fault)
        return 'holding: ' + fault, fault


def hold_reason(goal: str, bus_faults: List[str], unhealthy: List[str], all_enabled: bool,
                settling: str, previous: str) -> str:
    """Return why the drives hold (the first cause that applies; else the `previous` one)."""
    if goal != ol.GOAL_ENABLED:
        return f'drives {goal}'
    if bus_faults:
        return 'holding: ' + bus_faults[0]
    if unhealthy:
        return 'holding: ' + ', '.join(unhealthy[:4])
    if not all_enabled:
        return 'enabling drives'
    if settling:
        return settling
    return previous
