# gafd train on gafd/MultiFunctionFinger-v2 (v1 + each slot's one-part design figures): the permutation-invariant set policy on library tasks of
# 2-6 parts (prepare the library first: `gafd library build library:train` and `... library:validation`).
# Learning is measured by the paired validation: the greedy policy vs the paper's baseline on the same
# fixed validation tasks (validation.csv / .json / .png in the run folder).
seed: 0
env_version: v2            # env settings not given below take envs.V2_DEFAULTS (max_parts 6, k 4, pair_res_mm 1.0, solo_features)
train_tasks: library:train
val_tasks: library:validation
env:
  k: 4
  max_parts: 6
  distinct_mm: 6.0
  pair_res_mm: 1.0         # batched lattice pair shares (v1, v2)
  solo_features: true      # v2: each slot's one-part design figures (stored by `gafd library build`)
  relative_reward: false   # v1 paid reward minus the paper design's: one more design and pick per episode (halved throughput)
  simulate: true           # MuJoCo pick of every part in the reward, from the first step
  clash: true
  reward: null
policy: set                # agents.set_policy.SetActorCriticPolicy (DeepSets; any number of parts and slots)
set_policy:
  embed_dim: 64
  pi: [64]
  vf: [64]
warm_start: bc             # none | bc (behaviour cloning from bc.teacher, improved by the loop or random_search(n) where clearly better)
bc:
  teacher_tasks: 2000       # the time bound below ends it first
  teacher_seconds: 420     # the scored teacher tasks stop here (counts in max_wall_minutes)
  imitation_seconds: 180   # then 3 more minutes per worker of tasks where only solo_greedy's decisions are recorded (no design built)
  teacher_simulate: false  # the teacher ranks its designs without the pick (3x cheaper); PPO trains with it
  teacher_jobs: 2          # two teacher processes, each its own task draws
  teacher: solo_greedy     # one design per task whose decisions v2's observation explains (the loop's final ones are not: they follow failures it saw)
  n_samples: 4             # random_search(4) designs per teacher task
  teacher_margin: 0.1      # ... the loop or random_search replacing the teacher only when better by more than 0.1 (few, clear improvements)
  holdout: 0.15            # early stopping on held-out teacher steps
  departure_weight: 4.0    # steps where the teacher leaves the paper's decision weigh 4x (few, and all the teacher knows beyond it)
  epochs: 40
  fit_seconds: 300          # the cloning stops after 5 min (19 k decision-only tasks took 19 min for 34 epochs in session 7)
  lr: 0.001
  batch_size: 256
validation:
  tasks: library:validation
  n_tasks: 100             # tasks 0..99 of library:validation (an index whose grasp stage fails is skipped)
  every_minutes: 15        # plus one before learning and one at the end
  at_start: true
  simulate: null           # null: the pick in the validation reward as in training; false: validation without the pick (cheaper)
  max_baseline_minutes: 15 # the baseline's 100 episodes (once per run) must end by then, else a clear error
design_cache_size: 8192
n_envs: 2                  # one env worker per core of this 2-core machine
shard_tasks: true          # no effect on the unbounded library (each worker draws its own tasks)
total_timesteps: 1000000
max_wall_minutes: 32       # learning stops here; the final validation and the files follow (<= 60 min in all)
pick_after_minutes: 0      # the pick is in the reward from the first step
eval_freq_steps: 3072      # unused with validation (the SB3 evaluation is replaced)
eval_episodes: 12
checkpoint_freq_steps: 8192
out_dir: runs/ppo_v2
ppo:
  learning_rate: 0.0001   # fine-tuning the cloned policy: a smaller step than from scratch
  n_steps: 128             # per env (512 steps per update)
  batch_size: 128
  n_epochs: 8
  gamma: 1.0
  gae_lambda: 0.95
  ent_coef: 0.003
  clip_range: 0.2
  net_arch: [128, 128]     # unused by the set policy
