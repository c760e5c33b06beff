"""Commands -> control-period setpoints: validation, continuous interpolation, every clamp."""

import math

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest

from snake_path_follower.core.kinematics import bending_of as bending, clamp_to_cone
from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.bus_config import BusConfig, ConfigError
from snake_path_follower.hardware.setpoints import (
    CommandError, HermiteSegment, monotone_velocities, parse_command, SetpointGenerator)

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
    assert gen.status().clamp_counts['joint_limit'] >= 1
    assert 'joint limit' in gen.status().last_clamp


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
    assert status.clamp_counts['cable_speed'] > 0
    assert status.clamp_counts['cable_travel'] > 0
    assert np.all(counts >= gen.min_counts) and np.all(counts <= gen.max_counts)


def test_feed_travel_and_speed_are_clamped():
    # feed_stroke within the travel: the description's rule (the planner's range fits).
    gen = generator(max_feed_speed=0.02, feed_travel=[0.0, 0.01], feed_stroke=0.01)
    gen.command_feed(0.5, 0.0, now=0.0)
    _, _, _, feed, counts = run(gen, 0.0, 1.0)
    assert np.max(np.diff(feed)) <= 0.02 * 0.01 + 1e-12
    assert feed[-1] == pytest.approx(0.01)
    assert counts[-1, -1] == pytest.approx(10000)
    assert gen.status().clamp_counts['feed_travel'] == 1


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


# --- setpoints the bridge can justify (issue 12): property tests over random commands -------

LIMIT = math.radians(30.0)
CONFIG = BusConfig.from_dict({})
MAX_CABLE_STEP = CONFIG.max_cable_speed * CONFIG.control_period
MAX_FEED_STEP = CONFIG.max_feed_speed * CONFIG.control_period
absurd = st.sampled_from([0.0, 1e-3, -1e-3, 0.3, -0.3, 20.0, -20.0, 1e3, -1e3, 1e6, -1e6])


@st.composite
def joint_commands(draw):
    """Draw a few joint commands: positions to twice the limit, velocities to 1e6 rad/s."""
    count = draw(st.integers(1, 5))
    commands = []
    for _ in range(count):
        position = np.array(draw(st.lists(st.floats(-2 * LIMIT, 2 * LIMIT), min_size=12,
                                          max_size=12)))
        velocity = np.array(draw(st.lists(absurd, min_size=12, max_size=12)))
        gap = draw(st.sampled_from([0.05, 0.2, 0.2, 0.35, 0.6]))
        commands.append((position, velocity, gap))
    return commands


def _drive(gen, commands, command, state):
    """Send `commands` with `command(gen, position, velocity, now)`; record every step."""
    t = 0.0
    for position, velocity, gap in commands:
        command(gen, position, velocity, t)
        for _ in range(int(round(gap / gen.dt))):
            t += gen.dt
            gen.step(now=t)
            state()
    return t


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(joint_commands())
def test_joint_setpoints_stay_within_limits_and_never_pass_the_commands(commands):
    gen = generator()
    lengths, poses = [gen._lengths.copy()], [gen.position.copy()]

    def record():
        lengths.append(gen._lengths.copy())
        poses.append(gen.position.copy())

    _drive(gen, commands, lambda g, p, v, t: g.command_joints(p, v, now=t), record)
    lengths, poses = np.array(lengths), np.array(poses)
    assert np.all(bending(poses[:, 0::2], poses[:, 1::2]) <= LIMIT + 1e-9)
    assert lengths.min() >= CONFIG.cable_travel[0] - 1e-12
    assert lengths.max() <= CONFIG.cable_travel[1] + 1e-12
    assert np.abs(np.diff(lengths, axis=0)).max() <= MAX_CABLE_STEP * (1 + 1e-9)
    # never past what was commanded: every coordinate within the start and the (cone-clamped)
    # commanded positions; a velocity never carries a setpoint beyond them
    clamped = []
    for position, _, _ in commands:
        pitch, yaw, _ = clamp_to_cone(position[0::2], position[1::2], LIMIT)
        target = np.empty(12)
        target[0::2], target[1::2] = pitch, yaw
        clamped.append(target)
    hull = np.array([np.zeros(12)] + clamped)
    assert np.all(poses >= hull.min(axis=0) - 1e-9) and np.all(poses <= hull.max(axis=0) + 1e-9)
    counts = gen.status().clamp_counts
    beyond = sum(np.any(bending(p[0::2], p[1::2]) > LIMIT + 1e-6) for p, _, _ in commands)
    assert counts['joint_limit'] == beyond  # every clamp onto the cone counted


@st.composite
def feed_commands(draw):
    monotone = draw(st.booleans())
    count = draw(st.integers(1, 6))
    positions = draw(st.lists(st.floats(-0.5, 2.0), min_size=count, max_size=count))
    if monotone:
        positions = sorted(positions)
    velocities = draw(st.lists(absurd, min_size=count, max_size=count))
    gaps = draw(st.lists(st.sampled_from([0.05, 0.2, 0.35, 0.6, 1.0]), min_size=count,
                         max_size=count))
    return monotone, list(zip(positions, velocities, gaps))


