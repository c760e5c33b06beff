# Mock mode: the same hardware_bridge, pointed at the simulated robot (`mock_robot`, a process
# of its own) on a udp_multicast CAN bus instead of can0. Only this overlay differs from the
# robot's configuration; give it after robot.yaml to both processes (the simulated robot is
# built from the same robot description as the bridge and the planner):
#   ros2 run snake_path_follower mock_robot --ros-args \
#       --params-file <share>/config/robot.yaml --params-file <share>/config/mock.yaml
#   ros2 run snake_path_follower hardware_bridge --ros-args \
#       --params-file <share>/config/robot.yaml --params-file <share>/config/mock.yaml
# The simulated robot's physics are in robot.yaml's mock_robot section (a section that comes
# first only in this file would come after `/**` and win over -p overrides, see robot.yaml).
# python-can's tools show the traffic as candump shows can0's:
#   python -m can.viewer -i udp_multicast -c 239.74.163.2
/**:
  ros__parameters:
    interface: udp_multicast  # CAN frames as UDP multicast datagrams between processes
    channel: 239.74.163.2  # multicast group (administratively scoped, this host or LAN)
    udp_port: 43113  # another simulation beside this one needs another port
hardware_bridge:
  ros__parameters:
    auto_enable: true  # activate (at start with autostart) enables the drives, no ~/enable
