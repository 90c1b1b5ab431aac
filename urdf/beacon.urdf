<?xml version="1.0"?>
<!-- A landmark "beacon": the P3-DX of p3dx.urdf (same links, same numbers) carrying a drum that
     other robots' LIDARs tell apart from a robot. A mast on the VLP-16 holds a drum of radius 0.4 m
     from 0.40 m to 0.80 m above the ground: above every ray of its own LIDAR (its lowest-reaching
     upward ray at the drum's rim is at 0.275 + 0.4 tan 15 deg = 0.382 m) and above the robots' tops
     (0.309 m), so it neither blinds its own sensor nor touches a robot; urdf/README.md. Only
     landmarks (fixed bases) use it; SI units. -->
<robot name="beacon">
  <link name="base_link">
    <inertial>
      <origin xyz="-0.05 0 0" rpy="0 0 0"/>
      <mass value="9.0"/>
      <inertia ixx="0.0866" ixy="0" ixz="0" iyy="0.1788" iyz="0" izz="0.2183"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.051" rpy="0 0 0"/>
      <geometry><box size="0.455 0.29 0.177"/></geometry>
      <material name="red"><color rgba="0.8 0.1 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.051" rpy="0 0 0"/>
      <geometry><box size="0.455 0.29 0.177"/></geometry>
    </collision>
  </link>

  <link name="left_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.0012" ixy="0" ixz="0" iyy="0.0012" iyz="0" izz="0.0024"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.0975" length="0.037"/></geometry>
      <material name="black"><color rgba="0.1 0.1 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><mesh filename="meshes/wheel.obj"/></geometry>
    </collision>
  </link>
  <joint name="left_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="left_wheel"/>
    <origin xyz="0 0.1655 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <link name="right_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.0012" ixy="0" ixz="0" iyy="0.0012" iyz="0" izz="0.0024"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.0975" length="0.037"/></geometry>
      <material name="black"><color rgba="0.1 0.1 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><mesh filename="meshes/wheel.obj"/></geometry>
    </collision>
  </link>
  <joint name="right_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="right_wheel"/>
    <origin xyz="0 -0.1655 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <link name="caster">
    <contact>
      <lateral_friction value="0.02"/>
      <rolling_friction value="0.0"/>
      <spinning_friction value="0.0"/>
    </contact>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.00006" ixy="0" ixz="0" iyy="0.00006" iyz="0" izz="0.00006"/>
    </inertial>
    <visual>
      <geometry><sphere radius="0.04"/></geometry>
      <material name="grey"><color rgba="0.5 0.5 0.5 1"/></material>
    </visual>
    <collision>
      <geometry><sphere radius="0.04"/></geometry>
    </collision>
  </link>
  <joint name="caster_joint" type="fixed">
    <parent link="base_link"/>
    <child link="caster"/>
    <origin xyz="-0.19 0 -0.0575" rpy="0 0 0"/>
  </joint>

  <link name="velodyne">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.83"/>
      <inertia ixx="0.0009" ixy="0" ixz="0" iyy="0.0009" iyz="0" izz="0.0011"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.0516" length="0.0717"/></geometry>
      <material name="darkgrey"><color rgba="0.25 0.25 0.25 1"/></material>
    </visual>
    <collision>
      <geometry><mesh filename="meshes/vlp16.obj"/></geometry>
    </collision>
  </link>
  <joint name="velodyne_joint" type="fixed">
    <parent link="base_link"/>
    <child link="velodyne"/>
    <origin xyz="0 0 0.17535" rpy="0 0 0"/>
  </joint>

  <link name="mast">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.02" length="0.0913"/></geometry>
      <material name="grey"><color rgba="0.5 0.5 0.5 1"/></material>
    </visual>
    <collision>
      <geometry><cylinder radius="0.02" length="0.0913"/></geometry>
    </collision>
  </link>
  <joint name="mast_joint" type="fixed">
    <parent link="velodyne"/>
    <child link="mast"/>
    <origin xyz="0 0 0.08150" rpy="0 0 0"/>
  </joint>

  <link name="drum">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.107" ixy="0" ixz="0" iyy="0.107" iyz="0" izz="0.16"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.4" length="0.4"/></geometry>
      <material name="yellow"><color rgba="0.95 0.8 0.1 1"/></material>
    </visual>
    <collision>
      <geometry><cylinder radius="0.4" length="0.4"/></geometry>
    </collision>
  </link>
  <joint name="drum_joint" type="fixed">
    <parent link="mast"/>
    <child link="drum"/>
    <origin xyz="0 0 0.24565" rpy="0 0 0"/>
  </joint>
</robot>
