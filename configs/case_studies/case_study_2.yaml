# GAFD 2.0 case study 2 (paper, Section 5, Fig. 3 (a, c)): the ball and the same rack gear in its
# second stable pose. Stable poses 0 and 1 of the rack are mirror images (lying on either side,
# equal probability); the second distinct pose is index 2, the rack standing on its base, teeth up.
name: case_study_2
description: Ball (40 mm) and rack gear in its second stable pose (standing on its base, teeth up)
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
    pose: 2
