# Right-leg model, IMU set: first generated from the full_body template (75 kg, 1.75 m,
# right leg only), now an ordinary file-based model: edit freely.
# NAME: pose of the IMU frame in its segment frame; cluster: case markers in the IMU frame.
pelvis_imu:
  segment: pelvis
  position_m: [-0.1197, 0.0, 0.0525]
  orientation_xyzw: [0.0, -0.707106781, 0.0, 0.707106781]
  frame_id: pelvis_imu
  cluster:
    pelvis_imu_c1: [0.03, 0.0, 0.01]
    pelvis_imu_c2: [0.0, 0.03, 0.01]
    pelvis_imu_c3: [-0.03, -0.02, 0.01]
r_thigh_imu:
  segment: r_thigh
  position_m: [0.055685, -0.055685, -0.145978]
  orientation_xyzw: [0.653281482, -0.27059805, 0.653281482, 0.27059805]
  frame_id: r_thigh_imu
  cluster:
    r_thigh_imu_c1: [0.03, 0.0, 0.01]
    r_thigh_imu_c2: [0.0, 0.03, 0.01]
    r_thigh_imu_c3: [-0.03, -0.02, 0.01]
r_shank_imu:
  segment: r_shank
  position_m: [0.034648, 0.034648, -0.128621]
  orientation_xyzw: [-0.27059805, 0.653281482, 0.27059805, 0.653281482]
  frame_id: r_shank_imu
  cluster:
    r_shank_imu_c1: [0.03, 0.0, 0.01]
    r_shank_imu_c2: [0.0, 0.03, 0.01]
    r_shank_imu_c3: [-0.03, -0.02, 0.01]
r_foot_imu:
  segment: r_foot
  position_m: [0.064859, -0.00875, -0.014]
  orientation_xyzw: [0.097194398, 0.163750888, 0.016214533, 0.981568125]
  frame_id: r_foot_imu
  cluster:
    r_foot_imu_c1: [0.03, 0.0, 0.01]
    r_foot_imu_c2: [0.0, 0.03, 0.01]
    r_foot_imu_c3: [-0.03, -0.02, 0.01]
