# SCHUNK PGN-plus 64-1 universal gripper. Figures from SCHUNK's PGN-plus catalogue page
# (stroke per jaw 10 mm; closing force 250 N; recommended workpiece weight 1.25 kg; max permissible
# finger length 80 mm). The jaw's finger interface: two M4 screws with centring; the pattern below
# is the project's reading of the jaw drawing. Check it against the datasheet before machining.
name: schunk_pgn_plus_64_1
manufacturer: SCHUNK
model: PGN-plus 64-1
source: SCHUNK PGN-plus catalogue, size 64, stroke variant 1
stroke_mm: 20.0
min_opening_mm: 0.0
synchronous: true
grip_force: {min_N: 60.0, max_N: 250.0, default_N: 200.0}
# Opening force (internal grasps): not given separately in the datasheet; taken equal to the
# closing force (check it for your gripper).
opening_force: {min_N: 60.0, max_N: 250.0, default_N: 200.0}
payload_kg: 1.25
max_finger_length_mm: 80.0
finger_clearance_mm: 2.0
jaw:
  face_width_mm: 16.0
  face_height_mm: 20.0
  plate_thickness_mm: 6.0
  holes:
    - {y_mm: 0.0, z_mm: -4.5, diameter_mm: 4.5}
    - {y_mm: 0.0, z_mm: 4.5, diameter_mm: 4.5}
