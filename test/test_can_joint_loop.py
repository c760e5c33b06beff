"""
Closed loop on the joint encoders: the integral correction against cable stretch.

Stated figures (cable elasticity 0.1 = a tenth of every cable length change lost to stretch,
default loop: gain 2 /s, bound 0.1 rad, delay 0.03 s):
- open loop the joints settle about 10 % short of their commands (9-11 % asserted);
- closed loop the largest error falls below 2 % of the largest bend (simulated plant: < 0.5 %)
  within 3 s of simulated time (time constant 1 / gain = 0.5 s), 8 s allowed on the bus;
- the correction stays within its bound, never bends a joint beyond its cone limit, and no
  cable target leaves the travel or steps faster than the cable speed limit.
The simulated plant below is the mock robot's physics (first-order drive lag, inverse cable
model of the stretched lengths, encoders every 5th period) in simulated time; the last test
runs the DriveMaster against the MockRobot on a virtual bus, SYNC by SYNC in simulated time.
"""

import math
import struct

from can_rig import SteppedRig
import numpy as np
import pytest
from snake_path_follower.core.kinematics import bending_of as bending
from snake_path_follower.hardware.bus_config import BusConfig, ConfigError
from snake_path_follower.hardware.joint_loop import JointLoop
from snake_path_follower.hardware.setpoints import SetpointGenerator

# A pose with every joint bent in pitch and yaw (max bend 0.32 rad, within the 30 deg cone).
POSE = np.zeros(12)
POSE[0::2] = [0.3, -0.2, 0.25, 0.1, -0.3, 0.2]
POSE[1::2] = [0.1, 0.2, -0.15, 0.3, 0.05, -0.1]


class Plant:
    """The mock's physics without the bus: drive lag, stretch, inverse cable model."""

    def __init__(self, config, elasticity):
        self.config = config
        self.model = config.cable_model()
        scalings = config.servo_scalings()
        self.zero = np.array([s.zero_offset for s in scalings])
        self.sign_cpm = np.array([s.direction * s.counts_per_metre for s in scalings])
        self.pretension = np.array([s.pretension for s in scalings])
        self.counts = self.zero + self.sign_cpm * self.pretension
        self.alpha = 1.0 - math.exp(-config.control_period / config.mock_lag)
        self.elasticity = elasticity
        self.joints = np.zeros(2 * config.n_sections)

    def follow(self, targets):
        """One SYNC: the drives move towards their targets (cable drives only)."""
        self.counts = self.counts + self.alpha * (np.asarray(targets[:-1]) - self.counts)

    def sample(self):
        """Return the encoder angles now (planner order)."""
        change = (self.pretension - (self.counts - self.zero) / self.sign_cpm) \
            * (1.0 - self.elasticity)
        pitch, yaw = self.model.joint_angles(change.reshape(-1, 3)
                                             + self.model.straight_lengths())
        self.joints[0::2], self.joints[1::2] = pitch, yaw
        return self.joints.copy()


def simulate(command, seconds, elasticity=0.1, start=None, **settings):
    """
    Stream `command` every 0.2 s for `seconds` of simulated time through generator and plant.

    Returns (generator, plant, log) with log rows (time, measured joints, joint target,
    correction, cable length changes, counts). `start` continues a (generator, plant, t0).
    """
    if start is None:
        config = BusConfig.from_dict(settings)
        gen, plant, t0 = SetpointGenerator(config), Plant(config, elasticity), 0.0
        gen.reset_from_counts(np.append(plant.counts, 0.0))
    else:
        gen, plant, t0 = start
    dt = gen.dt
    divider = int(gen.config.encoder_sync_divider)
    measured = np.full(12, np.nan)
    times = np.full(12, np.nan)
    counts = gen.counts()
    log = []
    for k in range(int(round(seconds / dt))):
        t = t0 + k * dt
        if command is not None and k % 20 == 0:
            gen.command_joints(command, np.zeros(12), now=t)
        plant.follow(counts)
        if k % divider == 0:
            measured, times = plant.sample(), np.full(12, t + 0.001)
        counts = gen.step(now=t + 0.002, encoders=(measured, times))
        log.append((t, plant.joints.copy(), gen.position + gen.correction,
                    gen.correction.copy(), gen._lengths.copy(), counts))
    return gen, plant, log


def relative_error(command, joints):
    return float(np.max(np.abs(command - joints)) / np.max(np.abs(command)))


