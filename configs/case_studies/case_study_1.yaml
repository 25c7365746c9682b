# GAFD 2.0 case study 1 (paper, Section 5, Fig. 3 (a, b)): a ball and a rack gear in its first
# stable pose, one pair of multi-function fingers for an ABB YuMi smart gripper.
# The paper gives no dimensions. Its Table 1 ball areas (Ap 230 mm^2, As 241 mm^2) are exactly a
# spherical cap of radius 8.56 mm and depth 1.92 mm on a 40 mm ball, so: a 40 mm ball and a 2 mm
# imprint. The rack (module 2, 20 deg pressure angle, 7 teeth on 48 mm, 12 mm face width) is sized
# to fit the 50 mm stroke across its width; its teeth are modelled.
name: case_study_1
description: Ball (40 mm) and rack gear in its first stable pose (lying on its side)
gripper: yumi_smart_gripper
finger_material: pla_tpu_pad
parts:
  - name: ball
    shape: {kind: ball, params: {diameter: 40.0}}
    material: aluminium
    pose: 0
  - name: rack_gear
    shape: {kind: rack_gear, params: {length: 48.0, face_width: 12.0, base_height: 14.0, module: 2.0, pressure_angle_deg: 20.0}}
    material: aluminium
    pose: 0
