"""
Pacing of the master's control cycle by the drives' SYNC answers, and its setpoint sample times.

SYNC -> TPDOs in -> setpoints -> RPDOs out before the next SYNC, so every drive gets exactly one
target per SYNC period (a free-running Python clock would drift against the SYNC and sometimes
send two targets in one period and none in the next, which the drives turn into velocity
ripple). The pacing drive is the one with the highest TPDO COB-ID (its TPDO loses arbitration to
the others', so when it arrives the whole SYNC's drive answers are in); it answers once per
SYNC, so counting its answers needs no time window. A cycle that ran late finds the next answer
already counted and runs at once, once, for the newest SYNC. When the pacing drive is silent for
1.5 periods (by the master's clock) the cycle runs anyway and the drive answering most recently
paces.

Threads: `count` runs in the Notifier thread (the only one that counts), `next_cycle` and
`sample_time` in the control thread, `begin` and `reset` before it starts. The condition's
lock is a leaf of the master's lock order.
"""

import threading
from typing import Callable, Optional, Sequence

import numpy as np

SILENT_PERIODS = 1.5  # control periods without an answer after which a cycle runs anyway


class SyncPacing:
    """Counts the pacing drive's SYNC answers; the control thread waits for the next one."""

    def __init__(self, tpdo_cob_ids: Sequence[int], period: float,
                 clock: Callable[[], float]) -> None:
        """Pace by the drive with the highest of `tpdo_cob_ids` (drive order)."""
        self._cob_ids = list(tpdo_cob_ids)
        self._period = period
        self._clock = clock
        self._condition = threading.Condition()
        self.answered = 0  # written under the condition only; others read the one int
        self.pacing = int(np.argmax(self._cob_ids))  # index of the pacing drive
        self._handled = 0
        self._last = 0.0
        self._sample_time: Optional[float] = None

    def reset(self) -> None:
        """Start counting anew (a new session), paced by the highest COB-ID again."""
        with self._condition:
            self.answered = 0
            self._handled = 0
        self.pacing = int(np.argmax(self._cob_ids))
        self._sample_time = None

    def count(self) -> None:
        """
        Count an answer of the pacing drive and wake the control thread.

        Called once the TPDO's data is stored, so that the cycle it wakes sees it.
        """
        with self._condition:
            self.answered += 1
            self._condition.notify()

    def wake(self) -> None:
        """Wake the control thread (to see that it is to stop)."""
        with self._condition:
            self._condition.notify_all()

    def begin(self) -> None:
        """Start a control thread's run (an answer counted before it starts a cycle at once)."""
        with self._condition:
            self._handled = 0
        self._last = self._clock()
        self._sample_time = None

    def next_cycle(self, stop: threading.Event,
                   drive_times: Callable[[], Sequence[Optional[float]]]) -> Optional[float]:
        """
        Wait until the next cycle is due; return its time, or None once `stop` is set.

        `drive_times()` (each drive's last TPDO time) chooses a new pacing drive when the
        pacing one has been silent for SILENT_PERIODS.
        """
        while not stop.is_set():
            with self._condition:
                self._condition.wait_for(lambda: self.answered > self._handled or stop.is_set(),
                                         timeout=0.5 * self._period)
                answered = self.answered > self._handled
                self._handled = self.answered
            if stop.is_set():
                break
            now = self._clock()
            if not answered:
                if now - self._last < SILENT_PERIODS * self._period:
                    continue
                times = [t if t is not None else -np.inf for t in drive_times()]
                if np.isfinite(max(times)):
                    self.pacing = int(np.argmax(times))
            self._last = now
            return now
        return None

    def sample_time(self, now: float) -> float:
        """
        Return the time the setpoints of this cycle are sampled at: on the SYNC grid.

        Cycles start when the TPDOs arrive, which jitters by milliseconds; the drives apply
        the targets at the (kernel-timed) SYNC. Sampling the trajectory at cycle times would
        turn that jitter into velocity ripple (3 ms in 10 ms = 30 %), so the sample time
        advances by whole SYNC periods, at least one per cycle: it never goes back, so the
        targets never step backwards along a trajectory that goes forwards. After a long gap
        (a hold, a stalled process) it is re-anchored at `now`.
        """
        period = self._period
        previous = self._sample_time
        if previous is None or now - previous > 10 * period:
            sample = now
        else:
            sample = previous + max(1, round((now - previous) / period)) * period
        self._sample_time = sample
        return sample
