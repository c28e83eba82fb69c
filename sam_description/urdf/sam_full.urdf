<?xml version="1.0"?>
<!-- SAM full model. GENERATED from sam.yaml by the sam_description.urdf module (write mode):
     edit the yaml, not this file. Units: m, kg, rad, N m. -->
<robot name="sam_full">
  <!-- crane jib tip O (frame `world`, z up) -->
  <link name="world">
  </link>
  <!-- pendulum at O: roll then pitch; yaw held by the propellers (damping: assumption) -->
  <joint name="crane_roll" type="revolute">
    <parent link="world"/>
    <child link="crane_roll_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="0" velocity="10"/>
    <dynamics damping="20"/>
  </joint>
  <link name="crane_roll_link">
  </link>
  <joint name="crane_pitch" type="revolute">
    <parent link="crane_roll_link"/>
    <child link="chain"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="0" velocity="10"/>
    <dynamics damping="20"/>
  </joint>
  <link name="chain">
  </link>
  <!-- chain l1 = crane.chain_length (assumption) -->
  <joint name="chain_end" type="fixed">
    <parent link="chain"/>
    <child link="hook_body"/>
    <origin xyz="0 0 -2" rpy="0 0 0"/>
  </joint>
  <!-- hook mass m1 = crane.hook_mass at A (assumption) -->
  <link name="hook_body">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="5"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0005" iyz="0" izz="0.0005"/>
    </inertial>
  </link>
  <!-- platform pendulum about A: roll then pitch (damping: assumption) -->
  <joint name="hook_roll" type="revolute">
    <parent link="hook_body"/>
    <child link="hook_roll_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="0" velocity="10"/>
    <dynamics damping="20"/>
  </joint>
  <link name="hook_roll_link">
  </link>
  <joint name="hook_pitch" type="revolute">
    <parent link="hook_roll_link"/>
    <child link="rigging"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="0" velocity="10"/>
    <dynamics damping="20"/>
  </joint>
  <!-- frame of the rigid cable tripod at A, turning with the platform -->
  <link name="rigging">
  </link>
  <!-- platform translation x_p relative to A (limits: platform.workspace_*, sam.yaml) -->
  <joint name="platform_x" type="prismatic">
    <parent link="rigging"/>
    <child link="platform_x_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.4" upper="0.4" effort="1000" velocity="0.25"/>
  </joint>
  <link name="platform_x_link">
  </link>
  <joint name="platform_y" type="prismatic">
    <parent link="platform_x_link"/>
    <child link="platform_y_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.4" upper="0.4" effort="1000" velocity="0.25"/>
  </joint>
  <link name="platform_y_link">
  </link>
  <joint name="platform_z" type="prismatic">
    <parent link="platform_y_link"/>
    <child link="platform"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.25" upper="-0.45" effort="1000" velocity="0.25"/>
  </joint>
  <!-- platform C: mass/size from sam.yaml platform.* (assumption) -->
  <link name="platform">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="25"/>
      <inertia ixx="1.463541667" ixy="0" ixz="0" iyy="1.463541667" iyz="0" izz="2.666666667"/>
    </inertial>
  </link>
  <!-- arm mount D, arm hanging below the platform (sam.yaml platform.arm_mount_*) -->
  <joint name="arm_mount" type="fixed">
    <parent link="platform"/>
    <child link="arm_base"/>
    <origin xyz="0 0 -0.125" rpy="3.141592653589793 0 0"/>
  </joint>
  <!-- LWR 4 base: CentroEPiaggio/kuka-lwr lwr_description kuka_lwr.urdf.xacro (base_link, 2 kg) -->
  <link name="arm_base">
    <inertial>
      <origin xyz="0 0 0.055" rpy="0 0 0"/>
      <mass value="2"/>
      <inertia ixx="0.004416666667" ixy="0" ixz="0" iyy="0.004416666667" iyz="0" izz="0.0048"/>
    </inertial>
  </link>
  <!-- CentroEPiaggio/kuka-lwr lwr_description kuka_lwr.urdf.xacro: offset, axis and limits of joint 1 -->
  <joint name="lwr_joint_1" type="revolute">
    <parent link="arm_base"/>
    <child link="lwr_link_1"/>
    <origin xyz="0 0 0.11" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967059728" upper="2.967059728" effort="176" velocity="1.919862177"/>
  </joint>
  <!-- mass 2.35 kg (sam.yaml arm.link_masses), box inertia (arm.link_boxes) -->
  <link name="lwr_link_1">
    <inertial>
      <origin xyz="0 -0.06 0.13" rpy="0 0 0"/>
      <mass value="2.35"/>
      <inertia ixx="0.01394333333" ixy="0" ixz="0" iyy="0.01605833333" iyz="0" izz="0.003525"/>
    </inertial>
  </link>
  <!-- CentroEPiaggio/kuka-lwr lwr_description kuka_lwr.urdf.xacro: offset, axis and limits of joint 2 -->
  <joint name="lwr_joint_2" type="revolute">
    <parent link="lwr_link_1"/>
    <child link="lwr_link_2"/>
    <origin xyz="0 0 0.2005" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.094395102" upper="2.094395102" effort="176" velocity="1.919862177"/>
  </joint>
  <!-- mass 2.35 kg (sam.yaml arm.link_masses), box inertia (arm.link_boxes) -->
  <link name="lwr_link_2">
    <inertial>
      <origin xyz="0 0.06 0.07" rpy="0 0 0"/>
      <mass value="2.35"/>
      <inertia ixx="0.01394333333" ixy="0" ixz="0" iyy="0.01605833333" iyz="0" izz="0.003525"/>
    </inertial>
  </link>
  <!-- CentroEPiaggio/kuka-lwr lwr_description kuka_lwr.urdf.xacro: offset, axis and limits of joint 3 -->
  <joint name="lwr_joint_3" type="revolute">
    <parent link="lwr_link_2"/>
    <child link="lwr_link_3"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967059728" upper="2.967059728" effort="100" velocity="2.234021443"/>
  </joint>
  <!-- mass 2.35 kg (sam.yaml arm.link_masses), box inertia (arm.link_boxes) -->
  <link name="lwr_link_3">
    <inertial>
      <origin xyz="0 0.06 0.13" rpy="0 0 0"/>
      <mass value="2.35"/>
      <inertia ixx="0.01394333333" ixy="0" ixz="0" iyy="0.01605833333" iyz="0" izz="0.003525"/>
    </inertial>
  </link>
  <!-- CentroEPiaggio/kuka-lwr lwr_description kuka_lwr.urdf.xacro: offset, axis and limits of joint 4 -->
  <joint name="lwr_joint_4" type="revolute">
    <parent link="lwr_link_3"/>
    <child link="lwr_link_4"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094395102" upper="2.094395102" effort="100" velocity="2.234021443"/>
  </joint>
  <!-- mass 2.35 kg (sam.yaml arm.link_masses), box inertia (arm.link_boxes) -->
  <link name="lwr_link_4">
    <inertial>
      <origin xyz="0 -0.06 0.07" rpy="0 0 0"/>
      <mass value="2.35"/>
      <inertia ixx="0.01394333333" ixy="0" ixz="0" iyy="0.01605833333" iyz="0" izz="0.003525"/>
    </inertial>
  </link>
  <!-- CentroEPiaggio/kuka-lwr lwr_description kuka_lwr.urdf.xacro: offset, axis and limits of joint 5 -->
  <joint name="lwr_joint_5" type="revolute">
    <parent link="lwr_link_4"/>
    <child link="lwr_link_5"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967059728" upper="2.967059728" effort="100" velocity="3.560471674"/>
  </joint>
  <!-- mass 2.35 kg (sam.yaml arm.link_masses), box inertia (arm.link_boxes) -->
  <link name="lwr_link_5">
    <inertial>
      <origin xyz="0 0 0.124" rpy="0 0 0"/>
      <mass value="2.35"/>
      <inertia ixx="0.01274953333" ixy="0" ixz="0" iyy="0.01486453333" iyz="0" izz="0.003525"/>
    </inertial>
  </link>
  <!-- CentroEPiaggio/kuka-lwr lwr_description kuka_lwr.urdf.xacro: offset, axis and limits of joint 6 -->
  <joint name="lwr_joint_6" type="revolute">
    <parent link="lwr_link_5"/>
    <child link="lwr_link_6"/>
    <origin xyz="0 0 0.19" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.094395102" upper="2.094395102" effort="38" velocity="3.211405824"/>
  </joint>
  <!-- mass 1.1 kg (sam.yaml arm.link_masses), box inertia (arm.link_boxes) -->
  <link name="lwr_link_6">
    <inertial>
      <origin xyz="0 0 0.0625" rpy="0 0 0"/>
      <mass value="1.1"/>
      <inertia ixx="0.002864583333" ixy="0" ixz="0" iyy="0.002864583333" iyz="0" izz="0.002864583333"/>
    </inertial>
  </link>
  <!-- CentroEPiaggio/kuka-lwr lwr_description kuka_lwr.urdf.xacro: offset, axis and limits of joint 7 -->
  <joint name="lwr_joint_7" type="revolute">
    <parent link="lwr_link_6"/>
    <child link="lwr_link_7"/>
    <origin xyz="0 0 0.078" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967059728" upper="2.967059728" effort="38" velocity="3.211405824"/>
  </joint>
  <!-- mass 0.25 kg (sam.yaml arm.link_masses), box inertia (arm.link_boxes) -->
  <link name="lwr_link_7">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="0.0001854166667" ixy="0" ixz="0" iyy="0.0001854166667" iyz="0" izz="0.0002666666667"/>
    </inertial>
  </link>
  <!-- TCP: arm.tool_length beyond the flange (assumption); the gripper mass rides on ee -->
  <joint name="ee_joint" type="fixed">
    <parent link="lwr_link_7"/>
    <child link="ee"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
  </joint>
  <!-- end effector frame `ee` (gripper mass arm.tool_mass at arm.tool_com: assumption) -->
  <link name="ee">
    <inertial>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="5e-05" ixy="0" ixz="0" iyy="5e-05" iyz="0" izz="5e-05"/>
    </inertial>
  </link>
</robot>
