<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>psr_ros</name>
  <version>0.1.0</version>
  <description>
    Operates a dynamic wind-tunnel pendulum support rig (PSR) and turns its free-motion records
    into experimental bifurcation diagrams, limit-cycle models and stability derivatives.
  </description>
  <maintainer email="maintainers@psr-ros.org">psr_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every ROS package the Python code imports (test/test_package_manifest.py checks). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- launch/psr_graph.launch.py, for ros2 launch -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>psr_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- rosbags, mcap, dask and distributed have no rosdep keys yet:
       pip install rosbags mcap dask distributed (dask only for the scheduler option) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
