"""
Joint and feed commands -> drive setpoints every control period (no ROS).

Interpolation: every command (position to reach one command period after its stamp, velocity
at that point) starts a cubic Hermite segment from the current setpoint state (position and
velocity) to the command, lasting one command period; the period is taken from the stamps of
consecutive commands (arrival times where stamps do not help; `step_period` before the second
command), and the segment ends one period after the command's stamp (so transport delays do not
stretch or squeeze the segments); period and due times are smoothed (a phase-locked loop on
the command grid) so that jitter of the sender does not ripple the velocity. Setpoint
position and velocity stay continuous from one command to the next while the commands are
consistent; after `command_timeout` without commands it is reported as a hold.

What the bridge does not trust (the setpoint stays justified by the commanded positions):
- a commanded velocity beyond the speed limits is scaled down onto them (counted,
  `command_velocity`): the feed's to `max_feed_speed`, a joint velocity vector until no cable
  would move faster than `max_cable_speed`;
- the segment's end velocities are shaped so that the cubic is monotone between the setpoint
  and the command in every coordinate (Fritsch-Carlson: a velocity against the direction of
  the segment becomes zero, one beyond three times the segment's mean speed is cut to it): the
  setpoint never passes the commanded position, and the feed never goes backwards unless a
  command lies behind it;
- a late next command finds the setpoint at the last commanded position, standing: velocities
  are never used to extrapolate past it.

Clamping (every clamp is counted and reported, never silent):
- a command beyond the cone joint limit is pulled back radially (in pitch/yaw) onto the limit;
  within `LIMIT_ROUNDING` of it (a planner that respects the same limit, up to rounding) this
  is counted as `on_limit`, which is not a warning; so is an interpolated setpoint between two
  commands on the cone that the cubic would bend out of it, projected back onto the cone;
- each control-period step from the last setpoint to the interpolated one is shortened (same
  direction, largest feasible fraction by bisection) until every joint is within its limit,
  every cable's length change within `cable_travel` and every cable's speed within
  `max_cable_speed` (cables are coupled: section i's cables cross joints 1..i, so the
  limits are checked on the cable lengths, not joint by joint);
- the feed is limited to `feed_travel` and `max_feed_speed`.
Setpoints leave as drive counts in drive order (cable drives of section 1..n, cables 0..2, then
the feed), clipped to each drive's travel in counts as a last guard (counted if it acts).

Start of motion (`reset_from_counts`): the setpoint state becomes the drives' state. Measured
cable lengths rarely fit one pose exactly (drive lag, stretch); the pose is their least-squares
fit and the misfit is kept as an offset on the cable lengths that is worked off within half of
the cable speed budget per control period, so the first targets are the drives' own positions
and every later one is within the per-cycle limits.

Closed loop (`closed_loop`, off by default; `joint_loop.JointLoop`): the joint setpoint above is
the nominal one (what the commands ask for, continuous from command to command); the drives get
nominal + the encoder correction, limited to the cone, and it is this corrected target whose
step is clamped to the joint limit, cable travel and cable speed. Off, the target is the nominal
setpoint (the correction is zero).

The module is over 500 lines because the generator's interpolation, limits, clamps and start of
motion all read and write one setpoint state under one lock; kept together, every step that
touches it is in one place.
"""

from dataclasses import dataclass
import math
import threading
import time
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np
from numpy.typing import ArrayLike

from snake_path_follower.core.kinematics import bending_of, clamp_to_cone
from snake_path_follower.hardware.joint_loop import JointLoop, LoopStatus

CLAMP_KINDS = ('joint_limit', 'cable_travel', 'cable_speed', 'feed_travel', 'feed_speed',
               'command_velocity', 'on_limit')
# Clamps that mean the commands asked for more than the robot may do (WARN); `on_limit` is a
# command on the limit up to rounding, or the interpolation between two such commands.
WARNING_CLAMPS = tuple(kind for kind in CLAMP_KINDS if kind != 'on_limit')
# A command this far beyond the cone limit (rad) is on the limit, rounded.
LIMIT_ROUNDING = 1e-6


