"""
The main job: the real planner and hardware bridge (mock CAN) follow a path, with plots.

Starts `mock_robot` (the simulated drives and encoders), `hardware_bridge` (config/mock.yaml:
on a udp_multicast CAN bus to the simulated robot), `planner` and `path_publisher` as separate
processes from the installed executables with their installed YAML files, records what comes
back over the topics, shows progress, stops every process it started, prints a summary and
writes plots and summary.json. Exit status 0 only when the planner reached done within limits.

    demo [--scenario s_bend|conic_helix|sinusoid|second_helix] [--path-file FILE]
         [--speedup FACTOR] [--output DIR] [--timeout S]
"""

import argparse
import json
import os
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from snake_path_follower import demo_report
from snake_path_follower.core import PathError, TargetPath
from snake_path_follower.node_processes import installed_config, NodeProcess, private_bus
from snake_path_follower.path_files import load_points, PathFileError, scenario_names
from snake_path_follower.path_files import scenario_points
import yaml

PAPER_STEP_PERIOD = 0.2  # s, one step every 0.2 s as in the paper's experiments
FINAL_STATES = ('done', 'error')


def parse_args(argv):
    parser = argparse.ArgumentParser(
        prog='demo', description=__doc__.split('\n\n')[1],
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--scenario', default='s_bend',
                        help=f'built-in path: {", ".join(scenario_names())} (default s_bend)')
    parser.add_argument('--path-file', help='CSV or YAML file of points in metres instead')
    parser.add_argument('--speedup', type=float, default=1.0,
                        help='run the motion this many times faster than real time')
    parser.add_argument('--output', default='demo_output', help='folder for plots and summary')
    parser.add_argument('--timeout', type=float, default=None,
                        help='give up after this many seconds (default: generous for the path)')
    parser.add_argument('--quiet', action='store_true', help='no progress line')
    args = parser.parse_args(argv)
    if not 0.1 <= args.speedup <= 50.0:
        parser.error('--speedup must be between 0.1 and 50')
    return args


class DemoRecorder:
    """Subscribes to what the nodes publish and keeps it as time series."""

    def __init__(self, node, start_time):
        self.start = start_time
        self.commands = demo_report.Series()
        self.feed = demo_report.Series()
        self.measured = demo_report.Series()
        self.compute_ms = []
        self.planner_state = 'starting'
        self.planner_values = {}
        self.bridge_values = {}
        self._lock = threading.Lock()
        node.create_subscription(JointState, 'joint_commands', self._on_command, 100)
        node.create_subscription(JointState, 'feed_command', self._on_feed, 100)
        node.create_subscription(JointState, 'joint_states', self._on_measured, 100)
        node.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics, 100)

    def _time(self, msg):
        return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 - self.start

    def _on_command(self, msg):
        with self._lock:
            self.commands.append(self._time(msg), msg.name, msg.position, msg.velocity)

    def _on_feed(self, msg):
        with self._lock:
            self.feed.append(self._time(msg), msg.name, msg.position, msg.velocity)

    def _on_measured(self, msg):
        with self._lock:
            self.measured.append(self._time(msg), msg.name, msg.position, msg.velocity)

    def _on_diagnostics(self, msg):
        with self._lock:
            for status in msg.status:
                if status.name.startswith('planner'):
                    self._on_planner_status(status)
                elif status.name == 'hardware_bridge: bridge':
                    self.bridge_values = {item.key: item.value for item in status.values}

    def _on_planner_status(self, status):
        values = {item.key: item.value for item in status.values}
        self.planner_values = values
        self.planner_state = values.get('state', status.message.split(':')[0].strip())
        compute = values.get('compute_time_ms')
        if compute not in (None, '') and self.planner_state in ('following', 'retracting'):
            try:
                self.compute_ms.append(float(compute))
            except ValueError:
                pass

    def ready(self, node):
        """Tell whether both nodes are up: planner idle and heard, bridge enabled and measuring."""
        with self._lock:
            planner_idle = self.planner_state == 'idle'
            bridge_moving = self.bridge_values.get('motion_allowed') == 'true'
            measuring = bool(self.measured.times)
        return (planner_idle and bridge_moving and measuring
                and node.count_publishers('joint_commands') > 0
                and node.count_publishers('feed_command') > 0)

    def snapshot(self):
        with self._lock:
            return self.planner_state, dict(self.planner_values), len(self.commands.times)


