<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sam_bringup</name>
  <version>0.1.0</version>
  <description>SAM system layer: the whole loop in one process, the graph of processes, the scenarios, the soak, the demo and the simulated sample bags.</description>
  <maintainer email="maintainers@sam-robotics.org">SAM maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- it runs every other package of the stack: the cores in one process, the nodes as processes -->
  <exec_depend>sam_msgs</exec_depend>
  <exec_depend>sam_description</exec_depend>
  <exec_depend>sam_node</exec_depend>
  <exec_depend>sam_sim</exec_depend>
  <exec_depend>sam_wbc</exec_depend>
  <exec_depend>sam_admittance</exec_depend>
  <exec_depend>sam_winch_driver</exec_depend>
  <exec_depend>sam_bags</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>canopen-pip</exec_depend>
  <exec_depend>pinocchio</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
