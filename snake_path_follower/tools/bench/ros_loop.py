"""
The ROS loop, measured on the real nodes in mock mode.

    path_latency      a Path published (latched, as path_publisher does) -> the planner's first
                      joint_commands for it, wall clock in this process (one host, one clock);
                      repeated with fresh planners, the bridge left running
    planner_compute   the planner's own time per step, from its diagnostics
                      (compute_time_ms / max_compute_time_ms)
    joint_states      period of the bridge's joint_states (arrival times here) over
                      `duration_s`: mean, p99, and p99 of |period - nominal|
    cpu               share of one core used by the bridge and by the simulated robot (each a
                      process of its own, /proc times), idle (enabled, no path) and while
                      following the S-bend, with the machine's calibration beside them
    can               frames per control cycle and bus load at 1 Mbit/s: the bridge's own
                      DriveMaster and MockRobot (the classes the nodes run) on a virtual bus of
                      this process, every frame counted by a listener on that bus
    peak_rss_mb       VmHWM of the planner, bridge and simulated robot processes (/proc)

The nodes are started as `ros2 run` would (installed executables): `mock_robot` and
`hardware_bridge` on a udp_multicast CAN bus of their own (config/mock.yaml, a free port), as
in `make demo`.
"""

import gc
import math
import os
import tempfile
import threading
import time

import numpy as np

PACKAGE = 'snake_path_follower'
# This file is snake_path_follower/tools/bench/ros_loop.py: the checkout is 3 folders up.
REPO_ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), *[os.pardir] * 3))
JOINT_STATES_NOMINAL_S = 0.05
BITRATE = 1_000_000
SYNC_COB_ID = 0x80


def empty_result(reason):
    """Return the ros_loop section with every field present and nothing measured."""
    return {
        'skipped': reason,
        'path_latency': {'median_ms': None, 'max_ms': None, 'trials': 0, 'samples_ms': [],
                         'planner_internal_ms': []},
        'planner_compute': {'median_ms': None, 'p95_ms': None, 'max_ms': None,
                            'source': None},
        'joint_states': {'mean_ms': None, 'p99_ms': None, 'p99_jitter_ms': None,
                         'max_jitter_ms': None, 'duration_s': None, 'samples': 0},
        'can': {'frames_per_cycle': None, 'bus_load_percent': None,
                'bus_load_percent_worst_stuffing': None, 'cycles': 0, 'source': None},
        'cpu': {'bridge_idle_percent': None, 'bridge_following_percent': None,
                'bare_transport_percent': None,
                'mock_robot_idle_percent': None, 'mock_robot_following_percent': None,
                'calibration_s': None, 'source': None},
        'peak_rss_mb': {'planner': None, 'hardware_bridge': None, 'mock_robot': None},
    }


def measure(duration_s=60.0, latency_trials=10):
    """Run the nodes and measure; on any failure the result says why (skipped)."""
    result = empty_result(None)
    try:
        result['can'] = measure_can(min(10.0, max(2.0, duration_s / 6.0)))
    except Exception as error:  # noqa: B902 - a benchmark reports what failed, then goes on
        result['can']['source'] = f'failed: {type(error).__name__}: {error}'
    try:
        result.update(_measure_nodes(duration_s, latency_trials))
    except Exception as error:  # noqa: B902
        result['skipped'] = f'nodes: {type(error).__name__}: {error}'
    return result


# ------------------------------------------------------------------------------ CAN bus

def frame_bits(dlc, worst_case_stuffing=False):
    """Bits of a CAN 2.0A data frame with `dlc` bytes, interframe space included."""
    bits = 47 + 8 * dlc
    if worst_case_stuffing:
        # Stuff bits: one per 4 after the first, over SOF..CRC (34 + 8 dlc bits).
        bits += (34 + 8 * dlc - 1) // 4
    return bits


