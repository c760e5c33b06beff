"""
The planner knows where the robot is: installed planner and bridge (mock CAN) as processes.

- planner and bridge with different link lengths: nothing moves, ERROR names the field;
- joint_states stop (a robot that stops reporting): the planner pauses with ERROR "robot not
  responding", commands nothing, and goes on when the robot reports again at its pose;
- the bridge killed mid-motion: paused, ERROR "robot not responding", nothing commanded; a new
  bridge to the same (simulated, own process) robot: it goes on from where it stopped;
- a new robot at home under a body that was out: the planner stays paused, reports the
  measured pose and commands nothing;
- the planner SIGKILLed mid-motion and started again: paused at the measured pose from its
  journal, nothing moves by itself, ~/retract brings the body home along the traversed path;
- a journal cut at a random byte: refused with the reason, kept aside, nothing moves.

Judged on sequences of messages (no timing assertions): the deadlines are generous.
"""

import json
import math
import os
import random
import signal
import threading
import time
import uuid

import can
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Path
import numpy as np
import pytest
from ros_support import installed_config, LATCHED_PATH, NodeProcess, private_bus, wait_for
from sensor_msgs.msg import JointState
from snake_path_follower.hardware.bus_config import BusConfig
from snake_path_follower.hardware.object_layout import DRIVE_RPDO, DRIVE_TPDO
from snake_path_follower.nodes.conversions import interleave
from snake_path_follower.nodes.robot_parameters import LATCHED_DESCRIPTION
from snake_path_follower.planning.planner_session import PlannerConfig, PlannerSession
from snake_path_follower.robot_description import from_params_files, RobotDescription
from std_msgs.msg import String
from std_srvs.srv import Trigger
from test_planner_node import path_msg, s_bend_points

DEADLINE = 40.0
DEEP = 1000  # keep every command even when the test's executor falls behind
STEP = 0.05  # s: a quick planner; the simulated robot keeps up with 5 mm every 50 ms
NAMES = [f'joint_{i}_{a}' for i in range(1, 7) for a in ('pitch', 'yaw')]


def planner_status(recording):
    """Latest planner status as (level, values with 'message')."""
    for msg in reversed(recording.messages):
        for status in msg.status:
            if status.name == 'planner: planner':
                values = {kv.key: kv.value for kv in status.values}
                values['message'] = status.message
                return status.level, values
    return None, {}


def state(recording):
    return planner_status(recording)[1].get('message')


class Rig:
    """Recordings of the topics between the planner and the bridge, and the processes."""

    def __init__(self, ros, tmp_path):
        self.ros = ros
        # A namespace of its own: the other tests' planners, bridges and latched paths (in
        # this ROS domain) must not reach this rig's nodes, nor its nodes theirs.
        self.ns = ns = f'/rig_{uuid.uuid4().hex[:8]}'
        self.journal = str(tmp_path / 'planner_journal.json')
        self.commands = ros.record(JointState, f'{ns}/joint_commands', DEEP)
        self.feed = ros.record(JointState, f'{ns}/feed_command', DEEP)
        self.states = ros.record(JointState, f'{ns}/joint_states', 100)
        self.diagnostics = ros.record(DiagnosticArray, f'{ns}/diagnostics', DEEP)
        self.paths = ros.publisher(Path, f'{ns}/path', LATCHED_PATH)
        self.robot = installed_config('robot.yaml')
        self.files = [self.robot, installed_config('mock.yaml')]
        self.bus = private_bus()  # a udp_multicast CAN bus of this rig's own

    def simulated_robot(self, **parameters):
        """Start mock_robot (the drives and encoders) on the rig's bus; it keeps its pose."""
        robot = NodeProcess('mock_robot', self.files, {**self.bus, **parameters},
                            args=self.remap)
        try:
            robot.wait_for_output('simulating', DEADLINE)
        except RuntimeError:
            robot.close()
            raise
        return robot

    def bridge(self, **parameters):
        # In a namespace the YAML's `hardware_bridge:` section (mock.yaml's auto_enable) does
        # not apply: params files name nodes by their full name.
        return NodeProcess('hardware_bridge', self.files,
                           {**self.bus, 'auto_enable': True, **parameters}, args=self.remap)

    def planner(self, **parameters):
        return NodeProcess('planner', [self.robot], {
            'step_period': STEP, 'journal_path': self.journal, **parameters}, args=self.remap)

    @property
    def remap(self):
        return ['--ros-args', '-r', f'__ns:={self.ns}']

    def wait_state(self, wanted, process):
        wait_for(lambda: state(self.diagnostics) == wanted, DEADLINE,
                 what=f'planner {wanted}\n{process.output()[-3000:]}')

    def measured_feed(self):
        return self.states.last().position[-1]

    def call(self, name):
        return self.ros.call(Trigger, f'{self.ns}/planner/{name}', timeout=10.0)


