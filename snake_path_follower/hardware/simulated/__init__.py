"""Simulated CANopen devices (no ROS): CiA 402 drives and joint encoder modules."""
