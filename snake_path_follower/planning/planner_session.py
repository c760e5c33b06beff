"""
The planner's logic without ROS: configuration checks, path joining and the state machine.

`PlannerSession` owns the core `PathFollower` and is safe to call from several threads: the
step timer calls `step()`, the node's path thread (planning/path_intake.py) calls
`submit_path()`, the services call `pause()`, `resume()`, `retract()`, `reset()`. Everything
expensive about a new path (validation, equal-chord resampling, splicing onto the traversed
path, the dry run) runs in the caller's thread without the lock; only the hand-over takes it,
so a step never waits for a whole path.

States:
    idle        body retracted at the entry point, no path
    following   feeding forward along the path
    paused      holding the last command (resumes following or retracting)
    done        end of the path or of the feed stroke reached (`stop_reason` says which)
    retracting  feeding back along the traversed path to the entry point (then idle)
    blocked     the next step could not be taken within the joint limits, continuity and
                the corridor (core/safety.py): holding the last safe arrangement (commands
                keep coming, velocity 0); `block` says where and why. Retract, or send a
                path that can be joined at the tip.
    error       a step failed unexpectedly; nothing is commanded (retract or reset);
                `stats.error` says what failed, `stats.error_traceback` where

Interlock (`interlock(reason)`, set by the planner node from `supervision.RobotWatch`): while
the robot is not known to be there and agreeing, nothing is commanded at all; a motion pauses
(`held`) and goes on by itself when the interlock is lifted; a path that would start a motion
is accepted and waits, paused; resume and retract are refused with the reason.
Every step is computed on a copy of the follower and checked as it would be commanded (after
the output clamp) against the previous command; only a step that passes is commanded and
adopted. So no command breaks a joint limit, jumps beyond the speed bounds or leaves the
corridor, whatever the path: on a path the snake cannot follow it stops, it does not improvise.

The module is over 500 lines because `PlannerSession` is one state machine behind one lock:
every transition, the checked step and the journal's replay read and write the same fields
under that lock, and one class keeps the locking in view. Its configuration and records
(`PlannerConfig`, `Stats`, `SessionStatus`, ..., about 270 lines) could go to a module of
their own; that split is not done yet.
"""

from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
import math
import threading
import time
import traceback
from typing import Any, Callable

import numpy as np
import numpy.typing as npt

from snake_path_follower.core import Arrangement, PathError, PathFollower, SnakeModel, TargetPath
from snake_path_follower.core import preview, safety
from snake_path_follower.core.follower import INTERPOLATIONS
from snake_path_follower.core.kinematics import bending_of, clamp_to_cone  # noqa: F401
from snake_path_follower.robot_description import (
    body_length, ConfigError, effective_stroke, planning_problems)

# (pitch, yaw, feed) of a command: rad (n,), rad (n,), m.
Pose = tuple[np.ndarray, np.ndarray, float]
# What a service answers: (success, message).
Outcome = tuple[bool, str]

IDLE = 'idle'
FOLLOWING = 'following'
PAUSED = 'paused'
DONE = 'done'
RETRACTING = 'retracting'
BLOCKED = 'blocked'
ERROR = 'error'
# States in which the body moves from one step to the next.
MOVING = (FOLLOWING, RETRACTING)

INFEASIBLE_PATH = ('follow', 'reject')
# Below this feed (m) the body counts as retracted (a reset then commands no jump).
RETRACTED_FEED = 1e-6
# A path of more points is refused: 100 000 points are 500 m at the 5 mm sampling, or 1 m at
# 10 micrometres; validating and resampling them takes about 30 ms (bench: large_path).
DEFAULT_MAX_PATH_POSES = 100_000
# Angles within this of the limit count as on the limit (rounding of the core's geometry).
LIMIT_SLACK = 1e-9


