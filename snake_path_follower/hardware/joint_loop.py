"""
Optional closed loop on the joint encoders (no ROS): an integral correction of the joint targets.

Open loop, the cable model turns joint setpoints into cable lengths; whatever the cables
stretch (the seed paper's main error), slip or lose to friction shows as joints short of their
commands. `JointLoop` adds a correction c (rad, pitch and yaw of every joint) to the nominal
joint setpoint p before the cable model, so the drives get the target q = p + c, which then goes
through the same joint-limit, cable-travel and cable-speed clamps as any setpoint:

    e = p(t_s - delay) - y(t_s)        y: encoder sample received at t_s
    c <- clip(c + gain * encoder_period * e, -max_correction, max_correction)

once per fresh encoder sample and joint channel (pitch and yaw are integrated independently; the
cable coupling between joints is nearly diagonal in joint space, so a diagonal integrator does).

Why the delayed setpoint: the encoder angle lags the target by the drive's following lag plus
one SYNC (the target is latched at the next SYNC, the encoders sample at a SYNC); in motion that
lag is velocity * delay, which an integrator comparing with the current setpoint would take for
a stretch error and wind up on (then overshoot at the stop). Comparing with the nominal
setpoint from `delay` before the sample removes the lag for smooth motion, and the low gain
(1/gain = 0.5 s by default, against 0.03 s delay + 0.05 s sample period: loop gain per sample
0.1) leaves a wide stability margin when the delay is only roughly right.

Anti-windup: the correction is bounded (`max_correction` per channel); it never pushes a joint
beyond its cone limit (it is scaled back per joint so p + c stays within the cone); the
correction state is, after every control step, what the drives were actually sent (a step
shortened by a cable clamp shortens the correction too); it integrates only while the bridge
follows commands (motion allowed and commands arriving), only on fresh samples (newer than the
last one used and younger than `encoder_timeout`), and the master resets it on enable and
zero. What it cannot fix: an error it may not correct (beyond `max_correction`, a joint at its
limit, a cable at its travel end), and errors faster than its time constant (1/gain).
"""

import bisect
from dataclasses import dataclass
from typing import List, Optional

import numpy as np

from snake_path_follower.core.kinematics import bending_of


@dataclass(frozen=True)
class LoopStatus:
    """The closed loop's state for diagnostics (`JointLoop.status`)."""

    correction: np.ndarray  # rad, per joint channel
    max_correction: float  # rad, the largest correction now
    at_bound: int  # channels whose correction is at closed_loop_max_correction
    max_error: float  # rad, the largest tracking error of the last update (NaN: none yet)
    updates: int
    limited: int  # control steps in which the joint limit scaled a correction back


