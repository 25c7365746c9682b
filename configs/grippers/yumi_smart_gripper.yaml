# ABB YuMi (IRB 14000) Smart Gripper, servo module. Figures from ABB's product specification
# "IRB 14000 gripper" (servo finger: stroke 0-50 mm, i.e. 25 mm per finger; max grip force 20 N;
# arm payload 0.5 kg). The finger mounting face and screw pattern below are the project's reading
# of the finger interface drawing (two M2.5 screws); check them against your gripper before printing.
name: yumi_smart_gripper
manufacturer: ABB
model: IRB 14000 Smart Gripper (servo)
source: ABB product specification, IRB 14000 gripper (servo module)
stroke_mm: 50.0
min_opening_mm: 0.0
synchronous: true
grip_force: {min_N: 2.0, max_N: 20.0, default_N: 15.0}
# Opening force (internal grasps): not given separately in the datasheet; taken equal to the
# closing force (check it for your gripper).
opening_force: {min_N: 2.0, max_N: 20.0, default_N: 15.0}
payload_kg: 0.5
max_finger_length_mm: 60.0
finger_clearance_mm: 2.0
jaw:
  face_width_mm: 20.0
  face_height_mm: 16.0
  plate_thickness_mm: 4.0
  holes:
    - {y_mm: -5.0, z_mm: 0.0, diameter_mm: 2.7}
    - {y_mm: 5.0, z_mm: 0.0, diameter_mm: 2.7}
