"""Paths from files and scenarios, and the path_publisher node that puts them on `path`."""

from nav_msgs.msg import Path
import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_support import LATCHED_PATH, NodeProcess, wait_for
from snake_path_follower.nodes.path_publisher import PathPublisher
from snake_path_follower.path_files import load_points, PathFileError, scenario_points


def test_csv_with_header_and_comments(tmp_path):
    path = tmp_path / 'p.csv'
    path.write_text('# my path\nx,y,z\n0,0,0\n0.1, 0.0, 0.02\n0.2,0.05,0.04\n')
    np.testing.assert_allclose(load_points(str(path)),
                               [[0, 0, 0], [0.1, 0, 0.02], [0.2, 0.05, 0.04]])


def test_two_column_csv_lies_in_the_xy_plane(tmp_path):
    path = tmp_path / 'p.csv'
    path.write_text('0,0\n0.1,0.01\n')
    np.testing.assert_allclose(load_points(str(path)), [[0, 0, 0], [0.1, 0.01, 0]])


def test_yaml_points(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('points:\n  - [0, 0, 0]\n  - [0.3, 0.1, 0.0]\n')
    np.testing.assert_allclose(load_points(str(path)), [[0, 0, 0], [0.3, 0.1, 0]])


@pytest.mark.parametrize('text, reason', [
    ('0,0,0\n1,x,2\n', 'not a number'),
    ('0,0,0\n1,2\n', 'every point needs'),
    ('', 'no points'),
])
def test_bad_csv_is_refused_with_the_reason(tmp_path, text, reason):
    path = tmp_path / 'bad.csv'
    path.write_text(text)
    with pytest.raises(PathFileError, match=reason):
        load_points(str(path))


def test_bad_yaml_and_missing_file_are_refused(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text('points: 3\n')
    with pytest.raises(PathFileError, match='expected'):
        load_points(str(path))
    with pytest.raises(PathFileError, match='does not exist'):
        load_points(str(tmp_path / 'missing.csv'))


def test_unknown_scenario_lists_the_known_ones():
    with pytest.raises(PathFileError, match='s_bend'):
        scenario_points('spiral_of_doom')


def test_publisher_latches_the_file_path_scaled_in_its_frame(ros, tmp_path):
    path = tmp_path / 'p.csv'
    path.write_text('0,0,0\n0.1,0,0\n0.2,0.02,0\n')
    node = ros.add_node(PathPublisher(context=ros.context, parameter_overrides=[
        Parameter('path_file', value=str(path)), Parameter('scale', value=2.0),
        Parameter('sampling', value=0.0), Parameter('frame_id', value='my_frame')]))
    # Subscribing after the publish: the latched QoS must still deliver it.
    recording = ros.record(Path, 'path', LATCHED_PATH)
    msg = wait_for(recording.last, 10.0, what='latched path')
    assert msg.header.frame_id == 'my_frame'
    points = [[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in msg.poses]
    np.testing.assert_allclose(points, [[0, 0, 0], [0.2, 0, 0], [0.4, 0.04, 0]])
    assert node.points.shape == (3, 3)


def test_publisher_resamples_a_scenario_at_the_sampling_interval(ros):
    ros.add_node(PathPublisher(context=ros.context, parameter_overrides=[
        Parameter('scenario', value='s_bend'), Parameter('sampling', value=0.005)]))
    msg = wait_for(ros.record(Path, 'path', LATCHED_PATH).last, 10.0, what='path')
    points = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                       for p in msg.poses])
    chords = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert np.allclose(chords[:-1], 0.005, atol=1e-9)
    np.testing.assert_allclose(points[0], [0, 0, 0], atol=1e-12)
    assert msg.header.frame_id == 'snake_base'


def test_installed_publisher_exits_with_the_reason_for_a_bad_scenario():
    with NodeProcess('path_publisher', parameters={'scenario': 'nope'}) as process:
        assert process.process.wait(30) == 1
        assert "unknown scenario 'nope'" in process.output()


def test_installed_publisher_starts_without_executor_warnings():
    with NodeProcess('path_publisher', parameters={'scenario': 's_bend'}) as process:
        wait_for(lambda: 'path from s_bend' in process.output(), 30.0, what='the path')
        assert process.stop() == 0, process.output()
        assert 'Warning' not in process.output() and 'single thread' not in process.output()
