"""
Safe motion by construction: every command within the limits, continuous, in the corridor.

The planner session is driven over random 3D paths (any curvature: smooth curves and
polylines with corners up to 180 deg), random snakes of 3 to 30 sections and random limits,
and over the named hard cases. The judge below is independent of the session's checks: it
takes only the published commands, rebuilds the body by forward kinematics and measures it
against the path with a global search (every segment), so a check that the session skipped
or got wrong shows up here.
"""

import math

from hypothesis import event, given, HealthCheck, settings, strategies as st
import numpy as np
import pytest
from snake_path_follower.core import forward_kinematics, hard_paths, scenarios, TargetPath
from snake_path_follower.core.kinematics import bending_of
from snake_path_follower.core.safety import BOUNDS
from snake_path_follower.planning.planner_session import (BLOCKED, DONE, FOLLOWING, IDLE,
                                                          PlannerConfig, PlannerSession,
                                                          RETRACTING)

SAMPLES_PER_LINK = 16


class Judge:
    """Every command of a run against the limits, the continuity bounds and the corridor."""

    def __init__(self, config):
        self.config = config
        self.lengths = np.asarray(config.link_lengths)
        n = len(self.lengths)
        self.previous = (np.zeros(n), np.zeros(n),
                         forward_kinematics(0.0, np.zeros(n), np.zeros(n), self.lengths))
        self.commands = 0
        self.worst = {'bend': 0.0, 'joint_step': 0.0, 'point_step': 0.0, 'tip': 0.0,
                      'body': 0.0}

    def __call__(self, command, path_points):
        """Judge one command against the previous one and the path it follows."""
        config = self.config
        points = forward_kinematics(command.feed, command.pitch, command.yaw, self.lengths)
        bend = float(np.max(bending_of(command.pitch, command.yaw)))
        changes = np.concatenate([command.pitch - self.previous[0],
                                  command.yaw - self.previous[1]])
        joint_step = float(np.max(np.abs(changes)))
        point_step = float(np.max(np.linalg.norm(points - self.previous[2], axis=1)))
        tip, body = corridor_distances(points, path_points)
        worst = self.worst
        for key, value in (('bend', bend), ('joint_step', joint_step),
                           ('point_step', point_step), ('tip', tip), ('body', body)):
            worst[key] = max(worst[key], value)
        assert bend <= min(config.joint_limits) + 1e-9, f'command {self.commands}: bend {bend}'
        assert joint_step <= config.max_joint_speed * config.step_period + 1e-9, \
            f'command {self.commands}: a joint jumps {joint_step} rad'
        assert point_step <= config.max_body_point_speed * config.step_period + 1e-9, \
            f'command {self.commands}: a body point jumps {point_step} m'
        assert tip <= config.max_tip_deviation + 1e-9, \
            f'command {self.commands}: tip {tip} m off the path'
        assert body <= config.max_body_deviation + 1e-9, \
            f'command {self.commands}: body {body} m off the path'
        assert 0.0 <= command.feed <= config.stroke + 1e-12
        self.previous = (command.pitch, command.yaw, points)
        self.commands += 1


def corridor_distances(points, path_points):
    """Return (tip, body) distance of a body from the path plus the feed axis (global)."""
    t = np.arange(SAMPLES_PER_LINK + 1) / SAMPLES_PER_LINK
    samples = (points[:-1, None, :] + t[None, :, None] * np.diff(points, axis=0)[:, None, :])
    samples = samples.reshape(-1, 3)
    polyline = np.vstack([[[-100.0, 0.0, 0.0]], path_points])
    starts, ends = polyline[:-1], polyline[1:]
    segments = ends - starts
    lengths2 = np.einsum('ij,ij->i', segments, segments)
    relative = samples[:, None, :] - starts[None, :, :]
    along = np.clip(np.einsum('mij,ij->mi', relative, segments) / lengths2, 0.0, 1.0)
    nearest = starts[None, :, :] + along[:, :, None] * segments[None, :, :]
    distances = np.linalg.norm(samples[:, None, :] - nearest, axis=2).min(axis=1)
    return float(distances[-1]), float(distances.max())


def run(session, points, judge, max_steps=400):
    """Submit `points`, step until the motion stops; judge every command. Return the status."""
    first = []  # emit runs with the session's lock held: judge once it is released
    result = session.submit_path(points, emit=first.append)
    for command in first:
        judge(command, session.status().path_points)
    steps = 0
    while session.state in (FOLLOWING, RETRACTING) and steps < max_steps:
        judge(session.step(), session.status().path_points)
        steps += 1
    return result, session.status()


