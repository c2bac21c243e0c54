<?xml version="1.0"?>
<!-- Test fixture for exo_hil.control: a 3-link serial revolute arm with
     non-trivial joint origins (rpy), mixed axes, offset COMs and full inertia
     tensors (including products of inertia and rotated inertial frames). -->
<robot name="three_link_test">
  <link name="base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="5.0"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/>
    </inertial>
  </link>
  <link name="upper">
    <inertial>
      <origin xyz="0.02 -0.01 -0.14" rpy="0.1 -0.2 0.3"/>
      <mass value="2.1"/>
      <inertia ixx="0.015" ixy="0.0012" ixz="-0.0008" iyy="0.014" iyz="0.0005" izz="0.0031"/>
    </inertial>
  </link>
  <link name="fore">
    <inertial>
      <origin xyz="0.01 0.015 -0.12" rpy="0 0.15 0"/>
      <mass value="1.3"/>
      <inertia ixx="0.0071" ixy="-0.0004" ixz="0.0003" iyy="0.0068" iyz="-0.0002" izz="0.0012"/>
    </inertial>
  </link>
  <link name="hand">
    <inertial>
      <origin xyz="0.0 0.01 -0.06" rpy="0 0 0"/>
      <mass value="0.45"/>
      <inertia ixx="0.0009" ixy="0.0001" ixz="0" iyy="0.0008" iyz="0.00005" izz="0.0004"/>
    </inertial>
  </link>
  <link name="tool"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/>
    <child link="upper"/>
    <origin xyz="0.0 0.1 0.3" rpy="0.2 0 0.1"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="50" velocity="5"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="upper"/>
    <child link="fore"/>
    <origin xyz="0.01 0.0 -0.29" rpy="0 0.3 -0.2"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" effort="50" velocity="5"/>
  </joint>
  <joint name="wrist" type="revolute">
    <parent link="fore"/>
    <child link="hand"/>
    <origin xyz="0 0.02 -0.25" rpy="-0.1 0 0.25"/>
    <axis xyz="0 0.6 0.8"/>
    <limit lower="-3" upper="3" effort="20" velocity="5"/>
  </joint>
  <joint name="tool_mount" type="fixed">
    <parent link="hand"/>
    <child link="tool"/>
    <origin xyz="0 0 -0.1" rpy="0 0 0"/>
  </joint>
</robot>
