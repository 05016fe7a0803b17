# A file-based model: the pelvis (6-DOF root) and the right leg — hip 3 DOF (flexion, adduction,
# rotation), knee 1 (flexion), ankle 2 (dorsiflexion, inversion): 12 DOF, 4 segments, 13 markers,
# 4 IMUs. Joint names, axes and sign conventions are those of the full_body model
# (biomech_ekf/model/full_body.py). Paths are relative to this file.
name: leg
urdf: leg.urdf
markers: markers.yaml
imus: imus.yaml