@dataclass(frozen=True)
class PlannerConfig:
    """Everything the planner is configured with (SI units: m, rad, s)."""

    # The robot's planning entries (from its RobotDescription in the node).
    link_lengths: tuple = (0.185,) * 6
    joint_limits: tuple = (math.radians(30.0),)  # one per joint, or one for all
    iteration_tolerance: float = math.radians(0.01)
    max_iterations: int = 100
    interpolation: str = 'triangle'
    use_joint_limits: bool = True
    sampling_interval: float = 0.005
    feed_step: float = 0.005
    step_period: float = 0.2
    feed_stroke: float = 0.0
    frame_id: str = 'snake_base'
    path_tolerance: float = 0.01
    max_path_poses: int = DEFAULT_MAX_PATH_POSES
    # A path the preview finds cannot be followed to its end: 'follow' it to the last safe
    # step and stop there (blocked), or 'reject' it up front.
    infeasible_path: str = 'follow'
    max_joint_speed: float = safety.DEFAULT_MAX_JOINT_SPEED
    max_body_point_speed: float = safety.DEFAULT_MAX_BODY_POINT_SPEED
    max_tip_deviation: float = safety.DEFAULT_MAX_TIP_DEVIATION
    max_body_deviation: float = safety.DEFAULT_MAX_BODY_DEVIATION

    # What defines the follower and its corridor: none of it may change while the body is out.
    GEOMETRY = ('link_lengths', 'joint_limits', 'iteration_tolerance', 'max_iterations',
                'interpolation', 'use_joint_limits', 'sampling_interval', 'feed_stroke',
                'max_tip_deviation', 'max_body_deviation', 'frame_id')
    # The timing of the motion: not while the body moves (following, retracting).
    TIMING = ('step_period',)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    def updated(self, values: dict[str, Any]) -> 'PlannerConfig':
        """Return a copy with `values` (name -> value) applied, converted to the field types."""
        converted = {}
        for name, value in values.items():
            if name not in self.names():
                raise ConfigError(f'unknown planner parameter {name!r}')
            if name in ('link_lengths', 'joint_limits'):
                value = tuple(float(v) for v in np.atleast_1d(value))
            converted[name] = value
        return replace(self, **converted)

    @property
    def total_length(self) -> float:
        """Return the body length in m, by the robot description's rule."""
        return body_length(self.link_lengths)

    @property
    def stroke(self) -> float:
        """Return the feed stroke in m (0 in the parameter means the total body length)."""
        return effective_stroke(self.link_lengths, self.feed_stroke)

    def problems(self) -> list[str]:
        """Every reason why this configuration cannot be used (empty when it can)."""
        # The robot's entries by the robot description's own rules (one set for every node).
        found = planning_problems(self.link_lengths, self.joint_limits, self.feed_stroke)
        lengths = self.link_lengths
        smallest_limit = min(self.joint_limits, default=0.0)
        if not (math.isfinite(self.iteration_tolerance)
                and 0.0 < self.iteration_tolerance < min(0.1, max(smallest_limit, 1e-12))):
            found.append('iteration_tolerance must be > 0 and below both 0.1 rad and '
                         f'the smallest joint limit, got {self.iteration_tolerance}')
        if not 1 <= self.max_iterations <= 100000:
            found.append(f'max_iterations must be 1..100000, got {self.max_iterations}')
        if self.interpolation not in INTERPOLATIONS:
            found.append(f'interpolation must be one of {", ".join(INTERPOLATIONS)}, '
                         f'got {self.interpolation!r}')
        shortest = min(lengths) if lengths else 0.0
        if not (math.isfinite(self.sampling_interval)
                and 0.0 < self.sampling_interval <= shortest / 2):
            found.append('sampling_interval must be > 0 and at most half the shortest link '
                         f'({shortest / 2:.4g} m), got {self.sampling_interval}')
        if not (math.isfinite(self.feed_step) and 0.0 < self.feed_step <= shortest / 2):
            found.append('feed_step must be > 0 and at most half the shortest link '
                         f'({shortest / 2:.4g} m), got {self.feed_step}')
        if not (math.isfinite(self.step_period) and 1e-3 <= self.step_period <= 10.0):
            found.append(f'step_period must be 0.001..10 s, got {self.step_period}')
        if not self.frame_id or self.frame_id != self.frame_id.strip() or ' ' in self.frame_id:
            found.append(f'frame_id must be a non-empty name without spaces, '
                         f'got {self.frame_id!r}')
        if not (math.isfinite(self.path_tolerance) and 0.0 < self.path_tolerance <= 1.0):
            found.append(f'path_tolerance must be in (0, 1] m, got {self.path_tolerance}')
        if self.infeasible_path not in INFEASIBLE_PATH:
            found.append(f'infeasible_path must be one of {", ".join(INFEASIBLE_PATH)}, got '
                         f'{self.infeasible_path!r}')
        if not 2 <= self.max_path_poses <= 100_000_000:
            found.append(f'max_path_poses must be 2..100000000, got {self.max_path_poses}')
        for name, high, unit in (('max_joint_speed', 100.0, 'rad/s'),
                                 ('max_body_point_speed', 100.0, 'm/s'),
                                 ('max_tip_deviation', 10.0, 'm'),
                                 ('max_body_deviation', 10.0, 'm')):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value <= high):
                found.append(f'{name} must be in (0, {high:g}] {unit}, got {value}')
        return found

    def limit_array(self) -> np.ndarray:
        """Return the cone limit of every joint (n,), rad (one value spread over all)."""
        return np.broadcast_to(np.asarray(self.joint_limits, dtype=float),
                               (len(self.link_lengths),)).copy()

    def safety_limits(self) -> safety.SafetyLimits:
        """Return the bounds of one step (core.safety.SafetyLimits) of this configuration."""
        return safety.SafetyLimits.from_speeds(
            self.limit_array(),
            max_joint_speed=self.max_joint_speed,
            max_body_point_speed=self.max_body_point_speed, step_period=self.step_period,
            max_tip_deviation=self.max_tip_deviation,
            max_body_deviation=self.max_body_deviation)

    def check(self) -> 'PlannerConfig':
        """Raise ConfigError with every problem, or return self."""
        found = self.problems()
        if found:
            raise ConfigError('; '.join(found))
        return self


