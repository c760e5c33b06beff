"""ROS 2 nodes of the package and the message helpers they share."""
