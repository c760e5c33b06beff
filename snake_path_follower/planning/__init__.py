"""
The planner's logic without ROS: what nodes/planner.py and nodes/planner_robot.py drive.

planner_session (the path-following session: states, steps, checks, stats), path_intake (the
newest-first path thread), supervision (the watch on the robot's measured pose) and journal
(the crash-safe record of the planner's state). They import the core and the robot
description, never rclpy or messages, so the planner's behaviour is tested without a ROS
graph (test/test_layers.py checks the layer rule).
"""
