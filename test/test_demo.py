"""
The main job end to end: the installed `demo` runs planner, bridge (mock CAN) and publisher.

It is run as a user runs it (the installed executable, separate processes talking over ROS
topics), sped up so the suite stays fast, and judged by what came back over the topics
(summary.json), by the plots it wrote, and by its rosbag2 bag, read back with the rosbags
library, from which the same summary is computed again.
"""

import collections
import json
import os
import struct
import subprocess

import can
from ros_support import installed_executable
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore, Stores
from snake_path_follower.tools import demo_report
from snake_path_follower.tools.demo import planner_geometry
from snake_path_follower.tools.demo_verdict import Thresholds

JAZZY = get_typestore(Stores.ROS2_JAZZY)
DEMO_TOPICS = {
    '/joint_commands': 'sensor_msgs/msg/JointState',
    '/feed_command': 'sensor_msgs/msg/JointState',
    '/joint_states': 'sensor_msgs/msg/JointState',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    '/path': 'nav_msgs/msg/Path',
    '/planner/markers': 'visualization_msgs/msg/MarkerArray',
    '/rosout': 'rcl_interfaces/msg/Log',
}


def run_demo(*args, timeout=240):
    return subprocess.run([installed_executable('demo'), '--quiet', *args],
                          capture_output=True, text=True, timeout=timeout)


def png_size(filename):
    """Width and height from a PNG header; fails on anything that is not a PNG."""
    with open(filename, 'rb') as stream:
        header = stream.read(24)
    assert header[:8] == b'\x89PNG\r\n\x1a\n', f'{filename} is not a PNG'
    assert header[12:16] == b'IHDR'
    return struct.unpack('>II', header[16:24])


def test_demo_follows_the_s_bend_to_done_within_limits(tmp_path):
    # Sped up twice, not more: the commands speed up, the encoders and a loaded machine's late
    # control cycles do not, so every step of speed-up multiplies the tracking error a stall
    # makes (at 4 x, a fresh-clone CI run at load 5.5 measured 12.1 deg max).
    result = run_demo('--scenario', 's_bend', '--speedup', '2', '--output', str(tmp_path))
    summary = json.loads((tmp_path / 'summary.json').read_text())
    # The verdict is the exit status, and it says why when it is not OK.
    assert (result.returncode == 0) == summary['ok'], result.stdout + result.stderr
    assert ('result                            OK' in result.stdout) == summary['ok']
    # What the planner and the bridge guarantee holds on any machine: done, every command
    # within the limits, the tip on the path. How closely the simulated robot tracked in real
    # time is the verdict's to judge against its documented thresholds (demo_verdict); a
    # machine doing more work than it has cores for can make it fail them, honestly, and then
    # only those (a run that tracked nothing has no tracking figures and fails here).
    timing = ('tracking error ', 'encoder period ')
    assert all(f.startswith(timing) for f in summary['failures']), summary['failures']
    assert summary['reached_done']
    assert summary['steps'] >= 150  # 942 mm at 5 mm per step, less the start
    limit = summary['joint_limit_deg']
    assert summary['max_commanded_bending_deg'] <= limit + 1e-6
    assert summary['max_measured_bending_deg'] <= limit + Thresholds().measured_limit_margin_deg
    # The planner keeps the tip on the path; the mock robot tracks the commands closely.
    assert summary['tip_deviation_mm'] < 0.5
    # The fitted lag lies inside the window searched, not at its end (a fit that could not
    # find the lag would show as a tracking error). The window is three command periods (0.6 s
    # here): beside two CPU hogs the lag was 0.5 s once, twice a quiet machine's.
    if summary['ok']:
        assert 0.0 < summary['tracking_lag_ms'] < summary['tracking_lag_window_ms']
    for name in ('envelope.png', 'joints.png'):
        path = tmp_path / name
        width, height = png_size(path)
        assert width >= 600 and height >= 400
        assert os.path.getsize(path) > 20_000, f'{name} looks empty'
    check_the_bag(tmp_path / 'bag', summary)
    check_the_can_trace(tmp_path / 'can_trace.log', summary)
    # The documented command recomputes the same summary from the bag alone.
    again = subprocess.run([installed_executable('demo'), '--from-bag', str(tmp_path / 'bag'),
                            '--output', str(tmp_path / 'again')],
                           capture_output=True, text=True, timeout=120)
    # The same verdict, so the same exit status (a timing miss of the run is in its bag).
    assert again.returncode == result.returncode, again.stdout + again.stderr
    recomputed = json.loads((tmp_path / 'again' / 'summary.json').read_text())
    assert without_files(recomputed) == without_files(summary)


def without_files(summary):
    return {key: value for key, value in summary.items() if key not in ('plots', 'bag')}


