"""
Joint-limited path following for cable-driven hyper-redundant snake manipulators.

Layout:
    core/      the path-following algorithm (numpy only, no ROS): paths, model, follower
    hardware/  the robot side (no ROS): cable kinematics, CiA 402 drives over CANopen, mock robot
    nodes/     thin rclpy adapters: planner, hardware_bridge, path_publisher
    demo, reproduce, bench   command-line tools built on the above
"""