def resolve_path(args):
    """Return (points, label, path_publisher parameters) or raise PathFileError."""
    if args.path_file:
        points = load_points(args.path_file)
        label, parameters = os.path.basename(args.path_file), {
            'path_file': os.path.abspath(args.path_file)}
    else:
        points = scenario_points(args.scenario)
        label, parameters = args.scenario, {'scenario': args.scenario, 'path_file': ''}
    try:
        TargetPath(points)
    except PathError as error:
        raise PathFileError(f'{label}: {error}') from None
    return points, label, parameters


def planner_geometry():
    """Link lengths and joint limit from the installed planner.yaml (what the planner uses)."""
    with open(installed_config('planner.yaml')) as stream:
        parameters = yaml.safe_load(stream)['planner']['ros__parameters']
    lengths = parameters['link_lengths']
    return [float(length) for length in lengths], float(parameters['joint_limit'])


def sped_up_robot(speedup):
    """
    Parameters for a simulated robot (and its bridge) that run `speedup` times faster.

    Speeding the planner up alone would ask the simulated drives for more than their speed
    limits allow, and the demo would show the clamping instead of the path following. The
    simulated robot's time runs faster too: speed limits up, drive lag down, by the same factor.
    Both processes get the same values, so bridge and simulation agree on the limits.
    """
    if speedup == 1.0:
        return {}
    with open(installed_config('hardware_bridge.yaml')) as stream:
        robot = yaml.safe_load(stream)['hardware_bridge']['ros__parameters']
    with open(installed_config('mock.yaml')) as stream:
        mock = yaml.safe_load(stream)['mock_robot']['ros__parameters']
    return {
        'max_cable_speed': robot['max_cable_speed'] * speedup,
        'max_feed_speed': robot['max_feed_speed'] * speedup,
        'mock_lag': mock['mock_lag'] / speedup,
        'step_period': robot['step_period'] / speedup,
    }


def simulated_robot(speedup):
    """Start the simulated robot and the bridge, two processes on a CAN bus of their own."""
    parameters = {**sped_up_robot(speedup), **private_bus()}
    robot = NodeProcess('mock_robot', [installed_config('mock.yaml')], parameters)
    try:
        robot.wait_for_output('simulating', 60.0)
    except RuntimeError:
        robot.close()
        raise
    bridge = NodeProcess('hardware_bridge', [installed_config('hardware_bridge.yaml'),
                                             installed_config('mock.yaml')], parameters)
    return [robot, bridge]