@dataclass(frozen=True)
class SetpointStatus:
    """The generator's state for diagnostics (`SetpointGenerator.status`)."""

    position: np.ndarray  # rad, the joint setpoint now
    feed: float  # m, the feed setpoint now
    clamp_counts: Dict[str, int]  # clamps so far, by kind ('joint_limit', 'cable_speed', ...)
    last_clamp: str
    clamped_recently: bool  # a clamp worth a warning within the last second
    last_warning: str
    joint_command_age: Optional[float]  # s since the last joint command (None: none yet)
    feed_command_age: Optional[float]
    command_period: float  # s between joint commands, as they arrive
    closed_loop: Optional[LoopStatus]  # None: open loop


class CommandError(ValueError):
    """A command that was rejected (unknown names, length mismatch, NaN); nothing moved."""


def parse_command(names: Sequence[str], positions: Sequence[float],
                  velocities: Sequence[float], expected_names: Sequence[str]
                  ) -> Tuple[np.ndarray, Optional[np.ndarray]]:
    """
    Validate one JointState-like command and return (positions, velocities) in expected order.

    velocities may be empty (then None is returned for them). Raises CommandError with the
    reason when names are unknown, missing or repeated, lengths differ or values are not finite.
    """
    names = list(names)
    positions = list(positions)
    velocities = list(velocities)
    if len(positions) != len(names):
        raise CommandError(f'{len(names)} names but {len(positions)} positions')
    if velocities and len(velocities) != len(names):
        raise CommandError(f'{len(names)} names but {len(velocities)} velocities')
    unknown = [name for name in names if name not in expected_names]
    if unknown:
        raise CommandError(f'unknown joint name(s): {", ".join(unknown)} '
                           f'(expected {", ".join(expected_names)})')
    if len(set(names)) != len(names):
        raise CommandError('a joint is named more than once')
    missing = [name for name in expected_names if name not in names]
    if missing:
        raise CommandError(f'missing joint(s): {", ".join(missing)}')
    position = np.asarray(positions, dtype=float)
    velocity = np.asarray(velocities, dtype=float) if velocities else None
    if not np.all(np.isfinite(position)) or (velocity is not None
                                             and not np.all(np.isfinite(velocity))):
        raise CommandError('positions and velocities must be finite (NaN or inf given)')
    order = [names.index(name) for name in expected_names]
    return position[order], (velocity[order] if velocity is not None else None)


