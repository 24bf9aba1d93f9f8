<?xml version="1.0"?>
<robot name="two_links">
  <link name="base">
    <collision><geometry><box size="0.1 0.1 0.02"/></geometry></collision>
    <inertial><mass value="0.5"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
  </link>
  <link name="finger">
    <collision><origin xyz="0 0 0.02"/><geometry><box size="0.02 0.02 0.04"/></geometry></collision>
  </link>
  <joint name="joint_0" type="revolute">
    <parent link="base"/><child link="finger"/>
    <origin xyz="0 0 0.01" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.47" upper="1.6" effort="0.7" velocity="6.28"/>
  </joint>
</robot>
