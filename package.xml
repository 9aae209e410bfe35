<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cdpm_twin</name>
  <version>0.1.0</version>
  <description>Digital twin of an 8-cable, 7-DOF cable-driven parallel manipulator with an
    adjustable platform (Lieskovsky 2020): inverse kinematics, self-collision and singularity
    safety gate, MCAP recording and replay.</description>
  <maintainer email="cdpm-twin@example.org">cdpm_twin developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every runtime dependency by its rosdep key (ros/rosdistro rosdep/python.yaml and
       jazzy/distribution.yaml, checked 2026-12). Versions: requirements.txt (the venv). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rmw_fastrtps_cpp</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <!-- pip keys of rosdep (installed by pip when rosdep resolves them) -->
  <exec_depend>mcap-ros2-support</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- pip only, no rosdep key: mcap (the MCAP reader/writer, PyPI `mcap`, a dependency of
       mcap-ros2-support, so the key above installs it too). The pinned versions come from
       requirements.txt: numba's kernel cache is keyed by its version, and the apt
       python3-numba of Ubuntu 24.04 is older than the 0.68 the kernels are tested with. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-psutil</test_depend>
  <test_depend>python-fcl-pip</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>ament_xmllint</test_depend>
  <test_depend>libxml2-utils</test_depend>  <!-- the xmllint program ament_xmllint runs -->
  <!-- no ament_copyright: it is not on PyPI; test/test_copyright.py checks the package's own
       header policy instead -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
