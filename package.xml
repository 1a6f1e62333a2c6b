<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>stereofas_ros</name>
  <version>0.1.0</version>
  <description>Live multimodal (RGB, 960 nm IR, speckle structured-light depth) face acquisition
    for face anti-spoofing: camera driver with an embedded synthetic camera, speckle depth,
    depth-to-colour alignment, calibration and session recording.</description>
  <maintainer email="maintainers@stereofas.org">stereofas_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-aiohttp</exec_depend>
  <exec_depend>python3-skimage</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- stereofas dataset also needs dask, distributed and pyarrow (pip: requirements/base.txt). -->
  <!-- rosbags has a pip key only; mcap (runtime) and import-linter (a test) have no rosdep
       key at all: pip install mcap import-linter (README "Install"). -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>

  <!-- Every import of test/ (setup.py extras_require['test'] lists the same for pip). -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-catkin-pkg-modules</test_depend>
  <test_depend>python3-skimage</test_depend>
  <test_depend>mcap-ros2-support</test_depend>
  <test_depend>builtin_interfaces</test_depend>
  <!-- test_package.py pip-installs a copy into a prefix (no build isolation). -->
  <test_depend>python3-pip</test_depend>
  <test_depend>python3-setuptools</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
