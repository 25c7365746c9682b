# gafd train: MaskablePPO on a fixed pool of procedural train-split tasks (paths relative to this file).
seed: 0
train_tasks: pool_train.yaml        # 100 tasks of 2-3 parts, split train
val_tasks: pool_validation.yaml     # 12 tasks, split validation (periodic evaluation)
env:
  k: 4                 # grasp slots per part: 4^n grasp choices x (n!)^2 orders (oracle: 64 designs for 2 parts)
  max_parts: 3
  distinct_mm: 6.0
  simulate: true       # MuJoCo pick of every part in the reward (fingers' collision geometry from their construction)
  clash: true
  reward: null         # null: configs/env/reward.yaml
design_cache_size: 8192  # per worker; a cached design keeps only its reward figures (~7 kB), the last 8 built keep their meshes
n_envs: 8            # more workers than cores: the costly last step of one episode stalls fewer others
shard_tasks: true    # worker i gets tasks i, i+8, ... (each task's grasp stage runs in one process)
total_timesteps: 200000
max_wall_minutes: 55     # training stops here even if total_timesteps is not reached (<= 60 min in all)
pick_after_minutes: 0    # the pick is in the reward from the first step
eval_freq_steps: 3072    # total steps between evaluations on val_tasks
eval_episodes: 12
checkpoint_freq_steps: 4096
out_dir: runs/ppo        # relative to the current directory
ppo:
  learning_rate: 0.0003
  n_steps: 96           # per env (768 steps per update)
  batch_size: 128
  n_epochs: 10
  gamma: 1.0            # the only reward is on the last step
  gae_lambda: 0.95
  ent_coef: 0.01
  clip_range: 0.2
  net_arch: [128, 128]
