# Robotiq 2F-85 adaptive gripper, used as a parallel gripper (fingertips replaced by custom pads).
# Figures from Robotiq's 2F-85 specifications (stroke 85 mm; grip force 20-235 N; form-fit payload
# 5 kg). The fingertip mounting pattern (two M4 screws) is the project's reading of the fingertip
# drawing; check it before printing.
name: robotiq_2f_85
manufacturer: Robotiq
model: 2F-85
source: Robotiq 2F-85 & 2F-140 instruction manual, specifications
stroke_mm: 85.0
min_opening_mm: 0.0
synchronous: true
grip_force: {min_N: 20.0, max_N: 235.0, default_N: 60.0}
# Opening force (internal grasps): not given separately in the datasheet; taken equal to the
# closing force (check it for your gripper).
opening_force: {min_N: 20.0, max_N: 235.0, default_N: 60.0}
payload_kg: 5.0
max_finger_length_mm: 70.0
finger_clearance_mm: 2.0
jaw:
  face_width_mm: 22.0
  face_height_mm: 30.0
  plate_thickness_mm: 5.0
  holes:
    - {y_mm: 0.0, z_mm: -8.0, diameter_mm: 4.5}
    - {y_mm: 0.0, z_mm: 8.0, diameter_mm: 4.5}
