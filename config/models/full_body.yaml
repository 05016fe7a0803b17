# The default full-body model, generated for one subject by the `full_body` template
# (biomech_ekf/model/full_body.py): 13 segments, 34 DOF, 47 Plug-in-Gait-like markers and one
# IMU per segment; segment masses and inertias from de Leva (1996), scaled to the subject.
#
# A model file is either template-based, as here:
#   template: NAME                    # a registered template (full_body)
#   subject: {mass_kg: M, height_m: H}  # SI units: kilograms and metres
#   markers: FILE_OR_MAPPING          # optional: replaces the template's marker set
#   imus: FILE_OR_MAPPING             # optional: replaces the template's IMU set
# or file-based (see leg/leg.yaml and rigid_body/rigid_body.yaml):
#   urdf: FILE                        # relative to this file
#   markers: FILE_OR_MAPPING          # LABEL: {segment: LINK, position_m: [x, y, z]}
#   imus: FILE_OR_MAPPING             # NAME: {segment, position_m, orientation_xyzw, frame_id, cluster}
#
# full_body/full_body.urdf is this model exported at the subject below (for robot_state_publisher
# and RViz); export another subject with biomech_ekf.cli.export_model.
name: full_body
template: full_body
subject:
  mass_kg: 75.0
  height_m: 1.75
