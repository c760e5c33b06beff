# Mock-CAN overlay: the robot of robot.yaml simulated on python-can's in-process virtual bus
# (the same frames as on can0); the drives enable themselves. Give it after robot.yaml:
#   ros2 run snake_path_follower hardware_bridge --ros-args --params-file robot.yaml \
#       --params-file mock.yaml
hardware_bridge:
  ros__parameters:
    mock: true
    interface: virtual
    channel: snake_mock
    auto_enable: true