@dataclass
class Command:
    """One step's joint and feed command: positions to reach, velocities to get there."""

    pitch: np.ndarray
    yaw: np.ndarray
    feed: float
    pitch_velocity: np.ndarray
    yaw_velocity: np.ndarray
    feed_velocity: float


@dataclass
class SubmitResult:
    """What became of a submitted path."""

    accepted: bool
    reason: str = ''
    # The first step's command when the path started a motion (publish it right away).
    command: Command | None = None
    # Not taken up because a newer path came (neither accepted nor rejected).
    superseded: bool = False


@dataclass(frozen=True)
class Block:
    """Why and where the planner stopped: the step it did not command."""

    violation: safety.Violation
    arc_length: float         # tip's arc length where it stopped (m along the path)
    path_length: float        # of the path being followed (m)
    needed_joint: int         # the joint that needs the largest bend to stay on the path
    needed_bend: float        # that bend (rad); nan: the path has no point a link ahead
    joint_limit: float        # rad
    while_state: str          # following or retracting
    message: str


@dataclass(frozen=True)
class SessionStatus:
    """A consistent view of the session for diagnostics and markers (`PlannerSession.status`)."""

    state: str
    resume_state: str         # the motion a pause goes back to ('' unless paused)
    stop_reason: str
    progress: float           # tip arc length over path length, 0..1
    tip_arc_length: float     # m along the path
    path_length: float        # m (0 without a path)
    feed: float               # of the last command, m
    stroke: float             # m
    stats: 'Stats'            # a copy
    path_points: np.ndarray   # (N, 3) m, empty without a path
    body_points: np.ndarray   # (n + 1, 3) m, a copy
    pitch: np.ndarray         # of the last command, rad, a copy
    yaw: np.ndarray           # of the last command, rad, a copy
    version: int              # changes whenever anything above does
    interlock: str            # why nothing is commanded ('' when nothing holds it)
    held: bool                # paused by the interlock, not by the operator
    forecast: preview.Forecast | None  # dry run of the path, None until it is in


@dataclass(frozen=True)
class MotionSnapshot:
    """The motion a new path is joined onto, read under the lock and used without it."""

    version: int
    state: str
    resume_state: str
    path: TargetPath | None          # being followed
    tip: np.ndarray           # (3,) m, a copy
    follower: PathFollower | None    # a copy of the session's
    tip_arc_length: float
    feed: float
    body: safety.Body         # of the last command


NEW = 'new'
SPLICE = 'splice'


@dataclass(frozen=True)
class Plan:
    """How a new path joins the motion: from the entry point (`NEW`) or at the tip (`SPLICE`)."""

    kind: str
    path: TargetPath          # to follow from now on
    follower: PathFollower    # on that path


@dataclass
class Stats:
    """Counters and last-step figures reported on diagnostics."""

    steps: int = 0
    commands: int = 0
    iterations: int = 0
    total_iterations: int = 0
    converged: bool = True
    unconverged_steps: int = 0
    compute_time: float = 0.0
    max_compute_time: float = 0.0
    total_compute_time: float = 0.0
    tip_deviation: float = 0.0
    body_deviation: float = 0.0
    max_tip_deviation: float = 0.0
    max_body_deviation: float = 0.0
    max_bending: float = 0.0
    clamped_steps: int = 0
    max_joint_change: float = 0.0
    paths_accepted: int = 0
    paths_rejected: int = 0
    paths_superseded: int = 0  # replaced by a newer path before they were taken up
    last_rejected: str = ''
    last_rejected_at: float = field(default=-math.inf)
    last_accepted_at: float = field(default=-math.inf)
    error: str = ''
    error_traceback: str = ''  # of the last failed step, for the log (error: for diagnostics)
    errors: int = 0  # failed steps
    blocks: int = 0
    block: Block | None = None


