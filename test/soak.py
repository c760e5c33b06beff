"""
Soak of the hardware bridge in mock mode: `make soak` (SOAK_ARGS="--minutes 10").

The installed `mock_robot` and `hardware_bridge` run as two processes on a udp_multicast CAN bus
of their own (config/mock.yaml, a free port). This process is the planner and the operator:
- it commands the paper's S-bend forward to its end and back to the entry point, again and
  again (the core's PathFollower, the planner's algorithm, one step every 0.2 s), and now and
  then a command the bridge must clamp (beyond the joint limit, beyond the feed travel, an
  absurd velocity);
- it injects faults at random through `mock_robot/inject` (lost heartbeat, silent encoder,
  drive fault) and calls ~/quick_stop, ~/enable false and ~/enable true, each cured after a
  random time;
- it records every frame on the bus as a CAN analyser would (a python-can bus of its own on
  the same group and port) and every diagnostics message of the bridge.

It reports, and fails (exit status 1) unless each of the first five is zero:
- target steps beyond the speed limit: consecutive RPDO targets of a drive, one SYNC apart,
  further apart than max_cable_speed / max_feed_speed allow in one period (rounded up);
- targets beyond a drive's travel, and cable targets whose pose (solved from the cable
  lengths sent) bends a joint beyond the limit (by more than 1e-3 rad, the solve's misfit);
- unreported clamps: a command the bridge had to clamp whose clamp counter did not rise;
- false stale holds: an ERROR of a drive or encoder into which no fault was injected (up to
  1 s after its cure), or a bridge ERROR while nothing was injected;
- ~/enable refused after a cure.
Besides: detection times, diagnostics rate, the bridge's receive-delay and heartbeat-gap
margins, late control cycles, log lines.
"""

import argparse
import json
import math
import os
import random
import socket
import sys
import threading
import time

if 'SPF_KEEP_ROS_DOMAIN' not in os.environ:
    os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 100)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import can  # noqa: E402 - the ROS environment above first
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
import numpy as np  # noqa: E402
from ros_support import (  # noqa: E402
    installed_config, private_bus, RosHarness, SimulatedRobot, wait_for)
from sensor_msgs.msg import JointState  # noqa: E402
from snake_path_follower.core import PathFollower, scenarios, SnakeModel  # noqa: E402
from snake_path_follower.core.kinematics import bending_of, clamp_to_cone  # noqa: E402
from snake_path_follower.hardware import object_layout as ol  # noqa: E402
from snake_path_follower.hardware.bus_config import BusConfig  # noqa: E402
from snake_path_follower.hardware.can_bus import open_bus  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402
import yaml  # noqa: E402

STEP_PERIOD = 0.2
FEED_STEP = 0.005
GRACE = 1.0  # s after a cure in which the node may still be reported
SILENCE_MARGIN = 0.005  # s: a gap this close to a timeout counts as a silence on the bus


def mock_config(port):
    """Return the BusConfig both processes run with (the installed YAML files)."""
    values = {}
    for name in ('hardware_bridge.yaml', 'mock.yaml'):
        with open(installed_config(name)) as stream:
            for section in yaml.safe_load(stream).values():
                values.update(section.get('ros__parameters', {}))
    values['udp_port'] = port
    known = set(BusConfig.from_dict({}).values)
    return BusConfig.from_dict({k: v for k, v in values.items() if k in known})