@settings(max_examples=60, deadline=None)
@given(feed_commands())
def test_feed_setpoints_stay_in_travel_never_pass_and_never_go_backwards(case):
    monotone, commands = case
    gen = generator()
    feeds = [gen.feed]
    _drive(gen, commands, lambda g, p, v, t: g.command_feed(p, v, now=t),
           lambda: feeds.append(gen.feed))
    feeds = np.array(feeds)
    low, high = CONFIG.feed_travel
    assert feeds.min() >= low and feeds.max() <= high
    assert np.abs(np.diff(feeds)).max(initial=0.0) <= MAX_FEED_STEP * (1 + 1e-9)
    targets = [min(max(p, low), high) for p, _, _ in commands]
    assert feeds.min() >= min([0.0] + targets) - 1e-12
    assert feeds.max() <= max([0.0] + targets) + 1e-12
    if monotone and targets[0] >= 0.0:
        assert np.all(np.diff(feeds) >= 0.0), 'feed went backwards on forward commands'
    counts = gen.status().clamp_counts
    assert counts['feed_travel'] == sum(not low <= p <= high for p, _, _ in commands)
    fast = sum(abs(v) > CONFIG.max_feed_speed and low <= p <= high for p, v, _ in commands)
    assert counts['command_velocity'] == fast


@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4), st.floats(0.01, 1.0))
def test_shaped_cubic_is_monotone_between_its_ends(values, duration):
    p0, v0, p1, v1 = ([v] for v in values)
    v0s, v1s = monotone_velocities(p0, [v0[0] * 100], p1, [v1[0] * 100], duration)
    segment = HermiteSegment(0.0, duration, p0, v0s, p1, v1s)
    samples = np.array([segment.evaluate(t)[0][0] for t in np.linspace(0, duration, 101)])
    steps = np.diff(samples)
    assert np.all(steps * np.sign(p1[0] - p0[0]) >= -1e-12)
    assert samples.min() >= min(p0[0], p1[0]) and samples.max() <= max(p0[0], p1[0])


def test_absurd_feed_velocities_neither_overshoot_nor_strand_the_feed():
    """The issue's case: 0.05 m at +1000 m/s moved the feed to 0.365 m and then stuck."""
    gen = generator()
    gen.command_feed(0.05, 1000.0, now=0.0)
    _, _, _, feed, _ = run(gen, 0.0, 6.0)
    assert feed.max() <= 0.05 + 1e-12 and feed[-1] == pytest.approx(0.05)
    assert gen.status().clamp_counts['command_velocity'] == 1
    gen.command_feed(0.0, -100.0, now=6.0)
    _, _, _, feed, _ = run(gen, 6.0, 7.0)
    assert feed.min() >= 0.0 and feed[-1] == pytest.approx(0.0)  # back within 1 s


@pytest.mark.parametrize('speed', [20.0, 1e6])
def test_absurd_joint_velocities_neither_overshoot_nor_stick(speed):
    """The issue's case: 0.1 rad at 20 rad/s went to 0.5235 rad, at 1e6 rad/s stuck."""
    gen = generator()
    command, velocity = np.zeros(12), np.zeros(12)
    command[0], velocity[0] = 0.1, speed
    gen.command_joints(command, velocity, now=0.0)
    _, position, _, _, _ = run(gen, 0.0, 2.0)
    assert position[:, 0].max() <= 0.1 + 1e-12
    assert position[-1, 0] == pytest.approx(0.1)
    assert gen.status().clamp_counts['command_velocity'] == 1
    assert 'command velocity' in gen.status().last_warning


def test_commands_on_the_limit_up_to_rounding_are_counted_but_not_warnings():
    gen = generator()
    pitch, yaw, _ = clamp_to_cone(np.full(6, 0.5), np.full(6, 0.5), LIMIT)
    command = np.empty(12)
    command[0::2], command[1::2] = pitch * (1 + 1e-9), yaw * (1 + 1e-9)  # rounding past it
    for k in range(10):
        gen.command_joints(command, np.zeros(12), now=0.2 * k)
        run(gen, 0.2 * k, 0.2 * (k + 1))
    status = gen.status()
    assert status.clamp_counts['joint_limit'] == 0
    assert status.clamp_counts['on_limit'] > 0
    assert not status.clamped_recently or 'cable speed' in status.last_warning


def test_a_start_from_measured_lengths_that_fit_no_pose_ramps_within_the_cable_limit():
    """Lagging drives leave lengths no pose explains: no jump, no stall, limits kept."""
    gen = generator()
    target = np.zeros(12)
    target[0::2] = 0.2
    gen.command_joints(target, np.zeros(12), now=0.0)
    run(gen, 0.0, 1.0)
    counts = gen.counts()
    rng = np.random.default_rng(3)
    measured = counts + np.append(rng.uniform(-400, 400, 18), 0.0)  # 0.6 mm misfits
    gen.reset_from_counts(measured)
    assert np.allclose(gen.counts(), measured)  # the first target is where the drives are
    previous = gen.counts()
    gen.command_joints(np.zeros(12), np.zeros(12), now=1.0)
    for t in 1.0 + 0.01 * np.arange(1, 300):
        counts = gen.step(now=t)
        assert np.max(np.abs(counts - previous)[:-1]) <= MAX_CABLE_STEP * 651899.1
        previous = counts
    assert np.allclose(gen.position, 0.0, atol=1e-9) and not np.any(gen._residual)
