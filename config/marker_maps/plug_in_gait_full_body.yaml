# Marker map of the project's own Plug-in-Gait-like set (biomech_ekf/model/full_body.py, 47 markers),
# for `biomech-ekf scale STATIC_BAG --markers config/marker_maps/plug_in_gait_full_body.yaml --mass KG`.
#
# markers: LABEL -> segment of the full-body template (every one is placed from the static pose).
# landmarks: ROLE -> LABEL, the joint centres and segment frames (see biomech_ekf/lab_import/scaling.py).
name: plug_in_gait_full_body
# Bell, Pedersen & Brand (1990): the template builds its hip centres with it. For real subjects
# Harrington et al. (2007) is the better-validated choice: hip_regression: harrington2007.
hip_regression: bell1990
# The template's PSIS markers sit 9.46 deg (atan(0.015/0.09)) above the frame its Bell offsets are
# given in (its standing pelvis frame); a real subject's regression frame is the ASIS-PSIS plane: 0.
hip_regression_tilt_deg: 9.462322208025617
markers:
  LFHD: head
  RFHD: head
  LBHD: head
  RBHD: head
  C7: torso
  T10: torso
  CLAV: torso
  STRN: torso
  RBAK: torso
  LSHO: torso
  RSHO: torso
  LUPA: l_upper_arm
  LELB: l_upper_arm
  LELM: l_upper_arm
  RUPA: r_upper_arm
  RELB: r_upper_arm
  RELM: r_upper_arm
  LFRM: l_forearm
  LWRA: l_forearm
  LWRB: l_forearm
  LFIN: l_forearm
  RFRM: r_forearm
  RWRA: r_forearm
  RWRB: r_forearm
  RFIN: r_forearm
  LASI: pelvis
  RASI: pelvis
  LPSI: pelvis
  RPSI: pelvis
  LTHI: l_thigh
  LKNE: l_thigh
  LKNM: l_thigh
  RTHI: r_thigh
  RKNE: r_thigh
  RKNM: r_thigh
  LTIB: l_shank
  LANK: l_shank
  LMED: l_shank
  RTIB: r_shank
  RANK: r_shank
  RMED: r_shank
  LHEE: l_foot
  LTOE: l_foot
  LMT5: l_foot
  RHEE: r_foot
  RTOE: r_foot
  RMT5: r_foot
landmarks:
  r_asis: RASI
  l_asis: LASI
  r_psis: RPSI
  l_psis: LPSI
  r_knee_lateral: RKNE
  r_knee_medial: RKNM
  l_knee_lateral: LKNE
  l_knee_medial: LKNM
  r_ankle_lateral: RANK
  r_ankle_medial: RMED
  l_ankle_lateral: LANK
  l_ankle_medial: LMED
  r_heel: RHEE
  r_toe: RTOE
  l_heel: LHEE
  l_toe: LTOE
  r_acromion: RSHO
  l_acromion: LSHO
  r_elbow_lateral: RELB
  r_elbow_medial: RELM
  l_elbow_lateral: LELB
  l_elbow_medial: LELM
  r_wrist_radial: RWRA
  r_wrist_ulnar: RWRB
  l_wrist_radial: LWRA
  l_wrist_ulnar: LWRB
  head_left: LFHD
  head_right: RFHD