class BusRecorder(can.Listener):
    """Judges every RPDO target against the one before, as it arrives."""

    def __init__(self, config):
        self.config = config
        self.bus = open_bus(config.interface, config.channel, config.bitrate, config.udp_port)
        try:  # room for a second of traffic should this process fall behind (4 MB max here)
            self.bus._multicast._socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF,
                                                   4 << 20)
        except (AttributeError, OSError):
            pass
        self.bus.set_filters([{'can_id': ol.SYNC_COB_ID, 'can_mask': 0x7FF},
                              {'can_id': ol.RPDO1_BASE, 'can_mask': 0x780},
                              {'can_id': ol.TPDO1_BASE, 'can_mask': 0x780},
                              {'can_id': ol.HEARTBEAT_BASE, 'can_mask': 0x780}])
        # Silences on the bus itself (the simulated devices, or the SYNC, late on a loaded
        # machine): node id -> [(start, end)] wall-clock receive times of gaps in its frames
        # longer than SILENCE, heartbeats and TPDOs apart.
        self.silences = {}
        self.last_frame = {}
        self.sync_gaps = []
        self.last_sync_time = None
        self.tpdo_node = {d.tpdo_cob_id: d.node_id for d in config.drives}
        self.tpdo_node.update({e.tpdo_cob_id: e.node_id for e in config.encoders})
        self.index = {d.rpdo_cob_id: i for i, d in enumerate(config.drives)}
        scalings = config.servo_scalings()
        feed = config.feed_scaling()
        self.limit = np.array([math.ceil(abs(s.counts_per_metre) * config.max_cable_speed
                                         * config.control_period) for s in scalings]
                              + [math.ceil(abs(feed.counts_per_metre) * config.max_feed_speed
                                           * config.control_period)])
        self.scalings = scalings
        self.model = config.cable_model()
        n = len(config.drives)
        self.last = [None] * n
        self.last_sync = [0] * n
        self.last_time = [0.0] * n
        self.current = np.zeros(n)
        self.syncs = 0
        self.rpdos = 0
        self.judged = 0
        self.beyond = []
        self.spanning = 0
        self.beyond_spanning = 0
        self.spanning_beyond_one = 0
        self.max_step = np.zeros(n)
        self.beyond_travel = 0
        self.max_bending = 0.0
        self.bending_checked = 0
        self.notifier = can.Notifier(self.bus, [self], timeout=0.1)

    def _frame(self, key, node_id, when, timeout):
        last = self.last_frame.get(key)
        if last is not None and when - last > timeout - SILENCE_MARGIN:
            self.silences.setdefault(node_id, []).append((last, when))
        self.last_frame[key] = when

    def silent_near(self, node_id, when, before=1.5):
        """Tell whether the bus itself lacked the node's frames for a timeout near `when`."""
        now = time.time()
        for (kind, node), last in list(self.last_frame.items()):
            if node == node_id and now - last > 0.07:
                return True  # silent right now
        return any(end >= when - before and start <= when
                   for start, end in self.silences.get(node_id, []))

    def on_message_received(self, msg):
        cob = msg.arbitration_id
        when = msg.timestamp or time.time()
        if cob & 0x780 == ol.HEARTBEAT_BASE:
            node = cob - ol.HEARTBEAT_BASE
            self._frame(('heartbeat', node), node, when, self.config.heartbeat_timeout)
            return
        if cob in self.tpdo_node:
            node = self.tpdo_node[cob]
            timeout = (self.config.encoder_timeout if node in self.config.encoder_node_ids
                       else self.config.drive_timeout)
            self._frame(('tpdo', node), node, when, timeout)
            return
        if cob == ol.SYNC_COB_ID:
            if self.last_sync_time is not None and \
                    when - self.last_sync_time > 2.5 * self.config.control_period:
                self.sync_gaps.append(when - self.last_sync_time)
            self.last_sync_time = when
            self.syncs += 1
            if self.syncs % 25 == 0 and all(v is not None for v in self.last):
                self._check_pose()
            return
        i = self.index.get(cob)
        if i is None or len(msg.data) < ol.DRIVE_RPDO.size:
            return
        _, target = ol.DRIVE_RPDO.unpack_from(bytes(msg.data))
        self.rpdos += 1
        drive = self.config.drives[i]
        if not drive.min_counts <= target <= drive.max_counts:
            self.beyond_travel += 1
        when = msg.timestamp or time.time()
        if self.last[i] is not None:
            step = abs(target - self.last[i])
            # periods between the two targets: by the SYNCs seen, and by the receive times
            # (a burst this recorder lost takes the SYNCs with it)
            gap = when - self.last_time[i]
            apart = max(self.syncs - self.last_sync[i],
                        int(round(gap / self.config.control_period)))
            if apart <= 1:
                self.judged += 1
                self.max_step[i] = max(self.max_step[i], step)
                if step > self.limit[i]:
                    self.beyond.append((round(when, 3), drive.name, step, round(gap, 4)))
            else:  # a frame lost by this recorder, or a control cycle that ran late
                self.spanning += 1
                if step > apart * self.limit[i]:
                    self.beyond_spanning += 1
                if step > self.limit[i]:
                    self.spanning_beyond_one += 1
        self.last[i], self.last_sync[i], self.last_time[i] = target, self.syncs, when
        self.current[i] = target

    def _check_pose(self):
        changes = np.array([s.to_length_change(c) for s, c in
                            zip(self.scalings, self.current[:-1])])
        try:
            pitch, yaw = self.model.joint_angles(changes.reshape(-1, 3)
                                                 + self.model.straight_lengths())
        except ValueError:
            return
        self.bending_checked += 1
        self.max_bending = max(self.max_bending, float(np.max(bending_of(pitch, yaw))))

    def close(self):
        self.notifier.stop()
        self.bus.shutdown()


