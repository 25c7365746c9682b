# Part library, split "validation": 12 parts of each of the eight procedural families (shapes on the split's
# cells of the size grid, so no part is shared with another split), each with a drawn material and
# stable pose; tasks are 2-6 distinct library parts. `gafd library build library:validation` prepares every
# part once into the prepared-part store ($GAFD_CACHE/prepared); resets then read them from disk.
kind: library
name: library:validation
split: validation
seed: 0
n_parts: [2, 6]
shapes_per_family: 12
kinds: [ball, cylinder, box, rack_gear, spur_gear, hex_nut, l_bracket, stepped_shaft]
part_materials: [aluminium, abs, pla, steel]
finger_material: tpu_95a
gripper: yumi_smart_gripper
max_poses: 3
width_margin_mm: 2.0
grasp: {top: 24}
