<?xml version="1.0"?>
<robot name="h7">
  <link name="waist">
    <inertial>
      <origin xyz="-0.01 0 0.22" rpy="0 0 0" />
      <mass value="23.5" />
      <inertia ixx="0.730066667" ixy="0" ixz="0" iyy="0.624316667" iyz="0" izz="0.295316667" />
    </inertial>
  </link>
  <link name="hip_l_yaw_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <mass value="0.8" />
      <inertia ixx="0.000666666667" ixy="0" ixz="0" iyy="0.000666666667" iyz="0" izz="0.000853333333" />
    </inertial>
  </link>
  <link name="hip_r_yaw_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <mass value="0.8" />
      <inertia ixx="0.000666666667" ixy="0" ixz="0" iyy="0.000666666667" iyz="0" izz="0.000853333333" />
    </inertial>
  </link>
  <link name="hip_l_roll_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <mass value="0.8" />
      <inertia ixx="0.000853333333" ixy="0" ixz="0" iyy="0.000853333333" iyz="0" izz="0.000853333333" />
    </inertial>
  </link>
  <link name="hip_r_roll_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <mass value="0.8" />
      <inertia ixx="0.000853333333" ixy="0" ixz="0" iyy="0.000853333333" iyz="0" izz="0.000853333333" />
    </inertial>
  </link>
  <link name="thigh_l">
    <inertial>
      <origin xyz="0 0 -0.13" rpy="0 0 0" />
      <mass value="4.2" />
      <inertia ixx="0.035735" ixy="0" ixz="0" iyy="0.035735" iyz="0" izz="0.00847" />
    </inertial>
  </link>
  <link name="thigh_r">
    <inertial>
      <origin xyz="0 0 -0.13" rpy="0 0 0" />
      <mass value="4.2" />
      <inertia ixx="0.035735" ixy="0" ixz="0" iyy="0.035735" iyz="0" izz="0.00847" />
    </inertial>
  </link>
  <link name="shank_l">
    <inertial>
      <origin xyz="0 0 -0.13" rpy="0 0 0" />
      <mass value="2.8" />
      <inertia ixx="0.02289" ixy="0" ixz="0" iyy="0.02289" iyz="0" izz="0.00378" />
    </inertial>
  </link>
  <link name="shank_r">
    <inertial>
      <origin xyz="0 0 -0.13" rpy="0 0 0" />
      <mass value="2.8" />
      <inertia ixx="0.02289" ixy="0" ixz="0" iyy="0.02289" iyz="0" izz="0.00378" />
    </inertial>
  </link>
  <link name="ankle_l_pitch_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <mass value="0.4" />
      <inertia ixx="0.00024" ixy="0" ixz="0" iyy="0.00024" iyz="0" izz="0.00024" />
    </inertial>
  </link>
  <link name="ankle_r_pitch_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <mass value="0.4" />
      <inertia ixx="0.00024" ixy="0" ixz="0" iyy="0.00024" iyz="0" izz="0.00024" />
    </inertial>
  </link>
  <link name="foot_l">
    <inertial>
      <origin xyz="0.03 0 -0.06" rpy="0 0 0" />
      <mass value="1" />
      <inertia ixx="0.00170833333" ixy="0" ixz="0" iyy="0.003975" iyz="0" izz="0.00508333333" />
    </inertial>
  </link>
  <link name="foot_r">
    <inertial>
      <origin xyz="0.03 0 -0.06" rpy="0 0 0" />
      <mass value="1" />
      <inertia ixx="0.00170833333" ixy="0" ixz="0" iyy="0.003975" iyz="0" izz="0.00508333333" />
    </inertial>
  </link>
  <link name="toe_l">
    <inertial>
      <origin xyz="0.025 0 0" rpy="0 0 0" />
      <mass value="0.2" />
      <inertia ixx="0.000288333333" ixy="0" ixz="0" iyy="4.83333333e-05" iyz="0" izz="0.000323333333" />
    </inertial>
  </link>
  <link name="toe_r">
    <inertial>
      <origin xyz="0.025 0 0" rpy="0 0 0" />
      <mass value="0.2" />
      <inertia ixx="0.000288333333" ixy="0" ixz="0" iyy="4.83333333e-05" iyz="0" izz="0.000323333333" />
    </inertial>
  </link>
  <link name="shoulder_l_pitch_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <mass value="0.5" />
      <inertia ixx="0.000408333333" ixy="0" ixz="0" iyy="0.000408333333" iyz="0" izz="0.000408333333" />
    </inertial>
  </link>
  <link name="shoulder_r_pitch_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <mass value="0.5" />
      <inertia ixx="0.000408333333" ixy="0" ixz="0" iyy="0.000408333333" iyz="0" izz="0.000408333333" />
    </inertial>
  </link>
  <link name="shoulder_l_roll_link">
    <inertial>
      <origin xyz="0 0 -0.03" rpy="0 0 0" />
      <mass value="0.5" />
      <inertia ixx="0.000408333333" ixy="0" ixz="0" iyy="0.000408333333" iyz="0" izz="0.000408333333" />
    </inertial>
  </link>
  <link name="shoulder_r_roll_link">
    <inertial>
      <origin xyz="0 0 -0.03" rpy="0 0 0" />
      <mass value="0.5" />
      <inertia ixx="0.000408333333" ixy="0" ixz="0" iyy="0.000408333333" iyz="0" izz="0.000408333333" />
    </inertial>
  </link>
  <link name="upper_arm_l">
    <inertial>
      <origin xyz="0 0 -0.11" rpy="0 0 0" />
      <mass value="1.5" />
      <inertia ixx="0.0086125" ixy="0" ixz="0" iyy="0.0086125" iyz="0" izz="0.0016" />
    </inertial>
  </link>
  <link name="upper_arm_r">
    <inertial>
      <origin xyz="0 0 -0.11" rpy="0 0 0" />
      <mass value="1.5" />
      <inertia ixx="0.0086125" ixy="0" ixz="0" iyy="0.0086125" iyz="0" izz="0.0016" />
    </inertial>
  </link>
  <link name="forearm_l">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0 0 0" />
      <mass value="1" />
      <inertia ixx="0.00444166667" ixy="0" ixz="0" iyy="0.00444166667" iyz="0" izz="0.000816666667" />
    </inertial>
  </link>
  <link name="forearm_r">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0 0 0" />
      <mass value="1" />
      <inertia ixx="0.00444166667" ixy="0" ixz="0" iyy="0.00444166667" iyz="0" izz="0.000816666667" />
    </inertial>
  </link>
  <link name="wrist_l_yaw_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <mass value="0.2" />
      <inertia ixx="6.83333333e-05" ixy="0" ixz="0" iyy="6.83333333e-05" iyz="0" izz="8.33333333e-05" />
    </inertial>
  </link>
  <link name="wrist_r_yaw_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <mass value="0.2" />
      <inertia ixx="6.83333333e-05" ixy="0" ixz="0" iyy="6.83333333e-05" iyz="0" izz="8.33333333e-05" />
    </inertial>
  </link>
  <link name="wrist_l_pitch_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <mass value="0.2" />
      <inertia ixx="6.83333333e-05" ixy="0" ixz="0" iyy="6.83333333e-05" iyz="0" izz="8.33333333e-05" />
    </inertial>
  </link>
  <link name="wrist_r_pitch_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <mass value="0.2" />
      <inertia ixx="6.83333333e-05" ixy="0" ixz="0" iyy="6.83333333e-05" iyz="0" izz="8.33333333e-05" />
    </inertial>
  </link>
  <link name="hand_l">
    <inertial>
      <origin xyz="0 0 -0.06" rpy="0 0 0" />
      <mass value="0.4" />
      <inertia ixx="0.00075" ixy="0" ixz="0" iyy="0.000533333333" iyz="0" izz="0.000323333333" />
    </inertial>
  </link>
  <link name="hand_r">
    <inertial>
      <origin xyz="0 0 -0.06" rpy="0 0 0" />
      <mass value="0.4" />
      <inertia ixx="0.00075" ixy="0" ixz="0" iyy="0.000533333333" iyz="0" izz="0.000323333333" />
    </inertial>
  </link>
  <link name="neck_yaw_link">
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0" />
      <mass value="0.5" />
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.0003" iyz="0" izz="0.0003" />
    </inertial>
  </link>
  <link name="head">
    <inertial>
      <origin xyz="0.02 0 0.135" rpy="0 0 0" />
      <mass value="2.6" />
      <inertia ixx="0.022815" ixy="0" ixz="0" iyy="0.0244616667" iyz="0" izz="0.0156866667" />
    </inertial>
  </link>
  <joint name="hip_l_yaw" type="revolute">
    <parent link="waist" />
    <child link="hip_l_yaw_link" />
    <origin xyz="0 0.09 0" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="-0.523598776" upper="0.785398163" velocity="5" effort="60" />
  </joint>
  <joint name="hip_r_yaw" type="revolute">
    <parent link="waist" />
    <child link="hip_r_yaw_link" />
    <origin xyz="0 -0.09 0" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="-0.785398163" upper="0.523598776" velocity="5" effort="60" />
  </joint>
  <joint name="hip_l_roll" type="revolute">
    <parent link="hip_l_yaw_link" />
    <child link="hip_l_roll_link" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="1 0 0" />
    <limit lower="-0.436332313" upper="0.785398163" velocity="5" effort="120" />
  </joint>
  <joint name="hip_r_roll" type="revolute">
    <parent link="hip_r_yaw_link" />
    <child link="hip_r_roll_link" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="1 0 0" />
    <limit lower="-0.785398163" upper="0.436332313" velocity="5" effort="120" />
  </joint>
  <joint name="hip_l_pitch" type="revolute">
    <parent link="hip_l_roll_link" />
    <child link="thigh_l" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-2.0943951" upper="0.523598776" velocity="6" effort="150" />
  </joint>
  <joint name="hip_r_pitch" type="revolute">
    <parent link="hip_r_roll_link" />
    <child link="thigh_r" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-2.0943951" upper="0.523598776" velocity="6" effort="150" />
  </joint>
  <joint name="knee_l_pitch" type="revolute">
    <parent link="thigh_l" />
    <child link="shank_l" />
    <origin xyz="0 0 -0.3" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="0" upper="2.44346095" velocity="7" effort="150" />
  </joint>
  <joint name="knee_r_pitch" type="revolute">
    <parent link="thigh_r" />
    <child link="shank_r" />
    <origin xyz="0 0 -0.3" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="0" upper="2.44346095" velocity="7" effort="150" />
  </joint>
  <joint name="ankle_l_pitch" type="revolute">
    <parent link="shank_l" />
    <child link="ankle_l_pitch_link" />
    <origin xyz="0 0 -0.3" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-1.04719755" upper="0.785398163" velocity="6" effort="120" />
  </joint>
  <joint name="ankle_r_pitch" type="revolute">
    <parent link="shank_r" />
    <child link="ankle_r_pitch_link" />
    <origin xyz="0 0 -0.3" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-1.04719755" upper="0.785398163" velocity="6" effort="120" />
  </joint>
  <joint name="ankle_l_roll" type="revolute">
    <parent link="ankle_l_pitch_link" />
    <child link="foot_l" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="1 0 0" />
    <limit lower="-0.523598776" upper="0.523598776" velocity="5" effort="80" />
  </joint>
  <joint name="ankle_r_roll" type="revolute">
    <parent link="ankle_r_pitch_link" />
    <child link="foot_r" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="1 0 0" />
    <limit lower="-0.523598776" upper="0.523598776" velocity="5" effort="80" />
  </joint>
  <joint name="toe_l_pitch" type="revolute">
    <parent link="foot_l" />
    <child link="toe_l" />
    <origin xyz="0.14 0 -0.09" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-1.04719755" upper="0.174532925" velocity="6" effort="40" />
  </joint>
  <joint name="toe_r_pitch" type="revolute">
    <parent link="foot_r" />
    <child link="toe_r" />
    <origin xyz="0.14 0 -0.09" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-1.04719755" upper="0.174532925" velocity="6" effort="40" />
  </joint>
  <joint name="shoulder_l_pitch" type="revolute">
    <parent link="waist" />
    <child link="shoulder_l_pitch_link" />
    <origin xyz="0 0.2 0.44" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-3.14159265" upper="1.04719755" velocity="4" effort="40" />
  </joint>
  <joint name="shoulder_r_pitch" type="revolute">
    <parent link="waist" />
    <child link="shoulder_r_pitch_link" />
    <origin xyz="0 -0.2 0.44" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-3.14159265" upper="1.04719755" velocity="4" effort="40" />
  </joint>
  <joint name="shoulder_l_roll" type="revolute">
    <parent link="shoulder_l_pitch_link" />
    <child link="shoulder_l_roll_link" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="1 0 0" />
    <limit lower="-0.174532925" upper="2.61799388" velocity="4" effort="40" />
  </joint>
  <joint name="shoulder_r_roll" type="revolute">
    <parent link="shoulder_r_pitch_link" />
    <child link="shoulder_r_roll_link" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="1 0 0" />
    <limit lower="-2.61799388" upper="0.174532925" velocity="4" effort="40" />
  </joint>
  <joint name="shoulder_l_yaw" type="revolute">
    <parent link="shoulder_l_roll_link" />
    <child link="upper_arm_l" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="-1.57079633" upper="1.57079633" velocity="4" effort="20" />
  </joint>
  <joint name="shoulder_r_yaw" type="revolute">
    <parent link="shoulder_r_roll_link" />
    <child link="upper_arm_r" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="-1.57079633" upper="1.57079633" velocity="4" effort="20" />
  </joint>
  <joint name="elbow_l_pitch" type="revolute">
    <parent link="upper_arm_l" />
    <child link="forearm_l" />
    <origin xyz="0 0 -0.25" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-2.44346095" upper="0" velocity="4" effort="20" />
  </joint>
  <joint name="elbow_r_pitch" type="revolute">
    <parent link="upper_arm_r" />
    <child link="forearm_r" />
    <origin xyz="0 0 -0.25" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-2.44346095" upper="0" velocity="4" effort="20" />
  </joint>
  <joint name="wrist_l_yaw" type="revolute">
    <parent link="forearm_l" />
    <child link="wrist_l_yaw_link" />
    <origin xyz="0 0 -0.22" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="-1.57079633" upper="1.57079633" velocity="4" effort="5" />
  </joint>
  <joint name="wrist_r_yaw" type="revolute">
    <parent link="forearm_r" />
    <child link="wrist_r_yaw_link" />
    <origin xyz="0 0 -0.22" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="-1.57079633" upper="1.57079633" velocity="4" effort="5" />
  </joint>
  <joint name="wrist_l_pitch" type="revolute">
    <parent link="wrist_l_yaw_link" />
    <child link="wrist_l_pitch_link" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-1.22173048" upper="1.22173048" velocity="4" effort="5" />
  </joint>
  <joint name="wrist_r_pitch" type="revolute">
    <parent link="wrist_r_yaw_link" />
    <child link="wrist_r_pitch_link" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-1.22173048" upper="1.22173048" velocity="4" effort="5" />
  </joint>
  <joint name="wrist_l_roll" type="revolute">
    <parent link="wrist_l_pitch_link" />
    <child link="hand_l" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="1 0 0" />
    <limit lower="-1.04719755" upper="1.04719755" velocity="4" effort="5" />
  </joint>
  <joint name="wrist_r_roll" type="revolute">
    <parent link="wrist_r_pitch_link" />
    <child link="hand_r" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="1 0 0" />
    <limit lower="-1.04719755" upper="1.04719755" velocity="4" effort="5" />
  </joint>
  <joint name="neck_yaw" type="revolute">
    <parent link="waist" />
    <child link="neck_yaw_link" />
    <origin xyz="0 0 0.51" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="-1.22173048" upper="1.22173048" velocity="3" effort="10" />
  </joint>
  <joint name="neck_pitch" type="revolute">
    <parent link="neck_yaw_link" />
    <child link="head" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-0.523598776" upper="0.785398163" velocity="3" effort="10" />
  </joint>
  <link name="foot_l_heel" />
  <joint name="foot_l_heel_fixed" type="fixed">
    <parent link="foot_l" />
    <child link="foot_l_heel" />
    <origin xyz="-0.08 0 -0.09" rpy="0 0 0" />
  </joint>
  <link name="foot_r_heel" />
  <joint name="foot_r_heel_fixed" type="fixed">
    <parent link="foot_r" />
    <child link="foot_r_heel" />
    <origin xyz="-0.08 0 -0.09" rpy="0 0 0" />
  </joint>
  <link name="foot_l_toe" />
  <joint name="foot_l_toe_fixed" type="fixed">
    <parent link="toe_l" />
    <child link="foot_l_toe" />
    <origin xyz="0.05 0 0" rpy="0 0 0" />
  </joint>
  <link name="foot_r_toe" />
  <joint name="foot_r_toe_fixed" type="fixed">
    <parent link="toe_r" />
    <child link="foot_r_toe" />
    <origin xyz="0.05 0 0" rpy="0 0 0" />
  </joint>
</robot>
