# Fixed pool of procedural tasks for training / evaluating agents (split "train"): 100 tasks of 2-3
# parts from the eight families, the same generator as configs/tasks/procedural_train.yaml (so the
# splits share no part parameters) but a finite pool, so that the grasp-stage and design caches
# of the environment hit during training.
kind: procedural
name: pool:train
split: train
seed: 0
n_tasks: 100
n_parts: [2, 3]
kinds: [ball, cylinder, box, rack_gear, spur_gear, hex_nut, l_bracket, stepped_shaft]
part_materials: [aluminium, abs, pla, steel]
finger_material: tpu_95a
gripper: yumi_smart_gripper
max_poses: 3
width_margin_mm: 2.0
grasp: {top: 24}