def run(args):
    try:
        points, label, publisher_parameters = resolve_path(args)
    except PathFileError as error:
        print(f'demo: {error}', file=sys.stderr)
        return 2
    link_lengths, joint_limit = planner_geometry()
    step_period = PAPER_STEP_PERIOD / args.speedup
    path_length = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
    expected = min(path_length, sum(link_lengths)) / 0.005 * step_period
    timeout = args.timeout or 60.0 + 3.0 * expected
    os.makedirs(args.output, exist_ok=True)

    rclpy.init()
    node = rclpy.create_node('demo_recorder')
    start = time.time()
    recorder = DemoRecorder(node, start)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    processes = []
    reached_done = came_up = False
    motion_start = start
    try:
        processes += simulated_robot(args.speedup)
        processes.append(NodeProcess('planner', [installed_config('planner.yaml')],
                                     {'step_period': step_period}))
        # The path goes out only once both nodes are up and this recorder hears them, so
        # that the first step is recorded and the bridge executes it.
        came_up = wait_until_ready(recorder, node, processes, timeout=60.0)
        if came_up:
            motion_start = time.time()
            processes.append(NodeProcess(
                'path_publisher', [installed_config('path_publisher.yaml')],
                publisher_parameters))
            print(f'demo: following {label} ({path_length:.3f} m), one step every '
                  f'{step_period * 1e3:.0f} ms, simulated robot in its own process')
            reached_done = wait_until_finished(recorder, processes, timeout, args.quiet)
    except KeyboardInterrupt:
        print('\ndemo: interrupted')
    finally:
        codes = {process.name: process.stop() for process in processes}
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        rclpy.try_shutdown()
    wall_time = time.time() - motion_start
    for process in processes:
        if codes.get(process.name) not in (0, None) or not reached_done:
            tail = '\n    '.join(process.output().strip().splitlines()[-8:])
            print(f'--- {process.name} (exit {codes.get(process.name)}):\n    {tail}')
        process.close()
    if not came_up:
        return 1
    return report(args, recorder, points, link_lengths, joint_limit, reached_done, wall_time,
                  label, step_period)