# ---------------------------------------------------------------- the paper's paths

@pytest.mark.parametrize('name', ['s_bend', 'conic_helix', 'sinusoid', 'second_helix'])
def test_the_paper_s_paths_run_to_the_end_unchanged(name):
    config = PlannerConfig()
    session = PlannerSession(config)
    judge = Judge(config)
    _, status = run(session, scenarios.SCENARIOS[name]().resample(0.005).points, judge)
    assert status.state == DONE and status.stop_reason == 'end of path'
    assert status.stats.blocks == 0 and status.stats.unconverged_steps == 0
    assert status.progress == pytest.approx(1.0)
    # Far inside the bounds: the defaults leave room (the margin is the README's).
    assert judge.worst['joint_step'] <= 0.2 * config.max_joint_speed * config.step_period
    assert judge.worst['point_step'] <= 0.2 * config.max_body_point_speed * config.step_period
    assert judge.worst['body'] <= 0.7 * config.max_body_deviation


# ---------------------------------------------------------------- the hard cases

HARD = {
    # name: (path, arc length (m) by which the path has turned away for good)
    'u_turn': (hard_paths.u_turn(), 0.3 + math.pi * 0.01),
    'zig_zag': (hard_paths.zig_zag(), 0.2 + 30 * 0.02),
    'reversing': (hard_paths.reversing(), 0.4),
    'conic_helix_t0': (hard_paths.conic_helix_t0(), 0.95),
    'heading_back': (hard_paths.heading_back(), 0.0),
}


@pytest.mark.parametrize('name', sorted(HARD))
def test_hard_paths_stop_at_the_last_safe_step_with_the_reason(name):
    path, turned_away = HARD[name]
    config = PlannerConfig()
    session = PlannerSession(config)
    judge = Judge(config)
    result, status = run(session, path.resample(0.005).points, judge)
    assert result.accepted
    assert status.state == BLOCKED
    block = status.stats.block
    assert block.violation.bound in BOUNDS
    assert f'at arc length {block.arc_length:.4f} m' in block.message
    assert block.violation.bound in block.message
    assert status.stats.blocks == 1
    # It stopped before the path turned away, and never called anything done.
    assert block.arc_length <= turned_away + 1e-9
    assert status.stop_reason == f'blocked: {block.violation.bound}'
    # Holding: the same command again, velocity 0, still judged.
    held = status.stats.commands
    for _ in range(3):
        command = session.step()
        judge(command, status.path_points)
        assert np.all(command.pitch_velocity == 0.0) and command.feed_velocity == 0.0
    assert session.status().stats.commands == held + 3
    assert session.status().stats.blocks == 1  # one stop, reported once
    # The step it refused really breaks a bound: the judge agrees it was not safe.
    trial, _ = session._follower.stepped(config.feed_step)
    fork_judge = Judge(config)
    fork_judge.previous = judge.previous
    assert _breaks_a_bound(fork_judge, trial, config, status.path_points)


def _breaks_a_bound(judge, arrangement, config, path_points):
    class Candidate:
        pitch, yaw = np.asarray(arrangement.pitch), np.asarray(arrangement.yaw)
        feed = arrangement.base_displacement
    try:
        judge(Candidate, path_points)
    except AssertionError:
        return True
    # The session's corridor distance is never below the judge's: equal here or stricter.
    return (arrangement.tip_deviation > config.max_tip_deviation
            or arrangement.body_deviation > config.max_body_deviation)


def test_from_blocked_retract_goes_home_and_a_joinable_path_is_followed():
    config = PlannerConfig()
    session = PlannerSession(config)
    judge = Judge(config)
    # A square corner after 0.3 m: the tip stops at it.
    corner = TargetPath([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.3, 0.3, 0.0]]).resample(0.005)
    _, status = run(session, corner.points, judge)
    assert status.state == BLOCKED
    assert 0.25 <= status.tip_arc_length <= 0.3 + config.max_tip_deviation
    assert session.resume()[0] is False and 'retract' in session.resume()[1]
    # A new path through the tip (straight on) is joined there and followed.
    _, status = run(session, [[0.0, 0.0, 0.0], [0.6, 0.0, 0.0]], judge)
    assert status.state == DONE, status.stats.block
    assert status.stop_reason == 'end of path' and status.stats.block is None
    assert status.feed == pytest.approx(0.6, abs=1e-6)
    path = hard_paths.conic_helix_t0().resample(0.005)
    # Blocked again on the hard path, then retract from there: home, continuously.
    fresh = PlannerSession(config)
    judge = Judge(config)
    _, status = run(fresh, path.points, judge)
    assert status.state == BLOCKED
    assert fresh.retract()[0] and fresh.state == RETRACTING
    for _ in range(400):
        judge(fresh.step(), status.path_points)
        if fresh.state != RETRACTING:
            break
    assert fresh.state == IDLE and fresh.status().feed == 0.0
    assert fresh.reset()[0]