def stamp(msg):
    """Return the seconds a message is stamped with (the system clock, as the nodes use)."""
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def stamped_after(recording, when):
    """Return the recorded messages stamped after `when` (time.time() seconds)."""
    return [m for m in recording.messages if stamp(m) > when]


def silence(rig):
    """Return the seconds without joint_states the planner reports (0 while they come)."""
    reason = planner_status(rig.diagnostics)[1].get('robot', '')
    if not reason.startswith('robot not responding: no joint_states for '):
        return 0.0
    return float(reason.split('for ')[1].split(' s')[0])


def robot_ok(rig):
    """Tell whether the planner accepts the robot, and this test hears the robot too."""
    return planner_status(rig.diagnostics)[1].get('robot') == 'ok' and len(rig.states) > 0


def error_lines(output, text):
    return [line for line in output.splitlines() if line.startswith('[ERROR]') and text in line]


def test_different_link_lengths_nothing_moves_error_names_the_field(ros, tmp_path):
    rig = Rig(ros, tmp_path)
    other = {'robot.link_lengths': [0.2] * 6}  # the bridge's robot, not the planner's
    with rig.simulated_robot(**other), rig.bridge(**other) as bridge, \
            rig.planner() as planner:
        wait_for(lambda: 'link_lengths' in planner_status(rig.diagnostics)[1].get('robot', ''),
                 DEADLINE, what=f'mismatch reported\n{planner.output()}{bridge.output()}')
        rig.paths.publish(path_msg(s_bend_points()))
        wait_for(lambda: planner_status(rig.diagnostics)[1].get('paths_accepted') == '1',
                 DEADLINE, what='path accepted (and held)')
        level, values = planner_status(rig.diagnostics)
        assert level == DiagnosticStatus.ERROR and values['message'] == 'paused'
        assert 'link_lengths (planner [0.185' in values['robot']
        # A second of the bridge's measurements later: not one command has gone out.
        count = len(rig.states)
        wait_for(lambda: len(rig.states) >= count + 20, DEADLINE, what='20 joint_states')
        assert len(rig.commands) == 0 and len(rig.feed) == 0
        lines = error_lines(planner.output(), 'robot description differs')
        assert len(lines) == 1 and 'link_lengths' in lines[0], planner.output()


class FakeRobot:
    """A robot in the test process: the bridge's description and joint_states of the commands."""

    def __init__(self, ros, rig):
        self.ros, self.rig = ros, rig
        self.reporting = threading.Event()
        self.reporting.set()
        description = ros.publisher(String, f'{rig.ns}/robot_description', LATCHED_DESCRIPTION)
        description.publish(String(data=RobotDescription.from_values({}).to_json()))
        self._publisher = ros.publisher(JointState, f'{rig.ns}/joint_states')
        self._timer = ros.node.create_timer(0.05, self._report)

    def _report(self):
        if not self.reporting.is_set():
            return
        command, feed = self.rig.commands.last(), self.rig.feed.last()
        msg = JointState(name=NAMES + ['feed'])
        msg.header.stamp = self.ros.node.get_clock().now().to_msg()
        msg.position = (list(command.position) if command else [0.0] * 12) + [
            feed.position[0] if feed else 0.0]
        self._publisher.publish(msg)


