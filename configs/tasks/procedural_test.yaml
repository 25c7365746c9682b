# Procedural task set, split "test": 2-5 parts per task from eight families, sizes within the
# YuMi smart gripper's 50 mm stroke (minus the grasp clearance on both sides and a 2 mm margin),
# mass within its 0.5 kg payload, each part in one of its 3 most likely stable poses that fits.
# The primary size of every family lies on a grid whose cells are split train / validation / test
# (gafd.shapes: cell k is test if k % 5 == 0, validation if k % 5 == 1, else train), so the three
# splits share no part parameters. Task i is drawn by numpy.random.default_rng([seed, split, i]).
kind: procedural
name: procedural:test
split: test
seed: 2
n_parts: [2, 5]
kinds: [ball, cylinder, box, rack_gear, spur_gear, hex_nut, l_bracket, stepped_shaft]
part_materials: [aluminium, abs, pla, steel]
finger_material: tpu_95a
gripper: yumi_smart_gripper
max_poses: 3
width_margin_mm: 2.0
# 24 ranked grasp sets so that, after the environment's 6 mm distinctness filter, most parts
# still offer K = 8 real alternatives.
grasp: {top: 24}
