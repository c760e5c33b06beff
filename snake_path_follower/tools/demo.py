"""
The main job: the real planner and hardware bridge (mock CAN) follow a path, with plots.

Starts `mock_robot` (the simulated drives and encoders) and `hardware_bridge` (config/robot.yaml
with the overlay config/mock.yaml: on a udp_multicast CAN bus to the simulated robot), `planner`
(config/robot.yaml; its journal in the output folder) and `path_publisher` as separate
processes from the installed executables with their installed YAML files, records every topic
of the run into a rosbag2 bag (MCAP) and every CAN frame the bridge sends and receives into a
candump log, shows progress, stops every process it started, then computes the summary and
the plots from the bag (demo_report) and writes them with summary.json. Exit status 0 only
when the verdict is OK (demo_verdict: done within the limits, tracking and encoder period
within their thresholds); otherwise it says what failed.

    demo [--scenario s_bend|conic_helix|sinusoid|second_helix] [--path-file FILE]
         [--speedup FACTOR] [--output DIR] [--bag DIR] [--can-trace FILE] [--timeout S]
    demo --from-bag BAG [--output DIR]     the summary and plots of a recorded run, again
"""

import argparse
import os
import shutil
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from snake_path_follower.core import PathError, TargetPath
from snake_path_follower.hardware.can_trace import check_trace_file
from snake_path_follower.path_files import load_points, PathFileError, scenario_names
from snake_path_follower.path_files import scenario_points
from snake_path_follower.robot_description import from_params_files, params_file_values
from snake_path_follower.tools import demo_report
from snake_path_follower.tools.node_processes import installed_config, NodeProcess, SimulatedRobot
from snake_path_follower.tools.recording import BagWriter
from snake_path_follower.tools.topic_recorder import DEPTH, TopicRecorder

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
    parser.add_argument('--bag', help='rosbag2 folder to record into (default OUTPUT/bag; '
                        'must not exist unless it is the default)')
    parser.add_argument('--can-trace', help='CAN trace of the run, every frame (.log candump, '
                        '.asc, .blf; default OUTPUT/can_trace.log, next to the bag)')
    parser.add_argument('--from-bag', metavar='BAG',
                        help='run nothing: compute the summary and plots of a recorded bag')
    parser.add_argument('--timeout', type=float, default=None,
                        help='give up after this many seconds (default: generous for the path)')
    parser.add_argument('--quiet', action='store_true', help='no progress line')
    args = parser.parse_args(argv)
    if args.from_bag and not os.path.isfile(os.path.join(args.from_bag, 'metadata.yaml')):
        parser.error(f'--from-bag {args.from_bag}: not a rosbag2 folder (no metadata.yaml)')
    if args.bag and os.path.exists(args.bag):
        parser.error(f'--bag {args.bag} exists already; give a new folder')
    if not 0.1 <= args.speedup <= 50.0:
        parser.error('--speedup must be between 0.1 and 50')
    return args


