"""Commands -> control-period setpoints: validation, continuous interpolation, every clamp."""

import math

import numpy as np
import pytest

from snake_path_follower.core.kinematics import bending_of as bending
from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.bus_config import BusConfig, ConfigError
from snake_path_follower.hardware.setpoints import CommandError, parse_command, SetpointGenerator

NAMES = [f'joint_{i}_{a}' for i in range(1, 7) for a in ('pitch', 'yaw')]


def generator(**settings):
    return SetpointGenerator(BusConfig.from_dict(settings))


def run(gen, t0, t1, dt=0.01):
    """Step from t0 to t1; return times, joint positions, velocities, feed and counts."""
    times = t0 + dt * np.arange(int(round((t1 - t0) / dt)))
    out = []
    for t in times:
        counts = gen.step(now=t)
        out.append((gen.position.copy(), gen.velocity.copy(), gen.feed, counts))
    return (times, np.array([o[0] for o in out]), np.array([o[1] for o in out]),
            np.array([o[2] for o in out]), np.array([o[3] for o in out]))


@pytest.mark.parametrize('names, positions, velocities, reason', [
    (NAMES[:-1] + ['joint_9_yaw'], [0.0] * 12, [], 'unknown joint name'),
    (NAMES, [0.0] * 11, [], '12 names but 11 positions'),
    (NAMES, [0.0] * 12, [0.0] * 3, '12 names but 3 velocities'),
    (NAMES, [0.0] * 11 + [math.nan], [], 'finite'),
    (NAMES, [0.0] * 12, [math.inf] + [0.0] * 11, 'finite'),
    (NAMES[:-1], [0.0] * 11, [], 'missing joint'),
    (NAMES[:-1] + ['joint_1_pitch'], [0.0] * 12, [], 'more than once'),
])
def test_malformed_commands_are_rejected_with_the_reason(names, positions, velocities, reason):
    with pytest.raises(CommandError, match=reason):
        parse_command(names, positions, velocities, NAMES)


def test_commands_in_any_order_come_back_in_planner_order():
    position, velocity = parse_command(NAMES[::-1], list(range(12))[::-1], [], NAMES)
    assert position.tolist() == list(range(12)) and velocity is None


def test_interpolation_keeps_position_and_velocity_continuous():
    gen = generator()
    period = 0.05
    trajectory = []
    for k in range(12):  # a ramp of pitch 1 at 0.4 rad/s, commands every 50 ms
        t = k * period
        target = np.zeros(12)
        target[0] = 0.4 * (t + period)
        velocity = np.zeros(12)
        velocity[0] = 0.4
        gen.command_joints(target, velocity, stamp=100.0 + t, now=t)
        times, position, speed, _, _ = run(gen, t, t + period, 0.005)
        trajectory.append((times, position[:, 0], speed[:, 0]))
    times = np.concatenate([t for t, _, _ in trajectory])
    position = np.concatenate([p for _, p, _ in trajectory])
    speed = np.concatenate([v for _, _, v in trajectory])
    # the first segment assumes step_period (0.2 s); from the second, stamps give 50 ms
    settled = times > 0.2  # after that start-up transient the ramp is followed exactly
    assert np.max(np.abs(np.diff(position[settled]))) < 0.4 * 0.005 * 1.1  # no jumps
    assert np.allclose(speed[settled], 0.4, atol=0.02)
    assert np.allclose(position[settled], 0.4 * times[settled], atol=2e-3)
    assert np.max(np.abs(np.diff(speed[settled]))) < 0.02  # velocity continuous
    assert np.max(np.abs(np.diff(speed))) < 0.4  # also through the transient


def test_command_beyond_the_joint_limit_is_clamped_onto_it_and_reported():
    gen = generator(max_cable_speed=10.0)
    target = np.zeros(12)
    target[2], target[3] = 0.5, 0.5  # joint 2: bending ~41 deg > 30 deg
    gen.command_joints(target, np.zeros(12), now=0.0)
    _, position, _, _, _ = run(gen, 0.0, 0.5)
    bend = bending(position[:, 0::2], position[:, 1::2])
    assert np.all(bend <= math.radians(30.0) + 1e-9)
    assert bend[-1, 1] == pytest.approx(math.radians(30.0), abs=1e-6)
    assert position[-1, 2] == pytest.approx(position[-1, 3])  # same direction
    assert gen.status()['clamp_counts']['joint_limit'] >= 1
    assert 'joint limit' in gen.status()['last_clamp']