def test_the_clamped_plain_method_is_stopped_when_its_body_leaves_the_corridor():
    # Without the method's limits the commands are clamped into the cone; on the S-bend the
    # clamped body drifts off the path, which the corridor does not let it do.
    config = PlannerConfig(use_joint_limits=False)
    session = PlannerSession(config)
    judge = Judge(config)
    _, status = run(session, scenarios.s_bend().resample(0.005).points, judge)
    assert status.state == BLOCKED
    assert status.stats.block.violation.bound in ('max_tip_deviation', 'max_body_deviation')
    assert status.stats.clamped_steps > 0


# ---------------------------------------------------------------- any path, any snake

@st.composite
def snakes_and_limits(draw):
    n = draw(st.integers(3, 30))
    link = draw(st.floats(0.02, 0.2))
    lengths = tuple(link * draw(st.floats(0.6, 1.0)) for _ in range(n))
    shortest = min(lengths)
    step_period = draw(st.sampled_from([0.01, 0.05, 0.2]))
    feed_step = shortest * draw(st.floats(0.05, 0.4))
    return PlannerConfig(
        link_lengths=lengths,
        joint_limits=(draw(st.floats(math.radians(8.0), math.radians(80.0))),),
        max_iterations=draw(st.integers(1, 60)),
        interpolation=draw(st.sampled_from(['triangle', 'proportional'])),
        use_joint_limits=draw(st.booleans()) or draw(st.booleans()),
        sampling_interval=shortest * draw(st.floats(0.05, 0.5)),
        feed_step=feed_step, step_period=step_period,
        # Speeds from "any jump blocks" to "nothing but the corridor binds".
        max_joint_speed=min(100.0, draw(st.floats(0.02, 3.0)) / step_period),
        max_body_point_speed=min(100.0, feed_step * draw(st.floats(0.5, 20.0)) / step_period),
        max_tip_deviation=draw(st.floats(1e-4, 0.05)),
        max_body_deviation=draw(st.floats(1e-3, 0.3)))


@st.composite
def paths_3d(draw):
    """Draw a random 3D path from the origin: a smooth curve or a polyline with any corners."""
    if draw(st.booleans()):
        seed = draw(st.integers(0, 10 ** 6))
        return hard_paths.random_curvy(seed, max_curvature=draw(st.floats(0.5, 60.0)),
                                       length=draw(st.floats(0.1, 1.0)), spacing=1e-3)
    corners = [np.zeros(3), np.array([draw(st.floats(0.0, 0.3)), 0.0, 0.0])]
    heading = np.array([1.0, 0.0, 0.0])
    for _ in range(draw(st.integers(1, 8))):
        turn = math.radians(draw(st.floats(0.0, 180.0)))
        roll = math.radians(draw(st.floats(0.0, 360.0)))
        side = np.cross(heading, [0.0, 0.0, 1.0] if abs(heading[2]) < 0.9 else [0.0, 1.0, 0.0])
        side /= np.linalg.norm(side)
        up = np.cross(heading, side)
        normal = math.cos(roll) * side + math.sin(roll) * up
        heading = math.cos(turn) * heading + math.sin(turn) * normal
        corners.append(corners[-1] + draw(st.floats(0.005, 0.3)) * heading)
    return TargetPath(np.array(corners))


