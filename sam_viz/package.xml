<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sam_viz</name>
  <version>0.1.0</version>
  <description>SAM seen from a viewer: its frames on tf from the measured state and its model on robot_description (the robot_state_publisher role); a live Foxglove view over a Foxglove WebSocket server (sam-foxglove); a picture of that view drawn from a bag (python -m sam_viz.render).</description>
  <maintainer email="maintainers@sam-robotics.org">SAM maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>sam_description</exec_depend>
  <exec_depend>sam_node</exec_depend>
  <exec_depend>sam_msgs</exec_depend>
  <exec_depend>sam_bags</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <!-- python3-foxglove-sdk-pip: no rule in the rosdep database; rosdep install skips it with
       skip-keys, and requirements.txt installs it -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <exec_depend>python3-protobuf</exec_depend>
  <exec_depend>python3-websockets</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-mcap-pip</test_depend>
  <test_depend>builtin_interfaces</test_depend>
  <test_depend>rosgraph_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
