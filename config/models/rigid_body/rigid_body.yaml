# A single rigid body: the smallest model, used by the BROAD benchmark and the tests.
name: rigid_body
urdf: rigid_body.urdf
markers:
  RB1: {segment: body, position_m: [0.15, 0.10, 0.05]}
  RB2: {segment: body, position_m: [-0.15, 0.10, 0.05]}
  RB3: {segment: body, position_m: [-0.15, -0.10, 0.05]}
  RB4: {segment: body, position_m: [0.15, -0.10, -0.05]}
imus:
  body_imu:
    segment: body
    position_m: [0.02, -0.03, 0.05]
    orientation_xyzw: [0.0, 0.0, 0.38268343, 0.92387953]
    frame_id: body_imu
    cluster:
      body_imu_c1: [0.03, 0.0, 0.01]
      body_imu_c2: [0.0, 0.03, 0.01]
      body_imu_c3: [-0.03, -0.02, 0.01]