def test_joint_states_stop_pause_with_error_and_go_on_when_back(ros, tmp_path):
    rig = Rig(ros, tmp_path)
    robot = FakeRobot(ros, rig)
    with rig.planner() as planner:
        wait_for(lambda: robot_ok(rig), DEADLINE,
                 what=f'robot agrees\n{planner.output()}')
        rig.paths.publish(path_msg(s_bend_points()))
        wait_for(lambda: len(rig.feed) >= 20, DEADLINE, what='20 steps')
        robot.reporting.clear()  # the robot goes silent
        wait_for(lambda: state(rig.diagnostics) == 'paused', DEADLINE, what='paused')
        level, values = planner_status(rig.diagnostics)
        assert level == DiagnosticStatus.ERROR
        assert values['robot'].startswith('robot not responding')
        # Once paused, nothing more is commanded while the robot says nothing.
        count = len(rig.feed)
        wait_for(lambda: silence(rig) >= 1.5, DEADLINE, what='1.5 s of silence')
        assert len(rig.feed) <= count + 1  # at most the step that was under way
        assert len(error_lines(planner.output(), 'robot not responding')) == 1
        robot.reporting.set()  # back, at the pose it was commanded
        wait_for(lambda: state(rig.diagnostics) == 'following', DEADLINE, what='following')
        rig.wait_state('done', planner)
        feed = np.array([m.position[0] for m in rig.feed.messages])
        assert np.all(np.diff(feed) >= -1e-12) and np.max(np.diff(feed)) <= 0.005 + 1e-9
        assert 'robot reports and agrees: commanding again' in planner.output()


def feed_on_the_wire(trace, description):
    """Return the feed drive's reports in a CAN trace as [(time.time() s, feed m)]."""
    cob_id = description.tpdo_cob_base + description.feed_node_id
    scaling = BusConfig.from_description(description).feed_scaling()
    return [(msg.timestamp, float(scaling.to_position(DRIVE_TPDO.unpack(msg.data)[1])))
            for msg in can.LogReader(trace)
            if msg.arbitration_id == cob_id and len(msg.data) == DRIVE_TPDO.size]


def feed_drive_frames(trace, description):
    """Return the feed drive's (reported position, commanded target) counts in a CAN trace."""
    reported = description.tpdo_cob_base + description.feed_node_id
    commanded = description.rpdo_cob_base + description.feed_node_id
    positions, targets = [], []
    for msg in can.LogReader(trace):
        if msg.arbitration_id == reported and len(msg.data) == DRIVE_TPDO.size:
            positions.append(DRIVE_TPDO.unpack(msg.data)[1])
        elif msg.arbitration_id == commanded and len(msg.data) == DRIVE_RPDO.size:
            targets.append(DRIVE_RPDO.unpack(msg.data)[1])
    return positions, targets