class PlannerSession:
    """Thread-safe path following session: state machine around one core PathFollower."""

    def __init__(self, config: PlannerConfig,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self._clock = clock
        # Re-entrant: an emit callback (lock held) may read the session, e.g. for the journal.
        self._lock = threading.RLock()
        self._config = config.check()
        self._model = self._make_model(config)
        self._state = IDLE
        self._resume_state = FOLLOWING
        self._stop_reason = ''
        self._follower: PathFollower | None = None
        self._path: TargetPath | None = None
        self._version = 0
        self._interlock = ''
        self._held = False  # paused by the interlock, not by the operator
        self._limits_cache: tuple[PlannerConfig, safety.SafetyLimits] | None = None
        self._generation = 0  # paths handed over: a preview belongs to one of them
        self._forecast = None
        self.stats = Stats()
        self._set_retracted()

    # ---------------------------------------------------------------- configuration

    @staticmethod
    def _make_model(config):
        return SnakeModel(np.array(config.link_lengths), np.array(config.joint_limits),
                          feed_stroke=config.stroke)

    @property
    def config(self) -> PlannerConfig:
        return self._config

    @property
    def n_sections(self) -> int:
        return len(self._config.link_lengths)

    def reconfigure(self, config: PlannerConfig) -> str:
        """Use `config` from now on; return '' or the reason it was refused."""
        found = config.problems()
        if found:
            return '; '.join(found)
        with self._lock:
            changed = [name for name in PlannerConfig.GEOMETRY
                       if getattr(config, name) != getattr(self._config, name)]
            if changed and self._state != IDLE:
                return (f'{", ".join(changed)} cannot change while the body is out (state '
                        f'{self._state}); retract to the entry point first')
            timing = [name for name in PlannerConfig.TIMING
                      if getattr(config, name) != getattr(self._config, name)]
            if timing and self._state in MOVING:
                return (f'{", ".join(timing)} cannot change while the body is moving (state '
                        f'{self._state}); pause first')
            if changed:
                try:
                    model = self._make_model(config)
                except (ValueError, TypeError) as error:
                    return f'invalid geometry: {error}'
                self._model = model
            self._config = config
            if changed:
                self._set_retracted()
            self._version += 1
        return ''

    def _set_retracted(self):
        n = len(self._config.link_lengths)
        self._pitch = np.zeros(n)
        self._yaw = np.zeros(n)
        self._feed = 0.0
        self._body = np.asarray(self._model.straight_points(0.0), dtype=float)
        self._tip_arc_length = 0.0

    def warm_up(self) -> None:
        """
        Run a short path through a throwaway session, so the first real path starts fast.

        The first call of the core's code paths costs several milliseconds (first use of
        numpy routines, caches); paying that at start keeps it out of the first command.
        """
        session = PlannerSession(self._config, self._clock)
        line = np.zeros((3, 3))
        line[:, 0] = [0.0, 0.5 * min(self._config.link_lengths), min(self._config.link_lengths)]
        bend = line.copy()
        bend[2, 1] = 0.5 * line[2, 0]
        for points in (line, bend):
            session.submit_path(points, emit=lambda command: None)
            for _ in range(2):
                session.step()
        session.status()

    # ---------------------------------------------------------------- paths

    def submit_path(self, points: np.ndarray | Sequence[Sequence[float]],
                    emit: Callable[[Command], None] | None = None,
                    newer_waiting: Callable[[], bool] | None = None) -> SubmitResult:
        """
        Validate, resample and join a new path (N x 3 m); SubmitResult says what happened.

        When the path starts a motion (from idle or done), the first step is computed at once,
        under the same lock as the hand-over, and passed to `emit(command)` (called with the
        lock held, so commands reach `emit` in step order whichever thread steps).
        newer_waiting(): polled by the dry run; True stops it, as a newer path makes this
        one's forecast moot (with infeasible_path 'reject' the path is then superseded).
        """
        newer_waiting = newer_waiting or (lambda: False)
        config = self._config
        if len(points) > config.max_path_poses:
            return self._reject(f'path has {len(points)} poses, more than max_path_poses '
                                f'({config.max_path_poses})')
        try:
            target = TargetPath(np.asarray(points, dtype=float))
            path = target.resample(config.sampling_interval)
        except PathError as error:
            return self._reject(str(error))
        forecast = None
        for attempt in range(3):
            with self._lock:
                snapshot = self._snapshot()
            try:
                plan = self._join(snapshot, path, config)
            except PathError as error:
                return self._reject(str(error))
            if config.infeasible_path == 'reject' and forecast is None:
                # Up front, in the caller's thread (the node's path thread), not under the lock.
                forecast = self._preview(plan, snapshot, config, cancelled=newer_waiting)
                if forecast.stop_reason == preview.CANCELLED:
                    return self.supersede()
                if not forecast.followable:
                    return self._reject(f'path not followable (infeasible_path: reject): '
                                        f'{forecast.describe()}')
            with self._lock:
                if self._version == snapshot.version:
                    result = self._hand_over(plan, emit)
                    break
        else:
            # Steps keep overtaking the join: do it under the lock (one splice, no resampling).
            with self._lock:
                snapshot = self._snapshot()
                try:
                    plan = self._join(snapshot, path, config)
                except PathError as error:
                    reason = str(error)
                else:
                    result = self._hand_over(plan, emit)
                    reason = ''
            if reason:
                return self._reject(reason)
        generation = self._generation
        if forecast is None:
            # The dry run of the whole path, after the hand-over: the first step is not
            # delayed, and a newer path cancels it.
            def cancelled():
                # Polled every dry-run step: also a moment for the step thread to take the
                # GIL at once rather than after the interpreter's switch interval (5 ms).
                time.sleep(0)
                return self._generation != generation or newer_waiting()

            forecast = self._preview(plan, snapshot, config, cancelled=cancelled)
        with self._lock:
            if self._generation == generation:
                self._forecast = forecast
                self._version += 1
        return result

    def _preview(self, plan, snapshot, config, cancelled=None):
        """Return the core.preview Forecast of following a joined path from the snapshot."""
        start_arc = 0.0 if plan.kind == NEW else snapshot.tip_arc_length
        return preview.preview(plan.follower, config.safety_limits(), config.limit_array(),
                               snapshot.body, config.feed_step, cancelled=cancelled,
                               start_arc=start_arc)

    def reject(self, reason: str) -> SubmitResult:
        """Record a path refused before it reached the session (e.g. a wrong frame)."""
        return self._reject(reason)

    def supersede(self) -> SubmitResult:
        """Record a path dropped for a newer one before it was taken up."""
        with self._lock:
            self.stats.paths_superseded += 1
        return SubmitResult(False, 'superseded by a newer path', superseded=True)

    def _reject(self, reason):
        with self._lock:
            self.stats.paths_rejected += 1
            self.stats.last_rejected = reason
            self.stats.last_rejected_at = self._clock()
        return SubmitResult(False, reason)

    def _snapshot(self):
        """Return the MotionSnapshot a new path is joined onto (lock held)."""
        return MotionSnapshot(
            version=self._version, state=self._state, resume_state=self._resume_state,
            path=self._path, tip=self._body[-1].copy(),
            # O(1), and replace_path on the copy builds its own working path.
            follower=self._follower.copy() if self._follower is not None else None,
            tip_arc_length=self._tip_arc_length, feed=self._feed,
            body=preview.body_of(self._pitch, self._yaw, self._body))

    def _join(self, snapshot, path, config):
        """Work out how `path` joins the current motion; raise PathError if it cannot."""
        state = snapshot.state
        if state == RETRACTING or (state == PAUSED and snapshot.resume_state == RETRACTING):
            raise PathError('the planner is retracting; send the path once it is idle')
        if state == ERROR:
            raise PathError(f'the planner is in error ({self.stats.error}); '
                            'retract or reset first')
        if state == DONE and snapshot.feed >= self._model_stroke() - 1e-9:
            raise PathError('the feed stroke is used up; retract before following a new path')
        tip = snapshot.tip
        arc, distance = path.nearest(tip)
        if distance > config.path_tolerance:
            where = 'entry point' if state == IDLE else 'tip'
            raise PathError(
                f'path cannot be joined: its nearest point is {distance:.4f} m from the '
                f'{where} at ({tip[0]:.4f}, {tip[1]:.4f}, {tip[2]:.4f}) m, more than '
                f'path_tolerance {config.path_tolerance:.4f} m')
        if state == IDLE:
            joined = self._path_from(path, arc, distance)
            if joined.length < config.feed_step:
                raise PathError(f'path ahead of the entry point is only {joined.length:.4f} m '
                                f'long (less than one feed step of {config.feed_step} m)')
            follower = PathFollower(
                self._model, joined, interpolation=config.interpolation,
                use_joint_limits=config.use_joint_limits,
                tolerance=config.iteration_tolerance, max_iterations=config.max_iterations,
                tip_tolerance=config.max_tip_deviation,
                body_tolerance=config.max_body_deviation)
            return Plan(NEW, joined, follower)
        joined = snapshot.path.splice(path, snapshot.tip_arc_length, config.path_tolerance)
        follower = snapshot.follower
        follower.replace_path(joined)  # the expensive part, on the copy, without the lock
        return Plan(SPLICE, joined, follower)

    @staticmethod
    def _path_from(path, arc, distance):
        """`path` from arc length `arc` on, starting at the entry point (the idle tip)."""
        if arc <= 0.0 and distance == 0.0:
            return path
        points = np.asarray(path.points)
        ahead = points[path.arc_lengths > arc]
        start = np.asarray(path.point_at(arc), dtype=float)[None, :]
        return TargetPath(np.vstack([np.zeros((1, 3)), start, ahead]))

    def _model_stroke(self):
        return self._config.stroke

    def _hand_over(self, plan, emit):
        """Install a joined path (lock held); start moving from idle or done."""
        self._follower = plan.follower
        if plan.kind == NEW:
            self._tip_arc_length = 0.0
        self._path = plan.path
        self._version += 1
        self._generation += 1
        self._forecast = None  # until the preview of this path is in
        self.stats.paths_accepted += 1
        self.stats.last_accepted_at = self._clock()
        command = None
        nothing_ahead = plan.path.length - self._tip_arc_length < 1e-9
        starts = self._state in (IDLE, BLOCKED) or (self._state == DONE and not nothing_ahead)
        if self._interlock and starts:
            self._state, self._resume_state, self._held = PAUSED, FOLLOWING, True
            self._stop_reason = ''
        elif starts:
            self._state = FOLLOWING
            self._stop_reason = ''
            self.stats.block = None
            command = self._step_locked()
            if command is not None and emit is not None:
                emit(command)
        return SubmitResult(True, '', command)

    # ---------------------------------------------------------------- stepping

    def step(self, emit: Callable[[Command], None] | None = None) -> Command | None:
        """
        Run one step of the current motion; return the Command to publish, or None.

        `emit(command)` is called with the lock held, so commands keep their order.
        """
        with self._lock:
            command = self._step_locked()
            if command is not None and emit is not None:
                emit(command)
            return command

    def _step_locked(self):
        if self._interlock:
            return None  # the robot is not known to be where the planner is: command nothing
        if self._state in (PAUSED, BLOCKED):
            return self._command(self._pitch, self._yaw, self._feed)
        if self._state == FOLLOWING:
            increment = self._config.feed_step
        elif self._state == RETRACTING:
            increment = -self._config.feed_step
        else:
            return None
        started = self._clock()
        try:
            # Following or retracting: there is a follower (an AssertionError here is a failed
            # step like any other).
            assert self._follower is not None
            arrangement, trial, body, violation = safety.evaluate_step(
                self._follower, increment, self._safety_limits(), self._last_body(),
                self._config.limit_array())
        except Exception as error:  # noqa: B902 - any failure stops the motion, not the node
            self._state = ERROR
            self.stats.error = f'step failed: {type(error).__name__}: {error}'
            self.stats.error_traceback = traceback.format_exc()
            self.stats.errors += 1
            self._version += 1
            return None
        if violation is not None:
            self._block(violation, arrangement)
            return self._command(self._pitch, self._yaw, self._feed)
        self._follower = trial
        elapsed = self._clock() - started
        command = self._apply(arrangement, body, elapsed)
        if self._follower.done:
            self._stop_reason = self._follower.stop_reason
            if self._state == RETRACTING:
                self._state = IDLE
                self._follower = None
                self._path = None
                self._set_retracted_if_home()
            else:
                self._state = DONE
        return command

    def _set_retracted_if_home(self):
        if self._feed <= RETRACTED_FEED:
            self._feed = 0.0
            self._tip_arc_length = 0.0

    def _safety_limits(self):
        limits = self._limits_cache
        if limits is None or limits[0] is not self._config:
            limits = self._limits_cache = (self._config, self._config.safety_limits())
        return limits[1]

    def _last_body(self):
        return safety.Body(self._pitch, self._yaw, self._body)

    def _block(self, violation, arrangement):
        """Stop at the last safe arrangement (lock held) and record why and where."""
        config = self._config
        assert self._follower is not None  # a blocked step was tried on the follower
        needed = self._follower.unlimited_bending(arrangement.base_displacement)
        limits = config.limit_array()
        limit = float(np.min(limits))
        if needed is None:
            joint, bend = 0, math.nan
            need = ('the path has no point a link length ahead of a joint there (it coils '
                    'tighter than a link)')
        else:
            joint = int(np.argmax(needed)) + 1
            bend = float(needed[joint - 1])
            limit = float(limits[joint - 1])
            verb = 'would need' if bend > limit else 'needs at most'
            need = (f'to stay on the path joint {joint} {verb} a bend of '
                    f'{math.degrees(bend):.2f} deg (its joint limit '
                    f'{math.degrees(limit):.2f} deg)')
        length = self._path.length if self._path is not None else 0.0
        while_state = self._state
        message = (f'blocked while {while_state} at arc length {self._tip_arc_length:.4f} m '
                   f'of {length:.4f} m: {violation.describe()}; {need}. Holding the last '
                   'safe arrangement: retract, or send a path that can be joined at the tip')
        self.stats.blocks += 1
        self.stats.block = Block(violation, self._tip_arc_length, length, joint, bend,
                                 limit, while_state, message)
        self._resume_state = while_state
        self._state = BLOCKED
        self._stop_reason = f'blocked: {violation.bound}'
        self._version += 1

    def _apply(self, arrangement, body, elapsed):
        """Record a checked step (lock held) and turn it into its Command."""
        config = self._config
        pitch, yaw = body.pitch, body.yaw
        feed = float(np.clip(arrangement.base_displacement, 0.0, config.stroke))
        stats = self.stats
        stats.steps += 1
        stats.iterations = int(arrangement.iterations)
        stats.total_iterations += stats.iterations
        stats.converged = bool(arrangement.converged)
        stats.unconverged_steps += 0 if stats.converged else 1
        stats.compute_time = elapsed
        stats.max_compute_time = max(stats.max_compute_time, elapsed)
        stats.total_compute_time += elapsed
        stats.tip_deviation = body.tip_deviation
        stats.body_deviation = body.body_deviation
        stats.max_tip_deviation = max(stats.max_tip_deviation, stats.tip_deviation)
        stats.max_body_deviation = max(stats.max_body_deviation, stats.body_deviation)
        excess = bending_of(np.asarray(arrangement.pitch), np.asarray(arrangement.yaw))
        stats.max_bending = max(stats.max_bending, float(np.max(excess, initial=0.0)))
        if np.any(excess > config.limit_array() + LIMIT_SLACK):
            stats.clamped_steps += 1
        change = np.concatenate([np.abs(pitch - self._pitch), np.abs(yaw - self._yaw)])
        stats.max_joint_change = max(stats.max_joint_change, float(np.max(change, initial=0)))
        command = self._command(pitch, yaw, feed)
        self._body = np.asarray(body.points, dtype=float)
        self._tip_arc_length = float(arrangement.tip_arc_length)
        self._version += 1
        return command

    def _command(self, pitch, yaw, feed):
        """Command to (pitch, yaw, feed) from the last one, and remember it (lock held)."""
        period = self._config.step_period
        command = Command(
            pitch=np.array(pitch), yaw=np.array(yaw), feed=float(feed),
            pitch_velocity=(pitch - self._pitch) / period,
            yaw_velocity=(yaw - self._yaw) / period,
            feed_velocity=(feed - self._feed) / period)
        self._pitch, self._yaw, self._feed = command.pitch, command.yaw, command.feed
        self.stats.commands += 1
        return command

    # ---------------------------------------------------------------- services

    def pause(self) -> Outcome:
        """Hold the current command; (success, message)."""
        with self._lock:
            if self._state in (FOLLOWING, RETRACTING):
                self._resume_state = self._state
                self._state = PAUSED
                self._version += 1
                return True, f'paused ({self._resume_state})'
            if self._state == PAUSED:
                self._held = False  # the operator's pause now: no going on by itself
                return True, 'already paused'
            return False, f'nothing to pause: state is {self._state}'

    def resume(self) -> Outcome:
        """Go on with the paused motion; (success, message)."""
        with self._lock:
            if self._interlock:
                return False, f'cannot resume: {self._interlock}'
            if self._state == PAUSED:
                self._state = self._resume_state
                self._held = False
                self._version += 1
                return True, f'resumed {self._state}'
            if self._state in (FOLLOWING, RETRACTING):
                return True, f'already {self._state}'
            if self._state == BLOCKED:
                return False, ('blocked: the next step is not safe to take; retract, or send '
                               'a path that can be joined at the tip')
            return False, f'nothing to resume: state is {self._state}'

    def retract(self) -> Outcome:
        """Feed back along the traversed path to the entry point; (success, message)."""
        with self._lock:
            if self._state == IDLE:
                return True, 'already retracted (idle)'
            if self._follower is None:
                return False, f'no traversed path to retract along (state {self._state})'
            if self._interlock:
                return False, f'cannot retract: {self._interlock}'
            self._held = False
            self._state = RETRACTING
            self._stop_reason = ''
            self.stats.block = None
            self._version += 1
            return True, 'retracting along the traversed path'

    def reset(self) -> Outcome:
        """Forget the path and the reports; only with the body retracted (no jump)."""
        with self._lock:
            if self._feed > RETRACTED_FEED:
                return False, (f'the body is out (feed {self._feed:.4f} m, state {self._state}); '
                               'call retract first: a reset now would command a jump')
            self._state = IDLE
            self._resume_state = FOLLOWING
            self._held = False
            self._stop_reason = ''
            self._follower = None
            self._path = None
            self._forecast = None
            self._set_retracted()
            self.stats = Stats()
            self._version += 1
            return True, 'reset: idle at the entry point'

    # ---------------------------------------------------------------- reports

    @property
    def state(self) -> str:
        return self._state

    def status(self) -> SessionStatus:
        """Return a consistent SessionStatus of the state and figures (diagnostics, markers)."""
        with self._lock:
            stats = replace(self.stats)
            path_length = self._path.length if self._path is not None else 0.0
            progress = (min(1.0, self._tip_arc_length / path_length)
                        if path_length > 0.0 else 0.0)
            return SessionStatus(
                state=self._state,
                resume_state=self._resume_state if self._state == PAUSED else '',
                stop_reason=self._stop_reason,
                progress=progress,
                tip_arc_length=self._tip_arc_length,
                path_length=path_length,
                feed=self._feed,
                stroke=self._config.stroke,
                stats=stats,
                path_points=(np.asarray(self._path.points)
                             if self._path is not None else np.zeros((0, 3))),
                body_points=self._body.copy(),
                pitch=self._pitch.copy(),
                yaw=self._yaw.copy(),
                version=self._version,
                interlock=self._interlock,
                held=self._held,
                forecast=self._forecast,
            )

    # ---------------------------------------------------------------- interlock

    def interlock(self, reason: str) -> bool:
        """
        Command nothing while `reason` is set (the robot is not known to be there); '' lifts it.

        A motion pauses (held) and goes on by itself when the interlock is lifted, unless the
        operator paused or retracted meanwhile. Returns True when the interlock changed.
        """
        with self._lock:
            if reason == self._interlock:
                return False
            self._interlock = reason
            if reason and self._state in (FOLLOWING, RETRACTING):
                self._resume_state, self._state, self._held = self._state, PAUSED, True
            elif not reason and self._state == PAUSED and self._held:
                self._state, self._held = self._resume_state, False
            self._version += 1
            return True

    def planned_pose(self) -> Pose:
        """Return the pose of the last command, (pitch, yaw, feed): where the robot should be."""
        with self._lock:
            return self._pitch.copy(), self._yaw.copy(), self._feed

    # ---------------------------------------------------------------- journal

    # The parameters a journal's motion depends on: a restore needs the same values.
    JOURNAL_PLANNING = ('feed_step', 'sampling_interval', 'interpolation', 'use_joint_limits',
                        'iteration_tolerance', 'max_iterations')

    def journal_record(self) -> tuple[dict[str, Any], int]:
        """Return what a restart needs to go on (plain JSON values) and its version."""
        with self._lock:
            config = self._config
            return {
                'state': self._state,
                'resume_state': self._resume_state,
                'stop_reason': self._stop_reason,
                'feed': float(self._feed),
                'pitch': [float(v) for v in self._pitch],
                'yaw': [float(v) for v in self._yaw],
                'tip_arc_length': float(self._tip_arc_length),
                'path': (np.asarray(self._path.points).tolist()
                         if self._path is not None else None),
                'planning': {name: getattr(config, name) for name in self.JOURNAL_PLANNING},
            }, self._version

    def replay(self, record: dict[str, Any], feed: float | None = None
               ) -> tuple[PathFollower, TargetPath, Arrangement]:
        """
        Rebuild the motion of a journal record: (follower, path, arrangement) at a feed.

        The follower walks the recorded path (the traversed part and what is ahead) from the
        entry point to `feed` (default the recorded one; e.g. the measured feed of a robot
        that stopped between two steps), step by step as the motion did. Raises ValueError
        with the reason when the record does not fit this planner.
        """
        config = self._config
        planning = record.get('planning', {})
        differing = [name for name in self.JOURNAL_PLANNING
                     if planning.get(name) != getattr(config, name)]
        if differing:
            raise ValueError('journal written with other planning parameters: ' + ', '.join(
                f'{name} {planning.get(name)!r} (now {getattr(config, name)!r})'
                for name in differing))
        n = self.n_sections
        if len(record['pitch']) != n or len(record['yaw']) != n:
            raise ValueError(f'journal of a snake with {len(record["pitch"])} sections')
        if record['path'] is None:
            raise ValueError('journal without a path')
        path = TargetPath(np.asarray(record['path'], dtype=float))
        follower = PathFollower(
            self._model, path, interpolation=config.interpolation,
            use_joint_limits=config.use_joint_limits, tolerance=config.iteration_tolerance,
            max_iterations=config.max_iterations)
        target = float(record['feed'] if feed is None else feed)
        arrangement = follower.arrangement
        while arrangement.base_displacement < target - 1e-12 and not follower.done:
            arrangement = follower.step(min(config.feed_step,
                                            target - arrangement.base_displacement))
        return follower, path, arrangement

    def replayed_pose(self, arrangement: Arrangement) -> Pose:
        """Return the command pose (pitch, yaw, feed) of a replayed arrangement."""
        return self.held_pose(arrangement.pitch, arrangement.yaw,
                              arrangement.base_displacement)

    def held_pose(self, pitch: npt.ArrayLike, yaw: npt.ArrayLike, feed: float) -> Pose:
        """Return (pitch, yaw, feed) as a command may hold it: within the limits and stroke."""
        pitch, yaw, _ = clamp_to_cone(pitch, yaw, np.asarray(self._config.joint_limits))
        return pitch, yaw, float(np.clip(feed, 0.0, self._config.stroke))

    def restore(self, record: dict[str, Any], follower: PathFollower, path: TargetPath,
                arrangement: Arrangement, pose: Pose | None = None) -> Outcome:
        """
        Take over a replayed journal motion (state idle only): paused at the recorded pose.

        pose: the (pitch, yaw, feed) to hold, default the record's. Nothing moves until the
        operator calls resume (on along the path) or retract (home along the traversed path);
        a motion that was done stays done.
        """
        with self._lock:
            if self._state != IDLE:
                return False, f'not restored: the planner is {self._state}'
            return self._take_over(record, follower, path, arrangement, pose)

    def rewind(self, record: dict[str, Any], follower: PathFollower, path: TargetPath,
               arrangement: Arrangement, pose: Pose) -> Outcome:
        """
        Hold a motion paused by the interlock at the robot's pose, behind the commanded one.

        When the robot stops reporting, the planner goes on commanding until it notices; the
        robot, once back, stands where its drives stopped, on the motion a few steps back.
        With `record` this session's own journal record replayed to the measured feed, the
        motion goes on from there once the interlock is lifted. Returns (success, message).
        """
        with self._lock:
            if self._state != PAUSED or not self._held:
                return False, f'not rewound: the planner is {self._state}'
            resume, held = self._resume_state, self._held
            self._take_over(record, follower, path, arrangement, pose)
            self._state, self._resume_state, self._held = PAUSED, resume, held
            return True, f'rewound to the robot at feed {self._feed:.4f} m'

    def _take_over(self, record, follower, path, arrangement, pose):
        """Install a replayed motion (lock held); see restore and rewind."""
        if pose is None:
            pose = record['pitch'], record['yaw'], record['feed']
        self._follower = follower
        self._path = path
        self._pitch = np.array(pose[0], dtype=float)
        self._yaw = np.array(pose[1], dtype=float)
        self._feed = float(pose[2])
        self._body = np.asarray(arrangement.points, dtype=float)
        self._tip_arc_length = float(arrangement.tip_arc_length)
        state, resume = record['state'], record['resume_state']
        if state == DONE:
            self._state, self._stop_reason = DONE, record.get('stop_reason', '')
        else:
            self._state = PAUSED
            self._resume_state = state if state in (FOLLOWING, RETRACTING) else (
                resume if resume in (FOLLOWING, RETRACTING) else FOLLOWING)
        self._held = False
        self._version += 1
        return True, (f'restored from the journal: {self._state} at feed '
                      f'{self._feed:.4f} m')
