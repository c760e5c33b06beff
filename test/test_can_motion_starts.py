"""
Every start of motion ramps from where the drives are: every RPDO of a run, checked.

On the SteppedRig (simulated time, SYNC by SYNC) a command stream that asks for more than the
cable speed limit runs through every kind of start of motion: enable, the end of a hold (lost
heartbeat, silent encoder), a drive fault reset, quick stop -> enable, disable -> enable, a
new command stream after the command timeout. The planner would not stop commanding while the
bridge holds, so the stream goes on through all of them. Then every target of every drive on
the bus is compared with the one before: no step beyond the per-cycle speed limit, ever.
"""

import math
import struct

from can_rig import SteppedRig
import numpy as np
from snake_path_follower.core.kinematics import bending_of


def _targets(rig, drive):
    return np.array([struct.unpack('<Hl', data)[1]
                     for _, data in rig.recorder.of(drive.rpdo_cob_id)], dtype=float)


class Stream:
    """Joint and feed commands every 5th SYNC (50 ms), faster than the cables may go."""

    def __init__(self, rig):
        self.rig = rig
        self.t = 0.0

    def command(self):
        t = self.t
        q = np.zeros(12)
        q[0::2] = 0.45 * math.sin(2.0 * t)  # every pitch: the outer cables add up
        q[1::2] = 0.3 * math.cos(1.3 * t)
        velocity = np.zeros(12)
        velocity[0::2] = 0.9 * math.cos(2.0 * t)
        velocity[1::2] = -0.39 * math.sin(1.3 * t)
        now = self.rig.sim()
        self.rig.generator.command_joints(q, velocity, now=now)
        self.rig.generator.command_feed(0.3 + 0.25 * math.sin(0.7 * t),
                                        0.175 * math.cos(0.7 * t), now=now)

    def run(self, syncs, commanding=True):
        for k in range(syncs):
            if commanding and k % 5 == 0:
                self.command()
                self.t += 0.05
            self.rig.sync()


def test_no_target_step_beyond_the_speed_limit_in_any_cycle_across_every_start_of_motion():
    rig = SteppedRig()
    try:
        stream = Stream(rig)
        rig.sync(20)
        rig.enable()
        stream.run(80)  # enable, then following at the cable speed limit
        c = rig.config
        faults = [
            (lambda: rig.mock.stop_heartbeat(7), lambda: rig.mock.restore(7)),
            (lambda: rig.mock.silence_encoder(34), lambda: rig.mock.restore(34)),
            (lambda: rig.mock.inject_fault(5), lambda: rig.master.enable(True)),
            (rig.master.quick_stop, lambda: rig.master.enable(True)),
            (lambda: rig.master.enable(False), lambda: rig.master.enable(True)),
        ]
        for cause, cure in faults:
            cause()
            stream.run(40)
            assert not rig.enabled()
            cure()
            stream.run(80)
            assert rig.enabled(), rig.master.snapshot().hold_reason
        stream.run(80, commanding=False)  # commands time out: hold
        stream.run(80)  # a new command stream
        assert rig.generator.status().clamp_counts['cable_speed'] > 0  # the limit worked
        worst = {}
        for i, drive in enumerate(c.drives):
            targets = _targets(rig, drive)
            assert len(targets) > 700
            steps = np.abs(np.diff(targets))
            worst[drive.name] = steps.max()
            limit = math.ceil(rig.master.max_target_step[i])
            assert steps.max() <= limit, (
                f'{drive.name}: target step {steps.max():.0f} counts > {limit} in cycle '
                f'{int(np.argmax(steps))}')
            assert targets.min() >= drive.min_counts and targets.max() <= drive.max_counts
        print('largest target step per cycle (counts):',
              {k: int(v) for k, v in worst.items() if k in ('cable_6_0', 'cable_1_0', 'feed')})
        # every cable target within the joint cone: the sent lengths, solved for the pose
        model, scalings = c.cable_model(), c.servo_scalings()
        cables = np.array([_targets(rig, d) for d in c.drives[:-1]])
        count = min(len(row) for row in cables)
        changes = np.array([[s.to_length_change(row[k]) for s, row in zip(scalings, cables)]
                            for k in range(0, count, 7)])
        for lengths in changes:
            pitch, yaw = model.joint_angles(lengths.reshape(-1, 3) + model.straight_lengths())
            assert np.all(bending_of(pitch, yaw) <= c.joint_limits + 1e-3)
    finally:
        rig.close()


def test_enabling_waits_until_a_target_is_where_the_drive_is():
    """A drive that moved while disabled: its target follows it, and only then enables."""
    rig = SteppedRig()
    try:
        rig.sync(20)
        rig.enable()
        since = rig.sim()
        rig.master.enable(False)
        rig.sync(5)
        rig.mock.positions[0] += 3000.0  # pushed by hand while disabled (15 periods' worth)
        rig.master.enable(True)
        rig.sync_until(rig.enabled, 60, 'enabled after the move')
        targets = [struct.unpack('<Hl', d)[1] for _, d in rig.recorder.of(
            rig.config.drives[0].rpdo_cob_id, since)]
        assert np.abs(np.diff(targets)).max() <= math.ceil(rig.master.max_target_step[0])
        assert abs(targets[-1] - rig.mock.positions[0]) <= 1
    finally:
        rig.close()
