<?xml version="1.0"?>
<!-- The pup: a 12-dof quadruped of about 13.8 kg (base 6 kg + 4 legs of
     0.7 + 1.0 + 0.25 kg), sized like a small research quadruped.
     Per leg: hip abduction (x axis), hip flexion (y), knee (y).
     Only the base box and the feet (spheres) collide: shins and thighs
     touching the ground is rare on these terrains and every extra contact
     shape costs solver time (see docs/performance.md). -->
<robot name="pup">
  <link name="base">
    <inertial><origin xyz="0 0 0"/><mass value="6.0"/>
      <inertia ixx="0.0314" ixy="0" ixz="0" iyy="0.1085" iyz="0" izz="0.1254"/></inertial>
    <visual><geometry><box size="0.45 0.22 0.12"/></geometry></visual>
    <collision><geometry><box size="0.45 0.22 0.12"/></geometry></collision>
  </link>
  <joint name="fl_hip" type="revolute">
    <parent link="base"/><child link="fl_hip"/>
    <origin xyz="0.190 0.060 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.8" upper="0.8" effort="25" velocity="20"/>
  </joint>
  <link name="fl_hip">
    <inertial><origin xyz="0 0.040 0"/><mass value="0.7"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0005" iyz="0" izz="0.0005"/></inertial>
    <visual><origin xyz="0 0.040 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.04" length="0.08"/></geometry></visual>
  </link>
  <joint name="fl_thigh" type="revolute">
    <parent link="fl_hip"/><child link="fl_thigh"/>
    <origin xyz="0 0.080 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="3.0" effort="25" velocity="20"/>
  </joint>
  <link name="fl_thigh">
    <inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/>
      <inertia ixx="0.0035" ixy="0" ixz="0" iyy="0.0035" iyz="0" izz="0.0006"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><box size="0.04 0.03 0.2"/></geometry></visual>
  </link>
  <joint name="fl_calf" type="revolute">
    <parent link="fl_thigh"/><child link="fl_calf"/>
    <origin xyz="0 0 -0.2"/><axis xyz="0 1 0"/>
    <limit lower="-2.7" upper="-0.9" effort="35" velocity="20"/>
  </joint>
  <link name="fl_calf">
    <inertial><origin xyz="0 0 -0.1"/><mass value="0.25"/>
      <inertia ixx="0.0009" ixy="0" ixz="0" iyy="0.0009" iyz="0" izz="0.0001"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><box size="0.025 0.025 0.2"/></geometry></visual>
    <collision><origin xyz="0 0 -0.2"/><geometry><sphere radius="0.025"/></geometry></collision>
  </link>
  <joint name="fr_hip" type="revolute">
    <parent link="base"/><child link="fr_hip"/>
    <origin xyz="0.190 -0.060 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.8" upper="0.8" effort="25" velocity="20"/>
  </joint>
  <link name="fr_hip">
    <inertial><origin xyz="0 -0.040 0"/><mass value="0.7"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0005" iyz="0" izz="0.0005"/></inertial>
    <visual><origin xyz="0 -0.040 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.04" length="0.08"/></geometry></visual>
  </link>
  <joint name="fr_thigh" type="revolute">
    <parent link="fr_hip"/><child link="fr_thigh"/>
    <origin xyz="0 -0.080 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="3.0" effort="25" velocity="20"/>
  </joint>
  <link name="fr_thigh">
    <inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/>
      <inertia ixx="0.0035" ixy="0" ixz="0" iyy="0.0035" iyz="0" izz="0.0006"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><box size="0.04 0.03 0.2"/></geometry></visual>
  </link>
  <joint name="fr_calf" type="revolute">
    <parent link="fr_thigh"/><child link="fr_calf"/>
    <origin xyz="0 0 -0.2"/><axis xyz="0 1 0"/>
    <limit lower="-2.7" upper="-0.9" effort="35" velocity="20"/>
  </joint>
  <link name="fr_calf">
    <inertial><origin xyz="0 0 -0.1"/><mass value="0.25"/>
      <inertia ixx="0.0009" ixy="0" ixz="0" iyy="0.0009" iyz="0" izz="0.0001"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><box size="0.025 0.025 0.2"/></geometry></visual>
    <collision><origin xyz="0 0 -0.2"/><geometry><sphere radius="0.025"/></geometry></collision>
  </link>
  <joint name="rl_hip" type="revolute">
    <parent link="base"/><child link="rl_hip"/>
    <origin xyz="-0.190 0.060 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.8" upper="0.8" effort="25" velocity="20"/>
  </joint>
  <link name="rl_hip">
    <inertial><origin xyz="0 0.040 0"/><mass value="0.7"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0005" iyz="0" izz="0.0005"/></inertial>
    <visual><origin xyz="0 0.040 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.04" length="0.08"/></geometry></visual>
  </link>
  <joint name="rl_thigh" type="revolute">
    <parent link="rl_hip"/><child link="rl_thigh"/>
    <origin xyz="0 0.080 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="3.0" effort="25" velocity="20"/>
  </joint>
  <link name="rl_thigh">
    <inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/>
      <inertia ixx="0.0035" ixy="0" ixz="0" iyy="0.0035" iyz="0" izz="0.0006"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><box size="0.04 0.03 0.2"/></geometry></visual>
  </link>
  <joint name="rl_calf" type="revolute">
    <parent link="rl_thigh"/><child link="rl_calf"/>
    <origin xyz="0 0 -0.2"/><axis xyz="0 1 0"/>
    <limit lower="-2.7" upper="-0.9" effort="35" velocity="20"/>
  </joint>
  <link name="rl_calf">
    <inertial><origin xyz="0 0 -0.1"/><mass value="0.25"/>
      <inertia ixx="0.0009" ixy="0" ixz="0" iyy="0.0009" iyz="0" izz="0.0001"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><box size="0.025 0.025 0.2"/></geometry></visual>
    <collision><origin xyz="0 0 -0.2"/><geometry><sphere radius="0.025"/></geometry></collision>
  </link>
  <joint name="rr_hip" type="revolute">
    <parent link="base"/><child link="rr_hip"/>
    <origin xyz="-0.190 -0.060 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.8" upper="0.8" effort="25" velocity="20"/>
  </joint>
  <link name="rr_hip">
    <inertial><origin xyz="0 -0.040 0"/><mass value="0.7"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0005" iyz="0" izz="0.0005"/></inertial>
    <visual><origin xyz="0 -0.040 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.04" length="0.08"/></geometry></visual>
  </link>
  <joint name="rr_thigh" type="revolute">
    <parent link="rr_hip"/><child link="rr_thigh"/>
    <origin xyz="0 -0.080 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="3.0" effort="25" velocity="20"/>
  </joint>
  <link name="rr_thigh">
    <inertial><origin xyz="0 0 -0.05"/><mass value="1.0"/>
      <inertia ixx="0.0035" ixy="0" ixz="0" iyy="0.0035" iyz="0" izz="0.0006"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><box size="0.04 0.03 0.2"/></geometry></visual>
  </link>
  <joint name="rr_calf" type="revolute">
    <parent link="rr_thigh"/><child link="rr_calf"/>
    <origin xyz="0 0 -0.2"/><axis xyz="0 1 0"/>
    <limit lower="-2.7" upper="-0.9" effort="35" velocity="20"/>
  </joint>
  <link name="rr_calf">
    <inertial><origin xyz="0 0 -0.1"/><mass value="0.25"/>
      <inertia ixx="0.0009" ixy="0" ixz="0" iyy="0.0009" iyz="0" izz="0.0001"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><box size="0.025 0.025 0.2"/></geometry></visual>
    <collision><origin xyz="0 0 -0.2"/><geometry><sphere radius="0.025"/></geometry></collision>
  </link>
</robot>