def test_bridge_killed_mid_motion_pauses_and_goes_on_when_a_bridge_is_back(ros, tmp_path):
    rig = Rig(ros, tmp_path)
    trace = str(tmp_path / 'second_bridge.log')
    with rig.simulated_robot() as robot, rig.planner() as planner, rig.bridge() as bridge:
        wait_for(lambda: robot_ok(rig), DEADLINE,
                 what=f'robot agrees\n{planner.output()}{bridge.output()}')
        rig.paths.publish(path_msg(s_bend_points()))
        wait_for(lambda: len(rig.feed) and rig.feed.last().position[0] >= 0.05, DEADLINE,
                 what='feed 0.05 m')
        bridge.process.send_signal(signal.SIGKILL)
        bridge.process.wait(DEADLINE)
        wait_for(lambda: state(rig.diagnostics) == 'paused', DEADLINE, what='paused')
        level, values = planner_status(rig.diagnostics)
        assert level == DiagnosticStatus.ERROR and 'robot not responding' in values['robot']
        last_command = float(values['feed_m'])
        # Judged by the messages' stamps, not by when this test got them: on a busy machine
        # its recordings run a second or more behind the nodes.
        paused = time.time()
        # Paused and silent: a second without a bridge, nothing commanded but the step that
        # was under way when the planner noticed.
        wait_for(lambda: silence(rig) >= 1.5, DEADLINE, what='1.5 s without a bridge')
        restarted = time.time()
        # The simulated robot (its own process) holds where it was, as real drives do. The
        # planner commanded on until it noticed (joint_states_timeout): it goes on from the
        # robot's pose, a few steps back along the motion, not from its last command.
        with rig.bridge(can_trace_file=trace) as again:
            try:
                wait_for(lambda: state(rig.diagnostics) == 'following', DEADLINE)
            except AssertionError:
                raise AssertionError(f'not following again: {planner_status(rig.diagnostics)}'
                                     f'\n{again.output()[-3000:]}\n{robot.output()[-2000:]}')
            wait_for(lambda: len(stamped_after(rig.feed, restarted)) >= 10, DEADLINE,
                     what='10 more steps')
            wait_for(lambda: len(stamped_after(rig.states, restarted)) >= 5, DEADLINE,
                     what='joint_states of the new bridge')
        # The new bridge's trace (flushed when it exits) is what the drives said on the
        # wire. It, not this test's own joint_states recording, is the truth to judge by: on
        # a busy machine this test may discover the new bridge seconds after the planner
        # does, when the feed has long moved on (seen: first report heard 2.8 s after the
        # restart, at 0.238 m, while the trace shows the planner went on at 0.049 m).
        description = from_params_files([rig.robot], 'hardware_bridge')
        wire = feed_on_the_wire(trace, description)
        assert wire, 'no feed drive TPDO in the trace'
        # The new bridge's first target for the feed drive is where the drive stood, and
        # none steps beyond the feed's speed limit. (Seen before the fix: its master sent the
        # feed drive a guessed target of 0, 213#0F00 00000000, before its first TPDO was in.)
        positions, targets = feed_drive_frames(trace, description)
        assert targets and abs(targets[0] - positions[0]) <= 1, (targets[:3], positions[:3])
        config = BusConfig.from_description(description)
        step = description.max_feed_speed * config.control_period
        limit = float(config.feed_scaling().to_counts(step) - config.feed_scaling().to_counts(0))
        largest = np.abs(np.diff(targets)).max()
        assert largest <= abs(limit) + 1, (largest, limit)
        assert len([m for m in stamped_after(rig.feed, paused) if stamp(m) < restarted]) <= 1
        resumed = stamped_after(rig.feed, restarted)
        feed = [m.position[0] for m in resumed]
        # Where the feed drive stood when the planner went on: its last report before the
        # planner's first command to the new bridge.
        before = [feed_m for at, feed_m in wire if at <= stamp(resumed[0])]
        assert before, (stamp(resumed[0]) - restarted, wire[:3])
        stood = before[-1]
        # On from the robot's pose, behind the last command.
        assert last_command - feed[0] > 0.005, (feed[:3], last_command)
        assert abs(feed[0] - stood) <= 2 * 0.005 + 0.002, (feed[:3], stood)
        assert np.all(np.diff(feed) > 0) and np.max(np.diff(feed)) <= 0.005 + 1e-9
        # The bridge reports what the drive said: each joint_states this test heard from the
        # new bridge carries a feed the drive reported on the wire shortly before its stamp
        # (the stamp is the publish time; the value the newest TPDO the master had handled).
        # Shortly: 0.25 s, for a receive thread that a loaded machine holds back (seen beside
        # two CPU hogs: 143 ms, a report of 0.0547 m stamped when the wire said 0.0690 m).
        # Never a value from after the stamp, nor one the drive never had.
        heard = [(stamp(m), m.position[-1]) for m in stamped_after(rig.states, restarted)
                 if math.isfinite(m.position[-1])]
        assert heard
        for at, feed_m in heard:
            near = [feed_m_wire for t, feed_m_wire in wire if at - 0.25 <= t <= at + 0.001]
            assert near and min(abs(feed_m - w) for w in near) <= 0.002, (at - restarted,
                                                                          feed_m, near)
        # Logged once per silence, not per check (a bridge starting up on a loaded machine
        # may leave a second short gap before its encoders report).
        assert 1 <= len(error_lines(planner.output(), 'robot not responding')) <= 2
        assert 'robot reports and agrees: commanding again' in planner.output()
        assert 'behind the last command, on the motion: rewound' in planner.output()


