<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sam_sim</name>
  <version>0.1.0</version>
  <description>SAM lightweight simulator: suspended double pendulum, arm dynamics and emulated EPOS4 drives on a CAN bus.</description>
  <maintainer email="maintainers@sam-robotics.org">SAM maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sam_msgs</exec_depend>
  <exec_depend>sam_description</exec_depend>
  <exec_depend>sam_node</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>canopen-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <!-- python3-can-remote-pip: no rule in the rosdep database; rosdep install skips it with
       skip-keys, and requirements.txt installs it -->
  <test_depend>python3-can-remote-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
