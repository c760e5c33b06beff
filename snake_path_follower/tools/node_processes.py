"""
Start the package's installed executables as subprocesses, the way `ros2 run` finds them.

Used by the demo, the benchmarks and the end-to-end tests. No ROS imports beyond the ament
index, so it also works where only the install space is on AMENT_PREFIX_PATH.
"""

import os
import signal
import socket
import subprocess
import tempfile
import time

from ament_index_python.packages import get_package_prefix, get_package_share_directory

PACKAGE = 'snake_path_follower'


def installed_executable(name):
    """Path of an executable as `ros2 run snake_path_follower <name>` would find it."""
    path = os.path.join(get_package_prefix(PACKAGE), 'lib', PACKAGE, name)
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f'{path} is not installed (run colcon build first)')
    return path


def installed_config(name):
    """Path of a YAML file installed under share/snake_path_follower/config."""
    path = os.path.join(get_package_share_directory(PACKAGE), 'config', name)
    if not os.path.isfile(path):
        raise FileNotFoundError(f'{path} is not installed')
    return path


def private_bus():
    """
    Parameters of a udp_multicast CAN bus of its own, for a mock_robot and its bridge.

    config/mock.yaml names the group and a default port; runs side by side (tests, a demo,
    a benchmark) each need a port of their own (see hardware/can_bus.py): a free one.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(('', 0))
        return {'udp_port': probe.getsockname()[1]}


def ros_arg_value(value):
    """Format a Python value for `--ros-args -p name:=value`."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(ros_arg_value(v) for v in value) + ']'
    if isinstance(value, str) and value == '':
        return "''"
    return str(value)


class NodeProcess:
    """An installed executable run as a subprocess, its output kept in a temporary log."""

    def __init__(self, executable, params_files=(), parameters=None, args=(), name=None,
                 env=None):
        self.name = name or executable
        command = [installed_executable(executable), *args]
        ros_args = []
        for path in params_files:
            ros_args += ['--params-file', path]
        for key, value in (parameters or {}).items():
            ros_args += ['-p', f'{key}:={ros_arg_value(value)}']
        if ros_args:
            command += ['--ros-args', *ros_args]
        self.command = command
        self._log = tempfile.NamedTemporaryFile('w+', prefix=f'{self.name}-', suffix='.log')
        self.process = subprocess.Popen(
            command, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env={**os.environ, 'PYTHONUNBUFFERED': '1', **(env or {})})

    @property
    def pid(self):
        return self.process.pid

    def output(self):
        """Return everything the process printed so far."""
        self._log.flush()
        with open(self._log.name) as log:
            return log.read()

    def alive(self):
        return self.process.poll() is None

    def wait_for_output(self, text, timeout):
        """Wait until the process printed `text`; raise RuntimeError (with its output) if not."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            output = self.output()
            if text in output:
                return
            if not self.alive():
                break
            time.sleep(0.05)
        raise RuntimeError(f'{self.name} did not print {text!r} within {timeout:g} s:\n'
                           + self.output())

    def peak_rss_mb(self):
        """Return the process's peak resident memory (VmHWM) in MB, None once it is gone."""
        try:
            with open(f'/proc/{self.process.pid}/status', encoding='ascii') as stream:
                for line in stream:
                    if line.startswith('VmHWM:'):
                        return int(line.split()[1]) / 1024.0
        except OSError:
            return None
        return None

    def stop(self, timeout=10.0):
        """Stop as Ctrl-C would (SIGINT), then harder; return the exit code."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout)
        return self.process.returncode

    def close(self):
        self.stop()
        self._log.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SimulatedRobot:
    """
    The simulated robot and the bridge: two processes on a udp_multicast bus of their own.

    As in mock mode on a robot's computer (config/mock.yaml), on a free port. The bridge
    starts once the simulated robot listens: it configures every node by SDO at start, and a
    node that does not answer then stays unconfigured (as a real drive that was powered up
    after the bridge would). `parameters` go to both processes (they must agree on
    the robot), `bridge_parameters` to the bridge only.
    """

    def __init__(self, parameters=None, bridge_parameters=None, env=None, timeout=60.0):
        self.parameters = {**private_bus(), **(parameters or {})}
        # Both built from the same robot description (robot.yaml) with the mock overlay.
        files = [installed_config('robot.yaml'), installed_config('mock.yaml')]
        self.robot = NodeProcess('mock_robot', files, self.parameters, env=env)
        try:
            self.robot.wait_for_output('simulating', timeout)
        except RuntimeError:
            self.robot.close()
            raise
        self.bridge = NodeProcess('hardware_bridge', files,
                                  {**self.parameters, **(bridge_parameters or {})}, env=env)

    @property
    def processes(self):
        return [self.robot, self.bridge]

    def close(self):
        self.bridge.close()
        self.robot.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