def test_a_new_robot_at_home_under_a_body_out_is_reported_and_nothing_moves(ros, tmp_path):
    rig = Rig(ros, tmp_path)
    with rig.planner() as planner:
        with rig.simulated_robot(), rig.bridge() as bridge:
            wait_for(lambda: robot_ok(rig),
                     DEADLINE, what=f'robot agrees\n{planner.output()}{bridge.output()}')
            rig.paths.publish(path_msg(s_bend_points()))
            # Far enough out that home is beyond what the planner could have commanded
            # after the robot's last report (it would go on from there, see above).
            wait_for(lambda: len(rig.feed) and rig.feed.last().position[0] >= 0.15, DEADLINE,
                     what='feed 0.15 m')
        wait_for(lambda: state(rig.diagnostics) == 'paused', DEADLINE, what='paused')
        held_feed = float(planner_status(rig.diagnostics)[1]['feed_m'])
        # Another simulated robot starts straight at feed 0: not where the body was.
        with rig.simulated_robot(), rig.bridge():
            wait_for(lambda: 'measured pose does not agree' in planner_status(
                rig.diagnostics)[1].get('robot', ''), DEADLINE, what='disagreement reported')
            level, values = planner_status(rig.diagnostics)
            assert level == DiagnosticStatus.ERROR and values['message'] == 'paused', \
                planner.output()[-4000:]
            assert f'planner {held_feed:.4f} m' in values['robot']
            assert values['measured_pose'].startswith('feed 0.0000 m')
            count, start = len(rig.feed), len(rig.states)
            wait_for(lambda: len(rig.states) >= start + 40, DEADLINE, what='40 joint_states')
            assert len(rig.feed) == count  # nothing is commanded to the new robot
            assert not rig.call('resume').success


def by_stamp(joint_messages, feed_messages):
    """Pair joint and feed commands by their common stamp: (joints (k, 2n), feed (k,))."""
    def stamp(msg):
        return (msg.header.stamp.sec, msg.header.stamp.nanosec)
    feeds = {stamp(m): m.position[0] for m in feed_messages}
    pairs = [(np.array(m.position), feeds[stamp(m)]) for m in joint_messages
             if stamp(m) in feeds]
    return np.array([j for j, _ in pairs]), np.array([f for _, f in pairs])


def offline_retraction(journal, feed):
    """Return the core's joint commands by feed, retracting from `feed` along the journal."""
    session = PlannerSession(PlannerConfig(step_period=STEP))
    follower, path, arrangement = session.replay(journal, feed=feed)
    pose = session.replayed_pose(arrangement)
    session.restore(journal, follower, path, arrangement, (pose[0], pose[1], feed))
    session.retract()
    expected = {}
    while session.state != 'idle':
        command = session.step()
        expected[round(command.feed, 9)] = interleave(command.pitch, command.yaw)
    return expected


def forward_at(joints, feeds, feed):
    """Return the forward motion's joint command at `feed`, interpolated between steps."""
    order = np.argsort(feeds, kind='stable')
    return np.array([np.interp(feed, feeds[order], joints[order, k])
                     for k in range(joints.shape[1])])