def wait_until_ready(recorder, node, processes, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if recorder.ready(node):
            return True
        if not all(process.alive() for process in processes):
            break
        time.sleep(0.05)
    print('demo: the planner and the bridge did not come up:', file=sys.stderr)
    for process in processes:
        tail = '\n    '.join(process.output().strip().splitlines()[-8:])
        print(f'--- {process.name}:\n    {tail}', file=sys.stderr)
    return False


def wait_until_finished(recorder, processes, timeout, quiet):
    """Show progress until the planner is done; False on error, a dead process or timeout."""
    deadline = time.monotonic() + timeout
    on_terminal = sys.stdout.isatty()
    shown = None
    while time.monotonic() < deadline:
        state, values, steps = recorder.snapshot()
        line = f'  {state:<11} step {steps:4d}  progress {_percent(values.get("progress"))}'
        if not quiet and on_terminal:
            print('\r' + line, end='', flush=True)
        elif not quiet and (state, steps // 50) != shown:  # a log: one line now and then
            shown = (state, steps // 50)
            print(line, flush=True)
        if state in FINAL_STATES:
            if not quiet and on_terminal:
                print()
            if state == 'error':
                print(f'demo: planner reports error: {values}')
            return state == 'done'
        dead = [process.name for process in processes if not process.alive()]
        if dead and dead != ['path_publisher']:
            print(f'\ndemo: {", ".join(dead)} exited early')
            return False
        time.sleep(0.1)
    print(f'\ndemo: timed out after {timeout:.0f} s')
    return False


def _percent(progress):
    try:
        return f'{100.0 * float(progress):5.1f} %'
    except (TypeError, ValueError):
        return '    - '


def report(args, recorder, points, link_lengths, joint_limit, reached_done, wall_time, label,
           step_period):
    if not recorder.commands.times:
        print('demo: no joint commands were received')
        return 1
    summary = demo_report.summarise(
        recorder.commands, recorder.feed, recorder.measured, recorder.compute_ms, points,
        link_lengths, joint_limit, reached_done, wall_time)
    summary.update({'path': label, 'step_period_s': step_period, 'speedup': args.speedup})
    # The planner's own totals cover every step; the sampled values only some of them.
    for key, name in (('planner_compute_ms_mean', 'mean_compute_time_ms'),
                      ('planner_compute_ms_max', 'max_compute_time_ms'),
                      ('first_command_latency_ms', 'first_command_latency_ms')):
        try:
            summary[key] = round(float(recorder.planner_values[name]), 4)
        except (KeyError, ValueError):
            pass
    c_time, c_pos, _ = recorder.commands.arrays()
    f_time, f_pos, _ = recorder.feed.arrays()
    steps = min(len(c_time), len(f_time))
    pitch, yaw = demo_report.split_joint_angles(recorder.commands.names, c_pos[:steps])
    bodies = demo_report.body_points(f_pos[:steps, 0], pitch, yaw, link_lengths)
    measured_bodies = measured_body_samples(recorder, link_lengths)
    envelope = os.path.join(args.output, 'envelope.png')
    joints = os.path.join(args.output, 'joints.png')
    demo_report.plot_envelope(envelope, points, bodies, measured_bodies,
                              title=f'{label}: body at every step over the desired path')
    demo_report.plot_joints(joints, recorder.commands, recorder.measured,
                            title=f'{label}: joints, commanded (solid) and measured (dashed)')
    summary['plots'] = [envelope, joints]
    save_recording(os.path.join(args.output, 'recording.npz'), recorder)
    with open(os.path.join(args.output, 'summary.json'), 'w') as stream:
        json.dump(summary, stream, indent=2)
    print_summary(summary)
    return 0 if summary['ok'] else 1


def save_recording(filename, recorder):
    """Keep the raw time series (s, rad, m) for a closer look, e.g. with numpy.load."""
    arrays = {}
    for prefix, series in (('command', recorder.commands), ('feed', recorder.feed),
                           ('measured', recorder.measured)):
        times, positions, velocities = series.arrays()
        arrays.update({f'{prefix}_time': times, f'{prefix}_position': positions,
                       f'{prefix}_velocity': velocities,
                       f'{prefix}_names': np.array(series.names)})
    np.savez_compressed(filename, **arrays)


def measured_body_samples(recorder, link_lengths, count=12):
    """Return a few measured body poses (encoders + feed) for the envelope plot."""
    m_time, m_pos, _ = recorder.measured.arrays()
    names = recorder.measured.names
    if not len(m_time) or 'feed' not in names:
        return []
    pitch, yaw = demo_report.split_joint_angles(names, m_pos)
    feed = m_pos[:, names.index('feed')]
    picks = np.linspace(0, len(m_time) - 1, count).astype(int)
    return demo_report.body_points(feed[picks], pitch[picks], yaw[picks], link_lengths)


def print_summary(summary):
    rows = [
        ('reached done', summary['reached_done']),
        ('steps', summary['steps']),
        ('wall time', f"{summary['wall_time_s']:.1f} s"),
        ('max commanded bending', f"{summary['max_commanded_bending_deg']:.3f} deg "
                                  f"(limit {summary['joint_limit_deg']:.2f})"),
        ('max measured bending', _optional(summary.get('max_measured_bending_deg'), 'deg')),
        ('tip deviation (commanded)', f"{summary['tip_deviation_mm']:.4f} mm"),
        ('body deviation (commanded)', f"{summary['body_deviation_mm']:.2f} mm"),
        ('planner compute per step', _optional(summary['planner_compute_ms_mean'], 'ms mean') +
         ', ' + _optional(summary['planner_compute_ms_max'], 'ms max')),
        ('path to first command', _optional(summary.get('first_command_latency_ms'),
                                            'ms (inside the planner)')),
        ('encoder period', _optional(summary.get('encoder_period_ms_mean'), 'ms mean') + ', ' +
         _optional(summary.get('encoder_period_jitter_ms_p99'), 'ms p99 jitter')),
        ('tracking (measured vs commanded)',
         _optional(summary.get('tracking_error_deg_rms'), 'deg RMS') + ', ' +
         _optional(summary.get('tracking_error_deg_max'), 'deg max') + ', lag ' +
         _optional(summary.get('tracking_lag_ms'), 'ms')),
        ('plots', ', '.join(summary['plots'])),
        ('result', 'OK' if summary['ok'] else 'FAILED'),
    ]
    width = max(len(name) for name, _ in rows)
    print('\n'.join(f'  {name:<{width}}  {value}' for name, value in rows))


def _optional(value, unit):
    return 'n/a' if value is None else f'{value} {unit}'


def main(argv=None):
    return run(parse_args(sys.argv[1:] if argv is None else argv))


if __name__ == '__main__':
    raise SystemExit(main())
