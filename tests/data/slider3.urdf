<?xml version="1.0"?>
<!-- Test robot (tests/data): a 3-joint arm in the x-z plane with a continuous shoulder about y,
     a prismatic slider along the first link and a revolute wrist about y. It exists so that
     continuous and prismatic joints go through generate -> build -> verify (tests/test_configs.py). -->
<robot name="slider3">
  <link name="base"/>
  <link name="link1">
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/>
      <mass value="2"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.03"/>
    </inertial>
  </link>
  <joint name="shoulder" type="continuous">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="200" velocity="5"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.15 0 0.01" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.0012" ixy="0" ixz="0.0001" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <joint name="slider" type="prismatic">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.2" upper="0.3" effort="300" velocity="1"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.12 0 0" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.0008" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/>
    </inertial>
  </link>
  <joint name="wrist" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="3.0" effort="100" velocity="5"/>
  </joint>
  <link name="tip"/>
  <joint name="tip_joint" type="fixed">
    <parent link="link3"/>
    <child link="tip"/>
    <origin xyz="0.25 0 0" rpy="0 0 0"/>
  </joint>
</robot>