def check_the_can_trace(trace, summary):
    """Read the bridge's trace of the run frame by frame: SYNCs out, RPDOs out, TPDOs in."""
    assert summary['can_trace'] == str(trace)
    counts = collections.Counter()
    commanded_unheard = set()  # drives sent an RPDO before their first TPDO was in
    for msg in can.LogReader(str(trace)):
        counts[msg.arbitration_id, 'rx' if msg.is_rx else 'tx'] += 1
        node = msg.arbitration_id - 0x200
        if not msg.is_rx and 1 <= node <= 19 and not counts[0x180 + node, 'rx']:
            commanded_unheard.add(node)
    syncs = counts[0x80, 'tx']
    assert syncs >= summary['wall_time_s'] / 0.01 * 0.5  # SYNC every 10 ms over the run
    drives, encoders = range(1, 20), range(33, 39)
    # Every drive answers every SYNC with its TPDO, every encoder module every 5th SYNC (a
    # datagram may be lost on a loaded machine's udp_multicast, none may be invented).
    assert all(0.95 * syncs <= counts[0x180 + i, 'rx'] <= syncs for i in drives)
    assert all(0.95 * syncs / 5 - 1 <= counts[0x180 + i, 'rx'] <= syncs / 5 + 1
               for i in encoders)
    # udp_multicast hands the bridge its own frames back: traced once, as sent.
    assert counts[0x80, 'rx'] == 0 and not any(counts[0x200 + i, 'rx'] for i in drives)
    # A control cycle sends one RPDO to each of the 19 drives, from each drive's first TPDO on:
    # before it, the master does not know where the drive is and sends it nothing (traced
    # sends come back by the loopback, after the send: one before the drive's first TPDO was
    # sent before the master could have heard it). The first cycles may find some drives'
    # first TPDO not yet in, so the counts may differ by those cycles.
    assert not commanded_unheard, commanded_unheard
    rpdos = [counts[0x200 + i, 'tx'] for i in drives]
    assert max(rpdos) - min(rpdos) <= 3 and min(rpdos) >= syncs / 2, rpdos


def check_the_bag(bag, summary):
    """Check every topic of the run, its type, and counts that agree with the nodes."""
    with Reader(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
        diagnostics = [JAZZY.deserialize_cdr(data, c.msgtype) for c, _, data
                       in reader.messages([c for c in reader.connections
                                           if c.topic == '/diagnostics'])]
    assert {topic: types.get(topic) for topic in DEMO_TOPICS} == DEMO_TOPICS
    planner = [{v.key: v.value for v in status.values}
               for msg in diagnostics for status in msg.status
               if status.name.startswith('planner')]
    # One joint and one feed command per command the planner counted; one latched path.
    assert counts['/joint_commands'] == counts['/feed_command'] == summary['steps']
    assert counts['/joint_commands'] == int(planner[-1]['commands'])
    assert planner[-1]['state'] == 'done'
    assert counts['/path'] == 1
    # joint_states every 50 ms over the run: at least one per two periods of the motion.
    assert counts['/joint_states'] >= summary['wall_time_s'] / 0.1
    # What the package computes from the bag is what the demo printed and saved.
    recomputed = demo_report.summarise(demo_report.run_from_recording(
        demo_report.read_bag(bag)), *planner_geometry())
    assert recomputed['steps'] == summary['steps']
    assert recomputed['tracking_error_deg_rms'] == summary['tracking_error_deg_rms']


def test_demo_refuses_an_unknown_scenario():
    result = run_demo('--scenario', 'figure_eight', timeout=60)
    assert result.returncode != 0
    assert "unknown scenario 'figure_eight'" in result.stderr
    assert 's_bend' in result.stderr  # the message lists what exists


def test_demo_refuses_an_unreadable_path_file(tmp_path):
    missing = tmp_path / 'nowhere.csv'
    result = run_demo('--path-file', str(missing), timeout=60)
    assert result.returncode != 0
    assert 'does not exist' in result.stderr
    garbage = tmp_path / 'garbage.csv'
    garbage.write_text('x,y,z\n0,0,0\n1,two,3\n')
    result = run_demo('--path-file', str(garbage), timeout=60)
    assert result.returncode != 0
    assert 'not a number' in result.stderr


def test_a_demo_that_does_not_finish_says_why_and_fails(tmp_path):
    result = run_demo('--scenario', 's_bend', '--speedup', '4', '--timeout', '2',
                      '--output', str(tmp_path))
    assert result.returncode == 1, result.stdout + result.stderr
    summary = json.loads((tmp_path / 'summary.json').read_text())
    assert not summary['ok'] and not summary['reached_done']
    assert summary['failures'][0].startswith('did not reach done')
    assert 'result                            FAILED' in result.stdout
    assert 'did not reach done' in result.stdout