def test_planner_killed_mid_motion_restarts_paused_and_retracts_along_the_path(ros, tmp_path):
    rig = Rig(ros, tmp_path)
    with rig.simulated_robot(), rig.bridge() as bridge:
        with rig.planner() as planner:
            wait_for(lambda: robot_ok(rig),
                     DEADLINE, what=f'robot agrees\n{planner.output()}{bridge.output()}')
            rig.paths.publish(path_msg(s_bend_points()))
            wait_for(lambda: len(rig.feed) and rig.feed.last().position[0] >= 0.2, DEADLINE,
                     what='feed 0.2 m')
            planner.process.send_signal(signal.SIGKILL)
            planner.process.wait(DEADLINE)
        forward_joints, forward_feed = by_stamp(rig.commands.messages, rig.feed.messages)
        # The bridge holds where its setpoint is when the commands stop: the last command
        # plus half a step at its velocity. (This test's recording may lag the planner.)
        start = len(rig.states)
        wait_for(lambda: len(rig.states) >= start + 20, DEADLINE, what='robot holding')
        held = rig.measured_feed()
        journal = json.load(open(rig.journal))['payload']
        assert journal['state'] == 'following' and journal['path'] is not None
        # Written just after each command: at most one step behind the last, which the
        # robot overran by at most half a step.
        assert abs(held - journal['feed']) <= 1.5 * 0.005 + 1e-3
        assert held >= forward_feed[-1] - 1e-3
        rig.commands.clear()
        rig.feed.clear()
        rig.diagnostics.clear()
        with rig.planner() as planner:
            rig.wait_state('paused', planner)
            assert 'restored from the journal: paused at feed' in planner.output()
            level, values = planner_status(rig.diagnostics)
            assert values['robot'] == 'ok' and values['paused_from'] == 'following'
            # Paused at the measured pose (replayed along the journal's path to that feed).
            assert float(values['feed_m']) == pytest.approx(held, abs=1e-5)
            # Nothing moves by itself: the robot stays where it is for a second and more.
            start = len(rig.states)
            wait_for(lambda: len(rig.states) >= start + 25, DEADLINE, what='25 joint_states')
            measured = np.array([m.position for m in rig.states.messages[start:]])
            assert np.ptp(measured[:, -1]) < 1e-5 and abs(measured[-1, -1] - held) < 1e-5
            assert np.max(np.ptp(measured[:, :-1], axis=0)) < 2e-3  # a few encoder counts
            assert np.ptp([m.position[0] for m in rig.feed.messages]) == 0.0  # holds only
            response = rig.call('retract')
            assert response.success, response.message
            rig.wait_state('idle', planner)
            # Home within the feed tolerance: the bridge's interpolation runs on for half a
            # step with the last command's velocity (about 1 mm here) before it holds.
            try:
                wait_for(lambda: abs(rig.measured_feed()) <= 0.002, DEADLINE)
            except AssertionError:
                raise AssertionError(f'robot not home: measured {rig.measured_feed()}, planner '
                                     f'{planner_status(rig.diagnostics)[1]}\nbridge:\n'
                                     f'{bridge.output()[-4000:]}') from None
            wait_for(lambda: rig.feed.last().position[0] == 0.0, DEADLINE, what='last command')
            # Home along the traversed path: the retraction is exactly the core's, along the
            # journal's path from the pose the planner held (commands paired by stamp; this
            # test may miss a few of them under load, never a wrong one).
            held_command = rig.feed.messages[0].position[0]
            expected = offline_retraction(journal, held_command)
            joints, feeds = by_stamp(rig.commands.messages, rig.feed.messages)
            back = [(j, f) for j, f in zip(joints, feeds) if f < held_command]
            assert back and back[-1][1] == 0.0 and np.all(np.diff([f for _, f in back]) < 0)
            matched = [np.max(np.abs(j - expected[round(f, 9)])) for j, f in back
                       if round(f, 9) in expected]
            assert len(matched) >= 30 and max(matched) < 1e-9, (len(matched), max(matched))
            # ... which is the way it came in: the forward commands (5 mm apart), within what
            # the angles change between two of them.
            worst = max(np.max(np.abs(j - forward_at(forward_joints, forward_feed, f)))
                        for j, f in back if f <= forward_feed.max())
            assert worst < 0.05, worst
            assert planner.alive()


def test_journal_cut_at_a_random_byte_is_refused_and_nothing_moves(ros, tmp_path):
    rig = Rig(ros, tmp_path)
    with rig.simulated_robot(), rig.bridge() as bridge:
        with rig.planner() as planner:
            wait_for(lambda: robot_ok(rig),
                     DEADLINE, what=f'robot agrees\n{planner.output()}{bridge.output()}')
            rig.paths.publish(path_msg(s_bend_points()))
            wait_for(lambda: len(rig.feed) and rig.feed.last().position[0] >= 0.1, DEADLINE,
                     what='feed 0.1 m')
            planner.process.send_signal(signal.SIGKILL)
            planner.process.wait(DEADLINE)
        data = open(rig.journal, 'rb').read()
        cut = random.Random().randrange(len(data))
        with open(rig.journal, 'wb') as stream:
            stream.write(data[:cut])
        rig.commands.clear()
        rig.feed.clear()
        rig.diagnostics.clear()
        with rig.planner() as planner:
            wait_for(lambda: 'refused' in planner_status(rig.diagnostics)[1].get(
                'journal_at_start', ''), DEADLINE, what=f'journal refused (cut at {cut})')
            values = planner_status(rig.diagnostics)[1]
            assert 'corrupt journal' in values['journal_at_start'] or \
                'not a planner journal' in values['journal_at_start'], values
            assert os.path.exists(rig.journal + '.refused')  # kept for inspection
            # Body out, no usable journal: the planner's pose (home) is not the robot's.
            wait_for(lambda: 'measured pose does not agree' in planner_status(
                rig.diagnostics)[1].get('robot', ''), DEADLINE, what='disagreement')
            start = len(rig.states)
            wait_for(lambda: len(rig.states) >= start + 20, DEADLINE, what='20 joint_states')
            assert len(rig.commands) == 0 and len(rig.feed) == 0
            assert error_lines(planner.output(), 'refused')