class Soak:
    """The operator and the planner of the soak (see the module docstring)."""

    def __init__(self, ros, config, seed, recorder):
        self.ros = ros
        self.recorder = recorder
        self.bus_silences_reported = []
        self.config = config
        self.random = random.Random(seed)
        self.lock = threading.Lock()
        self.windows = {}  # node id -> [(start, end or None)]
        self.any_fault_since = None  # bridge-level ERROR allowed while any fault lasts
        self.events = []
        self.detections = []
        self.enable_refusals = []
        self.expected_clamps = []  # (time, counter name, value before)
        self.unreported = []
        self.false_errors = []
        self.bridge_messages = 0
        self.level_counts = {0: 0, 1: 0, 2: 0}
        self.last_bridge_values = {}
        self.pending_detection = {}
        self.commands = 0
        self.stop = threading.Event()
        self.joints = ros.publisher(JointState, 'joint_commands')
        self.feed = ros.publisher(JointState, 'feed_command')
        self.inject = ros.publisher(String, 'mock_robot/inject')
        ros.node.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics, 50)
        model = SnakeModel(np.array(config.link_lengths), config.joint_limit)
        self.follower = PathFollower(model, scenarios.s_bend().resample(0.005))
        self.direction = 1.0
        self.names = config.joint_names
        self.trips = 0

    # --- diagnostics --------------------------------------------------------------------
    def _on_diagnostics(self, msg):
        now = time.monotonic()
        bridge = next((s for s in msg.status if s.name == 'hardware_bridge: bridge'), None)
        if bridge is None:
            return
        values = {kv.key: kv.value for kv in bridge.values}
        with self.lock:
            self.bridge_messages += 1
            level = (int.from_bytes(bridge.level, 'little') if isinstance(bridge.level, bytes)
                     else int(bridge.level))
            self.level_counts[level] = self.level_counts.get(level, 0) + 1
            self.last_bridge_values = values
            for status in msg.status[1:]:
                if status.level != DiagnosticStatus.ERROR:
                    continue
                node_id = int(next(kv.value for kv in status.values if kv.key == 'node_id'))
                if node_id in self.pending_detection:
                    self.detections.append(now - self.pending_detection.pop(node_id))
                if self._expected(node_id, now):
                    continue
                wall = time.time() - (time.monotonic() - now)
                if self.recorder.silent_near(node_id, wall):
                    # the node's frames really were missing on the bus: a true detection of
                    # the simulated robot (or the SYNC) falling behind, not a false hold
                    self.bus_silences_reported.append((round(now, 3), status.name,
                                                       status.message))
                else:
                    self.false_errors.append((round(now, 3), status.name, status.message))

    def _expected(self, node_id, now):
        return any(start <= now and (end is None or now <= end + GRACE)
                   for start, end in self.windows.get(node_id, []))

    def _any_fault(self, now):
        return any(self._expected(node_id, now) for node_id in self.windows)

    # --- commands -------------------------------------------------------------------------
    def command_loop(self):
        pitch = np.zeros(len(self.names) // 2)
        yaw = np.zeros_like(pitch)
        feed = 0.0
        due = time.monotonic()
        while not self.stop.is_set():
            due += STEP_PERIOD
            arrangement = self.follower.step(self.direction * FEED_STEP)
            if self.follower.done:
                self.direction = -self.direction
                self.trips += 1
            new_pitch, new_yaw, _ = clamp_to_cone(arrangement.pitch, arrangement.yaw,
                                                  self.config.joint_limit)
            new_feed = float(arrangement.base_displacement)
            position = np.empty(len(self.names))
            position[0::2], position[1::2] = new_pitch, new_yaw
            velocity = np.empty_like(position)
            velocity[0::2] = (new_pitch - pitch) / STEP_PERIOD
            velocity[1::2] = (new_yaw - yaw) / STEP_PERIOD
            feed_velocity = (new_feed - feed) / STEP_PERIOD
            absurd = self.random.random() < 0.02
            kind = None
            if absurd:
                kind = self.random.choice(['joint_limit', 'feed_travel', 'command_velocity'])
                if kind == 'joint_limit':
                    position = position * 0.0 + 0.45  # every joint bent ~39 deg
                elif kind == 'feed_travel':
                    new_feed = 5.0
                else:
                    feed_velocity = 1000.0
                self._expect_clamp(kind)
            self._publish(position, velocity, new_feed, feed_velocity)
            if not absurd:
                pitch, yaw, feed = new_pitch, new_yaw, new_feed
            self.commands += 1
            self.stop.wait(max(0.0, due - time.monotonic()))

    def _publish(self, position, velocity, feed, feed_velocity):
        stamp = self.ros.node.get_clock().now().to_msg()
        joints = JointState(name=list(self.names), position=[float(p) for p in position],
                            velocity=[float(v) for v in velocity])
        joints.header.stamp = stamp
        feed_msg = JointState(name=['feed'], position=[float(feed)],
                              velocity=[float(feed_velocity)])
        feed_msg.header.stamp = stamp
        self.joints.publish(joints)
        self.feed.publish(feed_msg)

    def _expect_clamp(self, kind):
        with self.lock:
            before = int(self.last_bridge_values.get(f'clamped_{kind}', '0'))
            self.expected_clamps.append((time.monotonic(), kind, before))

    def check_clamps(self, settle=1.5):
        """Check that a clamp expected `settle` s ago shows in the bridge's counter by now."""
        now = time.monotonic()
        with self.lock:
            values = self.last_bridge_values
            due = [e for e in self.expected_clamps if now - e[0] >= settle]
            self.expected_clamps = [e for e in self.expected_clamps if now - e[0] < settle]
            for when, kind, before in due:
                if int(values.get(f'clamped_{kind}', '0')) <= before:
                    self.unreported.append((round(when, 3), kind))

    # --- operator -------------------------------------------------------------------------
    def _window(self, node_id):
        with self.lock:
            self.windows.setdefault(node_id, []).append([time.monotonic(), None])
            self.pending_detection[node_id] = time.monotonic()

    def _close(self, node_id):
        with self.lock:
            self.windows[node_id][-1][1] = time.monotonic()
            self.pending_detection.pop(node_id, None)

    def _send(self, text):
        self.inject.publish(String(data=text))
        self.events.append((round(time.monotonic(), 3), text))

    def _enable(self, what):
        response = self.ros.call(SetBool, '/hardware_bridge/enable', SetBool.Request(data=True),
                                 timeout=10.0)
        if not response.success:
            self.enable_refusals.append((round(time.monotonic(), 3), what, response.message))
        return response.success

    def fault_loop(self):
        c = self.config
        drives = c.cable_node_ids + [c.feed_node_id]
        while not self.stop.wait(self.random.uniform(4.0, 12.0)):
            kind = self.random.choice(['stop_heartbeat', 'silence_encoder', 'inject_fault',
                                       'quick_stop', 'disable'])
            hold = self.random.uniform(0.3, 2.0)
            if kind == 'stop_heartbeat':
                node = self.random.choice(drives + c.encoder_node_ids)
                self._window(node)
                self._send(f'stop_heartbeat {node}')
                time.sleep(hold)
                self._send(f'restore {node}')
                time.sleep(0.5)
                self._enable(f'after restore {node}')
                self._close(node)
            elif kind == 'silence_encoder':
                node = self.random.choice(c.encoder_node_ids)
                self._window(node)
                self._send(f'silence_encoder {node}')
                time.sleep(hold)
                self._send(f'restore {node}')
                time.sleep(0.5)
                self._enable(f'after restore {node}')
                self._close(node)
            elif kind == 'inject_fault':
                node = self.random.choice(drives)
                self._window(node)
                self._send(f'inject_fault {node} 0x2310')
                time.sleep(hold)
                self._enable(f'fault reset of {node}')
                self._close(node)
            elif kind == 'quick_stop':
                self.events.append((round(time.monotonic(), 3), 'quick_stop'))
                self.ros.call(Trigger, '/hardware_bridge/quick_stop')
                time.sleep(hold)
                self._enable('after quick stop')
            else:
                self.events.append((round(time.monotonic(), 3), 'disable'))
                self.ros.call(SetBool, '/hardware_bridge/enable', SetBool.Request(data=False))
                time.sleep(hold)
                self._enable('after disable')


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--minutes', type=float, default=10.0)
    parser.add_argument('--seed', type=int, default=12)
    parser.add_argument('--output', default='soak_output')
    args = parser.parse_args(argv)
    bus = private_bus()
    config = mock_config(bus['udp_port'])
    ros = RosHarness('soak')
    recorder = BusRecorder(config)
    started = time.monotonic()
    with SimulatedRobot(bus) as simulated:
        robot, bridge = simulated.robot, simulated.bridge
        soak = Soak(ros, config, args.seed, recorder)
        wait_for(lambda: soak.last_bridge_values.get('motion_allowed') == 'true', 60.0,
                 what=f'the bridge enabled\n{bridge.output()}')
        ros.wait_for_subscribers(soak.inject)
        threads = [threading.Thread(target=soak.command_loop, daemon=True),
                   threading.Thread(target=soak.fault_loop, daemon=True)]
        for thread in threads:
            thread.start()
        end = started + 60.0 * args.minutes
        while time.monotonic() < end and robot.alive() and bridge.alive():
            time.sleep(1.0)
            soak.check_clamps()
            elapsed = time.monotonic() - started
            if int(elapsed) % 60 == 0:
                print(f'{elapsed / 60:.0f} min: {soak.commands} commands, {recorder.judged} '
                      f'target steps judged, {len(recorder.beyond)} beyond the limit, '
                      f'{len(soak.false_errors)} false errors', flush=True)
        soak.stop.set()
        for thread in threads:
            thread.join(timeout=15.0)
        time.sleep(2.0)
        soak.check_clamps(settle=0.0)
        alive = robot.alive() and bridge.alive()
        values = dict(soak.last_bridge_values)
        bridge_code = bridge.stop()
        output = bridge.output()
    recorder.close()
    ros.shutdown()
    duration = time.monotonic() - started
    limit = config.joint_limit
    summary = {
        'duration_min': round(duration / 60.0, 2),
        'commands': soak.commands,
        'path_trips': soak.trips,
        'faults_and_operator_events': len(soak.events),
        'event_kinds': {k: sum(1 for _, e in soak.events if e.split()[0] == k) for k in
                        ('stop_heartbeat', 'silence_encoder', 'inject_fault', 'quick_stop',
                         'disable')},
        'rpdo_frames': recorder.rpdos,
        'rpdo_frames_per_sync_recorded': round(recorder.rpdos / max(recorder.syncs, 1), 2),
        'syncs_recorded': recorder.syncs,
        'target_steps_judged': recorder.judged,
        'target_steps_beyond_limit': len(recorder.beyond),
        'beyond_limit_examples': recorder.beyond[:5],
        'steps_across_missed_frames': recorder.spanning,
        'steps_across_missed_frames_beyond': recorder.beyond_spanning,
        'steps_across_missed_frames_beyond_one_period_limit': recorder.spanning_beyond_one,
        'largest_cable_step_counts': int(recorder.max_step[:-1].max()),
        'cable_step_limit_counts': int(recorder.limit[0]),
        'largest_feed_step_counts': int(recorder.max_step[-1]),
        'feed_step_limit_counts': int(recorder.limit[-1]),
        'targets_beyond_travel': recorder.beyond_travel,
        'poses_checked': recorder.bending_checked,
        'largest_bending_deg': round(math.degrees(recorder.max_bending), 4),
        'joint_limit_deg': round(math.degrees(limit), 4),
        'commands_beyond_joint_limit': int(recorder.max_bending > limit + 1e-3),
        'unreported_clamps': len(soak.unreported),
        'unreported_examples': soak.unreported[:5],
        'false_stale_holds': len(soak.false_errors),
        'stale_reports_of_real_bus_silences': len(soak.bus_silences_reported),
        'bus_silences_seen_by_the_recorder': sum(len(v) for v in recorder.silences.values()),
        'longest_bus_silence_ms': round(1e3 * max(
            [end - start for v in recorder.silences.values() for start, end in v],
            default=0.0), 1),
        'sync_gaps_over_25ms': len(recorder.sync_gaps),
        'longest_sync_gap_ms': round(1e3 * max(recorder.sync_gaps, default=0.0), 1),
        'false_examples': soak.false_errors[:5],
        'enable_refused_after_cure': len(soak.enable_refusals),
        'enable_refusal_examples': soak.enable_refusals[:5],
        'detection_ms': ({'count': len(soak.detections),
                          'median': round(1e3 * float(np.median(soak.detections)), 1),
                          'max': round(1e3 * float(np.max(soak.detections)), 1)}
                         if soak.detections else {}),
        'bridge_diagnostics_per_s': round(soak.bridge_messages / duration, 2),
        'bridge_levels': soak.level_counts,
        'clamp_counters': {k: v for k, v in values.items() if k.startswith('clamped_')},
        'late_control_cycles': values.get('late_control_cycles'),
        'largest_receive_delay_ms': values.get('largest_receive_delay_ms'),
        'largest_heartbeat_gap_ms': values.get('largest_heartbeat_gap_ms'),
        'send_errors': values.get('send_errors'),
        'bridge_log_lines': output.count('\n'),
        'processes_alive': alive,
        'bridge_exit_code': bridge_code,
    }
    os.makedirs(args.output, exist_ok=True)
    with open(os.path.join(args.output, 'summary.json'), 'w') as stream:
        json.dump(summary, stream, indent=2)
    with open(os.path.join(args.output, 'bridge.log'), 'w') as stream:
        stream.write(output)
    print(json.dumps(summary, indent=2))
    failed = [key for key in ('target_steps_beyond_limit', 'steps_across_missed_frames_beyond',
                              'targets_beyond_travel', 'commands_beyond_joint_limit',
                              'unreported_clamps', 'false_stale_holds',
                              'enable_refused_after_cure') if summary[key]]
    if not alive or bridge_code != 0:
        failed.append('a process died or the bridge did not exit cleanly')
    print('SOAK ' + ('FAILED: ' + ', '.join(failed) if failed else 'PASSED'))
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