def measure_can(duration_s):
    """Count every frame of the bridge's master and mock robot on a private virtual bus."""
    import can
    from snake_path_follower.hardware.bus_config import BusConfig, DEFAULTS
    from snake_path_follower.hardware.drive_master import DriveMaster
    from snake_path_follower.hardware.mock_robot import MockRobot
    from snake_path_follower.hardware.setpoints import SetpointGenerator
    from snake_path_follower.robot_description import from_params_files, params_file_values

    params = params_file_values([config_path('robot.yaml')], 'hardware_bridge')
    values = {key: value for key, value in params.items() if key in DEFAULTS}
    values.update(interface='virtual', channel=f'bench_can_{os.getpid()}')
    config = BusConfig.from_description(
        from_params_files([config_path('robot.yaml')], 'hardware_bridge'), values)
    listener = can.Bus(interface='virtual', channel=values['channel'],
                       receive_own_messages=False)
    mock = MockRobot(config).start()
    master = DriveMaster(config, SetpointGenerator(config))
    frames = []
    try:
        master.start()
        # Let the drives reach operation enabled, then drain what was sent meanwhile.
        time.sleep(1.0)
        while listener.recv(timeout=0.0) is not None:
            pass
        started = time.monotonic()
        while time.monotonic() - started < duration_s:
            message = listener.recv(timeout=0.1)
            if message is not None:
                frames.append((message.arbitration_id, message.dlc))
        elapsed = time.monotonic() - started
    finally:
        master.stop()
        mock.stop()
        listener.shutdown()
    syncs = sum(1 for cob_id, _ in frames if cob_id == SYNC_COB_ID)
    nominal = sum(frame_bits(dlc) for _, dlc in frames)
    worst = sum(frame_bits(dlc, True) for _, dlc in frames)
    return {
        'frames_per_cycle': len(frames) / syncs if syncs else None,
        'bus_load_percent': 100.0 * nominal / elapsed / BITRATE,
        'bus_load_percent_worst_stuffing': 100.0 * worst / elapsed / BITRATE,
        'cycles': syncs,
        'frames': len(frames),
        'control_period_s': config.control_period,
        'measured_s': elapsed,
        'source': 'DriveMaster + MockRobot of the bridge, in-process virtual bus listener',
    }


def config_path(name):
    """Return a config file of this checkout, else the installed one."""
    local = os.path.join(REPO_ROOT, 'config', name)
    if os.path.isfile(local):
        return local
    from snake_path_follower.tools.node_processes import installed_config
    return installed_config(name)


# ------------------------------------------------------------------------------ the nodes

def _ros_environment():
    """Return the environment for ROS: a domain of its own (as the tests), localhost only."""
    env = dict(os.environ)
    if 'SPF_KEEP_ROS_DOMAIN' not in env:
        env['ROS_DOMAIN_ID'] = str(101 + os.getpid() % 100)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def _wait(predicate, timeout, what):
    """Poll predicate until true; RuntimeError naming `what` after `timeout` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.005)
    raise RuntimeError(f'timed out after {timeout:g} s waiting for {what}')


def _back_to_idle(node, reset, retract, timeout):
    """Retract the planner's body if it is out, then reset it to idle (RuntimeError if not)."""
    from std_srvs.srv import Trigger

    deadline = time.monotonic() + timeout
    retracting = False
    while time.monotonic() < deadline:
        call = reset.call_async(Trigger.Request())
        _wait(call.done, 10.0, 'the planner reset')
        if call.result().success:
            return
        if not retracting:
            call = retract.call_async(Trigger.Request())
            _wait(call.done, 10.0, 'the planner retract')
            retracting = True
        time.sleep(0.1)
    raise RuntimeError(f'the planner did not come back to idle in {timeout:g} s')


