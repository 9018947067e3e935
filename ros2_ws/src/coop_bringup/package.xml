<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coop_bringup</name>
  <version>0.1.0</version>
  <description>Shared parameter file and the case_study runner that starts the graph.</description>
  <maintainer email="team@coop-manipulation.invalid">coop team</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>coop_model</exec_depend>
  <exec_depend>coop_ros</exec_depend>
  <exec_depend>coop_sim</exec_depend>
  <exec_depend>coop_ik</exec_depend>
  <exec_depend>coop_control</exec_depend>
  <exec_depend>coop_bag</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-pyarrow</exec_depend>
  <exec_depend>python3-dask</exec_depend>
  <exec_depend>python3-distributed</exec_depend>
  <exec_depend>coop_foxglove</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
