<?xml version="1.0"?>
<!-- Differential-drive robot shaped after the Pioneer P3-DX, with a Velodyne VLP-16 on top.
     Frame: base_link origin on the wheel axle, midway between the wheels; x forward, y left, z up.
     Every number is in SI units; urdf/README.md gives each parameter and its source. -->
<robot name="p3dx">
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
</robot>