def _measure_nodes(duration_s, latency_trials):
    """Start bridge (mock) and planner, send Paths, record topics; return the figures."""
    env = _ros_environment()
    os.environ['ROS_DOMAIN_ID'] = env['ROS_DOMAIN_ID']
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Path
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger
    from snake_path_follower.core import scenarios
    from snake_path_follower.tools.node_processes import installed_config, NodeProcess, private_bus
    from snake_path_follower.nodes.conversions import stamp_seconds
    from snake_path_follower.nodes.path_publisher import path_message
    from snake_path_follower.nodes.qos import LATCHED_PATH

    # This process has just run the core and SQP benchmarks: collect their garbage and freeze
    # the rest, or a full collection (tens of ms) would show up as the nodes' jitter.
    gc.collect()
    gc.freeze()
    processes = {}
    context = rclpy.Context()
    rclpy.init(context=context)
    # One thread, as the nodes themselves spin (nodes/spin.py): rclpy's multi-threaded
    # executor busy-loops while a callback runs and another is ready, which would show up as
    # the jitter and latency this process measures.
    executor = SingleThreadedExecutor(context=context)
    node = rclpy.create_node('bench_ros_loop', context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    lock = threading.Lock()
    commands = []          # arrival times of joint_commands
    states = []            # (arrival, header stamp, DDS reception s) of joint_states
    compute_ms = []        # planner diagnostics compute_time_ms while following
    own_latency = []       # (arrival, planner's own first_command_latency_ms)

    def on_command(_msg):
        now = time.perf_counter()
        with lock:
            commands.append(now)

    def on_state(msg, info):
        # Two arrival times: when this process's Python executor ran the callback (its own
        # scheduling on a 2-core machine shared with three busy nodes is in it), and when the
        # subscriber's middleware received the sample (Fast DDS's reception timestamp, taken
        # in its C++ receive thread): the timing any subscriber of the bridge is offered.
        now = time.perf_counter()
        received = info.get('received_timestamp', 0) * 1e-9
        with lock:
            states.append((now, stamp_seconds(msg.header.stamp), received))

    def on_diagnostics(msg):
        for status in msg.status:
            if not status.name.endswith(': planner'):
                continue
            values = {kv.key: kv.value for kv in status.values}
            try:
                reported = float(values.get('first_command_latency_ms', 'nan'))
            except ValueError:
                reported = math.nan
            if math.isfinite(reported):
                with lock:
                    own_latency.append((time.perf_counter(), reported))
            if status.message == 'following' and 'compute_time_ms' in values:
                try:
                    with lock:
                        compute_ms.append(float(values['compute_time_ms']))
                except ValueError:
                    pass

    node.create_subscription(JointState, 'joint_commands', on_command, 50)
    node.create_subscription(JointState, 'joint_states', on_state, 50)
    node.create_subscription(DiagnosticArray, 'diagnostics', on_diagnostics, 50)
    path_publisher = node.create_publisher(Path, 'path', LATCHED_PATH)
    reset = node.create_client(Trigger, '/planner/reset')
    retract = node.create_client(Trigger, '/planner/retract')
    spinner.start()
    points = np.asarray(scenarios.s_bend().resample(0.005).points)
    try:
        robot = installed_config('robot.yaml')
        files = [robot, installed_config('mock.yaml')]
        bus = private_bus()
        processes['mock_robot'] = NodeProcess('mock_robot', files, bus, env=env)
        processes['mock_robot'].wait_for_output('simulating', 60.0)
        transport = _bare_transport_percent(bus['udp_port'], min(10.0, duration_s), env)
        processes['hardware_bridge'] = NodeProcess('hardware_bridge', files, bus, env=env)
        # The journal of this run in a folder of its own (not the user's ROS home).
        processes['planner'] = NodeProcess(
            'planner', [robot], {'journal_path': os.path.join(
                tempfile.mkdtemp(prefix='bench_journal_'), 'planner_journal.json')}, env=env)
        for process in processes.values():
            time.sleep(0.05)
            if not process.alive():
                raise RuntimeError(f'{process.name} exited: {process.output()[-2000:]}')
        _wait(lambda: len(states) >= 5, 30.0, 'joint_states from the bridge')
        _wait(lambda: reset.service_is_ready()
              and path_publisher.get_subscription_count() > 0, 30.0, 'the planner')
        time.sleep(1.0)  # past the start-up (SDO configuration, enabling)
        idle = _cpu_shares(processes, ('hardware_bridge', 'mock_robot'), min(10.0, duration_s))

        latencies = []
        inside = []
        for trial in range(latency_trials):
            # An idle planner at the entry point: a new path starts a motion (and its first
            # step is computed and sent at once); one still out must be retracted first.
            _back_to_idle(node, reset, retract, 30.0)
            time.sleep(0.2)   # past any command of the previous trial still in flight
            with lock:
                before = len(commands)
            msg = path_message(points, 'snake_base', node.get_clock().now().to_msg())
            sent = time.perf_counter()
            path_publisher.publish(msg)
            _wait(lambda: len(commands) > before, 10.0, f'joint_commands (trial {trial})')
            with lock:
                latencies.append(commands[before] - sent)
            # The planner's own share: path callback entry -> first command published.
            try:
                _wait(lambda: any(t > sent for t, _ in own_latency), 2.0, 'planner report')
                with lock:
                    inside.append(next(v for t, v in own_latency if t > sent))
            except RuntimeError:
                pass

        # The long run: one S-bend motion (0.2 s steps) while joint_states are recorded.
        _back_to_idle(node, reset, retract, 30.0)
        with lock:
            compute_ms.clear()
            first_state = len(states)
        path_publisher.publish(
            path_message(points, 'snake_base', node.get_clock().now().to_msg()))
        following = _cpu_shares(processes, ('hardware_bridge', 'mock_robot'), duration_s)
        with lock:
            recorded = states[first_state:]
            compute = list(compute_ms)
        rss = {name: process.peak_rss_mb() for name, process in processes.items()}
    finally:
        for process in processes.values():
            process.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
    arrivals = np.array([r[0] for r in recorded])
    stamps = np.array([r[1] for r in recorded])
    receptions = np.array([r[2] for r in recorded])
    periods = np.diff(arrivals) * 1e3
    stamp_periods = np.diff(stamps) * 1e3
    reception_periods = np.diff(receptions) * 1e3 if np.all(receptions > 0) else np.array([])
    nominal_ms = JOINT_STATES_NOMINAL_S * 1e3
    latency_ms = 1e3 * np.array(latencies)
    return {
        'skipped': None,
        'path_latency': {
            'median_ms': float(np.median(latency_ms)) if latencies else None,
            'max_ms': float(np.max(latency_ms)) if latencies else None,
            'trials': len(latencies),
            'samples_ms': [float(v) for v in latency_ms],
            'planner_internal_ms': [float(v) for v in inside],
        },
        'planner_compute': {
            'median_ms': float(np.median(compute)) if compute else None,
            'p95_ms': float(np.percentile(compute, 95)) if compute else None,
            'max_ms': float(np.max(compute)) if compute else None,
            'source': f'planner diagnostics compute_time_ms, {len(compute)} steps',
        },
        'joint_states': _period_figures(periods, nominal_ms, duration_s, len(recorded),
                                        stamp_periods, reception_periods),
        'cpu': {
            'bridge_idle_percent': idle['hardware_bridge'],
            'bridge_following_percent': following['hardware_bridge'],
            'mock_robot_idle_percent': idle['mock_robot'],
            'mock_robot_following_percent': following['mock_robot'],
            'bare_transport_percent': transport,
            'calibration_s': calibration_loop_s(),
            'source': '/proc user + system time of each process; idle = enabled, no path; '
                      'following = the S-bend at 0.2 s steps; udp_multicast bus',
        },
        'peak_rss_mb': rss,
    }


def _bare_transport_percent(port, duration_s, env):
    """CPU share of the same CAN traffic with nothing else (bench/bare_master.py), or None."""
    import subprocess
    import sys
    done = subprocess.run(
        [sys.executable, '-m', 'snake_path_follower.tools.bench.bare_master', '--port', str(port),
         '--seconds', str(duration_s)], capture_output=True, text=True, env=env,
        timeout=duration_s + 60.0)
    try:
        return float(done.stdout.split()[0])
    except (IndexError, ValueError):
        return None


def _process_seconds(pid):
    """User + system CPU seconds of a process so far (/proc/<pid>/stat)."""
    with open(f'/proc/{pid}/stat', encoding='ascii') as stream:
        fields = stream.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _cpu_shares(processes, names, duration_s):
    """Percent of one core each named process used over the next `duration_s` seconds."""
    before = {name: _process_seconds(processes[name].pid) for name in names}
    started = time.monotonic()
    time.sleep(duration_s)
    elapsed = time.monotonic() - started
    return {name: 100.0 * (_process_seconds(processes[name].pid) - before[name]) / elapsed
            for name in names}


def calibration_loop_s():
    """Seconds of a 10-million-iteration Python loop: this machine's speed, beside CPU."""
    started = time.perf_counter()
    total = 0
    for i in range(10_000_000):
        total += i
    return time.perf_counter() - started


def _period_figures(periods, nominal_ms, duration_s, samples, stamp_periods,
                    reception_periods=()):
    """
    Mean / p99 period and p99 / max jitter (|period - nominal|) of joint_states.

    On three time lines: the subscriber's DDS reception (reception_*), the header stamps
    (stamp_*) and the Python callback in this process (the unprefixed figures).
    """
    if len(periods) == 0:
        return {'mean_ms': None, 'p99_ms': None, 'p99_jitter_ms': None, 'max_jitter_ms': None,
                'duration_s': duration_s, 'samples': samples}
    jitter = np.abs(periods - nominal_ms)
    stamp_jitter = np.abs(stamp_periods - nominal_ms)
    reception = {}
    if len(reception_periods):
        reception_jitter = np.abs(np.asarray(reception_periods) - nominal_ms)
        reception = {'reception_mean_ms': float(np.mean(reception_periods)),
                     'reception_p99_jitter_ms': float(np.percentile(reception_jitter, 99)),
                     'reception_max_jitter_ms': float(np.max(reception_jitter))}
    return {
        **reception,
        'mean_ms': float(np.mean(periods)),
        'p99_ms': float(np.percentile(periods, 99)),
        'p99_jitter_ms': float(np.percentile(jitter, 99)),
        'max_jitter_ms': float(np.max(jitter)),
        'stamp_mean_ms': float(np.mean(stamp_periods)),
        'stamp_p99_jitter_ms': float(np.percentile(stamp_jitter, 99)),
        'duration_s': duration_s,
        'samples': samples,
        'source': 'Python callback arrival in the benchmark process (reception_*: the '
                  "subscriber's DDS reception timestamps; stamp_*: header stamps)",
    }
