"""Robot side of the snake, without ROS: cable kinematics, CANopen drives, mock robot."""