def monotone_velocities(p0: ArrayLike, v0: ArrayLike, p1: ArrayLike, v1: ArrayLike,
                        duration: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (v0, v1) shaped so the cubic Hermite is monotone in every coordinate.

    Fritsch-Carlson: with the secant m = (p1 - p0) / duration, a velocity of the other sign
    than m (or any velocity where p0 = p1) becomes zero and one beyond 3 m is cut to 3 m; the
    cubic then stays between p0 and p1, never overshooting the commanded position.
    """
    p0, v0, p1, v1 = (np.array(a, dtype=float) for a in (p0, v0, p1, v1))
    secant = (p1 - p0) / duration
    bound = 3.0 * np.abs(secant)
    direction = np.sign(secant)
    shaped = []
    for velocity in (v0, v1):
        along = np.clip(velocity * direction, 0.0, bound)
        shaped.append(np.where(direction != 0.0, along * direction, 0.0))
    return shaped[0], shaped[1]


class HermiteSegment:
    """
    Cubic Hermite from (p0, v0) at t0 to (p1, v1) at t0 + duration, monotone per coordinate.

    The velocities are shaped by `monotone_velocities`; after the end the segment stands at
    p1 (a late next command must not make the setpoint run past the commanded position).
    The velocity it reports there is v1 for half a duration, then zero (see `evaluate`).
    """

    def __init__(self, t0: float, duration: float, p0: ArrayLike, v0: ArrayLike,
                 p1: ArrayLike, v1: ArrayLike) -> None:
        self.t0 = t0
        self.duration = duration
        self.p0 = np.array(p0, dtype=float)
        self.p1 = np.array(p1, dtype=float)
        self.v0, self.v1 = monotone_velocities(self.p0, v0, self.p1, v1, duration)

    def evaluate(self, t: float) -> Tuple[np.ndarray, np.ndarray]:
        """Return (position, velocity) at time t."""
        s = (t - self.t0) / self.duration
        if s >= 1.0:
            # It stands at p1. For half a period after the end, the velocity it arrived with
            # is kept as the state a slightly late next command starts from (its segment
            # shapes it again), so the motion goes on without a slow restart; later the state
            # velocity is zero.
            arriving = s <= 1.5
            return self.p1.copy(), (self.v1.copy() if arriving else np.zeros_like(self.p1))
        s = max(s, 0.0)
        h = self.duration
        s2, s3 = s * s, s * s * s
        h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
        d00, d10, d01, d11 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s
        position = h00 * self.p0 + h10 * h * self.v0 + h01 * self.p1 + h11 * h * self.v1
        velocity = (d00 * self.p0 + d01 * self.p1) / h + d10 * self.v0 + d11 * self.v1
        # The cubic is monotone; rounding must not take it past either end.
        low, high = np.minimum(self.p0, self.p1), np.maximum(self.p0, self.p1)
        return np.clip(position, low, high), velocity


class _CommandStream:
    """Segment and period estimate of one command topic (joints or feed)."""

    def __init__(self, default_period, timeout):
        self.default_period = default_period
        self.timeout = timeout
        self.segment = None
        self.last_stamp = None
        self.last_arrival = None
        self.last_position = None
        self.period = default_period
        self.due = None
        self._steady = False

    def period_for(self, stamp, arrival):
        """
        Estimate the command period from stamps (or arrivals) of consecutive commands.

        Smoothed (the planner's steps are on a fixed grid; its stamps jitter with its
        scheduling): a delta within 30 % of the estimate moves it by a fifth of the difference,
        any other delta (first command, new rate, pause) is taken as it is.
        """
        delta = None
        if self.last_stamp is not None and stamp is not None:
            delta = stamp - self.last_stamp
        if (delta is None or not 1e-3 < delta <= self.timeout) and self.last_arrival is not None:
            delta = arrival - self.last_arrival
        if delta is None or not 1e-3 < delta <= self.timeout:
            self.period, self._steady = self.default_period, False
        elif self._steady and abs(delta - self.period) < 0.3 * self.period:
            self.period += 0.2 * (delta - self.period)
        else:
            self.period, self._steady = delta, True
        return self.period

    def due_time(self, measured, now):
        """
        When this command's position is due, phase-locked to the command grid.

        `measured` (stamp + period) jitters with the sender; the previous due time plus one
        period is the prediction, corrected by a fifth of the difference (a first-order
        phase-locked loop); far off (start, pause) the measurement is taken as it is.
        """
        predicted = None if self.due is None else self.due + self.period
        if predicted is not None and abs(measured - predicted) < 0.5 * self.period:
            due = predicted + 0.2 * (measured - predicted)
        else:
            due = measured
        self.due = max(due, now + 0.25 * self.period)
        return self.due

    def timed_out(self, now):
        return self.last_arrival is None or now - self.last_arrival > self.timeout


class SetpointGenerator:
    """Interpolates commands into clamped control-period setpoints (thread-safe)."""

    def __init__(self, config: Any) -> None:
        """Build from a BusConfig (cable model, scalings, limits, periods)."""
        self.config = config
        self.n = config.n_sections
        self.dt = config.control_period
        self.model = config.cable_model()
        self.scalings = config.servo_scalings()
        self.feed_scaling = config.feed_scaling()
        self.limits = config.joint_limits
        self.cable_travel = tuple(config.cable_travel)
        self.feed_travel = tuple(config.feed_travel)
        self.max_cable_step = config.max_cable_speed * self.dt
        self.max_feed_step = config.max_feed_speed * self.dt
        drive_limits = config.drive_limits()
        self.min_counts, self.max_counts = drive_limits.min_counts, drive_limits.max_counts
        self._lock = threading.Lock()
        self._last_step: Optional[float] = None
        self._joints = _CommandStream(config.step_period, config.command_timeout)
        self._feed = _CommandStream(config.step_period, config.command_timeout)
        self.position = np.zeros(2 * self.n)  # nominal joint setpoint, planner order
        self.velocity = np.zeros(2 * self.n)
        # Correction the drives are sent on top of the nominal setpoint (zero in open loop):
        # the cable lengths (self._lengths) are those of position + correction.
        self.correction = np.zeros(2 * self.n)
        self.loop = None
        if config.closed_loop:
            self.loop = JointLoop(self.n, config.closed_loop_gain,
                                  config.closed_loop_max_correction, config.closed_loop_delay,
                                  config.control_period * int(config.encoder_sync_divider),
                                  config.encoder_timeout)
        self.feed = 0.0
        self.feed_velocity = 0.0
        # Cable length changes sent (what the drives were told): those of position + correction
        # plus `_residual`, the misfit of measured lengths to any pose after a start of motion.
        self._lengths = self.model.length_changes(self.position[0::2], self.position[1::2])
        self._residual = np.zeros_like(self._lengths)
        self.clamp_counts = dict.fromkeys(CLAMP_KINDS, 0)
        self.last_clamp = ''
        self.last_clamp_time = None
        self.last_warning_time = None
        self.last_warning = ''
        self._update_scaling_arrays()

    def _update_scaling_arrays(self):
        self._zero = np.array([s.zero_offset for s in self.scalings])
        self._sign_cpm = np.array([s.direction * s.counts_per_metre for s in self.scalings])
        self._pretension = np.array([s.pretension for s in self.scalings])

    # --- commands (ROS threads) ------------------------------------------------------------
    def command_joints(self, position: ArrayLike, velocity: Optional[ArrayLike] = None,
                       stamp: Optional[float] = None, now: Optional[float] = None) -> None:
        """Start a segment to a validated joint command (planner order, rad, rad/s)."""
        now = time.monotonic() if now is None else now
        position = np.asarray(position, dtype=float)
        excess = bending_of(position[0::2], position[1::2]) - self.limits
        pitch, yaw, over = clamp_to_cone(position[0::2], position[1::2], self.limits)
        with self._lock:
            stream = self._joints
            period = stream.period_for(stamp, now)
            if velocity is None:
                previous = stream.last_position
                velocity = (np.zeros_like(position) if previous is None
                            else (position - previous) / period)
            velocity = np.array(velocity, dtype=float)
            if np.any(over):
                beyond = np.flatnonzero(excess > LIMIT_ROUNDING)
                if beyond.size:
                    joints = ', '.join(str(j + 1) for j in beyond)
                    self._report('joint_limit', f'command beyond the joint limit at joint(s) '
                                 f'{joints} (up to {np.degrees(excess.max()):.3f} deg): '
                                 'clamped onto the limit', now)
                else:
                    self._report('on_limit', 'command on the joint limit (rounding)', now)
                for j in np.flatnonzero(over):
                    velocity[2 * j:2 * j + 2] = 0.0
            target = np.empty_like(position)
            target[0::2], target[1::2] = pitch, yaw
            velocity = self._limit_joint_velocity(target, velocity, now)
            start = self._segment_start(now)
            due = stream.due_time(self._end_time(stamp, now, period), now)
            stream.segment = HermiteSegment(start, due - start, self.position, self.velocity,
                                            target, velocity)
            stream.last_stamp, stream.last_arrival, stream.last_position = stamp, now, position

    def command_feed(self, position: float, velocity: Optional[float] = None,
                     stamp: Optional[float] = None, now: Optional[float] = None) -> None:
        """Start a segment of the feed (m, m/s)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            stream = self._feed
            period = stream.period_for(stamp, now)
            if velocity is None:
                previous = stream.last_position
                velocity = 0.0 if previous is None else (position - previous) / period
            target = min(max(float(position), self.feed_travel[0]), self.feed_travel[1])
            if target != position:
                self._report('feed_travel', f'feed command {position:.4f} m beyond the feed '
                             f'travel {self.feed_travel}: clamped', now)
                velocity = 0.0
            limit = self.max_feed_step / self.dt
            if abs(velocity) > limit:
                self._report('command_velocity', f'feed command velocity {velocity:.4g} m/s '
                             f'beyond the feed speed limit {limit:g} m/s: clamped', now)
                velocity = math.copysign(limit, velocity)
            start = self._segment_start(now)
            due = stream.due_time(self._end_time(stamp, now, period), now)
            stream.segment = HermiteSegment(start, due - start, [self.feed],
                                            [self.feed_velocity], [target], [float(velocity)])
            stream.last_stamp, stream.last_arrival, stream.last_position = stamp, now, position

    def _limit_joint_velocity(self, position, velocity, now):
        """
        Scale a commanded joint velocity so that no cable moves faster than the speed limit.

        The cable speeds are the cable model's change along the velocity direction (a
        difference over a step of at most 1e-4 rad, so absurd velocities stay finite).
        """
        largest = float(np.max(np.abs(velocity), initial=0.0))
        if largest == 0.0:
            return velocity
        h = 1e-4 / largest
        ahead = position + h * velocity
        rates = (self.model.length_changes(ahead[0::2], ahead[1::2])
                 - self.model.length_changes(position[0::2], position[1::2])) / h
        fastest = float(np.max(np.abs(rates)))
        limit = self.max_cable_step / self.dt
        if fastest <= limit * (1.0 + 1e-9):
            return velocity
        self._report('command_velocity', f'joint command velocity up to {largest:.4g} rad/s '
                     f'moves a cable at {fastest:.4g} m/s, beyond the cable speed limit '
                     f'{limit:g} m/s: scaled down', now)
        return velocity * (limit / fastest)

    @staticmethod
    def _end_time(stamp, now, period):
        """
        When the command's position is due (monotonic): one period after its stamp.

        The stamp (ROS time = wall clock here) removes the transport delay from the timing;
        a stamp that is in the future or older than half a period (other clock, sim time, a
        test's made-up stamps) is not trusted and the arrival time stands in for it.
        """
        if stamp is not None:
            age = time.time() - stamp
            if 0.0 <= age <= 0.5 * period:
                return now + period - age
        return now + period

    def _segment_start(self, now):
        """Start a segment where the setpoint state is: at the last step (not later)."""
        last = self._last_step
        return last if last is not None and abs(now - last) <= self.dt else now

    # --- control thread ------------------------------------------------------------------
    def reset_from_counts(self, counts: Sequence[Optional[float]],
                          reset_correction: bool = True) -> None:
        """
        Make the setpoint state the drives' measured state (counts in drive order).

        With the closed loop, `reset_correction` False (motion resumes after a hold) keeps the
        correction: the nominal setpoint becomes the measured target minus it, so nothing
        jumps; True (after enable) drops it.
        """
        measured = np.asarray(counts, dtype=float)
        lengths = (self._pretension - (measured[:-1] - self._zero) / self._sign_cpm)
        lengths = lengths.reshape(self.n, 3)
        pitch, yaw = self.model.joint_angles(lengths + self.model.straight_lengths())
        with self._lock:
            if self.loop is not None:
                if reset_correction:
                    self.loop.reset()
                self.loop.clear_history()
                self.correction = self.loop.correction.copy()
            self.position[0::2], self.position[1::2] = pitch, yaw
            self.position -= self.correction
            self.velocity[:] = 0.0
            self.feed = float(self.feed_scaling.to_position(measured[-1]))
            self.feed_velocity = 0.0
            self._lengths = lengths
            # What of the measured lengths no pose explains: sent on top, worked off in steps.
            self._residual = lengths - self.model.length_changes(pitch, yaw)
            self._joints.segment = self._feed.segment = None

    def hold(self) -> None:
        """Stop where the setpoint is (drops the segments; velocity zero)."""
        with self._lock:
            self._joints.segment = self._feed.segment = None
            self.velocity[:] = 0.0
            self.feed_velocity = 0.0

    def command_timed_out(self, now: Optional[float] = None) -> bool:
        """Return True when no command came, or a commanded stream stopped for the timeout."""
        now = time.monotonic() if now is None else now
        with self._lock:
            return self._timed_out(now)

    def _timed_out(self, now):
        streams = [s for s in (self._joints, self._feed) if s.last_arrival is not None]
        return not streams or any(s.timed_out(now) for s in streams)

    def step(self, now: Optional[float] = None,
             encoders: Optional[Tuple[np.ndarray, np.ndarray]] = None) -> np.ndarray:
        """
        Advance one control period; return the drive counts (float array, drive order).

        encoders: (angles, receive times) of the joint encoders (planner order, NaN where
        unknown) for the closed loop; it integrates only while commands arrive (frozen once
        they time out, like the master's holds).
        """
        now = time.monotonic() if now is None else now
        with self._lock:
            loop = self.loop
            if loop is not None:
                if encoders is not None and not self._timed_out(now):
                    loop.update(encoders[0], encoders[1], now)
            self._step_joints(now)
            if loop is not None:
                loop.applied(self.correction)
                loop.record(now, self.position)
            self._step_feed(now)
            self._last_step = now
            counts = self._unclipped_counts()
            clipped = np.clip(counts, self.min_counts, self.max_counts)
            outside = np.abs(clipped - counts) > 0.5  # beyond the travel, more than rounding
            if outside[:-1].any():
                self._report('cable_travel', 'cable target beyond the drive travel: clipped',
                             now)
            if outside[-1]:
                self._report('feed_travel', 'feed target beyond the drive travel: clipped', now)
            return clipped

    def _unclipped_counts(self):
        cables = self._zero + self._sign_cpm * (self._pretension - self._lengths.ravel())
        return np.append(cables, self.feed_scaling.to_counts(self.feed))

    def counts(self) -> np.ndarray:
        """Drive counts of the current setpoint (drive order), within every drive's travel."""
        return np.clip(self._unclipped_counts(), self.min_counts, self.max_counts)

    def _step_joints(self, now):
        """
        Step the nominal setpoint along the segment and the target (nominal + correction).

        The clamps act on the target's step (from the last target to the new one); a shortened
        step shortens the nominal step and the correction's change by the same fraction. The
        residual of a start of motion shrinks by at most half the cable step each period, so
        the step of fraction 0 (stand still) is always feasible: the bisection never sticks.
        """
        segment = self._joints.segment
        residual = self._residual
        if segment is None:
            desired = self.position.copy()
            velocity = np.zeros_like(desired)
            if self.loop is None:  # standing: the residual stays until a command moves
                self.velocity[:] = 0.0
                return
        else:
            desired, velocity = segment.evaluate(now)
            pitch, yaw, over = clamp_to_cone(desired[0::2], desired[1::2], self.limits)
            if np.any(over):  # the cubic between two commands on the cone bulges out of it
                desired = desired.copy()
                desired[0::2], desired[1::2] = pitch, yaw
                self._report('on_limit', 'interpolated setpoint projected onto the joint '
                             'limit', now)
        start = self.position.copy()
        delta = desired - start
        start_target = start + self.correction
        target_delta = (desired if self.loop is None
                        else self.loop.target(desired, self.limits)) - start_target
        if not np.any(target_delta) and segment is None:
            self.velocity[:] = 0.0
            return
        next_residual = residual
        if segment is not None and np.any(residual):
            next_residual = residual - np.clip(residual, -0.5 * self.max_cable_step,
                                               0.5 * self.max_cable_step)
        if self._feasible(start_target, next_residual)[1] is not None:
            next_residual = residual  # working it off would leave the travel: keep it
        self._residual = next_residual
        lengths, reason = self._feasible(start_target + target_delta, next_residual)
        if reason is None:
            self.correction = start_target + target_delta - desired
            self.position, self.velocity, self._lengths = desired, velocity, lengths
            return
        low, high = 0.0, 1.0
        best, _ = self._feasible(start_target, next_residual)
        if best is None:
            best = self._lengths
        for _ in range(12):
            mid = 0.5 * (low + high)
            candidate, why = self._feasible(start_target + mid * target_delta, next_residual)
            if why is None:
                low, best = mid, candidate
            else:
                high, reason = mid, why
        self.position = start + low * delta
        self.correction = start_target + low * target_delta - self.position
        self.velocity = low * delta / self.dt
        self._lengths = best
        self._report(reason, f'{reason.replace("_", " ")} limit: setpoint step shortened '
                     f'to {100 * low:.0f} %', now)

    def _feasible(self, position, residual):
        """
        (lengths, None) if `position` (+ residual on the cables) is within every limit.

        Else (None, reason). A joint or cable that is outside its limit already (a measured
        start beyond it) may stay where it is or come back, never go farther out.
        """
        pitch, yaw = position[0::2], position[1::2]
        bend = bending_of(pitch, yaw)
        if np.any(bend > self.limits + 1e-12):
            current = bending_of(self.position[0::2] + self.correction[0::2],
                                 self.position[1::2] + self.correction[1::2])
            if np.any((bend > self.limits + 1e-12) & (bend > current + 1e-12)):
                return None, 'joint_limit'
        lengths = self.model.length_changes(pitch, yaw) + residual
        low = np.minimum(self.cable_travel[0], self._lengths)
        high = np.maximum(self.cable_travel[1], self._lengths)
        if np.any(lengths < low) or np.any(lengths > high):
            return None, 'cable_travel'
        if np.max(np.abs(lengths - self._lengths)) > self.max_cable_step:
            return None, 'cable_speed'
        return lengths, None

    def _step_feed(self, now):
        segment = self._feed.segment
        if segment is None:
            self.feed_velocity = 0.0
            return
        desired, velocity = segment.evaluate(now)
        desired, velocity = float(desired[0]), float(velocity[0])
        step = desired - self.feed
        if abs(step) > self.max_feed_step:
            step = math.copysign(self.max_feed_step, step)
            velocity = step / self.dt
            self._report('feed_speed', 'feed speed limit: setpoint step shortened', now)
        self.feed += step
        self.feed_velocity = velocity

    def _report(self, kind, message, now):
        self.clamp_counts[kind] += 1
        self.last_clamp = message
        self.last_clamp_time = now
        if kind in WARNING_CLAMPS:
            self.last_warning_time = now
            self.last_warning = message

    # --- zeroing -------------------------------------------------------------------------
    def zero_cables(self, counts: ArrayLike) -> np.ndarray:
        """Re-zero the cable drives: the measured counts become the straight pose."""
        counts = np.asarray(counts, dtype=float)
        with self._lock:
            for scaling, measured in zip(self.scalings, counts[:-1]):
                scaling.zero_offset = float(measured - scaling.direction
                                            * scaling.counts_per_metre * scaling.pretension)
            self._update_scaling_arrays()
            self.position[:] = 0.0
            self.velocity[:] = 0.0
            self.correction[:] = 0.0
            if self.loop is not None:
                self.loop.reset()
            self._lengths = np.zeros((self.n, 3))
            self._residual = np.zeros((self.n, 3))
            self._joints.segment = None
        return self._zero.copy()

    def status(self, now: Optional[float] = None) -> SetpointStatus:
        """Snapshot for diagnostics: setpoint, clamps, command timeout."""
        now = time.monotonic() if now is None else now
        with self._lock:
            return SetpointStatus(
                position=self.position.copy(),
                feed=self.feed,
                clamp_counts=dict(self.clamp_counts),
                last_clamp=self.last_clamp,
                clamped_recently=(self.last_warning_time is not None
                                  and now - self.last_warning_time < 1.0),
                last_warning=self.last_warning,
                joint_command_age=(None if self._joints.last_arrival is None
                                   else now - self._joints.last_arrival),
                feed_command_age=(None if self._feed.last_arrival is None
                                  else now - self._feed.last_arrival),
                command_period=self._joints.period,
                closed_loop=None if self.loop is None else self.loop.status())