def check_limits(gen, log):
    """Every target within the cone, every cable within travel and speed, counts in range."""
    config = gen.config
    lengths = np.array([row[4] for row in log])
    assert lengths.min() >= config.cable_travel[0] and lengths.max() <= config.cable_travel[1]
    steps = np.abs(np.diff(lengths, axis=0))
    assert steps.max() <= config.max_cable_speed * config.control_period * (1 + 1e-9)
    targets = np.array([row[2] for row in log])
    assert np.all(bending(targets[:, 0::2], targets[:, 1::2]) <= config.joint_limits + 1e-9)
    counts = np.array([row[5] for row in log])
    limits = config.drive_limits()
    assert np.all(counts >= limits.min_counts) and np.all(counts <= limits.max_counts)


def test_open_loop_settles_a_tenth_short_of_the_command():
    gen, plant, log = simulate(POSE, 3.0, closed_loop=False)
    assert 0.09 <= relative_error(POSE, plant.joints) <= 0.11
    assert gen.status().closed_loop is None
    assert not np.any(gen.correction)


def test_closed_loop_removes_the_stretch_error_within_its_bound():
    gen, plant, log = simulate(POSE, 3.0, closed_loop=True)
    assert relative_error(POSE, plant.joints) < 0.005
    # The correction is what the stretch takes: c = p * e / (1 - e), about 0.033 rad here.
    status = gen.status().closed_loop
    assert 0.03 < status.max_correction < gen.config.closed_loop_max_correction
    assert status.at_bound == 0 and status.updates > 50
    check_limits(gen, log)
    # Settled within 3 time constants, not ringing: from 1.5 s on the error only falls.
    error = [relative_error(POSE, row[1]) for row in log if row[0] >= 1.5]
    assert error[-1] < 0.005 and max(error) < 0.03


def test_the_correction_never_bends_a_joint_beyond_its_limit():
    command = POSE.copy()
    limit = BusConfig.from_dict({}).joint_limits[0]
    command[0], command[1] = limit * math.cos(0.3), limit * math.sin(0.3)  # on the cone
    gen, plant, log = simulate(command, 3.0, closed_loop=True)
    check_limits(gen, log)
    assert gen.status().closed_loop.limited > 0
    # The joint on its limit stays short by the stretch (the loop may not push it further);
    # the others are corrected.
    assert 0.08 < abs(bending(*plant.joints[0:2]) - limit) / limit < 0.12
    assert relative_error(command[2:], plant.joints[2:]) < 0.01


def test_the_correction_is_bounded_and_reported_at_the_bound():
    gen, plant, log = simulate(POSE, 3.0, elasticity=0.3, closed_loop=True,
                               closed_loop_max_correction=0.05)
    corrections = np.array([row[3] for row in log])
    assert np.max(np.abs(corrections)) <= 0.05 + 1e-12
    status = gen.status().closed_loop
    assert status.at_bound >= 1 and status.max_correction == pytest.approx(0.05)
    check_limits(gen, log)
    # Still better than open loop: the bound is 0.05 rad of the 0.13 rad the stretch takes.
    assert relative_error(POSE, plant.joints) < 0.25


def test_the_correction_freezes_when_commands_stop_and_keeps_through_a_hold():
    gen, plant, log = simulate(POSE, 1.0, closed_loop=True)
    moving = gen.correction.copy()
    assert np.max(np.abs(moving)) > 0.01  # still converging
    # No more commands: after command_timeout (0.5 s) the correction no longer changes.
    gen, plant, log = simulate(None, 1.5, start=(gen, plant, 1.0))
    frozen = [row[3] for row in log if row[0] >= 1.0 + gen.config.command_timeout + 0.02]
    assert frozen and all(np.array_equal(frozen[0], c) for c in frozen)
    # A hold and the restart from the drives' counts (encoder stale, then fresh again): the
    # correction is kept and the targets do not jump.
    before = gen.counts()
    gen.hold()
    gen.reset_from_counts(np.append(plant.counts, 0.0), reset_correction=False)
    assert np.array_equal(gen.correction, frozen[-1])
    assert np.max(np.abs(gen.counts()[:-1] - plant.counts)) < 1.0
    assert np.max(np.abs(gen.counts() - before)) < 0.02 * np.max(np.abs(before))
    # Enable (reset_correction=True) and zero drop it.
    gen.reset_from_counts(np.append(plant.counts, 0.0), reset_correction=True)
    assert not np.any(gen.correction) and not np.any(gen.loop.correction)
    simulate(POSE, 0.5, start=(gen, plant, 2.5))
    assert np.any(gen.correction)
    gen.zero_cables(plant.counts)
    assert not np.any(gen.correction) and gen.status().closed_loop.max_correction == 0


