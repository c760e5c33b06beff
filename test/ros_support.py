"""
What the ROS tests share: spinning nodes in-process, recording topics, installed executables.

Two ways a test talks to the nodes:
- in-process: `RosHarness` owns an rclpy context and a helper node; each node, the one under
  test too, spins in a thread of its own with the executor its process would use.
- as a real subprocess started from the installed executable, exactly as `ros2 run` would:
  `NodeProcess` (found through the ament index of the install space that colcon sources).

Waiting is always for a condition with a deadline (`wait_for`), never a fixed sleep.
"""

import os
import socket
import threading
import time

import rclpy
# Re-exported for the tests: the package's own subprocess runner and QoS profiles.
from snake_path_follower.nodes.qos import LATCHED_PATH  # noqa: F401
from snake_path_follower.nodes.spin import make_executor
from snake_path_follower.tools.node_processes import (  # noqa: F401
    installed_config, installed_executable, NodeProcess, private_bus, SimulatedRobot)


def socketcan_available():
    """Tell whether this kernel has SocketCAN (then a can0 may exist and open)."""
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        return True
    except (AttributeError, OSError):
        return False


def wait_for(predicate, timeout, interval=0.01, what='condition'):
    """Poll `predicate` until it is true; fail the test with `what` after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f'timed out after {timeout:.1f} s waiting for {what}')


class Recording:
    """Messages of one topic with their arrival times (monotonic seconds)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._items = []

    def append(self, msg):
        with self._lock:
            self._items.append((time.monotonic(), msg))

    @property
    def messages(self):
        with self._lock:
            return [msg for _, msg in self._items]

    @property
    def arrival_times(self):
        with self._lock:
            return [stamp for stamp, _ in self._items]

    def __len__(self):
        with self._lock:
            return len(self._items)

    def last(self):
        with self._lock:
            return self._items[-1][1] if self._items else None

    def clear(self):
        with self._lock:
            self._items.clear()


def dds_participants():
    """Count the Fast DDS participants alive in this process (one event thread, dds.ev.N, each)."""
    count = 0
    for task in os.listdir('/proc/self/task'):
        try:
            with open(f'/proc/self/task/{task}/comm') as comm:
                count += comm.read().startswith('dds.ev.')
        except OSError:  # the thread ended meanwhile
            pass
    return count


class RosHarness:
    """
    An rclpy context with a helper node; every node spins in a thread of its own.

    Each node gets the executor its own process would give it (nodes/spin.py make_executor),
    so a test exercises the node as `ros2 run` does, and one node's callbacks never wait for
    another's (the helper's recordings, the node under test).
    """

    def __init__(self, name='test_harness'):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self._spinning = []  # (executor, thread, node)
        self.node = self.add_node(rclpy.create_node(name, context=self.context))

    def add_node(self, node):
        """Spin `node` (created with `context=harness.context`) in its own executor thread."""
        executor = make_executor(node, context=self.context)
        executor.add_node(node)
        thread = threading.Thread(target=self._spin, args=(executor,), daemon=True,
                                  name=f'spin_{node.get_name()}')
        thread.start()
        self._spinning.append((executor, thread, node))
        return node

    def remove_node(self, node):
        """Stop spinning `node` (the caller destroys it)."""
        for entry in list(self._spinning):
            executor, thread, spun = entry
            if spun is node:
                executor.shutdown(timeout_sec=2.0)
                thread.join(timeout=5.0)
                self._spinning.remove(entry)

    @staticmethod
    def _spin(executor):
        try:
            executor.spin()
        except Exception:  # noqa: B902 - the executor stops when the context shuts down
            pass

    def record(self, msg_type, topic, qos=10):
        """Subscribe `topic` and return the Recording its messages go to."""
        recording = Recording()
        self.node.create_subscription(msg_type, topic, recording.append, qos)
        return recording

    def publisher(self, msg_type, topic, qos=10):
        return self.node.create_publisher(msg_type, topic, qos)

    def call(self, srv_type, name, request=None, timeout=5.0):
        """Call a service and return its response (fails the test on timeout)."""
        client = self.node.create_client(srv_type, name)
        wait_for(client.service_is_ready, timeout, what=f'service {name}')
        future = client.call_async(request if request is not None else srv_type.Request())
        wait_for(future.done, timeout, what=f'response of {name}')
        self.node.destroy_client(client)
        return future.result()

    def wait_for_subscribers(self, publisher, count=1, timeout=10.0):
        wait_for(lambda: publisher.get_subscription_count() >= count, timeout,
                 what=f'{count} subscriber(s) on {publisher.topic_name}')

    def shutdown(self):
        """
        Stop every executor, destroy every node it spun, and shut the context down.

        The nodes are this harness's to destroy: rclpy's `Executor.shutdown` forgets its
        nodes without destroying them. A node left alive keeps its threads (a planner's path
        intake, a bridge's CAN master) and, through them, its context's DDS participant. A
        pytest process that kept 16 of them hung for good in Fast DDS on a later test's
        teardown: destroying a writer of one participant delivers its removal to another in
        the same process, whose event thread held that participant's discovery lock to drop a
        remote participant whose lease ran out (eProsima/Fast-DDS #6193, #6502, open). One
        participant at a time in this process leaves nobody to deliver to.
        """
        for executor, _, _ in self._spinning:
            executor.shutdown(timeout_sec=2.0)
        for _, thread, _ in self._spinning:
            thread.join(timeout=5.0)
        for _, _, node in reversed(self._spinning):
            node.destroy_node()
        self._spinning.clear()
        rclpy.try_shutdown(context=self.context)
