# path_publisher: publishes the path the planner follows (nav_msgs/Path on `path`).
# ros2 run snake_path_follower path_publisher --ros-args --params-file <this file>
path_publisher:
  ros__parameters:
    scenario: s_bend        # s_bend | conic_helix | sinusoid | second_helix
    path_file: ''           # CSV (x,y,z per line) or YAML (points: [[x,y,z],...]), metres
    scale: 1.0              # applied to every point
    sampling: 0.005         # m, equal-chord resampling (0 = publish the points as given)
    frame_id: snake_base    # the planner's frame: feed axis +x, entry point at the origin
    publish_period: 0.0     # s; 0 = publish once, latched (transient local)