class JointLoop:
    """Integral correction of the joint targets from the joint encoders (planner order)."""

    def __init__(self, n_joints: int, gain: float, max_correction: float, delay: float,
                 encoder_period: float, encoder_timeout: float, history: float = 2.0) -> None:
        """
        Set up the loop of `n_joints` universal joints (2 * n_joints channels).

        gain (1/s), max_correction (rad per channel), delay (s, setpoint -> encoder reading),
        encoder_period (s, integration time per sample), encoder_timeout (s, older samples are
        not used), history (s of nominal setpoints kept for the delayed comparison).
        """
        self.channels = 2 * n_joints
        self.gain = float(gain)
        self.max_correction = float(max_correction)
        self.delay = float(delay)
        self.encoder_period = float(encoder_period)
        self.encoder_timeout = float(encoder_timeout)
        self.history = float(history)
        self.correction = np.zeros(self.channels)
        self.reset()

    def reset(self) -> None:
        """Drop the correction, the setpoint history and the samples used (enable, zero)."""
        self.correction = np.zeros(self.channels)
        self.clear_history()
        self.last_error = np.full(self.channels, np.nan)
        self.updates = 0
        self.limited = 0  # control steps in which the joint limit scaled a correction back

    def clear_history(self) -> None:
        """Forget the setpoint history (the motion stopped; older samples are not compared)."""
        self._times: List[float] = []
        self._setpoints: List[np.ndarray] = []
        self._used = np.full(self.channels, -np.inf)  # receive time of the last sample used

    # --- setpoint history ----------------------------------------------------------------
    def record(self, t: float, nominal: np.ndarray) -> None:
        """Remember the nominal joint setpoint sent at (setpoint) time t."""
        if self._times and t <= self._times[-1]:
            self._times[-1], self._setpoints[-1] = t, np.array(nominal, dtype=float)
            return
        self._times.append(float(t))
        self._setpoints.append(np.array(nominal, dtype=float))
        cut = bisect.bisect_left(self._times, t - self.history)
        if cut:
            del self._times[:cut]
            del self._setpoints[:cut]

    def setpoint_at(self, t: float) -> Optional[np.ndarray]:
        """Nominal setpoint at time t (linear between records), or None outside the history."""
        times = self._times
        if not times or t < times[0] or t > times[-1]:
            return None
        k = bisect.bisect_left(times, t)
        if times[k] == t or k == 0:
            return self._setpoints[k]
        t0, t1 = times[k - 1], times[k]
        w = (t - t0) / (t1 - t0)
        return (1.0 - w) * self._setpoints[k - 1] + w * self._setpoints[k]

    # --- integration ---------------------------------------------------------------------
    def update(self, measured: np.ndarray, sample_times: np.ndarray, now: float) -> int:
        """
        Integrate the error of every channel that has a new, fresh encoder sample.

        measured: angles (rad, planner order, NaN where unknown); sample_times: receive time of
        each channel's sample (monotonic, NaN where none). Returns the number of channels
        updated. A sample whose delayed setpoint is not in the history (the motion only just
        started) is not used.
        """
        measured = np.asarray(measured, dtype=float)
        sample_times = np.asarray(sample_times, dtype=float)
        with np.errstate(invalid='ignore'):
            fresh = (np.isfinite(measured) & np.isfinite(sample_times)
                     & (sample_times > self._used) & (now - sample_times <= self.encoder_timeout))
        if not np.any(fresh):
            return 0
        updated = 0
        for t in np.unique(sample_times[fresh]):  # one encoder module = one receive time
            setpoint = self.setpoint_at(t - self.delay)
            if setpoint is None:
                continue
            channels = fresh & (sample_times == t)
            error = setpoint[channels] - measured[channels]
            self.last_error[channels] = error
            self.correction[channels] = np.clip(
                self.correction[channels] + self.gain * self.encoder_period * error,
                -self.max_correction, self.max_correction)
            self._used[channels] = t
            updated += int(np.count_nonzero(channels))
        if updated:
            self.updates += 1
        return updated

    def target(self, nominal: np.ndarray, limits: np.ndarray) -> np.ndarray:
        """
        Return the corrected joint target nominal + correction, within the cone limits.

        A joint whose corrected target would bend beyond its limit gets the largest fraction of
        its correction that keeps it on the limit (counted in `limited`); a joint whose nominal
        setpoint is beyond the limit already (the setpoint clamps deal with it) keeps only a
        correction that pulls it back.
        """
        nominal = np.asarray(nominal, dtype=float)
        correction = self.correction.copy()
        target = nominal + correction
        pitch, yaw = target[0::2], target[1::2]
        over = np.flatnonzero(bending_of(pitch, yaw) > limits + 1e-12)
        if over.size:
            self.limited += 1
        for j in over:
            p, c = nominal[2 * j:2 * j + 2], correction[2 * j:2 * j + 2]
            base = bending_of(p[0], p[1])
            if base > limits[j]:
                fraction = 1.0 if bending_of(*(p + c)) <= base else 0.0
            else:
                low, high = 0.0, 1.0
                for _ in range(30):
                    mid = 0.5 * (low + high)
                    if bending_of(*(p + mid * c)) <= limits[j]:
                        low = mid
                    else:
                        high = mid
                fraction = low
            target[2 * j:2 * j + 2] = p + fraction * c
        return target

    def applied(self, correction: np.ndarray) -> None:
        """Take the correction the drives were sent (after the clamps) as the state."""
        self.correction = np.clip(np.asarray(correction, dtype=float), -self.max_correction,
                                  self.max_correction)

    def status(self) -> LoopStatus:
        """Snapshot for diagnostics."""
        error = self.last_error[np.isfinite(self.last_error)]
        return LoopStatus(
            correction=self.correction.copy(),
            max_correction=float(np.max(np.abs(self.correction))),
            at_bound=int(np.count_nonzero(
                np.abs(self.correction) >= self.max_correction - 1e-12)),
            max_error=float(np.max(np.abs(error))) if error.size else float('nan'),
            updates=self.updates,
            limited=self.limited)
