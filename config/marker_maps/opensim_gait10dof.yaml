# Marker map of OpenSim's Gait10dof18musc example set (subject01_static.trc / subject01_walk.trc:
# 49 markers in the static trial, 41 in the walk, which lacks the knee and ankle landmarks).
# `biomech-ekf scale STATIC_BAG --markers config/marker_maps/opensim_gait10dof.yaml --mass 72.6`.
#
# markers: LABEL -> segment of the full-body template; landmarks: ROLE -> LABEL
# (see biomech_ekf/lab_import/scaling.py). Segments as in subject01.osim: knee markers on the thigh,
# malleoli on the shank, acromia and sternum on the torso, the head markers on the head.
name: opensim_gait10dof
# Harrington et al. (2007), J Biomech 40(3):595-602; the pelvis depth from V.Sacral.
# Or `hip_regression: given` with `hip_centre_mm: {posterior: P, inferior: I, lateral: L}` (mm from the
# mid-ASIS in the ASIS-sacrum frame): the bench's check with subject01.osim's own centres does that.
hip_regression: harrington2007
# Used to scale (shoulder centres, arm lengths) but not tracked: between the static and the walking
# trial the acromion markers move 4 cm apart each (shoulder girdle), and the arm markers follow them,
# which a rigid torso cannot fit (IK residuals of 30-40 mm). OpenSim's Gait10dof18musc model has no
# arms and tracks neither: the model scaled with this map has no arm segments either, their mass
# (with CoM and inertia, hanging) lumped into the torso, as OpenSim's torso carries head, arms and trunk.
segments: [pelvis, torso, head, l_thigh, l_shank, l_foot, r_thigh, r_shank, r_foot]
untracked: [R.Acromium, L.Acromium, R.Bicep, L.Bicep, R.Elbow, L.Elbow, R.Wrist.Med, R.Wrist.Lat, L.Wrist.Med, L.Wrist.Lat]
markers:
  R.ASIS: pelvis
  L.ASIS: pelvis
  V.Sacral: pelvis
  R.Thigh.Upper: r_thigh
  R.Thigh.Front: r_thigh
  R.Thigh.Rear: r_thigh
  R.Knee.Lat: r_thigh
  R.Knee.Med: r_thigh
  L.Thigh.Upper: l_thigh
  L.Thigh.Front: l_thigh
  L.Thigh.Rear: l_thigh
  L.Knee.Lat: l_thigh
  L.Knee.Med: l_thigh
  R.Shank.Upper: r_shank
  R.Shank.Front: r_shank
  R.Shank.Rear: r_shank
  R.Ankle.Lat: r_shank
  R.Ankle.Med: r_shank
  L.Shank.Upper: l_shank
  L.Shank.Front: l_shank
  L.Shank.Rear: l_shank
  L.Ankle.Lat: l_shank
  L.Ankle.Med: l_shank
  R.Heel: r_foot
  R.Midfoot.Sup: r_foot
  R.Midfoot.Lat: r_foot
  R.Toe.Tip: r_foot
  R.Toe.Lat: r_foot
  R.Toe.Med: r_foot
  L.Heel: l_foot
  L.Midfoot.Sup: l_foot
  L.Midfoot.Lat: l_foot
  L.Toe.Tip: l_foot
  L.Toe.Lat: l_foot
  L.Toe.Med: l_foot
  Sternum: torso
  R.Acromium: torso
  L.Acromium: torso
  R.Bicep: r_upper_arm
  R.Elbow: r_upper_arm
  L.Bicep: l_upper_arm
  L.Elbow: l_upper_arm
  R.Wrist.Med: r_forearm
  R.Wrist.Lat: r_forearm
  L.Wrist.Med: l_forearm
  L.Wrist.Lat: l_forearm
  R.Temple: head
  L.Temple: head
  Top.Head: head
landmarks:
  r_asis: R.ASIS
  l_asis: L.ASIS
  sacrum: V.Sacral
  r_knee_lateral: R.Knee.Lat
  r_knee_medial: R.Knee.Med
  l_knee_lateral: L.Knee.Lat
  l_knee_medial: L.Knee.Med
  r_ankle_lateral: R.Ankle.Lat
  r_ankle_medial: R.Ankle.Med
  l_ankle_lateral: L.Ankle.Lat
  l_ankle_medial: L.Ankle.Med
  r_heel: R.Heel
  r_toe: R.Toe.Tip
  l_heel: L.Heel
  l_toe: L.Toe.Tip
  r_acromion: R.Acromium
  l_acromion: L.Acromium
  r_elbow_lateral: R.Elbow
  l_elbow_lateral: L.Elbow
  r_wrist_radial: R.Wrist.Lat
  r_wrist_ulnar: R.Wrist.Med
  l_wrist_radial: L.Wrist.Lat
  l_wrist_ulnar: L.Wrist.Med
  head_left: L.Temple
  head_right: R.Temple
  head_top: Top.Head
