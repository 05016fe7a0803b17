<?xml version="1.0"?>
<!-- One rigid body (a 0.3 x 0.2 x 0.1 m box of 2 kg) with a 6-DOF root chain from the mocap world:
     three prismatic joints (x, y, z) then three revolute joints (z, y, x Euler angles). -->
<robot name="rigid_body">
  <link name="world"/>
  <link name="root_tx_link"/>
  <link name="root_ty_link"/>
  <link name="root_tz_link"/>
  <link name="root_rz_link"/>
  <link name="root_ry_link"/>
  <link name="body">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.00833" ixy="0" ixz="0" iyy="0.01667" iyz="0" izz="0.02167"/>
    </inertial>
  </link>
  <joint name="root_tx" type="prismatic">
    <parent link="world"/><child link="root_tx_link"/><axis xyz="1 0 0"/>
    <limit lower="-100" upper="100" effort="1e6" velocity="100"/>
  </joint>
  <joint name="root_ty" type="prismatic">
    <parent link="root_tx_link"/><child link="root_ty_link"/><axis xyz="0 1 0"/>
    <limit lower="-100" upper="100" effort="1e6" velocity="100"/>
  </joint>
  <joint name="root_tz" type="prismatic">
    <parent link="root_ty_link"/><child link="root_tz_link"/><axis xyz="0 0 1"/>
    <limit lower="-100" upper="100" effort="1e6" velocity="100"/>
  </joint>
  <joint name="root_rz" type="continuous">
    <parent link="root_tz_link"/><child link="root_rz_link"/><axis xyz="0 0 1"/>
  </joint>
  <joint name="root_ry" type="revolute">
    <parent link="root_rz_link"/><child link="root_ry_link"/><axis xyz="0 1 0"/>
    <limit lower="-3.1416" upper="3.1416" effort="1e6" velocity="100"/>
  </joint>
  <joint name="root_rx" type="continuous">
    <parent link="root_ry_link"/><child link="body"/><axis xyz="1 0 0"/>
  </joint>
</robot>
