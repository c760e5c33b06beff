"""
The planner's view of the robot and its journal, without ROS (injected clock, no sleeps).

- RobotWatch: description check, joint_states liveness and agreement, in the order a start-up
  meets them, each reason with what the operator needs (the field, the measured pose).
- PlannerSession.interlock: nothing is commanded while it is set, over random sequences.
- Journal: atomic writes, and every truncation, corruption or foreign journal is refused.
"""

import json
import math
import os
import random

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from snake_path_follower.planning.journal import decode, encode, Journal, JournalError
from snake_path_follower.planning.planner_session import (
    FOLLOWING, IDLE, PAUSED, PlannerConfig, PlannerSession, RETRACTING)
from snake_path_follower.planning.supervision import ERROR, OK, Pose, RobotWatch, WARN
from snake_path_follower.robot_description import RobotDescription

NAMES = [f'joint_{i}_{a}' for i in range(1, 7) for a in ('pitch', 'yaw')] + ['feed']
HOME = Pose(np.zeros(6), np.zeros(6), 0.0)


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def line(length, count=11):
    return np.column_stack([np.linspace(0.0, length, count), np.zeros(count), np.zeros(count)])


def test_watch_verdicts_in_start_up_order():
    clock = Clock()
    robot = RobotDescription.from_values({})
    watch = RobotWatch(robot, clock=clock)
    verdict = watch.verdict(HOME)
    assert verdict.level == WARN and 'robot_description' in verdict.reason
    other = RobotDescription.from_values({'link_lengths': [0.2] * 6, 'max_feed_speed': 0.1})
    assert 'link_lengths' in watch.on_description(other.to_json())
    verdict = watch.verdict(HOME)
    assert verdict.level == ERROR
    assert 'link_lengths (planner [0.185' in verdict.reason and 'bridge [0.2' in verdict.reason
    assert 'max_feed_speed' in verdict.reason and 'hole_radius' not in verdict.reason
    assert watch.on_description(robot.to_json()) == ''
    assert 'waiting for joint_states' in watch.verdict(HOME).reason
    assert watch.on_joint_states(NAMES[:-1], [0.0] * 12)  # no feed: not used
    assert watch.measured is None
    assert watch.on_joint_states(NAMES, [0.0] * 13) == ''
    assert watch.verdict(HOME) .reason == '' and watch.verdict(HOME).level == OK
    clock.now += 0.6
    verdict = watch.verdict(HOME)
    assert verdict.level == ERROR and verdict.reason.startswith('robot not responding')
    watch.on_joint_states(NAMES, [0.0] * 12 + [0.2])
    verdict = watch.verdict(HOME)
    assert verdict.level == ERROR and 'measured pose does not agree' in verdict.reason
    assert 'feed 0.2000 m (planner 0.0000 m)' in verdict.reason
    assert 'Nothing moves' in verdict.reason
    # While the snake moves the measured pose lags: only liveness is judged then.
    assert watch.verdict(HOME, check_pose=False).reason == ''
    assert 'not usable' in watch.on_description('{"link_lengths": []}')


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-0.1, 0.1), min_size=13, max_size=13))
def test_agreement_is_every_joint_and_the_feed_within_tolerance(values):
    watch = RobotWatch(RobotDescription.from_values({}), clock=Clock())
    watch.on_description(watch.description.to_json())
    watch.on_joint_states(NAMES, values)
    within = all(abs(v) <= 0.035 for v in values[:12]) and abs(values[12]) <= 0.002
    assert (watch.verdict(HOME).reason == '') == within


def test_interlock_holds_a_new_motion_until_lifted():
    session = PlannerSession(PlannerConfig())
    assert session.interlock('waiting for the robot')
    emitted = []
    result = session.submit_path(line(0.2), emit=emitted.append)
    assert result.accepted and result.command is None and not emitted
    assert session.state == PAUSED and session.status().held
    assert session.step() is None
    ok, message = session.resume()
    assert not ok and 'waiting for the robot' in message
    assert session.interlock('')
    assert session.state == FOLLOWING and session.step() is not None


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from(['lock', 'unlock', 'step', 'pause', 'resume', 'retract']),
                max_size=40))
def test_nothing_is_commanded_while_interlocked(actions):
    session = PlannerSession(PlannerConfig(step_period=0.01))
    session.submit_path(line(0.3))
    locked = False
    for action in actions:
        if action == 'lock':
            session.interlock('robot not responding')
            locked = True
        elif action == 'unlock':
            session.interlock('')
            locked = False
        elif action == 'step':
            command = session.step()
            if locked:
                assert command is None
        else:
            ok, message = getattr(session, action)()
            if locked and action in ('resume', 'retract') and session.state == PAUSED:
                assert not ok and 'robot not responding' in message
        if locked:
            assert session.state not in (FOLLOWING, RETRACTING)


