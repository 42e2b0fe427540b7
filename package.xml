<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>inertial_odometry</name>
  <version>0.1.0</version>
  <description>
    Pedestrian inertial odometry from a smartphone-class IMU: subscribes sensor_msgs/Imu,
    publishes nav_msgs/Odometry, nav_msgs/Path and /diagnostics; replays and scores MCAP bags.
  </description>
  <!-- .invalid (RFC 2606): the schema wants an address, and the project has none to give. -->
  <maintainer email="maintainers@inertial-odometry.invalid">inertial_odometry maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- The node speaks DDS through its own Rust crates (ros2-client, RustDDS): it links no ROS
       library and needs no ROS package at build or run time. colcon-ros-cargo builds it with
       cargo-ament-build (docs/colcon.md). OpenSSL is for DDS Security (SROS2). -->
  <build_depend>libssl-dev</build_depend>
  <exec_depend>openssl</exec_depend>
  <export>
    <build_type>ament_cargo</build_type>
  </export>
</package>
