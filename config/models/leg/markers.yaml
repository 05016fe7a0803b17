# Right-leg model, marker set: first generated from the full_body template (75 kg, 1.75 m,
# right leg only), now an ordinary file-based model: edit freely.
# LABEL: {segment: LINK, position_m: [x, y, z]} in the segment frame (m).
LASI: {segment: pelvis, position_m: [0.04655, 0.1225, 0.0735]}
RASI: {segment: pelvis, position_m: [0.04655, -0.1225, 0.0735]}
LPSI: {segment: pelvis, position_m: [-0.11095, 0.04375, 0.09975]}
RPSI: {segment: pelvis, position_m: [-0.11095, -0.04375, 0.09975]}
RTHI: {segment: r_thigh, position_m: [0.0, -0.07875, -0.187685]}
RKNE: {segment: r_thigh, position_m: [0.0, -0.056, -0.417079]}
RKNM: {segment: r_thigh, position_m: [0.0, 0.056, -0.417079]}
RTIB: {segment: r_shank, position_m: [0.0, -0.0665, -0.171494]}
RANK: {segment: r_shank, position_m: [-0.00875, -0.0385, -0.428736]}
RMED: {segment: r_shank, position_m: [0.00875, 0.035, -0.418236]}
RHEE: {segment: r_foot, position_m: [-0.064076, 0.0, -0.03675]}
RTOE: {segment: r_foot, position_m: [0.129717, 0.0, -0.0385]}
RMT5: {segment: r_foot, position_m: [0.108962, -0.0525, -0.04725]}
