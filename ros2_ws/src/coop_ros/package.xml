<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coop_ros</name>
  <version>0.1.0</version>
  <description>The rclpy side shared by the nodes: parameters, topics and QoS, node main, diagnostics, polled subscriptions.</description>
  <maintainer email="team@coop-manipulation.invalid">coop team</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>coop_model</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