# Subscribed before the nodes start, so that their first messages are in the bag; every
# other topic of the run (path, markers, rosout, ...) is recorded from its discovery on.
EARLY_TOPICS = [(name, msgtype, QoSProfile(depth=DEPTH)) for name, msgtype in (
    ('/joint_commands', 'sensor_msgs/msg/JointState'),
    ('/feed_command', 'sensor_msgs/msg/JointState'),
    ('/joint_states', 'sensor_msgs/msg/JointState'),
    ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray'))]


class ProgressWatch:
    """Follows the run live (planner state and progress, bridge ready); the bag has the rest."""

    def __init__(self, node):
        self.planner_state = 'starting'
        self.planner_values = {}
        self.bridge_values = {}
        self.commands = 0
        self.measured = 0
        self._lock = threading.Lock()
        node.create_subscription(JointState, 'joint_commands', self._on_command, 100)
        node.create_subscription(JointState, 'joint_states', self._on_measured, 100)
        node.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics, 100)

    def _on_command(self, msg):
        with self._lock:
            self.commands += 1

    def _on_measured(self, msg):
        with self._lock:
            self.measured += 1

    def _on_diagnostics(self, msg):
        with self._lock:
            for status in msg.status:
                values = {item.key: item.value for item in status.values}
                if status.name.startswith('planner'):
                    self.planner_values = values
                    self.planner_state = values.get(
                        'state', status.message.split(':')[0].strip())
                elif status.name == 'hardware_bridge: bridge':
                    self.bridge_values = values

    def ready(self, node):
        """Tell whether both nodes are up: planner idle and heard, bridge enabled and measuring."""
        with self._lock:
            planner_idle = self.planner_state == 'idle'
            bridge_moving = self.bridge_values.get('motion_allowed') == 'true'
            measuring = self.measured > 0
        return (planner_idle and bridge_moving and measuring
                and node.count_publishers('joint_commands') > 0
                and node.count_publishers('feed_command') > 0)

    def snapshot(self):
        with self._lock:
            return self.planner_state, dict(self.planner_values), self.commands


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


def robot_files():
    """Return the installed robot YAML, and the mock overlay the simulation gets on top."""
    return [installed_config('robot.yaml')], [installed_config('mock.yaml')]


def planner_geometry():
    """
    Link lengths and the joint limit from the installed robot.yaml (what every node uses).

    The report judges every joint against one limit: the smallest of the per-joint limits, so
    that a joint past its own limit is never missed (a robot with different limits may see
    a joint reported past a limit that is not its own).
    """
    robot, _ = robot_files()
    description = from_params_files(robot, 'planner')
    return list(description.link_lengths), float(min(description.joint_limits))


def sped_up_robot(speedup):
    """
    Parameters for a simulated robot (and its bridge) that run `speedup` times faster.

    Speeding the planner up alone would ask the simulated drives for more than their speed
    limits allow, and the demo would show the clamping instead of the path following. The
    simulated robot's time runs faster too: speed limits up, drive lag down, by the same factor.
    The speed limits are part of the robot description: every process gets them (the planner
    compares the bridge's description with its own). Returns (robot description, bridge and
    simulation) overrides.
    """
    if speedup == 1.0:
        return {}, {}
    robot, mock = robot_files()
    bridge = params_file_values(robot + mock, 'hardware_bridge')
    simulation = params_file_values(robot + mock, 'mock_robot')
    return {
        'robot.max_cable_speed': bridge['robot.max_cable_speed'] * speedup,
        'robot.max_feed_speed': bridge['robot.max_feed_speed'] * speedup,
    }, {
        'mock_lag': simulation['mock_lag'] / speedup,
        'step_period': bridge['step_period'] / speedup,
    }


def bridge_setting(name):
    """Return a parameter the demo's bridge gets from the installed robot.yaml + mock.yaml."""
    robot, mock = robot_files()
    return params_file_values(robot + mock, 'hardware_bridge')[name]


def bag_folder(args):
    """Where the bag goes: --bag (new), or OUTPUT/bag, replacing the previous demo's bag."""
    if args.bag:
        return args.bag
    default = os.path.join(args.output, 'bag')
    if os.path.isfile(os.path.join(default, 'metadata.yaml')):
        shutil.rmtree(default)
    elif os.path.exists(default):
        raise FileExistsError(f'{default} exists and is not a bag; move it or give --bag')
    return default


def simulated_robot(robot_overrides, bridge_overrides, can_trace):
    """Start the simulated robot and the bridge, two processes on a CAN bus of their own."""
    return SimulatedRobot({**robot_overrides, **bridge_overrides},
                          {'can_trace_file': os.path.abspath(can_trace)}).processes


def run(args):
    if args.from_bag:
        return show_report(args.from_bag, args.output)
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
    try:
        bag = bag_folder(args)
    except FileExistsError as error:
        print(f'demo: {error}', file=sys.stderr)
        return 2

    can_trace = args.can_trace or os.path.join(args.output, 'can_trace.log')
    try:
        check_trace_file(can_trace)
    except ValueError as error:
        print(f'demo: {error}', file=sys.stderr)
        return 2

    rclpy.init()
    node = rclpy.create_node('demo_recorder')
    writer = BagWriter(bag)
    writer.set_run_info(
        path=label, scenario='' if args.path_file else args.scenario,
        step_period_s=step_period, speedup=args.speedup,
        link_lengths=link_lengths, joint_limit=joint_limit,
        joint_states_period=float(bridge_setting('joint_states_period')),
        can_trace=os.path.abspath(can_trace))
    recorder = TopicRecorder(node, writer, EARLY_TOPICS)
    watch = ProgressWatch(node)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    processes = []
    reached_done = came_up = False
    robot_overrides, bridge_overrides = sped_up_robot(args.speedup)
    # The journal of this run beside its output, not under ROS home: the next demo starts
    # a fresh simulated robot at home, which the last run's journal would not match.
    journal = os.path.join(os.path.abspath(args.output), 'planner_journal.json')
    if os.path.exists(journal):
        os.unlink(journal)
    try:
        processes += simulated_robot(robot_overrides, bridge_overrides, can_trace)
        robot, _ = robot_files()
        processes.append(NodeProcess('planner', robot, {
            **robot_overrides, 'step_period': step_period, 'journal_path': journal}))
        # The path goes out only once both nodes are up and this recorder hears them, so
        # that the first step is recorded and the bridge executes it.
        came_up = wait_until_ready(watch, node, processes, timeout=60.0)
        if came_up:
            processes.append(NodeProcess(
                'path_publisher', [installed_config('path_publisher.yaml')],
                publisher_parameters))
            print(f'demo: following {label} ({path_length:.3f} m), one step every '
                  f'{step_period * 1e3:.0f} ms, simulated robot in its own process')
            reached_done = wait_until_finished(watch, processes, timeout, args.quiet)
            time.sleep(0.3)  # the last joint_states and diagnostics into the bag
    except KeyboardInterrupt:
        print('\ndemo: interrupted')
    finally:
        codes = {process.name: process.stop() for process in processes}
        executor.shutdown(timeout_sec=2.0)
        recorder.close()
        node.destroy_node()
        rclpy.try_shutdown()
    for process in processes:
        if codes.get(process.name) not in (0, None) or not reached_done:
            tail = '\n    '.join(process.output().strip().splitlines()[-8:])
            print(f'--- {process.name} (exit {codes.get(process.name)}):\n    {tail}')
        process.close()
    if not came_up:
        return 1
    return show_report(bag, args.output)


def show_report(bag, output):
    """Compute, print and write the summary and plots of a bag; exit status 0 only if OK."""
    try:
        summary = demo_report.report(bag, output)
    except (OSError, ValueError) as error:
        print(f'demo: cannot read the bag: {error}', file=sys.stderr)
        return 2
    print('\n'.join(demo_report.summary_lines(summary)))
    return 0 if summary['ok'] else 1


def wait_until_ready(watch, node, processes, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if watch.ready(node):
            return True
        if not all(process.alive() for process in processes):
            break
        time.sleep(0.05)
    print('demo: the planner and the bridge did not come up:', file=sys.stderr)
    for process in processes:
        tail = '\n    '.join(process.output().strip().splitlines()[-8:])
        print(f'--- {process.name}:\n    {tail}', file=sys.stderr)
    return False


def wait_until_finished(watch, processes, timeout, quiet):
    """Show progress until the planner is done; False on error, a dead process or timeout."""
    deadline = time.monotonic() + timeout
    on_terminal = sys.stdout.isatty()
    shown = None
    while time.monotonic() < deadline:
        state, values, steps = watch.snapshot()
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


def main(argv=None):
    return run(parse_args(sys.argv[1:] if argv is None else argv))


if __name__ == '__main__':
    raise SystemExit(main())
