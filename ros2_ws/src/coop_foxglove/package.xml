<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coop_foxglove</name>
  <version>0.1.0</version>
  <description>Live Foxglove bridge of the cooperative graph (Foxglove SDK) and its layout.</description>
  <maintainer email="team@coop-manipulation.invalid">coop team</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>coop_model</exec_depend>
  <exec_depend>coop_ros</exec_depend>
  <exec_depend>coop_bag</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <!-- pip: foxglove-sdk (requirements.txt) -->
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