def test_cable_speed_and_travel_limits_shorten_the_steps():
    gen = generator(max_cable_speed=0.01, cable_travel=[-0.004, 0.004])
    target = np.zeros(12)
    target[0::2] = 0.4  # every joint pitched: the outer cables add six joints' changes
    gen.command_joints(target, np.zeros(12), now=0.0)
    _, position, _, _, counts = run(gen, 0.0, 3.0)
    lengths = np.array([gen.model.length_changes(p[0::2], p[1::2]) for p in position])
    steps = np.abs(np.diff(lengths, axis=0))
    assert steps.max() <= 0.01 * 0.01 + 1e-9  # cable speed <= 10 mm/s at every period
    assert lengths.min() >= -0.004 - 1e-9 and lengths.max() <= 0.004 + 1e-9
    status = gen.status()
    assert status['clamp_counts']['cable_speed'] > 0
    assert status['clamp_counts']['cable_travel'] > 0
    assert np.all(counts >= gen.min_counts) and np.all(counts <= gen.max_counts)


def test_feed_travel_and_speed_are_clamped():
    # feed_stroke within the travel: the description's rule (the planner's range fits).
    gen = generator(max_feed_speed=0.02, feed_travel=[0.0, 0.01], feed_stroke=0.01)
    gen.command_feed(0.5, 0.0, now=0.0)
    _, _, _, feed, counts = run(gen, 0.0, 1.0)
    assert np.max(np.diff(feed)) <= 0.02 * 0.01 + 1e-12
    assert feed[-1] == pytest.approx(0.01)
    assert counts[-1, -1] == pytest.approx(10000)
    assert gen.status()['clamp_counts']['feed_travel'] == 1


def test_no_command_for_the_timeout_holds():
    gen = generator()
    target = np.full(12, 0.05)
    gen.command_joints(target, np.zeros(12), now=0.0)
    run(gen, 0.0, 0.3)
    held = gen.position.copy()
    assert gen.command_timed_out(now=1.0)
    run(gen, 0.3, 1.0)
    assert np.array_equal(gen.position, held)


def test_counts_round_trip_through_reset_and_zeroing():
    gen = generator()
    target = np.zeros(12)
    target[4], target[7] = 0.2, -0.15
    gen.command_joints(target, np.zeros(12), now=0.0)
    run(gen, 0.0, 0.5)
    counts = gen.counts()
    gen.reset_from_counts(counts)
    assert np.allclose(gen.position, target, atol=1e-6)
    zero = gen.zero_cables(np.full(19, 1234.0))
    assert np.allclose(gen.counts()[:-1], 1234.0)  # that pose is now straight
    assert zero.shape == (18,)


def test_config_rejects_what_the_bus_cannot_do():
    with pytest.raises(ConfigError, match='encoder_timeout'):
        BusConfig.from_dict({'encoder_sync_divider': 20})
    with pytest.raises(ConfigError, match='0x60C2'):
        BusConfig.from_dict({'control_period': 0.0123456})
    with pytest.raises(ConfigError, match='distinct'):
        BusConfig.from_dict({'feed_node_id': 1})
    with pytest.raises(ConfigError, match='unknown'):
        BusConfig.from_dict({'bit_rate': 5})
    assert ol.interpolation_period(0.01) == (10, -3)
    assert ol.interpolation_period(0.0005) == (5, -4)


def test_state_decoding_and_controlword_walk():
    for state, word in ol.STATUSWORD_OF_STATE.items():
        assert ol.decode_state(word) == state
        assert ol.decode_state(word | ol.SW_REMOTE | ol.SW_TARGET_REACHED) == state
    walk = [ol.SWITCH_ON_DISABLED, ol.READY_TO_SWITCH_ON, ol.SWITCHED_ON, ol.OPERATION_ENABLED]
    assert [ol.next_controlword(s, ol.GOAL_ENABLED) for s in walk] == [
        ol.CW_SHUTDOWN, ol.CW_SWITCH_ON, ol.CW_ENABLE_OPERATION, ol.CW_ENABLE_OPERATION]
    assert ol.next_controlword(ol.FAULT, ol.GOAL_ENABLED, 0) == ol.CW_FAULT_RESET
    assert ol.next_controlword(ol.FAULT, ol.GOAL_ENABLED, ol.CW_FAULT_RESET) == 0
    assert ol.next_controlword(ol.FAULT, ol.GOAL_DISABLED, 0) == 0
    assert ol.next_controlword(ol.OPERATION_ENABLED, ol.GOAL_QUICK_STOP) == ol.CW_QUICK_STOP
