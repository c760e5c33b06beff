"""
Joint-limited path following for cable-driven hyper-redundant snake manipulators.

Layout, bottom to top (each layer imports only the ones above it here; doc/CONTRACTS.md):
    core/      the path-following algorithm (numpy only, no ROS): paths, model, follower
    robot_description, path_files   the robot, validated once; path files (no ROS)
    hardware/  the robot side (no ROS): cable kinematics, CiA 402 drives over CANopen, mock robot
    planning/  the planner's logic (no ROS): session state machine, path thread, robot watch
    nodes/     thin rclpy adapters: planner, hardware_bridge, mock_robot, path_publisher
    tools/     command-line tools built on the above: demo, reproduce, bench
"""
