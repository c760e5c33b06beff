<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>snake_path_follower</name>
  <version>0.1.0</version>
  <description>
    Path following for cable-driven hyper-redundant snake manipulators: a planner node that runs
    the iterative joint-limited follow-the-leader method (Industrial Robot 50/3, 2023) on
    nav_msgs/Path input, and a hardware-bridge node that turns joint commands into cable servo
    setpoints for CiA 402 drives over SocketCAN, with a simulated (mock-CAN) robot behind the same
    protocol.
  </description>
  <maintainer email="maintainers@snake-path-follower.dev">snake_path_follower maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-msgpack</exec_depend>  <!-- python-can udp_multicast: mock_robot -->
  <exec_depend>canopen-pip</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-scipy</test_depend>
  <test_depend>python3-catkin-pkg</test_depend>
  <test_depend>python3-mypy</test_depend>  <!-- test/test_typecheck.py -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
