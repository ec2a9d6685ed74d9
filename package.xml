<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>acesel_ros</name>
  <version>0.1.0</version>
  <description>
    Visual relocalization for ROS 2 by scene coordinate regression (ACE) with attention and
    edge sampled training buffers: map a scene from posed images or a bag, then localize a
    camera in it from single images (node `localizer`, commands `map`, `localize`, `evaluate`).
    rosdep's python3-torch installs the distribution's PyTorch; the version this package is
    tested with is pinned in setup.py (`pip install torch==2.13.0`, see README).
  </description>
  <maintainer email="acesel_ros@example.com">acesel_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <!-- launch/localizer.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- safetensors, rosbags, poselib, faiss-cpu: pip only (setup.py install_requires). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
