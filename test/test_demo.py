"""
The main job end to end: the installed `demo` runs planner, bridge (mock CAN) and publisher.

It is run as a user runs it (the installed executable, separate processes talking over ROS
topics), sped up so the suite stays fast, and judged by what came back over the topics
(summary.json) and by the plots it wrote.
"""

import json
import os
import struct
import subprocess

from ros_support import installed_executable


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
    result = run_demo('--scenario', 's_bend', '--speedup', '4', '--output', str(tmp_path))
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads((tmp_path / 'summary.json').read_text())
    assert summary['reached_done'] and summary['ok']
    assert summary['steps'] >= 150  # 942 mm at 5 mm per step, less the start
    limit = summary['joint_limit_deg']
    assert summary['max_commanded_bending_deg'] <= limit + 1e-6
    assert summary['max_measured_bending_deg'] <= limit + 0.05
    # The planner keeps the tip on the path; the mock robot tracks the commands closely.
    assert summary['tip_deviation_mm'] < 0.5
    # Measured against commanded, delayed by the lag that fits best (drive lag + one step).
    assert summary['tracking_error_deg_rms'] < 0.5
    assert summary['tracking_error_deg_max'] < 3.0
    assert summary['tracking_lag_ms'] < 200.0
    assert 45.0 < summary['encoder_period_ms_mean'] < 55.0
    for name in ('envelope.png', 'joints.png'):
        path = tmp_path / name
        width, height = png_size(path)
        assert width >= 600 and height >= 400
        assert os.path.getsize(path) > 20_000, f'{name} looks empty'
    assert 'OK' in result.stdout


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
