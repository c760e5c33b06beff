"""
Publish a nav_msgs/Path for the planner: a built-in scenario or the points of a user's file.

Parameters (defaults in config/path_publisher.yaml):
    scenario        built-in curve: s_bend, conic_helix, sinusoid, second_helix
    path_file       CSV or YAML file of points in metres (overrides `scenario` when set)
    scale           factor applied to every point (1.0 = as given)
    sampling        equal-chord resampling interval in metres (0 = publish the points as given)
    frame_id        frame of the poses (the planner's frame, `snake_base`)
    publish_period  0: publish once, latched (transient local); > 0: republish every period s

A scenario or file that cannot be used is a start-up error: the node logs why and exits 1.
"""

import math

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import numpy as np
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.node import Node

from snake_path_follower.core import PathError, TargetPath
from snake_path_follower.nodes.qos import LATCHED_PATH
from snake_path_follower.nodes.spin import run_node
from snake_path_follower.path_files import load_points, PathFileError, scenario_points


def path_message(points, frame_id, stamp):
    """Build a nav_msgs/Path from N x 3 points, each pose facing along the path."""
    msg = Path()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    tangents = np.gradient(points, axis=0) if len(points) > 1 else np.array([[1.0, 0, 0]])
    for point, tangent in zip(points, tangents):
        pose = PoseStamped()
        pose.header = msg.header
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = map(float, point)
        qw, qx, qy, qz = _quaternion_from_x_to(tangent)
        pose.pose.orientation.w, pose.pose.orientation.x = qw, qx
        pose.pose.orientation.y, pose.pose.orientation.z = qy, qz
        msg.poses.append(pose)
    return msg


def _quaternion_from_x_to(direction):
    """Shortest rotation from +x to `direction` as (w, x, y, z)."""
    norm = float(np.linalg.norm(direction))
    if norm == 0.0:
        return 1.0, 0.0, 0.0, 0.0
    dx, dy, dz = (float(c) / norm for c in direction)
    # axis = x cross d = (0, -dz, dy); half-angle form avoids trigonometry.
    w = 1.0 + dx
    if w < 1e-9:  # pointing along -x: turn about z
        return 0.0, 0.0, 0.0, 1.0
    scale = 1.0 / math.sqrt(w * w + dy * dy + dz * dz)
    return w * scale, 0.0, -dz * scale, dy * scale


class PathPublisher(Node):
    """Publishes one path, latched or periodically, from a scenario or a file."""

    def __init__(self, **kwargs):
        super().__init__('path_publisher', **kwargs)
        self.declare_parameter('scenario', 's_bend', ParameterDescriptor(
            description='built-in path: s_bend, conic_helix, sinusoid or second_helix'))
        self.declare_parameter('path_file', '', ParameterDescriptor(
            description='CSV/YAML file of points in metres; overrides scenario when set'))
        self.declare_parameter('scale', 1.0, ParameterDescriptor(
            description='factor applied to every point',
            floating_point_range=[FloatingPointRange(from_value=1e-3, to_value=1e3)]))
        self.declare_parameter('sampling', 0.005, ParameterDescriptor(
            description='equal-chord resampling interval in m (0: points as given)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1.0)]))
        self.declare_parameter('frame_id', 'snake_base', ParameterDescriptor(
            description='frame of the published poses (the planner frame)'))
        self.declare_parameter('publish_period', 0.0, ParameterDescriptor(
            description='0: publish once, latched; > 0: republish every period (s)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=3600.0)]))

        self.points = self._load_points()
        self._frame_id = self.get_parameter('frame_id').value
        self._publisher = self.create_publisher(Path, 'path', LATCHED_PATH)
        self.publish()
        period = self.get_parameter('publish_period').value
        if period > 0.0:
            self.create_timer(period, self.publish)

    def _load_points(self):
        """Return the path's points from the parameters; raise PathFileError if unusable."""
        path_file = self.get_parameter('path_file').value
        if path_file:
            points, source = load_points(path_file), path_file
        else:
            source = self.get_parameter('scenario').value
            points = scenario_points(source)
        points = points * self.get_parameter('scale').value
        sampling = self.get_parameter('sampling').value
        try:
            path = TargetPath(points)
            if sampling > 0.0:
                path = path.resample(sampling)
        except PathError as error:
            raise PathFileError(f'{source}: {error}') from None
        self.get_logger().info(
            f'path from {source}: {len(path.points)} points, {path.length:.3f} m')
        return np.asarray(path.points)

    def publish(self):
        self._publisher.publish(
            path_message(self.points, self._frame_id, self.get_clock().now().to_msg()))


def main(args=None):
    return run_node(PathPublisher, 'path_publisher', args,
                    start_errors={(PathFileError,): 'cannot publish a path'})


if __name__ == '__main__':
    raise SystemExit(main())