@settings(max_examples=30, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(config=snakes_and_limits(), path=paths_3d())
def test_no_command_breaks_a_limit_jumps_or_leaves_the_corridor(config, path):
    session = PlannerSession(config)
    judge = Judge(config)
    result, status = run(session, path.points, judge, max_steps=150)
    if not result.accepted:
        assert judge.commands == 0
        return
    assert status.state in (FOLLOWING, DONE, BLOCKED)
    event(f'ended {status.state}')
    event(f'commands >= {10 ** int(math.log10(max(judge.commands, 1)))}')
    if status.state == BLOCKED:
        event(f'blocked by {status.stats.block.violation.bound}')
    if status.state == BLOCKED:
        block = status.stats.block
        assert block.violation.bound in BOUNDS and block.violation.bound in block.message
        assert block.violation.value > block.violation.limit
        judge(session.step(), status.path_points)  # the hold is safe too
    forecast = status.forecast
    if status.state != FOLLOWING and status.stats.paths_accepted == 1:
        # The preview said what the follow then did.
        assert forecast.steps == status.stats.steps
        assert forecast.stop_reason == status.stop_reason
        assert forecast.followable_to == pytest.approx(status.tip_arc_length, abs=1e-12)
    if status.state == DONE:
        assert status.stop_reason in ('end of path', 'feed stroke')
        if status.stop_reason == 'end of path':
            # Done at the end only with the tip on the end.
            tip = judge.previous[2][-1]
            assert np.linalg.norm(tip - status.path_points[-1]) <= config.max_tip_deviation


# ---------------------------------------------------------------- the preview

@pytest.mark.parametrize('name', ['s_bend', 'u_turn', 'zig_zag', 'conic_helix_t0', 'corner'])
def test_the_preview_forecasts_what_the_follow_then_does(name):
    paths = {'s_bend': scenarios.s_bend(), 'corner': TargetPath(
        [[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.3, 0.3, 0.0]])}
    path = paths.get(name) or HARD[name][0]
    config = PlannerConfig()
    session = PlannerSession(config)
    judge = Judge(config)
    result, _ = run(session, path.resample(0.005).points, judge, max_steps=0)
    forecast = session.status().forecast
    assert result.accepted and forecast is not None
    while session.state == FOLLOWING:
        judge(session.step(), session.status().path_points)
    status = session.status()
    assert forecast.steps == status.stats.steps
    assert forecast.followable_to == pytest.approx(status.tip_arc_length, abs=1e-12)
    assert forecast.stop_reason == status.stop_reason
    assert forecast.followable == (status.state == DONE)
    assert forecast.tip_deviation_max == pytest.approx(status.stats.max_tip_deviation)
    assert forecast.body_deviation_max == pytest.approx(status.stats.max_body_deviation)
    if status.state == BLOCKED:
        block = status.stats.block
        assert forecast.violation == block.violation
        assert forecast.blocked_at >= forecast.followable_to
        assert 'then blocked at arc length' in forecast.describe()
    else:
        assert forecast.violation is None and 'to the end of path' in forecast.describe()


def test_infeasible_paths_rejected_up_front_when_so_configured():
    config = PlannerConfig(infeasible_path='reject')
    session = PlannerSession(config)
    result = session.submit_path(hard_paths.u_turn().resample(0.005).points)
    assert not result.accepted and session.state == IDLE
    assert 'not followable' in result.reason and 'then blocked at arc length' in result.reason
    assert session.status().stats.commands == 0
    result = session.submit_path(scenarios.s_bend().resample(0.005).points)
    assert result.accepted and session.state == FOLLOWING
    assert session.status().forecast.followable
    with pytest.raises(Exception, match='infeasible_path'):
        PlannerConfig(infeasible_path='maybe').check()


def test_a_newer_path_waiting_stops_the_dry_run_and_supersedes_a_path_checked_up_front():
    polls = []

    def newer_after(count):
        def newer_waiting():
            polls.append(1)
            return len(polls) > count
        return newer_waiting

    points = scenarios.s_bend().resample(0.005).points
    strict = PlannerSession(PlannerConfig(infeasible_path='reject'))
    result = strict.submit_path(points, newer_waiting=newer_after(20))
    assert result.superseded and not result.accepted and strict.state == IDLE
    stats = strict.status().stats
    assert (stats.paths_superseded, stats.paths_rejected, stats.commands) == (1, 0, 0)
    # Following as it comes: the path is taken up at once, only its forecast is cut short.
    polls.clear()
    session = PlannerSession(PlannerConfig())
    result = session.submit_path(points, newer_waiting=newer_after(20))
    assert result.accepted and session.state == FOLLOWING
    forecast = session.status().forecast
    assert forecast.stop_reason == 'cancelled' and forecast.steps == 20
