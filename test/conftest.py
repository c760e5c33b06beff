"""
Shared test set-up: every test run gets a ROS domain of its own.

Parallel runs on one machine (two developers, CI beside a demo) must not hear each other's
topics, so each pytest session picks a ROS_DOMAIN_ID from its process id (unless one is set on
purpose) and keeps discovery on this host, and a ROS_HOME of its own (the planner's journal
lives there). Subprocesses started by tests inherit them.
"""

import gc
import os
import tempfile

if 'SPF_KEEP_ROS_DOMAIN' not in os.environ:
    # 1..100: inside the range every RMW accepts, away from the common default 0.
    os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 100)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# The planner keeps its journal under ROS home: tests never touch the user's (~/.ros).
os.environ['ROS_HOME'] = tempfile.mkdtemp(prefix='spf_test_ros_home_')
os.environ.setdefault('MPLBACKEND', 'Agg')

import pytest  # noqa: E402 - the environment above must be set before rclpy is imported

from ros_support import dds_participants, RosHarness, wait_for  # noqa: E402


def _no_dds_participant_left():
    """
    Wait until no DDS participant of an earlier test is left in this process; fail if one is.

    Two participants in one process can deadlock Fast DDS for good (RosHarness.shutdown says
    how), so a test starts only when the one before has gone. Nodes of an ended test may
    still wait for the garbage collector (rclpy's LifecycleNode keeps its state machine, and
    with it the node's handle, until then); a node whose thread still runs never goes.
    """
    def none_left():
        gc.collect()
        return dds_participants() == 0
    wait_for(none_left, 10.0, interval=0.2,
             what='the DDS participants of earlier tests to go (a node of one of them is '
                  'still alive: a thread of an undestroyed node keeps it)')


@pytest.fixture
def ros():
    """Yield an rclpy context, helper node and spinning executor; shut them down after."""
    _no_dds_participant_left()
    harness = RosHarness()
    try:
        yield harness
    finally:
        harness.shutdown()


@pytest.fixture
def settled_heap():
    """
    Keep this pytest process's own garbage out of a timing measurement.

    By the time a timing test runs, the test process holds the garbage of a hundred tests,
    and one full collection of it stops every thread for tens of milliseconds (measured:
    about 60 ms), which a real node's process does not carry. Collect it now and freeze
    what is left, as the nodes do at start-up (nodes/spin.py).
    """
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
