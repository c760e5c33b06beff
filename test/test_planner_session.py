"""The planner's ROS-free logic: configuration checks, cone clamping, joining, states."""

import math

import numpy as np
import pytest
from snake_path_follower.core import safety
from snake_path_follower.core.scenarios import s_bend
from snake_path_follower.planning.planner_session import (
    bending_of, clamp_to_cone, ConfigError, DONE, ERROR, FOLLOWING, IDLE, PAUSED,
    PlannerConfig, PlannerSession, RETRACTING)


def line(length, count=11):
    return np.column_stack([np.linspace(0.0, length, count), np.zeros(count), np.zeros(count)])


def test_defaults_are_the_paper_s_and_valid():
    config = PlannerConfig().check()
    assert config.link_lengths == (0.185,) * 6 and config.step_period == 0.2
    assert config.joint_limits == pytest.approx([math.radians(30.0)])
    assert config.stroke == pytest.approx(1.11)


@pytest.mark.parametrize('values, word', [
    ({'link_lengths': ()}, 'link_lengths'),
    ({'link_lengths': (0.1, math.nan)}, 'link_lengths'),
    ({'joint_limits': 2.0}, 'joint_limits'),
    ({'joint_limits': (0.5, 0.5)}, 'joint_limits'),
    ({'iteration_tolerance': 0.6}, 'iteration_tolerance'),
    ({'interpolation': 'spline'}, 'interpolation'),
    ({'sampling_interval': 0.1}, 'sampling_interval'),
    ({'feed_step': 0.0}, 'feed_step'),
    ({'step_period': 0.0}, 'step_period'),
    ({'feed_stroke': 2.0}, 'feed_stroke'),
    ({'frame_id': 'snake base'}, 'frame_id'),
    ({'path_tolerance': 0.0}, 'path_tolerance'),
])
def test_invalid_configurations_are_refused_with_the_reason(values, word):
    with pytest.raises(ConfigError, match=word):
        PlannerConfig().updated(values).check()


def test_clamp_to_cone_keeps_the_direction_and_lands_inside():
    pitch = np.array([0.1, 0.6, -0.5, 0.0])
    yaw = np.array([0.1, 0.4, 0.5, -1.0])
    limit = math.radians(30.0)
    clamped_pitch, clamped_yaw, changed = clamp_to_cone(pitch, yaw, limit)
    assert list(changed) == [False, True, True, True]
    assert np.all(bending_of(clamped_pitch, clamped_yaw) <= limit)
    assert np.all(bending_of(clamped_pitch, clamped_yaw)[1:] > limit - 1e-9)
    assert clamped_pitch[0] == 0.1 and clamped_yaw[0] == 0.1
    ratio = clamped_pitch[1:3] / pitch[1:3]
    np.testing.assert_allclose(clamped_yaw[1:3] / yaw[1:3], ratio)


def test_states_through_a_whole_motion():
    session = PlannerSession(PlannerConfig(feed_step=0.01))
    assert session.state == IDLE and session.step() is None
    emitted = []
    result = session.submit_path(line(0.1), emit=emitted.append)
    assert result.accepted and emitted == [result.command]
    assert result.command.feed == pytest.approx(0.01)
    assert session.pause() == (True, 'paused (following)') and session.state == PAUSED
    hold = session.step()
    assert hold.feed == pytest.approx(0.01) and hold.feed_velocity == 0.0
    assert session.reset()[0] is False  # body out: a reset would jump
    assert session.resume()[0] and session.state == FOLLOWING
    while session.state == FOLLOWING:
        session.step()
    assert session.state == DONE and session.status().stop_reason == 'end of path'
    assert session.retract()[0] and session.state == RETRACTING
    while session.state == RETRACTING:
        command = session.step()
    assert session.state == IDLE and command.feed == 0.0
    assert session.reset()[0] and session.status().stats.steps == 0


def test_geometry_changes_only_while_idle_timing_only_while_still():
    session = PlannerSession(PlannerConfig())
    session.submit_path(line(0.2))
    for name, value in (('joint_limits', 0.3), ('frame_id', 'map'), ('max_tip_deviation', 0.1),
                        ('max_body_deviation', 0.2)):
        reason = session.reconfigure(session.config.updated({name: value}))
        assert f'{name} cannot change while the body is out' in reason
    reason = session.reconfigure(session.config.updated({'step_period': 0.05}))
    assert 'step_period cannot change while the body is moving' in reason
    assert session.config.step_period == 0.2
    # Still (paused): the timing may change, and the speeds at any time.
    assert session.pause()[0]
    assert session.reconfigure(session.config.updated({'step_period': 0.05})) == ''
    assert session.config.step_period == 0.05
    assert session.resume()[0]
    assert session.reconfigure(session.config.updated({'max_joint_speed': 2.0})) == ''


def test_a_join_overtaken_by_steps_is_redone():
    session = PlannerSession(PlannerConfig())
    path = s_bend().resample(0.005)
    session.submit_path(path.points)
    original = session._join
    calls = []

    def join_while_stepping(snapshot, new_path, config):
        calls.append(snapshot.version)
        if len(calls) <= 3:
            session.step()  # the step timer overtakes the optimistic join
        return original(snapshot, new_path, config)

    session._join = join_while_stepping
    result = session.submit_path(path.points)
    assert result.accepted
    status = session.status()
    # Three optimistic tries were overtaken, the fourth ran under the lock.
    assert len(calls) == 4 and status.stats.steps == 4 and status.state == FOLLOWING
    assert status.tip_arc_length == pytest.approx(4 * 0.005, abs=2e-3)


def test_a_path_starting_near_the_entry_point_is_joined_there():
    session = PlannerSession(PlannerConfig())
    offset = line(0.2) + [0.0, 0.004, 0.0]  # 4 mm beside the feed axis: within 10 mm
    result = session.submit_path(offset)
    assert result.accepted and session.state == FOLLOWING
    np.testing.assert_allclose(session.status().path_points[0], [0.0, 0.0, 0.0])
    too_far = PlannerSession(PlannerConfig()).submit_path(line(0.2) + [0.0, 0.02, 0.0])
    assert not too_far.accepted and 'entry point' in too_far.reason


def test_a_failed_step_stops_with_its_reason_and_traceback(monkeypatch):
    session = PlannerSession(PlannerConfig())
    assert session.submit_path(line(0.2)).accepted

    def broken(*args):
        raise RuntimeError('the core broke')

    monkeypatch.setattr(safety, 'evaluate_step', broken)
    assert session.step() is None and session.state == ERROR
    stats = session.status().stats
    assert stats.error == 'step failed: RuntimeError: the core broke' and stats.errors == 1
    assert 'Traceback' in stats.error_traceback and 'in broken' in stats.error_traceback
    assert session.step() is None and session.status().stats.errors == 1  # stays stopped
