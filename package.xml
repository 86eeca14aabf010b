<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>satphase</name>
  <version>0.1.0</version>
  <description>Attitude prediction and generalized Montgomery phase for self-deforming spinning spacecraft, with MCAP recording and deterministic replay.</description>
  <maintainer email="satphase@example.com">satphase developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- satphase report (figures, Agg backend) and the command line's progress bars. -->
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- mcap is not packaged by rosdep on every distro: pip install mcap (see README). -->
  <!-- satphase batch only: rosdep's python.yaml has no key for dask or distributed
       (neither python3-dask nor python3-distributed, nor -pip variants): pip install
       dask==2026.8.0 distributed==2026.8.0 (see README, "Fleet replay"), which brings
       their own dependencies pinned in requirements.txt. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