def test_operator_pause_while_held_is_kept_when_the_robot_is_back():
    session = PlannerSession(PlannerConfig())
    session.submit_path(line(0.2))
    session.step()
    session.interlock('robot not responding')
    assert session.pause() == (True, 'already paused')
    session.interlock('')
    assert session.state == PAUSED


def test_journal_record_replays_to_the_same_pose():
    session = PlannerSession(PlannerConfig())
    session.submit_path(line(0.3))
    for _ in range(20):
        session.step()
    record, _ = session.journal_record()
    fresh = PlannerSession(PlannerConfig())
    follower, path, arrangement = fresh.replay(json.loads(json.dumps(record)))
    assert arrangement.base_displacement == pytest.approx(record['feed'])
    assert np.allclose(arrangement.pitch, record['pitch'], atol=1e-12)
    ok, message = fresh.restore(record, follower, path, arrangement)
    assert ok and fresh.state == PAUSED and 'feed 0.1050 m' in message
    assert fresh.resume()[0] and fresh.step().feed == pytest.approx(0.11)
    assert fresh.retract()[0]
    while fresh.state != IDLE:
        fresh.step()
    assert fresh.status().feed == 0.0
    # A planner with other planning parameters refuses the record.
    with pytest.raises(ValueError, match='feed_step'):
        PlannerSession(PlannerConfig(feed_step=0.004)).replay(record)


def test_journal_writes_atomically_and_reads_back(tmp_path):
    journal = Journal(str(tmp_path / 'sub' / 'journal.json'), 'abc')
    assert not journal.exists()
    journal.write({'state': 'following', 'feed': 0.1})
    journal.write({'state': 'following', 'feed': 0.2})
    assert journal.read() == {'state': 'following', 'feed': 0.2}
    assert os.listdir(tmp_path / 'sub') == ['journal.json']  # no temporary left behind
    with pytest.raises(JournalError, match='foreign journal'):
        Journal(journal.path, 'other').read()


def test_a_journal_cut_at_any_byte_is_refused_with_a_reason():
    data = encode({'state': 'following', 'feed': 0.25, 'path': [[0.0, 0.0, 0.0]] * 50}, 'abc')
    rng = random.Random(11)
    for cut in [0, 1, len(data) - 1] + rng.sample(range(len(data)), 200):
        with pytest.raises(JournalError, match='corrupt journal|not a planner journal'):
            decode(data[:cut], 'abc')
    flipped = data.replace(b'0.25', b'0.26')
    with pytest.raises(JournalError, match='checksum'):
        decode(flipped, 'abc')
    assert decode(data, 'abc')['feed'] == 0.25


def test_angles_in_messages_name_the_joint():
    watch = RobotWatch(RobotDescription.from_values({}), clock=Clock())
    values = [0.0] * 13
    values[5] = 0.1  # joint 3 yaw
    watch.on_joint_states(NAMES, values)
    reason = watch.disagreement(HOME)
    assert 'joint 3 yaw 0.1000 rad (planner 0.0000)' in reason
    assert math.isclose(watch.measured.yaw[2], 0.1)


def test_a_held_motion_rewinds_to_a_robot_that_stopped_behind():
    # The planner commanded on for a while after the robot's last report; the robot is back,
    # a few steps behind on the same motion: it goes on from there, not from its last command.
    session = PlannerSession(PlannerConfig())
    session.submit_path(line(0.3))
    for _ in range(30):
        session.step()
    session.interlock('robot not responding')
    record, _ = session.journal_record()
    follower, path, arrangement = session.replay(record, feed=0.1023)
    pose = session.replayed_pose(arrangement)
    ok, message = session.rewind(record, follower, path, arrangement, pose)
    assert ok and 'feed 0.1023 m' in message and session.status().held
    session.interlock('')
    assert session.state == FOLLOWING
    assert session.step().feed == pytest.approx(0.1073)
    assert not PlannerSession(PlannerConfig()).rewind(record, follower, path, arrangement,
                                                      pose)[0]  # idle: nothing to rewind


def test_a_robot_that_does_not_follow_a_motion_stops_it():
    # While moving only the feed's lag is judged: within a few steps it is the drives' lag.
    watch = RobotWatch(RobotDescription.from_values({}), clock=Clock())
    watch.on_description(watch.description.to_json())
    watch.on_joint_states(NAMES, [0.0] * 13)
    commanded = Pose(np.zeros(6), np.zeros(6), 0.015)
    assert watch.verdict(commanded, check_pose=False, follow_allowance=0.022).reason == ''
    far = Pose(np.zeros(6), np.zeros(6), 0.03)
    verdict = watch.verdict(far, check_pose=False, follow_allowance=0.022)
    assert verdict.level == ERROR and verdict.reason.startswith('robot does not follow')
