# Mock mode: the same hardware_bridge, pointed at the simulated robot (`mock_robot`, a process
# of its own) on a udp_multicast CAN bus instead of can0. Only this configuration differs from
# the robot's; give it after the robot's file to both processes:
#   ros2 run snake_path_follower mock_robot --ros-args --params-file <share>/config/mock.yaml
#   ros2 run snake_path_follower hardware_bridge --ros-args \
#       --params-file <share>/config/hardware_bridge.yaml --params-file <share>/config/mock.yaml
# python-can's tools show the traffic as candump shows can0's:
#   python -m can.viewer -i udp_multicast -c 239.74.163.2
/**:
  ros__parameters:
    interface: udp_multicast  # CAN frames as UDP multicast datagrams between processes
    channel: 239.74.163.2  # multicast group (administratively scoped, this host or LAN)
    udp_port: 43113  # another simulation beside this one needs another port
hardware_bridge:
  ros__parameters:
    auto_enable: true  # enable the drives at start-up without a service call
mock_robot:
  ros__parameters:
    mock_lag: 0.02  # mock: time constant of a drive following its setpoint (s)
    mock_speed_factor: 2.0  # mock: drive speed limit as a multiple of the command limits
    mock_cable_elasticity: 0.0  # mock: fraction of every length change lost to stretch