def test_only_fresh_samples_are_integrated_once_against_the_delayed_setpoint():
    loop = JointLoop(1, gain=2.0, max_correction=0.1, delay=0.03, encoder_period=0.05,
                     encoder_timeout=0.08)
    for k in range(11):
        loop.record(1.0 + 0.01 * k, [0.01 * k, 0.0])  # a ramp of 1 rad/s, t = 1.0 .. 1.1
    # Measured on the ramp, 0.03 s late: no error, no correction.
    assert loop.update([0.05, 0.0], [1.08, 1.08], now=1.09) == 2
    assert np.allclose(loop.correction, 0.0, atol=1e-12)
    # Measured 0.02 rad short at t = 1.09: the same sample again does not count twice.
    assert loop.update([0.04, 0.0], [1.09, 1.09], now=1.095) == 2
    assert loop.correction[0] == pytest.approx(2.0 * 0.05 * 0.02)
    assert loop.update([0.04, 0.0], [1.09, 1.09], now=1.1) == 0
    # Stale (older than encoder_timeout), unknown (NaN) or before the history: not used.
    assert loop.update([0.0, 0.0], [1.095, 1.095], now=1.2) == 0
    assert loop.update([np.nan, np.nan], [1.1, 1.1], now=1.1) == 0
    assert loop.update([0.0, 0.0], [1.02, np.nan], now=1.05) == 0
    # A huge error saturates at the bound.
    loop.record(1.2, [1.0, -1.0])
    loop.record(1.3, [1.0, -1.0])
    for k in range(40):
        loop.update([0.0, 0.0], [1.25 + 0.001 * k] * 2, now=1.26)
    assert np.allclose(loop.correction, [0.1, -0.1]) and loop.status().at_bound == 2


@pytest.mark.parametrize('settings, reason', [
    ({'closed_loop': 1}, 'closed_loop must be true or false'),
    ({'closed_loop_gain': 0.0}, 'closed_loop_gain must be a positive'),
    ({'closed_loop_gain': 20.0}, 'stability'),
    ({'closed_loop_max_correction': -0.1}, 'closed_loop_max_correction must be a positive'),
    ({'closed_loop_max_correction': 0.8}, '<= 0.5 rad'),
    ({'closed_loop_delay': -0.01}, 'closed_loop_delay'),
    ({'closed_loop_delay': math.nan}, 'closed_loop_delay'),
])
def test_invalid_closed_loop_settings_are_refused(settings, reason):
    with pytest.raises(ConfigError, match=reason):
        BusConfig.from_dict(settings)


def test_on_the_bus_the_loop_brings_the_mock_within_two_percent():
    """On the bus (DriveMaster, MockRobot), stretch 0.1: open loop 10 % short, closed < 2 %."""
    results = {}
    for closed in (False, True):
        rig = SteppedRig(mock_cable_elasticity=0.1, closed_loop=closed)
        try:
            rig.enable()
            start = rig.sim()

            def error():
                return relative_error(POSE, rig.master.snapshot().joint_positions)

            def run(seconds, until=None):
                """Send the planner's 0.2 s command stream; return the seconds until `until`."""
                for k in range(int(round(seconds / 0.2))):
                    if until is not None and until():
                        return 0.2 * k
                    rig.generator.command_joints(POSE, np.zeros(12), now=rig.sim())
                    rig.sync(20)
                if until is not None:
                    raise AssertionError(f'not within {seconds} s of simulated time')
                return seconds
            if closed:
                settle = run(8.0, until=lambda: error() < 0.02)  # error < 2 % of the bend
                run(2.0)
                assert error() < 0.02  # and stays there (settled: about 0.2 %)
            else:
                run(2.0)
                assert 0.09 <= error() <= 0.11  # about 10 % short, settled there
                run(0.6)
                assert 0.09 <= error() <= 0.11
            results[closed] = (error(), settle if closed else None,
                               rig.master.snapshot().setpoints.closed_loop)
            step = rig.config.max_cable_speed * rig.config.control_period \
                * rig.config.servo_scalings()[0].counts_per_metre
            for drive in rig.config.drives[:-1]:
                targets = [struct.unpack('<Hl', data)[1]
                           for _, data in rig.recorder.of(drive.rpdo_cob_id, start)]
                assert min(targets) >= drive.min_counts and max(targets) <= drive.max_counts
                assert np.max(np.abs(np.diff(targets))) <= step + 1
        finally:
            rig.close()
    error, settle, status = results[True]
    assert status.max_correction <= rig.config.closed_loop_max_correction
    assert status.at_bound == 0
    print(f'open loop {100 * results[False][0]:.1f} %, closed loop < 2 % after {settle:.1f} s, '
          f'{100 * error:.2f} % 2 s later, max correction {status.max_correction:.4f} rad')
