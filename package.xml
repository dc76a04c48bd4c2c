<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mati_monitor</name>
  <version>0.1.0</version>
  <description>
    Certified maximum allowable transmission interval (MATI) for networked control loops
    (Hertneck and Allgoewer, IFAC 2021) and a node that monitors the live loop against it.
  </description>
  <maintainer email="mati_monitor@example.com">mati_monitor developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- cvxpy, clarabel, mcap, mcap-ros2-support and rosbags (sqlite3 and ROS 1 bags) have no
       rosdep keys: pip install them (pip install -e . in this directory installs everything;
       pip install -e '.[foxglove]' adds foxglove-sdk for the node's WebSocket server). -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
